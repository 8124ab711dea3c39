"""Take-off and landing as planned motion: a stage that leaves the ground begins with a vertical climb, a stage
that ends on the ground ends with a vertical descent.

**On the ground** means at most :data:`GROUND_TOLERANCE_M` above the ground height (``ground_z_m``, 0 unless the
show sets it). A UAV on the ground at the start of the first stage *takes off*; one whose slot in the last
formation is on the ground *lands*.

**The take-off** is the UAV's first motion: straight up above the spot it stands on, to an altitude of at least
:data:`TAKEOFF_MIN_M` above the ground (or, for a formation lower than that -- an indoor fleet -- the lowest slot
it climbs to; an export for a firmware whose minimum is higher then warns that the firmware climbs higher) -- the
highest take-off minimum of the supported firmwares (PX4 ``MIS_TAKEOFF_ALT``, default 2.5 m,
``Mission::calculate_takeoff_altitude``; ArduPilot 1 m above a landed vehicle, ``ModeAuto::takeoff_start``;
:attr:`formation4d.missions.facts.Firmware.takeoff_min_m`), so no firmware climbs higher than the plan says.
The avoidance method plans the stage once, from the *lifted* starts (every UAV taking off at
:data:`TAKEOFF_MIN_M`); the take-off is the vertical phase from the ground up to them. Where the method's own
first phase moves every UAV along z only, with every UAV taking off going up (the altitude layers' climb to
their layer; the vertical leg of :func:`.relay.vertical_split`), the take-off and that phase are *one* phase:
each UAV climbs straight from the ground to the top of its own climb, at least :data:`TAKEOFF_MIN_M` up, with no
stop at :data:`TAKEOFF_MIN_M`. Otherwise the take-off is a phase of its own: every UAV on the ground climbs
together to :data:`TAKEOFF_MIN_M`, then the method's motion.

**The landing** is the UAV's last motion: straight down onto its ground slot, the mirror: the method plans the
stage to :data:`TAKEOFF_MIN_M` above the ground slots, and a last phase brings every landing UAV down together --
one phase with the method's last one where that moves every UAV along z only, every landing UAV down.

Why one plan, and why merged phases. Planning the stage as given first and keeping that plan when it already started
with a vertical climb (as this module did) planned every ground stage twice whenever it did not, which at scale is
most of them (a layering leaves most UAVs at layer 0: 0.2-1.0 s of thrown-away planning a ground stage at 16,000
UAVs). The lifted plan with the merged phase flies the climb the kept first plan flew where that was a vertical
split's (to the slots' heights: ``16000:401:3`` stage 1, 278.357 s either way), and where a separate take-off
(landing) phase was added it saves that phase's stop, the whole climb one rest-to-rest profile (every ground stage
of ``16000:443:2``, ``409:6``, ``419:0``, ``421:1`` and ``401:3``'s landing 1.24 s shorter; none longer on the
nine variants measured, docs/scale.md). Only a layering from the ground that lifts *every* UAV taking off by at
least :data:`TAKEOFF_MIN_M` (none at layer 0) climbs less as the first plan than from 2.5 m up; at scale most UAVs
keep layer 0, so deciding up front which plan to keep was not worth it. Merging is safe: in a phase where every UAV
moves along z only, a pair's relative position moves along one vertical line, and the merged phase visits a
sub-segment of what the two phases visited on it (a pair clear over both is clear over the merged one); with one
shared profile per phase it stays straight (:mod:`formation4d.timelaw.smooth`), and the verifier checks the plan
anyway. The stage as given is planned only where the lifted plan is not possible: a UAV standing below another would
climb into it, or the method finds no plan from the lifted starts.

Both are ordinary phases of the stage: the time law times them with the plan's vertical limits and the verifier
checks them with everything else. The missions fly them as ``NAV_TAKEOFF`` and ``NAV_LAND``
(:mod:`formation4d.missions.encoder`), with firmware parameters set so that the firmware climbs and descends
with those same limits.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from ..errors import UnsafePlanError
from .base import StageMotion

__all__ = ["GROUND_TOLERANCE_M", "TAKEOFF_MIN_M", "GroundLegs", "ground_legs", "with_ground_legs"]

GROUND_TOLERANCE_M = 0.1
"""A position at most this high above the ground height is on the ground."""

TAKEOFF_MIN_M = 2.5
"""The least take-off altitude above the ground: the highest minimum a supported firmware climbs a landed vehicle
to, whatever the mission says (PX4 ``MIS_TAKEOFF_ALT`` default 2.5 m; ArduPilot 1 m)."""

_EPS = 1e-9


@dataclass(frozen=True)
class GroundLegs:
    """Which UAVs of a stage take off and which land (boolean masks (N,)), on a ground at ``ground_z``, with the
    take-off altitude ``lift`` above it and the height ``drop`` the landing descends from when it is a phase of
    its own (planning frame: z scaled like the zone)."""

    takeoff: np.ndarray
    landing: np.ndarray
    ground_z: float
    lift: float
    drop: float | None = None
    """Default: ``lift``."""

    @property
    def any(self) -> bool:
        return bool(self.takeoff.any() or self.landing.any())


def ground_legs(starts, goals, ground_z: float, zk: float, takeoff: bool, landing: bool) -> GroundLegs:
    """The :class:`GroundLegs` of a stage from ``starts`` to ``goals`` (planning frame, z scaled by ``zk``):
    ``takeoff`` (the first stage) marks the UAVs on the ground that leave it, ``landing`` (the last stage) those
    that end on it."""
    tol = GROUND_TOLERANCE_M * zk
    on0 = starts[:, 2] <= ground_z + tol
    on1 = goals[:, 2] <= ground_z + tol
    up = (on0 & ~on1) if takeoff else np.zeros(len(starts), bool)
    down = (on1 & ~on0) if landing else np.zeros(len(starts), bool)
    # a formation lower than the minimum (an indoor fleet) caps it: the take-off climbs no higher than its slots
    lift = min(TAKEOFF_MIN_M * zk, float(goals[up, 2].min()) - ground_z) if up.any() else TAKEOFF_MIN_M * zk
    drop = min(TAKEOFF_MIN_M * zk, float(starts[down, 2].min()) - ground_z) if down.any() else TAKEOFF_MIN_M * zk
    return GroundLegs(up, down, float(ground_z), lift, drop)


def _breaks(m: StageMotion) -> np.ndarray:
    K = len(m.times_s)
    return np.arange(K) if m.phase_breaks is None else np.unique(np.asarray(m.phase_breaks, dtype=np.int64))


def _starts_vertical(m: StageMotion, g: GroundLegs) -> bool:
    """Every UAV taking off first climbs straight up, from the first instant, to at least the take-off
    altitude, reached at a phase boundary."""
    breaks = set(_breaks(m).tolist())
    for i in np.flatnonzero(g.takeoff):
        p = m.positions_m[i]
        moved = np.flatnonzero(np.linalg.norm(p[1:] - p[:-1], axis=1) > _EPS)
        if not len(moved) or moved[0] != 0:
            return False
        xy = np.linalg.norm(p[:, :2] - p[0, :2], axis=1) > _EPS
        top = int(np.argmax(xy)) - 1 if xy.any() else len(p) - 1
        if top < 1 or top not in breaks or np.any(np.diff(p[: top + 1, 2]) < -_EPS):
            return False
        if p[top, 2] < g.ground_z + g.lift - _EPS:
            return False
    return True


def _ends_vertical(m: StageMotion, g: GroundLegs) -> bool:
    """Every landing UAV's last motion is straight down onto its slot, from a phase boundary."""
    breaks = set(_breaks(m).tolist())
    for i in np.flatnonzero(g.landing):
        p = m.positions_m[i][::-1]
        xy = np.linalg.norm(p[:, :2] - p[0, :2], axis=1) > _EPS
        top = int(np.argmax(xy)) - 1 if xy.any() else len(p) - 1
        if top < 1 or (len(p) - 1 - top) not in breaks or np.any(np.diff(p[: top + 1, 2]) < -_EPS):
            return False
        if p[top, 2] <= p[0, 2] + _EPS:  # a hover at the slot, not a descent onto it
            return False
    return True


def _vertical_phase(a, b, climb_speed_mps: float) -> StageMotion:
    dz = float(np.abs(b[:, 2] - a[:, 2]).max())
    t = np.array([0.0, dz / climb_speed_mps])
    return StageMotion(t, np.stack([a, b], axis=1), np.zeros(len(a), np.int64), np.zeros(len(a)), "vertical")


def _vertical_span(m: StageMotion, first: int, last: int, movers: np.ndarray, sign: float) -> bool:
    """Whether grid instants ``first``..``last`` of ``m`` move every UAV along z only, each of ``movers`` (mask)
    monotonically in the direction ``sign`` (+1 up, -1 down)."""
    p = m.positions_m[:, first : last + 1]
    if np.abs(p[:, :, :2] - p[:, :1, :2]).max(initial=0.0) > _EPS:
        return False
    return not np.any(sign * np.diff(p[movers, :, 2], axis=1) < -_EPS)


def _join(first: StageMotion, second: StageMotion, merge: bool = False) -> StageMotion:
    """``first`` then ``second`` (which starts where ``first`` ends) as one motion; the rising numbers, delays,
    strategy and notes of the method's part (the longer one). ``merge``: without the phase boundary where they
    meet (``first``'s last phase and ``second``'s first are one phase)."""
    main = second if second.strategy != "vertical" else first
    t = np.concatenate([first.times_s, second.times_s[1:] + first.times_s[-1]])
    pos = np.concatenate([first.positions_m, second.positions_m[:, 1:]], axis=1)
    k = len(first.times_s) - 1
    if first.phase_breaks is None and second.phase_breaks is None and not merge:
        breaks = None
    else:
        breaks = tuple(_breaks(first).tolist()) + tuple((_breaks(second)[1:] + k).tolist())
        if merge:
            breaks = tuple(b for b in breaks if b != k)
    return replace(main, times_s=t, positions_m=pos, phase_breaks=breaks)


def _phase_clear(a, b, d: float) -> bool:
    """Whether the straight shared-time motion from ``a`` to ``b`` (N, 3) keeps every pair at least ``d`` apart:
    a pair's relative position is r0 + s dr for s in [0, 1], its closest approach in closed form (exact)."""
    if len(a) < 2:
        return True
    reach = float(np.linalg.norm(b - a, axis=1).max())
    pairs = cKDTree(a).query_pairs(d + 2.0 * reach, output_type="ndarray")
    if not len(pairs):
        return True
    i, j = pairs[:, 0], pairs[:, 1]
    r0, dr = a[i] - a[j], (b[i] - b[j]) - (a[i] - a[j])
    dd = np.einsum("ij,ij->i", dr, dr)
    s = np.clip(np.divide(-np.einsum("ij,ij->i", r0, dr), dd, out=np.zeros_like(dd), where=dd > 0), 0.0, 1.0)
    return bool(np.linalg.norm(r0 + s[:, None] * dr, axis=1).min() >= d - 1e-9)


def with_ground_legs(avoid, starts, goals, limits, g: GroundLegs, zk: float = 1.0) -> StageMotion:
    """The stage's motion by the avoidance ``avoid(starts, goals, limits)`` with its take-off and landing
    (module docstring; ``zk`` the zone's vertical scale, for the notes in metres): ``avoid`` is called once, from
    the lifted starts to the raised goals. A take-off or landing phase is used only where it keeps every pair at
    least the safe distance apart (a UAV standing below another one would climb into it) and the method plans
    the rest; otherwise the method's own motion from the ground stays, with a note unless it already starts
    (ends) with a vertical climb (descent) (the export then says what the firmware does at the ground)."""
    if not g.any:
        return avoid(starts, goals, limits)
    drop = g.lift if g.drop is None else g.drop
    up, down = bool(g.takeoff.any()), bool(g.landing.any())
    lifted, raised = np.array(starts, dtype=float), np.array(goals, dtype=float)
    lifted[g.takeoff, 2] = g.ground_z + g.lift
    raised[g.landing, 2] = g.ground_z + drop
    d = float(limits.safe_distance_m)
    motion = None
    if (not up or _phase_clear(starts, lifted, d)) and (not down or _phase_clear(raised, goals, d)):
        try:
            motion = avoid(lifted, raised, limits)
        except UnsafePlanError:
            motion = None
    if motion is None:
        kept = avoid(starts, goals, limits)
        if (not up or _starts_vertical(kept, g)) and (not down or _ends_vertical(kept, g)):
            return kept
        note = "take-off and landing not planned as phases of their own: a UAV would climb or descend into another"
        return replace(kept, notes=tuple(kept.notes) + (note,))
    notes = []
    if up:
        b = _breaks(motion)
        ends = b[b > 0]
        merge = len(ends) > 0 and _vertical_span(motion, 0, int(ends[0]), g.takeoff, 1.0)
        motion = _join(_vertical_phase(starts, lifted, limits.climb_speed_mps), motion, merge)
        notes.append(
            f"take-off: {int(g.takeoff.sum())} UAV(s) climb straight up first, to {g.lift / zk:g} m above the ground"
            + (" or higher (the method's first climb, one phase with the take-off)" if merge else "")
        )
    if down:
        b, last = _breaks(motion), len(motion.times_s) - 1
        begins = b[b < last]
        merge = len(begins) > 0 and _vertical_span(motion, int(begins[-1]), last, g.landing, -1.0)
        motion = _join(motion, _vertical_phase(raised, goals, limits.climb_speed_mps), merge)
        notes.append(
            f"landing: {int(g.landing.sum())} UAV(s) descend straight down last, from {drop / zk:g} m up"
            + (" or higher (the method's last descent, one phase with the landing)" if merge else "")
        )
    return replace(motion, notes=tuple(motion.notes) + tuple(notes))
