"""Auction and random assignment against independent oracles (brute force over itertools.permutations)."""

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from formation4d.assignment import assign, cost_matrix
from formation4d.assignment.auction import (
    auction,
    auction_assign,
    auction_batch,
)
from formation4d.assignment.random import random_assignment, random_permutations
from formation4d.errors import InputError


def brute_force(c):
    """Optimal total and one optimal permutation of a small (n, n) cost matrix, by enumeration."""
    n = len(c)
    perms = np.array(list(itertools.permutations(range(n))))
    totals = c[np.arange(n), perms].sum(axis=1)
    k = int(np.argmin(totals))
    return float(totals[k]), perms[k], totals


def is_permutation(p):
    return sorted(np.asarray(p).tolist()) == list(range(len(p)))


@pytest.mark.parametrize("eps", [10.0, 2.0, 0.5, 0.05])
def test_auction_within_n_eps_of_brute_force(eps):
    rng = np.random.default_rng(41)
    worst_excess = 0.0
    for _ in range(60):
        n = int(rng.integers(2, 8))
        c = rng.uniform(0.0, 50.0, (n, n))
        opt, _, _ = brute_force(c)
        r = auction(c, eps)
        assert is_permutation(r.slot_of_uav)
        assert r.total_cost == pytest.approx(c[np.arange(n), r.slot_of_uav].sum())
        assert r.bound == n * eps
        assert opt - 1e-9 <= r.total_cost <= opt + n * eps + 1e-9
        worst_excess = max(worst_excess, r.total_cost - opt)
    if eps >= 2.0:  # the bound is not vacuous: coarse epsilon really does give sub-optimal assignments
        assert worst_excess > 0.0


def test_auction_exact_for_small_epsilon():
    rng = np.random.default_rng(7)
    for _ in range(80):
        n = int(rng.integers(1, 8))
        c = rng.uniform(0.0, 100.0, (n, n))
        opt, perm, totals = brute_force(c)
        gaps = np.sort(np.unique(totals))
        delta = gaps[1] - gaps[0] if len(gaps) > 1 else 1.0
        eps = 0.9 * delta / n  # eps < delta / n guarantees the exact optimum
        r = auction(c, eps)
        assert r.total_cost == pytest.approx(opt, abs=1e-9)
        assert np.array_equal(r.slot_of_uav, perm)  # gap > 0, so the optimum is unique


def test_auction_integer_costs_exact_below_one_over_n():
    """The classic integer case: eps < 1/n is exact, even with many tied costs."""
    rng = np.random.default_rng(3)
    for _ in range(60):
        n = int(rng.integers(2, 8))
        c = rng.integers(0, 6, (n, n)).astype(float)
        opt, _, _ = brute_force(c)
        assert auction(c, 1.0 / (n + 1)).total_cost == opt


def test_auction_on_formations_matches_lsa_at_scale():
    rng = np.random.default_rng(5)
    a = rng.uniform(-50, 50, (40, 3))
    b = rng.uniform(-50, 50, (40, 3))
    for cost in ("distance", "squared"):
        c = cost_matrix(a, b, cost)
        r, k = linear_sum_assignment(c)
        opt = c[r, k].sum()
        got = auction_assign(a, b, cost, epsilon=1e-6)
        total = got.total_distance_m if cost == "distance" else got.total_squared_m2
        assert opt - 1e-9 <= total <= opt + 40 * 1e-6 + 1e-9
        assert got.optimal is False and 0 < got.gap < 1e-6


def test_batch_equals_one_at_a_time():
    rng = np.random.default_rng(11)
    c = rng.uniform(0, 30, (25, 6, 6))
    batch = auction_batch(c, 0.3)
    for k in range(25):
        assert np.array_equal(batch[k], auction(c[k], 0.3).slot_of_uav)


def test_auction_does_not_touch_input():
    c = np.arange(16, dtype=float).reshape(4, 4) % 5
    before = c.copy()
    auction(c, 0.01)
    assert np.array_equal(c, before)


def test_single_uav():
    r = auction([[3.5]], 0.1)
    assert r.slot_of_uav.tolist() == [0] and r.total_cost == 3.5


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 7])
@pytest.mark.parametrize("cost", ["distance", "squared"])
def test_hungarian_equals_brute_force(n, cost):
    rng = np.random.default_rng(100 + n)
    for _ in range(5):
        a = rng.uniform(-30, 30, (n, 3))
        b = rng.uniform(-30, 30, (n, 3))
        c = cost_matrix(a, b, cost)
        opt, _, _ = brute_force(c)
        got = assign(a, b, cost)
        total = got.total_distance_m if cost == "distance" else got.total_squared_m2
        assert total == pytest.approx(opt, rel=1e-12)


def test_random_permutations_seeded_and_uniform():
    p1 = random_permutations(3, 60000, np.random.default_rng(9))
    p2 = random_permutations(3, 60000, np.random.default_rng(9))
    assert np.array_equal(p1, p2)
    assert all(is_permutation(row) for row in p1[:200])
    assert np.array_equal(np.sort(p1, axis=1), np.tile(np.arange(3), (60000, 1)))
    _, counts = np.unique(p1, axis=0, return_counts=True)
    assert len(counts) == 6
    assert np.all(np.abs(counts / 60000 - 1 / 6) < 0.01)
    assert not np.array_equal(p1, random_permutations(3, 60000, np.random.default_rng(10)))


def test_random_assignment_never_below_optimum():
    rng = np.random.default_rng(2)
    a = rng.uniform(-20, 20, (6, 3))
    b = rng.uniform(-20, 20, (6, 3))
    opt = assign(a, b, "distance").total_distance_m
    gen = np.random.default_rng(0)
    totals = [random_assignment(a, b, gen).total_distance_m for _ in range(300)]
    assert min(totals) >= opt - 1e-9
    assert np.mean(totals) > opt


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: auction(np.ones((3, 3)), 0.0), "auction: epsilon must be a positive finite number, got 0.0"),
        (lambda: auction(np.ones((3, 3)), math.nan), "auction: epsilon must be a positive finite number, got nan"),
        (
            lambda: auction(np.ones((3, 3)), 0.1, theta=1.0),
            "auction: theta (the epsilon-scaling factor) must be a finite number > 1, got 1.0",
        ),
        (
            lambda: auction(np.ones((3, 4)), 0.1),
            "auction: expected cost matrices of shape (B, N, N) with N >= 1, got (1, 3, 4)",
        ),
        (lambda: auction(np.ones(3), 0.1), "auction: expected an (N, N) cost matrix, got shape (3,)"),
        (lambda: auction([[1.0, math.inf], [0.0, 1.0]], 0.1), "auction: cost matrix has a non-finite entry"),
        (
            lambda: auction_assign(np.zeros((3, 3)), np.zeros((2, 3))),
            "assignment: expected as many slots as UAVs, got 2 slots for 3 UAVs",
        ),
    ],
)
def test_bad_input_messages(call, message):
    with pytest.raises(InputError) as exc:
        call()
    assert str(exc.value) == message
