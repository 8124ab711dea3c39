"""Piecewise-polynomial trajectories (``segments.csv``): the exact minimum separation, with shared straight runs
checked as segments (the package docstring, Polynomial trajectories)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import MAX_SUBINTERVALS, poly_closest_approach, real_roots_unit
from ..trajectory import DEGREE, Trajectory, _end_values, taylor_shift
from .linear import _closest_gap, _static_min, synchronous_closest
from .report import TOLERANCE_M, SeparationResult

__all__ = ["ALL_PAIRS_MAX", "SHARED_TOL_M", "min_separation_trajectory"]

ALL_PAIRS_MAX = 20_000
"""Up to this many pairs (200 UAVs) pairs are checked exactly over whole pieces without a broad phase: every
pair in the first piece, then only pairs with a UAV moving in the piece (two UAVs at rest keep the distance they
had at the piece's start, which the piece before checked). Beyond, the broad phase below picks the candidates.
Both are exact; this one is faster for small fleets and for plans that move a few UAVs at a time."""


ALL_PAIR_PIECES_MAX = 400_000
"""The pair-by-pair check is also limited to this many (pair, moving piece) tests: a replayed fleet whose UAVs
start at their own instants has a shared breakpoint wherever any UAV changes its motion (thousands of short
pieces), and then the windowed broad phase (:func:`_window_candidates`) is far cheaper, and as exact."""

CELLS_PER_WINDOW = 256
"""At most this many cells (pieces, or sub-intervals of a long piece) share one broad-phase window."""


def _reach(c, w):
    """(N, C) how far each cubic ``c`` (N, C, 4, 3) can stray from its start over [0, w] (C,): |c1| w + |c2| w^2
    + |c3| w^3 (the triangle inequality on the power basis)."""
    sq = np.einsum("nkda,nkda->nkd", c[:, :, 1:], c[:, :, 1:])
    return np.sqrt(sq[:, :, 0]) * w + np.sqrt(sq[:, :, 1]) * w**2 + np.sqrt(sq[:, :, 2]) * w**3


def _cells(traj: Trajectory, pieces, step: float):
    """The broad phase's cells: each piece of ``pieces`` whole, or cut into sub-intervals in which no UAV strays
    more than about ``step`` (at most ``MAX_SUBINTERVALS``). Returns ``(piece, offset_s, width_s, reach_m)`` per
    cell, ``reach_m`` a bound of the farthest any UAV moves in the cell."""
    h = traj.durations_s[pieces]
    reach = np.empty(len(pieces))
    size = max(1, 1_000_000 // traj.n_uavs)
    for a in range(0, len(pieces), size):  # in chunks: no copy of the whole coefficient array
        reach[a : a + size] = _reach(traj.coeffs[:, pieces[a : a + size]], h[a : a + size]).max(axis=0)
    m = np.minimum(MAX_SUBINTERVALS, np.maximum(1, np.ceil(reach / step))).astype(np.int64)
    piece = np.repeat(pieces, m)
    first = np.repeat(np.cumsum(m) - m, m)
    q = np.arange(len(piece)) - first
    width = np.repeat(h / m, m)
    return piece, q * width, width, np.repeat(reach / m, m)


def _window_candidates(traj: Trajectory, pieces, safe: float, step: float, margins=None):
    """The windowed broad phase: ``(piece, i, j)`` arrays, sorted by piece and then pair (i < j), of every pair
    and piece among ``pieces`` in which the pair can come within max(U, safe) (minus its margins), U an upper
    bound of the minimum (exact distances of pairs at instants: each window's and each cell's start).

    The pieces are cut into cells (:func:`_cells`) and consecutive cells grouped into windows in which no UAV
    moves more than about ``step``. In a cell a UAV stays within its reach (:func:`_reach`) of where the cell
    starts; in a window, within the sum of its cells' reaches of where the window starts. A cKDTree over the
    window's start positions and those balls give the window's candidate pairs; per cell a candidate is kept
    where its two cell balls come within max(U, safe) (+ ``TOLERANCE_M``). A pair and piece left out is farther
    apart than that throughout the piece. Without margins, a piece in which both UAVs of a pair are at rest is
    left out too unless it is the first of ``pieces`` (the pair keeps the distance it had at the piece's start,
    which the piece before checked), as the pair-by-pair check does."""
    n = traj.n_uavs
    pieces = np.asarray(pieces, dtype=np.int64)
    empty = (np.zeros(0, np.int64),) * 3
    if len(pieces) == 0:
        return empty
    step = step if step > 0 else 1.0  # a safe distance of 0: any window length is sound
    piece, off, width, reach = _cells(traj, pieces, step)
    cap = max(1, min(CELLS_PER_WINDOW, 1_000_000 // n))
    window = np.floor(np.cumsum(reach) / step).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, window[1:] != window[:-1]])
    bounds = []
    for a, b in zip(starts.tolist(), np.r_[starts[1:], len(piece)].tolist()):
        bounds += [(x, min(x + cap, b)) for x in range(a, b, cap)]
    marg = None if margins is None else np.asarray(margins, dtype=float)
    first_piece = pieces[0]
    upper = math.inf
    keys = []
    for a, b in bounds:
        kc, o = piece[a:b], off[a:b]
        cq = traj.coeffs[:, kc]  # (N, C, 4, 3)
        if np.any(o > 0):  # sub-intervals of a long piece: their polynomials from their own start
            cq = taylor_shift(cq, np.broadcast_to(o[None, :], cq.shape[:2]))
        start = cq[:, :, 0]  # (N, C, 3)
        rc = _reach(cq, width[a:b])  # (N, C)
        mc = None if marg is None else marg[:, kc]  # (N, C)
        rw = rc.sum(axis=1)
        wm = np.zeros(n) if mc is None else mc.max(axis=1)
        tree = cKDTree(start[:, 0])
        d0, j0 = tree.query(start[:, 0], k=2, workers=-1)  # the closest pair at the window's start: an upper bound
        v0 = d0[:, 1] if mc is None else d0[:, 1] - mc[:, 0] - mc[j0[:, 1], 0]
        upper = min(upper, float(v0.min()))
        reach_m = max(upper, safe)
        radius = reach_m + 2 * float(rw.max()) + 2 * float(wm.max()) + TOLERANCE_M
        pairs = tree.query_pairs(radius, output_type="ndarray")
        if len(pairs) == 0:
            continue
        i, j = pairs[:, 0], pairs[:, 1]
        gap = np.linalg.norm(start[i, 0] - start[j, 0], axis=1)
        near = gap - rw[i] - rw[j] - wm[i] - wm[j] <= reach_m + TOLERANCE_M
        i, j = i[near], j[near]
        if len(i) == 0:
            continue
        size = max(1, 2_000_000 // len(kc))  # candidates at a time: (P, C, 3) arrays of bounded size

        def at_starts(ii, jj):  # exact distances at every cell's start (minus margins): (P, C)
            d = np.linalg.norm(start[ii] - start[jj], axis=2)
            return d if mc is None else d - mc[ii] - mc[jj]

        # the candidates' distances at every cell's start tighten U; then each cell's balls decide
        for q in range(0, len(i), size):
            upper = min(upper, float(at_starts(i[q : q + size], j[q : q + size]).min()))
        reach_m = max(upper, safe)
        # both at rest (the pair-by-pair check's test): the distance the piece before ended with
        mv = None if mc is not None else np.abs(cq[:, :, 1:]).max(axis=(2, 3)) > 0
        for q in range(0, len(i), size):
            ii, jj = i[q : q + size], j[q : q + size]
            keep = at_starts(ii, jj) - rc[ii] - rc[jj] <= reach_m + TOLERANCE_M
            if mv is not None:
                keep &= mv[ii] | mv[jj] | (kc == first_piece)[None, :]
            p, c = np.nonzero(keep)
            if len(p):
                keys.append((kc[c] * n + ii[p]) * n + jj[p])
    if not keys:
        return empty
    key = np.unique(np.concatenate(keys))
    return key // (n * n), (key // n) % n, key % n


def _exact_candidates(traj: Trajectory, candidates, safe: float, best, viol, margins=None):
    """Each candidate's exact minimum over its piece (``candidates`` = (piece, i, j) arrays;
    :func:`poly_closest_approach`, the pair-by-pair check's kernel), folded into ``best`` and ``viol`` piece by piece
    in time order, pairs in order within a piece, with the pair-by-pair check's rule (the smallest; at equal
    distance, within 1e-12 m, the earliest)."""
    k, i, j = candidates
    if len(k) == 0:
        return
    chunk = 200_000  # pair-pieces per call of the kernel
    h = traj.durations_s
    dist = np.empty(len(k))
    tau = np.empty(len(k))
    for a in range(0, len(k), chunk):
        s = slice(a, a + chunk)
        dist[s], tau[s] = poly_closest_approach(traj.coeffs[i[s], k[s]] - traj.coeffs[j[s], k[s]], h[k[s]])
    if margins is not None:
        m = np.asarray(margins, dtype=float)
        dist = dist - m[i, k] - m[j, k]
    ts = traj.times_s[k] + tau
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    mins = np.minimum.reduceat(dist, starts)
    ends = np.r_[starts[1:], len(k)]
    for a, b, dmin in zip(starts.tolist(), ends.tolist(), mins.tolist()):
        if dmin > best[0] + 1e-12:
            continue
        w = a + int(np.argmin(dist[a:b]))
        if dist[w] < best[0] - 1e-12 or (abs(dist[w] - best[0]) <= 1e-12 and ts[w] < best[2]):
            best[:] = [float(dist[w]), (int(i[w]), int(j[w])), float(ts[w])]
    for q in np.flatnonzero(dist < safe - TOLERANCE_M):
        key = (int(i[q]), int(j[q]))
        if key not in viol or dist[q] < viol[key][0]:
            viol[key] = (float(dist[q]), float(ts[q]))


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


COMPILED_FIT_MIN_UAVS = 1000
"""From this many UAVs :func:`_fit_run` bounds each piece's residual with the numba kernel
(:mod:`._shared_kernels`, numba installed): the same figure bit for bit (0.38 s of 0.56 s CPU of the shared runs'
search at 16,000 UAVs, ``16000:479:11``, was that residual's numpy temporaries)."""


def _compiled_fit_error():
    """:func:`._shared_kernels.fit_error`, or None without numba."""
    try:
        from ._shared_kernels import fit_error
    except ImportError:
        return None
    return fit_error


def _fit_run(traj: Trajectory, k0: int, k1: int, X, x0: int = 0) -> _SharedRun | None:
    """The shared form of pieces k0 .. k1 - 1 if it reproduces them within ``SHARED_TOL_M``, else None. ``X``
    holds the positions at the breakpoints from ``x0`` on."""
    h = traj.durations_s
    P = X[:, k0 - x0]
    disp = X[:, k0 - x0 + 1 : k1 - x0 + 1] - X[:, k0 - x0 : k1 - x0]  # (N, pieces, 3)
    D = disp[:, int(np.argmax((disp**2).sum(axis=(0, 2))))]  # the piece that moves the most sets the direction
    dd = float((D * D).sum())
    dmax = float(np.linalg.norm(D, axis=1).max())
    S = np.zeros((k1 - k0, DEGREE + 1))
    kernel = _compiled_fit_error() if traj.n_uavs >= COMPILED_FIT_MIN_UAVS else None
    for q, k in enumerate(range(k0, k1)):
        c = traj.coeffs[:, k].copy()  # (N, 4, 3)
        c[:, 0] -= P
        if dd > 0:
            S[q] = np.einsum("nmd,nd->m", c, D) / dd
        h_powers = h[k] ** np.arange(DEGREE + 1)
        if kernel is not None:  # the same bound, without the (N, 4, 3) temporaries
            worst = kernel(traj.coeffs[:, k], P, S[q], D, h_powers)
        else:
            err = np.linalg.norm(c - S[q][None, :, None] * D[:, None, :], axis=2)  # (N, 4)
            worst = float((err * h_powers[None, :]).sum(axis=1).max())
        if worst > SHARED_TOL_M:
            return None
        # S continuous from piece to piece (a jump would skip part of the segment checked below)
        if q and abs(S[q][0] - float(np.polyval(S[q - 1][::-1], h[k - 1]))) * dmax > SHARED_TOL_M:
            return None
    return _SharedRun(k0, k1, P, D, S)


def _maybe_shared(traj: Trajectory) -> np.ndarray:
    """(K,) bool: the pieces that can be one shared straight motion on their own. A necessary condition, cheap
    for thousands of pieces: the motion coefficients of degree d = 1..3 (scaled by h^d, metres) are columns b_d of
    length 3N, and a shared motion makes them parallel up to what :func:`_fit_run` lets through, rho = sqrt(N)
    ``SHARED_TOL_M`` per column: |b_d ^ b_e| <= rho (|b_d| + |b_e| + 3 rho); twice that, plus 1e-7 |b_d| |b_e|
    for the round-off of the Gram matrix, is allowed. A piece left out is checked polynomially instead."""
    n, K = traj.n_uavs, traj.n_pieces
    h = traj.durations_s
    rho = math.sqrt(n) * SHARED_TOL_M
    out = np.ones(K, dtype=bool)
    size = max(1, 2_000_000 // max(n, 1))
    for a in range(0, K, size):
        hk = h[a : a + size]
        cols = traj.coeffs[:, a : a + size, 1:].transpose(1, 2, 0, 3).reshape(len(hk), DEGREE, -1)  # (k, 3, 3N)
        powers = hk[:, None] ** np.arange(1, DEGREE + 1)  # the columns in metres: b_d = c_d h^d
        g = (cols @ cols.transpose(0, 2, 1)) * powers[:, :, None] * powers[:, None, :]  # (k, 3, 3) Gram matrices
        norm = np.sqrt(np.maximum(np.diagonal(g, axis1=1, axis2=2), 0.0))  # (k, 3)
        ok = np.ones(len(hk), dtype=bool)
        for d, e in ((0, 1), (0, 2), (1, 2)):
            wedge = np.sqrt(np.maximum(g[:, d, d] * g[:, e, e] - g[:, d, e] ** 2, 0.0))
            allow = 2 * rho * (norm[:, d] + norm[:, e] + 3 * rho) + 1e-7 * norm[:, d] * norm[:, e]
            ok &= wedge <= allow
        out[a : a + size] = ok
    return out


def _shared_runs(traj: Trajectory) -> list[_SharedRun]:
    """Maximal runs of consecutive pieces that are one shared straight motion (``_SharedRun``): found from the
    coefficients alone -- each piece's displacement parallel to the run's, with one common ratio for all UAVs --
    and then fitted and checked piece by piece, within the stretches of pieces that can be shared at all
    (:func:`_maybe_shared`). A shared time law per phase (the planner's default) gives one run per phase."""
    K = traj.n_pieces
    if K == 0:
        return []
    possible = _maybe_shared(traj)
    edges = np.flatnonzero(np.diff(np.r_[0, possible.astype(np.int8), 0]))
    runs = []
    for s0, s1 in zip(edges[::2].tolist(), edges[1::2].tolist()):  # a stretch of possible pieces s0 .. s1 - 1
        c = traj.coeffs[:, s0:s1]
        X = np.concatenate([c[:, :, 0], _end_values(c[:, -1:], traj.durations_s[s1 - 1 : s1])], axis=1)
        disp = X[:, 1:] - X[:, :-1]
        k0 = s0
        while k0 < s1:
            ref = disp[:, k0 - s0]
            k1 = k0 + 1
            while k1 < s1:
                nxt = disp[:, k1 - s0]
                rr = float((ref * ref).sum())
                beta = float((nxt * ref).sum()) / rr if rr > 0 else 0.0
                if rr > 0 and float(np.linalg.norm(nxt - beta * ref, axis=1).max()) > SHARED_TOL_M:
                    break
                if rr == 0:
                    ref = nxt
                k1 += 1
            run = _fit_run(traj, k0, k1, X, s0)
            if run is None and k1 - k0 > 1:  # the pieces are parallel but not one law: fit them one by one
                run = _fit_run(traj, k0, k0 + 1, X, s0)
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

    Every other piece is one polynomial per UAV. A small fleet over few pieces (``ALL_PAIRS_MAX`` pairs,
    ``ALL_PAIR_PIECES_MAX`` pair-piece tests) is checked pair by pair; otherwise a windowed broad phase
    (:func:`_window_candidates`: per window of consecutive pieces, or of sub-intervals of a long one, each UAV's
    motion bounded by balls around where it starts, a cKDTree, then each piece's balls) picks every pair and piece
    that can come within max(U, d_safe), U an upper bound of the minimum (exact distances at instants), and
    :func:`~formation4d.geometry.poly_closest_approach` gives each its exact minimum -- the pair-by-pair kernel,
    folded in the same order, so over whole pieces the answer is the pair-by-pair check's bit for bit. Pairs
    left out are provably farther apart than the minimum found, so the minimum, its pair and its instant are
    exact (to float round-off), and every pair closer than the safe distance is found.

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
    positive = np.flatnonzero(h > 0)
    pair_by_pair = n * (n - 1) // 2 <= ALL_PAIRS_MAX and n * (n - 1) // 2 * len(positive) <= ALL_PAIR_PIECES_MAX
    if pair_by_pair:  # a small fleet: pair by pair over whole pieces, no broad phase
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
    if not pair_by_pair:
        covered = np.zeros(traj.n_pieces, dtype=bool)
        if n * (n - 1) // 2 > ALL_PAIRS_MAX and margins_m is None:
            # runs of one shared straight motion P + S(t) D: the relative positions a pair takes are exactly
            # those of the segment from S = min S to S = max S, so the linear closest approach is exact there
            ended = None  # the piece at which the last run ended
            for run in _shared_runs(traj):
                lo, hi = run.range(h)
                a, b = run.P + lo * run.D, run.P + hi * run.D
                if run.k0 == ended:
                    # it starts where the last run ended: that run's candidates held the closest pair of that
                    # instant (or something closer), so best[0] is already at most its distance there (to the
                    # runs' fit, SHARED_TOL_M); only the end's closest pair is new (half the k-d trees)
                    pairs, dist, frac = synchronous_closest(
                        a, b, safe, min(best[0], _closest_gap(b)), max_step_m, ends_in_upper=True
                    )
                else:
                    pairs, dist, frac = synchronous_closest(a, b, safe, best[0], max_step_m)
                ended = run.k1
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
        todo = positive[~covered[positive]]
        _exact_candidates(traj, _window_candidates(traj, todo, safe, step, margins_m), safe, best, viol, margins_m)
    d, (i, j), t = best
    worst = sorted(((v[0], key, v[1]) for key, v in viol.items()))[:20]
    return SeparationResult(
        d, (i + 1, j + 1), t, len(viol), tuple((key[0] + 1, key[1] + 1, dd, tt) for dd, key, tt in worst)
    )
