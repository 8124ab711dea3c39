"""The smooth time law: profiles within their limits, plans that fly as verified, the makespan bound."""

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

import formation4d as f4d
from formation4d.settings import Limits
from formation4d.timelaw import makespan_bound, rest_to_rest, rest_to_rest_time, smooth_stage, stretched
from formation4d.timelaw.bound import _relaxed, _times
from formation4d.verify import min_separation, min_separation_trajectory, verify_waypoints

INF = math.inf


def _dense(profile, samples=200001):
    t = np.linspace(0.0, profile.duration_s, samples)
    s = profile.at(t)
    v = np.gradient(s, t)
    a = np.gradient(v, t)
    return t, s, v, a


@pytest.mark.parametrize(
    "distance, v, a, j",
    [
        (10.0, 5.0, 3.0, None),
        (1.0, 5.0, 3.0, None),
        (100.0, 8.0, 3.0, 2.0),
        (10.0, 5.0, 3.0, 4.0),
        (0.5, 5.0, 3.0, 4.0),
        (0.01, 2.5, 2.0, 10.0),
        (1.0, 1.0, INF, None),
    ],
)
def test_profiles_stay_within_their_limits(distance, v, a, j):
    p = rest_to_rest(distance, v, a, j)
    t, s, vel, acc = _dense(p)
    assert s[0] == 0.0 and abs(s[-1] - distance) < 1e-12
    assert vel.max() <= v * (1 + 1e-6) and vel.min() >= -1e-9
    if math.isfinite(a):
        assert np.abs(acc[3:-3]).max() <= a * (1 + 1e-3)
        assert abs(vel[0]) < 1e-3 * v and abs(vel[-1]) < 1e-3 * v  # rest to rest
    if j is not None:
        jerk = np.diff(np.diff(np.diff(p.at(np.linspace(0, p.duration_s, 20001))))) / (p.duration_s / 20000) ** 3
        assert np.abs(jerk[2:-2]).max() <= j * (1 + 1e-2)
    assert abs(float(rest_to_rest_time(distance, v, a, j)) - p.duration_s) < 1e-9


def test_trapezoid_and_triangle_times():
    assert rest_to_rest(10.0, 5.0, 3.0).duration_s == pytest.approx(10 / 5 + 5 / 3)  # D / v + v / a
    assert rest_to_rest(1.0, 5.0, 3.0).duration_s == pytest.approx(2 * math.sqrt(1 / 3))  # v never reached
    p = stretched(10.0, 8.0, 5.0, 3.0)
    assert p.duration_s == pytest.approx(8.0) and p.at(8.0) == pytest.approx(10.0)
    q = stretched(10.0, 8.0, 5.0, 3.0, 4.0)
    assert q.duration_s == pytest.approx(8.0, abs=1e-9) and q.at(8.0) == pytest.approx(10.0)


def _check_flyable(pl, tol=1e-6):
    """Independent checks of a smooth plan by dense sampling of its exact motion and of its rows."""
    lim = pl.limits
    traj = pl.trajectory
    ts = np.linspace(0.0, traj.times_s[-1] - 1e-9, 20001)
    v = traj.derivative_at(ts, 1)
    a = traj.derivative_at(ts, 2)
    assert np.linalg.norm(v[..., :2], axis=2).max() <= lim.speed_mps * (1 + tol)
    assert np.abs(v[..., 2]).max() <= lim.climb_speed_mps * (1 + tol)
    assert np.linalg.norm(a[..., :2], axis=2).max() <= lim.accel_mps2 * (1 + tol)
    assert np.abs(a[..., 2]).max() <= lim.climb_accel_mps2 * (1 + tol)
    # velocity continuous: left and right limits agree at every breakpoint, at rest at both ends
    bk = traj.times_s[1:-1]
    left, right = traj.derivative_at(bk - 1e-9, 1), traj.derivative_at(bk, 1)
    assert np.abs(left - right).max() < 1e-6
    assert np.abs(traj.derivative_at([0.0], 1)).max() < 1e-12
    # rows: straight lines between them within 1 cm of the motion, and the acceleration they imply within 5 %
    dense = np.linspace(0.0, traj.times_s[-1], 8001)
    exact = traj.positions_at(dense)
    for i, (t, p) in enumerate(pl.waypoints):
        lin = np.column_stack([np.interp(dense, t, p[:, k]) for k in range(3)])
        assert np.linalg.norm(lin - exact[i], axis=1).max() <= 0.01 + 1e-9
        if len(t) > 2:
            vel = np.diff(p, axis=0) / np.diff(t)[:, None]
            imp = np.diff(vel, axis=0) / (0.5 * (t[2:] - t[:-2]))[:, None]
            assert np.linalg.norm(imp[:, :2], axis=1).max() <= lim.accel_mps2 * 1.05
            assert np.abs(imp[:, 2]).max() <= lim.climb_accel_mps2 * 1.05
    # every formation formed at one instant
    assert all(f.formed for f in pl.report.formations)


@pytest.mark.parametrize("method", ["layers", "paper", "straight"])
def test_demo_plans_are_flyable_and_keep_their_separation(method):
    sc = f4d.demo_scenario()
    ideal = (
        f4d.plan(sc.formations, 5.0, method=method, cost="distance", accel_mps2=INF, climb_accel_mps2=INF)
        if method != "straight"
        else None
    )
    pl = f4d.plan(sc.formations, 5.0, method=method if method != "straight" else "layers", cost="distance")
    _check_flyable(pl)
    if ideal is not None:  # one shared profile per phase: the same relative paths, so the same minimum
        assert abs(pl.report.separation.min_distance_m - ideal.report.separation.min_distance_m) < 1e-9
    # trajectories.csv read as straight lines is exactly as safe as the smooth motion it samples
    rows = verify_waypoints([w[0] for w in pl.waypoints], [w[1] for w in pl.waypoints], 5.0)
    assert abs(rows.separation.min_distance_m - pl.report.separation.min_distance_m) < 1e-6


def test_accel_inf_keeps_the_idealised_timing():
    sc = f4d.demo_scenario()
    pl = f4d.plan(sc.formations, 5.0, method="paper", cost="distance", accel_mps2=INF, climb_accel_mps2=INF)
    assert [round(s.end_time_s - s.start_time_s, 2) for s in pl.stages] == [14.27, 11.03]
    s = pl.report.separation
    assert (round(s.min_distance_m, 3), s.pair, round(s.t_s, 3)) == (6.73, (7, 8), 20.012)
    smooth = f4d.plan(sc.formations, 5.0, method="paper", cost="distance")
    assert [round(s.end_time_s - s.start_time_s, 3) for s in smooth.stages] == [18.435, 15.2]
    assert smooth.report.speeds.max_accel_mps2 == pytest.approx(3.0)
    assert smooth.report.speeds.max_climb_accel_mps2 == pytest.approx(2.0)


def test_jerk_limited_plan():
    sc = f4d.demo_scenario()
    pl = f4d.plan(sc.formations, 5.0, jerk_mps3=4.0)
    _check_flyable(pl)
    assert pl.report.speeds.max_jerk_mps3 <= 4.0 * math.sqrt(3) * (1 + 1e-9)
    traj = pl.trajectory
    bk = traj.times_s[1:-1]
    assert np.abs(traj.derivative_at(bk - 1e-9, 2) - traj.derivative_at(bk, 2)).max() < 1e-5  # acceleration too
    assert traj.degree == 3


def test_limits_are_checked():
    with pytest.raises(f4d.InputError, match=r"^accel_mps2 and climb_accel_mps2 must both be finite"):
        Limits(2.0, accel_mps2=INF)
    with pytest.raises(f4d.InputError, match=r"^climb_accel_mps2 must be a positive number or inf, got -1"):
        Limits(2.0, climb_accel_mps2=-1)
    with pytest.raises(f4d.InputError, match=r"^a jerk limit needs finite acceleration limits"):
        Limits(2.0, accel_mps2=INF, climb_accel_mps2=INF, jerk_mps3=3.0)


def test_every_grid_instant_as_a_phase_keeps_the_idealised_separation():
    """Stagger plans have per-UAV departures: with every grid instant a rest point the smooth stage visits the
    idealised configurations exactly."""
    starts = np.array([[-10, 0, 10], [0, -10, 10], [-10, 5, 10], [5, -10, 10.0]])  # two pairs of crossing paths
    goals = np.array([[10, 0, 10], [0, 10, 10], [10, 5, 10], [5, 10, 10.0]])
    lim = Limits(2.0)
    from formation4d.avoidance import stagger

    m = stagger(starts, goals, lim)
    tr, rest = smooth_stage(m.times_s, m.positions_m, lim)
    a = min_separation(m.times_s, m.positions_m, 2.0).min_distance_m
    b = min_separation_trajectory(tr, 2.0).min_distance_m
    assert m.delays_s.max() > 0 and abs(a - b) < 1e-9 and len(rest) == len(m.times_s)


@pytest.mark.parametrize("matcher", ["ortools", "scipy"])
def test_bound_is_the_bottleneck_assignment(matcher, monkeypatch):
    """Brute force over every assignment (square and rectangular), with either perfect-matching test."""
    import sys

    if matcher == "scipy":  # OR-tools absent: its import fails
        monkeypatch.setitem(sys.modules, "ortools.graph.python.max_flow", None)
    else:
        pytest.importorskip("ortools")
    rng = np.random.default_rng(0)
    lim = Limits(2.0)
    for _ in range(60):
        n = int(rng.integers(2, 7))
        m = n if rng.random() < 0.6 else int(rng.integers(1, 7))
        a, b = rng.uniform(-20, 20, (n, 3)), rng.uniform(-20, 20, (m, 3))
        T = _times(a, b, lim)
        if n <= m:  # every UAV on a different slot
            brute = min(max(T[i, p[i]] for i in range(n)) for p in itertools.permutations(range(m), n))
        else:  # every slot filled by a different UAV
            brute = min(max(T[p[j], j] for j in range(m)) for p in itertools.permutations(range(n), m))
        res = makespan_bound(a, b, lim)
        assert res.exact and res.bound_s == pytest.approx(brute, abs=1e-12)
        assert _relaxed(a, b, lim, k=2) <= brute + 1e-12  # the large-fleet bound is never above it


def test_bound_near_its_threshold_is_exact():
    """A random planar 800-UAV stage near the bottleneck (where scipy's Hopcroft-Karp took 3.8 s per test; the
    test is OR-tools' max flow): the bound checked against Hopcroft-Karp's matching at the bound itself."""
    pytest.importorskip("ortools")
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import maximum_bipartite_matching

    rng = np.random.default_rng(3)
    g = f4d.grid(800, 3.0, altitude_m=10.0)
    a = g[rng.permutation(800)] + rng.uniform(-0.3, 0.3, (800, 3)) * [1, 1, 0]
    b = g[rng.permutation(800)] + rng.uniform(-0.3, 0.3, (800, 3)) * [1, 1, 0] + [20, 10, 0]
    lim = Limits(2.0)
    res = makespan_bound(a, b, lim)
    T = _times(a, b, lim)
    match = lambda ok: (maximum_bipartite_matching(csr_matrix(ok.astype(np.int8)), perm_type="column") >= 0).sum()  # noqa: E731
    assert match(T <= res.bound_s) == 800  # feasible at the bound ...
    assert match(T < res.bound_s) < 800  # ... and not below it


def test_show_transitions_fly_close_to_the_bound():
    ground = f4d.grid(200, 3.0, altitude_m=0.0)
    r = math.sqrt(200 * 9.0 / (4 * math.pi))
    pl = f4d.plan([ground, f4d.sphere(200, r, altitude_m=r + 10.0), f4d.grid(200, 3.0, altitude_m=5.0)], 2.0)
    for s in pl.stages:
        assert s.bound.exact and s.duration_s / s.bound.bound_s <= 1.25
    _check_flyable(pl)


def test_cli_limits_and_plan_json(tmp_path, capsys):
    import json

    from formation4d.cli import main

    assert main(["plan", "examples/demo.toml", "--accel", "inf", "--out", str(tmp_path / "a")]) == 0
    doc = json.loads((tmp_path / "a" / "plan.json").read_text())
    sc = doc["scenario"]
    assert (sc["accel_mps2"], sc["climb_accel_mps2"], sc["jerk_mps3"]) == (None, None, None)  # None = unlimited
    assert sc["time_law"].startswith("idealised: constant speed per leg")
    assert [round(s["makespan_s"], 2) for s in doc["stages"]] == [14.27, 11.03]
    toml = tmp_path / "s.toml"
    toml.write_text(
        Path("examples/demo.toml")
        .read_text()
        .replace("[limits]", "[limits]\naccel_mps2 = 2.0\nclimb_accel_mps2 = 1.0\njerk_mps3 = 3.0")
    )
    assert main(["plan", str(toml), "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "time law: smooth: S-curve, jerk <= 3 m/s^3, acceleration <= 2 m/s^2 horizontal and 1 m/s^2 vertical" in out
    doc = json.loads((tmp_path / "b" / "plan.json").read_text())
    v = doc["verification"]
    assert v["ok"] and v["max_accel_mps2"] <= 2.0 + 1e-9 and v["max_climb_accel_mps2"] <= 1.0 + 1e-9
    assert all(s["bound_s"] <= s["makespan_s"] and s["bound_exact"] for s in doc["stages"])
    with pytest.raises(SystemExit) as exc:
        main(["plan", "examples/demo.toml", "--accel", "0", "--out", str(tmp_path / "c")])
    assert exc.value.code == 2
    assert "argument --accel: expected a positive number or inf, got '0'" in capsys.readouterr().err


@pytest.mark.parametrize("accel", [3.0, INF])
def test_holds_are_hovers_in_the_timeline(accel):
    sc = f4d.demo_scenario()
    base = f4d.plan(
        sc.formations, 5.0, cost="distance", accel_mps2=accel, climb_accel_mps2=accel if accel == INF else 2.0
    )
    pl = f4d.plan(
        sc.formations,
        5.0,
        cost="distance",
        hold_s=[2.0, 5.0, 3.0],
        accel_mps2=accel,
        climb_accel_mps2=accel if accel == INF else 2.0,
    )
    s1, s2 = pl.stages
    assert s1.start_time_s == 2.0 and s2.start_time_s == pytest.approx(s1.end_time_s + 5.0)
    assert [s.duration_s for s in pl.stages] == pytest.approx([s.duration_s for s in base.stages])
    assert pl.duration_s == pytest.approx(base.duration_s + 10.0) and s2.leaves_at_s == pytest.approx(pl.duration_s)
    assert [f.t_s for f in pl.report.formations] == pytest.approx([0.0, s1.end_time_s, s2.end_time_s])
    w = pl.waypoints[0]  # UAV 1 sits still through each hold
    for a, b in ((0.0, 2.0), (s1.end_time_s, s1.leaves_at_s)):
        p = np.column_stack([np.interp([a, (a + b) / 2, b], w[0], w[1][:, k]) for k in range(3)])
        assert np.abs(p - p[0]).max() < 1e-9
    assert pl.report.separation.min_distance_m == pytest.approx(base.report.separation.min_distance_m)
    with pytest.raises(f4d.InputError, match=r"^hold_s: expected one hold per formation \(3\), got 2$"):
        f4d.plan(sc.formations, 5.0, hold_s=[1.0, 2.0])


@pytest.mark.parametrize("profile", ["shared", "mission"])
def test_jerk_limit_holds_for_diagonal_moves(profile):
    """The jerk limit bounds the 3D jerk vector (what the verifier checks): a ground grid flown to a sphere
    moves every UAV up and sideways at once, which a per-axis normalisation let reach 4.002 m/s^3 at 250 UAVs
    (and 4.8 with the mission profile) against a 4 m/s^3 limit."""
    import formation4d as f4d

    g = f4d.grid(16, 3.0, altitude_m=0.0)
    p = f4d.plan([g, f4d.sphere(16, 5.0, altitude_m=15.0), g], 2.0, jerk_mps3=4.0, profile=profile)
    assert p.report.ok
    assert p.report.speeds.max_jerk_mps3 == pytest.approx(4.0, rel=1e-9)  # reached, never exceeded
