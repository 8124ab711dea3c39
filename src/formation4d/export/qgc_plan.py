"""QGroundControl ``.plan`` files (JSON), one per UAV.

Layout as QGroundControl writes it and its loader requires (PlanMasterController::loadFromFile,
MissionController::_loadJsonMissionFileV2, MissionItem::load, GeoFenceController::load,
RallyPointController::load in mavlink/qgroundcontrol ``src/MissionManager``; docs.qgroundcontrol.com
"Plan File Format"): ``fileType`` "Plan", ``version`` 1, ``groundStation``; ``mission`` version 2 with
``firmwareType`` (12 = PX4, 3 = ArduPilot), ``vehicleType`` (2 = quadrotor), ``cruiseSpeed``, ``hoverSpeed``,
``plannedHomePosition`` [lat, lon, alt AMSL] and ``items`` of type "SimpleItem" (``autoContinue``, ``command``,
``doJumpId``, ``frame``, ``params`` [7]; position items also ``AltitudeMode`` 1 = relative, ``Altitude``,
``AMSLAltAboveTerrain``); ``geoFence`` version 2 and ``rallyPoints`` version 2, both empty but present, since
QGroundControl and MAVSDK refuse a plan without them.
"""

from __future__ import annotations

import json
import math

from ..missions.encoder import Mission
from ..missions.facts import MAV

__all__ = ["plan_json_text", "FIRMWARE_TYPE"]

FIRMWARE_TYPE = {"px4": MAV.AUTOPILOT_PX4, "ardupilot": MAV.AUTOPILOT_ARDUPILOTMEGA}
_ALTITUDE_MODE_RELATIVE = 1  # QGroundControlQmlGlobal::AltitudeModeRelative


def _num(v: float):
    return None if not math.isfinite(v) else (int(v) if float(v).is_integer() and abs(v) < 2**53 else float(v))


def plan_json_text(mission: Mission, firmware: str, cruise_speed_mps: float, hover_speed_mps: float) -> str:
    """The ``.plan`` text for one UAV's :class:`~formation4d.missions.encoder.Mission`."""
    items = []
    for k, it in enumerate(mission.items):
        d = {
            "autoContinue": bool(it.autocontinue),
            "command": it.command,
            "doJumpId": k + 1,
            "frame": it.frame,
            "params": [_num(v) for v in it.params],
            "type": "SimpleItem",
        }
        if it.command in (MAV.CMD_NAV_WAYPOINT, MAV.CMD_NAV_TAKEOFF):
            d["AMSLAltAboveTerrain"] = None
            d["Altitude"] = _num(it.params[6])
            d["AltitudeMode"] = _ALTITUDE_MODE_RELATIVE
        items.append(d)
    doc = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": _num(cruise_speed_mps),
            "firmwareType": FIRMWARE_TYPE[firmware],
            "globalPlanAltitudeMode": _ALTITUDE_MODE_RELATIVE,
            "hoverSpeed": _num(hover_speed_mps),
            "items": items,
            "plannedHomePosition": [mission.home[0], mission.home[1], mission.home[2]],
            "vehicleType": MAV.TYPE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    return json.dumps(doc, indent=4, allow_nan=False) + "\n"
