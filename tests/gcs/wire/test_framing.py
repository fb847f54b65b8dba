"""The shared framer (the GCS's links, the simulator's vehicles) survives every kind of bad input,
drops it and counts it."""

from __future__ import annotations

import math
import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from gcs.link.messages import InvalidMessage, decode
from gcs.wire.framing import Codec, load_dialect


def _vehicle(sysid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _pack(mav: mavlink.MAVLink, msg: object) -> bytes:
    buf = msg.pack(mav)  # type: ignore[attr-defined]
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def _heartbeat(mav: mavlink.MAVLink) -> bytes:
    return _pack(mav, mavlink.MAVLink_heartbeat_message(2, 3, 1, 4, 4, 3))


def _codec() -> Codec:
    return Codec(src_system=255, src_component=190)


def test_uses_the_project_dialect_when_present() -> None:
    assert hasattr(load_dialect(), "MAVLINK_MSG_ID_OUTRIDER_FOOTPRINT")


def test_garbage_bad_crc_and_truncation_are_dropped_and_counted() -> None:
    mav = _vehicle()
    good = [_heartbeat(mav) for _ in range(3)]
    bad_crc = bytearray(_heartbeat(mav))
    bad_crc[-1] ^= 0xFF
    truncated = _heartbeat(mav)[:-5]
    stream = b"\x00\x01garbage" + good[0] + bytes(bad_crc) + good[1] + b"\xfd\xfe\xfd" + good[2]
    codec = _codec()
    msgs = codec.feed(stream, datagram=True)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * 3
    c = codec.counters
    assert c.bad_crc == 1 and c.garbage_bytes >= 9 and c.messages == 3
    codec.feed(truncated, datagram=True)
    assert c.truncated >= 1
    # a stream link keeps the partial frame and completes it with the next bytes
    whole = _heartbeat(mav)
    assert codec.feed(whole[:7]) == []
    assert [m.get_type() for m in codec.feed(whole[7:])] == ["HEARTBEAT"]


def test_a_false_start_does_not_swallow_the_next_frame() -> None:
    # 0xFD with a length of 255 right before a good frame: pymavlink's own parser would skip
    # the claimed length; this framer resyncs one byte later
    mav = _vehicle()
    good = _heartbeat(mav)
    for datagram in (True, False):
        codec = _codec()
        msgs = codec.feed(b"\xfd\xff\x00" + good + _heartbeat(mav) * 20, datagram=datagram)
        assert len(msgs) >= 20
        assert msgs[0].get_type() == "HEARTBEAT"


def test_unknown_message_ids_are_counted_and_skipped() -> None:
    # a syntactically fine MAVLink 2 frame with a message id no dialect has
    payload = b"\x01\x02\x03"
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 7, 1, 1, 0x3FFF, 0x0F)
    frame = header + payload + b"\x00\x00"
    codec = _codec()
    mav = _vehicle()
    msgs = codec.feed(frame + _heartbeat(mav), datagram=True)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert codec.counters.unknown_msgid == 1


def test_ardupilot_only_messages_are_counted_not_lost() -> None:
    # ArduPilot interleaves ardupilotmega messages (MEMINFO 152, AHRS 163, EKF_STATUS_REPORT
    # 193, ...) with common ones on one sequence counter: they are messages, not losses
    from pymavlink.dialects.v20 import ardupilotmega as apm

    ap = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    frames: list[bytes] = []
    for k in range(30):
        if k % 3 == 0:
            msg = apm.MAVLink_heartbeat_message(10, 3, 1, 4, 4, 3)
        elif k % 3 == 1:
            msg = apm.MAVLink_meminfo_message(1000, 2000)
        else:
            msg = apm.MAVLink_ekf_status_report_message(0x3FF, 0.1, 0.1, 0.1, 0.1, 0.0)
        frames.append(_pack(ap, msg))
    bad = bytearray(frames[4])  # a MEMINFO with a broken CRC: dropped and counted
    bad[-1] ^= 0xFF
    codec = _codec()
    msgs = codec.feed(b"".join(frames[:4]) + bytes(bad) + b"".join(frames[5:]))
    c = codec.counters
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * 10  # only ours are decoded
    assert c.messages == 29 and c.not_decoded == 19 and c.bad_crc == 1
    assert c.lost == 1 and c.unknown_msgid == 0  # the broken one, nothing else


def test_messages_of_another_dialect_on_a_signed_link_need_a_signature() -> None:
    from pymavlink.dialects.v20 import ardupilotmega as apm

    from gcs.link.signing import SigningConfig, SigningSession

    key = bytes(range(32))
    session = SigningSession(SigningConfig(key=key))
    codec = Codec(src_system=255, src_component=190, signing=session)
    unsigned = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    signed = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    signed.signing.secret_key = key
    signed.signing.sign_outgoing = True
    signed.signing.timestamp = session.now()
    frames = _pack(unsigned, apm.MAVLink_meminfo_message(1, 2)) + _pack(
        signed, apm.MAVLink_meminfo_message(1, 2)
    )
    codec.feed(frames)
    assert codec.counters.signature_rejected == 1
    assert codec.counters.messages == 1 and codec.counters.not_decoded == 1


def test_sequence_gaps_count_as_lost() -> None:
    mav = _vehicle()
    frames = [_heartbeat(mav) for _ in range(10)]
    codec = _codec()
    codec.feed(b"".join(frames[:3] + frames[6:]))
    assert codec.counters.lost == 3


@pytest.mark.parametrize(
    "msg",
    [
        mavlink.MAVLink_attitude_message(1000, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_vfr_hud_message(math.inf, 0.0, 0, 0, 0.0, 0.0),
        mavlink.MAVLink_global_position_int_message(0, 2_000_000_000, 0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_home_position_message(0, 1_900_000_000, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0),
    ],
)
def test_nan_and_impossible_fields_are_invalid(msg: object) -> None:
    codec = _codec()
    (raw,) = codec.feed(_pack(_vehicle(), msg))
    with pytest.raises(InvalidMessage):
        decode(raw)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), datagram=st.booleans())
def test_frames_survive_interleaved_garbage(seed: int, datagram: bool) -> None:
    """Random garbage (start bytes included) between good frames never costs a good frame
    except by the negligible chance of a forged frame passing its CRC."""
    rng = random.Random(seed)
    mav = _vehicle()
    chunks = []
    n_good = 30
    for i in range(n_good):
        junk = bytes(rng.choice([0xFD, 0xFE, rng.randrange(256)]) for _ in range(rng.randrange(12)))
        chunks.append(junk)
        chunks.append(
            _pack(mav, mavlink.MAVLink_mission_item_reached_message(i))
            if i % 2
            else _heartbeat(mav)
        )
    codec = _codec()
    if datagram:
        msgs = codec.feed(b"".join(chunks), datagram=True)
    else:  # a stream, cut at random places
        # a false start waits for at most a frame's length (<= 280 bytes) of what follows:
        # the traffic after it flushes it (here: 20 more heartbeats)
        data = b"".join(chunks) + _heartbeat(mav) * 20
        msgs = []
        pos = 0
        while pos < len(data):
            step = rng.randrange(1, 64)
            msgs += codec.feed(data[pos : pos + step])
            pos += step
    reached = [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == list(range(1, n_good, 2))


def test_drop_reasons_are_finer_than_the_counters_and_add_up_to_them() -> None:
    from gcs.wire.framing import DROP_REASONS, RxCounters

    heard: list[tuple[str, int]] = []
    codec = Codec(src_system=255, src_component=190, on_drop=lambda r, n: heard.append((r, n)))
    mav = _vehicle()
    bad_crc = bytearray(_heartbeat(mav))
    bad_crc[-1] ^= 0xFF
    flags = struct.pack("<BBBBBBBHB", 0xFD, 9, 0x80, 0, 0, 1, 1, 0, 0) + b"\x00" * 11
    unknown = struct.pack("<BBBBBBBHB", 0xFD, 3, 0, 0, 0, 1, 1, 0x3FFF, 0x0F) + b"\x00" * 5
    too_long = b"\xfd\xff\x00\x00\x00\x01\x01\x00\x00\x00"  # a HEARTBEAT claiming 255 bytes
    codec.feed(b"junk" + bytes(bad_crc) + flags + unknown + too_long + _heartbeat(mav))
    reasons = {r for r, _ in heard}
    assert {"garbage", "bad_crc", "bad_flags", "unknown_msgid", "bad_length"} <= reasons
    total = RxCounters()
    for r, n in heard:
        setattr(total, DROP_REASONS[r], getattr(total, DROP_REASONS[r]) + n)
    c = codec.counters
    assert (total.garbage_bytes, total.bad_crc, total.bad_frame, total.unknown_msgid) == (
        c.garbage_bytes,
        c.bad_crc,
        c.bad_frame,
        c.unknown_msgid,
    )


def test_an_autopilots_framing_foreign_ids_unknown_and_the_crc_judging_lengths() -> None:
    # the simulator's settings: a message of another dialect is an unknown id (resync), and a
    # false start claiming a long payload waits for it and fails its CRC
    from pymavlink.dialects.v20 import ardupilotmega as apm

    ap = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    meminfo = _pack(ap, apm.MAVLink_meminfo_message(1000, 2000))
    codec = Codec(src_system=1, src_component=0, foreign=False, strict_length=False)
    mav = _vehicle()
    assert [m.get_type() for m in codec.feed(meminfo + _heartbeat(mav))] == ["HEARTBEAT"]
    assert codec.counters.unknown_msgid == 1 and codec.counters.not_decoded == 0
    false_start = b"\xfd\xff\x00\x00\x00\x01\x01\x00\x00\x00"  # HEARTBEAT claiming 255 bytes
    assert codec.feed(false_start + _heartbeat(mav)) == []  # waits for the claimed length
    assert codec.pending > 0
    assert [m.get_type() for m in codec.skip_partial()] == ["HEARTBEAT"]  # given up: resynced
    assert codec.pending == 0 and codec.counters.bad_frame == 0
