"""Vehicle-dynamics benchmark: plans flown through rotorpy's multirotor model and SE3 controller.

    python benchmarks/dynamics.py                       # the demo and examples/show.toml, quad and mixed fleets
    python benchmarks/dynamics.py --only demo --fleets quad,crazyflie
    python benchmarks/dynamics.py --family 4             # plus 4 seeded plans not tuned on (worst case printed)

Per plan folder and fleet: ``formation4d.dynamics.fly_folder`` (what ``simulate DIR --dynamics`` runs) and its
figures -- UAVs flown, tracking error (max, 95th percentile, along- and across-track), planned and flown minimum
separation with pair and instant, the suggested ``--position-error-m``, wall time. Fleets: ``quad`` (every UAV a
0.5 kg Hummingbird), ``sih`` (1 kg PX4 SIH quad), ``crazyflie``, and ``mixed`` = quad on odd UAV numbers, sih on
even ones (the worst mixing: neighbours in a row differ). The seeded family draws grid -> circle -> sphere
plans of other sizes, spacings and speeds (layers method) and reports the worst change of the minimum.
Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _spec(fleet: str, n: int) -> str:
    if fleet == "mixed":
        return "quad,sih:" + "/".join(str(u) for u in range(2, n + 1, 2))
    return fleet


def _report(label: str, r) -> None:
    t, p, f = r.tracking, r.planned, r.flown_separation
    print(
        f"{label}: flew {len(r.flown)}/{len(r.vehicles)} UAVs in {r.seconds:.1f} s"
        + ("" if r.fly_all else f" (T = {r.threshold_m:.2f} m, B = {r.bound_m:.3f} m, {r.pairs_flown} pairs)")
    )
    print(
        f"  tracking max {t.max_m:.3f} m (UAV {t.uav}, t = {t.t_s:.1f} s), p95 {t.p95_m:.3f} m, along "
        f"{t.along_max_m:.3f} m, across {t.across_max_m:.3f} m; per vehicle: "
        + ", ".join(f"{k} {e.max_m:.3f}/{e.p95_m:.3f}" for k, e in r.tracking_by_vehicle.items())
    )
    print(
        f"  planned min {p.min_distance_m:.3f} m (UAVs {p.pair[0]}-{p.pair[1]}, t = {p.t_s:.2f} s); flown min "
        f"{f.min_distance_m:.3f} m (UAVs {f.pair[0]}-{f.pair[1]}, t = {f.t_s:.2f} s): "
        f"{f.min_distance_m - p.min_distance_m:+.3f} m; safe distance {r.safe_distance_m:g} m; "
        f"--position-error-m {r.position_error_m:g}"
    )
    sys.stdout.flush()


def _folder(name: str, tmp: Path) -> Path:
    from formation4d.cli import main

    d = tmp / name
    t0 = time.perf_counter()
    if name == "demo":
        args = ["demo", "--no-figures", "--out", str(d)]
    else:
        args = ["plan", str(ROOT / "examples" / f"{name}.toml"), "--out", str(d)]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(args) == 0
    print(f"planned {name} in {time.perf_counter() - t0:.1f} s")
    return d


def _family(k: int, fleets):
    import formation4d as f4d
    from formation4d.dynamics import fly, parse_vehicles

    rng = np.random.default_rng(20)
    worst = {fleet: (0.0, None) for fleet in fleets}
    for s in range(k):
        n = int(rng.integers(8, 30))
        spacing = float(rng.uniform(4.0, 9.0))
        speed = float(rng.uniform(3.0, 7.0))
        safe = float(rng.uniform(1.5, 3.0))
        forms = [
            f4d.grid(n, spacing_m=spacing, altitude_m=10),
            f4d.circle(n, radius_m=spacing * n / 6, altitude_m=15),
            f4d.sphere(n, radius_m=spacing * n**0.5 / 2, center_m=(5, 5), altitude_m=25),
        ]
        pl = f4d.plan(forms, safe_distance_m=safe, speed_mps=speed, method="layers")
        for fleet in fleets:
            r = fly(pl.trajectory, parse_vehicles(_spec(fleet, n), n), safe)
            change = r.flown_separation.min_distance_m - r.planned.min_distance_m
            _report(f"seed {s} (n {n}, spacing {spacing:.1f} m, {speed:.1f} m/s, d_safe {safe:.2f} m) {fleet}", r)
            if abs(change) > abs(worst[fleet][0]):
                worst[fleet] = (change, s)
    for fleet, (change, s) in worst.items():
        print(f"family worst change of the minimum, {fleet}: {change:+.3f} m (seed {s})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="demo,show", help="plan folders to fly: demo and/or example names")
    ap.add_argument("--fleets", default="quad,mixed", help="fleets: quad, sih, crazyflie, mixed (quad/sih)")
    ap.add_argument("--family", type=int, default=0, help="seeded plans to fly as well (default 0)")
    ap.add_argument("--fly-all", action="store_true", help="fly every UAV")
    args = ap.parse_args(argv)
    from formation4d.dynamics import fly_folder
    from formation4d.files import read_segments

    fleets = [f for f in args.fleets.split(",") if f]
    with tempfile.TemporaryDirectory() as tmp:
        for name in (x for x in args.only.split(",") if x):
            d = _folder(name, Path(tmp))
            n = read_segments(d / "segments.csv").n_uavs
            for fleet in fleets:
                _report(f"{name} {fleet}", fly_folder(d, _spec(fleet, n), fly_all=args.fly_all))
    if args.family:
        _family(args.family, fleets)
    return 0


if __name__ == "__main__":
    sys.exit(main())
