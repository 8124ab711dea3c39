"""The layers method: its closed-form pair clearances against dense sampling of the motion it emits, the
crossing that the paper lifts and the 4D check does not, and compare-methods."""

import importlib
import math

import numpy as np
import pytest

import formation4d as f4d
from formation4d.avoidance.layers import (
    HybridMove,
    _hybrid_at,
    hybrid_clearance,
    layer_clearance,
    layer_motion,
    layers,
    stagger,
    stagger_clearance,
)
from formation4d.cli import main
from formation4d.settings import Limits
from formation4d.timeline import sample

LIM = Limits(2.0, speed_mps=4.0, climb_speed_mps=2.0)


def _dense_pair_min(times, pos, i, j, k=20001):
    t = np.linspace(times[0], times[-1], k)
    p = sample(times, pos[[i, j]], t)
    return np.linalg.norm(p[0] - p[1], axis=1).min()


def test_layer_clearance_matches_the_emitted_motion(rng):
    for _ in range(40):
        s = rng.uniform(-6, 6, size=(2, 3))
        g = rng.uniform(-6, 6, size=(2, 3))
        L = rng.integers(-3, 4, size=2)
        # a third UAV far away with a higher layer stretches the climb phase: the pair's clearance must not change
        s3 = np.vstack([s, [500, 500, 0]])
        g3 = np.vstack([g, [500, 520, 0]])
        L3 = np.append(L, 5)
        m = layer_motion(s3, g3, L3, LIM, "")
        want = _dense_pair_min(m.times_s, m.positions_m, 0, 1)
        got = layer_clearance((s[0] - s[1])[None], (g[0] - g[1])[None], np.array([L[0] - L[1]]), LIM.layer_height_m)[0]
        assert got <= want + 1e-9
        assert got == pytest.approx(want, abs=2e-3)


def test_stagger_and_hybrid_clearances_match_dense_sampling(rng):
    for _ in range(40):
        s = rng.uniform(-6, 6, size=(2, 3))
        g = rng.uniform(-6, 6, size=(2, 3))
        d = rng.uniform(0, 3, size=2)
        duration = 8.0
        t = np.linspace(0, duration, 20001)
        p = [np.clip((t - d[u]) / (duration - d[u]), 0, 1)[:, None] * (g[u] - s[u]) + s[u] for u in (0, 1)]
        want = np.linalg.norm(p[0] - p[1], axis=1).min()
        got = stagger_clearance(s[:1], g[:1], d[:1], s[1:], g[1:], d[1:], duration)[0]
        assert got <= want + 1e-9 and got == pytest.approx(want, abs=2e-3)
        # layers + delays: the same schedule the planner emits
        L = rng.integers(0, 3, size=2).astype(float)
        dh, vz, tt, extra = 2.0, 2.0, 5.0, 1.5
        tc_all = 4 * dh / vz  # a longer climb phase than the pair needs: only hovering is added
        end_all = tc_all + tt + extra
        ts = np.linspace(0, end_all + tc_all, 20001)
        # shift the pair's own schedule (tc = max L dh / vz) into the longer one: same relative motion
        pa = np.stack(
            [
                _hybrid_at(
                    HybridMove(
                        s[u : u + 1].repeat(len(ts), 0),
                        g[u : u + 1].repeat(len(ts), 0),
                        np.full(len(ts), L[u]),
                        np.full(len(ts), d[u]),
                    ),
                    dh,
                    vz,
                    tc_all,
                    end_all,
                    ts,
                )
                for u in (0, 1)
            ]
        )
        want = np.linalg.norm(pa[0] - pa[1], axis=1).min()
        got = hybrid_clearance(
            HybridMove(s[:1], g[:1], L[:1], d[:1]), HybridMove(s[1:], g[1:], L[1:], d[1:]), dh, vz, tt, extra
        )[0]
        assert got <= want + 1e-9 and got == pytest.approx(want, abs=2e-3)


def test_crossing_lifted_by_the_paper_but_not_in_4d():
    """Two routes cross at one point, but UAV 2 is much farther from it: in space they touch (the paper lifts
    UAV 1), in time UAV 1 is long past when UAV 2 arrives (the layers method lifts nobody). In the plane an
    optimal assignment never crosses, so the moves are given directly (as after an earlier stage)."""
    from formation4d.avoidance import paper

    lim = Limits(5.0)
    starts = np.array([[-4.0, 0, 20], [0.0, -60, 20]])  # UAV 1 crosses x = 0 at 20 % of the stage,
    goals = np.array([[16.0, 0, 20], [0.0, 40, 20]])  # UAV 2 at 60 %: 7.8 m apart at their closest
    p = paper(starts, goals, lim)
    ours = layers(starts, goals, lim)
    assert p.rising.tolist() == [1, 0]
    assert ours.rising.tolist() == [0, 0]
    rep = f4d.verify([(ours.times_s, ours.positions_m[i]) for i in range(2)], safe_distance_m=5.0)
    assert rep.ok and rep.separation.min_distance_m == pytest.approx(7.845, abs=1e-3)
    assert ours.duration_s < p.duration_s


def test_column_swap_needs_a_layer_below_or_offsets():
    """UAV 1 starts 3 m below UAV 2 in one column and must end 3 m above it, 1 m aside: no layering above the
    line exists; in their vertical plane, one sidesteps out of it instead; the planner finds a verified plan."""
    from formation4d.avoidance.layers import _layers

    starts = np.array([[0.0, 0, 10], [0.0, 0, 13]])
    goals = np.array([[1.0, 0, 13], [1.0, 0, 10]])
    with pytest.raises(f4d.UnsafePlanError, match="no layering within 64 layers"):
        _layers(starts, goals, LIM, None)  # altitude layers only
    m = layers(starts, goals, LIM)
    assert "layers stacked along (0, 1, 0)" in m.notes[0] and sorted(m.rising.tolist()) == [0, 1]
    pl = f4d.plan([starts, goals], 2.0, speed_mps=4.0, climb_speed_mps=2.0, cost="distance")
    assert pl.report.ok


def test_stagger_delays_a_uav_instead_of_lifting():
    starts = np.array([[-10.0, 0, 10], [0.0, -10, 10]])  # they would meet in the middle at the same instant
    goals = np.array([[10.0, 0, 10], [0.0, 10, 10]])
    m = stagger(starts, goals, LIM)
    assert m.strategy == "stagger" and m.layers_used == 1
    assert m.delays_s[0] == 0.0 and m.delays_s[1] > 0.0
    assert m.positions_m[:, -1] == pytest.approx(goals)  # both at their slots at the stage instant
    rep = f4d.verify([(m.times_s, m.positions_m[i]) for i in range(2)], safe_distance_m=2.0, speed_mps=4.0)
    assert rep.ok
    lifted = layers(starts, goals, LIM)
    assert sorted(lifted.rising.tolist()) == [0, 1]


def test_compare_methods_cli(tmp_path, capsys):
    rc = main(["compare-methods", "examples/demo.toml", "--cost", "squared", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    lines = [ln.split() for ln in out.splitlines()]
    assert lines[0][:3] == ["stage", "method", "safe"]
    by = {(r[0], r[1]): r for r in lines[1:]}
    assert by[("1", "paper")][3] == "3" and by[("1", "layers")][3] == "1"  # layers used
    assert float(by[("2", "layers")][6]) < float(by[("2", "paper")][6])  # shorter stage
    csv = (tmp_path / "method_comparison.csv").read_text().splitlines()
    assert csv[0].startswith("stage,method,planned,safe,layers_used,max_rising,extra_distance_m,duration_s,")
    assert len(csv) == 7
    assert (tmp_path / "method_comparison.md").read_text().startswith("| stage | method |")


def test_capt_guarantee_is_reported_only_when_it_holds():
    a = f4d.grid(16, 3.0, altitude_m=10)  # 3 m >= sqrt(2) x 2 m
    b = f4d.circle(16, 12.0, altitude_m=10)
    pl = f4d.plan([a, b], 2.0)
    assert pl.stages[0].capt_safe
    assert any("proven safe (Turpin, Michael & Kumar 2014); verified anyway" in n for n in pl.notes)
    assert pl.stages[0].rising.tolist() == [0] * 16 and pl.report.ok  # CAPT: straight lines need no layer
    tight = f4d.plan([f4d.grid(16, 2.5, altitude_m=10), b], 2.0)  # 2.5 m < 2.83 m: no claim
    assert not tight.stages[0].capt_safe and not tight.notes
    dist = f4d.plan([a, b], 2.0, cost="distance")  # the theorem is about the squared cost
    assert not dist.stages[0].capt_safe


def test_offset_clearance_matches_the_emitted_motion(rng):
    from formation4d.avoidance.layers import offset_clearance

    for _ in range(30):
        s = rng.uniform(-4, 4, size=(2, 3)) + [0, 0, 20]
        g = rng.uniform(-4, 4, size=(2, 3)) + [0, 0, 20]
        H = rng.uniform(-3, 3, size=(2, 3))
        tc, tt = 2.0, 5.0  # shared shift and transit phases, as offsets() emits them
        t = np.linspace(0, 2 * tc + tt, 20001)
        f1 = np.clip(t / tc, 0, 1)[:, None]
        f2 = np.clip((t - tc) / tt, 0, 1)[:, None]
        f3 = np.clip((t - tc - tt) / tc, 0, 1)[:, None]
        p = [s[u] + f1 * H[u] + f2 * (g[u] - s[u]) - f3 * H[u] for u in (0, 1)]
        want = np.linalg.norm(p[0] - p[1], axis=1).min()
        got = offset_clearance((s[0] - s[1])[None], (g[0] - g[1])[None], (H[0] - H[1])[None])[0]
        assert got <= want + 1e-9 and got == pytest.approx(want, abs=2e-3)


def test_dense_3d_cloud_needs_sideways_offsets():
    """A jittered 3D lattice 2.5 m apart (d_safe 2 m): straight lines come within 1.77 m (CAPT's bound is only
    2.5 / sqrt 2) and climbing crosses other UAVs' columns; shifting a few UAVs sideways gives a verified plan."""
    from formation4d.avoidance.layers import offsets

    rng = np.random.default_rng(4)
    g = np.stack(np.meshgrid(np.arange(6), np.arange(6), np.arange(6)), -1).reshape(-1, 3).astype(float)

    def cloud():
        p = (g[rng.choice(len(g), 120, replace=False)] + 0.5 + rng.uniform(-0.09, 0.09, (120, 3))) * 2.5 + [0, 0, 10]
        return p

    a, b = cloud(), cloud()
    pl = f4d.plan([a, b], 2.0)
    assert pl.report.ok and pl.report.separation.min_distance_m >= 2.0 - 1e-6
    m = offsets(a, b[pl.stages[0].assignment.slot_of_uav], Limits(2.0))
    shift = np.linalg.norm(m.positions_m[:, 1] - m.positions_m[:, 0], axis=1)
    assert 0 < (shift > 0).sum() < 120 and shift.max() <= 4.0 + 1e-9
    rep = f4d.verify(
        [(m.times_s, m.positions_m[i]) for i in range(120)], safe_distance_m=2.0, speed_mps=5.0, climb_speed_mps=2.5
    )
    assert rep.ok


def _crossing():
    """Two UAVs crossing at right angles (plus two flying alongside to set the stage length): time offsets are
    shorter at constant speed, altitude layers are shorter as flown (stagger stops at every grid instant)."""
    a = np.array([[0, -20, 10.0], [-20, 0, 10.0], [20, 20, 10.0], [24, 20, 10.0]])
    b = np.array([[0, 20, 10.0], [20, 0, 10.0], [20, 50, 10.0], [24, 50, 10.0]])
    return a, b


def test_auto_chooses_on_what_is_flown():
    from formation4d.avoidance.layers import auto, layers, stagger
    from formation4d.settings import Limits
    from formation4d.timelaw import smooth_duration_s, smooth_stage

    a, b = _crossing()
    lim = Limits(2.0, 5.0, 2.5, 2.2, 0.0)
    flown = {}
    for fn in (layers, stagger):
        m = fn(a, b, lim)
        est = smooth_duration_s(m.times_s, m.positions_m, lim, m.phase_breaks)
        assert est == pytest.approx(
            smooth_stage(m.times_s, m.positions_m, lim, m.phase_breaks)[0].duration_s, abs=1e-9
        )  # the estimate is what smooth_stage flies
        flown[m.strategy] = (m.duration_s, est)
    assert flown["stagger"][0] < flown["altitude"][0] and flown["stagger"][1] > flown["altitude"][1]
    assert auto(a, b, lim).strategy == "stagger"  # the idealised durations
    by_flight = auto(
        a, b, lim, duration_s=lambda m, li: smooth_duration_s(m.times_s, m.positions_m, li, m.phase_breaks)
    )
    assert by_flight.strategy == "altitude"
    assert by_flight.notes[-1] == (
        f"auto: chose altitude ({flown['altitude'][1]:.2f} s flown, 2 layer(s)) over "
        f"stagger ({flown['stagger'][1]:.2f} s flown, 1 layer(s))"
    )
    # plan() compares the flown durations with the smooth time law, the idealised ones with --accel inf
    smooth = f4d.plan([a, b], 2.0, strategy="auto").stages[0].motion.notes[-1]
    ideal = f4d.plan([a, b], 2.0, strategy="auto", accel_mps2=math.inf, climb_accel_mps2=math.inf)
    assert smooth.startswith("auto: chose") and " s flown, " in smooth
    assert (
        ideal.stages[0].motion.notes[-1].startswith("auto: chose") and "flown" not in ideal.stages[0].motion.notes[-1]
    )


def _crossing_fleet(rng, n=160):
    """A grid flown to a raised, shuffled grid of two heights: many crossings, some of them conflicts."""
    side = int(math.ceil(math.sqrt(n)))
    grid = np.array([(x * 2.5, y * 2.5, 0.0) for x in range(side) for y in range(side)])[:n]
    goals = grid[rng.permutation(n)] + rng.uniform(-1, 1, 3) * [3, 3, 0] + [0, 0, 13]
    goals[::2] += [0.4, 0.3, 2.1]  # every other slot higher and aside: lifting one UAV can meet another
    return grid + [0, 0, 10], goals


def test_horizontal_rows_asked_one_by_one_hold_every_close_pair(rng):
    """The rows the placement asks for one UAV at a time (a box test, then the closest approach) against dense
    sampling: every pair whose sampled horizontal distance dips below the radius is in its UAV's row, and
    none in a row stays farther than the radius (plus the sampling's error) throughout."""
    from formation4d.avoidance.layers import _Rows

    s, g = _crossing_fleet(rng, 90)
    rows = _Rows(s, g, 2.0)
    u = np.linspace(0, 1, 2001)[:, None, None]
    p = (s[None, :, :2] + u * (g - s)[None, :, :2]).transpose(1, 0, 2)  # (N, T, 2)
    dense = np.array([np.linalg.norm(p - p[i], axis=2).min(axis=1) for i in range(len(s))])
    step = np.linalg.norm((g - s)[:, :2], axis=1).max() / 2000  # two UAVs' sampling error at most
    for i in rng.permutation(len(s))[:40]:
        row = set(rows.row(int(i)).tolist())
        want = set(np.flatnonzero(dense[i] < 2.0 - 1e-9).tolist()) - {int(i)}  # ties at the radius: round-off
        assert want <= row
        assert all(dense[i, j] < 2.0 + 2 * step for j in row)
    assert len(rows.asked) == 40 and rows.pairs is None  # asked one by one, no broad phase run


def test_placement_shortcut_and_lazy_rows_change_no_layer(rng):
    """The placement with rows asked as needed and layer 0 taken without a test where nothing placed can
    conflict gives the same layers as the full horizontal broad phase with every UAV tested, in every order."""
    from formation4d.avoidance.layers import _greedy_layers, _Rows, _Stage, _straight_conflict_mask
    from formation4d.geometry import moving_pairs_within

    lifted = 0
    for _ in range(4):
        s, g = _crossing_fleet(rng)
        close, _ = moving_pairs_within(s, g, 2.0)
        conflicts = close[_straight_conflict_mask(s, g, close, 2.0)]
        full = _Rows(s, g, 2.0 + 1e-6, pairs=moving_pairs_within(s[:, :2], g[:, :2], 2.0 + 1e-6)[0])
        for order in (rng.permutation(len(s)), np.arange(len(s))[::-1]):
            lazy = _Rows(s, g, 2.0 + 1e-6, conflicts=conflicts)
            want = _greedy_layers(order, _Stage(s, g, 2.0, 2.0), full)
            got = _greedy_layers(order, _Stage(s, g, 2.0, 2.0), lazy)
            assert (want is None and got is None) or np.array_equal(want, got)
            lifted += 0 if want is None else int((want != 0).sum())
            assert len(lazy.asked) < len(s)  # most UAVs placed without their row
    assert lifted > 0


def test_hybrid_gives_up_before_its_broad_phase_when_the_bound_cannot_hold():
    """Each UAV the layers + delays search places costs at least one pair test: with more UAVs than its bound
    it gives up at once, with the message the search itself gives, and within the bound it still searches."""
    from formation4d.avoidance.layers import hybrid

    starts = np.array([[x * 3.0, 0.0, 10.0] for x in range(6)])
    goals = starts[::-1] + [0.0, 0.5, 0.0]
    with pytest.raises(f4d.UnsafePlanError, match=r"^layers \+ delays: gave up after 5 exact pair tests$"):
        hybrid(starts, goals, LIM, 5)
    assert hybrid(starts, goals, LIM, 100_000).strategy == "layers+stagger"


def _upright_text_swap(cols=12, rows=5, spacing=2.0):
    """An upright grid in the x-z plane (y = 0) to the same grid mirrored left-right (its columns reversed): in
    the plane, every row's UAVs cross one another."""
    k = np.arange(cols * rows)
    starts = np.stack([(k % cols) * spacing, np.zeros(len(k)), 10.0 + (k // cols) * spacing], axis=1)
    goals = starts.copy()
    goals[:, 0] = (cols - 1) * spacing - starts[:, 0] + 0.5
    return starts, goals


def test_layers_step_out_of_a_vertical_plane_along_its_normal(rng):
    """Formations in one vertical plane: the layers stack along the plane's normal, not up (in the plane), so the
    UAVs pass beside each other; fewer layers than altitude layers, clearances exact against dense sampling."""
    from formation4d.avoidance.layers import _layers, plane_axis

    s, g = _upright_text_swap()
    assert np.array_equal(plane_axis(s, g, 2.0), [0.0, 1.0, 0.0])
    assert plane_axis(s + [[0.0, 0.0, 0.0]] * len(s), g + rng.uniform(0, 2.1, (len(g), 3)) * [0, 1, 0], 2.0) is None
    m = layers(s, g, LIM)
    assert "layers stacked along (0, 1, 0)" in m.notes[0]
    z = _layers(s, g, LIM, None)  # altitude layers: within the plane
    assert np.abs(m.rising).max() < np.abs(z.rising).max()
    # the sidestep moves horizontally only: every UAV's height is on its own straight line at every instant
    f = (m.positions_m[:, :, 0] - s[:, None, 0]) / (g[:, None, 0] - s[:, None, 0])
    assert np.allclose(m.positions_m[:, :, 2], s[:, None, 2])
    assert np.all((f > -1e-9) & (f < 1 + 1e-9))
    rep = f4d.verify([(m.times_s, m.positions_m[i]) for i in range(len(s))], safe_distance_m=2.0)
    assert rep.ok and rep.separation.min_distance_m >= 2.0 - 1e-6
    # the pair test along the axis against the emitted motion, pair by pair
    for _ in range(30):
        i, j = rng.choice(len(s), 2, replace=False)
        want = _dense_pair_min(m.times_s, m.positions_m, i, j)
        got = layer_clearance(
            (s[i] - s[j])[None], (g[i] - g[j])[None], np.array([m.rising[i] - m.rising[j]]), 2.0, np.array([0, 1.0, 0])
        )[0]
        assert got <= want + 1e-9 and got == pytest.approx(want, abs=2e-3)
    # through the planner (optimal assignment, smooth time law): a 12 x 5 upright grid to a 6 x 10 one
    k = np.arange(60)
    wide = np.stack([(k % 12) * 2.0, np.zeros(60), 10.0 + (k // 12) * 2.0], axis=1)
    tall = np.stack([11.0 + (k % 6) * 2.0, np.zeros(60), 12.0 + (k // 6) * 2.0], axis=1)
    pl = f4d.plan([wide, tall], 2.0)
    (st,) = pl.stages
    assert pl.report.ok and pl.report.separation.min_distance_m >= 2.0 - 1e-9
    assert "layers stacked along (0, 1, 0)" in st.motion.notes[0] and st.motion.layers_used == 2


@pytest.mark.parametrize("compiled", [True, False])
def test_placement_in_runs_gives_the_one_by_one_layers(rng, monkeypatch, compiled):
    """Once every row is known the greedy places the rest at once -- compiled UAV by UAV (numba,
    :mod:`._greedy_kernels`) or in runs of mutually independent UAVs in array operations: the same layers as
    placing them one by one (rows read alone, never all at once), above the line and below it."""
    import formation4d.avoidance.base as avoid_base
    from formation4d.avoidance.layers import _greedy_layers, _Rows, _Stage, _straight_conflict_mask
    from formation4d.geometry import moving_pairs_within

    if compiled:
        pytest.importorskip("numba")
    monkeypatch.setattr(importlib.import_module("formation4d.avoidance.layers"), "have_numba", lambda: compiled)
    monkeypatch.setattr(avoid_base, "_ROWS_PER_NEIGHBOUR", float("inf"))  # rows_enough: only the cap ``lazy`` switches
    lifted = 0
    for n in (150, 260):
        s, g = _crossing_fleet(rng, n)
        close, _ = moving_pairs_within(s, g, 2.0)
        conflicts = close[_straight_conflict_mask(s, g, close, 2.0)]
        full = _Rows(s, g, 2.0 + 1e-6, conflicts=conflicts)
        full.all_pairs()
        for order in (rng.permutation(n), np.argsort(s[:, 2] + g[:, 2], kind="stable")):
            for floor in (None, 0.0):
                alone = _Rows(s, g, 2.0 + 1e-6, conflicts=conflicts)
                alone.lazy = n + 1  # never the broad phase: every row read alone, every UAV placed alone
                want = _greedy_layers(order, _Stage(s, g, 2.0, 2.0), alone, floor_m=floor)
                got = _greedy_layers(order, _Stage(s, g, 2.0, 2.0), full, floor_m=floor)
                assert want is not None and np.array_equal(want, got)
                assert alone.csr is None
                lifted += int((want != 0).sum())
    assert lifted > 50


def test_compiled_polyline_clearance_is_the_numpy_one(rng):
    """The compiled placements' pair test (:func:`._greedy_kernels.polyline_clearance`) is
    :func:`.base.offset_clearance` bit for bit -- numpy's operations in numpy's order -- on random pairs, lifts
    along z and along an axis, zero shifts and pairs at rest (zero-length segments), so every decision is the
    numpy one."""
    pytest.importorskip("numba")
    from formation4d.avoidance._greedy_kernels import polyline_clearance
    from formation4d.avoidance.base import offset_clearance

    n = 3000
    A, B = rng.normal(size=(n, 3)) * 4.0, rng.normal(size=(n, 3)) * 4.0
    H = rng.normal(size=(n, 3)) * 3.0
    H[:500, :2] = 0.0  # altitude layers
    H[500:1000] = rng.integers(-9, 9, (500, 1)) * 2.5 * np.array([0.6, 0.8, 0.0])  # along an axis
    H[1000:1200] = 0.0  # no shift: the climb and the descent are points
    B[1200:1400] = A[1200:1400]  # at rest relative to each other
    want = offset_clearance(A, B, H)
    got = np.array([polyline_clearance(tuple(A[k]), tuple(B[k]), tuple(H[k])) for k in range(n)])
    assert np.array_equal(got, want)


@pytest.mark.parametrize("failing", [False, True])
def test_compiled_offsets_give_the_numpy_shifts(monkeypatch, failing):
    """The offsets' greedy compiled (numba, rows read chunk by chunk of the order) gives the numpy greedy's
    shifts on dense 3D clouds (its conflict core and the rest of the fleet), and fails where it fails."""
    pytest.importorskip("numba")
    lay = importlib.import_module("formation4d.avoidance.layers")
    monkeypatch.setattr(importlib.import_module("formation4d.avoidance.base"), "CHUNK_ROWS", 3)  # many chunks
    rng = np.random.default_rng(11)
    g = np.stack(np.meshgrid(np.arange(7), np.arange(7), np.arange(6)), -1).reshape(-1, 3).astype(float)
    for _ in range(3):
        a, b = (
            (g[rng.choice(len(g), 200, replace=False)] + rng.uniform(-0.1, 0.1, (200, 3))) * 2.5 + [0, 0, 10]
            for _ in "ab"
        )
        b = b[np.asarray(f4d.assign(a, b, "squared").slot_of_uav)]
        if failing:  # a column that inverts in place, far away: no shift clears it
            k = np.arange(150)
            lattice = np.stack([100 + (k % 5) * 2.1, (k // 5 % 5) * 2.1, 10 + (k // 25) * 2.1], axis=1)
            turned = lattice.copy()
            turned[:, 2] = 10 + (5 - k // 25) * 2.1
            a, b = np.concatenate([a, lattice]), np.concatenate([b, turned])
        got = []
        for compiled in (True, False):
            monkeypatch.setattr(lay, "have_numba", lambda c=compiled: c)
            try:
                got.append(lay.offsets(a, b, Limits(2.0)).positions_m)
            except f4d.UnsafePlanError as exc:
                got.append(str(exc))
        if failing:
            assert got[0] == got[1] and "no shift of up to" in got[0]
        else:
            assert np.array_equal(got[0], got[1]) and (got[0][:, 1] != a).any()


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("axis", [None, (0.6, 0.8, 0.0)])
def testlayer_table_is_the_exact_test_entry_for_entry(rng, monkeypatch, axis, compiled):
    """The placement's (pair, candidate layer) table skips the exact test only where its closed-form bounds
    decide: it must say exactly what the exact test says, on random pairs and on the cases the bounds are about
    (UAVs in one column at a start or a slot, a pair straight above another, pairs exactly d_safe apart) --
    with the bounds compiled (numba, :mod:`._table_kernels`) and in numpy."""
    from formation4d.avoidance import base
    from formation4d.avoidance.base import layer_table
    from formation4d.avoidance.layers import _lift, offset_clearance

    monkeypatch.setattr(base, "_COMPILED_TABLE_MIN", 1 if compiled else 10**18)

    n = 6000
    A, B = rng.normal(size=(n, 3)) * 4.0, rng.normal(size=(n, 3)) * 4.0
    A[:1000, :2] *= 0.05  # one above the other at the start
    B[1000:2000, :2] *= 0.05  # at the slot
    A[2000:3000] = B[2000:3000] + rng.normal(size=(1000, 3)) * 0.01  # barely moving apart
    A[3000:3100], B[3000:3100] = (0.0, 0.0, 2.0), (0.0, 0.0, -2.0)  # an inverting column, exactly d_safe
    A[3100:3200], B[3100:3200] = (2.0, 0.0, 0.0), (-2.0, 0.0, 0.0)  # exactly d_safe, across
    Lnb = rng.integers(-12, 20, n)
    u = None if axis is None else np.asarray(axis)
    for cands in (np.arange(65), np.array([0] + [c for k in range(1, 65) for c in (k, -k)])):
        for dh in (2.0, 3.7):
            lift = _lift(cands[None, :] - Lnb[:, None], dh, u)
            want = offset_clearance(
                np.broadcast_to(A[:, None], lift.shape), np.broadcast_to(B[:, None], lift.shape), lift
            )
            got = layer_table(A, B, Lnb, cands, dh, 2.0, u)
            assert np.array_equal(got, want >= 2.0 - 1e-6)
            assert 0.05 < got.mean() < 0.99


def test_stagger_gives_up_before_its_broad_phase_when_the_conflicts_exceed_its_bound(rng):
    """Each pair in conflict on straight lines is tested at least once by the pass that succeeds: with more of
    them than the bound, stagger gives up at once; with fewer, it searches as before."""
    from formation4d.avoidance.layers import _straight_conflict_mask
    from formation4d.geometry import moving_pairs_within

    s, g = _crossing_fleet(rng, 150)
    close, _ = moving_pairs_within(s, g, 2.0)
    conflicts = int(_straight_conflict_mask(s, g, close, 2.0).sum())
    assert conflicts > 2
    with pytest.raises(f4d.UnsafePlanError, match=f"before its broad phase \\({conflicts} pairs"):
        stagger(s, g, LIM, max_pair_tests=conflicts - 1)
    with pytest.raises(f4d.UnsafePlanError, match=f"gave up after {conflicts} exact pair tests"):
        stagger(s, g, LIM, max_pair_tests=conflicts)


def _inverting_columns(rng, k):
    """k columns of two UAVs 2.5 m apart (d_safe 2 m), 10 m apart, whose vertical order inverts, the lower UAV
    moving up to 4 m sideways (in about half the fleets the first column's only 0.4 m: a pair in conflict at
    every layer difference)."""
    cols = rng.choice(36, size=k, replace=False)
    lo = np.stack([(cols % 6) * 10.0, (cols // 6) * 10.0, np.full(k, 10.0)], axis=1)
    hi = lo + [0, 0, 2.5]
    side = rng.uniform(-4, 4, size=(k, 3)) * [1, 1, 0]
    side[: int(rng.random() < 0.5)] *= 0.1  # the first column in place or nearly, in about half the fleets
    return np.concatenate([lo, hi]), np.concatenate([hi + side, lo])


def test_a_pair_without_any_layer_difference_fails_layers_before_any_placement(rng, monkeypatch):
    """A pair in conflict at every layer difference (two UAVs of one column whose vertical order inverts)
    makes every placement order fail: `_layers` says so before any placement run, and that is sound -- with the
    test switched off the placement runs fail too; where no such pair exists the runs are made as before."""
    import importlib

    lay = importlib.import_module("formation4d.avoidance.layers")
    runs = []
    greedy = lay._greedy_layers
    monkeypatch.setattr(lay, "_greedy_layers", lambda *a, **k: runs.append(1) or greedy(*a, **k))
    fired = quiet = 0
    for _ in range(30):
        s, g = _inverting_columns(rng, int(rng.integers(2, 6)))
        close, _ = lay.moving_pairs_within(s, g, 2.0)
        stuck = lay._pair_without_layer(s, g, close[lay._straight_conflict_mask(s, g, close, 2.0)], 2.0, 2.0)
        runs.clear()
        if stuck is not None:
            fired += 1
            with pytest.raises(f4d.UnsafePlanError, match="no placement order tried"):
                lay._layers(s, g, Limits(2.0), None)
            assert runs == []  # no placement run
            with monkeypatch.context() as m:  # the test off: the placement runs fail all the same
                m.setattr(lay, "_pair_without_layer", lambda *a, **k: None)
                with pytest.raises(f4d.UnsafePlanError, match="no layering within 64 layers"):
                    lay._layers(s, g, Limits(2.0), None)
            assert len(runs) >= 2
        else:
            quiet += 1
            try:
                lay._layers(s, g, Limits(2.0), None)
            except f4d.UnsafePlanError as exc:
                assert "no placement order tried" not in str(exc)
    assert fired >= 5 and quiet >= 1


def test_offsets_read_the_core_rows_lazily_with_the_broad_phase_shifts(monkeypatch):
    """`offsets` reads the conflict core's rows as its greedy asks (`LazyRows`): the shifts are those of the
    core's rows read all at once by the broad phase, and where the core fails early no broad phase runs over it
    (only the 3D one over the fleet)."""
    import importlib

    lay = importlib.import_module("formation4d.avoidance.layers")
    from formation4d.avoidance.base import LazyRows

    class Eager(LazyRows):
        def __init__(self, *a):
            super().__init__(*a)
            self.lazy = 0

    rng = np.random.default_rng(4)
    g = np.stack(np.meshgrid(np.arange(6), np.arange(6), np.arange(6)), -1).reshape(-1, 3).astype(float)

    def cloud():
        return (g[rng.choice(len(g), 120, replace=False)] + 0.5 + rng.uniform(-0.09, 0.09, (120, 3))) * 2.5 + [0, 0, 10]

    a, b = cloud(), cloud()
    b = b[np.asarray(f4d.plan([a, b], 2.0).stages[0].assignment.slot_of_uav)]
    lazy = lay.offsets(a, b, Limits(2.0))
    with monkeypatch.context() as m:
        m.setattr(lay, "LazyRows", Eager)
        eager = lay.offsets(a, b, Limits(2.0))
    assert np.array_equal(lazy.positions_m, eager.positions_m) and (lazy.positions_m[:, 1] != a).any()
    calls = []
    real = lay.moving_pairs_within
    monkeypatch.setattr(lay, "moving_pairs_within", lambda p, q, r: calls.append(len(p)) or real(p, q, r))
    k = np.arange(150)  # far away, a 5 x 5 x 6 lattice 2.1 m apart whose every column inverts in place
    lattice = np.stack([100 + (k % 5) * 2.1, (k // 5 % 5) * 2.1, 10 + (k // 25) * 2.1], axis=1)
    turned = lattice.copy()
    turned[:, 2] = 10 + (5 - k // 25) * 2.1
    s2, g2 = np.concatenate([a, lattice]), np.concatenate([b, turned])
    with pytest.raises(f4d.UnsafePlanError, match="no shift of up to"):
        lay.offsets(s2, g2, Limits(2.0))
    assert calls == [len(s2)]  # the 3D broad phase over the fleet only


def test_rows_read_alone_give_way_to_the_broad_phase_once_they_cost_as_much():
    """The ski-rental rule: 64 rows at least, then as many rows as ten times the mean row read (asked^2 >= 10
    read); never more than the cap."""
    from formation4d.avoidance.base import rows_enough

    assert not rows_enough(63, 0, 10_000)  # too few rows to say what a row holds
    assert rows_enough(64, 409, 10_000) and not rows_enough(64, 410, 10_000)  # 4096 >= 4090, not >= 4100
    assert rows_enough(2_064, 10**9, 2_064) and not rows_enough(2_063, 10**9, 2_064)  # the cap


@pytest.mark.parametrize("compiled", [True, False])
def test_rows_read_alone_are_the_broad_phase_rows(rng, monkeypatch, compiled):
    """A UAV's horizontal neighbours read alone (the box test over the fleet, compiled with numba or numpy, then
    the exact closest approach) are its row of the horizontal broad phase, for every UAV, in the layers' rows
    and in :class:`.base.LazyRows`, fleets crossing and at rest included."""
    from formation4d.avoidance import base
    from formation4d.avoidance.base import LazyRows
    from formation4d.avoidance.layers import _Rows
    from formation4d.geometry import moving_pairs_within

    layers_module = importlib.import_module("formation4d.avoidance.layers")
    monkeypatch.setattr(base, "have_numba", (lambda: True) if compiled else (lambda: False))
    for module in (base, layers_module):  # every row read alone, none from the broad phase
        monkeypatch.setattr(module, "rows_enough", lambda *args: False)
    n = 900
    s = np.column_stack([rng.uniform(0, 60, (n, 2)), rng.uniform(0, 5, n)])
    g = s + np.column_stack([rng.normal(0, 8, (n, 2)), rng.uniform(10, 30, n)])
    g[:100] = s[:100]  # at rest
    pairs, _ = moving_pairs_within(s[:, :2], g[:, :2], 2.0)
    want = [[] for _ in range(n)]
    for i, j in pairs.tolist():
        want[i].append(j), want[j].append(i)
    rows, lazy = _Rows(s, g, 2.0), LazyRows(s[:, :2], g[:, :2], 2.0)
    for i in range(n):
        assert rows.row(i).tolist() == sorted(want[i]) == lazy.row(i).tolist()
    assert rows.csr is None and lazy.csr is None and sum(map(len, want)) == 2 * len(pairs) > 500


def test_a_ground_stages_second_plan_reads_its_horizontal_broad_phase_again(rng):
    """The take-off re-plan of a ground stage moves in z only: its horizontal broad phase is the first plan's,
    read from the recent ones (:data:`.base._RECENT`, by the motion's exact bytes) and not recomputed, and the
    layers are the ones found with nothing remembered."""
    from formation4d.avoidance import base
    from formation4d.avoidance.base import BroadPhases
    from formation4d.geometry import moving_pairs_within

    n = 1200
    s = np.column_stack([np.stack(np.meshgrid(np.arange(40), np.arange(30)), -1).reshape(-1, 2) * 2.5, np.zeros(n)])
    g = s.copy()
    g[:, 0] = 97.5 - s[:, 0] + 1.0 * (s[:, 1] > 30)  # each row turned round (crossings), some rows shifted
    g[:, 2] = 30.0 + 0.1 * rng.uniform(size=n)
    lifted = s.copy()
    lifted[:, 2] = 2.5
    r = 2.0 + 1e-6
    base._RECENT.clear()
    first = BroadPhases(s, g).pairs(2, r)
    assert np.array_equal(first, moving_pairs_within(lifted[:, :2], g[:, :2], r)[0]) and len(first) > 500
    assert BroadPhases(lifted, g).known(2, r) is first  # the same horizontal motion: read, not recomputed
    assert BroadPhases(lifted, g).known(3, r) is None and BroadPhases(lifted, g + 1e-9).known(2, r) is None
    lim = Limits(2.0)
    base._RECENT.clear()
    alone = _layers_module().altitude(lifted, g, lim)
    base._RECENT.clear()
    _layers_module().altitude(s, g, lim)
    again = _layers_module().altitude(lifted, g, lim)
    assert np.array_equal(again.rising, alone.rising) and np.array_equal(again.positions_m, alone.positions_m)
    assert int(np.abs(alone.rising).max()) >= 1


def _layers_module():
    return importlib.import_module("formation4d.avoidance.layers")


def _spatial_close(m, r, k=101):
    """Dense oracle: the pairs (i, j) whose paths come within ``r`` in one phase of ``m`` (each phase's path
    sampled, any timing inside a phase: every two sampled points of the phase compared)."""
    from scipy.spatial import cKDTree

    f = np.linspace(0.0, 1.0, k)[None, None, :, None]
    out = set()
    for a, b in zip(m.phase_breaks[:-1], m.phase_breaks[1:]):
        pts = m.positions_m[:, a : b + 1]
        path = (pts[:, :-1, None] + f * (pts[:, 1:, None] - pts[:, :-1, None])).reshape(len(pts), -1, 3)
        owner = np.repeat(np.arange(len(path)), path.shape[1])
        hits = cKDTree(path.reshape(-1, 3)).query_pairs(r, output_type="ndarray")
        u, v = owner[hits[:, 0]], owner[hits[:, 1]]
        out |= {(int(x), int(y)) for x, y in zip(np.minimum(u, v), np.maximum(u, v)) if x != y}
    return out


def _spatial_min(m, i, j, k=401):
    """Dense oracle: the smallest distance of UAVs i and j over every pair of instants in the same phase."""
    f = np.linspace(0.0, 1.0, k)[:, None]
    out = math.inf
    for a, b in zip(m.phase_breaks[:-1], m.phase_breaks[1:]):
        paths = []
        for u in (i, j):
            pts = m.positions_m[u, a : b + 1]
            paths.append(np.concatenate([p0 + f * (p1 - p0) for p0, p1 in zip(pts[:-1], pts[1:])]))
        out = min(out, float(np.linalg.norm(paths[0][:, None] - paths[1][None], axis=2).min()))
    return out


def _sync_min(m, k=4001):
    """Dense oracle: the smallest distance of any two UAVs at one instant of ``m``."""
    p = sample(m.times_s, m.positions_m, np.linspace(m.times_s[0], m.times_s[-1], k))  # (N, k, 3)
    d = np.linalg.norm(p[:, None] - p[None], axis=3)
    d[np.arange(len(p)), np.arange(len(p))] = math.inf
    return float(d.min())


def test_pairs_kept_apart_are_clear_in_space_and_every_other_pair_stays_clear():
    # the 300-UAV ArduPilot plan's follower (formation_set(300, 9506), stage 1, UAVs 266 and 267): both on one line,
    # the second 5.7 m behind; the shared profile keeps them apart, a firmware flying each at its own limits does not
    lim = Limits(3.0)
    S = np.array([[25.55, 34.07, 10.0], [31.23, 34.07, 10.0]])
    G = np.array([[7.13, 33.12, 27.6], [7.97, 32.57, 7.87]])
    plain = layers(S, G, lim)
    assert plain.rising.tolist() == [0, 0]
    assert _spatial_min(plain, 0, 1) == pytest.approx(0.6328, abs=1e-3)
    kept = layers(S, G, lim, apart=[[0, 1]])
    assert sorted(np.abs(kept.rising).tolist()) == [0, 1]
    assert _spatial_min(kept, 0, 1) >= 3.0 - 1e-6
    assert "1 of 1 pair(s) to keep apart are clear in space" in kept.notes[0]
    # a third UAV flying the same line one layer up: the mover must not take its layer
    S3 = np.vstack([S, S[1] + [6.0, 0.0, 0.0]])
    G3 = np.vstack([G, G[1] + [-6.0, 0.0, 0.0]])
    before = layers(S3, G3, lim)
    kept3 = layers(S3, G3, lim, apart=[[0, 1]])
    assert _spatial_min(kept3, 0, 1) >= 3.0 - 1e-6
    assert _sync_min(before) >= 3.0 - 1e-3 and _sync_min(kept3) >= 3.0 - 1e-3


def test_keeping_pairs_apart_keeps_every_pair_clear_in_the_exact_test(rng):
    lim = Limits(2.0, speed_mps=4.0, climb_speed_mps=2.0)
    grid = np.array([[x, y, 5.0] for x in range(0, 16, 4) for y in range(0, 16, 4)], dtype=float)
    tested = 0
    for _ in range(4):
        S = grid + rng.uniform(-0.5, 0.5, grid.shape) * [1, 1, 0]
        G = grid[rng.permutation(len(grid))] + [2.0, 2.0, 0.0]  # an arbitrary assignment: lines cross and follow
        base = layers(S, G, lim)
        close = sorted(_spatial_close(base, 2.0))
        m = layers(S, G, lim, apart=close[:4])
        assert not _spatial_close(m, 2.0 - 1e-6) & set(close[:4])
        assert _sync_min(m) >= 2.0 - 1e-3
        tested += len(close[:4])
    assert tested >= 8


def test_compiled_rows_are_the_numpy_rows(rng, monkeypatch):
    """The rows of a broad phase's pairs built compiled (a counting sort, :func:`._greedy_kernels.csr_rows`) are
    the numpy ones (a stable argsort), entry for entry, UAVs without a pair included."""
    pytest.importorskip("numba")
    from formation4d.avoidance import base
    from formation4d.geometry import moving_pairs_within

    n = 3000
    a, b = rng.uniform(0, 150, (n, 2)), rng.uniform(0, 150, (n, 2))
    pairs, _ = moving_pairs_within(a, b, 2.0)
    assert len(pairs) >= base._COMPILED_CSR_MIN
    got = base._csr(n + 7, pairs)  # the last 7 without a pair
    monkeypatch.setattr(base, "_COMPILED_CSR_MIN", 10**18)
    want = base._csr(n + 7, pairs)
    assert all(np.array_equal(x, y) and x.dtype == y.dtype for x, y in zip(got, want))
