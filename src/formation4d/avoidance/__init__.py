"""Avoidance methods: turn one stage's straight moves (start -> assigned slot) into a timed motion.

Every method is a pure function ``method(starts, goals, limits) -> StageMotion``; ``METHODS`` maps the names the
CLI accepts to them.
"""

from __future__ import annotations

from .base import StageMotion, straight
from .paper import paper

__all__ = ["StageMotion", "METHODS", "straight", "paper"]

METHODS = {"paper": paper, "straight": straight}
"""Method by name: ``paper`` (Zhang et al. 2022, faithful) and ``straight`` (synchronized straight lines, no
avoidance: CAPT's motion, safe by proof when slots are spaced at least sqrt(2) d_safe and the cost is squared)."""
