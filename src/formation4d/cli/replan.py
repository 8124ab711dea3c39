"""``formation4d replan DIR --lost 3,17 --at-formation K --out NEW``: the plan in DIR with drones lost at
formation K -- unchanged up to it, then the lost UAVs land below their slots and the rest fly on.

Only the stages after formation K are planned: DIR's own motion up to the instant its UAVs leave formation K
(``segments.csv``, cut there) and its stage facts (``plan.json``) are kept as a
:class:`~formation4d.plan.PlanPrefix`, :func:`formation4d.plan.plan` plans the rest from DIR's formation-K
positions and verifies the whole joined motion like any plan, and the written plan is checked to equal DIR up
to formation K (at every breakpoint and 257 instants, within 1e-6 m) before anything is written.

``--at-time T`` instead: drones lost at an instant of DIR's mission clock (:func:`replan_at_time`). DIR's motion
is kept up to T exactly, every UAV brakes to rest along its current straight path
(:mod:`formation4d.timelaw.brake`: one shared law in a shared-profile phase, so every pair stays on the relative
segment already verified), the interrupted stage and the later ones are planned from the stopped positions (a
:class:`~formation4d.plan.PlanPrefix` interrupted at T), the lost UAVs landing below where they stopped; the
whole joined motion is verified and checked against DIR before T. In a hold nobody moves: the hold ends at T."""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..assignment import Assignment, load_solver
from ..avoidance import StageMotion
from ..errors import InputError
from ..files import PLAN_OUTPUTS, check_out_dir, read_plan_json, read_segments, write_outputs
from ..params import Limits
from ..plan import Plan, PlanPrefix, StagePlan, plan
from ..timelaw import MakespanBound
from ..timelaw.brake import Braking, brake_fleet
from ..trajectory import Trajectory, taylor_shift
from ..trajectory import join as join_trajectories
from .args import seconds, whole_number
from .plan import plan_files

__all__ = ["add_parser", "cmd_replan", "replan_kwargs", "prefix_from_folder", "replan_plan", "prefix_deviation_m",
           "locate_time", "replan_at_time", "loss_facts"]

PREFIX_TOLERANCE_M = 1e-6
"""How far (at most) the re-planned motion may be from DIR's anywhere up to formation K."""


def _uav_list(text: str) -> list[int]:
    try:
        out = sorted({int(p) for p in text.split(",") if p.strip()})
    except ValueError:
        out = []
    if not out or out[0] < 1:
        raise argparse.ArgumentTypeError(f"expected UAV numbers like 3,17, got {text!r}")
    return out


def add_parser(subparsers):
    p = subparsers.add_parser("replan", help="re-plan a plan folder around drones lost at a formation: unchanged up "
                                             "to it, then the lost UAVs land and the rest fly on")
    p.add_argument("dir", metavar="DIR", help="a folder written by formation4d plan or demo")
    p.add_argument("--lost", type=_uav_list, required=True, metavar="3,17", help="the lost UAVs (1-based)")
    when = p.add_mutually_exclusive_group(required=True)
    when.add_argument("--at-formation", type=whole_number(0, "a formation number >= 0"), metavar="K",
                      help="the formation at which they are lost (0 = before the first transition)")
    when.add_argument("--at-time", type=seconds, metavar="T",
                      help="the instant (seconds of DIR's mission clock) at which they are lost, mid-transition or "
                           "in a hold: every UAV brakes to rest along its path, the lost ones then land below")
    p.add_argument("--out", required=True, metavar="NEW", help="the new plan folder")
    p.set_defaults(func=cmd_replan)
    return p


def replan_kwargs(doc: dict, where: str) -> tuple[list, list, dict]:
    """(formations, names, keyword arguments of :func:`formation4d.plan.plan`) that reproduce the plan whose
    ``plan.json`` is ``doc``."""
    sc = doc["scenario"]
    try:
        forms = [np.asarray(f["slots"], dtype=float) for f in sc["formations"]]
        names = [str(f["name"]) for f in sc["formations"]]
        inf = float("inf")
        spares = sc.get("spares", "home")
        if isinstance(spares, dict):
            spares = ("park", np.asarray(spares["park"], dtype=float))
        layers = float(sc["layer_spacing_m"])
        if layers == float(sc.get("vertical_safe_distance_m") or sc["safe_distance_m"]):
            layers = None  # the default (what plan.json records for it), which a position error widens
        kw = dict(safe_distance_m=float(sc["safe_distance_m"]), speed_mps=float(sc["speed_mps"]),
                  climb_speed_mps=float(sc["climb_speed_mps"]), method=sc["method"], cost=sc["cost"],
                  layer_spacing_m=layers, strategy=sc.get("strategy"),
                  accel_mps2=inf if sc.get("accel_mps2") is None else float(sc["accel_mps2"]),
                  climb_accel_mps2=inf if sc.get("climb_accel_mps2") is None else float(sc["climb_accel_mps2"]),
                  jerk_mps3=sc.get("jerk_mps3"), profile=sc.get("profile", "shared"),
                  position_error_m=float(sc.get("position_error_m") or 0.0),
                  start_jitter_s=float(sc.get("start_jitter_s") or 0.0),
                  vertical_safe_distance_m=sc.get("vertical_safe_distance_m"),
                  hold_s=sc.get("holds_s") or 0.0, spares=spares, ground_z_m=float(sc.get("ground_z_m") or 0.0))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{where}: plan.json does not say how the plan was made ({exc}); re-plan it with this "
                         "version of formation4d first") from None
    if sc.get("lost_uavs"):
        raise InputError(f"{where}: this plan already lost UAV(s) {sc['lost_uavs']}; re-plan from the original")
    return forms, names, kw


def _cut(traj: Trajectory, t_s: float, where: str):
    """(``traj`` on [its start, t_s] -- its own pieces, the one containing t_s split there by an exact Taylor
    shift unless t_s is a breakpoint (within 1e-9 s) -- or None when that is empty, and every UAV's position
    (N, 3) at t_s as the motion after it starts)."""
    head, state = _cut_state(traj, t_s, where)
    return head, state[:, 0]


def _cut_state(traj: Trajectory, t_s: float, where: str):
    """(:func:`_cut`'s head, the coefficients (N, 4, 3) of the motion that runs on from the cut: position,
    velocity, half the acceleration, a sixth of the jerk -- the right-hand values at a breakpoint)."""
    times = traj.times_s
    if not times[0] - 1e-9 <= t_s < times[-1]:
        raise InputError(f"{where}: segments.csv runs from {times[0]:g} s to {times[-1]:g} s; the re-plan starts at "
                         f"{t_s:g} s")
    j = int(np.argmin(np.abs(times - t_s)))
    if abs(times[j] - t_s) <= 1e-9 * max(1.0, abs(t_s)):
        head = Trajectory(times[:j + 1].copy(), traj.coeffs[:, :j].copy()) if j > 0 else None
        return head, np.array(traj.coeffs[:, j])
    p = int(np.searchsorted(times, t_s) - 1)
    head = Trajectory(np.append(times[:p + 1], t_s), traj.coeffs[:, :p + 1].copy())
    return head, taylor_shift(traj.coeffs[:, p], t_s - times[p])


def _stage(st: dict, forms, traj: Trajectory, n: int) -> StagePlan:
    """One kept stage as ``plan.json`` records it; its motion is DIR's positions at the stage's rest instants
    (the straight lines between them are not what was flown: the kept motion is the prefix trajectory)."""
    k = int(st["index"])
    a = st["assignment"]
    slot = np.array([-1 if j is None else int(j) - 1 for j in a["uav_to_slot"]], dtype=np.int64)
    m = len(forms[k])
    if len(slot) != n or slot.max(initial=-1) >= m or slot.min(initial=-1) < -1:
        raise ValueError(f"stage {k}: uav_to_slot is not {n} slot numbers of 1..{m} (or null)")
    slot.setflags(write=False)
    asg = Assignment(slot, str(a["cost"]), float(a["total_distance_m"]), float(a["total_squared_m2"]),
                     bool(a["optimal"]), float(a["gap"]), None if m == n else m)
    start_s = float(st["start_time_s"])
    rest = np.asarray(st["rest_times_s"], dtype=float)
    motion = StageMotion(rest - start_s, traj.positions_at(rest), np.asarray(st["rising_numbers"], dtype=np.int64),
                         np.asarray(st["delays_s"], dtype=float), str(st["strategy"]),
                         tuple(str(x) for x in st["notes"]))
    bound = None if st.get("bound_s") is None else MakespanBound(float(st["bound_s"]), bool(st["bound_exact"]))
    return StagePlan(k, asg, motion, start_s, float(st["end_time_s"]), float(st["assignment_time_s"]),
                     float(st["avoidance_time_s"]), bool(st["capt_safe"]), bound, tuple(rest.tolist()),
                     float(st["hold_s"]))


def prefix_from_folder(doc: dict, traj: Trajectory, at_formation: int, forms, where: str = "DIR",
                       hold_until_s: float | None = None) -> PlanPrefix:
    """The first ``at_formation`` (K) stages of the plan whose ``plan.json`` is ``doc`` and ``segments.csv``
    motion ``traj``, kept as they are: stages 1..K as ``plan.json`` records them, ``traj`` up to the instant the
    UAVs leave formation K (``leaves_at_s``; the start's hold for K = 0), and the positions there -- exactly the
    formation-K slots ``plan.json`` assigns (and the start for K = 0), checked within 1e-6 m against ``traj``;
    a spare where ``traj`` has it. ``hold_until_s`` (within formation K's hold) cuts that hold short there: the
    UAVs leave formation K at that instant (stage K's ``hold_s`` shortened)."""
    k, n = at_formation, traj.n_uavs
    try:
        stages = tuple(_stage(st, forms, traj, n) for st in doc["stages"][:k])
        if [s.index for s in stages] != list(range(1, k + 1)) or len(doc["stages"]) != len(forms) - 1:
            raise ValueError(f"expected stages 1..{len(forms) - 1}")
        holds = doc["scenario"].get("holds_s") or [0.0]
        if hold_until_s is not None and k:
            stages = stages[:-1] + (replace(stages[-1], hold_s=hold_until_s - stages[-1].end_time_s),)
        leave_s = stages[-1].leaves_at_s if k else float(holds[0] if hold_until_s is None else hold_until_s)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(f"{where}: plan.json does not describe its stages ({exc}); re-plan it with this version of "
                         "formation4d first") from None
    head, at = _cut(traj, leave_s, where)
    if k:
        used = stages[-1].assignment.slot_of_uav >= 0
        exact = np.array(at)
        exact[used] = forms[k][stages[-1].assignment.slot_of_uav[used]]
    else:
        exact = np.asarray(forms[0], dtype=float)
    off = np.linalg.norm(exact - at, axis=1)
    if off.max() > PREFIX_TOLERANCE_M:
        u = int(np.argmax(off))
        raise InputError(f"{where}: segments.csv does not put UAV {u + 1} at its place in formation {k} (off by "
                         f"{off[u]:.3g} m at {leave_s:g} s): segments.csv and plan.json disagree")
    return PlanPrefix(stages, head, exact)


def replan_plan(doc: dict, traj: Trajectory, lost_uavs, at_formation: int, where: str = "DIR") -> Plan:
    """The plan whose ``plan.json`` is ``doc`` and ``segments.csv`` motion ``traj``, with ``lost_uavs``
    (0-based) lost at formation ``at_formation``: stages 1..K kept as they are (:func:`prefix_from_folder`), the
    rest planned with the lost UAVs landing and the whole verified (:func:`formation4d.plan.plan`)."""
    forms, names, kw = replan_kwargs(doc, where)
    prefix = prefix_from_folder(doc, traj, at_formation, forms, where)
    return plan(forms, names=names, lost_uavs=list(lost_uavs), lost_after_formation=at_formation, prefix=prefix,
                **kw)


def locate_time(doc: dict, t_s: float, where: str = "DIR") -> tuple[str, int]:
    """Where the instant ``t_s`` falls in the plan whose ``plan.json`` is ``doc``: ``("hold", K)`` when every UAV
    is at rest there (the start's wait, K = 0, or formation K's hold, its ends included) or ``("stage", k)`` when
    it is inside stage k's flight. Refuses (exit 2) an instant outside 0 < T < the mission's end, and one in the
    last formation's hold (nothing is left to re-plan)."""
    try:
        stages = doc["stages"]
        end = float(stages[-1]["leaves_at_s"])
        wait = float((doc["scenario"].get("holds_s") or [0.0])[0])
        spans = [(float(st["end_time_s"]), float(st["leaves_at_s"])) for st in stages]
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(f"{where}: plan.json does not describe its stages ({exc}); re-plan it with this version of "
                         "formation4d first") from None
    if not 0 < t_s < end:
        raise InputError(f"--at-time: expected an instant of the plan's mission clock, 0 < T < {end:g} s (its end), "
                         f"got {t_s:g} s")
    tol = 1e-9 * max(1.0, end)
    if t_s <= wait + tol:
        return "hold", 0
    for k, (formed, leaves) in enumerate(spans, start=1):
        if t_s < formed - tol:
            return "stage", k
        if t_s <= leaves + tol:
            if k == len(spans):
                raise InputError(f"--at-time: at {t_s:g} s the plan holds its last formation ({k}, formed at "
                                 f"{formed:g} s): nothing is left to re-plan")
            return "hold", k
    raise InputError(f"--at-time: {t_s:g} s is after the plan's last stage")  # (not reached: t_s < end)


def _holds(doc: dict) -> list:
    """One hold per formation, as the plan flew them."""
    return [float((doc["scenario"].get("holds_s") or [0.0])[0])] + [float(st["hold_s"]) for st in doc["stages"]]


def replan_at_time(doc: dict, traj: Trajectory, lost_uavs, t_s: float, where: str = "DIR") -> tuple[Plan, Braking | None]:
    """The plan whose ``plan.json`` is ``doc`` and ``segments.csv`` motion ``traj``, with ``lost_uavs``
    (0-based) lost at the instant ``t_s`` of its mission clock. Returns ``(plan, braking)``.

    In a hold (everyone at rest): the hold ends at ``t_s`` and the next stage is re-planned from there, the lost
    UAVs landing below their slots (``braking`` None). Mid-transition, in stage k: ``traj`` is kept up to
    ``t_s`` exactly (:func:`_cut`), every UAV brakes to rest along its phase move from its state there
    (:func:`formation4d.timelaw.brake.brake_fleet`: one shared law where the phase is shared-profile, else each
    UAV at its own limits), and stage k (the lost UAVs landing below where they stopped) and the later stages are
    planned from the stopped positions by :func:`formation4d.plan.plan` with a :class:`PlanPrefix` interrupted
    at ``t_s``; the whole joined motion -- the braking and the descents included -- is verified like any plan."""
    forms, names, kw = replan_kwargs(doc, where)
    where_, k = locate_time(doc, t_s, where)
    holds = _holds(doc)
    if where_ == "hold":
        holds[k] = t_s - (float(doc["stages"][k - 1]["end_time_s"]) if k else 0.0)
        prefix = prefix_from_folder(doc, traj, k, forms, where, hold_until_s=t_s)
        pl = plan(forms, names=names, lost_uavs=list(lost_uavs), lost_after_formation=k, prefix=prefix,
                  **{**kw, "hold_s": holds})
        return pl, None
    base = prefix_from_folder(doc, traj, k - 1, forms, where)
    head, state = _cut_state(traj, t_s, where)
    t_cut = float(head.times_s[-1])
    try:
        rest = np.asarray(doc["stages"][k - 1]["rest_times_s"], dtype=float)
        before = rest[rest <= t_cut + 1e-9]
        ra, rb = float(before.max()), float(rest[rest > t_cut + 1e-9].min())
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{where}: plan.json does not give stage {k}'s rest instants around {t_s:g} s ({exc})") from None
    moves = (traj.positions_at([rb]) - traj.positions_at([ra]))[:, 0]
    vel, acc = state[:, 1], 2 * state[:, 2]
    if abs(t_cut - ra) <= 1e-9 * max(1.0, t_cut):  # at a phase boundary: everyone at rest
        vel, acc = np.zeros_like(vel), np.zeros_like(acc)
    limits = Limits(kw["safe_distance_m"], kw["speed_mps"], kw["climb_speed_mps"], accel_mps2=kw["accel_mps2"],
                    climb_accel_mps2=kw["climb_accel_mps2"], jerk_mps3=kw["jerk_mps3"])
    braking = brake_fleet(t_cut, state[:, 0], vel, acc, moves, limits)
    motion = head if braking.trajectory is None else join_trajectories([head, braking.trajectory])
    rests = tuple(sorted(set(before.tolist()) | {float(motion.times_s[-1])}))
    prefix = PlanPrefix(base.stages, motion, braking.positions_m, interrupted_at_s=t_cut, rest_times_s=rests)
    pl = plan(forms, names=names, lost_uavs=list(lost_uavs), lost_after_formation=k - 1, prefix=prefix,
              **{**kw, "hold_s": holds})
    return pl, braking


def loss_facts(pl: Plan, lost_uavs, t_s: float, braking: Braking | None, where_: str, k: int) -> Plan:
    """``pl`` with ``plan.json``'s record of the loss in its settings (the instant, where in the plan, the braking,
    where every lost UAV landed) and a note saying the same."""
    end = pl.trajectory.positions_at([pl.trajectory.times_s[-1]])[:, 0]
    landed = {str(int(u) + 1): [float(v) for v in end[u]] for u in lost_uavs}
    law = "none (everyone at rest)" if braking is None or braking.trajectory is None else (
        "one shared law (the phase's shared profile)" if braking.shared else "each UAV at its own limits")
    facts = {"lost_at_s": float(t_s), "lost_in": f"stage {k}" if where_ == "stage" else f"formation {k} hold",
             "braking": {"law": law, "from_s": float(t_s if braking is None else braking.start_s),
                         "until_s": float(t_s if braking is None else braking.end_s)},
             "lost_landed_m": landed}
    who = ", ".join(str(int(u) + 1) for u in lost_uavs)
    if where_ == "stage":
        note = (f"UAV(s) {who} lost at t = {t_s:g} s in stage {k}: every UAV braked to rest along its path "
                f"({law}) by {facts['braking']['until_s']:g} s; stage {k} re-planned from there, the lost UAVs landing "
                "below where they stopped")
    else:
        note = (f"UAV(s) {who} lost at t = {t_s:g} s in formation {k}'s hold: the hold ends there; stage {k + 1} "
                "re-planned from it, the lost UAVs landing below their slots")
    return replace(pl, settings={**pl.settings, **facts}, notes=tuple(pl.notes) + (note,))


def prefix_deviation_m(new: Trajectory, old: Trajectory, until_s: float) -> float:
    """The largest distance between two motions of the same fleet from 0 s to ``until_s``: at every
    breakpoint of either in that span and 257 evenly spaced instants."""
    t = np.concatenate([new.times_s[new.times_s <= until_s], old.times_s[old.times_s <= until_s],
                        np.linspace(0.0, until_s, 257), [0.0, until_s]])
    return float(np.abs(new.positions_at(np.unique(t)) - old.positions_at(np.unique(t))).max())


def cmd_replan(args) -> int:
    d = Path(args.dir)
    out = check_out_dir(Path(args.out))  # an existing file or an unwritable place: exit 2 before planning
    doc = read_plan_json(d / "plan.json")
    forms, names, kw = replan_kwargs(doc, str(d))
    n = len(forms[0])
    k = args.at_formation
    if k is not None and k >= len(forms) - 1:
        raise InputError(f"--at-formation: the plan has formations 0..{len(forms) - 1}; after formation {k} nothing "
                         "is left to re-plan")
    if args.lost[-1] > n:
        raise InputError(f"--lost: the plan has UAVs 1..{n}, got {args.lost[-1]}")
    if k is None:
        where_, k = locate_time(doc, args.at_time, str(d))  # a bad T: exit 2 before reading the motion
    old = read_segments(d / "segments.csv")
    if old.n_uavs != n:
        raise InputError(f"{d}: segments.csv has {old.n_uavs} UAVs, plan.json {n}")
    load_solver(n)  # imports are not planning: the solvers a re-plan with losses uses (dense for rectangular stages)
    load_solver(0)
    lost = [u - 1 for u in args.lost]
    t0 = time.perf_counter()
    if args.at_time is None:
        pl = replan_plan(doc, old, lost, k, str(d))
        # everything up to formation K (its hold included) must be what DIR flies: a bug must never slip through
        cut = pl.stages[k - 1].leaves_at_s if k else float(pl.settings["holds_s"][0])
        what, until = f"at formation {k} (t = {cut:.2f} s)", f"up to formation {k}"
    else:
        pl, braking = replan_at_time(doc, old, lost, args.at_time, str(d))
        cut = args.at_time if braking is None else braking.start_s
        pl = loss_facts(pl, lost, args.at_time, braking, where_, k)
        stop = "" if braking is None or braking.trajectory is None else (
            f", braked to rest by {braking.end_s:.2f} s ({'one shared law' if braking.shared else 'each UAV at its limits'})")
        what = (f"at t = {args.at_time:g} s ({'in stage' if where_ == 'stage' else 'in the hold of formation'} {k}"
                f"{stop})")
        until = f"before t = {args.at_time:g} s"
    dev = prefix_deviation_m(pl.trajectory, old, cut)
    if dev > PREFIX_TOLERANCE_M:
        raise InputError(f"{d}: the re-plan does not keep the plan {until} (off by {dev:.3g} m)")
    elapsed = time.perf_counter() - t0
    scenario_name = doc["scenario"].get("name") or d.name
    written = write_outputs(out, plan_files(pl, scenario_name, names, doc.get("origin")), remove=PLAN_OUTPUTS)
    print(pl.report.summary())
    print(f"re-planned {n} UAVs with UAV(s) {', '.join(map(str, args.lost))} lost {what}: "
          f"unchanged before it (within {dev:.1e} m); {pl.duration_s:.2f} s of flight, planned and verified in "
          f"{elapsed:.3f} s; wrote {len(written)} files to {out}", file=sys.stdout)
    return 0
