"""The mission log: one MCAP file per run (default ``runs/<id>/gcs.mcap``), written with
foxglove-sdk and read back with the ``mcap`` package.

The log holds every controller input and output (so ``outrider replay --verify`` can re-run the
controller and check that it decides the same), belief snapshots, and what Foxglove needs to
show the mission in its Map and 3D panels. Topics:

==========================  ==========================  ==========  =========================
topic                       schema (schema encoding)    encoding    what
==========================  ==========================  ==========  =========================
/controller/input           outrider.ControllerInput    json        the input record of each
                            (jsonschema)                            controller step
                                                                    (gcs.records.encode_input)
/controller/output          outrider.ControllerOutput   json        its output record
                            (jsonschema)                            (gcs.records.encode_output)
/vehicles/<name>/fix        foxglove.LocationFix        protobuf    position (WGS84), altitude,
                            (protobuf)                              compass heading
/ugv/route, /<uav>/plan,    foxglove.GeoJSON            protobuf    routes, UAV plans, flown
/<name>/track, /threats     (protobuf)                              tracks, threat zones (lon/lat)
/belief/<layer>             foxglove.Grid (protobuf)    protobuf    one belief layer, float32
                                                                    field ``value``, frame
                                                                    ``mission`` (below)
/belief/snapshot            outrider.BeliefSnapshot     npz         every layer of one
                            (npz)                                   :meth:`MissionLog.layers`
                                                                    call, compressed (below)
/gcs/events                 outrider.Event (jsonschema) json        ``{now_s, kind, data}``
/gcs/summary                outrider.Summary            json        once, at the end
                            (jsonschema)
/gcs/status                 outrider.Status             json        coverage, exposure
                            (jsonschema)                            estimate, replans, threats,
                                                                    per-vehicle mode and link
                                                                    quality (every second)
/gcs/log                    foxglove.Log (protobuf)     protobuf    each event as a log line
                                                                    (Foxglove's Log panel)
/operator/no_go             foxglove.GeoJSON            protobuf    the operator's no-go areas
/mavlink/<link>/<rx|tx>     mavlink.Frame (mavlink)     mavlink     one raw MAVLink frame per
                                                                    message, signature stripped
==========================  ==========================  ==========  =========================

Times: a message's log time (ns since the Unix epoch) is ``unix_epoch_s + now_s`` (mission
time); the epoch is the ``unix_epoch_ns`` key of the mission metadata, so
``now_s = (log_time - unix_epoch_ns) / 1e9``.

Metadata record ``outrider.mission``: ``mission_text``, ``mission_source``,
``outrider_version``, ``record_version`` (:data:`gcs.records.RECORD_VERSION`),
``log_version`` (:data:`LOG_VERSION`), ``grid`` (JSON: rows, cols, cell_size_m, crs,
origin_x_m, origin_y_m -- a :class:`planners.grid.Grid`), ``vehicles`` (JSON list of
``[name, type]`` in controller order), ``unix_epoch_ns``, ``frame`` (what frame ``mission``
is), plus the caller's ``meta``. The mission file is also attached (attachment named after the
file). Metadata ``outrider.summary`` holds the summary record (JSON in key ``summary``).

Frame ``mission`` (the Grid layers): east-north-up metres whose origin is the south-west
corner of the grid, i.e. UTM ``(origin_x_m, origin_y_m - rows * cell_size_m)`` of the grid's
CRS. Foxglove Grid rows run along +y (north) from the pose origin, our grids' row 0 is the
northern edge: the rows are stored flipped (Grid row ``k`` is our row ``rows - 1 - k``).

Snapshot format (``/belief/snapshot``, message encoding ``npz``): the bytes of
:func:`numpy.savez_compressed` (a zip of deflated ``.npy`` members) holding each layer as a
float32 array in our orientation (row 0 north) under its name, and the mission time as the
float64 scalar ``_now_s``; read with ``numpy.load(io.BytesIO(data), allow_pickle=False)``.

MAVLink frames (``/mavlink/...``): the wire bytes of one frame. MAVLink 2 frames that were
signed are stored unsigned: the 13-byte signature removed, the signed flag cleared and the CRC
recomputed (with the message's CRC_EXTRA from the project dialect), so each stored frame is a
valid unsigned frame any MAVLink parser reads; MAVLink 1 and unsigned frames are stored as
they came.

``<link>`` is the link's endpoint as the fleet names it (``tcp:127.0.0.1:5760``), characters
other than ``A-Z a-z 0-9 _ . : -`` replaced by ``_``.

Grid layers larger than 256 cells a side are shown in blocks (:func:`display_grid`: block
means, the block's first cell for ``ownership``); the snapshot keeps every cell. Both are made
on a thread from copies of the layers and written when ready, at the latest mission time logged
by then (a Grid's ``timestamp`` is the layers' own time, as is the snapshot's ``_now_s``).

Size (measured: ``outrider demo`` on the default mission, 500 x 500 grid, 3 UAVs, 1079 s of
mission, steps every ~0.5 s, fixes at 1 Hz, 4 layers every 30 s, flushed every second): 60 MB
on disk, 3.3 MB per mission minute. Uncompressed: Grids 36 MB, snapshots 30 MB, MAVLink frames
21 MB (309k frames), controller inputs 15 MB (observed log-rate windows as int16 thousandths),
outputs 1.3 MB. A flush costs about 0.3 ms.

Crash safety: a daemon thread calls the writer's ``flush()`` (which ends the current chunk and
writes it to the file) at least every ``flush_period_s`` of wall time, so after a ``kill -9``
everything logged before the last flush reads back (:func:`read_log` says ``truncated``).

Segments: a GCS resumed after a crash (``outrider gcs --resume``, :mod:`gcs.live.resume`)
writes the mission on in ``gcs.1.mcap`` (then ``gcs.2.mcap``, ...) beside ``gcs.mcap``, with
the same epoch and mission metadata plus ``segment`` and ``resumes``; :func:`read_log` of the
first file reads them all as one mission.

Storage faults (a full disk, a quota or file-size limit, a read-only remount, the file
deleted under the GCS): the mission never waits on the log. The first failed write ends the
file where it stands (what was flushed before reads back, :func:`read_log` says
``truncated``) and puts the log in a fault state (:attr:`MissionLog.fault`, one error on the
``outrider`` logger). While it lasts, the controller's steps (what ``replay --verify`` and
``--resume`` need) are kept in memory (up to ``backlog_bytes``); everything else is counted
and dropped (``records_dropped``); the live Foxglove server, on the same context, keeps
serving. Every ``retry_period_s`` the log tries to go on in the next segment file
(``gcs.1.mcap``, ...: the mission's metadata again, then the kept steps with their own times),
so the record reads back as one mission with a gap in positions and layers only. A segment
that could not be started is removed (never a half-written file a reader trips on). A log
file deleted under the GCS is noticed within a flush period: on Linux its content is copied
back from the still-open file, then the log goes on in the next segment. ``faults`` lists
every fault and how it ended.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib.metadata
import io
import json
import logging
import math
import os
import re
import struct
import threading
import weakref
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType, ModuleType
from typing import Any, NamedTuple

import foxglove
import numpy as np
from foxglove.channels import GeoJsonChannel, GridChannel, LocationFixChannel, LogChannel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    GeoJson,
    LocationFix,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Pose,
    Quaternion,
    Timestamp,
    Vector2,
    Vector3,
)
from foxglove.messages import Grid as FoxgloveGrid
from numpy.typing import NDArray

from gcs.clock import WallClock
from gcs.observe.raster import block_means
from gcs.records import RECORD_VERSION
from gcs.wire.frame import HEADER_V2, IFLAG_SIGNED, SIGNATURE_LEN, STX_V2
from planners.errors import OutriderError, ValidationError
from planners.grid import Grid

__all__ = [
    "LOG_VERSION",
    "Fix",
    "LogFileError",
    "MissionLog",
    "MissionLogData",
    "SegmentInfo",
    "TopicInfo",
    "compass_heading_rad",
    "feature_collection",
    "geojson_circle",
    "geojson_line",
    "next_segment_path",
    "outrider_version",
    "read_log",
    "segment_paths",
    "strip_signature",
]

log = logging.getLogger(__name__)

LOG_VERSION = 1
MCAP_MAGIC = b"\x89MCAP0\r\n"
FRAME = "mission"
MISSION_METADATA = "outrider.mission"
SUMMARY_METADATA = "outrider.summary"
INPUT_TOPIC = "/controller/input"
OUTPUT_TOPIC = "/controller/output"
SNAPSHOT_TOPIC = "/belief/snapshot"
EVENTS_TOPIC = "/gcs/events"
SUMMARY_TOPIC = "/gcs/summary"
STATUS_TOPIC = "/gcs/status"
LOG_TOPIC = "/gcs/log"
_NOW_KEY = "_now_s"
# the layers made off the caller's thread: (name, display grid, block factor) per layer, and
# the compressed snapshot (MissionLog.layers)
_Layers = tuple[list[tuple[str, "NDArray[np.float32]", int]], bytes]
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")
_TOPIC = re.compile(r"^(/[A-Za-z0-9_.:\-]+)+$")
_LINK_UNSAFE = re.compile(r"[^A-Za-z0-9_.:\-]")
_NO_META: Mapping[str, str] = MappingProxyType({})


# foxglove's MCAP sink reports a failed write as one warning per message logged after it
# ("error logging message: McapError(...)") on this logger; a MissionLog says it once, in its own
# words (MissionLog.fault), and stops the flood: the filter drops those lines and wakes every
# open log to look at its file now
_SINK_LOGGER = "foxglove.log_sink_set"
_OPEN_LOGS: weakref.WeakSet[MissionLog] = weakref.WeakSet()


class _SinkErrorFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        if "McapError" not in msg:
            return True
        for mlog in list(_OPEN_LOGS):
            mlog._suspect(msg)
        return False


logging.getLogger(_SINK_LOGGER).addFilter(_SinkErrorFilter())


_OS_MESSAGE = re.compile(r'message: "([^"]+)"')  # foxglove's Io(Os { ..., message: "..." })
_OS_ERROR = re.compile(r"error: ([^(){}]+?) \(os error \d+\)")  # its Io(Custom { error: ... })


def storage_problem(exc: BaseException | str, folder: Path | None = None) -> str:
    """A write error in the words an operator acts on (the disk is full, ...), with the
    system's own text after it. foxglove's errors often say only "I/O error": then the state
    of ``folder``'s file system says which (full, read-only, not writable)."""
    text = str(exc)
    m = _OS_MESSAGE.search(text) or _OS_ERROR.search(text)
    if m is not None:
        text = m.group(1)
    low = text.lower()
    for needle, words in (
        ("no space left", "the disk is full"),
        ("storagefull", "the disk is full"),
        ("quota", "the disk quota is exceeded"),
        ("file too large", "the file size limit is reached"),
        ("filetoolarge", "the file size limit is reached"),
        ("read-only file system", "the file system is read-only"),
        ("readonlyfilesystem", "the file system is read-only"),
        ("permission denied", "permission denied"),
    ):
        if needle in low:
            return f"{words} ({text})"
    if folder is not None:
        try:
            st = os.statvfs(folder)
        except OSError:
            return text
        if st.f_flag & os.ST_RDONLY:
            return f"the file system is read-only ({text})"
        if st.f_bavail * st.f_frsize < (256 << 10):
            return f"the disk is full ({text})"
    return text


def _close_quietly(writer: Any) -> None:
    """Close a foxglove MCAP writer whose file already failed (closing raises that failure
    again): it leaves the context, so nothing more is written or warned about."""
    try:
        writer.close()
    except Exception:
        pass


class LogFileError(OutriderError, ValueError):
    """A mission log that cannot be written or read; the message names the file and problem."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


# ---- JSON schemas of the JSON channels ---------------------------------------------------------

_NUM = {"type": "number"}
_XY = {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2}
_XYZ = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_ARRAY = {
    "type": "object",
    "description": "float64 little-endian array, base64",
    "properties": {
        "shape": {"type": "array", "items": {"type": "integer"}},
        "f8": {"type": "string"},
    },
}
_THREAT = {
    "type": "object",
    "properties": {
        "threat_id": {"type": "integer"},
        "x_m": _NUM,
        "y_m": _NUM,
        "radius_m": _NUM,
        "multiplier": _NUM,
    },
}
INPUT_SCHEMA: dict[str, Any] = {
    "title": "outrider.ControllerInput",
    "description": "MissionController.step(now_s, telemetry, observations) (gcs/records.py)",
    "type": "object",
    "properties": {
        "now_s": {**_NUM, "description": "mission time [s]"},
        "telemetry": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "vehicle": {"type": "integer", "description": "0 the UGV, 1..N the UAVs"},
                    "x_m": _NUM,
                    "y_m": _NUM,
                    "yaw_rad": _NUM,
                    "alt_m": _NUM,
                    "odometer_m": _NUM,
                    "active": {"type": "boolean"},
                    "waypoint_index": {"type": ["integer", "null"]},
                },
            },
        },
        "observations": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "uav": {"type": "integer"},
                    "x_m": _NUM,
                    "y_m": _NUM,
                    "radius_m": _NUM,
                    "mu_obs": {"anyOf": [_ARRAY, {"type": "null"}]},
                    "threats": {"type": "array", "items": _THREAT},
                },
            },
        },
        "operator": {
            "type": "array",
            "description": "operator inputs of the step (record version 2)",
            "items": {
                "type": "object",
                "properties": {"kind": {"type": "string"}, "input_id": {"type": "integer"}},
                "required": ["kind", "input_id"],
            },
        },
    },
    "required": ["now_s", "telemetry", "observations"],
}
OUTPUT_SCHEMA: dict[str, Any] = {
    "title": "outrider.ControllerOutput",
    "description": "what one MissionController step decided (gcs/records.py)",
    "type": "object",
    "properties": {
        "now_s": _NUM,
        "ugv": {
            "anyOf": [
                {
                    "type": "object",
                    "properties": {
                        "version": {"type": "integer"},
                        "waypoints_xy": {"type": "array", "items": _XY},
                    },
                },
                {"type": "null"},
            ]
        },
        "uavs": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "uav": {"type": "integer"},
                    "version": {"type": "integer"},
                    "waypoints_xyz": {"type": "array", "items": _XYZ},
                },
            },
        },
        "replanned": {"type": "boolean"},
        "new_threats": {"type": "array", "items": {"type": "integer"}},
        "operator": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "input_id": {"type": "integer"},
                    "kind": {"type": "string"},
                    "applied": {"type": "boolean"},
                    "detail": {"type": "string"},
                },
            },
        },
        "ended": {"type": "boolean"},
    },
    "required": ["now_s", "ugv", "uavs", "replanned", "new_threats"],
}
EVENT_SCHEMA: dict[str, Any] = {
    "title": "outrider.Event",
    "type": "object",
    "properties": {"now_s": _NUM, "kind": {"type": "string"}, "data": {"type": "object"}},
    "required": ["now_s", "kind", "data"],
}
SUMMARY_SCHEMA: dict[str, Any] = {
    "title": "outrider.Summary",
    "description": "the GCS's summary of the mission (written once, at the end)",
    "type": "object",
}
STATUS_SCHEMA: dict[str, Any] = {
    "title": "outrider.Status",
    "description": "the GCS's state once a second of mission time (gcs/live/loop.py)",
    "type": "object",
    "properties": {
        "now_s": _NUM,
        "coverage": {**_NUM, "description": "share of the grid observed"},
        "estimated_exposure": {**_NUM, "description": "the UGV's exposure, as believed"},
        "steps": {"type": "integer"},
        "replans": {"type": "integer"},
        "threats": {"type": "integer", "description": "threat zones known"},
        "operator_inputs": {"type": "integer"},
        "step_ms_max": {**_NUM, "description": "the longest controller step since the last"},
        "unix_s": {**_NUM, "description": "Unix time (the GCS's wall clock) of the record"},
        "goal_distance_m": {"type": ["number", "null"], "description": "UGV to its goal"},
        "vehicles": {
            "type": "object",
            "additionalProperties": {
                "type": "object",
                "properties": {
                    "mode": {"type": "string"},
                    "armed": {"type": "boolean"},
                    "link_up": {"type": "boolean"},
                    "rx_percent": {"type": ["number", "null"]},
                    "rx_refused": {"type": "integer", "description": "frames refused, total"},
                    "rx_garbage_bytes": {"type": "integer"},
                    "mission_index": {"type": ["integer", "null"]},
                    "held": {"type": "boolean"},
                },
            },
        },
    },
    "required": ["now_s", "coverage", "vehicles"],
}
SNAPSHOT_SCHEMA = foxglove.Schema(
    name="outrider.BeliefSnapshot",
    encoding="npz",
    data=(
        b"numpy.savez_compressed bytes: each belief layer a float32 array of the grid's shape "
        b"(row 0 north) under its name; the mission time [s] as float64 scalar '_now_s'"
    ),
)
FRAME_SCHEMA = foxglove.Schema(
    name="mavlink.Frame",
    encoding="mavlink",
    data=(
        b"one MAVLink 1 or 2 wire frame; MAVLink 2 signatures stripped (flag cleared, CRC "
        b"recomputed); dialect: common.xml + Outrider's outrider.xml"
    ),
)


# ---- small helpers ------------------------------------------------------------------------------


def compass_heading_rad(yaw_rad: float) -> float:
    """The compass heading (clockwise from north, [0, 2 pi)) of a world yaw (counter-clockwise
    from east, the convention of :mod:`sim.vehicles` and the controller's telemetry)."""
    return (math.pi / 2.0 - yaw_rad) % (2.0 * math.pi)


def geojson_line(grid: Grid, xy: Iterable[Sequence[float]], **properties: Any) -> dict[str, Any]:
    """A GeoJSON LineString feature (lon/lat degrees) through world points ``(x, y)``."""
    pts = np.asarray([(float(p[0]), float(p[1])) for p in xy], dtype=np.float64).reshape(-1, 2)
    lat, lon = grid.world_to_latlon(pts[:, 0], pts[:, 1])
    coords = [
        [float(a), float(b)] for a, b in zip(np.atleast_1d(lon), np.atleast_1d(lat), strict=True)
    ]
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": coords},
        "properties": dict(properties),
    }


def geojson_circle(
    grid: Grid, x_m: float, y_m: float, radius_m: float, *, n: int = 36, **properties: Any
) -> dict[str, Any]:
    """A GeoJSON Polygon feature approximating the disc of ``radius_m`` around world (x, y)."""
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    lat, lon = grid.world_to_latlon(x_m + radius_m * np.cos(a), y_m + radius_m * np.sin(a))
    ring = [[float(b), float(c)] for b, c in zip(lon, lat, strict=True)]
    ring[-1] = ring[0]
    return {
        "type": "Feature",
        "geometry": {"type": "Polygon", "coordinates": [ring]},
        "properties": dict(properties),
    }


def feature_collection(features: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": [dict(f) for f in features]}


def _jsonable(x: Any) -> Any:
    """Plain JSON values of event/summary data: enums, dataclasses, numpy values, paths and
    tuples are converted; non-finite floats become None."""
    if isinstance(x, bool) or x is None or isinstance(x, str | int):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, enum.Enum):
        return _jsonable(x.value)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    if isinstance(x, list | tuple | set | frozenset):
        return [_jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, bytes):
        return x.hex()
    return str(x)


def _dumps(record: Any) -> bytes:
    return json.dumps(record, allow_nan=False, separators=(",", ":")).encode("utf-8")


def _timestamp(ns: int) -> Timestamp:
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _load_dialect() -> ModuleType:
    from gcs.wire.framing import load_dialect  # heavy: the generated outrider dialect (~0.4 s)

    return load_dialect()


def strip_signature(frame: bytes, dialect: ModuleType | None = None) -> bytes | None:
    """``frame`` as it is stored: a signed MAVLink 2 frame without its signature (flag cleared,
    CRC recomputed with the message's CRC_EXTRA), anything else unchanged. None for a signed
    frame that cannot be made a valid unsigned one (too short, or a message id the dialect
    does not know: its CRC_EXTRA is unknown)."""
    from pymavlink.generator.mavcrc import x25crc

    frame = bytes(frame)
    if len(frame) < 3 or frame[0] != STX_V2 or not frame[2] & IFLAG_SIGNED:
        return frame
    if len(frame) < HEADER_V2:
        return None
    length = frame[1]
    end = HEADER_V2 + length
    if len(frame) != end + 2 + SIGNATURE_LEN:
        return None
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    cls = (dialect or _load_dialect()).mavlink_map.get(msgid)
    if cls is None:
        return None
    head = bytearray(frame[:end])
    head[2] &= ~IFLAG_SIGNED & 0xFF
    crc = x25crc(bytes(head[1:]))
    crc.accumulate(bytes([cls.crc_extra]))
    return bytes(head) + struct.pack("<H", crc.crc)


# ---- writing ------------------------------------------------------------------------------------


class MissionLog:
    """Writes one mission's MCAP log (module docstring: topics, formats, crash safety).

    ``vehicles`` are ``(name, type)`` in controller order (index 0 the UGV, then the UAVs).
    ``unix_epoch_s`` is the Unix time of mission time 0 (log times are ``unix_epoch_s +
    now_s``). Every method but :meth:`mavlink_frame` raises :class:`LogFileError` once the log
    is closed; :meth:`mavlink_frame` (called from the link's I/O thread, which may outlive the
    log) drops frames then. Thread-safe.
    """

    def __init__(
        self,
        path: Path,
        *,
        mission_text: str,
        mission_source: str,
        grid: Grid,
        vehicles: Sequence[tuple[str, str]],
        meta: Mapping[str, str] = _NO_META,
        unix_epoch_s: float,
        unix_epoch_ns: int | None = None,
        flush_period_s: float = 1.0,
        retry_period_s: float = 10.0,
        backlog_bytes: int = 256 << 20,
    ) -> None:
        """``unix_epoch_ns``: the epoch exactly (a resumed mission's next segment keeps its
        first segment's), instead of ``unix_epoch_s``. ``retry_period_s`` and
        ``backlog_bytes``: storage faults (module docstring)."""
        self.path = Path(path)
        if not (math.isfinite(flush_period_s) and flush_period_s > 0):
            raise ValidationError(f"flush_period_s must be > 0, got {flush_period_s}")
        if not (math.isfinite(retry_period_s) and retry_period_s > 0):
            raise ValidationError(f"retry_period_s must be > 0, got {retry_period_s}")
        if backlog_bytes < 0:
            raise ValidationError(f"backlog_bytes must be >= 0, got {backlog_bytes}")
        if not math.isfinite(unix_epoch_s):
            raise ValidationError(f"unix_epoch_s must be finite, got {unix_epoch_s}")
        names = [str(n) for n, _ in vehicles]
        for n in names:
            if not _NAME.match(n):
                raise ValidationError(f"vehicle name {n!r} cannot name a log topic")
        if len(set(names)) != len(names):
            raise ValidationError(f"vehicle names must be unique: {names}")
        ours = {
            "mission_text", "mission_source", "outrider_version", "record_version",
            "log_version", "grid", "vehicles", "unix_epoch_ns", "frame",
        }  # fmt: skip
        clash = sorted(ours & set(meta))
        if clash:
            raise ValidationError(f"meta keys {clash} are reserved by the mission log")
        if self.path.exists():
            raise LogFileError(self.path, "already exists; a mission log is never overwritten")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise LogFileError(
                self.path, f"cannot create its folder ({storage_problem(exc)})"
            ) from None
        self.grid = grid
        self.vehicles = tuple((str(n), str(t)) for n, t in vehicles)
        self.epoch_ns = (
            int(unix_epoch_ns) if unix_epoch_ns is not None else int(round(unix_epoch_s * 1e9))
        )
        self.flush_period_s = float(flush_period_s)
        self.retry_period_s = float(retry_period_s)
        self.backlog_bytes = int(backlog_bytes)
        self._ctx = foxglove.Context()
        self._lock = threading.RLock()
        self._closed = False
        self._channels: dict[str, Any] = {}
        self._dialect = _load_dialect()
        self.frames_stored = 0
        self.frames_dropped = 0  # signed frames that could not be stripped
        self.flush_count = 0
        self.flush_wall_s = 0.0  # total wall time spent in flush()
        self._wall = WallClock()
        self._last_flush = self._wall.now()
        self._summary_written = False
        # storage faults (module docstring)
        self.current_path = self.path  # the file being written (a segment after a fault)
        self._ident: tuple[int, int] | None = None  # (st_dev, st_ino) of current_path
        self._fault: dict[str, Any] | None = None  # the fault now, None while writing
        self.faults: list[dict[str, Any]] = []  # every fault, and how it ended
        self._backlog: list[tuple[int, bytes, bytes]] = []  # steps kept during a fault
        self._backlog_size = 0
        self._pending_summary: bytes | None = None
        # the summary written into the current file but not yet flushed: a failed flush or
        # close puts it back as pending, for the next segment
        self._unflushed_summary: bytes | None = None
        self._retry_at = 0.0
        self._suspected = False
        self._last_now_s: float | None = None
        self.records_dropped = 0  # records other than steps lost to faults
        self.steps_lost = 0  # steps lost: beyond backlog_bytes, or never written by close()
        self._dropped_at_fault = 0
        self._sink_error: str | None = None  # foxglove's last word on a failed write
        self._unflushed: list[tuple[int, bytes, bytes]] = []  # steps since the last flush
        self._kick = threading.Event()
        # a layer snapshot being compressed (its thread, and the box its bytes go into)
        self._snapshot_job: tuple[threading.Thread, int, list[_Layers]] | None = None
        mission = {
            "mission_text": mission_text,
            "mission_source": mission_source,
            "outrider_version": outrider_version(),
            "record_version": str(RECORD_VERSION),
            "log_version": str(LOG_VERSION),
            "grid": json.dumps(grid.as_dict()),
            "vehicles": json.dumps([list(v) for v in self.vehicles]),
            "unix_epoch_ns": str(self.epoch_ns),
            "frame": (
                f"{FRAME}: east-north-up metres, origin at the grid's south-west corner "
                f"({grid.origin_x_m!r}, {grid.origin_y_m - grid.height_m!r}) of {grid.crs}"
            ),
            **{str(k): str(v) for k, v in meta.items()},
        }
        self._mission_meta = mission
        # the mission's first file (a resumed GCS writes gcs.1.mcap, which resumes gcs.mcap)
        self._first = self.path.with_name(str(meta["resumes"])) if "resumes" in meta else self.path
        self._attachment = (Path(mission_source).name or "mission.toml", mission_text)
        self._input = foxglove.Channel(INPUT_TOPIC, schema=INPUT_SCHEMA, context=self._ctx)
        self._output = foxglove.Channel(OUTPUT_TOPIC, schema=OUTPUT_SCHEMA, context=self._ctx)
        try:
            self._writer: Any = self._start_file(self.path)
        except Exception as exc:  # foxglove raises its own FoxgloveError (an OSError inside)
            self._discard(self.path)
            raise LogFileError(self.path, f"cannot be written ({storage_problem(exc)})") from None
        _OPEN_LOGS.add(self)
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="mission-log", daemon=True)
        self._flusher.start()

    # ---- lifecycle -------------------------------------------------------------------------
    def __enter__(self) -> MissionLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def _flush_loop(self) -> None:
        while True:
            with self._lock:
                wait = self._last_flush + self.flush_period_s - self._wall.now()
                if self._writer is None:
                    wait = min(wait, self._retry_at - self._wall.now())
            self._kick.wait(max(0.0, wait))
            self._kick.clear()
            if self._stop.is_set():
                return
            with self._lock:
                if self._closed:
                    return
                try:
                    self._tend()
                except Exception:  # never let the flusher die: the log keeps being tended
                    log.exception("%s: the log's flusher failed", self.current_path)

    def _tend(self) -> None:
        """The flusher's round (lock held): notice a deleted file, flush when due, go on in a
        new segment when a fault's retry is due."""
        self._write_snapshot()  # a layer snapshot that is ready
        now = self._wall.now()
        if self._writer is not None and not self._same_file():
            self._file_gone()
        if self._writer is None:
            if now >= self._retry_at:
                self._reopen()
            return
        if self._suspected or now - self._last_flush >= self.flush_period_s - 1e-3:
            self._suspected = False
            self.flush()

    def _suspect(self, message: str) -> None:
        """foxglove reported a failed write (``_SinkErrorFilter``): flush now, which raises it."""
        if self._sink_error is None:  # the first says why; those after, that it failed before
            self._sink_error = message.removeprefix("error logging message: ")
        self._suspected = True
        self._kick.set()

    def flush(self) -> None:
        """End the current chunk and write it to the file (the daemon thread does this every
        ``flush_period_s``; call it to make sure something is on disk now). A failed write
        puts the log in its fault state (module docstring); it never raises for that."""
        with self._lock:
            if self._closed or self._writer is None:
                return
            t0 = self._wall.now()
            try:
                self._writer.flush()
            except Exception as exc:
                self._enter_fault(self._problem(exc))
                return
            self._unflushed.clear()
            self._unflushed_summary = None
            t1 = self._wall.now()
            self.flush_wall_s += t1 - t0
            self.flush_count += 1
            self._last_flush = t1

    def close(self) -> None:
        """Finish the file (summary section and footer). Idempotent. A log in a fault state
        tries once more to write what it kept; what it cannot write is counted in
        ``steps_lost`` and said on the ``outrider`` logger."""
        with self._lock:
            if self._closed:
                return
            self._stop.set()
            self._kick.set()
        if self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5.0)
        with self._lock:
            self._write_snapshot(wait=True)  # the last layer snapshot, if one is being made
            if self._writer is not None and not self._same_file():
                self._file_gone()  # deleted at the last moment: copied back, go on
            # closing writes the file's index section (and what is unflushed): when that meets
            # the limit, the steps and the summary it held go on in a next segment
            for _ in range(3):
                if self._writer is None and (self._backlog or self._pending_summary is not None):
                    self._reopen()
                if self._writer is None:
                    break
                try:
                    self._writer.close()
                except Exception as exc:
                    self._enter_fault(self._problem(exc))
                    continue
                self._writer = None
                self._unflushed_summary = None
                break
            self._closed = True
            _OPEN_LOGS.discard(self)
            fault, self._fault = self._fault, None
            if fault is not None:
                lost = len(self._backlog)
                self.steps_lost += lost
                fault["ended"] = "the GCS stopped before the log could be written again"
                fault["steps_lost"] = lost
                fault["records_dropped"] = self.records_dropped - self._dropped_at_fault
                log.error(
                    "%s: the mission log could not be written again before the end: "
                    "%d controller steps%s and %d other records since t=%s are lost",
                    self.current_path,
                    lost,
                    " and the summary" if self._pending_summary is not None else "",
                    fault["records_dropped"],
                    fault.get("since_s"),
                )
                self._backlog.clear()

    # ---- storage faults (module docstring) -------------------------------------------------
    @property
    def fault(self) -> str | None:
        """What keeps the log from being written now (one sentence), or None."""
        with self._lock:
            return None if self._fault is None else str(self._fault["problem"])

    def _start_file(self, path: Path) -> Any:
        """Open ``path`` as a file of this mission (its metadata and the mission file first),
        flushed; the writer. Raises what the file system raised."""
        writer = foxglove.open_mcap(
            path,
            context=self._ctx,
            writer_options=MCAPWriteOptions(
                compression=MCAPCompression.Zstd,
                profile="",
                compression_threads=0,
            ),
        )
        try:
            meta = dict(self._mission_meta)
            if path != self.path:  # a segment begun after a storage fault
                meta["segment"] = path.stem[len(self._first.stem) + 1 :]
                meta["resumes"] = self._first.name
                meta["after"] = "storage fault"
            writer.write_metadata(MISSION_METADATA, meta)
            name, text = self._attachment
            writer.attach(
                log_time=self.epoch_ns,
                create_time=self.epoch_ns,
                name=name,
                media_type="application/toml",
                data=text.encode("utf-8"),
            )
            writer.flush()
            st = os.stat(path)
        except BaseException:
            _close_quietly(writer)
            raise
        self.current_path = Path(path)
        self._ident = (st.st_dev, st.st_ino)
        self._last_flush = self._wall.now()
        return writer

    def _problem(self, exc: BaseException) -> str:
        problem = storage_problem(self._sink_error or exc, self.current_path.parent)
        if problem.startswith("the ") or problem == "permission denied":
            return problem
        try:  # foxglove says only "I/O error": a file size limit (ulimit -f) says nothing else
            import resource

            soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
            size = os.path.getsize(self.current_path)
        except (ImportError, OSError, ValueError):
            return problem
        if soft != resource.RLIM_INFINITY and size + (8 << 20) >= soft:
            return f"the file size limit is reached (ulimit -f: {soft} bytes; {problem})"
        return problem

    @staticmethod
    def _discard(path: Path) -> None:
        try:
            path.unlink()
        except OSError:
            pass

    def _same_file(self) -> bool:
        try:
            st = os.stat(self.current_path)
        except OSError:
            return False
        return (st.st_dev, st.st_ino) == self._ident

    def _enter_fault(self, problem: str, *, said: bool = False) -> None:
        """Stop writing the current file (lock held); keep steps, count the rest."""
        w, self._writer = self._writer, None
        if w is not None:
            _close_quietly(w)  # detaches the sink from the context: no more writes, no warnings
            # the steps written since the last good flush may not be on disk: keep them (a
            # reader skips those a later segment repeats, read_log)
            self._backlog[:0] = self._unflushed
            self._backlog_size += sum(len(a) + len(b) for _, a, b in self._unflushed)
            self._unflushed = []
            if self._unflushed_summary is not None:
                self._pending_summary, self._unflushed_summary = self._unflushed_summary, None
                self._summary_written = False
        self._sink_error = None
        self._suspected = False  # what foxglove said was about the file just left
        self._retry_at = self._wall.now() + self.retry_period_s
        if self._fault is not None:
            return
        self._fault = {
            "problem": problem,
            "file": str(self.current_path),
            "since_s": self._last_now_s,
        }
        self._dropped_at_fault = self.records_dropped
        self.faults.append(self._fault)
        if not said:
            log.error(
                "%s: the mission log cannot be written: %s. The mission goes on; its steps are "
                "kept in memory and the log goes on in the next segment when it can be written "
                "(tried every %g s)",
                self.current_path,
                problem,
                self.retry_period_s,
            )

    def _file_gone(self) -> None:
        """The file being written is no longer at its path (lock held): copy its content back
        from the still-open file where the system allows, then go on in the next segment."""
        path = self.current_path
        restored = False
        if self._writer is not None:
            try:
                self._writer.flush()
            except Exception:
                pass
            restored = self._restore_deleted(path)
        what = (
            "was deleted under the GCS; its content up to now was copied back from the "
            "still-open file"
            if restored
            else "was deleted or replaced under the GCS; what it held is lost"
        )
        log.error("%s %s, and the log goes on in the next segment", path, what)
        self._enter_fault(f"{path.name} {what}", said=True)
        self._reopen()

    def _restore_deleted(self, path: Path) -> bool:
        """Copy the deleted ``path`` back from this process's open descriptor of it (Linux's
        /proc/self/fd); False where that is not possible (or the path is taken again)."""
        if self._ident is None or path.exists():
            return False
        fd_dir = Path("/proc/self/fd")
        try:
            fds = list(fd_dir.iterdir())
        except OSError:
            return False
        for fd in fds:
            try:
                st = os.stat(fd)
            except OSError:
                continue
            if (st.st_dev, st.st_ino) != self._ident:
                continue
            tmp = path.with_name(f".{path.name}.restore")
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                with open(fd, "rb") as src, open(tmp, "xb") as dst:
                    while chunk := src.read(1 << 20):
                        dst.write(chunk)
                    dst.flush()
                    os.fsync(dst.fileno())
                os.link(tmp, path)  # never over a file someone put there meanwhile
            except OSError as exc:
                log.warning("%s: could not be copied back from its open file: %s", path, exc)
                return False
            finally:
                self._discard(tmp)
            return True
        return False

    def _reopen(self) -> None:
        """Go on in the next segment (lock held): the kept steps first, then the summary if
        one waits. A segment that fails before all of that is written is removed."""
        self._retry_at = self._wall.now() + self.retry_period_s
        seg = next_segment_path(self._first)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            writer = self._start_file(seg)
        except Exception as exc:
            self._discard(seg)
            if self._fault is not None:
                self._fault["last_try"] = storage_problem(exc, seg.parent)
            return
        kept = len(self._backlog)
        try:
            for ns, data_in, data_out in self._backlog:
                self._input.log(data_in, log_time=ns)
                self._output.log(data_out, log_time=ns)
            if self._pending_summary is not None:
                writer.write_metadata(
                    SUMMARY_METADATA, {"summary": self._pending_summary.decode("utf-8")}
                )
            writer.flush()
            if self._suspected:  # foxglove said a write failed in there
                raise OSError("a write failed while the kept steps were written")
        except Exception as exc:
            _close_quietly(writer)
            self._discard(seg)
            self._suspected = False
            if self._fault is not None:
                self._fault["last_try"] = storage_problem(self._sink_error or exc, seg.parent)
            self._sink_error = None
            return
        self._writer = writer
        self._backlog.clear()
        self._backlog_size = 0
        if self._pending_summary is not None:
            self._pending_summary = None
            self._summary_written = True
        fault, self._fault = self._fault, None
        if fault is not None:
            fault["ended"] = f"went on in {seg.name}"
            fault["until_s"] = self._last_now_s
            fault["steps_kept"] = kept
            fault["records_dropped"] = self.records_dropped - self._dropped_at_fault
            log.warning(
                "%s: the mission log goes on in %s (%d steps kept in memory written; %d other "
                "records since t=%s lost)",
                self.path,
                seg.name,
                kept,
                fault["records_dropped"],
                fault.get("since_s"),
            )
            if self._last_now_s is not None:  # the gap, in the record itself
                self.event(
                    self._last_now_s,
                    "log_fault",
                    fault,
                    message=f"the mission log could not be written from t={fault['since_s']} "
                    f"to t={fault['until_s']}: {fault['problem']}; it goes on in {seg.name}",
                    level="error",
                )

    # ---- writing ---------------------------------------------------------------------------
    def _ns(self, now_s: float) -> int:
        if not math.isfinite(now_s):
            raise ValidationError(f"log time must be finite, got {now_s}")
        self._last_now_s = float(now_s)
        return self.epoch_ns + int(round(now_s * 1e9))

    def _open(self, *, kept: bool = False) -> None:
        """Raise once closed; count the record as dropped during a storage fault unless it
        is ``kept`` (a step)."""
        if self._closed:
            raise LogFileError(self.path, "the mission log is closed")
        if self._writer is None and not kept:
            self.records_dropped += 1

    def _channel(self, topic: str, make: Any) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = make()
        return ch

    def step(self, input_record: dict[str, Any], output_record: dict[str, Any]) -> None:
        """Log one controller step: its input and output records (:mod:`gcs.records`), both at
        the input's mission time, the input first."""
        try:
            now_s = float(input_record["now_s"])
        except (KeyError, TypeError, ValueError):
            raise ValidationError("a controller input record needs a numeric 'now_s'") from None
        data_in, data_out = _dumps(input_record), _dumps(output_record)
        with self._lock:
            self._open(kept=True)
            ns = self._ns(now_s)
            if self._writer is not None:
                self._input.log(data_in, log_time=ns)
                self._output.log(data_out, log_time=ns)
                self._unflushed.append((ns, data_in, data_out))
            elif self._backlog_size + len(data_in) + len(data_out) <= self.backlog_bytes:
                self._backlog.append((ns, data_in, data_out))
                self._backlog_size += len(data_in) + len(data_out)
            else:
                self.steps_lost += 1

    def vehicle_fix(
        self,
        now_s: float,
        name: str,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        heading_rad: float | None,
    ) -> None:
        """A vehicle's position as a foxglove.LocationFix on ``/vehicles/<name>/fix``.
        ``heading_rad`` is the compass heading, clockwise from true north (Foxglove's and
        MAVLink's convention; :func:`compass_heading_rad` converts a world yaw)."""
        if not _NAME.match(name):
            raise ValidationError(f"vehicle name {name!r} cannot name a log topic")
        with self._lock:
            self._open()
            ns = self._ns(now_s)
            topic = f"/vehicles/{name}/fix"
            ch = self._channel(topic, lambda: LocationFixChannel(topic, context=self._ctx))
            heading = None
            if heading_rad is not None and math.isfinite(heading_rad):
                heading = float(heading_rad) % (2.0 * math.pi)
            ch.log(
                LocationFix(
                    timestamp=_timestamp(ns),
                    frame_id=name,
                    latitude=float(lat_deg),
                    longitude=float(lon_deg),
                    altitude=float(alt_m),
                    heading=heading,
                ),
                log_time=ns,
            )

    def geojson(self, now_s: float, topic: str, feature_collection: Mapping[str, Any]) -> None:
        """A GeoJSON object (lon/lat degrees) as foxglove.GeoJSON on ``topic`` (``/ugv/route``,
        ``/<uav>/plan``, ``/<name>/track``, ``/threats``; see :func:`geojson_line`)."""
        reserved = ("/controller/", "/belief/", "/gcs/", "/vehicles/", "/mavlink/")
        if not _TOPIC.match(topic) or topic.startswith(reserved):
            raise ValidationError(f"{topic!r} is not a GeoJSON topic of the mission log")
        text = json.dumps(_jsonable(feature_collection), allow_nan=False)
        with self._lock:
            self._open()
            ns = self._ns(now_s)
            ch = self._channel(topic, lambda: GeoJsonChannel(topic, context=self._ctx))
            ch.log(GeoJson(geojson=text), log_time=ns)

    def layers(
        self, now_s: float, layers: Mapping[str, NDArray[Any]], *, copy: bool = True
    ) -> None:
        """Belief layers (2-D arrays of the grid's shape, e.g. ``exposure``, ``entropy``,
        ``reward``, ``ownership``): each as a foxglove.Grid on ``/belief/<name>`` and all of
        them as one compressed snapshot on ``/belief/snapshot`` (module docstring). They are
        copied (float32) before this returns; ``copy=False``: float32 arrays are taken as they
        are, and the caller does not change them afterwards."""
        g = self.grid
        arrays: dict[str, NDArray[np.float32]] = {}
        for name, a in layers.items():
            if not _NAME.match(name):
                raise ValidationError(f"layer name {name!r} must match {_NAME.pattern}")
            arr = np.asarray(a)
            if arr.shape != g.shape:
                raise ValidationError(f"layer {name!r} has shape {arr.shape}, the grid {g.shape}")
            if copy or arr.dtype != np.dtype("<f4") or not arr.flags.c_contiguous:
                arr = np.array(arr, dtype="<f4", order="C")
            arrays[name] = arr
        members: dict[str, Any] = {_NOW_KEY: np.float64(now_s), **arrays}
        with self._lock:
            self._open()
            ns = self._ns(now_s)
            # the display grids (a pass over every cell of each layer) and the full-resolution
            # snapshot (zlib: 0.7 s for the 3.2 M cells of a whole-country world) are made off
            # the caller's thread, from the copies above (both let go of the GIL), and written
            # when they are ready (:meth:`_write_snapshot`): a controller step never waits for
            # them. The Grids' own timestamp is the layers' time; all of it is logged at the
            # latest mission time logged by then, so the file's log times never go back.
            self._write_snapshot(wait=True)  # the one before, if it is still being made
            box: list[_Layers] = []
            job = threading.Thread(
                target=self._prepare_layers, args=(members, box), name="log-layers",
                daemon=True,
            )  # fmt: skip
            self._snapshot_job = (job, ns, box)
            job.start()

    def _prepare_layers(self, members: dict[str, Any], box: list[_Layers]) -> None:
        """The layers' thread: the display grids and the compressed snapshot into ``box``, then
        wake the flusher (no lock: the writer of the log may be waiting for this thread while it
        holds it)."""
        grids = [
            (name, *display_grid(a, categorical=name == "ownership"))
            for name, a in members.items()
            if name != _NOW_KEY
        ]
        buf = io.BytesIO()
        np.savez_compressed(buf, **members)
        box.append((grids, buf.getvalue()))
        self._kick.set()

    def _write_snapshot(self, *, wait: bool = False) -> None:
        """Write the layers' Grids and snapshot if they are made (lock held); ``wait``: wait for
        them."""
        if self._snapshot_job is None:
            return
        job, ns, box = self._snapshot_job
        if wait:
            job.join()
        if not box:
            return
        self._snapshot_job = None
        grids, data = box[0]
        log_ns = self._ns(self._last_now_s or 0.0)
        cell = float(self.grid.cell_size_m)
        for name, arr, factor in grids:
            topic = f"/belief/{name}"
            ch = self._channel(topic, lambda t=topic: GridChannel(t, context=self._ctx))
            ch.log(
                FoxgloveGrid(
                    timestamp=_timestamp(ns),
                    frame_id=FRAME,
                    pose=Pose(
                        position=Vector3(x=0.0, y=0.0, z=0.0),
                        orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                    column_count=arr.shape[1],
                    cell_size=Vector2(x=cell * factor, y=cell * factor),
                    row_stride=4 * arr.shape[1],
                    cell_stride=4,
                    fields=[
                        PackedElementField(
                            name="value", offset=0, type=PackedElementFieldNumericType.Float32
                        )
                    ],
                    data=arr[::-1].tobytes(),
                ),
                log_time=log_ns,
            )
        ch = self._channel(
            SNAPSHOT_TOPIC,
            lambda: foxglove.Channel(
                SNAPSHOT_TOPIC,
                schema=SNAPSHOT_SCHEMA,
                message_encoding="npz",
                context=self._ctx,
            ),
        )
        ch.log(data, log_time=log_ns)

    @property
    def context(self) -> foxglove.Context:
        """The foxglove context every channel of the log lives in: a live server started on it
        (:func:`foxglove.start_server`) serves the same channels as the file."""
        return self._ctx

    def event(
        self,
        now_s: float,
        kind: str,
        data: Mapping[str, Any] = _NO_META,
        *,
        message: str | None = None,
        level: str = "info",
    ) -> None:
        """One GCS event on ``/gcs/events`` (link lost/recovered, operator inputs, ...), and
        as a line on ``/gcs/log`` (``message``, default ``kind`` and its data; ``level`` one
        of debug, info, warning, error)."""
        record = {"now_s": float(now_s), "kind": str(kind), "data": _jsonable(dict(data))}
        payload = _dumps(record)
        levels = {"debug": LogLevel.Debug, "info": LogLevel.Info,
                  "warning": LogLevel.Warning, "error": LogLevel.Error}  # fmt: skip
        if level not in levels:
            raise ValidationError(f"log level must be one of {sorted(levels)}, got {level!r}")
        text = message or " ".join([str(kind)] + [f"{k}={v}" for k, v in record["data"].items()])
        with self._lock:
            self._open()
            ns = self._ns(now_s)
            ch = self._channel(
                EVENTS_TOPIC,
                lambda: foxglove.Channel(EVENTS_TOPIC, schema=EVENT_SCHEMA, context=self._ctx),
            )
            ch.log(payload, log_time=ns)
            line = self._channel(LOG_TOPIC, lambda: LogChannel(LOG_TOPIC, context=self._ctx))
            line.log(
                Log(
                    timestamp=_timestamp(ns),
                    level=levels[level],
                    message=text,
                    name="outrider.gcs",
                ),
                log_time=ns,
            )

    def status(self, now_s: float, record: Mapping[str, Any]) -> None:
        """The GCS's state (``outrider.Status``) on ``/gcs/status``."""
        payload = _dumps({"now_s": float(now_s), **_jsonable(dict(record))})
        with self._lock:
            self._open()
            ch = self._channel(
                STATUS_TOPIC,
                lambda: foxglove.Channel(STATUS_TOPIC, schema=STATUS_SCHEMA, context=self._ctx),
            )
            ch.log(payload, log_time=self._ns(now_s))

    def summary(self, data: Mapping[str, Any]) -> None:
        """The mission's summary, once, at the end: on ``/gcs/summary`` (at the last log time
        written, or ``data["now_s"]`` if given) and as metadata ``outrider.summary``."""
        record = _jsonable(dict(data))
        payload = _dumps(record)
        with self._lock:
            self._open()
            if self._summary_written or self._pending_summary is not None:
                raise LogFileError(self.path, "the summary was already written")
            now = record.get("now_s")
            ns = self._ns(float(now)) if isinstance(now, int | float) else self.epoch_ns
            ch = self._channel(
                SUMMARY_TOPIC,
                lambda: foxglove.Channel(SUMMARY_TOPIC, schema=SUMMARY_SCHEMA, context=self._ctx),
            )
            ch.log(payload, log_time=ns)
            if self._writer is not None:
                try:
                    self._writer.write_metadata(
                        SUMMARY_METADATA, {"summary": payload.decode("utf-8")}
                    )
                    self._summary_written = True
                    self._unflushed_summary = payload
                    return
                except Exception as exc:
                    self._enter_fault(self._problem(exc))
            self._pending_summary = payload  # written when the log goes on, or by close()

    def mavlink_frame(self, now_s: float, link: str, direction: str, frame: bytes) -> None:
        """One raw MAVLink frame on ``/mavlink/<link>/<rx|tx>`` (signature stripped; module
        docstring). Thread-safe; dropped silently once the log is closed. Fed by the fleet's
        frame tap (:data:`gcs.link.fleet.FrameTap`)."""
        if direction not in ("rx", "tx"):
            raise ValidationError(f"direction must be 'rx' or 'tx', got {direction!r}")
        stored = strip_signature(frame, self._dialect)
        with self._lock:
            if self._closed:
                return
            if stored is None:
                self.frames_dropped += 1
                return
            if self._writer is None:
                self.records_dropped += 1
            topic = f"/mavlink/{_LINK_UNSAFE.sub('_', link) or 'link'}/{direction}"
            ch = self._channel(
                topic,
                lambda: foxglove.Channel(
                    topic, schema=FRAME_SCHEMA, message_encoding="mavlink", context=self._ctx
                ),
            )
            ch.log(stored, log_time=self._ns(now_s))
            self.frames_stored += 1


def outrider_version() -> str:
    """The installed Outrider's version (``"unknown"`` when it is not installed)."""
    try:
        return importlib.metadata.version("outrider")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


# ---- reading ------------------------------------------------------------------------------------


class TopicInfo(NamedTuple):
    schema: str | None
    message_encoding: str
    messages: int


class Fix(NamedTuple):
    now_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    heading_rad: float | None


class SegmentInfo(NamedTuple):
    """One file of a mission log (:func:`read_log`): a GCS killed while writing it leaves it
    truncated, and a resumed GCS writes the next."""

    path: Path
    truncated: bool
    problem: str | None
    steps: int
    begun: str = "first"  # first | resumed (a resumed GCS) | storage fault (MissionLog)


@dataclass
class MissionLogData:
    """What :func:`read_log` read from a mission log.

    ``steps`` are the logged ``(input_record, output_record)`` pairs in order; ``snapshots``
    ``(now_s, {layer: float32 array})``; ``frames`` the stored MAVLink frames per topic
    ``(now_s, bytes)``; ``truncated`` says that the file has no footer (the writer did not
    close it: killed, or still writing) or ended inside a record, ``problem`` why reading
    stopped early (None for a complete file).
    """

    path: Path
    metadata: dict[str, str]
    mission_text: str
    mission_source: str
    outrider_version: str
    record_version: int
    grid: Grid | None
    vehicles: list[tuple[str, str]]
    unix_epoch_ns: int
    steps: list[tuple[dict[str, Any], dict[str, Any]]] = field(default_factory=list)
    snapshots: list[tuple[float, dict[str, NDArray[np.float32]]]] = field(default_factory=list)
    fixes: dict[str, list[Fix]] = field(default_factory=dict)
    geojson: dict[str, list[tuple[float, Any]]] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    status: list[dict[str, Any]] = field(default_factory=list)  # /gcs/status records
    summary: dict[str, Any] | None = None
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    frames: dict[str, list[tuple[float, bytes]]] = field(default_factory=dict)
    attachments: list[str] = field(default_factory=list)
    truncated: bool = False
    problem: str | None = None
    segments: list[SegmentInfo] = field(default_factory=list)  # the files read, in order
    damaged: list[str] = field(default_factory=list)  # corrupt chunks skipped: when, why

    def now_s(self, log_time_ns: int) -> float:
        return (log_time_ns - self.unix_epoch_ns) / 1e9


GRID_MAX_SIDE = 256


def display_grid(
    a: NDArray[np.float32], *, max_side: int = GRID_MAX_SIDE, categorical: bool = False
) -> tuple[NDArray[np.float32], int]:
    """A layer as the foxglove.Grid shows it: blocks of ``k x k`` cells averaged (the block's
    first cell for categorical layers) so that no side exceeds ``max_side``; returns the
    array and ``k``. The full layer is in the snapshot; the Grid is for the eye."""
    rows, cols = a.shape
    k = max(1, -(-max(rows, cols) // max_side))
    if k == 1:
        return a, 1
    if categorical:
        return np.ascontiguousarray(a[::k, ::k]), k
    return block_means(a, k).astype(np.float32), k


class _Protobuf:
    """Decodes protobuf messages with the schema the file carries (mcap-protobuf-support
    builds the message classes from the FileDescriptorSet foxglove-sdk stored)."""

    def __init__(self, schemas: Mapping[int, Any]) -> None:
        from mcap_protobuf.decoder import DecoderFactory

        self._factory = DecoderFactory()
        self._schemas = schemas
        self._decoders: dict[int, Any] = {}

    def decode(self, channel: Any, data: bytes) -> Any:
        dec = self._decoders.get(channel.id)
        if dec is None:
            schema = self._schemas.get(channel.schema_id)
            if schema is None:
                raise ValueError(f"no schema for {channel.topic}")
            dec = self._factory.decoder_for("protobuf", schema)
            if dec is None:
                raise ValueError(f"cannot decode {schema.name} ({schema.encoding})")
            self._decoders[channel.id] = dec
        return dec(data)


def _decode_fix(now_s: float, msg: Any) -> Fix:
    heading = float(msg.heading) if msg.HasField("heading") else None
    return Fix(now_s, float(msg.latitude), float(msg.longitude), float(msg.altitude), heading)


def _decode_snapshot(data: bytes) -> tuple[float, dict[str, NDArray[np.float32]]]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        now = float(z[_NOW_KEY])
        return now, {k: np.asarray(z[k], dtype=np.float32) for k in z.files if k != _NOW_KEY}


def _grid_from(text: str | None) -> Grid | None:
    if not text:
        return None
    return Grid.from_dict(json.loads(text))


def segment_paths(path: str | Path) -> list[Path]:
    """The files of one mission's log: ``path`` (``gcs.mcap``) and the segments a resumed GCS
    appended (``gcs.1.mcap``, ``gcs.2.mcap``, ... beside it), in order, while they exist."""
    first = Path(path)
    out = [first]
    k = 1
    while (nxt := first.with_name(f"{first.stem}.{k}{first.suffix}")).exists():
        out.append(nxt)
        k += 1
    return out


def next_segment_path(path: str | Path) -> Path:
    """Where a GCS resuming the mission logged in ``path`` writes: the first free
    ``<stem>.<k><suffix>`` after the existing segments."""
    first = Path(path)
    return first.with_name(f"{first.stem}.{len(segment_paths(first))}{first.suffix}")


def read_log(path: str | Path, *, frames: bool = True, segments: bool = True) -> MissionLogData:
    """Read a mission log, complete or truncated (a writer killed: records up to its last
    complete chunk). ``frames`` False skips collecting the MAVLink frames (only counted).

    With ``segments`` (the default), the segments a resumed GCS appended to the mission
    (:func:`segment_paths`) are read after it as one mission: steps, fixes, events, ... in
    order; ``truncated`` and ``problem`` are the last segment's, ``segments`` says each one's.
    A segment of another mission (other epoch, mission text or vehicles) is a
    :class:`LogFileError` naming it.

    Raises :class:`LogFileError` for a missing, empty or non-MCAP file, a corrupt header, or
    an MCAP file that is not an Outrider mission log.
    """
    paths = segment_paths(path) if segments else [Path(path)]
    data = _read_one(paths[0], frames=frames)
    data.segments = [SegmentInfo(data.path, data.truncated, data.problem, len(data.steps))]
    for p in paths[1:]:
        seg = _read_one(p, frames=frames)
        for what, a, b in (
            ("epoch", data.unix_epoch_ns, seg.unix_epoch_ns),
            ("mission text", data.mission_text, seg.mission_text),
            ("vehicles", data.vehicles, seg.vehicles),
        ):
            if a != b:
                raise LogFileError(p, f"is not a segment of {data.path}: its {what} differs")
        if data.steps and seg.metadata.get("after") == "storage fault":
            # a segment begun after a storage fault repeats the steps that may not have
            # reached the file before it (MissionLog): those read back already are skipped
            last = data.steps[-1][0]["now_s"]
            seg.steps = [s for s in seg.steps if s[0]["now_s"] > last]
        if data.steps and seg.steps and seg.steps[0][0]["now_s"] <= data.steps[-1][0]["now_s"]:
            raise LogFileError(
                p,
                f"its first step (t={seg.steps[0][0]['now_s']}) is not after the last step of "
                f"the segments before it (t={data.steps[-1][0]['now_s']})",
            )
        begun = "storage fault" if seg.metadata.get("after") == "storage fault" else "resumed"
        data.segments.append(SegmentInfo(p, seg.truncated, seg.problem, len(seg.steps), begun))
        data.steps += seg.steps
        data.snapshots += seg.snapshots
        data.events += seg.events
        data.status += seg.status
        data.attachments += seg.attachments
        for name, fixes in seg.fixes.items():
            data.fixes.setdefault(name, []).extend(fixes)
        for topic, items in seg.geojson.items():
            data.geojson.setdefault(topic, []).extend(items)
        for topic, fr in seg.frames.items():
            data.frames.setdefault(topic, []).extend(fr)
        for topic, info in seg.topics.items():
            old = data.topics.get(topic)
            data.topics[topic] = (
                info if old is None else old._replace(messages=old.messages + info.messages)
            )
        data.summary = seg.summary if seg.summary is not None else data.summary
        data.truncated, data.problem = seg.truncated, seg.problem
        data.damaged += [f"{p.name} {d}" for d in seg.damaged]
    return data


def _read_one(path: str | Path, *, frames: bool = True) -> MissionLogData:
    """One MCAP file of a mission log (:func:`read_log`)."""
    from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
    from mcap.records import (
        Attachment,
        Channel,
        Chunk,
        DataEnd,
        Footer,
        Header,
        Message,
        Metadata,
        Schema,
    )
    from mcap.stream_reader import StreamReader, breakup_chunk

    p = Path(path)
    try:
        f = p.open("rb")
    except FileNotFoundError:
        raise LogFileError(p, "no such file") from None
    except IsADirectoryError:
        raise LogFileError(p, "is a folder, not a mission log") from None
    except OSError as exc:
        raise LogFileError(p, f"cannot open ({exc.strerror or exc})") from None
    with f:
        head = f.read(len(MCAP_MAGIC))
        if not head:
            raise LogFileError(p, "empty file (no MCAP header)")
        if head != MCAP_MAGIC:
            raise LogFileError(p, f"not an MCAP file (starts with {head[:8]!r})")
        f.seek(0)
        schemas: dict[int, Any] = {}
        channels: dict[int, Any] = {}
        counts: dict[int, int] = {}
        metadata: dict[str, dict[str, str]] = {}
        attachments: list[str] = []
        raw: list[Message] = []
        complete = False
        problem: str | None = None
        seen_header = False
        damaged: list[tuple[int, int, str]] = []  # (start, end log time ns, why) per chunk
        # chunks are opened (and their CRCs checked) one by one: a corrupt chunk in the middle
        # of a log is skipped and said, and what comes after it is still read
        reader = StreamReader(f, emit_chunks=True, validate_crcs=False)

        def take(rec: Any) -> None:
            nonlocal complete
            if isinstance(rec, Message):
                raw.append(rec)
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
            elif isinstance(rec, Channel):
                channels.setdefault(rec.id, rec)
            elif isinstance(rec, Schema):
                schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Metadata):
                metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Attachment):
                attachments.append(rec.name)
            elif isinstance(rec, DataEnd | Footer):
                complete = complete or isinstance(rec, Footer)

        try:
            for rec in reader.records:
                if not seen_header:
                    if not isinstance(rec, Header):
                        raise LogFileError(p, "corrupt MCAP header (first record is not a Header)")
                    seen_header = True
                    continue
                if isinstance(rec, Chunk):
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except _CHUNK_ERRORS as exc:
                        why = f"{type(exc).__name__}: {exc}"
                        damaged.append((rec.message_start_time, rec.message_end_time, why))
                        continue
                    for r in inner:
                        take(r)
                else:
                    take(rec)
        except LogFileError:
            raise
        except EndOfFile:
            if not seen_header:
                raise LogFileError(p, "corrupt MCAP header (the file ends inside it)") from None
            problem = "the file ends inside a record (the writer did not finish it)"
        except RecordLengthLimitExceeded as exc:
            if not seen_header:
                raise LogFileError(p, f"corrupt MCAP header ({exc})") from None
            # the writer puts a chunk's length in when it ends the chunk: all ones until then
            problem = (
                "the last chunk was never finished (the writer stopped while writing it)"
                if "length 18446744073709551615 " in str(exc)
                else f"unreadable record after the last good one ({exc})"
            )
        except (McapError, ValueError, struct.error, KeyError, IndexError) as exc:
            if not seen_header:
                if isinstance(exc, struct.error):
                    raise LogFileError(p, "corrupt MCAP header (the file ends inside it)") from None
                raise LogFileError(p, f"corrupt MCAP header ({exc})") from None
            problem = f"unreadable record after the last good one ({type(exc).__name__}: {exc})"
    if not complete and problem is None:
        problem = "no footer (the writer did not finish the file)"
    mission = metadata.get(MISSION_METADATA)
    if mission is None:
        raise LogFileError(p, f"not an Outrider mission log (no {MISSION_METADATA!r} metadata)")
    try:
        version = int(mission.get("log_version", "1"))
    except ValueError:
        raise LogFileError(p, f"bad log_version {mission.get('log_version')!r}") from None
    if version != LOG_VERSION:
        raise LogFileError(
            p,
            f"log version {version} (written by outrider "
            f"{mission.get('outrider_version', 'unknown')}); this Outrider reads log version "
            f"{LOG_VERSION}",
        )
    try:
        grid = _grid_from(mission.get("grid"))
        vehicles = [(str(n), str(t)) for n, t in json.loads(mission.get("vehicles", "[]"))]
        epoch_ns = int(mission["unix_epoch_ns"])
        record_version = int(mission.get("record_version", "0"))
    except (KeyError, ValueError, TypeError, OutriderError) as exc:
        raise LogFileError(p, f"bad {MISSION_METADATA!r} metadata ({exc})") from None
    data = MissionLogData(
        path=p,
        metadata=mission,
        mission_text=mission.get("mission_text", ""),
        mission_source=mission.get("mission_source", ""),
        outrider_version=mission.get("outrider_version", "unknown"),
        record_version=record_version,
        grid=grid,
        vehicles=vehicles,
        unix_epoch_ns=epoch_ns,
        attachments=attachments,
        truncated=not complete,
        problem=problem,
        damaged=[
            f"{(a - epoch_ns) / 1e9:.1f}-{(b - epoch_ns) / 1e9:.1f} s: {why}"
            for a, b, why in damaged
        ],
    )
    for cid, ch in channels.items():
        schema = schemas.get(ch.schema_id)
        data.topics[ch.topic] = TopicInfo(
            None if schema is None else schema.name, ch.message_encoding, counts.get(cid, 0)
        )
    inputs: list[dict[str, Any]] = []
    outputs: list[dict[str, Any]] = []
    protobuf = _Protobuf(schemas)
    for m in raw:
        ch = channels.get(m.channel_id)
        if ch is None:
            continue
        topic = ch.topic
        now = (m.log_time - epoch_ns) / 1e9
        try:
            if topic == INPUT_TOPIC:
                inputs.append(json.loads(m.data))
            elif topic == OUTPUT_TOPIC:
                outputs.append(json.loads(m.data))
            elif topic == SNAPSHOT_TOPIC:
                data.snapshots.append(_decode_snapshot(m.data))
            elif topic == EVENTS_TOPIC:
                data.events.append(json.loads(m.data))
            elif topic == SUMMARY_TOPIC:
                data.summary = json.loads(m.data)
            elif topic == STATUS_TOPIC:
                data.status.append(json.loads(m.data))
            elif topic.startswith("/mavlink/"):
                if frames:
                    data.frames.setdefault(topic, []).append((now, bytes(m.data)))
            elif topic.startswith("/vehicles/") and topic.endswith("/fix"):
                name = topic[len("/vehicles/") : -len("/fix")]
                fix = _decode_fix(now, protobuf.decode(ch, m.data))
                data.fixes.setdefault(name, []).append(fix)
            elif ch.message_encoding == "protobuf" and _is_schema(schemas, ch, "foxglove.GeoJSON"):
                text = protobuf.decode(ch, m.data).geojson
                data.geojson.setdefault(topic, []).append((now, json.loads(text or "null")))
        except (ValueError, KeyError, OSError, EOFError) as exc:
            raise LogFileError(p, f"bad message on {topic} at t={now:.3f} s ({exc})") from None
    if data.summary is None and SUMMARY_METADATA in metadata:
        try:
            data.summary = json.loads(metadata[SUMMARY_METADATA]["summary"])
        except (KeyError, ValueError):
            pass
    # a step's input and output are paired by their time (a skipped chunk or the end of a
    # truncated file can hold one without the other)
    by_time: dict[Any, dict[str, Any]] = {}
    for o in outputs:
        if o.get("now_s") in by_time:
            raise LogFileError(p, f"two controller outputs at t={o.get('now_s')}")
        by_time[o.get("now_s")] = o
    data.steps = [(i, by_time[i.get("now_s")]) for i in inputs if i.get("now_s") in by_time]
    return data


def _chunk_errors() -> tuple[type[BaseException], ...]:
    """What opening a damaged chunk raises: a CRC mismatch, broken zstd or lz4 data, a record
    cut short inside it."""
    from mcap.exceptions import McapError

    errors: list[type[BaseException]] = [McapError, ValueError, struct.error, KeyError]
    errors += [IndexError, RuntimeError, EOFError]  # lz4 raises RuntimeError
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover - mcap needs it for zstd chunks
        pass
    return tuple(errors)


_CHUNK_ERRORS = _chunk_errors()


def _is_schema(schemas: Mapping[int, Any], channel: Any, name: str) -> bool:
    s = schemas.get(channel.schema_id)
    return s is not None and s.name == name
