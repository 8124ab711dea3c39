"""The CLI end to end: outputs, exit statuses, one-line errors, nothing written on failure."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from formation4d.cli import main
from formation4d.files import read_trajectories
from formation4d.verify import verify_waypoints

DATA = Path(__file__).parent / "data"


def _csv(path, pts):
    path.write_text("x,y,z\n" + "".join(f"{x},{y},{z}\n" for x, y, z in pts))
    return path


def _run(argv, capsys):
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_demo_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    rc, stdout, err = _run(["demo", "--out", out, "--no-figures"], capsys)
    assert rc == 0, err
    assert "stage 1: one-line -> circle  [paper]" in stdout
    assert "total distance 176.9985 m" in stdout
    assert "rising numbers: 1:2 2:1 3:0 4:0 5:1 6:0 7:0 8:2 9:1 10:0" in stdout
    assert "rising numbers: 1:0 2:0 3:0 4:0 5:0 6:2 7:1 8:0 9:1 10:0" in stdout
    assert "layers used 3, highest rising number 2" in stdout
    assert ": SAFE" in stdout
    doc = json.loads((out / "plan.json").read_text())
    assert doc["verification"]["ok"] is True
    assert [s["layers_used"] for s in doc["stages"]] == [3, 3]
    assert doc["stages"][0]["rising_numbers"] == [2, 1, 0, 0, 1, 0, 0, 2, 1, 0]
    assert sorted(doc["stages"][0]["assignment"]["uav_to_slot"]) == list(range(1, 11))
    assert len(list((out / "waypoints").glob("uav_*.csv"))) == 10
    assert (out / "waypoints" / "uav_01.csv").read_text().splitlines()[0] == (
        "waypoint_order,waypoint_type,x_m,y_m,altitude_m,fly_time_s,t_s"
    )
    # the written trajectories verify on their own, independently of the planner
    wps = read_trajectories(out / "trajectories.csv")
    rep = verify_waypoints([w[0] for w in wps], [w[1] for w in wps], 5.0, speed_mps=5.0, climb_speed_mps=2.5)
    assert rep.ok
    assert rep.separation.min_distance_m == pytest.approx(doc["verification"]["min_separation_m"], abs=1e-6)


def test_plan_csvs_then_verify(tmp_path, capsys):
    f0 = _csv(tmp_path / "f0.csv", [(x * 6.0, 0, 10) for x in range(6)])
    f1 = _csv(tmp_path / "f1.csv", [(x * 6.0, 30, 10) for x in range(6)][::-1])
    out = tmp_path / "p"
    rc, stdout, err = _run(["plan", f0, f1, "--safe-distance", 2, "--out", out], capsys)
    assert rc == 0, err
    rc, stdout, _ = _run(
        [
            "verify",
            out / "trajectories.csv",
            "--safe-distance",
            2,
            "--formation",
            f0,
            "--formation",
            f1,
            "--speed",
            5,
            "--climb-speed",
            2.5,
        ],
        capsys,
    )
    assert rc == 0 and "VERIFIED" in stdout
    # a tighter safe distance than planned for: the verifier says so and exits 1
    rc, stdout, _ = _run(["verify", out / "trajectories.csv", "--safe-distance", 7], capsys)
    assert rc == 1 and "UNSAFE" in stdout and "FAILED" in stdout


def test_scenario_file_plans(tmp_path, capsys):
    rc, _, err = _run(["plan", Path(__file__).parents[1] / "examples" / "demo.toml", "--out", tmp_path / "s"], capsys)
    assert rc == 0, err
    assert (tmp_path / "s" / "plan.json").exists()


def test_unsafe_plan_is_refused_and_not_written(tmp_path, capsys):
    out = tmp_path / "u"
    argv = [
        "plan",
        DATA / "box3d_start.csv",
        DATA / "box3d_goal.csv",
        "--safe-distance",
        2,
        "--method",
        "paper",
        "--cost",
        "distance",
        "--out",
        out,
    ]
    rc, stdout, err = _run(argv, capsys)
    assert rc == 1
    assert err.strip() == (
        "formation4d: error: no safe plan with method 'paper': UAV 2 and UAV 3 come within "
        "1.823 m at t = 3.342 s (safe distance 2 m; 1 pair(s) too close)"
    )  # smooth time law
    assert not out.exists()
    rc, _, err = _run(argv + ["--keep-unsafe"], capsys)
    assert rc == 1
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [
        "plan.unsafe.json",
        "trajectories.unsafe.csv",
    ]
    # what was kept really is unsafe
    wps = read_trajectories(out / "trajectories.unsafe.csv")
    assert not verify_waypoints([w[0] for w in wps], [w[1] for w in wps], 2.0).safe


def test_straight_lines_with_distance_cost_are_unsafe_on_the_demo(tmp_path, capsys):
    rc, _, err = _run(["demo", "--method", "straight", "--out", tmp_path / "d", "--no-figures"], capsys)
    assert rc == 1 and "no safe plan with method 'straight'" in err
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    "rows0,rows1,extra,message",
    [
        (
            "x,y,z\n0,0,0\n10,0,0\n",
            "x,y\n0,5\n10,5\n",
            [],
            "f1.csv: missing column z (header must include x,y,z, got x,y)",
        ),
        (
            "x,y,z\n0,0,0\n10,0,0\n",
            "x,y,z\n0,5,nan\n10,5,0\n",
            [],
            "f1.csv: line 2 column z: not a finite number ('nan')",
        ),
        # (a formation with more slots than UAVs is no longer an error: issue 13's partial formations)
        (
            "x,y,z\n0,0,0\n10,0,0\n",
            "x,y,z\n0,5,0\n10,5,0\n0,5,0\n",
            [],
            "f1.csv: slots 1 and 3 coincide (every slot needs its own place, "
            "at least the safe distance 2 m from the others)",
        ),
        (
            "x,y,z\n0,0,0\n10,0,0\n",
            "x,y,z\n0,5,0\n1,5,0\n",
            [],
            "f1.csv: slots 1 and 2 are 1.000 m apart, closer than the safe distance 2 m",
        ),
        (
            "x,y,z\n0,0,0\n1.5,0,0\n",
            "x,y,z\n0,5,0\n10,5,0\n",
            [],
            "f0.csv: slots 1 and 2 are 1.500 m apart, closer than the safe distance 2 m",
        ),
        (
            "x,y,z\n0,0,0\n10,0,0\n",
            "x,y,z\n0,5,0\n10,5,0\n",
            ["--layer-spacing", "1"],
            "layer_spacing_m must be at least the safe distance (2 m), got 1 m",
        ),
    ],
)
def test_bad_input_exit_2_one_line_no_files(tmp_path, capsys, rows0, rows1, extra, message):
    (tmp_path / "f0.csv").write_text(rows0)
    (tmp_path / "f1.csv").write_text(rows1)
    out = tmp_path / "out"
    rc, stdout, err = _run(
        ["plan", tmp_path / "f0.csv", tmp_path / "f1.csv", "--safe-distance", 2, "--out", out, *extra], capsys
    )
    assert rc == 2
    assert len(err.strip().splitlines()) == 1
    assert err.strip().startswith("formation4d: error: ") and err.strip().endswith(message)
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f0.csv", "f1.csv"]  # no temporary leftovers either


def test_bad_arguments_exit_2_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["plan", "a.csv", "b.csv", "--safe-distance", "-1", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == "formation4d plan: error: argument --safe-distance: expected a positive number, got '-1'"
    rc, _, err = _run(["plan", tmp_path / "only.csv", "--safe-distance", 2, "--out", tmp_path / "o"], capsys)
    assert (
        rc == 2
        and err.strip()
        == "formation4d: error: expected a start formation and at least one target formation, got 1 file"
    )
    _csv(tmp_path / "a.csv", [(0, 0, 0), (9, 0, 0)])
    _csv(tmp_path / "b.csv", [(0, 9, 0), (9, 9, 0)])
    rc, _, err = _run(["plan", tmp_path / "a.csv", tmp_path / "b.csv", "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "no safe distance: give --safe-distance M" in err
    assert not (tmp_path / "o").exists()


def test_bad_scenario_file(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(
        '[limits]\nsafe_distance_m = 2\n[[formations]]\nshape = "hexagon"\nn = 3\n'
        '[[formations]]\nshape="line"\nn=3\nspacing_m=3\n'
    )
    rc, _, err = _run(["plan", p, "--out", tmp_path / "o"], capsys)
    assert rc == 2
    assert err.strip().endswith(
        "s.toml: formations[0] (formation 0): unknown shape 'hexagon', expected one of "
        'line, circle, triangle, grid, sphere or a csv = "file"'
    )
    p.write_text(
        '[limits]\nsafe_distance_m = 2\n[[formations]]\nshape = "line"\nn = 3\nradius_m = 3\n'
        '[[formations]]\nshape="line"\nn=3\nspacing_m=3\n'
    )
    rc, _, err = _run(["plan", p, "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "shape line takes no parameter 'radius_m'" in err


def test_verify_rejects_bad_trajectories(tmp_path, capsys):
    p = tmp_path / "t.csv"
    p.write_text("uav,t_s,x_m,y_m,z_m\n1,0,0,0,0\n1,0,1,0,0\n")
    rc, _, err = _run(["verify", p, "--safe-distance", 1], capsys)
    assert rc == 2 and err.strip().endswith("t.csv: line 3: time 0 s does not ascend for UAV 1")
    p.write_text("uav,t_s,x_m,y_m\n1,0,0,0\n")
    rc, _, err = _run(["verify", p, "--safe-distance", 1], capsys)
    assert rc == 2 and err.strip().endswith("t.csv: missing column z_m (expected uav,t_s,x_m,y_m,z_m)")


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "formation4d", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("formation4d ")


def test_example_demo_scenario_is_the_embedded_one():
    from formation4d.scenario import demo_scenario_text

    assert (Path(__file__).parents[1] / "examples" / "demo.toml").read_text() == demo_scenario_text()


def test_replanning_into_a_folder_leaves_nothing_stale(tmp_path, capsys):
    out = tmp_path / "p"
    big = [_csv(tmp_path / f"b{k}.csv", [(x * 6.0, k * 20.0, 10) for x in range(12)]) for k in range(2)]
    small = [_csv(tmp_path / f"s{k}.csv", [(x * 6.0, k * 20.0, 10) for x in range(3)]) for k in range(2)]
    assert (
        _run(["plan", *big, "--safe-distance", 2, "--out", out, "--export", "csv", "--origin", "47,8"], capsys)[0] == 0
    )
    (out / "notes.txt").write_text("mine")  # not ours: must survive
    assert len(list((out / "waypoints").iterdir())) == 12 and (out / "export").is_dir()
    assert _run(["plan", *small, "--safe-distance", 2, "--out", out], capsys)[0] == 0
    assert sorted(p.name for p in (out / "waypoints").iterdir()) == ["uav_1.csv", "uav_2.csv", "uav_3.csv"]
    assert not (out / "export").exists()  # exports of the old plan are gone with it
    assert (out / "notes.txt").read_text() == "mine"
    assert len(read_trajectories(out / "trajectories.csv")) == 3
