"""The trajectory verifier's bounded work on a planned fleet (formation4d.verify): shared straight runs back to
back read each instant's closest pair once, and the speed check solves only the pieces that move along its
axes -- the same answers as the pair-by-pair check, as solving every piece, and as dense sampling."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

import formation4d as f4d
from formation4d.trajectory import DEGREE

poly = importlib.import_module("formation4d.verify.polynomial")
dyn = importlib.import_module("formation4d.verify.dynamics")


@pytest.fixture(scope="module")
def planned():
    """A 240-UAV ground grid -> sphere -> grid show (28,680 pairs: above the pair-by-pair limit, so its phases are
    checked as shared straight runs)."""
    n = 240
    ground = f4d.grid(n, 2.5)
    air = f4d.sphere(n, radius_m=18.0, altitude_m=30.0)
    return f4d.plan([ground, air, ground], 2.0).trajectory


def test_back_to_back_runs_read_each_instants_closest_pair_once(planned, monkeypatch):
    runs = poly._shared_runs(planned)
    joined = sum(1 for a, b in zip(runs[:-1], runs[1:]) if a.k1 == b.k0)
    assert len(runs) >= 3 and joined == len(runs) - 1  # one run per phase, each starting where the last ended
    calls = []
    lin = importlib.import_module("formation4d.verify.linear")
    real = lin._closest_gap
    monkeypatch.setattr(lin, "_closest_gap", lambda p: calls.append(len(p)) or real(p))
    monkeypatch.setattr(poly, "_closest_gap", lin._closest_gap)
    got = poly.min_separation_trajectory(planned, 2.0)
    assert len(calls) == len(runs) + 1  # was 2 per run
    monkeypatch.setattr(poly, "ALL_PAIRS_MAX", 10**12)
    monkeypatch.setattr(poly, "ALL_PAIR_PIECES_MAX", 10**12)
    ref = poly.min_separation_trajectory(planned, 2.0)  # every pair over every piece, no broad phase
    assert got.min_distance_m == pytest.approx(ref.min_distance_m, abs=1e-9) and got.pair == ref.pair
    assert got.t_s == pytest.approx(ref.t_s, abs=1e-6) and got.violations == ref.violations == 0


def test_the_speed_check_solves_only_moving_pieces_and_matches_every_piece_and_sampling(planned):
    n, K = planned.n_uavs, planned.n_pieces
    h = np.broadcast_to(planned.durations_s, (n, K)).reshape(-1)
    c = planned.coeffs.reshape(n * K, DEGREE + 1, 3)
    v0, v1, v2 = c[:, 1].copy(), 2 * c[:, 2], 3 * c[:, 3]
    # the take-off and landing pieces are at rest horizontally; every piece moves vertically here, so some
    # pieces are stopped by hand (velocity zero throughout)
    assert ((v0[:, :2] == 0) & (v1[:, :2] == 0) & (v2[:, :2] == 0)).all(axis=1).any()
    stop = np.random.default_rng(5).random(len(h)) < 0.1
    v0[stop], v1[stop], v2[stop] = 0.0, 0.0, 0.0
    for axes in (slice(0, 2), slice(2, 3)):
        best, at = dyn._max_norm_quadratic(v0[:, axes], v1[:, axes], v2[:, axes], h)
        every, every_at = dyn._max_norm_quadratic_moving(v0[:, axes], v1[:, axes], v2[:, axes], h)
        still = ~((v0[:, axes] != 0).any(axis=1) | (v1[:, axes] != 0).any(axis=1) | (v2[:, axes] != 0).any(axis=1))
        assert 0 < still.sum() < len(h)  # some pieces at rest along these axes, some not
        assert np.array_equal(best, every) and np.array_equal(at[~still], every_at[~still])
        assert (best[still] == 0).all() and (at[still] == 0).all()
        tau = np.linspace(0.0, 1.0, 201)[None, :, None] * h[:, None, None]
        sampled = np.linalg.norm(v0[:, None, axes] + tau * v1[:, None, axes] + tau**2 * v2[:, None, axes], axis=2)
        assert (best >= sampled.max(axis=1) - 1e-12).all() and (best - sampled.max(axis=1) < 1e-3).all()


def test_the_speed_check_takes_a_trapezoids_pieces_at_their_ends(planned, monkeypatch):
    """A piece of a trapezoidal profile has a velocity linear in tau (c2 = 0): its speed is largest at an end,
    so no root is solved for it, and the check says what solving every piece says, bit for bit; a piece with
    c2 != 0 (an S-curve's) is still solved."""
    n, K = planned.n_uavs, planned.n_pieces
    h = np.broadcast_to(planned.durations_s, (n, K)).reshape(-1)
    c = planned.coeffs.reshape(n * K, DEGREE + 1, 3)
    v0, v1 = c[:, 1].copy(), 2 * c[:, 2]
    v2 = np.zeros_like(v0)
    curved = np.random.default_rng(7).random(len(h)) < 0.2
    v2[curved] = np.random.default_rng(8).normal(size=(int(curved.sum()), 3))
    solved = []
    real = dyn.real_roots_unit
    monkeypatch.setattr(dyn, "real_roots_unit", lambda df: solved.append(len(df)) or real(df))
    for axes in (slice(0, 2), slice(2, 3)):
        solved.clear()
        best, at = dyn._max_norm_quadratic(v0[:, axes], v1[:, axes], v2[:, axes], h)
        assert solved == [int(curved.sum())]  # the trapezoid's pieces are read at their ends
        every, every_at = dyn._max_norm_quadratic_moving(v0[:, axes], v1[:, axes], v2[:, axes], h)
        moving = (v0[:, axes] != 0).any(axis=1) | (v1[:, axes] != 0).any(axis=1) | curved
        assert np.array_equal(best, every) and np.array_equal(at[moving], every_at[moving])
