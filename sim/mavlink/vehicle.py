"""Each simulated vehicle as a MAVLink 2 system, the way an autopilot SITL presents itself.

One :class:`MavlinkVehicle` is system ``sysid``, component 1 (the autopilot), plus -- on UAVs --
the sensor payload as component 191 (:mod:`sim.mavlink.payload`), on one endpoint
(:mod:`sim.mavlink.link`). It is modelled on ArduPilot SITL and QGroundControl's MockLink:

* HEARTBEAT at 1 Hz: MAV_TYPE_GROUND_ROVER / FIXED_WING / QUADROTOR, autopilot
  ARDUPILOTMEGA with ArduPilot custom modes, or PX4 with its main/sub mode encoding
  (:mod:`sim.mavlink.modes`); system status STANDBY, ACTIVE when armed, CRITICAL in failsafe.
* Streams, in simulated time: GLOBAL_POSITION_INT, GPS_RAW_INT, ATTITUDE, VFR_HUD at 10 Hz;
  SYS_STATUS, BATTERY_STATUS, HOME_POSITION, EXTENDED_SYS_STATE, MISSION_CURRENT, SYSTEM_TIME
  at 1 Hz. SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL / REQUEST_MESSAGE and the legacy
  REQUEST_DATA_STREAM change them; REQUEST_MESSAGE also gives AUTOPILOT_VERSION (as does the
  legacy MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES). AUTOPILOT_VERSION
  advertises MISSION_INT | MAVLINK2 | COMMAND_INT | SET_POSITION_TARGET_GLOBAL_INT |
  MISSION_FENCE | MISSION_RALLY (and MISSION_FLOAT, PARAM_FLOAT, the parameter encoding).
* MISSION_ITEM_REACHED and MISSION_CURRENT as items complete; STATUSTEXT for what an
  autopilot would say (mode change refused, mission complete, failsafe, ...).
* The mission protocol for mission, fence and rally (:mod:`sim.mavlink.mission`; ArduPilot
  flavour keeps home at item 0), MISSION_SET_CURRENT, and ArduPilot's guided-mode
  MISSION_ITEM (``current = 2``).
* Commands (COMMAND_LONG and COMMAND_INT), each answered with COMMAND_ACK: arm/disarm (force
  21196), DO_SET_MODE and the SET_MODE message (acknowledged with command 11, as ArduPilot
  does), NAV_TAKEOFF, MISSION_START, DO_SET_MISSION_CURRENT, DO_REPOSITION (COMMAND_INT only),
  NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_LOITER_UNLIM, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED,
  DO_SET_HOME, PREFLIGHT_REBOOT_SHUTDOWN, the message-interval commands; anything else
  MAV_RESULT_UNSUPPORTED. Bad parameters (NaN where a number is needed, out of range) get
  MAV_RESULT_DENIED; a valid command the vehicle cannot carry out now gets MAV_RESULT_FAILED.
* SET_POSITION_TARGET_GLOBAL_INT (positions) in GUIDED (ArduPilot) / OFFBOARD (PX4; entering
  OFFBOARD needs a setpoint within COM_OF_LOSS_T, and losing the stream falls back to Hold).
* Parameters over the parameter protocol (:mod:`sim.mavlink.params`).
* GCS failsafe: when enabled (FS_GCS_ENABLE, ...), armed, and no GCS heartbeat (ArduPilot:
  from SYSID_MYGCS; PX4: any MAV_TYPE_GCS) for the timeout after one was seen: RTL
  (Copter, Plane), FS_ACTION (Rover: Hold by default), NAV_DLL_ACT (PX4).
* SETUP_SIGNING sets or clears the link's signing key (accepted on an unsigned link, or
  signed with the current key).
* :meth:`MavlinkVehicle.reboot` (also PREFLIGHT_REBOOT_SHUTDOWN): silent for a while, then
  boots again -- time_boot_ms from 0, disarmed, initial mode, default streams; missions and
  parameters kept, SYSID_THISMAV / MAV_SYS_ID applied.

Time is simulated time: every method takes ``now`` [s]; ``time_boot_ms`` counts from the last
boot and SYSTEM_TIME's UNIX time is ``unix_epoch_s + now``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as APM
from pymavlink.dialects.v20 import development as PX4_DIALECT

from gcs.wire.dialect import outrider as mavlink
from gcs.wire.signing import SigningConfig, signing_timestamp
from planners.errors import ValidationError
from planners.grid import Grid
from sim.mavlink.autopilot import Autopilot, Home, Settings
from sim.mavlink.ftp import MissionFile, MissionFtpServer
from sim.mavlink.link import MavlinkChannel
from sim.mavlink.mission import MISSION, MissionItem, MissionServer, ardupilot_storage
from sim.mavlink.modes import Behaviour, ModeEntry, mode_table, px4_custom_mode
from sim.mavlink.params import ParamStore, default_params
from sim.mavlink.payload import COMPID as PAYLOAD_COMPID
from sim.mavlink.payload import SensorParams, SensorPayload
from sim.vehicles import VehicleState
from sim.world import GroundTruth

__all__ = ["KINDS", "MavlinkVehicle", "VehicleSpec", "autopilot_dialect"]

log = logging.getLogger(__name__)

KINDS = ("ugv", "fixed_wing", "multicopter")
AUTOPILOTS = ("ardupilot", "px4")
_DIALECTS = {
    # ArduPilot is built with ardupilotmega (common and ArduPilot's own), PX4 with development
    # (common and the messages proposed for it)
    "ardupilot": frozenset(APM.mavlink_map),
    "px4": frozenset(PX4_DIALECT.mavlink_map),
}


def autopilot_dialect(flavour: str) -> frozenset[int]:
    """The message ids the ``flavour`` autopilot's parser knows, i.e. those it routes between
    its links (any other id fails its CRC check there and is dropped)."""
    if flavour not in _DIALECTS:
        raise ValidationError(f"autopilot must be one of {AUTOPILOTS}, got {flavour!r}")
    return _DIALECTS[flavour]


MAV_TYPES = {
    "ugv": mavlink.MAV_TYPE_GROUND_ROVER,
    "fixed_wing": mavlink.MAV_TYPE_FIXED_WING,
    "multicopter": mavlink.MAV_TYPE_QUADROTOR,
}
FORCE_MAGIC = 21196
UINT16_MAX = 65535
INT16_MAX = 32767

M = mavlink
# ArduPilot refuses uploads (NO_SPACE, "Only 0 items are supported") until its mission storage
# is up, about half a second after its first HEARTBEAT (docs/ardupilot_sitl.md) [s, simulated]
ARDUPILOT_STORAGE_UP_S = 0.5
# default stream intervals [s]; HEARTBEAT is sent separately at 1 Hz
DEFAULT_INTERVALS = {
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 0.1,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    M.MAVLINK_MSG_ID_VFR_HUD: 0.1,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}
# legacy REQUEST_DATA_STREAM groups (ArduPilot's)
DATA_STREAMS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS,
        M.MAVLINK_MSG_ID_GPS_RAW_INT,
        M.MAVLINK_MSG_ID_MISSION_CURRENT,
    ),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (
        M.MAVLINK_MSG_ID_BATTERY_STATUS,
        M.MAVLINK_MSG_ID_SYSTEM_TIME,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        M.MAVLINK_MSG_ID_HOME_POSITION,
    ),
}
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
)
# battery: endurance at cruise [s], cells
BATTERY = {"fixed_wing": (3600.0, 4), "multicopter": (1800.0, 6), "ugv": (4 * 3600.0, 12)}
POSITION_IGNORE = 0b111  # POSITION_TARGET_TYPEMASK_X/Y/Z_IGNORE


@dataclass(frozen=True)
class VehicleSpec:
    """One simulated vehicle (what a mission file's ``[[vehicles]]`` entry says).

    kind : ``ugv`` | ``fixed_wing`` | ``multicopter``.
    autopilot : ``ardupilot`` | ``px4`` (which flight stack it imitates).
    sysid : MAVLink system id, 1..255.
    endpoint : vehicle-side endpoint (``tcp:HOST:PORT`` to listen, ``udpout:HOST:PORT``,
        ``udpin:HOST:PORT``); port 0 for an ephemeral one.
    home_latlon : home [deg]; None: the simulator places it (UGV start / near it).
    home_alt_m : home altitude above mean sea level [m].
    payload : carry the sensor payload (component 191); None: UAVs do, the UGV does not.
    turn_radius_m : fixed-wing turn radius [m] (PARAMETERS.md: 150 m).
    name : a label.
    ready_after_s : simulated seconds from each boot until the vehicle can start a mission
        (ArduPilot SITL: ~40 s until its EKF uses GPS). Before that it behaves as a real
        autopilot does (see :meth:`MavlinkVehicle.ready`). 0: ready at boot.
    """

    kind: str
    autopilot: str = "ardupilot"
    sysid: int = 1
    endpoint: str = "tcp:127.0.0.1:5760"
    home_latlon: tuple[float, float] | None = None
    home_alt_m: float = 300.0
    payload: bool | None = None
    turn_radius_m: float = 150.0
    name: str = ""
    ready_after_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ready_after_s) and self.ready_after_s >= 0):
            raise ValidationError(f"ready_after_s must be >= 0, got {self.ready_after_s}")
        if self.kind not in KINDS:
            raise ValidationError(f"vehicle kind must be one of {KINDS}, got {self.kind!r}")
        if self.autopilot not in AUTOPILOTS:
            raise ValidationError(f"autopilot must be one of {AUTOPILOTS}, got {self.autopilot!r}")
        if not 1 <= self.sysid <= 255:
            raise ValidationError(f"sysid must be 1..255, got {self.sysid}")

    @property
    def has_payload(self) -> bool:
        return self.kind != "ugv" if self.payload is None else self.payload


def _heading_cdeg(yaw_rad: float) -> int:
    """Compass heading [cdeg, 0..35999] of a world yaw (counter-clockwise from east)."""
    return int(round(math.degrees(math.pi / 2 - yaw_rad) * 100.0)) % 36000


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _msg_id(value: float) -> int | None:
    """A message id from a command parameter (None: not a plausible one)."""
    if not _finite(value) or value != int(value) or not 0 <= value < 2**24:
        return None
    return int(value)


@dataclass
class _Cmd:
    """A COMMAND_LONG or COMMAND_INT, normalised: ``lat``/``lon`` in degrees (NaN if absent)."""

    command: int
    p: tuple[float, float, float, float, float, float, float]
    frame: int
    is_int: bool
    src: tuple[int, int]
    lat: float
    lon: float


class MavlinkVehicle:
    """One simulated vehicle behind one :class:`MavlinkChannel` (see the module docstring)."""

    def __init__(
        self,
        spec: VehicleSpec,
        *,
        index: int,
        channel: MavlinkChannel,
        grid: Grid,
        speed_fraction: NDArray[np.float64],
        truth: GroundTruth | None,
        home_xy: tuple[float, float],
        unix_epoch_s: float,
        boot_s: float = 0.0,
        sensor: SensorParams | None = None,
    ) -> None:
        self.spec = spec
        self.index = index
        self.kind = spec.kind
        self.flavour = spec.autopilot
        self.sysid = spec.sysid
        self.channel = channel
        self.counters = channel.counters
        self.faults = channel.faults
        self.grid = grid
        self.speed_fraction = speed_fraction
        self.unix_epoch_s = unix_epoch_s
        self.modes = mode_table(self.flavour, self.kind)
        self.params = ParamStore(
            default_params(self.flavour, self.kind, spec.sysid), bytewise=self.flavour == "px4"
        )
        self.home = Home(home_xy[0], home_xy[1], spec.home_alt_m)
        hx, hy = home_xy
        self.autopilot = Autopilot(
            self.kind,
            self.flavour,
            VehicleState(hx, hy, math.pi / 2),
            self.home,
            grid,
            speed_fraction,
            self._settings(),
        )
        self.missions = MissionServer(
            sysid=self.sysid,
            send=self._send,
            counters=self.counters,
            home_item=self._home_item if self.flavour == "ardupilot" else None,
            current=lambda: self.autopilot.seq,
            on_change=self._mission_changed,
            storage=(
                (lambda item: ardupilot_storage(item, self.kind))
                if self.flavour == "ardupilot"
                else None
            ),
            text=self.text,
        )
        self.payload: SensorPayload | None = None
        if spec.has_payload and truth is not None:
            self.payload = SensorPayload(
                truth=truth,
                send=lambda m: self.channel.send(m, compid=PAYLOAD_COMPID),
                params=sensor,
                counters=self.counters,
                stream=spec.sysid,
            )
        self.handlers: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_MODE": self._on_set_mode,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_position_target,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "TIMESYNC": self._on_timesync,
            "SETUP_SIGNING": self._on_setup_signing,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
        }
        self.ftp = (
            MissionFtpServer(send=self._send, apply=self._ftp_mission)
            if self.flavour == "ardupilot"
            else None
        )
        self.commands: dict[int, Callable[[_Cmd, float], int]] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_MISSION_START: self._cmd_mission_start,
            M.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
            M.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            M.MAV_CMD_NAV_LAND: self._cmd_land,
            M.MAV_CMD_NAV_LOITER_UNLIM: self._cmd_loiter,
            M.MAV_CMD_DO_PAUSE_CONTINUE: self._cmd_pause_continue,
            M.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            M.MAV_CMD_DO_SET_HOME: self._cmd_set_home,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._cmd_reboot,
        }
        self.producers: dict[int, Callable[[float], Any]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }
        self.rebooting_until: float | None = None
        self.spec_ready_after_s = spec.ready_after_s
        self.refuse_arm: list[str] = []  # fault: reasons for the next arming attempts to fail
        self._boot(boot_s)

    # ---- boot / reboot
    def _boot(self, now: float) -> None:
        self.boot_s = now
        self.ready_at_s = now + self.spec_ready_after_s
        self._announced_ready = self.spec_ready_after_s <= 0
        self.mode: ModeEntry = self.modes.initial
        self.autopilot.armed = False
        self.autopilot.set_behaviour(self.mode.behaviour)
        if self.flavour == "ardupilot":
            self.missions.ready_at_s = now + ARDUPILOT_STORAGE_UP_S
            self.missions.protocols_up = False  # until the first HEARTBEAT goes out
        self.intervals: dict[int, float] = dict(DEFAULT_INTERVALS)
        if self.flavour == "ardupilot" and self.kind == "multicopter":
            # ArduCopter streams nothing but HEARTBEAT until a GCS asks (SET_MESSAGE_INTERVAL,
            # REQUEST_DATA_STREAM); Rover and Plane stream from boot (docs/ardupilot_sitl.md)
            self.intervals = {mid: -1.0 for mid in DEFAULT_INTERVALS}
        self._extras_on = not (self.flavour == "ardupilot" and self.kind == "multicopter")
        # stagger vehicles so their streams do not all go out on the same tick
        phase = (self.index * 0.0137) % 0.1
        self._next_due = {mid: now + phase for mid in self.intervals}
        self._next_heartbeat = now
        self.last_gcs_heartbeat_s: float | None = None
        self.failsafe = False
        self._last_setpoint_s: float | None = None
        self._energy_s = 0.0
        self._tick_cache: tuple[float, tuple[int, int]] | None = None
        self.missions.cancel_all()
        if self.payload is not None:
            self.payload.reset(now)

    # ---- readiness (what ArduPilot SITL does after boot, see shared/sitl/README.md)
    def ready(self, now: float) -> bool:
        """Past its boot-up: position estimate, 3D GPS fix, home, pre-arm checks passing.
        Before that GLOBAL_POSITION_INT has lat = lon = 0, GPS_RAW_INT no fix, no
        HOME_POSITION, SYS_STATUS's pre-arm bit unhealthy, and arming or AUTO is refused
        with MAV_RESULT_FAILED and a STATUSTEXT saying why."""
        return now + 1e-9 >= self.ready_at_s

    def not_ready_for(self, now: float, seconds: float) -> None:
        """Fault: be not ready (as after a cold boot) for ``seconds`` from ``now``."""
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValidationError(f"not-ready time must be >= 0, got {seconds}")
        self.ready_at_s = now + seconds
        self._announced_ready = seconds <= 0

    def _check_ready(self, now: float) -> None:
        if not self._announced_ready and self.ready(now):
            self._announced_ready = True
            if self.flavour == "ardupilot":
                self.text(M.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
            self._send(self._home_position(now))

    def reboot(self, now: float, *, downtime_s: float = 2.0) -> None:
        """Go silent for ``downtime_s`` (simulated), then boot again (see the module doc)."""
        self.counters["reboots"] += 1
        self.channel.discard_output()
        self.rebooting_until = now + max(0.0, downtime_s)
        s = self.autopilot.state
        self.autopilot.state = replace(s, alt_m=0.0, speed_m_s=0.0, vz_m_s=0.0)
        self.autopilot.landed = True
        self.autopilot.armed = False

    def _finish_reboot(self, now: float) -> None:
        self.rebooting_until = None
        new_id = int(self.params["MAV_SYS_ID" if self.flavour == "px4" else "SYSID_THISMAV"])
        if new_id != self.sysid:
            log.info("vehicle %d: system id %d -> %d", self.index, self.sysid, new_id)
            self.sysid = new_id
            self.channel.sysid = new_id
            self.missions.sysid = new_id
        self.channel.reset_peers()
        self.faults.clear()
        self._boot(now)
        self.autopilot.load_mission(self.missions.store.lists[MISSION])
        self.autopilot.events.clear()
        self.text(M.MAV_SEVERITY_INFO, "Initialising (simulated reboot)")

    # ---- helpers
    def time_boot_ms(self, now: float) -> int:
        return int((now - self.boot_s) * 1000.0) & 0xFFFFFFFF

    def _send(self, msg: Any) -> None:
        self.channel.send(msg, compid=1)

    def text(self, severity: int, text: str) -> None:
        self._send(M.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace")))

    def _ack(self, command: int, result: int, to: tuple[int, int]) -> None:
        self._send(M.MAVLink_command_ack_message(command, result, 0, 0, to[0], to[1]))
        if result != M.MAV_RESULT_ACCEPTED:
            self.counters["cmd_nack"] += 1

    def _settings(self) -> Settings:
        p = self.params
        if self.flavour == "px4":
            cruise = {
                "multicopter": "MPC_XY_CRUISE",
                "fixed_wing": "FW_AIRSPD_TRIM",
                "ugv": "GND_SPEED_TRIM",
            }[self.kind]
            return Settings(
                cruise_m_s=p[cruise],
                acceptance_m=p["NAV_ACC_RAD"],
                rtl_alt_m=p["RTL_RETURN_ALT"],
                takeoff_alt_m=p["MIS_TAKEOFF_ALT"],
                turn_radius_m=self.spec.turn_radius_m,
                auto_takeoff=True,
            )
        if self.kind == "multicopter":
            return Settings(
                cruise_m_s=p["WPNAV_SPEED"] / 100.0,
                acceptance_m=p["WPNAV_RADIUS"] / 100.0,
                rtl_alt_m=p["RTL_ALT"] / 100.0,
                takeoff_alt_m=10.0,
                copter_needs_takeoff_item=True,
            )
        if self.kind == "fixed_wing":
            return Settings(
                cruise_m_s=p["AIRSPEED_CRUISE"],
                acceptance_m=p["WP_RADIUS"],
                rtl_alt_m=p["RTL_ALTITUDE"],
                takeoff_alt_m=p["TKOFF_ALT"],
                turn_radius_m=self.spec.turn_radius_m,
            )
        return Settings(
            cruise_m_s=p["CRUISE_SPEED"],
            acceptance_m=p["WP_RADIUS"],
            rtl_alt_m=0.0,
            takeoff_alt_m=0.0,
        )

    def _failsafe_config(self) -> tuple[bool, float, Behaviour | None]:
        """(enabled, timeout [s], what to do)."""
        p = self.params
        if self.flavour == "px4":
            act = int(p["NAV_DLL_ACT"])
            b = {1: Behaviour.HOLD, 2: Behaviour.RTL, 3: Behaviour.LAND}.get(act)
            if self.kind == "ugv" and b is Behaviour.LAND:
                b = Behaviour.HOLD
            return act != 0, p["COM_DL_LOSS_T"], b
        if self.kind == "multicopter":
            return p["FS_GCS_ENABLE"] != 0, p["FS_GCS_TIMEOUT"], Behaviour.RTL
        if self.kind == "fixed_wing":
            return p["FS_GCS_ENABL"] != 0, p["FS_LONG_TIMEOUT"], Behaviour.RTL
        act = int(p["FS_ACTION"])
        b = {1: Behaviour.RTL, 2: Behaviour.HOLD}.get(act)
        return p["FS_GCS_ENABLE"] != 0, p["FS_TIMEOUT"], b

    def _home_item(self) -> MissionItem:
        lat, lon = self.grid.world_to_latlon(self.home.x_m, self.home.y_m)
        return MissionItem(
            0,
            M.MAV_FRAME_GLOBAL_INT,
            M.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0.0,
            0.0,
            0.0,
            0.0,
            round(float(lat) * 1e7),
            round(float(lon) * 1e7),
            float(self.home.alt_amsl_m),
        )

    def _mission_changed(self, mission_type: int) -> None:
        if mission_type == MISSION:
            self.autopilot.load_mission(self.missions.store.lists[MISSION])
            if (
                self.flavour == "ardupilot"
                and self.kind in ("ugv", "multicopter")
                and self.mode.behaviour is Behaviour.AUTO
            ):
                # Rover and Copter restart the current command once per item written while in
                # AUTO (AP_Mission_ChangeDetector; docs/ardupilot_sitl.md "(c)")
                for _ in range(self.missions.last_writes):
                    self.text(M.MAV_SEVERITY_CRITICAL, "Auto mission changed, restarted command")
                self.counters["mission_restarts"] += self.missions.last_writes

    def _ftp_mission(self, f: MissionFile) -> bool:
        return self.missions.write_in_place(
            f.mission_type, f.start, list(f.items), clear=f.clear and not self._mission_running()
        )

    def _mission_running(self) -> bool:
        """ArduPilot's clear() refuses while armed with the mission running."""
        return self.autopilot.armed and self.mode.behaviour is Behaviour.AUTO

    def _on_ftp(self, msg: Any, now: float) -> None:
        if msg.target_system != self.sysid or msg.target_component not in (0, 1):
            self.counters["rx_not_for_us"] += 1
            return
        if self.ftp is None:
            return  # PX4 flavour: no mission files (its FTP is not modelled)
        self.ftp.handle(msg)

    def set_mode(self, entry: ModeEntry, now: float) -> str | None:
        """Switch to ``entry``; returns the reason it refused, or None."""
        if entry.name == "OFFBOARD":
            t = self._last_setpoint_s
            if t is None or now - t > self.params["COM_OF_LOSS_T"]:
                return "Offboard: no setpoints"
        err = self.autopilot.set_behaviour(entry.behaviour)
        if err:
            return err
        self.mode = entry
        return None

    def _latlon(self, now: float) -> tuple[int, int]:
        """The vehicle's position in degE7, converted once per time step."""
        c = self._tick_cache
        if c is not None and c[0] == now:
            return c[1]
        s = self.autopilot.state
        lat, lon = self.grid.world_to_latlon(s.x_m, s.y_m)
        out = (round(float(lat) * 1e7), round(float(lon) * 1e7))
        self._tick_cache = (now, out)
        return out

    # ---- receive
    def service(self, now: float) -> None:
        """Handle everything that arrived."""
        msgs = self.channel.receive(now)
        if self.rebooting_until is not None:
            if msgs:
                self.counters["rx_while_rebooting"] += len(msgs)
            return
        for m in msgs:
            self.handle(m, now)

    def handle(self, msg: Any, now: float) -> None:
        """Dispatch one message; never raises (a failing handler is logged and counted)."""
        name = msg.get_type()
        try:
            if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() in (1, PAYLOAD_COMPID):
                self.counters["rx_own_echo"] += 1
                return
            if name in ("MISSION_ITEM", "MISSION_ITEM_INT") and msg.current in (2, 3):
                self._on_guided_item(msg, now)
                return
            if self.missions.handle(msg, now):
                return
            h = self.handlers.get(name)
            if h is not None:
                h(msg, now)
        except Exception:
            self.counters["handler_errors"] += 1
            log.exception("vehicle %d: handling %s failed", self.sysid, name)

    def _for_me(self, msg: Any, *, component: bool = True) -> bool:
        if msg.target_system not in (0, self.sysid):
            self.counters["rx_not_for_us"] += 1
            return False
        if component and msg.target_component not in (0, 1):
            self.counters["rx_not_for_us"] += 1
            return False
        return True

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        if msg.type != M.MAV_TYPE_GCS:
            return
        if self.flavour == "ardupilot" and msg.get_srcSystem() != int(self.params["SYSID_MYGCS"]):
            return
        self.last_gcs_heartbeat_s = now
        if self.failsafe:
            self.failsafe = False
            self.text(M.MAV_SEVERITY_INFO, "GCS Failsafe Cleared")

    # ---- commands
    def _on_command(self, msg: Any, now: float) -> None:
        if msg.target_system not in (0, self.sysid):
            self.counters["rx_not_for_us"] += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.target_component == PAYLOAD_COMPID:
            if self.payload is not None:
                self.channel.send(self.payload.handle_command(msg), compid=PAYLOAD_COMPID)
            return
        if msg.target_component not in (0, 1):
            self.counters["rx_not_for_us"] += 1
            return
        is_int = msg.get_type() == "COMMAND_INT"
        if is_int:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            lat, lon = msg.x * 1e-7, msg.y * 1e-7
            frame = int(msg.frame)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            lat, lon = msg.param5, msg.param6
            frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT
        cmd = _Cmd(int(msg.command), p, frame, is_int, src, lat, lon)
        handler = self.commands.get(cmd.command)
        if handler is None:
            self.counters["cmd_unsupported"] += 1
            self._ack(cmd.command, M.MAV_RESULT_UNSUPPORTED, src)
            return
        self.counters["cmd_handled"] += 1
        result = handler(cmd, now)
        if result >= 0:
            self._ack(cmd.command, result, src)

    def _refuse(self, text: str) -> int:
        self.text(M.MAV_SEVERITY_WARNING, text)
        return M.MAV_RESULT_FAILED

    def _cmd_arm(self, c: _Cmd, now: float) -> int:
        p1, p2 = c.p[0], c.p[1]
        if not _finite(p1) or p1 not in (0.0, 1.0):
            return M.MAV_RESULT_DENIED
        force = p2 == FORCE_MAGIC
        if p1 == 1.0:
            if not force and not self.autopilot.armed:
                if not self.ready(now):
                    return self._refuse(
                        "PreArm: Need Position Estimate"
                        if self.flavour == "ardupilot"
                        else "Preflight Fail: ekf2 missing data"
                    )
                if self.refuse_arm:
                    return self._refuse(self.refuse_arm.pop(0))
            armable = self.mode.armable or force
            if self.mode.name == "AUTO" and self.kind == "multicopter":
                armable = armable or (int(self.params["AUTO_OPTIONS"]) & 1) == 1
            err = self.autopilot.arm(armable=armable)
            if err:
                return self._refuse(err)
            if self.mode.behaviour is Behaviour.AUTO and not self.autopilot.mission_started:
                self.autopilot.set_behaviour(Behaviour.AUTO)
            self.text(M.MAV_SEVERITY_INFO, "Arming motors")
            return M.MAV_RESULT_ACCEPTED
        err = self.autopilot.disarm(force=force)
        if err:
            return self._refuse(err)
        self.text(M.MAV_SEVERITY_INFO, "Disarming motors")
        return M.MAV_RESULT_ACCEPTED

    def _mode_from(self, base: float, a: float, b: float) -> ModeEntry | int | None:
        """The mode a DO_SET_MODE / SET_MODE asks for; MAV_RESULT_DENIED for nonsense."""
        if not _finite(base, a, b) or not 0 <= base <= 255:
            return M.MAV_RESULT_DENIED
        if not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED
        if self.modes.px4:
            if not (0 <= a <= 255 and 0 <= b <= 255):
                return M.MAV_RESULT_DENIED
            custom = px4_custom_mode(int(a), int(b))
        else:
            if not 0 <= a < 2**32:
                return M.MAV_RESULT_DENIED
            custom = int(a)
        return self.modes.lookup(custom)

    def _apply_mode(self, wanted: ModeEntry | int | None, now: float) -> int:
        if isinstance(wanted, int):
            return wanted
        if wanted is None:
            return self._refuse("Unknown mode")
        if wanted.behaviour in (Behaviour.AUTO, Behaviour.GUIDED) and not self.ready(now):
            # ArduPilot: modes that need a position refuse until the EKF has one
            return self._refuse("Flight mode change failed")
        err = self.set_mode(wanted, now)
        if err:
            return self._refuse(f"Mode change to {wanted.name} failed: {err}")
        return M.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, c: _Cmd, now: float) -> int:
        return self._apply_mode(self._mode_from(c.p[0], c.p[1], c.p[2]), now)

    def _on_set_mode(self, msg: Any, now: float) -> None:
        if msg.target_system != self.sysid:
            self.counters["rx_not_for_us"] += 1
            return
        custom = int(msg.custom_mode)
        if self.modes.px4:
            wanted = self._mode_from(msg.base_mode, (custom >> 16) & 0xFF, (custom >> 24) & 0xFF)
        else:
            wanted = self._mode_from(msg.base_mode, custom, 0)
        result = self._apply_mode(wanted, now)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self._ack(M.MAVLINK_MSG_ID_SET_MODE, result, src)

    def _cmd_takeoff(self, c: _Cmd, now: float) -> int:
        if self.kind == "ugv":
            return M.MAV_RESULT_UNSUPPORTED
        alt_cmd = c.p[6]
        if self.flavour == "px4":
            if _finite(alt_cmd):
                alt = alt_cmd - self.home.alt_amsl_m  # PX4: param7 is AMSL
            else:
                alt = self.params["MIS_TAKEOFF_ALT"]
            if not alt > 0:
                return M.MAV_RESULT_DENIED
            if not self.autopilot.armed:
                return self._refuse("Takeoff denied: disarmed")
            entry = self.modes.by_name["AUTO.TAKEOFF"]
            err = self.set_mode(entry, now) or self.autopilot.takeoff(alt)
            return self._refuse(err) if err else M.MAV_RESULT_ACCEPTED
        if not _finite(alt_cmd) or alt_cmd <= 0:
            return M.MAV_RESULT_DENIED
        if self.kind == "multicopter" and self.mode.name != "GUIDED":
            return self._refuse("Takeoff: not in GUIDED")
        if self.kind == "fixed_wing" and self.mode.name != "TAKEOFF":
            err = self.set_mode(self.modes.by_name["TAKEOFF"], now)
            if err:
                return self._refuse(err)
        err = self.autopilot.takeoff(alt_cmd)
        return self._refuse(err) if err else M.MAV_RESULT_ACCEPTED

    def _auto_mode(self) -> ModeEntry:
        return self.modes.for_behaviour(Behaviour.AUTO)

    def _cmd_mission_start(self, c: _Cmd, now: float) -> int:
        first = c.p[0]
        if not _finite(first) or first < 0:
            return M.MAV_RESULT_DENIED
        if not self.autopilot.armed and self.kind == "multicopter":
            return self._refuse("Mission start: not armed")
        err = self.autopilot.start_mission(int(first) if first > 0 else None)
        if err:
            return self._refuse(err)
        self.mode = self._auto_mode()
        return M.MAV_RESULT_ACCEPTED

    def _cmd_set_mission_current(self, c: _Cmd, now: float) -> int:
        seq = c.p[0]
        if not _finite(seq):
            return M.MAV_RESULT_DENIED
        if seq == -1:
            seq = float(self.autopilot.seq)
        if seq != int(seq) or not self.autopilot.set_current(int(seq)):
            self.text(M.MAV_SEVERITY_WARNING, f"Mission: no item {seq:g}")
            return M.MAV_RESULT_DENIED
        self._send(self._mission_current(now))
        return M.MAV_RESULT_ACCEPTED

    def _on_mission_set_current(self, msg: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        if self.autopilot.set_current(int(msg.seq)):
            self._send(self._mission_current(now))
        else:
            self.text(M.MAV_SEVERITY_WARNING, f"Mission: no item {msg.seq}")

    def _position_of(
        self, lat: float, lon: float, alt: float, frame: int
    ) -> tuple[float, float, float | None] | None:
        """World position and altitude over home of a command's target (None: invalid)."""
        if not _finite(lat, lon) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return None
        if lat == 0 and lon == 0:
            s = self.autopilot.state
            x, y = s.x_m, s.y_m
        else:
            xa, ya = self.grid.latlon_to_world(lat, lon)
            x, y = float(xa), float(ya)
        rel: float | None
        if not _finite(alt):
            rel = None
        elif frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            rel = alt - self.home.alt_amsl_m
        else:
            rel = alt
        return x, y, rel

    def _cmd_reposition(self, c: _Cmd, now: float) -> int:
        if not c.is_int:
            return M.MAV_RESULT_COMMAND_INT_ONLY
        speed, flags = c.p[0], c.p[1]
        if not _finite(flags) or flags < 0:
            return M.MAV_RESULT_DENIED
        if int(c.p[4]) == 2**31 - 1 and int(c.p[5]) == 2**31 - 1:  # INT32_MAX: keep position
            lat, lon = 0.0, 0.0
        else:
            lat, lon = c.lat, c.lon
        pos = self._position_of(lat, lon, c.p[6], c.frame)
        if pos is None:
            return M.MAV_RESULT_DENIED
        change_mode = bool(int(flags) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
        if self.flavour == "px4":
            target_mode = self.modes.by_name["AUTO.LOITER"]
            ok_now = self.mode.behaviour in (Behaviour.HOLD, Behaviour.GUIDED)
        else:
            target_mode = self.modes.by_name["GUIDED"]
            ok_now = self.mode.name == "GUIDED"
        if not (ok_now or change_mode):
            return M.MAV_RESULT_DENIED
        if self.autopilot.aircraft and self.autopilot.landed:
            return self._refuse("Reposition: not flying")
        if self.mode is not target_mode:
            err = self.set_mode(target_mode, now)
            if err:
                return self._refuse(err)
        if self.autopilot.behaviour is not Behaviour.GUIDED:
            self.autopilot.set_behaviour(Behaviour.GUIDED)
        err = self.autopilot.goto(*pos)
        if err:
            return self._refuse(err)
        if _finite(speed) and speed > 0:
            self.autopilot.speed_override_m_s = float(speed)
        return M.MAV_RESULT_ACCEPTED

    def _on_position_target(self, msg: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        self._last_setpoint_s = now
        guided = self.mode.name == ("OFFBOARD" if self.flavour == "px4" else "GUIDED")
        if not guided:
            self.counters["setpoint_ignored"] += 1
            return
        if msg.type_mask & POSITION_IGNORE:
            self.counters["setpoint_unsupported"] += 1
            return
        frame = int(msg.coordinate_frame)
        if frame not in (
            M.MAV_FRAME_GLOBAL_INT,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
            M.MAV_FRAME_GLOBAL,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        ):
            self.counters["setpoint_unsupported"] += 1
            return
        pos = self._position_of(msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt, frame)
        if pos is None:
            self.counters["rx_invalid_fields"] += 1
            return
        if self.autopilot.goto(*pos) is not None:
            self.counters["setpoint_ignored"] += 1

    def _on_guided_item(self, msg: Any, now: float) -> None:
        """ArduPilot's guided-mode waypoint: a MISSION_ITEM(_INT) with current = 2 (go there)
        or 3 (change altitude only)."""
        if not self._for_me(msg):
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", MISSION))
        if self.flavour != "ardupilot" or self.mode.name != "GUIDED":
            self._send(M.MAVLink_mission_ack_message(src[0], src[1], M.MAV_MISSION_ERROR, mtype))
            return
        item = MissionItem.from_msg(msg)
        if isinstance(item, int):
            self._send(M.MAVLink_mission_ack_message(src[0], src[1], item, mtype))
            return
        if msg.current == 3:
            s = self.autopilot.state
            g = self.autopilot.guided
            x, y = (g.x_m, g.y_m) if g is not None else (s.x_m, s.y_m)
            pos: tuple[float, float, float | None] | None = (x, y, self.autopilot.item_alt(item))
        else:
            pos = self._position_of(item.lat_deg, item.lon_deg, item.z, item.frame)
        result = M.MAV_MISSION_INVALID_PARAM5_X if pos is None else M.MAV_MISSION_ACCEPTED
        if pos is not None and self.autopilot.goto(*pos) is not None:
            result = M.MAV_MISSION_ERROR
        self._send(M.MAVLink_mission_ack_message(src[0], src[1], result, mtype))

    def _cmd_rtl(self, c: _Cmd, now: float) -> int:
        err = self.set_mode(self.modes.for_behaviour(Behaviour.RTL), now)
        return self._refuse(err) if err else M.MAV_RESULT_ACCEPTED

    def _cmd_land(self, c: _Cmd, now: float) -> int:
        if self.kind != "multicopter":
            return M.MAV_RESULT_UNSUPPORTED
        err = self.set_mode(self.modes.for_behaviour(Behaviour.LAND), now)
        return self._refuse(err) if err else M.MAV_RESULT_ACCEPTED

    def _cmd_loiter(self, c: _Cmd, now: float) -> int:
        err = self.set_mode(self.modes.hold, now)
        return self._refuse(err) if err else M.MAV_RESULT_ACCEPTED

    def _cmd_pause_continue(self, c: _Cmd, now: float) -> int:
        p1 = c.p[0]
        if p1 == 0:
            return self._cmd_loiter(c, now)
        if p1 == 1:
            err = self.set_mode(self._auto_mode(), now)
            return self._refuse(err) if err else M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_DENIED

    def _cmd_change_speed(self, c: _Cmd, now: float) -> int:
        speed = c.p[1]
        if not _finite(speed) or not 0 < speed <= 100:
            return M.MAV_RESULT_DENIED
        self.autopilot.speed_override_m_s = float(speed)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_set_home(self, c: _Cmd, now: float) -> int:
        if c.p[0] == 1:
            s = self.autopilot.state
            self.home = Home(s.x_m, s.y_m, self.home.alt_amsl_m + s.alt_m)
        else:
            pos = self._position_of(c.lat, c.lon, c.p[6], M.MAV_FRAME_GLOBAL)
            if pos is None or (c.lat == 0 and c.lon == 0) or pos[2] is None:
                return M.MAV_RESULT_DENIED
            self.home = Home(pos[0], pos[1], float(c.p[6]))
        self.autopilot.set_home(self.home)
        self._send(self._home_position(now))
        return M.MAV_RESULT_ACCEPTED

    def _cmd_set_message_interval(self, c: _Cmd, now: float) -> int:
        mid, us = _msg_id(c.p[0]), c.p[1]
        if mid is None or not _finite(us):
            return M.MAV_RESULT_DENIED
        if mid not in DEFAULT_INTERVALS and mid != M.MAVLINK_MSG_ID_HEARTBEAT:
            return M.MAV_RESULT_UNSUPPORTED
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return M.MAV_RESULT_ACCEPTED if us in (0, 1_000_000) else M.MAV_RESULT_DENIED
        self._extras_on = True  # a GCS asked for streams (ArduCopter's extras start too)
        if us == -1:
            self.intervals[mid] = -1.0
        elif us == 0:
            self.intervals[mid] = DEFAULT_INTERVALS[mid]
        elif us > 0:
            self.intervals[mid] = max(us / 1e6, 0.001)
        else:
            return M.MAV_RESULT_DENIED
        self._next_due[mid] = now
        return M.MAV_RESULT_ACCEPTED

    def _cmd_get_message_interval(self, c: _Cmd, now: float) -> int:
        mid = _msg_id(c.p[0])
        if mid is None or mid > 0xFFFF:  # MESSAGE_INTERVAL carries a 16-bit id
            return M.MAV_RESULT_DENIED
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            us = 1_000_000
        elif mid in self.intervals:
            iv = self.intervals[mid]
            us = -1 if iv < 0 else int(iv * 1e6)
        else:
            us = 0
        self._send(M.MAVLink_message_interval_message(mid, us))
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, c: _Cmd, now: float) -> int:
        mid = _msg_id(c.p[0])
        if mid is None:
            return M.MAV_RESULT_DENIED
        producer = self.producers.get(mid)
        if producer is None:
            return M.MAV_RESULT_UNSUPPORTED
        self._ack(M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_ACCEPTED, c.src)
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION and not self.ready(now):
            return -1  # ArduPilot accepts, and has no home to send yet
        self._send(producer(now))
        return -1  # acknowledged above, before the message

    def _cmd_request_capabilities(self, c: _Cmd, now: float) -> int:
        if c.p[0] != 1:
            return M.MAV_RESULT_DENIED
        self._ack(c.command, M.MAV_RESULT_ACCEPTED, c.src)
        self._send(self._autopilot_version(now))
        return -1

    def _cmd_reboot(self, c: _Cmd, now: float) -> int:
        if c.p[0] != 1:
            return M.MAV_RESULT_UNSUPPORTED if _finite(c.p[0]) else M.MAV_RESULT_DENIED
        if self.autopilot.armed and c.p[5] != 20190226:
            return self._refuse("Reboot: disarm first")
        self._ack(c.command, M.MAV_RESULT_ACCEPTED, c.src)
        self.channel.flush(now)
        self.reboot(now)
        return -1

    # ---- parameters
    def _param_value(self, name: str) -> Any:
        value, ptype = self.params.encode(name)
        return M.MAVLink_param_value_message(
            name.encode("ascii"), value, ptype, len(self.params), self.params.index(name)
        )

    def _on_param_request_list(self, msg: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        for name in self.params.names:
            self._send(self._param_value(name))

    def _on_param_request_read(self, msg: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        idx = int(msg.param_index)
        if idx >= 0:
            if idx >= len(self.params):
                self.counters["param_unknown"] += 1
                return
            name = self.params.names[idx]
        else:
            name = msg.param_id
            if name not in self.params.specs:
                self.counters["param_unknown"] += 1
                return
        self._send(self._param_value(name))

    def _on_param_set(self, msg: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        name = msg.param_id
        if name not in self.params.specs:
            self.counters["param_unknown"] += 1
            return
        if self.params.set(name, msg.param_value, int(msg.param_type)):
            self.autopilot.settings = self._settings()
            self.counters["param_set"] += 1
        else:
            self.counters["param_rejected"] += 1
        self._send(self._param_value(name))

    # ---- other messages
    def _on_request_data_stream(self, msg: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        sid, rate, on = int(msg.req_stream_id), int(msg.req_message_rate), int(msg.start_stop)
        ids = (
            [m for group in DATA_STREAMS.values() for m in group]
            if sid == M.MAV_DATA_STREAM_ALL
            else DATA_STREAMS.get(sid, ())
        )
        self._extras_on = True
        for mid in ids:
            self.intervals[mid] = 1.0 / rate if on and rate > 0 else -1.0
            self._next_due[mid] = now

    def _on_timesync(self, msg: Any, now: float) -> None:
        if msg.tc1 == 0:
            self._send(M.MAVLink_timesync_message(int(now * 1e9), msg.ts1))

    def _on_setup_signing(self, msg: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        key = bytes(msg.secret_key)
        cfg = self.channel.signing_config
        link_id = cfg.link_id if cfg is not None else self.index % 256
        if not any(key):
            self.channel.set_signing(None)
            self.counters["signing_disabled"] += 1
            return
        stamp = max(int(msg.initial_timestamp), self.channel.signing_timestamp)
        self.channel.set_signing(SigningConfig(key, link_id=link_id, initial_timestamp=stamp))
        self.counters["signing_setup"] += 1

    # ---- the time step
    def step(self, now: float, dt: float) -> None:
        """Advance ``dt`` [s] to ``now``: fly, failsafes, mission timeouts, streams, payload."""
        if self.rebooting_until is not None:
            if now + 1e-9 >= self.rebooting_until:
                self._finish_reboot(now)
            else:
                return
        ap = self.autopilot
        before = ap.behaviour
        self.missions.tick(now)
        self._check_failsafe(now)
        ap.step(now, dt)
        if ap.armed:
            moving = ap.state.speed_m_s > 0.1 or ap.in_air
            self._energy_s += dt * (1.0 if moving else 0.2)
        self._report_events(now)
        if ap.behaviour is not before and ap.behaviour is not self.mode.behaviour:
            self.mode = (
                self.modes.hold
                if ap.behaviour is Behaviour.HOLD
                else self.modes.for_behaviour(ap.behaviour)
            )
        if self.channel.signing_config is not None:
            self.channel.advance_signing_clock(signing_timestamp(self.unix_epoch_s + now))
        self._emit_streams(now)
        if self.payload is not None:
            s = ap.state
            self.payload.tick(now, self.time_boot_ms(now), s.x_m, s.y_m, s.alt_m, ap.in_air)

    def _check_failsafe(self, now: float) -> None:
        ap = self.autopilot
        if self.mode.name == "OFFBOARD":
            t = self._last_setpoint_s
            if t is None or now - t > self.params["COM_OF_LOSS_T"]:
                self.mode = self.modes.hold
                ap.set_behaviour(Behaviour.HOLD)
                self.text(M.MAV_SEVERITY_WARNING, "Offboard setpoints lost: Hold")
        enabled, timeout, action = self._failsafe_config()
        t = self.last_gcs_heartbeat_s
        if not enabled or not ap.armed or t is None or self.failsafe or now - t <= timeout:
            return
        self.failsafe = True
        self.counters["gcs_failsafes"] += 1
        self.text(M.MAV_SEVERITY_CRITICAL, "Failsafe: GCS heartbeat lost")
        if action is None:
            return
        if action is Behaviour.RTL and ap.aircraft and ap.landed:
            ap.disarm()
            return
        entry = self.modes.hold if action is Behaviour.HOLD else self.modes.for_behaviour(action)
        if self.set_mode(entry, now):
            self.set_mode(self.modes.hold, now)

    def _report_events(self, now: float) -> None:
        ap = self.autopilot
        if not ap.events:
            return
        events, ap.events = ap.events, []
        for e in events:
            if e.kind == "reached":
                assert isinstance(e.value, int)
                self._send(M.MAVLink_mission_item_reached_message(e.value))
            elif e.kind == "current":
                self._send(self._mission_current(now))
            elif e.kind == "text":
                assert isinstance(e.value, tuple)
                sev, txt = e.value
                self.text(sev, txt)
            elif e.kind == "disarmed":
                self.text(M.MAV_SEVERITY_INFO, "Disarming motors")
            elif e.kind == "mission_done":
                self._mission_end(now)

    def _mission_end(self, now: float) -> None:
        """What the autopilot does when its AUTO mission runs out: ArduPilot Plane returns to
        launch (ArduPlane's exit_mission_callback: RTL, "Mission complete, changing mode to
        RTL"); Rover and Copter hold at the end in AUTO, PX4 loiters (not modelled apart)."""
        if self.flavour != "ardupilot" or self.kind != "fixed_wing" or self.mode.name != "AUTO":
            return
        if self.set_mode(self.modes.for_behaviour(Behaviour.RTL), now) is None:
            self.text(M.MAV_SEVERITY_INFO, "Mission complete, changing mode to RTL")

    def _emit_streams(self, now: float) -> None:
        self._check_ready(now)
        if now + 1e-9 >= self._next_heartbeat:
            self._next_heartbeat = max(self._next_heartbeat + 1.0, now + 0.5)
            self._send(self._heartbeat(now))
            self.missions.protocols_up = True
            if self.flavour == "ardupilot" and self._extras_on:
                for m in self._ardupilot_extras(now):
                    self._send(m)
        due = self._next_due
        for mid, iv in self.intervals.items():
            if iv <= 0 or now + 1e-9 < due[mid]:
                continue
            nxt = due[mid] + iv
            due[mid] = nxt if nxt > now else now + iv
            if mid == M.MAVLINK_MSG_ID_HOME_POSITION and not self.ready(now):
                continue  # no home before a position fix
            self._send(self.producers[mid](now))

    # ---- messages out
    def _ardupilot_extras(self, now: float) -> list[Any]:
        """What ArduPilot streams at 1 Hz beside common's messages, in its own dialect
        (ardupilotmega: MEMINFO 152, AHRS2 178, EKF_STATUS_REPORT 193; docs/ardupilot_sitl.md
        "(e)"): a GCS that knows only common must frame and count them, not take them for
        lost messages."""
        s = self.autopilot.state
        lat, lon = self._latlon(now) if self.ready(now) else (0, 0)
        flags = 831 if self.ready(now) else 167  # EKF: + horizontal position once ready
        return [
            APM.MAVLink_meminfo_message(4096, 65535),
            APM.MAVLink_ahrs2_message(0.0, 0.0, float(math.pi / 2 - s.yaw_rad), s.alt_m, lat, lon),
            APM.MAVLink_ekf_status_report_message(flags, 0.01, 0.02, 0.01, 0.0, 0.0),
        ]

    def _heartbeat(self, now: float) -> Any:
        ap = self.autopilot
        b = self.mode.behaviour
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if b is Behaviour.MANUAL:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif b is Behaviour.GUIDED:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            base |= (
                M.MAV_MODE_FLAG_AUTO_ENABLED
                | M.MAV_MODE_FLAG_GUIDED_ENABLED
                | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
        if ap.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.failsafe:
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
        autopilot = M.MAV_AUTOPILOT_PX4 if self.flavour == "px4" else M.MAV_AUTOPILOT_ARDUPILOTMEGA
        return M.MAVLink_heartbeat_message(
            MAV_TYPES[self.kind], autopilot, base, self.mode.custom_mode, status, 3
        )

    def _velocity_ned(self) -> tuple[float, float, float]:
        s = self.autopilot.state
        return (s.speed_m_s * math.sin(s.yaw_rad), s.speed_m_s * math.cos(s.yaw_rad), -s.vz_m_s)

    def _global_position_int(self, now: float) -> Any:
        s = self.autopilot.state
        lat, lon = self._latlon(now) if self.ready(now) else (0, 0)  # no origin yet
        vn, ve, vd = self._velocity_ned()
        return M.MAVLink_global_position_int_message(
            self.time_boot_ms(now),
            lat,
            lon,
            round((self.home.alt_amsl_m + s.alt_m) * 1000.0),
            round(s.alt_m * 1000.0),
            round(vn * 100.0),
            round(ve * 100.0),
            round(vd * 100.0),
            _heading_cdeg(s.yaw_rad),
        )

    def _gps_raw_int(self, now: float) -> Any:
        s = self.autopilot.state
        lat, lon = self._latlon(now)
        return M.MAVLink_gps_raw_int_message(
            int((self.unix_epoch_s + now) * 1e6),
            M.GPS_FIX_TYPE_3D_FIX if self.ready(now) else M.GPS_FIX_TYPE_NO_FIX,
            lat,
            lon,
            round((self.home.alt_amsl_m + s.alt_m) * 1000.0),
            121,
            200,
            min(round(s.speed_m_s * 100.0), UINT16_MAX - 1),
            _heading_cdeg(s.yaw_rad) if s.speed_m_s > 0.1 else UINT16_MAX,
            12,
        )

    def _attitude(self, now: float) -> Any:
        ap = self.autopilot
        s = ap.state
        w = ap.yaw_rate_rad_s
        if self.kind == "fixed_wing" and ap.in_air:
            roll = -math.atan(s.speed_m_s * w / 9.80665)
            pitch = math.asin(max(-1.0, min(1.0, s.vz_m_s / max(s.speed_m_s, 1.0))))
        elif self.kind == "multicopter" and ap.in_air:
            roll = 0.0
            pitch = -0.02 * s.speed_m_s
        else:
            roll = pitch = 0.0
        yaw = (math.pi / 2 - s.yaw_rad + math.pi) % (2 * math.pi) - math.pi
        return M.MAVLink_attitude_message(self.time_boot_ms(now), roll, pitch, yaw, 0.0, 0.0, -w)

    def _vfr_hud(self, now: float) -> Any:
        ap = self.autopilot
        s = ap.state
        moving = ap.armed and (s.speed_m_s > 0.1 or ap.in_air)
        return M.MAVLink_vfr_hud_message(
            s.speed_m_s,
            s.speed_m_s,
            _heading_cdeg(s.yaw_rad) // 100,
            (60 if self.kind == "fixed_wing" else 45) if moving else 0,
            self.home.alt_amsl_m + s.alt_m,
            s.vz_m_s,
        )

    def _battery(self) -> tuple[float, int, int]:
        """(remaining fraction, voltage [mV], current [cA])."""
        endurance, cells = BATTERY[self.kind]
        left = max(0.0, 1.0 - self._energy_s / endurance)
        volts = cells * (3.5 + 0.7 * left)
        ap = self.autopilot
        moving = ap.armed and (ap.state.speed_m_s > 0.1 or ap.in_air)
        amps = 15.0 if moving else (1.0 if ap.armed else 0.3)
        return left, int(volts * 1000), int(amps * 100)

    def _sys_status(self, now: float) -> Any:
        left, mv, ca = self._battery()
        c = self.counters
        errors = sum(
            c[k] for k in ("rx_bad_crc", "rx_bad_prefix", "rx_bad_length", "rx_bad_payload")
        )
        drops = c["rx_seq_gaps"]
        rate = int(10000 * drops / max(1, drops + c["rx_frames"]))
        # the pre-arm bit is reported present and enabled, healthy once the checks pass
        pre = M.MAV_SYS_STATUS_PREARM_CHECK
        health = SENSORS | pre if self.ready(now) else SENSORS & ~M.MAV_SYS_STATUS_SENSOR_GPS
        return M.MAVLink_sys_status_message(
            SENSORS | pre, SENSORS | pre, health, 200, mv, ca, int(round(left * 100)), rate,
            min(errors, UINT16_MAX), 0, 0, 0, 0,
        )  # fmt: skip

    def _battery_status(self, now: float) -> Any:
        left, mv, ca = self._battery()
        endurance, _ = BATTERY[self.kind]
        voltages = [mv] + [UINT16_MAX] * 9
        used_mah = int(self._energy_s / endurance * 5000)
        return M.MAVLink_battery_status_message(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            INT16_MAX,
            voltages,
            ca,
            used_mah,
            -1,
            int(round(left * 100)),
            int(left * endurance),
            M.MAV_BATTERY_CHARGE_STATE_OK if left > 0.2 else M.MAV_BATTERY_CHARGE_STATE_LOW,
        )

    def _home_position(self, now: float) -> Any:
        lat, lon = self.grid.world_to_latlon(self.home.x_m, self.home.y_m)
        return M.MAVLink_home_position_message(
            round(float(lat) * 1e7),
            round(float(lon) * 1e7),
            round(self.home.alt_amsl_m * 1000.0),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int((self.unix_epoch_s + now) * 1e6),
        )

    def _extended_sys_state(self, now: float) -> Any:
        ap = self.autopilot
        if not ap.aircraft or ap.landed:
            landed = M.MAV_LANDED_STATE_ON_GROUND
        elif ap.behaviour is Behaviour.TAKEOFF:
            landed = M.MAV_LANDED_STATE_TAKEOFF
        elif ap.behaviour is Behaviour.LAND or (ap.state.vz_m_s < -0.5 and ap.state.alt_m < 5):
            landed = M.MAV_LANDED_STATE_LANDING
        else:
            landed = M.MAV_LANDED_STATE_IN_AIR
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, landed)

    def _mission_current(self, now: float) -> Any:
        ap = self.autopilot
        n = ap.nav_count()
        if n <= 0:
            state, total, seq = M.MISSION_STATE_NO_MISSION, UINT16_MAX, 0
        else:
            total = n
            seq = ap.seq
            if ap.mission_done:
                state = M.MISSION_STATE_COMPLETE
            elif not ap.mission_started:
                state = M.MISSION_STATE_NOT_STARTED
            elif ap.behaviour is Behaviour.AUTO:
                state = M.MISSION_STATE_ACTIVE
            else:
                state = M.MISSION_STATE_PAUSED
        in_mission = 1 if self.mode.behaviour is Behaviour.AUTO else 2
        return M.MAVLink_mission_current_message(seq, total, state, in_mission)

    def _system_time(self, now: float) -> Any:
        return M.MAVLink_system_time_message(
            int((self.unix_epoch_s + now) * 1e6), self.time_boot_ms(now)
        )

    def _autopilot_version(self, now: float) -> Any:
        if self.flavour == "px4":
            caps = CAPABILITIES | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 official
        else:
            # ArduPilot: MAVLink FTP (only @MISSION/mission.dat is served, sim/mavlink/ftp.py)
            caps = (
                CAPABILITIES
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | M.MAV_PROTOCOL_CAPABILITY_FTP
            )
            version = (4 << 24) | (5 << 16) | (7 << 8) | 255  # 4.5.7 official
        uid = (0x4F555452 << 32) | (self.index << 8) | self.sysid  # "OUTR"
        return M.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid
        )
