"""``formation4d simulate DIR --firmware px4|ardupilot``: replay the exported missions through the autopilot
model, Monte Carlo over start jitter and position error; prints and writes ``DIR/simulation/``.
``formation4d simulate DIR --dynamics VEHICLE``: fly the exact trajectories through multicopter dynamics
(:mod:`formation4d.dynamics`); prints and writes ``DIR/simulation/dynamics.csv``."""

from __future__ import annotations

import csv
import io
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..files import write_outputs
from ..missions.facts import FIRMWARES
from .args import non_negative, whole_number

__all__ = ["add_parser", "cmd_simulate"]


def add_parser(subparsers):
    p = subparsers.add_parser(
        "simulate",
        help="replay the exported missions through a documented PX4 / ArduPilot "
        "multicopter model (Monte Carlo) and report separation and lateness",
    )
    p.add_argument(
        "dir", metavar="DIR", help="a plan folder with exported missions (formation4d export DIR --format plan,wpl)"
    )
    p.add_argument(
        "--firmware",
        choices=FIRMWARES,
        default=None,
        help="the firmware whose exported missions to replay (default: the one exported; required when "
        "missions for both were exported)",
    )
    p.add_argument(
        "--dynamics",
        metavar="VEHICLES",
        help="instead, fly the plan's exact trajectories (segments.csv) through multicopter dynamics with "
        "an SE3 controller (rotorpy): a vehicle (quad, crazyflie, sih) for every "
        "UAV, NAME:UAVS entries for a mixed fleet (quad,crazyflie:11-20 or quad:1-5/11-15,sih:6-10/"
        "16-20), or a CSV file with header uav,vehicle",
    )
    p.add_argument(
        "--fly-all",
        action="store_true",
        help="with --dynamics: fly every UAV, not only those of the pairs that can come near the safe distance",
    )
    p.add_argument(
        "--runs", type=whole_number(1, "a whole number of runs >= 1"), default=20, help="Monte Carlo runs (default 20)"
    )
    p.add_argument(
        "--start-jitter-s",
        type=non_negative,
        default=0.5,
        metavar="J",
        help="each UAV starts its mission at an offset uniform in [0, J] s (default 0.5)",
    )
    p.add_argument(
        "--position-error-m",
        type=non_negative,
        default=0.0,
        metavar="E",
        help="a slowly varying position error of at most E m per UAV (default 0)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.set_defaults(func=cmd_simulate)
    return p


def _figure(sim, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    for run, (label, colour) in (
        (sim.median_run, ("median run", "tab:blue")),
        (sim.worst_run, ("worst run", "tab:red")),
    ):
        t, d = sim.curves[run]
        ax.plot(t, d, color=colour, lw=1.2, label=f"{label} ({run}): min {d.min():.2f} m")
    ax.axhline(sim.safe_distance_m, color="red", ls="--", lw=1, label=f"safe distance {sim.safe_distance_m:g} m")
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel("smallest distance between two UAVs (m)")
    ax.set_title(f"replayed {sim.firmware} missions: separation over time")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _cmd_dynamics(args) -> int:
    from ..dynamics import fly_folder, per_uav_csv, summary_lines
    from ..errors import require_modules

    require_modules("dynamics", "rotorpy", what="simulations through vehicle dynamics")
    d = Path(args.dir)
    result = fly_folder(d, args.dynamics, fly_all=args.fly_all)
    for line in summary_lines(result):
        print(line)
    written = write_outputs(d, {"simulation/dynamics.csv": per_uav_csv(result)})
    print(f"wrote {len(written)} files to {d / 'simulation'}")
    return 0


def cmd_simulate(args) -> int:
    from ..errors import require_modules
    from ..simulate import pick_firmware, simulate

    if args.dynamics is not None:
        if args.firmware is not None:
            raise InputError("give --firmware (replay the missions) or --dynamics (fly the trajectories), not both")
        return _cmd_dynamics(args)
    if args.fly_all:
        raise InputError("--fly-all goes with --dynamics")
    require_modules("export", "pymap3d", what="replaying missions")
    d = Path(args.dir)
    if not d.is_dir():
        raise InputError(f"{d}: no such folder")
    args.firmware = pick_firmware(d, args.firmware)
    bar = None
    if args.runs >= 20:
        try:
            from tqdm import tqdm

            bar = tqdm(total=args.runs, desc="runs", file=sys.stderr, leave=False)
        except ImportError:
            bar = None
    try:
        sim = simulate(
            d,
            args.firmware,
            runs=args.runs,
            start_jitter_s=args.start_jitter_s,
            position_error_m=args.position_error_m,
            seed=args.seed,
            progress=bar.update if bar is not None else None,
        )
    finally:
        if bar is not None:
            bar.close()
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run", "min_separation_m", "uav_a", "uav_b", "t_s", "max_lateness_s"])
    for r in sim.runs:
        w.writerow([r.run, f"{r.min_separation_m:.4f}", r.uav_a, r.uav_b, f"{r.t_s:.3f}", f"{r.max_lateness_s:.3f}"])
    mins = np.array([r.min_separation_m for r in sim.runs])
    med, worst = sim.runs[sim.median_run], sim.runs[sim.worst_run]
    print(
        f"{len(sim.runs)} runs of the {args.firmware} missions (start jitter up to {args.start_jitter_s:g} s, "
        f"position error up to {args.position_error_m:g} m, seed {args.seed})"
    )
    print("model: " + _model_line(args.dir, args.firmware))
    print("certified: " + _family_line(args.dir, args.firmware))
    print(
        f"median min separation {med.min_separation_m:.3f} m (run {med.run}: UAV {med.uav_a} and UAV {med.uav_b} "
        f"at t = {med.t_s:.2f} s)"
    )
    print(
        f"worst  min separation {worst.min_separation_m:.3f} m (run {worst.run}: UAV {worst.uav_a} and UAV "
        f"{worst.uav_b} at t = {worst.t_s:.2f} s)"
    )
    print(
        f"runs below the safe distance {sim.safe_distance_m:g} m: {int((mins < sim.safe_distance_m - 1e-6).sum())} "
        f"of {len(mins)} ({sim.below_safe_share:.0%})"
    )
    if sim.missed_gates:
        print(
            f"WARNING: {sim.missed_gates} UTC gate(s) reached after their time over all runs: ArduPilot would wait "
            "for that time of day tomorrow"
        )
    late = np.array([r.lateness_s for r in sim.runs]) if sim.runs and sim.runs[0].lateness_s else np.zeros((0, 0))
    for k in range(late.shape[1] if late.ndim == 2 else 0):
        print(f"formation {k + 1}: lateness median {np.median(late[:, k]):+.2f} s, worst {late[:, k].max():+.2f} s")
    writers = []
    try:
        import matplotlib  # noqa: F401

        writers.append(lambda out: _figure(sim, Path(out) / "simulation" / "separation.png"))
    except ImportError:
        print("note: no figure (needs matplotlib: pip install 'formation4d[plot]')")

    def make_dir(out):
        (Path(out) / "simulation").mkdir(parents=True, exist_ok=True)

    written = write_outputs(d, {"simulation/summary.csv": buf.getvalue()}, [make_dir] + writers)
    print(f"wrote {len(written)} files to {d / 'simulation'}")
    return 0


def _family_line(plan_dir, firmware: str) -> str:
    """What the export certified the missions for (missions.json ``family``: every flight of the firmware family,
    :mod:`formation4d.missions.family`), or that it did not."""
    from ..simulate import read_missions

    _m, _fw, meta = read_missions(plan_dir, firmware)
    fam = meta.get("family")
    if not fam:
        return "not certified for the firmware family (exported before formation4d certified it: export again)"
    head = "the plan was certified for the whole firmware family, not only this model: " if fam.get("ok") else ""
    return head + f"it {fam['statement']}"


def _model_line(plan_dir, firmware: str) -> str:
    """Which firmware model the runs flew (formation4d.missions.model), with the limits it read."""
    from ..simulate import read_missions

    _m, fw, _meta = read_missions(plan_dir, firmware)
    jerk = f"S-curves with jerk {fw.jerk_mps3:g} m/s^3" if fw.jerk_mps3 else "trapezoids (no jerk limit)"
    accept = (
        f", a waypoint accepted within {fw.rules.acceptance_written_m:g} m (param2) horizontally and "
        f"{fw.alt_acceptance_m:g} m vertically, its hold timed from there"
        if firmware == "px4"
        else ", waypoints reached at the leg's end"
    )
    return (
        f"{firmware}: straight rest-to-rest legs, {jerk}, {fw.accel_xy_mps2:g} m/s^2 horizontal, "
        f"{fw.accel_up_mps2:g} / {fw.accel_down_mps2:g} m/s^2 up / down{accept} (formation4d.missions.model)"
    )
