"""Issue 12: no traceback for any input (one test per kind of bad input, each pinning its message), exit 3 for
bugs, and plan folders that are all or nothing under kill -9 and concurrent runs."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from formation4d.cli import main
from formation4d.files import MANIFEST, STORE, read_manifest, read_segments, read_trajectories, trajectories_csv


def _run(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _csv(path, rows):
    path.write_text("x,y,z\n" + "".join(",".join(f"{v:g}" for v in r) + "\n" for r in rows))
    return path


@pytest.fixture
def pair(tmp_path):
    a = _csv(tmp_path / "a.csv", [(0, 0, 10), (10, 0, 10)])
    b = _csv(tmp_path / "b.csv", [(0, 20, 10), (10, 20, 10)])
    return a, b


@pytest.fixture
def good_plan(tmp_path, pair, capsys):
    out = tmp_path / "good"
    assert _run(["plan", *pair, "--safe-distance", 2, "--out", out], capsys)[0] == 0
    return out


# ----------------------------------------------------------------------------------- bad CLI arguments / bounds


@pytest.mark.parametrize(
    "flag,value,message",
    [
        (
            "--speed",
            "1e11",
            "argument --speed: expected a number from 0.001 to 1000 (the documented bound), got '1e11'",
        ),
        ("--speed", "-1", "argument --speed: expected a positive number, got '-1'"),
        (
            "--safe-distance",
            "1e300",
            "argument --safe-distance: expected a number from 0.001 to 10000 (the documented bound), got '1e300'",
        ),
        ("--climb-speed", "nan", "argument --climb-speed: expected a positive number, got 'nan'"),
        (
            "--accel",
            "1e9",
            "argument --accel: expected a number from 0.001 to 10000 (the documented bound; or inf), got '1e9'",
        ),
    ],
)
def test_limit_out_of_bounds_is_exit_2_naming_the_bound(pair, tmp_path, capsys, flag, value, message):
    argv = ["plan", *pair, "--safe-distance", 2, "--out", tmp_path / "o"]
    argv += [flag, value]
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in argv])
    assert exc.value.code == 2
    assert capsys.readouterr().err == f"formation4d plan: error: {message}\n"
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["plan", "demo", "compare-methods"])
def test_out_is_an_existing_file(pair, tmp_path, capsys, command):
    f = tmp_path / "afile"
    f.write_text("mine")
    argv = {
        "plan": ["plan", *pair, "--safe-distance", 2],
        "demo": ["demo", "--no-figures"],
        "compare-methods": ["compare-methods", *pair, "--safe-distance", 2],
    }[command] + ["--out", f]
    rc, _, err = _run(argv, capsys)
    assert rc == 2
    assert err == f"formation4d: error: {f}: exists and is not a folder (expected an output folder)\n"
    assert f.read_text() == "mine"


def test_out_under_a_file(pair, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("mine")
    rc, _, err = _run(["plan", *pair, "--safe-distance", 2, "--out", f / "sub"], capsys)
    assert rc == 2
    assert err == f"formation4d: error: {f / 'sub'}: cannot create the output folder ({f} is a file)\n"


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root may write anywhere")
def test_out_not_writable(pair, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        rc, _, err = _run(["plan", *pair, "--safe-distance", 2, "--out", ro / "x"], capsys)
    finally:
        ro.chmod(0o755)
    assert rc == 2
    assert err == f"formation4d: error: {ro / 'x'}: cannot write there ({ro}: permission denied)\n"


# ----------------------------------------------------------------------------------------- TOML scenarios

_TWO = '[[formations]]\ncsv = "a.csv"\n[[formations]]\ncsv = "b.csv"\n'


@pytest.mark.parametrize(
    "text,message",
    [
        (
            "formations = [1, 2]\n",
            "formations[0] must be a table ([[formations]] with shape = ... or csv = ...), got 1",
        ),
        (
            '[limits]\nsafe_distance_m = 2\n[[formations]]\ncsv = 5\n[[formations]]\ncsv = "b.csv"\n',
            "formations[0] (formation 0): csv must be a file name (a string), got 5",
        ),
        (
            "[limits]\nsafe_distance_m = 2\n[planner]\nmethod = ['paper']\n" + _TWO,
            "[planner] method must be a string, got ['paper']",
        ),
        (
            "[limits]\nsafe_distance_m = 2\n[[formations]]\nshape = 'line'\nn = 1000000000\nspacing_m = 3\n"
            "[[formations]]\nshape = 'line'\nn = 2\nspacing_m = 3\n",
            "formations[0] (formation 0): n = 1000000000 is more than the fleet-size bound of 20000 UAVs",
        ),
        (
            "[limits]\nsafe_distance_m = 2\nspeed_mps = 1e11\n" + _TWO,
            "[limits] speed_mps must be from 0.001 to 1000 (the documented bound), got 100000000000.0",
        ),
        ("name = 5\n[limits]\nsafe_distance_m = 2\n" + _TWO, "name must be a string, got 5"),
        (
            "[limits]\nsafe_distance_m = 2\n[[formations]]\nshape = ['line']\n[[formations]]\ncsv = \"b.csv\"\n",
            "formations[0] (formation 0): unknown shape ['line'], expected one of line, circle, triangle, grid, "
            "sphere or "
            'a csv = "file"',
        ),
    ],
)
def test_bad_scenario_toml(pair, tmp_path, capsys, text, message):
    s = tmp_path / "s.toml"
    s.write_text(text)
    rc, _, err = _run(["plan", s, "--out", tmp_path / "o"], capsys)
    assert rc == 2
    assert err == f"formation4d: error: {s}: {message}\n"
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------------- plan.json read back


@pytest.mark.parametrize(
    "doc,message",
    [
        ([1], "the document: expected a JSON object, got [1]"),
        ({"scenario": None}, "scenario: expected an object, got null"),
        ({"scenario": {"n_uavs": 2, "safe_distance_m": 2}, "stages": "x"}, 'stages: expected a list, got "x"'),
        ({"scenario": {"n_uavs": 2, "safe_distance_m": 2}, "stages": [1, 2]}, "stages[0]: expected an object, got 1"),
        (
            {"scenario": {"n_uavs": 2, "safe_distance_m": 2, "speed_mps": "fast"}},
            'scenario.speed_mps: expected a positive number or null, got "fast"',
        ),
        (
            {"scenario": {"n_uavs": 2, "safe_distance_m": 2, "speed_mps": -5}},
            "scenario.speed_mps: expected a positive number or null, got -5",
        ),
        (
            {"scenario": {"n_uavs": 10**30, "safe_distance_m": 2}},
            "scenario.n_uavs: expected a whole number from 1 to 20000, got 1000000000000000000000000000000",
        ),
        (
            {
                "scenario": {"n_uavs": 2, "safe_distance_m": 2},
                "stages": [{"index": 1, "start_time_s": 5, "end_time_s": 1}],
            },
            "stages[0].end_time_s: expected at least start_time_s (5), got 1",
        ),
    ],
)
def test_export_of_a_malformed_plan_json(good_plan, tmp_path, capsys, doc, message):
    d = tmp_path / "e"
    d.mkdir()
    (d / "trajectories.csv").write_text((good_plan / "trajectories.csv").read_text())
    (d / "plan.json").write_text(json.dumps(doc))
    rc, _, err = _run(["export", d, "--format", "csv"], capsys)
    assert rc == 2
    assert err == f"formation4d: error: {d / 'plan.json'}: {message}\n"
    assert not (d / "export").exists()


# ------------------------------------------------------------------------------------------ verify inputs


@pytest.mark.parametrize(
    "text,message",
    [
        ("uav,t_s,x_m,y_m,z_m\n1,0,1e300,0,0\n1,1,0,0,0\n", "line 2 column x_m: 1e+300 is beyond the bound of 1e+06 m"),
        ("uav,t_s,x_m,y_m,z_m\n1,1e300,0,0,0\n", "line 2 column t_s: 1e+300 is beyond the bound of 1e+07 s"),
        (
            "uav,t_s,x_m,y_m,z_m\n" + str(10**30) + ",0,1,0,0\n",
            "line 2 column uav: expected a UAV number from 1 to 20000 (the fleet-size bound), got " + str(10**30),
        ),
        (
            "uav,t_s,x_m,y_m,z_m\n0,0,1,0,0\n",
            "line 2 column uav: expected a UAV number from 1 to 20000 (the fleet-size bound), got 0",
        ),
    ],
)
def test_verify_bad_trajectories(tmp_path, capsys, text, message):
    f = tmp_path / "t.csv"
    f.write_text(text)
    rc, _, err = _run(["verify", f, "--safe-distance", 1], capsys)
    assert rc == 2
    assert err == f"formation4d: error: {f}: {message}\n"


def test_verify_bad_segments(good_plan, tmp_path, capsys):
    lines = (good_plan / "segments.csv").read_text().splitlines()
    f = tmp_path / "s.csv"
    cells = lines[1].split(",")
    f.write_text("\n".join([lines[0], ",".join(["1e30"] + cells[1:])] + lines[2:]) + "\n")
    rc, _, err = _run(["verify", f, "--safe-distance", 1], capsys)
    assert rc == 2
    assert err == (
        f"formation4d: error: {f}: line 2 column uav: expected a UAV number from 1 to 20000 (the "
        "fleet-size bound), got 1e30\n"
    )
    f.write_text("\n".join([lines[0], ",".join(cells[:3] + ["1e300"] + cells[4:])] + lines[2:]) + "\n")
    rc, _, err = _run(["verify", f, "--safe-distance", 1], capsys)
    assert rc == 2
    assert err == f"formation4d: error: {f}: line 2 column x0: 1e+300 is beyond the bound of 1e+06\n"


# ---------------------------------------------------------------------------------------------- formations


@pytest.mark.parametrize(
    "rows,message",
    [
        (
            [(0, 20, 10), (10, 20, 10), (0, 20, 10)],
            "slots 1 and 3 coincide (every slot needs its own place, at least the safe distance 2 m from the others)",
        ),
        (
            [(0, 20, 10), (10, 20, 10), (1, 20, 10)],
            "slots 1 and 3 are 1.000 m apart, closer than the safe distance 2 m",
        ),
        (
            [(0, 20, 10), (10, 20, 10), (3e6, 20, 10)],
            "row 3 column x: 3e+06 m is beyond the bound of 1e+06 m from the origin",
        ),
    ],
)
def test_bad_target_formation(tmp_path, capsys, rows, message):
    a = _csv(tmp_path / "a.csv", [(0, 0, 10), (10, 0, 10), (20, 0, 10)])
    b = _csv(tmp_path / "b.csv", rows)
    rc, _, err = _run(["plan", a, b, "--safe-distance", 2, "--out", tmp_path / "o"], capsys)
    assert rc == 2
    assert err == f"formation4d: error: {b.name}: {message}\n"


def test_times_closer_than_a_nanosecond_still_ascend():
    text = trajectories_csv([(np.array([0.0, 1e-10, 2e-10, 1.0]), np.zeros((4, 3)))])
    times = [float(r.split(",")[1]) for r in text.splitlines()[1:]]
    assert times == sorted(set(times)) and len(times) == 4


# ------------------------------------------------------------------------------------------ exit 3: bugs


def test_internal_error_is_exit_3_one_line_traceback_only_with_debug(pair, tmp_path, capsys, monkeypatch):
    import formation4d.cli.plan as cli_plan

    def broken(*a, **k):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(cli_plan, "plan", broken)
    rc, _, err = _run(["plan", *pair, "--safe-distance", 2, "--out", tmp_path / "o"], capsys)
    assert rc == 3
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("formation4d: internal error (a bug in formation4d ")
    assert "ZeroDivisionError: division by zero; please report it" in err and "--debug" in err
    rc, _, err = _run(["--debug", "plan", *pair, "--safe-distance", 2, "--out", tmp_path / "o"], capsys)
    assert rc == 3 and err.startswith("Traceback (most recent call last):") and "in broken" in err


# ------------------------------------------------------------------------------------- manifest, user files


def test_user_files_stay_and_only_our_names_are_replaced(pair, tmp_path, capsys):
    out = tmp_path / "o"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "mine.png").write_text("user")
    (out / "export").mkdir()
    (out / "export" / "mine.kml").write_text("user")
    for _ in range(2):
        assert _run(["plan", *pair, "--safe-distance", 2, "--out", out], capsys)[0] == 0
    assert (out / "figures" / "mine.png").read_text() == "user"
    assert (out / "export" / "mine.kml").read_text() == "user"
    man = read_manifest(out)
    assert man["names"] == [MANIFEST, "plan.json", "segments.csv", "trajectories.csv", "waypoints"]
    assert _store_is_clean(out)


def test_export_then_replan_drops_our_export_keeps_plan_complete(pair, tmp_path, capsys):
    out = tmp_path / "o"
    assert _run(["plan", *pair, "--safe-distance", 2, "--out", out], capsys)[0] == 0
    assert _run(["export", out, "--format", "csv"], capsys)[0] == 0
    assert (out / "export" / "fleet.csv").exists() and "export" in read_manifest(out)["names"]
    assert (out / "trajectories.csv").exists()  # the export run carried the plan over
    assert _run(["plan", *pair, "--safe-distance", 2, "--out", out], capsys)[0] == 0
    assert not (out / "export").exists() and not (out / "export").is_symlink()


def test_stale_generations_of_killed_runs_are_cleaned(pair, tmp_path, capsys):
    out = tmp_path / "o"
    assert _run(["plan", *pair, "--safe-distance", 2, "--out", out], capsys)[0] == 0
    stale = out / STORE / "gen-killed"
    (stale / "waypoints").mkdir(parents=True)
    (stale / "trajectories.csv").write_text("half")
    os.symlink(f"{STORE}/current/figures", out / "figures")  # a link made by a run killed before its switch
    (tmp_path / ".formation4d-old").mkdir()  # a staging folder of formation4d <= 0.1, an hour old
    os.utime(tmp_path / ".formation4d-old", (time.time() - 3600,) * 2)
    assert _run(["plan", *pair, "--safe-distance", 2, "--out", out], capsys)[0] == 0
    assert not stale.exists() and not (out / "figures").is_symlink()
    assert not (tmp_path / ".formation4d-old").exists()


# -------------------------------------------------------------------------- kill -9 and concurrent writers


def _fleet(tmp_path, n, dx):
    k = np.arange(n)
    a = _csv(tmp_path / f"a{n}.csv", np.column_stack([(k % 20) * 3.0, (k // 20) * 3.0, np.full(n, 10.0)]))
    b = _csv(tmp_path / f"b{n}.csv", np.column_stack([(k % 20) * 3.0 + dx, (k // 20) * 3.0, np.full(n, 10.0)]))
    return [str(a), str(b)]


def _check_complete(out: Path) -> int:
    """The folder holds one complete plan: manifest hashes match, the three files agree on the fleet."""
    import hashlib

    man = read_manifest(out) if (out / STORE).exists() else json.loads((out / MANIFEST).read_text())
    assert man is not None
    for rel, meta in man["files"].items():
        assert hashlib.sha256((out / rel).read_bytes()).hexdigest() == meta["sha256"], rel
    n = len(read_trajectories(out / "trajectories.csv"))
    assert read_segments(out / "segments.csv").n_uavs == n
    assert json.loads((out / "plan.json").read_text())["scenario"]["n_uavs"] == n
    assert len(list((out / "waypoints").iterdir())) == n
    return n


def _store_is_clean(out):
    store = out / STORE
    kept = {"current", "previous", "lock", os.readlink(store / "current")}
    if (store / "previous").is_symlink():
        kept.add(os.readlink(store / "previous"))
    return {p.name for p in store.iterdir()} <= kept


def _cli(*args):
    return [sys.executable, "-m", "formation4d", *map(str, args)]


def _forked(argv) -> int:
    """``formation4d ARGV`` (``main``) in a forked child, its output discarded; returns the child's pid. The child
    has everything imported already, so it starts planning at once: a kill lands in the planning and the writing
    (a fresh interpreter spends most of its run importing numpy and scipy). Each child is its own process, as
    with ``python -m formation4d``: kill -9 stops it without any cleanup, and concurrent children take the
    folder's lock against each other."""
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        rc = 3
        try:
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.dup2(null, 2)
            sys.stdout = sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - the child exits below
            rc = main([str(a) for a in argv])
        finally:
            os._exit(rc)
    return pid


def _exit_code(pid) -> int:
    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])


def test_sigkill_at_random_instants_never_loses_the_plan(tmp_path):
    out = tmp_path / "o"
    plans = [_fleet(tmp_path, 300, 40.0), _fleet(tmp_path, 320, 50.0)]
    argv = [["plan", *plans[k], "--safe-distance", 2, "--out", out] for k in (0, 1)]
    assert _exit_code(_forked(argv[0])) == 0
    t0 = time.perf_counter()
    assert _exit_code(_forked(argv[1])) == 0
    full = time.perf_counter() - t0
    rng = random.Random(12)
    kills = mid_write = 0
    for k in range(60):  # until 24 runs were killed (a loaded machine finishes some runs before the kill)
        if kills >= 24:
            break
        pid = _forked(argv[k % 2])
        time.sleep(rng.uniform(0.2, 0.9) * full)
        if os.waitpid(pid, os.WNOHANG)[0] == 0:  # still running (else the call has reaped it)
            os.kill(pid, signal.SIGKILL)
            kills += 1
            os.waitpid(pid, 0)
        mid_write += not _store_is_clean(out)
        assert _check_complete(out) in (300, 320)
    assert kills >= 20
    # the next run -- the command itself, a fresh interpreter -- cleans up what the killed ones left
    subprocess.run(_cli("plan", *plans[0], "--safe-distance", 2, "--out", out), check=True, capture_output=True)
    assert _check_complete(out) == 300
    assert _store_is_clean(out)
    print(f"{kills} kills, {mid_write} left a half-written generation; the plan was complete after every one")


def _careful_reader(out, stop, results):
    """A careful reader, in a process of its own: resolves the current generation once, reads the whole plan
    from it, again and again until ``stop``; sends back (plans seen, problems)."""
    seen, problems = [], []
    while not stop.is_set():
        if not ((out / "trajectories.csv").exists() and (out / "plan.json").exists()):
            problems.append("a plan file was missing")
        name = os.readlink(out / STORE / "current")
        try:
            seen.append(_check_complete(out / STORE / name))
        except Exception as exc:  # noqa: BLE001 - collected and asserted below
            live = {
                os.readlink(out / STORE / link) for link in ("current", "previous") if (out / STORE / link).is_symlink()
            }
            if name in live:  # a generation retired by two switches during a slow read is fine; not this
                problems.append(repr(exc))
    results.send((seen, problems))


def test_two_concurrent_runs_into_one_folder(tmp_path):
    import multiprocessing

    out = tmp_path / "o"
    plans = [_fleet(tmp_path, 200, 40.0), _fleet(tmp_path, 220, 50.0)]
    assert _exit_code(_forked(["plan", *plans[0], "--safe-distance", 2, "--out", out])) == 0
    ctx = multiprocessing.get_context("fork")
    stop = ctx.Event()
    results, send = ctx.Pipe(duplex=False)
    reader = ctx.Process(target=_careful_reader, args=(out, stop, send))
    reader.start()
    send.close()  # the reader's end only: should it die, recv() below raises instead of waiting forever
    try:
        for _ in range(4):
            pids = [_forked(["plan", *plans[k], "--safe-distance", 2, "--out", out]) for k in (0, 1)]
            assert [_exit_code(pid) for pid in pids] == [0, 0]
    finally:
        stop.set()
        seen, problems = results.recv()
        reader.join()
    assert not problems, problems[:3]
    assert _check_complete(out) in (200, 220) and seen
    assert _store_is_clean(out)
