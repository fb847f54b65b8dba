"""A second backend on the ``mavsdk`` package (v4: the native MAVSDK C library, no server).

:class:`MavsdkVehicle` drives one vehicle through its own ``Mavsdk`` instance and connection
(``Mavsdk(Configuration.create_with_component_type(GROUND_STATION))``,
``add_any_connection(url)``, ``first_autopilot()``), behind the same small interface as
:class:`gcs.link.vehicle.Vehicle`: ``state()``, ``upload_mission`` / ``download_mission`` /
``clear_mission`` (MissionRaw: the items travel exactly as MISSION_ITEM_INT, so a read-back
compares equal; ArduPilot's home item at seq 0 is added and hidden as in the pymavlink backend),
``arm``, ``takeoff``, ``start_mission``, ``return_to_launch``, ``hold``, ``fly_mission``.
Telemetry is read from MAVSDK's cached values (Telemetry plugin), mission progress from
MissionRaw. Select it per vehicle with ``VehicleSpec(backend="mavsdk")``; it needs an endpoint of
its own. MAVSDK's Python binding exposes no MAVLink signing, so a signed fleet refuses it.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import Clock, WallClock
from gcs.link.config import VehicleSpec
from gcs.link.errors import (
    CommandFailed,
    ConditionTimeout,
    EndpointError,
    LinkError,
    MissionTransferFailed,
    VehicleNotFound,
)
from gcs.link.events import UploadReport, VehicleState
from gcs.link.messages import MissionItem
from gcs.link.modes import Autopilot, VehicleKind
from gcs.link.stored import first_mismatch
from gcs.link.timing import LinkTiming
from gcs.wire.endpoint import parse_endpoint

__all__ = ["MavsdkVehicle"]

log = logging.getLogger(__name__)

MISSION = mavlink.MAV_MISSION_TYPE_MISSION


def _autopilot(value: Any) -> Autopilot:
    name = getattr(value, "name", "")
    return {"PX4": Autopilot.PX4, "ARDUPILOT": Autopilot.ARDUPILOT}.get(name, Autopilot.GENERIC)


def _kind(value: Any) -> VehicleKind:
    name = getattr(value, "name", "")
    return {
        "MULTICOPTER": VehicleKind.COPTER,
        "FIXED_WING": VehicleKind.PLANE,
        "ROVER": VehicleKind.ROVER,
    }.get(name, VehicleKind.OTHER)


def _finite(x: float) -> float | None:
    return x if isinstance(x, float) and math.isfinite(x) else None


class MavsdkVehicle:
    """One vehicle driven through MAVSDK."""

    backend = "mavsdk"

    def __init__(
        self,
        spec: VehicleSpec,
        *,
        timing: LinkTiming | None = None,
        clock: Clock | None = None,
        connect_timeout_s: float = 3.0,
    ) -> None:
        from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk

        self.name = spec.name
        self.spec = spec
        self.timing = timing or LinkTiming()
        self.clock: Clock = clock or WallClock()
        self._connect_timeout_s = connect_timeout_s
        self._lock = threading.Lock()
        self._mission_items: tuple[MissionItem, ...] | None = None
        endpoint = parse_endpoint(spec.endpoint)
        self.url = endpoint.mavsdk_url()
        self._config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(self._config)
        result = self._mavsdk.add_any_connection(self.url)
        if result != ConnectionResult.SUCCESS:
            self.close()
            raise EndpointError(spec.endpoint, f"MAVSDK cannot open {self.url}: {result.name}")
        self._system: Any = None
        self.sysid: int | None = None
        self.autopilot = Autopilot.GENERIC
        self.kind = VehicleKind.OTHER

    # ------------------------------------------------------------------------------------
    # connection

    def wait_connected(self, *, timeout_s: float = 10.0) -> MavsdkVehicle:
        """Wait for the autopilot (``first_autopilot``) and set up the plugins."""
        if self._system is not None:
            return self
        system = self._mavsdk.first_autopilot(timeout_s)
        if system is None:
            raise VehicleNotFound(
                f"{self.name}: MAVSDK heard no autopilot on {self.url} within {timeout_s:g} s"
            )
        if self.spec.sysid is not None and system.get_system_id() != self.spec.sysid:
            raise VehicleNotFound(
                f"{self.name}: expected sysid {self.spec.sysid} on {self.url}, "
                f"MAVSDK found {system.get_system_id()}"
            )
        from mavsdk.plugins.action.action import Action
        from mavsdk.plugins.mission_raw.mission_raw import MissionRaw
        from mavsdk.plugins.telemetry.telemetry import Telemetry

        self._system = system
        self.sysid = system.get_system_id()
        self.compid = mavlink.MAV_COMP_ID_AUTOPILOT1
        self._telemetry = Telemetry(system)
        self._action = Action(system)
        self._mission = MissionRaw(system)
        # MAVSDK learns the autopilot and type from the heartbeat shortly after connecting
        deadline = self.clock.now() + timeout_s
        while self.clock.now() < deadline:
            self.autopilot = _autopilot(system.autopilot_type())
            self.kind = _kind(system.vehicle_type())
            if self.kind is not VehicleKind.OTHER and self.autopilot is not Autopilot.GENERIC:
                break
            threading.Event().wait(0.02)
        return self

    def _require(self) -> Any:
        if self._system is None:
            self.wait_connected(timeout_s=self._connect_timeout_s)
        return self._system

    @property
    def link_up(self) -> bool:
        return self._system is not None and bool(self._system.is_connected())

    @property
    def home_shim(self) -> int:
        return 1 if self.autopilot is Autopilot.ARDUPILOT else 0

    def close(self) -> None:
        mav, self._mavsdk = getattr(self, "_mavsdk", None), None
        if mav is not None:
            mav.destroy()
        config = getattr(self, "_config", None)
        if config is not None:
            config.destroy()

    def __repr__(self) -> str:
        return f"MavsdkVehicle({self.name!r}, {self.url}, sysid={self.sysid})"

    # ------------------------------------------------------------------------------------
    # state

    def state(self) -> VehicleState:
        self._require()
        tel = self._telemetry
        pos = tel.position()
        home = tel.home()
        vel = tel.velocity_ned()
        battery = tel.battery()
        progress = self._mission.mission_progress()
        shim = self.home_shim
        heading = _finite(tel.heading().heading_deg)
        vn, ve = _finite(vel.north_m_s), _finite(vel.east_m_s)
        pct = _finite(battery.remaining_percent)
        index = progress.current - shim if progress.total > 0 else None
        return VehicleState(
            name=self.name,
            sysid=self.sysid or 0,
            compid=self.compid,
            autopilot=self.autopilot,
            kind=self.kind,
            link_up=self.link_up,
            last_heard_s=self.clock.now(),
            mode=tel.flight_mode().name,
            armed=bool(tel.armed()),
            time_boot_s=None,
            latitude_deg=_finite(pos.latitude_deg),
            longitude_deg=_finite(pos.longitude_deg),
            altitude_amsl_m=_finite(pos.absolute_altitude_m),
            relative_altitude_m=_finite(pos.relative_altitude_m),
            velocity_north_m_s=vn,
            velocity_east_m_s=ve,
            velocity_down_m_s=_finite(vel.down_m_s),
            heading_deg=heading,
            ground_speed_m_s=None if vn is None or ve is None else math.hypot(vn, ve),
            airspeed_m_s=None,
            battery_remaining_pct=None if pct is None else round(pct),
            home_latitude_deg=_finite(home.latitude_deg),
            home_longitude_deg=_finite(home.longitude_deg),
            home_altitude_amsl_m=_finite(home.absolute_altitude_m),
            landed_state=int(tel.landed_state()),
            mission_index=index if index is None or index >= 0 else None,
            mission_count=progress.total - shim if progress.total > 0 else None,
            # MissionRaw reports the current item (the count once finished): the ones
            # before it are done
            last_reached_index=index - 1 if index is not None and index >= 1 else None,
            capabilities=None,
        )

    def wait_until(
        self, predicate: Callable[[VehicleState], bool], *, timeout_s: float, what: str = ""
    ) -> VehicleState:
        deadline = self.clock.now() + timeout_s
        wake = threading.Event()
        while True:
            st = self.state()
            if predicate(st):
                return st
            if self.clock.now() >= deadline:
                raise ConditionTimeout(
                    f"{self.name}: {what or 'condition'}: not within {timeout_s:g} s"
                )
            wake.wait(0.05)

    # ------------------------------------------------------------------------------------
    # missions (MissionRaw: MISSION_ITEM_INT as is)

    def _wire(self, items: Sequence[MissionItem]) -> list[MissionItem]:
        if not self.home_shim:
            return list(items)
        home = self._telemetry.home()
        lat, lon, alt = home.latitude_deg, home.longitude_deg, home.absolute_altitude_m
        if all(math.isfinite(v) for v in (lat, lon, alt)):
            shim = MissionItem.waypoint(lat, lon, alt, frame=mavlink.MAV_FRAME_GLOBAL_INT)
        else:
            shim = MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_INT)
        return [shim, *items]

    @staticmethod
    def _to_raw(seq: int, item: MissionItem) -> Any:
        from mavsdk.plugins.mission_raw.mission_raw import MissionItem as RawItem

        return RawItem(
            seq, item.frame, item.command, 1 if seq == 0 else 0, int(item.autocontinue),
            item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z,
            item.mission_type,
        )  # fmt: skip

    @staticmethod
    def _from_raw(raw: Any) -> MissionItem:
        return MissionItem(
            raw.command, raw.frame, raw.param1, raw.param2, raw.param3, raw.param4, raw.x,
            raw.y, raw.z, bool(raw.autocontinue), raw.mission_type,
        )  # fmt: skip

    def upload_mission(self, items: Sequence[MissionItem], *, verify: bool = True) -> UploadReport:
        from mavsdk.plugins.mission_raw.mission_raw import MissionRawError

        self._require()
        items = tuple(items)
        wire = self._wire(items)
        wall = WallClock()
        try:
            self._mission.upload_mission([self._to_raw(i, it) for i, it in enumerate(wire)])
        except MissionRawError as exc:
            raise MissionTransferFailed(self.name, "upload", exc.result.name) from None
        t_up = wall.now()
        if verify:
            back = self.download_mission()
            mismatch = first_mismatch(items, back, self.autopilot, self.kind)
            if mismatch is not None:
                raise MissionTransferFailed(self.name, "upload", "VERIFY_MISMATCH", mismatch)
        self._mission_items = items
        return UploadReport(self.name, items, wall.now(), t_up, 0, verify, "SUCCESS")

    def download_mission(self) -> list[MissionItem]:
        from mavsdk.plugins.mission_raw.mission_raw import MissionRawError

        self._require()
        try:
            raw = self._mission.download_mission()
        except MissionRawError as exc:
            if exc.result.name == "NO_MISSION_AVAILABLE":
                return []
            raise MissionTransferFailed(self.name, "download", exc.result.name) from None
        items = [self._from_raw(r) for r in sorted(raw, key=lambda r: r.seq)]
        return items[self.home_shim :]

    def clear_mission(self) -> None:
        from mavsdk.plugins.mission_raw.mission_raw import MissionRawError

        self._require()
        try:
            self._mission.clear_mission()
        except MissionRawError as exc:
            raise MissionTransferFailed(self.name, "clear", exc.result.name) from None
        self._mission_items = ()

    @property
    def mission_items(self) -> tuple[MissionItem, ...] | None:
        return self._mission_items

    # ------------------------------------------------------------------------------------
    # actions

    def _act(self, what: str, fn: Callable[[], Any]) -> None:
        from mavsdk import MavsdkError

        self._require()
        try:
            fn()
        except MavsdkError as exc:
            result = getattr(exc, "result", None)
            raise CommandFailed(self.name, what, getattr(result, "name", str(exc))) from None

    def arm(self) -> None:
        self._act("arm", self._action.arm)

    def disarm(self) -> None:
        self._act("disarm", self._action.disarm)

    def takeoff(self, altitude_m: float) -> None:
        self._act("set_takeoff_altitude", lambda: self._action.set_takeoff_altitude(altitude_m))
        self._act("takeoff", self._action.takeoff)

    def start_mission(self) -> None:
        self._act("start_mission", self._mission.start_mission)

    def return_to_launch(self) -> None:
        self._act("return_to_launch", self._action.return_to_launch)

    def hold(self) -> None:
        self._act("hold", self._action.hold)

    def set_mission_current(self, index: int) -> None:
        self._act(
            "set_current_mission_item",
            lambda: self._mission.set_current_mission_item(index + self.home_shim),
        )

    def fly_mission(
        self,
        items: Sequence[MissionItem],
        *,
        takeoff_altitude_m: float | None = None,
        timeout_s: float = 60.0,
    ) -> UploadReport:
        """Upload (verified), then arm, take off (multicopters) and start the mission."""
        items = list(items)
        if not items:
            raise LinkError(f"{self.name}: an empty mission cannot be flown")
        self._require()
        alt = takeoff_altitude_m
        if alt is None:
            alt = next((it.z for it in items if it.is_navigation and it.z > 0), 20.0)
        if self.kind is VehicleKind.PLANE and items[0].command != mavlink.MAV_CMD_NAV_TAKEOFF:
            items.insert(0, MissionItem.takeoff(alt))
        report = self.upload_mission(items)
        self.arm()
        if self.kind is VehicleKind.COPTER:
            self.takeoff(alt)
            target = 0.9 * alt
            self.wait_until(
                lambda s: (s.relative_altitude_m or 0.0) >= target,
                timeout_s=timeout_s,
                what=f"climb to {target:.0f} m",
            )
        self.start_mission()
        return report
