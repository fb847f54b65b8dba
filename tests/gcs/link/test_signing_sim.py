"""MAVLink 2 signing between the GCS link and the simulator: a shared key works; a wrong key
or none is refused by both sides, and each side counts what it refused."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import UnixClock, WallClock
from gcs.link import CommandFailed, FleetConfig, LinkTiming, MavlinkFleet, VehicleSpec
from gcs.link.errors import VehicleNotFound
from gcs.link.signing import SigningConfig, signing_timestamp, write_key_file
from tests.support.link_sim import SimVehicle, fleet_for, line_mission, poll, running_sim

KEY = bytes.fromhex("6f7574726964657220736967" + "00" * 20)
WRONG = bytes(range(32))
QUICK = LinkTiming(command_timeout_s=0.1, command_retries=2)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _packet(msg: object, key: bytes | None) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = signing_timestamp(UnixClock().now())
    return bytes(msg.pack(mav))  # type: ignore[attr-defined]


def test_a_shared_key_works_from_a_key_file_with_timestamps_kept(tmp_path: Path) -> None:
    key_file = write_key_file(tmp_path / "fleet.key", KEY)
    signing = SigningConfig.from_key_file(key_file)
    with (
        running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=10.0, signing_key=KEY) as sim,
        fleet_for(sim, signing=signing) as fleet,
    ):
        v = fleet.vehicle(1)
        st = v.wait_until(lambda s: s.latitude_deg is not None, timeout_s=5.0)
        v.upload_mission(line_mission(st.latitude_deg, st.longitude_deg, 10, alt_m=0.0))
        v.set_mode("HOLD")
        sv = sim.vehicles[0]
        assert sv.counters["rx_bad_signature"] == 0 and sv.counters["rx_unsigned_rejected"] == 0
        stats = fleet.stats()[0]
        assert stats.signing.good > 20 and stats.signing.rejected == 0
    assert int(Path(str(key_file) + ".timestamp").read_text()) > signing_timestamp(
        UnixClock().now() - 60.0
    )


def test_a_wrong_key_is_refused_by_both_sides() -> None:
    with (
        running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=10.0, signing_key=KEY) as sim,
        fleet_for(sim, signing=SigningConfig(WRONG), timing=QUICK, wait=False) as fleet,
    ):
        # nothing it sends is used, its unsigned-or-bad heartbeats neither (they pass
        # pymavlink's whitelist): no vehicle appears, and the error names the key
        assert poll(lambda: fleet.stats()[0].signing.bad_signature > 20, timeout_s=30.0)
        stats = fleet.stats()[0]
        assert stats.signing.rejected > 20  # we refused its telemetry...
        assert poll(lambda: fleet.stats()[0].signing.unsigned_accepted >= 1, timeout_s=30.0)
        assert poll(lambda: fleet.rx_totals().unsigned_ignored >= 1, timeout_s=30.0)
        # ...its heartbeats passed pymavlink's whitelist and were not used
        with pytest.raises(VehicleNotFound, match=r"sysid 1 \(\d+\).*signing key"):
            fleet.wait_for_vehicles(timeout_s=1.0)
        assert fleet.vehicles() == []
        # the vehicle lets our wrongly signed heartbeats pass its whitelist, as ArduPilot does
        assert poll(lambda: sim.vehicles[0].counters["rx_unsigned_accepted"] >= 1, timeout_s=10.0)


def test_no_signature_is_refused_by_both_sides() -> None:
    # an unsigned GCS: the signed vehicle refuses all but its heartbeats
    with (
        running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=10.0, signing_key=KEY) as sim,
        fleet_for(sim, timing=QUICK) as fleet,
    ):
        v = fleet.vehicle(1)
        with pytest.raises(CommandFailed, match="TIMEOUT"):
            v.set_mode("HOLD")
        sv = sim.vehicles[0]
        assert sv.counters["rx_unsigned_rejected"] >= 3
        assert sv.counters["rx_unsigned_accepted"] >= 1  # our HEARTBEATs
    # a signed GCS: an unsigned vehicle's packets are all refused or ignored
    with (
        running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=10.0) as sim,
        fleet_for(sim, signing=SigningConfig(KEY), timing=QUICK, wait=False) as fleet,
    ):
        assert poll(lambda: fleet.stats()[0].signing.rejected > 20, timeout_s=30.0)
        # its heartbeats pass pymavlink's whitelist, and are not used
        assert poll(lambda: fleet.stats()[0].signing.unsigned_accepted >= 1, timeout_s=30.0)
        assert poll(lambda: fleet.rx_totals().unsigned_ignored >= 1, timeout_s=30.0)
        with pytest.raises(VehicleNotFound, match=r"heard only unsigned"):
            fleet.vehicle(1)


def test_forged_packets_injected_into_a_signed_link_are_refused_and_counted() -> None:
    """On a signed fleet, a third party on the same UDP port (unsigned, or with another key)
    gets nothing through to the GCS; on a signed vehicle, nothing through to the vehicle."""
    port = _free_udp_port()
    specs = (VehicleSpec("ugv", f"udpin:127.0.0.1:{port}", sysid=1),)
    cfg = FleetConfig(vehicles=specs, signing=SigningConfig(KEY))
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with (
            running_sim(
                SimVehicle("ugv", "ardupilot", 1, f"udpout:127.0.0.1:{port}"),
                speedup=10.0,
                signing_key=KEY,
            ) as sim,  # fmt: skip
            MavlinkFleet(cfg, clock=WallClock(speedup=10.0)) as fleet,
        ):
            fleet.wait_for_vehicles(timeout_s=10.0)
            v = fleet.vehicle("ugv")
            reached = mavlink.MAVLink_mission_item_reached_message(99)
            for key in (None, WRONG):
                for _ in range(10):
                    rogue.sendto(_packet(reached, key), ("127.0.0.1", port))
            assert poll(lambda: fleet.rx_totals().signature_rejected >= 20, timeout_s=30.0)
            assert v.state().last_reached_index is None  # none of them was believed
            # and the vehicle refuses a forged arm command sent straight to it
            sv = sim.vehicles[0]
            before = sv.counters["rx_bad_signature"] + sv.counters["rx_unsigned_rejected"]
            arm = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            target = sv.channel.transport.sockets()[0].getsockname()
            for key in (None, WRONG):
                rogue.sendto(_packet(arm, key), target)
            assert poll(
                lambda: (
                    sv.counters["rx_bad_signature"] + sv.counters["rx_unsigned_rejected"]
                    >= before + 2
                ),
                timeout_s=3.0,
            )
            assert not v.state().armed
    finally:
        rogue.close()
