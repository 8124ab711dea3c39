"""Exact scans: every row's k best columns under column prices, over ALL columns.

For rows ``a_i`` and columns ``b_j`` with prices ``p_j``, :func:`row_best` returns, for every row, the ``k`` columns
minimising ``|a_i - b_j| + p_j`` (or, with ``squared``, ``|a_i - b_j|^2 + p_j``) over all columns (exactly: no
approximation, and nothing is skipped that a proof does not rule out) and their values. The sparse assignment
(:mod:`.sparse`) asks for this in every certificate round (k = 1: the row minima of the LP bound), for its first
candidates (k = 16) and for the c-transform of its prices: at 16,000 UAVs 1.9 billion pairs per stage, 79 % of the
stage's time on the numpy path.

The squared cost takes the same compiled scan (screen ``|a - b_j|^2 < t - p_j``, block bound
``dist(a, box)^2 + least price``) where it applies (:func:`compiled_applies`); :mod:`.sparse` keeps its lifted k-d
tree query for the other calls. The k-d tree had to search far when the prices are not close to quadratic (a
text flown into a cloud, air to air): 1.1-2.6 s a query at 16,100 x 16,100 where the scan takes 0.1-0.3 s.

Two implementations with the same answer:

* **Compiled** (numba, in the ``fast`` extra; :mod:`._scan_kernels`). Every row keeps its k best so far, sorted by
  (value, index), and their k-th value ``t``; a column can enter only if ``|a - b_j| + p_j <= t``.

  - *Screen*: ``t - p_j > 0`` and ``|a - b_j|^2 < (t - p_j)^2`` -- multiplies and compares, no square root --
    in float32 (8 lanes of AVX2) on coordinates moved to a common centre and prices less their mid-range,
    against ``t`` loosened by a margin of 64 float32 units of the magnitudes in play (:data:`_SCREEN_ULPS`),
    several times the screen's worst rounding: no column that could enter is screened out. Only the columns
    that pass are evaluated exactly, in float64 with the numpy path's formula and order
    (``sqrt(dx*dx + dy*dy + dz*dz) + p``, no fast-math), so the values are bit-for-bit :func:`row_best_numpy`'s.
  - *Blocks*: columns in Morton (Z-curve) order, in blocks of :data:`_BLOCK`; a block whose bound
    ``dist(a, its bounding box) + its least price`` exceeds the loosened threshold is skipped unscreened (the
    bound is below every column's value in it).
  - *Threshold*: rows in Morton order, in chunks of :data:`_CHUNK_ROWS` run in parallel; a row first evaluates
    its predecessor's k best columns (a neighbour's: a tight start), the chunk's first row an evenly strided
    sample, then the blocks of its four best so far, then the rest.

  The answer is the unique k smallest under (value, index) whatever was evaluated first, so it does not depend
  on the order, the chunks or the threads; k = 1 returns the lowest-index minimiser, as ``argmin``.
* **numpy** (the fallback when numba is absent, for small calls, and the reference the tests pin the compiled
  scan against): chunked ``cdist`` plus ``argmin`` / ``argpartition``.

Points of more than three coordinates use the numpy path; fewer are padded with zeros (which adds exact zeros).
"""

from __future__ import annotations

import threading

import numpy as np
from scipy.spatial.distance import cdist

__all__ = [
    "row_best",
    "row_best_compiled",
    "row_best_numpy",
    "RowMinima",
    "have_numba",
    "compiled_applies",
    "chunks",
    "COMPILED_MIN_PAIRS",
]

_CHUNK_ELEMS = 1 << 22  # 4 Mi float64 (32 MB) per dense chunk (the numpy path)
_BLOCK = 64
"""Columns screened together by the compiled scan before a hit is looked at exactly."""
_CHUNK_ROWS = 64
"""Rows taken one after the other (in space-filling order, each starting from its neighbour's answer) per
parallel task."""
_SAMPLE = 64
"""Columns (evenly strided) evaluated exactly first, to start the threshold near its final value."""
PARALLEL_LAUNCH = threading.Lock()
"""Held while a parallel kernel runs: a large plan's assignments run in a thread of their own while the avoidance
may assign too (the relay's spots), and numba's one threading layer sure to be present, ``workqueue``, is not
thread-safe -- two parallel launches at once abort the process ("The Threading Layers", numba's docs). With
``omp`` or ``tbb`` (thread-safe) the second waits for the first, which has both cores anyway."""
COMPILED_MIN_PAIRS = 1 << 21
"""Calls with fewer pairs (about 1,450 x 1,450; below about 0.02 s of numpy scanning) take the numpy path: the
compiled scan's first call in a process loads numba and its cached machine code, 0.3-0.8 s of CPU, which pays
off from about 3,000 UAVs (a stage's scans take the numpy path 0.5 s and more there) and costs a fleet of
1,450-3,000 a few tenths of a second once; below this size the numpy scan is cheap enough, and the coarse levels
of a large fleet's prices (2,000 x 2,000 at 16,000 UAVs: 0.1 s a scan on the numpy path) are compiled."""
_SCREEN_ULPS = 64.0
"""The float32 screen's margin in float32 units of the magnitudes in play (coordinate radius R about the centre,
spread S of the prices and thresholds about their mid-range): the screen's rounding -- the coordinates' and
prices' conversion, the differences, the sum of squares, the threshold's conversion and difference, its square --
is at most about (15 R + 7 S) 2^-24, and the float64 values' about 1e-16 (R + S), so 64 (R + S) 2^-24 screens
out no column that could enter. For the squared cost R stands for 12 R^2 (the largest squared distance; the
squared distances' rounding is below about 6 x 12 R^2 2^-24)."""

_MEMO_STEP = 8.0
"""The memo's finer rung above a row's best, in screen margins (the coarser is 8 times it): see :class:`RowMinima`."""


def chunks(n_rows, n_cols):
    """Row ranges ``(start, end)`` of a chunked dense pass: about :data:`_CHUNK_ELEMS` elements each."""
    step = max(1, _CHUNK_ELEMS // max(1, n_cols))
    for s in range(0, n_rows, step):
        yield s, min(n_rows, s + step)


def row_best_numpy(A, B, p, k, squared=False):
    """For every row of ``A``: the ``k`` columns of ``B`` minimising ``|a - b_j| + p_j`` (``|a - b_j|^2 + p_j``
    when ``squared``) and their values, as ``(idx (n, k) int64, val (n, k))``, by chunked dense ``cdist``. With
    k = 1 the argmin (lowest index on ties); else the k smallest in no particular order (``argpartition``)."""
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    p = np.asarray(p, float)
    m = len(B)
    k = min(k, m)
    idx = np.empty((len(A), k), dtype=np.int64)
    for s, e in chunks(len(A), m):
        c = cdist(A[s:e], B, "sqeuclidean" if squared else "euclidean") + p[None, :]
        if k == 1 < m:  # argmin is several times faster than argpartition
            part = c.argmin(axis=1)[:, None]
        elif k < m:
            part = np.argpartition(c, k - 1, axis=1)[:, :k]
        else:
            part = np.broadcast_to(np.arange(m), (e - s, m)).copy()
        idx[s:e] = part
    rows = np.repeat(np.arange(len(A)), k)
    d2 = ((A[rows] - B[idx.ravel()]) ** 2).sum(axis=1)
    val = (d2 if squared else np.sqrt(d2)).reshape(len(A), k) + p[idx]
    return idx, val


def _morton(P):
    """Indices of the points in Z-order (10 bits an axis): contiguous runs are compact in space."""
    lo = P.min(axis=0)
    span = np.ptp(P, axis=0)
    q = np.minimum(((P - lo) / np.where(span > 0, span, 1.0) * 1024).astype(np.int64), 1023)
    code = np.zeros(len(P), dtype=np.int64)
    for b in range(10):
        for a in range(P.shape[1]):
            code |= ((q[:, a] >> b) & 1) << (b * P.shape[1] + a)
    return np.argsort(code, kind="stable")


def have_numba() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def compiled_applies(A, B, k) -> bool:
    """Whether :func:`row_best` takes the compiled scan for rows ``A``, columns ``B`` and ``k``: numba installed,
    at least :data:`COMPILED_MIN_PAIRS` pairs, points of at most three coordinates, ``k < len(B)``."""
    return A.shape[1] <= 3 and k < len(B) and len(A) * len(B) >= COMPILED_MIN_PAIRS and have_numba()


def row_best(A, B, p, k, squared=False):
    """:func:`row_best_numpy`'s answer (the same columns up to ties, the same values): by the compiled scan when
    it applies (:func:`compiled_applies`), else by the numpy path."""
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    p = np.asarray(p, float)
    k = min(k, len(B))
    if not compiled_applies(A, B, k):
        return row_best_numpy(A, B, p, k, squared)
    return row_best_compiled(A, B, p, k, squared)


def row_best_compiled(A, B, p, k, squared=False):
    """The compiled scan (module docstring) for points of at most three coordinates and ``k < len(B)``; columns
    sorted by (value, index). Needs numba."""
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    p = np.asarray(p, float)
    n, m = len(A), len(B)
    d = A.shape[1]
    if n == 0 or d > 3 or k >= m:
        return row_best_numpy(A, B, p, k, squared)
    from ._scan_kernels import best_columns

    f = _Frame(A, B, squared)
    po = np.ascontiguousarray(p[f.order])
    screen = f.screen(po)
    if screen is None:
        return row_best_numpy(A, B, p, k, squared)
    shift, spread = screen
    margin = _SCREEN_ULPS * 2.0**-24 * (f.radius + spread)
    b64 = f.xyz64 + (po,)
    b32 = f.xyz32 + ((po - shift).astype(np.float32),)
    boxes = np.ascontiguousarray(np.vstack([f.box, po[f.pad].min(axis=1)]))
    idx = np.empty((n, k), dtype=np.int64)
    val = np.empty((n, k))
    stride = max(1, m // _SAMPLE)
    conf = (_CHUNK_ROWS, k, stride, _BLOCK, shift, margin, bool(squared))
    with PARALLEL_LAUNCH:
        best_columns(f.A3, f.A32, b64, b32, boxes, (f.rows, f.order, f.pos), conf, (idx, val))
    return idx, val


class _Frame:
    """What the compiled scans (:func:`row_best_compiled`, :class:`RowMinima`) read of the points alone: the
    columns in Morton order (contiguous blocks compact in space: the near-minimal ones fall in few blocks), both
    sides padded to three coordinates, the float32 screen's coordinates about the common centre, the blocks'
    boxes, the rows in Morton order."""

    def __init__(self, A, B, squared):
        n, m = len(A), len(B)
        d = A.shape[1]
        self.order = order = _morton(B)
        self.A3 = A3 = np.zeros((n, 3))
        A3[:, :d] = A
        B3 = np.zeros((m, 3))
        B3[:, :d] = B[order]
        lo = np.minimum(A3.min(axis=0), B3.min(axis=0))
        hi = np.maximum(A3.max(axis=0), B3.max(axis=0))
        centre = 0.5 * (lo + hi)
        radius = float(np.max(hi - centre))  # every coordinate within it of the centre
        reach = 2.0 * np.sqrt(3.0) * radius  # bounds every distance
        if squared:  # the magnitudes in play are squared distances
            radius, reach = 12.0 * radius * radius, reach * reach
        self.radius, self.reach = radius, reach
        self.A32 = (A3 - centre).astype(np.float32)
        B32 = (B3 - centre).astype(np.float32)
        self.xyz64 = tuple(np.ascontiguousarray(B3[:, c]) for c in range(3))
        self.xyz32 = tuple(np.ascontiguousarray(B32[:, c]) for c in range(3))
        self.pos = np.empty(m, dtype=np.int64)
        self.pos[order] = np.arange(m)
        nb = -(-m // _BLOCK)
        self.pad = np.concatenate([np.arange(m), np.full(nb * _BLOCK - m, m - 1)]).reshape(nb, _BLOCK)  # the last again
        self.box = np.column_stack([B3[self.pad].min(axis=1), B3[self.pad].max(axis=1)]).T  # (6, blocks)
        self.rows = _morton(A3)

    def screen(self, po):
        """``(shift, spread)`` of the float32 screen for the prices ``po`` (in column order): prices about their
        mid-range, ``spread`` bounding |threshold - shift| and |p - shift|; None far outside any show (float32
        squares could overflow: the numpy path)."""
        shift = 0.5 * float(po.max() + po.min())
        spread = self.reach + 0.5 * float(po.max() - po.min())
        return (shift, spread) if self.radius + spread < 1e15 else None


class RowMinima:
    """Every row's least ``|a_i - b_j| + p_j`` (``|a_i - b_j|^2 + p_j`` when ``squared``) over ALL columns and its
    argmin, for the same points ``A``, ``B`` under prices that change from call to call (the certificate rounds of
    a column generation): :func:`row_best`'s answer for k = 1, bit for bit, by the compiled scan
    (:func:`._scan_kernels.row_min_memo`; the caller checks :func:`compiled_applies`), with every (row, block)
    pair's lower bound kept from the call before.

    The distance cost with a compact fleet flown to a wide formation leaves the block bound of :func:`row_best`
    nothing to skip: the prices fall about 1 m per metre away from the fleet, so ``|a - b| + p_b`` is nearly flat
    over every block (16000:479:11 stage 2, a 60 m cloud to a 1,367 m text: 243 of 250 blocks screened per row,
    12 % of the columns within 1 m of the row's minimum), and a k = 1 scan is a full 16,000 x 16,000 screen,
    0.13-0.14 s of CPU. The blocks' least values are far apart though (5 % of the blocks within 0.1 m of the
    minimum) and the prices move little from one round to the next, so what a block was worth in the call before,
    plus its least price change since, is a lower bound that skips most blocks. Each screened block is recorded on
    a ladder of three rungs -- a column below the row's best so far, below it plus ``s``, plus ``8 s`` (``s`` =
    :data:`_MEMO_STEP` screen margins), three OR reductions in the one float32 pass, vectorised as the screen is;
    a float32 minimum, a reduction LLVM does not vectorise here, made the first call 4 times the plain scan's cost --
    and the memo keeps the highest rung the block cleared. There: 0.19-0.21 s for the first call, 0.04-0.05 s for
    each later one (the plain scan 0.13-0.14 s each); over a level's 4 rounds 0.34 s instead of 0.64 s, over 3
    rounds (16000:461:11 stage 4) 0.21 instead of 0.32 s; a level certified in its first round pays the first call's
    extra 0.05 s."""

    def __init__(self, A, B, squared=False):
        A = np.asarray(A, float)
        B = np.asarray(B, float)
        self.squared = bool(squared)
        self.frame = _Frame(A, B, self.squared)
        self.memo = np.full((len(A), len(self.frame.pad)), -np.inf)
        self.p_prev = None

    def __call__(self, p, hint):
        """``(val (n,), idx (n,))`` under the prices ``p``; ``hint`` (n,) a likely minimiser per row (its slot)."""
        from ._scan_kernels import row_min_memo

        f = self.frame
        p = np.asarray(p, float)
        po = np.ascontiguousarray(p[f.order])
        screen = f.screen(po)
        if screen is None:  # as row_best_compiled: the numpy path, and nothing remembered
            self.memo[:] = -np.inf
            self.p_prev = None
            idx, val = row_best_numpy(f.A3, np.column_stack(f.xyz64), po, 1, self.squared)
            return val[:, 0], f.order[idx[:, 0]]
        shift, spread = screen
        margin = _SCREEN_ULPS * 2.0**-24 * (f.radius + spread)
        tiny = 1e-12 * (f.radius + spread)  # above the float64 rounding of a memo plus a price change
        fall = np.zeros(len(f.pad)) if self.p_prev is None else (p - self.p_prev)[f.order][f.pad].min(axis=1)
        boxes = np.ascontiguousarray(np.vstack([f.box, po[f.pad].min(axis=1), fall]))
        b64 = f.xyz64 + (po,)
        b32 = f.xyz32 + ((po - shift).astype(np.float32),)
        n = len(f.A3)
        idx = np.empty(n, dtype=np.int64)
        val = np.empty(n)
        order = (f.rows, f.order, f.pos, np.asarray(hint, dtype=np.int64))
        conf = (_CHUNK_ROWS, _BLOCK, shift, margin, _MEMO_STEP * margin, tiny, self.squared, self.p_prev is None)
        with PARALLEL_LAUNCH:
            row_min_memo(f.A3, f.A32, b64, b32, boxes, order, conf, (idx, val, self.memo))
        self.p_prev = p.copy()
        return val, idx
