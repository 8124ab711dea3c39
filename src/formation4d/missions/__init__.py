"""Waypoint missions for PX4 and ArduPilot: the firmware facts, the encoder, the flight model and the replay.

The room is core (pure: arrays and dicts in, frozen dataclasses and item lists out; no files). Each module imports
only those above it:

* ``facts``    -- the firmware facts as one table: how each firmware reads and flies a mission, every rule
  stated and cited once (:class:`~.facts.Firmware`, :data:`~.facts.FIRMWARE`), its limits and parameters
* ``geodetic`` -- the local frame placed on the Earth (WGS84, pymap3d)
* ``model``    -- how a firmware flies a leg and a whole mission (:func:`~.model.fly`), in closed form
* ``encoder``  -- a plan's rest points as MAVLink mission items (:func:`~.encoder.flown_mission`)
* ``family``   -- the family of firmware flights (jerk limit or none, acceptance, rounding) bounded by its
  earliest and latest flight, and the timing envelope that certifies it
* ``replay``   -- missions read back as the firmware reads them, the exporter's flown-mission check and the
  Monte-Carlo replay behind ``formation4d simulate``

Reading and writing mission files is the edge's: ``formation4d.export`` writes ``.plan`` / ``.waypoints``,
``formation4d.simulate`` reads them back.
"""

from .facts import FIRMWARE, FIRMWARES, Firmware, FirmwareParams, firmware_params
from .model import FlownMission, MissionLeg, fly

__all__ = [
    "FIRMWARE",
    "FIRMWARES",
    "Firmware",
    "FirmwareParams",
    "firmware_params",
    "FlownMission",
    "MissionLeg",
    "fly",
]
