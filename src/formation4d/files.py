"""Reading and writing plan files (the edge of the package; the core never imports this).

* ``trajectories.csv`` -- header ``uav,t_s,x_m,y_m,z_m``; rows grouped by UAV (1-based), time ascending.
* ``plan.json`` -- scenario echo, per-stage assignment / rising numbers / layers / times, verification.
* ``segments.csv`` -- the exact motion: one row per UAV and polynomial segment (see :func:`segments_csv`).
* ``waypoints/uav_<k>.csv`` -- one table per UAV in the shape of the paper's Table 7.

Outputs are written all-or-nothing, kill -9 included: :func:`write_outputs` builds every file in a new generation
folder inside ``DIR/.formation4d/`` and switches to it with one atomic rename; a manifest records what
formation4d wrote, and only that is ever replaced or deleted.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import shutil
import tempfile
import time
import uuid
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Windows: no lock
    fcntl = None

import numpy as np

from . import __version__
from .errors import InputError
from .formations import MAX_COORD_M, MAX_FILE_BYTES, MAX_TIME_S, MAX_UAVS
from .settings import echo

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
    "check_out_dir",
    "read_manifest",
    "current_generation",
    "check_plan_json",
    "PLAN_OUTPUTS",
    "STORE",
    "MANIFEST",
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
        prev, prev_t, prev_p = -math.inf, None, None
        for tk, pk in zip(t, p):
            if prev_t is not None and tk == prev_t and np.array_equal(pk, prev_p):
                continue  # a zero-length stage repeats the row: one row says it (times must ascend)
            prev_t, prev_p = tk, pk
            ts = _fmt(tk)
            if float(ts) <= prev:  # rows closer than 1 ns: write the time in full so it still ascends
                ts = repr(float(tk))
            prev = float(ts)
            buf.write(f"{i + 1},{ts},{_fmt(pk[0])},{_fmt(pk[1])},{_fmt(pk[2])}\n")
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
        if not 1 <= uav <= MAX_UAVS:
            raise InputError(f"{path}: line {line_no} column uav: expected a UAV number from 1 to {MAX_UAVS} "
                             f"(the fleet-size bound), got {row[idx[0]].strip()[:40]}")
        vals = []
        for name, i in zip(TRAJECTORY_HEADER[1:], idx[1:]):
            try:
                v = float(row[i])
            except ValueError:
                raise InputError(f"{path}: line {line_no} column {name}: not a number ({row[i]!r})") from None
            if not math.isfinite(v):
                raise InputError(f"{path}: line {line_no} column {name}: not a finite number ({row[i]!r})")
            bound = MAX_TIME_S if name == "t_s" else MAX_COORD_M
            if abs(v) > bound:
                raise InputError(f"{path}: line {line_no} column {name}: {v:g} is beyond the bound of "
                                 f"{bound:g} {'s' if name == 't_s' else 'm'}")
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
    wrong = (uav != np.round(uav)) | (uav < 1) | (uav > MAX_UAVS)
    if wrong.any():
        bad = int(np.flatnonzero(wrong)[0])
        raise InputError(f"{path}: line {bad + 2} column uav: expected a UAV number from 1 to {MAX_UAVS} "
                         f"(the fleet-size bound), got {rows[bad + 1][0].strip()[:40]}")
    limit = np.array([MAX_TIME_S, MAX_TIME_S] + [MAX_COORD_M] * 12)
    over = np.abs(data[:, 1:]) > limit
    if over.any():
        r, c = np.argwhere(over)[0]
        raise InputError(f"{path}: line {r + 2} column {SEGMENT_HEADER[c + 1]}: {data[r, c + 1]:g} is beyond the "
                         f"bound of {limit[c]:g}")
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
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise InputError(f"{path}: {size} bytes, more than the bound of {MAX_FILE_BYTES} bytes per file")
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
        "vertical_safe_distance_m": report.vertical_safe_distance_m,
        "min_normalised_separation": None if math.isinf(s.min_distance_m) else report.min_normalised_separation,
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
        "margins": None if report.margins is None else {
            "position_error_m": report.margins.position_error_m, "start_jitter_s": report.margins.start_jitter_s,
            "worst_case_m": report.margins.worst_m, "pair": list(report.margins.pair), "t_s": report.margins.t_s,
            "holds": report.margins.ok, "statement": report.margins.statement()},
    }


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
                "uav_to_slot": [int(j) + 1 if j >= 0 else None for j in s.assignment.slot_of_uav],
                "total_distance_m": s.assignment.total_distance_m,
                "total_squared_m2": s.assignment.total_squared_m2,
                "optimal": s.assignment.optimal,
                "gap": s.assignment.gap,
            },
            "rising_numbers": m.rising.tolist(),
            "layers_used": m.layers_used,
            "max_rising": int(m.rising.max()) if len(m.rising) else 0,
            "delays_s": m.delays_s.tolist(),
            "spares": [int(u) + 1 for u in s.assignment.spares if int(u) not in plan.settings.show.lost_uavs],
            "empty_slots": (s.assignment.empty_slots + 1).tolist(),
            "makespan_s": s.end_time_s - s.start_time_s,
            "formed_at_s": s.end_time_s,
            "hold_s": s.hold_s,
            "leaves_at_s": s.leaves_at_s,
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
            **echo(plan.settings),  # every setting, as formation4d.settings defines it (replan reads it back)
            "time_law": time_law(lim),
            **plan.facts,
            "formations": [{"name": nm, "slots": np.asarray(f).tolist()} for nm, f in zip(names, plan.formations)],
        },
        "stages": stages,
        "verification": _report_json(plan.report),
        "notes": list(plan.notes),
    }
    return json.dumps(doc, indent=1) + "\n"


def read_plan_json(path) -> dict:
    """Load ``plan.json`` (as a dict), checked field by field (:func:`check_plan_json`)."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read plan.json ({exc.strerror or exc})") from None
    if size > MAX_FILE_BYTES:
        raise InputError(f"{path}: {size} bytes, more than the bound of {MAX_FILE_BYTES} bytes per file")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, ValueError, RecursionError) as exc:
        raise InputError(f"{path}: cannot read plan.json ({exc})") from None
    return check_plan_json(doc, str(path))


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_plan_json(doc, where: str = "plan.json") -> dict:
    """Check the fields of a ``plan.json`` document that formation4d reads back (plots, exports): the types,
    that limits are positive, counts within bounds, times finite and in order. Returns ``doc``."""
    def bad(field, expected, got):
        raise InputError(f"{where}: {field}: expected {expected}, got {json.dumps(got)[:60]}")

    if not isinstance(doc, dict):
        bad("the document", "a JSON object", doc)
    sc = doc.get("scenario")
    if not isinstance(sc, dict):
        bad("scenario", "an object", sc)
    if "name" in sc and not isinstance(sc["name"], str):
        bad("scenario.name", "a string", sc["name"])
    n = sc.get("n_uavs")
    if not (isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= MAX_UAVS):
        bad("scenario.n_uavs", f"a whole number from 1 to {MAX_UAVS}", n)
    for key in ("safe_distance_m",):
        if not (_is_num(sc.get(key)) and sc[key] > 0):
            bad(f"scenario.{key}", "a positive number", sc.get(key))
    for key in ("speed_mps", "climb_speed_mps", "layer_spacing_m", "accel_mps2", "climb_accel_mps2", "jerk_mps3"):
        if sc.get(key) is not None and not (_is_num(sc[key]) and sc[key] > 0):
            bad(f"scenario.{key}", "a positive number or null", sc[key])
    for key in ("method", "cost", "time_law"):
        if sc.get(key) is not None and not isinstance(sc[key], str):
            bad(f"scenario.{key}", "a string", sc[key])
    forms = sc.get("formations", [])
    if not isinstance(forms, list):
        bad("scenario.formations", "a list", forms)
    for k, f in enumerate(forms):
        if not (isinstance(f, dict) and isinstance(f.get("name", ""), str) and isinstance(f.get("slots"), list)):
            bad(f"scenario.formations[{k}]", 'an object with "name" and "slots"', f)
        if not all(isinstance(p, list) and len(p) == 3 and all(_is_num(v) for v in p) for p in f["slots"]):
            bad(f"scenario.formations[{k}].slots", "a list of [x, y, z] numbers", f["slots"])
    stages = doc.get("stages", [])
    if not isinstance(stages, list):
        bad("stages", "a list", stages)
    for k, st in enumerate(stages):
        if not isinstance(st, dict):
            bad(f"stages[{k}]", "an object", st)
        if "index" in st and not (isinstance(st["index"], int) and not isinstance(st["index"], bool)):
            bad(f"stages[{k}].index", "a whole number", st["index"])
        for key in ("start_time_s", "end_time_s"):
            if not _is_num(st.get(key)):
                bad(f"stages[{k}].{key}", "a number", st.get(key))
        if st["end_time_s"] < st["start_time_s"]:
            bad(f"stages[{k}].end_time_s", f"at least start_time_s ({st['start_time_s']:g})", st["end_time_s"])
        r = st.get("rising_numbers")
        if r is not None and not (isinstance(r, list) and all(isinstance(v, int) and not isinstance(v, bool)
                                                                and abs(v) <= 10 ** 6 for v in r)):
            bad(f"stages[{k}].rising_numbers", "a list of whole numbers", r)
    if doc.get("verification") is not None and not isinstance(doc["verification"], dict):
        bad("verification", "an object", doc["verification"])
    if "notes" in doc and not (isinstance(doc["notes"], list) and all(isinstance(x, str) for x in doc["notes"])):
        bad("notes", "a list of strings", doc["notes"])
    return doc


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
"""Every name a plan folder can hold; writing a new plan drops the old plan's entries among them (only those
formation4d wrote, by its manifest), so nothing derived from an older plan (figures, exports, waypoint tables of
UAVs that no longer exist) survives beside it."""

STORE = ".formation4d"
"""The hidden folder inside a plan folder where formation4d keeps its generations (``gen-*``) and the
``current`` link."""
MANIFEST = ".formation4d-manifest.json"
"""What formation4d wrote into a folder: every top-level name and every file with its size and SHA-256."""
_LINK_PREFIX = ".formation4d-link-"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@contextlib.contextmanager
def _locked(path: Path):
    """An exclusive advisory lock (``fcntl.flock``) held for the block: concurrent writers into one folder take
    turns; a killed holder's lock goes with its process."""
    f = open(path, "a+")
    try:
        if fcntl is not None:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        yield
    finally:
        f.close()  # releases the lock


def read_manifest(out_dir) -> dict | None:
    """The manifest of the plan folder ``out_dir`` (``None`` when formation4d has not written there, or the
    manifest is unreadable: then nothing in the folder counts as formation4d's)."""
    path = Path(out_dir) / STORE / "current" / MANIFEST
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not (isinstance(doc, dict) and isinstance(doc.get("names"), list)
            and all(isinstance(n, str) and n and "/" not in n and n not in (".", "..", STORE) for n in doc["names"])):
        return None
    return doc


def _link_target(name: str) -> str:
    return f"{STORE}/current/{name}"


def _is_our_link(path: Path, name: str) -> bool:
    try:
        return path.is_symlink() and os.readlink(path) == _link_target(name)
    except OSError:
        return False


def _clean_stale(out_dir: Path, store: Path) -> None:
    """Remove what killed runs left behind (called with the lock held, so no live run owns any of it): every
    generation but the current one, half-made links, folders set aside for deletion."""
    keep = {"lock", "current", "previous"}
    for link in ("current", "previous"):
        with contextlib.suppress(OSError):
            keep.add(os.readlink(store / link))
    for p in store.iterdir():
        if p.name in keep:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                p.unlink()
    names = set((read_manifest(out_dir) or {}).get("names", ()))
    for p in out_dir.iterdir():  # links of a generation that never became current
        if p.name not in names and _is_our_link(p, p.name):
            with contextlib.suppress(OSError):
                p.unlink()
    for p in out_dir.glob(_LINK_PREFIX + "*"):
        with contextlib.suppress(OSError):
            p.unlink()
    # staging folders of formation4d <= 0.1 (beside the destination), unless a run might still be using them
    for p in out_dir.resolve().parent.glob(".formation4d-*"):
        with contextlib.suppress(OSError):
            if p.is_dir() and time.time() - p.stat().st_mtime > 600:
                shutil.rmtree(p, ignore_errors=True)


def _carry(src: Path, dst: Path) -> None:
    """Bring ``src`` (a file or folder of the current generation) into the new one: hard links (files are never
    changed in place, so sharing them is safe), a copy where links are not possible."""
    def link(a, b):
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    if src.is_dir():
        shutil.copytree(src, dst, copy_function=link, symlinks=True)
    else:
        link(src, dst)


def _point(out_dir: Path, store: Path, name: str) -> None:
    """Make ``out_dir/name`` the link ``.formation4d/current/name`` (atomically over whatever was there; a real
    folder in the way is first set aside inside the store and removed once the new plan is in place)."""
    path = out_dir / name
    if _is_our_link(path, name):
        return
    tmp = out_dir / f"{_LINK_PREFIX}{os.getpid()}-{uuid.uuid4().hex[:8]}"
    os.symlink(_link_target(name), tmp)
    try:
        os.replace(tmp, path)
    except OSError:
        if not (path.is_dir() and not path.is_symlink()):
            raise
        os.replace(path, store / f"replaced-{uuid.uuid4().hex[:8]}")
        os.replace(tmp, path)


def check_out_dir(out_dir) -> Path:
    """Refuse (exit 2, before any work) an output folder that is an existing file, or that cannot be created or
    written."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder (expected an output folder)")
    probe = out_dir
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise InputError(f"{out_dir}: cannot create the output folder ({probe} is a file)")
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"{out_dir}: cannot write there ({probe}: permission denied)")
    return out_dir


def write_outputs(out_dir, files: dict, writers=(), remove=(), expect: str | None = None) -> list[Path]:
    """Write ``files`` ({relative path: text or bytes}) and run ``writers`` (callables taking a folder) into
    ``out_dir``, all or nothing, even under ``kill -9``. Returns the paths written.

    Design (docs/file-formats.md, "Output folders"): the new content is written into a fresh generation folder
    ``out_dir/.formation4d/gen-*``; every top-level name formation4d writes is a relative link
    ``out_dir/NAME -> .formation4d/current/NAME``; one atomic rename of the link ``.formation4d/current`` then
    switches every name from the old generation to the new one at once. So at every instant the folder shows
    the complete old plan or the complete new one. Entries of the old generation that are not rewritten are
    carried into the new one (hard links), except the names in ``remove`` (``PLAN_OUTPUTS`` for a new plan).
    A manifest (:data:`MANIFEST`) lists what formation4d wrote; nothing else in the folder is ever replaced
    or deleted, except an entry in the way of a name being written. Concurrent writers into one folder are
    serialised by a lock (``.formation4d/lock``); leftovers of killed runs are removed by the next one. With
    ``expect`` (a :func:`current_generation` name read before the work began), nothing is written if another
    run replaced the plan meanwhile (exit 2), so what is added (figures, exports) always belongs to the plan
    beside it."""
    out_dir = check_out_dir(out_dir)
    store = out_dir / STORE
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        store.mkdir(exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out_dir}: cannot create the output folder ({exc.strerror or exc})") from None
    try:
        with _locked(store / "lock"):
            return _write_generation(out_dir, store, files, writers, set(remove), expect)
    except PermissionError as exc:
        raise InputError(f"{out_dir}: cannot write there ({exc.strerror or exc})") from None


def current_generation(out_dir) -> str | None:
    """The name of the generation folder the plan folder shows now (``None`` if formation4d has not written
    there). A reader that wants one consistent plan while others may write reads from
    ``out_dir/.formation4d/<that name>/`` (kept until the write after next)."""
    try:
        return os.readlink(Path(out_dir) / STORE / "current")
    except OSError:
        return None


def _write_generation(out_dir: Path, store: Path, files: dict, writers, remove: set, expect) -> list[Path]:
    _clean_stale(out_dir, store)
    old = read_manifest(out_dir)
    gen = Path(tempfile.mkdtemp(prefix="gen-", dir=store))
    try:
        os.chmod(gen, 0o755)  # mkdtemp makes it private; a plan folder is as readable as any other
        for rel, content in files.items():
            p = gen / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, bytes):
                p.write_bytes(content)
            else:
                p.write_text(content, encoding="utf-8")
        for w in writers:
            w(gen)
        written = sorted(out_dir / p.relative_to(gen) for p in gen.rglob("*") if p.is_file())
        tops = {p.name for p in gen.iterdir()}
        if STORE in tops or MANIFEST in tops:
            raise InputError(f"{out_dir}: the names {STORE} and {MANIFEST} are formation4d's own")
        if old is not None:
            for name in old["names"]:
                src = store / "current" / name
                if name not in tops and name not in remove and name != MANIFEST and (src.exists() or src.is_symlink()):
                    _carry(src, gen / name)
                    tops.add(name)
        entries = {str(p.relative_to(gen)): {"bytes": p.stat().st_size, "sha256": _sha256(p)}
                   for p in sorted(gen.rglob("*")) if p.is_file()}
        manifest = {"formation4d_version": __version__, "written_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                                     time.gmtime()),
                    "names": sorted(tops | {MANIFEST}), "files": entries}
        (gen / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
        for name in sorted(tops | {MANIFEST}):
            _point(out_dir, store, name)
        before = current_generation(out_dir)
        if expect is not None and before != expect:
            raise InputError(f"{out_dir}: the plan was replaced while this command ran; nothing written, run it "
                             "again")
        link = store / f"current-{uuid.uuid4().hex[:8]}"
        os.symlink(gen.name, link)
        os.replace(link, store / "current")  # the switch: one atomic rename
    except BaseException:
        shutil.rmtree(gen, ignore_errors=True)
        raise
    if before is not None:  # kept until the next write, for readers that resolved it just before the switch
        link = store / f"previous-{uuid.uuid4().hex[:8]}"
        os.symlink(before, link)
        os.replace(link, store / "previous")
    if old is not None:
        for name in old["names"]:
            if name not in tops and name != MANIFEST and _is_our_link(out_dir / name, name):
                with contextlib.suppress(OSError):
                    (out_dir / name).unlink()
    _clean_stale(out_dir, store)
    return written
