"""The simulated ArduPilot's MAVLink FTP mission file (sim/mavlink/ftp.py), driven by the GCS's
own FTP writer (gcs/link/ftp.py) and by hand for the refusals."""

from __future__ import annotations

import struct

from gcs.link.ftp import MISSION_FILE, FtpWrite, mission_dat
from gcs.link.messages import MissionItem, decode
from gcs.link.mission_protocol import TransferState
from gcs.link.timing import LinkTiming, RttEstimator
from gcs.wire.dialect import outrider as M
from sim.mavlink.ftp import MissionFtpServer

TARGET = (1, 1)


def _items(n: int) -> list[MissionItem]:
    return [MissionItem.waypoint(49.5 + k * 1e-4, 11.25, 0.0) for k in range(n)]


def _server(accept: bool = True) -> tuple[MissionFtpServer, list, list]:
    sent: list = []
    applied: list = []

    def apply(f: object) -> bool:
        applied.append(f)
        return accept

    return MissionFtpServer(send=sent.append, apply=apply), sent, applied


def _wire(msg: object, src: tuple[int, int]) -> object:
    """``msg`` as it arrives from ``src`` (packed and parsed by pymavlink)."""
    mav = M.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return M.MAVLink(None).decode(bytearray(msg.pack(mav)))  # type: ignore[attr-defined]


def _run(fw: FtpWrite, server: MissionFtpServer, sent: list, drop: set[int] = frozenset()) -> None:
    out = fw.start(0.0)
    now, k = 0.0, 0
    while not fw.done and now < 60.0:
        for m in out:
            k += 1
            if k in drop:
                continue
            server.handle(_wire(m, (255, 190)))
        out = []
        while sent:
            reply = decode(_wire(sent.pop(0), TARGET))
            out += fw.on_message(reply, now)
        now += 0.05
        out += fw.on_tick(now)


def test_the_gcs_writes_a_mission_file_the_vehicle_takes_whole() -> None:
    server, sent, applied = _server()
    data = mission_dat(_items(30), start=1, target=TARGET)  # 10 + 30 x 38 bytes
    chunks = -(-len(data) // 239)
    fw = FtpWrite(TARGET, 0, LinkTiming(), RttEstimator(), data=data, seq0=7)
    _run(fw, server, sent)
    assert fw.outcome is not None and fw.outcome.state is TransferState.DONE
    assert len(applied) == 1 and server.uploads == 1
    f = applied[0]
    assert (f.start, f.clear, len(f.items)) == (1, False, 30)
    assert [m.x for m in f.items] == [it.x for it in _items(30)]
    assert chunks == 5 and fw.next_seq == (7 + 2 * (1 + chunks + 1)) & 0xFFFF


def test_lost_requests_and_replies_are_sent_again_and_do_not_write_twice() -> None:
    server, sent, applied = _server()
    data = mission_dat(_items(12), start=1, target=TARGET)
    fw = FtpWrite(TARGET, 0, LinkTiming(), RttEstimator(), data=data)
    _run(fw, server, sent, drop={2, 4})  # two requests lost once each
    assert fw.outcome is not None and fw.outcome.state is TransferState.DONE
    assert len(applied) == 1 and fw.outcome.retransmissions >= 1


def test_a_broken_file_an_unknown_path_and_a_second_upload_are_refused() -> None:
    server, sent, applied = _server()
    # a file it cannot take is closed with an ACK all the same and changes nothing, as
    # ArduPilot SITL does (only a read-back tells): truncated, bad magic
    good = mission_dat(_items(3), start=1, target=TARGET)
    for k, bad in enumerate((good[:-5], b"\0\0" + good[2:])):
        fw = FtpWrite(TARGET, 0, LinkTiming(), RttEstimator(), data=bad, seq0=100 * k)
        _run(fw, server, sent)
        assert fw.outcome is not None and fw.outcome.state is TransferState.DONE
    assert applied == [] and server.rejected == 2 and server.uploads == 0
    other = FtpWrite(
        TARGET, 0, LinkTiming(), RttEstimator(), path="@PARAM/param.pck", data=b"x", seq0=300
    )
    _run(other, server, sent)
    assert other.outcome is not None and other.outcome.result == "FTP_NAK_FILE_NOT_FOUND"
    # an upload in progress: a second CreateFile is refused
    head = struct.pack("<HBBBBBBI", 100, 0, 6, len(MISSION_FILE), 0, 0, 0, 0)
    create = M.MAVLink_file_transfer_protocol_message(
        0, 1, 1, list((head + MISSION_FILE.encode()).ljust(251, b"\0"))
    )
    server.handle(_wire(create, (255, 190)))
    head2 = struct.pack("<HBBBBBBI", 102, 0, 6, len(MISSION_FILE), 0, 0, 0, 0)
    again = M.MAVLink_file_transfer_protocol_message(
        0, 1, 1, list((head2 + MISSION_FILE.encode()).ljust(251, b"\0"))
    )
    server.handle(_wire(again, (255, 190)))
    first, second = (decode(_wire(m, TARGET)) for m in sent[-2:])
    assert (first.opcode, second.opcode) == (128, 129) and second.data[0] == 5
