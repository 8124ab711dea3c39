"""What the verifier reports: the result types of every check (frozen dataclasses, no computation beyond their
own wording)."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["TOLERANCE_M", "SeparationResult", "FormationCheck", "SpeedCheck", "MarginCheck", "VerificationReport"]

TOLERANCE_M = 1e-6
"""Distances and positions are compared with this slack (metres): 1 micrometre of float round-off."""


@dataclass(frozen=True)
class SeparationResult:
    """The exact minimum distance between any two UAVs over the whole timeline."""

    min_distance_m: float
    """Smallest centre-to-centre distance between any two UAVs at any instant (inf for one UAV)."""
    pair: tuple[int, int]
    """The two UAVs (1-based) where it occurs."""
    t_s: float
    """The instant it occurs (the earliest, if it is attained at several)."""
    violations: int
    """Number of distinct pairs that come closer than the safe distance."""
    violating_pairs: tuple = ()
    """Up to 20 violating pairs (1-based) with their distance and instant: ((i, j, d_m, t_s), ...)."""


@dataclass(frozen=True)
class FormationCheck:
    """Whether one formation's slots are all occupied at one instant."""

    index: int
    """The formation's position in the sequence (0 = start)."""
    formed: bool
    t_s: float | None
    """The first grid instant (after the previous formation's) at which every slot holds one UAV."""
    max_error_m: float
    """At that instant (or at the best instant, if none), the largest UAV-to-slot distance."""


@dataclass(frozen=True)
class SpeedCheck:
    """The fastest horizontal and vertical speeds flown (and, for smooth trajectories, the largest
    accelerations, jerks and velocity jumps), against the limits."""

    max_speed_mps: float
    max_climb_speed_mps: float
    speed_limit_mps: float | None
    climb_speed_limit_mps: float | None
    ok: bool
    worst: str
    """Which UAV and leg is the fastest relative to its limit (empty when fine)."""
    max_accel_mps2: float | None = None
    """Largest horizontal acceleration (None: not examined, e.g. a piecewise-linear file)."""
    max_climb_accel_mps2: float | None = None
    """Largest vertical acceleration."""
    max_jerk_mps3: float | None = None
    """Largest jerk (norm of the 3D jerk vector)."""
    max_velocity_jump_mps: float | None = None
    """Largest jump of a UAV's velocity at a breakpoint, start and end included (0 for a smooth trajectory)."""
    accel_limit_mps2: float | None = None
    climb_accel_limit_mps2: float | None = None
    jerk_limit_mps3: float | None = None


@dataclass(frozen=True)
class MarginCheck:
    """Whether the plan keeps the safe distance when every UAV is off by up to ``position_error_m`` in space and
    the UAVs' clocks are up to ``start_jitter_s`` apart (a conservative bound, :func:`timing_margins`)."""

    safe_distance_m: float
    position_error_m: float
    start_jitter_s: float
    worst_m: float
    """The smallest distance any two UAVs can come to under those errors (bound)."""
    pair: tuple[int, int]
    t_s: float
    ok: bool

    def statement(self) -> str:
        """One line: "holds 2 m for position errors up to 0.5 m and timing errors up to 0.3 s ..." or not."""
        safe_distance_m = self.safe_distance_m
        if self.ok:
            return (
                f"holds {safe_distance_m:g} m for position errors up to {self.position_error_m:g} m and timing "
                f"errors up to {self.start_jitter_s:g} s (worst case {self.worst_m:.3f} m, UAV {self.pair[0]} "
                f"and UAV {self.pair[1]} at t = {self.t_s:.3f} s; conservative bound)"
            )
        return (
            f"does NOT hold {safe_distance_m:g} m for position errors up to {self.position_error_m:g} m and "
            f"timing errors up to {self.start_jitter_s:g} s: UAV {self.pair[0]} and UAV {self.pair[1]} could come "
            f"within {self.worst_m:.3f} m at t = {self.t_s:.3f} s"
        )


@dataclass(frozen=True)
class VerificationReport:
    """Everything the verifier found; ``ok`` is the verdict."""

    safe_distance_m: float
    separation: SeparationResult
    formations: tuple[FormationCheck, ...] = ()
    speeds: SpeedCheck | None = None
    duration_s: float = 0.0
    n_uavs: int = 0
    notes: tuple[str, ...] = field(default=())
    margins: MarginCheck | None = None
    """The stated margins (position error, start jitter) and whether the plan keeps them; None: none stated."""
    vertical_safe_distance_m: float | None = None
    """With a taller safety zone (downwash): two UAVs are separated when (dxy / d)^2 + (dz / DZ)^2 >= 1; the
    separation figures are then distances in the scaled metric (z x d / DZ), i.e. d x the normalised
    separation. None: a sphere (DZ = d)."""

    @property
    def min_normalised_separation(self) -> float:
        """The minimum separation over the safe distance (>= 1 is safe), in the zone's own metric."""
        return self.separation.min_distance_m / self.safe_distance_m

    @property
    def safe(self) -> bool:
        return self.separation.violations == 0

    @property
    def ok(self) -> bool:
        return (
            self.safe
            and all(f.formed for f in self.formations)
            and (self.speeds is None or self.speeds.ok)
            and (self.margins is None or self.margins.ok)
        )

    def failure(self) -> str:
        """One line naming what failed: the closest pair and instant, unformed formations, speeding."""
        parts = []
        s = self.separation
        if not self.safe:
            parts.append(
                f"UAV {s.pair[0]} and UAV {s.pair[1]} come within {s.min_distance_m:.3f} m at t = {s.t_s:.3f} s "
                f"(safe distance {self.safe_distance_m:g} m; {s.violations} pair(s) too close)"
            )
        for f in self.formations:
            if not f.formed:
                parts.append(f"formation {f.index} is never formed (max slot error {f.max_error_m:.3f} m)")
        if self.speeds is not None and not self.speeds.ok:
            parts.append(f"limit exceeded: {self.speeds.worst}")
        if self.margins is not None and not self.margins.ok:
            parts.append("margins: " + self.margins.statement())
        return "; ".join(parts) if parts else "verified"

    def summary(self) -> str:
        """A few lines a person reads; the first says whether the plan is safe."""
        s = self.separation
        lines = []
        if s.pair[0] > 0 and self.vertical_safe_distance_m is not None:
            lines.append(
                f"minimum normalised separation {self.min_normalised_separation:.3f} (>= 1) "
                f"between UAV {s.pair[0]} and "
                f"UAV {s.pair[1]} at t = {s.t_s:.3f} s (safe distance {self.safe_distance_m:g} m horizontally, "
                f"{self.vertical_safe_distance_m:g} m vertically): "
                + ("SAFE" if self.safe else f"UNSAFE, {s.violations} pair(s) too close")
            )
        elif s.pair[0] > 0:
            lines.append(
                f"min separation {s.min_distance_m:.3f} m between UAV {s.pair[0]} and UAV {s.pair[1]} "
                f"at t = {s.t_s:.3f} s"
                f" (safe distance {self.safe_distance_m:g} m): "
                + ("SAFE" if self.safe else f"UNSAFE, {s.violations} pair(s) too close")
            )
        else:
            lines.append("one UAV: no pairs to separate")
        for f in self.formations:
            if f.formed:
                lines.append(f"formation {f.index} formed at t = {f.t_s:.3f} s (max slot error {f.max_error_m:.2e} m)")
            else:
                lines.append(
                    f"formation {f.index} NOT formed at any instant (closest: max slot error {f.max_error_m:.3f} m)"
                )
        if self.speeds is not None:
            sp = self.speeds
            lim = lambda v: "none" if v is None else f"{v:g}"  # noqa: E731
            acc = ""
            if sp.max_accel_mps2 is not None:
                acc = (
                    f"; max acceleration {sp.max_accel_mps2:.3f} m/s^2 (limit {lim(sp.accel_limit_mps2)}), "
                    f"vertical {sp.max_climb_accel_mps2:.3f} m/s^2 (limit {lim(sp.climb_accel_limit_mps2)})"
                    + (
                        f", max jerk {sp.max_jerk_mps3:.3f} m/s^3 (limit {lim(sp.jerk_limit_mps3)})"
                        if sp.jerk_limit_mps3 is not None
                        else ""
                    )
                    + f", velocity continuous within {sp.max_velocity_jump_mps:.1e} m/s"
                )
            lines.append(
                f"max speed {sp.max_speed_mps:.3f} m/s (limit {lim(sp.speed_limit_mps)}), "
                f"max climb/descent {sp.max_climb_speed_mps:.3f} m/s (limit {lim(sp.climb_speed_limit_mps)})"
                + acc
                + ("" if sp.ok else f": EXCEEDED by {sp.worst}")
            )
        if self.margins is not None:
            lines.append("margins: " + self.margins.statement())
        return "\n".join(lines)
