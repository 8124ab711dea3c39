"""Formation generators and checks.

Every generator returns an ``(n, 3)`` float array of slots in metres, local east-north-up (x east, y north,
z up). Common parameters: ``center_m`` (x, y of the formation centre), ``altitude_m`` (z of the centre) and
``heading_deg`` (rotation about the vertical through the centre, clockwise seen from above, as a compass
heading turns; 0 leaves the shape as generated: lines along east, triangles pointing north).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError

__all__ = [
    "line",
    "circle",
    "triangle",
    "grid",
    "sphere",
    "from_csv",
    "as_points",
    "check_formation",
    "closest_pair",
    "SHAPES",
    "MAX_UAVS",
    "MAX_COORD_M",
    "MAX_TIME_S",
    "MAX_FILE_BYTES",
]


def _place(local_xyz: np.ndarray, center_m, altitude_m: float, heading_deg: float) -> np.ndarray:
    cx, cy = (float(c) for c in center_m)
    h = math.radians(heading_deg)
    # clockwise rotation by the heading (compass convention)
    c, s = math.cos(h), math.sin(h)
    x, y, z = local_xyz[:, 0], local_xyz[:, 1], local_xyz[:, 2]
    out = np.empty_like(local_xyz, dtype=float)
    out[:, 0] = cx + c * x + s * y
    out[:, 1] = cy - s * x + c * y
    out[:, 2] = altitude_m + z
    return out


MAX_UAVS = 20_000
"""Bound on the fleet size (slots per formation, UAV numbers in files): beyond it, inputs are refused rather
than let run the machine out of memory (the largest shows fly about 16,000 drones)."""
MAX_COORD_M = 1.0e6
"""Bound on every coordinate, metres from the local origin (1000 km: far beyond any one local ENU frame)."""
MAX_TIME_S = 1.0e7
"""Bound on every time in a file read back, seconds (about 116 days)."""
MAX_FILE_BYTES = 2_000_000_000
"""Bound on the size of one input file (trajectories.csv, segments.csv, plan.json, formation CSV, TOML)."""


def _check_n(n) -> int:
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise InputError(f"n must be a positive integer, got {n!r}")
    if n > MAX_UAVS:
        raise InputError(f"n = {n} is more than the fleet-size bound of {MAX_UAVS} UAVs")
    return int(n)


def _check_size(name: str, value) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def line(n: int, spacing_m: float, center_m=(0.0, 0.0), altitude_m: float = 0.0, heading_deg: float = 0.0):
    """The paper's "one-line": n slots ``spacing_m`` apart along east, centred."""
    n = _check_n(n)
    spacing_m = _check_size("spacing_m", spacing_m)
    x = (np.arange(n) - (n - 1) / 2.0) * spacing_m
    return _place(np.column_stack([x, np.zeros(n), np.zeros(n)]), center_m, altitude_m, heading_deg)


def circle(n: int, radius_m: float, center_m=(0.0, 0.0), altitude_m: float = 0.0, heading_deg: float = 0.0):
    """n slots evenly on a horizontal circle, the first due north of the centre, then clockwise."""
    n = _check_n(n)
    radius_m = _check_size("radius_m", radius_m)
    a = 2.0 * np.pi * np.arange(n) / n
    local = np.column_stack([radius_m * np.sin(a), radius_m * np.cos(a), np.zeros(n)])
    return _place(local, center_m, altitude_m, heading_deg)


def triangle(n: int, side_m: float, center_m=(0.0, 0.0), altitude_m: float = 0.0, heading_deg: float = 0.0):
    """n slots on the perimeter of an equilateral triangle (apex north, centroid at the centre).

    The three vertices are always slots (n >= 3). The other n - 3 slots are shared out over the three
    sides as evenly as whole numbers allow (the first sides take one more when n - 3 is not a multiple of 3),
    evenly spaced within each side. Exactly even spacing along the whole perimeter *and* all vertices is only
    possible when n is a multiple of 3; this rule keeps the vertices, which make the shape read as a triangle.
    """
    n = _check_n(n)
    side_m = _check_size("side_m", side_m)
    if n < 3:
        raise InputError(f"a triangle needs n >= 3 slots (its vertices), got {n}")
    r = side_m / math.sqrt(3.0)  # circumradius
    verts = np.array([[r * math.sin(a), r * math.cos(a)] for a in (0.0, 2 * math.pi / 3, 4 * math.pi / 3)])
    extra = n - 3
    per_side = [extra // 3 + (1 if k < extra % 3 else 0) for k in range(3)]
    pts = []
    for k in range(3):
        a, b = verts[k], verts[(k + 1) % 3]
        m = per_side[k]
        for q in range(m + 1):  # the vertex a, then m interior points
            pts.append(a + (b - a) * q / (m + 1))
    local = np.column_stack([np.array(pts), np.zeros(n)])
    return _place(local, center_m, altitude_m, heading_deg)


def grid(
    n: int,
    spacing_m: float,
    center_m=(0.0, 0.0),
    altitude_m: float = 0.0,
    heading_deg: float = 0.0,
    columns: int | None = None,
):
    """n slots on a horizontal square grid, row by row (``columns`` defaults to ceil(sqrt(n))), centred."""
    n = _check_n(n)
    spacing_m = _check_size("spacing_m", spacing_m)
    cols = int(columns) if columns else int(math.ceil(math.sqrt(n)))
    if cols < 1:
        raise InputError(f"columns must be a positive integer, got {columns!r}")
    rows = int(math.ceil(n / cols))
    k = np.arange(n)
    x = (k % cols - (cols - 1) / 2.0) * spacing_m
    y = (k // cols - (rows - 1) / 2.0) * spacing_m
    return _place(np.column_stack([x, y, np.zeros(n)]), center_m, altitude_m, heading_deg)


def sphere(n: int, radius_m: float, center_m=(0.0, 0.0), altitude_m: float = 0.0, heading_deg: float = 0.0):
    """n slots spread evenly over a sphere (Fibonacci lattice), centre at ``altitude_m``.

    Neighbouring slots are about ``radius_m * sqrt(4 pi / n)`` apart; choose the radius for the spacing you
    need (the formation check reports the closest pair if it is too tight).
    """
    n = _check_n(n)
    radius_m = _check_size("radius_m", radius_m)
    if n == 1:
        local = np.array([[0.0, 0.0, radius_m]])
    else:
        k = np.arange(n) + 0.5
        z = 1.0 - 2.0 * k / n
        rho = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
        phi = k * math.pi * (3.0 - math.sqrt(5.0))
        local = radius_m * np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])
    return _place(local, center_m, altitude_m, heading_deg)


SHAPES = {"line": line, "circle": circle, "triangle": triangle, "grid": grid, "sphere": sphere}
"""Generator by name, as scenario files name them."""


def as_points(points, where: str = "points") -> np.ndarray:
    """Check and copy an ``(N, 3)`` array of finite numbers."""
    arr = np.asarray(points, dtype=float) if not isinstance(points, np.ndarray) else points.astype(float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{where}: expected (N, 3) points, got {tuple(arr.shape)}")
    if len(arr) == 0:
        raise InputError(f"{where}: expected at least one point, got none")
    bad = np.argwhere(~np.isfinite(arr))
    if len(bad):
        r, c = bad[0]
        raise InputError(f"{where}: row {r + 1} column {'xyz'[c]} is not a finite number ({arr[r, c]!r})")
    if len(arr) > MAX_UAVS:
        raise InputError(f"{where}: {len(arr)} points, more than the fleet-size bound of {MAX_UAVS} UAVs")
    far = np.argwhere(np.abs(arr) > MAX_COORD_M)
    if len(far):
        r, c = far[0]
        raise InputError(
            f"{where}: row {r + 1} column {'xyz'[c]}: {arr[r, c]:g} m is beyond the bound of "
            f"{MAX_COORD_M:g} m from the origin"
        )
    return arr.copy()


def from_csv(path) -> np.ndarray:
    """Read slots from a CSV with header ``x,y,z`` (metres, local ENU; extra columns ignored)."""
    path = Path(path)
    try:
        if path.stat().st_size > MAX_FILE_BYTES:
            raise InputError(f"{path}: more than the bound of {MAX_FILE_BYTES} bytes per file")
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    rows = list(csv.reader(text.splitlines()))
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{path}: empty file, expected a header x,y,z")
    if len(rows) - 1 > MAX_UAVS:
        raise InputError(f"{path}: {len(rows) - 1} slots, more than the fleet-size bound of {MAX_UAVS} UAVs")
    header = [c.strip().lower() for c in rows[0]]
    missing = [c for c in ("x", "y", "z") if c not in header]
    if missing:
        raise InputError(
            f"{path}: missing column {','.join(missing)} (header must include x,y,z, got {','.join(header)})"
        )
    idx = [header.index(c) for c in ("x", "y", "z")]
    if len(rows) == 1:
        raise InputError(f"{path}: no slots after the header")
    out = np.empty((len(rows) - 1, 3))
    for r, row in enumerate(rows[1:]):
        line_no = r + 2
        if len(row) < len(header):
            raise InputError(f"{path}: line {line_no}: expected {len(header)} fields, got {len(row)}")
        for c, i in enumerate(idx):
            cell = row[i].strip()
            try:
                value = float(cell)
            except ValueError:
                raise InputError(f"{path}: line {line_no} column {'xyz'[c]}: not a number ({cell!r})") from None
            if not math.isfinite(value):
                raise InputError(f"{path}: line {line_no} column {'xyz'[c]}: not a finite number ({cell!r})")
            out[r, c] = value
    return out


def closest_pair(points: np.ndarray) -> tuple[int, int, float]:
    """The two closest points (0-based indices, i < j) and their distance; ``(-1, -1, inf)`` for one point."""
    if len(points) < 2:
        return -1, -1, math.inf
    tree = cKDTree(points)
    d, j = tree.query(points, k=2)
    i = int(np.argmin(d[:, 1]))
    if d[i, 1] == 0.0:  # coincident points: the query may pair a point with itself, so name the first two
        a, b = min(tree.query_pairs(0.0))
        return int(a), int(b), 0.0
    a, b = sorted((i, int(j[i, 1])))
    return a, b, float(d[i, 1])


def check_formation(points, n_uavs: int | None, safe_distance_m: float, where: str = "formation") -> np.ndarray:
    """Check one formation: (N, 3) finite numbers, ``n_uavs`` slots (``None``: any number), slots at least the
    safe distance apart."""
    arr = as_points(points, where)
    if n_uavs is not None and len(arr) != n_uavs:
        raise InputError(f"{where}: expected {n_uavs} slots (one per UAV), got {len(arr)}")
    i, j, d = closest_pair(arr)
    if d == 0.0:
        raise InputError(
            f"{where}: slots {i + 1} and {j + 1} coincide (every slot needs its own place, at least "
            f"the safe distance {safe_distance_m:g} m from the others)"
        )
    if d < safe_distance_m - 1e-9:
        raise InputError(
            f"{where}: slots {i + 1} and {j + 1} are {d:.3f} m apart, "
            f"closer than the safe distance {safe_distance_m:g} m"
        )
    return arr
