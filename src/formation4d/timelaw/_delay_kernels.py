"""numba kernel of :func:`.clearance._delay_choice` (imported only when numba is installed; compiled once, cached
on disk): the first delay step after which one UAV keeps its distance from its partner at every lag, without the
(E, L, G, 3) temporary of every delay against every lag.

No fast-math: each distance is the numpy expression's float64 operations in its order (the difference, its
squares summed x, y, z in order as numpy's reduction sums them, ``sqrt``), compared with the same ``need`` -- so the
step chosen is the numpy path's bit for bit; the search only stops early (at the first step that clears, and inside
a step at the first sample closer than ``need``), which changes no comparison."""

from __future__ import annotations

import math

from numba import njit

__all__ = ["first_clear_step"]


@njit(cache=True, nogil=True)
def first_clear_step(xu, xv, base_u, base_v, steps, lags, need):
    """The first index e into ``steps`` for which ``|xu[c(g - base_u - steps[e])] - xv[c(g - base_v - lag)]| >=
    need`` at every grid instant g and every lag of ``lags`` (c: clipped to the grid, ``xu``, ``xv`` (G, 3) the
    two UAVs' sampled positions); -1 when there is none."""
    G = xu.shape[0]
    for e in range(steps.shape[0]):
        ok = True
        for li in range(lags.shape[0]):
            for g in range(G):
                a = g - base_u - steps[e]
                a = 0 if a < 0 else (G - 1 if a > G - 1 else a)
                b = g - base_v - lags[li]
                b = 0 if b < 0 else (G - 1 if b > G - 1 else b)
                sq = 0.0
                for d in range(3):
                    x = xu[a, d] - xv[b, d]
                    sq += x * x
                if not math.sqrt(sq) >= need:  # NaN too: numpy's min is NaN there, which fails
                    ok = False
                    break
            if not ok:
                break
        if ok:
            return e
    return -1
