"""The family of firmware flights (formation4d.missions.family): a small mission-profile show planned with
J = 0.5 s for PX4 and ArduPilot, exported, and replayed by oracles independent of the envelope bound -- the
independent replay (tests/replay_model.py: trapezoids, no jerk limit) and formation4d's firmware model (S-curves
with the jerk limit), every UAV started at an offset uniform in [0, J] -- keeps the safe distance; the family's
envelope holds flights it was not built from (a jerk between, legs mixed) and its bound is below dense sampling;
the export's check names the pair, the span and the failing bound when the family is not certified.

Small fleets (6 UAVs, two stages): the module runs in a few seconds.
"""

import json
import re
from dataclasses import replace

import numpy as np
import pytest
import replay_model as rm
from fleets import six_uav_forms

import formation4d as f4d
from formation4d.cli import main, plan_files
from formation4d.errors import UnsafePlanError
from formation4d.export import Origin, write_exports
from formation4d.files import write_outputs
from formation4d.geometry import point_segment_distance
from formation4d.missions.encoder import Timing, leg_peaks, mission_legs, rest_points
from formation4d.missions.facts import firmware_params
from formation4d.missions.family import family_check, family_flights, family_params
from formation4d.missions.model import FlownMission, MissionLeg, flown_trajectory, fly
from formation4d.missions.replay import check_flown
from formation4d.simulate import simulate
from formation4d.verify.envelope import flight_envelope, reachable_polylines

JITTER_S = 0.5
SAFE_M = 4.0
ORIGIN = Origin(-35.363261, 149.165230, 584.0)


@pytest.fixture(scope="module", params=["px4", "ardupilot"])
def show(request, tmp_path_factory):
    fw = request.param
    pl = f4d.plan(six_uav_forms(), safe_distance_m=SAFE_M, profile="mission", start_jitter_s=JITTER_S, firmware=fw)
    d = tmp_path_factory.mktemp(f"family-{fw}") / "plan"
    write_outputs(d, plan_files(pl, "family", ["grid", "circle", "line"]))
    write_exports(d, origin=ORIGIN, formats=("wpl",), firmware=fw)
    return fw, pl, d


def test_the_plan_and_the_export_certify_the_family(show):
    fw, pl, d = show
    assert pl.report.ok and pl.settings.planner.profile == "mission"
    assert f"the {fw} missions' family (every leg flown with or without its jerk limit" in pl.report.margins.label
    meta = json.loads((d / "export" / fw / "missions.json").read_text())
    assert meta["family"]["ok"] is True
    assert meta["family"]["statement"].startswith(f"holds {SAFE_M:g} m for position errors up to 0 m and timing errors")
    # one check for both (certify_family on the plan's path): the export proves what the plan certified
    worst = float(re.search(r"worst case (\d+\.\d+) m", meta["family"]["statement"]).group(1))
    assert abs(worst - pl.report.margins.worst_m) <= 1e-3


def test_replays_jerk_free_and_jerk_limited_keep_the_safe_distance(show):
    fw, _pl, d = show
    ms = rm.load(d, "wpl", fw)
    rng = np.random.default_rng(20261222)
    worst = np.inf
    for _ in range(10):  # the independent replay: trapezoids without the jerk limit
        offsets = rng.uniform(0.0, JITTER_S, ms.n)
        if ms.meta.get("start_time_utc_s") is not None:
            offsets = offsets - 1.0  # missions with a start gate are started before it
        worst = min(worst, rm.run(ms, offsets).min_separation_m)
    assert worst >= SAFE_M - 1e-6
    sim = simulate(d, fw, runs=10, start_jitter_s=JITTER_S, seed=7)  # the firmware model: S-curves, exact minimum
    assert min(r.min_separation_m for r in sim.runs) >= SAFE_M - 1e-6


def test_simulate_says_which_model_it_flew_and_what_was_certified(show, capsys):
    fw, _pl, d = show
    assert main(["simulate", str(d), "--firmware", fw, "--runs", "2"]) == 0
    out = capsys.readouterr().out
    assert f"\nmodel: {fw}: straight rest-to-rest legs, S-curves with jerk " in out
    assert (
        "\ncertified: the plan was certified for the whole firmware family, not only this model: it holds 4 m for "
        "position errors up to 0 m and timing errors up to "
    ) in out


def _mixed(rest, peaks, fw, timing, rng):
    """Every UAV's missions flown leg by leg by a random member of the family: each leg a trapezoid or an S-curve
    with twice the jerk limit (between the two extremes), as that firmware model flies it."""
    fast, _slow = family_params(fw)
    between = replace(fw, jerk_mps3=2 * fw.jerk_mps3)
    out = []
    for rt, rp, pk in ((r[0], r[1], p) for r, p in zip(rest, peaks)):
        legs, start_hold, _ = mission_legs(rt, rp, pk, fw, timing)
        first = MissionLeg(tuple(rp[0]), fw.cruise_mps, fw.up_mps, fw.down_mps, 0.0, start_hold, None)
        pos, t0, segs = np.asarray(rp[0], float), 0.0, []
        for leg in [first] + legs:  # one leg at a time, each through its own model, chained
            model = fast if rng.random() < 0.5 else between
            f = fly(pos, [leg], model, t0_s=t0)
            segs += list(f.segments)
            pos, t0 = np.asarray(leg.target_m, float), float(f.segments[-1][1])
        out.append(FlownMission(tuple(segs), np.zeros(0), np.zeros(0)))
    return flown_trajectory(out)


def test_the_family_envelope_holds_flights_it_was_not_built_from():
    pl = f4d.plan(six_uav_forms(), safe_distance_m=SAFE_M, profile="mission", start_jitter_s=JITTER_S, firmware="px4")
    fw = firmware_params("px4", pl.settings.limits)
    rest = rest_points(pl.trajectory)
    peaks = leg_peaks(pl.trajectory, rest)
    fam = family_flights(rest, peaks, fw, Timing(), JITTER_S)
    env = flight_envelope(fam.nominal, (fam.nominal, fam.earliest, fam.latest), JITTER_S, dt_s=0.02)
    rng = np.random.default_rng(5)
    n = pl.n_uavs
    t = np.linspace(-0.5, fam.latest.end_s + 1.0, 900)
    uav, tt = np.repeat(np.arange(n), len(t)), np.tile(t, n)
    poly = reachable_polylines(fam.nominal, None, uav, env.late(uav, tt), env.early(uav, tt))
    mixed = _mixed(rest, peaks, fw, Timing(), rng)
    sampled = np.inf
    for flight in (mixed, fam.earliest, fam.latest):
        delay = rng.uniform(0.0, JITTER_S, n)
        p = np.stack([flight.positions_at(t - delay[i])[i] for i in range(n)])
        flown = p.reshape(-1, 3)
        gap = np.min([point_segment_distance(flown, poly[:, k], poly[:, k + 1]) for k in range(poly.shape[1] - 1)], 0)
        assert gap.max() <= 1e-4  # every such flight is inside the envelope's reachable set at every instant
        d = np.linalg.norm(p[:, None] - p[None], axis=3) + np.eye(n)[..., None] * 1e9
        sampled = min(sampled, float(d.min()))
    chk = family_check(fam, SAFE_M)
    assert chk.ok and chk.worst_m <= sampled + 1e-9  # the bound never above what a flight of the family reaches
    assert chk.worst_m <= chk.attained_m <= chk.worst_m + 0.011


def test_the_export_check_names_the_pair_the_span_and_the_bound_that_failed():
    pl = f4d.plan(six_uav_forms(), safe_distance_m=SAFE_M, profile="mission")  # no margin planned
    rest = rest_points(pl.trajectory)
    peaks = leg_peaks(pl.trajectory, rest)
    fw = firmware_params("px4", pl.settings.limits)
    assert check_flown(rest, peaks, fw, Timing(), {"safe_distance_m": SAFE_M}).ok  # certified for J = 0
    with pytest.raises(UnsafePlanError) as err:
        check_flown(rest, peaks, fw, Timing(), {"safe_distance_m": SAFE_M, "start_jitter_s": 2.0})
    msg = str(err.value)
    assert "\n" not in msg
    assert re.match(
        r"^the px4 missions keep 4 m as the firmware model flies them, but not for the px4 family \(every leg "
        r"flown with or without its jerk limit .*\), each UAV started up to 2 s late: UAV \d+ and UAV \d+ may come "
        r"within \d+\.\d{3} m between t = \d+\.\d{3} and \d+\.\d{3} s \((attained: UAV \d+ on the (model's|earliest|"
        r"latest) flight( started 2 s late)? and UAV \d+ on the (model's|earliest|latest) flight( started 2 s late)? "
        r"come within \d+\.\d{3} m at t = \d+\.\d{3} s|the envelope's lower bound fails; .*)\); re-plan with "
        r"--profile mission \(and --start-jitter-s\)",
        msg,
    ), msg


def test_the_family_envelope_is_the_same_on_each_uavs_own_breakpoints():
    # the family's flights are ragged (every UAV on its own breakpoints); on the fleet's union of breakpoints
    # the envelope, its legs and its bound come out the same
    from formation4d.verify.envelope import _legs, envelope_separation

    pl = f4d.plan(six_uav_forms(), safe_distance_m=SAFE_M, profile="mission", start_jitter_s=JITTER_S, firmware="px4")
    fw = firmware_params("px4", pl.settings.limits)
    rest = rest_points(pl.trajectory)
    fam = family_flights(rest, leg_peaks(pl.trajectory, rest), fw, Timing(), JITTER_S)
    ragged = (fam.nominal, fam.earliest, fam.latest)
    shared = tuple(f.shared() for f in ragged)
    assert shared[0].n_pieces > max(r.n_pieces for r in fam.nominal.rows)  # the union is longer than any own row
    for r, s in zip(ragged, shared):
        lr, ls = _legs(r), _legs(s)
        # a corner where the UAV stops may move to the next breakpoint of the union (< 1 us later): the piece
        # between, of a fraction of a microsecond at rest, moves less than the legs' threshold
        assert np.array_equal(lr.ptr, ls.ptr) and np.abs(lr.corners_s - ls.corners_s).max() <= 1e-6
    env_r = flight_envelope(pl.trajectory, ragged, JITTER_S, dt_s=0.02)
    env_s = flight_envelope(pl.trajectory, shared, JITTER_S, dt_s=0.02)
    assert np.array_equal(env_r.times_s, env_s.times_s)
    assert np.abs(env_r.late_offset_s - env_s.late_offset_s).max() <= 1e-9
    assert np.abs(env_r.early_offset_s - env_s.early_offset_s).max() <= 1e-9
    on_r = envelope_separation(fam.nominal, SAFE_M, env_r)
    on_s = envelope_separation(shared[0], SAFE_M, env_s)
    assert (on_r.ok, on_r.pair) == (on_s.ok, on_s.pair) and abs(on_r.worst_m - on_s.worst_m) <= 1e-9


def test_a_focused_family_check_reads_the_envelope_over_its_spans_only(monkeypatch):
    # the clearance's focused re-checks build the family's envelope over the focus spans (padded) only, on the
    # whole show's grid instants: there its windows are the whole show's, and the check says what it says
    import formation4d.missions.family as fam_mod

    pl = f4d.plan(six_uav_forms(), safe_distance_m=SAFE_M, profile="mission", firmware="px4")  # no margin planned
    fw = firmware_params("px4", pl.settings.limits)
    rest = rest_points(pl.trajectory)
    fam = family_flights(rest, leg_peaks(pl.trajectory, rest), fw, Timing(), JITTER_S)
    T = pl.trajectory.times_s[-1]
    whole_env = fam_mod.family_envelope(pl.trajectory, [fam])
    uav = np.arange(pl.n_uavs)
    for spans in ([(0.0, T / 3)], [(T / 3, 2 * T / 3)], [(0.2 * T, 0.3 * T), (0.7 * T, 0.9 * T)]):
        span = fam_mod._focus_span((None, spans), fam_mod.Refinement())
        assert span[0] < spans[0][0] - 1.0 and span[1] > spans[-1][1] + 1.0  # padded past the bound's cuts
        env = fam_mod.family_envelope(pl.trajectory, [fam], span_s=span)
        assert env.times_s[0] <= max(span[0], whole_env.times_s[0]) and env.times_s[-1] >= min(span[1], T)
        assert len(env.times_s) < len(whole_env.times_s)
        step = fam_mod.FAMILY_STEP_S  # the span's last grid instants lack their neighbours: two steps in
        t = np.linspace(max(span[0], 0.0) + 2 * step, span[1] - 2 * step, 997)
        for k in uav:
            ki = np.full(len(t), k)
            assert np.abs(env.late(ki, t) - whole_env.late(ki, t)).max() <= 1e-9
            assert np.abs(env.early(ki, t) - whole_env.early(ki, t)).max() <= 1e-9
        part = fam_mod.certify_family(pl.trajectory, [fam], SAFE_M, focus=(None, spans))
        with monkeypatch.context() as m:
            m.setattr(fam_mod, "_focus_span", lambda focus, refine: None)
            whole = fam_mod.certify_family(pl.trajectory, [fam], SAFE_M, focus=(None, spans))
        assert part.ok == whole.ok
    assert fam_mod._focus_span((None, []), fam_mod.Refinement()) == (0.0, 0.0)
