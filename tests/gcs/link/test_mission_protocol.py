"""The GCS mission-protocol state machines on a manual clock against a scripted vehicle.

These are unit tests of the state machines (deterministic, no sockets); the same code against
the real simulator over real sockets is in tests/gcs/link/test_mission.py.
"""

from __future__ import annotations

import heapq
import random
from dataclasses import dataclass, field
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from gcs.link.messages import (
    MissionAck,
    MissionCount,
    MissionItem,
    MissionRequest,
    ReceivedItem,
)
from gcs.link.mission_protocol import Clear, Download, TransferState, Upload
from gcs.link.timing import LinkTiming, RttEstimator

TARGET = (1, 1)
MISSION = mavlink.MAV_MISSION_TYPE_MISSION


def _items(n: int) -> tuple[MissionItem, ...]:
    return tuple(MissionItem.waypoint(47.0 + i * 1e-4, 8.0 + i * 2e-4, 30.0 + i) for i in range(n))


@dataclass
class ScriptedVehicle:
    """The vehicle side of the mission protocol, as the spec describes it (250 ms re-requests,
    5 retries counted from the last item heard)."""

    stored: list[MissionItem] = field(default_factory=list)
    max_items: int = 1000
    reject_with: int | None = None  # MISSION_ACK type sent for the last item instead of ACCEPTED
    _rx: list[MissionItem] | None = None
    _count: int = 0
    _deadline: float = 0.0
    _retries: int = 0

    def receive(self, msg: Any, now: float) -> list[Any]:
        t = msg.get_type()
        if t == "MISSION_COUNT":
            if msg.count > self.max_items:
                return [MissionAck(mavlink.MAV_MISSION_NO_SPACE, MISSION, 255, 190)]
            if msg.count == 0:
                self.stored = []
                return [MissionAck(mavlink.MAV_MISSION_ACCEPTED, MISSION, 255, 190)]
            self._rx, self._count = [], msg.count
            return [self._request(now)]
        if t == "MISSION_ITEM_INT":
            if self._rx is None:  # idle: re-ack a repeated last item
                if self.stored and msg.seq == len(self.stored) - 1:
                    return [MissionAck(mavlink.MAV_MISSION_ACCEPTED, MISSION, 255, 190)]
                return []
            if msg.seq != len(self._rx):
                return [self._request(now)]  # out of sequence: re-request the expected one
            self._retries = 5  # anything heard resets the vehicle's retries
            self._rx.append(
                MissionItem(msg.command, msg.frame, msg.param1, msg.param2, msg.param3,
                            msg.param4, msg.x, msg.y, msg.z, bool(msg.autocontinue))
            )  # fmt: skip
            if len(self._rx) == self._count:
                done, self._rx = self._rx, None
                if self.reject_with is not None:
                    return [MissionAck(self.reject_with, MISSION, 255, 190)]
                self.stored = done
                return [MissionAck(mavlink.MAV_MISSION_ACCEPTED, MISSION, 255, 190)]
            return [self._request(now)]
        if t == "MISSION_REQUEST_LIST":
            return [MissionCount(len(self.stored), MISSION, 255, 190)]
        if t == "MISSION_REQUEST_INT":
            if 0 <= msg.seq < len(self.stored):
                return [ReceivedItem(msg.seq, 255, 190, self.stored[msg.seq])]
            return [MissionAck(mavlink.MAV_MISSION_INVALID_SEQUENCE, MISSION, 255, 190)]
        if t == "MISSION_CLEAR_ALL":
            self.stored = []
            return [MissionAck(mavlink.MAV_MISSION_ACCEPTED, MISSION, 255, 190)]
        return []

    def _request(self, now: float) -> MissionRequest:
        assert self._rx is not None
        self._deadline, self._retries = now + 0.25, 5
        return MissionRequest(len(self._rx), MISSION, 255, 190, True)

    def tick(self, now: float) -> list[Any]:
        if self._rx is None or now < self._deadline:
            return []
        if self._retries == 0:
            self._rx = None  # gives up
            return []
        self._retries -= 1
        self._deadline = now + 0.25
        return [MissionRequest(len(self._rx), MISSION, 255, 190, True)]


def run(
    transfer: Any,
    vehicle: ScriptedVehicle,
    *,
    loss: float = 0.0,
    latency_s: float = 0.002,
    seed: int = 0,
    drop: set[int] | None = None,
    limit_s: float = 120.0,
) -> float:
    """Drive ``transfer`` against ``vehicle`` over a lossy, delayed channel until it ends;
    returns the simulated time taken. ``drop`` lists packet numbers to lose on purpose."""
    rng = random.Random(seed)
    queue: list[tuple[float, int, str, Any]] = []
    n = 0
    now = 0.0

    def send(to: str, msgs: list[Any]) -> None:
        nonlocal n
        for m in msgs:
            n += 1
            if (drop is not None and n in drop) or rng.random() < loss:
                continue
            heapq.heappush(queue, (now + latency_s, n, to, m))

    send("vehicle", transfer.start(now))
    while not transfer.done and now < limit_s:
        nxt = min([queue[0][0]] if queue else [], default=now + 0.005)
        now = max(now, min(nxt, now + 0.005))
        while queue and queue[0][0] <= now:
            _, _, to, m = heapq.heappop(queue)
            if to == "vehicle":
                send("gcs", vehicle.receive(m, now))
            else:
                send("vehicle", transfer.on_message(m, now))
        send("gcs", vehicle.tick(now))
        send("vehicle", transfer.on_tick(now))
    return now


def _upload(items: tuple[MissionItem, ...], timing: LinkTiming | None = None) -> Upload:
    return Upload(TARGET, MISSION, timing or LinkTiming(), RttEstimator(), items=items)


def test_lossless_upload_download_clear() -> None:
    v = ScriptedVehicle()
    up = _upload(_items(100))
    t = run(up, v)
    assert up.outcome is not None and up.outcome.state is TransferState.DONE
    assert up.outcome.retransmissions == 0 and t < 1.0
    assert all(a.matches(b) for a, b in zip(v.stored, _items(100), strict=True))
    dl = Download(TARGET, MISSION, LinkTiming(), RttEstimator())
    run(dl, v)
    assert dl.outcome is not None and dl.outcome.state is TransferState.DONE
    assert all(a.matches(b) for a, b in zip(dl.outcome.items, _items(100), strict=True))
    cl = Clear(TARGET, MISSION, LinkTiming(), RttEstimator())
    run(cl, v)
    assert cl.outcome is not None and cl.outcome.state is TransferState.DONE and v.stored == []
    empty = Download(TARGET, MISSION, LinkTiming(), RttEstimator())
    run(empty, v)
    assert empty.outcome is not None and empty.outcome.items == ()


def test_a_lost_count_is_resent_after_the_default_timeout() -> None:
    v = ScriptedVehicle()
    up = _upload(_items(3))
    t = run(up, v, drop={1})
    assert up.outcome is not None and up.outcome.state is TransferState.DONE
    assert 1.5 <= t < 1.6


def test_a_lost_final_ack_is_recovered_by_resending_the_last_item() -> None:
    v = ScriptedVehicle()
    up = _upload(_items(2))
    # packets: 1 COUNT, 2 REQ0, 3 ITEM0, 4 REQ1, 5 ITEM1, 6 ACK(lost)
    run(up, v, drop={6})
    assert up.outcome is not None and up.outcome.state is TransferState.DONE
    assert up.outcome.retransmissions >= 1


def test_rejections_carry_the_vehicles_reason() -> None:
    up = _upload(_items(20))
    run(up, ScriptedVehicle(max_items=10))
    assert up.outcome is not None
    assert (up.outcome.state, up.outcome.result) == (TransferState.FAILED, "MAV_MISSION_NO_SPACE")
    up = _upload(_items(3))
    run(up, ScriptedVehicle(reject_with=mavlink.MAV_MISSION_INVALID_PARAM5_X))
    assert up.outcome is not None and up.outcome.result == "MAV_MISSION_INVALID_PARAM5_X"


def test_no_answer_times_out_after_the_retries() -> None:
    class Mute(ScriptedVehicle):
        def receive(self, msg: Any, now: float) -> list[Any]:
            return []

    up = _upload(_items(3))
    t = run(up, Mute())
    assert up.outcome is not None and up.outcome.result == "TIMEOUT"
    assert t == pytest.approx(1.5 * 6, abs=0.05)  # the first send and 5 retries
    dl = Download(TARGET, MISSION, LinkTiming(), RttEstimator())
    run(dl, Mute())
    assert dl.outcome is not None and dl.outcome.result == "TIMEOUT"


def test_absurd_counts_are_refused() -> None:
    class Liar(ScriptedVehicle):
        def receive(self, msg: Any, now: float) -> list[Any]:
            if msg.get_type() == "MISSION_REQUEST_LIST":
                return [MissionCount(65535, MISSION, 255, 190)]
            return []

    dl = Download(TARGET, MISSION, LinkTiming(), RttEstimator())
    out: list[Any] = []
    dl.start(0.0)
    out = dl.on_message(MissionCount(65535, MISSION, 255, 190), 0.01)
    assert dl.outcome is not None and dl.outcome.result == "ABSURD_COUNT"
    assert out[0].get_type() == "MISSION_ACK" and out[0].type == mavlink.MAV_MISSION_NO_SPACE
    # requests for items that do not exist are ignored during an upload
    up = _upload(_items(2))
    up.start(0.0)
    assert up.on_message(MissionRequest(7, MISSION, 255, 190, True), 0.01) == []
    # another mission type's messages are not ours
    assert (
        up.on_message(MissionRequest(0, mavlink.MAV_MISSION_TYPE_FENCE, 255, 190, True), 0.01) == []
    )


def test_duplicate_requests_are_damped_and_re_requests_answered() -> None:
    up = _upload(_items(3))
    up.start(0.0)
    first = up.on_message(MissionRequest(0, MISSION, 255, 190, True), 0.010)
    assert len(first) == 1 and first[0].seq == 0
    assert up.on_message(MissionRequest(0, MISSION, 255, 190, True), 0.011) == []  # duplicate
    again = up.on_message(MissionRequest(0, MISSION, 255, 190, True), 0.300)  # a re-request
    assert len(again) == 1 and again[0].seq == 0
    # ArduPilot's NACK of a duplicate item does not end the upload: it has item 0 and wants
    # the next, whose request it repeats only every 1-2 s -- item 1 goes out at once
    nack = MissionAck(mavlink.MAV_MISSION_INVALID_SEQUENCE, MISSION, 255, 190)
    nxt = up.on_message(nack, 0.31)
    assert [m.seq for m in nxt] == [1] and not up.done
    assert up.on_message(nack, 0.32) == []  # not twice
    assert not up.done


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 60), adaptive=st.booleans())
def test_uploads_under_20_percent_loss_arrive_whole_or_fail_cleanly(
    seed: int, n: int, adaptive: bool
) -> None:
    items = _items(n)
    v = ScriptedVehicle()
    up = _upload(items, LinkTiming(adaptive_item_timeout=adaptive))
    run(up, v, loss=0.2, seed=seed)
    assert up.outcome is not None
    if up.outcome.state is TransferState.DONE:
        assert len(v.stored) == n and all(
            a.matches(b) for a, b in zip(v.stored, items, strict=True)
        )
    else:  # possible, rarely: six losses in a row
        assert up.outcome.result in ("TIMEOUT", "ACK_LOST")


def test_adaptive_timeouts_speed_up_lossy_uploads() -> None:
    """With the spec's fixed 250 ms item timeouts on both ends, 20% loss each way fails a
    round trip 36% of the time, and six failures in a row on one of 100 items (the vehicle
    then gives up) happen in about one upload in five. Re-sending on the measured RTT
    instead gives the vehicle many copies inside its own timeout."""
    times: dict[bool, list[float]] = {False: [], True: []}
    failed = {False: 0, True: 0}
    for adaptive in (False, True):
        for seed in range(8):
            up = _upload(_items(100), LinkTiming(adaptive_item_timeout=adaptive))
            t = run(up, ScriptedVehicle(), loss=0.2, seed=seed)
            assert up.outcome is not None
            if up.outcome.state is TransferState.DONE:
                times[adaptive].append(t)
            else:
                failed[adaptive] += 1
    assert failed[True] == 0
    assert max(times[True]) < 10.0
    assert sum(times[True]) / len(times[True]) < 0.5 * sum(times[False]) / len(times[False])


# ---- a late ACK is not the next transfer's (ArduPilot answers an item after an upload with
# ---- MAV_MISSION_ERROR: the download queued behind the upload must not take it as its own)


def _error_ack() -> MissionAck:
    return MissionAck(mavlink.MAV_MISSION_ERROR, MISSION, 255, 190)


def test_an_upload_counts_the_copies_of_its_last_item() -> None:
    v = ScriptedVehicle()
    up = _upload(_items(2))
    run(up, v, drop={6})  # the final ACK lost: the last item goes out again
    assert up.extra_last_sends >= 1
    clean = _upload(_items(2))
    run(clean, ScriptedVehicle())
    assert clean.extra_last_sends == 0


def test_a_download_ignores_the_error_acks_due_to_the_upload_before_it() -> None:
    v = ScriptedVehicle(stored=list(_items(3)))
    dl = Download(TARGET, MISSION, LinkTiming(), RttEstimator(), stray_acks=1)
    dl.start(0.0)
    assert dl.on_message(_error_ack(), 0.001) == [] and not dl.done
    run_from_started(dl, v)
    assert dl.outcome is not None and dl.outcome.state is TransferState.DONE
    assert len(dl.outcome.items) == 3 and dl.ignored_acks == 1


def test_an_error_ack_before_the_count_asks_again_until_the_retries_run_out() -> None:
    timing = LinkTiming()
    dl = Download(TARGET, MISSION, timing, RttEstimator())
    dl.start(0.0)
    again = dl.on_message(_error_ack(), 0.001)
    assert [m.get_type() for m in again] == ["MISSION_REQUEST_LIST"] and not dl.done
    for k in range(timing.mission_retries):
        dl.on_message(_error_ack(), 0.002 + k * 1e-3)
    assert dl.outcome is not None
    assert (dl.outcome.state, dl.outcome.result) == (TransferState.FAILED, "MAV_MISSION_ERROR")


def run_from_started(transfer: Any, vehicle: ScriptedVehicle) -> None:
    """Drive a transfer whose start() already ran (and whose first message was lost): its
    timer re-sends it; every answer is delivered at once."""
    now = 0.0
    while not transfer.done and now < 30.0:
        now += 0.01
        to_vehicle = list(transfer.on_tick(now))
        while to_vehicle and not transfer.done:
            to_gcs = [a for m in to_vehicle for a in vehicle.receive(m, now)]
            to_vehicle = [r for a in to_gcs for r in transfer.on_message(a, now)]


class _Px4Downloads(ScriptedVehicle):
    """PX4's download rule (MavlinkMissionManager): a request for anything but the item last
    sent or the next ends the transfer with MAV_MISSION_ERROR."""

    _next: int = 0

    def receive(self, msg: Any, now: float) -> list[Any]:
        if msg.get_type() == "MISSION_REQUEST_LIST":
            self._next = 0
        if msg.get_type() == "MISSION_REQUEST_INT":
            if msg.seq not in (self._next - 1, self._next):
                return [MissionAck(mavlink.MAV_MISSION_ERROR, MISSION, 255, 190)]
            self._next = msg.seq + 1
        return super().receive(msg, now)


def _in_flight(dl: Download, v: ScriptedVehicle) -> int:
    """The most item requests the download had outstanding at once (on a channel that
    delivers nothing until asked: each request is answered one latency later)."""
    peak = 0
    out = dl.start(0.0)
    now = 0.0
    while not dl.done and now < 30.0:
        now += 0.01
        answers = [a for m in out for a in v.receive(m, now)]
        peak = max(peak, sum(1 for m in out if m.get_type() == "MISSION_REQUEST_INT"))
        out = [m for a in answers for m in dl.on_message(a, now)] + dl.on_tick(now)
    return peak


def test_a_windowed_download_keeps_that_many_requests_out_and_is_whole() -> None:
    items = _items(23)
    for window in (1, 5, 64):
        v = ScriptedVehicle(stored=list(items))
        dl = Download(TARGET, MISSION, LinkTiming(), RttEstimator(), window=window)
        assert _in_flight(dl, v) == min(window, 23)
        assert dl.outcome is not None and dl.outcome.state is TransferState.DONE
        assert all(a.matches(b) for a, b in zip(dl.outcome.items, items, strict=True))
        assert dl.outcome.retransmissions == 0


def test_a_windowed_download_is_faster_and_survives_loss() -> None:
    items = _items(100)
    one = Download(TARGET, MISSION, LinkTiming(), RttEstimator())
    t1 = run(one, ScriptedVehicle(stored=list(items)), latency_s=0.02)
    five = Download(TARGET, MISSION, LinkTiming(), RttEstimator(), window=5)
    t5 = run(five, ScriptedVehicle(stored=list(items)), latency_s=0.02)
    assert t5 < 0.3 * t1  # round trips dominate: 100 of them against about 20
    for seed in range(20):
        dl = Download(TARGET, MISSION, LinkTiming(), RttEstimator(), window=5)
        run(dl, ScriptedVehicle(stored=list(items)), loss=0.2, seed=seed)
        assert dl.outcome is not None
        if dl.outcome.state is TransferState.DONE:
            assert all(a.matches(b) for a, b in zip(dl.outcome.items, items, strict=True))
            assert dl.outcome.retransmissions > 0
        else:
            assert dl.outcome.result == "TIMEOUT"


def test_a_window_of_one_is_what_px4_needs() -> None:
    """Pipelined requests reach PX4 in order and pass, until one is lost: the next one is then
    not what PX4 expects and it abandons the download. One at a time, the loss is re-asked."""
    items = _items(12)
    # packets: 1 REQUEST_LIST, 2 COUNT, then the requests; 4 is the request for item 1
    for window, state in ((1, TransferState.DONE), (5, TransferState.FAILED)):
        dl = Download(TARGET, MISSION, LinkTiming(), RttEstimator(), window=window)
        run(dl, _Px4Downloads(stored=list(items)), drop={4})
        assert dl.outcome is not None and dl.outcome.state is state
    assert dl.outcome.result == "MAV_MISSION_ERROR"
