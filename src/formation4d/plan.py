"""The whole mission: assignment and avoidance per stage, joined into one timeline, verified.

:func:`plan` is the library's main entry point. It never returns an unverified plan: when the waypoints it
would emit fail the independent verifier it raises :class:`~formation4d.errors.UnsafePlanError` (the rejected
plan rides on the exception for inspection).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .assignment import COSTS, Assignment, assign, load_solver
from .avoidance import StageMotion, get_method
from .errors import InputError, UnsafePlanError
from .formations import check_formation, closest_pair
from .params import DEFAULT_CLIMB_SPEED_MPS, DEFAULT_SPEED_MPS, Limits
from .timeline import join, uav_waypoints
from .verify import VerificationReport, verify_waypoints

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

    @property
    def rising(self) -> np.ndarray:
        return self.motion.rising

    @property
    def layers_used(self) -> int:
        return self.motion.layers_used

    @property
    def planning_time_s(self) -> float:
        return self.assignment_time_s + self.avoidance_time_s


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
    """Per UAV ``(t_s (K_i,), xyz_m (K_i, 3))``: exactly what ``trajectories.csv`` holds."""
    report: VerificationReport
    """The independent verifier's report on ``waypoints``."""
    notes: tuple[str, ...] = field(default=())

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
) -> Plan:
    """Plan a mission through ``formations`` (a sequence of (N, 3) arrays; the first is the start).

    ``names`` (optional) labels formations in error messages (e.g. their file names). ``progress`` (optional)
    is called with one line of text per finished stage. ``method`` is ``layers`` (default; ``strategy``
    ``altitude`` (default), ``stagger`` or ``auto``), ``paper`` or ``straight``. Raises :class:`InputError` on bad input and
    :class:`UnsafePlanError` when the plan does not verify.
    """
    limits = Limits(float(safe_distance_m), float(speed_mps), float(climb_speed_mps), layer_spacing_m)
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
    pieces, stages = [], []
    t0 = 0.0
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
        stages.append(StagePlan(k, a, motion, t0, t0 + motion.duration_s, c1 - c0, c2 - c1, capt))
        pieces.append((motion.times_s, motion.positions_m))
        t0 += motion.duration_s
        current = goals
        if progress:
            progress(f"stage {k}: {motion.strategy}, {motion.layers_used} layer(s), {motion.duration_s:.1f} s")
    times, pos = join(pieces)
    instants = [0.0] + [s.end_time_s for s in stages]
    waypoints = tuple(uav_waypoints(times, pos, keep_times=instants))
    report = verify_waypoints(
        [w[0] for w in waypoints], [w[1] for w in waypoints], limits.safe_distance_m,
        formations=checked, speed_mps=limits.speed_mps, climb_speed_mps=limits.climb_speed_mps,
    )
    notes = []
    for s in stages:
        if s.capt_safe:
            notes.append(
                f"stage {s.index}: every start-start and slot-slot spacing is at least sqrt(2) x d_safe and the "
                "assignment minimises the sum of squared distances, so synchronized straight lines are proven safe "
                "(Turpin, Michael & Kumar 2014); verified anyway"
            )
    result = Plan(tuple(checked), limits, method, strategy, cost, tuple(stages), waypoints, report, tuple(notes))
    if not report.ok:
        raise UnsafePlanError(f"no safe plan with method {method!r}: {report.failure()}",
                              report=report, plan=result)
    return result
