"""Scenario files (TOML): formations by shape or CSV, limits and planner settings.

The keys of ``[limits]`` and ``[planner]`` are the settings that :mod:`formation4d.settings` places in those tables,
checked as their definitions say (``docs/settings.md`` lists them all).

```toml
name = "demo"
[limits]
safe_distance_m = 5.0      # required
speed_mps = 5.0            # horizontal limit
climb_speed_mps = 2.5      # vertical limit
# layer_spacing_m = 5.0    # default: the safe distance
[planner]
method = "paper"           # see `formation4d plan --help`
cost = "distance"          # or "squared"
# firmware = "ardupilot"   # px4 | ardupilot: what the plan and its missions are made for
# start_time_utc_s = 12:30:00  # UTC time of day the show starts (ardupilot: its gates); or whole seconds
[[formations]]             # the first is the start; row k = UAV k
name = "one-line"
shape = "line"             # line | circle | triangle | grid | sphere
n = 10
spacing_m = 7.0            # line, grid; circle and sphere take radius_m, triangle side_m
center_m = [0.0, 0.0]
altitude_m = 20.0
heading_deg = 0.0
[[formations]]
name = "mine"
csv = "mine.csv"           # relative to the scenario file; header x,y,z
```
"""

from __future__ import annotations

import datetime
import inspect
import math
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import FormationError, InputError
from .formations import SHAPES, from_csv
from .settings import MAX_HOLD_S, setting_fields, time_of_day_s

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "demo_scenario",
    "demo_scenario_text",
    "LIMIT_BOUNDS",
    "parse_spares",
    "formation_holds",
]

_SETTINGS = setting_fields()
_KEYS = {
    table: tuple(name for name, (_g, f) in _SETTINGS.items() if f.metadata["toml"] == table)
    for table in ("limits", "planner")
}
"""The keys of ``[limits]`` and ``[planner]``: every setting whose definition names that table."""

LIMIT_BOUNDS = {name: _SETTINGS[name][1].metadata["bounds"] for name in _KEYS["limits"]}
"""Documented bounds of the limits (TOML ``[limits]`` and the CLI flags), inclusive; ``inf`` stays allowed where
it means "no limit" (accelerations, jerk). Outside them times or distances would lose precision or overflow
(``--speed 1e11`` makes legs of 1e-10 s). Stated with each setting (:mod:`formation4d.settings`)."""
_TOP_KEYS = ("name", "description", "limits", "planner", "formations", "origin")


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario: named formations (each (N, 3)) plus settings (``None`` = not given)."""

    name: str
    formations: tuple
    formation_names: tuple
    settings: dict
    """Keys of [limits] and [planner] that the file sets."""
    origin: tuple | None = None
    """(lat_deg, lon_deg, alt_m) if the file sets ``origin``."""


def _shape_formation(spec: dict, where: str) -> np.ndarray:
    shape = spec.get("shape")
    if not isinstance(shape, str) or shape not in SHAPES:
        raise InputError(f'{where}: unknown shape {shape!r}, expected one of {", ".join(SHAPES)} or a csv = "file"')
    fn = SHAPES[shape]
    params = inspect.signature(fn).parameters
    kwargs = {}
    for key, value in spec.items():
        if key in ("shape", "name"):
            continue
        if key not in params:
            allowed = ", ".join(p for p in params)
            raise InputError(f"{where}: shape {shape} takes no parameter {key!r} (it takes {allowed})")
        kwargs[key] = value
    missing = [p.name for p in params.values() if p.default is inspect.Parameter.empty and p.name not in kwargs]
    if missing:
        raise InputError(f"{where}: shape {shape} needs {', '.join(missing)}")
    try:
        return fn(**kwargs)
    except FormationError as exc:
        raise InputError(f"{where}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: bad parameters for shape {shape} ({exc})") from None


def parse_scenario(text: str, source: str = "scenario", base_dir: Path | None = None) -> Scenario:
    """Parse scenario TOML text; ``source`` names it in messages, ``base_dir`` resolves CSV paths."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{source}: not valid TOML ({exc})") from None
    unknown = [k for k in data if k not in _TOP_KEYS]
    if unknown:
        raise InputError(f"{source}: unknown key {unknown[0]!r} (expected {', '.join(_TOP_KEYS)})")
    settings = {}
    for table, keys in _KEYS.items():
        part = data.get(table, {})
        if not isinstance(part, dict):
            raise InputError(f"{source}: [{table}] must be a table")
        for k, v in part.items():
            if k not in keys:
                raise InputError(f"{source}: [{table}] has unknown key {k!r} (expected {', '.join(keys)})")
            settings[k] = _setting_value(k, v, f"{source}: [{table}] {k}", base_dir)
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise InputError(f"{source}: {key} must be a string, got {data[key]!r}")
    specs = data.get("formations")
    if not isinstance(specs, list) or len(specs) < 2:
        raise InputError(f"{source}: expected at least two [[formations]] (a start and a target)")
    forms, names, holds = [], [], []
    for k, spec in enumerate(specs):
        if not isinstance(spec, dict):
            raise InputError(
                f"{source}: formations[{k}] must be a table ([[formations]] with shape = ... or "
                f"csv = ...), got {spec!r}"
            )
        spec = dict(spec)
        hold = spec.pop("hold_s", None)
        if hold is not None and not (
            isinstance(hold, (int, float))
            and not isinstance(hold, bool)
            and math.isfinite(hold)
            and 0 <= hold <= MAX_HOLD_S
        ):
            raise InputError(f"{source}: formations[{k}] hold_s must be seconds from 0 to {MAX_HOLD_S:g}, got {hold!r}")
        holds.append(None if hold is None else float(hold))
        if not isinstance(spec.get("name", ""), str):
            raise InputError(f"{source}: formations[{k}] name must be a string, got {spec['name']!r}")
        name = str(spec.get("name", f"formation {k}"))
        where = f"{source}: formations[{k}] ({name})"
        if "csv" in spec:
            extra = [key for key in spec if key not in ("csv", "name")]
            if extra:
                raise InputError(f"{where}: a csv formation takes no {extra[0]!r}")
            if not isinstance(spec["csv"], str) or not spec["csv"]:
                raise InputError(f"{where}: csv must be a file name (a string), got {spec['csv']!r}")
            path = Path(spec["csv"])
            if not path.is_absolute() and base_dir is not None:
                path = base_dir / path
            forms.append(from_csv(path))
        else:
            forms.append(_shape_formation(spec, where))
        names.append(name)
    origin = data.get("origin")
    if origin is not None:
        if not (
            isinstance(origin, list)
            and len(origin) in (2, 3)
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in origin)
            and -90 <= origin[0] <= 90
            and -180 <= origin[1] <= 180
        ):
            raise InputError(
                f"{source}: origin must be [lat_deg, lon_deg] or [lat_deg, lon_deg, alt_m], got {origin!r}"
            )
        origin = tuple(float(v) for v in origin) + ((0.0,) if len(origin) == 2 else ())
    if any(h is not None for h in holds):
        settings["formation_holds"] = holds
    return Scenario(str(data.get("name", Path(source).stem)), tuple(forms), tuple(names), settings, origin)


def _setting_value(name: str, v, where: str, base_dir):
    """A scenario file's value of the setting ``name``, checked as its definition says (a number within its
    documented bounds, ``inf`` where allowed; a name; spares)."""
    meta = _SETTINGS[name][1].metadata
    is_num = isinstance(v, (int, float)) and not isinstance(v, bool)
    if meta["kind"] in ("choice", "spares"):
        if not isinstance(v, str):
            raise InputError(f"{where} must be a string, got {v!r}")
        return parse_spares(v, base_dir, where) if meta["kind"] == "spares" else v
    if meta["kind"] == "time_of_day":
        return _time_of_day(v, where)
    lo, hi = meta["bounds"] or (-math.inf, math.inf)
    if meta["toml"] == "planner":  # hold_s, ground_z_m: finite numbers (the hold in seconds within its bounds)
        if not (is_num and math.isfinite(v) and lo <= v <= hi):
            raise InputError(
                f"{where} must be a number"
                + (f" of seconds from {lo:g} to {hi:g}" if meta["bounds"] else "")
                + f", got {v!r}"
            )
        return float(v)
    inf_ok = meta["inf_ok"]
    if not (is_num and (math.isfinite(v) or (inf_ok and v > 0))):
        raise InputError(f"{where} must be a number{' (or inf)' if inf_ok else ''}, got {v!r}")
    if math.isfinite(v) and not lo <= v <= hi:
        raise InputError(f"{where} must be from {lo:g} to {hi:g} (the documented bound), got {v!r}")
    return float(v)


def _time_of_day(v, where: str) -> float:
    """A UTC time of day: a TOML time (``12:30:00``, whole seconds, no offset), the text ``"12:30:00"`` or whole
    seconds after midnight (0 to 86399) -> seconds after midnight."""
    if isinstance(v, datetime.time) and v.microsecond == 0 and v.tzinfo is None:
        return float(v.hour * 3600 + v.minute * 60 + v.second)
    if isinstance(v, str):
        try:
            return time_of_day_s(v)
        except ValueError:
            pass
    elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0 <= v < 86400:
        if v == int(v):
            return float(v)
    raise InputError(
        f"{where} must be a UTC time of day HH:MM:SS (whole seconds) or whole seconds after midnight (0 to 86399), "
        f"got {v!r}"
    )


def parse_spares(text, base_dir: Path | None = None, where: str = "--spares"):
    """``home``, ``land``, ``hold`` or ``park:FILE.csv`` (parking positions, header x,y,z) -> what
    :func:`formation4d.plan` takes as ``spares``."""
    if text in ("home", "land", "hold"):
        return text
    if isinstance(text, str) and text.startswith("park:") and len(text) > 5:
        path = Path(text[5:])
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        return ("park", from_csv(path))
    raise InputError(f"{where}: expected home, land, hold or park:FILE.csv, got {text!r}")


def formation_holds(settings: dict, n_formations: int) -> list:
    """One hold per formation: a formation's own ``hold_s``, else the planner's ``hold_s`` (not for the start)."""
    default = float(settings.get("hold_s", 0.0))
    own = list(settings.get("formation_holds") or [None] * n_formations)
    return [own[k] if k < len(own) and own[k] is not None else (default if k else 0.0) for k in range(n_formations)]


def load_scenario(path) -> Scenario:
    """Read a scenario TOML file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    return parse_scenario(text, str(path), path.parent)


def demo_scenario_text() -> str:
    """The embedded demo scenario file, as text (``formation4d demo`` flies it)."""
    return resources.files("formation4d").joinpath("data/demo.toml").read_text(encoding="utf-8")


def demo_scenario() -> Scenario:
    """The embedded demo: the paper's 10-UAV one-line -> circle -> triangle experiment, our coordinates."""
    return parse_scenario(demo_scenario_text(), "demo.toml")
