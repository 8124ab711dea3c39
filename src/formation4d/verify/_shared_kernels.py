"""numba kernel of :func:`.polynomial._fit_run` (imported only when numba is installed; compiled once, cached on
disk): how far a piece's polynomials stray from their fitted shared form, without numpy's (N, 4, 3) temporaries.

No fast-math: the numpy expression's float64 operations in its order (the residual ``(c_0 - P) - S_0 D`` and
``c_m - S_m D``, its norm as ``sqrt`` of the squares summed x, y, z in order, the weighted sum over the degrees in
order, as numpy's reductions sum them), so the bound compared with ``SHARED_TOL_M`` is the numpy path's bit for
bit."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["fit_error"]


@njit(cache=True, nogil=True)
def fit_error(c, origin, s_row, direction, h_powers):
    """max over UAVs i of sum_m |c[i, m] - [m == 0] origin[i] - s_row[m] direction[i]| h_powers[m]: the largest
    distance, at any instant of the piece, between a UAV's polynomial ``c`` (N, 4, 3) and ``origin + S(tau)
    direction``, bounded term by term (``h_powers`` = h^m)."""
    n = c.shape[0]
    worst = -np.inf
    for i in range(n):
        total = 0.0
        for m in range(4):
            sq = 0.0
            for d in range(3):
                v = c[i, m, d] - origin[i, d] if m == 0 else c[i, m, d]
                e = v - s_row[m] * direction[i, d]
                sq += e * e
            term = math.sqrt(sq) * h_powers[m]
            total = term if m == 0 else total + term
        if total > worst:
            worst = total
    return worst
