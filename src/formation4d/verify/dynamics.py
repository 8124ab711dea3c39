"""The dynamics of a piecewise-polynomial trajectory against its limits: speeds, accelerations, jerk and velocity
jumps, exactly (endpoints and critical points of each piece)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry import real_roots_unit
from ..trajectory import DEGREE, Trajectory
from .report import SpeedCheck

__all__ = ["DynamicLimits", "check_dynamics"]


@dataclass(frozen=True)
class DynamicLimits:
    """The limits a trajectory's motion is checked against (SI units); ``None`` or inf: not checked."""

    speed_mps: float | None = None
    """Horizontal speed."""
    climb_speed_mps: float | None = None
    """Vertical speed, climbing and descending."""
    accel_mps2: float | None = None
    """Horizontal acceleration (finite: the velocity must also be continuous)."""
    climb_accel_mps2: float | None = None
    """Vertical acceleration."""
    jerk_mps3: float | None = None
    """Norm of the 3D jerk vector."""

    @classmethod
    def of(cls, limits) -> DynamicLimits:
        """The dynamic limits of a plan's :class:`~formation4d.settings.Limits` (anything with those fields)."""
        return cls(
            limits.speed_mps, limits.climb_speed_mps, limits.accel_mps2, limits.climb_accel_mps2, limits.jerk_mps3
        )


def _max_norm_quadratic(c0, c1, c2, h):
    """Largest |c0 + c1 tau + c2 tau^2| over tau in [0, h] for vectors (M, D), and the tau where it is reached:
    endpoints and the real roots of the cubic d|.|^2/dtau. A row whose three coefficients are all zero (a UAV
    that does not move along those axes in that piece) is 0 at tau = 0, which is what the roots would give; only
    the others are solved (on ``16000:251:4``'s trajectory 28 % of the pieces move horizontally and 85 %
    vertically: 0.27 + 0.19 s CPU -> 0.08 + 0.16 s). A row with c2 = 0 (a piece of a trapezoidal profile, whose
    speed is linear in tau) is a convex function of tau, largest at an end: its two ends are the candidates, no
    root is solved (on ``16000:443:2`` every piece: 0.9 -> 0.2 s CPU of the check under cProfile)."""
    moving = (c0 != 0).any(axis=1) | (c1 != 0).any(axis=1) | (c2 != 0).any(axis=1)
    curved = np.flatnonzero(moving & (c2 != 0).any(axis=1))
    straight = np.flatnonzero(moving & ~(c2 != 0).any(axis=1))
    best, at = np.zeros(len(h)), np.zeros(len(h))
    if len(curved):
        best[curved], at[curved] = _max_norm_quadratic_moving(c0[curved], c1[curved], c2[curved], h[curved])
    if len(straight):  # the first end wins a tie, as the candidates' argmax does
        start = np.linalg.norm(c0[straight], axis=1)
        end = np.linalg.norm(c0[straight] + c1[straight] * h[straight, None], axis=1)
        best[straight] = np.maximum(start, end)
        at[straight] = np.where(end > start, h[straight], 0.0)
    return best, at


def _max_norm_quadratic_moving(c0, c1, c2, h):
    """:func:`_max_norm_quadratic` on rows of which some coefficient is not zero."""
    u1, u2 = c1 * h[:, None], c2 * (h**2)[:, None]
    df = np.stack(
        [
            np.einsum("md,md->m", c0, u1),
            np.einsum("md,md->m", u1, u1) + 2 * np.einsum("md,md->m", c0, u2),
            3 * np.einsum("md,md->m", u1, u2),
            2 * np.einsum("md,md->m", u2, u2),
        ],
        axis=1,
    )
    cand = np.concatenate([np.zeros((len(h), 1)), np.ones((len(h), 1)), real_roots_unit(df)], axis=1)
    uu = np.nan_to_num(cand)[..., None]
    vals = np.linalg.norm(c0[:, None] + uu * u1[:, None] + uu**2 * u2[:, None], axis=2)
    vals = np.where(np.isnan(cand), -np.inf, vals)
    k = np.argmax(vals, axis=1)
    return vals[np.arange(len(h)), k], cand[np.arange(len(h)), k] * h


COMPILED_DYNAMICS_MIN_ROWS = 1 << 15
"""From this many (UAV, piece) rows :func:`check_dynamics` takes the numba kernel
(:mod:`._dynamics_kernels`, numba installed): the same arrays bit for bit, one pass over the pieces on both
cores instead of numpy's temporaries (0.4 s CPU at 16,000 UAVs and 32 pieces, ``16000:479:11``)."""


def _compiled_extremes():
    """:func:`._dynamics_kernels.piece_extremes`, or None without numba."""
    try:
        from ._dynamics_kernels import piece_extremes
    except ImportError:
        return None
    return piece_extremes


def check_dynamics(
    traj: Trajectory,
    speed_mps=None,
    climb_speed_mps=None,
    accel_mps2=None,
    climb_accel_mps2=None,
    jerk_mps3=None,
    rel_tol: float = 1e-6,
) -> SpeedCheck:
    """Exact largest horizontal and vertical speed and acceleration, jerk, and velocity jumps of a
    piecewise-polynomial trajectory, against the limits (``None`` or inf: not limited). Velocity must be
    continuous (a UAV at rest before its first and after its last piece) whenever an acceleration limit is
    finite."""
    n, K = traj.n_uavs, traj.n_pieces
    if K == 0 or n == 0:
        return SpeedCheck(
            0.0, 0.0, speed_mps, climb_speed_mps, True, "", 0.0, 0.0, 0.0, 0.0, accel_mps2, climb_accel_mps2, jerk_mps3
        )
    h = np.broadcast_to(traj.durations_s, (n, K)).reshape(-1)
    c = traj.coeffs.reshape(n * K, DEGREE + 1, 3)
    v0, v1, v2 = c[:, 1], 2 * c[:, 2], 3 * c[:, 3]  # velocity = v0 + v1 tau + v2 tau^2
    kernel = _compiled_extremes() if n * K >= COMPILED_DYNAMICS_MIN_ROWS else None
    if kernel is not None:  # the same arrays; the quadratic speeds (roots of a cubic) in numpy below
        vh, vh_t, vz, vz_t, ah, az, jerk, jumps, curved_h, curved_z = kernel(
            np.ascontiguousarray(traj.coeffs, dtype=float), np.ascontiguousarray(traj.durations_s, dtype=float)
        )
        for best, at, cols, curved in ((vh, vh_t, slice(0, 2), curved_h), (vz, vz_t, slice(2, 3), curved_z)):
            sel = np.flatnonzero(curved)
            if len(sel):
                best[sel], at[sel] = _max_norm_quadratic_moving(v0[sel, cols], v1[sel, cols], v2[sel, cols], h[sel])
    else:
        vh, vh_t = _max_norm_quadratic(v0[:, :2], v1[:, :2], v2[:, :2], h)
        vz, vz_t = _max_norm_quadratic(v0[:, 2:], v1[:, 2:], v2[:, 2:], h)
        a_start, a_end = 2 * c[:, 2], 2 * c[:, 2] + 6 * c[:, 3] * h[:, None]  # acceleration is linear in tau
        ah = np.maximum(np.linalg.norm(a_start[:, :2], axis=1), np.linalg.norm(a_end[:, :2], axis=1))
        az = np.maximum(np.abs(a_start[:, 2]), np.abs(a_end[:, 2]))
        jerk = np.linalg.norm(6 * c[:, 3], axis=1)
        # velocity at every breakpoint, from the left and from the right (at rest outside the trajectory)
        hk = traj.durations_s[None, :, None]
        cc = traj.coeffs
        v_left = cc[:, :, 1] + 2 * cc[:, :, 2] * hk + 3 * cc[:, :, 3] * hk**2  # end of each piece
        v_right = cc[:, :, 1]
        zero = np.zeros((n, 1, 3))
        jumps = np.linalg.norm(np.concatenate([v_right, zero], axis=1) - np.concatenate([zero, v_left], axis=1), axis=2)
    smooth_needed = any(v is not None and math.isfinite(v) for v in (accel_mps2, climb_accel_mps2))
    ok, worst, ratio_best = True, "", 0.0
    piece_of = lambda m: divmod(int(m), K)  # noqa: E731
    checks = [
        (vh, vh_t, speed_mps, "horizontal speed", "m/s"),
        (vz, vz_t, climb_speed_mps, "vertical speed", "m/s"),
        (ah, None, accel_mps2, "horizontal acceleration", "m/s^2"),
        (az, None, climb_accel_mps2, "vertical acceleration", "m/s^2"),
        (jerk, None, jerk_mps3, "jerk", "m/s^3"),
    ]
    for arr, at, lim, label, unit in checks:
        if lim is None or not math.isfinite(lim):
            continue
        m = int(np.argmax(arr))
        r = float(arr[m]) / lim
        if r > 1 + rel_tol:
            ok = False
            if r > ratio_best:
                ratio_best = r
                i, k = piece_of(m)
                when = (
                    f"at t = {traj.times_s[k] + at[m]:.3f} s"
                    if at is not None
                    else f"between t = {traj.times_s[k]:.3f} s and {traj.times_s[k + 1]:.3f} s"
                )
                worst = f"UAV {i + 1} {label} {arr[m]:.3f} {unit} > {lim:g} {unit} {when}"
    jump = float(jumps.max())
    if smooth_needed and jump > 1e-6 and ok:
        i, k = np.unravel_index(int(np.argmax(jumps)), jumps.shape)
        ok = False
        worst = f"UAV {i + 1} velocity jumps by {jump:.3f} m/s at t = {traj.times_s[k]:.3f} s"
    return SpeedCheck(
        float(vh.max()),
        float(vz.max()),
        speed_mps,
        climb_speed_mps,
        ok,
        worst,
        float(ah.max()),
        float(az.max()),
        float(jerk.max()),
        jump,
        accel_mps2,
        climb_accel_mps2,
        jerk_mps3,
    )
