"""``crazyswarm/``: the exact motion as Crazyswarm2 trajectories, a fleet file and a script that flies them.

What is written (under ``DIR/export/crazyswarm/``):

* ``uav_<k>.csv`` -- UAV k's trajectory in the polynomial CSV that Crazyswarm2 loads with
  ``crazyflie_py.uav_trajectory.Trajectory.loadcsv`` (IMRCLab/crazyswarm2, ``crazyflie_py/uav_trajectory.py``):
  header ``Duration,x^0,...,x^7,y^0,...,y^7,z^0,...,z^7,yaw^0,...,yaw^7``, one row per piece; ``loadcsv`` reads
  33 columns per row (``np.loadtxt(..., skiprows=1, usecols=range(33))``), column 0 the piece's duration in
  seconds, then the eight power-basis coefficients of x, y, z (metres) and yaw (radians), constant term first, in
  the piece's *local* time: ``x(tau) = sum_d x^d tau^d`` for ``0 <= tau <= Duration`` (``Polynomial.eval`` is
  Horner's rule on exactly that; ``Trajectory.eval`` walks the pieces, subtracting each one's duration). Yaw is 0
  (facing +x) throughout. When the flight needs several uploads (below) the files are
  ``part_<j>/uav_<k>.csv``.
* ``crazyflies.yaml`` -- Crazyswarm2's robot file (``crazyflie/config/crazyflies.yaml``, documented in its
  ``usage.rst``; read by ``crazyflie/launch/launch.py`` with ``yaml.safe_load``): ``fileversion: 2``, ``robots``
  (per Crazyflie ``enabled``, ``uri``, ``initial_position`` and ``type``), ``robot_types`` (the launch file
  looks ``type`` up there and reads ``motion_capture.tracking``, ``marker``, ``dynamics``) and ``all`` (the
  high-level commander enabled: ``firmware_params.commander.enHighLevel: 1``). ``initial_position`` is where the
  Crazyflie stands before take-off (on the floor below its first trajectory point, or at that point when the
  plan starts on the floor); the motion-capture tracker and the simulator (``backend:=sim``) start from it.
  URIs are ``radio://0/80/2M/E7E7E7E7<k in hex>``: edit them to your Crazyflies' addresses.
* ``fly.py`` -- a crazyflie_py script (modelled on crazyswarm2's ``crazyflie_examples/figure8.py`` and
  ``multi_trajectory.py``) that uploads every trajectory (``cf.uploadTrajectory(0, 0, traj)``), takes off
  (``takeoff(targetHeight, duration)``: the firmware's vertical rest-to-rest climb from where the Crazyflie
  stands, ``plan_takeoff``), moves each Crazyflie onto its first trajectory point (``goTo``), starts all
  trajectories with *one* broadcast (``allcfs.startTrajectory(0, timescale=1.0, relative=False)``: absolute
  positions, ``plan_start_trajectory`` with a zero shift), waits the plan's duration, and lands
  (``allcfs.land(targetHeight, duration)``; the planner goes idle when the landing ends and the commander then
  cuts the motors, ``plan_current_goal`` / ``crtpCommanderHighLevelGetSetpoint``).
* ``crazyswarm.json`` -- the figures: pieces and bytes per Crazyflie and upload, the largest deviation from the
  exact motion, take-off and landing heights and durations.

How the firmware flies it (bitcraze/crazyflie-firmware): a piece is ``struct poly4d { float p[4][PP_SIZE];
float duration; }`` with ``PP_DEGREE 7`` (``src/modules/interface/pptraj.h``), i.e. 33 IEEE single-precision
floats = 132 bytes uncompressed (as cflib's ``TrajectoryMemory.write_data`` packs it: ``'<ffffffff'`` for x, y,
z, yaw, then ``'<f'`` duration; the firmware's ``trajectory_formats.md``: "a single segment requires 132 bytes
... you can only store 31 segments"). The trajectory memory is ``TRAJECTORY_MEMORY_SIZE 4096`` bytes
(``crtp_commander_high_level.c``: "4k allows us to store 31 poly4d pieces"), and a write past it fails
(``crtpCommanderHighLevelWriteTrajectory``: ``offset + length <= sizeof(trajectories_memory)``), so one upload
holds :data:`MAX_PIECES` = 31 pieces. ``piecewise_eval`` (``pptraj.c``) evaluates piece after piece in local time
(``t <= duration * timescale``) and, after the last, holds the last piece's end position with zero velocity.
It evaluates in single precision, so coefficients are exact only to float32; :func:`crazyswarm_plan` checks the
motion with float32-rounded coefficients.

Our segments are cubic (:data:`formation4d.trajectory.DEGREE`) on shared breakpoints; each UAV's pieces are
re-expressed in local time (they already are), padded with zero coefficients to degree 7, consecutive pieces
that are one polynomial merged (a hover, a cruise cut by another UAV's breakpoint) and the final hold dropped
(the firmware holds the end). That is exact. If a UAV still needs more than 31 pieces:

1. **refit**: consecutive pieces are replaced by one degree-7 polynomial that keeps the exact position, velocity
   and acceleration at both ends (so the motion stays as continuous as the plan: C1 everywhere, C2 where the plan
   is) and fits the motion between them by least squares (exact L2 on Gauss-Legendre nodes); a merge is kept only
   if the deviation from the exact motion stays within :data:`TOLERANCE_M` (1 mm), found at the critical points of
   the squared deviation and on 64 samples per piece, with float32 coefficients. Greedy, longest merge first.
2. **split**: if that is still too many, the flight is cut into several uploads at instants at which *every* UAV
   is at rest (the smooth time law stops the fleet at every phase boundary). ``fly.py`` then, at each cut, holds
   every Crazyflie where it is with a ``goTo`` to its own position (the setpoint then comes from the planner's own
   buffer: an ended trajectory keeps reading its last piece from the trajectory memory, ``piecewise_eval``, which
   must not be overwritten under it), uploads the next part and starts it with the next broadcast. The fleet waits
   at rest in a formation the plan verified, so the pause only delays the show.
3. If one stretch between two such instants needs more than 31 pieces for some UAV even refitted, the export
   is refused (:class:`~formation4d.errors.InputError`, one line naming the UAV and its piece count).

Take-off and landing are the firmware's vertical moves, so they keep the safe distance only if the Crazyflies that
take off (land) are at least the safe distance apart horizontally; the export is refused otherwise. A plan that
starts (ends) on the floor (at most :data:`GROUND_Z_M` above the plan's ``ground_z_m``) flies its own climb
(descent): those Crazyflies skip the take-off and start the trajectory on the floor.

Clocks: every Crazyflie starts its trajectory when the broadcast reaches it (``start_trajectory`` sets ``t_begin``
to the time of reception). Crazyswarm2 sends each broadcast several times (``crazyflies.yaml``:
``all.broadcasts.num_repeats: 15``, ``delay_between_repeats_ms: 1``) and a Crazyflie that receives a later copy
restarts from it, so the starts spread over up to about 15 ms plus radio latency: plan with ``start_jitter_s`` at
least that. Broadcasts need Crazyswarm2's default C++ backend (``backend:=cpp``).
"""

from __future__ import annotations

import io
import json
import math
import pprint
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..files import uav_label
from ..trajectory import Trajectory, taylor_shift

__all__ = [
    "MEMORY_BYTES",
    "PIECE_BYTES",
    "MAX_PIECES",
    "POLY_DEGREE",
    "TOLERANCE_M",
    "GROUND_Z_M",
    "LAND_Z_M",
    "CSV_HEADER",
    "Pieces",
    "Upload",
    "CrazyswarmPlan",
    "crazyswarm_plan",
    "trajectory_csv_text",
    "crazyflies_yaml_text",
    "fly_script_text",
    "crazyswarm_files",
    "rest_to_rest_duration_s",
    "robot_name",
]

MEMORY_BYTES = 4096
"""crazyflie-firmware ``TRAJECTORY_MEMORY_SIZE`` (``crtp_commander_high_level.c``)."""
POLY_DEGREE = 7
"""``PP_DEGREE`` (``pptraj.h``)."""
PIECE_BYTES = 4 * (4 * (POLY_DEGREE + 1) + 1)
"""``sizeof(struct poly4d)``: 4 x 8 float coefficients and a float duration = 132 bytes."""
MAX_PIECES = MEMORY_BYTES // PIECE_BYTES
"""31 uncompressed pieces per upload."""
TOLERANCE_M = 1e-3
"""Largest deviation from the exact motion a refitted piece may have."""
FLOAT32_MARGIN_M = 1e-5
"""Kept below the tolerance for the firmware's single-precision arithmetic (Horner's rule and the piece times in
float32 move a position by micrometres; the check itself uses the float32 coefficients in double precision)."""
GROUND_Z_M = 0.05
"""A first (last) trajectory point at most this high above the floor is on the floor: no take-off (landing
descent). The floor is the plan's ``ground_z_m`` (0 unless the scenario sets it)."""
LAND_Z_M = 0.05
"""Landing height above the floor for Crazyflies that end in the air (crazyswarm2's examples land at 0.06 m: "a
few centimeters above the initial position", ``Crazyflie.land``)."""
HOVER_S = 1.0
"""Pause after take-off, after the ``goTo`` onto the first point, and before landing."""
CSV_HEADER = ("Duration",) + tuple(f"{axis}^{d}" for axis in ("x", "y", "z", "yaw") for d in range(POLY_DEGREE + 1))
_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(8)  # exact L2 of a degree-7 deviation over a piece


@dataclass(frozen=True)
class Pieces:
    """One Crazyflie's trajectory in one upload: degree-7 pieces in local time."""

    durations_s: np.ndarray
    """(P,) seconds."""
    coeffs: np.ndarray
    """(P, 8, 3) power-basis coefficients of x, y, z (metres) in each piece's local time; yaw is 0."""
    max_error_m: float
    """Largest deviation from the exact motion over the upload (float32 coefficients); 0.0 where exact."""
    refit: bool
    """True when some pieces are least-squares refits of several exact pieces."""

    @property
    def n_pieces(self) -> int:
        return len(self.durations_s)

    @property
    def bytes(self) -> int:
        return self.n_pieces * PIECE_BYTES


@dataclass(frozen=True)
class Upload:
    """One trajectory upload: the stretch of the plan ``t0_s`` to ``t1_s`` for every UAV."""

    t0_s: float
    t1_s: float
    pieces: tuple
    """One :class:`Pieces` per UAV."""


@dataclass(frozen=True)
class CrazyswarmPlan:
    uploads: tuple
    start_m: np.ndarray
    """(N, 3) every UAV's first trajectory point."""
    end_m: np.ndarray
    """(N, 3) every UAV's last."""

    @property
    def max_error_m(self) -> float:
        return max(p.max_error_m for u in self.uploads for p in u.pieces)


# -- exact pieces --------------------------------------------------------------------------------------------------


def _exact_pieces(traj: Trajectory, i: int, t0_s: float, t1_s: float, keep_final_hold: bool = False):
    """UAV ``i``'s cubic pieces ``[(h_s, coeffs (4, 3)), ...]`` on ``[t0_s, t1_s]`` (both shared breakpoints),
    consecutive pieces that are one polynomial merged, zero-length pieces skipped, the final hold dropped (unless
    ``keep_final_hold``)."""
    times = traj.times_s
    k0, k1 = int(np.searchsorted(times, t0_s - 1e-9)), int(np.searchsorted(times, t1_s - 1e-9))
    out = []
    for k in range(k0, k1):
        h = float(times[k + 1] - times[k])
        if h <= 0:
            continue
        c = traj.coeffs[i, k]
        if out:
            ph, pc = out[-1]
            shifted = taylor_shift(pc, ph)
            if np.abs(shifted - c).max() <= 1e-12 * max(float(np.abs(c).max()), 1.0):
                out[-1] = (ph + h, pc)
                continue
        out.append((h, c.copy()))
    if not out:  # a stretch of zero length: one piece holding the position
        c = np.zeros((4, 3))
        c[0] = traj.positions_at([t0_s])[i, 0]
        out.append((0.0, c))
    while not keep_final_hold and len(out) > 1 and not np.any(out[-1][1][1:]):  # the firmware holds the end itself
        out.pop()
    return out


def _pad(c):
    out = np.zeros((POLY_DEGREE + 1, 3))
    out[: len(c)] = c
    return out


def _end_state(h, c):
    """Position, velocity, acceleration (each (3,)) of cubic ``c`` at local time ``h``."""
    p = c[0] + h * (c[1] + h * (c[2] + h * c[3]))
    v = c[1] + h * (2 * c[2] + 3 * h * c[3])
    a = 2 * c[2] + 6 * h * c[3]
    return p, v, a


# -- refit ---------------------------------------------------------------------------------------------------------


def _fit(run):
    """One degree-7 polynomial (8, 3) over the pieces ``run`` keeping position, velocity and acceleration at both
    ends, least squares in between."""
    hs = np.array([h for h, _ in run])
    big_h = float(hs.sum())
    c_first = run[0][1]
    p1, v1, a1 = _end_state(*run[-1])
    a = np.zeros((POLY_DEGREE + 1, 3))
    a[:3] = c_first[:3]  # position, velocity, acceleration at the start fix the first three coefficients
    # unknowns b_k = a_k H^k (k = 3..7) in u = tau / H: three end conditions, least squares for the rest
    ks = np.arange(3, POLY_DEGREE + 1)

    def base(tau):
        return a[0] + tau * (a[1] + tau * a[2])

    cons = np.array([np.ones(len(ks)), ks, ks * (ks - 1)], float)
    rhs = np.array([p1 - base(big_h), (v1 - a[1] - 2 * a[2] * big_h) * big_h, (a1 - 2 * a[2]) * big_h**2])
    offsets = np.concatenate([[0.0], np.cumsum(hs)[:-1]])
    taus = offsets[:, None] + (_NODES[None, :] + 1) / 2 * hs[:, None]  # (M, 8)
    w = (_WEIGHTS[None, :] * hs[:, None] / 2).reshape(-1)
    target = np.concatenate([_cubic_at(c, taus[m] - offsets[m]) for m, (_, c) in enumerate(run)]) - base(
        taus.reshape(-1)[:, None]
    )
    u = taus.reshape(-1) / big_h
    basis = u[:, None] ** ks[None, :]
    sw = np.sqrt(w)[:, None]
    # null-space method: b = b_p + N z with cons @ b = rhs
    b_p = np.linalg.lstsq(cons, rhs, rcond=None)[0]
    _, _, vt = np.linalg.svd(cons)
    null = vt[3:].T  # (5, 2)
    z = np.linalg.lstsq(sw * (basis @ null), sw * (target - basis @ b_p), rcond=None)[0]
    b = b_p + null @ z
    a[3:] = b / big_h ** ks[:, None]
    return a


def _cubic_at(c, tau):
    tau = np.asarray(tau, float)[:, None]
    return c[0] + tau * (c[1] + tau * (c[2] + tau * c[3]))


def _deviation(a, run, tol_m: float = math.inf):
    """Largest |p(t) - exact(t)| over ``run`` with ``a`` rounded to float32: on 64 samples per piece, and (when
    those stay within ``tol_m``) also at the critical points of every piece's squared deviation."""
    a32 = a.astype(np.float32).astype(float)
    hs = np.array([h for h, _ in run])
    cs = np.array([c for _, c in run])  # (M, 4, 3)
    offsets = np.concatenate([[0.0], np.cumsum(hs)[:-1]])
    s = np.linspace(0.0, 1.0, 64)[None, :] * hs[:, None]  # (M, 64) local times
    worst = _worst(a32, cs, offsets, s)
    if worst > tol_m:
        return worst
    crit = []
    for m, (h, c) in enumerate(run):
        d = _shift7(a32, offsets[m]) - _pad(c)  # the deviation in the piece's own time, (8, 3)
        sq = sum(np.convolve(d[:, ax], d[:, ax]) for ax in range(3))  # |deviation|^2, degree 14
        der = sq[1:] * np.arange(1, len(sq))
        r = np.polynomial.polynomial.polyroots(der) if np.any(der) else np.zeros(0)
        r = r.real[(np.abs(r.imag) < 1e-9) & (r.real >= 0) & (r.real <= h)]
        crit.append(r)
    width = max(len(r) for r in crit)
    if width:
        grid = np.array([np.concatenate([r, np.full(width - len(r), hs[m])]) for m, r in enumerate(crit)])
        worst = max(worst, _worst(a32, cs, offsets, grid))
    return worst


_BINOM = np.array([[math.comb(k, j) for k in range(POLY_DEGREE + 1)] for j in range(POLY_DEGREE + 1)], float)


def _shift7(a, h: float):
    """Coefficients (8, 3) of p(h + s) from those of p(tau) (a Taylor shift of the degree-7 polynomials ``a``)."""
    k = np.arange(POLY_DEGREE + 1)
    return (_BINOM * float(h) ** np.clip(k[None, :] - k[:, None], 0, None)) @ a


def _worst(a32, cs, offsets, s):
    """max over pieces m and local times s[m] of |fit(offsets[m] + s) - cubic_m(s)| (Horner in the fit's time)."""
    tau = (offsets[:, None] + s).reshape(-1)
    fit = np.stack([np.polynomial.polynomial.polyval(tau, a32[:, ax]) for ax in range(3)], axis=1)
    ss = s[:, :, None]
    exact = cs[:, None, 0] + ss * (cs[:, None, 1] + ss * (cs[:, None, 2] + ss * cs[:, None, 3]))
    return float(np.linalg.norm(fit.reshape(exact.shape) - exact, axis=2).max())


def _refit(pieces, tol_m: float):
    """Greedy: from each piece, merge as many following pieces as keep the deviation within ``tol_m`` (found on the
    samples while growing the merge, then confirmed at the critical points, shrinking the merge if needed)."""
    out, worst, i = [], 0.0, 0
    while i < len(pieces):
        j = i
        limit = tol_m - FLOAT32_MARGIN_M
        while j + 1 < len(pieces) and _deviation(_fit(pieces[i : j + 2]), pieces[i : j + 2], tol_m=-1.0) <= limit:
            j += 1
        while j > i:
            a = _fit(pieces[i : j + 1])
            err = _deviation(a, pieces[i : j + 1], limit)
            if err <= limit:
                break
            j -= 1
        if j == i:
            a, err = _pad(pieces[i][1]), 0.0
        out.append((float(sum(h for h, _ in pieces[i : j + 1])), a))
        worst = max(worst, err)
        i = j + 1
    return out, worst


def _uav_pieces(traj, i, t0_s, t1_s, max_pieces, tol_m):
    exact = _exact_pieces(traj, i, t0_s, t1_s)
    if len(exact) <= max_pieces:
        rows, err, refit = [(h, _pad(c)) for h, c in exact], 0.0, False
    else:
        rows, err = _refit(exact, tol_m)
        refit = True
    return Pieces(np.array([h for h, _ in rows]), np.array([c for _, c in rows]), float(err), refit)


def _common_rest_times(traj: Trajectory, tol_mps: float = 1e-9):
    """Inner shared breakpoints at which every UAV is at rest (velocity zero from both sides)."""
    c = traj.coeffs
    h = traj.durations_s[None, :, None]
    v_right = np.linalg.norm(c[:, :, 1], axis=2).max(axis=0)
    v_left = np.linalg.norm(c[:, :, 1] + 2 * c[:, :, 2] * h + 3 * c[:, :, 3] * h**2, axis=2).max(axis=0)
    inner = np.maximum(v_left[:-1], v_right[1:]) <= tol_mps
    return traj.times_s[1:-1][inner]


def crazyswarm_plan(traj: Trajectory, max_pieces: int | None = None, tol_m: float = TOLERANCE_M) -> CrazyswarmPlan:
    """Every UAV's trajectory as Crazyflie uploads of at most ``max_pieces`` (default :data:`MAX_PIECES`) pieces
    each (module docstring: exact, refit, split, or InputError)."""
    max_pieces = MAX_PIECES if max_pieces is None else int(max_pieces)
    if traj.n_uavs == 0 or traj.n_pieces == 0:
        raise InputError("--format crazyswarm: the plan has no motion (segments.csv is empty)")
    t_start, t_end = float(traj.times_s[0]), float(traj.times_s[-1])
    pos = traj.positions_at([t_start, t_end])
    whole = [_uav_pieces(traj, i, t_start, t_end, max_pieces, tol_m) for i in range(traj.n_uavs)]
    if max(p.n_pieces for p in whole) <= max_pieces:
        return CrazyswarmPlan((Upload(t_start, t_end, tuple(whole)),), pos[:, 0].copy(), pos[:, 1].copy())
    # split: chunks between the instants at which every UAV is at rest, each converted (and refitted) once
    cuts = [t_start] + [float(t) for t in _common_rest_times(traj)] + [t_end]
    n, m = traj.n_uavs, len(cuts) - 1
    exact = [
        [
            [(h, _pad(c)) for h, c in _exact_pieces(traj, i, cuts[c0], cuts[c0 + 1], keep_final_hold=True)]
            for i in range(n)
        ]
        for c0 in range(m)
    ]
    refits = {}

    def refit(c0, i):
        if (c0, i) not in refits:
            refits[c0, i] = _refit(_exact_pieces(traj, i, cuts[c0], cuts[c0 + 1], keep_final_hold=True), tol_m)
        return refits[c0, i]

    def pieces(i, c0, c1):
        rows = _joined([exact[c][i] for c in range(c0, c1)])
        if len(rows) <= max_pieces:
            return Pieces(np.array([h for h, _ in rows]), np.array([c for _, c in rows]), 0.0, False)
        fits = [refit(c, i) for c in range(c0, c1)]
        rows = _joined([f[0] for f in fits])
        return Pieces(
            np.array([h for h, _ in rows]), np.array([c for _, c in rows]), float(max(f[1] for f in fits)), True
        )

    uploads, c0 = [], 0
    while c0 < m:
        best = None
        for c1 in range(c0 + 1, m + 1):
            ps = [pieces(i, c0, c1) for i in range(n)]
            worst = max(range(n), key=lambda i: ps[i].n_pieces)
            if ps[worst].n_pieces > max_pieces:
                if best is None:
                    raise InputError(
                        f"--format crazyswarm: UAV {worst + 1} needs {ps[worst].n_pieces} trajectory pieces from t = "
                        f"{cuts[c0]:.3f} s to t = {cuts[c1]:.3f} s (refitted within {tol_m * 1000:g} mm) with no "
                        f"instant between at which every UAV is at rest to split the upload at; a Crazyflie holds "
                        f"{max_pieces} pieces ({MEMORY_BYTES} bytes of trajectory memory, {PIECE_BYTES} bytes a "
                        "piece): "
                        "plan fewer or simpler formation changes (e.g. without --jerk) or fly it another way"
                    )
                break
            best = (c1, ps)
        uploads.append(Upload(cuts[c0], cuts[best[0]], tuple(best[1])))
        c0 = best[0]
    return CrazyswarmPlan(tuple(uploads), pos[:, 0].copy(), pos[:, 1].copy())


def _joined(chunks):
    """Degree-7 rows of consecutive chunks as one list: equal holds across a cut merged, the final hold dropped."""
    rows = []
    for chunk in chunks:
        for h, c in chunk:
            if rows and not np.any(c[1:]) and not np.any(rows[-1][1][1:]) and np.array_equal(c[0], rows[-1][1][0]):
                rows[-1] = (rows[-1][0] + h, rows[-1][1])
            else:
                rows.append((h, c))
    while len(rows) > 1 and not np.any(rows[-1][1][1:]):
        rows.pop()
    return rows


# -- files ---------------------------------------------------------------------------------------------------------


def trajectory_csv_text(pieces: Pieces) -> str:
    """The Crazyswarm2 polynomial CSV of one Crazyflie's upload (numbers in full: shortest round-trip form)."""
    buf = io.StringIO()
    buf.write(",".join(CSV_HEADER) + "\n")
    zeros = ",".join(["0"] * (POLY_DEGREE + 1))
    for h, c in zip(pieces.durations_s, pieces.coeffs):
        axes = [",".join(repr(float(v)) for v in c[:, ax]) for ax in range(3)]
        buf.write(f"{float(h)!r},{axes[0]},{axes[1]},{axes[2]},{zeros}\n")
    return buf.getvalue()


def robot_name(k: int) -> str:
    """Crazyswarm2 robot name of UAV ``k`` (1-based)."""
    return f"cf{k}"


def crazyflies_yaml_text(initial_m) -> str:
    """``crazyflies.yaml`` for Crazyflies at ``initial_m`` (N, 3) (module docstring)."""
    lines = [
        "# formation4d: one Crazyflie per UAV of the plan (UAV k = cfk). Edit each uri to your Crazyflie's",
        "# radio address; initial_position is where it stands before take-off (metres, motion-capture frame).",
        "fileversion: 2",
        "robots:",
    ]
    for k, p in enumerate(np.asarray(initial_m, float), start=1):
        lines += [
            f"  {robot_name(k)}:",
            "    enabled: true",
            f"    uri: radio://0/80/2M/E7E7E7E7{k:02X}",
            f"    initial_position: [{_num(p[0])}, {_num(p[1])}, {_num(p[2])}]",
            "    type: cf21",
        ]
    lines += [
        "robot_types:",
        "  cf21:",
        "    motion_capture:",
        '      tracking: "librigidbodytracker"',
        "      marker: default_single_marker",
        "      dynamics: default",
        "    big_quad: false",
        "    battery:",
        "      voltage_warning: 3.8  # V",
        "      voltage_critical: 3.7  # V",
        "all:",
        "  firmware_logging:",
        "    enabled: true",
        "    default_topics:",
        "      pose:",
        "        frequency: 10  # Hz",
        "  firmware_params:",
        "    commander:",
        "      enHighLevel: 1",
        "    stabilizer:",
        "      estimator: 2  # kalman",
        "      controller: 2  # mellinger",
        "    locSrv:",
        "      extPosStdDev: 1e-3",
        "      extQuatStdDev: 0.5e-1",
        "  broadcasts:",
        "    num_repeats: 15",
        "    delay_between_repeats_ms: 1",
    ]
    return "\n".join(lines) + "\n"


def _num(v: float) -> str:
    s = repr(round(float(v), 6))
    return "0.0" if s == "-0.0" else s


def rest_to_rest_duration_s(distance_m: float, speed_mps: float, accel_mps2: float, floor_s: float = 1.0) -> float:
    """Duration of the firmware's rest-to-rest move over ``distance_m`` (``piecewise_plan_7th_order_no_jerk`` with
    zero velocity and acceleration at both ends: the degree-7 smoothstep, peak speed 35/16 d/T at mid-move and peak
    acceleration about 7.51 d/T^2) that keeps ``speed_mps`` and ``accel_mps2``, rounded up to 0.1 s."""
    d = abs(float(distance_m))
    t = max(floor_s, 35.0 / 16.0 * d / speed_mps, math.sqrt(_SMOOTHSTEP_PEAK_ACC * d / accel_mps2))
    return math.ceil(t * 10 - 1e-9) / 10


def _smoothstep_peak_acc() -> float:
    """max |s''| of s(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7 on [0, 1], at the roots of s'''."""
    s = np.polynomial.Polynomial([0, 0, 0, 0, 35, -84, 70, -20])
    crit = s.deriv(3).roots()
    crit = crit.real[(np.abs(crit.imag) < 1e-12) & (crit.real >= 0) & (crit.real <= 1)]
    return float(np.abs(s.deriv(2)(crit)).max())


_SMOOTHSTEP_PEAK_ACC = _smoothstep_peak_acc()


def _vertical_check(xy, mask, safe_m: float, what: str):
    """The Crazyflies in ``mask`` move vertically at the same time: refuse if two are closer horizontally than the
    safe distance."""
    idx = np.flatnonzero(mask)
    if len(idx) < 2 or safe_m <= 0:
        return
    d = np.linalg.norm(xy[idx, None, :] - xy[None, idx, :], axis=2)
    d[np.arange(len(idx)), np.arange(len(idx))] = np.inf
    a, b = np.unravel_index(np.argmin(d), d.shape)
    if d[a, b] < safe_m - 1e-9:
        raise InputError(
            f"--format crazyswarm: UAV {idx[a] + 1} and UAV {idx[b] + 1} are {d[a, b]:.3f} m apart "
            f"horizontally at the {what}, and the Crazyflie's {what} is vertical (safe distance "
            f"{safe_m:g} m): start (end) the plan with the UAVs at least that far apart horizontally, "
            "or on the floor"
        )


def fly_script_text(plan: CrazyswarmPlan, files, name: str, takeoff, land, goto_s: float) -> str:
    """``fly.py``: upload, take off, one broadcast start per upload, land (module docstring)."""
    n = len(plan.start_m)
    parts = [{"files": fs, "duration_s": round(float(u.t1_s - u.t0_s), 6)} for u, fs in zip(plan.uploads, files)]
    parts_text = pprint.pformat(parts, width=110, compact=True)
    ends = [
        [[round(float(v), 6) + 0.0 for v in p] for p in np.array([_part_end(u, i) for i in range(n)])]
        for u in plan.uploads
    ]
    start = [[round(float(v), 6) + 0.0 for v in p] for p in plan.start_m]
    return _SCRIPT.format(
        name=name,
        n=n,
        robots=_fmt([robot_name(k) for k in range(1, n + 1)]),
        parts=parts_text,
        ends=_fmt(ends),
        start=_fmt(start),
        takeoff_z=_fmt(takeoff[0]),
        takeoff_s=takeoff[1],
        land_z=_fmt(land[0]),
        land_s=land[1],
        goto_s=goto_s,
        hover_s=HOVER_S,
    )


def _fmt(value) -> str:
    return pprint.pformat(value, width=110, compact=True)


def _part_end(upload: Upload, i: int):
    p = upload.pieces[i]
    h, c = p.durations_s[-1], p.coeffs[-1]
    return np.array([np.polynomial.polynomial.polyval(h, c[:, ax]) for ax in range(3)])


_SCRIPT = '''#!/usr/bin/env python3
"""formation4d plan "{name}" for Crazyswarm2: {n} Crazyflies.

Generated by `formation4d export --format crazyswarm` (or `plan --export crazyswarm`).

Run the Crazyswarm2 server with the fleet file next to this script, then this script (see docs/crazyswarm.md):

    ros2 launch crazyflie launch.py crazyflies_yaml_file:=$PWD/crazyflies.yaml            # add backend:=sim to try
    python3 fly.py                               # in simulation: python3 fly.py --ros-args -p use_sim_time:=True

It uploads every trajectory, takes off, moves each Crazyflie onto its first trajectory point, starts all
trajectories with one broadcast, and lands when the plan is over. With several uploads (PARTS) the fleet holds still
at each cut (every UAV is at rest there) while the next part is uploaded.
"""

from pathlib import Path

from crazyflie_py import Crazyswarm
from crazyflie_py.uav_trajectory import Trajectory

HERE = Path(__file__).resolve().parent
ROBOTS = {robots}
# one upload per part: each robot's trajectory file and the part's duration, seconds
PARTS = {parts}
# first trajectory point of each robot, metres
START = {start}
# where each robot rests at the end of each part
PART_ENDS = {ends}
# take-off height per robot (None: it starts on the floor and its trajectory climbs)
TAKEOFF_Z = {takeoff_z}
TAKEOFF_S = {takeoff_s}
# landing height per robot (None: its trajectory ends on the floor)
LAND_Z = {land_z}
LAND_S = {land_s}
GOTO_S = {goto_s}
HOVER_S = {hover_s}


def upload(cfs, part):
    for cf, name in zip(cfs, PARTS[part]["files"]):
        traj = Trajectory()
        traj.loadcsv(HERE / name)
        cf.uploadTrajectory(0, 0, traj)


def each_or_all(allcfs, cfs, values, command, duration):
    """One broadcast when every robot gets the same height, else one command per robot (None: skip)."""
    if all(v is not None for v in values) and len(set(values)) == 1:
        getattr(allcfs, command)(targetHeight=values[0], duration=duration)
        return
    for cf, v in zip(cfs, values):
        if v is not None:
            getattr(cf, command)(targetHeight=v, duration=duration)


def main():
    swarm = Crazyswarm()
    time_helper = swarm.timeHelper
    allcfs = swarm.allcfs
    cfs = [allcfs.crazyfliesByName[name] for name in ROBOTS]
    upload(cfs, 0)
    if any(z is not None for z in TAKEOFF_Z):
        each_or_all(allcfs, cfs, TAKEOFF_Z, "takeoff", TAKEOFF_S)
        time_helper.sleep(TAKEOFF_S + HOVER_S)
        for cf, z, p in zip(cfs, TAKEOFF_Z, START):
            if z is not None:
                cf.goTo(p, 0.0, GOTO_S)  # onto the first trajectory point, wherever the take-off ended
        time_helper.sleep(GOTO_S + HOVER_S)
    for j, part in enumerate(PARTS):
        if j:
            time_helper.sleep(HOVER_S)  # every robot has come to rest at the end of the previous part
            for cf, p in zip(cfs, PART_ENDS[j - 1]):
                cf.goTo(p, 0.0, GOTO_S)  # hold here from the planner's buffer: the trajectory memory is rewritten
            upload(cfs, j)
            time_helper.sleep(GOTO_S + HOVER_S)
        allcfs.startTrajectory(0, timescale=1.0, relative=False)
        time_helper.sleep(part["duration_s"])
    time_helper.sleep(HOVER_S)
    each_or_all(allcfs, cfs, [z if z is not None else p[2] for z, p in zip(LAND_Z, PART_ENDS[-1])], "land", LAND_S)
    time_helper.sleep(LAND_S + HOVER_S)


if __name__ == "__main__":
    main()
'''


def crazyswarm_files(traj: Trajectory, scenario: dict, name: str = "") -> dict:
    """``{path relative to the plan folder: text}`` of the Crazyswarm export of ``traj`` (module docstring);
    ``scenario`` is plan.json's echo (safe distance, climb speed and acceleration for take-off and landing)."""
    plan = crazyswarm_plan(traj)
    n = traj.n_uavs
    safe = float(scenario.get("safe_distance_m") or 0.0)
    climb = float(scenario.get("climb_speed_mps") or 0.5)
    climb_acc = scenario.get("climb_accel_mps2")
    climb_acc = float(climb_acc) if climb_acc not in (None, "inf") and math.isfinite(float(climb_acc)) else 1.0
    start, end = plan.start_m, plan.end_m
    floor = float(scenario.get("ground_z_m") or 0.0)
    flies_up = start[:, 2] > floor + GROUND_Z_M
    lands = end[:, 2] > floor + GROUND_Z_M
    _vertical_check(start[:, :2], flies_up, safe, "take-off")
    _vertical_check(end[:, :2], lands, safe, "landing")
    takeoff_s = rest_to_rest_duration_s(
        float(start[flies_up, 2].max() - floor) if flies_up.any() else 0.0, climb, climb_acc, floor_s=2.0
    )
    land_s = rest_to_rest_duration_s(
        float((end[lands, 2] - floor - LAND_Z_M).max()) if lands.any() else 0.0, climb, climb_acc, floor_s=2.0
    )
    initial = start.copy()
    initial[flies_up, 2] = floor
    out, files = {}, []
    multi = len(plan.uploads) > 1
    for j, up in enumerate(plan.uploads, start=1):
        names = []
        for i, p in enumerate(up.pieces):
            rel = (f"part_{j}/" if multi else "") + f"uav_{uav_label(i + 1, n)}.csv"
            out[f"export/crazyswarm/{rel}"] = trajectory_csv_text(p)
            names.append(rel)
        files.append(names)
    takeoff = ([round(float(z), 6) if f else None for z, f in zip(start[:, 2], flies_up)], takeoff_s)
    land = ([round(floor + LAND_Z_M, 6) if f else None for f in lands], land_s)
    out["export/crazyswarm/crazyflies.yaml"] = crazyflies_yaml_text(initial)
    out["export/crazyswarm/fly.py"] = fly_script_text(plan, files, name, takeoff, land, goto_s=2.0)
    out["export/crazyswarm/crazyswarm.json"] = (
        json.dumps(
            {
                "robots": [robot_name(k) for k in range(1, n + 1)],
                "memory_bytes": MEMORY_BYTES,
                "piece_bytes": PIECE_BYTES,
                "max_pieces": MAX_PIECES,
                "tolerance_m": TOLERANCE_M,
                "max_error_m": plan.max_error_m,
                "uploads": [
                    {
                        "t0_s": u.t0_s,
                        "t1_s": u.t1_s,
                        "files": fs,
                        "pieces": [p.n_pieces for p in u.pieces],
                        "bytes": [p.bytes for p in u.pieces],
                        "refit": [p.refit for p in u.pieces],
                        "max_error_m": [p.max_error_m for p in u.pieces],
                    }
                    for u, fs in zip(plan.uploads, files)
                ],
                "takeoff": {"height_m": takeoff[0], "duration_s": takeoff_s},
                "land": {"height_m": land[0], "duration_s": land_s},
                "initial_position_m": initial.round(6).tolist(),
                "note": "trajectory time 0 = the plan's first instant; every trajectory starts at one broadcast "
                "(startTrajectory, relative=False: absolute positions in the motion-capture frame, metres)",
            },
            indent=1,
        )
        + "\n"
    )
    return out
