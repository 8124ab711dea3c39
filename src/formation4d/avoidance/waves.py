"""Altitude layers in waves: what layers cannot separate is ordered in time, only where it conflicts.

Where no layering exists (a dense 3D formation whose vertical order must invert in one column), the conflicts
of a large stage are still local: a few clusters of UAVs that no layer can separate, in a fleet that layers
separate everywhere else. This method gives each UAV a *wave* w (an integer) as well as a layer L. The waves fly
one after another, in ascending order; each wave is the three-phase layer schedule of :mod:`.layers` (climb L dh,
synchronized lifted transit, descent) for the UAVs of that wave, while every other UAV hovers -- at its start if
its wave is later, at its slot if it is earlier. Almost every UAV stays in wave 0 (the plain layering); a UAV
that no layer clears of the UAVs already placed tries the waves 1, -1, 2, -2, ... (each with the layers 0, 1, -1,
...), so only the UAVs of a conflicting cluster are ordered, and the stage is as many transits long as the
deepest cluster needs, not one transit per UAV (:mod:`.sequential`).

Every pair test is exact and in closed form, the same point-to-polyline distance as the layers' (the relative
path A -> A + dH -> B + dH -> B, :func:`.base.offset_clearance`):

* same wave: the layer test (relative start, relative slot, layer difference);
* i's wave before j's: i's lifted polyline against the point start_j (j hovers there while i flies), and j's
  lifted polyline against the point slot_i (i is there when j flies); between the two waves the pair is at
  (slot_i, start_j), the end of the first polyline, so that instant is covered too.

Broad phase: same-wave pairs need only the horizontal synchronized candidates (as for layers, read per UAV as the
greedy asks: :class:`.base.LazyRows`); pairs in different waves need the pairs whose horizontal track passes within
d_safe of the other's start or slot, which are found, for each UAV that leaves wave 0, by one vectorised
point-to-segment pass over the fleet (O(N) per such UAV; they are few). The greedy order is the layers' (most
same-layer conflicts first, then longest move first); its main-wave placements that need no cross-wave test are
compiled (:class:`_MainWave`, the same test). The search can fail (then :func:`.layers.altitude` goes on to
its next step); the plan it returns is verified like every other.
"""

from __future__ import annotations

import numpy as np

from ..assignment.scan import have_numba
from ..errors import UnsafePlanError
from ..geometry import moving_pairs_within, point_segment_distance
from ..settings import Limits
from .base import (
    MAX_LAYERS,
    BroadPhases,
    LazyRows,
    StageMotion,
    chunk_rows,
    layer_motion,
    layer_table,
    offset_clearance,
)

__all__ = ["waves", "MAX_WAVES", "MAX_CLUSTER_LAYERS"]

MAX_WAVES = 16
"""Waves tried on either side of the main one (wave 0) before the method gives up."""
MAX_CLUSTER_LAYERS = 8
"""Layers tried (up and down) for each UAV of a conflicting cluster, in every wave."""
_TOL = 1e-6
_UNSET = np.iinfo(np.int64).min


def _lift(L, dh):
    out = np.zeros((len(L), 3))
    out[:, 2] = L * dh
    return out


def _near(i, starts, goals, safe):
    """UAVs whose start or slot is within ``safe`` horizontally of i's track, or whose track passes within
    ``safe`` of i's start or slot (i itself excluded). The exact distances are taken only for the UAVs a box
    test keeps (:func:`_box_near`: a superset), which is what made this per-UAV query cheap at 16,000 UAVs."""
    r = safe + _TOL
    if have_numba():  # the same UAVs, one compiled call (:func:`.._kinetic_kernels.tracks_near`)
        from .._kinetic_kernels import tracks_near

        f64 = np.ascontiguousarray
        return tracks_near(int(i), f64(starts, dtype=float), f64(goals, dtype=float), r + 1e-9, r)
    k = _box_near(i, starts, goals, r + 1e-9)  # + 1e-9 m: the distances' round-off
    s, g = starts[k].copy(), goals[k].copy()
    s[:, 2] = 0.0
    g[:, 2] = 0.0
    a, b = starts[i].copy()[None], goals[i].copy()[None]
    a[:, 2] = 0.0
    b[:, 2] = 0.0
    hit = (
        (point_segment_distance(s, a, b) < r)
        | (point_segment_distance(g, a, b) < r)
        | (point_segment_distance(a, s, g) < r)
        | (point_segment_distance(b, s, g) < r)
    )
    return k[hit]


def _box_near(i, starts, goals, r):
    """The UAVs j != i (increasing) where, horizontally, j's start or slot lies in i's track's box expanded by
    ``r``, or i's start or slot in j's: compiled with numba (:func:`.._kinetic_kernels.track_boxes_near`), else
    numpy."""
    if have_numba():
        from .._kinetic_kernels import track_boxes_near

        return track_boxes_near(int(i), np.ascontiguousarray(starts, float), np.ascontiguousarray(goals, float), r)
    s, g = starts[:, :2], goals[:, :2]
    lo, hi = np.minimum(s, g) - r, np.maximum(s, g) + r

    def inside(p, lo_, hi_):
        return ((p >= lo_) & (p <= hi_)).all(axis=-1)

    hit = inside(s, lo[i], hi[i]) | inside(g, lo[i], hi[i]) | inside(s[i], lo, hi) | inside(g[i], lo, hi)
    hit[i] = False
    return np.flatnonzero(hit)


class _Search:
    """The greedy's state: each UAV's wave and layer (``_UNSET`` while unplaced) and the cross-wave neighbours."""

    def __init__(self, starts, goals, limits: Limits):
        self.starts, self.goals = starts, goals
        self.safe, self.dh = limits.safe_distance_m, limits.layer_height_m
        n = len(starts)
        self.W = np.full(n, _UNSET, dtype=np.int64)
        self.L = np.zeros(n, dtype=np.int64)
        self.near: dict[int, np.ndarray] = {}  # i -> _near(i), for every UAV that left (or tried to leave) wave 0
        self.extra: list[list[int]] = [[] for _ in range(n)]  # k -> the UAVs d with k in near[d]
        self.has_extra = np.zeros(n, bool)  # extra[k] not empty: k's main-wave placement has cross-wave tests
        low = np.minimum(starts[:, 2], goals[:, 2])
        self.low, self.floor_m = low, limits.min_altitude_m

    def spread(self, i):
        """Compute i's cross-wave neighbours once and tell them about i."""
        if i not in self.near:
            nb = _near(i, self.starts, self.goals, self.safe)
            self.near[i] = nb
            for k in nb.tolist():
                self.extra[k].append(i)
            self.has_extra[nb] = True

    def cross(self, i, w, nb):
        """(P,) the least clearance of i in wave w against placed UAVs ``nb`` of other waves, i's own flight
        left out: the part that does not depend on i's layer (each j's flight against i hovering) and the
        points i's flight must clear (start_j or slot_j)."""
        s, g = self.starts, self.goals
        earlier = self.W[nb] < w
        here = np.where(earlier[:, None], g[i], s[i])  # where i hovers while j flies
        theirs = offset_clearance(s[nb] - here, g[nb] - here, _lift(self.L[nb], self.dh))
        point = np.where(earlier[:, None], g[nb], s[nb])  # where j hovers while i flies
        return theirs, point

    def place(self, i, sync, waves, layers):
        """Give i the first (wave, layer) of ``waves`` and ``layers`` (an int array) clear of every placed
        neighbour; False if none. The first layer is tried alone (it usually is clear), the others all at once."""
        s, g, safe, dh = self.starts, self.goals, self.safe, self.dh
        W = self.W
        sync = sync[W[sync] != _UNSET]
        cands = layers[(layers >= 0) | (self.low[i] + layers * dh >= self.floor_m - _TOL)]
        for w in waves:
            same = sync[W[sync] == w]
            others = list(self.near.get(i, ())) if w != 0 else []
            others = np.unique(np.asarray(others + self.extra[i], dtype=np.int64))
            others = others[(W[others] != _UNSET) & (W[others] != w)] if len(others) else others
            if len(others):
                theirs, point = self.cross(i, w, others)
                if theirs.min() < safe - _TOL:
                    continue
            for chunk in (cands[:1], cands[1:]):
                ok = np.ones(len(chunk), bool)
                if len(same) and len(chunk):  # same wave: the layer test, every candidate layer at once
                    ok &= layer_table(s[i] - s[same], g[i] - g[same], self.L[same], chunk, dh, safe).all(axis=0)
                if len(others) and len(chunk):  # other waves: i's lifted flight against where they hover
                    lift = np.zeros((len(chunk), len(others), 3))
                    lift[..., 2] = chunk[:, None] * dh
                    A = np.broadcast_to(s[i] - point, lift.shape)
                    B = np.broadcast_to(g[i] - point, lift.shape)
                    ok &= offset_clearance(A, B, lift).min(axis=1) >= safe - _TOL
                if ok.any():
                    W[i], self.L[i] = w, int(chunk[int(np.argmax(ok))])
                    return True
        return False


def waves(starts: np.ndarray, goals: np.ndarray, limits: Limits, broad: BroadPhases | None = None) -> StageMotion:
    """One stage as altitude layers flown in waves (module docstring). ``broad``: the stage's broad phases that
    earlier methods computed (:class:`.base.BroadPhases`; the plan is the same without)."""
    n = len(starts)
    safe = limits.safe_distance_m
    rows = LazyRows(starts[:, :2], goals[:, :2], safe + _TOL, None if broad is None else broad.known(2, safe + _TOL))
    same = np.zeros(n, dtype=np.int64)  # each UAV's conflicts on straight lines (nobody lifted)
    # those pairs from the 3D broad phase (far sparser): a pair in conflict is in both, the same test decides
    if broad is not None:
        pairs = broad.pairs(3, safe)
    else:
        pairs, _ = moving_pairs_within(starts, goals, safe) if n > 1 else (np.empty((0, 2), np.int64), None)
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        c0 = offset_clearance(starts[i] - starts[j], goals[i] - goals[j], np.zeros((len(pairs), 3))) < safe - _TOL
        np.add.at(same, i[c0], 1)
        np.add.at(same, j[c0], 1)
    move = np.linalg.norm(goals - starts, axis=1)
    height = starts[:, 2] + goals[:, 2]
    order = np.lexsort((-move, -same, height))  # lowest first (what a column inverts), as layers' third order
    layer_cands = np.array([0] + [c for k in range(1, MAX_LAYERS + 1) for c in (k, -k)], dtype=np.int64)
    search = _Search(starts, goals, limits)
    W, L = search.W, search.L
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    cluster_layers = layer_cands[: 2 * MAX_CLUSTER_LAYERS + 1]
    every = [0] + [w for k in range(1, MAX_WAVES + 1) for w in (k, -k)]
    clusters = []
    main_wave = _MainWave(order, rows, search, np.array(layer_cands, dtype=np.int64)) if have_numba() else None
    at, order_list = 0, order.tolist()
    while at < n:
        if main_wave is not None:  # compiled, as far as no UAV of another wave is near
            at = main_wave.place_from(at)
            if at == n:
                break
        i = order_list[at]
        at += 1
        if search.place(i, rows.row(i), [0], layer_cands):
            continue
        search.spread(i)  # i's conflicting cluster: i and its placed neighbours, resolved with waves
        near = np.concatenate([rows.row(i), search.near[i]]).astype(np.int64)
        group = np.unique(near[W[near] != _UNSET])
        group = np.append(group[np.argsort(rank[group])], i)
        saved = W[group].copy(), L[group].copy()
        for k in group.tolist():
            search.spread(k)
        tried = every[: 2 * min(MAX_WAVES, len(group)) + 1]  # a cluster of m UAVs never needs more than m waves
        for arrangement in _arrangements(group, height):
            W[group] = _UNSET
            if all(search.place(k, rows.row(k), tried, cluster_layers) for k in arrangement.tolist()):
                clusters.append(len(group))
                break
        else:
            W[group], L[group] = saved
            raise UnsafePlanError(
                f"waves: no order of a conflicting cluster of {len(group)} UAV(s) in {len(tried)} waves keeps every "
                f"pair {safe:g} m apart"
            )
    return _wave_motion(starts, goals, W, L, limits, (rows.described(), clusters))


class _MainWave:
    """The greedy's main-wave placements compiled (:func:`._greedy_kernels.place_wave0`): from a position of the
    order on, each UAV whose placement needs no cross-wave test (no UAV that left wave 0 has it near) takes the
    first layer of the candidates clear of its neighbours in wave 0 -- what :meth:`_Search.place` gives it for
    wave 0 alone, the same test -- until one needs the cross-wave tests or has no clear layer, which
    :func:`waves` places itself. The rows are read chunk by chunk of the order (:func:`.base.chunk_rows`)."""

    def __init__(self, order, rows, search: _Search, cands):
        self.order, self.rows, self.search, self.cands = np.asarray(order, dtype=np.int64), rows, search, cands
        self.s64 = np.ascontiguousarray(search.starts, dtype=float)
        self.g64 = np.ascontiguousarray(search.goals, dtype=float)
        self.csr_from, self.read_to = 0, 0  # the rows read for the order's positions [csr_from, read_to)
        self.csr = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64))

    def place_from(self, at: int) -> int:
        """Place from position ``at`` on; the position of the first UAV left to the caller (``len(order)``: none)."""
        from ._greedy_kernels import place_wave0

        se = self.search
        while at < len(self.order):
            if at >= self.read_to:  # the next chunk's rows
                ptr, nbr, self.read_to = chunk_rows(self.rows, self.order, at)
                self.csr_from, self.csr = at, (ptr, nbr)
            ptr, nbr = self.csr
            lo, hi = ptr[at - self.csr_from], ptr[self.read_to - self.csr_from]
            done = place_wave0(
                self.order[at : self.read_to],
                (ptr[at - self.csr_from : self.read_to - self.csr_from + 1] - lo, nbr[lo:hi]),
                se.has_extra,
                (se.W, se.L),
                (self.s64, self.g64),
                (self.cands, float(se.floor_m), se.low),
                (float(se.dh), se.safe - _TOL, _UNSET),
            )
            at += done
            if at < self.read_to:
                return at
        return at


def _arrangements(group, height):
    """The placement orders tried for a conflicting cluster (its last UAV the one that could not be placed):
    lowest first, highest first, the stuck UAV first, the stuck UAV last."""
    by_height = group[np.argsort(height[group], kind="stable")]
    yield by_height
    yield by_height[::-1]
    yield np.roll(group, 1)
    yield group


def _wave_motion(starts, goals, W, L, limits: Limits, counts_: tuple) -> StageMotion:
    """The waves one after another, each the three-phase layer motion of its UAVs while the others hover."""
    n = len(starts)
    cur = starts.copy()
    times, frames, breaks = [np.zeros(1)], [starts[:, None, :]], {0}
    delays = np.zeros(n)
    order = np.unique(W)
    for w in order:
        movers = W == w
        to = cur.copy()
        to[movers] = goals[movers]
        m = layer_motion(cur, to, np.where(movers, L, 0), limits, "")
        t0, base = float(times[-1][-1]), sum(len(t) for t in times) - 1
        delays[movers] = t0
        times.append(t0 + m.times_s[1:])
        frames.append(m.positions_m[:, 1:])
        breaks.update(base + q for q in m.phase_breaks)
        cur = to
    times_s = np.concatenate(times)
    pos = np.concatenate(frames, axis=1)
    if len(times_s) == 1:
        pos = goals[:, None, :].copy()
    rows, clusters = counts_
    later = n - int((W == 0).sum())
    top = int(np.abs(L).max()) if n else 0
    note = (
        f"layers in waves: {rows}, {len(clusters)} conflicting "
        f"cluster(s) ordered (largest {max(clusters, default=0)} UAV(s)); {len(order)} wave(s), {later} UAV(s) "
        f"outside the main wave, {int((L != 0).sum())} lifted or lowered, top layer {top}"
    )
    return StageMotion(times_s, pos, L.astype(np.int64), delays, "layers+waves", (note,), tuple(sorted(breaks)))
