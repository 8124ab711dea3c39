"""Piecewise-polynomial trajectories (``segments.csv``): the exact minimum separation, with shared straight runs
checked as segments (the package docstring, Polynomial trajectories)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import MAX_SUBINTERVALS, poly_closest_approach, real_roots_unit
from ..trajectory import DEGREE, Trajectory, taylor_shift
from .linear import _static_min, synchronous_closest
from .report import TOLERANCE_M, SeparationResult

__all__ = ["ALL_PAIRS_MAX", "SHARED_TOL_M", "min_separation_trajectory"]

ALL_PAIRS_MAX = 20_000
"""Up to this many pairs (200 UAVs) pairs are checked exactly over whole pieces without a broad phase: every
pair in the first piece, then only pairs with a UAV moving in the piece (two UAVs at rest keep the distance they
had at the piece's start, which the piece before checked). Beyond, the broad phase below picks the candidates.
Both are exact; this one is faster for small fleets and for plans that move a few UAVs at a time."""


def _bezier_radius(c, w):
    """Bounding spheres of cubic pieces over [0, w]: centres (the point at w / 2) and radii (the farthest
    Bezier control point from it; the curve lies in the control points' convex hull). ``c`` (N, 4, 3)."""
    b = c * (w ** np.arange(4))[None, :, None]
    ctrl = np.stack([b[:, 0], b[:, 0] + b[:, 1] / 3, b[:, 0] + 2 * b[:, 1] / 3 + b[:, 2] / 3, b.sum(axis=1)], axis=1)
    centre = b[:, 0] + 0.5 * b[:, 1] + 0.25 * b[:, 2] + 0.125 * b[:, 3]
    return centre, np.linalg.norm(ctrl - centre[:, None], axis=2).max(axis=1)


SHARED_TOL_M = 1e-9
"""A run of pieces counts as one shared straight motion (below) when the fitted form reproduces every UAV's
polynomial within this many metres at every instant (float round-off of the planner's products is ~1e-12 m)."""


@dataclass(frozen=True)
class _SharedRun:
    """Pieces ``k0 .. k1 - 1`` over which every UAV i is at ``P[i] + S(t) D[i]``, one scalar law S for all:
    ``S`` (k1 - k0, 4) its cubic coefficients per piece (in the time since the piece's start)."""

    k0: int
    k1: int
    P: np.ndarray
    D: np.ndarray
    S: np.ndarray

    def range(self, h):
        """The smallest and largest value S takes (ends of pieces and the real roots of S' inside them)."""
        vals = []
        for row, hk in zip(self.S, h[self.k0 : self.k1]):
            taus = [0.0, hk]
            crit = real_roots_unit(np.array([[row[1] * hk, 2 * row[2] * hk * hk, 3 * row[3] * hk**3]]))[0]
            taus += [float(u) * hk for u in crit if not np.isnan(u)]
            vals += [row[0] + row[1] * t + row[2] * t * t + row[3] * t**3 for t in taus]
        return min(vals), max(vals)

    def first_time(self, value, times_s, h):
        """The earliest instant in the run at which S equals each of ``value`` (M,) (within round-off)."""
        value = np.asarray(value, dtype=float)
        out = np.full(len(value), np.nan)
        for q, (row, hk) in enumerate(zip(self.S, h[self.k0 : self.k1])):
            todo = np.flatnonzero(np.isnan(out))
            if len(todo) == 0:
                break
            c = np.column_stack(
                [
                    np.full(len(todo), row[0]) - value[todo],
                    np.full(len(todo), row[1] * hk),
                    np.full(len(todo), row[2] * hk * hk),
                    np.full(len(todo), row[3] * hk**3),
                ]
            )
            r = real_roots_unit(c)
            first = np.nanmin(np.where(np.isnan(r), np.inf, r), axis=1)
            hit = np.isfinite(first)
            out[todo[hit]] = times_s[self.k0 + q] + first[hit] * hk
        # round-off at a piece's end (no root found): the breakpoint where S is nearest
        if np.isnan(out).any():
            ends = np.array([row[0] for row in self.S] + [float(np.polyval(self.S[-1][::-1], h[self.k1 - 1]))])
            miss = np.flatnonzero(np.isnan(out))
            out[miss] = times_s[self.k0 + np.argmin(np.abs(ends[None, :] - value[miss, None]), axis=1)]
        return out


def _fit_run(traj: Trajectory, k0: int, k1: int, X) -> _SharedRun | None:
    """The shared form of pieces k0 .. k1 - 1 if it reproduces them within ``SHARED_TOL_M``, else None."""
    h = traj.durations_s
    P = X[:, k0]
    disp = X[:, k0 + 1 : k1 + 1] - X[:, k0:k1]  # (N, pieces, 3)
    D = disp[:, int(np.argmax((disp**2).sum(axis=(0, 2))))]  # the piece that moves the most sets the direction
    dd = float((D * D).sum())
    dmax = float(np.linalg.norm(D, axis=1).max())
    S = np.zeros((k1 - k0, DEGREE + 1))
    for q, k in enumerate(range(k0, k1)):
        c = traj.coeffs[:, k].copy()  # (N, 4, 3)
        c[:, 0] -= P
        if dd > 0:
            S[q] = np.einsum("nmd,nd->m", c, D) / dd
        err = np.linalg.norm(c - S[q][None, :, None] * D[:, None, :], axis=2)  # (N, 4)
        if float((err * (h[k] ** np.arange(DEGREE + 1))[None, :]).sum(axis=1).max()) > SHARED_TOL_M:
            return None
        # S continuous from piece to piece (a jump would skip part of the segment checked below)
        if q and abs(S[q][0] - float(np.polyval(S[q - 1][::-1], h[k - 1]))) * dmax > SHARED_TOL_M:
            return None
    return _SharedRun(k0, k1, P, D, S)


def _shared_runs(traj: Trajectory) -> list[_SharedRun]:
    """Maximal runs of consecutive pieces that are one shared straight motion (``_SharedRun``): found from the
    coefficients alone -- each piece's displacement parallel to the run's, with one common ratio for all UAVs --
    and then fitted and checked piece by piece. A shared time law per phase (the planner's default) gives one
    run per phase."""
    K = traj.n_pieces
    if K == 0:
        return []
    X = traj.at_breaks()
    disp = X[:, 1:] - X[:, :-1]
    runs, k0 = [], 0
    while k0 < K:
        ref = disp[:, k0]
        k1 = k0 + 1
        while k1 < K:
            nxt = disp[:, k1]
            rr = float((ref * ref).sum())
            beta = float((nxt * ref).sum()) / rr if rr > 0 else 0.0
            if rr > 0 and float(np.linalg.norm(nxt - beta * ref, axis=1).max()) > SHARED_TOL_M:
                break
            if rr == 0:
                ref = nxt
            k1 += 1
        run = _fit_run(traj, k0, k1, X)
        if run is None and k1 - k0 > 1:  # the pieces are parallel but not one law: fit them one by one
            run = _fit_run(traj, k0, k0 + 1, X)
            k1 = k0 + 1
        if run is not None:
            runs.append(run)
        k0 = k1
    return runs


def min_separation_trajectory(
    traj: Trajectory, safe_distance_m: float, max_step_m: float | None = None, margins_m=None
) -> SeparationResult:
    """Exact minimum pairwise distance of a piecewise-polynomial trajectory.

    Runs of one shared straight motion (``P_i + S(t) D_i`` for all UAVs, found by :func:`_shared_runs` from the
    coefficients and reproduced within ``SHARED_TOL_M``) are checked as the segment ``P + S_min D -> P + S_max D``
    with :func:`synchronous_closest`: S is continuous, so a pair's relative position takes exactly the values
    of that segment, and the closest approach's instant is the first at which S reaches the minimising value.

    Every other piece is one polynomial per UAV. It is cut into sub-intervals in which no UAV strays more than about
    one safe distance (at most ``MAX_SUBINTERVALS``); per sub-interval each UAV's arc lies in a ball (centre:
    its position at the middle; radius: the farthest of its Bezier control points), a cKDTree over the centres
    yields every pair whose balls come within max(U, d_safe) (U = the smallest centre distance, an upper bound
    of the minimum there), and :func:`~formation4d.geometry.poly_closest_approach` gives each such pair's exact
    minimum. Pairs left out are provably farther apart than the minimum found, so the minimum, its pair and its
    instant are exact (to float round-off), and every pair closer than the safe distance is found.

    ``margins_m`` (N, K), if given, is subtracted per UAV and piece: the result is then the minimum over pairs and
    instants of distance - m_i - m_j (what :func:`timing_margins` uses), found just as exactly.
    """
    n = traj.n_uavs
    if n < 2:
        return SeparationResult(math.inf, (0, 0), 0.0, 0)
    safe = float(safe_distance_m)
    step = float(max_step_m or safe)
    best = [math.inf, (0, 0), 0.0]
    viol: dict[tuple[int, int], tuple[float, float]] = {}
    h = traj.durations_s
    if traj.n_pieces == 0 or not np.any(h > 0):
        p = traj.at_breaks()[:, 0] if traj.n_pieces else traj.coeffs[:, 0, 0]
        d, (i, j), pairs = _static_min(p, safe)
        best = [d, (i, j), float(traj.times_s[0])]
        for a, b in pairs:
            viol[(int(a), int(b))] = (float(np.linalg.norm(p[a] - p[b])), float(traj.times_s[0]))
    if n * (n - 1) // 2 <= ALL_PAIRS_MAX:  # a small fleet: pair by pair over whole pieces, no broad phase
        ii, jj = np.triu_indices(n, 1)
        moving = np.abs(traj.coeffs[:, :, 1:]).max(axis=(2, 3)) > 0  # (N, K)
        pending = []  # (piece, pair indices into ii/jj)
        for k in np.flatnonzero(h > 0):
            if margins_m is not None or not pending:  # every pair once; margins change per piece
                sel = np.arange(len(ii))
            else:  # a pair of UAVs both at rest keeps the distance it had at the piece's start, checked before
                sel = np.flatnonzero(moving[ii, k] | moving[jj, k])
            if len(sel):
                pending.append((k, sel))
        for k, sel in pending:
            pi, pj = ii[sel], jj[sel]
            dist, tau = poly_closest_approach(traj.coeffs[pi, k] - traj.coeffs[pj, k], h[k])
            if margins_m is not None:
                m = np.asarray(margins_m, dtype=float)[:, k]
                dist = dist - m[pi] - m[pj]
            ts = traj.times_s[k] + tau
            w = int(np.argmin(dist))
            if dist[w] < best[0] - 1e-12 or (abs(dist[w] - best[0]) <= 1e-12 and ts[w] < best[2]):
                best = [float(dist[w]), (int(pi[w]), int(pj[w])), float(ts[w])]
            for q in np.flatnonzero(dist < safe - TOLERANCE_M):
                key = (int(pi[q]), int(pj[q]))
                if key not in viol or dist[q] < viol[key][0]:
                    viol[key] = (float(dist[q]), float(ts[q]))
    covered = np.zeros(traj.n_pieces, dtype=bool)
    if n * (n - 1) // 2 > ALL_PAIRS_MAX and margins_m is None:
        # runs of one shared straight motion P + S(t) D: the relative positions a pair takes are exactly those
        # of the segment from S = min S to S = max S, so the linear closest approach is exact there
        for run in _shared_runs(traj):
            lo, hi = run.range(h)
            pairs, dist, frac = synchronous_closest(run.P + lo * run.D, run.P + hi * run.D, safe, best[0], max_step_m)
            covered[run.k0 : run.k1] = True
            if len(pairs) == 0:
                continue
            w = int(np.argmin(dist))
            bad = np.flatnonzero(dist < safe - TOLERANCE_M)
            want = np.concatenate([[w], bad])
            ts = run.first_time(lo + frac[want] * (hi - lo), traj.times_s, h)
            if dist[w] < best[0] - 1e-12 or (abs(dist[w] - best[0]) <= 1e-12 and ts[0] < best[2]):
                best = [float(dist[w]), (int(pairs[w, 0]), int(pairs[w, 1])), float(ts[0])]
            for q, t in zip(bad, ts[1:]):
                key = (int(pairs[q, 0]), int(pairs[q, 1]))
                if key not in viol or dist[q] < viol[key][0]:
                    viol[key] = (float(dist[q]), float(t))
    for k in range(traj.n_pieces) if n * (n - 1) // 2 > ALL_PAIRS_MAX else ():
        if h[k] <= 0 or covered[k]:
            continue
        c = traj.coeffs[:, k]
        mk = None if margins_m is None else np.asarray(margins_m, dtype=float)[:, k]
        mmax = 0.0 if mk is None else float(mk.max())
        reach_bound = (
            np.linalg.norm(c[:, 1], axis=1) * h[k]
            + np.linalg.norm(c[:, 2], axis=1) * h[k] ** 2
            + np.linalg.norm(c[:, 3], axis=1) * h[k] ** 3
        )
        m = min(MAX_SUBINTERVALS, max(1, int(math.ceil(float(reach_bound.max()) / step))))
        w = h[k] / m
        for q in range(m):
            cq = taylor_shift(c, q * w) if q else c
            centre, rad = _bezier_radius(cq, w)
            tree = cKDTree(centre)
            dnn, _ = tree.query(centre, k=2)
            u = float(dnn[:, 1].min())
            reach = max(u, safe)
            pairs = tree.query_pairs(reach + 2 * float(rad.max()) + 2 * mmax, output_type="ndarray")
            if len(pairs) == 0:
                continue
            gap = np.linalg.norm(centre[pairs[:, 0]] - centre[pairs[:, 1]], axis=1)
            slack = reach + rad[pairs[:, 0]] + rad[pairs[:, 1]] + TOLERANCE_M
            if mk is not None:
                slack = slack + mk[pairs[:, 0]] + mk[pairs[:, 1]]
            pairs = pairs[gap <= slack]
            if len(pairs) == 0:
                continue
            dist, tau = poly_closest_approach(cq[pairs[:, 0]] - cq[pairs[:, 1]], w)
            if mk is not None:  # margins are constant per piece: the closest approach also minimises d - m_i - m_j
                dist = dist - mk[pairs[:, 0]] - mk[pairs[:, 1]]
            ts = traj.times_s[k] + q * w + tau
            wbest = int(np.argmin(dist))
            if dist[wbest] < best[0] - 1e-12 or (abs(dist[wbest] - best[0]) <= 1e-12 and ts[wbest] < best[2]):
                best = [
                    float(dist[wbest]),
                    tuple(sorted((int(pairs[wbest, 0]), int(pairs[wbest, 1])))),
                    float(ts[wbest]),
                ]
            bad = dist < safe - TOLERANCE_M
            for (i, j), d, t in zip(np.sort(pairs[bad], axis=1), dist[bad], ts[bad]):
                key = (int(i), int(j))
                if key not in viol or d < viol[key][0]:
                    viol[key] = (float(d), float(t))
    d, (i, j), t = best
    worst = sorted(((v[0], key, v[1]) for key, v in viol.items()))[:20]
    return SeparationResult(
        d, (i + 1, j + 1), t, len(viol), tuple((key[0] + 1, key[1] + 1, dd, tt) for dd, key, tt in worst)
    )
