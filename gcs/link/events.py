"""What the link layer reports: vehicle state snapshots and link events (frozen values)."""

from __future__ import annotations

from dataclasses import dataclass

from gcs.link.messages import MissionItem
from gcs.link.modes import Autopilot, VehicleKind

__all__ = [
    "LinkEvent",
    "LinkLostEvent",
    "LinkRecoveredEvent",
    "MissionItemReachedEvent",
    "StatusTextEvent",
    "SysidCollisionEvent",
    "UploadReport",
    "VehicleAppeared",
    "VehicleRebooted",
    "VehicleState",
]


@dataclass(frozen=True)
class VehicleState:
    """A vehicle as last heard. Mission indices count the caller's items from 0 (ArduPilot's
    home item at seq 0 is hidden); None where nothing has been heard yet."""

    name: str
    sysid: int
    compid: int
    autopilot: Autopilot
    kind: VehicleKind
    link_up: bool
    last_heard_s: float  # mission time
    mode: str
    armed: bool
    time_boot_s: float | None
    latitude_deg: float | None
    longitude_deg: float | None
    altitude_amsl_m: float | None
    relative_altitude_m: float | None
    velocity_north_m_s: float | None
    velocity_east_m_s: float | None
    velocity_down_m_s: float | None
    heading_deg: float | None
    ground_speed_m_s: float | None
    airspeed_m_s: float | None
    battery_remaining_pct: int | None
    home_latitude_deg: float | None
    home_longitude_deg: float | None
    home_altitude_amsl_m: float | None
    landed_state: int | None  # MAV_LANDED_STATE
    mission_index: int | None  # the item being flown to
    mission_count: int | None  # items in the vehicle's mission (caller's count)
    last_reached_index: int | None
    capabilities: int | None  # AUTOPILOT_VERSION.capabilities, None until probed
    gps_fix_type: int | None = None  # GPS_RAW_INT.fix_type (GPS_FIX_TYPE)
    prearm_ok: bool | None = None  # SYS_STATUS pre-arm checks pass (None: not reported)


@dataclass(frozen=True)
class LinkEvent:
    vehicle: str
    at_s: float  # mission time


@dataclass(frozen=True)
class VehicleAppeared(LinkEvent):
    sysid: int
    compid: int
    autopilot: Autopilot
    kind: VehicleKind
    endpoint: str


@dataclass(frozen=True)
class LinkLostEvent(LinkEvent):
    silent_s: float  # how long nothing had been heard when the loss was declared


@dataclass(frozen=True)
class LinkRecoveredEvent(LinkEvent):
    outage_s: float  # from the last message before the loss to the first after it


@dataclass(frozen=True)
class VehicleRebooted(LinkEvent):
    pass


@dataclass(frozen=True)
class SysidCollisionEvent(LinkEvent):
    sysid: int
    compid: int
    first: str
    second: str


@dataclass(frozen=True)
class StatusTextEvent(LinkEvent):
    severity: int
    text: str


@dataclass(frozen=True)
class MissionItemReachedEvent(LinkEvent):
    index: int  # the caller's mission index


@dataclass(frozen=True)
class UploadReport:
    vehicle: str
    items: tuple[MissionItem, ...]
    seconds: float  # wall time of the transfer (and read-back when verified)
    upload_seconds: float
    retransmissions: int
    verified: bool
    result: str  # the MISSION_ACK result, or ACK_LOST when the read-back settled it
    attempts: int = 1  # whole transfers (upload and read-back) it took
