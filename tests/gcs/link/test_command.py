"""Command protocol tracking on a manual clock: retries, confirmation, IN_PROGRESS, queueing."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from gcs.link.command import CommandResult, CommandTracker, PendingCommand
from gcs.link.messages import CommandAck, command_long
from gcs.link.timing import LinkTiming

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def _pending(done: list[CommandResult], command: int = ARM) -> PendingCommand:
    return PendingCommand(
        command,
        lambda c: command_long(1, 1, command, (1.0,), confirmation=c),
        done.append,
    )


def _ack(result: int, command: int = ARM) -> CommandAck:
    return CommandAck(command, result, 0, 255, 190)


def test_retries_increment_confirmation_then_time_out() -> None:
    tracker = CommandTracker(LinkTiming(command_timeout_s=1.0, command_retries=2))
    done: list[CommandResult] = []
    (first,) = tracker.submit(_pending(done), 0.0)
    assert first.confirmation == 0
    resent = [m for t in (1.0, 2.0) for m in tracker.on_tick(t)]
    assert [m.confirmation for m in resent] == [1, 2]
    assert tracker.on_tick(2.5) == [] and not done
    tracker.on_tick(3.0)
    assert done[0].result is None and done[0].result_name == "TIMEOUT" and done[0].attempts == 3


def test_ack_ends_it_with_the_result_and_in_progress_waits() -> None:
    tracker = CommandTracker(LinkTiming(command_progress_timeout_s=5.0))
    done: list[CommandResult] = []
    tracker.submit(_pending(done), 0.0)
    assert tracker.on_ack(_ack(mavlink.MAV_RESULT_IN_PROGRESS), 0.1) == []
    assert tracker.on_tick(2.0) == []  # no re-send while in progress
    tracker.on_ack(_ack(mavlink.MAV_RESULT_DENIED), 3.0)
    assert done[0].result_name == "MAV_RESULT_DENIED" and not done[0].accepted
    assert tracker.rtt.samples == 0  # not a clean round trip
    tracker.submit(_pending(done), 4.0)
    tracker.on_ack(_ack(mavlink.MAV_RESULT_ACCEPTED), 4.01)
    assert done[1].accepted and tracker.rtt.samples == 1
    # an ack for a command not in flight is ignored
    assert tracker.on_ack(_ack(mavlink.MAV_RESULT_ACCEPTED, command=999), 5.0) == []


def test_one_command_id_in_flight_at_a_time() -> None:
    tracker = CommandTracker(LinkTiming())
    done: list[CommandResult] = []
    assert len(tracker.submit(_pending(done), 0.0)) == 1
    assert tracker.submit(_pending(done), 0.0) == []  # queued behind the first
    other = tracker.submit(_pending(done, mavlink.MAV_CMD_NAV_TAKEOFF), 0.0)
    assert len(other) == 1  # another command id goes at once
    nxt = tracker.on_ack(_ack(mavlink.MAV_RESULT_ACCEPTED), 0.1)
    assert len(nxt) == 1 and nxt[0].command == ARM
    tracker.cancel_all(0.2)
    assert [d.command_name for d in done].count("MAV_CMD_COMPONENT_ARM_DISARM") == 2
    assert all(d.result is None for d in done[1:])


def test_parameter_values_travel_bytewise_on_px4_only() -> None:
    from gcs.link.messages import param_number, param_wire_value

    int32, real = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32
    assert param_wire_value(2, int32, bytewise=False) == 2.0  # ArduPilot: the number
    wire = param_wire_value(2, int32, bytewise=True)  # PX4: the int's bytes as a float
    assert wire != 2.0 and param_number(wire, int32, bytewise=True) == 2.0
    assert param_wire_value(0.5, real, bytewise=True) == 0.5
    for t in (mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT16, int32):
        assert param_number(param_wire_value(-1 if t != 1 else 7, t, bytewise=True), t,
                            bytewise=True) == (-1 if t != 1 else 7)  # fmt: skip
