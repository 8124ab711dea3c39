"""numba kernels of :func:`.base.layer_table`'s two closed-form bounds and of the exact test it falls back on,
:func:`.base.offset_clearance` (imported only when numba is installed; compiled once, cached on disk): one pass
over the (pair, candidate) table instead of a dozen (P, C) float temporaries, which were most of the layer
placement's time on ground <-> cloud stages at 16,000 UAVs; and one loop over the pairs for the exact test,
whose numpy form costs ~0.5 ms a call in fixed overhead however few the pairs (the waves and layers greedies
call it once a UAV: ``16000:443:2`` stage 2's waves, 5,673 calls).

No fast-math: every quantity is the float64 expression the numpy bounds evaluate, term for term. The bounds
only decide entries farther than 1e-7 m (and the window 1e-4 m) from the threshold and send every other
entry to the exact test, so the table is the exact test's, entry for entry, either way. The exact test's
kernel evaluates numpy's own sums in numpy's order (``np.einsum`` over three terms adds the first and the
last, then the middle one; ``np.linalg.norm`` adds them in turn), so its distances are numpy's bit for bit
(``tests/test_kernels.py``, random pairs of three magnitudes)."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["table_bounds", "polyline_clearance"]


@njit(cache=True, nogil=True)
def table_bounds(A, B, Lnb, cands, dh, safe, u):
    """(out, test), each (P, C) bool: ``out`` the entries the bounds decide clear (and those still to test),
    ``test`` the entries the exact test must decide (:func:`.base.layer_table`, whose numpy bounds these are)."""
    p_n, c_n = A.shape[0], cands.shape[0]
    out = np.zeros((p_n, c_n), dtype=np.bool_)
    test = np.zeros((p_n, c_n), dtype=np.bool_)
    eff = safe - 1e-6
    lo2, hi2 = (eff - 1e-7) ** 2, (eff + 1e-7) ** 2
    r = safe + 1e-6
    for p in range(p_n):
        za = A[p, 0] * u[0] + A[p, 1] * u[1] + A[p, 2] * u[2]
        zb = B[p, 0] * u[0] + B[p, 1] * u[1] + B[p, 2] * u[2]
        across_a = max(A[p, 0] * A[p, 0] + A[p, 1] * A[p, 1] + A[p, 2] * A[p, 2] - za * za, 0.0)
        across_b = max(B[p, 0] * B[p, 0] + B[p, 1] * B[p, 1] + B[p, 2] * B[p, 2] - zb * zb, 0.0)
        a = 0.0
        b = 0.0
        q0 = 0.0
        for k in range(3):
            ap = A[p, k] - za * u[k]
            dk = (B[p, k] - zb * u[k]) - ap
            a += dk * dk
            b += ap * dk
            q0 += ap * ap
        steep = a > 1e-6
        a_safe = a if steep else 1.0
        s_mid = -b / a_safe
        s_min = min(max(s_mid, 0.0), 1.0) if steep else 0.0
        near = (q0 + s_min * (2 * b + s_min * a) < r * r) or not steep
        root = np.sqrt(max(b * b - a * (q0 - r * r), 0.0)) / a_safe
        s1 = min(max(s_mid - root - 1e-3, 0.0), 1.0) if steep else 0.0
        s2 = min(max(s_mid + root + 1e-3, 0.0), 1.0) if steep else 1.0
        z1, z2 = za + s1 * (zb - za), za + s2 * (zb - za)
        w_lo, w_hi = -max(z1, z2) - r - 1e-4, -min(z1, z2) + r + 1e-4
        for c in range(c_n):
            h = (cands[c] - Lnb[p]) * dh
            end = za + h
            g = max(max(min(za, end), -max(za, end)), 0.0)
            va = across_a + g * g
            end = zb + h
            g = max(max(min(zb, end), -max(zb, end)), 0.0)
            vb = across_b + g * g
            vert = min(va, vb)
            if vert < lo2:
                continue
            out[p, c] = True
            if (near and h > w_lo and h < w_hi) or vert <= hi2:
                test[p, c] = True
    return out, test


@njit(cache=True, nogil=True, inline="always")
def _origin_to_segment(a0, a1, a2, b0, b1, b2):
    """Distance from the origin to the segment a-b: :func:`formation4d.geometry.point_segment_distance` with
    p = 0, in numpy's order of summation."""
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    l2 = (ab0 * ab0 + ab2 * ab2) + ab1 * ab1
    long = l2 > 1e-12
    t = (((0.0 - a0) * ab0 + (0.0 - a2) * ab2) + (0.0 - a1) * ab1) / (l2 if long else 1.0)
    t = min(max(t if long else 0.0, 0.0), 1.0)
    x0, x1, x2 = a0 + t * ab0 - 0.0, a1 + t * ab1 - 0.0, a2 + t * ab2 - 0.0
    return np.sqrt((x0 * x0 + x1 * x1) + x2 * x2)


@njit(cache=True, nogil=True)
def polyline_clearance(A, B, H):
    """(M,) the distance from the origin to each polyline A -> A + H -> B + H -> B (rows of (M, 3) arrays):
    :func:`.base.offset_clearance`, bit for bit."""
    out = np.empty(A.shape[0])
    for p in range(A.shape[0]):
        a0, a1, a2 = A[p, 0], A[p, 1], A[p, 2]
        b0, b1, b2 = B[p, 0], B[p, 1], B[p, 2]
        c0, c1, c2 = a0 + H[p, 0], a1 + H[p, 1], a2 + H[p, 2]
        d0, d1, d2 = b0 + H[p, 0], b1 + H[p, 1], b2 + H[p, 2]
        climb = _origin_to_segment(a0, a1, a2, c0, c1, c2)
        transit = _origin_to_segment(c0, c1, c2, d0, d1, d2)
        out[p] = min(min(climb, transit), _origin_to_segment(d0, d1, d2, b0, b1, b2))
    return out
