"""Exported missions flown by an independent replay of the firmware (tests/replay_model.py, written from the
source-checked facts in docs/firmware.md, sharing no code with formation4d.missions/simulate/export).

Four mission sets: the demo planned with ``--profile mission --start-jitter-s 0.5`` for PX4 and for ArduPilot
with ``--start-time 12:00:00`` (absolute UTC gates), and a held-back set the exporter was not written against
(12 UAVs grid -> sphere -> circle at d_safe 4) for PX4 and for ArduPilot without a start time (relative
NAV_DELAYs only). Each is replayed over 20 seeded runs with every UAV's mission started at an offset uniform in
[0, 0.5] s, without position error.

ArduPilot with a start time: the missions are started 0.5-1 s *before* the UTC start (offsets - LEAD_S). A start
gate is only meaningful that way -- ArduPilot computes an absolute NAV_DELAY once, when it starts, and a time of
day already passed rolls over to the next day (``AP_RTC::get_time_utc``; pinned below).
"""

import csv
import math
import re
from pathlib import Path

import numpy as np
import pytest
import replay_model as rm

import formation4d as f4d
from formation4d.cli import main, plan_files
from formation4d.export import Origin, write_exports
from formation4d.files import write_outputs

JITTER_S = 0.5
RUNS = 20
SIM_RUNS = 5
LEAD_S = 1.0
ORIGIN = Origin(-35.363261, 149.165230, 584.0)
CASES = ("demo-px4", "demo-ardupilot-gated", "held-px4", "held-ardupilot")


def _held_back_plan():
    forms = [
        f4d.grid(12, spacing_m=8, altitude_m=15),
        f4d.sphere(12, radius_m=14, center_m=(30, 10), altitude_m=30),
        f4d.circle(12, radius_m=20, center_m=(-20, 40), altitude_m=25),
    ]
    return f4d.plan(
        forms, safe_distance_m=4, method="paper", cost="squared", profile="mission", start_jitter_s=JITTER_S
    )


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("missions")
    out = {}
    demo = ["demo", "--no-figures", "--profile", "mission", "--start-jitter-s", str(JITTER_S), "--export", "plan,wpl"]
    assert main(demo + ["--out", str(root / "demo-px4"), "--firmware", "px4"]) == 0
    assert (
        main(
            demo + ["--out", str(root / "demo-ardupilot-gated"), "--firmware", "ardupilot", "--start-time", "12:00:00"]
        )
        == 0
    )
    out["demo-px4"], out["demo-ardupilot-gated"] = root / "demo-px4", root / "demo-ardupilot-gated"
    pl = _held_back_plan()
    for name, fw in (("held-px4", "px4"), ("held-ardupilot", "ardupilot")):
        d = root / name
        write_outputs(d, plan_files(pl, "held-back", ["grid", "sphere", "circle"]))
        write_exports(d, origin=ORIGIN, formats=("plan", "wpl"), firmware=fw)
        out[name] = d
    return out


_RUNS = {}


def _offsets(ms, rng):
    o = rng.uniform(0.0, JITTER_S, ms.n)
    return o - LEAD_S if ms.meta.get("start_time_utc_s") is not None else o


def _runs(folders, case):
    """The 20 seeded replays of one case (cached: shared by the safety and the simulate tests)."""
    if case not in _RUNS:
        ms = rm.load(folders[case])
        rng = np.random.default_rng(1000 + CASES.index(case))
        _RUNS[case] = (ms, [rm.run(ms, _offsets(ms, rng)) for _ in range(RUNS)])
    return _RUNS[case]


def _corner_runs(d):
    """Per UAV the plan's corner waypoints with repeats merged: [(xyz, first t, last t)]."""
    out = []
    for f in sorted((Path(d) / "waypoints").glob("uav_*.csv")):
        runs = []
        for r in csv.DictReader(f.read_text().splitlines()):
            p = np.array([float(r["x_m"]), float(r["y_m"]), float(r["altitude_m"])])
            t = float(r["t_s"])
            if runs and np.linalg.norm(p - runs[-1][0]) < 1e-4:
                runs[-1][2] = t
            else:
                runs.append([p, t, t])
        out.append(runs)
    return out


def _mission_time(meta):
    """Plan instant -> mission instant of a departure (shifted by the whole-second rounding of the gates)."""
    ft = np.asarray(meta["formation_times_s"], float)
    shifts = np.asarray(meta["formation_departures_s"], float) - ft

    def at(x):
        k = np.flatnonzero(ft <= x + 1e-6)
        return x + (shifts[k[-1]] if len(k) else 0.0)

    return at


# ---- safety and timing under start jitter -------------------------------------------------------------------
@pytest.mark.parametrize("case", CASES)
def test_jittered_replays_keep_safe_distance_and_formation_times(folders, case):
    ms, runs = _runs(folders, case)
    safe = float(ms.plan["scenario"]["safe_distance_m"])
    n_forms = len(ms.plan["scenario"]["formations"])
    for r in runs:
        assert r.min_separation_m >= safe - 1e-6, (case, r.min_separation_m, r.pair, r.t_min_s)
        assert len(r.lateness_s) == n_forms - 1 and np.all(np.isfinite(r.lateness_s))
        assert np.all(np.abs(r.lateness_s) <= 1.0), r.lateness_s  # formed within 1 s of its planned instant
        # lateness does not grow by more than the jitter (+0.02 s: PX4's 0.01 s minimum hold where the plan
        # has no wait, and rounding)
        growth = np.diff(np.concatenate([[0.0], r.lateness_s]))
        assert np.all(growth <= JITTER_S + 0.02), growth


# ---- zero jitter: the missions realise the plan -------------------------------------------------------------
@pytest.mark.parametrize("case", CASES)
def test_zero_jitter_replay_realises_the_plan(folders, case):
    d = folders[case]
    ms = rm.load(d)
    gated = ms.meta.get("start_time_utc_s") is not None
    flights = rm.replay(ms, np.full(ms.n, -LEAD_S if gated else 0.0))
    at = _mission_time(ms.meta)
    t0 = min(runs[0][1] for runs in _corner_runs(d))
    for i, (f, runs) in enumerate(zip(flights, _corner_runs(d))):
        assert len(f.targets) == len(runs), f"UAV {i + 1}: {len(f.targets)} mission waypoints, {len(runs)} corners"
        assert np.abs(f.targets - np.array([r[0] for r in runs])).max() < 0.01  # within 1 cm
        planned = np.array([at(r[2] - t0) for r in runs[:-1]])
        err = f.depart[:-1] - planned
        if ms.firmware == "px4":
            assert np.abs(err).max() < 0.1, (i + 1, err)
        else:
            # ArduPilot's waits are computed by the exporter for S-curves with WPNAV_JERK, each leg a/j longer
            # than this jerk-free replay's trapezoid: never late, early by at most that lead (+0.1 s)
            assert err.max() < 0.1, (i + 1, err)
            assert np.all(err > -(0.1 + f.jerk_lead_s[:-1])), (i + 1, err, f.jerk_lead_s)
    # the .plan files fly the same missions as the .waypoints
    other = rm.replay(rm.load(d, "plan"), np.full(ms.n, -LEAD_S if gated else 0.0))
    for a, b in zip(flights, other):
        assert np.abs(a.targets - b.targets).max() < 0.01
        assert np.nanmax(np.abs(a.depart - b.depart)) < 3e-3  # 8-decimal degrees in .waypoints; RTC in ms


# ---- formation4d simulate against this replay ---------------------------------------------------------------
@pytest.mark.parametrize(
    "case",
    [
        "demo-px4",
        "held-px4",
        "held-ardupilot",
        "demo-ardupilot-gated",
    ],
)
def test_simulate_median_separation_matches_replay(folders, case, capsys):
    """``formation4d simulate --runs 5 --seed 0`` and this replay fly the same five sets of start offsets (drawn
    as simulate draws them: ``default_rng(seed).uniform(0, J, n)`` per run, gated missions started J + 1 s before
    the UTC start), so their medians agree to 0.1 m (the S-curve and the trapezoid models) with no sampling noise
    between them."""
    d = folders[case]
    ms = rm.load(d)
    assert main(["simulate", str(d), "--firmware", ms.firmware, "--runs", str(SIM_RUNS), "--seed", "0"]) == 0
    capsys.readouterr()
    rows = list(csv.DictReader((d / "simulation" / "summary.csv").read_text().splitlines()))
    assert len(rows) == SIM_RUNS
    theirs = float(np.median([float(r["min_separation_m"]) for r in rows]))
    rng = np.random.default_rng(0)
    lead = JITTER_S + 1.0 if ms.meta.get("start_time_utc_s") is not None else 0.0
    ours = float(np.median([rm.run(ms, rng.uniform(0.0, JITTER_S, ms.n) - lead).min_separation_m for _ in rows]))
    assert abs(theirs - ours) <= 0.1, (theirs, ours)


# ---- what each firmware honours, pinned --------------------------------------------------------------------
def _missions(d, firmware):
    meta = rm.load(d).meta
    assert meta["firmware"] == firmware
    files = sorted((d / "export" / firmware / "wpl").glob("uav_*.waypoints"))
    assert files
    return meta, [rm.read_waypoints_file(f)[1] for f in files] + [
        rm.read_plan_file(f)[1] for f in sorted((d / "export" / firmware / "qgc").glob("uav_*.plan"))
    ]


@pytest.mark.parametrize("case", ["demo-px4", "held-px4"])
def test_px4_items_are_what_px4_honours(folders, case):
    d = folders[case]
    meta, missions = _missions(d, "px4")
    params = rm.read_params_file(d / "export" / "px4" / "px4.params")
    assert params["NAV_ACC_RAD"] == pytest.approx(0.2) and params["NAV_MC_ALT_RAD"] == pytest.approx(0.2)
    for items in missions:
        assert items[0][0] == rm.NAV_TAKEOFF
        wps = [p for c, _, p in items if c == rm.NAV_WAYPOINT]
        assert all(p[0] >= 0.01 for p in wps)  # a hold on every waypoint: PX4 stops there
        assert all(p[1] == pytest.approx(0.2, abs=1e-7) for p in wps)  # the start too, not NAV_ACC_RAD
        speeds = [p for c, _, p in items if c == rm.DO_CHANGE_SPEED]
        assert speeds and all(p[1] >= 0.5 for p in speeds)  # PX4 reads any type as horizontal speed
        assert all(c != rm.NAV_DELAY or p[0] > 0 for c, _, p in items)  # PX4 has no absolute NAV_DELAY


@pytest.mark.parametrize("case", ["demo-ardupilot-gated", "held-ardupilot"])
def test_ardupilot_items_are_what_ardupilot_honours(folders, case):
    d = folders[case]
    meta, missions = _missions(d, "ardupilot")
    start = meta.get("start_time_utc_s")
    for items in missions:
        assert items[0][0] == rm.NAV_TAKEOFF
        gates = []
        for k, (c, frame, p) in enumerate(items):
            if c == rm.NAV_WAYPOINT:
                assert p[0] == 0  # a hold would be truncated to whole seconds: waits are NAV_DELAYs
                assert k + 1 < len(items) and items[k + 1][0] == rm.NAV_DELAY  # and the NAV_DELAY stops it
            if c == rm.NAV_DELAY:
                assert frame == 2
                if p[0] <= 0:
                    assert p[0] == -1 and all(float(v).is_integer() for v in p[1:4])
                    gates.append(((p[1] * 3600 + p[2] * 60 + p[3]) - start) % 86400.0)
            if c == rm.DO_CHANGE_SPEED:
                assert int(p[0]) in (1, 2, 3) and p[1] >= 0.1
        if start is None:
            assert gates == []
        else:
            assert gates[0] == 0.0 and gates == sorted(gates)  # whole seconds, non-decreasing
            assert all(g.is_integer() for g in gates)


@pytest.mark.parametrize("case", CASES)
def test_params_file_is_qgc_format(folders, case):
    d = folders[case]
    fw = rm.load(d).firmware
    text = (d / "export" / fw / f"{fw}.params").read_text()
    lines = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    assert lines
    for ln in lines:
        assert re.fullmatch(r"1\t1\t[A-Z][A-Z0-9_]{0,15}\t-?\d+(\.\d+)?\t(9|6|2)", ln), ln
        name, value, kind = ln.split("\t")[2:]
        if kind != "9":  # integer parameters carry the firmware's own type (QGC skips a mismatch) and no decimals
            assert name in {"MIS_YAWMODE", "MPC_YAW_MODE", "WP_YAW_BEHAVIOR"} and value.lstrip("-").isdigit(), ln
    names = set(rm.read_params_file(d / "export" / fw / f"{fw}.params"))
    need = {
        "px4": {
            "MPC_XY_CRUISE",
            "MPC_XY_VEL_MAX",
            "MPC_Z_V_AUTO_UP",
            "MPC_Z_V_AUTO_DN",
            "MPC_ACC_HOR",
            "MPC_ACC_UP_MAX",
            "MPC_ACC_DOWN_MAX",
            "NAV_ACC_RAD",
            "NAV_MC_ALT_RAD",
        },
        "ardupilot": {"WPNAV_SPEED", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "WPNAV_ACCEL", "WPNAV_ACCEL_Z"},
    }[fw]
    assert need <= names
    assert rm.load(d).meta["params"] == pytest.approx(rm.read_params_file(d / "export" / fw / f"{fw}.params"))


def test_ardupilot_start_gate_passed_rolls_over_a_day(folders):
    """ArduPilot computes an absolute NAV_DELAY when it starts; a time of day already passed means tomorrow."""
    ms = rm.load(folders["demo-ardupilot-gated"])
    lim = ms.limits
    late = rm.fly(ms.steps[0], lim, 0.3, ms.meta["start_time_utc_s"])  # started 0.3 s after 12:00:00
    early = rm.fly(ms.steps[0], lim, -0.3, ms.meta["start_time_utc_s"])
    assert 0.0 <= early.depart[0] < 60.0
    assert late.depart[0] - early.depart[0] == pytest.approx(86400.0, abs=1e-3)
    assert (late.missed_gates, early.missed_gates) == (1, 0)
    assert rm._utc_wait(0.0, 43200.0, 12, 0, 0) == 0.0
    assert rm._utc_wait(0.0, 43199.25, 12, 0, 0) == pytest.approx(0.75)
    assert rm._utc_wait(0.0, 43200.5, -1, -1, 0) == pytest.approx(59.5)  # seconds only: the next minute
    assert rm._utc_wait(0.0, 43200.5, -1, -1, -1) == 0.0  # nothing set: no wait
    assert math.isclose(rm._utc_wait(0.0, 43200.5, 12, 0, 0), 86399.5, abs_tol=1e-6)


def _flight(points, lim, start_s=0.0, hold_s=1.0, waits=(), utc=None):
    """The replay model's flight through ``points`` (rest to rest, ``hold_s`` at each), started at ``start_s``."""
    steps = [rm.Step(np.asarray(q, float), lim.cruise, lim.up, lim.down, 0.0, hold_s) for q in points]
    steps[0].waits = list(waits)
    return rm.fly(steps, lim, start_s, utc)


def test_replay_min_separation_is_exact():
    """The replay's separation (broad phase over windowed boxes, closed-form quartic per candidate pair) against a
    symmetric crossing solved by hand and against dense sampling of a random fleet."""
    lim = rm.limits_from_params("ardupilot", {})  # 10 m/s, 2.5 m/s^2
    a = _flight([(-20, 0, 10), (20, 0, 10)], lim)
    b = _flight([(20, 3, 10), (-20, 3, 10)], lim)
    d, pair, t = rm.min_separation([a, b])
    assert (d, pair) == (pytest.approx(3.0, abs=1e-9), (1, 2))
    assert t == pytest.approx(a.depart[0] + a.legs[0][3] / 2, abs=1e-6)  # both halfway, 3 m apart
    rng = np.random.default_rng(77)
    box = ((-25, -25, 8), (25, 25, 14))
    fleet = [_flight(rng.uniform(*box, (4, 3)), lim, rng.uniform(0, 2), rng.uniform(0, 1)) for _ in range(24)]
    d, pair, t = rm.min_separation(fleet)
    ds, pair_s, ts = rm.min_separation_sampled(fleet, 0.005)
    assert d <= ds + 1e-9 and ds - d < 2e-3, (d, ds)
    assert pair == pair_s and t == pytest.approx(ts, abs=0.01)


def test_replay_min_separation_after_a_missed_gate():
    """A UAV that reaches its UTC gate late waits a day, then flies past a UAV at rest: found exactly, a day on."""
    lim = rm.limits_from_params("ardupilot", {})
    still = _flight([(0, 0, 10)], lim)
    late = _flight([(-20, 2, 10), (20, 2, 10)], lim, 0.3, 0.0, [("utc", 12, 0, 0)], 43200.0)
    assert late.missed_gates == 1
    d, pair, t = rm.min_separation([still, late])
    assert (d, pair) == (pytest.approx(2.0, abs=1e-9), (1, 2))
    assert t == pytest.approx(late.depart[0] + late.legs[0][3] / 2, abs=1e-6) and t > 86400.0


# Heading (docs/firmware.md, Heading): PX4 follows a finite NAV_WAYPOINT param4 (FlightTaskAuto::_evaluateTriplets)
# and, with a finite yaw, MissionBlock::is_mission_item_reached waits for it unless MIS_YAW_TMT >= FLT_EPSILON;
# releases with MIS_YAWMODE rewrite the item yaw unless it is 0. ArduPilot Copter ignores param4 and holds the
# take-off heading with WP_YAW_BEHAVIOR 0.
PX4_YAW = {"MIS_YAWMODE": 0.0, "MPC_YAW_MODE": 0.0, "MIS_YAW_TMT": 0.1}
AP_YAW = {"WP_YAW_BEHAVIOR": 0.0}


@pytest.mark.parametrize("case", CASES)
def test_missions_fly_one_heading(folders, case):
    """Read back through pymavlink (.waypoints) and the .plan JSON: PX4 asks for NaN at the first waypoint and
    north (0 deg) at every later one, with the yaw parameters pinned; ArduPilot writes 0 and WP_YAW_BEHAVIOR 0."""
    d = folders[case]
    fw = rm.load(d).firmware
    meta, missions = _missions(d, fw)
    params = rm.read_params_file(d / "export" / fw / f"{fw}.params")
    text = (d / "export" / fw / f"{fw}.params").read_text()
    for items in missions:
        yaws = [p[3] for c, _, p in items if c == rm.NAV_WAYPOINT]
        assert len(yaws) >= 2
        if fw == "px4":
            assert math.isnan(yaws[0])  # the take-off heading kept: no heading test at the first waypoint
            assert all(y == 0.0 for y in yaws[1:])  # then north, constant
        else:
            assert all(y == 0.0 for y in yaws)  # not stored by Copter; WP_YAW_BEHAVIOR holds the heading
    want = PX4_YAW if fw == "px4" else AP_YAW
    assert {k: params[k] for k in want} == want
    assert {k: meta["params"][k] for k in want} == pytest.approx(want)
    if fw == "px4":
        assert "1\t1\tMIS_YAWMODE\t0\t6" in text and "1\t1\tMPC_YAW_MODE\t0\t6" in text
        assert "1\t1\tMIS_YAW_TMT\t0.100000\t9" in text
    else:
        assert "1\t1\tWP_YAW_BEHAVIOR\t0\t2" in text


def test_first_leg_heading_wait_is_modelled():
    """PX4 waits for a newly commanded heading at most MIS_YAW_TMT after commanding it (newest definition): the
    model lets the first leg's waypoint leave no earlier than that, alongside its hold; ArduPilot never waits."""
    from formation4d.missions import MissionLeg, firmware_params, fly
    from formation4d.missions.model import yaw_wait_bound_s

    px4 = firmware_params("px4")
    assert px4.yaw_timeout_s == 0.1
    assert yaw_wait_bound_s(px4, 0.0) == pytest.approx(0.1) and yaw_wait_bound_s(px4, 0.04) == pytest.approx(0.06)
    assert yaw_wait_bound_s(px4, 5.0) == 0.0
    assert yaw_wait_bound_s(firmware_params("ardupilot"), 0.0) == 0.0
    still = MissionLeg((0.0, 0.0, 10.0), 5.0, 3.0, 1.5, 0.2, 0.0, turns=True)  # no move: the whole bound
    f = fly((0.0, 0.0, 10.0), [still, MissionLeg((0.0, 0.0, 10.0), 5.0, 3.0, 1.5, 0.2)], px4)
    assert f.depart_s[1] == pytest.approx(0.1)
    long_leg = MissionLeg((20.0, 0.0, 10.0), 5.0, 3.0, 1.5, 0.2, 0.0, turns=True)  # turned on the way: no wait
    g = fly((0.0, 0.0, 10.0), [long_leg], px4)
    h = fly((0.0, 0.0, 10.0), [MissionLeg((20.0, 0.0, 10.0), 5.0, 3.0, 1.5, 0.2)], px4)
    assert g.arrive_s[0] == h.arrive_s[0]
