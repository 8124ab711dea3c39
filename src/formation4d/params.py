"""Physical limits of one mission, in one place (SI units: metres, seconds)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import InputError

__all__ = ["Limits", "DEFAULT_SPEED_MPS", "DEFAULT_CLIMB_SPEED_MPS"]

DEFAULT_SPEED_MPS = 5.0
DEFAULT_CLIMB_SPEED_MPS = 2.5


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

    def __post_init__(self):
        for name in ("safe_distance_m", "speed_mps", "climb_speed_mps"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive finite number, got {value!r}")
        if self.layer_spacing_m is not None:
            v = self.layer_spacing_m
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise InputError(f"layer_spacing_m must be a finite number, got {v!r}")
            if v < self.safe_distance_m:
                raise InputError(
                    f"layer_spacing_m must be at least the safe distance ({self.safe_distance_m:g} m), got {v:g} m"
                )

    @property
    def layer_height_m(self) -> float:
        """The height of one altitude layer (``layer_spacing_m`` or the safe distance)."""
        return float(self.safe_distance_m if self.layer_spacing_m is None else self.layer_spacing_m)

    @property
    def t_safe_s(self) -> float:
        """The paper's t_safe: the time to climb one layer at the vertical speed limit."""
        return self.layer_height_m / self.climb_speed_mps
