"""Flight modes per autopilot and vehicle type, and the HEARTBEAT fields that encode them.

ArduPilot sends its mode number in ``HEARTBEAT.custom_mode``; the numbers differ between
Copter, Plane and Rover (ArduCopter/mode.h, ArduPlane/mode.h, Rover/mode.h: gaps are numbers
that were retired, e.g. Copter 8/10/12, Rover 2). PX4 packs a main mode and a sub mode into
``custom_mode`` as the union ``px4_custom_mode`` of ``px4_custom_mode.h``: bytes
``[reserved, reserved, main_mode, sub_mode]`` little-endian, so
``custom_mode = main << 16 | sub << 24``. Both set ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` in
``base_mode``.

Besides the autopilots' own mode names, every table maps the roles the GCS needs
(:class:`Role`: mission, guided, hold, return, land, takeoff) to a mode, so the sequences in
:mod:`gcs.link.sequences` are written once.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType
from typing import Final

from pymavlink.dialects.v20 import common as mavlink

from gcs.link.errors import LinkError
from gcs.wire.modes import px4_custom_mode, px4_main_sub

__all__ = [
    "ARDUCOPTER_MODES",
    "ARDUPLANE_MODES",
    "ARDUROVER_MODES",
    "PX4_MODES",
    "Autopilot",
    "ModeTable",
    "Role",
    "VehicleKind",
    "autopilot_from_heartbeat",
    "kind_from_mav_type",
    "mode_table",
    "px4_custom_mode",
    "px4_main_sub",
]


class Autopilot(StrEnum):
    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    GENERIC = "generic"


class VehicleKind(StrEnum):
    COPTER = "copter"
    PLANE = "plane"
    ROVER = "rover"
    OTHER = "other"


class Role(StrEnum):
    """What the GCS wants a vehicle to do, whatever its autopilot calls it."""

    MISSION = "mission"  # fly the uploaded mission
    GUIDED = "guided"  # go where DO_REPOSITION / SET_POSITION_TARGET_GLOBAL_INT says
    HOLD = "hold"  # stop (rover) or loiter (aircraft) where it is
    RETURN = "return"  # return to launch
    LAND = "land"
    TAKEOFF = "takeoff"


_COPTER_TYPES = {
    mavlink.MAV_TYPE_QUADROTOR,
    mavlink.MAV_TYPE_COAXIAL,
    mavlink.MAV_TYPE_HELICOPTER,
    mavlink.MAV_TYPE_HEXAROTOR,
    mavlink.MAV_TYPE_OCTOROTOR,
    mavlink.MAV_TYPE_TRICOPTER,
    mavlink.MAV_TYPE_DODECAROTOR,
    mavlink.MAV_TYPE_DECAROTOR,
}
# MAV_TYPE 19..25 are the VTOL types (names changed across MAVLink versions); ArduPilot flies
# them as QuadPlanes (Plane modes)
_PLANE_TYPES = {mavlink.MAV_TYPE_FIXED_WING, *range(19, 26)}
_ROVER_TYPES = {mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_TYPE_SURFACE_BOAT}


def kind_from_mav_type(mav_type: int) -> VehicleKind:
    """Vehicle kind of a HEARTBEAT ``type`` (MAV_TYPE)."""
    if mav_type in _COPTER_TYPES:
        return VehicleKind.COPTER
    if mav_type in _PLANE_TYPES:
        return VehicleKind.PLANE
    if mav_type in _ROVER_TYPES:
        return VehicleKind.ROVER
    return VehicleKind.OTHER


def autopilot_from_heartbeat(mav_autopilot: int) -> Autopilot:
    """Autopilot family of a HEARTBEAT ``autopilot`` (MAV_AUTOPILOT)."""
    if mav_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Autopilot.ARDUPILOT
    if mav_autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return Autopilot.PX4
    return Autopilot.GENERIC


# ArduCopter/mode.h enum class Mode::Number
ARDUCOPTER_MODES: Final = MappingProxyType(
    {
        "STABILIZE": 0,
        "ACRO": 1,
        "ALT_HOLD": 2,
        "AUTO": 3,
        "GUIDED": 4,
        "LOITER": 5,
        "RTL": 6,
        "CIRCLE": 7,
        "LAND": 9,
        "DRIFT": 11,
        "SPORT": 13,
        "FLIP": 14,
        "AUTOTUNE": 15,
        "POSHOLD": 16,
        "BRAKE": 17,
        "THROW": 18,
        "AVOID_ADSB": 19,
        "GUIDED_NOGPS": 20,
        "SMART_RTL": 21,
        "FLOWHOLD": 22,
        "FOLLOW": 23,
        "ZIGZAG": 24,
        "SYSTEMID": 25,
        "AUTOROTATE": 26,
        "AUTO_RTL": 27,
        "TURTLE": 28,
        "RATE_ACRO": 29,
    }
)

# ArduPlane/mode.h enum class Mode::Number
ARDUPLANE_MODES: Final = MappingProxyType(
    {
        "MANUAL": 0,
        "CIRCLE": 1,
        "STABILIZE": 2,
        "TRAINING": 3,
        "ACRO": 4,
        "FBWA": 5,
        "FBWB": 6,
        "CRUISE": 7,
        "AUTOTUNE": 8,
        "AUTO": 10,
        "RTL": 11,
        "LOITER": 12,
        "TAKEOFF": 13,
        "AVOID_ADSB": 14,
        "GUIDED": 15,
        "INITIALISING": 16,
        "QSTABILIZE": 17,
        "QHOVER": 18,
        "QLOITER": 19,
        "QLAND": 20,
        "QRTL": 21,
        "QAUTOTUNE": 22,
        "QACRO": 23,
        "THERMAL": 24,
        "LOITER_ALT_QLAND": 25,
        "AUTOLAND": 26,
    }
)

# Rover/mode.h enum class Mode::Number
ARDUROVER_MODES: Final = MappingProxyType(
    {
        "MANUAL": 0,
        "ACRO": 1,
        "STEERING": 3,
        "HOLD": 4,
        "LOITER": 5,
        "FOLLOW": 6,
        "SIMPLE": 7,
        "DOCK": 8,
        "CIRCLE": 9,
        "AUTO": 10,
        "RTL": 11,
        "SMART_RTL": 12,
        "GUIDED": 15,
        "INITIALISING": 16,
    }
)

# px4_custom_mode.h: PX4_CUSTOM_MAIN_MODE_* and PX4_CUSTOM_SUB_MODE_{AUTO,POSCTL}_*
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 5, 6, 7
PX4_MAIN_RATTITUDE_LEGACY, PX4_MAIN_SIMPLE, PX4_MAIN_TERMINATION = 8, 9, 10

PX4_MODES: Final = MappingProxyType(
    {
        "MANUAL": (PX4_MAIN_MANUAL, 0),
        "ALTCTL": (PX4_MAIN_ALTCTL, 0),
        "POSCTL": (PX4_MAIN_POSCTL, 0),
        "POSCTL.ORBIT": (PX4_MAIN_POSCTL, 1),
        "POSCTL.SLOW": (PX4_MAIN_POSCTL, 2),
        "AUTO.READY": (PX4_MAIN_AUTO, 1),
        "AUTO.TAKEOFF": (PX4_MAIN_AUTO, 2),
        "AUTO.LOITER": (PX4_MAIN_AUTO, 3),
        "AUTO.MISSION": (PX4_MAIN_AUTO, 4),
        "AUTO.RTL": (PX4_MAIN_AUTO, 5),
        "AUTO.LAND": (PX4_MAIN_AUTO, 6),
        "AUTO.FOLLOW_TARGET": (PX4_MAIN_AUTO, 8),
        "AUTO.PRECLAND": (PX4_MAIN_AUTO, 9),
        "AUTO.VTOL_TAKEOFF": (PX4_MAIN_AUTO, 10),
        "ACRO": (PX4_MAIN_ACRO, 0),
        "OFFBOARD": (PX4_MAIN_OFFBOARD, 0),
        "STABILIZED": (PX4_MAIN_STABILIZED, 0),
        "RATTITUDE": (PX4_MAIN_RATTITUDE_LEGACY, 0),
        "TERMINATION": (PX4_MAIN_TERMINATION, 0),
    }
)


@dataclass(frozen=True)
class ModeTable:
    """The modes of one autopilot and vehicle kind: names <-> ``custom_mode`` numbers."""

    autopilot: Autopilot
    kind: VehicleKind
    numbers: MappingProxyType[str, int]
    roles: MappingProxyType[Role, str]

    def custom_mode(self, name: str | Role) -> int:
        """``custom_mode`` of a mode name (case-insensitive) or a :class:`Role`; raise on
        unknown names."""
        key = self.role_mode(name) if isinstance(name, Role) else name.upper()
        if key not in self.numbers:
            raise LinkError(
                f"{self.autopilot} {self.kind} has no mode {name!r}; "
                f"known: {', '.join(sorted(self.numbers))}"
            )
        return self.numbers[key]

    def name(self, custom_mode: int) -> str:
        """Mode name of a HEARTBEAT ``custom_mode``, or ``"MODE(n)"`` when unknown."""
        for name, number in self.numbers.items():
            if number == custom_mode:
                return name
        if self.autopilot is Autopilot.PX4:
            main, sub = px4_main_sub(custom_mode)
            for name, number in self.numbers.items():  # sub mode not always set (e.g. MANUAL)
                if px4_main_sub(number) == (main, 0) and sub == 0:
                    return name
            return f"PX4({main}.{sub})"
        return f"MODE({custom_mode})"

    def role_mode(self, role: Role) -> str:
        if role not in self.roles:
            raise LinkError(f"{self.autopilot} {self.kind} has no mode for {role}")
        return self.roles[role]

    def is_role(self, custom_mode: int, role: Role) -> bool:
        return role in self.roles and self.numbers[self.roles[role]] == custom_mode

    def set_mode_params(self, name: str | Role) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE params 1-3 for a mode name or role.

        ArduPilot: (CUSTOM_MODE_ENABLED, mode number, 0). PX4: (CUSTOM_MODE_ENABLED, main, sub),
        which is what QGroundControl and MAVSDK send.
        """
        custom = self.custom_mode(name)
        flag = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.autopilot is Autopilot.PX4:
            main, sub = px4_main_sub(custom)
            return flag, float(main), float(sub)
        return flag, float(custom), 0.0


def _table(
    autopilot: Autopilot, kind: VehicleKind, numbers: dict[str, int], roles: dict[Role, str]
) -> ModeTable:
    for role, mode in roles.items():
        assert mode in numbers, (role, mode)
    return ModeTable(autopilot, kind, MappingProxyType(numbers), MappingProxyType(roles))


_AP_ROLES_COPTER = {
    Role.MISSION: "AUTO",
    Role.GUIDED: "GUIDED",
    Role.HOLD: "LOITER",
    Role.RETURN: "RTL",
    Role.LAND: "LAND",
    Role.TAKEOFF: "GUIDED",  # Copter takes off in GUIDED with MAV_CMD_NAV_TAKEOFF
}
_AP_ROLES_PLANE = {
    Role.MISSION: "AUTO",
    Role.GUIDED: "GUIDED",
    Role.HOLD: "LOITER",
    Role.RETURN: "RTL",
    Role.LAND: "AUTOLAND",
    Role.TAKEOFF: "TAKEOFF",
}
_AP_ROLES_ROVER = {
    Role.MISSION: "AUTO",
    Role.GUIDED: "GUIDED",
    Role.HOLD: "HOLD",
    Role.RETURN: "RTL",
}
_PX4_ROLES = {
    Role.MISSION: "AUTO.MISSION",
    Role.GUIDED: "AUTO.LOITER",  # PX4 flies DO_REPOSITION in Hold (AUTO.LOITER)
    Role.HOLD: "AUTO.LOITER",
    Role.RETURN: "AUTO.RTL",
    Role.LAND: "AUTO.LAND",
    Role.TAKEOFF: "AUTO.TAKEOFF",
}
_PX4_NUMBERS = {name: px4_custom_mode(m, s) for name, (m, s) in PX4_MODES.items()}

_TABLES = {
    (Autopilot.ARDUPILOT, VehicleKind.COPTER): _table(
        Autopilot.ARDUPILOT, VehicleKind.COPTER, dict(ARDUCOPTER_MODES), _AP_ROLES_COPTER
    ),
    (Autopilot.ARDUPILOT, VehicleKind.PLANE): _table(
        Autopilot.ARDUPILOT, VehicleKind.PLANE, dict(ARDUPLANE_MODES), _AP_ROLES_PLANE
    ),
    (Autopilot.ARDUPILOT, VehicleKind.ROVER): _table(
        Autopilot.ARDUPILOT, VehicleKind.ROVER, dict(ARDUROVER_MODES), _AP_ROLES_ROVER
    ),
}
for _kind in (VehicleKind.COPTER, VehicleKind.PLANE, VehicleKind.ROVER, VehicleKind.OTHER):
    _roles = dict(_PX4_ROLES)
    if _kind is VehicleKind.ROVER:
        _roles.pop(Role.TAKEOFF)
        _roles.pop(Role.LAND)
    _TABLES[(Autopilot.PX4, _kind)] = _table(Autopilot.PX4, _kind, _PX4_NUMBERS, _roles)


def mode_table(autopilot: Autopilot, kind: VehicleKind) -> ModeTable:
    """The mode table of an autopilot and vehicle kind; raise when there is none."""
    table = _TABLES.get((autopilot, kind))
    if table is None:
        raise LinkError(f"no flight-mode table for a {kind} running {autopilot}")
    return table
