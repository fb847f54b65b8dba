"""The operator's desk: operator requests from outside the loop (Foxglove services and client
publishing, ``outrider ctl``) become controller inputs at the next step.

A request is a JSON object in the operator's terms (WGS84 degrees, vehicle names):

=================  ===========================================================================
kind               fields
=================  ===========================================================================
``report_threat``  ``lat``, ``lon``, ``radius_m`` > 0, ``multiplier`` >= 1, ``confidence``
                   in (0, 1] (default 1)
``add_no_go``      ``name``, and a circle ``lat``, ``lon``, ``radius_m`` > 0 or a polygon
                   ``polygon`` ``[[lat, lon], ...]`` (3 or more vertices)
``remove_no_go``   ``name``
``set_goal``       ``lat``, ``lon``
``hold_uav``       ``uav`` (its name in the mission file, or its number 1..N)
``release_uav``    ``uav``
``end_mission``    ``reason`` (optional)
=================  ===========================================================================

:meth:`OperatorDesk.submit` checks a request at once (a bad one raises
:class:`~planners.errors.ValidationError` saying what is wrong, and never reaches the
controller), gives it the next input id and returns a :class:`Ticket`. The loop takes the
queued requests at its next step (:meth:`OperatorDesk.take`) as :mod:`gcs.controller`
operator inputs (world metres, UAV index: the map projection runs there, on the loop's
thread, never on a server's), the controller applies or refuses each, and
:meth:`OperatorDesk.settle` hands the outcome to the ticket, so a caller can wait for it.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from typing import Any

from gcs.controller import OperatorInput, OperatorOutcome
from gcs.records import decode_operator
from planners.errors import ValidationError
from planners.grid import Grid

__all__ = ["REQUEST_FIELDS", "OperatorDesk", "Ticket"]

REQUEST_FIELDS: dict[str, dict[str, str]] = {
    "report_threat": {
        "lat": "number",
        "lon": "number",
        "radius_m": "number",
        "multiplier": "number",
        "confidence": "number",
    },
    "add_no_go": {
        "name": "string",
        "lat": "number",
        "lon": "number",
        "radius_m": "number",
        "polygon": "array",
    },
    "remove_no_go": {"name": "string"},
    "set_goal": {"lat": "number", "lon": "number"},
    "hold_uav": {"uav": "string"},
    "release_uav": {"uav": "string"},
    "end_mission": {"reason": "string"},
}
"""The fields of each request kind and their JSON types (the services' request schemas)."""

REQUIRED: dict[str, tuple[str, ...]] = {
    "report_threat": ("lat", "lon", "radius_m", "multiplier"),
    "add_no_go": ("name",),
    "remove_no_go": ("name",),
    "set_goal": ("lat", "lon"),
    "hold_uav": ("uav",),
    "release_uav": ("uav",),
    "end_mission": (),
}

MAX_QUEUED = 256  # requests waiting for the next step; more are refused (a flood)


class Ticket:
    """One submitted request: its controller input, and its outcome once a step applied it."""

    def __init__(self, item: OperatorInput, request: Mapping[str, Any], source: str) -> None:
        self.input = item  # as checked (positions not yet projected)
        self.request = dict(request)
        self.source = source
        self._done = threading.Event()
        self.outcome: OperatorOutcome | None = None
        self.now_s: float | None = None

    def wait(self, timeout_s: float) -> OperatorOutcome | None:
        """The outcome, or None if no step took the input within ``timeout_s`` (wall)."""
        self._done.wait(timeout_s)
        return self.outcome

    def _settle(self, outcome: OperatorOutcome, now_s: float) -> None:
        self.outcome, self.now_s = outcome, now_s
        self._done.set()

    def as_dict(self) -> dict[str, Any]:
        o = self.outcome
        if o is None:
            return {"input_id": self.input.input_id, "kind": self.input.kind, "status": "queued"}
        return {
            "input_id": o.input_id,
            "kind": o.kind,
            "status": "applied" if o.applied else "refused",
            "applied": o.applied,
            "detail": o.detail,
            "now_s": self.now_s,
        }


def _number(req: Mapping[str, Any], key: str, kind: str) -> float:
    v = req.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValidationError(f"{kind}: {key} must be a finite number, got {v!r}")
    return float(v)


class OperatorDesk:
    """Thread-safe queue of operator requests for one mission (see the module docstring).

    ``uav_names``: the UAVs' names in controller order (vehicle 1..N).
    """

    def __init__(self, grid: Grid, uav_names: Sequence[str]) -> None:
        self.grid = grid
        self.uav_names = list(uav_names)
        self._lock = threading.Lock()
        self._next_id = 1
        self._queue: list[Ticket] = []
        self._open: dict[int, Ticket] = {}
        self.submitted = 0
        self.rejected = 0  # bad requests refused before reaching the controller
        self.closed_reason: str | None = None

    def close(self, reason: str) -> None:
        """No more requests (the mission is over): queued ones stay unsettled."""
        with self._lock:
            self.closed_reason = reason

    def _world(self, req: Mapping[str, Any], kind: str, project: bool) -> tuple[float, float]:
        lat, lon = _number(req, "lat", kind), _number(req, "lon", kind)
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValidationError(f"{kind}: lat {lat}, lon {lon} is not a WGS84 position")
        if not project:
            return 0.0, 0.0  # checking only (see submit)
        x, y = self.grid.latlon_to_world(lat, lon)
        return float(x), float(y)

    def _uav(self, req: Mapping[str, Any], kind: str) -> int:
        v = req.get("uav")
        if isinstance(v, str) and v in self.uav_names:
            return self.uav_names.index(v) + 1
        if isinstance(v, str) and v.strip().isdigit():
            v = int(v)
        if isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= len(self.uav_names):
            return v
        raise ValidationError(
            f"{kind}: no UAV {v!r} (UAVs: {', '.join(self.uav_names) or 'none'}, "
            f"or 1..{len(self.uav_names)})"
        )

    def convert(self, req: Any, input_id: int, *, project: bool = True) -> OperatorInput:
        """The controller input a request stands for (raises ValidationError if it is bad).
        ``project`` False checks it without the map projection (positions come out 0, 0)."""
        if not isinstance(req, Mapping):
            raise ValidationError(
                f"an operator request must be a JSON object, got {type(req).__name__}"
            )
        kind = req.get("kind")
        if kind not in REQUEST_FIELDS:
            raise ValidationError(
                f"unknown operator request kind {kind!r} (known: {', '.join(REQUEST_FIELDS)})"
            )
        fields = REQUEST_FIELDS[kind]
        unknown = sorted(set(req) - set(fields) - {"kind"})
        if unknown:
            raise ValidationError(f"{kind}: unknown field(s) {unknown} (fields: {list(fields)})")
        missing = [k for k in REQUIRED[kind] if k not in req]
        if missing:
            raise ValidationError(f"{kind}: missing field(s) {missing}")
        rec: dict[str, Any] = {"kind": kind, "input_id": input_id}
        if kind == "report_threat":
            rec["x_m"], rec["y_m"] = self._world(req, kind, project)
            rec["radius_m"] = _number(req, "radius_m", kind)
            rec["multiplier"] = _number(req, "multiplier", kind)
            if "confidence" in req:
                rec["confidence"] = _number(req, "confidence", kind)
        elif kind == "add_no_go":
            rec["name"] = req["name"]
            if "polygon" in req:
                if any(k in req for k in ("lat", "lon", "radius_m")):
                    raise ValidationError(f"{kind}: give a circle or a polygon, not both")
                poly = req["polygon"]
                if not isinstance(poly, list) or not all(
                    isinstance(p, list) and len(p) == 2 for p in poly
                ):
                    raise ValidationError(f"{kind}: polygon must be a list of [lat, lon] pairs")
                rec["polygon_xy"] = [
                    list(self._world({"lat": p[0], "lon": p[1]}, f"{kind} vertex {k}", project))
                    for k, p in enumerate(poly)
                ]
            else:
                rec["x_m"], rec["y_m"] = self._world(req, kind, project)
                rec["radius_m"] = _number(req, "radius_m", kind)
        elif kind == "remove_no_go":
            rec["name"] = req["name"]
        elif kind == "set_goal":
            rec["x_m"], rec["y_m"] = self._world(req, kind, project)
        elif kind in ("hold_uav", "release_uav"):
            rec["uav"] = self._uav(req, kind)
        elif kind == "end_mission" and "reason" in req:
            rec["reason"] = req["reason"]
        return decode_operator(rec)

    def submit(self, req: Any, source: str = "operator") -> Ticket:
        """Check and queue one request (raises ValidationError if it is bad or the desk is
        closed or full); the controller gets it at the next step."""
        with self._lock:
            if self.closed_reason is not None:
                raise ValidationError(f"the mission is over ({self.closed_reason})")
            if len(self._queue) >= MAX_QUEUED:
                self.rejected += 1
                raise ValidationError(
                    f"{MAX_QUEUED} operator requests are already waiting for the next step"
                )
            # checked here, projected at take(): pyproj must not run on a server's thread
            # (foxglove-sdk calls service handlers on threads of its own, where PROJ crashes)
            try:
                item = self.convert(req, self._next_id, project=False)
            except ValidationError:
                self.rejected += 1
                raise
            self._next_id += 1
            ticket = Ticket(item, req, source)
            self._queue.append(ticket)
            self._open[item.input_id] = ticket
            self.submitted += 1
            return ticket

    def take(self) -> list[OperatorInput]:
        """The inputs queued since the last call, in the order they came (call it on the
        loop's thread: positions are projected here)."""
        with self._lock:
            queue, self._queue = self._queue, []
        out = []
        for t in queue:
            t.input = self.convert(t.request, t.input.input_id)
            out.append(t.input)
        return out

    def settle(self, outcomes: Sequence[OperatorOutcome], now_s: float) -> list[Ticket]:
        """Hand each outcome of a step to its ticket; returns the settled tickets."""
        done = []
        with self._lock:
            for o in outcomes:
                t = self._open.pop(o.input_id, None)
                if t is not None:
                    t._settle(o, now_s)
                    done.append(t)
        return done
