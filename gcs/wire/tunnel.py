"""Outrider's payload messages inside common MAVLink's TUNNEL, so that they cross a stock
autopilot or router.

ArduPilot forwards between its ports only messages of its own dialect (a message id it does
not know fails its CRC check and is dropped), and MAVProxy drops them as bad data. On a real
vehicle the detector runs on a companion computer wired to a flight controller's telemetry
port, and the flight controller's radio is the only link to the ground; so the payload's
OUTRIDER_* messages travel wrapped in TUNNEL (id 385, common.xml), which every MAVLink router
knows and forwards. Where nothing stands between the payload and the GCS (the bundled
simulator's own vehicles) the messages go as they are.

One TUNNEL message, addressed to everyone (target_system = target_component = 0, so every
router forwards it), ``payload_type`` = :data:`PAYLOAD_TYPE` (53074: above 32767, the range
MAVLink leaves to local use), ``payload_length`` = 8 + n, ``payload``:

====== ======= ==========================================================================
offset  type    meaning
====== ======= ==========================================================================
0       uint8   format version (1)
1       uint24  the wrapped message's id (59100..59102), little-endian
4       uint16  the wrapped message's sequence number, counted per sender (system and
                component of the TUNNEL): a gap is a lost message, a repeat a duplicate
6       uint8   fragment index (0-based)
7       uint8   fragment count (1..255)
8       n bytes this fragment of the wrapped message's MAVLink 2 payload (trailing zeros
                truncated as MAVLink 2 does), at most 120 bytes a fragment
====== ======= ==========================================================================

The sender is the TUNNEL's own source system and component (the vehicle's system id and the
payload's component, 191), which routers keep. The receiver puts the fragments together and
decodes the wrapped message as if it had arrived on its own (:class:`Unwrapper`).
Bandwidth: a footprint's rates (41 x 41 cells at the default 200 m radius and 10 m cells)
are ~3.4 kB in ~30 TUNNEL messages a second per UAV, within a SITL port but not a 57.6 kbit/s
radio; send_rates = false in the sensor parameters keeps to footprints and detections.
"""

from __future__ import annotations

import struct
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

from gcs.wire.dialect import outrider as mavlink
from gcs.wire.frame import STX_V2

__all__ = ["MAX_FRAGMENT", "PAYLOAD_TYPE", "TunnelCounters", "Unwrapper", "Wrapper"]

PAYLOAD_TYPE = 53074
VERSION = 1
HEADER = struct.Struct("<B3sHBB")
MAX_FRAGMENT = 128 - HEADER.size  # TUNNEL.payload is 128 bytes
WRAPPED_IDS = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_OUTRIDER_THREAT_DETECTION,
        mavlink.MAVLINK_MSG_ID_OUTRIDER_FOOTPRINT,
        mavlink.MAVLINK_MSG_ID_OUTRIDER_FOOTPRINT_RATES,
    }
)
_PENDING_MAX = 64  # incomplete messages kept per sender


def _payload_of(msg: Any, mav: Any) -> bytes:
    """The MAVLink 2 payload bytes of ``msg`` (packed by ``mav``: trailing zeros cut)."""
    frame = msg.pack(mav)
    return bytes(frame[10 : 10 + frame[1]])


class Wrapper:
    """Wraps one sender's payload messages in TUNNEL messages (numbering them)."""

    def __init__(self, src_system: int, src_component: int) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self._seq = 0

    def wrap(self, msg: Any) -> list[Any]:
        """The TUNNEL messages that carry ``msg`` (one of the OUTRIDER_* messages)."""
        msgid = msg.get_msgId()
        if msgid not in WRAPPED_IDS:
            raise ValueError(f"{msg.get_type()} is not a payload message")
        data = _payload_of(msg, self._mav)
        parts = [data[i : i + MAX_FRAGMENT] for i in range(0, max(len(data), 1), MAX_FRAGMENT)]
        seq, self._seq = self._seq, (self._seq + 1) & 0xFFFF
        out = []
        for k, part in enumerate(parts):
            head = HEADER.pack(VERSION, msgid.to_bytes(3, "little"), seq, k, len(parts))
            body = head + part
            out.append(
                mavlink.MAVLink_tunnel_message(
                    0, 0, PAYLOAD_TYPE, len(body), list(body.ljust(128, b"\0"))
                )
            )
        return out


@dataclass
class TunnelCounters:
    tunnels: int = 0  # TUNNEL messages of our payload type taken in
    messages: int = 0  # wrapped messages put together and decoded
    lost: int = 0  # gaps in a sender's sequence
    duplicates: int = 0  # a message number seen again (dropped)
    incomplete: int = 0  # messages given up on with fragments missing
    malformed: int = 0  # a bad header, a fragment that does not fit, an undecodable message

    def as_dict(self) -> dict[str, int]:
        return dict(vars(self))


@dataclass
class _Sender:
    last_seq: int | None = None
    done: OrderedDict[int, None] = field(default_factory=OrderedDict)
    pending: OrderedDict[int, dict[int, bytes]] = field(default_factory=OrderedDict)


class Unwrapper:
    """Puts wrapped payload messages back together, per sender, and decodes them with the
    project's dialect (they keep the TUNNEL's source system and component)."""

    def __init__(self) -> None:
        self._mav = mavlink.MAVLink(None)
        self._senders: dict[tuple[int, int], _Sender] = {}
        self.counters = TunnelCounters()

    @staticmethod
    def is_tunnel(msg: Any) -> bool:
        return bool(
            msg.get_msgId() == mavlink.MAVLINK_MSG_ID_TUNNEL
            and getattr(msg, "payload_type", None) == PAYLOAD_TYPE
        )

    def feed(self, msg: Any) -> list[Any]:
        """The messages completed by this TUNNEL (none, or the one it finished)."""
        c = self.counters
        c.tunnels += 1
        n = int(msg.payload_length)
        body = bytes(msg.payload[:n])
        if n < HEADER.size or n > 128:
            c.malformed += 1
            return []
        version, mid, seq, index, count = HEADER.unpack_from(body)
        msgid = int.from_bytes(mid, "little")
        if version != VERSION or msgid not in WRAPPED_IDS or not index < count:
            c.malformed += 1
            return []
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        s = self._senders.setdefault(key, _Sender())
        if seq in s.done:
            c.duplicates += 1
            return []
        parts = s.pending.setdefault(seq, {})
        if not parts:
            self._sequence(s, seq)
        parts[index] = body[HEADER.size :]
        if len(parts) < count:
            while len(s.pending) > _PENDING_MAX:
                s.pending.popitem(last=False)
                c.incomplete += 1
            return []
        del s.pending[seq]
        s.done[seq] = None
        while len(s.done) > 4 * _PENDING_MAX:
            s.done.popitem(last=False)
        data = b"".join(parts[k] for k in range(count))  # count distinct indices < count
        inner = self._decode(key, msgid, seq, data)
        if inner is None:
            c.malformed += 1
            return []
        c.messages += 1
        return [inner]

    def _sequence(self, s: _Sender, seq: int) -> None:
        if s.last_seq is not None:
            gap = (seq - s.last_seq - 1) & 0xFFFF
            if gap < 0x8000:  # larger: reordering or a restarted sender
                self.counters.lost += gap
        s.last_seq = seq

    def _decode(self, key: tuple[int, int], msgid: int, seq: int, data: bytes) -> Any | None:
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None or len(data) > cls.unpacker.size:
            return None
        header = bytes([STX_V2, len(data), 0, 0, seq & 0xFF, key[0], key[1]]) + msgid.to_bytes(
            3, "little"
        )
        crc = mavlink.x25crc(bytearray(header[1:] + data + bytes([cls.crc_extra])))
        frame = bytearray(header + data + struct.pack("<H", crc.crc))
        try:
            return self._mav.decode(frame)
        except Exception:  # hostile bytes that pymavlink cannot decode
            return None

    def flush_incomplete(self) -> None:
        """Count what is still waiting for fragments as incomplete and forget it."""
        for s in self._senders.values():
            self.counters.incomplete += len(s.pending)
            s.pending.clear()
