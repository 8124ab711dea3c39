"""Stated margins: the timing/position bound is never above what random clock offsets really give, plans keep
the margins they state, and simulate's files and messages."""

import csv
import shutil

import numpy as np
import pytest

import formation4d as f4d
from formation4d.cli import main
from formation4d.trajectory import Trajectory
from formation4d.verify import timing_margins


def _shifted_min(traj: Trajectory, offsets, samples=6001):
    """Dense-sampled minimum distance when UAV i flies its trajectory ``offsets[i]`` seconds late."""
    t = np.linspace(traj.times_s[0] - 1.0, traj.times_s[-1] + 1.0, samples)
    p = np.stack([traj.positions_at(t - o)[i] for i, o in enumerate(offsets)])
    i, j = np.triu_indices(traj.n_uavs, 1)
    return float(np.linalg.norm(p[i] - p[j], axis=2).min())


@pytest.mark.parametrize("jitter", [0.3, 1.0])
def test_timing_bound_is_conservative(jitter):
    sc = f4d.demo_scenario()
    pl = f4d.plan(sc.formations, 5.0, cost="distance")
    bound = timing_margins(pl.trajectory, 5.0, 0.0, jitter)
    assert bound.worst_m <= pl.report.separation.min_distance_m + 1e-9  # never better than no error
    rng = np.random.default_rng(1)
    for _ in range(15):  # clocks spread over a window of width J
        offsets = rng.uniform(0.0, jitter, pl.n_uavs)
        assert _shifted_min(pl.trajectory, offsets) >= bound.worst_m - 1e-6
    assert _shifted_min(pl.trajectory, np.zeros(pl.n_uavs)) >= pl.report.separation.min_distance_m - 1e-3


def test_plans_keep_the_margins_they_state():
    sc = f4d.demo_scenario()
    base = f4d.plan(sc.formations, 5.0, cost="distance")
    pl = f4d.plan(sc.formations, 5.0, cost="distance", start_jitter_s=0.5, position_error_m=0.25)
    m = pl.report.margins
    assert m.ok and m.worst_m >= 5.0 - 1e-6
    assert pl.report.separation.min_distance_m >= 5.5 - 1e-6  # d_safe + 2E nominally
    assert pl.duration_s > base.duration_s  # the margin costs time: phases were slowed down
    assert m.statement().startswith("holds 5 m for position errors up to 0.25 m and timing errors up to 0.5 s")
    # the same trajectory without the slow-down would not keep it
    assert not timing_margins(base.trajectory, 5.0, 0.25, 0.5).ok
    rng = np.random.default_rng(2)
    for _ in range(10):
        assert _shifted_min(pl.trajectory, rng.uniform(0.0, 0.5, pl.n_uavs)) >= 5.0 + 0.5 - 1e-6
    with pytest.raises(
        f4d.InputError,
        match=r"closer than the safe distance 8 m \(the safe distance 5 m plus twice "
        r"the position error 1.5 m\)$",
    ):
        f4d.plan(sc.formations, 5.0, position_error_m=1.5)


def test_simulate_writes_its_summary(tmp_path, capsys):
    d = tmp_path / "p"
    assert main(["demo", "--no-figures", "--out", str(d), "--profile", "mission", "--export", "plan,wpl"]) == 0
    capsys.readouterr()
    assert main(["simulate", str(d), "--firmware", "px4", "--runs", "3", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "3 runs of the px4 missions (start jitter up to 0.5 s, position error up to 0 m, seed 1)" in out
    assert "runs below the safe distance 5 m:" in out and "formation 2: lateness median" in out
    assert "model: px4: straight rest-to-rest legs, S-curves with jerk 80 m/s^3, 3 m/s^2 horizontal" in out
    rows = list(csv.reader((d / "simulation" / "summary.csv").read_text().splitlines()))
    assert rows[0] == ["run", "min_separation_m", "uav_a", "uav_b", "t_s", "max_lateness_s"] and len(rows) == 4
    assert (d / "simulation" / "separation.png").stat().st_size > 10_000
    assert main(["simulate", str(d), "--firmware", "ardupilot"]) == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .endswith(
            f"{d}: no export/ardupilot/missions.json: export the plan first (formation4d export {d} --firmware "
            "ardupilot --format plan,wpl)"
        )
    )
    bare = tmp_path / "q"  # the same plan, not exported
    bare.mkdir()
    for name in ("plan.json", "trajectories.csv", "segments.csv"):
        shutil.copy(d / name, bare / name)
    assert main(["simulate", str(bare), "--firmware", "px4"]) == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .endswith(
            f"{bare}: no export/px4/missions.json: export the plan first "
            f"(formation4d export {bare} --firmware px4 --format plan,wpl)"
        )
    )
    assert main(["simulate", str(bare)]) == 2  # no --firmware and nothing exported
    assert capsys.readouterr().err == (
        "formation4d: error: simulate needs --firmware px4|ardupilot and exported "
        f"missions ({bare} has no export/<firmware>/missions.json: formation4d export "
        f"{bare} --format plan,wpl) or --dynamics VEHICLE (fly the trajectories "
        "through vehicle dynamics)\n"
    )


def test_missions_that_would_not_fly_as_verified_are_refused(tmp_path, capsys):
    """Straight lines on one shared profile are safe; flown as a PX4 mission (each UAV accelerates at the
    firmware's limit to its leg's speed: climbs at the full vertical speed, PX4 cannot set it per leg) two UAVs
    come too close: the export replays what it wrote and refuses it, exit 1, no export written. Planned with the
    mission profile, the plan itself changes a departure and the missions fly as verified."""
    a, b = tmp_path / "f0.csv", tmp_path / "f1.csv"
    a.write_text("x,y,z\n-0.3,-2.1,10\n-3.5,1.4,10\n-7.3,1.3,10\n")
    b.write_text("x,y,z\n5.5,3.1,11.2\n6.2,5.0,10.7\n1.1,-3.9,11.4\n")
    out = tmp_path / "p"
    base = ["plan", str(a), str(b), "--safe-distance", "2", "--method", "straight", "--out", str(out)]
    assert main(base + ["--profile", "shared", "--export", "plan,wpl"]) == 1
    err = capsys.readouterr().err
    assert (
        "the px4 missions, replayed through the firmware model (formation4d.missions) without timing errors, "
        "bring UAV 1 and UAV 2 within"
        in err
        and "re-plan with --profile mission" in err
    )
    assert not (out / "export").exists()
    # planned as the missions fly (the mission profile), the one unsafe pair is held apart by a later departure:
    # one UAV waits at its start instead of its goal, the exporter's own replay agrees, the missions are written
    assert main(base + ["--export", "plan,wpl"]) == 0
    got = capsys.readouterr()
    assert "note: stage 1: mission profile: 1 leg(s) leave later, waiting at their start instead of their end" in (
        got.out
    )
    assert len(list((out / "export" / "px4" / "wpl").glob("*.waypoints"))) == 3
