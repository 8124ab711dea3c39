"""Piecewise-polynomial trajectories of a whole fleet on one shared set of breakpoints.

A :class:`Trajectory` is ``times_s`` (K + 1,) ascending breakpoints and ``coeffs`` (N, K, 4, 3): in piece k
(``times_s[k] <= t <= times_s[k + 1]``) UAV i is at ``sum_d coeffs[i, k, d] * tau**d`` with tau = t -
``times_s[k]`` (seconds) -- power-basis coefficients of degree <= 3 per axis (x, y, z metres east, north, up;
then m/s, m/s^2, m/s^3). Before the first breakpoint a UAV holds its first position, after the last its last.
Sharing the breakpoints makes every piece one polynomial for *all* UAVs at once, which is what the exact
verifier needs; per-UAV segment lists (what the segments file holds) convert both ways, splitting polynomials
at the union of all breakpoints by an exact Taylor shift.

The piecewise-linear timeline of the idealised (constant-speed) plans is the degree-1 case.

A :class:`RaggedTrajectory` is the same motion with every UAV on its own breakpoints (one-UAV
:class:`Trajectory` rows): for per-UAV work -- a mission flight's legs and timing envelope
(:mod:`formation4d.verify.envelope`) -- where the union would multiply every UAV's pieces by the fleet's.
:func:`uav_rows` gives either kind's rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Trajectory",
    "RaggedTrajectory",
    "uav_rows",
    "from_timeline",
    "join",
    "taylor_shift",
    "per_uav_segments",
    "from_segments",
    "sample_rows",
    "DEGREE",
]

DEGREE = 3
"""Highest polynomial degree a trajectory holds (cubic: jerk-limited S-curves)."""
_GATHER_CELLS = 1 << 16
"""Up to this many (UAV, instant) cells :meth:`Trajectory.derivative_at` gathers every instant's piece at once
(about 6 MB of coefficients); beyond, it walks the pieces (one UAV's samples over a fleet's many shared pieces
made a Python loop over thousands of pieces per UAV: ``missions.encoder.leg_peaks`` at 300 UAVs)."""


@dataclass(frozen=True)
class Trajectory:
    """Every UAV's motion as polynomials on shared breakpoints (module docstring)."""

    times_s: np.ndarray
    """(K + 1,) ascending breakpoints, seconds."""
    coeffs: np.ndarray
    """(N, K, 4, 3) power-basis coefficients per UAV, piece, degree and axis, in local time."""

    @property
    def n_uavs(self) -> int:
        return int(self.coeffs.shape[0])

    @property
    def n_pieces(self) -> int:
        return int(self.coeffs.shape[1])

    @property
    def start_s(self) -> float:
        return float(self.times_s[0])

    @property
    def end_s(self) -> float:
        return float(self.times_s[-1])

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0])

    @property
    def durations_s(self) -> np.ndarray:
        return np.diff(self.times_s)

    def _locate(self, t_s):
        t = np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)), self.times_s[0], self.times_s[-1])
        k = np.clip(np.searchsorted(self.times_s, t, side="right") - 1, 0, max(self.n_pieces - 1, 0))
        return k, t - self.times_s[k]

    def derivative_at(self, t_s, order: int = 0) -> np.ndarray:
        """(N, M, 3) position (order 0), velocity (1) or acceleration (2) of every UAV at the instants ``t_s``.
        Velocity and acceleration are the right-hand ones at a breakpoint, and zero outside the trajectory."""
        t_in = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.zeros((self.n_uavs, len(t_in), 3))
        if self.n_pieces == 0:
            return out
        k, tau = self._locate(t_in)
        if self.n_uavs * len(t_in) <= _GATHER_CELLS:  # few UAVs or instants: every instant's piece gathered at once
            out = _horner(self.coeffs[:, k], tau[None, :, None], order)  # (N, M, 4, 3) coefficients
        else:
            self._by_piece(k, tau, order, out)
        if order:
            outside = (t_in < self.times_s[0]) | (t_in >= self.times_s[-1])
            out[:, outside] = 0.0
        return out

    def _by_piece(self, k, tau, order: int, out) -> None:
        """:meth:`derivative_at` one piece at a time: (N, 4, 3) coefficients each, Horner (many UAVs)."""
        order_k = np.argsort(k, kind="stable")
        ks, starts = np.unique(k[order_k], return_index=True)
        ends = np.append(starts[1:], len(order_k))
        for piece, a, b in zip(ks, starts, ends):  # one piece at a time: (N, 4, 3) coefficients, Horner
            idx = order_k[a:b]
            out[:, idx] = _horner(self.coeffs[:, piece, None], tau[idx][None, :, None], order)

    def positions_at(self, t_s) -> np.ndarray:
        """(N, M, 3) every UAV's position at the instants ``t_s``."""
        return self.derivative_at(t_s, 0)

    def at_breaks(self) -> np.ndarray:
        """(N, K + 1, 3) positions at every breakpoint."""
        if self.n_pieces == 0:
            return self.coeffs[:, :0, 0].reshape(self.n_uavs, 0, 3)
        end = _end_values(self.coeffs, self.durations_s)
        return np.concatenate([self.coeffs[:, :, 0], end[:, -1:]], axis=1)

    @property
    def degree(self) -> int:
        """The highest degree with a nonzero coefficient."""
        nz = (
            np.flatnonzero(np.abs(self.coeffs).reshape(self.n_uavs * self.n_pieces, 4, 3).max(axis=(0, 2)) > 0)
            if self.n_pieces and self.n_uavs
            else []
        )
        return int(nz[-1]) if len(nz) else 0


@dataclass(frozen=True)
class RaggedTrajectory:
    """A fleet's motion with every UAV on its own breakpoints: ``rows``, one one-UAV :class:`Trajectory` each
    (module docstring). What per-UAV work needs where the union of breakpoints does not pay: a 300-UAV show's
    firmware-timed flights share 43,463 pieces where a UAV has about 150 of its own, so a shared
    :class:`Trajectory` of one flight held 1.2 GB of coefficients and every per-UAV pass walked the fleet's
    pieces. :meth:`shared` gives the shared form (what the exact pairwise verifier needs)."""

    rows: tuple
    """(N,) one-UAV :class:`Trajectory` per UAV, each on its own breakpoints."""

    @classmethod
    def of_segments(cls, segments) -> RaggedTrajectory:
        """From per-UAV segment lists ``[(t0_s, t1_s, coeffs), ...]``, as :func:`from_segments` takes them."""
        return cls(tuple(from_segments([seg]) for seg in segments))

    @property
    def n_uavs(self) -> int:
        return len(self.rows)

    @property
    def start_s(self) -> float:
        return min((float(r.times_s[0]) for r in self.rows), default=0.0)

    @property
    def end_s(self) -> float:
        return max((float(r.times_s[-1]) for r in self.rows), default=0.0)

    def select(self, uavs) -> RaggedTrajectory:
        """UAVs ``uavs`` (0-based indices) only."""
        return RaggedTrajectory(tuple(self.rows[int(i)] for i in uavs))

    def positions_at(self, t_s) -> np.ndarray:
        """(N, M, 3) every UAV's position at the instants ``t_s``."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if not self.rows:
            return np.zeros((0, len(t), 3))
        return np.concatenate([r.positions_at(t) for r in self.rows], axis=0)

    def shared(self) -> Trajectory:
        """The same motion on the union of every UAV's breakpoints (:func:`from_segments`)."""
        return from_segments([(r.times_s[:-1], r.times_s[1:], r.coeffs[0]) for r in self.rows])


def uav_rows(traj) -> tuple:
    """Per UAV a one-UAV :class:`Trajectory`: a :class:`RaggedTrajectory`'s own rows, a :class:`Trajectory`'s
    rows on its shared breakpoints (views, no copy)."""
    if isinstance(traj, RaggedTrajectory):
        return traj.rows
    return tuple(Trajectory(traj.times_s, traj.coeffs[i : i + 1]) for i in range(traj.n_uavs))


def _horner(c, tau, order: int):
    """The ``order``-th derivative of the cubics ``c`` (..., 4, 3) at local times ``tau`` (broadcast), Horner."""
    acc = np.zeros(np.broadcast_shapes(c.shape[:-2], tau.shape[:-1]) + (3,))
    for d in range(DEGREE, order - 1, -1):
        f = float(np.prod(np.arange(d - order + 1, d + 1))) if order else 1.0
        acc = acc * tau + f * c[..., d, :]
    return acc


def _end_values(coeffs, h):
    """(N, K, 3) positions at the end of every piece."""
    p = h[None, :, None]
    return coeffs[:, :, 0] + p * (coeffs[:, :, 1] + p * (coeffs[:, :, 2] + p * coeffs[:, :, 3]))


def from_timeline(times_s, positions_m) -> Trajectory:
    """The degree-1 trajectory of a piecewise-linear timeline (``times_s`` (K,), ``positions_m`` (N, K, 3))."""
    t = np.asarray(times_s, dtype=float)
    p = np.asarray(positions_m, dtype=float)
    n = p.shape[0]
    if len(t) < 2:
        c = np.zeros((n, 1, 4, 3))
        c[:, 0, 0] = p[:, 0]
        return Trajectory(np.array([t[0], t[0]]) if len(t) else np.zeros(2), c)
    c = np.zeros((n, len(t) - 1, 4, 3))
    c[:, :, 0] = p[:, :-1]
    c[:, :, 1] = np.diff(p, axis=1) / np.diff(t)[None, :, None]
    return Trajectory(t, c)


def join(pieces) -> Trajectory:
    """Join stage trajectories (each starting at t = 0) end to end."""
    times, coeffs = [], []
    t0 = 0.0
    for k, tr in enumerate(pieces):
        t = tr.times_s - tr.times_s[0] + t0
        times.append(t if k == 0 else t[1:])
        coeffs.append(tr.coeffs)
        t0 = float(t[-1])
    return Trajectory(np.concatenate(times), np.concatenate(coeffs, axis=1))


def taylor_shift(coeffs, h):
    """Coefficients of p(tau + h) from those of p(tau) (``coeffs`` (..., 4, 3), ``h`` broadcast to (...)):
    exact up to float round-off."""
    c = np.asarray(coeffs, dtype=float)
    h = np.asarray(h, dtype=float)[..., None]
    c0, c1, c2, c3 = c[..., 0, :], c[..., 1, :], c[..., 2, :], c[..., 3, :]
    return np.stack([c0 + h * (c1 + h * (c2 + h * c3)), c1 + h * (2 * c2 + 3 * h * c3), c2 + 3 * h * c3, c3], axis=-2)


def per_uav_segments(traj: Trajectory, rel_tol: float = 1e-12):
    """Per UAV ``(t0_s (M,), t1_s (M,), coeffs (M, 4, 3))``: the shared pieces with consecutive pieces that are
    one polynomial (a hover, a cruise split by another UAV's breakpoint) merged -- but never across an instant
    at which the UAV stops and moves on (braking into a slot and accelerating back out can be one parabola; the
    stop is a waypoint the exports and replays need). Zero-length pieces give no segment."""
    out = []
    h = traj.durations_s
    for i in range(traj.n_uavs):
        c = traj.coeffs[i]
        if traj.n_pieces == 0:
            out.append((np.zeros(0), np.zeros(0), np.zeros((0, 4, 3))))
            continue
        # piece k+1 continues piece k when it equals piece k shifted by h_k
        cont = np.zeros(traj.n_pieces, bool)
        if traj.n_pieces > 1:
            shifted = taylor_shift(c[:-1], h[:-1])
            scale = np.maximum(np.abs(c[1:]).max(axis=(1, 2)), 1.0)
            moving = np.abs(c[1:, 1:]).max(axis=(1, 2)) > 0
            at_rest = np.linalg.norm(c[1:, 1], axis=1) <= 1e-9 * scale  # a stop (and go back): a waypoint
            cont[1:] = (np.abs(shifted - c[1:]).max(axis=(1, 2)) <= rel_tol * scale) & ~(moving & at_rest)
        starts = np.flatnonzero(~cont)
        ends = np.append(starts[1:], traj.n_pieces)
        # zero-length pieces (a hold of 0 s between two stages) carry no motion: no segment of their own
        keep = traj.times_s[ends] > traj.times_s[starts]
        if not keep.any():
            keep[0] = True
        starts, ends = starts[keep], ends[keep]
        out.append((traj.times_s[starts].copy(), traj.times_s[ends].copy(), c[starts].copy()))
    return out


def from_segments(segments) -> Trajectory:
    """A shared-breakpoint trajectory from per-UAV segment lists ``[(t0_s, t1_s, coeffs), ...]`` (contiguous
    segments per UAV). A UAV holds its first position before its first segment and its last after its last."""
    if not segments:
        raise ValueError("no UAVs")
    times = np.unique(np.concatenate([np.concatenate([t0, t1]) for t0, t1, _ in segments]))
    n, k = len(segments), max(len(times) - 1, 1)
    coeffs = np.zeros((n, k, 4, 3))
    for i, (t0, t1, c) in enumerate(segments):
        if len(times) < 2:
            coeffs[i, 0, 0] = c[0, 0]
            continue
        left = times[:-1]
        j = np.clip(np.searchsorted(t0, left, side="right") - 1, 0, len(t0) - 1)
        inside = (left >= t0[0]) & (left < t1[-1])
        ci = taylor_shift(c[j], left - t0[j])
        first = c[0, 0]
        last = _end_values(c[-1:][None], np.array([t1[-1] - t0[-1]]))[0, 0]
        before = left < t0[0]
        after = left >= t1[-1]
        ci[~inside] = 0.0
        ci[before, 0] = first
        ci[after, 0] = last
        coeffs[i] = ci
    if len(times) < 2:
        times = np.array([times[0], times[0]])
    return Trajectory(times, coeffs)


def sample_rows(traj: Trajectory, chord_tol_m: float = 0.01, keep_times=()):
    """Per-UAV rows ``(t_s (K_i,), xyz_m (K_i, 3))`` such that straight lines between consecutive rows stay
    within ``chord_tol_m`` of the trajectory.

    Sampling rule: every breakpoint is a row; a piece in which some UAV accelerates is cut into n equal steps
    with n = ceil(h / sqrt(8 tol / A)), A the largest acceleration of any UAV in that piece (the chord of a curve
    with |p''| <= A over a step dt deviates from it by at most A dt^2 / 8). All UAVs of a piece share its steps,
    so UAVs that follow one shared time law keep their relative geometry between rows exactly; a UAV's row is
    then dropped where it adds nothing (it lies on the straight, constant-speed line through its neighbours,
    e.g. a hover or a cruise), unless its time is in ``keep_times``.
    """
    from .timeline import uav_waypoints

    h = traj.durations_s
    c = traj.coeffs
    if traj.n_pieces == 0 or traj.n_uavs == 0:
        p = traj.at_breaks() if traj.n_pieces else c[:, :1, 0]
        return [(traj.times_s[:1].copy(), p[i, :1].copy()) for i in range(traj.n_uavs)]
    a0 = np.linalg.norm(2 * c[:, :, 2], axis=2)  # |p''| at the piece's start and end (linear in tau for cubics)
    a1 = np.linalg.norm(2 * c[:, :, 2] + 6 * c[:, :, 3] * h[None, :, None], axis=2)
    amax = np.maximum(a0, a1).max(axis=0)  # (K,)
    with np.errstate(divide="ignore"):
        steps = np.where(amax > 0, np.ceil(h / np.sqrt(8 * chord_tol_m / np.where(amax > 0, amax, 1.0))), 1)
    steps = np.maximum(steps, 1).astype(np.int64)
    t = [traj.times_s[:1]]
    for k in range(traj.n_pieces):
        t.append(traj.times_s[k] + h[k] * np.arange(1, steps[k] + 1) / steps[k])
    t = np.concatenate(t)
    t[np.cumsum(np.concatenate([[0], steps]))] = traj.times_s  # breakpoints exactly
    kernel = _compiled_rows() if traj.n_uavs * len(t) >= COMPILED_ROWS_MIN_CELLS and len(t) > 2 else None
    if kernel is None:
        pos = traj.positions_at(t)
        return uav_waypoints(t, pos, keep_times=keep_times, tol_m=1e-9)
    # the same samples and rows, numba (:mod:`._rows_kernels`): uav_waypoints' prediction and rule, per UAV
    piece, tau = traj._locate(t)
    keep_t = np.asarray(keep_times, dtype=float)
    t_prev, t_mid, t_next = t[:-2], t[1:-1], t[2:]
    forced = np.isin(t_mid, keep_t) if len(keep_t) else np.zeros(len(t_mid), bool)
    span = t_next - t_prev
    frac = np.where(span > 0, t_mid - t_prev, 0.0) / np.where(span > 0, span, 1.0)
    offset, t_rows, xyz_rows = kernel(np.ascontiguousarray(c), piece, tau, frac, forced, t, 1e-9)
    bounds = offset.tolist()
    return [(t_rows[a:b], xyz_rows[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]  # views of one array each


COMPILED_ROWS_MIN_CELLS = 1 << 16
"""From this many (UAV, sample) cells :func:`sample_rows` samples and thins the rows with the numba kernel
(:mod:`._rows_kernels`, numba installed): the same rows bit for bit, the UAVs on both cores."""


def _compiled_rows():
    """:func:`._rows_kernels.sampled_rows`, or None without numba."""
    try:
        from ._rows_kernels import sampled_rows
    except ImportError:
        return None
    return sampled_rows
