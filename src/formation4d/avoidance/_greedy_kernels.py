"""numba kernels of the greedy placements of :mod:`.layers` (imported only when numba is installed; compiled once,
cached on disk): altitude layers once every horizontal row is known (:func:`place_layers`, what
``layers._place_batched`` does in runs of array operations) and the offsets' greedy (:func:`place_offsets`, what
``layers._offset_greedy`` does UAV by UAV). Both take each UAV in order and test its candidates one by one against
its placed neighbours, stopping at the first neighbour a candidate fails: most candidates fail on their first
neighbour or two, where the array forms evaluated every (neighbour, candidate) pair of a UAV that needed a retry
-- on ``16000:401:5`` stage 1 (32 layers), 2,927 runs and 25,918 array clearances; stage 2's offsets, 13,774.

No fast-math: :func:`polyline_clearance` is :func:`.base.offset_clearance` term for term, the float64 operations
of :func:`..geometry.point_segment_distance` in numpy's order (its ``einsum`` over three terms sums the first and
the third, then the second; ``norm`` the first two, then the third), and each decision is the same ``>=`` against
the same threshold, so the placements are the numpy ones (``tests/test_layers.py`` compares both)."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["polyline_clearance", "place_layers", "place_offsets", "place_wave0", "csr_rows"]

_EPS = 1e-12
""":data:`..geometry._EPS`: a segment shorter than its square root is a point."""


@njit(cache=True, nogil=True, inline="always")
def _origin_segment(a0, a1, a2, b0, b1, b2):
    """Distance from the origin to the segment a -> b (:func:`..geometry.point_segment_distance`)."""
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    l2 = (ab0 * ab0 + ab2 * ab2) + ab1 * ab1
    p0, p1, p2 = 0.0 - a0, 0.0 - a1, 0.0 - a2
    if l2 > _EPS:
        t = ((p0 * ab0 + p2 * ab2) + p1 * ab1) / l2
        t = min(max(t, 0.0), 1.0)
    else:
        t = 0.0
    x0, x1, x2 = a0 + t * ab0, a1 + t * ab1, a2 + t * ab2
    return np.sqrt((x0 * x0 + x1 * x1) + x2 * x2)


@njit(cache=True, nogil=True)
def polyline_clearance(a, b, h):
    """Distance from the origin to the polyline A -> A + H -> B + H -> B (:func:`.base.offset_clearance` of one
    pair: relative start ``a``, relative slot ``b``, relative shift ``h``, each three floats, m)."""
    (a0, a1, a2), (b0, b1, b2), (h0, h1, h2) = a, b, h
    c0, c1, c2 = a0 + h0, a1 + h1, a2 + h2
    d0, d1, d2 = b0 + h0, b1 + h1, b2 + h2
    d = _origin_segment(a0, a1, a2, c0, c1, c2)
    d = min(d, _origin_segment(c0, c1, c2, d0, d1, d2))
    return min(d, _origin_segment(d0, d1, d2, b0, b1, b2))


@njit(cache=True, nogil=True)
def _first_clear_layer(rel, lnb, k_n, cands, allowed, dh, u, eff):
    """The index in ``cands`` of the first ``allowed`` candidate layer whose polyline clearance (layer difference
    x ``dh`` along the unit ``u``) to each of the ``k_n`` neighbours (relative starts and slots ``rel`` (6, m),
    layers ``lnb``) is >= ``eff``, or -1. The neighbour a candidate fails on is moved first for the next."""
    for c in range(len(cands)):
        if not allowed[c]:
            continue
        clear = True
        for k in range(k_n):
            h = (cands[c] - lnb[k]) * dh
            d = polyline_clearance(
                (rel[0, k], rel[1, k], rel[2, k]), (rel[3, k], rel[4, k], rel[5, k]), (h * u[0], h * u[1], h * u[2])
            )
            if d < eff:
                clear = False
                if k > 0:  # the decision is an `all`: the order of the neighbours changes no decision
                    for r in range(6):
                        rel[r, 0], rel[r, k] = rel[r, k], rel[r, 0]
                    lnb[0], lnb[k] = lnb[k], lnb[0]
                break
        if clear:
            return c
    return -1


@njit(cache=True, nogil=True)
def _relative(i, j, k, starts, goals, rel):
    """Column ``k`` of ``rel`` (6, m): start_i - start_j, slot_i - slot_j."""
    for r in range(3):
        rel[r, k] = starts[i, r] - starts[j, r]
        rel[3 + r, k] = goals[i, r] - goals[j, r]


@njit(cache=True, nogil=True)
def place_layers(rest, rows, conflicts, state, motion, search, lift, unset):
    """The one-by-one greedy of ``layers._greedy_layers`` for the UAVs ``rest`` (in order) once every row is known
    (``rows`` = CSR (ptr, nbr)): each takes the first of the candidate layers (``search`` = (cands, floor on,
    floor in m, lowest heights (N,), lift of one layer in m): a UAV's allowed ones) at which the polyline
    clearance (``lift`` = (dh, unit u, eff): layer difference x dh along u) to every placed neighbour is >= eff;
    a UAV with no straight-line conflict placed (``conflicts`` = (cptr, cnbr, shortcut: 0 none, 1 some, 2
    always tested)) and no placed neighbour off its line takes 0 untested. ``state`` = (L, off_line), ``unset``
    in L: not placed; both updated in place. ``motion`` = (starts, goals). Returns -1, or the position in
    ``rest`` of the first UAV with no clear layer."""
    ptr, nbr = rows
    cptr, cnbr, shortcut = conflicts
    L, off_line = state
    starts, goals = motion
    cands, floor_on, floor_m, low, dz = search
    dh, u, eff = lift
    m = 0
    for q in range(len(rest)):
        i = rest[q]
        m = max(m, ptr[i + 1] - ptr[i])
    rel, lnb = np.empty((6, m)), np.empty(m, dtype=np.int64)
    allowed = np.ones(len(cands), dtype=np.bool_)
    for q in range(len(rest)):
        i = rest[q]
        if shortcut[i] < 2 and off_line[i] == 0:
            take = True
            if shortcut[i] != 0:
                for k in range(cptr[i], cptr[i + 1]):
                    if L[cnbr[k]] != unset:
                        take = False
                        break
            if take:
                L[i] = 0
                continue
        k_n = 0
        for k in range(ptr[i], ptr[i + 1]):
            j = nbr[k]
            if L[j] != unset:
                _relative(i, j, k_n, starts, goals, rel)
                lnb[k_n] = L[j]
                k_n += 1
        if k_n == 0:
            L[i] = 0
            continue
        if floor_on:
            for c in range(len(cands)):
                allowed[c] = low[i] + cands[c] * dz >= floor_m - 1e-6
        c = _first_clear_layer(rel, lnb, k_n, cands, allowed, dh, u, eff)
        if c < 0:
            return q
        L[i] = cands[c]
        if L[i] != 0:
            for k in range(ptr[i], ptr[i + 1]):
                off_line[nbr[k]] += 1
    return -1


@njit(cache=True, nogil=True)
def place_wave0(order, rows, stop, state, motion, search, test):
    """The main wave's greedy of ``waves.waves`` for the UAVs ``order`` (``rows`` = CSR (ptr, nbr) over the
    positions of ``order``), while it needs no cross-wave test: each takes wave 0 and the first of the candidate
    layers (``search`` = (cands, floor in m, lowest heights (N,)): negative ones only where the floor allows) at
    which the polyline clearance (``test`` = (dh, eff, unset): layer difference x dh along z) to every neighbour
    placed in wave 0 is >= eff. ``state`` = (W, L), ``unset`` in W: not placed; both updated in place.
    ``motion`` = (starts, goals). Returns the position of the first UAV it leaves to the caller -- one with
    ``stop`` set (UAVs placed in other waves are near it) or with no clear layer -- else ``len(order)``."""
    ptr, nbr = rows
    W, L = state
    starts, goals = motion
    cands, floor_m, low = search
    dh, eff, unset = test
    m = 0
    for q in range(len(order)):
        m = max(m, ptr[q + 1] - ptr[q])
    rel, lnb = np.empty((6, m)), np.empty(m, dtype=np.int64)
    allowed = np.ones(len(cands), dtype=np.bool_)
    up = np.zeros(3)
    up[2] = 1.0
    for q in range(len(order)):
        i = order[q]
        if stop[i]:
            return q
        k_n = 0
        for k in range(ptr[q], ptr[q + 1]):
            j = nbr[k]
            if W[j] == 0:
                _relative(i, j, k_n, starts, goals, rel)
                lnb[k_n] = L[j]
                k_n += 1
        for c in range(len(cands)):
            allowed[c] = cands[c] >= 0 or low[i] + cands[c] * dh >= floor_m - 1e-6
        c = _first_clear_layer(rel, lnb, k_n, cands, allowed, dh, up, eff)
        if c < 0:
            return q
        W[i], L[i] = 0, cands[c]
    return len(order)


@njit(cache=True, nogil=True)
def place_offsets(order, rows, shifts, state, motion, eff):
    """The greedy of ``layers._offset_greedy`` for the UAVs ``order`` with ``rows`` (CSR (ptr, nbr) over the
    positions of ``order``: row q is ``order[q]``'s): each takes the first shift of ``shifts`` = (cands (C, 3),
    allowed (N, C), free (N,)) it may take whose polyline clearance to every placed neighbour (relative shift: its
    minus theirs) is >= ``eff``; a UAV with ``free`` set whose placed neighbours are all unshifted takes
    ``cands[0]`` untested. ``state`` = (H, placed), updated in place; ``motion`` = (starts, goals). Returns -1, or
    the position in ``order`` of the first UAV with none."""
    ptr, nbr = rows
    cands, allowed, free = shifts
    H, placed = state
    starts, goals = motion
    m = 0
    for q in range(len(order)):
        m = max(m, ptr[q + 1] - ptr[q])
    ax, ay, az = np.empty(m), np.empty(m), np.empty(m)
    bx, by, bz = np.empty(m), np.empty(m), np.empty(m)
    hx, hy, hz = np.empty(m), np.empty(m), np.empty(m)
    for q in range(len(order)):
        i = order[q]
        k_n = 0
        shifted = False
        for k in range(ptr[q], ptr[q + 1]):
            j = nbr[k]
            if placed[j]:
                ax[k_n], ay[k_n], az[k_n] = (
                    starts[i, 0] - starts[j, 0],
                    starts[i, 1] - starts[j, 1],
                    starts[i, 2] - starts[j, 2],
                )
                bx[k_n], by[k_n], bz[k_n] = (
                    goals[i, 0] - goals[j, 0],
                    goals[i, 1] - goals[j, 1],
                    goals[i, 2] - goals[j, 2],
                )
                hx[k_n], hy[k_n], hz[k_n] = H[j, 0], H[j, 1], H[j, 2]
                shifted |= H[j, 0] != 0.0 or H[j, 1] != 0.0 or H[j, 2] != 0.0
                k_n += 1
        if free[i] and not shifted:
            H[i] = cands[0]
            placed[i] = True
            continue
        got = False
        for c in range(cands.shape[0]):
            if not allowed[i, c]:
                continue
            clear = True
            for k in range(k_n):
                d = polyline_clearance(
                    (ax[k], ay[k], az[k]),
                    (bx[k], by[k], bz[k]),
                    (cands[c, 0] - hx[k], cands[c, 1] - hy[k], cands[c, 2] - hz[k]),
                )
                if d < eff:
                    clear = False
                    if k > 0:  # the neighbour that failed first is tried first next (the decision is an `all`)
                        ax[0], ax[k] = ax[k], ax[0]
                        ay[0], ay[k] = ay[k], ay[0]
                        az[0], az[k] = az[k], az[0]
                        bx[0], bx[k] = bx[k], bx[0]
                        by[0], by[k] = by[k], by[0]
                        bz[0], bz[k] = bz[k], bz[0]
                        hx[0], hx[k] = hx[k], hx[0]
                        hy[0], hy[k] = hy[k], hy[0]
                        hz[0], hz[k] = hz[k], hz[0]
                    break
            if clear:
                H[i] = cands[c]
                got = True
                break
        if not got:
            return q
        placed[i] = True
    return -1


@njit(cache=True, nogil=True)
def csr_rows(n, pairs):
    """``(ptr, nbr)``: every UAV's row of the pairs (P, 2), as ``base._csr`` orders it (a counting sort, stable:
    the pairs' second members in pair order, then their first members in pair order)."""
    ptr = np.zeros(n + 1, dtype=np.int64)
    for p in range(pairs.shape[0]):
        ptr[pairs[p, 0] + 1] += 1
        ptr[pairs[p, 1] + 1] += 1
    for i in range(n):
        ptr[i + 1] += ptr[i]
    fill = ptr[:-1].copy()
    nbr = np.empty(2 * pairs.shape[0], dtype=np.int64)
    for p in range(pairs.shape[0]):
        i = pairs[p, 0]
        nbr[fill[i]] = pairs[p, 1]
        fill[i] += 1
    for p in range(pairs.shape[0]):
        j = pairs[p, 1]
        nbr[fill[j]] = pairs[p, 0]
        fill[j] += 1
    return ptr, nbr
