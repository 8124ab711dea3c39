"""Timing margins in the time law: guard holds where phases meet, per-UAV departure delays, slowing last.

With clocks up to J apart (:mod:`formation4d.verify.envelope`) a plan's pairs fail in two ways. *Across phases*: UAV i
still finishing one phase while UAV j, on time, has begun the next -- paths that never meet at one instant may
meet then. A hover between the two phases as long as the clocks' spread (less any hover already there) makes
every window [t - J, t] hold motion of one phase at most, so those pairs are as safe as the phases themselves:
a *guard hold*, placed only at the phase boundaries where a failing pair's window straddles two motion phases,
its length J minus the gap already there. *Within a phase*: two UAVs deconflicted only in time (one passes
behind the other, or they fly one behind the other on one line). There one of the two waits at the phase's start
while the others go (:func:`delay_phases`): the smallest multiple of J / :data:`DELAY_GRAIN` after which the pair
keeps its distance for every lag in [-J, J] (sampled, :func:`_delay_choice`), so the pair keeps the order it was
planned with whatever the clocks do; the phase grows only where a delayed UAV then arrives after the phase's end
(a UAV with a short leg spends its own slack). So a UAV may wait, in all, its own slack in the phase (before any
delay: the time from its coming to rest to the phase's end, which costs no flight time -- the inner UAVs of a
formation that grows, each waiting for the one outside it, have the most) plus at most :data:`MAX_DELAY_STEPS` x
J (the caller may set more: a mission phase, which is never slowed, up to what keeping the pair apart in space
costs, :func:`formation4d.plan._lift_cost_s`). Only past that is the phase slowed down (its profile's speed
shrinks, so the clocks' spread covers less of it), by 1.25x a round, then the last step bisected (slowed no more
than needed), and never so far that the phase's fastest UAV flies slower than :data:`MIN_CRUISE_MPS` -- what
firmware still flies as commanded. A pair no delay clears in a phase that is never slowed is given up (the
caller keeps it apart in space).

:func:`clear_timing` drives the rounds: build the plan with the current guards, delays and stretches, check it
with the envelope bound, read the failing pairs' windows, add guards, delays or stretches, again -- until it
holds, or nothing more can be done (the last plan is returned; the caller refuses it as unverified). After the
first round only what a change can touch is re-checked (the changed UAVs' pairs over the changed stages); a plan
is only ever accepted on a full check.

Written by hand: the choice of who waits and for how long is this planner's own; the trajectories are shifted
with :func:`formation4d.trajectory.taylor_shift` and checked by :mod:`formation4d.verify.envelope`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry import segment_distance
from ..missions.facts import PX4
from ..trajectory import Trajectory, per_uav_segments, taylor_shift

__all__ = [
    "MIN_CRUISE_MPS",
    "StageTiming",
    "Clearance",
    "hold_at_rests",
    "delay_phases",
    "MAX_DELAY_STEPS",
    "DELAY_GRAIN",
    "clear_timing",
    "phase_peak_speeds",
    "margin_cost",
]

MIN_CRUISE_MPS = PX4.min_cruise_mps
"""Slowing stops before a phase's fastest UAV would fly below this (m/s). PX4 scales only the horizontal part
of a slower leg (``clampToXYNorm`` accuracy 0.5, :attr:`formation4d.missions.facts.Firmware.min_cruise_mps`), and its
vertical auto speeds ``MPC_Z_V_AUTO_UP`` / ``_DN`` have a minimum of 0.5 m/s
(``src/modules/mc_pos_control/multicopter_position_control_limits_params.c``; the horizontal default
``MPC_XY_CRUISE`` itself has ``@min 3`` there, a mission's DO_CHANGE_SPEED may ask for less)."""

STRETCH_STEP = 1.25
"""Each round slows a failing phase by this factor."""
REFINE_STEPS = 3
"""Once the margin holds, each slowed phase's last step is bisected this many times (geometrically): it is slowed
no more than needed, to within 1.25^(1/8) (3 %)."""


@dataclass(frozen=True)
class StageTiming:
    """How one stage was built, as :func:`clear_timing` needs it: its start, its rest instants (absolute), and
    for every interval between them the original phase it flies (an index into the time law's phases) or
    None for a guard hold."""

    start_s: float
    rest_s: np.ndarray
    phase_of: tuple
    uav_instants: tuple = ()
    """Per UAV the instants (absolute) inside a delayed phase at which it starts or stops moving (its own rest
    points beyond the fleet's ``rest_s``; empty without delays)."""


@dataclass(frozen=True)
class Clearance:
    """What the rounds added: per stage the guard holds ``{phase index: seconds}`` (a hover before that phase),
    the stretch per phase and the per-UAV delays ``{phase index: (N,) seconds}``; and how many rounds were run."""

    guards: tuple
    stretch: tuple
    rounds: int
    notes: tuple = field(default=())
    delays: tuple = field(default=())
    stuck: tuple = field(default=())
    """``(stage, i, j)`` (0-based) per pair that no delay within its room (slack and bound) cleared in a phase
    that is never slowed: what the time law leaves to the avoidance."""

    def guard_s(self, k: int) -> float:
        return float(sum(self.guards[k].values()))

    def delay_s(self, k: int) -> float:
        """The per-UAV delays of stage k: per delayed phase its largest, summed -- at most how much longer the stage
        is for them (a phase grows only as far as a delayed UAV arrives after its end, :func:`delay_phases`)."""
        if not self.delays:
            return 0.0
        return float(sum(float(np.max(d)) for d in self.delays[k].values()))

    def delayed_uavs(self, k: int) -> int:
        """How many (UAV, phase) departures of stage k are delayed."""
        if not self.delays:
            return 0
        return int(sum(int((np.asarray(d) > 0).sum()) for d in self.delays[k].values()))

    def slowed(self, k: int) -> int:
        s = self.stretch[k]
        return 0 if s is None else int((np.asarray(s) > 1.0).sum())


def hold_at_rests(traj: Trajectory, rest_s: np.ndarray, guards: dict):
    """``traj`` (one stage from t = 0, every UAV at rest at each of ``rest_s``) with a hover of ``guards[q]``
    seconds inserted before phase q (at ``rest_s[q]``). Returns ``(trajectory, rest instants, phase_of)``:
    the new rest instants (both ends of every hover) and, per interval between them, the original phase index
    or None for a guard."""
    rest = np.asarray(rest_s, dtype=float)
    phase_of = list(range(len(rest) - 1))
    if not guards:
        return traj, rest, tuple(phase_of)
    times, coeffs = traj.times_s.copy(), traj.coeffs
    new_rest = list(rest)
    for q in sorted(guards, reverse=True):  # from the back: earlier instants stay put
        h = float(guards[q])
        if h <= 0 or not 0 <= q < len(rest) - 1:
            continue
        t = rest[q]
        k = int(np.argmin(np.abs(times - t)))
        if abs(times[k] - t) > 1e-9 * max(1.0, abs(t)):
            raise ValueError(f"guard hold at {t:g} s: not a breakpoint of the stage")
        hover = np.zeros((coeffs.shape[0], 1, 4, 3))
        hover[:, 0, 0] = Trajectory(times, coeffs).positions_at([t])[:, 0]
        coeffs = np.concatenate([coeffs[:, :k], hover, coeffs[:, k:]], axis=1)
        times = np.concatenate([times[: k + 1], [times[k] + h], times[k + 1 :] + h])
        new_rest = [r + h if r > t + 1e-12 else r for r in new_rest]
        new_rest.insert(q + 1, t + h)
        phase_of.insert(q, None)
    return Trajectory(times, coeffs), np.asarray(new_rest), tuple(phase_of)


def delay_phases(traj: Trajectory, rest_s, phase_of, delays: dict):
    """``traj`` (one stage, every UAV at rest at each of ``rest_s``; ``phase_of`` as :func:`hold_at_rests`
    returns it) with *per-UAV departure delays*: in the interval flying phase q, UAV i waits ``delays[q][i]``
    seconds at the interval's start, flies its own motion of the interval unchanged, and waits out the rest;
    the interval grows only as far as a delayed UAV's motion then ends after it (by the largest of each UAV's
    own end of motion there plus its delay, minus the interval's end, if positive: a UAV with a short leg
    spends its slack first), the fleet is at rest at both its ends as before. Returns
    ``(trajectory, rest instants, per-UAV instants)``: the new rest instants and per UAV the instants (from the
    stage's start) at which it starts or stops moving inside a delayed interval -- its own rest points.

    A delay changes *when* a UAV flies its leg, never the leg: the paths are the same straight legs, so the
    exact verifier and the envelope bound read the delays from the trajectory itself."""
    rest = np.asarray(rest_s, dtype=float)
    n = traj.n_uavs
    if not delays or not n:
        return traj, rest, tuple(np.zeros(0) for _ in range(n))
    m_of = {q: m for m, q in enumerate(phase_of) if q is not None}
    t = traj.times_s
    moves = np.abs(traj.coeffs[:, :, 1:]).max(axis=(2, 3)) > 0.0  # (N, P) the pieces in which a UAV moves
    grow = np.zeros(len(rest) - 1)  # per interval: how much later its delayed UAVs now finish than it did
    dly = np.zeros((n, len(rest) - 1))
    stop = np.tile(rest[1:], (n, 1))  # per UAV and interval: when its own motion there ends (plan instants)
    for q, d in delays.items():
        if q in m_of:
            m = m_of[q]
            d = np.maximum(np.asarray(d, dtype=float), 0.0)
            dly[:, m] = d
            inside = (t[:-1] >= rest[m] - 1e-12) & (t[1:] <= rest[m + 1] + 1e-12)
            stop[:, m] = np.where(moves & inside, t[1:], rest[m]).max(axis=1) if inside.any() else rest[m]
            grow[m] = max(float((stop[:, m] + d).max()) - rest[m + 1], 0.0) if len(d) else 0.0
    if not np.any(dly > 0):
        return traj, rest, tuple(np.zeros(0) for _ in range(n))
    before = np.concatenate([[0.0], np.cumsum(grow)])  # how much later every original rest instant comes
    pos = traj.positions_at(rest)  # (N, R, 3)
    new_rest = rest + before
    cuts = [new_rest]
    # every UAV's own breakpoints (where its motion changes), moved by its own delay of their interval: the
    # fleet's breakpoints moved by every delay made the pieces (and the N x K coefficients) grow by the number
    # of distinct delays -- 5.6 GB for a 300-UAV mission plan
    own = [np.append(t0, t1[-1:]) for t0, t1, _c in per_uav_segments(traj)]
    bp = np.concatenate(own)
    uav_of = np.repeat(np.arange(n), [len(o) for o in own])
    for m in range(len(rest) - 1):
        inside = (bp >= rest[m] - 1e-12) & (bp <= rest[m + 1] + 1e-12)
        c = bp[inside] + before[m] + dly[uav_of[inside], m]
        cuts.append(c[c <= new_rest[m + 1] + 1e-12])  # past it: that UAV is done, at rest
    T = np.unique(np.concatenate(cuts))
    T = T[np.concatenate([[True], np.diff(T) > 1e-12])]
    mid = (T[:-1] + T[1:]) / 2
    m_p = np.clip(np.searchsorted(new_rest, mid, side="right") - 1, 0, len(rest) - 2)  # (P,) interval of each piece
    shift = before[m_p][None, :] + dly[:, m_p]  # (N, P)
    tau = mid[None, :] - shift  # the original instant each UAV flies there
    k = np.clip(np.searchsorted(t, tau, side="right") - 1, 0, traj.n_pieces - 1)
    rows = np.broadcast_to(np.arange(n)[:, None], k.shape)
    coeffs = taylor_shift(traj.coeffs[rows, k], T[:-1][None, :] - shift - t[k])
    early = tau < rest[m_p][None, :]  # waiting for its delayed departure
    late = tau > rest[m_p + 1][None, :]  # arrived, waiting for the interval's end
    for mask, at in ((early, pos[rows, m_p[None, :]]), (late, pos[rows, m_p[None, :] + 1])):
        coeffs[mask] = 0.0
        coeffs[mask, 0] = at[mask]
    instants = []
    moving = np.abs(pos[:, 1:] - pos[:, :-1]).max(axis=2) > 1e-9  # (N, R - 1)
    for i in range(n):
        own = []
        for m in np.flatnonzero(dly.max(axis=0) > 0):
            if moving[i, m]:  # it flies in this interval: its own rests
                lo, hi = new_rest[m], new_rest[m + 1]
                own += [x for x in (lo + dly[i, m], stop[i, m] + before[m] + dly[i, m]) if lo + 1e-9 < x < hi - 1e-9]
        instants.append(np.asarray(own))
    return Trajectory(T, coeffs), new_rest, tuple(instants)


def phase_peak_speeds(traj: Trajectory, rest_s) -> np.ndarray:
    """(P,) the fastest 3D speed of any UAV in each interval between consecutive ``rest_s`` (sampled at every
    breakpoint and piece middle: exact for trapezoids and S-curves, whose peak is a cruise or a piece end)."""
    rest = np.asarray(rest_s, dtype=float)
    t = traj.times_s
    mids = (t[:-1] + t[1:]) / 2
    samples = np.sort(np.concatenate([t, mids]))
    v = np.linalg.norm(traj.derivative_at(samples, 1), axis=2).max(axis=0) if traj.n_uavs else np.zeros(len(samples))
    out = np.zeros(max(len(rest) - 1, 0))
    for q in range(len(out)):
        m = (samples >= rest[q] - 1e-9) & (samples <= rest[q + 1] + 1e-9)
        out[q] = float(v[m].max()) if m.any() else 0.0
    return out


def _slack_s(traj: Trajectory, a: float, b: float) -> np.ndarray:
    """(N,) how long before ``b`` each UAV comes to rest for good in the interval [a, b] (its trajectory's
    breakpoints: a hover is a constant piece), i.e. how much later it could leave without arriving after b."""
    t = traj.times_s
    T = np.unique(np.concatenate([[a, b], t[(t > a) & (t < b)]]))
    p = traj.positions_at(T)  # (N, M, 3)
    at_end = np.abs(p - p[:, -1:]).max(axis=2) <= 1e-9
    settled = np.flip(np.logical_and.accumulate(np.flip(at_end, axis=1), axis=1), axis=1)  # at rest from there on
    return b - T[np.argmax(settled, axis=1)]


MAX_DELAY_STEPS = 3
"""A UAV's departure in one phase is delayed by at most this many times J in all beyond its own slack there; a
pair that needs more is slowed."""
DELAY_GRAIN = 8
"""Delays are multiples of J / DELAY_GRAIN, the smallest one that clears the pair (sampled) is taken."""


def _compiled_first_clear_step():
    """:func:`._delay_kernels.first_clear_step`, or None without numba."""
    try:
        from ._delay_kernels import first_clear_step
    except ImportError:
        return None
    return first_clear_step


def _delay_choice(traj: Trajectory, span, pair, shifts: dict, J: float, safe_m: float, room_s):
    """Which UAV of a failing ``pair`` (0-based) to delay in the interval ``span`` (a, b) (plan instants, every
    UAV at rest at both ends), and by how much: the smallest extra delay (a multiple of J / DELAY_GRAIN, at
    most ``room_s[u]``) after which that UAV keeps ``safe_m`` (and 1 % more, for the sampling) from the other for
    every lag in [-J, J], sampled every J / DELAY_GRAIN s, with the departures already moved this round
    (``shifts`` {uav: extra seconds}); of the two UAVs the one that needs less, on a tie the one that stays
    farther from everyone else (new conflicts are the next round's). Returns ``(uav, seconds)`` or
    None when neither clears within its room. A heuristic for the choice only: the envelope bound checks the
    plan that results."""
    a, b = span
    g = DELAY_GRAIN
    h = J / g
    # the grid runs on past the interval as far as any UAV may leave late (its delay, the round's shifts, a lag)
    pad = int(math.ceil((max(room_s.values(), default=0.0) + max(shifts.values(), default=0.0) + 2 * J) / h))
    k = np.arange(-pad, int(math.ceil((b - a) / h)) + pad + 1)
    # who can come near: every UAV flies one straight leg in the interval (delays move it along the leg only)
    ends = traj.positions_at([a, b])
    i, j = pair
    near = np.flatnonzero(
        np.minimum(
            segment_distance(ends[i, 0], ends[i, 1], ends[:, 0], ends[:, 1]),
            segment_distance(ends[j, 0], ends[j, 1], ends[:, 0], ends[:, 1]),
        )
        < 2 * safe_m
    )
    sub = np.union1d(near, pair)
    at = {int(u): q for q, u in enumerate(sub)}
    X = Trajectory(traj.times_s, traj.coeffs[sub]).positions_at(np.clip(a + k * h, a, b))  # (M, G, 3) held at ends
    G = len(k)
    base = np.zeros(len(sub), np.int64)
    for u, e in shifts.items():
        if int(u) in at:
            base[at[int(u)]] = int(round(e / h))
    lags = np.arange(-g, g + 1)
    ar = np.arange(G)
    need = 1.01 * safe_m
    best = None
    for uu, vv in (pair, pair[::-1]):
        u, v = at[int(uu)], at[int(vv)]
        steps = np.arange(1, int(round(room_s[uu] / h)) + 1)
        if not len(steps):
            continue
        kernel = _compiled_first_clear_step()
        if kernel is not None:  # the same first step, without the (E, L, G, 3) distances
            first = int(kernel(X[u], X[v], int(base[u]), int(base[v]), steps.astype(np.int64), lags, need))
            if first < 0:
                continue
            ok = [first]
            mine = X[u][np.clip(ar[None, :] - base[u] - steps[first : first + 1, None], 0, G - 1)]
            ok_row = 0
        else:
            pv = X[v][np.clip(ar[None, :] - base[v] - lags[:, None], 0, G - 1)]  # (L, G, 3) the partner at every lag
            mine = X[u][np.clip(ar[None, :] - base[u] - steps[:, None], 0, G - 1)]  # (E, G, 3) u at every delay
            dist = np.linalg.norm(mine[:, None] - pv[None], axis=3).min(axis=(1, 2))  # (E,)
            ok = np.flatnonzero(dist >= need)
            if not len(ok):
                continue
            ok_row = int(ok[0])
        e = int(steps[ok[0]])
        others = np.array([m for m in range(len(sub)) if m not in (u, v)], dtype=np.int64)
        me = mine[ok_row]
        rest = math.inf
        if len(others):  # the tie-break: how close u then comes to anyone else near, at the extreme lags and 0
            few = lags[:: g // 2] if g >= 2 else lags
            po = X[
                others[:, None, None],
                np.clip(ar[None, None, ::2] - base[others][:, None, None] - few[None, :, None], 0, G - 1),
            ]
            rest = float(np.linalg.norm(po - me[None, None, ::2], axis=3).min())
        score = (e, -rest)
        if best is None or score < best[1]:
            best = (int(uu), score)
    return None if best is None else (best[0], best[1][0] * h)


def clear_timing(
    build,
    n_stages: int,
    window_s: float,
    max_rounds: int = 40,
    min_cruise_mps: float = MIN_CRUISE_MPS,
    max_delay_s=None,
):
    """Add guard holds, per-UAV delays and (last) stretches until ``build``'s plan keeps the envelope (module
    docstring).

    ``build(guards, stretch, delays)`` -- per stage a dict {phase: hold seconds}, a stretch array or None and a
    dict {phase: (N,) departure delays, seconds} -- returns ``(plan, check, timings)``: any plan object, its
    :class:`~formation4d.verify.envelope.EnvelopeCheck` (or None when there is no margin to keep) and one
    :class:`StageTiming` per planned stage. Returns ``(plan, check, Clearance)`` for the first plan that keeps
    it, or the last one tried. ``window_s`` is the clocks' spread J, one for every stage or one per stage
    (ArduPilot's UTC gates re-synchronise the fleet: each stage its own).

    Per round and failing pair: where its window straddles two motion phases closer than J, a guard hold;
    else, inside one phase, the pair's later UAV (:func:`_delay_choice`) waits J more at that phase's start --
    a pair deconflicted in time, one passing behind the other or following it, then keeps the order it was
    planned with whatever the clocks do -- up to its own slack in that phase plus ``max_delay_s`` in all (one for
    every stage or one per stage; None: :data:`MAX_DELAY_STEPS` times the stage's J); past that, the phase is
    slowed (``STRETCH_STEP`` a round, never below ``min_cruise_mps``). Where a phase is never slowed
    (``min_cruise_mps`` inf: the mission profile, flown at the firmware's limits), the pair is given up
    (:attr:`Clearance.stuck`) and its stage left as it is -- the caller plans that stage's avoidance again with
    the pair kept apart, so delaying its other pairs now would be wasted -- while the rounds go on for the other
    stages, so that only the stages that need it are re-planned; the plan returned fails, checked in full."""
    guards = [dict() for _ in range(n_stages)]
    stretch = [None] * n_stages
    delays = [dict() for _ in range(n_stages)]
    per_stage = np.broadcast_to(np.asarray(window_s, dtype=float), (n_stages,)) if n_stages else np.zeros(1)
    J = float(per_stage.max())
    rooms = per_stage * MAX_DELAY_STEPS
    if max_delay_s is not None and n_stages:
        rooms = np.broadcast_to(np.asarray(max_delay_s, dtype=float), per_stage.shape)
    base_speed = None
    slack = {}
    notes = []
    stuck = set()

    def copies():
        return (
            [dict(g) for g in guards],
            [None if s is None else s.copy() for s in stretch],
            [{q: d.copy() for q, d in dl.items()} for dl in delays],
        )

    focus = None  # after a change: re-check only the pairs and stages it can have touched, certify in full
    for rounds in range(1, max_rounds + 1):
        plan_, check, timings = build(*copies(), focus)
        if check is None or J <= 0:
            break
        if check.ok:
            if focus is None:
                break
            focus = None
            continue
        traj = plan_.trajectory
        if base_speed is None:  # the unstretched phases' peak speeds: the floor for slowing
            base_speed = [phase_peak_speeds(traj, tm.rest_s) for tm in timings]
        # every built interval of the whole plan, in time order: (start, end, stage, phase or None, moving)
        spans = []
        for k, tm in enumerate(timings):
            pos = traj.positions_at(tm.rest_s)
            for m, q in enumerate(tm.phase_of):
                moving = bool(np.abs(pos[:, m + 1] - pos[:, m]).max() > 1e-9) if q is not None else False
                spans.append((float(tm.rest_s[m]), float(tm.rest_s[m + 1]), k, q, moving))
        motion = [s for s in spans if s[4]]
        add_guard, add_slow, moved = {}, set(), {}
        given_up = {k for k, _i, _j in stuck}
        for c in check.conflicts:
            lo, hi = c.t_from_s - J, c.t_to_s  # the plan instants the two UAVs may be at
            hit = [x for x in motion if x[1] > lo + 1e-9 and x[0] < hi - 1e-9]
            crossed = False
            for a, b in zip(hit[:-1], hit[1:]):
                gap = b[0] - a[1]
                jb = float(per_stage[b[2]])  # the spread where the later phase starts
                if gap < jb - 1e-9:  # two motion phases closer in time than the clocks' spread
                    key = (b[2], b[3])
                    add_guard[key] = max(add_guard.get(key, 0.0), jb - gap)
                    crossed = True
            if crossed:
                continue
            pair = (c.pair[0] - 1, c.pair[1] - 1)
            for x in hit:
                if x[2] in given_up:  # that stage's avoidance changes (its pairs kept apart): leave it be
                    continue
                key = (x[2], x[3])
                shifts = moved.setdefault(key, {})
                if any(u in shifts for u in pair):  # one of them already moved this round: look again next round
                    continue
                jx = float(per_stage[x[2]])  # this stage's clocks' spread
                if jx <= 0:
                    continue
                cur = delays[x[2]].get(x[3])
                if key not in slack:  # its UAVs' slack before any delay: waiting within it costs no flight time
                    slack[key] = _slack_s(traj, x[0], x[1])
                room = {
                    u: float(rooms[x[2]]) + float(slack[key][u]) - (0.0 if cur is None else float(cur[u])) for u in pair
                }
                got = _delay_choice(traj, (x[0], x[1]), pair, shifts, jx, check.safe_distance_m, room)
                if got is not None:
                    shifts[got[0]] = got[1]
                elif math.isfinite(min_cruise_mps):
                    add_slow.add(key)
                else:  # never slowed: the time law gives this pair up, the rounds go on for the other stages
                    stuck.add((x[2], *sorted(pair)))
                    notes.append(
                        f"stage {x[2] + 1}: phase {x[3] + 1} fails the timing margin (flown at the firmware's "
                        "limits: never slowed)"
                    )
        changed = False
        touched_k = {k for (k, q), h in add_guard.items() if h > 1e-9} | {k for k, _q in add_slow}
        touched_u = {u for c in check.conflicts for u in (c.pair[0] - 1, c.pair[1] - 1)}
        for (k, q), h in add_guard.items():
            if h > 1e-9:
                guards[k][q] = guards[k].get(q, 0.0) + h
                changed = True
        for (k, q), shifts in moved.items():
            if not shifts:
                continue
            d = delays[k].get(q)
            d = np.zeros(traj.n_uavs) if d is None else d
            for u, e in shifts.items():
                d[u] += e
            delays[k][q] = d
            touched_k.add(k)
            touched_u |= set(shifts)
            changed = True
        for k, q in sorted(add_slow):
            n_ph = len(base_speed[k])
            if stretch[k] is None:
                stretch[k] = np.ones(n_ph)
            if q >= len(stretch[k]):
                continue
            top = base_speed[k][q] / min_cruise_mps if q < len(base_speed[k]) else 1.0
            new = min(stretch[k][q] * STRETCH_STEP, max(top, 1.0))
            if new > stretch[k][q] * (1 + 1e-9):
                stretch[k][q] = new
                changed = True
            else:
                notes.append(
                    f"stage {k + 1}: phase {q + 1} is at the slowest speed firmware flies "
                    f"({min_cruise_mps:g} m/s) and still fails the timing margin"
                )
        if not changed:
            if focus is None:
                break
            focus = None  # nothing more to do for what the focused check found: certify in full
            continue
        # a guard hold only lengthens a gap (no new conflict), a delay touches its UAV's pairs, a slower phase
        # every pair in it; stages left alone are only shifted in time
        focus = (None if add_slow else touched_u, touched_k)
    if focus is not None and check is not None and J > 0:  # the rounds ran out on a focused check: certify
        plan_, check, timings = build(*copies(), None)
        rounds += 1
    if check is not None and check.ok and J > 0:  # slowed only as much as needed: bisect each slowed phase
        for k in range(n_stages):
            for q in [] if stretch[k] is None else np.flatnonzero(stretch[k] > 1.0):
                hi = float(stretch[k][q])
                lo = max(1.0, hi / STRETCH_STEP)
                for _ in range(REFINE_STEPS):
                    mid = math.sqrt(lo * hi)
                    g2, trial, d2 = copies()
                    trial[k][q] = mid
                    p2, c2, _t = build(g2, trial, d2, None)
                    rounds += 1
                    if c2 is not None and c2.ok:
                        hi, plan_, check = mid, p2, c2
                        stretch = trial
                    else:
                        lo = mid
    return (
        plan_,
        check,
        Clearance(
            tuple(guards), tuple(stretch), rounds, tuple(dict.fromkeys(notes)), tuple(delays), tuple(sorted(stuck))
        ),
    )


def margin_cost(stages):
    """What the timing margin cost, from the stages of a plan (:class:`formation4d.plan.StagePlan`, those with
    ``unmargined_s``): ``(with_s, without_s, statement)`` summed over them, or None when no stage records it."""
    rec = [s for s in stages if getattr(s, "unmargined_s", None) is not None]
    if not rec:
        return None
    with_s = float(sum(s.duration_s for s in rec))
    without_s = float(sum(s.unmargined_s for s in rec))
    parts = []
    for s in rec:
        how = [f"{s.guard_s:.2f} s of guard holds"] if s.guard_s > 0 else []
        if getattr(s, "delayed_uavs", 0):
            how.append(f"{s.delayed_uavs} departure(s) delayed, {s.delay_s:.2f} s")
        if s.slowed_phases:
            how.append(f"{s.slowed_phases} phase(s) slowed")
        if s.layers_used and s.duration_s > s.unmargined_s + 1e-9 and not how:
            how.append("layered for the clocks")
        parts.append(
            f"stage {s.index} {s.duration_s:.2f} s vs {s.unmargined_s:.2f} s" + (f" ({', '.join(how)})" if how else "")
        )
    ratio = with_s / without_s if without_s > 0 else 1.0
    return (
        with_s,
        without_s,
        (
            f"{with_s - without_s:.2f} s of flight for the timing margin: {with_s:.2f} s with it, "
            f"{without_s:.2f} s without ({ratio:.3f}x); " + "; ".join(parts)
        ),
    )
