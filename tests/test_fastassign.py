"""fastassign: column generation with an LP-dual certificate, checked against scipy's dense optimum."""

import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

import formation4d as f4d
import formation4d.assignment.sparse as fa
from formation4d.assignment.scan import have_numba
from formation4d.assignment.sparse import assign_fast, improving_swaps, lower_bound, swap_stabilize
from formation4d.errors import InputError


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


CASES = [
    (kind, n, seed) for kind in ("planar", "box3d", "sphere", "lines") for n, seed in ((60, 1), (150, 2), (300, 3))
]


def count_repairs(monkeypatch, calls, repair=True, numpy=False):
    """Count the dual sweeps that cancelled a negative cycle into ``calls["repair"]``, in the compiled sweep (when
    numba is installed and not ``numpy``) or the numpy one; without ``repair`` the numpy sweep, its cancelling off.
    The augmenting paths are off: the restricted problems go to OR-tools, whose answers the sweep proves."""
    no_augment(monkeypatch)
    if numpy or not repair or not have_numba():
        monkeypatch.setattr(fa, "have_numba", lambda: False)
        real_cancel = fa._cancel_negative_cycles

        def cancel(*a):
            out = real_cancel(*a) if repair else None
            calls["repair"] += out is not None
            return out

        monkeypatch.setattr(fa, "_cancel_negative_cycles", cancel)
        return
    from formation4d.assignment import _sweep_kernels

    real_sweep = _sweep_kernels.dual_sweep

    def sweep(*a):
        out = real_sweep(*a)
        calls["repair"] += out[1] > 0
        return out

    monkeypatch.setattr(_sweep_kernels, "dual_sweep", sweep)


def no_augment(monkeypatch):
    """The restricted problems solved as without the augmenting paths (OR-tools, lapmod, scipy; the sweep)."""
    monkeypatch.setattr(fa, "_AUGMENT_WORK", 0)
    monkeypatch.setattr(fa, "_AUGMENT_COLD_WORK", 0)


def use_solver(monkeypatch, solver):
    """``ortools`` (the default when installed: the augmenting paths first, OR-tools past their budget), ``lapmod``
    (OR-tools absent, the augmenting paths off) or ``coarse``: OR-tools alone with the
    reduced costs rounded to 8 integer levels, so its answers are often suboptimal in float and the dual sweep
    must repair them (cancel negative cycles: the compiled sweep when numba is installed, ``coarse-numpy`` the
    numpy sweep) or, failing that, the exact lapmod fallback; ``coarse-lapmod``: the same without the repair (the
    numpy sweep with its cycle cancelling off), so lapmod must catch them."""
    if solver == "lapmod":
        monkeypatch.setattr(fa, "_have_ortools", lambda: False)
        no_augment(monkeypatch)
    elif solver.startswith("coarse"):
        pytest.importorskip("ortools")
        calls = {"lapmod": 0, "repair": 0}
        real = fa._sparse_solve

        def counted(*a):
            calls["lapmod"] += 1
            return real(*a)

        monkeypatch.setattr(fa, "_ortools_levels", lambda n: 8.0)
        monkeypatch.setattr(fa, "_sparse_solve", counted)
        count_repairs(monkeypatch, calls, repair=solver != "coarse-lapmod", numpy=solver != "coarse")
        return calls
    else:
        pytest.importorskip("ortools")
    return None


@pytest.mark.parametrize("solver", ["ortools", "lapmod", "coarse", "coarse-numpy"])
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
    # the certificate holds to 1e-12 of the cost scale (module docstring): an optimum of 0 may get a bound of -1e-12
    assert r.lower_bound == pytest.approx(opt, rel=1e-9, abs=1e-10)
    assert r.gap == 0.0
    assert all_pairs_swap_stable(a, b, np.asarray(r.slot_of_uav), cost)
    assert r.slot_of_uav.dtype == np.int64 and not r.slot_of_uav.flags.writeable
    if calls is not None and kind != "lines":  # 8 levels cannot tell the near-ties apart: a repair had to step in
        assert calls["repair"] + calls["lapmod"] > 0


@pytest.mark.parametrize("kind,n,seed", [("planar", 150, 2), ("box3d", 300, 3)])
def test_unrepaired_coarse_answers_fall_back_to_lapmod(kind, n, seed, monkeypatch):
    """Without the sweep's cycle cancelling, OR-tools' coarse answers are refused and lapmod solves exactly."""
    monkeypatch.setattr(fa, "_BASE", 40)
    calls = use_solver(monkeypatch, "coarse-lapmod")
    a, b = instance(kind, n, seed)
    r = assign_fast(a, b, "squared", dense_max=0)
    assert r.optimal and r.total_cost == pytest.approx(lsa_optimum(a, b, "squared"), rel=1e-9)
    assert calls["lapmod"] > 0 and calls["repair"] == 0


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
    with pytest.raises(InputError, match=r"^assign_fast: no slots$"):
        assign_fast([[0, 0, 0], [1, 1, 1]], np.zeros((0, 3)))
    with pytest.raises(InputError, match=r"^assign_fast: expected starts and goals of shape \(N, 3\)"):
        assign_fast([[0, 0, 0], [1, 1, 1]], [[1, 0]])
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


# ------------------------------------------------------------------------------ rectangular (spares / empty slots)


def lsa_rect(a, b, cost):
    """scipy's rectangular optimum: (total, slot_of_uav with -1 for spares)."""
    c = dense_cost(a, b, cost)
    r, s = linear_sum_assignment(c)
    perm = np.full(len(a), -1)
    perm[r] = s
    return float(c[r, s].sum()), perm


def rect_instance(kind, n, m, seed):
    """n UAVs, m slots."""
    rng = np.random.default_rng(seed)
    if kind == "planar":
        return rng.uniform(0, 50, (n, 2)) @ np.eye(2, 3), rng.uniform(20, 70, (m, 2)) @ np.eye(2, 3) + [0, 0, 15]
    if kind == "box3d":
        return rng.uniform(0, 30, (n, 3)), rng.uniform(0, 30, (m, 3)) + [10, 0, 5]
    if kind == "sphere":  # ground grid -> sphere with fewer or more slots
        r = math.sqrt(m * 9 / (4 * math.pi))
        return f4d.grid(n, 3.0, altitude_m=0), f4d.sphere(m, r, altitude_m=r + 10)
    raise ValueError(kind)


def check_rect(a, b, r, cost):
    n, m = len(a), len(b)
    opt, _ = lsa_rect(a, b, cost)
    perm = np.asarray(r.slot_of_uav)
    assert perm.shape == (n,) and perm.dtype == np.int64 and not r.slot_of_uav.flags.writeable
    used = perm[perm >= 0]
    assert len(used) == min(n, m) and len(np.unique(used)) == len(used) and used.max() < m
    assert r.optimal and r.gap == 0.0
    assert r.total_cost == pytest.approx(opt, rel=1e-9)
    assert r.total_cost == pytest.approx(float(dense_cost(a, b, cost)[perm >= 0, used].sum()), rel=1e-12)
    assert r.lower_bound <= opt * (1 + 1e-12) + 1e-9
    assert r.lower_bound == pytest.approx(opt, rel=1e-9)


RECT_CASES = [
    ("planar", 150, 120, 1),
    ("planar", 120, 150, 2),
    ("box3d", 300, 297, 3),
    ("box3d", 297, 300, 4),
    ("box3d", 200, 100, 5),
    ("sphere", 700, 640, 6),
    ("sphere", 400, 480, 7),
]


@pytest.mark.parametrize("solver", ["ortools", "lapmod", "flow", "dummies"])
@pytest.mark.parametrize("cost", ["squared", "distance"])
@pytest.mark.parametrize("kind,n,m,seed", RECT_CASES)
def test_rectangular_matches_scipy_optimum(kind, n, m, seed, cost, solver, monkeypatch):
    """Spares (m < n) and empty slots (m > n): the certified total is scipy's rectangular optimum. ``lapmod``:
    OR-tools absent (scipy's exact sparse solver on the candidates); ``flow`` / ``dummies``: OR-tools' min-cost
    flow / its assignment solver with explicit dummy columns, whatever the size (``ortools``: the default
    choice)."""
    monkeypatch.setattr(fa, "_BASE", 40)
    use_solver(monkeypatch, "lapmod" if solver == "lapmod" else "ortools")
    if solver in ("flow", "dummies"):
        monkeypatch.setattr(fa, "_RECT_SOLVER", solver)
    a, b = rect_instance(kind, n, m, seed)
    r = assign_fast(a, b, cost, dense_max=0)
    assert r.method == "column-generation"
    check_rect(a, b, r, cost)


@pytest.mark.parametrize("repair,numpy", [(True, False), (True, True), (False, True)])
def test_rectangular_coarse_integers_are_repaired_or_solved_exactly(repair, numpy, monkeypatch):
    """OR-tools on 8 integer levels is often suboptimal in float: the sweep (compiled, or ``numpy``) cancels its
    negative cycles (through the dummy too) or, without that repair, refuses it and scipy solves exactly; the
    optimum either way."""
    pytest.importorskip("ortools")
    monkeypatch.setattr(fa, "_BASE", 40)
    monkeypatch.setattr(fa, "_ortools_levels", lambda n: 8.0)
    calls = {"scipy": 0, "repair": 0}
    real = fa._scipy_rect_solve

    def counted(*a):
        calls["scipy"] += 1
        return real(*a)

    monkeypatch.setattr(fa, "_scipy_rect_solve", counted)
    count_repairs(monkeypatch, calls, repair, numpy)
    for n, m in ((300, 280), (280, 300)):
        a, b = rect_instance("box3d", n, m, 9)
        check_rect(a, b, assign_fast(a, b, "squared", dense_max=0), "squared")
    assert (calls["repair"] > 0) if repair else (calls["scipy"] > 0 and calls["repair"] == 0)


@pytest.mark.parametrize("cost", ["squared", "distance"])
def test_rectangular_duals_certify_over_all_pairs(cost, monkeypatch):
    """The returned duals are a certificate: u_i = min(min_j c_ij + p_j, pD) over the full matrix, attained at
    every row's own column (or the dummy), and the bound from them is the optimum."""
    monkeypatch.setattr(fa, "_BASE", 40)
    a, b = rect_instance("box3d", 250, 230, 8)
    r = assign_fast(a, b, cost, dense_max=0)
    c = dense_cost(a, b, cost)
    u = np.minimum((c + r.prices[None, :]).min(axis=1), r.dummy_price)
    assert np.allclose(u, r.row_duals, rtol=0, atol=1e-9 * c.max())
    j = np.maximum(r.slot_of_uav, 0)
    own = np.where(r.slot_of_uav >= 0, c[np.arange(len(a)), j] + r.prices[j], r.dummy_price)
    assert np.allclose(own, u, rtol=0, atol=1e-9 * c.max())
    lb = u.sum() - r.prices.sum() - (len(a) - len(b)) * r.dummy_price
    assert lb == pytest.approx(lsa_rect(a, b, cost)[0], rel=1e-9)


def test_rectangular_constant_axes_respect_the_unmatched_side(monkeypatch):
    """Ground starts (every UAV at z = 0), airborne partial formations: a slot's altitude is a constant per slot.
    With more slots than UAVs (some stay empty) it decides WHICH slots are filled, so it cannot simply be dropped
    (dropping it would fill high slots as readily as low ones); with fewer slots it can. And a formation at one
    altitude flown from UAVs at several altitudes: a constant per UAV, which decides which UAVs are spares."""
    monkeypatch.setattr(fa, "_BASE", 40)
    rng = np.random.default_rng(3)
    ground = np.column_stack([rng.uniform(0, 40, (300, 2)), np.zeros(300)])
    slots = np.column_stack([rng.uniform(0, 40, (360, 2)), rng.choice([10.0, 30.0, 60.0], 360)])
    for n_slots in (360, 260):  # empty slots (the altitude matters), spares (it does not)
        b = slots[:n_slots]
        r = assign_fast(ground, b, "squared", dense_max=0)
        check_rect(ground, b, r, "squared")
    # the naive drop of z is wrong on this instance: it is not the optimum
    _, perm_naive = lsa_rect(ground[:, :2], slots[:, :2], "squared")
    naive_total = float(dense_cost(ground, slots, "squared")[np.arange(300), perm_naive].sum())
    assert naive_total > lsa_rect(ground, slots, "squared")[0] * (1 + 1e-6)
    # UAVs at three altitudes to a formation at 40 m with fewer slots: the UAV altitude picks the spares
    air = np.column_stack([rng.uniform(0, 40, (300, 2)), rng.choice([0.0, 20.0, 35.0], 300)])
    level = np.column_stack([rng.uniform(0, 40, (240, 2)), np.full(240, 40.0)])
    check_rect(air, level, assign_fast(air, level, "squared", dense_max=0), "squared")
    check_rect(
        air,
        np.vstack([level, level[:80] + [0.5, 0.5, 0]]),
        assign_fast(air, np.vstack([level, level[:80] + [0.5, 0.5, 0]]), "squared", dense_max=0),
        "squared",
    )
    _, perm_naive = lsa_rect(air[:, :2], level[:, :2], "squared")
    on = perm_naive >= 0
    naive_total = float(dense_cost(air, level, "squared")[on, perm_naive[on]].sum())
    assert naive_total > lsa_rect(air, level, "squared")[0] * (1 + 1e-6)


def wall_and_ground_to_cube(m, spares, seed):
    """m UAVs in an upright wall (every one at y = 0) and ``spares`` more on the ground around the origin, and a
    cube surface of m slots (3 m grid) above it: the planner's stage after a text formation with spares home."""
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(math.ceil(m / 6)))
    t = (np.arange(side) + 0.5) * 3.0 - side * 1.5
    u, v = (x.ravel() for x in np.meshgrid(t, t))
    h = np.full_like(u, side * 1.5)
    faces = ((u, v, h), (u, v, -h), (u, h, v), (u, -h, v), (h, u, v), (-h, u, v))
    cube = np.vstack([np.column_stack(f) for f in faces])[:m] + [0.0, 0.0, side * 1.5 + 10]
    cols = math.ceil(math.sqrt(4 * m))
    wall = np.column_stack([(np.arange(m) % cols) * 4.0 - cols * 2.0, np.zeros(m), (np.arange(m) // cols) * 4.0 + 30])
    ground = np.column_stack([rng.uniform(-40, 40, (spares, 2)), np.zeros(spares)])
    return np.vstack([wall, ground]), cube


def test_plane_twins_detect_a_plane_of_most_rows():
    """The axis most rows share a coordinate on, when half or more do (not all) and the columns projected off it
    merge; None otherwise."""
    a, b = wall_and_ground_to_cube(600, 30, 0)
    pt = fa._plane_twins(a, b, "squared")
    assert pt is not None and pt.axis == 1 and pt.level == 0.0 and list(pt.keep) == [0, 2]
    assert len(pt.twins.group) == len(b) and 2 * len(pt.twins.points) <= len(b)
    assert fa._plane_twins(a, b, "distance") is None  # the distance cost does not split by axis
    assert fa._plane_twins(a[:600], b, "squared") is None  # every row on it: _reduction drops the axis exactly
    off = a.copy()
    off[:330, 1] = np.arange(330) + 1.0  # fewer than half on the plane (300 of 630)
    assert fa._plane_twins(off, b, "squared") is None
    rng = np.random.default_rng(1)
    assert fa._plane_twins(a, rng.uniform(0, 50, (600, 3)), "squared") is None  # projected columns all distinct
    flat = b.copy()
    flat[:, 1] = 5.0  # the columns do not vary on the rows' plane axis (and nothing else is shared by half)
    assert fa._plane_twins(a, flat, "squared") is None
    line = np.concatenate([np.zeros(400), np.arange(200.0)])[:, None]  # one axis: no projection left
    assert fa._plane_twins(line, np.arange(500.0)[:, None], "squared") is None
    rows_twins, cols_twins = fa._candidate_twins(a, b, "squared")
    assert rows_twins is None and isinstance(cols_twins, fa._PlaneTwins) and cols_twins.axis == 1  # no exact twins


def test_plane_twin_candidates_hold_every_row_minimum():
    """With plane twins every row's candidates include a column attaining its minimum over ALL columns (the
    on-plane rows' cheapest member of a group, the others' own k best), checked against the dense matrix."""
    a, b = wall_and_ground_to_cube(600, 30, 2)
    rng = np.random.default_rng(2)
    p = rng.uniform(0, 30, len(b))
    pt = fa._plane_twins(a, b, "squared")
    r, c = fa._best_columns(a, b, p, 16, "squared", pt)
    full = dense_cost(a, b, "squared") + p
    best = full.min(axis=1)
    got = np.full(len(a), np.inf)
    np.minimum.at(got, r, full[r, c])
    np.testing.assert_allclose(got, best, rtol=0, atol=1e-9 * best.max())
    assert np.bincount(r, minlength=len(a)).min() >= 8


@pytest.mark.parametrize("m,spares", [(1200, 40), (1500, 150)])
def test_rectangular_far_spares_off_a_plane_certified(m, spares):
    """A wall of UAVs at y = 0 plus spares on the ground (off its plane) flown to a cube with fewer slots than
    UAVs (16000:283:14 stage 2 in small): certified optimal, scipy's dense total; the same wall with as many
    slots as UAVs (the square path takes the plane twins too)."""
    a, b = wall_and_ground_to_cube(m, spares, 0)
    r = assign_fast(a, b, "squared", dense_max=0)
    check_rect(a, b, r, "squared")
    assert r.iterations <= 3  # 1 and 2 rounds; 5 and 5 with the nearest-neighbour candidates alone
    square = a[: m - spares // 2], b[: m - spares // 2]
    sq = assign_fast(*square, "squared", dense_max=0)
    assert sq.optimal and sq.total_cost == pytest.approx(lsa_optimum(*square, "squared"), rel=1e-9)


def test_rectangular_small_and_uncertified_go_dense(monkeypatch):
    a, b = rect_instance("box3d", 120, 100, 1)
    r = assign_fast(a, b, "squared")  # below dense_max
    assert r.method == "dense"
    check_rect(a, b, r, "squared")
    monkeypatch.setattr(fa, "_BASE", 1000)
    r = assign_fast(a, b, "squared", dense_max=0, k=1, max_iterations=1)  # one round, one candidate per row
    check_rect(a, b, r, "squared")
    assert r.method == "column-generation+dense" and r.iterations == 1  # not certified: the exact dense solve
    monkeypatch.setattr(fa, "_DENSE_MAX_PAIRS", 100)  # ... unless it does not fit: the honest gap
    r = assign_fast(a, b, "squared", dense_max=0, k=1, max_iterations=1)
    opt, _ = lsa_rect(a, b, "squared")
    assert not r.optimal and not r.swap_stable and r.gap > 0
    assert r.lower_bound <= opt * (1 + 1e-12) and r.total_cost >= opt * (1 - 1e-12)
    assert r.gap >= (r.total_cost - opt) / r.total_cost - 1e-12


def test_assign_routes_rectangular_fleets_to_the_sparse_solver(monkeypatch):
    """dense.assign above DENSE_MAX_N: the sparse path, same total, spares and empty slots as scipy's; and the
    old refusal above RECTANGULAR_MAX_PAIRS applies only without the sparse solver."""
    import formation4d.assignment.dense as dense

    monkeypatch.setattr(fa, "_BASE", 40)
    monkeypatch.setattr(dense, "DENSE_MAX_N", 100)
    for n, m in ((260, 240), (240, 260)):
        a, b = rect_instance("sphere", n, m, 0)
        got = dense.assign(a, b, "squared")
        assert got.certificate is not None and got.certificate.method == "column-generation"
        opt, _ = lsa_rect(a, b, "squared")
        assert got.optimal and got.gap == 0.0 and got.n_slots == m
        assert got.total_squared_m2 == pytest.approx(opt, rel=1e-9)
        assert len(got.spares) == max(0, n - m) and len(got.empty_slots) == max(0, m - n)
    monkeypatch.setattr(dense, "RECTANGULAR_MAX_PAIRS", 1000)
    a, b = rect_instance("box3d", 150, 140, 0)
    assert dense.assign(a, b, "squared").optimal  # sparse: no refusal
    monkeypatch.setattr(dense, "_have_ortools", lambda: False)
    with pytest.raises(InputError, match=r"without lapx and OR-tools"):
        dense.assign(a, b, "squared")


def test_coarse_subsample_is_centred_on_the_full_cloud():
    """The coarse level's clouds are moved back onto the full clouds' centroids (a Morton half-subsample of a
    grid shifted by half a spacing tilted the prices and sent a 125 x 128 grid -> sphere assignment at 16,000
    UAVs past 300 s)."""
    g = f4d_grid(16000, 3.0, 125)
    sub = g[fa._half(g)]
    assert np.allclose(fa._centred(sub, g).mean(axis=0), g.mean(axis=0), atol=1e-9)


def test_half_subsample_keeps_every_column_of_a_grid():
    """The coarse level's half is ceil(n / 2) points, a checkerboard of a regular grid: every column and row
    of a 129-column ground grid keeps points (every other point of the whole Morton curve over the bounding box
    dropped 10 of its 129 columns, 16000:401:5)."""
    g = f4d_grid(16000, 1.712, 129)
    idx = fa._half(g)
    assert len(idx) == 8000 and len(np.unique(idx)) == 8000
    for axis in (0, 1):
        assert len(np.unique(g[idx, axis].round(6))) == len(np.unique(g[:, axis].round(6)))
    q = np.rint((g - g.min(axis=0)) / 1.712).astype(int)
    assert np.mean(q[idx, :2].sum(axis=1) % 2 == 0) > 0.95  # the checkerboard (the cells' odd points aside)
    rng = np.random.default_rng(5)
    for n in (601, 1000, 1777):
        cloud = rng.uniform(0, 100, (n, 3))
        assert len(np.unique(fa._half(cloud))) == (n + 1) // 2


def test_distance_ground_grid_to_a_wide_upright_text_is_certified_optimal():
    """The shape of 16000:401:5 stage 1, small: a tight ground grid (every row at z = 0) flown to an upright
    planar wall (every column at y = 0) six times wider, distance cost."""
    rng = np.random.default_rng(3)
    a = f4d_grid(1500, 1.7, 39)
    cells = np.array([(x, z) for x in range(150) for z in range(30)], float)
    pts = cells[rng.choice(len(cells), 1500, replace=False)] * 3.8
    b = np.column_stack([pts[:, 0] - pts[:, 0].mean(), np.zeros(1500), pts[:, 1] + 20.0])
    r = assign_fast(a, b, "distance")
    assert r.optimal and r.method == "column-generation"
    assert sorted(r.slot_of_uav) == list(range(1500))
    assert r.total_cost == pytest.approx(lsa_optimum(a, b, "distance"), rel=1e-11)
    assert r.total_cost == pytest.approx(fa.assignment_cost(a, b, r.slot_of_uav, "distance"), rel=1e-12)


def _count_rounds(monkeypatch) -> list:
    """The rounds of every column generation (each level of the recursion) that follows, appended to a list."""
    rounds = []
    real = fa._column_generation

    def counted(*a):
        st = real(*a)
        rounds.append(st.iterations)
        return st

    monkeypatch.setattr(fa, "_column_generation", counted)
    return rounds


@pytest.mark.parametrize("cols", [25, 40])
def test_grid_to_floating_sphere_is_exact_with_few_rounds(cols, monkeypatch):
    """The issue-19 family at small N (a non-square ground grid to a smaller sphere 20 m higher): exact against
    scipy, certified within 3 rounds at every level of the recursion."""
    import math

    import formation4d as f4d

    monkeypatch.setattr(fa, "_BASE", 60)
    rounds = _count_rounds(monkeypatch)
    n = 1000
    a = f4d.grid(n, 3.0, columns=cols)
    r = 0.95 * math.sqrt(n * 9 / (4 * math.pi))
    b = f4d.sphere(n, r, altitude_m=r + 30.0)
    res = assign_fast(a, b, "squared", dense_max=0)
    assert res.optimal and res.method == "column-generation"
    assert res.total_cost == pytest.approx(lsa_optimum(a, b, "squared"), rel=1e-9)
    assert max(rounds) <= 3


def f4d_grid(n, spacing, cols):
    import formation4d as f4d

    return f4d.grid(n, spacing, columns=cols)


def test_candidate_keys_are_deduplicated_like_numpy():
    rng = np.random.default_rng(3)
    for keys in (rng.integers(0, 50, 400), rng.integers(0, 10**12, 5000), np.array([7]), np.array([], np.int64)):
        got = fa._unique(keys.astype(np.int64))
        assert np.array_equal(got, np.unique(keys))


@pytest.mark.parametrize("square", [True, False])
def test_column_generation_rounds_report_progress(square, monkeypatch):
    """Every top-level round is one ``assignment`` event (done = the round, total = the budget); the last says the
    result is certified; the coarse levels' rounds are not reported."""
    from formation4d.progress import reporting

    monkeypatch.setattr(fa, "_BASE", 60)
    a, b = instance("box3d", 300, 5)
    if not square:
        b = b[:280]
    events = []
    with reporting(events.append):
        r = assign_fast(a, b, "squared", dense_max=20)
    assert r.optimal and r.method == "column-generation"
    assert [e.done for e in events] == list(range(1, r.iterations + 1))
    assert {(e.step, e.total) for e in events} == {("assignment", 30)}
    assert events[-1].message == f"column generation round {r.iterations}: certified optimal"
    assert all("UAVs off their dual minimum, gap <= " in e.message for e in events[:-1])
    assert r.total_cost == pytest.approx(lsa_optimum(a, b, "squared"), rel=1e-12)


SWEEPS = ["compiled", "numpy"] if have_numba() else ["numpy"]
"""The dual sweep's implementations: the compiled label-correcting search (numba) and the numpy sweep."""


def use_sweep(monkeypatch, sweep):
    if sweep == "numpy":
        monkeypatch.setattr(fa, "have_numba", lambda: False)


def _all_pairs(n, m):
    rows = np.repeat(np.arange(n), m)
    return rows, np.tile(np.arange(m), n)


@pytest.mark.parametrize("sweep", SWEEPS)
@pytest.mark.parametrize("seed", range(4))
def test_dual_sweep_cancels_negative_cycles_to_the_optimum(seed, sweep, monkeypatch):
    """From a random (far from optimal) permutation on the full edge set, the sweep finds negative cycles and
    cancels them: it returns scipy's optimum and prices for which that optimum is complementary-slack on every
    edge (checked on the dense matrix), instead of refusing after n + m + 2 sweeps."""
    use_sweep(monkeypatch, sweep)
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(0, 30, (40, 3)), rng.uniform(0, 30, (40, 3))
    c = dense_cost(a, b, "squared")
    rows, cols = _all_pairs(40, 40)
    sig0 = rng.permutation(40)
    res = fa._duals(40, rows, cols, c.ravel(), sig0, np.zeros(40), float(c.max()))
    assert res is not None
    sig, p = res
    assert c[np.arange(40), sig].sum() == pytest.approx(lsa_optimum(a, b, "squared"), rel=1e-12)
    assert c[np.arange(40), sig0].sum() > c[np.arange(40), sig].sum() * (1 + 1e-3)  # it had to improve
    slack = c + p[None, :] - (c[np.arange(40), sig] + p[sig])[:, None]
    assert slack.min() >= -1e-12 * c.max()


@pytest.mark.parametrize("sweep", SWEEPS)
@pytest.mark.parametrize("seed", range(4))
def test_dual_sweep_cancels_cycles_through_the_dummy(seed, sweep, monkeypatch):
    """The same with spares (more rows than columns, one dummy column): cycles through the dummy swap which rows
    are unmatched; the result is scipy's rectangular optimum with a certificate on every edge."""
    use_sweep(monkeypatch, sweep)
    rng = np.random.default_rng(seed)
    n, m = 40, 31
    a, b = rng.uniform(0, 30, (n, 3)), rng.uniform(0, 30, (m, 3))
    c = dense_cost(a, b, "squared")
    rows, cols = _all_pairs(n, m)
    sig0 = np.full(n, -1)
    sig0[rng.permutation(n)[:m]] = np.arange(m)
    g = fa._Edges(n, m, rows, cols, c.ravel(), np.zeros(n))
    res = fa._rect_duals(g, sig0, np.zeros(m), 0.0, float(c.max()))
    assert res is not None
    sig, p, pD = res
    on = sig >= 0
    assert sorted(sig[on].tolist()) == list(range(m))
    total = c[np.flatnonzero(on), sig[on]].sum()
    assert total == pytest.approx(lsa_rect(a, b, "squared")[0], rel=1e-12)
    own = np.where(on, c[np.arange(n), np.maximum(sig, 0)] + p[np.maximum(sig, 0)], pD)
    u = np.minimum((c + p[None, :]).min(axis=1), pD)
    assert np.all(own - u <= 1e-12 * c.max())


def _cube_surface(n, spacing, factor):
    """n slots on a cube's surface (benchmarks/family.py's cube): its side faces stack slots vertically."""
    per = math.ceil(n / 6)
    m = math.ceil(math.sqrt(per))
    side = factor * m * spacing
    t = (np.arange(m) + 0.5) / m * side - side / 2
    a, b = [x.ravel() for x in np.meshgrid(t, t)]
    h = np.full_like(a, side / 2)
    faces = [np.column_stack(c) for c in ((a, b, h), (a, b, -h), (a, h, b), (a, -h, b), (h, a, b), (-h, a, b))]
    return np.vstack(faces)[:n] + [0.0, 0.0, 60.0]


@pytest.mark.parametrize("backwards", [False, True])
def test_stacked_slots_are_one_column_and_certify_in_one_round(backwards, monkeypatch):
    """Ground grid -> cube surface, squared cost: with the vertical axis dropped the side faces' slots are
    identical columns (up to 14 per point here). Kept apart they took 4 rounds at 800 UAVs (22 at 16,000); merged
    into one column of that capacity every level certifies in one round, exact against scipy, and identical slots
    get one price. Flown backwards (cube -> grid) the identical points are the rows."""
    monkeypatch.setattr(fa, "_BASE", 40)
    rounds = _count_rounds(monkeypatch)
    n = 800
    a, b = f4d.grid(n, 1.8, altitude_m=0.0), _cube_surface(n, 2.2, 0.8)
    if backwards:
        a, b = b, a
    assert fa._twins(fa._reduce_axes(a, b, "squared")[1 - int(backwards)]) is not None  # identical after the drop
    res = assign_fast(a, b, "squared", dense_max=0)
    assert res.optimal and res.method == "column-generation"
    assert res.total_cost == pytest.approx(lsa_optimum(a, b, "squared"), rel=1e-12)
    assert max(rounds) == 1 and len(rounds) >= 5  # every level of the recursion
    # the duals in the reduced problem (the dropped height's constant z^2 taken off again) price copies alike
    side, duals = (a, res.row_duals - a[:, 2] ** 2) if backwards else (b, res.prices + b[:, 2] ** 2)
    _, group = np.unique(side[:, :2], axis=0, return_inverse=True)
    for g in np.unique(group):
        assert np.ptp(duals[group == g]) <= 1e-9 * np.abs(duals).max()


@pytest.mark.parametrize("backwards", [False, True])
def test_few_identical_points_stay_apart_and_exact(backwards, monkeypatch):
    """Identical points a third of the time (mean group 1.33, like the relay grid's move midpoints) are not
    merged (:func:`_merging_pays`): the member column generation answers, exact against scipy; large groups
    (the cube's side faces above) are."""
    monkeypatch.setattr(fa, "_BASE", 40)
    grouped = []
    real = fa._grouped
    monkeypatch.setattr(fa, "_grouped", lambda *a, **k: grouped.append(len(a[1].points)) or real(*a, **k))
    rng = np.random.default_rng(3)
    n = 600
    pts = np.column_stack([rng.uniform(0, 60, (450, 2)), np.zeros(450)])
    mids = pts[np.concatenate([np.arange(450), rng.integers(0, 450, n - 450)])]
    side = int(np.ceil(np.sqrt(n)))
    k = np.arange(n)
    grid = np.column_stack([(k % side) * 2.5, (k // side) * 2.5, np.zeros(n)])
    a, b = (grid, mids) if backwards else (mids, grid)
    assert not fa._merging_pays(fa._twins(mids)) and fa._merging_pays(fa._twins(np.repeat(pts[:300], 2, axis=0)))
    res = assign_fast(a, b, "squared", dense_max=0)
    assert grouped == [] and res.optimal
    assert res.total_cost == pytest.approx(lsa_optimum(a, b, "squared"), rel=1e-12)


@pytest.mark.parametrize("solver", ["ortools", "coarse", "coarse-lapmod", "lapmod"])
def test_stacked_slots_exact_with_every_solver(solver, monkeypatch):
    """The merged (transport) problem stays exact when OR-tools' integer answer is off in float (8 levels): the
    capacitated sweep repairs it, or (repair disabled) scipy solves the copies exactly; without OR-tools the
    copies stay apart (the assignment solvers)."""
    monkeypatch.setattr(fa, "_BASE", 40)
    use_solver(monkeypatch, solver)
    a, b = f4d.grid(300, 1.8, altitude_m=0.0), _cube_surface(300, 2.2, 0.8)
    for s, g in ((a, b), (b, a)):
        res = assign_fast(s, g, "squared", dense_max=0)
        assert res.optimal
        assert sorted(res.slot_of_uav.tolist()) == list(range(300))
        assert res.total_cost == pytest.approx(lsa_optimum(s, g, "squared"), rel=1e-12)


@pytest.mark.parametrize("sweep", SWEEPS)
@pytest.mark.parametrize("seed", range(4))
def test_dual_sweep_with_capacities_reaches_the_transport_optimum(seed, sweep, monkeypatch):
    """Columns holding several rows (a transport problem): from a random feasible assignment the capacitated
    sweep cancels cycles to scipy's optimum of the problem with every copy spelled out, with one price per column
    that certifies every edge."""
    use_sweep(monkeypatch, sweep)
    rng = np.random.default_rng(seed)
    cap = np.array([1, 2, 3, 5, 7, 4, 8, 10])
    n, m = int(cap.sum()), len(cap)
    a, b = rng.uniform(0, 30, (n, 2)), rng.uniform(0, 30, (m, 2))
    c = dense_cost(a, b, "squared")
    rows, cols = _all_pairs(n, m)
    sig0 = rng.permutation(np.repeat(np.arange(m), cap))
    g = fa._Edges(n, m, rows, cols, c.ravel(), np.full(n, np.inf), True)
    res = fa._rect_duals(g, sig0, np.zeros(m), np.inf, float(c.max()))
    assert res is not None
    sig, p, _ = res
    assert np.array_equal(np.bincount(sig, minlength=m), cap)
    copies = np.repeat(np.arange(m), cap)
    assert c[np.arange(n), sig].sum() == pytest.approx(lsa_optimum(a, b[copies], "squared"), rel=1e-12)
    slack = c + p[None, :] - (c[np.arange(n), sig] + p[sig])[:, None]
    assert slack.min() >= -1e-12 * c.max()


@pytest.mark.parametrize("solver", ["ortools", "coarse", "coarse-lapmod"])
def test_stacked_slots_with_spares_are_exact(solver, monkeypatch):
    """Spares (fewer cube slots than UAVs): the merged columns sit beside the dummy column of the rectangular
    problem; exact against scipy's rectangular optimum, the spares' certificate included."""
    monkeypatch.setattr(fa, "_BASE", 40)
    use_solver(monkeypatch, solver)
    a, b = f4d.grid(320, 1.8, altitude_m=0.0), _cube_surface(290, 2.2, 0.8)
    res = assign_fast(a, b, "squared", dense_max=0)
    assert res.optimal and res.method == "column-generation"
    on = res.slot_of_uav >= 0
    assert sorted(res.slot_of_uav[on].tolist()) == list(range(290))
    assert res.total_cost == pytest.approx(lsa_rect(a, b, "squared")[0], rel=1e-12)


def test_ortools_levels_follow_the_sweep(monkeypatch):
    """OR-tools gets 1e6 integer levels when the compiled sweep repairs its near-tie misses, 1e12 for the numpy
    sweep, and never more than its int64 range allows."""
    monkeypatch.setattr(fa, "have_numba", lambda: True)
    assert fa._ortools_levels(1000) == fa._LEVELS_COMPILED == 1e6
    monkeypatch.setattr(fa, "have_numba", lambda: False)
    assert fa._ortools_levels(100) == 1e12
    assert fa._ortools_levels(10**7) == pytest.approx(2.0**62 / (16.0 * (10**7 + 1) ** 2))


def _col_graph(n, m, rows, cols, c_flat, sig):
    """The compiled sweep's graph and state for a square problem on the edges (rows sorted), as
    ``_rect_duals_compiled`` builds them."""
    csig = np.full(n, np.inf)
    on = cols == sig[rows]
    csig[rows[on]] = c_flat[on]
    by_col = np.argsort(cols, kind="stable")
    ptr = np.append(np.searchsorted(cols[by_col], np.arange(m + 1)), len(by_col))
    graph = (
        ptr,
        rows[by_col].astype(np.int64),
        c_flat[by_col].astype(float),
        np.searchsorted(rows, np.arange(n + 1)),
        cols.astype(np.int64),
        np.zeros(n, dtype=bool),
    )
    return graph, (np.array(sig, dtype=np.int64), csig, np.zeros(m + 1))


def _random_sweep(rng, n, dim):
    """n random rows and columns in a 40 m box of ``dim`` dimensions: (a, b, squared costs, every edge's rows and
    columns, the sweep's tolerance)."""
    a, b = rng.uniform(0, 40, (n, dim)), rng.uniform(0, 40, (n, dim))
    c = dense_cost(a, b, "squared")
    rows, cols = _all_pairs(n, n)
    return a, b, c, rows, cols, fa._SWEEP_TOL * float(c.max())


@pytest.mark.parametrize("seed", range(3))
def test_heap_phase_proves_an_optimum_with_the_largest_prices(seed):
    """From scipy's optimum and zero prices the compiled sweep's heap phase converges on its own (no cycle to
    cancel) to the numpy sweep's prices: the largest complementary-slack prices below the start are unique, so
    the order the nodes are taken in changes nothing but the time."""
    if not have_numba():
        pytest.skip("numba not installed")
    from formation4d.assignment import _sweep_kernels as sk

    rng = np.random.default_rng(seed)
    n = 120
    a, b, c, rows, cols, tol = _random_sweep(rng, n, 2)
    _, opt = linear_sum_assignment(c)
    graph, state = _col_graph(n, n, rows, cols, c.ravel(), opt)
    work = np.array([0, 10**12], dtype=np.int64)
    status, cancels, queued = sk._heap_phase(graph, state, tol, work)
    assert (status, cancels) == (0, 0) and not queued.any()
    assert np.array_equal(state[0], opt)
    g = fa._Edges(n, n, rows, cols, c.ravel(), np.full(n, np.inf))
    sig_np, p_np, _ = fa._rect_duals_numpy(g, opt, np.zeros(n), np.inf, float(c.max()))
    assert np.array_equal(sig_np, opt)
    np.testing.assert_allclose(state[2][:n], p_np, rtol=0, atol=1e-9 * float(c.max()))
    slack = c + state[2][None, :n] - (c[np.arange(n), opt] + state[2][opt])[:, None]
    assert slack.min() >= -1e-12 * c.max()


@pytest.mark.parametrize("seed", range(3))
def test_dual_sweep_hands_over_to_fifo_after_many_cycles(seed):
    """From a random permutation (hundreds of negative cycles) the heap phase stops after its batches of cycles
    and hands every node to the FIFO search, which ends at scipy's optimum with prices certifying every edge."""
    if not have_numba():
        pytest.skip("numba not installed")
    from formation4d.assignment import _sweep_kernels as sk

    rng = np.random.default_rng(seed)
    n = 150
    a, b, c, rows, cols, tol = _random_sweep(rng, n, 3)
    sig0 = rng.permutation(n)
    graph, state = _col_graph(n, n, rows, cols, c.ravel(), sig0)
    status, cancels, queued = sk._heap_phase(graph, state, tol, np.array([0, 10**12], dtype=np.int64))
    assert status == 3 and cancels > sk._HEAP_BATCHES and queued.all()
    graph, state = _col_graph(n, n, rows, cols, c.ravel(), sig0)
    status, cancels = sk.dual_sweep(graph, state, tol, 10**12)
    assert status == 0 and cancels > sk._HEAP_BATCHES
    sig, p = state[0], state[2][:n]
    assert c[np.arange(n), sig].sum() == pytest.approx(lsa_optimum(a, b, "squared"), rel=1e-12)
    slack = c + p[None, :] - (c[np.arange(n), sig] + p[sig])[:, None]
    assert slack.min() >= -1e-12 * c.max()


def _knn_edges(rng, n, m, k):
    """Random rows (n) and columns (m) in a 40 m square and a sparse candidate set: every row's k nearest columns
    plus a random matching of every column to a distinct row (so a complete assignment exists), keys sorted by
    row. Returns (squared costs (n, m), rows, cols)."""
    a, b = rng.uniform(0, 40, (n, 2)), rng.uniform(0, 40, (m, 2))
    c = dense_cost(a, b, "squared")
    near = np.argsort(c, axis=1)[:, :k]
    key = np.concatenate([np.repeat(np.arange(n), k) * m + near.ravel(), rng.permutation(n)[:m] * m + np.arange(m)])
    key = np.unique(key)
    return c, key // m, key % m


def _sparse_optimum(c, rows, cols, n, m):
    """scipy's exact optimum on the candidate edges (the unmatched rows at cost 0): its total."""
    sig = fa._scipy_rect_solve(n, m, rows, cols, c[rows, cols]) if n > m else None
    if sig is None:
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import min_weight_full_bipartite_matching

        r, s = min_weight_full_bipartite_matching(csr_matrix((c[rows, cols] + 1.0, (rows, cols)), shape=(n, m)))
        sig = np.empty(n, dtype=np.int64)
        sig[r] = s
    on = sig >= 0
    return float(c[np.flatnonzero(on), sig[on]].sum())


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("spares", [0, 7])
def test_augment_completes_to_the_restricted_optimum(seed, spares):
    """From nothing (every row free, zero prices) the successive shortest paths end at scipy's optimum on the
    candidate edges -- with spares, the unmatched rows on the dummy node -- with every row's own edge its least
    under the prices it returns (complementary slackness on every candidate edge)."""
    if not have_numba():
        pytest.skip("numba not installed")
    from formation4d.assignment import _sweep_kernels as sk

    rng = np.random.default_rng(seed)
    n, m = 120, 120 - spares
    c, rows, cols = _knn_edges(rng, n, m, 6)
    dD = np.zeros(n) if spares else np.full(n, np.inf)
    row_ptr = np.searchsorted(rows, np.arange(n + 1))
    edges = (row_ptr, cols.astype(np.int64), c[rows, cols], np.isfinite(dD), dD)
    cap = np.append(np.ones(m, np.int64), spares)
    own = np.full(n, -1, dtype=np.int64)
    p = np.append(np.zeros(m), 0.0 if spares else np.inf)
    status, _ = sk.augment(edges, cap, own, p, 10**12)
    assert status == 0
    assert np.array_equal(np.bincount(own, minlength=m + 1), cap)  # every column once, the dummy its spares
    on = own < m
    assert c[np.flatnonzero(on), own[on]].sum() == pytest.approx(_sparse_optimum(c, rows, cols, n, m), rel=1e-12)
    val = c[rows, cols] + p[cols]
    least = np.minimum(np.minimum.reduceat(val, row_ptr[:-1]), dD + p[m])
    mine = np.where(on, c[np.arange(n), np.minimum(own, m - 1)] + p[np.minimum(own, m - 1)], dD + p[m])
    assert np.all(mine - least <= 1e-12 * c.max())


@pytest.mark.parametrize("seed", range(4))
def test_augment_forest_finishes_at_the_restricted_optimum(seed):
    """The one-by-one searches stopped with a quarter of the rows free (status 3), then the searches from all free
    rows at once (``augment_forest``) end at scipy's optimum on the candidate edges, every row's own edge its least
    under the prices returned; and from nothing throughout too."""
    if not have_numba():
        pytest.skip("numba not installed")
    from formation4d.assignment import _sweep_kernels as sk

    rng = np.random.default_rng(seed)
    n = 400
    c, rows, cols = _knn_edges(rng, n, n, 6)
    row_ptr = np.searchsorted(rows, np.arange(n + 1))
    dD = np.full(n, np.inf)
    edges = (row_ptr, cols.astype(np.int64), c[rows, cols], np.zeros(n, bool), dD)
    best = _sparse_optimum(c, rows, cols, n, n)
    for stop in (n // 4, n):
        own = np.full(n, -1, dtype=np.int64)
        p = np.append(np.zeros(n), np.inf)
        status, _ = sk.augment(edges, np.append(np.ones(n, np.int64), 0), own, p, 10**12, stop)
        assert status == 3 and np.count_nonzero(own < 0) == stop
        status, _ = sk.augment_forest(edges, own, p, 10**12)
        assert status == 0
        assert np.array_equal(np.sort(own), np.arange(n))
        assert c[np.arange(n), own].sum() == pytest.approx(best, rel=1e-12)
        val = c[rows, cols] + p[cols]
        least = np.minimum.reduceat(val, row_ptr[:-1])
        assert np.all(c[np.arange(n), own] + p[own] - least <= 1e-12 * c.max())


@pytest.mark.parametrize("seed", range(2))
def test_distance_cost_first_rounds_by_the_forest_are_the_dense_optimum(seed):
    """A compact cloud flown to a wide planar formation with the distance cost (the landscape of the worst
    16,000-UAV shows, where the first rounds from nothing hand over to ``augment_forest`` and the certificate
    rounds to ``RowMinima``): certified, at scipy's dense optimum."""
    if not have_numba():
        pytest.skip("numba not installed")
    rng = np.random.default_rng(seed)
    n = 3000
    a = rng.normal(0, 8, (n, 3)) + [0, 0, 20]
    b = np.column_stack([rng.uniform(-300, 300, n), np.zeros(n), rng.uniform(0, 80, n)])
    r = assign_fast(a, b, "distance")
    assert r.optimal and r.method == "column-generation"
    assert r.total_cost == pytest.approx(lsa_optimum(a, b, "distance"), rel=1e-12)


def test_augment_stops_at_its_budget():
    """Past its budget of edge relaxations the augmentation says so (the caller then solves afresh)."""
    if not have_numba():
        pytest.skip("numba not installed")
    from formation4d.assignment import _sweep_kernels as sk

    rng = np.random.default_rng(5)
    n = 200
    c, rows, cols = _knn_edges(rng, n, n, 6)
    edges = (np.searchsorted(rows, np.arange(n + 1)), cols.astype(np.int64), c[rows, cols], np.zeros(n, bool), c[0])
    own = np.full(n, -1, dtype=np.int64)
    p = np.append(rng.uniform(0, 400, n), np.inf)  # prices far off: long searches
    status, work = sk.augment(edges, np.append(np.ones(n, np.int64), 0), own, p, 50)
    assert status == 1 and work > 50


@pytest.mark.parametrize("seed", range(3))
def test_augmented_repairs_a_warm_start_with_the_sweeps_prices(seed):
    """The previous round's optimum on fewer edges, more edges added: ``_augmented`` frees the rows no longer at
    their least edge, ends at scipy's optimum on all edges, and its prices are the dual sweep's fixed point from
    the same start -- the largest complementary-slack prices below it (the numpy sweep, from the optimum, has no
    cycle to cancel and converges to them)."""
    if not have_numba():
        pytest.skip("numba not installed")
    rng = np.random.default_rng(seed)
    n = 150
    c, rows, cols = _knn_edges(rng, n, n, 3)
    scale = float(c.max())
    inf = np.full(n, np.inf)
    first = fa._augmented(fa._Edges(n, n, rows, cols, c[rows, cols], inf), np.append(np.ones(n), 0), None,
                          np.zeros(n), np.inf, np.zeros(n), scale)  # fmt: skip
    assert first is not None
    sig0, p0, _ = first
    more = rng.integers(0, n, (400, 2))
    key = np.unique(np.concatenate([rows * n + cols, more[:, 0] * n + more[:, 1]]))
    rows, cols = key // n, key % n
    g = fa._Edges(n, n, rows, cols, c[rows, cols], inf)
    u_edge = np.minimum.reduceat(c[rows, cols] + p0[cols], np.searchsorted(rows, np.arange(n)))
    res = fa._augmented(g, np.append(np.ones(n), 0), sig0, p0, np.inf, u_edge, scale)
    assert res is not None
    sig, p, _ = res
    assert c[np.arange(n), sig].sum() == pytest.approx(_sparse_optimum(c, rows, cols, n, n), rel=1e-12)
    assert c[np.arange(n), sig].sum() < c[np.arange(n), sig0].sum()  # the new edges made a better optimum
    sig_np, p_np, _ = fa._rect_duals_numpy(g, sig, p0, np.inf, scale)
    assert np.array_equal(sig_np, sig)
    np.testing.assert_allclose(p, p_np, rtol=0, atol=1e-9 * scale)
