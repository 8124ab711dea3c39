"""The windowed (timing envelope) separation bound against an independent oracle: dense sampling of the two
UAVs' plan instants (t_i, t_j) over every window, on small random plans; and against the old crude bound."""

import numpy as np
import pytest

import formation4d as f4d
from formation4d.trajectory import Trajectory, from_timeline
from formation4d.verify import timing_margins
from formation4d.verify.envelope import TimingEnvelope, envelope_separation, start_jitter_envelope


def _sampled_min(traj: Trajectory, lag_lo, lag_hi, dt=0.004, steps=81):
    """Dense-sampled min over t and over every (t_i, t_j) with t_j - t_i in [lag_lo, lag_hi] of |p_i - p_j|,
    pair by pair: (N, N) array (inf on the diagonal). The oracle: sampling only ever overestimates the minimum."""
    t = np.arange(traj.times_s[0] - 1.0, traj.times_s[-1] + 1.0 + lag_hi, dt)
    p = traj.positions_at(t)
    n = traj.n_uavs
    out = np.full((n, n), np.inf)
    for lag in np.linspace(lag_lo, lag_hi, steps):
        q = traj.positions_at(t + lag)  # UAV j at t + lag while UAV i is at t
        r = p[:, None] - q[None, :]
        out = np.minimum(out, np.einsum("ijmk,ijmk->ijm", r, r).min(axis=2))  # squared: the root once, below
    out = np.sqrt(out)
    np.fill_diagonal(out, np.inf)
    return out


def _random_plan(seed, n, jerk=None, planar=True):
    rng = np.random.default_rng(seed)
    forms = []
    for _ in range(3):
        while True:
            pts = rng.uniform(-12, 12, (n, 3))
            pts[:, 2] = 10.0 if planar else rng.uniform(8, 16, n)
            d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(n) * 99
            if d.min() >= 4.0:
                break
        forms.append(pts)
    return f4d.plan(forms, 3.0, cost="distance", jerk_mps3=jerk)


@pytest.mark.parametrize(
    "seed,n,jerk,planar,J", [(11, 5, None, True, 0.5), (12, 6, 4.0, False, 0.3), (13, 5, 4.0, True, 0.8)]
)
def test_bound_is_sound_and_tight_against_dense_sampling(seed, n, jerk, planar, J):
    pl = _random_plan(seed, n, jerk, planar)
    tr = pl.trajectory
    chk = envelope_separation(tr, 3.0, start_jitter_envelope(J), query_m=1e9)
    oracle = _sampled_min(tr, -J, J)
    i, j = chk.pair[0] - 1, chk.pair[1] - 1
    truth = float(oracle.min())
    assert chk.worst_m <= truth + 1e-9  # sound
    # tight: within the stated tolerance, plus what the sampling itself can miss (speeds x half the steps)
    v = 5.0
    assert truth - chk.worst_m <= 0.01 + 2 * v * (0.002 + J / 80)
    assert chk.worst_m <= chk.attained_m + 1e-12 and chk.gap_m <= 0.01 + 1e-9
    assert oracle[i, j] - chk.worst_m <= 0.01 + 2 * v * (0.002 + J / 80)  # the pair named is the worst one
    # the exact nominal check is the J = 0 case of the same bound
    chk0 = envelope_separation(tr, 3.0, start_jitter_envelope(0.0), query_m=1e9)
    nominal = pl.report.separation.min_distance_m
    assert nominal - 0.01 - 1e-9 <= chk0.worst_m <= nominal + 1e-9


def test_per_uav_windows_of_a_general_envelope():
    pl = _random_plan(21, 4, None, True)
    tr = pl.trajectory
    # UAV 1 up to 0.5 s late, the others up to 0.2 s early: t_j - t_i in [0, 0.7] for i = UAV 1
    env = TimingEnvelope(np.zeros(1), np.array([[-0.5], [0.0], [0.0], [0.0]]), np.array([[0.0], [0.2], [0.2], [0.2]]))
    chk = envelope_separation(tr, 3.0, env, query_m=1e9)
    o_first = _sampled_min(tr, 0.0, 0.7)[0, 1:]  # UAV 1 against the others
    o_rest = _sampled_min(tr, -0.2, 0.2)[1:, 1:]  # the others among themselves
    truth = min(float(o_first.min()), float(o_rest.min()))
    assert chk.worst_m <= truth + 1e-9
    assert truth - chk.worst_m <= 0.01 + 2 * 5.0 * (0.002 + 0.7 / 80)


def test_random_start_offsets_never_beat_the_bound():
    sc = f4d.demo_scenario()
    pl = f4d.plan(sc.formations, 5.0, cost="distance")
    chk = envelope_separation(pl.trajectory, 5.0, start_jitter_envelope(0.5))
    rng = np.random.default_rng(5)
    t = np.linspace(-1.0, pl.trajectory.times_s[-1] + 1.5, 8001)
    for _ in range(10):
        off = rng.uniform(0.0, 0.5, pl.n_uavs)
        p = np.stack([pl.trajectory.positions_at(t - o)[k] for k, o in enumerate(off)])
        i, j = np.triu_indices(pl.n_uavs, 1)
        assert np.linalg.norm(p[i] - p[j], axis=2).min() >= chk.worst_m - 1e-9


def _parallel(gap_m=5.0, length_m=50.0, speed=5.0, accel=3.0):
    """Two UAVs flying side by side, ``gap_m`` apart, one shared trapezoid along x."""
    pl = f4d.plan(
        [np.array([[0.0, 0.0, 10.0], [0.0, gap_m, 10.0]]), np.array([[length_m, 0.0, 10.0], [length_m, gap_m, 10.0]])],
        4.0,
        speed_mps=speed,
        accel_mps2=accel,
    )
    return pl.trajectory


def test_parallel_flight_loses_nothing_where_the_crude_bound_loses_half():
    tr = _parallel()
    chk = envelope_separation(tr, 4.0, start_jitter_envelope(0.5), query_m=1e9)
    crude = timing_margins(tr, 4.0, 0.0, 0.5)
    assert chk.ok and chk.worst_m >= 5.0 - 0.01  # side by side: a clock offset only moves one ahead of the other
    assert crude.worst_m <= 5.0 - 2 * 0.25 * 5.0 + 1e-6  # J/2 x 5 m/s lost on each side: 2.5 m
    assert not crude.ok
    assert chk.statement().startswith(
        "holds 4 m for position errors up to 0 m and timing errors up to 0.5 s "
        "(every UAV started up to 0.5 s late, any two up to 0.5 s apart; worst "
        "case 5.000 m, UAV 1 and UAV 2"
    )


def test_one_behind_the_other_fails_with_the_pair_and_window():
    # two UAVs on one line, 5 m apart, 5 m/s: 0.5 s of jitter closes 2.5 m
    tr = from_timeline([0.0, 10.0], np.array([[[0, 0, 10], [50, 0, 10]], [[5, 0, 10], [55, 0, 10]]], float))
    chk = envelope_separation(tr, 4.0, start_jitter_envelope(0.5))
    assert not chk.ok
    assert abs(chk.worst_m - 2.5) <= 0.01 and chk.attained_m >= chk.worst_m
    c = chk.conflicts[0]
    assert c.pair == (1, 2) and c.proven and c.t_from_s < 1.0 and c.t_to_s > 9.0
    assert chk.statement().startswith(
        "does NOT hold 4 m for position errors up to 0 m and timing errors up to "
        "0.5 s (every UAV started up to 0.5 s late, any two up to 0.5 s apart; UAV 1 "
        "and UAV 2 at t = "
    )
    assert chk.statement().endswith("; 1 pair(s) fail)")
    # position errors are subtracted twice
    assert abs(envelope_separation(tr, 2.0, start_jitter_envelope(0.5), 0.25).worst_m - 2.0) <= 0.01


def test_backwards_motion_is_refused():
    tr = from_timeline([0.0, 1.0, 2.0], np.array([[[0, 0, 0], [5, 0, 0], [2, 0, 0]], [[0, 9, 0]] * 3], float))
    # 0 -> 5 -> 2 along x: a reversal is a corner (two legs), fine
    assert envelope_separation(tr, 3.0, start_jitter_envelope(0.5)).ok
    c = np.zeros((1, 1, 4, 3))
    c[0, 0, 1, 0], c[0, 0, 2, 0] = 4.0, -3.0  # x = 4 t - 3 t^2 on [0, 1]: forward then back within one piece
    with pytest.raises(
        ValueError,
        match=r"^envelope: UAV 1 moves backwards along its leg in piece 0 \(t = 0.000 "
        r"to 1.000 s\); the check needs straight legs flown forward$",
    ):
        envelope_separation(Trajectory(np.array([0.0, 1.0]), c), 1.0, start_jitter_envelope(0.1))


def test_a_braking_piece_stretched_past_rest_by_round_off_is_still_forward():
    # the smallest instance once found (departures: a wait rounded to 1e-9 s): a mission phase whose UAV 1 ended
    # its leg 4e-10 s before the phase, its braking piece stretched to the phase's end, stepping back ~1e-9 m.
    # The phase now moves the whole leg (it ends at rest); the stretch is made here by hand
    from formation4d.settings import Limits
    from formation4d.timelaw.smooth import leg_profile, mission_phase

    lim = Limits(safe_distance_m=2.0)
    p0 = np.array([[0.0, 0.0, 10.0], [20.0, 3.0, 10.0]])
    p1 = np.array([[20.0, 0.0, 10.0], [20.0, 3.0, 10.0]])
    leg = leg_profile(p1[0] - p0[0], lim)[0].duration_s
    at_rest = mission_phase(p0, p1, 1.0 + leg + 4e-10, lim, [1.0, 0.0])
    c, h = at_rest.coeffs[0, -1], at_rest.durations_s[-1]
    assert abs((c[1] + 2 * c[2] * h)[0]) < 1e-12  # the phase's leg ends at rest
    times = at_rest.times_s.copy()
    times[-1] += 4e-10
    tr = Trajectory(times, at_rest.coeffs)
    c, h = tr.coeffs[0, -1], tr.durations_s[-1]
    assert (c[1] + 2 * c[2] * h)[0] < -1e-10  # it really ends moving backwards (round-off)
    chk = envelope_separation(tr, 2.0, start_jitter_envelope(0.5), query_m=4.0)  # was: "moves backwards ..."
    assert chk.ok and 3.0 - 0.01 <= chk.worst_m <= 3.0  # UAV 2 stands 3 m from UAV 1's end
    assert chk.worst_m <= float(_sampled_min(tr, -0.5, 0.5).min()) + 1e-9


@pytest.mark.parametrize(
    "args,msg",
    [
        ((np.array([0.0, 0.0]), np.zeros((1, 2)), np.zeros((1, 2))), "expected ascending finite breakpoints"),
        ((np.zeros(1), np.zeros((1, 2)), np.zeros((1, 2))), r"expected \(N, 1\) finite offsets"),
        ((np.zeros(1), np.zeros((1, 1)), -np.ones((1, 1))), "an early bound is before its late bound"),
        ((np.array([0.0, 1.0]), np.array([[0.0, -2.0]]), np.zeros((1, 2))), "the late bound runs backwards in time"),
    ],
)
def test_bad_envelopes_are_refused(args, msg):
    with pytest.raises(ValueError, match=msg):
        TimingEnvelope(*args)


def test_flight_envelope_holds_every_model_of_the_family():
    from formation4d.geometry import point_segment_distance
    from formation4d.verify.envelope import flight_envelope, reachable_polylines

    sc = f4d.demo_scenario()
    shared = f4d.plan(sc.formations, 5.0, cost="distance")
    flights = [
        shared.trajectory,  # the same paths flown three ways: as planned, leg by leg, jerk-limited
        f4d.plan(sc.formations, 5.0, cost="distance", profile="mission").trajectory,
        f4d.plan(sc.formations, 5.0, cost="distance", jerk_mps3=3.0).trajectory,
    ]
    J = 0.3
    env = flight_envelope(shared.trajectory, flights, start_jitter_s=J)
    rng = np.random.default_rng(8)
    n = shared.n_uavs
    t = np.linspace(-0.5, max(f.times_s[-1] for f in flights) + 1.0, 700)
    for f in flights:  # every flight, started up to J late, is inside the envelope's reachable set
        delay = rng.uniform(0.0, J, n)
        uav = np.repeat(np.arange(n), len(t))
        tt = np.tile(t, n)
        flown = np.stack([f.positions_at(t - delay[i])[i] for i in range(n)]).reshape(-1, 3)
        poly = reachable_polylines(shared.trajectory, None, uav, env.late(uav, tt), env.early(uav, tt))
        d = np.min(
            [point_segment_distance(flown, poly[:, k], poly[:, k + 1]) for k in range(poly.shape[1] - 1)]
            if poly.shape[1] > 1
            else [np.linalg.norm(flown - poly[:, 0], axis=1)],
            axis=0,
        )
        assert d.max() <= 1e-4
    chk = envelope_separation(shared.trajectory, 5.0, env)
    sampled = min(float(_sampled_min(f, 0.0, 0.0, dt=0.01, steps=1).min()) for f in flights)
    assert chk.worst_m <= sampled + 1e-9
    with pytest.raises(ValueError, match=r"^flight_envelope: UAV 1 leaves the planned path by "):
        moved = Trajectory(flights[0].times_s, flights[0].coeffs.copy())
        moved.coeffs[0, :, 0, 0] += 1.0
        flight_envelope(shared.trajectory, [moved])


def test_legs_in_blocks_of_uavs_are_the_legs_of_the_whole_fleet(monkeypatch):
    from formation4d.verify import envelope

    traj = _random_plan(5, 9, jerk=8.0, planar=False).trajectory
    whole = envelope._legs(traj)
    monkeypatch.setattr(envelope, "_LEG_ROWS_ELEMENTS", 2 * traj.n_pieces)  # blocks of 2 UAVs
    blocks = envelope._legs(traj)
    assert len(whole.corners_s) >= traj.n_uavs  # every UAV turns: there are corners to compare
    for a, b in zip((whole.ptr, whole.corners_s, whole.radius_m), (blocks.ptr, blocks.corners_s, blocks.radius_m)):
        assert np.array_equal(a, b)
