"""The simulator's MAVLink edge below the vehicle logic: transports, fault injection, signing.

A simulated vehicle talks through one :class:`MavlinkChannel`:

``transport bytes -> per-peer framer (signing checked) -> fault layer -> messages``
``messages -> per-component packer (signed) -> fault layer -> transport``

The framer is the GCS's (:class:`gcs.wire.framing.Codec`), set to frame as an autopilot does: a
message outside the dialect is an unknown id, and a frame's CRC (not its header) refuses a
payload longer than its message's. A partial frame that waits ``STALE_PARTIAL_S`` of simulated
time with no byte arriving is given up (``rx_stale_partial``) and the bytes after its start
scanned again.

Transports (all non-blocking, polled by the simulator's loop). The sockets are :mod:`gcs.net`'s,
the GCS's own; what is the simulator's is the policy on top (the hub, the UDP peers answered,
datagram packing, backlog counting):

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

``rx_frames`` good frames in, ``rx_bad_prefix`` runs of garbage bytes, ``rx_bad_crc``,
``rx_bad_length``, ``rx_bad_flags`` (unknown incompat flags), ``rx_bad_payload``, ``rx_bad_other``,
``rx_unknown_msgid``, ``rx_bad_signature`` (signed with another key or replayed),
``rx_unsigned_rejected``, ``rx_unsigned_accepted`` (HEARTBEAT/RADIO_STATUS on a signed link),
``rx_not_routed`` (good frames of ids outside the autopilot's dialect, not forwarded),
``rx_seq_gaps`` (frames missing by sequence number), ``rx_stale_partial``, ``rx_parser_error``,
``rx_fault_dropped``, ``tx_frames``, ``tx_fault_dropped``, ``tx_fault_duplicated``,
``tx_backlog_dropped`` (frames a full client backlog or socket buffer refused),
``tcp_clients_accepted``.

Signing (MAVLink 2), with the basics the GCS uses too (:mod:`gcs.wire.signing`): one
:class:`SigningConfig` (key, link id, whitelist, first timestamp); :func:`load_key_file` (one
line of 64 hex digits, ``#`` comments) or :func:`key_from_passphrase` (SHA-256, like
MAVProxy); timestamps in 10 us units since 2015-01-01, following the simulator's clock;
:class:`TimestampFile` persists the last one.
"""

from __future__ import annotations

import collections
import logging
import math
import socket
import threading
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gcs.clock import WallClock
from gcs.net.transport import MAX_OUT_BUFFER, Peer, TcpClient, TcpServer, UdpIn, resolve_udp
from gcs.net.transport import Transport as NetTransport
from gcs.wire.dialect import outrider as mavlink
from gcs.wire.endpoint import Endpoint, EndpointError, Scheme
from gcs.wire.endpoint import parse_endpoint as wire_endpoint
from gcs.wire.framing import Codec
from gcs.wire.signing import (
    ACCEPT_UNSIGNED,
    MAVLINK_EPOCH_UNIX_S,
    SigningConfig,
    TimestampFile,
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
TCP_BACKLOG_BYTES = MAX_OUT_BUFFER  # per client: beyond this, new output is dropped (counted)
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
    """Bytes in and out of one endpoint, polled by the simulator's loop. ``poll`` never blocks;
    ``generation`` changes when the set of sockets to watch (``sockets()``) changes. A peer
    is any hashable (a socket address, a constant, a test's number)."""

    url: str = ""
    multi_peer: bool = False

    @property
    def generation(self) -> int:
        return 0

    def sockets(self) -> list[socket.socket]:
        return []

    def poll(self) -> list[tuple[Peer, bytes]]:
        """Everything received since the last call, as ``(peer, bytes)``."""
        raise NotImplementedError

    def send_frames(
        self,
        frames: list[bytes],
        *,
        exclude_peer: Peer | None = None,
        only: set[Peer] | None = None,
    ) -> None:
        """Send to every peer but ``exclude_peer`` (``only``: to those of them only)."""
        raise NotImplementedError

    def flush(self) -> None:
        """Retry output a full socket buffer held back."""

    def dropped_peers(self) -> list[Peer]:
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
        self._in: collections.deque[tuple[Peer, bytes]] = collections.deque()
        self._out: list[bytes] = []
        self.closed = False

    def feed(self, data: bytes, peer: Peer = 0) -> None:
        self._in.append((peer, bytes(data)))

    def take(self) -> bytes:
        out = b"".join(self._out)
        self._out.clear()
        return out

    def poll(self) -> list[tuple[Peer, bytes]]:
        items = list(self._in)
        self._in.clear()
        return items

    def send_frames(
        self,
        frames: list[bytes],
        *,
        exclude_peer: Peer | None = None,
        only: set[Peer] | None = None,
    ) -> None:
        if not self.closed:
            self._out.extend(frames)

    def close(self) -> None:
        self.closed = True


class _SocketTransport(Transport):
    """A :mod:`gcs.net` transport (the sockets the GCS uses too), polled: ``poll`` reads
    whatever is ready and completes a pending connect, ``flush`` writes what a full socket
    buffer held back, ``dropped_peers`` reports closed connections (and reconnects)."""

    def __init__(self, net: NetTransport, counters: collections.Counter[str] | None) -> None:
        self.net = net
        self.counters = counters if counters is not None else collections.Counter()
        self._clock = WallClock()  # paces a TCP client's reconnects
        self._socks: list[socket.socket] = []
        self._generation = 0

    @property
    def generation(self) -> int:
        socks = self.net.sockets()
        if socks != self._socks:
            self._socks = socks
            self._generation += 1
        return self._generation

    def sockets(self) -> list[socket.socket]:
        return self.net.sockets()

    def poll(self) -> list[tuple[Peer, bytes]]:
        self.flush()  # completes a connect in progress too
        out: list[tuple[Peer, bytes]] = []
        seen: set[int] = set()
        for _ in range(2):  # a connection accepted by the first pass is read at once
            for fd in self.net.read_fds():
                if fd not in seen:
                    seen.add(fd)
                    out.extend((r.peer, r.data) for r in self.net.on_readable(fd))
        return out

    def flush(self) -> None:
        for fd in self.net.write_fds():
            self.net.on_writable(fd)

    def dropped_peers(self) -> list[Peer]:
        return self.net.maintain(self._clock.now())

    def close(self) -> None:
        self.net.close()


class _TcpTransport(_SocketTransport):
    def send_frames(
        self,
        frames: list[bytes],
        *,
        exclude_peer: Peer | None = None,
        only: set[Peer] | None = None,
    ) -> None:
        if not frames:
            return
        data = b""
        for peer in self.net.default_peers():
            if peer == exclude_peer or (only is not None and peer not in only):
                continue
            data = data or b"".join(frames)
            if not self.net.send(data, peer):  # its backlog is full
                self.counters["tx_backlog_dropped"] += len(frames)


class TcpServerTransport(_TcpTransport):
    """Listen on ``host:port`` (0: an ephemeral port; ``url`` tells the bound one); each
    connection is a peer; output beyond ``TCP_BACKLOG_BYTES`` queued to a client is dropped
    (``tx_backlog_dropped``)."""

    multi_peer = True

    def __init__(
        self, host: str, port: int, *, counters: collections.Counter[str] | None = None
    ) -> None:
        try:
            net = TcpServer(Endpoint(Scheme.TCPIN, host, port))
        except EndpointError as exc:
            raise LinkError(f"tcp:{host}:{port}: {exc.problem}") from None
        super().__init__(net, counters)
        self._server = net
        self.host, self.port = net.sock.getsockname()[:2]
        self.url = f"tcp:{self.host}:{self.port}"

    @property
    def clients(self) -> int:
        return len(self.net.default_peers())

    def poll(self) -> list[tuple[Peer, bytes]]:
        before = self._server.accepts
        out = super().poll()
        if self._server.accepts > before:
            self.counters["tcp_clients_accepted"] += self._server.accepts - before
        return out


class TcpClientTransport(_TcpTransport):
    """Connect to ``host:port`` in the background (retried every ``retry_s`` while it is
    refused or lost)."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        counters: collections.Counter[str] | None = None,
        retry_s: float = 1.0,
    ) -> None:
        self.host, self.port = host, port
        net = TcpClient(
            Endpoint(Scheme.TCP, host, port), connect_timeout_s=None, reconnect_s=retry_s
        )
        super().__init__(net, counters)
        self._client = net
        self.url = f"tcp:{host}:{port}"

    @property
    def connected(self) -> bool:
        return self._client.connected


class UdpTransport(_SocketTransport):
    """``mode="out"``: send to ``host:port`` from an ephemeral socket (and to whoever answers);
    ``mode="in"``: bind ``host:port`` and answer every peer heard (at most ``max_peers``, the
    oldest forgotten first). Frames are packed into datagrams of up to 1200 bytes."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        mode: str,
        counters: collections.Counter[str] | None = None,
        max_peers: int = 8,
    ) -> None:
        if mode not in ("in", "out"):
            raise LinkError(f"udp mode must be 'in' or 'out', got {mode!r}")
        self.mode = mode
        self.multi_peer = mode == "in"
        self._peers: list[Peer] = []  # (address, port), answered in this order
        self._gone: list[Peer] = []
        self._max_peers = max_peers
        try:
            if mode == "in":
                net = UdpIn(Endpoint(Scheme.UDPIN, host, port), reuse_addr=False)
                bound = net.sock.getsockname()
                self.url = f"udpin:{bound[0]}:{bound[1]}"
            else:
                target = resolve_udp(Endpoint(Scheme.UDPOUT, host, port))
                net = UdpIn(Endpoint(Scheme.UDPIN, "0.0.0.0", 0), reuse_addr=False)
                self._peers.append(target)
                self.url = f"udpout:{host}:{port}"
        except EndpointError as exc:
            raise LinkError(f"udp {mode} {host}:{port}: {exc.problem}") from None
        super().__init__(net, counters)

    def poll(self) -> list[tuple[Peer, bytes]]:
        out = super().poll()
        for addr, _ in out:
            if addr not in self._peers:
                if len(self._peers) >= self._max_peers:
                    self._gone.append(self._peers.pop(0 if self.mode == "in" else 1))
                self._peers.append(addr)
        return out

    def dropped_peers(self) -> list[Peer]:
        gone, self._gone = self._gone, []
        return gone

    def send_frames(
        self,
        frames: list[bytes],
        *,
        exclude_peer: Peer | None = None,
        only: set[Peer] | None = None,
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
        for addr in self._peers:
            if addr == exclude_peer or (only is not None and addr not in only):
                continue
            for d in datagrams:
                if not self.net.send(d, addr):
                    self.counters["tx_backlog_dropped"] += 1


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
        self._delayed: list[tuple[float, int, str, Peer, bytes]] = []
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

    def filter(self, direction: str, peer: Peer, frame: bytes, now: float) -> list[bytes]:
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

    def due(self, now: float) -> list[tuple[str, Peer, bytes]]:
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


# ---- the channel ---------------------------------------------------------------------------
# the shared framer's drop reasons (gcs.wire.framing.DROP_REASONS) -> the channel's counters
_DROP_COUNTERS = {
    "garbage": "rx_bad_prefix",
    "bad_flags": "rx_bad_flags",
    "bad_length": "rx_bad_length",
    "bad_payload": "rx_bad_payload",
    "bad_other": "rx_bad_other",
    "bad_crc": "rx_bad_crc",
    "unknown_msgid": "rx_unknown_msgid",
    "bad_signature": "rx_bad_signature",
    "unsigned_rejected": "rx_unsigned_rejected",
    "truncated": "rx_truncated",  # datagrams only: the channel feeds streams
}


class _SharedSigning:
    """The :class:`gcs.wire.framing.Signer` of a channel: every parser and packer of the link
    shares one pymavlink signing state (turned on and off by SETUP_SIGNING)."""

    def __init__(self, state: Any) -> None:
        self.state = state

    def attach(self, mav: Any) -> None:
        mav.signing = self.state

    def detach(self, mav: Any) -> None:
        return None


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
        self._heard: set[Peer] = set()  # peers a good frame came from (forwarded to)
        self._parsers: dict[Peer, Codec] = {}  # the shared framer, one per peer
        self._rx_bytes: dict[Peer, int] = {}  # bytes from each peer (a partial frame waits)
        self._packers: dict[int, mavlink.MAVLink] = {}
        self._writer = _Writer()
        self._last_seq: dict[tuple[int, int], int] = {}
        self._pending: dict[Peer, tuple[float, int]] = {}
        self.signing = mavlink.MAVLinkSigning()
        self._signer = _SharedSigning(self.signing)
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
        s.sign_outgoing = config.sign_outgoing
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

    def _parser(self, peer: Peer) -> Codec:
        p = self._parsers.get(peer)
        if p is None:
            # as an autopilot's parser: a message outside the dialect is an unknown id, and a
            # frame waits for its declared length before its CRC decides
            p = Codec(
                src_system=self.sysid,
                src_component=0,
                dialect=mavlink,
                signing=self._signer,
                foreign=False,
                strict_length=False,
                on_drop=self._dropped,
            )
            self._parsers[peer] = p
        return p

    def _dropped(self, reason: str, n: int) -> None:
        self.counters[_DROP_COUNTERS[reason]] += 1  # garbage: one per run of bytes

    def _forget(self, peer: Peer) -> None:
        p = self._parsers.pop(peer, None)
        if p is not None:
            p.close()
        self._rx_bytes.pop(peer, None)
        self._pending.pop(peer, None)
        self._heard.discard(peer)

    def reset_peers(self) -> None:
        """Forget every peer's parser state (after a reboot)."""
        for peer in list(self._parsers):
            self._forget(peer)
        self._rx_bytes.clear()
        self._last_seq.clear()
        self._pending.clear()
        self._heard.clear()

    # ---- in
    def receive(self, now: float) -> list[Any]:
        msgs: list[Any] = []
        for peer in self.transport.dropped_peers():
            self._forget(peer)
        batches = self._stale_partials(now) if self._parsers else []
        for peer, data in self.transport.poll():
            parser = self._parser(peer)
            self._rx_bytes[peer] = self._rx_bytes.get(peer, 0) + len(data)
            try:
                batches.append((peer, parser.feed(data)))
            except Exception:  # the framer drops bad input itself; never let a bug escape
                log.exception("MAVLink parser failed on %d bytes from peer %s", len(data), peer)
                self.counters["rx_parser_error"] += 1
                self._parsers.pop(peer, None)
        for peer, parsed in batches:
            forward: list[bytes] = []
            for m in parsed:
                self._count_good(m)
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

    def _stale_partials(self, now: float) -> list[tuple[Peer, list[Any]]]:
        """A frame start that has waited ``STALE_PARTIAL_S`` (with no byte arriving) for the
        rest of its declared length is garbage: its framer resyncs one byte after its start
        marker and frames what follows (else it would hold back the good frames after it until
        enough bytes came to fail its CRC)."""
        out: list[tuple[Peer, list[Any]]] = []
        for peer, parser in list(self._parsers.items()):
            if parser.pending == 0:
                self._pending.pop(peer, None)
                continue
            mark = self._rx_bytes.get(peer, 0)
            since, seen = self._pending.get(peer, (now, -1))
            if seen != mark:
                self._pending[peer] = (now, mark)
                continue
            if now - since < STALE_PARTIAL_S:
                continue
            self.counters["rx_stale_partial"] += 1
            self._pending.pop(peer, None)
            try:
                out.append((peer, parser.skip_partial()))
            except Exception:  # as in receive: never let a framer bug escape
                log.exception("MAVLink parser failed resyncing peer %s", peer)
                self.counters["rx_parser_error"] += 1
                self._parsers.pop(peer, None)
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

    def _count_good(self, m: Any) -> None:
        self.counters["rx_frames"] += 1
        if self.signing.secret_key is not None and not getattr(m, "_signed", False):
            self.counters["rx_unsigned_accepted"] += 1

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
