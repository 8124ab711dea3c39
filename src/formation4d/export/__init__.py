"""Exports of a planned folder for ground stations, autopilots and show tools (the edge; the core never imports
this). Everything is read from the plan folder's ``trajectories.csv`` (and ``plan.json`` when present) and
written under ``DIR/export/``:

* ``<firmware>/qgc/uav_<k>.plan`` -- QGroundControl plans (:mod:`.qgc_plan`)
* ``<firmware>/wpl/uav_<k>.waypoints`` -- ``QGC WPL 110`` text missions for Mission Planner / ArduPilot
  (:mod:`.wpl`)
* ``<firmware>/missions.json`` (what the missions were encoded with: firmware, origin, start time, formation
  instants, parameters), ``<firmware>/<firmware>.params`` (the parameters to load on every vehicle),
  ``<firmware>/FIELD.md`` and ``<firmware>/placement.csv`` (the field checklist, :mod:`.field`)
* ``fleet.kml`` -- Google Earth timed tracks and paths (:mod:`.kml`)
* ``skybrush.zip`` -- Skybrush Studio's zipped-CSV import (:mod:`.skybrush`)
* ``fleet.csv`` -- one table of local and geodetic waypoints (:mod:`.fleet_csv`)
* ``crazyswarm/`` -- Crazyswarm2 trajectories, fleet file and flight script (:mod:`.crazyswarm`; only when named)
* ``fleet.vviz``, ``vviz.json`` -- the show for Finale 3D and its figures (:mod:`.vviz`; only when named)

``<firmware>`` is ``px4`` or ``ardupilot``: the missions of both firmwares coexist, and an export of one never
touches the other's folder (``formation4d export`` writes with :func:`~formation4d.files.write_outputs`
``merge``). ``<k>`` is the UAV number zero-padded to the width of the fleet size. The local frame is placed on
the Earth by an origin (:mod:`formation4d.missions.geodetic`): the one given, else the one recorded in
``plan.json`` (``plan --origin``, or the scenario's), else :data:`~formation4d.missions.geodetic.DEFAULT_ORIGIN`
(:func:`resolve_origin` says so); it is also every UAV's home altitude.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..files import read_plan_json, uav_label, write_outputs
from ..missions.encoder import (
    GATE_MARGIN_S,
    MOVE_EPS_M,
    Timing,
    build_mission,
    flown_mission,
    formation_gates,
    ground_moves,
    leg_peaks,
)
from ..missions.facts import FIRMWARES, firmware_params, param_type
from ..missions.facts import firmware as firmware_rules
from ..missions.geodetic import DEFAULT_ORIGIN, Origin, as_origin, enu_to_geodetic, geodetic_to_enu
from ..missions.replay import check_flown, gate_margins
from .crazyswarm import crazyswarm_files
from .field import FieldSheet, field_md, ground_notes, placement_csv
from .fleet_csv import fleet_csv_text
from .kml import kml_text
from .qgc_plan import plan_json_text
from .skybrush import skybrush_zip_bytes
from .source import load_motion, rest_points, show_samples
from .vviz import REPORT_FILE as VVIZ_REPORT
from .vviz import report_note, vviz_files
from .wpl import wpl_text

__all__ = [
    "FORMATS",
    "EXTRA_FORMATS",
    "MISSION_FORMATS",
    "FIRMWARES",
    "Origin",
    "DEFAULT_ORIGIN",
    "as_origin",
    "enu_to_geodetic",
    "geodetic_to_enu",
    "parse_formats",
    "resolve_origin",
    "default_origin_note",
    "mission_dir",
    "export_update",
    "export_notes",
    "build_exports",
    "write_exports",
]

FORMATS = ("plan", "wpl", "kml", "skybrush", "csv")
"""What ``all`` exports."""
EXTRA_FORMATS = ("crazyswarm", "vviz")
"""Exported only when named: indoor-scale Crazyflie trajectories (:mod:`.crazyswarm`), the Finale 3D show
(:mod:`.vviz`)."""
MISSION_FORMATS = ("plan", "wpl")
"""The formats that are missions for one firmware (written under ``export/<firmware>/``)."""


def mission_dir(firmware: str) -> str:
    """The folder, relative to the plan folder, holding one firmware's missions (``export/px4``)."""
    return f"export/{firmware}"


def default_origin_note(org: Origin) -> str:
    """The line that says the default origin is used."""
    return (
        f"no --origin given or recorded in plan.json: the plan is placed at {org.lat_deg:g},{org.lon_deg:g},"
        f"{org.alt_m:g} (PX4's simulator home, Zurich); give --origin LAT,LON[,ALT] for the flying field"
    )


def resolve_origin(plan_dir, origin=None) -> tuple:
    """``(Origin, note)``: ``origin`` when given, else plan.json's ``"origin"``, else the default (``note`` is then
    :func:`default_origin_note`, else None)."""
    if origin is not None:
        return as_origin(origin), None
    path = Path(plan_dir) / "plan.json"
    if path.exists():
        rec = read_plan_json(path).get("origin")
        if rec is not None:
            return as_origin(rec), None
    return DEFAULT_ORIGIN, default_origin_note(DEFAULT_ORIGIN)


def parse_formats(text) -> tuple:
    """``"plan,wpl"`` or ``"all"`` -> the formats, in :data:`FORMATS` order; unknown names raise InputError."""
    if isinstance(text, (tuple, list)):
        text = ",".join(text)
    names = [s.strip().lower() for s in str(text).split(",") if s.strip()]
    known = FORMATS + EXTRA_FORMATS
    if not names:
        raise InputError(f"--export/--format: no format given (expected {', '.join(known)} or all)")
    bad = [s for s in names if s not in known and s != "all"]
    if bad:
        raise InputError(f"--export/--format: unknown format {bad[0]!r} (expected {', '.join(known)} or all)")
    return tuple(f for f in known if f in names or ("all" in names and f in FORMATS))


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


def _ground_uavs(rest, ground_z_m) -> tuple:
    """``([UAVs that take off], [UAVs that land])`` (1-based) in their missions (:func:`ground_moves`; none when
    ``ground_z_m`` is None)."""
    ups, downs = [], []
    for i, (_, p) in enumerate(rest):
        moves = [k for k in range(1, len(p)) if np.linalg.norm(p[k] - p[k - 1]) >= MOVE_EPS_M]
        up, down = ground_moves(p, moves, ground_z_m)
        if up:
            ups.append(i + 1)
        if down:
            downs.append(i + 1)
    return ups, downs


def _params_text(fw) -> str:
    """A ``.params`` file (QGroundControl's and Mission Planner's parameter format: ``Vehicle-Id Component-Id Name
    Value Type``, the type a MAV_PARAM_TYPE: 9 = REAL32, 6 = INT32, 2 = INT8, as the firmware declares the
    parameter -- QGroundControl skips a line of another type) setting the firmware's limits to the plan's and its
    yaw behaviour to a constant heading (:attr:`formation4d.missions.facts.Firmware.yaw_params`)."""
    lines = [
        f"# formation4d: {fw.firmware} limits and heading behaviour for this plan (load in QGroundControl or "
        "Mission Planner: Parameters > Load from file)",
        "#",
        "# Vehicle-Id Component-Id Name Value Type",
    ]
    for name, value in fw.params:
        kind = param_type(name)
        text = f"{int(round(value))}" if kind != 9 else f"{value:.6f}"
        lines.append(f"1\t1\t{name}\t{text}\t{kind}")
    return "\n".join(lines) + "\n"


def build_exports(plan_dir, origin=None, formats=FORMATS, firmware: str = "px4", start_time_s=None) -> dict:
    """Every export file of the plan folder ``plan_dir`` as ``{path relative to plan_dir: text or bytes}``.

    ``start_time_s`` (seconds after midnight UTC; ArduPilot only) makes the missions wait for the show's start
    and resynchronise at every formation on the GPS clock (:func:`formation4d.missions.encoder.flown_mission`)."""
    plan_dir = Path(plan_dir)
    formats = parse_formats(formats)
    firmware_rules(firmware, "--firmware")
    org, _ = resolve_origin(plan_dir, origin)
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
        speed = (
            max(
                (float(np.max(np.hypot(*np.diff(p[:, :2], axis=0).T) / np.diff(t))) for t, p in wps if len(t) > 1),
                default=5.0,
            )
            or 5.0
        )
    geo = [(t,) + enu_to_geodetic(p, org) for t, p in wps]
    out = {}
    md = mission_dir(firmware)
    mission_notes = []
    if "plan" in formats or "wpl" in formats:
        smooth = motion.trajectory is not None
        if smooth:
            lim = _plan_limits(scenario)
            rest = rest_points(motion.trajectory)
            peaks = leg_peaks(motion.trajectory, rest)
            held = [False] + [s.get("gate_at_s") is not None for s in stages]  # gates the plan holds
            if start_time_s is None and any(held) and scenario.get("firmware") == firmware:
                start_time_s = scenario.get("start_time_utc_s")  # the plan's own start time
            ups, downs = _ground_uavs(rest, float(scenario.get("ground_z_m") or 0))
            ground = bool(ups or downs)
            fw = firmware_params(firmware, lim, ground=ground)
            forms = (
                [0.0] + [float(s["end_time_s"] if s.get("gate_at_s") is None else s["gate_at_s"]) for s in stages]
                if stages
                else []
            )
            ground_z = float(scenario.get("ground_z_m") or 0.0) if ground else None
            timing = Timing(tuple(forms), t_start, start_time_s, None, ground_z)
            if start_time_s is not None:
                margins = gate_margins(rest, peaks, fw, timing, held if stages else None)
                timing = Timing(tuple(forms), t_start, start_time_s, tuple(margins), ground_z)
                moved = [k for k in range(1, len(forms)) if held[k] and margins[k] > 0]
                if not any(held[1:]):
                    mission_notes.append(
                        "the plan was made without --firmware ardupilot --start-time: the missions' UTC gates move "
                        "the formations' departures later than plan.json says (missions.json "
                        "formation_departures_s); plan with them to hold the gates in the plan"
                    )
                elif moved:
                    mission_notes.append(
                        f"the ArduPilot model reaches formation(s) {', '.join(map(str, moved))} less than the "
                        f"gate margin ({GATE_MARGIN_S:g} s, more for a stage of several legs: gate_margin_s) before "
                        "the plan's gate: those gates are later than plan.json says "
                        "(missions.json formation_departures_s)"
                    )
            gates, _ = formation_gates(timing.mission_forms_s, timing.gates, timing.gate_margins_s)
            # when each formation is planned formed, mission time: the plan's, moved by any gate before it
            formed = [0.0] + [float(s["end_time_s"]) - t_start for s in stages] if stages else []
            moved_by = np.concatenate([[0.0], (gates - timing.mission_forms_s)[:-1]]) if stages else []
            arrivals = [float(a + d) for a, d in zip(formed, moved_by)]
            if fw.params:
                out[f"{md}/{firmware}.params"] = _params_text(fw)
            meta_doc = {
                "firmware": firmware,
                "start_time_utc_s": start_time_s,
                "formation_times_s": [f - t_start for f in forms],
                "formation_departures_s": gates.tolist(),
                "formation_arrivals_s": arrivals,
                "params": dict(fw.params),
                "profile": scenario.get("profile"),
                "origin": [org.lat_deg, org.lon_deg, org.alt_m],
                "note": "mission time 0 = every UAV at its first waypoint (after take-off); with start_time_utc_s "
                "the missions wait for that UTC time of day",
            }
            if ground:  # which missions fly their take-off from mission time 0, and which land
                meta_doc["takeoff_uavs"] = ups
                meta_doc["landing_uavs"] = downs
                meta_doc["note"] = (
                    "mission time 0 = the missions' start: the UAVs in takeoff_uavs stand on the ground and take off "
                    "then (NAV_TAKEOFF, part of the plan), the others are at their first waypoint; the UAVs in "
                    "landing_uavs end with NAV_LAND"
                    + (
                        "; with start_time_utc_s every mission waits for that UTC time first (the UAVs in "
                        "takeoff_uavs on the ground: a NAV_DELAY before their NAV_TAKEOFF)"
                        if start_time_s is not None
                        else ""
                    )
                )
        elif start_time_s is not None:
            raise InputError(
                f"{plan_dir}: --start-time needs a smooth plan (segments.csv); this folder has only trajectories.csv"
            )
        if smooth:
            certified = check_flown(
                rest,
                peaks,
                fw,
                timing,
                scenario,
                [n for s in stages for n in s.get("notes", [])] + list(meta.get("notes", [])),
                motion.trajectory,  # the family's envelope read on the plan's path, as the planner certified it
            )
            if certified is not None:  # what simulate says the plan was certified for
                meta_doc["family"] = {"ok": certified.ok, "statement": certified.statement()}
        missions, labels, names = [], [], []
        for i in range(n):
            if smooth:
                m = flown_mission(rest[i][0], rest[i][1], peaks[i], org, fw, timing)
            else:
                m = build_mission(*wps[i], org, firmware, t_start_s=t_start)
            k = uav_label(i + 1, n)
            if "plan" in formats:
                out[f"{md}/qgc/uav_{k}.plan"] = plan_json_text(m, firmware, speed, speed)
            if "wpl" in formats:
                out[f"{md}/wpl/uav_{k}.waypoints"] = wpl_text(m)
            missions.append(m)
            labels.append(k)
            names.append(
                (f"qgc/uav_{k}.plan" if "plan" in formats else "", f"wpl/uav_{k}.waypoints" if "wpl" in formats else "")
            )
        fwp = fw if smooth else firmware_params(firmware)
        warnings = mission_notes + ground_notes(firmware, labels, missions, [float(p[-1, 2]) for _, p in wps])
        if smooth:
            out[f"{md}/missions.json"] = json.dumps({**meta_doc, "warnings": warnings}, indent=1) + "\n"
        out[f"{md}/placement.csv"] = placement_csv(labels, missions, names)
        out[f"{md}/FIELD.md"] = field_md(
            FieldSheet(
                firmware,
                fwp,
                tuple(labels),
                tuple(missions),
                tuple(names),
                scenario,
                meta.get("verification", {}),
                start_time_s,
                scenario.get("jerk_mps3") is not None,
                t_end - t_start,
                f"{firmware}.params" if smooth and fw.params else None,
                tuple(warnings),
                tuple(uav_label(i, n) for i in (ups if smooth else [])),
            )
        )
    if "kml" in formats:
        title = f"formation4d: {scenario.get('name') or plan_dir.name}"
        out["export/fleet.kml"] = kml_text(geo, title)
    if "skybrush" in formats:
        show = wps if motion.trajectory is None else show_samples(motion.trajectory, t_start, t_end)
        out["export/skybrush.zip"] = skybrush_zip_bytes(show, stages, t_start, t_end)
    if "csv" in formats:
        out["export/fleet.csv"] = fleet_csv_text(wps, geo, org.alt_m)
    if "crazyswarm" in formats:
        if motion.trajectory is None:
            raise InputError(
                f"{plan_dir}: --format crazyswarm needs the exact motion (segments.csv); this folder has "
                "only trajectories.csv"
            )
        out.update(crazyswarm_files(motion.trajectory, scenario, scenario.get("name") or plan_dir.name))
    if "vviz" in formats:
        out.update(vviz_files(motion.trajectory, wps, scenario.get("name") or plan_dir.name, org))
    return out


def export_notes(files: dict) -> list:
    """The lines an export prints about what it wrote: the firmware's warnings (``missions.json``) and the
    Finale 3D file's figures (``vviz.json``)."""
    notes = []
    for rel, content in files.items():
        if rel.endswith("/missions.json"):  # what the firmware will do that the plan does not say
            notes += [f"{rel.rsplit('/', 1)[0]}: {w}" for w in json.loads(content).get("warnings", [])]
        elif rel == VVIZ_REPORT:
            notes.append(report_note(content))
    return notes


def _mission_subdir(fmt: str) -> str:
    return "qgc" if fmt == "plan" else "wpl"


def export_update(src_dir, origin=None, formats=FORMATS, firmware: str = "px4", start_time_s=None):
    """What one ``export`` adds to the plan folder whose current files are in ``src_dir``: ``(files, drop, notes)``
    for :func:`~formation4d.files.write_outputs` (``merge=("export",)``, ``drop``) and the lines to print.

    Exports add up: only the files written now are replaced, plus -- for a mission export -- that firmware's
    folder as a whole (``drop``), so that no mission file of another encoding stays beside the new
    ``missions.json``. The firmware's other mission format already there is kept (rebuilt, byte for byte the
    same) when its missions are the same (equal ``missions.json``); else it is dropped and a note says so."""
    src_dir = Path(src_dir)
    formats = parse_formats(formats)
    _, note = resolve_origin(src_dir, origin)
    notes = [note] if note else []
    files = build_exports(src_dir, origin=origin, formats=formats, firmware=firmware, start_time_s=start_time_s)
    notes += export_notes(files)
    drop = ()
    md = mission_dir(firmware)
    if set(formats) & set(MISSION_FORMATS):
        drop = (md + "/",)
        others = [f for f in MISSION_FORMATS if f not in formats and (src_dir / md / _mission_subdir(f)).is_dir()]
        old = src_dir / md / "missions.json"
        if others:
            same = old.is_file() and old.read_text(encoding="utf-8") == files.get(f"{md}/missions.json")
            if same:
                files = build_exports(
                    src_dir,
                    origin=origin,
                    formats=tuple(formats) + tuple(others),
                    firmware=firmware,
                    start_time_s=start_time_s,
                )
            else:
                for f in others:
                    notes.append(
                        f"{md}/{_mission_subdir(f)} removed: its missions were encoded differently (origin "
                        f"or start time); export --format {f} --firmware {firmware} again for them"
                    )
    return files, drop, notes


def write_exports(plan_dir, origin=None, formats=FORMATS, firmware: str = "px4", start_time_s=None) -> list:
    """Build the exports of ``plan_dir`` and add them to ``plan_dir/export/`` (all or nothing;
    :func:`export_update`)."""
    files, drop, _ = export_update(
        plan_dir, origin=origin, formats=formats, firmware=firmware, start_time_s=start_time_s
    )
    return write_outputs(plan_dir, files, merge=("export",), drop=drop)
