"""MAVLink plain-text missions, ``QGC WPL 110`` (mavlink.io "File Formats"; Mission Planner's ``.waypoints``).

First line ``QGC WPL 110``; then one line per item, 12 tab-separated fields: INDEX, CURRENT WP, COORD FRAME,
COMMAND, PARAM1..PARAM4, PARAM5/X/LATITUDE, PARAM6/Y/LONGITUDE, PARAM7/Z/ALTITUDE, AUTOCONTINUE. Line 0 is home
(frame 0 = absolute altitude AMSL), as ArduPilot and Mission Planner expect; QGroundControl reads a 110 file's
line 0 as the planned home position. Latitude and longitude carry 8 decimals (about 1 mm).
"""

from __future__ import annotations

from ..missions.encoder import Mission
from ..missions.facts import MAV

__all__ = ["wpl_text"]


def _f(v: float) -> str:
    s = f"{v:.9f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _line(seq: int, current: int, frame: int, command: int, params, autocontinue: bool) -> str:
    p = list(params)
    fields = [str(seq), str(current), str(frame), str(command)] + [_f(v) for v in p[:4]]
    fields += [f"{p[4]:.8f}", f"{p[5]:.8f}", f"{p[6]:.6f}", "1" if autocontinue else "0"]
    return "\t".join(fields)


def wpl_text(mission: Mission) -> str:
    """The ``.waypoints`` text for one UAV's mission (home on line 0)."""
    lat, lon, alt = mission.home
    lines = ["QGC WPL 110", _line(0, 1, MAV.FRAME_GLOBAL, MAV.CMD_NAV_WAYPOINT, (0, 0, 0, 0, lat, lon, alt), True)]
    for k, it in enumerate(mission.items):
        lines.append(_line(k + 1, 0, it.frame, it.command, it.params, it.autocontinue))
    return "\n".join(lines) + "\n"
