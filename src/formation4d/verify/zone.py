"""The safety zone: a sphere of the safe distance d, or (downwash) an ellipsoid of vertical half-height DZ, which
scaling z by d / DZ turns into a sphere of radius d exactly -- so every separation check runs on scaled z."""

from __future__ import annotations

import numpy as np

from ..trajectory import RaggedTrajectory, Trajectory

__all__ = ["vertical_scale", "scaled_z", "scaled_trajectory"]


def vertical_scale(safe_distance_m, vertical_safe_distance_m) -> float:
    """d / DZ: scaling z by it turns the ellipsoidal safety zone into a sphere of radius d (exactly)."""
    if vertical_safe_distance_m is None:
        return 1.0
    return float(safe_distance_m) / float(vertical_safe_distance_m)


def scaled_z(positions_m, k: float):
    """Positions with z scaled by ``k`` (:func:`vertical_scale`); the same array when ``k`` is 1."""
    if k == 1.0:
        return positions_m
    p = np.array(positions_m, dtype=float)
    p[..., 2] *= k
    return p


def scaled_trajectory(traj, k: float):
    """The trajectory (a :class:`Trajectory` or a :class:`RaggedTrajectory`) with z (and its derivatives)
    scaled by ``k`` (:func:`vertical_scale`)."""
    if k == 1.0:
        return traj
    if isinstance(traj, RaggedTrajectory):
        return RaggedTrajectory(tuple(scaled_trajectory(r, k) for r in traj.rows))
    c = traj.coeffs.copy()
    c[..., 2] *= k
    return Trajectory(traj.times_s, c)
