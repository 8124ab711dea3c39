"""Figures and the interactive view of a plan folder (an edge of the package: the core never imports this).

Everything here is drawn from the two files of a plan folder, ``trajectories.csv`` and ``plan.json``, and
nothing else, so a folder written earlier (or by another tool in the same format) plots the same way.

* :mod:`.data` -- the folder read back (:class:`PlanData`, :func:`load_plan_dir`), layer colours, stage routes
* :mod:`.figures` -- the static figures (matplotlib): ``figures/stage_<k>.png``, ``mission.png``,
  ``top_view.png``, ``separation.png``
* :mod:`.view` -- the interactive ``view.html`` (plotly)

:func:`write_figures` writes both; neither :mod:`.figures` nor :mod:`.view` imports the other's library.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import require_modules
from .data import PlanData, layer_colours, layer_palette, load_plan_dir, stage_routes
from .figures import (
    LABEL_LIMIT,
    SEPARATION_BUDGET,
    SEPARATION_MAX_SAMPLES,
    SEPARATION_MIN_SAMPLES,
    min_distance_curve,
    mission_figure,
    separation_figure,
    separation_times,
    stage_figure,
    top_view_figure,
    write_static_figures,
)
from .view import VIEW_MAX_FRAMES, VIEW_MIN_FRAMES, VIEW_POINT_BUDGET, view_figure, view_html, view_times, write_view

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


def require_plot_libraries():
    """InputError (one line) when matplotlib or plotly is missing."""
    require_modules("plot", "matplotlib", "plotly", what="figures", hint=" (or pass --no-figures)")


def write_figures(plan_dir, out_dir=None) -> list[Path]:
    """Read ``plan_dir/trajectories.csv`` and ``plan_dir/plan.json`` and write ``figures/*.png`` and
    ``view.html`` into ``out_dir`` (default ``plan_dir``). Returns the paths written."""
    require_plot_libraries()
    data = load_plan_dir(plan_dir)
    out = Path(plan_dir if out_dir is None else out_dir)
    return write_static_figures(data, out) + [write_view(data, out)]
