"""The bundled simulator against real ArduPilot SITL: the same scenario, the same assertions.

Where they disagree the simulator is wrong (it is a model of the autopilot). Each test runs on
``sim`` (the bundled simulator's ArduPilot, over TCP as ``outrider sim`` serves it) and on
``sitl`` (ArduPilot SITL from ``$OUTRIDER_SITL_DIR`` or ../shared/sitl; skipped with the reason
where the binaries are not found), with the same plain pymavlink ground station
(tests/support/plain_gcs.py). What they check is what the GCS depends on:

* uploads are refused while the autopilot starts (UNSUPPORTED before its first HEARTBEAT,
  then NO_SPACE, "Only 0 items are supported", until its mission storage is up) and accepted
  after;
* ArduCopter streams no telemetry until a GCS asks for it, Rover does from boot;
* a mission.dat it cannot take is closed with an ACK and changes nothing (a GCS must read
  back); a good one is written in place;
* only messages of the autopilot's own dialect cross between its links, and only toward a link
  it has heard from: a companion's TUNNEL reaches a GCS that sent its HEARTBEAT, Outrider's
  private payload messages do not;
* a download is stateless: item requests sent together, in any order, are each answered (the
  GCS's read-back keeps several outstanding).
"""

from __future__ import annotations

import socket
import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm

from gcs.link.ftp import MISSION_FILE, mission_dat
from gcs.link.messages import MissionItem
from gcs.wire.dialect import outrider as odialect
from gcs.wire.tunnel import PAYLOAD_TYPE, Wrapper
from sim.mavlink.simulator import SimConfig, Simulator
from sim.mavlink.vehicle import VehicleSpec
from sim.sitl import SITL_DIR_ENV, SitlInstance, find_sitl_dir
from tests.support.plain_gcs import (
    BOOT_TIMEOUT_S,
    HOME,
    LAT7,
    LON7,
    REL_INT,
    REPLY_TIMEOUT_S,
    WAYPOINT,
    Gcs,
    Item,
    home_item,
)
from tests.support.sim_lockstep import EPOCH, small_world

pytestmark = pytest.mark.slow

TARGETS = ["sim", "sitl"]
WATCH_S = 3.0  # wall seconds of listening (15 s simulated at 5x)


@pytest.fixture(autouse=True)
def _mavlink2(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.setenv("MAVLINK20", "1")
    saved = (mavutil.mavlink, mavutil.current_dialect)
    yield
    mavutil.mavlink, mavutil.current_dialect = saved


@dataclass
class Autopilot:
    """One running autopilot: where the GCS connects (``serial0``), where a companion computer
    does (``serial1``: SITL's second port; the simulator's one port, which routes between its
    clients as an autopilot routes between its links), and a GCS on ``serial0``."""

    gcs: Gcs
    serial1: str
    sysid: int


@contextmanager
def autopilot(
    target: str,
    kind: str,
    *,
    speedup: float = 1.0,
    on_connected: Callable[[Gcs], None] | None = None,
) -> Iterator[Autopilot]:
    """Boot ``kind`` on ``target`` with a GCS connected from its first moment: SITL boots when
    its SERIAL0 is connected; the simulator is started once the GCS's connection is in its
    listening socket's queue. ``on_connected(gcs)`` runs before the autopilot answers."""
    if target == "sitl":
        if find_sitl_dir() is None:
            pytest.skip(f"ArduPilot SITL binaries not found (set ${SITL_DIR_ENV})")
        with SitlInstance(kind, home=HOME, speedup=speedup) as s:
            g = Gcs(s.serial0, s.sysid, on_connected=on_connected)
            try:
                yield Autopilot(g, s.serial1, s.sysid)
            finally:
                g.close()
        return
    spec = VehicleSpec(kind, "ardupilot", 1, "tcp:127.0.0.1:0", name=kind)
    cfg = SimConfig(vehicles=(spec,), speedup=speedup, unix_epoch_s=EPOCH)
    with Simulator(cfg, world=small_world()) as sim:
        endpoint = sim.endpoints[0]

        def started(g: Gcs) -> None:
            if on_connected is not None:
                on_connected(g)
            sim.start()

        g = Gcs(endpoint, 1, on_connected=started)
        try:
            yield Autopilot(g, endpoint, 1)
        finally:
            g.close()


def _mission() -> list[Item]:
    wp = Item(WAYPOINT, REL_INT, 0, 0, 0, 0, LAT7 + 9000, LON7, 0.0)
    return [home_item(), wp]


@pytest.mark.parametrize("target", TARGETS)
def test_uploads_are_refused_while_the_autopilot_starts(target: str) -> None:
    """A MISSION_COUNT already there when the autopilot starts is answered UNSUPPORTED (its
    mission protocols do not exist yet); one sent on its first HEARTBEAT NO_SPACE with "Only 0
    items are supported" (its storage is not up); the same upload is accepted a moment
    later.

    How far SITL's start has got when the count is read is up to the scheduler: on a machine
    loaded beyond its cores the first count once met NO_SPACE. So on SITL the answers must
    only go through those phases in order; the simulator (lockstep with its GCS connection)
    must give the first two exactly."""
    items = _mission()
    phases = (apm.MAV_MISSION_UNSUPPORTED, apm.MAV_MISSION_NO_SPACE, apm.MAV_MISSION_ACCEPTED)

    def count_at_once(g: Gcs) -> None:
        g.conn.mav.mission_count_send(1, 1, len(items), 0)

    with autopilot(target, "ugv", on_connected=count_at_once) as ap:
        first = ap.gcs.answer_requests(items, since=0)
        second = ap.gcs.upload(items)
        assert first.ack in phases[:2] and second.ack in phases, (first, second)
        assert phases.index(first.ack) <= phases.index(second.ack), (first, second)
        if target == "sim":
            assert (first.ack, second.ack) == phases[:2], (first, second)
        if apm.MAV_MISSION_NO_SPACE in (first.ack, second.ack):
            said = ap.gcs.wait("STATUSTEXT", REPLY_TIMEOUT_S, lambda m: "items are" in m.text, 0)
            assert said is not None and said.text == "Only 0 items are supported"
        ap.gcs.upload_when_booted(items, timeout=BOOT_TIMEOUT_S)
        assert len(ap.gcs.download()) == len(items)


TELEMETRY = ("GLOBAL_POSITION_INT", "SYS_STATUS", "GPS_RAW_INT", "ATTITUDE", "MISSION_CURRENT")


def _from(ap: Autopilot, since: int) -> set[str]:
    return {m.get_type() for _t, _b, m in ap.gcs.log[since:] if m.get_srcSystem() == ap.sysid}


@pytest.mark.parametrize("target", TARGETS)
def test_copter_streams_nothing_until_asked_and_rover_streams_from_boot(target: str) -> None:
    with autopilot(target, "multicopter", speedup=5.0) as ap:
        ap.gcs.pump(WATCH_S)
        heard = _from(ap, 0)
        assert "HEARTBEAT" in heard
        assert not heard & set(TELEMETRY), heard
        ack = ap.gcs.set_interval(apm.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 2.0)
        assert ack is not None and ack.result == apm.MAV_RESULT_ACCEPTED
        mark = len(ap.gcs.log)
        assert ap.gcs.wait("GLOBAL_POSITION_INT", 10 * WATCH_S, since=mark) is not None
    with autopilot(target, "ugv", speedup=5.0) as ap:
        ap.gcs.pump(WATCH_S)
        heard = _from(ap, 0)
        assert {"GLOBAL_POSITION_INT", "SYS_STATUS", "MISSION_CURRENT"} <= heard, heard


def _companion_frames(sysid: int) -> bytes:
    """A companion computer's HEARTBEAT, an OUTRIDER_FOOTPRINT as the direct link carries it,
    and the same footprint wrapped in TUNNEL, as frames (component 191)."""
    mav = odialect.MAVLink(None, srcSystem=sysid, srcComponent=191)
    fp = odialect.MAVLink_outrider_footprint_message(
        1000, 7, LAT7, LON7, 80.0, 60.0, 1.0, -3.0, 0, 0
    )
    hb = odialect.MAVLink_heartbeat_message(odialect.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4, 3)
    out = hb.pack(mav) + fp.pack(mav)
    for t in Wrapper(sysid, 191).wrap(fp):
        out += t.pack(mav)
    return bytes(out)


@pytest.mark.parametrize("target", TARGETS)
def test_only_the_autopilots_own_dialect_crosses_its_links(target: str) -> None:
    """What a companion computer sends into its port reaches the GCS's link only once the GCS
    has said something there (ArduPilot forwards to links it has heard from); then its TUNNEL
    does and its private OUTRIDER_FOOTPRINT (unknown to ArduPilot: a bad CRC there) never
    does."""

    def from_companion(since: int = 0) -> list[Any]:
        return [m for _t, _b, m in ap.gcs.log[since:] if m.get_srcComponent() == 191]

    with autopilot(target, "ugv", speedup=5.0) as ap:
        host, port = ap.serial1.split(":")[1:]
        with socket.create_connection((host, int(port)), timeout=10) as comp:
            frames = _companion_frames(ap.sysid)
            for _ in range(5):
                comp.sendall(frames)
                ap.gcs.pump(0.3)
            assert not from_companion(), [m.get_type() for m in from_companion()]
            mark = len(ap.gcs.log)
            ap.gcs.conn.mav.heartbeat_send(apm.MAV_TYPE_GCS, apm.MAV_AUTOPILOT_INVALID, 0, 0, 4)
            ap.gcs.pump(0.3)
            for _ in range(5):
                comp.sendall(frames)
                ap.gcs.pump(0.3)
        got = from_companion(mark)
        tunnels = [m for m in got if m.get_type() == "TUNNEL" and m.payload_type == PAYLOAD_TYPE]
        assert tunnels, [m.get_type() for m in got]
        assert "HEARTBEAT" in {m.get_type() for m in got}
        # (pymavlink gives a frame of an id outside its dialect as UNKNOWN_<id>, no header)
        footprint = f"UNKNOWN_{odialect.MAVLINK_MSG_ID_OUTRIDER_FOOTPRINT}"
        assert not [m for _t, _b, m in ap.gcs.log if m.get_type() == footprint]


_FTP_HEADER = struct.Struct("<HBBBBBBI")


def _ftp_write(g: Gcs, data: bytes, seq: int) -> list[int]:
    """Write ``data`` to @MISSION/mission.dat by hand (CreateFile, WriteFile chunks,
    TerminateSession); the reply opcodes (128 ACK, 129 NAK)."""

    def ask(session: int, opcode: int, offset: int, payload: bytes) -> tuple[int, int]:
        head = _FTP_HEADER.pack(seq + len(replies) * 2, session, opcode, len(payload), 0, 0, 0,
                                offset)  # fmt: skip
        mark = len(g.log)
        g.conn.mav.file_transfer_protocol_send(0, 1, 1, list((head + payload).ljust(251, b"\0")))
        m = g.wait("FILE_TRANSFER_PROTOCOL", REPLY_TIMEOUT_S, None, mark)
        assert m is not None, f"no FTP reply to opcode {opcode}"
        _s, sess, op, *_rest = _FTP_HEADER.unpack(bytes(m.payload[:12]))
        replies.append(op)
        return sess, op

    replies: list[int] = []
    session, _op = ask(0, 6, 0, MISSION_FILE.encode())
    for off in range(0, len(data), 239):
        ask(session, 7, off, data[off : off + 239])
    ask(session, 1, 0, b"")
    return replies


@pytest.mark.parametrize("target", TARGETS)
def test_a_mission_file_it_cannot_take_is_acked_and_changes_nothing(target: str) -> None:
    """ArduPilot closes a mission.dat that does not parse (bad magic, fewer items than its
    header says) or leaves a gap with an ACK and keeps its list; a good one replaces items in
    place and may extend it."""
    with autopilot(target, "ugv", speedup=2.0) as ap:
        g = ap.gcs
        g.conn.mav.heartbeat_send(apm.MAV_TYPE_GCS, apm.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        items = [*_mission(), replace(_mission()[1], x=LAT7 + 18000)]
        g.upload_when_booted(items)
        before = g.download()
        one = [MissionItem.waypoint(HOME[0] + 0.002, HOME[1], 0.0)]
        good = mission_dat(one, start=1, target=(ap.sysid, 1))
        # (a file cut inside its last item is not here: SITL took one cut by 5 bytes with
        # zeros for them, and refused one cut by 19; the GCS never closes a partial file)
        bad = {
            "bad magic": b"\0\0" + good[2:],
            "a gap": mission_dat(one, start=len(items) + 2, target=(ap.sysid, 1)),
            "header only": good[:10],
            "count above the items": good[:8] + (5).to_bytes(2, "little") + good[10:],
        }
        seq = 10
        for why, data in bad.items():
            assert _ftp_write(g, data, seq)[-1] == 128, why
            seq += 20
            assert g.download() == before, why
        assert _ftp_write(g, good, seq) == [128, 128, 128]
        after = g.download()
        assert len(after) == len(items) and after[1].x == round((HOME[0] + 0.002) * 1e7)
        assert after[2] == before[2]
        five = [MissionItem.waypoint(HOME[0] + 0.001 * k, HOME[1], 0.0) for k in range(1, 6)]
        assert _ftp_write(g, mission_dat(five, start=1, target=(ap.sysid, 1)), seq + 20)[-1] == 128
        assert len(g.download()) == 6


@pytest.mark.parametrize("target", TARGETS)
def test_item_requests_sent_together_are_each_answered(target: str) -> None:
    """ArduPilot answers every MISSION_REQUEST_INT on its own, with no download state, so a
    read-back may keep several requests outstanding (the GCS keeps 5; MAVProxy does too)."""
    with autopilot(target, "ugv", speedup=2.0) as ap:
        g = ap.gcs
        g.conn.mav.heartbeat_send(apm.MAV_TYPE_GCS, apm.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        items = [home_item()] + [
            Item(WAYPOINT, REL_INT, 0, 0, 0, 0, LAT7 + 9000 * k, LON7, 0.0) for k in range(1, 8)
        ]
        g.upload_when_booted(items)
        mark = len(g.log)
        order = [5, 1, 7, 2, 6, 3, 4]
        for seq in order:  # no REQUEST_LIST first: ArduPilot keeps no download state
            g.conn.mav.mission_request_int_send(ap.sysid, 1, seq, 0)
        got: dict[int, Item] = {}
        for _ in order:
            m = g.wait("MISSION_ITEM_INT", REPLY_TIMEOUT_S, lambda m: m.seq not in got, mark)
            assert m is not None, f"answered {sorted(got)} of {order}"
            got[m.seq] = Item.of(m)
        assert sorted(got) == sorted(order)
        assert [got[k].x for k in range(1, 8)] == [LAT7 + 9000 * k for k in range(1, 8)]
