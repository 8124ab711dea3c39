"""``formation4d compare-assignment``: the paper's Tables 1-2 (Hungarian vs auction vs random) for any fleet.

::

    formation4d compare-assignment F0.csv F1.csv --trials 1000,10000,100000 --out DIR
    formation4d compare-assignment --demo --cost both --out DIR
    formation4d compare-assignment --random-instances 10 --safe-distance 5 --out DIR

Writes ``DIR/assignment_comparison.csv`` (one row per cost, trial count and method) and
``DIR/assignment_comparison.png`` (both tables as bar charts), and prints the tables.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys

from ..assignment import COSTS
from ..assignment.auction import DEFAULT_EPSILON
from ..assignment.comparison import METHODS, PAPER_TRIALS, compare_fixed, compare_random_instances
from ..errors import InputError
from ..files import write_outputs
from ..formations import check_formation, from_csv
from .args import positive_number, whole_number

__all__ = ["add_parser", "cmd_compare_assignment", "comparison_csv", "comparison_table", "parse_trials", "CSV_COLUMNS"]

CSV_COLUMNS = (
    "method",
    "trials",
    "mean_total_m",
    "min_total_m",
    "max_total_m",
    "time_s",
    "time_per_trial_s",
    "cost",
    "mean_cost",
    "mean_optimum_cost",
    "mean_excess_cost",
    "optimal_trials",
    "optimal_fraction",
    "min_separation_m",
    "mean_min_separation_m",
    "n_uavs",
    "instance",
    "epsilon",
    "seed",
)

_LABELS = {"hungarian": "Hungarian algorithm assignment", "auction": "auction algorithm", "random": "randomly assigned"}
_MAX_TRIALS = 10_000_000
_PROGRESS_FROM = 10_000  # show a bar when the run has at least this many trials in all


def parse_trials(text: str) -> tuple[int, ...]:
    """``1000,10000,100000`` -> (1000, 10000, 100000); each a whole number 1 .. 10,000,000."""
    out = []
    for part in text.split(","):
        p = part.strip().replace("_", "")
        if not p.isdigit():
            raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers of trials, got {text!r}")
        v = int(p)
        if not 1 <= v <= _MAX_TRIALS:
            raise argparse.ArgumentTypeError(f"each trial count must be 1 .. {_MAX_TRIALS:,}, got {v} in {text!r}")
        out.append(v)
    return tuple(out)


_count = whole_number(2, "a whole number of UAVs >= 2")
_seed = whole_number(0, "a non-negative whole number")


def add_parser(subparsers):
    p = subparsers.add_parser(
        "compare-assignment",
        help="Hungarian vs auction vs random assignment over many trials (the paper's Tables 1-2)",
        description="Compare Hungarian (scipy), auction (Bertsekas, epsilon-scaling) and random assignment: total "
        "track length and wall time over 1,000 / 10,000 / 100,000 trials, as in the paper's Tables 1-2.",
    )
    p.add_argument(
        "inputs", nargs="*", metavar="F.csv", help="start formation F0.csv (row k = UAV k) and target F1.csv"
    )
    p.add_argument(
        "--demo", action="store_true", help="use the embedded demo's first two formations (one-line -> circle)"
    )
    p.add_argument(
        "--random-instances",
        type=_count,
        metavar="N",
        help="fresh random start and target formations of N UAVs in every trial",
    )
    p.add_argument(
        "--trials",
        type=parse_trials,
        default=PAPER_TRIALS,
        metavar="T1,T2,...",
        help="trial counts, comma-separated (default 1000,10000,100000)",
    )
    p.add_argument(
        "--cost",
        choices=COSTS + ("both",),
        default="distance",
        help="cost to minimise: distance (the paper's), squared (CAPT's) or both (default distance)",
    )
    p.add_argument(
        "--epsilon",
        type=positive_number,
        default=DEFAULT_EPSILON,
        metavar="E",
        help=f"the auction's final epsilon in cost units (m or m^2); its total is within N*E of the "
        f"optimum (default {DEFAULT_EPSILON:g})",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of the random assignments and instances (default 0)")
    p.add_argument(
        "--safe-distance",
        type=positive_number,
        metavar="M",
        help="minimum slot spacing: of the random instances (default 5), or checked on the CSV formations",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--progress",
        dest="progress",
        action="store_true",
        default=None,
        help=f"always show a progress bar (default: on runs of {_PROGRESS_FROM:,} trials or more)",
    )
    p.add_argument("--no-progress", dest="progress", action="store_false", help="never show a progress bar")
    p.set_defaults(func=cmd_compare_assignment)
    return p


def _load_fixed(args):
    if args.demo:
        from ..scenario import demo_scenario

        sc = demo_scenario()
        names = sc.formation_names[:2]
        return sc.formations[0], sc.formations[1], f"demo {names[0]} -> {names[1]}"
    if len(args.inputs) != 2:
        raise InputError(
            f"compare-assignment: expected a start and a target formation CSV, got {len(args.inputs)} file(s)"
        )
    f0, f1 = (from_csv(p) for p in args.inputs)
    sd = args.safe_distance or 0.0
    check_formation(f0, len(f0), sd, args.inputs[0])
    if len(f0) < 2:
        raise InputError(f"{args.inputs[0]}: expected at least 2 UAVs, got {len(f0)}")
    check_formation(f1, len(f0), sd, args.inputs[1])
    return f0, f1, f"{args.inputs[0]} -> {args.inputs[1]}"


def _progress_bar(args, total_units: int, total_trials: int):
    show = args.progress if args.progress is not None else total_trials >= _PROGRESS_FROM
    if not show:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is in the "fast" extra; without it, no bar
        return None
    return tqdm(
        total=total_units,
        file=sys.stderr,
        unit="solve",
        unit_scale=True,
        desc="compare-assignment",
        leave=False,
        mininterval=0.5,
    )


def _g(v) -> str:
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else str(v)
    return str(v)


def comparison_csv(comp) -> str:
    """``assignment_comparison.csv`` text: one row per (cost, trials, method), columns :data:`CSV_COLUMNS`."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in comp.rows:
        w.writerow(
            [
                r.method,
                r.trials,
                _g(r.mean_total_m),
                _g(r.min_total_m),
                _g(r.max_total_m),
                _g(r.time_s),
                _g(r.time_per_trial_s),
                r.cost,
                _g(r.mean_cost),
                _g(r.mean_optimum_cost),
                _g(r.mean_excess_cost),
                r.optimal_trials,
                _g(r.optimal_fraction),
                _g(r.min_separation_m),
                _g(r.mean_min_separation_m),
                comp.n_uavs,
                comp.instance,
                _g(comp.epsilon),
                comp.seed,
            ]
        )
    return buf.getvalue()


def comparison_table(comp, title: str) -> str:
    """The printed tables, shaped like the paper's Tables 1-2, plus the extra figures."""
    lines = []
    width = 34
    head = "Times".ljust(width) + "".join(f"{t:>14,}" for t in comp.trials)
    head16 = "Times".ljust(width) + "".join(f"{t:>16,}" for t in comp.trials)
    for cost in comp.costs:
        unit = "m" if cost == "distance" else "m^2"
        lines.append(
            f"{title}: {comp.n_uavs} UAVs, cost {cost}, auction epsilon {comp.epsilon:g} {unit}, seed {comp.seed}"
        )
        lines.append("Table 1. Average total track length comparison.")
        lines.append(head)
        for m in METHODS:
            lines.append(
                f"{_LABELS[m]}(m)".ljust(width)
                + "".join(f"{comp.get(m, t, cost).mean_total_m:>14.4f}" for t in comp.trials)
            )
        lines.append("Table 2. Calculated time comparison (total wall-clock seconds for all trials).")
        lines.append(head)
        for m in METHODS:
            lines.append(
                f"{_LABELS[m]}(s)".ljust(width) + "".join(f"{comp.get(m, t, cost).time_s:>14.6f}" for t in comp.trials)
            )
        lines.append(f"Beyond the paper: trials at the {cost} optimum / worst straight-line min separation (m).")
        lines.append(head16)
        for m in METHODS:
            cells = []
            for t in comp.trials:
                r = comp.get(m, t, cost)
                cells.append(f"{r.optimal_fraction:>7.2%} {r.min_separation_m:>6.2f}")  # 99.95% stays 99.95%
            lines.append(f"{m}".ljust(width) + "".join(f"{c:>16}" for c in cells))
        lines.append("")
    return "\n".join(lines)


def _chart_writer(comp, title: str):
    def write(folder):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np

        colors = {"hungarian": "#1f77b4", "auction": "#ff7f0e", "random": "#7f7f7f"}
        nc = len(comp.costs)
        fig, axes = plt.subplots(nc, 2, figsize=(11, 4.2 * nc), squeeze=False)
        x = np.arange(len(comp.trials))
        wbar = 0.26
        for row, cost in enumerate(comp.costs):
            ax1, ax2 = axes[row]
            for k, m in enumerate(METHODS):
                rs = [comp.get(m, t, cost) for t in comp.trials]
                mean = np.array([r.mean_total_m for r in rs])
                err = np.clip(
                    [[r.mean_total_m - r.min_total_m for r in rs], [r.max_total_m - r.mean_total_m for r in rs]],
                    0.0,
                    None,
                )  # rounding can make -1e-14
                ax1.bar(x + (k - 1) * wbar, mean, wbar, yerr=err, capsize=3, color=colors[m], label=_LABELS[m])
                ax2.bar(x + (k - 1) * wbar, [max(r.time_s, 1e-6) for r in rs], wbar, color=colors[m], label=_LABELS[m])
            for ax in (ax1, ax2):
                ax.set_xticks(x, [f"{t:,}" for t in comp.trials])
                ax.set_xlabel("trials")
                ax.grid(axis="y", alpha=0.3)
            ax1.set_ylabel("mean total track length (m), bars min-max")
            ax1.set_title(f"Table 1: total track length, cost {cost}")
            ax2.set_yscale("log")
            ax2.set_ylabel("total wall-clock time for all trials (s)")
            ax2.set_title(f"Table 2: computation time, cost {cost}")
            top = max(comp.get(m, t, cost).max_total_m for m in METHODS for t in comp.trials)
            ax1.set_ylim(0, 1.3 * top)
            ax1.legend(fontsize=8, loc="upper left", ncol=3)
        fig.suptitle(f"{title}: {comp.n_uavs} UAVs, auction epsilon {comp.epsilon:g}, seed {comp.seed}")
        fig.tight_layout()
        fig.savefig(folder / "assignment_comparison.png", dpi=110)
        plt.close(fig)

    return write


def cmd_compare_assignment(args) -> int:
    sources = int(bool(args.demo)) + int(args.random_instances is not None) + int(bool(args.inputs))
    if sources != 1:
        raise InputError("compare-assignment: give exactly one of F0.csv F1.csv, --demo or --random-instances N")
    costs = COSTS if args.cost == "both" else (args.cost,)
    total_trials = sum(args.trials) * len(costs)
    if args.random_instances is None:
        starts, goals, title = _load_fixed(args)
        run = lambda progress: compare_fixed(
            starts,
            goals,
            args.trials,
            costs,
            args.epsilon,
            args.seed,  # noqa: E731
            progress=progress,
        )
    else:
        sd = args.safe_distance or 5.0
        title = f"random instances (slots >= {sd:g} m apart)"
        run = lambda progress: compare_random_instances(
            args.random_instances,
            args.trials,
            costs,
            sd,  # noqa: E731
            args.epsilon,
            args.seed,
            progress=progress,
        )
    bar = _progress_bar(args, total_trials * len(METHODS), total_trials)
    try:
        comp = run(bar.update if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    print(comparison_table(comp, title))
    written = write_outputs(args.out, {"assignment_comparison.csv": comparison_csv(comp)}, [_chart_writer(comp, title)])
    print(f"wrote {len(written)} files to {args.out}")
    return 0
