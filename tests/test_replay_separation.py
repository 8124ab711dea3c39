"""The exact minimum separation of replayed missions (every UAV on its own clock: thousands of short shared
pieces) through the windowed broad phase of formation4d.verify.polynomial: the same minimum, pair, instant and
violations as the pair-by-pair check, on random small fleets (flown through the firmware model with random
start offsets and holds), with margins, with long pieces cut into sub-intervals, and next to dense sampling."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from formation4d.missions.facts import firmware_params
from formation4d.missions.model import MissionLeg, flown_trajectory, fly
from formation4d.trajectory import Trajectory, taylor_shift

poly = importlib.import_module("formation4d.verify.polynomial")


def _replayed(rng, n, legs=4, spread=4.0, firmware="px4"):
    """``n`` UAVs on a jittered grid, each flying ``legs`` random rest-to-rest legs with random holds, started at
    its own offset: the shape of a Monte-Carlo replay (formation4d.missions.replay)."""
    fw = firmware_params(firmware)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(spread * (k % side), spread * (k // side), 10.0) for k in range(n)])
    flown = []
    for i in range(n):
        start = grid[i] + rng.uniform(-0.5, 0.5, 3) * [1, 1, 0]
        pos, out = start, []
        for _ in range(legs):
            pos = pos + rng.uniform(-6, 6, 3) * [1, 1, 0.3]
            cruise = float(rng.uniform(1.0, 5.0))
            out.append(MissionLeg(tuple(pos), cruise, 2.0, 1.5, 0.0, float(rng.uniform(0, 2))))
        flown.append(fly(start, out, fw, start_offset_s=float(rng.uniform(0, 0.5))))
    return flown_trajectory(flown)


def _random_cubics(rng, n, pieces, spread=5.0):
    """Continuous random cubic motion on shared breakpoints, some UAVs at rest in some pieces."""
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 3.0, pieces))])
    c = np.zeros((n, pieces, 4, 3))
    start = rng.uniform(-spread, spread, (n, 3))
    for k in range(pieces):
        c[:, k, 0] = start if k == 0 else taylor_shift(c[:, k - 1], t[k] - t[k - 1])[:, 0]
        still = rng.random(n) < 0.3
        for d in range(1, 4):
            c[:, k, d] = rng.normal(size=(n, 3)) * (1.0, 0.5, 0.2)[d - 1]
            c[still, k, d] = 0.0
    return Trajectory(t, c)


def _pair_by_pair(traj, safe, monkeypatch, **kw):
    monkeypatch.setattr(poly, "ALL_PAIR_PIECES_MAX", 10**12)
    return poly.min_separation_trajectory(traj, safe, **kw)


def _windowed(traj, safe, monkeypatch, **kw):
    monkeypatch.setattr(poly, "ALL_PAIR_PIECES_MAX", 0)
    return poly.min_separation_trajectory(traj, safe, **kw)


def _same(a, b):
    assert (a.min_distance_m, a.pair, a.t_s) == (b.min_distance_m, b.pair, b.t_s)
    assert a.violations == b.violations and a.violating_pairs == b.violating_pairs


@pytest.mark.parametrize("seed", range(6))
def test_replayed_fleets_give_the_pair_by_pair_answer_exactly(seed, monkeypatch):
    rng = np.random.default_rng(1800 + seed)
    traj = _replayed(rng, int(rng.integers(6, 13)), legs=3)
    assert traj.n_pieces > 100  # every UAV's own breakpoints: many short shared pieces
    safe = float(rng.uniform(1.5, 4.0))
    ref = _pair_by_pair(traj, safe, monkeypatch)
    fast = _windowed(traj, safe, monkeypatch)
    _same(fast, ref)  # bit for bit: the same kernel on the same pairs and pieces, folded in the same order
    k, i, j = poly._window_candidates(traj, np.flatnonzero(traj.durations_s > 0), safe, safe)
    assert len(k) < 0.2 * traj.n_pieces * traj.n_uavs * (traj.n_uavs - 1) / 2  # and far fewer tests


@pytest.mark.parametrize("seed", range(4))
def test_random_cubics_with_violations_and_margins(seed, monkeypatch):
    rng = np.random.default_rng(1810 + seed)
    traj = _random_cubics(rng, int(rng.integers(5, 25)), int(rng.integers(3, 12)))
    for safe in (1.0, 3.0):  # few violations, many
        _same(_windowed(traj, safe, monkeypatch), _pair_by_pair(traj, safe, monkeypatch))
    margins = rng.uniform(0.0, 0.4, (traj.n_uavs, traj.n_pieces))
    ref = _pair_by_pair(traj, 2.0, monkeypatch, margins_m=margins)
    _same(_windowed(traj, 2.0, monkeypatch, margins_m=margins), ref)


def test_long_pieces_are_cut_into_sub_intervals_and_stay_exact(monkeypatch):
    """A step far below the motion cuts every piece into many cells: the candidates are still every pair that
    matters; the minimum is the pair-by-pair check's to round-off (each cell's exact minimum over its own
    interval), and dense sampling never finds closer."""
    rng = np.random.default_rng(1820)
    traj = _random_cubics(rng, 20, 4)
    ref = _pair_by_pair(traj, 2.0, monkeypatch)
    fast = _windowed(traj, 2.0, monkeypatch, max_step_m=0.05)
    piece, *_ = poly._cells(traj, np.arange(traj.n_pieces), 0.05)
    assert len(piece) > 20 * traj.n_pieces
    assert fast.min_distance_m == pytest.approx(ref.min_distance_m, abs=1e-9) and fast.pair == ref.pair
    assert fast.t_s == pytest.approx(ref.t_s, abs=1e-9) and fast.violations == ref.violations
    ts = np.linspace(traj.times_s[0], traj.times_s[-1], 4001)
    p = traj.positions_at(ts)
    i, j = np.triu_indices(traj.n_uavs, 1)
    dense = np.linalg.norm(p[i] - p[j], axis=2).min()
    assert fast.min_distance_m <= dense + 1e-12 and dense - fast.min_distance_m < 1e-2


def test_above_the_pair_limit_shared_runs_and_windows_agree_with_pair_by_pair(monkeypatch):
    """The large-fleet branch (shared straight runs first, then the windowed broad phase) on a replayed fleet:
    the same figures to round-off."""
    rng = np.random.default_rng(1830)
    traj = _replayed(rng, 12, legs=3)
    ref = _pair_by_pair(traj, 3.0, monkeypatch)
    monkeypatch.setattr(poly, "ALL_PAIRS_MAX", 0)
    big = poly.min_separation_trajectory(traj, 3.0)
    assert big.min_distance_m == pytest.approx(ref.min_distance_m, abs=1e-9) and big.pair == ref.pair
    assert big.t_s == pytest.approx(ref.t_s, abs=1e-9) and big.violations == ref.violations


def test_pieces_that_cannot_be_shared_are_left_to_the_polynomial_check():
    """The cheap necessary condition of a shared straight motion keeps every piece of a shared phase (one law,
    one line per UAV) and drops a piece where two UAVs follow different laws."""
    n, t = 12, np.array([0.0, 1.0, 2.5])
    rng = np.random.default_rng(1840)
    c = np.zeros((n, 2, 4, 3))
    c[:, :, 0] = rng.uniform(-5, 5, (n, 1, 3))
    d = rng.normal(size=(n, 3))
    for k, law in enumerate(([0.0, 1.0, 0.5, -0.1], [0.0, 0.7, -0.2, 0.05])):
        c[:, k, 1:] = np.array(law[1:])[None, :, None] * d[:, None, :]
    assert poly._maybe_shared(Trajectory(t, c)).tolist() == [True, True]
    c[0, 1, 2] += [0.3, 0.0, 0.0]  # UAV 1 accelerates off its line in the second piece
    assert poly._maybe_shared(Trajectory(t, c)).tolist() == [True, False]
