"""What an autopilot stores of a mission item, so a read-back can be checked against it.

A mission read back from a vehicle is not what was sent but what the autopilot kept of it.
ArduPilot packs every item into a 15-byte ``AP_Mission::Mission_Command``
(``AP_Mission::mavlink_int_to_mission_cmd``) and rebuilds the MAVLink item from that on a
download (``mission_cmd_to_mavlink_int``):

* frame: the location flags only. An item with a location comes back in the *non-INT* frame
  of its family (MAV_FRAME_GLOBAL_INT -> MAV_FRAME_GLOBAL, ..._RELATIVE_ALT_INT ->
  MAV_FRAME_GLOBAL_RELATIVE_ALT, ..._TERRAIN_ALT_INT -> MAV_FRAME_GLOBAL_TERRAIN_ALT); home
  (seq 0) is absolute. An item without one comes back in frame 0 with x = y = z = 0.
* altitude: an int32 in centimetres (``alt = z * 100``, truncated toward zero), so z comes
  back as ``cm * 0.01`` in float32 (0.33 m reads back 0.32999998, not float32(0.33)).
* latitude/longitude: the int32 degE7 values, unchanged.
* params: only those with room in the command, converted to the field's integer type where it
  is one (truncated; NaN and negatives into an unsigned field read as 0); every other param
  reads back 0 (so a NaN "unchanged" yaw comes back as 0). NAV_WAYPOINT differs by vehicle:
  Plane keeps the acceptance and pass-by radii (param2, param3, whole metres, at most 255)
  and drops the hold time; Rover and Copter keep the hold time (param1, whole seconds) and
  drop the radii. No build keeps a waypoint's yaw (param4).
* ``autocontinue`` comes back 1, ``current`` 0.

Measured on ArduPilot SITL 4.7.0-dev (Rover, Plane, Copter: docs/ardupilot_sitl.md) and
checked there by tests/sim/test_sitl.py and tests/gcs/test_sitl_gcs.py whenever the binaries
are present.

PX4 keeps its items as floats in the frame they were sent in (``mission_item_s``); NaN
params survive. It is not checked against PX4 SITL here (there is none): its read-back is
compared field by field, float32 exact, as before.

Commands whose storage is not modelled here compare by command, frame family and location
only (a read-back still catches a wrong or missing item, not a param the autopilot rewrote).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.link.messages import MissionItem
from gcs.link.modes import Autopilot, VehicleKind

__all__ = ["first_mismatch", "stored_form"]

_C = mavlink

# the frames an item with a location is stored in (by the relative/terrain flags)
_STORED_FRAME = {
    _C.MAV_FRAME_GLOBAL: _C.MAV_FRAME_GLOBAL,
    _C.MAV_FRAME_GLOBAL_INT: _C.MAV_FRAME_GLOBAL,
    _C.MAV_FRAME_MISSION: _C.MAV_FRAME_GLOBAL,
    _C.MAV_FRAME_GLOBAL_RELATIVE_ALT: _C.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    _C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: _C.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    _C.MAV_FRAME_GLOBAL_TERRAIN_ALT: _C.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    _C.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: _C.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}

# commands ArduPilot stores with a location (copy_location in mavlink_int_to_mission_cmd)
_WITH_LOCATION = {
    _C.MAV_CMD_NAV_WAYPOINT,
    _C.MAV_CMD_NAV_LOITER_UNLIM,
    _C.MAV_CMD_NAV_LOITER_TURNS,
    _C.MAV_CMD_NAV_LOITER_TIME,
    _C.MAV_CMD_NAV_LAND,
    _C.MAV_CMD_NAV_TAKEOFF,
    _C.MAV_CMD_NAV_CONTINUE_AND_CHANGE_ALT,
    _C.MAV_CMD_NAV_LOITER_TO_ALT,
    _C.MAV_CMD_NAV_SPLINE_WAYPOINT,
    _C.MAV_CMD_NAV_VTOL_TAKEOFF,
    _C.MAV_CMD_NAV_VTOL_LAND,
    _C.MAV_CMD_NAV_PAYLOAD_PLACE,
    _C.MAV_CMD_DO_SET_HOME,
    _C.MAV_CMD_DO_LAND_START,
    _C.MAV_CMD_DO_GO_AROUND,
    _C.MAV_CMD_DO_SET_ROI,
}


def _f32(v: float) -> float:
    return float(np.float32(v))


def _uint(v: float, bits: int) -> float:
    """A float stored in an unsigned integer field the way x86 SITL's C conversion does it:
    truncated to int32 (NaN and out-of-range values to INT32_MIN), then the low bits."""
    i = int(v) if math.isfinite(v) and abs(v) < 2.0**31 else -(2**31)
    return float(i & ((1 << bits) - 1))


def _alt_cm(z: float) -> float:
    """z [m] through the int32 centimetres ArduPilot keeps, back to float32 metres."""
    cm = np.float32(z) * np.float32(100.0)
    if not np.isfinite(cm):
        return _f32(z)
    return float(np.float32(np.int32(np.trunc(cm))) * np.float32(0.01))


def _ardupilot_params(item: MissionItem, kind: VehicleKind) -> tuple[float, ...] | None:
    """(param1..param4) as ArduPilot reads them back, or None where not modelled."""
    p1, p2, p3, _p4 = item.param1, item.param2, item.param3, item.param4
    cmd = item.command
    if cmd == _C.MAV_CMD_NAV_WAYPOINT:
        if kind is VehicleKind.PLANE:
            return (0.0, min(_uint(p2, 16), 255.0), min(_uint(p3, 16), 255.0), 0.0)
        return (_uint(p1, 16), 0.0, 0.0, 0.0)
    if cmd == _C.MAV_CMD_NAV_TAKEOFF:
        return (_uint(p1, 16), 0.0, 0.0, 0.0)
    if cmd == _C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return (0.0, 0.0, 0.0, 0.0)
    if cmd == _C.MAV_CMD_DO_CHANGE_SPEED:
        # speed_type uint8, target_ms float, throttle_pct float
        return (_uint(p1, 8), _f32(p2), _f32(p3), 0.0)
    return None


def stored_form(
    item: MissionItem, autopilot: Autopilot, kind: VehicleKind
) -> tuple[MissionItem, bool]:
    """The item as ``autopilot`` on a ``kind`` vehicle reads it back, and whether its params
    are modelled (False: compare them not at all)."""
    if autopilot is not Autopilot.ARDUPILOT:
        return item, True
    params = _ardupilot_params(item, kind)
    modelled = params is not None
    p = params if params is not None else (item.param1, item.param2, item.param3, item.param4)
    if item.command in _WITH_LOCATION:
        frame = _STORED_FRAME.get(item.frame, item.frame)
        x, y, z = item.x, item.y, _alt_cm(item.z)
    else:
        frame, x, y, z = _C.MAV_FRAME_GLOBAL, 0, 0, 0.0
    stored = replace(
        item,
        frame=frame,
        param1=p[0],
        param2=p[1],
        param3=p[2],
        param4=p[3],
        x=x,
        y=y,
        z=z,
        autocontinue=True,
    )
    return stored, modelled


def _same_item(expect: MissionItem, back: MissionItem, modelled: bool) -> bool:
    if modelled:
        return expect.matches(back)
    return (expect.command, expect.frame, expect.x, expect.y, expect.mission_type) == (
        back.command,
        back.frame,
        back.x,
        back.y,
        back.mission_type,
    ) and (expect.z == back.z or abs(expect.z - back.z) <= 0.011)


def first_mismatch(
    sent: Sequence[MissionItem],
    back: Sequence[MissionItem],
    autopilot: Autopilot,
    kind: VehicleKind,
) -> str | None:
    """None when ``back`` is what the vehicle keeps of ``sent``; else what differs (the first
    item, what was sent, what it should have stored and what came back)."""
    if len(sent) != len(back):
        return f"sent {len(sent)} items, read back {len(back)}"
    for i, (a, b) in enumerate(zip(sent, back, strict=True)):
        expect, modelled = stored_form(a, autopilot, kind)
        if not _same_item(expect, b, modelled):
            note = "" if expect == a else f" (stored as {expect})"
            return f"item {i} differs: sent {a}{note}, read back {b}"
    return None
