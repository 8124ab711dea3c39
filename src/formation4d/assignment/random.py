"""The random baseline of the paper's §4.1 comparison (Tables 1-2): seeded uniform random assignment (a
:class:`numpy.random.Generator` permutation per trial).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from .costs import Assignment, assignment_from_permutation

__all__ = ["random_permutations", "random_assignment"]


def random_permutations(n: int, trials: int, rng: np.random.Generator) -> np.ndarray:
    """``trials`` independent uniform random assignments of ``n`` UAVs, as a (trials, n) int array."""
    if int(n) < 1 or int(trials) < 0:
        raise InputError(f"random assignment: expected n >= 1 and trials >= 0, got n={n}, trials={trials}")
    return rng.permuted(np.tile(np.arange(int(n), dtype=np.int64), (int(trials), 1)), axis=1)


def random_assignment(starts, goals, rng: np.random.Generator, cost: str = "distance") -> Assignment:
    """One uniform random assignment (``rng`` a :class:`numpy.random.Generator`, e.g. ``default_rng(seed)``)."""
    starts = np.asarray(starts, dtype=float)
    goals = np.asarray(goals, dtype=float)
    if starts.shape != goals.shape:
        raise InputError(f"assignment: expected as many slots as UAVs, got {len(goals)} slots for {len(starts)} UAVs")
    perm = random_permutations(len(starts), 1, rng)[0]
    return assignment_from_permutation(starts, goals, perm, cost, optimal=False, gap=math.inf)
