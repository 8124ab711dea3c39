"""The whole mission: assignment and avoidance per stage, joined into one timeline, verified.

:func:`plan` is the library's main entry point. It never returns an unverified plan: when the waypoints it
would emit fail the independent verifier it raises :class:`~formation4d.errors.UnsafePlanError` (the rejected
plan rides on the exception for inspection).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .assignment import COSTS, Assignment, assign, load_solver
from .avoidance import StageMotion, get_method
from .errors import InputError, UnsafePlanError
from .formations import check_formation, closest_pair
from .params import (DEFAULT_ACCEL_MPS2, DEFAULT_CLIMB_ACCEL_MPS2, DEFAULT_CLIMB_SPEED_MPS, DEFAULT_SPEED_MPS,
                     Limits)
from .timelaw import MakespanBound, makespan_bound, rest_to_rest_times, smooth_stage
from .timeline import join, uav_waypoints
from .trajectory import Trajectory, from_timeline, sample_rows
from .trajectory import join as join_trajectories
from .verify import VerificationReport, verify_trajectory, verify_waypoints

CHORD_TOLERANCE_M = 0.01
"""``trajectories.csv`` rows are dense enough that straight lines between them stay this close to the smooth
trajectory (see :func:`formation4d.trajectory.sample_rows`)."""

__all__ = ["StagePlan", "Plan", "plan", "capt_guarantee"]


@dataclass(frozen=True)
class StagePlan:
    """One formation change (stage k flies formation k-1 -> formation k, k >= 1)."""

    index: int
    assignment: Assignment
    motion: StageMotion
    start_time_s: float
    end_time_s: float
    assignment_time_s: float
    avoidance_time_s: float
    capt_safe: bool
    """True when CAPT's theorem proves synchronized straight lines safe for this stage (squared cost, optimal
    assignment, every start-start and slot-slot spacing >= sqrt(2) d_safe)."""
    bound: MakespanBound | None = None
    """The acceleration-aware lower bound on this stage's duration (over all assignments)."""
    rest_times_s: tuple = ()
    """Mission instants within this stage at which every UAV is at rest (phase boundaries of the time law)."""

    @property
    def rising(self) -> np.ndarray:
        return self.motion.rising

    @property
    def layers_used(self) -> int:
        return self.motion.layers_used

    @property
    def planning_time_s(self) -> float:
        return self.assignment_time_s + self.avoidance_time_s

    @property
    def duration_s(self) -> float:
        return self.end_time_s - self.start_time_s


@dataclass(frozen=True)
class Plan:
    """A verified multi-stage plan: every UAV's timed waypoints plus what produced them."""

    formations: tuple
    """The formations in order, each (N, 3) slots as given (formation 0 = the start, row i = UAV i)."""
    limits: Limits
    method: str
    strategy: str | None
    cost: str
    stages: tuple[StagePlan, ...]
    waypoints: tuple
    """Per UAV ``(t_s (K_i,), xyz_m (K_i, 3))``: exactly what ``trajectories.csv`` holds (straight lines between
    rows; with the smooth time law, rows dense enough to stay within ``CHORD_TOLERANCE_M`` of it)."""
    report: VerificationReport
    """The independent verifier's report on ``trajectory`` (the exact smooth motion), or on ``waypoints`` for the
    idealised timing."""
    notes: tuple[str, ...] = field(default=())
    trajectory: Trajectory | None = None
    """The exact motion: piecewise polynomials on shared breakpoints (what ``segments.csv`` holds)."""
    corners: tuple = ()
    """Per UAV ``(t_s, xyz_m)``: the corner waypoints (where the UAV comes to rest or turns), for the per-UAV
    waypoint tables and autopilot missions."""

    @property
    def n_uavs(self) -> int:
        return len(self.waypoints)

    @property
    def duration_s(self) -> float:
        return self.stages[-1].end_time_s if self.stages else 0.0


def capt_guarantee(starts: np.ndarray, goals: np.ndarray, safe_distance_m: float) -> bool:
    """Whether CAPT's spacing condition holds: every start-start and slot-slot spacing >= sqrt(2) d_safe."""
    need = math.sqrt(2.0) * safe_distance_m - 1e-9
    return closest_pair(starts)[2] >= need and closest_pair(goals)[2] >= need


def plan(
    formations,
    safe_distance_m: float,
    speed_mps: float = DEFAULT_SPEED_MPS,
    climb_speed_mps: float = DEFAULT_CLIMB_SPEED_MPS,
    method: str = "layers",
    cost: str = "squared",
    layer_spacing_m: float | None = None,
    strategy: str | None = None,
    names=None,
    progress=None,
    accel_mps2: float = DEFAULT_ACCEL_MPS2,
    climb_accel_mps2: float = DEFAULT_CLIMB_ACCEL_MPS2,
    jerk_mps3: float | None = None,
) -> Plan:
    """Plan a mission through ``formations`` (a sequence of (N, 3) arrays; the first is the start).

    ``names`` (optional) labels formations in error messages (e.g. their file names). ``progress`` (optional)
    is called with one line of text per finished stage. ``method`` is ``layers`` (default; ``strategy``
    ``altitude`` (default), ``stagger`` or ``auto``), ``paper`` or ``straight``. With finite ``accel_mps2`` /
    ``climb_accel_mps2`` (the default) every stage gets the smooth, acceleration-limited time law
    (:mod:`formation4d.timelaw`) and the exact polynomial verifier; ``accel_mps2=inf`` (with
    ``climb_accel_mps2=inf``) keeps the idealised constant-speed timing. Raises :class:`InputError` on bad input
    and :class:`UnsafePlanError` when the plan does not verify.
    """
    limits = Limits(float(safe_distance_m), float(speed_mps), float(climb_speed_mps), layer_spacing_m,
                    accel_mps2=float(accel_mps2), climb_accel_mps2=float(climb_accel_mps2),
                    jerk_mps3=None if jerk_mps3 is None else float(jerk_mps3))
    avoid = get_method(method, strategy)
    if cost not in COSTS:
        raise InputError(f"unknown cost {cost!r}, expected one of {', '.join(COSTS)}")
    formations = list(formations)
    if len(formations) < 2:
        raise InputError(f"expected a start and at least one formation, got {len(formations)} formation(s)")
    names = list(names) if names is not None else [f"formation {k}" for k in range(len(formations))]
    first = np.asarray(formations[0], dtype=float)
    n = len(first) if first.ndim == 2 else 0
    checked = []
    for k, f in enumerate(formations):
        arr = check_formation(f, n if k else len(np.atleast_2d(f)), limits.safe_distance_m, names[k])
        arr.setflags(write=False)
        checked.append(arr)
    load_solver(n)  # import time is not planning time
    solved = []  # (k, assignment, motion, goals, starts, assignment time, avoidance time, capt)
    current = checked[0]
    for k in range(1, len(checked)):
        goals_all = checked[k]
        c0 = time.perf_counter()
        a = assign(current, goals_all, cost)
        c1 = time.perf_counter()
        goals = goals_all[a.slot_of_uav]
        try:
            motion = avoid(current, goals, limits)
        except UnsafePlanError as exc:
            raise UnsafePlanError(f"no safe plan with method {method!r}: stage {k}: {exc}") from None
        c2 = time.perf_counter()
        capt = cost == "squared" and a.optimal and capt_guarantee(current, goals_all, limits.safe_distance_m)
        solved.append((k, a, motion, current, goals, c1 - c0, c2 - c1, capt))
        current = goals
        if progress:
            progress(f"stage {k}: {motion.strategy}, {motion.layers_used} layer(s), {motion.duration_s:.1f} s")
    notes = []
    for k, *_rest, capt in solved:
        if capt:
            notes.append(
                f"stage {k}: every start-start and slot-slot spacing is at least sqrt(2) x d_safe and the "
                "assignment minimises the sum of squared distances, so synchronized straight lines are proven safe "
                "(Turpin, Michael & Kumar 2014); verified anyway"
            )
    if not limits.smooth:
        result = _idealised(checked, limits, method, strategy, cost, solved, notes)
    else:
        result = _smooth(checked, limits, method, strategy, cost, solved, notes, merge_phases=True)
        if not result.report.ok and any(s[2].phase_breaks is not None for s in solved):
            fallback = _smooth(checked, limits, method, strategy, cost, solved, notes, merge_phases=False)
            if fallback.report.ok:
                result = replace(fallback, notes=fallback.notes + (
                    "time law: the merged climb/transit/descent phases did not verify "
                    f"({result.report.failure()}); every UAV now comes to rest at every grid instant of its method",))
    if not result.report.ok:
        raise UnsafePlanError(f"no safe plan with method {method!r}: {result.report.failure()}",
                              report=result.report, plan=result)
    return result


def _bound(starts, goals_all, goals, limits) -> MakespanBound:
    d = goals - starts
    upper = float(rest_to_rest_times(np.linalg.norm(d[:, :2], axis=1), d[:, 2], limits).max()) if len(d) else 0.0
    return makespan_bound(starts, goals_all, limits, upper_s=upper)


def _idealised(checked, limits, method, strategy, cost, solved, notes) -> Plan:
    """Today's constant-speed timing: the methods' grids joined as they are, verified from the waypoints."""
    pieces, stages = [], []
    t0 = 0.0
    for k, a, motion, starts, goals, ta, tv, capt in solved:
        bound = _bound(starts, checked[k], goals, limits)
        stages.append(StagePlan(k, a, motion, t0, t0 + motion.duration_s, ta, tv, capt, bound,
                                tuple(t0 + motion.times_s)))
        pieces.append((motion.times_s, motion.positions_m))
        t0 += motion.duration_s
    times, pos = join(pieces)
    instants = [0.0] + [s.end_time_s for s in stages]
    waypoints = tuple(uav_waypoints(times, pos, keep_times=instants))
    report = verify_waypoints(
        [w[0] for w in waypoints], [w[1] for w in waypoints], limits.safe_distance_m,
        formations=checked, speed_mps=limits.speed_mps, climb_speed_mps=limits.climb_speed_mps,
    )
    return Plan(tuple(checked), limits, method, strategy, cost, tuple(stages), waypoints, report, tuple(notes),
                from_timeline(times, pos), waypoints)


def _smooth(checked, limits, method, strategy, cost, solved, notes, merge_phases: bool) -> Plan:
    """The smooth time law per stage (:func:`formation4d.timelaw.smooth_stage`), verified exactly."""
    trajs, stages, rests = [], [], []
    t0 = 0.0
    for k, a, motion, starts, goals, ta, tv, capt in solved:
        c0 = time.perf_counter()
        tr, rest = smooth_stage(motion.times_s, motion.positions_m, limits,
                                motion.phase_breaks if merge_phases else None)
        tv += time.perf_counter() - c0
        bound = _bound(starts, checked[k], goals, limits)
        stages.append(StagePlan(k, a, motion, t0, t0 + tr.duration_s, ta, tv, capt, bound, tuple(t0 + rest)))
        rests.append(t0 + rest)
        trajs.append(tr)
        t0 += tr.duration_s
    traj = join_trajectories(trajs)
    instants = [0.0] + [s.end_time_s for s in stages]
    waypoints = tuple(sample_rows(traj, CHORD_TOLERANCE_M, keep_times=instants))
    rest_t = np.unique(np.concatenate(rests))
    corners = tuple(_corners(rest_t, traj.positions_at(rest_t), instants))
    report = verify_trajectory(traj, limits.safe_distance_m, formations=checked, speed_mps=limits.speed_mps,
                               climb_speed_mps=limits.climb_speed_mps, accel_mps2=limits.accel_mps2,
                               climb_accel_mps2=limits.climb_accel_mps2, jerk_mps3=limits.jerk_mps3)
    return Plan(tuple(checked), limits, method, strategy, cost, tuple(stages), waypoints, report, tuple(notes),
                traj, corners)


def _corners(rest_t, pos, keep_times, tol_m: float = 1e-9):
    """Per-UAV corner waypoints: every rest instant, except where the UAV hovers on both sides of it."""
    keep_t = np.isin(rest_t, np.asarray(keep_times, dtype=float))
    out = []
    for i in range(pos.shape[0]):
        p = pos[i]
        still = np.linalg.norm(np.diff(p, axis=0), axis=1) <= tol_m
        keep = np.ones(len(rest_t), bool)
        if len(rest_t) > 2:
            keep[1:-1] = ~(still[:-1] & still[1:]) | keep_t[1:-1]
        out.append((rest_t[keep].copy(), p[keep].copy()))
    return out
