"""Timing margins planned cheap first: the layers' band test against sampling, guard holds, and plans that keep
a start jitter (replayed with random offsets) at a cost that plan.json and the report state."""

import json

import numpy as np
import pytest

import formation4d as f4d
from formation4d.avoidance.clearance import PairTracks, band_clearance, transit_band, windowed_layer_clearance
from formation4d.cli import main
from formation4d.settings import Limits
from formation4d.timelaw import rest_to_rest
from formation4d.timelaw.clearance import delay_phases, hold_at_rests, margin_cost, phase_peak_speeds
from formation4d.timelaw.smooth import phase_limits, smooth_stage
from formation4d.trajectory import per_uav_segments
from formation4d.verify.envelope import EnvelopeCheck, envelope_separation, start_jitter_envelope


def _inside(poly, pts, tol=0.0):
    ok = np.ones(len(pts), bool)
    for k in range(len(poly)):
        (xa, ya), (xb, yb) = poly[k], poly[(k + 1) % len(poly)]
        ok &= (xb - xa) * (pts[:, 1] - ya) - (yb - ya) * (pts[:, 0] - xa) >= -tol
    return ok


def test_band_clearance_is_the_polygon_minimum():
    rng = np.random.default_rng(3)
    poly = np.array([[0, 0], [0.2, 0], [1, 0.8], [1, 1], [0.8, 1], [0, 0.2]], float)
    C, U, W = rng.normal(0, 4, (3, 200, 3))
    got = band_clearance(C, U, W, poly)
    g = np.linspace(0, 1, 201)
    X, Y = np.meshgrid(g, g)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    pts = pts[_inside(poly, pts, 1e-12)]
    d = np.linalg.norm(C[:, None] + pts[None, :, :1] * U[:, None] - pts[None, :, 1:] * W[:, None], axis=2).min(1)
    assert np.all(got <= d + 1e-9)  # exact minimum: never above a sampled point
    assert np.all(d - got <= 0.005 * (np.linalg.norm(U, axis=1) + np.linalg.norm(W, axis=1)) + 1e-9)
    assert np.allclose(
        band_clearance(C, U, W, None),  # None: the synchronized diagonal
        np.linalg.norm(C[:, None] + g[None, :, None] * (U - W)[:, None], axis=2).min(1),
        atol=1e-3,
    )


def test_transit_band_holds_the_progress_pairs_of_clocks_apart():
    lim = Limits(3.0, 5.0, 2.5)
    starts = np.array([[0.0, 0, 10], [5.0, 0, 10]])
    goals = np.array([[30.0, 0, 10], [35.0, 4, 10]])
    J = 0.5
    poly = transit_band(starts, goals, lim, J)
    prof = rest_to_rest(1.0, *phase_limits(goals - starts, lim))
    t = np.linspace(-1, prof.duration_s + 1, 3001)
    lag = np.linspace(-J, J, 41)
    pairs = np.stack([np.column_stack([prof.at(t), prof.at(t + g)]) for g in lag]).reshape(-1, 2)
    # inside the polygon up to its chords' error (24 samples per edge)
    assert _inside(poly, pairs, 2e-3).all()
    assert 0.0 < poly[:, 1].max() - poly[:, 0].min()
    wide = pairs[:, 1] - pairs[:, 0]
    assert abs((poly[:, 1] - poly[:, 0]).max() - wide.max()) <= 2e-3  # as wide as the clocks make it
    assert transit_band(starts, goals, lim, 0.0) is None


def test_followers_on_one_line_need_a_layer_under_the_band():
    # two UAVs 5 m apart on one line at 5 m/s: synchronized they keep 5 m, with 0.5 s of jitter ~2.5 m less
    s = np.array([[0.0, 0, 10], [5.0, 0, 10]])
    g = s + [40.0, 0, 0]
    lim = Limits(4.0, 5.0, 2.5)
    band = transit_band(s, g, lim, 0.5)
    tracks = PairTracks(s[:1], g[:1], s[1:], g[1:])
    same = windowed_layer_clearance(tracks, 0, 0, 4.0, band)
    apart = windowed_layer_clearance(tracks, 1, 0, 4.0, band)
    assert same[0] < 4.0 <= 5.0 - 1e-9 and apart[0] >= 4.0  # a layer apart the follower is clear
    motion = f4d.avoidance.layers(s, g, lim, window_s=0.5)
    assert sorted(motion.rising.tolist()) == [0, 1]
    assert f4d.avoidance.layers(s, g, lim).rising.tolist() == [0, 0]  # the exact test alone: no lift


def test_guard_holds_are_hovers_inserted_at_rest_instants():
    lim = Limits(3.0, 5.0, 2.5)
    t = np.array([0.0, 2.0, 4.0])
    pos = np.array([[[0, 0, 10], [10, 0, 10], [10, 10, 10]], [[0, 5, 10], [10, 5, 10], [10, 15, 10]]], float)
    tr, rest = smooth_stage(t, pos, lim)
    tr2, rest2, phase_of = hold_at_rests(tr, rest, {1: 0.4})
    assert phase_of == (0, None, 1)
    assert np.allclose(rest2, [rest[0], rest[1], rest[1] + 0.4, rest[2] + 0.4])
    assert abs(tr2.duration_s - tr.duration_s - 0.4) <= 1e-12
    probe = np.linspace(0, tr.duration_s, 97)
    later = np.where(probe > rest[1], probe + 0.4, probe)
    assert np.allclose(tr2.positions_at(later), tr.positions_at(probe), atol=1e-12)
    assert np.allclose(tr2.positions_at([rest[1] + 0.2])[:, 0], pos[:, 1])  # hovering at the corner
    assert np.allclose(phase_peak_speeds(tr2, rest2)[1], 0.0)


def _replayed_min(traj, J, runs, seed, dt=0.01):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, traj.times_s[-1] + J + dt, dt)
    worst = np.inf
    i, j = np.triu_indices(traj.n_uavs, 1)
    for _ in range(runs):
        off = rng.uniform(0.0, J, traj.n_uavs)
        p = np.stack([traj.positions_at(t - o)[k] for k, o in enumerate(off)])
        worst = min(worst, float(np.linalg.norm(p[i] - p[j], axis=2).min()))
    return worst


def _followers():
    """Ten UAVs in two columns that fly along their own columns: followers on one line, time-deconflicted."""
    start = np.array([[x, y, 10.0] for y in (0.0, 12.0) for x in np.arange(5) * 6.0])
    return [start, start + [40.0, 3.0, 0.0]]


def test_plans_keep_a_start_jitter_at_a_stated_cost(tmp_path, capsys):
    forms = _followers()
    base = f4d.plan(forms, 5.0)
    pl = f4d.plan(forms, 5.0, start_jitter_s=0.5)
    m = pl.report.margins
    assert isinstance(m, EnvelopeCheck) and m.ok and m.worst_m >= 5.0 - 1e-6
    assert not envelope_separation(base.trajectory, 5.0, start_jitter_envelope(0.5)).ok
    assert _replayed_min(pl.trajectory, 0.5, 10, 4) >= 5.0  # an independent replay keeps d
    s = pl.stages[0]
    # followers kept apart by their order, not by a layer or a crawl: the front UAV of each column leaves first,
    # each follower J/8 steps later (the smallest delay that keeps d for every lag), nothing slowed, full speed
    assert s.layers_used == 1 and s.slowed_phases == 0 and s.guard_s == 0.0
    assert s.delayed_uavs == 8 and s.delay_s == pytest.approx(1.25, abs=1e-12)
    assert pl.duration_s == pytest.approx(base.duration_s + 1.25, abs=1e-9)

    def departs(t, p):  # the instant a UAV starts moving, from its corner waypoints
        return t[int(np.flatnonzero(np.abs(np.diff(p, axis=0)).max(axis=1) > 0)[0])]

    for col in (range(0, 5), range(5, 10)):
        dep = [departs(*pl.corners[i]) for i in col]
        assert np.allclose(dep, [1.25, 0.9375, 0.625, 0.3125, 0.0], atol=1e-9)
    assert pl.report.speeds.max_speed_mps == pytest.approx(5.0)
    assert s.unmargined_s == pytest.approx(base.stages[0].duration_s, abs=1e-9)
    w, wo, text = margin_cost(pl.stages)
    assert w == pytest.approx(pl.stages[0].duration_s) and wo == pytest.approx(base.duration_s)
    assert text.startswith(f"{w - wo:.2f} s of flight for the timing margin: {w:.2f} s with it, {wo:.2f} s without")
    # the command says it, and plan.json holds it per stage and in the margins
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    for path, f in ((a, forms[0]), (b, forms[1])):
        path.write_text("x,y,z\n" + "".join(f"{x},{y},{z}\n" for x, y, z in f))
    out = tmp_path / "out"
    assert main(["plan", str(a), str(b), "--safe-distance", "5", "--start-jitter-s", "0.5", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"margin cost: {w - wo:.2f} s of flight for the timing margin: " in printed
    doc = json.loads((out / "plan.json").read_text())
    tm = doc["stages"][0]["timing_margin"]
    assert tm["duration_without_s"] == pytest.approx(base.stages[0].duration_s, abs=1e-9)
    assert tm["duration_with_s"] == pytest.approx(doc["stages"][0]["duration_s"])
    assert tm["departure_delays_s"] == pytest.approx(1.25, abs=1e-12) and tm["delayed_departures"] == 8
    assert doc["verification"]["margins"]["makespan_without_s"] == pytest.approx(base.duration_s, abs=1e-9)
    assert doc["verification"]["margins"]["holds"] is True
    assert main(["plan", str(a), str(b), "--safe-distance", "5", "--out", str(tmp_path / "o2")]) == 0
    doc2 = json.loads((tmp_path / "o2" / "plan.json").read_text())
    assert doc2["stages"][0]["timing_margin"] is None and doc2["verification"]["margins"] is None


def test_a_departure_delay_keeps_a_follower_behind_for_every_lag():
    # UAV 1 follows UAV 2 at 5 m on one line at 5 m/s, d = 4: synchronized it keeps 5 m, but up to 0.5 s ahead of
    # its clock it closes to 5 - 5 x 0.5 = 2.5 m. Waiting delta at its start it is at most 0.5 - delta ahead:
    # 5 - 5 (0.5 - delta) m, so 0.25 s is too little (3.75 m) and 0.35 s enough (4.25 m), by the exact bound.
    s = np.array([[0.0, 0, 10], [5.0, 0, 10]])
    lim = Limits(4.0, 5.0, 2.5)
    tr, rest = smooth_stage(np.array([0.0, 8.0]), np.stack([s, s + [40.0, 0, 0]], axis=1), lim)
    env = start_jitter_envelope(0.5)
    assert envelope_separation(tr, 4.0, env).attained_m == pytest.approx(2.5, abs=1e-6)
    for delay, reached, ok in ((0.25, 3.75, False), (0.35, 4.25, True)):
        tr2, rest2, own = delay_phases(tr, rest, (0,), {0: np.array([delay, 0.0])})
        assert np.allclose(rest2, [0.0, rest[1] + delay]) and tr2.duration_s == pytest.approx(tr.duration_s + delay)
        probe = np.linspace(0.0, rest[1], 53)
        assert np.allclose(tr2.positions_at(probe + delay)[0], tr.positions_at(probe)[0], atol=1e-12)  # same leg
        assert np.allclose(tr2.positions_at(probe)[1], tr.positions_at(probe)[1], atol=1e-12)  # the other on time
        assert np.allclose(tr2.positions_at([rest[1] + delay / 2])[1, 0], s[1] + [40.0, 0, 0])  # then waits
        assert np.allclose(own[0], [delay]) and np.allclose(own[1], [rest[1]])  # each UAV's own rest points
        c = envelope_separation(tr2, 4.0, env)
        assert c.ok is ok and c.attained_m == pytest.approx(reached, abs=1e-6) and c.worst_m <= c.attained_m
        # a focused re-check sees the same for the delayed UAV's pairs, and nothing outside its focus
        f = envelope_separation(tr2, 4.0, env, focus=([0], [(0.0, 3.0)]))
        assert f.ok is ok and f.attained_m == pytest.approx(reached, abs=1e-6)
        assert envelope_separation(tr2, 4.0, env, focus=([], None)).ok


def test_delays_of_many_uavs_move_each_uavs_own_pieces_only():
    # eight UAVs' mission legs of different lengths, each delayed differently: by definition UAV i is at its
    # undelayed position at clip(t - d_i, 0, T) (dense sampling, an oracle independent of the pieces), and the
    # new pieces are each UAV's own breakpoints moved by its own delay, not the fleet's moved by every delay
    rng = np.random.default_rng(21)
    n = 8
    s = np.column_stack([np.arange(n) * 6.0, np.zeros(n), np.full(n, 10.0)])
    g = s + np.column_stack([rng.uniform(5, 40, n), rng.uniform(-3, 3, n), np.zeros(n)])
    lim = Limits(4.0, 5.0, 2.5)
    tr, rest = smooth_stage(np.array([0.0, 8.0]), np.stack([s, g], axis=1), lim, None, "mission")
    delays = rng.uniform(0.0, 1.5, n)
    tr2, rest2, _own = delay_phases(tr, rest, (0,), {0: delays})
    T = float(rest[1])
    t = np.linspace(0.0, float(rest2[1]), 4001)
    want = np.stack([tr.positions_at(np.clip(t - delays[i], 0.0, T))[i] for i in range(n)])
    assert np.abs(tr2.positions_at(t) - want).max() <= 1e-9
    own_breaks = sum(len(t0) + 1 for t0, _t1, _c in per_uav_segments(tr))
    assert tr.n_pieces < tr2.n_pieces <= own_breaks < tr.n_pieces * n


def test_a_delay_within_a_short_legs_slack_costs_no_time():
    # the mission profile: UAV 1 flies 10 m, UAV 2 40 m, each rest to rest at 5 m/s and 3 m/s^2 (UAV 1 done at
    # 10/5 + 5/3 s, then it waits ~6 s at its end). A delay inside that slack leaves the phase as long as it was;
    # 1 s past the slack lengthens it by 1 s. UAV 1 flies the same leg later, UAV 2 is on time either way.
    s = np.array([[0.0, 0, 10], [0.0, 20, 10]])
    lim = Limits(4.0, 5.0, 2.5)
    tr, rest = smooth_stage(
        np.array([0.0, 8.0]), np.stack([s, s + [[10.0, 0, 0], [40.0, 0, 0]]], axis=1), lim, None, "mission"
    )
    stop = 10.0 / 5.0 + 5.0 / 3.0
    assert rest[1] == pytest.approx(40.0 / 5.0 + 5.0 / 3.0, abs=1e-9)
    assert np.allclose(tr.positions_at([stop])[0, 0], [10.0, 0, 10], atol=1e-9)
    slack = rest[1] - stop
    for delay, longer in ((slack / 2, 0.0), (slack + 1.0, 1.0)):
        tr2, rest2, own = delay_phases(tr, rest, (0,), {0: np.array([delay, 0.0])})
        assert np.allclose(rest2, [0.0, rest[1] + longer], atol=1e-9) and tr2.duration_s == pytest.approx(rest2[1])
        probe = np.linspace(0.0, stop, 41)
        assert np.allclose(tr2.positions_at(probe + delay)[0], tr.positions_at(probe)[0], atol=1e-9)  # same leg
        assert np.allclose(tr2.positions_at(probe)[1], tr.positions_at(probe)[1], atol=1e-9)  # the other on time
        assert np.allclose(own[0], [delay, stop + delay][: 2 if longer == 0 else 1], atol=1e-9)  # its own rests
