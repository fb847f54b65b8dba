"""MAVLink messages <-> the link layer's domain values: the one place that reads raw fields.

Incoming messages are converted by :func:`decode` through the ``{message type: converter}``
table :data:`DECODERS`; a converter returns a frozen dataclass in SI units with the unit in
every name, or raises :class:`InvalidMessage` when a field is impossible (NaN or infinite
where a number is needed, a latitude beyond 90 degrees, ...). The caller counts and drops
those. Mission items go the other way too (:meth:`MissionItem.to_mavlink`), and every
outgoing command is built by :func:`command_long` / :func:`command_int` here.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "DECODERS",
    "PAYLOAD_TYPES",
    "AutopilotVersion",
    "CommandAck",
    "ExtendedState",
    "Footprint",
    "FootprintRates",
    "FtpReply",
    "GlobalPosition",
    "GpsRaw",
    "Heartbeat",
    "HomePosition",
    "InvalidMessage",
    "MissionAck",
    "MissionCount",
    "MissionCurrent",
    "MissionItem",
    "MissionItemReached",
    "MissionRequest",
    "ParamValue",
    "StatusText",
    "SysStatus",
    "ThreatDetection",
    "VfrHud",
    "decode",
    "deg_e7",
    "enum_name",
    "param_number",
    "param_wire_value",
]

Message = Any  # a pymavlink MAVLink_message (untyped upstream)


class InvalidMessage(ValueError):
    """A well-framed message whose fields make no sense (counted and dropped)."""


def enum_name(enum: str, value: int) -> str:
    """Name of a MAVLink enum value (``enum_name("MAV_RESULT", 4) == "MAV_RESULT_FAILED"``)."""
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum}({value})"


def _finite(msg: Message, *names: str) -> None:
    for name in names:
        v = getattr(msg, name)
        if not math.isfinite(v):
            raise InvalidMessage(f"{msg.get_type()}.{name} is {v}")


def _lat_lon(msg: Message, lat: str, lon: str) -> tuple[float, float]:
    la, lo = getattr(msg, lat) * 1e-7, getattr(msg, lon) * 1e-7
    if not (-90.0 <= la <= 90.0 and -180.0 <= lo <= 180.0):
        raise InvalidMessage(f"{msg.get_type()}: position ({la}, {lo}) is off the globe")
    return la, lo


def _f32(x: float) -> float:
    """``x`` as the nearest float32 (what a MAVLink float field holds)."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


# ---------------------------------------------------------------------------------------------
# domain values


@dataclass(frozen=True)
class Heartbeat:
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass(frozen=True)
class GlobalPosition:
    time_boot_s: float
    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float
    relative_altitude_m: float
    velocity_north_m_s: float
    velocity_east_m_s: float
    velocity_down_m_s: float
    heading_deg: float | None  # None: unknown (UINT16_MAX on the wire)

    @property
    def ground_speed_m_s(self) -> float:
        return math.hypot(self.velocity_north_m_s, self.velocity_east_m_s)


@dataclass(frozen=True)
class GpsRaw:
    fix_type: int
    satellites_visible: int
    latitude_deg: float
    longitude_deg: float


@dataclass(frozen=True)
class Attitude:
    time_boot_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float  # MAVLink: clockwise from north (NED)


@dataclass(frozen=True)
class VfrHud:
    airspeed_m_s: float
    groundspeed_m_s: float
    heading_deg: float
    throttle_pct: int
    altitude_m: float
    climb_m_s: float


@dataclass(frozen=True)
class SysStatus:
    voltage_v: float | None
    current_a: float | None
    battery_remaining_pct: int | None
    drop_rate_comm_pct: float
    sensors_present: int = 0  # MAV_SYS_STATUS_SENSOR bits
    sensors_enabled: int = 0
    sensors_health: int = 0

    @property
    def prearm_ok(self) -> bool | None:
        """The autopilot's pre-arm checks pass (MAV_SYS_STATUS_PREARM_CHECK healthy); None
        when it does not report them."""
        bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if not self.sensors_present & bit:
            return None
        return bool(self.sensors_health & bit)


@dataclass(frozen=True)
class BatteryStatus:
    remaining_pct: int | None
    current_a: float | None


@dataclass(frozen=True)
class HomePosition:
    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float


@dataclass(frozen=True)
class ExtendedState:
    vtol_state: int
    landed_state: int  # MAV_LANDED_STATE


@dataclass(frozen=True)
class MissionCurrent:
    seq: int
    total: int | None  # None: not reported
    mission_state: int  # MISSION_STATE (0 unknown)


@dataclass(frozen=True)
class FtpReply:
    """A FILE_TRANSFER_PROTOCOL message's payload (MAVLink FTP), as the vehicle sent it."""

    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes
    target_system: int
    target_component: int


@dataclass(frozen=True)
class MissionItemReached:
    seq: int


@dataclass(frozen=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True)
class CommandAck:
    command: int
    result: int
    progress: int
    target_system: int
    target_component: int

    @property
    def result_name(self) -> str:
        return enum_name("MAV_RESULT", self.result)


@dataclass(frozen=True)
class AutopilotVersion:
    capabilities: int
    flight_sw_version: int
    uid: int

    def has(self, capability: int) -> bool:
        return bool(self.capabilities & capability)


@dataclass(frozen=True)
class SystemTime:
    time_unix_s: float
    time_boot_s: float


@dataclass(frozen=True)
class ParamValue:
    """A PARAM_VALUE. ``value`` as sent (a float; PX4 integer parameters travel bytewise,
    see :func:`param_wire_value`)."""

    name: str
    value: float
    param_type: int  # MAV_PARAM_TYPE
    index: int
    count: int


_INT_PARAM_TYPES = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


def param_wire_value(value: float, param_type: int, *, bytewise: bool) -> float:
    """The float a PARAM_SET carries: the number itself (ArduPilot, any REAL32), or for PX4's
    integer parameters the integer's bytes reinterpreted as a float32."""
    fmt = _INT_PARAM_TYPES.get(param_type)
    if not bytewise or fmt is None:
        return float(value)
    raw = struct.pack(fmt, int(value)).ljust(4, b"\0")
    return float(struct.unpack("<f", raw)[0])


def param_number(value: float, param_type: int, *, bytewise: bool) -> float:
    """The inverse of :func:`param_wire_value`: the parameter's number."""
    fmt = _INT_PARAM_TYPES.get(param_type)
    if not bytewise or fmt is None:
        return float(value)
    raw = struct.pack("<f", value)[: struct.calcsize(fmt)]
    return float(struct.unpack(fmt, raw)[0])


@dataclass(frozen=True)
class MissionCount:
    count: int
    mission_type: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class MissionRequest:
    seq: int
    mission_type: int
    target_system: int
    target_component: int
    int_variant: bool  # MISSION_REQUEST_INT (True) or the deprecated MISSION_REQUEST


@dataclass(frozen=True)
class MissionAck:
    result: int  # MAV_MISSION_RESULT
    mission_type: int
    target_system: int
    target_component: int

    @property
    def result_name(self) -> str:
        return enum_name("MAV_MISSION_RESULT", self.result)


@dataclass(frozen=True)
class MissionItem:
    """One mission item as it travels in MISSION_ITEM_INT.

    ``x``/``y`` are degE7 integers in global frames (latitude/longitude); params are stored as
    float32, so an item read back from a vehicle compares equal to the one sent
    (:meth:`matches`, which also takes NaN == NaN: NaN means "default" in many MAV_CMDs).
    """

    command: int
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: bool = True
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    def __post_init__(self) -> None:
        for name in ("param1", "param2", "param3", "param4", "z"):
            object.__setattr__(self, name, _f32(float(getattr(self, name))))
        if not (-(2**31) <= self.x < 2**31 and -(2**31) <= self.y < 2**31):
            raise InvalidMessage(f"mission item x/y out of int32: {self.x}, {self.y}")

    # constructors -----------------------------------------------------------------------
    @classmethod
    def waypoint(
        cls,
        latitude_deg: float,
        longitude_deg: float,
        altitude_m: float,
        *,
        hold_s: float = 0.0,
        acceptance_radius_m: float = 0.0,
        pass_radius_m: float = 0.0,
        yaw_deg: float = math.nan,
        frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    ) -> MissionItem:
        return cls(
            mavlink.MAV_CMD_NAV_WAYPOINT,
            frame,
            hold_s,
            acceptance_radius_m,
            pass_radius_m,
            yaw_deg,
            *deg_e7(latitude_deg, longitude_deg),
            altitude_m,
        )

    @classmethod
    def takeoff(
        cls,
        altitude_m: float,
        *,
        latitude_deg: float = 0.0,
        longitude_deg: float = 0.0,
        pitch_deg: float = 15.0,
        frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    ) -> MissionItem:
        return cls(
            mavlink.MAV_CMD_NAV_TAKEOFF,
            frame,
            pitch_deg,
            0.0,
            0.0,
            math.nan,
            *deg_e7(latitude_deg, longitude_deg),
            altitude_m,
        )

    @classmethod
    def change_speed(cls, speed_m_s: float, *, ground: bool = True) -> MissionItem:
        return cls(
            mavlink.MAV_CMD_DO_CHANGE_SPEED,
            mavlink.MAV_FRAME_MISSION,
            1.0 if ground else 0.0,
            speed_m_s,
            -1.0,
            0.0,
        )

    @classmethod
    def return_to_launch(cls) -> MissionItem:
        return cls(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_FRAME_MISSION)

    # accessors --------------------------------------------------------------------------
    @property
    def latitude_deg(self) -> float:
        return self.x * 1e-7

    @property
    def longitude_deg(self) -> float:
        return self.y * 1e-7

    @property
    def altitude_m(self) -> float:
        return self.z

    @property
    def is_navigation(self) -> bool:
        return bool(self.command < mavlink.MAV_CMD_NAV_LAST)

    def matches(self, other: MissionItem) -> bool:
        """Equal field by field, NaN equal to NaN."""
        if not isinstance(other, MissionItem):
            return False
        for name in ("param1", "param2", "param3", "param4", "z"):
            a, b = getattr(self, name), getattr(other, name)
            if not (a == b or (math.isnan(a) and math.isnan(b))):
                return False
        return (self.command, self.frame, self.x, self.y, self.autocontinue, self.mission_type) == (
            other.command,
            other.frame,
            other.x,
            other.y,
            other.autocontinue,
            other.mission_type,
        )

    def to_mavlink(
        self, target_system: int, target_component: int, seq: int, *, current: bool = False
    ) -> Message:
        return mavlink.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            seq,
            self.frame,
            self.command,
            int(current),
            int(self.autocontinue),
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )


def deg_e7(latitude_deg: float, longitude_deg: float) -> tuple[int, int]:
    """A position as MAVLink's ``int32`` degrees * 1e7; :class:`InvalidMessage` when it is not
    finite or off the globe."""
    if not (math.isfinite(latitude_deg) and math.isfinite(longitude_deg)):
        raise InvalidMessage(f"position ({latitude_deg}, {longitude_deg}) is not finite")
    if not (-90.0 <= latitude_deg <= 90.0 and -180.0 <= longitude_deg <= 180.0):
        raise InvalidMessage(f"position ({latitude_deg}, {longitude_deg}) is off the globe")
    return round(latitude_deg * 1e7), round(longitude_deg * 1e7)


# ---------------------------------------------------------------------------------------------
# converters: raw pymavlink message -> domain value


def _heartbeat(m: Message) -> Heartbeat:
    return Heartbeat(m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status)


def _global_position(m: Message) -> GlobalPosition:
    la, lo = _lat_lon(m, "lat", "lon")
    return GlobalPosition(
        time_boot_s=m.time_boot_ms * 1e-3,
        latitude_deg=la,
        longitude_deg=lo,
        altitude_amsl_m=m.alt * 1e-3,
        relative_altitude_m=m.relative_alt * 1e-3,
        velocity_north_m_s=m.vx * 1e-2,
        velocity_east_m_s=m.vy * 1e-2,
        velocity_down_m_s=m.vz * 1e-2,
        heading_deg=None if m.hdg == 65535 else m.hdg * 1e-2,
    )


def _gps_raw(m: Message) -> GpsRaw:
    la, lo = _lat_lon(m, "lat", "lon")
    return GpsRaw(m.fix_type, m.satellites_visible, la, lo)


def _attitude(m: Message) -> Attitude:
    _finite(m, "roll", "pitch", "yaw")
    return Attitude(m.time_boot_ms * 1e-3, m.roll, m.pitch, m.yaw)


def _vfr_hud(m: Message) -> VfrHud:
    _finite(m, "airspeed", "groundspeed", "alt", "climb")
    return VfrHud(m.airspeed, m.groundspeed, float(m.heading), m.throttle, m.alt, m.climb)


def _sys_status(m: Message) -> SysStatus:
    return SysStatus(
        voltage_v=None if m.voltage_battery == 65535 else m.voltage_battery * 1e-3,
        current_a=None if m.current_battery == -1 else m.current_battery * 1e-2,
        battery_remaining_pct=None if m.battery_remaining == -1 else m.battery_remaining,
        drop_rate_comm_pct=m.drop_rate_comm * 1e-2,
        sensors_present=int(m.onboard_control_sensors_present),
        sensors_enabled=int(m.onboard_control_sensors_enabled),
        sensors_health=int(m.onboard_control_sensors_health),
    )


def _battery_status(m: Message) -> BatteryStatus:
    return BatteryStatus(
        remaining_pct=None if m.battery_remaining == -1 else m.battery_remaining,
        current_a=None if m.current_battery == -1 else m.current_battery * 1e-2,
    )


def _home_position(m: Message) -> HomePosition:
    la, lo = _lat_lon(m, "latitude", "longitude")
    return HomePosition(la, lo, m.altitude * 1e-3)


def _extended_sys_state(m: Message) -> ExtendedState:
    return ExtendedState(m.vtol_state, m.landed_state)


def _ftp(m: Message) -> FtpReply:
    raw = bytes(m.payload)
    if len(raw) < 12:
        raise InvalidMessage("FILE_TRANSFER_PROTOCOL: payload shorter than its header")
    seq, session, opcode, size, req_opcode, burst, _pad, offset = struct.unpack_from(
        "<HBBBBBBI", raw
    )
    if size > len(raw) - 12:
        raise InvalidMessage(f"FILE_TRANSFER_PROTOCOL: size {size} > {len(raw) - 12} bytes")
    return FtpReply(
        seq, session, opcode, size, req_opcode, burst, offset, raw[12 : 12 + size],
        m.target_system, m.target_component,
    )  # fmt: skip


def _mission_current(m: Message) -> MissionCurrent:
    total = getattr(m, "total", 0)
    state = getattr(m, "mission_state", 0)
    return MissionCurrent(m.seq, None if total in (0, 65535) else total, state)


def _mission_item_reached(m: Message) -> MissionItemReached:
    return MissionItemReached(m.seq)


def _statustext(m: Message) -> StatusText:
    text = m.text
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    return StatusText(m.severity, text.rstrip("\x00"))


def _known(enum: str, *extra: int) -> frozenset[int]:
    """The values of a MAVLink enum (its ENUM_END left out), and ``extra`` ones newer than
    the dialect."""
    values = mavlink.enums[enum]
    return frozenset(k for k, v in values.items() if not v.name.endswith("_ENUM_END")) | set(extra)


MISSION_RESULTS: Final = _known("MAV_MISSION_RESULT")
MISSION_TYPES: Final = _known("MAV_MISSION_TYPE")
COMMAND_RESULTS: Final = _known("MAV_RESULT", 6)  # 6: MAV_RESULT_CANCELLED
MAX_RADIUS_M: Final = 50_000.0  # a footprint's or a detected zone's radius beyond this is absurd
MAX_MULTIPLIER: Final = 1e6  # a zone's exposure multiplier beyond this is absurd


def _one_of(m: Message, name: str, known: frozenset[int], default: int = 0) -> None:
    v = getattr(m, name, default)
    if v not in known:
        raise InvalidMessage(f"{m.get_type()}.{name} = {v} is not a value MAVLink defines")


def _command_ack(m: Message) -> CommandAck:
    _one_of(m, "result", COMMAND_RESULTS)
    return CommandAck(
        m.command,
        m.result,
        getattr(m, "progress", 0),
        getattr(m, "target_system", 0),
        getattr(m, "target_component", 0),
    )


def _autopilot_version(m: Message) -> AutopilotVersion:
    return AutopilotVersion(m.capabilities, m.flight_sw_version, m.uid)


def _system_time(m: Message) -> SystemTime:
    return SystemTime(m.time_unix_usec * 1e-6, m.time_boot_ms * 1e-3)


def _param_value(m: Message) -> ParamValue:
    name = m.param_id
    if isinstance(name, bytes):
        name = name.decode("ascii", errors="replace")
    return ParamValue(name.rstrip("\x00"), m.param_value, m.param_type, m.param_index,
                      m.param_count)  # fmt: skip


def _mission_count(m: Message) -> MissionCount:
    _one_of(m, "mission_type", MISSION_TYPES)
    return MissionCount(m.count, getattr(m, "mission_type", 0), m.target_system, m.target_component)


def _mission_request_int(m: Message) -> MissionRequest:
    _one_of(m, "mission_type", MISSION_TYPES)
    return MissionRequest(
        m.seq, getattr(m, "mission_type", 0), m.target_system, m.target_component, True
    )


def _mission_request(m: Message) -> MissionRequest:
    _one_of(m, "mission_type", MISSION_TYPES)
    return MissionRequest(
        m.seq, getattr(m, "mission_type", 0), m.target_system, m.target_component, False
    )


def _mission_ack(m: Message) -> MissionAck:
    _one_of(m, "type", MISSION_RESULTS)
    _one_of(m, "mission_type", MISSION_TYPES)
    return MissionAck(m.type, getattr(m, "mission_type", 0), m.target_system, m.target_component)


@dataclass(frozen=True)
class ReceivedItem:
    """A MISSION_ITEM(_INT) as received: its seq and target, and the item itself."""

    seq: int
    target_system: int
    target_component: int
    item: MissionItem


def _mission_item_int(m: Message) -> ReceivedItem:
    item = MissionItem(
        m.command,
        m.frame,
        m.param1,
        m.param2,
        m.param3,
        m.param4,
        m.x,
        m.y,
        m.z,
        bool(m.autocontinue),
        getattr(m, "mission_type", 0),
    )
    return ReceivedItem(m.seq, m.target_system, m.target_component, item)


def _mission_item(m: Message) -> ReceivedItem:
    """Deprecated float MISSION_ITEM: degrees as floats in global frames."""
    _finite(m, "x", "y")
    frame = m.frame
    x, y = m.x, m.y
    global_float = {
        mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
    if frame in global_float:
        frame = global_float[frame]
        xi, yi = deg_e7(x, y)
    else:
        xi, yi = int(x), int(y)
    item = MissionItem(
        m.command, frame, m.param1, m.param2, m.param3, m.param4, xi, yi, m.z,
        bool(m.autocontinue), getattr(m, "mission_type", 0),
    )  # fmt: skip
    return ReceivedItem(m.seq, m.target_system, m.target_component, item)


# ---------------------------------------------------------------------------------------------
# Outrider's payload messages (gcs/wire/dialect/outrider.xml), sent by a UAV's onboard computer

INT16_MAX = 32767


@dataclass(frozen=True)
class ThreatDetection:
    sysid: int  # the vehicle the payload rides on
    time_boot_s: float
    detection_seq: int
    threat_id: int
    latitude_deg: float
    longitude_deg: float
    radius_m: float
    multiplier: float
    confidence: float


@dataclass(frozen=True)
class Footprint:
    sysid: int
    time_boot_s: float
    footprint_seq: int
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    radius_m: float
    quality: float
    mean_log_rate: float | None  # None: not measured (NaN on the wire)
    n_detections: int
    rate_chunks: int


@dataclass(frozen=True)
class FootprintRates:
    sysid: int
    footprint_seq: int
    row0: int
    col0: int
    rows: int
    cols: int
    first: int
    chunk: int
    log_rates: tuple[float | None, ...]  # per window cell from ``first``; None: not observed


def _unit_interval(m: Message, *names: str) -> None:
    for name in names:
        v = getattr(m, name)
        if not (math.isfinite(v) and 0.0 <= v <= 1.0):
            raise InvalidMessage(f"{m.get_type()}.{name} = {v} is outside 0..1")


def _positive(m: Message, *names: str) -> None:
    for name in names:
        v = getattr(m, name)
        if not (math.isfinite(v) and v > 0.0):
            raise InvalidMessage(f"{m.get_type()}.{name} = {v} is not a positive number")


def _at_most(m: Message, name: str, limit: float) -> None:
    v = getattr(m, name)
    if v > limit:
        raise InvalidMessage(f"{m.get_type()}.{name} = {v} is beyond {limit:g}")


def _threat_detection(m: Message) -> ThreatDetection:
    la, lo = _lat_lon(m, "lat", "lon")
    _positive(m, "radius")
    _at_most(m, "radius", MAX_RADIUS_M)
    _unit_interval(m, "confidence")
    if not (math.isfinite(m.multiplier) and 1.0 <= m.multiplier <= MAX_MULTIPLIER):
        raise InvalidMessage(
            f"OUTRIDER_THREAT_DETECTION.multiplier = {m.multiplier} is outside "
            f"1..{MAX_MULTIPLIER:g}"
        )
    return ThreatDetection(
        m.get_srcSystem(), m.time_boot_ms * 1e-3, m.detection_seq, m.threat_id, la, lo,
        m.radius, m.multiplier, m.confidence,
    )  # fmt: skip


def _footprint(m: Message) -> Footprint:
    la, lo = _lat_lon(m, "lat", "lon")
    _finite(m, "alt")
    _positive(m, "radius")
    _at_most(m, "radius", MAX_RADIUS_M)
    _unit_interval(m, "quality")
    rate = m.mean_log_rate
    if math.isinf(rate):
        raise InvalidMessage("OUTRIDER_FOOTPRINT.mean_log_rate is infinite")
    return Footprint(
        m.get_srcSystem(), m.time_boot_ms * 1e-3, m.footprint_seq, la, lo, m.alt, m.radius,
        m.quality, None if math.isnan(rate) else rate, m.n_detections, m.rate_chunks,
    )  # fmt: skip


def _footprint_rates(m: Message) -> FootprintRates:
    values = list(m.values)
    if not 0 <= m.count <= len(values):
        raise InvalidMessage(f"OUTRIDER_FOOTPRINT_RATES.count = {m.count} > {len(values)}")
    if m.rows == 0 or m.cols == 0 or m.first + m.count > m.rows * m.cols:
        raise InvalidMessage(
            f"OUTRIDER_FOOTPRINT_RATES: {m.count} values from {m.first} do not fit a "
            f"{m.rows}x{m.cols} window"
        )
    rates = tuple(None if v == INT16_MAX else v * 1e-3 for v in values[: m.count])
    return FootprintRates(
        m.get_srcSystem(), m.footprint_seq, m.row0, m.col0, m.rows, m.cols, m.first, m.chunk,
        rates,
    )  # fmt: skip


PAYLOAD_TYPES = (ThreatDetection, Footprint, FootprintRates)

DECODERS: Final[dict[str, Callable[[Message], object]]] = {
    "OUTRIDER_THREAT_DETECTION": _threat_detection,
    "OUTRIDER_FOOTPRINT": _footprint,
    "OUTRIDER_FOOTPRINT_RATES": _footprint_rates,
    "HEARTBEAT": _heartbeat,
    "GLOBAL_POSITION_INT": _global_position,
    "GPS_RAW_INT": _gps_raw,
    "ATTITUDE": _attitude,
    "VFR_HUD": _vfr_hud,
    "SYS_STATUS": _sys_status,
    "BATTERY_STATUS": _battery_status,
    "HOME_POSITION": _home_position,
    "EXTENDED_SYS_STATE": _extended_sys_state,
    "MISSION_CURRENT": _mission_current,
    "FILE_TRANSFER_PROTOCOL": _ftp,
    "MISSION_ITEM_REACHED": _mission_item_reached,
    "STATUSTEXT": _statustext,
    "COMMAND_ACK": _command_ack,
    "AUTOPILOT_VERSION": _autopilot_version,
    "SYSTEM_TIME": _system_time,
    "PARAM_VALUE": _param_value,
    "MISSION_COUNT": _mission_count,
    "MISSION_REQUEST_INT": _mission_request_int,
    "MISSION_REQUEST": _mission_request,
    "MISSION_ACK": _mission_ack,
    "MISSION_ITEM_INT": _mission_item_int,
    "MISSION_ITEM": _mission_item,
}


def decode(msg: Message) -> object | None:
    """The domain value of a raw message, None when the link layer does not use that type.

    Raises :class:`InvalidMessage` for impossible field values.
    """
    converter = DECODERS.get(msg.get_type())
    if converter is None:
        return None
    return converter(msg)


# ---------------------------------------------------------------------------------------------
# outgoing commands


def command_long(
    target_system: int,
    target_component: int,
    command: int,
    params: tuple[float, ...] = (),
    *,
    confirmation: int = 0,
) -> Message:
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    if len(p) != 7:
        raise ValueError(f"a COMMAND_LONG has 7 params, got {len(params)}")
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, command, min(confirmation, 255), *p
    )


def command_int(
    target_system: int,
    target_component: int,
    command: int,
    *,
    frame: int = mavlink.MAV_FRAME_GLOBAL_INT,
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    latitude_deg: float = 0.0,
    longitude_deg: float = 0.0,
    altitude_m: float = 0.0,
) -> Message:
    x, y = deg_e7(latitude_deg, longitude_deg)
    return mavlink.MAVLink_command_int_message(
        target_system, target_component, frame, command, 0, 0, *params, x, y, altitude_m
    )
