"""Beyond the paper: exact 4D avoidance with the fewest altitude layers, or with time offsets.

**Altitude layers** (``layers``, strategy ``altitude``). Each stage runs three phases on one clock:

1. *climb*: every UAV with layer L climbs L * dh at the vertical limit, then hovers, until T_c = L_max dh / v_z;
2. *transit*: every UAV flies its lifted straight line start + L dh -> slot + L dh, all synchronized (one shared
   fraction s(t), so all take T_t = the slowest UAV's time under both speed limits);
3. *descent*: the mirror of the climb: each UAV hovers, then descends L dh and reaches its slot at 2 T_c + T_t.

The relative motion of two UAVs i, j then depends only on dL = L_i - L_j, not on L_max. With A = start_i -
start_j, B = slot_i - slot_j and H = dL dh z^, it is the polyline A -> A + H -> B + H -> B (the climb, the
synchronized transit and the descent; the parts where both climb or descend together keep A or B fixed). So
the pair is clear iff the distance from the origin to that polyline is >= d_safe: an exact test in closed form.
It can fail only if the *horizontal* relative motion comes within d_safe (lifting changes z only), which gives
a layer-independent broad phase (:func:`formation4d.geometry.moving_pairs_within` on x, y). It is read only
where needed (:class:`_Rows`): a UAV none of whose placed neighbours is off its line and none of whose
straight-line conflicts (the 3D broad phase) is placed takes layer 0 without a test, which is what the test finds.

Placement (documented heuristic): UAVs in order of most same-layer conflicts first, then longest move first;
each takes the lowest layer L >= 0 at which its whole move -- climb, hover, transit, descent, hover -- is clear
of every UAV already placed. When that needs two or more layers up, and the fleet has at most
``MAX_ORDERINGS_N`` UAVs, a second order (longest move first) and a third (lowest first: start z + slot z, so in
a column of a 3D formation the lower UAV takes the lower layer) are tried and the paper's own layering is checked
under this exact model; the lowest top layer wins (then the fewest lifted UAVs). At any size, an order that finds
no layering is followed by the next. On planar cases the paper's layering is always valid here (its same-layer
pairs are spatially clear, and different layers are >= dh apart in transit), so this method never climbs higher
than the paper's. Where no layering with L >= 0 exists (3D formations whose vertical order must invert), layers
below the straight line are allowed as well (0, 1, -1, 2, -2, ...; first and third order), never below
``Limits.min_altitude_m``.

**Time offsets** (strategy ``stagger``): nobody climbs; UAV i waits k_i tau at its start (tau = d_safe / v, the
time to fly one safe distance) and then flies its straight line so that *every* UAV still reaches its slot at
the stage instant T_t + K tau. Candidates are the pairs whose routes come within d_safe in space (time
ignored: a superset); for K = 0, 1, 2, ... the greedy gives each UAV the smallest delay that is clear of all
placed UAVs, exactly in continuous time; the first K that places everyone wins.

**altitude** (the default strategy) is ``layers``; for a stage where no layering exists (dense 3D formations,
a ground grid to tall columns) it falls back to ``offsets`` (shifts in any of 26 directions, same exact test),
then the stage split into a vertical and a level leg (:func:`.relay.vertical_split`, each leg layered), then
layers flown in waves (:mod:`.waves`: only the conflicting clusters ordered in time), then
``stagger``, then the stage flown through a flat relay grid (:mod:`.relay`: two layered sub-stages), then
layers and delays together, then :mod:`.sequential`. The broad phases one method computed are kept for the next
(:class:`.base.BroadPhases`). **auto**: per stage, both; the shorter stage wins, then the fewer layers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from ..assignment.scan import have_numba
from ..errors import UnsafePlanError
from ..geometry import closest_approach, moving_pairs_within, segment_pairs_within
from ..settings import Limits
from .base import (
    MAX_LAYERS,
    BroadPhases,
    KnownRows,
    LazyRows,
    StageMotion,
    _csr,
    box_row,
    chunk_rows,
    compiled_row,
    layer_motion,
    layer_table,
    offset_clearance,
    rows_enough,
    transit_time_s,
)
from .clearance import PairTracks, transit_band, windowed_layer_clearance
from .paper import paper_rising_numbers

__all__ = [
    "layers",
    "altitude",
    "offsets",
    "offset_clearance",
    "stagger",
    "hybrid",
    "hybrid_clearance",
    "HybridMove",
    "auto",
    "STRATEGIES",
    "layer_clearance",
    "stagger_clearance",
    "MAX_LAYERS",
    "MAX_ORDERINGS_N",
]

MAX_DELAY_STEPS = 64
"""Give up rather than stagger departures over more than this many tau."""
MAX_ORDERINGS_N = 2000
"""Up to this fleet size, more than one placement order is tried."""
_TOL = 1e-6


def layer_clearance(A, B, dl, dh, axis=None):
    """Exact minimum distance over a stage of pairs with relative start A, relative slot B (each (P, 3)) and
    layer difference ``dl`` (P,), under the three-phase schedule (module docstring); ``axis`` the unit vector
    the layers stack along (None: z)."""
    return offset_clearance(A, B, _lift(np.broadcast_to(dl, A.shape[:-1]), dh, axis))


def _lift(dl, dh, axis):
    """(..., 3) the lift of layer differences ``dl`` (...) of height ``dh`` along ``axis`` (None: z)."""
    dl = np.asarray(dl)
    if axis is None:
        out = np.zeros(dl.shape + (3,))
        out[..., 2] = dl * dh
        return out
    return (dl * dh)[..., None] * np.asarray(axis, dtype=float)


def plane_axis(starts: np.ndarray, goals: np.ndarray, safe_distance_m: float):
    """The horizontal unit normal of the vertical plane both formations stand in (an upright text to an upright
    text), or None. The rule: the horizontal footprint of all starts and slots is narrower than
    ``safe_distance_m`` across its main direction. Altitude layers there shift UAVs *within* the plane, and every
    UAV has the horizontal neighbours of its whole column; layers stacked along the normal step out of the plane,
    as altitude layers step out of a level formation."""
    pts = np.concatenate([starts[:, :2], goals[:, :2]])
    if len(pts) < 3:
        return None
    c = pts - pts.mean(axis=0)
    _, vec = np.linalg.eigh(c.T @ c)
    normal = vec[:, 0]  # the direction of least spread
    across = c @ normal
    if float(across.max() - across.min()) >= safe_distance_m:
        return None
    normal = np.where(np.abs(normal) < 1e-12, 0.0, normal)
    normal /= np.linalg.norm(normal)
    return np.array([normal[0], normal[1], 0.0])


def _basis(axis):
    """(3, 2) an orthonormal basis of the plane normal to ``axis`` (None: x, y)."""
    if axis is None:
        return None
    along = np.array([-axis[1], axis[0], 0.0])
    return np.column_stack([along, [0.0, 0.0, 1.0]])


def _straight_conflict_mask(starts, goals, pairs, safe, band=None):
    """(P,) bool: which candidate pairs conflict when nobody is lifted or shifted."""
    if not len(pairs):
        return np.zeros(0, dtype=bool)
    i, j = pairs[:, 0], pairs[:, 1]
    return (
        _clear(_pairs(i, j, starts[i] - starts[j], goals[i] - goals[j], _windowed(band, starts, goals)), 0, 0, 1.0)
        < safe - _TOL
    )


def _straight_conflicts(starts, goals, pairs, safe, band=None):
    """(N,) how many candidate pairs of each UAV conflict when nobody is lifted or shifted."""
    same = np.zeros(len(starts), dtype=np.int64)
    if len(pairs):
        c0 = _straight_conflict_mask(starts, goals, pairs, safe, band)
        np.add.at(same, pairs[c0, 0], 1)
        np.add.at(same, pairs[c0, 1], 1)
    return same


_UNSET = np.iinfo(np.int64).min


@dataclass(frozen=True)
class _Windowed:
    """The clocks' band (:mod:`.clearance`) with the stage's starts and goals: what the windowed bound reads."""

    band: object
    starts: np.ndarray
    goals: np.ndarray


def _windowed(band, starts, goals):
    return None if band is None else _Windowed(band, starts, goals)


@dataclass(frozen=True)
class _Pairs:
    """Pairs (i, j) as :func:`_clear` tests them: relative starts and slots (P, 3) in m; with the clocks' band
    (:mod:`.clearance`) also the pairs' own tracks and the band (else None)."""

    rel_start_m: np.ndarray
    rel_slot_m: np.ndarray
    tracks: PairTracks | None = None
    band: object = None


def _pairs(i, j, A, B, wb: _Windowed | None) -> _Pairs:
    """The :class:`_Pairs` of UAVs ``i`` (P,) or one, and ``j`` (P,), with relative starts A and slots B."""
    if wb is None:
        return _Pairs(A, B)
    si, gi = np.broadcast_to(wb.starts[i], A.shape), np.broadcast_to(wb.goals[i], A.shape)
    return _Pairs(A, B, PairTracks(si, gi, wb.starts[j], wb.goals[j]), wb.band)


@dataclass(frozen=True)
class _Stage:
    """One stage as the layer placement reads it: starts and slots (N, 3) in m, the safe distance and the layer
    height in m, the unit vector the layers stack along (None: z)."""

    starts: np.ndarray
    goals: np.ndarray
    safe_distance_m: float
    layer_height_m: float
    axis: np.ndarray | None = None


@dataclass(frozen=True)
class _Search:
    """A greedy placement's fixed inputs (:func:`_greedy_layers`): the candidate layers in the order tried, the
    floor (m; None: no layer below 0), each UAV's lowest height (m) and how far one layer lifts it (m), the
    straight-line conflicts (CSR) and each UAV's shortcut code (0: no conflict, 1: some, 2: always tested)."""

    cands: np.ndarray
    floor_m: float | None
    low_m: np.ndarray
    dz_m: float
    conflicts: tuple
    shortcut: np.ndarray


_ROW_WINDOWS = 8
"""A row read alone box-tests the fleet over this many parts of the shared motion (long moves: small boxes)."""


class _Rows:
    """Every UAV's horizontal neighbours: the UAVs whose horizontal synchronized closest approach comes within
    ``radius_m`` (the only pairs some layering can bring into conflict, lifting changes z only). A UAV's row is
    computed when the placement first asks for it (a box test over the fleet, then the exact closest approach);
    once many are asked, all at once by the broad phase (:func:`~formation4d.geometry.moving_pairs_within`).
    ``conflicts``: the rows of the pairs in conflict at one layer (straight lines, exact), or None (a band:
    then every row is read)."""

    def __init__(self, starts, goals, radius_m, conflicts=None, pairs=None, basis=None, broad=None):
        if basis is None:  # altitude layers: the horizontal motion
            self.a, self.b = np.ascontiguousarray(starts[:, :2]), np.ascontiguousarray(goals[:, :2])
        else:  # layers along another axis: the motion projected on the plane normal to it
            self.a, self.b = np.ascontiguousarray(starts @ basis), np.ascontiguousarray(goals @ basis)
        self.n, self.radius_m = len(starts), float(radius_m)
        # the boxes of each UAV's track over ``_ROW_WINDOWS`` equal parts of the shared motion: a pair can come
        # within the radius only where both are in the same part, so it must overlap (expanded) in one of them
        f = np.linspace(0.0, 1.0, _ROW_WINDOWS + 1)[:, None, None]
        ends = self.a[None] + f * (self.b - self.a)[None]
        self.lo, self.hi = np.minimum(ends[:-1], ends[1:]), np.maximum(ends[:-1], ends[1:])
        self.conflicts = None if conflicts is None else _csr(self.n, conflicts)
        # rows are read one by one until this many are asked, then all at once; where the UAVs in straight-line
        # conflict alone are that many (the later UAV of each conflicting pair is asked, and lifts spread), all at once
        self.lazy = self.n // 8 + 64
        if conflicts is not None and len(np.unique(conflicts)) >= self.lazy:
            self.lazy = 0
        self.asked: dict[int, np.ndarray] = {}
        self.read = 0  # neighbours in the rows read one by one
        self.pairs = pairs
        self.csr = None if pairs is None else _csr(self.n, pairs)
        self.broad = broad  # the stage's broad phases (altitude layers only): all pairs found once, kept for waves

    def row(self, i: int) -> np.ndarray:
        if self.csr is None and rows_enough(len(self.asked), self.read, self.lazy):
            self.all_pairs()
        if self.csr is not None:
            ptr, nbr = self.csr
            return nbr[ptr[i] : ptr[i + 1]]
        got = self.asked.get(i)
        if got is None and have_numba():  # the same row, compiled (:func:`.base.compiled_row`)
            got = self.asked[i] = compiled_row(self, i, self.radius_m + 1e-9, self.radius_m + 1e-9)
            self.read += len(got)
        elif got is None:
            r, lo, hi = self.radius_m + 1e-9, self.lo, self.hi  # (+ 1e-9 m: round-off of the parts' ends)
            j = box_row(lo, hi, i, r)
            first, second = np.minimum(j, i), np.maximum(j, i)  # as the broad phase orders a pair
            pad = np.zeros((len(j), 2))
            dist, _ = closest_approach(self.a[first] - self.a[second], self.b[first] - self.b[second], pad, pad)
            got = self.asked[i] = j[dist < r]
            self.read += len(got)
        return got

    def all_pairs(self) -> np.ndarray:
        if self.pairs is None:
            if self.broad is not None:
                self.pairs = self.broad.pairs(2, self.radius_m)
            else:
                self.pairs, _ = moving_pairs_within(self.a, self.b, self.radius_m)
            self.csr = _csr(self.n, self.pairs)
        return self.pairs

    def described(self) -> str:
        if self.pairs is not None:
            return f"{len(self.pairs)} candidate pair(s) from the horizontal broad phase"
        return f"horizontal neighbours of the {len(self.asked)} UAV(s) not clear on their straight line"


def _floor_reach(starts, goals, dh, axis):
    """``(low, dz)``: each UAV's lowest height (m; the floor is a height) and how far up one layer lifts it."""
    return np.minimum(starts[:, 2], goals[:, 2]), (dh if axis is None else dh * float(axis[2]))


def _greedy_layers(order, stage: _Stage, rows: _Rows, floor_m=None, band=None):
    """Greedy placement. Layers are >= 0 (above the straight line); with ``floor_m`` set, negative layers
    (below it) are tried too, in the order 0, 1, -1, 2, -2, ..., never taking a UAV below ``floor_m``. ``rows``:
    the neighbours of every UAV (:class:`_Rows`). Without a band, a UAV none of whose placed neighbours is off
    its line and none of whose straight conflicts is placed takes layer 0 without a test: that is what the test
    finds (at layer difference 0 the layer test is the straight one)."""
    starts, goals, safe, dh, axis = stage.starts, stage.goals, stage.safe_distance_m, stage.layer_height_m, stage.axis
    wb = _windowed(band, starts, goals)
    n = len(starts)
    L = np.full(n, _UNSET, dtype=np.int64)
    if floor_m is None:
        cands = list(range(MAX_LAYERS + 1))
    else:
        cands = [0] + [c for k in range(1, MAX_LAYERS + 1) for c in (k, -k)]
    low, dz = _floor_reach(starts, goals, dh, axis)
    cands_arr = np.array(cands, dtype=np.int64)
    fast = wb is None and rows.conflicts is not None
    off_line = np.zeros(n, dtype=np.int64)  # placed neighbours at a layer other than 0
    cptr, cnbr = rows.conflicts if fast else (np.zeros(n + 1, dtype=np.int64), None)
    shortcut = (np.diff(cptr) > 0).astype(np.int64) if fast else np.full(n, 2)  # 0: no conflict, 1: some
    if fast and floor_m is not None:
        shortcut[low < floor_m - _TOL] = 2  # layer 0 not allowed: tested
    search = _Search(cands_arr, floor_m, low, dz, (cptr, cnbr), shortcut)
    shortcut = shortcut.tolist()
    order_list = order.tolist()
    for p, i in enumerate(order_list):
        if wb is None and rows.csr is not None:  # every row known: the rest at once (compiled, or in batches)
            ok = _place_known(order[p:], stage, rows, L, off_line, search)
            return L if ok else None
        if shortcut[i] < 2 and off_line[i] == 0:
            if shortcut[i] == 0 or not (L[cnbr[cptr[i] : cptr[i + 1]]] != _UNSET).any():
                L[i] = 0
                continue
        row = rows.row(i)
        nb = row[L[row] != _UNSET]
        if len(nb) == 0:
            L[i] = 0
            continue
        A = starts[i] - starts[nb]
        B = goals[i] - goals[nb]
        if wb is None:  # the first layer alone (usually clear), then every other candidate at once
            found = _first_clear(
                A,
                B,
                L[nb],
                cands_arr if floor_m is None else cands_arr[low[i] + cands_arr * dz >= floor_m - _TOL],
                dh,
                safe,
                axis,
            )
            if found is None:
                return None
            L[i] = found
        else:
            pairs, Lnb = _pairs(i, nb, A, B, wb), L[nb]  # the same for every candidate
            for cand in cands:
                if cand < 0 and low[i] + cand * dz < floor_m - _TOL:
                    continue
                if _clear(pairs, cand, Lnb, dh, axis).min() >= safe - _TOL:
                    L[i] = cand
                    break
            else:
                return None
        if L[i] != 0:
            off_line[row] += 1
    return L


def _gather(ptr, nbr, members):
    """The CSR rows of ``members`` flattened: (the index into ``members`` of each entry, the entry)."""
    counts = ptr[members + 1] - ptr[members]
    owner = np.repeat(np.arange(len(members)), counts)
    start = np.repeat(ptr[members] - (np.cumsum(counts) - counts), counts)
    return owner, nbr[start + np.arange(len(owner))]


def _place_known(rest, stage: _Stage, rows, L, off_line, search: _Search) -> bool:
    """The greedy of :func:`_greedy_layers` for the UAVs ``rest`` (in order) once every row is known, with the
    same result: compiled UAV by UAV, each candidate tested against the placed neighbours until one fails
    (:func:`._greedy_kernels.place_layers`; numba installed), else in runs of independent UAVs
    (:func:`_place_batched`). Updates ``L`` and ``off_line`` in place; False where some UAV has no clear layer."""
    if not have_numba():
        return _place_batched(rest, stage, rows, L, off_line, search)
    from ._greedy_kernels import place_layers

    cptr, cnbr = search.conflicts
    u = np.array([0.0, 0.0, 1.0]) if stage.axis is None else np.asarray(stage.axis, dtype=float)
    floor_m = 0.0 if search.floor_m is None else float(search.floor_m)
    failed = place_layers(
        np.ascontiguousarray(rest, dtype=np.int64),
        rows.csr,
        (cptr, np.zeros(0, dtype=np.int64) if cnbr is None else cnbr, search.shortcut),
        (L, off_line),
        (np.ascontiguousarray(stage.starts, dtype=float), np.ascontiguousarray(stage.goals, dtype=float)),
        (search.cands, search.floor_m is not None, floor_m, search.low_m, float(search.dz_m)),
        (float(stage.layer_height_m), u, stage.safe_distance_m - _TOL),
        _UNSET,
    )
    return failed < 0


_BATCH_TESTS = 2_000_000
"""At most this many (pair, layer) clearances evaluated in one array by the batched placement."""


def _place_batched(rest, stage: _Stage, rows, L, off_line, search: _Search):
    """:func:`_place_known` without numba, with the same result: consecutive UAVs none of which is another's
    neighbour decide independently (each reads only the layers of neighbours placed before it, all placed before
    the run, and its ``off_line`` count, which only a neighbour changes), so each such run is placed in a few
    array operations."""
    ptr, nbr = rows.csr
    n = len(L)
    pos = np.full(n, -1, dtype=np.int64)
    pos[rest] = np.arange(len(rest))
    # prev[p]: the latest position (in rest) of a neighbour of rest[p] that comes before it, else -1
    owner, nb = _gather(ptr, nbr, rest)
    earlier = (pos[nb] >= 0) & (pos[nb] < owner)
    prev = np.full(len(rest), -1, dtype=np.int64)
    np.maximum.at(prev, owner[earlier], pos[nb[earlier]])
    start = 0
    while start < len(rest):
        later = np.flatnonzero(prev[start:] >= start)
        end = start + int(later[0]) if len(later) else len(rest)
        if not _place_run(rest[start:end], stage, (ptr, nbr), L, off_line, search):
            return False
        start = end
    return True


def _place_run(members, stage: _Stage, csr, L, off_line, search: _Search):
    """One run of independent UAVs (:func:`_place_batched`)."""
    starts, goals, safe, dh, axis = stage.starts, stage.goals, stage.safe_distance_m, stage.layer_height_m, stage.axis
    cands, floor_m, low, dz = search.cands, search.floor_m, search.low_m, search.dz_m
    conflicts, shortcut = search.conflicts, search.shortcut
    ptr, nbr = csr
    m = len(members)
    take0 = np.zeros(m, bool)
    if conflicts[1] is not None:
        cptr, cnbr = conflicts
        short = (shortcut[members] < 2) & (off_line[members] == 0)
        co, cn = _gather(cptr, cnbr, members)
        placed_conflict = np.bincount(co[L[cn] != _UNSET], minlength=m) > 0
        take0 = short & ((shortcut[members] == 0) | ~placed_conflict)
    L[members[take0]] = 0
    todo = np.flatnonzero(~take0)
    if not len(todo):
        return True
    owner, nb = _gather(ptr, nbr, members[todo])
    keep = L[nb] != _UNSET
    owner, nb = owner[keep], nb[keep]
    has = np.bincount(owner, minlength=len(todo)) > 0
    L[members[todo[~has]]] = 0
    if not len(owner):
        return True
    ii = members[todo][owner]
    A, B = starts[ii] - starts[nb], goals[ii] - goals[nb]
    # the candidate layers each UAV may take (the floor), the first of them tried alone, as _first_clear does
    allowed = np.ones((len(todo), len(cands)), bool)
    if floor_m is not None:
        allowed = low[members[todo]][:, None] + cands[None, :] * dz >= floor_m - _TOL
    first = np.argmax(allowed, axis=1)
    if not allowed.any(axis=1)[has].all():
        return False
    lift = _lift(cands[first[owner]] - L[nb], dh, axis)
    ok_pair = offset_clearance(A, B, lift) >= safe - _TOL
    bad = np.bincount(owner[~ok_pair], minlength=len(todo)) > 0
    chosen = np.where(has & ~bad, cands[first], _UNSET)
    retry = np.flatnonzero(has & bad)
    if len(retry):
        sel = np.flatnonzero(np.isin(owner, retry))
        clear = np.ones((len(todo), len(cands)), bool)  # (UAV, candidate): clear of every placed neighbour
        step = max(1, _BATCH_TESTS // len(cands))
        for k in range(0, len(sel), step):
            q = sel[k : k + step]
            ok = layer_table(A[q], B[q], L[nb[q]], cands, dh, safe, axis)
            runs, at = np.unique(owner[q], return_index=True)  # the pairs come sorted by their UAV
            clear[runs] &= np.logical_and.reduceat(ok, at, axis=0)
        clear &= allowed
        clear[np.arange(len(todo)), first] = False  # already tried alone
        got = clear[retry].any(axis=1)
        if not got.all():
            return False
        chosen[retry] = cands[np.argmax(clear[retry], axis=1)]
    L[members[todo[has]]] = chosen[has]
    off = members[todo[has]][chosen[has] != 0]
    if len(off):
        _, rows_off = _gather(ptr, nbr, off)
        np.add.at(off_line, rows_off, 1)
    return True


def _first_clear(A, B, Lnb, cands, dh, safe, axis=None):
    """The first layer of ``cands`` at which a UAV with relative starts A and slots B (P, 3) to placed UAVs at
    layers ``Lnb`` is clear of all of them (None if none): the first tried alone, the rest in one array."""
    for chunk in (cands[:1], cands[1:]):
        if not len(chunk):
            continue
        ok = layer_table(A, B, Lnb, chunk, dh, safe, axis).all(axis=0)
        if ok.any():
            return int(chunk[int(np.argmax(ok))])
    return None


def _valid_layers(L, starts, goals, pairs, safe, dh, band=None, axis=None):
    if len(pairs) == 0:
        return True
    i, j = pairs[:, 0], pairs[:, 1]
    ij = _pairs(i, j, starts[i] - starts[j], goals[i] - goals[j], _windowed(band, starts, goals))
    return bool(_clear(ij, L[i], L[j], dh, axis).min() >= safe - _TOL)


def _clear(pairs: _Pairs, Li, Lj, dh, axis=None):
    """The exact layered clearance of ``pairs`` at layers ``Li``, ``Lj``; with a band (clocks apart,
    :mod:`.clearance`) also the windowed bound."""
    out = layer_clearance(pairs.rel_start_m, pairs.rel_slot_m, np.asarray(Li) - np.asarray(Lj), dh, axis)
    if pairs.tracks is None:
        return out
    return np.minimum(out, windowed_layer_clearance(pairs.tracks, Li, Lj, dh, pairs.band, axis=axis))


def layers(
    starts: np.ndarray,
    goals: np.ndarray,
    limits: Limits,
    window_s: float = 0.0,
    broad: BroadPhases | None = None,
    apart=None,
) -> StageMotion:
    """One stage with the fewest altitude layers we can find, exact in 4D (module docstring). With ``window_s``
    J > 0 (clocks up to J apart) the layering first tries to keep every pair clear for every such timing
    (:mod:`.clearance`); where no layering does, it keeps the exact test and leaves the margin to the time law.
    ``broad``: where to keep the stage's broad phases for the methods tried after it (:class:`.base.BroadPhases`;
    the plan is the same without). ``apart`` (Q, 2): pairs to keep apart *in space* -- clear whatever either
    UAV's clock or speed profile does (:func:`_keep_apart`): the pairs a firmware's own timing left unsafe."""
    axis = plane_axis(starts, goals, limits.safe_distance_m)
    found, why = [], None
    for ax in (axis, None) if axis is not None else (None,):  # formations in one vertical plane: its normal first
        try:
            found.append(_banded(starts, goals, limits, window_s, ax, broad, apart))
        except UnsafePlanError as exc:
            why = exc
            continue
        if len(starts) > MAX_ORDERINGS_N:
            break
    if not found:
        raise why
    # the lowest top layer wins, then the fewest lifted UAVs, then the shorter stage
    return min(found, key=lambda m: (int(np.abs(m.rising).max()), int((m.rising != 0).sum()), m.duration_s))


def _banded(starts, goals, limits, window_s, axis, broad=None, apart=None):
    if window_s > 0:
        try:
            return _layers(starts, goals, limits, transit_band(starts, goals, limits, window_s), axis, apart=apart)
        except UnsafePlanError:
            pass
    return _layers(starts, goals, limits, None, axis, broad, apart)


def _layers(starts, goals, limits, band, axis=None, broad=None, apart=None):
    n = len(starts)
    safe, dh = limits.safe_distance_m, limits.layer_height_m
    # straight lines first: a 3D broad phase is far sparser than the horizontal one layering needs
    if band is not None:
        close, _ = segment_pairs_within(starts, goals, safe)
    elif broad is not None:
        close = broad.pairs(3, safe)
    else:
        close, _ = moving_pairs_within(starts, goals, safe)
    conflicting = _straight_conflict_mask(starts, goals, close, safe, band)
    apart = np.zeros((0, 2), dtype=np.int64) if apart is None else np.asarray(apart, dtype=np.int64).reshape(-1, 2)
    if not conflicting.any() and not len(apart):
        note = (
            f"layers: no conflict on straight lines ({len(close)} candidate pair(s) from the 3D broad "
            "phase); 0 UAV(s) lifted, top layer 0 (no conflicts)"
        )
        return layer_motion(starts, goals, np.zeros(n, dtype=np.int64), limits, note)
    stuck = _pair_without_layer(starts, goals, close[conflicting], safe, dh, axis)
    if stuck is not None:
        raise UnsafePlanError(
            f"layers: no layering within {MAX_LAYERS} layers{_along(axis)} keeps every pair {safe:g} m apart "
            f"(UAVs {stuck[0]} and {stuck[1]} conflict at every layer difference up to {2 * MAX_LAYERS}: "
            "no placement order tried)"
        )
    basis = _basis(axis)
    # some pair conflicts: every 3D conflict is among the horizontal neighbours, which are read only where a UAV
    # is not clear on its line (without a band); with a band, all at once from the spatial broad phase
    if band is None:
        kept = broad if basis is None else None  # the horizontal pairs, kept for waves
        known = None if kept is None else kept.known(2, safe + _TOL)  # found for this motion before: read it
        rows = _Rows(starts, goals, safe + _TOL, conflicts=close[conflicting], pairs=known, basis=basis, broad=kept)
        same = np.bincount(close[conflicting].ravel(), minlength=n).astype(np.int64)
    else:
        flat = (lambda p: p[:, :2]) if basis is None else (lambda p: p @ basis)
        pairs, _ = segment_pairs_within(flat(starts), flat(goals), safe + _TOL)
        rows = _Rows(starts, goals, safe + _TOL, pairs=pairs, basis=basis)
        same = _straight_conflicts(starts, goals, pairs, safe, band)
    move = np.linalg.norm(goals - starts, axis=1)
    orders = [
        ("most conflicts first", np.lexsort((-move, -same))),
        ("longest move first", np.argsort(-move, kind="stable")),
        # lowest first (start z + slot z): where slots or starts stand in columns, the lower UAV takes the lower
        # layer, so a column of a 3D formation is entered from below and left from above without inverting
        ("lowest first", np.lexsort((-move, -same, _height(starts, axis) + _height(goals, axis)))),
    ]
    stage = _Stage(starts, goals, safe, dh, axis)
    best = None
    if not conflicting.any():  # only pairs to keep apart: everyone on the straight line first
        best = (0, 0, "no conflicts", np.zeros(n, dtype=np.int64))
    for name, order in orders if best is None else ():
        L = _greedy_layers(order, stage, rows, band=band)
        if L is not None:
            cand = (int(L.max()), int((L > 0).sum()), name, L)
            best = cand if best is None or cand[:2] < best[:2] else best
        if best is not None and (best[0] <= 1 or n > MAX_ORDERINGS_N):  # one layer up cannot be beaten
            break
    if best is not None and best[0] >= 2 and n <= MAX_ORDERINGS_N and axis is None:
        Lp = paper_rising_numbers(starts, goals, safe)
        if _valid_layers(Lp, starts, goals, rows.all_pairs(), safe, dh, band):
            cand = (int(Lp.max()), int((Lp > 0).sum()), "the paper's layering (checked in 4D)", Lp)
            best = cand if cand[:2] < best[:2] else best
    for name, order in (orders[0], orders[2]) if best is None else ():  # 3D: also below the straight line
        L = _greedy_layers(order, stage, rows, floor_m=limits.min_altitude_m, band=band)
        if L is not None:
            best = (int(np.abs(L).max()), int((L != 0).sum()), name + ", layers below allowed", L)
            break
    if best is None:
        raise UnsafePlanError(
            f"layers: no layering within {MAX_LAYERS} layers{_along(axis)} keeps every pair {safe:g} m apart"
        )
    top, lifted, name, L = best
    kept = ""
    if len(apart):
        floor_m = limits.min_altitude_m if (L < 0).any() else None
        L, moved, clear = _keep_apart(L, stage, rows, band, apart, floor_m)
        top, lifted = int(np.abs(L).max()), int((L != 0).sum())
        kept = f"; {moved} UAV(s) moved so that {clear} of {len(apart)} pair(s) to keep apart are clear in space"
    note = (
        f"layers: {rows.described()}, "
        + ("" if band is None else "every pair kept clear for the clocks' spread, ")
        + f"{int(same.sum() // 2)} conflict(s) at one layer; {lifted} UAV(s) lifted, top layer {top} ({name})"
        + _along(axis)
        + kept
    )
    return layer_motion(starts, goals, L, limits, note, axis)


SPATIAL_BAND = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
"""Every pair of transit fractions (:func:`.clearance.band_clearance`'s band): a pair clear over it is clear in
space -- the climbs and descents at any height their lifts allow, the transits segment to segment -- so whatever
either UAV's clock or speed profile does inside each phase."""


def _keep_apart(L, stage: _Stage, rows: _Rows, band, apart, floor_m=None):
    """``(L, moved, clear)``: the layering ``L`` with the pairs ``apart`` (Q, 2) clear in space
    (:data:`SPATIAL_BAND`) where one move does it. For each such pair not yet clear, one of its two UAVs takes
    the layer nearest 0 at which it stays clear of every horizontal neighbour by the layering's own test (the
    synchronized one, or the clocks' band) and is clear in space of every UAV it is to be kept apart from, at
    their layers; on a tie the pair's second UAV moves. No other pair's test changes: only the moved UAV's pairs
    involve its layer, and each was tested. ``moved``: how many UAVs changed layer; ``clear``: how many pairs of
    ``apart`` are clear in space at the end. The layer stays where no candidate passes (the plan's check then
    says so).

    What a firmware flies inside a phase is its own profile (every UAV rest to rest at its limits, its own
    departure): two UAVs on crossing or following lines that the shared profile keeps apart can meet there, and
    no choice of departures within the phases may separate them (a follower on the same line, a cluster whose
    waits chain). Different layers separate them in space, as the paper's layering does."""
    starts, goals, safe, dh, axis = stage.starts, stage.goals, stage.safe_distance_m, stage.layer_height_m, stage.axis
    L = L.copy()
    wb, spatial = _windowed(band, starts, goals), _Windowed(SPATIAL_BAND, starts, goals)
    low, dz = _floor_reach(starts, goals, dh, axis)
    cands = [0] + [c for k in range(1, MAX_LAYERS + 1) for c in ((k,) if floor_m is None else (k, -k))]
    partners: dict[int, list] = {}
    for i, j in apart.tolist():
        partners.setdefault(i, []).append(j)
        partners.setdefault(j, []).append(i)

    def in_space(u, vs, Lu):
        vs = np.asarray(vs, dtype=np.int64)
        A, B = starts[u] - starts[vs], goals[u] - goals[vs]
        return _clear(_pairs(u, vs, A, B, spatial), Lu, L[vs], dh, axis) >= safe - _TOL

    def first_layer(u):
        """The candidate layer nearest 0 (not u's own) clear for u, or None."""
        nb = rows.row(u)
        nb = nb[nb != u]
        A, B = starts[u] - starts[nb], goals[u] - goals[nb]
        for c in cands:
            if c == L[u] or (floor_m is not None and low[u] + c * dz < floor_m - _TOL):
                continue
            if len(nb) and _clear(_pairs(u, nb, A, B, wb), c, L[nb], dh, axis).min() < safe - _TOL:
                continue
            if in_space(u, partners[u], c).all():
                return c
        return None

    moved = set()
    for i, j in apart.tolist():
        if in_space(i, [j], L[i]).all():
            continue
        options = [(abs(c), k, u, c) for k, u in enumerate((j, i)) if (c := first_layer(u)) is not None]
        if options:
            _, _, u, c = min(options)
            L[u] = c
            moved.add(u)
    clear = sum(bool(in_space(i, [j], L[i]).all()) for i, j in apart.tolist())
    return L, len(moved), clear


def _pair_without_layer(starts, goals, pairs, safe, dh, axis=None):
    """The first of ``pairs`` (P, 2), the stage's pairs in conflict on straight lines, that conflicts at every
    layer difference -2 ``MAX_LAYERS`` ... 2 ``MAX_LAYERS`` (the exact test, :func:`.base.layer_table`), or None.
    Every layering any placement order can give (layers 0 ... ``MAX_LAYERS``, or down to -``MAX_LAYERS`` where
    layers below are allowed) has its layer differences in that range, and every placement tests such a pair
    (it is among both UAVs' horizontal neighbours and in conflict), so where one exists :func:`_layers` fails
    whatever the order: it says so before any placement run (sound, not a heuristic; the clocks' band only
    lowers clearances). Such a pair is typically two UAVs of one column whose vertical order inverts. Only the
    pairs not clear at one layer up or down are tabled. On ``16000:131:3`` stage 2 (upright text -> cloud,
    inputs assigned directly) 14 of the 11,812 conflicting pairs are such pairs: ``layers`` fails in
    ~0.6 s CPU instead of 31.1 s (five placement runs; load ~3.5 on 2 cores); on ``16000:97:2`` stage 2 (cube
    -> cloud) there is none and the runs are made as before."""
    if not len(pairs):
        return None
    i, j = pairs[:, 0], pairs[:, 1]
    A, B = starts[i] - starts[j], goals[i] - goals[j]
    one = np.array([1, -1], dtype=np.int64)
    zero = np.zeros(len(pairs), dtype=np.int64)
    hard = np.flatnonzero(~layer_table(A, B, zero, one, dh, safe, axis).any(axis=1))
    diffs = np.arange(-2 * MAX_LAYERS, 2 * MAX_LAYERS + 1, dtype=np.int64)
    step = max(1, _BATCH_TESTS // len(diffs))
    for k in range(0, len(hard), step):
        q = hard[k : k + step]
        none = np.flatnonzero(~layer_table(A[q], B[q], zero[q], diffs, dh, safe, axis).any(axis=1))
        if len(none):
            return int(i[q[none[0]]]), int(j[q[none[0]]])
    return None


def _height(p, axis):
    """(N,) how far along the layers' axis each point stands (z for altitude layers)."""
    return p[:, 2] if axis is None else p @ axis


def _along(axis) -> str:
    if axis is None:
        return ""
    return f", layers stacked along ({axis[0]:.3g}, {axis[1]:.3g}, 0), the normal of the formations' vertical plane"


# ---------------------------------------------------------------- offsets in any direction

OFFSET_STEPS = (0.25, 0.5, 1.0, 1.5, 2.0)
"""Shift lengths tried by ``offsets``, in layer heights (a near miss needs only a small one)."""


def _offset_candidates(h: float) -> np.ndarray:
    """Zero, then ``OFFSET_STEPS`` x h along the 26 directions of a cube's neighbours; shortest first, upward
    first."""
    d = np.array(
        [(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)], dtype=float
    )
    d /= np.linalg.norm(d, axis=1)[:, None]
    c = np.concatenate([np.zeros((1, 3))] + [k * h * d for k in OFFSET_STEPS])
    return c[np.lexsort((np.abs(c[:, 0]) + np.abs(c[:, 1]), -c[:, 2], np.round(np.linalg.norm(c, axis=1), 9)))]


def offsets(starts: np.ndarray, goals: np.ndarray, limits: Limits, broad: BroadPhases | None = None) -> StageMotion:
    """Each UAV shifts by its own offset H (``OFFSET_STEPS`` layer heights along any of 26 directions), flies
    its shifted straight line synchronized with everyone, and shifts back onto its slot.

    With every shift taking the same time, the relative motion of a pair is the polyline A -> A + dH -> B + dH
    -> B (``offset_clearance``), exactly as for vertical layers, so the greedy placement is exact; candidates
    are the pairs whose synchronized closest approach is within d_safe + twice the largest shift. It serves
    dense 3D formations, where climbing would cross other UAVs' columns; no UAV goes below
    ``limits.min_altitude_m``. ``broad``: the stage's broad phases an earlier method computed
    (:class:`.base.BroadPhases`: the layers' 3D one, read again; the plan is the same without).
    """
    n = len(starts)
    safe, h = limits.safe_distance_m, limits.layer_height_m
    cands = _offset_candidates(h)
    reach = float(np.linalg.norm(cands, axis=1).max())
    low = np.minimum(starts[:, 2], goals[:, 2])
    allowed = low[:, None] + cands[None, :, 2] >= limits.min_altitude_m - _TOL  # (UAV, shift): above the floor
    move = np.linalg.norm(goals - starts, axis=1)
    fail = f"offsets: no shift of up to {2 * h:g} m keeps every pair {safe:g} m apart"
    H = np.zeros((n, 3))
    placed = np.zeros(n, bool)
    # the conflict core first: the UAVs in straight-line conflict come first in the placement order (most
    # conflicts first) and are placed among themselves only, so their greedy, on the pairs among them alone,
    # decides exactly as the whole fleet's does; where it fails, offsets fail, before the wide broad phase. Its
    # rows are read as it asks (16000:131:3 stage 2: offsets fail in 1.7 s CPU, not 10.3 s; a 3,000-UAV core that
    # succeeds, 16000:97:2 stage 2's first relay leg: ~1 s more, 9.1-9.3 -> 10.1-10.2 s, the same shifts)
    if broad is not None:
        close = broad.pairs(3, safe)
    else:
        close, _ = moving_pairs_within(starts, goals, safe) if n > 1 else (np.empty((0, 2), np.int64), None)
    # each UAV's straight-line conflicts: every pair in conflict is among these (closer than d_safe), so the
    # counts are those over the wide broad phase's pairs below, and the core's those among the core
    same = _straight_conflicts(starts, goals, close, safe)
    core = np.flatnonzero(same)
    if 0 < len(core) < n:
        # the core's rows read as its greedy asks (LazyRows: where it fails early, no broad phase over the core)
        rows = LazyRows(starts[core], goals[core], safe + 2 * reach)
        core_order = np.lexsort((-move[core], -same[core]))
        Hc, placed_c = np.zeros((len(core), 3)), np.zeros(len(core), bool)
        if not _offset_greedy(
            core_order, starts[core], goals[core], rows, _Shifts(cands, allowed[core], safe), Hc, placed_c
        ):
            raise UnsafePlanError(fail)
        H[core], placed[core] = Hc, True
    pairs, _ = moving_pairs_within(starts, goals, safe + 2 * reach) if n > 1 else (np.empty((0, 2), np.int64), None)
    order = np.lexsort((-move, -same))
    if not _offset_greedy(
        order[placed[order].sum() :],
        starts,
        goals,
        KnownRows(n, pairs),
        _Shifts(cands, allowed, safe),
        H,
        placed,
        same,
    ):
        raise UnsafePlanError(fail)
    tt = float(transit_time_s(starts, goals, limits).max()) if n else 0.0
    tc = (
        float(
            np.max(
                np.maximum(
                    np.linalg.norm(H[:, :2], axis=1) / limits.speed_mps, np.abs(H[:, 2]) / limits.climb_speed_mps
                )
            )
        )
        if n
        else 0.0
    )
    times = np.unique([0.0, tc, tc + tt, 2 * tc + tt])
    pos = np.stack([starts, starts + H, goals + H, goals], axis=1)
    if len(times) < 4:  # no shifts (tc = 0) or no move (tt = 0): drop the repeated instants
        keep = np.unique([0.0, tc, tc + tt, 2 * tc + tt], return_index=True)[1]
        pos = pos[:, keep]
    rising = np.rint(H[:, 2] / h).astype(np.int64)
    shifted = int((np.linalg.norm(H, axis=1) > 0).sum())
    note = (
        f"offsets: {len(pairs)} candidate pair(s), {int(same.sum() // 2)} conflict(s) unshifted; {shifted} UAV(s) "
        f"shifted by up to {float(np.linalg.norm(H, axis=1).max()):.2f} m"
    )
    return StageMotion(times, pos, rising, np.zeros(n), "offsets", (note,))


@dataclass(frozen=True)
class _Shifts:
    """The shifts :func:`_offset_greedy` may give: candidates (C, 3) in m, which each UAV may take (N, C) bool,
    and the safe distance they must keep, m."""

    cands_m: np.ndarray
    allowed: np.ndarray
    safe_distance_m: float


def _offset_greedy(order, starts, goals, rows, shifts: _Shifts, H, placed, same=None) -> bool:
    """Give each UAV of ``order`` the first shift of ``shifts.cands_m`` it may take (``shifts.allowed``) that is
    clear of every placed neighbour by ``shifts.safe_distance_m``; ``H`` and ``placed`` updated in place. False
    at the first UAV with none. ``rows``: each UAV's neighbours (``rows.row(i)``; ``rows.csr`` once all are
    known: :class:`.base.LazyRows`, :class:`.base.KnownRows`). ``same``: each UAV's straight-line conflicts; a
    UAV with none whose placed neighbours are all unshifted takes the zero shift (``cands_m[0]``) untested: that
    is what the test finds. Compiled where numba is installed (:func:`._greedy_kernels.place_offsets`, the rows
    read chunk by chunk of the order: :func:`.base.chunk_rows`), else :func:`_offset_greedy_numpy`; the same
    shifts either way."""
    cands, allowed, safe = shifts.cands_m, shifts.allowed, shifts.safe_distance_m
    free = np.zeros(len(starts), bool) if same is None or np.any(cands[0]) else (same == 0) & allowed[:, 0]
    if not have_numba():
        return _offset_greedy_numpy(order, starts, goals, rows.row, shifts, H, placed, free.tolist())
    from ._greedy_kernels import place_offsets

    order = np.asarray(order, dtype=np.int64)
    s64, g64 = np.ascontiguousarray(starts, dtype=float), np.ascontiguousarray(goals, dtype=float)
    c64, allowed = np.ascontiguousarray(cands, dtype=float), np.ascontiguousarray(allowed)
    at = 0
    while at < len(order):
        ptr, nbr, end = chunk_rows(rows, order, at)
        if place_offsets(order[at:end], (ptr, nbr), (c64, allowed, free), (H, placed), (s64, g64), safe - _TOL) >= 0:
            return False
        at = end
    return True


def _offset_greedy_numpy(order, starts, goals, row, shifts: _Shifts, H, placed, free) -> bool:
    """:func:`_offset_greedy` without numba: each UAV's first allowed shift tested alone, then all the others at
    once (``free``: the UAVs that may take the zero shift untested, a list)."""
    cands, allowed, safe = shifts.cands_m, shifts.allowed, shifts.safe_distance_m
    for i in order.tolist():
        nb = row(i)
        nb = nb[placed[nb]]
        if free[i] and not H[nb].any():
            H[i] = cands[0]
            placed[i] = True
            continue
        ok_c = np.flatnonzero(allowed[i])
        if not len(ok_c):
            return False
        if len(nb) == 0:
            H[i] = cands[ok_c[0]]
            placed[i] = True
            continue
        A, B = starts[i] - starts[nb], goals[i] - goals[nb]
        for chunk in (ok_c[:1], ok_c[1:]):
            if not len(chunk):
                continue
            dH = cands[chunk][:, None, :] - H[nb][None, :, :]
            clear = offset_clearance(np.broadcast_to(A, dH.shape), np.broadcast_to(B, dH.shape), dH).min(axis=1)
            ok = clear >= safe - _TOL
            if ok.any():
                H[i] = cands[chunk[int(np.argmax(ok))]]
                break
        else:
            return False
        placed[i] = True
    return True


# ---------------------------------------------------------------- time offsets


def _positions_at(starts, goals, depart, duration, t):
    """Positions at times t (P,) of UAVs departing at ``depart`` (P,) and arriving at ``duration``."""
    span = np.maximum(duration - depart, 1e-12)
    f = np.clip((t - depart) / span, 0.0, 1.0)
    return starts + f[:, None] * (goals - starts)


def stagger_clearance(si, gi, di, sj, gj, dj, duration):
    """Exact minimum distance of pairs (arrays (P, 3) and delays (P,)) when each departs at its delay and
    arrives at ``duration``."""
    a = np.minimum(di, dj)
    b = np.maximum(di, dj)
    pts = []
    for t in (a, b, np.full_like(a, duration)):
        pts.append((_positions_at(si, gi, di, duration, t), _positions_at(sj, gj, dj, duration, t)))
    d1, _ = closest_approach(pts[0][0], pts[1][0], pts[0][1], pts[1][1])
    d2, _ = closest_approach(pts[1][0], pts[2][0], pts[1][1], pts[2][1])
    return np.minimum(d1, d2)


def stagger(starts: np.ndarray, goals: np.ndarray, limits: Limits, max_pair_tests: int | None = None) -> StageMotion:
    """One stage with departure delays instead of altitude layers (module docstring). ``max_pair_tests`` bounds
    the search (pairs tested exactly, summed over all tries); beyond it the method gives up."""
    n = len(starts)
    tests = 0
    safe = limits.safe_distance_m
    tau = safe / limits.speed_mps
    tt = float(transit_time_s(starts, goals, limits).max()) if n else 0.0
    if max_pair_tests is not None and n > 1:
        # the pass that succeeds tests every candidate pair once at least (when its later UAV is placed), and
        # every pair in conflict on straight lines is a candidate: more such pairs than the bound, it must give up
        # -- known from the sparse synchronized broad phase, before the spatial one (16000:97:2 stage 2, 4,670
        # such pairs: stagger 2.2 -> 0.2 s CPU before the relay grid)
        close, _ = moving_pairs_within(starts, goals, safe)
        conflicts = int(_straight_conflict_mask(starts, goals, close, safe).sum())
        if conflicts > max_pair_tests:
            raise UnsafePlanError(
                f"stagger: gave up before its broad phase ({conflicts} pairs in conflict on straight lines, "
                f"each tested at least once, exceed {max_pair_tests} exact pair tests)"
            )
    pairs, _ = segment_pairs_within(starts, goals, safe + _TOL) if n > 1 else (np.empty((0, 2), np.int64), None)
    ptr, nbr = _csr(n, pairs)
    move = np.linalg.norm(goals - starts, axis=1)
    deg = np.diff(ptr)
    order = np.lexsort((-move, -deg))
    for K in range(MAX_DELAY_STEPS + 1):
        duration = tt + K * tau
        k_of = np.full(n, -1, dtype=np.int64)
        ok = True
        for i in order:
            nb = nbr[ptr[i] : ptr[i + 1]]
            nb = nb[k_of[nb] >= 0]
            if len(nb) == 0:
                k_of[i] = 0
                continue
            for k in range(K + 1):
                tests += len(nb) + 1
                if max_pair_tests is not None and tests > max_pair_tests:
                    raise UnsafePlanError(f"stagger: gave up after {max_pair_tests} exact pair tests")
                d = stagger_clearance(
                    np.broadcast_to(starts[i], (len(nb), 3)),
                    np.broadcast_to(goals[i], (len(nb), 3)),
                    np.full(len(nb), k * tau),
                    starts[nb],
                    goals[nb],
                    k_of[nb] * tau,
                    duration,
                )
                if d.min() >= safe - _TOL:
                    k_of[i] = k
                    break
            else:
                ok = False
                break
        if ok:
            break
    else:
        raise UnsafePlanError(
            f"stagger: no departure offsets within {MAX_DELAY_STEPS} x {tau:g} s keep every pair {safe:g} m apart"
        )
    delays = k_of * tau
    times = np.unique(np.concatenate([np.arange(K + 1) * tau, [duration]])) if duration > 0 else np.array([0.0])
    pos = np.stack([_positions_at(starts, goals, delays, duration, np.full(n, t)) for t in times], axis=1)
    note = (
        f"stagger: tau {tau:g} s (d_safe / speed), {len(pairs)} candidate pair(s) from the spatial broad phase, "
        f"{int((k_of > 0).sum())} UAV(s) delayed, longest delay {K} tau"
    )
    return StageMotion(times, pos, np.zeros(n, dtype=np.int64), delays, "stagger", (note,))


# ---------------------------------------------------------------- layers and offsets together


@dataclass(frozen=True)
class HybridMove:
    """UAV moves under layers and delays (arrays over pairs or UAVs): starts and goals (P, 3), layers (P,), and
    departure delays (P,) in seconds."""

    starts: np.ndarray
    goals: np.ndarray
    layer: np.ndarray
    delay_s: np.ndarray


def _hybrid_at(move: HybridMove, dh, vz, tc, tt_end, t):
    """Positions at times t (P,) under the layer schedule with a departure delay: climb L dh at vz (then hover)
    until tc; hover until tc + delay; fly the lifted line to arrive at tt_end; descend, mirrored, by
    tt_end + tc."""
    s, g, L, delay = move.starts, move.goals, move.layer, move.delay_s
    lift = L * dh
    z = np.where(
        t <= tc,
        np.minimum(lift, vz * t),
        np.where(t >= tt_end, np.minimum(lift, vz * np.maximum(0.0, tt_end + tc - t)), lift),
    )
    f = np.clip((t - tc - delay) / np.maximum(tt_end - tc - delay, 1e-12), 0.0, 1.0)
    p = s + f[:, None] * (g - s)
    p[:, 2] += z
    return p


def hybrid_clearance(a: HybridMove, b: HybridMove, dh, vz, tt, extra):
    """Exact minimum distance of pairs (``a`` and ``b``: their moves, layers L and delays d, arrays over pairs)
    when every transit ends ``tt + extra`` after the climb phase. Only the pair's own top layer sets the climb
    phase, which is exact because a longer climb phase only adds hovering."""
    Li, di, Lj, dj = a.layer, a.delay_s, b.layer, b.delay_s
    tc = np.maximum(Li, Lj) * dh / vz
    end = tc + tt + extra
    knots = np.stack(
        [
            np.zeros_like(tc),
            Li * dh / vz,
            Lj * dh / vz,
            tc,
            tc + di,
            tc + dj,
            end,
            end + tc - Li * dh / vz,
            end + tc - Lj * dh / vz,
            end + tc,
        ],
        axis=1,
    )
    knots.sort(axis=1)
    best = np.full(len(tc), np.inf)
    prev = None
    for q in range(knots.shape[1]):
        t = knots[:, q]
        cur = (_hybrid_at(a, dh, vz, tc, end, t), _hybrid_at(b, dh, vz, tc, end, t))
        if prev is not None:
            d, _ = closest_approach(prev[0], cur[0], prev[1], cur[1])
            best = np.minimum(best, d)
        prev = cur
    return best


def hybrid(starts: np.ndarray, goals: np.ndarray, limits: Limits, max_pair_tests: int | None = None) -> StageMotion:
    """Altitude layers and departure delays together: for K = 0, 1, 2, ... each UAV (most conflicts first)
    takes the lowest layer, then the smallest delay (of at most K tau), that is clear of every UAV placed.
    ``max_pair_tests`` bounds the search as in :func:`stagger`."""
    n = len(starts)
    tests = 0
    if max_pair_tests is not None and n > max_pair_tests:  # every UAV placed costs a test: the search gives up
        raise UnsafePlanError(f"layers + delays: gave up after {max_pair_tests} exact pair tests")
    safe, dh, vz = limits.safe_distance_m, limits.layer_height_m, limits.climb_speed_mps
    tau = safe / limits.speed_mps
    tt = float(transit_time_s(starts, goals, limits).max()) if n else 0.0
    flat_s, flat_g = starts.copy(), goals.copy()
    flat_s[:, 2] = 0.0
    flat_g[:, 2] = 0.0
    if max_pair_tests is not None and n > 1:
        # the pass that succeeds tests every UAV against every placed candidate at least once: n + (candidate
        # pairs) tests, and the candidates include every pair of starts (or of slots) within d_safe horizontally
        # (3D formations standing in columns have many): where those alone exceed the bound, give up before the
        # broad phase
        least = n + max(len(cKDTree(p[:, :2]).query_pairs(safe, output_type="ndarray")) for p in (starts, goals))
        if least > max_pair_tests:
            raise UnsafePlanError(f"layers + delays: gave up after {max_pair_tests} exact pair tests")
    pairs, _ = segment_pairs_within(flat_s, flat_g, safe + _TOL) if n > 1 else (np.empty((0, 2), np.int64), None)
    ptr, nbr = _csr(n, pairs)
    order = np.lexsort((-np.linalg.norm(goals - starts, axis=1), -np.diff(ptr)))
    max_layers = 8
    for K in range(MAX_DELAY_STEPS + 1):
        L = np.full(n, -1, dtype=np.int64)
        k_of = np.zeros(n, dtype=np.int64)
        for i in order:
            nb = nbr[ptr[i] : ptr[i + 1]]
            nb = nb[L[nb] >= 0]
            m = len(nb)
            placed = False
            for cand_l in range(max_layers + 1):
                for cand_k in range(K + 1):
                    tests += m + 1
                    if max_pair_tests is not None and tests > max_pair_tests:
                        raise UnsafePlanError(f"layers + delays: gave up after {max_pair_tests} exact pair tests")
                    if (
                        m == 0
                        or hybrid_clearance(
                            HybridMove(
                                np.broadcast_to(starts[i], (m, 3)),
                                np.broadcast_to(goals[i], (m, 3)),
                                np.full(m, cand_l),
                                np.full(m, cand_k * tau),
                            ),
                            HybridMove(starts[nb], goals[nb], L[nb], k_of[nb] * tau),
                            dh,
                            vz,
                            tt,
                            K * tau,
                        ).min()
                        >= safe - _TOL
                    ):
                        L[i], k_of[i], placed = cand_l, cand_k, True
                        break
                if placed:
                    break
            if not placed:
                break
        else:
            break
    else:
        raise UnsafePlanError(f"no combination of layers and delays keeps every pair {safe:g} m apart")
    top = int(L.max()) if n else 0
    tc = top * dh / vz
    delays = k_of * tau
    end = tc + tt + K * tau
    times = np.unique(
        np.concatenate([np.arange(top + 1) * dh / vz, tc + delays, [end], end + tc - np.arange(top + 1) * dh / vz])
    )
    everyone = HybridMove(starts, goals, L, delays)
    pos = np.stack([_hybrid_at(everyone, dh, vz, tc, end, np.full(n, t)) for t in times], axis=1)
    note = (
        f"layers + delays: {int((L > 0).sum())} UAV(s) lifted (top layer {top}), {int((k_of > 0).sum())} "
        f"delayed (longest {K} x {tau:g} s)"
    )
    return StageMotion(times, pos, L, delays, "layers+stagger", (note,))


SEARCH_PAIR_TESTS = 2_000
"""Bound on the exact pair tests of each fallback search (``stagger``, then ``hybrid``) in :func:`altitude`:
it keeps the default method within seconds (success or exit 1 within 20 s for N <= 200)."""


def altitude(starts: np.ndarray, goals: np.ndarray, limits: Limits, window_s: float = 0.0, apart=None) -> StageMotion:
    """The default: altitude layers; in a stage where no layering exists (3D formations whose vertical order
    must invert: i starts below j but ends above it; a level formation to tall columns), offsets, then the stage
    split into a vertical and a level leg (:func:`.relay.vertical_split`), then layers flown in waves
    (:mod:`.waves`: only the conflicting clusters ordered in time) -- for fleets of at most ``MAX_ORDERINGS_N``
    all three, the shortest stage wins; larger, the first that succeeds, in that order: offsets fly one transit
    with short shifts, the split two legs one after the other, waves a transit per wave, and offsets fail fast
    on their conflict core -- then time offsets,
    then through a flat relay grid (:mod:`.relay`: two layered sub-stages), then layers and delays together
    (each search bounded by ``SEARCH_PAIR_TESTS``), and last one UAV at a time (:mod:`.sequential`, which always
    succeeds on formations spaced at least d_safe apart, up to its bound). ``apart``: pairs the layers keep
    apart in space (:func:`layers`; the other methods do not read it)."""
    from .relay import relay, vertical_split
    from .sequential import sequential
    from .waves import waves

    broad = BroadPhases(starts, goals)  # what layers find, waves read again
    try:
        return layers(starts, goals, limits, window_s, broad, apart)
    except UnsafePlanError as exc:
        why = f"altitude layers impossible here ({exc})"
    tries = (
        ("offsets", lambda s, g, lim: offsets(s, g, lim, broad)),
        ("vertical split", lambda s, g, lim: vertical_split(s, g, lim, (layers,))),
        ("waves", lambda s, g, lim: waves(s, g, lim, broad)),
        ("stagger", lambda s, g, lim: stagger(s, g, lim, SEARCH_PAIR_TESTS)),
        ("relay", lambda s, g, lim: relay(s, g, lim, (layers, waves))),
        ("hybrid", lambda s, g, lim: hybrid(s, g, lim, SEARCH_PAIR_TESTS)),
        ("sequential", sequential),
    )
    compared = ("offsets", "vertical split", "waves")  # for small fleets: each tried, the shortest stage wins
    small = len(starts) <= MAX_ORDERINGS_N
    found = []  # (name, plan) kept while a later one of ``compared`` tries for a shorter stage
    for name, fn in tries:
        if found and name not in compared:
            break
        try:
            m = fn(starts, goals, limits)
        except UnsafePlanError as exc:
            why += f"; {name}: {exc}"
            continue
        found.append((name, m))
        if small and name != compared[-1]:
            continue
        break
    if not found:
        raise UnsafePlanError(why)
    if len(found) > 1:
        why += "; " + ", ".join(f"{name} {m.duration_s:.2f} s" for name, m in reversed(found))
    m = min((m for _, m in found), key=lambda m: m.duration_s)
    return replace(m, notes=m.notes + (why + f"; used {m.strategy}",))


def auto(starts: np.ndarray, goals: np.ndarray, limits: Limits, duration_s=None) -> StageMotion:
    """Per stage, altitude layers or time offsets, whichever gives the shorter stage, then fewer layers.

    ``duration_s(motion, limits)`` says how long a candidate flies; default: its idealised (constant-speed)
    duration. :func:`formation4d.plan.plan` passes the smooth time law's duration, so the choice is made on
    what the vehicles will fly (a layered stage stops twice more than an offset one)."""
    length = (lambda m: m.duration_s) if duration_s is None else (lambda m: float(duration_s(m, limits)))
    found = []
    for fn in (layers, stagger):
        try:
            found.append(fn(starts, goals, limits))
        except UnsafePlanError:
            continue
    if not found:  # as for altitude: layers in waves, a relay grid, and last one UAV at a time
        from .relay import relay
        from .sequential import sequential
        from .waves import waves

        m = None
        for fn in (waves, lambda s, g, lim: relay(s, g, lim, (layers, waves))):
            try:
                m = fn(starts, goals, limits)
                break
            except UnsafePlanError:
                continue
        if m is None:
            m = sequential(starts, goals, limits)
        return replace(
            m,
            notes=m.notes
            + (f"auto: neither altitude layers nor time offsets keep every pair apart; used {m.strategy}",),
        )
    best = min(found, key=lambda m: (round(length(m), 9), m.layers_used))
    other = [m for m in found if m is not best]
    kind = "" if duration_s is None else " flown"
    why = f"auto: chose {best.strategy} ({length(best):.2f} s{kind}, {best.layers_used} layer(s))" + (
        f" over {other[0].strategy} ({length(other[0]):.2f} s{kind}, {other[0].layers_used} layer(s))" if other else ""
    )
    return replace(best, notes=best.notes + (why,))


STRATEGIES = {"altitude": altitude, "stagger": stagger, "offsets": offsets, "auto": auto}
"""Strategies of the ``layers`` method, by name."""
