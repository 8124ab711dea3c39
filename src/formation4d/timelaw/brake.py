"""Braking to rest from a moving state along the current straight path: what the fleet does when a show is
interrupted mid-transition (drones lost).

Within a phase of the time law every UAV i is at ``P_i + s(t) D_i``: one scalar law s from 0 to 1 for the whole
fleet (the ``shared`` profile) or one per UAV (the ``mission`` profile, each UAV on its own straight leg). To stop,
the scalar is braked from its state at the instant T (speed w = s'(T) >= 0, acceleration alpha = s''(T)) to rest
as fast as the *same normalised limits as the phase* allow (:func:`formation4d.timelaw.smooth.phase_limits`;
for one UAV these are its along-track limits): :func:`brake_profile`. Every UAV then moves on along D_i only, so

* it stays on its planned straight path, within the plan's speed, acceleration and jerk limits (a UAV's
  velocity and acceleration are ``D_i b'`` and ``D_i b''``, and |b'| <= w, |b''| <= the normalised limit);
* braking at the limit is the shortest way to rest: without a jerk limit the distance is w^2 / (2 a), and any
  profile that reaches rest within a -- the planned one included, which reaches rest at s = 1 -- covers at least
  that much; with a jerk limit the braking lowers the acceleration at the full jerk and releases it just in time
  to reach zero speed, the pointwise lowest speed of any profile within (a, j) that stops without reversing. So
  the braking ends at s(T) + b_end <= 1: on the part of the path the plan was still to fly;
* with one shared law (the shared profile), every pair's relative position stays on the straight segment the
  verifier already proved safe (``r_ij(T) + b (D_i - D_j)``, b in [0, b_end] within [0, 1 - s(T)]).

Nothing here is taken on trust: the braked motion is joined to the rest and verified exactly like any plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..settings import Limits
from ..trajectory import Trajectory, from_segments
from .profiles import Profile
from .smooth import phase_limits

__all__ = ["brake_profile", "Braking", "brake_fleet"]


def brake_profile(speed: float, accel: float, accel_limit: float, jerk_limit: float | None = None) -> Profile:
    """The time-optimal stop of a scalar moving at ``speed`` (>= 0) with acceleration ``accel`` within
    ``accel_limit`` (and ``jerk_limit``): s from 0, ending at rest (speed 0, and acceleration 0 with a jerk
    limit) after ``distance``. Without a jerk limit: one piece of deceleration ``accel_limit`` (the acceleration
    jumps there, as at every corner of a trapezoid); with one: jerk -j until the deceleration peaks (at most the
    limit), hold, jerk +j to rest. An infinite acceleration limit stops at once (no pieces)."""
    w = max(float(speed), 0.0)
    a = float(accel_limit)
    j = None if jerk_limit is None or math.isinf(jerk_limit) else float(jerk_limit)
    if math.isinf(a) or (w == 0.0 and (j is None or accel == 0.0)):
        return Profile(np.zeros(0), np.zeros((0, 4)), 0.0)
    if j is None:
        return _integrate(w, [(w / a, 0.0, -a)])
    al = float(accel)
    q = w + al * al / (2 * j)  # speed left once the acceleration is brought to 0 at the full jerk
    if q - a * a / j >= 0:
        peak, hold = a, (q - a * a / j) / a
    else:
        peak, hold = math.sqrt(max(j * q, 0.0)), 0.0
    peak = max(peak, -al)  # already braking harder: release at once (the plan never is: it reaches rest)
    return _integrate(w, [((al + peak) / j, -j, al), (hold, 0.0, -peak), (peak / j, j, -peak)])


def _integrate(w: float, spec) -> Profile:
    """Pieces ``(duration, jerk, acceleration at the piece's start)`` from s = 0 at speed w."""
    durs, coeffs = [], []
    s, v = 0.0, w
    for dur, jerk, acc in spec:
        if dur <= 1e-12:
            continue
        coeffs.append((s, v, acc / 2.0, jerk / 6.0))
        durs.append(dur)
        s, v = s + v * dur + acc * dur**2 / 2 + jerk * dur**3 / 6, v + acc * dur + jerk * dur**2 / 2
    return Profile(np.asarray(durs, dtype=float), np.asarray(coeffs, dtype=float).reshape(-1, 4), s)


@dataclass(frozen=True)
class Braking:
    """The whole fleet braked to rest from an instant (:func:`brake_fleet`)."""

    trajectory: Trajectory | None
    """The braking from ``start_s`` to ``end_s`` (absolute times; a UAV that stopped early hovers), or None when
    nobody needs to brake (``end_s == start_s``)."""
    positions_m: np.ndarray
    """(N, 3) where every UAV is at rest."""
    shared: bool
    """True: one braking law for all (their velocities and accelerations were one scalar's times D_i)."""
    start_s: float
    end_s: float
    distance: np.ndarray
    """(N,) each UAV's braking distance as a fraction of its phase move D_i (b_end; <= what the phase had left)."""


def _common(x: np.ndarray, d: np.ndarray, rel_tol: float):
    """The scalar c with x = c d (rows), or None when there is none (within ``rel_tol``)."""
    dd = float((d * d).sum())
    if dd == 0.0:
        return 0.0 if not np.any(np.abs(x) > 0) else None
    c = float((x * d).sum()) / dd
    scale = max(float(np.abs(x).max()), float(np.abs(c * d).max()), 1e-12)
    return c if float(np.abs(x - c * d).max()) <= rel_tol * scale + 1e-12 else None


def brake_fleet(
    t_s: float, positions_m, velocities_mps, accels_mps2, moves_m, limits: Limits, rel_tol: float = 1e-7
) -> Braking:
    """Brake every UAV to rest from its state at ``t_s`` (positions, velocities, accelerations (N, 3)) along its
    phase move ``moves_m`` (N, 3) (D_i: where the phase takes it, end minus start), within ``limits``.

    When the velocities and accelerations are one scalar's times D_i (a shared-profile phase), one braking law
    for all at the phase's normalised limits (module docstring); else each UAV at its own along-track limits
    along D_i (or along its velocity where it does not move along D_i). A UAV at rest stays where it is."""
    x = np.asarray(positions_m, dtype=float)
    v = np.asarray(velocities_mps, dtype=float)
    acc = np.asarray(accels_mps2, dtype=float)
    d = np.array(moves_m, dtype=float)
    n = len(x)
    w, al = _common(v, d, rel_tol), _common(acc, d, rel_tol)
    if w is not None and al is not None:
        _v, a_n, j_n = phase_limits(d, limits)
        prof = brake_profile(w, al, a_n, j_n)
        if not len(prof.durations_s):
            return Braking(None, x.copy(), True, t_s, t_s, np.zeros(n))
        c = np.zeros((n, len(prof.durations_s), 4, 3))
        c[:, :, 0] = x[:, None, :] + prof.coeffs[None, :, 0, None] * d[:, None, :]
        for k in range(1, 4):
            c[:, :, k] = prof.coeffs[None, :, k, None] * d[:, None, :]
        times = t_s + np.concatenate([[0.0], np.cumsum(prof.durations_s)])
        tr = Trajectory(times, c)
        return Braking(tr, tr.positions_at([times[-1]])[:, 0], True, t_s, float(times[-1]), np.full(n, prof.distance))
    profs, dirs = [], []
    for i in range(n):
        di = d[i]
        wi, ai = _common(v[i : i + 1], di[None], rel_tol), _common(acc[i : i + 1], di[None], rel_tol)
        if wi is None:  # not moving along its phase move: along its velocity
            di = v[i]
            wi, ai = 1.0, float(acc[i] @ v[i]) / float(v[i] @ v[i])
        elif ai is None:
            ai = float(acc[i] @ di) / float(di @ di) if np.any(di) else 0.0
        _v, a_n, j_n = phase_limits(di[None], limits) if np.any(di) else (math.inf, math.inf, None)
        profs.append(brake_profile(wi, ai, a_n, j_n))
        dirs.append(di)
    starts = [t_s + np.concatenate([[0.0], np.cumsum(p.durations_s)]) for p in profs]
    end = max(float(t0[-1]) for t0 in starts)
    if end == t_s:
        return Braking(None, x.copy(), False, t_s, t_s, np.zeros(n))
    segs = []
    for i, (p, di, t0) in enumerate(zip(profs, dirs, starts)):
        cc = np.zeros((len(p.durations_s), 4, 3))
        cc[:, 0] = x[i] + p.coeffs[:, 0, None] * di
        for k in range(1, 4):
            cc[:, k] = p.coeffs[:, k, None] * di
        stop = x[i] + p.distance * di
        if t0[-1] < end:  # at rest until the last one stops
            hover = np.zeros((1, 4, 3))
            hover[0, 0] = stop
            cc, t0 = np.concatenate([cc, hover]), np.append(t0, end)
        segs.append((t0[:-1], t0[1:], cc))
    tr = from_segments(segs)
    dist = np.array(
        [
            p.distance * (np.linalg.norm(di) / max(np.linalg.norm(d[i]), 1e-300) if np.any(d[i]) else 0.0)
            for i, (p, di) in enumerate(zip(profs, dirs))
        ]
    )
    return Braking(tr, tr.positions_at([end])[:, 0], False, t_s, end, dist)
