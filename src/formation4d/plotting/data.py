"""What the figures and the view share: a plan folder read back (:class:`PlanData`, :func:`load_plan_dir`), the
layer colours and each stage's routes.

Everything is drawn from the two files of a plan folder, ``trajectories.csv`` and ``plan.json``, and nothing
else, so a folder written earlier (or by another tool in the same format) plots the same way. The palette is
matplotlib's (``tab10`` / ``tab20`` / ``turbo``), imported only when a palette is asked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..files import read_plan_json, read_trajectories

__all__ = ["PlanData", "load_plan_dir", "layer_palette", "layer_colours", "layer_label", "stage_routes"]


@dataclass(frozen=True)
class PlanData:
    """A plan folder as read from ``trajectories.csv`` and ``plan.json``."""

    waypoints: list
    """Per UAV ``(t_s (K,), xyz_m (K, 3))``, UAV 1 first."""
    plan: dict
    """``plan.json`` as loaded."""

    @property
    def n_uavs(self) -> int:
        return len(self.waypoints)

    @property
    def stages(self) -> list:
        return self.plan["stages"]

    @property
    def safe_distance_m(self) -> float:
        return float(self.plan["scenario"]["safe_distance_m"])

    @property
    def layer_spacing_m(self) -> float:
        v = self.plan["scenario"].get("layer_spacing_m")
        return float(v) if v is not None else self.safe_distance_m

    @property
    def duration_s(self) -> float:
        return float(max(t[-1] for t, _ in self.waypoints))

    @property
    def formation_names(self) -> list:
        return [f["name"] for f in self.plan["scenario"]["formations"]]

    def slots(self, k: int) -> np.ndarray:
        """(N, 3) slots of formation ``k`` (0 = start)."""
        return np.asarray(self.plan["scenario"]["formations"][k]["slots"], dtype=float).reshape(-1, 3)

    def rising(self, stage_pos: int) -> np.ndarray:
        return np.asarray(self.stages[stage_pos]["rising_numbers"], dtype=int)

    @property
    def max_rising(self) -> int:
        return max((int(self.rising(s).max()) for s in range(len(self.stages)) if self.n_uavs), default=0)


def load_plan_dir(plan_dir) -> PlanData:
    """Read ``plan_dir/trajectories.csv`` and ``plan_dir/plan.json`` and check they describe the same fleet."""
    plan_dir = Path(plan_dir)
    wps = read_trajectories(plan_dir / "trajectories.csv")
    doc = read_plan_json(plan_dir / "plan.json")
    where = plan_dir / "plan.json"
    try:
        n_plan = int(doc["scenario"]["n_uavs"])
        stages = doc["stages"]
        float(doc["scenario"]["safe_distance_m"])
        forms = doc["scenario"]["formations"]
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{where}: not a formation4d plan.json (missing or bad {exc})") from None
    if n_plan != len(wps):
        raise InputError(f"{where}: {n_plan} UAVs, but trajectories.csv has {len(wps)}")
    if not stages:
        raise InputError(f"{where}: no stages")
    if len(forms) != len(stages) + 1:
        raise InputError(f"{where}: {len(stages)} stage(s) need {len(stages) + 1} formations, got {len(forms)}")
    for s in stages:
        r = s.get("rising_numbers")
        if not isinstance(r, list) or len(r) != n_plan:
            raise InputError(
                f"{where}: stage {s.get('index')}: expected {n_plan} rising numbers, "
                f"got {len(r) if isinstance(r, list) else r!r}"
            )
    return PlanData(wps, doc)


# --------------------------------------------------------------------------------------------- colours


def layer_palette(max_rising: int) -> list:
    """RGBA colours for rising numbers ``0..max_rising`` (one per altitude layer, all distinct).

    Up to 10 layers use matplotlib's ``tab10``, up to 20 ``tab20``, beyond that evenly spaced ``turbo``.
    The same rising number gets the same colour in every figure and in the view.
    """
    from matplotlib import colormaps

    n = int(max_rising) + 1
    if n <= 10:
        cols = [colormaps["tab10"](i) for i in range(n)]
    elif n <= 20:
        cols = [colormaps["tab20"](i) for i in range(n)]
    else:
        cols = [colormaps["turbo"](x) for x in np.linspace(0.05, 0.95, n)]
    return [tuple(float(c) for c in col) for col in cols]


def layer_colours(rising_numbers, max_rising: int | None = None) -> dict:
    """``{rising number: RGBA}`` for the layers actually flown (one entry, one colour, per distinct number).

    ``max_rising`` fixes the palette across stages (default: this list's highest number).
    """
    r = np.asarray(rising_numbers, dtype=int)
    layers = sorted(int(v) for v in np.unique(r))
    if layers and layers[0] < 0:
        raise InputError(f"rising numbers must be >= 0, got {layers[0]}")
    top = max(layers, default=0) if max_rising is None else int(max_rising)
    if layers and layers[-1] > top:
        raise InputError(f"rising number {layers[-1]} above the palette's highest {top}")
    pal = layer_palette(top)
    return {c: pal[c] for c in layers}


def layer_label(c: int, spacing_m: float) -> str:
    return "layer 0 (own altitude)" if c == 0 else f"layer {c} (+{c * spacing_m:g} m)"


# --------------------------------------------------------------------------------------------- geometry


def stage_routes(waypoints, t0_s: float, t1_s: float) -> list:
    """Each UAV's route over ``[t0_s, t1_s]`` as a (K, 3) polyline: its position at t0, its waypoints strictly
    inside, its position at t1."""
    routes = []
    for t, p in waypoints:
        inside = (t > t0_s) & (t < t1_s)
        tt = np.concatenate([[t0_s], t[inside], [t1_s]])
        routes.append(np.column_stack([np.interp(tt, t, p[:, c]) for c in range(3)]))
    return routes
