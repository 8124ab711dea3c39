"""``formation4d demo``: plan the embedded 10-UAV one-line -> circle -> triangle demo (figures by default)."""

from __future__ import annotations

from ..scenario import demo_scenario
from .args import add_outputs, add_planner, resolve_settings
from .plan import run_plan

__all__ = ["add_parser", "cmd_demo"]


def add_parser(subparsers):
    d = subparsers.add_parser("demo", help="plan the embedded 10-UAV one-line -> circle -> triangle demo")
    add_planner(d)
    add_outputs(d, figures_default=True, out_default="formation4d-demo")
    d.set_defaults(func=cmd_demo, figures_optional=True)
    return d


def cmd_demo(args) -> int:
    sc = demo_scenario()
    return run_plan(args, sc.formations, sc.formation_names, resolve_settings(args, sc.settings), sc.name, sc.origin)
