"""A straightforward all-pairs greedy layer planner, for comparison with ``formation4d plan``.

    python benchmarks/allpairs_baseline.py F0.csv F1.csv [F2.csv ...] --safe-distance M --out DIR

Same inputs, same outputs (``DIR/trajectories.csv``), same three-phase layer schedule and the same exact pair
clearance as formation4d's ``layers`` method, but done the plain way: dense ``linear_sum_assignment`` on the
full cost matrix, each UAV checked against *every* UAV placed before it (no broad phase), and the plan verified
by an exact closest approach of *every* pair in every time interval. It exists only to be timed beside
formation4d (``benchmarks/scale.py``); it is not part of the package.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from formation4d.avoidance.base import layer_motion
from formation4d.avoidance.layers import layer_clearance
from formation4d.files import trajectories_csv
from formation4d.formations import from_csv
from formation4d.geometry import closest_approach
from formation4d.settings import Limits
from formation4d.timeline import join, uav_waypoints


def greedy_all_pairs(starts, goals, limits):
    n = len(starts)
    L = np.zeros(n, dtype=np.int64)
    for i in range(n):
        if i == 0:
            continue
        A = starts[i] - starts[:i]
        B = goals[i] - goals[:i]
        for cand in range(65):
            if layer_clearance(A, B, cand - L[:i], limits.layer_height_m).min() >= limits.safe_distance_m - 1e-6:
                L[i] = cand
                break
        else:
            raise SystemExit("no layering found")
    return layer_motion(starts, goals, L, limits, "all-pairs greedy")


def all_pairs_min(times, pos, chunk=2_000_000):
    n = pos.shape[0]
    i, j = np.triu_indices(n, 1)
    best = np.inf
    for k in range(len(times) - 1):
        for c in range(0, len(i), chunk):
            a, b = i[c : c + chunk], j[c : c + chunk]
            d, _ = closest_approach(pos[a, k], pos[a, k + 1], pos[b, k], pos[b, k + 1])
            best = min(best, float(d.min()))
    return best


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("inputs", nargs="+")
    ap.add_argument("--safe-distance", type=float, required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    forms = [from_csv(p) for p in args.inputs]
    limits = Limits(args.safe_distance)
    pieces, current = [], forms[0]
    for f in forms[1:]:
        r, c = linear_sum_assignment(cdist(current, f, "sqeuclidean"))
        goals = f[c[np.argsort(r)]]
        m = greedy_all_pairs(current, goals, limits)
        pieces.append((m.times_s, m.positions_m))
        current = goals
    times, pos = join(pieces)
    d = all_pairs_min(times, pos)
    if d < limits.safe_distance_m - 1e-6:
        print(f"unsafe: {d:.3f} m", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "trajectories.csv").write_text(trajectories_csv(uav_waypoints(times, pos)))
    print(f"min separation {d:.3f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
