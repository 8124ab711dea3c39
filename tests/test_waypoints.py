"""Per-UAV waypoints and corners taken for the whole fleet at once are each UAV's taken alone."""

from __future__ import annotations

import importlib

import numpy as np

from formation4d import timeline


def _fleet(rng, n=700, k=12):
    t = np.sort(rng.uniform(0, 100, k))
    t[4] = t[3]  # a 0 s hold: a repeated instant
    steps = rng.normal(size=(n, k, 3)) * (rng.uniform(size=(n, k, 1)) < 0.5)  # hovers between moves
    p = np.cumsum(steps, axis=1)
    p[::2, 6] = 0.5 * (p[::2, 5] + p[::2, 7])  # on one straight leg at half the time: dropped unless kept
    t[6] = 0.5 * (t[5] + t[7])
    return t, p


def test_uav_waypoints_for_the_fleet_are_each_uavs_alone(rng, monkeypatch):
    monkeypatch.setattr(timeline, "_BLOCK", 64)  # several blocks, one of them partial
    t, p = _fleet(rng)
    for keep in ((), (t[2], t[6])):
        got = timeline.uav_waypoints(t, p, keep)
        dropped = 0
        for i in range(len(p)):
            want_t, want_p = timeline.uav_waypoints(t, p[i : i + 1], keep)[0]
            assert np.array_equal(got[i][0], want_t) and np.array_equal(got[i][1], want_p)
            dropped += len(t) - len(want_t)
        assert dropped > 1000 if not keep else dropped > 300


def test_corners_for_the_fleet_are_each_uavs_alone(rng):
    plan = importlib.import_module("formation4d.plan")
    t, p = _fleet(rng)
    got = plan._corners(t, p, (t[2],))
    hovers = 0
    for i in range(len(p)):
        want_t, want_p = plan._corners(t, p[i : i + 1], (t[2],))[0]
        assert np.array_equal(got[i][0], want_t) and np.array_equal(got[i][1], want_p)
        hovers += len(t) - len(want_t)
        assert t[2] in want_t
    assert hovers > 500
