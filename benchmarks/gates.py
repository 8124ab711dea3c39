"""ArduPilot's UTC gates inside the plan, on held-out formation sets: one timeline for plan.json and the missions.

    python benchmarks/gates.py                         # 10 and 24 UAVs, planar and 3D, J = 0.5 s
    python benchmarks/gates.py --sizes 10,24,60 --seeds 7301,7302,7303 --runs 10

Every set is benchmarks/timing.py's seeded family (a start grid and three formations) with seeds that were not
used while the gates were developed (tests/test_gates.py uses a 6-UAV grid -> circle -> line). Per set it plans
with ``--profile mission --start-jitter-s J`` twice: for PX4 (no gates; every stage planned for J) and for
ArduPilot with ``--start-time 12:00:00`` (gates held in the plan; every stage planned for the GPS clock error),
writes the folder and the ArduPilot missions (``.waypoints``), and prints:

* the makespans (T PX4, T gated) and the gate slack the gated plan holds (summed over the formations);
* the clocks' spread the gated stages were planned for and the verifier's bound (``report.margins.worst_m``);
* ``gates ~ plan``: the largest difference between a UTC gate encoded in any mission (read back by pymavlink,
  tests/replay_model.py) and plan.json's departure instant of that formation (must be 0);
* an independent replay (tests/replay_model.py: trapezoids without a jerk limit, every mission started at an
  offset uniform in [0, J] before the start time, ``--runs`` runs): the smallest separation (exact,
  ``replay_model.min_separation``) and the largest |arrival - plan.json's end_time_s| over the formations (``late s``).

The last line gives the worst over the sets. Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import replay_model as rm  # noqa: E402
from timing import add_set_arguments, chosen_sets, formation_set  # noqa: E402

import formation4d as f4d  # noqa: E402
from formation4d.cli import plan_files  # noqa: E402
from formation4d.export import Origin, write_exports  # noqa: E402
from formation4d.files import write_outputs  # noqa: E402

HELD_OUT = [(10, True, 7201), (10, False, 7202), (24, True, 7203), (24, False, 7204)]
START_S = 12 * 3600.0
ORIGIN = Origin(-35.363261, 149.165230, 584.0)


def replay(d: Path, J: float, runs: int, seed: int):
    """(smallest separation, largest |arrival - plan.json end_time_s|, largest |encoded gate - gate_at_s|)."""
    doc = json.loads((d / "plan.json").read_text())
    ms = rm.load(d, "wpl", "ardupilot")
    gates = [0.0] + [st["gate_at_s"] for st in doc["stages"] if st["gate_at_s"] is not None]
    gate_diff = 0.0
    for steps in ms.steps:
        enc = rm.utc_gates_s(steps, START_S)
        gate_diff = max(gate_diff, max(abs(a - b) for a, b in zip(enc, gates)) if len(enc) == len(gates) else math.inf)
    forms = [np.asarray(f["slots"], float) for f in doc["scenario"]["formations"]]
    rng = np.random.default_rng(seed)
    d_min, late = math.inf, 0.0
    for _ in range(runs):
        flights = rm.replay(ms, rng.uniform(0.0, J, ms.n) - J - 1.0)
        d_min = min(d_min, rm.min_separation(flights)[0])
        for k, st in enumerate(doc["stages"], start=1):
            slot = forms[k][np.asarray(st["assignment"]["uav_to_slot"]) - 1]
            reach = [min(f.arrive[np.linalg.norm(f.targets - s, axis=1) < 0.01]) for f, s in zip(flights, slot)]
            late = max(late, abs(max(reach) - st["end_time_s"]))
    return d_min, late, gate_diff


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_set_arguments(ap)
    args = ap.parse_args()
    sets = chosen_sets(args, HELD_OUT, 7301)
    J = args.jitter
    print(
        f"start jitter J = {J:g} s, start time 12:00:00 UTC; replay: {args.runs} runs, missions started up to J apart"
    )
    print(
        f"{'set':>22} {'T PX4 s':>8} {'T gated':>8} {'slack s':>7} {'spread s':>8} {'bound m':>8} "
        f"{'gates~plan':>10} {'replay m':>8} {'late s':>7} {'d m':>4} {'plan s':>7}"
    )
    worst = {"gate": 0.0, "late": 0.0, "margin": math.inf}
    for n, planar, seed in sets:
        name = f"{n} UAVs {'planar' if planar else '3D'} #{seed}"
        forms, d = formation_set(n, seed, planar)
        kw = dict(profile="mission", start_jitter_s=J)
        try:
            px4 = f4d.plan(forms, d, firmware="px4", **kw)
            c0 = time.perf_counter()
            gated = f4d.plan(forms, d, firmware="ardupilot", start_time_utc_s=START_S, **kw)
            el = time.perf_counter() - c0
        except f4d.FormationError as exc:
            print(f"{name:>22}  no plan: {str(exc)[:200]}")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp) / "plan"
            write_outputs(folder, plan_files(gated, name, [f"f{k}" for k in range(len(forms))]))
            write_exports(folder, origin=ORIGIN, formats=("wpl",), firmware="ardupilot")
            rep, late, gate_diff = replay(folder, J, args.runs, seed)
        slack = sum(s.gate_s for s in gated.stages)
        spread = max(s.jitter_s for s in gated.stages)
        worst["gate"], worst["late"] = max(worst["gate"], gate_diff), max(worst["late"], late)
        worst["margin"] = min(worst["margin"], rep - d)
        print(
            f"{name:>22} {px4.duration_s:8.2f} {gated.duration_s:8.2f} {slack:7.2f} {spread:8.3f} "
            f"{gated.report.margins.worst_m:8.3f} {gate_diff:10.3g} {rep:8.3f} {late:7.3f} {d:4g} {el:7.1f}"
        )
    print(
        f"worst over the sets: encoded gate - plan.json departure {worst['gate']:.3g} s; |arrival - plan.json| "
        f"{worst['late']:.3f} s; replayed min separation - d {worst['margin']:+.3f} m"
    )


if __name__ == "__main__":
    main()
