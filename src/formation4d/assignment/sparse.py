"""Task assignment for thousands of UAVs: sparse column generation with an LP-duality certificate.

The problem is the linear assignment problem: a permutation ``sigma`` minimising
``sum_i c(start_i, goal_sigma(i))`` with ``c = |a - b|^2`` (``"squared"``, CAPT's cost) or ``|a - b|``
(``"distance"``). A dense solver needs the whole N x N matrix and O(N^3) time; here only a sparse set of
candidate edges is solved exactly and the answer is then *proved* optimal against every edge:

1. **Prices.** Column prices ``p`` (the negated column duals) come from a half-size subsample of both sides
   (per cell of a Morton curve on the points' lattice, checkerboard first: :func:`_half`) solved the same way
   (recursively, multiscale), extended to every slot by the c-transform ``p(b) = max_i (u_i - c(a_i, b))`` over
   the subsample's row duals ``u``.
2. **Candidates.** Each UAV's ``k`` best slots under the prices, ``argmin_j c_ij + p_j``, and each slot's
   ``k`` best UAVs under the row duals. For the squared cost this is an exact nearest-neighbour query in a
   lifted space (a k-d tree over ``(b_j, sqrt(p_j - min p))`` queried at ``(a_i, 0)``); for the distance cost
   it is an exact scan over all columns (:mod:`.scan`: compiled with numba when installed, else numpy); with
   numba the squared cost's large queries take the same compiled scan.
3. **Sparse exact solve.** The assignment problem restricted to the candidate edges is solved on reduced costs
   ``c_ij + p_j - u_i`` (the same optimum: row and column constants change every perfect matching by the same
   amount). With numba, first by successive shortest augmenting paths in float (:func:`_augmented`, Dijkstra on the
   reduced costs from the prices ``p``): from the previous round's optimum, only the rows whose own edge is no longer
   their least searched for, or from nothing, each search ending at the first column with room (from nothing on a
   square problem, once a quarter of the rows are left free, the searches from all of them at once instead:
   :data:`_FOREST_FREE`) -- within a work budget, past which (prices still far off, the distance cost's near-ties)
   the next solver takes over: OR-tools' cost-scaling push-relabel solver (Goldberg-Kennedy, integer costs) when it
   is installed, and else -- or when its rounded-integer answer is not optimal in float -- lapx's sparse
   Jonker-Volgenant (``lap.lapmod``). At 16,000 UAVs OR-tools takes about 0.3 s where lapmod takes 5 s; the
   augmenting paths 0.01-0.05 s from the previous round's optimum, 0.03-0.3 s from nothing with the squared cost.
4. **Duals.** Prices for which the sparse optimum is complementary-slack on every candidate edge are the
   shortest-path potentials of the difference constraints ``p[sigma(i)] - p[j] <= c_ij - c_i,sigma(i)``
   (no negative cycle because ``sigma`` is optimal on the candidate set); a label-correcting search warm-started
   from the previous prices finds them (compiled with numba, :mod:`._sweep_kernels`: the nodes first in order of
   how far their price fell, then in FIFO order; else a vectorised Bellman-Ford) and, by converging at all,
   proves ``sigma`` optimal on the candidates.
   OR-tools' optimum for rounded integer costs may miss float near-ties: the sweep then finds the negative
   cycles in its predecessor graph and cancels them (each lowers the cost), so a float-suboptimal answer is
   repaired in milliseconds instead of sweeping n + m + 2 times and solving again. After the augmenting paths
   the same prices (the sweep's fixed point) come from one Dijkstra search instead: their own prices are a
   feasible potential, so every edge's reduced weight is non-negative.
5. **Certificate.** For ANY prices ``p``, ``LB = sum_i min_j (c_ij + p_j) - sum_j p_j`` is a lower bound on
   the optimum over all N! permutations (LP duality); the row minima are exact over all N columns (exact
   nearest-neighbour query or dense scan; from one round to the next the compiled scan remembers a lower bound
   per block of columns, :class:`.scan.RowMinima`). If every UAV's slot attains its row minimum, the assignment is
   optimal over the full problem; otherwise the violating edges join the candidate set and steps 3-5 repeat.

With the squared cost, an axis on which every start (or every goal) has the same coordinate -- all UAVs on the ground --
only adds a per-slot (per-UAV) constant, so it is dropped exactly before solving. Slots stacked vertically then become
identical columns; a square problem merges them into one column of that capacity and solves the transport problem
(OR-tools' min-cost flow, the dual sweep with capacities, one price per point: :func:`_grouped`), identical starts by
the transposed problem. From the second round on, the restricted problem starts from the previous round's optimum (the
augmenting paths', else repaired by the sweep's cycle cancelling). An axis that most rows but not all share a coordinate
on (an upright text at y = 0 and the fleet's spares back home on the ground) cannot be dropped; the columns that differ
only on it are then identical up to a column constant for the rows on that plane, and those rows take their candidates
spread over the projected groups as over exact twins (:func:`_plane_twins`); only the candidates change, the certificate
is the same.

If the loop has not certified within ``max_iterations`` / ``max_seconds``, the best assignment found is made
pairwise-swap-stable (no exchange of two UAVs' slots lowers the cost -- all CAPT's separation proof needs)
and returned with ``optimal=False`` and the proven relative ``gap`` to the optimum.

Every top-level round reports one ``"assignment"`` event through :func:`formation4d.progress.emit` (the round of
the budget, the rows still off their minimum and the proven gap); the coarse levels are silent.

Certificates are checked in floating point: "optimal" means every row attains its minimum within
``1e-12`` of the instance's cost scale, so the true relative gap is below about ``N * 1e-12``.

**Rectangular problems** (M slots for N UAVs, M != N). The larger side becomes the rows (UAVs when there are
spares, slots when some stay empty; the costs are symmetric), so every column is matched and |N - M| rows are
not: the square problem with |N - M| identical dummy columns of cost 0, kept as ONE dummy column of capacity
|N - M| with one price ``pD``. Row duals ``u_i = min(min_j c_ij + p_j, pD)``; for ANY ``(p, pD)``,
``LB = sum_i u_i - sum_j p_j - |N - M| pD`` is a lower bound on the optimum, and the assignment is optimal when
every row attains its ``u_i`` (an unmatched row: ``pD``). The row minima over the real columns are the same exact
k-d tree queries, the dummy a constant. Prices: half-size subsamples of both sides (so of the dummies too),
recursively, with ``pD`` the value that leaves the rows with the largest row minima unmatched. The restricted
problem (candidate edges plus every row's dummy edge) is solved by OR-tools -- its min-cost flow with one dummy
node of demand |N - M|, or, when the dummies are few, its assignment solver with explicit dummy columns joined
to the likeliest unmatched rows -- and proved optimal in float by the dual sweep generalised to the dummy (its
price is the minimum over the rows it holds); scipy's exact sparse LAPJVsp
(``min_weight_full_bipartite_matching``, no dummies needed) solves it when that proof fails or OR-tools is absent.
Constant axes: a column constant (every row point at the same coordinate) is paid once per column in every
assignment and is dropped; a row constant ``f_i`` is paid only by matched rows, so it is subtracted from ALL of
row i's edges including its dummy edge (dummy cost ``-f_i``: ``u_i = min(min_j c_ij + p_j, pD - f_i)``), which
is exact -- ground starts flying to an airborne formation with more slots than UAVs (the slots' altitudes decide
which stay empty) keep their 2D queries. Uncertified within the budget: the dense exact solve when N M is at
most 50 M pairs, else the best assignment with ``optimal=False`` and its proven gap (not swap-stabilised).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from ..errors import InputError
from ..progress import emit
from .costs import COSTS, cost_matrix
from .scan import RowMinima, compiled_applies, have_numba, row_best
from .scan import chunks as _chunks

__all__ = [
    "FastAssignment",
    "assign_fast",
    "assignment_cost",
    "lower_bound",
    "swap_stabilize",
    "improving_swaps",
    "reverse_warm_start",
]

_DENSE_MAX = 600  # below this a dense solve is faster than anything clever
_BASE = 300  # multiscale recursion stops here (prices from plain nearest neighbours)
_COARSE_ITERS = 10


@dataclass(frozen=True)
class FastAssignment:
    """Result of :func:`assign_fast`; UAVs and slots 0-based."""

    slot_of_uav: np.ndarray
    """(N,) int64: UAV i flies to slot ``slot_of_uav[i]``; -1 for a spare (fewer slots than UAVs)."""
    cost: str
    """``"squared"`` or ``"distance"``."""
    total_cost: float
    """Sum of the cost over the UAVs that fly to a slot (m^2 for squared, m for distance)."""
    lower_bound: float
    """Proven lower bound on the optimum (LP dual bound), in the same unit."""
    optimal: bool
    """True when certified optimal (every row attains its dual minimum, or a dense exact solve)."""
    gap: float
    """(total_cost - lower_bound) / total_cost, clamped at 0; an upper bound on the relative excess."""
    iterations: int
    """Column-generation rounds at the top level (0 for the dense path)."""
    seconds: float
    """Wall time of the call."""
    method: str
    """``"dense"``, ``"trivial"`` or ``"column-generation"`` (+ ``"+swap"`` when swap-stabilised)."""
    swap_stable: bool
    """True when no exchange of two UAVs' slots lowers the cost (always true when optimal)."""
    row_duals: np.ndarray | None = None
    """(N,) the certificate's row duals ``u`` (with :attr:`prices`: ``u_i = min_j c_ij + p_j``, attained at every
    UAV's own slot), in the problem's own coordinates; None for the dense and trivial paths."""
    prices: np.ndarray | None = None
    """(N,) the certificate's column prices ``p``."""
    dummy_price: float | None = None
    """Rectangular problems: the price ``pD`` of the dummy side, in the orientation solved (rows = the larger
    side: UAVs when there are spares, slots when some stay empty; :attr:`row_duals` and :attr:`prices` are then
    that orientation's row duals (length max(N, M)) and column prices (length min(N, M)), with
    ``u_i = min(min_j c_ij + p_j, pD)``); None for square problems."""


# ----------------------------------------------------------------------------------------------- costs


def _pair_cost(A, B, rows, cols, cost):
    d2 = ((A[rows] - B[cols]) ** 2).sum(axis=1)
    return d2 if cost == "squared" else np.sqrt(d2)


def assignment_cost(starts, goals, slot_of_uav, cost: str = "squared") -> float:
    """Total cost of an assignment, over the UAVs with a slot (``-1``: a spare, no cost)."""
    A = np.asarray(starts, float)
    B = np.asarray(goals, float)
    perm = np.asarray(slot_of_uav)
    on = np.flatnonzero(perm >= 0)
    return float(_pair_cost(A, B, on, perm[on], cost).sum())


def _unique(keys):
    """Sorted distinct values of an int64 array, by one sort (numpy 2.4's hash-based ``np.unique`` takes 7 s on
    the 600,000 candidate keys of a 16,000-UAV round where a sort takes 0.1 s)."""
    s = np.sort(keys)
    if len(s) < 2:
        return s
    return s[np.concatenate([[True], s[1:] != s[:-1]])]


# --------------------------------------------------------------------------- best columns under prices


def _flatten_prices(A, B, p):
    """Move the quadratic trend of the prices into the query points, for the squared cost.

    With ``p(b) = lam |b|^2 + mu . b + r(b)`` (``lam``, ``mu`` a least-squares fit, ``1 + lam > 0``),
    ``|a - b|^2 + p(b) = s |b - a'|^2 + r(b) + const(a)`` with ``s = 1 + lam`` and ``a' = (a - mu / 2) / s``, so
    for every row the columns minimising ``c_ab + p_b`` are exactly those minimising ``|b - a'|^2 + r(b) / s``.
    Prices of a large transport (a square flown into a disc) are close to quadratic, so ``r`` is small and the
    lifted k-d tree query stays local. Returns ``(a', r, s)``."""
    X = np.column_stack([(B * B).sum(axis=1), B, np.ones(len(B))])
    coef, *_ = np.linalg.lstsq(X, p, rcond=None)
    lam, mu = float(coef[0]), coef[1:-1]
    if not (np.isfinite(coef).all() and 1.0 + lam > 0.1):  # no usable trend: leave the prices as they are
        return A, p, 1.0
    s = 1.0 + lam
    return (A - 0.5 * mu) / s, p - X[:, :-1] @ coef[:-1], s


def _row_best(A, B, p, k, cost):
    """For every row i: the k columns minimising c_ij + p_j (exactly), as (idx (n,k), value (n,k)): an exact
    scan of all columns (:func:`.scan.row_best`, compiled), or, for the squared cost where the compiled scan does
    not apply (:func:`.scan.compiled_applies`: small calls, no numba), a lifted k-d tree query. (The k-d tree
    query searched far where the prices' residual ``r`` is large -- 1.1 s for k = 1 and 2.6 s for k = 16 at
    16,100 x 16,100 on a text flown into a cloud, 16000:97:7 stage 2 -- where the scan takes 0.1-0.3 s.)"""
    n = len(B)
    k = min(k, n)
    if cost == "squared" and not compiled_applies(A, B, k):
        Aq, r, s = _flatten_prices(A, B, p)
        lift = np.sqrt(np.maximum(r - r.min(), 0.0) / s)
        tree = cKDTree(np.column_stack([B, lift]))
        _, idx = tree.query(np.column_stack([Aq, np.zeros(len(A))]), k=k, workers=-1)
        idx = idx.reshape(len(A), k)
        val = _pair_cost(A, B, np.repeat(np.arange(len(A)), k), idx.ravel(), cost).reshape(len(A), k) + p[idx]
        return idx, val
    return row_best(A, B, p, k, cost == "squared")  # an exact scan (compiled when numba is installed)


def _row_min(A, B, p, cost):
    """Exact u_i = min_j c_ij + p_j over all columns, and the argmin."""
    idx, val = _row_best(A, B, p, 1, cost)
    return val[:, 0], idx[:, 0]


def lower_bound(starts, goals, p, cost: str = "squared") -> float:
    """The LP dual bound ``sum_i min_j (c_ij + p_j) - sum_j p_j`` for any column prices ``p``."""
    A = np.asarray(starts, float)
    B = np.asarray(goals, float)
    p = np.asarray(p, float)
    u, _ = _row_min(A, B, p, cost)
    return float(u.sum() - p.sum())


# ------------------------------------------------------------------------------------ sparse machinery


def _have_ortools() -> bool:
    try:
        from ortools.graph.python import linear_sum_assignment  # noqa: F401
    except ImportError:
        return False
    return True


_LEVELS_COMPILED = 1e6
"""OR-tools' integer cost levels when the compiled dual sweep proves (and repairs) its answers: cost scaling runs a
phase per factor of its scaling step in the cost range, so fewer levels are fewer phases, and the near-ties that
the coarser rounding merges leave short negative cycles that the compiled sweep cancels in milliseconds. At
16,000 UAVs (CPU of the whole stage, load 5): 16000:47:13 (ground to a cube with empty slots) 7.2 s -> 4.3 s,
16000:97:11 6.1 -> 4.4 s, 16000:97:4 stage 1 5.2 -> 3.6 s, 16000:97:7 stage 2 3.6 -> 3.2 s; 1e5 levels gave the
same within the noise, 1e7 less (5.0, 5.8, 3.7 s). The numpy sweep's repairs are slower: it keeps 1e12."""


def _ortools_levels(n):
    """Integer cost levels for OR-tools at n UAVs (see :func:`_ortools_solve`): :data:`_LEVELS_COMPILED` with the
    compiled dual sweep, 1e12 with the numpy one, at most what OR-tools' int64 range allows."""
    return min(_LEVELS_COMPILED if have_numba() else 1e12, 2.0**62 / (16.0 * (n + 1) ** 2))


def _ortools_solve(n, rows, cols, red):
    """OR-tools' cost-scaling push-relabel assignment (Goldberg-Kennedy) on the candidate edges, with the
    reduced costs rounded to integers (it takes integer costs). Optimal for the rounded costs only: the caller
    proves it optimal for the float costs (:func:`_duals` converges only then) and otherwise solves again
    exactly with lapmod. Returns None when OR-tools reports no solution or a possible overflow.

    The integer range: OR-tools scales costs by (n + 1) and bounds price changes by a further factor of about
    n (its ``linear_assignment.h`` refuses with POSSIBLE_OVERFLOW beyond int64), so costs are kept below
    2^62 / (16 (n + 1)^2) -- about 1.1e9 levels at 16,000 UAVs."""
    from ortools.graph.python import linear_sum_assignment

    a = linear_sum_assignment.SimpleLinearSumAssignment()
    a.add_arcs_with_cost(rows.astype(np.int64), cols.astype(np.int64), _integer_costs(red, _ortools_levels(n)))
    if a.solve() != a.OPTIMAL:
        return None
    return np.fromiter((a.right_mate(i) for i in range(n)), dtype=np.int64, count=n)


def _solve_and_price(n, rows, cols, c_edge, p, u_edge, scale, warm=None):
    """The candidate-restricted optimum and complementary-slack prices for it: with numba the augmenting paths
    from the previous round's optimum ``warm`` or from nothing (:func:`_augmented`); past their budget, or without
    numba, the previous round's optimum repaired by the dual sweep's cycle cancelling when given (every edge of it is
    still a candidate; the edges added since make short negative cycles), else OR-tools (fast), proved optimal in float
    by the dual sweep (which repairs it by cycle cancelling when it is not); lapmod (exact in float) when that proof
    fails within :func:`_sweep_cap` sweeps or OR-tools is absent."""
    if have_numba():
        g = _Edges(n, n, rows, cols, c_edge, np.full(n, np.inf))
        res = _augmented(g, np.append(np.ones(n, np.int64), 0), warm, p, np.inf, u_edge, scale)
        if res is not None:
            return res[:2]
    if warm is not None:
        res = _duals(n, rows, cols, c_edge, warm, p, scale, max_sweeps=_sweep_cap(n, n))
        if res is not None:
            return res
    red = c_edge + p[cols] - u_edge[rows]
    red -= min(0.0, red.min())  # non-negative (the minimum is ~0 by construction)
    if _have_ortools():
        sig = _ortools_solve(n, rows, cols, red)
        if sig is not None:
            res = _duals(n, rows, cols, c_edge, sig, p, scale, max_sweeps=_sweep_cap(n, n))
            if res is not None:
                return res
    sig = _sparse_solve(n, rows * n + cols, red)  # the candidate keys, sorted
    res = _duals(n, rows, cols, c_edge, sig, p, scale)
    return (sig, None) if res is None else res


def _sparse_solve(n, key, red):
    """Exact LAP on candidate edges ``key = row * n + col`` (sorted, unique) with non-negative costs ``red``
    (lapx's sparse Jonker-Volgenant, ``lap.lapmod``)."""
    import lap  # lapx

    cols = key % n
    rows = key // n
    red = red.copy()
    top = red.max()
    if top > 0:  # lapmod wants values below lap.LARGE (1e6); scaling keeps the optimum
        red *= 1e5 / top
    ii = np.searchsorted(rows, np.arange(n + 1)).astype(np.int32)
    x, _ = lap.lapmod(n, np.ascontiguousarray(red, dtype=np.float64), ii, cols.astype(np.int32), return_cost=False)
    return np.asarray(x, dtype=np.int64)


def _segment_min(vals, starts_idx):
    return np.minimum.reduceat(vals, starts_idx)


def _ranges(ptr, which):
    """Flat indices of the CSR ranges ``ptr[w] : ptr[w + 1]`` for ``w`` in ``which``, and each range's start in
    the flat array (every range must be non-empty)."""
    lo, hi = ptr[which], ptr[which + 1]
    length = hi - lo
    starts = np.concatenate([[0], np.cumsum(length)[:-1]])
    flat = np.arange(int(length.sum())) + np.repeat(lo - starts, length)
    return flat, starts


def _duals(n, rows, cols, c_edge, sig, p0, scale, max_sweeps=None):
    """``(sig, p)``: prices p with c_ij + p_j >= c_i,sig(i) + p_sig(i) on every candidate edge, for ``sig`` or
    ``sig`` improved by cancelling negative cycles: the sweep of :func:`_rect_duals` for a square problem (no
    dummy column: every row matched). None if it has not converged (numerical trouble, or ``max_sweeps``)."""
    res = _rect_duals(_Edges(n, n, rows, cols, c_edge, np.full(n, np.inf)), sig, p0, np.inf, scale, max_sweeps)
    return None if res is None else res[:2]


def _sweep_cap(n, m):
    """Sweeps granted to the proof of OR-tools' answer before the exact solver takes over: a converging sweep
    takes tens to a few hundred at 16,000 rows, and negative cycles are cancelled on the way."""
    return 200 + int(20 * np.sqrt(n + m))


@dataclass
class _State:
    sig: np.ndarray
    p: np.ndarray
    u: np.ndarray
    lb: float
    cost: float
    certified: bool
    iterations: int


def _warm(sig, off: int):
    """The next round's start: ``sig`` (repaired by the dual sweep, :func:`_solve_and_price`) when at most
    1/16 of its rows were off their minimum, else None (a fresh OR-tools solve). The compiled sweep restarts its
    search after every batch of cycles it cancels, so the repair grows with the rows off: at 16,000 UAVs 382 off
    (16000:97:11, ground to a cube with empty slots) took 0.17 s of CPU where OR-tools' fresh solve took 1.9 s, and
    4,280 off (16000:97:4, ground to a cloud) 1,928 cycles and 3.0 s, where OR-tools and its proof took 1.2 s.
    (With the numpy sweep the limit was 1/64.)"""
    return sig if off <= len(sig) // 16 else None


def _track(best, total: float, lb: float, make, certified: bool = False):
    """The column generation's best round so far: this round's state (``make(bound)``) if it is ``certified`` or
    its total is lower (or equal, with a higher bound), else the old one; either way the bound kept is the highest
    seen (every round's bound is valid). A certified round is taken even when an earlier one's total is a few
    units lower: both are optimal, summed in another order (16000:443:7 stage 3, whose first round's restricted
    optimum was already optimal, uncertified)."""
    if best is None or certified or total < best.cost or (total == best.cost and lb > best.lb):
        return make(max(lb, best.lb if best is not None else -np.inf))
    best.lb = max(best.lb, lb)
    return best


@dataclass(frozen=True)
class _Twins:
    """The identical points of one side (rows or columns): ``points`` the distinct ones, ``group`` (n,) each
    point's distinct one, ``start`` (G + 1,) the CSR pointer of the groups into ``by_group`` (the point indices
    sorted by group)."""

    points: np.ndarray
    group: np.ndarray
    start: np.ndarray
    by_group: np.ndarray


def _twins(P):
    """:class:`_Twins` of the points ``P``, or None when they are all distinct.

    With the squared cost and every start on the ground the vertical axis is dropped exactly
    (:func:`_reduction`), and slots stacked vertically become identical columns: 52 per point of a cube's side
    faces at 16,000, a whole stroke's height for text standing upright."""
    order = np.lexsort(P.T[::-1])
    s = P[order]
    new = np.concatenate([[True], np.any(s[1:] != s[:-1], axis=1)])
    if new.all():
        return None
    gs = np.cumsum(new) - 1
    group = np.empty(len(P), dtype=np.int64)
    group[order] = gs
    return _Twins(s[new], group, np.append(np.flatnonzero(new), len(P)), order)


_TWIN_SPREAD = 4
"""Members of an identical group joined to a row that has the group among its best (:func:`_best_columns`)."""


@dataclass(frozen=True)
class _PlaneTwins:
    """Columns that are identical up to a per-column constant for the rows on one plane: the rows ``A[:, axis] ==
    level`` (most of them, not all), the columns projected off ``axis`` and their :class:`_Twins` ``twins`` (the
    remaining axes ``keep``). With the squared cost such a row's cost to column j is its cost in the projection
    plus ``(level - B[j, axis])^2``, which depends on the column only (:func:`_plane_twins`)."""

    axis: int
    level: float
    keep: np.ndarray
    twins: _Twins


def _plane_twins(A, B, cost):
    """:class:`_PlaneTwins` of the columns ``B`` for the rows ``A``, or None: the axis on which the most rows
    share one coordinate, when at least half of them do (but not all: then :func:`_reduction` drops the axis
    exactly) and the columns projected off it are identical in groups that would merge (:func:`_merging_pays`).

    An axis that every row shares is dropped exactly; one that all rows but a few share is not, and the columns
    that differ only on it are then near-identical: identical, up to a column constant, for the rows on the plane,
    distinct for the others. 16000:283:14 stage 2 as the planner poses it: 15,740 UAVs in an upright text
    (y = 0) and the fleet's 260 spares back home on the ground, flown to a cube (15,740 slots in 2,903 distinct
    (x, z) points): the nearest-neighbour candidates then have the same fault as exact twins kept apart
    (:func:`_best_columns`), the restricted optima and their duals were far off and column generation took 16
    rounds (82.8 s CPU with OR-tools' flow, 15,876 rows off their minimum in the first; more than 8 minutes with
    its dummy columns), where the candidates of :func:`_best_columns` over these groups certify it in 3 rounds
    (3.8-4.6 s CPU at load 1.5-3, the first round 221-253 rows off, the 8,000-row coarse level 6 rounds). Squared
    cost only (the distance cost does not split by axis)."""
    n = len(A)
    if cost != "squared" or n < 2 or A.shape[1] < 2:  # one axis: nothing would be left to project onto
        return None
    best = None
    for axis in range(A.shape[1]):
        if np.ptp(B[:, axis]) == 0:
            continue
        vals = np.sort(A[:, axis])
        edges = np.flatnonzero(np.concatenate([[True], vals[1:] != vals[:-1], [True]]))
        runs = np.diff(edges)
        top = int(np.argmax(runs))
        if best is None or runs[top] > best[0]:
            best = (int(runs[top]), axis, float(vals[edges[top]]))
    if best is None or not (n <= 2 * best[0] < 2 * n):
        return None
    _, axis, level = best
    keep = np.array([k for k in range(A.shape[1]) if k != axis])
    twins = _twins(np.ascontiguousarray(B[:, keep]))
    if not _merging_pays(twins):
        return None
    return _PlaneTwins(axis, level, keep, twins)


def _candidate_twins(A, B, cost):
    """The twins :func:`_best_columns` spreads candidates over, for the rows' columns and the columns' rows:
    each side's exact twins (:func:`_twins`), else its plane twins for the other side's points
    (:func:`_plane_twins`), else None."""
    rows = _twins(A)
    cols = _twins(B)
    return (
        rows if rows is not None else _plane_twins(B, A, cost),
        cols if cols is not None else _plane_twins(A, B, cost),
    )


def _best_columns(A, B, p, k, cost, twins, salt=0):
    """``(row, column)`` pairs: every row's k best columns under the prices ``p`` (:func:`_row_best`); with
    identical columns (``twins``, :func:`_twins`), its k best distinct ones instead, each by its cheapest
    member and :data:`_TWIN_SPREAD` - 1 more members that vary with the row (and ``salt``).

    A nearest-neighbour query returns the same k of a larger identical group to every row: with 52 identical
    columns per point of a cube's side faces and k = 16, the rows near such a point all saw the same 16 of its
    columns and its columns the same 16 rows, so the restricted problem could not match them locally, its optimum
    took long edges and its duals -- the next round's prices -- were far off (22 rounds at 16,000 on a grid flown
    to a cube, nearly every row off its minimum for the first ten); and k columns at one point are a single
    choice of position where the prices' error asks for several. Distinct points with members spread over the
    rows keep the candidate graph locally matchable. Only which edges are candidates changes: the certificate is
    over all columns.

    With ``twins`` a :class:`_PlaneTwins` the rows on its plane take their k / 2 best groups so (the projected
    groups, the column constant ``(level - B[j, axis])^2`` joining the prices) and their k / 2 best columns as
    they are -- the members that the rows off the plane take are no longer interchangeable, and the restricted
    problem needs the on-plane rows' edges to them -- and the other rows their k best. (A 3,000-slot text wall with
    300 ground spares flown to a cube: 12 rounds, 2.1 s CPU with the k / 2 groups alone, 5 rounds, 1.6 s with
    both; at 16,000, 16000:283:14 stage 2, 3 rounds either way, 4.3-4.8 s at load 3-4; the k best groups alone,
    as with exact twins, took 3 rounds and 4.7 s there with 853,077 candidate edges to OR-tools, k / 2 554,000.)"""
    n = len(A)
    if isinstance(twins, _PlaneTwins):
        on = A[:, twins.axis] == twins.level
        r_on, r_off = np.flatnonzero(on), np.flatnonzero(~on)
        q = p + (twins.level - B[:, twins.axis]) ** 2
        Ap = np.ascontiguousarray(A[r_on][:, twins.keep])
        half = max(4, k // 2)
        r1, c1 = _best_columns(Ap, np.ascontiguousarray(B[:, twins.keep]), q, half, cost, twins.twins, salt)
        r2, c2 = _best_columns(A[r_on], B, p, half, cost, None, salt)
        r3, c3 = _best_columns(A[r_off], B, p, k, cost, None, salt)
        return np.concatenate([r_on[r1], r_on[r2], r_off[r3]]), np.concatenate([c1, c2, c3])
    if twins is None:
        idx, _ = _row_best(A, B, p, k, cost)
        return np.repeat(np.arange(n), idx.shape[1]), idx.ravel()
    g_count = len(twins.points)
    pg = np.full(g_count, np.inf)
    np.minimum.at(pg, twins.group, p)
    by = twins.by_group[np.lexsort((p[twins.by_group], twins.group[twins.by_group]))]  # cheapest first per group
    gidx, _ = _row_best(A, twins.points, pg, k, cost)
    kq = gidx.shape[1]
    rows = np.repeat(np.arange(n), kq)
    g = gidx.ravel()
    lo, size = twins.start[g], np.diff(twins.start)[g]
    picks = [by[lo]]  # the cheapest member: the row's minimum over the group
    h = (rows * 40503 + g * 9973 + salt * 7919) % 1000003
    for t in range(1, _TWIN_SPREAD):
        picks.append(by[lo + (h + t * 7) % size])
    return np.tile(rows, len(picks)), np.concatenate(picks)


def _more_candidates(A, B, p, k, cost, key, bad, spread=(None, 0)):
    """The candidate edges ``key`` (row * len(B) + column) plus each violating row's (``bad``) k best columns under
    the prices ``p`` (they include its row minimiser; :func:`_best_columns` with ``spread`` = (the columns'
    twins, the salt))."""
    r, c = _best_columns(A[bad], B, p, k, cost, *spread)
    return _unique(np.concatenate([key, bad[r] * len(B) + c]))


def _first_candidates(A, B, p, k, cost, twins=(None, None), dummy=None):
    """The first candidate edges (keys ``row * len(B) + column``, sorted): each row's k best columns under the
    prices ``p``, each column's k best rows under the row duals (``u`` capped by the dummy edge ``dummy`` (n,)
    when rows can stay unmatched), both by :func:`_best_columns` with ``twins`` = (the rows', the columns'
    :func:`_twins`), and a matching of every column to a distinct row by rank along the widest axis, so the
    restricted problem is always feasible."""
    n, m = len(A), len(B)
    r, c = _best_columns(A, B, p, k, cost, twins[1])
    u = np.full(n, np.inf)
    np.minimum.at(u, r, _pair_cost(A, B, r, c, cost) + p[c])
    if dummy is not None:
        u = np.minimum(u, dummy)
    cc, rr = _best_columns(B, A, -u, k, cost, twins[0])  # a c-transform on the row side
    axis = np.argmax(np.ptp(np.vstack([A, B]), axis=0))
    ra = np.argsort(A[:, axis], kind="stable")
    rb = np.argsort(B[:, axis], kind="stable")
    return _unique(np.concatenate([r * m + c, rr * m + cc, ra[(np.arange(m) * n) // m] * m + rb]))


def _report_round(it, max_iter, slack, scale, best):
    """One progress event per top-level column-generation round: how many rows are off their minimum and the
    proven relative gap of the best assignment so far."""
    off = int(np.count_nonzero(slack > 1e-12 * scale))
    gap = max(0.0, (best.cost - best.lb) / best.cost) if best.cost > 0 else 0.0
    what = "certified optimal" if off == 0 else f"{off} UAVs off their dual minimum, gap <= {gap:.2e}"
    emit("assignment", it, max_iter, f"column generation round {it}: {what}")


def _merging_pays(twins) -> bool:
    """Whether identical points are merged into one of that capacity (:func:`_grouped`): when they hold at least
    two points each on average. The transport problem's min-cost flow pays for itself with large groups (a
    cube's side faces: 16,000 slots in 2,912 or 376 distinct points at 16,000, certified in 1-2 rounds), not
    with a few small ones: the relay grid's spots for 16,000 move midpoints of which 12,014 are distinct
    (``16000:43:13`` stage 2) took 42.9 s CPU as a transport problem (26 min-cost flows of 1.4 s) and 9.1 s with
    the members kept apart (:func:`_best_columns` spreads them), the same optimum."""
    return twins is not None and 2 * len(twins.points) <= len(twins.group)


def _column_generation(A, B, cost, p, run: _Run):
    """Column generation for a square problem (module docstring, steps 2-5), from the prices ``p``; with
    identical columns (or rows) that merge (:func:`_merging_pays`) as a transport problem over the distinct ones
    (:func:`_grouped`)."""
    if _have_ortools():
        twins = _twins(B)
        if _merging_pays(twins):
            st = _grouped(A, twins, cost, p, run)
            if st is not None:
                return st
        elif _merging_pays(twins := _twins(A)):  # identical rows: the transposed problem (the costs are symmetric)
            u, _ = _row_min(A, B, p, cost)
            st = _grouped(B, twins, cost, -u, run)
            if st is not None:
                sig = np.empty(len(A), dtype=np.int64)
                sig[st.sig] = np.arange(len(B))
                # the transposed certificate (u', p') reads u = -p', p = -u' here (module docstring, step 5)
                return _State(sig, -st.u, -st.p, st.lb, st.cost, st.certified, st.iterations)
    return _member_column_generation(A, B, cost, p, run)


def _grouped(A, twins: _Twins, cost, p, run: _Run, dD=None, pD=np.inf):
    """Column generation for a square problem whose columns repeat (:func:`_twins`), as a transport problem (None
    when OR-tools' answer finds no proof within :func:`_sweep_cap` sweeps: the caller keeps the copies apart): the
    G distinct columns, column g holding as many rows as it has copies, one price each.

    Identical columns are interchangeable, so an optimum of the transport problem gives every copy a row, and its
    certificate -- ``u_i = min_g c_ig + p_g`` attained at every row's column, ``LB = sum_i u_i - sum_g cap_g p_g``
    -- is the assignment's with every copy at its group's price (an optimal assignment's duals price identical
    columns alike anyway). The restricted problem is OR-tools' min-cost flow (columns of demand ``cap_g``) proved in
    float by :func:`_rect_duals` with capacities. Kept apart, 52 identical columns a point (a cube's side faces
    at 16,000 with the vertical axis dropped) made the nearest-neighbour candidates unmatchable locally and took
    22 rounds; merged they are one column with a capacity and the k best columns of a row are k distinct
    points. Half the k of the columns kept apart (at least 4): a distinct point holds several rows, and at
    16,000 k = 8 certified the cube and text shows in the same 1-2 rounds as k = 16, a third faster (OR-tools' flow
    takes most of the time and grows with the edges).

    With ``dD`` (n,) the columns' copies are fewer than the rows (spares, :func:`_rect_column_generation`): the
    unmatched rows go to the dummy column (price ``pD``, row i's cost ``dD[i]``) as there; returns a
    :class:`_RectState` then."""
    max_iter, deadline, scale = run.max_iter, run.deadline, run.scale
    k = max(4, run.k // 2)
    n = len(A)
    B = twins.points
    G = len(B)
    cap = np.diff(twins.start)
    spare = n - int(cap.sum())
    dD = np.full(n, np.inf) if dD is None else dD
    ar = np.arange(n)
    pg = np.full(G, np.inf)
    np.minimum.at(pg, twins.group, p)
    key = _grouped_first_candidates(A, twins, cap, pg, k, cost, pD + dD)
    best = warm = None
    it = 0
    while True:
        it += 1
        rows = key // G
        cols = key % G
        c_edge = _pair_cost(A, B, rows, cols, cost)
        g = _Edges(n, G, rows, cols, c_edge, dD, True)
        u_edge = np.minimum(_segment_min(c_edge + pg[cols], np.searchsorted(rows, ar)), pD + dD)
        res = _transport_solve_and_price(g, cap, pg, pD, u_edge, scale, warm)
        if res is None:
            return None
        sig, pg, pD = res
        on = sig >= 0
        c_on = _pair_cost(A, B, ar[on], sig[on], cost)
        own = pD + dD
        own[on] = c_on + pg[sig[on]]
        total = float(c_on.sum() + dD[~on].sum())
        u_real, _ = _row_min(A, B, pg, cost)
        u = np.minimum(u_real, pD + dD)
        lb = float(u.sum() - (cap * pg).sum() - (spare * pD if spare else 0.0))
        slack = own - u
        certified = bool(np.all(slack <= _CERT_TOL * scale))
        best = _track(
            best, total, lb, lambda bound: _RectState(sig, pg.copy(), pD, u, bound, total, certified, it), certified
        )
        if run.report:
            _report_round(it, max_iter, slack, scale, best)
        if certified or it >= max_iter or (deadline is not None and time.perf_counter() > deadline):
            members = np.full(n, -1, dtype=np.int64)  # the rows of column g take its copies, in row order
            held = np.flatnonzero(best.sig >= 0)
            members[held[np.argsort(best.sig[held], kind="stable")]] = twins.by_group
            p_members = best.p[twins.group]
            if spare:
                return _RectState(members, p_members, best.pD, best.u, best.lb, best.cost, best.certified, it)
            return _State(members, p_members, best.u, best.lb, best.cost, best.certified, it)
        bad = np.flatnonzero(slack > _CERT_TOL * scale)
        warm = _warm(sig, len(bad))
        idx, _ = _row_best(A[bad], B, pg, k, cost)
        key = _unique(np.concatenate([key, np.repeat(bad, idx.shape[1]) * G + idx.ravel()]))


def _grouped_first_candidates(A, twins: _Twins, cap, pg, k, cost, dummy):
    """The first candidate edges of :func:`_grouped` (keys ``row * G + column``): each row's k best columns under
    the prices ``pg``, each column's ``k + cap - 1`` best rows under the row duals (capped by the dummy edge
    ``dummy`` (n,)), and a matching of every copy to a distinct row by rank along the widest axis (the restricted
    problem is always feasible)."""
    n, B = len(A), twins.points
    G = len(B)
    idx, val = _row_best(A, B, pg, k, cost)
    u = np.minimum(val.min(axis=1), dummy)
    parts = [np.repeat(np.arange(n), idx.shape[1]) * G + idx.ravel()]
    for c in np.unique(cap):  # a column holding c rows wants c rows more than one that holds one
        which = np.flatnonzero(cap == c)
        ridx, _ = _row_best(B[which], A, -u, min(n, k + int(c) - 1), cost)
        parts.append(ridx.ravel() * G + np.repeat(which, ridx.shape[1]))
    Bm = B[twins.group]
    axis = np.argmax(np.ptp(np.vstack([A, Bm]), axis=0))
    ra = np.argsort(A[:, axis], kind="stable")
    rb = np.argsort(Bm[:, axis], kind="stable")
    parts.append(ra[(np.arange(len(Bm)) * n) // len(Bm)] * G + twins.group[rb])
    return _unique(np.concatenate(parts))


def _ortools_transport_solve(n, m, rows, cols, red, cap, red_d=None):
    """OR-tools' cost-scaling min-cost flow on the candidate edges, n rows of supply 1, m columns of demand
    ``cap`` and, with ``red_d`` (n,), one dummy node of demand n - sum(cap) that every row reaches at that cost
    (integer costs by :func:`_integer_costs`; the caller proves the answer in float). ``sig`` (-1: on the dummy)
    or None."""
    from ortools.graph.python import min_cost_flow

    spare = n - int(cap.sum())
    tails, heads, red_all = rows, n + cols, red
    if spare:
        tails = np.concatenate([rows, np.arange(n)])
        heads = np.concatenate([n + cols, np.full(n, n + m)])
        red_all = np.concatenate([red, red_d])
    g = min_cost_flow.SimpleMinCostFlow()
    g.add_arcs_with_capacity_and_unit_cost(
        tails.astype(np.int32),
        heads.astype(np.int32),
        np.ones(len(tails), np.int64),
        _integer_costs(red_all, _ortools_levels(n + m + 1)),
    )
    supply = np.concatenate([np.ones(n, np.int64), -cap, [-spare] if spare else []]).astype(np.int64)
    g.set_nodes_supplies(np.arange(len(supply), dtype=np.int32), supply)
    if g.solve() != g.OPTIMAL:
        return None
    flow = g.flows(np.arange(len(rows), dtype=np.int32))
    sig = np.full(n, -1, dtype=np.int64)
    on = flow > 0
    sig[rows[on]] = cols[on]
    return sig if int((sig >= 0).sum()) == n - spare else None


def _transport_solve_and_price(g: _Edges, cap, p, pD, u_edge, scale, warm=None):
    """``(sig, p, pD)`` for :func:`_grouped`'s restricted problem, as :func:`_rect_solve_and_price`: the augmenting
    paths (:func:`_augmented`; at 16,000 UAVs 0.01-0.06 s where OR-tools' flow took 2.8 s, 16000:443:7 stage 3), the
    previous round's optimum ``warm`` repaired by the dual sweep, else OR-tools' flow proved (or repaired) by it; None
    when neither gives a proof (the caller then keeps the copies apart)."""
    cap_sweeps = _sweep_cap(g.n, g.m)
    if have_numba():
        res = _augmented(g, np.append(cap, g.n - int(cap.sum())), warm, p, pD, u_edge, scale)
        if res is not None:
            return res
    if warm is not None:
        res = _rect_duals(g, warm, p, pD, scale, max_sweeps=cap_sweeps)
        if res is not None:
            return res
    red = g.c_edge + p[g.cols] - u_edge[g.rows]
    red_d = pD + g.dD - u_edge
    lo = min(0.0, red.min(), red_d.min() if np.isfinite(pD) else 0.0)
    sig = _ortools_transport_solve(g.n, g.m, g.rows, g.cols, red - lo, cap, red_d - lo)
    if sig is not None:
        res = _rect_duals(g, sig, p, pD, scale, max_sweeps=cap_sweeps)
        if res is not None:
            return res
    return None


def _member_column_generation(A, B, cost, p, run: _Run):
    """Column generation for a square problem (module docstring, steps 2-5), from the prices ``p``."""
    k, max_iter, deadline, scale = run.k, run.max_iter, run.deadline, run.scale
    n = len(A)
    ar = np.arange(n)
    twins = _candidate_twins(A, B, cost)
    key = _first_candidates(A, B, p, k, cost, twins)
    row_minima = RowMinima(A, B, cost == "squared") if compiled_applies(A, B, 1) else None
    best = warm = None
    it = 0
    while True:
        it += 1
        rows = key // n
        cols = key % n
        c_edge = _pair_cost(A, B, rows, cols, cost)
        u_edge = _segment_min(c_edge + p[cols], np.searchsorted(rows, ar))
        sig, p_new = _solve_and_price(n, rows, cols, c_edge, p, u_edge, scale, warm)
        if p_new is None:  # numerical trouble: keep the old prices (the bound stays valid)
            p_new = p
        p = p_new
        csig = _pair_cost(A, B, ar, sig, cost)
        total = float(csig.sum())
        u = row_minima(p, sig)[0] if row_minima is not None else _row_min(A, B, p, cost)[0]
        lb = float(u.sum() - p.sum())
        slack = csig + p[sig] - u
        certified = bool(np.all(slack <= 1e-12 * scale))
        best = _track(best, total, lb, lambda bound: _State(sig, p.copy(), u, bound, total, certified, it), certified)
        if run.report:
            _report_round(it, max_iter, slack, scale, best)
        if certified or it >= max_iter or (deadline is not None and time.perf_counter() > deadline):
            best.iterations = it
            return best
        bad = np.flatnonzero(slack > _CERT_TOL * scale)
        warm = _warm(sig, len(bad))
        key = _more_candidates(A, B, p, k, cost, key, bad, (twins[1], it))


def _lattice(P):
    """The points quantised on a lattice of their spacing when it fits in ``bits`` bits per axis: coordinates in
    steps of the median nearest-neighbour distance (rounded), so a regular grid's points take consecutive
    integers; else (a lattice too fine) the bounding box cut into ``2^bits`` equal steps per axis. Returns
    ``(q, bits)``."""
    d = P.shape[1]
    bits = min(16, 62 // d)
    lo = P.min(axis=0)
    ptp = np.ptp(P, axis=0)
    step = float(np.median(cKDTree(P).query(P, 2)[0][:, 1])) if len(P) > 1 else 0.0
    if step > 0 and np.all(ptp / step < (1 << bits) - 1):
        return np.floor((P - lo) / step + 0.5).astype(np.int64), bits
    span = np.where(ptp > 0, ptp, 1.0)
    return np.minimum(((P - lo) / span * (1 << bits)).astype(np.int64), (1 << bits) - 1), bits


def _morton_codes(q, bits):
    """Z-order (Morton) codes of the lattice points ``q`` (:func:`_lattice`)."""
    d = q.shape[1]
    code = np.zeros(len(q), dtype=np.int64)
    for b in range(bits):
        for a in range(d):
            code |= ((q[:, a] >> b) & 1) << (b * d + a)
    return code


def _half(P):
    """Indices of an even half-size subsample (``ceil(n / 2)`` points): in each of the Morton curve's smallest
    cells (2 x 2 (x 2) lattice points, :func:`_lattice`) half of its points, those of even lattice parity (the
    sum of the coordinates) first -- a full cell gives its checkerboard half -- and of the cells holding an odd
    count every other one its middle point too.

    Every other point of the whole curve (as before) lets each odd cell flip the parity for the rest: on a
    ground grid of 129 columns (16000:401:5 stage 1, quantised over its bounding box) the 8,000-point
    subsample missed 10 whole columns, the coarse problem's prices were off (2,079 rows off their minimum in
    the top level's first round, 0.36 m of reduced cost per row where 26 rows and 5e-5 m are usual) and the top
    level took 6 rounds. Every other column (per cell in curve order) certified that stage in 3 rounds but a
    ground grid to a text of 16000:401:13 in 4 rounds instead of 2: the checkerboard keeps the subsample
    isotropic. A jittered cloud is no lattice of its nearest-neighbour spacing, and its half is then close to
    a random one: 16000:263:4 stage 1 (ground to a cloud, distance cost, 16,033 slots) takes the same 3 rounds
    with its coarse levels' first rounds ~100x further off, 0.4-0.7 s more CPU (a lattice step per axis, the
    median gap of its distinct coordinates, made that 0.6 s faster than before but 16000:401:5 stage 2 1.6 s
    slower)."""
    n = len(P)
    q, bits = _lattice(P)
    cell = _morton_codes(q, bits) >> P.shape[1]
    odd = q.sum(axis=1) % 2
    order = np.lexsort((odd, cell))
    c = cell[order]
    start = np.flatnonzero(np.concatenate([[True], c[1:] != c[:-1]]))
    size = np.diff(np.append(start, n))
    rank = np.arange(n) - np.repeat(start, size)
    pick = rank < np.repeat(size // 2, size)
    middle = start[size % 2 == 1] + size[size % 2 == 1] // 2  # each odd cell's unpaired point
    pick[middle[::2]] = True  # kept by every other odd cell: ceil(n / 2) in all
    return np.sort(order[pick])


def _centred(sub, full):
    """The subsample moved so that its centroid is the full cloud's. Every other point of a regular grid in
    Morton order was the grid's half-density sub-grid shifted by half a spacing (:func:`_half`'s checkerboard
    shifts less, and not at all on a full grid of even side); uncorrected, such a shift tilts
    the coarse problem's prices by a linear trend (2 x shift per metre of displacement), and the finer level
    then starts far from its duals (sum of reduced costs ~60 m^2 per UAV on a 125 x 128 grid flown to a
    sphere) and needs hundreds of sweeps to re-price."""
    return sub + (full.mean(axis=0) - sub.mean(axis=0))


def _initial_prices(A, B, cost, k, scale, deadline):
    """Column prices from a half-size subsample (recursively), extended by the c-transform.

    The subsample is half of every small cell of a Morton (Z-curve) order (:func:`_half`), rows and columns
    alike, so the coarse problem's point clouds follow the full ones closely (a random subsample drifts by
    ~sqrt(n) spacings on a line, which spoils the prices; a subsample missing whole columns of a grid spoils
    them too)."""
    n = len(A)
    if n <= _BASE:
        return np.zeros(n)
    ra, rb = _half(A), _half(B)
    As, Bs = _centred(A[ra], A), _centred(B[rb], B)
    ps = _initial_prices(As, Bs, cost, k, scale, deadline)
    st = _column_generation(As, Bs, cost, ps, _Run(k, _COARSE_ITERS, deadline, scale))
    us = st.u
    # p(b) = max_i (u_i - c(a_i, b)) = -min_i (c(a_i, b) - u_i): a row-min query with rows and columns swapped
    v, _ = _row_min(B, As, -us, cost)
    return -v


# ------------------------------------------------------------------------ rectangular: more rows than columns
#
# n rows, m < n columns, every column matched, n - m rows unmatched (``sig = -1``) at a cost ``dD_i`` (0 in the
# problem as posed; -f_i once a row constant f_i is dropped from row i's real edges): the square problem with
# n - m dummy columns, kept as ONE dummy column D of capacity n - m and price ``pD``. Row duals
# ``u_i = min(min_j c_ij + p_j, pD + dD_i)``; for ANY (p, pD), ``sum_i u_i - sum_j p_j - (n - m) pD`` is a lower
# bound on the optimum (LP duality: every feasible assignment's cost is
# ``sum_matched (c_ij + p_j) + sum_unmatched (dD_i + pD) - sum_j p_j - (n - m) pD``, each term >= its row's u_i).


def _rect_pD(u_real, dD, m):
    """The dummy price that leaves exactly the n - m rows with the largest ``u_real - dD`` unmatched: the
    (m+1)-th smallest (any value between the m-th and (m+1)-th would do; prices only fall in the sweep)."""
    return float(np.partition(u_real - dD, m)[m])


@dataclass(frozen=True)
class _Edges:
    """The candidate-restricted problem: n rows, m columns, the candidate edges (``rows``, ``cols``, their costs
    ``c_edge``) and every row's dummy cost ``dD`` (inf for a square problem: no dummy)."""

    n: int
    m: int
    rows: np.ndarray
    cols: np.ndarray
    c_edge: np.ndarray
    dD: np.ndarray
    capacity: bool = False
    """Columns may hold several rows (a transport problem: identical columns merged, :func:`_grouped`); a
    column's price is then the minimum over the rows it holds, as the dummy's."""


@dataclass(frozen=True)
class _Run:
    """How a column generation runs: ``k`` nearest candidates per row, at most ``max_iter`` rounds, the
    wall-clock ``deadline`` (or None), the problem's cost ``scale`` (tolerances)."""

    k: int
    max_iter: int
    deadline: float | None
    scale: float
    report: bool = False
    """Report every round through :func:`formation4d.progress.emit` (the top level; not the coarse levels)."""


def _rect_duals(g: _Edges, sig, p0, pD0, scale, max_sweeps=None):
    """``(sig, p, pD)``: prices complementary-slack for the candidate-restricted optimum ``sig`` (-1: unmatched, on
    D), and that optimum -- ``sig`` itself, or ``sig`` improved by cancelling negative cycles when it was not
    optimal in float (OR-tools' answer for rounded integer costs can miss near-ties by less than one level).
    None when no proof came within the budget (``max_sweeps`` sweeps' worth of edge relaxations).

    The compiled label-correcting search (:func:`._sweep_kernels.dual_sweep`) when numba is installed, else the
    numpy sweep (:func:`_rect_duals_numpy`); both give the largest such prices below ``(p0, pD0)``. The numpy
    sweep relaxes every row whose minimum moved, in Jacobi sweeps -- 1,153 sweeps and 7.5 million row visits, 3.2
    s of CPU, after OR-tools' answer at 16,100 rows (16000:97:7 stage 2), where prices fall along long chains --
    and the compiled search relaxes edges one by one in FIFO order, each fall passed on at once."""
    if have_numba():
        return _rect_duals_compiled(g, sig, p0, pD0, scale, max_sweeps)
    return _rect_duals_numpy(g, sig, p0, pD0, scale, max_sweeps)


def _rect_duals_compiled(g: _Edges, sig, p0, pD0, scale, max_sweeps=None):
    """:func:`_rect_duals` by :func:`._sweep_kernels.dual_sweep`: the graph has a node per column and one for
    the dummy (m), and each candidate edge (i, j) is an edge j -> row i's own node of weight ``c_ij - csig_i`` (the
    dummy's: every row's dummy edge, weight ``dD_i - csig_i``); the prices are its shortest-path labels from
    ``(p0, pD0)``. The edges by row too (the candidate keys come sorted by row): after cancelling cycles the
    search's heap phase queues again only the columns with an edge into a moved row. The budget: ``max_sweeps``
    (else n + m + 2) times the edge count in relaxations."""
    from ._sweep_kernels import dual_sweep

    n, m = g.n, g.m
    sig = np.array(sig, dtype=np.int64)
    csig = _own_costs(g, sig)
    if csig is None:  # a row matched off its candidates: no proof here
        return None
    graph = _sweep_graph(g)
    p = np.append(np.asarray(p0, dtype=float), float(pD0))
    budget = (n + m + 2 if max_sweeps is None else max_sweeps) * (len(graph[1]) + m + 1)
    status, _ = dual_sweep(graph, (sig, csig, p), _SWEEP_TOL * scale, budget)
    if status != 0:
        return None
    return sig, p[:m], float(p[m])


def _own_costs(g: _Edges, sig):
    """Every row's own edge's cost under ``sig`` (-1: the dummy edge's), or None when a row is matched off its
    candidate edges."""
    onsig = g.cols == sig[g.rows]
    if np.count_nonzero(onsig) != np.count_nonzero(sig >= 0):
        return None
    csig = np.array(g.dD, dtype=float)
    csig[g.rows[onsig]] = g.c_edge[onsig]
    return csig


def _sweep_graph(g: _Edges):
    """The graph of :func:`._sweep_kernels.dual_sweep` for the restricted problem ``g``: (ptr (m + 2), rows,
    costs) -- every node's out-edges: a column's candidate edges by the rows they join, the dummy node's every
    row's dummy edge -- then (row_ptr (n + 1), row_nodes) the columns by row, and which rows have a dummy edge."""
    n, m = g.n, g.m
    by_col = np.argsort(g.cols, kind="stable")
    spare = np.flatnonzero(np.isfinite(g.dD))  # rows with a dummy edge
    ptr = np.append(np.searchsorted(g.cols[by_col], np.arange(m + 1)), len(by_col) + len(spare))
    rows = np.concatenate([g.rows[by_col], spare]).astype(np.int64)
    costs = np.concatenate([g.c_edge[by_col], g.dD[spare]]).astype(float)
    by_row = _by_row(g)
    row_ptr = np.searchsorted(g.rows[by_row], np.arange(n + 1))
    return ptr, rows, costs, row_ptr, g.cols[by_row].astype(np.int64), np.isfinite(g.dD)


def _by_row(g: _Edges):
    """The edge order by row (the candidate keys come sorted by row: then the identity)."""
    if np.all(g.rows[1:] >= g.rows[:-1]):
        return np.arange(len(g.rows))
    return np.argsort(g.rows, kind="stable")


def _augmented(g: _Edges, cap, warm, p0, pD0, u_edge, scale):
    """``(sig, p, pD)`` for the restricted problem ``g`` (node capacities ``cap`` (m + 1): the columns', then the
    dummy's), or None: the optimum by successive shortest augmenting paths (:func:`._sweep_kernels.augment`) from
    ``warm`` -- the previous round's optimum, its rows kept where their own edge is still their least under
    ``p0`` (``u_edge``), the others searched for -- or from nothing (every row's search then ends at its least
    edge when that column has room), and the largest prices below ``(p0, pD0)`` complementary-slack for it, the
    dual sweep's fixed point found by one Dijkstra search from the augmentation's prices
    (:func:`._sweep_kernels.largest_below`); the dual sweep itself (:func:`_rect_duals`) when rounding leaves
    that search an edge off, since it cancels the cycles. None when the augmentation takes more than
    :data:`_AUGMENT_WORK` (from nothing :data:`_AUGMENT_COLD_WORK`) times the
    edges in relaxations: the caller then solves it as before (OR-tools, the dual sweep).

    The dual sweep's proof of OR-tools' answer, or of the previous round's optimum with the new edges, cancels
    a negative cycle per near-tie the integer rounding merged (hundreds at 16,000 rows, ~2 ms each, every one a
    restart of the search) and re-lowers long chains of prices many times over: 1-2.3 s at 16,000 rows
    (16000:283:6 stage 2), where the augmentation and the one search take a few tens of milliseconds."""
    from ._sweep_kernels import augment, augment_forest, largest_below

    n, m = g.n, g.m
    p = np.append(np.asarray(p0, dtype=float), float(pD0))
    csig = None if warm is None else _own_costs(g, np.asarray(warm, dtype=np.int64))
    if csig is None:  # from nothing (also when a row of ``warm`` is matched off the candidates)
        warm = None
        own = np.full(n, -1, dtype=np.int64)
    else:
        own = np.where(np.asarray(warm) >= 0, warm, m).astype(np.int64)
        own[csig + p[own] - u_edge > _SWEEP_TOL * scale] = -1  # no longer its least edge: searched for again
    by_row = _by_row(g)
    row_ptr = np.searchsorted(g.rows[by_row], np.arange(n + 1))
    edges = (row_ptr, g.cols[by_row].astype(np.int64), g.c_edge[by_row].astype(float), np.isfinite(g.dD), g.dD)
    cap = np.asarray(cap, dtype=np.int64)
    work = _AUGMENT_WORK if warm is not None else _AUGMENT_COLD_WORK
    budget = work * (len(g.rows) + n)
    if budget <= 0:
        return None
    forest = not g.capacity and not np.isfinite(g.dD).any() and np.all(cap[:m] == 1) and cap[m] == 0
    if warm is None and forest:  # from nothing: the cheap searches one by one, the long tail many at a time
        status, done = augment(edges, cap, own, p, budget, n // _FOREST_FREE)
        if status == 3:
            status, _ = augment_forest(edges, own, p, budget - done)
    else:
        status, _ = augment(edges, cap, own, p, budget)
    if status != 0:
        return None
    sig = np.where(own < m, own, -1)
    csig = _own_costs(g, sig)
    prices = np.append(np.asarray(p0, dtype=float), float(pD0))
    if largest_below(_sweep_graph(g), (sig, csig, prices), p, _SWEEP_TOL * scale) != 0:
        res = _rect_duals(g, sig, p0, pD0, scale, max_sweeps=_sweep_cap(n, m))
        return None if res is None else res
    return sig, prices[:m], float(prices[m])


_AUGMENT_WORK = 50
"""Edge relaxations granted to :func:`_augmented` from the previous round's optimum, in multiples of the candidate
edges (and rows). At 8,000-16,000 rows the repairs took 0.1-42 (16000:283:6 stage 2, 16000:443:4 stage 2)."""
_FOREST_FREE = 4
"""From nothing on a square problem (no dummy, no merged columns), :func:`_augmented` runs the one-by-one searches of
:func:`._sweep_kernels.augment` while more than 1 / this of the rows are free -- most of them find a free column at
once or nearly -- and the searches from all the free rows at once (:func:`._sweep_kernels.augment_forest`) finish it.
CPU of the rounds from nothing, one by one throughout / handing over at 1/4 / at 1/8 of the rows free: 16000:283:6
stage 2 at 16,000 rows 0.78 / 0.54 / 0.61 s, its second round from nothing (too many rows off for :func:`_warm`)
1.21 / 1.20 / 1.41 s, at 8,000 rows 0.50 / 0.41 / 0.44 s and 0.99 / 0.75 / 0.85 s; 16000:479:11 stage 2 at 16,000
0.61-0.81 / 0.29 / 0.41 s. Handing over after a fixed work instead (5 multiples of the edges) let
:func:`._sweep_kernels.augment`'s early stop hand over 7,000 of 8,000 rows in 16000:283:6's second round, which
the searches all at once took 1.69 s over."""
_AUGMENT_COLD_WORK = 400
"""The same from nothing (a level's first round, or a round with too many rows off for :func:`_warm`), square or
with a dummy or merged columns: past it the searches are long -- the prices still far off, or the distance cost's
many near-ties -- and OR-tools' cost scaling, proved by the dual sweep, takes over. A sequence on course to exceed
it stops once an eighth of its rows are searched. At 16,000 rows the squared cost's first rounds took 19-33 (0.03-0.3
s), the rectangular stages' 78-100 (0.47-0.67 s), the distance cost's 33-120 and more (0.4-2 s, about what OR-tools
and its proof take). Chosen on the assignment steps' times summed over each variant's stages (``benchmarks/
family.py --one``, one process a variant, quiet machine), against the budgets of 40 (square) and 120
(dummy or merged columns) this replaced: 16000:461:11 6.74 -> 5.34 s, 443:4 6.04 -> 4.47 s, 401:5 5.59 -> 4.68 s,
283:6 9.62 -> 8.65 s, 443:2 5.14 -> 5.12 s; 1,000 was no better (461:11 6.50 s)."""


def _rect_duals_numpy(g: _Edges, sig, p0, pD0, scale, max_sweeps=None):
    """:func:`_rect_duals` without numba: a vectorised Bellman-Ford: matched row i lowers ``p[sig(i)]`` to ``u_i -
    c_i,sig(i)``, every unmatched row lowers ``pD`` to ``u_i - dD_i`` (the dummy's price is the minimum over the rows it
    holds), with ``u_i = min(min_e c_e + p[col_e], pD + dD_i)`` over row i's candidate edges and its dummy edge (a
    square problem passes ``dD = pD0 = inf``: no dummy). Prices decrease monotonically to the largest feasible ``(p, pD)
    <= (p0, pD0)``; convergence within n + m + 2 sweeps proves ``sig`` optimal on the candidates (no negative cycle).
    Prices only fall, so each sweep lowers u only through the edges into the columns whose price fell in the sweep
    before (or the dummy's), and only those rows are looked at again: the long tail of a sweep sequence costs little.

    A ``sig`` that is not optimal has a negative cycle, around which the sweep would lower prices by its small
    weight per lap for all n + m + 2 sweeps (minutes at 16,000 rows). So the sweep keeps, per column (and D), the
    edge that last lowered its price (its row's minimiser then), and every :data:`_CYCLE_CHECK` sweeps looks for a
    cycle among those edges (:func:`_cancel_negative_cycles`; Bellman-Ford's predecessor graph has a cycle within
    n + m + 2 sweeps when a negative cycle exists, and every cycle in it is negative). Each cancelled cycle lowers
    the cost strictly, and the sweep goes on from the prices it has (any start converges to the largest feasible
    prices below it). Returns None when no proof came within n + m + 2 sweeps since the last cancellation, or
    after ``max_sweeps`` sweeps in all when given."""
    n, m, rows, cols, c_edge, dD = g.n, g.m, g.rows, g.cols, g.c_edge, g.dD
    by_col = np.argsort(cols, kind="stable")
    col_ptr = np.searchsorted(cols[by_col], np.arange(m + 1))
    rows_by_col, c_by_col, cols_by_col = rows[by_col], c_edge[by_col], cols[by_col]
    row_ptr = np.searchsorted(rows, np.arange(n + 1))
    p = p0.copy()
    pD = float(pD0)
    sig = np.array(sig, dtype=np.int64)
    tol = _SWEEP_TOL * scale
    budget = np.inf if max_sweeps is None else max_sweeps
    while True:
        matched = sig >= 0
        onsig = cols == sig[rows]
        csig = np.array(dD, dtype=float)  # the matched edge's cost per row; the dummy edge's for unmatched rows
        csig[rows[onsig]] = c_edge[onsig]
        # the predecessor graph: node (a column, or D = m) -> the node whose edge last lowered its price, that
        # edge's cost minus the own edge's, and the row it belongs to; unset nodes point to themselves
        succ, weight, owner = np.arange(m + 1), np.zeros(m + 1), np.full(m + 1, -1, dtype=np.int64)
        u = np.minimum(_segment_min(c_edge + p[cols], row_ptr[:-1]), pD + dD)
        arg, arg_cost = _row_argmin(g, np.arange(n), p, pD, row_ptr)  # where u is attained, kept up to date below
        touched = np.arange(n)
        limit = int(min(n + m + 2, budget))
        for sweep in range(limit):
            cand = u[touched] - csig[touched]
            mt = matched[touched]
            tm, cm = touched[mt], cand[mt]
            better = cm < p[sig[tm]] - tol
            spare, spare_cand = touched[~mt], cand[~mt]
            new_pD = float(spare_cand.min()) if len(spare_cand) else pD
            d_falls = new_pD < pD - tol
            if not better.any() and not d_falls:
                return sig, p, pD
            who, cw = tm[better], cm[better]
            if g.capacity and len(who):  # one row per column: the one that lowers its price most (the minimum)
                order = np.lexsort((cw, sig[who]))
                first = np.concatenate([[True], sig[who[order[1:]]] != sig[who[order[:-1]]]])
                who, cw = who[order[first]], cw[order[first]]
            changed = sig[who]
            p[changed] = cw
            if d_falls:
                who = np.append(who, spare[np.argmin(spare_cand)])
            node = np.where(sig[who] >= 0, sig[who], m)
            succ[node] = arg[who]
            weight[node] = arg_cost[who] - csig[who]
            owner[node] = who
            mark = np.zeros(n, dtype=bool)
            if len(changed):
                flat, _ = _ranges(col_ptr, changed)  # every column is some row's match: its range is not empty
                r = rows_by_col[flat]
                vals = c_by_col[flat] + p[cols_by_col[flat]]
                low = vals < u[r]
                np.minimum.at(u, r, vals)
                hit = np.flatnonzero(low & (vals <= u[r]))
                arg[r[hit]] = cols_by_col[flat[hit]]
                arg_cost[r[hit]] = c_by_col[flat[hit]]
                mark[r] = True
            if d_falls:  # every row's dummy edge got cheaper; only rows whose minimum it now is change
                pD = new_pD
                to_d = u > pD + dD
                mark |= to_d
                arg[to_d], arg_cost[to_d] = m, dD[to_d]
                np.minimum(u, pD + dD, out=u)
            touched = np.flatnonzero(mark)
            if (sweep + 1) % _CYCLE_CHECK == 0 or sweep + 1 == limit:
                better_sig = _cancel_negative_cycles(sig, succ, weight, owner, tol)
                if better_sig is not None:
                    budget -= sweep + 1
                    sig = better_sig
                    break
        else:
            return None


_CYCLE_CHECK = 4
"""Sweeps of :func:`_rect_duals` between two searches for a negative cycle (a search is a pointer doubling over
the columns, about a millisecond at 8,000: cheaper than a sweep; cycles show after about as many sweeps as they
have rows)."""


def _row_argmin(g: _Edges, which, p, pD, row_ptr):
    """For the rows ``which``: the node their minimum ``min(min_e c_e + p[col_e], pD + dD_i)`` is attained at (a
    column, or m for the dummy edge) and that edge's cost."""
    flat, starts = _ranges(row_ptr, which)  # every row has candidate edges
    vals = g.c_edge[flat] + p[g.cols[flat]]
    best = np.minimum.reduceat(vals, starts)
    seg = np.repeat(np.arange(len(which)), np.diff(np.append(starts, len(flat))))
    hit = np.flatnonzero(vals <= best[seg])
    first = hit[np.concatenate([[True], seg[hit[1:]] != seg[hit[:-1]]])]  # the first minimiser of each row
    node, cost = g.cols[flat[first]], g.c_edge[flat[first]]
    to_d = pD + g.dD[which] < best
    return np.where(to_d, g.m, node), np.where(to_d, g.dD[which], cost)


def _cancel_negative_cycles(sig, succ, weight, owner, tol):
    """``sig`` with every negative cycle of the predecessor graph ``succ`` (node -> node, the dummy is node m,
    ``weight``: the predecessor edge's cost minus its row's own, ``owner``: that row) cancelled, or None if there
    is none. The cycles of the functional graph are found by pointer doubling; on a cycle of total weight below
    ``-tol`` every owner row moves to its predecessor edge's node (the columns on the cycle are rotated among its
    rows; D's row takes a column and the row whose edge led to D becomes unmatched), which lowers the cost by
    that weight."""
    m1 = len(succ)
    far, label, jump = succ.copy(), np.arange(m1), succ.copy()
    for _ in range(int(np.ceil(np.log2(m1 + 1))) + 1):
        far = far[far]
        label = np.minimum(label, label[jump])
        jump = jump[jump]
    on = np.zeros(m1, dtype=bool)
    on[far] = True  # at least m1 steps from anywhere: on a cycle
    nodes = np.flatnonzero(on & (owner >= 0))
    total = np.bincount(label[nodes], weights=weight[nodes], minlength=m1)
    length = np.bincount(label[nodes], minlength=m1)
    full = length[label[nodes]] == np.bincount(label[np.flatnonzero(on)], minlength=m1)[label[nodes]]
    neg = nodes[full & (total[label[nodes]] < -tol)]
    if len(neg) == 0:
        return None
    out = sig.copy()
    out[owner[neg]] = np.where(succ[neg] == m1 - 1, -1, succ[neg])
    return out


def _integer_costs(red, levels):
    """Non-negative float costs as integers in 0..levels for OR-tools, scaled by their maximum. (Clipping the long
    edges to refine the levels for the near-ties, as this did once, is worse: when the prices are still far off,
    the restricted optimum needs long edges, the clipped ones look all alike to OR-tools, and its answer is off
    by hundreds of cycles -- 27 s of repair at 8,000 rows of a grid flown to a cube's faces, 0.6 s unclipped.)
    Near-ties that the rounding merges leave short float-negative cycles, which the dual sweep cancels; either
    way the answer is then proved (or improved, or refused) in float by the sweep."""
    cap = float(red.max())
    if not cap > 0:
        return np.zeros(len(red), np.int64)
    return np.rint(red * (levels / cap)).astype(np.int64)


_CERT_TOL = 1e-12
"""The certificate's tolerance, relative to the cost scale: certified when every row's own edge is within
``_CERT_TOL * scale`` of its minimum (module docstring)."""
_SWEEP_TOL = 0.25e-12
"""The dual sweep's tolerance (relative to the cost scale): the prices it returns are feasible on the candidate
edges within it, a quarter of the certificate's, so a proof on the candidates carries to the certificate."""


def _ortools_flow_solve(n, m, rows, cols, red, red_d):
    """OR-tools' cost-scaling min-cost flow on the candidate edges plus one dummy node of demand n - m that every
    row can reach at cost ``red_d[i]`` (integer costs by :func:`_integer_costs`; the caller proves the answer in
    float). Returns ``sig`` (-1 for rows on the dummy) or None."""
    from ortools.graph.python import min_cost_flow

    ic = _integer_costs(np.concatenate([red, red_d]), _ortools_levels(n + m + 1))
    tails = np.concatenate([rows, np.arange(n)]).astype(np.int32)
    heads = np.concatenate([n + cols, np.full(n, n + m)]).astype(np.int32)
    g = min_cost_flow.SimpleMinCostFlow()
    g.add_arcs_with_capacity_and_unit_cost(tails, heads, np.ones(len(tails), np.int64), ic)
    supply = np.concatenate([np.ones(n, np.int64), -np.ones(m, np.int64), [-(n - m)]])
    g.set_nodes_supplies(np.arange(n + m + 1, dtype=np.int32), supply)
    if g.solve() != g.OPTIMAL:
        return None
    flow = g.flows(np.arange(len(rows), dtype=np.int32))
    sig = np.full(n, -1, dtype=np.int64)
    on = flow > 0
    sig[rows[on]] = cols[on]
    return sig


def _ortools_dummy_solve(n, m, rows, cols, red, red_d, spares=None):
    """The same restricted problem by OR-tools' assignment solver with n - m explicit dummy columns, each joined
    to the ``spares`` rows (default: the 2 (n - m) + 16 rows with the cheapest dummy edge). Faster than the
    flow when n - m is small (2 of 998 in a re-plan after two losses: 0.09 s against 0.13 s for the whole
    solve), slower when it is large (benchmarks/assignment_rect.py). Returns ``sig`` or None (also when the
    restriction leaves no perfect matching)."""
    from ortools.graph.python import linear_sum_assignment

    d = n - m
    if spares is None:
        spares = np.argsort(red_d, kind="stable")[: min(n, 2 * d + 16)]
    sr = np.repeat(spares, d)
    sc = np.tile(np.arange(m, n), len(spares))
    a = linear_sum_assignment.SimpleLinearSumAssignment()
    a.add_arcs_with_cost(
        np.concatenate([rows, sr]).astype(np.int64),
        np.concatenate([cols, sc]).astype(np.int64),
        _integer_costs(np.concatenate([red, red_d[sr]]), _ortools_levels(n)),
    )
    if a.solve() != a.OPTIMAL:
        return None
    sig = np.fromiter((a.right_mate(i) for i in range(n)), dtype=np.int64, count=n)
    sig[sig >= m] = -1
    return sig


def _scipy_rect_solve(n, m, rows, cols, w):
    """Exact restricted optimum in float: scipy's sparse Jonker-Volgenant (LAPJVsp) on the transposed
    candidate graph (m columns x n rows, every column matched, the unmatched rows on the dummy). ``w`` is the
    edge cost minus its row's dummy cost (the unmatched rows' dummy costs then add the same sum to every
    matching), plus any per-column constants (every column is matched once)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import min_weight_full_bipartite_matching

    w = w - w.min() + 1.0  # strictly positive: zeros would read as missing edges
    g = csr_matrix((w, (cols, rows)), shape=(m, n))
    ci, ri = min_weight_full_bipartite_matching(g)
    sig = np.full(n, -1, dtype=np.int64)
    sig[ri] = ci
    return sig


_RECT_SOLVER = "auto"
"""The restricted problem's OR-tools solver: ``"flow"`` (min-cost flow, one dummy node), ``"dummies"`` (assignment
solver, explicit dummy columns) or ``"auto"``: dummies when their extra arcs, (n - m) (2 (n - m) + 16), are at
most as many as the candidate edges, else the flow (and the flow when the dummies' restriction fails). (At most a
quarter once; at 16,000 UAVs with 124,000 extra arcs beside 400,000 edges, 16000:47:17, the flow took 2.1 s of CPU
where the dummies' assignment takes 0.5 s: the stage 4.9 s -> 3.1 s; 16000:47:1 4.4 -> 2.9 s; at 1,000-3,000
UAVs with 5-10 % spare slots the same or faster, 0.12-0.33 s against 0.14-0.42 s.)"""


def _rect_solve_and_price(g: _Edges, p, pD, u_edge, scale, warm=None):
    """The candidate-restricted optimum and complementary-slack prices for it, as :func:`_solve_and_price`: the
    augmenting paths (:func:`_augmented`), the previous round's optimum ``warm`` repaired by :func:`_rect_duals`
    when given, else OR-tools (min-cost flow)
    proved in float by it, scipy's exact sparse solver otherwise."""
    n, m, rows, cols, c_edge, dD = g.n, g.m, g.rows, g.cols, g.c_edge, g.dD
    if have_numba():
        res = _augmented(g, np.append(np.ones(m, np.int64), n - m), warm, p, pD, u_edge, scale)
        if res is not None:
            return res[0], res[1:]
    if warm is not None:
        res = _rect_duals(g, warm, p, pD, scale, max_sweeps=_sweep_cap(n, m))
        if res is not None:
            return res[0], res[1:]
    red = c_edge + p[cols] - u_edge[rows]
    red_d = pD + dD - u_edge
    lo = min(0.0, red.min(), red_d.min())
    if _have_ortools():
        d = n - m
        few = d * (2 * d + 16) <= len(rows)
        solvers = {
            "flow": [_ortools_flow_solve],
            "dummies": [_ortools_dummy_solve, _ortools_flow_solve],
            "auto": [_ortools_dummy_solve, _ortools_flow_solve] if few else [_ortools_flow_solve],
        }
        for solve in solvers[_RECT_SOLVER]:
            sig = solve(n, m, rows, cols, red - lo, red_d - lo)
            if sig is None or int((sig >= 0).sum()) != m:
                continue
            res = _rect_duals(g, sig, p, pD, scale, max_sweeps=_sweep_cap(n, m))
            if res is not None:
                return res[0], res[1:]
            break  # no proof within the cap: the exact solver
    sig = _scipy_rect_solve(n, m, rows, cols, c_edge - dD[rows] + p[cols])
    res = _rect_duals(g, sig, p, pD, scale)
    return (sig, None) if res is None else (res[0], res[1:])


@dataclass
class _RectState:
    sig: np.ndarray
    p: np.ndarray
    pD: float
    u: np.ndarray
    lb: float
    cost: float
    certified: bool
    iterations: int


def _rect_column_generation(A, B, dD, cost, p, pD, run: _Run):
    """Column generation for n = len(A) rows > m = len(B) columns, unmatched row i costing ``dD[i]`` (see the
    section comment); the certificate of the module docstring with the dummy column beside the real ones."""
    cols = _twins(B)
    if _merging_pays(cols) and _have_ortools():  # identical columns: one column each, of that capacity
        st = _grouped(A, cols, cost, p, run, dD, pD)
        if st is not None:
            return st
    twins = _candidate_twins(A, B, cost)
    k, max_iter, deadline, scale = run.k, run.max_iter, run.deadline, run.scale
    n, m = len(A), len(B)
    ar = np.arange(n)
    key = _first_candidates(A, B, p, k, cost, twins, pD + dD)
    best = warm = None
    it = 0
    while True:
        it += 1
        rows = key // m
        cols = key % m
        c_edge = _pair_cost(A, B, rows, cols, cost)
        u_edge = np.minimum(_segment_min(c_edge + p[cols], np.searchsorted(rows, ar)), pD + dD)
        sig, res = _rect_solve_and_price(_Edges(n, m, rows, cols, c_edge, dD), p, pD, u_edge, scale, warm)
        if res is not None:  # else numerical trouble: keep the old prices (the bound stays valid)
            p, pD = res
        on = sig >= 0
        own = pD + dD
        c_on = _pair_cost(A, B, ar[on], sig[on], cost)
        own[on] = c_on + p[sig[on]]
        total = float(c_on.sum() + dD[~on].sum())
        u_real, _ = _row_min(A, B, p, cost)
        u = np.minimum(u_real, pD + dD)
        lb = float(u.sum() - p.sum() - (n - m) * pD)
        slack = own - u
        certified = bool(np.all(slack <= 1e-12 * scale))
        best = _track(
            best, total, lb, lambda bound: _RectState(sig, p.copy(), pD, u, bound, total, certified, it), certified
        )
        if run.report:
            _report_round(it, max_iter, slack, scale, best)
        if certified or it >= max_iter or (deadline is not None and time.perf_counter() > deadline):
            best.iterations = it
            return best
        bad = np.flatnonzero(slack > _CERT_TOL * scale)
        warm = _warm(sig, len(bad))
        key = _more_candidates(A, B, p, k, cost, key, bad, (twins[1], it))


def _rect_initial_prices(A, B, dD, cost, k, scale, deadline):
    """Column prices for n > m from a half-size subsample of rows and of columns (so the dummy count halves
    too), recursively as :func:`_initial_prices`; the dummy price then leaves the n - m rows with the largest
    row minima unmatched (:func:`_rect_pD`)."""
    m = len(B)
    if m <= _BASE:
        p = np.zeros(m)
    else:
        ra = _half(A)
        As, Bs, dDs = _centred(A[ra], A), _centred(B[_half(B)], B), dD[ra]
        if len(As) == len(Bs):  # the subsample came out square (its rows' dummy costs do not matter then)
            ps = _initial_prices(As, Bs, cost, k, scale, deadline)
            us = _column_generation(As, Bs, cost, ps, _Run(k, _COARSE_ITERS, deadline, scale)).u
        else:
            ps, pDs = _rect_initial_prices(As, Bs, dDs, cost, k, scale, deadline)
            us = _rect_column_generation(As, Bs, dDs, cost, ps, pDs, _Run(k, _COARSE_ITERS, deadline, scale)).u
        v, _ = _row_min(B, As, -us, cost)  # c-transform, as in _initial_prices
        p = -v
    return p, _rect_pD(_row_min(A, B, p, cost)[0], dD, m)


# ------------------------------------------------------------------------------------------ swap repair


def improving_swaps(starts, goals, slot_of_uav, cost: str = "squared", tol: float = 0.0):
    """For each UAV i, the partner j whose slot exchange lowers the cost most (or -1) and that decrease.

    Exhaustive over all pairs, in chunks (O(N^2) time, O(N * chunk) memory)."""
    A = np.asarray(starts, float)
    B = np.asarray(goals, float)[np.asarray(slot_of_uav)]
    n = len(A)
    own = _pair_cost(A, B, np.arange(n), np.arange(n), cost)
    metric = "sqeuclidean" if cost == "squared" else "euclidean"
    partner = np.full(n, -1, dtype=np.int64)
    gain = np.zeros(n)
    for s, e in _chunks(n, n):
        # delta[i, j] = c(i, s_j) + c(j, s_i) - c(i, s_i) - c(j, s_j)
        d = cdist(A[s:e], B, metric) + cdist(B[s:e], A, metric) - own[s:e, None] - own[None, :]
        j = np.argmin(d, axis=1)
        dmin = d[np.arange(e - s), j]
        hit = dmin < -tol
        partner[s:e][hit] = j[hit]
        gain[s:e][hit] = -dmin[hit]
    return partner, gain


def swap_stabilize(starts, goals, slot_of_uav, cost: str = "squared", max_rounds: int = 1000):
    """Apply improving pairwise swaps until none is left; returns (permutation, rounds)."""
    A = np.asarray(starts, float)
    B = np.asarray(goals, float)
    perm = np.array(slot_of_uav, dtype=np.int64)
    scale = _scale(A, B, cost)
    for r in range(max_rounds):
        partner, gain = improving_swaps(A, B, perm, cost, tol=1e-12 * scale)
        cand = np.flatnonzero(partner >= 0)
        if len(cand) == 0:
            return perm, r
        used = np.zeros(len(A), bool)
        for i in cand[np.argsort(-gain[cand])]:
            j = partner[i]
            if not used[i] and not used[j]:
                perm[i], perm[j] = perm[j], perm[i]
                used[i] = used[j] = True
    return perm, max_rounds


# ------------------------------------------------------------------------------------------- front end


def _scale(A, B, cost):
    pts = np.vstack([A, B])
    diam = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) or 1.0
    return diam * diam if cost == "squared" else diam


def _validate(starts, goals, cost, square=True):
    if cost not in COSTS:
        raise InputError(f"assign_fast: unknown cost {cost!r}, expected one of {', '.join(COSTS)}")
    A = np.asarray(starts, dtype=float)
    B = np.asarray(goals, dtype=float)
    if A.ndim != 2 or B.ndim != 2 or A.shape[1] != B.shape[1] or A.shape[1] == 0:
        raise InputError(f"assign_fast: expected starts and goals of shape (N, 3), got {A.shape} and {B.shape}")
    if square and len(A) != len(B):
        raise InputError(f"assign_fast: expected as many slots as UAVs, got {len(B)} slots for {len(A)} UAVs")
    if len(A) == 0:
        raise InputError("assign_fast: no UAVs")
    if len(B) == 0:
        raise InputError("assign_fast: no slots")
    if not (np.isfinite(A).all() and np.isfinite(B).all()):
        raise InputError("assign_fast: starts and goals must be finite numbers")
    return A, B


def _reduce_axes(A, B, cost):
    """Drop axes that add only a per-row or per-column constant (squared cost); returns reduced A, B."""
    return _reduction(A, B, cost)[:2]


def _reduction(A, B, cost):
    """(reduced A, reduced B, row constants f, column constants g): ``c = c_reduced + f_i + g_j``.

    Dropping them is exact for a square problem (every row and every column is matched once); a rectangular one
    keeps the row constants of its unmatched rows on their dummy edges (:func:`_assign_rect`)."""
    f, g = np.zeros(len(A)), np.zeros(len(B))
    if cost != "squared":
        return A, B, f, g
    keep = [k for k in range(A.shape[1]) if np.ptp(A[:, k]) > 0 and np.ptp(B[:, k]) > 0]
    if not keep:
        keep = [0]
    for k in range(A.shape[1]):
        if k in keep:
            continue
        if np.ptp(A[:, k]) == 0:  # every start at the same coordinate: a constant per slot
            g += (A[0, k] - B[:, k]) ** 2
        else:  # every slot at the same coordinate: a constant per UAV
            f += (A[:, k] - B[0, k]) ** 2
    return np.ascontiguousarray(A[:, keep]), np.ascontiguousarray(B[:, keep]), f, g


def reverse_warm_start(prev_starts, prev_goals, prev: FastAssignment, starts, goals):
    """A proved-optimal start for the stage that flies an earlier one backwards, or None.

    When every UAV now sits at the slot ``prev`` gave it (``starts[i] == prev_goals[prev.slot_of_uav[i]]``)
    and the new slots are the earlier starts (``goals`` a permutation of ``prev_starts``, exactly), the
    problem is the earlier one transposed, so its certificate carries over: with ``prev``'s duals
    (u_i = min_j c_ij + p_j), the prices ``-u`` for the new slots make every UAV's own earlier start its row
    minimum. Returns ``(slot_of_uav, prices)`` to hand :func:`assign_fast` as ``warm``; it proves (or refutes)
    the optimum itself, over all N x N pairs."""
    if prev.row_duals is None:
        return None
    P0, P1 = np.asarray(prev_starts, float), np.asarray(prev_goals, float)
    S, G = np.asarray(starts, float), np.asarray(goals, float)
    if not (len(P0) == len(P1) == len(S) == len(G)) or S.shape != P0.shape:
        return None
    if np.abs(S - P1[prev.slot_of_uav]).max() > 1e-9:
        return None
    d, r = cKDTree(P0).query(G)  # new slot k is the earlier start of UAV r[k]
    if d.max() > 1e-9 or len(np.unique(r)) != len(r):
        return None
    perm = np.empty(len(G), dtype=np.int64)
    perm[r] = np.arange(len(G))
    return perm, -np.asarray(prev.row_duals, float)[r]


_DENSE_MAX_PAIRS = 50_000_000  # the rectangular dense fallback's limit (400 MB of costs; dense.RECTANGULAR_MAX_PAIRS)


def _dense_rect(A, B, cost):
    """scipy's exact rectangular solve: (slot_of_uav with -1 for spares, its total)."""
    from scipy.optimize import linear_sum_assignment

    c = cost_matrix(A, B, cost)
    r, s = linear_sum_assignment(c)
    perm = np.full(len(A), -1, dtype=np.int64)
    perm[r] = s
    return perm, float(c[r, s].sum())


def _finisher(A, B, cost, t0):
    """The :class:`FastAssignment` maker of one call: ``finish(perm, lb, optimal, iterations, method, swap_stable,
    duals=())`` costs ``perm`` exactly, caps a proved bound at the cost, and times the call from ``t0``."""

    def finish(perm, lb, optimal, iterations, method, swap_stable, duals=()):
        perm = np.asarray(perm, dtype=np.int64)
        total = assignment_cost(A, B, perm, cost)
        lb = min(float(lb), total) if optimal else float(lb)
        gap = 0.0 if optimal or total <= 0 else max(0.0, (total - lb) / total)
        perm.setflags(write=False)
        return FastAssignment(
            perm,
            cost,
            total,
            lb,
            bool(optimal),
            float(gap),
            int(iterations),
            time.perf_counter() - t0,
            method,
            bool(swap_stable),
            *duals,
        )

    return finish


def _assign_rect(A, B, cost, k, max_iterations, max_seconds, dense_max, t0) -> FastAssignment:
    """:func:`assign_fast` for N != M (module docstring, "Rectangular problems")."""
    n_uav, n_slot = len(A), len(B)

    finish = _finisher(A, B, cost, t0)

    fits = n_uav * n_slot <= _DENSE_MAX_PAIRS
    if min(n_uav, n_slot) <= max(dense_max, 2) and fits:
        perm, total = _dense_rect(A, B, cost)
        return finish(perm, total, True, 0, "dense", True)
    spares = n_uav > n_slot
    R, C = (A, B) if spares else (B, A)  # rows: the larger side (every column is matched)
    # constant axes: a column constant g_j is paid once per column in every assignment, so it is dropped; a row
    # constant f_i only by the matched rows, so it is subtracted from ALL of row i's edges, its dummy edge
    # included (dummy cost -f_i): every assignment then changes by sum_i f_i, and the row minima over real
    # columns stay exact nearest-neighbour queries in the reduced coordinates
    Rr, Cr, f, g = _reduction(R, C, cost)
    dD = -f
    scale = _scale(Rr, Cr, cost)
    deadline = None if max_seconds is None else t0 + max_seconds
    p0, pD0 = _rect_initial_prices(Rr, Cr, dD, cost, k, scale, deadline)
    st = _rect_column_generation(Rr, Cr, dD, cost, p0, pD0, _Run(k, max_iterations, deadline, scale, True))
    if spares:
        perm = st.sig
    else:  # rows were the slots
        perm = np.full(n_uav, -1, dtype=np.int64)
        on = np.flatnonzero(st.sig >= 0)
        perm[st.sig[on]] = on
    # the bound in the original coordinates: the reduction changed every assignment's cost by sum f + sum g
    lb = st.lb + float(f.sum() + g.sum())
    if st.certified:
        return finish(perm, lb, True, st.iterations, "column-generation", True, (st.u + f, st.p - g, st.pD))
    if fits:  # not certified within the budget: the exact dense solve when it fits
        perm, total = _dense_rect(A, B, cost)
        return finish(perm, total, True, st.iterations, "column-generation+dense", True)
    return finish(perm, lb, False, st.iterations, "column-generation", False)


def assign_fast(
    starts,
    goals,
    cost: str = "squared",
    *,
    k: int = 16,
    max_iterations: int = 30,
    max_seconds: float | None = None,
    dense_max: int = _DENSE_MAX,
    warm=None,
) -> FastAssignment:
    """Minimum-cost assignment of UAVs at ``starts`` (N, 3) to slots ``goals`` (M, 3), certified when possible.

    M < N: every slot gets one UAV, the other N - M are spares (``-1``); M > N: every UAV gets a slot, M - N stay
    empty (module docstring, "Rectangular problems"; ``warm`` is ignored there). Rectangular problems with
    ``min(N, M) <= dense_max`` (and at most 50 M pairs) are solved densely, and so are those the column
    generation does not certify when they fit; otherwise such a result has ``optimal=False``, its proven gap and
    ``swap_stable=False``.

    ``k``: candidate slots per UAV (and UAVs per slot) per round. ``max_iterations`` / ``max_seconds`` bound
    the column-generation loop; past them the best assignment is swap-stabilised and returned with its gap.
    Problems of at most ``dense_max`` UAVs go to scipy's dense solver (exact; faster there). ``warm``:
    ``(slot_of_uav, prices)`` believed optimal (e.g. :func:`reverse_warm_start`): if the certificate holds for
    them over all pairs the answer is that (``method="warm-start"``), otherwise the prices seed the column
    generation. Deterministic."""
    t0 = time.perf_counter()
    A, B = _validate(starts, goals, cost, square=False)
    if len(A) != len(B):
        return _assign_rect(A, B, cost, k, max_iterations, max_seconds, dense_max, t0)
    n = len(A)

    finish = _finisher(A, B, cost, t0)

    if n <= 2:
        if n == 1:
            return finish(np.zeros(1), assignment_cost(A, B, [0], cost), True, 0, "trivial", True)
        c = [assignment_cost(A, B, [0, 1], cost), assignment_cost(A, B, [1, 0], cost)]
        perm = [0, 1] if c[0] <= c[1] else [1, 0]
        return finish(perm, min(c), True, 0, "trivial", True)
    if n <= dense_max:
        from scipy.optimize import linear_sum_assignment  # slow to import; only the dense path needs it

        r, c = linear_sum_assignment(cost_matrix(A, B, cost))
        perm = np.empty(n, dtype=np.int64)
        perm[r] = c
        return finish(perm, assignment_cost(A, B, perm, cost), True, 0, "dense", True)

    Ar, Br, f, g = _reduction(A, B, cost)
    scale = _scale(Ar, Br, cost)
    deadline = None if max_seconds is None else t0 + max_seconds
    if warm is not None:  # the certificate (module docstring, step 5) for the given slots and prices
        perm = np.asarray(warm[0], dtype=np.int64)
        p = np.asarray(warm[1], dtype=float) + g  # in the reduced coordinates
        if perm.shape == (n,) and p.shape == (n,) and np.array_equal(np.sort(perm), np.arange(n)):
            u, _ = _row_min(Ar, Br, p, cost)
            slack = _pair_cost(Ar, Br, np.arange(n), perm, cost) + p[perm] - u
            if np.all(slack <= 1e-12 * scale):
                return finish(perm, assignment_cost(A, B, perm, cost), True, 0, "warm-start", True, (u + f, p - g))
            p0 = p
        else:
            p0 = _initial_prices(Ar, Br, cost, k, scale, deadline)
    else:
        p0 = _initial_prices(Ar, Br, cost, k, scale, deadline)
    st = _column_generation(Ar, Br, cost, p0, _Run(k, max_iterations, deadline, scale, True))
    # the bound in the original coordinates: dropped axes add the same constant to every permutation
    shift = assignment_cost(A, B, st.sig, cost) - st.cost
    lb = st.lb + shift
    if st.certified:
        return finish(st.sig, lb, True, st.iterations, "column-generation", True, (st.u + f, st.p - g))
    perm, rounds = swap_stabilize(A, B, st.sig, cost)
    return finish(perm, lb, False, st.iterations, "column-generation" + ("+swap" if rounds else ""), True)
