"""Endpoint strings (as in mission files, ``--gcs`` and ``outrider sim``): one grammar for the GCS
and the simulator, parsed into one value type.

Accepted forms (the MAVProxy/ArduPilot spelling; the MAVSDK ``scheme://`` spelling too)::

    udpin:HOST:PORT      listen for datagrams (many vehicles may share one port)
    udpout:HOST:PORT     send datagrams to a vehicle (or a router) at HOST:PORT
    tcp:HOST:PORT        connect to a TCP server (ArduPilot SITL serves tcp:127.0.0.1:5760)
    tcpin:HOST:PORT      accept TCP connections
    serial:DEVICE[:BAUD] a serial port, 57600 baud unless given

``PORT`` may be 0 for ``udpin``/``tcpin`` (an ephemeral port, for tests).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from planners.errors import ValidationError

__all__ = ["Endpoint", "EndpointError", "Scheme", "parse_endpoint"]

DEFAULT_BAUD = 57600


class EndpointError(ValidationError, ConnectionError):
    """An endpoint string is malformed, or the endpoint cannot be opened or reached."""

    def __init__(self, endpoint: str, problem: str) -> None:
        self.endpoint = endpoint
        self.problem = problem
        super().__init__(f"{endpoint}: {problem}")


_ALIASES = {
    "udpin": "udpin",
    "udp": "udpin",
    "udpout": "udpout",
    "tcp": "tcp",
    "tcpout": "tcp",
    "tcpin": "tcpin",
    "serial": "serial",
}


class Scheme(StrEnum):
    UDPIN = "udpin"
    UDPOUT = "udpout"
    TCP = "tcp"
    TCPIN = "tcpin"
    SERIAL = "serial"


@dataclass(frozen=True)
class Endpoint:
    """One parsed endpoint. ``host``/``port`` for sockets; ``device``/``baud`` for serial."""

    scheme: Scheme
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        if self.scheme is Scheme.SERIAL:
            return f"serial:{self.device}:{self.baud}"
        return f"{self.scheme}:{self.host}:{self.port}"

    def with_port(self, port: int) -> Endpoint:
        return Endpoint(self.scheme, self.host, port, self.device, self.baud)

    def mavsdk_url(self) -> str:
        """The same endpoint as a MAVSDK connection URL."""
        if self.scheme is Scheme.SERIAL:
            return f"serial://{self.device}:{self.baud}"
        scheme = {
            Scheme.UDPIN: "udpin",
            Scheme.UDPOUT: "udpout",
            Scheme.TCP: "tcpout",
            Scheme.TCPIN: "tcpin",
        }[self.scheme]
        return f"{scheme}://{self.host}:{self.port}"


def _port(text: str, spec: str, *, allow_zero: bool) -> int:
    try:
        port = int(text)
    except ValueError:
        raise EndpointError(spec, f"port {text!r} is not a number") from None
    low = 0 if allow_zero else 1
    if not low <= port <= 65535:
        raise EndpointError(spec, f"port {port} is outside {low}..65535")
    return port


def parse_endpoint(spec: str, *, any_port_zero: bool = False) -> Endpoint:
    """Parse an endpoint string; raise :class:`EndpointError` naming the string on bad input.

    Port 0 (an ephemeral port) is for the listening schemes (``udpin``, ``tcpin``);
    ``any_port_zero`` allows it for every socket scheme (the simulator listens on ``tcp:``)."""
    if not isinstance(spec, str) or not spec.strip():
        raise EndpointError(repr(spec), "an endpoint must be a non-empty string like tcp:HOST:PORT")
    text = spec.strip()
    if "://" in text:
        scheme_text, rest = text.split("://", 1)
    elif ":" in text:
        scheme_text, rest = text.split(":", 1)
    else:
        raise EndpointError(
            spec, "expected SCHEME:HOST:PORT (udpin, udpout, tcp, tcpin) or serial:DEVICE[:BAUD]"
        )
    name = _ALIASES.get(scheme_text.lower())
    if name is None:
        raise EndpointError(
            spec, f"unknown scheme {scheme_text!r}; use udpin, udpout, tcp, tcpin or serial"
        )
    scheme = Scheme(name)
    if scheme is Scheme.SERIAL:
        device, _, baud_text = rest.rpartition(":")
        if not device:  # no baud given
            device, baud_text = rest, str(DEFAULT_BAUD)
        if not device:
            raise EndpointError(spec, "serial endpoint needs a device, e.g. serial:/dev/ttyUSB0")
        try:
            baud = int(baud_text)
        except ValueError:
            # a device path that itself contains ':' and no baud
            device, baud = rest, DEFAULT_BAUD
        if baud <= 0:
            raise EndpointError(spec, f"baud rate must be positive, got {baud}")
        return Endpoint(scheme, device=device, baud=baud)
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise EndpointError(spec, f"expected {scheme}:HOST:PORT")
    host = host.strip("[]")
    port = _port(
        port_text, spec, allow_zero=any_port_zero or scheme in (Scheme.UDPIN, Scheme.TCPIN)
    )
    return Endpoint(scheme, host=host, port=port)
