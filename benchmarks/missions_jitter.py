"""Issue 18's "Done when" for the exported missions: plan with a start jitter, export for PX4 and ArduPilot,
replay the exported files independently, print the worst over held-out sets.

    python benchmarks/missions_jitter.py                          # the held-out sets below, J = 0.5 s
    python benchmarks/missions_jitter.py --sizes 10,24 --seeds 9401,9402 --runs 10
    python benchmarks/missions_jitter.py --seeds 9401,9402,9403   # 10, 24 and 300 UAVs, planar and 3D
    python benchmarks/missions_jitter.py --held-out 300 --jerk-runs 0   # only the held-out 300-UAV sets

Per set (the seeded family of ``benchmarks/timing.py``: a start grid and three formations, planar or 3D; the
default sets 9501-9506 were drawn after the script and the replay were written, on 9401-9403 and 9301-9302):

1. ``formation4d plan FILES --safe-distance D --start-jitter-s J --export plan,wpl --firmware px4`` and
   ``... --firmware ardupilot --start-time 12:00:00`` (in-process ``formation4d.cli.main``): the exit codes,
   and the CPU seconds of that command (``cpuJ``) next to ``formation4d.plan`` without a margin (``cpu0``).
2. An independent replay of the EXPORTED missions (``tests/replay_model.py``: pymavlink reads the ``.waypoints``
   files, trapezoids at the params file's limits -- 3 m/s^2 PX4 / 2.5 ArduPilot by default, no jerk limit), every
   UAV started at an offset uniform in [0, J] (missions waiting for ``--start-time`` in [-J - 1, -1]: they are
   started before it, docs/missions.md), ``--runs`` runs: the smallest separation minus D (exact: the replay's
   piecewise-quadratic motion, :func:`replay_model.min_separation`), with its run, pair and instant; the worst
   |arrival - plan.json's end_time_s| at a formation (``late``); UTC gates reached after their time (``miss``:
   each waits a day).
3. The same with the jerk limit: ``formation4d simulate`` (the exporter's own firmware model, S-curves with the
   params file's jerk; exact separation) -- not independent, printed next to it (``jerk``, ``j``).
4. The makespan with the margin (TJ, plan.json) against the plan without one (T0: ``formation4d.plan`` with the
   shared profile, no margin): ``ratio`` = (TJ - 2 J S) / T0, the target 1.3 (S stages).

``cpuR`` is the CPU seconds of both replays. Figures are printed, never asserted; the last line is the worst over
the sets, each with the set and firmware where it occurred.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import formation4d as f4d
from formation4d.cli import main as cli_main
from formation4d.simulate import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import replay_model as rm  # noqa: E402
from timing import add_set_arguments, chosen_sets, formation_set  # noqa: E402

HELD_OUT = [
    (10, True, 9501),
    (10, False, 9502),
    (24, True, 9503),
    (24, False, 9504),
    (300, True, 9505),
    (300, False, 9506),
]
START_TIME = "12:00:00"


def _write(forms, folder: Path) -> list:
    files = []
    for k, f in enumerate(forms):
        p = folder / f"f{k}.csv"
        p.write_text("x,y,z\n" + "".join(f"{x:.6f},{y:.6f},{z:.6f}\n" for x, y, z in np.asarray(f)), "utf-8")
        files.append(str(p))
    return files


def _cli(argv) -> tuple:
    """``(exit code, last stderr line, CPU s)`` of ``formation4d`` run in-process."""
    err = io.StringIO()
    u0 = time.process_time()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = cli_main(argv)
    return code, (err.getvalue().strip().splitlines()[-1:] or [""])[0], time.process_time() - u0


def _offsets(rng, n: int, J: float, gated: bool) -> np.ndarray:
    """Every mission's start on the fleet clock: uniform in [0, J]; missions waiting for ``--start-time`` are
    started before it (docs/missions.md, starting the fleet: a UAV at its first gate after the time of day waits
    a day), so [-J - 1, -1], as ``formation4d simulate`` and tests/test_gates.py start them."""
    o = rng.uniform(0.0, J, n)
    return o - J - 1.0 if gated else o


def _replay(out: Path, firmware: str, J: float, runs: int, seed: int, ends) -> dict:
    """The independent replay over ``runs`` runs: the smallest separation (exact, with its pair, instant and
    run), the worst |arrival - plan.json's end_time_s| over the formations, the gates missed."""
    ms = rm.load(out, "wpl", firmware)
    shift = rm.planned_formation_arrivals(ms.meta)[1:] - ends  # missions.json's instants against plan.json's
    rng = np.random.default_rng(seed)
    got = {"sep": math.inf, "late": 0.0, "missed": 0, "at": "", "cpu": 0.0}
    u0 = time.process_time()
    for k in range(runs):
        r = rm.run(ms, _offsets(rng, ms.n, J, ms.meta.get("start_time_utc_s") is not None))
        if r.min_separation_m < got["sep"]:
            got.update(sep=r.min_separation_m, at=f"run {k} UAVs {r.pair[0]}-{r.pair[1]} t={r.t_min_s:.2f}")
        if len(r.lateness_s):
            got["late"] = max(got["late"], float(np.max(np.abs(r.lateness_s + shift))))
        got["missed"] += sum(f.missed_gates for f in r.flights)
    got["cpu"] = time.process_time() - u0
    return got


def _jerk(out: Path, firmware: str, J: float, runs: int, seed: int, ends) -> dict:
    """``formation4d simulate`` (the exporter's own S-curve model, not independent): the same figures."""
    u0 = time.process_time()
    sim = simulate(out, firmware, runs=runs, start_jitter_s=J, seed=seed)
    meta = json.loads((out / "export" / firmware / "missions.json").read_text("utf-8"))
    shift = rm.planned_formation_arrivals(meta)[1:] - ends
    worst = min(sim.runs, key=lambda r: r.min_separation_m)
    late = max((float(np.max(np.abs(np.asarray(r.lateness_s) + shift))) for r in sim.runs if r.lateness_s), default=0)
    return {
        "sep": worst.min_separation_m,
        "late": late,
        "missed": sim.missed_gates,
        "at": f"run {worst.run} UAVs {worst.uav_a}-{worst.uav_b} t={worst.t_s:.2f}",
        "cpu": time.process_time() - u0,
    }


HEAD = (
    f"{'set':>17} {'fw':>4} {'exit':>4} {'T0 s':>7} {'TJ s':>7} {'ratio':>6} {'sep-d m':>8} {'late s':>6} "
    f"{'miss':>4} {'jerk sep-d':>10} {'j late':>6} {'j miss':>6} {'cpu0 s':>6} {'cpuJ s':>6} {'cpuR s':>6}  worst pair"
)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_set_arguments(ap)
    ap.add_argument(
        "--jerk-runs",
        type=int,
        default=None,
        help="runs of formation4d simulate (default: --runs; 0: skipped -- at 300 UAVs about 3 CPU s a run)",
    )
    ap.add_argument(
        "--held-out",
        default=None,
        help="comma-separated fleet sizes: only the held-out sets of these sizes (e.g. 10,24 or 300)",
    )
    args = ap.parse_args()
    held = HELD_OUT
    if args.held_out:
        keep = {int(x) for x in args.held_out.split(",")}
        held = [s for s in HELD_OUT if s[0] in keep]
    sets = chosen_sets(args, held, 9101)
    jerk_runs = args.runs if args.jerk_runs is None else args.jerk_runs
    J = args.jitter
    print(
        f"J = {J:g} s; {args.runs} runs, offsets uniform in [0, J] (--start-time: in [-J-1, -1]); "
        f"target: exit 0, sep-d >= 0, |late| <= 1 s, ratio (TJ - 2 J S) / T0 <= 1.3"
    )
    print(HEAD)
    worst = {"exit": 0, "ratio": 0.0, "sep": math.inf, "late": 0.0, "jsep": math.inf, "jlate": 0.0, "miss": 0}
    where = {}
    for n, planar, seed in sets:
        forms, d = formation_set(n, seed, planar)
        name = f"{n} {'planar' if planar else '3D'} #{seed}"
        u0 = time.process_time()
        try:
            T0 = f4d.plan(forms, d).duration_s
        except f4d.FormationError:
            T0 = math.nan
        cpu0 = time.process_time() - u0
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            files = _write(forms, tmp)
            for fw, extra in (("px4", []), ("ardupilot", ["--start-time", START_TIME])):
                out = tmp / fw
                argv = ["plan", *files, "--safe-distance", f"{d:g}", "--start-jitter-s", f"{J:g}"]
                argv += ["--export", "plan,wpl", "--firmware", fw, "--out", str(out), *extra]
                code, last, cpu = _cli(argv)
                label = f"{name:>17} {fw[:4]:>4} {code:4d} {T0:7.2f}"
                if code > worst["exit"]:
                    worst["exit"], where["exit"] = code, f"{name} {fw}"
                if code != 0:
                    print(
                        f"{label} {'':>7} {'':>6} {'':>8} {'':>6} {'':>4} {'':>10} {'':>6} {'':>6} {cpu0:6.1f} "
                        f"{cpu:6.1f} {'':>6}  {last[:160]}"
                    )
                    continue
                meta = json.loads((out / "plan.json").read_text("utf-8"))
                ends = np.array([float(st["end_time_s"]) for st in meta["stages"]])
                TJ, S = float(meta["stages"][-1]["end_time_s"]), len(meta["stages"])
                ratio = (TJ - 2 * J * S) / T0
                ind = _replay(out, fw, J, args.runs, seed, ends)
                jer = (
                    _jerk(out, fw, J, jerk_runs, seed, ends)
                    if jerk_runs > 0
                    else {"sep": math.nan, "late": math.nan, "missed": 0, "at": "not run", "cpu": 0.0}
                )
                for key, v, better in (
                    ("ratio", ratio, max),
                    ("sep", ind["sep"] - d, min),
                    ("late", ind["late"], max),
                    ("jsep", jer["sep"] - d, min),
                    ("jlate", jer["late"], max),
                    ("miss", ind["missed"] + jer["missed"], max),
                ):
                    if better(worst[key], v) != worst[key]:
                        worst[key], where[key] = v, f"{name} {fw}"
                print(
                    f"{label} {TJ:7.2f} {ratio:6.3f} {ind['sep'] - d:+8.3f} {ind['late']:6.2f} {ind['missed']:4d} "
                    f"{jer['sep'] - d:+10.3f} {jer['late']:6.2f} {jer['missed']:6d} {cpu0:6.1f} {cpu:6.1f} "
                    f"{ind['cpu'] + jer['cpu']:6.1f}  {ind['at']}; jerk {jer['at']}",
                    flush=True,
                )
    w = {k: f" ({where[k]})" if k in where else "" for k in worst}
    print(
        f"worst over the sets: exit {worst['exit']}{w['exit']}; ratio {worst['ratio']:.3f} (<= 1.3){w['ratio']}; "
        f"sep-d {worst['sep']:+.3f} m{w['sep']}, late {worst['late']:.2f} s{w['late']} (jerk-free, independent); "
        f"sep-d {worst['jsep']:+.3f} m{w['jsep']}, late {worst['jlate']:.2f} s{w['jlate']} (jerk-limited, "
        f"simulate); gates missed {worst['miss']}{w['miss']}"
    )


if __name__ == "__main__":
    main()
