"""What a fleet connects to: the vehicles (name, endpoint, sysid, backend), the GCS's own ids,
signing, timing and the streams asked for (:class:`FleetConfig`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from pymavlink.dialects.v20 import common as mavlink

from gcs.link.signing import SigningConfig
from gcs.link.timing import LinkTiming
from gcs.wire.endpoint import parse_endpoint
from planners.errors import ValidationError

__all__ = ["BACKENDS", "FleetConfig", "VehicleSpec"]

BACKENDS = ("pymavlink", "mavsdk")


@dataclass(frozen=True)
class VehicleSpec:
    """A vehicle the mission expects: its name, where it is, and which backend drives it.

    ``sysid`` None takes whichever autopilot speaks first on ``endpoint``.
    """

    name: str
    endpoint: str
    sysid: int | None = None
    compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    backend: str = "pymavlink"

    def __post_init__(self) -> None:
        parse_endpoint(self.endpoint)
        if self.sysid is not None and not 1 <= self.sysid <= 255:
            raise ValidationError(f"vehicle {self.name!r}: sysid must be 1..255, got {self.sysid}")
        if self.backend not in BACKENDS:
            raise ValidationError(
                f"vehicle {self.name!r}: backend must be one of {BACKENDS}, got {self.backend!r}"
            )


@dataclass(frozen=True)
class FleetConfig:
    vehicles: tuple[VehicleSpec, ...] = ()
    endpoints: tuple[str, ...] = ()  # more endpoints to listen on (vehicles named by sysid)
    gcs_sysid: int = 255
    gcs_compid: int = mavlink.MAV_COMP_ID_MISSIONPLANNER
    timing: LinkTiming = field(default_factory=LinkTiming)
    signing: SigningConfig | None = None
    # MAV_CMD_SET_MESSAGE_INTERVAL requests made when a vehicle appears ({msg id: Hz}):
    # what the GCS reads, asked for explicitly (ArduPilot Copter streams nothing but HEARTBEAT
    # until asked; docs/ardupilot_sitl.md)
    stream_rates_hz: Mapping[int, float] = field(
        default_factory=lambda: MappingProxyType(
            {
                mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
                mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
                mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
                mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
                mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
                mavlink.MAVLINK_MSG_ID_ATTITUDE: 4.0,
                mavlink.MAVLINK_MSG_ID_VFR_HUD: 1.0,
            }
        )
    )
    connect_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        names = [v.name for v in self.vehicles]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValidationError(f"vehicle names must be unique: {dupes}")
        keys = [(parse_endpoint(v.endpoint), v.sysid) for v in self.vehicles if v.sysid]
        if len(keys) != len(set(keys)):
            raise ValidationError("two vehicles share an endpoint and a sysid")
        if not 1 <= self.gcs_sysid <= 255:
            raise ValidationError(f"gcs_sysid must be 1..255, got {self.gcs_sysid}")
