"""Assignment costs and the result type every solver returns (paper §3.1).

Two costs:

* ``"distance"`` -- the paper's: total flight distance, sum of |start_i - slot_j|.
* ``"squared"`` -- CAPT's (Turpin, Michael & Kumar 2014): sum of squared distances. Its optimum flown as
  synchronized straight lines keeps every pair at least Delta/sqrt(2) apart (Delta = the smallest start-start
  or slot-slot spacing).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.distance import cdist

from ..errors import InputError

__all__ = ["COSTS", "Assignment", "cost_matrix", "assignment_from_permutation"]

COSTS = ("distance", "squared")


@dataclass(frozen=True)
class Assignment:
    """One stage's assignment; UAVs and slots are 0-based here, 1-based in every file and printout."""

    slot_of_uav: np.ndarray
    """(N,) int: UAV i flies to slot ``slot_of_uav[i]``; -1 for a spare (more UAVs than slots)."""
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
    n_slots: int | None = None
    """How many slots the formation has (None: as many as UAVs)."""
    certificate: object | None = field(default=None, repr=False, compare=False)
    """The sparse solver's :class:`~formation4d.assignment.sparse.FastAssignment` (with its duals) when it
    solved this stage; lets a later stage that flies this one backwards start from a proof."""

    @property
    def spares(self) -> np.ndarray:
        """UAVs (0-based) that fly to no slot."""
        return np.flatnonzero(self.slot_of_uav < 0)

    @property
    def empty_slots(self) -> np.ndarray:
        """Slots (0-based) no UAV flies to."""
        m = len(self.slot_of_uav) if self.n_slots is None else self.n_slots
        return np.setdiff1d(np.arange(m), self.slot_of_uav[self.slot_of_uav >= 0])

    @property
    def matrix(self) -> np.ndarray:
        """The 0-1 assignment matrix of the paper's Tables 3-4: rows UAVs, columns slots."""
        n = len(self.slot_of_uav)
        m = np.zeros((n, n if self.n_slots is None else self.n_slots), dtype=int)
        used = self.slot_of_uav >= 0
        m[np.flatnonzero(used), self.slot_of_uav[used]] = 1
        return m


def cost_matrix(starts: np.ndarray, goals: np.ndarray, cost: str) -> np.ndarray:
    """The (N, N) cost matrix: element [i, j] is the cost of UAV i flying to slot j."""
    if cost == "distance":
        return cdist(starts, goals)
    if cost == "squared":
        return cdist(starts, goals, "sqeuclidean")
    raise InputError(f"unknown cost {cost!r}, expected one of {', '.join(COSTS)}")


def assignment_from_permutation(
    starts, goals, slot_of_uav, cost: str, optimal=True, gap=0.0, certificate=None
) -> Assignment:
    """Wrap a permutation (``-1`` for spares) as an :class:`Assignment`, computing its totals over the UAVs
    that fly to a slot."""
    perm = np.asarray(slot_of_uav, dtype=np.int64)
    used = perm >= 0
    d = np.linalg.norm(np.asarray(goals)[perm[used]] - np.asarray(starts)[used], axis=1)
    perm.setflags(write=False)
    n_slots = None if len(goals) == len(starts) else len(goals)
    return Assignment(perm, cost, float(d.sum()), float((d * d).sum()), optimal, float(gap), n_slots, certificate)
