"""The ``formation4d`` command. Every FormationError is caught here, once, and becomes an exit status:
0 done; 1 no safe plan could be made (nothing written as the plan); 2 bad input or arguments (one line on
stderr saying what and where; nothing written).
"""

from __future__ import annotations

import argparse
import csv
import importlib
import io
import sys
import time
from pathlib import Path

import numpy as np

from . import __version__
from .avoidance import METHODS, STRATEGIES
from .assignment import COSTS
from .errors import FormationError, InputError, UnsafePlanError, require_modules
from .files import (PLAN_OUTPUTS, plan_json, read_trajectories, trajectories_csv, uav_label, waypoint_table_csv,
                    write_outputs)
from .formations import check_formation, from_csv
from .plan import plan
from .scenario import demo_scenario, load_scenario
from .verify import verify_waypoints

__all__ = ["main", "build_parser", "plan_files", "parse_origin", "positive_number", "method_table"]

# Modules that add subcommands: each has ``add_parser(subparsers)``, which sets ``func(args) -> int``.
EXTRA_COMMANDS: list[str] = ["formation4d.plot_command", "formation4d.compare_assignment_cli", "formation4d.export.command"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def positive_number(text: str) -> float:
    """argparse type: a positive finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def parse_origin(text: str) -> tuple[float, float, float]:
    """``LAT,LON[,ALT]`` in degrees and metres."""
    parts = text.split(",")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON[,ALT] in degrees (and metres), got {text!r}") from None
    if len(vals) not in (2, 3) or not all(np.isfinite(vals)):
        raise argparse.ArgumentTypeError(f"expected LAT,LON[,ALT] in degrees (and metres), got {text!r}")
    if not (-90 <= vals[0] <= 90 and -180 <= vals[1] <= 180):
        raise argparse.ArgumentTypeError(f"latitude must be within [-90, 90] and longitude within [-180, 180], got {text!r}")
    return (vals[0], vals[1], vals[2] if len(vals) == 3 else 0.0)


def _add_limits(p, required_safe=False):
    p.add_argument("--safe-distance", type=positive_number, required=required_safe, metavar="M",
                   help="safe distance between UAVs, metres")
    p.add_argument("--speed", type=positive_number, metavar="V", help="horizontal speed limit, m/s (default 5)")
    p.add_argument("--climb-speed", type=positive_number, metavar="VZ", help="vertical speed limit, m/s (default 2.5)")


def _add_planner(p):
    _add_limits(p)
    p.add_argument("--method", choices=sorted(METHODS),
                   help="avoidance method: layers (exact 4D, fewest layers), paper (Zhang et al. 2022), straight "
                        "(no avoidance); default: the scenario's, else layers")
    p.add_argument("--strategy", choices=tuple(STRATEGIES),
                   help="for --method layers: altitude layers (default; falls back to the others where no layering "
                        "exists), offsets (shifts along 26 directions), stagger (departure delays) or auto (per stage, "
                        "the shorter of altitude and stagger)")
    p.add_argument("--cost", choices=COSTS, help="assignment cost (default: the scenario's, else squared)")
    p.add_argument("--layer-spacing", type=positive_number, metavar="M", help="height between altitude layers (default: the safe distance)")


def _add_outputs(p, figures_default: bool):
    p.add_argument("--out", required=not figures_default, metavar="DIR", help="output folder")
    p.add_argument("--keep-unsafe", action="store_true",
                   help="if the plan fails verification, still write it as DIR/trajectories.unsafe.csv for inspection")
    if figures_default:
        p.add_argument("--no-figures", dest="figures", action="store_false", help="skip figures and view.html")
    else:
        p.add_argument("--figures", action="store_true", help="also write DIR/figures/*.png and DIR/view.html")
    p.add_argument("--export", metavar="FORMATS", help="also export (plan,wpl,kml,skybrush,csv or all) into DIR/export")
    p.add_argument("--origin", type=parse_origin, metavar="LAT,LON[,ALT]", help="geodetic origin of the local frame for --export")
    p.add_argument("--firmware", choices=("px4", "ardupilot"), default="px4", help="autopilot for .plan/.waypoints (default px4)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="formation4d", description="Plan verified 4D trajectories for multi-UAV formation changes.")
    parser.add_argument("--version", action="version", version=f"formation4d {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    d = sub.add_parser("demo", help="plan the embedded 10-UAV one-line -> circle -> triangle demo")
    _add_planner(d)
    _add_outputs(d, figures_default=True)
    d.set_defaults(func=cmd_demo, out_default="formation4d-demo")

    p = sub.add_parser("plan", help="plan from formation CSVs (F0 = start, row k = UAV k) or one scenario .toml")
    p.add_argument("inputs", nargs="+", metavar="F.csv|SCENARIO.toml")
    _add_planner(p)
    _add_outputs(p, figures_default=False)
    p.set_defaults(func=cmd_plan)

    v = sub.add_parser("verify", help="verify a trajectories.csv exactly, independently of the planner")
    v.add_argument("trajectories", metavar="trajectories.csv")
    _add_limits(v, required_safe=True)
    v.add_argument("--formation", action="append", default=[], metavar="F.csv",
                   help="a formation that must be formed at one instant (repeat, in order)")
    v.set_defaults(func=cmd_verify)

    c = sub.add_parser("compare-methods", help="compare paper, layers and stagger on the same inputs (table + CSV)")
    c.add_argument("inputs", nargs="+", metavar="F.csv|SCENARIO.toml")
    _add_limits(c)
    c.add_argument("--cost", choices=COSTS, help="assignment cost (default: the scenario's, else squared)")
    c.add_argument("--layer-spacing", type=positive_number, metavar="M", help="height between altitude layers")
    c.add_argument("--out", required=True, metavar="DIR", help="writes DIR/method_comparison.csv and .md")
    c.set_defaults(func=cmd_compare_methods)

    for name in EXTRA_COMMANDS:
        importlib.import_module(name).add_parser(sub)
    return parser


def _settings(args, scenario_settings: dict) -> dict:
    """CLI flags override the scenario file, which overrides the defaults."""
    s = dict(scenario_settings)
    for key, attr in (("safe_distance_m", "safe_distance"), ("speed_mps", "speed"), ("climb_speed_mps", "climb_speed"),
                      ("layer_spacing_m", "layer_spacing"), ("method", "method"), ("cost", "cost"),
                      ("strategy", "strategy")):
        v = getattr(args, attr, None)
        if v is not None:
            s[key] = v
    if "safe_distance_m" not in s:
        raise InputError("no safe distance: give --safe-distance M (or set [limits] safe_distance_m in the scenario)")
    return s


def load_inputs(inputs):
    """Formations and names from CLI inputs: one .toml scenario, or two or more formation CSVs."""
    if len(inputs) == 1 and inputs[0].lower().endswith(".toml"):
        sc = load_scenario(inputs[0])
        return sc.formations, sc.formation_names, sc.settings, sc.name, sc.origin
    if any(i.lower().endswith(".toml") for i in inputs):
        raise InputError("give either one scenario .toml or two or more formation .csv files, not both")
    if len(inputs) < 2:
        raise InputError(f"expected a start formation and at least one target formation, got {len(inputs)} file")
    forms = [from_csv(p) for p in inputs]
    return forms, [Path(p).name for p in inputs], {}, Path(inputs[-1]).stem, None


def plan_files(pl, scenario_name, names) -> dict:
    """Every file of a plan folder, as {relative path: text}."""
    n = pl.n_uavs
    files = {
        "trajectories.csv": trajectories_csv(pl.waypoints),
        "plan.json": plan_json(pl, scenario_name, names),
    }
    for i, (t, p) in enumerate(pl.waypoints):
        files[f"waypoints/uav_{uav_label(i + 1, n)}.csv"] = waypoint_table_csv(t, p)
    return files


def _writers(args, origin):
    writers = []
    if getattr(args, "figures", False):
        from .plotting import require_plot_libraries, write_figures  # the edge: only when asked

        require_plot_libraries()

        writers.append(write_figures)
    if getattr(args, "export", None):
        require_modules("export", "pymap3d", "lxml", what="exports")
        from .export import parse_formats, write_exports

        formats = parse_formats(args.export)
        origin = args.origin or origin
        writers.append(lambda d: write_exports(d, origin=origin, formats=formats, firmware=args.firmware))
    return writers


def _print_stage_table(pl, names):
    n = pl.n_uavs
    for s in pl.stages:
        a = s.assignment
        print(f"stage {s.index}: {names[s.index - 1]} -> {names[s.index]}  [{s.motion.strategy}]")
        print(f"  assignment ({a.cost} cost{'' if a.optimal else f', within {a.gap:.2%} of optimum'}):"
              f" total distance {a.total_distance_m:.4f} m")
        if n <= 20:
            print("  assignment matrix (rows UAVs, columns slots):")
            print("    " + " ".join(f"{j + 1:>2}" for j in range(n)))
            for i, row in enumerate(a.matrix):
                print(f"  {i + 1:>2} " + " ".join(f"{v:>2}" for v in row))
            print("  rising numbers: " + " ".join(f"{i + 1}:{r}" for i, r in enumerate(s.rising)))
        print(f"  layers used {s.layers_used}, highest rising number {int(s.rising.max())}, "
              f"{s.start_time_s:.2f} s -> {s.end_time_s:.2f} s")
        print(f"  planning time {s.planning_time_s * 1000:.1f} ms (assignment {s.assignment_time_s * 1000:.1f} ms,"
              f" avoidance {s.avoidance_time_s * 1000:.1f} ms)")


def run_plan(args, forms, names, settings, scenario_name, origin) -> int:
    out = Path(args.out)
    n = len(forms[0])
    for k, f in enumerate(forms):  # all input checks before any planning or writing
        check_formation(f, n, settings["safe_distance_m"], names[k])
    writers = _writers(args, origin)  # bad --export / --origin fail here, before any file
    t0 = time.perf_counter()
    progress = (lambda msg: print(msg, file=sys.stderr)) if n >= 1000 else None
    try:
        pl = plan(forms, settings["safe_distance_m"], speed_mps=settings.get("speed_mps", 5.0),
                  climb_speed_mps=settings.get("climb_speed_mps", 2.5), method=settings.get("method", "layers"),
                  cost=settings.get("cost", "squared"), layer_spacing_m=settings.get("layer_spacing_m"),
                  strategy=settings.get("strategy"), names=names, progress=progress)
    except UnsafePlanError as exc:
        if args.keep_unsafe and exc.plan is not None:
            write_outputs(out, {"trajectories.unsafe.csv": trajectories_csv(exc.plan.waypoints),
                                "plan.unsafe.json": plan_json(exc.plan, scenario_name, names)})
            print(f"unsafe plan kept for inspection: {out / 'trajectories.unsafe.csv'}", file=sys.stderr)
        raise
    elapsed = time.perf_counter() - t0
    _print_stage_table(pl, names)
    print(pl.report.summary())
    for note in pl.notes:
        print("note: " + note)
    written = write_outputs(out, plan_files(pl, scenario_name, names), writers, remove=PLAN_OUTPUTS)
    print(f"planned and verified {n} UAVs, {len(pl.stages)} stage(s), {pl.duration_s:.2f} s of flight in "
          f"{elapsed:.3f} s; wrote {len(written)} files to {out}")
    return 0


def cmd_demo(args) -> int:
    sc = demo_scenario()
    if args.out is None:
        args.out = args.out_default
    return run_plan(args, sc.formations, sc.formation_names, _settings(args, sc.settings), sc.name, sc.origin)


def cmd_plan(args) -> int:
    forms, names, settings, scenario_name, origin = load_inputs(args.inputs)
    return run_plan(args, forms, names, _settings(args, settings), scenario_name, origin)


def cmd_verify(args) -> int:
    wps = read_trajectories(args.trajectories)
    forms = [check_formation(from_csv(f), len(wps), 0.0, f) for f in args.formation]
    report = verify_waypoints([w[0] for w in wps], [w[1] for w in wps], args.safe_distance, formations=forms,
                              speed_mps=args.speed, climb_speed_mps=args.climb_speed)
    print(report.summary())
    print("VERIFIED" if report.ok else "FAILED")
    return 0 if report.ok else 1


def method_table(rows, fmt="text") -> str:
    """The compare-methods table as aligned text or Markdown."""
    head = ["stage", "method", "safe", "layers", "max rising", "extra dist (m)", "duration (s)", "min sep (m)",
            "plan time (ms)"]
    body = []
    for r in rows:
        if not r.planned:
            body.append([str(r.stage), r.method, "no plan", "-", "-", "-", "-", "-", "-"])
            continue
        body.append([str(r.stage), r.method, "yes" if r.safe else "NO", str(r.layers_used), str(r.max_rising),
                     f"{r.extra_distance_m:.1f}", f"{r.duration_s:.2f}", f"{r.min_separation_m:.3f}",
                     f"{r.planning_time_s * 1000:.1f}"])
    if fmt == "md":
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(b) + " |" for b in body]
        return "\n".join(lines) + "\n"
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    return "\n".join("  ".join(x.rjust(w) for x, w in zip(line, widths)) for line in [head] + body) + "\n"


def cmd_compare_methods(args) -> int:
    from .compare import MethodStageRow, compare_methods

    forms, names, settings, _, _ = load_inputs(args.inputs)
    settings = _settings(args, settings)
    limits = {k: settings[k] for k in ("speed_mps", "climb_speed_mps", "layer_spacing_m") if k in settings}
    rows = compare_methods(forms, settings["safe_distance_m"], cost=settings.get("cost", "squared"), names=names,
                           **limits)
    print(method_table(rows), end="")
    fields = list(MethodStageRow.__dataclass_fields__)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(fields)
    for r in rows:
        writer.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in (getattr(r, f) for f in fields)])
    write_outputs(Path(args.out), {"method_comparison.csv": buf.getvalue(), "method_comparison.md": method_table(rows, "md")})
    return 0


_EXTRAS = {"matplotlib": "plot", "plotly": "plot", "pymap3d": "export", "lxml": "export", "tqdm": "fast"}


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except FormationError as exc:
        print(f"formation4d: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except ModuleNotFoundError as exc:  # an optional extra is not installed
        if exc.name not in _EXTRAS:
            raise
        print(f"formation4d: error: this needs {exc.name}: pip install 'formation4d[{_EXTRAS[exc.name]}]'",
              file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
