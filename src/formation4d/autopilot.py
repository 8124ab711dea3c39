"""How PX4 and ArduPilot Copter fly a waypoint mission: a documented multicopter model, in closed form.

Used twice: the mission exporter predicts when each firmware will accept a waypoint (to set hold times that
keep the plan's departure instants), and ``formation4d simulate`` replays exported missions through it. Every
rule is taken from the firmware's own source (cited per rule; repository paths relative to PX4/PX4-Autopilot and
ArduPilot/ardupilot):

* **A leg** is a straight line from where the UAV is to the next NAV_WAYPOINT, flown rest to rest when the
  waypoint stops the vehicle -- which every waypoint of our missions does (PX4: a hold time > 0 makes Navigator
  brake for the hold, ``mission_base.cpp`` ``brake_for_hold``; ArduPilot: a hold > 0 or a following NAV_DELAY
  ends the look-ahead, ``ArduCopter/mode_auto.cpp`` ``ModeAuto::set_next_wp``). Along the line the speed,
  acceleration and jerk are the largest whose horizontal and vertical parts stay within the firmware's limits
  (ArduPilot ``libraries/AP_Math/control.cpp`` ``kinematic_limit`` via ``SCurve::set_kinematic_limits``; PX4
  releases before PR #27607 scale the velocity vector along the line until both the xy and z limits hold,
  ``src/lib/motion_planning/PositionSmoothing.cpp`` with ``math::trajectory::clampToXYNorm/clampToZNorm``).
  The profile is the trapezoid, or the S-curve with the firmware's jerk limit (PX4 ``MPC_JERK_AUTO``, ArduPilot
  ``WPNAV_JERK``; ArduPilot's snap limit is not modelled).
* **Speeds.** PX4 applies DO_CHANGE_SPEED param2 as the horizontal cruise speed whatever param1's speed type
  (``src/modules/navigator/navigator_main.cpp``: "not differentiating ground and airspeed yet"), capped at
  ``MPC_XY_VEL_MAX`` (``FlightTaskAuto::_evaluateTriplets``); vertical speed is ``MPC_Z_V_AUTO_UP/DN`` and cannot
  be changed by a mission. When the xy limit and the xy part are both below 0.5 m/s, PX4 scales only the xy part
  (``clampToXYNorm`` accuracy 0.5): the model then flies the axes independently. ArduPilot honours types 0/1
  (horizontal), 2 (climb) and 3 (descent) (``ModeAuto::do_change_speed``); both keep the speed for later legs.
* **Acceptance.** PX4 counts a waypoint reached inside the acceptance radius -- param2 when > 0, else
  ``NAV_ACC_RAD`` -- horizontally and ``NAV_MC_ALT_RAD`` vertically, and starts the hold timer then, while the
  vehicle still brakes (``src/modules/navigator/mission_block.cpp`` ``is_mission_item_reached``); the model
  starts the hold at that instant and leaves at the later of the hold's end and the end of braking. ArduPilot
  ignores param2 and reaches a stopping waypoint when its S-curve has finished (``AC_WPNav::
  advance_wp_target_along_track``): at the leg's end.
* **Waits.** PX4 holds param1 seconds as a float (``mission_block.cpp`` ``get_time_inside``). ArduPilot stores
  a NAV_WAYPOINT hold as whole seconds (``uint16_t p1``, ``AP_Mission::mavlink_int_to_mission_cmd``) and
  counts it in whole seconds (``verify_nav_wp``); NAV_DELAY waits param1 seconds (1 ms resolution) when param1
  > 0, else until the UTC time of day param2:param3:param4 (``ModeAuto::do_nav_delay``, ``AP_RTC::get_time_utc``;
  GPS time by default).
* **Clocks.** Each UAV's mission starts at its own offset (missions started by radio); ArduPilot's absolute
  NAV_DELAY gates are fleet-wide UTC, so they resynchronise the fleet. A gate runs first, then the relative
  NAV_DELAY after it. A gate reached after its time is reported (``FlownMission.missed_gates``): ArduPilot's
  ``AP_RTC::get_time_utc`` rolls a passed time of day over to the next day.

* **Heading.** Every mission flies one constant, known heading, so yaw never delays an arrival:
  PX4 -- every NAV_WAYPOINT after the first carries param4 = :data:`MISSION_HEADING_DEG` (parsed as
  ``wrap_2pi(radians(param4))``, ``src/modules/mavlink/mavlink_mission.cpp`` ``parse_mavlink_mission_item``; a
  finite item yaw becomes the setpoint's ``yaw``/``yaw_valid``, ``mission_block.cpp``
  ``mission_item_to_position_setpoint``, which ``FlightTaskAuto::_evaluateTriplets`` follows -- rate-limited at
  ``MPC_YAWRAUTO_MAX``, default 45 deg/s, ``FlightTaskAuto::_limitYawRate`` -- in place of ``MPC_YAW_MODE``). The
  first waypoint, where the UAV arrives by take-off at whatever heading it stood, carries NaN: a NaN yaw skips
  the heading test (``MissionBlock::is_mission_item_reached``: only a finite ``get_yaw_acceptance(yaw)`` is
  checked) and ``MPC_YAW_MODE`` 0 keeps the current heading inside the acceptance radius
  (``FlightTaskAuto::_set_heading_from_mode``), so the turn to the mission heading happens on the first leg. The
  params file sets ``MIS_YAWMODE`` 0 "heading as set by waypoint" (releases whose Navigator still has it:
  ``Mission::heading_sp_update`` with the default 1 rewrites every item's yaw to the bearing of the waypoint,
  ``mission.cpp``; current main has no MIS_YAWMODE and ``MissionBase::heading_sp_update`` acts only for a ROI),
  ``MPC_YAW_MODE`` 0 (4 "yaw first" holds the vehicle still until the yaw setpoint is aligned,
  ``FlightTaskAuto::update`` ``should_wait_for_yaw_align``) and ``MIS_YAW_TMT`` :data:`PX4_YAW_TIMEOUT_S`: in the
  released ``is_mission_item_reached`` any timeout >= FLT_EPSILON accepts a heading that is not forced
  (NAV_WAYPOINT never forces it) at once; the newest ``mission_params.yaml`` reads it as the longest wait "from
  commanding a waypoint heading" (0 there: no wait, but 0 in released code waits indefinitely), so a waypoint
  may wait at most ``MIS_YAW_TMT`` minus the time since its heading was commanded (:func:`yaw_wait_bound_s`,
  modelled as a wait running alongside the hold: ``_time_wp_reached`` is set when the position is reached and
  the hold is measured from it). ArduPilot Copter: ``WP_YAW_BEHAVIOR`` 0 "never change yaw" (default 2, face
  the next waypoint except in RTL; ``ArduCopter/Parameters.cpp``, ``Mode::AutoYaw::default_mode`` -> HOLD): the
  take-off heading is kept; yaw never gates a waypoint (``ModeAuto::verify_nav_wp`` tests
  ``reached_wp_destination`` and the hold only, ``verify_nav_delay`` the time only) and NAV_WAYPOINT param4 is
  not stored for Copter (``AP_Mission::mavlink_int_to_mission_cmd`` keeps param1 as ``p1`` and the location).

Not modelled: wind and tracking error, corner blending (our missions never fly through a waypoint), the
take-off (mission time 0 is each UAV at its first waypoint), the yaw motion itself (a multicopter's position
control is in the local NED frame; the heading is assumed not to disturb the translation), PX4 releases older
than ``MIS_YAW_TMT`` (a hard-coded yaw test) -- on those the first leg's end may wait for the turn to the
mission heading, at most (180 - MIS_YAW_ERR) / MPC_YAWRAUTO_MAX = 3.7 s with the defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .timelaw.profiles import Profile, rest_to_rest

__all__ = ["FirmwareParams", "firmware_params", "MissionLeg", "FlownMission", "fly", "flown_trajectory",
           "acceptance_time_s", "yaw_wait_bound_s", "param_type",
           "FIRMWARES", "PX4_MIN_CRUISE_MPS", "MISSION_HEADING_DEG", "PX4_YAW_TIMEOUT_S", "YAW_PARAMS"]

FIRMWARES = ("px4", "ardupilot")

PX4_MIN_CRUISE_MPS = 0.5
"""Below this PX4 clamps only the horizontal velocity part (``clampToXYNorm`` accuracy): missions keep every
horizontal cruise speed at least this high."""

MISSION_HEADING_DEG = 0.0
"""The heading every exported PX4 waypoint after the first asks for (degrees from north; NAV_WAYPOINT param4)."""

PX4_YAW_TIMEOUT_S = 0.1
"""``MIS_YAW_TMT`` written for PX4: >= FLT_EPSILON, so released firmware never waits for a waypoint heading that
is not forced; the newest definition waits at most this long from commanding the heading."""

YAW_PARAMS = {
    "px4": (("MIS_YAWMODE", 0), ("MPC_YAW_MODE", 0), ("MIS_YAW_TMT", PX4_YAW_TIMEOUT_S)),
    "ardupilot": (("WP_YAW_BEHAVIOR", 0),),
}
"""Per firmware, the (name, value) pairs that make it hold the mission's heading (module docstring, Heading)."""

_PARAM_TYPES = {"MIS_YAWMODE": 6, "MPC_YAW_MODE": 6, "WP_YAW_BEHAVIOR": 2}
"""MAV_PARAM_TYPE of the integer parameters written (6 INT32: PX4 ``PARAM_DEFINE_INT32``; 2 INT8: Copter's
``AP_Int8 wp_yaw_behavior``); every other one is 9 REAL32. QGroundControl skips a line whose type differs from the
vehicle's (``ParameterManager::readParametersFromStream``, "type mismatch") and one the vehicle lacks ("missing")."""


def param_type(name: str) -> int:
    """The MAV_PARAM_TYPE a ``.params`` line for ``name`` carries (:data:`_PARAM_TYPES`, else 9 = REAL32)."""
    return _PARAM_TYPES.get(name, 9)


@dataclass(frozen=True)
class FirmwareParams:
    """The limits a firmware flies a mission with (SI units)."""

    firmware: str
    cruise_mps: float
    """Horizontal speed until a DO_CHANGE_SPEED (PX4 MPC_XY_CRUISE, ArduPilot WPNAV_SPEED)."""
    max_xy_mps: float
    """Cap on any horizontal speed (PX4 MPC_XY_VEL_MAX; ArduPilot: none beyond the command)."""
    up_mps: float
    down_mps: float
    accel_xy_mps2: float
    accel_up_mps2: float
    accel_down_mps2: float
    jerk_mps3: float | None
    acceptance_m: float
    """PX4 NAV_ACC_RAD (used when a waypoint's param2 is 0); ArduPilot WPNAV_RADIUS (not used by the model)."""
    alt_acceptance_m: float
    """PX4 NAV_MC_ALT_RAD; 0 for ArduPilot."""
    params: tuple = ()
    """(name, value) pairs to set on the vehicle so that it flies with these limits and a constant heading."""
    yaw_timeout_s: float = 0.0
    """PX4 MIS_YAW_TMT as set (:data:`PX4_YAW_TIMEOUT_S`); 0 for ArduPilot (yaw never gates a waypoint)."""


def firmware_params(firmware: str, limits=None) -> FirmwareParams:
    """The firmware's limits: its defaults (``limits`` None) or set to a plan's :class:`~formation4d.params.Limits`.

    Defaults: PX4 ``MPC_XY_CRUISE`` 5, ``MPC_XY_VEL_MAX`` 12, ``MPC_Z_V_AUTO_UP`` 3 / ``_DN`` 1.5 m/s,
    ``MPC_ACC_HOR`` 3, ``MPC_ACC_UP_MAX`` 4, ``MPC_ACC_DOWN_MAX`` 3 m/s^2, ``MPC_JERK_AUTO`` 4 m/s^3
    (``multicopter_autonomous_params.c``, ``multicopter_position_control_limits_params.c``), ``NAV_ACC_RAD`` 2 m
    on multicopters (``rc.mc_defaults``), ``NAV_MC_ALT_RAD`` 0.8 m (``navigator_params.yaml``). ArduPilot
    ``WPNAV_SPEED`` 10, ``WPNAV_SPEED_UP`` 2.5, ``WPNAV_SPEED_DN`` 1.5 m/s, ``WPNAV_ACCEL`` 2.5, ``WPNAV_ACCEL_Z``
    1 m/s^2, ``WPNAV_JERK`` 1 m/s^3, ``WPNAV_RADIUS`` 2 m (``libraries/AC_WPNav/AC_WPNav.cpp``).

    Set to a plan: speeds and accelerations equal to the plan's, the plan's jerk limit -- or, when the plan has
    none (trapezoids), the largest jerk the firmware accepts (PX4 ``MPC_JERK_AUTO`` max 80, ArduPilot
    ``WPNAV_JERK`` range 1-20 m/s^3): both always limit jerk, so plan missions with ``--jerk`` to fly exactly what
    was verified -- and acceptance radii of 0.2 m (PX4 ``NAV_ACC_RAD``, ``NAV_MC_ALT_RAD``; ArduPilot
    ``WPNAV_RADIUS`` 20 cm) so that waypoints are taken where the plan puts them. Either way ``params`` ends with
    the firmware's :data:`YAW_PARAMS` (one constant heading; module docstring, Heading).
    """
    if firmware not in FIRMWARES:
        raise InputError(f"firmware: expected one of {', '.join(FIRMWARES)}, got {firmware!r}")
    yaw = YAW_PARAMS[firmware]
    tmt = PX4_YAW_TIMEOUT_S if firmware == "px4" else 0.0
    if limits is None:
        if firmware == "px4":
            return FirmwareParams("px4", 5.0, 12.0, 3.0, 1.5, 3.0, 4.0, 3.0, 4.0, 2.0, 0.8, yaw, tmt)
        return FirmwareParams("ardupilot", 10.0, math.inf, 2.5, 1.5, 2.5, 1.0, 1.0, 1.0, 2.0, 0.0, yaw, tmt)
    v, vz = limits.speed_mps, limits.climb_speed_mps
    a, az = limits.accel_mps2, limits.climb_accel_mps2
    if not (math.isfinite(a) and math.isfinite(az)):
        raise InputError("missions need finite acceleration limits: plan with --accel/--climb-accel (not inf)")
    if firmware == "px4":
        j = limits.jerk_mps3 if limits.jerk_mps3 is not None else 80.0
        params = (("MPC_XY_CRUISE", v), ("MPC_XY_VEL_MAX", max(v, 12.0)), ("MPC_Z_V_AUTO_UP", vz),
                  ("MPC_Z_V_AUTO_DN", vz), ("MPC_Z_VEL_MAX_UP", max(vz, 3.0)), ("MPC_Z_VEL_MAX_DN", max(vz, 1.5)),
                  ("MPC_ACC_HOR", a), ("MPC_ACC_UP_MAX", az), ("MPC_ACC_DOWN_MAX", az), ("MPC_JERK_AUTO", j),
                  ("NAV_ACC_RAD", 0.2), ("NAV_MC_ALT_RAD", 0.2)) + yaw
        return FirmwareParams("px4", v, max(v, 12.0), vz, vz, a, az, az, j, 0.2, 0.2, params, tmt)
    j = limits.jerk_mps3 if limits.jerk_mps3 is not None else 20.0
    params = (("WPNAV_SPEED", v * 100), ("WPNAV_SPEED_UP", vz * 100), ("WPNAV_SPEED_DN", vz * 100),
              ("WPNAV_ACCEL", a * 100), ("WPNAV_ACCEL_Z", az * 100), ("WPNAV_JERK", j), ("WPNAV_RADIUS", 20)) + yaw
    return FirmwareParams("ardupilot", v, math.inf, vz, vz, a, az, az, j, 0.2, 0.0, params, tmt)


@dataclass(frozen=True)
class MissionLeg:
    """One NAV_WAYPOINT of a mission, with what the firmware does around it (ENU metres, seconds)."""

    target_m: tuple
    cruise_mps: float
    """Horizontal speed in force on the leg."""
    up_mps: float
    down_mps: float
    acceptance_m: float
    """PX4: the radius in force (param2 or NAV_ACC_RAD); ArduPilot: 0 (reached at the leg's end)."""
    hold_s: float = 0.0
    """Relative wait after the waypoint is reached (hold time, relative NAV_DELAY), as the firmware keeps it."""
    gate_s: float | None = None
    """Absolute wait: leave not before this fleet-clock instant (ArduPilot NAV_DELAY to a UTC time)."""
    turns: bool = False
    """The leg commands a new heading (PX4: the first leg after the NaN-yaw first waypoint); its waypoint may then
    wait up to :func:`yaw_wait_bound_s` for it, alongside the hold (``mission_block.cpp``: the hold is measured
    from ``_time_wp_reached``, set when the position is reached)."""


def yaw_wait_bound_s(fw: FirmwareParams, since_commanded_s: float) -> float:
    """The longest a waypoint can wait for its heading, reached ``since_commanded_s`` after its heading was
    commanded (the item became current): PX4 ``MIS_YAW_TMT`` minus that time under the newest definition (0 under
    released firmware, which accepts a heading that is not forced at once when MIS_YAW_TMT >= FLT_EPSILON);
    ArduPilot 0 (yaw never gates a waypoint)."""
    if fw.firmware != "px4":
        return 0.0
    return max(0.0, float(fw.yaw_timeout_s) - max(float(since_commanded_s), 0.0))


@dataclass(frozen=True)
class FlownMission:
    segments: tuple
    """``(t0_s, t1_s, coeffs)`` per-UAV segments (as :func:`formation4d.trajectory.from_segments` takes)."""
    arrive_s: np.ndarray
    """(L,) the instant each leg ends (the UAV at rest on its waypoint), fleet clock."""
    depart_s: np.ndarray
    """(L,) the instant each leg starts."""
    missed_gates: tuple = ()
    """Legs whose absolute gate had passed when the UAV got there (ArduPilot would then wait a day)."""


def flown_trajectory(flown):
    """The fleet's :class:`~formation4d.trajectory.Trajectory` from every UAV's :class:`FlownMission`."""
    from .trajectory import from_segments

    segs = []
    for f in flown:
        t0 = np.array([s[0] for s in f.segments])
        t1 = np.array([s[1] for s in f.segments])
        keep = t1 > t0
        segs.append((t0[keep], t1[keep], np.array([s[2] for s in f.segments]).reshape(-1, 4, 3)[keep]))
    return from_segments(segs)


def _leg_profiles(delta, leg: MissionLeg, fw: FirmwareParams):
    """[(profile, unit vector)] of one leg: one straight-line profile, or (PX4's 0.5 m/s rule) one per axis."""
    length = float(np.linalg.norm(delta))
    if length == 0:
        return []
    u = delta / length
    h, z = float(np.hypot(u[0], u[1])), abs(float(u[2]))
    vxy = min(leg.cruise_mps, fw.max_xy_mps)
    vz = leg.up_mps if delta[2] > 0 else leg.down_mps
    az = fw.accel_up_mps2 if delta[2] > 0 else fw.accel_down_mps2
    if fw.firmware == "px4" and h > 0 and z > 0 and vxy < PX4_MIN_CRUISE_MPS:
        # clampToXYNorm: the xy part alone is scaled, the axes no longer share one line
        dh = np.array([delta[0], delta[1], 0.0])
        dz = np.array([0.0, 0.0, delta[2]])
        return [(rest_to_rest(float(np.linalg.norm(dh)), vxy, fw.accel_xy_mps2, fw.jerk_mps3), dh / np.linalg.norm(dh)),
                (rest_to_rest(abs(float(delta[2])), vz, az, fw.jerk_mps3), dz / abs(float(delta[2])))]

    def along(h_lim, z_lim):
        return min(h_lim / h if h > 1e-12 else math.inf, z_lim / z if z > 1e-12 else math.inf)

    j = fw.jerk_mps3
    return [(rest_to_rest(length, along(vxy, vz), along(fw.accel_xy_mps2, az), None if j is None else along(j, j)), u)]


def acceptance_time_s(prof: Profile, u, radius_m: float, alt_radius_m: float) -> float:
    """When, from the leg's start, the UAV is within ``radius_m`` horizontally and ``alt_radius_m`` vertically
    of the leg's end (PX4's reached test; 0-radius: the leg's end)."""
    if radius_m <= 0 and alt_radius_m <= 0:
        return prof.duration_s
    h, z = float(np.hypot(u[0], u[1])), abs(float(u[2]))
    left = min(radius_m / h if h > 1e-12 else math.inf, alt_radius_m / z if z > 1e-12 else math.inf)
    target = prof.distance - left
    if target <= 0:
        return 0.0
    lo, hi = 0.0, prof.duration_s
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if prof.at(mid) >= target:
            hi = mid
        else:
            lo = mid
    return hi


def fly(start_m, legs, fw: FirmwareParams, start_offset_s: float = 0.0, t0_s: float = 0.0) -> FlownMission:
    """One UAV's mission through the model: at ``start_m`` at fleet time ``t0_s + start_offset_s``, then every
    leg in turn (module docstring)."""
    pos = np.asarray(start_m, dtype=float)
    t = float(t0_s + start_offset_s)
    segs, arrive, depart, missed = [], [], [], []
    for leg in legs:
        target = np.asarray(leg.target_m, dtype=float)
        delta = target - pos
        parts = _leg_profiles(delta, leg, fw)
        depart.append(t)
        if not parts:
            accepted = end = t
        else:
            if len(parts) == 1:
                prof, u = parts[0]
                for dur, c in zip(prof.durations_s, prof.coeffs):
                    cc = np.zeros((4, 3))
                    cc[0] = pos + c[0] * u
                    for d in range(1, 4):
                        cc[d] = c[d] * u
                    segs.append((t, t + dur, cc))
                    t += dur
                end = t
                accepted = depart[-1] + (acceptance_time_s(prof, u, leg.acceptance_m, fw.alt_acceptance_m)
                                         if fw.firmware == "px4" else prof.duration_s)
            else:  # independent axes: merge the two profiles' pieces
                (ph, uh), (pz, uz) = parts
                bh, bz = ph.breaks_s, pz.breaks_s
                cuts = np.unique(np.concatenate([bh, bz]))
                t_start = t
                for a, b in zip(cuts[:-1], cuts[1:]):
                    if b - a <= 0:
                        continue
                    cc = np.zeros((4, 3))
                    for prof, u in ((ph, uh), (pz, uz)):
                        if a >= prof.duration_s:
                            cc[0] += (prof.distance) * u
                            continue
                        k = int(np.clip(np.searchsorted(prof.breaks_s, a, side="right") - 1, 0, len(prof.durations_s) - 1))
                        tau = a - prof.breaks_s[k]
                        c = prof.coeffs[k]
                        shifted = [c[0] + tau * (c[1] + tau * (c[2] + tau * c[3])), c[1] + tau * (2 * c[2] + 3 * tau * c[3]),
                                   c[2] + 3 * tau * c[3], c[3]]
                        for d in range(4):
                            cc[d] += shifted[d] * u
                    cc[0] += pos
                    segs.append((t_start + a, t_start + b, cc))
                t = end = t_start + float(cuts[-1])
                accepted = end
        pos = target
        yaw_wait = yaw_wait_bound_s(fw, accepted - depart[-1]) if leg.turns else 0.0
        if leg.gate_s is None:
            leave = max(end, accepted + max(leg.hold_s, yaw_wait))
        else:  # the gate (a NAV_DELAY to a UTC time), then the relative wait after it, in that order
            if end > leg.gate_s + 1e-9:
                missed.append(len(arrive))  # ArduPilot would wait for that time of day tomorrow
            leave = max(max(end, leg.gate_s) + leg.hold_s, accepted + yaw_wait)
        if leave > end:
            hold = np.zeros((4, 3))
            hold[0] = pos
            segs.append((end, leave, hold))
        arrive.append(end)
        t = leave
    if not segs:  # never moves nor waits: still a UAV of the fleet, at rest where it is
        hold = np.zeros((4, 3))
        hold[0] = pos
        segs.append((t, t + 1e-6, hold))
    return FlownMission(tuple(segs), np.asarray(arrive), np.asarray(depart), tuple(missed))
