"""Listening ports checked before a server is started: a command that will serve something
(the Foxglove live server, the Rerun web viewer) checks its ports first, so that a port in use
fails before any file of the run exists."""

from __future__ import annotations

import errno
import socket

from planners.errors import ValidationError

__all__ = ["check_port_free", "family", "free_ports"]


def family(host: str) -> socket.AddressFamily:
    """The address family of a numeric host (IPv6 if it has a colon)."""
    return socket.AF_INET6 if ":" in host else socket.AF_INET


def check_port_free(host: str, port: int, service: str) -> None:
    """:class:`ValidationError` unless a TCP server could listen on ``host:port`` now (port 0
    always can). ``service``: what would listen there, for the message."""
    if port == 0:
        return
    try:
        with socket.socket(family(host), socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the servers bind
            s.bind((host, port))
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise ValidationError(
                f"port {port} on {host} is already in use: {service} cannot listen there "
                "(choose another port)"
            ) from None
        raise ValidationError(
            f"{service} cannot listen on {host}:{port}: {exc.strerror or exc}"
        ) from None


def free_ports(host: str, n: int) -> list[int]:
    """``n`` distinct TCP ports free on ``host`` now."""
    socks = [socket.socket(family(host), socket.SOCK_STREAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind((host, 0))
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()
