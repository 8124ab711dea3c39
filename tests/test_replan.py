"""``formation4d replan``: only the stages after formation K are planned (the prefix is DIR's own motion and stage
facts), the whole joined motion is verified, the prefix is checked -- and the result is what planning the whole
sequence with ``lost_uavs`` gives."""

import importlib
import json

import numpy as np
import pytest

import formation4d as f4d
from formation4d.avoidance import StageMotion
from formation4d.cli import main
from formation4d.cli.plan import plan_files
from formation4d.cli.replan import prefix_from_folder, replan_kwargs, replan_plan
from formation4d.files import PLAN_OUTPUTS, read_plan_json, read_segments, write_outputs
from formation4d.plan import PlanPrefix
from formation4d.trajectory import Trajectory

TIMING = ("assignment_time_s", "avoidance_time_s")  # how long planning took: the only facts allowed to differ


def _show():
    start = f4d.grid(16, 4.0, altitude_m=0.0)
    ring = f4d.circle(10, 12.0, altitude_m=15.0)  # 6 spares
    wall = f4d.grid(16, 4.0, altitude_m=20.0, center_m=(0.0, 30.0))
    return [start, ring, wall, start], ["ground", "ring", "wall", "landing"]


@pytest.fixture(scope="module", params=["smooth", "idealised"])
def folder(request, tmp_path_factory):
    forms, names = _show()
    kw = {} if request.param == "smooth" else {"accel_mps2": float("inf"), "climb_accel_mps2": float("inf")}
    pl = f4d.plan(forms, 2.0, names=names, hold_s=[2.0, 3.0, 0.0, 1.5], **kw)
    d = tmp_path_factory.mktemp(request.param) / "show"
    write_outputs(d, plan_files(pl, "small show", names), remove=PLAN_OUTPUTS)
    return d


def _facts(pl, names):
    doc = json.loads(plan_files(pl, "small show", names)["plan.json"])
    for s in doc["stages"]:
        for key in TIMING:
            s.pop(key)
    return doc


def _rows(segments_text):
    return np.array([[float(v) for v in r.split(",")] for r in segments_text.splitlines()[1:]])


def _instants(*trajs):
    end = max(float(t.times_s[-1]) for t in trajs)
    return np.unique(np.concatenate([t.times_s for t in trajs] + [np.linspace(0.0, end, 2001)]))


@pytest.mark.parametrize("k, lost", [(0, [2, 9]), (1, [2, 9]), (2, [4]), (1, [0, 5, 12])])
def test_prefix_path_is_the_whole_sequence_replan(folder, k, lost):
    """Stage facts, verification report, notes, settings and motion equal those of plan() on every formation."""
    doc = read_plan_json(folder / "plan.json")
    old = read_segments(folder / "segments.csv")
    forms, names, kw = replan_kwargs(doc, str(folder))
    whole = f4d.plan(forms, names=names, lost_uavs=lost, lost_after_formation=k, **kw)  # the API keeps working
    new = replan_plan(doc, old, lost, k, str(folder))
    assert new.report.ok and whole.report.ok
    assert _facts(new, names) == _facts(whole, names)
    t = _instants(new.trajectory, whole.trajectory)
    assert np.abs(new.trajectory.positions_at(t) - whole.trajectory.positions_at(t)).max() < 1e-9
    assert np.array_equal(_rows(plan_files(new, "s", names)["segments.csv"]),  # the same numbers (0.0 == -0.0)
                          _rows(plan_files(whole, "s", names)["segments.csv"]))
    assert [s.index for s in new.stages] == list(range(1, len(forms)))
    assert new.settings["lost_uavs"] == [u + 1 for u in lost] and new.settings["lost_after_formation"] == k


@pytest.mark.parametrize("k", [0, 1, 2])
def test_prefix_is_dirs_own_motion_exactly(folder, tmp_path, capsys, k):
    """Up to leaving formation K the written plan is DIR's: the same segments.csv rows, the same positions at
    every breakpoint and instant, the same stage entries; after it the lost UAVs land and stay."""
    new = tmp_path / "new"
    assert main(["replan", str(folder), "--lost", "3,10", "--at-formation", str(k), "--out", str(new)]) == 0
    assert f"lost at formation {k}" in capsys.readouterr().out
    a, b = read_plan_json(folder / "plan.json"), read_plan_json(new / "plan.json")
    cut = b["stages"][k - 1]["leaves_at_s"] if k else b["scenario"]["holds_s"][0]
    for sa, sb in zip(a["stages"][:k], b["stages"][:k]):  # timings too: the kept stages are DIR's, not re-planned
        assert sb["spares"] == [u for u in sa["spares"] if u not in (3, 10)]  # plan.json lists no lost UAV as spare
        assert {**sa, "spares": None} == {**sb, "spares": None}
    old, rep = read_segments(folder / "segments.csv"), read_segments(new / "segments.csv")
    t = _instants(old, rep)
    t = t[t <= cut]
    assert np.array_equal(old.positions_at(t), rep.positions_at(t))  # bit for bit
    rows = lambda p: {r for r in p.read_text().splitlines()[1:] if float(r.split(",")[2]) < cut}  # noqa: E731
    assert rows(folder / "segments.csv") <= rows(new / "segments.csv") | _across(new, cut)
    end = rep.positions_at([rep.times_s[-1]])[:, 0]
    at_k = rep.positions_at([cut])[:, 0]
    for u in (3, 10):
        assert np.abs(end[u - 1] - [at_k[u - 1, 0], at_k[u - 1, 1], 0.0]).max() < 1e-9  # landed straight below
        assert all(s["assignment"]["uav_to_slot"][u - 1] is None for s in b["stages"][k:])
    assert b["verification"]["ok"] and len(b["verification"]["formations"]) == 4
    assert b["verification"]["duration_s"] == pytest.approx(b["stages"][-1]["leaves_at_s"])


def _across(d, cut):
    """Rows of d's segments.csv that run across ``cut`` (a hover merged over the junction)."""
    return {r for r in (d / "segments.csv").read_text().splitlines()[1:]
            if float(r.split(",")[1]) < cut < float(r.split(",")[2])}


def test_a_prefix_that_drifts_from_dir_is_refused(folder, tmp_path, capsys, monkeypatch):
    """The explicit check: a bug that moved the kept motion by 0.1 mm (which the verifier cannot tell: within
    its slot tolerance, nobody closer) is caught, exit 2, nothing written."""
    import formation4d.cli.replan as rp

    real = rp.prefix_from_folder

    def drifting(doc, traj, k, forms, where="DIR"):
        p = real(doc, traj, k, forms, where)
        c = np.array(p.trajectory.coeffs)
        c[4, :, 0, 0] += 1e-4  # UAV 5, every piece, 0.1 mm east
        moved = np.array(p.positions_m)
        moved[4, 0] += 1e-4
        return rp.PlanPrefix(p.stages, Trajectory(p.trajectory.times_s, c), moved)

    monkeypatch.setattr(rp, "prefix_from_folder", drifting)
    out = tmp_path / "new"
    assert main(["replan", str(folder), "--lost", "3", "--at-formation", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("formation4d: error: ")
    assert "does not keep the plan up to formation 1 (off by 0.0001 m)" in err
    assert len(err.splitlines()) == 1 and not (out / "plan.json").exists()


def test_the_new_stages_are_verified(folder, tmp_path, capsys, monkeypatch):
    """An avoidance method that sends every UAV through one point in the re-planned stages: the verifier of the
    joined motion rejects it (exit 1, nothing written) -- the suffix is never taken on trust."""
    plan_mod = importlib.import_module("formation4d.plan")

    def through_one_point(starts, goals, limits):
        n = len(starts)
        mid = np.repeat(starts.mean(axis=0)[None, None], n, axis=0)
        pos = np.concatenate([starts[:, None], mid, goals[:, None]], axis=1)
        return StageMotion(np.array([0.0, 20.0, 40.0]), pos, np.zeros(n, np.int64), np.zeros(n), "straight")

    monkeypatch.setattr(plan_mod, "get_method", lambda method, strategy: through_one_point)
    out = tmp_path / "new"
    assert main(["replan", str(folder), "--lost", "3", "--at-formation", "2", "--out", str(out)]) == 1
    assert "no safe plan" in capsys.readouterr().err and not (out / "plan.json").exists()


def test_the_whole_joined_motion_goes_to_the_verifier(folder, monkeypatch):
    plan_mod = importlib.import_module("formation4d.plan")
    seen = []
    real = plan_mod.verify_trajectory

    def spy(traj, *a, **kw):
        seen.append(traj)
        return real(traj, *a, **kw)

    doc = read_plan_json(folder / "plan.json")
    if doc["scenario"]["accel_mps2"] is None:
        pytest.skip("the idealised time law verifies its waypoints (verify_waypoints), checked above")
    monkeypatch.setattr(plan_mod, "verify_trajectory", spy)
    pl = replan_plan(doc, read_segments(folder / "segments.csv"), [2], 1, str(folder))
    assert seen and seen[-1] is pl.trajectory
    assert seen[-1].times_s[0] == 0.0 and seen[-1].times_s[-1] == pytest.approx(pl.duration_s)


def test_segments_that_disagree_with_plan_json_are_refused(folder, tmp_path, capsys):
    """DIR's segments.csv must put every UAV at its formation-K slot: else one clear line, exit 2."""
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "plan.json").write_text((folder / "plan.json").read_text())
    doc = json.loads((folder / "plan.json").read_text())
    slot = doc["stages"][0]["assignment"]["uav_to_slot"]
    other = json.loads((folder / "plan.json").read_text())
    other["stages"][0]["assignment"]["uav_to_slot"] = [slot[1], slot[0]] + slot[2:]  # UAVs 1 and 2 swapped
    (bad / "plan.json").write_text(json.dumps(other))
    (bad / "segments.csv").write_text((folder / "segments.csv").read_text())
    assert main(["replan", str(bad), "--lost", "5", "--at-formation", "1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "segments.csv does not put UAV 1 at its place in formation 1" in err and "disagree" in err


def test_prefix_checks(folder):
    doc = read_plan_json(folder / "plan.json")
    old = read_segments(folder / "segments.csv")
    forms, names, kw = replan_kwargs(doc, "d")
    p = prefix_from_folder(doc, old, 2, forms)
    with pytest.raises(f4d.InputError, match=r"lost at formation 1, inside the kept prefix \(formations 0\.\.2\)"):
        f4d.plan(forms, names=names, lost_uavs=[1], lost_after_formation=1, prefix=p, **kw)
    with pytest.raises(f4d.InputError, match=r"positions at formation 2 are 1 m from where its motion ends"):
        f4d.plan(forms, names=names, prefix=PlanPrefix(p.stages, p.trajectory, p.positions_m + [1.0, 0, 0]), **kw)
    with pytest.raises(f4d.InputError, match=r"^prefix: it keeps 2 stage\(s\) of 2: nothing is left to plan$"):
        f4d.plan(forms[:3], names=names[:3], prefix=p, **{**kw, "hold_s": kw["hold_s"][:3]})
    pl = f4d.plan(forms, names=names, prefix=p, **kw)  # no loss: formation 3 re-planned from the kept prefix
    assert pl.report.ok and np.abs(pl.trajectory.positions_at([pl.duration_s]) -
                                   old.positions_at([old.times_s[-1]])).max() < 1e-9


def test_replan_of_a_plan_made_with_a_position_error(tmp_path, capsys):
    """plan.json records the default layer spacing as the safe distance; with a position error the layers were
    wider, so the re-plan must take the default again (it refused: 'layer_spacing_m must be at least 2.2 m')."""
    forms, names = _show()
    pl = f4d.plan(forms, 2.0, names=names, hold_s=[0.0, 3.0, 0.0, 1.5], spares="land", position_error_m=0.1)
    d = tmp_path / "p"
    write_outputs(d, plan_files(pl, "margins", names), remove=PLAN_OUTPUTS)
    doc = read_plan_json(d / "plan.json")
    forms, names, kw = replan_kwargs(doc, str(d))
    assert kw["layer_spacing_m"] is None
    whole = f4d.plan(forms, names=names, lost_uavs=[2], lost_after_formation=1, **kw)
    new = replan_plan(doc, read_segments(d / "segments.csv"), [2], 1, str(d))
    assert _facts(new, names) == _facts(whole, names) and new.report.margins is not None
    assert main(["replan", str(d), "--lost", "3", "--at-formation", "1", "--out", str(tmp_path / "q")]) == 0
    assert "unchanged before it" in capsys.readouterr().out
