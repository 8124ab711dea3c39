"""The mission profile's departures (formation4d.timelaw.departures): where what the firmware flies is unsafe,
a UAV waits at its leg's start; checked against dense sampling, an oracle independent of the exact verifier."""

from __future__ import annotations

import numpy as np

from formation4d.settings import Limits
from formation4d.timelaw.departures import choose_departures
from formation4d.timelaw.smooth import smooth_stage

# A flies 20 m along y = 0; B's short leg ends 1.5 m from A's line, at the x that A passes halfway through
STARTS = np.array([[0.0, 0.0, 10.0], [10.0, 5.0, 10.0]])
GOALS = np.array([[20.0, 0.0, 10.0], [10.0, 1.5, 10.0]])
LIMITS = Limits(safe_distance_m=2.0)


def _dense_min(traj, step_s: float = 0.002) -> float:
    t = np.arange(traj.times_s[0], traj.times_s[-1] + step_s, step_s)
    p = traj.positions_at(t)
    return float(np.linalg.norm(p[0] - p[1], axis=1).min())


def test_a_short_leg_that_would_wait_where_another_passes_leaves_later():
    times, pos = np.array([0.0, 1.0]), np.stack([STARTS, GOALS], axis=1)
    early, _ = smooth_stage(times, pos, LIMITS, None, "mission")
    assert _dense_min(early) < 1.6  # leaving at once, B waits 1.5 m from A's line before A passes
    dep = choose_departures(times, pos, LIMITS, None, 2.0)
    assert dep.ok and dep.moved == 1 and dep.waits_s[0, 0] == 0.0 and dep.waits_s[0, 1] > 0
    assert dep.lengthened_s == 0.0  # within B's slack: the phase lasts as long as A's leg
    late, _ = smooth_stage(times, pos, LIMITS, None, "mission", departures=dep.waits_s)
    assert late.duration_s == early.duration_s
    assert _dense_min(late) >= 2.0 - 1e-6
    # B's leg is still the same rest-to-rest leg at the limits, started later
    w = float(dep.waits_s[0, 1])
    t = np.linspace(0.0, early.duration_s - w, 401)
    assert np.abs(late.positions_at(t + w)[1] - early.positions_at(t)[1]).max() < 1e-9


def test_a_leg_waiting_its_slack_rounded_to_the_nanosecond_stops_at_rest_at_the_phase_end():
    # the departure search rounds waits to 1e-9 s: B waiting its whole slack then arrives within a nanosecond of
    # the phase end; its leg is moved to end there, so it stops at rest and the missions keep the corner (a
    # moved last breakpoint alone left B arriving at about 2e-9 m/s: rest_points, at 1e-9 m/s, missed it, and
    # the firmware family flew past the corner -- "flight_envelope: UAV 100 leaves the planned path by 15.6 m")
    from formation4d.missions.encoder import rest_points

    times, pos = np.array([0.0, 1.0]), np.stack([STARTS, GOALS], axis=1)
    early, _ = smooth_stage(times, pos, LIMITS, None, "mission")
    b_leg = float(np.diff(rest_points(early)[1][0])[0])  # B leaves at once: its leg's duration
    slack = early.duration_s - b_leg
    for delta_s in (-4.9e-10, 4.9e-10):
        waits = np.array([[0.0, slack + delta_s]])
        late, _ = smooth_stage(times, pos, LIMITS, None, "mission", departures=waits)
        assert late.duration_s == early.duration_s
        v_end = np.linalg.norm(late.derivative_at(np.array([late.times_s[-1]]), 1)[1, 0])
        assert v_end <= 1e-12
        t, p = rest_points(late)[1]
        assert np.allclose(t, [0.0, slack, early.duration_s], atol=1e-8)
        assert np.allclose(p[-1], GOALS[1], atol=1e-12)


def test_a_mission_phase_in_which_nobody_moves_is_a_hover_of_its_duration():
    from formation4d.timelaw.smooth import mission_phase

    tr = mission_phase(STARTS, STARTS, 2.0, LIMITS)
    assert tr.duration_s == 2.0 and np.abs(tr.positions_at([0.0, 1.0, 2.0]) - STARTS[:, None]).max() == 0.0


def test_a_pair_no_departures_keep_safe_is_kept_apart_by_its_layers(monkeypatch):
    # formation_set(300, 9506)'s stage 1 follower (UAVs 266, 267): the leader waiting its slack lets the follower,
    # at its own limits, run into it (0.63 m at a 3 m safe distance). A time law that leaves it so (here: the
    # departures forced to that) makes the plan keep the pair apart in space -- another layer -- and plan again.
    import dataclasses
    import importlib

    import pytest

    import formation4d as f4d
    from formation4d.errors import UnsafePlanError
    from formation4d.timelaw import clearance
    from formation4d.timelaw import departures as dep_module

    plan_module = importlib.import_module("formation4d.plan")  # the module, not the function the package exports

    # (a third UAV far away flies a longer leg: the phase lasts longer than the leader's leg, which has slack)
    starts = np.array([[25.55, 34.07, 10.0], [31.23, 34.07, 10.0], [100.0, 0.0, 10.0]])
    goals = np.array([[7.13, 33.12, 27.6], [7.97, 32.57, 7.87], [100.0, 80.0, 10.0]])

    def leader_waits(times_s, positions_m, limits, phase_breaks, safe, window_s=0.0, family=()):
        dep = choose_departures(times_s, positions_m, limits, phase_breaks, safe, window_s, family)
        waits = dep.waits_s.copy()
        for q, (duration_s, _a, _b, legs) in enumerate(
            dep_module.mission_phases(times_s, positions_m, limits, phase_breaks)
        ):
            waits[q, 0] = max(duration_s - legs[0], 0.0) if legs[0] > 0 else 0.0
        return dataclasses.replace(dep, waits_s=waits)

    monkeypatch.setattr(plan_module, "choose_departures", leader_waits)
    # and no delay that the time law's clearing (for the firmware family, at J = 0 too) could give the follower
    monkeypatch.setattr(clearance, "MAX_DELAY_STEPS", 0)
    monkeypatch.setattr(clearance, "_slack_s", lambda traj, a, b: np.zeros(traj.n_uavs))
    monkeypatch.setattr(plan_module, "_lift_cost_s", lambda limits, windows: np.zeros(len(windows)))
    monkeypatch.setattr(plan_module, "APART_ROUNDS", 0)
    with pytest.raises(UnsafePlanError, match=r"UAV 1 and UAV 2 come within 0\.63\d m"):
        f4d.plan([starts, goals], 3.0, profile="mission")
    monkeypatch.setattr(plan_module, "APART_ROUNDS", 3)
    pl = f4d.plan([starts, goals], 3.0, profile="mission")
    assert pl.report.ok and pl.report.separation.min_distance_m >= 3.0
    assert sorted(np.abs(pl.stages[0].rising).tolist()) == [0, 0, 1]
    assert any("left 1 pair(s) unsafe (e.g. UAVs 1 and 2): their layers keep them apart" in n for n in pl.notes)
    assert _dense_min(pl.trajectory) >= 3.0 - 1e-6


def _follow_setup(monkeypatch):
    """Departures all at once, the layering's band for the clocks off: a follower's safety is the time law's."""
    import dataclasses
    import importlib

    plan_module = importlib.import_module("formation4d.plan")
    layers_module = importlib.import_module("formation4d.avoidance.layers")

    def leave_at_once(times_s, positions_m, limits, phase_breaks, safe, window_s=0.0, family=()):
        dep = choose_departures(times_s, positions_m, limits, phase_breaks, safe, window_s, family)
        return dataclasses.replace(dep, waits_s=np.zeros_like(dep.waits_s))

    monkeypatch.setattr(plan_module, "choose_departures", leave_at_once)
    monkeypatch.setattr(layers_module, "transit_band", lambda *a, **k: None)
    return plan_module


def test_a_pair_no_delay_clears_is_named_by_the_time_law_and_kept_apart(monkeypatch):
    # a follower 4.5 m behind its leader on one line, at a 3 m safe distance and 0.5 s of start jitter: started
    # 0.5 s before it, it comes within 2 m. With no departures chosen and no delay allowed (MAX_DELAY_STEPS = 0)
    # the time law gives up on the pair; the plan names it and keeps it apart in space. (The layering kept clear
    # for the clocks' band would lift the follower by itself: the band is switched off.)
    import pytest

    import formation4d as f4d
    from formation4d.errors import UnsafePlanError
    from formation4d.timelaw import clearance

    plan_module = _follow_setup(monkeypatch)
    starts = np.array([[0.0, 0.0, 10.0], [-4.5, 0.0, 10.0]])
    goals = np.array([[30.0, 0.0, 10.0], [25.5, 0.0, 10.0]])
    monkeypatch.setattr(clearance, "MAX_DELAY_STEPS", 0)
    monkeypatch.setattr(plan_module, "_lift_cost_s", lambda limits, windows: np.zeros(len(windows)))
    monkeypatch.setattr(plan_module, "APART_ROUNDS", 0)
    with pytest.raises(UnsafePlanError) as err:
        f4d.plan([starts, goals], 3.0, profile="mission", start_jitter_s=0.5, firmware="px4")
    assert err.value.plan.unsafe_pairs == ((1, 0, 1),)
    monkeypatch.setattr(plan_module, "APART_ROUNDS", 3)
    pl = f4d.plan([starts, goals], 3.0, profile="mission", start_jitter_s=0.5, firmware="px4")
    assert pl.report.ok and pl.unsafe_pairs == ()
    assert sorted(np.abs(pl.stages[0].rising).tolist()) == [0, 1]
    assert any("left 1 pair(s) unsafe (e.g. UAVs 1 and 2)" in n for n in pl.notes)
    # the duration without the margin is the plan's before anything was kept apart for it: the lift is its cost
    assert pl.stages[0].unmargined_s < pl.stages[0].duration_s - 2.0


def test_a_mission_phase_delays_a_departure_as_long_as_a_lift_would_cost_before_lifting(monkeypatch):
    # the follower of the test above, with no delay of the time law's own bound (MAX_DELAY_STEPS x J = 0): the
    # mission phase may still delay it up to what keeping it apart would cost (a one-layer climb and descent),
    # and that clears it -- nobody climbs, no re-planning
    import formation4d as f4d
    from formation4d.timelaw import clearance

    plan_module = _follow_setup(monkeypatch)
    monkeypatch.setattr(clearance, "MAX_DELAY_STEPS", 0)
    monkeypatch.setattr(plan_module, "MAX_DELAY_STEPS", 0)
    starts = np.array([[0.0, 0.0, 10.0], [-4.5, 0.0, 10.0]])
    goals = np.array([[30.0, 0.0, 10.0], [25.5, 0.0, 10.0]])
    pl = f4d.plan([starts, goals], 3.0, profile="mission", start_jitter_s=0.5, firmware="px4")
    lift_s = float(plan_module._lift_cost_s(pl.limits, [0.5])[0])
    assert lift_s > 1.5  # more than the time law's bound at J = 0.5 s (3 x J)
    assert pl.report.ok and np.all(pl.stages[0].rising == 0)
    assert 0.0 < pl.stages[0].delay_s <= lift_s
    assert not any("unsafe" in n for n in pl.notes)


def test_only_the_stage_the_time_law_gave_up_on_is_kept_apart(monkeypatch):
    # three UAVs in a line, 3.1 m and then 4.5 m apart, fly 30 m along it, twice. Stage 1 may delay nobody (its
    # pairs are given up: kept apart in space); stage 2 may, and clears its followers in two rounds: the first
    # follower's delay (about J) brings the second onto it -- within 3 m even with every clock right -- and the
    # next round delays that one too. The time law goes on clearing stage 2 after giving stage 1 up, so stage 2
    # flies level with its delays and only stage 1 climbs. (Stopping at the first given-up pair left stage 2
    # half-cleared, unsafe without any jitter, and that stage was kept apart too.)
    import formation4d as f4d

    plan_module = _follow_setup(monkeypatch)
    monkeypatch.setattr(plan_module, "_lift_cost_s", lambda limits, windows: np.array([0.0, 10.0])[: len(windows)])
    line = np.array([[0.0, 0.0, 10.0], [-3.1, 0.0, 10.0], [-7.6, 0.0, 10.0]])
    along = np.array([30.0, 0.0, 0.0])
    pl = f4d.plan([line, line + along, line + 2 * along], 3.0, profile="mission", start_jitter_s=0.5, firmware="px4")
    assert pl.report.ok and pl.unsafe_pairs == ()
    t = np.arange(0.0, pl.duration_s, 0.002)
    p = pl.trajectory.positions_at(t)  # every clock right: dense sampling, not the verifier
    assert min(np.linalg.norm(p[a] - p[b], axis=1).min() for a, b in ((0, 1), (0, 2), (1, 2))) >= 3.0 - 1e-6
    assert np.count_nonzero(pl.stages[0].rising) >= 1
    assert np.all(pl.stages[1].rising == 0) and pl.stages[1].delayed_uavs >= 2
    assert any(n.startswith("stage 1: the time law left") for n in pl.notes)
    assert not any(n.startswith("stage 2: the time law left") for n in pl.notes)


def test_a_uavs_slack_in_a_phase_is_the_time_from_its_coming_to_rest_to_the_phase_end():
    # what a delay may use for free (formation4d.timelaw.clearance._slack_s): A's 20 m leg sets the phase, B's
    # 3.5 m leg is done early; waiting at its start instead, B has none left; a UAV that stays has all of it
    from formation4d.timelaw.clearance import _slack_s
    from formation4d.timelaw.profiles import rest_to_rest_time
    from formation4d.timelaw.smooth import leg_profile, mission_phase

    starts = np.vstack([STARTS, [[50.0, 50.0, 10.0]]])
    goals = np.vstack([GOALS, [[50.0, 50.0, 10.0]]])
    tr = mission_phase(starts, goals, 0.0, LIMITS)
    T = tr.duration_s
    b_leg = float(leg_profile(GOALS[1] - STARTS[1], LIMITS)[0].duration_s)
    assert b_leg == float(rest_to_rest_time(3.5, LIMITS.speed_mps, LIMITS.accel_mps2))  # level: the plain limits
    assert np.allclose(_slack_s(tr, 0.0, T), [0.0, T - b_leg, T], atol=1e-9)
    waited = mission_phase(starts, goals, 0.0, LIMITS, waits_s=np.array([0.0, T - b_leg, 0.0]))
    assert waited.duration_s == T and np.allclose(_slack_s(waited, 0.0, T), [0.0, 0.0, T], atol=1e-9)
