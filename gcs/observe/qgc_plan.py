"""QGroundControl ``.plan`` files: a vehicle's mission items as QGC writes them, and back.

The format is QGC's JSON plan (https://docs.qgroundcontrol.com, "Plan File Format"; QGC's
``MissionController::save`` / ``SimpleMissionItem::save``)::

    {"fileType": "Plan", "version": 1, "groundStation": "Outrider",
     "mission": {"version": 2, "firmwareType": 3, "vehicleType": 1,
                 "cruiseSpeed": 30, "hoverSpeed": 5, "globalPlanAltitudeMode": 1,
                 "plannedHomePosition": [lat, lon, alt_amsl],
                 "items": [{"type": "SimpleItem", "autoContinue": true, "command": 16,
                            "doJumpId": 1, "frame": 3,
                            "params": [0, 0, 0, null, lat, lon, alt],
                            "Altitude": alt, "AltitudeMode": 1, "AMSLAltAboveTerrain": null},
                           ...]},
     "geoFence": {"version": 2, "circles": [], "polygons": []},
     "rallyPoints": {"version": 2, "points": []}}

* ``firmwareType`` is MAV_AUTOPILOT (ArduPilot 3, PX4 12), ``vehicleType`` MAV_TYPE (ground
  rover 10, fixed wing 1, quadrotor 2);
* one SimpleItem per :class:`gcs.link.MissionItem`, ``doJumpId`` its 1-based position (QGC
  numbers its items from 1: 0 is the planned home); a DO_JUMP's param1 names a doJumpId;
* ``params`` are MISSION_ITEM's seven: param1-4, then latitude, longitude [deg] and altitude
  [m] for global frames (x/y as given for others); NaN ("default") is written as null, as QGC
  does, since JSON has no NaN;
* frames are written in QGC's spelling: the MISSION_ITEM_INT frames GLOBAL_INT (5),
  GLOBAL_RELATIVE_ALT_INT (6), GLOBAL_TERRAIN_ALT_INT (11) as GLOBAL (0),
  GLOBAL_RELATIVE_ALT (3), GLOBAL_TERRAIN_ALT (10); items in them also carry QGC's
  ``Altitude``/``AltitudeMode`` (1 relative, 2 AMSL, 4 terrain frame) keys.

:func:`read_plan` reads such a file back (validated: errors name the file, the item and the
field) into :class:`~gcs.link.MissionItem` in Outrider's spelling -- global frames as the
``_INT`` frames, coordinates in degE7 -- so ``read_plan(write_plan(p, items, ...)) == items``
for the items Outrider makes (see :meth:`gcs.link.MissionItem.matches`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.files import read_text
from gcs.link.messages import MissionItem
from planners.errors import ValidationError

__all__ = [
    "FIRMWARE_TYPES",
    "VEHICLE_TYPES",
    "PlanFileError",
    "plan_document",
    "read_plan",
    "write_plan",
]

FIRMWARE_TYPES = {
    "ardupilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,  # 3
    "px4": mavlink.MAV_AUTOPILOT_PX4,  # 12
}
VEHICLE_TYPES = {
    "ugv": mavlink.MAV_TYPE_GROUND_ROVER,  # 10
    "fixed_wing": mavlink.MAV_TYPE_FIXED_WING,  # 1
    "multicopter": mavlink.MAV_TYPE_QUADROTOR,  # 2
}
# cruise / hover speed defaults [m/s]: Outrider's vehicle models (PARAMETERS.md), else QGC's
_CRUISE = {"ugv": 10.0, "fixed_wing": 30.0, "multicopter": 15.0}
_HOVER = {"ugv": 5.0, "fixed_wing": 5.0, "multicopter": 12.0}

# QGC's AltitudeMode (QGroundControlQmlGlobal::AltMode)
ALT_MIXED, ALT_RELATIVE, ALT_ABSOLUTE, ALT_TERRAIN_FRAME = 0, 1, 2, 4

_TO_QGC_FRAME = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
_FROM_QGC_FRAME = {v: k for k, v in _TO_QGC_FRAME.items()}
_ALT_MODE = {
    mavlink.MAV_FRAME_GLOBAL: ALT_ABSOLUTE,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: ALT_RELATIVE,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: ALT_TERRAIN_FRAME,
}
_GLOBAL_FRAMES = frozenset(_TO_QGC_FRAME) | frozenset(_FROM_QGC_FRAME)


class PlanFileError(ValidationError):
    """A plan that cannot be written or read; the message names the file, item and field."""


def _number(v: float) -> float | int | None:
    """A float32 value as JSON: the shortest decimal that reads back to it, integers without
    a fraction (as QGC writes them), NaN as null."""
    if math.isnan(v):
        return None
    if not math.isfinite(v):
        raise ValueError(f"{v} cannot be written to a plan (JSON has no infinity)")
    short = float(str(np.float32(v)))
    if short.is_integer() and abs(short) < 2**53:
        return int(short)
    return short


def _degrees(e7: int) -> float | int:
    deg = e7 / 1e7
    return int(deg) if deg.is_integer() else deg


def plan_document(
    items: Sequence[MissionItem],
    *,
    home_latlon_alt: tuple[float, float, float],
    autopilot: str,
    vehicle_type: str,
    cruise_speed_m_s: float | None = None,
    hover_speed_m_s: float | None = None,
) -> dict[str, Any]:
    """The QGC plan (a JSON-ready dict) of one vehicle's mission ``items`` (home excluded, as
    :meth:`gcs.link.Vehicle.upload_mission` takes them).

    home_latlon_alt : the planned home position [deg, deg, m AMSL].
    autopilot : ``ardupilot`` | ``px4``; vehicle_type : ``ugv`` | ``fixed_wing`` |
        ``multicopter``.
    cruise_speed_m_s, hover_speed_m_s : QGC's mission speeds; default Outrider's vehicle
        speeds (UGV 10, fixed wing 30 m/s) and QGC's defaults otherwise (cruise 15, hover 5).
    """
    if autopilot not in FIRMWARE_TYPES:
        raise PlanFileError(
            f"autopilot must be one of {', '.join(FIRMWARE_TYPES)}, got {autopilot!r}"
        )
    if vehicle_type not in VEHICLE_TYPES:
        raise PlanFileError(
            f"vehicle_type must be one of {', '.join(VEHICLE_TYPES)}, got {vehicle_type!r}"
        )
    lat, lon, alt = (float(v) for v in home_latlon_alt)
    if not (
        all(math.isfinite(v) for v in (lat, lon, alt)) and -90 <= lat <= 90 and -180 <= lon <= 180
    ):
        raise PlanFileError(f"home_latlon_alt {home_latlon_alt!r} is not a valid position")
    cruise = _CRUISE[vehicle_type] if cruise_speed_m_s is None else float(cruise_speed_m_s)
    hover = _HOVER[vehicle_type] if hover_speed_m_s is None else float(hover_speed_m_s)
    for name, v in (("cruise_speed_m_s", cruise), ("hover_speed_m_s", hover)):
        if not (math.isfinite(v) and v > 0):
            raise PlanFileError(f"{name} must be > 0, got {v}")
    out: list[dict[str, Any]] = []
    modes: set[int] = set()
    for i, it in enumerate(items):
        if not isinstance(it, MissionItem):
            raise PlanFileError(f"items[{i}]: expected a MissionItem, got {type(it).__name__}")
        if it.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            raise PlanFileError(
                f"items[{i}]: mission_type {it.mission_type} is not a mission item "
                "(fence and rally items do not go into a plan's mission)"
            )
        frame = _TO_QGC_FRAME.get(it.frame, it.frame)
        is_global = it.frame in _GLOBAL_FRAMES
        try:
            params = [
                _number(it.param1),
                _number(it.param2),
                _number(it.param3),
                _number(it.param4),
            ]
            if is_global:
                params += [_degrees(it.x), _degrees(it.y)]
            else:
                params += [it.x, it.y]
            params.append(_number(it.z))
        except ValueError as exc:
            raise PlanFileError(f"items[{i}]: {exc}") from None
        entry: dict[str, Any] = {
            "autoContinue": bool(it.autocontinue),
            "command": int(it.command),
            "doJumpId": i + 1,
            "frame": int(frame),
            "params": params,
            "type": "SimpleItem",
        }
        if frame in _ALT_MODE:
            entry["AMSLAltAboveTerrain"] = None
            entry["Altitude"] = params[6]
            entry["AltitudeMode"] = _ALT_MODE[frame]
            modes.add(_ALT_MODE[frame])
        out.append(entry)
    global_mode = modes.pop() if len(modes) == 1 else (ALT_RELATIVE if not modes else ALT_MIXED)
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "Outrider",
        "mission": {
            "cruiseSpeed": _number(cruise),
            "firmwareType": FIRMWARE_TYPES[autopilot],
            "globalPlanAltitudeMode": global_mode,
            "hoverSpeed": _number(hover),
            "items": out,
            "plannedHomePosition": [lat, lon, alt],
            "vehicleType": VEHICLE_TYPES[vehicle_type],
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def write_plan(
    path: str | os.PathLike[str],
    items: Sequence[MissionItem],
    *,
    home_latlon_alt: tuple[float, float, float],
    autopilot: str,
    vehicle_type: str,
    cruise_speed_m_s: float | None = None,
    hover_speed_m_s: float | None = None,
) -> Path:
    """Write :func:`plan_document` to ``path`` atomically (a temporary file in the same folder,
    then ``os.replace``): a reader never sees half a plan, a failure leaves the old file."""
    doc = plan_document(
        items,
        home_latlon_alt=home_latlon_alt,
        autopilot=autopilot,
        vehicle_type=vehicle_type,
        cruise_speed_m_s=cruise_speed_m_s,
        hover_speed_m_s=hover_speed_m_s,
    )
    p = Path(path)
    text = json.dumps(doc, indent=4, sort_keys=True, allow_nan=False) + "\n"
    try:
        fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    except OSError as exc:
        raise PlanFileError(f"{p}: cannot write the plan ({exc.strerror or exc})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a plan is for other tools to read
        os.replace(tmp, p)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise PlanFileError(f"{p}: cannot write the plan ({exc.strerror or exc})") from None
        raise
    return p


# ---- reading ------------------------------------------------------------------------------


def _finite(v: int | float) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer too large for a float
        return False


def _need(obj: Any, key: str, kind: type | tuple[type, ...], where: str, fail: Any) -> Any:
    if not isinstance(obj, dict) or key not in obj:
        raise fail(f"{where}{key}", "is missing")
    v = obj[key]
    bad_bool = isinstance(v, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,))
    if not isinstance(v, kind) or bad_bool:
        names = "/".join(k.__name__ for k in (kind if isinstance(kind, tuple) else (kind,)))
        raise fail(f"{where}{key}", f"must be {names}, got {v!r}")
    return v


def read_plan(path: str | os.PathLike[str]) -> list[MissionItem]:
    """The mission items of a QGC ``.plan`` file (its SimpleItems; see the module docstring).

    Raises :class:`PlanFileError` naming the file and the field for anything that is not a
    plan this module can read: not JSON, not ``fileType`` Plan, file version not 1, mission
    version not 2, ComplexItems (surveys, landing patterns: flatten them in QGC first), items
    without their fields, params that are not 7 numbers (or null).
    """
    p = Path(path)

    def fail(key: str, problem: str) -> PlanFileError:
        return PlanFileError(f"{p}: {key}: {problem}")

    text = read_text(p, "plan file", PlanFileError)
    try:
        doc = json.loads(text)
    except ValueError as exc:  # JSONDecodeError, or an integer of more than 4300 digits
        raise PlanFileError(f"{p}: not valid JSON ({exc})") from None
    except RecursionError:
        raise PlanFileError(f"{p}: not valid JSON (nested too deeply)") from None
    if not isinstance(doc, dict):
        raise PlanFileError(f"{p}: a plan is a JSON object, got {type(doc).__name__}")
    if _need(doc, "fileType", str, "", fail) != "Plan":
        raise fail("fileType", f"must be 'Plan', got {doc['fileType']!r}")
    if _need(doc, "version", int, "", fail) != 1:
        raise fail("version", f"plan file version {doc['version']} is not supported (1)")
    mission = _need(doc, "mission", dict, "", fail)
    if _need(mission, "version", int, "mission.", fail) != 2:
        raise fail("mission.version", f"mission version {mission['version']} is not supported (2)")
    _need(mission, "firmwareType", int, "mission.", fail)
    home = _need(mission, "plannedHomePosition", list, "mission.", fail)
    if len(home) != 3 or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in home
    ):
        raise fail("mission.plannedHomePosition", f"must be [lat, lon, alt], got {home!r}")
    raw = _need(mission, "items", list, "mission.", fail)
    items: list[MissionItem] = []
    for i, it in enumerate(raw):
        where = f"mission.items[{i}]."
        if not isinstance(it, dict):
            raise fail(f"mission.items[{i}]", f"must be an object, got {it!r}")
        kind = _need(it, "type", str, where, fail)
        if kind == "ComplexItem":
            sub = it.get("complexItemType", "?")
            raise fail(
                f"{where}type",
                f"ComplexItem ({sub}) is not supported: only SimpleItems (flatten the pattern "
                "into waypoints first)",
            )
        if kind != "SimpleItem":
            raise fail(f"{where}type", f"must be 'SimpleItem', got {kind!r}")
        command = _need(it, "command", int, where, fail)
        frame = _need(it, "frame", int, where, fail)
        auto = _need(it, "autoContinue", bool, where, fail)
        if not 0 <= command <= 65535:
            raise fail(f"{where}command", f"{command} is not a MAV_CMD (0..65535)")
        if not 0 <= frame <= 255:
            raise fail(f"{where}frame", f"{frame} is not a MAV_FRAME (0..255)")
        params = _need(it, "params", list, where, fail)
        if len(params) != 7:
            raise fail(f"{where}params", f"must hold 7 values, got {len(params)}")
        vals: list[float] = []
        for k, v in enumerate(params):
            if v is None:
                vals.append(math.nan)
            elif isinstance(v, (int, float)) and not isinstance(v, bool) and _finite(v):
                vals.append(float(v))
            else:
                raise fail(f"{where}params[{k}]", f"must be a number or null, got {v!r}")
        lat, lon = vals[4], vals[5]
        if frame in _GLOBAL_FRAMES:
            if math.isnan(lat) or math.isnan(lon):
                raise fail(f"{where}params", "latitude/longitude (params[4], params[5]) are null")
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise fail(f"{where}params", f"[{lat:g}, {lon:g}] is not a valid lat, lon")
            x, y = round(lat * 1e7), round(lon * 1e7)
        else:
            for k, v in ((4, lat), (5, lon)):
                if not (math.isnan(v) or (v.is_integer() and abs(v) < 2**31)):
                    raise fail(
                        f"{where}params[{k}]", f"must be an int32 in frame {frame}, got {v!r}"
                    )
            x, y = (0 if math.isnan(v) else int(v) for v in (lat, lon))
        items.append(
            MissionItem(
                command=command,
                frame=_FROM_QGC_FRAME.get(frame, frame),
                param1=vals[0],
                param2=vals[1],
                param3=vals[2],
                param4=vals[3],
                x=x,
                y=y,
                z=vals[6],
                autocontinue=auto,
            )
        )
    return items
