"""Settings as data: one definition per setting (formation4d.settings), and the CLI, the scenario files, the API,
plan.json's echo and replan all agreeing with it."""

import json
import math
from dataclasses import MISSING, fields

import numpy as np
import pytest

import formation4d as f4d
from formation4d.cli import build_parser, main
from formation4d.cli.args import resolve_settings
from formation4d.files import read_plan_json
from formation4d.replan import replan_settings
from formation4d.scenario import parse_scenario
from formation4d.settings import (
    GROUPS,
    Limits,
    Margins,
    Planner,
    Settings,
    Show,
    echo,
    from_echo,
    resolve,
    setting_fields,
)

SAFE = 2.0
START = f4d.grid(4, 4.0, altitude_m=0.0)
RING = f4d.circle(3, 6.0, altitude_m=10.0)  # fewer slots than UAVs: one spare, so the spares default shows


def _csvs(tmp_path):
    paths = []
    for k, f in enumerate((START, RING)):
        p = tmp_path / f"f{k}.csv"
        p.write_text("x,y,z\n" + "".join(f"{x!r},{y!r},{z!r}\n" for x, y, z in f.tolist()))
        paths.append(str(p))
    return paths


def _toml(tmp_path, paths, planner=""):
    p = tmp_path / "s.toml"
    p.write_text(
        f"[limits]\nsafe_distance_m = {SAFE}\n{planner}\n"
        + "".join(f'[[formations]]\nname = "f{k}.csv"\ncsv = "{q}"\n' for k, q in enumerate(paths))
    )
    return str(p)


def _echo(folder):
    sc = read_plan_json(folder / "plan.json")["scenario"]
    return {k: v for k, v in sc.items() if k not in ("name", "formations")}


def test_every_setting_is_defined_once_with_unit_help_and_group():
    names = [f.name for _, cls in GROUPS for f in fields(cls)]
    assert len(names) == len(set(names)) == len(setting_fields())  # flat names are unique across the groups
    for name, (_group, f) in setting_fields().items():
        meta = f.metadata
        assert meta["help"], name
        assert meta["kind"] in ("number", "choice", "spares", "holds", "time_of_day", "api"), name
        assert meta["flag"] is None or meta["flag"].startswith("--"), name
        assert meta["toml"] in (None, "limits", "planner"), name
        if meta["kind"] in ("number", "holds"):
            assert meta["unit"], name  # a number says its unit
    assert setting_fields()["safe_distance_m"][1].default is MISSING  # the one required setting


def test_cli_toml_and_api_defaults_agree_for_every_setting(tmp_path):
    """The same two formations planned by `formation4d plan` with CSVs and no flag but --safe-distance, by a
    minimal scenario .toml, and by plan() with only the safe distance: plan.json echoes every setting, and the
    three echoes are the settings' defaults (spares: home everywhere)."""
    paths = _csvs(tmp_path)
    assert main(["plan", *paths, "--safe-distance", str(SAFE), "--out", str(tmp_path / "cli")]) == 0
    assert main(["plan", _toml(tmp_path, paths), "--out", str(tmp_path / "toml")]) == 0
    pl = f4d.plan([START, RING], SAFE)
    defaults = Settings(Limits(SAFE))
    want = echo(Settings(defaults.limits, defaults.margins, Show(hold_s=(0.0, 0.0)), defaults.planner))
    api = {
        k: v
        for k, v in json.loads(f4d.cli.plan_files(pl, "", None)["plan.json"])["scenario"].items()
        if k not in ("name", "formations")
    }
    cli, toml = _echo(tmp_path / "cli"), _echo(tmp_path / "toml")
    assert cli == toml == api
    assert {k: cli[k] for k in want} == want and set(want) <= set(cli)
    assert cli["spares"] == "home" and pl.settings.show.spares == "home"
    spare = pl.stages[0].assignment.spares
    assert len(spare) == 1  # and it went home: back to where it took off
    assert np.abs(pl.trajectory.positions_at([pl.stages[0].end_time_s])[spare, 0] - START[spare]).max() < 1e-9


def test_argparse_and_scenarios_add_no_default_of_their_own():
    """A flag not given is None and a scenario sets only what it says: every default comes from the settings,
    and the help text names the field's default."""
    parser = build_parser()
    plan_parser = parser._subparsers._group_actions[0].choices["plan"]
    actions = {a.dest: a for a in plan_parser._actions}
    for name, (_group, f) in setting_fields().items():
        if f.metadata["flag"] is None:
            assert name not in actions
            continue
        a = actions[name]
        assert a.option_strings == [f.metadata["flag"]] and a.default is None, name
        if f.default is None:  # the help says what none means
            assert "default" in a.help, (name, a.help)
        elif f.default is not MISSING:
            shown = f"{f.default:g}" if isinstance(f.default, float) else f.default
            assert f"default {shown}" in a.help or f"else {shown}" in a.help, (name, a.help)
    args = plan_parser.parse_args(["a.csv", "b.csv", "--out", "x", "--safe-distance", "2"])
    assert resolve_settings(args, {}) == {"safe_distance_m": 2.0}
    sc = parse_scenario(
        '[limits]\nsafe_distance_m = 2\n[[formations]]\nshape = "line"\nn = 2\nspacing_m = 3.0\n'
        '[[formations]]\nshape = "line"\nn = 2\nspacing_m = 4.0\n'
    )
    assert sc.settings == {"safe_distance_m": 2.0}
    assert resolve(**sc.settings) == resolve(**resolve_settings(args, {})) == Settings(Limits(2.0))
    assert "(default home)" in actions["spares"].help


NON_DEFAULT = dict(
    safe_distance_m=2.5,
    speed_mps=6.0,
    climb_speed_mps=3.0,
    layer_spacing_m=9.0,
    accel_mps2=2.5,
    climb_accel_mps2=1.5,
    jerk_mps3=4.0,
    vertical_safe_distance_m=4.0,
    position_error_m=0.1,
    start_jitter_s=0.2,
    hold_s=3.0,
    spares="land",
    ground_z_m=-1.0,
    firmware="ardupilot",
    method="paper",
    strategy=None,
    cost="distance",
    profile="mission",
)


def test_every_flag_and_every_scenario_key_reach_their_setting(tmp_path):
    """Each setting with a flag or a TOML key, given a value that is not its default, arrives at that field."""
    toml_keys = {n: v for n, v in NON_DEFAULT.items() if setting_fields()[n][1].metadata["toml"] and v is not None}
    limits = "".join(
        f"{k} = {v!r}\n" for k, v in toml_keys.items() if setting_fields()[k][1].metadata["toml"] == "limits"
    )
    planner = "".join(
        f"{k} = {json.dumps(v)}\n" for k, v in toml_keys.items() if setting_fields()[k][1].metadata["toml"] == "planner"
    )
    sc = parse_scenario(
        f'[limits]\n{limits}[planner]\n{planner}[[formations]]\nshape = "line"\nn = 2\n'
        'spacing_m = 9.0\n[[formations]]\nshape = "line"\nn = 2\nspacing_m = 12.0\n'
    )
    want = resolve(**NON_DEFAULT)
    assert resolve(**sc.settings) == want
    argv = []
    for name, v in NON_DEFAULT.items():
        flag = setting_fields()[name][1].metadata["flag"]
        if flag and v is not None:
            argv += [flag, str(v)]
    plan_parser = build_parser()._subparsers._group_actions[0].choices["plan"]
    args = plan_parser.parse_args(["a.csv", "b.csv", "--out", "x", *argv])
    assert resolve(**resolve_settings(args, {})) == want
    for name, (group, _f) in setting_fields().items():  # and they are not the defaults (else the test proves nothing)
        if name in NON_DEFAULT and NON_DEFAULT[name] is not None:
            dflt = getattr(getattr(Settings(Limits(1.0)), group), name)
            assert getattr(getattr(want, group), name) != dflt, name


@pytest.mark.parametrize(
    "s",
    [
        Settings(Limits(2.0)),
        Settings(
            Limits(2.0, accel_mps2=math.inf, climb_accel_mps2=math.inf),
            Margins(0.25, 0.0),
            Show(hold_s=(1.0, 2.0, 0.0), spares="hold", ground_z_m=3.5),
            Planner("paper", None, "distance"),
        ),
        Settings(
            Limits(5.0, 4.0, 2.0, layer_spacing_m=16.0, jerk_mps3=3.0, vertical_safe_distance_m=15.0),
            Margins(0.0, 0.5),
            Show(hold_s=(0.0, 6.0), spares=("park", [[0.0, 1.0, 0.0], [3.0, 1.0, 0.0]])),
            Planner("layers", "stagger", "squared", "mission"),
        ),
        Settings(Limits(2.0), show=Show(lost_uavs=(4, 1), lost_after_formation=1)),
    ],
)
def test_echo_round_trips_to_the_same_settings(s):
    """plan.json's echo (through JSON text) reads back to exactly the settings it records."""
    assert from_echo(json.loads(json.dumps(echo(s)))) == s


def test_a_plans_echo_round_trips_through_replan(tmp_path):
    """A plan folder written with non-default settings: replan reads the same Settings back from plan.json, and
    planning with them reproduces the plan's echo."""
    forms = [START, RING, START]
    pl = f4d.plan(
        forms,
        2.0,
        names=["a", "b", "c"],
        hold_s=[1.0, 2.0, 0.5],
        spares="land",
        ground_z_m=-0.5,
        position_error_m=0.05,
        jerk_mps3=5.0,
        cost="distance",
        speed_mps=4.0,
        layer_spacing_m=3.0,
    )
    d = tmp_path / "p"
    d.mkdir()
    (d / "plan.json").write_text(f4d.cli.plan_files(pl, "p", ["a", "b", "c"])["plan.json"])
    got_forms, names, s = replan_settings(read_plan_json(d / "plan.json"), str(d))
    assert s == pl.settings and names == ["a", "b", "c"]
    assert all(np.array_equal(a, b) for a, b in zip(got_forms, forms))
    again = f4d.plan(got_forms, s.limits, s.margins, s.show, s.planner, names=names)
    assert again.settings == pl.settings and echo(again.settings) == echo(pl.settings)


def test_resolve_puts_each_override_on_its_group():
    s = resolve(
        Limits(2.0, speed_mps=7.0),
        show=Show(spares="hold"),
        speed_mps=8.0,
        spares="land",
        cost="distance",
        position_error_m=0.5,
    )
    assert s.limits.speed_mps == 8.0 and s.limits.safe_distance_m == 2.0  # the override wins over the group
    assert s.show.spares == "land" and s.planner.cost == "distance" and s.margins.position_error_m == 0.5
    assert resolve(3) == resolve(safe_distance_m=3.0) == Settings(Limits(3.0))
    with pytest.raises(TypeError, match="unexpected keyword argument 'speed'"):
        resolve(2.0, speed=3.0)
    with pytest.raises(TypeError, match="no safe distance"):
        resolve(speed_mps=3.0)
    with pytest.raises(TypeError, match="unexpected keyword argument 'speed'"):
        f4d.plan([START, RING], 2.0, speed=3.0)


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(position_error_m=-1.0), "position_error_m must be a finite number >= 0, got -1.0"),
        (dict(start_jitter_s=math.nan), "start_jitter_s must be a finite number >= 0, got nan"),
        (dict(spares="away"), "spares: expected home, land, hold or park:FILE.csv, got 'away'"),
        (
            dict(spares=("park", [[0.0, 1.0]])),
            r"spares: parking positions must be (K, 3) finite numbers, got shape (1, 2)",
        ),
        (dict(ground_z_m=math.inf), "ground_z_m must be a finite number, got inf"),
        (dict(hold_s=[1.0, 2.0, 3.0]), "hold_s: expected one hold per formation (2), got 3"),
        (dict(hold_s=-1.0), "hold_s: formation 1: expected seconds from 0 to 86400, got -1.0"),
        (dict(speed_mps=0.0), "speed_mps must be a positive finite number, got 0.0"),
        (dict(profile="fast"), "unknown profile 'fast', expected one of shared, mission"),
    ],
)
def test_bad_settings_say_what_and_where(kw, message):
    with pytest.raises(f4d.InputError) as exc:
        f4d.plan([START, RING], 2.0, **kw)
    assert str(exc.value) == message


def settings_table() -> str:
    """The Markdown table of every setting, from its definition (what docs/settings.md shows)."""
    rows = ["| setting | group | default | unit | bounds | CLI flag | scenario key |", "|---|---|---|---|---|---|---|"]
    for name, (group, f) in setting_fields().items():
        m = f.metadata
        default = (
            "required"
            if f.default is MISSING
            else "none"
            if f.default is None
            else (f"{f.default:g}" if isinstance(f.default, float) else str(f.default) if f.default != () else "none")
        )
        bounds = (
            ""
            if m["bounds"] is None
            else f"{m['bounds'][0]:g} .. {m['bounds'][1]:g}" + (" or inf" if m["inf_ok"] else "")
        )
        rows.append(
            f"| `{name}` | {group} | {default} | {m['unit'] or ''} | {bounds} | "
            f"{'`' + m['flag'] + '`' if m['flag'] else 'API only'} | "
            f"{'`[' + m['toml'] + '] ' + name + '`' if m['toml'] else ''} |"
        )
    return "\n".join(rows) + "\n"


def test_the_docs_table_of_settings_is_their_definitions():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "settings.md").read_text(encoding="utf-8")
    table = text.split("<!-- settings table -->\n", 2)[1]
    assert table == settings_table(), "docs/settings.md is stale: paste tests/test_settings.py settings_table()"


GATED_TOML = '[limits]\nsafe_distance_m = 2.0\n[planner]\nfirmware = "ardupilot"\nstart_time_utc_s = {start}\n'


@pytest.mark.parametrize("start", ["12:30:05", '"12:30:05"', "45005"])
def test_firmware_and_start_time_in_a_scenario_file(start, tmp_path, capsys):
    """[planner] firmware and start_time_utc_s (a TOML time, the text HH:MM:SS or whole seconds) reach the same
    Show as --firmware ardupilot --start-time 12:30:05; a flag overrides the file; the echo reads back."""
    paths = _csvs(tmp_path)
    text = GATED_TOML.format(start=start) + "".join(
        f'[[formations]]\nname = "f{k}"\ncsv = "{q}"\n' for k, q in enumerate(paths)
    )
    sc = parse_scenario(text)
    assert sc.settings == {"safe_distance_m": 2.0, "firmware": "ardupilot", "start_time_utc_s": 45005.0}
    want = Settings(Limits(2.0), show=Show(firmware="ardupilot", start_time_utc_s=45005.0))
    assert resolve(**sc.settings) == want and from_echo(json.loads(json.dumps(echo(want)))) == want
    plan_parser = build_parser()._subparsers._group_actions[0].choices["plan"]
    flags = plan_parser.parse_args(["a.csv", "b.csv", "--out", "x", "--safe-distance", "2", "--firmware", "ardupilot"])
    assert resolve(**resolve_settings(flags, {}), start_time_utc_s=45005.0) == want
    later = plan_parser.parse_args(["s.toml", "--out", "x", "--start-time", "13:00:00"])
    assert resolve(**resolve_settings(later, sc.settings)).show.start_time_utc_s == 46800.0  # the flag wins
    if start == "45005":  # one plan from the file: plan.json echoes the firmware and the start time
        (tmp_path / "s.toml").write_text(text)
        assert main(["plan", str(tmp_path / "s.toml"), "--out", str(tmp_path / "p")]) == 0
        sc_echo = _echo(tmp_path / "p")
        assert sc_echo["firmware"] == "ardupilot" and sc_echo["start_time_utc_s"] == 45005.0
        show = replan_settings(read_plan_json(tmp_path / "p" / "plan.json"), str(tmp_path / "p"))[2].show
        assert (show.firmware, show.start_time_utc_s) == ("ardupilot", 45005.0) and show.gated


@pytest.mark.parametrize(
    "planner, message",
    [
        (
            'firmware = "ardupilot"\nstart_time_utc_s = 12:30:00.5',
            "s.toml: [planner] start_time_utc_s must be a UTC time of day HH:MM:SS (whole seconds) or whole seconds "
            "after midnight (0 to 86399), got datetime.time(12, 30, 0, 500000)",
        ),
        (
            'firmware = "ardupilot"\nstart_time_utc_s = "25:00:00"',
            "s.toml: [planner] start_time_utc_s must be a UTC time of day HH:MM:SS (whole seconds) or whole seconds "
            "after midnight (0 to 86399), got '25:00:00'",
        ),
        (
            'firmware = "ardupilot"\nstart_time_utc_s = 86400',
            "s.toml: [planner] start_time_utc_s must be a UTC time of day HH:MM:SS (whole seconds) or whole seconds "
            "after midnight (0 to 86399), got 86400",
        ),
        ("firmware = 4", "s.toml: [planner] firmware must be a string, got 4"),
        ('firmware = "inav"', "firmware: expected one of px4, ardupilot, got 'inav'"),
        ("start_time_utc_s = 45000", "--start-time needs --firmware ardupilot: PX4 has no mission item that waits"),
    ],
)
def test_a_bad_firmware_or_start_time_in_a_scenario_file_is_one_line_exit_2(planner, message, tmp_path, capsys):
    paths = _csvs(tmp_path)
    toml = _toml(tmp_path, paths, "[planner]\n" + planner)
    assert main(["plan", toml, "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("formation4d: error: ")
    assert err[len("formation4d: error: ") :].startswith(message.replace("s.toml", toml)), err
    assert not (tmp_path / "p").exists()
