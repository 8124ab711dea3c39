"""What a plan is asked, defined once: the limits, the margins, the show options and the planner's choices.

Every setting is one field of a frozen dataclass -- :class:`Limits`, :class:`Margins`, :class:`Show`,
:class:`Planner` -- stating its default, its unit, its documented bounds, its help text, its CLI flag, its
scenario-file (TOML) table and how ``plan.json`` echoes it (in the style of ruckig's ``InputParameter`` and
Skybrush's ``SafetyCheckParams``: the input is an object, a new setting is a new field). Everything else reads
those definitions: the command line's flags (``formation4d.cli.args``), the scenario keys
(:mod:`formation4d.scenario`), the flat keyword overrides of :func:`formation4d.plan.plan` (:func:`resolve`, the
one function that puts ``safe_distance_m=2`` onto the right dataclass), ``plan.json``'s scenario echo
(:func:`echo`) and ``formation4d replan`` / the exports reading it back (:func:`from_echo`).

The names a choice may take (methods, strategies, costs, profiles) are their registries' keys
(``avoidance.METHODS``, ``avoidance.STRATEGIES``, ``assignment.COSTS``, ``timelaw.PROFILES``): they are checked
there, and the command line lists them from there.

SI units throughout: metres, seconds.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import MISSING, dataclass, field, fields, replace

import numpy as np

from .errors import InputError

__all__ = [
    "Limits",
    "Margins",
    "Show",
    "Planner",
    "Settings",
    "GROUPS",
    "setting_fields",
    "resolve",
    "echo",
    "from_echo",
    "flat",
    "DEFAULT_SPEED_MPS",
    "DEFAULT_CLIMB_SPEED_MPS",
    "DEFAULT_ACCEL_MPS2",
    "DEFAULT_CLIMB_ACCEL_MPS2",
    "MAX_HOLD_S",
    "time_of_day_s",
]

DEFAULT_SPEED_MPS = 5.0
DEFAULT_CLIMB_SPEED_MPS = 2.5
DEFAULT_ACCEL_MPS2 = 3.0
"""Horizontal acceleration limit: what show planners keep (Skybrush Studio warns above 4 m/s^2)."""
DEFAULT_CLIMB_ACCEL_MPS2 = 2.0
"""Vertical acceleration limit."""
MAX_HOLD_S = 86400.0
"""The longest hold (a day)."""
_FIRMWARES = ("px4", "ardupilot")
"""The autopilots a plan can be made for (the keys of :data:`formation4d.missions.facts.FIRMWARES`; written here
too so that the settings import nothing from the missions)."""


_META = dict(
    unit=None,
    help="",
    flag=None,
    metavar=None,
    toml=None,
    bounds=None,
    inf_ok=False,
    kind="number",
    echo_key=None,
    to_json=None,
    from_json=None,
)
"""What a setting's definition states, with the defaults of those statements (:func:`_setting`)."""


def _setting(default=MISSING, **meta):
    """A dataclass field that is a setting, ``meta`` stating (keys of :data:`_META`): its ``unit``; its ``help``,
    which may name ``{default}`` ("default 5") and ``{value}`` ("5"); its command-line option ``flag`` (None: API
    only) and ``metavar``; its scenario table ``toml`` (``limits`` or ``planner``; None: not in scenario files);
    its documented ``bounds`` (lo, hi), inclusive, which the CLI and the scenario files check (``inf`` allowed too
    when ``inf_ok``); its ``kind`` (``number``, ``choice``, ``spares``, ``holds``, ``time_of_day`` or ``api``).
    ``plan.json`` echoes it under ``echo_key`` (the field's name) as ``to_json(value, group)`` (the value; ``inf``
    as null) and reads it back with ``from_json(json, echo)``."""
    unknown = set(meta) - set(_META)
    if unknown or "unit" not in meta or "help" not in meta:
        raise TypeError(f"a setting states its unit and help, and only {', '.join(_META)}; got {sorted(meta)}")
    return field(default=default, metadata={**_META, **meta})


def time_of_day_s(text: str) -> float:
    """``HH:MM:SS`` (a UTC time of day, whole seconds) -> seconds after midnight; ``ValueError`` otherwise (the
    one parser of ``--start-time`` and the scenario files' ``start_time_utc_s``)."""
    parts = text.split(":") if isinstance(text, str) else ()
    try:
        h, m, s = (int(p) for p in parts)
    except ValueError:
        h = m = s = -1
    if len(parts) != 3 or not (0 <= h <= 23 and 0 <= m <= 59 and 0 <= s <= 59):
        raise ValueError(f"expected a UTC time of day HH:MM:SS, got {text!r}")
    return float(h * 3600 + m * 60 + s)


def _inf_as_null(v, _group):
    return None if isinstance(v, float) and math.isinf(v) else v


def _null_as_inf(v, _echo):
    return math.inf if v is None else float(v)


def _number_or_none(v, _echo):
    return None if v is None else float(v)


def _positive(name, value, finite=True):
    ok = (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and value > 0
        and (math.isfinite(value) if finite else not math.isnan(value))
    )
    if not ok:
        raise InputError(f"{name} must be a positive {'finite number' if finite else 'number or inf'}, got {value!r}")


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _floats(obj):
    """Every int given to a float setting made a float (``Limits(2)`` and ``Limits(2.0)`` are one setting)."""
    for f in fields(obj):
        v = getattr(obj, f.name)
        if f.metadata.get("kind") == "number" and _is_number(v):
            object.__setattr__(obj, f.name, float(v))


@dataclass(frozen=True)
class Limits:
    """Safety distance and speed limits shared by planner and verifier."""

    safe_distance_m: float = _setting(
        unit="m",
        flag="--safe-distance",
        metavar="M",
        toml="limits",
        bounds=(1e-3, 1e4),
        help="safe distance between UAVs, metres",
    )
    """No two UAVs may ever be closer than this (centre to centre)."""
    speed_mps: float = _setting(
        DEFAULT_SPEED_MPS,
        unit="m/s",
        flag="--speed",
        metavar="V",
        toml="limits",
        bounds=(1e-3, 1e3),
        help="horizontal speed limit, m/s ({default})",
    )
    """Horizontal (cruise) speed limit."""
    climb_speed_mps: float = _setting(
        DEFAULT_CLIMB_SPEED_MPS,
        unit="m/s",
        flag="--climb-speed",
        metavar="VZ",
        toml="limits",
        bounds=(1e-3, 1e3),
        help="vertical speed limit, m/s ({default})",
    )
    """Vertical speed limit, climbing and descending."""
    layer_spacing_m: float | None = _setting(
        None,
        unit="m",
        flag="--layer-spacing",
        metavar="M",
        toml="limits",
        bounds=(1e-3, 1e4),
        help="height between altitude layers (default: the safe distance)",
        to_json=lambda v, lim: lim.layer_height_m,
        from_json=lambda v, sc: _default_spacing(v, sc),
    )
    """Height between altitude layers; ``None`` means the safe distance (the paper's choice). ``plan.json``
    records the height the layers had (the vertical safe distance when it was not set)."""
    min_altitude_m: float = _setting(0.0, unit="m", help="no layer takes a UAV below this height")
    """No layer takes a UAV below this height (z of the local frame; 0 = the origin's ground level)."""
    accel_mps2: float = _setting(
        DEFAULT_ACCEL_MPS2,
        unit="m/s^2",
        flag="--accel",
        metavar="A",
        toml="limits",
        bounds=(1e-3, 1e4),
        inf_ok=True,
        help="horizontal acceleration limit, m/s^2 ({default}); inf = the idealised constant-speed timing (velocity "
        "jumps at corners, as in the paper)",
        to_json=_inf_as_null,
        from_json=_null_as_inf,
    )
    """Horizontal acceleration limit; ``inf`` = the idealised constant-speed timing (velocity jumps at corners)."""
    climb_accel_mps2: float = _setting(
        DEFAULT_CLIMB_ACCEL_MPS2,
        unit="m/s^2",
        flag="--climb-accel",
        metavar="AZ",
        toml="limits",
        bounds=(1e-3, 1e4),
        inf_ok=True,
        help="vertical acceleration limit, m/s^2 ({default})",
        to_json=_inf_as_null,
        from_json=_null_as_inf,
    )
    """Vertical acceleration limit (``inf`` together with ``accel_mps2``)."""
    jerk_mps3: float | None = _setting(
        None,
        unit="m/s^3",
        flag="--jerk",
        metavar="J",
        toml="limits",
        bounds=(1e-3, 1e6),
        inf_ok=True,
        help="jerk limit, m/s^3, horizontal and vertical each ({default}: trapezoidal speed profiles; with it, "
        "S-curves)",
        from_json=_number_or_none,
    )
    """Jerk limit (horizontal and vertical each), or ``None`` for none (trapezoidal speed profiles)."""
    vertical_safe_distance_m: float | None = _setting(
        None,
        unit="m",
        flag="--vertical-safe-distance",
        metavar="DZ",
        toml="limits",
        bounds=(1e-3, 1e4),
        help="the safety zone's vertical half-height, metres (downwash: multicopters keep about 3 x the safe "
        "distance); two UAVs are separated when (dxy/d)^2 + (dz/DZ)^2 >= 1 (default: the safe distance, a "
        "sphere)",
        from_json=_number_or_none,
    )
    """The safety zone's vertical half-height (downwash): two UAVs are separated when (dxy / d)^2 + (dz / DZ)^2
    >= 1. ``None`` = the safe distance (a sphere)."""

    def __post_init__(self):
        _floats(self)
        for name in ("safe_distance_m", "speed_mps", "climb_speed_mps"):
            _positive(name, getattr(self, name))
        for name in ("accel_mps2", "climb_accel_mps2", "jerk_mps3"):
            value = getattr(self, name)
            if value is None and name == "jerk_mps3":
                continue
            _positive(name, value, finite=False)
        v = self.vertical_safe_distance_m
        if v is not None:
            _positive("vertical_safe_distance_m", v)
        if v is not None and v == self.safe_distance_m:
            object.__setattr__(self, "vertical_safe_distance_m", None)
        if math.isinf(self.accel_mps2) != math.isinf(self.climb_accel_mps2):
            raise InputError(
                "accel_mps2 and climb_accel_mps2 must both be finite (smooth time law) or both inf "
                f"(idealised timing), got {self.accel_mps2:g} and {self.climb_accel_mps2:g}"
            )
        if self.jerk_mps3 is not None and math.isinf(self.jerk_mps3):
            object.__setattr__(self, "jerk_mps3", None)
        if self.jerk_mps3 is not None and math.isinf(self.accel_mps2):
            raise InputError("a jerk limit needs finite acceleration limits (accel_mps2 is inf)")
        if not (isinstance(self.min_altitude_m, float) and math.isfinite(self.min_altitude_m)):
            raise InputError(f"min_altitude_m must be a finite number, got {self.min_altitude_m!r}")
        if self.layer_spacing_m is not None:
            v = self.layer_spacing_m
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise InputError(f"layer_spacing_m must be a finite number, got {v!r}")
            floor = self.vertical_safe_m
            if v < floor - 1e-12:
                what = "the safe distance" if self.vertical_safe_distance_m is None else "the vertical safe distance"
                raise InputError(f"layer_spacing_m must be at least {what} ({floor:g} m), got {v:g} m")

    @property
    def smooth(self) -> bool:
        """True when the acceleration limits are finite: plans get the smooth, acceleration-limited time law."""
        return math.isfinite(self.accel_mps2)

    @property
    def vertical_scale(self) -> float:
        """d / DZ: scaling z by it makes the safety zone a sphere of radius d."""
        return 1.0 if self.vertical_safe_distance_m is None else self.safe_distance_m / self.vertical_safe_distance_m

    def scaled(self) -> Limits:
        """These limits in the scaled frame (z x d / DZ) where the zone is a sphere: vertical speed, acceleration,
        layer spacing and floor scaled alike (the same motion, measured in scaled metres). Identity for a sphere."""
        k = self.vertical_scale
        if k == 1.0:
            return self
        return replace(
            self,
            climb_speed_mps=self.climb_speed_mps * k,
            climb_accel_mps2=self.climb_accel_mps2 * k,
            layer_spacing_m=None if self.layer_spacing_m is None else self.layer_spacing_m * k,
            min_altitude_m=self.min_altitude_m * k,
            vertical_safe_distance_m=None,
        )

    @property
    def layer_height_m(self) -> float:
        """The height of one altitude layer (``layer_spacing_m``, else the vertical safe distance)."""
        return float(self.vertical_safe_m if self.layer_spacing_m is None else self.layer_spacing_m)

    @property
    def vertical_safe_m(self) -> float:
        """The zone's vertical half-height: ``vertical_safe_distance_m`` or the safe distance."""
        return float(self.safe_distance_m if self.vertical_safe_distance_m is None else self.vertical_safe_distance_m)

    @property
    def t_safe_s(self) -> float:
        """The paper's t_safe: the time to climb one layer at the vertical speed limit."""
        return self.layer_height_m / self.climb_speed_mps


def _default_spacing(v, sc):
    """``plan.json``'s layer height read back: the default (None) when it is the vertical safe distance -- which a
    position error then widens, as it did when the plan was made."""
    if v is None:
        return None
    v = float(v)
    return None if v == float(sc.get("vertical_safe_distance_m") or sc["safe_distance_m"]) else v


def _margin_json(v, margins):
    return v if margins.active else None


def _zero_if_null(v, _echo):
    return float(v or 0.0)


@dataclass(frozen=True)
class Margins:
    """The errors a plan is made to tolerate (stated in ``report.margins``)."""

    position_error_m: float = _setting(
        0.0,
        unit="m",
        flag="--position-error-m",
        metavar="E",
        toml="limits",
        bounds=(0.0, 1e3),
        help="plan the UAVs at least safe distance + 2E apart and state it (GPS about 1 m, RTK 0.02-0.05 m, motion "
        "capture 0.001-0.01 m; {default})",
        to_json=_margin_json,
        from_json=_zero_if_null,
    )
    """E: every UAV may be up to E off its planned position; the UAVs are planned at least d + 2E apart."""
    start_jitter_s: float = _setting(
        0.0,
        unit="s",
        flag="--start-jitter-s",
        metavar="J",
        toml="limits",
        bounds=(0.0, 60.0),
        help="keep the safe distance when the UAVs' clocks are up to J s apart (missions started by radio: about "
        "0.5; {default}): every UAV may start up to J s late; the margin is made by the avoidance and the "
        "departures (guard holds, per-UAV delays), slowing a phase only as the last resort",
        to_json=_margin_json,
        from_json=_zero_if_null,
    )
    """J: every UAV may start up to J s late against the plan's clock (so any two are up to J apart); the margin
    is made by the avoidance and the time law's clearance (:mod:`formation4d.timelaw.clearance`: guard holds,
    per-UAV departure delays), a slower phase only as the last resort."""

    def __post_init__(self):
        _floats(self)
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
                raise InputError(f"{f.name} must be a finite number >= 0, got {v!r}")

    @property
    def active(self) -> bool:
        """Whether any margin is asked for."""
        return self.position_error_m > 0 or self.start_jitter_s > 0

    def as_tuple(self) -> tuple | None:
        """``(position_error_m, start_jitter_s)``, or None when neither is asked for."""
        return (self.position_error_m, self.start_jitter_s) if self.active else None


def _spares_json(v, _show):
    return v if isinstance(v, str) else {"park": [list(p) for p in v[1]]}


def _spares_read(v, _echo):
    if v is None:
        return "home"
    return ("park", v["park"]) if isinstance(v, dict) else v


@dataclass(frozen=True)
class Show:
    """How the show runs around its formations: holds, spares, the ground, drones lost."""

    hold_s: float | tuple = _setting(
        0.0,
        unit="s",
        flag="--hold",
        metavar="S",
        toml="planner",
        bounds=(0.0, MAX_HOLD_S),
        kind="holds",
        echo_key="holds_s",
        help="hold every formation S seconds once formed, before the next transition "
        "({default}; hold_s per formation in a scenario file)",
        to_json=lambda v, _s: list(v) if isinstance(v, tuple) else v,
        from_json=lambda v, _sc: tuple(float(h) for h in v) if isinstance(v, list) else float(v or 0.0),
    )
    """How long every formation after the start is held once formed (a number), or one number per formation
    (the first: a wait at the start before the first transition). ``plan.json`` records one per formation."""
    spares: str | tuple = _setting(
        "home",
        unit=None,
        flag="--spares",
        metavar="home|land|hold|park:FILE.csv",
        toml="planner",
        kind="spares",
        help="where UAVs go while a formation has fewer slots than the fleet ({default}): home (back to the spot "
        "each took off from), land (descend to --ground-z below where they are), hold (stay put) or "
        "park:FILE.csv (parking positions x,y,z)",
        to_json=_spares_json,
        from_json=_spares_read,
    )
    """Where spares go: ``home`` (back to the spot each took off from), ``land`` (descend to ``ground_z_m``),
    ``hold`` (stay where they are) or ``("park", P)`` with parking positions P (K, 3)."""
    ground_z_m: float = _setting(
        0.0,
        unit="m",
        flag="--ground-z",
        metavar="Z",
        toml="planner",
        help="ground height spares land at, metres ({default})",
        from_json=_zero_if_null,
    )
    """The ground height spares and lost UAVs land at."""
    lost_uavs: tuple = _setting(
        (),
        unit=None,
        kind="api",
        help="UAVs lost (0-based; plan.json: 1-based)",
        to_json=lambda v, _s: [u + 1 for u in v],
        from_json=lambda v, _sc: tuple(int(u) - 1 for u in v or ()),
    )
    """UAVs (0-based) lost at formation ``lost_after_formation``: from there they land below their slot."""
    lost_after_formation: int | None = _setting(
        None, unit=None, kind="api", help="the formation the lost UAVs are lost at"
    )
    """The formation at which ``lost_uavs`` are lost."""
    firmware: str | None = _setting(
        None,
        unit=None,
        flag="--firmware",
        toml="planner",
        kind="choice",
        help="autopilot the plan is made for and its missions are exported for: px4 or ardupilot (default: none "
        "named; a mission export then writes px4)",
    )
    """The autopilot the plan is made for (``px4``, ``ardupilot``; :data:`formation4d.missions.facts.FIRMWARES`),
    or None when none is named. With ``start_time_utc_s`` it puts ArduPilot's UTC gates into the plan."""
    start_time_utc_s: float | None = _setting(
        None,
        unit="s",
        flag="--start-time",
        metavar="HH:MM:SS",
        toml="planner",
        kind="time_of_day",
        bounds=(0.0, 86399.0),
        help="UTC time of day the show starts (--firmware ardupilot: the missions wait for it and for every "
        "formation's departure on the GPS clock, and the plan holds each formation until its whole-second gate; "
        "default: none, no gates)",
        from_json=_number_or_none,
    )
    """Seconds after midnight UTC (whole seconds) at the plan's t = 0, or None. Only with ``firmware``
    ``ardupilot``: every formation's departure becomes a UTC gate, which the plan holds as a hover at the
    formation (:attr:`gated`; :func:`formation4d.plan.plan`). A scenario file gives it as
    ``start_time_utc_s = 12:30:00`` (a TOML time), ``"12:30:00"`` or whole seconds (:func:`time_of_day_s`)."""

    def __post_init__(self):
        h = self.hold_s
        if isinstance(h, (int, float)) and not isinstance(h, bool):
            object.__setattr__(self, "hold_s", float(h))
        else:
            try:
                object.__setattr__(self, "hold_s", tuple(float(x) for x in h))
            except (TypeError, ValueError):
                raise InputError(
                    f"hold_s: expected seconds or one number of seconds per formation, got {h!r}"
                ) from None
        s = self.spares
        if isinstance(s, str) and s in ("home", "land", "hold"):
            pass
        elif isinstance(s, (tuple, list)) and len(s) == 2 and isinstance(s[0], str) and s[0] == "park":
            parking = np.asarray(s[1], dtype=float)
            if parking.ndim != 2 or parking.shape[1] != 3 or not len(parking) or not np.isfinite(parking).all():
                raise InputError(f"spares: parking positions must be (K, 3) finite numbers, got shape {parking.shape}")
            object.__setattr__(self, "spares", ("park", tuple(tuple(float(v) for v in p) for p in parking)))
        else:
            raise InputError(f"spares: expected home, land, hold or park:FILE.csv, got {s!r}")
        g = self.ground_z_m
        if not (isinstance(g, (int, float)) and not isinstance(g, bool) and math.isfinite(g)):
            raise InputError(f"ground_z_m must be a finite number, got {g!r}")
        object.__setattr__(self, "ground_z_m", float(g))
        object.__setattr__(self, "lost_uavs", tuple(sorted({int(u) for u in self.lost_uavs})))
        if self.lost_after_formation is not None:
            object.__setattr__(self, "lost_after_formation", int(self.lost_after_formation))
        if self.firmware is not None and self.firmware not in _FIRMWARES:
            raise InputError(f"firmware: expected one of {', '.join(_FIRMWARES)}, got {self.firmware!r}")
        st = self.start_time_utc_s
        if st is not None:
            if not (_is_number(st) and math.isfinite(st) and 0 <= st < 86400 and float(st) == int(st)):
                raise InputError(f"start_time_utc_s: expected whole seconds after midnight (0 to 86399), got {st!r}")
            object.__setattr__(self, "start_time_utc_s", float(st))
            if self.firmware != "ardupilot":
                raise InputError(
                    "--start-time needs --firmware ardupilot: PX4 has no mission item that waits until a time "
                    "of day (its NAV_DELAY takes relative seconds only)"
                )

    @property
    def gated(self) -> bool:
        """Whether the departures are ArduPilot UTC gates (``firmware`` ardupilot with a start time)."""
        return self.firmware == "ardupilot" and self.start_time_utc_s is not None

    @property
    def policy(self) -> str:
        """``home``, ``land``, ``hold`` or ``park``."""
        return self.spares if isinstance(self.spares, str) else "park"

    def holds(self, n_formations: int) -> tuple:
        """One hold per formation (the start's first: a wait before the first transition), checked."""
        if isinstance(self.hold_s, float):
            holds = (0.0,) + (self.hold_s,) * (n_formations - 1)
        else:
            holds = self.hold_s
            if len(holds) != n_formations:
                raise InputError(f"hold_s: expected one hold per formation ({n_formations}), got {len(holds)}")
        for k, h in enumerate(holds):
            if not (math.isfinite(h) and 0 <= h <= MAX_HOLD_S):
                raise InputError(f"hold_s: formation {k}: expected seconds from 0 to {MAX_HOLD_S:g}, got {h!r}")
        return holds


@dataclass(frozen=True)
class Planner:
    """Which method plans the avoidance, with which strategy, assignment cost and time-law profile."""

    method: str = _setting(
        "layers",
        unit=None,
        flag="--method",
        toml="planner",
        kind="choice",
        help="avoidance method: layers (exact 4D, fewest layers), paper (Zhang et al. 2022), straight (no avoidance);"
        " default: the scenario's, else {value}",
    )
    """``layers`` (exact 4D avoidance), ``paper`` (Zhang et al. 2022) or ``straight`` (no avoidance)."""
    strategy: str | None = _setting(
        None,
        unit=None,
        flag="--strategy",
        toml="planner",
        kind="choice",
        help="for --method layers: altitude layers (default; falls back to the others where no layering exists), "
        "offsets (shifts along 26 directions), stagger (departure delays) or auto (per stage, the shorter of "
        "altitude and stagger)",
    )
    """For ``layers``: ``altitude`` (None: the default), ``offsets``, ``stagger`` or ``auto``."""
    cost: str = _setting(
        "squared",
        unit=None,
        flag="--cost",
        toml="planner",
        kind="choice",
        help="assignment cost (default: the scenario's, else {value})",
    )
    """The assignment's cost: ``squared`` (sum of squared distances) or ``distance``."""
    profile: str = _setting(
        "shared",
        unit=None,
        flag="--profile",
        toml="planner",
        kind="choice",
        help="time-law profile ({default}): shared (one speed profile per phase for every UAV, keeps the verified "
        "relative paths) or mission (each UAV flies its leg at the full limits and waits at its end, as a "
        "waypoint mission does; falls back to shared where it does not verify)",
    )
    """``shared`` (one profile per phase for every UAV) or ``mission`` (each UAV at its own limits, then waits).
    A plan's settings say the profile it flies (``shared`` where ``mission`` did not verify)."""

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, str) or (v is None and f.name == "strategy")):
                raise InputError(f"{f.name} must be a name (a string), got {v!r}")


GROUPS = (("limits", Limits), ("margins", Margins), ("show", Show), ("planner", Planner))
"""The setting groups, in order: (attribute of :class:`Settings`, class)."""


@dataclass(frozen=True)
class Settings:
    """Everything a plan is asked, one group each (what :attr:`formation4d.plan.Plan.settings` holds)."""

    limits: Limits
    margins: Margins = Margins()
    show: Show = Show()
    planner: Planner = Planner()


def setting_fields() -> dict:
    """{setting name: (group attribute, dataclass field)} for every setting, in group order."""
    return {f.name: (attr, f) for attr, cls in GROUPS for f in fields(cls)}


_FIELDS = setting_fields()


def resolve(limits=None, margins=None, show=None, planner=None, **overrides) -> Settings:
    """The settings from the groups given (each None for its defaults; ``limits`` may also be the safe distance,
    a number) and flat overrides such as ``safe_distance_m=2`` or ``spares="land"``, each put onto its group
    (overrides win over a group given). An unknown name is a ``TypeError``, as for any keyword argument."""
    parts = {}
    for attr, cls in GROUPS:
        given = {"limits": limits, "margins": margins, "show": show, "planner": planner}[attr]
        if given is not None and not isinstance(given, cls) and not (attr == "limits" and _is_number(given)):
            raise TypeError(f"{attr}: expected a {cls.__name__}, got {type(given).__name__}")
        parts[attr] = given
    by_group = {attr: {} for attr, _ in GROUPS}
    for name, value in overrides.items():
        if name not in _FIELDS:
            raise TypeError(f"unexpected keyword argument {name!r} (settings: {', '.join(_FIELDS)})")
        by_group[_FIELDS[name][0]][name] = value
    if _is_number(parts["limits"]):
        by_group["limits"] = {"safe_distance_m": parts["limits"], **by_group["limits"]}
        parts["limits"] = None
    if parts["limits"] is None and "safe_distance_m" not in by_group["limits"]:
        raise TypeError("no safe distance: give limits=Limits(safe_distance_m) or safe_distance_m=...")
    out = {}
    for attr, cls in GROUPS:
        base, kw = parts[attr], by_group[attr]
        out[attr] = cls(**kw) if base is None else (replace(base, **kw) if kw else base)
    return Settings(**out)


def flat(settings: Settings) -> dict:
    """Every setting by name: the flat keyword arguments that :func:`resolve` turns back into ``settings``."""
    return {name: getattr(getattr(settings, attr), name) for name, (attr, _) in _FIELDS.items()}


def echo(settings: Settings) -> dict:
    """``plan.json``'s record of ``settings`` (JSON values; see each field's ``echo_key`` and ``to_json``)."""
    out = {}
    for name, (attr, f) in _FIELDS.items():
        group = getattr(settings, attr)
        conv = f.metadata["to_json"]
        v = getattr(group, name)
        out[f.metadata["echo_key"] or name] = conv(v, group) if conv else _inf_as_null(v, group)
    return out


def from_echo(scenario: dict) -> Settings:
    """The settings ``plan.json``'s scenario echo records (:func:`echo` read back); a key it lacks takes its
    default, except the safe distance. Raises ``KeyError``, ``TypeError``, ``ValueError`` or ``InputError``
    where the echo does not say how the plan was made."""
    kw = {}
    for name, (_attr, f) in _FIELDS.items():
        key = f.metadata["echo_key"] or name
        if key not in scenario:
            if f.default is MISSING:
                raise KeyError(key)
            continue
        conv = f.metadata["from_json"]
        kw[name] = conv(scenario[key], scenario) if conv else scenario[key]
    return resolve(**kw)
