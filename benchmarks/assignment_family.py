"""Stage 1's assignment alone on held-out show variants (benchmarks/family.py), CPU time, rounds, certificate.

    python benchmarks/assignment_family.py 16000:61:2 16000:3:9 16000:1:3
    python benchmarks/assignment_family.py record            # the record instance (benchmarks/scale.py's show)
    python benchmarks/assignment_family.py 16000:61:2 --stage 2   # another stage of the variant
    python benchmarks/assignment_family.py 16000:283:14 --stage 2 --planner   # as the planner poses it

Each variant is solved in this process, one after the other, by ``formation4d.assignment.sparse.assign_fast`` on
its formations ``stage`` and ``stage + 1`` with the variant's cost; the CPU time (``time.process_time()``: the
k-d tree queries' threads count twice) and the load are printed with it. Figures are printed, never asserted.

``--planner``: the stage as :func:`formation4d.plan` poses it. When a formation has fewer slots than UAVs, the
spares stay in the fleet: with the default spares policy (``home``) they fly back to the spot they took off from,
so a later stage assigns ALL N UAVs -- the earlier slots' occupants plus the spares on the ground -- to the next
formation (rectangular: ``16000:283:14`` stage 2 is 16,000 UAVs onto 15,740 slots, where the plain form is
15,740 -> 15,740). The earlier stages are solved untimed by the same ``assign_fast`` to find who sits where (the
planner's fall-backs for a spare whose home is taken -- hold, land -- are not modelled).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def formations(ident: str, stage: int):
    import family
    import scale

    if ident == "record":
        return scale.show(16000), "squared"
    v = family.variant(*(int(x) for x in ident.split(":")))
    return family.formations(v)[0], v["cost"]


def planner_stage(forms, cost, stage: int):
    """The UAVs' positions at the start of ``stage`` (1-based) and its slots, as the planner poses them: every UAV
    starts at ``forms[0]``; after each earlier stage the assigned UAVs sit at their slots and the spares are back
    home (their ``forms[0]`` spot)."""
    from formation4d.assignment.sparse import assign_fast

    current = forms[0]
    for t in range(1, stage):
        perm = assign_fast(current, forms[t], cost).slot_of_uav
        nxt = forms[0].copy()
        nxt[perm >= 0] = forms[t][perm[perm >= 0]]
        current = nxt
    return current, forms[stage]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="+", help="N:SEED:INDEX (benchmarks/family.py) or 'record'")
    ap.add_argument("--stage", type=int, default=1, help="the stage (1-based) whose assignment is solved")
    ap.add_argument("--planner", action="store_true", help="the stage as the planner poses it (spares home)")
    args = ap.parse_args()

    from formation4d.assignment import load_solver
    from formation4d.assignment.sparse import assign_fast

    print(f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores at start")
    for ident in args.variants:
        forms, cost = formations(ident, args.stage)
        a, b = planner_stage(forms, cost, args.stage) if args.planner else (forms[args.stage - 1], forms[args.stage])
        load_solver(len(a))
        t = time.process_time()
        r = assign_fast(a, b, cost)
        cpu = time.process_time() - t
        print(
            f"{ident} stage {args.stage}: {len(a)} UAVs -> {len(b)} slots, {cost}: CPU {cpu:.2f} s, "
            f"{r.iterations} rounds, {'certified optimal' if r.optimal else f'gap {r.gap:.2e}'} ({r.method}), "
            f"cost {r.total_cost:.6f}",
            flush=True,
        )
    print(f"load {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
