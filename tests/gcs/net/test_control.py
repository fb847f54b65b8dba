"""The local control socket (``outrider ctl``'s way to a running GCS): token-checked JSON
lines on loopback, control.json private and removed at the end, every failure a clear reply."""

from __future__ import annotations

import json
import os
import socket
import stat
from pathlib import Path

import pytest

from gcs.net.control import CONTROL_FILE, ControlServer, ControlUnavailable, request


def test_a_request_reaches_the_handler_and_its_reply_comes_back(tmp_path: Path) -> None:
    seen = []

    def handler(req):
        seen.append(req)
        if req == "boom":
            raise ValueError("the handler refused it")
        return {"ok": True, "echo": req}

    with ControlServer(tmp_path, handler) as srv:
        info = json.loads((tmp_path / CONTROL_FILE).read_text())
        assert info["port"] == srv.port and info["pid"] == os.getpid()
        assert stat.S_IMODE((tmp_path / CONTROL_FILE).stat().st_mode) == 0o600
        assert request(tmp_path, {"kind": "end_mission"}) == {
            "ok": True,
            "echo": {"kind": "end_mission"},
        }
        assert request(tmp_path, "boom") == {"error": "the handler refused it"}
        # without the token nothing reaches the handler
        with socket.create_connection((srv.host, srv.port), timeout=10) as s:
            s.sendall(b'{"token": "guess", "request": 1}\n' + b"not json\n")
            f = s.makefile("rb")
            assert "token" in json.loads(f.readline())["error"]
            assert "not a JSON line" in json.loads(f.readline())["error"]
    assert seen == [{"kind": "end_mission"}, "boom"]
    assert not (tmp_path / CONTROL_FILE).exists()


def test_no_gcs_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ControlUnavailable, match="no GCS is running"):
        request(tmp_path, {})
    (tmp_path / CONTROL_FILE).write_text("{broken")
    with pytest.raises(ControlUnavailable, match="unreadable"):
        request(tmp_path, {})
    # a stale file from a GCS that died: nothing listens on its port
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    (tmp_path / CONTROL_FILE).write_text(json.dumps({"host": "127.0.0.1", "port": port,
                                                     "token": "x"}))  # fmt: skip
    with pytest.raises(ControlUnavailable, match="is the mission still running"):
        request(tmp_path, {}, timeout_s=5)


def test_an_overlong_line_is_refused(tmp_path: Path) -> None:
    with ControlServer(tmp_path, lambda r: {"ok": True}) as srv:
        with socket.create_connection((srv.host, srv.port), timeout=10) as s:
            s.sendall(b"x" * (70 * 1024))
            assert "64 KiB" in json.loads(s.makefile("rb").readline())["error"]
