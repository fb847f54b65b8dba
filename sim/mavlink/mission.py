"""The mission protocol as a vehicle serves it (https://mavlink.io/en/services/mission.html).

Mission, fence and rally lists are stored separately (:class:`MissionStore`); upload, download
and clear work for each, with MISSION_ITEM_INT or the legacy MISSION_ITEM (answered in kind).
:class:`MissionServer` is the vehicle side:

* upload: MISSION_COUNT starts it (a repeated COUNT from the same GCS restarts it; another GCS
  meanwhile gets MAV_MISSION_DENIED); each item is requested with MISSION_REQUEST_INT and
  re-requested every ``item_timeout_s`` (250 ms, the spec's item timeout) until it comes; an
  item out of sequence is dropped and the expected one re-requested (at once for a later item;
  for an earlier one -- a GCS re-sending because a request was lost -- at most every 50 ms);
  after ``upload_timeout_s`` (5 s) with no item heard from the GCS the upload is abandoned
  with MAV_MISSION_OPERATION_CANCELLED. The new list replaces the old one
  only when complete and valid (an upload is atomic), then MAV_MISSION_ACCEPTED. A duplicate of
  the last item after that (the GCS did not get the ACK) is answered with the ACK again.
* errors, each cancelling the upload and leaving the stored list as it was:
  MAV_MISSION_NO_SPACE (count over capacity), MAV_MISSION_UNSUPPORTED (unknown mission type,
  or a command the vehicle does not fly), MAV_MISSION_UNSUPPORTED_FRAME (a position in a
  non-global frame), MAV_MISSION_INVALID_PARAMn (non-finite or out-of-range fields),
  MAV_MISSION_INVALID_SEQUENCE (a DO_JUMP to an item that is not there).
* download: MISSION_REQUEST_LIST -> MISSION_COUNT; each MISSION_REQUEST(_INT) -> the item; a
  request past the end -> MAV_MISSION_INVALID_SEQUENCE. ArduPilot flavour: stateless, any
  item any time, so re-requests and pipelined requests just work. PX4 flavour: as PX4's
  mission manager, a download is a transfer opened by MISSION_REQUEST_LIST and closed by the
  GCS's MISSION_ACK; in it only the item last sent or the next may be asked for (anything
  else: MAV_MISSION_ERROR, "WPM: REJ. CMD: Req. WP was unexpected", transfer over), and a
  request outside one is ignored ("IGN MISSION_ITEM_REQUEST: No active transfer").
* clear: MISSION_CLEAR_ALL (MAV_MISSION_TYPE_ALL clears all three); an upload of 0 items too.
* partial lists (MISSION_WRITE_PARTIAL_LIST / MISSION_REQUEST_PARTIAL_LIST) are not
  supported: MAV_MISSION_UNSUPPORTED.

ArduPilot flavour (``home_at_zero``): mission item 0 is the home position -- whatever is
uploaded there is stored, but a download of item 0 returns the current home, and a mission
with nothing uploaded still counts 1 item (home), as ArduPilot does. Items are kept the way
ArduPilot keeps them (:func:`ardupilot_storage`: its 15-byte ``Mission_Command``), so a
download returns what ArduPilot would: the non-INT frame, whole centimetres, integer params
truncated, params it has no room for as 0. The item after a completed upload (a GCS re-sending
the last item because it missed the ACK) is answered with MAV_MISSION_ERROR, as ArduPilot
answers any item outside an upload (PX4 acknowledges that one item again, and answers other
items outside an upload with MAV_MISSION_ERROR).
"""

from __future__ import annotations

import collections
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from gcs.wire.dialect import outrider as mavlink

__all__ = [
    "DO_COMMANDS",
    "NAV_COMMANDS",
    "MissionItem",
    "MissionServer",
    "MissionStore",
    "ardupilot_storage",
]

MISSION, FENCE, RALLY, ALL = 0, 1, 2, 255
TYPES = (MISSION, FENCE, RALLY)

GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
FLOAT_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
_TO_INT_FRAME = {
    mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_TO_FLOAT_FRAME = {v: k for k, v in _TO_INT_FRAME.items()}
NAV_COMMANDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TURNS,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_TAKEOFF,
}
POSITIONAL = NAV_COMMANDS - {mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH}
DO_COMMANDS = {
    mavlink.MAV_CMD_NAV_DELAY,
    mavlink.MAV_CMD_CONDITION_DELAY,
    mavlink.MAV_CMD_CONDITION_YAW,
    mavlink.MAV_CMD_DO_JUMP,
    mavlink.MAV_CMD_DO_CHANGE_SPEED,
    mavlink.MAV_CMD_DO_SET_HOME,
    mavlink.MAV_CMD_DO_SET_SERVO,
    mavlink.MAV_CMD_DO_SET_ROI_LOCATION,
    mavlink.MAV_CMD_DO_SET_ROI_NONE,
    mavlink.MAV_CMD_DO_MOUNT_CONFIGURE,
    mavlink.MAV_CMD_DO_MOUNT_CONTROL,
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
    mavlink.MAV_CMD_IMAGE_START_CAPTURE,
    mavlink.MAV_CMD_IMAGE_STOP_CAPTURE,
    mavlink.MAV_CMD_VIDEO_START_CAPTURE,
    mavlink.MAV_CMD_VIDEO_STOP_CAPTURE,
}
FENCE_COMMANDS = {
    mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT,
    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
}
RALLY_COMMANDS = {mavlink.MAV_CMD_NAV_RALLY_POINT}
COMMANDS_BY_TYPE = {
    MISSION: NAV_COMMANDS | DO_COMMANDS,
    FENCE: FENCE_COMMANDS,
    RALLY: RALLY_COMMANDS,
}
CAPACITY = {MISSION: 10_000, FENCE: 1000, RALLY: 100}
DUPLICATE_S = 0.05  # a duplicate item re-requests the expected one at most this often


@dataclass(frozen=True)
class MissionItem:
    """One stored item, in MISSION_ITEM_INT terms: ``x``/``y`` are degE7 in global frames
    (a legacy float MISSION_ITEM is converted on arrival and back on download)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @classmethod
    def from_msg(cls, msg: Any) -> MissionItem | int:
        """The item of a MISSION_ITEM(_INT) message, or the MAV_MISSION_* error it deserves."""
        frame = int(msg.frame)
        if msg.get_type() == "MISSION_ITEM":
            fx, fy = float(msg.x), float(msg.y)
            if not math.isfinite(fx):
                return mavlink.MAV_MISSION_INVALID_PARAM5_X
            if not math.isfinite(fy):
                return mavlink.MAV_MISSION_INVALID_PARAM6_Y
            if frame in GLOBAL_FRAMES:
                x, y = round(fx * 1e7), round(fy * 1e7)
                if abs(x) > 2**31 - 1:
                    return mavlink.MAV_MISSION_INVALID_PARAM5_X
                if abs(y) > 2**31 - 1:
                    return mavlink.MAV_MISSION_INVALID_PARAM6_Y
                frame = _TO_INT_FRAME.get(frame, frame)
            else:
                if abs(fx) > 2**31 - 1 or fx != round(fx):
                    return mavlink.MAV_MISSION_INVALID_PARAM5_X
                if abs(fy) > 2**31 - 1 or fy != round(fy):
                    return mavlink.MAV_MISSION_INVALID_PARAM6_Y
                x, y = int(fx), int(fy)
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(
            int(msg.seq),
            frame,
            int(msg.command),
            int(msg.current),
            int(msg.autocontinue),
            float(msg.param1),
            float(msg.param2),
            float(msg.param3),
            float(msg.param4),
            x,
            y,
            float(msg.z),
            int(getattr(msg, "mission_type", MISSION)),
        )

    def to_msg(self, target: tuple[int, int], *, as_int: bool, current: int) -> Any:
        args = (
            target[0],
            target[1],
            self.seq,
            self.frame,
            self.command,
            current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
        )
        if as_int:
            return mavlink.MAVLink_mission_item_int_message(
                *args, self.x, self.y, self.z, self.mission_type
            )
        frame = self.frame
        if frame in GLOBAL_FRAMES:
            fx, fy = self.x * 1e-7, self.y * 1e-7
            frame = _TO_FLOAT_FRAME.get(frame, frame)
        else:
            fx, fy = float(self.x), float(self.y)
        args = (*args[:3], frame, *args[4:])
        return mavlink.MAVLink_mission_item_message(*args, fx, fy, self.z, self.mission_type)


# ---- ArduPilot's storage (AP_Mission::Mission_Command) -----------------------------------

_AP_LOCATION = {  # commands stored with a Location (lat, lng, alt in cm, frame flags)
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TURNS,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_DO_SET_HOME,
    mavlink.MAV_CMD_DO_SET_ROI_LOCATION,
}
_AP_RELATIVE = {
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_AP_TERRAIN = {mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}


def _c_int(v: float, bits: int, *, signed: bool = False) -> int:
    """C's float -> integer field conversion as x86 builds do it: truncate to int32 (NaN and
    out-of-range to INT32_MIN), keep the low ``bits``."""
    i = int(v) if math.isfinite(v) and abs(v) < 2.0**31 else -(2**31)
    u = i & ((1 << bits) - 1)
    return u - (1 << bits) if signed and u >= 1 << (bits - 1) else u


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0] if math.isfinite(v) else v


def ardupilot_storage(item: MissionItem, vehicle: str) -> MissionItem:
    """``item`` packed into ArduPilot's Mission_Command and unpacked again (what a download
    returns), for a ``vehicle`` of :data:`sim.mavlink.vehicle.KINDS` (Plane's NAV_WAYPOINT
    keeps other params than Rover's and Copter's). Commands not modelled keep their params."""
    cmd = item.command
    p1, p2, p3, p4 = item.param1, item.param2, item.param3, item.param4
    out: tuple[float, float, float, float] | None
    if cmd == mavlink.MAV_CMD_NAV_WAYPOINT:
        if vehicle == "fixed_wing":  # p1 = pass-by radius << 8 | acceptance radius
            acp, passby = min(_c_int(p2, 16), 255), min(_c_int(p3, 16), 255)
            out = (0.0, float(acp), float(passby), 0.0)
        else:  # p1 = hold time [s]
            out = (float(_c_int(p1, 16)), 0.0, 0.0, 0.0)
    elif cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
        r = _c_int(abs(p3), 16)
        out = (0.0, 0.0, float(-r if p3 < 0 else r), 0.0)
    elif cmd == mavlink.MAV_CMD_NAV_LOITER_TURNS:
        packed = ((_c_int(abs(p3), 16) << 8) | (_c_int(p1, 16) & 0xFF)) & 0xFFFF
        r = packed >> 8
        out = (float(packed & 0xFF), 0.0, float(-r if p3 < 0 else r), float(p4 > 0))
    elif cmd == mavlink.MAV_CMD_NAV_LOITER_TIME:
        out = (float(_c_int(p1, 16)), 0.0, -1.0 if p3 < 0 else 1.0, float(p4 > 0))
    elif cmd in (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_TAKEOFF):
        p4_out = (-1.0 if p4 < 0 else 1.0) if cmd == mavlink.MAV_CMD_NAV_LAND else 0.0
        out = (float(_c_int(p1, 16)), 0.0, 0.0, p4_out)
    elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        out = (0.0, 0.0, 0.0, 0.0)
    elif cmd == mavlink.MAV_CMD_CONDITION_DELAY:
        out = (_f32(p1), 0.0, 0.0, 0.0)
    elif cmd == mavlink.MAV_CMD_DO_JUMP:
        out = (float(_c_int(p1, 16)), float(_c_int(p2, 16, signed=True)), 0.0, 0.0)
    elif cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        out = (float(_c_int(p1, 8)), _f32(p2), _f32(p3), 0.0)
    elif cmd == mavlink.MAV_CMD_DO_SET_HOME:
        out = (float(_c_int(p1, 16)), 0.0, 0.0, 0.0)
    elif cmd == mavlink.MAV_CMD_DO_SET_SERVO:
        out = (float(_c_int(p1, 16)), float(_c_int(p2, 16)), 0.0, 0.0)
    else:
        out = None
    params = out if out is not None else (p1, p2, p3, p4)
    if cmd in _AP_LOCATION:
        cm = int(_f32(_f32(item.z) * 100.0)) if math.isfinite(item.z) else 0
        z = _f32(_f32(float(cm)) * _f32(0.01))  # cm * 0.01f, as AP_Mission reads it back
        if item.frame in _AP_TERRAIN:
            frame = mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT
        elif item.frame in _AP_RELATIVE:
            frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
        else:
            frame = mavlink.MAV_FRAME_GLOBAL
        x, y = item.x, item.y
    else:
        frame, x, y, z = mavlink.MAV_FRAME_GLOBAL, 0, 0, 0.0
    return MissionItem(item.seq, frame, cmd, 0, 1, *params, x, y, z, item.mission_type)


def validate_item(item: MissionItem, count: int, *, home_slot: bool) -> int:
    """MAV_MISSION_ACCEPTED, or the error code an uploaded item deserves."""
    if home_slot:  # ArduPilot's item 0: the home position, anything goes
        return mavlink.MAV_MISSION_ACCEPTED
    cmd = item.command
    if cmd not in COMMANDS_BY_TYPE[item.mission_type]:
        return mavlink.MAV_MISSION_UNSUPPORTED
    params = (item.param1, item.param2, item.param3, item.param4)
    for i, p in enumerate(params):
        if math.isinf(p):
            return mavlink.MAV_MISSION_INVALID_PARAM1 + i
    positional = cmd in POSITIONAL or item.mission_type != MISSION
    if positional:
        if item.frame not in GLOBAL_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if not -900_000_000 <= item.x <= 900_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if not math.isfinite(item.z) and cmd != mavlink.MAV_CMD_NAV_LAND:
            return mavlink.MAV_MISSION_INVALID_PARAM7
    elif math.isinf(item.z):
        return mavlink.MAV_MISSION_INVALID_PARAM7
    if cmd == mavlink.MAV_CMD_DO_JUMP:
        if not (math.isfinite(item.param1) and 0 <= item.param1 < count):
            return mavlink.MAV_MISSION_INVALID_SEQUENCE
    if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED and not math.isfinite(item.param2):
        return mavlink.MAV_MISSION_INVALID_PARAM2
    return mavlink.MAV_MISSION_ACCEPTED


@dataclass
class MissionStore:
    """The three stored lists; ``version`` counts every change of each."""

    lists: dict[int, list[MissionItem]] = field(default_factory=lambda: {t: [] for t in TYPES})
    version: dict[int, int] = field(default_factory=lambda: {t: 0 for t in TYPES})

    def replace(self, mission_type: int, items: list[MissionItem]) -> None:
        self.lists[mission_type] = list(items)
        self.version[mission_type] += 1


@dataclass
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    last_request_s: float = 0.0
    last_progress_s: float = 0.0


class MissionServer:
    """The vehicle side of the mission protocol.

    send : called with each message to send (MISSION_REQUEST_INT, MISSION_ACK, ...).
    home_item : the item served as seq 0 in ArduPilot flavour (None: PX4 flavour).
    current : the current mission seq (for the ``current`` flag of downloaded items).
    on_change : called with the mission type after a list was replaced.
    counters : shared counters (``mission_*`` keys).
    storage : what the autopilot keeps of an accepted item (None: the item as sent).
    text : sends a STATUSTEXT ``(severity, text)`` (ArduPilot explains some refusals).

    ``ready_at_s``: until then (simulated seconds) the storage is not up and every upload of
    items is refused with NO_SPACE, as ArduPilot does for the first half second after boot
    ("Only 0 items are supported"; docs/ardupilot_sitl.md); the vehicle sets it at each boot.
    ``protocols_up``: False (ArduPilot, from boot to its first HEARTBEAT) answers a
    MISSION_COUNT with UNSUPPORTED, as ArduPilot does before its mission protocols exist.
    """

    def __init__(
        self,
        *,
        sysid: int,
        send: Callable[[Any], None],
        counters: collections.Counter[str],
        home_item: Callable[[], MissionItem] | None = None,
        current: Callable[[], int] = lambda: 0,
        on_change: Callable[[int], None] = lambda _t: None,
        item_timeout_s: float = 0.25,
        upload_timeout_s: float = 5.0,
        capacity: dict[int, int] | None = None,
        storage: Callable[[MissionItem], MissionItem] | None = None,
        text: Callable[[int, str], None] = lambda _sev, _text: None,
    ) -> None:
        self.sysid = sysid
        self._text = text
        self.ready_at_s = 0.0
        self.protocols_up = True
        self._storage = storage or (lambda item: item)
        self.store = MissionStore()
        self._send = send
        self.counters = counters
        self._home_item = home_item
        self._current = current
        self._on_change = on_change
        self.item_timeout_s = item_timeout_s
        self.upload_timeout_s = upload_timeout_s
        self.capacity = dict(CAPACITY if capacity is None else capacity)
        self._uploads: dict[int, _Upload] = {}
        self.last_writes = 0  # item writes the last change of a list amounted to
        self._completed: dict[int, tuple[tuple[int, int], int, float]] = {}
        self._sending: dict[int, tuple[tuple[int, int], int]] = {}  # PX4: type -> (GCS, next)
        self.handlers: dict[str, Callable[[Any, float], None]] = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM": self._on_item,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST": self._on_request,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_WRITE_PARTIAL_LIST": self._on_partial,
            "MISSION_REQUEST_PARTIAL_LIST": self._on_partial,
        }

    @property
    def home_at_zero(self) -> bool:
        return self._home_item is not None

    def items(self, mission_type: int = MISSION) -> list[MissionItem]:
        """The list as a download serves it (ArduPilot: home at 0)."""
        stored = self.store.lists[mission_type]
        if mission_type == MISSION and self._home_item is not None:
            return [self._storage(self._home_item()), *stored[1:]]
        return list(stored)

    def uploading(self, mission_type: int = MISSION) -> bool:
        return mission_type in self._uploads

    # ---- helpers
    def _ack(self, to: tuple[int, int], result: int, mission_type: int) -> None:
        self._send(mavlink.MAVLink_mission_ack_message(to[0], to[1], result, mission_type))
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self.counters["mission_nack"] += 1

    def _request(self, up: _Upload, now: float) -> None:
        seq = len(up.items)
        self._send(
            mavlink.MAVLink_mission_request_int_message(
                up.partner[0], up.partner[1], seq, up.mission_type
            )
        )
        up.last_request_s = now

    @staticmethod
    def _src(msg: Any) -> tuple[int, int]:
        return (msg.get_srcSystem(), msg.get_srcComponent())

    def _for_us(self, msg: Any) -> bool:
        return msg.target_system in (0, self.sysid) and msg.target_component in (0, 1)

    def handle(self, msg: Any, now: float) -> bool:
        """Handle a mission-protocol message; False if it is not one (or not for us)."""
        h = self.handlers.get(msg.get_type())
        if h is None:
            return False
        if not self._for_us(msg):
            self.counters["rx_not_for_us"] += 1
            return True
        h(msg, now)
        return True

    # ---- upload
    def _on_count(self, msg: Any, now: float) -> None:
        src, mtype, count = self._src(msg), int(msg.mission_type), int(msg.count)
        if mtype not in TYPES:
            self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        busy = self._uploads.get(mtype)
        if busy is not None and busy.partner != src:
            self._ack(src, mavlink.MAV_MISSION_DENIED, mtype)
            return
        if not self.protocols_up:
            self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if count > 0 and now < self.ready_at_s:  # storage not up yet: it holds nothing
            self._uploads.pop(mtype, None)
            self._ack(src, mavlink.MAV_MISSION_NO_SPACE, mtype)
            self._text(mavlink.MAV_SEVERITY_WARNING, "Only 0 items are supported")
            self.counters["mission_refused_not_ready"] += 1
            return
        if count > self.capacity[mtype]:
            self._uploads.pop(mtype, None)
            self._ack(src, mavlink.MAV_MISSION_NO_SPACE, mtype)
            return
        if count == 0:
            self._uploads.pop(mtype, None)
            self._commit(mtype, [], src, now)
            return
        if busy is not None:
            self.counters["mission_upload_restarted"] += 1
        up = _Upload(src, mtype, count, last_progress_s=now)
        self._uploads[mtype] = up
        self.counters["mission_uploads_started"] += 1
        self._request(up, now)

    def _on_item(self, msg: Any, now: float) -> None:
        src, mtype = self._src(msg), int(getattr(msg, "mission_type", MISSION))
        up = self._uploads.get(mtype)
        seq = int(msg.seq)
        if up is None or up.partner != src:
            done = self._completed.get(mtype)
            last = up is None and done is not None and done[0] == src and seq == done[1] - 1
            if last:
                # the GCS missed our ACK and re-sent the last item: PX4 acknowledges it again;
                # ArduPilot has no upload to put it in and says so (MAV_MISSION_ERROR)
                self.counters["mission_item_after_upload"] += 1
            else:
                self.counters["mission_stray_item"] += 1
            if last and not self.home_at_zero:
                self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mtype)
            elif up is None:  # both answer an item outside any upload with an error
                self._ack(src, mavlink.MAV_MISSION_ERROR, mtype)
            return
        expected = len(up.items)
        up.last_progress_s = now  # anything heard from the GCS keeps the upload alive
        if seq != expected:
            self.counters["mission_out_of_sequence"] += 1
            # a later item: ask for the expected one at once; an earlier one (the GCS re-sent
            # it because our request was lost): ask again, but at most every DUPLICATE_S
            if seq > expected or now - up.last_request_s >= DUPLICATE_S:
                self._request(up, now)
            return
        item = MissionItem.from_msg(msg)
        if isinstance(item, int):
            self._fail(up, item)
            return
        home_slot = self.home_at_zero and mtype == MISSION and seq == 0
        err = validate_item(item, up.count, home_slot=home_slot)
        if err != mavlink.MAV_MISSION_ACCEPTED:
            self._fail(up, err)
            return
        up.items.append(self._storage(item))
        up.last_progress_s = now
        if len(up.items) == up.count:
            del self._uploads[mtype]
            self._commit(mtype, up.items, src, now)
        else:
            self._request(up, now)

    def _fail(self, up: _Upload, err: int) -> None:
        self._uploads.pop(up.mission_type, None)
        self.counters["mission_upload_rejected"] += 1
        self._ack(up.partner, err, up.mission_type)

    def write_in_place(self, mtype: int, start: int, msgs: list[Any], *, clear: bool) -> bool:
        """Items written at ``start``.. as one change (a MAVLink FTP mission.dat): validated
        and stored like uploaded ones, the list kept beyond them (cleared first with
        ``clear``). False, changing nothing, when one is refused or they leave a gap."""
        if mtype not in TYPES or mtype in self._uploads:
            return False
        old = [] if clear else list(self.store.lists[mtype])
        if start > len(old) or max(len(old), start + len(msgs)) > self.capacity[mtype]:
            return False  # a gap, or more than the vehicle holds
        new = list(old)
        for k, msg in enumerate(msgs):
            item = MissionItem.from_msg(msg)
            if isinstance(item, int):
                return False
            seq = start + k
            item = replace(item, seq=seq)
            home_slot = self.home_at_zero and mtype == MISSION and seq == 0
            if validate_item(item, max(len(new), start + len(msgs)), home_slot=home_slot) != (
                mavlink.MAV_MISSION_ACCEPTED
            ):
                return False
            stored = self._storage(item)
            if seq < len(new):
                new[seq] = stored
            else:
                new.append(stored)
        self.store.replace(mtype, new)
        self.last_writes = 1  # one write, however many items
        self._on_change(mtype)
        return True

    def _commit(
        self, mtype: int, items: list[MissionItem], src: tuple[int, int], now: float
    ) -> None:
        # what ArduPilot's in-place writes amount to: one per item past home, and one more
        # when the list got shorter
        before = len(self.store.lists[mtype])
        self.last_writes = max(len(items) - 1, 0) + (len(items) < before)
        self.store.replace(mtype, items)
        self._completed[mtype] = (src, len(items), now)
        self.counters["mission_uploads_accepted"] += 1
        self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mtype)
        self._on_change(mtype)

    def tick(self, now: float) -> None:
        """Re-request lost items; abandon silent uploads."""
        for mtype, up in list(self._uploads.items()):
            if now - up.last_progress_s >= self.upload_timeout_s:
                del self._uploads[mtype]
                self.counters["mission_upload_timeout"] += 1
                self._ack(up.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED, mtype)
            elif now - up.last_request_s >= self.item_timeout_s - 1e-9:
                self.counters["mission_rerequest"] += 1
                self._request(up, now)

    def cancel_all(self) -> None:
        """Forget uploads in progress (a reboot)."""
        self._uploads.clear()
        self._completed.clear()

    # ---- download
    def _on_request_list(self, msg: Any, now: float) -> None:
        mtype = int(msg.mission_type)
        src = self._src(msg)
        if mtype not in TYPES:
            self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        count = len(self.items(mtype))
        if mtype == MISSION and self.home_at_zero:
            count = max(count, 1)
        self.counters["mission_downloads"] += 1
        if not self.home_at_zero:
            self._sending[mtype] = (src, 0)
        self._send(mavlink.MAVLink_mission_count_message(src[0], src[1], count, mtype))

    def _on_request(self, msg: Any, now: float) -> None:
        mtype = int(msg.mission_type)
        src = self._src(msg)
        if mtype not in TYPES:
            self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        items = self.items(mtype)
        if mtype == MISSION and self.home_at_zero and not items:
            assert self._home_item is not None
            items = [self._home_item()]
        seq = int(msg.seq)
        if not self.home_at_zero:  # PX4: only inside a transfer, only the last or the next
            state = self._sending.get(mtype)
            if state is None or state[0] != src:
                self.counters["mission_request_ignored"] += 1
                self._text(2, "IGN MISSION_ITEM_REQUEST: No active transfer")
                return
            if seq not in (state[1] - 1, state[1]):
                del self._sending[mtype]
                self.counters["mission_request_unexpected"] += 1
                self._ack(src, mavlink.MAV_MISSION_ERROR, mtype)
                self._text(2, "WPM: REJ. CMD: Req. WP was unexpected")
                return
            self._sending[mtype] = (src, seq + 1)
        if not 0 <= seq < len(items):
            self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        # PX4 flags the item it flies; ArduPilot's read-back never does (current = 0)
        current = int(mtype == MISSION and seq == self._current() and not self.home_at_zero)
        as_int = msg.get_type() == "MISSION_REQUEST_INT"
        self._send(items[seq].to_msg(src, as_int=as_int, current=current))

    def _on_ack(self, msg: Any, now: float) -> None:
        mtype = int(msg.mission_type)
        sending = self._sending.get(mtype)
        if sending is not None and sending[0] == self._src(msg):
            del self._sending[mtype]  # PX4: the GCS closed its download
        up = self._uploads.get(mtype)
        if up is not None and up.partner == self._src(msg) and msg.type != 0:
            del self._uploads[mtype]
            self.counters["mission_upload_cancelled"] += 1

    def _on_clear(self, msg: Any, now: float) -> None:
        mtype = int(msg.mission_type)
        src = self._src(msg)
        if mtype != ALL and mtype not in TYPES:
            self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        for t in TYPES if mtype == ALL else (mtype,):
            self._uploads.pop(t, None)
            self.store.replace(t, [])
            self._on_change(t)
        self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mtype)

    def _on_partial(self, msg: Any, now: float) -> None:
        self._ack(self._src(msg), mavlink.MAV_MISSION_UNSUPPORTED, int(msg.mission_type))
