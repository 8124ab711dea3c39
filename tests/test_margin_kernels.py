"""The numba kernels of the timing margin's search give the numpy paths' results exactly: the corners of each
window (:func:`formation4d.verify.envelope.reachable_polylines`) and a delay's first clearing step
(:func:`formation4d.timelaw.clearance._delay_choice`)."""

import numpy as np
import pytest

pytest.importorskip("numba")

from formation4d.timelaw._delay_kernels import first_clear_step  # noqa: E402
from formation4d.verify import envelope as E  # noqa: E402
from formation4d.verify._window_kernels import window_corners  # noqa: E402


def test_window_corners_match_searchsorted():
    rng = np.random.default_rng(0)
    for trial in range(200):
        n = int(rng.integers(1, 30))
        counts = rng.integers(0, 8, size=n)
        ptr = np.zeros(n + 1, np.int64)
        ptr[1:] = np.cumsum(counts)
        cs = np.concatenate([np.sort(rng.uniform(0, 10, c)) for c in counts])
        if trial % 3 == 0:  # ties with the keys
            cs = np.round(cs)
        P = int(rng.integers(1, 50))
        uav = rng.integers(0, n, P)
        lo = rng.uniform(-1, 11, P)
        hi = lo + rng.uniform(0, 5, P)
        if trial % 3 == 0:
            lo, hi = np.round(lo), np.round(hi)
        if trial % 7 == 0:
            lo[0], hi[-1], lo[-1], hi[0] = np.nan, np.nan, -np.inf, np.inf
        first, count = np.empty(P, np.int64), np.empty(P, np.int64)
        for u, idx in E._by_uav(uav):
            c = cs[ptr[u] : ptr[u + 1]]
            f, g = np.searchsorted(c, lo[idx], side="right"), np.searchsorted(c, hi[idx], side="left")
            first[idx], count[idx] = ptr[u] + f, np.maximum(g - f, 0)
        got_first, got_count = window_corners(cs.astype(float), ptr, uav, lo, hi)
        assert (got_first == first).all() and (got_count == count).all()


def test_first_clear_step_matches_numpy():
    rng = np.random.default_rng(1)
    g = 8
    lags = np.arange(-g, g + 1)
    for trial in range(300):
        G = int(rng.integers(5, 60))
        xu = rng.normal(size=(G, 3)) * rng.uniform(1, 5)
        xv = rng.normal(size=(G, 3)) * rng.uniform(1, 5) + rng.uniform(0, 6)
        if trial % 4 == 0:
            xv = xu + rng.normal(size=(G, 3)) * 0.01
        steps = np.arange(1, int(rng.integers(2, 40)))
        ar = np.arange(G)
        bu, bv = int(rng.integers(0, 3)), int(rng.integers(0, 3))
        pv = xv[np.clip(ar[None, :] - bv - lags[:, None], 0, G - 1)]
        mine = xu[np.clip(ar[None, :] - bu - steps[:, None], 0, G - 1)]
        dist = np.linalg.norm(mine[:, None] - pv[None], axis=3).min(axis=(1, 2))
        need = float(dist[len(dist) // 2]) if trial % 5 == 0 else float(rng.uniform(0.5, 4))  # exactly at a distance
        ok = np.flatnonzero(dist >= need)
        assert first_clear_step(xu, xv, bu, bv, steps, lags, need) == (int(ok[0]) if len(ok) else -1)
