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

import json
from pathlib import Path

import numpy as np

from ..autopilot import firmware_params
from ..errors import InputError
from ..files import read_plan_json, uav_label, write_outputs
from ..trajectory import Trajectory
from .fleet_csv import fleet_csv_text
from .geodetic import DEFAULT_ORIGIN, Origin, as_origin, enu_to_geodetic, geodetic_to_enu
from .kml import kml_text
from .mission import GATE_MARGIN_S, FIRMWARES, build_mission, flown_mission, formation_gates, mission_legs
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


def _plan_limits(scenario: dict):
    """The plan's limits from plan.json's scenario echo (:func:`formation4d.settings.from_echo`; None when it
    does not say, or the plan is idealised: firmware defaults)."""
    from ..settings import from_echo

    if scenario.get("speed_mps") is None or scenario.get("climb_speed_mps") is None:  # it does not say
        return None
    try:
        limits = from_echo(scenario).limits
    except (KeyError, TypeError, ValueError, InputError):
        return None
    return limits if limits.smooth else None


def _leg_peaks(traj, rest, samples: int = 64):
    """Per UAV (K-1, 2): the largest horizontal and vertical speed of the exact motion on each leg."""
    out = []
    for i, (t, _) in enumerate(rest):
        if len(t) < 2:
            out.append(np.zeros((0, 2)))
            continue
        u = np.linspace(0.0, 1.0, samples)
        ts = (t[:-1, None] + u[None, :] * np.diff(t)[:, None]).reshape(-1)
        one = Trajectory(traj.times_s, traj.coeffs[i:i + 1])  # this UAV only, not the whole fleet per UAV
        v = one.derivative_at(np.minimum(ts, traj.times_s[-1] - 1e-12), 1)[0].reshape(len(t) - 1, samples, 3)
        out.append(np.column_stack([np.linalg.norm(v[..., :2], axis=2).max(axis=1), np.abs(v[..., 2]).max(axis=1)]))
    return out


def _params_text(fw) -> str:
    """A ``.params`` file (QGroundControl's and Mission Planner's parameter format: ``Vehicle-Id Component-Id Name
    Value Type``, the type a MAV_PARAM_TYPE: 9 = REAL32, 6 = INT32, 2 = INT8, as the firmware declares the
    parameter -- QGroundControl skips a line of another type) setting the firmware's limits to the plan's and its
    yaw behaviour to a constant heading (:data:`formation4d.autopilot.YAW_PARAMS`)."""
    from ..autopilot import param_type

    lines = [f"# formation4d: {fw.firmware} limits and heading behaviour for this plan (load in QGroundControl or "
             "Mission Planner: Parameters > Load from file)", "#", "# Vehicle-Id Component-Id Name Value Type"]
    for name, value in fw.params:
        kind = param_type(name)
        text = f"{int(value)}" if kind != 9 else f"{value:.6f}"
        lines.append(f"1\t1\t{name}\t{text}\t{kind}")
    return "\n".join(lines) + "\n"


def _fly_nominal(rest, peaks, fw, forms, gates, t_start, margins):
    """Every UAV's missions through the firmware model with no timing error: (flown missions, their legs)."""
    from ..autopilot import MissionLeg, fly

    flown, all_legs = [], []
    for (t, p), pk in zip(rest, peaks):
        legs, start_hold, _ = mission_legs(t - t_start, p, pk, fw, np.asarray(forms) - t_start, gates, margins)
        first = MissionLeg(tuple(p[0]), fw.cruise_mps, fw.up_mps, fw.down_mps, 0.0, start_hold,
                           0.0 if gates else None)
        flown.append(fly(p[0], [first] + legs, fw))
        all_legs.append([first] + legs)
    return flown, all_legs


def _gate_margins(rest, peaks, fw, forms, t_start):
    """Per formation the slack to leave before its UTC gate: at least GATE_MARGIN_S after the latest arrival the
    firmware model predicts (a gate reached late would wait a day)."""
    margins = np.full(len(forms), GATE_MARGIN_S)
    margins[0] = 0.0
    for _ in range(8):
        flown, legs = _fly_nominal(rest, peaks, fw, forms, True, t_start, margins)
        gates, _ = formation_gates(np.asarray(forms) - t_start, True, margins)
        worst = np.full(len(forms), -np.inf)
        for f, ls in zip(flown, legs):
            for q, leg in enumerate(ls):
                if leg.gate_s is not None:
                    k = int(np.argmin(np.abs(gates - leg.gate_s)))
                    worst[k] = max(worst[k], f.arrive_s[q] - leg.gate_s)
        short = worst > -GATE_MARGIN_S + 1e-9
        short[0] = False
        if not short.any():
            return margins
        margins[short] += worst[short] + GATE_MARGIN_S
    return margins


def _check_flown(rest, peaks, fw, forms, start_time_s, t_start, scenario, margins=None, notes=()):
    """Replay the missions as encoded through the firmware model with no timing error and check them exactly:
    what the missions make the vehicles fly must keep the safe distance, whatever profile the plan was verified
    with (a shared-profile plan flown as a mission is not the motion that was verified)."""
    from ..autopilot import flown_trajectory
    from ..errors import UnsafePlanError
    from ..verify import min_separation_trajectory

    flown, _ = _fly_nominal(rest, peaks, fw, forms, start_time_s is not None, t_start, margins)
    safe = float(scenario.get("safe_distance_m") or 0.0)
    if safe <= 0 or len(flown) < 2:
        return
    sep = min_separation_trajectory(flown_trajectory(flown), safe)
    if sep.violations:
        tried = any("the mission profile did not verify" in n for n in notes)
        advice = ("this plan's mission profile did not verify either (plan.json notes), so no waypoint mission of it "
                  "keeps the safe distance: try another --method or --strategy, or fly it as a timed trajectory "
                  "(Skybrush, offboard streaming of trajectories.csv)" if tried or scenario.get("profile") == "mission"
                  else "re-plan with --profile mission so that this is the motion verified")
        raise UnsafePlanError(
            f"the {fw.firmware} missions, replayed through the firmware model (formation4d.autopilot) without timing "
            f"errors, bring UAV {sep.pair[0]} and UAV {sep.pair[1]} within {sep.min_distance_m:.3f} m at t = "
            f"{sep.t_s:.3f} s (safe distance {safe:g} m): a waypoint mission flies each leg at its own speed with the "
            f"firmware's full acceleration (and, on PX4, every climb at the full vertical speed) and waits at its end; "
            + advice)


def build_exports(plan_dir, origin=None, formats=FORMATS, firmware: str = "px4", start_time_s=None) -> dict:
    """Every export file of the plan folder ``plan_dir`` as ``{path relative to plan_dir: text or bytes}``.

    ``start_time_s`` (seconds after midnight UTC; ArduPilot only) makes the missions wait for the show's start
    and resynchronise at every formation on the GPS clock (:func:`.mission.flown_mission`)."""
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
        smooth = motion.trajectory is not None
        if smooth:
            lim = _plan_limits(scenario)
            fw = firmware_params(firmware, lim)
            rest = rest_points(motion.trajectory)
            peaks = _leg_peaks(motion.trajectory, rest)
            forms = [0.0] + [float(s["end_time_s"]) for s in stages] if stages else []
            margins = _gate_margins(rest, peaks, fw, forms, t_start) if start_time_s is not None else None
            gates, _ = formation_gates(np.asarray(forms) - t_start, start_time_s is not None, margins)
            if fw.params:
                out[f"export/params/{firmware}.params"] = _params_text(fw)
            out["export/missions.json"] = json.dumps({
                "firmware": firmware, "start_time_utc_s": start_time_s,
                "formation_times_s": [f - t_start for f in forms], "formation_departures_s": gates.tolist(),
                "params": dict(fw.params), "profile": scenario.get("profile"),
                "origin": [org.lat_deg, org.lon_deg, org.alt_m],
                "note": "mission time 0 = every UAV at its first waypoint (after take-off); with start_time_utc_s "
                        "the missions wait for that UTC time of day",
            }, indent=1) + "\n"
        elif start_time_s is not None:
            raise InputError(f"{plan_dir}: --start-time needs a smooth plan (segments.csv); this folder has only "
                             "trajectories.csv")
        if smooth:
            _check_flown(rest, peaks, fw, forms, start_time_s, t_start, scenario, margins,
                         [n for s in stages for n in s.get("notes", [])] + list(meta.get("notes", [])))
        for i in range(n):
            if smooth:
                m = flown_mission(rest[i][0], rest[i][1], peaks[i], org, fw, forms, start_time_s, t_start_s=t_start,
                                  gate_margins_s=margins)
            else:
                m = build_mission(*wps[i], org, firmware, t_start_s=t_start)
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


def write_exports(plan_dir, origin=None, formats=FORMATS, firmware: str = "px4", start_time_s=None) -> list:
    """Build the exports of ``plan_dir`` and write them into ``plan_dir/export/`` (all or nothing)."""
    files = build_exports(plan_dir, origin=origin, formats=formats, firmware=firmware, start_time_s=start_time_s)
    return write_outputs(plan_dir, files)
