"""The departure search's exact repair over a failing cluster (formation4d.timelaw.departures): a stage where no
single UAV's move (nor two neighbours' at once) clears a pair, but a cascade of waits over a cluster does; and the
shifted pair bound it judges with (formation4d.verify.envelope.shifted_pair_bounds) against envelope_separation.
"""

from __future__ import annotations

import numpy as np
import pytest

from formation4d.settings import Limits
from formation4d.timelaw import departures
from formation4d.timelaw.departures import choose_departures
from formation4d.timelaw.smooth import mission_phase
from formation4d.verify.envelope import (
    FAMILY_STEP_S,
    ShiftedPairs,
    envelope_separation,
    flight_envelope,
    shifted_pair_bounds,
)

# stage 2 of the dev set formation_set(10, 9401, planar) (benchmarks/timing.py) as the ArduPilot plan with
# --start-time gives it to the departure search: one phase, d = 5 m, clocks up to 0.05 s apart (GPS time), the
# legs flown with or without a 20 m/s^3 jerk limit
LEGS = np.array(
    [
        [[-5.19485, 2.58387, 10.0], [12.234081, 27.932248, 10.0]],
        [[8.760141, -13.945504, 10.0], [12.659191, 14.719267, 10.0]],
        [[22.715131, -30.474879, 10.0], [13.084302, 1.506287, 10.0]],
        [[29.692626, -38.739566, 10.0], [13.509412, -11.706694, 10.0]],
        [[-19.14984, 19.113245, 10.0], [-4.611252, 17.470278, 10.0]],
        [[-12.172345, 10.848558, 10.0], [3.811415, 22.701263, 10.0]],
        [[1.782646, -5.680817, 10.0], [-9.801252, 0.769974, 10.0]],
        [[15.737636, -22.210191, 10.0], [1.85408, -5.46836, 10.0]],
        [[-33.10483, 35.642619, 10.0], [-21.456584, 7.008308, 10.0]],
        [[-26.127335, 27.377932, 10.0], [-13.033918, 12.239293, 10.0]],
    ]
)
LIMITS = Limits(safe_distance_m=5.0, climb_speed_mps=2.5, accel_mps2=3.0, climb_accel_mps2=2.0)
FAMILY = (Limits(safe_distance_m=5.0, climb_speed_mps=2.5, accel_mps2=3.0, climb_accel_mps2=2.0, jerk_mps3=20.0),)
J = 0.05
TIMES = np.array([0.0, 6.679963473477973])


def _sampled_min(waits, offsets=(0.0, J / 2, J), step_s=0.005) -> float:
    """The oracle: every pair flown by both models, each UAV started at each of ``offsets`` late, sampled densely
    (independent of the envelope bound)."""
    dur = max(departures.mission_phases(TIMES, LEGS, LIMITS, None)[0][0], float((waits).max()) + 10.0)
    worst = np.inf
    flights = [mission_phase(LEGS[:, 0], LEGS[:, 1], dur, lim, waits) for lim in (LIMITS, *FAMILY)]
    t = np.arange(-J, flights[0].duration_s + J, step_s)
    pos = np.stack([f.positions_at(np.clip(t - o, 0.0, f.duration_s)) for f in flights for o in offsets])
    n = len(LEGS)
    for i in range(n):
        for j in range(i + 1, n):
            d = np.linalg.norm(pos[:, None, i] - pos[None, :, j], axis=-1)  # every timing of i against j's
            worst = min(worst, float(d.min()))
    return worst


def test_a_cascade_of_waits_clears_what_single_moves_cannot(monkeypatch):
    dep = choose_departures(TIMES, LEGS, LIMITS, None, 5.0, J, FAMILY)
    assert dep.ok, dep.failure
    assert dep.moved >= 3  # a chain of UAVs leaves later, each behind the one it must let pass
    assert _sampled_min(dep.waits_s[0]) >= 5.0 - 1e-6
    # without the exact search the moves stall on one pair (the min-conflicts plateau of issue 18's #9401)
    monkeypatch.setattr(departures, "CLUSTER_CAPS_S", ())
    stuck = choose_departures(TIMES, LEGS, LIMITS, None, 5.0, J, FAMILY)
    assert not stuck.ok and "1 pair(s) fail" in stuck.failure


@pytest.mark.parametrize("shift_s", [0.0, 1.3])
def test_shifted_pair_bounds_is_envelope_separation_for_one_pair(shift_s):
    i, j = 0, 5  # a crossing pair that fails leaving at once
    sub = mission_phase(LEGS[[i, j], 0], LEGS[[i, j], 1], 8.4, LIMITS, np.zeros(2))
    flights = [sub, mission_phase(LEGS[[i, j], 0], LEGS[[i, j], 1], 8.4, FAMILY[0], np.zeros(2))]
    env = flight_envelope(sub, flights, J, dt_s=FAMILY_STEP_S)
    ref = envelope_separation(sub, 5.0, env, tolerance_m=np.inf, min_width_s=0.01)
    ta, tb = env.real_span(float(sub.times_s[0]), float(sub.times_s[-1]))
    ok, worst, reached = shifted_pair_bounds(
        sub, 5.0, env, ShiftedPairs([0], [1], [shift_s], [shift_s], [ta + shift_s], [tb + shift_s]), ref_refine(env)
    )
    assert not ok[0] and not ref.ok  # leaving at once it fails, by either check
    assert worst[0] <= reached[0] < 5.0  # a distance below d really reached, the bound below it
    assert worst[0] <= ref.attained_m + 1e-9
    # a wait that lets UAV 1 pass first clears it, and the bound agrees with the waited trajectory's own check
    w = 3.0
    late = mission_phase(LEGS[[i, j], 0], LEGS[[i, j], 1], 8.4, LIMITS, np.array([0.0, w]))
    fl = [late, mission_phase(LEGS[[i, j], 0], LEGS[[i, j], 1], 8.4, FAMILY[0], np.array([0.0, w]))]
    own = envelope_separation(
        late, 5.0, flight_envelope(late, fl, J, dt_s=FAMILY_STEP_S), tolerance_m=0.01, query_m=50.0
    )
    ok, worst, _ = shifted_pair_bounds(
        sub, 5.0, env, ShiftedPairs([0], [1], [0.0], [w], [ta], [tb + w]), ref_refine(env)
    )
    assert bool(ok[0]) and own.ok
    assert 5.0 <= worst[0] <= own.attained_m + 1e-9  # sound (not refined further once it holds)


def test_shifted_pair_bounds_of_empty_spans_hold_with_infinite_distances():
    sub = mission_phase(LEGS[[0, 5], 0], LEGS[[0, 5], 1], 8.4, LIMITS, np.zeros(2))
    env = flight_envelope(sub, [sub], J, dt_s=FAMILY_STEP_S)
    ok, worst, reached = shifted_pair_bounds(sub, 5.0, env, ShiftedPairs([0], [1], [0.0], [0.0], [2.0], [2.0]))
    assert ok.tolist() == [True] and worst.tolist() == [np.inf] and reached.tolist() == [np.inf]


def ref_refine(env):
    from formation4d.verify.envelope import Refinement

    return Refinement(tolerance_m=np.inf, min_width_s=0.01)
