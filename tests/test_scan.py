"""assignment.scan: the compiled exact scan pinned against the plain numpy scan (and a dense oracle)."""

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

import formation4d.assignment.scan as scan
from formation4d.assignment.sparse import assign_fast, lower_bound

numba = pytest.importorskip("numba")


def check_same(A, B, p, k, squared=False):
    """The compiled scan's k best columns are the numpy scan's up to ties: every value equal to 1e-12 of the
    scale, every returned column's dense value equal to its returned value, and (k = 1) the lowest-index argmin
    wherever the minimum is unique within 1e-12; the same for the squared cost with ``squared``."""
    ic, vc = scan.row_best_compiled(A, B, p, k, squared)
    i0, v0 = scan.row_best_numpy(A, B, p, k, squared)
    dense = cdist(A, B, "sqeuclidean" if squared else "euclidean") + p[None, :]
    tol = 1e-12 * max(1.0, np.abs(dense).max())
    assert ic.shape == vc.shape == (len(A), k)
    assert np.all(np.diff(vc, axis=1) >= 0)  # sorted
    assert np.abs(vc - np.sort(v0, axis=1)).max() <= tol
    assert np.abs(np.take_along_axis(dense, ic, axis=1) - vc).max() <= tol
    assert all(len(set(r)) == k for r in ic.tolist())  # distinct columns
    kth = np.sort(dense, axis=1)[:, k - 1]
    assert np.all(np.take_along_axis(dense, ic, axis=1) <= kth[:, None] + tol)
    if k == 1:
        unique = (np.sort(dense, axis=1)[:, 1] - kth) > tol
        assert np.array_equal(ic[unique, 0], dense[unique].argmin(axis=1))
    return ic, vc


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("k", [1, 2, 16])
def test_compiled_scan_matches_numpy_with_prices(seed, k):
    rng = np.random.default_rng(seed)
    n, m = 700, 900
    A = rng.uniform(-60, 60, (n, 3))
    B = rng.uniform(-40, 40, (m, 3)) + [0, 0, 30]
    for p in (np.zeros(m), rng.normal(0, 40, m), -np.linalg.norm(B - [0, 0, 30], axis=1)):
        check_same(A, B, p, k)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("k", [1, 16])
def test_compiled_squared_scan_matches_numpy(seed, k):
    """The squared cost's scan (screen ``|a - b|^2 < t - p``): prices with a quadratic trend and a residual (a
    transport's), random prices, near-ties everywhere (``p_j = -|a0 - b_j|^2``: every column ties for rows at
    a0), far from the origin, planar; values bit-for-bit sparse's ``_pair_cost`` + p."""
    from formation4d.assignment.sparse import _pair_cost

    rng = np.random.default_rng(seed)
    n, m = 600, 800
    A = rng.uniform(-60, 60, (n, 3))
    B = rng.uniform(-40, 40, (m, 3)) + [0, 0, 30]
    a0 = A[0]
    A[:30] = a0
    for p in (
        -0.6 * (B**2).sum(axis=1) + B @ [3.0, -1.0, 2.0] + rng.normal(0, 30, m),
        rng.normal(0, 400, m),
        -((B - a0) ** 2).sum(axis=1),
    ):
        ic, vc = check_same(A, B, p, k, squared=True)
        rows = np.repeat(np.arange(n), k)
        assert np.array_equal(vc.ravel(), _pair_cost(A, B, rows, ic.ravel(), "squared") + p[ic.ravel()])
    far = [4.5e5, 5.3e6, 120.0]
    check_same(A + far, B + far, rng.normal(0, 50, m) + 1e4, k, squared=True)
    check_same(A[:, :2], B[:, :2], rng.normal(0, 50, m), k, squared=True)


def test_compiled_scan_near_ties_everywhere():
    """Prices that make every column a near-tie for the rows at one point (p_j = -|a0 - b_j|, the slope-1 prices
    of a transport ray): the float32 screen must let every column whose float64 value could win through."""
    rng = np.random.default_rng(7)
    B = rng.uniform(-80, 80, (1500, 3))
    a0 = np.array([3.0, -2.0, 1.0])
    A = np.vstack([np.tile(a0, (40, 1)), a0 + rng.normal(0, 1e-6, (40, 3)), rng.uniform(-80, 80, (40, 3))])
    p = 100.0 - np.linalg.norm(B - a0, axis=1)
    for k in (1, 16):
        check_same(A, B, p, k)


def test_compiled_scan_exact_ties_lowest_index():
    """Integer lattice points and integer prices: many exact ties; k = 1 picks the lowest index, as argmin."""
    rng = np.random.default_rng(3)
    A = rng.integers(0, 6, (300, 3)).astype(float)
    B = rng.integers(0, 6, (400, 3)).astype(float)
    p = rng.integers(0, 3, 400).astype(float)
    ic, vc = check_same(A, B, p, 1)
    dense = cdist(A, B) + p[None, :]
    assert np.array_equal(ic[:, 0], dense.argmin(axis=1))
    check_same(A, B, p, 5)


def test_compiled_scan_far_from_origin_and_planar():
    """Coordinates 1e6 m from the origin (a projected frame) and 2D / 1D points (padded with exact zeros)."""
    rng = np.random.default_rng(11)
    A = rng.uniform(0, 50, (500, 3)) + [4.5e5, 5.3e6, 120.0]
    B = rng.uniform(0, 50, (600, 3)) + [4.5e5, 5.3e6, 140.0]
    p = rng.normal(0, 5, 600) + 1e4
    check_same(A, B, p, 1)
    check_same(A, B, p, 16)
    check_same(A[:, :2], B[:, :2], p, 3)
    check_same(A[:, :1], B[:, :1], p, 1)


def test_row_best_dispatch(monkeypatch):
    """Small calls and numba-less installs take the numpy path, large ones the compiled scan; same answers."""
    rng = np.random.default_rng(2)
    A, B, p = rng.uniform(0, 30, (200, 3)), rng.uniform(0, 30, (250, 3)), rng.normal(0, 10, 250)
    calls = []
    monkeypatch.setattr(scan, "row_best_compiled", lambda *a: calls.append("compiled") or scan.row_best_numpy(*a))
    scan.row_best(A, B, p, 4)
    assert calls == []
    monkeypatch.setattr(scan, "COMPILED_MIN_PAIRS", 0)
    scan.row_best(A, B, p, 4)
    assert calls == ["compiled"]
    monkeypatch.setattr(scan, "have_numba", lambda: False)
    scan.row_best(A, B, p, 4)
    assert calls == ["compiled"]


@pytest.mark.parametrize("cost", ["distance", "squared"])
def test_assign_fast_on_the_compiled_scan_is_the_dense_optimum(monkeypatch, cost, seed=1):
    """assign_fast with every scan compiled (the squared cost's too, in place of its k-d tree): the certified
    optimum equals scipy's dense optimum, square and rectangular, and lower_bound equals the brute-force bound."""
    monkeypatch.setattr(scan, "COMPILED_MIN_PAIRS", 0)
    rng = np.random.default_rng(seed)
    n = 700
    metric = "sqeuclidean" if cost == "squared" else "euclidean"
    A = np.column_stack([rng.uniform(0, 80, (n, 2)), rng.uniform(0, 5, n)])
    B = rng.normal(0, 15, (n + 40, 3)) + [40, 40, 30]
    for m in (n, n + 40, n - 30):
        c = cdist(A, B[:m], metric)
        r, s = linear_sum_assignment(c)
        opt = float(c[r, s].sum())
        res = assign_fast(A, B[:m], cost)
        assert res.optimal and res.method == "column-generation"
        assert res.total_cost == pytest.approx(opt, rel=1e-12)
    p = rng.normal(0, 20, n)
    brute = (cdist(A, B[:n], metric) + p[None, :]).min(axis=1).sum() - p.sum()
    assert lower_bound(A, B[:n], p, cost) == pytest.approx(brute, rel=1e-12)


@pytest.mark.parametrize("squared", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_row_minima_across_rounds_are_the_scans_bit_for_bit(squared, seed):
    """RowMinima over a sequence of prices on the same points -- the certificate rounds' pattern: small moves
    everywhere, a few large ones up and down, a constant shift, the same prices twice, a far jump (which the memo's
    bounds must survive) -- gives row_best_compiled's k = 1 answer bit for bit: the same values, the same
    (lowest-index) argmin, whatever the hint (the own slot, a random column)."""
    rng = np.random.default_rng(seed)
    n, m = 1500, 1500
    A = rng.uniform(-30, 30, (n, 3))
    B = rng.uniform(-200, 200, (m, 3)) * [1, 0, 0.3] + [0, 0, 40]  # a wide planar formation: flat landscapes
    p = -(np.linalg.norm(B - A.mean(axis=0), axis=1) ** (2 if squared else 1))
    sig = rng.permutation(n)
    memo = scan.RowMinima(A, B, squared)
    steps = [
        np.zeros(m),
        rng.normal(0, 1e-3, m),
        np.where(rng.random(m) < 0.02, rng.normal(0, 5, m), 0.0),
        np.full(m, 3.0),
        np.zeros(m),
        rng.normal(0, 50, m),
        rng.normal(0, 1e-4, m),
    ]
    for t, step in enumerate(steps):
        p = p + step
        hint = sig if t % 2 == 0 else rng.integers(0, m, n)
        val, idx = memo(p, hint)
        i0, v0 = scan.row_best_compiled(A, B, p, 1, squared)
        assert np.array_equal(val, v0[:, 0]) and np.array_equal(idx, i0[:, 0]), t
