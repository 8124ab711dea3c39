"""Stated margins: the separation kept when every UAV is off by a position error and the clocks by a start
jitter, as a conservative bound found exactly per piece."""

from __future__ import annotations

import numpy as np

from ..trajectory import DEGREE, Trajectory
from .dynamics import _max_norm_quadratic
from .polynomial import min_separation_trajectory
from .report import TOLERANCE_M, MarginCheck

__all__ = ["timing_margins"]


def _piece_speed(traj: Trajectory) -> np.ndarray:
    """(N, K) largest 3D speed of every UAV in every piece (exact: endpoints and critical points)."""
    n, K = traj.n_uavs, traj.n_pieces
    h = np.broadcast_to(traj.durations_s, (n, K)).reshape(-1)
    c = traj.coeffs.reshape(n * K, DEGREE + 1, 3)
    v, _ = _max_norm_quadratic(c[:, 1], 2 * c[:, 2], 3 * c[:, 3], h)
    return v.reshape(n, K)


def timing_margins(
    traj: Trajectory, safe_distance_m: float, position_error_m: float = 0.0, start_jitter_s: float = 0.0
) -> MarginCheck:
    """The smallest distance two UAVs can come to when UAV i is really at p_i(t + d_i) + e_i(t), with every clock
    offset d_i in one window of width J = ``start_jitter_s`` (UAVs started up to J s apart, e.g. by radio; any
    two are at most J apart in time) and |e_i| <= E = ``position_error_m``.

    A common shift of every clock changes no distance, so the offsets can be taken as |d_i| <= J / 2. Bound:
    |q_i - q_j| >= |p_i(t) - p_j(t)| - m_i(t) - m_j(t) - 2 E, with m_i(t) = J / 2 times the largest speed of
    UAV i within J / 2 of t (a UAV off by up to J / 2 s is at most that far along its path). m_i is taken per
    piece of the trajectory over the piece widened by J / 2 on both sides, and the minimum of distance - m_i -
    m_j is exact per piece (:func:`min_separation_trajectory`). Conservative: it assumes the worst direction and
    the worst timing for every pair at once; it is tight for two UAVs flying one behind the other."""
    J = float(start_jitter_s) / 2.0
    n, K = traj.n_uavs, traj.n_pieces
    margins = np.zeros((n, max(K, 1)))
    if J > 0 and K:
        speed = _piece_speed(traj)
        lo = np.searchsorted(traj.times_s[1:], traj.times_s[:-1] - J, side="right")
        hi = np.searchsorted(traj.times_s[:-1], traj.times_s[1:] + J, side="left")
        for k in range(K):
            margins[:, k] = J * speed[:, lo[k] : max(hi[k], lo[k] + 1)].max(axis=1)
    margins += float(position_error_m)
    sep = min_separation_trajectory(traj, safe_distance_m, margins_m=margins[:, :K] if K else None)
    return MarginCheck(
        float(safe_distance_m),
        float(position_error_m),
        float(start_jitter_s),
        sep.min_distance_m,
        sep.pair,
        sep.t_s,
        sep.min_distance_m >= float(safe_distance_m) - TOLERANCE_M,
    )
