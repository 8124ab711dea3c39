"""Timing envelopes: separation proven for every UAV anywhere between its latest and earliest progress.

A plan says where UAV i is at each instant: p_i(t). What flies is the same path on another clock: started by
radio a fraction of a second late, flown by a firmware whose profile along a leg is only known within bounds.
A :class:`TimingEnvelope` states that uncertainty: at real time t UAV i is at p_i(tau) for some plan instant tau
in its *window* [late_i(t), early_i(t)] (both nondecreasing in t). Start jitter J is the special case
[t - J, t] (:func:`start_jitter_envelope`; J changing where the fleet re-synchronises at ArduPilot's UTC gates:
:func:`staged_jitter_envelope`): every UAV starts up to J s after the plan's clock (a radio start can
be late, never early), so any two are at most J apart -- the same as "up to J/2 early or late" around a shifted
clock, and what ``formation4d simulate`` replays (offsets uniform in [0, J]). A pair is then safe iff
|p_i(t_i) - p_j(t_j)| >= d for every t and every t_i, t_j in their windows at t; for start jitter: for all t_i, t_j
with |t_i - t_j| <= J.

**The bound** (:func:`envelope_separation`). Every plan formation4d makes moves each UAV along straight legs,
forward (rest-to-rest profiles; the phases of :mod:`formation4d.timelaw.smooth`). So over a real-time interval
[a, b] UAV i is somewhere in p_i([late_i(a), early_i(b)]): the polyline through p_i at the window's ends and at
the corners of its path inside it -- a few segments, exactly the reachable set. The smallest segment-to-segment
distance between two such sets (:func:`formation4d.geometry.segment_distance`) is a lower bound of the pair's
distance over the interval: sound by construction. As the interval shrinks to an instant the sets become exactly
p_i([late_i(t), early_i(t)]) and the bound becomes the exact windowed distance at t (an attained value: an
upper bound of the minimum). Real time is cut into intervals of half the widest window; a cKDTree over the
sets' bounding boxes keeps only pairs whose boxes come within the safe distance; only where the bound fails (or
near the worst pair) are intervals halved, branch and bound, until the bound holds, or the attained value is
within ``tolerance_m`` of it, or the interval is ``min_width_s`` short (then the gap is at most the two UAVs'
speeds times that width).

Legs are read from the trajectory itself, not assumed: consecutive pieces whose motion keeps one direction form
a leg; every leg is checked to be flown forward along the line through its ends (its pieces' Bezier control
points, which contain each piece, are measured from that line: the largest distance is carried as a radius and
subtracted, about 1e-12 m for formation4d's plans). Round-off may make a leg step back a little (a piece split
by a Taylor shift, a leg moved by a rounding to end at its phase's end: fractions of a nanometre), so each piece's
backward travel is bounded (by the most negative derivative of its progress along the
line) and summed per leg; that much is carried in the radius too (the UAV is then within it of the polyline
through its window's ends). A trajectory that moves backwards along a leg by more than :data:`_BACK_TOL_M` raises
``ValueError``: the check refuses rather than guesses.

Every function here takes the trajectory as a shared :class:`~formation4d.trajectory.Trajectory` or as a
:class:`~formation4d.trajectory.RaggedTrajectory` (every UAV on its own breakpoints: a mission flight's legs and
envelope are per-UAV work, and the fleet's union of breakpoints multiplies it).

Written by hand: the interval bound on polynomial motion with windows is what this planner needs and no
library offers it; the distances and the broad phase come from :mod:`formation4d.geometry` (scipy's cKDTree).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import segment_distance
from ..trajectory import RaggedTrajectory, Trajectory, per_uav_segments, uav_rows

__all__ = [
    "TimingEnvelope",
    "start_jitter_envelope",
    "staged_jitter_envelope",
    "flight_envelope",
    "WindowConflict",
    "EnvelopeCheck",
    "envelope_separation",
    "Refinement",
    "reachable_polylines",
    "FAMILY_STEP_S",
    "leg_table",
    "shifted_pair_bounds",
    "ShiftedPairs",
]

FAMILY_STEP_S = 0.02
"""Real-time grid of a family of flights' envelope (:func:`flight_envelope`), as the planner and the export build
them (:mod:`formation4d.timelaw.departures`, :mod:`formation4d.missions.family`)."""

_DIR_TOL = 1e-12
"""Relative tolerance on direction changes between pieces (1 - cos of the angle); smaller changes share a leg
(and any deviation from the leg's line is carried as a radius, so the choice never affects soundness)."""
_BACK_TOL_M = 1e-6
"""A leg may move backwards along its line by at most this much in all (round-off, carried as a radius) and still
count as forward."""


@dataclass(frozen=True)
class TimingEnvelope:
    """Where along its own planned path each UAV may be: at real time t, UAV i is at p_i(tau) for some plan
    instant tau in [late_i(t), early_i(t)] (module docstring).

    Stored as offsets from the real clock, piecewise linear in t between ``times_s`` and constant outside, so
    that late_i(t) = t + interp(t, times_s, late_offset_s[i]) (likewise early). Both functions must be
    nondecreasing and late <= early."""

    times_s: np.ndarray
    """(M,) ascending real-time breakpoints of the offsets (M >= 1)."""
    late_offset_s: np.ndarray
    """(N, M) or (1, M) (one row for every UAV): late_i(t) - t at the breakpoints, seconds (<= 0 for a delay)."""
    early_offset_s: np.ndarray
    """(N, M) or (1, M): early_i(t) - t at the breakpoints, seconds."""
    label: str = ""
    """What the envelope stands for, in words (for statements)."""
    stated_s: float | None = None
    """The timing error the envelope stands for, seconds, as statements give it (None: :attr:`widest_s`; a
    family of flights states its start jitter, its windows also spanning the hovers)."""

    def __post_init__(self):
        t = np.atleast_1d(np.asarray(self.times_s, dtype=float))
        lo = np.atleast_2d(np.asarray(self.late_offset_s, dtype=float))
        hi = np.atleast_2d(np.asarray(self.early_offset_s, dtype=float))
        if t.ndim != 1 or not len(t) or not np.isfinite(t).all() or np.any(np.diff(t) <= 0):
            raise ValueError(f"envelope: expected ascending finite breakpoints, got {t!r}")
        if lo.shape[1] != len(t) or hi.shape != lo.shape or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise ValueError(f"envelope: expected (N, {len(t)}) finite offsets, got {lo.shape} and {hi.shape}")
        if np.any(hi < lo):
            raise ValueError("envelope: an early bound is before its late bound")
        for name, off in (("late", lo), ("early", hi)):
            if len(t) > 1 and np.any(np.diff(t[None, :] + off, axis=1) < -1e-12):
                raise ValueError(f"envelope: the {name} bound runs backwards in time")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "late_offset_s", lo)
        object.__setattr__(self, "early_offset_s", hi)

    @property
    def widest_s(self) -> float:
        """The widest window any UAV has at any instant, seconds."""
        return float((self.early_offset_s - self.late_offset_s).max())

    def _at(self, off, uav, t):
        t = np.asarray(t, dtype=float)
        if len(self.times_s) == 1:
            return t + off[np.minimum(uav, len(off) - 1), 0] if len(off) > 1 else t + off[0, 0]
        if len(off) == 1:
            return t + np.interp(t, self.times_s, off[0])
        # per UAV its row, linearly between the breakpoints and held outside them (np.interp, vectorised over rows)
        ts = self.times_s
        k = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2)
        f = np.clip((t - ts[k]) / (ts[k + 1] - ts[k]), 0.0, 1.0)
        y0, y1 = off[uav, k], off[uav, k + 1]
        return t + (y0 + f * (y1 - y0))

    def late(self, uav, t_s) -> np.ndarray:
        """late_uav(t) for arrays ``uav`` (int) and ``t_s`` of one shape."""
        return self._at(self.late_offset_s, np.asarray(uav), t_s)

    def early(self, uav, t_s) -> np.ndarray:
        """early_uav(t) for arrays ``uav`` (int) and ``t_s`` of one shape."""
        return self._at(self.early_offset_s, np.asarray(uav), t_s)

    def real_span(self, t0_s: float, t1_s: float) -> tuple[float, float]:
        """Real instants outside of which every window lies wholly before ``t0_s`` or wholly after ``t1_s``
        (plan instants): there every UAV holds its first (last) position."""
        return (
            float(t0_s - max(self.early_offset_s.max(), 0.0) - 1e-9),
            float(t1_s - min(self.late_offset_s.min(), 0.0) + 1e-9),
        )


def start_jitter_envelope(start_jitter_s: float) -> TimingEnvelope:
    """Every UAV started up to ``start_jitter_s`` J late against the plan's clock: window [t - J, t]."""
    J = float(start_jitter_s)
    if not (math.isfinite(J) and J >= 0):
        raise ValueError(f"start jitter must be a finite number >= 0, got {start_jitter_s!r}")
    return TimingEnvelope(
        np.zeros(1),
        np.array([[-J]]),
        np.zeros((1, 1)),
        f"every UAV started up to {J:g} s late, any two up to {J:g} s apart",
    )


def staged_jitter_envelope(jitters_s, resyncs_s=(), label: str = "") -> TimingEnvelope:
    """Start jitter that changes where the fleet re-synchronises (ArduPilot's UTC gates): before the first
    re-synchronisation every UAV is up to ``jitters_s[0]`` late, after the k-th up to ``jitters_s[k]``.

    ``resyncs_s`` are K ``(from_s, to_s)`` real-time intervals (ascending, ``len(jitters_s) == K + 1``) in which
    every UAV holds one position on the plan (a hover at a formation, ``to_s`` the gate that ends it) and the
    clocks are set again at ``to_s``. Across one, the window's late end moves linearly from ``t - J_prev`` at
    ``from_s + J_prev`` (the latest UAV has arrived: from there every window lies in the hover) to ``t - J_next``
    at ``to_s``; sound because every plan instant it leaves out is in the hover, where the position is the one the
    window keeps. The late end must stay nondecreasing (a hover at least ``J_next`` long, and ``J_prev`` short
    enough to arrive before the gate), else ``ValueError``. The early end is the plan's clock (no UAV is early).
    With every J equal (or no re-synchronisation) it is :func:`start_jitter_envelope`."""
    js = [float(j) for j in np.atleast_1d(np.asarray(jitters_s, dtype=float))]
    spans = [(float(a), float(b)) for a, b in resyncs_s]
    if len(js) != len(spans) + 1 or not all(math.isfinite(j) and j >= 0 for j in js):
        raise ValueError(f"staged jitter: expected {len(spans) + 1} jitters >= 0, got {list(js)}")
    text = label or f"every UAV up to {max(js):g} s late"
    if len(set(js)) == 1:
        return replace(start_jitter_envelope(js[0]), label=text)
    times, late = [], []
    for k, (a, b) in enumerate(spans):
        if js[k] == js[k + 1]:
            continue
        t_in = a + js[k]
        if not (t_in < b and b - a >= js[k + 1]) or (times and t_in <= times[-1]):
            raise ValueError(
                f"staged jitter: re-synchronisation {k + 1} ({a:g} s to {b:g} s) is too short for the clocks' "
                f"spread {js[k]:g} s -> {js[k + 1]:g} s"
            )
        times += [t_in, b]
        late += [-js[k], -js[k + 1]]
    return TimingEnvelope(np.array(times), np.array([late]), np.zeros((1, len(times))), text)


def _progress(row: Trajectory, times_s: np.ndarray):
    """(M,) distance flown along its own path by a one-UAV ``row`` at each of ``times_s`` (ascending, holding
    every breakpoint and corner of ``row`` between the first and the last: chords between samples then add up to
    the path exactly, each leg being straight and flown forward), and the (M, 3) positions."""
    pos = row.positions_at(times_s)[0]
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(step)]), pos


def flight_envelope(
    traj,
    flights,
    start_jitter_s: float = 0.0,
    dt_s: float = 0.05,
    tol_m: float = 1e-6,
    label: str = "",
    span_s: tuple | None = None,
) -> TimingEnvelope:
    """The timing envelope that holds every flight of ``flights`` (each a :class:`Trajectory` or
    :class:`RaggedTrajectory` of the same fleet on the real clock, flying the *same paths* as the plan ``traj``
    on other timings: another firmware model, with or without its jerk limit, accepting waypoints early) and
    every start of it up to ``start_jitter_s`` late.

    Per UAV, each flight's progress along the path (distance flown) is mapped to the plan instants at which the
    plan is there; on a real-time grid of ``dt_s`` the window at t_k is bounded by the flights at the grid
    instants on either side (t_(k-1) - J for the late bound, t_(k+1) for the early one), rounded outwards to
    the plan's samples: a sound envelope, since every bound is nondecreasing. Raises ``ValueError`` when a
    flight leaves the plan's path by more than ``tol_m`` (scaled by the path's length). ``span_s`` ``(t0_s, t1_s)``
    (real time): the grid only covers that span, and the envelope holds only there (outside it, its offsets are
    held from the span's ends): a fine grid over the part of a long show one check looks at. Each UAV is sampled
    on its own breakpoints and corners (and the grid), not the fleet's."""
    J = float(start_jitter_s)
    flights = list(flights)
    if not flights:
        raise ValueError("flight_envelope: no flights given")
    n = traj.n_uavs
    for f in flights:
        if f.n_uavs != n:
            raise ValueError(f"flight_envelope: a flight of {f.n_uavs} UAVs for a plan of {n}")
    T0, T1 = traj.start_s, traj.end_s
    legs = _legs(traj)
    plan_grid = np.arange(T0, T1, dt_s)
    spans = [(f.start_s, f.end_s) for f in flights]
    t_end = max(b for _a, b in spans) + J + 2 * dt_s
    t_begin = min(0.0, *(a for a, _b in spans))
    first, k0 = t_begin - dt_s, 0  # the grid: first + k dt_s
    if span_s is not None:  # the whole show's grid instants over the span (one before it): the same windows there
        t_begin, t_end = max(t_begin, float(span_s[0])), min(t_end, float(span_s[1]))
        k0 = max(0, math.floor((t_begin - first) / dt_s) - 1)
    t_grid = first + np.arange(k0, max(k0 + 1, math.ceil((max(t_end, t_begin) + dt_s - first) / dt_s))) * dt_s
    on_grid = np.concatenate([t_grid, t_grid - J])
    M = len(t_grid)
    late = np.full((n, M), np.inf)
    early = np.full((n, M), -np.inf)
    flight_rows = [(uav_rows(f), _legs(f)) for f in flights]
    for i, row in enumerate(uav_rows(traj)):
        own = legs.corners_s[legs.ptr[i] : legs.ptr[i + 1]]
        grid_plan = np.unique(np.concatenate([row.times_s, own, plan_grid]))
        sp, pos_plan = _progress(row, grid_plan)
        length = max(float(sp[-1]), 1.0)
        for rows, f_legs in flight_rows:
            f_row = rows[i]
            inner = np.concatenate([f_row.times_s, f_legs.corners_s[f_legs.ptr[i] : f_legs.ptr[i + 1]]])
            samples = np.unique(np.concatenate([on_grid, inner]))
            at, at_j = np.searchsorted(samples, t_grid), np.searchsorted(samples, t_grid - J)
            sig, pos = _progress(f_row, samples)
            # the flight is on the plan's path: where the plan is after the same distance
            back = np.array([np.interp(sig, sp, pos_plan[:, a]) for a in range(3)]).T
            miss = np.linalg.norm(back - pos, axis=1)
            off = float(miss.max())
            if off > tol_m * length:
                k = int(np.argmax(miss))
                raise ValueError(
                    f"flight_envelope: UAV {i + 1} leaves the planned path by {off:.3g} m at t = {samples[k]:.3f} s"
                )
            s_lo = sig[at_j] - tol_m * length  # progress at t - J (started late), rounded down
            s_hi = sig[at] + tol_m * length
            k_lo = np.clip(np.searchsorted(sp, s_lo, side="left") - 1, 0, len(sp) - 1)
            k_hi = np.clip(np.searchsorted(sp, s_hi, side="right"), 0, len(sp) - 1)
            tau_lo = np.where(s_lo <= sp[0], -np.inf, grid_plan[k_lo])  # still at the start: any instant before
            tau_hi = np.where(s_hi >= sp[-1], np.inf, grid_plan[k_hi])  # already at the end: any instant after
            late[i] = np.minimum(late[i], tau_lo)
            early[i] = np.maximum(early[i], tau_hi)
    # bounds at t_k from the neighbouring grid instants (sound between them), finite where the plan holds
    late = np.clip(late, T0 - 1.0, T1 + 1.0)
    early = np.clip(early, T0 - 1.0, T1 + 1.0)
    lo = np.concatenate([late[:, :1], late[:, :-1]], axis=1)
    hi = np.concatenate([early[:, 1:], early[:, -1:]], axis=1)
    lo = np.minimum.accumulate(lo[:, ::-1], axis=1)[:, ::-1]  # nondecreasing (already, up to rounding)
    hi = np.maximum.accumulate(hi, axis=1)
    lo_off, hi_off = lo - t_grid[None], hi - t_grid[None]  # held outside the grid: every UAV there is at rest
    return TimingEnvelope(
        t_grid,
        lo_off,
        np.maximum(hi_off, lo_off),
        label or f"{len(flights)} flight model(s), each started up to {J:g} s late",
    )


@dataclass(frozen=True)
class WindowConflict:
    """A pair whose envelope bound fails somewhere in [t_from_s, t_to_s] (real time)."""

    pair: tuple[int, int]
    """The two UAVs, 1-based."""
    t_from_s: float
    t_to_s: float
    worst_m: float
    """The lower bound there (minus twice the position error)."""
    proven: bool
    """True when an attained distance below the safe distance was found (not only a failing bound)."""


@dataclass(frozen=True)
class EnvelopeCheck:
    """Whether every pair keeps ``safe_distance_m`` for every timing in the envelope (and every position error up
    to ``position_error_m`` per UAV), by the interval bound of :func:`envelope_separation`. Field names follow
    :class:`formation4d.verify.MarginCheck`, so the report can hold either."""

    safe_distance_m: float
    position_error_m: float
    start_jitter_s: float
    """The widest window (for start jitter: J)."""
    worst_m: float
    """A lower bound of the smallest distance any two UAVs can come to in the envelope (inf: no pair's sets came
    within ``query_m``)."""
    attained_m: float
    """A distance two UAVs really reach for some timing in the envelope (>= ``worst_m``); the true minimum is in
    between."""
    pair: tuple[int, int]
    t_s: float
    """Real instant (the middle of the interval) where the worst bound was found."""
    ok: bool
    conflicts: tuple = ()
    """:class:`WindowConflict` per failing pair, worst first."""
    label: str = ""
    query_m: float = math.inf
    """Pairs whose sets stay this far apart are not examined (``worst_m`` is then inf)."""
    holding: tuple = (math.inf, (-1, -1), math.nan)
    """``(bound_m, pair, t_s)``: the worst bound among the intervals that hold (the pair 1-based, the interval's
    middle), for a check whose failing pairs are then proven on a finer envelope
    (:func:`formation4d.missions.family.certify_family`)."""

    @property
    def gap_m(self) -> float:
        """How far the bound may be below the true minimum: ``attained_m - worst_m``."""
        return self.attained_m - self.worst_m

    def statement(self) -> str:
        """One line: what the plan holds under the envelope, with the worst pair."""
        what = f"position errors up to {self.position_error_m:g} m and timing errors up to {self.start_jitter_s:g} s"
        why = f"{self.label}; " if self.label else ""
        if not math.isfinite(self.worst_m):
            return (
                f"holds {self.safe_distance_m:g} m for {what} ({why}no two UAVs can come within {self.query_m:.3f} m)"
            )
        where = f"UAV {self.pair[0]} and UAV {self.pair[1]} at t = {self.t_s:.3f} s"
        if self.ok:
            return (
                f"holds {self.safe_distance_m:g} m for {what} ({why}worst case {self.worst_m:.3f} m, {where}; "
                f"windowed bound, within {self.gap_m:.3f} m of an attained timing)"
            )
        return (
            f"does NOT hold {self.safe_distance_m:g} m for {what} ({why}{where} could come within "
            f"{self.worst_m:.3f} m; {len(self.conflicts)} pair(s) fail)"
        )


# ---------------------------------------------------------------- legs of a trajectory


@dataclass(frozen=True)
class _Legs:
    ptr: np.ndarray
    """(N + 1,) CSR pointers into ``corners_s``."""
    corners_s: np.ndarray
    """Per UAV, ascending instants at which its path turns (the ends of its legs inside the trajectory)."""
    radius_m: np.ndarray
    """(N,) how far any of the UAV's positions may be from the straight legs through its corners (round-off)."""


_LEG_ROWS_ELEMENTS = 1 << 19
"""How many (UAV, piece) cells :func:`_legs` works on at once. Its arrays hold some 60 floats per cell: for a
300-UAV show's firmware-timed flights (43,463 shared pieces, 13 million cells) several GB at once, in a block of
half a million cells about 250 MB at most."""


_OWN_PIECES_ABOVE = 256
"""A shared trajectory of more pieces than this has its legs found UAV by UAV on each one's own pieces
(:func:`~formation4d.trajectory.per_uav_segments`): a 300-UAV mission plan's 2,086 shared pieces are some 12 per
UAV (0.35 s instead of 0.92 s); with few pieces the blocked pass over all UAVs at once is cheaper."""


def _legs(traj) -> _Legs:
    """Every UAV's legs: maximal runs of pieces moving in one direction, checked to be flown forward. Computed
    for blocks of UAVs (rows are independent), so the temporaries stay bounded when the pieces are many; a
    :class:`~formation4d.trajectory.RaggedTrajectory` UAV by UAV, each on its own pieces."""
    n = traj.n_uavs
    corners, radius = [], []
    if isinstance(traj, Trajectory) and traj.n_pieces > _OWN_PIECES_ABOVE:
        traj = RaggedTrajectory.of_segments(per_uav_segments(traj))
    if isinstance(traj, RaggedTrajectory):
        for i, row in enumerate(traj.rows):
            c, r = _leg_rows(row, 0, 1, i) if row.n_pieces else ([np.zeros(0)], np.zeros(1))
            corners += c
            radius.append(r)
    elif traj.n_pieces == 0:
        return _Legs(np.zeros(n + 1, np.int64), np.zeros(0), np.zeros(n))
    else:
        rows = max(1, _LEG_ROWS_ELEMENTS // traj.n_pieces)
        for lo in range(0, n, rows):
            c, r = _leg_rows(traj, lo, min(n, lo + rows), lo)
            corners += c
            radius.append(r)
    ptr = np.zeros(n + 1, np.int64)
    ptr[1:] = np.cumsum([len(x) for x in corners])
    return _Legs(ptr, np.concatenate(corners) if n else np.zeros(0), np.concatenate(radius) if n else np.zeros(0))


def _leg_rows(traj: Trajectory, lo: int, hi: int, first_uav: int):
    """:func:`_legs` for UAVs ``lo`` to ``hi - 1`` of ``traj``: their corners (a list of arrays) and radii;
    ``first_uav``: the fleet's index of UAV ``lo`` (for the error message)."""
    n, K = hi - lo, traj.n_pieces
    h = traj.durations_s
    c = traj.coeffs[lo:hi]
    d = np.stack([c[:, :, q] * (h[None, :, None] ** q) for q in (1, 2, 3)], axis=2)  # (N, K, 3 powers, 3)
    disp = d.sum(axis=2)
    scale = np.abs(d).sum(axis=(2, 3))
    length = np.linalg.norm(disp, axis=2)
    moving = scale > 1e-12 * np.maximum(1.0, np.abs(c[:, :, 0]).max(axis=2))
    e = np.where(length[..., None] > 0, disp / np.where(length > 0, length, 1.0)[..., None], 0.0)
    # the direction of the last moving piece before each piece (forward fill)
    idx = np.where(moving, np.arange(K)[None, :], -1)
    last = np.maximum.accumulate(idx, axis=1)
    prev = np.concatenate([np.full((n, 1), -1), last[:, :-1]], axis=1)
    e_prev = np.take_along_axis(e, np.maximum(prev, 0)[..., None], axis=1)
    turn = moving & (prev >= 0) & ((e * e_prev).sum(axis=2) < 1.0 - _DIR_TOL)
    turn[:, 0] = True  # every UAV's first piece starts a leg
    leg = np.cumsum(turn, axis=1) - 1  # leg number of every piece, per UAV
    # each leg's line: from its first piece's start to its last piece's end
    starts = c[:, :, 0]
    ends = starts + disp
    g = (np.arange(n)[:, None] * K + leg).ravel()  # a leg id per piece, unique over UAVs
    pos = np.broadcast_to(np.arange(K), (n, K)).ravel()
    first = np.full(n * K, K, np.int64)
    lastp = np.full(n * K, -1, np.int64)
    np.minimum.at(first, g, pos)
    np.maximum.at(lastp, g, pos)
    row = np.repeat(np.arange(n), K)
    a = starts[row, first[g]].reshape(n, K, 3)
    b = ends[row, lastp[g]].reshape(n, K, 3)
    ab = b - a
    L = np.linalg.norm(ab, axis=2)
    u = np.where(L[..., None] > 0, ab / np.where(L > 0, L, 1.0)[..., None], 0.0)
    # Bezier control points of every piece; their distance from the leg's line bounds the piece's
    ctrl = np.stack(
        [c[:, :, 0], c[:, :, 0] + d[:, :, 0] / 3, c[:, :, 0] + 2 * d[:, :, 0] / 3 + d[:, :, 1] / 3, ends], axis=2
    )  # (N, K, 4, 3)
    rel = ctrl - a[:, :, None]
    along = (rel * u[:, :, None]).sum(axis=3)
    perp = np.linalg.norm(rel - along[..., None] * u[:, :, None], axis=3)
    radius = perp.max(axis=(1, 2))
    # forward along the leg: the progress's derivative along u is >= 0 on every piece (ends and vertex)
    bq = (d * u[:, :, None, :]).sum(axis=3)  # (N, K, 3): f(x) = b1 x + b2 x^2 + b3 x^3 on x in [0, 1]
    fp0, fp1 = bq[..., 0], bq[..., 0] + 2 * bq[..., 1] + 3 * bq[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xv = np.where(np.abs(bq[..., 2]) > 0, -bq[..., 1] / (3 * bq[..., 2]), -1.0)
    inside = (xv > 0) & (xv < 1)
    fpv = np.where(inside, bq[..., 0] + 2 * bq[..., 1] * xv + 3 * bq[..., 2] * xv**2, np.inf)
    back = np.minimum.reduce([fp0, fp1, fpv])  # metres per unit x: backwards motion is at most -back
    step_back = np.where(moving & (L > 0), np.maximum(-back, 0.0), 0.0)  # (N, K) metres, per piece
    leg_back = np.zeros(n * K)
    np.add.at(leg_back, g, step_back.ravel())
    per_piece = leg_back[g].reshape(n, K)  # each piece's leg's total backward travel
    bad = per_piece > _BACK_TOL_M
    if bad.any():
        i, k = np.argwhere(bad & (step_back > 0))[0]
        raise ValueError(
            f"envelope: UAV {first_uav + i + 1} moves backwards along its leg in piece {k} (t = "
            f"{traj.times_s[k]:.3f} to {traj.times_s[k + 1]:.3f} s); the check needs straight legs "
            "flown forward"
        )
    corners = [traj.times_s[np.flatnonzero(turn[i, 1:]) + 1] for i in range(n)]
    return corners, 2.0 * radius + per_piece.max(axis=1)


def _by_uav(uav: np.ndarray):
    """``(u, idx)`` per distinct UAV of the items ``uav``: the items' indices that name it."""
    order = np.argsort(uav, kind="stable")
    us, at = np.unique(uav[order], return_index=True)
    for u, a, b in zip(us, at, np.append(at[1:], len(uav))):
        yield int(u), order[a:b]


def _positions(traj, uav: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(P, 3) position of UAV ``uav[p]`` at plan instant ``t[p]`` (held outside the trajectory)."""
    if isinstance(traj, RaggedTrajectory):
        out = np.empty((len(uav), 3))
        for u, idx in _by_uav(uav):
            out[idx] = _positions(traj.rows[u], np.zeros(len(idx), np.int64), t[idx])
        return out
    if traj.n_pieces == 0:
        return traj.coeffs[uav, 0, 0] if traj.coeffs.shape[1] else np.zeros((len(uav), 3))
    tt = np.clip(t, traj.times_s[0], traj.times_s[-1])
    k = np.clip(np.searchsorted(traj.times_s, tt, side="right") - 1, 0, traj.n_pieces - 1)
    tau = (tt - traj.times_s[k])[:, None]
    c = traj.coeffs[uav, k]  # (P, 4, 3)
    return c[:, 0] + tau * (c[:, 1] + tau * (c[:, 2] + tau * c[:, 3]))


def _compiled_window_corners():
    """:func:`._window_kernels.window_corners`, or None without numba."""
    try:
        from ._window_kernels import window_corners
    except ImportError:
        return None
    return window_corners


def reachable_polylines(traj, legs: _Legs | None, uav, lo_s, hi_s) -> np.ndarray:
    """(P, V, 3) vertices of p_uav([lo, hi]) for every item: the window's ends and the corners between, padded
    with the last vertex (a point of the set, so padding changes no distance). ``legs`` from :func:`_legs`
    (None: computed)."""
    legs = _legs(traj) if legs is None else legs
    uav = np.asarray(uav, dtype=np.int64)
    lo = np.asarray(lo_s, dtype=float)
    hi = np.asarray(hi_s, dtype=float)
    P = len(uav)
    kernel = _compiled_window_corners() if P else None
    if kernel is not None:  # the same indices, without a Python loop over the items' UAVs
        first, count = kernel(
            np.ascontiguousarray(legs.corners_s, dtype=float),
            np.ascontiguousarray(legs.ptr, dtype=np.int64),
            np.ascontiguousarray(uav.reshape(-1)),
            np.ascontiguousarray(np.broadcast_to(lo, uav.shape).reshape(-1)),
            np.ascontiguousarray(np.broadcast_to(hi, uav.shape).reshape(-1)),
        )
    else:
        first = np.empty(P, np.int64)
        count = np.empty(P, np.int64)
        for u, idx in _by_uav(uav):
            cs = legs.corners_s[legs.ptr[u] : legs.ptr[u + 1]]
            f = np.searchsorted(cs, lo[idx], side="right")
            g = np.searchsorted(cs, hi[idx], side="left")
            first[idx] = legs.ptr[u] + f
            count[idx] = np.maximum(g - f, 0)
    V = 2 + (int(count.max()) if P else 0)
    times = np.repeat(hi[:, None], V, axis=1)
    times[:, 0] = lo
    for q in range(V - 2):
        m = count > q
        times[m, q + 1] = legs.corners_s[first[m] + q]
    pts = _positions(traj, np.repeat(uav, V), times.ravel())
    return pts.reshape(P, V, 3)


def _pair_bound(va, vb, ra, rb) -> np.ndarray:
    """(P,) smallest distance between polylines ``va`` (P, Va, 3) and ``vb`` (P, Vb, 3), minus the radii."""
    out = np.empty(len(va))
    step = max(1, 2_000_000 // max(1, (va.shape[1] - 1) * (vb.shape[1] - 1) or 1))
    for s in range(0, len(va), step):
        a, b = va[s : s + step], vb[s : s + step]
        if a.shape[1] == 1:
            a = np.repeat(a, 2, axis=1)
        if b.shape[1] == 1:
            b = np.repeat(b, 2, axis=1)
        dist = segment_distance(a[:, :-1, None], a[:, 1:, None], b[:, None, :-1], b[:, None, 1:])
        out[s : s + step] = dist.reshape(len(a), -1).min(axis=1)
    return out - ra - rb


# ---------------------------------------------------------------- the check


@dataclass(frozen=True)
class Refinement:
    """How :func:`envelope_separation` cuts time and refines (defaults fit every plan; tests widen ``query_m``)."""

    interval_s: float | None = None
    """The first cut of real time (default: half the widest window, at most 1 s)."""
    min_width_s: float = 1e-3
    """Intervals are not halved below this."""
    tolerance_m: float = 0.01
    """Refine until an attained distance is within this of the bound."""
    query_m: float | None = None
    """Pairs whose sets stay this far apart are not examined (default 1.25 x the safe distance)."""
    tol_m: float = 1e-6
    """Slack of the comparison with the safe distance (round-off)."""


def envelope_separation(
    traj: Trajectory,
    safe_distance_m: float,
    envelope: TimingEnvelope,
    position_error_m: float = 0.0,
    refine: Refinement = Refinement(),
    focus: tuple | None = None,
    **knobs,
) -> EnvelopeCheck:
    """Bound the smallest distance any two UAVs of ``traj`` can come to for every timing in ``envelope`` (and
    position errors up to ``position_error_m`` each), and say whether it keeps ``safe_distance_m`` (module
    docstring). ``refine`` (or its fields as keywords, e.g. ``query_m=``): how time is cut and refined
    (:class:`Refinement`).

    Sound: ``worst_m`` never exceeds the true minimum. Tight: the interval holding the worst bound is halved
    until an attained distance (``attained_m``) is within ``tolerance_m`` of it, or it is ``min_width_s`` short.

    ``focus`` ``(uavs, spans)`` (optional) examines only the pairs with at least one UAV of ``uavs`` (0-based;
    None: every pair) over the real-time ``spans`` [(t0, t1), ...] (None: all of it): the re-check of what a
    change can have touched (:func:`formation4d.timelaw.clearance.clear_timing`). A focused check says nothing
    about the rest; only a check without ``focus`` certifies a plan.
    """
    rf = replace(refine, **knobs) if knobs else refine
    interval_s, query_m, tol_m = rf.interval_s, rf.query_m, rf.tol_m
    safe = float(safe_distance_m)
    err2 = 2.0 * float(position_error_m)
    need = safe + err2  # the polylines must be this far apart
    query = (1.25 * safe if query_m is None else float(query_m)) + err2
    n, T0, T1 = traj.n_uavs, traj.start_s, traj.end_s
    width = envelope.widest_s
    h = float(interval_s) if interval_s else min(1.0, max(width / 2.0, 0.05))
    legs = _legs(traj)
    r = legs.radius_m
    ta, tb = envelope.real_span(T0, T1)
    Q = max(1, int(math.ceil((tb - ta) / h)))
    edges = ta + (tb - ta) * np.arange(Q + 1) / Q
    f_uavs, f_spans = (None, None) if focus is None else focus
    qs = np.arange(Q)
    if f_spans is not None:  # only the intervals that meet a span
        hit = np.zeros(Q, bool)
        for s0, s1 in f_spans:
            hit |= (edges[:-1] < s1) & (edges[1:] > s0)
        qs = qs[hit]
    member = None
    if f_uavs is not None:
        member = np.zeros(n, bool)
        member[np.asarray(f_uavs, dtype=np.int64)] = True
    nq = len(qs)
    uav = np.repeat(np.arange(n), nq)
    a_s, b_s = np.tile(edges[qs], n), np.tile(edges[qs + 1], n)
    verts = reachable_polylines(traj, legs, uav, envelope.late(uav, a_s), envelope.early(uav, b_s))
    V = verts.shape[1]
    verts = verts.reshape(n, nq, V, 3)
    box_lo = verts.min(axis=2) - r[:, None, None]
    box_hi = verts.max(axis=2) + r[:, None, None]
    centre, half = (box_lo + box_hi) / 2, (box_hi - box_lo) / 2
    items_i, items_j, items_q = [], [], []
    for q in range(nq):  # broad phase per interval: boxes within ``query``
        rad = float(np.linalg.norm(half[:, q], axis=1).max())
        pp = (
            cKDTree(centre[:, q]).query_pairs(query + 2 * rad, output_type="ndarray")
            if n > 1
            else np.empty((0, 2), np.int64)
        )
        if not len(pp):
            continue
        i, j = pp[:, 0], pp[:, 1]
        gap = np.maximum(np.abs(centre[i, q] - centre[j, q]) - half[i, q] - half[j, q], 0.0)
        keep = np.linalg.norm(gap, axis=1) < query
        if member is not None:
            keep &= member[i] | member[j]
        items_i.append(i[keep])
        items_j.append(j[keep])
        items_q.append(np.full(int(keep.sum()), q))
    if items_i:
        Ia, Jn, Qs = (np.concatenate(x).astype(np.int64) for x in (items_i, items_j, items_q))
    else:
        Ia = Jn = Qs = np.zeros(0, np.int64)
    lb = _pair_bound(verts[Ia, Qs], verts[Jn, Qs], r[Ia], r[Jn]) if len(Ia) else np.zeros(0)
    A, B = edges[qs[Qs]], edges[qs[Qs] + 1]

    def bound(k, a, b):
        i, j = Ia[k], Jn[k]
        vi = reachable_polylines(traj, legs, i, envelope.late(i, a), envelope.early(i, b))
        vj = reachable_polylines(traj, legs, j, envelope.late(j, a), envelope.early(j, b))
        return _pair_bound(vi, vj, r[i], r[j])

    def attained(k, t):  # exact windowed distance at the instant t (no radius: it is attained up to it)
        i, j = Ia[k], Jn[k]
        vi = reachable_polylines(traj, legs, i, envelope.late(i, t), envelope.early(i, t))
        vj = reachable_polylines(traj, legs, j, envelope.late(j, t), envelope.early(j, t))
        return _pair_bound(vi, vj, 0.0, 0.0)

    fk, fa, fb, fl, fp, best = _branch_and_bound(
        bound, attained, _Intervals(np.arange(len(Ia)), A, B, lb), np.zeros(len(Ia), np.int64), 1, need, rf
    )
    best_ub = float(best[0])
    fi, fj = Ia[fk], Jn[fk]
    if len(fl):
        k = int(np.argmin(fl))
        worst, pair, t_at = float(fl[k]), (int(fi[k]), int(fj[k])), float((fa[k] + fb[k]) / 2)
    else:
        worst, pair, t_at = math.inf, (-1, -1), math.nan
    attained_m = best_ub
    if best_ub < worst:  # cannot happen (bound <= attained); guards round-off
        worst = best_ub
    bad = fl < need - tol_m
    fails = (fi[bad], fj[bad], fa[bad], fb[bad], fl[bad], fp[bad])
    conflicts = _conflicts(fails, need, tol_m, err2)
    holding = (math.inf, (-1, -1), math.nan)
    if (~bad).any():
        k = int(np.flatnonzero(~bad)[np.argmin(fl[~bad])])
        holding = (float(fl[k]) - err2, (int(fi[k]) + 1, int(fj[k]) + 1), float((fa[k] + fb[k]) / 2))
    ok = worst >= need - tol_m and not conflicts
    return EnvelopeCheck(
        safe,
        float(position_error_m),
        width if envelope.stated_s is None else float(envelope.stated_s),
        worst - err2 if math.isfinite(worst) else worst,
        attained_m - err2 if math.isfinite(attained_m) else attained_m,
        (pair[0] + 1, pair[1] + 1),
        float(t_at),
        bool(ok),
        conflicts,
        envelope.label,
        query - err2,
        holding,
    )


def leg_table(traj: Trajectory):
    """Every UAV's legs as :func:`envelope_separation` reads them (checked to be flown forward; ``ValueError`` if
    not): computed once, for :func:`shifted_pair_bounds` on the same trajectory."""
    return _legs(traj)


@dataclass(frozen=True)
class ShiftedPairs:
    """The items :func:`shifted_pair_bounds` bounds: per item k a pair of UAVs, each one's wait and a real-time
    span (each field (P,) or a sequence of P)."""

    i: object
    """UAV indices (0-based) of the first of each pair."""
    j: object
    """UAV indices (0-based) of the second of each pair."""
    shift_i_s: object
    """How much longer UAV ``i[k]`` waits at its start, s."""
    shift_j_s: object
    """How much longer UAV ``j[k]`` waits at its start, s."""
    t0_s: object
    """Start of the real-time span examined, s."""
    t1_s: object
    """End of the real-time span examined, s."""


def shifted_pair_bounds(
    traj: Trajectory,
    safe_distance_m: float,
    envelope: TimingEnvelope,
    pairs: ShiftedPairs,
    refine: Refinement = Refinement(),
    legs=None,
):
    """Per item k of ``pairs`` the bound of :func:`envelope_separation` for one pair, each UAV delayed: UAV
    ``i[k]`` of ``traj`` waiting ``shift_i_s[k]`` longer at its start (at real time t it is where the undelayed UAV
    is at t - shift, its window likewise: ``envelope`` at t - shift), UAV ``j[k]`` ``shift_j_s[k]``, over the
    real-time span [``t0_s[k]``, ``t1_s[k]``]. Every UAV of ``traj`` must be at rest before its start (it is held
    there).
    Returns ``(ok (P,), worst_m (P,), attained_m (P,))``: whether the pair keeps ``safe_distance_m`` over the span
    for every timing in the envelope, a lower bound of its distance there and a distance it does reach for some
    timing in the envelope (both inf for an empty span). A pair that is seen to fail is not refined further: its
    ``worst_m`` is then sound but loose. The same interval bound and
    refinement as :func:`envelope_separation` (sound: ``worst_m`` never exceeds the true minimum); what the
    departure search (:mod:`formation4d.timelaw.departures`) judges many candidate waits with at once, one trajectory
    and one envelope built for all of them. ``legs``: :func:`leg_table` of ``traj`` (None: computed)."""
    rf = refine
    i, j = np.asarray(pairs.i, np.int64), np.asarray(pairs.j, np.int64)
    si, sj = np.asarray(pairs.shift_i_s, float), np.asarray(pairs.shift_j_s, float)
    t0, t1 = np.asarray(pairs.t0_s, float), np.asarray(pairs.t1_s, float)
    P = len(i)
    need = float(safe_distance_m)
    ok, worst = np.ones(P, bool), np.full(P, math.inf)
    live = np.flatnonzero(t1 > t0)
    if not len(live):
        return ok, worst, worst.copy()
    legs = _legs(traj) if legs is None else legs
    r = legs.radius_m
    h = float(rf.interval_s) if rf.interval_s else min(1.0, max(envelope.widest_s / 2.0, 0.05))
    Q = np.maximum(1, np.ceil((t1[live] - t0[live]) / h)).astype(np.int64)
    it = np.repeat(live, Q)
    q = np.arange(len(it)) - np.repeat(np.cumsum(Q) - Q, Q)
    span = (t1 - t0)[it] / np.repeat(Q, Q)
    A = t0[it] + span * q
    B = np.where(q == np.repeat(Q, Q) - 1, t1[it], A + span)

    def verts(u, s, lo_t, hi_t):
        return reachable_polylines(traj, legs, u, envelope.late(u, lo_t - s), envelope.early(u, hi_t - s))

    def bound(k, a, b):
        vi, vj = verts(i[k], si[k], a, b), verts(j[k], sj[k], a, b)
        return _pair_bound(vi, vj, r[i[k]], r[j[k]])

    def attained(k, t):
        return _pair_bound(verts(i[k], si[k], t, t), verts(j[k], sj[k], t, t), 0.0, 0.0)

    fk, _fa, _fb, fl, _fp, best = _branch_and_bound(
        bound, attained, _Intervals(it, A, B, bound(it, A, B)), np.arange(P), P, need, rf, settle=True
    )
    np.minimum.at(worst, fk, fl)
    worst = np.minimum(worst, best)  # bound <= attained; guards round-off
    bad = fl < need - rf.tol_m
    ok[fk[bad]] = False
    ok &= ~(worst < need - rf.tol_m)
    return ok, worst, best


@dataclass(frozen=True)
class _Intervals:
    """The first intervals :func:`_branch_and_bound` refines: item ids, their spans [a_s, b_s] (s), their bounds (m)."""

    items: np.ndarray
    a_s: np.ndarray
    b_s: np.ndarray
    lb_m: np.ndarray


def _branch_and_bound(bound, attained, start: _Intervals, group, n_groups, need_m, refine: Refinement, settle=False):
    """The refinement of :func:`envelope_separation`, vectorised: every round halves the intervals [a, b] (from
    ``start``) whose bound fails to keep ``need_m`` (until a failure is attained there) or is not yet within
    ``refine.tolerance_m`` of the best distance attained in their ``group`` (one per item: envelope_separation's
    whole check is one group), down to ``refine.min_width_s``; children's bounds are never below their parent's,
    so the smallest bound over the frontier is always a lower bound of the minimum. ``bound(items, a, b)`` and
    ``attained(items, t)`` evaluate item ids. Returns the leaves ``(items, a, b, lb, proven)`` and the best
    attained distance per group. ``settle``: a group in which a failure is attained is not refined further
    (whether it fails is all that is asked; its bound stays sound, only loose).
    """
    need, tol_m, min_width_s, tolerance_m = need_m, refine.tol_m, refine.min_width_s, refine.tolerance_m
    items, a_s, b_s, lb = start.items, start.a_s, start.b_s, start.lb_m
    best_ub = np.full(n_groups, math.inf)
    settled = np.zeros(n_groups, bool)  # groups with a failure attained (``settle``: no leaf of theirs split on)
    lb_k, lb_a, lb_b, lb_v, lb_p = items, a_s, b_s, lb, np.zeros(len(items), bool)
    frozen = []  # leaves no longer split: (item, a, b, lb, proven)
    while len(lb_k):
        mid = (lb_a + lb_b) / 2
        ub = attained(lb_k, mid)
        np.minimum.at(best_ub, group[lb_k], ub)
        lb_p = lb_p | (ub < need - tol_m)
        split = (lb_b - lb_a > min_width_s) & (
            ((lb_v < need - tol_m) & ~lb_p) | (lb_v < best_ub[group[lb_k]] - tolerance_m)
        )
        if settle:
            settled[group[lb_k[lb_p]]] = True
            split &= ~settled[group[lb_k]]
        frozen.append(tuple(x[~split] for x in (lb_k, lb_a, lb_b, lb_v, lb_p)))
        if not split.any():
            break
        ck, ca, cb, cm, cp = (x[split] for x in (lb_k, lb_a, lb_b, mid, lb_p))
        lb_k, lb_p = np.concatenate([ck, ck]), np.concatenate([cp, cp])
        lb_a, lb_b = np.concatenate([ca, cm]), np.concatenate([cm, cb])
        lb_v = bound(lb_k, lb_a, lb_b)
    if not frozen:
        z = np.zeros(0)
        return np.zeros(0, np.int64), z, z, z, np.zeros(0, bool), best_ub
    return (*(np.concatenate([f[q] for f in frozen]) for q in range(5)), best_ub)


def _conflicts(fails, need, tol_m, err2):
    """Failing leaves ``(i, j, a, b, lb, proven)`` merged per pair: the span, the worst bound, whether a failure
    was attained."""
    i, j, a, b, lb, proven = fails
    out = []
    if not len(i):
        return ()
    key = i.astype(np.int64) * (int(max(i.max(), j.max())) + 1) + j.astype(np.int64)
    for k in np.unique(key):
        m = key == k
        out.append(
            WindowConflict(
                (int(i[m][0]) + 1, int(j[m][0]) + 1),
                float(a[m].min()),
                float(b[m].max()),
                float(lb[m].min()) - err2,
                bool(proven[m].any()),
            )
        )
    out.sort(key=lambda c: c.worst_m)
    return tuple(out)
