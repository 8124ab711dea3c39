"""How the Crazyswarm export fits the Crazyflie's trajectory memory on fresh indoor plans (figures, no asserts).

    python benchmarks/crazyswarm_fit.py [--instances 12] [--seed 7]

Each instance: 8, 12 or 16 UAVs, 3 to 7 formations drawn at random (grid, circle, line, triangle; sizes, centres,
heights and headings inside a 4 m x 4 m x 2.5 m room; lines 0.45 m apart, up to 6.75 m long), Crazyflie limits
(safe 0.3 m, vertical 0.9 m, 1 m/s, 1.5 m/s^2), with and without a jerk limit. Printed per instance: the exact
pieces per UAV (largest), the pieces written (largest), the number of uploads, the refit figure the exporter
reports and the deviation from the exact motion found by evaluating the written CSV text every millisecond in
float32, as the firmware does.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import formation4d as f4d
from formation4d.errors import FormationError
from formation4d.export.crazyswarm import crazyswarm_plan, trajectory_csv_text


def _formation(rng, n):
    kind = rng.choice(["grid", "circle", "line", "triangle"])
    c = tuple(rng.uniform(-0.4, 0.4, 2))
    z = float(rng.uniform(0.8, 1.6))
    if kind == "grid":
        return f4d.grid(
            n, spacing_m=float(rng.uniform(0.6, 0.8)), center_m=c, altitude_m=z, heading_deg=float(rng.uniform(0, 90))
        )
    if kind == "circle":
        return f4d.circle(
            n, radius_m=float(max(rng.uniform(1.0, 1.6), 0.75 * n / (2 * np.pi))), center_m=c, altitude_m=z
        )
    if kind == "line":
        return f4d.line(n, spacing_m=0.45, center_m=c, altitude_m=z, heading_deg=float(rng.uniform(0, 180)))
    return f4d.triangle(n, side_m=float(rng.uniform(2.4, 3.2)), center_m=c, altitude_m=z)


def _flown_deviation(pieces_text, traj, i, t0, t1):
    rows = np.array([[float(v) for v in line.split(",")] for line in pieces_text.splitlines()[1:]])
    d = rows[:, 0].astype(np.float32)
    c = rows[:, 1:].reshape(-1, 4, 8).astype(np.float32)
    ts = np.arange(t0, t1, 1e-3)
    t = (ts - t0).astype(np.float32)
    piece = np.full(len(t), -1)
    for k, dk in enumerate(d):
        here = (piece < 0) & (t <= dk)
        piece[here] = k
        t = np.where(piece < 0, (t - dk).astype(np.float32), t)
    piece[piece < 0], t[piece < 0] = len(d) - 1, d[-1]
    flown = np.zeros((len(t), 3), np.float32)
    for ax in range(3):
        acc = np.zeros(len(t), np.float32)
        for q in range(7, -1, -1):
            acc = (acc * t + c[piece, ax, q]).astype(np.float32)
        flown[:, ax] = acc
    return float(np.linalg.norm(flown - traj.positions_at(ts)[i], axis=1).max())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=12)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    worst_dev, worst_pieces, done = 0.0, 0, 0
    for k in range(args.instances):
        n = int(rng.choice([8, 12, 16]))
        forms = [_formation(rng, n) for _ in range(int(rng.integers(3, 8)))]
        jerk = 4.0 if k % 2 else None
        try:
            pl = f4d.plan(
                forms,
                safe_distance_m=0.3,
                vertical_safe_distance_m=0.9,
                speed_mps=1.0,
                climb_speed_mps=0.5,
                accel_mps2=1.5,
                climb_accel_mps2=1.0,
                jerk_mps3=jerk,
            )
        except FormationError as exc:
            print(f"{k:2d}: N={n:2d} {len(forms)} formations jerk={jerk}: no plan ({str(exc)[:60]})")
            continue
        traj = pl.trajectory
        exact = crazyswarm_plan(traj, max_pieces=10**6)
        t = time.perf_counter()
        try:
            cp = crazyswarm_plan(traj)
        except FormationError as exc:
            print(
                f"{k:2d}: N={n:2d} jerk={jerk}: exact {max(p.n_pieces for p in exact.uploads[0].pieces)} pieces; "
                f"refused: {exc}"
            )
            continue
        dt = time.perf_counter() - t
        dev = max(
            _flown_deviation(trajectory_csv_text(p), traj, i, u.t0_s, u.t1_s)
            for u in cp.uploads
            for i, p in enumerate(u.pieces)
        )
        most = max(p.n_pieces for u in cp.uploads for p in u.pieces)
        print(
            f"{k:2d}: N={n:2d} {len(forms)} formations jerk={jerk}: {traj.duration_s:5.1f} s, exact "
            f"{max(p.n_pieces for p in exact.uploads[0].pieces):3d} pieces -> written {most:2d}, "
            f"{len(cp.uploads)} upload(s), refit figure {cp.max_error_m * 1000:.3f} mm, flown deviation "
            f"{dev * 1000:.3f} mm, {dt:.1f} s"
        )
        worst_dev, worst_pieces, done = max(worst_dev, dev), max(worst_pieces, most), done + 1
    print(
        f"worst over {done} instances: flown deviation {worst_dev * 1000:.3f} mm (tolerance 1 mm), "
        f"largest upload {worst_pieces} pieces (memory holds 31)"
    )


if __name__ == "__main__":
    main()
