"""An independent replay of exported missions, written from ``docs/firmware.md`` alone.

Deliberately imports nothing from ``formation4d.missions``, ``formation4d.simulate`` or ``formation4d.export``:
it reads the files a ground station would upload -- ``export/<firmware>/wpl/*.waypoints`` through pymavlink's
``mavwp.MAVWPLoader`` or ``export/<firmware>/qgc/*.plan`` as JSON -- plus ``export/<firmware>/missions.json``
(origin, UTC start, formation instants) and ``export/<firmware>/<firmware>.params`` (the limits the vehicle is
told to fly with), and
flies every UAV's mission the way docs/firmware.md says each firmware reads it.

What is modelled (docs/firmware.md section in brackets):

* **Positions.** Items are ``MAV_FRAME_GLOBAL_RELATIVE_ALT``: latitude, longitude, metres above home; home AMSL
  is the origin's altitude (missions.json ``origin``). Converted to the plan's ENU frame with ``pymap3d``.
* **Legs.** A straight line from one NAV_WAYPOINT to the next, rest to rest, with a *trapezoidal* speed profile
  along the line whose speed and acceleration are the largest with the horizontal part within the xy limit and
  the vertical part within the up/down limit (ArduPilot ``kinematic_limit``; PX4 releases before PR #27607
  scale the velocity vector along the line) [Q4]. **Jerk is ignored on purpose**: an independent simplification
  (the exporter's model uses S-curves), so a disagreement between the two shows how much jerk matters. Every
  waypoint must be a stopping one, or :class:`NotImplementedError` is raised (corner blending is not modelled):
  PX4 stops when the hold time is > FLT_EPSILON or a NAV_DELAY follows [Q5]; ArduPilot stops when the hold is
  > 0 or the next *nav* command is not a WAYPOINT (a NAV_DELAY is not a fly-through successor) [Q5].
* **Speeds** [Q3, Q4]. PX4: DO_CHANGE_SPEED param2 > 0 sets the horizontal cruise whatever param1 says, capped at
  ``MPC_XY_VEL_MAX``; param2 <= 0 resets to ``MPC_XY_CRUISE``; vertical from ``MPC_Z_V_AUTO_UP/DN``, accelerations
  ``MPC_ACC_HOR``, ``MPC_ACC_UP_MAX`` / ``MPC_ACC_DOWN_MAX``. PX4 scales only the xy part when the xy limit is
  below 0.5 m/s (``clampToXYNorm`` accuracy): not modelled, raises. ArduPilot: types 0/1 horizontal (ignored
  below 10 cm/s), 2 climb, 3 descent, only for param2 > 0; limits from ``WPNAV_SPEED``, ``WPNAV_SPEED_UP``,
  ``WPNAV_SPEED_DN``, ``WPNAV_ACCEL``, ``WPNAV_ACCEL_Z`` (cm). Every change lasts for the following legs. All the
  DO items before a waypoint apply to the leg to it (ArduPilot starts the 2nd and 3rd one a loop later: ignored).
* **Acceptance and holds** [Q1]. PX4: reached inside param2 (when > FLT_EPSILON, else ``NAV_ACC_RAD``)
  horizontally and ``NAV_MC_ALT_RAD`` vertically -- found exactly on the trapezoid; the hold (param1 float s,
  negative -> 0) runs from that instant. The next leg starts when the hold has run out *and* the UAV has stopped
  (simplification: a hold that ends while still braking does not blend into the next leg; counted in
  :attr:`Flight.early_holds`). ArduPilot: reached at the leg's end (S-curve finished, no tracking error), hold
  ``int(param1)`` whole seconds.
* **NAV_DELAY** [Q2]. PX4: param1 > 0 relative seconds (float), params 2-4 ignored. ArduPilot: param1 > 0
  relative, millisecond resolution (``seconds * 1000`` to ``uint32``); param1 <= 0 an absolute UTC time of day
  from hour/min/sec (-1 = ignore), computed once when the item starts, as ``AP_RTC::get_time_utc`` does: *a time
  already passed rolls over* to the next day (hour given), hour (minute first) or minute (second first); all
  -1 -> no wait. UTC = missions.json ``start_time_utc_s`` + fleet time.
* **Clocks** [Q6]. Fleet time 0 is the show's start (the UTC start time when there is one). Each UAV's mission
  starts at its own offset on the fleet clock, at its first waypoint (the take-off is not modelled: mission time
  0 = at the first waypoint, which is reached at once). Relative waits run on the UAV's own mission; absolute
  gates on the shared UTC clock.

* **Take-off and landing** (docs/firmware.md, take-off and landing). A UAV listed in missions.json
  ``takeoff_uavs`` stands on the ground (relative altitude 0 below its NAV_TAKEOFF) at mission time 0: NAV_TAKEOFF
  climbs straight up to its altitude, at least the firmware's minimum (PX4 ``MIS_TAKEOFF_ALT`` 2.5 m,
  ArduPilot 1 m), PX4 at ``MPC_TKO_SPEED`` with the vertical acceleration at most ``MPC_TKO_SPEED /
  MPC_TKO_RAMP_T`` (``FlightTaskAuto::_updateTrajConstraints``), ArduPilot with ``WPNAV_SPEED_UP`` /
  ``WPNAV_ACCEL_Z`` (``_AutoTakeoff::run``); a NAV_WAYPOINT at the take-off's position is where it ends (its
  hold and radius). NAV_DELAYs before that NAV_TAKEOFF are waited for on the ground, in order (ArduPilot's start
  gate: a landed vehicle takes AUTO when the first navigation command is a take-off, and
  ``AP_Mission::starts_with_takeoff_cmd`` skips NAV_DELAYs looking for it). NAV_LAND descends straight down
  to its position, PX4 at ``MPC_LAND_SPEED`` (which must equal
  ``MPC_Z_V_AUTO_DN`` here: between MPC_LAND_ALT2 and ALT1 the speed is blended, not modelled, raises), ArduPilot
  at ``LAND_SPEED`` below ``LAND_ALT_LOW`` (``Mode::land_run_vertical_control``; a landing that starts above it
  is sqrt-controlled towards it: not modelled, raises),
  as a rest-to-rest trapezoid (the touchdown at speed is not modelled) reached at its end. Other UAVs: the
  take-off happens before mission time 0 and is not modelled.

Not modelled: the take-off of an airborne start, spool-up, yaw (PX4 missions hold one heading: param4 NaN at the
first waypoint, then the mission heading, with MIS_YAW_TMT > 0 so a heading never gates a waypoint; ArduPilot
WP_YAW_BEHAVIOR 0), wind and tracking error, corner blending, jerk and snap.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pymap3d
from pymavlink import mavwp
from scipy.spatial import cKDTree

FLT_EPSILON = 1.1920929e-07
NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND, NAV_DELAY, DO_CHANGE_SPEED = 16, 22, 21, 93, 178
TAKEOFF_MIN_M = {"px4": 2.5, "ardupilot": 1.0}  # MIS_TAKEOFF_ALT default; ModeAuto::takeoff_start
NAV_COMMANDS = {16, 17, 18, 19, 20, 21, 22, 82, 93, 94}  # nav (position/delay) commands in the mission list
DAY_S = 86400.0

# firmware defaults, from docs/firmware.md (Q4) (used when the .params file does not set a value)
PX4_DEFAULTS = {
    "MPC_XY_CRUISE": 5.0,
    "MPC_XY_VEL_MAX": 12.0,
    "MPC_Z_V_AUTO_UP": 3.0,
    "MPC_Z_V_AUTO_DN": 1.5,
    "MPC_ACC_HOR": 3.0,
    "MPC_ACC_UP_MAX": 4.0,
    "MPC_ACC_DOWN_MAX": 3.0,
    "NAV_ACC_RAD": 2.0,
    "NAV_MC_ALT_RAD": 0.8,
    "MPC_JERK_AUTO": 4.0,
    "MPC_TKO_SPEED": 1.5,
    "MPC_TKO_RAMP_T": 0.0,
    "MPC_LAND_SPEED": 0.7,
}
AP_DEFAULTS = {
    "WPNAV_SPEED": 1000.0,
    "WPNAV_SPEED_UP": 250.0,
    "WPNAV_SPEED_DN": 150.0,
    "WPNAV_ACCEL": 250.0,
    "WPNAV_ACCEL_Z": 100.0,
    "WPNAV_RADIUS": 200.0,
    "WPNAV_JERK": 1.0,
    "LAND_SPEED": 50.0,
    "LAND_ALT_LOW": 1000.0,
}


def read_params_file(path) -> dict:
    """``{NAME: value}`` of a QGroundControl / Mission Planner ``.params`` file (``1\\t1\\tNAME\\tVALUE\\t9``)."""
    out = {}
    for ln in Path(path).read_text(encoding="utf-8").splitlines():
        if not ln.strip() or ln.startswith("#"):
            continue
        f = ln.split("\t")
        if len(f) != 5 or f[0] != "1" or f[1] != "1" or f[4] not in ("2", "4", "6", "9"):  # INT8, INT16, INT32, REAL32
            raise ValueError(f"{path}: not a QGC parameter line: {ln!r}")
        out[f[2]] = float(f[3])
    return out


@dataclass(frozen=True)
class Limits:
    """The limits one firmware flies with, SI units."""

    firmware: str
    cruise: float
    max_xy: float
    up: float
    down: float
    acc_xy: float
    acc_up: float
    acc_down: float
    acc_radius: float
    """PX4 NAV_ACC_RAD (used when param2 is 0); ArduPilot WPNAV_RADIUS (reached at the leg's end anyway)."""
    alt_radius: float
    """PX4 NAV_MC_ALT_RAD."""
    jerk: float = math.inf
    """PX4 MPC_JERK_AUTO / ArduPilot WPNAV_JERK: read, *not flown* (see :attr:`Flight.jerk_lead_s`)."""
    tko_speed: float = math.nan
    tko_acc: float = math.nan
    land_speed: float = math.nan
    land_alt_low: float = math.inf
    """ArduPilot LAND_ALT_LOW (m): NAV_LAND descends at LAND_SPEED below it."""


def limits_from_params(firmware: str, params: dict) -> Limits:
    if firmware == "px4":
        p = {**PX4_DEFAULTS, **params}
        return Limits(
            "px4",
            p["MPC_XY_CRUISE"],
            p["MPC_XY_VEL_MAX"],
            p["MPC_Z_V_AUTO_UP"],
            p["MPC_Z_V_AUTO_DN"],
            p["MPC_ACC_HOR"],
            p["MPC_ACC_UP_MAX"],
            p["MPC_ACC_DOWN_MAX"],
            p["NAV_ACC_RAD"],
            p["NAV_MC_ALT_RAD"],
            p["MPC_JERK_AUTO"],
            p["MPC_TKO_SPEED"],
            min(p["MPC_ACC_UP_MAX"], p["MPC_TKO_SPEED"] / p["MPC_TKO_RAMP_T"])
            if p["MPC_TKO_RAMP_T"] > 0
            else p["MPC_ACC_UP_MAX"],
            p["MPC_LAND_SPEED"],
        )
    if firmware == "ardupilot":
        p = {**AP_DEFAULTS, **params}
        return Limits(
            "ardupilot",
            p["WPNAV_SPEED"] / 100,
            math.inf,
            p["WPNAV_SPEED_UP"] / 100,
            p["WPNAV_SPEED_DN"] / 100,
            p["WPNAV_ACCEL"] / 100,
            p["WPNAV_ACCEL_Z"] / 100,
            p["WPNAV_ACCEL_Z"] / 100,
            p["WPNAV_RADIUS"] / 100,
            0.0,
            p["WPNAV_JERK"],
            p["WPNAV_SPEED_UP"] / 100,
            p["WPNAV_ACCEL_Z"] / 100,
            p["LAND_SPEED"] / 100,
            max(p["LAND_ALT_LOW"], 100.0) / 100,
        )
    raise ValueError(f"unknown firmware {firmware!r}")


# ---- reading missions --------------------------------------------------------------------------------------
def read_waypoints_file(path):
    """``(home, items)`` of a ``QGC WPL 110`` file through pymavlink; an item is ``(command, frame, [p1..p7])``
    (p5, p6, p7 = x, y, z)."""
    loader = mavwp.MAVWPLoader()
    n = loader.load(str(path))
    wps = [loader.wp(i) for i in range(n)]
    conv = [
        (
            int(w.command),
            int(w.frame),
            [float(w.param1), float(w.param2), float(w.param3), float(w.param4), float(w.x), float(w.y), float(w.z)],
        )
        for w in wps
    ]
    return conv[0], conv[1:]


def read_plan_file(path):
    """``(home, items)`` of a QGroundControl ``.plan`` (null params read as NaN)."""
    m = json.loads(Path(path).read_text(encoding="utf-8"))["mission"]
    items = [
        (int(it["command"]), int(it["frame"]), [math.nan if v is None else float(v) for v in it["params"]])
        for it in m["items"]
    ]
    h = m["plannedHomePosition"]
    return (NAV_WAYPOINT, 0, [0, 0, 0, 0, float(h[0]), float(h[1]), float(h[2])]), items


@dataclass
class Step:
    """One NAV_WAYPOINT with what the firmware does there."""

    target: np.ndarray
    vxy: float
    vup: float
    vdown: float
    radius: float
    """PX4 horizontal acceptance radius in force (ArduPilot: unused)."""
    hold_s: float
    waits: list = field(default_factory=list)
    """Following NAV_DELAYs: ``("rel", seconds)`` or ``("utc", hour, minute, second)``."""
    item_index: int = -1
    kind: str = "waypoint"
    """``takeoff`` (climbs with the take-off limits), ``land`` (reached at its end) or ``waypoint``."""
    acc_up: float | None = None
    """The climb acceleration of this leg when not the firmware's (the take-off's)."""


def parse_mission(items, lim: Limits, to_enu, landed: bool = False):
    """The NAV_WAYPOINTs of one mission as :class:`Step` s (the first one is the start); ``landed``: it starts on
    the ground and its NAV_TAKEOFF is flown (module docstring)."""
    fw = lim.firmware
    vxy, vup, vdown = lim.cruise, lim.up, lim.down
    steps = []
    climbing = False  # the take-off step, until the waypoint at its top
    before = []  # NAV_DELAYs before a flown take-off: waited for on the ground
    for idx, (cmd, frame, p) in enumerate(items):
        if cmd == NAV_TAKEOFF:
            if landed and not steps:
                ground = np.array(to_enu(p[4], p[5], 0.0))
                top = np.array(to_enu(p[4], p[5], max(p[6], TAKEOFF_MIN_M[fw])))
                steps.append(Step(ground, vxy, vup, vdown, 0.0, 0.0, before, idx))
                radius = lim.alt_radius if fw == "px4" else 0.0
                steps.append(Step(top, vxy, lim.tko_speed, vdown, radius, 0.0, [], idx, "takeoff", lim.tko_acc))
                climbing = True
            continue
        if cmd == NAV_LAND:
            if fw == "px4" and abs(lim.land_speed - lim.down) > 1e-9:
                raise NotImplementedError("PX4 MPC_LAND_SPEED != MPC_Z_V_AUTO_DN: the blended land speed")
            if fw == "ardupilot" and steps[-1].target[2] > lim.land_alt_low + 1e-6:
                raise NotImplementedError("ArduPilot NAV_LAND above LAND_ALT_LOW: the sqrt-controlled descent")
            steps.append(Step(np.array(to_enu(p[4], p[5], p[6])), vxy, vup, lim.land_speed, 0.0, 0.0, [], idx, "land"))
            climbing = False
            continue
        if cmd == DO_CHANGE_SPEED:
            speed = p[1]
            if fw == "px4":  # any speed type: horizontal cruise, capped at MPC_XY_VEL_MAX; <= 0 resets
                vxy = min(speed, lim.max_xy) if speed > FLT_EPSILON else lim.cruise
            elif speed > 0:
                kind = int(p[0])
                if kind in (0, 1) and speed * 100 >= 10:
                    vxy = speed
                elif kind == 2:
                    vup = speed
                elif kind == 3:
                    vdown = speed
        elif cmd == NAV_WAYPOINT:
            if frame != 3:
                raise NotImplementedError(f"item {idx}: frame {frame} (only GLOBAL_RELATIVE_ALT modelled)")
            at = np.array(to_enu(p[4], p[5], p[6]))
            if climbing and np.linalg.norm(at - steps[-1].target) < 0.01:  # the take-off's waypoint
                climbing = False
                st = steps[-1]
                if fw == "px4":
                    st.hold_s = max(p[0], 0.0)
                    st.radius = p[1] if (math.isfinite(p[1]) and p[1] > FLT_EPSILON) else lim.acc_radius
                else:
                    st.hold_s = float(int(p[0]))
                st.item_index = idx
                continue
            climbing = False
            if fw == "px4":
                hold = max(p[0], 0.0)  # float seconds
                radius = p[1] if (math.isfinite(p[1]) and p[1] > FLT_EPSILON) else lim.acc_radius
            else:
                if p[0] < 0:
                    raise NotImplementedError(f"item {idx}: negative hold (undefined float->uint16 in ArduPilot)")
                hold = float(int(p[0]))  # uint16 whole seconds
                radius = lim.acc_radius
            steps.append(Step(np.array(to_enu(p[4], p[5], p[6])), vxy, vup, vdown, radius, hold, [], idx))
        elif cmd == NAV_DELAY:
            if frame != 2:
                raise NotImplementedError(f"item {idx}: NAV_DELAY must be MAV_FRAME_MISSION")
            if not steps and not landed:
                raise NotImplementedError(f"item {idx}: NAV_DELAY before the first waypoint")
            waits = steps[-1].waits if steps else before  # before the take-off: on the ground
            if fw == "px4":
                waits.append(("rel", max(p[0], 0.0)))  # params 2-4 never read
            elif p[0] > 0:
                waits.append(("rel", math.floor(p[0] * 1000.0) / 1000.0))
            else:
                waits.append(("utc", int(p[1]), int(p[2]), int(p[3])))
        elif cmd in NAV_COMMANDS:
            raise NotImplementedError(f"item {idx}: nav command {cmd} not modelled")
    # every waypoint must stop the vehicle (rest-to-rest legs)
    for k, s in enumerate(steps[1:-1], start=1):
        nxt_nav = next((c for c, _, _ in items[s.item_index + 1 :] if c in NAV_COMMANDS), None)
        if fw == "px4":
            stops = s.hold_s > FLT_EPSILON or bool(s.waits)
        else:
            stops = s.hold_s > 0 or nxt_nav != NAV_WAYPOINT
        if not stops:
            raise NotImplementedError(f"waypoint {k} (item {s.item_index}) is flown through: corners not modelled")
    return steps


# ---- one leg ------------------------------------------------------------------------------------------------
def leg_kinematics(delta, step: Step, lim: Limits):
    """``(length, unit, peak speed, acceleration, duration)`` of the rest-to-rest trapezoid of one leg."""
    length = float(np.linalg.norm(delta))
    if length < 1e-9:
        return 0.0, np.zeros(3), 0.0, 1.0, 0.0
    u = np.asarray(delta, float) / length
    h, z = math.hypot(u[0], u[1]), abs(u[2])
    vz = step.vup if delta[2] > 0 else step.vdown
    az = (lim.acc_up if step.acc_up is None else step.acc_up) if delta[2] > 0 else lim.acc_down
    vxy = min(step.vxy, lim.max_xy)
    if lim.firmware == "px4" and h > 1e-9 and vxy < 0.5:
        raise NotImplementedError("PX4 xy limit below 0.5 m/s scales only the xy part: not modelled")
    v = min(vxy / h if h > 1e-12 else math.inf, vz / z if z > 1e-12 else math.inf)
    a = min(lim.acc_xy / h if h > 1e-12 else math.inf, az / z if z > 1e-12 else math.inf)
    v = min(v, math.sqrt(a * length))  # triangle when the line is too short to reach the speed
    duration = length / v + v / a
    return length, u, v, a, duration


def trapezoid_s(tau, length, v, a):
    """Distance along the leg ``tau`` s after its start (vectorised)."""
    tau = np.asarray(tau, float)
    t1 = v / a
    T = length / v + t1
    s = np.where(
        tau < t1,
        0.5 * a * tau**2,
        np.where(tau < T - t1, 0.5 * a * t1**2 + v * (tau - t1), length - 0.5 * a * (T - tau) ** 2),
    )
    return np.clip(np.where(tau <= 0, 0.0, np.where(tau >= T, length, s)), 0.0, length)


def trapezoid_time_at(s_target, length, v, a):
    """When the trapezoid has covered ``s_target`` (closed form)."""
    if s_target <= 0:
        return 0.0
    t1 = v / a
    d1 = 0.5 * a * t1**2
    T = length / v + t1
    if s_target <= d1:
        return math.sqrt(2 * s_target / a)
    if s_target <= length - d1:
        return t1 + (s_target - d1) / v
    return T - math.sqrt(max(2 * (length - s_target) / a, 0.0))


# ---- one UAV ------------------------------------------------------------------------------------------------
@dataclass
class Flight:
    """One UAV's replayed mission (fleet clock)."""

    targets: np.ndarray
    """(W, 3) the waypoints, the start first."""
    depart: np.ndarray
    """(W,) when the UAV leaves each waypoint (nan for the last)."""
    arrive: np.ndarray
    """(W,) when the UAV comes to rest on each waypoint (the start: the mission's start)."""
    accept: np.ndarray
    """(W,) when the firmware counts each waypoint reached."""
    legs: np.ndarray
    """(W-1, 4) per leg into waypoint k+1: length, peak speed, acceleration, duration."""
    units: np.ndarray
    jerk_lead_s: np.ndarray = None
    """(W,) per departure: the sum of a/j (along-track acceleration over along-track jerk) over the legs flown
    since the mission's start or its last absolute gate. A jerk-limited S-curve takes a/j longer than this
    replay's trapezoid, so a mission whose waits were computed for S-curves (as our exporter does) leaves up to
    this much *earlier* in this jerk-free replay than the plan says."""
    early_holds: int = 0
    """PX4 waypoints whose hold ran out while the UAV was still braking (next leg waits for rest)."""
    missed_gates: int = 0
    """ArduPilot UTC gates reached after their time of day: each waits a whole period (a day when the hour is
    given) before the UAV flies on, as ``AP_RTC::get_time_utc`` rolls a passed time over."""

    def positions(self, t) -> np.ndarray:
        """(T, 3) positions at fleet times ``t``."""
        t = np.asarray(t, float)
        out = np.repeat(self.targets[:1], len(t), axis=0)
        for k in range(len(self.legs)):
            t0 = self.depart[k]
            m = t >= t0
            if not m.any():
                break
            length, v, a, _ = self.legs[k]
            s = trapezoid_s(t[m] - t0, length, v, a) if length > 0 else np.zeros(int(m.sum()))
            out[m] = self.targets[k] + s[:, None] * self.units[k]
        return out

    def pieces(self):
        """``(starts, c0, c1, c2)``: the motion as pieces of quadratics, position ``c0 + c1 tau + c2 tau^2`` at
        ``tau`` s after ``starts[k]`` until ``starts[k + 1]`` (the last one for ever; before ``starts[0]`` it is at
        ``c0[0]``): per leg its trapezoid's acceleration, cruise and braking, then the rest at its end."""
        starts, c0, c1, c2 = [-math.inf], [self.targets[0]], [np.zeros(3)], [np.zeros(3)]
        z = np.zeros(3)
        for k, (length, v, a, dur) in enumerate(self.legs):
            if length <= 0:
                continue
            t0, p0, u = float(self.depart[k]), self.targets[k], self.units[k]
            t1 = v / a
            d1 = 0.5 * a * t1 * t1
            for ts, q0, q1, q2 in (
                (t0, p0, z, 0.5 * a * u),
                (t0 + t1, p0 + d1 * u, v * u, z),
                (t0 + dur - t1, p0 + (length - d1) * u, v * u, -0.5 * a * u),
                (t0 + dur, self.targets[k + 1], z, z),
            ):
                if ts <= starts[-1]:  # a triangle's empty cruise
                    starts[-1], c0[-1], c1[-1], c2[-1] = ts, q0, q1, q2
                else:
                    starts.append(ts), c0.append(q0), c1.append(q1), c2.append(q2)
        return np.asarray(starts), np.asarray(c0, float), np.asarray(c1, float), np.asarray(c2, float)


def utc_gates_s(steps, start_utc_s: float) -> list:
    """Every UTC ``NAV_DELAY`` a mission's parsed ``steps`` hold, in order, as seconds after ``start_utc_s``."""
    return [
        h * 3600 + m * 60 + s - start_utc_s
        for st in steps
        for kind, *hms in st.waits
        if kind == "utc"
        for h, m, s in [hms]
    ]


def _utc_wait(now_fleet_s, start_utc_s, h, m, s):
    """ArduPilot ``get_time_utc``: seconds from now until hour:min:sec (-1 = ignore), rolling over if passed."""
    return _utc_gate(now_fleet_s, start_utc_s, h, m, s)[0]


def _utc_gate(now_fleet_s, start_utc_s, h, m, s):
    """``(wait, passed)``: :func:`_utc_wait` and whether the time of day had already passed in its period (the
    wait then is the roll-over: the rest of the period)."""
    if h != -1:
        period, target = DAY_S, h * 3600 + max(m, 0) * 60 + max(s, 0)
    elif m != -1:
        period, target = 3600.0, m * 60 + max(s, 0)
    elif s != -1:
        period, target = 60.0, float(s)
    else:
        return 0.0, False
    now = (start_utc_s + now_fleet_s) % period
    now = math.floor(now * 1000.0 + 1e-6) / 1000.0  # the RTC in ms
    delay = (target - now) % period
    delay = 0.0 if abs(delay - period) < 1e-9 else delay
    return delay, target < now - 1e-9


def fly(steps, lim: Limits, start_s: float, start_utc_s=None) -> Flight:
    """Replay one mission that starts at fleet time ``start_s`` (module docstring)."""
    n = len(steps)
    targets = np.array([s.target for s in steps])
    depart = np.full(n, np.nan)
    arrive = np.zeros(n)
    accept = np.zeros(n)
    legs = np.zeros((max(n - 1, 0), 4))
    units = np.zeros((max(n - 1, 0), 3))
    early = missed = 0
    lead = np.zeros(n)
    lag = 0.0
    t = float(start_s)
    arrive[0] = accept[0] = t
    for k in range(n):
        st = steps[k]
        if k > 0:  # fly the leg from waypoint k-1, which the UAV left at t
            length, u, v, a, dur = leg_kinematics(st.target - steps[k - 1].target, st, lim)
            legs[k - 1] = (length, v, a, dur)
            units[k - 1] = u
            if length > 0 and math.isfinite(lim.jerk):
                lag += a / (lim.jerk / max(math.hypot(u[0], u[1]), abs(u[2])))
            arrive[k] = t + dur
            if lim.firmware == "px4" and length > 0 and st.kind != "land":  # a landing ends at the ground
                hz = math.hypot(u[0], u[1])
                r = min(
                    st.radius / hz if hz > 1e-12 else math.inf,
                    lim.alt_radius / abs(u[2]) if abs(u[2]) > 1e-12 else math.inf,
                )
                accept[k] = t + trapezoid_time_at(length - r, length, v, a)
            else:
                accept[k] = arrive[k]
        if k == n - 1:
            break
        leave = accept[k] + st.hold_s  # hold timer from acceptance (AP: acceptance = rest)
        if leave < arrive[k] - 1e-9:
            early += 1
        leave = max(leave, arrive[k])
        for w in st.waits:  # NAV_DELAY items, one after the other
            if w[0] == "rel":
                leave += w[1]
            else:
                if start_utc_s is None:
                    raise ValueError("an absolute NAV_DELAY needs missions.json start_time_utc_s")
                wait, passed = _utc_gate(leave, start_utc_s, *w[1:])
                leave += wait
                missed += passed
                lag = 0.0  # on the fleet clock again
        depart[k] = leave
        lead[k] = lag
        t = leave
    return Flight(targets, depart, arrive, accept, legs, units, lead, early, missed)


# ---- a fleet ------------------------------------------------------------------------------------------------
@dataclass
class MissionSet:
    firmware: str
    limits: Limits
    meta: dict
    steps: list
    """Per UAV its :class:`Step` list."""
    plan: dict

    @property
    def n(self):
        return len(self.steps)


def load(plan_dir, fmt: str = "wpl", firmware: str | None = None) -> MissionSet:
    """Read an exported plan folder (``fmt`` ``wpl`` or ``plan``): the missions of ``firmware`` under
    ``export/<firmware>/`` (default: the only firmware exported)."""
    d = Path(plan_dir)
    if firmware is None:
        (found,) = [p.parent.name for p in (d / "export").glob("*/missions.json")]
        firmware = found
    exp = d / "export" / firmware
    meta = json.loads((exp / "missions.json").read_text(encoding="utf-8"))
    assert meta["firmware"] == firmware
    pfile = exp / f"{firmware}.params"
    lim = limits_from_params(firmware, read_params_file(pfile) if pfile.exists() else {})
    lat0, lon0, alt0 = meta["origin"]

    def to_enu(lat, lon, rel_alt):
        return pymap3d.geodetic2enu(lat, lon, alt0 + rel_alt, lat0, lon0, alt0)

    if fmt == "wpl":
        files = sorted((exp / "wpl").glob("uav_*.waypoints"))
        parsed = [read_waypoints_file(f) for f in files]
    else:
        files = sorted((exp / "qgc").glob("uav_*.plan"))
        parsed = [read_plan_file(f) for f in files]
    landed = set(meta.get("takeoff_uavs", []))
    steps = [parse_mission(items, lim, to_enu, k + 1 in landed) for k, (_, items) in enumerate(parsed)]
    plan = json.loads((d / "plan.json").read_text(encoding="utf-8")) if (d / "plan.json").exists() else {}
    return MissionSet(firmware, lim, meta, steps, plan)


def fly_items(items, firmware: str, params: dict, origin, start_s: float = 0.0, start_utc_s=None) -> Flight:
    """Replay one mission given as items (e.g. as MAVSDK imported them)."""
    lim = limits_from_params(firmware, params)
    lat0, lon0, alt0 = origin

    def to_enu(lat, lon, rel_alt):
        return pymap3d.geodetic2enu(lat, lon, alt0 + rel_alt, lat0, lon0, alt0)

    return fly(parse_mission(items, lim, to_enu), lim, start_s, start_utc_s)


@dataclass
class Run:
    flights: list
    offsets: np.ndarray
    min_separation_m: float
    pair: tuple
    t_min_s: float
    lateness_s: np.ndarray
    """Per formation k >= 1."""


def replay(ms: MissionSet, offsets_s) -> list:
    """Each UAV's :class:`Flight`, UAV i's mission started at fleet time ``offsets_s[i]``."""
    utc = ms.meta.get("start_time_utc_s")
    return [fly(s, ms.limits, float(o), utc) for s, o in zip(ms.steps, offsets_s)]


def positions(flights, t) -> np.ndarray:
    """(N, T, 3)."""
    return np.stack([f.positions(t) for f in flights])


def sample_times(flights, step_s: float = 0.05) -> np.ndarray:
    """A uniform grid of ``step_s`` over the whole show plus every departure, arrival and acceptance instant."""
    ev = np.concatenate([np.concatenate([f.depart[np.isfinite(f.depart)], f.arrive, f.accept]) for f in flights])
    t0, t1 = float(ev.min()), float(ev.max())
    return np.unique(np.concatenate([np.arange(t0, t1 + step_s, step_s), ev]))


def min_separation_sampled(flights, step_s: float = 0.05):
    """``(d_min, (uav_a, uav_b) 1-based, t)`` over :func:`sample_times` (a nearest-neighbour query per instant):
    the slow oracle of :func:`min_separation`."""
    t = sample_times(flights, step_s)
    p = positions(flights, t)
    best = (math.inf, (0, 0), math.nan)
    for m in range(len(t)):
        d, j = cKDTree(p[:, m]).query(p[:, m], k=2)
        i = int(np.argmin(d[:, 1]))
        if d[i, 1] < best[0]:
            best = (float(d[i, 1]), tuple(sorted((i + 1, int(j[i, 1]) + 1))), float(t[m]))
    return best


class _Pieces:
    """Every UAV's :meth:`Flight.pieces` end to end (piece ``k`` of UAV ``i`` is ``first[i] + k``)."""

    def __init__(self, flights):
        parts = [f.pieces() for f in flights]
        self.count = np.array([len(q[0]) for q in parts])
        self.first = np.concatenate([[0], np.cumsum(self.count)[:-1]])
        self.starts = np.concatenate([q[0] for q in parts])
        last = self.first + self.count - 1
        self.ends = np.append(self.starts[1:], math.inf)
        self.ends[last] = math.inf
        self.c0, self.c1, self.c2 = (np.concatenate([q[m] for q in parts]) for m in (1, 2, 3))
        self.per_uav = [q[0] for q in parts]

    def index(self, i: int, t) -> np.ndarray:
        """The global piece index of UAV ``i`` at the instants ``t`` (the last piece starting at or before)."""
        return self.first[i] + np.searchsorted(self.per_uav[i], t, side="right") - 1

    def at(self, k, t) -> np.ndarray:
        tau = np.where(np.isfinite(self.starts[k]), t - self.starts[k], 0.0)[..., None]
        return self.c0[k] + tau * (self.c1[k] + tau * self.c2[k])


def _windows(flights, window_s: float) -> np.ndarray:
    """The broad phase's window edges: every interval in which some UAV flies, cut into pieces of at most
    ``window_s``; an interval in which every UAV rests is one window."""
    moving = sorted(
        (float(f.depart[k]), float(f.arrive[k + 1])) for f in flights for k in range(len(f.legs)) if f.legs[k][0] > 0
    )
    if not moving:
        return np.array([min(f.arrive[0] for f in flights)] * 2)
    merged = [list(moving[0])]
    for a, b in moving[1:]:
        if a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    edges = [np.linspace(a, b, max(int(math.ceil((b - a) / window_s)), 1) + 1) for a, b in merged]
    return np.unique(np.concatenate(edges))


def _quartic_min(A, B, C, L):
    """Per row ``(min over tau in [0, L] of |A + B tau + C tau^2|^2, argmin)``: the endpoints and the real parts
    of the roots of the derivative's cubic (clipped into [0, L]; a point of the interval is never below its
    minimum, so a complex root's real part costs nothing)."""
    k3 = 2.0 * np.einsum("ij,ij->i", C, C)
    k2 = 3.0 * np.einsum("ij,ij->i", B, C)
    k1 = np.einsum("ij,ij->i", B, B) + 2.0 * np.einsum("ij,ij->i", A, C)
    k0 = np.einsum("ij,ij->i", A, B)
    Ls = np.maximum(L, 1e-300)
    g3, g2, g1, g0 = k3 * Ls**3, k2 * Ls**2, k1 * Ls, k0  # in u = tau / L on [0, 1]
    scale = np.maximum.reduce([np.abs(g3), np.abs(g2), np.abs(g1), np.abs(g0)]) + 1e-300
    roots = np.full((len(A), 3), 0.0)
    cub = np.abs(g3) > 1e-9 * scale
    if cub.any():
        n = int(cub.sum())
        m = np.zeros((n, 3, 3))
        m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = -g2[cub] / g3[cub], -g1[cub] / g3[cub], -g0[cub] / g3[cub]
        m[:, 1, 0] = m[:, 2, 1] = 1.0
        roots[cub] = np.linalg.eigvals(m).real
    quad = ~cub & (np.abs(g2) > 1e-9 * scale)
    if quad.any():
        a, b, c = g2[quad], g1[quad], g0[quad]
        sq = np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))
        roots[quad, 0], roots[quad, 1] = (-b + sq) / (2 * a), (-b - sq) / (2 * a)
    lin = ~cub & ~quad & (np.abs(g1) > 1e-12 * scale)
    roots[lin, 0] = -g0[lin] / g1[lin]
    u = np.concatenate([np.zeros((len(A), 1)), np.ones((len(A), 1)), np.clip(roots, 0.0, 1.0)], axis=1)
    tau = u * L[:, None]
    r = A[:, None, :] + tau[..., None] * (B[:, None, :] + tau[..., None] * C[:, None, :])
    f = np.einsum("ijk,ijk->ij", r, r)
    best = np.argmin(f, axis=1)
    rows = np.arange(len(A))
    return f[rows, best], tau[rows, best]


def min_separation(flights, window_s: float = 0.5):
    """``(d_min, (uav_a, uav_b) 1-based, t)``, exact: the smallest distance of any two UAVs at any instant.

    Every UAV's motion is piecewise quadratic (:meth:`Flight.pieces`), along one straight line per leg with a
    monotone progress, so over a time window it stays inside the box of its positions at the window's ends and
    at its piece boundaries in between. Broad phase: an upper bound (the nearest neighbours at the window edges),
    then per window the pairs whose boxes come closer than it (a cKDTree over the box centres). Narrow phase:
    per candidate pair and window, on every sub-interval where both UAVs are on one piece each, the minimum of
    the quartic squared distance in closed form (:func:`_quartic_min`)."""
    n = len(flights)
    if n < 2:
        return math.inf, (0, 0), math.nan
    pc = _Pieces(flights)
    edges = _windows(flights, window_s)
    E, W = len(edges), len(edges) - 1
    kedge = np.stack([pc.index(i, edges) for i in range(n)])  # (n, E)
    pe = pc.at(kedge, edges[None, :])  # (n, E, 3)
    best = (math.inf, (0, 0), math.nan)
    for e in range(E):  # the upper bound, attained
        d, j = cKDTree(pe[:, e]).query(pe[:, e], k=2)
        i = int(np.argmin(d[:, 1]))
        if d[i, 1] < best[0]:
            best = (float(d[i, 1]), tuple(sorted((i + 1, int(j[i, 1]) + 1))), float(edges[e]))
    ub = best[0]
    if W == 0:
        return best
    lo = np.minimum(pe[:, :-1], pe[:, 1:])
    hi = np.maximum(pe[:, :-1], pe[:, 1:])
    for i in range(n):  # the piece boundaries inside each window
        st = pc.per_uav[i][1:]
        w = np.searchsorted(edges, st, side="right") - 1
        inside = (w >= 0) & (w < W) & (st > edges[np.clip(w, 0, W - 1)])
        if inside.any():
            q = pc.c0[pc.first[i] + 1 : pc.first[i] + pc.count[i]][inside]
            np.minimum.at(lo[i], w[inside], q)
            np.maximum.at(hi[i], w[inside], q)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    reach = 2.0 * np.linalg.norm(half, axis=2).max(axis=0)  # (W,)
    cand = []
    for w in range(W):
        pairs = cKDTree(centre[:, w]).query_pairs(ub + reach[w] + 1e-9, output_type="ndarray")
        if len(pairs) == 0:
            continue
        a, b = pairs[:, 0], pairs[:, 1]
        gap = np.maximum(np.abs(centre[a, w] - centre[b, w]) - half[a, w] - half[b, w], 0.0)
        keep = np.einsum("ij,ij->i", gap, gap) <= (ub + 1e-9) ** 2
        if keep.any():
            cand.append(np.column_stack([a[keep], b[keep], np.full(int(keep.sum()), w)]))
    if not cand:
        return best
    cand = np.concatenate(cand)
    ui, uj, Wc = cand[:, 0], cand[:, 1], cand[:, 2]
    ta, tb = edges[Wc], edges[Wc + 1]
    # each UAV's pieces overlapping its window: from the one at ta to the last starting before tb
    ka_i, ka_j = kedge[ui, Wc], kedge[uj, Wc]
    nb = np.stack([np.searchsorted(pc.per_uav[i], edges, side="left") - 1 + pc.first[i] for i in range(n)])
    ni = np.maximum(nb[ui, Wc + 1] - ka_i + 1, 1)
    nj = np.maximum(nb[uj, Wc + 1] - ka_j + 1, 1)
    combos = ni * nj
    row = np.repeat(np.arange(len(cand)), combos)
    local = np.arange(len(row)) - np.repeat(np.cumsum(combos) - combos, combos)
    pi = ka_i[row] + local // nj[row]
    pj = ka_j[row] + local % nj[row]
    s0 = np.maximum.reduce([ta[row], pc.starts[pi], pc.starts[pj]])
    s1 = np.minimum.reduce([tb[row], pc.ends[pi], pc.ends[pj]])
    ok = s1 >= s0
    row, pi, pj, s0, s1 = row[ok], pi[ok], pj[ok], s0[ok], s1[ok]

    def shifted(k):  # the piece's coefficients about s0
        dl = np.where(np.isfinite(pc.starts[k]), s0 - pc.starts[k], 0.0)[:, None]
        return pc.c0[k] + dl * (pc.c1[k] + dl * pc.c2[k]), pc.c1[k] + 2.0 * dl * pc.c2[k], pc.c2[k]

    (ai, bi, ci), (aj, bj, cj) = shifted(pi), shifted(pj)
    f, tau = _quartic_min(ai - aj, bi - bj, ci - cj, s1 - s0)
    m = int(np.argmin(f))
    d = math.sqrt(max(float(f[m]), 0.0))
    if d < best[0]:
        r = row[m]
        best = (d, (int(ui[r]) + 1, int(uj[r]) + 1), float(s0[m] + tau[m]))
    return best


def planned_formation_arrivals(meta) -> np.ndarray:
    """Per formation k: ``formation_arrivals_s`` when missions.json has it, else formation_times_s[k] moved by the
    whole-second rounding of the gate before it."""
    if "formation_arrivals_s" in meta:
        return np.asarray(meta["formation_arrivals_s"], float)
    ft = np.asarray(meta.get("formation_times_s", []), float)
    fd = np.asarray(meta.get("formation_departures_s", ft), float)
    shift = np.concatenate([[0.0], (fd - ft)[:-1]]) if len(ft) else ft
    return ft + shift


def formation_lateness(ms: MissionSet, flights) -> np.ndarray:
    """Per formation k >= 1: when the last UAV comes to rest on its slot, minus the planned instant."""
    forms = [np.asarray(f["slots"], float) for f in ms.plan["scenario"]["formations"]]
    assign = [np.arange(ms.n)] + [np.asarray(s["assignment"]["uav_to_slot"]) - 1 for s in ms.plan["stages"]]
    planned = planned_formation_arrivals(ms.meta)
    at = [0] * ms.n  # per UAV: the waypoint index of its previous formation
    late = []
    for k in range(1, len(forms)):
        reach = []
        for i, f in enumerate(flights):
            slot = forms[k][assign[k][i]]
            q = next((q for q in range(at[i], len(f.targets)) if np.linalg.norm(f.targets[q] - slot) < 0.01), None)
            if q is None:
                reach.append(math.inf)
                continue
            at[i] = q
            reach.append(f.arrive[q])
        late.append(max(reach) - planned[k])
    return np.asarray(late)


def run(ms: MissionSet, offsets_s) -> Run:
    flights = replay(ms, offsets_s)
    d, pair, t = min_separation(flights)
    return Run(flights, np.asarray(offsets_s), d, pair, t, formation_lateness(ms, flights))
