"""The relay grid (avoidance/relay.py): an air-to-air stage with no layering, no wave ordering and no offsets
(a jittered cubic lattice to an upright plane) flown as two layered sub-stages through a flat grid, instead of one
UAV at a time; checked by the exact verifier, by dense sampling, and through the whole planner."""

from __future__ import annotations

import numpy as np
import pytest

import formation4d as f4d
from formation4d.assignment import assign
from formation4d.avoidance import relay as relay_mod
from formation4d.avoidance.layers import altitude
from formation4d.avoidance.relay import RELAY_SPACING, relay_spots
from formation4d.settings import Limits


def _lattice_to_plane():
    """A 4 x 4 x 4 lattice 2 m apart (jitter 0.2 m) 20 m up, to an upright 8 x 8 plane 2 m apart (y = 0): the
    columns of the lattice must invert in the plane."""
    rng = np.random.default_rng(1)
    g = np.array(np.meshgrid(*[np.arange(4)] * 3, indexing="ij")).reshape(3, -1).T.astype(float)
    starts = (g + rng.uniform(-0.1, 0.1, g.shape)) * 2.0 + [0.0, 0.0, 20.0]
    k = np.arange(64)
    goals = np.stack([(k % 8) * 2.0 - 7.0, np.zeros(64), 20.0 + (k // 8) * 2.0], axis=1)
    return starts, goals


D_SAFE = 1.664  # the closest pair of the two formations (the lattice's), floored to the mm
LIM = Limits(D_SAFE)


def _sampled_min(m, per_interval=40):
    """Minimum pairwise distance of the emitted motion (straight lines between grid instants), densely sampled."""
    pos = m.positions_m
    f = np.linspace(0.0, 1.0, per_interval)
    i, j = np.triu_indices(len(pos), 1)
    best = np.inf
    for k in range(pos.shape[1] - 1):
        p = pos[:, k, None] + f[None, :, None] * (pos[:, k + 1, None] - pos[:, k, None])
        best = min(best, float(np.linalg.norm(p[i] - p[j], axis=2).min()))
    return best


def test_relay_spots_are_a_flat_grid_below_both_formations():
    starts, goals = _lattice_to_plane()
    spots = relay_spots(starts, goals, LIM)
    assert spots[:, 2] == pytest.approx(np.full(64, min(starts[:, 2].min(), goals[:, 2].min()) - LIM.layer_height_m))
    d = np.linalg.norm(spots[:, None] - spots[None], axis=2) + np.eye(64) * 1e9
    assert d.min() == pytest.approx(RELAY_SPACING * D_SAFE)
    assert len(np.unique(np.round(spots, 9), axis=0)) == 64


def test_the_default_chain_flies_the_relay_and_it_is_exact():
    """No layering, no wave ordering, no offsets, no staggering: the stage used to fall to one UAV at a time."""
    starts, goals = _lattice_to_plane()
    goals = goals[np.asarray(assign(starts, goals, "distance").slot_of_uav)]
    m = altitude(starts, goals, LIM)
    why = m.notes[-1]
    assert m.strategy == "relay" and why.endswith("used relay")
    for msg in (
        "layers: no layering within 64 layers",
        "waves: no order of a conflicting cluster of 16 UAV(s)",
        "offsets: no shift of up to 3.328 m",
        "stagger: gave up after 2000 exact pair tests",
    ):
        assert msg in why
    assert m.notes[0] == "relay grid below both formations: to the grid 4.53 s (altitude), from it 6.32 s (altitude)"
    # to the grid: one layer (26 UAVs lifted); from it: straight lines; 10.85 s, not 64 UAVs one after another
    assert m.duration_s == pytest.approx(10.853186875897919, abs=1e-9) and m.rising.max() == 1
    assert m.positions_m[:, 0] == pytest.approx(starts) and m.positions_m[:, -1] == pytest.approx(goals)
    rep = f4d.verify([(m.times_s, m.positions_m[i]) for i in range(64)], safe_distance_m=D_SAFE)
    sampled = _sampled_min(m)
    assert rep.ok and sampled >= D_SAFE - 1e-6
    assert rep.separation.min_distance_m == pytest.approx(sampled, abs=5e-3)


def test_the_planner_verifies_a_relay_stage_within_a_few_times_its_bound():
    starts, goals = _lattice_to_plane()
    pl = f4d.plan([starts, goals], D_SAFE, cost="distance")
    (st,) = pl.stages
    assert st.motion.strategy == "relay"
    assert pl.report.ok and pl.report.separation.min_distance_m >= D_SAFE - 1e-9
    # flown (smooth time law): 16.05 s against a 4.44 s bound (a 64-UAV stage: the relay's climbs dominate)
    assert st.end_time_s - st.start_time_s <= 4.0 * st.bound.bound_s


def test_offsets_fail_on_the_conflict_core_before_the_wide_broad_phase(monkeypatch):
    """The lattice's inverting columns have no shifts: offsets fail on the UAVs in straight-line conflict alone,
    without the broad phase at d_safe + 4 dh over the whole fleet, and (their rows read as the greedy asks)
    without one over those UAVs either."""
    import importlib

    lay = importlib.import_module("formation4d.avoidance.layers")
    starts, goals = _lattice_to_plane()
    goals = goals[np.asarray(assign(starts, goals, "distance").slot_of_uav)]
    calls = []
    real = lay.moving_pairs_within
    monkeypatch.setattr(lay, "moving_pairs_within", lambda a, b, r: calls.append((len(a), r)) or real(a, b, r))
    with pytest.raises(f4d.UnsafePlanError, match=r"^offsets: no shift of up to 3.328 m keeps every pair"):
        lay.offsets(starts, goals, LIM)
    assert calls == [(64, D_SAFE)]


def test_stretched_midpoints_take_the_grids_spread_and_centre_axis_by_axis():
    rng = np.random.default_rng(3)
    mid = rng.normal([5.0, -2.0], [40.0, 3.0], (500, 2))
    grid = rng.uniform(-60.0, 60.0, (500, 2))
    out = relay_mod.stretched_midpoints(mid, grid, 2.0)
    assert out.mean(axis=0) == pytest.approx(grid.mean(axis=0))
    assert out.std(axis=0) == pytest.approx(grid.std(axis=0))
    # the order along each axis is kept (a positive stretch per axis)
    assert (np.argsort(out[:, 0]) == np.argsort(mid[:, 0])).all()
    flat = mid.copy()
    flat[:, 1] = 7.0  # no spread along y (formations in one vertical plane): that axis is only moved, not stretched
    out = relay_mod.stretched_midpoints(flat, grid, 2.0)
    assert out[:, 1] == pytest.approx(np.full(500, grid[:, 1].mean()))


def test_stretched_spots_keep_the_moves_in_order_and_their_relay_is_exact(monkeypatch):
    """Above ``SPOT_CHOICES_N`` only the stretched spots are flown: here forced on the 64-UAV stage. The spots
    are a squared-distance optimum of the stretched midpoints (the dense solver's cost), so no two UAVs' spots
    are in the opposite order of their stretched midpoints, and the stage is exact."""
    from scipy.optimize import linear_sum_assignment

    starts, goals = _lattice_to_plane()
    goals = goals[np.asarray(assign(starts, goals, "distance").slot_of_uav)]
    spots = relay_spots(starts, goals, LIM, stretch=True)
    grid = np.unique(np.round(spots[:, :2], 9), axis=0)
    mid = relay_mod.stretched_midpoints(0.5 * (starts + goals)[:, :2], grid, D_SAFE)
    cost = ((mid[:, None] - grid[None]) ** 2).sum(axis=2)
    r, c = linear_sum_assignment(cost)
    got = ((mid - spots[:, :2]) ** 2).sum()
    assert got == pytest.approx(cost[r, c].sum(), rel=1e-12)
    dm, dg = mid[:, None] - mid[None], spots[:, None, :2] - spots[None, :, :2]
    assert (np.einsum("ijk,ijk->ij", dm, dg) >= -1e-9).all()
    monkeypatch.setattr(relay_mod, "SPOT_CHOICES_N", 0)
    m = altitude(starts, goals, LIM)
    assert m.strategy == "relay" and m.notes[0].startswith("relay grid below both formations (midpoints stretched)")
    assert m.duration_s == pytest.approx(13.51, abs=0.01)  # against 10.85 s with the plain spots (below)
    rep = f4d.verify([(m.times_s, m.positions_m[i]) for i in range(64)], safe_distance_m=D_SAFE)
    assert rep.ok and _sampled_min(m) >= D_SAFE - 1e-6


def test_a_small_fleet_flies_the_shorter_of_the_plain_and_the_stretched_spots(monkeypatch):
    starts, goals = _lattice_to_plane()
    goals = goals[np.asarray(assign(starts, goals, "distance").slot_of_uav)]
    seen = []
    real = relay_mod.relay_spots
    monkeypatch.setattr(relay_mod, "relay_spots", lambda *a: seen.append(a[4]) or real(*a))
    m = altitude(starts, goals, LIM)
    assert seen == [False, True]  # the relay below both formations, plain spots then stretched
    assert m.duration_s == pytest.approx(10.853186875897919, abs=1e-9)  # the plain spots', as before
