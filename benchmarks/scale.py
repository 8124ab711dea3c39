"""Scale benchmark: a two-stage show, ground grid (3 m) -> sphere -> ground grid, safe distance 2 m.

    python benchmarks/scale.py                       # N = 100, 1000, 3000, 5000, 16000 + whole-run comparison
    python benchmarks/scale.py --sizes 100,1000 --cli-sizes 1000
    python benchmarks/scale.py --record                # N = 16000 with the default time law, per step
    python benchmarks/scale.py --record --shifted      # ... landing on a shifted grid (no warm start)

For each N (each in its own process, so peak memory is its own): assignment, avoidance and verification time,
peak resident memory, and the speed-up of the verifier's broad phase over an all-pairs exact check of the same
timeline, measured in the same run (for large N the all-pairs check is timed on a random sample of pairs and
scaled up; the table says so). Then, for ``--cli-sizes``, whole command runs (imports included) of
``formation4d plan`` against ``benchmarks/allpairs_baseline.py`` on the same CSVs.

``--record`` (run for ``--record-sizes``, default 16000, ``--repeats`` times each): the record-size show with the
default flyable time law, plan + verify wall time and peak memory, and where the time goes per step (each
stage's assignment and avoidance, the makespan bound, the time law, the trajectory rows, the verification).

``--time-law`` (run for ``--law-sizes``): plan + verify with the default smooth time law (3 m/s^2 horizontal,
2 m/s^2 vertical) beside the idealised constant-speed timing (``accel inf``) at the same N, the makespan of each
against the stage's acceleration-aware lower bound, the size of ``trajectories.csv``, and the baseline other
show planners fly: synchronized straight lines with one shared minimum-jerk time curve per stage
(s = 10 u^3 - 15 u^4 + 6 u^5, peak speed 1.875 D / T, peak acceleration 5.7735 D / T^2, so T is the smallest
that keeps every UAV within the same speed and acceleration limits), with its makespan and its exact minimum
separation (a shared time law keeps the straight lines' relative paths, so that is the straight lines' closest
approach).
Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def show(n: int):
    import formation4d as f4d

    ground = f4d.grid(n, 3.0, altitude_m=0.0)
    radius = math.sqrt(n * 9.0 / (4 * math.pi))  # about 3 m between neighbouring slots on the sphere
    return [ground, f4d.sphere(n, radius, altitude_m=radius + 10.0), ground]


def one(n: int, pair_sample: int = 3_000_000) -> dict:
    import numpy as np

    import formation4d as f4d
    from formation4d.geometry import closest_approach
    from formation4d.timeline import to_grid
    from formation4d.verify import min_separation

    forms = show(n)
    t0 = time.perf_counter()
    plan = f4d.plan(forms, 2.0, progress=lambda m: print(f"  N={n}: {m}", file=sys.stderr, flush=True))
    total = time.perf_counter() - t0
    assign_s = sum(s.assignment_time_s for s in plan.stages)
    avoid_s = sum(s.avoidance_time_s for s in plan.stages)
    times, pos = to_grid([w[0] for w in plan.waypoints], [w[1] for w in plan.waypoints])
    t1 = time.perf_counter()
    sep = min_separation(times, pos, 2.0)
    ours_s = time.perf_counter() - t1
    # all-pairs exact check of the same timeline (sampled for large N)
    i, j = np.triu_indices(n, 1) if n <= 3000 else (None, None)
    n_pairs = n * (n - 1) // 2
    if i is None or n_pairs > pair_sample:
        rng = np.random.default_rng(0)
        a = rng.integers(0, n, pair_sample)
        b = rng.integers(0, n, pair_sample)
        keep = a != b
        i, j = a[keep], b[keep]
    t2 = time.perf_counter()
    best = math.inf
    for k in range(len(times) - 1):
        for c in range(0, len(i), 1_000_000):
            a, b = i[c : c + 1_000_000], j[c : c + 1_000_000]
            d, _ = closest_approach(pos[a, k], pos[a, k + 1], pos[b, k], pos[b, k + 1])
            best = min(best, float(d.min()))
    allpairs_s = (time.perf_counter() - t2) * n_pairs / len(i)
    return {
        "n": n,
        "plan_s": total,
        "assign_s": assign_s,
        "avoid_s": avoid_s,
        "verify_s": plan_verify_s(plan, total, assign_s, avoid_s),
        "verify_again_s": ours_s,
        "allpairs_s": allpairs_s,
        "sampled": len(i) < n_pairs,
        "speedup": allpairs_s / ours_s,
        "min_sep_m": sep.min_distance_m,
        "ok": plan.report.ok,
        "layers": [s.layers_used for s in plan.stages],
        "optimal": [s.assignment.optimal for s in plan.stages],
        "gap": [s.assignment.gap for s in plan.stages],
        "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def plan_verify_s(plan, total, assign_s, avoid_s):
    """Time the planner spent outside assignment and avoidance: joining, waypoints and verification."""
    return total - assign_s - avoid_s


def law(n: int) -> dict:
    """Smooth vs idealised timing and the minimum-jerk baseline at N (module docstring)."""
    import numpy as np

    import formation4d as f4d
    from formation4d.files import trajectories_csv
    from formation4d.verify import min_separation

    forms = show(n)
    out = {"n": n}
    for key, acc in (("ideal", (math.inf, math.inf)), ("smooth", (3.0, 2.0))):
        t0 = time.perf_counter()
        pl = f4d.plan(forms, 2.0, accel_mps2=acc[0], climb_accel_mps2=acc[1])
        out[key + "_s"] = time.perf_counter() - t0
        out[key + "_ok"] = pl.report.ok
        out[key + "_makespan"] = [s.duration_s for s in pl.stages]
        out[key + "_min_sep"] = pl.report.separation.min_distance_m
        if key == "smooth":
            out["bound"] = [s.bound.bound_s for s in pl.stages]
            out["bound_exact"] = [s.bound.exact for s in pl.stages]
            out["rows"] = sum(len(w[0]) for w in pl.waypoints)
            out["csv_mb"] = len(trajectories_csv(pl.waypoints)) / 1e6
            # the minimum-jerk baseline on the same assignments
            lim = pl.limits
            mj, mj_sep = [], []
            current = forms[0]
            for s in pl.stages:
                goals = forms[s.index][s.assignment.slot_of_uav]
                d = goals - current
                dh, dz = np.linalg.norm(d[:, :2], axis=1).max(), np.abs(d[:, 2]).max()
                mj.append(
                    max(
                        1.875 * dh / lim.speed_mps,
                        math.sqrt(5.7735 * dh / lim.accel_mps2),
                        1.875 * dz / lim.climb_speed_mps,
                        math.sqrt(5.7735 * dz / lim.climb_accel_mps2),
                    )
                )
                mj_sep.append(
                    min_separation(np.array([0.0, 1.0]), np.stack([current, goals], axis=1), 2.0).min_distance_m
                )
                current = goals
            out["minjerk_makespan"] = mj
            out["minjerk_min_sep"] = min(mj_sep)
    out["peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def print_law(sizes):
    print(
        "\ntime law: smooth (3 m/s^2, 2 m/s^2) vs idealised (accel inf), same show, d_safe 2 m; makespans per "
        "stage; bound = acceleration-aware lower bound (* relaxed above 2000 UAVs)"
    )
    print(
        f"{'N':>6} {'ideal s':>8} {'smooth s':>9} {'ratio':>6} {'ideal makespan':>16} {'smooth makespan':>16} "
        f"{'bound':>14} {'x bound':>10} {'min-jerk':>14} {'rows':>8} {'csv MB':>7} {'min sep':>8} {'mj sep':>7}"
    )
    for n in sizes:
        r = subprocess.run([sys.executable, __file__, "--law-one", str(n)], capture_output=True, text=True)
        if r.returncode:
            print(f"{n:>6} failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
            continue
        d = json.loads(r.stdout.strip().splitlines()[-1])
        f = lambda xs: "/".join(f"{x:.1f}" for x in xs)  # noqa: E731
        ratio = "/".join(f"{m / b:.2f}" for m, b in zip(d["smooth_makespan"], d["bound"]))
        star = "" if all(d["bound_exact"]) else "*"
        print(
            f"{n:>6} {d['ideal_s']:8.2f} {d['smooth_s']:9.2f} {d['smooth_s'] / d['ideal_s']:5.2f}x "
            f"{f(d['ideal_makespan']):>16} {f(d['smooth_makespan']):>16} {f(d['bound']) + star:>14} {ratio:>10} "
            f"{f(d['minjerk_makespan']):>14} {d['rows']:>8} {d['csv_mb']:7.1f} {d['smooth_min_sep']:8.3f} "
            f"{d['minjerk_min_sep']:7.3f}",
            flush=True,
        )
    print(
        "ideal s / smooth s: plan + verify wall time; min sep: the smooth plan's exact minimum separation; mj sep: "
        "the minimum-jerk straight lines' (no avoidance)"
    )


RECORD_STEPS = (
    ("makespan bound", "formation4d.plan", "makespan_bound"),
    ("time law", "formation4d.plan", "smooth_stage"),
    ("trajectory rows", "formation4d.plan", "sample_rows"),
    ("verification", "formation4d.plan", "verify_trajectory"),
)


def with_rest(steps: dict, total_s: float) -> None:
    """Add to ``steps`` what the wall time ``total_s`` spent outside them -- or, where they sum past it, their
    overlap: a large plan's assignments run ahead of the avoidance in a thread of their own
    (``formation4d.plan.PIPELINE_MIN_UAVS``)."""
    rest = total_s - sum(steps.values())
    steps["everything else" if rest >= 0 else "overlapped (assignments ahead of the avoidance)"] = rest


def time_steps(steps) -> dict:
    """Wrap each ``(name, module, function)`` of ``steps`` (the functions plan() calls) so that its wall time adds
    up in the returned ``{name: seconds}`` (in this process only)."""
    import importlib

    spent = {name: 0.0 for name, *_ in steps}
    for name, mod, fn in steps:
        m = importlib.import_module(mod)
        real = getattr(m, fn)

        def timed(*a, _real=real, _name=name, **k):
            t = time.perf_counter()
            try:
                return _real(*a, **k)
            finally:
                spent[_name] += time.perf_counter() - t

        setattr(m, fn, timed)
    return spent


def record(n: int, shifted: bool = False) -> dict:
    """The record-size run: plan + verify of show(n) with the default (flyable) time law, and where the time
    goes. Assignment and avoidance times are the planner's own per-stage figures; the other steps are timed by
    wrapping the functions plan() calls (only in this process). ``shifted``: land on the grid moved by 1.5 m in
    x and y (not the take-off spots, so the landing is not the take-off flown backwards)."""

    import numpy as np

    import formation4d as f4d
    from formation4d.assignment import load_solver

    forms = show(n)
    if shifted:
        forms[2] = forms[2] + np.array([1.5, 1.5, 0.0])
    load_solver(n)
    spent = time_steps(RECORD_STEPS)
    t0 = time.perf_counter()
    pl = f4d.plan(forms, 2.0)
    total = time.perf_counter() - t0
    steps = {}
    for s in pl.stages:
        steps[
            f"stage {s.index} assignment ({s.assignment.certificate.method if s.assignment.certificate else 'dense'})"
        ] = s.assignment_time_s
        steps[f"stage {s.index} avoidance ({s.motion.strategy})"] = s.avoidance_time_s
    steps.update(spent)
    with_rest(steps, total)
    return {
        "n": n,
        "total_s": total,
        "ok": pl.report.ok,
        "min_sep_m": pl.report.separation.min_distance_m,
        "makespan_s": pl.duration_s,
        "steps": steps,
        "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def print_record(sizes, repeats, shifted=False):
    print(
        "record scale: ground grid 3 m -> sphere -> ground grid"
        + (" shifted 1.5 m" if shifted else "")
        + ", d_safe 2 m, default method and flyable time law (3 m/s^2, 2 m/s^2); plan() wall time, each run in a "
        "fresh process"
    )
    for n in sizes:
        runs = []
        for _ in range(repeats):
            r = subprocess.run(
                [sys.executable, __file__, "--record-one", str(n)] + (["--shifted"] if shifted else []),
                capture_output=True,
                text=True,
            )
            if r.returncode:
                print(f"  N={n} failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
                break
            runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
        if not runs:
            continue
        best = min(runs, key=lambda d: d["total_s"])
        every = ", ".join(f"{d['total_s']:.2f}" for d in runs)
        print(
            f"  N={n}: plan + verify {best['total_s']:.2f} s (best of {len(runs)}: {every}), "
            f"peak {best['peak_mib']:.0f} MiB, verified "
            f"{best['ok']}, min separation {best['min_sep_m']:.3f} m, makespan {best['makespan_s']:.1f} s"
        )
        for name, sec in best["steps"].items():
            print(f"    {name:<44} {sec:6.2f} s")


def cli_runs(n: int) -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = []
        for k, f in enumerate(show(n)):
            p = tmp / f"f{k}.csv"
            p.write_text("x,y,z\n" + "".join(f"{x:.6f},{y:.6f},{z:.6f}\n" for x, y, z in f))
            paths.append(str(p))
        for name, cmd in (
            (
                "formation4d plan",
                [
                    sys.executable,
                    "-m",
                    "formation4d",
                    "plan",
                    *paths,
                    "--safe-distance",
                    "2",
                    "--out",
                    str(tmp / "ours"),
                ],
            ),
            (
                "all-pairs baseline",
                [
                    sys.executable,
                    str(HERE / "allpairs_baseline.py"),
                    *paths,
                    "--safe-distance",
                    "2",
                    "--out",
                    str(tmp / "base"),
                ],
            ),
        ):
            t = time.perf_counter()
            r = subprocess.run(cmd, capture_output=True, text=True)
            out[name] = (time.perf_counter() - t, r.returncode)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,1000,3000,5000,16000")
    ap.add_argument("--cli-sizes", default="1000,3000")
    ap.add_argument("--law-sizes", default="1000,5000,16000")
    ap.add_argument("--time-law", action="store_true", help="only the time-law comparison (for --law-sizes)")
    ap.add_argument(
        "--record", action="store_true", help="only the record-size run (--record-sizes) and where its time goes"
    )
    ap.add_argument("--record-sizes", default="16000")
    ap.add_argument("--repeats", type=int, default=3, help="record runs per size (the best is broken down)")
    ap.add_argument("--record-one", type=int, help=argparse.SUPPRESS)
    ap.add_argument(
        "--shifted",
        action="store_true",
        help="record run: land on the grid shifted by 1.5 m (the landing is then not the take-off flown backwards)",
    )
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--law-one", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.one)))
        return
    if args.law_one:
        print(json.dumps(law(args.law_one)))
        return
    if args.record_one:
        print(json.dumps(record(args.record_one, args.shifted)))
        return
    if args.record:
        print_record([int(x) for x in args.record_sizes.split(",") if x], args.repeats, args.shifted)
        return
    if args.time_law:
        print_law([int(x) for x in args.law_sizes.split(",") if x])
        return
    print("two-stage show: ground grid 3 m -> sphere -> ground grid, d_safe 2 m, default method (layers), squared cost")
    print(
        f"{'N':>6} {'plan s':>8} {'assign s':>9} {'avoid s':>8} {'verify s':>9} {'all-pairs s':>12} {'speed-up':>9} "
        f"{'peak MiB':>9} {'min sep m':>10}  layers  assignment"
    )
    for n in (int(x) for x in args.sizes.split(",") if x):
        r = subprocess.run([sys.executable, __file__, "--one", str(n)], capture_output=True, text=True)
        if r.returncode:
            print(f"{n:>6} failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
            continue
        d = json.loads(r.stdout.strip().splitlines()[-1])
        asg = "exact" if all(d["optimal"]) else "gap " + ", ".join(f"{g:.2e}" for g in d["gap"])
        print(
            f"{n:>6} {d['plan_s']:8.2f} {d['assign_s']:9.2f} {d['avoid_s']:8.2f} {d['verify_s']:9.2f} "
            f"{d['allpairs_s']:11.2f}{'*' if d['sampled'] else ' '} {d['speedup']:8.1f}x {d['peak_mib']:9.0f} "
            f"{d['min_sep_m']:10.3f}  {d['layers']}  {asg}",
            flush=True,
        )
    print(
        "verify s: everything in plan() besides assignment and avoidance (waypoints + exact verification); "
        "speed-up: all-pairs exact check / broad-phase check of the same timeline; * = all-pairs timed on a "
        "random sample of 3,000,000 pairs and scaled to all N(N-1)/2"
    )
    print_law([int(x) for x in args.law_sizes.split(",") if x])
    sizes = [int(x) for x in args.cli_sizes.split(",") if x]
    if sizes:
        print("\nwhole runs on the same CSVs, imports included (wall clock):")
        for n in sizes:
            res = cli_runs(n)
            ours, base = res["formation4d plan"], res["all-pairs baseline"]
            print(
                f"  N={n}: formation4d plan {ours[0]:.2f} s (exit {ours[1]}), all-pairs baseline {base[0]:.2f} s "
                f"(exit {base[1]}): {base[0] / ours[0]:.1f}x",
                flush=True,
            )


if __name__ == "__main__":
    main()
