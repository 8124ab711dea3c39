"""Timelines: every UAV's motion sampled on one shared, ascending time grid.

A timeline is ``times_s`` (K,) and ``positions_m`` (N, K, 3): UAV i is at ``positions_m[i, k]`` at
``times_s[k]`` and moves in a straight line at constant velocity between grid instants. Sharing the grid makes
every interval one linear motion for *all* UAVs at once, which is what the exact verifier needs. Per-UAV
waypoint lists (what files hold) convert both ways.
"""

from __future__ import annotations

import numpy as np

__all__ = ["to_grid", "positions_at", "join", "uav_waypoints", "sample"]


def to_grid(per_uav_times, per_uav_points, extra_times=()):
    """Resample per-UAV waypoints (lists of (K_i,) times and (K_i, 3) points) onto the union of their times.

    A UAV holds its first position before its first waypoint and its last after its last.
    """
    times = np.unique(
        np.concatenate([np.asarray(t, dtype=float) for t in per_uav_times] + [np.asarray(extra_times, float)])
    )
    return times, positions_at(list(zip(per_uav_times, per_uav_points)), times)


def positions_at(waypoints, t_s) -> np.ndarray:
    """(N, M, 3) every UAV's position at the instants ``t_s`` (M,) from per-UAV ``(t_s, xyz_m)`` waypoints:
    straight lines between waypoints, holding the first position before the first and the last after the last."""
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    out = np.empty((len(waypoints), len(t_s), 3))
    for i, (t, p) in enumerate(waypoints):
        t = np.asarray(t, dtype=float)
        p = np.asarray(p, dtype=float)
        for c in range(3):
            out[i, :, c] = np.interp(t_s, t, p[:, c])
    return out


def join(pieces):
    """Join stage timelines ``[(times_s, positions_m), ...]`` (each starting at 0) end to end."""
    all_t, all_p = [], []
    t0 = 0.0
    for k, (t, p) in enumerate(pieces):
        t = np.asarray(t, dtype=float) + t0
        if k > 0:  # the first instant of a stage is the last of the one before
            t, p = t[1:], p[:, 1:]
        all_t.append(t)
        all_p.append(p)
        t0 = float(t[-1]) if len(t) else t0
    return np.concatenate(all_t), np.concatenate(all_p, axis=1)


def sample(times_s: np.ndarray, positions_m: np.ndarray, t_s) -> np.ndarray:
    """Positions (N, M, 3) of every UAV at the instants ``t_s`` (M,)."""
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    k = np.clip(np.searchsorted(times_s, t_s, side="right") - 1, 0, len(times_s) - 2) if len(times_s) > 1 else None
    if k is None:
        return np.repeat(positions_m[:, :1], len(t_s), axis=1)
    t0, t1 = times_s[k], times_s[k + 1]
    f = np.clip((t_s - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0, 1.0)
    return positions_m[:, k] + f[None, :, None] * (positions_m[:, k + 1] - positions_m[:, k])


def uav_waypoints(times_s: np.ndarray, positions_m: np.ndarray, keep_times=(), tol_m: float = 1e-9):
    """Per-UAV waypoint lists with redundant grid points dropped.

    A grid point is dropped where the UAV's velocity does not change across it (it lies on one straight,
    constant-speed leg), unless its time is in ``keep_times`` (e.g. the instants formations are formed).
    Holds stay as two waypoints at one place. Returns a list of ``(t (K_i,), points (K_i, 3))``.
    """
    keep_t = np.asarray(keep_times, dtype=float)
    out = []
    n, k, _ = positions_m.shape
    if k <= 2:
        return [(times_s.copy(), positions_m[i].copy()) for i in range(n)]
    # predicted position at k from the legs before and after
    t_prev, t_mid, t_next = times_s[:-2], times_s[1:-1], times_s[2:]
    forced = np.isin(t_mid, keep_t) if len(keep_t) else np.zeros(len(t_mid), bool)
    span = t_next - t_prev  # zero where grid instants repeat (a 0 s hold): the point must equal its predecessor
    f = (np.where(span > 0, t_mid - t_prev, 0.0) / np.where(span > 0, span, 1.0))[:, None]
    # the whole fleet at once, a block of UAVs at a time (the same element-wise arithmetic as one UAV alone)
    keep = np.ones((n, k), bool)
    for lo in range(0, n, _BLOCK):
        p = positions_m[lo : lo + _BLOCK]
        predicted = p[:, :-2] + f[None] * (p[:, 2:] - p[:, :-2])
        keep[lo : lo + _BLOCK, 1:-1] = ~(np.linalg.norm(predicted - p[:, 1:-1], axis=2) <= tol_m) | forced[None]
    for i in range(n):
        out.append((times_s[keep[i]], positions_m[i][keep[i]]))
    return out


_BLOCK = 2048
"""UAVs whose waypoints :func:`uav_waypoints` tests at once (bounded temporaries)."""
