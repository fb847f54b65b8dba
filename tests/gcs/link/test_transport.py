"""Transports and the registry over real sockets and a pseudo-terminal, with pymavlink-encoded
packets from plain sockets as the far end (the simulator is the far end in the other tests)."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import WallClock
from gcs.link import EndpointError, FleetConfig, MavlinkFleet, SysidCollision, VehicleSpec
from gcs.link.timing import LinkTiming
from gcs.wire.framing import Codec

FAST = LinkTiming(heartbeat_period_s=0.05, link_loss_s=0.5)


def _packer(sysid: int, compid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _hb(mav: mavlink.MAVLink, mav_type: int = mavlink.MAV_TYPE_QUADROTOR) -> bytes:
    msg = mavlink.MAVLink_heartbeat_message(mav_type, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)
    buf = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return buf


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _poll(predicate, timeout_s: float = 3.0) -> bool:  # type: ignore[no-untyped-def]
    clock = WallClock()
    while clock.now() < timeout_s:
        if predicate():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def udp_fleet() -> Iterator[MavlinkFleet]:
    cfg = FleetConfig(endpoints=("udpin:127.0.0.1:0",), timing=FAST, stream_rates_hz={})
    with MavlinkFleet(cfg) as fleet:
        yield fleet


def _gcs_address(fleet: MavlinkFleet) -> tuple[str, int]:
    _, host, port = fleet.endpoints[0].split(":")
    return host, int(port)


def test_unreachable_tcp_endpoint_is_a_clear_error() -> None:
    port = _free_port()
    cfg = FleetConfig(vehicles=(VehicleSpec("ugv", f"tcp:127.0.0.1:{port}"),))
    with pytest.raises(EndpointError, match=rf"tcp:127.0.0.1:{port}: cannot connect: .*refused"):
        MavlinkFleet(cfg).open()


def test_one_udpin_port_splits_a_mixed_stream_by_sysid(udp_fleet: MavlinkFleet) -> None:
    senders = []
    try:
        for sysid in (1, 2, 3):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.settimeout(2.0)
            senders.append((s, _packer(sysid)))
        kinds = [mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_TYPE_FIXED_WING,
                 mavlink.MAV_TYPE_QUADROTOR]  # fmt: skip
        addr = _gcs_address(udp_fleet)
        for (s, mav), kind in zip(senders, kinds, strict=True):
            s.sendto(_hb(mav, kind), addr)
        assert _poll(lambda: len(udp_fleet.vehicles()) == 3)
        by_sysid = {v.sysid: v for v in udp_fleet.vehicles()}
        assert [by_sysid[i].kind.value for i in (1, 2, 3)] == ["rover", "plane", "copter"]
        assert all(v.autopilot.value == "px4" for v in by_sysid.values())
        # every sender hears the GCS heartbeat (sent to each peer heard)
        for s, _ in senders:
            codec = Codec(src_system=1, src_component=1)
            heard = []
            while not heard:  # the capability probe's commands come too
                msgs = codec.feed(s.recv(4096), datagram=True)
                heard = [m for m in msgs if m.get_type() == "HEARTBEAT"]
            assert heard[0].type == mavlink.MAV_TYPE_GCS
            assert heard[0].get_srcSystem() == 255
    finally:
        for s, _ in senders:
            s.close()


def test_two_peers_with_one_sysid_are_a_collision(udp_fleet: MavlinkFleet) -> None:
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        addr = _gcs_address(udp_fleet)
        ma, mb = _packer(7), _packer(7)
        a.sendto(_hb(ma), addr)
        assert _poll(lambda: len(udp_fleet.vehicles()) == 1)
        b.sendto(_hb(mb), addr)
        assert _poll(lambda: bool(udp_fleet.collisions))
        err = udp_fleet.collisions[0]
        assert isinstance(err, SysidCollision) and err.sysid == 7
        assert "SYSID_THISMAV" in str(err) and str(b.getsockname()[1]) in str(err)
    finally:
        a.close()
        b.close()


def test_serial_endpoint_on_a_pseudo_terminal() -> None:
    master, slave = os.openpty()
    try:
        device = os.ttyname(slave)
        cfg = FleetConfig(vehicles=(VehicleSpec("rover", f"serial:{device}:115200"),),
                          timing=FAST, stream_rates_hz={})  # fmt: skip
        with MavlinkFleet(cfg) as fleet:
            mav = _packer(5)
            os.write(master, b"\x00noise" + _hb(mav, mavlink.MAV_TYPE_GROUND_ROVER))
            fleet.wait_for_vehicles(timeout_s=3.0)
            assert fleet.vehicle("rover").sysid == 5
            codec = Codec(src_system=5, src_component=1)
            seen: list[str] = []
            assert _poll(lambda: bool(seen.extend(m.get_type() for m in codec.feed(
                os.read(master, 4096))) or "HEARTBEAT" in seen))  # fmt: skip
            assert fleet.rx_totals().garbage_bytes >= 6
    finally:
        os.close(master)
        os.close(slave)
    with pytest.raises(EndpointError, match="serial:/nonexistent/tty:57600: cannot open"):
        MavlinkFleet(FleetConfig(vehicles=(VehicleSpec("x", "serial:/nonexistent/tty"),))).open()


def test_tcp_client_reconnects_after_the_server_drops_it() -> None:
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(2)
    server.settimeout(5.0)
    port = server.getsockname()[1]
    cfg = FleetConfig(vehicles=(VehicleSpec("v", f"tcp:127.0.0.1:{port}"),),
                      timing=LinkTiming(reconnect_period_s=0.05, heartbeat_period_s=0.05),
                      stream_rates_hz={})  # fmt: skip
    try:
        with MavlinkFleet(cfg) as fleet:
            first, _ = server.accept()
            first.sendall(_hb(_packer(1)))
            fleet.wait_for_vehicles(timeout_s=3.0)
            first.close()
            second, _ = server.accept()  # the GCS dialled again
            second.settimeout(2.0)
            data = second.recv(4096)  # and greets with its heartbeat
            msgs = Codec(src_system=1, src_component=1).feed(data)
            assert any(m.get_type() == "HEARTBEAT" for m in msgs)
            second.close()
    finally:
        server.close()


def test_bad_datagrams_are_dropped_and_counted(udp_fleet: MavlinkFleet) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        addr = _gcs_address(udp_fleet)
        mav = _packer(9)
        good = _hb(mav)
        bad_crc = bytearray(_hb(mav))
        bad_crc[-2] ^= 0x55
        nan_attitude = bytes(mavlink.MAVLink_attitude_message(
            1, float("nan"), 0, 0, 0, 0, 0).pack(mav))  # fmt: skip
        for payload in (
            b"\xff" * 50,
            bytes(bad_crc),
            good[:9],
            nan_attitude,
            os.urandom(300),
            good,
        ):
            s.sendto(payload, addr)
        assert _poll(lambda: len(udp_fleet.vehicles()) == 1)
        assert _poll(lambda: udp_fleet.rx_totals().invalid_fields == 1)
        totals = udp_fleet.rx_totals()
        assert totals.bad_crc >= 1 and totals.truncated >= 1 and totals.garbage_bytes >= 50
    finally:
        s.close()


def test_capability_probe_falls_back_to_the_legacy_request(udp_fleet: MavlinkFleet) -> None:
    """An autopilot that refuses MAV_CMD_REQUEST_MESSAGE is asked with the legacy
    MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, and its AUTOPILOT_VERSION is taken."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(2.0)
    mav = _packer(4)
    try:
        s.sendto(_hb(mav), _gcs_address(udp_fleet))
        codec = Codec(src_system=4, src_component=1)
        seen: list[int] = []
        while mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES not in seen:
            data, addr = s.recvfrom(4096)
            for m in codec.feed(data, datagram=True):
                if m.get_type() != "COMMAND_LONG":
                    continue
                seen.append(m.command)
                refuse = m.command == mavlink.MAV_CMD_REQUEST_MESSAGE and m.param1 == 148
                ack = mavlink.MAVLink_command_ack_message(
                    m.command,
                    mavlink.MAV_RESULT_UNSUPPORTED if refuse else mavlink.MAV_RESULT_ACCEPTED,
                    0, 0, 255, 190,
                )  # fmt: skip
                s.sendto(bytes(ack.pack(mav)), addr)
        version = mavlink.MAVLink_autopilot_version_message(
            mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT, 1, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0, 0, 42,
        )  # fmt: skip
        s.sendto(bytes(version.pack(mav)), addr)
        v = udp_fleet.vehicle(4)
        st = v.wait_until(lambda st: st.capabilities is not None, timeout_s=3.0)
        assert st.capabilities == mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert seen.index(mavlink.MAV_CMD_REQUEST_MESSAGE) < seen.index(
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
        )
    finally:
        s.close()


def test_tcpin_accepts_vehicles_that_dial_in() -> None:
    cfg = FleetConfig(endpoints=("tcpin:127.0.0.1:0",), timing=FAST, stream_rates_hz={})
    with MavlinkFleet(cfg) as fleet:
        _, host, port = fleet.endpoints[0].split(":")
        clients = [socket.create_connection((host, int(port)), timeout=2.0) for _ in range(2)]
        try:
            for sysid, c in enumerate(clients, start=1):
                c.sendall(_hb(_packer(sysid)))
            assert _poll(lambda: len(fleet.vehicles()) == 2)
            for c in clients:  # each connection gets the GCS heartbeat
                codec = Codec(src_system=9, src_component=1)
                heard: list[str] = []
                while "HEARTBEAT" not in heard:
                    heard += [m.get_type() for m in codec.feed(c.recv(4096))]
        finally:
            for c in clients:
                c.close()
