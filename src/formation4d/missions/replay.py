"""Missions read back and flown through the firmware model: the exporter's flown-mission check and the Monte-Carlo
replay behind ``formation4d simulate`` (the file reading is the edge's, :mod:`formation4d.simulate`).

Missions with UTC gates (ArduPilot ``--start-time``) are started before the start time, up to J s apart and the
last 1 s early; every gate reached after its time is counted (ArduPilot would wait for it until the next day).

Per run every UAV starts its mission at its own offset, uniform in [0, ``start_jitter_s``] (missions started by
radio), and, with ``position_error_m`` E > 0, flies with a slowly varying position error of at most E: e(t) = E
sum_k c_k sin(2 pi t / P_k + phi_k) u_k with three random unit directions u_k, weights c_k summing to 1 and
periods P_k between 20 and 120 s.

Separation: without position error the replayed motion is piecewise polynomial and its minimum is exact
(:func:`formation4d.verify.min_separation_trajectory`); with it, the minimum over instants every
``SAMPLE_STEP_S``. Lateness at formation k: when the last UAV reaches its slot, minus the instant the missions
plan it (the plan's instant, moved by any whole-second rounding of earlier ArduPilot gates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError, UnsafePlanError
from ..verify import min_separation_trajectory
from ..verify.zone import vertical_scale
from .encoder import Timing, formation_gates, gate_margin_s, legs_per_formation, mission_legs
from .facts import MAV, FirmwareParams, firmware_params
from .family import certify_family, family_flights, witness
from .model import MissionLeg, flown_trajectory, fly

__all__ = [
    "params_from_values",
    "read_legs",
    "fly_nominal",
    "gate_margins",
    "gate_slack",
    "check_flown",
    "MonteCarlo",
    "RunResult",
    "Simulation",
    "monte_carlo",
    "SAMPLE_STEP_S",
]

SAMPLE_STEP_S = 0.05
"""Sampling step of the separation with position errors, and of the separation-over-time curve."""


def params_from_values(firmware: str, values: dict) -> FirmwareParams:
    """The model's limits: the firmware's defaults with exported parameter values ``{name: value}`` applied (the
    firmware's :attr:`~.facts.Firmware.params` read back; other names ignored)."""
    base = firmware_params(firmware)
    fields = base.__dict__.copy()
    table = {p.name: p for p in base.rules.params + base.rules.ground_params}
    for name, v in values.items():
        p = table.get(name)
        for field in p.read_back() if p is not None else ():
            fields[field] = float(v) if p.scale == 1.0 else float(v) * (1.0 / p.scale)
    return FirmwareParams(**fields)


def read_legs(items, fw: FirmwareParams, to_enu, start_utc_s, where, landed: bool = False):
    """(start position, [MissionLeg]) of one mission's ``items`` ``[(command, frame, [param1..7]), ...]``, read
    the way the firmware reads them (:mod:`.facts`); ``to_enu(lat, lon, rel_alt)`` places a waypoint, ``where``
    names the mission in errors. ``landed``: the vehicle stands on the ground at mission time 0 (missions.json
    ``takeoff_uavs``), so NAV_TAKEOFF is flown -- straight up from ``to_enu(lat, lon, 0)`` to the item's altitude,
    at least :attr:`~.facts.Firmware.takeoff_min_m` -- and a NAV_WAYPOINT right above merges into it (its hold
    and acceptance); else the take-off happens before mission time 0 and mission time 0 is at the first
    waypoint. NAV_DELAYs before a flown NAV_TAKEOFF (ArduPilot's start gate: the vehicle waits on the ground,
    ``AP_Mission::starts_with_takeoff_cmd`` skips them) become a zero-length first leg on the ground, its waits.
    NAV_LAND is a descent to its position, done at the ground."""
    rules = fw.rules
    cruise, up, down = fw.cruise_mps, fw.up_mps, fw.down_mps
    start, legs = None, []
    heading = None  # the last finite heading commanded (PX4), degrees
    pending = None  # the last waypoint: (target, acceptance, hold), completed by the delays that follow it

    def delayed(hold, gate, prm):
        """``(hold, gate)`` after a NAV_DELAY: a relative wait adds to the hold; a UTC time of day (ArduPilot) is an
        absolute gate on the fleet clock."""
        if not rules.utc_gates or prm[0] > 0:
            return hold + rules.delay_kept_s(prm[0]), gate
        if any(v >= 0 for v in prm[1:4]):
            if start_utc_s is None:
                raise InputError(f"{where}: a NAV_DELAY waits for a UTC time but missions.json has no start time")
            h, m, s = (max(int(v), 0) for v in prm[1:4])
            at = (h * 3600 + m * 60 + s - start_utc_s) % 86400.0
            return hold, at if gate is None else max(gate, at)
        return hold, gate

    def close():
        nonlocal pending
        if pending is not None:
            legs.append(MissionLeg(*pending))
            pending = None

    takeoff = None  # the take-off leg, until a waypoint right above it has merged into it
    ground_wait = None  # NAV_DELAYs before a flown take-off: [hold, gate] on the ground
    for cmd, frame, prm in items:
        if cmd == MAV.CMD_NAV_TAKEOFF:
            if landed and start is None:
                start = np.asarray(to_enu(prm[4], prm[5], 0.0), dtype=float)
                if ground_wait is not None:  # the start gate, waited for on the ground
                    legs.append(MissionLeg(tuple(start), cruise, up, down, 0.0, *ground_wait))
                top = np.asarray(to_enu(prm[4], prm[5], max(prm[6], rules.takeoff_min_m)), dtype=float)
                pending = [tuple(top), cruise, up, down, 0.0, 0.0, None, False, "takeoff"]
                takeoff = top
            continue
        if cmd == MAV.CMD_NAV_DELAY and landed and start is None:  # no waypoint yet: it waits on the ground
            ground_wait = list(delayed(*(ground_wait or (0.0, None)), prm))
            continue
        if cmd == MAV.CMD_NAV_LAND:
            close()
            takeoff = None
            pending = [tuple(to_enu(prm[4], prm[5], prm[6])), cruise, up, down, 0.0, 0.0, None, False, "land"]
            continue
        if cmd == MAV.CMD_DO_CHANGE_SPEED and prm[1] > 0:
            if rules.speed_types is None:  # any speed type sets the horizontal cruise speed
                cruise = min(prm[1], fw.max_xy_mps)
            else:
                kind = rules.speed_types.get(int(prm[0]))
                if kind == "cruise":
                    cruise = prm[1]
                elif kind == "up":
                    up = prm[1]
                elif kind == "down":
                    down = prm[1]
        elif cmd == MAV.CMD_NAV_WAYPOINT:
            target = tuple(to_enu(prm[4], prm[5], prm[6]))
            hold = rules.hold_kept_s(prm[0])
            acc = (prm[1] if prm[1] > 0 else fw.acceptance_m) if rules.accepts_in_radius else 0.0
            if takeoff is not None and np.linalg.norm(np.asarray(target) - takeoff) < 0.01:
                pending[4], pending[5] = acc, hold  # the waypoint the take-off climbs to
                takeoff = None
                continue
            takeoff = None
            close()
            if start is None:
                start = np.asarray(target)
            # PX4 follows a finite param4 (the heading); a new one may make the waypoint wait for it
            yaw = prm[3] if rules.waypoint_heading and math.isfinite(prm[3]) else None
            turns = yaw is not None and yaw != heading
            heading = yaw if yaw is not None else heading
            pending = [target, cruise, up, down, acc, hold, None, turns]
        elif cmd == MAV.CMD_NAV_DELAY and pending is not None:
            pending[5], pending[6] = delayed(pending[5], pending[6], prm)
    close()
    if start is None:
        raise InputError(f"{where}: no NAV_WAYPOINT")
    # the first waypoint is where mission time 0 finds the UAV: its wait becomes a zero-length first leg
    return start, legs


def fly_nominal(rest, peaks, fw: FirmwareParams, timing: Timing):
    """Every UAV's missions through the firmware model with no timing error: (flown missions, their legs)."""
    flown, all_legs = [], []
    for (t, p), pk in zip(rest, peaks):
        legs, start_hold, _ = mission_legs(t, p, pk, fw, timing)
        first = MissionLeg(
            tuple(p[0]), fw.cruise_mps, fw.up_mps, fw.down_mps, 0.0, start_hold, 0.0 if timing.gates else None
        )
        flown.append(fly(p[0], [first] + legs, fw))
        all_legs.append([first] + legs)
    return flown, all_legs


def gate_slack(rest, peaks, fw: FirmwareParams, timing: Timing) -> np.ndarray:
    """Per formation the least time any UAV the firmware model flies (no timing error) is at its UTC gate before
    the gate opens: gate minus the latest predicted arrival (inf where no UAV is gated; formation 0, the start,
    is inf). A gate needs :func:`~.encoder.gate_margin_s` of it (a gate reached late waits a day)."""
    forms = timing.formation_times_s
    flown, legs = fly_nominal(rest, peaks, fw, timing)
    gates, _ = formation_gates(timing.mission_forms_s, True, timing.gate_margins_s)
    slack = np.full(len(forms), np.inf)
    for f, ls in zip(flown, legs):
        for q, leg in enumerate(ls):
            if leg.gate_s is not None and q > 0:
                k = int(np.argmin(np.abs(gates - leg.gate_s)))
                slack[k] = min(slack[k], leg.gate_s - f.arrive_s[q])
    slack[0] = np.inf
    return slack


def gate_margins(rest, peaks, fw: FirmwareParams, timing: Timing, held=None):
    """Per formation the slack to leave before its UTC gate: at least :func:`~.encoder.gate_margin_s` after the
    latest arrival the firmware model predicts -- 1 s for a stage in which every UAV flies one leg, ArduPilot's snap
    lag more for every further leg some UAV flies to the formation (:func:`~.encoder.legs_per_formation`), the
    same need a plan made with the gates is held to -- since a gate reached late would wait a day. ``held`` (per
    formation, bool): formations whose instant in ``timing`` already is their gate (a plan made with the gates
    holds them): their margin starts at 0 and grows only where the model needs it."""
    forms = timing.formation_times_s
    need = gate_margin_s(legs_per_formation(rest, forms))
    margins = need.copy()
    if held is not None:
        margins[np.asarray(held, dtype=bool)] = 0.0
    margins[0] = 0.0
    for _ in range(8):
        trial = replace(timing, gate_margins_s=tuple(margins.tolist()))
        slack = gate_slack(rest, peaks, fw, trial)
        short = slack < need - 1e-9
        if not short.any():
            return margins
        margins[short] += need[short] - slack[short]
    return margins


def check_flown(rest, peaks, fw: FirmwareParams, timing: Timing, scenario: dict, notes=(), base=None):
    """Replay the missions as encoded through the firmware model with no timing error and check them exactly:
    what the missions make the vehicles fly must keep the safe distance, whatever profile the plan was verified
    with (a shared-profile plan flown as a mission is not the motion that was verified); then certify them for
    the whole family of firmware flights (:mod:`.family`: with or without the jerk limit, PX4's acceptance,
    rounding), every UAV started up to the plan's start jitter J late (``scenario["start_jitter_s"]``; with UTC
    gates the GPS clock error). ``scenario`` is ``plan.json``'s echo (safe distance, profile, start jitter);
    ``notes`` its notes; ``base`` the plan's trajectory (``segments.csv``, whose rest points ``rest`` are): the
    family's envelope is read on its path, as the planner certified it (:func:`.family.certify_family`; None: on
    the model's flight). Returns the family's :class:`~formation4d.verify.envelope.EnvelopeCheck` (None for
    fewer than two UAVs or no safe distance); raises :class:`UnsafePlanError` with one line naming the pair, the
    instant and which check failed."""
    flown, _ = fly_nominal(rest, peaks, fw, timing)
    safe = float(scenario.get("safe_distance_m") or 0.0)
    if safe <= 0 or len(flown) < 2:
        return None
    sep = min_separation_trajectory(flown_trajectory(flown), safe)
    if sep.violations:
        tried = any("the mission profile did not verify" in n for n in notes)
        advice = (
            "this plan's mission profile did not verify either (plan.json notes), so no waypoint mission of it "
            "keeps the safe distance: try another --method or --strategy, or fly it as a timed trajectory "
            "(Skybrush, offboard streaming of trajectories.csv)"
            if tried or scenario.get("profile") == "mission"
            else "re-plan with --profile mission so that this is the motion verified"
        )
        raise UnsafePlanError(
            f"the {fw.firmware} missions, replayed through the firmware model (formation4d.missions) without timing "
            f"errors, bring UAV {sep.pair[0]} and UAV {sep.pair[1]} within {sep.min_distance_m:.3f} m at t = "
            f"{sep.t_s:.3f} s (safe distance {safe:g} m): a waypoint mission flies each leg at its own speed with the "
            f"firmware's full acceleration (and, on PX4, every climb at the full vertical speed) and waits at its end; "
            + advice
        )
    jitter = float(scenario.get("start_jitter_s") or 0.0)
    z = vertical_scale(safe, scenario.get("vertical_safe_distance_m"))
    return _check_family(family_flights(rest, peaks, fw, timing, jitter), fw.firmware, safe, z, base)


def _check_family(fam, firmware: str, safe: float, z_scale: float, base):
    """The family certification of :func:`check_flown` (the nominal flight passed): :func:`.family.certify_family`,
    in the plan's metric (z scaled by ``z_scale``)."""
    chk = certify_family(fam.nominal if base is None else base, [fam], safe, z_scale, label=fam.label(firmware))
    if chk.ok:
        return chk
    c = chk.conflicts[0] if chk.conflicts else None
    pair, t0, t1 = (c.pair, c.t_from_s, c.t_to_s) if c else (chk.pair, chk.t_s, chk.t_s)
    d, t_at, (fa, da), (fb, db) = witness(fam, pair, t0, t1, safe)
    how = lambda f, dl: f"{f} flight" + (f" started {dl:g} s late" if dl > 0 else "")  # noqa: E731
    attained = (
        f"attained: UAV {pair[0]} on {how(fa, da)} and UAV {pair[1]} on {how(fb, db)} come within {d:.3f} m at "
        f"t = {t_at:.3f} s"
        if d < safe - 1e-6
        else f"the envelope's lower bound fails; no extreme flight sampled comes closer than {d:.3f} m"
    )
    raise UnsafePlanError(
        f"the {firmware} missions keep {safe:g} m as the firmware model flies them, but not for "
        f"{fam.label(firmware)}: UAV {pair[0]} and UAV {pair[1]} may come within {chk.worst_m:.3f} m between "
        f"t = {t0:.3f} and {t1:.3f} s "
        f"({attained}); re-plan with --profile mission (and --start-jitter-s) so that the planner makes room for the "
        "whole family"
    )


@dataclass(frozen=True)
class MonteCarlo:
    """How the replay draws its runs."""

    runs: int = 20
    start_jitter_s: float = 0.5
    """Each UAV starts its mission at an offset uniform in [0, this]."""
    position_error_m: float = 0.0
    """A slowly varying position error of at most this per UAV (module docstring)."""
    seed: int = 0


@dataclass(frozen=True)
class RunResult:
    run: int
    min_separation_m: float
    uav_a: int
    uav_b: int
    t_s: float
    max_lateness_s: float
    lateness_s: tuple
    """Lateness at every formation after the start."""


@dataclass(frozen=True)
class Simulation:
    firmware: str
    safe_distance_m: float
    runs: tuple
    median_run: int
    worst_run: int
    curves: dict
    """{run: (t_s, min distance over time)} for the median and the worst run."""
    missed_gates: int = 0
    """How many times, over all runs, a UAV reached an ArduPilot UTC gate after its time (it would wait a day)."""

    @property
    def below_safe_share(self) -> float:
        return float(np.mean([r.min_separation_m < self.safe_distance_m - 1e-6 for r in self.runs]))


def _position_error(rng, n, E):
    if E <= 0:
        return None
    periods = rng.uniform(20.0, 120.0, (n, 3))
    phases = rng.uniform(0, 2 * np.pi, (n, 3))
    u = rng.normal(size=(n, 3, 3))
    u /= np.linalg.norm(u, axis=2, keepdims=True)
    c = rng.dirichlet(np.ones(3), size=n)

    def at(t):  # (N, M, 3)
        s = np.sin(2 * np.pi * t[None, None, :] / periods[:, :, None] + phases[:, :, None])  # (N, 3, M)
        return E * np.einsum("nk,nkm,nkd->nmd", c, s, u)

    return at


def _curve(traj, err, t_end):
    t = np.arange(0.0, t_end + SAMPLE_STEP_S, SAMPLE_STEP_S)
    out = np.empty(len(t))
    for a in range(0, len(t), 256):
        tt = t[a : a + 256]
        p = traj.positions_at(tt)
        if err is not None:
            p = p + err(tt)
        for m in range(len(tt)):
            d, _ = cKDTree(p[:, m]).query(p[:, m], k=2)
            out[a + m] = d[:, 1].min()
    return t, out


def _lateness(missions, flown, slots, assign, planned_arrival):
    """Per formation after the start: when the last UAV reaches its slot, minus the planned instant."""
    n = len(missions)
    where = [-1] * n  # per UAV: the leg that reached the previous formation
    late = []
    for k in range(1, min(len(slots), len(assign), len(planned_arrival))):
        reach = []
        for i in range(n):
            if assign[k][i] < 0:  # a spare: not part of this formation
                continue
            slot = slots[k][assign[k][i]]
            legs = missions[i][1]
            q = next(
                (
                    q
                    for q in range(where[i] + 1, len(legs))
                    if np.linalg.norm(np.asarray(legs[q].target_m) - slot) < 0.01
                ),
                None,
            )
            if where[i] >= 0 and np.linalg.norm(np.asarray(legs[where[i]].target_m) - slot) < 0.01:
                reach.append(flown[i].arrive_s[where[i]])  # it stays put: already there
                continue
            if q is None:
                reach.append(math.inf)
                continue
            where[i] = q
            reach.append(flown[i].arrive_s[q])
        late.append(float(max(reach) - planned_arrival[k]))
    return late


def monte_carlo(
    missions, fw: FirmwareParams, meta: dict, plan: dict, mc: MonteCarlo = MonteCarlo(), progress=None
) -> Simulation:
    """Monte Carlo replay (module docstring) of ``missions`` -- per UAV ``(start_m, legs)`` as :func:`read_legs`
    reads them -- with the export's ``missions.json`` ``meta`` (formation instants, UTC start) and ``plan.json``
    ``plan`` (safe distance, slots and assignments); ``progress(1)`` after every run."""
    runs, start_jitter_s, position_error_m, seed = mc.runs, mc.start_jitter_s, mc.position_error_m, mc.seed
    safe = float(plan["scenario"]["safe_distance_m"])
    n = len(missions)
    # the formations: each UAV's slot per formation, and the instants the missions plan them
    slots = [np.asarray(f["slots"], dtype=float) for f in plan["scenario"]["formations"]]
    assign = [np.arange(n)] + [
        np.array([-1 if j is None else j - 1 for j in s["assignment"]["uav_to_slot"]]) for s in plan["stages"]
    ]
    form_t = np.asarray(meta.get("formation_times_s", []), dtype=float)
    form_dep = np.asarray(meta.get("formation_departures_s", form_t), dtype=float)
    planned_arrival = form_t + np.concatenate([[0.0], (form_dep - form_t)[:-1]]) if len(form_t) else form_t
    if "formation_arrivals_s" in meta:  # written by the exporter: the plan's arrivals, moved by any gate before
        planned_arrival = np.asarray(meta["formation_arrivals_s"], dtype=float)
    rng = np.random.default_rng(seed)
    results, trajs = [], {}
    gated = meta.get("start_time_utc_s") is not None
    missed = 0
    for r in range(runs):
        offsets = rng.uniform(0.0, start_jitter_s, n) if start_jitter_s > 0 else np.zeros(n)
        if gated:  # missions waiting for --start-time are started before it (up to J s apart, the last 1 s early)
            offsets = offsets - start_jitter_s - 1.0
        err = _position_error(rng, n, position_error_m)
        flown = [fly(start, legs, fw, start_offset_s=float(o)) for (start, legs), o in zip(missions, offsets)]
        missed += sum(len(f.missed_gates) for f in flown)
        traj = flown_trajectory(flown)
        t_end = float(traj.times_s[-1])
        if err is None:
            sep = min_separation_trajectory(traj, safe)
            dmin, pair, t_at = sep.min_distance_m, sep.pair, sep.t_s
        else:
            t, curve = _curve(traj, err, t_end)
            k = int(np.argmin(curve))
            p = traj.positions_at(t[k : k + 1])[:, 0] + err(t[k : k + 1])[:, 0]
            d, j = cKDTree(p).query(p, k=2)
            i = int(np.argmin(d[:, 1]))
            dmin, pair, t_at = float(curve[k]), tuple(sorted((i + 1, int(j[i, 1]) + 1))), float(t[k])
        late = _lateness(missions, flown, slots, assign, planned_arrival)
        results.append(RunResult(r, dmin, pair[0], pair[1], t_at, max(late, default=0.0), tuple(late)))
        trajs[r] = (traj, err, t_end)
        if progress:
            progress(1)
    mins = np.array([x.min_separation_m for x in results])
    median_run = int(np.argsort(mins)[len(mins) // 2])
    worst_run = int(np.argmin(mins))
    curves = {k: _curve(*trajs[k]) for k in dict.fromkeys((median_run, worst_run))}
    return Simulation(fw.firmware, safe, tuple(results), median_run, worst_run, curves, missed)
