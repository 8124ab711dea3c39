"""Flying plans through vehicle dynamics (formation4d.dynamics, ``simulate --dynamics``).

Oracles: rotorpy's own ``Multirotor`` and ``SE3Control`` (the model is a vectorised transcription of them), the
steady lag of the SE3 controller at cruise (drag / (m K_p), from rotorpy's parameters), the exact per-pair closest
approach of the plan (``poly_closest_approach``), and the CLI's printed lines against the API's figures.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

rotorpy = pytest.importorskip("rotorpy")

import formation4d as f4d  # noqa: E402
from formation4d import dynamics as dyn  # noqa: E402
from formation4d.cli import main, plan_files  # noqa: E402
from formation4d.files import write_outputs  # noqa: E402
from formation4d.geometry import poly_closest_approach  # noqa: E402
from formation4d.trajectory import from_segments  # noqa: E402
from formation4d.verify import min_separation  # noqa: E402


def _line(start, direction, speed_mps, accel_mps2=2.0, rest_s=1.0, cruise_s=6.0, t0_s=0.0):
    """Segments of one UAV: rest, accelerate, cruise, brake, rest, along a straight line."""
    p = np.asarray(start, float)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    ta = speed_mps / accel_mps2
    segs = []
    t = t0_s

    def add(h, c):
        nonlocal t, p
        coeffs = np.zeros((4, 3))
        coeffs[:3] = c
        segs.append((t, t + h, coeffs))
        p = c[0] + c[1] * h + c[2] * h * h
        t += h

    add(rest_s, [p, 0 * d, 0 * d])
    add(ta, [p, 0 * d, 0.5 * accel_mps2 * d])
    add(cruise_s, [p, speed_mps * d, 0 * d])
    add(ta, [p, speed_mps * d, -0.5 * accel_mps2 * d])
    add(rest_s, [p, 0 * d, 0 * d])
    return (np.array([s[0] for s in segs]), np.array([s[1] for s in segs]), np.stack([s[2] for s in segs]))


def _steady_lag_m(name, speed_mps):
    """Along-track lag of rotorpy's SE3 controller at a steady horizontal cruise: the controller feeds no drag
    forward, so K_p e m balances the drag, rotor drag 4 omega_hover k_d v plus parasitic c_Dx v^2 (level rotor
    plane, hover rotor speed: first order in the tilt)."""
    p = dyn.vehicle_params(name)
    hover = np.sqrt(p["mass"] * 9.81 / (4 * p["k_eta"]))
    drag = 4 * hover * p["k_d"] * speed_mps + p["c_Dx"] * speed_mps**2
    return drag / (p["mass"] * dyn.KP_POS[0])


# ---- the model is rotorpy's ----


@pytest.mark.parametrize("name", list(dyn.VEHICLES))
def test_model_and_controller_match_rotorpy(name):
    """Ours and rotorpy's Multirotor.step + SE3Control.update fly one reference (rest, 2 m/s^2, cruise at 3 m/s);
    at every step, from rotorpy's state, the motor commands and the state derivative agree to round-off, and the
    two flights agree within 0.5 mm after 1.5 s (RK4 at 10 ms against rotorpy's RK45 at rtol 1e-3)."""
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.multirotor import Multirotor

    p = dyn.vehicle_params(name)
    fleet = dyn._Fleet([name])
    hover = float(fleet.hover_speed[0])
    st = {
        "x": np.zeros(3),
        "v": np.zeros(3),
        "q": np.array([0, 0, 0, 1.0]),
        "w": np.zeros(3),
        "wind": np.zeros(3),
        "rotor_speeds": np.full(4, hover),
    }
    veh, ctl = Multirotor(p, initial_state=st), SE3Control(p)
    ours = (np.zeros((1, 3)), np.zeros((1, 3)), np.array([[0, 0, 0, 1.0]]), np.zeros((1, 3)), np.full((1, 4), hover))
    d = np.array([1.0, 0.5, 0.2]) / np.linalg.norm([1.0, 0.5, 0.2])
    worst = 0.0
    for k in range(150):
        t = k * dyn.CONTROL_STEP_S
        s = max(0.0, t - 0.2)
        x, v, a = (d * s * s, 2 * d * s, 2 * d) if s < 1.5 else (d * (2.25 + 3 * (s - 1.5)), 3 * d, 0 * d)
        flat = {
            "x": x,
            "x_dot": v,
            "x_ddot": a,
            "x_dddot": np.zeros(3),
            "x_ddddot": np.zeros(3),
            "yaw": 0.0,
            "yaw_dot": 0.0,
        }
        c = ctl.update(t, st, flat)
        theirs = np.clip(c["cmd_motor_speeds"], p["rotor_speed_min"], p["rotor_speed_max"])
        mine = dyn._control(
            fleet, st["x"][None], st["v"][None], st["q"][None], st["w"][None], x[None], v[None], a[None]
        )[0]
        np.testing.assert_allclose(mine, theirs, rtol=1e-9, atol=1e-9 * hover)
        sd = veh.statedot(st, c, dyn.CONTROL_STEP_S)
        vd, _, wd = dyn._deriv(fleet, st["v"][None], st["q"][None], st["w"][None], st["rotor_speeds"][None])
        np.testing.assert_allclose(vd[0], sd["vdot"], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(wd[0], sd["wdot"], rtol=1e-9, atol=1e-7)
        cmd = dyn._control(fleet, *ours[:4], x[None], v[None], a[None])
        st = veh.step(st, c, dyn.CONTROL_STEP_S)
        ours = dyn._step(fleet, ours, cmd, dyn.CONTROL_STEP_S, dyn.SUBSTEPS)
        worst = max(worst, float(np.linalg.norm(st["x"] - ours[0][0])))
    assert worst < 5e-4


# ---- one UAV ----


def test_a_hovering_uav_stays_put():
    """Started at hover, a held reference is held: the controller commands the hover rotor speed exactly."""
    c = np.zeros((1, 4, 3))
    c[0, 0] = (3.0, -2.0, 10.0)
    traj = from_segments([(np.array([0.0]), np.array([2.0]), c)])
    for name in dyn.VEHICLES:
        r = dyn.fly(traj, dyn.VehicleSpec((name,)), safe_distance_m=1.0)
        assert r.tracking.max_m < 1e-9, name
        assert r.position_error_m == 0.01


LAG_CASES = [("quad", 5.0), ("quad", 3.0), ("crazyflie", 1.0), ("sih", 5.0)]


@pytest.fixture(scope="module")
def lines_flown():
    """The lag test's four straight lines flown as one fleet, 21 m apart (every UAV's rigid body, motors and
    controller are its own and the step is fixed, so each flies exactly as it would alone): one flight for all."""
    lines = [_line((0, 30 * k, 10), (1, 1, 0), speed, cruise_s=6.0) for k, (_, speed) in enumerate(LAG_CASES)]
    r = dyn.fly(from_segments(lines), dyn.VehicleSpec(tuple(n for n, _ in LAG_CASES)), safe_distance_m=1.0)
    assert r.fly_all and r.flown.tolist() == [1, 2, 3, 4]
    return r


@pytest.mark.parametrize("k", range(len(LAG_CASES)), ids=[f"{n}-{v:g}" for n, v in LAG_CASES])
def test_a_straight_line_lags_by_drag_over_gain(lines_flown, k):
    """In the cruise of a straight horizontal line the error is along-track and equals the steady lag
    drag / (m K_p) within 5% (the tilt raises the rotor speed by 1 / cos(tilt), a few per cent at these
    speeds, and translational lift and the settling from the acceleration are left out of the formula)."""
    name, speed = LAG_CASES[k]
    r = lines_flown
    lag = _steady_lag_m(name, speed)
    t0 = 1.0 + speed / 2.0
    cruise = (r.t_s > t0 + 4.0) & (r.t_s < t0 + 6.0)  # the last 2 s of the cruise: settled
    err = r.flown_m[k, cruise] - r.planned_m[k, cruise]
    along = err @ (np.array([1.0, 1.0, 0.0]) / np.sqrt(2))
    assert np.all(along < 0)  # behind, not ahead
    assert np.abs(-along / lag - 1).max() < 0.05, (along.min(), along.max(), lag)
    assert np.linalg.norm(err - along[:, None] * np.array([1, 1, 0]) / np.sqrt(2), axis=1).max() < 0.1 * lag
    assert r.tracking_by_uav[k].along_max_m >= 0.95 * lag


# ---- fleets ----


def test_one_vehicle_type_keeps_the_planned_minimum():
    """The demo (10 UAVs, shared time law per phase) flown by quads: every UAV lags about 0.38 m at 5 m/s, but
    a lag proportional to the velocity of a shared law P_i + S(t) D_i is a time delay of S, so the fleet passes
    through the planned relative positions a little later and the flown minimum stays within 0.02 m of the plan."""
    sc = f4d.demo_scenario()
    pl = f4d.plan(sc.formations, **sc.settings)
    r = dyn.fly(pl.trajectory, dyn.VehicleSpec(("quad",) * pl.n_uavs), sc.settings["safe_distance_m"])
    assert r.fly_all and len(r.flown) == 10
    assert 0.3 < r.tracking.max_m < 0.45
    assert abs(r.flown_separation.min_distance_m - r.planned.min_distance_m) < 0.02
    assert abs(r.planned.min_distance_m - pl.report.separation.min_distance_m) < 1e-9
    # the flown minimum (pair by pair, closed form between instants) is the verifier's on the flown timeline
    check = min_separation(r.t_s, r.flown_m, sc.settings["safe_distance_m"])
    assert r.flown_separation.min_distance_m == pytest.approx(check.min_distance_m, abs=1e-9)
    assert r.flown_separation.pair == check.pair


@pytest.mark.parametrize("leader, follower", [("quad", "sih"), ("sih", "quad"), ("quad", "quad")])
def test_two_vehicle_types_change_the_flown_minimum(leader, follower):
    """Two UAVs one behind the other, 5 m apart, along one line at 5 m/s: the flown gap is the planned one minus
    the leader's steady lag plus the follower's (each from drag / (m K_p)), within 0.03 m: a quad leading a 1 kg
    SIH quad closes the gap by about 0.34 m, the other way round opens it (only the onset of the acceleration, which
    the heavier SIH quad follows later, closes it by a few centimetres); two quads keep it."""
    lead = _line((5, 0, 10), (1, 0, 0), 5.0)
    follow = _line((0, 0, 10), (1, 0, 0), 5.0)
    traj = from_segments([lead, follow])
    r = dyn.fly(traj, dyn.VehicleSpec((leader, follower)), safe_distance_m=4.0)
    expected = 5.0 - _steady_lag_m(leader, 5.0) + _steady_lag_m(follower, 5.0)
    t0 = 1.0 + 2.5
    cruise = (r.t_s > t0 + 4.0) & (r.t_s < t0 + 6.0)
    gap = np.linalg.norm(r.flown_m[0, cruise] - r.flown_m[1, cruise], axis=1)
    assert np.abs(gap - expected).max() < 0.03, (gap.min(), gap.max(), expected)
    assert r.planned.min_distance_m == pytest.approx(5.0, abs=1e-9)
    # never less than the planned gap minus both UAVs' largest errors (triangle inequality)
    worst = sum(r.tracking_by_uav[k].max_m for k in range(2))
    assert r.flown_separation.min_distance_m >= 5.0 - worst
    if leader == follower:
        assert abs(r.flown_separation.min_distance_m - 5.0) < 0.02
    elif leader == "quad":  # at most the cruise gap (the braking transient deepens it a little)
        assert r.flown_separation.min_distance_m < expected + 0.01 < 4.7


def test_pairs_that_matter_against_the_exact_closest_approach():
    """Every pair whose exact planned minimum (per piece, closed form) is below T is found, and no pair found is
    farther than T + 0.3 m (the sampler's slack is 0.25 m of motion)."""
    forms = [
        f4d.grid(16, spacing_m=6, altitude_m=10),
        f4d.circle(16, radius_m=15, altitude_m=12),
        f4d.sphere(16, radius_m=12, center_m=(5, 5), altitude_m=20),
    ]
    pl = f4d.plan(forms, safe_distance_m=2.0, method="layers")
    traj = pl.trajectory
    n = traj.n_uavs
    ii, jj = np.triu_indices(n, 1)
    exact = np.full(len(ii), np.inf)
    for k in np.flatnonzero(traj.durations_s > 0):
        d, _ = poly_closest_approach(traj.coeffs[ii, k] - traj.coeffs[jj, k], traj.durations_s[k])
        exact = np.minimum(exact, d)
    assert exact.min() == pytest.approx(pl.report.separation.min_distance_m, abs=1e-9)
    for threshold in exact.min() + np.array([0.3, 1.5, 4.0]):
        found = {tuple(p) for p in dyn.pairs_that_matter(traj, threshold).tolist()}
        need = {(int(i), int(j)) for i, j, d in zip(ii, jj, exact) if d < threshold}
        assert need <= found, sorted(need - found)[:5]
        dist = {(int(i), int(j)): d for i, j, d in zip(ii, jj, exact)}
        assert max(dist[p] for p in found) < threshold + 0.3
        assert len(found) < len(ii)  # it does leave pairs out


def test_flying_the_pairs_that_matter_finds_what_flying_all_finds():
    """Forced to choose (fly_all_up_to=0), the flight probes, flies the UAVs of the pairs within T and reports
    the same flown minimum, pair and tracking error as flying every UAV, marked exact."""
    forms = [f4d.grid(9, spacing_m=10, altitude_m=10), f4d.circle(9, radius_m=12, altitude_m=10)]
    pl = f4d.plan(forms, safe_distance_m=2.0, speed_mps=4.0)
    spec = dyn.VehicleSpec(("quad",) * 9)
    some = dyn.fly(pl.trajectory, spec, 2.0, fly_all_up_to=0)
    every = dyn.fly(pl.trajectory, spec, 2.0, fly_all=True)
    assert not some.fly_all and every.fly_all and len(every.flown) == 9
    assert 0 < len(some.probes) <= len(some.flown) < 9
    assert some.exact
    assert some.flown_separation.min_distance_m == pytest.approx(every.flown_separation.min_distance_m, abs=1e-9)
    assert some.flown_separation.pair == every.flown_separation.pair
    assert some.bound_m >= some.tracking.max_m


# ---- vehicles per UAV ----


def test_vehicle_specs():
    assert dyn.parse_vehicles("quad", 3).names == ("quad",) * 3
    assert dyn.parse_vehicles("quad,crazyflie:2", 3).names == ("quad", "crazyflie", "quad")
    assert dyn.parse_vehicles("sih:1-2/5,quad:3-4", 5).names == ("sih", "sih", "quad", "quad", "sih")
    assert dyn.parse_vehicles("quad,sih:1-2", 3).types == ("sih", "quad")


@pytest.mark.parametrize(
    "spec, message",
    [
        ("plane", "--dynamics plane: unknown vehicle 'plane'; known: quad, crazyflie, sih"),
        (
            "quad,crazyflie",
            (
                "--dynamics quad,crazyflie: two vehicles without UAVs (quad, crazyflie); say which UAVs "
                "fly which, e.g. quad,crazyflie:1-2"
            ),
        ),
        ("quad:1-3", "--dynamics quad:1-3: no vehicle for UAV 4 (add a bare NAME for the rest)"),
        ("quad,sih:4-6", "--dynamics quad,sih:4-6: UAVs 4-6 are not within 1..4 (the plan has 4 UAVs)"),
        ("quad:1-2,sih:2-4", "--dynamics quad:1-2,sih:2-4: UAV 2 is given two vehicles"),
        ("quad,sih:x", "--dynamics quad,sih:x: expected UAV numbers like 1-10/15, got 'x'"),
    ],
)
def test_bad_vehicle_specs(spec, message):
    with pytest.raises(f4d.InputError) as exc:
        dyn.parse_vehicles(spec, 4)
    assert str(exc.value) == message


def test_vehicle_csv(tmp_path):
    p = tmp_path / "fleet.csv"
    p.write_text("uav,vehicle\n2,sih\n1,quad\n")
    assert dyn.parse_vehicles(str(p), 2).names == ("quad", "sih")
    p.write_text("uav,vehicle\n1,quad\n")
    with pytest.raises(f4d.InputError, match=r"fleet.csv: no row for UAV 2 \(the plan has 2 UAVs\)$"):
        dyn.parse_vehicles(str(p), 2)
    p.write_text("uav,type\n1,quad\n")
    with pytest.raises(f4d.InputError, match=r"fleet.csv: expected the header uav,vehicle$"):
        dyn.parse_vehicles(str(p), 1)


def test_suggested_position_error():
    assert [dyn.suggested_position_error_m(e) for e in (0.0, 0.031, 0.09, 0.1, 0.386, 0.4, 1.02)] == [
        0.01,
        0.04,
        0.09,
        0.1,
        0.4,
        0.4,
        1.05,
    ]


# ---- the command ----


def test_simulate_dynamics_prints_and_writes(tmp_path, capsys):
    forms = [f4d.line(4, spacing_m=6, altitude_m=10), f4d.circle(4, radius_m=8, altitude_m=10)]
    pl = f4d.plan(forms, safe_distance_m=3.0, speed_mps=4.0)
    d = tmp_path / "p"
    write_outputs(d, plan_files(pl, "small", ["line", "circle"]))
    assert main(["simulate", str(d), "--dynamics", "quad,sih:3-4"]) == 0
    out = capsys.readouterr().out.splitlines()
    r = dyn.fly_folder(d, "quad,sih:3-4")
    assert re.fullmatch(
        r"flew 4 of 4 UAVs through vehicle dynamics \(quad x2, sih x2; rotorpy's multirotor model "
        r"with drag and its SE3 controller at 100 Hz\) in \d+\.\d s",
        out[0],
    )
    t = r.tracking
    assert out[1] == (
        f"tracking error: max {t.max_m:.3f} m, 95th percentile {t.p95_m:.3f} m; along-track up to "
        f"{t.along_max_m:.3f} m, across-track up to {t.across_max_m:.3f} m (largest: UAV {t.uav} at "
        f"t = {t.t_s:.2f} s)"
    )
    assert out[2].startswith("  quad: max ") and out[3].startswith("  sih: max ")
    p, f = r.planned, r.flown_separation
    assert out[4] == (
        f"planned minimum separation {p.min_distance_m:.3f} m (UAV {p.pair[0]} and UAV {p.pair[1]} at "
        f"t = {p.t_s:.2f} s)"
    )
    assert out[5].startswith(f"flown   minimum separation {f.min_distance_m:.3f} m (UAV ")
    assert out[5].endswith("above the safe distance 3 m")
    assert out[6] == f"plan with --position-error-m {r.position_error_m:g} (the largest tracking error, rounded up)"
    assert out[7] == f"wrote 1 files to {d / 'simulation'}"
    # the fleet's figure is the worst vehicle's; below the quad's steady lag at the speed limit plus half of it
    by = r.tracking_by_vehicle
    assert t.max_m == max(by["quad"].max_m, by["sih"].max_m)
    assert t.max_m < 1.5 * _steady_lag_m("quad", 4.0)
    rows = (d / "simulation" / "dynamics.csv").read_text().splitlines()
    assert rows[0] == "uav,vehicle,max_error_m,p95_error_m,max_along_track_m,max_across_track_m,t_max_s"
    assert [row.split(",")[1] for row in rows[1:]] == ["quad", "quad", "sih", "sih"]
    assert [float(row.split(",")[2]) for row in rows[1:]] == [round(e.max_m, 4) for e in r.tracking_by_uav]
    assert main(["simulate", str(d), "--dynamics", "quad", "--firmware", "px4"]) == 2
    assert capsys.readouterr().err.strip() == (
        "formation4d: error: give --firmware (replay the missions) or --dynamics (fly the trajectories), not both"
    )
    assert main(["simulate", str(d)]) == 2
    assert "simulate needs --firmware px4|ardupilot" in capsys.readouterr().err
    assert main(["simulate", str(d), "--dynamics", "quad:1-3"]) == 2
    assert capsys.readouterr().err.strip() == (
        "formation4d: error: --dynamics quad:1-3: no vehicle for UAV 4 (add a bare NAME for the rest)"
    )
