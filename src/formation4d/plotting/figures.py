"""The static figures of a plan folder (matplotlib, through its object API with the Agg canvas; headless, no
global backend is set):

* ``figures/stage_<k>.png`` -- per stage, a 3D plot of every UAV's route coloured by altitude layer (the rising
  number of that stage), start and slot markers and UAV numbers, like the paper's Figures 10-12;
* ``figures/mission.png`` -- the whole mission in one 3D figure;
* ``figures/top_view.png`` -- the routes seen from above, one panel per stage;
* ``figures/separation.png`` -- the smallest distance between any two UAVs over time (nearest neighbour on a
  dense time grid, plus the verifier's exact minimum), the safe distance and the stage boundaries.

Big fleets are thinned, never truncated: UAV numbers are drawn only up to :data:`LABEL_LIMIT` UAVs, routes are
drawn as one line collection per figure, and the separation grid has at most :data:`SEPARATION_BUDGET`
UAV-instants (at least :data:`SEPARATION_MIN_SAMPLES` instants).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..timeline import positions_at
from .data import PlanData, layer_colours, layer_label, layer_palette, stage_routes

__all__ = [
    "LABEL_LIMIT",
    "SEPARATION_BUDGET",
    "SEPARATION_MIN_SAMPLES",
    "SEPARATION_MAX_SAMPLES",
    "separation_times",
    "min_distance_curve",
    "stage_figure",
    "mission_figure",
    "top_view_figure",
    "separation_figure",
    "write_static_figures",
]

LABEL_LIMIT = 50
"""UAV numbers are written on the figures only for fleets of at most this many UAVs."""
SEPARATION_BUDGET = 2_000_000
"""At most this many UAV-instants on the separation chart's time grid (instants = budget / N, clipped)."""
SEPARATION_MIN_SAMPLES = 500
SEPARATION_MAX_SAMPLES = 4000

_DPI = 110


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


def min_distance_curve(waypoints, t_s, chunk: int = 256, z_scale: float = 1.0) -> np.ndarray:
    """(M,) the smallest distance between any two UAVs at each instant of ``t_s``: one cKDTree
    nearest-neighbour query per instant (O(N log N) each, never all pairs). ``inf`` for fewer than two UAVs.
    ``z_scale`` (d / DZ for a taller safety zone) measures in the zone's metric."""
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    out = np.full(len(t_s), np.inf)
    if len(waypoints) < 2:
        return out
    for a in range(0, len(t_s), chunk):
        pos = positions_at(waypoints, t_s[a : a + chunk])
        pos[..., 2] *= z_scale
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

    hs = [Line2D([], [], color=col, lw=2.5, label=layer_label(c, spacing_m)) for c, col in cmap.items()]
    return hs + list(extra)


def _side_legend(fig, handles, title):
    """The legend in a column right of the 3D axes (which keep the left 76 % of the figure)."""
    many = len(handles) > 16
    fig.subplots_adjust(left=0.0, right=0.76, bottom=0.02, top=0.95)
    fig.legend(
        handles=handles,
        loc="upper left",
        bbox_to_anchor=(0.75, 0.93),
        fontsize=6.5 if many else 8,
        ncol=2 if len(handles) > 30 else 1,
        title=title,
        title_fontsize=8,
        frameon=False,
    )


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
    ax.add_collection3d(
        _routes_collection_3d(routes, [cmap[int(c)] for c in rising], linewidths=lw, alpha=1.0 if n <= 300 else 0.6)
    )
    starts = np.array([r[0] for r in routes])
    slots = data.slots(stage_pos + 1)
    ms = _marker_size(n)
    ax.scatter(
        *starts.T,
        s=ms,
        marker="o",
        facecolors="white",
        edgecolors="black",
        linewidths=0.8,
        depthshade=False,
        label="start",
    )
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
    ax.set_title(
        f"Stage {s['index']}: {s['from']} \u2192 {s['to']}  ({n} UAVs, {s.get('strategy', '')}, "
        f"{int(s['layers_used'])} layer(s), t = {t0:.1f}\u2013{t1:.1f} s)",
        fontsize=10,
    )
    extra = [
        Line2D([], [], ls="", marker="o", mfc="white", mec="black", label=f"start ({s['from']})"),
        Line2D([], [], ls="", marker="^", color="black", label=f"slot ({s['to']})"),
    ]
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
        ax.add_collection3d(
            _routes_collection_3d(
                routes,
                [pal[int(c)] for c in data.rising(k)],
                linewidths=lw,
                linestyles=ls,
                alpha=1.0 if n <= 300 else 0.5,
            )
        )
        stage_handles.append(
            Line2D([], [], color="gray", ls=ls, label=f"stage {s['index']}: {s['from']} \u2192 {s['to']}")
        )
    ms = _marker_size(n)
    form_handles = []
    for k, name in enumerate(data.formation_names):
        sl = data.slots(k)
        pts.append(sl)
        mk = _FORMATION_MARKERS[k % len(_FORMATION_MARKERS)]
        ax.scatter(
            *sl.T,
            s=ms,
            marker=mk,
            facecolors="white" if k == 0 else "black",
            edgecolors="black",
            linewidths=0.7,
            depthshade=False,
        )
        form_handles.append(
            Line2D(
                [],
                [],
                ls="",
                marker=mk,
                mfc="white" if k == 0 else "black",
                mec="black",
                label=f"formation {k}: {name}",
            )
        )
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
    _side_legend(
        fig,
        _layer_handles(cmap, data.layer_spacing_m, stage_handles + form_handles),
        "altitude layer / stage / formation",
    )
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
        lc = LineCollection(
            [routes[i][:, :2] for i in order],
            colors=[pal[int(rising[i])] for i in order],
            linewidths=lw,
            alpha=1.0 if n <= 300 else 0.6,
        )
        lc.set_gid("routes")
        ax.add_collection(lc)
        starts = np.array([r[0] for r in routes])
        slots = data.slots(k + 1)
        ax.scatter(
            starts[:, 0],
            starts[:, 1],
            s=ms,
            marker="o",
            facecolors="white",
            edgecolors="black",
            linewidths=0.7,
            zorder=3,
        )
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
    extra = [
        Line2D([], [], ls="", marker="o", mfc="white", mec="black", label="start"),
        Line2D([], [], ls="", marker="^", color="black", label="slot"),
    ]
    fig.legend(
        handles=_layer_handles(cmap, data.layer_spacing_m, extra),
        loc="lower center",
        ncol=ncol,
        fontsize=8,
        frameon=False,
    )
    fig.suptitle(f"Top view of the routes ({n} UAVs)", fontsize=11)
    fig.tight_layout(rect=(0, legend_in / fig_h, 1, 1 - 0.35 / fig_h))
    return fig


def separation_figure(data: PlanData, t_s=None, dmin_m=None):
    """Smallest distance between any two UAVs over time, with the safe distance, the stage boundaries and the
    verifier's exact minimum (from ``plan.json``) marked. ``t_s``/``dmin_m`` default to
    :func:`separation_times` and :func:`min_distance_curve`."""
    if t_s is None:
        t_s = separation_times(data)
    vz = (data.plan.get("scenario") or {}).get("vertical_safe_distance_m")
    if dmin_m is None:
        dmin_m = min_distance_curve(data.waypoints, t_s, z_scale=1.0 if not vz else data.safe_distance_m / vz)
    safe = data.safe_distance_m
    fig = _new_figure(10.0, 4.8)
    ax = fig.add_subplot()
    finite = np.isfinite(dmin_m)
    ax.plot(
        t_s[finite],
        dmin_m[finite],
        color="tab:blue",
        lw=1.3,
        label="min distance between any two UAVs",
        gid="min-distance",
    )
    ax.axhline(safe, color="tab:red", ls="--", lw=1.2, label=f"safe distance {safe:g} m")
    top = float(np.nanmax(dmin_m[finite])) if finite.any() else 2 * safe
    ax.axhspan(0, safe, color="tab:red", alpha=0.07, lw=0)
    for s in data.stages:
        t0 = float(s["start_time_s"])
        ax.axvline(t0, color="0.4", ls=":", lw=1.0)
        ax.text(
            t0,
            1.0,
            f" stage {s['index']}",
            transform=ax.get_xaxis_transform(),
            va="top",
            ha="left",
            fontsize=8,
            color="0.3",
        )
    ax.axvline(float(data.stages[-1]["end_time_s"]), color="0.4", ls=":", lw=1.0, label="stage boundaries")
    v = data.plan.get("verification") or {}
    if v.get("min_separation_m") is not None:
        d, t = float(v["min_separation_m"]), float(v["t_s"])
        pair = v.get("pair", ["?", "?"])
        ax.plot(
            [t],
            [d],
            marker="o",
            ms=8,
            mfc="none",
            mec="black",
            mew=1.5,
            ls="",
            gid="exact-minimum",
            label=f"exact minimum {d:.3f} m (UAV {pair[0]} & {pair[1]}, t = {t:.2f} s)",
        )
    elif not finite.any():
        ax.text(0.5, 0.5, "one UAV: no pairs to separate", transform=ax.transAxes, ha="center")
    ax.set_ylim(0, max(top, safe) * 1.15)
    ax.set_xlim(0, max(data.duration_s, 1e-9))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance (m)" if not vz else f"distance with z scaled by {safe:g}/{vz:g} (m)")
    ax.set_title(
        f"Minimum separation over time ({data.n_uavs} UAVs, nearest neighbour at {len(t_s)} instants)", fontsize=10
    )
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------------------------- writing


def _save(fig, path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI, facecolor="white")


def write_static_figures(data: PlanData, out_dir) -> list[Path]:
    """Write ``figures/stage_<k>.png``, ``mission.png``, ``top_view.png`` and ``separation.png`` into ``out_dir``;
    returns the paths written."""
    out = Path(out_dir)
    written = []
    for k in range(len(data.stages)):
        p = out / "figures" / f"stage_{data.stages[k]['index']}.png"
        _save(stage_figure(data, k), p)
        written.append(p)
    for name, make in (("mission", mission_figure), ("top_view", top_view_figure), ("separation", separation_figure)):
        p = out / "figures" / f"{name}.png"
        _save(make(data), p)
        written.append(p)
    return written
