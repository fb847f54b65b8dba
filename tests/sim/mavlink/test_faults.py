"""Bad frames never crash or wedge a simulated vehicle, and the fault layer (loss, delay,
duplication, cut) does what it says, repeatably (lockstep, memory link)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.wire.dialect import outrider as M
from planners.errors import ValidationError
from sim.mavlink.vehicle import VehicleSpec
from tests.support.sim_lockstep import (
    LockstepGcs,
    ask_for_streams,
    collect,
    item_int,
    make_sim,
    of_type,
    route_points,
    run_until,
)

ACK = "COMMAND_ACK"


def vehicle(kind: str = "multicopter", autopilot: str = "ardupilot", **config):
    sim, (tr,) = make_sim(VehicleSpec(kind, autopilot, 1, "memory:"), **config)
    gcs = LockstepGcs(tr)
    if kind == "multicopter" and autopilot == "ardupilot":
        ask_for_streams(sim, gcs)  # ArduCopter streams nothing until asked
    return sim, gcs, sim.vehicles[0]


def still_alive(sim, gcs) -> None:
    """The vehicle still streams and still answers a command."""
    gcs.recv()
    gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    # (a partial frame left by garbage is given up after 0.5 s without new bytes)
    assert run_until(sim, gcs, lambda m: m.get_type() == "AUTOPILOT_VERSION", timeout_s=1.0)
    msgs = collect(sim, gcs, 1.1)
    assert of_type(msgs, "HEARTBEAT", compid=1) and of_type(msgs, "GLOBAL_POSITION_INT")
    assert sim.vehicles[0].counters["handler_errors"] == 0


def frame_v2(msgid: int, payload: bytes, *, flags: int = 0, seq: int = 0) -> bytes:
    hdr = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), flags, 0, seq, 255, 190, msgid & 0xFFFF, msgid >> 16
    )
    return hdr + payload + b"\x00\x00"


def test_garbage_bad_crc_truncation_flags_and_unknown_ids_are_dropped_and_counted() -> None:
    sim, gcs, v = vehicle()
    rng = np.random.default_rng(7)
    gcs.raw(bytes(rng.integers(0, 256, 4000, dtype=np.uint8)))
    good = gcs.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    gcs.mav.seq = 10
    buf = bytearray(good.pack(gcs.mav))
    buf[14] ^= 0xFF  # a payload byte: the CRC no longer matches
    gcs.raw(bytes(buf))
    gcs.raw(bytes(buf[:9]))  # truncated: swallows what follows
    gcs.heartbeat()
    gcs.raw(frame_v2(12345, b"\x01\x02\x03"))  # an id the dialect does not know
    gcs.raw(frame_v2(0, b"\x00" * 9, flags=0x80))  # unknown incompat flag
    sim.step()
    c = v.counters
    assert c["rx_bad_prefix"] > 0 and c["rx_bad_crc"] >= 2
    assert c["rx_unknown_msgid"] >= 1 and c["rx_bad_flags"] >= 1
    assert not of_type(gcs.recv(), "AUTOPILOT_VERSION")
    still_alive(sim, gcs)


def test_mavlink1_frames_are_understood() -> None:
    sim, gcs, v = vehicle()
    v1 = M.MAVLink(None, 255, 190)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3)
    gcs.raw(bytes(hb.pack(v1, force_mavlink1=True)))
    sim.step()
    assert v.last_gcs_heartbeat_s == pytest.approx(sim.t)


def nan_or_inf(draw_index: int) -> float:
    return (math.nan, math.inf, -math.inf, 1e38, -1e38)[draw_index % 5]


def test_every_command_with_nan_and_infinite_parameters_gets_an_ack() -> None:
    sim, gcs, v = vehicle()
    commands = [*sorted(v.commands), 0, 65535]
    for k, cmd in enumerate(commands):
        params = [nan_or_inf(k + i) for i in range(7)]
        gcs.command(cmd, *params)
        gcs.command_int(cmd, *params[:4], x=2**31 - 1, y=-(2**31), z=params[6])
    msgs = collect(sim, gcs, 3.0)
    acks = of_type(msgs, ACK)
    assert len(acks) >= 2 * len(commands) - 2  # the reboot request may silence the rest
    assert v.counters["handler_errors"] == 0
    sim.run_for(3.0)  # in case it rebooted
    still_alive(sim, gcs)


def test_nan_fields_in_messages_are_refused() -> None:
    sim, gcs, v = vehicle("multicopter")
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4)
    gcs.send(M.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", math.nan, 9))
    gcs.send(
        M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, 6, 0, 2**31 - 1, -(2**31), math.nan, *[math.nan] * 8
        )
    )
    gcs.send(
        M.MAVLink_mission_item_message(1, 1, 0, 3, 16, 2, 1, math.nan, 0, 0, 0, math.inf, 0, 0, 0)
    )
    gcs.send(M.MAVLink_mission_set_current_message(1, 1, 65535))
    gcs.send(M.MAVLink_mission_request_int_message(1, 1, 65535, 0))
    gcs.send(M.MAVLink_request_data_stream_message(1, 1, 0, 0, 1))
    msgs = collect(sim, gcs, 0.5)
    assert v.params["WPNAV_SPEED"] == 1200.0 and v.autopilot.guided is None
    assert [a.type for a in of_type(msgs, "MISSION_ACK")] == [
        M.MAV_MISSION_INVALID_PARAM5_X,  # the guided-mode item with an infinite latitude
        M.MAV_MISSION_INVALID_SEQUENCE,
    ]
    assert any("no item 65535" in m.text for m in of_type(msgs, "STATUSTEXT"))
    gcs.send(M.MAVLink_request_data_stream_message(1, 1, 0, 10, 1))
    still_alive(sim, gcs)


def test_absurd_packet_sequence_numbers_are_counted_as_gaps() -> None:
    sim, gcs, v = vehicle()
    before = v.counters["rx_frames"]
    for seq in (0, 1, 200, 201, 5):
        gcs.mav.seq = seq
        gcs.heartbeat()
    sim.step()
    # 1 -> 200 looks like a reordering (backwards by 57); 201 -> 5 like 59 lost frames
    assert v.counters["rx_frames"] - before == 5 and v.counters["rx_seq_gaps"] == 59
    still_alive(sim, gcs)


@settings(
    max_examples=40,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=8), st.integers(0, 255))
def test_random_bytes_never_crash_or_wedge_a_vehicle(chunks: list[bytes], seq: int) -> None:
    sim, gcs, _v = vehicle("fixed_wing")
    for c in chunks:
        gcs.raw(b"\xfd" + c if seq % 2 else c)  # half of them look like frame starts
        sim.step()
    gcs.raw(b"\x00" * 300)  # flush whatever a half-frame is still waiting for
    sim.step()
    still_alive(sim, gcs)


def test_loss_is_per_frame_and_repeatable() -> None:
    def run(seed: int) -> list[int]:
        sim, gcs, v = vehicle("ugv", fault_seed=seed)
        v.faults.set(tx_loss=0.2)
        msgs = collect(sim, gcs, 10.0)
        got = len(of_type(msgs, "GLOBAL_POSITION_INT"))
        assert v.counters["tx_fault_dropped"] == v.counters["tx_frames"] - len(msgs)
        return [got, v.counters["tx_fault_dropped"]]

    a, b, c = run(3), run(3), run(4)
    assert a == b and a != c
    assert 70 <= a[0] <= 90  # ~80 of 100 position reports


def test_rx_loss_cut_duplicate_and_delay() -> None:
    sim, gcs, v = vehicle()
    v.faults.set(rx_loss=1.0)
    gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 148)
    assert not run_until(sim, gcs, lambda m: m.get_type() == "AUTOPILOT_VERSION", timeout_s=0.2)
    assert v.counters["rx_fault_dropped"] == 1
    v.faults.set(rx_loss=0.0, duplicate=1.0)
    gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 148)
    msgs = collect(sim, gcs, 0.1)
    assert len(of_type(msgs, "AUTOPILOT_VERSION")) == 4  # twice requested, each sent twice
    v.faults.set(duplicate=0.0, delay_s=0.5)
    gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 148)
    t0 = sim.t
    av = run_until(sim, gcs, lambda m: m.get_type() == "AUTOPILOT_VERSION", timeout_s=2.0)
    assert av is not None and sim.t - t0 == pytest.approx(1.0, abs=0.05)  # 0.5 s each way
    v.faults.set(delay_s=0.0, cut_for_s=2.0)
    collect(sim, gcs, 0.05)
    assert not collect(sim, gcs, 1.9)  # nothing either way while cut
    msgs = collect(sim, gcs, 0.3)
    assert of_type(msgs, "GLOBAL_POSITION_INT")
    v.faults.set(cut=True)
    assert not collect(sim, gcs, 1.0)
    v.faults.set(cut=False)
    assert collect(sim, gcs, 1.0)


def test_fault_settings_are_validated() -> None:
    _sim, _gcs, v = vehicle()
    with pytest.raises(ValidationError, match="probability"):
        v.faults.set(loss=1.5)
    with pytest.raises(ValidationError, match="finite"):
        v.faults.set(delay_s=math.inf)
    assert v.faults.settings.rx_loss == 0.0


def test_mission_upload_completes_through_20_percent_loss() -> None:
    sim, gcs, v = vehicle("ugv", "px4", fault_seed=11)
    v.faults.set(loss=0.2)
    items = [item_int(sim, i, *p) for i, p in enumerate(route_points(sim, 30, step=2))]
    gcs.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    ack = None
    last_sent = 0.0
    for _ in range(int(60 / sim.dt)):
        sim.step()
        for m in gcs.recv():
            if m.get_type() == "MISSION_REQUEST_INT":
                gcs.send(items[m.seq])
                last_sent = sim.t
            elif m.get_type() == "MISSION_ACK":
                ack = m
        if ack is not None:
            break
        if sim.t - last_sent > 1.5:  # the GCS's own timeout: re-send the count / last item
            gcs.send(items[-1] if v.missions.uploading() is False and last_sent else
                     M.MAVLink_mission_count_message(1, 1, len(items), 0))  # fmt: skip
            last_sent = sim.t
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    stored = v.missions.items()
    assert [(i.x, i.y) for i in stored] == [(m.x, m.y) for m in items]
    assert v.counters["mission_rerequest"] > 0 and v.counters["rx_fault_dropped"] > 0
