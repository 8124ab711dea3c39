"""numba kernel of :mod:`.sparse`'s dual sweep (imported only when numba is installed; compiled once, cached on
disk): the largest prices below a start that are complementary-slack for an assignment on the candidate edges,
by a FIFO label-correcting shortest-path search that cancels the negative cycles it meets.

No fast-math: every label is a float64 sum of the same terms as in the numpy sweep."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["dual_sweep"]


@njit(cache=True)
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


@njit(cache=True)
def _swap(heap, pos, x, y):
    """Exchange heap entries ``x`` and ``y`` and their nodes' indices."""
    a, b = heap[x], heap[y]
    heap[x], heap[y] = b, a
    pos[b], pos[a] = x, y


@njit(cache=True)
def _sift_up(heap, pos, key, x):
    """Move heap entry ``x`` up to its place (a binary min-heap of nodes by ``key``, ``pos`` each node's index)."""
    while x > 0:
        parent = (x - 1) >> 1
        if not key[heap[x]] < key[heap[parent]]:
            break
        _swap(heap, pos, x, parent)
        x = parent


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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
        j = heap[0]
        size -= 1
        pos[j] = -1
        if size > 0:
            last = heap[size]
            heap[0] = last
            pos[last] = 0
            _sift_down(heap, pos, key, 0, size)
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


@njit(cache=True)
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
