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
from dataclasses import dataclass

import numpy as np

from ..geometry import segment_distance, segment_pairs_within
from ..progress import emit
from ..settings import Limits
from ..verify.envelope import FAMILY_STEP_S, Refinement, envelope_separation, flight_envelope, start_jitter_envelope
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
_COARSE = Refinement(tolerance_m=0.05, min_width_s=0.01)
"""How finely the candidates' envelope bound is refined (sound either way; the stage is checked finely)."""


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


def _score(subs, safe_m: float, window_s: float):
    """(failing pairs, -worst distance) of a small phase flown as ``subs`` (the plan's profile first, then the
    family's other profiles of the same legs and waits): smaller is better."""
    sub = subs[0]
    if window_s > 0 or len(subs) > 1:
        env = (
            start_jitter_envelope(window_s)
            if len(subs) == 1
            else flight_envelope(sub, subs, window_s, dt_s=FAMILY_STEP_S)
        )
        try:
            chk = envelope_separation(sub, safe_m, env, refine=_COARSE)
        except ValueError:  # the bound cannot read the legs: not proven, so failing
            return (1 << 30, math.inf)
        return (len(chk.conflicts), -float(chk.worst_m))
    sep = min_separation_trajectory(sub, safe_m)
    return (sep.violations, -float(sep.min_distance_m))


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
    near_cache = {}
    tabu = set()
    best_seen = None

    def near(q, i):  # the UAVs whose leg in phase q comes within the safe distance of UAV i's
        if (q, i) not in near_cache:
            _d, a, b, _l = phases[q]
            p0, p1 = positions_m[:, a], positions_m[:, b]
            d = segment_distance(p0[i][None], p1[i][None], p0, p1)
            near_cache[(q, i)] = set(np.flatnonzero(d < safe + 1e-9).tolist())
        return near_cache[(q, i)]

    def options(q, i):  # ascending: the least change first
        slack = max(base[q] - legs[q, i], 0.0)
        if legs[q, i] <= 0:
            return [0.0]
        own = [f * slack for f in SHARES] + [slack + k * step for k in BEYOND]
        if J > 0:  # steps of J/2 (at most MAX_OPTIONS of them) up to past the slack
            top = slack + BEYOND[-1] * step
            own += np.linspace(0.0, top, int(min(MAX_OPTIONS, np.ceil(top / (J / 2)))) + 1).tolist()
        return sorted(set(round(w, 9) for w in own))

    def best_move(q, u):
        """UAV u's best other wait in phase q against its neighbours at their current waits, not a tabu one:
        ``(score, wait, current score)`` (wait None when there is no other)."""
        sub = np.array([u] + sorted(near(q, u) - {u}))
        p0, p1 = positions_m[sub, phases[q][1]], positions_m[sub, phases[q][2]]
        top = max(base[q], float((waits[q] + legs[q]).max()))

        def judged(w):
            ws = waits[q, sub].copy()
            ws[0] = w
            fails_, worst = _score([mission_phase(p0, p1, base[q], lim, ws) for lim in models], safe, J)
            return (fails_, round(max(w + legs[q, u] - top, 0.0), 9), worst)

        now = judged(float(waits[q, u]))
        best = (None, None)
        for w in options(q, u):
            if abs(w - waits[q, u]) <= 1e-12 or (q, u, round(w, 9)) in tabu:
                continue
            sc = judged(w)
            if best[0] is None or sc < best[0]:
                best = (sc, w)
            if sc[0] == 0 and sc[1] == 0:
                break  # ascending: the least change that clears it
        return best[0], best[1], now

    close = []  # per phase: the pairs whose legs come within the safe distance (only they can meet there)
    for _d, a, b, lg in phases:
        close.append(segment_pairs_within(positions_m[:, a], positions_m[:, b], safe)[0] if lg.any() else [])
    checked = {}

    def failing():
        """Every (phase, i, j) that fails with the current waits (pairs judged alone, results kept)."""
        out = []
        for q, pairs in enumerate(close):
            a, b = phases[q][1], phases[q][2]
            for i, j in pairs:
                key = (q, int(i), int(j), float(waits[q, i]), float(waits[q, j]))
                if key not in checked:
                    trs = [
                        mission_phase(positions_m[[i, j], a], positions_m[[i, j], b], base[q], lim, waits[q, [i, j]])
                        for lim in models
                    ]
                    checked[key] = _score(trs, safe, J)
                if checked[key][0]:
                    out.append((q, int(i), int(j), -checked[key][1]))
        return out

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
        for q, i, j, _w in fails:  # min-conflicts: per failing pair the better move of its two UAVs
            if (q, i) in done or (q, j) in done:
                continue  # one of them moved this round already
            moves = []
            for u in (i, j):
                sc, w, now = best_move(q, u)
                if w is not None and sc[0] <= now[0]:  # fewer failing pairs, or a trade (plateau move)
                    moves.append((sc, u, w))
            if not moves:
                continue
            sc, u, w = min(moves)
            tabu.add((q, u, round(float(waits[q, u]), 9)))  # no way back to where it failed
            waits[q, u] = w
            done.add((q, u))
            changed = True
        if not changed:
            break
    _k, waits, failure = best_seen  # the best state seen (the last round may have undone a fix)
    dur = np.maximum(base, (waits + legs).max(axis=1) if n else 0.0)
    return Departures(waits, int((waits > 0).sum()), float((dur - base).sum()), rounds, not failure, failure)
