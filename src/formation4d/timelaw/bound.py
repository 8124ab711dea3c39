"""The acceleration-aware makespan lower bound of a stage.

No plan can finish a stage sooner than the smallest, over all assignments of UAVs to slots, of the longest
rest-to-rest flight of one UAV: a UAV whose horizontal displacement is D_h and vertical D_z needs at least
max(T(D_h; v, a, j), T(D_z; v_z, a_z, j)), whatever path it takes (its motion projected on the displacement's
direction is itself rest to rest within the same limits). The smallest such maximum is a bottleneck
assignment: found exactly (a binary search over the sorted flight times, each step a perfect-matching test: a
unit-capacity maximum flow, :func:`_matchable`) up to ``EXACT_MAX_N`` UAVs; above that a relaxed bound
that is still valid (every UAV must reach some slot and every slot be reached: the largest of the per-UAV and
per-slot smallest flight times, with a cKDTree giving a provable floor for slots beyond the k nearest).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching
from scipy.spatial import cKDTree

from ..settings import Limits
from .profiles import rest_to_rest_time

__all__ = ["MakespanBound", "makespan_bound", "rest_to_rest_times", "EXACT_MAX_N"]

EXACT_MAX_N = 2000
"""Up to this many UAVs the bottleneck assignment is solved exactly (an N x N matrix of flight times)."""


@dataclass(frozen=True)
class MakespanBound:
    """A lower bound on a stage's duration."""

    bound_s: float
    exact: bool
    """True: the bottleneck assignment's value (the best possible); False: a relaxed (smaller) valid bound."""


def rest_to_rest_times(dh_m, dz_m, limits: Limits) -> np.ndarray:
    """The shortest rest-to-rest flight time for horizontal and vertical displacements (arrays)."""
    return np.maximum(
        rest_to_rest_time(np.abs(dh_m), limits.speed_mps, limits.accel_mps2, limits.jerk_mps3),
        rest_to_rest_time(np.abs(dz_m), limits.climb_speed_mps, limits.climb_accel_mps2, limits.jerk_mps3),
    )


def _times(starts, slots, limits):
    d = slots[None, :, :] - starts[:, None, :]
    return rest_to_rest_times(np.linalg.norm(d[..., :2], axis=2), d[..., 2], limits)


def _bottleneck(T: np.ndarray, hi: float) -> float:
    n, m = T.shape
    # every slot needs a UAV (n >= m), every UAV a slot (n <= m): the smaller side's nearest flights bound it
    lo = max(float(T.min(axis=0).max()) if n >= m else 0.0, float(T.min(axis=1).max()) if n <= m else 0.0)
    cand = np.unique(T[(T >= lo) & (T <= hi)])
    if len(cand) == 0:
        return lo
    left, right = 0, len(cand) - 1
    while left < right:
        mid = (left + right) // 2
        if _matchable(T <= cand[mid]):
            right = mid
        else:
            left = mid + 1
    return float(cand[left])


def _matchable(allowed: np.ndarray) -> bool:
    """Whether the bipartite graph ``allowed`` (N, M) matches every vertex of its smaller side.

    A unit-capacity maximum flow (OR-tools' push-relabel ``SimpleMaxFlow``, when installed: the ``fast`` extra),
    else ``scipy.sparse.csgraph.maximum_bipartite_matching`` (Hopcroft-Karp). The tests a binary search needs
    lie just below the bottleneck, where each of the other exact tests has a slow family of its own -- measured
    over a whole search (CPU seconds, load ~6): a random planar 800-UAV stage, Hopcroft-Karp 10.0 s, a 0/1 linear
    sum assignment 1.8 s, max flow 0.4 s; the same at 2000 UAVs, Hopcroft-Karp and the 0/1 assignment past
    minutes, max flow 1.5 s; a ground grid rising to a torus at 1500 UAVs (1.85 million allowed flights),
    Hopcroft-Karp 51 s, max flow 3.5 s. OR-tools' zero-cost assignment solver, used before, took 0.7 s for each
    infeasible test of a 600-UAV stage in the air."""
    n, m = allowed.shape
    rows, cols = np.nonzero(allowed)
    try:
        from ortools.graph.python import max_flow
    except ImportError:
        g = csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n, m))
        return int((maximum_bipartite_matching(g, perm_type="column") >= 0).sum()) == min(n, m)
    flow = max_flow.SimpleMaxFlow()
    source, sink = n + m, n + m + 1
    tails = np.concatenate([np.full(n, source), rows, n + np.arange(m)])
    heads = np.concatenate([np.arange(n), n + cols, np.full(m, sink)])
    flow.add_arcs_with_capacity(tails.astype(np.int32), heads.astype(np.int32), np.ones(len(tails), np.int64))
    if flow.solve(source, sink) != flow.OPTIMAL:
        raise RuntimeError(f"OR-tools max flow failed on a {n} x {m} matching test")
    return int(flow.optimal_flow()) == min(n, m)


def _relaxed(starts, slots, limits, k: int = 16) -> float:
    """max over UAVs (and over slots) of a floor on its smallest flight time to any slot (from any UAV).

    The floor is the largest of: the exact minimum over the k nearest (3D) candidates, capped by what any
    farther candidate needs (>= r_k away, so >= r_k / sqrt(2) horizontally or vertically); the flight time of
    the smallest vertical offset to any candidate (sorted z); and of the smallest horizontal offset (a 2D
    cKDTree). Each is a valid lower bound because the flight time grows with both offsets."""
    out = 0.0
    sides = ([(starts, slots)] if len(starts) <= len(slots) else []) + (
        [(slots, starts)] if len(slots) <= len(starts) else []
    )  # only the side that must all be matched
    for a, b in sides:
        kk = min(k, len(b))
        dist, idx = cKDTree(b).query(a, k=kk)
        dist, idx = dist.reshape(len(a), kk), idx.reshape(len(a), kk)
        d = b[idx] - a[:, None, :]
        near = rest_to_rest_times(np.linalg.norm(d[..., :2], axis=2), d[..., 2], limits).min(axis=1)
        if kk < len(b):
            r = dist[:, -1] / math.sqrt(2.0)
            far = np.minimum(rest_to_rest_times(r, 0.0, limits), rest_to_rest_times(0.0, r, limits))
            near = np.minimum(near, far)
        zs = np.sort(b[:, 2])
        pos = np.clip(np.searchsorted(zs, a[:, 2]), 1, len(zs) - 1) if len(zs) > 1 else np.zeros(len(a), int)
        dz = (
            np.minimum(np.abs(zs[pos] - a[:, 2]), np.abs(zs[pos - 1] - a[:, 2]))
            if len(zs) > 1
            else np.abs(zs[0] - a[:, 2])
        )
        dh, _ = cKDTree(b[:, :2]).query(a[:, :2], k=1)
        floor = np.maximum(near, np.maximum(rest_to_rest_times(0.0, dz, limits), rest_to_rest_times(dh, 0.0, limits)))
        out = max(out, float(floor.max()))
    return out


def makespan_bound(starts, slots, limits: Limits, upper_s: float = math.inf) -> MakespanBound:
    """The lower bound on the stage's duration for UAVs at ``starts`` (N, 3) and ``slots`` (M, 3) (module
    docstring): every slot filled (M <= N) or every UAV on a slot (M > N). ``upper_s`` (e.g. the longest flight
    of any known assignment) narrows the search."""
    starts = np.asarray(starts, dtype=float)
    slots = np.asarray(slots, dtype=float)
    n = len(starts)
    if n == 0:
        return MakespanBound(0.0, True)
    if n <= EXACT_MAX_N and len(slots) <= EXACT_MAX_N:
        return MakespanBound(_bottleneck(_times(starts, slots, limits), upper_s), True)
    return MakespanBound(_relaxed(starts, slots, limits), False)
