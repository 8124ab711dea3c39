"""A plan's exact trajectories flown through multicopter dynamics with an SE3 controller (rotorpy's models).

Every flown UAV follows its own trajectory from ``segments.csv`` (position, velocity and acceleration of the exact
polynomials as the controller's reference) with the vehicle model and the geometric tracking controller of
rotorpy 3.0.0 (Folk et al., ``pip install rotorpy``; MIT), read here from the installed package:

* the vehicles' parameters are rotorpy's own dictionaries (``rotorpy/vehicles/*_params.py``, ``quad_params``):
  mass, inertia, rotor layout and directions, thrust and yaw-moment coefficients, motor time constant and speed
  limits, and the aerodynamics -- parasitic drag ``c_D``, rotor drag ``k_d``, induced inflow ``k_z``,
  translational lift ``k_h``, blade flapping ``k_flap``;
* the dynamics are ``rotorpy.vehicles.multirotor.Multirotor`` (``_s_dot_fn``, ``compute_body_wrench``, with
  ``aero=True`` and no ground contact, its defaults): rigid body, first-order motors ``d omega / dt =
  (omega_cmd - omega) / tau_m`` with commands clipped to the motor's range, thrust ``k_eta omega^2`` per rotor,
  drag ``-|v_b| C_D v_b`` at the centre of mass and rotor drag ``-omega diag(k_d, k_d, k_z) v_local`` per hub;
* the controller is ``rotorpy.controllers.quadrotor_control.SE3Control.update`` (Lee, Leok and McClamroch, CDC
  2010): ``F = m (-K_p e_x - K_d e_v + a_ref + g e3)`` with rotorpy's gains K_p = (6.5, 6.5, 15), K_d = (4, 4, 9),
  attitude from F and yaw 0, moments from the SO(3) error with the vehicle's ``kp_att`` / ``kd_att``, motor
  speeds through the allocation matrix; it feeds the reference acceleration forward but not the drag, so a
  vehicle with drag trails its reference in proportion to its speed;
* like ``rotorpy.simulate.simulate`` the controller runs every ``CONTROL_STEP_S`` (rotorpy's usual 100 Hz) and
  its command is held over the step, after which the quaternion is renormalised.

Why not rotorpy's own step loop: ``Multirotor.step`` integrates one vehicle with ``scipy.integrate.solve_ivp``
(RK45) per control step, about 20 evaluations of the state derivative at 1-3 ms each in pure Python: measured
here 30-50 ms per 10 ms step, days for a 300-UAV show. rotorpy's vectorised ``BatchedMultirotor`` needs torch,
torchdiffeq and roma (its ``batched`` extra). So this module evaluates the same equations for all flown UAVs at
once with numpy arrays (a transcription, by hand, of the functions named above) and integrates each held command
with classic RK4 over ``SUBSTEPS`` sub-steps, the motor lag solved exactly. ``tests/test_dynamics.py`` flies the
same reference through rotorpy's own ``Multirotor.step`` and ``SE3Control.update`` and pins the agreement.

Which UAVs are flown (:func:`fly`): a fleet of up to ``FLY_ALL_UP_TO`` UAVs is flown whole (a step costs about
as much for a few UAVs as for all of them). Larger fleets: with every UAV off its plan by at most B, a pair whose
planned distance never comes within T stays at least T - 2 B apart in flight. So only the UAVs of the pairs that
come within ``T = max(d_safe, planned minimum) + 2 B`` are flown (:func:`pairs_that_matter`, a superset); if the
flown minimum m is above T - 2 B, T is widened to m + 2 B and the new pairs flown too, so the minimum reported is
the whole fleet's and a pair that can come below the safe distance is never left out. B comes from probes: per
vehicle type, the UAVs with the most demanding references (largest horizontal and vertical speed and
acceleration: the controller's error grows with the drag, proportional to speed, and with changes of
acceleration) are flown first and B is 1.5 times the largest error they show (at least ``MIN_BOUND_M``); if a
UAV flown afterwards tracks worse than B, B is raised and the selection widened until it holds. That the probes
bound every UAV left out is a judgement about this controller, not a proof; ``fly_all=True`` flies every UAV.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError
from .files import read_plan_json, read_segments
from .trajectory import Trajectory
from .verify import SeparationResult, min_separation, min_separation_trajectory

__all__ = [
    "VEHICLES",
    "VehicleSpec",
    "parse_vehicles",
    "vehicle_params",
    "TrackingError",
    "FlightResult",
    "fly",
    "fly_folder",
    "pairs_that_matter",
    "summary_lines",
    "per_uav_csv",
    "suggested_position_error_m",
    "CONTROL_STEP_S",
    "SUBSTEPS",
    "SETTLE_S",
    "FLY_ALL_UP_TO",
    "MIN_BOUND_M",
    "GRAVITY_MPS2",
    "KP_POS",
    "KD_POS",
]

CONTROL_STEP_S = 0.01
"""Controller period (s): rotorpy's examples and ``rotorpy.environments`` run at 100 Hz."""
SUBSTEPS = 1
"""RK4 sub-steps per control step for the rigid body (the motors' first-order lag is solved exactly)."""
SETTLE_S = 2.0
"""Seconds flown after the plan's end (holding the last position), so the final settling counts too."""
FLY_ALL_UP_TO = 50
"""Fleets of at most this many UAVs are flown whole (:func:`fly`)."""
MIN_BOUND_M = 0.05
"""Smallest tracking-error bound B used to choose the pairs that matter (m)."""
MOVING_MPS = 0.1
"""Reference speed (m/s) above which an error is split into along- and across-track parts."""
GRAVITY_MPS2 = 9.81
"""rotorpy's g (``Multirotor.g``, ``SE3Control.g``)."""
KP_POS = np.array([6.5, 6.5, 15.0])
"""rotorpy's ``SE3Control.kp_pos`` (1/s^2), the same for every vehicle."""
KD_POS = np.array([4.0, 4.0, 9.0])
"""rotorpy's ``SE3Control.kd_pos`` (1/s)."""

VEHICLES = {
    "quad": ("hummingbird_params", "AscTec Hummingbird, 0.5 kg, with drag (rotorpy's default vehicle)"),
    "crazyflie": ("crazyflie_params", "Bitcraze Crazyflie 2.x, 30 g"),
    "sih": ("px4_sihsim_quadx_params", "PX4 SIH quad-X preset, 1 kg, parasitic drag only"),
}
"""Vehicle names -> (rotorpy parameter module under ``rotorpy.vehicles``, description)."""


@dataclass(frozen=True)
class VehicleSpec:
    """Which vehicle each UAV is: ``names[i]`` for UAV i + 1 (parsed from ``--dynamics``)."""

    names: tuple
    """One vehicle name (a key of :data:`VEHICLES`) per UAV."""

    @property
    def types(self) -> tuple:
        """The distinct vehicle names, in order of first use."""
        return tuple(dict.fromkeys(self.names))


def _uav_list(text: str, n_uavs: int, where: str) -> list[int]:
    """UAV numbers (1-based) from ``1-10/15/17-20``."""
    out = []
    for part in text.split("/"):
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise InputError(f"{where}: expected UAV numbers like 1-10/15, got {text!r}") from None
        if not 1 <= a <= b <= n_uavs:
            raise InputError(f"{where}: UAVs {part} are not within 1..{n_uavs} (the plan has {n_uavs} UAVs)")
        out.extend(range(a, b + 1))
    return out


def _check_name(name: str, where: str) -> str:
    if name not in VEHICLES:
        raise InputError(f"{where}: unknown vehicle {name!r}; known: {', '.join(VEHICLES)}")
    return name


def parse_vehicles(spec: str, n_uavs: int) -> VehicleSpec:
    """The vehicle of every UAV from ``--dynamics SPEC``.

    ``SPEC`` is ``NAME`` (every UAV), a comma list of ``NAME:UAVS`` entries with at most one bare ``NAME`` for
    the UAVs not listed (``quad,crazyflie:11-20``, ``quad:1-5/11-15,sih:6-10/16-20``; UAVS are numbers and
    ranges joined by ``/``), or the path of a CSV file with header ``uav,vehicle`` and one row per UAV."""
    spec = spec.strip()
    if spec.lower().endswith(".csv"):
        return _vehicles_csv(Path(spec), n_uavs)
    names: list = [None] * n_uavs
    default = None
    for entry in (e.strip() for e in spec.split(",")):
        where = f"--dynamics {spec}"
        if not entry:
            raise InputError(f"{where}: an empty entry")
        name, sep, uavs = entry.partition(":")
        _check_name(name.strip(), where)
        if not sep:
            if default is not None:
                raise InputError(
                    f"{where}: two vehicles without UAVs ({default}, {name}); say which UAVs fly "
                    f"which, e.g. {default},{name}:1-{max(1, n_uavs // 2)}"
                )
            default = name.strip()
            continue
        for u in _uav_list(uavs.strip(), n_uavs, where):
            if names[u - 1] is not None:
                raise InputError(f"{where}: UAV {u} is given two vehicles")
            names[u - 1] = name.strip()
    missing = [i + 1 for i, v in enumerate(names) if v is None]
    if missing and default is None:
        raise InputError(f"--dynamics {spec}: no vehicle for UAV {missing[0]} (add a bare NAME for the rest)")
    return VehicleSpec(tuple(v if v is not None else default for v in names))


def _vehicles_csv(path: Path, n_uavs: int) -> VehicleSpec:
    import csv

    try:
        rows = [r for r in csv.reader(path.read_text(encoding="utf-8-sig").splitlines()) if any(c.strip() for c in r)]
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read it ({exc})") from None
    if not rows or [c.strip() for c in rows[0]] != ["uav", "vehicle"]:
        raise InputError(f"{path}: expected the header uav,vehicle")
    names: list = [None] * n_uavs
    for k, row in enumerate(rows[1:]):
        where = f"{path}: line {k + 2}"
        if len(row) != 2:
            raise InputError(f"{where}: expected 2 fields, got {len(row)}")
        u = _uav_list(row[0].strip(), n_uavs, where)
        if len(u) != 1:
            raise InputError(f"{where}: one UAV number per row, got {row[0].strip()!r}")
        if names[u[0] - 1] is not None:
            raise InputError(f"{where}: UAV {u[0]} is listed twice")
        names[u[0] - 1] = _check_name(row[1].strip(), where)
    missing = [i + 1 for i, v in enumerate(names) if v is None]
    if missing:
        raise InputError(f"{path}: no row for UAV {missing[0]} (the plan has {n_uavs} UAVs)")
    return VehicleSpec(tuple(names))


def vehicle_params(name: str) -> dict:
    """rotorpy's parameter dictionary of a vehicle (a copy), imported from the installed package."""
    module, _ = VEHICLES[name]
    try:
        mod = importlib.import_module(f"rotorpy.vehicles.{module}")
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] == "rotorpy":
            raise InputError(
                "flying through vehicle dynamics needs rotorpy: pip install 'formation4d[dynamics]'"
            ) from None
        raise
    return dict(mod.quad_params)


class _Fleet:
    """Per-UAV parameter arrays of the flown UAVs (every vehicle here has four rotors)."""

    def __init__(self, names):
        ps = {n: vehicle_params(n) for n in dict.fromkeys(names)}
        P = [ps[n] for n in names]

        def col(key, default=None):
            return np.array([p.get(key, default) if default is not None else p[key] for p in P], dtype=float)

        self.n = len(P)
        self.mass = col("mass")
        self.inertia = np.array(
            [
                [[p["Ixx"], p["Ixy"], p["Ixz"]], [p["Ixy"], p["Iyy"], p["Iyz"]], [p["Ixz"], p["Iyz"], p["Izz"]]]
                for p in P
            ]
        )
        self.inv_inertia = np.linalg.inv(self.inertia)
        self.c_d = np.stack([col("c_Dx", 0.0), col("c_Dy", 0.0), col("c_Dz", 0.0)], axis=1)
        self.rotor_pos = np.array([[p["rotor_pos"][k] for k in p["rotor_pos"]] for p in P])  # (N, 4, 3)
        if self.rotor_pos.shape[1:] != (4, 3):
            raise InputError("only four-rotor vehicles are modelled")
        self.rotor_dir = np.array([p["rotor_directions"] for p in P], dtype=float)
        self.k_eta, self.k_m = col("k_eta"), col("k_m")
        self.rotor_drag = np.stack([col("k_d", 0.0), col("k_d", 0.0), col("k_z", 0.0)], axis=1)
        self.k_h, self.k_flap = col("k_h", 0.0), col("k_flap", 0.0)
        self.tau_m = col("tau_m")
        self.speed_min, self.speed_max = col("rotor_speed_min"), col("rotor_speed_max")
        self.kp_att, self.kd_att = col("kp_att", 310.0), col("kd_att", 57.0)  # SE3Control's defaults
        # control allocation, as rotorpy builds it: [1; (r x e3)_xy; k_m / k_eta * dir] per rotor
        e3 = np.array([0.0, 0.0, 1.0])
        f_to_tm = np.concatenate(
            [
                np.ones((self.n, 1, 4)),
                np.cross(self.rotor_pos, e3)[:, :, :2].transpose(0, 2, 1),
                ((self.k_m / self.k_eta)[:, None] * self.rotor_dir)[:, None, :],
            ],
            axis=1,
        )
        self.tm_to_f = np.linalg.inv(f_to_tm)
        self.hover_speed = np.sqrt(self.mass * GRAVITY_MPS2 / (4 * self.k_eta))
        self.yaw_coef = self.rotor_dir * self.k_m[:, None]
        hats = _hat(self.rotor_pos)  # (N, 4, 3, 3): hat(r_k)
        self.w_to_hub = -hats.reshape(self.n, 12, 3)  # w x r_k = -hat(r_k) w, stacked over the rotors
        self.hub_moment = hats.transpose(0, 2, 1, 3).reshape(self.n, 3, 12)  # [hat(r_1) ... hat(r_4)]
        self.any_flap = bool(np.any(self.k_flap != 0))
        # quat_dot's G^T as an index/sign table: (G^T w)_r = sum_c w_c q[G_INDEX[c, r]] G_SIGN[c, r]
        self.g_index = np.array([[3, 2, 1, 0], [2, 3, 0, 1], [1, 0, 3, 2]])
        self.g_sign = np.array([[1.0, 1.0, -1.0, -1.0], [-1.0, 1.0, 1.0, -1.0], [1.0, -1.0, 1.0, -1.0]])


def _cross(a, b):
    """a x b for (N, 3) arrays (numpy's ``cross`` is several times slower on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _mv(M, v):
    """(N, J, K) @ (N, K) -> (N, J)."""
    return np.matmul(M, v[:, :, None])[:, :, 0]


def _mtv(M, v):
    """(N, 3, 3)^T @ (N, 3) -> (N, 3)."""
    return np.matmul(v[:, None, :], M)[:, 0, :]


def _hat(r):
    """(..., 3, 3) skew matrices with hat(r) b = r x b."""
    z = np.zeros(r.shape[:-1])
    return np.stack(
        [
            np.stack([z, -r[..., 2], r[..., 1]], -1),
            np.stack([r[..., 2], z, -r[..., 0]], -1),
            np.stack([-r[..., 1], r[..., 0], z], -1),
        ],
        -2,
    )


def _quat_to_rot_table():
    """(16, 9): the rotation matrix of a quaternion [x, y, z, w] is (q q^T).flat @ table / |q|^2 (every entry is
    a quadratic form of q; dividing by |q|^2 normalises, as scipy's ``from_quat`` does)."""
    table = np.zeros((4, 4, 3, 3))
    x, y, z, w = range(4)
    for (i, j), terms in {
        (0, 0): [(x, x, 1), (y, y, -1), (z, z, -1), (w, w, 1)],
        (1, 1): [(x, x, -1), (y, y, 1), (z, z, -1), (w, w, 1)],
        (2, 2): [(x, x, -1), (y, y, -1), (z, z, 1), (w, w, 1)],
        (0, 1): [(x, y, 2), (z, w, -2)],
        (1, 0): [(x, y, 2), (z, w, 2)],
        (0, 2): [(x, z, 2), (y, w, 2)],
        (2, 0): [(x, z, 2), (y, w, -2)],
        (1, 2): [(y, z, 2), (x, w, -2)],
        (2, 1): [(y, z, 2), (x, w, 2)],
    }.items():
        for a, b, c in terms:
            table[a, b, i, j] += c
    return table.reshape(16, 9)


_Q2R = _quat_to_rot_table()


def _rot(q):
    """(N, 3, 3) rotation matrices of quaternions [i, j, k, w] (normalised, as scipy's ``from_quat``)."""
    qq = (q[:, :, None] * q[:, None, :]).reshape(len(q), 16)
    return (qq @ _Q2R / (q * q).sum(axis=1)[:, None]).reshape(len(q), 3, 3)


def _deriv(f: _Fleet, v, q, w, rotor):
    """d(v, q, w)/dt of rotorpy's ``Multirotor._s_dot_fn`` with ``aero=True``, no wind, no ground contact."""
    R = _rot(q)
    # quaternion rate, Multirotor's quat_dot: 0.5 G^T w with G = [[q3, q2, -q1, -q0], [-q2, q3, q0, -q1],
    # [q1, -q0, q3, -q2]]
    q_dot = 0.5 * np.matmul(w[:, None, :], q[:, f.g_index] * f.g_sign)[:, 0, :]
    vb = _mtv(R, v)  # body airspeed R^T v
    local = vb[:, None, :] + _mv(f.w_to_hub, w).reshape(-1, 4, 3)  # (N, 4, 3) airspeed at each hub: + w x r_k
    # rotor drag (H force) at each hub, thrust (with translational lift) along body z
    forces = (-rotor)[:, :, None] * f.rotor_drag[:, None, :] * local
    forces[:, :, 2] += f.k_eta[:, None] * rotor**2 + f.k_h[:, None] * (local[:, :, 0] ** 2 + local[:, :, 1] ** 2)
    moment = _mv(f.hub_moment, forces.reshape(-1, 12))  # sum_k r_k x F_k
    moment[:, 2] += (f.yaw_coef * rotor**2).sum(axis=1)
    if f.any_flap:  # blade flapping: -k_flap omega (v_local x e3)
        moment[:, 0] -= (f.k_flap[:, None] * rotor * local[:, :, 1]).sum(axis=1)
        moment[:, 1] += (f.k_flap[:, None] * rotor * local[:, :, 0]).sum(axis=1)
    force_b = forces.sum(axis=1) - np.sqrt((vb * vb).sum(axis=1, keepdims=True)) * f.c_d * vb  # + parasitic drag
    v_dot = _mv(R, force_b) / f.mass[:, None]
    v_dot[:, 2] -= GRAVITY_MPS2
    w_dot = _mv(f.inv_inertia, moment - _cross(w, _mv(f.inertia, w)))
    return v_dot, q_dot, w_dot


_GRAVITY = np.array([0.0, 0.0, GRAVITY_MPS2])


def _control(f: _Fleet, x, v, q, w, ref_x, ref_v, ref_a):
    """Commanded motor speeds (N, 4) of rotorpy's ``SE3Control.update`` (yaw 0, yaw rate 0), clipped to the
    motors' range as ``Multirotor.step`` does."""
    F = f.mass[:, None] * (-KP_POS * (x - ref_x) - KD_POS * (v - ref_v) + ref_a + _GRAVITY)
    R = _rot(q)
    u1 = (F * R[:, :, 2]).sum(axis=1)
    b3 = F / np.sqrt((F * F).sum(axis=1, keepdims=True))
    b2 = np.stack([np.zeros(len(F)), b3[:, 2], -b3[:, 1]], axis=1)  # b3 x (1, 0, 0)
    b2 /= np.sqrt((b2 * b2).sum(axis=1, keepdims=True))
    R_des = np.stack([_cross(b2, b3), b2, b3], axis=2)
    A = np.matmul(R_des.transpose(0, 2, 1), R)
    S = 0.5 * (A - A.transpose(0, 2, 1))
    att = np.stack([-S[:, 1, 2], S[:, 0, 2], -S[:, 0, 1]], axis=1)
    u2 = _mv(f.inertia, -f.kp_att[:, None] * att - f.kd_att[:, None] * w) + _cross(w, _mv(f.inertia, w))
    tm = np.concatenate([u1[:, None], u2], axis=1)
    thrusts = _mv(f.tm_to_f, tm) / f.k_eta[:, None]
    speeds = np.sign(thrusts) * np.sqrt(np.abs(thrusts))
    return np.clip(speeds, f.speed_min[:, None], f.speed_max[:, None])


def _step(f: _Fleet, state, cmd, dt: float, substeps: int):
    """Hold ``cmd`` for ``dt``: the motors exactly (first-order lag), the rigid body by classic RK4."""
    x, v, q, w, rotor0 = state
    gap = rotor0 - cmd
    h = dt / substeps
    for s in range(substeps):
        t0 = s * h
        r0, rm, r1 = (cmd + gap * np.exp(-(t0 + c * h) / f.tau_m)[:, None] for c in (0.0, 0.5, 1.0))
        a1, b1, c1 = _deriv(f, v, q, w, r0)
        v2, q2, w2 = v + 0.5 * h * a1, q + 0.5 * h * b1, w + 0.5 * h * c1
        a2, b2, c2 = _deriv(f, v2, q2, w2, rm)
        v3, q3, w3 = v + 0.5 * h * a2, q + 0.5 * h * b2, w + 0.5 * h * c2
        a3, b3, c3 = _deriv(f, v3, q3, w3, rm)
        v4, q4, w4 = v + h * a3, q + h * b3, w + h * c3
        a4, b4, c4 = _deriv(f, v4, q4, w4, r1)
        x = x + h / 6 * (v + 2 * v2 + 2 * v3 + v4)
        v = v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        q = q + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
        w = w + h / 6 * (c1 + 2 * c2 + 2 * c3 + c4)
    q = q / np.sqrt((q * q).sum(axis=1, keepdims=True))
    return x, v, q, w, cmd + gap * np.exp(-dt / f.tau_m)[:, None]


def _fly_uavs(traj: Trajectory, idx, names, t_s, substeps: int = SUBSTEPS):
    """(F, M, 3) flown positions of the UAVs ``idx`` (0-based) with vehicles ``names`` at the instants ``t_s``
    (a uniform grid of step :data:`CONTROL_STEP_S`); the reference is held after its end."""
    sub = Trajectory(traj.times_s, traj.coeffs[np.asarray(idx)])
    f = _Fleet(names)
    p0 = sub.positions_at(t_s[:1])[:, 0]
    state = (
        p0.copy(),
        np.zeros_like(p0),
        np.tile([0.0, 0.0, 0.0, 1.0], (f.n, 1)),
        np.zeros_like(p0),
        np.repeat(f.hover_speed[:, None], 4, axis=1),
    )
    out = np.empty((f.n, len(t_s), 3))
    dt = float(t_s[1] - t_s[0]) if len(t_s) > 1 else CONTROL_STEP_S
    chunk = 2000
    for a in range(0, len(t_s), chunk):
        tt = t_s[a : a + chunk]
        rx, rv, ra = (sub.derivative_at(tt, order) for order in (0, 1, 2))
        for m in range(len(tt)):
            out[:, a + m] = state[0]
            cmd = _control(f, state[0], state[1], state[2], state[3], rx[:, m], rv[:, m], ra[:, m])
            state = _step(f, state, cmd, dt, substeps)
    return out


@dataclass(frozen=True)
class TrackingError:
    """How far flown UAVs are from their plan (metres), over every control instant of the flight."""

    max_m: float
    """Largest distance to the planned position."""
    p95_m: float
    """95th percentile of that distance over all flown UAVs and instants."""
    along_max_m: float
    """Largest along-track part (along the planned velocity, while it is above ``MOVING_MPS``): lag or lead."""
    across_max_m: float
    """Largest across-track part (perpendicular to the planned velocity, same instants)."""
    uav: int
    """The UAV (1-based) where the largest error occurs."""
    t_s: float
    """The instant it occurs."""


def _tracking(err, vel, uavs, t_s) -> TrackingError:
    d = np.linalg.norm(err, axis=2)
    speed = np.linalg.norm(vel, axis=2)
    moving = speed > MOVING_MPS
    u = np.where(moving[..., None], vel / np.where(moving, speed, 1.0)[..., None], 0.0)
    along = np.einsum("fmi,fmi->fm", err, u)
    across = np.linalg.norm(err - along[..., None] * u, axis=2)
    i, m = np.unravel_index(int(np.argmax(d)), d.shape)
    return TrackingError(
        float(d.max()),
        float(np.percentile(d, 95)),
        float(np.abs(along[moving]).max()) if moving.any() else 0.0,
        float(across[moving].max()) if moving.any() else 0.0,
        int(uavs[i]),
        float(t_s[m]),
    )


@dataclass(frozen=True)
class FlightResult:
    """A plan flown through vehicle dynamics (:func:`fly`)."""

    vehicles: tuple
    """The vehicle name of every UAV of the plan."""
    flown: np.ndarray
    """(F,) the UAVs flown (1-based), ascending."""
    probes: np.ndarray
    """(P,) the UAVs flown first to set the bound (1-based)."""
    bound_m: float
    """B: the tracking-error bound the selection of pairs used (every flown UAV tracked within it)."""
    threshold_m: float
    """T: pairs whose planned distance came within T were flown (``inf`` with ``fly_all``)."""
    pairs_flown: int
    """How many pairs came within T (both UAVs of each were flown)."""
    t_s: np.ndarray
    """(M,) the control instants (s)."""
    flown_m: np.ndarray
    """(F, M, 3) flown positions (m)."""
    planned_m: np.ndarray
    """(F, M, 3) planned positions at the same instants (m)."""
    tracking: TrackingError
    """Over every flown UAV."""
    tracking_by_vehicle: dict
    """{vehicle name: TrackingError} over the flown UAVs of that vehicle."""
    tracking_by_uav: tuple
    """One TrackingError per flown UAV (in the order of ``flown``)."""
    planned: SeparationResult
    """The plan's exact minimum separation over all pairs."""
    flown_separation: SeparationResult
    """The minimum separation of the flown motion (between flown UAVs; piecewise linear between instants)."""
    safe_distance_m: float
    fly_all: bool
    seconds: float
    """Wall-clock time of the flight (s)."""

    @property
    def position_error_m(self) -> float:
        """The ``--position-error-m`` to plan with: :func:`suggested_position_error_m` of the largest error."""
        return suggested_position_error_m(self.tracking.max_m)

    @property
    def exact(self) -> bool:
        """Whether the flown minimum is the whole fleet's: every pair not flown stays at least
        ``max(d_safe, planned minimum)`` apart, so a flown minimum at or below that is everyone's."""
        return self.fly_all or self.flown_separation.min_distance_m <= self.threshold_m - 2 * self.bound_m + 1e-9


def summary_lines(r: FlightResult) -> list[str]:
    """What ``formation4d simulate DIR --dynamics`` prints."""
    counts = ", ".join(
        f"{name} x{n}"
        for name, n in (
            (name, int(np.sum(np.asarray(r.vehicles)[r.flown - 1] == name)))
            for name in dict.fromkeys(np.asarray(r.vehicles)[r.flown - 1].tolist())
        )
    )
    n = len(r.vehicles)
    lines = [
        (
            f"flew {len(r.flown)} of {n} UAVs through vehicle dynamics ({counts}; rotorpy's multirotor model "
            f"with drag and its SE3 controller at {1 / CONTROL_STEP_S:g} Hz) in {r.seconds:.1f} s"
        )
    ]
    if not r.fly_all:
        lines.append(
            f"  chosen: the {r.pairs_flown} pairs whose planned distance comes within {r.threshold_m:.2f} m "
            f"(max(safe distance, planned minimum) + 2 x {r.bound_m:.3f} m, the tracking-error bound from "
            f"{len(r.probes)} probe UAVs); every other pair stays at least "
            f"{r.threshold_m - 2 * r.bound_m:.3f} m apart in flight"
        )
    t = r.tracking

    def err(e: TrackingError):
        return (
            f"max {e.max_m:.3f} m, 95th percentile {e.p95_m:.3f} m; along-track up to {e.along_max_m:.3f} m, "
            f"across-track up to {e.across_max_m:.3f} m"
        )

    lines.append(f"tracking error: {err(t)} (largest: UAV {t.uav} at t = {t.t_s:.2f} s)")
    if len(r.tracking_by_vehicle) > 1:
        lines.extend(f"  {name}: {err(e)}" for name, e in r.tracking_by_vehicle.items())
    p, f = r.planned, r.flown_separation
    lines.append(
        f"planned minimum separation {p.min_distance_m:.3f} m (UAV {p.pair[0]} and UAV {p.pair[1]} at "
        f"t = {p.t_s:.2f} s)"
    )
    below = f.min_distance_m < r.safe_distance_m - 1e-6
    lines.append(
        f"flown   minimum separation {f.min_distance_m:.3f} m (UAV {f.pair[0]} and UAV {f.pair[1]} at "
        f"t = {f.t_s:.2f} s): {f.min_distance_m - p.min_distance_m:+.3f} m, "
        f"{'BELOW' if below else 'above'} the safe distance {r.safe_distance_m:g} m"
        + (
            ""
            if r.exact
            else f" (over the flown UAVs; the fleet's is between {r.threshold_m - 2 * r.bound_m:.3f} m and that)"
        )
    )
    if below:
        lines.append(
            f"WARNING: {f.violations} flown pair(s) come closer than the safe distance: plan with the "
            "position error below, more space, or one vehicle type per formation change"
        )
    lines.append(f"plan with --position-error-m {r.position_error_m:g} (the largest tracking error, rounded up)")
    return lines


def per_uav_csv(r: FlightResult) -> str:
    """``simulation/dynamics.csv``: one row per flown UAV with its vehicle and tracking error (metres)."""
    rows = ["uav,vehicle,max_error_m,p95_error_m,max_along_track_m,max_across_track_m,t_max_s"]
    for u, e in zip(r.flown, r.tracking_by_uav):
        rows.append(
            f"{u},{r.vehicles[u - 1]},{e.max_m:.4f},{e.p95_m:.4f},{e.along_max_m:.4f},{e.across_max_m:.4f},{e.t_s:.2f}"
        )
    return "\n".join(rows) + "\n"


def suggested_position_error_m(max_error_m: float) -> float:
    """The largest tracking error rounded up: to the next centimetre below 0.1 m, to the next 5 cm above."""
    e = float(max_error_m)
    step = 0.01 if e < 0.1 else 0.05
    return round(max(step, math.ceil(e / step - 1e-9) * step), 2)


def _envelope_uavs(traj: Trajectory, names, t_grid) -> list[int]:
    """Per vehicle type, the UAVs (0-based) with the largest horizontal and vertical speed and acceleration."""
    v = traj.derivative_at(t_grid, 1)
    a = traj.derivative_at(t_grid, 2)
    keys = [
        np.linalg.norm(v[..., :2], axis=2).max(axis=1),
        np.abs(v[..., 2]).max(axis=1),
        np.linalg.norm(a[..., :2], axis=2).max(axis=1),
        np.abs(a[..., 2]).max(axis=1),
    ]
    names = np.asarray(names)
    out = set()
    for name in dict.fromkeys(names.tolist()):
        members = np.flatnonzero(names == name)
        for key in keys:
            out.add(int(members[np.argmax(key[members])]))
    return sorted(out)


def pairs_that_matter(traj: Trajectory, threshold_m: float, step_s: float | None = None) -> np.ndarray:
    """(P, 2) every pair (0-based, i < j) whose planned distance comes within ``threshold_m`` at some instant
    (a superset: pairs near it may be included too).

    Positions are sampled every ``step_s`` (default: such that the fastest UAV moves 0.25 m); at an instant t
    the nearest sample is at most step/2 away, in which two UAVs with speeds <= v_max change their distance by
    at most v_max step, so querying each sample at ``threshold_m + v_max step`` misses no pair."""
    t0, t1 = float(traj.times_s[0]), float(traj.times_s[-1])
    probe = np.linspace(t0, t1, max(2, math.ceil((t1 - t0) / 0.05) + 1))
    vmax = float(np.linalg.norm(traj.derivative_at(probe, 1), axis=2).max()) * 1.05 + 1e-9
    # the speed between probe instants exceeds the sampled one by at most A * 0.025 s: add that with A bounded
    # from the coefficients
    amax = (
        float(
            np.max(
                np.linalg.norm(2 * traj.coeffs[:, :, 2], axis=2)
                + np.linalg.norm(6 * traj.coeffs[:, :, 3], axis=2) * traj.durations_s[None, :]
            )
        )
        if traj.n_pieces
        else 0.0
    )
    vmax += amax * 0.025
    step = float(step_s) if step_s else 0.25 / vmax
    t = np.linspace(t0, t1, max(2, math.ceil((t1 - t0) / step) + 1))
    step = float(t[1] - t[0])
    radius = float(threshold_m) + vmax * step
    found = set()
    for a in range(0, len(t), 500):
        pos = traj.positions_at(t[a : a + 500])
        for m in range(pos.shape[1]):
            pairs = cKDTree(pos[:, m]).query_pairs(radius, output_type="ndarray")
            found.update(map(tuple, pairs.tolist()))
    return np.array(sorted(found), dtype=np.int64).reshape(-1, 2)


def _pairs_min(flown: dict, pairs, t_s, safe: float) -> SeparationResult:
    """The exact minimum over ``pairs`` (0-based UAV numbers, all flown) of the flown motion taken as linear
    between the control instants (the chord of a path with acceleration <= A over 10 ms is off it by at most
    A * 1e-4 / 8 m: 0.05 mm at 4 m/s^2), UAVs 1-based. Per pair and interval the closest approach of the
    relative segment is closed-form."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    best = (math.inf, (0, 0), 0.0)
    per_pair = []
    chunk = max(1, 2_000_000 // max(len(t_s), 1))
    for a in range(0, len(pairs), chunk):
        pp = pairs[a : a + chunk]
        r = np.stack([flown[i] for i in pp[:, 0]]) - np.stack([flown[j] for j in pp[:, 1]])  # (P, M, 3)
        r0, dr = r[:, :-1], np.diff(r, axis=1)
        dd = (dr * dr).sum(axis=2)
        u = np.clip(-np.einsum("pmi,pmi->pm", r0, dr) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
        u[dd <= 0] = 0.0
        dist = np.linalg.norm(r0 + u[..., None] * dr, axis=2)
        if dist.shape[1] == 0:
            dist, u = np.linalg.norm(r, axis=2), np.zeros((len(pp), 1))
        k = np.argmin(dist, axis=1)
        dmin = dist[np.arange(len(pp)), k]
        tmin = t_s[k] + u[np.arange(len(pp)), k] * (t_s[1] - t_s[0] if len(t_s) > 1 else 0.0)
        per_pair.extend(zip(pp.tolist(), dmin.tolist(), tmin.tolist()))
        w = int(np.argmin(dmin))
        if dmin[w] < best[0]:
            best = (float(dmin[w]), (int(pp[w, 0]) + 1, int(pp[w, 1]) + 1), float(tmin[w]))
    bad = sorted((d, (i + 1, j + 1), t) for (i, j), d, t in per_pair if d < safe - 1e-6)
    return SeparationResult(best[0], best[1], best[2], len(bad), tuple((i, j, d, t) for d, (i, j), t in bad[:20]))


def _flown_separation(flown: dict, t_s, safe: float, pairs=None) -> SeparationResult:
    """The minimum of the flown motion over ``pairs`` (0-based), or over every pair of flown UAVs."""
    idx = np.array(sorted(flown), dtype=np.int64)
    if pairs is None:
        if len(idx) < 2:
            return SeparationResult(math.inf, (0, 0), 0.0, 0)
        if len(idx) > FLY_ALL_UP_TO:  # the verifier's broad phase beats all pairs
            sep = min_separation(t_s, np.stack([flown[i] for i in idx]), safe)
            a, b = sep.pair
            return SeparationResult(
                sep.min_distance_m,
                (int(idx[a - 1]) + 1, int(idx[b - 1]) + 1),
                sep.t_s,
                sep.violations,
                tuple((int(idx[i - 1]) + 1, int(idx[j - 1]) + 1, d, t) for i, j, d, t in sep.violating_pairs),
            )
        ii, jj = np.triu_indices(len(idx), 1)
        pairs = np.stack([idx[ii], idx[jj]], axis=1)
    return _pairs_min(flown, pairs, t_s, safe)


def fly(
    traj: Trajectory,
    vehicles: VehicleSpec,
    safe_distance_m: float,
    fly_all: bool = False,
    planned: SeparationResult | None = None,
    progress=None,
    fly_all_up_to: int | None = None,
) -> FlightResult:
    """Fly the trajectory ``traj`` through the vehicles' dynamics (module docstring): the UAVs of the pairs that
    matter, or every UAV with ``fly_all`` or when the fleet has at most ``fly_all_up_to`` UAVs (default
    :data:`FLY_ALL_UP_TO`: a step costs about as much for a few UAVs as for all of a small fleet, so probing
    first would only add a pass). ``progress(k)`` is called with the number of UAVs each pass flew."""
    import time

    start = time.perf_counter()
    fly_all_up_to = FLY_ALL_UP_TO if fly_all_up_to is None else int(fly_all_up_to)
    n = traj.n_uavs
    if len(vehicles.names) != n:
        raise InputError(f"{len(vehicles.names)} vehicles for a plan of {n} UAVs")
    for name in vehicles.types:
        vehicle_params(name)  # fails early, with the pip hint, without rotorpy
    safe = float(safe_distance_m)
    if planned is None:
        planned = min_separation_trajectory(traj, safe)
    t_end = float(traj.times_s[-1]) + SETTLE_S
    t_s = np.arange(float(traj.times_s[0]), t_end + 1e-9, CONTROL_STEP_S)
    names = np.asarray(vehicles.names)
    flown: dict[int, np.ndarray] = {}

    def fly_more(idx):
        idx = [i for i in idx if i not in flown]
        if idx:
            out = _fly_uavs(traj, idx, names[idx].tolist(), t_s)
            flown.update(zip(idx, out))
            if progress is not None:
                progress(len(idx))

    worst_error: dict[int, float] = {}

    def errors(idx):
        for i in idx:
            if i not in worst_error:
                ref = Trajectory(traj.times_s, traj.coeffs[i : i + 1]).positions_at(t_s)[0]
                worst_error[i] = float(np.linalg.norm(flown[i] - ref, axis=1).max())
        return max((worst_error[i] for i in idx), default=0.0)

    if fly_all or n <= fly_all_up_to or n < 2:
        fly_all = True
        probes = list(range(n))
        fly_more(probes)
        bound, threshold, pairs = errors(probes), math.inf, n * (n - 1) // 2
    else:
        grid = np.linspace(float(traj.times_s[0]), float(traj.times_s[-1]), 2001)
        probes = _envelope_uavs(traj, names, grid)
        fly_more(probes)
        bound = max(MIN_BOUND_M, 1.5 * errors(probes))
        threshold = max(safe, planned.min_distance_m) + 2 * bound
        while True:
            sel = pairs_that_matter(traj, threshold)
            fly_more(sorted(set(sel.ravel().tolist()) | {planned.pair[0] - 1, planned.pair[1] - 1}))
            worst = errors(sorted(flown))
            if worst > bound:  # a flown UAV tracked worse than assumed: a wider bound, a wider selection
                bound = 1.5 * worst
                threshold = max(threshold, max(safe, planned.min_distance_m) + 2 * bound)
                continue
            # pairs left out keep T - 2 B; flown UAVs that are not a pair within T too: only the pairs within T
            # can hold the minimum if it is at most T - 2 B, which is what is checked
            sep = _flown_separation(flown, t_s, safe, np.concatenate([sel, [np.array(planned.pair) - 1]]))
            if sep.min_distance_m <= threshold - 2 * bound + 1e-9:
                break
            # the flown minimum is above what the pairs left out are known to keep: widen T so that they keep it
            # (one more pass at most: the minimum can only fall as UAVs are added)
            threshold = sep.min_distance_m + 2 * bound
        pairs = len(sel)
    idx = np.array(sorted(flown), dtype=np.int64)
    pos = np.stack([flown[i] for i in idx])
    plan_sub = Trajectory(traj.times_s, traj.coeffs[idx])
    ref = plan_sub.positions_at(t_s)
    vel = plan_sub.derivative_at(t_s, 1)
    err = pos - ref
    by = {}
    for name in vehicles.types:
        mask = names[idx] == name
        if mask.any():
            by[name] = _tracking(err[mask], vel[mask], idx[mask] + 1, t_s)
    if fly_all:
        sep = _flown_separation(flown, t_s, safe)
    return FlightResult(
        tuple(vehicles.names),
        idx + 1,
        np.array(probes, dtype=np.int64) + 1,
        float(bound),
        float(threshold),
        int(pairs),
        t_s,
        pos,
        ref,
        _tracking(err, vel, idx + 1, t_s),
        by,
        tuple(_tracking(err[k : k + 1], vel[k : k + 1], idx[k : k + 1] + 1, t_s) for k in range(len(idx))),
        planned,
        sep,
        safe,
        bool(fly_all),
        time.perf_counter() - start,
    )


def fly_folder(
    plan_dir, spec: str, fly_all: bool = False, progress=None, fly_all_up_to: int | None = None
) -> FlightResult:
    """:func:`fly` on a plan folder: its ``segments.csv`` and the safe distance of its ``plan.json``; ``spec``
    as ``--dynamics`` takes it (:func:`parse_vehicles`)."""
    d = Path(plan_dir)
    if not d.is_dir():
        raise InputError(f"{d}: no such folder")
    doc = read_plan_json(d / "plan.json")
    traj = read_segments(d / "segments.csv")
    vehicles = parse_vehicles(spec, traj.n_uavs)
    return fly(
        traj,
        vehicles,
        float(doc["scenario"]["safe_distance_m"]),
        fly_all=fly_all,
        progress=progress,
        fly_all_up_to=fly_all_up_to,
    )
