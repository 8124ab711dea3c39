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
* :func:`moving_pairs_within` -- the same for points moving synchronously along straight lines (sub-intervals,
  a cKDTree each); the candidates of its last two calls are kept for a call with the same relative motions.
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


_RECENT: list = []
"""The last broad phases of :func:`moving_pairs_within`: (starts, goals, radius, candidate pairs), newest last."""
REUSE_SLACK_M = 1e-6
"""The broad phase keeps the pairs within ``radius`` + this, so a call whose relative motions differ from a kept
one's by at most a quarter of it (one shift of every start, one of every goal) can reuse its candidates."""


def _reusable(a, b, radius):
    """The candidate pairs of a kept broad phase whose relative motions are those of ``a -> b`` to within a
    quarter of ``REUSE_SLACK_M`` (every start shifted by one vector, every goal by one: the take-off and landing
    legs re-plan a stage so), or None."""
    tol = REUSE_SLACK_M / 4
    for ka, kb, kr, pairs in reversed(_RECENT):
        if kr != radius or ka.shape != a.shape:
            continue
        da, db = a - ka, b - kb
        if np.abs(da - da[0]).max() <= tol and np.abs(db - db[0]).max() <= tol:
            return pairs
    return None


def moving_pairs_within(a: np.ndarray, b: np.ndarray, radius: float):
    """Pairs (i < j) of points moving linearly and synchronously a[i] -> b[i] that come closer than ``radius``.

    Works in any dimension (pass x, y only for a horizontal test). Broad phase: the motion is cut into
    sub-intervals in which no point moves more than ``2 radius`` (at most ``MAX_SUBINTERVALS`` of them: for very
    long moves each sub-interval is longer and the search radius grows with it); a cKDTree over each
    sub-interval's midpoints (on threads for large fleets) yields the pairs within ``radius`` + the two points'
    half-moves; :func:`closest_approach` decides exactly. The candidates (the pairs within ``radius`` +
    ``REUSE_SLACK_M`` in some sub-interval) of the last two calls are kept: a call whose every start is shifted
    by one vector and every goal by one (the same relative motions, to round-off) starts from them, and decides
    exactly just the same, so its answer is the one computed from scratch.
    Returns ``(pairs (M, 2), distances (M,))``, each pair's closest approach over the whole motion.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    n = len(a)
    if n < 2:
        return np.empty((0, 2), dtype=np.int64), np.empty(0)
    radius = float(radius)
    pairs = _reusable(a, b, radius)
    if pairs is None:
        pairs = _moving_candidates(a, b, radius, radius + REUSE_SLACK_M)
        _RECENT.append((a.copy(), b.copy(), radius, pairs))
        del _RECENT[:-2]
    if len(pairs) == 0:
        return pairs, np.empty(0)
    pad = np.zeros((len(pairs), a.shape[1]))
    dist, _ = closest_approach(a[pairs[:, 0]] - a[pairs[:, 1]], b[pairs[:, 0]] - b[pairs[:, 1]], pad, pad)
    close = dist < radius
    return pairs[close], dist[close]


def _moving_candidates(a, b, radius, keep_m):
    """(M, 2) the pairs (i < j) that come within ``keep_m`` (>= ``radius``, which sets the sub-intervals) in some
    sub-interval (:func:`moving_pairs_within`): every pair that comes within ``keep_m``, and few others."""
    n = len(a)
    move = np.linalg.norm(b - a, axis=1)
    m = min(MAX_SUBINTERVALS, max(1, int(math.ceil(float(move.max()) / (2 * radius)))))
    half = move / (2 * m)
    search = keep_m + 2 * float(half.max())

    d = b - a

    def keys(q):  # pairs of sub-interval q that come within ``keep_m`` there, as keys i * n + j
        mid = a + ((q + 0.5) / m) * d
        pp = candidate_pairs(mid, search)
        i, j = pp[:, 0], pp[:, 1]
        keep = within_on(a[i] - a[j], d[i] - d[j], (q / m, (q + 1) / m), keep_m)
        return i[keep] * n + j[keep]

    workers = max(1, min(m, os.cpu_count() or 1, 4)) if n * m >= 200_000 else 1
    if workers > 1:  # cKDTree releases the GIL: sub-intervals on threads
        with ThreadPoolExecutor(workers) as ex:
            found = list(ex.map(keys, range(m)))
    else:
        found = [keys(q) for q in range(m)]
    key = np.unique(np.concatenate(found))
    return np.column_stack([key // n, key % n])
