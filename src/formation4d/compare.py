"""Compare avoidance methods on the same formations: the paper's, the layers method, time offsets.

Pure: formations in, frozen rows out. Every method gets the same assignment per stage; a stage whose motion fails
verification is still reported (``safe`` False, the failure in ``note``), one a method cannot plan at all as
``planned`` False.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .assignment import assign, load_solver
from .avoidance import get_method
from .errors import UnsafePlanError
from .formations import check_formation
from .settings import Limits, resolve, setting_fields
from .timelaw import makespan_bound, rest_to_rest_times, smooth_stage
from .verify import DynamicLimits, verify_timeline, verify_trajectory

__all__ = ["METHOD_SPECS", "MethodStageRow", "compare_methods", "path_length_m"]

METHOD_SPECS = (
    ("paper", "paper", None),
    ("layers", "layers", "altitude"),
    ("stagger", "layers", "stagger"),
)
"""(label, method, strategy) of the compared methods, in table order."""


@dataclass(frozen=True)
class MethodStageRow:
    """One method on one stage."""

    stage: int
    method: str
    planned: bool
    """False when the method produced no plan at all (e.g. no layering found)."""
    safe: bool
    """This stage's motion passed the verifier (separation and speed limits)."""
    layers_used: int
    max_rising: int
    extra_distance_m: float
    """Sum over UAVs of flown path length minus the straight-line distance start -> slot."""
    duration_s: float
    """The stage's makespan under the time law (smooth unless the acceleration limits are inf)."""
    min_separation_m: float
    """Exact minimum distance between any two UAVs during this stage."""
    planning_time_s: float
    """Assignment + avoidance (+ time law) time of this stage (verification not included)."""
    note: str = ""
    bound_s: float = float("nan")
    """The acceleration-aware lower bound on the stage's makespan (over all assignments)."""
    makespan_over_bound: float = float("nan")


def path_length_m(positions_m: np.ndarray) -> np.ndarray:
    """(N,) length of each UAV's polyline (N, K, 3)."""
    return np.linalg.norm(np.diff(positions_m, axis=1), axis=2).sum(axis=1)


def compare_methods(
    formations, limits: Limits | float, cost: str = "squared", methods=METHOD_SPECS, names=None, **overrides
):
    """Each method on each stage, from the same assignment (so every method starts each stage from the same
    slots), timed by the same time law as :func:`formation4d.plan.plan` (smooth with finite acceleration
    limits). Each stage's motion is verified on its own (separation, speed and acceleration limits) and set
    against the stage's makespan lower bound. ``limits`` is a :class:`~formation4d.settings.Limits` or the safe
    distance; ``overrides`` are limits by name (``speed_mps=8``), as for :func:`formation4d.plan.plan`.
    ``names`` label the formations in error messages."""
    other = [k for k in overrides if setting_fields().get(k, ("",))[0] != "limits"]
    if other:
        raise TypeError(f"compare_methods() got an unexpected keyword argument {other[0]!r} (it takes limits)")
    limits = resolve(limits, **overrides).limits
    zk = limits.vertical_scale  # with a taller zone, methods work where z is scaled by zk (plan() does the same)
    names = list(names) if names is not None else [f"formation {k}" for k in range(len(formations))]
    forms = [
        check_formation(np.asarray(f, dtype=float) * [1, 1, zk], len(formations[0]), limits.safe_distance_m, names[k])
        for k, f in enumerate(formations)
    ]
    vz = limits.vertical_safe_distance_m
    unscale = np.array([1.0, 1.0, 1.0 / zk])
    load_solver(len(forms[0]))  # import time is not planning time
    rows = []
    current = forms[0]
    for k in range(1, len(forms)):
        t0 = time.perf_counter()
        a = assign(current, forms[k], cost)
        t_assign = time.perf_counter() - t0
        goals = forms[k][a.slot_of_uav]
        d = (goals - current) * unscale
        upper = float(rest_to_rest_times(np.linalg.norm(d[:, :2], axis=1), d[:, 2], limits).max())
        bound = makespan_bound(current * unscale, forms[k] * unscale, limits, upper_s=upper).bound_s
        for label, method, strategy in methods:
            avoid = get_method(method, strategy)
            t1 = time.perf_counter()
            try:
                m = avoid(current, goals, limits.scaled())
            except UnsafePlanError as exc:
                rows.append(MethodStageRow(k, label, False, False, 0, 0, *([float("nan")] * 4), str(exc)))
                continue
            duration, rep = m.duration_s, None
            pos = m.positions_m * unscale
            if limits.smooth:
                for merge in (True, False) if m.phase_breaks is not None else (False,):
                    tr, _ = smooth_stage(m.times_s, pos, limits, m.phase_breaks if merge else None)
                    rep = verify_trajectory(tr, limits.safe_distance_m, (), DynamicLimits.of(limits), vz)
                    duration = tr.duration_s
                    if rep.ok:
                        break
            elapsed = t_assign + time.perf_counter() - t1
            if rep is None:
                rep = verify_timeline(
                    m.times_s,
                    pos,
                    limits.safe_distance_m,
                    speed_mps=limits.speed_mps,
                    climb_speed_mps=limits.climb_speed_mps,
                    vertical_safe_distance_m=vz,
                )
            straight = np.linalg.norm(d, axis=1)
            extra = float((path_length_m(pos) - straight).sum())
            rows.append(
                MethodStageRow(
                    k,
                    label,
                    True,
                    rep.ok,
                    m.layers_used,
                    int(np.abs(m.rising).max()),
                    extra,
                    duration,
                    rep.separation.min_distance_m,
                    elapsed,
                    "" if rep.ok else rep.failure(),
                    bound,
                    duration / bound if bound > 0 else float("nan"),
                )
            )
        current = goals
    return tuple(rows)
