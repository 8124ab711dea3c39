"""Per-UAV departures in the mission profile: where what the firmware flies is unsafe, change when a UAV flies.

Under the ``mission`` profile (:mod:`formation4d.timelaw.smooth`) every UAV flies each phase's leg rest to rest at
the firmware's full limits, so a UAV with a short leg has *slack*: the phase lasts as long as its most demanding
UAV's leg. By default a UAV leaves at once and waits at its leg's end. That is where the mission motion fails to
verify: a UAV with a short leg arrives early and waits at a point another UAV passes later, or one leaves early
and overtakes another's path before that one has moved on.

The cure is in the plan, not in the profile: a UAV may spend its slack (or part of it) waiting at its *start*
instead -- still the same rest-to-rest leg at the full limits, a longer hold at the waypoint before it, which
every firmware flies (PX4: the hold of the previous waypoint; ArduPilot: its NAV_DELAY). :func:`choose_departures`
finds, phase by phase, the pairs whose legs come within the safe distance (only they can meet in that phase:
every UAV is at rest at the phase's ends) and checks each pair alone with the exact verifier (with a start
jitter J: the windowed envelope bound, :func:`formation4d.verify.envelope.envelope_separation`); for each failing
pair it moves one of the pair's two UAVs (min-conflicts local search): each UAV's waits on a small ascending grid
-- shares of its slack (:data:`SHARES`), past it (:data:`BEYOND`), with J also steps of J/2 -- are judged exactly
against the UAVs whose legs come within the safe distance of its own in that phase, at their current waits (no
other UAV can meet it there, whatever the timing: two legs farther apart than d are clear for every clock), by
(failing pairs, how much the phase grows, -worst distance); the better of the two moves is made, even when it only
trades one failing pair for another (a UAV never returns to a wait it failed at: a tabu list). Rounds repeat until
the stage verifies, nothing changes, or :data:`MAX_ROUNDS`; the best state seen is kept.
With the firmware family (``family``: the same legs flown with or without the jerk limit, as
:mod:`formation4d.missions.family` bounds them) every candidate is judged for all its flights at once, inside one
:func:`~formation4d.verify.envelope.flight_envelope`. Failures across a phase boundary (a window straddling two
phases) are the guard holds'
(:mod:`formation4d.timelaw.clearance`). The whole plan is verified exactly afterwards anyway.

Written by hand: a greedy search over a handful of delays per failing pair, judged by formation4d's own exact
verifiers; no library schedules rest-to-rest legs against an exact 4D separation check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..geometry import point_segment_distance, segment_pairs_within
from ..progress import emit
from ..settings import Limits
from ..verify.envelope import (
    FAMILY_STEP_S,
    Refinement,
    ShiftedPairs,
    flight_envelope,
    leg_table,
    shifted_pair_bounds,
    start_jitter_envelope,
)
from ..verify.polynomial import min_separation_trajectory
from .profiles import rest_to_rest
from .smooth import leg_profile, mission_phase, phase_limits

__all__ = ["SHARES", "BEYOND", "MAX_OPTIONS", "MAX_ROUNDS", "Departures", "choose_departures", "mission_phases"]

SHARES = tuple(k / 8 for k in range(9))
"""The shares of its slack a UAV may wait at its start (0: leave at once; 1: arrive as the phase ends)."""
BEYOND = (1.0, 2.0, 4.0)
"""Waits past the slack tried too, in multiples of the start jitter J (or of 0.5 s without one): the phase is
lengthened so that one UAV passes behind another by the clocks' spread."""
MAX_OPTIONS = 16
"""With a start jitter, a UAV's waits are also tried in steps of J/2, at most this many (coarser on long slacks)."""
MAX_ROUNDS = 12
"""Rounds of the search per stage (each: one build and one exact check of the whole stage)."""
CLUSTER_GRID_S = 0.05
"""The exact search over a failing cluster (after the rounds) tries every wait on this grid."""
CLUSTER_CAPS_S = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
"""... first within every UAV's slack, then with the phase lengthened by each of these in turn."""
MAX_CLUSTER = 10
"""The exact search takes a failing pair's UAVs and their neighbours, at most this many UAVs (then 1, 2, 3 hops)."""
MAX_NODES = 5_000
"""... and gives up on a cluster after this many steps of its depth-first search."""
_COARSE = Refinement(tolerance_m=math.inf, min_width_s=0.01)
"""How finely the candidates' envelope bound is refined (sound either way; the stage is checked finely)."""
_BATCH = 6
"""A UAV's candidate waits are judged this many at a time (ascending: the search stops at the first that clears
its pairs without lengthening the phase)."""


@dataclass(frozen=True)
class Departures:
    """What :func:`choose_departures` chose for one stage."""

    waits_s: np.ndarray
    """(P, N) per phase and UAV the seconds waited at its start before its leg."""
    moved: int
    """How many (phase, UAV) departures differ from leaving at once."""
    lengthened_s: float
    """How much longer the stage is for waits past a UAV's slack."""
    rounds: int
    ok: bool
    """Whether every pair of every phase verified alone: exactly, and within the envelope with a start jitter
    (pairs across a phase boundary are the guard holds', and the whole plan is verified afterwards)."""
    failure: str = ""


def mission_phases(times_s, positions_m, limits: Limits, phase_breaks=None):
    """Per phase of :func:`formation4d.timelaw.smooth.smooth_stage` (mission profile, not stretched, no waits):
    ``(duration_s, a, b, leg durations (N,))`` with a, b the grid indices of its ends (legs 0 where nothing
    moves)."""
    K = positions_m.shape[1]
    breaks = np.arange(K) if phase_breaks is None else np.unique(np.asarray(phase_breaks, dtype=np.int64))
    out = []
    for a, b in zip(breaks[:-1], breaks[1:]):
        delta = positions_m[:, b] - positions_m[:, a]
        if not np.any(np.abs(delta) > 0):
            out.append((max(float(times_s[b] - times_s[a]), 0.0), int(a), int(b), np.zeros(len(delta))))
            continue
        legs = np.array([leg_profile(d, limits)[0].duration_s if np.any(d != 0) else 0.0 for d in delta])
        out.append((rest_to_rest(1.0, *phase_limits(delta, limits)).duration_s, int(a), int(b), legs))
    return out


_PAD_M = 1e-3
"""A danger zone's reach is padded by this much (round-off; the legs' radii are added too)."""
_ARC_PAD_M = 1e-5
"""... and its arc along the leg by this much (a leg may step back by round-off, 1e-6 m: verify.envelope)."""
_TAU_STEP_S = 0.005
"""Plan-time samples of each leg's progress, for the instants of its danger zone (sound at any step)."""


def _danger_arcs(a0, a1, b0, b1, reach_m):
    """Per pair, the arc ``[lo, hi]`` along leg a0 -> a1 (metres from a0) where the leg comes within ``reach_m``
    of segment b0-b1 (``lo > hi``: nowhere). The distance to a segment is convex along a line, so the set is one
    interval: its nearest point by ternary search, its ends by bisection, each rounded outwards."""
    L = np.linalg.norm(a1 - a0, axis=1)
    u = np.where(L[:, None] > 0, (a1 - a0) / np.where(L > 0, L, 1.0)[:, None], 0.0)

    def f(s):
        return point_segment_distance(a0 + s[:, None] * u, b0, b1)

    lo, hi = np.zeros(len(L)), L.copy()
    for _ in range(60):  # ternary search: the nearest point (convex)
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        left = f(m1) <= f(m2)
        lo, hi = np.where(left, lo, m1), np.where(left, m2, hi)
    s_min = (lo + hi) / 2
    inside = f(s_min) < reach_m
    ends = []
    for end in (np.zeros(len(L)), L):  # bisection between the nearest point (in) and the leg's end (out)
        near, far = s_min.copy(), end.copy()
        for _ in range(50):
            mid = (near + far) / 2
            m_in = f(mid) < reach_m
            near, far = np.where(m_in, mid, near), np.where(m_in, far, mid)
        ends.append(np.where(f(end) < reach_m, end, far))  # ``far`` is out: the arc lies inside it
    return np.where(inside, ends[0], np.inf), np.where(inside, ends[1], -np.inf), L


def _enter_s(t_g, bound_g, off_g, tau_s: float) -> float:
    """The earliest real instant at which a window bound (nondecreasing; ``bound_g`` = ``t_g`` + ``off_g`` on the
    grid, offsets held outside it) can reach plan instant ``tau_s``, rounded down to the grid."""
    if tau_s == -np.inf:
        return -np.inf
    k = int(np.searchsorted(bound_g, tau_s, side="left")) - 1  # the last grid instant before it
    if k < 0:
        return float(tau_s - off_g[0])
    if k == len(t_g) - 1:
        return float(max(t_g[-1], tau_s - off_g[-1]))
    return float(t_g[k])


def _leave_s(t_g, bound_g, off_g, tau_s: float) -> float:
    """The latest real instant at which a window bound can still be at or before plan instant ``tau_s``,
    rounded up to the grid."""
    if tau_s == np.inf:
        return np.inf
    k = int(np.searchsorted(bound_g, tau_s, side="right"))  # the first grid instant past it
    if k == 0:
        return float(tau_s - off_g[0])
    if k == len(t_g):
        return float(max(t_g[-1], tau_s - off_g[-1]))
    return float(t_g[k])


class _PhaseJudge:
    """One phase's close pairs judged alone for any waits. The phase flown by every UAV at wait 0 and its envelope
    (start jitter J; with a family, every flight of it, each UAV up to J late) are built once: a UAV waiting w is
    that motion and its window delayed by w, exactly (:func:`~formation4d.verify.envelope.shifted_pair_bounds`,
    the bound of :func:`~formation4d.verify.envelope.envelope_separation`). Before that, a sound filter per pair:
    the real-time span in which each of its UAVs can be in its *danger zone* -- the arc of its leg that comes
    within the safe distance of the other's leg (:func:`_danger_arcs`) -- at wait 0; delayed by the waits, two
    disjoint spans need no test (no conflict is possible unless both are in theirs at once). Without a jitter and
    a family the pair is checked exactly (:func:`~formation4d.verify.polynomial.min_separation_trajectory`).
    Results are kept per (pair, waits): ``(fails, distance)`` -- for a failing pair a distance it is seen to reach,
    else a lower bound of its distance (inf: filtered)."""

    def __init__(self, p0, p1, duration_s: float, models, safe_m: float, window_s: float, pairs):
        n = len(p0)
        self.p0, self.p1, self.duration_s, self.models = p0, p1, float(duration_s), models
        self.safe_m, self.exact = float(safe_m), window_s <= 0 and len(models) == 1
        self.traj = mission_phase(p0, p1, duration_s, models[0], np.zeros(n))
        if len(models) == 1:
            self.env = start_jitter_envelope(window_s)
        else:
            flights = [self.traj] + [mission_phase(p0, p1, duration_s, lim, np.zeros(n)) for lim in models[1:]]
            self.env = flight_envelope(self.traj, flights, window_s, dt_s=FAMILY_STEP_S)
        try:
            self.legs = leg_table(self.traj)
        except ValueError:  # the bound cannot read the legs: nothing is proven, every pair fails
            self.legs = None
        self.refine = replace(_COARSE, interval_s=min(1.0, max(self.env.widest_s / 2.0, 0.05)))
        self.span_s = self.env.real_span(float(self.traj.times_s[0]), float(self.traj.times_s[-1]))
        self.results = {}
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        self.index = {(int(i), int(j)): k for k, (i, j) in enumerate(pairs)}
        self.zones = self._zones(pairs)  # (P, 2, 2): per pair, for its first and second UAV, (enter, leave) s

    def _zones(self, pairs):
        out = np.empty((len(pairs), 2, 2))
        if not len(pairs):
            return out
        n = len(self.p0)
        r = np.zeros(n) if self.legs is None else self.legs.radius_m
        i, j = pairs[:, 0], pairs[:, 1]
        reach = self.safe_m + r[i] + r[j] + _PAD_M
        tau = np.unique(np.concatenate([self.traj.times_s, np.arange(0.0, float(self.traj.times_s[-1]), _TAU_STEP_S)]))
        d = self.p1 - self.p0
        length = np.linalg.norm(d, axis=1)
        u = np.where(length[:, None] > 0, d / np.where(length > 0, length, 1.0)[:, None], 0.0)
        users = np.unique(pairs)
        prog = np.zeros((n, len(tau)))
        pos = self.traj.positions_at(tau)  # (N, M, 3)
        prog[users] = np.maximum.accumulate(
            np.einsum("nmk,nk->nm", pos[users] - self.p0[users, None], u[users]), axis=1
        )
        env, tg = self.env, self.env.times_s
        for side, (a, b) in enumerate(((i, j), (j, i))):
            lo, hi, L = _danger_arcs(self.p0[a], self.p1[a], self.p0[b], self.p1[b], reach)
            for k in range(len(pairs)):
                if lo[k] > hi[k]:  # never in danger: an empty span
                    out[k, side] = (np.inf, -np.inf)
                    continue
                w = int(a[k])
                s_lo = -np.inf if lo[k] <= 1e-9 else lo[k] - _ARC_PAD_M
                s_hi = np.inf if hi[k] >= L[k] - 1e-9 else hi[k] + _ARC_PAD_M
                kb = int(np.searchsorted(prog[w], s_lo, side="left")) - 1  # the last sample before the arc
                ka = int(np.searchsorted(prog[w], s_hi, side="right"))  # the first past it
                t_lo = tau[kb] if kb >= 0 else -np.inf
                t_hi = tau[ka] if ka < len(tau) else np.inf
                lo_off = env.late_offset_s[min(w, len(env.late_offset_s) - 1)]
                hi_off = env.early_offset_s[min(w, len(env.early_offset_s) - 1)]
                out[k, side] = (_enter_s(tg, tg + hi_off, hi_off, t_lo), _leave_s(tg, tg + lo_off, lo_off, t_hi))
        return out

    def judge(self, items):
        """``[(i, w_i, j, w_j), ...]`` (i < j, a close pair) -> ``[(fails, worst distance), ...]``."""
        keys = [(int(i), round(float(wi), 9), int(j), round(float(wj), 9)) for i, wi, j, wj in items]
        todo = [k for k in dict.fromkeys(keys) if k not in self.results]
        if todo:
            self._compute(todo)
        return [self.results[k] for k in keys]

    def _compute(self, todo):
        test, t0s, t1s = [], [], []
        for key in todo:
            i, wi, j, wj = key
            z = self.zones[self.index[(i, j)]]
            t0, t1 = max(z[0, 0] + wi, z[1, 0] + wj), min(z[0, 1] + wi, z[1, 1] + wj)
            t0, t1 = max(t0, self.span_s[0] + min(wi, wj)), min(t1, self.span_s[1] + max(wi, wj))
            if t1 <= t0 and self.legs is not None:
                self.results[key] = (False, math.inf)  # never both in their danger zones: clear
                continue
            test.append(key)
            t0s.append(t0)
            t1s.append(t1)
        if not test:
            return
        if self.legs is None:
            for key in test:
                self.results[key] = (True, -math.inf)
            return
        if self.exact:
            for key in test:
                i, wi, j, wj = key
                sub = mission_phase(self.p0[[i, j]], self.p1[[i, j]], self.duration_s, self.models[0], [wi, wj])
                sep = min_separation_trajectory(sub, self.safe_m)
                self.results[key] = (bool(sep.violations), float(sep.min_distance_m))
            return
        arr = np.array(test, dtype=float)
        pairs = ShiftedPairs(
            arr[:, 0].astype(np.int64), arr[:, 2].astype(np.int64), arr[:, 1], arr[:, 3], np.array(t0s), np.array(t1s)
        )
        ok, worst, reached = shifted_pair_bounds(
            self.traj, self.safe_m, self.env, pairs, refine=self.refine, legs=self.legs
        )
        for key, o, w, m in zip(test, ok, worst, reached):  # failing: the distance it is seen to reach
            self.results[key] = (False, float(w)) if o else (True, float(m))


def choose_departures(
    times_s: np.ndarray,
    positions_m: np.ndarray,
    limits: Limits,
    phase_breaks,
    safe_distance_m: float,
    window_s: float = 0.0,
    family=(),
) -> Departures:
    """The departures (module docstring) of one stage's mission-profile motion: ``times_s`` (K,),
    ``positions_m`` (N, K, 3) and ``phase_breaks`` as :func:`~formation4d.timelaw.smooth.smooth_stage` takes
    them, ``window_s`` the start jitter J (0 and no family: the exact check only). ``family``: further
    :class:`~formation4d.settings.Limits` the firmwares may fly the same legs with (another jerk limit, none):
    every candidate is then judged for all of them at once, each UAV up to J late
    (:func:`~formation4d.verify.envelope.flight_envelope`; :mod:`formation4d.missions.family`)."""
    n = positions_m.shape[0]
    phases = mission_phases(times_s, positions_m, limits, phase_breaks)
    P = len(phases)
    base = np.array([p[0] for p in phases])
    legs = np.array([p[3] for p in phases]).reshape(P, n)
    waits = np.zeros((P, n))
    safe, J = float(safe_distance_m), float(window_s)
    models = (limits, *family)
    step = J if J > 0 else 0.5
    failure, rounds = "", 0
    tabu = set()
    best_seen = None
    last = math.inf  # failing pairs in the previous round

    close = []  # per phase: the pairs whose legs come within the safe distance (only they can meet there)
    for _d, a, b, lg in phases:
        close.append(segment_pairs_within(positions_m[:, a], positions_m[:, b], safe)[0] if lg.any() else [])
    nbrs = [{} for _ in range(P)]  # per phase and UAV: the UAVs of its close pairs
    for q, pairs in enumerate(close):
        for i, j in pairs:
            nbrs[q].setdefault(int(i), []).append(int(j))
            nbrs[q].setdefault(int(j), []).append(int(i))
    judges = {}

    def judge(q) -> _PhaseJudge:
        if q not in judges:
            _d, a, b, _l = phases[q]
            judges[q] = _PhaseJudge(positions_m[:, a], positions_m[:, b], base[q], models, safe, J, close[q])
        return judges[q]

    def options(q, i):  # ascending: the least change first
        slack = max(base[q] - legs[q, i], 0.0)
        if legs[q, i] <= 0:
            return [0.0]
        own = [f * slack for f in SHARES] + [slack + k * step for k in BEYOND]
        if J > 0:  # steps of J/2 (at most MAX_OPTIONS of them) up to past the slack
            top = slack + BEYOND[-1] * step
            own += np.linspace(0.0, top, int(min(MAX_OPTIONS, np.ceil(top / (J / 2)))) + 1).tolist()
        return sorted(set(round(w, 9) for w in own))

    def scores(q, u, ws):
        """UAV u's pairs in phase q judged alone with u waiting each of ``ws``, its neighbours at their current
        waits: per wait (failing pairs, how much the phase grows, -worst distance)."""
        vs = nbrs[q].get(u, [])
        items = []
        for w in ws:
            for v in vs:
                items.append((u, w, v, waits[q, v]) if u < v else (v, waits[q, v], u, w))
        got = judge(q).judge(items)
        top = max(base[q], float((waits[q] + legs[q]).max()))
        out = []
        for k, w in enumerate(ws):
            res = got[k * len(vs) : (k + 1) * len(vs)]
            worst = min((r[1] for r in res), default=math.inf)
            out.append((sum(r[0] for r in res), round(max(w + legs[q, u] - top, 0.0), 9), -worst))
        return out

    def best_move(q, u):
        """UAV u's best other wait in phase q against its neighbours at their current waits, not a tabu one:
        ``(score, wait, current score)`` (wait None when there is no other)."""
        now = scores(q, u, [float(waits[q, u])])[0]
        cand = [w for w in options(q, u) if abs(w - waits[q, u]) > 1e-12 and (q, u, round(w, 9)) not in tabu]
        best = (None, None)
        for c0 in range(0, len(cand), _BATCH):  # ascending, a few at a time: the least change that clears it
            chunk = cand[c0 : c0 + _BATCH]
            for sc, w in zip(scores(q, u, chunk), chunk):
                if best[0] is None or sc < best[0]:
                    best = (sc, w)
                if sc[0] == 0 and sc[1] == 0:
                    return sc, w, now
        return best[0], best[1], now

    def joint_move(q, u, v):
        """UAVs u and v (neighbours) moved at once in phase q, every pair of their waits on their grids judged over
        both neighbourhoods (the others at their current waits): ``(score, w_u, w_v, current score)``, the best
        pair of waits that differs from the current one (None when there is none)."""
        wu = sorted({float(waits[q, u]), *options(q, u)})
        wv = sorted({float(waits[q, v]), *options(q, v)})
        top = max(base[q], float((waits[q] + legs[q]).max()))

        def alone(a, ws, other):  # a's pairs except the one with ``other``, per wait: (fails, worst)
            vs = [x for x in nbrs[q].get(a, []) if x != other]
            got = judge(q).judge([(a, w, x, waits[q, x]) if a < x else (x, waits[q, x], a, w) for w in ws for x in vs])
            k = len(vs)
            return [
                (
                    sum(r[0] for r in got[m * k : (m + 1) * k]),
                    min((r[1] for r in got[m * k : (m + 1) * k]), default=math.inf),
                )
                for m in range(len(ws))
            ]

        fu, fv = alone(u, wu, v), alone(v, wv, u)
        lo, hi = (u, v) if u < v else (v, u)
        grid = [(a, b) for a in range(len(wu)) for b in range(len(wv))]
        both = judge(q).judge([(lo, wu[a], hi, wv[b]) if u < v else (lo, wv[b], hi, wu[a]) for a, b in grid])
        best, now = None, None
        for (a, b), r in zip(grid, both):
            sc = (
                fu[a][0] + fv[b][0] + r[0],
                round(max(wu[a] + legs[q, u] - top, wv[b] + legs[q, v] - top, 0.0), 9),
                -min(fu[a][1], fv[b][1], r[1]),
            )
            if wu[a] == waits[q, u] and wv[b] == waits[q, v]:
                now = sc
            elif best is None or sc < best[0]:
                best = (sc, wu[a], wv[b])
        return (None, None, None, now) if best is None else (*best, now)

    def failing():
        """Every (phase, i, j, worst distance) that fails with the current waits (pairs judged alone)."""
        out = []
        for q, pairs in enumerate(close):
            if not len(pairs):
                continue
            got = judge(q).judge([(i, waits[q, i], j, waits[q, j]) for i, j in pairs])
            out += [(q, int(i), int(j), r[1]) for (i, j), r in zip(pairs, got) if r[0]]
        return out

    def cluster_waits(q, cl):
        """New waits (grid :data:`CLUSTER_GRID_S`) for the UAVs ``cl`` of phase q under which none of their pairs
        fails (the other UAVs at their waits), the phase lengthened by the first of :data:`CLUSTER_CAPS_S` that
        allows it, each UAV as close to its wait as the search finds; None when there is none. A pair's judgement
        depends only on the difference of its two waits (both motions and windows delayed alike), so each pair in
        the cluster is judged once per difference on the grid; a depth-first search with forward checking."""
        if not CLUSTER_CAPS_S:
            return None
        g, inside = CLUSTER_GRID_S, set(cl)
        rest = [x for x in range(n) if x not in inside and legs[q, x] > 0]
        top = max(base[q], float((waits[q, rest] + legs[q, rest]).max()) if rest else 0.0)
        jd = judge(q)
        table = {}  # (u, v, k): whether u waiting w and v waiting w + k g clears their pair

        def allowed(u, v, ks):
            todo = sorted({k for k in ks if (u, v, k) not in table})
            if todo:
                lo, hi = (u, v) if u < v else (v, u)
                items = []
                for k in todo:
                    wu, wv = max(0.0, -k * g), max(0.0, k * g)
                    items.append((lo, wu, hi, wv) if u < v else (lo, wv, hi, wu))
                for k, r in zip(todo, jd.judge(items)):
                    table[(u, v, k)] = not r[0]
            return table

        links = {u: [v for v in nbrs[q].get(u, []) if v in inside] for u in cl}
        i, j = cl[0], cl[1]  # the failing pair: can any difference of waits clear it, alone?
        reach = [int(round((max(top - legs[q, x], 0.0) + CLUSTER_CAPS_S[-1]) / g)) for x in (i, j)]
        allowed(i, j, range(-reach[0], reach[1] + 1))
        if not any(table[(i, j, k)] for k in range(-reach[0], reach[1] + 1)):
            return None
        for cap in CLUSTER_CAPS_S:
            dom = {}
            for u in cl:
                if legs[q, u] <= 0:
                    dom[u] = [0.0]
                    continue
                ws = np.arange(0.0, max(top - legs[q, u], 0.0) + cap + 1e-9, g)
                out = [x for x in nbrs[q].get(u, []) if x not in inside]
                if out:  # against the UAVs outside the cluster, at their waits
                    items = [(u, w, x, waits[q, x]) if u < x else (x, waits[q, x], u, w) for w in ws for x in out]
                    bad = np.array([r[0] for r in jd.judge(items)]).reshape(len(ws), len(out)).any(axis=1)
                    ws = ws[~bad]
                dom[u] = sorted(ws.tolist(), key=lambda w, u=u: (abs(w - waits[q, u]), w))
            if any(not d for d in dom.values()):
                continue
            idx = {u: np.array([int(round(w / g)) for w in dom[u]], dtype=np.int64) for u in cl}
            tabs = {}  # (u, v): (smallest difference, allowed per difference k_v - k_u)
            for u in cl:
                for v in links[u]:
                    k0 = int(idx[v].min() - idx[u].max())
                    ks = range(k0, int(idx[v].max() - idx[u].min()) + 1)
                    allowed(u, v, ks)
                    tabs[(u, v)] = (k0, np.array([table[(u, v, k)] for k in ks], dtype=bool))
            nodes = [0]

            def dfs(assign, doms):
                nodes[0] += 1
                if nodes[0] > MAX_NODES:
                    return None
                free = [u for u in cl if u not in assign]
                if not free:
                    return dict(assign)
                u = min(free, key=lambda x: len(doms[x]))
                for ku in doms[u]:
                    nd, ok = {}, True
                    for v in links[u]:
                        if v in assign:
                            continue
                        k0, tab = tabs[(u, v)]
                        dv = doms[v]
                        nd[v] = dv[tab[dv - ku - k0]]
                        if not len(nd[v]):
                            ok = False
                            break
                    if ok:
                        got = dfs({**assign, u: int(ku)}, {**doms, **nd})
                        if got is not None or nodes[0] > MAX_NODES:
                            return got
                return None

            got = dfs({}, idx)
            if got is not None:
                return {u: k * g for u, k in got.items()}
            if nodes[0] > MAX_NODES:
                return None
        return None

    def repair(state, why):
        """The exact search (:func:`cluster_waits`) over each failing pair's cluster, kept where the stage then has
        fewer failing pairs: ``(waits, failure)``."""
        nonlocal waits
        waits = state.copy()
        fails = failing()
        seen = set()
        for q, i, j, _w in list(fails):
            if (q, i, j) in seen:
                continue
            seen.add((q, i, j))
            for hops in (1, 2, 3):
                cl, edge = [i, j], [i, j]
                for _h in range(hops):
                    edge = [v for u in edge for v in nbrs[q].get(u, []) if v not in cl]
                    for v in dict.fromkeys(edge):
                        if len(cl) < MAX_CLUSTER and v not in cl:
                            cl.append(v)
                got = cluster_waits(q, cl)
                if got is None:
                    if len(cl) >= MAX_CLUSTER:
                        break
                    continue
                old = waits.copy()
                for u, w in got.items():
                    waits[q, u] = w
                now = failing()
                if len(now) < len(fails):
                    fails = now
                    break
                waits = old
        if not fails:
            return waits, ""
        f = min(fails, key=lambda f: f[3])
        return waits, f"UAV {f[1] + 1} and UAV {f[2] + 1} in phase {f[0] + 1} ({f[3]:.3f} m; {len(fails)} pair(s) fail)"

    for rounds in range(1, MAX_ROUNDS + 1):
        fails = failing()
        emit("departures", rounds - 1, MAX_ROUNDS, message=f"{len(fails)} failing pair(s)" if fails else "")
        failure = (
            ""
            if not fails
            else "UAV {} and UAV {} in phase {} ({:.3f} m; {} pair(s) fail)".format(
                *(lambda f: (f[1] + 1, f[2] + 1, f[0] + 1, f[3]))(min(fails, key=lambda f: f[3])), len(fails)
            )
        )
        if best_seen is None or len(fails) < best_seen[0]:
            best_seen = (len(fails), waits.copy(), failure)
        if not fails:
            break
        changed = False
        done = set()
        stalled = len(fails) >= last  # the last round did not lower the count: plateau moves alone go round
        last = len(fails)
        for q, i, j, _w in fails:  # min-conflicts: per failing pair the better move of its two UAVs
            if (q, i) in done or (q, j) in done:
                continue  # one of them moved this round already
            moves = []
            for u in (i, j):
                sc, w, now = best_move(q, u)
                if w is not None and sc[0] <= now[0]:  # fewer failing pairs, or a trade (plateau move)
                    moves.append((sc[0] - now[0], sc, u, w))
            if stalled and not any(m[0] < 0 for m in moves):  # no single move helps: two neighbours at once
                pair = None
                for u in (i, j):
                    for v in nbrs[q].get(u, []):
                        if (q, v) in done or (u == j and v == i):
                            continue
                        sc, a, b, now = joint_move(q, u, v)
                        if a is not None and sc[0] < now[0] and (pair is None or (sc[0] - now[0], sc) < pair[:2]):
                            pair = (sc[0] - now[0], sc, u, v, a, b)
                if pair is not None:
                    _g, _sc, u, v, a, b = pair
                    for x, w in ((u, a), (v, b)):
                        tabu.add((q, x, round(float(waits[q, x]), 9)))
                        waits[q, x] = w
                        done.add((q, x))
                    changed = True
                    continue
            if not moves:
                continue
            _g, sc, u, w = min(moves, key=lambda m: m[1])
            tabu.add((q, u, round(float(waits[q, u]), 9)))  # no way back to where it failed
            waits[q, u] = w
            done.add((q, u))
            changed = True
        if not changed:
            break
    _k, waits, failure = best_seen  # the best state seen (the last round may have undone a fix)
    if failure:  # what the moves could not clear: an exact search over each failing cluster
        waits, failure = repair(waits, failure)
    dur = np.maximum(base, (waits + legs).max(axis=1) if n else 0.0)
    return Departures(waits, int((waits > 0).sum()), float((dur - base).sum()), rounds, not failure, failure)
