"""The time-law stage: from an avoidance method's timed path to a smooth, acceleration-limited trajectory.

* :mod:`.profiles` -- one-dimensional rest-to-rest profiles (trapezoid; S-curve with a jerk limit).
* :mod:`.smooth` -- a stage's motion phase by phase: every UAV of a phase follows one shared profile.
* :mod:`.departures` -- the mission profile's per-UAV departures: when a UAV flies its leg inside a phase.
* :mod:`.clearance` -- timing margins: guard holds at phase boundaries, departure delays, slowing last.
* :mod:`.bound` -- the acceleration-aware makespan lower bound (a bottleneck assignment).
* :mod:`.brake` -- braking to rest along the current path (a show interrupted mid-transition).
"""

from .bound import MakespanBound, makespan_bound, rest_to_rest_times
from .profiles import Profile, rest_to_rest, rest_to_rest_time, stretched
from .smooth import PROFILES, leg_profile, smooth_duration_s, smooth_stage

__all__ = [
    "Profile",
    "rest_to_rest",
    "rest_to_rest_time",
    "stretched",
    "smooth_stage",
    "smooth_duration_s",
    "PROFILES",
    "leg_profile",
    "MakespanBound",
    "makespan_bound",
    "rest_to_rest_times",
]
