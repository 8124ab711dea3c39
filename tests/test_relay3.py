"""The relay stage's speed-ups with the same plans (branch ``relay3``): a lazy broad phase's row read by one
compiled call (``base.compiled_row``, the numpy row bit for bit) and the relay's two legs planned at once
(``relay._both_legs``, the same legs as one after the other)."""

from __future__ import annotations

import numpy as np
import pytest

from formation4d.assignment import assign
from formation4d.assignment.scan import have_numba
from formation4d.avoidance import base
from formation4d.avoidance import relay as relay_mod
from formation4d.avoidance.layers import _Rows, altitude, layers
from formation4d.avoidance.waves import waves
from formation4d.errors import UnsafePlanError
from formation4d.geometry import closest_approach
from formation4d.settings import Limits

needs_numba = pytest.mark.skipif(not have_numba(), reason="the compiled row needs numba")


def _numpy_row(rows, i, r_box, radius):
    """The row as the numpy code reads it: the box test, then the closest approach below ``radius``."""
    j = base.box_row(rows.lo, rows.hi, i, r_box)
    first, second = np.minimum(j, i), np.maximum(j, i)
    pad = np.zeros((len(j), rows.a.shape[1]))
    dist, _ = closest_approach(rows.a[first] - rows.a[second], rows.b[first] - rows.b[second], pad, pad)
    return j[dist < radius]


def _moves(seed, n, dim, spread_m=30.0, move_m=20.0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.0, spread_m, (n, dim))
    b = a + rng.normal(0.0, move_m, (n, dim))
    still = rng.random(n) < 0.1  # some UAVs do not move (dd = 0 for a pair of them)
    b[still] = a[still]
    a[: n // 10] = np.round(a[: n // 10])  # pairs exactly at a lattice spacing: distances on the threshold
    b[: n // 10] = a[: n // 10] + np.round(b[: n // 10] - a[: n // 10])
    return a, b


@needs_numba
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("dim", [2, 3])
def test_the_compiled_row_is_the_numpy_row(seed, dim):
    """Every row of random motions (still UAVs, pairs exactly one radius apart on a lattice) is the numpy row,
    for the radii and box margins both readers use."""
    a, b = _moves(seed, 300, dim)
    radius = 2.0
    for rows, r_box, cut in (
        (base.LazyRows(a, b, radius), radius * (1 + 1e-9) + 1e-9, radius),
        (base.LazyRows(a, b, 1.0), 1.0 * (1 + 1e-9) + 1e-9, 1.0),
    ):
        for i in range(len(a)):
            assert np.array_equal(base.compiled_row(rows, i, r_box, cut), _numpy_row(rows, i, r_box, cut))
    if dim == 3:
        starts, goals = a, b
        rows = _Rows(starts, goals, radius)
        r = rows.radius_m + 1e-9
        for i in range(len(a)):
            assert np.array_equal(base.compiled_row(rows, i, r, r), _numpy_row(rows, i, r, r))


def _lattice_to_plane():
    """tests/test_relay.py's stage: a jittered 4 x 4 x 4 lattice to an upright 8 x 8 plane (the relay flies it)."""
    rng = np.random.default_rng(1)
    g = np.array(np.meshgrid(*[np.arange(4)] * 3, indexing="ij")).reshape(3, -1).T.astype(float)
    starts = (g + rng.uniform(-0.1, 0.1, g.shape)) * 2.0 + [0.0, 0.0, 20.0]
    k = np.arange(64)
    goals = np.stack([(k % 8) * 2.0 - 7.0, np.zeros(64), 20.0 + (k // 8) * 2.0], axis=1)
    return starts, goals[np.asarray(assign(starts, goals, "distance").slot_of_uav)]


def test_the_legs_planned_at_once_are_the_legs_one_after_the_other(monkeypatch):
    """The relay with its legs in two threads flies the very motion it flies with them in turn."""
    starts, goals = _lattice_to_plane()
    lim = Limits(1.664)
    monkeypatch.setattr(relay_mod, "PARALLEL_LEGS_MIN_UAVS", 10**9)
    alone = altitude(starts, goals, lim)
    monkeypatch.setattr(relay_mod, "PARALLEL_LEGS_MIN_UAVS", 0)
    both = altitude(starts, goals, lim)
    assert alone.strategy == both.strategy == "relay"
    for field in ("times_s", "positions_m", "rising"):
        assert np.array_equal(getattr(alone, field), getattr(both, field))
    assert alone.notes == both.notes and alone.phase_breaks == both.phase_breaks


def test_a_failing_leg_fails_the_relay_as_before(monkeypatch):
    """A leg's error reaches the caller, the first leg's when both fail, after the second is done."""
    starts, goals = _lattice_to_plane()
    lim = Limits(1.664)
    spots = relay_mod.relay_spots(starts, goals, lim)
    calls = []

    def failing(name):
        def fn(s, g, limits):
            calls.append(name)
            raise UnsafePlanError(f"{name} fails")

        return fn

    monkeypatch.setattr(relay_mod, "PARALLEL_LEGS_MIN_UAVS", 0)
    with pytest.raises(UnsafePlanError, match="^first fails$"):
        relay_mod._both_legs(starts, spots, goals, lim, (failing("first"),))
    assert calls == ["first", "first"]  # both legs were tried

    def second_fails(s, g, limits):
        if s is spots:
            raise UnsafePlanError("the leg from the grid fails")
        return layers(s, g, limits)

    with pytest.raises(UnsafePlanError, match="from the grid"):
        relay_mod._both_legs(starts, spots, goals, lim, (second_fails,))
    a, b = relay_mod._both_legs(starts, spots, goals, lim, (layers, waves))
    assert a.positions_m[:, -1] == pytest.approx(spots) and b.positions_m[:, 0] == pytest.approx(spots)


@needs_numba
@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_cross_wave_neighbours_are_the_numpy_ones(seed, monkeypatch):
    """``waves._near`` compiled (``_kinetic_kernels.tracks_near``) gives the numpy UAVs, on motions with still UAVs
    and distances exactly on the threshold."""
    from formation4d.avoidance import waves as waves_mod

    a, b = _moves(seed, 300, 3)
    compiled = [waves_mod._near(i, a, b, 2.0) for i in range(len(a))]
    monkeypatch.setattr(waves_mod, "have_numba", lambda: False)
    for i in range(len(a)):
        assert np.array_equal(compiled[i], waves_mod._near(i, a, b, 2.0))
