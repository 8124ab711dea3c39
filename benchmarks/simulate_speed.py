"""What one Monte-Carlo run of ``formation4d simulate`` costs at scale, and its exact separation checked against the
pair-by-pair oracle.

    python benchmarks/simulate_speed.py                           # the held-out 300-UAV sets, 3 runs each
    python benchmarks/simulate_speed.py --sets 300:9505:planar --runs 5 --oracle

Per set (``benchmarks/timing.py``'s seeded family: a start grid and three formations, planar or 3D): the plan
without a margin (``formation4d.plan``, the shared profile), every UAV's PX4 mission legs as the exporter encodes
them (``formation4d.missions.replay.fly_nominal``: the plan's rest points, peak speeds and waits through the
firmware model), then ``--runs`` runs of :func:`formation4d.missions.replay.monte_carlo` -- the loop behind
``formation4d simulate``: every UAV started at an offset uniform in [0, 0.5] s, flown through the model, the exact
minimum separation of the replay (:func:`formation4d.verify.min_separation_trajectory`, thousands of short shared
pieces) and the curves of the median and worst run. Printed: the replayed trajectory's pieces, CPU seconds per
run (``time.process_time``: the figure to compare on a shared machine), the worst run's minimum, pair and instant;
with ``--oracle`` the same minimum from the pair-by-pair check (forced through ``ALL_PAIRS_MAX`` and
``ALL_PAIR_PIECES_MAX``; minutes at 300 UAVs) and whether minimum, pair and instant agree. The export's own check
is not run: the shared-profile plans of this family do not certify for the firmware family, and what is measured
here is the replay. Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import formation4d as f4d
from formation4d.cli import plan_files
from formation4d.missions.encoder import Timing, leg_peaks, rest_points
from formation4d.missions.facts import firmware_params
from formation4d.missions.model import flown_trajectory, fly
from formation4d.missions.replay import MonteCarlo, fly_nominal, monte_carlo

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import formation_set  # noqa: E402

HELD_OUT = ["300:9505:planar", "300:9506:3d", "300:9507:planar"]


def _set(spec: str):
    n, seed, kind = spec.split(":")
    return int(n), int(seed), kind == "planar"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default=",".join(HELD_OUT), help="N:SEED:planar|3d, comma-separated")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0, help="the Monte-Carlo seed")
    ap.add_argument("--oracle", action="store_true", help="also the pair-by-pair check of the worst run (slow)")
    args = ap.parse_args()
    print(f"{'set':>18} {'pieces':>7} {'cpu/run s':>9} {'worst min m':>12} {'pair':>9} {'t s':>8}  oracle")
    worst_cpu = 0.0
    for spec in args.sets.split(","):
        n, seed, planar = _set(spec)
        forms, d = formation_set(n, seed, planar)
        pl = f4d.plan(forms, d)
        doc = json.loads(plan_files(pl, spec, [f"f{k}" for k in range(len(forms))])["plan.json"])
        rest = rest_points(pl.trajectory)
        fw = firmware_params("px4", pl.limits)
        _, legs = fly_nominal(rest, leg_peaks(pl.trajectory, rest), fw, Timing())
        missions = [(p[0], ls) for (_, p), ls in zip(rest, legs)]
        u0 = time.process_time()
        sim = monte_carlo(missions, fw, {}, doc, MonteCarlo(args.runs, 0.5, 0.0, args.seed))
        cpu = (time.process_time() - u0) / args.runs
        worst_cpu = max(worst_cpu, cpu)
        w = sim.runs[sim.worst_run]
        oracle = ""
        rng = np.random.default_rng(args.seed)
        for _ in range(sim.worst_run + 1):  # the worst run's offsets, drawn as monte_carlo draws them
            offsets = rng.uniform(0.0, 0.5, n)
        traj = flown_trajectory([fly(s, ls, fw, start_offset_s=float(o)) for (s, ls), o in zip(missions, offsets)])
        pieces = traj.n_pieces
        if args.oracle:
            import formation4d.verify.polynomial as poly

            keep = poly.ALL_PAIRS_MAX, poly.ALL_PAIR_PIECES_MAX
            poly.ALL_PAIRS_MAX, poly.ALL_PAIR_PIECES_MAX = 10**9, 10**15
            try:
                ref = poly.min_separation_trajectory(traj, d)
            finally:
                poly.ALL_PAIRS_MAX, poly.ALL_PAIR_PIECES_MAX = keep
            same = (ref.min_distance_m, ref.pair, ref.t_s) == (w.min_separation_m, (w.uav_a, w.uav_b), w.t_s)
            oracle = f"{ref.min_distance_m:.9f} {'same' if same else 'DIFFERENT'}"
        print(
            f"{spec:>18} {pieces:>7} {cpu:>9.2f} {w.min_separation_m:>12.6f} {f'{w.uav_a}-{w.uav_b}':>9} "
            f"{w.t_s:>8.3f}  {oracle}"
        )
    print(f"worst CPU per run: {worst_cpu:.2f} s")


if __name__ == "__main__":
    main()
