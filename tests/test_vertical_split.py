"""The vertical split (avoidance/relay.py ``vertical_split``): a stage from a level formation to one standing in a
tall column, which has no layering, flown as a vertical leg and a level leg; checked against the layer model's
own figures, the exact verifier and dense sampling, through the default chain and through the whole planner."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

import formation4d as f4d
from formation4d.assignment import assign
from formation4d.avoidance.base import BroadPhases, offset_clearance
from formation4d.avoidance.ground import ground_legs, with_ground_legs
from formation4d.avoidance.relay import column_spots, vertical_split
from formation4d.avoidance.waves import waves
from formation4d.settings import Limits

lay = importlib.import_module("formation4d.avoidance.layers")
LIM = Limits(2.0)
N = 70


def _line_to_column():
    """70 UAVs on the ground in a line 2.1 m apart, to a column of slots 3.4 m apart (20-254.6 m up), leaning 1 cm
    a slot so the squared assignment is the identity: start k (x = 2.1 k) to slot k (the k-th from the bottom),
    as the ground grid of 16000:149:10 feeds the columns of its upright text."""
    k = np.arange(N)
    starts = np.stack([k * 2.1, np.zeros(N), np.zeros(N)], axis=1)
    goals = np.stack([60.0 + 0.01 * k, np.full(N, 10.0), 20.0 + 3.4 * k], axis=1)
    return starts, goals


def _sampled_min(m, per_interval=200):
    pos = m.positions_m
    f = np.linspace(0.0, 1.0, per_interval)
    i, j = np.triu_indices(len(pos), 1)
    best = np.inf
    for k in range(pos.shape[1] - 1):
        p = pos[:, k, None] + f[None, :, None] * (pos[:, k + 1, None] - pos[:, k, None])
        best = min(best, float(np.linalg.norm(p[i] - p[j], axis=2).min()))
    return best


def test_each_slot_of_the_column_needs_one_layer_more_than_the_one_below():
    """Why layers fail: neighbours k, k + 1 converge to 1.79 m at one layer, and with the lower slot's UAV
    higher it descends through the other; only the upper one a layer higher is clear -- 70 slots, 70 layers."""
    starts, goals = _line_to_column()
    assert np.array_equal(np.asarray(assign(starts, goals, "squared").slot_of_uav), np.arange(N))
    A, B = starts[0] - starts[1], goals[0] - goals[1]  # UAV 0 (lower slot) relative to UAV 1
    clear = [float(offset_clearance(A[None], B[None], np.array([[0.0, 0.0, dl * 2.0]]))[0]) for dl in (-1, 0, 1)]
    # at one layer: the distance of the origin to the line A -> B, |A x B| / |B - A| (its foot inside the segment)
    assert clear[1] == pytest.approx(2.1 * 3.4 / np.hypot(2.09, 3.4), abs=1e-12) and clear[2] < 2.0 <= clear[0]
    with pytest.raises(f4d.UnsafePlanError, match="^layers: no layering within 64 layers keeps every pair 2 m"):
        lay.layers(starts, goals, LIM)


def test_the_default_chain_splits_the_stage_and_it_is_exact():
    starts, goals = _line_to_column()
    m = lay.altitude(starts, goals, LIM)
    assert m.strategy == "vertical-first"
    assert m.notes[0] == "vertical first: 101.84 s (altitude), then 16.96 s (altitude)"
    # a small fleet: the waves, which plan it too, were compared (272.88 s, 70 UAVs mostly one after another)
    assert m.notes[-1].endswith("waves 272.88 s, vertical split 118.80 s; used vertical-first")
    # the climb to the top slot at 2.5 m/s (254.6 m), then the longest level move at 5 m/s (84.8 m)
    assert m.duration_s == pytest.approx(254.6 / 2.5 + np.hypot(144.9 - 60.69, 10.0) / 5.0, abs=1e-9)
    assert m.phase_breaks == (0, 1, 2) and m.times_s[1] == pytest.approx(101.84)
    assert m.positions_m[:, 1] == pytest.approx(column_spots(starts, goals, True))
    assert m.positions_m[:, 0] == pytest.approx(starts) and m.positions_m[:, -1] == pytest.approx(goals)
    rep = f4d.verify([(m.times_s, m.positions_m[i]) for i in range(N)], safe_distance_m=2.0)
    sampled = _sampled_min(m)
    assert rep.ok and rep.separation.min_distance_m == pytest.approx(2.1, abs=1e-9)
    assert sampled == pytest.approx(2.1, abs=1e-6)


def test_the_split_s_vertical_leg_is_one_phase_with_the_take_off():
    """From 2.5 m up the vertical leg climbs on to the slots' heights: with the take-off it is one phase, straight
    up from the ground to each slot's height, without a stop at 2.5 m (ground.with_ground_legs)."""
    starts, goals = _line_to_column()
    g = ground_legs(starts, goals, 0.0, 1.0, True, False)
    m = with_ground_legs(lambda s, e, lim: vertical_split(s, e, lim, (lay.layers,)), starts, goals, LIM, g)
    assert m.strategy == "vertical-first" and m.notes[-1].endswith("one phase with the take-off)")
    top = int(np.unique(m.phase_breaks)[1])  # the first phase's end
    assert np.array_equal(m.positions_m[:, top], np.column_stack([starts[:, :2], goals[:, 2]]))
    assert np.all(np.diff(m.positions_m[:, : top + 1, 2], axis=1) >= 0)
    assert np.array_equal(m.positions_m[:, : top + 1, :2], np.broadcast_to(starts[:, None, :2], (N, top + 1, 2)))


def test_the_planner_plans_the_stage_once_from_the_take_off_height():
    """The planner asks the method once, from 2.5 m up, where offsets exist (from the ground, at no height to
    spare below, they did not: 68 UAVs shifted by up to 4 m): the stage flies 108.9 s, not the 121.7 s of the
    split from the ground; straight up first, verified."""
    starts, goals = _line_to_column()
    pl = f4d.plan([starts, goals], 2.0, cost="squared")
    (st,) = pl.stages
    assert st.motion.strategy == "offsets" and pl.report.ok
    assert st.duration_s == pytest.approx(108.945, abs=1e-3)
    assert pl.report.separation.min_distance_m >= 2.0
    assert st.motion.notes[-1] == "take-off: 70 UAV(s) climb straight up first, to 2.5 m above the ground"


def test_a_split_whose_spots_are_not_a_safe_formation_is_not_tried():
    """Vertical first would bring UAVs 0 and 1 within 0.71 m (starts 0.5 m apart horizontally, slots 0.5 m apart in
    height), vertical last UAVs 1 and 2 within 0.54 m: neither split is tried (no leg is planned); the slots
    are the flatter formation (3.0 m against 3.2 m of height), so vertical last is looked at first."""
    starts = np.array([[0.0, 0.0, 10.0], [0.5, 0.0, 13.0], [3.0, 0.0, 13.2]])
    goals = np.array([[20.0, 0.0, 30.0], [25.0, 0.0, 30.5], [25.5, 0.0, 33.0]])
    with pytest.raises(f4d.UnsafePlanError) as err:
        vertical_split(starts, goals, LIM, ())
    assert str(err.value) == (
        "vertical split: vertical last: its spots are closer than 2 m; vertical first: its spots are closer than 2 m"
    )


def test_waves_read_the_horizontal_pairs_the_layers_found(monkeypatch):
    """The broad phases of one stage are found once (BroadPhases): given the horizontal pairs, waves plan the
    same motion without a broad phase or a row of their own."""
    base = importlib.import_module("formation4d.avoidance.base")
    wv = importlib.import_module("formation4d.avoidance.waves")
    starts, goals = _line_to_column()
    alone = waves(starts, goals, LIM)
    broad = BroadPhases(starts, goals)
    broad.pairs(2, 2.0 + 1e-6), broad.pairs(3, 2.0)
    calls = []
    monkeypatch.setattr(base, "moving_pairs_within", lambda *a: calls.append(a) or None)
    monkeypatch.setattr(wv, "moving_pairs_within", lambda *a: calls.append(a) or None)
    monkeypatch.setattr(base, "closest_approach", lambda *a: calls.append("a row read alone") or None)
    shared = waves(starts, goals, LIM, broad)
    assert calls == []
    assert np.array_equal(shared.positions_m, alone.positions_m) and np.array_equal(shared.times_s, alone.times_s)
    # every pair: the slots stand 1 cm a slot apart horizontally, so every pair's horizontal tracks meet
    assert shared.notes[0].startswith(f"layers in waves: {N * (N - 1) // 2} candidate pair(s) from the horizontal")
