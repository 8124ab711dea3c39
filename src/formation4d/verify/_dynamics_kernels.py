"""numba kernel of :func:`.dynamics.check_dynamics` (imported only when numba is installed; compiled once, cached
on disk): every piece's largest speeds (where the speed is linear or constant in time), accelerations, jerk and
every breakpoint's velocity jump, in one pass over the pieces, shared between the cores.

No fast-math: each value is the numpy path's float64 expression, in its order (a norm as ``sqrt`` of the squares
summed x, y, z in order, as numpy's reduction sums them; ``6 c3 h`` as ``(6 c3) h``), so the arrays are the
numpy path's bit for bit. Pieces whose speed is quadratic in time (real roots of a cubic: LAPACK's eigenvalues)
are left to the numpy path. What it saves is numpy's temporaries over (N K, 3) arrays: 0.4 s CPU at 16,000 UAVs
and 32 pieces (``16000:479:11``) in ~0.02 s."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = ["piece_extremes"]


@njit(cache=True, nogil=True, parallel=True)
def piece_extremes(coeffs, h_s):
    """Per (UAV, piece) row of ``coeffs`` (N, K, 4, 3) with durations ``h_s`` (K,): ``(vh, vh_at, vz, vz_at, ah,
    az, jerk, jumps, curved_h, curved_z)`` as :func:`.dynamics.check_dynamics` computes them (rows UAV-major,
    ``jumps`` (N, K + 1)); ``curved_h``, ``curved_z`` flag the rows whose speed is quadratic in time (a nonzero
    jerk along those axes), where ``vh``/``vz`` and their instants are left 0 for the numpy path."""
    n, k_n = coeffs.shape[0], coeffs.shape[1]
    rows = n * k_n
    vh, vh_at = np.zeros(rows), np.zeros(rows)
    vz, vz_at = np.zeros(rows), np.zeros(rows)
    ah, az, jerk = np.zeros(rows), np.zeros(rows), np.zeros(rows)
    curved_h = np.zeros(rows, dtype=np.bool_)
    curved_z = np.zeros(rows, dtype=np.bool_)
    jumps = np.zeros((n, k_n + 1))
    for i in prange(n):
        for k in range(k_n):
            m = i * k_n + k
            h = h_s[k]
            c1x, c1y, c1z = coeffs[i, k, 1, 0], coeffs[i, k, 1, 1], coeffs[i, k, 1, 2]
            c2x, c2y, c2z = coeffs[i, k, 2, 0], coeffs[i, k, 2, 1], coeffs[i, k, 2, 2]
            c3x, c3y, c3z = coeffs[i, k, 3, 0], coeffs[i, k, 3, 1], coeffs[i, k, 3, 2]
            # velocity v0 + v1 tau + v2 tau^2: v0 = c1, v1 = 2 c2, v2 = 3 c3
            v1x, v1y, v1z = 2 * c2x, 2 * c2y, 2 * c2z
            v2x, v2y, v2z = 3 * c3x, 3 * c3y, 3 * c3z
            if v2x != 0 or v2y != 0:
                curved_h[m] = True
            elif c1x != 0 or c1y != 0 or v1x != 0 or v1y != 0:
                start = math.sqrt(c1x * c1x + c1y * c1y)
                ex, ey = c1x + v1x * h, c1y + v1y * h
                end = math.sqrt(ex * ex + ey * ey)
                vh[m] = max(start, end)
                vh_at[m] = h if end > start else 0.0
            if v2z != 0:
                curved_z[m] = True
            elif c1z != 0 or v1z != 0:
                start = math.sqrt(c1z * c1z)
                ez = c1z + v1z * h
                end = math.sqrt(ez * ez)
                vz[m] = max(start, end)
                vz_at[m] = h if end > start else 0.0
            # acceleration 2 c2 + 6 c3 tau, linear: its ends
            bx, by, bz = v1x + (6 * c3x) * h, v1y + (6 * c3y) * h, v1z + (6 * c3z) * h
            ah[m] = max(math.sqrt(v1x * v1x + v1y * v1y), math.sqrt(bx * bx + by * by))
            az[m] = max(abs(v1z), abs(bz))
            jx, jy, jz = 6 * c3x, 6 * c3y, 6 * c3z
            jerk[m] = math.sqrt((jx * jx + jy * jy) + jz * jz)
        for k in range(k_n + 1):  # the velocity from the right minus from the left (at rest outside)
            dx, dy, dz = 0.0, 0.0, 0.0
            if k < k_n:
                dx, dy, dz = coeffs[i, k, 1, 0], coeffs[i, k, 1, 1], coeffs[i, k, 1, 2]
            if k > 0:
                hk = h_s[k - 1]
                hk2 = hk * hk
                lx = (coeffs[i, k - 1, 1, 0] + (2 * coeffs[i, k - 1, 2, 0]) * hk) + (3 * coeffs[i, k - 1, 3, 0]) * hk2
                ly = (coeffs[i, k - 1, 1, 1] + (2 * coeffs[i, k - 1, 2, 1]) * hk) + (3 * coeffs[i, k - 1, 3, 1]) * hk2
                lz = (coeffs[i, k - 1, 1, 2] + (2 * coeffs[i, k - 1, 2, 2]) * hk) + (3 * coeffs[i, k - 1, 3, 2]) * hk2
                dx, dy, dz = dx - lx, dy - ly, dz - lz
            jumps[i, k] = math.sqrt((dx * dx + dy * dy) + dz * dz)
    return vh, vh_at, vz, vz_at, ah, az, jerk, jumps, curved_h, curved_z
