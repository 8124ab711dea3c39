"""Progress of a long run, reported by the core and rendered by the edges (the core never prints).

The protocol is one callable, ``progress(event: Progress) -> None``. :func:`formation4d.plan.plan` takes it as
``progress`` and installs it for the run with :func:`reporting`; any step of the core then reports through
:func:`emit` without the callable being threaded through every signature (a :mod:`contextvars` variable, so
concurrent runs in threads or tasks do not see each other's). With no callable installed :func:`emit` costs
one lookup and does nothing. A large plan reports from two threads (its assignments run ahead of the avoidance);
the callable is called from one at a time, each event attributed to its own thread's stage.

Events: a step starting (``done=0``), advancing (``done`` of ``total`` units, e.g. column-generation rounds or
time-law phases; ``total=None`` when unknown) and a stage finished (``step="done"``, ``message`` the one-line
summary ``plan`` has always reported). ``str(event)`` is that one line, so a callable that prints what it gets
keeps working. The CLI renders events as lines and, where a step has a ``total``, a tqdm bar
(:mod:`formation4d.cli.progress`).
"""

from __future__ import annotations

import contextlib
import contextvars
import threading
from dataclasses import dataclass

__all__ = ["Progress", "reporting", "emit", "set_stage"]


@dataclass(frozen=True)
class Progress:
    """One progress event of a run."""

    step: str
    """What is running: ``"assignment"``, ``"avoidance"``, ``"time law"``, ``"verification"``, ... or
    ``"done"`` when a stage has finished."""
    stage: int | None = None
    """The stage (1-based) the step belongs to; None for whole-plan steps (the time law, the verification)."""
    stages: int | None = None
    """How many stages the run plans."""
    done: int = 0
    """Units of the step done so far."""
    total: int | None = None
    """Units the step has at most (None: not known in advance)."""
    message: str = ""
    """A human-readable detail (the stage summary for ``"done"``)."""

    def __str__(self) -> str:
        where = f"stage {self.stage}" + (f"/{self.stages}" if self.stages else "") if self.stage else "plan"
        if self.step == "done":
            return self.message or f"{where}: done"
        count = f" {self.done}/{self.total}" if self.total else (f" {self.done}" if self.done else "")
        return f"{where}: {self.step}{count}" + (f" ({self.message})" if self.message else "")


_SINK: contextvars.ContextVar = contextvars.ContextVar("formation4d_progress", default=None)
_WHERE: contextvars.ContextVar = contextvars.ContextVar("formation4d_progress_stage", default=(None, None))


@contextlib.contextmanager
def reporting(callback):
    """Install ``callback`` (or None: nothing reported) for the calls made inside the ``with`` block."""
    token = _SINK.set(callback)
    where = _WHERE.set((None, None))
    try:
        yield
    finally:
        _WHERE.reset(where)
        _SINK.reset(token)


def set_stage(stage: int | None, stages: int | None = None) -> None:
    """Attribute the events emitted from now on (until the next call or the end of the :func:`reporting` block)
    to ``stage`` (of ``stages``)."""
    _WHERE.set((stage, stages))


def emit(step: str, done: int = 0, total: int | None = None, message: str = "") -> None:
    """Report ``step`` to the installed callable (if any), in the current stage."""
    sink = _SINK.get()
    if sink is None:
        return
    stage, stages = _WHERE.get()
    with _ONE_AT_A_TIME:
        sink(Progress(step, stage, stages, int(done), None if total is None else int(total), message))


_ONE_AT_A_TIME = threading.RLock()
"""The callable is called from one thread at a time: a large plan's assignments run in a thread of their own,
ahead of the avoidance (:func:`formation4d.plan._assigned_ahead`), and a renderer need not be thread-safe."""
