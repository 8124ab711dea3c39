"""``formation4d replan DIR --lost 3,17 --at-formation K --out NEW``: the plan in DIR with drones lost at
formation K -- unchanged up to it, then the lost UAVs land below their slots and the rest fly on.

Only the stages after formation K are planned: DIR's own motion up to the instant its UAVs leave formation K
(``segments.csv``, cut there) and its stage facts (``plan.json``) are kept as a
:class:`~formation4d.plan.PlanPrefix`, :func:`formation4d.plan.plan` plans the rest from DIR's formation-K
positions and verifies the whole joined motion like any plan, and the written plan is checked to equal DIR up
to formation K (at every breakpoint and 257 instants, within 1e-6 m) before anything is written."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ..assignment import Assignment, load_solver
from ..avoidance import StageMotion
from ..errors import InputError
from ..files import PLAN_OUTPUTS, check_out_dir, read_plan_json, read_segments, write_outputs
from ..plan import Plan, PlanPrefix, StagePlan, plan
from ..timelaw import MakespanBound
from ..trajectory import Trajectory, taylor_shift
from .args import whole_number
from .plan import plan_files

__all__ = ["add_parser", "cmd_replan", "replan_kwargs", "prefix_from_folder", "replan_plan", "prefix_deviation_m"]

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
    p.add_argument("--at-formation", type=whole_number(0, "a formation number >= 0"), required=True, metavar="K",
                   help="the formation at which they are lost (0 = before the first transition)")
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
    times = traj.times_s
    if not times[0] - 1e-9 <= t_s < times[-1]:
        raise InputError(f"{where}: segments.csv runs from {times[0]:g} s to {times[-1]:g} s; the re-plan starts at "
                         f"{t_s:g} s")
    j = int(np.argmin(np.abs(times - t_s)))
    if abs(times[j] - t_s) <= 1e-9 * max(1.0, abs(t_s)):
        head = Trajectory(times[:j + 1].copy(), traj.coeffs[:, :j].copy()) if j > 0 else None
        return head, np.array(traj.coeffs[:, j, 0])
    p = int(np.searchsorted(times, t_s) - 1)
    head = Trajectory(np.append(times[:p + 1], t_s), traj.coeffs[:, :p + 1].copy())
    return head, taylor_shift(traj.coeffs[:, p], t_s - times[p])[:, 0]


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


def prefix_from_folder(doc: dict, traj: Trajectory, at_formation: int, forms, where: str = "DIR") -> PlanPrefix:
    """The first ``at_formation`` (K) stages of the plan whose ``plan.json`` is ``doc`` and ``segments.csv``
    motion ``traj``, kept as they are: stages 1..K as ``plan.json`` records them, ``traj`` up to the instant the
    UAVs leave formation K (``leaves_at_s``; the start's hold for K = 0), and the positions there -- exactly the
    formation-K slots ``plan.json`` assigns (and the start for K = 0), checked within 1e-6 m against ``traj``;
    a spare where ``traj`` has it."""
    k, n = at_formation, traj.n_uavs
    try:
        stages = tuple(_stage(st, forms, traj, n) for st in doc["stages"][:k])
        if [s.index for s in stages] != list(range(1, k + 1)) or len(doc["stages"]) != len(forms) - 1:
            raise ValueError(f"expected stages 1..{len(forms) - 1}")
        holds = doc["scenario"].get("holds_s") or [0.0]
        leave_s = stages[-1].leaves_at_s if k else float(holds[0])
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
    if k >= len(forms) - 1:
        raise InputError(f"--at-formation: the plan has formations 0..{len(forms) - 1}; after formation {k} nothing "
                         "is left to re-plan")
    if args.lost[-1] > n:
        raise InputError(f"--lost: the plan has UAVs 1..{n}, got {args.lost[-1]}")
    old = read_segments(d / "segments.csv")
    if old.n_uavs != n:
        raise InputError(f"{d}: segments.csv has {old.n_uavs} UAVs, plan.json {n}")
    load_solver(n)  # imports are not planning: the solvers a re-plan with losses uses (dense for rectangular stages)
    load_solver(0)
    t0 = time.perf_counter()
    pl = replan_plan(doc, old, [u - 1 for u in args.lost], k, str(d))
    # everything up to formation K (its hold included) must be what DIR flies: a bug must never slip through
    cut = pl.stages[k - 1].leaves_at_s if k else float(pl.settings["holds_s"][0])
    dev = prefix_deviation_m(pl.trajectory, old, cut)
    if dev > PREFIX_TOLERANCE_M:
        raise InputError(f"{d}: the re-plan does not keep the plan up to formation {k} (off by {dev:.3g} m)")
    elapsed = time.perf_counter() - t0
    scenario_name = doc["scenario"].get("name") or d.name
    written = write_outputs(out, plan_files(pl, scenario_name, names), remove=PLAN_OUTPUTS)
    print(pl.report.summary())
    print(f"re-planned {n} UAVs with UAV(s) {', '.join(map(str, args.lost))} lost at formation {k} (t = {cut:.2f} s): "
          f"unchanged before it (within {dev:.1e} m); {pl.duration_s:.2f} s of flight, planned and verified in "
          f"{elapsed:.3f} s; wrote {len(written)} files to {out}", file=sys.stdout)
    return 0
