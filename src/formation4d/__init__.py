"""formation4d: 4D trajectory planning for multi-UAV formation changes, verified exactly.

API map (each name lives in the module in brackets):

* formations -- ``line``, ``circle``, ``triangle``, ``grid``, ``sphere``, ``from_csv``  [formations]
* ``assign(starts, goals, cost) -> Assignment``                                      [assignment]
* ``segment_distance``, ``closest_approach``                                          [geometry]
* ``plan(formations, safe_distance_m=..., ...) -> Plan``                              [plan]
* ``verify(plan_or_waypoints, safe_distance_m=..., ...) -> VerificationReport``        [verify]
* ``load_scenario(path) -> Scenario``, ``demo_scenario()``                            [scenario]
* errors: ``FormationError`` (base), ``InputError``, ``UnsafePlanError``              [errors]
"""

__version__ = "0.1.0"

from .assignment import Assignment, assign  # noqa: E402
from .errors import FormationError, InputError, UnsafePlanError  # noqa: E402
from .formations import circle, from_csv, grid, line, sphere, triangle  # noqa: E402
from .geometry import closest_approach, segment_distance  # noqa: E402
from .params import Limits  # noqa: E402
from .plan import Plan, StagePlan, plan  # noqa: E402
from .scenario import Scenario, demo_scenario, load_scenario  # noqa: E402
from .verify import VerificationReport, verify  # noqa: E402

__all__ = [
    "__version__",
    "Assignment",
    "assign",
    "FormationError",
    "InputError",
    "UnsafePlanError",
    "line",
    "circle",
    "triangle",
    "grid",
    "sphere",
    "from_csv",
    "segment_distance",
    "closest_approach",
    "Limits",
    "Plan",
    "StagePlan",
    "plan",
    "Scenario",
    "load_scenario",
    "demo_scenario",
    "VerificationReport",
    "verify",
]
