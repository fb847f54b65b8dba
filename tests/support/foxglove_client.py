"""A Foxglove WebSocket protocol client for tests (the protocol of
https://github.com/foxglove/ws-protocol/blob/main/docs/spec.md, as Foxglove speaks it):
subscribe to channels and decode their messages (protobuf from the advertised descriptor
set, or JSON), publish on a client channel, call services."""

from __future__ import annotations

import base64
import json
import struct
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import ClientConnection, connect

from gcs.clock import WallClock

_WALL = WallClock()
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class FoxgloveClient:
    def __init__(self, url: str, *, timeout_s: float = 30.0) -> None:
        self._cm = connect(
            url,
            subprotocols=SUBPROTOCOLS,  # type: ignore[arg-type]
            open_timeout=timeout_s,
            max_size=None,
        )
        self.ws: ClientConnection = self._cm.__enter__()
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}  # id -> advertised channel
        self.services: dict[str, dict[str, Any]] = {}  # name -> advertised service
        self.statuses: list[dict[str, Any]] = []
        self.messages: list[tuple[str, int, bytes]] = []  # (topic, log time ns, payload)
        self._subs: dict[int, int] = {}  # subscription id -> channel id
        self._responses: dict[int, tuple[str, bytes]] = {}
        self._failures: dict[int, str] = {}
        self._decoders: dict[int, Any] = {}
        self._next_call = 1
        self._next_sub = 1

    def close(self) -> None:
        self._cm.__exit__(None, None, None)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- receiving --
    def pump(self, timeout_s: float = 0.2) -> None:
        """Handle what arrives within ``timeout_s``."""
        end = _WALL.now() + timeout_s
        while True:
            left = end - _WALL.now()
            if left <= 0:
                return
            try:
                msg = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            self._handle(msg)

    def _handle(self, msg: str | bytes) -> None:
        if isinstance(msg, str):
            m = json.loads(msg)
            op = m.get("op")
            if op == "serverInfo":
                self.server_info = m
            elif op == "advertise":
                for ch in m["channels"]:
                    self.channels[ch["id"]] = ch
            elif op == "unadvertise":
                for cid in m["channelIds"]:
                    self.channels.pop(cid, None)
            elif op == "advertiseServices":
                for s in m["services"]:
                    self.services[s["name"]] = s
            elif op == "status":
                self.statuses.append(m)
            elif op == "serviceCallFailure":
                self._failures[m["callId"]] = m["message"]
            return
        opcode = msg[0]
        if opcode == 0x01:  # message data
            sub, log_time = struct.unpack_from("<IQ", msg, 1)
            cid = self._subs.get(sub)
            if cid is not None and cid in self.channels:
                self.messages.append((self.channels[cid]["topic"], log_time, bytes(msg[13:])))
        elif opcode == 0x03:  # service call response
            _sid, call, n = struct.unpack_from("<III", msg, 1)
            enc = msg[13 : 13 + n].decode()
            self._responses[call] = (enc, bytes(msg[13 + n :]))

    def wait_for(self, what: Any, timeout_s: float = 60.0) -> None:
        end = _WALL.now() + timeout_s
        while not what():
            if _WALL.now() > end:
                raise TimeoutError("the Foxglove server did not send what was expected")
            self.pump(0.2)

    # -- channels --
    def topics(self) -> dict[str, dict[str, Any]]:
        return {ch["topic"]: ch for ch in self.channels.values()}

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for ch in self.channels.values():
            if ch["topic"] in topics and ch["id"] not in self._subs.values():
                sid = self._next_sub
                self._next_sub += 1
                self._subs[sid] = ch["id"]
                subs.append({"id": sid, "channelId": ch["id"]})
        if subs:
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def received(self, topic: str) -> list[bytes]:
        return [p for t, _, p in self.messages if t == topic]

    def decode(self, topic: str, payload: bytes) -> Any:
        ch = self.topics()[topic]
        if ch["encoding"] == "json":
            return json.loads(payload)
        if ch["encoding"] != "protobuf":
            raise ValueError(f"{topic}: cannot decode {ch['encoding']}")
        cls = self._decoders.get(ch["id"])
        if cls is None:
            fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))
            self._decoders[ch["id"]] = cls
        return cls.FromString(payload)

    # -- publishing --
    def advertise(
        self, channel_id: int, topic: str, schema_name: str = "outrider.Operator"
    ) -> None:
        self.ws.send(
            json.dumps(
                {
                    "op": "advertise",
                    "channels": [
                        {
                            "id": channel_id,
                            "topic": topic,
                            "encoding": "json",
                            "schemaName": schema_name,
                        }
                    ],
                }
            )
        )

    def publish(self, channel_id: int, payload: bytes) -> None:
        self.ws.send(struct.pack("<BI", 0x01, channel_id) + payload)

    # -- services --
    def call(self, service: str, request: Any, timeout_s: float = 60.0) -> Any:
        """Call a service with a JSON request: its decoded JSON response, or raise
        RuntimeError with the server's failure message."""
        sid = self.services[service]["id"]
        call = self._next_call
        self._next_call += 1
        enc = b"json"
        body = json.dumps(request).encode()
        self.ws.send(struct.pack("<BIII", 0x02, sid, call, len(enc)) + enc + body)
        self.wait_for(lambda: call in self._responses or call in self._failures, timeout_s)
        if call in self._failures:
            raise RuntimeError(self._failures.pop(call))
        _, payload = self._responses.pop(call)
        return json.loads(payload)
