"""Take-off and landing that fly (issue 20, item 1): a show that starts and ends on the ground is planned with a
vertical climb first and a vertical descent last (formation4d.avoidance.ground), exported as NAV_TAKEOFF and
NAV_LAND (read back through pymavlink's mavwp and as JSON), and flown by the independent replay
(tests/replay_model.py, written from the firmware source) and the exporter's own model with the plan's timing."""

from __future__ import annotations

import functools
import importlib
import json
import shutil

import numpy as np
import pytest
import replay_model as rm
from pymavlink import mavwp

import formation4d as f4d
from formation4d.avoidance import get_method
from formation4d.avoidance.base import StageMotion
from formation4d.avoidance.ground import TAKEOFF_MIN_M, GroundLegs, _ends_vertical, _starts_vertical, with_ground_legs
from formation4d.cli import main
from formation4d.export.source import rest_points
from formation4d.files import read_segments
from formation4d.missions.facts import FIRMWARE, MAV
from formation4d.missions.geodetic import as_origin, enu_to_geodetic
from formation4d.missions.model import fly
from formation4d.settings import Limits
from formation4d.simulate import read_missions

GROUND = """name = "ground-small"
[limits]
safe_distance_m = 2.0
speed_mps = 5.0
climb_speed_mps = 2.0
jerk_mps3 = 5.0
[[formations]]
name = "ground"
shape = "grid"
n = 9
spacing_m = 4.0
[[formations]]
name = "circle"
shape = "circle"
n = 9
radius_m = 8.0
altitude_m = 10.0
[[formations]]
name = "ground again"
shape = "grid"
n = 9
spacing_m = 4.0
"""


@pytest.fixture(scope="module")
def show(tmp_path_factory):
    root = tmp_path_factory.mktemp("takeoff")
    (root / "ground.toml").write_text(GROUND)
    d = root / "p"
    assert main(["plan", str(root / "ground.toml"), "--out", str(d), "--profile", "mission"]) == 0
    for fw in ("px4", "ardupilot"):
        assert main(["export", str(d), "--firmware", fw, "--format", "plan,wpl"]) == 0
    return d


def test_every_uavs_plan_starts_with_the_take_off_and_ends_with_the_landing(show):
    rest = rest_points(read_segments(show / "segments.csv"))
    for t, p in rest:
        assert p[0, 2] == 0.0 and p[1, 2] == pytest.approx(TAKEOFF_MIN_M, abs=1e-12)
        assert np.array_equal(p[1, :2], p[0, :2])  # straight up
        assert p[-1, 2] == pytest.approx(0.0, abs=1e-9) and p[-2, 2] == pytest.approx(TAKEOFF_MIN_M, abs=1e-9)
        assert p[-2, :2] == pytest.approx(p[-1, :2], abs=1e-9)  # straight down
        assert t[0] == 0.0 and t[1] > 0
    notes = json.loads((show / "plan.json").read_text())["stages"]
    assert any("take-off: 9 UAV(s) climb straight up first" in n for n in notes[0]["notes"])


@pytest.mark.parametrize("method", ["layers", "paper", "straight"])
def test_every_method_takes_off_vertically(method):
    g = f4d.grid(6, spacing_m=4.0, altitude_m=0.0)
    air = f4d.circle(6, radius_m=6.0, altitude_m=8.0)
    p = f4d.plan([g, air, g], 2.0, method=method)
    for t, q in rest_points(p.trajectory):
        assert np.array_equal(q[1, :2], q[0, :2]) and q[1, 2] == pytest.approx(2.5)
        assert q[-2, :2] == pytest.approx(q[-1, :2], abs=1e-9) and q[-1, 2] == pytest.approx(0.0, abs=1e-9)
    assert p.report.ok


def _climb_transit_descent(s, e, lim):
    """A method's motion as the altitude layers fly it: straight up 7.5 m, across, straight down onto the slot."""
    up = np.array([0.0, 0.0, 7.5])
    pos = np.stack([s, s + up, e + up, e], axis=1)
    return StageMotion(
        np.array([0.0, 3, 6, 9]), pos, np.ones(len(s), np.int64), np.zeros(len(s)), "altitude", (), (0, 1, 2, 3)
    )


def test_a_methods_own_vertical_climb_is_one_phase_with_the_take_off():
    """The method is asked once, from the lifted starts to the raised goals; where its first phase is a vertical
    climb (the altitude layers'), the take-off and that climb are one phase: straight up from the ground to 10 m,
    no stop at 2.5 m; the same for the last descent and the landing."""
    start = np.array([[0.0, 0, 0], [5, 0, 0]])
    goal = start + [3, 4, 0]
    g = GroundLegs(np.ones(2, bool), np.ones(2, bool), 0.0, TAKEOFF_MIN_M)
    seen = []
    out = with_ground_legs(
        lambda s, e, lim: seen.append((s[:, 2].tolist(), e[:, 2].tolist())) or _climb_transit_descent(s, e, lim),
        start,
        goal,
        Limits(2.0),
        g,
    )
    assert seen == [([2.5, 2.5], [2.5, 2.5])]  # planned once
    assert out.positions_m[0, :, 2].tolist() == [0.0, 2.5, 10.0, 10.0, 2.5, 0.0]
    assert out.phase_breaks == (0, 2, 3, 5)  # no phase boundary at 2.5 m, up or down
    assert np.array_equal(out.positions_m[:, 2, :2], start[:, :2]) and np.array_equal(
        out.positions_m[:, 3, :2], goal[:, :2]
    )
    assert _starts_vertical(out, g) and _ends_vertical(out, g)
    assert "one phase with the take-off" in out.notes[-2] and "one phase with the landing" in out.notes[-1]


def test_a_method_without_a_vertical_first_phase_gets_the_take_off_as_a_phase_of_its_own():
    start = np.array([[0.0, 0, 0], [5, 0, 0]])
    t = np.array([0.0, 5, 8, 13])
    """A first phase that moves horizontally (the paper's method climbs diagonally) keeps the take-off a phase of
    its own, climbing 2.5 m; a last phase that only hovers is one with the landing (its descent from 2.5 m)."""
    seen = []

    def diagonal(s, e, lim):
        seen.append(e[:, 2].tolist())
        return StageMotion(
            t,
            np.stack([s, s + [1, 0, 10], e, e], axis=1),
            np.zeros(2, np.int64),
            np.zeros(2),
            "paper",
            (),
            (0, 1, 2, 3),
        )

    g = GroundLegs(np.ones(2, bool), np.ones(2, bool), 0.0, TAKEOFF_MIN_M)
    out = with_ground_legs(diagonal, start, start + [3, 4, 0], Limits(2.0), g)
    assert seen == [[2.5, 2.5]] and out.positions_m[0, -1].tolist() == [3.0, 4.0, 0.0]
    assert out.positions_m[0, :, 2].tolist() == [0.0, 2.5, 12.5, 2.5, 2.5, 0.0]
    assert out.phase_breaks == (0, 1, 2, 3, 5)
    assert _starts_vertical(out, g) and _ends_vertical(out, g)
    # straight lines from the ground are not: the take-off and the landing become phases of their own
    out = with_ground_legs(get_method("straight", None), start, start + [3, 4, 0], Limits(2.0), g)
    assert out.positions_m[0, :, 2].tolist() == [0.0, 2.5, 2.5, 0.0] and out.phase_breaks is None
    assert out.positions_m[0, 1].tolist() == [0.0, 0.0, 2.5] and out.positions_m[0, 2].tolist() == [3.0, 4.0, 2.5]


@pytest.mark.parametrize("profile", ["shared", "mission"])
def test_a_layered_take_off_is_planned_once_and_climbs_in_one_phase(monkeypatch, profile):
    """30 UAVs from a ground grid to a line 10 m up and back (distance cost: two layers each way): each stage's
    method is asked once; each UAV climbs straight up from its spot, to 2.5 m or to its layer above it in one
    phase (no stop at 2.5 m), and lands straight down; the plan verifies exactly, and each stage flies 14.02 s,
    not the 15.20 s of the same layering with the take-off and the landing as phases of their own -- with the
    shared profile and with the mission profile (each UAV its own leg: what the firmware flies; there the
    delays for the firmware family come on top)."""
    plan_module = importlib.import_module("formation4d.plan")
    real, calls = plan_module.get_method, []

    def counted(method, strategy=None):
        avoid = real(method, strategy)

        @functools.wraps(avoid)  # its signature too: the planner passes ``apart`` to the layers that take it
        def once(s, e, lim, *a, **k):
            calls.append(len(s))
            return avoid(s, e, lim, *a, **k)

        return once

    monkeypatch.setattr(plan_module, "get_method", counted)
    g = f4d.grid(30, spacing_m=3.0, altitude_m=0.0)
    p = f4d.plan([g, f4d.line(30, spacing_m=3.0, altitude_m=10.0), g], 2.0, cost="distance", profile=profile)
    assert calls == [30, 30] if profile == "shared" else calls[:2] == [30, 30] and len(calls) % 2 == 0
    assert p.report.ok and p.report.separation.min_distance_m >= 2.0
    tops = []
    for _, q in rest_points(p.trajectory):  # the mission profile may wait on the ground first or last
        air = np.flatnonzero(q[:, 2] > 1e-9)
        up, down = int(air[0]), int(air[-1])
        assert np.array_equal(q[: up + 1, :2], np.broadcast_to(q[0, :2], (up + 1, 2))) and q[0, 2] == 0.0
        assert q[up, 2] >= TAKEOFF_MIN_M - 1e-12  # the first rest point in the air: the top of the climb
        assert q[down:, :2] == pytest.approx(np.broadcast_to(q[-1, :2], (len(q) - down, 2)), abs=1e-9)
        assert q[down, 2] >= TAKEOFF_MIN_M - 1e-9 and q[down + 1 :, 2] == pytest.approx(0.0, abs=1e-9)
        tops.append(q[up, 2])
    assert max(tops) == pytest.approx(TAKEOFF_MIN_M + 2.0)  # layer 1 (2 m up): its climb is the take-off
    # the mission profile's plan is also made safe for the firmware family the export proves (both firmwares':
    # none is named), which costs its stages delays
    expected = [14.016, 14.016] if profile == "shared" else [14.873, 18.989]
    assert [s.duration_s for s in p.stages] == pytest.approx(expected, abs=1e-3)


def _items(show, firmware, fmt, k):
    d = show / "export" / firmware
    if fmt == "wpl":
        loader = mavwp.MAVWPLoader()
        n = loader.load(str(d / "wpl" / f"uav_{k}.waypoints"))
        return [(int(w.command), w.x, w.y, w.z) for w in (loader.wp(i) for i in range(1, n))]
    items = json.loads((d / "qgc" / f"uav_{k}.plan").read_text())["mission"]["items"]
    return [(it["command"], *it["params"][4:7]) for it in items]


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
@pytest.mark.parametrize("fmt", ["wpl", "plan"])
def test_missions_take_off_to_the_plan_and_land_on_the_slot(show, firmware, fmt):
    origin = as_origin(json.loads((show / "export" / firmware / "missions.json").read_text())["origin"])
    rest = rest_points(read_segments(show / "segments.csv"))
    for i, (_, p) in enumerate(rest):
        items = _items(show, firmware, fmt, i + 1)
        lat, lon, alt = enu_to_geodetic(p[[1, -1]], origin)
        cmd, la, lo, z = items[0]
        assert cmd == MAV.CMD_NAV_TAKEOFF and (la, lo) == pytest.approx((lat[0], lon[0]), abs=1e-8)
        assert z == pytest.approx(2.5, abs=1e-4)
        assert items[1][0] == MAV.CMD_NAV_WAYPOINT and items[1][3] == pytest.approx(2.5, abs=1e-4)
        cmd, la, lo, z = items[-1]
        assert cmd == MAV.CMD_NAV_LAND and (la, lo) == pytest.approx((lat[1], lon[1]), abs=1e-8)
        assert z == pytest.approx(0.0, abs=1e-4)
        wps = [it[3] for it in items if it[0] == MAV.CMD_NAV_WAYPOINT]
        assert min(wps) >= FIRMWARE[firmware].takeoff_min_m and min(wps) >= 2.5 - 1e-4  # no hop to the ground
        assert [it[0] for it in items].count(MAV.CMD_NAV_TAKEOFF) == 1
        assert [it[0] for it in items].count(MAV.CMD_NAV_LAND) == 1
    params = (show / "export" / firmware / f"{firmware}.params").read_text()
    for name, value in {
        "px4": [("MPC_TKO_SPEED", "2.000000\t9"), ("MPC_LAND_SPEED", "2.000000\t9")],
        "ardupilot": [("LAND_SPEED", "200\t4"), ("LAND_ALT_LOW", "10000\t4")],
    }[firmware]:
        assert f"\t{name}\t{value}" in params


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_the_independent_replay_reaches_every_formation_safely(show, firmware):
    ms = rm.load(show, "wpl", firmware)
    r = rm.run(ms, np.zeros(ms.n))
    # the plan's minimum is 3.161 m; the jerk-free replay flies every leg a little sooner (never later)
    assert r.min_separation_m == pytest.approx({"px4": 3.2106, "ardupilot": 3.1993}[firmware], abs=5e-4)
    for f in r.flights:  # from the ground to the ground
        assert f.targets[0][2] == pytest.approx(0.0, abs=1e-5) and f.targets[-1][2] == pytest.approx(0.0, abs=1e-5)
        assert f.targets[1][2] == pytest.approx(2.5, abs=1e-5) and f.targets[1][:2] == pytest.approx(
            f.targets[0][:2], abs=1e-5
        )
    # never late; early by what the jerk-free trapezoids gain on the exporter's S-curves (formations 1 and 2)
    early = {"px4": [-0.8213, -1.0881], "ardupilot": [-1.0051, -1.6433]}[firmware]
    assert r.lateness_s == pytest.approx(early, abs=1e-3)


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_the_take_off_and_landing_fly_as_planned(show, firmware):
    """The firmware model flies the take-off and the landing exactly as the plan times them: each UAV reaches
    the top of its climb when the plan says, leaves it when the plan says, and touches the ground when the plan
    says (the params file sets the firmware's take-off and land speeds to the plan's)."""
    rest = rest_points(read_segments(show / "segments.csv"))
    missions, fw, _ = read_missions(show, firmware)
    for (t, _), (start, legs) in zip(rest, missions):
        assert legs[0].kind == "takeoff" and legs[-1].kind == "land"
        flown = fly(start, legs, fw)
        assert flown.arrive_s[0] == pytest.approx(t[1], abs=1e-5)  # the geodetic round trip: micrometres
        # departures: within the shortest wait the firmware is given (PX4 hold 0.01 s) and its resolution
        # (ArduPilot NAV_DELAY in whole milliseconds)
        assert abs(flown.depart_s[1] - t[1]) <= 0.0101
        assert abs(flown.depart_s[-1] - t[-2]) <= 0.0101
        assert flown.arrive_s[-1] - flown.depart_s[-1] == pytest.approx(t[-1] - t[-2], abs=1e-5)


def test_with_a_utc_start_every_uav_waits_on_the_ground_and_takes_off_at_the_start(show, tmp_path, capsys):
    """ArduPilot's --start-time gate is a NAV_DELAY before the NAV_TAKEOFF (a landed vehicle takes AUTO when the
    first navigation command is a take-off, and AP_Mission::starts_with_takeoff_cmd skips NAV_DELAYs): each UAV
    waits on the ground for the start time, takes off then as the plan does, and still lands with NAV_LAND --
    read back through pymavlink, flown by the exporter's model and by the independent replay."""
    d = tmp_path / "p"
    shutil.copytree(show, d, symlinks=True)
    capsys.readouterr()
    assert main(["export", str(d), "--firmware", "ardupilot", "--format", "wpl", "--start-time", "12:00:00"]) == 0
    out = capsys.readouterr().out
    assert "below ArduPilot's take-off minimum" not in out and "not a landing" not in out
    meta = json.loads((d / "export" / "ardupilot" / "missions.json").read_text())
    gates = (
        "the plan was made without --firmware ardupilot --start-time: the missions' UTC gates move the formations' "
        "departures later than plan.json says (missions.json formation_departures_s); plan with them to hold the "
        "gates in the plan"
    )
    assert meta["warnings"] == [gates]
    assert meta["takeoff_uavs"] == list(range(1, 10)) and meta["landing_uavs"] == list(range(1, 10))
    for k in range(1, 10):
        loader = mavwp.MAVWPLoader()
        n = loader.load(str(d / "export" / "ardupilot" / "wpl" / f"uav_{k}.waypoints"))
        w = [loader.wp(i) for i in range(1, n)]
        assert (int(w[0].command), w[0].param1, w[0].param2, w[0].param3, w[0].param4) == (
            MAV.CMD_NAV_DELAY,
            -1,
            12,
            0,
            0,
        )
        assert int(w[1].command) == MAV.CMD_NAV_TAKEOFF and w[1].z == pytest.approx(2.5, abs=1e-4)
        assert int(w[2].command) == MAV.CMD_NAV_WAYPOINT and w[2].z == pytest.approx(2.5, abs=1e-4)
        assert int(w[-1].command) == MAV.CMD_NAV_LAND
        assert (
            "Every mission waits for that time on the ground, before its take-off."
            in (d / "export" / "ardupilot" / "FIELD.md").read_text()
        )
    # the exporter's model: started early, every UAV waits on the ground and reaches the top when the plan says
    rest = rest_points(read_segments(d / "segments.csv"))
    missions, fw, _ = read_missions(d, "ardupilot")
    for (t, p), (start, legs) in zip(rest, missions):
        assert start.tolist() == pytest.approx(p[0].tolist(), abs=1e-3)  # the file keeps 7 decimals of a degree
        assert (legs[0].gate_s, legs[0].hold_s, legs[1].kind) == (0.0, 0.0, "takeoff")
        flown = fly(start, legs, fw, start_offset_s=-1.3)
        assert flown.depart_s[1] == 0.0 and flown.arrive_s[1] == pytest.approx(t[1], abs=1e-5)
    # the independent replay: the same, jerk-free (a little sooner), and safe
    ms = rm.load(d, "wpl", "ardupilot")
    assert [s.waits for s in (st[0] for st in ms.steps)] == [[("utc", 12, 0, 0)]] * 9
    assert [s.kind for s in ms.steps[0][:2]] == ["waypoint", "takeoff"]
    r = rm.run(ms, np.random.default_rng(20).uniform(-1.5, -1.0, ms.n))
    assert all(0.0 <= f.depart[0] < 1e-3 and f.missed_gates == 0 for f in r.flights)  # the RTC in ms
    assert all(f.arrive[1] <= t[1] + 1e-9 and f.arrive[1] > t[1] - 0.5 for f, (t, _) in zip(r.flights, rest))
    assert r.min_separation_m >= 2.0


def test_a_take_off_into_a_uav_above_is_not_planned_as_its_own_phase():
    """A UAV on the ground 3 m below another: climbing alone to the 2.5 m take-off altitude would bring them
    0.5 m apart, so the take-off is left to the method's own motion, said in a note, and the plan verifies."""
    starts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 3.0], [10.0, 0.0, 0.0]])
    goals = np.array([[6.0, 0.0, 8.0], [6.0, 4.0, 5.0], [10.0, 0.0, 6.0]])
    pl = f4d.plan([starts, goals], 2.0, method="straight")
    assert pl.report.ok and pl.report.separation.min_distance_m >= 2.0
    assert pl.stages[0].motion.notes[-1] == (
        "take-off and landing not planned as phases of their own: a UAV would climb or descend into another"
    )


def test_a_mission_plan_without_a_margin_is_planned_for_the_firmware_family(tmp_path, capsys):
    # the layered take-off show above, exported for ArduPilot with no start jitter: the plan is made safe for
    # the firmware family the export proves (with or without the jerk limit, speeds and waits as encoded), not
    # for one model -- which left UAVs 24 and 29 within 0.98 m of each other on that family, and the export
    # refused the plan with exit 1
    g = f4d.grid(30, spacing_m=3.0, altitude_m=0.0)
    files = []
    for k, f in enumerate([g, f4d.line(30, spacing_m=3.0, altitude_m=10.0), g]):
        files.append(str(tmp_path / f"f{k}.csv"))
        np.savetxt(files[-1], np.asarray(f), delimiter=",", header="x,y,z", comments="")
    out = tmp_path / "show"
    argv = ["plan", *files, "--safe-distance", "2", "--cost", "distance", "--export", "plan,wpl"]
    assert main([*argv, "--firmware", "ardupilot", "--out", str(out)]) == 0
    said = capsys.readouterr()
    said = said.out + said.err
    assert "planned and verified 30 UAVs" in said and "not for the ardupilot family" not in said
    assert len(list((out / "export" / "ardupilot" / "wpl").glob("uav_*.waypoints"))) == 30


def test_a_mission_plan_without_a_margin_reports_the_family_clearing():
    # the show above, planned for ArduPilot's family at J = 0: the clearing's guard holds and departure delays
    # are the stages' (plan.json, the report), as with a start jitter -- they were flown but read 0
    g = f4d.grid(30, spacing_m=3.0, altitude_m=0.0)
    forms = [g, f4d.line(30, spacing_m=3.0, altitude_m=10.0), g]
    p = f4d.plan(forms, safe_distance_m=2.0, cost="distance", profile="mission", firmware="ardupilot")
    assert p.report.ok
    assert [(s.delayed_uavs, round(s.delay_s, 3), round(s.guard_s, 3)) for s in p.stages] == [
        (26, 2.099, 0.357),
        (28, 3.730, 1.421),
    ]
    assert [round(s.duration_s, 3) for s in p.stages] == [14.873, 18.989]
