"""The compare-methods tables in docs/layers.md: paper vs layers vs stagger on the demo and generated scenarios.

    python benchmarks/compare_methods.py      # prints Markdown

Every table is timed by the default smooth time law (3 m/s^2 horizontal, 2 m/s^2 vertical); the last one is the
demo again under the idealised constant-speed timing (``--accel inf``), the paper's own model.
"""

import math
from pathlib import Path

from formation4d.cli import method_table
from formation4d.compare import compare_methods
from formation4d.formations import from_csv
from formation4d.scenario import load_scenario

EX = Path(__file__).resolve().parents[1] / "examples"

CASES = [
    ("demo (10 UAVs, d_safe 5 m), the paper's distance cost", "demo.toml", "distance"),
    ("demo, squared cost", "demo.toml", "squared"),
    ("crossing lines (20 UAVs, east-west -> north-south -> east-west, d_safe 2 m)", "crossing_lines.toml", "squared"),
    ("ground grid -> sphere -> ground grid (100 UAVs, d_safe 2 m)", "grid_sphere.toml", "squared"),
    ("ground grid -> sphere -> ground grid, distance cost", "grid_sphere.toml", "distance"),
]


def main():
    for title, name, cost in CASES:
        sc = load_scenario(EX / name)
        lim = {k: sc.settings[k] for k in ("speed_mps", "climb_speed_mps") if k in sc.settings}
        rows = compare_methods(sc.formations, sc.settings["safe_distance_m"], cost=cost, **lim)
        print(f"**{title}** (`formation4d compare-methods examples/{name} --cost {cost} --out DIR`)\n")
        print(method_table(rows, "md"))
    forms = [from_csv(EX / f"box3d_{k}.csv") for k in range(3)]
    rows = compare_methods(forms, 2.0, cost="squared", speed_mps=8.0, climb_speed_mps=3.0)
    print(
        "**random 3D boxes (40 UAVs in 30 x 30 x 15 m, d_safe 2 m)** (`formation4d compare-methods "
        "examples/box3d_0.csv examples/box3d_1.csv examples/box3d_2.csv --safe-distance 2 --speed 8 "
        "--climb-speed 3 --out DIR`)\n"
    )
    print(method_table(rows, "md"))
    sc = load_scenario(EX / "demo.toml")
    rows = compare_methods(
        sc.formations, sc.settings["safe_distance_m"], cost="distance", accel_mps2=math.inf, climb_accel_mps2=math.inf
    )
    print(
        "**demo, distance cost, idealised timing** (`formation4d compare-methods examples/demo.toml --cost distance "
        "--accel inf --out DIR`)\n"
    )
    print(method_table(rows, "md"))


if __name__ == "__main__":
    main()
