"""ArduPilot's UTC gates inside the plan (``--firmware ardupilot --start-time``): the gate slack is held at the
formations in the plan, so plan.json, the missions and an independent replay (tests/replay_model.py) share one
timeline; every stage keeps the safe distance for the clocks' spread that applies to it (the GPS clock error
after the gates), and the verifier checks that same per-stage envelope.

Small fleets only (6 UAVs, two stages): the whole module runs in a few seconds.
"""

import json
import math

import numpy as np
import pytest
import replay_model as rm
from fleets import six_uav_forms

import formation4d as f4d
from formation4d.cli import main, plan_files
from formation4d.errors import InputError
from formation4d.export import Origin, write_exports
from formation4d.files import write_outputs
from formation4d.missions.encoder import (
    GATE_MARGIN_S,
    Timing,
    gate_margin_s,
    leg_peaks,
    legs_per_formation,
    rest_points,
)
from formation4d.missions.facts import (
    ARDUPILOT_LOOP_S,
    ARDUPILOT_SNAP_LAG_S,
    GPS_CLOCK_ERROR_S,
    firmware_params,
)
from formation4d.missions.replay import gate_slack
from formation4d.timelaw.profiles import rest_to_rest
from formation4d.trajectory import from_timeline
from formation4d.verify.envelope import envelope_separation, staged_jitter_envelope, start_jitter_envelope

START_S = 12 * 3600.0  # 12:00:00 UTC
JITTER_S = 0.5
ORIGIN = Origin(-35.363261, 149.165230, 584.0)


@pytest.fixture(scope="module")
def gated(tmp_path_factory):
    """A gated plan (mission profile, J = 0.5 s) and its ArduPilot export, written the way `plan` writes them."""
    pl = f4d.plan(
        six_uav_forms(),
        safe_distance_m=4,
        profile="mission",
        start_jitter_s=JITTER_S,
        firmware="ardupilot",
        start_time_utc_s=START_S,
    )
    d = tmp_path_factory.mktemp("gates") / "plan"
    write_outputs(d, plan_files(pl, "gates", ["grid", "circle", "line"]))
    write_exports(d, origin=ORIGIN, formats=("wpl",), firmware="ardupilot")  # start time: the plan's own
    return pl, d


def test_the_gate_slack_is_held_at_the_formations_in_the_plan(gated):
    pl, d = gated
    first, last = pl.stages
    # formation 1: held until the first whole second at least GATE_MARGIN_S after it is formed; the last: no gate
    assert first.gate_at_s == math.ceil(first.end_time_s + GATE_MARGIN_S)
    assert GATE_MARGIN_S <= first.gate_s < GATE_MARGIN_S + 1.0
    assert last.gate_at_s is None and last.gate_s == 0.0
    assert last.start_time_s == first.leaves_at_s == first.gate_at_s  # the next stage leaves at the gate
    # every UAV is at rest on its slot for the whole hold (the trajectory holds it: the view and Skybrush see it)
    t = np.linspace(first.end_time_s, first.gate_at_s, 9)
    slots = pl.formations[1][first.assignment.slot_of_uav]
    assert np.abs(pl.trajectory.positions_at(t) - slots[:, None, :]).max() < 1e-9
    doc = json.loads((d / "plan.json").read_text())
    st = doc["stages"][0]
    assert (st["gate_at_s"], st["leaves_at_s"], doc["stages"][1]["gate_at_s"]) == (first.gate_at_s,) * 2 + (None,)
    assert doc["gates"]["formations"] == [
        {
            "formation": 1,
            "gate_at_s": first.gate_at_s,
            "utc": f"12:00:{int(first.gate_at_s):02d}",
            "slack_s": first.gate_s,
        }
    ]
    assert doc["scenario"]["firmware"] == "ardupilot" and doc["scenario"]["start_time_utc_s"] == START_S


def test_the_encoded_gates_are_plan_json_departures_exactly(gated):
    pl, d = gated
    doc = json.loads((d / "plan.json").read_text())
    departures = [st["gate_at_s"] for st in doc["stages"] if st["gate_at_s"] is not None]
    ms = rm.load(d, "wpl", "ardupilot")
    assert ms.meta["start_time_utc_s"] == START_S and ms.meta["warnings"] == []
    for i, steps in enumerate(ms.steps):  # every UTC NAV_DELAY each mission holds, read back through pymavlink
        utc = rm.utc_gates_s(steps, START_S)
        assert utc == [0.0] + departures, f"UAV {i + 1}: gates {utc}"
    assert ms.meta["formation_departures_s"][1:-1] == departures
    assert ms.meta["formation_arrivals_s"] == pytest.approx(
        [0.0] + [st["end_time_s"] for st in doc["stages"]], abs=1e-9
    )


def test_the_replay_reaches_every_formation_at_plan_json_instants(gated):
    pl, d = gated
    doc = json.loads((d / "plan.json").read_text())
    ms = rm.load(d, "wpl", "ardupilot")
    rng = np.random.default_rng(18)
    forms = [np.asarray(f["slots"], float) for f in doc["scenario"]["formations"]]
    for run in range(5):  # started 1 s to 1.5 s before the start time, up to J apart: the start gate absorbs it
        flights = rm.replay(ms, rng.uniform(0.0, JITTER_S, ms.n) - JITTER_S - 1.0)
        for k, st in enumerate(doc["stages"], start=1):
            slot = forms[k][np.asarray(st["assignment"]["uav_to_slot"]) - 1]
            reach = [min(f.arrive[np.linalg.norm(f.targets - s, axis=1) < 0.01]) for f, s in zip(flights, slot)]
            # the jerk-free replay: within 0.01 s of plan.json's instant (no whole-second shift anywhere)
            assert max(reach) == pytest.approx(st["end_time_s"], abs=0.01), (run, k, max(reach), st["end_time_s"])
        assert rm.min_separation(flights)[0] >= 4.0


def test_every_gate_leaves_the_firmware_model_its_margin(gated):
    pl, _d = gated
    traj = pl.trajectory
    rest = rest_points(traj)
    forms = [0.0] + [s.end_time_s if s.gate_at_s is None else s.gate_at_s for s in pl.stages]
    slack = gate_slack(
        rest,
        leg_peaks(traj, rest),
        firmware_params("ardupilot", pl.limits),
        Timing(tuple(forms), 0.0, START_S, (0.0,) * 3),
    )
    assert slack[1] >= GATE_MARGIN_S - 1e-9  # the S-curve model's latest arrival is a full margin before the gate


def _raised_cosine_leg_s(length_m, v_mps, a_mps2, jerk_mps3, tj_s, dt_s=1e-4):
    """An independent oracle: how long ArduPilot's S-curve takes over a rest-to-rest leg that reaches its speed and
    acceleration (``SCurve::calculate_path``: the jerk ramps as a raised cosine over ``tj``, holds its peak, ramps
    back; the peak lowered to ``a / tj`` where ``jerk tj`` exceeds ``a``), integrated numerically."""
    jp = min(jerk_mps3, a_mps2 / tj_s)
    ramp = jp / 2 * (1 - np.cos(np.pi * np.arange(round(tj_s / dt_s)) * dt_s / tj_s))
    group = np.concatenate([ramp, np.full(round(max(a_mps2 / jp - tj_s, 0.0) / dt_s), jp), ramp[::-1]])
    dv = 2 * np.sum(np.cumsum(group) * dt_s) * dt_s  # speed gained by the ramp up and down of the acceleration
    jerk = np.concatenate([group, np.zeros(round((v_mps - dv) / a_mps2 / dt_s)), -group])
    vel = np.cumsum(np.cumsum(jerk) * dt_s) * dt_s
    speeding_up_m = np.sum(vel) * dt_s
    assert speeding_up_m * 2 < length_m and abs(vel[-1] - v_mps) < 1e-2
    return 2 * len(jerk) * dt_s + (length_m - 2 * speeding_up_m) / vel[-1]


@pytest.mark.parametrize(
    "leg, lag_s",
    [((50.0, 5.0, 3.0, 4.0), 0.301), ((20.0, 5.0, 3.0, 20.0), 0.518), ((10.0, 2.5, 2.0, 20.0), 0.568)],
)
def test_the_snap_lag_bounds_ardupilots_s_curve_behind_the_models(leg, lag_s):
    """ArduPilot's snap-limited S-curve (its defaults: ATC_INPUT_TC 0.15 s, ATC_ACCEL_R/P_MAX 1100 deg/s^2) ends a
    leg later than the constant-jerk S-curve the model flies, by less than ARDUPILOT_SNAP_LAG_S."""
    length, v, a, j = leg
    snap = 0.5 * min(j * math.pi / (2 * 0.15), math.radians(1100.0) * 9.80665)  # AC_WPNav::calc_scurve_jerk_and_snap
    tj = j * math.pi / (2 * snap)
    lag = _raised_cosine_leg_s(length, v, a, j, tj) - rest_to_rest(length, v, a, j).duration_s
    assert lag == pytest.approx(lag_s, abs=2e-3) and 0 < lag < ARDUPILOT_SNAP_LAG_S
    assert ARDUPILOT_SNAP_LAG_S == pytest.approx(0.6675, abs=1e-4)


def test_the_gate_margin_covers_the_clock_the_loop_and_the_snap_lag_of_every_leg():
    assert GATE_MARGIN_S >= GPS_CLOCK_ERROR_S + 2 * ARDUPILOT_LOOP_S + ARDUPILOT_SNAP_LAG_S
    assert gate_margin_s([0, 1, 2, 3]).tolist() == pytest.approx([1.0, 1.0, 1.6675, 2.3349], abs=1e-4)
    forms = six_uav_forms() + [
        six_uav_forms()[0]
    ]  # the paper's layers: three legs (climb, move, descend) before a gate
    pl = f4d.plan(forms, safe_distance_m=4, method="paper", firmware="ardupilot", start_time_utc_s=START_S)
    rest = rest_points(pl.trajectory)
    at = [0.0] + [s.end_time_s if s.gate_at_s is None else s.gate_at_s for s in pl.stages]
    legs = legs_per_formation(rest, at)
    assert legs.tolist() == [0, 1, 3, 3]
    slack = gate_slack(
        rest,
        leg_peaks(pl.trajectory, rest),
        firmware_params("ardupilot", pl.limits),
        Timing(tuple(at), 0.0, START_S, (0.0,) * len(at)),
    )
    assert slack[2] >= gate_margin_s(3) - 1e-9 > GATE_MARGIN_S + 1  # one margin would have gated it at 23 s
    assert [s.gate_at_s for s in pl.stages] == [7.0, 24.0, None]


def test_each_stage_keeps_the_clock_spread_that_applies_to_it(gated):
    pl, d = gated
    assert [s.jitter_s for s in pl.stages] == [GPS_CLOCK_ERROR_S] * 2  # the start gate ends the radio start's J
    m = pl.report.margins
    assert m.ok and m.start_jitter_s == GPS_CLOCK_ERROR_S and "GPS time" in m.label
    doc = json.loads((d / "plan.json").read_text())
    assert [st["timing_jitter_s"] for st in doc["stages"]] == [GPS_CLOCK_ERROR_S] * 2
    assert doc["verification"]["margins"]["start_jitter_s"] == GPS_CLOCK_ERROR_S
    plain = f4d.plan(six_uav_forms(), safe_distance_m=4, profile="mission", start_jitter_s=JITTER_S, firmware="px4")
    assert [s.jitter_s for s in plain.stages] == [JITTER_S] * 2 and plain.stages[0].gate_at_s is None


def _crossing():
    """Two UAVs at rest from 0 s to 12 s, then UAV 1 flies east through the origin at 10 m/s (there at 14 s) and
    UAV 2 north through it 0.5 s later: deconflicted in time only (3.5 m apart at best on the plan's clock)."""
    t = np.array([0.0, 12.0, 13.0, 15.0, 16.0])
    a = np.array([[-20, 0, 10], [-20, 0, 10], [-10, 0, 10], [10, 0, 10], [10, 0, 10]], float)
    b = np.array([[0, -25, 10], [0, -25, 10], [0, -15, 10], [0, 5, 10], [0, 10, 10]], float)
    return from_timeline(t, np.stack([a, b]))


def _dense_min(traj, late_at, t_s):
    """Oracle: min over real t of |p_a(t_a) - p_b(t_b)| for t_a, t_b sampled densely in [late(t), t]."""
    best = math.inf
    for t in t_s:
        u = np.linspace(late_at(t), t, 41)
        p = traj.positions_at(u)
        best = min(best, float(np.linalg.norm(p[0][:, None] - p[1][None], axis=2).min()))
    return best


def test_the_staged_envelope_checks_the_jitter_of_each_stage_against_dense_sampling():
    traj = _crossing()
    before = envelope_separation(traj, 2.0, start_jitter_envelope(JITTER_S))
    env = staged_jitter_envelope([JITTER_S, GPS_CLOCK_ERROR_S], [(10.0, 12.0)], "gated")  # re-set in the hover
    after = envelope_separation(traj, 2.0, env)
    t = np.arange(12.0, 16.0, 0.01)
    oracle_before = _dense_min(traj, lambda x: x - JITTER_S, t)
    oracle_after = _dense_min(traj, lambda x: x - GPS_CLOCK_ERROR_S, t)
    assert not before.ok and before.worst_m <= oracle_before + 1e-9 and oracle_before < 2.0
    assert after.ok and after.worst_m <= oracle_after + 1e-9 and oracle_after >= 2.0
    assert after.start_jitter_s == JITTER_S  # the widest window it holds (before the re-synchronisation)
    # t - J until the latest UAV has arrived in the hover (10.5 s), then ramped to t - 0.05 s at the gate (12 s)
    late = env.late(np.zeros(5, int), np.array([5.0, 10.5, 11.25, 12.0, 14.0]))
    assert late == pytest.approx([4.5, 10.0, 11.25 - (JITTER_S + GPS_CLOCK_ERROR_S) / 2, 11.95, 13.95], abs=1e-12)


def test_a_resynchronisation_too_short_for_the_spread_is_refused():
    with pytest.raises(
        ValueError, match=r"re-synchronisation 1 \(10 s to 10.3 s\) is too short for the clocks' spread 0.5 s -> 0.05 s"
    ):
        staged_jitter_envelope([0.5, 0.05], [(10.0, 10.3)])


def test_start_time_needs_ardupilot_and_the_smooth_time_law(capsys, tmp_path):
    with pytest.raises(InputError, match=r"^--start-time needs --firmware ardupilot: PX4 has no mission item"):
        f4d.Show(firmware="px4", start_time_utc_s=START_S)
    with pytest.raises(
        InputError, match=r"^start_time_utc_s: expected whole seconds after midnight \(0 to 86399\), got 1.5"
    ):
        f4d.Show(firmware="ardupilot", start_time_utc_s=1.5)
    with pytest.raises(InputError, match=r"^--start-time needs the smooth time law"):
        f4d.plan(
            six_uav_forms(),
            4.0,
            accel_mps2=math.inf,
            climb_accel_mps2=math.inf,
            firmware="ardupilot",
            start_time_utc_s=START_S,
        )
    argv = ["demo", "--no-figures", "--out", str(tmp_path / "d"), "--start-time", "12:00:00"]
    assert main(argv) == 2
    assert "--start-time needs --firmware ardupilot" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_a_show_from_the_ground_waits_for_the_start_on_the_ground_then_takes_off(tmp_path):
    """A gated plan whose start formation is on the ground: every mission's first item is the start gate, a
    NAV_DELAY before its NAV_TAKEOFF (ArduPilot: AP_Mission::starts_with_takeoff_cmd skips NAV_DELAYs, so AUTO is
    taken on the ground), the take-off is flown from the start time, and the independent replay reaches every
    formation at plan.json's instants with every gate met."""
    pl = f4d.plan(
        six_uav_forms(start_altitude_m=0.0),
        safe_distance_m=4,
        profile="mission",
        start_jitter_s=JITTER_S,
        firmware="ardupilot",
        start_time_utc_s=START_S,
    )
    d = tmp_path / "plan"
    write_outputs(d, plan_files(pl, "ground-gates", ["grid", "circle", "line"]))
    write_exports(d, origin=ORIGIN, formats=("wpl",), firmware="ardupilot")
    doc = json.loads((d / "plan.json").read_text())
    ms = rm.load(d, "wpl", "ardupilot")
    assert ms.meta["takeoff_uavs"] == [1, 2, 3, 4, 5, 6] and ms.meta["warnings"] == []
    departures = [st["gate_at_s"] for st in doc["stages"] if st["gate_at_s"] is not None]
    for steps in ms.steps:
        assert [s.kind for s in steps[:2]] == ["waypoint", "takeoff"] and steps[0].target[2] == pytest.approx(
            0, abs=1e-5
        )
        assert steps[0].waits == [("utc", 12, 0, 0)]  # waited for on the ground, before the take-off
        utc = rm.utc_gates_s(steps, START_S)
        assert utc == [0.0] + departures
    forms = [np.asarray(f["slots"], float) for f in doc["scenario"]["formations"]]
    rng = np.random.default_rng(180)
    for run in range(3):  # started 1 s to 1.5 s before the start time, up to J apart: on the ground
        flights = rm.replay(ms, rng.uniform(0.0, JITTER_S, ms.n) - JITTER_S - 1.0)
        assert all(f.missed_gates == 0 and 0.0 <= f.depart[0] < 1e-3 for f in flights)
        for k, st in enumerate(doc["stages"], start=1):
            slot = forms[k][np.asarray(st["assignment"]["uav_to_slot"]) - 1]
            reach = [min(f.arrive[np.linalg.norm(f.targets - s, axis=1) < 0.01]) for f, s in zip(flights, slot)]
            assert max(reach) == pytest.approx(st["end_time_s"], abs=0.01), (run, k, max(reach), st["end_time_s"])
        assert rm.min_separation(flights)[0] >= 4.0


def test_a_plan_not_made_for_the_gates_gets_the_margin_of_its_legs():
    """Exported with --start-time, a plan made without the gates gets gate_margin_s of the legs flown to each
    formation (ArduPilot's snap lag per further leg), not a flat second: the paper's layers fly three legs."""
    from formation4d.missions.replay import gate_margins

    forms = six_uav_forms() + [six_uav_forms()[0]]
    pl = f4d.plan(forms, safe_distance_m=4, method="paper", profile="mission")
    rest, fw = rest_points(pl.trajectory), firmware_params("ardupilot", pl.limits)
    peaks = leg_peaks(pl.trajectory, rest)
    at = [0.0] + [s.end_time_s for s in pl.stages]
    need = gate_margin_s(legs_per_formation(rest, at))
    assert need.tolist() == pytest.approx([1.0, 1.0, gate_margin_s(3), gate_margin_s(3)])
    margins = gate_margins(rest, peaks, fw, Timing(tuple(at), 0.0, START_S))
    slack = gate_slack(rest, peaks, fw, Timing(tuple(at), 0.0, START_S, tuple(margins)))
    assert np.all(slack[1:-1] >= need[1:-1] - 1e-9)
    flat = gate_slack(rest, peaks, fw, Timing(tuple(at), 0.0, START_S, (0.0,) + (GATE_MARGIN_S,) * 3))
    assert np.any(flat[1:-1] < need[1:-1] - 1e-9)  # what one second per gate left
