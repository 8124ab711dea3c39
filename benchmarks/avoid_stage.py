"""One stage's avoidance at scale: a family variant's stage (its assignment solved directly, from one formation
to the next), the default strategy timed in CPU seconds.

    python benchmarks/avoid_stage.py 16000:61:3 2          # variant 16000:61:3 (benchmarks/family.py), stage 2
    python benchmarks/avoid_stage.py 16000:61:4 1 --relay  # stage 1 flown through the relay grid, verified

The stage's starts are formation k - 1 as given (all its slots; starts left without a slot dropped), its goals the
assigned slots; the planner's take-off re-plan of a ground stage is not repeated. Prints the assignment's and
the avoidance's CPU time (``time.process_time``: threads count in full) and what the avoidance chose.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import family  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variant", metavar="N:SEED:INDEX")
    ap.add_argument("stage", type=int, help="stage number (1: from the ground)")
    ap.add_argument("--relay", action="store_true", help="the relay grid instead of the default chain, verified")
    args = ap.parse_args()
    from formation4d import verify
    from formation4d.assignment import assign
    from formation4d.settings import Limits

    layers = importlib.import_module("formation4d.avoidance.layers")
    v = family.variant(*family._parse_id(args.variant))
    forms, d_safe = family.formations(v)
    s, g = forms[args.stage - 1], forms[args.stage]
    t0 = time.process_time()
    a = assign(s, g, v["cost"])
    perm = np.asarray(a.slot_of_uav)
    starts, goals = s[perm >= 0], g[perm[perm >= 0]]
    lim = Limits(d_safe)
    print(
        f"{args.variant} stage {args.stage} ({len(starts)} UAVs, d_safe {d_safe} m, load {os.getloadavg()[0]:.1f}): "
        f"assignment {time.process_time() - t0:.2f} s CPU",
        flush=True,
    )
    t0 = time.process_time()
    if args.relay:
        from formation4d.avoidance.relay import relay
        from formation4d.avoidance.waves import waves

        m = relay(starts, goals, lim, (layers.layers, waves))
    else:
        m = layers.altitude(starts, goals, lim)
    cpu = time.process_time() - t0
    top = int(np.abs(m.rising).max())
    print(f"  avoidance {cpu:.2f} s CPU: {m.strategy}, top layer {top}, {m.duration_s:.2f} s idealised")
    for note in m.notes:
        print(f"    {note}")
    if args.relay:
        t0 = time.process_time()
        rep = verify([(m.times_s, m.positions_m[i]) for i in range(len(starts))], safe_distance_m=d_safe)
        print(f"  verified {rep.ok} (min {rep.separation.min_distance_m:.4f} m), {time.process_time() - t0:.2f} s CPU")


if __name__ == "__main__":
    main()
