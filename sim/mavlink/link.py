"""The simulator's MAVLink edge below the vehicle logic: transports, fault injection, signing.

A simulated vehicle talks through one :class:`MavlinkChannel`:

``transport bytes -> per-peer parser (signing checked) -> fault layer -> messages``
``messages -> per-component packer (signed) -> fault layer -> transport``

Transports (all non-blocking, driven by the simulator's loop):

* :class:`TcpServerTransport` -- the vehicle listens (ArduPilot SITL's ``tcp:127.0.0.1:5760``);
  any number of clients; what one client sends is also forwarded to the others (a hub, as an
  autopilot routes between its links), so a companion and a GCS see each other. As on a real
  autopilot only messages of its own dialect cross (``routable``): ArduPilot's parser takes a
  frame of an id it does not know for a bad CRC and PX4's does the same, so Outrider's private
  payload messages do not reach a GCS through them (``rx_not_routed``) and TUNNEL does; and
  only to clients it has heard a message from (ArduPilot forwards to a link once a MAVLink
  message came in on it: a GCS that sends nothing gets the vehicle's own streams only);
* :class:`TcpClientTransport` -- connects out (the payload-only mode attaching to a vehicle);
* :class:`UdpTransport` -- ``udpout`` (send to a fixed GCS address, answer whoever replies) or
  ``udpin`` (listen, answer every peer heard);
* :class:`MemoryTransport` -- no sockets, for deterministic lockstep tests.

:class:`FaultInjector` is the fault layer, per frame: loss (each direction), delay and jitter,
duplication, and a link cut (everything dropped both ways while the socket stays up). It draws
from its own ``numpy.random.Generator``, so a seeded run is repeatable.

Bad input never raises out of :meth:`MavlinkChannel.receive`; each kind is dropped and counted
in the channel's ``counters`` (a :class:`collections.Counter` shared with the vehicle):

``rx_frames`` good frames in, ``rx_bad_prefix`` garbage bytes, ``rx_bad_crc``, ``rx_bad_length``,
``rx_bad_flags`` (unknown incompat flags), ``rx_bad_payload``, ``rx_bad_other``,
``rx_unknown_msgid``, ``rx_bad_signature`` (signed with another key or replayed),
``rx_unsigned_rejected``, ``rx_unsigned_accepted`` (HEARTBEAT/RADIO_STATUS on a signed link),
``rx_not_routed`` (good frames of ids outside the autopilot's dialect, not forwarded),
``rx_seq_gaps`` (frames missing by sequence number), ``rx_fault_dropped``, ``tx_frames``,
``tx_fault_dropped``, ``tx_fault_duplicated``, ``tx_backlog_dropped``, ``tcp_clients_accepted``.

Signing (MAVLink 2), with the basics the GCS uses too (:mod:`gcs.wire.signing`):
:func:`load_key_file` (one line of 64 hex digits, ``#`` comments) or :func:`key_from_passphrase`
(SHA-256, like MAVProxy); timestamps in 10 us units since 2015-01-01, following the
simulator's clock; :class:`TimestampFile` persists the last one.
"""

from __future__ import annotations

import collections
import errno
import logging
import math
import socket
import threading
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gcs.wire.dialect import outrider as mavlink
from gcs.wire.endpoint import EndpointError, Scheme
from gcs.wire.endpoint import parse_endpoint as wire_endpoint
from gcs.wire.frame import IFLAG_SIGNED, STX_V2
from gcs.wire.signing import (
    ACCEPT_UNSIGNED,
    MAVLINK_EPOCH_UNIX_S,
    TimestampFile,
    check_signature,
    key_from_passphrase,
    load_key_file,
    signing_timestamp,
)
from planners.errors import ValidationError

__all__ = [
    "ACCEPT_UNSIGNED",
    "MAVLINK_EPOCH_UNIX_S",
    "FaultInjector",
    "LinkFaults",
    "MavlinkChannel",
    "MemoryTransport",
    "SigningConfig",
    "TcpClientTransport",
    "TcpServerTransport",
    "TimestampFile",
    "Transport",
    "UdpTransport",
    "key_from_passphrase",
    "load_key_file",
    "open_transport",
    "parse_endpoint",
    "signing_timestamp",
]

log = logging.getLogger(__name__)

UDP_DATAGRAM_BYTES = 1200  # frames are packed into datagrams up to this size
TCP_BACKLOG_BYTES = 1 << 20  # per client: beyond this, new output is dropped (counted)
_RECV_BYTES = 65536
STALE_PARTIAL_S = 0.5  # a partial frame older than this (simulated time, no new bytes) is dropped


class LinkError(ValidationError):
    """An endpoint that cannot be opened or parsed."""


# ---- endpoints -----------------------------------------------------------------------------


@dataclass(frozen=True)
class EndpointSpec:
    kind: str  # tcp-listen, tcp-connect, udpout, udpin
    host: str
    port: int

    def url(self, port: int | None = None) -> str:
        scheme = {"tcp-listen": "tcp", "tcp-connect": "tcp"}.get(self.kind, self.kind)
        return f"{scheme}:{self.host}:{self.port if port is None else port}"


def parse_endpoint(text: str, *, role: str = "vehicle") -> EndpointSpec:
    """Read an endpoint in the GCS's grammar (:func:`gcs.wire.endpoint.parse_endpoint`:
    ``SCHEME:HOST:PORT`` or ``SCHEME://HOST:PORT``, aliases included) as the simulator serves it.

    ``role="vehicle"`` reads it from the vehicle's side, like ArduPilot SITL: ``tcp:`` (or
    ``tcpin:``) listens, ``udpout:`` sends to a GCS, ``udpin:`` listens on UDP.
    ``role="client"`` reads it as pymavlink's mavutil does: ``tcp:`` connects, ``tcpin:``
    listens, ``udpout:``/``udpin:`` as above. A serial port is not simulated.
    """
    try:
        ep = wire_endpoint(text, any_port_zero=True)
    except EndpointError as exc:
        raise LinkError(f"endpoint {text!r}: {exc.problem}") from None
    if ep.scheme is Scheme.SERIAL:
        raise LinkError(
            f"endpoint {text!r}: the simulator serves tcp, tcpin, udpin or udpout, not a "
            "serial port"
        )
    kind = {
        Scheme.TCP: "tcp-listen" if role == "vehicle" else "tcp-connect",
        Scheme.TCPIN: "tcp-listen",
        Scheme.UDPIN: "udpin",
        Scheme.UDPOUT: "udpout",
    }[ep.scheme]
    if kind in ("udpout", "tcp-connect") and ep.port == 0:
        raise LinkError(f"endpoint {text!r}: a destination needs a port")
    return EndpointSpec(kind, ep.host, ep.port)


# ---- transports ----------------------------------------------------------------------------
class Transport:
    """Bytes in and out of one endpoint. ``poll`` never blocks; ``generation`` changes when
    the set of sockets to watch (``sockets()``) changes."""

    url: str = ""
    generation: int = 0
    multi_peer: bool = False

    def sockets(self) -> list[socket.socket]:
        return []

    def poll(self) -> list[tuple[int, bytes]]:
        """Everything received since the last call, as ``(peer id, bytes)``."""
        raise NotImplementedError

    def send_frames(
        self,
        frames: list[bytes],
        *,
        exclude_peer: int | None = None,
        only: set[int] | None = None,
    ) -> None:
        """Send to every peer but ``exclude_peer`` (``only``: to those of them only)."""
        raise NotImplementedError

    def flush(self) -> None:
        """Retry output a full socket buffer held back."""

    def dropped_peers(self) -> list[int]:
        """Peers gone since the last call (their parsers can be dropped)."""
        return []

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class MemoryTransport(Transport):
    """A transport without sockets: tests :meth:`feed` bytes in and :meth:`take` bytes out."""

    def __init__(self, url: str = "memory:") -> None:
        self.url = url
        self._in: collections.deque[tuple[int, bytes]] = collections.deque()
        self._out: list[bytes] = []
        self.closed = False

    def feed(self, data: bytes, peer: int = 0) -> None:
        self._in.append((peer, bytes(data)))

    def take(self) -> bytes:
        out = b"".join(self._out)
        self._out.clear()
        return out

    def poll(self) -> list[tuple[int, bytes]]:
        items = list(self._in)
        self._in.clear()
        return items

    def send_frames(
        self,
        frames: list[bytes],
        *,
        exclude_peer: int | None = None,
        only: set[int] | None = None,
    ) -> None:
        if not self.closed:
            self._out.extend(frames)

    def close(self) -> None:
        self.closed = True


class _TcpPeer:
    __slots__ = ("outbuf", "sock")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.outbuf = bytearray()


class _TcpBase(Transport):
    def __init__(self, counters: collections.Counter[str] | None) -> None:
        self.counters = counters if counters is not None else collections.Counter()
        self._peers: dict[int, _TcpPeer] = {}
        self._gone: list[int] = []
        self._next_id = 1

    def _add_peer(self, sock: socket.socket) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._peers[self._next_id] = _TcpPeer(sock)
        self._next_id += 1
        self.generation += 1

    def _drop_peer(self, pid: int) -> None:
        peer = self._peers.pop(pid, None)
        if peer is not None:
            peer.sock.close()
            self._gone.append(pid)
            self.generation += 1

    def dropped_peers(self) -> list[int]:
        gone, self._gone = self._gone, []
        return gone

    def _recv_peers(self) -> list[tuple[int, bytes]]:
        out = []
        for pid, peer in list(self._peers.items()):
            while True:
                try:
                    data = peer.sock.recv(_RECV_BYTES)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop_peer(pid)
                    break
                if not data:
                    self._drop_peer(pid)
                    break
                out.append((pid, data))
                if len(data) < _RECV_BYTES:
                    break
        return out

    def send_frames(
        self,
        frames: list[bytes],
        *,
        exclude_peer: int | None = None,
        only: set[int] | None = None,
    ) -> None:
        if not frames or not self._peers:
            return
        data = b"".join(frames)
        for pid, peer in list(self._peers.items()):
            if pid == exclude_peer or (only is not None and pid not in only):
                continue
            if len(peer.outbuf) + len(data) > TCP_BACKLOG_BYTES:
                self.counters["tx_backlog_dropped"] += len(frames)
                continue
            peer.outbuf += data
            self._flush_peer(pid, peer)

    def _flush_peer(self, pid: int, peer: _TcpPeer) -> None:
        while peer.outbuf:
            try:
                n = peer.sock.send(peer.outbuf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._drop_peer(pid)
                return
            del peer.outbuf[:n]

    def flush(self) -> None:
        for pid, peer in list(self._peers.items()):
            if peer.outbuf:
                self._flush_peer(pid, peer)

    def _close_peers(self) -> None:
        for pid in list(self._peers):
            self._drop_peer(pid)


class TcpServerTransport(_TcpBase):
    """Listen on ``host:port`` (0: an ephemeral port; ``url`` tells the bound one)."""

    multi_peer = True

    def __init__(
        self, host: str, port: int, *, counters: collections.Counter[str] | None = None
    ) -> None:
        super().__init__(counters)
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind((host, port))
            self._listener.listen(8)
            self._listener.setblocking(False)
        except OSError as exc:
            self._listener.close()
            raise LinkError(f"tcp:{host}:{port}: cannot listen ({exc.strerror or exc})") from None
        self.host, self.port = self._listener.getsockname()[:2]
        self.url = f"tcp:{self.host}:{self.port}"

    @property
    def clients(self) -> int:
        return len(self._peers)

    def sockets(self) -> list[socket.socket]:
        return [self._listener] + [p.sock for p in self._peers.values()]

    def poll(self) -> list[tuple[int, bytes]]:
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self.counters["tcp_clients_accepted"] += 1
            self._add_peer(sock)
        return self._recv_peers()

    def close(self) -> None:
        self._close_peers()
        self._listener.close()


class TcpClientTransport(_TcpBase):
    """Connect to ``host:port`` (retried every ``retry_s`` of ``now`` while it is refused)."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        counters: collections.Counter[str] | None = None,
        retry_s: float = 1.0,
    ) -> None:
        super().__init__(counters)
        self.host, self.port = host, port
        self.url = f"tcp:{host}:{port}"
        self._pending: socket.socket | None = None
        self._connect()

    def _connect(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        err = sock.connect_ex((self.host, self.port))
        if err not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            sock.close()
            return
        self._pending = sock
        self.generation += 1

    @property
    def connected(self) -> bool:
        return bool(self._peers)

    def sockets(self) -> list[socket.socket]:
        socks = [p.sock for p in self._peers.values()]
        return socks

    def poll(self) -> list[tuple[int, bytes]]:
        if self._pending is not None:
            err = self._pending.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err == 0:
                try:
                    self._pending.getpeername()
                except OSError:  # not connected yet
                    return []
                self._add_peer(self._pending)
                self._pending = None
            elif err not in (errno.EINPROGRESS, errno.EALREADY):
                self._pending.close()
                self._pending = None
        if not self._peers and self._pending is None:
            self._connect()
        return self._recv_peers()

    def close(self) -> None:
        self._close_peers()
        if self._pending is not None:
            self._pending.close()
            self._pending = None


class UdpTransport(Transport):
    """``mode="out"``: send to ``host:port`` from an ephemeral socket (and to whoever answers);
    ``mode="in"``: bind ``host:port`` and answer every peer heard (at most ``max_peers``)."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        mode: str,
        counters: collections.Counter[str] | None = None,
        max_peers: int = 8,
    ) -> None:
        self.counters = counters if counters is not None else collections.Counter()
        self.mode = mode
        self.multi_peer = mode == "in"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peers: list[tuple[str, int]] = []
        self._max_peers = max_peers
        try:
            if mode == "in":
                self._sock.bind((host, port))
                bound = self._sock.getsockname()
                self.url = f"udpin:{bound[0]}:{bound[1]}"
            elif mode == "out":
                self._sock.bind(("0.0.0.0", 0))
                self._peers.append((socket.gethostbyname(host), port))
                self.url = f"udpout:{host}:{port}"
            else:
                raise LinkError(f"udp mode must be 'in' or 'out', got {mode!r}")
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"udp {mode} {host}:{port}: {exc.strerror or exc}") from None
        except LinkError:
            self._sock.close()
            raise
        self._sock.setblocking(False)

    def sockets(self) -> list[socket.socket]:
        return [self._sock]

    def poll(self) -> list[tuple[int, bytes]]:
        out = []
        while True:
            try:
                data, addr = self._sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable reported on some systems
                break
            addr = (addr[0], addr[1])
            if addr not in self._peers:
                if len(self._peers) >= self._max_peers:
                    self._peers.pop(0 if self.mode == "in" else 1)
                self._peers.append(addr)
            out.append((self._peers.index(addr), data))
        return out

    def send_frames(
        self,
        frames: list[bytes],
        *,
        exclude_peer: int | None = None,
        only: set[int] | None = None,
    ) -> None:
        if not frames or not self._peers:
            return
        datagrams: list[bytes] = []
        chunk: list[bytes] = []
        size = 0
        for f in frames:
            if chunk and size + len(f) > UDP_DATAGRAM_BYTES:
                datagrams.append(b"".join(chunk))
                chunk, size = [], 0
            chunk.append(f)
            size += len(f)
        if chunk:
            datagrams.append(b"".join(chunk))
        for i, addr in enumerate(self._peers):
            if i == exclude_peer or (only is not None and i not in only):
                continue
            for d in datagrams:
                try:
                    self._sock.sendto(d, addr)
                except (BlockingIOError, InterruptedError):
                    self.counters["tx_backlog_dropped"] += 1
                except OSError:
                    break

    def close(self) -> None:
        self._sock.close()


def open_transport(
    text: str, *, role: str = "vehicle", counters: collections.Counter[str] | None = None
) -> Transport:
    """Open the transport of an endpoint string (see :func:`parse_endpoint`)."""
    spec = parse_endpoint(text, role=role)
    if spec.kind == "tcp-listen":
        return TcpServerTransport(spec.host, spec.port, counters=counters)
    if spec.kind == "tcp-connect":
        return TcpClientTransport(spec.host, spec.port, counters=counters)
    if spec.kind == "udpout":
        return UdpTransport(spec.host, spec.port, mode="out", counters=counters)
    return UdpTransport(spec.host, spec.port, mode="in", counters=counters)


# ---- fault injection -----------------------------------------------------------------------
@dataclass(frozen=True)
class LinkFaults:
    """Fault settings of one link. Probabilities per frame; times in simulated seconds.

    rx_loss / tx_loss : probability that a frame from / to the GCS is lost.
    delay_s, jitter_s : one-way delay of every frame, plus a uniform 0..jitter_s (may reorder).
    duplicate : probability that a frame is delivered twice (each direction).
    cut : when true, every frame is dropped both ways (the socket stays connected).
    """

    rx_loss: float = 0.0
    tx_loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    cut: bool = False

    def __post_init__(self) -> None:
        for name in ("rx_loss", "tx_loss", "duplicate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValidationError(f"fault {name} must be a probability in [0, 1], got {v!r}")
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValidationError(f"fault {name} must be a finite time >= 0, got {v!r}")

    @property
    def active(self) -> bool:
        return bool(
            self.cut
            or self.rx_loss
            or self.tx_loss
            or self.delay_s
            or self.jitter_s
            or self.duplicate
        )


class FaultInjector:
    """The fault layer of a link (see :class:`LinkFaults`); safe to reconfigure from any
    thread with :meth:`set` while the simulator runs."""

    def __init__(self, rng: np.random.Generator, counters: collections.Counter[str]) -> None:
        self._rng = rng
        self._lock = threading.Lock()
        self.settings = LinkFaults()
        self.counters = counters
        self._cut_until: float | None = None
        # (due, order, direction, peer, frame)
        self._delayed: list[tuple[float, int, str, int, bytes]] = []
        self._order = 0

    def set(
        self,
        *,
        loss: float | None = None,
        cut_for_s: float | None = None,
        **fields: Any,
    ) -> LinkFaults:
        """Change some settings: ``loss`` sets both directions; ``cut_for_s`` cuts the link for
        that long (from the next frame's time); other keywords are :class:`LinkFaults` fields."""
        if loss is not None:
            fields.setdefault("rx_loss", loss)
            fields.setdefault("tx_loss", loss)
        with self._lock:
            self.settings = replace(self.settings, **fields)
            if cut_for_s is not None:
                if not (math.isfinite(cut_for_s) and cut_for_s >= 0):
                    raise ValidationError(f"cut_for_s must be a finite time >= 0, got {cut_for_s}")
                self._cut_until = -cut_for_s  # negative: armed, starts at the next frame's time
            return self.settings

    def _is_cut(self, now: float) -> bool:
        if self.settings.cut:
            return True
        if self._cut_until is None:
            return False
        if self._cut_until <= 0:
            self._cut_until = now - self._cut_until
        if now < self._cut_until:
            return True
        self._cut_until = None
        return False

    def filter(self, direction: str, peer: int, frame: bytes, now: float) -> list[bytes]:
        """Frames of ``frame`` to deliver now (0, 1 or 2 copies); delayed ones come from
        :meth:`due`. ``direction`` is ``"rx"`` or ``"tx"``."""
        s = self.settings
        if not s.active and self._cut_until is None:
            return [frame]
        with self._lock:
            if self._is_cut(now):
                self.counters[f"{direction}_fault_dropped"] += 1
                return []
            loss = s.rx_loss if direction == "rx" else s.tx_loss
            if loss and self._rng.random() < loss:
                self.counters[f"{direction}_fault_dropped"] += 1
                return []
            copies = 1
            if s.duplicate and self._rng.random() < s.duplicate:
                copies = 2
                self.counters[f"{direction}_fault_duplicated"] += 1
            if not (s.delay_s or s.jitter_s):
                return [frame] * copies
            for _ in range(copies):
                due = now + s.delay_s + (self._rng.random() * s.jitter_s if s.jitter_s else 0.0)
                self._order += 1
                self._delayed.append((due, self._order, direction, peer, frame))
            return []

    def due(self, now: float) -> list[tuple[str, int, bytes]]:
        """Delayed frames whose time has come, in delivery order."""
        if not self._delayed:
            return []
        with self._lock:
            ready = sorted(d for d in self._delayed if d[0] <= now)
            if ready:
                self._delayed = [d for d in self._delayed if d[0] > now]
            if ready and self._is_cut(now):  # a cut loses what was in flight too
                for d in ready:
                    self.counters[f"{d[2]}_fault_dropped"] += 1
                return []
        return [(d[2], d[3], d[4]) for d in ready]

    def clear(self) -> None:
        with self._lock:
            self._delayed.clear()


# ---- signing -------------------------------------------------------------------------------


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing of one link.

    key : the 32-byte secret key (all zeros: signing off, as ArduPilot reads it).
    link_id : the link id written into outgoing signatures.
    accept_unsigned : message ids accepted unsigned (HEARTBEAT and RADIO_STATUS by default).
    initial_timestamp : the first timestamp to sign with (the clock moves it forward).
    """

    key: bytes
    link_id: int = 0
    accept_unsigned: frozenset[int] = ACCEPT_UNSIGNED
    initial_timestamp: int = 0

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ValidationError(f"a signing key is 32 bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise ValidationError(f"signing link_id must be 0..255, got {self.link_id}")

    @property
    def enabled(self) -> bool:
        return any(self.key)


class _MAVLink(mavlink.MAVLink):
    """pymavlink's MAVLink with the signature checked before the stream's timestamp is
    recorded (:func:`gcs.wire.signing.check_signature`)."""

    check_signature = check_signature


# ---- the channel ---------------------------------------------------------------------------
_RESYNC_REASONS = ("invalid MAVLink CRC", "invalid MAVLink message length", "invalid incompat")


def _parse_resync(parser: mavlink.MAVLink, data: bytes) -> list[Any]:
    """Parse ``data`` like ``parse_buffer``, but when a frame turns out bad (CRC, length, flags)
    or of an unknown id, scan again from the byte after its start marker: pymavlink drops the
    whole declared length, so a corrupt or truncated header would swallow the good frames
    after it."""
    out: list[Any] = []
    m = parser.parse_char(data)
    for _ in range(len(data) + 1024):
        if m is None:
            break
        out.append(m)
        bad = isinstance(m, mavlink.MAVLink_bad_data) and str(m.reason).startswith(_RESYNC_REASONS)
        if bad or isinstance(m, mavlink.MAVLink_unknown):
            frame = bytes(getattr(m, "data", b"") if bad else m.get_msgbuf())
            rest = bytes(parser.buf[parser.buf_index :])
            parser.buf = bytearray(frame[1:] + rest)
            parser.buf_index = 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        m = parser.parse_char(b"")
    return out


_BAD_REASONS = (
    ("Bad prefix", "rx_bad_prefix"),
    ("invalid MAVLink CRC", "rx_bad_crc"),
    ("invalid MAVLink message length", "rx_bad_length"),
    ("invalid incompat_flags", "rx_bad_flags"),
    ("Unable to", "rx_bad_payload"),
)


@dataclass
class _Writer:
    """The ``file`` a packer writes into: frames collect here until the channel sends them."""

    frames: list[bytes] = field(default_factory=list)

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


class MavlinkChannel:
    """One simulated system's MAVLink link over a :class:`Transport`.

    ``receive(now)`` returns the good messages that arrived (and are due, under a delay
    fault); ``send(msg, compid)`` packs (and signs) a message from component ``compid`` and
    queues it; ``flush(now)`` hands the queued frames through the fault layer to the
    transport. The channel never raises on bad input.
    """

    def __init__(
        self,
        transport: Transport,
        *,
        sysid: int,
        counters: collections.Counter[str],
        faults: FaultInjector,
        signing: SigningConfig | None = None,
        route: bool = True,
        routable: frozenset[int] | None = None,
    ) -> None:
        self.transport = transport
        self._sysid = sysid
        self.counters = counters
        self.faults = faults
        self.route = route
        self.routable = routable  # message ids forwarded between clients (None: all)
        self._heard: set[int] = set()  # peers a good frame came from (forwarded to)
        self._parsers: dict[int, _MAVLink] = {}
        self._packers: dict[int, mavlink.MAVLink] = {}
        self._writer = _Writer()
        self._last_seq: dict[tuple[int, int], int] = {}
        self._pending: dict[int, tuple[float, int]] = {}
        self.signing = mavlink.MAVLinkSigning()
        self.signing_config: SigningConfig | None = None
        self.set_signing(signing)

    @property
    def sysid(self) -> int:
        return self._sysid

    @sysid.setter
    def sysid(self, value: int) -> None:
        """A new system id (e.g. SYSID_THISMAV after a reboot): packers start afresh."""
        if value != self._sysid:
            self._sysid = value
            self._packers.clear()

    # signing state is one object shared by every parser and packer of the link
    def set_signing(self, config: SigningConfig | None) -> None:
        """Turn signing on (``config`` with a non-zero key) or off (None or a zero key)."""
        s = self.signing
        if config is None or not config.enabled:
            s.secret_key = None
            s.sign_outgoing = False
            s.allow_unsigned_callback = None
            self.signing_config = None
            return
        s.secret_key = bytes(config.key)
        s.sign_outgoing = True
        s.link_id = config.link_id
        s.timestamp = max(s.timestamp, config.initial_timestamp)
        accepted = config.accept_unsigned

        def allow_unsigned(_mav: Any, msg_id: int) -> bool:
            return msg_id in accepted

        s.allow_unsigned_callback = allow_unsigned
        self.signing_config = config

    @property
    def signing_timestamp(self) -> int:
        return int(self.signing.timestamp)

    def advance_signing_clock(self, timestamp: int) -> None:
        """Move the outgoing signing timestamp up to ``timestamp`` (never back)."""
        if timestamp > self.signing.timestamp:
            self.signing.timestamp = timestamp

    def packer(self, compid: int) -> mavlink.MAVLink:
        p = self._packers.get(compid)
        if p is None:
            p = mavlink.MAVLink(self._writer, srcSystem=self.sysid, srcComponent=compid)
            p.signing = self.signing
            self._packers[compid] = p
        return p

    def _parser(self, peer: int) -> _MAVLink:
        p = self._parsers.get(peer)
        if p is None:
            p = _MAVLink(None, srcSystem=self.sysid, srcComponent=0)
            p.robust_parsing = True
            p.signing = self.signing
            self._parsers[peer] = p
        return p

    def reset_peers(self) -> None:
        """Forget every peer's parser state (after a reboot)."""
        self._parsers.clear()
        self._last_seq.clear()
        self._pending.clear()
        self._heard.clear()

    # ---- in
    def receive(self, now: float) -> list[Any]:
        msgs: list[Any] = []
        for peer in self.transport.dropped_peers():
            self._parsers.pop(peer, None)
            self._pending.pop(peer, None)
            self._heard.discard(peer)
        polled = self.transport.poll()
        if self._parsers:
            polled = self._stale_partials(now) + polled
        for peer, data in polled:
            parser = self._parser(peer)
            try:
                parsed = _parse_resync(parser, data)
            except Exception:  # robust_parsing should prevent this; never let it escape
                log.exception("MAVLink parser failed on %d bytes from peer %s", len(data), peer)
                self.counters["rx_parser_error"] += 1
                self._parsers.pop(peer, None)
                continue
            forward: list[bytes] = []
            for m in parsed:
                if not self._good(m):
                    continue
                self._heard.add(peer)
                frame = bytes(m.get_msgbuf())
                if self.route and self.transport.multi_peer:
                    if self.routable is None or m.get_msgId() in self.routable:
                        forward.append(frame)
                    else:
                        self.counters["rx_not_routed"] += 1
                msgs.extend(m for _ in self.faults.filter("rx", peer, frame, now))
            if forward:
                self.transport.send_frames(forward, exclude_peer=peer, only=self._heard)
        for direction, _peer, frame in self.faults.due(now):
            if direction == "tx":
                self.transport.send_frames([frame])
                continue
            m = self._decode_again(frame)
            if m is not None:
                msgs.append(m)
        for m in msgs:
            self._track_seq(m)
        return msgs

    def _stale_partials(self, now: float) -> list[tuple[int, bytes]]:
        """A frame start that has waited ``STALE_PARTIAL_S`` (with no byte arriving) for the
        rest of its declared length is garbage: its parser is reset and the bytes after its
        start marker are returned to be scanned again (else it would hold back the good frames
        after it until enough bytes came to fail its CRC)."""
        out: list[tuple[int, bytes]] = []
        for peer, parser in self._parsers.items():
            if parser.buf_len() == 0:
                self._pending.pop(peer, None)
                continue
            mark = parser.total_bytes_received
            since, seen = self._pending.get(peer, (now, -1))
            if seen != mark:
                self._pending[peer] = (now, mark)
                continue
            if now - since < STALE_PARTIAL_S:
                continue
            self.counters["rx_stale_partial"] += 1
            rest = bytes(parser.buf[parser.buf_index + 1 :])
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
            self._pending.pop(peer, None)
            if rest:
                out.append((peer, rest))
        return out

    def _decode_again(self, frame: bytes) -> Any:
        """A delayed incoming frame, parsed anew on arrival (signature already checked)."""
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        try:
            parsed = p.parse_buffer(frame) or []
        except Exception:
            return None
        return parsed[0] if parsed and not isinstance(parsed[0], mavlink.MAVLink_bad_data) else None

    def _good(self, m: Any) -> bool:
        if isinstance(m, mavlink.MAVLink_bad_data):
            reason = str(getattr(m, "reason", ""))
            if reason.startswith("Invalid signature"):
                data = bytes(m.data)
                signed = len(data) > 2 and data[0] == STX_V2 and bool(data[2] & IFLAG_SIGNED)
                self.counters["rx_bad_signature" if signed else "rx_unsigned_rejected"] += 1
                return False
            for prefix, key in _BAD_REASONS:
                if reason.startswith(prefix):
                    self.counters[key] += 1
                    break
            else:
                self.counters["rx_bad_other"] += 1
            return False
        if isinstance(m, mavlink.MAVLink_unknown):
            self.counters["rx_unknown_msgid"] += 1
            return False
        self.counters["rx_frames"] += 1
        if self.signing.secret_key is not None and not getattr(m, "_signed", False):
            self.counters["rx_unsigned_accepted"] += 1
        return True

    def _track_seq(self, m: Any) -> None:
        key = (m.get_srcSystem(), m.get_srcComponent())
        seq = m.get_seq()
        last = self._last_seq.get(key)
        if last is not None:
            gap = (seq - last - 1) % 256
            if 0 < gap < 128:
                self.counters["rx_seq_gaps"] += gap
        self._last_seq[key] = seq

    # ---- out
    def send(self, msg: Any, compid: int = 1) -> None:
        """Pack (and sign) ``msg`` as component ``compid``; sent on the next :meth:`flush`."""
        self.packer(compid).send(msg)

    def flush(self, now: float) -> None:
        frames = self._writer.frames
        if frames:
            self._writer.frames = []
            out: list[bytes] = []
            for f in frames:
                out.extend(self.faults.filter("tx", -1, f, now))
            self.counters["tx_frames"] += len(frames)
            if out:
                self.transport.send_frames(out)
        self.transport.flush()

    def discard_output(self) -> None:
        """Drop frames queued but not sent (a vehicle going silent)."""
        self._writer.frames = []

    def close(self) -> None:
        self.transport.close()
