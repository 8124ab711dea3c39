"""Both distance functions against dense-sampling oracles, degenerate cases included."""

import numpy as np
import pytest

from formation4d.geometry import (
    closest_approach,
    moving_pairs_within,
    point_segment_distance,
    segment_distance,
    segment_pairs_within,
)
from formation4d.verify import synchronous_closest


def _dense_segment_distance(m1, n1, c1, d1, k=401):
    s = np.linspace(0, 1, k)
    a = m1 + s[:, None] * (n1 - m1)
    b = c1 + s[:, None] * (d1 - c1)
    r = a[:, None, :] - b[None, :, :]
    return np.sqrt(np.min(np.einsum("ijk,ijk->ij", r, r)))  # every sample pair; the root of the least only


def _dense_closest_approach(p0, p1, q0, q1, k=20001):
    s = np.linspace(0, 1, k)
    r = (p0 - q0) + s[:, None] * ((p1 - p0) - (q1 - q0))
    return np.min(np.linalg.norm(r, axis=1))


def test_segment_distance_matches_dense_sampling(rng):
    pts = rng.uniform(-10, 10, size=(200, 4, 3))
    got = segment_distance(pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3])
    want = np.array([_dense_segment_distance(*p) for p in pts])
    # the oracle samples, so it can only over-estimate the true minimum, by at most one sample step
    assert np.all(got <= want + 1e-9)
    assert np.allclose(got, want, atol=0.06)


@pytest.mark.parametrize(
    "m1,n1,c1,d1,expected",
    [
        # crossing in the plane: distance 0
        ([0, 0, 0], [10, 0, 0], [5, -5, 0], [5, 5, 0], 0.0),
        # crossing with a 3 m vertical gap
        ([0, 0, 0], [10, 0, 0], [5, -5, 3], [5, 5, 3], 3.0),
        # parallel, overlapping: 2 m apart
        ([0, 0, 0], [10, 0, 0], [2, 2, 0], [8, 2, 0], 2.0),
        # collinear, disjoint: gap 3 m between endpoints
        ([0, 0, 0], [1, 0, 0], [4, 0, 0], [9, 0, 0], 3.0),
        # zero-length first segment (a point) above the middle of the second
        ([5, 0, 4], [5, 0, 4], [0, 0, 0], [10, 0, 0], 4.0),
        # both zero-length
        ([0, 0, 0], [0, 0, 0], [3, 4, 0], [3, 4, 0], 5.0),
        # skew segments whose infinite lines meet outside both segments: endpoint case
        ([0, 0, 0], [1, 0, 0], [3, 1, 0], [3, 5, 0], np.hypot(2, 1)),
    ],
)
def test_segment_distance_cases(m1, n1, c1, d1, expected):
    got = float(segment_distance(np.array(m1, float), np.array(n1, float), np.array(c1, float), np.array(d1, float)))
    assert got == pytest.approx(expected, abs=1e-12)
    dense = _dense_segment_distance(*(np.array(v, float) for v in (m1, n1, c1, d1)))
    assert got <= dense + 1e-12


def test_point_segment_distance_zero_length():
    assert point_segment_distance(np.array([3.0, 4, 0]), np.zeros(3), np.zeros(3)) == pytest.approx(5.0)


def test_closest_approach_matches_dense_sampling(rng):
    pts = rng.uniform(-10, 10, size=(300, 4, 3))
    d, s = closest_approach(pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3])
    want = np.array([_dense_closest_approach(*p) for p in pts])
    assert np.all(d <= want + 1e-9)
    assert np.allclose(d, want, atol=2e-3)
    assert np.all((s >= 0) & (s <= 1))
    # the reported instant really is where the distance is attained
    p = pts[:, 0] + s[:, None] * (pts[:, 1] - pts[:, 0])
    q = pts[:, 2] + s[:, None] * (pts[:, 3] - pts[:, 2])
    assert np.allclose(np.linalg.norm(p - q, axis=1), d)


def test_closest_approach_degenerate_same_velocity_and_hover():
    # same velocity: distance constant, s = 0
    d, s = closest_approach(np.zeros(3), np.array([10.0, 0, 0]), np.array([0, 3.0, 0]), np.array([10.0, 3, 0]))
    assert float(d) == pytest.approx(3.0) and float(s) == 0.0
    # one hovers while the other flies past 2 m above it, at mid-interval
    d, s = closest_approach(np.array([-5.0, 0, 2]), np.array([5.0, 0, 2]), np.zeros(3), np.zeros(3))
    assert float(d) == pytest.approx(2.0) and float(s) == pytest.approx(0.5)


def test_crossing_spatially_but_not_in_time():
    """Two routes cross (spatial distance 0) but the UAVs pass the crossing 10 s apart: the time-aware check
    says they never come within 5 m."""
    # UAV A: (-20,0) -> (20,0) over [0, 8] s ; UAV B reaches the crossing point 4 s after A did.
    a0, a1 = np.array([-20.0, 0, 20]), np.array([20.0, 0, 20])
    b0, b1 = np.array([0.0, -40, 20]), np.array([0.0, 0, 20])  # B at the crossing at t = 8 s
    assert float(segment_distance(a0, a1, b0, b1)) == 0.0
    d, _ = closest_approach(a0, a1, b0, b1)
    assert float(d) > 5.0


def test_segment_pairs_within_matches_all_pairs(rng):
    a = rng.uniform(0, 100, size=(150, 3))
    b = a + rng.normal(0, 30, size=(150, 3))
    pairs, dist = segment_pairs_within(a, b, 4.0)
    i, j = np.triu_indices(150, 1)
    full = segment_distance(a[i], b[i], a[j], b[j])
    want = {(int(x), int(y)) for x, y, d in zip(i, j, full) if d < 4.0}
    assert {tuple(map(int, p)) for p in pairs} == want
    assert len(want) > 10


def _mixed_fleet(rng, n, dims, long_m):
    """A crowd of short movers (a few metres) around a few long ones (``long_m``) that cross it: the long moves
    set the sub-intervals, the short ones most of the close pairs."""
    a = rng.uniform(0, 60, size=(n, dims))
    b = a + rng.normal(0, 3, size=(n, dims))
    far = rng.choice(n, size=max(2, n // 50), replace=False)
    direction = rng.normal(size=(len(far), dims))
    b[far] = a[far] + long_m * direction / np.linalg.norm(direction, axis=1)[:, None]
    a[far[: len(far) // 2]] -= 0.5 * (b - a)[far[: len(far) // 2]]  # some start outside, crossing it all
    return a, b


def _all_pairs_closest(a, b):
    i, j = np.triu_indices(len(a), 1)
    d, _ = closest_approach(a[i], b[i], a[j], b[j])
    return i, j, d


@pytest.mark.parametrize("n, dims, long_m", [(300, 3, 150.0), (300, 2, 150.0), (1200, 3, 700.0)])
def test_moving_pairs_within_matches_all_pairs(rng, n, dims, long_m):
    """Every pair whose synchronized closest approach is below the radius, against all pairs (the last case
    on threads, many sub-intervals); each distance the exact one."""
    a, b = _mixed_fleet(rng, n, dims, long_m)
    pairs, dist = moving_pairs_within(a, b, 2.0)
    i, j, full = _all_pairs_closest(a, b)
    want = full < 2.0
    order = np.argsort(pairs[:, 0] * n + pairs[:, 1])
    assert np.array_equal(pairs[order], np.column_stack([i[want], j[want]]))  # triu order: sorted keys
    assert want.sum() > 20 and np.allclose(dist[order], full[want], rtol=0, atol=1e-9)


@pytest.mark.parametrize("upper_m", [np.inf, 3.0])
def test_synchronous_closest_holds_every_pair_within_reach(rng, upper_m):
    """The verifier's broad phase: every pair coming within max(safe, U) (U = ``upper_m`` or a closer pair at
    either end) is returned with its exact closest approach, against all pairs."""
    a, b = _mixed_fleet(rng, 400, 3, 200.0)
    pairs, dist, frac = synchronous_closest(a, b, 1.5, upper_m)
    i, j, full = _all_pairs_closest(a, b)
    ends = min(np.linalg.norm(p[i] - p[j], axis=1).min() for p in (a, b))
    reach = max(min(upper_m, ends), 1.5)
    need = full < reach
    key = pairs[:, 0] * len(a) + pairs[:, 1]
    at = np.searchsorted(np.sort(key), i[need] * len(a) + j[need])
    srt = np.argsort(key)
    assert need.sum() > 5 and np.array_equal(key[srt][at], i[need] * len(a) + j[need])
    assert np.allclose(dist[srt][at], full[need], rtol=0, atol=1e-9)
    assert np.all((frac >= 0) & (frac <= 1))


def _shows(rng, n, dims):
    """Moving fleets that stress the kinetic broad phase, each (a, b): a grid rising to a sphere's side (the
    neighbours move together a long way), the same with fast movers crossing it and a tenth of the fleet at
    rest, random crossings (nothing moves together) and a fleet that does not move at all, some UAVs sharing
    one spot."""
    side = int(np.ceil(np.sqrt(n)))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n] * 2.1
    grid = np.column_stack([g, np.zeros(n)])[:, :dims] if dims == 3 else g.astype(float)
    up = grid * 1.3 + 80.0 + rng.normal(0, 0.4, grid.shape)
    yield "rising", grid, up
    a, b = grid.copy(), up.copy()
    fast = rng.choice(n, n // 20, replace=False)
    b[fast] = rng.uniform(-40, 160, (len(fast), dims))
    rest = rng.choice(n, n // 10, replace=False)
    b[rest] = a[rest]
    yield "fast movers", a, b
    a = rng.uniform(0, 30, (n, dims))
    yield "random crossings", a, rng.uniform(0, 30, (n, dims))
    a = rng.uniform(0, 25, (n, dims))
    a[: n // 10] = a[n // 10 : 2 * (n // 10)]
    yield "at rest", a, a.copy()


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("dims", [3, 2])
@pytest.mark.parametrize("path", ["kinetic", "sliced", "default"])
def test_moving_candidates_are_exactly_the_all_pairs_answer(rng, monkeypatch, dims, path, compiled):
    """The broad phase against brute force on every pair: the kinetic traversal alone (no budget), the sliced
    fallback alone, and the default choice between them return exactly the pairs whose synchronized closest
    approach is below the radius, fast movers, UAVs at rest and UAVs sharing a spot included; the traversal and
    its leaf pairs compiled (numba, :mod:`._kinetic_kernels`) or in numpy."""
    from formation4d import geometry

    monkeypatch.setattr(geometry, "_COMPILED_KINETIC_MIN", 1 if compiled else 10**18)

    if path != "default":
        monkeypatch.setattr(geometry, "_BUDGET", 1e12 if path == "kinetic" else 0.0)
    if path == "sliced":
        monkeypatch.setattr(geometry, "_sliced_candidates", lambda *args: 0)
    for name, a, b in _shows(rng, 700, dims):
        pairs = geometry.moving_candidates(a, b, 2.0)
        i, j, full = _all_pairs_closest(a, b)
        want = geometry.within_on(a[i] - a[j], (b - a)[i] - (b - a)[j], (0.0, 1.0), 2.0)
        assert want.sum() >= 60, name
        assert np.array_equal(pairs, np.column_stack([i[want], j[want]])), name
        if path == "kinetic":  # the traversal itself, also where the caller would not use it (no motion)
            ki, kj = geometry._kinetic(a, b, 2.0, None)
            key = np.unique(ki * len(a) + kj)
            assert len(key) == len(ki) and np.isin(i[want] * len(a) + j[want], key).all(), name
        got, dist = moving_pairs_within(a, b, 2.0)
        close = full < 2.0
        assert np.array_equal(got, np.column_stack([i[close], j[close]]))
        assert np.allclose(dist, full[close], rtol=0, atol=1e-9)


def test_kinetic_traversal_prunes_fleets_that_move_together(rng):
    """The kinetic broad phase does not cut time: a fleet rising 200 m together (100 sub-intervals for a
    sliced search) is pruned as if at rest -- few candidates per UAV, one tree."""
    from formation4d import geometry

    a = np.column_stack([rng.uniform(0, 120, (3000, 2)), np.zeros(3000)])
    b = a * 1.05 + [0.0, 0.0, 200.0]
    i, j = geometry._kinetic(a, b, 2.0, None)
    assert len(set(zip(i.tolist(), j.tolist()))) == len(i) and np.all(i < j)
    assert len(i) < 20 * len(a)
    assert geometry._kinetic(a, b, 2.0, 10) is None  # over its budget: the caller searches otherwise


def test_the_compiled_traversal_tests_the_numpy_traversals_node_pairs(rng, monkeypatch):
    """The budget reads how many node pairs were tested: the compiled depth-first traversal gives up exactly
    where the numpy level-by-level one does (the same set of node pairs either way), and otherwise finds the same
    candidates. The count is found by bisection on the numpy traversal."""
    from formation4d import geometry

    a = np.column_stack([rng.uniform(0, 80, (2000, 2)), np.zeros(2000)])
    b = a[rng.permutation(2000)] * 0.9 + [3.0, 0.0, 20.0]
    r = 2.0 * (1 + 1e-9) + 1e-9

    def run(compiled, budget):
        monkeypatch.setattr(geometry, "_COMPILED_KINETIC_MIN", 1 if compiled else 10**18)
        got = geometry._kinetic(a, b, r, budget, 2.0)
        return None if got is None else np.sort(got[0] * len(a) + got[1])

    lo, hi = 0, 10**8  # the numpy traversal fails at budget lo, succeeds at hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if run(False, mid) is None else (lo, mid)
    assert hi > 20_000
    assert run(True, lo) is None and run(False, lo) is None
    want = run(False, hi)
    assert np.array_equal(run(True, hi), want) and np.array_equal(run(True, None), want) and len(want) > 1000


@pytest.mark.parametrize("kind", ["normal", "ties", "equal columns", "coherent"])
def test_the_compiled_kd_tree_is_the_numpy_tree(rng, monkeypatch, kind):
    """The kinetic broad phase's k-d tree built by the numba kernel (:func:`._kinetic_kernels.kd_tree`) and by
    numpy level by level: the same nodes, numbering, boxes, children and order of rows, bit for bit (so the
    traversal, its budget and its candidates are the same), on clouds with ties, equal columns (every split
    choosing among equal widths) and a fleet moving together."""
    from formation4d import geometry

    for n, dims in ((257, 2), (1500, 3), (4000, 3)):
        x = rng.normal(size=(n, 2 * dims))
        if kind == "ties":
            x = np.round(x * 3) / 3
        elif kind == "equal columns":
            x[:, 1:] = x[:, :1]
        elif kind == "coherent":
            x[:, dims:] = x[:, :dims] * 1.05 + 20.0
        monkeypatch.setattr(geometry, "_COMPILED_KINETIC_MIN", 10**18)
        want = geometry._kd_tree(x)
        monkeypatch.setattr(geometry, "_COMPILED_KINETIC_MIN", 1)
        got = geometry._kd_tree(x)
        assert len(got) == len(want)
        for g, w in zip(got, want):
            assert g.dtype == w.dtype and g.shape == w.shape and np.array_equal(g, w), (kind, n)
            if g.dtype == float:  # bit for bit but for the sign of a zero bound (-0.0 and 0.0 in a box tie: the
                # differences _may_meet takes are then equal values, and a zero compares equal either way)
                g, w = g + 0.0, w + 0.0
            assert g.tobytes() == w.tobytes(), (kind, n)


def test_the_radix_argsort_is_numpys_stable_argsort(rng):
    """The compiled tree's column sort (:func:`._kinetic_kernels.stable_argsort_columns`) against numpy's stable
    argsort, index for index: ties (rounded values, a constant column), -0.0 among 0.0 (equal to a comparison
    sort), infinities, tiny and huge magnitudes, one row."""
    from formation4d._kinetic_kernels import stable_argsort_columns

    for trial in range(24):
        n = int(rng.integers(1, 5000)) if trial else 1
        x = rng.normal(size=(n, 6)) * 10.0 ** rng.uniform(-300, 300, 6)
        if trial % 3 == 0:
            x = np.round(x / 10.0 ** np.floor(np.log10(np.abs(x) + 1e-300)))
        if trial % 4 == 0:
            x[:, 2] = 0.0
            x[::2, 2] = -0.0
        if trial % 5 == 0:
            x[::7, 1] = np.inf
            x[::5, 1] = -np.inf
        assert np.array_equal(stable_argsort_columns(x), np.argsort(x, axis=0, kind="stable")), trial


def test_sliced_candidates_estimate_the_sliced_search(rng):
    """The estimate that sets the kinetic budget against the candidates the sliced search really tests (each
    sub-interval's k-d tree pairs at its search radius, counted): on a uniform cloud crossing another, 2.66 M
    against 2.00 M (the middle of the motion, where it samples, is where random crossings are densest), so the
    kinetic budget is within a factor two of a sixth of the real candidates."""
    from formation4d import geometry

    a, b = rng.uniform(0, 60, (4000, 3)), rng.uniform(0, 60, (4000, 3))
    d, m = b - a, 12
    search = 2.0 + float(np.linalg.norm(d, axis=1).max()) / m
    real = sum(len(geometry.candidate_pairs(a + ((q + 0.5) / m) * d, search)) for q in range(m))
    assert real == 1996115 and geometry._sliced_candidates(a, d, 2.0, m) == 2659312


def test_the_sliced_estimate_is_only_taken_where_the_first_budget_fails(rng, monkeypatch):
    """moving_candidates estimates the sliced search (a k-d tree) only where the kinetic traversal goes over its
    first budget: a fleet moving together never asks for it; random crossings (every budget spent) do. The pairs
    are brute force's either way."""
    from formation4d import geometry

    asked = []
    real = geometry._sliced_candidates
    monkeypatch.setattr(geometry, "_sliced_candidates", lambda *args: asked.append(1) or real(*args))
    a = rng.uniform(0, 60, (3000, 2))
    for b, want_asked in ((a * 1.05 + [0.0, 200.0], 0), (rng.uniform(0, 60, (3000, 2)), 1)):
        asked.clear()
        pairs = geometry.moving_candidates(a, b, 2.0)
        i, j, _ = _all_pairs_closest(a, b)
        want = geometry.within_on(a[i] - a[j], (b - a)[i] - (b - a)[j], (0.0, 1.0), 2.0)
        assert np.array_equal(pairs, np.column_stack([i[want], j[want]]))
        assert len(asked) == want_asked


def test_a_dense_wide_broad_phase_takes_the_kinetic_search(rng, monkeypatch):
    """A lattice 2 m apart shifting coherently, searched at 10 m (as offsets' broad phase at d_safe + 4 dh):
    0.5 or 2 node tests per point and sub-interval are not enough for the kinetic traversal, a sixth of the
    sliced search's candidates is; the pairs are the brute-force ones."""
    from formation4d import geometry

    g = np.stack(np.meshgrid(*[np.arange(12)] * 3, indexing="ij"), -1).reshape(-1, 3) * 2.0
    a = g + rng.uniform(-0.2, 0.2, g.shape)
    b = a * 1.1 + [40.0, 0.0, 30.0] + rng.uniform(-0.5, 0.5, g.shape)
    steps = int(np.ceil(np.linalg.norm(b - a, axis=1).max() / 20.0))
    r = 10.0 * (1 + 1e-9) + 1e-9
    assert geometry._kinetic(a, b, r, int(2.0 * steps * len(a))) is None
    assert geometry._kinetic(a, b, r, geometry._sliced_candidates(a, b - a, 10.0, steps) // 6) is not None

    def no_slicing(*args):
        raise AssertionError("sliced search")

    monkeypatch.setattr(geometry, "_sliced", no_slicing)
    pairs = geometry.moving_candidates(a, b, 10.0)
    i, j, full = _all_pairs_closest(a, b)
    want = geometry.within_on(a[i] - a[j], (b - a)[i] - (b - a)[j], (0.0, 1.0), 10.0)
    assert np.array_equal(pairs, np.column_stack([i[want], j[want]]))
