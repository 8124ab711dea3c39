"""The auction alternative to the Hungarian assignment, for the paper's §4.1 comparison (Tables 1-2).

:func:`auction` / :func:`auction_batch` are Bertsekas' forward auction with epsilon-scaling (Bertsekas, "The
auction algorithm: a distributed relaxation method for the assignment problem", Ann. Oper. Res. 14, 1988;
"Linear Network Optimization", MIT Press 1991, §4.1-4.3). It *minimises* cost, so persons (UAVs) bid on the
benefit ``-cost``. Bidding is Jacobi-style and numpy-vectorised: in every round all unassigned UAVs of all
instances in the batch compute their best and second-best object values at once, bid
``price_j + (best - second) + eps``, and each object goes to its highest bidder (the UAV that held it
becomes unassigned). epsilon-scaling runs the auction in phases with eps = eps0, eps0/theta, ... down to the
final ``epsilon``; prices carry over from phase to phase, the assignment is cleared.

(The random baseline is :mod:`formation4d.assignment.random`.)

**Optimality bound.** When the last phase ends every UAV holds an object that is within ``epsilon`` of its best
at the final prices (epsilon-complementary slackness), so the assignment's total cost is within ``n * epsilon`` of
the optimum (n = number of UAVs; ``epsilon`` is in cost units: metres for ``"distance"``, square metres for
``"squared"``). Hence the auction is *exact* whenever ``epsilon < delta / n``, where delta is the smallest gap
between the optimal total and the total of any non-optimal assignment (for integer costs delta >= 1, the classic
``epsilon < 1/n``; for real costs delta is unknown in advance, so a small ``epsilon`` is exact on all but
near-tied instances and within ``n * epsilon`` on those).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .costs import Assignment, assignment_from_permutation, cost_matrix

__all__ = [
    "DEFAULT_EPSILON",
    "DEFAULT_THETA",
    "AuctionResult",
    "auction",
    "auction_batch",
    "auction_assign",
]

DEFAULT_EPSILON = 1e-3
"""Final epsilon in cost units (m or m^2): the total is within n * 1e-3 of the optimum."""
DEFAULT_THETA = 4.0
"""epsilon-scaling factor: each phase divides eps by this (Bertsekas suggests 4-10)."""


@dataclass(frozen=True)
class AuctionResult:
    """One auction's outcome (UAVs and slots 0-based)."""

    slot_of_uav: np.ndarray
    """(N,) int: UAV i flies to slot ``slot_of_uav[i]``."""
    total_cost: float
    """Sum of ``cost[i, slot_of_uav[i]]`` (m or m^2)."""
    epsilon: float
    """The final epsilon (cost units)."""
    bound: float
    """``n * epsilon``: the total is at most this much above the optimum."""
    prices: np.ndarray
    """(N,) final object prices (benefit units, benefit = -cost)."""
    rounds: int
    """Bidding rounds over all phases."""


def _check_params(epsilon, theta):
    if not (isinstance(epsilon, (int, float)) and math.isfinite(epsilon) and epsilon > 0):
        raise InputError(f"auction: epsilon must be a positive finite number, got {epsilon!r}")
    if not (isinstance(theta, (int, float)) and math.isfinite(theta) and theta > 1):
        raise InputError(f"auction: theta (the epsilon-scaling factor) must be a finite number > 1, got {theta!r}")


def _check_costs(costs) -> np.ndarray:
    c = np.asarray(costs, dtype=float)
    if c.ndim != 3 or c.shape[1] != c.shape[2] or c.shape[1] == 0:
        raise InputError(f"auction: expected cost matrices of shape (B, N, N) with N >= 1, got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise InputError("auction: cost matrix has a non-finite entry")
    return c


def auction_batch(costs, epsilon: float = DEFAULT_EPSILON, theta: float = DEFAULT_THETA, *, return_info=False):
    """Solve B assignment problems at once; ``costs`` is (B, N, N), element [b, i, j] the cost of UAV i to slot j.

    Returns the (B, N) int array of slots per UAV (and, with ``return_info``, the (B, N) prices and the number
    of rounds). Every instance's total is within ``N * epsilon`` of its optimum (see the module docstring).
    """
    _check_params(epsilon, theta)
    c = _check_costs(costs)
    nb, n, _ = c.shape
    if n == 1:
        out = np.zeros((nb, 1), dtype=np.int64)
        return (out, np.zeros((nb, 1)), 0) if return_info else out
    benefit = -c
    span = c.max(axis=(1, 2)) - c.min(axis=(1, 2))
    # First phase's eps: a fraction of the cost spread, never below the final epsilon.
    eps = np.maximum(span / theta, epsilon)
    prices = np.zeros((nb, n))
    slot = np.full((nb, n), -1, dtype=np.int64)  # object held by person i
    owner = np.full((nb, n), -1, dtype=np.int64)  # person holding object j
    active = np.ones(nb, dtype=bool)  # instance still bidding
    rounds = 0
    while True:
        full = active & (slot >= 0).all(axis=1)
        if full.any():
            # A phase ended for these instances: stop at the final epsilon, otherwise shrink eps and rebid
            # from a cleared assignment (prices carry over).
            final = full & (eps <= epsilon)
            active &= ~final
            again = full & ~final
            eps[again] = np.maximum(eps[again] / theta, epsilon)
            slot[again] = -1
            owner[again] = -1
            if not active.any():
                break
        b, i = np.nonzero((slot < 0) & active[:, None])
        rounds += 1
        values = benefit[b, i, :] - prices[b]  # (M, N)
        j1 = np.argmax(values, axis=1)
        rows = np.arange(len(b))
        v1 = values[rows, j1]
        values[rows, j1] = -np.inf
        v2 = values.max(axis=1)
        bid = prices[b, j1] + (v1 - v2) + eps[b]
        # Highest bid per (instance, object) wins; equal bids go to the lower UAV index.
        key = b * n + j1
        order = np.lexsort((-bid, key))
        first = np.ones(len(order), dtype=bool)
        first[1:] = key[order[1:]] != key[order[:-1]]
        win = order[first]
        wb, wi, wj = b[win], i[win], j1[win]
        prev = owner[wb, wj]
        had = prev >= 0
        slot[wb[had], prev[had]] = -1
        owner[wb, wj] = wi
        slot[wb, wi] = wj
        prices[wb, wj] = bid[win]
    return (slot, prices, rounds) if return_info else slot


def auction(cost, epsilon: float = DEFAULT_EPSILON, theta: float = DEFAULT_THETA) -> AuctionResult:
    """Forward auction with epsilon-scaling on one (N, N) cost matrix (minimising total cost)."""
    c = np.asarray(cost, dtype=float)
    if c.ndim != 2:
        raise InputError(f"auction: expected an (N, N) cost matrix, got shape {c.shape}")
    slot, prices, rounds = auction_batch(c[None], epsilon, theta, return_info=True)
    perm = slot[0]
    perm.setflags(write=False)
    n = len(perm)
    return AuctionResult(
        perm, float(c[np.arange(n), perm].sum()), float(epsilon), float(n * epsilon), prices[0], int(rounds)
    )


def auction_assign(
    starts, goals, cost: str = "distance", epsilon: float = DEFAULT_EPSILON, theta: float = DEFAULT_THETA
) -> Assignment:
    """Like :func:`formation4d.assignment.assign` but solved by the auction.

    ``optimal`` is False (the auction only guarantees the bound) and ``gap`` is the relative bound
    ``n * epsilon / (total - n * epsilon)`` on (cost - optimum) / optimum (``inf`` if that is not positive).
    """
    starts = np.asarray(starts, dtype=float)
    goals = np.asarray(goals, dtype=float)
    if starts.shape != goals.shape:
        raise InputError(f"assignment: expected as many slots as UAVs, got {len(goals)} slots for {len(starts)} UAVs")
    r = auction(cost_matrix(starts, goals, cost), epsilon, theta)
    lower = r.total_cost - r.bound
    gap = r.bound / lower if lower > 0 else (0.0 if r.bound == 0 else math.inf)
    return assignment_from_permutation(starts, goals, r.slot_of_uav, cost, optimal=False, gap=gap)
