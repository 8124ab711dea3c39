"""The one exception family of formation4d; the CLI catches :class:`FormationError` once.

Each subclass carries the CLI exit status it maps to:

* :class:`InputError` (2) -- bad input or arguments: a file, a column, a number, a count, a limit.
* :class:`UnsafePlanError` (1) -- the chosen method could not make a plan that verifies.
"""

from __future__ import annotations

__all__ = ["FormationError", "InputError", "UnsafePlanError", "require_modules"]


class FormationError(ValueError):
    """Base class of every error formation4d raises on purpose."""

    exit_status = 2


class InputError(FormationError):
    """Bad input: the message says what was expected, what came, and where."""

    exit_status = 2


class UnsafePlanError(FormationError):
    """No safe plan: the message names the closest pair and the instant.

    ``report`` is the :class:`formation4d.verify.VerificationReport` of the rejected plan and ``plan`` the
    rejected :class:`formation4d.plan.Plan` itself (for ``--keep-unsafe``).
    """

    exit_status = 1

    def __init__(self, message: str, report=None, plan=None):
        super().__init__(message)
        self.report = report
        self.plan = plan


def require_modules(extra: str, *modules: str, what: str, hint: str = "") -> None:
    """Raise :class:`InputError` naming the pip extra when any optional module is missing (checked before work
    starts, so nothing is planned or written in vain)."""
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise InputError(f"{what} need {' and '.join(missing)}: pip install 'formation4d[{extra}]'{hint}")
