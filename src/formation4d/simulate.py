"""Replay exported missions through the autopilot model (:mod:`formation4d.autopilot`), Monte Carlo.

Missions with UTC gates (ArduPilot ``--start-time``) are started before the start time, up to J s apart and the
last 1 s early; every gate reached after its time is counted (ArduPilot would wait for it until the next day).

Reads only the export files of a plan folder -- ``export/wpl/*.waypoints`` (or ``export/qgc/*.plan``) and
``export/missions.json`` (firmware, parameters, start time, formation instants) -- plus ``plan.json`` for the
safe distance and which slot each UAV takes (to time the formations). Per run every UAV starts its mission at
its own offset, uniform in [0, ``start_jitter_s``] (missions started by radio), and, with ``position_error_m``
E > 0, flies with a slowly varying position error of at most E: e(t) = E sum_k c_k sin(2 pi t / P_k + phi_k)
u_k with three random unit directions u_k, weights c_k summing to 1 and periods P_k between 20 and 120 s.

Separation: without position error the replayed motion is piecewise polynomial and its minimum is exact
(:func:`formation4d.verify.min_separation_trajectory`); with it, the minimum over instants every
``SAMPLE_STEP_S``. Lateness at formation k: when the last UAV reaches its slot, minus the instant the missions
plan it (the plan's instant, moved by any whole-second rounding of earlier ArduPilot gates).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .autopilot import FIRMWARES, FirmwareParams, MissionLeg, firmware_params, flown_trajectory, fly
from .errors import InputError
from .files import read_plan_json
from .verify import min_separation_trajectory

__all__ = ["RunResult", "Simulation", "read_missions", "simulate", "SAMPLE_STEP_S"]

SAMPLE_STEP_S = 0.05
"""Sampling step of the separation with position errors, and of the separation-over-time curve."""

_PX4_NAMES = {"MPC_XY_CRUISE": "cruise_mps", "MPC_XY_VEL_MAX": "max_xy_mps", "MPC_Z_V_AUTO_UP": "up_mps",
              "MPC_Z_V_AUTO_DN": "down_mps", "MPC_ACC_HOR": "accel_xy_mps2", "MPC_ACC_UP_MAX": "accel_up_mps2",
              "MPC_ACC_DOWN_MAX": "accel_down_mps2", "MPC_JERK_AUTO": "jerk_mps3", "NAV_ACC_RAD": "acceptance_m",
              "NAV_MC_ALT_RAD": "alt_acceptance_m"}
_AP_NAMES = {"WPNAV_SPEED": ("cruise_mps", 0.01), "WPNAV_SPEED_UP": ("up_mps", 0.01),
             "WPNAV_SPEED_DN": ("down_mps", 0.01), "WPNAV_ACCEL": ("accel_xy_mps2", 0.01),
             "WPNAV_ACCEL_Z": ("accel_up_mps2", 0.01), "WPNAV_JERK": ("jerk_mps3", 1.0),
             "WPNAV_RADIUS": ("acceptance_m", 0.01)}


def _params(firmware: str, values: dict) -> FirmwareParams:
    """The model's limits: the firmware's defaults with the exported parameter values applied."""
    base = firmware_params(firmware).__dict__.copy()
    for name, v in values.items():
        if firmware == "px4" and name in _PX4_NAMES:
            base[_PX4_NAMES[name]] = float(v)
        elif firmware == "ardupilot" and name in _AP_NAMES:
            field, scale = _AP_NAMES[name]
            base[field] = float(v) * scale
            if name == "WPNAV_ACCEL_Z":
                base["accel_down_mps2"] = float(v) * scale
    return FirmwareParams(**base)


def _parse_wpl(path: Path):
    lines = path.read_text(encoding="utf-8").splitlines()
    if not lines or not lines[0].startswith("QGC WPL"):
        raise InputError(f"{path}: not a QGC WPL waypoint file")
    rows = []
    for k, ln in enumerate(lines[1:]):
        f = ln.split("\t")
        if len(f) != 12:
            raise InputError(f"{path}: line {k + 2}: expected 12 tab-separated fields, got {len(f)}")
        try:
            rows.append((int(f[3]), int(f[2]), [float(x) for x in f[4:11]]))
        except ValueError:
            raise InputError(f"{path}: line {k + 2}: not a number") from None
    return rows[0][2], rows[1:]  # home params (x = lat, y = lon, z = alt AMSL), items


def _parse_plan(path: Path):
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        m = doc["mission"]
        home = m["plannedHomePosition"]
        items = [(int(it["command"]), int(it["frame"]), [0.0 if v is None else float(v) for v in it["params"]])
                 for it in m["items"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a QGroundControl .plan ({exc})") from None
    return [0, 0, 0, 0, float(home[0]), float(home[1]), float(home[2])], items


def _legs(items, fw: FirmwareParams, to_enu, start_utc_s, path):
    """(start position, [MissionLeg]) of one mission, read the way the firmware reads it."""
    from .export.mission import MAV

    cruise, up, down = fw.cruise_mps, fw.up_mps, fw.down_mps
    start, legs = None, []
    heading = None  # the last finite heading commanded (PX4), degrees
    pending = None  # the last waypoint: (target, acceptance, hold), completed by the delays that follow it

    def close():
        nonlocal pending
        if pending is not None:
            legs.append(MissionLeg(*pending))
            pending = None

    for cmd, frame, prm in items:
        if cmd == MAV.CMD_NAV_TAKEOFF:
            continue
        if cmd == MAV.CMD_DO_CHANGE_SPEED and prm[1] > 0:
            if fw.firmware == "px4":  # any speed type sets the horizontal cruise speed
                cruise = min(prm[1], fw.max_xy_mps)
            elif int(prm[0]) in (0, 1):
                cruise = prm[1]
            elif int(prm[0]) == 2:
                up = prm[1]
            elif int(prm[0]) == 3:
                down = prm[1]
        elif cmd == MAV.CMD_NAV_WAYPOINT:
            close()
            target = tuple(to_enu(prm[4], prm[5], prm[6]))
            hold = max(prm[0], 0.0) if fw.firmware == "px4" else float(int(max(prm[0], 0.0)))  # AP: uint16 s
            acc = (prm[1] if prm[1] > 0 else fw.acceptance_m) if fw.firmware == "px4" else 0.0
            if start is None:
                start = np.asarray(target)
            # PX4 follows a finite param4 (the heading); a new one may make the waypoint wait for it
            yaw = prm[3] if fw.firmware == "px4" and math.isfinite(prm[3]) else None
            turns = yaw is not None and yaw != heading
            heading = yaw if yaw is not None else heading
            pending = [target, cruise, up, down, acc, hold, None, turns]
        elif cmd == MAV.CMD_NAV_DELAY and pending is not None:
            if fw.firmware == "px4":
                pending[5] += max(prm[0], 0.0)
            elif prm[0] > 0:
                pending[5] += math.floor(prm[0] * 1000.0) / 1000.0  # ms resolution
            elif any(v >= 0 for v in prm[1:4]):
                if start_utc_s is None:
                    raise InputError(f"{path}: a NAV_DELAY waits for a UTC time but missions.json has no start time")
                h, m, s = (max(int(v), 0) for v in prm[1:4])
                gate = (h * 3600 + m * 60 + s - start_utc_s) % 86400.0
                pending[6] = gate if pending[6] is None else max(pending[6], gate)
    close()
    if start is None:
        raise InputError(f"{path}: no NAV_WAYPOINT")
    # the first waypoint is where mission time 0 finds the UAV: its wait becomes a zero-length first leg
    return start, legs


def read_missions(plan_dir, firmware: str):
    """Per UAV ``(start_m, legs)`` from the exported missions, the model's :class:`FirmwareParams` and
    missions.json."""
    plan_dir = Path(plan_dir)
    exp = plan_dir / "export"
    meta_path = exp / "missions.json"
    if not meta_path.exists():
        raise InputError(f"{plan_dir}: no export/missions.json: export the plan first (formation4d export {plan_dir} "
                         f"--firmware {firmware} --format plan,wpl)")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{meta_path}: cannot read ({exc})") from None
    if meta.get("firmware") != firmware:
        raise InputError(f"{meta_path}: the missions were exported for {meta.get('firmware')!r}, not {firmware!r} "
                         f"(re-export with --firmware {firmware})")
    files = sorted((exp / "wpl").glob("uav_*.waypoints")) or sorted((exp / "qgc").glob("uav_*.plan"))
    if not files:
        raise InputError(f"{exp}: no uav_*.waypoints or uav_*.plan missions")
    import pymap3d

    fw = _params(firmware, meta.get("params", {}))
    parsed = [(_parse_wpl(f) if f.suffix == ".waypoints" else _parse_plan(f)) for f in files]
    origin = meta.get("origin")  # the plan's local frame; else UAV 1's home (heights are above each home)
    lat0, lon0, alt0 = origin if origin else (parsed[0][0][4], parsed[0][0][5], parsed[0][0][6])

    def to_enu(lat, lon, rel_alt):
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt0 + rel_alt, lat0, lon0, alt0)
        return float(e), float(n), float(u)

    missions = [_legs(items, fw, to_enu, meta.get("start_time_utc_s"), f) for f, (_, items) in zip(files, parsed)]
    return missions, fw, meta


@dataclass(frozen=True)
class RunResult:
    run: int
    min_separation_m: float
    uav_a: int
    uav_b: int
    t_s: float
    max_lateness_s: float
    lateness_s: tuple
    """Lateness at every formation after the start."""


@dataclass(frozen=True)
class Simulation:
    firmware: str
    safe_distance_m: float
    runs: tuple
    median_run: int
    worst_run: int
    curves: dict
    """{run: (t_s, min distance over time)} for the median and the worst run."""
    missed_gates: int = 0
    """How many times, over all runs, a UAV reached an ArduPilot UTC gate after its time (it would wait a day)."""

    @property
    def below_safe_share(self) -> float:
        return float(np.mean([r.min_separation_m < self.safe_distance_m - 1e-6 for r in self.runs]))


def _position_error(rng, n, E):
    if E <= 0:
        return None
    periods = rng.uniform(20.0, 120.0, (n, 3))
    phases = rng.uniform(0, 2 * np.pi, (n, 3))
    u = rng.normal(size=(n, 3, 3))
    u /= np.linalg.norm(u, axis=2, keepdims=True)
    c = rng.dirichlet(np.ones(3), size=n)

    def at(t):  # (N, M, 3)
        s = np.sin(2 * np.pi * t[None, None, :] / periods[:, :, None] + phases[:, :, None])  # (N, 3, M)
        return E * np.einsum("nk,nkm,nkd->nmd", c, s, u)

    return at


def _curve(traj, err, t_end):
    t = np.arange(0.0, t_end + SAMPLE_STEP_S, SAMPLE_STEP_S)
    out = np.empty(len(t))
    for a in range(0, len(t), 256):
        tt = t[a:a + 256]
        p = traj.positions_at(tt)
        if err is not None:
            p = p + err(tt)
        for m in range(len(tt)):
            d, _ = cKDTree(p[:, m]).query(p[:, m], k=2)
            out[a + m] = d[:, 1].min()
    return t, out


def _lateness(missions, flown, slots, assign, planned_arrival):
    """Per formation after the start: when the last UAV reaches its slot, minus the planned instant."""
    n = len(missions)
    where = [-1] * n  # per UAV: the leg that reached the previous formation
    late = []
    for k in range(1, min(len(slots), len(assign), len(planned_arrival))):
        reach = []
        for i in range(n):
            if assign[k][i] < 0:  # a spare: not part of this formation
                continue
            slot = slots[k][assign[k][i]]
            legs = missions[i][1]
            q = next((q for q in range(where[i] + 1, len(legs))
                      if np.linalg.norm(np.asarray(legs[q].target_m) - slot) < 0.01), None)
            if where[i] >= 0 and np.linalg.norm(np.asarray(legs[where[i]].target_m) - slot) < 0.01:
                reach.append(flown[i].arrive_s[where[i]])  # it stays put: already there
                continue
            if q is None:
                reach.append(math.inf)
                continue
            where[i] = q
            reach.append(flown[i].arrive_s[q])
        late.append(float(max(reach) - planned_arrival[k]))
    return late


def simulate(plan_dir, firmware: str = "px4", runs: int = 20, start_jitter_s: float = 0.5,
             position_error_m: float = 0.0, seed: int = 0, progress=None) -> Simulation:
    """Monte Carlo replay of the exported missions of ``plan_dir`` (module docstring)."""
    if firmware not in FIRMWARES:
        raise InputError(f"--firmware: expected one of {', '.join(FIRMWARES)}, got {firmware!r}")
    missions, fw, meta = read_missions(plan_dir, firmware)
    plan = read_plan_json(Path(plan_dir) / "plan.json")
    safe = float(plan["scenario"]["safe_distance_m"])
    n = len(missions)
    # the formations: each UAV's slot per formation, and the instants the missions plan them
    slots = [np.asarray(f["slots"], dtype=float) for f in plan["scenario"]["formations"]]
    assign = [np.arange(n)] + [np.array([-1 if j is None else j - 1 for j in s["assignment"]["uav_to_slot"]])
                               for s in plan["stages"]]
    form_t = np.asarray(meta.get("formation_times_s", []), dtype=float)
    form_dep = np.asarray(meta.get("formation_departures_s", form_t), dtype=float)
    planned_arrival = form_t + np.concatenate([[0.0], (form_dep - form_t)[:-1]]) if len(form_t) else form_t
    rng = np.random.default_rng(seed)
    results, trajs = [], {}
    gated = meta.get("start_time_utc_s") is not None
    missed = 0
    for r in range(runs):
        offsets = rng.uniform(0.0, start_jitter_s, n) if start_jitter_s > 0 else np.zeros(n)
        if gated:  # missions waiting for --start-time are started before it (up to J s apart, the last 1 s early)
            offsets = offsets - start_jitter_s - 1.0
        err = _position_error(rng, n, position_error_m)
        flown = [fly(start, legs, fw, start_offset_s=float(o)) for (start, legs), o in zip(missions, offsets)]
        missed += sum(len(f.missed_gates) for f in flown)
        traj = flown_trajectory(flown)
        t_end = float(traj.times_s[-1])
        if err is None:
            sep = min_separation_trajectory(traj, safe)
            dmin, pair, t_at = sep.min_distance_m, sep.pair, sep.t_s
        else:
            t, curve = _curve(traj, err, t_end)
            k = int(np.argmin(curve))
            p = traj.positions_at(t[k:k + 1])[:, 0] + err(t[k:k + 1])[:, 0]
            d, j = cKDTree(p).query(p, k=2)
            i = int(np.argmin(d[:, 1]))
            dmin, pair, t_at = float(curve[k]), tuple(sorted((i + 1, int(j[i, 1]) + 1))), float(t[k])
        late = _lateness(missions, flown, slots, assign, planned_arrival)
        results.append(RunResult(r, dmin, pair[0], pair[1], t_at, max(late, default=0.0), tuple(late)))
        trajs[r] = (traj, err, t_end)
        if progress:
            progress(1)
    mins = np.array([x.min_separation_m for x in results])
    median_run = int(np.argsort(mins)[len(mins) // 2])
    worst_run = int(np.argmin(mins))
    curves = {k: _curve(*trajs[k]) for k in dict.fromkeys((median_run, worst_run))}
    return Simulation(firmware, safe, tuple(results), median_run, worst_run, curves, missed)
