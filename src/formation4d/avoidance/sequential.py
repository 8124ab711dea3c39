"""The last resort: UAVs move one at a time, through a corridor above everyone, safe by construction.

Every move of a UAV is vertical, horizontal, vertical, while every other UAV hovers where it is (at its start, at
its slot, or at a parking spot):

* *direct*: climb from its start to the corridor height ``H_c``, fly level to above its slot, descend into it;
* *park*: climb to ``H_c``, fly level to below its parking spot, climb into it (spots on a grid ``d_safe`` apart
  at ``H_p = H_c + dh``);
* *unpark*: descend from the spot to ``H_c``, fly level to above its slot, descend into it.

``H_c`` is ``dh`` (the layer height, >= d_safe) above the highest start or slot, so every level leg is clear of
everyone hovering at a start, a slot or a spot. Only the vertical legs need a test: the exact distance from each
hovering UAV to the vertical segment. A move is taken only when it is clear *and* blocks nothing still to come:
a UAV arrives at its slot only if that slot is clear of every climb still to be made and of every descent still
to be made (so slots in a vertical column fill from the bottom up, starts in a column empty from the top down).

A direct move whose straight line is clear of everyone hovering flies that line instead (one leg, not three).

Greedy order: unpark whenever one can, else a direct move (lowest slot first), else park the highest UAV still at
its start. This always finishes: the highest UAV still at its start can always climb (nothing above it within
d_safe horizontally is at a start, and no slot that would be above it is filled yet), and once every UAV has left
its start, unparking in order of slot height is always clear (slots are d_safe apart). So the method succeeds on
every stage whose formations are spaced at least d_safe apart, at the price of a long stage (the moves do not
overlap in time). Each grid interval is one leg; with ``phase_breaks=None`` the time law brings every UAV to rest
at every grid instant, so the smooth motion keeps these exact paths.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import UnsafePlanError
from ..geometry import point_segment_distance
from ..settings import Limits
from .base import StageMotion

__all__ = ["sequential", "MAX_SEQUENTIAL_N"]

MAX_SEQUENTIAL_N = 2000
"""Beyond this fleet size the one-at-a-time stage would be too long to fly; the method gives up (exit 1)."""
_TOL = 1e-6


def _clear(seg_a, seg_b, points, safe):
    """(M, N) bool: point j is at least ``safe`` from segment i (segments (M, 3) pairs, points (N, 3))."""
    a = np.broadcast_to(seg_a[:, None, :], (len(seg_a), len(points), 3))
    b = np.broadcast_to(seg_b[:, None, :], (len(seg_a), len(points), 3))
    p = np.broadcast_to(points[None, :, :], a.shape)
    return point_segment_distance(p, a, b) >= safe - _TOL


def _parking(starts, n, spacing, height):
    """n spots on a square grid ``spacing`` apart at ``height``, centred over the fleet, each UAV given the spot
    nearest its start (an optimal assignment on horizontal distance)."""
    from scipy.optimize import linear_sum_assignment

    cols = int(math.ceil(math.sqrt(n)))
    k = np.arange(n)
    centre = starts[:, :2].mean(axis=0)
    spots = np.column_stack(
        [
            centre[0] + (k % cols - (cols - 1) / 2) * spacing,
            centre[1] + (k // cols - (int(math.ceil(n / cols)) - 1) / 2) * spacing,
            np.full(n, height),
        ]
    )
    d = ((starts[:, None, :2] - spots[None, :, :2]) ** 2).sum(axis=2)
    rows, cols_ = linear_sum_assignment(d)
    out = np.empty_like(spots)
    out[rows] = spots[cols_]
    return out


def sequential(starts: np.ndarray, goals: np.ndarray, limits: Limits) -> StageMotion:
    """One stage with the UAVs moving one at a time through a corridor above everyone (module docstring)."""
    n = len(starts)
    if n > MAX_SEQUENTIAL_N:
        raise UnsafePlanError(f"sequential: {n} UAVs one at a time is beyond the bound of {MAX_SEQUENTIAL_N}")
    safe, dh = limits.safe_distance_m, limits.layer_height_m
    v, vz = limits.speed_mps, limits.climb_speed_mps
    top = float(max(starts[:, 2].max(), goals[:, 2].max())) if n else 0.0
    hc, hp = top + dh, top + 2 * dh
    spots = _parking(starts, n, max(safe, dh), hp) if n else np.zeros((0, 3))
    up_s = starts.copy()
    up_s[:, 2] = hc
    up_g = goals.copy()
    up_g[:, 2] = hc
    # climb[i, j]: i's climb from its start clear of j hovering at its start / at its slot; likewise descents
    climb_vs_start = _clear(starts, up_s, starts, safe)
    climb_vs_goal = _clear(starts, up_s, goals, safe)
    desc_vs_start = _clear(up_g, goals, starts, safe)
    desc_vs_goal = _clear(up_g, goals, goals, safe)
    eye = np.eye(n, dtype=bool)
    at_start = np.ones(n, bool)
    arrived = np.zeros(n, bool)
    parked = np.zeros(n, bool)
    moves = []  # (uav, kind)
    while not arrived.all():
        others_start = at_start[None, :] & ~eye
        climb_ok = (climb_vs_start | ~others_start).all(axis=1) & (climb_vs_goal | ~arrived[None, :]).all(axis=1)
        desc_ok = (desc_vs_start | ~others_start).all(axis=1) & (desc_vs_goal | ~arrived[None, :]).all(axis=1)
        # arriving must not block a climb or a descent still to come
        no_block = (climb_vs_goal | ~(at_start[:, None] & ~eye)).all(axis=0) & (
            desc_vs_goal | ~(~arrived[:, None] & ~eye)
        ).all(axis=0)
        arrive_ok = desc_ok & no_block
        cand = np.flatnonzero(parked & arrive_ok)
        kind = "unpark"
        if not len(cand):
            cand = np.flatnonzero(at_start & climb_ok & arrive_ok)
            kind = "direct"
        if not len(cand):
            cand = np.flatnonzero(at_start & climb_ok)
            kind = "park"
            if not len(cand):  # cannot happen (module docstring); refuse rather than fly an unchecked move
                raise UnsafePlanError("sequential: no UAV can move clear of the others")
            i = int(cand[np.argmax(starts[cand, 2])])
        else:
            i = int(cand[np.lexsort((cand, goals[cand, 2]))[0]])
        if kind == "direct":  # a straight line is one leg instead of three, when it is clear of everyone hovering
            here = np.where(arrived[:, None], goals, np.where(at_start[:, None], starts, spots))
            others = np.arange(n) != i
            if (
                not others.any()
                or point_segment_distance(here[others], starts[i][None], goals[i][None]).min() >= safe - _TOL
            ):
                kind = "straight"
        moves.append((i, kind))
        if kind == "park":
            at_start[i], parked[i] = False, True
        else:
            at_start[i], parked[i], arrived[i] = False, False, True
    # the timeline: one grid interval per leg; everyone else hovers
    pos = starts.copy()
    frames, times = [pos.copy()], [0.0]
    for i, kind in moves:
        a = starts[i] if kind != "unpark" else spots[i]
        b = goals[i] if kind != "park" else spots[i]
        mid_a, mid_b = a.copy(), b.copy()
        mid_a[2] = mid_b[2] = hc
        for p, q in ((a, b),) if kind == "straight" else ((a, mid_a), (mid_a, mid_b), (mid_b, b)):
            d = q - p
            dt = max(float(np.hypot(d[0], d[1])) / v, abs(float(d[2])) / vz)
            if dt <= 0:
                continue
            pos[i] = q
            frames.append(pos.copy())
            times.append(times[-1] + dt)
    if len(times) == 1:
        frames[0] = goals.copy()
    positions = np.stack(frames, axis=1)
    n_park = sum(1 for _, k in moves if k == "park")
    n_line = sum(1 for _, k in moves if k == "straight")
    note = (
        f"sequential: one UAV at a time, {n_line} in a clear straight line, {n - n_park - n_line} through a "
        f"corridor at {hc:g} m, {n_park} via a parking spot at {hp:g} m (safe by construction, verified)"
    )
    return StageMotion(
        np.asarray(times), positions, np.zeros(n, dtype=np.int64), np.zeros(n), "sequential", (note,), None
    )
