"""The field checklist written with every mission export: ``export/<firmware>/FIELD.md`` (what an operator does,
in order) and ``export/<firmware>/placement.csv`` (where each drone stands).

Firmware behaviour the checklist states, with its source (repository paths relative to PX4/PX4-Autopilot and
ArduPilot/ardupilot):

* **Starting the fleet.** PX4: ``MAV_CMD_MISSION_START`` switches to Mission mode *and arms*
  (``src/modules/commander/Commander.cpp``, ``VEHICLE_CMD_MISSION_START``: ``_user_mode_intention.change(
  NAVIGATION_STATE_AUTO_MISSION)`` then ``arm(arm_disarm_reason_t::mission_start)``). ArduPilot Copter:
  ``MAV_CMD_MISSION_START`` sets AUTO and starts the mission (``ArduCopter/GCS_Mavlink.cpp``
  ``handle_MAV_CMD_MISSION_START``: ``set_mode(AUTO)``, ``set_auto_armed(true)``, ``mission.start_or_resume()``);
  the vehicle must be armed first, and AUTO is refused to an armed landed copter whose mission does not start with
  a take-off (``ModeAuto::init``, "Auto: Missing Takeoff Cmd") -- ours always do. QGroundControl's multi-vehicle
  view offers Arm and Start Mission per connected vehicle (qgc-user-guide, Multi-Vehicle View); every vehicle
  needs its own MAVLink system id (``MAV_SYS_ID`` / ``SYSID_THISMAV``).
* **Take-off.** A landed PX4 takes off to at least ``MIS_TAKEOFF_ALT`` above the ground even if the first waypoint
  is lower (``src/modules/navigator/mission.cpp`` ``Mission::calculate_takeoff_altitude``); ArduPilot to at least
  1 m above a landed vehicle (``ArduCopter/mode_auto.cpp`` ``ModeAuto::takeoff_start``: ``alt_target_min_cm =
  current_alt_cm + (land_complete ? 100 : 0)``). A plan that starts on the ground plans its take-off at least
  that high (:mod:`formation4d.avoidance.ground`), and the missions fly it; speeds and the landing:
  :attr:`formation4d.missions.facts.Firmware.ground_params`.
* **The end.** A mission that ends with NAV_LAND lands (:attr:`formation4d.missions.facts.Firmware.ground_params`).
  ArduPilot Copter: at the mission's end a copter in the air loiters where it is (LAND if loiter cannot start), a
  landed one disarms (``ModeAuto::exit_mission``). PX4's behaviour after the last item of a mission that does
  not land is not modelled or checked here.
* **A late start with --start-time** (ArduPilot): the first gate is a NAV_DELAY to a UTC time of day; reached after
  that time it waits until the same time the next day (``AP_RTC::get_time_utc``, :mod:`formation4d.missions.facts`
  Clocks).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass

import numpy as np

from ..missions.facts import MAV, MISSION_HEADING_DEG, FirmwareParams
from ..missions.model import MissionLeg, leg_profiles

__all__ = ["PLACEMENT_HEADER", "placement_csv", "takeoff_s", "ground_notes", "FieldSheet", "field_md"]

PLACEMENT_HEADER = ("uav", "mission_plan", "mission_waypoints", "lat_deg", "lon_deg", "rel_alt_m", "heading_deg")


def _first_waypoint(mission):
    for it in mission.items:
        if it.command == MAV.CMD_NAV_WAYPOINT:
            return it.params[4], it.params[5], it.params[6]
    return mission.home[0], mission.home[1], 0.0


def placement_csv(labels, missions, files) -> str:
    """Per drone: its mission file(s) (``files[i]`` = (plan or "", waypoints or "")), where it stands (the first
    waypoint's latitude and longitude: the take-off is vertical above it) and the heading it faces."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(PLACEMENT_HEADER)
    for k, m, (fp, fw_) in zip(labels, missions, files):
        lat, lon, alt = _first_waypoint(m)
        w.writerow([k, fp, fw_, f"{lat:.8f}", f"{lon:.8f}", f"{alt:.3f}", f"{MISSION_HEADING_DEG:g}"])
    return buf.getvalue()


def _uav_list(labels) -> str:
    return ", ".join(labels) if len(labels) <= 6 else f"{', '.join(labels[:5])} and {len(labels) - 5} more"


def _lands(mission) -> bool:
    return any(it.command == MAV.CMD_NAV_LAND for it in mission.items)


def _takes_off(mission) -> bool:
    """The mission's take-off is the plan's: NAV_TAKEOFF to the first waypoint, not below the minimum."""
    return bool(mission.items) and mission.items[0].command == MAV.CMD_NAV_TAKEOFF


def ground_notes(firmware: str, labels, missions, final_alts_m) -> list:
    """What a ground start or a ground end does that the plan does not say (one line each) -- only where the
    missions do not fly the plan's take-off and landing (:mod:`formation4d.avoidance.ground`; with UTC gates, or
    a plan made before them): a first waypoint below the firmware's take-off minimum
    (:attr:`~formation4d.missions.facts.Firmware.takeoff_min_m`) makes the drone climb above it and fly back down
    before the show; a last waypoint on the ground is a waypoint, not a landing (a mission that ends with
    NAV_LAND lands)."""
    from ..missions.facts import firmware as firmware_rules

    rules = firmware_rules(firmware)
    name = "PX4" if firmware == "px4" else "ArduPilot"
    param = "MIS_TAKEOFF_ALT, Mission::calculate_takeoff_altitude" if firmware == "px4" else "ModeAuto::takeoff_start"
    low = [
        (k, _first_waypoint(m)[2])
        for k, m in zip(labels, missions)
        if _first_waypoint(m)[2] < rules.takeoff_min_m - 1e-6
    ]
    out = []
    if low:
        lo = min(a for _, a in low)
        lo = round(lo, 1) + 0.0  # no "-0.0"
        out.append(
            f"UAV {_uav_list([k for k, _ in low])}: the first waypoint is {lo:.1f} m above home, below "
            f"{name}'s take-off minimum {rules.takeoff_min_m:g} m ({param}): each climbs to "
            f"{rules.takeoff_min_m:g} m and flies back down to it before the show, which the plan does not "
            f"include; start the plan's first formation at least {rules.takeoff_min_m:g} m up (the "
            "take-off then climbs straight to it)"
        )
    ground = [k for k, z, m in zip(labels, final_alts_m, missions) if z < 0.5 and not _lands(m)]
    if ground:
        out.append(
            f"UAV {_uav_list(ground)}: the last waypoint is on the ground, a waypoint and not a landing "
            "(no NAV_LAND is written): land and disarm them from the ground station"
        )
    return out


def takeoff_s(height_m: float, fw: FirmwareParams) -> float:
    """The time a vertical climb of ``height_m`` from rest to rest takes under ``fw``'s limits (the flight model,
    :mod:`formation4d.missions.model`): how long the take-off lasts before the mission's first waypoint."""
    if height_m <= 0:
        return 0.0
    delta = np.array([0.0, 0.0, float(height_m)])
    leg = MissionLeg(tuple(delta), fw.cruise_mps, fw.up_mps, fw.down_mps, 0.0)
    return float(max((pr.duration_s for pr, _ in leg_profiles(delta, leg, fw)), default=0.0))


@dataclass(frozen=True)
class FieldSheet:
    """What one firmware's checklist is written from."""

    firmware: str
    fw: FirmwareParams
    labels: tuple
    """The UAV labels (``01`` ...)."""
    missions: tuple
    files: tuple
    """Per UAV ``(plan file or "", waypoints file or "")``, relative to ``export/<firmware>/``."""
    scenario: dict
    verification: dict
    start_time_s: float | None
    jerk_given: bool
    duration_s: float
    params_file: str | None
    warnings: tuple = ()
    """:func:`ground_notes`, shown first."""
    takeoff_uavs: tuple = ()
    """The UAVs (labels) whose missions fly the plan's take-off from mission time 0."""


def field_md(sheet: FieldSheet) -> str:
    """The checklist text (module docstring for the facts it states)."""
    firmware, fw, labels, missions, files = sheet.firmware, sheet.fw, sheet.labels, sheet.missions, sheet.files
    scenario, verification, start_time_s = sheet.scenario, sheet.verification, sheet.start_time_s
    jerk_given, duration_s, params_file, warnings = (
        sheet.jerk_given,
        sheet.duration_s,
        sheet.params_file,
        sheet.warnings,
    )
    n = len(missions)
    alts = [_first_waypoint(m)[2] for m in missions]
    climb_s = max(takeoff_s(a, fw) for a in alts) if alts else 0.0
    flown = bool(sheet.takeoff_uavs)  # the take-off is the plan's first motion, flown from mission time 0
    landing = [k for k, m in zip(labels, missions) if _lands(m)]
    name = "PX4" if firmware == "px4" else "ArduPilot Copter"
    L = [
        f"# Field checklist: {n} drones, {name}",
        "",
        "Written by `formation4d export` with the missions beside it; `placement.csv` holds the table below.",
        "",
    ]
    if warnings:
        L += ["## Read first", ""] + [f"- **{w}**" for w in warnings] + [""]
    L += [
        "## 1. Place the drones",
        "",
        "Each drone stands under its first waypoint (the take-off is vertical), nose to the heading given "
        f"({MISSION_HEADING_DEG:g} deg = north).",
        "",
        "| UAV | mission file | latitude | longitude | first altitude (m) | heading (deg) |",
        "|---|---|---|---|---|---|",
    ]
    for k, m, (fp, fw_) in zip(labels, missions, files):
        lat, lon, alt = _first_waypoint(m)
        L.append(
            f"| {k} | {' / '.join(f for f in (fp, fw_) if f)} | {lat:.8f} | {lon:.8f} | {alt:.2f} | "
            f"{MISSION_HEADING_DEG:g} |"
        )
    L += ["", "## 2. Load the parameters on every vehicle", ""]
    if params_file:
        jerk = [v for p, v in fw.params if p in ("MPC_JERK_AUTO", "WPNAV_JERK")]
        L.append(
            f"Load `{params_file}` on **every** vehicle (QGroundControl: Vehicle Setup > Parameters > Tools > "
            "Load from file; Mission Planner: Config > Full Parameter List > Load from file). It sets the "
            "speed, acceleration and jerk limits the plan was verified with and a constant heading."
        )
        if not jerk_given and jerk:
            pname = "MPC_JERK_AUTO" if firmware == "px4" else "WPNAV_JERK"
            L.append(
                f"The plan has no jerk limit (planned without `--jerk`), so the file sets {pname} = "
                f"{jerk[0]:g} m/s^3, the firmware's most aggressive value; plan with `--jerk` for a gentler "
                "one that the plan then respects."
            )
        L.append("Give every vehicle its own MAVLink system id (PX4 `MAV_SYS_ID`, ArduPilot `SYSID_THISMAV`).")
    L += [
        "",
        "## 3. Upload each mission to its drone",
        "",
        "Upload the file named in the table to the drone of that number (QGroundControl Plan view > File > Open, "
        "then Upload; Mission Planner: Flight Plan > Load WP File, then Write WPs).",
        "",
        "## 4. Start the fleet",
        "",
    ]
    if firmware == "px4":
        L.append(
            "Send MAV_CMD_MISSION_START to every vehicle at once (PX4 arms and starts the mission on this one "
            "command; in QGroundControl's multi-vehicle view: Start Mission per vehicle, or a script that "
            "sends the command to all system ids)."
        )
        L.append(
            "PX4 has no time-of-day wait: the missions keep the plan's timing from the moment each one starts, "
            "so start them together; the plan's clearances allow the start spread they were planned with "
            f"(--start-jitter-s {scenario.get('start_jitter_s') or 0:g} s)."
        )
    else:
        L.append(
            "Arm every vehicle (e.g. in GUIDED or LOITER), then send MAV_CMD_MISSION_START to every vehicle "
            "(ArduPilot switches to AUTO and starts the mission; each mission begins with a take-off)."
        )
    if flown:
        who = "every drone" if len(sheet.takeoff_uavs) == n else f"UAV {_uav_list(list(sheet.takeoff_uavs))}"
        L.append(
            f"The take-off is part of the plan: {who} stands on the ground when its mission starts and climbs "
            "straight up (NAV_TAKEOFF, at the plan's vertical speed: the params file sets the take-off speed) to "
            "the altitude of its first waypoint, at least 2.5 m (PX4's MIS_TAKEOFF_ALT default; ArduPilot's "
            "minimum is 1 m), then flies the show. "
            + (
                "Start every mission before the show start: each waits for it on the ground (its first item is a "
                "NAV_DELAY to the start time, before the NAV_TAKEOFF; AP_Mission::starts_with_takeoff_cmd skips "
                "it) and takes off then. "
                if start_time_s is not None
                else "Start all missions together: the mission's start is the plan's start. "
            )
            + "The motors' spool-up before the climb (about a second) is not in the plan; it is alike on every "
            "drone."
        )
    else:
        L.append(
            "Each mission begins with a take-off straight up to its first waypoint's altitude. A landed PX4 "
            "takes off to at least MIS_TAKEOFF_ALT (2.5 m by default) and ArduPilot at least 1 m, even if the "
            "first waypoint is lower."
        )
    if firmware == "ardupilot" and not flown:
        L.append(
            f"The longest climb takes about {climb_s:.1f} s at the loaded vertical limits (an estimate: "
            "formation4d does not model the take-off itself)."
        )
    if start_time_s is not None and len(sheet.takeoff_uavs) == n:  # every start gate before its take-off
        h, rem = divmod(int(round(start_time_s)), 3600)
        lh, lrem = divmod(int((start_time_s - 5.0) % 86400.0), 3600)
        L += [
            "",
            f"Show start (--start-time): {h:02d}:{rem // 60:02d}:{rem % 60:02d} UTC (GPS time). Every mission "
            "waits for that time on the ground, before its take-off.",
            f"**Latest start: {lh:02d}:{lrem // 60:02d}:{lrem % 60:02d} UTC** (the show start minus 5 s for "
            "commands and arming). A drone started after the show start waits until that time on the next "
            "day: disarm it and re-export with a later --start-time.",
        ]
    elif start_time_s is not None:
        h, rem = divmod(int(round(start_time_s)), 3600)
        latest = (start_time_s - climb_s - 5.0) % 86400.0
        lh, lrem = divmod(int(latest), 3600)
        L += [
            "",
            f"Show start (--start-time): {h:02d}:{rem // 60:02d}:{rem % 60:02d} UTC (GPS time). Every mission "
            "takes off, flies to its first waypoint and waits there for that time.",
            f"**Latest start: {lh:02d}:{lrem // 60:02d}:{lrem % 60:02d} UTC** (the show start minus the longest "
            f"take-off, {climb_s:.1f} s, and 5 s for commands and arming). A drone that reaches its first "
            "waypoint after the show start waits there until that time on the next day: land it and re-export "
            "with a later --start-time.",
        ]
    L += ["", "## 5. The end", ""]
    if landing:
        who = "Every drone" if len(landing) == n else f"UAV {_uav_list(landing)}"
        L.append(
            f"The show lasts {duration_s:.1f} s from the missions' start. {who} lands: its mission ends with "
            "NAV_LAND at its ground slot, straight down from the waypoint above it, at the plan's vertical speed "
            "(the params file sets PX4's MPC_LAND_SPEED / ArduPilot's LAND_SPEED to it), and the mission ends when "
            "the firmware detects the landing; the drones touch down at that speed (plan with a lower "
            "--climb-speed for a softer touchdown)."
        )
        if len(landing) < n:
            L.append("The others end in the air at their last waypoint: land them from the ground station.")
    else:
        L.append(
            f"The show lasts {duration_s:.1f} s from the first waypoint. The last item is a waypoint: the missions "
            "do not land the drones."
        )
    if firmware == "ardupilot" and len(landing) < n:
        L.append(
            "ArduPilot loiters at the last waypoint when the mission ends (LAND if it cannot loiter); land "
            "them from the ground station (e.g. LAND or RTL per vehicle, mind the spacing)."
        )
    elif len(landing) < n:
        L.append(
            "PX4's behaviour after the last item is not checked by formation4d: expect it to hold there, and "
            "land the drones from the ground station."
        )
    v = verification or {}
    L += ["", "## 6. What holds", ""]
    if v.get("min_separation_m") is not None:
        L.append(
            f"- Planned minimum separation {v['min_separation_m']:.3f} m (safe distance "
            f"{v.get('safe_distance_m', scenario.get('safe_distance_m'))} m), verified exactly on the plan."
        )
    mg = v.get("margins")
    if mg:
        L.append(f"- {mg.get('statement')}")
    L.append(
        f"- The missions were replayed through formation4d's {name} model (formation4d.missions; limits "
        "from the params file) before writing: they stop at every planned waypoint and leave when the plan "
        "says"
        + (
            "; the take-off and the landing are flown in it as the firmware flies them. Wind and tracking error are "
            "not in that model"
            if flown or landing
            else ". Wind, tracking error and the take-off's own timing are not in that model"
        )
        + "; `formation4d simulate DIR` replays them with start jitter and position error."
    )
    return "\n".join(L) + "\n"
