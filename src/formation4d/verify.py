"""Independent verification of a plan, from its waypoints alone.

Nothing here reads planner state: the input is the timeline (every UAV's timed waypoints) or the trajectory
(every UAV's polynomial pieces) and the limits. The separation check is exact in continuous time:

* **Linear timelines** (``trajectories.csv``): on the shared time grid every UAV moves linearly between two
  consecutive instants. Per interval (:func:`synchronous_closest`), the motion is cut into sub-intervals in
  which no UAV moves more than twice the safe distance (at most ``MAX_SUBINTERVALS``; longer pieces only widen
  the search); a cKDTree over each sub-interval's midpoints keeps every pair that can come within
  ``max(U, d_safe)`` (U = the smallest distance found so far or at the interval's ends -- an upper bound of
  the minimum), and the closed-form closest approach of each kept pair over the interval is taken.
* **Polynomial trajectories** (``segments.csv``, :func:`min_separation_trajectory`): runs of pieces in which
  every UAV is at ``P_i + S(t) D_i`` with one scalar law S for all (a shared time law: the planner's default)
  are found from the coefficients and checked as the straight segment from min S to max S -- the relative
  positions a pair takes are exactly that segment's. Other pieces go through a Bezier-ball broad phase and the
  exact roots of d|r|^2/dt.

Pairs left out are provably farther apart than the minimum found, so the minimum, its pair and its instant are
exact, and every pair closer than the safe distance is found. Hovering UAVs (holding at a start or a slot while
others move) are included because every UAV is on the grid all the time.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .geometry import MAX_SUBINTERVALS, closest_approach, poly_closest_approach, real_roots_unit
from .timeline import to_grid
from .trajectory import DEGREE, Trajectory, taylor_shift

__all__ = [
    "SeparationResult",
    "FormationCheck",
    "SpeedCheck",
    "VerificationReport",
    "min_separation",
    "check_formations",
    "check_speeds",
    "verify_timeline",
    "verify_waypoints",
    "min_separation_trajectory",
    "check_dynamics",
    "verify_trajectory",
    "vertical_scale",
    "scaled_trajectory",
    "MarginCheck",
    "timing_margins",
    "verify",
    "TOLERANCE_M",
]

TOLERANCE_M = 1e-6
"""Distances and positions are compared with this slack (metres): 1 micrometre of float round-off."""


@dataclass(frozen=True)
class SeparationResult:
    """The exact minimum distance between any two UAVs over the whole timeline."""

    min_distance_m: float
    """Smallest centre-to-centre distance between any two UAVs at any instant (inf for one UAV)."""
    pair: tuple[int, int]
    """The two UAVs (1-based) where it occurs."""
    t_s: float
    """The instant it occurs (the earliest, if it is attained at several)."""
    violations: int
    """Number of distinct pairs that come closer than the safe distance."""
    violating_pairs: tuple = ()
    """Up to 20 violating pairs (1-based) with their distance and instant: ((i, j, d_m, t_s), ...)."""


@dataclass(frozen=True)
class FormationCheck:
    """Whether one formation's slots are all occupied at one instant."""

    index: int
    """The formation's position in the sequence (0 = start)."""
    formed: bool
    t_s: float | None
    """The first grid instant (after the previous formation's) at which every slot holds one UAV."""
    max_error_m: float
    """At that instant (or at the best instant, if none), the largest UAV-to-slot distance."""


@dataclass(frozen=True)
class SpeedCheck:
    """The fastest horizontal and vertical speeds flown (and, for smooth trajectories, the largest
    accelerations, jerks and velocity jumps), against the limits."""

    max_speed_mps: float
    max_climb_speed_mps: float
    speed_limit_mps: float | None
    climb_speed_limit_mps: float | None
    ok: bool
    worst: str
    """Which UAV and leg is the fastest relative to its limit (empty when fine)."""
    max_accel_mps2: float | None = None
    """Largest horizontal acceleration (None: not examined, e.g. a piecewise-linear file)."""
    max_climb_accel_mps2: float | None = None
    """Largest vertical acceleration."""
    max_jerk_mps3: float | None = None
    """Largest jerk (norm of the 3D jerk vector)."""
    max_velocity_jump_mps: float | None = None
    """Largest jump of a UAV's velocity at a breakpoint, start and end included (0 for a smooth trajectory)."""
    accel_limit_mps2: float | None = None
    climb_accel_limit_mps2: float | None = None
    jerk_limit_mps3: float | None = None


@dataclass(frozen=True)
class VerificationReport:
    """Everything the verifier found; ``ok`` is the verdict."""

    safe_distance_m: float
    separation: SeparationResult
    formations: tuple[FormationCheck, ...] = ()
    speeds: SpeedCheck | None = None
    duration_s: float = 0.0
    n_uavs: int = 0
    notes: tuple[str, ...] = field(default=())
    margins: MarginCheck | None = None
    """The stated margins (position error, start jitter) and whether the plan keeps them; None: none stated."""
    vertical_safe_distance_m: float | None = None
    """With a taller safety zone (downwash): two UAVs are separated when (dxy / d)^2 + (dz / DZ)^2 >= 1; the
    separation figures are then distances in the scaled metric (z x d / DZ), i.e. d x the normalised
    separation. None: a sphere (DZ = d)."""

    @property
    def min_normalised_separation(self) -> float:
        """The minimum separation over the safe distance (>= 1 is safe), in the zone's own metric."""
        return self.separation.min_distance_m / self.safe_distance_m
    @property
    def safe(self) -> bool:
        return self.separation.violations == 0

    @property
    def ok(self) -> bool:
        return (
            self.safe
            and all(f.formed for f in self.formations)
            and (self.speeds is None or self.speeds.ok)
            and (self.margins is None or self.margins.ok)
        )

    def failure(self) -> str:
        """One line naming what failed: the closest pair and instant, unformed formations, speeding."""
        parts = []
        s = self.separation
        if not self.safe:
            parts.append(
                f"UAV {s.pair[0]} and UAV {s.pair[1]} come within {s.min_distance_m:.3f} m at t = {s.t_s:.3f} s "
                f"(safe distance {self.safe_distance_m:g} m; {s.violations} pair(s) too close)"
            )
        for f in self.formations:
            if not f.formed:
                parts.append(f"formation {f.index} is never formed (max slot error {f.max_error_m:.3f} m)")
        if self.speeds is not None and not self.speeds.ok:
            parts.append(f"limit exceeded: {self.speeds.worst}")
        if self.margins is not None and not self.margins.ok:
            parts.append("margins: " + self.margins.statement())
        return "; ".join(parts) if parts else "verified"

    def summary(self) -> str:
        """A few lines a person reads; the first says whether the plan is safe."""
        s = self.separation
        lines = []
        if s.pair[0] > 0 and self.vertical_safe_distance_m is not None:
            lines.append(
                f"minimum normalised separation {self.min_normalised_separation:.3f} (>= 1) between UAV {s.pair[0]} and "
                f"UAV {s.pair[1]} at t = {s.t_s:.3f} s (safe distance {self.safe_distance_m:g} m horizontally, "
                f"{self.vertical_safe_distance_m:g} m vertically): "
                + ("SAFE" if self.safe else f"UNSAFE, {s.violations} pair(s) too close")
            )
        elif s.pair[0] > 0:
            lines.append(
                f"min separation {s.min_distance_m:.3f} m between UAV {s.pair[0]} and UAV {s.pair[1]} at t = {s.t_s:.3f} s"
                f" (safe distance {self.safe_distance_m:g} m): "
                + ("SAFE" if self.safe else f"UNSAFE, {s.violations} pair(s) too close")
            )
        else:
            lines.append("one UAV: no pairs to separate")
        for f in self.formations:
            if f.formed:
                lines.append(f"formation {f.index} formed at t = {f.t_s:.3f} s (max slot error {f.max_error_m:.2e} m)")
            else:
                lines.append(f"formation {f.index} NOT formed at any instant (closest: max slot error {f.max_error_m:.3f} m)")
        if self.speeds is not None:
            sp = self.speeds
            lim = lambda v: "none" if v is None else f"{v:g}"  # noqa: E731
            acc = ""
            if sp.max_accel_mps2 is not None:
                acc = (f"; max acceleration {sp.max_accel_mps2:.3f} m/s^2 (limit {lim(sp.accel_limit_mps2)}), "
                       f"vertical {sp.max_climb_accel_mps2:.3f} m/s^2 (limit {lim(sp.climb_accel_limit_mps2)})"
                       + (f", max jerk {sp.max_jerk_mps3:.3f} m/s^3 (limit {lim(sp.jerk_limit_mps3)})"
                          if sp.jerk_limit_mps3 is not None else "")
                       + f", velocity continuous within {sp.max_velocity_jump_mps:.1e} m/s")
            lines.append(
                f"max speed {sp.max_speed_mps:.3f} m/s (limit {lim(sp.speed_limit_mps)}), "
                f"max climb/descent {sp.max_climb_speed_mps:.3f} m/s (limit {lim(sp.climb_speed_limit_mps)})"
                + acc + ("" if sp.ok else f": EXCEEDED by {sp.worst}")
            )
        if self.margins is not None:
            lines.append("margins: " + self.margins.statement())
        return "\n".join(lines)


def _static_min(points, safe):
    """Exact minimum and close pairs of points at one instant."""
    tree = cKDTree(points)
    d, j = tree.query(points, k=2)
    i = int(np.argmin(d[:, 1]))
    pairs = tree.query_pairs(safe - TOLERANCE_M, output_type="ndarray")
    return float(d[i, 1]), (min(i, int(j[i, 1])), max(i, int(j[i, 1]))), pairs


def _threads(jobs: int) -> int:
    """Worker threads for a broad phase of ``jobs`` k-d tree queries (cKDTree releases the GIL)."""
    return max(1, min(jobs, os.cpu_count() or 1, 4))


def _closest_gap(points) -> float:
    """The smallest distance between two of ``points`` (N >= 2)."""
    d, _ = cKDTree(points).query(points, k=2)
    return float(d[:, 1].min())


def synchronous_closest(a, b, safe_distance_m: float, upper_m: float = math.inf, max_step_m: float | None = None,
                        ends_in_upper: bool = False):
    """Closest approaches of points moving linearly and synchronously ``a[i] -> b[i]`` (the fraction s of the
    motion shared by all, from 0 to 1): ``(pairs (M, 2) with i < j, distance (M,), s (M,))`` for a set of pairs
    that contains every pair coming within ``reach = max(safe, U)`` of each other, U = the smallest of
    ``upper_m`` and the closest pairs at s = 0 and s = 1 (exact distances at an instant, so upper bounds of the
    minimum; ``ends_in_upper``: the caller already folded them into ``upper_m``). Every pair left out stays
    farther apart than ``reach`` throughout, so the returned set holds the overall closest pair (unless
    ``upper_m`` is already smaller) and every pair closer than ``safe``.

    Broad phase: the motion is cut into ``m`` sub-intervals in which no point moves more than ``max_step_m``
    (default: twice the safe distance, the fastest balance of trees built and pairs kept at 16,000 UAVs; at
    most ``MAX_SUBINTERVALS``); at each sub-interval's middle, a cKDTree keeps
    the pairs whose centres are within ``reach`` plus the two points' half-moves (on threads). The kept pairs'
    closest approach over the whole motion is then exact (:func:`~formation4d.geometry.closest_approach`)."""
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
    move = np.linalg.norm(b - a, axis=1)
    m = min(MAX_SUBINTERVALS, max(1, int(math.ceil(float(move.max()) / float(max_step_m or 2 * safe)))))
    half = move / (2 * m)
    radius = reach + 2 * float(half.max()) + TOLERANCE_M

    def keys(q):
        mid = a + ((q + 0.5) / m) * (b - a)
        pairs = cKDTree(mid).query_pairs(radius, output_type="ndarray")
        if len(pairs) == 0:
            return np.empty(0, dtype=np.int64)
        i, j = pairs[:, 0], pairs[:, 1]
        gap = np.linalg.norm(mid[i] - mid[j], axis=1)
        keep = gap <= reach + half[i] + half[j] + TOLERANCE_M
        return i[keep].astype(np.int64) * n + j[keep]

    workers = _threads(m) if n * m >= 200_000 else 1
    if workers > 1:
        with ThreadPoolExecutor(workers) as ex:
            found = list(ex.map(keys, range(m)))
    else:
        found = [keys(q) for q in range(m)]
    key = np.unique(np.concatenate(found))
    if len(key) == 0:
        return none
    pairs = np.column_stack([key // n, key % n])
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
        pairs, dist, frac = synchronous_closest(pos[:, k], pos[:, k + 1], safe, min(best[0], gaps[k], gaps[k + 1]),
                                                max_step_m, ends_in_upper=True)
        if len(pairs) == 0:
            continue
        ts = times_s[k] + frac * (times_s[k + 1] - times_s[k])
        w = int(np.argmin(dist))
        consider(dist[w], pairs[w, 0], pairs[w, 1], ts[w])
        record(pairs, dist, ts)
    d, (i, j), t = best
    worst = sorted(((v[0], k, v[1]) for k, v in viol.items()))[:20]
    return SeparationResult(
        d, (i + 1, j + 1), t, len(viol), tuple((k[0] + 1, k[1] + 1, dd, tt) for dd, k, tt in worst)
    )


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
        for k in range(k_from, len(times_s)):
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


def vertical_scale(safe_distance_m, vertical_safe_distance_m) -> float:
    """d / DZ: scaling z by it turns the ellipsoidal safety zone into a sphere of radius d (exactly)."""
    if vertical_safe_distance_m is None:
        return 1.0
    return float(safe_distance_m) / float(vertical_safe_distance_m)


def _scaled_z(positions_m, k: float):
    if k == 1.0:
        return positions_m
    p = np.array(positions_m, dtype=float)
    p[..., 2] *= k
    return p


def verify_timeline(times_s, positions_m, safe_distance_m, formations=(), speed_mps=None,
                    climb_speed_mps=None, vertical_safe_distance_m=None) -> VerificationReport:
    """Verify a timeline on a shared grid: separation (in the zone's metric), formations formed, speeds."""
    k = vertical_scale(safe_distance_m, vertical_safe_distance_m)
    sep = min_separation(times_s, _scaled_z(positions_m, k), safe_distance_m)
    forms = check_formations(times_s, positions_m, formations) if len(formations) else ()
    speeds = check_speeds(times_s, positions_m, speed_mps, climb_speed_mps)
    times_s = np.asarray(times_s, dtype=float)
    return VerificationReport(
        float(safe_distance_m), sep, forms, speeds,
        float(times_s[-1] - times_s[0]) if len(times_s) else 0.0, int(np.shape(positions_m)[0]),
        vertical_safe_distance_m=None if k == 1.0 else float(vertical_safe_distance_m),
    )


def verify_waypoints(per_uav_times, per_uav_points, safe_distance_m, **kw) -> VerificationReport:
    """Verify per-UAV waypoint lists (as read from ``trajectories.csv``)."""
    t, p = to_grid(per_uav_times, per_uav_points)
    return verify_timeline(t, p, safe_distance_m, **kw)


# ---------------------------------------------------------------- smooth (piecewise-polynomial) trajectories

ALL_PAIRS_MAX = 20_000
"""Up to this many pairs (200 UAVs) pairs are checked exactly over whole pieces without a broad phase: every
pair in the first piece, then only pairs with a UAV moving in the piece (two UAVs at rest keep the distance they
had at the piece's start, which the piece before checked). Beyond, the broad phase below picks the candidates.
Both are exact; this one is faster for small fleets and for plans that move a few UAVs at a time."""


def _bezier_radius(c, w):
    """Bounding spheres of cubic pieces over [0, w]: centres (the point at w / 2) and radii (the farthest
    Bezier control point from it; the curve lies in the control points' convex hull). ``c`` (N, 4, 3)."""
    b = c * (w ** np.arange(4))[None, :, None]
    ctrl = np.stack([b[:, 0], b[:, 0] + b[:, 1] / 3, b[:, 0] + 2 * b[:, 1] / 3 + b[:, 2] / 3, b.sum(axis=1)], axis=1)
    centre = b[:, 0] + 0.5 * b[:, 1] + 0.25 * b[:, 2] + 0.125 * b[:, 3]
    return centre, np.linalg.norm(ctrl - centre[:, None], axis=2).max(axis=1)


SHARED_TOL_M = 1e-9
"""A run of pieces counts as one shared straight motion (below) when the fitted form reproduces every UAV's
polynomial within this many metres at every instant (float round-off of the planner's products is ~1e-12 m)."""


@dataclass(frozen=True)
class _SharedRun:
    """Pieces ``k0 .. k1 - 1`` over which every UAV i is at ``P[i] + S(t) D[i]``, one scalar law S for all:
    ``S`` (k1 - k0, 4) its cubic coefficients per piece (in the time since the piece's start)."""

    k0: int
    k1: int
    P: np.ndarray
    D: np.ndarray
    S: np.ndarray

    def range(self, h):
        """The smallest and largest value S takes (ends of pieces and the real roots of S' inside them)."""
        vals = []
        for row, hk in zip(self.S, h[self.k0:self.k1]):
            taus = [0.0, hk]
            crit = real_roots_unit(np.array([[row[1] * hk, 2 * row[2] * hk * hk, 3 * row[3] * hk ** 3]]))[0]
            taus += [float(u) * hk for u in crit if not np.isnan(u)]
            vals += [row[0] + row[1] * t + row[2] * t * t + row[3] * t ** 3 for t in taus]
        return min(vals), max(vals)

    def first_time(self, value, times_s, h):
        """The earliest instant in the run at which S equals each of ``value`` (M,) (within round-off)."""
        value = np.asarray(value, dtype=float)
        out = np.full(len(value), np.nan)
        for q, (row, hk) in enumerate(zip(self.S, h[self.k0:self.k1])):
            todo = np.flatnonzero(np.isnan(out))
            if len(todo) == 0:
                break
            c = np.column_stack([np.full(len(todo), row[0]) - value[todo], np.full(len(todo), row[1] * hk),
                                 np.full(len(todo), row[2] * hk * hk), np.full(len(todo), row[3] * hk ** 3)])
            r = real_roots_unit(c)
            first = np.nanmin(np.where(np.isnan(r), np.inf, r), axis=1)
            hit = np.isfinite(first)
            out[todo[hit]] = times_s[self.k0 + q] + first[hit] * hk
        # round-off at a piece's end (no root found): the breakpoint where S is nearest
        if np.isnan(out).any():
            ends = np.array([row[0] for row in self.S] + [float(np.polyval(self.S[-1][::-1], h[self.k1 - 1]))])
            miss = np.flatnonzero(np.isnan(out))
            out[miss] = times_s[self.k0 + np.argmin(np.abs(ends[None, :] - value[miss, None]), axis=1)]
        return out


def _fit_run(traj: Trajectory, k0: int, k1: int, X) -> _SharedRun | None:
    """The shared form of pieces k0 .. k1 - 1 if it reproduces them within ``SHARED_TOL_M``, else None."""
    h = traj.durations_s
    P = X[:, k0]
    disp = X[:, k0 + 1:k1 + 1] - X[:, k0:k1]  # (N, pieces, 3)
    D = disp[:, int(np.argmax((disp ** 2).sum(axis=(0, 2))))]  # the piece that moves the most sets the direction
    dd = float((D * D).sum())
    dmax = float(np.linalg.norm(D, axis=1).max())
    S = np.zeros((k1 - k0, DEGREE + 1))
    for q, k in enumerate(range(k0, k1)):
        c = traj.coeffs[:, k].copy()  # (N, 4, 3)
        c[:, 0] -= P
        if dd > 0:
            S[q] = np.einsum("nmd,nd->m", c, D) / dd
        err = np.linalg.norm(c - S[q][None, :, None] * D[:, None, :], axis=2)  # (N, 4)
        if float((err * (h[k] ** np.arange(DEGREE + 1))[None, :]).sum(axis=1).max()) > SHARED_TOL_M:
            return None
        # S continuous from piece to piece (a jump would skip part of the segment checked below)
        if q and abs(S[q][0] - float(np.polyval(S[q - 1][::-1], h[k - 1]))) * dmax > SHARED_TOL_M:
            return None
    return _SharedRun(k0, k1, P, D, S)


def _shared_runs(traj: Trajectory) -> list[_SharedRun]:
    """Maximal runs of consecutive pieces that are one shared straight motion (``_SharedRun``): found from the
    coefficients alone -- each piece's displacement parallel to the run's, with one common ratio for all UAVs --
    and then fitted and checked piece by piece. A shared time law per phase (the planner's default) gives one
    run per phase."""
    K = traj.n_pieces
    if K == 0:
        return []
    X = traj.at_breaks()
    disp = X[:, 1:] - X[:, :-1]
    runs, k0 = [], 0
    while k0 < K:
        ref = disp[:, k0]
        k1 = k0 + 1
        while k1 < K:
            nxt = disp[:, k1]
            rr = float((ref * ref).sum())
            beta = float((nxt * ref).sum()) / rr if rr > 0 else 0.0
            if rr > 0 and float(np.linalg.norm(nxt - beta * ref, axis=1).max()) > SHARED_TOL_M:
                break
            if rr == 0:
                ref = nxt
            k1 += 1
        run = _fit_run(traj, k0, k1, X)
        if run is None and k1 - k0 > 1:  # the pieces are parallel but not one law: fit them one by one
            run = _fit_run(traj, k0, k0 + 1, X)
            k1 = k0 + 1
        if run is not None:
            runs.append(run)
        k0 = k1
    return runs


def min_separation_trajectory(traj: Trajectory, safe_distance_m: float,
                              max_step_m: float | None = None, margins_m=None) -> SeparationResult:
    """Exact minimum pairwise distance of a piecewise-polynomial trajectory.

    Runs of one shared straight motion (``P_i + S(t) D_i`` for all UAVs, found by :func:`_shared_runs` from the
    coefficients and reproduced within ``SHARED_TOL_M``) are checked as the segment ``P + S_min D -> P + S_max D``
    with :func:`synchronous_closest`: S is continuous, so a pair's relative position takes exactly the values
    of that segment, and the closest approach's instant is the first at which S reaches the minimising value.

    Every other piece is one polynomial per UAV. It is cut into sub-intervals in which no UAV strays more than about
    one safe distance (at most ``MAX_SUBINTERVALS``); per sub-interval each UAV's arc lies in a ball (centre:
    its position at the middle; radius: the farthest of its Bezier control points), a cKDTree over the centres
    yields every pair whose balls come within max(U, d_safe) (U = the smallest centre distance, an upper bound
    of the minimum there), and :func:`~formation4d.geometry.poly_closest_approach` gives each such pair's exact
    minimum. Pairs left out are provably farther apart than the minimum found, so the minimum, its pair and its
    instant are exact (to float round-off), and every pair closer than the safe distance is found.

    ``margins_m`` (N, K), if given, is subtracted per UAV and piece: the result is then the minimum over pairs and
    instants of distance - m_i - m_j (what :func:`timing_margins` uses), found just as exactly.
    """
    n = traj.n_uavs
    if n < 2:
        return SeparationResult(math.inf, (0, 0), 0.0, 0)
    safe = float(safe_distance_m)
    step = float(max_step_m or safe)
    best = [math.inf, (0, 0), 0.0]
    viol: dict[tuple[int, int], tuple[float, float]] = {}
    h = traj.durations_s
    if traj.n_pieces == 0 or not np.any(h > 0):
        p = traj.at_breaks()[:, 0] if traj.n_pieces else traj.coeffs[:, 0, 0]
        d, (i, j), pairs = _static_min(p, safe)
        best = [d, (i, j), float(traj.times_s[0])]
        for a, b in pairs:
            viol[(int(a), int(b))] = (float(np.linalg.norm(p[a] - p[b])), float(traj.times_s[0]))
    if n * (n - 1) // 2 <= ALL_PAIRS_MAX:  # a small fleet: pair by pair over whole pieces, no broad phase
        ii, jj = np.triu_indices(n, 1)
        moving = np.abs(traj.coeffs[:, :, 1:]).max(axis=(2, 3)) > 0  # (N, K)
        pending = []  # (piece, pair indices into ii/jj)
        for k in np.flatnonzero(h > 0):
            if margins_m is not None or not pending:  # every pair once; margins change per piece
                sel = np.arange(len(ii))
            else:  # a pair of UAVs both at rest keeps the distance it had at the piece's start, checked before
                sel = np.flatnonzero(moving[ii, k] | moving[jj, k])
            if len(sel):
                pending.append((k, sel))
        for k, sel in pending:
            pi, pj = ii[sel], jj[sel]
            dist, tau = poly_closest_approach(traj.coeffs[pi, k] - traj.coeffs[pj, k], h[k])
            if margins_m is not None:
                m = np.asarray(margins_m, dtype=float)[:, k]
                dist = dist - m[pi] - m[pj]
            ts = traj.times_s[k] + tau
            w = int(np.argmin(dist))
            if dist[w] < best[0] - 1e-12 or (abs(dist[w] - best[0]) <= 1e-12 and ts[w] < best[2]):
                best = [float(dist[w]), (int(pi[w]), int(pj[w])), float(ts[w])]
            for q in np.flatnonzero(dist < safe - TOLERANCE_M):
                key = (int(pi[q]), int(pj[q]))
                if key not in viol or dist[q] < viol[key][0]:
                    viol[key] = (float(dist[q]), float(ts[q]))
    covered = np.zeros(traj.n_pieces, dtype=bool)
    if n * (n - 1) // 2 > ALL_PAIRS_MAX and margins_m is None:
        # runs of one shared straight motion P + S(t) D: the relative positions a pair takes are exactly those
        # of the segment from S = min S to S = max S, so the linear closest approach is exact there
        for run in _shared_runs(traj):
            lo, hi = run.range(h)
            pairs, dist, frac = synchronous_closest(run.P + lo * run.D, run.P + hi * run.D, safe, best[0],
                                                    max_step_m)
            covered[run.k0:run.k1] = True
            if len(pairs) == 0:
                continue
            w = int(np.argmin(dist))
            bad = np.flatnonzero(dist < safe - TOLERANCE_M)
            want = np.concatenate([[w], bad])
            ts = run.first_time(lo + frac[want] * (hi - lo), traj.times_s, h)
            if dist[w] < best[0] - 1e-12 or (abs(dist[w] - best[0]) <= 1e-12 and ts[0] < best[2]):
                best = [float(dist[w]), (int(pairs[w, 0]), int(pairs[w, 1])), float(ts[0])]
            for q, t in zip(bad, ts[1:]):
                key = (int(pairs[q, 0]), int(pairs[q, 1]))
                if key not in viol or dist[q] < viol[key][0]:
                    viol[key] = (float(dist[q]), float(t))
    for k in range(traj.n_pieces) if n * (n - 1) // 2 > ALL_PAIRS_MAX else ():
        if h[k] <= 0 or covered[k]:
            continue
        c = traj.coeffs[:, k]
        mk = None if margins_m is None else np.asarray(margins_m, dtype=float)[:, k]
        mmax = 0.0 if mk is None else float(mk.max())
        reach_bound = (np.linalg.norm(c[:, 1], axis=1) * h[k] + np.linalg.norm(c[:, 2], axis=1) * h[k] ** 2
                       + np.linalg.norm(c[:, 3], axis=1) * h[k] ** 3)
        m = min(MAX_SUBINTERVALS, max(1, int(math.ceil(float(reach_bound.max()) / step))))
        w = h[k] / m
        for q in range(m):
            cq = taylor_shift(c, q * w) if q else c
            centre, rad = _bezier_radius(cq, w)
            tree = cKDTree(centre)
            dnn, _ = tree.query(centre, k=2)
            u = float(dnn[:, 1].min())
            reach = max(u, safe)
            pairs = tree.query_pairs(reach + 2 * float(rad.max()) + 2 * mmax, output_type="ndarray")
            if len(pairs) == 0:
                continue
            gap = np.linalg.norm(centre[pairs[:, 0]] - centre[pairs[:, 1]], axis=1)
            slack = reach + rad[pairs[:, 0]] + rad[pairs[:, 1]] + TOLERANCE_M
            if mk is not None:
                slack = slack + mk[pairs[:, 0]] + mk[pairs[:, 1]]
            pairs = pairs[gap <= slack]
            if len(pairs) == 0:
                continue
            dist, tau = poly_closest_approach(cq[pairs[:, 0]] - cq[pairs[:, 1]], w)
            if mk is not None:  # margins are constant per piece: the closest approach also minimises d - m_i - m_j
                dist = dist - mk[pairs[:, 0]] - mk[pairs[:, 1]]
            ts = traj.times_s[k] + q * w + tau
            wbest = int(np.argmin(dist))
            if dist[wbest] < best[0] - 1e-12 or (abs(dist[wbest] - best[0]) <= 1e-12 and ts[wbest] < best[2]):
                best = [float(dist[wbest]), tuple(sorted((int(pairs[wbest, 0]), int(pairs[wbest, 1])))), float(ts[wbest])]
            bad = dist < safe - TOLERANCE_M
            for (i, j), d, t in zip(np.sort(pairs[bad], axis=1), dist[bad], ts[bad]):
                key = (int(i), int(j))
                if key not in viol or d < viol[key][0]:
                    viol[key] = (float(d), float(t))
    d, (i, j), t = best
    worst = sorted(((v[0], key, v[1]) for key, v in viol.items()))[:20]
    return SeparationResult(d, (i + 1, j + 1), t, len(viol),
                            tuple((key[0] + 1, key[1] + 1, dd, tt) for dd, key, tt in worst))


def _max_norm_quadratic(c0, c1, c2, h):
    """Largest |c0 + c1 tau + c2 tau^2| over tau in [0, h] for vectors (M, D): endpoints and the real roots of
    the cubic d|.|^2/dtau."""
    u1, u2 = c1 * h[:, None], c2 * (h ** 2)[:, None]
    df = np.stack([np.einsum("md,md->m", c0, u1), np.einsum("md,md->m", u1, u1) + 2 * np.einsum("md,md->m", c0, u2),
                   3 * np.einsum("md,md->m", u1, u2), 2 * np.einsum("md,md->m", u2, u2)], axis=1)
    cand = np.concatenate([np.zeros((len(h), 1)), np.ones((len(h), 1)), real_roots_unit(df)], axis=1)
    uu = np.nan_to_num(cand)[..., None]
    vals = np.linalg.norm(c0[:, None] + uu * u1[:, None] + uu ** 2 * u2[:, None], axis=2)
    vals = np.where(np.isnan(cand), -np.inf, vals)
    k = np.argmax(vals, axis=1)
    return vals[np.arange(len(h)), k], cand[np.arange(len(h)), k] * h


def check_dynamics(traj: Trajectory, speed_mps=None, climb_speed_mps=None, accel_mps2=None,
                   climb_accel_mps2=None, jerk_mps3=None, rel_tol: float = 1e-6) -> SpeedCheck:
    """Exact largest horizontal and vertical speed and acceleration, jerk, and velocity jumps of a
    piecewise-polynomial trajectory, against the limits (``None`` or inf: not limited). Velocity must be
    continuous (a UAV at rest before its first and after its last piece) whenever an acceleration limit is
    finite."""
    n, K = traj.n_uavs, traj.n_pieces
    if K == 0 or n == 0:
        return SpeedCheck(0.0, 0.0, speed_mps, climb_speed_mps, True, "", 0.0, 0.0, 0.0, 0.0,
                          accel_mps2, climb_accel_mps2, jerk_mps3)
    h = np.broadcast_to(traj.durations_s, (n, K)).reshape(-1)
    c = traj.coeffs.reshape(n * K, DEGREE + 1, 3)
    v0, v1, v2 = c[:, 1], 2 * c[:, 2], 3 * c[:, 3]  # velocity = v0 + v1 tau + v2 tau^2
    vh, vh_t = _max_norm_quadratic(v0[:, :2], v1[:, :2], v2[:, :2], h)
    vz, vz_t = _max_norm_quadratic(v0[:, 2:], v1[:, 2:], v2[:, 2:], h)
    a_start, a_end = 2 * c[:, 2], 2 * c[:, 2] + 6 * c[:, 3] * h[:, None]  # acceleration is linear in tau
    ah = np.maximum(np.linalg.norm(a_start[:, :2], axis=1), np.linalg.norm(a_end[:, :2], axis=1))
    az = np.maximum(np.abs(a_start[:, 2]), np.abs(a_end[:, 2]))
    jerk = np.linalg.norm(6 * c[:, 3], axis=1)
    # velocity at every breakpoint, from the left and from the right (at rest outside the trajectory)
    hk = traj.durations_s[None, :, None]
    cc = traj.coeffs
    v_left = cc[:, :, 1] + 2 * cc[:, :, 2] * hk + 3 * cc[:, :, 3] * hk ** 2  # end of each piece
    v_right = cc[:, :, 1]
    zero = np.zeros((n, 1, 3))
    jumps = np.linalg.norm(np.concatenate([v_right, zero], axis=1) - np.concatenate([zero, v_left], axis=1), axis=2)
    smooth_needed = any(v is not None and math.isfinite(v) for v in (accel_mps2, climb_accel_mps2))
    ok, worst, ratio_best = True, "", 0.0
    piece_of = lambda m: divmod(int(m), K)  # noqa: E731
    checks = [(vh, vh_t, speed_mps, "horizontal speed", "m/s"), (vz, vz_t, climb_speed_mps, "vertical speed", "m/s"),
              (ah, None, accel_mps2, "horizontal acceleration", "m/s^2"),
              (az, None, climb_accel_mps2, "vertical acceleration", "m/s^2"), (jerk, None, jerk_mps3, "jerk", "m/s^3")]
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
                when = (f"at t = {traj.times_s[k] + at[m]:.3f} s" if at is not None
                        else f"between t = {traj.times_s[k]:.3f} s and {traj.times_s[k + 1]:.3f} s")
                worst = f"UAV {i + 1} {label} {arr[m]:.3f} {unit} > {lim:g} {unit} {when}"
    jump = float(jumps.max())
    if smooth_needed and jump > 1e-6 and ok:
        i, k = np.unravel_index(int(np.argmax(jumps)), jumps.shape)
        ok = False
        worst = f"UAV {i + 1} velocity jumps by {jump:.3f} m/s at t = {traj.times_s[k]:.3f} s"
    return SpeedCheck(float(vh.max()), float(vz.max()), speed_mps, climb_speed_mps, ok, worst, float(ah.max()),
                      float(az.max()), float(jerk.max()), jump, accel_mps2, climb_accel_mps2, jerk_mps3)


@dataclass(frozen=True)
class MarginCheck:
    """Whether the plan keeps the safe distance when every UAV is off by up to ``position_error_m`` in space and
    the UAVs' clocks are up to ``start_jitter_s`` apart (a conservative bound, :func:`timing_margins`)."""

    safe_distance_m: float
    position_error_m: float
    start_jitter_s: float
    worst_m: float
    """The smallest distance any two UAVs can come to under those errors (bound)."""
    pair: tuple[int, int]
    t_s: float
    ok: bool

    def statement(self) -> str:
        """One line: "holds 2 m for position errors up to 0.5 m and timing errors up to 0.3 s ..." or not."""
        safe_distance_m = self.safe_distance_m
        if self.ok:
            return (f"holds {safe_distance_m:g} m for position errors up to {self.position_error_m:g} m and timing "
                    f"errors up to {self.start_jitter_s:g} s (worst case {self.worst_m:.3f} m, UAV {self.pair[0]} "
                    f"and UAV {self.pair[1]} at t = {self.t_s:.3f} s; conservative bound)")
        return (f"does NOT hold {safe_distance_m:g} m for position errors up to {self.position_error_m:g} m and "
                f"timing errors up to {self.start_jitter_s:g} s: UAV {self.pair[0]} and UAV {self.pair[1]} could come "
                f"within {self.worst_m:.3f} m at t = {self.t_s:.3f} s")


def _piece_speed(traj: Trajectory) -> np.ndarray:
    """(N, K) largest 3D speed of every UAV in every piece (exact: endpoints and critical points)."""
    n, K = traj.n_uavs, traj.n_pieces
    h = np.broadcast_to(traj.durations_s, (n, K)).reshape(-1)
    c = traj.coeffs.reshape(n * K, DEGREE + 1, 3)
    v, _ = _max_norm_quadratic(c[:, 1], 2 * c[:, 2], 3 * c[:, 3], h)
    return v.reshape(n, K)


def timing_margins(traj: Trajectory, safe_distance_m: float, position_error_m: float = 0.0,
                   start_jitter_s: float = 0.0) -> MarginCheck:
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
            margins[:, k] = J * speed[:, lo[k]:max(hi[k], lo[k] + 1)].max(axis=1)
    margins += float(position_error_m)
    sep = min_separation_trajectory(traj, safe_distance_m, margins_m=margins[:, :K] if K else None)
    return MarginCheck(float(safe_distance_m), float(position_error_m), float(start_jitter_s), sep.min_distance_m,
                       sep.pair, sep.t_s,
                       sep.min_distance_m >= float(safe_distance_m) - TOLERANCE_M)


def scaled_trajectory(traj: Trajectory, k: float) -> Trajectory:
    """The trajectory with z (and its derivatives) scaled by ``k`` (:func:`vertical_scale`)."""
    if k == 1.0:
        return traj
    c = traj.coeffs.copy()
    c[..., 2] *= k
    return Trajectory(traj.times_s, c)


def verify_trajectory(traj: Trajectory, safe_distance_m, formations=(), speed_mps=None, climb_speed_mps=None,
                      accel_mps2=None, climb_accel_mps2=None, jerk_mps3=None,
                      vertical_safe_distance_m=None) -> VerificationReport:
    """Verify a piecewise-polynomial trajectory exactly: separation (in the zone's metric), formations formed (at
    breakpoints), speeds, accelerations, jerk and velocity continuity."""
    k = vertical_scale(safe_distance_m, vertical_safe_distance_m)
    sep = min_separation_trajectory(scaled_trajectory(traj, k), safe_distance_m)
    forms = check_formations(traj.times_s, traj.at_breaks(), formations) if len(formations) else ()
    dyn = check_dynamics(traj, speed_mps, climb_speed_mps, accel_mps2, climb_accel_mps2, jerk_mps3)
    return VerificationReport(float(safe_distance_m), sep, forms, dyn, traj.duration_s, traj.n_uavs,
                              vertical_safe_distance_m=None if k == 1.0 else float(vertical_safe_distance_m))


def verify(plan_or_waypoints, safe_distance_m=None, formations=None, speed_mps=None,
           climb_speed_mps=None) -> VerificationReport:
    """Verify a :class:`~formation4d.plan.Plan` or per-UAV ``[(t_s, xyz_m), ...]`` waypoints.

    For a Plan, limits and formations default to the plan's own; only its waypoints are examined.
    """
    wps = getattr(plan_or_waypoints, "waypoints", plan_or_waypoints)
    lim = getattr(plan_or_waypoints, "limits", None)
    if lim is not None:
        safe_distance_m = lim.safe_distance_m if safe_distance_m is None else safe_distance_m
        speed_mps = lim.speed_mps if speed_mps is None else speed_mps
        climb_speed_mps = lim.climb_speed_mps if climb_speed_mps is None else climb_speed_mps
        if formations is None:
            formations = plan_or_waypoints.formations
    if safe_distance_m is None:
        raise TypeError("verify() needs safe_distance_m for bare waypoints")
    return verify_waypoints([w[0] for w in wps], [w[1] for w in wps], safe_distance_m,
                            formations=formations or (), speed_mps=speed_mps, climb_speed_mps=climb_speed_mps)
