"""``fleet.csv``: every UAV's waypoints in one table, local and geodetic.

Columns: ``uav`` (1-based), ``t_s``, ``x_m``, ``y_m``, ``z_m`` (as in ``trajectories.csv``), ``lat_deg``,
``lon_deg`` (WGS84, 9 decimals), ``rel_alt_m`` (metres above home = the origin's altitude) and ``amsl_alt_m``.
"""

from __future__ import annotations

import io
import math


def _fmt(v: float) -> str:
    return f"{v:.9f}".rstrip("0").rstrip(".") if math.isfinite(v) else str(v)


__all__ = ["FLEET_HEADER", "fleet_csv_text"]

FLEET_HEADER = ("uav", "t_s", "x_m", "y_m", "z_m", "lat_deg", "lon_deg", "rel_alt_m", "amsl_alt_m")


def fleet_csv_text(waypoints, geo, origin_alt_m: float) -> str:
    """``waypoints`` per-UAV ``(t_s, xyz_m)``; ``geo`` per-UAV ``(t_s, lat_deg, lon_deg, rel_alt_m)``."""
    buf = io.StringIO()
    buf.write(",".join(FLEET_HEADER) + "\n")
    for i, ((t, p), (_, lat, lon, alt)) in enumerate(zip(waypoints, geo)):
        for k in range(len(t)):
            buf.write(
                f"{i + 1},{_fmt(t[k])},{_fmt(p[k][0])},{_fmt(p[k][1])},{_fmt(p[k][2])},"
                f"{lat[k]:.9f},{lon[k]:.9f},{alt[k]:.6f},{alt[k] + origin_alt_m:.6f}\n"
            )
    return buf.getvalue()
