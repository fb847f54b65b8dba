"""What a :class:`gcs.link.vehicle.Vehicle` uses of the fleet that made it.

The fleet (:class:`gcs.link.fleet.MavlinkFleet`) owns the sockets, the I/O thread and the
clocks; a vehicle holds protocol state and hands its work to the I/O thread through this
interface, so the vehicle module does not depend on the fleet's (and the fleet, which makes
vehicles, is the only one of the two that imports the other).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from concurrent.futures import Future
from typing import Any, Protocol

from gcs.clock import Clock
from gcs.link.events import LinkEvent
from gcs.link.timing import LinkTiming

__all__ = ["FleetServices", "FleetSettings"]


class FleetSettings(Protocol):
    """The part of the fleet's configuration a vehicle reads."""

    @property
    def stream_rates_hz(self) -> Mapping[int, float]: ...


class FleetServices(Protocol):
    """The fleet as its vehicles see it (all thread-safe)."""

    clock: Clock  # mission time
    protocol_clock: Clock  # wall time, for protocol timeouts
    timing: LinkTiming
    gcs_sysid: int

    @property
    def config(self) -> FleetSettings: ...
    @property
    def lock(self) -> Any: ...  # the fleet's RLock: its state and its vehicles' state
    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Block until ``predicate()`` holds (``timeout_s`` of mission time)."""

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` of mission time."""

    def submit_io(
        self,
        vehicle: Any,
        fn: Callable[[float], list[Any]],
        future: Future[Any] | None = None,
    ) -> None:
        """Run ``fn(protocol time)`` in the I/O thread and send what it returns to ``vehicle``."""

    def send_message(self, vehicle: Any, msg: Any) -> None:
        """Send ``msg`` to ``vehicle`` from the I/O thread."""

    def io_send(self, vehicle: Any, msgs: list[Any]) -> None:
        """Send to ``vehicle`` now (call from the I/O thread only)."""

    def emit(self, event: LinkEvent) -> None:
        """Record a link event."""

    def count_stray(self) -> None:
        """Count a request that belonged to no transfer."""
