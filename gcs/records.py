"""The controller's inputs and outputs as plain JSON-able records (for the MCAP log and replay).

One controller step is logged as two records:

* input  ``{"now_s", "telemetry": [...], "observations": [...]}`` -- everything
  :meth:`gcs.controller.MissionController.step` was given; with ``"operator": [...]`` when
  the step carried operator inputs (``{"kind", "input_id", <its fields>}``, world metres);
* output ``{"now_s", "ugv": {...} | null, "uavs": [...], "replanned", "new_threats"}`` --
  everything it decided; with ``"operator": [{"input_id", "kind", "applied", "detail"}]``
  when inputs came, and ``"ended": true`` once an operator ended the mission.

Version 2 added the operator keys; a version-1 log is a version-2 log without them.

Floats are written as JSON numbers (Python's ``repr``: they read back bit for bit), so a
controller fed the decoded inputs of a log decides exactly what the log says it decided.
Observed log-rate windows (``mu_obs``) are base64 with their shape: int16 thousandths when
they are exactly that (as the payload sends them), else float64 little-endian. Non-finite
numbers are not valid JSON and are refused here (the controller refuses them too); ``None``
stands for "not known".

:func:`first_difference` compares two output records and says where they differ (replay
``--verify``).
"""

from __future__ import annotations

import base64
import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from gcs.controller import (
    OPERATOR_INPUTS,
    AddNoGo,
    Observation,
    OperatorInput,
    StepResult,
    Telemetry,
)
from planners.belief import Threat
from planners.errors import ValidationError

__all__ = [
    "READABLE_RECORD_VERSIONS",
    "RECORD_VERSION",
    "decode_input",
    "decode_operator",
    "encode_input",
    "encode_operator",
    "encode_output",
    "first_difference",
]

RECORD_VERSION = 2
READABLE_RECORD_VERSIONS = (1, 2)

Record = dict[str, Any]


def _num(x: float, what: str) -> float:
    v = float(x)
    if not math.isfinite(v):
        raise ValidationError(f"{what} is not finite ({v}); it cannot be logged")
    return v


def _array_to(a: np.ndarray) -> Record:
    """Log-rates as they come off the wire are int16 thousandths (``v * 1e-3``): those are
    stored as the int16 values (a quarter of the size), anything else as float64; both read
    back bit for bit."""
    arr = np.ascontiguousarray(a, dtype="<f8")
    shape = list(arr.shape)
    with np.errstate(invalid="ignore", over="ignore"):
        q = np.round(arr * 1000.0)
    if np.all(np.isfinite(q)) and np.all(np.abs(q) <= 32767):
        qi = q.astype("<i2")
        if np.array_equal(qi.astype(np.float64) * 1e-3, arr):
            return {"shape": shape, "milli_i2": base64.b64encode(qi.tobytes()).decode("ascii")}
    return {"shape": shape, "f8": base64.b64encode(arr.tobytes()).decode("ascii")}


def _array_from(r: Mapping[str, Any], where: str) -> np.ndarray:
    try:
        shape = tuple(int(s) for s in r["shape"])
        if "milli_i2" in r:
            raw = base64.b64decode(r["milli_i2"], validate=True)
            return np.frombuffer(raw, dtype="<i2").reshape(shape).astype(np.float64) * 1e-3
        raw = base64.b64decode(r["f8"], validate=True)
        return np.frombuffer(raw, dtype="<f8").reshape(shape).astype(np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValidationError(f"{where}: bad array record ({exc})") from None


def encode_telemetry(t: Telemetry) -> Record:
    return {
        "vehicle": int(t.vehicle),
        "x_m": _num(t.x_m, "telemetry x_m"),
        "y_m": _num(t.y_m, "telemetry y_m"),
        "yaw_rad": _num(t.yaw_rad, "telemetry yaw_rad"),
        "alt_m": _num(t.alt_m, "telemetry alt_m"),
        "odometer_m": _num(t.odometer_m, "telemetry odometer_m"),
        "active": bool(t.active),
        "waypoint_index": None if t.waypoint_index is None else int(t.waypoint_index),
    }


def decode_telemetry(r: Mapping[str, Any]) -> Telemetry:
    wp = r.get("waypoint_index")
    return Telemetry(
        vehicle=int(r["vehicle"]),
        x_m=float(r["x_m"]),
        y_m=float(r["y_m"]),
        yaw_rad=float(r["yaw_rad"]),
        alt_m=float(r["alt_m"]),
        odometer_m=float(r["odometer_m"]),
        active=bool(r["active"]),
        waypoint_index=None if wp is None else int(wp),
    )


def encode_threat(t: Threat) -> Record:
    return {
        "threat_id": int(t.threat_id),
        "x_m": float(t.x_m),
        "y_m": float(t.y_m),
        "radius_m": float(t.radius_m),
        "multiplier": float(t.multiplier),
    }


def decode_threat(r: Mapping[str, Any]) -> Threat:
    return Threat(
        int(r["threat_id"]),
        float(r["x_m"]),
        float(r["y_m"]),
        float(r["radius_m"]),
        float(r["multiplier"]),
    )


def encode_observation(o: Observation) -> Record:
    return {
        "uav": int(o.uav),
        "x_m": _num(o.x_m, "observation x_m"),
        "y_m": _num(o.y_m, "observation y_m"),
        "radius_m": _num(o.radius_m, "observation radius_m"),
        "mu_obs": None if o.mu_obs is None else _array_to(o.mu_obs),
        "threats": [encode_threat(t) for t in o.threats],
        # only from a noisy sensor (a record of the noise-free one is as it always was)
        **(
            {"confidences": [_num(c, "observation confidence") for c in o.confidences]}
            if o.confidences
            else {}
        ),
        **({} if o.complete else {"complete": False}),  # some of its detections were lost
    }


def decode_observation(r: Mapping[str, Any]) -> Observation:
    mu = r.get("mu_obs")
    complete = r.get("complete", True)
    if not isinstance(complete, bool):  # "false" would read as true
        raise ValidationError(f"observation complete must be true or false, got {complete!r}")
    return Observation(
        uav=int(r["uav"]),
        x_m=float(r["x_m"]),
        y_m=float(r["y_m"]),
        radius_m=float(r["radius_m"]),
        mu_obs=None if mu is None else _array_from(mu, "observation mu_obs"),
        threats=tuple(decode_threat(t) for t in r.get("threats", ())),
        confidences=tuple(float(c) for c in r.get("confidences", ())),
        complete=complete,
    )


def encode_operator(inp: OperatorInput) -> Record:
    """One operator input as ``{"kind", "input_id", <its fields>}``."""
    out: Record = {"kind": inp.kind}
    for f in dataclasses.fields(inp):
        v = getattr(inp, f.name)
        if f.name == "polygon_xy":
            v = [[_num(x, "polygon x"), _num(y, "polygon y")] for x, y in v]
        elif isinstance(v, float):
            v = _num(v, f"operator {f.name}")
        out[f.name] = v
    return out


def decode_operator(r: Mapping[str, Any]) -> OperatorInput:
    """The operator input a record holds (its fields validated as on input)."""
    if not isinstance(r, Mapping):
        raise ValidationError(f"an operator input must be an object, got {type(r).__name__}")
    kind = r.get("kind")
    cls = OPERATOR_INPUTS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ValidationError(
            f"unknown operator input kind {kind!r} (known: {', '.join(OPERATOR_INPUTS)})"
        )
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(r) - set(names) - {"kind"})
    if unknown:
        raise ValidationError(f"{kind}: unknown field(s) {unknown} (fields: {sorted(names)})")
    args: dict[str, Any] = {}
    for name, v in r.items():
        if name == "kind":
            continue
        if name == "polygon_xy" and cls is AddNoGo:
            if not isinstance(v, (list, tuple)):
                raise ValidationError(f"{kind}: polygon_xy must be a list of [x, y]")
            v = tuple(tuple(p) if isinstance(p, (list, tuple)) else (p,) for p in v)
        args[name] = v
    missing = [
        n
        for n, f in names.items()
        if n not in args
        and f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ValidationError(f"{kind}: missing field(s) {missing}")
    for n in ("input_id", "uav"):
        if n in args and (isinstance(args[n], bool) or not isinstance(args[n], int)):
            raise ValidationError(f"{kind}: {n} must be an integer, got {args[n]!r}")
    for n in ("name", "reason"):
        if n in args and not isinstance(args[n], str):
            raise ValidationError(f"{kind}: {n} must be a string, got {args[n]!r}")
    try:
        return cls(**args)
    except TypeError as exc:
        raise ValidationError(f"{kind}: {exc}") from None


def encode_input(
    now_s: float,
    telemetry: Sequence[Telemetry],
    observations: Sequence[Observation],
    operator: Sequence[OperatorInput] = (),
) -> Record:
    """The record of one ``step(now_s, telemetry, observations, operator)`` call."""
    out: Record = {
        "now_s": _num(now_s, "mission time"),
        "telemetry": [encode_telemetry(t) for t in telemetry],
        "observations": [encode_observation(o) for o in observations],
    }
    if operator:
        out["operator"] = [encode_operator(o) for o in operator]
    return out


def decode_input(
    r: Mapping[str, Any],
) -> tuple[float, list[Telemetry], list[Observation], list[OperatorInput]]:
    """The arguments of the step an input record logged."""
    try:
        return (
            float(r["now_s"]),
            [decode_telemetry(t) for t in r["telemetry"]],
            [decode_observation(o) for o in r["observations"]],
            [decode_operator(o) for o in r.get("operator", ())],
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ValidationError(
            f"bad controller input record ({type(exc).__name__}: {exc})"
        ) from None


def encode_output(now_s: float, result: StepResult) -> Record:
    """The record of what one step decided (the UGV route's cells are left out: they follow
    from the inputs and are not a command)."""
    ugv = None
    if result.ugv is not None:
        ugv = {
            "version": int(result.ugv.version),
            "continues_from": result.ugv.continues_from,
            "waypoints_xy": [[float(x), float(y)] for x, y in result.ugv.waypoints_xy],
        }
    out: Record = {
        "now_s": _num(now_s, "mission time"),
        "ugv": ugv,
        "uavs": [
            {
                "uav": int(c.uav),
                "version": int(c.version),
                "waypoints_xyz": [[float(x), float(y), float(z)] for x, y, z in c.waypoints_xyz],
            }
            for c in result.uavs
        ],
        "replanned": bool(result.replanned),
        "new_threats": [int(t) for t in result.new_threats],
    }
    if result.operator:
        out["operator"] = [
            {"input_id": o.input_id, "kind": o.kind, "applied": o.applied, "detail": o.detail}
            for o in result.operator
        ]
    if result.ended:
        out["ended"] = True
    return out


def first_difference(logged: Any, rerun: Any, path: str = "") -> str | None:
    """Where two records differ (``None`` if they are equal), e.g.
    ``uavs[1].waypoints_xyz[3][0]: logged 1200.5, re-run 1187.25``."""
    if isinstance(logged, Mapping) and isinstance(rerun, Mapping):
        for key in sorted(set(logged) | set(rerun)):
            where = f"{path}.{key}" if path else str(key)
            if key not in logged:
                return f"{where}: not in the log, re-run has {rerun[key]!r}"
            if key not in rerun:
                return f"{where}: logged {logged[key]!r}, missing from the re-run"
            d = first_difference(logged[key], rerun[key], where)
            if d is not None:
                return d
        return None
    if isinstance(logged, (list, tuple)) and isinstance(rerun, (list, tuple)):
        if len(logged) != len(rerun):
            return f"{path or 'record'}: logged {len(logged)} entries, re-run {len(rerun)}"
        for i, (a, b) in enumerate(zip(logged, rerun, strict=True)):
            d = first_difference(a, b, f"{path}[{i}]")
            if d is not None:
                return d
        return None
    if logged != rerun:
        return f"{path or 'record'}: logged {logged!r}, re-run {rerun!r}"
    return None
