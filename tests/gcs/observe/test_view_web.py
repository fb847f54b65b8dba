"""``--view-web``: the Rerun view served to a web browser -- the web viewer on HTTP, the
recording over gRPC from this process -- on free ports, both released on close; a port in use
named; the flag's values checked by argparse; ``outrider replay --view-web`` serving its
re-drawn recording."""

from __future__ import annotations

import argparse
import contextlib
import socket
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

from gcs.cli import demo as demo_cli
from gcs.cli import gcs as gcs_cli
from gcs.cli import replay as replay_cli
from gcs.clock import WallClock
from gcs.observe.view import MissionView, WebViewer, web_ports
from planners.errors import ValidationError
from tests.gcs.observe.test_view import one_step, small_world
from tests.support.mission_log import build_small, write_lockstep_log

TIMEOUT_S = 30.0  # generous: a busy 2-core machine


def http_get(port: int) -> tuple[int, str, str]:
    with urllib.request.build_opener(urllib.request.ProxyHandler({})).open(
        f"http://127.0.0.1:{port}/", timeout=TIMEOUT_S
    ) as r:
        return r.status, r.headers.get("content-type", ""), r.read(4096).decode("utf-8", "replace")


def accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT_S):
            return True
    except OSError:
        return False


def free(port: int) -> bool:
    """The port can be listened on (as the servers bind)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def released(port: int) -> bool:
    """The port can be listened on again (polled: a server's shutdown may take a moment)."""
    clock = WallClock()
    while not free(port):
        if clock.now() > TIMEOUT_S:
            return False
        clock.sleep(0.05)
    return True


def ports_of(url: str) -> tuple[int, int]:
    """(web viewer port, gRPC port) of a web viewer URL."""
    u = urllib.parse.urlsplit(url)
    grpc = urllib.parse.urlsplit(urllib.parse.parse_qs(u.query)["url"][0])
    assert u.hostname == "127.0.0.1" and grpc.hostname == "127.0.0.1"
    assert grpc.scheme == "rerun+http" and grpc.path == "/proxy"
    assert u.port is not None and grpc.port is not None
    return u.port, grpc.port


def test_the_web_view_serves_viewer_and_recording_and_frees_both_ports(tmp_path: Path) -> None:
    g, terrain = small_world()
    rrd = tmp_path / "web.rrd"
    view = MissionView(g, terrain, ["ugv", "uav1"], web=("127.0.0.1", 0), rrd=rrd)
    try:
        assert view.enabled and view.web_url is not None and view.web_viewer is not None
        web, grpc = ports_of(view.web_url)
        assert (web, grpc) == (view.web_viewer.web_port, view.web_viewer.grpc_port)
        one_step(view, g, (5, 5))
        status, kind, body = http_get(web)
        assert status == 200 and kind.startswith("text/html") and "<html" in body.lower()
        assert accepts(grpc)
    finally:
        view.close()
    view.close()  # idempotent
    assert released(web) and released(grpc)
    # both sinks: the file was written as well
    assert "/world/vehicles" in {ch.entity_path for ch in RrdReader(rrd).stream()}


@contextlib.contextmanager
def listening() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def test_a_port_in_use_is_named() -> None:
    g, terrain = small_world()
    with listening() as busy:
        with pytest.raises(ValidationError, match=f"port {busy} on 127.0.0.1 is already in use"):
            MissionView(g, terrain, ["ugv"], web=("127.0.0.1", busy))
        # the gRPC port (PORT+1) taken: PORT is free only by chance, so ask web_ports for it
        if free(busy - 1):
            with pytest.raises(ValidationError, match=f"port {busy} .*recording \\(gRPC\\)"):
                web_ports("127.0.0.1", busy - 1)
        # taken after the check (another program was quicker): the web viewer's start says so
        (grpc,) = [p for p in (busy + 1, busy + 2) if free(p)][:1] or [0]
        with pytest.raises(ValidationError, match=f"port {busy} on 127.0.0.1 is already in use"):
            WebViewer("127.0.0.1", busy, grpc)
    with pytest.raises(ValidationError, match=r"0\.\.65534"):
        web_ports("127.0.0.1", 65535)
    with pytest.raises(ValidationError, match=r"cannot listen on 192\.0\.2\.1"):  # not this machine
        web_ports("192.0.2.1", 9090)


def parse(command: str, argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="outrider")
    sub = parser.add_subparsers(dest="command")
    {"gcs": gcs_cli, "demo": demo_cli, "replay": replay_cli}[command].add_parser(sub)
    return parser.parse_args([command, *argv])


@pytest.mark.parametrize("command", ["gcs", "demo", "replay"])
@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        ([], None),
        (["--view-web"], ("127.0.0.1", 9090)),
        (["--view-web", "8080"], ("127.0.0.1", 8080)),
        (["--view-web=0"], ("127.0.0.1", 0)),
        (["--view-web", "0.0.0.0:9090"], ("0.0.0.0", 9090)),
        (["--view-web", "localhost:7000"], ("127.0.0.1", 7000)),
        (["--view-web", "[::]:9000"], ("::", 9000)),
    ],
)
def test_the_view_web_flag_takes_host_and_port(
    command: str, argv: list[str], expected: tuple[str, int] | None, tmp_path: Path
) -> None:
    log = tmp_path / "gcs.mcap"
    log.write_bytes(b"")
    args = parse(command, ([str(log)] if command == "replay" else []) + argv)
    assert args.view_web == expected
    assert args.view is False  # --view is not implied
    module = {"gcs": gcs_cli, "demo": demo_cli, "replay": replay_cli}[command]
    assert module.config_from_args(args).view_web == expected  # on to the command's config


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("abc", "expected [HOST:]PORT (e.g. 9090 or 0.0.0.0:9090), got 'abc'"),
        ("0.0.0.0", "a HOST needs a PORT: 0.0.0.0:9090"),
        ("65535", "PORT must be in 0..65534 (the gRPC server takes PORT+1), got 65535"),
        ("-1", "PORT must be in 0..65534"),
        ("gcs.local:9090", "HOST must be an IP address to listen on"),
        ("::1:9090", "write an IPv6 HOST in brackets"),
        ("0.0.0.0:http", "expected [HOST:]PORT"),
    ],
)
def test_a_bad_view_web_value_is_an_argparse_error(
    value: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        parse("gcs", [f"--view-web={value}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument --view-web: " in err and message in err, err


def test_replay_serves_its_redrawn_recording_until_stopped(tmp_path: Path) -> None:
    log = tmp_path / "gcs.mcap"
    write_lockstep_log(log, max_time_s=5.0)
    args = parse("replay", [str(log), "--view-web", "127.0.0.1:0", "--json"])
    seen: list[tuple[int, int]] = []

    def serve(url: str) -> None:  # instead of waiting for Ctrl-C
        web, grpc = ports_of(url)
        status, kind, _ = http_get(web)
        assert status == 200 and kind.startswith("text/html")
        assert accepts(grpc)
        seen.append((web, grpc))

    assert args.func(args, build=build_small, serve=serve) == 0
    ((web, grpc),) = seen
    assert released(web) and released(grpc)


def test_the_gcs_prints_where_to_point_the_browser_and_stops_the_servers(tmp_path: Path) -> None:
    """``outrider gcs --view-web`` as a user runs it, against vehicles that never answer: the
    URL line on stderr once the servers are up, and nothing left listening when it gives up."""
    import subprocess
    import sys

    from tests.gcs.cli.test_demo import ROOT, SHORT_MISSION

    mission = tmp_path / "short.toml"
    mission.write_text(SHORT_MISSION, encoding="utf-8")
    servers = []
    try:
        for _ in range(3):  # they accept the GCS's connection and never say a word
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            s.listen()
            servers.append(s)
        eps = ",".join(f"tcp:127.0.0.1:{s.getsockname()[1]}" for s in servers)
        p = subprocess.run(
            [sys.executable, "-m", "gcs.cli", "gcs", "--mission", str(mission), "--endpoints", eps,
             "--out", str(tmp_path / "out"), "--connect-timeout", "2", "--quiet",
             "--view-web", "127.0.0.1:0"],
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    finally:
        for s in servers:
            s.close()
    assert p.returncode == 2, p.stderr[-3000:]
    assert "nothing heard within 2 s" in p.stderr
    (line,) = [ln for ln in p.stderr.splitlines() if ln.startswith("Rerun web viewer: ")]
    web, grpc = ports_of(line.removeprefix("Rerun web viewer: "))
    assert released(web) and released(grpc)
