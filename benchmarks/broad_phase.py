"""The synchronized broad phases at scale: the kinetic search against the sliced one, on the calls a real plan makes.

    python benchmarks/broad_phase.py 16000:61:0 16000:61:4      # family variants (benchmarks/family.py ids)
    python benchmarks/broad_phase.py --steps 16000:61:0          # every step of one plan in CPU seconds
    python benchmarks/broad_phase.py --steps record               # the same for the record show (scale.py)

Each variant is planned and verified once (default method and time law, as ``family.py --one``), recording every
call of ``geometry.moving_pairs_within`` (avoidance: layers, waves) and ``verify.linear.synchronous_closest``
(verification: every interval of the timeline, every shared straight run of the trajectory) on 1,000 UAVs or
more. Each recorded call is then repeated twice in this process: with the default broad phase
(``geometry.moving_candidates``: kinetic, sliced as its fallback) and with the sliced search forced (sub-intervals
in which no UAV moves more than twice the radius, a cKDTree over each one's midpoints: the broad phase before the
kinetic one, ``_BUDGET = 0``). Both answers must be identical (``array_equal`` on pairs, distances and instants);
the CPU time (``time.process_time``, all threads) of each is printed per function. Figures are printed, never
asserted.

``--steps`` plans each variant once with every step timed in CPU seconds instead (the planner's and the step
wrappers' ``time.perf_counter`` replaced by ``time.process_time``) and prints the steps and the two functions'
totals as JSON; run it with ``PYTHONPATH=<another checkout>/src`` for the same figures of other code.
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


def _record(calls, totals=None):
    """Wrap the two broad phases where plan() calls them; each call with >= 1000 points is appended to ``calls``
    (``totals``: instead, each call's CPU time added up per function)."""
    geometry = importlib.import_module("formation4d.geometry")
    linear = importlib.import_module("formation4d.verify.linear")
    polynomial = importlib.import_module("formation4d.verify.polynomial")
    users = [importlib.import_module(f"formation4d.avoidance.{m}") for m in ("layers", "waves")]

    def wrap(fn, name):
        def recorded(*args, **kw):
            if totals is not None:
                t = time.process_time()
                out = fn(*args, **kw)
                totals[name] += time.process_time() - t
                return out
            if len(args[0]) >= 1000:
                calls.append((name, fn, [np.array(x, copy=True) if isinstance(x, np.ndarray) else x for x in args], kw))
            return fn(*args, **kw)

        return recorded

    moving = wrap(geometry.moving_pairs_within, "moving_pairs_within")
    for mod in users:
        mod.moving_pairs_within = moving
    sync = wrap(linear.synchronous_closest, "synchronous_closest")
    linear.synchronous_closest = sync
    polynomial.synchronous_closest = sync


def _timed(fn, args, kw):
    t = time.process_time()
    out = fn(*args, **kw)
    return out, time.process_time() - t


def _steps(ident: str) -> dict:
    """One plan of ``ident`` (a family id or ``record``) with every step timed in CPU seconds."""
    time.perf_counter = time.process_time  # before the planner and the step wrappers read it
    totals = {"moving_pairs_within": 0.0, "synchronous_closest": 0.0}
    calls = []
    _record(calls, totals)
    t = time.process_time()
    if ident == "record":
        import scale

        out = scale.record(16000)
    else:
        import family

        out = family.run_one(family.variant(*family._parse_id(ident)))
    return {
        "id": ident,
        "ok": out.get("ok"),
        "cpu_s": round(time.process_time() - t, 2),
        "steps": {k: round(v, 2) for k, v in out.get("steps", {}).items()},
        "broad_phase_cpu_s": {k: round(v, 2) for k, v in totals.items()},
        "min_sep_m": out.get("min_sep_m"),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ids", nargs="+", metavar="N:SEED:INDEX", help="family variants (benchmarks/family.py)")
    ap.add_argument("--steps", action="store_true", help="every step of each plan in CPU seconds (JSON)")
    args = ap.parse_args()
    if args.steps:
        import json

        for ident in args.ids:
            print(json.dumps(_steps(ident)), flush=True)
        return
    import family

    from formation4d import geometry

    print(f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores at start; CPU seconds (process_time)")
    calls = []
    _record(calls)
    for ident in args.ids:
        calls.clear()
        v = family.variant(*family._parse_id(ident))
        out = family.run_one(v)
        print(f"{ident} ({family._shapes(v)}, {v['cost']}): plan ok={out.get('ok')}, {len(calls)} broad-phase calls")
        totals = {}
        for name, fn, a, kw in list(calls):
            new, t_new = _timed(fn, a, kw)
            budget = geometry._BUDGET
            geometry._BUDGET = 0.0  # the sliced search only
            try:
                old, t_old = _timed(fn, a, kw)
            finally:
                geometry._BUDGET = budget
            same = all(np.array_equal(x, y) for x, y in zip(new, old))
            row = totals.setdefault(name, [0, 0.0, 0.0, True, 0.0])
            row[0] += 1
            row[1] += t_old
            row[2] += t_new
            row[3] &= same
            row[4] = max(row[4], t_new)
        for name, (count, t_old, t_new, same, worst) in totals.items():
            print(
                f"  {name:<22} {count:3d} calls: sliced {t_old:7.2f} s, kinetic {t_new:6.2f} s "
                f"({t_old / max(t_new, 1e-9):4.1f}x; slowest call {worst:.2f} s), identical answers: {same}"
            )


if __name__ == "__main__":
    main()
