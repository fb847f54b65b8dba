"""A plain pymavlink ground station for the tests that talk to an autopilot directly: ArduPilot
SITL (tests/sim/test_sitl.py) and the bundled simulator beside it
(tests/sim/test_sim_matches_sitl.py). It answers the mission protocol item by item and
records every message with the autopilot's time_boot_ms."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm

from gcs.clock import WallClock

HOME = (49.5034259, 11.2512573, 300.0, 0.0)  # where the SITL instances of these tests boot
LAT7, LON7 = round(HOME[0] * 1e7), round(HOME[1] * 1e7)
CONNECT_TIMEOUT_S = 60.0  # first HEARTBEAT: < 1 s measured
BOOT_TIMEOUT_S = 60.0  # uploads refused (MISSION_ACK NO_SPACE) until init: < 1 s measured
READY_TIMEOUT_S = 300.0  # GPS + EKF + prearm at --speedup 5: about 10 s wall measured
REPLY_TIMEOUT_S = 10.0  # one protocol answer: milliseconds measured
SETTLE_S = 2.0  # wall time to collect the STATUSTEXTs an upload causes (10 s simulated at 5x)

GLOBAL_INT = apm.MAV_FRAME_GLOBAL_INT
REL_INT = apm.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
TERRAIN_INT = apm.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
MISSION = apm.MAV_FRAME_MISSION
WAYPOINT = apm.MAV_CMD_NAV_WAYPOINT
TAKEOFF = apm.MAV_CMD_NAV_TAKEOFF
CHANGE_SPEED = apm.MAV_CMD_DO_CHANGE_SPEED
RTL = apm.MAV_CMD_NAV_RETURN_TO_LAUNCH
MODES = {  # HEARTBEAT custom_mode numbers
    "ugv": {"auto": 10, "hold": 4},
    "fixed_wing": {"auto": 10, "manual": 0},
    "multicopter": {"auto": 3, "stabilize": 0},
}


# ---- a plain pymavlink GCS ------------------------------------------------------------------


@dataclass(frozen=True)
class Item:
    """The fields of a MISSION_ITEM_INT that a mission round trip can change."""

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1
    mission_type: int = 0

    @classmethod
    def of(cls, msg: Any) -> Item:
        return cls(**{f.name: getattr(msg, f.name) for f in fields(cls)})

    def diff(self, other: Item) -> dict[str, tuple[Any, Any]]:
        """Fields that differ (NaN equals NaN)."""
        out = {}
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if not (a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))):
                out[f.name] = (a, b)
        return out


def home_item(**kw: Any) -> Item:
    """Item 0 as the GCS sends it: home (a placeholder) in GLOBAL_INT, altitude MSL."""
    return Item(WAYPOINT, GLOBAL_INT, **{"x": LAT7, "y": LON7, "z": HOME[2], **kw})


@dataclass
class Upload:
    ack: int | None  # MISSION_ACK.type (None: no answer)
    ack_mission_type: int | None
    requests: list[tuple[str, int]]  # (MISSION_REQUEST or MISSION_REQUEST_INT, seq)


class Gcs:
    """A ground station on one SITL serial port (sysid 255, compid 190), recording every
    message it receives in :attr:`log` (with the autopilot's time_boot_ms when known)."""

    def __init__(
        self,
        endpoint: str,
        target: int,
        timeout: float = CONNECT_TIMEOUT_S,
        *,
        on_connected: Callable[[Gcs], None] | None = None,
    ) -> None:
        """Connect, call ``on_connected`` (e.g. start a simulator that is to boot now, as SITL
        boots when its SERIAL0 is connected), wait for the first HEARTBEAT of ``target``."""
        self.target = target
        self.clock = WallClock()
        self.conn = mavutil.mavlink_connection(
            endpoint,
            source_system=255,
            source_component=190,
            dialect="ardupilotmega",
            autoreconnect=False,
        )
        self.log: list[tuple[float, int | None, Any]] = []  # (wall s, boot ms, message)
        self.boot_ms: int | None = None
        try:
            if on_connected is not None:
                on_connected(self)
            if self.wait("HEARTBEAT", timeout, lambda m: m.get_srcSystem() == target) is None:
                raise AssertionError(f"no HEARTBEAT from sysid {target} on {endpoint}")
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        self.conn.close()

    def _recv(self, timeout: float) -> bool:
        msg = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.05, timeout)))
        if msg is None:
            return False
        boot = getattr(msg, "time_boot_ms", None)
        if isinstance(boot, int) and msg.get_srcSystem() == self.target:
            self.boot_ms = max(boot, self.boot_ms or 0)
        self.log.append((self.clock.now(), self.boot_ms, msg))
        return True

    def pump(self, seconds: float) -> None:
        end = self.clock.now() + seconds
        while (left := end - self.clock.now()) > 0:
            self._recv(left)

    def wait(
        self,
        types: str | Sequence[str],
        timeout: float,
        cond: Callable[[Any], bool] | None = None,
        since: int | None = None,
    ) -> Any:
        """The first message of ``types`` after log index ``since`` (default: from now)."""
        types = (types,) if isinstance(types, str) else tuple(types)
        i = len(self.log) if since is None else since
        end = self.clock.now() + timeout
        while True:
            while i < len(self.log):
                msg = self.log[i][2]
                i += 1
                if msg.get_type() in types and (cond is None or cond(msg)):
                    return msg
            if (left := end - self.clock.now()) <= 0:
                return None
            self._recv(left)

    def texts(self, since: int = 0) -> list[str]:
        return [m.text for _t, _b, m in self.log[since:] if m.get_type() == "STATUSTEXT"]

    # -- commands
    def command(self, cmd: int, *params: float) -> Any:
        p = [*params, *[0.0] * (7 - len(params))]
        mark = len(self.log)
        self.conn.mav.command_long_send(self.target, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", REPLY_TIMEOUT_S, lambda m: m.command == cmd, since=mark)

    def arm(self, arm: bool = True) -> Any:
        return self.command(apm.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def set_mode(self, custom_mode: int) -> Any:
        return self.command(
            apm.MAV_CMD_DO_SET_MODE, apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode
        )

    def set_interval(self, msgid: int, hz: float) -> Any:
        return self.command(apm.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 1e6 / hz)

    # -- the mission protocol (MISSION_ITEM_INT both ways)
    def send_item(self, seq: int, it: Item) -> None:
        self.conn.mav.mission_item_int_send(
            self.target, 1, seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, it.mission_type,
        )  # fmt: skip

    def upload(
        self,
        items: Sequence[Item],
        *,
        partial: tuple[int, int] | None = None,
        mission_type: int = 0,
        timeout: float = REPLY_TIMEOUT_S,
    ) -> Upload:
        """MISSION_COUNT (or MISSION_WRITE_PARTIAL_LIST start..end with ``items`` the
        items start..end), answer each request, return the MISSION_ACK."""
        mark = len(self.log)
        if partial is None:
            self.conn.mav.mission_count_send(self.target, 1, len(items), mission_type)
        else:
            self.conn.mav.mission_write_partial_list_send(self.target, 1, *partial, mission_type)
        return self.answer_requests(items, mark, first=0 if partial is None else partial[0])

    def answer_requests(
        self, items: Sequence[Item], since: int, first: int = 0, timeout: float = REPLY_TIMEOUT_S
    ) -> Upload:
        """Send ``items[seq - first]`` for each MISSION_REQUEST(_INT) after log index
        ``since`` until the MISSION_ACK."""
        mark = since
        requests: list[tuple[str, int]] = []
        types = ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK")
        while True:
            msg = self.wait(types, timeout, since=mark)
            mark = len(self.log)
            if msg is None:
                return Upload(None, None, requests)
            if msg.get_type() == "MISSION_ACK":
                return Upload(msg.type, msg.mission_type, requests)
            requests.append((msg.get_type(), msg.seq))
            self.send_item(msg.seq, items[msg.seq - first])

    def upload_when_booted(self, items: Sequence[Item], timeout: float = BOOT_TIMEOUT_S) -> None:
        """Upload, retrying while the autopilot still initialises (it answers MISSION_ACK
        NO_SPACE, "Only 0 items are supported", for its first fraction of a second)."""
        end = self.clock.now() + timeout
        while True:
            up = self.upload(items)
            if up.ack == apm.MAV_MISSION_ACCEPTED:
                return
            if up.ack != apm.MAV_MISSION_NO_SPACE or self.clock.now() > end:
                raise AssertionError(f"upload refused: {up}")

    def download(self, mission_type: int = 0) -> list[Item]:
        mark = len(self.log)
        self.conn.mav.mission_request_list_send(self.target, 1, mission_type)
        count = self.wait(("MISSION_COUNT", "MISSION_ACK"), REPLY_TIMEOUT_S, since=mark)
        assert count is not None and count.get_type() == "MISSION_COUNT", count
        out = []
        for seq in range(count.count):
            mark = len(self.log)
            self.conn.mav.mission_request_int_send(self.target, 1, seq, mission_type)
            msg = self.wait("MISSION_ITEM_INT", REPLY_TIMEOUT_S, _seq_is(seq), mark)
            assert msg is not None, f"no MISSION_ITEM_INT {seq}"
            out.append(Item.of(msg))
        self.conn.mav.mission_ack_send(self.target, 1, apm.MAV_MISSION_ACCEPTED, mission_type)
        return out

    def wait_ready(self, timeout: float = READY_TIMEOUT_S) -> dict[str, int | None]:
        """Until SYS_STATUS has the prearm bit and "EKF3 IMU0 is using GPS" was said; the
        simulated times (time_boot_ms) at which each came."""
        seen: dict[str, int | None] = {}
        i = 0
        end = self.clock.now() + timeout
        while len(seen) < 2:
            if self.clock.now() > end:
                raise AssertionError(f"not ready after {timeout:g} s: {seen}")
            self.pump(0.2)
            for _t, boot, m in self.log[i:]:
                if m.get_type() == "STATUSTEXT" and "IMU0 is using GPS" in m.text:
                    seen.setdefault("using_gps", boot)
                elif m.get_type() == "SYS_STATUS" and (
                    m.onboard_control_sensors_health & apm.MAV_SYS_STATUS_PREARM_CHECK
                ):
                    seen.setdefault("prearm", boot)
            i = len(self.log)
        return seen


def _seq_is(seq: int) -> Callable[[Any], bool]:
    return lambda m: m.seq == seq
