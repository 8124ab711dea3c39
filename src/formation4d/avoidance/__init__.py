"""Avoidance methods: turn one stage's straight moves (start -> assigned slot) into a timed motion.

Every method is a pure function ``method(starts, goals, limits) -> StageMotion``; ``METHODS`` maps the names the
CLI accepts to them.
"""

from __future__ import annotations

from .base import StageMotion, straight
from .layers import STRATEGIES, auto, layers, stagger
from .paper import paper
from .sequential import sequential

__all__ = [
    "StageMotion",
    "METHODS",
    "STRATEGIES",
    "straight",
    "paper",
    "layers",
    "stagger",
    "auto",
    "sequential",
    "get_method",
]

METHODS = {"layers": layers, "paper": paper, "straight": straight}
"""Method by name: ``paper`` (Zhang et al. 2022, faithful) and ``straight`` (synchronized straight lines, no
avoidance: CAPT's motion, safe by proof when slots are spaced at least sqrt(2) d_safe and the cost is squared)
and ``layers`` (exact 4D, fewest altitude layers; strategies ``altitude``, ``stagger``, ``auto``)."""


def get_method(method: str, strategy: str | None = None):
    """The avoidance function for a method name and (for ``layers``) a strategy name."""
    from ..errors import InputError

    if method not in METHODS:
        raise InputError(f"unknown method {method!r}, expected one of {', '.join(sorted(METHODS))}")
    if method == "layers":
        strategy = strategy or "altitude"
        if strategy not in STRATEGIES:
            raise InputError(f"unknown strategy {strategy!r}, expected one of {', '.join(STRATEGIES)}")
        return STRATEGIES[strategy]
    if strategy not in (None, "altitude"):
        raise InputError(f"--strategy {strategy} applies to --method layers only, not {method}")
    return METHODS[method]
