"""Real shows: formations with fewer or more slots than the fleet (spares, empty slots), holds, the show file."""

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

import formation4d as f4d
from formation4d.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _dense_min(traj, samples=6001):
    t = np.linspace(traj.times_s[0], traj.times_s[-1], samples)
    p = traj.positions_at(t)
    i, j = np.triu_indices(traj.n_uavs, 1)
    return float(np.linalg.norm(p[i] - p[j], axis=2).min())


def _held_by_one_uav(pl, k, t):
    """Every slot of formation k holds exactly one UAV at instant t (independently of the verifier)."""
    slots = pl.formations[k]
    p = pl.trajectory.positions_at([t])[:, 0]
    d = np.linalg.norm(slots[:, None] - p[None], axis=2)
    near = d < 1e-3
    return bool((near.sum(axis=1) == 1).all() and (near.sum(axis=0) <= 1).all())


@pytest.mark.parametrize("spares", ["home", "hold", "land"])
def test_fewer_slots_than_uavs(spares):
    start = f4d.grid(16, 4.0, altitude_m=0.0)
    ring = f4d.circle(10, 12.0, altitude_m=15.0)
    wall = f4d.grid(16, 4.0, altitude_m=20.0, center_m=(0.0, 30.0))
    pl = f4d.plan([start, ring, wall], 2.0, spares=spares)
    s1, s2 = pl.stages
    assert len(s1.assignment.spares) == 6 and len(s2.assignment.spares) == 0  # the spares rejoin in the wall
    assert _held_by_one_uav(pl, 1, s1.end_time_s) and _held_by_one_uav(pl, 2, s2.end_time_s)
    assert pl.report.ok and _dense_min(pl.trajectory) >= 2.0 - 1e-6  # spares kept apart like everyone else
    spare_pos = pl.trajectory.positions_at([s1.end_time_s])[s1.assignment.spares, 0]
    if spares == "home":
        assert np.abs(spare_pos - start[s1.assignment.spares]).max() < 1e-9
    elif spares == "land":
        assert np.abs(spare_pos[:, 2]).max() < 1e-9


def test_more_slots_than_uavs_and_parking():
    fleet = f4d.circle(8, 10.0, altitude_m=10.0)
    big = f4d.grid(20, 4.0, altitude_m=20.0)
    small = f4d.line(5, 4.0, altitude_m=25.0)
    park = f4d.line(6, 4.0, altitude_m=0.0, center_m=(0.0, 40.0))
    pl = f4d.plan([fleet, big, small], 2.0, spares=("park", park))
    s1, s2 = pl.stages
    assert len(s1.assignment.empty_slots) == 12 and len(s1.assignment.spares) == 0
    assert len(s2.assignment.spares) == 3
    p = pl.trajectory.positions_at([s2.end_time_s])[s2.assignment.spares, 0]
    assert np.min(np.linalg.norm(p[:, None] - park[None], axis=2), axis=1).max() < 1e-9  # parked
    assert _held_by_one_uav(pl, 2, s2.end_time_s) and _dense_min(pl.trajectory) >= 2.0 - 1e-6
    with pytest.raises(f4d.InputError, match=r"^formation 2: 3 spare\(s\) but only 2 parking position\(s\)$"):
        f4d.plan([fleet, big, small], 2.0, spares=("park", park[:2]))


def test_spares_whose_place_is_taken_go_elsewhere_lost_ones_cannot():
    sphere = f4d.sphere(30, 8.0, altitude_m=20.0)
    ring = f4d.circle(10, 10.0, altitude_m=10.0)
    pl = f4d.plan([f4d.grid(30, 3.0), sphere, ring], 2.0, spares="land")  # some would land on top of each other
    spares = pl.stages[1].assignment.spares
    end = pl.trajectory.positions_at([pl.stages[1].end_time_s])[spares, 0]
    assert (np.abs(end[:, 2]) < 1e-9).any() and (end[:, 2] > 1.0).any()  # most land, the others hold
    assert pl.report.ok and _dense_min(pl.trajectory) >= 2.0 - 1e-6
    top, bottom = int(np.argmax(sphere[:, 2])), int(np.argmin(sphere[:, 2]))
    stacked = [u for u in range(30) if pl.stages[0].assignment.slot_of_uav[u] in (top, bottom)]
    with pytest.raises(
        f4d.InputError,
        match=r"^formation 2: lost UAV \d+ \(landing\) and lost UAV \d+ \(landing\) would "
        r"end 0\.\d+ m apart",
    ):
        f4d.plan([f4d.grid(30, 3.0), sphere, ring], 2.0, lost_uavs=stacked, lost_after_formation=1)


@pytest.fixture(scope="module")
def show(tmp_path_factory):
    """examples/show.toml planned once through the CLI: (its folder, what it printed)."""
    out = tmp_path_factory.mktemp("show") / "show"
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert main(["plan", str(EXAMPLES / "show.toml"), "--out", str(out)]) == 0
    return out, text.getvalue()


def test_replan_keeps_the_past_and_lands_the_lost(show, tmp_path, capsys):
    d, new = show[0], tmp_path / "q"
    assert main(["replan", str(d), "--lost", "5,40", "--at-formation", "2", "--out", str(new)]) == 0
    out = capsys.readouterr().out
    assert "re-planned 196 UAVs with UAV(s) 5, 40 lost at formation 2" in out and "unchanged before it" in out
    from formation4d.files import read_segments

    a, b = read_segments(d / "segments.csv"), read_segments(new / "segments.csv")
    doc = json.loads((new / "plan.json").read_text())
    cut = doc["stages"][1]["formed_at_s"]
    t = np.linspace(0.0, cut, 3001)
    assert np.abs(a.positions_at(t) - b.positions_at(t)).max() < 1e-9  # everything before formation 2 unchanged
    end = b.positions_at([b.times_s[-1]])[:, 0]
    slot2 = np.asarray(doc["scenario"]["formations"][2]["slots"])
    for u in (5, 40):  # landed straight below their formation-2 slot
        j = doc["stages"][1]["assignment"]["uav_to_slot"][u - 1] - 1
        assert np.abs(end[u - 1] - [slot2[j, 0], slot2[j, 1], 0.0]).max() < 1e-9
        assert all(s["assignment"]["uav_to_slot"][u - 1] is None for s in doc["stages"][2:])
    assert doc["verification"]["ok"] and doc["scenario"]["lost_uavs"] == [5, 40]
    assert main(["replan", str(new), "--lost", "7", "--at-formation", "3", "--out", str(tmp_path / "r")]) == 2
    assert "this plan already lost UAV(s) [5, 40]; re-plan from the original" in capsys.readouterr().err


def test_show_file(show, tmp_path, capsys):
    out, text = show
    assert "spares: " in text and "held 10 s" in text and "held 6 s" in text
    doc = json.loads((out / "plan.json").read_text())
    stages = doc["stages"]
    assert [len(s["spares"]) for s in stages] == [0, 76, 36, 0]
    assert [s["hold_s"] for s in stages] == [10.0, 6.0, 6.0, 0.0]
    assert all(s["leaves_at_s"] == pytest.approx(s["formed_at_s"] + s["hold_s"]) for s in stages)
    assert all(s["assignment"]["uav_to_slot"][u - 1] is None for s in stages for u in s["spares"])
    assert doc["verification"]["ok"] and all(f["formed"] for f in doc["verification"]["formations"])
    with pytest.raises(SystemExit) as exc:
        main(["plan", str(EXAMPLES / "show.toml"), "--out", str(tmp_path / "x"), "--spares", "park:nope.csv"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip() == "formation4d plan: error: argument --spares: nope.csv: no such file"
