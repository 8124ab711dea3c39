"""numba kernel of :mod:`.sparse`'s dual sweep (imported only when numba is installed; compiled once, cached on
disk): the largest prices below a start that are complementary-slack for an assignment on the candidate edges,
by a FIFO label-correcting shortest-path search that cancels the negative cycles it meets.

No fast-math: every label is a float64 sum of the same terms as in the numpy sweep."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["dual_sweep"]


@njit(cache=True)
def _cancel_cycles(pred, state, tol):
    """Cancel every cycle of the predecessor graph ``pred`` = (node, row, cost) (node -> the node whose edge last
    lowered its price, -1 for none yet): every row on one moves to its predecessor edge's node (the dummy node m:
    unmatched), which lowers the cost by the cycle's weight. The graph is functional, so its cycles are disjoint
    and one colouring walk finds them all. Returns the number cancelled, or -1 when a cycle is not negative
    (numerical trouble)."""
    pnode, prow, pcost = pred
    sig, csig, p = state
    m1 = len(p)
    m = m1 - 1
    seen = np.full(m1, -1, dtype=np.int64)  # the walk that first reached a node
    found = 0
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
            return -1
        y = x
        while True:
            i = prow[y]
            j = pnode[y]
            sig[i] = j if j < m else -1
            csig[i] = pcost[y]
            y = j
            if y == x:
                break
        found += 1
    return found


@njit(cache=True)
def dual_sweep(graph, state, tol, budget):
    """Lower the prices ``state[2]`` (m + 1: the columns, then the dummy node m) to the largest ones with
    ``p[t(i)] <= p[j] + c_ij - csig_i`` within ``tol`` on every edge, where ``t(i)`` is row i's own node
    (``sig[i]``, or m when unmatched) and ``csig_i`` its own edge's cost: a FIFO label-correcting search over
    ``graph`` = (ptr (m + 2), rows, costs), every node's out-edges (a column's edges into it, the dummy's every
    row's dummy edge). After every m + 1 nodes taken from the queue the predecessor graph is searched for cycles
    (every one is negative: a negative cycle would otherwise lower its prices lap after lap, each lap re-relaxing
    everything downstream of it); they are cancelled in ``state`` = (sig, csig, p) -- the cost falls -- and the
    search starts again from the prices it has. Returns (status, cycles cancelled): status 0 converged, 1 more than
    ``budget`` edge relaxations, 2 a cycle that is not negative (numerical trouble)."""
    ptr, rows, costs = graph
    sig, csig, p = state
    m1 = len(p)
    m = m1 - 1
    pnode = np.full(m1, -1, dtype=np.int64)
    prow = np.zeros(m1, dtype=np.int64)
    pcost = np.zeros(m1)
    queue = np.empty(m1, dtype=np.int64)  # a ring: every node at most once in it
    inq = np.zeros(m1, dtype=np.bool_)
    work = 0
    pops = 0
    cancels = 0
    restart = True
    head = 0
    size = 0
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
            found = _cancel_cycles((pnode, prow, pcost), state, tol)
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
        work += ptr[j + 1] - ptr[j]
        if work > budget:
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
