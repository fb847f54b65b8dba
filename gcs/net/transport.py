"""Byte transports: UDP in/out, TCP client/server, serial; non-blocking. The one socket code
of the GCS's links (``gcs.link.fleet``) and the simulator's vehicles (``sim.mavlink.link``).

A transport moves bytes to and from *peers*: a UDP ``udpin`` port hears many (each address
heard is one peer), ``udpout`` has one fixed peer, a TCP client one, a TCP server one per
accepted connection, a serial port one. An I/O loop selects on :meth:`Transport.read_fds` /
:meth:`Transport.write_fds` (or :meth:`Transport.sockets`) and calls
:meth:`Transport.on_readable` / :meth:`Transport.on_writable`; a polling user may call them
without selecting (nothing here blocks on a socket that is not ready). :meth:`Transport.maintain`
reconnects a TCP client and reports peers gone. Nothing here blocks, but for the first TCP
connect, which waits up to ``connect_timeout_s`` so an unreachable endpoint is reported at once
(``connect_timeout_s=None``: connect in the background, retried every ``reconnect_s``).

Output to a stream is buffered up to :data:`MAX_OUT_BUFFER` per peer; :meth:`Transport.send`
returns False for what it dropped (counted in ``send_errors``).
"""

from __future__ import annotations

import errno
import logging
import os
import socket
import termios
import tty
from collections.abc import Hashable
from dataclasses import dataclass, field

from gcs.wire.endpoint import Endpoint, EndpointError, Scheme

__all__ = [
    "MAX_OUT_BUFFER",
    "Peer",
    "Received",
    "Serial",
    "TcpClient",
    "TcpServer",
    "Transport",
    "UdpIn",
    "UdpOut",
    "open_transport",
    "resolve_udp",
]

log = logging.getLogger(__name__)

Peer = Hashable  # (host, port) for sockets, a constant for single-peer transports
SINGLE = "peer"
RECV_SIZE = 65536
MAX_READS = 256  # datagrams drained per readable event (fairness between transports)
MAX_OUT_BUFFER = 1 << 20  # a stalled TCP peer drops what does not fit


@dataclass
class Received:
    data: bytes
    peer: Peer
    datagram: bool


class Transport:
    """Base: a named endpoint with peers and byte I/O."""

    datagram = False

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.closed = False
        self.bytes_in = 0
        self.bytes_out = 0
        self.send_errors = 0

    @property
    def name(self) -> str:
        return str(self.endpoint)

    def read_fds(self) -> list[int]:
        raise NotImplementedError

    def write_fds(self) -> list[int]:
        return []

    def on_readable(self, fd: int) -> list[Received]:
        raise NotImplementedError

    def on_writable(self, fd: int) -> None:
        return None

    def sockets(self) -> list[socket.socket]:
        """The sockets behind :meth:`read_fds` (for a selector, or to ask one its address)."""
        return []

    def send(self, data: bytes, peer: Peer) -> bool:
        """Send (or buffer) ``data`` to ``peer``; False: dropped (counted in ``send_errors``)."""
        raise NotImplementedError

    def default_peers(self) -> list[Peer]:
        """Peers to greet before anything is heard (udpout's target, a TCP connection)."""
        return []

    def maintain(self, now: float) -> list[Peer]:
        """Periodic upkeep (reconnects); returns peers that went away."""
        return []

    def close(self) -> None:
        self.closed = True


def resolve_udp(endpoint: Endpoint) -> tuple[str, int]:
    """The IPv4 address of ``endpoint`` (raises :class:`EndpointError` when it does not
    resolve)."""
    try:
        addr = socket.getaddrinfo(endpoint.host, endpoint.port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise EndpointError(str(endpoint), f"cannot resolve host: {exc}") from None
    host, port = addr[0][4][:2]
    return str(host), int(port)


class UdpIn(Transport):
    """Datagrams on a bound port; every address heard is a peer. ``reuse_addr``: share the
    port with other sockets that ask to (SO_REUSEADDR)."""

    datagram = True

    def __init__(self, endpoint: Endpoint, *, reuse_addr: bool = True) -> None:
        super().__init__(endpoint)
        host = endpoint.host or "0.0.0.0"
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if reuse_addr:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        # room for bursts from a whole fleet on one port (the kernel caps it as it likes)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        try:
            self.sock.bind((host, endpoint.port))
        except OSError as exc:
            self.sock.close()
            raise EndpointError(str(endpoint), f"cannot listen: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.endpoint = endpoint.with_port(self.sock.getsockname()[1])

    def read_fds(self) -> list[int]:
        return [self.sock.fileno()]

    def sockets(self) -> list[socket.socket]:
        return [self.sock]

    def on_readable(self, fd: int) -> list[Received]:
        out = []
        for _ in range(MAX_READS):
            try:
                data, addr = self.sock.recvfrom(RECV_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # ICMP errors surface here on some systems
                log.debug("%s: recv error %s", self.name, exc)
                break
            self.bytes_in += len(data)
            out.append(Received(data, addr, True))
        return out

    def send(self, data: bytes, peer: Peer) -> bool:
        try:
            self.sock.sendto(data, peer)  # type: ignore[call-overload]
        except OSError as exc:
            self.send_errors += 1
            log.debug("%s: send to %s failed: %s", self.name, peer, exc)
            return False
        self.bytes_out += len(data)
        return True

    def close(self) -> None:
        super().close()
        self.sock.close()


class UdpOut(UdpIn):
    """Datagrams to one address, replies read on the same (ephemeral) socket."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.target = resolve_udp(endpoint)
        super().__init__(Endpoint(Scheme.UDPIN, "0.0.0.0", 0))
        self.endpoint = endpoint

    def default_peers(self) -> list[Peer]:
        return [self.target]

    def on_readable(self, fd: int) -> list[Received]:
        # everything heard on this socket is the one peer (replies may come from another port
        # of the same host, e.g. behind a router)
        return [Received(r.data, self.target, True) for r in super().on_readable(fd)]


@dataclass
class _Stream:
    sock: socket.socket
    out: bytearray = field(default_factory=bytearray)


class TcpClient(Transport):
    """One connection out, re-made every ``reconnect_s`` (of :meth:`maintain`'s time) while it
    is down. ``connect_timeout_s`` None: the first connect too is made in the background."""

    def __init__(
        self,
        endpoint: Endpoint,
        *,
        connect_timeout_s: float | None = 3.0,
        reconnect_s: float = 1.0,
    ) -> None:
        super().__init__(endpoint)
        self.reconnect_s = reconnect_s
        self._stream: _Stream | None = None
        self._connecting: socket.socket | None = None
        self._next_try = 0.0
        self._lost_peer = False
        self.connects = 0
        if connect_timeout_s is None:
            self._connect_in_background()
            return
        try:
            sock = socket.create_connection(
                (endpoint.host, endpoint.port), timeout=connect_timeout_s
            )
        except OSError as exc:
            why = exc.strerror or str(exc) or type(exc).__name__
            raise EndpointError(
                str(endpoint), f"cannot connect: {why} (is the vehicle or `outrider sim` running?)"
            ) from None
        self._attach(sock)

    def _attach(self, sock: socket.socket) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._stream = _Stream(sock)
        self.connects += 1

    def _drop(self) -> None:
        if self._stream is not None:
            self._stream.sock.close()
            self._stream = None
            self._lost_peer = True

    @property
    def connected(self) -> bool:
        return self._stream is not None

    def read_fds(self) -> list[int]:
        return [self._stream.sock.fileno()] if self._stream else []

    def sockets(self) -> list[socket.socket]:
        return [self._stream.sock] if self._stream else []

    def write_fds(self) -> list[int]:
        fds = []
        if self._stream and self._stream.out:
            fds.append(self._stream.sock.fileno())
        if self._connecting is not None:
            fds.append(self._connecting.fileno())
        return fds

    def default_peers(self) -> list[Peer]:
        return [SINGLE] if self._stream else []

    def on_readable(self, fd: int) -> list[Received]:
        stream = self._stream
        if stream is None:
            return []
        chunks = []
        for _ in range(MAX_READS):
            try:
                data = stream.sock.recv(RECV_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                log.info("%s: connection error: %s", self.name, exc)
                self._drop()
                break
            if not data:
                log.info("%s: connection closed by the peer", self.name)
                self._drop()
                break
            self.bytes_in += len(data)
            chunks.append(data)
        return [Received(b"".join(chunks), SINGLE, False)] if chunks else []

    def on_writable(self, fd: int) -> None:
        if self._connecting is not None and fd == self._connecting.fileno():
            sock = self._connecting
            err = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if not err:
                try:
                    sock.getpeername()
                except OSError:  # still connecting (asked before a select said writable)
                    return
            self._connecting = None
            if err:
                sock.close()
                return
            log.info("%s: %s", self.name, "reconnected" if self.connects else "connected")
            self._attach(sock)
            return
        self._flush()

    def _flush(self) -> None:
        stream = self._stream
        if stream is None or not stream.out:
            return
        try:
            n = stream.sock.send(stream.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            log.info("%s: send failed: %s", self.name, exc)
            self.send_errors += 1
            self._drop()
            return
        self.bytes_out += n
        del stream.out[:n]

    def send(self, data: bytes, peer: Peer) -> bool:
        stream = self._stream
        if stream is None or len(stream.out) + len(data) > MAX_OUT_BUFFER:
            self.send_errors += 1
            return False
        stream.out += data
        self._flush()
        return True

    def maintain(self, now: float) -> list[Peer]:
        gone: list[Peer] = [SINGLE] if self._lost_peer else []
        self._lost_peer = False
        if self._stream is not None or self._connecting is not None or now < self._next_try:
            return gone
        self._next_try = now + self.reconnect_s
        self._connect_in_background()
        return gone

    def _connect_in_background(self) -> None:
        """Start a non-blocking connect (:meth:`on_writable` completes it)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        rc = sock.connect_ex((self.endpoint.host, self.endpoint.port))
        if rc in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            self._connecting = sock
        else:
            sock.close()

    def close(self) -> None:
        super().close()
        self._drop()
        if self._connecting is not None:
            self._connecting.close()
            self._connecting = None


class TcpServer(Transport):
    """Accepts connections, one peer (its address) each; ``accepts`` counts them."""

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(endpoint)
        self.accepts = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((endpoint.host or "0.0.0.0", endpoint.port))
            self.sock.listen(16)
        except OSError as exc:
            self.sock.close()
            raise EndpointError(str(endpoint), f"cannot listen: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.endpoint = endpoint.with_port(self.sock.getsockname()[1])
        self._streams: dict[int, tuple[Peer, _Stream]] = {}
        self._gone: list[Peer] = []

    def read_fds(self) -> list[int]:
        return [self.sock.fileno(), *self._streams]

    def sockets(self) -> list[socket.socket]:
        return [self.sock, *(s.sock for _, s in self._streams.values())]

    def write_fds(self) -> list[int]:
        return [fd for fd, (_, s) in self._streams.items() if s.out]

    def default_peers(self) -> list[Peer]:
        return [peer for peer, _ in self._streams.values()]

    def on_readable(self, fd: int) -> list[Received]:
        if fd == self.sock.fileno():
            while True:  # every connection waiting
                try:
                    conn, addr = self.sock.accept()
                except (BlockingIOError, InterruptedError):
                    return []
                except OSError as exc:
                    log.debug("%s: accept failed: %s", self.name, exc)
                    return []
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._streams[conn.fileno()] = (addr, _Stream(conn))
                self.accepts += 1
        entry = self._streams.get(fd)
        if entry is None:  # closed since the caller listed it
            return []
        peer, stream = entry
        try:
            data = stream.sock.recv(RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            self._close_stream(fd)
            return []
        self.bytes_in += len(data)
        return [Received(data, peer, False)]

    def _close_stream(self, fd: int) -> None:
        peer, stream = self._streams.pop(fd)
        stream.sock.close()
        self._gone.append(peer)

    def on_writable(self, fd: int) -> None:
        entry = self._streams.get(fd)
        if entry is None:
            return
        stream = entry[1]
        try:
            n = stream.sock.send(stream.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._close_stream(fd)
            return
        self.bytes_out += n
        del stream.out[:n]

    def send(self, data: bytes, peer: Peer) -> bool:
        for fd, (p, stream) in self._streams.items():
            if p == peer:
                if len(stream.out) + len(data) > MAX_OUT_BUFFER:
                    break
                stream.out += data
                self.on_writable(fd)
                return True
        self.send_errors += 1
        return False

    def maintain(self, now: float) -> list[Peer]:
        gone, self._gone = self._gone, []
        return gone

    def close(self) -> None:
        super().close()
        for fd in list(self._streams):
            self._close_stream(fd)
        self.sock.close()


_BAUDS = {
    b: getattr(termios, f"B{b}")
    for b in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1500000)
    if hasattr(termios, f"B{b}")
}


class Serial(Transport):
    """A serial port in raw mode (POSIX termios; no pyserial needed)."""

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(endpoint)
        if endpoint.baud not in _BAUDS:
            raise EndpointError(str(endpoint), f"unsupported baud; use one of {sorted(_BAUDS)}")
        try:
            self.fd = os.open(endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise EndpointError(str(endpoint), f"cannot open: {exc.strerror}") from None
        try:
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            attrs[4] = attrs[5] = _BAUDS[endpoint.baud]
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(self.fd)
            raise EndpointError(str(endpoint), f"not a serial device: {exc}") from None
        self._out = bytearray()

    def read_fds(self) -> list[int]:
        return [self.fd]

    def write_fds(self) -> list[int]:
        return [self.fd] if self._out else []

    def default_peers(self) -> list[Peer]:
        return [SINGLE]

    def on_readable(self, fd: int) -> list[Received]:
        try:
            data = os.read(self.fd, RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:
            log.warning("%s: read failed: %s", self.name, exc)
            return []
        self.bytes_in += len(data)
        return [Received(data, SINGLE, False)] if data else []

    def on_writable(self, fd: int) -> None:
        if not self._out:
            return
        try:
            n = os.write(self.fd, self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.send_errors += 1
            self._out.clear()
            return
        self.bytes_out += n
        del self._out[:n]

    def send(self, data: bytes, peer: Peer) -> bool:
        if len(self._out) + len(data) > MAX_OUT_BUFFER:
            self.send_errors += 1
            return False
        self._out += data
        self.on_writable(self.fd)
        return True

    def close(self) -> None:
        super().close()
        os.close(self.fd)


def open_transport(
    endpoint: Endpoint, *, connect_timeout_s: float | None = 3.0, reconnect_s: float = 1.0
) -> Transport:
    """Open ``endpoint``; raise :class:`EndpointError` when it cannot be opened or reached."""
    if endpoint.scheme is Scheme.UDPIN:
        return UdpIn(endpoint)
    if endpoint.scheme is Scheme.UDPOUT:
        return UdpOut(endpoint)
    if endpoint.scheme is Scheme.TCP:
        return TcpClient(endpoint, connect_timeout_s=connect_timeout_s, reconnect_s=reconnect_s)
    if endpoint.scheme is Scheme.TCPIN:
        return TcpServer(endpoint)
    return Serial(endpoint)
