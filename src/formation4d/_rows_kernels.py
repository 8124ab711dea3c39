"""numba kernel of :func:`.trajectory.sample_rows` (imported only when numba is installed; compiled once, cached
on disk): every UAV's samples and which of them :func:`.timeline.uav_waypoints` keeps, in one pass per UAV, the
UAVs shared between the cores.

No fast-math: each position is :func:`.trajectory._horner`'s float64 expression (``acc * tau + c_d`` from the
cubic term down) and each test :func:`.timeline.uav_waypoints`' (the straight-line prediction, the norm as
``sqrt`` of the squares summed x, y, z in order), so the rows are the numpy path's bit for bit. What it saves
is numpy's (N, M, 3) temporaries: the Horner per piece, its scatter into the samples, the prediction and its
norm, the boolean indexing of every UAV's rows (0.6-0.9 s CPU of 1.1 s at 16,000 UAVs, ``16000:479:11``),
and the samples' array itself (N x M x 24 bytes: 230 MB at 16,000 UAVs and 600 samples)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = ["sampled_rows"]


@njit(cache=True, nogil=True, inline="always")
def _positions(coeffs, i, piece, tau, out):
    """UAV ``i``'s positions at the samples into ``out`` (M, 3): :func:`.trajectory._horner`'s expression."""
    for q in range(len(piece)):
        k, t = piece[q], tau[q]
        for c in range(3):
            acc = 0.0
            for d in range(3, -1, -1):
                acc = acc * t + coeffs[i, k, d, c]
            out[q, c] = acc


@njit(cache=True, nogil=True, parallel=True)
def sampled_rows(coeffs, piece, tau, frac, forced, times_s, tol_m):
    """Every UAV's rows as ``(offset (N + 1,), t_s (R,), xyz_m (R, 3))``, UAV i's rows from ``offset[i]`` to
    ``offset[i + 1]``: its positions at the M samples ``times_s`` (``piece`` (M,) the piece of each, ``tau`` (M,)
    its local time; ``coeffs`` (N, K, 4, 3) a trajectory's), the first and last always, an inner one where it
    is not within ``tol_m`` of the straight, constant-speed line through its neighbours (``frac`` (M - 2,) its
    fraction of the time between them) or where ``forced`` (M - 2,). Two passes over the UAVs (which samples,
    then the rows), so no (N, M, 3) array of samples is ever held."""
    n = coeffs.shape[0]
    m = len(piece)
    keep = np.ones((n, m), dtype=np.bool_)
    count = np.zeros(n, dtype=np.int64)
    for i in prange(n):
        pos = np.empty((m, 3))
        _positions(coeffs, i, piece, tau, pos)
        kept = 2
        for q in range(1, m - 1):
            sq = 0.0
            for c in range(3):
                predicted = pos[q - 1, c] + frac[q - 1] * (pos[q + 1, c] - pos[q - 1, c])
                e = predicted - pos[q, c]
                sq += e * e
            keep[i, q] = not (math.sqrt(sq) <= tol_m) or forced[q - 1]
            kept += keep[i, q]
        count[i] = kept
    offset = np.zeros(n + 1, dtype=np.int64)
    offset[1:] = np.cumsum(count)
    t_out = np.empty(offset[n])
    xyz = np.empty((offset[n], 3))
    for i in prange(n):
        pos = np.empty((m, 3))
        _positions(coeffs, i, piece, tau, pos)
        r = offset[i]
        for q in range(m):
            if keep[i, q]:
                t_out[r] = times_s[q]
                for c in range(3):
                    xyz[r, c] = pos[q, c]
                r += 1
    return offset, t_out, xyz
