"""numba kernels of :mod:`.scan` (imported only when numba is installed; compiled once, cached on disk).

No fast-math: every value is computed with the float64 operations, in the order, of the numpy path."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["best_columns"]


@njit(cache=True, inline="always")
def _insert(bv, bi, cnt, k, v, j):
    """Insert (v, j) into the list bv/bi of cnt entries sorted by (value, index), keeping at most k; returns the
    new count. The caller has checked that (v, j) belongs in it."""
    pos = cnt if cnt < k else k - 1
    while pos > 0 and (bv[pos - 1] > v or (bv[pos - 1] == v and bi[pos - 1] > j)):
        if pos < k:
            bv[pos] = bv[pos - 1]
            bi[pos] = bi[pos - 1]
        pos -= 1
    bv[pos] = v
    bi[pos] = j
    return cnt + 1 if cnt < k else k


@njit(cache=True, inline="always")
def _exact(ax, ay, az, bx, by, bz, p, j):
    """``|a - b_j| + p_j`` in float64, the numpy path's operations in its order."""
    dx = ax - bx[j]
    dy = ay - by[j]
    dz = az - bz[j]
    return np.sqrt(dx * dx + dy * dy + dz * dz) + p[j]


@njit(parallel=True, cache=True)
def best_columns(A, bx, by, bz, p, A32, bx32, by32, bz32, p32, shift, col, k, margin, stride, block, idx, val):
    """For every row i of A (n, 3): the k columns j (coordinates ``bx``, ``by``, ``bz``, each (m,) contiguous, in
    screening order) with the smallest ``|a_i - b_j| + p_j``, sorted by (value, original index ``col[j]``), into
    idx (n, k) (the original indices) and val (n, k).

    ``A32``, ``bx32`` .. ``p32``: the float32 copies the screen runs on (coordinates moved to a common centre,
    prices less ``shift``); ``margin``: the screen's loosening, above every rounding of the float32 screen and of
    the float64 values (see :mod:`.scan`). ``stride``: every stride-th column is evaluated first; ``block``:
    columns screened at once. (The screen indexes block slices from 0: with indices LLVM cannot prove
    non-negative, numba's wraparound keeps it from vectorising the loads.)"""
    n = A.shape[0]
    m = bx.shape[0]
    for i in prange(n):
        ax = A[i, 0]
        ay = A[i, 1]
        az = A[i, 2]
        qx = A32[i, 0]
        qy = A32[i, 1]
        qz = A32[i, 2]
        bi = idx[i]
        bv = val[i]
        cnt = 0
        for j in range(0, m, stride):
            v = _exact(ax, ay, az, bx, by, bz, p, j)
            c = col[j]
            if cnt < k or v < bv[k - 1] or (v == bv[k - 1] and c < bi[k - 1]):
                cnt = _insert(bv, bi, cnt, k, v, c)
        tl = np.float32(bv[k - 1] - shift + margin) if cnt == k else np.float32(np.inf)
        for s in range(0, m, block):
            e = min(m, s + block)
            xs = bx32[s:e]
            ys = by32[s:e]
            zs = bz32[s:e]
            ps = p32[s:e]
            hit = False  # an OR of booleans: LLVM vectorises it 8 float32 lanes wide (an int64 count: 4)
            for q in range(e - s):
                dx = qx - xs[q]
                dy = qy - ys[q]
                dz = qz - zs[q]
                d2 = dx * dx + dy * dy + dz * dz
                r = tl - ps[q]
                hit |= (r > np.float32(0.0)) & (d2 < r * r)
            if not hit:
                continue
            for q in range(e - s):
                dx = qx - xs[q]
                dy = qy - ys[q]
                dz = qz - zs[q]
                d2 = dx * dx + dy * dy + dz * dz
                r = tl - ps[q]
                j = s + q
                if not (r > np.float32(0.0) and d2 < r * r) or j % stride == 0:  # out, or in the sample already
                    continue
                v = _exact(ax, ay, az, bx, by, bz, p, j)
                c = col[j]
                if cnt < k or v < bv[k - 1] or (v == bv[k - 1] and c < bi[k - 1]):
                    cnt = _insert(bv, bi, cnt, k, v, c)
                    if cnt == k:
                        tl = np.float32(bv[k - 1] - shift + margin)
