"""``--foxglove [HOST:]PORT``: the mission live in Foxglove, and the operator's inputs from it.

A Foxglove WebSocket server (foxglove-sdk's ``start_server``, protocol ``foxglove.sdk.v1``)
on the mission log's own foxglove context: it advertises exactly the channels and schemas of
the MCAP log as they appear (vehicle LocationFix, GeoJSON route/plans/threats/no-go areas,
the belief Grids, ``/gcs/status``, ``/gcs/log``, the controller records, the MAVLink frames),
and every message logged is also sent to the subscribed clients. A client that subscribes
late to a GeoJSON topic gets its latest state again at the next step (the GCS re-logs it),
so a map opened mid-mission is complete.

Operator inputs (the kinds of :mod:`gcs.live.operator`):

* services ``/operator/<kind>`` (Foxglove's Service Call panel), JSON request and response;
  the response is ``{"input_id", "kind", "status": "applied" | "refused" | "queued",
  "detail", "now_s"}`` once the controller decided (or ``queued`` if no step came within
  ``wait_s``); a request that is malformed fails the call with the reason;
* client publishing on ``/operator/input`` (Foxglove's Publish panel), a JSON object with a
  ``kind`` field; the outcome is logged on ``/gcs/log`` and bad requests come back to the
  clients as a warning status.

The server binds 127.0.0.1 unless a host is given (``0.0.0.0`` to serve other machines: the
protocol has no authentication, so only on a network you trust).
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable
from typing import Any

import foxglove
from foxglove.websocket import (
    Capability,
    ChannelView,
    Client,
    ClientChannel,
    MessageSchema,
    ServerListener,
    Service,
    ServiceRequest,
    ServiceSchema,
    StatusLevel,
)

from gcs.live.operator import REQUEST_FIELDS, REQUIRED, OperatorDesk
from planners.errors import ValidationError

__all__ = ["INPUT_TOPIC", "FoxgloveLive", "request_schema"]

log = logging.getLogger(__name__)

INPUT_TOPIC = "/operator/input"

_JSON_TYPES = {"number": "number", "string": "string", "array": "array"}


def request_schema(kind: str) -> dict[str, Any]:
    """The JSON schema of one operator request kind (its service's request)."""
    props: dict[str, Any] = {}
    for name, t in REQUEST_FIELDS[kind].items():
        if name == "uav":
            props[name] = {"type": ["string", "integer"], "description": "UAV name or 1..N"}
        elif name == "polygon":
            props[name] = {
                "type": "array",
                "items": {"type": "array", "items": {"type": "number"}, "minItems": 2,
                          "maxItems": 2},
                "minItems": 3,
                "description": "[[lat, lon], ...] WGS84 degrees",
            }  # fmt: skip
        else:
            props[name] = {"type": _JSON_TYPES[t]}
    return {
        "title": f"outrider.operator.{kind}",
        "type": "object",
        "properties": props,
        "required": list(REQUIRED[kind]),
        "additionalProperties": False,
    }


RESPONSE_SCHEMA: dict[str, Any] = {
    "title": "outrider.operator.Outcome",
    "type": "object",
    "properties": {
        "input_id": {"type": "integer"},
        "kind": {"type": "string"},
        "status": {"enum": ["applied", "refused", "queued"]},
        "applied": {"type": "boolean"},
        "detail": {"type": "string"},
        "now_s": {"type": ["number", "null"]},
    },
}


def _schema(title: str, schema: dict[str, Any]) -> MessageSchema:
    return MessageSchema(
        encoding="json",
        schema=foxglove.Schema(
            name=title, encoding="jsonschema", data=json.dumps(schema).encode("utf-8")
        ),
    )


class _Listener(ServerListener):
    """foxglove ServerListener: late subscribers and client publishing."""

    def __init__(self, live: FoxgloveLive) -> None:
        self.live = live
        self._topics: dict[tuple[int, int], str] = {}
        self._lock = threading.Lock()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.live._want_resend(channel.topic)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        return None

    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        with self._lock:
            self._topics[(client.id, channel.id)] = channel.topic
        if channel.topic != INPUT_TOPIC:
            self.live.status(
                f"client channel {channel.topic!r} is ignored: operator inputs go to {INPUT_TOPIC}",
                warning=True,
            )
        elif channel.encoding != "json":
            self.live.status(f"{INPUT_TOPIC} takes json, not {channel.encoding}", warning=True)

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        with self._lock:
            self._topics.pop((client.id, client_channel_id), None)

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        with self._lock:
            topic = self._topics.get((client.id, client_channel_id))
        if topic != INPUT_TOPIC:
            return
        self.live.published(client.id, data)


class FoxgloveLive:
    """The live server of one mission (see the module docstring)."""

    def __init__(
        self,
        context: foxglove.Context,
        desk: OperatorDesk,
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        name: str = "outrider",
        wait_s: float = 3.0,
        on_refused: Callable[[str], None] | None = None,
    ) -> None:
        self.desk = desk
        self.wait_s = float(wait_s)
        self.on_refused = on_refused
        self._resend: set[str] = set()
        self._lock = threading.Lock()
        self.calls = 0
        self.published_count = 0
        self.refused_requests = 0
        services = [
            Service(
                f"/operator/{kind}",
                schema=ServiceSchema(
                    name=f"outrider.operator.{kind}",
                    request=_schema(f"outrider.operator.{kind}", request_schema(kind)),
                    response=_schema("outrider.operator.Outcome", RESPONSE_SCHEMA),
                ),
                handler=self._service(kind),
            )
            for kind in REQUEST_FIELDS
        ]
        try:
            self.server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                capabilities=[Capability.ClientPublish, Capability.Services],
                supported_encodings=["json"],
                services=services,
                server_listener=_Listener(self),
                context=context,
            )
        except Exception as exc:  # foxglove raises RuntimeError with the OS error inside
            raise ValidationError(
                f"cannot serve Foxglove on {host}:{port} ({exc}); is the port taken?"
            ) from None
        self.host = host
        self.port = self.server.port

    @property
    def url(self) -> str:
        host = "localhost" if self.host in ("127.0.0.1", "0.0.0.0", "::") else self.host
        return f"ws://{host}:{self.port}"

    def close(self) -> None:
        self.server.stop()

    # -- late subscribers --
    def _want_resend(self, topic: str) -> None:
        with self._lock:
            self._resend.add(topic)

    def take_resend(self) -> set[str]:
        """Topics a client subscribed to since the last call (the loop re-logs their state)."""
        with self._lock:
            out, self._resend = self._resend, set()
        return out

    # -- operator inputs --
    def status(self, message: str, *, warning: bool = False) -> None:
        level = StatusLevel.Warning if warning else StatusLevel.Info
        try:
            self.server.publish_status(message, level)
        except Exception:  # a status line is best effort
            log.debug("publish_status failed", exc_info=True)

    def _service(self, kind: str) -> Callable[[ServiceRequest], bytes]:
        def handle(request: ServiceRequest) -> bytes:
            self.calls += 1
            try:
                body = json.loads(request.payload or b"{}")
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                self.refused_requests += 1
                raise ValueError(f"/operator/{kind}: the request is not JSON ({exc})") from None
            if not isinstance(body, dict):
                self.refused_requests += 1
                raise ValueError(f"/operator/{kind}: the request must be a JSON object")
            if "kind" in body and body["kind"] != kind:
                self.refused_requests += 1
                raise ValueError(f"/operator/{kind} takes {kind} requests, not {body['kind']!r}")
            try:
                ticket = self.desk.submit({**body, "kind": kind}, source="foxglove service")
            except ValidationError as exc:
                self.refused_requests += 1
                raise ValueError(str(exc)) from None
            ticket.wait(self.wait_s)
            return json.dumps(ticket.as_dict()).encode("utf-8")

        return handle

    def published(self, client_id: int, data: bytes) -> None:
        self.published_count += 1
        try:
            body = json.loads(data)
            self.desk.submit(body, source=f"foxglove client {client_id}")
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            self._refuse(f"{INPUT_TOPIC}: not JSON ({exc})")
        except ValidationError as exc:
            self._refuse(f"{INPUT_TOPIC}: {exc}")

    def _refuse(self, why: str) -> None:
        self.refused_requests += 1
        self.status(why, warning=True)
        if self.on_refused is not None:
            self.on_refused(why)
