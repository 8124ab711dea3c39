"""The family of firmware flights of one fleet's missions, and the timing envelope that holds all of them.

What a firmware does along a leg is known only within bounds, so the missions are certified for every flight
of a *family* (:data:`FAMILY`), not for one model (:func:`.replay.fly_nominal`):

* **the jerk limit**: a leg may be flown as the S-curve with the jerk limit the params file sets (the model) or
  as the trapezoid without one (the independent replay, ``tests/replay_model.py``) -- or anything between: an
  S-curve's velocity is the trapezoid's averaged over a window of a / j, so its progress is never ahead of the
  trapezoid's (and a smaller window is ahead of a wider one);
* **acceptance** (PX4, :attr:`~.facts.Firmware.accepts_in_radius`): the hold timer starts on entering the written
  acceptance radius (param2), early, while the vehicle still brakes -- when that is depends on the profile (the
  trapezoid enters it sooner), and each extreme flight takes it on its own profile; a waypoint heading may gate
  the waypoint for up to :func:`.model.yaw_wait_bound_s` (the newest ``MIS_YAW_TMT``) or not at all (released
  firmware);
* **rounding**: every speed, acceleration and wait reaches the vehicle as a float32 (MAVLink ``MISSION_ITEM_INT``
  param1..param4 are ``float``, ``message_definitions/v1.0/common.xml``, generated ``mavlink_msg_mission_item_int.h``;
  a REAL32 parameter likewise), relative error at most 2^-24 each time, after the ``.params`` file's 6 decimals
  (:data:`PARAMS_ABS`); ArduPilot keeps a NAV_DELAY in whole milliseconds, rounded down
  (:meth:`~.facts.Firmware.delay_kept_s`), and every relative wait is written at least
  :attr:`~.facts.Firmware.min_hold_s` (PX4) or 1 ms (ArduPilot).

Every one of these moves a UAV's progress one way: a faster leg, an earlier acceptance, a shorter wait all make
it *earlier*, and a leg that starts earlier ends earlier (waits are relative, or gates that no earlier arrival
passes). So along each UAV's path every flight of the family -- any mix, leg by leg -- lies between two flights:
the *earliest* (every leg a trapezoid at the limits rounded up, accepted at the radius, no heading wait, every
wait rounded down) and the *latest* (every leg the S-curve at the limits rounded down, accepted at the leg's end,
the longest heading wait, every wait rounded up) (:func:`family_flights`). Started up to J s late (radio starts;
with UTC gates the GPS clock error), every flight of the family is inside
:func:`formation4d.verify.envelope.flight_envelope` of those two (and the model's), and
:func:`formation4d.verify.envelope.envelope_separation` proves the pair distances for all of them
(:func:`certify_family`: the one check the planner certifies and the export runs, :func:`family_check`, read on
the plan's path and refined on finer grids, :data:`REFINE_STEPS_S`, before a pair is called failing).

Written by hand on formation4d's own model (:mod:`.model`): no library models the firmwares' mission timing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..trajectory import RaggedTrajectory, Trajectory, per_uav_segments, uav_rows
from ..verify.envelope import FAMILY_STEP_S, EnvelopeCheck, Refinement, envelope_separation, flight_envelope
from ..verify.zone import scaled_trajectory
from .encoder import Timing, leg_peaks, mission_legs, rest_points
from .facts import FIRMWARES, GPS_CLOCK_ERROR_S, FirmwareParams, firmware_params
from .model import MissionLeg, flown_rows, fly

__all__ = [
    "FAMILY",
    "FLOAT32_REL",
    "PARAMS_ABS",
    "Family",
    "family_text",
    "family_params",
    "family_flights",
    "family_check",
    "family_envelope",
    "certify_family",
    "REFINE_STEPS_S",
    "plan_families",
    "stage_spreads",
    "witness",
]

FLOAT32_REL = 2.0**-23
"""Relative rounding allowed on every number the vehicle reads: two float32 roundings (2^-24 each)."""
PARAMS_ABS = 5e-7
"""Absolute rounding of a ``.params`` value written with 6 decimals (``formation4d.export``)."""

FAMILY = (
    "every leg flown with or without its jerk limit (S-curve or trapezoid){}, speeds, accelerations and waits as "
    "rounded by the encoding"
)
"""The family, in words (statements, ``missions.json``, ``simulate``): :func:`family_text`."""


def family_text(firmware: str) -> str:
    """:data:`FAMILY` for one firmware (PX4: with its acceptance)."""
    accept = ", its hold timed from entering the acceptance radius on either profile" if firmware == "px4" else ""
    return FAMILY.format(accept)


def _up(x: float) -> float:
    return x if not math.isfinite(x) else x * (1.0 + FLOAT32_REL) + PARAMS_ABS


def _down(x: float, floor: float = 0.0) -> float:
    if not math.isfinite(x):
        return x
    return max(x * (1.0 - FLOAT32_REL) - PARAMS_ABS, floor) if x > floor else x


def family_params(fw: FirmwareParams) -> tuple[FirmwareParams, FirmwareParams]:
    """``(earliest, latest)``: the firmware's limits for the family's two extreme flights (module docstring)."""
    speeds = ("cruise_mps", "max_xy_mps", "up_mps", "down_mps")
    accels = ("accel_xy_mps2", "accel_up_mps2", "accel_down_mps2")
    opt = ("takeoff_mps", "land_mps")
    floor = fw.rules.xy_only_below_mps  # never below PX4's xy-only rule: the path itself would change
    early = {f: _up(getattr(fw, f)) for f in speeds + accels}
    late = {f: _down(getattr(fw, f), floor if f == "cruise_mps" else 0.0) for f in speeds + accels}
    for f in opt:
        v = getattr(fw, f)
        early[f], late[f] = (None, None) if v is None else (_up(v), _down(v))
    return (
        replace(fw, jerk_mps3=None, **early),
        replace(fw, **late),
    )


def _wait_bounds(hold_s: float, fw: FirmwareParams, gated: bool) -> tuple[float, float]:
    """``(shortest, longest)`` relative wait the firmware may keep from the wait ``hold_s`` the model plans. The
    encoder writes every waypoint's wait at least PX4's :attr:`~.facts.Firmware.min_hold_s` or ArduPilot's 1 ms
    NAV_DELAY (:func:`.encoder.flown_mission`; after a UTC gate only a wait > 0)."""
    rules = fw.rules
    step = 1.0 / rules.delay_steps_per_s if (rules.delay_steps_per_s and not rules.hold_in_waypoint) else 0.0
    least_written = 0.0 if gated else (rules.min_hold_s if rules.hold_in_waypoint else 0.001)
    lo = max(hold_s * (1.0 - FLOAT32_REL) - step, 0.0)
    hi = max(hold_s, least_written) * (1.0 + FLOAT32_REL)
    return lo, hi


def _extreme_legs(legs, fw: FirmwareParams, early: bool) -> list:
    """One UAV's legs for the earliest (``early``) or the latest flight."""
    floor = fw.rules.xy_only_below_mps
    out = []
    for leg in legs:
        lo, hi = _wait_bounds(leg.hold_s, fw, leg.gate_s is not None)
        if early:
            out.append(
                replace(
                    leg, cruise_mps=_up(leg.cruise_mps), up_mps=_up(leg.up_mps), down_mps=_up(leg.down_mps),
                    hold_s=lo, turns=False,
                )
            )  # fmt: skip
        else:
            out.append(
                replace(
                    leg, cruise_mps=_down(leg.cruise_mps, floor), up_mps=_down(leg.up_mps),
                    down_mps=_down(leg.down_mps), hold_s=hi,
                )
            )  # fmt: skip
    return out


@dataclass(frozen=True)
class Family:
    """A fleet's missions flown three ways (each a :class:`~formation4d.trajectory.RaggedTrajectory` on the fleet
    clock, every UAV on its own breakpoints): as the model flies them, and the family's earliest and latest
    flights (module docstring)."""

    nominal: RaggedTrajectory
    earliest: RaggedTrajectory
    latest: RaggedTrajectory
    jitter_s: float
    """The clocks' spread the family is certified for: J, or with UTC gates the GPS clock error (when smaller)."""
    jerk_mps3: float | None
    """The jerk limit the latest flight keeps (the params file's)."""
    gated: bool = False
    """ArduPilot's UTC gates: every clock re-synchronised to GPS time at the start and at every formation."""
    spreads: tuple = ()
    """Per UAV ``(departs_s, spread_s)``: each leg's departure as the model flies it and how much later the latest
    flight, started J late, leaves or arrives than the earliest (:func:`stage_spreads`)."""

    def label(self, firmware: str) -> str:
        return f"the {firmware} family ({family_text(firmware)}), {self.clocks}"

    @property
    def clocks(self) -> str:
        """The clocks' spread, in words."""
        if self.gated:
            return (
                f"every clock up to {self.jitter_s:g} s off, re-synchronised at ArduPilot's UTC gates (GPS time) at "
                "the start and every formation"
            )
        return f"each UAV started up to {self.jitter_s:g} s late"


def family_flights(rest, peaks, fw: FirmwareParams, timing: Timing, start_jitter_s: float = 0.0) -> Family:
    """The missions of ``rest`` / ``peaks`` (as :func:`.replay.fly_nominal` takes them) flown by the model and by
    the family's earliest and latest flights; ``start_jitter_s`` J: radio starts up to J apart (with UTC gates
    only the GPS clock error remains, :data:`~.facts.GPS_CLOCK_ERROR_S`, or J when smaller)."""
    fast, slow = family_params(fw)
    flights = ([], [], [])
    for (rt, rp), pk in zip(rest, peaks):
        legs, start_hold, _ = mission_legs(rt, rp, pk, fw, timing)
        first = MissionLeg(
            tuple(rp[0]), fw.cruise_mps, fw.up_mps, fw.down_mps, 0.0, start_hold, 0.0 if timing.gates else None
        )
        own = [first] + legs
        flights[0].append(fly(rp[0], own, fw))
        flights[1].append(fly(rp[0], _extreme_legs(own, fw, True), fast))
        flights[2].append(fly(rp[0], _extreme_legs(own, fw, False), slow))
    J = float(start_jitter_s)
    if timing.gates:
        J = min(J, GPS_CLOCK_ERROR_S) if J > 0 else GPS_CLOCK_ERROR_S
    spreads = tuple(
        (
            nom.depart_s,
            J + np.maximum(slow_.depart_s - fast_.depart_s, slow_.arrive_s - fast_.arrive_s)
            if len(nom.depart_s)
            else np.zeros(0),
        )
        for nom, fast_, slow_ in zip(*flights)
    )
    return Family(*(flown_rows(f) for f in flights), J, fw.jerk_mps3, bool(timing.gates), spreads)


def stage_spreads(families, spans_s) -> np.ndarray:
    """Per real-time span ``(t0_s, t1_s)`` (a stage) the widest timing spread of any UAV's leg that leaves inside
    it, over ``families``: how far apart the family's flights of one UAV, started up to J late, can be there
    (at least J) -- the clocks' spread the timing margin must cover for the family."""
    out = np.array([max((f.jitter_s for f in families), default=0.0)] * len(spans_s), dtype=float)
    for fam in families:
        for dep, spread in fam.spreads:
            for k, (a, b) in enumerate(spans_s):
                m = (dep >= a - 1e-9) & (dep <= b + 1e-9)
                if m.any():
                    out[k] = max(out[k], float(spread[m].max()))
    return out


def plan_families(traj: Trajectory, limits, firmware, formation_times_s, start_utc_s, start_jitter_s: float):
    """The :class:`Family` of the missions a plan's trajectory ``traj`` (plan clock from 0) encodes for
    ``firmware`` (None: one family per firmware of :data:`~.facts.FIRMWARES`, the plan not saying which), with the
    plan's :class:`~formation4d.settings.Limits`, its formation instants (formation 0 first; a gated formation's
    instant is its UTC gate) and UTC start (ArduPilot gates; None: relative waits): what the planner certifies
    before the export does (:func:`.replay.check_flown`), take-offs and landings flown as ordinary legs."""
    rest = rest_points(traj)
    peaks = leg_peaks(traj, rest)
    forms = tuple(float(t) for t in formation_times_s)
    out = []
    for name in FIRMWARES if firmware is None else (firmware,):
        fw = firmware_params(name, limits)
        gated = start_utc_s is not None and fw.rules.utc_gates
        timing = Timing(forms, 0.0, start_utc_s if gated else None, (0.0,) * len(forms) if gated else None)
        out.append(family_flights(rest, peaks, fw, timing, start_jitter_s))
    return out


REFINE_STEPS_S = (FAMILY_STEP_S / 2, FAMILY_STEP_S / 4, FAMILY_STEP_S / 8, FAMILY_STEP_S / 16)
"""The finer real-time grids of the family's envelope tried, in turn, on a pair whose bound fails on the
:data:`~formation4d.verify.envelope.FAMILY_STEP_S` grid (:func:`certify_family`): the envelope rounds every
window outwards by a grid step on either side and by a sample of the base trajectory, up to about 0.1 m per UAV
at 5 m/s on the 0.02 s grid, so a failing bound there may be the grid's, not the family's."""


_SPAN_PAD_S = 0.5
"""How far past a failing span and the bound's longest interval (1 s) the refined envelope's grid reaches."""


def family_envelope(base, families, z_scale: float = 1.0, dt_s: float = FAMILY_STEP_S, label="", span_s=None):
    """The one timing envelope of ``families`` (:class:`Family`; several: their union, e.g. both firmwares' when a
    plan names none) that the plan certifies and the export checks (:func:`certify_family`): the nominal,
    earliest and latest flights of each, every UAV started up to the families' ``jitter_s`` late, read on the path
    of ``base`` (the plan's trajectory; every flight flies its paths), in the metric with z scaled by ``z_scale``
    (:attr:`formation4d.settings.Limits.vertical_scale`), on a real-time grid of ``dt_s`` (over ``span_s`` only:
    :func:`~formation4d.verify.envelope.flight_envelope`)."""
    flights = [scaled_trajectory(f, z_scale) for fam in families for f in (fam.nominal, fam.earliest, fam.latest)]
    J = families[0].jitter_s
    env = flight_envelope(scaled_trajectory(base, z_scale), flights, J, dt_s, label=label, span_s=span_s)
    return replace(env, stated_s=J)


def _uavs(traj, rows) -> RaggedTrajectory:
    """UAVs ``rows`` of ``traj`` on their own breakpoints: a :class:`~formation4d.trajectory.RaggedTrajectory`'s
    rows, or a shared trajectory's pieces that the rest of the fleet's breakpoints split merged again
    (:func:`~formation4d.trajectory.per_uav_segments`). A pair on the fleet's breakpoints made the refinement of
    its failing pairs (:func:`_refined`) cost the whole fleet's legs per pair and grid (77 % of a 300-UAV plan
    that had not finished after 19 CPU minutes, ``benchmarks/missions_jitter.py --held-out 300``, set 9505)."""
    if isinstance(traj, RaggedTrajectory):
        return traj.select(rows)
    return RaggedTrajectory.of_segments(per_uav_segments(Trajectory(traj.times_s, traj.coeffs[list(rows)])))


def _pair_families(families, rows) -> list:
    return [
        replace(f, nominal=_uavs(f.nominal, rows), earliest=_uavs(f.earliest, rows), latest=_uavs(f.latest, rows))
        for f in families
    ]


def _peak_mps(traj) -> float:
    """A UAV set's largest speed, at the pieces' ends and middles (a mission leg peaks at a piece's end)."""
    top = 0.0
    for row in uav_rows(traj):
        t = np.concatenate([row.times_s, (row.times_s[:-1] + row.times_s[1:]) / 2])
        top = max(top, float(np.linalg.norm(row.derivative_at(t, 1), axis=2).max(initial=0.0)))
    return top


def _refined(base, families, conflict, safe_distance_m, z_scale, position_error_m, refine):
    """``conflict`` (a failing pair and span of the envelope on the :data:`FAMILY_STEP_S` grid) checked again on
    the finer grids of :data:`REFINE_STEPS_S`, the envelope of the pair's two UAVs alone over the span: the first
    :class:`EnvelopeCheck` that holds, else the finest one's (a failure; refining stops early once the distance
    attained there is below the safe distance by more than six grid steps at the pair's top speed, an estimate of
    what a finer grid could give back: that only saves time, the pair still fails)."""
    rows = (conflict.pair[0] - 1, conflict.pair[1] - 1)
    sub, fams = _uavs(base, rows), _pair_families(families, rows)
    speed = max(_peak_mps(scaled_trajectory(f, z_scale)) for fam in fams for f in (fam.nominal, fam.earliest))
    focus = (None, [(conflict.t_from_s, conflict.t_to_s)])
    span = _focus_span(focus, refine)  # the intervals that meet the span reach at most one cut past it
    scaled, chk = scaled_trajectory(sub, z_scale), None
    for dt in REFINE_STEPS_S:
        env = family_envelope(sub, fams, z_scale, dt, span_s=span)
        chk = envelope_separation(scaled, safe_distance_m, env, position_error_m, refine, focus=focus)
        if chk.ok or chk.attained_m < safe_distance_m - 6.0 * dt * speed:
            break
    return chk


def _focus_span(focus, refine: Refinement):
    """The real-time span a focused check (``focus`` ``(uavs, spans)``) reads the envelope over: its spans' hull,
    padded past the bound's longest interval (1 s unless ``refine`` says) and :data:`_SPAN_PAD_S`: the intervals
    meeting a span reach at most one cut past it (:func:`_refined` reads a failing pair's span so too); None: all."""
    if focus is None or focus[1] is None:
        return None
    if not len(focus[1]):  # nothing to examine (the focused check of no stage)
        return (0.0, 0.0)
    pad = (refine.interval_s or 1.0) + _SPAN_PAD_S
    return (min(float(a) for a, _b in focus[1]) - pad, max(float(b) for _a, b in focus[1]) + pad)


def certify_family(
    base,
    families,
    safe_distance_m: float,
    z_scale: float = 1.0,
    position_error_m: float = 0.0,
    refine: Refinement = Refinement(),
    focus=None,
    label: str = "",
) -> EnvelopeCheck:
    """Separation for every flight of ``families`` (:class:`Family`), each UAV started up to its ``jitter_s``
    late, proven on :func:`family_envelope` of ``base`` -- what the planner certifies
    (``formation4d.plan``, the mission profile's timing margin) and the export checks (:func:`family_check`), one
    function. The envelope bound is refined in time by :func:`~formation4d.verify.envelope.envelope_separation`;
    a pair it still finds failing is checked again on finer envelope grids (:data:`REFINE_STEPS_S`) before it is
    called a failure (the grid's outward rounding, not the family, may be what fails). ``focus`` as
    :func:`~formation4d.verify.envelope.envelope_separation` takes it. Sound: ``worst_m`` never exceeds the true
    minimum over the family. ``label``: what the envelope stands for, in words."""
    if isinstance(base, Trajectory) and base.n_pieces > base.n_uavs:  # per-UAV work on its own pieces, once
        base = RaggedTrajectory.of_segments(per_uav_segments(base))
    env = family_envelope(base, families, z_scale, label=label, span_s=_focus_span(focus, refine))
    chk = envelope_separation(
        scaled_trajectory(base, z_scale), safe_distance_m, env, position_error_m, refine, focus=focus
    )
    if chk.ok or not chk.conflicts:
        return chk
    kept, worst, attained = [], [chk.holding], []
    for c in chk.conflicts:
        r = _refined(base, families, c, safe_distance_m, z_scale, position_error_m, refine)
        if r.ok:
            worst.append((r.worst_m, c.pair, r.t_s))
            attained.append(r.attained_m)
        else:
            kept.append(replace(c, worst_m=max(c.worst_m, min(x.worst_m for x in r.conflicts or (c,)))))
    if kept:
        kept.sort(key=lambda c: c.worst_m)
        w = kept[0]
        return replace(
            chk, ok=False, conflicts=tuple(kept), worst_m=w.worst_m, pair=w.pair, t_s=(w.t_from_s + w.t_to_s) / 2
        )
    w_m, pair, t_s = min(worst, key=lambda x: x[0])
    att = max(min(attained), w_m)
    held = (w_m, pair, t_s)
    return replace(chk, ok=True, conflicts=(), worst_m=w_m, attained_m=att, pair=pair, t_s=t_s, holding=held)


def family_check(family: Family, safe_distance_m: float, label: str = "", refine=Refinement(), base=None):
    """Separation for every flight of ``family`` (:class:`Family`), each UAV started up to its ``jitter_s`` late:
    :func:`certify_family` on ``base`` (the plan's trajectory; None: the model's flight), labelled ``label``."""
    traj = family.nominal if base is None else base
    return certify_family(traj, [family], safe_distance_m, refine=refine, label=label)


def witness(family: Family, pair, t_from_s: float, t_to_s: float, safe_distance_m: float, steps: int = 401):
    """Which extreme flights come closest for ``pair`` (1-based) over [t_from_s, t_to_s] (real time): the
    smallest sampled distance over the family's three flights per UAV, each started on time, ``jitter_s`` late or
    at a quarter, half or three quarters of that. Returns ``(distance_m, t_s, (flight of the first, its delay),
    (flight of the second, its delay))`` -- an attained distance (an upper bound of the minimum)."""
    i, j = pair[0] - 1, pair[1] - 1
    J = family.jitter_s
    t = np.linspace(t_from_s - J, t_to_s + J, steps)
    named = (("the model's", family.nominal), ("the earliest", family.earliest), ("the latest", family.latest))
    best = (math.inf, math.nan, None, None)
    delays = tuple(J * np.arange(5) / 4) if J > 0 else (0.0,)
    for na, fa in named:
        for da in delays:
            pa = uav_rows(fa)[i].positions_at(t - da)[0]
            for nb, fb in named:
                for db in delays:
                    pb = uav_rows(fb)[j].positions_at(t - db)[0]
                    d = np.linalg.norm(pa - pb, axis=1)
                    k = int(np.argmin(d))
                    if d[k] < best[0]:
                        best = (float(d[k]), float(t[k]), (na, da), (nb, db))
    return best
