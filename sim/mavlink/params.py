"""The small, real parameter set of the simulated autopilots (names as ArduPilot and PX4 use
them), served over the MAVLink parameter protocol.

Values that drive the simulation: the cruise speed (``WPNAV_SPEED`` [cm/s] on Copter,
``AIRSPEED_CRUISE`` on Plane, ``CRUISE_SPEED`` on Rover; ``MPC_XY_CRUISE``, ``FW_AIRSPD_TRIM``,
``GND_SPEED_TRIM`` on PX4), the waypoint acceptance radius, the RTL / takeoff altitudes, the
GCS failsafe (``FS_GCS_ENABLE`` -- ``FS_GCS_ENABL`` on Plane, as ArduPlane spells it -- with
``FS_GCS_TIMEOUT`` / ``FS_LONG_TIMEOUT`` / ``FS_TIMEOUT``; PX4 ``NAV_DLL_ACT`` with
``COM_DL_LOSS_T``) and the system id (``SYSID_THISMAV`` / ``MAV_SYS_ID``, applied at the next
reboot). Defaults follow PARAMETERS.md where it has a number (speeds, turn radius), else the
autopilots' own defaults; the GCS failsafe timeout is 5 s everywhere.

On the wire, ArduPilot sends integer parameters as their value cast to float ("C cast"); PX4
sends the integer's bytes in the float field ("bytewise") -- :meth:`ParamStore.encode`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = ["ParamSpec", "ParamStore", "default_params"]

# MAV_PARAM_TYPE
UINT8, INT8, UINT16, INT16, UINT32, INT32, REAL32 = 1, 2, 3, 4, 5, 6, 9
_INT_RANGE = {
    UINT8: (0, 255),
    INT8: (-128, 127),
    UINT16: (0, 65535),
    INT16: (-32768, 32767),
    UINT32: (0, 2**32 - 1),
    INT32: (-(2**31), 2**31 - 1),
}


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    ptype: int = REAL32
    low: float = -math.inf
    high: float = math.inf
    doc: str = ""


def _common_ardupilot(sysid: int) -> list[ParamSpec]:
    return [
        ParamSpec("SYSID_THISMAV", sysid, INT16, 1, 255, "system id (applied at reboot)"),
        ParamSpec("SYSID_MYGCS", 255, INT16, 1, 255, "the GCS whose heartbeats count"),
        ParamSpec("FENCE_ENABLE", 0, INT8, 0, 1, "geofence (stored, not enforced)"),
    ]


def default_params(autopilot: str, kind: str, sysid: int) -> list[ParamSpec]:
    """The parameter set of a simulated ``autopilot`` on a ``kind`` of vehicle."""
    if autopilot == "px4":
        common = [
            ParamSpec("MAV_SYS_ID", sysid, INT32, 1, 255, "system id (applied at reboot)"),
            ParamSpec(
                "NAV_DLL_ACT", 0, INT32, 0, 6, "GCS link loss: 0 off, 1 hold, 2 return, 3 land"
            ),
            ParamSpec("COM_DL_LOSS_T", 5, INT32, 1, 300, "GCS link loss timeout [s]"),
            ParamSpec("COM_OF_LOSS_T", 1.0, REAL32, 0, 60, "offboard setpoint timeout [s]"),
            ParamSpec("NAV_ACC_RAD", 10.0, REAL32, 0.05, 200, "acceptance radius [m]"),
            ParamSpec("MIS_TAKEOFF_ALT", 10.0, REAL32, 0, 1000, "takeoff altitude [m]"),
            ParamSpec("RTL_RETURN_ALT", 60.0, REAL32, 0, 1000, "return altitude [m]"),
        ]
        if kind == "multicopter":
            return [*common, ParamSpec("MPC_XY_CRUISE", 12.0, REAL32, 1, 20, "cruise [m/s]")]
        if kind == "fixed_wing":
            return [*common, ParamSpec("FW_AIRSPD_TRIM", 30.0, REAL32, 10, 60, "airspeed [m/s]")]
        return [*common, ParamSpec("GND_SPEED_TRIM", 10.0, REAL32, 0.1, 20, "speed [m/s]")]
    common = _common_ardupilot(sysid)
    if kind == "multicopter":
        return [
            *common,
            ParamSpec("AUTO_OPTIONS", 0, INT32, 0, 255, "bit 0: arming in AUTO allowed"),
            ParamSpec("FS_GCS_ENABLE", 0, INT8, 0, 7, "GCS failsafe: 0 off, else RTL"),
            ParamSpec("FS_GCS_TIMEOUT", 5.0, REAL32, 2, 120, "GCS failsafe timeout [s]"),
            ParamSpec("RTL_ALT", 1500.0, REAL32, 200, 300000, "RTL altitude [cm]"),
            ParamSpec("WPNAV_RADIUS", 200.0, REAL32, 5, 1000, "waypoint radius [cm]"),
            ParamSpec("WPNAV_SPEED", 1200.0, REAL32, 20, 2000, "waypoint speed [cm/s]"),
        ]
    if kind == "fixed_wing":
        return [
            *common,
            ParamSpec("AIRSPEED_CRUISE", 30.0, REAL32, 5, 100, "cruise airspeed [m/s]"),
            ParamSpec("FS_GCS_ENABL", 0, INT8, 0, 2, "GCS failsafe: 0 off, else RTL"),
            ParamSpec("FS_LONG_TIMEOUT", 5.0, REAL32, 1, 300, "GCS failsafe timeout [s]"),
            ParamSpec("RTL_ALTITUDE", 100.0, REAL32, -1, 32767, "RTL altitude [m]"),
            ParamSpec("TKOFF_ALT", 50.0, REAL32, 0, 1000, "takeoff altitude [m]"),
            ParamSpec("WP_LOITER_RAD", 150, INT16, -32767, 32767, "loiter radius [m]"),
            ParamSpec("WP_RADIUS", 90, INT16, 1, 32767, "waypoint radius [m]"),
        ]
    return [
        *common,
        ParamSpec("CRUISE_SPEED", 10.0, REAL32, 0, 100, "cruise speed [m/s]"),
        ParamSpec("FS_ACTION", 2, INT8, 0, 6, "failsafe action: 1 RTL, 2 Hold"),
        ParamSpec("FS_GCS_ENABLE", 0, INT8, 0, 2, "GCS failsafe: 0 off, else FS_ACTION"),
        ParamSpec("FS_TIMEOUT", 5.0, REAL32, 1, 100, "GCS failsafe timeout [s]"),
        ParamSpec("WP_RADIUS", 2.0, REAL32, 0, 100, "waypoint radius [m]"),
    ]


class ParamStore:
    """Values of a parameter set, by name and index (sorted by name)."""

    def __init__(self, specs: list[ParamSpec], *, bytewise: bool = False) -> None:
        self.specs = {s.name: s for s in sorted(specs, key=lambda s: s.name)}
        self.names = list(self.specs)
        self.values = {s.name: float(s.default) for s in self.specs.values()}
        self.bytewise = bytewise

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def get(self, name: str, default: float | None = None) -> float | None:
        return self.values.get(name, default)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def set(self, name: str, wire_value: float, wire_type: int | None = None) -> bool:
        """Set ``name`` from a PARAM_SET value; False (value unchanged) if it is not a finite
        number within the parameter's range."""
        spec = self.specs.get(name)
        if spec is None:
            return False
        value = self.decode(wire_value, spec.ptype if wire_type is None else wire_type)
        if value is None or not math.isfinite(value) or not spec.low <= value <= spec.high:
            return False
        if spec.ptype != REAL32:
            lo, hi = _INT_RANGE[spec.ptype]
            if value != round(value) or not lo <= value <= hi:
                return False
        self.values[name] = float(value)
        return True

    def encode(self, name: str) -> tuple[float, int]:
        """``(param_value, param_type)`` of ``name`` for a PARAM_VALUE message."""
        spec = self.specs[name]
        v = self.values[name]
        if spec.ptype == REAL32 or not self.bytewise:
            return float(v), spec.ptype
        return struct.unpack("<f", struct.pack("<i", int(v)))[0], spec.ptype

    def decode(self, wire_value: float, wire_type: int) -> float | None:
        if not isinstance(wire_value, float) or math.isnan(wire_value):
            if not (self.bytewise and wire_type != REAL32):
                return None
        if self.bytewise and wire_type in _INT_RANGE:
            return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
        return float(wire_value)
