"""Linear timelines (``trajectories.csv``): every UAV moves linearly between two consecutive instants of one shared
time grid; the separation, formations and speeds checked exactly (the package docstring, Linear timelines)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import closest_approach, moving_candidates
from ..timeline import to_grid
from .report import TOLERANCE_M, FormationCheck, SeparationResult, SpeedCheck, VerificationReport
from .zone import scaled_z, vertical_scale

__all__ = [
    "synchronous_closest",
    "min_separation",
    "check_formations",
    "check_speeds",
    "verify_timeline",
    "verify_waypoints",
]


def _static_min(points, safe):
    """Exact minimum and close pairs of points at one instant."""
    tree = cKDTree(points)
    d, j = tree.query(points, k=2, workers=-1)
    i = int(np.argmin(d[:, 1]))
    pairs = tree.query_pairs(safe - TOLERANCE_M, output_type="ndarray")
    return float(d[i, 1]), (min(i, int(j[i, 1])), max(i, int(j[i, 1]))), pairs


_GAP_SAMPLE = 64
"""Points whose nearest neighbour :func:`_closest_gap` looks up first, for an upper bound of the smallest gap."""


def _closest_gap(points) -> float:
    """The smallest distance between two of ``points`` (N >= 2): the smallest nearest-neighbour distance (a
    cKDTree's). From ``8 _GAP_SAMPLE`` points the query of every point is bounded by an upper bound of it (the
    nearest-neighbour distance of ``_GAP_SAMPLE`` points spread over the set, a distance between two of them,
    grown by 1e-6 relative): a point whose neighbour lies beyond gets inf, the two points of the closest pair
    still their exact distance, so the minimum is the same figure; the search prunes what lies beyond
    (16,000 UAVs: 23-29 -> 11-16 ms a call, a dozen per verification, ``16000:479:11``)."""
    points = np.asarray(points, dtype=float)
    tree = cKDTree(points)
    bound = np.inf
    if len(points) >= 8 * _GAP_SAMPLE:
        pick = np.unique(np.linspace(0, len(points) - 1, _GAP_SAMPLE).astype(np.int64))
        near, _ = tree.query(points[pick], k=2)
        bound = float(near[:, 1].min()) * (1 + 1e-6)
        if bound == 0.0:  # two points at one spot: the gap is 0 (the query takes only distances below its bound)
            return 0.0
    d, _ = tree.query(points, k=2, distance_upper_bound=bound, workers=-1)  # per point the same query either core
    return float(d[:, 1].min())


def synchronous_closest(
    a,
    b,
    safe_distance_m: float,
    upper_m: float = math.inf,
    max_step_m: float | None = None,
    ends_in_upper: bool = False,
):
    """Closest approaches of points moving linearly and synchronously ``a[i] -> b[i]`` (the fraction s of the
    motion shared by all, from 0 to 1): ``(pairs (M, 2) with i < j, distance (M,), s (M,))`` for a set of pairs
    that contains every pair coming within ``reach = max(safe, U)`` of each other, U = the smallest of
    ``upper_m`` and the closest pairs at s = 0 and s = 1 (exact distances at an instant, so upper bounds of the
    minimum; ``ends_in_upper``: the caller already folded them into ``upper_m``). Every pair left out stays
    farther apart than ``reach`` throughout, so the returned set holds the overall closest pair (unless
    ``upper_m`` is already smaller) and every pair closer than ``safe``.

    Broad phase: :func:`~formation4d.geometry.moving_candidates` (kinetic, or sub-intervals in which no point
    moves more than ``max_step_m``, default twice the safe distance) gives exactly the pairs coming within
    ``reach`` + ``TOLERANCE_M``; their closest approach over the whole motion is then exact
    (:func:`~formation4d.geometry.closest_approach`)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    n = len(a)
    none = (np.empty((0, 2), dtype=np.int64), np.empty(0), np.empty(0))
    if n < 2:
        return none
    safe = float(safe_distance_m)
    upper = float(upper_m)
    for p in () if ends_in_upper else (a, b):
        upper = min(upper, _closest_gap(p))
    reach = max(upper, safe)
    pairs = moving_candidates(a, b, reach + TOLERANCE_M, max_step_m or 2 * safe)
    if len(pairs) == 0:
        return none
    dist, frac = closest_approach(a[pairs[:, 0]], b[pairs[:, 0]], a[pairs[:, 1]], b[pairs[:, 1]])
    return pairs, dist, frac


def min_separation(times_s, positions_m, safe_distance_m: float, max_step_m: float | None = None) -> SeparationResult:
    """Exact minimum pairwise distance over the whole timeline (see the module docstring)."""
    times_s = np.asarray(times_s, dtype=float)
    pos = np.asarray(positions_m, dtype=float)
    n = pos.shape[0]
    if n < 2:
        return SeparationResult(math.inf, (0, 0), 0.0, 0)
    safe = float(safe_distance_m)
    best = (math.inf, (0, 0), 0.0)
    viol: dict[tuple[int, int], tuple[float, float]] = {}

    def consider(d, i, j, t):
        nonlocal best
        if d < best[0] - 1e-12 or (abs(d - best[0]) <= 1e-12 and t < best[2]):
            best = (float(d), (int(i), int(j)), float(t))

    def record(pairs, dists, ts):
        bad = dists < safe - TOLERANCE_M
        for (i, j), d, t in zip(pairs[bad], dists[bad], ts[bad]):
            key = (int(i), int(j))
            if key not in viol or d < viol[key][0]:
                viol[key] = (float(d), float(t))

    K = len(times_s)
    if K == 1:
        d, (i, j), pairs = _static_min(pos[:, 0], safe)
        consider(d, i, j, times_s[0])
        if len(pairs):
            dd = np.linalg.norm(pos[pairs[:, 0], 0] - pos[pairs[:, 1], 0], axis=1)
            record(pairs, dd, np.full(len(pairs), times_s[0]))
    gaps = [_closest_gap(pos[:, k]) for k in range(K)] if K > 1 else []  # each instant once, not per interval
    for k in range(K - 1):
        pairs, dist, frac = synchronous_closest(
            pos[:, k], pos[:, k + 1], safe, min(best[0], gaps[k], gaps[k + 1]), max_step_m, ends_in_upper=True
        )
        if len(pairs) == 0:
            continue
        ts = times_s[k] + frac * (times_s[k + 1] - times_s[k])
        w = int(np.argmin(dist))
        consider(dist[w], pairs[w, 0], pairs[w, 1], ts[w])
        record(pairs, dist, ts)
    d, (i, j), t = best
    worst = sorted(((v[0], k, v[1]) for k, v in viol.items()))[:20]
    return SeparationResult(d, (i + 1, j + 1), t, len(viol), tuple((k[0] + 1, k[1] + 1, dd, tt) for dd, k, tt in worst))


def check_formations(times_s, positions_m, formations, tol_m: float = 1e-3) -> tuple[FormationCheck, ...]:
    """For each formation in order, the first grid instant at which it is formed: with at most as many slots as
    UAVs, every slot holds one UAV (a different one each; the others are spares, anywhere); with more slots than
    UAVs, every UAV holds a different slot (the rest stay empty)."""
    times_s = np.asarray(times_s, dtype=float)
    pos = np.asarray(positions_m, dtype=float)
    out = []
    k_from = 0
    for idx, slots in enumerate(formations):
        slots = np.asarray(slots, dtype=float)
        fewer = len(slots) <= pos.shape[0]
        slot_tree = None if fewer else cKDTree(slots)
        found = None
        best_err = math.inf
        # a necessary condition first: the first slot holds a UAV (fewer) or the first UAV holds a slot; only the
        # instants that pass it get the full test (a cKDTree each). Where none passes that, the formation is not
        # formed and the full test of every instant gives the smallest error (``best_err``).
        for probe in (True, False):
            best_err = math.inf
            for k in range(k_from, len(times_s)):
                if (
                    probe
                    and fewer
                    and np.einsum("ij,ij->i", pos[:, k] - slots[0], pos[:, k] - slots[0]).min()
                    > (tol_m * (1 + 1e-6)) ** 2
                ):
                    continue
                if probe and not fewer and slot_tree.query(pos[0, k])[0] > tol_m * (1 + 1e-6):
                    continue
                if fewer:  # nearest UAV to every slot
                    d, j = cKDTree(pos[:, k]).query(slots)
                    distinct = len(np.unique(j)) == len(slots)
                else:  # nearest slot to every UAV
                    d, j = slot_tree.query(pos[:, k])
                    distinct = len(np.unique(j)) == pos.shape[0]
                err = float(d.max())
                if err <= tol_m and distinct:
                    found = k
                    best_err = err
                    break
                best_err = min(best_err, err)
            if found is not None:
                break
        if found is None:
            out.append(FormationCheck(idx, False, None, best_err))
        else:
            out.append(FormationCheck(idx, True, float(times_s[found]), best_err))
            k_from = found
    return tuple(out)


def check_speeds(times_s, positions_m, speed_mps=None, climb_speed_mps=None, rel_tol=1e-6) -> SpeedCheck:
    """Fastest horizontal and vertical speed of any UAV on any leg, against the limits."""
    times_s = np.asarray(times_s, dtype=float)
    pos = np.asarray(positions_m, dtype=float)
    if len(times_s) < 2:
        return SpeedCheck(0.0, 0.0, speed_mps, climb_speed_mps, True, "")
    dt = np.diff(times_s)
    dp = np.diff(pos, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        vh = np.linalg.norm(dp[..., :2], axis=2) / dt
        vz = np.abs(dp[..., 2]) / dt
    vh = np.nan_to_num(vh, nan=0.0, posinf=math.inf)
    vz = np.nan_to_num(vz, nan=0.0, posinf=math.inf)
    ok = True
    worst = ""
    ratio_best = 0.0
    for arr, lim, label in ((vh, speed_mps, "horizontal"), (vz, climb_speed_mps, "vertical")):
        if lim is None:
            continue
        r = arr / lim
        i, k = np.unravel_index(int(np.argmax(r)), r.shape)
        if r[i, k] > 1 + rel_tol:
            ok = False
            if r[i, k] > ratio_best:
                ratio_best = float(r[i, k])
                worst = (
                    f"UAV {i + 1} {label} {arr[i, k]:.3f} m/s > {lim:g} m/s "
                    f"between t = {times_s[k]:.3f} s and {times_s[k + 1]:.3f} s"
                )
    return SpeedCheck(float(vh.max()), float(vz.max()), speed_mps, climb_speed_mps, ok, worst)


def verify_timeline(
    times_s,
    positions_m,
    safe_distance_m,
    formations=(),
    speed_mps=None,
    climb_speed_mps=None,
    vertical_safe_distance_m=None,
) -> VerificationReport:
    """Verify a timeline on a shared grid: separation (in the zone's metric), formations formed, speeds."""
    k = vertical_scale(safe_distance_m, vertical_safe_distance_m)
    sep = min_separation(times_s, scaled_z(positions_m, k), safe_distance_m)
    forms = check_formations(times_s, positions_m, formations) if len(formations) else ()
    speeds = check_speeds(times_s, positions_m, speed_mps, climb_speed_mps)
    times_s = np.asarray(times_s, dtype=float)
    return VerificationReport(
        float(safe_distance_m),
        sep,
        forms,
        speeds,
        float(times_s[-1] - times_s[0]) if len(times_s) else 0.0,
        int(np.shape(positions_m)[0]),
        vertical_safe_distance_m=None if k == 1.0 else float(vertical_safe_distance_m),
    )


def verify_waypoints(per_uav_times, per_uav_points, safe_distance_m, **kw) -> VerificationReport:
    """Verify per-UAV waypoint lists (as read from ``trajectories.csv``)."""
    t, p = to_grid(per_uav_times, per_uav_points)
    return verify_timeline(t, p, safe_distance_m, **kw)
