"""The firmware facts: how PX4 and ArduPilot Copter read and fly a waypoint mission, as one table.

Every rule the encoder (:mod:`.encoder`), the flight model (:mod:`.model`) and the replay (:mod:`.replay`) depend
on is a field or method of :class:`Firmware` (one instance per firmware: :data:`PX4`, :data:`ARDUPILOT`), or a
limit of :class:`FirmwareParams` (:func:`firmware_params`), stated here once with its source (repository paths
relative to PX4/PX4-Autopilot and ArduPilot/ardupilot). ``docs/firmware.md`` lists the same facts for readers.

* **A leg** is a straight line from where the UAV is to the next NAV_WAYPOINT, flown rest to rest when the
  waypoint stops the vehicle -- which every waypoint of our missions does (PX4: a hold time > 0 makes Navigator
  brake for the hold, ``mission_base.cpp`` ``brake_for_hold``; ArduPilot: a hold > 0 or a following NAV_DELAY
  ends the look-ahead, ``ArduCopter/mode_auto.cpp`` ``ModeAuto::set_next_wp``). Along the line the speed,
  acceleration and jerk are the largest whose horizontal and vertical parts stay within the firmware's limits
  (ArduPilot ``libraries/AP_Math/control.cpp`` ``kinematic_limit`` via ``SCurve::set_kinematic_limits``; PX4
  releases before PR #27607 scale the velocity vector along the line until both the xy and z limits hold,
  ``src/lib/motion_planning/PositionSmoothing.cpp`` with ``math::trajectory::clampToXYNorm/clampToZNorm``).
  The profile is the trapezoid, or the S-curve with the firmware's jerk limit (PX4 ``MPC_JERK_AUTO``, ArduPilot
  ``WPNAV_JERK``; ArduPilot's snap limit is not modelled).
* **Speeds** (:attr:`Firmware.speed_types`, :attr:`Firmware.min_cruise_mps`, :attr:`Firmware.xy_only_below_mps`).
  PX4 applies DO_CHANGE_SPEED param2 as the horizontal cruise speed whatever param1's speed type
  (``src/modules/navigator/navigator_main.cpp``: "not differentiating ground and airspeed yet"), capped at
  ``MPC_XY_VEL_MAX`` (``FlightTaskAuto::_evaluateTriplets``); vertical speed is ``MPC_Z_V_AUTO_UP/DN`` and cannot
  be changed by a mission. When the xy limit and the xy part are both below 0.5 m/s, PX4 scales only the xy part
  (``clampToXYNorm`` accuracy 0.5): the model then flies the axes independently, and missions keep every
  horizontal cruise speed at least that high. ArduPilot honours types 0/1 (horizontal), 2 (climb) and 3
  (descent) (``ModeAuto::do_change_speed``) and ignores a horizontal speed under 10 cm/s
  (``AC_WPNav::set_speed_xy``, ``WPNAV_WP_SPEED_MIN_CMS``): missions keep every speed at least 0.1 m/s. Both
  keep a speed for later legs.
* **Acceptance** (:attr:`Firmware.accepts_in_radius`). PX4 counts a waypoint reached inside the acceptance
  radius -- param2 when > 0, else ``NAV_ACC_RAD`` -- horizontally and ``NAV_MC_ALT_RAD`` vertically, and starts
  the hold timer then, while the vehicle still brakes (``src/modules/navigator/mission_block.cpp``
  ``is_mission_item_reached``); the model starts the hold at that instant and leaves at the later of the hold's
  end and the end of braking. ArduPilot ignores param2 and reaches a stopping waypoint when its S-curve has
  finished (``AC_WPNav::advance_wp_target_along_track``): at the leg's end.
* **Waits** (:meth:`Firmware.hold_kept_s`, :meth:`Firmware.hold_param`, :meth:`Firmware.delay_kept_s`). PX4 holds
  NAV_WAYPOINT param1 seconds as a float (``mission_block.cpp`` ``get_time_inside``). ArduPilot stores a
  NAV_WAYPOINT hold as whole seconds (``cmd.p1 = packet.param1`` into ``uint16_t p1``, the fraction dropped,
  ``AP_Mission::mavlink_int_to_mission_cmd``) and counts it in whole seconds (``(millis() - loiter_time) / 1000
  >= loiter_time_max``, ``ModeAuto::verify_nav_wp``): a hold written for ArduPilot is rounded *up* so that the
  UAV waits at least the planned time, and read back truncated, as the firmware reads it. NAV_DELAY waits param1
  seconds when param1 > 0 (``seconds * 1000`` into the ``uint32_t`` ``nav_delay_time_max_ms``: 1 ms resolution),
  else until the UTC time of day param2:param3:param4 (``ModeAuto::do_nav_delay``, ``AP_RTC::get_time_utc``;
  GPS time by default; :attr:`Firmware.utc_gates`); PX4's NAV_DELAY takes relative seconds only.
* **Clocks.** Each UAV's mission starts at its own offset (missions started by radio); ArduPilot's absolute
  NAV_DELAY gates are fleet-wide UTC, so they resynchronise the fleet. A gate runs first, then the relative
  NAV_DELAY after it. A gate reached after its time is reported (``FlownMission.missed_gates``): ArduPilot's
  ``AP_RTC::get_time_utc`` rolls a passed time of day over to the next day. The gate is a whole second of the day
  (hour, minute, second), so gate instants are rounded up to whole seconds (:func:`whole_seconds_at_least`).
* **Heading** (:attr:`Firmware.waypoint_heading`, :attr:`Firmware.yaw_params`). Every mission flies one constant,
  known heading, so yaw never delays an arrival:
  PX4 -- every NAV_WAYPOINT after the first carries param4 = :data:`MISSION_HEADING_DEG` (parsed as
  ``wrap_2pi(radians(param4))``, ``src/modules/mavlink/mavlink_mission.cpp`` ``parse_mavlink_mission_item``; a
  finite item yaw becomes the setpoint's ``yaw``/``yaw_valid``, ``mission_block.cpp``
  ``mission_item_to_position_setpoint``, which ``FlightTaskAuto::_evaluateTriplets`` follows -- rate-limited at
  ``MPC_YAWRAUTO_MAX``, default 45 deg/s, ``FlightTaskAuto::_limitYawRate`` -- in place of ``MPC_YAW_MODE``). The
  first waypoint, where the UAV arrives by take-off at whatever heading it stood, carries NaN: a NaN yaw skips
  the heading test (``MissionBlock::is_mission_item_reached``: only a finite ``get_yaw_acceptance(yaw)`` is
  checked) and ``MPC_YAW_MODE`` 0 keeps the current heading inside the acceptance radius
  (``FlightTaskAuto::_set_heading_from_mode``), so the turn to the mission heading happens on the first leg. The
  params file sets ``MIS_YAWMODE`` 0 "heading as set by waypoint" (releases whose Navigator still has it:
  ``Mission::heading_sp_update`` with the default 1 rewrites every item's yaw to the bearing of the waypoint,
  ``mission.cpp``; current main has no MIS_YAWMODE and ``MissionBase::heading_sp_update`` acts only for a ROI),
  ``MPC_YAW_MODE`` 0 (4 "yaw first" holds the vehicle still until the yaw setpoint is aligned,
  ``FlightTaskAuto::update`` ``should_wait_for_yaw_align``) and ``MIS_YAW_TMT`` :data:`PX4_YAW_TIMEOUT_S`: in the
  released ``is_mission_item_reached`` any timeout >= FLT_EPSILON accepts a heading that is not forced
  (NAV_WAYPOINT never forces it) at once; the newest ``mission_params.yaml`` reads it as the longest wait "from
  commanding a waypoint heading" (0 there: no wait, but 0 in released code waits indefinitely), so a waypoint
  may wait at most ``MIS_YAW_TMT`` minus the time since its heading was commanded
  (:func:`.model.yaw_wait_bound_s`, modelled as a wait running alongside the hold: ``_time_wp_reached`` is set
  when the position is reached and the hold is measured from it). ArduPilot Copter: ``WP_YAW_BEHAVIOR`` 0 "never
  change yaw" (default 2, face the next waypoint except in RTL; ``ArduCopter/Parameters.cpp``,
  ``Mode::AutoYaw::default_mode`` -> HOLD): the take-off heading is kept; yaw never gates a waypoint
  (``ModeAuto::verify_nav_wp`` tests ``reached_wp_destination`` and the hold only, ``verify_nav_delay`` the time
  only) and NAV_WAYPOINT param4 is not stored for Copter (``AP_Mission::mavlink_int_to_mission_cmd`` keeps param1
  as ``p1`` and the location).
* **Parameters** (:attr:`Firmware.params`, :func:`param_type`): which firmware parameter sets which limit, in
  which unit, and its MAV_PARAM_TYPE.

* **Take-off and landing** (:attr:`Firmware.ground_params`, :attr:`Firmware.takeoff_min_m`). A mission of a UAV
  that starts on the ground begins with NAV_TAKEOFF at its spot to the altitude of the plan's take-off (at least
  the take-off minimum), flown from mission time 0 as a vertical leg with the take-off limits
  (:attr:`FirmwareParams.takeoff_limits`); one that ends on the ground ends with NAV_LAND at its ground slot,
  flown as a vertical descent at :attr:`FirmwareParams.land_speed_mps`, reached at the ground. An airborne start
  keeps mission time 0 at the first waypoint (the take-off is flown before it and not modelled).

Not modelled: wind and tracking error, corner blending (our missions never fly through a waypoint), the
take-off of an airborne start (mission time 0 is each UAV at its first waypoint), the yaw motion itself (a
multicopter's position control is in the local NED frame; the heading is assumed not to disturb the
translation), PX4 releases older
than ``MIS_YAW_TMT`` (a hard-coded yaw test) -- on those the first leg's end may wait for the turn to the
mission heading, at most (180 - MIS_YAW_ERR) / MPC_YAWRAUTO_MAX = 3.7 s with the defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import InputError

__all__ = [
    "MAV",
    "Param",
    "Firmware",
    "PX4",
    "ARDUPILOT",
    "FIRMWARE",
    "FIRMWARES",
    "firmware",
    "FirmwareParams",
    "firmware_params",
    "param_type",
    "whole_seconds_at_least",
    "GPS_CLOCK_ERROR_S",
    "ARDUPILOT_LOOP_S",
    "ARDUPILOT_SNAP_LAG_S",
    "MISSION_HEADING_DEG",
    "PX4_YAW_TIMEOUT_S",
]


class MAV:
    """The MAVLink enum values used (``message_definitions/v1.0/common.xml``)."""

    CMD_NAV_WAYPOINT = 16
    CMD_NAV_TAKEOFF = 22
    CMD_NAV_LAND = 21
    CMD_DO_CHANGE_SPEED = 178
    CMD_NAV_DELAY = 93
    FRAME_GLOBAL = 0
    FRAME_MISSION = 2
    FRAME_GLOBAL_RELATIVE_ALT = 3
    SPEED_TYPE_GROUNDSPEED = 1
    SPEED_TYPE_CLIMB_SPEED = 2
    SPEED_TYPE_DESCENT_SPEED = 3
    AUTOPILOT_ARDUPILOTMEGA = 3
    AUTOPILOT_PX4 = 12
    TYPE_QUADROTOR = 2


GPS_CLOCK_ERROR_S = 0.05
"""How far apart two ArduPilot vehicles' UTC clocks may be when they leave a UTC gate, seconds -- an assumption,
with margin, from how the clock is set: ``AP_GPS::time_epoch_usec`` is the receiver's fix time of week (whole
milliseconds, ``time_week_ms`` / ``get_last_itow_ms``) plus the time since that fix's message arrived
(``AP_HAL::micros64() - last_corrected_gps_time_us``, the arrival corrected for serial jitter where the driver
does, else ``millis() - last_gps_time_ms``), which ``AP_GPS::update_instance`` hands to
``AP_RTC::set_utc_usec(..., SOURCE_GPS)``; what remains is the receiver's output latency not corrected (a few to
a few tens of milliseconds for a serial receiver, alike on vehicles with the same receiver), the millisecond of
``get_time_utc`` and NAV_DELAY's ``uint32_t`` ms countdown (``ModeAuto::do_nav_delay`` / ``verify_nav_delay``),
and one main-loop period (2.5 ms at Copter's 400 Hz). GPS time itself is kept to well under a microsecond."""

ARDUPILOT_LOOP_S = 0.0025
"""Copter's main-loop period (``SCHED_LOOP_RATE`` 400 Hz): ``AP_Mission::update`` runs once a loop, verifies the
current item and starts the next one in the same call (``ModeAuto::do_nav_delay`` sets ``nav_delay_time_start_ms
= millis()`` as it starts), so each item boundary costs at most one period."""

_ARDUPILOT_INPUT_TC_S = 0.15
"""``ATC_INPUT_TC``'s Copter default (``AC_ATTITUDE_CONTROL_INPUT_TC_DEFAULT``: 0.15 s, 0.1 s in newer releases;
``AC_AttitudeControl.cpp``). The exports do not set it: it is the airframe's tuning."""
_ARDUPILOT_ACCEL_RP_MAX_RADSS = math.radians(1100.0)
"""``ATC_ACCEL_R_MAX`` / ``ATC_ACCEL_P_MAX``'s default, 110000 cdeg/s^2
(``AC_ATTITUDE_CONTROL_ACCEL_RP_MAX_DEFAULT_CDSS``)."""
_GRAVITY_MSS = 9.80665


def _snap_lag_s(jerk_mps3: float) -> float:
    """The most one rest-to-rest leg of ArduPilot's S-curve can finish after the constant-jerk S-curve the model
    flies (:mod:`.model`; same speed, acceleration and jerk limits): ``2 tj``.

    ``AC_WPNav::calc_scurve_jerk_and_snap`` sets the snap limit ``Sm = 0.5 min(Jm pi / (2 max(ATC_INPUT_TC,
    0.1)), ATC_ACCEL_RP_MAX g)``, and ``SCurve::calculate_path`` ramps the jerk as a raised cosine over ``tj = Jm
    pi / (2 Sm)`` -- so ``tj = max(2 max(ATC_INPUT_TC, 0.1), Jm pi / (ATC_ACCEL_RP_MAX g))``. Every change of
    acceleration then takes ``tj`` longer than at constant jerk, or, where ``Jm tj`` exceeds the acceleration
    ``A`` (the peak jerk is lowered to ``A / tj``), ``2 tj - A / Jm``: a leg that reaches its limits finishes
    that much later (by a numerical comparison of the two profiles: 0.30 s at Jm 4 m/s^3, 0.52 s at Jm 20 and
    A 3 m/s^2, 0.57 s at Jm 20 and A 2); ``2 tj`` bounds both."""
    tj = max(
        2.0 * max(_ARDUPILOT_INPUT_TC_S, 0.1), jerk_mps3 * math.pi / (_ARDUPILOT_ACCEL_RP_MAX_RADSS * _GRAVITY_MSS)
    )
    return 2.0 * tj


ARDUPILOT_SNAP_LAG_S = _snap_lag_s(20.0)
"""How much later than the model (:mod:`.model`, which does not fly ArduPilot's snap limit) ArduPilot may finish
one leg, seconds: :func:`_snap_lag_s` at the largest jerk an export writes (``WPNAV_JERK`` 20 m/s^3, the most it
accepts; a plan's own ``--jerk`` is lower) with the attitude controller's defaults: 2 x 0.334 s = 0.667 s. An
airframe tuned softer (``ATC_INPUT_TC`` above 0.167 s) lags more."""

MISSION_HEADING_DEG = 0.0
"""The heading every exported PX4 waypoint after the first asks for (degrees from north; NAV_WAYPOINT param4)."""

PX4_YAW_TIMEOUT_S = 0.1
"""``MIS_YAW_TMT`` written for PX4: >= FLT_EPSILON, so released firmware never waits for a waypoint heading that
is not forced; the newest definition waits at most this long from commanding the heading."""

_PARAM_TYPES = {"MIS_YAWMODE": 6, "MPC_YAW_MODE": 6, "WP_YAW_BEHAVIOR": 2, "LAND_SPEED": 4, "LAND_ALT_LOW": 4}
"""MAV_PARAM_TYPE of the integer parameters written (6 INT32: PX4 ``PARAM_DEFINE_INT32``; 2 INT8: Copter's
``AP_Int8 wp_yaw_behavior``; 4 INT16: Copter's ``AP_Int16 land_speed``, ``land_alt_low``); every other one is 9
REAL32. QGroundControl skips a line whose type differs from the
vehicle's (``ParameterManager::readParametersFromStream``, "type mismatch") and one the vehicle lacks ("missing")."""


def param_type(name: str) -> int:
    """The MAV_PARAM_TYPE a ``.params`` line for ``name`` carries (:data:`_PARAM_TYPES`, else 9 = REAL32)."""
    return _PARAM_TYPES.get(name, 9)


def whole_seconds_at_least(seconds: float) -> float:
    """The smallest whole number of seconds not shorter than ``seconds`` (float round-off below a microsecond
    ignored): how a wait the firmware keeps in whole seconds is written so that it lasts at least as planned."""
    return float(math.ceil(round(seconds, 6)))


@dataclass(frozen=True)
class Param:
    """One firmware parameter a mission's limits are set by: its value is ``max(field * scale, floor)`` of a
    :class:`FirmwareParams` field; reading it back sets every field in ``sets`` to value / scale."""

    name: str
    field: str
    scale: float = 1.0
    """ArduPilot's WPNAV_* are in cm, cm/s, cm/s^2: 100."""
    floor: float | None = None
    """A ceiling the firmware needs at least this high (PX4's MPC_Z_VEL_MAX_* bound MPC_Z_V_AUTO_*): written only,
    never read back."""
    sets: tuple = None
    """The fields the value sets when read back (default: ``(field,)``; none for a floored ceiling)."""

    def value(self, fw: FirmwareParams) -> float:
        v = getattr(fw, self.field) * self.scale
        return v if self.floor is None else max(v, self.floor)

    def read_back(self) -> tuple:
        if self.floor is not None:
            return ()
        return (self.field,) if self.sets is None else self.sets


@dataclass(frozen=True)
class FirmwareParams:
    """The limits a firmware flies a mission with (SI units)."""

    firmware: str
    cruise_mps: float
    """Horizontal speed until a DO_CHANGE_SPEED (PX4 MPC_XY_CRUISE, ArduPilot WPNAV_SPEED)."""
    max_xy_mps: float
    """Cap on any horizontal speed (PX4 MPC_XY_VEL_MAX; ArduPilot: none beyond the command)."""
    up_mps: float
    down_mps: float
    accel_xy_mps2: float
    accel_up_mps2: float
    accel_down_mps2: float
    jerk_mps3: float | None
    acceptance_m: float
    """PX4 NAV_ACC_RAD (used when a waypoint's param2 is 0); ArduPilot WPNAV_RADIUS (not used by the model)."""
    alt_acceptance_m: float
    """PX4 NAV_MC_ALT_RAD; 0 for ArduPilot."""
    params: tuple = ()
    """(name, value) pairs to set on the vehicle so that it flies with these limits and a constant heading."""
    yaw_timeout_s: float = 0.0
    """PX4 MIS_YAW_TMT as set (:data:`PX4_YAW_TIMEOUT_S`); 0 for ArduPilot (yaw never gates a waypoint)."""
    takeoff_mps: float | None = None
    """Climb speed of NAV_TAKEOFF (PX4 MPC_TKO_SPEED, default 1.5 m/s); None: ``up_mps`` (ArduPilot: the
    take-off climbs at WPNAV_SPEED_UP)."""
    takeoff_ramp_s: float = 0.0
    """PX4 MPC_TKO_RAMP_T: the take-off's vertical acceleration is at most ``takeoff_mps`` / this (0: no such
    limit; not modelled for PX4's defaults)."""
    land_mps: float | None = None
    """Descent speed of NAV_LAND (PX4 MPC_LAND_SPEED, default 0.7 m/s below MPC_LAND_ALT2; ArduPilot LAND_SPEED,
    default 0.5 m/s below LAND_ALT_LOW); None: ``down_mps``."""
    land_alt_low_m: float = 0.0
    """ArduPilot LAND_ALT_LOW (default 10 m): below it NAV_LAND descends at LAND_SPEED; 0 for PX4."""

    @property
    def takeoff_limits(self) -> tuple:
        """``(speed, acceleration)`` NAV_TAKEOFF climbs with (:attr:`Firmware.ground_params`)."""
        v = self.up_mps if self.takeoff_mps is None else self.takeoff_mps
        a = self.accel_up_mps2 if self.takeoff_ramp_s <= 0 else min(self.accel_up_mps2, v / self.takeoff_ramp_s)
        return v, a

    @property
    def land_speed_mps(self) -> float:
        """The speed NAV_LAND descends at (:attr:`Firmware.ground_params`)."""
        return self.down_mps if self.land_mps is None else self.land_mps

    @property
    def rules(self) -> Firmware:
        """How this firmware reads and flies a mission (:data:`FIRMWARE`)."""
        return FIRMWARE[self.firmware]


@dataclass(frozen=True)
class Firmware:
    """How one firmware reads and flies a waypoint mission (module docstring, one bullet per group of fields)."""

    name: str
    defaults: FirmwareParams
    """Its default limits (:func:`firmware_params`)."""
    params: tuple
    """The :class:`Param` s a plan's limits are set by, in the order written."""
    max_jerk_mps3: float
    """The largest jerk limit it accepts (PX4 ``MPC_JERK_AUTO`` max 80, ArduPilot ``WPNAV_JERK`` 1-20 m/s^3)."""
    speed_types: dict | None
    """DO_CHANGE_SPEED param1 -> the speed it sets (``cruise``, ``up``, ``down``); None: every type sets the
    horizontal cruise speed (PX4)."""
    min_cruise_mps: float
    """The slowest speed a mission commands (PX4: the 0.5 m/s xy-only rule; ArduPilot: 10 cm/s ignored below)."""
    xy_only_below_mps: float
    """Below this xy limit a sloped leg's xy part alone is scaled and the axes fly independently (PX4 0.5)."""
    accepts_in_radius: bool
    """PX4: reached on entering the acceptance radius (hold timer started then); ArduPilot: at the leg's end."""
    acceptance_written_m: float
    """NAV_WAYPOINT param2 written: PX4 a small radius (0.2 m: the hold timer starts late); ArduPilot ignores it."""
    hold_in_waypoint: bool
    """PX4 holds with NAV_WAYPOINT param1 (float seconds); ArduPilot with NAV_DELAY (its hold is whole seconds)."""
    min_hold_s: float
    """The shortest NAV_WAYPOINT hold written: PX4 0.01 s (> FLT_EPSILON, so the waypoint stops the vehicle)."""
    whole_second_hold: bool
    """NAV_WAYPOINT param1 kept as whole seconds (ArduPilot ``uint16_t p1``)."""
    delay_steps_per_s: int | None
    """NAV_DELAY param1 kept in steps of 1 / this (ArduPilot 1000: milliseconds); None: a float (PX4)."""
    utc_gates: bool
    """NAV_DELAY with param1 <= 0 waits for a UTC time of day (ArduPilot)."""
    waypoint_heading: bool
    """NAV_WAYPOINT param4 is the heading (PX4); ArduPilot Copter does not store it."""
    yaw_params: tuple
    """The (name, value) pairs that make it hold the mission's heading."""
    ground_params: tuple = ()
    """The :class:`Param` s written when a mission takes off or lands (a plan that starts or ends on the ground),
    so that NAV_TAKEOFF and NAV_LAND climb and descend with the plan's vertical limits:

    PX4 -- NAV_TAKEOFF below ``MPC_LAND_ALT1`` climbs at ``MPC_TKO_SPEED`` with the vertical acceleration at most
    ``MPC_TKO_SPEED / MPC_TKO_RAMP_T`` (``FlightTaskAuto::_updateTrajConstraints``, ``WaypointType::takeoff``;
    MPC_TKO_SPEED 1..5 m/s, ``multicopter_takeoff_land_params.c``); NAV_LAND descends at a speed that goes from
    ``MPC_LAND_SPEED`` below ``MPC_LAND_ALT2`` to the auto descent speed above ``MPC_LAND_ALT1``
    (``FlightTaskAuto::_prepareLandSetpoints``, ``math::gradual``; MPC_LAND_SPEED at least 0.6 m/s) straight down
    above the item's position, until the land detector ends the mission. Written: ``MPC_TKO_SPEED`` and
    ``MPC_LAND_SPEED`` = the plan's vertical speed (within those bounds), ``MPC_TKO_RAMP_T`` = that speed over the
    plan's vertical acceleration: the take-off and the landing then fly as any vertical leg does.

    ArduPilot Copter -- NAV_TAKEOFF (``ModeAuto::takeoff_start``, ``_AutoTakeoff::run``) climbs with the position
    controller's vertical limits (WPNAV_SPEED_UP, WPNAV_ACCEL_Z) to the target altitude; NAV_LAND
    (``Mode::land_run_vertical_control``) descends at ``LAND_SPEED`` below ``LAND_ALT_LOW`` and between it and the
    descent speed (WPNAV_SPEED_DN, or LAND_SPEED_HIGH) above, never slower than LAND_SPEED ("Don't speed up for
    landing"; LAND_SPEED 30..200 cm/s, ``ArduCopter/Parameters.cpp``). Written: ``LAND_SPEED`` = the plan's
    vertical speed (within those bounds) and ``LAND_ALT_LOW`` 100 m (its largest), so that every landing of a show
    descends at LAND_SPEED from where it starts. A plan faster than 2 m/s vertically lands slower than planned on
    ArduPilot (the model flies it so, and the exporter's check verifies that motion).

    Not modelled: the spool-up and the throttle ramp before the vehicle leaves the ground (PX4
    ``MPC_SPOOLUP_TIME``, ArduPilot ``TKOFF_SLEW_TIME``; a delay of about a second, alike for every vehicle of a
    fleet, before the climb), and the touchdown itself (the firmware keeps descending at the land speed until the
    land detector triggers; the model stops at the ground as a vertical leg does, v / 2a later)."""
    takeoff_min_m: float = 0.0
    """The least height a landed vehicle's NAV_TAKEOFF climbs to, whatever the item's altitude: PX4
    ``MIS_TAKEOFF_ALT`` (default 2.5 m, ``src/modules/navigator/mission_params.c``; 10 m in old releases) above the
    ground, ``Mission::calculate_takeoff_altitude`` (``fmaxf(takeoff_alt, alt + get_takeoff_min_alt())`` when
    landed); ArduPilot 1 m above a landed vehicle (``ModeAuto::takeoff_start``: ``alt_target_min_cm =
    current_alt_cm + (land_complete ? 100 : 0)``). A first waypoint lower than this is reached by a climb above it
    and a descent back down (:func:`formation4d.export.field.ground_notes`)."""

    def hold_kept_s(self, param1: float) -> float:
        """The hold the firmware keeps from a NAV_WAYPOINT param1 (a negative one is none)."""
        p = max(float(param1), 0.0)
        return float(int(p)) if self.whole_second_hold else p

    def hold_param(self, seconds: float) -> float:
        """The NAV_WAYPOINT param1 that makes the firmware hold at least ``seconds`` (rounded up to a whole second
        where :meth:`hold_kept_s` drops the fraction)."""
        return whole_seconds_at_least(seconds) if self.whole_second_hold else float(seconds)

    def delay_kept_s(self, param1: float) -> float:
        """The relative wait the firmware keeps from a NAV_DELAY param1 > 0."""
        p = max(float(param1), 0.0)
        if self.delay_steps_per_s is None:
            return p
        return math.floor(p * self.delay_steps_per_s) / self.delay_steps_per_s

    def waypoint_yaw_deg(self, first: bool) -> float:
        """NAV_WAYPOINT param4: PX4 NaN at the first waypoint (no heading test, the take-off heading kept), else
        the mission heading; ArduPilot 0 (Copter does not store it)."""
        if not self.waypoint_heading:
            return 0.0
        return math.nan if first else float(MISSION_HEADING_DEG)


_PX4_YAW = (("MIS_YAWMODE", 0), ("MPC_YAW_MODE", 0), ("MIS_YAW_TMT", PX4_YAW_TIMEOUT_S))
_AP_YAW = (("WP_YAW_BEHAVIOR", 0),)

PX4 = Firmware(
    "px4",
    # multicopter_autonomous_params.c, multicopter_position_control_limits_params.c; NAV_ACC_RAD 2 m on
    # multicopters (rc.mc_defaults), NAV_MC_ALT_RAD 0.8 m (navigator_params.yaml)
    FirmwareParams(
        "px4", 5.0, 12.0, 3.0, 1.5, 3.0, 4.0, 3.0, 4.0, 2.0, 0.8, _PX4_YAW, PX4_YAW_TIMEOUT_S, 1.5, 0.0, 0.7
    ),
    (
        Param("MPC_XY_CRUISE", "cruise_mps"),
        Param("MPC_XY_VEL_MAX", "max_xy_mps"),
        Param("MPC_Z_V_AUTO_UP", "up_mps"),
        Param("MPC_Z_V_AUTO_DN", "down_mps"),
        Param("MPC_Z_VEL_MAX_UP", "up_mps", floor=3.0),
        Param("MPC_Z_VEL_MAX_DN", "down_mps", floor=1.5),
        Param("MPC_ACC_HOR", "accel_xy_mps2"),
        Param("MPC_ACC_UP_MAX", "accel_up_mps2"),
        Param("MPC_ACC_DOWN_MAX", "accel_down_mps2"),
        Param("MPC_JERK_AUTO", "jerk_mps3"),
        Param("NAV_ACC_RAD", "acceptance_m"),
        Param("NAV_MC_ALT_RAD", "alt_acceptance_m"),
    ),
    max_jerk_mps3=80.0,
    speed_types=None,
    min_cruise_mps=0.5,
    xy_only_below_mps=0.5,
    accepts_in_radius=True,
    acceptance_written_m=0.2,
    hold_in_waypoint=True,
    min_hold_s=0.01,
    whole_second_hold=False,
    delay_steps_per_s=None,
    utc_gates=False,
    waypoint_heading=True,
    yaw_params=_PX4_YAW,
    ground_params=(
        Param("MPC_TKO_SPEED", "takeoff_mps"),
        Param("MPC_TKO_RAMP_T", "takeoff_ramp_s"),
        Param("MPC_LAND_SPEED", "land_mps"),
    ),
    takeoff_min_m=2.5,
)

ARDUPILOT = Firmware(
    "ardupilot",
    # libraries/AC_WPNav/AC_WPNav.cpp: WPNAV_SPEED 10, _UP 2.5, _DN 1.5 m/s, WPNAV_ACCEL 2.5, _Z 1 m/s^2,
    # WPNAV_JERK 1 m/s^3, WPNAV_RADIUS 2 m
    FirmwareParams(
        "ardupilot", 10.0, math.inf, 2.5, 1.5, 2.5, 1.0, 1.0, 1.0, 2.0, 0.0, _AP_YAW, 0.0, None, 0.0, 0.5, 10.0
    ),
    (
        Param("WPNAV_SPEED", "cruise_mps", 100.0),
        Param("WPNAV_SPEED_UP", "up_mps", 100.0),
        Param("WPNAV_SPEED_DN", "down_mps", 100.0),
        Param("WPNAV_ACCEL", "accel_xy_mps2", 100.0),
        Param("WPNAV_ACCEL_Z", "accel_up_mps2", 100.0, sets=("accel_up_mps2", "accel_down_mps2")),
        Param("WPNAV_JERK", "jerk_mps3"),
        Param("WPNAV_RADIUS", "acceptance_m", 100.0),
    ),
    max_jerk_mps3=20.0,
    speed_types={0: "cruise", 1: "cruise", 2: "up", 3: "down"},
    min_cruise_mps=0.1,
    xy_only_below_mps=0.0,
    accepts_in_radius=False,
    acceptance_written_m=0.0,
    hold_in_waypoint=False,
    min_hold_s=0.0,
    whole_second_hold=True,
    delay_steps_per_s=1000,
    utc_gates=True,
    waypoint_heading=False,
    yaw_params=_AP_YAW,
    ground_params=(Param("LAND_SPEED", "land_mps", 100.0), Param("LAND_ALT_LOW", "land_alt_low_m", 100.0)),
    takeoff_min_m=1.0,
)

FIRMWARE = {"px4": PX4, "ardupilot": ARDUPILOT}
"""The table: every firmware's rules by name."""

FIRMWARES = tuple(FIRMWARE)


def firmware(name: str, what: str = "firmware") -> Firmware:
    """The rules of firmware ``name``; an unknown name raises InputError naming ``what`` (e.g. ``--firmware``)."""
    if name not in FIRMWARE:
        raise InputError(f"{what}: expected one of {', '.join(FIRMWARES)}, got {name!r}")
    return FIRMWARE[name]


def _ground_limits(name: str, vz: float, az: float) -> tuple:
    """``(takeoff_mps, takeoff_ramp_s, land_mps, land_alt_low_m)`` written for a plan that takes off or lands
    (vertical speed ``vz``, acceleration ``az``; :attr:`Firmware.ground_params`)."""
    if name == "px4":
        tko = min(max(vz, 1.0), 5.0)
        return tko, min(tko / az, 5.0), max(vz, 0.6), 0.0
    return None, 0.0, round(min(max(vz, 0.3), 2.0), 2), 100.0  # LAND_SPEED: whole cm/s


def firmware_params(name: str, limits=None, ground: bool = False) -> FirmwareParams:
    """The firmware's limits: its defaults (``limits`` None) or set to a plan's :class:`~formation4d.settings.Limits`.

    Set to a plan: speeds and accelerations equal to the plan's (PX4's ``MPC_XY_VEL_MAX`` at least its default
    12 m/s), the plan's jerk limit -- or, when the plan has none (trapezoids), the largest jerk the firmware
    accepts (:attr:`Firmware.max_jerk_mps3`): both always limit jerk, so plan missions with ``--jerk`` to fly
    exactly what was verified -- and acceptance radii of 0.2 m (PX4 ``NAV_ACC_RAD``, ``NAV_MC_ALT_RAD``; ArduPilot
    ``WPNAV_RADIUS`` 20 cm) so that waypoints are taken where the plan puts them. ``params`` are then the
    firmware's :attr:`Firmware.params` with these values, then its :attr:`Firmware.yaw_params`, then -- with
    ``ground`` (the missions take off or land) -- its :attr:`Firmware.ground_params`.
    """
    fw = firmware(name)
    if limits is None:
        return fw.defaults
    v, vz = limits.speed_mps, limits.climb_speed_mps
    a, az = limits.accel_mps2, limits.climb_accel_mps2
    if not (math.isfinite(a) and math.isfinite(az)):
        raise InputError("missions need finite acceleration limits: plan with --accel/--climb-accel (not inf)")
    j = limits.jerk_mps3 if limits.jerk_mps3 is not None else fw.max_jerk_mps3
    max_xy = max(v, fw.defaults.max_xy_mps) if math.isfinite(fw.defaults.max_xy_mps) else math.inf
    alt_acc = 0.2 if fw.accepts_in_radius else 0.0
    base = (name, v, max_xy, vz, vz, a, az, az, j, 0.2, alt_acc)
    d = fw.defaults
    ground_limits = _ground_limits(name, vz, az) if ground else (d.takeoff_mps, 0.0, d.land_mps, d.land_alt_low_m)
    out = FirmwareParams(*base, (), d.yaw_timeout_s, *ground_limits)
    params = tuple((p.name, p.value(out)) for p in fw.params) + fw.yaw_params
    if ground:
        params += tuple((p.name, p.value(out)) for p in fw.ground_params)
    return FirmwareParams(*base, params, d.yaw_timeout_s, *ground_limits)
