"""Reading and writing plan files (the edge of the package; the core never imports this).

* ``trajectories.csv`` -- header ``uav,t_s,x_m,y_m,z_m``; rows grouped by UAV (1-based), time ascending.
* ``plan.json`` -- scenario echo, per-stage assignment / rising numbers / layers / times, verification.
* ``segments.csv`` -- the exact motion: one row per UAV and polynomial segment (see :func:`segments_csv`).
* ``waypoints/uav_<k>.csv`` -- one table per UAV in the shape of the paper's Table 7.

Outputs are written all-or-nothing: :func:`write_outputs` builds every file in a hidden temporary folder beside
the destination and moves them into place only when all were written.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from . import __version__
from .errors import InputError

__all__ = [
    "TRAJECTORY_HEADER",
    "trajectories_csv",
    "read_trajectories",
    "SEGMENT_HEADER",
    "segments_csv",
    "read_segments",
    "plan_json",
    "read_plan_json",
    "waypoint_table_csv",
    "write_outputs",
    "PLAN_OUTPUTS",
    "uav_label",
    "time_law",
]

TRAJECTORY_HEADER = ("uav", "t_s", "x_m", "y_m", "z_m")


def uav_label(k: int, n: int) -> str:
    """UAV number ``k`` (1-based) zero-padded to the width of the fleet size ``n``."""
    return str(k).zfill(len(str(n)))


def _fmt(v: float) -> str:
    return f"{v:.9f}".rstrip("0").rstrip(".") if math.isfinite(v) else str(v)


def trajectories_csv(waypoints) -> str:
    """``trajectories.csv`` text from per-UAV ``(t_s, xyz_m)`` waypoints."""
    buf = io.StringIO()
    buf.write(",".join(TRAJECTORY_HEADER) + "\n")
    for i, (t, p) in enumerate(waypoints):
        for tk, pk in zip(t, p):
            buf.write(f"{i + 1},{_fmt(tk)},{_fmt(pk[0])},{_fmt(pk[1])},{_fmt(pk[2])}\n")
    return buf.getvalue()


def read_trajectories(path):
    """Read ``trajectories.csv`` into per-UAV ``(t_s (K,), xyz_m (K, 3))`` lists, UAV 1 first.

    Checks the header, that every value is a finite number, that UAVs are numbered 1..N and grouped, and that
    times ascend within each UAV.
    """
    path = Path(path)
    text = _read_text(path)
    rows = [r for r in csv.reader(text.splitlines()) if any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{path}: empty file, expected a header {','.join(TRAJECTORY_HEADER)}")
    header = [c.strip() for c in rows[0]]
    missing = [c for c in TRAJECTORY_HEADER if c not in header]
    if missing:
        raise InputError(f"{path}: missing column {','.join(missing)} (expected {','.join(TRAJECTORY_HEADER)})")
    idx = [header.index(c) for c in TRAJECTORY_HEADER]
    data: dict[int, list] = {}
    order: list[int] = []
    for r, row in enumerate(rows[1:]):
        line_no = r + 2
        if len(row) < len(header):
            raise InputError(f"{path}: line {line_no}: expected {len(header)} fields, got {len(row)}")
        try:
            uav = int(row[idx[0]])
        except ValueError:
            raise InputError(f"{path}: line {line_no} column uav: not an integer ({row[idx[0]]!r})") from None
        vals = []
        for name, i in zip(TRAJECTORY_HEADER[1:], idx[1:]):
            try:
                v = float(row[i])
            except ValueError:
                raise InputError(f"{path}: line {line_no} column {name}: not a number ({row[i]!r})") from None
            if not math.isfinite(v):
                raise InputError(f"{path}: line {line_no} column {name}: not a finite number ({row[i]!r})")
            vals.append(v)
        if uav not in data:
            data[uav] = []
            order.append(uav)
        elif order[-1] != uav:
            raise InputError(f"{path}: line {line_no}: rows of UAV {uav} are not grouped together")
        if data[uav] and vals[0] <= data[uav][-1][0]:
            raise InputError(f"{path}: line {line_no}: time {vals[0]:g} s does not ascend for UAV {uav}")
        data[uav].append(vals)
    if not data:
        raise InputError(f"{path}: no waypoints after the header")
    n = len(data)
    if sorted(data) != list(range(1, n + 1)):
        gaps = sorted(set(range(1, max(data) + 1)) - set(data))
        raise InputError(f"{path}: UAVs must be numbered 1..{n}, missing UAV {gaps[0] if gaps else min(data)}")
    out = []
    for k in range(1, n + 1):
        a = np.asarray(data[k], dtype=float)
        out.append((a[:, 0], a[:, 1:4]))
    return out


SEGMENT_HEADER = ("uav", "t0_s", "t1_s") + tuple(f"{axis}{d}" for axis in "xyz" for d in range(4))


def segments_csv(traj) -> str:
    """``segments.csv`` text: the exact piecewise-polynomial motion of every UAV.

    Header ``uav,t0_s,t1_s,x0,x1,x2,x3,y0,y1,y2,y3,z0,z1,z2,z3``; one row per UAV (1-based, grouped, time
    ascending) and segment. On ``t0_s <= t <= t1_s`` the UAV is at ``x(t) = x0 + x1 tau + x2 tau^2 + x3 tau^3``
    (likewise y, z) with ``tau = t - t0_s``: metres east, north, up of the local frame, and m/s, m/s^2, m/s^3.
    Consecutive segments of a UAV join (``t0_s`` = the previous ``t1_s``); before its first segment a UAV holds
    its first position, after its last its last. Numbers are written in full (shortest round-trip form), so
    ``formation4d verify segments.csv`` checks exactly the motion the planner verified.
    """
    from .trajectory import per_uav_segments

    rows = []
    for i, (t0, t1, c) in enumerate(per_uav_segments(traj)):
        block = np.column_stack([np.full(len(t0), i + 1.0), t0, t1, c.transpose(0, 2, 1).reshape(len(t0), 12)])
        rows.append(block)
    data = np.concatenate(rows) if rows else np.zeros((0, 15))
    buf = io.StringIO()
    buf.write(",".join(SEGMENT_HEADER) + "\n")
    fmt = "%d," + ",".join(["%r"] * 14) + "\n"
    buf.writelines(fmt % (int(r[0]), *map(float, r[1:])) for r in data)
    return buf.getvalue()


def read_segments(path):
    """Read ``segments.csv`` into a :class:`~formation4d.trajectory.Trajectory`, checking the header, that every
    value is a finite number, that UAVs are numbered 1..N and grouped, and that each UAV's segments are
    contiguous in time and in position (within 1 mm)."""
    from .trajectory import from_segments

    path = Path(path)
    text = _read_text(path)
    rows = [r for r in csv.reader(text.splitlines()) if any(c.strip() for c in r)]
    header = [c.strip() for c in rows[0]] if rows else []
    if tuple(header) != SEGMENT_HEADER:
        raise InputError(f"{path}: expected the header {','.join(SEGMENT_HEADER)}")
    if len(rows) < 2:
        raise InputError(f"{path}: no segments after the header")
    data = np.empty((len(rows) - 1, len(SEGMENT_HEADER)))
    for r, row in enumerate(rows[1:]):
        line_no = r + 2
        if len(row) != len(SEGMENT_HEADER):
            raise InputError(f"{path}: line {line_no}: expected {len(SEGMENT_HEADER)} fields, got {len(row)}")
        for c, (name, v) in enumerate(zip(SEGMENT_HEADER, row)):
            try:
                data[r, c] = float(v)
            except ValueError:
                raise InputError(f"{path}: line {line_no} column {name}: not a number ({v!r})") from None
            if not math.isfinite(data[r, c]):
                raise InputError(f"{path}: line {line_no} column {name}: not a finite number ({v!r})")
    uav = data[:, 0]
    if np.any(uav != np.round(uav)) or uav.min() < 1:
        bad = int(np.flatnonzero((uav != np.round(uav)) | (uav < 1))[0])
        raise InputError(f"{path}: line {bad + 2} column uav: expected a UAV number 1, 2, ...")
    change = np.flatnonzero(np.diff(uav) != 0) + 1
    firsts = np.concatenate([[0], change])
    ids = uav[firsts].astype(np.int64)
    if len(np.unique(ids)) != len(ids):
        dup = ids[np.flatnonzero(np.isin(ids, ids[np.unique(ids, return_counts=True)[1] > 1]))[1]]
        raise InputError(f"{path}: rows of UAV {dup} are not grouped together")
    if not np.array_equal(np.sort(ids), np.arange(1, len(ids) + 1)):
        missing = sorted(set(range(1, len(ids) + 1)) - set(ids.tolist()))
        raise InputError(f"{path}: UAVs must be numbered 1..{len(ids)}, missing UAV {missing[0]}")
    bad = np.flatnonzero(data[:, 2] <= data[:, 1])
    if len(bad):
        raise InputError(f"{path}: line {bad[0] + 2}: t1_s must be after t0_s")
    segments = [None] * len(ids)
    bounds = np.append(firsts, len(data))
    for k, uid in enumerate(ids):
        block = data[bounds[k]:bounds[k + 1]]
        t0, t1 = block[:, 1], block[:, 2]
        c = block[:, 3:].reshape(len(block), 3, 4).transpose(0, 2, 1)
        if len(block) > 1:
            gap = np.flatnonzero(np.abs(t0[1:] - t1[:-1]) > 1e-9 * np.maximum(1.0, np.abs(t1[:-1])))
            if len(gap):
                raise InputError(f"{path}: line {bounds[k] + gap[0] + 3}: UAV {uid} segment starts at "
                                 f"{t0[gap[0] + 1]:g} s, not where the previous one ends ({t1[gap[0]]:g} s)")
            h = (t1 - t0)[:-1, None]
            end = c[:-1, 0] + h * (c[:-1, 1] + h * (c[:-1, 2] + h * c[:-1, 3]))
            jump = np.linalg.norm(end - c[1:, 0], axis=1)
            if jump.max() > 1e-3:
                j = int(np.argmax(jump))
                raise InputError(f"{path}: line {bounds[k] + j + 3}: UAV {uid} jumps {jump[j]:.3f} m between "
                                 "segments")
        segments[uid - 1] = (t0, t1, c)
    return from_segments(segments)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None


def _report_json(report) -> dict:
    s = report.separation
    return {
        "ok": bool(report.ok),
        "safe": bool(report.safe),
        "safe_distance_m": report.safe_distance_m,
        "min_separation_m": None if math.isinf(s.min_distance_m) else s.min_distance_m,
        "pair": list(s.pair),
        "t_s": s.t_s,
        "violations": s.violations,
        "violating_pairs": [list(v) for v in s.violating_pairs],
        "formations": [
            {"index": f.index, "formed": f.formed, "t_s": f.t_s, "max_error_m": f.max_error_m} for f in report.formations
        ],
        "max_speed_mps": None if report.speeds is None else report.speeds.max_speed_mps,
        "max_climb_speed_mps": None if report.speeds is None else report.speeds.max_climb_speed_mps,
        "speeds_ok": None if report.speeds is None else report.speeds.ok,
        "max_accel_mps2": None if report.speeds is None else report.speeds.max_accel_mps2,
        "max_climb_accel_mps2": None if report.speeds is None else report.speeds.max_climb_accel_mps2,
        "max_jerk_mps3": None if report.speeds is None else report.speeds.max_jerk_mps3,
        "max_velocity_jump_mps": None if report.speeds is None else report.speeds.max_velocity_jump_mps,
        "duration_s": report.duration_s,
        "n_uavs": report.n_uavs,
    }


def _finite_or_none(v):
    return v if math.isfinite(v) else None


def time_law(limits) -> str:
    """How the plan is timed, in words (``plan.json`` and the report): which model its figures hold for."""
    if not limits.smooth:
        return "idealised: constant speed per leg, velocity jumps at corners (acceleration unlimited)"
    shape = (f"S-curve, jerk <= {limits.jerk_mps3:g} m/s^3" if limits.jerk_mps3 is not None
             else "trapezoidal speed profile")
    return (f"smooth: {shape}, acceleration <= {limits.accel_mps2:g} m/s^2 horizontal and "
            f"{limits.climb_accel_mps2:g} m/s^2 vertical, at rest at every phase boundary")


def plan_json(plan, scenario_name: str = "", formation_names=None) -> str:
    """``plan.json`` text for a :class:`~formation4d.plan.Plan`."""
    names = list(formation_names) if formation_names else [f"formation {k}" for k in range(len(plan.formations))]
    lim = plan.limits
    stages = []
    for s in plan.stages:
        m = s.motion
        stages.append({
            "index": s.index,
            "from": names[s.index - 1],
            "to": names[s.index],
            "start_time_s": s.start_time_s,
            "end_time_s": s.end_time_s,
            "duration_s": s.end_time_s - s.start_time_s,
            "strategy": m.strategy,
            "assignment": {
                "cost": s.assignment.cost,
                "uav_to_slot": (s.assignment.slot_of_uav + 1).tolist(),
                "total_distance_m": s.assignment.total_distance_m,
                "total_squared_m2": s.assignment.total_squared_m2,
                "optimal": s.assignment.optimal,
                "gap": s.assignment.gap,
            },
            "rising_numbers": m.rising.tolist(),
            "layers_used": m.layers_used,
            "max_rising": int(m.rising.max()) if len(m.rising) else 0,
            "delays_s": m.delays_s.tolist(),
            "makespan_s": s.end_time_s - s.start_time_s,
            "bound_s": None if s.bound is None else s.bound.bound_s,
            "bound_exact": None if s.bound is None else s.bound.exact,
            "makespan_over_bound": (None if s.bound is None or s.bound.bound_s <= 0
                                    else (s.end_time_s - s.start_time_s) / s.bound.bound_s),
            "rest_times_s": list(s.rest_times_s),
            "capt_safe": s.capt_safe,
            "assignment_time_s": s.assignment_time_s,
            "avoidance_time_s": s.avoidance_time_s,
            "notes": list(m.notes),
        })
    doc = {
        "formation4d_version": __version__,
        "scenario": {
            "name": scenario_name,
            "n_uavs": plan.n_uavs,
            "method": plan.method,
            "cost": plan.cost,
            "safe_distance_m": lim.safe_distance_m,
            "speed_mps": lim.speed_mps,
            "climb_speed_mps": lim.climb_speed_mps,
            "layer_spacing_m": lim.layer_height_m,
            "accel_mps2": _finite_or_none(lim.accel_mps2),
            "climb_accel_mps2": _finite_or_none(lim.climb_accel_mps2),
            "jerk_mps3": lim.jerk_mps3,
            "time_law": time_law(lim),
            "formations": [{"name": nm, "slots": np.asarray(f).tolist()} for nm, f in zip(names, plan.formations)],
        },
        "stages": stages,
        "verification": _report_json(plan.report),
        "notes": list(plan.notes),
    }
    return json.dumps(doc, indent=1) + "\n"


def read_plan_json(path) -> dict:
    """Load ``plan.json`` (as a dict)."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read plan.json ({exc})") from None


def waypoint_table_csv(t_s, xyz_m) -> str:
    """One UAV's waypoints in the shape of the paper's Table 7.

    Columns: ``waypoint_order`` (1-based), ``waypoint_type`` (1 = the start point, 2 = a waypoint, as in
    Table 7), ``x_m`` and ``y_m`` (metres east and north of the local origin; the paper's "relative latitude /
    longitude (m)"), ``altitude_m``, ``fly_time_s`` (time of the leg that ends at this waypoint, 0 for the
    first) and ``t_s`` (mission time at the waypoint).
    """
    buf = io.StringIO()
    buf.write("waypoint_order,waypoint_type,x_m,y_m,altitude_m,fly_time_s,t_s\n")
    prev = None
    for k, (t, p) in enumerate(zip(t_s, xyz_m)):
        fly = 0.0 if prev is None else t - prev
        buf.write(f"{k + 1},{1 if k == 0 else 2},{_fmt(p[0])},{_fmt(p[1])},{_fmt(p[2])},{_fmt(fly)},{_fmt(t)}\n")
        prev = t
    return buf.getvalue()


PLAN_OUTPUTS = ("trajectories.csv", "segments.csv", "plan.json", "waypoints", "figures", "view.html", "export",
                "trajectories.unsafe.csv", "plan.unsafe.json")
"""Everything a plan folder can hold; writing a new plan removes the old plan's files first, so nothing derived
from an older plan (figures, exports, waypoint tables of UAVs that no longer exist) survives beside it."""


def write_outputs(out_dir, files: dict, writers=(), remove=()) -> list[Path]:
    """Write ``files`` ({relative path: text or bytes}) and run ``writers`` (callables taking a folder) into
    ``out_dir``, all or nothing. A top-level folder written (``figures``, ``export``, ``waypoints``) replaces
    the old one whole; the top-level names in ``remove`` are deleted first. Returns the paths written."""
    out_dir = Path(out_dir)
    parent = out_dir.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".formation4d-", dir=parent))
    except OSError as exc:
        raise InputError(f"{out_dir}: cannot create output folder ({exc})") from None
    try:
        for rel, content in files.items():
            p = tmp / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, bytes):
                p.write_bytes(content)
            else:
                p.write_text(content, encoding="utf-8")
        for w in writers:
            w(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        written = sorted(out_dir / p.relative_to(tmp) for p in tmp.rglob("*") if p.is_file())
        tops = sorted(p.name for p in tmp.iterdir())
        for name in sorted(set(remove) | set(tops)):
            old = out_dir / name
            if old.is_dir() and not old.is_symlink():
                shutil.rmtree(old)
            elif old.exists() or old.is_symlink():
                old.unlink()
        for name in tops:
            os.replace(tmp / name, out_dir / name)
        return written
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
