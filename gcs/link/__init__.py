"""The GCS's MAVLink edge: connections, the vehicle registry, the mission and command
protocols, modes per autopilot, signing, and a second backend on MAVSDK.

Start with :class:`MavlinkFleet` (``with MavlinkFleet(FleetConfig(...)) as fleet:``), then
``fleet.wait_for_vehicles()`` and the :class:`Vehicle` methods.
"""

from gcs.link.errors import (
    CommandFailed,
    ConditionTimeout,
    EndpointError,
    LinkError,
    LinkLost,
    MissionTransferFailed,
    SigningKeyError,
    SysidCollision,
    VehicleNotFound,
)
from gcs.link.events import (
    LinkEvent,
    LinkLostEvent,
    LinkRecoveredEvent,
    MissionItemReachedEvent,
    UploadReport,
    VehicleAppeared,
    VehicleState,
)
from gcs.link.fleet import FleetConfig, LinkStats, MavlinkFleet, VehicleLink, VehicleSpec
from gcs.link.messages import MissionItem
from gcs.link.modes import Autopilot, Role, VehicleKind, mode_table
from gcs.link.signing import SigningConfig
from gcs.link.timing import LinkTiming
from gcs.link.vehicle import Vehicle
from gcs.wire.endpoint import Endpoint, parse_endpoint

__all__ = [
    "Autopilot",
    "CommandFailed",
    "ConditionTimeout",
    "Endpoint",
    "EndpointError",
    "FleetConfig",
    "LinkError",
    "LinkEvent",
    "LinkLost",
    "LinkLostEvent",
    "LinkRecoveredEvent",
    "LinkStats",
    "LinkTiming",
    "MavlinkFleet",
    "MissionItem",
    "MissionItemReachedEvent",
    "MissionTransferFailed",
    "Role",
    "SigningConfig",
    "SigningKeyError",
    "SysidCollision",
    "UploadReport",
    "Vehicle",
    "VehicleAppeared",
    "VehicleKind",
    "VehicleLink",
    "VehicleNotFound",
    "VehicleSpec",
    "VehicleState",
    "mode_table",
    "parse_endpoint",
]
