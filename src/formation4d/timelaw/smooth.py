"""A stage's timed path made flyable: phase by phase, every UAV follows one shared rest-to-rest profile.

An avoidance method returns its stage as a piecewise-linear timeline on a shared grid (the idealised motion:
constant speeds, velocity jumps at every grid instant) and names its *phases*: grid instants at which the
smooth motion comes to rest (every grid instant unless the method says otherwise). Within a phase each UAV flies
the straight line from where it is at the phase's start to where it is at its end, and *all* UAVs of the phase
share one scalar profile s(t) from 0 to 1 (:func:`~formation4d.timelaw.profiles.rest_to_rest`): UAV i is at
P0_i + s(t) (P1_i - P0_i).

Why it is safe: with one shared s, the relative position of two UAVs is r0 + s(t) dr, the same straight relative
path as the constant-speed motion between the same two instants; only the speed along it changes. So when every
grid interval is its own phase the smooth stage visits exactly the configurations of the idealised one, and its
separation is the same. A method may merge grid intervals into one phase where the relative paths are
unchanged too: the climbs and descents of altitude layers (every UAV moves along z only, so each pair's relative
path is the same segment A -> A + H whether the lower one stops early or climbs slower), and any interval already
shared-linear. The exact verifier checks the emitted trajectory anyway.

The ``mission`` profile (``profile="mission"``) is what a waypoint mission flies: within each phase every UAV
flies its own straight leg rest to rest at the *full* limits (the along-track speed, acceleration and jerk are
the largest whose horizontal and vertical parts stay within the limits, as ArduPilot's ``kinematic_limit`` and
PX4's straight-line velocity scaling do), then hovers at the leg's end until the phase's common end instant.
Firmware needs no per-leg speed for that, only its own limits set to the plan's and a wait at each waypoint; but
UAVs no longer share one profile, so the relative paths change and only the exact verifier can say whether the
phase is still safe. Where it is not, the planner changes *when* a UAV flies its leg inside the phase, not the
profile: a UAV may wait part or all of its slack at its start instead of its end, or longer (the phase then
lasts until its leg ends) (``departures``, chosen from the failing pairs by :mod:`formation4d.timelaw.departures`)
-- still a rest-to-rest leg at the full limits, a longer hold at the waypoint before it.

Why it is flyable: in a phase UAV i's velocity is (P1_i - P0_i) s'(t) and its acceleration (P1_i - P0_i) s''(t),
so normalising the limits by the largest horizontal and vertical moves of the phase (v / D_max, a / D_max, j /
D_max, horizontal and vertical each) keeps every UAV within all limits; velocity is continuous (zero at every
phase boundary) and every UAV reaches its slot at the stage's last instant. The phase lasts as long as the
rest-to-rest flight of its most demanding UAV.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..settings import Limits
from ..trajectory import Trajectory, from_segments
from .profiles import rest_to_rest

__all__ = ["smooth_stage", "smooth_duration_s", "phase_limits", "leg_profile", "mission_phase", "PROFILES"]

PROFILES = ("shared", "mission")
"""``shared``: one profile per phase for all UAVs (keeps the phase's relative paths); ``mission``: each UAV
flies its leg at the full limits, then hovers until the phase ends (what a waypoint mission flies)."""


def phase_limits(delta_m: np.ndarray, limits: Limits):
    """Normalised (v, a, j) of the shared profile of a phase whose UAVs move by ``delta_m`` (N, 3)."""
    dh = float(np.linalg.norm(delta_m[:, :2], axis=1).max()) if len(delta_m) else 0.0
    dz = float(np.abs(delta_m[:, 2]).max()) if len(delta_m) else 0.0

    def norm(h_lim, z_lim):
        out = math.inf
        if dh > 0:
            out = min(out, h_lim / dh)
        if dz > 0:
            out = min(out, z_lim / dz)
        return out

    j = limits.jerk_mps3
    d3 = float(np.linalg.norm(delta_m, axis=1).max()) if len(delta_m) else 0.0
    # the jerk limit bounds the norm of the 3D jerk vector (as the verifier checks it): normalise by the longest
    # 3D move, not by the horizontal and vertical ones apart (a diagonal move would get up to sqrt(2) j)
    return (
        norm(limits.speed_mps, limits.climb_speed_mps),
        norm(limits.accel_mps2, limits.climb_accel_mps2),
        None if j is None else (j / d3 if d3 > 0 else math.inf),
    )


def leg_profile(delta_m: np.ndarray, limits: Limits):
    """The time-optimal rest-to-rest profile of one straight leg ``delta_m`` (3,) along its own track: the
    largest along-track speed, acceleration and jerk whose horizontal and vertical parts stay within the limits.
    Returns ``(profile, unit direction)`` (a profile of length |delta|)."""
    length = float(np.linalg.norm(delta_m))
    if length == 0:
        return rest_to_rest(0.0, 1.0, 1.0), np.zeros(3)
    u = delta_m / length
    h, z = float(np.hypot(u[0], u[1])), abs(float(u[2]))

    def along(h_lim, z_lim):
        return min(h_lim / h if h > 1e-12 else math.inf, z_lim / z if z > 1e-12 else math.inf)

    j = limits.jerk_mps3  # the 3D jerk norm is the along-track jerk: j itself
    prof = rest_to_rest(
        length, along(limits.speed_mps, limits.climb_speed_mps), along(limits.accel_mps2, limits.climb_accel_mps2), j
    )
    return prof, u


def _mission_phase(p0, delta, t0, duration, limits, segs, waits=None) -> float:
    """Append every UAV's segments for one phase under the mission profile: a hover at the start for
    ``waits[i]`` seconds (default 0), the leg at full limits, then a hover at its end until the phase ends.
    The phase lasts ``duration`` or, when a wait makes a leg end later, until that leg ends; returns how long."""
    profs = [leg_profile(delta[i], limits) for i in range(len(p0))]
    w = np.zeros(len(p0)) if waits is None else np.maximum(np.asarray(waits, dtype=float), 0.0)
    moving = np.array([bool(np.any(delta[i] != 0)) for i in range(len(p0))], dtype=bool)
    w[~moving] = 0.0
    legs_s = np.array([p[0].duration_s if m else 0.0 for p, m in zip(profs, moving)])
    over = float((w + legs_s).max(initial=0.0))  # when the last leg ends (waits of still UAVs are 0)
    tol = 1e-9 * max(1.0, abs(t0 + duration))  # a wait rounded to the nanosecond does not lengthen the phase
    # within that, no leg can end before its own duration
    duration = max(float(duration), float(legs_s.max(initial=0.0))) if over <= duration + tol else over
    end = t0 + duration
    for i in range(len(p0)):
        prof, u = profs[i]
        start = t0 + w[i]
        if moving[i] and abs(start + prof.duration_s - end) <= tol:
            # the phase's most demanding UAV, or one that waits all its slack (a wait rounded to the nanosecond):
            # the whole leg moved to end at the end, so that it stops there at rest -- moving only its last
            # breakpoint left it arriving at up to a few nm/s, and the missions' rest points (velocity zero)
            # missed the corner (``formation4d.missions.encoder.rest_points``)
            start = max(t0, end - prof.duration_s)
        if start - t0 > 1e-12:
            hold = np.zeros((4, 3))
            hold[0] = p0[i]
            segs[i].append((t0, start, hold))
        ends = start + np.cumsum(prof.durations_s)
        if len(ends) and abs(ends[-1] - end) <= tol:
            ends[-1] = end  # moved above: a difference of float rounding only
        t = start
        for te, c in zip(ends, prof.coeffs):
            if te - t <= 1e-12:
                continue
            cc = np.zeros((4, 3))
            cc[0] = p0[i] + c[0] * u
            for d in range(1, 4):
                cc[d] = c[d] * u
            segs[i].append((t, te, cc))
            t = te
        if t < end - 1e-12:
            hold = np.zeros((4, 3))
            hold[0] = p0[i] + delta[i]
            segs[i].append((t, end, hold))
    return duration


def mission_phase(p0_m, p1_m, duration_s: float, limits: Limits, waits_s=None) -> Trajectory:
    """One mission-profile phase of the UAVs ``p0_m`` -> ``p1_m`` (N, 3) lasting at least ``duration_s`` (from
    t = 0), each UAV waiting ``waits_s[i]`` at its start (:func:`smooth_stage`'s ``departures``): what the
    departure search checks a few UAVs on."""
    p0 = np.asarray(p0_m, dtype=float)
    segs = [[] for _ in range(len(p0))]
    dur = _mission_phase(p0, np.asarray(p1_m, dtype=float) - p0, 0.0, float(duration_s), limits, segs, waits_s)
    for i, si in enumerate(segs):
        if not si:  # a UAV that does not move in this phase
            c = np.zeros((4, 3))
            c[0] = p0[i]
            si.append((0.0, dur, c))
    return from_segments(
        [(np.array([x[0] for x in si]), np.array([x[1] for x in si]), np.array([x[2] for x in si])) for si in segs]
    )


def smooth_duration_s(times_s: np.ndarray, positions_m: np.ndarray, limits: Limits, phase_breaks=None) -> float:
    """How long :func:`smooth_stage`'s shared profile flies this motion, without building it: per phase the
    rest-to-rest time of the normalised limits (a hover as long as the idealised wait)."""
    K = positions_m.shape[1]
    breaks = np.arange(K) if phase_breaks is None else np.unique(np.asarray(phase_breaks, dtype=np.int64))
    total = 0.0
    for a, b in zip(breaks[:-1], breaks[1:]):
        delta = positions_m[:, b] - positions_m[:, a]
        if not np.any(np.abs(delta) > 0):
            total += float(times_s[b] - times_s[a])
            continue
        total += rest_to_rest(1.0, *phase_limits(delta, limits)).duration_s
    return total


def smooth_stage(
    times_s: np.ndarray,
    positions_m: np.ndarray,
    limits: Limits,
    phase_breaks=None,
    profile: str = "shared",
    stretch=None,
    departures=None,
):
    """The smooth trajectory of one stage (module docstring).

        ``times_s`` (K,) and ``positions_m`` (N, K, 3) are the method's idealised grid, ``phase_breaks`` the grid
        indices where the motion comes to rest (0 and K - 1 included; default: all), ``profile`` one of
        :data:`PROFILES`, ``stretch`` (optional, one factor >= 1 per phase) slows phases down: a phase stretched by
        k takes k times as long, with speeds / k and accelerations / k^2 (the same shape in time), ``departures``
    (mission profile only; optional, (P, N): per phase and UAV the seconds it waits at its start before flying its
    leg, 0 = leave at once and wait at the end; a wait longer than the UAV's slack lengthens the phase; what
    :mod:`formation4d.timelaw.departures` chooses where the mission motion is unsafe). Returns
        ``(trajectory, rest_times_s)``: a :class:`~formation4d.trajectory.Trajectory` starting at t = 0 and the
        instants of the phase boundaries.
    """
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}, expected one of {', '.join(PROFILES)}")
    n, K = positions_m.shape[0], positions_m.shape[1]
    breaks = np.arange(K) if phase_breaks is None else np.unique(np.asarray(phase_breaks, dtype=np.int64))
    if K and (breaks[0] != 0 or breaks[-1] != K - 1):
        raise ValueError("phase breaks must include the first and last grid instants")
    times, coeffs, rests = [0.0], [], [0.0]
    segs = [[] for _ in range(n)]
    t = 0.0
    for q, (a, b) in enumerate(zip(breaks[:-1], breaks[1:])):
        slow = 1.0 if stretch is None or q >= len(stretch) else float(stretch[q])
        lim_q = (
            limits
            if slow == 1.0
            else replace(
                limits,
                speed_mps=limits.speed_mps / slow,
                climb_speed_mps=limits.climb_speed_mps / slow,
                accel_mps2=limits.accel_mps2 / slow**2,
                climb_accel_mps2=limits.climb_accel_mps2 / slow**2,
                jerk_mps3=None if limits.jerk_mps3 is None else limits.jerk_mps3 / slow**3,
            )
        )
        p0, p1 = positions_m[:, a], positions_m[:, b]
        delta = p1 - p0
        if not np.any(np.abs(delta) > 0):
            # nobody moves: a hover for as long as the idealised plan waits here
            dur = float(times_s[b] - times_s[a])
            if dur > 0:
                c = np.zeros((n, 1, 4, 3))
                c[:, 0, 0] = p0
                coeffs.append(c)
                if profile == "mission":
                    for i in range(n):
                        segs[i].append((t, t + dur, c[i, 0]))
                t += dur
                times.append(t)
                rests.append(t)
            continue
        v, acc, jerk = phase_limits(delta, lim_q)
        prof = rest_to_rest(1.0, v, acc, jerk)
        if profile == "mission":  # per-UAV segments, merged onto one grid at the end
            fr = None if departures is None or q >= len(departures) else departures[q]
            t += _mission_phase(p0, delta, t, prof.duration_s, lim_q, segs, fr)
            times.append(t)
            rests.append(t)
            coeffs.append(None)  # (a phase was flown)
            continue
        c = np.zeros((n, len(prof.durations_s), 4, 3))
        c[:, :, 0] = p0[:, None, :] + prof.coeffs[None, :, 0, None] * delta[:, None, :]
        for d in range(1, 4):
            c[:, :, d] = prof.coeffs[None, :, d, None] * delta[:, None, :]
        coeffs.append(c)
        times.extend(t + np.cumsum(prof.durations_s))
        t = times[-1]
        rests.append(t)
    if not coeffs:
        c = np.zeros((n, 1, 4, 3))
        c[:, 0, 0] = positions_m[:, -1] if K else 0.0
        return Trajectory(np.array([0.0, 0.0]), c), np.array([0.0])
    if profile == "mission":
        per_uav = [
            (np.array([s[0] for s in si]), np.array([s[1] for s in si]), np.array([s[2] for s in si])) for si in segs
        ]
        return from_segments(per_uav), np.asarray(rests)
    return Trajectory(np.asarray(times, dtype=float), np.concatenate(coeffs, axis=1)), np.asarray(rests)
