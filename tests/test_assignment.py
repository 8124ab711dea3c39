import itertools

import numpy as np
import pytest

from formation4d.assignment import assign, cost_matrix
from formation4d.errors import InputError
from formation4d.scenario import demo_scenario


def _brute_force(c):
    n = len(c)
    best = min(itertools.permutations(range(n)), key=lambda p: sum(c[i, p[i]] for i in range(n)))
    return sum(c[i, best[i]] for i in range(n))


@pytest.mark.parametrize("cost", ["distance", "squared"])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7])
def test_assignment_equals_brute_force(rng, n, cost):
    for _ in range(4):
        starts = rng.uniform(-50, 50, size=(n, 3))
        goals = rng.uniform(-50, 50, size=(n, 3))
        a = assign(starts, goals, cost)
        c = cost_matrix(starts, goals, cost)
        got = c[np.arange(n), a.slot_of_uav].sum()
        assert got == pytest.approx(_brute_force(c), rel=1e-12, abs=1e-9)
        assert sorted(a.slot_of_uav.tolist()) == list(range(n))
        d = np.linalg.norm(goals[a.slot_of_uav] - starts, axis=1)
        assert a.total_distance_m == pytest.approx(d.sum())
        assert a.total_squared_m2 == pytest.approx((d * d).sum())


def test_matrix_is_the_papers_table_layout():
    sc = demo_scenario()
    a = assign(sc.formations[0], sc.formations[1], "distance")
    m = a.matrix
    assert m.shape == (10, 10)
    assert (m.sum(axis=0) == 1).all() and (m.sum(axis=1) == 1).all()
    # row i (UAV i) has its 1 in the column of its slot
    assert [int(np.argmax(r)) for r in m] == a.slot_of_uav.tolist()
    # our demo's optimum (the paper's own coordinates are unpublished; its Table 1 figure is 163.5636 m)
    assert a.total_distance_m == pytest.approx(176.99852, abs=1e-4)


def test_unknown_cost_and_mismatch():
    with pytest.raises(InputError, match="unknown cost 'manhattan', expected one of distance, squared"):
        assign(np.zeros((2, 3)), np.ones((2, 3)), "manhattan")
    with pytest.raises(InputError, match=r"expected \(N, 3\) UAVs and \(M, 3\) slots, got \(2, 3\) and \(3, 2\)"):
        assign(np.zeros((2, 3)), np.ones((3, 2)), "distance")


@pytest.mark.parametrize("n, m", [(6, 4), (4, 6), (5, 1), (1, 3)])
def test_rectangular_assignment_matches_brute_force(n, m):
    """More UAVs than slots (spares) or more slots than UAVs (empty slots): the optimum over all injections."""
    import itertools

    rng = np.random.default_rng(n * 10 + m)
    starts, goals = rng.uniform(-10, 10, (n, 3)), rng.uniform(-10, 10, (m, 3))
    for cost in ("distance", "squared"):
        a = assign(starts, goals, cost)
        c = np.linalg.norm(starts[:, None] - goals[None], axis=2) ** (1 if cost == "distance" else 2)
        if n >= m:
            best = min(sum(c[u, j] for j, u in enumerate(p)) for p in itertools.permutations(range(n), m))
        else:
            best = min(sum(c[i, s] for i, s in enumerate(p)) for p in itertools.permutations(range(m), n))
        used = a.slot_of_uav >= 0
        assert abs(c[np.flatnonzero(used), a.slot_of_uav[used]].sum() - best) < 1e-9
        assert len(a.spares) == max(n - m, 0) and len(a.empty_slots) == max(m - n, 0)
        assert a.matrix.shape == (n, m) and a.matrix.sum() == min(n, m)
