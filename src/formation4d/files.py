"""Reading and writing plan files (the edge of the package; the core never imports this).

* ``trajectories.csv`` -- header ``uav,t_s,x_m,y_m,z_m``; rows grouped by UAV (1-based), time ascending.
* ``plan.json`` -- scenario echo, per-stage assignment / rising numbers / layers / times, verification.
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
    "plan_json",
    "read_plan_json",
    "waypoint_table_csv",
    "write_outputs",
    "PLAN_OUTPUTS",
    "uav_label",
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
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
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
        "duration_s": report.duration_s,
        "n_uavs": report.n_uavs,
    }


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


PLAN_OUTPUTS = ("trajectories.csv", "plan.json", "waypoints", "figures", "view.html", "export",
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
