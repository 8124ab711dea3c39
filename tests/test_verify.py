"""The exact verifier against a brute-force dense-sampling oracle, and its other checks."""

import numpy as np
import pytest

from formation4d.timeline import sample, to_grid
from formation4d.verify import check_formations, check_speeds, min_separation, verify_waypoints


def _dense_min(times, pos, k=4001):
    t = np.linspace(times[0], times[-1], k)
    p = sample(times, pos, t)  # (N, k, 3)
    n = len(p)
    i, j = np.triu_indices(n, 1)
    d = np.linalg.norm(p[i] - p[j], axis=2)  # (pairs, k)
    w = np.unravel_index(np.argmin(d), d.shape)
    return d[w], (i[w[0]] + 1, j[w[0]] + 1), t[w[1]]


def _random_waypoints(rng, n, span=40.0):
    per_t, per_p = [], []
    for _ in range(n):
        k = rng.integers(2, 6)
        t = np.sort(rng.uniform(0, 30, size=k))
        p = rng.uniform(-span, span, size=(k, 3))
        if rng.random() < 0.5:  # a hover: two waypoints at one place
            p[1] = p[0]
        per_t.append(t)
        per_p.append(p)
    return per_t, per_p


def test_min_separation_matches_dense_oracle(rng):
    for trial in range(25):
        per_t, per_p = _random_waypoints(rng, int(rng.integers(2, 9)))
        times, pos = to_grid(per_t, per_p)
        res = min_separation(times, pos, safe_distance_m=3.0)
        d_dense, pair, t_dense = _dense_min(times, pos)
        assert res.min_distance_m <= d_dense + 1e-9
        assert res.min_distance_m == pytest.approx(d_dense, abs=0.05)
        # the reported pair and instant really attain the minimum
        at = sample(times, pos, [res.t_s])[:, 0]
        i, j = res.pair
        assert np.linalg.norm(at[i - 1] - at[j - 1]) == pytest.approx(res.min_distance_m, abs=1e-9)


def test_violations_counts_every_close_pair(rng):
    per_t, per_p = _random_waypoints(rng, 12, span=15.0)
    times, pos = to_grid(per_t, per_p)
    safe = 6.0
    res = min_separation(times, pos, safe)
    t = np.linspace(times[0], times[-1], 6001)
    p = sample(times, pos, t)
    i, j = np.triu_indices(12, 1)
    d = np.linalg.norm(p[i] - p[j], axis=2).min(axis=1)
    # dense sampling can miss a graze, never invent one
    assert res.violations >= int((d < safe - 1e-6).sum())
    assert res.violations <= int((d < safe + 0.05).sum())


def test_hovering_uav_is_checked():
    """UAV 2 parks at its slot; UAV 1 flies straight through that point long after UAV 2 arrived."""
    per_t = [np.array([0.0, 20.0]), np.array([0.0, 2.0])]
    per_p = [np.array([[-50.0, 0, 10], [50.0, 0, 10]]), np.array([[0.0, 30, 10], [0.0, 1.0, 10]])]
    rep = verify_waypoints(per_t, per_p, 2.0)
    assert not rep.safe
    assert rep.separation.min_distance_m == pytest.approx(1.0)
    assert rep.separation.t_s == pytest.approx(10.0)
    assert rep.separation.pair == (1, 2)


def test_check_formations_and_speeds():
    per_t = [np.array([0.0, 10.0]), np.array([0.0, 10.0])]
    per_p = [np.array([[0.0, 0, 0], [10.0, 0, 0]]), np.array([[0.0, 10, 0], [0.0, 10, 30]])]
    times, pos = to_grid(per_t, per_p)
    forms = [np.array([[0.0, 10, 0], [0.0, 0, 0]]), np.array([[10.0, 0, 0], [0.0, 10, 30]])]
    fc = check_formations(times, pos, forms)
    assert [f.formed for f in fc] == [True, True] and fc[1].t_s == 10.0
    bad = check_formations(times, pos, [np.array([[1.0, 0, 0], [0.0, 10, 0]])])
    assert not bad[0].formed and bad[0].max_error_m == pytest.approx(1.0)
    sp = check_speeds(times, pos, speed_mps=1.0, climb_speed_mps=2.5)
    assert sp.max_speed_mps == pytest.approx(1.0) and sp.max_climb_speed_mps == pytest.approx(3.0)
    assert not sp.ok and sp.worst == "UAV 2 vertical 3.000 m/s > 2.5 m/s between t = 0.000 s and 10.000 s"


def _formed_brute(times, pos, slots, tol=1e-3):
    """Reference: the first instant at which every slot (fewer slots than UAVs) holds a different UAV, or
    every UAV a different slot (more), by all pairwise distances; otherwise the smallest error over instants."""
    best = np.inf
    for k in range(len(times)):
        d = np.linalg.norm(pos[:, k][:, None] - slots[None], axis=2)  # (UAV, slot)
        near = d.min(axis=0) if len(slots) <= len(pos) else d.min(axis=1)
        who = d.argmin(axis=0) if len(slots) <= len(pos) else d.argmin(axis=1)
        if near.max() <= tol and len(np.unique(who)) == len(who):
            return float(times[k]), float(near.max())
        best = min(best, float(near.max()))
    return None, best


def test_check_formations_matches_brute_force(rng):
    """The necessary-condition shortcut (first slot held / first UAV on a slot) changes no answer: the instant
    and the error against all distances, formed or not, with spares and with empty slots."""
    checked = 0
    for trial in range(60):
        n, k = int(rng.integers(5, 30)), int(rng.integers(2, 9))
        pos = rng.uniform(0, 10, (n, k, 3))
        m = int(rng.integers(n - 3, n + 4))
        at = int(rng.integers(0, k))
        slots = pos[rng.permutation(n)[:m], at] if m <= n else np.vstack([pos[:, at], rng.uniform(0, 10, (m - n, 3))])
        slots = slots + rng.normal(0, [0.0, 2e-4, 5e-3][trial % 3], slots.shape)
        (fc,) = check_formations(np.arange(k, dtype=float), pos, [slots])
        t_ref, err_ref = _formed_brute(np.arange(k, dtype=float), pos, slots)
        assert fc.formed == (t_ref is not None) and fc.t_s == t_ref
        assert fc.max_error_m == pytest.approx(err_ref, rel=1e-12, abs=1e-15)
        checked += fc.formed
    assert 20 < checked < 60  # both outcomes exercised


@pytest.mark.parametrize("kind", ["cloud", "grid", "rotated grid", "line", "duplicates", "two points apart"])
def test_the_closest_gap_bounded_query_is_the_full_querys(rng, kind):
    """_closest_gap's query bounded by a sample's nearest neighbours gives the unbounded query's figure bit for
    bit: a cloud, a grid (every gap a tie), a rotated one, points on a line, two at one spot, and a set whose
    closest pair is far from every sampled point."""
    import importlib

    from scipy.spatial import cKDTree

    lin = importlib.import_module("formation4d.verify.linear")
    n = 3000
    if kind == "cloud":
        p = rng.uniform(0, 60, (n, 3))
    elif kind in ("grid", "rotated grid"):
        g = np.array(np.meshgrid(np.arange(60), np.arange(50)), float).reshape(2, -1).T * 1.7
        a = 0.3 if kind == "rotated grid" else 0.0
        p = np.column_stack([g @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]), np.full(len(g), 5.0)])
    elif kind == "line":
        p = np.column_stack([np.zeros(n), np.sort(rng.uniform(0, 900, n)), np.zeros(n)])
    elif kind == "duplicates":
        p = rng.uniform(0, 60, (n, 3))
        p[1234] = p[17]
    else:
        p = np.column_stack([np.arange(n) * 3.0, np.zeros(n), np.zeros(n)])
        p[1001, 1] = 0.0
        p[1001, 0] = p[1000, 0] + 0.25  # the one close pair, between sampled points
    d, _ = cKDTree(p).query(p, k=2)
    assert lin._closest_gap(p) == float(d[:, 1].min())
