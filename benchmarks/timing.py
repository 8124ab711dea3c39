"""Timing margins on held-out formation sets: what a start jitter of J seconds costs, and a jittered replay.

    python benchmarks/timing.py                    # the held-out sets below, J = 0.5 s
    python benchmarks/timing.py --sizes 10,24 --seeds 7001,7002 --jitter 0.5 --runs 10

Every set is a seeded family: a start grid and three formations drawn from grid / circle / line / triangle (for
more than 30 UAVs grid / two concentric rings; in 3D also sphere, and formations with rows at three heights),
random centres, headings and spacings (1.5 to 2.2 x the safe distance: 5 m for 10 UAVs, 3 m above). The seeds
printed here were not used while the planner's timing margin was developed (that used seeds 1 to 5 and a
variant of the family with kilometre-long lines for 300 UAVs).

Per set: the makespan planned without a margin (T0) and with ``--start-jitter-s J`` (TJ), the ratio
(TJ - 2 J S) / T0 against the target 1.3 (S stages: the target is TJ <= 1.3 T0 + 2 J S), the guard holds, the
per-UAV departure delays (what they add to the makespan) and slowed phases the margin used, the peak speed, the
envelope bound (``report.margins``), and an independent replay: every UAV flies the plan's exact trajectory
started at an offset uniform in [0, J] (``--runs`` runs), minimum separation by dense sampling (every ``--dt`` s,
nearest neighbours by cKDTree), which must stay >= d; the planning time without and with the margin, wall-clock
and CPU seconds of this process (the CPU time is the figure to compare on a shared machine). The last lines give
the worst over the sets. Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.spatial import cKDTree

import formation4d as f4d

HELD_OUT = [
    (10, True, 7001),
    (10, False, 7002),
    (24, True, 7003),
    (24, False, 7004),
    (300, True, 7005),
    (300, False, 7006),
]


def formation_set(n: int, seed: int, planar: bool = True, k: int = 3):
    """(formations, safe distance): a start grid and ``k`` seeded formations (module docstring)."""
    rng = np.random.default_rng(seed)
    d = 5.0 if n <= 12 else 3.0
    sp = d * rng.uniform(1.5, 2.2)
    kinds = (["grid", "circle", "line", "triangle"] if n <= 30 else ["grid", "grid", "circle"]) + (
        [] if planar else ["sphere"]
    )  # no kilometre-long lines and triangles for big fleets
    forms = [f4d.grid(n, sp, altitude_m=10.0)]
    for _ in range(k):
        kind = kinds[rng.integers(len(kinds))]
        c = tuple(rng.uniform(-10, 10, 2))
        h = float(rng.uniform(0, 360))
        alt = 10.0 + (0.0 if planar else float(rng.uniform(0, 8)))
        if kind == "grid":
            f = f4d.grid(n, sp * rng.uniform(1, 1.3), c, alt, h)
        elif kind == "circle" and n > 30:  # big fleets: two concentric rings
            outer = sp * n / (2 * np.pi * 1.8) * 1.1
            k_out = int(round(n / 1.8))
            f = np.concatenate([f4d.circle(k_out, outer, c, alt, h), f4d.circle(n - k_out, 0.8 * outer, c, alt, h)])
        elif kind == "circle":
            f = f4d.circle(n, max(sp * n / (2 * np.pi) * 1.1, sp), c, alt, h)
        elif kind == "line":
            f = f4d.line(n, sp, c, alt, h)
        elif kind == "triangle":
            f = f4d.triangle(n, max(sp * n / 3 * 1.1, 2 * sp), c, alt, h)
        else:
            f = f4d.sphere(n, sp * math.sqrt(n / (4 * math.pi)) * 1.2, c, alt + 5, h)
        f = np.array(f, dtype=float)
        if not planar and kind != "sphere":  # rows at three heights
            f[:, 2] += (np.arange(n) % 3) * d * 1.1
        forms.append(f)
    return forms, d


def _own(traj, i: int, t):
    """(M, 3) UAV i's exact position at the instants ``t`` (held before and after its trajectory)."""
    tt = np.clip(t, traj.times_s[0], traj.times_s[-1])
    k = np.clip(np.searchsorted(traj.times_s, tt, side="right") - 1, 0, traj.n_pieces - 1)
    tau = (tt - traj.times_s[k])[:, None]
    c = traj.coeffs[i, k]
    return c[:, 0] + tau * (c[:, 1] + tau * (c[:, 2] + tau * c[:, 3]))


def replay_min(traj, J: float, runs: int, seed: int, dt: float) -> float:
    """The smallest distance of any two UAVs over ``runs`` replays, each UAV started at an offset uniform in
    [0, J] (it is at p_i(t - o_i) at time t), sampled every ``dt`` s."""
    rng = np.random.default_rng(seed)
    t = np.arange(traj.times_s[0], traj.times_s[-1] + J + dt, dt)
    worst = math.inf
    for _ in range(runs):
        off = rng.uniform(0.0, J, traj.n_uavs)
        p = np.stack([_own(traj, i, t - off[i]) for i in range(traj.n_uavs)])  # each UAV on its own clock
        for q in range(len(t)):
            d, _ = cKDTree(p[:, q]).query(p[:, q], k=2)
            worst = min(worst, float(d[:, 1].min()))
    return worst


def add_set_arguments(ap) -> None:
    """The options every held-out-set benchmark takes: ``--sizes``, ``--seeds``, ``--jitter``, ``--runs``."""
    ap.add_argument("--sizes", help="comma-separated fleet sizes (default: the held-out sets)")
    ap.add_argument("--seeds", help="comma-separated seeds, one per size (default: the held-out sets)")
    ap.add_argument("--jitter", type=float, default=0.5)
    ap.add_argument("--runs", type=int, default=10)


def chosen_sets(args, held_out, first_seed: int, kinds=(True, False)) -> list:
    """``(n, planar, seed)`` per set: ``held_out`` unless ``--sizes`` or ``--seeds`` is given, then each size
    planar and/or 3D (``kinds``) with its ``--seeds`` entry (default ``first_seed``, ``first_seed + 1``, ...; 3D
    sets take the seed + 17). ``--seeds`` without ``--sizes``: the held-out sets' sizes (each once, in order)."""
    if not args.sizes and not args.seeds:
        return held_out
    sizes = [int(x) for x in args.sizes.split(",")] if args.sizes else list(dict.fromkeys(n for n, _, _ in held_out))
    seeds = [int(x) for x in args.seeds.split(",")] if args.seeds else [first_seed + k for k in range(len(sizes))]
    if len(seeds) != len(sizes):
        raise SystemExit(f"--seeds: {len(seeds)} seeds for {len(sizes)} sizes ({', '.join(map(str, sizes))})")
    return [(n, pl, s + 17 * (not pl)) for n, s in zip(sizes, seeds) for pl in kinds]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_set_arguments(ap)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--planar", choices=("yes", "no", "both"), default=None)
    args = ap.parse_args()
    sets = chosen_sets(args, HELD_OUT, 7101, {"yes": [True], "no": [False]}.get(args.planar, [True, False]))
    J = args.jitter
    print(
        f"start jitter J = {J:g} s; target: TJ <= 1.3 x T0 + 2 J per stage; replay: {args.runs} runs, offsets "
        f"uniform in [0, J], sampled every {args.dt:g} s"
    )
    print(
        f"{'set':>22} {'T0 s':>7} {'TJ s':>7} {'ratio':>6} {'target':>6} {'guards s':>8} {'delays s':>8} "
        f"{'slowed':>6} {'peak m/s':>8} {'bound m':>8} {'replay m':>8} {'d m':>4} {'plan0 s':>7} {'planJ s':>7} "
        f"{'cpu0 s':>6} {'cpuJ s':>6}"
    )
    worst_ratio, worst_replay, failed = 0.0, math.inf, []
    for n, planar, seed in sets:
        name = f"{n} UAVs {'planar' if planar else '3D'} #{seed}"
        forms, d = formation_set(n, seed, planar)
        try:
            c0, u0 = time.perf_counter(), time.process_time()
            p0 = f4d.plan(forms, d)
            el0, cpu0 = time.perf_counter() - c0, time.process_time() - u0
            c0, u0 = time.perf_counter(), time.process_time()
            pj = f4d.plan(forms, d, start_jitter_s=J)
            el, cpu = time.perf_counter() - c0, time.process_time() - u0
        except f4d.FormationError as exc:
            print(f"{name:>22}  no plan: {str(exc)[:200]}")
            failed.append(name)
            continue
        S = len(pj.stages)
        ratio = (pj.duration_s - 2 * J * S) / p0.duration_s
        guards = sum(s.guard_s for s in pj.stages)
        delays = sum(s.delay_s for s in pj.stages)
        slowed = sum(s.slowed_phases for s in pj.stages)
        rep = replay_min(pj.trajectory, J, args.runs, seed, args.dt)
        worst_ratio, worst_replay = max(worst_ratio, ratio), min(worst_replay, rep - d)
        verdict = "met" if ratio <= 1.3 else "MISSED"
        print(
            f"{name:>22} {p0.duration_s:7.2f} {pj.duration_s:7.2f} {ratio:6.3f} {verdict:>6} "
            f"{guards:8.2f} {delays:8.2f} {slowed:6d} {pj.report.speeds.max_speed_mps:8.3f} "
            f"{pj.report.margins.worst_m:8.3f} {rep:8.3f} {d:4g} {el0:7.1f} {el:7.1f} {cpu0:6.1f} {cpu:6.1f}"
        )
    print(
        f"worst ratio over the sets: {worst_ratio:.3f} (target <= 1.3); worst replay margin: {worst_replay:+.3f} m "
        f"(replayed min separation - d, must be >= 0)" + (f"; no plan for: {', '.join(failed)}" if failed else "")
    )


if __name__ == "__main__":
    main()
