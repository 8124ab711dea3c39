"""The ``formation4d`` command: one module per subcommand, the argument helpers they share in :mod:`.args`.

Every error is caught here, once, and becomes an exit status: 0 done; 1 no safe plan could be made (nothing
written as the plan); 2 bad input or arguments (one line on stderr saying what and where; nothing written); 3 an
internal error, that is a bug (one line saying so and how to report it; the traceback only with ``--debug``).

Each module of :data:`COMMANDS` has ``add_parser(subparsers)``, which adds its subcommand and sets
``func(args) -> int``; ``formation4d --help`` lists them in this order.
"""

from __future__ import annotations

import sys

from .. import __version__
from ..errors import FormationError
from . import compare_assignment, compare_methods, demo, export, plan, plot, replan, simulate, verify
from .args import Parser, parse_origin, positive_number
from .compare_methods import method_table
from .plan import plan_files

__all__ = [
    "main",
    "build_parser",
    "COMMANDS",
    "plan_files",
    "parse_origin",
    "positive_number",
    "method_table",
    "EXIT_BUG",
    "REPORT_HOW",
]

COMMANDS = (demo, plan, verify, compare_methods, plot, compare_assignment, export, simulate, replan)
"""The subcommand modules, in the order of ``formation4d --help``."""

EXIT_BUG = 3
"""Exit status of an unexpected internal error (a bug in formation4d, never the input's fault)."""
REPORT_HOW = (
    "please report it to the formation4d maintainers (the project's issue tracker) with the "
    "formation4d version, the command line, its input files and the --debug traceback"
)
"""How bugs are reported (said on every exit 3)."""


def build_parser() -> Parser:
    parser = Parser(
        prog="formation4d",
        description="Plan verified 4D trajectories for multi-UAV formation changes.",
        epilog="Exit status: 0 done; 1 no safe plan could be made; 2 bad input or arguments; "
        "3 internal error (a bug: rerun with --debug for the traceback and report it).",
    )
    parser.add_argument("--version", action="version", version=f"formation4d {__version__}")
    parser.add_argument(
        "--debug", action="store_true", help="on an internal error (exit 3) print the full Python traceback"
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


_EXTRAS = {"matplotlib": "plot", "plotly": "plot", "pymap3d": "export", "lxml": "export", "tqdm": "fast"}


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(None if argv is None else [str(a) for a in argv])
    try:
        return args.func(args)
    except FormationError as exc:
        print(f"formation4d: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except ModuleNotFoundError as exc:  # an optional extra is not installed
        if exc.name not in _EXTRAS:
            return _bug(exc, args.debug)
        print(
            f"formation4d: error: this needs {exc.name}: pip install 'formation4d[{_EXTRAS[exc.name]}]'",
            file=sys.stderr,
        )
        return 2
    except BrokenPipeError:  # the reader of stdout went away (`| head`): what was to be written was written
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        print("formation4d: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the one place where anything unexpected becomes exit 3
        return _bug(exc, args.debug)


def _bug(exc: BaseException, debug: bool) -> int:
    if debug:
        import traceback

        traceback.print_exception(exc, file=sys.stderr)
    what = f"{type(exc).__name__}: {exc}".splitlines()[0][:200] if str(exc) else type(exc).__name__
    print(
        f"formation4d: internal error (a bug in formation4d {__version__}, not in your input): {what}; "
        f"{REPORT_HOW}" + ("" if debug else " (rerun with formation4d --debug ... to see it)"),
        file=sys.stderr,
    )
    return EXIT_BUG
