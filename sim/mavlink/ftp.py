"""The part of MAVLink FTP (https://mavlink.io/en/services/ftp.html) an ArduPilot vehicle
serves for missions: writing ``@MISSION/mission.dat`` (``AP_Filesystem_Mission``).

A GCS opens the file (CreateFile or OpenFileWO: a session), writes it (WriteFile, offset and
up to 239 bytes), and closes it (TerminateSession); on close the vehicle parses it -- a 10-byte
header (magic 0x763d, MAV_MISSION_TYPE, options, start, item count) and packed MISSION_ITEM_INT
payloads -- and writes the items in place from ``start`` (the old list is cleared first unless
options bit 0, NO_CLEAR, is set). TerminateSession is ACKed whether the vehicle could take the
file or not: one that does not parse (bad magic, truncated), starts beyond the list's end or
holds more than the vehicle stores changes nothing, silently (measured on ArduRover 4.7.0-dev
SITL: every such close was ACKed, the mission read back unchanged; a list longer than the old
one, or one starting at its end, is taken and extends it). A GCS learns what happened only by
reading the list back (``rejected`` counts them here). One upload at a time; a repeated request
(the same sequence number: the GCS missed the reply) gets the last reply again. ResetSessions
closes everything; every other opcode or path is answered with a NAK (UNKNOWN_COMMAND,
FILE_NOT_FOUND), as a vehicle without those files would.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gcs.wire.dialect import outrider as mavlink

__all__ = ["MissionFile", "MissionFtpServer"]

MISSION_PATH = "@MISSION/mission.dat"
MAGIC = 0x763D
NO_CLEAR = 1
ITEM_LEN = 38
_HEADER = struct.Struct("<HBBBBBBI")
_DAT = struct.Struct("<HHHHH")

OP_TERMINATE, OP_RESET, OP_CREATE, OP_WRITE, OP_OPEN_WO = 1, 2, 6, 7, 11
OP_ACK, OP_NAK = 128, 129
ERR_FAIL_ERRNO, ERR_INVALID_SESSION, ERR_NO_SESSIONS = 2, 4, 5
ERR_UNKNOWN_COMMAND, ERR_FILE_NOT_FOUND = 7, 10
ENOSPC = 28
MAX_FILE = 1 << 20


@dataclass(frozen=True)
class MissionFile:
    """A parsed mission.dat: where its items go and the MISSION_ITEM_INT fields of each."""

    mission_type: int
    start: int
    clear: bool
    items: tuple[Any, ...]  # MAVLink_mission_item_int_message


def parse_mission_dat(data: bytes, mav: Any) -> MissionFile | None:
    """The file's items, or None when it is not a complete, well-formed mission.dat."""
    if len(data) < _DAT.size:
        return None
    magic, mtype, options, start, n = _DAT.unpack_from(data)
    if magic != MAGIC or len(data) != _DAT.size + n * ITEM_LEN or n == 0:
        return None
    cls = mavlink.MAVLink_mission_item_int_message
    items = []
    for i in range(n):
        raw = data[_DAT.size + i * ITEM_LEN : _DAT.size + (i + 1) * ITEM_LEN]
        if not any(raw):
            return None  # a hole the client never filled
        fields = cls.unpacker.unpack(raw)
        # wire order -> constructor order (the packed struct sorts fields by size)
        values = dict(zip(cls.ordered_fieldnames, fields, strict=True))
        items.append(cls(*(values[name] for name in cls.fieldnames)))
    return MissionFile(int(mtype), int(start), not options & NO_CLEAR, tuple(items))


@dataclass
class _Session:
    path: str
    data: bytearray = field(default_factory=bytearray)


class MissionFtpServer:
    """The vehicle side (see the module docstring).

    apply : called with the parsed file on close; returns True when the vehicle took it.
    """

    def __init__(
        self, *, send: Callable[[Any], None], apply: Callable[[MissionFile], bool]
    ) -> None:
        self._send = send
        self._apply = apply
        self._mav = mavlink.MAVLink(None)
        self._sessions: dict[int, _Session] = {}
        self._last: tuple[tuple[int, int], int, Any] | None = None  # (peer, request seq, reply)
        self.uploads = 0  # files taken
        self.rejected = 0  # files closed (and ACKed) that changed nothing

    def handle(self, msg: Any) -> None:
        raw = bytes(msg.payload)
        seq, session, opcode, size, _req, _burst, _pad, offset = _HEADER.unpack_from(raw)
        data = raw[12 : 12 + min(size, len(raw) - 12)]
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._last is not None and self._last[0] == peer and self._last[1] == seq:
            self._send(self._last[2])  # a repeat: the reply it missed
            return
        ok, reply_session, out = self._do(opcode, session, offset, data)
        head = _HEADER.pack(
            (seq + 1) & 0xFFFF, reply_session, OP_ACK if ok else OP_NAK, len(out), opcode, 0, 0,
            offset,
        )  # fmt: skip
        reply = mavlink.MAVLink_file_transfer_protocol_message(
            0, peer[0], peer[1], list((head + out).ljust(251, b"\0"))
        )
        self._last = (peer, seq, reply)
        self._send(reply)

    def _do(self, opcode: int, session: int, offset: int, data: bytes) -> tuple[bool, int, bytes]:
        if opcode == OP_RESET:
            self._sessions.clear()
            return True, 0, b""
        if opcode in (OP_CREATE, OP_OPEN_WO):
            path = data.split(b"\0", 1)[0].decode("ascii", "replace")
            if path != MISSION_PATH:
                return False, 0, bytes([ERR_FILE_NOT_FOUND])
            if self._sessions:
                return False, 0, bytes([ERR_NO_SESSIONS])  # one upload at a time
            self._sessions[0] = _Session(path)
            return True, 0, b""
        s = self._sessions.get(session)
        if opcode == OP_WRITE:
            if s is None:
                return False, session, bytes([ERR_INVALID_SESSION])
            if offset + len(data) > MAX_FILE:
                return False, session, bytes([ERR_FAIL_ERRNO, ENOSPC])
            if len(s.data) < offset + len(data):
                s.data.extend(b"\0" * (offset + len(data) - len(s.data)))
            s.data[offset : offset + len(data)] = data
            return True, session, b""
        if opcode == OP_TERMINATE:
            if s is None:
                return False, session, bytes([ERR_INVALID_SESSION])
            del self._sessions[session]
            parsed = parse_mission_dat(bytes(s.data), self._mav)
            if parsed is None or not self._apply(parsed):
                self.rejected += 1  # ACKed all the same, as ArduPilot does
            else:
                self.uploads += 1
            return True, session, b""
        return False, session, bytes([ERR_UNKNOWN_COMMAND])
