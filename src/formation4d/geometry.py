"""Collision judgement (paper §3.2), vectorised over many pairs, and the spatial broad phase.

* :func:`segment_distance` -- spatial: the minimum distance between two 3D segments, time ignored, derived as
  the paper does: minimise f(k, y) = |H(k) - Q(y)|^2; if the stationary point has 0 <= k, y <= 1 it is the
  answer, otherwise the minimum is one of the four endpoint-to-segment distances. Parallel segments (no unique
  stationary point) and zero-length segments fall through to the endpoint distances, which are exact there.
* :func:`closest_approach` -- time-aware: two UAVs moving linearly over the *same* time interval; the minimum of
  |r0 + s dr| for s in [0, 1], in closed form.
* :func:`poly_closest_approach` -- time-aware for polynomial motion: the minimum of |r(tau)| over an interval for
  relative motion r of degree <= 3 (smooth, acceleration-limited trajectories), from the real roots of the
  derivative of |r|^2; in closed form when the relative motion stays on one line.
* :func:`candidate_pairs` / :func:`segment_pairs_within` -- a cKDTree broad phase so that only pairs that can be
  close are tested exactly.
* :func:`moving_candidates` / :func:`moving_pairs_within` -- the same for points moving synchronously along
  straight lines: a kinetic broad phase (one k-d tree over (start, end), node boxes interpolated over the
  motion), whose cost does not grow with the length of the motion where neighbours move together.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "point_segment_distance",
    "segment_distance",
    "closest_approach",
    "poly_closest_approach",
    "real_roots_unit",
    "candidate_pairs",
    "segment_pairs_within",
    "moving_candidates",
    "moving_pairs_within",
    "within_on",
    "MAX_SUBINTERVALS",
]

_EPS = 1e-12
MAX_SUBINTERVALS = 400
"""Broad phases cut one linear motion into at most this many pieces (more pieces: smaller search radius)."""


def point_segment_distance(p, a, b):
    """Distance from points ``p`` to segments ``a``-``b`` (all (..., 3)); zero-length segments allowed."""
    p, a, b = (np.asarray(v, dtype=float) for v in (p, a, b))
    ab = b - a
    L2 = np.einsum("...i,...i->...", ab, ab)
    t = np.einsum("...i,...i->...", p - a, ab) / np.where(L2 > _EPS, L2, 1.0)
    t = np.clip(np.where(L2 > _EPS, t, 0.0), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - p, axis=-1)


def segment_distance(m1, n1, c1, d1):
    """Minimum distance between segments M1N1 and C1D1 (arrays (..., 3)), the paper's way."""
    m1, n1, c1, d1 = (np.asarray(v, dtype=float) for v in (m1, n1, c1, d1))
    u = n1 - m1
    v = d1 - c1
    w = m1 - c1
    a = np.einsum("...i,...i->...", u, u)
    b = np.einsum("...i,...i->...", u, v)
    c = np.einsum("...i,...i->...", v, v)
    d = np.einsum("...i,...i->...", u, w)
    e = np.einsum("...i,...i->...", v, w)
    den = a * c - b * b
    ok = den > 1e-12 * np.maximum(a * c, _EPS)
    safe_den = np.where(ok, den, 1.0)
    k = (b * e - c * d) / safe_den  # df/dk = 0 and df/dy = 0
    y = (a * e - b * d) / safe_den
    interior = ok & (k >= 0) & (k <= 1) & (y >= 0) & (y <= 1)
    d_int = np.linalg.norm(w + k[..., None] * u - y[..., None] * v, axis=-1)
    d_end = np.minimum.reduce(
        [
            point_segment_distance(m1, c1, d1),
            point_segment_distance(n1, c1, d1),
            point_segment_distance(c1, m1, n1),
            point_segment_distance(d1, m1, n1),
        ]
    )
    return np.where(interior, np.minimum(d_int, d_end), d_end)


def closest_approach(p0, p1, q0, q1):
    """Closest approach of two points moving linearly p0->p1 and q0->q1 over the same interval.

    Returns ``(distance, s)`` with s in [0, 1] the fraction of the interval at which it occurs.
    """
    p0, p1, q0, q1 = (np.asarray(v, dtype=float) for v in (p0, p1, q0, q1))
    r0 = p0 - q0
    dr = (p1 - p0) - (q1 - q0)
    dd = np.einsum("...i,...i->...", dr, dr)
    s = -np.einsum("...i,...i->...", r0, dr) / np.where(dd > _EPS, dd, 1.0)
    s = np.clip(np.where(dd > _EPS, s, 0.0), 0.0, 1.0)
    dist = np.linalg.norm(r0 + s[..., None] * dr, axis=-1)
    return dist, s


def real_roots_unit(c: np.ndarray) -> np.ndarray:
    """Real roots in [0, 1] of many polynomials at once: ``c`` (P, D + 1) ascending power coefficients.

    Returns (P, D) with NaN where there is no root. Roots come from the eigenvalues of each polynomial's
    companion matrix (grouped by effective degree: coefficients below 1e-12 of the largest are dropped from the
    top), then two Newton steps on the full polynomial. Nearly real roots (|imag| <= 1e-6) count as real: an
    extra candidate instant costs nothing, a missed one could hide a minimum.
    """
    c = np.asarray(c, dtype=float)
    p, d1 = c.shape
    out = np.full((p, max(d1 - 1, 0)), np.nan)
    if p == 0 or d1 < 2:
        return out
    scale = np.abs(c).max(axis=1)
    nz = np.abs(c) > 1e-12 * scale[:, None]
    deg = np.where(nz.any(axis=1), d1 - 1 - np.argmax(nz[:, ::-1], axis=1), 0)
    for d in range(1, d1):
        sel = np.flatnonzero(deg == d)
        if len(sel) == 0:
            continue
        monic = c[sel, : d + 1] / c[sel, d : d + 1]
        if d == 1:
            roots = -monic[:, :1].astype(complex)
        elif d == 2:  # closed form: u^2 + b u + c0 (the common case: a shared profile's g'(u))
            b, c0 = monic[:, 1], monic[:, 0]
            disc = (b * b - 4 * c0).astype(complex)
            sq = np.sqrt(disc)
            roots = np.stack([(-b + sq) / 2, (-b - sq) / 2], axis=1)
        else:
            comp = np.zeros((len(sel), d, d))
            comp[:, 1:, :-1] = np.eye(d - 1)
            comp[:, :, -1] = -monic[:, :d]
            roots = np.linalg.eigvals(comp)
        real = np.abs(roots.imag) <= 1e-6 * (1.0 + np.abs(roots.real))
        r = np.where(real, roots.real, np.nan)
        cc = c[sel]
        for _ in range(2):  # Newton polish on the full polynomial
            f = np.zeros_like(r)
            df = np.zeros_like(r)
            for k in range(d1 - 1, -1, -1):
                df = df * r + f
                f = f * r + cc[:, k : k + 1]
            step = np.where(np.abs(df) > 0, f / np.where(np.abs(df) > 0, df, 1.0), 0.0)
            r = np.where(np.abs(step) < 1e-3, r - step, r)
        r = np.where((r >= -1e-9) & (r <= 1 + 1e-9), np.clip(r, 0.0, 1.0), np.nan)
        out[sel, :d] = r
    return out


def _poly_eval(c, u):
    """Evaluate vector polynomials ``c`` (P, D + 1, 3) at ``u`` (P, M): (P, M, 3)."""
    out = np.zeros(u.shape + (c.shape[-1],))
    for k in range(c.shape[1] - 1, -1, -1):
        out = out * u[..., None] + c[:, k][:, None, :]
    return out


def poly_closest_approach(r_coeffs, h_s):
    """Closest approach over tau in [0, h] of relative motions r(tau) = sum_d r_coeffs[:, d] tau^d.

    ``r_coeffs`` is (P, D + 1, 3) (D <= 3), ``h_s`` (P,) or a scalar. Returns ``(distance (P,), tau (P,))``.
    The interval is first mapped to u in [0, 1]. When every coefficient of degree >= 1 is parallel to one
    direction e (the pair follows one shared time law, or one UAV hovers), r = r0 + g(u) e with a scalar g, and
    the minimum is the closed-form minimum over the range of g (from g's critical points). Otherwise the
    candidates are u = 0, 1 and the real roots in (0, 1) of d|r|^2/du (degree <= 2D - 1).
    """
    rc = np.asarray(r_coeffs, dtype=float)
    p, d1, _ = rc.shape
    h = np.broadcast_to(np.asarray(h_s, dtype=float), (p,))
    if p == 0:
        return np.zeros(0), np.zeros(0)
    a = rc * (h[:, None] ** np.arange(d1))[:, :, None]  # coefficients in u
    hi = a[:, 1:]
    norms = np.linalg.norm(hi, axis=2)  # (P, D)
    big = np.argmax(norms, axis=1)
    e = hi[np.arange(p), big]
    ee = np.einsum("pi,pi->p", e, e)
    cross = np.linalg.norm(np.cross(hi, e[:, None, :]), axis=2)
    collinear = (ee == 0) | np.all(cross <= 1e-10 * norms * np.sqrt(ee)[:, None] + 1e-300, axis=1)
    dist = np.empty(p)
    u_best = np.zeros(p)
    # --- collinear: r = r0 + g(u) e
    ci = np.flatnonzero(collinear)
    if len(ci):
        r0 = a[ci, 0]
        e_c = e[ci]
        ee_c = ee[ci]
        g = np.zeros((len(ci), d1))
        g[:, 1:] = np.einsum("pdi,pi->pd", hi[ci], e_c) / np.where(ee_c > 0, ee_c, 1.0)[:, None]
        dg = g[:, 1:] * np.arange(1, d1)  # g'(u) coefficients
        cand = np.concatenate([np.zeros((len(ci), 1)), np.ones((len(ci), 1)), real_roots_unit(dg)], axis=1)
        cand_g = np.where(np.isnan(cand), np.nan, 0.0)
        uu = np.nan_to_num(cand)
        for k in range(d1 - 1, -1, -1):
            cand_g = cand_g * uu + g[:, k : k + 1]
        cand_g = np.where(np.isnan(cand), np.nan, cand_g)
        gmin, gmax = np.nanmin(cand_g, axis=1), np.nanmax(cand_g, axis=1)
        gstar = np.clip(-np.einsum("pi,pi->p", r0, e_c) / np.where(ee_c > 0, ee_c, 1.0), gmin, gmax)
        dist[ci] = np.linalg.norm(r0 + gstar[:, None] * e_c, axis=1)
        # the instant: where g(u) = g*: the first root in [0, 1] of g(u) - g*
        shifted = g.copy()
        shifted[:, 0] -= gstar
        roots = real_roots_unit(shifted)
        at_end = np.isclose(cand_g, gstar[:, None], rtol=0, atol=1e-12 * (1 + np.abs(gstar))[:, None])
        end_u = np.where(at_end, cand, np.nan)
        both = np.concatenate([roots, end_u], axis=1)
        u_c = np.nanmin(np.where(np.isnan(both), np.inf, both), axis=1)
        u_best[ci] = np.where(np.isfinite(u_c), u_c, 0.0)
    # --- general: roots of d|r|^2/du
    gi = np.flatnonzero(~collinear)
    if len(gi):
        ag = a[gi]
        deg = 2 * (d1 - 1)
        df = np.zeros((len(gi), deg))
        for pp in range(d1):
            for q in range(1, d1):
                df[:, pp + q - 1] += q * np.einsum("pi,pi->p", ag[:, pp], ag[:, q])
        cand = np.concatenate([np.zeros((len(gi), 1)), np.ones((len(gi), 1)), real_roots_unit(df)], axis=1)
        vals = np.linalg.norm(_poly_eval(ag, np.nan_to_num(cand)), axis=2)
        vals = np.where(np.isnan(cand), np.inf, vals)
        k = np.argmin(vals, axis=1)
        dist[gi] = vals[np.arange(len(gi)), k]
        u_best[gi] = cand[np.arange(len(gi)), k]
    return dist, u_best * h


def _unique_pairs(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """Distinct unordered pairs (i < j, i != j) as an (M, 2) array, via 1-D keys (much faster than rows)."""
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    keep = lo != hi
    key = np.unique(lo[keep].astype(np.int64) * n + hi[keep])
    return np.column_stack([key // n, key % n])


def candidate_pairs(points: np.ndarray, radius: float) -> np.ndarray:
    """All pairs (i < j) of ``points`` (N, D) closer than ``radius``, as an (M, 2) int array."""
    if len(points) < 2:
        return np.empty((0, 2), dtype=np.int64)
    return cKDTree(points).query_pairs(radius, output_type="ndarray").astype(np.int64)


def segment_pairs_within(a: np.ndarray, b: np.ndarray, radius_m: float, chunk_m: float | None = None):
    """Pairs (i < j) of segments a[i]-b[i] whose spatial distance is below ``radius_m``.

    Broad phase: each segment is cut into pieces no longer than ``chunk_m`` (default ``radius_m``); a cKDTree
    over piece midpoints yields every pair of pieces whose midpoints are within ``radius_m + chunk_m``, a
    superset of the close pairs; :func:`segment_distance` then decides exactly. Returns ``(pairs, distances)``.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    n = len(a)
    if n < 2:
        return np.empty((0, 2), dtype=np.int64), np.empty(0)
    chunk = float(chunk_m or radius_m)
    lengths = np.linalg.norm(b - a, axis=1)
    pieces = np.maximum(1, np.ceil(lengths / chunk).astype(np.int64))
    owner = np.repeat(np.arange(n), pieces)
    first = np.repeat(np.cumsum(pieces) - pieces, pieces)
    frac = (np.arange(len(owner)) - first + 0.5) / pieces[owner]
    mids = a[owner] + frac[:, None] * (b - a)[owner]
    half = (lengths / pieces)[owner] / 2.0
    pp = candidate_pairs(mids, radius_m + 2.0 * float(half.max()))
    pairs = _unique_pairs(owner[pp[:, 0]], owner[pp[:, 1]], n)
    if len(pairs) == 0:
        return pairs, np.empty(0)
    dist = segment_distance(a[pairs[:, 0]], b[pairs[:, 0]], a[pairs[:, 1]], b[pairs[:, 1]])
    close = dist < radius_m
    return pairs[close], dist[close]


def within_on(rel0, rel_step, window, radius: float) -> np.ndarray:
    """(P,) bool: the relative position ``rel0 + s rel_step`` (each (P, D)) comes closer than ``radius`` for
    some fraction s in ``window`` = (s0, s1) (exact: the closest s of the line, clipped to the window). What the
    broad phases keep of each sub-interval's candidates, so pairs that are merely near in several sub-intervals
    are not collected many times over."""
    s0, s1 = window
    dd = np.einsum("ij,ij->i", rel_step, rel_step)
    s = np.clip(-np.einsum("ij,ij->i", rel0, rel_step) / np.where(dd > _EPS, dd, 1.0), s0, s1)
    gap = rel0 + s[:, None] * rel_step
    return np.einsum("ij,ij->i", gap, gap) < radius * radius


_LEAF = 4
"""Points per leaf of the kinetic broad phase's k-d tree (at most)."""
_CHUNK = 65536
"""Leaf pairs expanded to point pairs at a time by the kinetic broad phase."""
_BUDGET = 2.0
"""The kinetic broad phase gives up after this many node-pair tests per point and per sub-interval a sliced
search would cut the motion into (motions that do not move together, such as random crossings, where the
node boxes stay wide): the sliced search (:func:`_sliced`) then runs, so the kinetic attempt costs it at most
about as much again. Measured (CPU s, 16,000 UAVs): the horizontal broad phases of the stages the layers of
``16000:149:12``, ``:2``, ``:16`` stage 2 (cloud / cube, their projections dense) need 0.5-2 tests per point
and sub-interval, the kinetic search then 0.17-0.53 s against 0.98-4.67 s sliced (at 0.5 they gave up and
went sliced). Where the sliced search itself would test many candidates (a wide radius through a dense
formation) the budget is a sixth of those (:func:`_sliced_candidates`; a node test costs ~3 sliced candidates).
Uniform random crossings (no coherence, every budget spent; not what an assigned stage looks like): 6.1-7.1 s
(2D) and 2.5-2.6 s (3D) where a budget of 0.5 took ~3.9 and ~1.7 s. The result is the same set of pairs
either way."""


def _may_meet(lo_a, hi_a, lo_b, hi_b, dim: int, r: float) -> np.ndarray:
    """(P,) bool, False only where no point of node A and none of node B come within ``r`` in every coordinate
    at one fraction s in [0, 1] of a motion along which each point moves linearly from the first ``dim`` columns
    of a node's box (lo, hi: (P, 2 dim)) to the last ``dim``. Their relative position at s lies in the box
    interpolated linearly between the relative boxes at s = 0 and s = 1, so each bound gives one linear
    constraint c0 + s c1 <= 0 on s; the pair can meet only if the constraints and 0 <= s <= 1 leave some s."""
    d0_lo, d0_hi = lo_a[:, :dim] - hi_b[:, :dim], hi_a[:, :dim] - lo_b[:, :dim]
    d1_lo, d1_hi = lo_a[:, dim:] - hi_b[:, dim:], hi_a[:, dim:] - lo_b[:, dim:]
    c0 = np.concatenate([d0_lo - r, -d0_hi - r], axis=1)
    c1 = np.concatenate([d1_lo - d0_lo, d0_hi - d1_hi], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -c0 / c1
    s_max = np.min(np.where(c1 > 0, t, np.inf), axis=1, initial=1.0)
    s_min = np.max(np.where(c1 < 0, t, -np.inf), axis=1, initial=0.0)
    return ~np.any((c1 == 0) & (c0 > 0), axis=1) & (s_min <= s_max + 1e-9)


def _reduce_ranges(xs: np.ndarray, start: np.ndarray, end: np.ndarray):
    """Per range [start, end) of the rows of ``xs`` (non-empty, increasing, disjoint): (lo, hi) of each column."""
    idx = np.column_stack([start, end]).ravel()
    if idx[-1] == len(xs):
        idx = idx[:-1]
    return np.minimum.reduceat(xs, idx, axis=0)[::2], np.maximum.reduceat(xs, idx, axis=0)[::2]


def _kd_tree(x: np.ndarray):
    """A k-d tree over the rows of ``x`` (N, K): ``(perm, start, end, left, right, lo, hi)``, node q covering the
    rows ``perm[start[q]:end[q]]`` with box lo[q], hi[q] and children left[q], right[q] (-1 at a leaf, which
    holds at most ``_LEAF`` rows). A node is split along its widest coordinate at the middle of its box (so a
    point whose motion is unlike its neighbours' is soon alone in a node), its smaller side holding at least a
    sixteenth of it (so the tree stays about log N deep)."""
    n = len(x)
    compiled = _compiled_tree() if n >= _COMPILED_KINETIC_MIN else None
    if compiled is not None:  # the same tree, without numpy's per-level temporaries nor its merge sort
        tree, argsort_columns = compiled
        xc = np.ascontiguousarray(x, dtype=float)
        return tree(xc, argsort_columns(xc), _LEAF)
    sorted_rows = np.argsort(x, axis=0, kind="stable")
    rank = np.empty(x.shape, dtype=np.int64)  # rank[i, c]: row i's place in the order of column c
    rank[sorted_rows, np.arange(x.shape[1])] = np.arange(n)[:, None]
    perm = np.arange(n)
    starts, ends, lefts, rights, los, his = [], [], [], [], [], []
    start, end = np.zeros(1, dtype=np.int64), np.full(1, n, dtype=np.int64)
    first = 0  # id of this level's first node
    while len(start):
        lo, hi = _reduce_ranges(x[perm], start, end)
        size = end - start
        inner = np.flatnonzero(size > _LEAF)
        left = np.full(len(start), -1, dtype=np.int64)
        right = np.full(len(start), -1, dtype=np.int64)
        starts.append(start), ends.append(end), los.append(lo), his.append(hi), lefts.append(left)
        rights.append(right)
        if len(inner) == 0:
            break
        s0, sz = start[inner], size[inner]
        widest = np.argmax(hi[inner] - lo[inner], axis=1)
        node = np.repeat(np.arange(len(inner)), sz)
        place = np.repeat(s0 - np.cumsum(sz) + sz, sz) + np.arange(int(sz.sum()))  # rows of the inner nodes
        order = np.argsort(node * n + rank[perm[place], widest[node]], kind="stable")
        perm[place] = perm[place][order]
        value = x[perm[place], widest[node]]
        cut = 0.5 * (lo[inner, widest] + hi[inner, widest])
        below = np.bincount(node, weights=value < cut[node], minlength=len(inner)).astype(np.int64)
        least = np.maximum(1, sz // 16)
        below = np.clip(below, least, sz - least)
        nxt = first + len(start)
        left[inner] = nxt + 2 * np.arange(len(inner))
        right[inner] = left[inner] + 1
        start = np.column_stack([s0, s0 + below]).ravel()
        end = np.column_stack([s0 + below, s0 + sz]).ravel()
        first = nxt
    cat = np.concatenate
    return perm, cat(starts), cat(ends), cat(lefts), cat(rights), cat(los), cat(his)


_COMPILED_KINETIC_MIN = 256
"""From this many points :func:`_kinetic`'s traversal is the compiled one (:mod:`._kinetic_kernels`, numba
installed): the same leaf pairs."""


def _compiled_traversal():
    """:func:`._kinetic_kernels.dual_traversal`, or None without numba."""
    try:
        from ._kinetic_kernels import dual_traversal
    except ImportError:
        return None
    return dual_traversal


def _compiled_tree():
    """(:func:`._kinetic_kernels.kd_tree`, :func:`._kinetic_kernels.stable_argsort_columns`), or None without
    numba. The radix sort gives numpy's stable argsort index for index (its merge sort of floats took ~12 ms
    of a 16,000-point tree's ~25 ms, the radix sort ~4 ms)."""
    try:
        from ._kinetic_kernels import kd_tree, stable_argsort_columns
    except ImportError:
        return None
    return kd_tree, stable_argsort_columns


def _compiled_points():
    """:func:`._kinetic_kernels.leaf_points` (only called where :func:`_compiled_traversal` found numba)."""
    from ._kinetic_kernels import leaf_points

    return leaf_points


def _kinetic(p0: np.ndarray, p1: np.ndarray, r: float, budget: int | None, near_radius: float | None = None):
    """Candidate pairs ``(i, j)``, i < j, each once: a superset of the pairs of points moving linearly and
    synchronously ``p0 -> p1`` that come within ``r`` in every coordinate at one instant; None once more than
    ``budget`` pairs of nodes have been tested (the caller then searches otherwise).

    A k-d tree over the (start, end) rows (:func:`_kd_tree`) and a dual traversal: a pair of distinct nodes is
    dropped when they cannot meet (:func:`_may_meet`), otherwise the wider of the two (a node with itself: both
    halves) is split, until both are leaves; the leaf pairs left give the candidates, with ``near_radius`` only
    those whose motions come within it (:func:`within_on` over [0, 1]), a chunk at a time."""
    n, dim = p0.shape
    d = p1 - p0
    perm, start, end, left, right, lo, hi = _kd_tree(np.hstack([p0, p1]))
    span = (hi - lo).max(axis=1)
    leaf = left < 0
    na = np.zeros(1, dtype=np.int64)
    nb = np.zeros(1, dtype=np.int64)
    done_a, done_b = [], []
    tested = 0
    traversal = _compiled_traversal() if n >= _COMPILED_KINETIC_MIN else None
    if traversal is not None:
        na, nb, ok = traversal((left, right, span, lo, hi), dim, r, -1 if budget is None else int(budget))
        if not ok:
            return None
        if near_radius is not None:  # the compiled superset, then the exact test on it alone
            i, j = _compiled_points()((na, nb), (perm, start, end), (p0, d), near_radius)
            sel = within_on(p0[i] - p0[j], d[i] - d[j], (0.0, 1.0), near_radius)
            return i[sel], j[sel]
        done_a, done_b, na = [na], [nb], na[:0]
    while len(na):
        fin = leaf[na] & leaf[nb]
        done_a.append(na[fin]), done_b.append(nb[fin])
        na, nb = na[~fin], nb[~fin]
        same = na == nb
        sa = na[same]
        da, db = na[~same], nb[~same]
        flip = leaf[da] | (~leaf[db] & (span[db] > span[da]))  # split b: da stays
        keep_a, split_b = np.where(flip, da, db), np.where(flip, db, da)
        na = np.concatenate([left[sa], right[sa], left[sa], keep_a, keep_a])
        nb = np.concatenate([left[sa], right[sa], right[sa], left[split_b], right[split_b]])
        two = np.flatnonzero(na != nb)
        ok = np.ones(len(na), dtype=bool)
        ok[two] = _may_meet(lo[na[two]], hi[na[two]], lo[nb[two]], hi[nb[two]], dim, r)
        na, nb = na[ok], nb[ok]
        tested += len(two)
        if budget is not None and tested > budget:
            return None
    na, nb = np.concatenate(done_a), np.concatenate(done_b)
    slot = np.arange(_LEAF)
    member = np.where(slot < (end - start)[:, None], start[:, None] + slot, -1)  # places in perm, -1 past end
    out_i, out_j = [], []
    for c in range(0, len(na), _CHUNK):  # leaf pairs -> point pairs, a chunk at a time (bounded memory)
        ca, cb = na[c : c + _CHUNK], nb[c : c + _CHUNK]
        pi = np.repeat(member[ca], _LEAF, axis=1)
        pj = np.tile(member[cb], (1, _LEAF))
        ok = (pi >= 0) & (pj >= 0) & ((ca != cb)[:, None] | (pi < pj))
        i, j = perm[pi[ok]], perm[pj[ok]]
        i, j = np.minimum(i, j), np.maximum(i, j)
        if near_radius is not None:
            sel = within_on(p0[i] - p0[j], d[i] - d[j], (0.0, 1.0), near_radius)
            i, j = i[sel], j[sel]
        out_i.append(i), out_j.append(j)
    return np.concatenate(out_i), np.concatenate(out_j)


def _sliced(a: np.ndarray, d: np.ndarray, radius: float, m: int) -> np.ndarray:
    """Keys i * N + j of the pairs (i < j) of points moving ``a + s d`` that come closer than ``radius`` for some s
    in [0, 1], a pair once per sub-interval it does so in: the motion cut into ``m`` sub-intervals, a cKDTree
    over each one's midpoints (radius + the two farthest half-moves; on threads for large fleets), :func:`within_on`
    on each candidate."""
    n = len(a)
    m = max(1, m)
    search = radius + float(np.linalg.norm(d, axis=1).max()) / m

    def keys(q):
        pp = candidate_pairs(a + ((q + 0.5) / m) * d, search)
        i, j = pp[:, 0], pp[:, 1]
        keep = within_on(a[i] - a[j], d[i] - d[j], (q / m, (q + 1) / m), radius)
        return i[keep] * n + j[keep]

    workers = max(1, min(m, os.cpu_count() or 1, 4)) if n * m >= 200_000 else 1
    if workers == 1:
        return np.concatenate([keys(q) for q in range(m)])
    with ThreadPoolExecutor(workers) as ex:  # cKDTree releases the GIL
        return np.concatenate(list(ex.map(keys, range(m))))


_SAMPLE = 512
"""Points whose neighbours :func:`_sliced_candidates` counts."""


def _sliced_candidates(a: np.ndarray, d: np.ndarray, radius: float, m: int) -> int:
    """About how many candidate pairs the sliced search (:func:`_sliced`) would test: the neighbours within its
    search radius of ``_SAMPLE`` points spread over the fleet, at the middle of the motion, times the fleet and
    the ``m`` sub-intervals (one k-d tree over the midpoints, ~10-30 ms at 16,000). Where the motion is dense at
    that radius (offsets' broad phase at d_safe + 4 dh through a cube: ~10 M candidates, 5.3 s sliced), a
    kinetic search of that many node tests is still cheaper (0.6 s there)."""
    n = len(a)
    search = radius + float(np.linalg.norm(d, axis=1).max()) / max(1, m)
    mid = a + 0.5 * d
    pick = np.unique(np.linspace(0, n - 1, min(n, _SAMPLE)).astype(np.int64))
    counts = cKDTree(mid).query_ball_point(mid[pick], search, return_length=True, workers=-1)
    return int((float(np.mean(counts)) - 1.0) * n * m / 2.0)


def moving_candidates(a: np.ndarray, b: np.ndarray, radius: float, step_m: float | None = None) -> np.ndarray:
    """(M, 2) the pairs (i < j), sorted, of points moving linearly and synchronously ``a[i] -> b[i]`` (any
    dimension) that come closer than ``radius`` at some fraction s in [0, 1] of the motion (:func:`within_on`
    over [0, 1]) -- exactly those.

    Broad phase (kinetic): a k-d tree over each point's (start, end) and a dual traversal that keeps a pair of
    nodes only if their boxes, interpolated linearly over the motion, come within ``radius`` in every coordinate
    at one instant (:func:`_kinetic`). Points that move together are pruned as if they were at rest, however far
    they move, so the cost does not grow with the length of the motion. Where the motions do not move together
    (random crossings: the nodes' boxes stay wide) the traversal gives up within a budget (``_BUDGET``) and a
    sliced search (:func:`_sliced`, sub-intervals in which no point moves more than ``step_m``, default
    ``2 radius``) answers instead; so does it for short motions (at most two sub-intervals)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    n = len(a)
    radius = float(radius)
    if n < 2 or not radius > 0:
        return np.empty((0, 2), dtype=np.int64)
    d = b - a
    step = float(step_m or 2 * radius)
    steps = min(MAX_SUBINTERVALS, int(math.ceil(float(np.linalg.norm(d, axis=1).max()) / step)))
    r = radius * (1 + 1e-9) + 1e-9  # round-off of the boxes' differences only ever adds candidates

    # the budget is the larger of _BUDGET per point and sub-interval and a sixth of the sliced search's estimated
    # candidates; the estimate (a k-d tree, ~10 ms at 16,000) only where the first does not suffice: a traversal
    # within it is within the larger, and one over it is run again only where the estimate is larger still (the
    # same search either way, and the same choice of search as with the larger budget from the start)
    got = None
    if steps > 2:
        budget = int(_BUDGET * steps * n)
        got = _kinetic(a, b, r, budget, radius)
        if got is None:
            wide = _sliced_candidates(a, d, radius, steps) // 6
            if wide > budget:
                got = _kinetic(a, b, r, wide, radius)
    if got is None:
        key = np.unique(_sliced(a, d, radius, steps))  # sorted; a pair near in two sub-intervals once
    else:
        key = np.sort(got[0] * n + got[1])
    return np.column_stack([key // n, key % n])


def moving_pairs_within(a: np.ndarray, b: np.ndarray, radius: float):
    """Pairs (i < j) of points moving linearly and synchronously a[i] -> b[i] that come closer than ``radius``.

    Works in any dimension (pass x, y only for a horizontal test). Broad phase: :func:`moving_candidates`;
    :func:`closest_approach` then gives each pair's distance (and decides exactly).
    Returns ``(pairs (M, 2), distances (M,))``, sorted by pair, each pair's closest approach over the whole motion.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    radius = float(radius)
    pairs = moving_candidates(a, b, radius)
    if len(pairs) == 0:
        return pairs, np.empty(0)
    pad = np.zeros((len(pairs), a.shape[1]))
    dist, _ = closest_approach(a[pairs[:, 0]] - a[pairs[:, 1]], b[pairs[:, 0]] - b[pairs[:, 1]], pad, pad)
    close = dist < radius
    return pairs[close], dist[close]
