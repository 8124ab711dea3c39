"""Time ``write_figures`` on a 1000-UAV plan (grid on the ground -> sphere at 70 m, straight lines, CAPT cost).

    python benchmarks/plot_scale.py [N] [--out DIR]

Prints the planning time, the time of each figure and of view.html, the total, and the files' sizes.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import formation4d as f4d
from formation4d import plotting
from formation4d.cli import plan_files
from formation4d.files import write_outputs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("n", nargs="?", type=int, default=1000)
    ap.add_argument("--out", help="keep the plan folder here (default: a temporary folder)")
    args = ap.parse_args()
    n = args.n
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="plot-scale-")) / "plan"
    forms = [f4d.grid(n, 3, altitude_m=0), f4d.sphere(n, 60, altitude_m=70)]
    t0 = time.perf_counter()
    pl = f4d.plan(forms, 2.0, method="straight", cost="squared")
    t_plan = time.perf_counter() - t0
    write_outputs(out, plan_files(pl, f"grid-to-sphere-{n}", ["grid", "sphere"]))
    print(f"{n} UAVs: planned and verified in {t_plan:.2f} s; {pl.report.summary().splitlines()[0]}")

    data = plotting.load_plan_dir(out)
    steps = [(f"stage_{s['index']}.png", lambda k=k: plotting.stage_figure(data, k)) for k, s in enumerate(data.stages)]
    steps += [
        ("mission.png", lambda: plotting.mission_figure(data)),
        ("top_view.png", lambda: plotting.top_view_figure(data)),
        ("separation.png", lambda: plotting.separation_figure(data)),
    ]
    scratch = Path(tempfile.mkdtemp(prefix="plot-scale-figs-"))
    for name, make in steps:
        t = time.perf_counter()
        make().savefig(scratch / name, dpi=110)
        print(f"  {name:<16} {time.perf_counter() - t:6.2f} s")
    t = time.perf_counter()
    plotting.view_figure(data).write_html(scratch / "view.html", include_plotlyjs=True)
    print(f"  {'view.html':<16} {time.perf_counter() - t:6.2f} s  ({len(plotting.view_times(data))} frames)")

    t = time.perf_counter()
    written = plotting.write_figures(out)
    total = time.perf_counter() - t
    for p in written:
        print(f"  wrote {p} ({p.stat().st_size / 1e6:.2f} MB)")
    print(f"write_figures for {n} UAVs: {total:.2f} s (target: under 60 s)")


if __name__ == "__main__":
    main()
