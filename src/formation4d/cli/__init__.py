"""The ``formation4d`` command: one module per subcommand, the argument helpers they share in :mod:`.args`.

Every FormationError is caught here, once, and becomes an exit status: 0 done; 1 no safe plan could be made
(nothing written as the plan); 2 bad input or arguments (one line on stderr saying what and where; nothing
written).

Each module of :data:`COMMANDS` has ``add_parser(subparsers)``, which adds its subcommand and sets
``func(args) -> int``; ``formation4d --help`` lists them in this order.
"""

from __future__ import annotations

import sys

from .. import __version__
from ..errors import FormationError
from . import compare_assignment, compare_methods, demo, export, plan, plot, verify
from .args import Parser, parse_origin, positive_number
from .compare_methods import method_table
from .plan import plan_files

__all__ = ["main", "build_parser", "COMMANDS", "plan_files", "parse_origin", "positive_number", "method_table"]

COMMANDS = (demo, plan, verify, compare_methods, plot, compare_assignment, export)
"""The subcommand modules, in the order of ``formation4d --help``."""


def build_parser() -> Parser:
    parser = Parser(prog="formation4d", description="Plan verified 4D trajectories for multi-UAV formation changes.")
    parser.add_argument("--version", action="version", version=f"formation4d {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


_EXTRAS = {"matplotlib": "plot", "plotly": "plot", "pymap3d": "export", "lxml": "export", "tqdm": "fast"}


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except FormationError as exc:
        print(f"formation4d: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except ModuleNotFoundError as exc:  # an optional extra is not installed
        if exc.name not in _EXTRAS:
            raise
        print(f"formation4d: error: this needs {exc.name}: pip install 'formation4d[{_EXTRAS[exc.name]}]'",
              file=sys.stderr)
        return 2
