"""One UAV's trajectory as a MAVLink waypoint mission (shared by the ``.plan`` and ``.waypoints`` writers).

Items, in order:

1. ``MAV_CMD_NAV_TAKEOFF`` (22) to the altitude of the UAV's first waypoint, at its first position.
2. ``MAV_CMD_NAV_WAYPOINT`` (16) at the first waypoint. If the UAV waits there before it first moves, the wait
   is the waypoint's hold time (param1).
3. Per moving leg: ``MAV_CMD_DO_CHANGE_SPEED`` (178) so that the leg takes its planned time -- climb (speed type 2)
   or descent (3) speed for the vertical part, then ground speed (1) for the horizontal part, the last so a
   firmware that ignores the speed type is left with the horizontal one -- then a ``NAV_WAYPOINT`` at the leg's
   end. A leg where the UAV stays put becomes the hold time of the waypoint before it.

ArduPilot reads the hold time as whole seconds, so for ``firmware="ardupilot"`` hold times are rounded *up*
(the UAV waits a little longer, never less: it still leaves only after the others it waits for have passed);
:attr:`Mission.added_delay_s` is the total added. All positions use ``MAV_FRAME_GLOBAL_RELATIVE_ALT`` (3):
latitude, longitude and metres above home, home being at the origin's altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .geodetic import Origin, enu_to_geodetic

__all__ = ["MissionItem", "Mission", "build_mission", "FIRMWARES", "MAV", "MOVE_EPS_M"]

FIRMWARES = ("px4", "ardupilot")


class MAV:
    """The MAVLink enum values used (common.xml)."""

    CMD_NAV_WAYPOINT = 16
    CMD_NAV_TAKEOFF = 22
    CMD_DO_CHANGE_SPEED = 178
    FRAME_GLOBAL = 0
    FRAME_MISSION = 2
    FRAME_GLOBAL_RELATIVE_ALT = 3
    SPEED_TYPE_GROUNDSPEED = 1
    SPEED_TYPE_CLIMB_SPEED = 2
    SPEED_TYPE_DESCENT_SPEED = 3
    AUTOPILOT_ARDUPILOTMEGA = 3
    AUTOPILOT_PX4 = 12
    TYPE_QUADROTOR = 2


MOVE_EPS_M = 1e-6
"""A leg shorter than this (metres) is a wait, not a move."""


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink mission item: ``params`` are param1..param7 (x = latitude, y = longitude, z = altitude)."""

    command: int
    frame: int
    params: tuple
    autocontinue: bool = True


@dataclass(frozen=True)
class Mission:
    """A UAV's mission: ``home`` = (lat_deg, lon_deg, alt_m AMSL) and the items after home."""

    home: tuple
    items: tuple
    added_delay_s: float
    """Seconds of hold time added by rounding up to whole seconds (ArduPilot), summed over the mission."""


def _hold(seconds: float, firmware: str) -> float:
    if firmware == "ardupilot":
        return float(math.ceil(round(seconds, 6)))
    return float(seconds)


def build_mission(t_s, xyz_m, origin: Origin, firmware: str = "px4", t_start_s: float = 0.0) -> Mission:
    """The mission for one UAV's waypoints ``t_s`` (K,), ``xyz_m`` (K, 3); mission time zero is ``t_start_s``."""
    if firmware not in FIRMWARES:
        raise InputError(f"firmware: expected one of {', '.join(FIRMWARES)}, got {firmware!r}")
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(xyz_m, dtype=float)
    lat, lon, alt = enu_to_geodetic(p, origin)
    home_lat, home_lon, _ = enu_to_geodetic(np.array([p[0, 0], p[0, 1], 0.0]), origin)
    home = (float(home_lat), float(home_lon), float(origin.alt_m))

    def wp(k, hold):
        return [MAV.CMD_NAV_WAYPOINT, MAV.FRAME_GLOBAL_RELATIVE_ALT,
                [hold, 0.0, 0.0, 0.0, float(lat[k]), float(lon[k]), float(alt[k])]]

    def speed(kind, v):
        return [MAV.CMD_DO_CHANGE_SPEED, MAV.FRAME_MISSION, [float(kind), float(v), -1.0, 0.0, 0.0, 0.0, 0.0]]

    items = [[MAV.CMD_NAV_TAKEOFF, MAV.FRAME_GLOBAL_RELATIVE_ALT,
              [0.0, 0.0, 0.0, 0.0, float(lat[0]), float(lon[0]), float(alt[0])]]]
    holds = [max(0.0, float(t[0] - t_start_s))]  # planned hold of the latest waypoint
    items.append(wp(0, 0.0))
    last_wp = len(items) - 1
    for k in range(1, len(t)):
        dt = float(t[k] - t[k - 1])
        d = p[k] - p[k - 1]
        dh = math.hypot(d[0], d[1])
        dz = float(d[2])
        if dh < MOVE_EPS_M and abs(dz) < MOVE_EPS_M:
            holds[-1] += dt
            continue
        if abs(dz) >= MOVE_EPS_M:
            kind = MAV.SPEED_TYPE_CLIMB_SPEED if dz > 0 else MAV.SPEED_TYPE_DESCENT_SPEED
            items.append(speed(kind, abs(dz) / dt))
        if dh >= MOVE_EPS_M:
            items.append(speed(MAV.SPEED_TYPE_GROUNDSPEED, dh / dt))
        items.append(wp(k, 0.0))
        holds.append(0.0)
        last_wp_k = len(items) - 1
        items[last_wp][2][0] = _hold(holds[-2], firmware)
        last_wp = last_wp_k
    items[last_wp][2][0] = _hold(holds[-1], firmware)
    added = sum(_hold(h, firmware) - h for h in holds)
    return Mission(home, tuple(MissionItem(c, f, tuple(pr)) for c, f, pr in items), float(added))
