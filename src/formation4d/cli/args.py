"""What the commands share: argparse types, the limit / planner / output argument groups, and turning the
arguments into planner inputs (formations, names, settings)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from ..assignment import COSTS
from ..avoidance import METHODS, STRATEGIES
from ..errors import InputError
from ..formations import from_csv
from ..scenario import LIMIT_BOUNDS, load_scenario, parse_spares

__all__ = ["Parser", "positive_number", "positive_or_inf", "whole_number", "parse_origin", "add_limits", "add_planner", "add_outputs", "add_inputs", "bounded", "BOUNDS",
           "resolve_settings", "load_inputs"]


class Parser(argparse.ArgumentParser):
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


def spares_arg(text: str):
    """argparse type: ``home``, ``land``, ``hold`` or ``park:FILE.csv`` (the file read and checked here)."""
    try:
        return parse_spares(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def utc_time_of_day(text: str) -> float:
    """argparse type: ``HH:MM:SS`` (UTC) -> seconds after midnight."""
    parts = text.split(":")
    try:
        h, m, s = (int(p) for p in parts)
    except ValueError:
        h = m = s = -1
    if len(parts) != 3 or not (0 <= h <= 23 and 0 <= m <= 59 and 0 <= s <= 59):
        raise argparse.ArgumentTypeError(f"expected a UTC time of day HH:MM:SS, got {text!r}")
    return float(h * 3600 + m * 60 + s)


def add_start_time(p):
    p.add_argument("--start-time", type=utc_time_of_day, metavar="HH:MM:SS",
                   help="UTC time of day the show starts (ArduPilot missions wait for it and resynchronise at every "
                        "formation on the GPS clock; PX4 has no time-of-day wait)")


def seconds(text: str) -> float:
    """argparse type: a finite number of seconds (any sign; the command checks its range)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds, got {text!r}")
    return v


def non_negative(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v >= 0 and np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def positive_or_inf(text: str) -> float:
    """argparse type: a positive number, ``inf`` allowed (no limit)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or inf, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number or inf, got {text!r}")
    return v


BOUNDS = LIMIT_BOUNDS
"""The documented bounds of the limits (:data:`formation4d.scenario.LIMIT_BOUNDS`)."""


def bounded(key: str, inf_ok: bool = False):
    """argparse type: a number within :data:`BOUNDS` ``[key]`` (``inf`` too if ``inf_ok``)."""
    lo, hi = BOUNDS[key]

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number{' or inf' if inf_ok else ''}, got {text!r}") from None
        if inf_ok and v == float("inf"):
            return v
        if not v > 0:
            raise argparse.ArgumentTypeError(f"expected a positive number{' or inf' if inf_ok else ''}, got {text!r}")
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected a number from {lo:g} to {hi:g} (the documented bound"
                                             f"{'; or inf' if inf_ok else ''}), got {text!r}")
        return v

    return parse


def whole_number(minimum: int, what: str):
    """argparse type: a whole number >= ``minimum``; ``what`` words the message."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or v < minimum:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return v

    return parse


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


def add_limits(p, required_safe=False, checking=False):
    """The limit flags; ``checking`` (verify) words them as limits to check, with no defaults applied."""
    p.add_argument("--safe-distance", type=bounded("safe_distance_m"), required=required_safe, metavar="M",
                   help="safe distance between UAVs, metres (" + ("required" if required_safe else
                        "required for formation CSV inputs; a scenario .toml may set [limits] safe_distance_m")
                        + ")")
    dflt = (lambda v: "not checked unless given") if checking else (lambda v: f"default {v}")
    p.add_argument("--speed", type=bounded("speed_mps"), metavar="V", help=f"horizontal speed limit, m/s ({dflt(5)})")
    p.add_argument("--climb-speed", type=bounded("climb_speed_mps"), metavar="VZ",
                   help=f"vertical speed limit, m/s ({dflt(2.5)})")
    p.add_argument("--accel", type=bounded("accel_mps2", inf_ok=True), metavar="A",
                   help=f"horizontal acceleration limit, m/s^2 ({dflt(3)}); inf = the idealised constant-speed "
                        "timing (velocity jumps at corners, as in the paper)")
    p.add_argument("--climb-accel", type=bounded("climb_accel_mps2", inf_ok=True), metavar="AZ",
                   help=f"vertical acceleration limit, m/s^2 ({dflt(2)})")
    p.add_argument("--vertical-safe-distance", type=bounded("vertical_safe_distance_m"), metavar="DZ",
                   help="the safety zone's vertical half-height, metres (downwash: multicopters keep about 3 x the "
                        "safe distance); two UAVs are separated when (dxy/d)^2 + (dz/DZ)^2 >= 1 (default: the safe "
                        "distance, a sphere)")
    p.add_argument("--jerk", type=bounded("jerk_mps3", inf_ok=True), metavar="J",
                   help="jerk limit, m/s^3, horizontal and vertical each (" + ("not checked unless given" if checking
                        else "default none: trapezoidal speed profiles; with it, S-curves") + ")")


def add_planner(p):
    add_limits(p)
    p.add_argument("--method", choices=sorted(METHODS),
                   help="avoidance method: layers (exact 4D, fewest layers), paper (Zhang et al. 2022), straight "
                        "(no avoidance); default: the scenario's, else layers")
    p.add_argument("--strategy", choices=tuple(STRATEGIES),
                   help="for --method layers: altitude layers (default; falls back to the others where no layering "
                        "exists), offsets (shifts along 26 directions), stagger (departure delays) or auto (per stage, "
                        "the shorter of altitude and stagger)")
    p.add_argument("--cost", choices=COSTS, help="assignment cost (default: the scenario's, else squared)")
    p.add_argument("--layer-spacing", type=bounded("layer_spacing_m"), metavar="M", help="height between altitude layers (default: the safe distance)")
    p.add_argument("--hold", type=non_negative, metavar="S", dest="hold_s",
                   help="hold every formation S seconds once formed, before the next transition (default 0; "
                        "hold_s per formation in a scenario file)")
    p.add_argument("--spares", type=spares_arg, metavar="home|land|hold|park:FILE.csv",
                   help="where UAVs go while a formation has fewer slots than the fleet: home (default: back to the "
                        "spot each took off from), land (descend to --ground-z below where they are), hold (stay "
                        "put) or park:FILE.csv (parking positions x,y,z)")
    p.add_argument("--ground-z", type=float, metavar="Z", dest="ground_z_m",
                   help="ground height spares land at, metres (default 0)")
    p.add_argument("--profile", choices=("shared", "mission"),
                   help="time-law profile: shared (default; one speed profile per phase for every UAV, keeps the "
                        "verified relative paths) or mission (each UAV flies its leg at the full limits and waits at "
                        "its end, as a waypoint mission does; falls back to shared where it does not verify)")
    p.add_argument("--position-error-m", type=non_negative, metavar="E",
                   help="plan the UAVs at least safe distance + 2E apart and state it (GPS about 1 m, RTK 0.02-0.05 m, "
                        "motion capture 0.001-0.01 m; default 0)")
    p.add_argument("--start-jitter-s", type=non_negative, metavar="J",
                   help="keep the safe distance when the UAVs' clocks are up to J s apart (missions started by radio: "
                        "about 0.5; default 0); phases are slowed down until the verifier's bound holds")


def add_inputs(p):
    """The positional inputs of the planning commands."""
    p.add_argument("inputs", nargs="+", metavar="F.csv|SCENARIO.toml",
                   help="either two or more formation CSVs (header x,y,z, metres, local east-north-up; the first is "
                        "the start, its row k is UAV k; each further file is the next formation; needs "
                        "--safe-distance) or one scenario .toml (formations by shape or CSV, limits, planner)")


def add_outputs(p, figures_default: bool, out_default: str | None = None):
    p.add_argument("--out", required=out_default is None, default=out_default, metavar="DIR",
                   help="output folder" + (f" (default {out_default})" if out_default else "")
                        + "; formation4d replaces only what it wrote there before (its manifest)")
    p.add_argument("--keep-unsafe", action="store_true",
                   help="if the plan fails verification, still write it as DIR/trajectories.unsafe.csv for inspection")
    if figures_default:
        p.add_argument("--no-figures", dest="figures", action="store_false", help="skip figures and view.html")
    else:
        p.add_argument("--figures", action="store_true", help="also write DIR/figures/*.png and DIR/view.html")
    p.add_argument("--export", metavar="FORMATS",
                   help="also export (plan,wpl,kml,skybrush,csv,crazyswarm or all) into DIR/export")
    p.add_argument("--origin", type=parse_origin, metavar="LAT,LON[,ALT]", help="geodetic origin of the local frame for --export")
    p.add_argument("--firmware", choices=("px4", "ardupilot"), default="px4", help="autopilot for .plan/.waypoints (default px4)")
    add_start_time(p)


def resolve_settings(args, scenario_settings: dict) -> dict:
    """CLI flags override the scenario file, which overrides the defaults."""
    s = dict(scenario_settings)
    for key, attr in (("safe_distance_m", "safe_distance"), ("speed_mps", "speed"), ("climb_speed_mps", "climb_speed"),
                      ("accel_mps2", "accel"), ("climb_accel_mps2", "climb_accel"), ("jerk_mps3", "jerk"),
                      ("vertical_safe_distance_m", "vertical_safe_distance"),
                      ("layer_spacing_m", "layer_spacing"), ("method", "method"), ("cost", "cost"),
                      ("strategy", "strategy"), ("profile", "profile"), ("position_error_m", "position_error_m"),
                      ("hold_s", "hold_s"), ("spares", "spares"), ("ground_z_m", "ground_z_m"),
                      ("start_jitter_s", "start_jitter_s")):
        v = getattr(args, attr, None)
        if v is not None:
            s[key] = v
    # an infinite acceleration limit alone means the idealised timing: the other one follows
    inf = float("inf")
    for one, other in (("accel_mps2", "climb_accel_mps2"), ("climb_accel_mps2", "accel_mps2")):
        if s.get(one) == inf and other not in s:
            s[other] = inf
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
