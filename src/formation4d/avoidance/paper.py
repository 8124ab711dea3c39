"""The paper's 4D hierarchical decomposition (Zhang et al. 2022, §3.2, Steps 1-11), reproduced faithfully.

For one stage (one segment per UAV, start -> assigned slot):

* Steps 2-4: every pair whose segments come closer than d_safe *in space* (time ignored; the paper's
  collision judgement, :func:`formation4d.geometry.segment_distance`) puts its **smaller serial number** into E.
* Steps 5-6: F = sorted(E); G = every other UAV, ascending.
* Step 7: F's two waypoints are lifted by d_safe * count (count = 1 on the first pass) and inserted between the
  original ones: h1 -> h1+ -> h2+ -> h2.
* Steps 8-9: E is rebuilt from the pairs *within F* only (all of F is at the same height, so the same spatial
  test applies) and F = sorted(E) is lifted again (count + 1), until F is clear. A UAV's rising number is the
  number of passes it was lifted in. The loop ends: the larger serial number of every conflicting pair stays
  behind, so F shrinks on every pass.
* Step 10: G gets the matching inserted waypoints at its own altitude (it waits while F climbs and descends).
* Step 11: the next segment is the next stage (the planner calls this once per stage).

Where the paper is ambiguous, and what we chose:

1. *Count starts at 0* but lifting by d_safe * 0 does nothing: count is incremented before it is used, so the
   first lift is one layer. This reproduces Table 5's rising numbers 0-2.
2. *t_safe* is "the time required to fly d_safe". A lift is a vertical climb, so t_safe = d_safe / climb speed
   (the layer height over the vertical limit).
3. *Which count sets the time offsets.* Step 10 offsets G by t_safe * count, which for G can only be the
   stage's final count C (the highest rising number); we read Steps 7 and 9 the same way, so every UAV's h1+ is
   at t1 + C t_safe: a UAV with rising number c climbs c layers at the vertical limit and hovers until then, and
   G waits at its start. All transits then share one window, which is what lets every UAV meet the time
   constraint together.
4. *h2+ at t2 + t_safe count, h2 at t2* cannot both hold (h2+ would come after h2). We keep the climb and
   descent symmetric: h2+ at T - C t_safe, then each UAV hovers and descends c layers to reach h2 at T.
5. *Time constraint max(t_n)*: T = 2 C t_safe + the longest transit at the speed limits (horizontal and
   vertical); every UAV flies its transit over that one window, so all reach their slots exactly at T.
   With this reading the method is safe by construction on planar formations (one altitude): UAVs left on one
   layer are spatially clear of each other (else the loop would have lifted one), different layers are at least
   d_safe apart during the shared transit window, and climbs and descents happen in columns at least d_safe
   apart. The per-UAV reading (h1+ at t1 + c t_safe, transit at once) lets a low-layer UAV fly over a column in
   which a higher one is still climbing, and fails on random planar fleets.
6. The paper re-checks only F, never F against G, and judges climbs and descents not at all. We keep that (it is
   the method), and the plan goes to the exact verifier like every other: on 3D formations the paper's method
   can fail, and then the plan is refused.
7. Layer height is d_safe (the paper's), or ``layer_spacing_m`` when set.
"""

from __future__ import annotations

import numpy as np

from ..geometry import segment_pairs_within
from ..settings import Limits
from ..timeline import to_grid
from .base import StageMotion, transit_time_s

__all__ = ["paper", "paper_rising_numbers"]


def paper_rising_numbers(starts: np.ndarray, goals: np.ndarray, safe_distance_m: float) -> np.ndarray:
    """Steps 2-9: each UAV's rising number (how many times it was lifted)."""
    n = len(starts)
    rising = np.zeros(n, dtype=np.int64)
    pairs, _ = segment_pairs_within(starts, goals, safe_distance_m)
    in_f = np.zeros(n, bool)
    active = pairs  # conflicting pairs among the UAVs still under consideration
    while len(active):
        e = np.unique(active.min(axis=1))  # Step 3: the smaller serial number of each close pair
        in_f[:] = False
        in_f[e] = True  # Step 5: F = sorted(E)
        rising[e] += 1  # Step 7/9: lift F one more layer (count + 1)
        # Step 8: re-check only pairs within F (all at the same height now)
        active = active[in_f[active[:, 0]] & in_f[active[:, 1]]]
    return rising


def paper(starts: np.ndarray, goals: np.ndarray, limits: Limits) -> StageMotion:
    """One stage by the paper's hierarchical decomposition (see the module docstring for every choice)."""
    n = len(starts)
    rising = paper_rising_numbers(starts, goals, limits.safe_distance_m)
    dh = limits.layer_height_m
    t_safe = limits.t_safe_s
    top = int(rising.max()) if n else 0
    window_start = top * t_safe  # h1+ of every UAV (Step 10's offset, with the stage's final count)
    climb = rising * t_safe
    transit = transit_time_s(starts, goals, limits)
    duration = float(2 * window_start + transit.max()) if n else 0.0
    lift = np.zeros((n, 3))
    lift[:, 2] = rising * dh
    per_t, per_p = [], []
    for i in range(n):
        t = np.array([0.0, climb[i], window_start, duration - window_start, duration - climb[i], duration])
        p = np.stack(
            [starts[i], starts[i] + lift[i], starts[i] + lift[i], goals[i] + lift[i], goals[i] + lift[i], goals[i]]
        )
        per_t.append(t)
        per_p.append(p)
    times, pos = to_grid(per_t, per_p)
    notes = (
        f"paper: layer height {dh:g} m, t_safe {t_safe:g} s (layer height / climb speed), "
        f"{int((rising > 0).sum())} UAV(s) lifted, highest rising number {top}",
    )
    # climb, shared transit window, descent: z-only climbs keep each pair's relative path, so one phase each
    phases = tuple(
        np.unique(
            np.searchsorted(times, [0.0, window_start, duration - window_start, duration]).clip(0, len(times) - 1)
        ).tolist()
    )
    return StageMotion(times, pos, rising, np.zeros(n), "paper", notes, phases)
