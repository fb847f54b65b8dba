"""One vehicle on the link (the pymavlink backend): its state, its protocols, its commands.

A :class:`Vehicle` is made by :class:`gcs.link.fleet.MavlinkFleet` for every autopilot
component heard. Its state is updated in the fleet's I/O thread through the
``{domain type: handler}`` table :data:`Vehicle._HANDLERS`; its public methods (upload,
arm, set_mode, ...) may be called from any thread: they hand the work to the I/O thread and
wait for the protocol to finish, raising a :class:`~gcs.link.errors.LinkError` that names the
vehicle and the reason when it does not.

Mission indices in this API count the caller's items from 0. On ArduPilot the vehicle keeps
its home position at seq 0, so uploads get a home item put in front, downloads lose it, and
MISSION_CURRENT / MISSION_ITEM_REACHED / DO_SET_MISSION_CURRENT are shifted by one.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

from pymavlink.dialects.v20 import common as mavlink

import gcs.link.sequences as sequences
from gcs.link.command import CommandResult, CommandTracker, PendingCommand
from gcs.link.errors import (
    CommandFailed,
    ConditionTimeout,
    LinkError,
    LinkLost,
    MissionTransferFailed,
)
from gcs.link.events import (
    LinkLostEvent,
    LinkRecoveredEvent,
    MissionItemReachedEvent,
    StatusTextEvent,
    UploadReport,
    VehicleRebooted,
    VehicleState,
)
from gcs.link.ftp import FtpWrite, mission_dat
from gcs.link.messages import (
    Attitude,
    AutopilotVersion,
    BatteryStatus,
    CommandAck,
    ExtendedState,
    FtpReply,
    GlobalPosition,
    GpsRaw,
    Heartbeat,
    HomePosition,
    MissionAck,
    MissionCount,
    MissionCurrent,
    MissionItem,
    MissionItemReached,
    MissionRequest,
    ParamValue,
    ReceivedItem,
    StatusText,
    SysStatus,
    SystemTime,
    VfrHud,
    command_int,
    command_long,
    deg_e7,
    param_number,
    param_wire_value,
)
from gcs.link.mission_protocol import Clear, Download, Outcome, Transfer, TransferState, Upload
from gcs.link.modes import (
    Autopilot,
    ModeTable,
    Role,
    VehicleKind,
    autopilot_from_heartbeat,
    kind_from_mav_type,
    mode_table,
)
from gcs.link.services import FleetServices
from gcs.link.stored import first_mismatch
from gcs.link.timing import RttEstimator

__all__ = ["Vehicle"]

log = logging.getLogger(__name__)

T = TypeVar("T")
Message = Any

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FORCE_ARM_MAGIC = 21196.0
# SET_POSITION_TARGET_GLOBAL_INT.type_mask: use position only
POSITION_ONLY_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


@dataclass
class _Telemetry:
    heartbeat: Heartbeat | None = None
    position: GlobalPosition | None = None
    gps: GpsRaw | None = None
    attitude: Attitude | None = None
    hud: VfrHud | None = None
    sys_status: SysStatus | None = None
    battery: BatteryStatus | None = None
    home: HomePosition | None = None
    extended: ExtendedState | None = None
    mission_current: MissionCurrent | None = None
    last_reached_seq: int | None = None
    time_boot_s: float | None = None
    capabilities: AutopilotVersion | None = None
    statustexts: deque[StatusText] = field(default_factory=lambda: deque(maxlen=64))


def _set(attr: str) -> Callable[[Vehicle, Any, float, float], list[Message]]:
    """A handler that just keeps the latest value in ``_Telemetry.<attr>``."""

    def handler(self: Vehicle, value: Any, now_p: float, now_m: float) -> list[Message]:
        setattr(self._t, attr, value)
        return []

    return handler


@dataclass
class _ParamOp:
    """A PARAM_SET or PARAM_REQUEST_READ waiting for its PARAM_VALUE."""

    msg: Message
    future: Future[float]
    deadline: float = 0.0
    attempts: int = 0


@dataclass
class _Op:
    """A mission transfer queued or running, with what to do when it ends."""

    transfer: Transfer
    on_done: Callable[[Outcome], None]
    started: bool = False
    not_before: float = 0.0  # protocol-clock time before which it does not start (a retry)


class Vehicle:
    """An autopilot on the link: live state, mission protocol, commands, start sequences."""

    backend = "pymavlink"

    def __init__(
        self,
        fleet: FleetServices,
        *,
        name: str,
        sysid: int,
        compid: int,
        heartbeat: Heartbeat,
        now_s: float,
    ) -> None:
        self._fleet = fleet
        self.name = name
        self.sysid = sysid
        self.compid = compid
        self.autopilot = autopilot_from_heartbeat(heartbeat.autopilot)
        self.kind = kind_from_mav_type(heartbeat.mav_type)
        self.modes: ModeTable | None
        try:
            self.modes = mode_table(self.autopilot, self.kind)
        except LinkError:
            self.modes = None
        self._t = _Telemetry(heartbeat=heartbeat)
        self.link_up = True
        self.last_heard_s = now_s
        self.link_losses = 0
        self.link_recoveries = 0
        self._lost_since = 0.0
        self.rtt = RttEstimator()
        self._commands = CommandTracker(fleet.timing, self.rtt)
        self._ops: deque[_Op] = deque()
        self._mission_items: tuple[MissionItem, ...] | None = None  # last known, caller's view
        self._params: dict[str, float] = {}
        self._param_ops: dict[str, _ParamOp] = {}
        self._bytewise_params = self.autopilot is Autopilot.PX4
        self._reached: deque[int] = deque(maxlen=256)  # caller's indices, newest last
        self._reached_count = 0
        self._probe_pending = True
        self._probes = 0
        self._next_probe_s = 0.0
        self._statustext_count = 0
        self._reboot_candidate: tuple[float, float] | None = None  # (boot time, mission time)
        self.boot_time_outliers = 0  # boot-time samples that jumped back and were not believed
        self._ftp_seq = 0  # MAVLink FTP request numbers, one counter per vehicle
        self._ftp_refused = False  # an FTP mission write failed once: the mission protocol only
        self._vehicle_count: int | None = None  # items the vehicle holds (wire count)
        self.ftp_writes = 0

    # ------------------------------------------------------------------------------------
    # identity

    @property
    def target(self) -> tuple[int, int]:
        return self.sysid, self.compid

    @property
    def home_shim(self) -> int:
        """1 when the vehicle keeps home at mission seq 0 (ArduPilot), else 0."""
        return 1 if self.autopilot is Autopilot.ARDUPILOT else 0

    @property
    def download_window(self) -> int:
        """Mission item requests kept outstanding in a download: the link timing's window for
        ArduPilot (which answers each request on its own), 1 for PX4 and any other autopilot
        (PX4 abandons a download on a request it does not expect next)."""
        return self._fleet.timing.download_window if self.autopilot is Autopilot.ARDUPILOT else 1

    def __repr__(self) -> str:
        return f"Vehicle({self.name!r}, sysid={self.sysid}, {self.autopilot} {self.kind})"

    # ------------------------------------------------------------------------------------
    # I/O thread: incoming values

    def _handle(self, value: object, now_p: float, now_m: float) -> list[Message]:
        """Take one decoded value (I/O thread). Returns messages to send."""
        self.last_heard_s = now_m
        if not self.link_up:
            self.link_up = True
            self.link_recoveries += 1
            self._fleet.emit(
                LinkRecoveredEvent(self.name, now_m, outage_s=now_m - self._lost_since)
            )
        handler = self._HANDLERS.get(type(value))
        if handler is None:
            return []
        return handler(self, value, now_p, now_m)

    def _on_heartbeat(self, hb: Heartbeat, now_p: float, now_m: float) -> list[Message]:
        self._t.heartbeat = hb
        return []

    def _on_position(self, pos: GlobalPosition, now_p: float, now_m: float) -> list[Message]:
        self._boot_time(pos.time_boot_s, now_m)
        if pos.latitude_deg == 0.0 and pos.longitude_deg == 0.0:
            # ArduPilot sends lat = lon = 0 (and an altitude from nowhere) until its EKF has
            # an origin: no position yet, not one off the coast of Africa
            return []
        self._t.position = pos
        return []

    def _boot_time(self, time_boot_s: float, now_m: float) -> None:
        """Follow the vehicle's boot clock; a jump back is a reboot once a second sample, at
        least half a second later, runs on from it at the mission clock's pace (within 2 s):
        one stray or forged sample (a broken radio, an attacker) is counted in
        ``boot_time_outliers`` and changes nothing."""
        last = self._t.time_boot_s
        if last is not None and time_boot_s + 1.0 < last:
            cand = self._reboot_candidate
            if (
                cand is not None
                and now_m - cand[1] >= 0.5
                and time_boot_s > cand[0]
                and abs((time_boot_s - cand[0]) - (now_m - cand[1])) <= 2.0
            ):
                self._reboot_candidate = None
                log.warning(
                    "%s rebooted (boot time %.1f s -> %.1f s)", self.name, last, time_boot_s
                )
                self._fleet.emit(VehicleRebooted(self.name, now_m))
                self._probe_pending = True
                self._t.capabilities = None
                self._mission_items = None
                self._t.time_boot_s = time_boot_s
                return
            if cand is None or now_m - cand[1] > 5.0 or time_boot_s < cand[0]:
                self._reboot_candidate = (time_boot_s, now_m)
            self.boot_time_outliers += 1
            return
        self._t.time_boot_s = time_boot_s

    def _on_attitude(self, att: Attitude, now_p: float, now_m: float) -> list[Message]:
        self._boot_time(att.time_boot_s, now_m)
        self._t.attitude = att
        return []

    def _on_statustext(self, st: StatusText, now_p: float, now_m: float) -> list[Message]:
        self._t.statustexts.append(st)
        self._statustext_count += 1
        self._fleet.emit(StatusTextEvent(self.name, now_m, st.severity, st.text))
        return []

    def _on_reached(self, r: MissionItemReached, now_p: float, now_m: float) -> list[Message]:
        self._t.last_reached_seq = r.seq
        index = r.seq - self.home_shim
        self._reached.append(index)
        self._reached_count += 1
        if index >= 0:
            self._fleet.emit(MissionItemReachedEvent(self.name, now_m, index))
        return []

    def _on_command_ack(self, ack: CommandAck, now_p: float, now_m: float) -> list[Message]:
        if ack.target_system not in (0, self._fleet.gcs_sysid):
            return []  # another GCS's command
        return self._commands.on_ack(ack, now_p)

    def _on_mission_message(self, value: Any, now_p: float, now_m: float) -> list[Message]:
        target = getattr(value, "target_system", 0)
        if target not in (0, self._fleet.gcs_sysid):
            return []  # another GCS's transfer
        if not self._ops or not self._ops[0].started:
            if isinstance(value, MissionRequest):
                self._fleet.count_stray()
            return []
        op = self._ops[0]
        out = op.transfer.on_message(value, now_p)
        return out + self._after_transfer_step(now_p)

    def _on_version(self, v: AutopilotVersion, now_p: float, now_m: float) -> list[Message]:
        self._t.capabilities = v
        return []

    def _on_param_value(self, pv: ParamValue, now_p: float, now_m: float) -> list[Message]:
        number = param_number(pv.value, pv.param_type, bytewise=self._bytewise_params)
        self._params[pv.name] = number
        pending = self._param_ops.pop(pv.name, None)
        if pending is not None:
            pending.future.set_result(number)
        return []

    def _on_system_time(self, st: SystemTime, now_p: float, now_m: float) -> list[Message]:
        self._boot_time(st.time_boot_s, now_m)
        return []

    _HANDLERS: ClassVar[dict[type, Callable[[Vehicle, Any, float, float], list[Message]]]] = {
        Heartbeat: _on_heartbeat,
        GlobalPosition: _on_position,
        GpsRaw: _set("gps"),
        Attitude: _on_attitude,
        VfrHud: _set("hud"),
        SysStatus: _set("sys_status"),
        BatteryStatus: _set("battery"),
        HomePosition: _set("home"),
        ExtendedState: _set("extended"),
        MissionCurrent: _set("mission_current"),
        MissionItemReached: _on_reached,
        StatusText: _on_statustext,
        CommandAck: _on_command_ack,
        AutopilotVersion: _on_version,
        SystemTime: _on_system_time,
        ParamValue: _on_param_value,
        MissionCount: _on_mission_message,
        MissionRequest: _on_mission_message,
        MissionAck: _on_mission_message,
        ReceivedItem: _on_mission_message,
        FtpReply: _on_mission_message,
    }

    # ------------------------------------------------------------------------------------
    # I/O thread: time

    def _tick(self, now_p: float, now_m: float) -> list[Message]:
        out: list[Message] = []
        if self.link_up and now_m - self.last_heard_s > self._fleet.timing.link_loss_s:
            self.link_up = False
            self.link_losses += 1
            self._lost_since = self.last_heard_s
            self._fleet.emit(LinkLostEvent(self.name, now_m, silent_s=now_m - self.last_heard_s))
        if self.link_up and (
            self._probe_pending
            or (self._t.capabilities is None and self._probes < 3 and now_m >= self._next_probe_s)
        ):
            # probe on discovery and after a reboot; again (3 tries) while AUTOPILOT_VERSION
            # has not come (the ACK can arrive and the message be lost)
            if self._probe_pending:
                self._probes = 0
            self._probe_pending = False
            self._probes += 1
            self._next_probe_s = now_m + 5.0
            out += self._start_probe(now_p)
        out += self._commands.on_tick(now_p)
        out += self._tick_params(now_p)
        if self._ops and self._ops[0].started:
            out += self._ops[0].transfer.on_tick(now_p)
            out += self._after_transfer_step(now_p)
        elif self._ops:
            out += self._start_next_op(now_p)  # a retry whose wait is over
        return out

    def _tick_params(self, now_p: float) -> list[Message]:
        out: list[Message] = []
        t = self._fleet.timing
        for name, op in list(self._param_ops.items()):
            if now_p < op.deadline:
                continue
            if op.attempts > t.command_retries:
                del self._param_ops[name]
                op.future.set_exception(
                    CommandFailed(self.name, f"parameter {name}", "TIMEOUT",
                                  f"no PARAM_VALUE after {op.attempts} attempt(s)")
                )  # fmt: skip
                continue
            op.attempts += 1
            op.deadline = now_p + t.command_timeout_s
            out.append(op.msg)
        return out

    def _after_transfer_step(self, now_p: float) -> list[Message]:
        out: list[Message] = []
        while self._ops and self._ops[0].started and self._ops[0].transfer.done:
            op = self._ops.popleft()
            assert op.transfer.outcome is not None
            op.on_done(op.transfer.outcome)
            out += self._start_next_op(now_p)
        return out

    def _start_next_op(self, now_p: float) -> list[Message]:
        if self._ops and not self._ops[0].started and now_p >= self._ops[0].not_before:
            self._ops[0].started = True
            return self._ops[0].transfer.start(now_p)
        return []

    def _enqueue(self, op: _Op, now_p: float) -> list[Message]:
        self._ops.append(op)
        if len(self._ops) == 1:
            return self._start_next_op(now_p)
        return []

    def _close(self, now_p: float) -> None:
        self._commands.cancel_all(now_p)
        for pending in self._param_ops.values():
            pending.future.set_exception(LinkError(f"{self.name}: the fleet was closed"))
        self._param_ops.clear()
        while self._ops:
            op = self._ops.popleft()
            op.on_done(Outcome(TransferState.FAILED, "CLOSED"))

    # ------------------------------------------------------------------------------------
    # I/O thread: capability probe and streams

    def _start_probe(self, now_p: float) -> list[Message]:
        """AUTOPILOT_VERSION via MAV_CMD_REQUEST_MESSAGE, else the legacy
        MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES; then HOME_POSITION and stream rates."""
        out: list[Message] = []

        def legacy(result: CommandResult) -> None:
            if not result.accepted and self._t.capabilities is None:
                self._fleet.io_send(
                    self,
                    self._commands.submit(
                        self._pending(
                            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1.0,), lambda r: None
                        ),
                        self._fleet.protocol_clock.now(),
                    ),
                )

        out += self._commands.submit(
            self._pending(
                mavlink.MAV_CMD_REQUEST_MESSAGE,
                (float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),),
                legacy,
            ),
            now_p,
        )
        out += self._commands.submit(
            self._pending(
                mavlink.MAV_CMD_REQUEST_MESSAGE,
                (float(mavlink.MAVLINK_MSG_ID_HOME_POSITION),),
                lambda r: None,
            ),
            now_p,
        )
        for msg_id, rate_hz in self._fleet.config.stream_rates_hz.items():
            interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
            out += self._commands.submit(
                self._pending(
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    (float(msg_id), interval_us),
                    lambda r: None,
                ),
                now_p,
            )
        return out

    def _pending(
        self,
        command: int,
        params: tuple[float, ...],
        on_done: Callable[[CommandResult], None],
    ) -> PendingCommand:
        sysid, compid = self.target
        return PendingCommand(
            command,
            lambda confirmation: command_long(
                sysid, compid, command, params, confirmation=confirmation
            ),
            on_done,
        )

    # ------------------------------------------------------------------------------------
    # any thread: state

    def state(self) -> VehicleState:
        """A snapshot of what was last heard."""
        with self._fleet.lock:
            t = self._t
            hb, pos, hud = t.heartbeat, t.position, t.hud
            mode = "UNKNOWN"
            if hb is not None and self.modes is not None:
                mode = self.modes.name(hb.custom_mode)
            mc = t.mission_current
            shim = self.home_shim
            index = None if mc is None else mc.seq - shim
            # MISSION_CURRENT.total excludes a home item kept in the mission (spec)
            count = None if mc is None or mc.total is None else mc.total
            if count is None and self._mission_items is not None:
                count = len(self._mission_items)
            reached = None if t.last_reached_seq is None else t.last_reached_seq - shim
            battery = t.battery.remaining_pct if t.battery else None
            if battery is None and t.sys_status is not None:
                battery = t.sys_status.battery_remaining_pct
            return VehicleState(
                name=self.name,
                sysid=self.sysid,
                compid=self.compid,
                autopilot=self.autopilot,
                kind=self.kind,
                link_up=self.link_up,
                last_heard_s=self.last_heard_s,
                mode=mode,
                armed=bool(hb and hb.armed),
                time_boot_s=t.time_boot_s,
                latitude_deg=pos.latitude_deg if pos else None,
                longitude_deg=pos.longitude_deg if pos else None,
                altitude_amsl_m=pos.altitude_amsl_m if pos else None,
                relative_altitude_m=pos.relative_altitude_m if pos else None,
                velocity_north_m_s=pos.velocity_north_m_s if pos else None,
                velocity_east_m_s=pos.velocity_east_m_s if pos else None,
                velocity_down_m_s=pos.velocity_down_m_s if pos else None,
                heading_deg=pos.heading_deg if pos else None,
                ground_speed_m_s=pos.ground_speed_m_s if pos else None,
                airspeed_m_s=hud.airspeed_m_s if hud else None,
                battery_remaining_pct=battery,
                home_latitude_deg=t.home.latitude_deg if t.home else None,
                home_longitude_deg=t.home.longitude_deg if t.home else None,
                home_altitude_amsl_m=t.home.altitude_amsl_m if t.home else None,
                landed_state=t.extended.landed_state if t.extended else None,
                mission_index=index if index is None or index >= 0 else None,
                mission_count=count,
                last_reached_index=reached if reached is None or reached >= 0 else None,
                capabilities=t.capabilities.capabilities if t.capabilities else None,
                gps_fix_type=t.gps.fix_type if t.gps else None,
                prearm_ok=t.sys_status.prearm_ok if t.sys_status else None,
            )

    def status_texts(self, since: int | None = None) -> list[StatusText]:
        """The STATUSTEXTs kept (the last 64), or those after :attr:`statustext_count` was
        ``since``."""
        with self._fleet.lock:
            texts = list(self._t.statustexts)
            if since is None:
                return texts
            return texts[len(texts) - min(self._statustext_count - since, len(texts)) :]

    @property
    def statustext_count(self) -> int:
        with self._fleet.lock:
            return self._statustext_count

    def not_ready(self) -> list[str]:
        """What keeps the vehicle from starting a mission, as the autopilot reports it: no
        position or home yet, no 3D GPS fix, pre-arm checks failing (ArduPilot's SYS_STATUS
        pre-arm bit stays unhealthy until its EKF uses GPS). Empty: ready."""
        st = self.state()
        missing = []
        if st.latitude_deg is None:
            missing.append("no position yet")
        if st.home_latitude_deg is None:
            missing.append("no home position yet")
        if st.gps_fix_type is not None and st.gps_fix_type < mavlink.GPS_FIX_TYPE_3D_FIX:
            missing.append(f"GPS fix type {st.gps_fix_type} (3D fix needed)")
        if st.prearm_ok is False:
            missing.append("pre-arm checks failing")
        return missing

    def wait_ready(self, *, timeout_s: float) -> VehicleState:
        """Block until :meth:`not_ready` is empty (``timeout_s``: mission time); raise a
        :class:`~gcs.link.errors.ConditionTimeout` that says what was still missing and what
        the vehicle said meanwhile when it does not get there."""
        mark = self.statustext_count
        try:
            return self.wait_until(
                lambda s: not self.not_ready(), timeout_s=timeout_s, what="ready to start"
            )
        except ConditionTimeout:
            said = _said(self.status_texts(mark))
            raise ConditionTimeout(
                f"{self.name}: not ready to start within {timeout_s:g} s: "
                f"{'; '.join(self.not_ready())}{said}"
            ) from None

    def wait_until(
        self, predicate: Callable[[VehicleState], bool], *, timeout_s: float, what: str = ""
    ) -> VehicleState:
        """Block until ``predicate(state())`` holds; ``timeout_s`` is mission time. Raise
        :class:`~gcs.link.errors.VehicleNotFound` (a TimeoutError) when it does not."""
        self._fleet.wait_for(
            lambda: predicate(self.state()), timeout_s, f"{self.name}: {what or 'condition'}"
        )
        return self.state()

    # ------------------------------------------------------------------------------------
    # any thread: missions

    def _check_link(self) -> None:
        if not self.link_up:
            raise LinkLost(
                f"{self.name}: link is down (nothing heard for "
                f"{self._fleet.clock.now() - self.last_heard_s:.1f} s)"
            )

    def _wire_items(
        self, items: Sequence[MissionItem], mission_type: int
    ) -> tuple[MissionItem, ...]:
        if mission_type != MISSION or not self.home_shim:
            return tuple(items)
        home = self._t.home
        if home is not None:
            shim = MissionItem.waypoint(
                home.latitude_deg,
                home.longitude_deg,
                home.altitude_amsl_m,
                frame=mavlink.MAV_FRAME_GLOBAL_INT,
            )
        else:
            shim = MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_INT)
        return (shim, *items)

    def _transfer_budget_s(self, n_items: int) -> float:
        t = self._fleet.timing
        per_step = max(t.mission_timeout_s, t.mission_item_timeout_s) * (t.mission_retries + 1)
        return per_step * 3 + n_items * t.mission_item_timeout_s * (t.mission_retries + 1)

    def upload_mission_async(
        self,
        items: Sequence[MissionItem],
        *,
        verify: bool = True,
        mission_type: int = MISSION,
        current_index: int | None = None,
        method: str = "auto",
    ) -> Future[UploadReport]:
        """Start an upload (and read-back); the Future gives the report or raises.

        ``method``: ``"mission"`` (the mission protocol), ``"ftp"`` (the whole list over
        MAVLink FTP, ArduPilot) or ``"auto"``: FTP where it spares an ArduPilot Rover or
        Copter a restart of its current command per item (:meth:`_ftp_worthwhile`), else the
        mission protocol.

        A transfer that failed for a reason that may pass (a timeout, a lost ACK, the
        vehicle busy or answering out of turn) is tried again from the start, up to
        ``LinkTiming.mission_attempts`` in all; a refusal (no space, an unsupported or
        invalid item) or a read-back that differs after an accepted upload is not."""
        items = tuple(items)
        wire = self._wire_items(items, mission_type)
        shim = self.home_shim if mission_type == MISSION else 0
        result: Future[UploadReport] = Future()
        clock = self._fleet.protocol_clock
        t0 = clock.now()
        fleet = self._fleet
        current_seq = None if current_index is None else current_index + shim
        attempts = fleet.timing.mission_attempts
        tries = {"n": 1, "retransmissions": 0}

        def fail(operation: str, why: str, detail: str = "") -> None:
            """Retry (queued first, in the I/O thread) or give up."""
            if why in _RETRYABLE and tries["n"] < attempts:
                tries["n"] += 1
                # 0.5 s, 1 s, ... apart: ArduPilot refuses uploads (NO_SPACE) for the first
                # half second after boot, and a busy vehicle needs a moment
                wait = 0.5 * 2 ** (tries["n"] - 2)
                log.info(
                    "%s: mission %s failed: %s; trying again in %g s (%d of %d)",
                    self.name, operation, why, wait, tries["n"], attempts,
                )  # fmt: skip
                op = _Op(new_upload(), uploaded_cb(), not_before=clock.now() + wait)
                self._ops.appendleft(op)
                if operation == "upload":
                    # end the vehicle's side of the broken upload (else it answers the next
                    # MISSION_COUNT with DENIED until its own 8 s timeout)
                    cancel = mavlink.MAVLink_mission_ack_message(
                        *self.target, mavlink.MAV_MISSION_OPERATION_CANCELLED, mission_type
                    )
                    fleet.io_send(self, [cancel])
                return
            if tries["n"] > 1:
                detail = f"{detail}; " if detail else ""
                detail += f"after {tries['n']} attempts"
            result.set_exception(MissionTransferFailed(self.name, operation, why, detail))

        def report(
            outcome_up: Outcome, t_up: float, verified: bool, extra: int, held: int | None = None
        ) -> None:
            if mission_type == MISSION:
                self._mission_items = items
                self._vehicle_count = len(wire) if held is None else held
            result.set_result(
                UploadReport(
                    self.name,
                    items,
                    clock.now() - t0,
                    t_up - t0,
                    tries["retransmissions"] + outcome_up.retransmissions + extra,
                    verified,
                    outcome_up.result,
                    tries["n"],
                )
            )

        def verified_cb(outcome_up: Outcome, t_up: float) -> Callable[[Outcome], None]:
            def done(outcome: Outcome) -> None:
                if outcome.state is not TransferState.DONE:
                    tries["retransmissions"] += outcome_up.retransmissions
                    fail("read-back", outcome.result, f"upload ended {outcome_up.result}")
                    return
                back = outcome.items[shim:]
                mismatch = first_mismatch(wire[shim:], back, self.autopilot, self.kind)
                if mismatch is not None:
                    tries["retransmissions"] += outcome_up.retransmissions
                    if outcome_up.state is TransferState.UNCERTAIN:
                        # the final ACK never came: the vehicle may have kept its old mission
                        detail = f"{mismatch}; the upload's last ACK was {outcome_up.result}"
                        fail("upload", "ACK_LOST", detail)
                    else:
                        result.set_exception(
                            MissionTransferFailed(self.name, "upload", "VERIFY_MISMATCH", mismatch)
                        )
                    return
                report(outcome_up, t_up, True, outcome.retransmissions)

            return done

        def uploaded_cb() -> Callable[[Outcome], None]:
            up = current["upload"]

            def uploaded(outcome: Outcome) -> None:
                t_up = clock.now()
                if outcome.state is TransferState.FAILED:
                    tries["retransmissions"] += outcome.retransmissions
                    fail("upload", outcome.result)
                    return
                if verify or outcome.state is TransferState.UNCERTAIN:
                    dl = Download(
                        self.target,
                        mission_type,
                        fleet.timing,
                        self.rtt,
                        stray_acks=up.extra_last_sends,
                        window=self.download_window,
                    )
                    # queued right behind (this runs in the I/O thread, in _after_transfer_step)
                    self._ops.appendleft(_Op(dl, verified_cb(outcome, t_up)))
                    return
                report(outcome, t_up, False, 0)

            return uploaded

        current: dict[str, Upload] = {}

        def new_upload() -> Upload:
            current["upload"] = Upload(
                self.target,
                mission_type,
                fleet.timing,
                self.rtt,
                items=wire,
                current_seq=current_seq,
            )
            return current["upload"]

        def start(now_p: float) -> list[Message]:
            if method == "ftp" or (method == "auto" and self._ftp_worthwhile(mission_type)):
                return self._enqueue(ftp_op(), now_p)
            up = new_upload()
            return self._enqueue(_Op(up, uploaded_cb()), now_p)

        def ftp_op() -> _Op:
            """The whole list written at once over MAVLink FTP (gcs/link/ftp.py): padded to
            what the vehicle holds with copies of the last item, read back, and the mission
            protocol taken instead if the vehicle refuses the file or it does not read back
            (ArduPilot ACKs a file it did not take)."""
            padded = list(wire)
            held = self._vehicle_count or 0
            padded += [wire[-1]] * max(held - len(wire), 0)
            data = mission_dat(padded[shim:], start=shim, target=self.target)
            fw = FtpWrite(self.target, mission_type, fleet.timing, self.rtt, data=data,
                          seq0=self._ftp_seq)  # fmt: skip

            def written(outcome: Outcome) -> None:
                self._ftp_seq = fw.next_seq
                t_up = clock.now()
                if outcome.state is not TransferState.DONE:
                    log.warning(
                        "%s: mission over MAVLink FTP failed (%s); using the mission protocol",
                        self.name, outcome.result,
                    )  # fmt: skip
                    # no such file or command, or no answer: not again; a refused list (too
                    # long, an item it does not take) only this time: the protocol says why
                    self._ftp_refused = outcome.result in _FTP_UNSUPPORTED
                    self._ops.appendleft(_Op(new_upload(), uploaded_cb()))
                    return
                self.ftp_writes += 1
                dl = Download(
                    self.target, mission_type, fleet.timing, self.rtt, window=self.download_window
                )
                self._ops.appendleft(_Op(dl, ftp_verified(outcome, t_up, len(padded))))

            return _Op(fw, written)

        def ftp_verified(outcome_up: Outcome, t_up: float, n: int) -> Callable[[Outcome], None]:
            def done(outcome: Outcome) -> None:
                if outcome.state is not TransferState.DONE:
                    fail("read-back", outcome.result, "after a MAVLink FTP write")
                    return
                back = outcome.items[shim:]
                sent = list(wire[shim:]) + [wire[-1]] * (n - len(wire))
                mismatch = first_mismatch(sent, back, self.autopilot, self.kind)
                if mismatch is not None:
                    # ArduPilot ACKs the close of a file it did not take (too long for its
                    # storage, a gap) and keeps its list: the mission protocol, which says
                    # why it refuses, goes instead, for this upload only
                    log.warning(
                        "%s: the mission written over MAVLink FTP did not read back (%s); "
                        "using the mission protocol", self.name, mismatch,
                    )  # fmt: skip
                    tries["retransmissions"] += outcome_up.retransmissions
                    self._ops.appendleft(_Op(new_upload(), uploaded_cb()))
                    return
                report(outcome_up, t_up, True, outcome.retransmissions, len(outcome.items))

            return done

        self._check_link()
        fleet.submit_io(self, start)
        return result

    def _ftp_worthwhile(self, mission_type: int) -> bool:
        """Write the mission over MAVLink FTP: an ArduPilot Rover or Copter that says it speaks
        FTP (in AUTO, every item the mission protocol writes restarts its current command),
        with its item count known (to pad a shorter list). Not only while its heartbeat says
        AUTO: the first update after a start can go out before that heartbeat arrives."""
        caps = self._t.capabilities
        return bool(
            mission_type == MISSION
            and self.autopilot is Autopilot.ARDUPILOT
            and not self._ftp_refused
            and caps is not None
            and caps.has(mavlink.MAV_PROTOCOL_CAPABILITY_FTP)
            and self.kind in (VehicleKind.ROVER, VehicleKind.COPTER)  # Plane: no such restarts
            and self._vehicle_count is not None
        )

    def upload_mission(
        self,
        items: Sequence[MissionItem],
        *,
        verify: bool = True,
        mission_type: int = MISSION,
        current_index: int | None = None,
        method: str = "auto",
    ) -> UploadReport:
        """Upload ``items`` and (by default) read them back; raise
        :class:`MissionTransferFailed` with the vehicle's reason when it fails. ``method``:
        see :meth:`upload_mission_async`."""
        if method not in ("auto", "mission", "ftp"):
            raise ValueError(f"upload method must be auto, mission or ftp, got {method!r}")
        fut = self.upload_mission_async(
            items,
            verify=verify,
            mission_type=mission_type,
            current_index=current_index,
            method=method,
        )
        return _wait_future(
            fut,
            self._transfer_budget_s(len(items))
            * (2 if verify else 1)
            * self._fleet.timing.mission_attempts,
            f"{self.name}: mission upload",
        )

    def download_mission(self, *, mission_type: int = MISSION) -> list[MissionItem]:
        """The vehicle's mission (the caller's items: ArduPilot's home item dropped)."""
        result: Future[list[MissionItem]] = Future()
        shim = self.home_shim if mission_type == MISSION else 0

        def done(outcome: Outcome) -> None:
            if outcome.state is not TransferState.DONE:
                result.set_exception(MissionTransferFailed(self.name, "download", outcome.result))
            else:
                items = list(outcome.items[shim:])
                if mission_type == MISSION:
                    self._mission_items = tuple(items)
                    self._vehicle_count = len(outcome.items)
                result.set_result(items)

        def start(now_p: float) -> list[Message]:
            dl = Download(
                self.target,
                mission_type,
                self._fleet.timing,
                self.rtt,
                window=self.download_window,
            )
            return self._enqueue(_Op(dl, done), now_p)

        self._check_link()
        self._fleet.submit_io(self, start)
        return _wait_future(result, self._transfer_budget_s(1000), f"{self.name}: mission download")

    def clear_mission(self, *, mission_type: int = MISSION) -> None:
        result: Future[None] = Future()

        def done(outcome: Outcome) -> None:
            if outcome.state is not TransferState.DONE:
                result.set_exception(MissionTransferFailed(self.name, "clear", outcome.result))
            else:
                if mission_type == MISSION:
                    self._mission_items = ()
                result.set_result(None)

        def start(now_p: float) -> list[Message]:
            cl = Clear(self.target, mission_type, self._fleet.timing, self.rtt)
            return self._enqueue(_Op(cl, done), now_p)

        self._check_link()
        self._fleet.submit_io(self, start)
        _wait_future(result, self._transfer_budget_s(0), f"{self.name}: mission clear")

    @property
    def reached_count(self) -> int:
        """How many MISSION_ITEM_REACHED reports have arrived (see :meth:`reached_since`)."""
        with self._fleet.lock:
            return self._reached_count

    def reached_since(self, count: int) -> list[int]:
        """The items (caller's indices) reported reached since :attr:`reached_count` was
        ``count`` (the last 256 at most), oldest first."""
        with self._fleet.lock:
            grown = min(max(self._reached_count - count, 0), len(self._reached))
            return list(self._reached)[len(self._reached) - grown :]

    @property
    def mission_items(self) -> tuple[MissionItem, ...] | None:
        """The mission last uploaded to (or downloaded from) the vehicle, as the caller sees it."""
        return self._mission_items

    # ------------------------------------------------------------------------------------
    # any thread: commands

    def command_async(
        self,
        command: int,
        params: Sequence[float] = (),
        *,
        frame: int | None = None,
        position: tuple[float, float, float] | None = None,
    ) -> Future[CommandResult]:
        """Send a command (COMMAND_LONG, or COMMAND_INT when ``frame`` is given) and track
        its ACK. ``position`` (lat_deg, lon_deg, alt_m) fills COMMAND_INT's x/y/z."""
        result: Future[CommandResult] = Future()
        sysid, compid = self.target
        p = tuple(float(v) for v in params)
        if frame is None:

            def build(confirmation: int) -> Message:
                return command_long(sysid, compid, command, p, confirmation=confirmation)
        else:
            lat, lon, alt = position or (0.0, 0.0, 0.0)
            p4 = (*p, 0.0, 0.0, 0.0, 0.0)[:4]
            msg = command_int(
                sysid,
                compid,
                command,
                frame=frame,
                params=p4,  # type: ignore[arg-type]
                latitude_deg=lat,
                longitude_deg=lon,
                altitude_m=alt,
            )

            def build(confirmation: int) -> Message:
                return msg

        def start(now_p: float) -> list[Message]:
            return self._commands.submit(PendingCommand(command, build, result.set_result), now_p)

        self._fleet.submit_io(self, start)
        return result

    def command(
        self,
        command: int,
        params: Sequence[float] = (),
        *,
        frame: int | None = None,
        position: tuple[float, float, float] | None = None,
        check: bool = True,
    ) -> CommandResult:
        """Send a command and wait for its ACK; raise :class:`CommandFailed` unless accepted
        (``check=False`` returns the result instead)."""
        self._check_link()
        fut = self.command_async(command, params, frame=frame, position=position)
        t = self._fleet.timing
        budget = t.command_timeout_s * (t.command_retries + 2) + t.command_progress_timeout_s
        res = _wait_future(fut, budget * 4, f"{self.name}: {command}")
        if check and not res.accepted:
            raise CommandFailed(
                self.name, res.command_name, res.result_name, f"after {res.attempts} attempt(s)"
            )
        return res

    def _param(self, name: str, msg: Message) -> float:
        if not 1 <= len(name) <= 16 or not name.isascii():
            raise LinkError(f"{self.name}: {name!r} is not a MAVLink parameter name")
        fut: Future[float] = Future()

        def start(now_p: float) -> list[Message]:
            old = self._param_ops.pop(name, None)
            if old is not None:  # the newer request supersedes it
                old.future.set_exception(LinkError(f"{self.name}: {name} asked again"))
            self._param_ops[name] = _ParamOp(msg, fut)
            return self._tick_params(now_p)

        self._check_link()
        self._fleet.submit_io(self, start, fut)
        t = self._fleet.timing
        return _wait_future(fut, t.command_timeout_s * (t.command_retries + 2) * 4,
                            f"{self.name}: parameter {name}")  # fmt: skip

    def get_parameter(self, name: str) -> float:
        """A parameter's value (PARAM_REQUEST_READ until its PARAM_VALUE arrives)."""
        msg = mavlink.MAVLink_param_request_read_message(
            self.sysid, self.compid, name.encode("ascii"), -1
        )
        return self._param(name, msg)

    def set_parameter(
        self, name: str, value: float, *, param_type: int = mavlink.MAV_PARAM_TYPE_REAL32
    ) -> float:
        """PARAM_SET, re-sent until the vehicle's PARAM_VALUE echoes it; returns the value the
        vehicle now holds (it may clamp). ``param_type`` matters on PX4, whose integer
        parameters travel bytewise."""
        if not math.isfinite(value):
            raise LinkError(f"{self.name}: parameter {name} = {value} is not finite")
        wire = param_wire_value(value, param_type, bytewise=self._bytewise_params)
        msg = mavlink.MAVLink_param_set_message(
            self.sysid, self.compid, name.encode("ascii"), wire, param_type
        )
        return self._param(name, msg)

    def _table(self) -> ModeTable:
        if self.modes is None:
            raise LinkError(
                f"{self.name}: no mode table for a {self.kind} running {self.autopilot}"
            )
        return self.modes

    def set_mode(self, mode: str | Role) -> CommandResult:
        """MAV_CMD_DO_SET_MODE with this autopilot's encoding of ``mode`` (a name such as
        ``"GUIDED"`` / ``"AUTO.MISSION"``, or a :class:`Role`); falls back to the SET_MODE
        message when the command is unsupported."""
        table = self._table()
        params = table.set_mode_params(mode)
        res = self.command(mavlink.MAV_CMD_DO_SET_MODE, params, check=False)
        if res.result == mavlink.MAV_RESULT_UNSUPPORTED:
            custom = table.custom_mode(mode)
            self._fleet.send_message(
                self,
                mavlink.MAVLink_set_mode_message(
                    self.sysid, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom
                ),
            )
            self.wait_until(
                lambda s: s.mode == table.name(custom), timeout_s=5.0, what=f"mode {mode}"
            )
            return res
        if not res.accepted:
            raise CommandFailed(self.name, f"DO_SET_MODE {mode}", res.result_name)
        return res

    def arm(self, *, force: bool = False) -> CommandResult:
        return self.command(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, FORCE_ARM_MAGIC if force else 0.0)
        )

    def disarm(self, *, force: bool = False) -> CommandResult:
        return self.command(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_ARM_MAGIC if force else 0.0)
        )

    def takeoff(self, altitude_m: float, *, amsl: bool | None = None) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` above home (sent as AMSL on PX4)."""
        if amsl is None:
            amsl = self.autopilot is Autopilot.PX4
        alt = altitude_m
        if amsl:
            home = self.state().home_altitude_amsl_m
            if home is None:
                raise LinkError(f"{self.name}: takeoff needs the home position (not heard yet)")
            alt = home + altitude_m
        nan = math.nan if self.autopilot is Autopilot.PX4 else 0.0
        return self.command(
            mavlink.MAV_CMD_NAV_TAKEOFF, (-1.0 if amsl else 0.0, 0.0, 0.0, nan, nan, nan, alt)
        )

    def start_mission(self) -> CommandResult:
        return self.command(mavlink.MAV_CMD_MISSION_START, (0.0, 0.0))

    def return_to_launch(self) -> CommandResult:
        return self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def hold(self) -> CommandResult:
        return self.set_mode(Role.HOLD)

    def set_mission_current(self, index: int) -> CommandResult:
        """Fly to the caller's mission item ``index`` next (MAV_CMD_DO_SET_MISSION_CURRENT,
        falling back to MISSION_SET_CURRENT)."""
        seq = index + self.home_shim
        res = self.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, (float(seq), 0.0), check=False)
        if res.result == mavlink.MAV_RESULT_UNSUPPORTED:
            self._fleet.send_message(
                self, mavlink.MAVLink_mission_set_current_message(self.sysid, self.compid, seq)
            )
            return res
        if not res.accepted:
            raise CommandFailed(self.name, f"DO_SET_MISSION_CURRENT {index}", res.result_name)
        return res

    def reposition(
        self,
        latitude_deg: float,
        longitude_deg: float,
        relative_altitude_m: float,
        *,
        ground_speed_m_s: float = -1.0,
        change_mode: bool = True,
    ) -> CommandResult:
        """MAV_CMD_DO_REPOSITION as COMMAND_INT (the vehicle goes there, in GUIDED on ArduPilot,
        in Hold on PX4)."""
        flags = float(mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE) if change_mode else 0.0
        return self.command(
            mavlink.MAV_CMD_DO_REPOSITION,
            (ground_speed_m_s, flags, 0.0, math.nan),
            frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            position=(latitude_deg, longitude_deg, relative_altitude_m),
        )

    def set_position_target(
        self, latitude_deg: float, longitude_deg: float, relative_altitude_m: float
    ) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT (position only; GUIDED on ArduPilot, OFFBOARD on
        PX4). No acknowledgment exists for it: the vehicle's telemetry shows the effect."""
        x, y = deg_e7(latitude_deg, longitude_deg)
        if not math.isfinite(relative_altitude_m):
            raise LinkError(f"{self.name}: altitude {relative_altitude_m} is not finite")
        boot_ms = int(self._fleet.clock.now() * 1000) & 0xFFFFFFFF
        msg = mavlink.MAVLink_set_position_target_global_int_message(
            boot_ms,
            self.sysid,
            self.compid,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            POSITION_ONLY_MASK,
            x,
            y,
            relative_altitude_m,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
        self._check_link()
        self._fleet.send_message(self, msg)

    # ------------------------------------------------------------------------------------
    # any thread: sequences

    def fly_mission(
        self,
        items: Sequence[MissionItem],
        *,
        takeoff_altitude_m: float | None = None,
        timeout_s: float = 60.0,
    ) -> UploadReport:
        """Upload ``items`` (verified), then arm / take off / start as this autopilot and
        vehicle type need (:func:`gcs.link.sequences.start_sequence`)."""
        items = list(items)
        if not items:
            raise LinkError(f"{self.name}: an empty mission cannot be flown")
        alt = takeoff_altitude_m
        if alt is None:
            alt = next((it.z for it in items if it.is_navigation and it.z > 0), 20.0)
        if self.kind is VehicleKind.ROVER:
            alt = 0.0
        if sequences.needs_takeoff_item(self.autopilot, self.kind) and (
            items[0].command != mavlink.MAV_CMD_NAV_TAKEOFF
        ):
            items.insert(0, MissionItem.takeoff(alt))
        self.wait_ready(timeout_s=timeout_s)
        report = self.upload_mission(items)
        for step in sequences.start_sequence(self.autopilot, self.kind, takeoff_altitude_m=alt):
            self._run_step_retrying(step, timeout_s)
        return report

    def _run_step_retrying(self, step: sequences.Step, timeout_s: float) -> None:
        """One start step; a refused command (MAV_RESULT_FAILED / TEMPORARILY_REJECTED /
        DENIED: the autopilot not ready yet, "Gyros inconsistent", ...) is tried again after
        1, 2, 4, ... s (mission time, at most 8 s apart) for ``timeout_s`` in all. The error
        names the tries and what the vehicle said meanwhile (its STATUSTEXTs)."""
        clock = self._fleet.clock
        deadline = clock.now() + timeout_s
        mark = self.statustext_count
        backoff, tries = 1.0, 0
        while True:
            tries += 1
            try:
                self._run_step(step, timeout_s)
                if tries > 1:
                    log.info("%s: %s done at try %d", self.name, _step_name(step), tries)
                return
            except CommandFailed as exc:
                if exc.result not in _REFUSED or clock.now() + backoff > deadline:
                    said = _said(self.status_texts(mark))
                    raise CommandFailed(
                        self.name,
                        exc.command,
                        exc.result,
                        f"{tries} tr{'y' if tries == 1 else 'ies'} over "
                        f"{timeout_s - max(deadline - clock.now(), 0.0):.0f} s{said}",
                    ) from None
                log.info(
                    "%s: %s refused (%s); trying again in %g s",
                    self.name, _step_name(step), exc.result, backoff,
                )  # fmt: skip
            self._fleet.sleep(backoff)
            backoff = min(2 * backoff, 8.0)

    def _run_step(self, step: sequences.Step, timeout_s: float) -> None:
        if isinstance(step, sequences.SetMode):
            self.set_mode(step.role)
        elif isinstance(step, sequences.Arm):
            self.arm()
        elif isinstance(step, sequences.Takeoff):
            self.takeoff(step.altitude_m, amsl=step.amsl)
        elif isinstance(step, sequences.WaitAltitude):
            target = step.altitude_m
            self.wait_until(
                lambda s: (s.relative_altitude_m or 0.0) >= target,
                timeout_s=timeout_s,
                what=f"climb to {target:.0f} m",
            )
        elif isinstance(step, sequences.MissionStart):
            self.start_mission()

    def retarget(
        self,
        waypoints: Sequence[MissionItem],
        *,
        verify: bool = True,
    ) -> UploadReport:
        """Hand a replanned route to a vehicle flying its mission, without a jolt.

        The new mission keeps the items up to and including the one being flown to (so that
        item keeps its index: ArduPilot keeps the current index across an upload), flags that
        item ``current`` (PX4 starts an uploaded mission at the flagged item), continues with
        ``waypoints``, and then DO_SET_MISSION_CURRENT names the same item -- or the next one if
        MISSION_ITEM_REACHED said the vehicle got there while the upload ran. The vehicle keeps
        flying toward its current target throughout and takes the new route from there.
        When the vehicle is not flying a mission this is a plain upload.
        """
        waypoints = list(waypoints)
        st = self.state()
        current = st.mission_index
        flying = (
            self.modes is not None
            and self._t.heartbeat is not None
            and self.modes.is_role(self._t.heartbeat.custom_mode, Role.MISSION)
        )
        old = self._mission_items
        if not flying or current is None or old is None or not 0 <= current < len(old):
            return self.upload_mission(waypoints, verify=verify)
        new = list(old[: current + 1]) + waypoints
        seen = self._reached_count
        report = self.upload_mission(new, verify=verify, current_index=current)
        with self._fleet.lock:
            grown = min(self._reached_count - seen, len(self._reached))
            passed = current in list(self._reached)[len(self._reached) - grown :]
        # the vehicle may have reached its target while the upload ran: then the next item
        # (the new route's first waypoint) is the one to fly to, not the one behind it
        target = current + 1 if passed and current + 1 < len(new) else current
        self.set_mission_current(target)
        return report


# MAVLink FTP answers that mean the vehicle will not take a mission file at all
_FTP_UNSUPPORTED = frozenset(
    {"FTP_NAK_FILE_NOT_FOUND", "FTP_NAK_UNKNOWN_COMMAND", "FTP_NAK_FILE_PROTECTED", "TIMEOUT"}
)

# command results that mean "not now": a start step is tried again
_REFUSED = frozenset(
    {"MAV_RESULT_FAILED", "MAV_RESULT_TEMPORARILY_REJECTED", "MAV_RESULT_DENIED", "TIMEOUT"}
)


def _step_name(step: sequences.Step) -> str:
    return type(step).__name__


def _said(texts: Sequence[StatusText]) -> str:
    """'; vehicle said: "..."' with its warnings and errors, newest last (at most 3)."""
    worth = [t.text for t in texts if t.severity <= mavlink.MAV_SEVERITY_WARNING]
    if not worth:
        return ""
    return "; vehicle said: " + ", ".join(f'"{t}"' for t in worth[-3:])


# transfer results worth a second try: the link or the vehicle's timing, not the items
_RETRYABLE = frozenset(
    {
        "MAV_MISSION_NO_SPACE",  # ArduPilot right after boot ("Only 0 items are supported")
        "TIMEOUT",
        "ACK_LOST",
        "MAV_MISSION_ERROR",
        "MAV_MISSION_OPERATION_CANCELLED",
        "MAV_MISSION_DENIED",
        "MAV_MISSION_INVALID_SEQUENCE",
    }
)


def _wait_future(fut: Future[T], timeout_s: float, what: str) -> T:
    try:
        return fut.result(timeout=timeout_s)
    except TimeoutError:
        raise LinkLost(f"{what}: no result after {timeout_s:.0f} s") from None
