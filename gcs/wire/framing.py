"""Bytes <-> MAVLink messages for one peer, robust to whatever arrives: the one framer of the GCS's
links and the simulator's vehicles.

pymavlink's own parser gives up a whole expected frame length on a bad frame and can swallow
the good packet after it; :class:`Codec` frames by hand instead: it scans for a start byte,
checks the header, lets pymavlink decode (CRC, signature, fields) and on any failure resyncs
one byte after the false start. Everything dropped is counted in :class:`RxCounters`.

Messages of other dialects (ArduPilot's ardupilotmega messages, ids 150-229 and 11000+, say)
are framed and checked too: their CRC extra and length come from pymavlink's ``all`` dialect,
so a well-framed one is counted as a message (and its sequence number taken, else every one
of them would look like a lost message) and skipped whole, without being decoded.

For datagram links each datagram is fed whole and whatever is left of it afterwards is a
truncated frame (:meth:`Codec.feed` with ``datagram=True``).

Options for a user that frames or counts differently (the simulator, modelling an autopilot's
parser): ``foreign=False`` takes messages of other dialects for unknown ids (an autopilot cannot
check them either); ``strict_length=False`` lets the CRC, not the header, refuse a payload
longer than its message's (as pymavlink's and an autopilot's parsers do: they wait for the
declared length, and decode a longer payload whose CRC is good); ``on_drop(reason, n)`` hears
of every drop by a finer reason than :class:`RxCounters` keeps (:data:`DROP_REASONS`);
:meth:`Codec.skip_partial` gives up a partial frame that waited too long. Signing is attached
by a :class:`Signer` (the GCS's ``SigningSession``, the simulator's shared link state): this
module knows no link.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, fields
from types import ModuleType
from typing import Any, Protocol

from gcs.wire.dialect import outrider as outrider_dialect
from gcs.wire.frame import HEADER_V1, HEADER_V2, IFLAG_SIGNED, SIGNATURE_LEN, STX_V1, STX_V2
from gcs.wire.signing import check_signature as wire_check_signature

__all__ = ["DROP_REASONS", "Codec", "DropHook", "RxCounters", "Signer", "load_dialect"]

log = logging.getLogger(__name__)

MAX_BUFFER = 1 << 16  # a stream that never frames is cut here (counted as garbage)

DROP_REASONS = {  # on_drop's reasons -> the RxCounters field each is counted in
    "garbage": "garbage_bytes",  # n bytes outside any frame (one call per run of them)
    "bad_flags": "bad_frame",  # unknown incompat flags
    "bad_length": "bad_frame",  # a payload longer than its message's (or pymavlink's length)
    "bad_payload": "bad_frame",  # pymavlink could not unpack it
    "bad_other": "bad_frame",  # any other decoding failure
    "bad_crc": "bad_crc",
    "unknown_msgid": "unknown_msgid",
    "bad_signature": "signature_rejected",  # signed, but a wrong key or an old timestamp
    "unsigned_rejected": "signature_rejected",  # unsigned on a signed link, not whitelisted
    "truncated": "truncated",
}
DropHook = Callable[[str, int], None]
"""``on_drop(reason, n)``: ``n`` (bytes for ``"garbage"``, else 1) dropped for ``reason``."""


class Signer(Protocol):
    """What signs a codec's link: configures its pymavlink ``MAVLink`` (``mav.signing``) when
    the codec is made, and lets go of it when the codec closes."""

    def attach(self, mav: Any) -> None: ...

    def detach(self, mav: Any) -> None: ...


def load_dialect() -> ModuleType:
    """The project's MAVLink dialect: common.xml plus Outrider's payload messages
    (:mod:`gcs.wire.dialect`)."""
    return outrider_dialect


@dataclass
class RxCounters:
    """What arrived and what was dropped, in frames (bytes for garbage)."""

    messages: int = 0  # well-framed and accepted (decoded, or of another dialect)
    garbage_bytes: int = 0  # bytes outside any frame
    bad_crc: int = 0
    bad_frame: int = 0  # bad header, length or payload
    truncated: int = 0  # a datagram ended inside a frame
    unknown_msgid: int = 0  # a message id in no dialect pymavlink knows (CRC cannot be checked)
    not_decoded: int = 0  # of ``messages``: well-framed, CRC-checked, of another dialect
    signature_rejected: int = 0  # unsigned or badly signed, not on the whitelist
    invalid_fields: int = 0  # framed and decoded, but NaN/absurd values (counted by the user)
    unsigned_ignored: int = 0  # unsigned on a signed link, whitelisted by signing, not used
    lost: int = 0  # gaps in the senders' sequence numbers

    def add(self, other: RxCounters) -> None:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _signed_codec_class(dialect: ModuleType) -> type:
    base = dialect.MAVLink

    class _MAVLink(base):  # type: ignore[misc, valid-type]
        """pymavlink's MAVLink with the signature checked *before* the stream timestamp is
        advanced: upstream stores the timestamp of any signed packet, so one forged packet
        with a far-future timestamp would make every genuine packet after it "old"."""

        check_signature = wire_check_signature

    return _MAVLink


_CODEC_CLASSES: dict[str, type] = {}
_FOREIGN: dict[str, dict[int, tuple[int, int]]] = {}


def _foreign_messages(dialect: ModuleType) -> dict[int, tuple[int, int]]:
    """{msgid: (crc_extra, payload size)} of every message pymavlink knows (all.xml) that
    ``dialect`` lacks."""
    table = _FOREIGN.get(dialect.__name__)
    if table is None:
        from pymavlink.dialects.v20 import all as all_dialect

        table = {
            msgid: (cls.crc_extra, cls.unpacker.size)
            for msgid, cls in all_dialect.mavlink_map.items()
            if msgid not in dialect.mavlink_map
        }
        _FOREIGN[dialect.__name__] = table
    return table


class Codec:
    """Framing, decoding, encoding and (optionally) signing for one peer of a link."""

    def __init__(
        self,
        *,
        src_system: int,
        src_component: int,
        dialect: ModuleType | None = None,
        signing: Signer | None = None,
        counters: RxCounters | None = None,
        foreign: bool = True,
        strict_length: bool = True,
        on_drop: DropHook | None = None,
    ) -> None:
        self.dialect = dialect or load_dialect()
        cls = _CODEC_CLASSES.get(self.dialect.__name__)
        if cls is None:
            cls = _CODEC_CLASSES[self.dialect.__name__] = _signed_codec_class(self.dialect)
        self.mav: Any = cls(None, srcSystem=src_system, srcComponent=src_component)
        self.signing = signing
        if signing is not None:
            signing.attach(self.mav)
        self.counters = counters if counters is not None else RxCounters()
        self._buf = bytearray()
        self._last_seq: dict[tuple[int, int], int] = {}
        self._max_payload: dict[int, int] = {
            msgid: cls.unpacker.size for msgid, cls in self.dialect.mavlink_map.items()
        }
        self._foreign = _foreign_messages(self.dialect) if foreign else {}
        self.strict_length = strict_length
        self.on_drop = on_drop
        self._crc = self.dialect.x25crc

    def close(self) -> None:
        if self.signing is not None:
            self.signing.detach(self.mav)

    # -- sending ---------------------------------------------------------------------------
    def encode(self, msg: Any) -> bytes:
        """The wire bytes of ``msg`` (MAVLink 2, signed when the link signs)."""
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    # -- receiving -------------------------------------------------------------------------
    @property
    def pending(self) -> int:
        """Bytes of a partial frame held back until the rest of it arrives (streams)."""
        return len(self._buf)

    def _drop(self, reason: str, n: int = 1) -> None:
        hook = self.on_drop
        if hook is not None:
            hook(reason, n)

    def feed(self, data: bytes, *, datagram: bool = False) -> list[Any]:
        """Messages framed from ``data`` (and what was buffered before)."""
        buf = self._buf
        buf += data
        out: list[Any] = []
        c = self.counters
        mav = self.mav
        dialect_error = self.dialect.MAVError
        pos = 0
        n = len(buf)
        truncated = False
        while pos < n:
            b = buf[pos]
            if b != STX_V2 and b != STX_V1:
                nxt = _next_stx(buf, pos)
                c.garbage_bytes += nxt - pos
                self._drop("garbage", nxt - pos)
                pos = nxt
                continue
            if b == STX_V2:
                if n - pos < 3:
                    break
                incompat = buf[pos + 2]
                if incompat & ~IFLAG_SIGNED:
                    c.bad_frame += 1
                    self._drop("bad_flags")
                    pos += 1
                    continue
                if n - pos < HEADER_V2:
                    break
                length = buf[pos + 1]
                msgid = buf[pos + 7] | (buf[pos + 8] << 8) | (buf[pos + 9] << 16)
                signed = SIGNATURE_LEN if incompat & IFLAG_SIGNED else 0
                total = HEADER_V2 + length + 2 + signed
            else:
                if n - pos < HEADER_V1:
                    break
                length = buf[pos + 1]
                msgid = buf[pos + 5]
                signed = 0
                total = HEADER_V1 + length + 2
            # a header naming no message of the dialect, or a payload longer than that
            # message, is a false start (or a message we could not check anyway): resync now
            # instead of waiting for a frame length that may never be right
            size = self._max_payload.get(msgid)
            foreign = None
            if size is None:
                foreign = self._foreign.get(msgid)
                if foreign is None:
                    c.unknown_msgid += 1
                    self._drop("unknown_msgid")
                    pos += 1
                    continue
                size = foreign[1]
            if length > size and self.strict_length:
                c.bad_frame += 1
                self._drop("bad_length")
                pos += 1
                continue
            if n - pos < total:
                if not datagram:
                    break  # wait for the rest of the frame
                truncated = True  # a datagram ends inside it: a false start or a cut frame
                pos += 1
                continue
            frame = buf[pos : pos + total]
            if foreign is not None:
                pos += self._foreign_frame(frame, msgid, foreign[0], b == STX_V2, signed)
                continue
            try:
                msg = mav.decode(frame)
            except dialect_error as exc:
                reason = str(getattr(exc, "message", exc))
                if "signature" in reason:
                    c.signature_rejected += 1
                    self._drop("bad_signature" if signed else "unsigned_rejected")
                    pos += total  # the CRC was good: the frame boundary is right
                elif "CRC" in reason:
                    c.bad_crc += 1
                    self._drop("bad_crc")
                    pos += 1
                else:
                    c.bad_frame += 1
                    self._drop(
                        "bad_length"
                        if "length" in reason
                        else "bad_payload"
                        if reason.startswith("Unable to")
                        else "bad_other"
                    )
                    pos += 1
                continue
            except Exception as exc:  # pymavlink raising something else on hostile bytes
                log.debug("undecodable frame: %r", exc)
                c.bad_frame += 1
                self._drop("bad_other")
                pos += 1
                continue
            pos += total
            hdr = msg.get_header()
            self._count(hdr.srcSystem, hdr.srcComponent, hdr.seq)
            out.append(msg)
        if datagram:
            if truncated or pos < n:
                c.truncated += 1
                self._drop("truncated")
            buf.clear()
        else:
            del buf[:pos]
            if len(buf) > MAX_BUFFER:
                c.garbage_bytes += len(buf)
                self._drop("garbage", len(buf))
                buf.clear()
        return out

    def skip_partial(self) -> list[Any]:
        """Give up the partial frame held back (a false start whose declared length never
        came): resync one byte after its start marker and frame what follows it."""
        if not self._buf:
            return []
        del self._buf[0]
        return self.feed(b"")

    def _count(self, src_system: int, src_component: int, seq: int) -> None:
        """One well-framed message: count it and any gap in its sender's sequence."""
        c = self.counters
        key = (src_system, src_component)
        last = self._last_seq.get(key)
        if last is not None:
            gap = (seq - last - 1) % 256
            if gap < 128:  # larger "gaps" are reordering or a restarted sender
                c.lost += gap
        self._last_seq[key] = seq
        c.messages += 1

    def _foreign_frame(
        self, frame: bytearray, msgid: int, crc_extra: int, v2: bool, signed: int
    ) -> int:
        """A frame of a message of another dialect: checked and counted, not decoded.
        Returns how far to move on (the whole frame when it is good, else one byte)."""
        c = self.counters
        end = len(frame) - signed
        body = bytearray(frame[1 : end - 2])
        body.append(crc_extra)
        if self._crc(body).crc != (frame[end - 2] | (frame[end - 1] << 8)):
            c.bad_crc += 1
            self._drop("bad_crc")
            return 1
        if v2:
            seq, src_system, src_component = frame[4], frame[5], frame[6]
        else:
            seq, src_system, src_component = frame[2], frame[3], frame[4]
        sig = self.mav.signing
        if sig.secret_key is not None:  # a signed link
            ok = (
                self.mav.check_signature(frame, src_system, src_component)
                if signed
                else sig.allow_unsigned_callback is not None
                and sig.allow_unsigned_callback(self.mav, msgid)
            )
            if not ok:
                c.signature_rejected += 1
                self._drop("bad_signature" if signed else "unsigned_rejected")
                return len(frame)  # the CRC was good: the frame boundary is right
        self._count(src_system, src_component, seq)
        c.not_decoded += 1
        return len(frame)


def _next_stx(buf: bytearray, pos: int) -> int:
    a = buf.find(STX_V2, pos)
    b = buf.find(STX_V1, pos)
    if a < 0:
        return b if b >= 0 else len(buf)
    if b < 0:
        return a
    return min(a, b)
