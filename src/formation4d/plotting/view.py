"""The interactive view of a plan folder: ``view.html``, one self-contained page (plotly, its JavaScript
inlined) with a 3D scene, a play button and a time slider moving every UAV along its plan; hovering a UAV shows
its number, position and time.

Big fleets are thinned, never truncated: the view has at most :data:`VIEW_POINT_BUDGET` UAV-frames (between
:data:`VIEW_MIN_FRAMES` and :data:`VIEW_MAX_FRAMES` frames), positions as float32.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..timeline import positions_at
from .data import PlanData, layer_label, layer_palette, stage_routes

__all__ = [
    "VIEW_POINT_BUDGET",
    "VIEW_MIN_FRAMES",
    "VIEW_MAX_FRAMES",
    "view_times",
    "view_figure",
    "view_html",
    "write_view",
]

VIEW_POINT_BUDGET = 200_000
"""At most this many UAV positions over all frames of ``view.html`` (frames = budget / N, clipped)."""
VIEW_MIN_FRAMES = 30
VIEW_MAX_FRAMES = 240
VIEW_DIV_ID = "formation4d-view"


def _hex(rgba) -> str:
    return "#{:02x}{:02x}{:02x}".format(*(int(round(255 * v)) for v in rgba[:3]))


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
        traces.append(
            go.Scatter3d(
                x=xs,
                y=ys,
                z=zs,
                mode="lines",
                name=layer_label(c, data.layer_spacing_m),
                line=dict(color=hexes[c], width=3 if n <= 300 else 1),
                opacity=0.55 if n <= 300 else 0.3,
                hoverinfo="skip",
            )
        )
    for k, name in enumerate(data.formation_names):
        sl = data.slots(k)
        traces.append(
            go.Scatter3d(
                x=sl[:, 0],
                y=sl[:, 1],
                z=sl[:, 2],
                mode="markers",
                name=f"formation {k}: {name}",
                marker=dict(size=3 if n <= 300 else 1.5, color="black", symbol="diamond-open"),
                hoverinfo="skip",
                visible=True if k in (0, len(data.formation_names) - 1) else "legendonly",
            )
        )
    uav_trace = len(traces)
    stage_of_frame = [_stage_at(data, float(t)) for t in times]
    # integer rising number c maps exactly onto the stop c / cmax, i.e. its layer's colour
    colorscale = (
        [[i / max(len(hexes) - 1, 1), h] for i, h in enumerate(hexes)]
        if len(hexes) > 1
        else [[0, hexes[0]], [1, hexes[0]]]
    )
    cmax = max(len(hexes) - 1, 1)

    def uav_data(f: int):
        r = data.rising(stage_of_frame[f]).astype(np.int16)
        return go.Scatter3d(
            x=pos[:, f, 0],
            y=pos[:, f, 1],
            z=pos[:, f, 2],
            marker=dict(color=r, colorscale=colorscale, cmin=0, cmax=cmax),
            hovertemplate=(
                "UAV %{customdata}<br>x %{x:.2f} m<br>y %{y:.2f} m<br>z %{z:.2f} m"
                f"<br>t {times[f]:.2f} s<extra></extra>"
            ),
        )

    first = uav_data(0)
    first.update(
        mode="markers",
        name="UAVs (colour: layer of the stage in flight)",
        customdata=np.arange(1, n + 1),
        marker=dict(size=5 if n <= 50 else 3 if n <= 300 else 2, line=dict(width=0)),
    )
    traces.append(first)
    frames = [go.Frame(name=str(f), data=[uav_data(f)], traces=[uav_trace]) for f in range(len(times))]
    allp = np.concatenate(
        [np.concatenate(stage_routes(data.waypoints, 0.0, data.duration_s))]
        + [data.slots(k) for k in range(len(data.formation_names))]
    )
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    h = max(span[0], span[1])
    aspect = dict(x=span[0] / h, y=span[1] / h, z=max(span[2] / h, 0.35))
    frame_ms = int(np.clip(1000.0 * data.duration_s / max(len(times) - 1, 1), 40, 250))
    play = dict(
        frame=dict(duration=frame_ms, redraw=True), fromcurrent=True, transition=dict(duration=0), mode="immediate"
    )
    steps = [
        dict(
            method="animate",
            label=f"{t:.1f}",
            args=[[str(f)], dict(frame=dict(duration=0, redraw=True), mode="immediate", transition=dict(duration=0))],
        )
        for f, t in enumerate(times)
    ]
    title = (
        f"{data.plan['scenario'].get('name') or 'plan'}: {n} UAVs, {len(data.stages)} stage(s), "
        f"{data.duration_s:.1f} s \u2014 {len(times)} frames"
    )
    layout = go.Layout(
        title=dict(text=title, x=0.5),
        scene=dict(
            xaxis_title="x east (m)",
            yaxis_title="y north (m)",
            zaxis_title="altitude (m)",
            aspectmode="manual",
            aspectratio=aspect,
            camera=dict(eye=dict(x=1.0, y=-1.8, z=0.9)),
            domain=dict(x=[0.0, 1.0], y=[0.1, 1.0]),
        ),
        legend=dict(x=0.01, y=0.98, bgcolor="rgba(255,255,255,0.7)"),
        margin=dict(l=0, r=0, t=40, b=0),
        updatemenus=[
            dict(
                type="buttons",
                showactive=False,
                x=0.02,
                y=0.06,
                xanchor="left",
                yanchor="bottom",
                direction="left",
                buttons=[
                    dict(label="\u25b6 Play", method="animate", args=[None, play]),
                    dict(
                        label="\u275a\u275a Pause",
                        method="animate",
                        args=[
                            [None],
                            dict(frame=dict(duration=0, redraw=False), mode="immediate", transition=dict(duration=0)),
                        ],
                    ),
                ],
            )
        ],
        sliders=[
            dict(
                active=0,
                steps=steps,
                x=0.2,
                len=0.78,
                y=0.02,
                yanchor="bottom",
                currentvalue=dict(prefix="t = ", suffix=" s"),
                pad=dict(t=0, b=0),
            )
        ],
        meta=dict(
            formation4d=dict(
                times_s=times.tolist(),
                uav_trace=uav_trace,
                n_uavs=n,
                frame_stage=[int(data.stages[k]["index"]) for k in stage_of_frame],
            )
        ),
    )
    return go.Figure(data=traces, layout=layout, frames=frames)


def view_html(data: PlanData) -> str:
    """``view.html``: one self-contained page (plotly's JavaScript inlined, nothing loaded from the network)."""
    import html

    div = view_figure(data).to_html(
        full_html=False,
        include_plotlyjs=True,
        auto_play=False,
        div_id=VIEW_DIV_ID,
        default_height="100vh",
        default_width="100%",
        config=dict(displaylogo=False, responsive=True),
    )
    title = html.escape(f"formation4d: {data.plan['scenario'].get('name') or 'plan'} ({data.n_uavs} UAVs)")
    return (
        '<!DOCTYPE html>\n<html>\n<head>\n<meta charset="utf-8">\n'
        f"<title>{title}</title>\n"
        "<style>html, body { margin: 0; padding: 0; height: 100%; overflow: hidden; }</style>\n"
        f"</head>\n<body>\n{div}\n</body>\n</html>\n"
    )


def write_view(data: PlanData, out_dir) -> Path:
    """Write ``view.html`` into ``out_dir``; returns its path."""
    p = Path(out_dir) / "view.html"
    p.write_text(view_html(data), encoding="utf-8")
    return p
