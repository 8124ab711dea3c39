"""Rectangular assignment (spares / empty slots) at scale, squared cost (prints figures; asserts nothing).

    python benchmarks/assignment_rect.py                 # replan case N = 1000, N = 3000 checks, N = 16000
    python benchmarks/assignment_rect.py --no-16000 --runs 5

* **replan case** (what ``benchmarks/replan.py`` re-plans): 1000 UAVs, ground grid (3 m) -> sphere -> ground grid,
  UAVs 3 and 17 lost at the sphere; the landing stage assigns the 998 others to the ground slots their landing
  spots do not block (d_safe 2 m: 996 of them). Before: the dense solve ``formation4d.assign`` made
  (``cdist`` + scipy ``linear_sum_assignment``); after: ``formation4d.assign`` (the certified sparse path). Best
  of ``--runs``; both in this process, imports done before timing.
* **ground grid (3 m, altitude 0) -> sphere with M != N slots** (radius sqrt(M 9 / (4 pi)), altitude radius +
  10): N = 1000 and 3000 with M = 0.9 N, N - 2, N + 4, 1.1 N, each checked against scipy's dense rectangular
  optimum; N = 16000 with M = 15,000 and 17,000 (240 and 272 million pairs: too big for the dense solver and
  refused by it before), time and certificate.
* the restricted problem's solver: OR-tools' min-cost flow with one dummy node against its assignment solver
  with explicit dummy columns joined to the likely spares (``_RECT_SOLVER = "flow"`` / ``"dummies"``; the
  default ``"auto"`` picks the dummies when there are few of them).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

import formation4d as f4d
import formation4d.assignment.sparse as fa
from formation4d.assignment import assign, load_solver


def replan_instance(n=1000, lost=(2, 16), d_safe=2.0):
    ground = f4d.grid(n, 3.0, altitude_m=0.0)
    r_m = math.sqrt(n * 9 / (4 * math.pi))
    sphere = f4d.sphere(n, r_m, altitude_m=r_m + 10)
    up = assign(ground, sphere, "squared")
    current = sphere[up.slot_of_uav]
    gone = np.zeros(n, bool)
    gone[list(lost)] = True
    landed = current[gone].copy()
    landed[:, 2] = 0.0
    near = np.linalg.norm(ground[:, None] - landed[None], axis=2).min(axis=1)
    free = np.flatnonzero(near >= d_safe - 1e-9)
    return current[~gone], ground[free]


def dense(a, b):
    c = cdist(a, b, "sqeuclidean")
    r, s = linear_sum_assignment(c)
    return float(c[r, s].sum())


def best(f, runs):
    ts, out = [], None
    for _ in range(runs):
        t = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def sphere_case(n, m):
    r_m = math.sqrt(m * 9 / (4 * math.pi))
    return f4d.grid(n, 3.0, altitude_m=0), f4d.sphere(m, r_m, altitude_m=r_m + 10)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--no-16000", action="store_true")
    args = ap.parse_args()
    load_solver(1000)
    load_solver(0)

    a, b = replan_instance()
    t_dense, opt = best(lambda: dense(a, b), args.runs)
    t_new, res = best(lambda: assign(a, b, "squared"), args.runs)
    same = abs(res.total_squared_m2 - opt) <= 1e-9 * opt
    print(f"replan case, N = 1000: {len(a)} UAVs -> {len(b)} ground slots (best of {args.runs})")
    print(f"  before (dense cdist + linear_sum_assignment): {t_dense:.3f} s")
    print(
        f"  after  (formation4d.assign, {res.certificate.method}): {t_new:.3f} s, "
        f"{'certified optimal' if res.optimal else f'gap {res.gap:.2e}'}, same total as scipy: {same}"
    )

    print(f"\nground grid 3 m -> sphere of M slots, squared cost; assign_fast best of {args.runs}, scipy once")
    print(f"{'N':>6} {'M':>6} {'sparse s':>9} {'rounds':>6} {'result':<18} {'scipy s':>8} {'same total':>10}")
    for n in (1000, 3000):
        for m in (int(0.9 * n), n - 2, n + 4, int(1.1 * n)):
            a, b = sphere_case(n, m)
            t, r = best(lambda: fa.assign_fast(a, b, "squared"), args.runs)
            t0 = time.perf_counter()
            opt = dense(a, b)
            ts = time.perf_counter() - t0
            verdict = "certified optimal" if r.optimal else f"gap {r.gap:.2e}"
            same = abs(r.total_cost - opt) <= 1e-9 * opt
            print(f"{n:>6} {m:>6} {t:>9.3f} {r.iterations:>6} {verdict:<18} {ts:>8.3f} {str(same):>10}", flush=True)
    if not args.no_16000:
        for m in (15000, 17000):
            a, b = sphere_case(16000, m)
            t, r = best(lambda: fa.assign_fast(a, b, "squared"), 1)
            verdict = "certified optimal" if r.optimal else f"gap {r.gap:.2e}"
            print(
                f"{16000:>6} {m:>6} {t:>9.3f} {r.iterations:>6} {verdict:<18} {'(240+ M pairs: not run)':>19}",
                flush=True,
            )

    print("\nrestricted-problem solver: min-cost flow vs assignment with explicit dummy columns (auto: the default)")
    cases = [("replan 998 -> 996", *replan_instance())] + [
        (f"{n} -> {m}", *sphere_case(n, m))
        for n, m in ((1000, 900), (1000, 1064), (3000, 2936), (3000, 3128), (3000, 2700), (3000, 3300))
    ]
    if not args.no_16000:
        cases += [(f"16000 -> {m}", *sphere_case(16000, m)) for m in (15900, 16250, 15000, 17000)]
    for label, a, b in cases:
        line = f"  {label:<20}"
        for solver in ("flow", "dummies", "auto"):
            fa._RECT_SOLVER = solver
            t, r = best(lambda: fa.assign_fast(a, b, "squared"), 1 if len(a) > 5000 else args.runs)
            line += f" {solver} {t:.3f} s ({'optimal' if r.optimal else 'NOT certified'})"
        fa._RECT_SOLVER = "auto"
        print(line, flush=True)


if __name__ == "__main__":
    main()
