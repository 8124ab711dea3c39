"""How PX4 and ArduPilot Copter fly a waypoint mission: a documented multicopter model, in closed form.

Used twice: the mission encoder (:mod:`.encoder`) predicts when each firmware will accept a waypoint (to set hold
times that keep the plan's departure instants), and the replay (:mod:`.replay`, ``formation4d simulate``) flies
exported missions through it. The rules it follows -- legs, speeds, acceptance, waits, clocks, heading -- and
their sources are the facts table (:mod:`.facts`).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from ..timelaw.profiles import Profile, rest_to_rest
from .facts import FirmwareParams

__all__ = [
    "MissionLeg",
    "FlownMission",
    "fly",
    "flown_trajectory",
    "flown_rows",
    "leg_profiles",
    "acceptance_time_s",
    "accepted_after_s",
    "yaw_wait_bound_s",
]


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
    kind: str = "waypoint"
    """``takeoff`` (NAV_TAKEOFF from the ground, with the waypoint above the spot it climbs to: flown with
    :attr:`~.facts.FirmwareParams.takeoff_limits`), ``land`` (NAV_LAND: a descent at
    :attr:`~.facts.FirmwareParams.land_speed_mps`, done at the ground) or ``waypoint``."""


def yaw_wait_bound_s(fw: FirmwareParams, since_commanded_s: float) -> float:
    """The longest a waypoint can wait for its heading, reached ``since_commanded_s`` after its heading was
    commanded (the item became current): PX4 ``MIS_YAW_TMT`` minus that time under the newest definition (0 under
    released firmware, which accepts a heading that is not forced at once when MIS_YAW_TMT >= FLT_EPSILON);
    ArduPilot 0 (yaw never gates a waypoint: no waypoint heading)."""
    if not fw.rules.waypoint_heading:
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


def _flown_segments(flown) -> list:
    segs = []
    for f in flown:
        t0 = np.array([s[0] for s in f.segments])
        t1 = np.array([s[1] for s in f.segments])
        keep = t1 > t0
        segs.append((t0[keep], t1[keep], np.array([s[2] for s in f.segments]).reshape(-1, 4, 3)[keep]))
    return segs


def flown_trajectory(flown):
    """The fleet's :class:`~formation4d.trajectory.Trajectory` from every UAV's :class:`FlownMission` (shared
    breakpoints: the exact pairwise verifier's form)."""
    from ..trajectory import from_segments

    return from_segments(_flown_segments(flown))


def flown_rows(flown):
    """The fleet's :class:`~formation4d.trajectory.RaggedTrajectory` from every UAV's :class:`FlownMission`:
    each UAV on its own breakpoints (the timing envelope's per-UAV work, :mod:`.family`)."""
    from ..trajectory import RaggedTrajectory

    return RaggedTrajectory.of_segments(_flown_segments(flown))


def leg_profiles(delta, leg: MissionLeg, fw: FirmwareParams):
    """[(profile, unit vector)] of one leg: one straight-line profile, or (PX4's 0.5 m/s rule) one per axis."""
    length = float(np.linalg.norm(delta))
    if length == 0:
        return []
    u = delta / length
    h, z = float(np.hypot(u[0], u[1])), abs(float(u[2]))
    vxy = min(leg.cruise_mps, fw.max_xy_mps)
    vz = leg.up_mps if delta[2] > 0 else leg.down_mps
    az = fw.accel_up_mps2 if delta[2] > 0 else fw.accel_down_mps2
    if leg.kind == "takeoff" and delta[2] > 0:
        vz, az = fw.takeoff_limits
    elif leg.kind == "land" and delta[2] < 0:
        vz = fw.land_speed_mps
    if h > 0 and z > 0 and vxy < fw.rules.xy_only_below_mps:
        # clampToXYNorm: the xy part alone is scaled, the axes no longer share one line
        dh = np.array([delta[0], delta[1], 0.0])
        dz = np.array([0.0, 0.0, delta[2]])
        return [
            (rest_to_rest(float(np.linalg.norm(dh)), vxy, fw.accel_xy_mps2, fw.jerk_mps3), dh / np.linalg.norm(dh)),
            (rest_to_rest(abs(float(delta[2])), vz, az, fw.jerk_mps3), dz / abs(float(delta[2]))),
        ]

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
    # bisection on s(t) = Profile.at, evaluated in Python floats (the same operations, bit for bit: 60 calls
    # of the array method were most of a 300-UAV replay's flight model)
    breaks = prof.breaks_s.tolist()
    rows = prof.coeffs.tolist()
    last = len(rows) - 1
    lo, hi = 0.0, prof.duration_s
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        k = min(max(bisect.bisect_right(breaks, mid) - 1, 0), last)
        tau = mid - breaks[k]
        c0, c1, c2, c3 = rows[k]
        if c0 + tau * (c1 + tau * (c2 + tau * c3)) >= target:
            hi = mid
        else:
            lo = mid
    return hi


def accepted_after_s(parts, leg: MissionLeg, fw: FirmwareParams) -> float:
    """How long after a leg's start the firmware takes its waypoint, for the leg's :func:`leg_profiles`
    ``parts``: on entering the acceptance radius (PX4, a straight-line leg) or at the leg's end."""
    if len(parts) == 1 and fw.rules.accepts_in_radius and leg.kind != "land":  # a landing ends at the ground
        return acceptance_time_s(parts[0][0], parts[0][1], leg.acceptance_m, fw.alt_acceptance_m)
    return max((pr.duration_s for pr, _ in parts), default=0.0)


def fly(start_m, legs, fw: FirmwareParams, start_offset_s: float = 0.0, t0_s: float = 0.0) -> FlownMission:
    """One UAV's mission through the model: at ``start_m`` at fleet time ``t0_s + start_offset_s``, then every
    leg in turn (module docstring)."""
    pos = np.asarray(start_m, dtype=float)
    t = float(t0_s + start_offset_s)
    segs, arrive, depart, missed = [], [], [], []
    for leg in legs:
        target = np.asarray(leg.target_m, dtype=float)
        delta = target - pos
        parts = leg_profiles(delta, leg, fw)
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
                        k = int(
                            np.clip(np.searchsorted(prof.breaks_s, a, side="right") - 1, 0, len(prof.durations_s) - 1)
                        )
                        tau = a - prof.breaks_s[k]
                        c = prof.coeffs[k]
                        shifted = [
                            c[0] + tau * (c[1] + tau * (c[2] + tau * c[3])),
                            c[1] + tau * (2 * c[2] + 3 * tau * c[3]),
                            c[2] + 3 * tau * c[3],
                            c[3],
                        ]
                        for d in range(4):
                            cc[d] += shifted[d] * u
                    cc[0] += pos
                    segs.append((t_start + a, t_start + b, cc))
                t = end = t_start + float(cuts[-1])
            accepted = depart[-1] + accepted_after_s(parts, leg, fw)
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
