"""The whole mission: assignment and avoidance per stage, joined into one timeline, verified.

:func:`plan` is the library's main entry point. It never returns an unverified plan: when the waypoints it
would emit fail the independent verifier it raises :class:`~formation4d.errors.UnsafePlanError` (the rejected
plan rides on the exception for inspection).

Stage by stage it assigns, then avoids; a stage's assignment needs only the one before, so for large fleets
(``PIPELINE_MIN_UAVS``) the assignments run ahead in a second thread while the avoidance works (the two overlap on
two cores: every compiled kernel releases the GIL). The plan is the same either way.
"""

from __future__ import annotations

import contextvars
import functools
import inspect
import math
import queue
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .assignment import COSTS, Assignment, assign, assignment_from_permutation, load_solver
from .avoidance import StageMotion, get_method
from .avoidance.ground import ground_legs, with_ground_legs
from .errors import InputError, UnsafePlanError
from .formations import check_formation, closest_pair
from .missions.encoder import GATE_MARGIN_S
from .missions.facts import FIRMWARE, GPS_CLOCK_ERROR_S, whole_seconds_at_least
from .missions.family import certify_family, family_text, plan_families, stage_spreads
from .progress import emit, reporting, set_stage
from .settings import Limits, Margins, Planner, Settings, Show, resolve
from .timelaw import PROFILES, MakespanBound, makespan_bound, rest_to_rest_times, smooth_duration_s, smooth_stage
from .timelaw.clearance import (
    MAX_DELAY_STEPS,
    MIN_CRUISE_MPS,
    StageTiming,
    clear_timing,
    delay_phases,
    hold_at_rests,
)
from .timelaw.departures import choose_departures
from .timeline import join, uav_waypoints
from .trajectory import Trajectory, from_timeline, sample_rows
from .trajectory import join as join_trajectories
from .verify import (
    DynamicLimits,
    VerificationReport,
    scaled_trajectory,
    timing_margins,
    verify_trajectory,
    verify_waypoints,
)
from .verify.envelope import envelope_separation, staged_jitter_envelope

CHORD_TOLERANCE_M = 0.01
"""``trajectories.csv`` rows are dense enough that straight lines between them stay this close to the smooth
trajectory (see :func:`formation4d.trajectory.sample_rows`)."""

__all__ = ["StagePlan", "Plan", "PlanPrefix", "plan", "capt_guarantee", "stage_jitters"]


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
    hold_s: float = 0.0
    """How long formation ``index`` is held after it is formed (``end_time_s``), before the next stage starts."""
    unmargined_s: float | None = None
    """With a timing margin: how long this stage flies when planned without it (same assignment; exact layer
    test, no guard holds, no slowing) -- what the margin costs is ``duration_s - unmargined_s``."""
    guard_s: float = 0.0
    """Guard holds added inside this stage for the timing margin, seconds (:mod:`formation4d.timelaw.clearance`)."""
    slowed_phases: int = 0
    """Phases of this stage slowed down for the timing margin (the last resort)."""
    delay_s: float = 0.0
    """The per-UAV departure delays of this stage, per delayed phase its largest, summed: at most how much longer
    the stage is for them (a phase grows only as far as a delayed UAV arrives after its end)."""
    delayed_uavs: int = 0
    """How many departures (UAV, phase) of this stage wait for the timing margin."""
    gate_at_s: float | None = None
    """With ArduPilot's UTC gates (:attr:`formation4d.settings.Show.gated`): the plan instant, a whole second after
    the start, at which the fleet leaves its gate at formation ``index`` -- the formation is held from
    ``end_time_s`` until then (the gate slack, :attr:`gate_s`), then for ``hold_s``. None: no gate (no start time,
    or the last formation)."""
    jitter_s: float = 0.0
    """The clocks' spread this stage was planned and verified for, seconds: the start jitter J, or with UTC gates
    the GPS clock error (:data:`formation4d.missions.facts.GPS_CLOCK_ERROR_S`) when that is smaller."""

    @property
    def gate_s(self) -> float:
        """How long formation ``index`` is held for its UTC gate (the whole-second rounding and the margin)."""
        return 0.0 if self.gate_at_s is None else self.gate_at_s - self.end_time_s

    @property
    def leaves_at_s(self) -> float:
        """When the UAVs leave formation ``index``: the end of its hold (after its gate, if any)."""
        return (self.end_time_s if self.gate_at_s is None else self.gate_at_s) + self.hold_s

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
    settings: Settings
    """What the plan was made with, as flown: the limits, margins, show options (one hold per formation) and the
    planner's choices (the profile it flies). ``plan.json`` echoes
    them (:func:`formation4d.settings.echo`), so that ``formation4d replan`` can reproduce the plan."""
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
    facts: dict = field(default_factory=dict)
    """What ``plan.json`` records beyond the settings: how a re-plan came about (a loss mid-transition: the
    instant, the braking, where the lost UAVs landed)."""
    unsafe_pairs: tuple = ()
    """Of a plan that does not verify: ``(stage index, i, j)`` (UAVs 0-based) per pair its time law could not make
    safe -- no delay within the bound in a phase that is never slowed (:class:`~formation4d.timelaw.clearance.
    Clearance` ``stuck``); what :func:`plan` then keeps apart in space."""

    @property
    def limits(self) -> Limits:
        return self.settings.limits

    @property
    def method(self) -> str:
        return self.settings.planner.method

    @property
    def strategy(self) -> str | None:
        return self.settings.planner.strategy

    @property
    def cost(self) -> str:
        return self.settings.planner.cost

    @property
    def profile(self) -> str:
        """The time-law profile the plan flies (``shared`` or ``mission``; see :mod:`formation4d.timelaw.smooth`)."""
        return self.settings.planner.profile

    @property
    def margins(self) -> tuple | None:
        """``(position_error_m, start_jitter_s)`` the plan was made to keep, or None."""
        return self.settings.margins.as_tuple()

    @property
    def n_uavs(self) -> int:
        return len(self.waypoints)

    @property
    def duration_s(self) -> float:
        """The whole mission, the last formation's hold included."""
        return self.stages[-1].leaves_at_s if self.stages else 0.0


@dataclass(frozen=True)
class PlanPrefix:
    """The first K stages of a plan, kept exactly as they are: what :func:`plan` continues from (``prefix=``).

    ``stages`` are stages 1..K (K >= 0) as they were planned; ``trajectory`` is the motion from t = 0 to the
    instant the UAVs leave formation K (``stages[-1].leaves_at_s``, or the start's hold when K = 0), or None when
    that instant is 0; ``positions_m`` (N, 3) is where every UAV is at formation K (the trajectory's end)."""

    stages: tuple
    trajectory: Trajectory | None
    positions_m: np.ndarray
    interrupted_at_s: float | None = None
    """None: the prefix ends as the UAVs leave formation K. Else T, an instant in stage K+1 at which its flight
    was interrupted (drones lost mid-transition): ``trajectory`` then runs on past formation K through stage K+1
    as flown up to T and every UAV's braking to rest after it, ``positions_m`` are where they stopped, and stage
    K+1 is re-planned from there -- recorded as starting when formation K was left, with ``rest_times_s`` first
    among its rest instants and no lower bound (the bound is of a whole stage from formation K)."""
    rest_times_s: tuple = ()
    """Instants after formation K is left at which every UAV is at rest in the kept motion (stage K+1's phase
    boundaries before T, the braking's end): corner waypoints like every rest instant."""

    @property
    def leaves_at_s(self) -> float:
        """When the prefix ends: the UAVs leave formation K (or, interrupted, they have braked to rest)."""
        return float(self.trajectory.times_s[-1]) if self.trajectory is not None else 0.0


@dataclass(frozen=True)
class _Context:
    """What every stage of one :func:`plan` call shares: the settings as asked, the checked formations (as given
    and in the zone's metric: z x d / DZ), the limits planned with (scaled, the safe distance grown by twice the
    position error), one hold per formation, the names, the parking positions (planning frame), which UAVs are
    lost, the kept prefix."""

    settings: Settings
    checked: tuple
    scaled: tuple
    planned: Limits
    holds: tuple
    names: tuple
    parking: np.ndarray | None = None
    lost: np.ndarray | None = None
    prefix: PlanPrefix | None = None
    jitters: tuple = ()
    """Per stage (stage k at k - 1) the clocks' spread it is planned for (:func:`stage_jitters`)."""
    gate_margins: tuple = ()
    """With UTC gates: per formation (formation k at k) the least time its gate is after its arrival (default
    :data:`~formation4d.missions.encoder.GATE_MARGIN_S`; more where the firmware model arrives later than planned)."""
    departures: dict = field(default_factory=dict, compare=False)
    """The mission profile's departures chosen so far, by stage and motion (:func:`_departures`): filled in by
    every time law of this call -- the shared runs of :func:`_smooth`, the re-timings at UTC gates, a plan made
    again with pairs kept apart (its other stages' motions are the same)."""

    @property
    def limits(self) -> Limits:
        return self.settings.limits

    @property
    def zk(self) -> float:
        return self.settings.limits.vertical_scale


@dataclass(frozen=True)
class _Solved:
    """One planned stage before its time law: the assignment and the avoidance's motion, starts and goals in
    metres, how long each took, and whether CAPT's theorem proves its straight lines safe."""

    index: int
    assignment: Assignment
    motion: StageMotion
    starts: np.ndarray
    goals: np.ndarray
    assignment_time_s: float
    avoidance_time_s: float
    capt_safe: bool


@dataclass(frozen=True)
class _Stages:
    """Every planned stage (after the kept prefix), the slots each formation's plan fills (the prefix's first)
    and each stage's makespan bound (computed once: every time law reuses it), and the plan's notes."""

    solved: tuple
    occupied: tuple
    bounds: tuple
    notes: tuple = ()
    plains: tuple = ()
    """With a timing margin: per stage its motion planned without it (None where the same), else empty."""


def capt_guarantee(starts: np.ndarray, goals: np.ndarray, safe_distance_m: float) -> bool:
    """Whether CAPT's spacing condition holds: every start-start and slot-slot spacing >= sqrt(2) d_safe."""
    need = math.sqrt(2.0) * safe_distance_m - 1e-9
    return closest_pair(starts)[2] >= need and closest_pair(goals)[2] >= need


def plan(
    formations,
    limits: Limits | float | None = None,
    margins: Margins | None = None,
    show: Show | None = None,
    planner: Planner | None = None,
    *,
    names=None,
    progress=None,
    prefix: PlanPrefix | None = None,
    **overrides,
) -> Plan:
    """Plan a mission through ``formations`` (a sequence of (N, 3) arrays; the first is the start).

    Settings (:mod:`formation4d.settings`): ``limits`` (a :class:`~formation4d.settings.Limits`, or just the safe
    distance in metres), ``margins``, ``show`` and ``planner``, each None for its defaults, and flat overrides of
    any single setting by its name -- ``plan(forms, 2.0, spares="land", method="paper")`` -- put onto its group by
    :func:`formation4d.settings.resolve` (an override wins over a group given). The names below are the settings'.

    ``names`` (optional) labels formations in error messages (e.g. their file names). ``progress`` (optional)
    is called with one line of text per finished stage. ``method`` is ``layers`` (default; ``strategy``
    ``altitude`` (default), ``stagger`` or ``auto``), ``paper`` or ``straight``. With finite ``accel_mps2`` /
    ``climb_accel_mps2`` (the default) every stage gets the smooth, acceleration-limited time law
    (:mod:`formation4d.timelaw`) and the exact polynomial verifier; ``accel_mps2=inf`` (with
    ``climb_accel_mps2=inf``) keeps the idealised constant-speed timing. ``profile`` is ``shared`` (one
    profile per phase for every UAV) or ``mission`` (each UAV flies its leg at the full limits, then waits: what
    a waypoint mission flies; never swapped for ``shared``: where it is unsafe, UAVs wait at a leg's start
    instead, :mod:`formation4d.timelaw.departures`, and a mission phase is never slowed).

    Margins: with ``position_error_m`` E the UAVs are planned at least d_safe + 2E apart; with
    ``start_jitter_s`` J the plan must keep d_safe when every UAV runs up to J s late against the plan's clock
    (any two up to J apart: missions started by radio), proven by the windowed bound
    :func:`formation4d.envelope.envelope_separation`. The margin is planned cheap first: the altitude layers keep
    pairs clear for every such timing where they can (:mod:`formation4d.avoidance.clearance`), guard holds go
    where two phases meet within J for a failing pair, one UAV of a pair deconflicted in time waits at its
    phase's start (a per-UAV departure delay), and a phase is slowed only as the last resort, never below what
    firmware flies (:mod:`formation4d.timelaw.clearance`). ``report.margins`` states both margins;
    every stage records what the timing margin cost (``unmargined_s``, ``guard_s``, ``delay_s``,
    ``delayed_uavs``, ``slowed_phases``).

    ``vertical_safe_distance_m`` DZ (default: the safe distance d) makes every UAV's safety zone an ellipsoid,
    d wide and DZ tall (downwash): two UAVs are separated when (dxy / d)^2 + (dz / DZ)^2 >= 1. Everything is
    planned in the frame where z is scaled by d / DZ -- there the zone is a sphere of radius d, so every method
    and check applies unchanged and exactly (vertical speeds, accelerations and layer heights scale alike;
    layers are DZ apart) -- and the motion is mapped back and verified in that metric.

    ``hold_s``: how long every formation after the start is held once formed (a number), or one number per
    formation (the first: a wait at the start before the first transition). Holds are hovers in the timeline,
    verified like the rest.

    Partial formations: a formation after the start may have fewer slots than UAVs -- the optimal (rectangular)
    assignment picks which UAVs fly to them, and the others are *spares* -- or more (the assignment picks which
    slots stay empty). ``spares`` says where spares go in that stage: ``"home"`` (default: back to the spot each
    took off from, its position in the start formation -- distinct spots the crew has cleared, out of the
    picture and of the airspace, batteries saved, and they take off again from there when a later formation has
    slots for them), ``"land"`` (descend to ``ground_z_m`` below where they are), ``"hold"`` (stay where they
    are) or ``("park", P)`` with parking positions P (K, 3) (taken by optimal assignment). Spares fly in the
    timeline and are verified like every other UAV.

    Lost drones: ``lost_uavs`` (0-based) fly the plan as it was up to formation ``lost_after_formation``; from
    there they descend vertically and land at ``ground_z_m`` below their slot (and stay), while the others fly
    the remaining formations, the lost UAVs' slots left empty or taken by spares by the optimal assignment. Every
    stage up to that formation is planned exactly as without the loss (``formation4d replan`` checks it).

    ``prefix`` (a :class:`PlanPrefix` of K stages): stages 1..K are not planned but taken as they are -- their
    trajectory, stage facts and the positions at formation K -- and only stages K+1.. are planned, from those
    positions at the prefix's end; the prefix and the new stages are joined and the whole joined motion is
    verified like any plan (losses then need ``lost_after_formation >= K``). What ``formation4d replan`` uses:
    the result equals planning the whole sequence wherever that reproduces the prefix. A prefix interrupted
    inside stage K+1 (``interrupted_at_s``: its motion runs on to where every UAV braked to rest) has stage K+1
    re-planned from those positions, recorded from when formation K was left (``formation4d replan --at-time``).

    Raises :class:`InputError` on bad input and :class:`UnsafePlanError` when the plan does not verify.
    """
    s = resolve(limits, margins, show, planner, **overrides)
    lim, show, chosen = s.limits, s.show, s.planner
    if chosen.profile not in PROFILES:
        raise InputError(f"unknown profile {chosen.profile!r}, expected one of {', '.join(PROFILES)}")
    avoid = get_method(chosen.method, chosen.strategy)
    if chosen.method == "layers" and chosen.strategy == "auto" and lim.smooth:  # choose on the flown durations
        avoid = functools.partial(
            avoid, duration_s=lambda m, lim: smooth_duration_s(m.times_s, m.positions_m, lim, m.phase_breaks)
        )
    if chosen.cost not in COSTS:
        raise InputError(f"unknown cost {chosen.cost!r}, expected one of {', '.join(COSTS)}")
    if show.gated and not lim.smooth:
        raise InputError(
            "--start-time needs the smooth time law (finite --accel and --climb-accel): ArduPilot's gates are "
            "planned as holds at the formations of a smooth plan"
        )
    formations = list(formations)
    if len(formations) < 2:
        raise InputError(f"expected a start and at least one formation, got {len(formations)} formation(s)")
    ctx = _context(formations, s, names, prefix)
    n = len(ctx.checked[0])
    kept = _check_prefix(prefix, n, ctx.holds, show.lost_after_formation if ctx.lost.any() else None)
    load_solver(n)  # import time is not planning time
    if ctx.lost.any() or any(len(f) != n for f in ctx.checked[kept + 1 :]):
        load_solver(0)  # small rectangular stages (and the sparse solver's fallback) are solved densely
    current = ctx.scaled[0] if prefix is None else _zscaled(np.asarray(prefix.positions_m, dtype=float), ctx.zk)
    layered = chosen.method == "layers" and chosen.strategy in (None, "altitude")
    keeps_apart = "apart" in inspect.signature(avoid).parameters  # the altitude layers (layers.altitude)
    apart: dict = {}  # per stage k: the pairs its layers keep apart in space (_unsafe_pairs of an earlier try)
    kept_apart = lambda fn, k: functools.partial(fn, apart=sorted(apart[k])) if k in apart else fn  # noqa: E731
    plain = False  # no timing margin: nothing is planned twice
    avoid_at = lambda k: kept_apart(avoid, k)  # noqa: E731 -- the avoidance of stage k
    if max(ctx.jitters) > 0:  # the layers kept clear for each stage's clocks' spread; the plain layering to compare
        plain = None
        if layered:
            plain = lambda k: kept_apart(avoid, k)  # noqa: E731
            avoid_at = lambda k: functools.partial(kept_apart(avoid, k), window_s=float(ctx.jitters[k - 1]))  # noqa: E731
    with reporting(progress):  # the core's steps report through it (formation4d.progress)
        stages, tries, first = None, 0, None  # first: the stages as planned before any pair was kept apart
        for attempt in range(APART_ROUNDS + 1):
            again = _plan_stages(ctx, kept, current, avoid_at, plain)
            if stages is not None and _same_motions(again, stages):  # nothing kept apart (another method flies it)
                break
            stages, tries = again, tries + 1
            first = first or stages
            result = _timed(ctx, stages)
            if show.gated and lim.smooth:  # the gates where the firmware keeps them
                result = _gated(ctx, stages, result)
            if result.report.ok or not keeps_apart or attempt == APART_ROUNDS:
                break
            grown = False  # the time law left pairs unsafe: the layers keep them apart in space, and we try again
            for k, pairs in _unsafe_pairs(result, kept).items():
                grown |= not pairs <= apart.get(k, set())
                apart.setdefault(k, set()).update(pairs)
            if not grown:
                break
    if apart:
        result = replace(result, notes=result.notes + _apart_notes(apart, tries))
    if max(ctx.jitters) > 0:
        result = _with_unmargined(
            result,
            [
                _unmargined_s(m if m is not None else sv.motion, ctx.planned)
                for m, sv in zip(first.plains, first.solved)  # without the margin: nothing kept apart for it
            ],
            kept,
        )
    if prefix is not None and prefix.interrupted_at_s is not None:
        result = _resumed(result, prefix, kept, ctx.holds)
    if not result.report.ok:
        raise UnsafePlanError(
            f"no safe plan with method {chosen.method!r}: {result.report.failure()}", report=result.report, plan=result
        )
    return result


def _context(formations, s: Settings, names, prefix) -> _Context:
    """The formations checked and the settings turned into what the stages share (:class:`_Context`)."""
    lim, show = s.limits, s.show
    names = tuple(names) if names is not None else tuple(f"formation {k}" for k in range(len(formations)))
    first = np.asarray(formations[0], dtype=float)
    n = len(first) if first.ndim == 2 else 0
    holds = show.holds(len(formations))
    error_m = s.margins.position_error_m
    zk = lim.vertical_scale  # z x zk: the zone is a sphere (1 without a taller zone)
    planned = replace(lim.scaled(), safe_distance_m=lim.safe_distance_m + 2 * error_m)
    checked, scaled = _checked_formations(formations, names, n, lim, planned, error_m)
    parking = None if show.policy != "park" else _zscaled(np.array(show.spares[1], dtype=float), zk)
    lost = np.zeros(n, bool)
    if len(show.lost_uavs):
        idx = np.asarray(show.lost_uavs, dtype=np.int64)
        if idx.min() < 0 or idx.max() >= n:
            bad = int(idx.max()) + 1 if idx.max() >= n else int(idx.min()) + 1
            raise InputError(f"lost UAVs must be numbered 1..{n}, got {bad}")
        k = show.lost_after_formation
        if k is None or not 0 <= k < len(formations) - 1:
            raise InputError(f"lost UAVs need the formation they are lost at: 0..{len(formations) - 2}, got {k!r}")
        lost[idx] = True
    settings = replace(s, show=replace(show, hold_s=holds))  # as flown: one hold per formation
    jitters = stage_jitters(settings, len(formations) - 1)
    return _Context(settings, tuple(checked), tuple(scaled), planned, holds, names, parking, lost, prefix, jitters)


def stage_jitters(settings: Settings, n_stages: int) -> tuple:
    """Per stage the clocks' spread the plan keeps the safe distance for: the start jitter J
    (``margins.start_jitter_s``) throughout, or -- with ArduPilot's UTC gates (``show.gated``) -- J only until the
    first gate. ArduPilot's missions gate the start itself (every UAV waits at its first waypoint for the start
    time, :func:`formation4d.missions.encoder.flown_mission`), so a radio start's spread ends before stage 1, and
    every stage keeps only the GPS clock error (:data:`formation4d.missions.facts.GPS_CLOCK_ERROR_S`; J when J is
    smaller: J = 0 asks for no timing margin)."""
    J = float(settings.margins.start_jitter_s)
    if not settings.show.gated:
        return (J,) * n_stages
    return (min(J, GPS_CLOCK_ERROR_S),) * n_stages


def _gate_at(ctx: _Context, arrival_s: float, k: int) -> float | None:
    """The UTC gate of formation ``k`` formed at ``arrival_s`` (plan clock; t = 0 is the start time, a whole
    second): the first whole second at least its margin (``ctx.gate_margins``, at least
    :data:`~formation4d.missions.encoder.GATE_MARGIN_S`) after the arrival -- ArduPilot's gate is a whole second of
    the day, and a gate reached late would wait a day. None without gates and at the last formation (nothing
    departs from it)."""
    if not ctx.settings.show.gated or k == len(ctx.checked) - 1:
        return None
    margin = ctx.gate_margins[k] if ctx.gate_margins else GATE_MARGIN_S
    return whole_seconds_at_least(arrival_s + margin)


APART_ROUNDS = 3
"""How many times a plan whose time law leaves pairs unsafe is planned again with those pairs' layers kept apart
in space (:func:`_unsafe_pairs`; the altitude layers only)."""


def _unsafe_pairs(result: Plan, kept: int) -> dict:
    """Per planned stage index k, the pairs (0-based) ``result``'s check found unsafe during that stage: the
    violating pairs of the exact check when it fails, and the pairs the time law gave up on
    (:attr:`Plan.unsafe_pairs`), else every pair the timing margin's check failed, each for the stage that holds
    (or is nearest) the middle of its failing span -- not every stage the span touches: lifting a stage's UAVs
    costs it a climb and a descent. What the time law could not make safe -- a mission profile's own timing
    (every UAV at its firmware's limits) that no departures fix, or a timing margin no delay covers -- the
    avoidance then keeps apart (:func:`formation4d.avoidance.layers.layers`' ``apart``)."""
    rep = result.report
    spans = []  # (pair 1-based, t_from, t_to)
    if not rep.safe:  # the motion itself (every clock right): its violating pairs (up to 20), each at its instant
        sep = rep.separation
        spans += [((a, b), t, t) for a, b, _d, t in sep.violating_pairs] or [(sep.pair, sep.t_s, sep.t_s)]
    out: dict = {}
    for k, i, j in result.unsafe_pairs:  # what the time law gave up on (the other failing pairs it was still at)
        out.setdefault(k, set()).add((i, j))
    if rep.margins is not None and not rep.margins.ok and not result.unsafe_pairs:
        spans += [(c.pair, c.t_from_s, c.t_to_s) for c in getattr(rep.margins, "conflicts", ())]
    planned = result.stages[kept:]
    for (a, b), t0, t1 in spans:
        if a <= 0 or b <= 0 or not planned:
            continue
        mid = 0.5 * (t0 + t1)  # the stage it fails in: a failing window reaches J past a phase into the next
        s = min(planned, key=lambda s: max(s.start_time_s - mid, mid - s.end_time_s, 0.0))
        out.setdefault(s.index, set()).add((min(a, b) - 1, max(a, b) - 1))
    return out


def _same_motion(m: StageMotion | None, o: StageMotion | None) -> bool:
    """Whether two motions fly the same grid (None only as None)."""
    if m is None or o is None:
        return m is o
    return np.array_equal(m.times_s, o.times_s) and np.array_equal(m.positions_m, o.positions_m)


def _same_motions(a: _Stages, b: _Stages) -> bool:
    """Whether two plannings of the same stages fly the same motions (and the same plain ones)."""
    return all(_same_motion(x.motion, y.motion) for x, y in zip(a.solved, b.solved)) and all(
        _same_motion(x, y) for x, y in zip(a.plains, b.plains)
    )


def _apart_notes(apart: dict, tries: int) -> tuple:
    """One note per stage whose layers keep pairs apart in space (:func:`_unsafe_pairs`)."""
    return tuple(
        f"stage {k}: the time law left {len(p)} pair(s) unsafe (e.g. UAVs {min(p)[0] + 1} and {min(p)[1] + 1}): "
        f"their layers keep them apart in space, whatever either UAV's timing (planned {tries} times)"
        for k, p in sorted(apart.items())
    )


def _gated(ctx: _Context, st: _Stages, result: Plan, rounds: int = 3) -> Plan:
    """``result`` with every UTC gate at least :func:`~formation4d.missions.encoder.gate_margin_s` (1 s for a
    stage of one leg per UAV, more per further leg) after the latest arrival the ArduPilot model
    (:mod:`formation4d.missions.model`, the missions' own encoding) predicts: where the firmware arrives later
    than planned, that formation's margin grows by the shortfall and the plan is
    timed again (the stages' motion is the same; only the hovers at the gates change). So the missions' gates are
    the plan's instants, and plan.json, the view, Skybrush and the missions share one timeline."""
    from .missions.encoder import Timing, gate_margin_s, leg_peaks, legs_per_formation, rest_points
    from .missions.facts import firmware_params
    from .missions.replay import gate_slack

    fw = firmware_params("ardupilot", ctx.limits)
    margins = np.full(len(ctx.checked), GATE_MARGIN_S)
    for _ in range(rounds):
        if not result.report.ok or result.trajectory is None:
            return result
        forms = [0.0] + [s.end_time_s if s.gate_at_s is None else s.gate_at_s for s in result.stages]
        timing = Timing(tuple(forms), 0.0, ctx.settings.show.start_time_utc_s, (0.0,) * len(forms))
        rest = rest_points(result.trajectory)
        slack = gate_slack(rest, leg_peaks(result.trajectory, rest), fw, timing)
        gated = np.array(
            [False]
            + [
                s.gate_at_s is not None and s.index > len(ctx.prefix.stages if ctx.prefix else ())
                for s in result.stages
            ]
        )
        need = gate_margin_s(legs_per_formation(rest, forms))  # more legs before a gate: more snap lag
        short = gated & (slack < need - 1e-9)
        if not short.any():
            return result
        # the margin a gate needs after the planned arrival: how late the model arrives, plus its need (not the
        # old margin plus the shortfall: the whole-second rounding may already have moved the gate past it)
        arrive = np.array([0.0] + [s.end_time_s for s in result.stages])
        margins[short] = np.maximum(margins[short], (np.asarray(forms) - slack + need - arrive)[short])
        result = _timed(replace(ctx, gate_margins=tuple(margins.tolist())), st)
    return result


def _every_instant_a_phase(motion: StageMotion) -> bool:
    """Whether the motion's phases are its grid intervals already (no breaks, or one at every instant: a single
    layer), so that timing it phase by phase is timing it with merged phases."""
    breaks = motion.phase_breaks
    return breaks is None or len(np.unique(breaks)) == len(motion.times_s)


def _timed(ctx: _Context, st: _Stages) -> Plan:
    """The planned stages given their time law and verified: the idealised timing (``accel inf``), or the smooth
    one. The shared profile: merged phases, else a phase per grid interval, the first that verifies. The mission
    profile (what the firmware flies) is never swapped for another: where it is unsafe the UAVs' departures
    inside the phases change (:mod:`formation4d.timelaw.departures`), merged phases first, then a phase per grid
    interval (a note says when that was used; the last try is returned if none verifies)."""
    if not ctx.limits.smooth:
        return _idealised(ctx, st)
    prof = ctx.settings.planner.profile
    result = None
    tried = []
    for merge in (True, False):
        if not merge and all(_every_instant_a_phase(s.motion) for s in st.solved):  # the same law again
            continue
        tried.append(merge)
        cand = _smooth(ctx, st, merge, prof)
        if result is not None and cand.report.ok:
            cand = replace(
                cand,
                notes=cand.notes
                + (
                    f"time law: the {prof} profile with merged phases did not verify ({result.report.failure()}); "
                    "used it with every UAV at rest at every grid instant of its method",
                ),
            )
        if result is None or cand.report.ok:
            result = cand
        if result.report.ok:
            break
    return result


def _checked_formations(formations, names, n: int, limits: Limits, planned: Limits, position_error_m: float):
    """Every formation checked (the start with n slots, the others any number, slots at least the safe distance
    apart -- in the zone's metric with a taller zone, and d + 2E apart with a position error E) and frozen;
    returns (as given, z-scaled into the zone's metric)."""
    zk = limits.vertical_scale
    checked, scaled = [], []
    for k, f in enumerate(formations):
        try:
            arr = check_formation(
                f, len(np.atleast_2d(f)) if k else n, limits.safe_distance_m if zk == 1.0 else 0.0, names[k]
            )
            if zk != 1.0 or position_error_m > 0:
                check_formation(_zscaled(arr, zk), len(arr), planned.safe_distance_m, names[k])
        except InputError as exc:
            if zk != 1.0 and "apart" in str(exc):
                i, j, dist = closest_pair(_zscaled(np.asarray(f, dtype=float), zk))
                d = np.asarray(f, dtype=float)[i] - np.asarray(f, dtype=float)[j]
                raise InputError(
                    f"{names[k]}: slots {i + 1} and {j + 1} are {math.hypot(d[0], d[1]):.3f} m apart horizontally and "
                    f"{abs(d[2]):.3f} m vertically: normalised separation {dist / planned.safe_distance_m:.3f} < 1 "
                    f"(safe distance {limits.safe_distance_m:g} m horizontally, {limits.vertical_safe_m:g} m "
                    "vertically"
                    + (f", each plus twice the position error {position_error_m:g} m" if position_error_m else "")
                    + ")"
                ) from None
            if position_error_m > 0:
                raise InputError(
                    f"{exc} (the safe distance {limits.safe_distance_m:g} m plus twice the position "
                    f"error {position_error_m:g} m)"
                ) from None
            raise
        arr.setflags(write=False)
        checked.append(arr)
        scaled.append(_zscaled(arr, zk))
    return checked, scaled


def _plan_stages(ctx: _Context, kept: int, current, avoid, plain=False) -> _Stages:
    """Assignment and avoidance of every stage after the ``kept`` ones, from ``current`` (in the zone's metric),
    in metres (:class:`_Stages`), with the CAPT notes of every stage (the kept ones too); ``avoid(k)`` is stage k's
    avoidance (with a timing margin: kept clear for that stage's clocks' spread). ``plain``: with a timing
    margin, ``plain(k)`` stage k's avoidance without it (None: the same) -- then ``plains`` lists every stage's
    motion planned without the margin (None where it is the same); False: no margin."""
    n = len(current)
    zk, planned, cost = ctx.zk, ctx.planned, ctx.settings.planner.cost
    occupied, bounds, solved, unmargined = [ctx.checked[0]], [], [], []  # planning works in the zone's metric (z x zk)
    if ctx.prefix is not None:  # the kept stages: the slots they fill, their bounds
        occupied += [
            ctx.checked[s.index][s.assignment.slot_of_uav[s.assignment.slot_of_uav >= 0]] for s in ctx.prefix.stages
        ]
        bounds += [s.bound for s in ctx.prefix.stages]
    produce = functools.partial(_assignments, ctx, kept, current)
    ahead = n >= PIPELINE_MIN_UAVS and len(ctx.checked) - kept > 2  # two stages or more
    for k, a, goals, assignment_s, bound in _assigned_ahead(produce) if ahead else produce():
        set_stage(k, len(ctx.checked) - 1)
        c1 = time.perf_counter()
        emit("avoidance")
        ground = ground_legs(current, goals, ctx.settings.show.ground_z_m * zk, zk, k == 1, k == len(ctx.checked) - 1)
        try:
            motion = with_ground_legs(avoid(k), current, goals, planned, ground, zk)
        except UnsafePlanError as exc:
            method = ctx.settings.planner.method
            raise UnsafePlanError(f"no safe plan with method {method!r}: stage {k}: {exc}") from None
        c2 = time.perf_counter()
        if plain is not False:
            other = None if plain is None else with_ground_legs(plain(k), current, goals, planned, ground, zk)
            same = other is None or _same_motion(other, motion)
            unmargined.append(
                None
                if same
                else (other if zk == 1.0 else replace(other, positions_m=_zscaled(other.positions_m, 1.0 / zk)))
            )
        capt = (
            cost == "squared"
            and a.optimal
            and len(ctx.scaled[k]) == n
            and capt_guarantee(current, ctx.scaled[k], planned.safe_distance_m)
        )
        if zk != 1.0:  # back to metres
            motion = replace(motion, positions_m=_zscaled(motion.positions_m, 1.0 / zk))
        s = _Solved(k, a, motion, _zscaled(current, 1.0 / zk), _zscaled(goals, 1.0 / zk), assignment_s, c2 - c1, capt)
        solved.append(s)
        occupied.append(ctx.checked[k][a.slot_of_uav[a.slot_of_uav >= 0]])  # the slots this plan fills
        bounds.append(bound)
        current = goals
        emit("done", message=f"stage {k}: {motion.strategy}, {motion.layers_used} layer(s), {motion.duration_s:.1f} s")
    notes = tuple(
        f"stage {k}: every start-start and slot-slot spacing is at least sqrt(2) x d_safe and the assignment "
        "minimises the sum of squared distances, so synchronized straight lines are proven safe (Turpin, Michael & "
        "Kumar 2014); verified anyway"
        for k, capt in [(s.index, s.capt_safe) for s in (ctx.prefix.stages if ctx.prefix else ())]
        + [(s.index, s.capt_safe) for s in solved]
        if capt
    )
    return _Stages(tuple(solved), tuple(occupied), tuple(bounds), notes, tuple(unmargined))


def _assignments(ctx: _Context, kept: int, current):
    """Every stage's assignment after the ``kept`` ones, from ``current`` (the zone's metric), in stage order:
    ``(k, assignment, goals, seconds, bound)``. A stage's assignment needs only the one before (where the UAVs are,
    which stage it reverses), never the avoidance, so it can run ahead of it (:func:`_assigned_ahead`); with
    each its makespan bound (:func:`_bound`, in metres)."""
    n, zk, planned = len(current), ctx.zk, ctx.planned
    cost, lost, lost_after = ctx.settings.planner.cost, ctx.lost, ctx.settings.show.lost_after_formation
    last = None
    for k in range(kept + 1, len(ctx.checked)):
        goals_all = ctx.scaled[k]
        c0 = time.perf_counter()
        set_stage(k, len(ctx.checked) - 1)
        emit("assignment")
        gone = lost if lost.any() and k > lost_after else np.zeros(n, bool)
        if gone.any():  # the lost UAVs take no slot, nor does any slot their landing spots block
            active = np.flatnonzero(~gone)
            landed = np.array(current[gone], dtype=float)
            landed[:, 2] = ctx.settings.show.ground_z_m * zk
            near = np.linalg.norm(goals_all[:, None] - landed[None], axis=2).min(axis=1)
            free = np.flatnonzero(near >= planned.safe_distance_m - 1e-9)
            sub = assign(current[active], goals_all[free], cost)
            perm = np.full(n, -1, dtype=np.int64)
            perm[active] = np.where(sub.slot_of_uav >= 0, free[np.maximum(sub.slot_of_uav, 0)], -1)
            a = assignment_from_permutation(current, goals_all, perm, cost, sub.optimal, sub.gap)
        else:
            a = assign(current, goals_all, cost, previous=last)
        last = (current, goals_all, a)  # a stage that flies this one backwards starts from its certificate
        goals = _stage_goals(ctx, current, goals_all, a, ctx.names[k], gone)
        seconds = time.perf_counter() - c0
        bound = _bound(_zscaled(current, 1.0 / zk), ctx.checked[k], _zscaled(goals, 1.0 / zk), ctx.limits)
        yield k, a, goals, seconds, bound  # the bound once: every time law reuses it
        current = goals


PIPELINE_MIN_UAVS = 2000
"""From this many UAVs on, the stages' assignments run ahead of the avoidance in a second thread
(:func:`_assigned_ahead`): at 16,000 a stage's assignment takes 1-2.6 s, its avoidance 0.1-3.9 s, and the second core
is otherwise mostly idle. Below it an assignment takes milliseconds, and the progress events come in stage order."""


def _assigned_ahead(produce):
    """``produce()``'s items in order, computed in a worker thread ahead of the caller (at most every item ahead),
    with the caller's progress reporting (a copy of its :mod:`contextvars` context). An exception in the worker is
    raised at the item it stopped at; when the caller stops early, the worker stops at its next item and is
    waited for, so no computation outlives the plan."""
    items: queue.Queue = queue.Queue()
    stop = threading.Event()

    def work():
        try:
            for item in produce():
                items.put((item, None))
                if stop.is_set():
                    return
        except BaseException as exc:  # raised again in the caller's thread
            items.put((None, exc))
            return
        items.put((_DONE, None))

    worker = threading.Thread(target=contextvars.copy_context().run, args=(work,), name="formation4d-assign")
    worker.start()
    try:
        while True:
            item, exc = items.get()
            if exc is not None:
                raise exc
            if item is _DONE:
                return
            yield item
    finally:
        stop.set()
        worker.join()


_DONE = object()


def _unmargined_s(motion, limits) -> float:
    """How long a stage's motion flies without a timing margin (the shared profile, merged phases)."""
    if not limits.smooth:
        return motion.duration_s
    return float(smooth_duration_s(motion.times_s, motion.positions_m, limits, motion.phase_breaks))


def _with_unmargined(result: Plan, unmargined, kept: int) -> Plan:
    """``result`` with every planned stage's duration without the timing margin recorded."""
    stages = list(result.stages)
    for q, u in enumerate(unmargined):
        stages[kept + q] = replace(stages[kept + q], unmargined_s=float(u))
    return replace(result, stages=tuple(stages))


def _check_prefix(prefix, n: int, holds, lost_after) -> int:
    """K, the number of stages ``prefix`` keeps (0 without one), once checked to fit the mission: stages 1..K
    with the mission's holds, something left to plan, the motion of all N UAVs from 0 s to when formation K is
    left, ending (within 1e-6 m) at the given positions, and no loss before formation K."""
    if prefix is None:
        return 0
    k = len(prefix.stages)
    if [s.index for s in prefix.stages] != list(range(1, k + 1)):
        raise InputError(f"prefix: expected stages 1..{k}, got stages {[s.index for s in prefix.stages]}")
    if k > len(holds) - 2:
        raise InputError(f"prefix: it keeps {k} stage(s) of {len(holds) - 1}: nothing is left to plan")
    if any(abs(s.hold_s - holds[s.index]) > 1e-9 for s in prefix.stages):
        raise InputError(
            f"prefix: its holds {[s.hold_s for s in prefix.stages]} are not the mission's {list(holds[1 : k + 1])}"
        )
    pos = np.asarray(prefix.positions_m, dtype=float)
    if pos.shape != (n, 3) or not np.isfinite(pos).all():
        raise InputError(f"prefix: expected ({n}, 3) finite positions at formation {k}, got shape {pos.shape}")
    end, tr = (prefix.stages[-1].leaves_at_s if k else holds[0]), prefix.trajectory
    cut = prefix.interrupted_at_s
    if tr is None and end > 0:
        raise InputError(f"prefix: formation {k} is left at {end:g} s, but the prefix has no trajectory")
    if cut is not None and not (tr is not None and end - 1e-9 <= cut <= tr.times_s[-1] + 1e-9):
        raise InputError(
            f"prefix: interrupted at {cut:g} s, expected an instant from {end:g} s (formation {k} left) "
            "to the end of its motion"
        )
    if cut is not None:
        end = float(tr.times_s[-1])  # the braking's end
    if tr is not None:
        if tr.n_uavs != n or tr.times_s[0] != 0.0 or abs(tr.times_s[-1] - end) > 1e-9 * max(1.0, end):
            raise InputError(
                f"prefix: expected the motion of {n} UAVs from 0 s to {end:g} s (formation {k} left), "
                f"got {tr.n_uavs} UAVs from {tr.times_s[0]:g} s to {tr.times_s[-1]:g} s"
            )
        off = float(np.abs(tr.positions_at([tr.times_s[-1]])[:, 0] - pos).max())
        if off > 1e-6:
            raise InputError(f"prefix: the positions at formation {k} are {off:.3g} m from where its motion ends")
    if lost_after is not None and lost_after < k:
        raise InputError(f"lost UAVs: lost at formation {lost_after}, inside the kept prefix (formations 0..{k})")
    return k


def _resumed(result: Plan, prefix: PlanPrefix, kept: int, holds) -> Plan:
    """``result`` with stage K+1 (interrupted in the prefix, re-planned from where the UAVs stopped) recorded as
    the whole stage: from when formation K was left, its rest instants before the loss first, no bound."""
    s = result.stages[kept]
    rest = np.unique(np.concatenate([np.asarray(prefix.rest_times_s, dtype=float), s.rest_times_s]))
    note = (
        f"stage {s.index} re-planned from t = {prefix.interrupted_at_s:g} s: flown as planned until then, every "
        f"UAV braked to rest by {prefix.leaves_at_s:g} s, then planned from where they stopped"
    )
    s = replace(
        s,
        start_time_s=prefix.stages[-1].leaves_at_s if kept else holds[0],
        rest_times_s=tuple(rest.tolist()),
        bound=None,
        motion=replace(s.motion, notes=tuple(s.motion.notes) + (note,)),
    )
    return replace(result, stages=result.stages[:kept] + (s,) + result.stages[kept + 1 :])


def _start(ctx: _Context, solved, timeline: bool = False):
    """(pieces, stages, rest instants, t0): what the motion begins with -- the start's hold, or the kept prefix
    (its motion, stages and rest instants) -- and when the first planned stage starts. Pieces are trajectories,
    or ``(times_s, positions_m)`` timelines with ``timeline``."""
    holds, prefix = ctx.holds, ctx.prefix
    rests = [np.array([0.0, holds[0]])] if holds[0] > 0 else []
    if prefix is None:
        if holds[0] <= 0:
            return [], [], [], holds[0]
        p0 = solved[0].starts
        hover = (np.array([0.0, holds[0]]), np.repeat(p0[:, None], 2, axis=1)) if timeline else _hover(p0, holds[0])
        return [hover], [], rests, holds[0]
    tr = prefix.trajectory
    pieces = [] if tr is None else [(tr.times_s, tr.at_breaks()) if timeline else tr]
    for s in prefix.stages:
        rests.append(np.asarray(s.rest_times_s, dtype=float))
        if s.gate_at_s is not None:
            rests.append(np.array([s.gate_at_s]))
        if s.hold_s > 0:
            rests.append(np.array([s.leaves_at_s]))
    rests.append(np.asarray(prefix.rest_times_s, dtype=float))  # an interrupted stage's, before it is re-planned
    return pieces, list(prefix.stages), rests, prefix.leaves_at_s


def _stage_goals(ctx: _Context, current, slots, a, name: str, lost):
    """Every UAV's goal in a stage: its slot, or for a spare where the policy sends it -- or, where that place
    is taken, where it is (hold), else below it (land); the goals checked to be at least the safe distance apart
    (planning frame)."""
    show = ctx.settings.show
    policy, parking, ground_z, safe = show.policy, ctx.parking, show.ground_z_m * ctx.zk, ctx.planned.safe_distance_m
    goals = np.array(current, dtype=float)
    used = a.slot_of_uav >= 0
    goals[used] = slots[a.slot_of_uav[used]]
    goals[lost, 2] = ground_z  # lost UAVs land straight below where they are (and stay there)
    spare = np.flatnonzero(~used & ~lost)
    if len(spare):
        if policy == "land":
            goals[spare, 2] = ground_z
        elif policy == "home":
            goals[spare] = ctx.scaled[0][spare]
        elif policy == "park":
            if len(parking) < len(spare):
                raise InputError(f"{name}: {len(spare)} spare(s) but only {len(parking)} parking position(s)")
            goals[spare] = parking[assign(current[spare], parking, ctx.settings.planner.cost).slot_of_uav]
    options = {int(u): ["hold", "land"] for u in spare}  # where a spare goes instead when its place is taken
    while len(spare) or lost.any():
        i, j, d = closest_pair(goals)
        if d >= safe - 1e-9:
            break
        u = next((x for x in (j, i) if options.get(int(x))), None)
        if u is not None:  # move that spare elsewhere and look again
            alt = options[int(u)].pop(0)
            goals[u] = current[u] if alt == "hold" else np.append(current[u, :2], ground_z)
            continue
        who = lambda w: (
            f"lost UAV {w + 1} (landing)"
            if lost[w]
            # noqa: E731
            else f"spare UAV {w + 1} ({policy})"
            if not used[w]
            else f"UAV {w + 1} at slot {a.slot_of_uav[w] + 1}"
        )
        raise InputError(
            f"{name}: {who(i)} and {who(j)} would end {d:.3f} m apart, closer than the safe distance "
            f"{safe:g} m; send the spares elsewhere (--spares home|land|hold|park:FILE.csv)"
        )
    return goals


def _hover(positions_m, duration_s: float) -> Trajectory:
    c = np.zeros((len(positions_m), 1, 4, 3))
    c[:, 0, 0] = positions_m
    return Trajectory(np.array([0.0, duration_s]), c)


def _zscaled(points, k: float) -> np.ndarray:
    """``points`` (..., 3) with z multiplied by ``k`` (a copy; the same array when k is 1)."""
    if k == 1.0:
        return points
    out = np.array(points, dtype=float)
    out[..., 2] *= k
    return out


def _vertical(limits, margins) -> float | None:
    """The verifier's vertical safe distance: the zone's, grown by twice the position error like the width."""
    if limits.vertical_safe_distance_m is None:
        return None
    return limits.vertical_safe_distance_m + (2 * margins[0] if margins else 0.0)


def _bound(starts, goals_all, goals, limits) -> MakespanBound:
    d = goals - starts
    upper = float(rest_to_rest_times(np.linalg.norm(d[:, :2], axis=1), d[:, 2], limits).max()) if len(d) else 0.0
    return makespan_bound(starts, goals_all, limits, upper_s=upper)


def _idealised(ctx: _Context, st: _Stages) -> Plan:
    """Today's constant-speed timing: the methods' grids joined as they are (after the kept prefix, if any),
    verified from the waypoints."""
    limits, holds = ctx.limits, ctx.holds
    pieces, stages, _rests, t0 = _start(ctx, st.solved, timeline=True)
    for s, bound in zip(st.solved, st.bounds[len(st.bounds) - len(st.solved) :]):
        k, motion = s.index, s.motion
        stages.append(
            StagePlan(
                k,
                s.assignment,
                motion,
                t0,
                t0 + motion.duration_s,
                s.assignment_time_s,
                s.avoidance_time_s,
                s.capt_safe,
                bound,
                tuple(t0 + motion.times_s),
                holds[k],
                jitter_s=ctx.jitters[k - 1],
            )
        )
        pieces.append((motion.times_s, motion.positions_m))
        if holds[k] > 0:
            pieces.append((np.array([0.0, holds[k]]), np.repeat(s.goals[:, None], 2, axis=1)))
        t0 += motion.duration_s + holds[k]
    times, pos = join(pieces)
    instants = [0.0, holds[0]] + [t for s in stages for t in _formation_instants(s)]
    waypoints = tuple(uav_waypoints(times, pos, keep_times=instants))
    report = verify_waypoints(
        [w[0] for w in waypoints],
        [w[1] for w in waypoints],
        limits.safe_distance_m,
        formations=list(st.occupied),
        speed_mps=limits.speed_mps,
        climb_speed_mps=limits.climb_speed_mps,
        vertical_safe_distance_m=limits.vertical_safe_distance_m,
    )
    flown = replace(ctx.settings, planner=replace(ctx.settings.planner, profile="shared"))  # no profile: none flown
    return Plan(ctx.checked, flown, tuple(stages), waypoints, report, st.notes, from_timeline(times, pos), waypoints)


def _smooth(ctx: _Context, st: _Stages, merge_phases: bool, profile: str, max_rounds: int = 40) -> Plan:
    """The smooth time law per stage (:func:`formation4d.timelaw.smooth_stage`), verified exactly. With a start
    jitter the timing margin is made by :func:`formation4d.timelaw.clearance.clear_timing`: guard holds where
    a failing pair's window straddles two phases, per-UAV departure delays for pairs deconflicted in time,
    slower phases only as the last resort. ``st.plains``: per stage the motion planned without the margin where
    it differs (the layering kept clear for the clocks costs climbs; clearing the plain one in time is often
    cheaper): the plain motion is cleared first, the layered one only for the stages where its duration without
    any margin is below the cleared plain stage's, and per stage the shorter wins."""
    J = max(ctx.jitters)
    windows = _windows(ctx, st)
    mission = profile == "mission"
    clears = J > 0 or mission  # a mission plan is cleared for the firmware family whatever J is

    def run(sv: _Stages) -> Plan:
        deps = _departures(ctx, sv, merge_phases) if mission else None
        law = _Law(merge_phases, profile, deps)

        def build(guards, stretch, delays=None, focus=None):
            p, timings, check = _smooth_once(ctx, sv, law, stretch, guards, delays, focus)
            return p, (check if clears else None), timings

        # a mission phase is flown at the firmware's limits: it is never slowed (its accelerations are the
        # vehicle's parameters, not the plan's), only held apart by guard holds and departures
        floor = math.inf if mission else MIN_CRUISE_MPS
        win = _family_windows(ctx, sv, law, windows) if mission else windows  # the family's spread, J = 0 too
        room = _lift_cost_s(ctx.limits, win) if mission else None
        plan_, _check, clr = clear_timing(build, len(sv.solved), win, max_rounds if clears else 1, floor, room)
        if mission:
            cleared = _check is not None and _check.ok
            plan_ = replace(plan_, notes=plan_.notes + _departure_notes(sv, deps, cleared))
        if clr.stuck:
            plan_ = replace(plan_, unsafe_pairs=tuple((sv.solved[k].index, i, j) for k, i, j in clr.stuck))
        if not clears:
            return plan_
        stages = list(plan_.stages)
        first = len(stages) - len(sv.solved)
        for q in range(len(sv.solved)):
            stages[first + q] = replace(
                stages[first + q],
                guard_s=clr.guard_s(q),
                slowed_phases=clr.slowed(q),
                delay_s=clr.delay_s(q),
                delayed_uavs=clr.delayed_uavs(q),
            )
        return replace(plan_, stages=tuple(stages), notes=plan_.notes + clr.notes)

    if J <= 0 or not st.plains or all(m is None for m in st.plains):
        return run(st)
    # the plain motion cleared in time first; the layering kept clear for the clocks only where its climbs could
    # be shorter than that (its duration without any margin already at least the cleared plain stage: it loses)
    alt = replace(st, solved=tuple(s if m is None else replace(s, motion=m) for s, m in zip(st.solved, st.plains)))
    other = run(alt)
    first = len(other.stages) - len(st.solved)
    bare = [_unmargined_s(s.motion, ctx.limits) for s in st.solved]
    maybe = [
        (m is not None and b < o.duration_s - 1e-9) or not other.report.ok
        for m, b, o in zip(st.plains, bare, other.stages[first:])
    ]
    if not any(maybe):
        return other
    tried = [other]
    layered = run(replace(st, solved=tuple(s if keep else t for s, t, keep in zip(st.solved, alt.solved, maybe))))
    tried.append(layered)
    pick = [
        (b.duration_s <= o.duration_s + 1e-9) or not other.report.ok
        for b, o in zip(layered.stages[first:], other.stages[first:])
    ]
    pick = [p and m for p, m in zip(pick, maybe)]
    if any(pick) and pick != maybe:
        mixed = tuple(s if keep else t for s, t, keep in zip(st.solved, alt.solved, pick))
        tried.append(run(replace(st, solved=mixed)))
    good = [p for p in tried if p.report.ok]
    return min(good or tried[-1:], key=lambda p: p.duration_s)


def _lift_cost_s(limits: Limits, windows) -> np.ndarray:
    """Per stage how long one UAV's departure may be delayed in a mission phase (which is never slowed): what
    the alternative costs, keeping its pair apart in space (:func:`_unsafe_pairs`), which makes the stage climb
    one layer and descend it again -- but never less than the time law's own bound
    (:data:`formation4d.timelaw.clearance.MAX_DELAY_STEPS` times the stage's clocks' spread). A delay that long
    lengthens the phase by at most what the lift would."""
    climb_s = 2.0 * float(rest_to_rest_times(0.0, limits.layer_height_m, limits))
    return np.maximum(np.asarray(windows, dtype=float) * MAX_DELAY_STEPS, climb_s)


def _family_windows(ctx: _Context, st: _Stages, law: _Law, windows) -> tuple:
    """Per planned stage the clocks' spread the mission profile's timing margin must cover: the widest spread of
    the firmware family's flights of one UAV there (:func:`formation4d.missions.family.stage_spreads`; the
    relative waits of a mission carry every leg's difference into the next), at least the stage's own."""
    p, timings, _ = _smooth_once(ctx, st, law, [None] * len(st.solved), focus=((), ()))
    fams = _families(ctx, p.stages, p.trajectory)
    spans = [(float(tm.rest_s[0]), float(tm.rest_s[-1])) for tm in timings]
    return tuple(float(max(w, s)) for w, s in zip(windows, stage_spreads(fams, spans)))


def _windows(ctx: _Context, st: _Stages) -> tuple:
    """The clocks' spread of each stage ``st`` plans (:func:`stage_jitters`; the kept prefix's are before them)."""
    return tuple(ctx.jitters[len(ctx.jitters) - len(st.solved) :])


def _departures(ctx: _Context, st: _Stages, merge_phases: bool) -> list:
    """Per planned stage the mission profile's departures (:func:`formation4d.timelaw.departures.choose_departures`),
    judged in the planning metric (z scaled to the zone's sphere) with the stage alone, for the stage's clocks'
    spread (:func:`stage_jitters`). Each is chosen once per stage and motion (``ctx.departures``, keyed by the
    motion's content: 30 CPU s a stage at 300 UAVs)."""
    zk, safe = ctx.zk, ctx.planned.safe_distance_m
    windows = _windows(ctx, st)
    family = _family_limits(ctx)  # the family of flights: certified by the export whatever J is
    out = []
    for s, J in zip(st.solved, windows):
        m = s.motion
        phases = m.phase_breaks if merge_phases else None
        breaks = None if phases is None else tuple(int(b) for b in phases)
        key = (s.index, J, breaks, m.times_s.tobytes(), m.positions_m.tobytes())
        if key not in ctx.departures:
            set_stage(s.index, len(ctx.checked) - 1)
            pos = _zscaled(m.positions_m, zk)
            ctx.departures[key] = choose_departures(m.times_s, pos, ctx.planned, phases, safe, J, family)
        out.append(ctx.departures[key])
    return out


def _family_limits(ctx: _Context) -> tuple:
    """The planning limits of the family's other profiles (:mod:`formation4d.missions.family`): without a jerk
    limit, and with the jerk limit the firmware flies (the plan's, else the firmware's largest: both firmwares'
    smallest when the plan names none), the plan's own profile left out."""
    own = ctx.planned.jerk_mps3
    names = (ctx.settings.show.firmware,) if ctx.settings.show.firmware else tuple(FIRMWARE)
    flown = own if own is not None else min(FIRMWARE[n].max_jerk_mps3 for n in names)
    return tuple(replace(ctx.planned, jerk_mps3=j) for j in dict.fromkeys((None, flown)) if j != own)


def _departure_notes(st: _Stages, deps, cleared: bool = False) -> tuple:
    """One note per stage whose departures were moved (or that stays unsafe alone; ``cleared``: the time law's
    delays then made it safe)."""
    notes = []
    for s, d in zip(st.solved, deps):
        if d.moved:
            notes.append(
                f"stage {s.index}: mission profile: {d.moved} leg(s) leave later, waiting at their start instead of "
                f"their end"
                + (f", {d.lengthened_s:.2f} s longer" if d.lengthened_s > 0 else "")
                + f" ({d.rounds} round(s) of the departure search)"
            )
        if not d.ok and cleared:
            notes.append(
                f"stage {s.index}: mission profile: the departures alone left {d.failure}; the time "
                "law's delays cleared it"
            )
        elif not d.ok:
            notes.append(f"stage {s.index}: mission profile: no departures found that keep it safe: {d.failure}")
    return tuple(notes)


@dataclass(frozen=True)
class _Law:
    """How a try times its stages: ``merge_phases``, the ``profile`` and, for the mission profile, per stage its
    departures (:func:`_departures`; None otherwise)."""

    merge_phases: bool
    profile: str
    departures: list | None = None
    built: dict = field(default_factory=dict, compare=False, hash=False, repr=False)
    """Per planned stage its last timed trajectory (:func:`_timed_stage`), by its exact inputs: a clearing round
    changes the guards, delays or stretch of the stages it touches only, and the rest are rebuilt identically."""


def _stage_key(slow, guards: dict, delays: dict) -> tuple:
    """A stage's timing inputs (stretch, guard holds, per-UAV delays) as an exact, hashable key: bytes, not
    rounded values."""
    g = tuple(sorted((int(q), float(h)) for q, h in guards.items()))
    d = tuple(sorted((int(q), np.asarray(x, dtype=float).tobytes()) for q, x in delays.items()))
    return (None if slow is None else np.asarray(slow, dtype=float).tobytes(), g, d)


def _timed_stage(law: _Law, q: int, motion, limits, slow, guards: dict, delays: dict):
    """Stage ``q``'s smooth trajectory with its guard holds and delays: ``(trajectory, rest instants, phase_of,
    per-UAV instants)`` from the stage's start. Deterministic in its inputs, so kept per stage in ``law.built``
    (the motion by identity, held there, the timing by :func:`_stage_key`): the clearing rounds rebuild every stage
    each round, and at 300 UAVs (set 9714 of ``benchmarks/missions_jitter.py``) the smooth law and the delays were
    12 % of the planning CPU, most of it for stages the round had not touched."""
    key = _stage_key(slow, guards, delays)
    hit = law.built.get(q)
    if hit is not None and hit[0] is motion and hit[1] is limits and hit[2] == key:
        return hit[3]
    deps = law.departures
    tr, rest = smooth_stage(
        motion.times_s,
        motion.positions_m,
        limits,
        motion.phase_breaks if law.merge_phases else None,
        law.profile,
        slow,
        None if deps is None else deps[q].waits_s,
    )
    tr, rest, phase_of = hold_at_rests(tr, rest, guards)
    tr, rest, own = delay_phases(tr, rest, phase_of, delays)
    out = (tr, rest, phase_of, own)
    law.built[q] = (motion, limits, key, out)
    return out


def _smooth_once(ctx: _Context, st: _Stages, law: _Law, stretch, guards=None, delays=None, focus=None):
    """The stages given the smooth time law ``law`` (``stretch``: per stage the phases' slow-down factors;
    ``guards``: per stage the guard holds at rest instants; ``delays``: per stage the per-UAV departure delays per
    phase, :func:`formation4d.timelaw.clearance.delay_phases`), joined and verified.
    ``focus`` ``(uavs or None, stage numbers)`` (0-based among the planned stages): the timing margin is only
    re-checked for those UAVs' pairs over those stages (and J either side): the plan returned then has no report
    and no waypoints, only its trajectory, and is never the result
    (:func:`formation4d.timelaw.clearance.clear_timing` certifies with a full check). Returns ``(plan,
    per-stage timings, margin check or None)``."""
    profile = law.profile
    limits, holds, margins = ctx.limits, ctx.holds, ctx.settings.margins.as_tuple()
    trajs, stages, rests, t0 = _start(ctx, st.solved)  # the start's hold, or the kept prefix
    timings, own_rests = [], []
    for q, (s, slow, bound) in enumerate(zip(st.solved, stretch, st.bounds[len(st.bounds) - len(st.solved) :])):
        k, motion = s.index, s.motion
        set_stage(None)
        emit("time law", q, len(st.solved))
        c0 = time.perf_counter()
        tr, rest, phase_of, own = _timed_stage(
            law, q, motion, limits, slow, guards[q] if guards else {}, delays[q] if delays else {}
        )
        timings.append(StageTiming(t0, t0 + rest, phase_of, tuple(t0 + x for x in own)))
        own_rests.append(timings[-1].uav_instants)
        tv = s.avoidance_time_s + time.perf_counter() - c0
        stages.append(
            StagePlan(
                k,
                s.assignment,
                motion,
                t0,
                t0 + tr.duration_s,
                s.assignment_time_s,
                tv,
                s.capt_safe,
                bound,
                tuple(t0 + rest),
                holds[k],
                gate_at_s=_gate_at(ctx, t0 + tr.duration_s, k),
                jitter_s=ctx.jitters[k - 1],
            )
        )
        rests.append(t0 + rest)
        trajs.append(tr)
        t0 += tr.duration_s
        if stages[-1].gate_at_s is not None:  # held at the formation until its UTC gate
            trajs.append(_hover(s.goals, stages[-1].gate_s))
            rests.append(np.array([stages[-1].gate_at_s]))
            t0 = stages[-1].gate_at_s
        if holds[k] > 0:
            trajs.append(_hover(s.goals, holds[k]))
            rests.append(np.array([t0 + holds[k]]))
            t0 += holds[k]
    traj = join_trajectories(trajs)
    flown = replace(ctx.settings, planner=replace(ctx.settings.planner, profile=profile))
    if focus is not None:  # a focused re-check of the timing margin only: nothing here is certified or written
        spans = _focus_spans(focus, timings, ctx.settings.margins.start_jitter_s)
        check = _margin_check(ctx, stages, traj, profile, spans)
        return Plan(ctx.checked, flown, tuple(stages), (), None, st.notes, traj), timings, check
    instants = [0.0, holds[0]] + [t for s in stages for t in _formation_instants(s)]
    waypoints = tuple(sample_rows(traj, CHORD_TOLERANCE_M, keep_times=instants))
    rest_t = np.unique(np.concatenate(rests))
    own = [np.concatenate([o[i] for o in own_rests if len(o)] or [np.zeros(0)]) for i in range(traj.n_uavs)]
    own = own if any(len(o) for o in own) else None
    corners = tuple(
        _uav_corners(traj, instants)
        if profile == "mission"
        else _corners(rest_t, traj.positions_at(rest_t), instants, own, traj)
    )
    safe = limits.safe_distance_m + (2 * margins[0] if margins else 0.0)
    emit("verification")
    report = verify_trajectory(traj, safe, list(st.occupied), DynamicLimits.of(limits), _vertical(limits, margins))
    if margins:
        zk_traj = scaled_trajectory(traj, limits.vertical_scale)
        report = replace(
            report,
            margins=timing_margins(zk_traj, limits.safe_distance_m, *margins)
            if margins[1] <= 0
            else _margin_check(ctx, stages, traj, profile),
        )
    # without a margin, a mission profile's plan is still checked for the firmware family the export proves
    # (every UAV on time): the time law's clearing rounds make it safe for that, not the export's refusal
    check = report.margins if margins else (_margin_check(ctx, stages, traj, profile) if profile == "mission" else None)
    return Plan(ctx.checked, flown, tuple(stages), waypoints, report, st.notes, traj, corners), timings, check


def _formation_instants(stage: StagePlan) -> tuple:
    """The instants at formation ``stage.index`` every UAV's waypoints keep: formed, its gate, left."""
    gate = () if stage.gate_at_s is None else (stage.gate_at_s,)
    return (stage.end_time_s, *gate, stage.leaves_at_s)


def _jitter_envelope(ctx: _Context, stages) -> object:
    """The timing envelope a plan is verified for: every stage's clocks' spread (``StagePlan.jitter_s``, the
    kept prefix's as it was planned), changing only inside the hovers at UTC gates
    (:func:`formation4d.verify.envelope.staged_jitter_envelope`)."""
    J = ctx.settings.margins.start_jitter_s
    of = lambda s: ctx.jitters[s.index - 1]  # noqa: E731 -- a kept stage's too, as this plan's settings say
    js, spans = [of(stages[0])], []
    for a, b in zip(stages[:-1], stages[1:]):
        if a.gate_at_s is not None:
            spans.append((a.end_time_s, a.gate_at_s))
            js.append(of(b))
        elif of(b) != js[-1]:
            raise ValueError(f"stage {b.index}: its clocks' spread changes without a gate before it")
    label = f"every UAV started up to {J:g} s late, any two up to {J:g} s apart"
    if ctx.settings.show.gated:
        label = (
            f"start jitter up to {J:g} s, ended by ArduPilot's UTC gate at the start; the fleet re-synchronised at "
            f"every formation's gate: clocks up to {max(js):g} s apart (GPS time)"
        )
    return staged_jitter_envelope(js, spans, label)


def _families(ctx: _Context, stages, traj: Trajectory) -> list:
    """The firmware families (:func:`formation4d.missions.family.plan_families`) of the missions ``traj`` encodes:
    the plan's firmware (else both), its formation instants (a gated formation's at its UTC gate), its start."""
    show = ctx.settings.show
    forms = [0.0] + [s.end_time_s if s.gate_at_s is None else s.gate_at_s for s in stages]
    start = show.start_time_utc_s if show.gated else None
    return plan_families(traj, ctx.limits, show.firmware, forms, start, ctx.settings.margins.start_jitter_s)


def _margin_check(ctx: _Context, stages, traj: Trajectory, profile: str, focus=None):
    """The timing margin's check, in the planning metric: the start jitter's envelope (:func:`_jitter_envelope`)
    or, under the mission profile, every flight of the firmware family of the plan's missions, each UAV up to J
    late (:mod:`formation4d.missions.family`; both firmwares' unless the plan names one), proven by
    :func:`formation4d.missions.family.certify_family` on the plan's trajectory -- the function the export's
    check (:func:`formation4d.missions.replay.check_flown`) proves them with. ``focus`` as
    :func:`formation4d.verify.envelope.envelope_separation` takes it."""
    lim, pos_err = ctx.limits, ctx.settings.margins.position_error_m
    if profile != "mission":
        env = _jitter_envelope(ctx, stages)
        zk_traj = scaled_trajectory(traj, lim.vertical_scale)
        return envelope_separation(zk_traj, lim.safe_distance_m, env, pos_err, focus=focus)
    show = ctx.settings.show
    fams = _families(ctx, stages, traj)
    names = show.firmware or "px4 and ardupilot"
    label = f"the {names} missions' family ({family_text(show.firmware or 'px4')}), {fams[0].clocks}"
    return certify_family(traj, fams, lim.safe_distance_m, lim.vertical_scale, pos_err, focus=focus, label=label)


def _focus_spans(focus, timings, jitter_s: float):
    """``focus`` ``(uavs, stage numbers)`` as :func:`formation4d.verify.envelope.envelope_separation` takes it:
    the stages' real-time spans (a UAV J late sees a plan instant up to J later; padded by J either side)."""
    if focus is None:
        return None
    uavs, ks = focus
    J = float(jitter_s)
    spans = [(float(timings[k].rest_s[0]) - J, float(timings[k].rest_s[-1]) + 2 * J) for k in sorted(ks)]
    return (None if uavs is None else sorted(uavs)), spans


def _corners(rest_t, pos, keep_times, own=None, traj=None, tol_m: float = 1e-9):
    """Per-UAV corner waypoints: every rest instant, except where the UAV hovers on both sides of it. ``own``:
    per UAV further instants at which it alone is at rest (a delayed departure; ``traj`` gives the positions)."""
    out = []
    keep_t = np.isin(rest_t, np.asarray(keep_times, dtype=float))  # the same for every UAV: once
    keep = np.ones((pos.shape[0], len(rest_t)), bool)
    if len(rest_t) > 2:  # every UAV at once (the same element-wise arithmetic as one alone)
        still = np.linalg.norm(np.diff(pos, axis=1), axis=2) <= tol_m
        keep[:, 1:-1] = ~(still[:, :-1] & still[:, 1:]) | keep_t[None, 1:-1]
    for i in range(pos.shape[0]):
        if own is not None and len(own[i]):
            t_i = np.unique(np.concatenate([rest_t, own[i]]))
            p = Trajectory(traj.times_s, traj.coeffs[i : i + 1]).positions_at(t_i)[0]
            out.append(_corners(t_i, p[None], keep_times, tol_m=tol_m)[0])
            continue
        out.append((rest_t[keep[i]], pos[i][keep[i]]))
    return out


def _uav_corners(traj: Trajectory, keep_times, tol_mps: float = 1e-9, tol_m: float = 1e-9):
    """Per-UAV corner waypoints of a mission-profile plan: every breakpoint at which the UAV is at rest (its own
    departures after a wait included: UAVs no longer share their rest instants), except inside a hover."""
    t = traj.times_s
    v = np.linalg.norm(traj.derivative_at(t, 1), axis=2)
    pos = traj.positions_at(t)
    keep_t = np.isin(t, np.asarray(keep_times, dtype=float))
    out = []
    for i in range(traj.n_uavs):
        m = v[i] <= tol_mps
        m[0] = m[-1] = True
        ti, pi, ki = t[m], pos[i, m], keep_t[m]
        keep = np.ones(len(ti), bool)
        if len(ti) > 2:
            still = np.linalg.norm(np.diff(pi, axis=0), axis=1) <= tol_m
            keep[1:-1] = ~(still[:-1] & still[1:]) | ki[1:-1]
        out.append((ti[keep].copy(), pi[keep].copy()))
    return out
