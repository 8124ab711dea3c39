"""What an avoidance method returns, and the plainest method: synchronized straight lines."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..settings import Limits

__all__ = ["StageMotion", "straight", "transit_time_s"]


@dataclass(frozen=True)
class StageMotion:
    """One stage's motion on a shared time grid starting at 0."""

    times_s: np.ndarray
    """(K,) ascending, ``times_s[0] == 0``; the last is the stage instant (every UAV at its slot)."""
    positions_m: np.ndarray
    """(N, K, 3) every UAV's position at each instant; straight lines in between."""
    rising: np.ndarray
    """(N,) int: each UAV's rising number (altitude layer; 0 = flies at its own height)."""
    delays_s: np.ndarray
    """(N,) departure delay of each UAV (time offsets; zeros for pure altitude methods)."""
    strategy: str = "straight"
    """Which avoidance strategy produced it (``straight``, ``paper``, ``layers``, ``stagger``)."""
    notes: tuple[str, ...] = field(default=())
    """Facts worth reporting (ambiguities resolved, guarantees that hold)."""
    phase_breaks: tuple | None = None
    """Grid indices at which the smooth time law brings every UAV to rest (``None``: every grid instant, which
    keeps the idealised separation exactly). A method merges grid intervals into one phase only where one shared
    straight-line profile per phase leaves every pair's relative path unchanged (see
    :mod:`formation4d.timelaw.smooth`)."""

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    @property
    def layers_used(self) -> int:
        """Distinct altitude layers flown in this stage (the number of colours in the paper's figures)."""
        return int(len(np.unique(self.rising)))


def transit_time_s(starts: np.ndarray, goals: np.ndarray, limits: Limits) -> np.ndarray:
    """(N,) the shortest time for each straight move under both speed limits."""
    d = goals - starts
    return np.maximum(np.linalg.norm(d[:, :2], axis=1) / limits.speed_mps, np.abs(d[:, 2]) / limits.climb_speed_mps)


def straight(starts: np.ndarray, goals: np.ndarray, limits: Limits) -> StageMotion:
    """Every UAV flies its straight line; all start together and arrive together (the slowest sets the pace)."""
    n = len(starts)
    duration = float(transit_time_s(starts, goals, limits).max()) if n else 0.0
    t = np.array([0.0, duration]) if duration > 0 else np.array([0.0])
    pos = np.stack([starts, goals], axis=1) if duration > 0 else starts[:, None, :].copy()
    return StageMotion(t, pos, np.zeros(n, dtype=np.int64), np.zeros(n), "straight")
