"""``formation4d replan DIR --lost 3,17 --at-formation K --out NEW``: the plan in DIR with drones lost at
formation K -- unchanged up to it, then the lost UAVs land below their slots and the rest fly on."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..files import PLAN_OUTPUTS, check_out_dir, read_plan_json, read_segments, write_outputs
from ..plan import plan
from .args import whole_number
from .plan import plan_files

__all__ = ["add_parser", "cmd_replan", "replan_kwargs"]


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
        kw = dict(safe_distance_m=float(sc["safe_distance_m"]), speed_mps=float(sc["speed_mps"]),
                  climb_speed_mps=float(sc["climb_speed_mps"]), method=sc["method"], cost=sc["cost"],
                  layer_spacing_m=float(sc["layer_spacing_m"]), strategy=sc.get("strategy"),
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
    t0 = time.perf_counter()
    pl = plan(forms, names=names, lost_uavs=[u - 1 for u in args.lost], lost_after_formation=k, **kw)
    elapsed = time.perf_counter() - t0
    # everything up to formation K must be what DIR flies
    cut = 0.0 if k == 0 else pl.stages[k - 1].end_time_s
    t = np.unique(np.concatenate([pl.trajectory.times_s[pl.trajectory.times_s <= cut], np.linspace(0.0, cut, 257)]))
    dev = float(np.abs(pl.trajectory.positions_at(t) - old.positions_at(t)).max()) if cut > 0 else 0.0
    if dev > 1e-6:
        raise InputError(f"{d}: the plan cannot be reproduced up to formation {k} (off by {dev:.3g} m): it was "
                         "made by another version of formation4d; re-plan it first")
    scenario_name = doc["scenario"].get("name") or d.name
    written = write_outputs(out, plan_files(pl, scenario_name, names), remove=PLAN_OUTPUTS)
    print(pl.report.summary())
    print(f"re-planned {n} UAVs with UAV(s) {', '.join(map(str, args.lost))} lost at formation {k} (t = {cut:.2f} s): "
          f"unchanged before it (within {dev:.1e} m); {pl.duration_s:.2f} s of flight, planned and verified in "
          f"{elapsed:.3f} s; wrote {len(written)} files to {out}", file=sys.stdout)
    return 0
