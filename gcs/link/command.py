"""The MAVLink command protocol, GCS side: COMMAND_LONG / COMMAND_INT with ACK tracking.

Per https://mavlink.io/en/services/command.html: a command is re-sent (COMMAND_LONG with
``confirmation`` incremented) until its COMMAND_ACK arrives or the retries run out;
MAV_RESULT_IN_PROGRESS stops the re-sends and extends the wait; only one command of a given
id is in flight per vehicle (a second one waits in line). Like the mission transfers this is a
clock-driven state machine without I/O.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from gcs.link.messages import CommandAck, enum_name
from gcs.link.timing import LinkTiming, RttEstimator

__all__ = ["CommandResult", "CommandTracker", "PendingCommand"]

Message = Any


@dataclass(frozen=True)
class CommandResult:
    command: int
    result: int | None  # MAV_RESULT, None when never acknowledged
    attempts: int

    @property
    def accepted(self) -> bool:
        return bool(self.result == mavlink.MAV_RESULT_ACCEPTED)

    @property
    def result_name(self) -> str:
        return "TIMEOUT" if self.result is None else enum_name("MAV_RESULT", self.result)

    @property
    def command_name(self) -> str:
        return enum_name("MAV_CMD", self.command)


@dataclass
class PendingCommand:
    command: int
    build: Callable[[int], Message]  # confirmation -> message
    on_done: Callable[[CommandResult], None]
    attempts: int = 0
    deadline: float = 0.0
    sent_at: float = 0.0
    in_progress: bool = False


@dataclass
class CommandTracker:
    timing: LinkTiming
    rtt: RttEstimator = field(default_factory=RttEstimator)
    _active: dict[int, PendingCommand] = field(default_factory=dict)
    _queued: dict[int, deque[PendingCommand]] = field(default_factory=dict)

    def submit(self, pending: PendingCommand, now: float) -> list[Message]:
        if pending.command in self._active:
            self._queued.setdefault(pending.command, deque()).append(pending)
            return []
        return [self._send(pending, now)]

    def _send(self, p: PendingCommand, now: float) -> Message:
        self._active[p.command] = p
        p.attempts += 1
        p.sent_at = now
        p.deadline = now + self.timing.command_timeout_s
        return p.build(p.attempts - 1)

    def _complete(self, p: PendingCommand, result: int | None, now: float) -> list[Message]:
        del self._active[p.command]
        p.on_done(CommandResult(p.command, result, p.attempts))
        queue = self._queued.get(p.command)
        if queue:
            return [self._send(queue.popleft(), now)]
        return []

    def on_ack(self, ack: CommandAck, now: float) -> list[Message]:
        p = self._active.get(ack.command)
        if p is None:
            return []
        if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
            p.in_progress = True
            p.deadline = now + self.timing.command_progress_timeout_s
            return []
        if p.attempts == 1 and not p.in_progress:
            self.rtt.add(now - p.sent_at)
        return self._complete(p, ack.result, now)

    def on_tick(self, now: float) -> list[Message]:
        out: list[Message] = []
        for p in list(self._active.values()):
            if now < p.deadline:
                continue
            if p.in_progress or p.attempts > self.timing.command_retries:
                out += self._complete(p, None, now)
            else:
                out.append(self._send(p, now))
        return out

    def cancel_all(self, now: float) -> None:
        """Fail everything in flight or queued (the link is being closed)."""
        for command, queue in list(self._queued.items()):
            while queue:
                q = queue.popleft()
                q.on_done(CommandResult(command, None, q.attempts))
        for p in list(self._active.values()):
            self._complete(p, None, now)
