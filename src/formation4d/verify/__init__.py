"""Independent verification of a plan, from its waypoints alone.

Nothing here reads planner state: the input is the timeline (every UAV's timed waypoints) or the trajectory
(every UAV's polynomial pieces) and the limits. The separation check is exact in continuous time:

* **Linear timelines** (``trajectories.csv``): on the shared time grid every UAV moves linearly between two
  consecutive instants. Per interval (:func:`synchronous_closest`), a kinetic broad phase
  (:func:`formation4d.geometry.moving_candidates`: one k-d tree over every UAV's (start, end), node boxes
  interpolated over the interval; sub-intervals with a cKDTree each where the motions do not move together)
  keeps exactly the pairs that come within ``max(U, d_safe)`` (U = the smallest distance found so far or at the
  interval's ends -- an upper bound of the minimum), and the closed-form closest approach of each kept pair over
  the interval is taken.
* **Polynomial trajectories** (``segments.csv``, :func:`min_separation_trajectory`): runs of pieces in which
  every UAV is at ``P_i + S(t) D_i`` with one scalar law S for all (a shared time law: the planner's default)
  are found from the coefficients and checked as the straight segment from min S to max S -- the relative
  positions a pair takes are exactly that segment's. Other pieces go pair by pair (small fleets, few pieces) or
  through a windowed broad phase (reach balls per window and per piece, a cKDTree), then the exact roots of
  d|r|^2/dt.

Pairs left out are provably farther apart than the minimum found, so the minimum, its pair and its instant are
exact, and every pair closer than the safe distance is found. Hovering UAVs (holding at a start or a slot while
others move) are included because every UAV is on the grid all the time.

The room (each module imports only those above it):

* ``report``     -- the result types: ``SeparationResult``, ``FormationCheck``, ``SpeedCheck``, ``MarginCheck``,
  ``VerificationReport``
* ``zone``       -- the safety zone's vertical scaling (a taller zone for downwash is a sphere in scaled z)
* ``linear``     -- timelines and waypoints: ``min_separation``, ``verify_timeline``, ``verify_waypoints``, ...
* ``polynomial`` -- exact trajectories: shared straight runs, ``min_separation_trajectory``
* ``dynamics``   -- ``check_dynamics`` against ``DynamicLimits``
* ``margins``    -- ``timing_margins``: the stated position and timing errors as a conservative bound
* this package   -- ``verify_trajectory`` and ``verify`` (a plan or waypoints), the public entry points
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

from ..trajectory import Trajectory
from .dynamics import DynamicLimits, check_dynamics
from .linear import (
    check_formations,
    check_speeds,
    min_separation,
    synchronous_closest,
    verify_timeline,
    verify_waypoints,
)
from .margins import timing_margins
from .polynomial import min_separation_trajectory
from .report import TOLERANCE_M, FormationCheck, MarginCheck, SeparationResult, SpeedCheck, VerificationReport
from .zone import scaled_trajectory, vertical_scale

__all__ = [
    "SeparationResult",
    "FormationCheck",
    "SpeedCheck",
    "VerificationReport",
    "MarginCheck",
    "DynamicLimits",
    "synchronous_closest",
    "min_separation",
    "check_formations",
    "check_speeds",
    "verify_timeline",
    "verify_waypoints",
    "min_separation_trajectory",
    "check_dynamics",
    "verify_trajectory",
    "vertical_scale",
    "scaled_trajectory",
    "timing_margins",
    "verify",
    "TOLERANCE_M",
]


PARALLEL_CHECKS_MIN_CELLS = 200_000
"""From this many (UAV, piece) cells :func:`verify_trajectory` checks the formations and the dynamics on a second
thread while the separation is checked (the three are independent and only read the trajectory; numpy's array
loops, cKDTree's queries and the kinetic broad phase's kernels, ``nogil``, release the GIL). At 16,000 UAVs the
two were a third of the verification's CPU (0.4 s of 1.3 s, ``16000:479:11``), the formations ~0.2 s and the
dynamics, compiled since, ~0.06 s; below this a thread costs more than it saves."""


def verify_trajectory(
    traj: Trajectory, safe_distance_m, formations=(), limits: DynamicLimits | None = None, vertical_safe_distance_m=None
) -> VerificationReport:
    """Verify a piecewise-polynomial trajectory exactly: separation (in the zone's metric), formations formed (at
    breakpoints), and against ``limits`` (None: none) speeds, accelerations, jerk and velocity continuity."""
    lim = DynamicLimits() if limits is None else limits
    k = vertical_scale(safe_distance_m, vertical_safe_distance_m)

    def others():  # formations and dynamics: independent of the separation, read-only on the trajectory
        forms = check_formations(traj.times_s, traj.at_breaks(), formations) if len(formations) else ()
        dyn = check_dynamics(
            traj, lim.speed_mps, lim.climb_speed_mps, lim.accel_mps2, lim.climb_accel_mps2, lim.jerk_mps3
        )
        return forms, dyn

    if traj.n_uavs * traj.n_pieces < PARALLEL_CHECKS_MIN_CELLS:
        forms, dyn = others()
        sep = min_separation_trajectory(scaled_trajectory(traj, k), safe_distance_m)
    else:  # on a second thread: numpy's array loops and the compiled kernels release the GIL, so the checks share
        # the cores (the side thread's dynamics kernel is the only parallel numba launch meanwhile: the separation's
        # kernels are serial, so even numba's workqueue layer, not thread-safe, is never entered twice at once)
        with ThreadPoolExecutor(1) as ex:
            side = ex.submit(others)
            sep = min_separation_trajectory(scaled_trajectory(traj, k), safe_distance_m)
            forms, dyn = side.result()
    return VerificationReport(
        float(safe_distance_m),
        sep,
        forms,
        dyn,
        traj.duration_s,
        traj.n_uavs,
        vertical_safe_distance_m=None if k == 1.0 else float(vertical_safe_distance_m),
    )


def verify(
    plan_or_waypoints, safe_distance_m=None, formations=None, speed_mps=None, climb_speed_mps=None
) -> VerificationReport:
    """Verify a :class:`~formation4d.plan.Plan` or per-UAV ``[(t_s, xyz_m), ...]`` waypoints.

    For a Plan, limits and formations default to the plan's own; only its waypoints are examined.
    """
    wps = getattr(plan_or_waypoints, "waypoints", plan_or_waypoints)
    lim = getattr(plan_or_waypoints, "limits", None)
    if lim is not None:
        safe_distance_m = lim.safe_distance_m if safe_distance_m is None else safe_distance_m
        speed_mps = lim.speed_mps if speed_mps is None else speed_mps
        climb_speed_mps = lim.climb_speed_mps if climb_speed_mps is None else climb_speed_mps
        if formations is None:
            formations = plan_or_waypoints.formations
    if safe_distance_m is None:
        raise TypeError("verify() needs safe_distance_m for bare waypoints")
    return verify_waypoints(
        [w[0] for w in wps],
        [w[1] for w in wps],
        safe_distance_m,
        formations=formations or (),
        speed_mps=speed_mps,
        climb_speed_mps=climb_speed_mps,
    )
