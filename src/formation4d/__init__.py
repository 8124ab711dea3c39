"""formation4d: 4D trajectory planning for multi-UAV formation changes, verified exactly.

Layout (the core first; the edges import the core, never the other way round, and nothing imports the CLI):

Core -- pure computation, no files, no CLI, no plotting:

* ``formations``  -- formation generators (line, circle, triangle, grid, sphere), CSV reading and checks
* ``geometry``    -- collision judgement: segment and closest-approach distances, the spatial broad phase
  (its kinetic k-d tree, traversal, leaf pairs and the rows' box tests compiled in ``_kinetic_kernels``, numba)
* ``timeline``    -- every UAV's motion on one shared time grid; positions at any instant
* ``settings``    -- what a plan is asked, each setting defined once (default, bounds, unit, help, CLI flag, TOML
  key, ``plan.json`` echo): ``Limits``, ``Margins``, ``Show``, ``Planner``; ``resolve`` puts flat overrides onto them
* ``progress``    -- what a long run reports: ``Progress`` events the core emits, a callback installed per run
* ``errors``      -- the one exception family (``FormationError`` and its exit statuses)
* ``assignment/`` -- which UAV flies to which slot (paper §3.1)
    * ``costs`` -- the two costs, the cost matrix, the ``Assignment`` result
    * ``dense`` -- ``assign``: the exact solver (scipy), handing big fleets to ``sparse``
    * ``sparse`` -- certified sparse column generation for thousands of UAVs (OR-tools, lapx; its augmenting
      paths and dual sweep compiled in ``_sweep_kernels``)
    * ``scan`` -- the exact k-best scans over all columns, both costs (numba kernels in ``_scan_kernels``)
    * ``auction`` / ``random`` -- the paper's alternatives: Bertsekas' auction, uniform random assignment
    * ``comparison`` -- Hungarian vs auction vs random over many trials (the paper's Tables 1-2)
* ``avoidance/``  -- one stage's straight moves turned into a timed motion
    * ``base`` -- the ``StageMotion`` result and synchronized straight lines (the layer table's bounds and the
      exact pair test compiled in ``_table_kernels``, numba)
    * ``paper`` -- the paper's hierarchical decomposition (§3.2, Steps 1-11)
    * ``layers`` -- exact 4D avoidance: altitude layers, offsets, stagger, auto; pairs a time law left unsafe kept
      apart in space (``apart``); its greedy placements (and the waves' main wave) compiled in ``_greedy_kernels``
    * ``waves`` -- where no layering exists: layers flown in waves, only the conflicting clusters ordered in time
    * ``relay`` -- a stage with no layering flown as two layered sub-stages: through a flat relay grid, or split
      into a vertical and a level leg (a ground grid to tall columns)
    * ``sequential`` -- the last resort: one UAV at a time through a corridor above everyone
    * ``clearance`` -- the layers' pair test when clocks differ (the band of progress fractions)
    * ``ground`` -- take-off and landing as planned motion: a vertical climb first, a vertical descent last
* ``timelaw/``    -- an avoidance method's timed path made smooth and acceleration-limited
    * ``profiles`` -- rest-to-rest profiles (trapezoid; S-curve with a jerk limit)
    * ``smooth`` -- a stage's motion phase by phase, one shared profile per phase
    * ``bound`` -- the acceleration-aware makespan lower bound
    * ``brake`` -- braking the fleet to rest along its paths from a moving state (drones lost mid-transition)
    * ``clearance`` -- timing margins in the time law: guard holds where phases meet, slowing last (a delay's
      first clearing step compiled in ``_delay_kernels``)
    * ``departures`` -- the mission profile's per-UAV departures: where what firmware flies is unsafe, a UAV waits
      at its leg's start (min-conflicts over the failing pairs, judged exactly)
* ``trajectory``  -- piecewise-polynomial trajectories of the whole fleet on shared breakpoints (``RaggedTrajectory``:
  each UAV on its own, for per-UAV work such as a mission flight's timing envelope; the rows sampled in
  ``_rows_kernels``, numba)
* ``verify/``     -- the independent exact check of a plan (from its waypoints or its exact motion)
    * ``report`` -- the result types; ``zone`` -- the safety zone's vertical scaling (downwash)
    * ``linear`` -- timelines and waypoints; ``polynomial`` -- exact trajectories (shared straight runs; their
      residual bound compiled in ``_shared_kernels``)
    * ``dynamics`` -- speeds, accelerations, jerk (compiled in ``_dynamics_kernels``); ``margins`` -- stated
      position and timing errors
    * ``envelope`` -- timing envelopes (start jitter, families of flights): separation proven for every timing in
      them by a windowed segment-to-segment bound (the windows' corners found in ``_window_kernels``)
* ``missions/``   -- PX4 and ArduPilot waypoint missions, pure (no files)
    * ``facts`` -- the firmware facts as one table, each rule cited once (docs/firmware.md for readers)
    * ``geodetic`` -- the local frame placed on the Earth; ``model`` -- how a firmware flies a mission
    * ``encoder`` -- rest points as MAVLink mission items; ``replay`` -- missions read back and flown, Monte Carlo
    * ``family`` -- the family of firmware flights (with or without the jerk limit, acceptance, rounding) between
      its earliest and latest flight: the timing envelope the plan and the export certify
* ``plan``        -- the whole mission: assignment and avoidance per stage, joined, verified
* ``scenario``    -- scenario files (TOML) and the embedded demo (``data/demo.toml``)
* ``compare``     -- the avoidance methods side by side on the same formations

Edges -- files, pictures, other tools' formats, the command line:

* ``files/``      -- reading and writing a plan folder, all or nothing
    * ``formats`` -- ``trajectories.csv``, ``segments.csv``, the waypoint tables; ``plan_file`` -- ``plan.json``
    * ``store`` -- the atomic generation store (manifest, locks, ``write_outputs``)
* ``replan``      -- a plan folder re-planned around drones lost at a formation or an instant (reads the folder;
  above ``plan``, below the CLI)
* ``export/``     -- a plan folder for QGroundControl, Mission Planner, Google Earth, Skybrush, Crazyswarm2,
  Finale 3D (files only; the missions themselves come from ``missions/``)
    * ``source`` -- what the exporters read: rest points, show samples, rows
    * ``qgc_plan``, ``wpl``, ``kml``, ``skybrush``, ``fleet_csv`` -- one writer per format
    * ``crazyswarm`` -- Crazyswarm2 polynomial trajectories per Crazyflie, its fleet file and fly script
    * ``vviz`` -- the show for Finale 3D (``fleet.vviz``, delta-compressed samples of the exact motion)
    * ``field`` -- the field checklist (``FIELD.md``, ``placement.csv``) written with every mission export
* ``simulate``    -- exported missions read back from a plan folder and replayed (``missions.replay``)
* ``dynamics``    -- a plan's exact trajectories flown through multicopter dynamics (rotorpy's model and SE3
  controller, vectorised): tracking error and flown separation
* ``plotting/``   -- figures and the interactive view of a plan folder
    * ``data`` -- the folder read back, layer colours, stage routes
    * ``figures`` -- the static PNG figures (matplotlib); ``view`` -- ``view.html`` (plotly)
* ``cli/``        -- the ``formation4d`` command: ``main`` maps ``FormationError`` to exit statuses
    * ``args`` -- the argument types and groups the commands share
    * ``progress`` -- the planner's progress rendered on stderr (lines, tqdm bars) for long runs
    * ``demo``, ``plan``, ``verify``, ``export``, ``plot``, ``compare_methods``, ``compare_assignment``,
      ``simulate``, ``replan`` -- one module per command

API map (each name lives in the module in brackets):

* formations -- ``line``, ``circle``, ``triangle``, ``grid``, ``sphere``, ``from_csv``  [formations]
* ``assign(starts, goals, cost) -> Assignment``                                      [assignment]
* ``segment_distance``, ``closest_approach``                                          [geometry]
* ``plan(formations, limits, margins, show, planner, **overrides) -> Plan``           [plan]
* ``Limits``, ``Margins``, ``Show``, ``Planner``, ``Settings``                       [settings]
* ``verify(plan_or_waypoints, safe_distance_m=..., ...) -> VerificationReport``        [verify]
* ``load_scenario(path) -> Scenario``, ``demo_scenario()``                            [scenario]
* errors: ``FormationError`` (base), ``InputError``, ``UnsafePlanError``              [errors]
"""

__version__ = "0.1.0"

from .assignment import Assignment, assign  # noqa: E402
from .errors import FormationError, InputError, UnsafePlanError  # noqa: E402
from .formations import circle, from_csv, grid, line, sphere, triangle  # noqa: E402
from .geometry import closest_approach, segment_distance  # noqa: E402
from .plan import Plan, StagePlan, plan  # noqa: E402
from .scenario import Scenario, demo_scenario, load_scenario  # noqa: E402
from .settings import Limits, Margins, Planner, Settings, Show  # noqa: E402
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
    "Margins",
    "Show",
    "Planner",
    "Settings",
    "Plan",
    "StagePlan",
    "plan",
    "Scenario",
    "load_scenario",
    "demo_scenario",
    "VerificationReport",
    "verify",
]
