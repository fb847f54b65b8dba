"""How each autopilot and vehicle type gets from "on the ground, disarmed" to "flying the
uploaded mission", as data: a list of steps the vehicle runs in order.

* ArduPilot Copter: GUIDED, arm, MAV_CMD_NAV_TAKEOFF (relative altitude), wait for 90% of the
  altitude, AUTO.
* ArduPilot Plane: the mission starts with a NAV_TAKEOFF item (added when missing); AUTO, arm.
* ArduPilot Rover: arm, AUTO.
* PX4 multicopter: arm, MAV_CMD_NAV_TAKEOFF (PX4 wants AMSL: home + altitude), wait,
  MAV_CMD_MISSION_START.
* PX4 fixed-wing: mission with a takeoff item; AUTO.MISSION, arm.
* PX4 rover: AUTO.MISSION, arm.
"""

from __future__ import annotations

from dataclasses import dataclass

from gcs.link.errors import LinkError
from gcs.link.modes import Autopilot, Role, VehicleKind

__all__ = [
    "Arm",
    "MissionStart",
    "SetMode",
    "Step",
    "Takeoff",
    "WaitAltitude",
    "needs_takeoff_item",
    "start_sequence",
]


@dataclass(frozen=True)
class SetMode:
    role: Role


@dataclass(frozen=True)
class Arm:
    pass


@dataclass(frozen=True)
class Takeoff:
    altitude_m: float  # relative to home
    amsl: bool  # PX4 takes the altitude above mean sea level


@dataclass(frozen=True)
class WaitAltitude:
    altitude_m: float  # relative to home


@dataclass(frozen=True)
class MissionStart:
    pass


Step = SetMode | Arm | Takeoff | WaitAltitude | MissionStart


def needs_takeoff_item(autopilot: Autopilot, kind: VehicleKind) -> bool:
    """Fixed-wing aircraft take off as the mission's first item."""
    return kind is VehicleKind.PLANE


def start_sequence(
    autopilot: Autopilot, kind: VehicleKind, *, takeoff_altitude_m: float
) -> list[Step]:
    """The steps that start an uploaded mission on a disarmed vehicle on the ground."""
    wait = WaitAltitude(0.9 * takeoff_altitude_m)
    if autopilot is Autopilot.ARDUPILOT:
        if kind is VehicleKind.COPTER:
            return [
                SetMode(Role.GUIDED),
                Arm(),
                Takeoff(takeoff_altitude_m, amsl=False),
                wait,
                SetMode(Role.MISSION),
            ]
        if kind is VehicleKind.PLANE:
            return [SetMode(Role.MISSION), Arm()]
        if kind is VehicleKind.ROVER:
            return [Arm(), SetMode(Role.MISSION)]
    if autopilot is Autopilot.PX4:
        if kind is VehicleKind.COPTER:
            return [Arm(), Takeoff(takeoff_altitude_m, amsl=True), wait, MissionStart()]
        if kind in (VehicleKind.PLANE, VehicleKind.ROVER):
            return [SetMode(Role.MISSION), Arm()]
    raise LinkError(f"no start sequence for a {kind} running {autopilot}")
