"""The firmware facts table (formation4d.missions.facts): each rule read both ways agrees with itself.

The encoder writes with a rule, the replay reads with the same rule; these tests pin that writing then reading
gives back what was meant (the parameters a plan's limits are written as, the whole-second ArduPilot hold).
"""

from __future__ import annotations

import math

import pytest

from formation4d.missions.facts import ARDUPILOT, PX4, firmware, firmware_params
from formation4d.missions.replay import params_from_values
from formation4d.settings import Limits


@pytest.mark.parametrize("name", ["px4", "ardupilot"])
@pytest.mark.parametrize("jerk", [None, 3.0])
def test_the_parameters_written_read_back_as_the_limits(name, jerk):
    lim = Limits(2.0, speed_mps=4.2, climb_speed_mps=1.7, accel_mps2=2.6, climb_accel_mps2=1.3, jerk_mps3=jerk)
    written = firmware_params(name, lim)
    read = params_from_values(name, dict(written.params))
    for field in (
        "cruise_mps",
        "max_xy_mps",
        "up_mps",
        "down_mps",
        "accel_xy_mps2",
        "accel_up_mps2",
        "accel_down_mps2",
        "jerk_mps3",
        "acceptance_m",
    ):
        assert getattr(read, field) == pytest.approx(getattr(written, field), rel=1e-12), field
    assert read.jerk_mps3 == pytest.approx(3.0 if jerk else (80.0 if name == "px4" else 20.0))


def test_ardupilot_holds_whole_seconds_written_up_read_down():
    for planned in (0.0, 0.2, 1.0, 1.0000001, 2.5, 7.999):
        p = ARDUPILOT.hold_param(planned)
        assert p == math.ceil(round(planned, 6)) and p.is_integer()
        assert planned - 1e-6 <= ARDUPILOT.hold_kept_s(p) < planned + 1  # at least the planned hold
    assert ARDUPILOT.hold_kept_s(2.9) == 2.0 and ARDUPILOT.hold_kept_s(-1.0) == 0.0  # uint16: fraction dropped
    assert PX4.hold_param(2.5) == 2.5 and PX4.hold_kept_s(2.5) == 2.5 and PX4.hold_kept_s(-1.0) == 0.0


def test_delays_and_headings():
    assert ARDUPILOT.delay_kept_s(1.23456) == 1.234 and PX4.delay_kept_s(1.23456) == 1.23456
    assert math.isnan(PX4.waypoint_yaw_deg(True)) and PX4.waypoint_yaw_deg(False) == 0.0
    assert ARDUPILOT.waypoint_yaw_deg(True) == 0.0


def test_an_unknown_firmware_is_named():
    from formation4d.errors import InputError

    with pytest.raises(InputError, match=r"^--firmware: expected one of px4, ardupilot, got 'inav'$"):
        firmware("inav", "--firmware")
