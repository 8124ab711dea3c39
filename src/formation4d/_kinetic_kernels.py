"""numba kernel of :func:`.geometry._kinetic`'s dual traversal (imported only when numba is installed; compiled
once, cached on disk): the same node pairs tested by the same box test, depth first on one stack instead of a
level of numpy arrays at a time (most of a horizontal broad phase's time at 16,000 UAVs was those arrays'
temporaries).

No fast-math: each test is :func:`.geometry._may_meet`'s float64 expression, term for term. The set of node
pairs tested does not depend on the order they are visited in, so the count the budget reads, and the leaf
pairs found, are the numpy traversal's."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["dual_traversal", "kd_tree", "stable_argsort_columns"]


@njit(cache=True, nogil=True)
def stable_argsort_columns(x):
    """(N, K) each column's stable argsort -- ``np.argsort(x, axis=0, kind="stable")``, index for index -- by a
    least-significant-digit radix sort (6 passes of 11 bits, each stable) of the float64 values mapped to
    order-preserving unsigned keys (-0.0 as 0.0, the two being equal to a comparison sort; no NaN)."""
    n, kdim = x.shape
    out = np.empty((n, kdim), dtype=np.int64)
    col = np.empty(n)
    key_a = np.empty(n, dtype=np.uint64)
    key_b = np.empty(n, dtype=np.uint64)
    idx_a = np.empty(n, dtype=np.int64)
    idx_b = np.empty(n, dtype=np.int64)
    count = np.zeros(2049, dtype=np.int64)
    sign = np.uint64(1) << np.uint64(63)
    mask = np.uint64(2047)
    for c in range(kdim):
        for i in range(n):
            col[i] = x[i, c] + 0.0  # -0.0 -> 0.0
        bits = col.view(np.uint64)
        for i in range(n):
            b = bits[i]
            key_a[i] = ~b if b & sign else b | sign
            idx_a[i] = i
        for p in range(6):
            shift = np.uint64(11 * p)
            count[:] = 0
            for t in range(n):
                count[np.int64((key_a[t] >> shift) & mask) + 1] += 1
            for d in range(2048):
                count[d + 1] += count[d]
            for t in range(n):
                digit = np.int64((key_a[t] >> shift) & mask)
                key_b[count[digit]] = key_a[t]
                idx_b[count[digit]] = idx_a[t]
                count[digit] += 1
            key_a, key_b = key_b, key_a
            idx_a, idx_b = idx_b, idx_a
        for t in range(n):
            out[t, c] = idx_a[t]
    return out


@njit(cache=True, nogil=True)
def kd_tree(x, sorted_rows, leaf):
    """:func:`.geometry._kd_tree`'s tree, node for node: ``(perm, start, end, left, right, lo, hi)`` over the rows
    of ``x`` (N, K, no NaN), ``sorted_rows`` (N, K) each column's stable argsort, at most ``leaf`` rows per leaf.
    The same rule -- split along the widest coordinate (the first on ties) at the middle of the box, the rows
    below the cut (at least a sixteenth either side, in the column's stable order) to the left -- the same node
    numbering (level by level, a level's children in the order of their parents) and the same order of rows in
    ``perm`` (a node's rows in its parent's split order); min and max are exact, so the boxes are the numpy
    tree's bit for bit (but for the sign of a zero bound where -0.0 and 0.0 tie: the same values to every
    test). No sort and no pass over a node's rows for its box: every node keeps its rows in the order of every
    column (the root's from ``sorted_rows``), its box is each list's first and last value, and a split
    partitions each list stably in one pass. The numpy tree's per-level temporaries (an argsort of the level's
    rows, repeat, reduceat) were ~40 % of the broad phase's CPU at 16,000 UAVs."""
    n, kdim = x.shape
    cap = max(1, 2 * n - 1)  # every split leaves both sides non-empty: at most 2 N - 1 nodes
    start = np.zeros(cap, dtype=np.int64)
    end = np.zeros(cap, dtype=np.int64)
    left = np.full(cap, -1, dtype=np.int64)
    right = np.full(cap, -1, dtype=np.int64)
    lo = np.zeros((cap, kdim))
    hi = np.zeros((cap, kdim))
    perm = np.arange(n)
    end[0] = n
    order = np.zeros((kdim, n), dtype=np.int64)  # order[c, start:end]: a node's rows in the order of column c
    for t in range(n):
        for c in range(kdim):
            order[c, t] = sorted_rows[t, c]
    is_left = np.zeros(n, dtype=np.bool_)
    buf = np.zeros(n, dtype=np.int64)
    first, stop = 0, 1  # this level's nodes: first .. stop - 1
    while first < stop:
        for q in range(first, stop):  # the box: each column's first and last row in its order
            for c in range(kdim):
                lo[q, c] = x[order[c, start[q]], c]
                hi[q, c] = x[order[c, end[q] - 1], c]
        nxt = stop
        for q in range(first, stop):
            s0, sz = start[q], end[q] - start[q]
            if sz <= leaf:
                continue
            widest = 0
            for c in range(1, kdim):
                if hi[q, c] - lo[q, c] > hi[q, widest] - lo[q, widest]:
                    widest = c
            cut = 0.5 * (lo[q, widest] + hi[q, widest])
            below = 0
            for t in range(s0, s0 + sz):
                row = order[widest, t]
                perm[t] = row
                if x[row, widest] < cut:
                    below += 1
            least = max(1, sz // 16)
            below = min(max(below, least), sz - least)
            for t in range(s0, s0 + sz):
                is_left[order[widest, t]] = t < s0 + below
            for c in range(kdim):  # each column's order, partitioned stably: the left child's rows first
                if c == widest:
                    continue
                m_left, m_right = 0, below
                for t in range(s0, s0 + sz):
                    row = order[c, t]
                    if is_left[row]:
                        buf[m_left] = row
                        m_left += 1
                    else:
                        buf[m_right] = row
                        m_right += 1
                for t in range(sz):
                    order[c, s0 + t] = buf[t]
            left[q], right[q] = nxt, nxt + 1
            start[nxt], end[nxt] = s0, s0 + below
            start[nxt + 1], end[nxt + 1] = s0 + below, s0 + sz
            nxt += 2
        first, stop = stop, nxt
    return perm, start[:stop], end[:stop], left[:stop], right[:stop], lo[:stop], hi[:stop]


@njit(cache=True, nogil=True, inline="always")
def _may_meet(lo, hi, qa, qb, dim, r):
    """:func:`.geometry._may_meet` for one pair of nodes."""
    s_max, s_min = 1.0, 0.0
    for k in range(dim):
        for side in range(2):
            if side == 0:
                d0 = lo[qa, k] - hi[qb, k]
                c0 = d0 - r
                c1 = (lo[qa, dim + k] - hi[qb, dim + k]) - d0
            else:
                d0 = hi[qa, k] - lo[qb, k]
                c0 = -d0 - r
                c1 = d0 - (hi[qa, dim + k] - lo[qb, dim + k])
            if c1 == 0.0:
                if c0 > 0.0:
                    return False
            elif c1 > 0.0:
                s_max = min(s_max, -c0 / c1)
            else:
                s_min = max(s_min, -c0 / c1)
    return s_min <= s_max + 1e-9


@njit(cache=True, nogil=True)
def dual_traversal(tree, dim, r, budget):
    """(leaf_a, leaf_b, ok): the pairs of leaves :func:`.geometry._kinetic`'s traversal keeps over ``tree`` =
    (left, right, span, lo, hi) (root 0), or ``ok`` False once more than ``budget`` node pairs were tested
    (``budget`` < 0: no limit)."""
    left, right, span, lo, hi = tree
    stack_a = np.zeros(1024, dtype=np.int64)
    stack_b = np.zeros(1024, dtype=np.int64)
    out_a = np.zeros(1024, dtype=np.int64)
    out_b = np.zeros(1024, dtype=np.int64)
    top, found, tested = 1, 0, 0
    kids_a = np.zeros(3, dtype=np.int64)
    kids_b = np.zeros(3, dtype=np.int64)
    while top:
        top -= 1
        na, nb = stack_a[top], stack_b[top]
        if left[na] < 0 and left[nb] < 0:
            if found == len(out_a):
                out_a = np.concatenate((out_a, np.zeros(found, dtype=np.int64)))
                out_b = np.concatenate((out_b, np.zeros(found, dtype=np.int64)))
            out_a[found], out_b[found] = na, nb
            found += 1
            continue
        if na == nb:
            kids_a[0], kids_b[0] = left[na], left[na]
            kids_a[1], kids_b[1] = right[na], right[na]
            kids_a[2], kids_b[2] = left[na], right[na]
            m = 3
        else:
            if left[na] < 0 or (left[nb] >= 0 and span[nb] > span[na]):  # split b: a stays
                keep, split = na, nb
            else:
                keep, split = nb, na
            kids_a[0], kids_b[0] = keep, left[split]
            kids_a[1], kids_b[1] = keep, right[split]
            m = 2
        if top + 3 > len(stack_a):
            stack_a = np.concatenate((stack_a, np.zeros(len(stack_a), dtype=np.int64)))
            stack_b = np.concatenate((stack_b, np.zeros(len(stack_b), dtype=np.int64)))
        for k in range(m):
            qa, qb = kids_a[k], kids_b[k]
            if qa != qb:
                tested += 1
                if not _may_meet(lo, hi, qa, qb, dim, r):
                    continue
            stack_a[top], stack_b[top] = qa, qb
            top += 1
        if budget >= 0 and tested > budget:
            return out_a[:0], out_b[:0], False
    return out_a[:found], out_b[:found], True


@njit(cache=True, nogil=True)
def leaf_points(leaves, nodes, motion, radius):
    """(i, j), i < j: the point pairs of the leaf pairs ``leaves`` = (leaf_a, leaf_b) (a leaf with itself: its
    pairs once), ``nodes`` = (perm, start, end), whose relative motion ``a + s d`` (``motion`` = (a, d)) comes
    within ``radius`` (1 + 1e-9) + 1e-12 for some s in [0, 1]: a superset, by a margin far above round-off, of
    what :func:`.geometry.within_on` keeps, which then decides (so the pairs are exactly its)."""
    leaf_a, leaf_b = leaves
    perm, start, end = nodes
    a, d = motion
    dim = a.shape[1]
    cap = radius * (1 + 1e-9) + 1e-12
    cap2 = cap * cap
    size = 1024
    out_i = np.zeros(size, dtype=np.int64)
    out_j = np.zeros(size, dtype=np.int64)
    found = 0
    for q in range(len(leaf_a)):
        qa, qb = leaf_a[q], leaf_b[q]
        for x in range(start[qa], end[qa]):
            for y in range(start[qb], end[qb]):
                if qa == qb and y <= x:
                    continue
                i, j = perm[x], perm[y]
                if j < i:
                    i, j = j, i
                dd, dr = 0.0, 0.0
                for k in range(dim):
                    step = d[i, k] - d[j, k]
                    dd += step * step
                    dr += (a[i, k] - a[j, k]) * step
                s = min(max(-dr / (dd if dd > 1e-12 else 1.0), 0.0), 1.0)  # within_on's, its _EPS
                gap2 = 0.0
                for k in range(dim):
                    g = (a[i, k] - a[j, k]) + s * (d[i, k] - d[j, k])
                    gap2 += g * g
                if gap2 >= cap2:
                    continue
                if found == size:
                    out_i = np.concatenate((out_i, np.zeros(size, dtype=np.int64)))
                    out_j = np.concatenate((out_j, np.zeros(size, dtype=np.int64)))
                    size *= 2
                out_i[found], out_j[found] = i, j
                found += 1
    return out_i[:found], out_j[:found]


@njit(cache=True, nogil=True)
def box_row(lo, hi, i, r):
    """The points j != i (increasing) whose box overlaps point i's, each expanded by ``r``, in at least one part
    of the motion: ``lo``, ``hi`` (W, N, D) the parts' boxes (:class:`.avoidance.base.LazyRows`' row test, the
    same comparisons)."""
    w_n, n, dim = lo.shape
    out = np.zeros(n, dtype=np.int64)
    found = 0
    for j in range(n):
        if j == i:
            continue
        for w in range(w_n):
            ok = True
            for k in range(dim):
                if not (lo[w, j, k] <= hi[w, i, k] + r and lo[w, i, k] <= hi[w, j, k] + r):
                    ok = False
                    break
            if ok:
                out[found] = j
                found += 1
                break
    return out[:found]


@njit(cache=True, nogil=True)
def track_boxes_near(i, starts, goals, r):
    """The points j != i (increasing) where, horizontally (x, y), j's start or slot lies in i's track's box
    expanded by ``r``, or i's start or slot in j's: a superset of :func:`.avoidance.waves._near`'s UAVs (a
    point within ``r`` of a segment lies in its box expanded by ``r``)."""
    n = starts.shape[0]
    out = np.zeros(n, dtype=np.int64)
    found = 0
    lo0, hi0 = min(starts[i, 0], goals[i, 0]) - r, max(starts[i, 0], goals[i, 0]) + r
    lo1, hi1 = min(starts[i, 1], goals[i, 1]) - r, max(starts[i, 1], goals[i, 1]) + r
    for j in range(n):
        if j == i:
            continue
        hit = False
        for p in range(2):
            x = starts[j, 0] if p == 0 else goals[j, 0]
            y = starts[j, 1] if p == 0 else goals[j, 1]
            if lo0 <= x <= hi0 and lo1 <= y <= hi1:
                hit = True
        if not hit:
            jl0, jh0 = min(starts[j, 0], goals[j, 0]) - r, max(starts[j, 0], goals[j, 0]) + r
            jl1, jh1 = min(starts[j, 1], goals[j, 1]) - r, max(starts[j, 1], goals[j, 1]) + r
            for p in range(2):
                x = starts[i, 0] if p == 0 else goals[i, 0]
                y = starts[i, 1] if p == 0 else goals[i, 1]
                if jl0 <= x <= jh0 and jl1 <= y <= jh1:
                    hit = True
        if hit:
            out[found] = j
            found += 1
    return out[:found]


@njit(cache=True, nogil=True)
def part_boxes(lo, hi):
    """``(lo, hi)`` (W, N, D) rearranged for :func:`row_within`: (N, W + 1, D), each point's W parts next to each
    other in memory, then its whole track's box (the parts' union) at index W."""
    w_n, n, dim = lo.shape
    blo, bhi = np.empty((n, w_n + 1, dim)), np.empty((n, w_n + 1, dim))
    for j in range(n):
        for k in range(dim):
            x_lo, x_hi = lo[0, j, k], hi[0, j, k]
            for w in range(w_n):
                blo[j, w, k], bhi[j, w, k] = lo[w, j, k], hi[w, j, k]
                x_lo, x_hi = min(x_lo, lo[w, j, k]), max(x_hi, hi[w, j, k])
            blo[j, w_n, k], bhi[j, w_n, k] = x_lo, x_hi
    return blo, bhi


@njit(cache=True, nogil=True)
def _box_row_nwd(blo, bhi, i, r):
    """:func:`box_row` on the boxes of :func:`part_boxes`: the same comparisons, after one on the whole tracks'
    boxes (a part's box lies in its track's, and float min / max and + r are monotone: a j whose whole box misses
    i's overlaps it in no part)."""
    n, w1, dim = blo.shape
    w_n = w1 - 1
    out = np.zeros(n, dtype=np.int64)
    found = 0
    for j in range(n):
        if j == i:
            continue
        ok = True
        for k in range(dim):
            if not (blo[j, w_n, k] <= bhi[i, w_n, k] + r and blo[i, w_n, k] <= bhi[j, w_n, k] + r):
                ok = False
                break
        if not ok:
            continue
        for w in range(w_n):
            ok = True
            for k in range(dim):
                if not (blo[j, w, k] <= bhi[i, w, k] + r and blo[i, w, k] <= bhi[j, w, k] + r):
                    ok = False
                    break
            if ok:
                out[found] = j
                found += 1
                break
    return out[:found]


@njit(cache=True, nogil=True)
def row_within(lo, hi, a, b, i, r_box, radius):
    """One row of a lazy broad phase (:class:`.avoidance.base.LazyRows`, the layers' ``_Rows``): the points j != i
    (increasing) that :func:`box_row` ``(lo, hi, i, r_box)`` finds (``lo``, ``hi`` here as :func:`part_boxes`
    arranges them) (the same comparisons) and whose synchronized
    closest approach (``a -> b``, the pair ordered as the broad phase orders it) is below ``radius``: the distance
    :func:`.geometry.closest_approach` computes, the same float64 operations in numpy's order (einsum's and
    ``norm``'s sums left to right, no fused multiply-add), so the same row bit for bit (tested on every third row
    of seven 16,000-UAV relay stages and their legs, and on random motions in ``tests/test_relay3.py``).

    Why: after the box test (~0.3 ms a row at 16,000 UAVs) the closest approach on its candidates -- 1,000-2,600
    of them on ``16000:479:11`` stage 2 and its relay legs, for rows of 50-210 -- was a dozen numpy calls on
    temporaries of that size, another ~0.2-0.3 ms; the parts' boxes, each UAV's side by side after its whole
    track's (:func:`part_boxes`; 52 % of the fleet fails that first test there), halve the box test. (Bisecting
    the parts' boxes on a sorted axis did not prune them: the boxes of those stages span 20-90 m of a 60-460 m
    fleet, 9,400-17,600 tests a row.)"""
    cand = _box_row_nwd(lo, hi, i, r_box)
    dim = a.shape[1]
    out = np.empty(len(cand), dtype=np.int64)
    kept = 0
    for t in range(len(cand)):
        j = cand[t]
        f, s_ = (j, i) if j < i else (i, j)
        dd = 0.0
        num = 0.0
        for k in range(dim):
            r0 = (a[f, k] - a[s_, k]) - 0.0
            dr = ((b[f, k] - b[s_, k]) - (a[f, k] - a[s_, k])) - 0.0
            dd += dr * dr
            num += r0 * dr
        s = -num / (dd if dd > 1e-12 else 1.0)
        if not dd > 1e-12:
            s = 0.0
        s = min(max(s, 0.0), 1.0)
        g2 = 0.0
        for k in range(dim):
            r0 = (a[f, k] - a[s_, k]) - 0.0
            dr = ((b[f, k] - b[s_, k]) - (a[f, k] - a[s_, k])) - 0.0
            g = r0 + s * dr
            g2 += g * g
        if np.sqrt(g2) < radius:
            out[kept] = j
            kept += 1
    return out[:kept]


@njit(cache=True, nogil=True, inline="always")
def _point_segment_xy(px, py, ax, ay, bx, by):
    """:func:`.geometry.point_segment_distance` of one point to one segment with every z zero: the same float64
    operations in numpy's order (a zero z adds an exact 0 to each sum, and a sum of two terms is the same in
    either order)."""
    abx, aby = bx - ax, by - ay
    l2 = abx * abx + aby * aby
    t = ((px - ax) * abx + (py - ay) * aby) / (l2 if l2 > 1e-12 else 1.0)
    if not l2 > 1e-12:
        t = 0.0
    t = min(max(t, 0.0), 1.0)
    dx, dy = (ax + t * abx) - px, (ay + t * aby) - py
    return np.sqrt(dx * dx + dy * dy)


@njit(cache=True, nogil=True)
def tracks_near(i, starts, goals, r_box, r):
    """:func:`.avoidance.waves._near` compiled: the points j that :func:`track_boxes_near` ``(i, starts, goals,
    r_box)`` finds (increasing) where, horizontally, j's start or slot is below ``r`` from i's track or i's start
    or slot below ``r`` from j's -- each distance :func:`_point_segment_xy`, the numpy one bit for bit.

    Why: a failing ``waves`` spreads the cross-wave neighbours of every UAV of a conflicting cluster it tries
    (``16000:149:12`` stage 2: 612 calls), and each call's four numpy distances over the box test's candidates
    were ~1 ms of numpy calls on small temporaries."""
    cand = track_boxes_near(i, starts, goals, r_box)
    out = np.empty(len(cand), dtype=np.int64)
    kept = 0
    ax, ay, bx, by = starts[i, 0], starts[i, 1], goals[i, 0], goals[i, 1]
    for t in range(len(cand)):
        j = cand[t]
        sx, sy, gx, gy = starts[j, 0], starts[j, 1], goals[j, 0], goals[j, 1]
        if (
            _point_segment_xy(sx, sy, ax, ay, bx, by) < r
            or _point_segment_xy(gx, gy, ax, ay, bx, by) < r
            or _point_segment_xy(ax, ay, sx, sy, gx, gy) < r
            or _point_segment_xy(bx, by, sx, sy, gx, gy) < r
        ):
            out[kept] = j
            kept += 1
    return out[:kept]
