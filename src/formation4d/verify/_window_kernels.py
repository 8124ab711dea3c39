"""numba kernel of :func:`.envelope.reachable_polylines` (imported only when numba is installed; compiled once,
cached on disk): per item the corners of its UAV inside its window, found by a binary search in that UAV's own
slice of the corner table -- instead of a Python loop over the distinct UAVs of the items (``np.unique``, a
``searchsorted`` per UAV), which the departure search (:mod:`formation4d.timelaw.departures`) paid on every one
of its many small batches.

Integer results only, the same as ``np.searchsorted``'s (``side="right"``: the first corner > lo; ``"left"``: the
first >= hi; a NaN key past every corner, as numpy sorts NaN last), so the polylines are the numpy path's bit for
bit."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["window_corners"]


@njit(cache=True, nogil=True)
def window_corners(corners_s, ptr, uav, lo_s, hi_s):
    """``(first, count)`` (P,): per item p the index into ``corners_s`` of UAV ``uav[p]``'s first corner after
    ``lo_s[p]`` and how many of its corners lie before ``hi_s[p]`` from there (0 when none)."""
    P = uav.shape[0]
    first = np.empty(P, np.int64)
    count = np.empty(P, np.int64)
    for p in range(P):
        a0 = ptr[uav[p]]
        b0 = ptr[uav[p] + 1]
        x = lo_s[p]
        a, b = a0, b0  # the first index with corners_s > x (side="right")
        while a < b:
            m = (a + b) >> 1
            if corners_s[m] <= x:
                a = m + 1
            else:
                b = m
        f = a
        y = hi_s[p]
        a, b = a0, b0  # the first index with corners_s >= y (side="left"); NaN: none
        while a < b:
            m = (a + b) >> 1
            if corners_s[m] < y:
                a = m + 1
            else:
                b = m
        if y != y:  # NaN: past every corner
            a = b0
        if x != x:
            f = b0
        first[p] = f
        count[p] = max(a - f, 0)
    return first, count
