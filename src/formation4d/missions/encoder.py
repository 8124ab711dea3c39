"""One UAV's plan as a MAVLink waypoint mission: the items the ``.plan`` and ``.waypoints`` writers write.

:func:`flown_mission` encodes a smooth plan (its rest points, from ``segments.csv``) for what each firmware really
honours (the rules and their sources: :mod:`.facts`):

1. ``MAV_CMD_NAV_TAKEOFF`` (22) to the first waypoint's altitude, then ``NAV_WAYPOINT`` (16) at the first
   position; with a UTC start time (ArduPilot) a ``NAV_DELAY`` (93) to that time of day is mission time 0.
   A UAV whose plan *starts on the ground* with a vertical climb (the plan's take-off,
   :mod:`formation4d.avoidance.ground`; :attr:`Timing.ground_z_m`) instead gets ``NAV_TAKEOFF`` to the top of that
   climb and its ``NAV_WAYPOINT`` there (with the wait before the next leg): no waypoint on the ground, and
   mission time 0 is the take-off, flown by the model (:mod:`.facts`, Take-off and landing). With a UTC start
   time the start gate is a ``NAV_DELAY`` *before* the ``NAV_TAKEOFF``: the UAV, armed in AUTO on the ground,
   waits for the show's start and takes off then (ArduPilot accepts AUTO on the ground only when the mission
   starts with a take-off, ``ModeAuto::init``, and ``AP_Mission::starts_with_takeoff_cmd`` /
   ``is_takeoff_next`` skip NAV_DELAYs while looking for it, ``libraries/AP_Mission/AP_Mission.cpp``).
   One whose plan *ends on the ground* with a vertical descent ends with ``NAV_LAND`` (21) at its ground slot
   (the descent flown at the land speed the params file sets) instead of a last waypoint.
2. One leg per *rest point* of the plan (where the time law brings the UAV to rest): ``DO_CHANGE_SPEED`` (178)
   type 1 with the leg's planned peak horizontal speed (never below the firmware's
   :attr:`~.facts.Firmware.min_cruise_mps`) and, for a firmware that honours the speed types (ArduPilot), types
   2/3 with the leg's peak vertical speed; then the ``NAV_WAYPOINT``.
3. A wait at every waypoint, which also makes the vehicle stop there (a mission never flies through a rest
   point): PX4 a hold time (param1, float seconds, at least :attr:`~.facts.Firmware.min_hold_s`) and a 0.2 m
   acceptance radius (param2); ArduPilot a ``NAV_DELAY`` of fractional seconds (its NAV_WAYPOINT hold is whole
   seconds) and, at every formation when a UTC start time is given, a ``NAV_DELAY`` to the formation's UTC
   instant: the fleet resynchronises there. The firmware keeps that gate in whole seconds, so each formation's
   departure is rounded up to a whole second after the show's start (every UAV waits at its slot a little
   longer; all at rest in formation, so nothing else changes). A plan made for the gates
   (:attr:`formation4d.settings.Show.gated`) already holds them: its formation instants (``Timing``) are the
   gates, whole seconds, and the missions keep them exactly (margin 0, unless the model needs more).
4. One constant heading (:mod:`.facts`, Heading): NAV_WAYPOINT param4 from
   :meth:`~.facts.Firmware.waypoint_yaw_deg`; the yaw parameters go into the ``.params`` file.
5. Waits are computed from the firmware's own flight model (:mod:`.model`): hold = the plan's departure instant
   minus the instant the model says the firmware takes the waypoint (PX4 starts the hold timer on entering its
   acceptance radius, while still braking), so a UAV leaves when the plan says, as long as it is not late.

:func:`build_mission` is the encoding of a folder without ``segments.csv`` (idealised, constant-speed
waypoints). Its items, in order:

1. ``MAV_CMD_NAV_TAKEOFF`` (22) to the altitude of the UAV's first waypoint, at its first position.
2. ``MAV_CMD_NAV_WAYPOINT`` (16) at the first waypoint. If the UAV waits there before it first moves, the wait
   is the waypoint's hold time (param1).
3. Per moving leg: ``MAV_CMD_DO_CHANGE_SPEED`` (178) so that the leg takes its planned time -- climb (speed type 2)
   or descent (3) speed for the vertical part, then ground speed (1) for the horizontal part, the last so a
   firmware that ignores the speed type is left with the horizontal one -- then a ``NAV_WAYPOINT`` at the leg's
   end. A leg where the UAV stays put becomes the hold time of the waypoint before it.

Hold times are written with :meth:`~.facts.Firmware.hold_param`: ArduPilot keeps whole seconds, so they are
rounded *up* (the UAV waits a little longer, never less: it still leaves only after the others it waits for have
passed); :attr:`Mission.added_delay_s` is the total added. Headings as in :func:`flown_mission` (item 4). All
positions use ``MAV_FRAME_GLOBAL_RELATIVE_ALT`` (3): latitude, longitude and metres above home, home being at the
origin's altitude (:mod:`.geodetic`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..trajectory import Trajectory
from .facts import ARDUPILOT_SNAP_LAG_S, MAV, FirmwareParams, whole_seconds_at_least
from .facts import firmware as firmware_rules
from .geodetic import Origin, enu_to_geodetic
from .model import MissionLeg, accepted_after_s, leg_profiles

__all__ = [
    "MissionItem",
    "Mission",
    "Timing",
    "build_mission",
    "flown_mission",
    "mission_legs",
    "ground_moves",
    "formation_gates",
    "rest_points",
    "leg_peaks",
    "GATE_MARGIN_S",
    "gate_margin_s",
    "legs_per_formation",
    "MOVE_EPS_M",
]

MOVE_EPS_M = 1e-6
"""A leg shorter than this (metres) is a wait, not a move."""

GATE_MARGIN_S = 1.0
"""Slack before every formation's UTC gate (ArduPilot), seconds, after the latest arrival the firmware model
predicts (:mod:`.model`, flown from the previous gate; :func:`formation4d.missions.replay.gate_slack`), for a
stage in which each UAV flies one leg (more legs: :func:`gate_margin_s`); the gate is then rounded up to a whole
second. It must cover every way a UAV can reach its gate later than the model says, because a gate reached
after its time waits for that time tomorrow: ``AP_RTC::get_time_utc`` (called once, as ``ModeAuto::do_nav_delay``
starts the item, with the millisecond field 0) rolls a time of day already passed over to the next day.

- *Start jitter*: none. The start is a gate too (every mission's first NAV_DELAY waits for the start time), so a
  radio start's spread ends there; from then on each UAV leaves every gate on its own GPS-set clock.
- *The clock*: :data:`~.facts.GPS_CLOCK_ERROR_S` (0.05 s; it holds the millisecond rounding and a loop). A UAV
  times both gates of a stage on its own clock, so a constant offset cancels; what is left is the clock's step
  when ``AP_RTC::set_utc_usec`` re-sets it from a later fix, bounded by the same figure.
- *The firmware's timing*: two item boundaries (leaving the previous gate, starting this one), one main-loop
  period each (:data:`~.facts.ARDUPILOT_LOOP_S`): 0.005 s.
- *What the model does not fly*: ArduPilot's snap limit makes a leg finish up to
  :data:`~.facts.ARDUPILOT_SNAP_LAG_S` (0.667 s) after the model's constant-jerk S-curve. The model is the latest
  of the motions the plan is certified for (the same legs without the jerk limit arrive earlier), so this is the
  one part of the family above it.

Sum: 0.05 + 0.005 + 0.667 = 0.722 s for one leg. The whole second keeps the remaining 0.278 s for what no model
here holds (settling into the exported 0.2 m ``WPNAV_RADIUS`` after the S-curve ends, wind): the value stays 1 s
because the derivation does not ask for more, and nothing smaller is derived for that remainder."""


def gate_margin_s(legs):
    """The slack a formation's UTC gate needs after the model's latest arrival, seconds, when some UAV flies
    ``legs`` legs (rest to rest) from the previous gate to it: :data:`GATE_MARGIN_S` for one, and
    :data:`~.facts.ARDUPILOT_SNAP_LAG_S` more for every further leg (the snap lag adds up leg by leg; the clock
    and the item boundaries do not). ``legs`` may be an array; fewer than one counts as one."""
    return GATE_MARGIN_S + np.maximum(np.asarray(legs, dtype=float) - 1.0, 0.0) * ARDUPILOT_SNAP_LAG_S


def legs_per_formation(rest, formation_times_s) -> np.ndarray:
    """Per formation k the most legs (moves between consecutive rest points, :func:`rest_points`) any UAV ends
    after formation k - 1's instant and by formation k's (plan clock); 0 for formation 0."""
    forms = np.asarray(formation_times_s, dtype=float)
    out = np.zeros(len(forms), dtype=int)
    for t, p in rest:
        moves = np.linalg.norm(np.diff(p, axis=0), axis=1) > MOVE_EPS_M
        ends = t[1:][moves]
        k = np.searchsorted(forms, ends - 1e-9)  # a leg ending at formation k's instant belongs to k
        counts = np.bincount(k[k < len(forms)], minlength=len(forms))
        out = np.maximum(out, counts)
    out[0] = 0
    return out


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink mission item: ``params`` are param1..param7 (x = latitude, y = longitude, z = altitude)."""

    command: int
    frame: int
    params: tuple
    autocontinue: bool = True


@dataclass(frozen=True)
class Mission:
    """A UAV's mission: ``home`` = (lat_deg, lon_deg, alt_m AMSL) and the items after home."""

    home: tuple
    items: tuple
    added_delay_s: float
    """Seconds of hold time added by rounding up to whole seconds (ArduPilot), summed over the mission."""


@dataclass(frozen=True)
class Timing:
    """When a fleet's missions run: shared by every UAV's mission of one export."""

    formation_times_s: tuple = ()
    """The plan's instants of the formations (plan clock; formation 0 first): when each is formed, or its UTC gate
    where the plan holds one (then its margin in ``gate_margins_s`` is 0)."""
    t_start_s: float = 0.0
    """The plan instant that is mission time 0."""
    start_utc_s: float | None = None
    """Seconds after midnight UTC at mission time 0 (ArduPilot): the start and every formation become absolute
    gates. None: relative waits only."""
    gate_margins_s: tuple | None = None
    """Per formation the slack before its gate (default :data:`GATE_MARGIN_S`)."""
    ground_z_m: float | None = None
    """The ground height: a UAV whose plan starts there (within
    :data:`~formation4d.avoidance.ground.GROUND_TOLERANCE_M`) with a vertical climb takes off in its mission
    (NAV_TAKEOFF flown from mission time 0), one whose plan ends there with a vertical descent lands (NAV_LAND).
    None: neither (every mission starts at its first waypoint and ends with a waypoint). With UTC gates the
    start gate is a NAV_DELAY before the NAV_TAKEOFF: the UAV waits on the ground and takes off at the start."""

    @property
    def gates(self) -> bool:
        return self.start_utc_s is not None

    @property
    def mission_forms_s(self) -> np.ndarray:
        """The formation instants in mission time."""
        return np.asarray(self.formation_times_s, dtype=float) - self.t_start_s


def rest_points(traj: Trajectory, tol_mps: float = 1e-9, tol_m: float = 1e-9):
    """Per UAV ``(t_s, xyz_m)``: the breakpoints at which the UAV is at rest (velocity zero from both sides),
    without the inner points of a hover (a hover keeps its first and last instants). Breakpoints of the shared
    grid, not of the UAV's merged segments: a stop-and-return (descend to a slot, climb again) is one parabola
    but still a rest point."""
    h = traj.durations_s[None, :, None]
    c = traj.coeffs
    v_right = np.linalg.norm(c[:, :, 1], axis=2)  # (N, K) at each piece's start
    v_left = np.linalg.norm(c[:, :, 1] + 2 * c[:, :, 2] * h + 3 * c[:, :, 3] * h**2, axis=2)  # at its end
    zero = np.zeros((traj.n_uavs, 1))
    v = np.maximum(np.concatenate([zero, v_left], axis=1), np.concatenate([v_right, zero], axis=1))
    pos = traj.at_breaks()
    out = []
    for i in range(traj.n_uavs):
        at_rest = v[i] <= tol_mps
        at_rest[0] = at_rest[-1] = True
        t, p = traj.times_s[at_rest], pos[i, at_rest]
        keep = np.ones(len(t), bool)
        if len(t) > 2:
            still = np.linalg.norm(np.diff(p, axis=0), axis=1) <= tol_m
            keep[1:-1] = ~(still[:-1] & still[1:])
        out.append((t[keep], p[keep]))
    return out


def leg_peaks(traj, rest, samples: int = 64):
    """Per UAV (K-1, 2): the largest horizontal and vertical speed of the exact motion ``traj`` on each leg between
    its rest points ``rest`` (:func:`rest_points`), sampled ``samples`` times a leg."""
    out = []
    for i, (t, _) in enumerate(rest):
        if len(t) < 2:
            out.append(np.zeros((0, 2)))
            continue
        u = np.linspace(0.0, 1.0, samples)
        ts = (t[:-1, None] + u[None, :] * np.diff(t)[:, None]).reshape(-1)
        one = Trajectory(traj.times_s, traj.coeffs[i : i + 1])  # this UAV only, not the whole fleet per UAV
        v = one.derivative_at(np.minimum(ts, traj.times_s[-1] - 1e-12), 1)[0].reshape(len(t) - 1, samples, 3)
        out.append(np.column_stack([np.linalg.norm(v[..., :2], axis=2).max(axis=1), np.abs(v[..., 2]).max(axis=1)]))
    return out


def _home(p, origin: Origin):
    lat, lon, alt = enu_to_geodetic(p, origin)
    home_lat, home_lon, _ = enu_to_geodetic(np.array([p[0, 0], p[0, 1], 0.0]), origin)
    return (lat, lon, alt), (float(home_lat), float(home_lon), float(origin.alt_m))


def _speed(kind, v):
    return [MAV.CMD_DO_CHANGE_SPEED, MAV.FRAME_MISSION, [float(kind), float(v), -1.0, 0.0, 0.0, 0.0, 0.0]]


def build_mission(t_s, xyz_m, origin: Origin, firmware: str = "px4", t_start_s: float = 0.0) -> Mission:
    """The mission for one UAV's waypoints ``t_s`` (K,), ``xyz_m`` (K, 3); mission time zero is ``t_start_s``."""
    fw = firmware_rules(firmware)
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(xyz_m, dtype=float)
    (lat, lon, alt), home = _home(p, origin)

    def wp(k, hold):
        return [
            MAV.CMD_NAV_WAYPOINT,
            MAV.FRAME_GLOBAL_RELATIVE_ALT,
            [hold, 0.0, 0.0, fw.waypoint_yaw_deg(k == 0), float(lat[k]), float(lon[k]), float(alt[k])],
        ]

    items = [
        [
            MAV.CMD_NAV_TAKEOFF,
            MAV.FRAME_GLOBAL_RELATIVE_ALT,
            [0.0, 0.0, 0.0, 0.0, float(lat[0]), float(lon[0]), float(alt[0])],
        ]
    ]
    holds = [max(0.0, float(t[0] - t_start_s))]  # planned hold of the latest waypoint
    items.append(wp(0, 0.0))
    last_wp = len(items) - 1
    for k in range(1, len(t)):
        dt = float(t[k] - t[k - 1])
        d = p[k] - p[k - 1]
        dh = math.hypot(d[0], d[1])
        dz = float(d[2])
        if dh < MOVE_EPS_M and abs(dz) < MOVE_EPS_M:
            holds[-1] += dt
            continue
        if abs(dz) >= MOVE_EPS_M:
            kind = MAV.SPEED_TYPE_CLIMB_SPEED if dz > 0 else MAV.SPEED_TYPE_DESCENT_SPEED
            items.append(_speed(kind, abs(dz) / dt))
        if dh >= MOVE_EPS_M:
            items.append(_speed(MAV.SPEED_TYPE_GROUNDSPEED, dh / dt))
        items.append(wp(k, 0.0))
        holds.append(0.0)
        last_wp_k = len(items) - 1
        items[last_wp][2][0] = fw.hold_param(holds[-2])
        last_wp = last_wp_k
    items[last_wp][2][0] = fw.hold_param(holds[-1])
    added = sum(fw.hold_param(h) - h for h in holds)
    return Mission(home, tuple(MissionItem(c, f, tuple(pr)) for c, f, pr in items), float(added))


def formation_gates(formation_times_s, whole_seconds: bool, margins_s=None):
    """Mission departure instants of the formations: the plan's (``whole_seconds`` False) or, after formation
    0, each moved ``margins_s[k]`` (default :data:`GATE_MARGIN_S`) later and rounded up to a whole second after
    the start, the later ones shifted by what was added before them. Returns ``(gates, shifts)``: shift k
    applies to every instant from formation k's departure on."""
    gates, shifts, shift = [], [], 0.0
    for k, t in enumerate(formation_times_s):
        g = t + shift
        if whole_seconds:
            margin = 0.0 if k == 0 else (GATE_MARGIN_S if margins_s is None else float(margins_s[k]))
            g = whole_seconds_at_least(g + margin)
        shift = g - t
        gates.append(g)
        shifts.append(shift)
    return np.asarray(gates, dtype=float), np.asarray(shifts, dtype=float)


def mission_legs(rest_t, rest_p, peaks, fw: FirmwareParams, timing: Timing = Timing()):
    """The :class:`~.model.MissionLeg` list of one UAV (its rest points ``rest_t`` (K,), ``rest_p`` (K, 3), plan
    clock, and per leg k -> k+1 the planned peak horizontal and vertical speeds ``peaks`` (K-1, 2)), in mission
    time, with the waits that keep the plan's departures under the firmware model ``fw``; ``timing.gates`` turns
    formation instants into absolute (fleet-clock) waits. Returns ``(legs, start_hold_s, formation gates)``."""
    rules = fw.rules
    t = np.asarray(rest_t, dtype=float) - timing.t_start_s
    p = np.asarray(rest_p, dtype=float)
    forms = timing.mission_forms_s
    gates = timing.gates
    gate_t, shifts = formation_gates(forms, gates, timing.gate_margins_s)

    def shift_at(x):  # mission time of a plan instant at which the UAV leaves
        k = np.flatnonzero(forms <= x + 1e-9)
        return x + (shifts[k[-1]] if len(k) else 0.0)

    moves = [k for k in range(1, len(t)) if np.linalg.norm(p[k] - p[k - 1]) >= MOVE_EPS_M]
    up_first, down_last = ground_moves(p, moves, timing.ground_z_m)
    legs = []
    cruise = fw.cruise_mps
    up, down = fw.up_mps, fw.down_mps
    for n, k in enumerate(moves):
        d = p[k] - p[k - 1]
        peak_h, peak_v = peaks[k - 1]
        kind = "takeoff" if (n == 0 and up_first) else "land" if (n == len(moves) - 1 and down_last) else "waypoint"
        if math.hypot(d[0], d[1]) >= MOVE_EPS_M:
            cruise = max(float(peak_h), rules.min_cruise_mps)
        # the take-off and the landing fly with their own speeds (params file), not a DO_CHANGE_SPEED
        if kind == "waypoint" and rules.speed_types is not None and abs(d[2]) >= MOVE_EPS_M:
            if d[2] > 0:
                up = max(float(peak_v), rules.min_cruise_mps)
            else:
                down = max(float(peak_v), rules.min_cruise_mps)
        depart = shift_at(t[k - 1])
        nxt = moves[n + 1] if n + 1 < len(moves) else None
        leave = shift_at(t[nxt - 1]) if nxt is not None else None
        acc = rules.acceptance_written_m
        leg = MissionLeg(tuple(p[k]), cruise, up, down, acc, kind=kind)
        reached = depart + accepted_after_s(leg_profiles(d, leg, fw), leg, fw)
        gate = None
        if gates and nxt is not None:  # the last formation at or before the departure gates it
            at = np.flatnonzero((forms >= t[k] - 1e-9) & (forms <= t[nxt - 1] + 1e-9))
            if len(at):
                gate = float(gate_t[at[-1]])
        hold = 0.0 if leave is None else leave - (gate if gate is not None else reached)
        turns = n == (1 if up_first else 0) and rules.waypoint_heading
        legs.append(MissionLeg(tuple(p[k]), cruise, up, down, acc, max(hold, 0.0), gate, turns, kind))
    start_hold = shift_at(t[moves[0] - 1]) - t[0] if moves else 0.0
    return legs, max(start_hold, 0.0), gate_t


def ground_moves(rest_p, moves, ground_z_m) -> tuple:
    """``(takes_off, lands)`` of one UAV's rest points ``rest_p`` and moving legs ``moves`` (indices of the rest
    point each ends at): its first move is a vertical climb from the ground (``ground_z_m``, None: never) at the
    start -- a UAV that first waits on the ground cannot say so in a mission (ArduPilot starts AUTO on the ground
    only with NAV_TAKEOFF first, ``ModeAuto::init``), so its take-off stays before mission time 0 as for an
    airborne start -- and its last a vertical descent onto the ground."""
    if ground_z_m is None or not moves:
        return False, False
    from ..avoidance.ground import GROUND_TOLERANCE_M

    p = np.asarray(rest_p, dtype=float)
    tol = ground_z_m + GROUND_TOLERANCE_M

    def vertical(a, b):
        return math.hypot(*(p[b, :2] - p[a, :2])) < MOVE_EPS_M

    k0, k1 = moves[0], moves[-1]
    up = k0 == 1 and p[0, 2] <= tol and p[1, 2] > tol and vertical(0, 1)
    down = p[k1, 2] <= tol and p[k1 - 1, 2] > tol and vertical(k1 - 1, k1) and (k1 != k0 or not up)
    return bool(up), bool(down)


def flown_mission(rest_t, rest_p, peaks, origin: Origin, fw: FirmwareParams, timing: Timing = Timing()) -> Mission:
    """The mission of one UAV of a smooth plan, encoded for ``fw.firmware`` (module docstring). A UTC start
    (``timing.start_utc_s``, a firmware with :attr:`~.facts.Firmware.utc_gates` only) turns the start and every
    formation into absolute gates."""
    rules = fw.rules
    gates = timing.gates
    if gates and not rules.utc_gates:
        raise InputError(
            "--start-time needs --firmware ardupilot: PX4 has no mission item that waits until a time "
            "of day (its NAV_DELAY takes relative seconds only)"
        )
    p = np.asarray(rest_p, dtype=float)
    legs, start_hold, _ = mission_legs(rest_t, p, peaks, fw, timing)
    (lat, lon, alt), home = _home(p, origin)
    geo = {tuple(np.round(q, 9)): (float(a), float(b), float(c)) for q, a, b, c in zip(p, lat, lon, alt)}

    def where(q):
        return geo[tuple(np.round(np.asarray(q, float), 9))]

    def delay(seconds):
        return [MAV.CMD_NAV_DELAY, MAV.FRAME_MISSION, [max(float(seconds), 0.001), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]

    def utc_gate(mission_s):
        tod = (timing.start_utc_s + mission_s) % 86400.0
        h, rem = divmod(int(round(tod)), 3600)
        return [MAV.CMD_NAV_DELAY, MAV.FRAME_MISSION, [-1.0, float(h), float(rem // 60), float(rem % 60), 0, 0, 0]]

    def waypoint(at, hold_s, acceptance_m, first, start_gate=True):
        """The NAV_WAYPOINT and the waits after it: its own hold (PX4) or NAV_DELAYs (ArduPilot); the first
        waypoint of a gated mission that did not take off from its gate (``start_gate``) holds the start gate."""
        if rules.hold_in_waypoint:
            return [
                [
                    MAV.CMD_NAV_WAYPOINT,
                    MAV.FRAME_GLOBAL_RELATIVE_ALT,
                    [max(hold_s, rules.min_hold_s), acceptance_m, 0.0, rules.waypoint_yaw_deg(first), *at],
                ]
            ]
        out = [[MAV.CMD_NAV_WAYPOINT, MAV.FRAME_GLOBAL_RELATIVE_ALT, [0.0, 0.0, 0.0, 0.0, *at]]]
        if first and gates and start_gate:
            out.append(utc_gate(0.0))
            return out + ([delay(hold_s)] if hold_s > 0 else [])
        return out + [delay(hold_s)]

    def gated(leg):
        """A waypoint that waits for its formation's UTC gate, then for its relative wait (ArduPilot)."""
        at = where(leg.target_m)
        out = [[MAV.CMD_NAV_WAYPOINT, MAV.FRAME_GLOBAL_RELATIVE_ALT, [0.0, 0.0, 0.0, 0.0, *at]]]
        out.append(utc_gate(leg.gate_s))
        return out + ([delay(leg.hold_s)] if leg.hold_s > 0 else [])

    if legs and legs[0].kind == "takeoff":  # NAV_TAKEOFF to the top of the planned climb, its waypoint there
        top = where(legs[0].target_m)
        # with UTC gates the start gate comes first, on the ground: ArduPilot starts AUTO on the ground when the
        # first navigation command is a take-off, and AP_Mission::starts_with_takeoff_cmd skips NAV_DELAYs
        items = [utc_gate(0.0)] if gates else []
        items.append([MAV.CMD_NAV_TAKEOFF, MAV.FRAME_GLOBAL_RELATIVE_ALT, [0.0, 0.0, 0.0, 0.0, *top]])
        if legs[0].gate_s is not None:
            items += gated(legs[0])
        else:
            items += waypoint(top, legs[0].hold_s, legs[0].acceptance_m, True, start_gate=False)
        legs = legs[1:]
    else:
        first = (float(lat[0]), float(lon[0]), float(alt[0]))
        items = [[MAV.CMD_NAV_TAKEOFF, MAV.FRAME_GLOBAL_RELATIVE_ALT, [0.0, 0.0, 0.0, 0.0, *first]]]
        items += waypoint(first, start_hold, rules.acceptance_written_m, True)
    prev = None
    for leg in legs:
        if leg.kind == "land":  # straight down at the land speed, done at the ground
            at = where(leg.target_m)
            items.append(
                [MAV.CMD_NAV_LAND, MAV.FRAME_GLOBAL_RELATIVE_ALT, [0.0, 0.0, 0.0, rules.waypoint_yaw_deg(False), *at]]
            )
            continue
        cruise = (leg.cruise_mps, leg.up_mps, leg.down_mps)
        if prev is None or cruise[0] != prev[0]:
            items.append(_speed(MAV.SPEED_TYPE_GROUNDSPEED, cruise[0]))
        if rules.speed_types is not None:
            if prev is None or cruise[1] != prev[1]:
                items.append(_speed(MAV.SPEED_TYPE_CLIMB_SPEED, cruise[1]))
            if prev is None or cruise[2] != prev[2]:
                items.append(_speed(MAV.SPEED_TYPE_DESCENT_SPEED, cruise[2]))
        prev = cruise
        if leg.gate_s is not None:  # only with gates (ArduPilot): the gate, then the relative wait after it
            items += gated(leg)
        else:
            items += waypoint(where(leg.target_m), leg.hold_s, leg.acceptance_m, False)
    return Mission(home, tuple(MissionItem(c, f, tuple(pr)) for c, f, pr in items), 0.0)
