"""Exports of a planned folder for ground stations, autopilots and show tools (the edge; the core never imports
this). Everything is read from the plan folder's ``trajectories.csv`` (and ``plan.json`` when present) and
written under ``DIR/export/``:

* ``qgc/uav_<k>.plan`` -- QGroundControl plans (:mod:`.qgc_plan`)
* ``wpl/uav_<k>.waypoints`` -- ``QGC WPL 110`` text missions for Mission Planner / ArduPilot (:mod:`.wpl`)
* ``fleet.kml`` -- Google Earth timed tracks and paths (:mod:`.kml`)
* ``skybrush.zip`` -- Skybrush Studio's zipped-CSV import (:mod:`.skybrush`)
* ``fleet.csv`` -- one table of local and geodetic waypoints (:mod:`.fleet_csv`)

``<k>`` is the UAV number zero-padded to the width of the fleet size. The local frame is placed on the Earth by
an origin (:mod:`.geodetic`; default :data:`~.geodetic.DEFAULT_ORIGIN`), which is also every UAV's home altitude.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..files import read_plan_json, read_trajectories, uav_label, write_outputs
from .fleet_csv import fleet_csv_text
from .geodetic import DEFAULT_ORIGIN, Origin, as_origin, enu_to_geodetic, geodetic_to_enu
from .kml import kml_text
from .mission import FIRMWARES, build_mission
from .qgc_plan import plan_json_text
from .skybrush import skybrush_zip_bytes
from .source import load_motion, rest_points, show_samples
from .wpl import wpl_text

__all__ = ["FORMATS", "FIRMWARES", "Origin", "DEFAULT_ORIGIN", "as_origin", "enu_to_geodetic", "geodetic_to_enu",
           "parse_formats", "build_exports", "write_exports"]

FORMATS = ("plan", "wpl", "kml", "skybrush", "csv")


def parse_formats(text) -> tuple:
    """``"plan,wpl"`` or ``"all"`` -> the formats, in :data:`FORMATS` order; unknown names raise InputError."""
    if isinstance(text, (tuple, list)):
        text = ",".join(text)
    names = [s.strip().lower() for s in str(text).split(",") if s.strip()]
    if not names:
        raise InputError(f"--export/--format: no format given (expected {', '.join(FORMATS)} or all)")
    if "all" in names:
        return FORMATS
    bad = [s for s in names if s not in FORMATS]
    if bad:
        raise InputError(f"--export/--format: unknown format {bad[0]!r} (expected {', '.join(FORMATS)} or all)")
    return tuple(f for f in FORMATS if f in names)


def build_exports(plan_dir, origin=None, formats=FORMATS, firmware: str = "px4") -> dict:
    """Every export file of the plan folder ``plan_dir`` as ``{path relative to plan_dir: text or bytes}``."""
    plan_dir = Path(plan_dir)
    formats = parse_formats(formats)
    if firmware not in FIRMWARES:
        raise InputError(f"--firmware: expected one of {', '.join(FIRMWARES)}, got {firmware!r}")
    org = as_origin(origin)
    motion = load_motion(plan_dir)
    wps = motion.rows
    meta = read_plan_json(plan_dir / "plan.json") if (plan_dir / "plan.json").exists() else {}
    scenario = meta.get("scenario", {})
    stages = meta.get("stages", [])
    n = len(wps)
    t_start = min(float(t[0]) for t, _ in wps)
    t_end = max(float(t[-1]) for t, _ in wps)
    speed = scenario.get("speed_mps")
    if not speed:
        speed = max((float(np.max(np.hypot(*np.diff(p[:, :2], axis=0).T) / np.diff(t))) for t, p in wps
                     if len(t) > 1), default=5.0) or 5.0
    geo = [(t,) + enu_to_geodetic(p, org) for t, p in wps]
    out = {}
    if "plan" in formats or "wpl" in formats:
        legs = wps if motion.trajectory is None else rest_points(motion.trajectory)
        for i, (t, p) in enumerate(legs):
            m = build_mission(t, p, org, firmware, t_start_s=t_start)
            k = uav_label(i + 1, n)
            if "plan" in formats:
                out[f"export/qgc/uav_{k}.plan"] = plan_json_text(m, firmware, speed, speed)
            if "wpl" in formats:
                out[f"export/wpl/uav_{k}.waypoints"] = wpl_text(m)
    if "kml" in formats:
        title = f"formation4d: {scenario.get('name') or plan_dir.name}"
        out["export/fleet.kml"] = kml_text(geo, title)
    if "skybrush" in formats:
        show = wps if motion.trajectory is None else show_samples(motion.trajectory, t_start, t_end)
        out["export/skybrush.zip"] = skybrush_zip_bytes(show, stages, t_start, t_end)
    if "csv" in formats:
        out["export/fleet.csv"] = fleet_csv_text(wps, geo, org.alt_m)
    return out


def write_exports(plan_dir, origin=None, formats=FORMATS, firmware: str = "px4") -> list:
    """Build the exports of ``plan_dir`` and write them into ``plan_dir/export/`` (all or nothing)."""
    files = build_exports(plan_dir, origin=origin, formats=formats, firmware=firmware)
    return write_outputs(plan_dir, files)
