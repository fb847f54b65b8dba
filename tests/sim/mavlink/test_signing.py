"""MAVLink 2 signing on the simulator's side: what it signs, what it refuses, and counts."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from gcs.wire.dialect import outrider as M
from planners.errors import ValidationError
from sim.mavlink.link import (
    MAVLINK_EPOCH_UNIX_S,
    SigningConfig,
    key_from_passphrase,
    load_key_file,
    signing_timestamp,
)
from sim.mavlink.vehicle import VehicleSpec
from tests.support.sim_lockstep import EPOCH, LockstepGcs, collect, make_sim, of_type, run_until

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def signed_vehicle():
    sim, (tr,) = make_sim(VehicleSpec("multicopter", "ardupilot", 1, "memory:"), signing_key=KEY)
    return sim, tr, sim.vehicles[0]


def asks_version(gcs: LockstepGcs) -> None:
    gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)


def answered(sim, gcs) -> bool:
    return (
        run_until(sim, gcs, lambda m: m.get_type() == "AUTOPILOT_VERSION", timeout_s=0.1)
        is not None
    )


def test_key_files_and_passphrases(tmp_path: Path) -> None:
    f = tmp_path / "key"
    f.write_text("# outrider test key\n" + KEY.hex() + "\n")
    assert load_key_file(f) == KEY
    assert key_from_passphrase("correct horse") == hashlib.sha256(b"correct horse").digest()
    f.write_text("not hex\n")
    with pytest.raises(ValidationError, match=r"key.*64 hex digits"):
        load_key_file(f)
    with pytest.raises(ValidationError, match="not found"):
        load_key_file(tmp_path / "missing")
    with pytest.raises(ValidationError, match="32 bytes"):
        SigningConfig(b"short")


def test_the_vehicle_signs_everything_and_accepts_the_right_key_only() -> None:
    sim, tr, v = signed_vehicle()
    good = LockstepGcs(tr, key=KEY)
    good.mav.signing.timestamp = signing_timestamp(EPOCH)
    verify = M.MAVLink(None)
    verify.signing.secret_key = KEY
    verify.robust_parsing = True
    sim.step()
    out = verify.parse_buffer(tr.take()) or []
    # all signed, all verify (ArduPilot's own messages, MEMINFO and the like, are not in this
    # dialect: pymavlink cannot check them, but they carry the signed flag)
    known = [m for m in out if not isinstance(m, M.MAVLink_unknown)]
    foreign = [m for m in out if isinstance(m, M.MAVLink_unknown)]
    assert known and all(getattr(m, "_signed", False) for m in known)
    assert all(m.get_msgbuf()[2] & 1 for m in foreign)
    assert verify.signing.goodsig_count == len(known) and verify.signing.badsig_count == 0
    asks_version(good)
    assert answered(sim, good)
    unsigned = LockstepGcs(tr, sysid=254)
    asks_version(unsigned)
    assert not answered(sim, unsigned)
    wrong = LockstepGcs(tr, sysid=253, key=OTHER)
    wrong.mav.signing.timestamp = signing_timestamp(EPOCH)
    asks_version(wrong)
    assert not answered(sim, wrong)
    unsigned.heartbeat()  # HEARTBEAT (and RADIO_STATUS) are let through unsigned
    sim.step()
    c = v.counters
    assert (c["rx_unsigned_rejected"], c["rx_bad_signature"], c["rx_unsigned_accepted"]) == (
        1,
        1,
        1,
    )


def test_replayed_and_forged_frames_are_refused_without_locking_out_the_gcs() -> None:
    sim, tr, v = signed_vehicle()
    gcs = LockstepGcs(tr, key=KEY)
    gcs.mav.signing.timestamp = signing_timestamp(EPOCH)
    frame = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert answered(sim, gcs)
    gcs.raw(frame)  # a replay: same timestamp
    assert not answered(sim, gcs)
    forged = bytearray(frame)
    forged[-12:-6] = (2**47).to_bytes(6, "little")  # a far future timestamp, signature wrong
    gcs.raw(bytes(forged))
    sim.step()
    assert v.counters["rx_bad_signature"] == 2
    asks_version(gcs)  # the real GCS is still heard (the stream's timestamp did not move)
    assert answered(sim, gcs)


def test_signing_timestamps_follow_simulated_time() -> None:
    sim, _tr, v = signed_vehicle()
    sim.run_for(10.0)
    expect = int((EPOCH + 10.0 - MAVLINK_EPOCH_UNIX_S) * 100_000)
    assert v.channel.signing_timestamp == pytest.approx(expect, abs=2000)  # within 20 ms


def test_setup_signing_turns_signing_on_and_a_zero_key_off() -> None:
    sim, (tr,) = make_sim(VehicleSpec("ugv", "px4", 1, "memory:"))
    v = sim.vehicles[0]
    gcs = LockstepGcs(tr)
    asks_version(gcs)
    assert answered(sim, gcs)
    gcs.send(M.MAVLink_setup_signing_message(1, 1, list(KEY), signing_timestamp(EPOCH)))
    sim.step()
    assert v.counters["signing_setup"] == 1
    asks_version(gcs)
    assert not answered(sim, gcs)  # unsigned now refused
    signed = LockstepGcs(tr, key=KEY)
    signed.mav.signing.timestamp = signing_timestamp(EPOCH) + 10
    asks_version(signed)
    assert answered(sim, signed)
    signed.send(M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))
    sim.step()
    asks_version(gcs)
    assert answered(sim, gcs) and v.counters["signing_disabled"] == 1


def test_the_timestamp_file_keeps_timestamps_moving_forward(tmp_path: Path) -> None:
    ts = tmp_path / "key.timestamp"
    spec = VehicleSpec("ugv", "ardupilot", 1, "memory:")
    sim, _ = make_sim(spec, signing_key=KEY, signing_timestamp_file=ts)
    sim.run_for(5.0)
    last = sim.vehicles[0].channel.signing_timestamp
    sim.close()
    saved = int(ts.read_text())
    assert saved == last
    # a rerun starting "earlier" (same epoch) still signs after the saved timestamp
    sim2, _ = make_sim(spec, signing_key=KEY, signing_timestamp_file=ts)
    with sim2:
        sim2.step()
        assert sim2.vehicles[0].channel.signing_timestamp > saved
    ts.write_text("garbage\n")
    with pytest.raises(ValidationError, match="one integer"):
        make_sim(spec, signing_key=KEY, signing_timestamp_file=ts)


def test_unsigned_streams_when_no_key() -> None:
    sim, (tr,) = make_sim(VehicleSpec("ugv", "ardupilot", 1, "memory:"))
    gcs = LockstepGcs(tr)
    msgs = collect(sim, gcs, 1.0)
    assert of_type(msgs, "HEARTBEAT") and not any(m.get_header().incompat_flags & 1 for m in msgs)
