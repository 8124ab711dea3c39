"""Figures and the interactive view of a plan folder (an edge of the package: the core never imports this).

Everything here is drawn from the two files of a plan folder, ``trajectories.csv`` and ``plan.json``, and
nothing else, so a folder written earlier (or by another tool in the same format) plots the same way.

:func:`write_figures` writes

* ``figures/stage_<k>.png`` -- per stage, a 3D plot of every UAV's route coloured by altitude layer (the rising
  number of that stage), start and slot markers and UAV numbers, like the paper's Figures 10-12;
* ``figures/mission.png`` -- the whole mission in one 3D figure;
* ``figures/top_view.png`` -- the routes seen from above, one panel per stage;
* ``figures/separation.png`` -- the smallest distance between any two UAVs over time (nearest neighbour on a
  dense time grid, plus the verifier's exact minimum), the safe distance and the stage boundaries;
* ``view.html`` -- one self-contained page (plotly, its JavaScript inlined) with a 3D scene, a play button and
  a time slider moving every UAV along its plan; hovering a UAV shows its number, position and time.

Big fleets are thinned, never truncated: UAV numbers are drawn only up to :data:`LABEL_LIMIT` UAVs, routes are
drawn as one line collection per figure, the separation grid has at most :data:`SEPARATION_BUDGET` UAV-instants
(at least :data:`SEPARATION_MIN_SAMPLES` instants), and the view has at most :data:`VIEW_POINT_BUDGET`
UAV-frames (between :data:`VIEW_MIN_FRAMES` and :data:`VIEW_MAX_FRAMES` frames), positions as float32.

Matplotlib is used through its object API with the Agg canvas (headless); no global backend is set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError, require_modules
from .files import read_plan_json, read_trajectories
from .timeline import positions_at

__all__ = [
    "LABEL_LIMIT",
    "require_plot_libraries",
    "SEPARATION_BUDGET",
    "SEPARATION_MIN_SAMPLES",
    "SEPARATION_MAX_SAMPLES",
    "VIEW_POINT_BUDGET",
    "VIEW_MIN_FRAMES",
    "VIEW_MAX_FRAMES",
    "PlanData",
    "load_plan_dir",
    "layer_palette",
    "layer_colours",
    "stage_routes",
    "separation_times",
    "min_distance_curve",
    "stage_figure",
    "mission_figure",
    "top_view_figure",
    "separation_figure",
    "view_times",
    "view_figure",
    "view_html",
    "write_figures",
]

LABEL_LIMIT = 50
"""UAV numbers are written on the figures only for fleets of at most this many UAVs."""
SEPARATION_BUDGET = 2_000_000
"""At most this many UAV-instants on the separation chart's time grid (instants = budget / N, clipped)."""
SEPARATION_MIN_SAMPLES = 500
SEPARATION_MAX_SAMPLES = 4000
VIEW_POINT_BUDGET = 200_000
"""At most this many UAV positions over all frames of ``view.html`` (frames = budget / N, clipped)."""
VIEW_MIN_FRAMES = 30
VIEW_MAX_FRAMES = 240
VIEW_DIV_ID = "formation4d-view"

_DPI = 110


@dataclass(frozen=True)
class PlanData:
    """A plan folder as read from ``trajectories.csv`` and ``plan.json``."""

    waypoints: list
    """Per UAV ``(t_s (K,), xyz_m (K, 3))``, UAV 1 first."""
    plan: dict
    """``plan.json`` as loaded."""

    @property
    def n_uavs(self) -> int:
        return len(self.waypoints)

    @property
    def stages(self) -> list:
        return self.plan["stages"]

    @property
    def safe_distance_m(self) -> float:
        return float(self.plan["scenario"]["safe_distance_m"])

    @property
    def layer_spacing_m(self) -> float:
        v = self.plan["scenario"].get("layer_spacing_m")
        return float(v) if v is not None else self.safe_distance_m

    @property
    def duration_s(self) -> float:
        return float(max(t[-1] for t, _ in self.waypoints))

    @property
    def formation_names(self) -> list:
        return [f["name"] for f in self.plan["scenario"]["formations"]]

    def slots(self, k: int) -> np.ndarray:
        """(N, 3) slots of formation ``k`` (0 = start)."""
        return np.asarray(self.plan["scenario"]["formations"][k]["slots"], dtype=float).reshape(-1, 3)

    def rising(self, stage_pos: int) -> np.ndarray:
        return np.asarray(self.stages[stage_pos]["rising_numbers"], dtype=int)

    @property
    def max_rising(self) -> int:
        return max((int(self.rising(s).max()) for s in range(len(self.stages)) if self.n_uavs), default=0)


def load_plan_dir(plan_dir) -> PlanData:
    """Read ``plan_dir/trajectories.csv`` and ``plan_dir/plan.json`` and check they describe the same fleet."""
    plan_dir = Path(plan_dir)
    wps = read_trajectories(plan_dir / "trajectories.csv")
    doc = read_plan_json(plan_dir / "plan.json")
    where = plan_dir / "plan.json"
    try:
        n_plan = int(doc["scenario"]["n_uavs"])
        stages = doc["stages"]
        float(doc["scenario"]["safe_distance_m"])
        forms = doc["scenario"]["formations"]
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{where}: not a formation4d plan.json (missing or bad {exc})") from None
    if n_plan != len(wps):
        raise InputError(f"{where}: {n_plan} UAVs, but trajectories.csv has {len(wps)}")
    if not stages:
        raise InputError(f"{where}: no stages")
    if len(forms) != len(stages) + 1:
        raise InputError(f"{where}: {len(stages)} stage(s) need {len(stages) + 1} formations, got {len(forms)}")
    for s in stages:
        r = s.get("rising_numbers")
        if not isinstance(r, list) or len(r) != n_plan:
            raise InputError(f"{where}: stage {s.get('index')}: expected {n_plan} rising numbers, "
                             f"got {len(r) if isinstance(r, list) else r!r}")
    return PlanData(wps, doc)


# --------------------------------------------------------------------------------------------- colours

def layer_palette(max_rising: int) -> list:
    """RGBA colours for rising numbers ``0..max_rising`` (one per altitude layer, all distinct).

    Up to 10 layers use matplotlib's ``tab10``, up to 20 ``tab20``, beyond that evenly spaced ``turbo``.
    The same rising number gets the same colour in every figure and in the view.
    """
    from matplotlib import colormaps

    n = int(max_rising) + 1
    if n <= 10:
        cols = [colormaps["tab10"](i) for i in range(n)]
    elif n <= 20:
        cols = [colormaps["tab20"](i) for i in range(n)]
    else:
        cols = [colormaps["turbo"](x) for x in np.linspace(0.05, 0.95, n)]
    return [tuple(float(c) for c in col) for col in cols]


def layer_colours(rising_numbers, max_rising: int | None = None) -> dict:
    """``{rising number: RGBA}`` for the layers actually flown (one entry, one colour, per distinct number).

    ``max_rising`` fixes the palette across stages (default: this list's highest number).
    """
    r = np.asarray(rising_numbers, dtype=int)
    layers = sorted(int(v) for v in np.unique(r))
    if layers and layers[0] < 0:
        raise InputError(f"rising numbers must be >= 0, got {layers[0]}")
    top = max(layers, default=0) if max_rising is None else int(max_rising)
    if layers and layers[-1] > top:
        raise InputError(f"rising number {layers[-1]} above the palette's highest {top}")
    pal = layer_palette(top)
    return {c: pal[c] for c in layers}


def _layer_label(c: int, spacing_m: float) -> str:
    return "layer 0 (own altitude)" if c == 0 else f"layer {c} (+{c * spacing_m:g} m)"


def _hex(rgba) -> str:
    return "#{:02x}{:02x}{:02x}".format(*(int(round(255 * v)) for v in rgba[:3]))


# --------------------------------------------------------------------------------------------- geometry

def stage_routes(waypoints, t0_s: float, t1_s: float) -> list:
    """Each UAV's route over ``[t0_s, t1_s]`` as a (K, 3) polyline: its position at t0, its waypoints strictly
    inside, its position at t1."""
    routes = []
    for t, p in waypoints:
        inside = (t > t0_s) & (t < t1_s)
        tt = np.concatenate([[t0_s], t[inside], [t1_s]])
        routes.append(np.column_stack([np.interp(tt, t, p[:, c]) for c in range(3)]))
    return routes


def separation_times(data: PlanData) -> np.ndarray:
    """The separation chart's time grid: evenly spaced instants (their number bounded by
    :data:`SEPARATION_BUDGET`), the stage boundaries, the verifier's instant, and every waypoint time while
    there are not too many."""
    n = max(data.n_uavs, 1)
    m = int(np.clip(SEPARATION_BUDGET // n, SEPARATION_MIN_SAMPLES, SEPARATION_MAX_SAMPLES))
    parts = [np.linspace(0.0, data.duration_s, m)]
    parts.append([float(s["start_time_s"]) for s in data.stages] + [float(s["end_time_s"]) for s in data.stages])
    v = data.plan.get("verification") or {}
    if v.get("t_s") is not None:
        parts.append([float(v["t_s"])])
    wt = np.unique(np.concatenate([t for t, _ in data.waypoints]))
    if len(wt) <= m:
        parts.append(wt)
    return np.unique(np.concatenate([np.asarray(p, dtype=float) for p in parts]))


def min_distance_curve(waypoints, t_s, chunk: int = 256) -> np.ndarray:
    """(M,) the smallest distance between any two UAVs at each instant of ``t_s``: one cKDTree
    nearest-neighbour query per instant (O(N log N) each, never all pairs). ``inf`` for fewer than two UAVs."""
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    out = np.full(len(t_s), np.inf)
    if len(waypoints) < 2:
        return out
    for a in range(0, len(t_s), chunk):
        pos = positions_at(waypoints, t_s[a:a + chunk])
        for j in range(pos.shape[1]):
            d, _ = cKDTree(pos[:, j]).query(pos[:, j], k=2)
            out[a + j] = d[:, 1].min()
    return out


# --------------------------------------------------------------------------------------------- matplotlib

def _new_figure(w_in: float, h_in: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _box_aspect(ax, pts: np.ndarray):
    """Equal x/y scale; z stretched to at least a third of the horizontal extent so layers stay visible."""
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    pad = 0.05 * span.max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_zlim(lo[2] - pad * 0.5, hi[2] + pad * 0.5)
    rx, ry = span[0] + 2 * pad, span[1] + 2 * pad
    rz = max(span[2] + pad, 0.35 * max(rx, ry))
    ax.set_box_aspect((rx, ry, rz))


def _label_size(n: int) -> float:
    return 8.0 if n <= 15 else 6.5 if n <= 30 else 5.5


def _marker_size(n: int) -> float:
    return 30.0 if n <= 50 else 12.0 if n <= 300 else 4.0


def _routes_collection_3d(routes, colours, **kw):
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    lc = Line3DCollection(routes, colors=colours, **kw)
    lc.set_gid("routes")
    return lc


def _layer_handles(cmap: dict, spacing_m: float, extra=()):
    from matplotlib.lines import Line2D

    hs = [Line2D([], [], color=col, lw=2.5, label=_layer_label(c, spacing_m)) for c, col in cmap.items()]
    return hs + list(extra)


def _side_legend(fig, handles, title):
    """The legend in a column right of the 3D axes (which keep the left 76 % of the figure)."""
    many = len(handles) > 16
    fig.subplots_adjust(left=0.0, right=0.76, bottom=0.02, top=0.95)
    fig.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.75, 0.93), fontsize=6.5 if many else 8,
               ncol=2 if len(handles) > 30 else 1, title=title, title_fontsize=8, frameon=False)


def stage_figure(data: PlanData, stage_pos: int):
    """One stage in 3D, like the paper's Figures 10-12 (``stage_pos`` is 0-based; titles use the 1-based
    index). The routes are one Line3DCollection (gid ``routes``) coloured by the stage's rising numbers."""
    from matplotlib.lines import Line2D

    s = data.stages[stage_pos]
    n = data.n_uavs
    t0, t1 = float(s["start_time_s"]), float(s["end_time_s"])
    routes = stage_routes(data.waypoints, t0, t1)
    rising = data.rising(stage_pos)
    cmap = layer_colours(rising, data.max_rising)
    fig = _new_figure(11.0, 7.0)
    ax = fig.add_subplot(projection="3d")
    lw = 1.8 if n <= 50 else 0.9 if n <= 300 else 0.4
    ax.add_collection3d(_routes_collection_3d(routes, [cmap[int(c)] for c in rising], linewidths=lw,
                                              alpha=1.0 if n <= 300 else 0.6))
    starts = np.array([r[0] for r in routes])
    slots = data.slots(stage_pos + 1)
    ms = _marker_size(n)
    ax.scatter(*starts.T, s=ms, marker="o", facecolors="white", edgecolors="black", linewidths=0.8,
               depthshade=False, label="start")
    ax.scatter(*slots.T, s=ms, marker="^", color="black", depthshade=False, label="slot")
    if n <= LABEL_LIMIT:
        fs = _label_size(n)
        for i, p in enumerate(starts):
            ax.text(p[0], p[1], p[2], f" {i + 1}", fontsize=fs, color="black")
        ends = np.array([r[-1] for r in routes])
        for i, p in enumerate(ends):
            ax.text(p[0], p[1], p[2], f" {i + 1}", fontsize=fs * 0.9, color="dimgray")
    pts = np.concatenate([np.concatenate(routes), slots])
    _box_aspect(ax, pts)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("altitude (m)")
    ax.set_title(f"Stage {s['index']}: {s['from']} \u2192 {s['to']}  ({n} UAVs, {s.get('strategy', '')}, "
                 f"{int(s['layers_used'])} layer(s), t = {t0:.1f}\u2013{t1:.1f} s)", fontsize=10)
    extra = [Line2D([], [], ls="", marker="o", mfc="white", mec="black", label=f"start ({s['from']})"),
             Line2D([], [], ls="", marker="^", color="black", label=f"slot ({s['to']})")]
    _side_legend(fig, _layer_handles(cmap, data.layer_spacing_m, extra), "altitude layer (rising number)")
    if n <= LABEL_LIMIT:
        fig.text(0.01, 0.01, "numbers: UAV at its start (black) and at its slot (grey)", fontsize=7, color="dimgray")
    return fig


_STAGE_STYLES = ["solid", "dashed", "dashdot", "dotted"]
_FORMATION_MARKERS = ["o", "^", "s", "D", "v", "P", "X", "*"]


def mission_figure(data: PlanData):
    """The whole mission in one 3D figure: every stage's routes (line style per stage, colour per layer) and
    every formation's slots (marker per formation). One Line3DCollection (gid ``routes``) per stage."""
    from matplotlib.lines import Line2D

    n = data.n_uavs
    fig = _new_figure(11.5, 7.5)
    ax = fig.add_subplot(projection="3d")
    pal = layer_palette(data.max_rising)
    used = sorted(set(int(c) for k in range(len(data.stages)) for c in data.rising(k)))
    lw = 1.5 if n <= 50 else 0.7 if n <= 300 else 0.3
    pts = []
    stage_handles = []
    for k, s in enumerate(data.stages):
        routes = stage_routes(data.waypoints, float(s["start_time_s"]), float(s["end_time_s"]))
        pts.append(np.concatenate(routes))
        ls = _STAGE_STYLES[k % len(_STAGE_STYLES)]
        ax.add_collection3d(_routes_collection_3d(routes, [pal[int(c)] for c in data.rising(k)], linewidths=lw,
                                                  linestyles=ls, alpha=1.0 if n <= 300 else 0.5))
        stage_handles.append(Line2D([], [], color="gray", ls=ls, label=f"stage {s['index']}: {s['from']} \u2192 {s['to']}"))
    ms = _marker_size(n)
    form_handles = []
    for k, name in enumerate(data.formation_names):
        sl = data.slots(k)
        pts.append(sl)
        mk = _FORMATION_MARKERS[k % len(_FORMATION_MARKERS)]
        ax.scatter(*sl.T, s=ms, marker=mk, facecolors="white" if k == 0 else "black", edgecolors="black",
                   linewidths=0.7, depthshade=False)
        form_handles.append(Line2D([], [], ls="", marker=mk, mfc="white" if k == 0 else "black", mec="black",
                                   label=f"formation {k}: {name}"))
    if n <= LABEL_LIMIT:
        start = data.slots(0)
        for i, p in enumerate(start):
            ax.text(p[0], p[1], p[2], f" {i + 1}", fontsize=_label_size(n), color="black")
    _box_aspect(ax, np.concatenate(pts))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("altitude (m)")
    ax.set_title(f"Whole mission: {len(data.stages)} stage(s), {n} UAVs, {data.duration_s:.1f} s", fontsize=11)
    cmap = {c: pal[c] for c in used}
    _side_legend(fig, _layer_handles(cmap, data.layer_spacing_m, stage_handles + form_handles),
                 "altitude layer / stage / formation")
    return fig


def top_view_figure(data: PlanData):
    """The routes seen from above (x east, y north), one panel per stage, coloured by layer. One LineCollection
    (gid ``routes``) per panel."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    n = data.n_uavs
    k_st = len(data.stages)
    cols = min(k_st, 3)
    rows = math.ceil(k_st / cols)
    pal = layer_palette(data.max_rising)
    used = set()
    n_entries = len({int(c) for k in range(k_st) for c in data.rising(k)}) + 2
    ncol = min(n_entries, 3 * cols)
    legend_in = 0.2 * math.ceil(n_entries / ncol) + 0.25  # room under the panels for the legend
    fig_h = 5.0 * rows + 0.6 + legend_in
    fig = _new_figure(5.2 * cols + 0.4, fig_h)
    lw = 1.5 if n <= 50 else 0.7 if n <= 300 else 0.3
    ms = _marker_size(n) * 0.8
    for k, s in enumerate(data.stages):
        ax = fig.add_subplot(rows, cols, k + 1)
        routes = stage_routes(data.waypoints, float(s["start_time_s"]), float(s["end_time_s"]))
        rising = data.rising(k)
        used.update(int(c) for c in rising)
        # higher layers drawn on top
        order = np.argsort(rising, kind="stable")
        lc = LineCollection([routes[i][:, :2] for i in order], colors=[pal[int(rising[i])] for i in order],
                            linewidths=lw, alpha=1.0 if n <= 300 else 0.6)
        lc.set_gid("routes")
        ax.add_collection(lc)
        starts = np.array([r[0] for r in routes])
        slots = data.slots(k + 1)
        ax.scatter(starts[:, 0], starts[:, 1], s=ms, marker="o", facecolors="white", edgecolors="black",
                   linewidths=0.7, zorder=3)
        ax.scatter(slots[:, 0], slots[:, 1], s=ms, marker="^", color="black", zorder=4)
        if n <= LABEL_LIMIT:
            for i, p in enumerate(starts):
                ax.annotate(str(i + 1), p[:2], xytext=(3, 3), textcoords="offset points", fontsize=_label_size(n))
        ax.autoscale_view()
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_title(f"stage {s['index']}: {s['from']} \u2192 {s['to']} ({int(s['layers_used'])} layer(s))", fontsize=9)
    cmap = {c: pal[c] for c in sorted(used)}
    extra = [Line2D([], [], ls="", marker="o", mfc="white", mec="black", label="start"),
             Line2D([], [], ls="", marker="^", color="black", label="slot")]
    fig.legend(handles=_layer_handles(cmap, data.layer_spacing_m, extra), loc="lower center",
               ncol=ncol, fontsize=8, frameon=False)
    fig.suptitle(f"Top view of the routes ({n} UAVs)", fontsize=11)
    fig.tight_layout(rect=(0, legend_in / fig_h, 1, 1 - 0.35 / fig_h))
    return fig


def separation_figure(data: PlanData, t_s=None, dmin_m=None):
    """Smallest distance between any two UAVs over time, with the safe distance, the stage boundaries and the
    verifier's exact minimum (from ``plan.json``) marked. ``t_s``/``dmin_m`` default to
    :func:`separation_times` and :func:`min_distance_curve`."""
    if t_s is None:
        t_s = separation_times(data)
    if dmin_m is None:
        dmin_m = min_distance_curve(data.waypoints, t_s)
    safe = data.safe_distance_m
    fig = _new_figure(10.0, 4.8)
    ax = fig.add_subplot()
    finite = np.isfinite(dmin_m)
    ax.plot(t_s[finite], dmin_m[finite], color="tab:blue", lw=1.3, label="min distance between any two UAVs",
            gid="min-distance")
    ax.axhline(safe, color="tab:red", ls="--", lw=1.2, label=f"safe distance {safe:g} m")
    top = float(np.nanmax(dmin_m[finite])) if finite.any() else 2 * safe
    ax.axhspan(0, safe, color="tab:red", alpha=0.07, lw=0)
    for s in data.stages:
        t0 = float(s["start_time_s"])
        ax.axvline(t0, color="0.4", ls=":", lw=1.0)
        ax.text(t0, 1.0, f" stage {s['index']}", transform=ax.get_xaxis_transform(), va="top", ha="left",
                fontsize=8, color="0.3")
    ax.axvline(float(data.stages[-1]["end_time_s"]), color="0.4", ls=":", lw=1.0, label="stage boundaries")
    v = data.plan.get("verification") or {}
    if v.get("min_separation_m") is not None:
        d, t = float(v["min_separation_m"]), float(v["t_s"])
        pair = v.get("pair", ["?", "?"])
        ax.plot([t], [d], marker="o", ms=8, mfc="none", mec="black", mew=1.5, ls="", gid="exact-minimum",
                label=f"exact minimum {d:.3f} m (UAV {pair[0]} & {pair[1]}, t = {t:.2f} s)")
    elif not finite.any():
        ax.text(0.5, 0.5, "one UAV: no pairs to separate", transform=ax.transAxes, ha="center")
    ax.set_ylim(0, max(top, safe) * 1.15)
    ax.set_xlim(0, max(data.duration_s, 1e-9))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance (m)")
    ax.set_title(f"Minimum separation over time ({data.n_uavs} UAVs, nearest neighbour at {len(t_s)} instants)",
                 fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------------------------- the view

def view_times(data: PlanData) -> np.ndarray:
    """The instants of ``view.html``'s frames: evenly spaced over the mission, their number bounded by
    :data:`VIEW_POINT_BUDGET` / N within [:data:`VIEW_MIN_FRAMES`, :data:`VIEW_MAX_FRAMES`]."""
    n = max(data.n_uavs, 1)
    f = int(np.clip(VIEW_POINT_BUDGET // n, VIEW_MIN_FRAMES, VIEW_MAX_FRAMES))
    return np.linspace(0.0, data.duration_s, f)


def _stage_at(data: PlanData, t: float) -> int:
    """0-based stage in flight at ``t`` (the last stage after the end)."""
    for k, s in enumerate(data.stages):
        if t <= float(s["end_time_s"]):
            return k
    return len(data.stages) - 1


def view_figure(data: PlanData):
    """The plotly figure of ``view.html``. Layout ``meta.formation4d`` holds the frame times and the trace
    index of the moving UAVs; frame ``k`` holds every UAV's position at ``times_s[k]`` (float32)."""
    import plotly.graph_objects as go

    n = data.n_uavs
    pal = layer_palette(data.max_rising)
    hexes = [_hex(c) for c in pal]
    times = view_times(data)
    pos = positions_at(data.waypoints, times).astype(np.float32)  # (N, F, 3)
    traces = []
    # static routes, one trace per layer (all stages), None between routes
    used = sorted(set(int(c) for k in range(len(data.stages)) for c in data.rising(k)))
    for c in used:
        xs, ys, zs = [], [], []
        for k, s in enumerate(data.stages):
            r = data.rising(k)
            routes = stage_routes(data.waypoints, float(s["start_time_s"]), float(s["end_time_s"]))
            for i in np.flatnonzero(r == c):
                xs += routes[i][:, 0].tolist() + [None]
                ys += routes[i][:, 1].tolist() + [None]
                zs += routes[i][:, 2].tolist() + [None]
        traces.append(go.Scatter3d(x=xs, y=ys, z=zs, mode="lines", name=_layer_label(c, data.layer_spacing_m),
                                   line=dict(color=hexes[c], width=3 if n <= 300 else 1),
                                   opacity=0.55 if n <= 300 else 0.3, hoverinfo="skip"))
    for k, name in enumerate(data.formation_names):
        sl = data.slots(k)
        traces.append(go.Scatter3d(x=sl[:, 0], y=sl[:, 1], z=sl[:, 2], mode="markers", name=f"formation {k}: {name}",
                                   marker=dict(size=3 if n <= 300 else 1.5, color="black", symbol="diamond-open"),
                                   hoverinfo="skip", visible=True if k in (0, len(data.formation_names) - 1) else "legendonly"))
    uav_trace = len(traces)
    stage_of_frame = [_stage_at(data, float(t)) for t in times]
    # integer rising number c maps exactly onto the stop c / cmax, i.e. its layer's colour
    colorscale = [[i / max(len(hexes) - 1, 1), h] for i, h in enumerate(hexes)] if len(hexes) > 1 else [[0, hexes[0]], [1, hexes[0]]]
    cmax = max(len(hexes) - 1, 1)

    def uav_data(f: int):
        r = data.rising(stage_of_frame[f]).astype(np.int16)
        return go.Scatter3d(
            x=pos[:, f, 0], y=pos[:, f, 1], z=pos[:, f, 2],
            marker=dict(color=r, colorscale=colorscale, cmin=0, cmax=cmax),
            hovertemplate=("UAV %{customdata}<br>x %{x:.2f} m<br>y %{y:.2f} m<br>z %{z:.2f} m"
                           f"<br>t {times[f]:.2f} s<extra></extra>"),
        )

    first = uav_data(0)
    first.update(mode="markers", name="UAVs (colour: layer of the stage in flight)", customdata=np.arange(1, n + 1),
                 marker=dict(size=5 if n <= 50 else 3 if n <= 300 else 2, line=dict(width=0)))
    traces.append(first)
    frames = [go.Frame(name=str(f), data=[uav_data(f)], traces=[uav_trace]) for f in range(len(times))]
    allp = np.concatenate([np.concatenate(stage_routes(data.waypoints, 0.0, data.duration_s))] +
                          [data.slots(k) for k in range(len(data.formation_names))])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    h = max(span[0], span[1])
    aspect = dict(x=span[0] / h, y=span[1] / h, z=max(span[2] / h, 0.35))
    frame_ms = int(np.clip(1000.0 * data.duration_s / max(len(times) - 1, 1), 40, 250))
    play = dict(frame=dict(duration=frame_ms, redraw=True), fromcurrent=True, transition=dict(duration=0),
                mode="immediate")
    steps = [dict(method="animate", label=f"{t:.1f}",
                  args=[[str(f)], dict(frame=dict(duration=0, redraw=True), mode="immediate",
                                       transition=dict(duration=0))])
             for f, t in enumerate(times)]
    title = (f"{data.plan['scenario'].get('name') or 'plan'}: {n} UAVs, {len(data.stages)} stage(s), "
             f"{data.duration_s:.1f} s \u2014 {len(times)} frames")
    layout = go.Layout(
        title=dict(text=title, x=0.5),
        scene=dict(xaxis_title="x east (m)", yaxis_title="y north (m)", zaxis_title="altitude (m)",
                   aspectmode="manual", aspectratio=aspect, camera=dict(eye=dict(x=1.0, y=-1.8, z=0.9)),
                   domain=dict(x=[0.0, 1.0], y=[0.1, 1.0])),
        legend=dict(x=0.01, y=0.98, bgcolor="rgba(255,255,255,0.7)"),
        margin=dict(l=0, r=0, t=40, b=0),
        updatemenus=[dict(type="buttons", showactive=False, x=0.02, y=0.06, xanchor="left", yanchor="bottom",
                          direction="left",
                          buttons=[dict(label="\u25b6 Play", method="animate", args=[None, play]),
                                   dict(label="\u275a\u275a Pause", method="animate",
                                        args=[[None], dict(frame=dict(duration=0, redraw=False), mode="immediate",
                                                           transition=dict(duration=0))])])],
        sliders=[dict(active=0, steps=steps, x=0.2, len=0.78, y=0.02, yanchor="bottom",
                      currentvalue=dict(prefix="t = ", suffix=" s"), pad=dict(t=0, b=0))],
        meta=dict(formation4d=dict(times_s=times.tolist(), uav_trace=uav_trace, n_uavs=n,
                                   frame_stage=[int(data.stages[k]["index"]) for k in stage_of_frame])),
    )
    return go.Figure(data=traces, layout=layout, frames=frames)


def view_html(data: PlanData) -> str:
    """``view.html``: one self-contained page (plotly's JavaScript inlined, nothing loaded from the network)."""
    import html

    div = view_figure(data).to_html(full_html=False, include_plotlyjs=True, auto_play=False, div_id=VIEW_DIV_ID,
                                    default_height="100vh", default_width="100%",
                                    config=dict(displaylogo=False, responsive=True))
    title = html.escape(f"formation4d: {data.plan['scenario'].get('name') or 'plan'} ({data.n_uavs} UAVs)")
    return ("<!DOCTYPE html>\n<html>\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{title}</title>\n"
            "<style>html, body { margin: 0; padding: 0; height: 100%; overflow: hidden; }</style>\n"
            f"</head>\n<body>\n{div}\n</body>\n</html>\n")


# --------------------------------------------------------------------------------------------- writing

def _save(fig, path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI, facecolor="white")


def require_plot_libraries():
    """InputError (one line) when matplotlib or plotly is missing."""
    require_modules("plot", "matplotlib", "plotly", what="figures", hint=" (or pass --no-figures)")


def write_figures(plan_dir, out_dir=None) -> list[Path]:
    """Read ``plan_dir/trajectories.csv`` and ``plan_dir/plan.json`` and write ``figures/*.png`` and
    ``view.html`` into ``out_dir`` (default ``plan_dir``). Returns the paths written."""
    require_plot_libraries()
    data = load_plan_dir(plan_dir)
    out = Path(plan_dir if out_dir is None else out_dir)
    written = []
    for k in range(len(data.stages)):
        p = out / "figures" / f"stage_{data.stages[k]['index']}.png"
        _save(stage_figure(data, k), p)
        written.append(p)
    for name, make in (("mission", mission_figure), ("top_view", top_view_figure), ("separation", separation_figure)):
        p = out / "figures" / f"{name}.png"
        _save(make(data), p)
        written.append(p)
    p = out / "view.html"
    p.write_text(view_html(data), encoding="utf-8")
    written.append(p)
    return written
