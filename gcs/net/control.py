"""A local control socket: one JSON request per line in, one JSON reply per line out, on a
loopback TCP port, for ``outrider ctl`` to talk to a running GCS.

The server writes ``control.json`` (``{"host", "port", "token", "pid", ...}``, mode 0600, written
atomically) into the run folder and removes it when it stops. Every request carries the token
(``{"token": ..., "request": {...}}``): another local user who cannot read the run folder
cannot steer the mission. The reply is whatever the handler returns, or ``{"error": ...}``.
One connection may send several requests; a line longer than 64 KiB is refused.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import socket
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["CONTROL_FILE", "ControlServer", "ControlUnavailable", "request"]

CONTROL_FILE = "control.json"
MAX_LINE = 64 * 1024

Handler = Callable[[Any], dict[str, Any]]


class ControlUnavailable(OSError):
    """No GCS answers on a run folder's control socket."""


class ControlServer:
    """Serves ``handler(request) -> reply`` on a loopback port (see the module docstring)."""

    def __init__(
        self,
        run_dir: Path,
        handler: Handler,
        *,
        host: str = "127.0.0.1",
        info: Mapping[str, Any] | None = None,
    ) -> None:
        """``info``: more keys for control.json (e.g. the live Foxglove server's URL)."""
        self.run_dir = Path(run_dir)
        self.handler = handler
        self.token = secrets.token_hex(16)
        self._sock = socket.create_server((host, 0))
        self._sock.settimeout(0.2)
        self.host, self.port = self._sock.getsockname()[:2]
        self._stop = threading.Event()
        self.path = self.run_dir / CONTROL_FILE
        tmp = self.path.with_suffix(".json.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump({**(info or {}), "host": self.host, "port": self.port,
                       "token": self.token, "pid": os.getpid()}, f)  # fmt: skip
        os.replace(tmp, self.path)
        self._thread = threading.Thread(target=self._serve, name="control", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._sock.close()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    def __enter__(self) -> ControlServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(target=self._client, args=(conn,), daemon=True).start()

    def _reply(self, line: bytes) -> dict[str, Any]:
        try:
            msg = json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            return {"error": f"not a JSON line ({exc})"}
        if not isinstance(msg, dict) or not secrets.compare_digest(
            str(msg.get("token", "")), self.token
        ):
            return {"error": "wrong or missing token (read it from the run folder's control.json)"}
        try:
            return self.handler(msg.get("request"))
        except Exception as exc:  # the handler's refusal, never the server's end
            return {"error": str(exc)}

    def _client(self, conn: socket.socket) -> None:
        with conn:
            conn.settimeout(60.0)
            buf = b""
            while not self._stop.is_set():
                try:
                    chunk = conn.recv(4096)
                except OSError:
                    return
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    reply = self._reply(line)
                    try:
                        conn.sendall(json.dumps(reply).encode("utf-8") + b"\n")
                    except OSError:
                        return
                if len(buf) > MAX_LINE:
                    with contextlib.suppress(OSError):
                        conn.sendall(b'{"error": "request line longer than 64 KiB"}\n')
                    return


def request(run_dir: Path, req: Any, *, timeout_s: float = 30.0) -> dict[str, Any]:
    """Send one request to the GCS serving ``run_dir`` and return its reply."""
    path = Path(run_dir) / CONTROL_FILE
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
        host, port, token = str(info["host"]), int(info["port"]), str(info["token"])
    except FileNotFoundError:
        raise ControlUnavailable(
            f"{path} does not exist: no GCS is running with --out {run_dir}"
        ) from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ControlUnavailable(f"{path} is unreadable ({exc})") from None
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as s:
            s.sendall(json.dumps({"token": token, "request": req}).encode("utf-8") + b"\n")
            buf = b""
            while b"\n" not in buf:
                chunk = s.recv(65536)
                if not chunk:
                    raise ControlUnavailable(f"the GCS on {host}:{port} closed the connection")
                buf += chunk
    except OSError as exc:
        if isinstance(exc, ControlUnavailable):
            raise
        raise ControlUnavailable(
            f"no GCS answers on {host}:{port} ({exc}); is the mission still running?"
        ) from None
    reply = json.loads(buf.split(b"\n", 1)[0])
    if not isinstance(reply, dict):
        raise ControlUnavailable(f"the GCS sent {reply!r}, not a reply object")
    return reply
