"""One-dimensional rest-to-rest motion profiles, in closed form.

A profile moves a scalar s from 0 to a distance D, starting and ending at rest, within a speed limit v, an
acceleration limit a and (optionally) a jerk limit j:

* without a jerk limit, the classic trapezoid (accelerate at a, cruise at v, brake at a; a triangle when v is
  never reached): velocity continuous, acceleration piecewise constant, position piecewise quadratic;
* with a jerk limit, the seven-piece S-curve (jerk +j, 0, -j, cruise, -j, 0, +j): acceleration continuous,
  position piecewise cubic.

Both are time-optimal for their limits and symmetric. Written by hand rather than taken from a library (ruckig,
toppra): the planner needs one *normalised* profile per phase (D = 1, shared by every UAV of the phase) with its
exact piece boundaries and polynomial coefficients, which the verifier then checks; a general multi-DOF solver
would hide both.

A profile is returned as :class:`Profile`: piece durations and, per piece, the power-basis coefficients of s in
local time tau (seconds from the piece's start): ``s(tau) = c0 + c1 tau + c2 tau^2 + c3 tau^3``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Profile", "rest_to_rest", "rest_to_rest_time", "stretched"]


@dataclass(frozen=True)
class Profile:
    """A rest-to-rest profile of s from 0 to ``distance``."""

    durations_s: np.ndarray
    """(P,) length of each piece, seconds (all > 0)."""
    coeffs: np.ndarray
    """(P, 4) power-basis coefficients of s per piece, in local time (units of s, s/s, s/s^2, s/s^3)."""
    distance: float

    @property
    def duration_s(self) -> float:
        return float(self.durations_s.sum())

    @property
    def breaks_s(self) -> np.ndarray:
        """(P + 1,) piece boundaries from 0 to the duration."""
        return np.concatenate([[0.0], np.cumsum(self.durations_s)])

    def at(self, t_s) -> np.ndarray:
        """s at the instants ``t_s`` (clamped to [0, duration])."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self.duration_s)
        b = self.breaks_s
        k = np.clip(np.searchsorted(b, t, side="right") - 1, 0, len(self.durations_s) - 1)
        tau = t - b[k]
        c = self.coeffs[k]
        return c[..., 0] + tau * (c[..., 1] + tau * (c[..., 2] + tau * c[..., 3]))


def _pieces(spec) -> Profile:
    """Integrate pieces ``(duration, jerk, accel)`` from rest: a piece with a jerk continues the acceleration
    reached so far; ``jerk=None`` is a piece of constant acceleration ``accel``."""
    durs, coeffs = [], []
    s = v = a = 0.0
    for dur, jerk, accel in spec:
        if dur <= 1e-9:  # a piece shorter than a nanosecond changes nothing but would make a zero-length segment
            continue
        if jerk is None:
            a, jerk = accel, 0.0
        coeffs.append((s, v, a / 2.0, jerk / 6.0))
        durs.append(dur)
        s, v, a = (s + v * dur + a * dur**2 / 2 + jerk * dur**3 / 6, v + a * dur + jerk * dur**2 / 2, a + jerk * dur)
    return Profile(np.asarray(durs, dtype=float), np.asarray(coeffs, dtype=float).reshape(-1, 4), s)


def _scurve_accel_phase(v: float, a: float, j: float):
    """Jerk time, constant-acceleration time and peak acceleration to go from rest to speed v."""
    if v * j >= a * a:
        return a / j, v / a - a / j, a
    tj = math.sqrt(v / j)
    return tj, 0.0, j * tj


def _scurve_reach(v: float, a: float, j: float) -> float:
    """Distance covered accelerating from rest to v and braking back (the S-curve's two ramps)."""
    tj, ta, _ = _scurve_accel_phase(v, a, j)
    return v * (2 * tj + ta)  # each ramp lasts 2 tj + ta at mean speed v / 2


def _check(distance, v, a, j):
    if not (distance >= 0 and math.isfinite(distance)):
        raise ValueError(f"distance must be finite and >= 0, got {distance!r}")
    if not (v > 0 and a > 0 and (j is None or j > 0)):
        raise ValueError(f"limits must be positive, got v={v!r} a={a!r} j={j!r}")


def rest_to_rest(distance: float, v: float, a: float, j: float | None = None) -> Profile:
    """The time-optimal rest-to-rest profile over ``distance`` within speed v, acceleration a and jerk j."""
    _check(distance, v, a, j)
    if distance == 0:
        return Profile(np.zeros(0), np.zeros((0, 4)), 0.0)
    if j is None or math.isinf(j):
        if math.isinf(a):  # constant speed: the idealised timing
            return Profile(np.array([distance / v]), np.array([[0.0, v, 0.0, 0.0]]), float(distance))
        if distance * a >= v * v:  # trapezoid
            ta = v / a
            tc = distance / v - v / a
        else:  # triangle
            ta = math.sqrt(distance / a)
            tc = 0.0
        p = _pieces([(ta, None, a), (tc, None, 0.0), (ta, None, -a)])
        return _rescale(p, distance)
    vp = v
    if _scurve_reach(v, a, j) > distance:  # v is never reached: bisect the peak speed
        lo, hi = 0.0, v
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if _scurve_reach(mid, a, j) > distance:
                hi = mid
            else:
                lo = mid
            if hi - lo <= 1e-15 * v:
                break
        vp = lo
    tj, ta, ap = _scurve_accel_phase(vp, a, j)
    tv = max(0.0, (distance - _scurve_reach(vp, a, j)) / vp)
    p = _pieces([(tj, j, 0), (ta, 0.0, 0), (tj, -j, 0), (tv, 0.0, 0), (tj, -j, 0), (ta, 0.0, 0), (tj, j, 0)])
    return _rescale(p, distance)


def _rescale(p: Profile, distance: float) -> Profile:
    """Remove the float drift of the integration so that the profile ends exactly at ``distance`` (a relative
    change of ~1e-15: the limits are not affected beyond round-off)."""
    if p.distance == 0:
        return p
    return Profile(p.durations_s, p.coeffs * (distance / p.distance), float(distance))


def rest_to_rest_time(distance, v, a, j=None) -> np.ndarray:
    """The shortest rest-to-rest time over ``distance`` (array) within v, a (and j): vectorised closed form.

    Trapezoid: D / v + v / a, or 2 sqrt(D / a) when v is never reached. S-curve: D / v + T_acc(v) with
    T_acc(v) = v / a + a / j (or 2 sqrt(v / j) when a is never reached); when v is never reached the peak speed
    solves v_p T_acc(v_p) = D (a quadratic, or v_p = (D sqrt(j) / 2)^(2/3) when a is not reached either).
    """
    d = np.asarray(distance, dtype=float)
    if math.isinf(a):
        return d / v
    if j is None or math.isinf(j):
        with np.errstate(invalid="ignore"):
            return np.where(d * a >= v * v, d / v + v / a, 2.0 * np.sqrt(d / a))
    t_acc = v / a + a / j if v * j >= a * a else 2.0 * math.sqrt(v / j)
    reached = d >= v * t_acc
    # v not reached, a reached: vp^2 / a + vp a / j - D = 0
    vp_a = (-(a / j) + np.sqrt((a / j) ** 2 + 4.0 * d / a)) * a / 2.0
    t_a = 2.0 * (vp_a / a + a / j)
    vp_j = np.cbrt((d * math.sqrt(j) / 2.0) ** 2)
    t_j = 4.0 * np.sqrt(vp_j / j)
    small = d < 2.0 * a**3 / j**2
    return np.where(reached, d / v + t_acc, np.where(small, t_j, t_a))


def stretched(distance: float, duration_s: float, v: float, a: float, j: float | None = None) -> Profile:
    """A rest-to-rest profile over ``distance`` that takes exactly ``duration_s`` (>= the shortest time): the
    same shape with a lower cruise speed, found by bisection on the speed limit (closed form for the trapezoid)."""
    p = rest_to_rest(distance, v, a, j)
    if distance == 0 or duration_s <= p.duration_s * (1 + 1e-12):
        return p
    if (j is None or math.isinf(j)) and math.isfinite(a):
        disc = (a * duration_s) ** 2 - 4 * a * distance
        vc = (a * duration_s - math.sqrt(max(disc, 0.0))) / 2.0
        return rest_to_rest(distance, vc, a, j)
    if math.isinf(a):
        return rest_to_rest(distance, distance / duration_s, a, j)
    lo, hi = 0.0, v
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if rest_to_rest(distance, mid, a, j).duration_s > duration_s:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-14 * v:
            break
    return rest_to_rest(distance, hi, a, j)
