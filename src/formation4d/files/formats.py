"""The plan folder's tables: ``trajectories.csv``, ``segments.csv`` and the per-UAV waypoint tables, written and
read back (readers bound every file, row and value and name the line of the first bad one)."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..formations import MAX_COORD_M, MAX_FILE_BYTES, MAX_TIME_S, MAX_UAVS

__all__ = [
    "TRAJECTORY_HEADER",
    "uav_label",
    "trajectories_csv",
    "read_trajectories",
    "SEGMENT_HEADER",
    "segments_csv",
    "read_segments",
    "waypoint_table_csv",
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
            raise InputError(
                f"{path}: line {line_no} column uav: expected a UAV number from 1 to {MAX_UAVS} "
                f"(the fleet-size bound), got {row[idx[0]].strip()[:40]}"
            )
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
                raise InputError(
                    f"{path}: line {line_no} column {name}: {v:g} is beyond the bound of "
                    f"{bound:g} {'s' if name == 't_s' else 'm'}"
                )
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
    from ..trajectory import per_uav_segments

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
    from ..trajectory import from_segments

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
        raise InputError(
            f"{path}: line {bad + 2} column uav: expected a UAV number from 1 to {MAX_UAVS} "
            f"(the fleet-size bound), got {rows[bad + 1][0].strip()[:40]}"
        )
    limit = np.array([MAX_TIME_S, MAX_TIME_S] + [MAX_COORD_M] * 12)
    over = np.abs(data[:, 1:]) > limit
    if over.any():
        r, c = np.argwhere(over)[0]
        raise InputError(
            f"{path}: line {r + 2} column {SEGMENT_HEADER[c + 1]}: {data[r, c + 1]:g} is beyond the "
            f"bound of {limit[c]:g}"
        )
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
        block = data[bounds[k] : bounds[k + 1]]
        t0, t1 = block[:, 1], block[:, 2]
        c = block[:, 3:].reshape(len(block), 3, 4).transpose(0, 2, 1)
        if len(block) > 1:
            gap = np.flatnonzero(np.abs(t0[1:] - t1[:-1]) > 1e-9 * np.maximum(1.0, np.abs(t1[:-1])))
            if len(gap):
                raise InputError(
                    f"{path}: line {bounds[k] + gap[0] + 3}: UAV {uid} segment starts at "
                    f"{t0[gap[0] + 1]:g} s, not where the previous one ends ({t1[gap[0]]:g} s)"
                )
            h = (t1 - t0)[:-1, None]
            end = c[:-1, 0] + h * (c[:-1, 1] + h * (c[:-1, 2] + h * c[:-1, 3]))
            jump = np.linalg.norm(end - c[1:, 0], axis=1)
            if jump.max() > 1e-3:
                j = int(np.argmax(jump))
                raise InputError(f"{path}: line {bounds[k] + j + 3}: UAV {uid} jumps {jump[j]:.3f} m between segments")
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
