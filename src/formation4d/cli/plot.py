"""``formation4d plot DIR``: write ``DIR/figures/*.png`` and ``DIR/view.html`` for an existing plan folder.

Reads only ``DIR/trajectories.csv`` and ``DIR/plan.json``; writes through
:func:`formation4d.files.write_outputs` (all or nothing: a failure leaves the folder as it was).
"""

from __future__ import annotations

import time
from pathlib import Path

from ..errors import InputError
from ..files import STORE, current_generation, write_outputs

__all__ = ["add_parser", "cmd_plot"]


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("plot", help="write DIR/figures/*.png and DIR/view.html for a plan folder")
    p.add_argument("dir", metavar="DIR", help="a plan folder holding trajectories.csv and plan.json")
    p.set_defaults(func=cmd_plot)


def cmd_plot(args) -> int:
    plan_dir = Path(args.dir)
    if not plan_dir.is_dir():
        raise InputError(f"{plan_dir}: no such folder")
    from ..plotting import load_plan_dir, write_figures  # the edge: matplotlib/plotly only when asked

    gen = current_generation(plan_dir)  # read one plan even if another run replaces it meanwhile
    src = plan_dir if gen is None else plan_dir / STORE / gen
    load_plan_dir(src)  # bad input fails here, before any file is written
    t0 = time.perf_counter()
    written = write_outputs(plan_dir, {}, [lambda tmp: write_figures(src, out_dir=tmp)], expect=gen)
    print(
        f"wrote {len(written)} files to {plan_dir} in {time.perf_counter() - t0:.2f} s: "
        + ", ".join(str(p.relative_to(plan_dir)) for p in written)
    )
    return 0
