"""The MAVLink mission protocol, GCS side, as clock-driven state machines (no I/O).

Each transfer (:class:`Upload`, :class:`Download`, :class:`Clear`) is fed the vehicle's
messages (:meth:`~Transfer.on_message`) and the time (:meth:`~Transfer.on_tick`), and returns
the messages to send. It never sleeps and never reads a clock: ``now`` is passed in (wall
seconds), so the same code runs in the fleet's I/O thread and in tests on a manual clock.

Per https://mavlink.io/en/services/mission.html:

* Upload: MISSION_COUNT (resent after the default timeout, 1500 ms, or once the RTT is known
  and timeouts are adaptive, after the RTT timeout but at least 100 ms), then answer every
  MISSION_REQUEST_INT / MISSION_REQUEST with the item asked for: re-requests are answered with
  a re-send. Waiting for the next request (or the final MISSION_ACK) the item timeout applies
  (250 ms, or the measured RTT when adaptive, never more): on expiry the last item is sent again
  (a vehicle that has it re-requests the one it wants). The transfer gives up after the
  silence the spec's retries amount to (the default timeout x (5 + 1)); anything heard
  restarts that.
* Download: MISSION_REQUEST_LIST, MISSION_COUNT, then MISSION_REQUEST_INT for each item in
  order (re-requested on timeout; items not asked for dropped), then MISSION_ACK. With
  ``window`` > 1 that many requests are outstanding at once (ArduPilot only: PX4 answers a
  request for anything but the current item or the next with MAV_MISSION_ERROR and abandons
  the transfer).
* Clear: MISSION_CLEAR_ALL until MISSION_ACK.
* Any MISSION_ACK with an error ends the transfer with that result, except
  MAV_MISSION_INVALID_SEQUENCE during an upload, which ArduPilot sends for a duplicate item
  without abandoning the upload (when it answers our re-send of the last item, the vehicle
  has that item and its request for the next was lost: the next is sent at once), and, in a
  download, an error ACK that answers the previous
  upload: an upload that sent its last item k times (re-sent while the vehicle's final ACK
  was on its way) is answered k - 1 more times after it ended, by ArduPilot with
  MAV_MISSION_ERROR ("no upload in progress"). The download queued behind it is told how
  many to expect (``stray_acks``) and ignores them; an error ACK before the vehicle's
  MISSION_COUNT is also taken as stray while the retries last (REQUEST_LIST is sent again)
  and ends the download only when the vehicle keeps answering so.

Duplicates are damped so a spurious re-send cannot circulate for ever: a request for an item
sent less than one RTT timeout ago is not answered again (the timer re-sends it anyway).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from gcs.link.messages import (
    MissionAck,
    MissionCount,
    MissionItem,
    MissionRequest,
    ReceivedItem,
    enum_name,
)
from gcs.link.timing import LinkTiming, RttEstimator

__all__ = ["Clear", "Download", "Outcome", "Transfer", "TransferState", "Upload"]

Message = Any


class TransferState(StrEnum):
    RUNNING = "running"
    DONE = "done"  # succeeded
    FAILED = "failed"
    UNCERTAIN = "uncertain"  # upload: every item went out, the final ACK never came (read back)


@dataclass(frozen=True)
class Outcome:
    state: TransferState
    result: str  # MAV_MISSION_RESULT name, or TIMEOUT / ACK_LOST / ABSURD_COUNT
    items: tuple[MissionItem, ...] = ()  # downloads
    retransmissions: int = 0


@dataclass
class _Retry:
    deadline: float = 0.0  # when to re-send
    heard_at: float = 0.0  # when the vehicle last answered in this transfer
    give_up_after_s: float = 0.0  # of silence


@dataclass
class Transfer:
    """Base of the three transfers. ``target`` is (sysid, compid) of the vehicle."""

    target: tuple[int, int]
    mission_type: int
    timing: LinkTiming
    rtt: RttEstimator
    outcome: Outcome | None = None
    retransmissions: int = 0
    _retry: _Retry = field(default_factory=_Retry)

    @property
    def done(self) -> bool:
        return self.outcome is not None

    @property
    def deadline(self) -> float:
        return self._retry.deadline

    def _finish(self, state: TransferState, result: str, items: Sequence[MissionItem] = ()) -> None:
        self.outcome = Outcome(state, result, tuple(items), self.retransmissions)

    def _item_timeout(self) -> float:
        t = self.timing
        if not t.adaptive_item_timeout:
            return t.mission_item_timeout_s
        return self.rtt.timeout(floor_s=t.min_timeout_s, cap_s=t.mission_item_timeout_s)

    def _arm(self, now: float, *, item: bool, heard: bool) -> None:
        """Start the re-send timer: the item timeout (adaptive) or the default one.

        The transfer gives up after as much silence as the spec's default timeout times
        (retries + 1) (9 s), however often a timer re-sent: not after the item timeout's
        1.5 s, since ArduPilot re-requests a lost item only every 1-2 s (and itself abandons
        an upload after 8 s of silence; docs/ardupilot_sitl.md).
        """
        t = self.timing
        if heard:
            self._retry.heard_at = now
        self._retry.give_up_after_s = t.mission_timeout_s * (t.mission_retries + 1)
        self._retry.deadline = now + (self._item_timeout() if item else self._default_timeout())

    def _default_timeout(self) -> float:
        """The default timeout, or (adaptive, once the vehicle's RTT is known from earlier
        exchanges) the RTT timeout, not below 100 ms."""
        t = self.timing
        if not t.adaptive_item_timeout or self.rtt.samples == 0:
            return t.mission_timeout_s
        return self.rtt.timeout(floor_s=max(0.1, t.min_timeout_s), cap_s=t.mission_timeout_s)

    def _sample(self, rtt_s: float) -> None:
        """Feed a round trip to the estimator, unless it is long enough to hide one of the
        vehicle's own re-requests (they come every ~250 ms and we cannot see them: a lost
        request followed by the vehicle's repeat looks like one slow round trip)."""
        if rtt_s < 0.8 * self.timing.mission_item_timeout_s:
            self.rtt.add(rtt_s)

    def _heard(self, now: float) -> None:
        self._retry.heard_at = now

    def _expired(self, now: float) -> bool:
        """True when the timer ran out and it is time to re-send; finishes when the vehicle has
        been silent for too long."""
        if self.done or now < self._retry.deadline:
            return False
        if now - self._retry.heard_at >= self._retry.give_up_after_s - 1e-9:
            self._on_exhausted()
            return False
        self.retransmissions += 1
        return True

    def _on_exhausted(self) -> None:
        self._finish(TransferState.FAILED, "TIMEOUT")

    def _mine(self, value: object) -> bool:
        mt = getattr(value, "mission_type", None)
        return mt is None or mt == self.mission_type

    def _ack(self, result: int) -> Message:
        return mavlink.MAVLink_mission_ack_message(*self.target, result, self.mission_type)

    def start(self, now: float) -> list[Message]:
        raise NotImplementedError

    def on_message(self, value: object, now: float) -> list[Message]:
        raise NotImplementedError

    def on_tick(self, now: float) -> list[Message]:
        raise NotImplementedError


@dataclass
class Upload(Transfer):
    items: tuple[MissionItem, ...] = ()
    current_seq: int | None = None  # flagged ``current`` on upload (PX4 starts there)
    _sent_at: dict[int, float] = field(default_factory=dict)  # seq -> last send time
    _sent_count: dict[int, int] = field(default_factory=dict)
    _last_seq: int = -1  # the item last sent
    _count_sent_at: float = 0.0
    _count_sends: int = 0
    _awaiting_ack: bool = False

    @property
    def extra_last_sends(self) -> int:
        """How many times the last item went out after the first (each may be answered after
        the upload ended)."""
        if not self.items:
            return 0
        return max(self._sent_count.get(len(self.items) - 1, 0) - 1, 0)

    def _count_msg(self) -> Message:
        return mavlink.MAVLink_mission_count_message(
            *self.target, len(self.items), self.mission_type
        )

    def start(self, now: float) -> list[Message]:
        self._count_sent_at, self._count_sends = now, 1
        self._arm(now, item=False, heard=True)
        return [self._count_msg()]

    def _send_item(self, seq: int, now: float) -> Message:
        self._sent_at[seq] = now
        self._sent_count[seq] = self._sent_count.get(seq, 0) + 1
        self._last_seq = seq
        return self.items[seq].to_mavlink(*self.target, seq, current=seq == self.current_seq)

    def on_message(self, value: object, now: float) -> list[Message]:
        if self.done or not self._mine(value):
            return []
        if isinstance(value, MissionRequest):
            seq = value.seq
            if not 0 <= seq < len(self.items):
                return []  # absurd: ignored (the caller counts it)
            progress = seq > self._last_seq
            if seq == 0 and self._last_seq < 0 and self._count_sends == 1:
                self._sample(now - self._count_sent_at)
            elif progress and self._sent_count.get(seq - 1) == 1:
                self._sample(now - self._sent_at[seq - 1])
            if not progress:
                sent = self._sent_at.get(seq)
                if sent is not None and now - sent < self._item_timeout():
                    self._heard(now)
                    return []  # a duplicate of a request already answered
                self.retransmissions += 1
            self._awaiting_ack = seq == len(self.items) - 1
            # any request shows the link is alive: the retries count silent timeouts only
            self._arm(now, item=True, heard=True)
            return [self._send_item(seq, now)]
        if isinstance(value, MissionAck):
            if value.result == mavlink.MAV_MISSION_ACCEPTED:
                if self._last_seq == len(self.items) - 1 or not self.items:
                    self._finish(TransferState.DONE, value.result_name)
                return []
            if value.result == mavlink.MAV_MISSION_INVALID_SEQUENCE:
                # ArduPilot NACKs a duplicate item and carries on. After our re-send of the
                # last item it had, it wants the next one and its request for it was lost
                # (it asks again only every 1-2 s): send that one now
                nxt = self._last_seq + 1
                if (
                    0 <= self._last_seq
                    and self._sent_count.get(self._last_seq, 0) > 1
                    and (nxt < len(self.items) and nxt not in self._sent_at)
                ):
                    self.retransmissions += 1
                    self._awaiting_ack = nxt == len(self.items) - 1
                    self._arm(now, item=True, heard=True)
                    return [self._send_item(nxt, now)]
                return []
            if self._awaiting_ack and self._sent_count.get(self._last_seq, 0) > 1:
                # after re-sending the last item, an error may only mean "not receiving any
                # more" (the first ACK was lost): the read-back decides
                self._finish(TransferState.UNCERTAIN, value.result_name)
                return []
            self._finish(TransferState.FAILED, value.result_name)
        return []

    def on_tick(self, now: float) -> list[Message]:
        if not self._expired(now):
            return []
        if self._last_seq < 0:
            self._count_sends += 1
            self._arm(now, item=False, heard=False)
            return [self._count_msg()]
        self._arm(now, item=True, heard=False)
        return [self._send_item(self._last_seq, now)]

    def _on_exhausted(self) -> None:
        if self._awaiting_ack:
            self._finish(TransferState.UNCERTAIN, "ACK_LOST")
        else:
            self._finish(TransferState.FAILED, "TIMEOUT")


@dataclass
class Download(Transfer):
    """A download; ``window`` requests may be outstanding at once (1: strictly one by one, as
    the spec describes it and as PX4 requires; more: pipelined, for ArduPilot, which answers
    every MISSION_REQUEST_INT on its own, so a window of them is answered within one of its
    loops instead of one per loop; MAVProxy asks for 5 at a time)."""

    stray_acks: int = 0  # error ACKs still due to the upload before this download
    ignored_acks: int = 0
    window: int = 1
    _count: int | None = None
    _items: dict[int, MissionItem] = field(default_factory=dict)
    _requested_at: float = 0.0  # the last REQUEST_LIST, or the last item request
    _request_sends: int = 0  # REQUEST_LISTs sent
    _next_seq: int = 0  # the lowest item never requested
    _outstanding: dict[int, tuple[float, int]] = field(default_factory=dict)  # seq -> (t, sends)

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"download window must be >= 1, got {self.window}")

    def start(self, now: float) -> list[Message]:
        self._arm(now, item=False, heard=True)
        self._requested_at, self._request_sends = now, 1
        return [mavlink.MAVLink_mission_request_list_message(*self.target, self.mission_type)]

    def _request(self, seq: int, now: float) -> Message:
        _, sends = self._outstanding.get(seq, (now, 0))
        self._outstanding[seq] = (now, sends + 1)
        self._requested_at = now
        return mavlink.MAVLink_mission_request_int_message(*self.target, seq, self.mission_type)

    def _fill_window(self, now: float) -> list[Message]:
        """Requests for the next items, up to ``window`` outstanding."""
        assert self._count is not None
        out = []
        while len(self._outstanding) < self.window and self._next_seq < self._count:
            if self._next_seq not in self._items:
                out.append(self._request(self._next_seq, now))
            self._next_seq += 1
        if out:
            self._arm(now, item=True, heard=True)
        return out

    def on_message(self, value: object, now: float) -> list[Message]:
        if self.done or not self._mine(value):
            return []
        if isinstance(value, MissionCount):
            if self._count is not None:
                return []  # a repeat (our REQUEST_LIST was re-sent)
            if value.count > self.timing.max_mission_items:
                self._finish(TransferState.FAILED, "ABSURD_COUNT")
                return [self._ack(mavlink.MAV_MISSION_NO_SPACE)]
            if self._request_sends == 1:
                self._sample(now - self._requested_at)
            self._count = value.count
            if value.count == 0:
                self._finish(TransferState.DONE, "MAV_MISSION_ACCEPTED")
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
            return self._fill_window(now)
        if isinstance(value, ReceivedItem) and self._count is not None:
            self._heard(now)
            asked = self._outstanding.pop(value.seq, None)
            if asked is None:
                # not asked for (a duplicate answer to a re-request, or junk): a vehicle that
                # answers what we did not ask may have lost our requests; re-ask when late
                if self._outstanding and now - self._requested_at >= self._item_timeout():
                    self.retransmissions += len(self._outstanding)
                    out = [self._request(seq, now) for seq in sorted(self._outstanding)]
                    self._arm(now, item=True, heard=False)
                    return out
                return []
            if asked[1] == 1:
                self._sample(now - asked[0])
            self._items[value.seq] = value.item
            if len(self._items) == self._count:
                items = [self._items[k] for k in range(self._count)]
                self._finish(TransferState.DONE, "MAV_MISSION_ACCEPTED", items)
                return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
            out = self._fill_window(now)
            if not out:
                self._arm(now, item=True, heard=True)
            return out
        if isinstance(value, MissionAck) and value.result != mavlink.MAV_MISSION_ACCEPTED:
            if self.stray_acks > 0:
                self.stray_acks -= 1
                self.ignored_acks += 1
                return []
            if self._count is None and self._request_sends <= self.timing.mission_retries:
                # most likely the answer to an item of the transfer before ours: ask again
                self.ignored_acks += 1
                self._heard(now)
                self._arm(now, item=False, heard=True)
                self._requested_at = now
                self._request_sends += 1
                self.retransmissions += 1
                return [
                    mavlink.MAVLink_mission_request_list_message(*self.target, self.mission_type)
                ]
            self._finish(TransferState.FAILED, value.result_name)
        return []

    def on_tick(self, now: float) -> list[Message]:
        if not self._expired(now):
            return []
        if self._count is None:
            self._arm(now, item=False, heard=False)
            self._request_sends += 1
            return [mavlink.MAVLink_mission_request_list_message(*self.target, self.mission_type)]
        # _expired counted one re-send; each further outstanding item is one more
        self.retransmissions += max(len(self._outstanding) - 1, 0)
        out = [self._request(seq, now) for seq in sorted(self._outstanding)]
        self._arm(now, item=True, heard=False)
        return out


@dataclass
class Clear(Transfer):
    def start(self, now: float) -> list[Message]:
        self._arm(now, item=False, heard=True)
        return [mavlink.MAVLink_mission_clear_all_message(*self.target, self.mission_type)]

    def on_message(self, value: object, now: float) -> list[Message]:
        if self.done or not isinstance(value, MissionAck) or not self._mine(value):
            return []
        if value.result == mavlink.MAV_MISSION_ACCEPTED:
            self._finish(TransferState.DONE, value.result_name)
        else:
            self._finish(TransferState.FAILED, value.result_name)
        return []

    def on_tick(self, now: float) -> list[Message]:
        if not self._expired(now):
            return []
        self._arm(now, item=False, heard=False)
        return [mavlink.MAVLink_mission_clear_all_message(*self.target, self.mission_type)]


def result_name(result: int) -> str:
    return enum_name("MAV_MISSION_RESULT", result)
