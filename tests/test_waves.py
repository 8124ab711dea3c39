"""Layers flown in waves (avoidance/waves.py): where no layering exists, the conflicting clusters are ordered in
time; every plan checked by the exact verifier and by dense sampling of the emitted motion."""

from __future__ import annotations

import numpy as np
import pytest

import formation4d as f4d
from formation4d.avoidance.layers import _layers, altitude, layers
from formation4d.avoidance.waves import waves
from formation4d.settings import Limits

LIM = Limits(2.0, speed_mps=4.0, climb_speed_mps=2.0)


def _sampled_min(m, per_interval=400):
    """Minimum pairwise distance of the emitted motion (straight lines between grid instants), densely sampled."""
    pos = m.positions_m
    f = np.linspace(0.0, 1.0, per_interval)
    pts = np.concatenate(
        [pos[:, k, None] + f[None, :, None] * (pos[:, k + 1, None] - pos[:, k, None]) for k in range(pos.shape[1] - 1)],
        axis=1,
    )
    i, j = np.triu_indices(len(pos), 1)
    return float(np.linalg.norm(pts[i] - pts[j], axis=2).min())


def _inverted_columns(rng, k):
    """k columns 8 m apart: UAV a on the ground below UAV b (3 m up); their slots 4-6 m aside, a's 3 m above
    b's, so the vertical order inverts in each column (no layering exists)."""
    starts, goals = [], []
    for c in range(k):
        base = np.array([8.0 * c, 0.0, 0.0])
        d = rng.uniform(4.0, 6.0)
        ang = rng.uniform(0, 2 * np.pi)
        aside = base + [d * np.cos(ang), d * np.sin(ang), 0.0]
        z = rng.uniform(6.0, 9.0)
        starts += [base, base + [0, 0, 3.0]]
        goals += [aside + [0, 0, z + 3.0], aside + [0, 0, z]]
    return np.array(starts), np.array(goals)


def test_an_inverted_column_is_ordered_in_two_waves():
    starts = np.array([[0.0, 0, 0], [0.0, 0, 3]])  # UAV 1 on the ground below UAV 2,
    goals = np.array([[5.0, 0, 10], [5.0, 0, 7]])  # ending 3 m above it, 5 m aside
    with pytest.raises(f4d.UnsafePlanError, match="no layering within 64 layers"):
        _layers(starts, goals, LIM, None)  # altitude layers (in their vertical plane, one sidesteps instead)
    assert "layers stacked along (0, 1, 0)" in layers(starts, goals, LIM).notes[0]
    m = waves(starts, goals, LIM)
    assert m.strategy == "layers+waves"
    # UAV 2 flies first (wave 0); UAV 1 then, one layer (2 m) up, past UAV 2 at its slot
    assert m.rising.tolist() == [1, 0] and m.delays_s.tolist() == [2.0, 0.0]
    assert m.times_s.tolist() == [0.0, 2.0, 3.0, 8.0, 9.0]
    assert m.positions_m[:, -1] == pytest.approx(goals)
    rep = f4d.verify([(m.times_s, m.positions_m[i]) for i in range(2)], safe_distance_m=2.0)
    assert rep.ok and rep.separation.min_distance_m == pytest.approx(np.sqrt(5.0), abs=1e-9)
    assert _sampled_min(m) == pytest.approx(np.sqrt(5.0), abs=1e-3)


@pytest.mark.parametrize("seed", range(4))
def test_waves_match_the_exact_verifier_and_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    starts, goals = _inverted_columns(rng, 3)
    with pytest.raises(f4d.UnsafePlanError):
        layers(starts, goals, LIM)
    m = waves(starts, goals, LIM)
    assert m.positions_m[:, -1] == pytest.approx(goals) and m.positions_m[:, 0] == pytest.approx(starts)
    assert len(np.unique(m.delays_s)) >= 2  # ordered in time, only where a column inverts
    rep = f4d.verify([(m.times_s, m.positions_m[i]) for i in range(len(starts))], safe_distance_m=2.0)
    sampled = _sampled_min(m)
    assert rep.ok and sampled >= 2.0 - 1e-6
    assert rep.separation.min_distance_m == pytest.approx(sampled, abs=2e-3)


def test_a_column_swap_cannot_be_ordered():
    """Each UAV's slot is 1 m from the other's start: neither can go first, so waves give up (the default
    strategy's layers plan it: one UAV steps out of the pair's vertical plane)."""
    starts = np.array([[0.0, 0, 10], [0.0, 0, 13]])
    goals = np.array([[1.0, 0, 13], [1.0, 0, 10]])
    with pytest.raises(
        f4d.UnsafePlanError, match="waves: no order of a conflicting cluster of 2 UAV.s. in 5 waves keeps every pair"
    ):
        waves(starts, goals, LIM)
    m = altitude(starts, goals, LIM)
    assert m.strategy == "altitude" and "layers stacked along (0, 1, 0)" in m.notes[0]


def test_altitude_orders_in_waves_or_offsets_whichever_flies_shorter():
    """Three inverted columns: the default strategy falls from layers to offsets, the vertical split and waves
    (a small fleet: all three tried), keeps the shortest stage and says so."""
    from formation4d.avoidance.layers import offsets
    from formation4d.avoidance.relay import vertical_split

    starts, goals = _inverted_columns(np.random.default_rng(5), 3)
    m = altitude(starts, goals, LIM)
    w, o = waves(starts, goals, LIM), offsets(starts, goals, LIM)
    v = vertical_split(starts, goals, LIM, (layers,))
    assert m.strategy == "offsets" and m.duration_s == o.duration_s < min(w.duration_s, v.duration_s)
    assert m.notes[-1].endswith(
        f"waves {w.duration_s:.2f} s, vertical split {v.duration_s:.2f} s, offsets {o.duration_s:.2f} s; used offsets"
    )


def test_a_plan_in_waves_flies_the_smooth_time_law_and_verifies(monkeypatch):
    """The inverted columns there and back with the slots as given (the assignment fixed to the identity, which
    keeps the inversions) and the stages forced into waves: the default smooth time law and the exact
    verification take the waves' rests as phases."""
    import importlib

    from formation4d.assignment import assignment_from_permutation

    plan_module = importlib.import_module("formation4d.plan")
    layers_module = importlib.import_module("formation4d.avoidance.layers")
    monkeypatch.setattr(
        plan_module,
        "assign",
        lambda cur, g, cost, previous=None: assignment_from_permutation(cur, g, np.arange(len(cur)), cost),
    )
    monkeypatch.setitem(layers_module.STRATEGIES, "altitude", lambda s, g, lim, window_s=0.0: waves(s, g, lim))
    starts, goals = _inverted_columns(np.random.default_rng(5), 3)
    pl = f4d.plan([starts, goals, starts], 2.0, speed_mps=4.0, climb_speed_mps=2.0)
    assert [s.motion.strategy for s in pl.stages] == ["layers+waves", "layers+waves"]
    assert all(len(np.unique(s.motion.delays_s)) == 2 for s in pl.stages)
    assert pl.report.ok and pl.report.separation.min_distance_m >= 2.0


def test_rows_read_lazily_give_the_broad_phase_plan_and_spare_it_where_waves_fail_early(monkeypatch):
    """The horizontal rows read one UAV at a time are the broad phase's rows: the plan is the one the broad
    phase gives (read all at once from the start); where a cluster no order resolves stops the greedy early, the
    horizontal broad phase over the whole fleet is never run."""
    import importlib

    wv = importlib.import_module("formation4d.avoidance.waves")

    class Eager(wv.LazyRows):
        def __init__(self, *a):
            super().__init__(*a)
            self.lazy = 0

    s, g = _inverted_columns(np.random.default_rng(0), 3)
    k = np.arange(144)
    grid = np.stack([100.0 + 3 * (k % 12), 3.0 * (k // 12), np.full(144, 5.0)], axis=1)  # bystanders crossing:
    turned = np.stack([233.0 - grid[:, 0], grid[:, 1], np.full(144, 5.0)], axis=1)  # the grid mirrored
    s, g = np.concatenate([s, grid]), np.concatenate([g, turned])
    lazy = waves(s, g, LIM)
    with monkeypatch.context() as m:
        m.setattr(wv, "LazyRows", Eager)
        eager = waves(s, g, LIM)
    assert np.array_equal(lazy.positions_m, eager.positions_m) and np.array_equal(lazy.times_s, eager.times_s)
    assert "candidate pair(s) from the horizontal broad phase" in eager.notes[0] and len(np.unique(lazy.delays_s)) >= 2
    assert int((lazy.rising != 0).sum()) > 3
    calls = []
    real = wv.moving_pairs_within
    monkeypatch.setattr(wv, "moving_pairs_within", lambda a, b, r: calls.append(a.shape[1]) or real(a, b, r))
    swap_s = np.concatenate([s, [[300.0, 300, 1], [300.0, 300, 3.5]]])  # a low column swap in place: no order
    swap_g = np.concatenate([g, [[300.0, 300, 3.5], [300.0, 300, 1]]])
    with pytest.raises(f4d.UnsafePlanError, match="no order of a conflicting cluster"):
        waves(swap_s, swap_g, LIM)
    assert calls == [3]  # only the 3D broad phase (straight-line conflicts), no horizontal one


@pytest.mark.parametrize("compiled", [True, False])
def test_a_uavs_cross_wave_neighbours_are_the_exact_ones(rng, monkeypatch, compiled):
    """:func:`.waves._near` (a box test, compiled with numba or numpy, then the exact distances on what it keeps)
    against the four exact horizontal point-to-track distances over the whole fleet, starts and slots on a
    1 m lattice (pairs exactly d_safe from a track), UAVs that do not move and UAVs moving only up."""
    from formation4d.avoidance import waves as w
    from formation4d.geometry import point_segment_distance

    monkeypatch.setattr(w, "have_numba", (lambda: True) if compiled else (lambda: False))
    n = 600
    s, g = np.round(rng.uniform(0, 25, (n, 3))), np.round(rng.uniform(0, 25, (n, 3)))
    g[:60] = s[:60]
    g[60:120, :2] = s[60:120, :2]
    flat_s, flat_g = s * [1, 1, 0], g * [1, 1, 0]
    found = 0
    for i in range(n):
        a, b = flat_s[i][None], flat_g[i][None]
        r = 2.0 + 1e-6
        hit = (
            (point_segment_distance(flat_s, a, b) < r)
            | (point_segment_distance(flat_g, a, b) < r)
            | (point_segment_distance(a, flat_s, flat_g) < r)
            | (point_segment_distance(b, flat_s, flat_g) < r)
        )
        hit[i] = False
        assert w._near(i, s, g, 2.0).tolist() == np.flatnonzero(hit).tolist()
        found += int(hit.sum())
    assert found > 5000


@pytest.mark.parametrize("seed", range(3))
def test_the_main_wave_compiled_gives_the_numpy_plan(monkeypatch, seed):
    """The main wave's placements compiled (numba, :mod:`._greedy_kernels`; rows read a few UAVs ahead) give the
    numpy greedy's waves and layers -- inverted columns ordered in time, UAVs hovering above their tracks placed
    after them (their main-wave placement has cross-wave tests: left to the numpy step), a crossing grid lifted
    -- and fail where it fails."""
    import importlib

    pytest.importorskip("numba")
    wv = importlib.import_module("formation4d.avoidance.waves")
    monkeypatch.setattr(importlib.import_module("formation4d.avoidance.base"), "CHUNK_ROWS", 5)  # many chunks
    s, g = _inverted_columns(np.random.default_rng(seed), 6)
    hover = (s[::2] + g[::2]) / 2 * [1, 1, 0] + [0, 0, 25.0]  # above each column's track, at rest
    k = np.arange(144)
    grid = np.stack([100 + 3.0 * (k % 12), 3.0 * (k // 12) - 15, np.full(144, 5.0)], axis=1)
    turned = np.stack([233.0 - grid[:, 0], grid[:, 1], np.full(144, 5.0)], axis=1)  # the grid mirrored
    s, g = np.concatenate([s, hover, grid]), np.concatenate([g, hover, turned])
    swap_s = np.concatenate([s, [[300.0, 300, 1], [300.0, 300, 3.5]]])  # a low column swap in place: no order
    swap_g = np.concatenate([g, [[300.0, 300, 3.5], [300.0, 300, 1]]])
    for a, b in ((s, g), (swap_s, swap_g)):
        got = []
        for compiled in (True, False):
            monkeypatch.setattr(wv, "have_numba", lambda c=compiled: c)
            try:
                m = waves(a, b, LIM)
                got.append((m.times_s, m.positions_m, m.rising, m.delays_s, m.notes))
            except f4d.UnsafePlanError as exc:
                got.append(str(exc))
        if a is s:
            (t1, p1, r1, d1, n1), (t2, p2, r2, d2, n2) = got
            assert np.array_equal(t1, t2) and np.array_equal(p1, p2) and np.array_equal(r1, r2)
            assert np.array_equal(d1, d2) and n1 == n2 and len(np.unique(d1)) >= 2 and (r1 != 0).sum() > 100
        else:
            assert got[0] == got[1] and "no order of a conflicting cluster" in got[0]
