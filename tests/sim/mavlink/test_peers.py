"""``outrider sim`` against real MAVLink peers on loopback: pymavlink's mavutil over TCP and
UDP, pymavlink's waypoint loader (mavwp) uploading and reading back a mission, MAVSDK-Python 4
(the C-library binding) flying a mission to its end, and the payload-only sensor attached to a
vehicle it does not own. Real sockets on ephemeral ports, the simulator in its own thread."""

from __future__ import annotations

import collections
import math
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil, mavwp

from gcs.clock import WallClock
from gcs.wire.dialect import outrider as M
from gcs.wire.dialect import register_with_mavutil
from gcs.wire.tunnel import Unwrapper
from sim.mavlink.link import FaultInjector, MavlinkChannel, open_transport
from sim.mavlink.payload import PayloadOnly
from sim.mavlink.simulator import SimConfig, Simulator
from sim.mavlink.vehicle import VehicleSpec
from tests.support.sim_lockstep import small_world


@pytest.fixture(autouse=True)
def _mavutil_speaks_outrider(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MAVLINK20", "1")
    register_with_mavutil()


def start(*specs: VehicleSpec, speedup: float = 10.0) -> Simulator:
    sim = Simulator(SimConfig(vehicles=specs, speedup=speedup), world=small_world())
    sim.start()
    return sim


@pytest.fixture
def sims() -> Iterator[list[Simulator]]:
    made: list[Simulator] = []
    yield made
    for s in made:
        s.close()


@pytest.fixture
def links() -> Iterator[list[Any]]:
    made: list[Any] = []
    yield made
    for c in made:
        c.close()


def connect(url: str, links: list[Any]) -> Any:
    c = mavutil.mavlink_connection(url, dialect="outrider", source_system=255, source_component=190)
    links.append(c)
    return c


def wait(conn: Any, type_: str, timeout: float = 5.0, **fields: Any) -> Any:
    clock = WallClock()
    while clock.now() < timeout:
        m = conn.recv_match(type=type_, blocking=True, timeout=0.2)
        if m is not None and all(getattr(m, k) == v for k, v in fields.items()):
            return m
    return None


def test_mavutil_over_tcp_modes_params_and_arming(sims, links) -> None:
    sim = start(VehicleSpec("multicopter", "ardupilot", 1, "tcp:127.0.0.1:0"))
    sims.append(sim)
    c = connect(sim.endpoints[0], links)
    hb = c.wait_heartbeat(timeout=5)
    assert hb is not None and hb.get_srcSystem() == 1 and hb.type == M.MAV_TYPE_QUADROTOR
    c.target_system, c.target_component = 1, 1
    assert c.flightmode == "STABILIZE"
    c.set_mode("GUIDED")  # mavutil looks the number up by the heartbeat's vehicle type
    ack = wait(c, "COMMAND_ACK", command=M.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert wait(c, "HEARTBEAT", custom_mode=4) is not None and c.flightmode == "GUIDED"
    c.arducopter_arm()
    assert wait(c, "COMMAND_ACK", command=M.MAV_CMD_COMPONENT_ARM_DISARM).result == 0
    c.motors_armed_wait()
    c.param_fetch_all()
    first = wait(c, "PARAM_VALUE")
    assert first is not None
    names = {first.param_id}
    while len(names) < first.param_count:
        m = wait(c, "PARAM_VALUE")
        assert m is not None
        names.add(m.param_id)
    assert {"WPNAV_SPEED", "FS_GCS_ENABLE", "SYSID_THISMAV"} <= names


def test_mavutil_over_udp_with_the_vehicle_sending_to_the_gcs(sims, links) -> None:
    c = connect("udpin:127.0.0.1:0", links)
    port = c.port.getsockname()[1]
    sim = start(VehicleSpec("fixed_wing", "px4", 7, f"udpout:127.0.0.1:{port}"))
    sims.append(sim)
    hb = wait(c, "HEARTBEAT", type=M.MAV_TYPE_FIXED_WING)
    assert hb is not None and hb.get_srcSystem() == 7 and hb.autopilot == M.MAV_AUTOPILOT_PX4
    c.target_system, c.target_component = 7, 1
    c.mav.command_long_send(7, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    av = wait(c, "AUTOPILOT_VERSION")
    assert av is not None and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert wait(c, "HEARTBEAT", type=M.MAV_TYPE_ONBOARD_CONTROLLER) is not None  # the payload


WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t{lat0:.7f}\t{lon0:.7f}\t300.000000\t1
1\t0\t3\t22\t0\t0\t0\t0\t0.0\t0.0\t30.000000\t1
2\t0\t3\t16\t0\t5\t0\t0\t{lat1:.7f}\t{lon1:.7f}\t40.000000\t1
3\t0\t3\t178\t1\t8\t-1\t0\t0.0\t0.0\t0.0\t1
4\t0\t3\t16\t2\t0\t0\t0\t{lat2:.7f}\t{lon2:.7f}\t50.000000\t1
5\t0\t3\t20\t0\t0\t0\t0\t0.0\t0.0\t0.0\t1
"""


def test_mavwp_loader_uploads_and_reads_back(sims, links, tmp_path: Path) -> None:
    sim = start(VehicleSpec("multicopter", "ardupilot", 1, "tcp:127.0.0.1:0"))
    sims.append(sim)
    g = sim.world.grid
    v = sim.vehicles[0]
    pts = [
        g.world_to_latlon(v.home.x_m + dx, v.home.y_m + dy)
        for dx, dy in ((0, 0), (80, 0), (80, 80))
    ]
    f = tmp_path / "mission.txt"
    f.write_text(
        WPL.format(
            **{
                f"{k}{i}": float(p[j])
                for i, p in enumerate(pts)
                for j, k in enumerate(("lat", "lon"))
            }
        )
    )
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(f)) == 6
    c = connect(sim.endpoints[0], links)
    assert c.wait_heartbeat(timeout=5) is not None
    c.target_system, c.target_component = 1, 1
    # upload as MAVProxy's wp module does: answer each request with the loader's item
    # (as a user of MAVProxy does, it tries again while ArduPilot starts: NO_SPACE)
    c.waypoint_count_send(loader.count())
    while True:
        m = c.recv_match(
            type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=3
        )
        assert m is not None, "upload stalled"
        if m.get_type() == "MISSION_ACK" and m.type == M.MAV_MISSION_NO_SPACE:
            WallClock().sleep(0.1)
            c.waypoint_count_send(loader.count())
            continue
        if m.get_type() == "MISSION_ACK":
            assert m.type == M.MAV_MISSION_ACCEPTED
            break
        c.mav.send(loader.wp(m.seq))
    # read it back with legacy MISSION_REQUESTs (answered with MISSION_ITEMs)
    c.waypoint_request_list_send()
    count = wait(c, "MISSION_COUNT").count
    assert count == loader.count()
    back = mavwp.MAVWPLoader()
    for seq in range(count):
        c.waypoint_request_send(seq)
        m = wait(c, "MISSION_ITEM", seq=seq)
        assert m is not None
        back.add(m)
    c.mav.mission_ack_send(1, 1, 0)
    # what ArduPilot Copter keeps (AP_Mission): a waypoint's hold time but not its acceptance
    # radius, no frame and no position for DO_CHANGE_SPEED and RTL
    G, REL = M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    kept = {
        1: (22, REL, 0.0, 0.0, 0.0, 0.0),
        2: (16, REL, 0.0, 0.0, 0.0, 0.0),  # param2 = 5 dropped
        3: (178, G, 1.0, 8.0, -1.0, 0.0),
        4: (16, REL, 2.0, 0.0, 0.0, 0.0),
        5: (20, G, 0.0, 0.0, 0.0, 0.0),
    }
    for seq in range(1, count):  # item 0 is the vehicle's home (ArduPilot)
        a, b = loader.wp(seq), back.wp(seq)
        assert (b.command, b.frame, b.param1, b.param2, b.param3, b.param4) == kept[seq]
        f32 = np.float32  # MISSION_ITEM carries float32: a position comes back exactly
        where = (f32(a.x), f32(a.y), f32(a.z)) if b.command in (16, 22) else (0, 0, 0)
        assert (f32(b.x), f32(b.y), f32(b.z)) == where
    home = back.wp(0)
    lat, lon = g.world_to_latlon(v.home.x_m, v.home.y_m)
    assert (home.x, home.y) == pytest.approx((float(lat), float(lon)), abs=4e-6)  # float32
    saved = tmp_path / "back.txt"
    back.save(str(saved))
    assert mavwp.MAVWPLoader().load(str(saved)) == count


def _mavsdk_mission(
    sims: list[Simulator], kind: str, autopilot: str, offsets: list[tuple[float, float]]
) -> list[tuple[int, int]]:
    from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission
    from mavsdk.plugins.mission.mission import MissionItem, MissionPlan

    logs: list[str] = []
    log_subscribe(lambda _lvl, msg, _f, _l: (logs.append(msg), True)[1])
    sim = start(VehicleSpec(kind, autopilot, 1, "tcp:127.0.0.1:0"), speedup=20.0)
    sims.append(sim)
    port = int(sim.endpoints[0].rsplit(":", 1)[1])
    v = sim.vehicles[0]
    g = sim.world.grid
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(m.add_any_connection(f"tcpout://127.0.0.1:{port}")) == 0
        system = m.first_autopilot(10.0)
        assert system is not None, logs[-10:]
        mission, action = Mission(system), Action(system)
        items = []
        for dx, dy in offsets:
            lat, lon = g.world_to_latlon(v.home.x_m + dx, v.home.y_m + dy)
            item = MissionItem(
                latitude_deg=float(lat),
                longitude_deg=float(lon),
                relative_altitude_m=20.0,
                is_fly_through=True,
                acceptance_radius_m=2.0,
            )
            items.append(item)
        progress: list[tuple[int, int]] = []
        lock = threading.Lock()

        def on_progress(p: Any, *_: Any) -> None:
            with lock:
                progress.append((p.current, p.total))

        mission.subscribe_mission_progress(on_progress)
        mission.upload_mission(MissionPlan(items))
        action.arm()
        mission.start_mission()
        clock = WallClock()
        while not mission.is_mission_finished() and clock.now() < 20.0:
            clock.sleep(0.05)
        assert mission.is_mission_finished(), (progress, logs[-10:])
        with lock:
            return list(progress)
    finally:
        m.destroy()


def test_mavsdk_flies_a_px4_copter_mission_to_its_end(sims) -> None:
    progress = _mavsdk_mission(sims, "multicopter", "px4", [(0, 60), (60, 60), (60, 0)])
    assert progress[-1] == (3, 3)  # MAVSDK reports current == total at the end
    assert [c for c, _ in progress] == sorted(c for c, _ in progress)
    v = sims[0].vehicles[0]
    assert v.autopilot.mission_done and v.autopilot.state.alt_m == pytest.approx(20.0)


def test_mavsdk_drives_an_ardupilot_rover_mission_to_its_end(sims) -> None:
    # ArduPilot keeps home in item 0: MAVSDK's first item is taken as home, the rest are driven
    progress = _mavsdk_mission(sims, "ugv", "ardupilot", [(0, 0), (30, 0), (30, 0.5)])
    assert progress[-1] == (3, 3)
    assert sims[0].vehicles[0].autopilot.mission_done


def test_payload_only_attaches_to_a_vehicle_and_reports_through_its_link(sims, links) -> None:
    sim = start(VehicleSpec("fixed_wing", "px4", 5, "tcp:127.0.0.1:0", payload=False), speedup=5.0)
    sims.append(sim)
    v = sim.vehicles[0]
    threat = sim.world.truth.threats[0]

    def fly_over_threat() -> None:
        ap = v.autopilot
        ap.state = type(ap.state)(threat.x_m, threat.y_m - 100.0, math.pi / 2, 120.0, 30.0)
        ap.armed, ap.landed = True, False

    sim.call(fly_over_threat)
    gcs = connect(sim.endpoints[0], links)  # a GCS on the vehicle's link
    assert gcs.wait_heartbeat(timeout=5) is not None
    # a GCS says who it is: an autopilot forwards only to links it has heard from
    gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    counters: collections.Counter[str] = collections.Counter()
    transport = open_transport(sim.endpoints[0], role="client", counters=counters)
    channel = MavlinkChannel(
        transport,
        sysid=1,
        counters=counters,
        faults=FaultInjector(np.random.default_rng(0), counters),
        route=False,
    )
    links.append(channel)
    # wrapped in TUNNEL: an autopilot routes only its own dialect between its links
    payload = PayloadOnly(channel, truth=sim.world.truth)
    unwrap = Unwrapper()
    clock = WallClock()
    detection = None
    while clock.now() < 10.0 and detection is None:
        payload.service(clock.now())
        m = gcs.recv_match(type="TUNNEL", blocking=False)
        for w in unwrap.feed(m) if m is not None and Unwrapper.is_tunnel(m) else []:
            if w.get_type() == "OUTRIDER_THREAT_DETECTION":
                detection = w
        clock.sleep(0.005)
    assert payload.sysid == 5 and payload.position is not None
    assert detection is not None, dict(counters)
    assert (detection.get_srcSystem(), detection.get_srcComponent()) == (
        5,
        M.MAV_COMP_ID_ONBOARD_COMPUTER,
    )
    assert detection.threat_id in {
        t.threat_id for t in sim.world.truth.detect(threat.x_m, threat.y_m, 400.0)
    }
