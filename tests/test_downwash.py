"""A taller safety zone (downwash): planned in the scaled metric, checked by an independent dense checker."""

import math

import numpy as np
import pytest

import formation4d as f4d
from formation4d.cli import main


def _normalised_min(traj, d, dz, samples=8001):
    """Independent: dense time sampling, (dxy / d)^2 + (dz / DZ)^2 for every pair."""
    t = np.linspace(traj.times_s[0], traj.times_s[-1], samples)
    p = traj.positions_at(t)
    i, j = np.triu_indices(traj.n_uavs, 1)
    r = p[i] - p[j]
    return float(np.sqrt((np.hypot(r[..., 0], r[..., 1]) / d) ** 2 + (r[..., 2] / dz) ** 2).min())


def _spaced(rng, n, box, d, dz, z0):
    """n random points pairwise separated in the zone's metric."""
    pts = []
    while len(pts) < n:
        q = rng.uniform(0, 1, 3) * box + [0, 0, z0]
        if all(math.hypot(*(q - p)[:2]) ** 2 / d**2 + (q - p)[2] ** 2 / dz**2 >= 1.05 for p in pts):
            pts.append(q)
    return np.array(pts)


@pytest.mark.parametrize("seed, box", [(0, (40, 40, 0)), (1, (40, 40, 0)), (2, (30, 30, 40)), (3, (30, 30, 40))])
def test_held_back_sets_are_separated_in_the_zone_metric(seed, box):
    rng = np.random.default_rng(seed)
    forms = [_spaced(rng, 24, np.array(box, float), 2.0, 6.0, 10.0) for _ in range(3)]
    pl = f4d.plan(forms, 2.0, vertical_safe_distance_m=6.0)
    assert pl.report.ok and pl.report.vertical_safe_distance_m == 6.0
    dense = _normalised_min(pl.trajectory, 2.0, 6.0)
    assert dense >= 1.0 - 1e-6
    assert abs(dense - pl.report.min_normalised_separation) < 2e-3  # the exact minimum, sampled
    rows = pl.waypoints  # trajectories.csv as straight lines: the same check
    t = np.unique(np.concatenate([w[0] for w in rows]))
    p = np.stack([np.column_stack([np.interp(t, w[0], w[1][:, a]) for a in range(3)]) for w in rows])
    i, j = np.triu_indices(len(rows), 1)
    r = p[i] - p[j]
    assert np.sqrt((np.hypot(r[..., 0], r[..., 1]) / 2) ** 2 + (r[..., 2] / 6) ** 2).min() >= 1.0 - 1e-6


def test_default_zone_gives_the_same_plans():
    sc = f4d.demo_scenario()
    a = f4d.plan(sc.formations, 5.0, cost="distance")
    b = f4d.plan(sc.formations, 5.0, cost="distance", vertical_safe_distance_m=5.0)
    assert np.array_equal(a.trajectory.coeffs, b.trajectory.coeffs) and b.report.vertical_safe_distance_m is None
    assert "normalised" not in a.report.summary()


def test_layers_stack_a_zone_height_apart():
    sc = f4d.demo_scenario()
    pl = f4d.plan(sc.formations, 5.0, cost="distance", method="paper", vertical_safe_distance_m=15.0)
    lifted = pl.stages[0].rising
    z = np.array([c[1][:, 2].max() for c in pl.corners])  # highest point of each UAV
    assert set(np.round(z - 20.0, 6)[lifted > 0] / 15.0) <= {1.0, 2.0, 3.0, 4.0}
    assert pl.limits.layer_height_m == 15.0
    assert pl.report.summary().startswith("minimum normalised separation ")
    assert _normalised_min(pl.trajectory, 5.0, 15.0) >= 1.0 - 1e-6
    with pytest.raises(f4d.InputError, match=r"layer_spacing_m must be at least the vertical safe distance \(15 m\)"):
        f4d.plan(sc.formations, 5.0, vertical_safe_distance_m=15.0, layer_spacing_m=10.0)


def test_slots_too_close_for_the_zone_are_refused(capsys):
    ground = f4d.grid(100, 3.0, altitude_m=0.0)
    r = math.sqrt(100 * 9.0 / (4 * math.pi))
    with pytest.raises(f4d.InputError) as exc:
        f4d.plan([ground, f4d.sphere(100, r, altitude_m=r + 10), ground], 2.0, vertical_safe_distance_m=6.0)
    assert str(exc.value) == (
        "formation 1: slots 40 and 61 are 1.106 m apart horizontally and 3.554 m vertically: "
        "normalised separation 0.810 < 1 (safe distance 2 m horizontally, 6 m vertically)"
    )


def test_cli_flag_and_verify(tmp_path, capsys):
    out = tmp_path / "z"
    assert main(["demo", "--no-figures", "--out", str(out), "--vertical-safe-distance", "15"]) == 0
    assert "minimum normalised separation" in capsys.readouterr().out
    import json

    doc = json.loads((out / "plan.json").read_text())
    assert doc["scenario"]["vertical_safe_distance_m"] == 15.0
    assert doc["verification"]["min_normalised_separation"] >= 1.0
    assert main(["verify", str(out / "segments.csv"), "--safe-distance", "5", "--vertical-safe-distance", "15"]) == 0
    assert main(["verify", str(out / "segments.csv"), "--safe-distance", "5", "--vertical-safe-distance", "40"]) == 1
