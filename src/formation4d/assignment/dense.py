"""The exact assignment solver (paper §3.1): which UAV flies to which slot.

The paper solves it with the Hungarian method on the distance matrix A (its Steps 1-8). We hand the same
problem to :func:`scipy.optimize.linear_sum_assignment` (a shortest-augmenting-path solver that returns the same
optimum) and, for fleets above ``DENSE_MAX_N``, to :func:`formation4d.assignment.sparse.assign_fast` (sparse
column generation with an LP-duality certificate). The costs are those of :mod:`formation4d.assignment.costs`.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .costs import COSTS, Assignment, assignment_from_permutation, cost_matrix

__all__ = ["DENSE_MAX_N", "RECTANGULAR_MAX_PAIRS", "assign", "load_solver"]

RECTANGULAR_MAX_PAIRS = 50_000_000
"""Formations with more or fewer slots than UAVs are solved densely when the sparse solver cannot run (lapx or
OR-tools missing) or the fleet is small (at most ``DENSE_MAX_N`` UAVs): at most this many UAV-slot pairs
(400 MB of costs). Above it the sparse solver is the only one."""


DENSE_MAX_N = 600
"""Up to this fleet size the dense solver is used; above it (when lapx is installed) the certified sparse
column generation of :mod:`formation4d.assignment.sparse`, which is exact whenever it says so (``optimal``) and
otherwise reports its proven ``gap``."""


def _have_lapx() -> bool:
    try:
        import lap  # noqa: F401  (lapx)
    except ImportError:
        return False
    return True


def _have_ortools() -> bool:
    try:
        from ortools.graph.python import min_cost_flow  # noqa: F401
    except ImportError:
        return False
    return True


def _sparse_rectangular(n_uavs: int, too_big: bool) -> bool:
    """Whether a rectangular problem of ``n_uavs`` UAVs goes to the sparse solver: above ``DENSE_MAX_N`` UAVs or
    ``RECTANGULAR_MAX_PAIRS`` pairs, when lapx and OR-tools are installed."""
    return (n_uavs > DENSE_MAX_N or too_big) and _have_lapx() and _have_ortools()


def load_solver(n: int) -> None:
    """Import the solver a fleet of ``n`` UAVs will use (scipy.optimize takes ~0.1 s to import), so that callers
    timing :func:`assign` measure solving, not importing."""
    if n > DENSE_MAX_N and _have_lapx():
        from scipy.sparse.csgraph import min_weight_full_bipartite_matching  # noqa: F401  (rectangular fallback)

        from . import sparse  # noqa: F401

        if _have_ortools():
            from ortools.graph.python import min_cost_flow  # noqa: F401
    else:
        from scipy.optimize import linear_sum_assignment  # noqa: F401


def assign(starts, goals, cost: str = "squared", previous=None) -> Assignment:
    """Optimal assignment of UAVs at ``starts`` (N, 3) to slots ``goals`` (M, 3) under ``cost``. With M < N the
    optimum picks which UAVs fly (the others are spares, ``-1``); with M > N which slots stay empty.

    ``previous``: ``(its starts, its goals, its Assignment)`` of the stage before. When this stage flies that one
    backwards (back to where the UAVs came from), the sparse solver starts from the earlier certificate
    (:func:`~formation4d.assignment.sparse.reverse_warm_start`) and only has to check it."""
    starts = np.asarray(starts, dtype=float)
    goals = np.asarray(goals, dtype=float)
    if starts.ndim != 2 or goals.ndim != 2 or starts.shape[1] != goals.shape[1]:
        raise InputError(f"assignment: expected (N, 3) UAVs and (M, 3) slots, got {starts.shape} and {goals.shape}")
    if cost not in COSTS:
        raise InputError(f"unknown cost {cost!r}, expected one of {', '.join(COSTS)}")
    if len(starts) != len(goals) and len(goals) and len(starts):
        big = len(starts) * len(goals) > RECTANGULAR_MAX_PAIRS
        if _sparse_rectangular(len(starts), big):  # certified sparse (dense inside if uncertified and it fits)
            from .sparse import assign_fast

            r = assign_fast(starts, goals, cost, dense_max=DENSE_MAX_N)
            return assignment_from_permutation(starts, goals, r.slot_of_uav, cost, r.optimal, r.gap, r)
        if big:
            raise InputError(
                f"assignment: {len(starts)} UAVs to {len(goals)} slots is "
                f"{len(starts) * len(goals):,} pairs; without lapx and OR-tools, formations with "
                f"more or fewer slots than UAVs are solved densely, at most "
                f"{RECTANGULAR_MAX_PAIRS:,} pairs"
            )
    if len(starts) == len(goals) and len(starts) > DENSE_MAX_N and _have_lapx():
        from .sparse import assign_fast, reverse_warm_start

        warm = None
        if previous is not None and getattr(previous[2], "certificate", None) is not None:
            warm = reverse_warm_start(previous[0], previous[1], previous[2].certificate, starts, goals)
        r = assign_fast(starts, goals, cost, warm=warm)
        return assignment_from_permutation(starts, goals, r.slot_of_uav, cost, r.optimal, r.gap, r)
    from scipy.optimize import linear_sum_assignment  # imported here: scipy.optimize is slow to import

    c = cost_matrix(starts, goals, cost)
    rows, cols = linear_sum_assignment(c)
    perm = np.full(len(starts), -1, dtype=np.int64)
    perm[rows] = cols
    return assignment_from_permutation(starts, goals, perm, cost)
