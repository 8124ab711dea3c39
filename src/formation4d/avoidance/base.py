"""What an avoidance method returns, the plainest method (synchronized straight lines), and the pieces the layer
schedule shares with the layers flown in waves (the exact polyline pair test, the three-phase motion)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..assignment.scan import have_numba
from ..geometry import closest_approach, moving_pairs_within, point_segment_distance
from ..settings import Limits

__all__ = [
    "StageMotion",
    "straight",
    "transit_time_s",
    "offset_clearance",
    "lift_rate_mps",
    "layer_motion",
    "layer_table",
    "MAX_LAYERS",
    "LazyRows",
    "BroadPhases",
    "rows_enough",
    "chunk_rows",
    "CHUNK_ROWS",
    "KnownRows",
    "compiled_row",
]

MAX_LAYERS = 64
"""Give up (no safe plan) rather than stack more layers than this in one stage."""


@dataclass(frozen=True)
class StageMotion:
    """One stage's motion on a shared time grid starting at 0."""

    times_s: np.ndarray
    """(K,) ascending, ``times_s[0] == 0``; the last is the stage instant (every UAV at its slot)."""
    positions_m: np.ndarray
    """(N, K, 3) every UAV's position at each instant; straight lines in between."""
    rising: np.ndarray
    """(N,) int: each UAV's rising number (altitude layer; 0 = flies at its own height)."""
    delays_s: np.ndarray
    """(N,) departure delay of each UAV (time offsets; zeros for pure altitude methods)."""
    strategy: str = "straight"
    """Which avoidance strategy produced it (``straight``, ``paper``, ``layers``, ``stagger``)."""
    notes: tuple[str, ...] = field(default=())
    """Facts worth reporting (ambiguities resolved, guarantees that hold)."""
    phase_breaks: tuple | None = None
    """Grid indices at which the smooth time law brings every UAV to rest (``None``: every grid instant, which
    keeps the idealised separation exactly). A method merges grid intervals into one phase only where one shared
    straight-line profile per phase leaves every pair's relative path unchanged (see
    :mod:`formation4d.timelaw.smooth`)."""

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    @property
    def layers_used(self) -> int:
        """Distinct altitude layers flown in this stage (the number of colours in the paper's figures)."""
        return int(len(np.unique(self.rising)))


def transit_time_s(starts: np.ndarray, goals: np.ndarray, limits: Limits) -> np.ndarray:
    """(N,) the shortest time for each straight move under both speed limits."""
    d = goals - starts
    return np.maximum(np.linalg.norm(d[:, :2], axis=1) / limits.speed_mps, np.abs(d[:, 2]) / limits.climb_speed_mps)


def straight(starts: np.ndarray, goals: np.ndarray, limits: Limits) -> StageMotion:
    """Every UAV flies its straight line; all start together and arrive together (the slowest sets the pace)."""
    n = len(starts)
    duration = float(transit_time_s(starts, goals, limits).max()) if n else 0.0
    t = np.array([0.0, duration]) if duration > 0 else np.array([0.0])
    pos = np.stack([starts, goals], axis=1) if duration > 0 else starts[:, None, :].copy()
    return StageMotion(t, pos, np.zeros(n, dtype=np.int64), np.zeros(n), "straight")


def offset_clearance(A, B, dH):
    """Exact minimum distance over a stage of pairs with relative start A, relative slot B and relative offset
    dH (each (..., 3), broadcast together): the distance from the origin to the polyline A -> A + dH -> B + dH
    -> B. Compiled (:func:`._table_kernels.polyline_clearance`, the same floats) where numba is installed."""
    if have_numba():
        from ._table_kernels import polyline_clearance

        A, B, dH = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (A, B, dH)))
        rows = [np.ascontiguousarray(v).reshape(-1, 3) for v in (A, B, dH)]
        return polyline_clearance(*rows).reshape(A.shape[:-1])
    origin = np.zeros_like(A)
    return np.minimum.reduce(
        [
            point_segment_distance(origin, A, A + dH),
            point_segment_distance(origin, A + dH, B + dH),
            point_segment_distance(origin, B + dH, B),
        ]
    )


def layer_table(A, B, Lnb, cands, dh, safe, axis=None):
    """(P, C) bool: whether a UAV with relative starts A and slots B (P, 3) to neighbours at layers ``Lnb`` (P,)
    is clear of neighbour p at candidate layer ``cands[c]`` -- entry for entry what the exact test
    (:func:`offset_clearance` of the lift >= safe - 1e-6 m) says, but evaluated only where two closed-form bounds cannot
    decide. Along the lift axis u the relative polyline is A -> A + h u -> B + h u -> B (h the lift):

    * the climb and the descent are segments along u: their distance to the origin is closed form (the
      transverse distance and how far the along-u interval misses 0), which decides every entry not within
      1e-7 m of the threshold (a UAV straight below a neighbour cannot climb past it: a half-line of layers);
    * the transit A + h u -> B + h u comes within ``safe`` only over the part of the move where its transverse
      motion does (an interval of the shared fraction, a quadratic's roots), and only for lifts h within
      ``safe`` of minus the along-u offset there: a window of a few layers per pair.

    Outside both, the exact test is skipped. On ``16000:97:2`` stage 3 (cloud -> landing grid, 704,575
    candidate pairs, 64 + 1 candidate layers each) the placement's retries spent 80 % of the greedy in the full
    (pair, candidate) exact test; with this table the stage's avoidance took 21.3 -> 6.8 s CPU, ``16000:97:12``
    stage 1 (ground -> cube, 35 layers) 12.0 -> 2.9 s (load 6-8 on 2 cores, the same layers; docs/scale.md)."""
    u = np.array([0.0, 0.0, 1.0]) if axis is None else np.asarray(axis, dtype=float)
    eff = safe - 1e-6
    if len(A) * len(cands) >= _COMPILED_TABLE_MIN and have_numba():
        from ._table_kernels import table_bounds

        f64 = np.ascontiguousarray
        out, test = table_bounds(
            f64(A, dtype=float), f64(B, dtype=float), f64(Lnb, dtype=float), f64(cands, dtype=float), dh, safe, u
        )
        return _exact_where(out, test, (A, B, Lnb, cands), (dh, u), eff)
    za, zb = A @ u, B @ u
    h = (cands[None, :] - Lnb[:, None]) * dh
    lo2, hi2 = (eff - 1e-7) ** 2, (eff + 1e-7) ** 2

    def along(z, across2):  # squared distance of the segment z u -> (z + h) u, shifted across, to the origin
        end = z[:, None] + h
        gap = np.maximum(np.maximum(np.minimum(z[:, None], end), -np.maximum(z[:, None], end)), 0.0)
        return across2[:, None] + gap * gap

    vert = np.minimum(
        along(za, np.maximum((A * A).sum(axis=1) - za * za, 0.0)),
        along(zb, np.maximum((B * B).sum(axis=1) - zb * zb, 0.0)),
    )
    bad = vert < lo2
    # the transit's transverse motion a(s) = Ap + s D: where |a(s)| < R (s in [s1, s2]), the along-u offset
    # z(s) ranges over [zmin, zmax], and the lift h matters only within (-zmax - R, -zmin + R)
    r = safe + 1e-6
    Ap, D = A - za[:, None] * u, (B - zb[:, None] * u) - (A - za[:, None] * u)
    a, b, q0 = (D * D).sum(axis=1), (Ap * D).sum(axis=1), (Ap * Ap).sum(axis=1)
    steep = a > 1e-6
    a_safe = np.where(steep, a, 1.0)
    s_mid = -b / a_safe  # the closest transverse approach's fraction
    s_min = np.where(steep, np.clip(s_mid, 0.0, 1.0), 0.0)
    near = (q0 + s_min * (2 * b + s_min * a) < r * r) | ~steep
    root = np.sqrt(np.maximum(b * b - a * (q0 - r * r), 0.0)) / a_safe
    s1 = np.where(steep, np.clip(s_mid - root - 1e-3, 0.0, 1.0), 0.0)
    s2 = np.where(steep, np.clip(s_mid + root + 1e-3, 0.0, 1.0), 1.0)
    z1, z2 = za + s1 * (zb - za), za + s2 * (zb - za)
    zmin, zmax = np.minimum(z1, z2), np.maximum(z1, z2)
    window = near[:, None] & (h > (-zmax - r - 1e-4)[:, None]) & (h < (-zmin + r + 1e-4)[:, None])
    test = ~bad & (window | (vert <= hi2))
    return _exact_where(~bad, test, (A, B, Lnb, cands), (dh, u), eff)


_COMPILED_TABLE_MIN = 1
"""From this many (pair, candidate) entries :func:`layer_table`'s bounds are the compiled pass
(:mod:`._table_kernels`, numba installed): every table. The compiled call costs a few us, numpy's dozen
temporaries ~0.3 ms however small the table, and the waves ask for a table of one candidate layer and a few
neighbours once a UAV (``16000:443:2`` stage 2: 6,589 tables, 2.3 -> 1.8 s CPU of wave placement from 4,096
entries to every table; the same tables, entry for entry)."""


def _exact_where(out, test, rel, lift, eff):
    """``out`` with its ``test`` entries set by the exact test (:func:`offset_clearance` >= ``eff``): ``rel`` the
    table's (A, B, Lnb, cands), ``lift`` the layer height in m and the unit axis (3,)."""
    A, B, Lnb, cands = rel
    dh, u = lift
    p, c = np.nonzero(test)
    if len(p):
        out[p, c] = offset_clearance(A[p], B[p], ((cands[c] - Lnb[p]) * dh)[:, None] * u) >= eff
    return out


def box_row(lo, hi, i: int, r: float) -> np.ndarray:
    """The UAVs j != i (increasing) whose box overlaps UAV i's, each expanded by ``r`` m, in at least one of the
    parts of the motion ``lo``, ``hi`` (W, N, D): the row test a greedy's row read alone starts with, compiled
    with numba (:func:`.._kinetic_kernels.box_row`: one pass over the fleet, the same comparisons) or numpy."""
    if have_numba():
        from .._kinetic_kernels import box_row as compiled

        return compiled(lo, hi, int(i), float(r))
    near = np.zeros(lo.shape[1], bool)
    for w in range(lo.shape[0]):
        lw, hw = lo[w], hi[w]
        near |= ((lw <= hw[i] + r) & (lw[i] <= hw + r)).all(axis=1)
    near[i] = False
    return np.flatnonzero(near)


def compiled_row(rows, i: int, r_box: float, radius: float) -> np.ndarray:
    """UAV i's row of ``rows`` (a :class:`LazyRows` or the layers' ``_Rows``: its ``lo``, ``hi``, ``a``, ``b``) read
    by one compiled call (:func:`.._kinetic_kernels.row_within`): the box test ``box_row(lo, hi, i, r_box)``, then
    the closest approach below ``radius`` -- the numpy row's comparisons and floats, so the same row (tested
    against it on every third row of seven 16,000-UAV relay stages and their legs, and on random motions). The
    parts' boxes are rearranged once per ``rows`` (:func:`.._kinetic_kernels.part_boxes`: each UAV's parts side
    by side, and its whole track's box, tested first).

    Why: a row read alone was 0.30-0.54 ms at 16,000 UAVs, about half of it the closest approach's numpy calls on
    the box test's 1,000-2,600 candidates (``16000:479:11`` stage 2, where a failing ``waves`` reads 1,440 rows
    one by one: rows of ~210 neighbours, the broad phase's switch never comes); now 0.09-0.27 ms (``16000:479:11``
    and ``443:2`` stage 2 and both their relay legs, one process, load ~3)."""
    from .._kinetic_kernels import part_boxes, row_within

    boxes = getattr(rows, "_part_boxes", None)
    if boxes is None:
        boxes = rows._part_boxes = part_boxes(rows.lo, rows.hi)
    return row_within(*boxes, rows.a, rows.b, int(i), float(r_box), float(radius))


_ROW_WINDOWS = 8
"""A row read alone box-tests the fleet over this many parts of the shared motion (as the layers' rows do)."""

_ROWS_PER_NEIGHBOUR = 10
"""Rows read one by one are given up for the whole broad phase once there are this many per neighbour of a row
read so far (on average); see :func:`rows_enough`."""


def chunk_rows(rows, order: np.ndarray, at: int):
    """``(ptr, nbr, end)``: the rows (``rows.row(i)``) of the UAVs ``order[at:end]`` as one CSR over their
    positions, what the compiled greedies (:mod:`._greedy_kernels`) read: all the rest of the order once every
    row is known (``rows.csr``), else the next :data:`CHUNK_ROWS`."""
    end = len(order) if rows.csr is not None else min(len(order), at + CHUNK_ROWS)
    got = [rows.row(i) for i in order[at:end].tolist()]
    ptr = np.zeros(end - at + 1, dtype=np.int64)
    np.cumsum([len(r) for r in got], out=ptr[1:])
    nbr = np.concatenate(got).astype(np.int64, copy=False) if got else np.zeros(0, dtype=np.int64)
    return ptr, nbr, end


CHUNK_ROWS = 32
"""While rows are read one by one (a box test over the fleet each), the compiled greedies read this many ahead of
their placement: where a greedy fails early (a cluster no layer or shift resolves) at most this many rows are read
past the failure, and the broad phase's switch (:func:`rows_enough`) comes as it did."""


class KnownRows:
    """Rows of a broad phase already run: ``pairs`` (P, 2) as a CSR over ``n`` UAVs (``row(i)``, ``csr``)."""

    def __init__(self, n: int, pairs: np.ndarray):
        self.csr = _csr(n, pairs)

    def row(self, i: int) -> np.ndarray:
        ptr, nbr = self.csr
        return nbr[ptr[i] : ptr[i + 1]]


def rows_enough(asked: int, read: int, lazy: int) -> bool:
    """Whether a greedy that has read ``asked`` rows one by one (``read`` neighbours in all) should read every row
    at once from the broad phase, given the cap ``lazy``: a ski-rental rule. A row read alone box-tests the whole
    fleet (N tests); the broad phase costs about twenty such tests per pair it finds, N x (mean row) / 2 pairs,
    estimated from the rows read: so once ``asked`` >= ``_ROWS_PER_NEIGHBOUR`` x (mean row), the rows read alone
    have cost about what the broad phase will (at most one broad phase's cost wasted where the greedy would
    have stopped early), never more rows than ``lazy``. Measured on ``16000:211:4`` stage 1 (ground -> cloud,
    inputs assigned directly): a row 1.6 ms CPU, the broad phase 1.55 s for 738,492 pairs (2.1 us a pair, 0.1 us
    a box test); 2,067 rows were read one by one (~3.3 s) before the switch. Which rows are read does not change
    the rows, so the placement is the same."""
    if asked >= lazy:
        return True
    return asked >= 64 and asked * asked >= _ROWS_PER_NEIGHBOUR * read


class LazyRows:
    """Every UAV's synchronized neighbours: the pairs (i < j) of points moving ``a -> b`` (any dimension; x, y
    for the horizontal motion) that ``moving_pairs_within(a, b, radius_m)`` finds, read when a greedy first asks
    for a UAV's row (a box test over the fleet in ``_ROW_WINDOWS`` parts of the motion, then the same closest approach
    and the same ``< radius_m`` as that broad phase's own last step), and all at once by that broad phase once
    ``n // 8 + 64`` rows were asked. Only the rows' sets are read (every test over a row is an ``all``, and a
    cluster is a sorted set), so the placement is the one the broad phase gave. Where the greedy fails early (a
    cluster no order resolves) the wide broad phase over the whole fleet is never run: on ``16000:131:3`` stage 2
    (upright text -> cloud, 16,207 UAVs) the greedy stops after 669 rows were read, and ``waves`` fails in 2.7 s
    CPU instead of 28.7 s (the broad phase alone ~29 s; ``16000:97:2`` stage 2, 1,231 rows: 10.4 -> 5.4 s; load
    ~3 on 2 cores). Where waves succeed at that size the rows read one by one before the switch cost ~1-2 s
    (``16000:131:12`` stage 2: 2.3 -> 4.3 s CPU, the same plan)."""

    def __init__(self, a, b, radius_m, known=None):
        self.a, self.b = np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float)
        self.n, self.radius_m = len(a), float(radius_m)
        f = np.linspace(0.0, 1.0, _ROW_WINDOWS + 1)[:, None, None]
        ends = self.a[None] + f * (self.b - self.a)[None]
        self.lo, self.hi = np.minimum(ends[:-1], ends[1:]), np.maximum(ends[:-1], ends[1:])
        self.lazy = self.n // 8 + 64
        self.asked: dict[int, np.ndarray] = {}
        self.read = 0  # neighbours in the rows read one by one
        self.csr = None
        self.n_pairs = 0
        if known is not None:  # that broad phase's pairs, already found (:class:`BroadPhases`): every row known
            self.csr, self.n_pairs = _csr(self.n, known), len(known)

    def row(self, i: int) -> np.ndarray:
        if self.csr is None and rows_enough(len(self.asked), self.read, self.lazy):
            pairs, _ = moving_pairs_within(self.a, self.b, self.radius_m)
            self.csr, self.n_pairs = _csr(self.n, pairs), len(pairs)
        if self.csr is not None:
            ptr, nbr = self.csr
            return nbr[ptr[i] : ptr[i + 1]]
        got = self.asked.get(i)
        if got is None and have_numba():  # the same row, compiled (:func:`compiled_row`)
            got = self.asked[i] = compiled_row(self, i, self.radius_m * (1 + 1e-9) + 1e-9, self.radius_m)
            self.read += len(got)
        elif got is None:
            r, lo, hi = self.radius_m * (1 + 1e-9) + 1e-9, self.lo, self.hi  # the boxes' round-off adds candidates
            j = box_row(lo, hi, i, r)
            first, second = np.minimum(j, i), np.maximum(j, i)  # as the broad phase orders a pair
            pad = np.zeros((len(j), self.a.shape[1]))
            dist, _ = closest_approach(self.a[first] - self.a[second], self.b[first] - self.b[second], pad, pad)
            got = self.asked[i] = j[dist < self.radius_m]
            self.read += len(got)
        return got

    def described(self) -> str:
        if self.csr is not None:
            return f"{self.n_pairs} candidate pair(s) from the horizontal broad phase"
        return f"horizontal neighbours of the {len(self.asked)} UAV(s) asked"


class BroadPhases:
    """One stage's synchronized broad phases (:func:`~formation4d.geometry.moving_pairs_within` over the first
    ``dims`` coordinates of its starts and slots, at a radius), each computed once and kept for the next method
    of the default chain that asks (:func:`.layers.altitude`): where layers fail, the waves read the same
    horizontal neighbours, and the layers had computed them all (``16000:149:12`` stage 2, cloud -> cube: 638,562
    pairs, 6.1 s CPU; the waves then read ~2,000 rows one by one, ~4.5 ms each, before failing). Rows read from
    the pairs a broad phase gave are the rows read one by one (:class:`LazyRows`), so a method's plan does not
    depend on what an earlier method computed."""

    def __init__(self, starts: np.ndarray, goals: np.ndarray):
        self.starts, self.goals = starts, goals
        self._found: dict[tuple[int, float], np.ndarray] = {}

    def pairs(self, dims: int, radius_m: float) -> np.ndarray:
        """(P, 2) the pairs (i < j) of the motion over the first ``dims`` coordinates closer than ``radius_m``."""
        key = (int(dims), float(radius_m))
        if key not in self._found:
            a = np.ascontiguousarray(self.starts[:, :dims], dtype=float)
            b = np.ascontiguousarray(self.goals[:, :dims], dtype=float)
            memo = _memo_key(a, b, radius_m)
            got = _RECENT.get(memo)
            if got is None:
                got = moving_pairs_within(a, b, radius_m)[0] if len(a) > 1 else np.empty((0, 2), np.int64)
                _remember(memo, got)
            self._found[key] = got
        return self._found[key]

    def known(self, dims: int, radius_m: float):
        """Those pairs if some method already asked for them, or an earlier stage's broad phase of the same motion
        found them (:data:`_RECENT`), else None."""
        key = (int(dims), float(radius_m))
        if key not in self._found:
            a = np.ascontiguousarray(self.starts[:, :dims], dtype=float)
            b = np.ascontiguousarray(self.goals[:, :dims], dtype=float)
            got = _RECENT.get(_memo_key(a, b, radius_m))
            if got is None:
                return None
            self._found[key] = got
        return self._found[key]


_RECENT: dict = {}
"""The last ``_RECENT_MAX`` broad phases :class:`BroadPhases` ran, by their motion's exact bytes and radius. A
stage planned again -- from the ground where the plan from the take-off height failed
(:func:`.ground.with_ground_legs`: a motion that differs from the first in z only), or whole with pairs to keep
apart (the mission profile's re-planning) -- finds its horizontal broad phase here, the same pairs (a pure
function of the same arrays), read again instead of recomputed (~0.4-1 s CPU a stage at 16,000 UAVs with its
rows)."""
_RECENT_MAX = 4


def _memo_key(a: np.ndarray, b: np.ndarray, radius_m: float):
    """A broad phase's identity: the motion's shape and exact bytes, and the radius."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    h.update(a.tobytes()), h.update(b.tobytes())
    return (a.shape, float(radius_m), h.hexdigest())


def _remember(key, pairs: np.ndarray) -> None:
    """Keep ``pairs`` (made read-only: every later reader shares the one array) as the latest broad phase."""
    pairs.setflags(write=False)
    _RECENT[key] = pairs
    while len(_RECENT) > _RECENT_MAX:
        del _RECENT[next(iter(_RECENT))]


def _csr(n, pairs):
    """``(ptr, nbr)``: the rows of the pairs (P, 2) over ``n`` UAVs, each row its pairs' other members: those where
    it is first, in pair order, then those where it is second (compiled with numba where the pairs are many:
    :func:`._greedy_kernels.csr_rows`, the same rows)."""
    if len(pairs) >= _COMPILED_CSR_MIN and have_numba():
        from ._greedy_kernels import csr_rows

        return csr_rows(int(n), np.ascontiguousarray(pairs, dtype=np.int64))
    both = np.concatenate([pairs, pairs[:, ::-1]]) if len(pairs) else np.empty((0, 2), np.int64)
    order = np.argsort(both[:, 0], kind="stable")
    both = both[order]
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.add.at(ptr, both[:, 0] + 1, 1)
    return np.cumsum(ptr), both[:, 1]


_COMPILED_CSR_MIN = 4096
"""From this many pairs :func:`_csr` is compiled (a counting sort instead of a stable argsort of 2 P entries)."""


def lift_rate_mps(axis, limits: Limits) -> float:
    """The speed of a lift along the unit vector ``axis`` (None: straight up) under both speed limits."""
    if axis is None:
        return limits.climb_speed_mps
    a = np.asarray(axis, dtype=float)
    return 1.0 / max(float(np.hypot(a[0], a[1])) / limits.speed_mps, abs(float(a[2])) / limits.climb_speed_mps)


def layer_motion(starts, goals, L, limits: Limits, note: str, axis=None) -> StageMotion:
    """The three-phase layer schedule (:mod:`.layers`); ``axis`` the unit vector the layers are stacked along
    (None: z, altitude layers; a horizontal one for formations in one vertical plane)."""
    dh, vz = limits.layer_height_m, lift_rate_mps(axis, limits)
    u = np.array([0.0, 0.0, 1.0]) if axis is None else np.asarray(axis, dtype=float)
    tt = float(transit_time_s(starts, goals, limits).max()) if len(starts) else 0.0
    top = int(np.abs(L).max()) if len(L) else 0
    tc = top * dh / vz
    climb_t = np.arange(top + 1) * dh / vz  # every instant some UAV finishes its climb
    times = np.unique(np.concatenate([climb_t, tc + tt + (tc - climb_t[::-1]), [tc, tc + tt]]))
    lift = L * dh
    sign, mag = np.sign(lift), np.abs(lift)
    pos = np.empty((len(starts), len(times), 3))
    for k, t in enumerate(times):
        if t <= tc:
            z_off, f = sign * np.minimum(mag, vz * t), 0.0
        elif t >= tc + tt:
            z_off, f = sign * np.minimum(mag, vz * max(0.0, 2 * tc + tt - t)), 1.0
        else:
            z_off, f = lift, (t - tc) / tt
        pos[:, k] = starts + f * (goals - starts)
        pos[:, k] += z_off[:, None] * u
    if len(times) == 1:
        pos[:, 0] = goals
    # climb, transit, descent: lifts along one axis keep each pair's relative path (A -> A + H) as one phase
    phases = tuple(np.unique(np.searchsorted(times, [0.0, tc, tc + tt, times[-1]])).tolist())
    return StageMotion(times, pos, L.astype(np.int64), np.zeros(len(starts)), "altitude", (note,), phases)
