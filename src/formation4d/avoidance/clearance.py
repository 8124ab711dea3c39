"""Timing margins inside the avoidance: the altitude layers' pair test when the UAVs' clocks may differ.

The exact 4D test of :mod:`.layers` assumes every UAV of a phase follows one shared profile s(t) at the same
instant. With clocks up to J apart (:mod:`formation4d.verify.envelope`), UAV i is at s(t_i) and UAV j at s(t_j) with
|t_i - t_j| <= J: their progress fractions (x, y) lie in the *band* {(s(t_i), s(t_j)) : |t_i - t_j| <= J}, a
convex region around the diagonal, narrow where the profile starts and ends at rest and about J x the cruise
rate wide between (:func:`transit_band`, as a polygon). Over the transit of two UAVs i, j with lifted relative
start C = A + dL dh z^ and moves U = D_i, W = D_j, the relative position is C + x U - y W; its smallest norm
over the polygon is a small convex problem solved exactly (:func:`band_clearance`: the unconstrained minimum
when it lies in the polygon, else the polygon's edges). The diagonal alone is the synchronized test; the whole
square is the spatial one (segment to segment, time ignored). The climb and the descent are bounded the simple
way: both move vertically, so the relative position is A (or B) plus any height difference the two lifts allow.

Pairs that pass this test keep their distance whatever the clocks do within J, so the layering itself -- not a
slower time law -- provides the margin (:func:`windowed_layer_clearance` is what :func:`.layers.layers` uses
with ``window_s``). The verifier still checks the result (:func:`formation4d.verify.envelope.envelope_separation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from ..geometry import point_segment_distance
from ..settings import Limits
from ..timelaw.profiles import rest_to_rest
from ..timelaw.smooth import phase_limits

__all__ = ["band_clearance", "transit_band", "windowed_layer_clearance", "PairTracks"]


def transit_band(starts: np.ndarray, goals: np.ndarray, limits: Limits, window_s: float, samples: int = 24):
    """The band of a synchronized transit starts -> goals under clocks up to ``window_s`` J apart: the convex
    region {(s(t_i), s(t_j)) : |t_i - t_j| <= J} of the two UAVs' progress fractions, s the shared rest-to-rest
    profile (:func:`formation4d.timelaw.smooth.phase_limits`). Returned as the counterclockwise vertices (M, 2)
    of the convex hull of ``samples`` points along each of its two edges (its upper edge
    (s(t), s(t + J)) is concave, as the profile accelerates, cruises and brakes) -- inside the region by at most
    the chord error; None when the clocks do not matter (no margin, nobody moves)."""
    if window_s <= 0 or not len(starts):
        return None
    lim = phase_limits(np.asarray(goals, float) - np.asarray(starts, float), limits)
    if not math.isfinite(lim[0]):
        return None
    prof = rest_to_rest(1.0, *lim)
    T, J = prof.duration_s, float(window_s)
    t = np.linspace(-J, T, samples)
    x, y = prof.at(t), prof.at(t + J)  # (clamped to the profile: at rest before 0 and after T)
    pts = np.concatenate([np.column_stack([x, y]), np.column_stack([y, x]), [[0.0, 0.0], [1.0, 1.0]]])
    if T <= J:  # the whole transit fits in the clocks' spread: any two fractions
        return np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    hull = ConvexHull(pts)
    return pts[hull.vertices]  # counterclockwise in 2D


def band_clearance(C, U, W, band) -> np.ndarray:
    """(P,) min of |C + x U - y W| over the convex polygon ``band`` (M, 2) of (x, y), counterclockwise (all
    others (P, 3)): exact for the polygon. ``band`` None: the synchronized case x = y."""
    C, U, W = (np.asarray(v, dtype=float) for v in (C, U, W))
    origin = np.zeros_like(C)
    if band is None:
        return point_segment_distance(origin, C, C + U - W)
    poly = np.asarray(band, dtype=float)
    pts = [C + x * U - y * W for x, y in poly]
    m = len(pts)
    best = np.minimum.reduce([point_segment_distance(origin, pts[k], pts[(k + 1) % m]) for k in range(m)])
    # the interior: the unconstrained minimiser of |C + x U - y W|^2, where it lies in the polygon
    uu, ww, uw = (U * U).sum(-1), (W * W).sum(-1), (U * W).sum(-1)
    cu, cw = (C * U).sum(-1), (C * W).sum(-1)
    det = uu * ww - uw * uw
    ok = det > 1e-12 * np.maximum(uu * ww, 1e-300)
    sd = np.where(ok, det, 1.0)
    x = (-cu * ww + cw * uw) / sd  # d/dx: uu x - uw y + cu = 0; d/dy: -uw x + ww y - cw = 0
    y = (cw * uu - cu * uw) / sd
    inside = ok.copy()
    for k in range(m):
        (xa, ya), (xb, yb) = poly[k], poly[(k + 1) % m]
        inside &= (xb - xa) * (y - ya) - (yb - ya) * (x - xa) >= -1e-12
    val = np.linalg.norm(C + x[..., None] * U - y[..., None] * W, axis=-1)
    return np.where(inside, np.minimum(best, val), best)


@dataclass(frozen=True)
class PairTracks:
    """The straight tracks of pairs (i, j): each side's starts and slots (P, 3), m."""

    start_i_m: np.ndarray
    slot_i_m: np.ndarray
    start_j_m: np.ndarray
    slot_j_m: np.ndarray


def windowed_layer_clearance(tracks: PairTracks, Li, Lj, dh: float, band, axis=None) -> np.ndarray:
    """(P,) the distance of pairs (i, j) over a three-phase layered stage (climb, transit, descent;
    :mod:`.layers`) when their transit progress fractions may be anywhere in ``band`` (:func:`transit_band`) and
    their climbs and descents anywhere at all (a lower bound there). ``tracks`` the pairs' starts and slots,
    ``Li``, ``Lj`` (P,) layers, ``dh`` the layer height, ``axis`` the unit vector the layers stack along (None: z;
    the bound is the same along any axis: the lifts move both UAVs along it)."""
    si, gi, sj, gj = (
        np.asarray(v, dtype=float) for v in (tracks.start_i_m, tracks.slot_i_m, tracks.start_j_m, tracks.slot_j_m)
    )
    Li, Lj = np.broadcast_to(np.asarray(Li, float), si.shape[:1]), np.broadcast_to(np.asarray(Lj, float), si.shape[:1])
    z = np.zeros_like(si)
    if axis is None:
        z[:, 2] = 1.0
    else:
        z[:] = np.asarray(axis, dtype=float)
    origin = np.zeros_like(si)
    lo = np.minimum(0.0, Li) * dh - np.maximum(0.0, Lj) * dh  # the height difference z_i - z_j can be anything
    hi = np.maximum(0.0, Li) * dh - np.minimum(0.0, Lj) * dh  # between these while the two climb or descend
    out = []
    for A in (si - sj, gi - gj):
        out.append(point_segment_distance(origin, A + lo[:, None] * z, A + hi[:, None] * z))
    C = si - sj + ((Li - Lj) * dh)[:, None] * z
    out.append(band_clearance(C, gi - si, gj - sj, band))
    return np.minimum.reduce(out)
