"""Timeouts and retries of the link layer, and a round-trip time estimator."""

from __future__ import annotations

import math
from dataclasses import dataclass

from planners.errors import ValidationError

__all__ = ["LinkTiming", "RttEstimator"]


@dataclass(frozen=True)
class LinkTiming:
    """Timeouts [s] and retry counts.

    Protocol timeouts (mission transfers, commands) run on wall time: they are about network
    round trips, which a simulator's ``--speedup`` does not shorten. Liveness (GCS heartbeat
    period, link-loss timeout) runs on mission time, the fleet's clock: under ``--speedup K``
    a 3 s link-loss timeout is 3 s of sim time, 3/K s of wall time, matching the vehicle's own
    GCS-heartbeat failsafe, which counts sim time.
    """

    mission_timeout_s: float = 1.5  # mission protocol default timeout (spec)
    mission_item_timeout_s: float = 0.25  # mission protocol item timeout (spec)
    mission_retries: int = 5  # spec: retries (max)
    mission_attempts: int = 3  # whole uploads (with read-back) tried before giving up
    adaptive_item_timeout: bool = True  # item timeouts follow the measured RTT, capped as above
    # the adaptive item timeout's floor: ArduPilot answers once per loop (20 ms at Rover's 50 Hz)
    # and about 60 ms late after each GCS HEARTBEAT; a timer below that re-sends for nothing, and
    # each needless re-send makes the vehicle answer twice (a storm of them doubled a 100-item
    # transfer's time on SITL)
    min_timeout_s: float = 0.06
    # mission downloads (read-backs) from ArduPilot keep this many item requests outstanding
    # (ArduPilot answers each on its own; MAVProxy asks for 5 at a time); PX4 gets 1: it
    # abandons a download on a request for anything but the current item or the next
    download_window: int = 5
    command_timeout_s: float = 1.0
    command_retries: int = 5
    command_progress_timeout_s: float = 5.0  # after MAV_RESULT_IN_PROGRESS
    heartbeat_period_s: float = 1.0  # GCS heartbeat (mission time)
    link_loss_s: float = 3.0  # no message from a vehicle for this long: link lost (mission time)
    reconnect_period_s: float = 1.0  # TCP reconnect attempts (wall time)
    max_mission_items: int = 10_000  # a MISSION_COUNT above this is refused as absurd

    def __post_init__(self) -> None:
        for name in (
            "mission_timeout_s",
            "mission_item_timeout_s",
            "min_timeout_s",
            "command_timeout_s",
            "command_progress_timeout_s",
            "heartbeat_period_s",
            "link_loss_s",
            "reconnect_period_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValidationError(f"LinkTiming.{name} must be a positive number, got {v}")
        for name in ("mission_retries", "command_retries"):
            if getattr(self, name) < 0:
                raise ValidationError(f"LinkTiming.{name} must be >= 0")
        if self.mission_attempts < 1:
            raise ValidationError("LinkTiming.mission_attempts must be >= 1")
        if not 1 <= self.download_window <= 64:
            raise ValidationError(
                f"LinkTiming.download_window must be 1..64, got {self.download_window}"
            )
        if self.max_mission_items < 1:
            raise ValidationError("LinkTiming.max_mission_items must be >= 1")


class RttEstimator:
    """Smoothed round-trip time and a retransmission timeout (RFC 6298's estimator).

    Only unambiguous samples (a response to a message sent once) are fed (Karn's rule).
    """

    def __init__(self) -> None:
        self.srtt_s: float | None = None
        self.rttvar_s = 0.0
        self.samples = 0

    def add(self, rtt_s: float) -> None:
        if not (math.isfinite(rtt_s) and rtt_s >= 0):
            return
        if self.srtt_s is None:
            self.srtt_s, self.rttvar_s = rtt_s, rtt_s / 2
        else:
            self.rttvar_s = 0.75 * self.rttvar_s + 0.25 * abs(self.srtt_s - rtt_s)
            self.srtt_s = 0.875 * self.srtt_s + 0.125 * rtt_s
        self.samples += 1

    def timeout(self, *, floor_s: float, cap_s: float) -> float:
        """srtt + 4 rttvar, within [floor_s, cap_s]; cap_s until a sample exists."""
        if self.srtt_s is None:
            return cap_s
        return min(cap_s, max(floor_s, self.srtt_s + 4.0 * self.rttvar_s))
