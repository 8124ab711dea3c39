"""The planner's progress (:mod:`formation4d.progress` events) rendered on stderr: one line when a stage or a
step starts, and a tqdm bar for a step that says how many units it has (when tqdm is installed)."""

from __future__ import annotations

import sys

__all__ = ["ProgressPrinter"]


class ProgressPrinter:
    """A ``progress`` callable for :func:`formation4d.plan.plan`: lines on ``stream``, bars where known."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        self._key = None
        self._bar = None

    def __call__(self, event) -> None:
        key = (event.stage, event.step)
        if key != self._key:
            self.close()
            self._key = key
            if event.total:
                try:
                    from tqdm import tqdm
                except ImportError:
                    tqdm = None
                if tqdm is not None:
                    where = f"stage {event.stage}/{event.stages}" if event.stage else "plan"
                    self._bar = tqdm(total=event.total, desc=f"{where}: {event.step}", file=self.stream, leave=False)
            if self._bar is None:
                print(str(event), file=self.stream, flush=True)
        if self._bar is not None:
            self._bar.n = event.done
            self._bar.refresh()

    def close(self) -> None:
        """Close an open bar (call at the end of the run)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
