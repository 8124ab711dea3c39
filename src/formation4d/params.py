"""Physical limits of one mission, in one place (SI units: metres, seconds)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import InputError

__all__ = ["Limits", "DEFAULT_SPEED_MPS", "DEFAULT_CLIMB_SPEED_MPS", "DEFAULT_ACCEL_MPS2",
           "DEFAULT_CLIMB_ACCEL_MPS2"]

DEFAULT_SPEED_MPS = 5.0
DEFAULT_CLIMB_SPEED_MPS = 2.5
DEFAULT_ACCEL_MPS2 = 3.0
"""Horizontal acceleration limit: what show planners keep (Skybrush Studio warns above 4 m/s^2)."""
DEFAULT_CLIMB_ACCEL_MPS2 = 2.0
"""Vertical acceleration limit."""


@dataclass(frozen=True)
class Limits:
    """Safety distance and speed limits shared by planner and verifier."""

    safe_distance_m: float
    """No two UAVs may ever be closer than this (centre to centre)."""
    speed_mps: float = DEFAULT_SPEED_MPS
    """Horizontal (cruise) speed limit."""
    climb_speed_mps: float = DEFAULT_CLIMB_SPEED_MPS
    """Vertical speed limit, climbing and descending."""
    layer_spacing_m: float | None = None
    """Height between altitude layers; ``None`` means the safe distance (the paper's choice)."""
    min_altitude_m: float = 0.0
    """No layer takes a UAV below this height (z of the local frame; 0 = the origin's ground level)."""
    accel_mps2: float = DEFAULT_ACCEL_MPS2
    """Horizontal acceleration limit; ``inf`` = the idealised constant-speed timing (velocity jumps at corners)."""
    climb_accel_mps2: float = DEFAULT_CLIMB_ACCEL_MPS2
    """Vertical acceleration limit (``inf`` together with ``accel_mps2``)."""
    jerk_mps3: float | None = None
    """Jerk limit (horizontal and vertical each), or ``None`` for none (trapezoidal speed profiles)."""
    vertical_safe_distance_m: float | None = None
    """The safety zone's vertical half-height (downwash): two UAVs are separated when (dxy / d)^2 + (dz / DZ)^2
    >= 1. ``None`` = the safe distance (a sphere)."""

    def __post_init__(self):
        for name in ("safe_distance_m", "speed_mps", "climb_speed_mps"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive finite number, got {value!r}")
        for name in ("accel_mps2", "climb_accel_mps2", "jerk_mps3"):
            value = getattr(self, name)
            if value is None and name == "jerk_mps3":
                continue
            if not (isinstance(value, (int, float)) and not math.isnan(value) and value > 0):
                raise InputError(f"{name} must be a positive number or inf, got {value!r}")
        v = self.vertical_safe_distance_m
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InputError(f"vertical_safe_distance_m must be a positive finite number, got {v!r}")
        if v is not None and v == self.safe_distance_m:
            object.__setattr__(self, "vertical_safe_distance_m", None)
        if math.isinf(self.accel_mps2) != math.isinf(self.climb_accel_mps2):
            raise InputError("accel_mps2 and climb_accel_mps2 must both be finite (smooth time law) or both inf "
                             f"(idealised timing), got {self.accel_mps2:g} and {self.climb_accel_mps2:g}")
        if self.jerk_mps3 is not None and math.isinf(self.jerk_mps3):
            object.__setattr__(self, "jerk_mps3", None)
        if self.jerk_mps3 is not None and math.isinf(self.accel_mps2):
            raise InputError("a jerk limit needs finite acceleration limits (accel_mps2 is inf)")
        if self.layer_spacing_m is not None:
            v = self.layer_spacing_m
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise InputError(f"layer_spacing_m must be a finite number, got {v!r}")
            floor = self.vertical_safe_m
            if v < floor - 1e-12:
                what = "the safe distance" if self.vertical_safe_distance_m is None else "the vertical safe distance"
                raise InputError(f"layer_spacing_m must be at least {what} ({floor:g} m), got {v:g} m")

    @property
    def smooth(self) -> bool:
        """True when the acceleration limits are finite: plans get the smooth, acceleration-limited time law."""
        return math.isfinite(self.accel_mps2)

    @property
    def vertical_scale(self) -> float:
        """d / DZ: scaling z by it makes the safety zone a sphere of radius d."""
        return 1.0 if self.vertical_safe_distance_m is None else self.safe_distance_m / self.vertical_safe_distance_m

    def scaled(self) -> "Limits":
        """These limits in the scaled frame (z x d / DZ) where the zone is a sphere: vertical speed, acceleration,
        layer spacing and floor scaled alike (the same motion, measured in scaled metres). Identity for a sphere."""
        k = self.vertical_scale
        if k == 1.0:
            return self
        from dataclasses import replace

        return replace(self, climb_speed_mps=self.climb_speed_mps * k, climb_accel_mps2=self.climb_accel_mps2 * k,
                       layer_spacing_m=None if self.layer_spacing_m is None else self.layer_spacing_m * k,
                       min_altitude_m=self.min_altitude_m * k, vertical_safe_distance_m=None)

    @property
    def layer_height_m(self) -> float:
        """The height of one altitude layer (``layer_spacing_m``, else the vertical safe distance)."""
        return float(self.vertical_safe_m if self.layer_spacing_m is None else self.layer_spacing_m)

    @property
    def vertical_safe_m(self) -> float:
        """The zone's vertical half-height: ``vertical_safe_distance_m`` or the safe distance."""
        return float(self.safe_distance_m if self.vertical_safe_distance_m is None else self.vertical_safe_distance_m)

    @property
    def t_safe_s(self) -> float:
        """The paper's t_safe: the time to climb one layer at the vertical speed limit."""
        return self.layer_height_m / self.climb_speed_mps
