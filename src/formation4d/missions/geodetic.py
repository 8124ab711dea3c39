"""Placing the local east-north-up frame on the Earth (WGS84, via pymap3d).

The plan's positions are metres east (x), north (y) and up (z) of a local origin. An :class:`Origin` puts that
origin at a latitude, longitude and altitude (metres above mean sea level, as QGroundControl and the autopilots
use for home). :func:`enu_to_geodetic` is pymap3d's exact ``enu2geodetic`` (the ENU frame is the tangent plane
at the origin); the altitude it returns is given *relative to the origin's altitude*, which is what
``MAV_FRAME_GLOBAL_RELATIVE_ALT`` and KML's ``relativeToGround`` expect when home is at the origin's altitude.

Relative altitude equals ``z`` up to the Earth's curvature under the tangent plane, ``r**2 / (2 * 6371 km)`` at a
horizontal distance ``r`` from the origin: under 1 cm within 357 m, 7.8 cm at 1 km.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["Origin", "DEFAULT_ORIGIN", "as_origin", "enu_to_geodetic", "geodetic_to_enu"]


@dataclass(frozen=True)
class Origin:
    """Geodetic position of the local frame's origin (x = y = z = 0)."""

    lat_deg: float
    """WGS84 latitude, degrees north."""
    lon_deg: float
    """WGS84 longitude, degrees east."""
    alt_m: float = 0.0
    """Altitude of the origin (and of every UAV's home), metres above mean sea level."""


DEFAULT_ORIGIN = Origin(47.397742, 8.545594, 488.0)
"""PX4's simulator home (Zurich, Irchel park): exports load and fly in PX4 SITL without an ``--origin``."""


def as_origin(origin) -> Origin:
    """An :class:`Origin` from ``None`` (the default), an Origin, or ``(lat_deg, lon_deg[, alt_m])``."""
    if origin is None:
        return DEFAULT_ORIGIN
    if isinstance(origin, Origin):
        vals = (origin.lat_deg, origin.lon_deg, origin.alt_m)
    else:
        try:
            vals = tuple(float(v) for v in origin)
        except (TypeError, ValueError):
            raise InputError(f"origin: expected (lat_deg, lon_deg[, alt_m]), got {origin!r}") from None
        if len(vals) == 2:
            vals = vals + (0.0,)
        if len(vals) != 3:
            raise InputError(f"origin: expected (lat_deg, lon_deg[, alt_m]), got {len(vals)} values")
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"origin: values must be finite numbers, got {vals!r}")
    if not (-90 <= vals[0] <= 90 and -180 <= vals[1] <= 180):
        raise InputError(
            f"origin: latitude must be within [-90, 90] and longitude within [-180, 180], got {vals[0]:g}, {vals[1]:g}"
        )
    return Origin(*vals)


def enu_to_geodetic(xyz_m, origin: Origin):
    """``(lat_deg, lon_deg, rel_alt_m)`` arrays for local ENU points ``xyz_m`` (..., 3); ``rel_alt_m`` is metres
    above the origin's altitude."""
    p = np.asarray(xyz_m, dtype=float)
    import pymap3d  # the export extra; imported only when converting

    lat, lon, h = pymap3d.enu2geodetic(p[..., 0], p[..., 1], p[..., 2], origin.lat_deg, origin.lon_deg, origin.alt_m)
    return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float), np.asarray(h, dtype=float) - origin.alt_m


def geodetic_to_enu(lat_deg, lon_deg, rel_alt_m, origin: Origin) -> np.ndarray:
    """Inverse of :func:`enu_to_geodetic`: local ENU metres (..., 3)."""
    import pymap3d

    e, n, u = pymap3d.geodetic2enu(
        np.asarray(lat_deg, float),
        np.asarray(lon_deg, float),
        np.asarray(rel_alt_m, float) + origin.alt_m,
        origin.lat_deg,
        origin.lon_deg,
        origin.alt_m,
    )
    return np.stack([np.asarray(e, float), np.asarray(n, float), np.asarray(u, float)], axis=-1)
