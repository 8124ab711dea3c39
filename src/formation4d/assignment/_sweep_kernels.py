"""numba kernels of :mod:`.sparse`'s restricted problems (imported only when numba is installed; compiled once,
cached on disk): the dual sweep -- the largest prices below a start that are complementary-slack for an assignment
on the candidate edges, by a label-correcting shortest-path search that cancels the negative cycles it meets
(:func:`dual_sweep`) -- and the augmenting paths that find the optimum itself (:func:`augment`, successive
shortest paths by Dijkstra on reduced costs) with the same prices from one Dijkstra search (:func:`largest_below`).

No fast-math: every label is a float64 sum of the same terms as in the numpy sweep."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["dual_sweep", "augment", "augment_forest", "largest_below"]


@njit(cache=True, nogil=True)
def _cancel_cycles(pred, state, tol, moved):
    """Cancel every cycle of the predecessor graph ``pred`` = (node, row, cost) (node -> the node whose edge last
    lowered its price, -1 for none yet): every row on one moves to its predecessor edge's node (the dummy node m:
    unmatched), which lowers the cost by the cycle's weight. The graph is functional, so its cycles are disjoint
    and one colouring walk finds them all. The rows moved go to the front of ``moved`` (m + 1: each node of a
    cycle has one row). Returns (cycles cancelled, rows moved), or (-1, 0) when a cycle is not negative
    (numerical trouble)."""
    pnode, prow, pcost = pred
    sig, csig, p = state
    m1 = len(p)
    m = m1 - 1
    seen = np.full(m1, -1, dtype=np.int64)  # the walk that first reached a node
    found = 0
    count = 0
    for s0 in range(m1):
        x = s0
        while x >= 0 and seen[x] < 0:
            seen[x] = s0
            x = pnode[x]
        if x < 0 or seen[x] != s0:  # a root, or a node an earlier walk settled: no new cycle
            continue
        weight = 0.0
        y = x
        while True:
            weight += pcost[y] - csig[prow[y]]
            y = pnode[y]
            if y == x:
                break
        if not weight < -tol:
            return -1, 0
        y = x
        while True:
            i = prow[y]
            j = pnode[y]
            sig[i] = j if j < m else -1
            csig[i] = pcost[y]
            moved[count] = i
            count += 1
            y = j
            if y == x:
                break
        found += 1
    return found, count


@njit(cache=True, nogil=True)
def _swap(heap, pos, x, y):
    """Exchange heap entries ``x`` and ``y`` and their nodes' indices."""
    a, b = heap[x], heap[y]
    heap[x], heap[y] = b, a
    pos[b], pos[a] = x, y


@njit(cache=True, nogil=True)
def _sift_up(heap, pos, key, x):
    """Move heap entry ``x`` up to its place (a binary min-heap of nodes by ``key``, ``pos`` each node's index)."""
    while x > 0:
        parent = (x - 1) >> 1
        if not key[heap[x]] < key[heap[parent]]:
            break
        _swap(heap, pos, x, parent)
        x = parent


@njit(cache=True, nogil=True)
def _sift_down(heap, pos, key, x, size):
    """Move heap entry ``x`` down to its place among the first ``size`` entries."""
    while True:
        left = 2 * x + 1
        if left >= size:
            break
        child = left
        if left + 1 < size and key[heap[left + 1]] < key[heap[left]]:
            child = left + 1
        if not key[heap[child]] < key[heap[x]]:
            break
        _swap(heap, pos, x, child)
        x = child


@njit(cache=True, nogil=True)
def _heap_push(heap, pos, key, size, t):
    """Queue node ``t`` (or move it up after its key fell); returns the new size."""
    if pos[t] < 0:
        heap[size] = t
        pos[t] = size
        size += 1
    _sift_up(heap, pos, key, pos[t])
    return size


_HEAP_PASSES = 32
"""Nodes taken from the heap, in multiples of m + 1, before :func:`dual_sweep` goes on in FIFO order."""
_HEAP_BATCHES = 8
"""Batches of cycles cancelled in the heap phase before :func:`dual_sweep` goes on in FIFO order (captured
sweeps of 16000:251:0, :1 and :4, CPU per sweep, FIFO alone -> this: 0.27 -> 0.34, 0.15 -> 0.22, 0.37 ->
0.09, 0.22 -> 0.28, 1.01 -> 0.91, 0.34 -> 0.03 s; with no batch limit 0.41, 0.28, 0.03, 0.13, 1.00, 0.02 s;
ending at the first cycle, as slow as FIFO alone)."""


@njit(cache=True, nogil=True)
def _heap_phase(graph, state, tol, work):
    """The first phase of :func:`dual_sweep`: the nodes taken in order of how far their price fell from the
    start (a heap on ``p - p0``, smallest first). Prices that must fall far fall along long chains of edges, and
    a FIFO search re-lowers a chain's tail once per hop (~150 passes over all 16,001 nodes at 16,000 rows of a
    ground grid flown to a cloud, 16000:251:4, with only 8 cycles to cancel); the heap lowers most nodes once or
    twice. After cancelling cycles only the nodes with an edge into a moved row are queued again (the moved rows'
    constraints are the only ones that changed; the old own node lost one, which violates nothing). Stops after
    :data:`_HEAP_PASSES` (m + 1) nodes -- where cycles come one after another, each costs a large re-lowering
    here, and the FIFO search's restarts are faster -- or after :data:`_HEAP_BATCHES` batches of cycles, and
    returns (status, cycles cancelled, work, queue): status
    0 converged, 1 over the budget ``work[1]`` (``work[0]`` the relaxations so far), 2 numerical trouble, 3 not
    finished (``queue``: a mask of the nodes still queued)."""
    ptr, rows, costs, row_ptr, row_nodes, has_dummy = graph
    sig, csig, p = state
    m1 = len(p)
    m = m1 - 1
    base = p.copy()
    key = np.zeros(m1)
    pnode = np.full(m1, -1, dtype=np.int64)
    prow = np.zeros(m1, dtype=np.int64)
    pcost = np.zeros(m1)
    heap = np.arange(m1)  # every key 0: already a heap
    pos = np.arange(m1)
    moved = np.empty(m1, dtype=np.int64)
    size = m1
    cancels = 0
    every = max(1, m1 // 8)  # a search for cycles costs O(m + 1): 8 per pass
    batches = 0
    for pops in range(1, _HEAP_PASSES * m1 + 1):
        if size == 0:
            return 0, cancels, pos >= 0
        if pops % every == 0:
            found, count = _cancel_cycles((pnode, prow, pcost), state, tol, moved)
            if found < 0:
                return 2, cancels, pos >= 0
            if found > 0:
                cancels += found
                batches += 1
                if batches > _HEAP_BATCHES:  # cycles after cycles: the FIFO search, every node queued
                    return 3, cancels, np.ones(m1, dtype=np.bool_)
                pnode[:] = -1
                for q in range(count):
                    i = moved[q]
                    for e in range(row_ptr[i], row_ptr[i + 1]):
                        size = _heap_push(heap, pos, key, size, row_nodes[e])
                    if has_dummy[i]:
                        size = _heap_push(heap, pos, key, size, m)
        j, size = _heap_pop(heap, pos, key, size)
        pj = p[j]
        work[0] += ptr[j + 1] - ptr[j]
        if work[0] > work[1]:
            return 1, cancels, pos >= 0
        for e in range(ptr[j], ptr[j + 1]):
            i = rows[e]
            t = sig[i] if sig[i] >= 0 else m
            cand = pj + costs[e] - csig[i]
            if not cand < p[t] - tol:
                continue
            p[t] = cand
            pnode[t] = j
            prow[t] = i
            pcost[t] = costs[e]
            key[t] = cand - base[t]
            size = _heap_push(heap, pos, key, size, t)
    return (0 if size == 0 else 3), cancels, pos >= 0


@njit(cache=True, nogil=True)
def dual_sweep(graph, state, tol, budget):
    """Lower the prices ``state[2]`` (m + 1: the columns, then the dummy node m) to the largest ones with
    ``p[t(i)] <= p[j] + c_ij - csig_i`` within ``tol`` on every edge, where ``t(i)`` is row i's own node
    (``sig[i]``, or m when unmatched) and ``csig_i`` its own edge's cost: a label-correcting search over
    ``graph`` = (ptr (m + 2), rows, costs, row_ptr (n + 1), row_nodes, has_dummy (n)) -- every node's out-edges
    (a column's edges into it, the dummy's every row's dummy edge), and by row the columns with an edge into it
    (whether it has a dummy edge apart) -- first in heap order (:func:`_heap_phase`), then, if not done, in FIFO
    order. After every m + 1 nodes taken from the FIFO queue the predecessor graph is searched for cycles (every
    one is negative: a negative cycle would otherwise lower its prices lap after lap, each lap re-relaxing
    everything downstream of it); they are cancelled in ``state`` = (sig, csig, p) -- the cost falls -- and the
    search starts again from the prices it has. Either order converges to the same prices from the same start
    and cancellations (the largest feasible ones below); the queue always holds every node whose out-edges may
    be violated, so an empty queue is the proof. Returns (status, cycles cancelled): status 0 converged, 1 more
    than ``budget`` edge relaxations, 2 a cycle that is not negative (numerical trouble)."""
    ptr, rows, costs = graph[0], graph[1], graph[2]
    sig, csig, p = state
    m1 = len(p)
    m = m1 - 1
    work = np.array([0, budget], dtype=np.int64)
    status, cancels, queued = _heap_phase(graph, state, tol, work)
    if status != 3:
        return status, cancels
    pnode = np.full(m1, -1, dtype=np.int64)
    prow = np.zeros(m1, dtype=np.int64)
    pcost = np.zeros(m1)
    queue = np.empty(m1, dtype=np.int64)  # a ring: every node at most once in it
    inq = np.zeros(m1, dtype=np.bool_)
    moved = np.empty(m1, dtype=np.int64)
    pops = 0
    restart = False
    head = 0
    size = 0
    for x in range(m1):  # the heap phase's queue, in node order
        if queued[x]:
            queue[size] = x
            inq[x] = True
            size += 1
    while True:
        if restart:
            restart = False
            pnode[:] = -1
            for x in range(m1):
                queue[x] = x
                inq[x] = True
            head = 0
            size = m1
        if size == 0:
            return 0, cancels
        pops += 1
        if pops % m1 == 0:
            found, _ = _cancel_cycles((pnode, prow, pcost), state, tol, moved)
            if found < 0:
                return 2, cancels
            if found > 0:
                cancels += found
                restart = True
                continue
        j = queue[head]
        head = head + 1 if head + 1 < m1 else 0
        size -= 1
        inq[j] = False
        pj = p[j]
        work[0] += ptr[j + 1] - ptr[j]
        if work[0] > budget:
            return 1, cancels
        for e in range(ptr[j], ptr[j + 1]):
            i = rows[e]
            t = sig[i] if sig[i] >= 0 else m
            cand = pj + costs[e] - csig[i]
            if not cand < p[t] - tol:
                continue
            p[t] = cand
            pnode[t] = j
            prow[t] = i
            pcost[t] = costs[e]
            if not inq[t]:
                tail = head + size
                queue[tail if tail < m1 else tail - m1] = t
                inq[t] = True
                size += 1


@njit(cache=True, nogil=True)
def _heap_pop(heap, pos, key, size):
    """Take the node of least key off the heap; returns (node, new size)."""
    j = heap[0]
    size -= 1
    pos[j] = -1
    if size > 0:
        last = heap[size]
        heap[0] = last
        pos[last] = 0
        _sift_down(heap, pos, key, 0, size)
    return j, size


@njit(cache=True, nogil=True)
def _own_edge_costs(by_row, own):
    """Each row's own edge's cost (``own[i]`` its node: a column, or the dummy node m; -1 free: 0)."""
    row_ptr, row_nodes, row_costs, has_dummy, dD = by_row
    n = len(own)
    out = np.zeros(n)
    for i in range(n):
        t = own[i]
        if t < 0:
            continue
        hit = False
        for e in range(row_ptr[i], row_ptr[i + 1]):
            if row_nodes[e] == t:
                out[i] = row_costs[e]
                hit = True
                break
        if not hit:
            out[i] = dD[i]
    return out


@njit(cache=True, nogil=True, inline="always")
def _untouch(touched, ntouch, dist, done, pos):
    """Reset the search state of the ``ntouch`` nodes a Dijkstra search reached (``touched``) for the next search:
    unreached, unsettled, off the heap."""
    for q in range(ntouch):
        t = touched[q]
        dist[t] = np.inf
        done[t] = False
        pos[t] = -1


@njit(cache=True, nogil=True)
def augment(by_row, cap, own, p, budget, stop_free=-1):
    """Complete the partial assignment ``own`` (n: each row's node -- a column, or the dummy node m -- or -1 for
    free) to an optimum of the candidate-restricted problem by successive shortest augmenting paths (Dijkstra on
    the reduced costs ``c_it + p_t - u_i``, the Hungarian method's augmentation step), ``p`` (m + 1) the node
    prices, lowered-from and kept feasible: on entry every edge's reduced cost must be non-negative with every
    assigned row's own edge tight (``u_i`` its own edge's ``c + p``); so on return, with every row's own edge
    tight. ``by_row`` = (row_ptr (n + 1), row_nodes, row_costs, has_dummy (n), dD (n)): every row's candidate
    edges and its dummy edge; ``cap`` (m + 1): how many rows each node holds (1 a column, the spare count the
    dummy; more for merged identical columns). Each free row's search stops at the first node with room: with
    good prices most rows take their minimum at once and the rest move a few rows each. Rounding can make a
    reduced cost a few units negative; it is read as 0 (the caller proves the answer). Returns (status, work):
    0 done, 1 more than ``budget`` edge relaxations (or, once an eighth of the free rows are searched, on course
    for more: the searches grow longer as the columns with room run out, so a failing budget fails early), 2 no
    augmenting path (no perfect assignment on the candidates), 3 at most ``stop_free`` rows left free (a valid partial
    assignment: :func:`augment_forest` takes them)."""
    row_ptr, row_nodes, row_costs, has_dummy, dD = by_row
    n = len(own)
    m1 = len(p)
    m = m1 - 1
    held = np.zeros(m1, dtype=np.int64)
    head = np.full(m1, -1, dtype=np.int64)  # every node's rows, a doubly linked list
    nxt = np.full(n, -1, dtype=np.int64)
    prv = np.full(n, -1, dtype=np.int64)
    ocost = _own_edge_costs(by_row, own)
    for i in range(n):
        t = own[i]
        if t >= 0:
            held[t] += 1
            nxt[i] = head[t]
            if head[t] >= 0:
                prv[head[t]] = i
            head[t] = i
    dist = np.full(m1, np.inf)
    done = np.zeros(m1, dtype=np.bool_)
    pred_row = np.full(m1, -1, dtype=np.int64)
    pred_cost = np.zeros(m1)
    heap = np.empty(m1, dtype=np.int64)
    pos = np.full(m1, -1, dtype=np.int64)
    touched = np.empty(m1, dtype=np.int64)
    work = 0
    free = 0
    for i in range(n):
        if own[i] < 0:
            free += 1
    searched = 0
    for s in range(n):
        if own[s] >= 0:
            continue
        if 8 * searched >= free and work * free > budget * searched:
            return 1, work  # at this rate past the budget (and the later searches are the longer ones)
        if free - searched <= stop_free:
            return 3, work  # the caller takes the rest (a valid partial assignment)
        searched += 1
        size = 0
        ntouch = 0
        end = -1
        bound = np.inf  # the shortest path to a node with room found so far: nothing at or past it is queued
        # the source row: its edges at their reduced costs relative to its least one
        us = dD[s] + p[m] if has_dummy[s] else np.inf
        for e in range(row_ptr[s], row_ptr[s + 1]):
            v = row_costs[e] + p[row_nodes[e]]
            if v < us:
                us = v
        i = s
        ui = us
        dt = 0.0
        while True:
            hi = row_ptr[i + 1] + (1 if has_dummy[i] else 0)
            work += hi - row_ptr[i]
            for e in range(row_ptr[i], hi):
                if e < row_ptr[i + 1]:
                    t2, c = row_nodes[e], row_costs[e]
                else:
                    t2, c = m, dD[i]
                if done[t2]:
                    continue
                nd = max(dt + c + p[t2] - ui, dt)
                if not (nd < dist[t2] and nd < bound):
                    continue
                if dist[t2] == np.inf:
                    touched[ntouch] = t2
                    ntouch += 1
                dist[t2] = nd
                pred_row[t2] = i
                pred_cost[t2] = c
                if held[t2] < cap[t2]:
                    bound = nd
                    end = t2
                else:
                    size = _heap_push(heap, pos, dist, size, t2)
            i = nxt[i] if i != s else -1
            if i < 0:  # the node's rows are done: the next node to expand, the nearest queued below the bound
                if work > budget:
                    return 1, work
                while i < 0 and size > 0 and dist[heap[0]] < bound:
                    t, size = _heap_pop(heap, pos, dist, size)
                    done[t] = True
                    dt = dist[t]
                    i = head[t]
                if i < 0:
                    break
            ui = ocost[i] + p[own[i]]  # a row the node holds, tight: u_i = its own cost + p_t
        if end < 0:
            return 2, work
        d_end = bound
        for q in range(ntouch):  # the settled nodes' prices rise to keep every reduced cost non-negative
            t = touched[q]
            if done[t]:
                p[t] += d_end - dist[t]
        t = end
        while True:  # along the path every row moves to the node its edge reached
            i = pred_row[t]
            old = own[i]
            if old >= 0:
                held[old] -= 1
                if prv[i] >= 0:
                    nxt[prv[i]] = nxt[i]
                else:
                    head[old] = nxt[i]
                if nxt[i] >= 0:
                    prv[nxt[i]] = prv[i]
            own[i] = t
            ocost[i] = pred_cost[t]
            held[t] += 1
            prv[i] = -1
            nxt[i] = head[t]
            if head[t] >= 0:
                prv[head[t]] = i
            head[t] = i
            if old < 0:
                break
            t = old
        _untouch(touched, ntouch, dist, done, pos)
    return 0, work


@njit(cache=True, nogil=True)
def augment_forest(by_row, own, p, budget):
    """Complete the partial assignment ``own`` of a square problem (every node capacity 1, no dummy edges; the
    arguments as :func:`augment`'s, the same entry condition) by shortest augmenting paths found many at a time: one
    Dijkstra search from ALL the free rows at once (each from its least edge, at 0), every node labelled with the
    free row whose tree reached it, run until every free row has reached a free node or nothing is left; every tree
    that reached a free node gives the path to the first it reached, and the trees are disjoint, so the paths are.
    With ``D`` the longest path taken, every node settled at ``d < D`` rises by ``D - d``: the labels cut at ``D``
    are a feasible potential shift (every reduced cost stays non-negative) under which every path taken is tight,
    so the augmented assignment keeps the entry condition. Repeated until no row is free.

    The single-source searches of :func:`augment` grow long once the free nodes near the free rows are gone: the
    coarse level's prices leave whole regions short of nodes, and each of the last free rows settles most of the
    graph to reach one (16000:479:11 stage 2, distance cost, 16,000 rows, 317,747 candidate edges: the 100 longest
    searches relaxed 45 % of the 33.4 million edges of the augmentation from nothing, the largest all of them).
    One search from all of them settles the graph once for as many paths as trees reach a free node: with 4,000 rows
    left free by :func:`augment` (2.1 million relaxations), these searches finished it with 9.8 million (0.29 s in
    all, where the one-by-one searches took 0.61-0.81 s; the same assignment). Returns
    (status, work): 0 done, 1 more than ``budget`` edge relaxations (checked after each search: the partial
    assignment and prices are then valid for :func:`augment`), 2 no free row reaches a free node."""
    row_ptr, row_nodes, row_costs = by_row[0], by_row[1], by_row[2]
    n = len(own)
    m1 = len(p)
    owner = np.full(m1, -1, dtype=np.int64)
    ocost = np.zeros(n)
    for i in range(n):
        t = own[i]
        if t >= 0:
            owner[t] = i
            for e in range(row_ptr[i], row_ptr[i + 1]):
                if row_nodes[e] == t:
                    ocost[i] = row_costs[e]
                    break
    free = np.empty(n, dtype=np.int64)
    nf = 0
    for i in range(n):
        if own[i] < 0:
            free[nf] = i
            nf += 1
    dist = np.full(m1, np.inf)
    done = np.zeros(m1, dtype=np.bool_)
    src = np.full(m1, -1, dtype=np.int64)
    pred_row = np.full(m1, -1, dtype=np.int64)
    pred_cost = np.zeros(m1)
    heap = np.empty(m1, dtype=np.int64)
    pos = np.full(m1, -1, dtype=np.int64)
    touched = np.empty(m1, dtype=np.int64)
    used = np.zeros(n, dtype=np.int64)
    ends = np.empty(n, dtype=np.int64)
    work = 0
    phase = 0  # the search's stamp on the free rows whose tree has a path
    while nf > 0:
        phase += 1
        size = 0
        ntouch = 0
        for q in range(nf):
            s = free[q]
            us = np.inf
            for e in range(row_ptr[s], row_ptr[s + 1]):
                v = row_costs[e] + p[row_nodes[e]]
                if v < us:
                    us = v
            work += row_ptr[s + 1] - row_ptr[s]
            for e in range(row_ptr[s], row_ptr[s + 1]):
                t = row_nodes[e]
                nd = max(row_costs[e] + p[t] - us, 0.0)
                if nd < dist[t]:
                    if dist[t] == np.inf:
                        touched[ntouch] = t
                        ntouch += 1
                    dist[t] = nd
                    src[t] = s
                    pred_row[t] = s
                    pred_cost[t] = row_costs[e]
                    size = _heap_push(heap, pos, dist, size, t)
        ne = 0
        dstar = 0.0
        while size > 0 and ne < nf:
            t, size = _heap_pop(heap, pos, dist, size)
            done[t] = True
            dt = dist[t]
            if owner[t] < 0:
                if used[src[t]] != phase:
                    used[src[t]] = phase
                    ends[ne] = t
                    ne += 1
                    dstar = dt
                continue
            i = owner[t]
            ui = ocost[i] + p[t]
            work += row_ptr[i + 1] - row_ptr[i]
            for e in range(row_ptr[i], row_ptr[i + 1]):
                t2 = row_nodes[e]
                if done[t2]:
                    continue
                nd = max(dt + row_costs[e] + p[t2] - ui, dt)
                if nd < dist[t2]:
                    if dist[t2] == np.inf:
                        touched[ntouch] = t2
                        ntouch += 1
                    dist[t2] = nd
                    src[t2] = src[t]
                    pred_row[t2] = i
                    pred_cost[t2] = row_costs[e]
                    size = _heap_push(heap, pos, dist, size, t2)
        if ne == 0:
            return 2, work
        for q in range(ntouch):
            t = touched[q]
            if done[t] and dist[t] < dstar:
                p[t] += dstar - dist[t]
        for q in range(ne):
            t = ends[q]
            while True:
                i = pred_row[t]
                old = own[i]
                own[i] = t
                owner[t] = i
                ocost[i] = pred_cost[t]
                if old < 0:
                    break
                t = old
        _untouch(touched, ntouch, dist, done, pos)
        nf2 = 0
        for q in range(nf):
            if own[free[q]] < 0:
                free[nf2] = free[q]
                nf2 += 1
        nf = nf2
        if work > budget:
            return 1, work
    return 0, work


@njit(cache=True, nogil=True)
def largest_below(graph, state, potential, tol):
    """The prices of :func:`dual_sweep`'s fixed point -- the largest ``p`` below the start ``state[2]`` with
    ``p[t(i)] <= p[j] + c_ij - csig_i`` on every edge -- for an assignment with no negative cycle, by one
    Dijkstra search instead of label correcting: ``potential`` (m + 1) is a feasible price vector for it (the
    augmentation's, :func:`augment`), so every edge's weight reduced by it is non-negative, and the labels
    ``p - potential`` are shortest paths from every node's start. (Label correcting re-lowers long chains many
    times over; at 16,000 rows 0.1-2.3 s from the previous prices, where this takes ~0.03 s.) Writes the prices
    into ``state[2]`` and returns 0, or 2 when an edge is still violated by more than ``tol`` (rounding; the
    caller then sweeps)."""
    ptr, rows, costs = graph[0], graph[1], graph[2]
    sig, csig, p = state
    m1 = len(p)
    m = m1 - 1
    q = p.copy()  # a node without a finite potential (the square problem's unused dummy) keeps its start
    for t in range(m1):
        if np.isfinite(potential[t]):
            q[t] = p[t] - potential[t]
    heap = np.empty(m1, dtype=np.int64)
    pos = np.full(m1, -1, dtype=np.int64)
    size = 0
    for t in range(m1):
        if q[t] < np.inf:
            size = _heap_push(heap, pos, q, size, t)
    while size > 0:
        j, size = _heap_pop(heap, pos, q, size)
        qj = q[j] + potential[j]
        for e in range(ptr[j], ptr[j + 1]):
            i = rows[e]
            t = sig[i] if sig[i] >= 0 else m
            cand = max(qj + costs[e] - csig[i] - potential[t], q[j])
            if cand < q[t]:
                q[t] = cand
                size = _heap_push(heap, pos, q, size, t)
    for t in range(m1):
        if np.isfinite(potential[t]):
            p[t] = q[t] + potential[t]
    for j in range(m1):
        for e in range(ptr[j], ptr[j + 1]):
            i = rows[e]
            t = sig[i] if sig[i] >= 0 else m
            if p[t] > p[j] + costs[e] - csig[i] + tol:
                return 2
    return 0
