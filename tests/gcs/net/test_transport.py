"""gcs.net's sockets on loopback, polled without a selector (as the simulator drives them): a
TCP client connecting in the background, a server accepting every waiting connection, bounded
output, UDP peers."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

from gcs.clock import WallClock
from gcs.net.transport import MAX_OUT_BUFFER, TcpClient, TcpServer, UdpIn, resolve_udp
from gcs.wire.endpoint import parse_endpoint


def _until(pred: Callable[[], bool], timeout_s: float = 3.0) -> bool:
    clock = WallClock()
    while clock.now() < timeout_s:
        if pred():
            return True
        time.sleep(0.01)
    return False


def _pump(t: TcpServer | TcpClient) -> list[bytes]:
    for fd in t.write_fds():
        t.on_writable(fd)
    return [r.data for fd in t.read_fds() for r in t.on_readable(fd)]


def test_a_background_client_connects_when_the_server_comes_and_reconnects() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    client = TcpClient(
        parse_endpoint(f"tcp:127.0.0.1:{port}"), connect_timeout_s=None, reconnect_s=0.05
    )
    clock = WallClock()
    server = TcpServer(parse_endpoint(f"tcpin:127.0.0.1:{port}"))
    try:
        assert _until(lambda: (client.maintain(clock.now()), _pump(client), client.connected)[-1])
        assert client.sockets() and client.default_peers() == ["peer"]
        assert _until(lambda: (_pump(server), server.accepts == 1)[-1])
        (peer,) = server.default_peers()
        assert server.send(b"hello", peer)
        got: list[bytes] = []
        assert _until(lambda: (got.extend(_pump(client)), b"".join(got) == b"hello")[-1])
        assert client.send(b"back", "peer")
        got.clear()
        assert _until(lambda: (got.extend(_pump(server)), b"".join(got) == b"back")[-1])
        server.close()  # the client notices, reports its peer gone, and tries again
        gone: list[object] = []
        assert _until(lambda: (_pump(client), gone.extend(client.maintain(clock.now())), gone)[-1])
        assert gone == ["peer"] and not client.connected
    finally:
        client.close()
        server.close()


def test_a_server_accepts_every_waiting_connection_and_bounds_each_output() -> None:
    server = TcpServer(parse_endpoint("tcpin:127.0.0.1:0"))
    clients = [socket.create_connection(("127.0.0.1", server.endpoint.port)) for _ in range(3)]
    try:
        assert _until(lambda: (_pump(server), server.accepts == 3)[-1])
        assert len(server.sockets()) == 4 and len(server.default_peers()) == 3
        peer = server.default_peers()[0]
        chunk = b"x" * (MAX_OUT_BUFFER // 4)
        sent = [server.send(chunk, peer) for _ in range(64)]  # nobody reads: the buffer fills
        assert not all(sent) and server.send_errors == sent.count(False)
        assert not server.send(b"x", ("192.0.2.1", 1))  # no such peer
    finally:
        for c in clients:
            c.close()
        server.close()


def test_udp_peers_are_addresses_and_a_target_resolves() -> None:
    a = UdpIn(parse_endpoint("udpin:127.0.0.1:0"), reuse_addr=False)
    b = UdpIn(parse_endpoint("udpin:127.0.0.1:0"))
    try:
        target = resolve_udp(parse_endpoint(f"udpout:localhost:{a.endpoint.port}"))
        assert target == ("127.0.0.1", a.endpoint.port)
        assert b.send(b"ping", target)
        got = []
        assert _until(lambda: (got.extend(a.on_readable(a.read_fds()[0])), got)[-1])
        assert got[0].data == b"ping" and got[0].peer == b.sock.getsockname()
        assert a.sockets() == [a.sock]
    finally:
        a.close()
        b.close()
