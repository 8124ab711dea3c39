"""An air-to-air stage flown as two: every UAV to a flat relay grid, then from the grid to its slot.

Between two 3D formations (a cloud to an upright text, a cube to a sphere) many UAVs stand in vertical columns
at both ends, and a column whose vertical order must invert has no layering; where the inverting clusters are
large, ordering them in waves (:mod:`.waves`) fails too. The ground stages of the same show do layer: a flat
grid spaced at least d_safe apart is the easy end of a stage (every column of the 3D formation is left or
entered from one side, lowest first). So this method flies the stage through a flat grid at one height:

1. *to the grid*: starts -> relay spots, one :func:`.layers.layers` stage (or :mod:`.waves` where layers fail);
2. *from the grid*: relay spots -> slots, the same.

The grid is square, ``RELAY_SPACING`` x d_safe apart, centred horizontally over the two formations, one
layer height ``dh`` below the lower of the two formations' lowest points (or, where that is below
``Limits.min_altitude_m``, ``dh`` above the higher one's highest point). Each UAV takes the spot nearest the
horizontal midpoint of its move, the midpoints first stretched to the grid's spread (a squared-distance
assignment in the plane, so the relay moves do not cross needlessly; :func:`stretched_midpoints` says why the
stretch). The stage is the two sub-stages one after the other; each sub-stage's motion and its phase
breaks are kept unchanged, and the whole is verified like every other plan (the exact check of the planner),
so the method is exact in 4D by the sub-stages' own exactness. It fails (:class:`UnsafePlanError`) only if a
sub-stage has neither a layering nor a wave ordering. From ``PARALLEL_LEGS_MIN_UAVS`` UAVs the two sub-stages are
planned at once, the second in a thread of its own (:func:`_both_legs`): the same sub-stages.

The same two-leg flight with other intermediate spots is :func:`vertical_split`: each UAV straight above or
below its start at its slot's height (or at its start's height above or below its slot), so one leg is vertical
and the other level -- what a stage from a level formation (a ground grid) to tall columns (an upright text)
needs, where no layering exists (its docstring says why).
"""

from __future__ import annotations

import contextvars
import math
import threading

import numpy as np
from scipy.spatial import cKDTree

from ..errors import UnsafePlanError
from ..settings import Limits
from .base import StageMotion

__all__ = [
    "relay",
    "relay_spots",
    "stretched_midpoints",
    "RELAY_SPACING",
    "SPOT_CHOICES_N",
    "vertical_split",
    "column_spots",
    "PARALLEL_LEGS_MIN_UAVS",
]

RELAY_SPACING = 2.0
"""The relay grid's spacing, in d_safe (>= 1: the grid is itself a safe formation; a wider grid needs fewer
layers: on a 1500-UAV cloud -> text stage 1.5 d_safe gave 9 + 5 layers, 58.5 s; 2 d_safe 8 + 4, 55.8 s)."""


SPOT_CHOICES_N = 2000
"""Up to this fleet size the relay is flown with the spots of both the plain and the stretched midpoints
(:func:`stretched_midpoints`) and the shorter stage wins (the plain one on a tie); above it, with the stretched
ones only. On the 64-UAV lattice -> plane of ``tests/test_relay.py`` the plain spots give 10.85 s, the stretched
13.51 s; at 16,000 the stretched are as short or shorter and their assignment up to 5 s CPU cheaper."""


def relay_spots(
    starts: np.ndarray, goals: np.ndarray, limits: Limits, below: bool = True, stretch: bool = True
) -> np.ndarray:
    """(N, 3) each UAV's relay spot (module docstring): a flat square grid ``RELAY_SPACING`` d_safe apart,
    ``dh`` below both formations (``below``) or above both, each UAV on the spot nearest its move's
    horizontal midpoint, the midpoints stretched to the grid's spread first (``stretch``,
    :func:`stretched_midpoints`)."""
    from ..assignment import assign

    n = len(starts)
    both = np.concatenate([starts, goals])
    dh = limits.layer_height_m
    z = float(both[:, 2].min()) - dh if below else float(both[:, 2].max()) + dh
    s = RELAY_SPACING * limits.safe_distance_m
    cols = int(math.ceil(math.sqrt(n)))
    k = np.arange(n)
    grid = np.stack([(k % cols) * s, (k // cols) * s, np.full(n, z)], axis=1)
    grid[:, :2] += both[:, :2].mean(axis=0) - grid[:, :2].mean(axis=0)
    mid = 0.5 * (starts + goals)
    mid[:, 2] = z
    if stretch:
        mid[:, :2] = stretched_midpoints(mid[:, :2], grid[:, :2], limits.safe_distance_m)
    perm = np.asarray(assign(mid, grid, "squared").slot_of_uav)
    return grid[perm]


def stretched_midpoints(mid_m: np.ndarray, grid_m: np.ndarray, safe_distance_m: float) -> np.ndarray:
    """(N, 2) the moves' horizontal midpoints ``mid_m`` stretched along x and y about their mean to the relay
    grid's spread (standard deviation) and centre, which the squared-distance assignment to ``grid_m`` then reads.

    Why: the grid is square and as wide as ``RELAY_SPACING`` d_safe needs, the midpoints are whatever the two
    formations make -- ``16000:283:6`` stage 2 (a 1,842 m wide upright text to a 100 m cloud) puts them in a
    970 m x 53 m strip. Assigned as they are, that is a long-range transport (a UAV's spot 163 m from its
    midpoint on average): 6 column-generation rounds, 8.3 s CPU. Stretched to the grid's spread, each midpoint
    is near its spot (3 rounds, 3.0-3.6 s CPU), and the assignment still orders the spots as the stretched
    midpoints lie (for two UAVs, ``(D (m_i - m_j)) . (g_i - g_j) >= 0`` with D the positive diagonal stretch):
    the relay moves do not cross needlessly. The stages flown that way: ``283:6`` 269.6 s idealised against
    283.9 s (the leg from the grid: top layer 14, not 22); ``16000:149:12`` stage 2 121.4 s against 120.0 s,
    its assignment about as before (2.5-2.9 s CPU over runs). An axis along which the midpoints do not spread
    (below d_safe / 1000, e.g. two formations in one vertical plane) is not stretched."""
    centre_m = mid_m.mean(axis=0)
    spread_m = mid_m.std(axis=0)
    wide = spread_m >= 1e-3 * safe_distance_m
    stretch = np.where(wide, grid_m.std(axis=0) / np.where(wide, spread_m, 1.0), 1.0)
    return grid_m.mean(axis=0) + (mid_m - centre_m) * stretch


PARALLEL_LEGS_MIN_UAVS = 2000
"""From this fleet size the relay's two legs are planned at once, the leg from the grid in a thread of its own
(:func:`_both_legs`); below it, one after the other (a thread's start costs more than a small leg)."""


def _both_legs(starts, spots, goals, limits, legs):
    """``(to the grid, from it)``: :func:`_leg` from ``starts`` to ``spots`` and from ``spots`` to ``goals``; from
    ``PARALLEL_LEGS_MIN_UAVS`` UAVs the second in a worker thread while this one plans the first.

    Why: given the spots the legs are independent (each reads only its own ends; every numba kernel is compiled
    ``nogil``, so the two overlap on two cores), and they were the relay's largest part after its spots
    (``16000:479:11`` stage 2: 1.2 s CPU of the relay's 2.3 s). Each leg is the same call as before, so the
    same plan; where the first fails its error is raised, as before, once the second is done (no computation
    outlives the relay)."""
    if len(starts) < PARALLEL_LEGS_MIN_UAVS:
        return _leg(starts, spots, limits, legs), _leg(spots, goals, limits, legs)
    out: dict = {}

    def second():
        try:
            out["b"] = _leg(spots, goals, limits, legs)
        except BaseException as exc:  # raised again in the caller's thread
            out["error"] = exc

    worker = threading.Thread(target=contextvars.copy_context().run, args=(second,), name="formation4d-relay-leg")
    worker.start()
    try:
        a = _leg(starts, spots, limits, legs)
    finally:
        worker.join()
    if "error" in out:
        raise out["error"]
    return a, out["b"]


def _leg(starts, goals, limits, legs):
    why = []
    for fn in legs:
        try:
            return fn(starts, goals, limits)
        except UnsafePlanError as exc:
            why.append(str(exc))
    raise UnsafePlanError("; ".join(why))


def relay(starts: np.ndarray, goals: np.ndarray, limits: Limits, legs) -> StageMotion:
    """One stage through a flat relay grid (module docstring). ``legs``: the methods tried in turn for each
    sub-stage (:func:`.layers.altitude` passes ``(layers, waves)``; this module does not import them, which
    keeps the imports one way)."""
    n = len(starts)
    if n == 0:
        return StageMotion(np.zeros(1), goals[:, None, :].copy(), np.zeros(0, np.int64), np.zeros(0), "relay")
    both = np.concatenate([starts, goals])
    sides = [True] if float(both[:, 2].min()) - limits.layer_height_m >= limits.min_altitude_m else []
    stretches = (False, True) if n <= SPOT_CHOICES_N else (True,)
    why = []
    for below in sides + [False]:
        where = "below" if below else "above"
        found = []
        for stretch in stretches:
            mid = relay_spots(starts, goals, limits, below, stretch)
            try:
                a, b = _both_legs(starts, mid, goals, limits, legs)
            except UnsafePlanError as exc:
                why.append(f"{where}{' (midpoints stretched)' if stretch else ''}: {exc}")
                continue
            note = (
                f"relay grid {where} both formations{' (midpoints stretched)' if stretch else ''}: to the grid "
                f"{a.duration_s:.2f} s ({a.strategy}), from it {b.duration_s:.2f} s ({b.strategy})"
            )
            found.append(_join(a, b, "relay", note))
        if found:
            return min(found, key=lambda m: m.duration_s)
    raise UnsafePlanError("relay grid: " + "; ".join(why))


def column_spots(starts: np.ndarray, goals: np.ndarray, vertical_first: bool) -> np.ndarray:
    """(N, 3) the spots of a stage split into a vertical and a level leg (:func:`vertical_split`): vertical first,
    each UAV straight above (or below) its start at its slot's height; vertical last, at its start's height
    straight above (or below) its slot."""
    if vertical_first:
        return np.column_stack([starts[:, :2], goals[:, 2]])
    return np.column_stack([goals[:, :2], starts[:, 2]])


def _safe_formation(points: np.ndarray, safe_distance_m: float) -> bool:
    """Whether every pair of ``points`` is at least ``safe_distance_m`` apart (a k-d tree's pairs within it)."""
    if len(points) < 2:
        return True
    return not len(cKDTree(points).query_pairs(safe_distance_m - 1e-9, output_type="ndarray"))


def vertical_split(starts: np.ndarray, goals: np.ndarray, limits: Limits, legs) -> StageMotion:
    """One stage flown as a vertical leg and a level leg: every UAV climbs (or descends) straight to its slot's
    height, then flies level to its slot (*vertical first*); or flies level at its start's height to straight
    above (or below) its slot, then climbs or descends onto it (*vertical last*). ``legs``: the methods tried
    for each leg (:func:`.layers.altitude` passes ``(layers,)``).

    Why: a stage between a level formation and one standing in tall columns (a ground grid to an upright text)
    has no layering within the layer limit when the slots of a column are assigned starts closer than the
    column's slots (``16000:149:10`` stage 1: a 2.149 m ground grid to a text 52-372 m up, its columns of up
    to ~90 slots 3.44 m apart; each such pair needs the upper slot's UAV strictly one layer higher -- at equal
    layers their synchronized lines converge to 1.82 m, with the upper one higher the lower one descends through
    it -- so a column needs as many layers as it has slots). Split, the legs are easy: from a level formation
    spaced at least d_safe the vertical leg keeps every pair's horizontal offset, so no pair conflicts; on the
    level leg a pair whose slots are at least d_safe apart in height never comes closer than that, so only the
    pairs of one row of the formation can conflict, and layers separate them (there: 0.1 + 1.8 s CPU, one
    layer, 257 s idealised, against 21 s for the waves to fail and 280 s through the relay grid above).

    The intermediate formation must itself be safe (every pair at least d_safe apart), else that split is not
    tried; the split whose vertical leg starts or ends on the flatter of the two formations is tried first. The
    two legs join as the relay's sub-stages do, each exact, and the whole is verified like every plan. Fails
    (:class:`UnsafePlanError`) where neither split is safe or some leg has no plan by ``legs``."""
    n = len(starts)
    if n == 0:
        return StageMotion(np.zeros(1), goals[:, None, :].copy(), np.zeros(0, np.int64), np.zeros(0), "straight")
    flat_start = float(np.ptp(starts[:, 2])) <= float(np.ptp(goals[:, 2]))
    why = []
    for first in (flat_start, not flat_start):
        name = "vertical first" if first else "vertical last"
        mid = column_spots(starts, goals, first)
        if np.allclose(mid, starts) or np.allclose(mid, goals):
            why.append(f"{name}: one leg is the whole stage")
            continue
        if not _safe_formation(mid, limits.safe_distance_m):
            why.append(f"{name}: its spots are closer than {limits.safe_distance_m:g} m")
            continue
        try:
            a = _leg(starts, mid, limits, legs)
            b = _leg(mid, goals, limits, legs)
        except UnsafePlanError as exc:
            why.append(f"{name}: {exc}")
            continue
        note = f"{name}: {a.duration_s:.2f} s ({a.strategy}), then {b.duration_s:.2f} s ({b.strategy})"
        return _join(a, b, name.replace(" ", "-"), note)
    raise UnsafePlanError("vertical split: " + "; ".join(why))


def _join(a: StageMotion, b: StageMotion, strategy: str, note: str) -> StageMotion:
    """Sub-stage ``a`` then ``b`` on one clock (b's first instant is a's last: every UAV at its relay spot)."""
    times = np.concatenate([a.times_s, a.duration_s + b.times_s[1:]])
    pos = np.concatenate([a.positions_m, b.positions_m[:, 1:]], axis=1)
    ka = len(a.times_s) - 1
    pa = range(len(a.times_s)) if a.phase_breaks is None else a.phase_breaks
    pb = range(len(b.times_s)) if b.phase_breaks is None else b.phase_breaks
    breaks = tuple(sorted(set(pa) | {ka + q for q in pb} | {0, ka, len(times) - 1}))
    rising = np.where(np.abs(a.rising) >= np.abs(b.rising), a.rising, b.rising).astype(np.int64)
    return StageMotion(times, pos, rising, np.zeros(len(rising)), strategy, (note,) + a.notes + b.notes, breaks)
