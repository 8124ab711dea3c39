"""The Tables 1-2 comparison: core figures against independent oracles, and the CLI end to end."""

import csv
import dataclasses
import itertools
import math

import matplotlib.image as mpimg
import numpy as np
import pytest
from scipy.spatial.distance import pdist

from formation4d.assignment import assign
from formation4d.assignment.comparison import (
    METHODS,
    compare_fixed,
    compare_random_instances,
    random_instances,
    straight_line_min_separation,
)
from formation4d.cli import main
from formation4d.errors import InputError
from formation4d.scenario import demo_scenario

REQUIRED = ["method", "trials", "mean_total_m", "min_total_m", "max_total_m", "time_s"]


def brute_total(a, b, squared=False):
    n = len(a)
    perms = np.array(list(itertools.permutations(range(n))))
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    c = d * d if squared else d
    return float(c[np.arange(n), perms].sum(axis=1).min())


def held_back():
    """A 7-UAV start and target pair that is in no other file: a bent line to a loose V."""
    a = np.array([[0, 0, 10], [6, 1, 10], [12, 0, 10], [18, 2, 10], [24, 0, 10], [30, 1, 10], [36, 0, 10]], float)
    b = np.array(
        [[18, 30, 25], [12, 24, 25], [24, 24, 25], [6, 18, 25], [30, 18, 25], [0, 12, 25], [36, 12, 25]], float
    )
    return a, b


def strip_times(comp):
    return [dataclasses.replace(r, time_s=0.0) for r in comp.rows]


@pytest.fixture(scope="module")
def demo_comp():
    sc = demo_scenario()
    return compare_fixed(sc.formations[0], sc.formations[1], trials=(300, 2000), costs=("distance", "squared"), seed=4)


def test_demo_ordering_and_optimum(demo_comp):
    for cost in ("distance", "squared"):
        for t in (300, 2000):
            h, a, r = (demo_comp.get(m, t, cost) for m in METHODS)
            assert h.trials == a.trials == r.trials == t
            assert h.optimal_trials == t and h.min_total_m == h.max_total_m
            tol = 1e-12 * h.mean_cost  # tied optima may differ in the last bit (the demo is mirror-symmetric)
            assert h.mean_cost <= a.mean_cost + tol and a.mean_cost <= r.mean_cost
            assert a.mean_cost <= h.mean_cost + 10 * demo_comp.epsilon  # the n * epsilon bound
            assert r.mean_cost > h.mean_cost  # random is clearly worse here
            assert r.min_total_m < r.max_total_m  # fresh permutation per trial
            if cost == "distance":
                assert h.mean_total_m <= a.mean_total_m <= r.mean_total_m


def test_demo_hungarian_figure(demo_comp):
    # The demo's one-line -> circle optimum (our coordinates; the paper's are unpublished), pinned, plus an
    # independent necessary condition: no exchange of two UAVs' slots shortens the Hungarian assignment.
    h = demo_comp.get("hungarian", 300, "distance")
    assert h.mean_total_m == pytest.approx(176.99853137964158, abs=1e-9)
    sc = demo_scenario()
    a, b = sc.formations[0], sc.formations[1]
    perm = assign(a, b, "distance").slot_of_uav
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    assert d[np.arange(10), perm].sum() == pytest.approx(h.mean_total_m, abs=1e-9)
    for i, j in itertools.combinations(range(10), 2):
        assert d[i, perm[j]] + d[j, perm[i]] >= d[i, perm[i]] + d[j, perm[j]] - 1e-12


def test_random_mean_never_below_optimum():
    a, b = held_back()
    opt = brute_total(a, b)
    comp = compare_fixed(a, b, trials=(1, 5, 50, 500), seed=1)
    for t in comp.trials:
        r = comp.get("random", t)
        assert r.mean_total_m >= opt - 1e-9 and r.min_total_m >= opt - 1e-9
        assert r.mean_optimum_cost == pytest.approx(opt, abs=1e-9)
    rc = compare_random_instances(6, trials=(200,), seed=3)
    assert rc.get("random", 200).mean_cost >= rc.get("random", 200).mean_optimum_cost


def test_held_back_hungarian_equals_brute_force():
    a, b = held_back()
    comp = compare_fixed(a, b, trials=(20,), costs=("distance", "squared"))
    assert comp.get("hungarian", 20, "distance").mean_total_m == pytest.approx(brute_total(a, b), abs=1e-3)
    assert comp.get("hungarian", 20, "squared").mean_cost == pytest.approx(brute_total(a, b, True), abs=1e-6)


def test_same_seed_same_table():
    sc = demo_scenario()
    args = (sc.formations[0], sc.formations[1], (100, 400), ("distance",))
    one, two = compare_fixed(*args, seed=8), compare_fixed(*args, seed=8)
    assert strip_times(one) == strip_times(two)
    assert strip_times(one) != strip_times(compare_fixed(*args, seed=9))
    r1 = compare_random_instances(5, (300,), ("distance", "squared"), seed=2)
    r2 = compare_random_instances(5, (300,), ("distance", "squared"), seed=2)
    assert strip_times(r1) == strip_times(r2)
    assert strip_times(r1) != strip_times(compare_random_instances(5, (300,), ("distance", "squared"), seed=3))


def test_random_instances_distribution():
    rng = np.random.default_rng(0)
    s, g = random_instances(12, 400, 4.0, rng)
    assert s.shape == g.shape == (400, 12, 3)
    assert np.all(s[..., 2] == 20.0) and np.all(g[..., 2] == 20.0)
    grid = math.ceil(math.sqrt(24))  # 5 x 5 cells, pitch 8 m, offsets within +-2 m
    half = (grid - 1) / 2 * 8 + 2
    assert np.abs(s[..., :2]).max() <= half and np.abs(g[..., :2]).max() <= half
    mins = [pdist(f).min() for f in np.concatenate([s, g])]
    assert min(mins) >= 4.0 - 1e-12
    assert min(mins) < 5.0  # the jitter really does bring slots closer than the 8 m pitch


def test_min_separation_against_dense_sampling():
    a, b = held_back()
    rng = np.random.default_rng(6)
    perms = np.array([rng.permutation(7) for _ in range(5)])
    got = straight_line_min_separation(a, b, perms)
    s = np.linspace(0.0, 1.0, 20001)[:, None, None]
    for k, p in enumerate(perms):
        pos = a[None] + s * (b[p] - a)[None]  # (S, N, 3)
        i, j = np.triu_indices(len(a), 1)
        dense = float(np.linalg.norm(pos[:, i] - pos[:, j], axis=2).min())  # every pair at every sample
        assert dense - 1e-3 <= got[k] <= dense + 1e-12


def test_squared_cost_keeps_capt_separation():
    """CAPT: the squared-cost optimum flown as synchronized lines keeps >= Delta / sqrt(2) (Delta >= 5 m here)."""
    comp = compare_random_instances(8, (1500,), ("distance", "squared"), safe_distance_m=5.0, seed=5)
    sq = comp.get("hungarian", 1500, "squared")
    assert sq.min_separation_m >= 5.0 / math.sqrt(2) - 1e-9
    assert comp.get("random", 1500, "squared").min_separation_m < 1.0
    assert comp.get("hungarian", 1500, "distance").min_separation_m < sq.min_separation_m


def test_progress_callback_counts_every_solve():
    seen = []
    a, b = held_back()
    compare_fixed(a, b, trials=(10, 7000), costs=("distance", "squared"), progress=seen.append)
    assert sum(seen) == 3 * (10 + 7000) * 2
    assert max(seen) == 5000  # batched


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"trials": (0,)}, "trials: expected one or more positive counts, got [0]"),
        ({"costs": ("manhattan",)}, "costs: expected one or more of distance, squared, got ['manhattan']"),
        ({"epsilon": -1.0}, "epsilon must be a positive finite number, got -1.0"),
        ({"seed": -2}, "seed must be a non-negative integer, got -2"),
    ],
)
def test_core_bad_input(kwargs, message):
    a, b = held_back()
    with pytest.raises(InputError) as exc:
        compare_fixed(a, b, **kwargs)
    assert str(exc.value) == message


def test_core_mismatched_counts():
    a, b = held_back()
    with pytest.raises(InputError, match=r"^target formation: expected 7 slots \(one per UAV\), got 6$"):
        compare_fixed(a, b[:6])


# --- CLI ---------------------------------------------------------------------------------------------------


def write_csv(path, pts):
    path.write_text("x,y,z\n" + "".join(f"{x},{y},{z}\n" for x, y, z in pts))
    return str(path)


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_cli_end_to_end(tmp_path, capsys):
    a, b = held_back()
    f0, f1 = write_csv(tmp_path / "F0.csv", a), write_csv(tmp_path / "F1.csv", b)
    out = tmp_path / "out"
    assert main(["compare-assignment", f0, f1, "--trials", "100,1000", "--out", str(out), "--seed", "3"]) == 0
    printed = capsys.readouterr().out
    assert "Table 1. Average total track length comparison." in printed
    assert "Table 2. Calculated time comparison" in printed
    assert "Hungarian algorithm assignment(m)" in printed
    rows = read_rows(out / "assignment_comparison.csv")
    with open(out / "assignment_comparison.csv") as fh:
        header = fh.readline().strip().split(",")
    assert header[:6] == REQUIRED
    assert {"optimal_fraction", "min_separation_m", "cost"} <= set(header)
    assert [(r["method"], int(r["trials"])) for r in rows] == [(m, t) for t in (100, 1000) for m in METHODS]
    opt = brute_total(a, b)
    for t in ("100", "1000"):
        h, au, ra = (next(r for r in rows if r["method"] == m and r["trials"] == t) for m in METHODS)
        assert float(h["mean_total_m"]) == pytest.approx(opt, abs=1e-3)
        assert float(h["mean_total_m"]) <= float(au["mean_total_m"]) <= float(ra["mean_total_m"])
        assert float(h["optimal_fraction"]) == 1.0 and float(ra["time_s"]) > 0
    assert f"{opt:.4f}" in printed
    img = mpimg.imread(out / "assignment_comparison.png")
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert img[..., :3].std() > 0.05  # not blank
    assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 50


def test_cli_demo_both_costs_random_instances_and_progress(tmp_path, capsys):
    out = tmp_path / "demo"
    assert (
        main(["compare-assignment", "--demo", "--cost", "both", "--trials", "200", "--out", str(out), "--progress"])
        == 0
    )
    cap = capsys.readouterr()
    assert "compare-assignment" in cap.err  # the tqdm bar, on stderr
    rows = read_rows(out / "assignment_comparison.csv")
    assert [(r["cost"], r["method"]) for r in rows] == [(c, m) for c in ("distance", "squared") for m in METHODS]
    assert float(rows[0]["mean_total_m"]) == pytest.approx(176.99853137964158, abs=1e-9)
    out2 = tmp_path / "rand"
    assert (
        main(
            [
                "compare-assignment",
                "--random-instances",
                "6",
                "--safe-distance",
                "3",
                "--trials",
                "300",
                "--epsilon",
                "0.5",
                "--out",
                str(out2),
                "--no-progress",
            ]
        )
        == 0
    )
    assert capsys.readouterr().err == ""
    rows = read_rows(out2 / "assignment_comparison.csv")
    assert {r["instance"] for r in rows} == {"random"} and {r["epsilon"] for r in rows} == {"0.5"}
    h, au = rows[0], rows[1]
    assert float(h["min_total_m"]) < float(h["max_total_m"])  # fresh instance per trial
    assert float(au["mean_excess_cost"]) <= 6 * 0.5


@pytest.mark.parametrize(
    "argv, message",
    [
        (["{f0}", "{f6}"], "formation4d: error: {f6}: expected 7 slots (one per UAV), got 6"),
        (["{f0}", "{f1}", "--trials", "0"], "each trial count must be 1 .. 10,000,000, got 0 in '0'"),
        (["{f0}", "{f1}", "--trials", "1000,abc"], "expected comma-separated whole numbers of trials, got '1000,abc'"),
        (["{f0}", "{f1}", "--trials", "10,-5"], "expected comma-separated whole numbers of trials, got '10,-5'"),
        (["{f0}", "{f1}", "--epsilon", "0"], "argument --epsilon: expected a positive number, got '0'"),
        (
            ["{f0}"],
            "formation4d: error: compare-assignment: expected a start and a target formation CSV, got 1 file(s)",
        ),
        (
            ["{f0}", "{f1}", "--demo"],
            "formation4d: error: compare-assignment: give exactly one of F0.csv F1.csv, --demo or --random-instances N",
        ),
        (
            [],
            "formation4d: error: compare-assignment: give exactly one of F0.csv F1.csv, --demo or --random-instances N",
        ),
        (["--random-instances", "1"], "argument --random-instances: expected a whole number of UAVs >= 2, got '1'"),
        (["{f0}", "{tmp}/missing.csv"], "formation4d: error: {tmp}/missing.csv: no such file"),
        (
            ["{f0}", "{f1}", "--safe-distance", "7"],
            "formation4d: error: {f0}: slots 1 and 2 are 6.083 m apart, closer than the safe distance 7 m",
        ),
    ],
)
def test_cli_bad_input_exit_2_nothing_written(tmp_path, capsys, argv, message):
    a, b = held_back()
    names = {
        "f0": write_csv(tmp_path / "F0.csv", a),
        "f1": write_csv(tmp_path / "F1.csv", b),
        "f6": write_csv(tmp_path / "F6.csv", b[:6]),
        "tmp": str(tmp_path),
    }
    out = tmp_path / "out"
    try:  # argparse errors exit from inside main(); ours come back as its return value
        code = main(["compare-assignment", *[s.format(**names) for s in argv], "--out", str(out)])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1
    assert message.format(**names) in err
    assert not out.exists()
    assert not list(tmp_path.glob(".formation4d-*"))
