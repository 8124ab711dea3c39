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

Not modelled: wind and tracking error, yaw, corner blending (our missions never fly through a waypoint), the
take-off (mission time 0 is each UAV at its first waypoint).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .timelaw.profiles import Profile, rest_to_rest

__all__ = ["FirmwareParams", "firmware_params", "MissionLeg", "FlownMission", "fly", "flown_trajectory",
           "acceptance_time_s",
           "FIRMWARES", "PX4_MIN_CRUISE_MPS"]

FIRMWARES = ("px4", "ardupilot")

PX4_MIN_CRUISE_MPS = 0.5
"""Below this PX4 clamps only the horizontal velocity part (``clampToXYNorm`` accuracy): missions keep every
horizontal cruise speed at least this high."""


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
    """(name, value) pairs to set on the vehicle so that it flies with these limits."""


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
    ``WPNAV_RADIUS`` 20 cm) so that waypoints are taken where the plan puts them.
    """
    if firmware not in FIRMWARES:
        raise InputError(f"firmware: expected one of {', '.join(FIRMWARES)}, got {firmware!r}")
    if limits is None:
        if firmware == "px4":
            return FirmwareParams("px4", 5.0, 12.0, 3.0, 1.5, 3.0, 4.0, 3.0, 4.0, 2.0, 0.8)
        return FirmwareParams("ardupilot", 10.0, math.inf, 2.5, 1.5, 2.5, 1.0, 1.0, 1.0, 2.0, 0.0)
    v, vz = limits.speed_mps, limits.climb_speed_mps
    a, az = limits.accel_mps2, limits.climb_accel_mps2
    if not (math.isfinite(a) and math.isfinite(az)):
        raise InputError("missions need finite acceleration limits: plan with --accel/--climb-accel (not inf)")
    if firmware == "px4":
        j = limits.jerk_mps3 if limits.jerk_mps3 is not None else 80.0
        params = (("MPC_XY_CRUISE", v), ("MPC_XY_VEL_MAX", max(v, 12.0)), ("MPC_Z_V_AUTO_UP", vz),
                  ("MPC_Z_V_AUTO_DN", vz), ("MPC_Z_VEL_MAX_UP", max(vz, 3.0)), ("MPC_Z_VEL_MAX_DN", max(vz, 1.5)),
                  ("MPC_ACC_HOR", a), ("MPC_ACC_UP_MAX", az), ("MPC_ACC_DOWN_MAX", az), ("MPC_JERK_AUTO", j),
                  ("NAV_ACC_RAD", 0.2), ("NAV_MC_ALT_RAD", 0.2))
        return FirmwareParams("px4", v, max(v, 12.0), vz, vz, a, az, az, j, 0.2, 0.2, params)
    j = limits.jerk_mps3 if limits.jerk_mps3 is not None else 20.0
    params = (("WPNAV_SPEED", v * 100), ("WPNAV_SPEED_UP", vz * 100), ("WPNAV_SPEED_DN", vz * 100),
              ("WPNAV_ACCEL", a * 100), ("WPNAV_ACCEL_Z", az * 100), ("WPNAV_JERK", j), ("WPNAV_RADIUS", 20))
    return FirmwareParams("ardupilot", v, math.inf, vz, vz, a, az, az, j, 0.2, 0.0, params)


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
        if leg.gate_s is None:
            leave = max(end, accepted + leg.hold_s)
        else:  # the gate (a NAV_DELAY to a UTC time), then the relative wait after it, in that order
            if end > leg.gate_s + 1e-9:
                missed.append(len(arrive))  # ArduPilot would wait for that time of day tomorrow
            leave = max(end, leg.gate_s) + leg.hold_s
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
