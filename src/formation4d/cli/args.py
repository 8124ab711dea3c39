"""What the commands share: argparse types, the limit / planner / output argument groups, and turning the
arguments into planner inputs (formations, names, settings)."""

from __future__ import annotations

import argparse
import math
from dataclasses import MISSING
from pathlib import Path

import numpy as np

from ..assignment import COSTS
from ..avoidance import METHODS, STRATEGIES
from ..errors import InputError
from ..formations import from_csv
from ..missions.facts import FIRMWARES
from ..scenario import load_scenario, parse_spares
from ..settings import setting_fields, time_of_day_s
from ..timelaw import PROFILES

__all__ = [
    "Parser",
    "positive_number",
    "whole_number",
    "parse_origin",
    "add_limits",
    "add_planner",
    "add_outputs",
    "add_products",
    "add_inputs",
    "add_setting",
    "bounded",
    "finite_number",
    "CHOICES",
    "LIMIT_FLAGS",
    "resolve_settings",
    "load_inputs",
]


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
    """argparse type: ``HH:MM:SS`` (UTC) -> seconds after midnight (:func:`formation4d.settings.time_of_day_s`)."""
    try:
        return time_of_day_s(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_start_time(p):
    p.add_argument(
        "--start-time",
        type=utc_time_of_day,
        metavar="HH:MM:SS",
        help="UTC time of day the show starts (ArduPilot missions wait for it and resynchronise at every "
        "formation on the GPS clock; PX4 has no time-of-day wait)",
    )


def _finite(what: str):
    """argparse type: a finite number (any sign); ``what`` words the messages ("seconds", "a number")."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(v):
            finite = "a finite number" + ("" if what.startswith("a ") else f" of {what}")
            raise argparse.ArgumentTypeError(f"expected {finite}, got {text!r}")
        return v

    return parse


seconds = _finite("seconds")
"""argparse type: a finite number of seconds (any sign; the command checks its range)."""
finite_number = _finite("a number")
"""argparse type: a finite number (any sign)."""


def non_negative(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v >= 0 and np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def bounded(name: str, inf_ok: bool = False):
    """argparse type: a number within the documented bounds of the setting ``name`` (its field in
    :mod:`formation4d.settings`; ``inf`` too if ``inf_ok``). A lower bound of 0 admits 0."""
    lo, hi = setting_fields()[name][1].metadata["bounds"]

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number{' or inf' if inf_ok else ''}, got {text!r}") from None
        if inf_ok and v == float("inf"):
            return v
        if lo == 0 and not v >= 0:
            raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
        if lo > 0 and not v > 0:
            raise argparse.ArgumentTypeError(f"expected a positive number{' or inf' if inf_ok else ''}, got {text!r}")
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(
                f"expected a number from {lo:g} to {hi:g} (the documented bound"
                f"{'; or inf' if inf_ok else ''}), got {text!r}"
            )
        return v

    return parse


CHOICES = {
    "method": sorted(METHODS),
    "strategy": tuple(STRATEGIES),
    "cost": COSTS,
    "profile": PROFILES,
    "firmware": FIRMWARES,
}
"""The names a planner choice may take: its registry's keys (the settings define the choice, the registries the
names)."""

LIMIT_FLAGS = (
    "safe_distance_m",
    "speed_mps",
    "climb_speed_mps",
    "accel_mps2",
    "climb_accel_mps2",
    "vertical_safe_distance_m",
    "jerk_mps3",
)
"""The settings ``verify`` checks (and ``compare-methods`` takes): the limits a motion is held to."""


def _default_text(value) -> str:
    return "none" if value is None else f"{value:g}" if isinstance(value, float) else str(value)


def add_setting(p, name: str, checking: bool = False, required: bool = False, help: str | None = None):
    """The option of the setting ``name``, from its definition (:mod:`formation4d.settings`): its flag, type
    (bounds, choices), metavar and help (the default named from the field). No argparse default: a flag not given
    is None, so a scenario file's value or the setting's default applies (:func:`resolve_settings`).
    ``checking`` (verify) words the default as "not checked unless given"."""
    f = setting_fields()[name][1]
    meta = f.metadata
    kind = meta["kind"]
    kw = {"dest": name, "required": required}
    if kind == "choice":
        kw["choices"] = CHOICES[name]
    elif kind == "spares":
        kw["type"] = spares_arg
    elif kind == "time_of_day":
        kw["type"] = utc_time_of_day
    elif meta["bounds"] is not None:
        kw["type"] = bounded(name, inf_ok=meta["inf_ok"])
    else:
        kw["type"] = finite_number
    if meta["metavar"]:
        kw["metavar"] = meta["metavar"]
    value = None if f.default is MISSING else f.default
    text = help or meta["help"]
    kw["help"] = text.format(
        default="not checked unless given" if checking else f"default {_default_text(value)}",
        value=_default_text(value),
    )
    p.add_argument(meta["flag"], **kw)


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
        raise argparse.ArgumentTypeError(
            f"latitude must be within [-90, 90] and longitude within [-180, 180], got {text!r}"
        )
    return (vals[0], vals[1], vals[2] if len(vals) == 3 else 0.0)


def add_limits(p, required_safe=False, checking=False):
    """The limit flags (:data:`LIMIT_FLAGS`); ``checking`` (verify) words them as limits to check, with no
    defaults applied."""
    for name in LIMIT_FLAGS:
        if name == "safe_distance_m":
            add_setting(
                p,
                name,
                required=required_safe,
                help="safe distance between UAVs, metres ("
                + (
                    "required"
                    if required_safe
                    else "required for formation CSV inputs; a scenario .toml may set [limits] safe_distance_m"
                )
                + ")",
            )
        else:
            add_setting(p, name, checking=checking)


def add_planner(p):
    """Every setting that has a flag: the limits, then the planner's and the show's."""
    add_limits(p)
    for name, (_group, f) in setting_fields().items():
        if f.metadata["flag"] and name not in LIMIT_FLAGS:
            add_setting(p, name)


def add_inputs(p):
    """The positional inputs of the planning commands."""
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="F.csv|SCENARIO.toml",
        help="either two or more formation CSVs (header x,y,z, metres, local east-north-up; the first is "
        "the start, its row k is UAV k; each further file is the next formation; needs "
        "--safe-distance) or one scenario .toml (formations by shape or CSV, limits, planner)",
    )


def add_outputs(p, figures_default: bool, out_default: str | None = None):
    """The output folder of a planning command (``--out``, ``--keep-unsafe``) and what it writes besides the plan
    (:func:`add_products`)."""
    p.add_argument(
        "--out",
        required=out_default is None,
        default=out_default,
        metavar="DIR",
        help="output folder"
        + (f" (default {out_default})" if out_default else "")
        + "; formation4d replaces only what it wrote there before (its manifest)",
    )
    p.add_argument(
        "--keep-unsafe",
        action="store_true",
        help="if the plan fails verification, still write it as DIR/trajectories.unsafe.csv for inspection",
    )
    add_products(p, figures_default)


def add_products(p, figures_default: bool = False):
    """What a command that writes a plan folder (``plan``, ``demo``, ``replan``) can write into it besides the
    plan: figures (``--figures``, or ``--no-figures`` where they are the default) and exports (``--export``,
    ``--origin``; the firmware and start time are settings); :func:`formation4d.cli.plan.output_writers` turns them into
    writers of the new generation."""
    from ..export import EXTRA_FORMATS, FORMATS

    if figures_default:
        p.add_argument("--no-figures", dest="figures", action="store_false", help="skip figures and view.html")
    else:
        p.add_argument("--figures", action="store_true", help="also write DIR/figures/*.png and DIR/view.html")
    p.add_argument(
        "--export",
        metavar="FORMATS",
        help=f"also export ({','.join(FORMATS + EXTRA_FORMATS)} or all) into DIR/export",
    )
    p.add_argument(
        "--origin", type=parse_origin, metavar="LAT,LON[,ALT]", help="geodetic origin of the local frame for --export"
    )


def resolve_settings(args, scenario_settings: dict) -> dict:
    """The settings given, by name: CLI flags override the scenario file (whose own keys, such as
    ``formation_holds``, pass through); what neither gives is left to the settings' defaults."""
    s = dict(scenario_settings)
    for name in setting_fields():
        v = getattr(args, name, None)
        if v is not None:
            s[name] = v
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
