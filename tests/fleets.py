"""Small formation sets shared by several test modules (imported as ``fleets``, like ``replay_model``)."""

from __future__ import annotations

import formation4d as f4d


def six_uav_forms(start_altitude_m: float = 15.0):
    """Six UAVs: a grid, a circle and a line (the grid at ``start_altitude_m``; 0 = a show that starts on the
    ground)."""
    return [
        f4d.grid(6, spacing_m=8, altitude_m=start_altitude_m),
        f4d.circle(6, radius_m=14, center_m=(10, 5), altitude_m=20),
        f4d.line(6, spacing_m=7, center_m=(-5, 20), altitude_m=15),
    ]
