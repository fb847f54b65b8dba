"""MAVLink 2 signing on the GCS codec: keys, refusals, the whitelist, replay, persistence."""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import ManualClock
from gcs.link.errors import SigningKeyError
from gcs.link.signing import (
    MAVLINK_EPOCH_UNIX_S,
    SigningConfig,
    SigningSession,
    key_from_passphrase,
    load_key_file,
    signing_timestamp,
    write_key_file,
)
from gcs.wire.framing import Codec

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
T0 = MAVLINK_EPOCH_UNIX_S + 300_000_000.0


def _sender(
    key: bytes | None, *, timestamp: int | None = None, link_id: int = 3
) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp if timestamp is not None else signing_timestamp(T0)
    return mav


def _frame(mav: mavlink.MAVLink, msg: object) -> bytes:
    buf = msg.pack(mav)  # type: ignore[attr-defined]
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def _receiver(key: bytes = KEY) -> Codec:
    session = SigningSession(SigningConfig(key), clock=ManualClock(T0))
    return Codec(src_system=255, src_component=190, signing=session)


def _hb() -> object:
    return mavlink.MAVLink_heartbeat_message(2, 3, 1, 4, 4, 3)


def _reached(i: int = 0) -> object:
    return mavlink.MAVLink_mission_item_reached_message(i)


def test_key_file_and_passphrase(tmp_path: Path) -> None:
    path = write_key_file(tmp_path / "fleet.key", KEY)
    assert load_key_file(path) == KEY
    assert oct(path.stat().st_mode & 0o777) == "0o600"
    (tmp_path / "k2").write_text(f"# comment\n\n  {KEY.hex().upper()}  \n")
    assert load_key_file(tmp_path / "k2") == KEY
    assert key_from_passphrase("outrider") == key_from_passphrase("outrider")
    assert len(key_from_passphrase("outrider")) == 32
    for text, why in [("abc", "64 hex"), (KEY.hex() + "\n" + KEY.hex(), "one line")]:
        (tmp_path / "bad").write_text(text)
        with pytest.raises(SigningKeyError, match="bad: a signing key file holds one line"):
            load_key_file(tmp_path / "bad")
        del why
    with pytest.raises(SigningKeyError, match="not found"):
        load_key_file(tmp_path / "missing.key")
    with pytest.raises(SigningKeyError, match="must not be empty"):
        key_from_passphrase("")
    with pytest.raises(SigningKeyError, match="32 bytes"):
        SigningConfig(b"short")


def test_good_wrong_and_missing_signatures_are_told_apart() -> None:
    rx = _receiver()
    good, wrong, none = _sender(KEY), _sender(OTHER), _sender(None)
    stream = b"".join(
        [
            _frame(good, _reached(1)),  # accepted
            _frame(wrong, _reached(2)),  # wrong key: refused
            _frame(none, _reached(3)),  # unsigned: refused
            _frame(none, _hb()),  # unsigned heartbeat: accepted (whitelist)
            _frame(wrong, _hb()),  # badly signed heartbeat: accepted (whitelist)
            _frame(good, _reached(4)),  # accepted
        ]
    )
    msgs = rx.feed(stream)
    assert [m.get_type() for m in msgs] == [
        "MISSION_ITEM_REACHED", "HEARTBEAT", "HEARTBEAT", "MISSION_ITEM_REACHED",
    ]  # fmt: skip
    assert [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"] == [1, 4]
    counters = SigningSession.counters([rx.mav])
    assert counters.good == 2
    assert counters.bad_signature == 2  # the wrong-key reached and the wrong-key heartbeat
    assert counters.rejected == 2  # wrong-key reached + unsigned reached
    assert counters.unsigned_accepted == 2
    assert rx.counters.signature_rejected == 2


def test_replays_are_refused_and_a_forged_future_timestamp_locks_nobody_out() -> None:
    rx = _receiver()
    good = _sender(KEY)
    first = _frame(good, _reached(1))
    assert len(rx.feed(first)) == 1
    assert rx.feed(first) == []  # the same packet again: timestamp not newer
    # a forged packet (wrong key) with a timestamp far in the future, same stream key
    forger = _sender(OTHER, timestamp=signing_timestamp(T0) + 10**9)
    assert rx.feed(_frame(forger, _reached(2))) == []
    assert [m.seq for m in rx.feed(_frame(good, _reached(3)))] == [3]


def test_outgoing_packets_are_signed_and_timestamps_persist(tmp_path: Path) -> None:
    ts_file = tmp_path / "fleet.key.timestamp"
    clock = ManualClock(T0)
    session = SigningSession(SigningConfig(KEY, ts_file), link_id=7, clock=clock)
    tx = Codec(src_system=255, src_component=190, signing=session)
    wire = tx.encode(_reached(5))
    vehicle = mavlink.MAVLink(None)
    vehicle.signing.secret_key = KEY
    vehicle.signing.timestamp = signing_timestamp(T0)
    (msg,) = vehicle.parse_buffer(wire)
    assert msg.get_signed() and msg.get_link_id() == 7
    for _ in range(100):
        tx.encode(_reached(6))
    session.persist()
    last = int(ts_file.read_text())
    assert last >= signing_timestamp(T0) + 100
    # a restart with the clock set back still starts past the persisted timestamp
    again = SigningSession(SigningConfig(KEY, ts_file), clock=ManualClock(T0 - 3600.0))
    assert again.now() > last
    # refresh moves the counter up to the clock
    clock.advance(10.0)
    session.refresh()
    assert tx.mav.signing.timestamp >= signing_timestamp(T0 + 10.0)
