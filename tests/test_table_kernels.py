"""The exact pair test compiled (avoidance/_table_kernels.py ``polyline_clearance``): the distance from the origin
to the layer polyline A -> A + H -> B + H -> B, bit for bit what numpy's point-to-segment distances give, on
random pairs of three magnitudes with the cases the greedies ask about (no lift, no transit, broadcast shapes)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from formation4d.avoidance.base import offset_clearance

base = importlib.import_module("formation4d.avoidance.base")
pytest.importorskip("numba")


def _numpy(A, B, H, monkeypatch):
    with monkeypatch.context() as m:
        m.setattr(base, "have_numba", lambda: False)
        return offset_clearance(A, B, H)


@pytest.mark.parametrize("scale_m", [1.0, 10.0, 300.0])
def test_the_compiled_exact_test_is_numpys_bit_for_bit(rng, monkeypatch, scale_m):
    n = 200_000
    A, B = rng.normal(size=(n, 3)) * scale_m, rng.normal(size=(n, 3)) * scale_m
    H = np.zeros((n, 3))
    H[:, 2] = rng.integers(-6, 7, n) * 1.697
    H[::7] = 0.0  # no lift
    B[::11] = A[::11]  # no transit: a zero-length segment
    A[::13] = 0.0  # a pair that starts together
    got = offset_clearance(A, B, H)
    assert got.shape == (n,) and np.array_equal(got, _numpy(A, B, H, monkeypatch))
    assert (got == 0.0).sum() >= n // 13


def test_the_compiled_exact_test_broadcasts_as_numpy_does(rng, monkeypatch):
    """The waves' call: one UAV's relative start and slot broadcast against (candidate layers, neighbours)."""
    A, B = rng.normal(size=(9, 3)) * 5.0, rng.normal(size=(9, 3)) * 5.0
    lift = np.zeros((4, 9, 3))
    lift[..., 2] = np.arange(4)[:, None] * 2.0
    got = offset_clearance(np.broadcast_to(A, lift.shape), np.broadcast_to(B, lift.shape), lift)
    assert got.shape == (4, 9) and np.array_equal(got, _numpy(np.broadcast_to(A, lift.shape), B, lift, monkeypatch))
    assert offset_clearance(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))).shape == (0,)
