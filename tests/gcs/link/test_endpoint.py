"""Endpoint strings: every accepted spelling, and a clear error naming the bad ones."""

from __future__ import annotations

import pytest

from gcs.link.errors import EndpointError
from gcs.wire.endpoint import Endpoint, Scheme, parse_endpoint


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin:0.0.0.0:14550", Endpoint(Scheme.UDPIN, "0.0.0.0", 14550)),
        ("udp:127.0.0.1:0", Endpoint(Scheme.UDPIN, "127.0.0.1", 0)),
        ("udpout:10.0.0.2:14550", Endpoint(Scheme.UDPOUT, "10.0.0.2", 14550)),
        ("tcp:127.0.0.1:5760", Endpoint(Scheme.TCP, "127.0.0.1", 5760)),
        ("tcpout://127.0.0.1:5770", Endpoint(Scheme.TCP, "127.0.0.1", 5770)),
        ("tcpin:0.0.0.0:0", Endpoint(Scheme.TCPIN, "0.0.0.0", 0)),
        ("udpin://0.0.0.0:14540", Endpoint(Scheme.UDPIN, "0.0.0.0", 14540)),
        ("serial:/dev/ttyUSB0:115200", Endpoint(Scheme.SERIAL, device="/dev/ttyUSB0", baud=115200)),
        ("serial:/dev/ttyACM0", Endpoint(Scheme.SERIAL, device="/dev/ttyACM0", baud=57600)),
        ("serial:///dev/ttyS1:921600", Endpoint(Scheme.SERIAL, device="/dev/ttyS1", baud=921600)),
    ],
)
def test_accepted_spellings(text: str, expected: Endpoint) -> None:
    assert parse_endpoint(text) == expected


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "non-empty"),
        ("localhost", "SCHEME:HOST:PORT"),
        ("http:host:80", "unknown scheme 'http'"),
        ("tcp:127.0.0.1", "port '127.0.0.1' is not a number|expected tcp:HOST:PORT"),
        ("tcp:127.0.0.1:0", "outside 1..65535"),
        ("udpout:host:99999", "outside 1..65535"),
        ("udpin:host:x", "port 'x' is not a number"),
        ("serial:/dev/ttyUSB0:-5", "baud rate must be positive"),
    ],
)
def test_bad_endpoints_name_the_string(text: str, message: str) -> None:
    with pytest.raises(EndpointError, match=message) as exc:
        parse_endpoint(text)
    assert exc.value.endpoint in (text, repr(text))


def test_round_trip_and_mavsdk_urls() -> None:
    for text in ("udpin:0.0.0.0:14550", "udpout:1.2.3.4:5", "tcp:h:5760", "serial:/dev/x:57600"):
        assert str(parse_endpoint(text)) == text
    assert parse_endpoint("tcp:127.0.0.1:5760").mavsdk_url() == "tcpout://127.0.0.1:5760"
    assert parse_endpoint("udpin:0.0.0.0:14540").mavsdk_url() == "udpin://0.0.0.0:14540"
    assert parse_endpoint("serial:/dev/ttyUSB0").mavsdk_url() == "serial:///dev/ttyUSB0:57600"


def test_the_simulator_reads_endpoints_in_the_same_grammar() -> None:
    """One grammar for both sides (gcs/wire/endpoint.py): the simulator takes the scheme://
    spelling and the aliases too, reads them from the vehicle's side, and says it does not
    simulate a serial port."""
    from sim.mavlink.link import LinkError as SimLinkError
    from sim.mavlink.link import parse_endpoint as sim_endpoint

    assert sim_endpoint("udpout://127.0.0.1:14550").kind == "udpout"
    assert sim_endpoint("tcp:127.0.0.1:0").kind == "tcp-listen"  # listens, ephemeral port
    assert sim_endpoint("tcp:127.0.0.1:5760", role="client").kind == "tcp-connect"
    assert sim_endpoint("udp:0.0.0.0:14550").kind == "udpin"
    with pytest.raises(SimLinkError, match="not a serial port"):
        sim_endpoint("serial:/dev/ttyUSB0:57600")
    with pytest.raises(SimLinkError, match="unknown scheme 'http'"):
        sim_endpoint("http://127.0.0.1:80")
    with pytest.raises(SimLinkError, match="a destination needs a port"):
        sim_endpoint("udpout:127.0.0.1:0")
