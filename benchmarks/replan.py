"""Replan benchmark: ``formation4d replan`` on the 1000-UAV show of ``benchmarks/scale.py``.

    python benchmarks/replan.py                    # N = 1000, 3 runs per case
    python benchmarks/replan.py --n 300 --runs 5

The show is ``scale.show(n)``: ground grid (3 m, altitude 0) -> sphere (radius sqrt(n 9 / (4 pi)), altitude
radius + 10) -> ground grid, planned with default settings by ``formation4d plan`` from CSVs. A second show adds
a formation: ground grid -> sphere -> grid at 40 m -> ground grid. Each case runs
``formation4d replan DIR --lost 3,17 --at-formation K --out NEW`` as a whole command ``--runs`` times and
reports the best and the spread (max - min) of the plan + verify time the command prints ("planned and verified
in ...") and of the whole command's wall time (imports, reading DIR, writing the folder included). Beside it,
in this process, the same re-plan by the old whole-sequence path (``plan()`` on every formation with
``lost_uavs`` / ``lost_after_formation``, the prefix re-planned) and by the prefix path
(:func:`formation4d.replan.replan_plan`, only the stages after K planned, the whole verified).
Mid-transition losses: ``formation4d replan DIR --lost 3,17 --at-time T --out NEW`` on the first show, T at 40 %
of the longest phase of stage 1 and of stage 2 (every UAV brakes to rest, the interrupted stage and the rest are
re-planned, the whole verified); ``--only-time`` runs just those.
Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from scale import show  # noqa: E402  (the same show as the scale benchmark)

LOST = "3,17"


def four_formations(n: int):
    import formation4d as f4d

    ground, sphere, _ = show(n)
    return [ground, sphere, f4d.grid(n, 3.0, altitude_m=40.0), ground]


def write_show(forms, where: Path) -> list[str]:
    paths = []
    for k, f in enumerate(forms):
        p = where / f"f{k}.csv"
        p.write_text("x,y,z\n" + "".join(f"{x:.6f},{y:.6f},{z:.6f}\n" for x, y, z in f))
        paths.append(str(p))
    return paths


def run(cmd) -> tuple[float, str]:
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return wall, r.stdout


def in_process(folder: Path, k: int, runs: int) -> tuple[list, list]:
    """(whole-sequence plan() times, prefix-path times), seconds, for the same re-plan."""
    from formation4d.files import read_plan_json, read_segments
    from formation4d.plan import plan
    from formation4d.replan import replan_kwargs, replan_plan

    doc = read_plan_json(folder / "plan.json")
    old = read_segments(folder / "segments.csv")
    forms, names, kw = replan_kwargs(doc, str(folder))
    lost = [int(u) - 1 for u in LOST.split(",")]
    whole, prefix = [], []
    for _ in range(runs):
        t = time.perf_counter()
        plan(forms, names=names, lost_uavs=lost, lost_after_formation=k, **kw)
        whole.append(time.perf_counter() - t)
        t = time.perf_counter()
        replan_plan(doc, old, lost, k, str(folder))
        prefix.append(time.perf_counter() - t)
    return whole, prefix


def at_time(py, folder: Path, runs: int):
    """``--at-time T`` inside stage 1 and stage 2 of the first show (40 % into the stage's longest phase)."""
    import json

    doc = json.loads((folder / "plan.json").read_text())
    print(f"\nformation4d replan DIR --lost {LOST} --at-time T --out NEW (mid-transition); best of {runs}")
    for k in (1, 2):
        rest = doc["stages"][k - 1]["rest_times_s"]
        i = max(range(len(rest) - 1), key=lambda q: rest[q + 1] - rest[q])
        t = rest[i] + 0.4 * (rest[i + 1] - rest[i])
        pv, walls, line = [], [], ""
        for _ in range(runs):
            wall, out = run(
                py
                + [
                    "replan",
                    str(folder),
                    "--lost",
                    LOST,
                    "--at-time",
                    f"{t:.6f}",
                    "--out",
                    str(folder.parent / f"lost-t{k}"),
                ]
            )
            pv.append(float(re.search(r"planned and verified in ([0-9.]+) s", out).group(1)))
            walls.append(wall)
            line = out.strip().splitlines()[-1]
        print(f"  stage {k}, T = {t:.3f} s: plan + verify {fmt(pv)}, whole command {fmt(walls)}\n    {line}")


def fmt(xs) -> str:
    return f"{min(xs):.3f} s (spread {max(xs) - min(xs):.3f})"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--only-time", action="store_true", help="only the --at-time (mid-transition) cases")
    args = ap.parse_args()
    n, runs = args.n, args.runs
    py = [sys.executable, "-m", "formation4d"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cases = []
        for label, forms, ks in (
            ("ground -> sphere -> ground", show(n), (1, 0)),
            ("ground -> sphere -> grid 40 m -> ground", four_formations(n), (1, 2)),
        ):
            d = tmp / f"show{len(forms)}"
            d.mkdir()
            wall, out = run(py + ["plan", *write_show(forms, d), "--safe-distance", "2", "--out", str(d / "plan")])
            print(f"{label}, N = {n}: formation4d plan {wall:.2f} s wall; {out.strip().splitlines()[-1]}")
            cases += [(label, d / "plan", k) for k in ks]
            if args.only_time:
                break
        print(f"\nformation4d replan DIR --lost {LOST} --at-formation K --out NEW; best of {runs} (spread = max - min)")
        rows = []
        for label, folder, k in [] if args.only_time else cases:
            pv, walls = [], []
            for r in range(runs):
                wall, out = run(
                    py
                    + [
                        "replan",
                        str(folder),
                        "--lost",
                        LOST,
                        "--at-formation",
                        str(k),
                        "--out",
                        str(folder.parent / f"lost{k}"),
                    ]
                )
                m = re.search(r"planned and verified in ([0-9.]+) s", out)
                pv.append(float(m.group(1)))
                walls.append(wall)
            whole, prefix = in_process(folder, k, runs)
            rows.append((label, k, pv, walls, whole, prefix))
            print(
                f"  {label}, K = {k}: plan + verify {fmt(pv)}, whole command {fmt(walls)}; in process: "
                f"whole-sequence plan() {fmt(whole)}, prefix path {fmt(prefix)}"
            )
        at_time(py, cases[0][1], runs)
        print(
            "\nplan + verify: what the command prints (the prefix built from DIR, the stages after K planned, the "
            "whole joined motion verified, the prefix checked); whole command: wall time of the process"
        )


if __name__ == "__main__":
    main()
