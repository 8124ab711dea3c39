"""``skybrush.zip``: Skybrush Studio for Blender's zipped-CSV import ("Import Skybrush zipped CSV").

Skybrush's importer (skybrush-io/studio-blender, ``operators/add_markers_from_zipped_csv.py``) reads *every*
member of the zip as one drone named by the file's stem, ASCII, rows ``Time_msec,x_m,y_m,z_m,Red,Green,Blue``
(header optional, colours integers 0-255), keyframes them with linear interpolation and shifts each drone's
time so that its first row is the formation's start. So every CSV here starts at the plan's first instant and
ends at its last (a UAV holds its first and last positions), and the zip holds nothing but the CSVs.
Positions are the local metres (x east, y north, z up: Blender's axes). The colour shows the UAV's altitude layer
(its rising number in the current stage, from ``plan.json``): white = base layer, then :data:`LAYER_COLORS`.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np

from ..files import uav_label

__all__ = ["skybrush_zip_bytes", "LAYER_COLORS", "layer_at"]

LAYER_COLORS = (
    (255, 255, 255),
    (255, 64, 64),
    (64, 160, 255),
    (64, 255, 96),
    (255, 200, 0),
    (200, 64, 255),
    (0, 230, 230),
    (255, 128, 0),
)
"""RGB per rising number (cycled past the last)."""


def layer_at(stages, uav_index: int, t_s: float) -> int:
    """Rising number of UAV ``uav_index`` (0-based) in the stage flying at ``t_s`` (0 outside every stage)."""
    for s in stages:
        if s["start_time_s"] <= t_s + 1e-6 < s["end_time_s"]:
            r = s.get("rising_numbers") or []
            return int(r[uav_index]) if uav_index < len(r) else 0
    return 0


def _f(v: float) -> str:
    s = f"{v:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def skybrush_zip_bytes(waypoints, stages, t_start_s: float, t_end_s: float) -> bytes:
    """The zip for per-UAV ``(t_s, xyz_m)`` waypoints; ``stages`` from ``plan.json`` (may be empty)."""
    n = len(waypoints)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for i, (t, p) in enumerate(waypoints):
            t = np.asarray(t, float)
            p = np.asarray(p, float)
            if t[0] > t_start_s:
                t, p = np.concatenate([[t_start_s], t]), np.vstack([p[:1], p])
            if t[-1] < t_end_s:
                t, p = np.concatenate([t, [t_end_s]]), np.vstack([p, p[-1:]])
            lines = ["Time_msec,x_m,y_m,z_m,Red,Green,Blue"]
            for tk, pk in zip(t, p):
                r, g, b = LAYER_COLORS[layer_at(stages, i, tk) % len(LAYER_COLORS)]
                lines.append(f"{(tk - t_start_s) * 1000.0:.3f},{_f(pk[0])},{_f(pk[1])},{_f(pk[2])},{r},{g},{b}")
            info = zipfile.ZipInfo(f"uav_{uav_label(i + 1, n)}.csv", date_time=(2000, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, "\n".join(lines) + "\n")
    return buf.getvalue()
