"""fastassign: column generation with an LP-dual certificate, checked against scipy's dense optimum."""

import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

import formation4d as f4d
import formation4d.assignment.sparse as fa
from formation4d.errors import InputError
from formation4d.assignment.sparse import assign_fast, improving_swaps, lower_bound, swap_stabilize


def dense_cost(a, b, cost):
    return cdist(a, b, "sqeuclidean" if cost == "squared" else "euclidean")


def lsa_optimum(a, b, cost):
    c = dense_cost(a, b, cost)
    r, s = linear_sum_assignment(c)
    return float(c[r, s].sum())


def all_pairs_swap_stable(a, b, perm, cost, rtol=1e-12):
    """Independent oracle: no exchange of two UAVs' slots lowers the cost (full matrix, every pair)."""
    c = dense_cost(a, b, cost)
    cs = c[:, perm]  # cs[i, j] = cost of UAV i flying to UAV j's slot
    d = np.diag(cs)
    delta = cs + cs.T - d[:, None] - d[None, :]
    return bool(delta.min() >= -rtol * max(1.0, c.max()))


def instance(kind, n, seed):
    rng = np.random.default_rng(seed)
    if kind == "planar":
        return rng.uniform(0, 50, (n, 2)) @ np.eye(2, 3), rng.uniform(20, 70, (n, 2)) @ np.eye(2, 3) + [0, 0, 15]
    if kind == "box3d":
        return rng.uniform(0, 30, (n, 3)), rng.uniform(0, 30, (n, 3)) + [10, 0, 5]
    if kind == "sphere":
        g = f4d.grid(n, 3.0, altitude_m=0)
        r = math.sqrt(n * 9 / (4 * math.pi))
        return g, f4d.sphere(n, r, altitude_m=r + 10)
    if kind == "lines":  # two parallel lines of slots, swapped
        h = n // 2
        x = np.arange(h) * 3.0
        l1 = np.column_stack([x, np.zeros(h), np.full(h, 10.0)])
        l2 = np.column_stack([x, np.full(h, 30.0), np.full(h, 10.0)])
        return np.vstack([l1, l2]), np.vstack([l2, l1])
    raise ValueError(kind)


CASES = [(kind, n, seed) for kind in ("planar", "box3d", "sphere", "lines")
         for n, seed in ((60, 1), (150, 2), (300, 3))]


def use_solver(monkeypatch, solver):
    """``ortools`` (the default when installed), ``lapmod`` (OR-tools absent) or ``coarse``: OR-tools with the
    reduced costs rounded to 8 integer levels, so its answers are often suboptimal in float and the exact
    lapmod fallback must catch them."""
    if solver == "lapmod":
        monkeypatch.setattr(fa, "_have_ortools", lambda: False)
    elif solver == "coarse":
        pytest.importorskip("ortools")
        calls = {"lapmod": 0}
        real = fa._sparse_solve

        def counted(*a):
            calls["lapmod"] += 1
            return real(*a)

        monkeypatch.setattr(fa, "_ortools_levels", lambda n: 8.0)
        monkeypatch.setattr(fa, "_sparse_solve", counted)
        return calls
    else:
        pytest.importorskip("ortools")
    return None


@pytest.mark.parametrize("solver", ["ortools", "lapmod", "coarse"])
@pytest.mark.parametrize("cost", ["squared", "distance"])
@pytest.mark.parametrize("kind,n,seed", CASES)
def test_column_generation_matches_scipy_optimum(kind, n, seed, cost, solver, monkeypatch):
    monkeypatch.setattr(fa, "_BASE", 40)  # exercise the multiscale recursion at test sizes
    calls = use_solver(monkeypatch, solver)
    a, b = instance(kind, n, seed)
    r = assign_fast(a, b, cost, dense_max=0)
    opt = lsa_optimum(a, b, cost)
    assert sorted(r.slot_of_uav.tolist()) == list(range(n))
    assert r.method.startswith("column-generation")
    assert r.optimal
    assert r.total_cost == pytest.approx(opt, rel=1e-9)
    assert r.lower_bound <= opt * (1 + 1e-12)
    assert r.lower_bound == pytest.approx(opt, rel=1e-9)
    assert r.gap == 0.0
    assert all_pairs_swap_stable(a, b, np.asarray(r.slot_of_uav), cost)
    assert r.slot_of_uav.dtype == np.int64 and not r.slot_of_uav.flags.writeable
    if calls is not None and kind != "lines":  # 8 levels cannot tell the near-ties apart: lapmod had to step in
        assert calls["lapmod"] > 0


@pytest.mark.parametrize("cost", ["squared", "distance"])
def test_dense_path_is_scipy_optimum(cost):
    a, b = instance("box3d", 200, 7)
    r = assign_fast(a, b, cost)
    assert r.method == "dense" and r.optimal and r.iterations == 0
    assert r.total_cost == pytest.approx(lsa_optimum(a, b, cost), rel=1e-12)


@pytest.mark.parametrize("cost", ["squared", "distance"])
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_truncated_run_is_honest_and_swap_stable(cost, seed, monkeypatch):
    """One round with 2 candidates per row is rarely optimal: the claim must still be true."""
    monkeypatch.setattr(fa, "_BASE", 1000)  # no multiscale prices: start from plain nearest neighbours
    a, b = instance("box3d", 250, seed)
    r = assign_fast(a, b, cost, dense_max=0, k=2, max_iterations=1)
    opt = lsa_optimum(a, b, cost)
    assert r.lower_bound <= opt * (1 + 1e-12)
    assert r.total_cost >= opt * (1 - 1e-12)
    if r.optimal:
        assert r.total_cost == pytest.approx(opt, rel=1e-9)
    else:
        assert r.gap == pytest.approx((r.total_cost - r.lower_bound) / r.total_cost, rel=1e-12)
        assert r.gap >= (r.total_cost - opt) / r.total_cost - 1e-12
        assert r.swap_stable
    assert all_pairs_swap_stable(a, b, np.asarray(r.slot_of_uav), cost)


def test_truncated_run_is_actually_truncated(monkeypatch):
    """The previous test must see the non-certified path at least once (else it checks nothing new)."""
    monkeypatch.setattr(fa, "_BASE", 1000)
    a, b = instance("box3d", 250, 11)
    r = assign_fast(a, b, "squared", dense_max=0, k=2, max_iterations=1)
    assert not r.optimal and r.gap > 0 and r.iterations == 1


@pytest.mark.parametrize("seed", range(5))
def test_lower_bound_holds_for_any_prices(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(0, 10, (40, 3)), rng.uniform(0, 10, (40, 3))
    for cost in ("squared", "distance"):
        opt = lsa_optimum(a, b, cost)
        p = rng.normal(0, 30, 40)
        lb = lower_bound(a, b, p, cost)
        brute = (dense_cost(a, b, cost) + p[None, :]).min(axis=1).sum() - p.sum()
        assert lb == pytest.approx(brute, rel=1e-12, abs=1e-9)
        assert lb <= opt + 1e-9


def test_swap_stabilize_removes_every_improving_swap():
    rng = np.random.default_rng(5)
    a, b = rng.uniform(0, 20, (80, 3)), rng.uniform(0, 20, (80, 3))
    perm0 = rng.permutation(80)
    assert not all_pairs_swap_stable(a, b, perm0, "squared")
    partner, gain = improving_swaps(a, b, perm0)
    i = int(np.argmax(gain))
    c = dense_cost(a, b, "squared")
    j = partner[i]
    assert gain[i] == pytest.approx(c[i, perm0[i]] + c[j, perm0[j]] - c[i, perm0[j]] - c[j, perm0[i]])
    perm, rounds = swap_stabilize(a, b, perm0)
    assert rounds > 0 and sorted(perm.tolist()) == list(range(80))
    assert all_pairs_swap_stable(a, b, perm, "squared")
    assert (improving_swaps(a, b, perm)[0] == -1).all()


def test_ground_reduction_keeps_the_full_cost():
    """All starts on the ground: solved in 2D, reported in 3D (cost and bound include the altitude term)."""
    a, b = instance("sphere", 300, 0)
    r = assign_fast(a, b, dense_max=0)
    opt = lsa_optimum(a, b, "squared")
    assert r.total_cost == pytest.approx(opt, rel=1e-9)
    assert r.lower_bound == pytest.approx(opt, rel=1e-9)


def test_one_and_two_uavs():
    r = assign_fast([[0, 0, 0]], [[3, 4, 0]])
    assert r.slot_of_uav.tolist() == [0] and r.total_cost == 25.0 and r.lower_bound == 25.0 and r.optimal
    r = assign_fast([[0, 0, 0], [10, 0, 0]], [[11, 0, 0], [1, 0, 0]])
    assert r.slot_of_uav.tolist() == [1, 0] and r.total_cost == 2.0 and r.optimal and r.gap == 0.0
    r = assign_fast([[0, 0, 0], [10, 0, 0]], [[11, 0, 0], [1, 0, 0]], "distance")
    assert r.slot_of_uav.tolist() == [1, 0] and r.total_cost == 2.0


def test_bad_input():
    with pytest.raises(InputError, match=r"^assign_fast: unknown cost 'cube', expected one of distance, squared$"):
        assign_fast([[0, 0, 0]], [[1, 0, 0]], "cube")
    with pytest.raises(InputError, match=r"^assign_fast: expected as many slots as UAVs, got 1 slots for 2 UAVs$"):
        assign_fast([[0, 0, 0], [1, 1, 1]], [[1, 0, 0]])
    with pytest.raises(InputError, match=r"^assign_fast: starts and goals must be finite numbers$"):
        assign_fast([[0, 0, np.nan]], [[1, 0, 0]])


def test_a_stage_flown_backwards_starts_from_the_earlier_proof(monkeypatch):
    """Grid -> sphere -> the same grid: the return is the first problem transposed, so the first certificate
    proves the return's optimum (checked over all pairs, and against scipy); spoiled duals are refuted and the
    column generation takes over, still exact."""
    monkeypatch.setattr(fa, "_BASE", 40)
    a, b = instance("sphere", 300, 0)
    rng = np.random.default_rng(1)
    a = a[rng.permutation(len(a))]  # UAV numbering unrelated to slot numbering
    ground = a[rng.permutation(len(a))]  # the landing formation: the take-off spots, in another order
    first = assign_fast(a, b, "squared", dense_max=0)
    assert first.optimal and first.row_duals is not None
    back_starts = b[first.slot_of_uav]
    warm = fa.reverse_warm_start(a, b, first, back_starts, ground)
    assert warm is not None
    back = assign_fast(back_starts, ground, "squared", dense_max=0, warm=warm)
    assert back.method == "warm-start" and back.optimal
    assert back.total_cost == pytest.approx(lsa_optimum(back_starts, ground, "squared"), rel=1e-9)
    assert np.array_equal(ground[back.slot_of_uav], a)  # everybody flies home
    # spoiled duals: the certificate fails, column generation finds the optimum anyway
    spoiled = (warm[0], warm[1] + rng.normal(0, 50.0, len(a)))
    again = assign_fast(back_starts, ground, "squared", dense_max=0, warm=spoiled)
    assert again.method.startswith("column-generation") and again.optimal
    assert again.total_cost == pytest.approx(back.total_cost, rel=1e-9)
    # not a reversal: no warm start offered
    assert fa.reverse_warm_start(a, b, first, back_starts, b) is None
    assert fa.reverse_warm_start(a, b, first, back_starts + 1.0, ground) is None


def test_plan_lands_the_fleet_back_on_its_proof():
    """In plan(), the landing stage of ground grid -> sphere -> ground grid uses the take-off stage's certificate."""
    g = f4d.grid(650, 3.0, altitude_m=0.0)
    pl = f4d.plan([g, f4d.sphere(650, 22.0, altitude_m=32.0), g], 2.0)
    up, down = (s.assignment.certificate for s in pl.stages)
    assert up.method == "column-generation" and down.method == "warm-start" and down.optimal
    assert pl.report.ok
