"""Errors of the MAVLink link layer: each names the vehicle or endpoint and says what failed."""

from __future__ import annotations

from gcs.wire.endpoint import EndpointError  # an endpoint malformed, or not to be opened
from gcs.wire.signing import SigningKeyError  # a signing key (file or passphrase) is unusable
from planners.errors import OutriderError

__all__ = [
    "CommandFailed",
    "ConditionTimeout",
    "EndpointError",
    "LinkError",
    "LinkLost",
    "MissionTransferFailed",
    "SigningKeyError",
    "SysidCollision",
    "VehicleNotFound",
]


class LinkError(OutriderError):
    """Base class of the link layer's errors."""


class VehicleNotFound(LinkError, TimeoutError):
    """No vehicle answered where one was expected (or one asked for by id is not known)."""


class SysidCollision(LinkError):
    """Two different peers speak as the same (sysid, compid)."""

    def __init__(self, sysid: int, compid: int, first: str, second: str) -> None:
        self.sysid = sysid
        self.compid = compid
        self.first = first
        self.second = second
        super().__init__(
            f"sysid collision: ({sysid}, {compid}) is heard both from {first} and from {second}; "
            "give every vehicle its own SYSID_THISMAV"
        )


class ConditionTimeout(LinkError, TimeoutError):
    """Something waited for (an altitude, a mode, a vehicle state) did not happen in time."""


class LinkLost(LinkError, TimeoutError):
    """The vehicle stopped answering while an operation was waiting on it."""


class CommandFailed(LinkError):
    """A MAVLink command was refused (COMMAND_ACK result) or never acknowledged.

    ``result`` is the MAV_RESULT name (e.g. ``"MAV_RESULT_DENIED"``) or ``"TIMEOUT"``; ``command``
    the MAV_CMD name; ``vehicle`` names the target.
    """

    def __init__(self, vehicle: str, command: str, result: str, detail: str = "") -> None:
        self.vehicle = vehicle
        self.command = command
        self.result = result
        more = f" ({detail})" if detail else ""
        super().__init__(f"{vehicle}: {command} failed: {result}{more}")


class MissionTransferFailed(LinkError):
    """A mission upload, download or clear failed.

    ``result`` is the MAV_MISSION_RESULT name of the vehicle's MISSION_ACK (e.g.
    ``"MAV_MISSION_NO_SPACE"``), ``"TIMEOUT"`` when the vehicle stopped answering, or
    ``"VERIFY_MISMATCH"`` when the read-back differs from what was sent.
    """

    def __init__(self, vehicle: str, operation: str, result: str, detail: str = "") -> None:
        self.vehicle = vehicle
        self.operation = operation
        self.result = result
        more = f": {detail}" if detail else ""
        super().__init__(f"{vehicle}: mission {operation} failed: {result}{more}")
