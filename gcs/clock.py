"""The one clock of Outrider: every reading of time in the GCS goes through a :class:`Clock`.

Planners never read a clock (they receive ``now`` as an argument). The GCS takes its time
from one clock object: :class:`WallClock` (monotonic wall time, optionally sped up),
:class:`ManualClock` (lockstep simulation and tests: time moves only when told), or a
vehicle/sim-time clock built on :class:`ManualClock` fed from telemetry. This module is the only
place allowed to call ``time.monotonic`` (a ruff banned-API rule holds that line).
"""

from __future__ import annotations

import math
import time
from typing import Protocol

__all__ = ["Clock", "ManualClock", "UnixClock", "WallClock"]


class Clock(Protocol):
    def now(self) -> float:
        """Mission time [s]."""
        ...


class WallClock:
    """Monotonic wall time since construction, scaled by ``speedup``."""

    def __init__(self, *, speedup: float = 1.0) -> None:
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be a positive number, got {speedup}")
        self.speedup = speedup
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup

    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of this clock's time."""
        if seconds > 0:
            time.sleep(seconds / self.speedup)


class UnixClock:
    """Seconds since the Unix epoch (for wire formats that carry absolute time, e.g. MAVLink 2
    signing timestamps). Not monotonic: never use it to measure intervals."""

    def now(self) -> float:
        return time.time()


class ManualClock:
    """Time that moves only through :meth:`advance` / :meth:`set` (lockstep, tests, replay)."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def advance(self, dt: float) -> float:
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f"a clock only moves forward: dt={dt}")
        self._t += dt
        return self._t

    def set(self, t: float) -> None:
        if not math.isfinite(t) or t < self._t:
            raise ValueError(f"a clock only moves forward: {t} < {self._t}")
        self._t = float(t)
