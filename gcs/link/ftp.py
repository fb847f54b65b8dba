"""Writing a whole mission in one go over MAVLink FTP (ArduPilot's ``@MISSION/mission.dat``).

Why: ArduPilot Rover and Copter in AUTO restart their current command ("Auto mission changed,
restarted command", severity CRITICAL) once for every item the mission protocol writes, changed
or not (docs/ardupilot_sitl.md, "(c)"): re-sending a 120-item route restarts the leg 119 times.
ArduPilot also takes a mission as a file (``AP_Filesystem_Mission``): the items are written
together when the file is closed, so the change detector fires once per upload.

The file (``AP_Filesystem_Mission.h``): a 10-byte header -- magic 0x763d, MAV_MISSION_TYPE,
options (bit 0 NO_CLEAR: keep the old list and overwrite from ``start``), ``start`` (the
first index written), the number of items -- then each item as a packed MISSION_ITEM_INT
payload (38 bytes, not truncated). Items are written in place from ``start``; a list shorter
than the vehicle's leaves its old tail (ArduPilot's clear() refuses while a mission runs), so
the caller pads (:func:`mission_dat`).

The transfer (https://mavlink.io/en/services/ftp.html): CreateFile (the path) -> ACK with a
session; WriteFile (offset, at most 239 bytes) per chunk -> ACK; TerminateSession -> ACK
(ArduPilot parses the file on close). Each request waits for its reply; on a timeout it is
sent again with the same sequence number (the vehicle answers a repeat with its last reply);
a NAK ends the transfer with the error's name (the caller falls back to the mission
protocol). Like the mission transfers, it is a clock-driven state machine without I/O.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from gcs.link.messages import FtpReply, MissionItem
from gcs.link.mission_protocol import Transfer, TransferState

__all__ = ["MISSION_FILE", "FtpWrite", "mission_dat"]

MISSION_FILE = "@MISSION/mission.dat"
MISSION_MAGIC = 0x763D
OPT_NO_CLEAR = 1
CHUNK = 239  # data bytes of one FILE_TRANSFER_PROTOCOL payload
ITEM_LEN = 38  # MAVLINK_MSG_ID_MISSION_ITEM_INT_LEN

# opcodes and NAK errors (MAVLink FTP)
OP_TERMINATE, OP_CREATE, OP_WRITE = 1, 6, 7
OP_ACK, OP_NAK = 128, 129
NAK_ERRORS = {
    0: "NONE", 1: "FAIL", 2: "FAIL_ERRNO", 3: "INVALID_DATA_SIZE", 4: "INVALID_SESSION",
    5: "NO_SESSIONS_AVAILABLE", 6: "EOF", 7: "UNKNOWN_COMMAND", 8: "FILE_EXISTS",
    9: "FILE_PROTECTED", 10: "FILE_NOT_FOUND",
}  # fmt: skip

_HEADER = struct.Struct("<HBBBBBBI")
_DAT_HEADER = struct.Struct("<HHHHH")
_ITEM = struct.Struct("<ffffiifHHBBBBBB")  # MISSION_ITEM_INT's wire order (38 bytes)


def _packed_item(item: MissionItem, seq: int, target: tuple[int, int]) -> bytes:
    return _ITEM.pack(
        item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z, seq,
        item.command, target[0], target[1], item.frame, 0, int(item.autocontinue),
        item.mission_type,
    )  # fmt: skip


def mission_dat(
    items: Sequence[MissionItem],
    *,
    start: int,
    target: tuple[int, int],
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
) -> bytes:
    """The mission.dat image that writes ``items`` at indices ``start``.. of the vehicle's
    list, keeping the rest (NO_CLEAR)."""
    if not items:
        raise ValueError("mission.dat needs at least one item")
    body = b"".join(_packed_item(it, start + i, target) for i, it in enumerate(items))
    head = _DAT_HEADER.pack(MISSION_MAGIC, mission_type, OPT_NO_CLEAR, start, len(items))
    return head + body


@dataclass
class FtpWrite(Transfer):
    """Write ``data`` to the vehicle's file ``path`` (see the module docstring).

    ``seq0``: the first request's sequence number (the caller keeps one counter per vehicle,
    so that the vehicle's repeat detection never mistakes a new request for an old one).
    :attr:`next_seq` is where the caller's counter goes on.
    """

    path: str = MISSION_FILE
    data: bytes = b""
    seq0: int = 0
    _seq: int = 0
    _step: int = 0  # 0 create, 1.. writes, then terminate
    _session: int = 0
    _request: bytes = b""
    _sent_at: float = 0.0
    _steps: list[tuple[int, int, bytes]] = field(default_factory=list)

    @property
    def next_seq(self) -> int:
        return (self._seq + 1) & 0xFFFF

    def _message(self, opcode: int, offset: int, payload: bytes) -> mavlink.MAVLink_message:
        head = _HEADER.pack(self._seq, self._session, opcode, len(payload), 0, 0, 0, offset)
        self._request = (head + payload).ljust(251, b"\0")
        return mavlink.MAVLink_file_transfer_protocol_message(
            0, self.target[0], self.target[1], list(self._request)
        )

    def _send_step(self, now: float) -> list[mavlink.MAVLink_message]:
        opcode, offset, payload = self._steps[self._step]
        self._sent_at = now
        # the default timeout (the vehicle parses the whole file on TerminateSession)
        self._arm(now, item=False, heard=False)
        return [self._message(opcode, offset, payload)]

    def start(self, now: float) -> list[mavlink.MAVLink_message]:
        chunks = [
            (OP_WRITE, off, self.data[off : off + CHUNK]) for off in range(0, len(self.data), CHUNK)
        ]
        self._steps = [(OP_CREATE, 0, self.path.encode("ascii")), *chunks, (OP_TERMINATE, 0, b"")]
        self._seq = self.seq0 & 0xFFFF
        self._arm(now, item=False, heard=True)
        return self._send_step(now)

    def on_message(self, value: object, now: float) -> list[mavlink.MAVLink_message]:
        if self.done or not isinstance(value, FtpReply):
            return []
        if value.seq != ((self._seq + 1) & 0xFFFF):
            return []  # a reply to something else (or a late repeat)
        opcode = self._steps[self._step][0]
        if value.req_opcode != opcode:
            return []
        self._heard(now)
        if value.opcode == OP_NAK:
            code = value.data[0] if value.data else 0
            self._finish(TransferState.FAILED, f"FTP_NAK_{NAK_ERRORS.get(code, str(code))}")
            return []
        if value.opcode != OP_ACK:
            return []
        self._sample(now - self._sent_at)
        if opcode == OP_CREATE:
            self._session = value.session
        self._step += 1
        self._seq = (self._seq + 2) & 0xFFFF
        if self._step == len(self._steps):
            self._seq = (self._seq - 1) & 0xFFFF  # the last reply's number, for next_seq
            self._finish(TransferState.DONE, "FTP_ACK")
            return []
        return self._send_step(now)

    def on_tick(self, now: float) -> list[mavlink.MAVLink_message]:
        if not self._expired(now):
            return []
        self._arm(now, item=False, heard=False)
        self._sent_at = now
        return [
            mavlink.MAVLink_file_transfer_protocol_message(
                0, self.target[0], self.target[1], list(self._request)
            )
        ]
