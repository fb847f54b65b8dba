"""ArduPilot SITL benchmark (issue 13): the GCS's mission uploads against a plain pymavlink
uploader on the same real autopilot, and how long a cold start to AUTO takes.

* ``upload_100_s_gcs`` / ``upload_100_s_pymavlink``: a 100-item mission upload and its
  read-back (MISSION_COUNT to the last item downloaded) to ArduPilot Rover SITL, median of
  ``repeats`` each, alternating, over loopback TCP; ``upload_100_ratio_vs_pymavlink`` is the
  GCS's time over the plain uploader's (target <= 1.0). The plain uploader is what a ground
  station script written from the spec does: send its GCS HEARTBEAT at 1 Hz (the heartbeat
  protocol; ArduPilot's GCS failsafe counts on it), answer each request, re-send after the
  spec's timeouts (1.5 s, 250 ms per item), read back item by item. The GCS reads back from
  ArduPilot with 5 item requests outstanding (``LinkTiming.download_window``; ArduPilot
  answers each on its own, so 5 are answered in one of its loops); ``*_window1`` is the GCS
  asking one at a time like the plain script (what it does with PX4), for the protocol
  machinery's own overhead.
* ``upload_100_s_pymavlink_no_heartbeat`` (and its ratio): the same script sending no
  heartbeat, which no ground station may do, reported because ArduPilot answers the mission
  request after each GCS heartbeat about 40 ms (two loop periods) late: 100 items plus their
  read-back take about 4.08 s without heartbeats, 4.24 s with 1 Hz, 4.79 s with 4 Hz
  (measured on Rover 4.7.0-dev SITL, loopback).
* ``upload_100_loss20_*``: the same through a proxy that drops 20% of the MAVLink frames in
  each direction (whole frames, seeded), ``*_failures`` the transfers that gave up (left out
  of the medians).
* ``cold_start_to_auto_s``: per vehicle type (Rover, Plane, Copter), simulated seconds from
  SITL's boot (the GCS connects at once) to armed in AUTO with the mission uploaded, by
  ``fly_mission``; ``cold_start_wall_s`` the same in wall seconds at ``--speedup`` 5.

SITL runs at speedup 1 for the uploads: its mission-protocol timeouts run on simulated time.
Needs the SITL binaries (``$OUTRIDER_SITL_DIR`` or ``../shared/sitl``).
"""

from __future__ import annotations

import math
import random
import select
import socket
import statistics
import threading
from collections.abc import Callable
from typing import Any

from gcs.clock import WallClock

HOME = (49.5034259, 11.2512573, 300.0, 0.0)


class LossyProxy:
    """A TCP proxy between one client at a time and ``upstream`` that drops whole MAVLink
    frames with probability ``loss`` in each direction (bytes that are not a frame pass)."""

    def __init__(self, upstream: tuple[str, int], *, loss: float, seed: int = 0) -> None:
        self.loss = loss
        self._rng = random.Random(seed)
        self._up = socket.create_connection(upstream)
        self._listen = socket.socket()
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listen.bind(("127.0.0.1", 0))
        self._listen.listen(1)
        self.port = self._listen.getsockname()[1]
        self.dropped = 0
        self._client: socket.socket | None = None
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def endpoint(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    def _frames(self, buf: bytearray) -> tuple[list[bytes], bytearray]:
        out, i = [], 0
        while i < len(buf):
            b = buf[i]
            if b not in (0xFD, 0xFE):
                j = i
                while j < len(buf) and buf[j] not in (0xFD, 0xFE):
                    j += 1
                out.append(bytes(buf[i:j]))
                i = j
                continue
            if len(buf) - i < 3:
                break
            n = 12 + buf[i + 1] + (13 if b == 0xFD and buf[i + 2] & 1 else 0)
            if b == 0xFE:
                n = 8 + buf[i + 1]
            if len(buf) - i < n:
                break
            out.append(bytes(buf[i : i + n]))
            i += n
        return out, buf[i:]

    def _forward(self, data: bytearray, dst: socket.socket) -> bytearray:
        frames, rest = self._frames(data)
        keep = []
        for f in frames:
            if f[:1] in (b"\xfd", b"\xfe") and self._rng.random() < self.loss:
                self.dropped += 1
                continue
            keep.append(f)
        if keep:
            dst.sendall(b"".join(keep))
        return rest

    def _run(self) -> None:
        to_up, to_client = bytearray(), bytearray()
        try:
            while not self._stop:
                client = self._client
                socks = [self._listen, self._up] + ([client] if client else [])
                ready, _, _ = select.select(socks, [], [], 0.1)
                if self._listen in ready:  # a new client replaces the old one
                    if client is not None:
                        client.close()
                    self._client, _ = self._listen.accept()
                    to_up.clear()
                    continue
                for s in ready:
                    try:
                        data = s.recv(65536)
                    except OSError:
                        data = b""
                    if s is self._up:
                        if not data:
                            return
                        to_client += data
                        if self._client is not None:
                            to_client = self._forward(to_client, self._client)
                        else:
                            to_client.clear()
                    elif not data:
                        s.close()
                        self._client = None
                    else:
                        to_up += data
                        to_up = self._forward(to_up, self._up)
        finally:
            if self._client is not None:
                self._client.close()
                self._client = None

    def close(self) -> None:
        self._stop = True
        self._thread.join(5.0)
        self._up.close()
        self._listen.close()


def _items(n: int) -> list[Any]:
    from gcs.link import MissionItem

    lat, lon = HOME[0], HOME[1]
    return [MissionItem.waypoint(lat + k * 2e-5, lon, 0.0) for k in range(1, n + 1)]


def plain_pymavlink_upload(
    endpoint: str, items: list[Any], *, timeout_s: float = 60.0, heartbeat_hz: float = 1.0
) -> float:
    """A 100-item upload and read-back as a script written from the mission protocol spec
    does it with pymavlink, sending a GCS HEARTBEAT every ``1 / heartbeat_hz`` s (0: none);
    returns the seconds it took (raises on failure)."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mav

    conn = mavutil.mavlink_connection(endpoint, source_system=254, source_component=190)
    try:
        if conn.wait_heartbeat(timeout=30) is None:
            raise RuntimeError("no heartbeat")
        wire = [mav.MAVLink_mission_item_int_message(1, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0,
                                                     round(HOME[0] * 1e7), round(HOME[1] * 1e7),
                                                     0.0, 0)]  # fmt: skip
        wire += [it.to_mavlink(1, 1, k + 1) for k, it in enumerate(items)]
        clock = WallClock()
        deadline = timeout_s
        period = 1.0 / heartbeat_hz if heartbeat_hz > 0 else math.inf
        next_hb = [0.0]

        def heartbeat() -> None:
            if clock.now() >= next_hb[0]:
                conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                        mav.MAV_STATE_ACTIVE)  # fmt: skip
                next_hb[0] += period

        heartbeat()
        count_msg = mav.MAVLink_mission_count_message(1, 1, len(wire), 0)
        conn.mav.send(count_msg)
        last: Any = count_msg  # re-sent on a timeout
        timer = clock.now() + 1.5
        while True:
            heartbeat()
            if clock.now() > deadline:
                raise RuntimeError("upload timed out")
            m = conn.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                                blocking=True, timeout=0.05)  # fmt: skip
            if m is None:
                if clock.now() >= timer:
                    conn.mav.send(last)
                    timer = clock.now() + (1.5 if last is count_msg else 0.25)
                continue
            if m.get_type() == "MISSION_ACK":
                if m.type == mav.MAV_MISSION_INVALID_SEQUENCE:
                    continue  # a duplicate item: ArduPilot carries on
                if m.type != 0:
                    raise RuntimeError(f"upload refused: {m.type}")
                break
            last = wire[m.seq]
            conn.mav.send(last)
            timer = clock.now() + 0.25
        # read-back
        conn.mav.mission_request_list_send(1, 1, 0)
        count, timer = None, clock.now() + 1.5
        while count is None:
            heartbeat()
            if clock.now() > deadline:
                raise RuntimeError("download timed out")
            m = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=0.05)
            if m is not None:
                count = m.count
            elif clock.now() >= timer:
                conn.mav.mission_request_list_send(1, 1, 0)
                timer = clock.now() + 1.5
        got = 0
        conn.mav.mission_request_int_send(1, 1, 0, 0)
        timer = clock.now() + 0.25
        while got < count:
            heartbeat()
            if clock.now() > deadline:
                raise RuntimeError("download timed out")
            m = conn.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=0.05)
            if m is not None and m.seq == got:
                got += 1
                if got < count:
                    conn.mav.mission_request_int_send(1, 1, got, 0)
                timer = clock.now() + 0.25
            elif clock.now() >= timer:
                conn.mav.mission_request_int_send(1, 1, got, 0)
                timer = clock.now() + 0.25
        conn.mav.mission_ack_send(1, 1, 0, 0)
        if count != len(wire):
            raise RuntimeError(f"read back {count} items, sent {len(wire)}")
        return clock.now()
    finally:
        conn.close()


def gcs_upload(endpoint: str, items: list[Any], *, download_window: int | None = None) -> float:
    from gcs.link import FleetConfig, MavlinkFleet, VehicleSpec
    from gcs.link.timing import LinkTiming

    timing = LinkTiming()
    if download_window is not None:
        timing = LinkTiming(download_window=download_window)
    cfg = FleetConfig(vehicles=(VehicleSpec("rover", endpoint, sysid=1),), timing=timing)
    with MavlinkFleet(cfg) as fleet:
        fleet.wait_for_vehicles(timeout_s=30.0)
        v = fleet.vehicle("rover")
        # the fleet's own start-up (capability probe, stream requests) is not the upload's
        v.wait_until(lambda s: s.capabilities is not None, timeout_s=60.0, what="probe")
        WallClock().sleep(1.0)
        clock = WallClock()
        report = v.upload_mission(items, method="mission")  # verified (read back)
        took = clock.now()
        if not report.verified:
            raise RuntimeError("not verified")
        return took


def _silent_uploader(endpoint: str, items: list[Any]) -> float:
    return plain_pymavlink_upload(endpoint, items, heartbeat_hz=0.0)


def _gcs_one_by_one(endpoint: str, items: list[Any]) -> float:
    return gcs_upload(endpoint, items, download_window=1)


def _compare(
    endpoint: str, repeats: int, progress: bool, label: str, *, silent: bool = False
) -> dict[str, Any]:
    items = _items(100)
    gcs, plain, quiet, single = [], [], [], []  # type: ignore[var-annotated]
    fails = {"gcs": 0, "pymavlink": 0, "no_heartbeat": 0, "gcs_window1": 0}
    for k in range(repeats):
        runs: list[tuple[str, Callable[[str, list[Any]], float], list[float]]] = [
            ("gcs", gcs_upload, gcs),
            ("pymavlink", plain_pymavlink_upload, plain),
            ("gcs_window1", _gcs_one_by_one, single),
        ]
        if silent:
            runs.append(("no_heartbeat", _silent_uploader, quiet))
        for name, fn, out in runs:
            try:
                out.append(fn(endpoint, items))
            except Exception as exc:  # a transfer that gave up: counted, not timed
                fails[name] += 1
                if progress:
                    print(f"  {label} {name} #{k}: failed ({exc})")
                WallClock().sleep(10.0)  # the vehicle abandons a broken upload after 8 s
        if progress:
            extra = f", without heartbeat {quiet[-1:]}" if silent else ""
            print(
                f"  {label} #{k}: gcs {gcs[-1:]}, gcs one request at a time {single[-1:]}, "
                f"pymavlink {plain[-1:]}{extra}"
            )
    g = statistics.median(gcs) if gcs else math.nan
    p = statistics.median(plain) if plain else math.nan
    q = statistics.median(quiet) if quiet else math.nan
    w1 = statistics.median(single) if single else math.nan
    return {"gcs_s": g, "pymavlink_s": p, "ratio": g / p, "gcs_failures": fails["gcs"],
            "gcs_window1_s": w1, "gcs_window1_failures": fails["gcs_window1"],
            "pymavlink_failures": fails["pymavlink"], "no_heartbeat_s": q,
            "no_heartbeat_failures": fails["no_heartbeat"]}  # fmt: skip


def cold_start(kind: str, *, speedup: float = 5.0) -> tuple[float, float]:
    """(simulated, wall) seconds from SITL's boot to armed in AUTO via fly_mission."""
    from gcs.link import FleetConfig, MavlinkFleet, MissionItem, VehicleSpec
    from gcs.link.modes import Role
    from sim.sitl import SitlInstance

    alt = 0.0 if kind == "ugv" else 60.0
    items = [MissionItem.waypoint(HOME[0] + k * 3e-3, HOME[1], alt) for k in (1, 2, 3)]
    with SitlInstance(kind, sysid=1, home=HOME, speedup=speedup) as sitl:
        cfg = FleetConfig(vehicles=(VehicleSpec("v", sitl.serial0, sysid=1),))
        wall = WallClock()
        with MavlinkFleet(cfg, clock=WallClock(speedup=speedup)) as fleet:
            fleet.wait_for_vehicles(timeout_s=60.0)
            v = fleet.vehicle("v")
            v.fly_mission(items, takeoff_altitude_m=alt or None, timeout_s=600.0)
            mode = v.modes.role_mode(Role.MISSION) if v.modes else "AUTO"
            st = v.wait_until(lambda s: s.armed and s.mode == mode, timeout_s=120.0)
            return float(st.time_boot_s or math.nan), wall.now()


def run(*, progress: bool = True, repeats: int = 5) -> dict[str, Any]:
    from sim.sitl import SitlInstance, require_sitl_dir

    require_sitl_dir()
    out: dict[str, Any] = {}
    with SitlInstance("ugv", sysid=1, home=HOME, speedup=1.0) as sitl:
        host, port = "127.0.0.1", int(sitl.serial0.rsplit(":", 1)[1])
        for loss, key in ((0.0, "upload_100"), (0.2, "upload_100_loss20")):
            proxy = LossyProxy((host, port), loss=loss, seed=13)
            try:
                r = _compare(proxy.endpoint, repeats, progress, key, silent=not loss)
            finally:
                proxy.close()
            out[f"{key}_s_gcs"] = r["gcs_s"]
            out[f"{key}_s_pymavlink"] = r["pymavlink_s"]
            out[f"{key}_ratio_vs_pymavlink"] = r["ratio"]
            out[f"{key}_failures_gcs"] = r["gcs_failures"]
            out[f"{key}_failures_pymavlink"] = r["pymavlink_failures"]
            out[f"{key}_s_gcs_window1"] = r["gcs_window1_s"]
            out[f"{key}_ratio_vs_pymavlink_window1"] = r["gcs_window1_s"] / r["pymavlink_s"]
            out[f"{key}_failures_gcs_window1"] = r["gcs_window1_failures"]
            if loss:
                out[f"{key}_frames_dropped"] = proxy.dropped
            else:
                out[f"{key}_s_pymavlink_no_heartbeat"] = r["no_heartbeat_s"]
                out[f"{key}_ratio_vs_pymavlink_no_heartbeat"] = r["gcs_s"] / r["no_heartbeat_s"]
                out[f"{key}_failures_pymavlink_no_heartbeat"] = r["no_heartbeat_failures"]
    out["cold_start_to_auto_s"], out["cold_start_wall_s"] = {}, {}
    for kind in ("ugv", "fixed_wing", "multicopter"):
        sim_s, wall_s = cold_start(kind)
        out["cold_start_to_auto_s"][kind] = round(sim_s, 1)
        out["cold_start_wall_s"][kind] = round(wall_s, 1)
        if progress:
            print(f"  cold start {kind}: {sim_s:.1f} s simulated, {wall_s:.1f} s wall")
    return out
