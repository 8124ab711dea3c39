"""numba kernels of :mod:`.scan` (imported only when numba is installed; compiled once, cached on disk).

No fast-math: every value is computed with the float64 operations, in the order, of the numpy path (for the
squared cost: of :func:`formation4d.assignment.sparse._pair_cost`'s ``((a - b) ** 2).sum() + p``)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["best_columns", "row_min_memo"]


@njit(cache=True, nogil=True, inline="always")
def _insert(bv, bi, cnt, k, v, j):
    """Insert (v, j) into the list bv/bi of cnt entries sorted by (value, index), keeping at most k, unless it is
    there already (a column evaluated twice); returns the new count. The caller has checked that (v, j) belongs
    in it."""
    pos = cnt if cnt < k else k - 1
    while pos > 0 and (bv[pos - 1] > v or (bv[pos - 1] == v and bi[pos - 1] > j)):
        pos -= 1
    if pos > 0 and bv[pos - 1] == v and bi[pos - 1] == j:
        return cnt
    last = cnt if cnt < k else k - 1
    for q in range(last, pos, -1):
        bv[q] = bv[q - 1]
        bi[q] = bi[q - 1]
    bv[pos] = v
    bi[pos] = j
    return cnt + 1 if cnt < k else k


@njit(cache=True, nogil=True, inline="always")
def _exact(row, b64, j, squared):
    """``|a - b_j| + p_j`` (``|a - b_j|^2 + p_j`` when ``squared``) in float64, the numpy path's operations in its
    order."""
    bx, by, bz, p = b64
    dx = row[0] - bx[j]
    dy = row[1] - by[j]
    dz = row[2] - bz[j]
    d2 = dx * dx + dy * dy + dz * dz
    return (d2 if squared else np.sqrt(d2)) + p[j]


@njit(cache=True, nogil=True, inline="always")
def _block(span, row, b64, b32, col, conf, best):
    """Screen the columns ``span`` = (s, e) of one row against the float32 threshold of ``best`` = (bv, bi, cnt,
    tl); if any passes, evaluate the ones that pass exactly and insert those that belong. ``conf`` = (k, shift,
    margin, squared). Returns the new (count, threshold)."""
    s, e = span
    k, shift, margin, squared = conf
    bv, bi, cnt, tl = best
    qx, qy, qz = row[3], row[4], row[5]
    xs = b32[0][s:e]
    ys = b32[1][s:e]
    zs = b32[2][s:e]
    ps = b32[3][s:e]
    hit = False  # an OR of booleans: LLVM vectorises it 8 float32 lanes wide (an int64 count: 4)
    if squared:  # |a - b|^2 < t - p
        for q in range(e - s):
            dx = qx - xs[q]
            dy = qy - ys[q]
            dz = qz - zs[q]
            hit |= dx * dx + dy * dy + dz * dz < tl - ps[q]
    else:  # |a - b|^2 < (t - p)^2 with t - p > 0
        for q in range(e - s):
            dx = qx - xs[q]
            dy = qy - ys[q]
            dz = qz - zs[q]
            r = tl - ps[q]
            hit |= (r > np.float32(0.0)) & (dx * dx + dy * dy + dz * dz < r * r)
    if not hit:
        return cnt, tl
    for q in range(e - s):
        dx = qx - xs[q]
        dy = qy - ys[q]
        dz = qz - zs[q]
        d2 = dx * dx + dy * dy + dz * dz
        r = tl - ps[q]
        if not (d2 < r if squared else (r > np.float32(0.0) and d2 < r * r)):
            continue
        j = s + q
        v = _exact(row, b64, j, squared)
        c = col[j]
        if cnt < k or v < bv[k - 1] or (v == bv[k - 1] and c < bi[k - 1]):
            cnt = _insert(bv, bi, cnt, k, v, c)
            if cnt == k:
                tl = np.float32(bv[k - 1] - shift + margin)
    return cnt, tl


@njit(parallel=True, cache=True, nogil=True)
def best_columns(A, A32, b64, b32, boxes, order, conf, out):
    """For every row i of A (n, 3): the k columns j (``b64`` = (x, y, z, p), each (m,) contiguous, in screening
    order) with the smallest ``|a_i - b_j| + p_j`` (``|a_i - b_j|^2 + p_j`` when ``squared``), sorted by (value,
    original index ``col[j]``), into ``out`` = (idx (n, k) (the original indices), val (n, k)); ``order`` =
    (rows, col, pos), ``pos`` is ``col``'s inverse; ``conf`` = (chunk, k, stride, block, shift, margin, squared).

    ``A32``, ``b32``: the float32 copies the screen runs on (coordinates moved to a common centre, prices less
    ``shift``); ``margin``: the screen's loosening, above every rounding of the float32 screen and of the float64
    values (see :mod:`.scan`); ``boxes`` (7, m / block): each block's bounding box and least price.

    The rows are taken in the order ``rows`` (compact in space), in chunks of ``chunk`` run in parallel. A row
    first evaluates exactly the k best columns of the row before it in its chunk (its neighbour: their k-th
    value is a tight starting threshold) and every ``stride``-th column, then screens the blocks of the best
    four of those, then the rest. Every row's answer is the unique k smallest under (value, index), whatever
    was evaluated first. (The screen indexes block slices from 0: with indices LLVM cannot prove non-negative,
    numba's wraparound keeps it from vectorising the loads.)"""
    rows, col, pos = order
    chunk, k, stride, block, shift, margin, squared = conf
    idx, val = out
    bconf = (k, shift, margin, squared)
    n = A.shape[0]
    m = b64[0].shape[0]
    nb = (m + block - 1) // block
    lox, loy, loz, hix, hiy, hiz, pmin = boxes[0], boxes[1], boxes[2], boxes[3], boxes[4], boxes[5], boxes[6]
    for c0 in prange((n + chunk - 1) // chunk):
        first = np.full(4, -1, dtype=np.int64)  # the blocks of the best columns so far: likely to hold the k best
        bound = np.empty(nb)  # every block's lower bound for the row, dist(a, box) + least price
        for ii in range(c0 * chunk, min(n, c0 * chunk + chunk)):
            i = rows[ii]
            row = (A[i, 0], A[i, 1], A[i, 2], A32[i, 0], A32[i, 1], A32[i, 2])
            bi = idx[i]
            bv = val[i]
            for b in range(nb):  # vectorised
                gx = max(lox[b] - row[0], row[0] - hix[b], 0.0)
                gy = max(loy[b] - row[1], row[1] - hiy[b], 0.0)
                gz = max(loz[b] - row[2], row[2] - hiz[b], 0.0)
                g2 = gx * gx + gy * gy + gz * gz
                bound[b] = (g2 if squared else np.sqrt(g2)) + pmin[b]
            cnt = 0
            if ii > c0 * chunk:  # the neighbour's k best
                prev = idx[rows[ii - 1]]
                for q in range(k):
                    j = pos[prev[q]]
                    v = _exact(row, b64, j, squared)
                    if cnt < k or v < bv[k - 1] or (v == bv[k - 1] and prev[q] < bi[k - 1]):
                        cnt = _insert(bv, bi, cnt, k, v, prev[q])
            else:
                for j in range(0, m, stride):
                    v = _exact(row, b64, j, squared)
                    if cnt < k or v < bv[k - 1] or (v == bv[k - 1] and col[j] < bi[k - 1]):
                        cnt = _insert(bv, bi, cnt, k, v, col[j])
            tl = np.float32(bv[k - 1] - shift + margin) if cnt == k else np.float32(np.inf)
            for q in range(4):
                first[q] = pos[bi[q]] // block if q < cnt else -1
            for t in range(4 + nb):  # one call site: _block is inlined once
                if t < 4:
                    b = first[t]
                    if b < 0 or (t > 0 and b == first[0]) or (t > 1 and b == first[1]) or (t > 2 and b == first[2]):
                        continue
                else:
                    b = t - 4
                    if b == first[0] or b == first[1] or b == first[2] or b == first[3]:
                        continue
                if cnt == k and bound[b] >= bv[k - 1] + margin:  # no column in the block can enter
                    continue
                span = (b * block, min(m, b * block + block))
                cnt, tl = _block(span, row, b64, b32, col, bconf, (bv, bi, cnt, tl))


@njit(parallel=True, cache=True, nogil=True)
def row_min_memo(A, A32, b64, b32, boxes, order, conf, out):
    """For every row i of A (n, 3): the column j minimising ``|a_i - b_j| + p_j`` (``|a_i - b_j|^2 + p_j`` when
    ``squared``), the lowest original index on ties -- :func:`best_columns`' answer for k = 1, bit for bit -- into
    ``out`` = (idx (n,), val (n,), memo), with every block's lower bound remembered for the next call on the same points
    (:class:`.scan.RowMinima`).

    ``memo`` (n, nb): on entry a lower bound of every row's least ``|a_i - b| + p_b`` over every block under the
    prices of the call that wrote it, to which the block's least price change since (``boxes[7]``) is added; on
    return the same for this call's prices. A block is skipped when that bound (with ``fresh``, nothing
    remembered: the box bound of :func:`best_columns`) is at or above the row's best so far plus ``margin``: no
    column in it can win; it keeps the bound. A screened block keeps the highest rung of (best, best + ``step``,
    best + 8 ``step``) that no column's float32 screen value fell below -- the screen's guarantee (see
    :mod:`.scan`): a column whose value is at most ``t`` passes the screen against ``t`` loosened by ``margin`` --
    or, when a column fell below the best, the best after the block's exact evaluations. ``order`` = (rows, col,
    pos, hint): ``hint`` (n,) a likely minimiser per row (original index; the row's own slot), evaluated first with
    the row's neighbour's answer for a tight start. ``conf`` = (chunk, block, shift, margin, step, tiny, squared,
    fresh), ``tiny`` above the float64 rounding of a bound plus a price change; the rest as in
    :func:`best_columns`."""
    rows, col, pos, hint = order
    chunk, block, shift, margin, step, tiny, squared, fresh = conf
    idx, val, memo = out
    n = A.shape[0]
    m = b64[0].shape[0]
    nb = (m + block - 1) // block
    lox, loy, loz, hix, hiy, hiz, pmin = boxes[0], boxes[1], boxes[2], boxes[3], boxes[4], boxes[5], boxes[6]
    fall = boxes[7]
    for c0 in prange((n + chunk - 1) // chunk):
        lbm = np.empty(nb)
        for ii in range(c0 * chunk, min(n, c0 * chunk + chunk)):
            i = rows[ii]
            row = (A[i, 0], A[i, 1], A[i, 2], A32[i, 0], A32[i, 1], A32[i, 2])
            mi = memo[i]
            if fresh:  # nothing remembered: the box bounds
                for b in range(nb):  # vectorised
                    gx = max(lox[b] - row[0], row[0] - hix[b], 0.0)
                    gy = max(loy[b] - row[1], row[1] - hiy[b], 0.0)
                    gz = max(loz[b] - row[2], row[2] - hiz[b], 0.0)
                    g2 = gx * gx + gy * gy + gz * gz
                    lbm[b] = (g2 if squared else np.sqrt(g2)) + pmin[b] - margin
            else:  # the memo: no square roots
                for b in range(nb):  # vectorised
                    lbm[b] = mi[b] + fall[b] - tiny
            j = pos[hint[i]]
            bv = _exact(row, b64, j, squared)
            bi = hint[i]
            if ii > c0 * chunk:  # the neighbour's answer
                c = idx[rows[ii - 1]]
                v = _exact(row, b64, pos[c], squared)
                if v < bv or (v == bv and c < bi):
                    bv = v
                    bi = c
            tl = np.float32(bv - shift + margin)
            first = pos[bi] // block
            qx, qy, qz = row[3], row[4], row[5]
            for t in range(nb + 1):
                b = first if t == 0 else t - 1
                if t > 0 and b == first:
                    continue
                if lbm[b] >= bv + margin:  # no column in the block can win
                    mi[b] = lbm[b]
                    continue
                s = b * block
                e = min(m, s + block)
                xs = b32[0][s:e]
                ys = b32[1][s:e]
                zs = b32[2][s:e]
                ps = b32[3][s:e]
                h0 = False  # OR reductions, vectorised (see _block): a column below bv, bv + step, bv + 8 step
                h1 = False
                h2 = False
                t0 = tl
                t1 = np.float32(bv - shift + margin + step)
                t2 = np.float32(bv - shift + margin + 8.0 * step)
                for q in range(e - s):
                    dx = qx - xs[q]
                    dy = qy - ys[q]
                    dz = qz - zs[q]
                    d2 = dx * dx + dy * dy + dz * dz
                    r0 = t0 - ps[q]
                    r1 = t1 - ps[q]
                    r2 = t2 - ps[q]
                    if squared:
                        h0 |= d2 < r0
                        h1 |= d2 < r1
                        h2 |= d2 < r2
                    else:
                        h0 |= (r0 > np.float32(0.0)) & (d2 < r0 * r0)
                        h1 |= (r1 > np.float32(0.0)) & (d2 < r1 * r1)
                        h2 |= (r2 > np.float32(0.0)) & (d2 < r2 * r2)
                if not h2:
                    mi[b] = max(lbm[b], bv + 8.0 * step)
                    continue
                if not h1:
                    mi[b] = max(lbm[b], bv + step)
                    continue
                if not h0:
                    mi[b] = max(lbm[b], bv)
                    continue
                for q in range(e - s):
                    dx = qx - xs[q]
                    dy = qy - ys[q]
                    dz = qz - zs[q]
                    d2 = dx * dx + dy * dy + dz * dz
                    r = tl - ps[q]
                    if not (d2 < r if squared else (r > np.float32(0.0) and d2 < r * r)):
                        continue
                    j = s + q
                    v = _exact(row, b64, j, squared)
                    c = col[j]
                    if v < bv or (v == bv and c < bi):
                        bv = v
                        bi = c
                        tl = np.float32(bv - shift + margin)
                mi[b] = max(lbm[b], bv)
            idx[i] = bi
            val[i] = bv
