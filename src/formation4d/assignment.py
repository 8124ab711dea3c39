"""Task assignment (paper §3.1): which UAV flies to which slot.

The paper solves it with the Hungarian method on the distance matrix A (its Steps 1-8). We hand the same
problem to :func:`scipy.optimize.linear_sum_assignment` (a shortest-augmenting-path solver that returns the same
optimum) and, for fleets above ``DENSE_MAX_N``, to :func:`formation4d.fastassign.assign_fast` (sparse column
generation with an LP-duality certificate), with two costs:

* ``"distance"`` -- the paper's: total flight distance, sum of |start_i - slot_j|.
* ``"squared"`` -- CAPT's (Turpin, Michael & Kumar 2014): sum of squared distances. Its optimum flown as
  synchronized straight lines keeps every pair at least Delta/sqrt(2) apart (Delta = the smallest start-start
  or slot-slot spacing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from .errors import InputError

__all__ = ["COSTS", "DENSE_MAX_N", "Assignment", "assign", "load_solver", "cost_matrix",
           "assignment_from_permutation"]

COSTS = ("distance", "squared")


@dataclass(frozen=True)
class Assignment:
    """One stage's assignment; UAVs and slots are 0-based here, 1-based in every file and printout."""

    slot_of_uav: np.ndarray
    """(N,) int: UAV i flies to slot ``slot_of_uav[i]``."""
    cost: str
    """The cost that was minimised: ``"distance"`` or ``"squared"``."""
    total_distance_m: float
    """Sum of straight-line distances start -> slot (the paper's Table 1 figure)."""
    total_squared_m2: float
    """Sum of squared straight-line distances."""
    optimal: bool = True
    """True when the assignment is the exact optimum of ``cost``."""
    gap: float = 0.0
    """Upper bound on (cost - optimum) / optimum when not exact (0 when exact)."""

    @property
    def matrix(self) -> np.ndarray:
        """The 0-1 assignment matrix of the paper's Tables 3-4: rows UAVs, columns slots."""
        n = len(self.slot_of_uav)
        m = np.zeros((n, n), dtype=int)
        m[np.arange(n), self.slot_of_uav] = 1
        return m


def cost_matrix(starts: np.ndarray, goals: np.ndarray, cost: str) -> np.ndarray:
    """The (N, N) cost matrix: element [i, j] is the cost of UAV i flying to slot j."""
    if cost == "distance":
        return cdist(starts, goals)
    if cost == "squared":
        return cdist(starts, goals, "sqeuclidean")
    raise InputError(f"unknown cost {cost!r}, expected one of {', '.join(COSTS)}")


def assignment_from_permutation(starts, goals, slot_of_uav, cost: str, optimal=True, gap=0.0) -> Assignment:
    """Wrap a permutation as an :class:`Assignment`, computing its totals."""
    perm = np.asarray(slot_of_uav, dtype=np.int64)
    d = np.linalg.norm(np.asarray(goals)[perm] - np.asarray(starts), axis=1)
    perm.setflags(write=False)
    return Assignment(perm, cost, float(d.sum()), float((d * d).sum()), optimal, float(gap))


DENSE_MAX_N = 600
"""Up to this fleet size the dense solver is used; above it (when lapx is installed) the certified sparse
column generation of :mod:`formation4d.fastassign`, which is exact whenever it says so (``optimal``) and
otherwise reports its proven ``gap``."""


def _have_lapx() -> bool:
    try:
        import lap  # noqa: F401  (lapx)
    except ImportError:
        return False
    return True


def load_solver(n: int) -> None:
    """Import the solver a fleet of ``n`` UAVs will use (scipy.optimize takes ~0.1 s to import), so that callers
    timing :func:`assign` measure solving, not importing."""
    if n > DENSE_MAX_N and _have_lapx():
        from . import fastassign  # noqa: F401
    else:
        from scipy.optimize import linear_sum_assignment  # noqa: F401


def assign(starts, goals, cost: str = "squared") -> Assignment:
    """Optimal assignment of UAVs at ``starts`` (N, 3) to slots ``goals`` (N, 3) under ``cost``."""
    starts = np.asarray(starts, dtype=float)
    goals = np.asarray(goals, dtype=float)
    if starts.shape != goals.shape:
        raise InputError(f"assignment: expected as many slots as UAVs, got {len(goals)} slots for {len(starts)} UAVs")
    if cost not in COSTS:
        raise InputError(f"unknown cost {cost!r}, expected one of {', '.join(COSTS)}")
    if len(starts) > DENSE_MAX_N and _have_lapx():
        from .fastassign import assign_fast

        r = assign_fast(starts, goals, cost)
        return assignment_from_permutation(starts, goals, r.slot_of_uav, cost, r.optimal, r.gap)
    from scipy.optimize import linear_sum_assignment  # imported here: scipy.optimize is slow to import

    c = cost_matrix(starts, goals, cost)
    rows, cols = linear_sum_assignment(c)
    perm = np.empty(len(starts), dtype=np.int64)
    perm[rows] = cols
    return assignment_from_permutation(starts, goals, perm, cost)
