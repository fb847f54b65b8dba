"""A simulated vehicle as a MAVLink autopilot: heartbeat, streams, commands, parameters,
flight, failsafe, time and reboot (lockstep, memory link, deterministic)."""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest

from gcs.wire.dialect import outrider as M
from sim.mavlink.modes import px4_custom_mode
from sim.mavlink.vehicle import VehicleSpec
from tests.support.sim_lockstep import (
    EPOCH,
    LockstepGcs,
    ask_for_streams,
    collect,
    item_int,
    make_sim,
    of_type,
    route_points,
    run_until,
    upload,
)

ACK = "COMMAND_ACK"


def one(kind: str, autopilot: str = "ardupilot", **spec: object) -> tuple:
    sim, (tr,) = make_sim(VehicleSpec(kind, autopilot, 1, "memory:", **spec))  # type: ignore[arg-type]
    return sim, LockstepGcs(tr), sim.vehicles[0]


def ack_of(sim, gcs, command: int, timeout_s: float = 1.0):
    return run_until(
        sim, gcs, lambda m: m.get_type() == ACK and m.command == command, timeout_s=timeout_s
    )


@pytest.mark.parametrize(
    ("kind", "autopilot", "mav_type", "ap", "mode"),
    [
        ("ugv", "ardupilot", M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0),
        ("fixed_wing", "ardupilot", M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0),
        ("multicopter", "ardupilot", M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0),
        ("fixed_wing", "px4", M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, px4_custom_mode(4, 3)),
    ],
)
def test_heartbeat_and_streams_at_their_rates(kind, autopilot, mav_type, ap, mode) -> None:
    sim, gcs, _ = one(kind, autopilot)
    quiet = collect(sim, gcs, 0.51)
    if (kind, autopilot) == ("multicopter", "ardupilot"):
        # ArduCopter streams nothing but HEARTBEAT until a GCS asks (SITL does the same)
        assert {m.get_type() for m in quiet if m.get_srcComponent() == 1} == {"HEARTBEAT"}
        ask_for_streams(sim, gcs)
        collect(sim, gcs, 0.49)
    msgs = collect(sim, gcs, 10.0)
    hbs = of_type(msgs, "HEARTBEAT", compid=1)
    assert len(hbs) == 10
    hb = hbs[0]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mav_type, ap, mode)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == M.MAV_STATE_STANDBY and hb.get_header().incompat_flags == 0
    for name in ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "ATTITUDE", "VFR_HUD"):
        assert len(of_type(msgs, name)) == 100, name
    for name in (
        "SYS_STATUS", "BATTERY_STATUS", "HOME_POSITION", "EXTENDED_SYS_STATE",
        "MISSION_CURRENT", "SYSTEM_TIME",
    ):  # fmt: skip
        assert len(of_type(msgs, name)) == 10, name
    payload_hb = of_type(msgs, "HEARTBEAT", compid=M.MAV_COMP_ID_ONBOARD_COMPUTER)
    assert len(payload_hb) == (0 if kind == "ugv" else 10)
    if payload_hb:
        assert payload_hb[0].type == M.MAV_TYPE_ONBOARD_CONTROLLER
    ours = [m for m in msgs if not isinstance(m, M.MAVLink_unknown)]
    assert all(m.get_header().srcSystem == 1 for m in ours)

    # ArduPilot also streams its own dialect's MEMINFO, AHRS2, EKF_STATUS_REPORT at 1 Hz
    def msgid(m: Any) -> int:
        b = m.get_msgbuf()
        return int(b[7] | b[8] << 8 | b[9] << 16)

    unknown = [msgid(m) for m in msgs if isinstance(m, M.MAVLink_unknown)]
    assert sorted(set(unknown)) == ([152, 178, 193] if autopilot == "ardupilot" else [])
    if unknown:
        assert unknown.count(193) == 10


def test_time_is_simulated_time() -> None:
    sim, gcs, _v = one("ugv")
    msgs = collect(sim, gcs, 3.0)
    st = of_type(msgs, "SYSTEM_TIME")[-1]
    gpi = of_type(msgs, "GLOBAL_POSITION_INT")[-1]
    assert gpi.time_boot_ms == pytest.approx(sim.t * 1000, abs=25)
    assert st.time_unix_usec == pytest.approx((EPOCH + st.time_boot_ms / 1000) * 1e6, abs=2e4)
    gcs.send(M.MAVLink_timesync_message(0, 12345))
    ts = run_until(sim, gcs, lambda m: m.get_type() == "TIMESYNC")
    assert ts.ts1 == 12345 and ts.tc1 == pytest.approx(sim.t * 1e9, abs=3e7)


def test_message_intervals_and_requests() -> None:
    sim, gcs, _ = one("fixed_wing")
    gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 500_000)
    assert ack_of(sim, gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1)
    assert ack_of(sim, gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    msgs = collect(sim, gcs, 5.0)
    assert len(of_type(msgs, "GLOBAL_POSITION_INT")) == 10
    assert not of_type(msgs, "ATTITUDE")
    gcs.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, 33)
    mi = run_until(sim, gcs, lambda m: m.get_type() == "MESSAGE_INTERVAL")
    assert (mi.message_id, mi.interval_us) == (33, 500_000)
    gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 0)  # back to the default
    ack_of(sim, gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert len(of_type(collect(sim, gcs, 1.0), "GLOBAL_POSITION_INT")) == 10
    gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 1000)
    assert ack_of(sim, gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_UNSUPPORTED
    gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, math.nan, 1000)
    assert ack_of(sim, gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_DENIED
    gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert run_until(sim, gcs, lambda m: m.get_type() == "HOME_POSITION", timeout_s=0.03)
    gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 9999)
    assert ack_of(sim, gcs, M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_UNSUPPORTED
    # the legacy REQUEST_DATA_STREAM: all streams at 2 Hz
    gcs.send(M.MAVLink_request_data_stream_message(1, 1, 0, 2, 1))
    msgs = collect(sim, gcs, 2.0)
    assert len(of_type(msgs, "ATTITUDE")) == 4 and len(of_type(msgs, "SYS_STATUS")) == 4


@pytest.mark.parametrize(("autopilot", "flag"), [("ardupilot", 131072), ("px4", 16)])
def test_autopilot_version_on_request(autopilot: str, flag: int) -> None:
    sim, gcs, _ = one("multicopter", autopilot)
    needed = (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
        | flag
    )
    for request in (
        lambda: gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
        lambda: gcs.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1),
    ):
        request()
        av = run_until(sim, gcs, lambda m: m.get_type() == "AUTOPILOT_VERSION", timeout_s=0.1)
        assert av is not None and av.capabilities & needed == needed
        assert of_type(gcs.inbox, ACK)[-1].result == M.MAV_RESULT_ACCEPTED


def test_unknown_commands_and_nonsense_parameters_are_refused_with_the_right_ack() -> None:
    sim, gcs, v = one("multicopter")
    gcs.command(31000)
    assert ack_of(sim, gcs, 31000).result == M.MAV_RESULT_UNSUPPORTED
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, math.nan)
    assert ack_of(sim, gcs, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_DENIED
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, math.inf)
    assert ack_of(sim, gcs, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_DENIED
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 42)  # no such copter mode
    assert ack_of(sim, gcs, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_FAILED
    gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, 49.5, 11.3, 20)
    assert ack_of(sim, gcs, M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_COMMAND_INT_ONLY
    gcs.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 7)
    assert ack_of(sim, gcs, M.MAV_CMD_DO_SET_MISSION_CURRENT).result == M.MAV_RESULT_DENIED
    gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20)  # not in GUIDED
    assert ack_of(sim, gcs, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_FAILED
    assert v.counters["handler_errors"] == 0
    texts = [m.text for m in of_type(gcs.inbox, "STATUSTEXT")]
    assert "Takeoff: not in GUIDED" in texts


def test_modes_by_command_and_by_message_in_both_encodings() -> None:
    sim, gcs, v = one("ugv")
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4)  # HOLD
    assert ack_of(sim, gcs, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    assert v.mode.name == "HOLD"
    gcs.send(M.MAVLink_set_mode_message(1, 1, 15))  # GUIDED, acknowledged with command 11
    assert ack_of(sim, gcs, M.MAVLINK_MSG_ID_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    hb = run_until(sim, gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
    assert hb.custom_mode == 15
    sim, gcs, v = one("multicopter", "px4")
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 3)  # POSCTL
    assert ack_of(sim, gcs, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    gcs.send(M.MAVLink_set_mode_message(1, 1, px4_custom_mode(4, 5)))  # AUTO.RTL
    assert ack_of(sim, gcs, M.MAVLINK_MSG_ID_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    assert v.mode.name == "AUTO.RTL"
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4)  # AUTO.MISSION without a mission
    assert ack_of(sim, gcs, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_FAILED


def test_ugv_drives_its_mission_and_reports_every_item() -> None:
    sim, gcs, v = one("ugv")
    pts = route_points(sim, 5, step=5)
    items = [item_int(sim, i, *p) for i, p in enumerate(pts)]  # item 0: ArduPilot's home slot
    assert upload(sim, gcs, items).type == M.MAV_MISSION_ACCEPTED
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack_of(sim, gcs, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
    gcs.command(M.MAV_CMD_MISSION_START)
    assert ack_of(sim, gcs, M.MAV_CMD_MISSION_START).result == M.MAV_RESULT_ACCEPTED
    done = run_until(
        sim, gcs, lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 4, timeout_s=300
    )
    assert done is not None
    reached = [m.seq for m in of_type(gcs.inbox, "MISSION_ITEM_REACHED")]
    assert reached == [1, 2, 3, 4]  # ArduPilot: item 0 is home, never flown
    s = v.autopilot.state
    assert math.hypot(s.x_m - pts[4][0], s.y_m - pts[4][1]) < 0.02  # exactly, but for degE7
    assert not s.blocked
    cur = collect(sim, gcs, 1.5)
    mc = of_type(cur, "MISSION_CURRENT")[-1]
    assert (mc.total, mc.mission_state) == (4, M.MISSION_STATE_COMPLETE)
    assert of_type(cur, "GLOBAL_POSITION_INT")[-1].vx == 0


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_a_mission_uploaded_in_flight_is_taken_without_a_jolt(autopilot: str) -> None:
    sim, gcs, v = one("ugv", autopilot)
    pts = route_points(sim, 8, step=4)
    items = [item_int(sim, i, *p) for i, p in enumerate(pts[:5])]
    assert upload(sim, gcs, items).type == M.MAV_MISSION_ACCEPTED
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.command(M.MAV_CMD_MISSION_START)
    assert run_until(
        sim, gcs, lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 2, timeout_s=120
    )
    assert v.autopilot.seq == 3
    # a replanned route: items 0..3 kept, new ones after; PX4 learns the current one from the
    # item flagged current = 1
    new = [item_int(sim, i, *p) for i, p in enumerate(pts[:4] + pts[5:8])]
    new[3].current = 1 if autopilot == "px4" else 0
    speeds = []
    gcs.send(M.MAVLink_mission_count_message(1, 1, len(new), 0))
    acked = False
    for _ in range(int(5.0 / sim.dt)):
        sim.step()
        speeds.append(v.autopilot.state.speed_m_s)
        for m in gcs.recv():
            if m.get_type() == "MISSION_REQUEST_INT":
                gcs.send(new[m.seq])
            acked = acked or m.get_type() == "MISSION_ACK"
        assert v.autopilot.seq == 3  # never back to the first item
    assert acked and min(speeds) > 0  # it never stopped
    assert run_until(
        sim, gcs, lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 6, timeout_s=200
    )
    s = v.autopilot.state
    assert math.hypot(s.x_m - pts[7][0], s.y_m - pts[7][1]) < 0.02


def test_fixed_wing_turns_at_its_radius_and_passes_its_waypoints() -> None:
    sim, gcs, v = one("fixed_wing", "px4")
    hx, hy = v.home.x_m, v.home.y_m
    pts = [(hx + 800, hy), (hx + 800, hy + 800), (hx, hy + 800), (hx, hy)]
    items = [item_int(sim, i, x, y, 120.0) for i, (x, y) in enumerate(pts)]
    assert upload(sim, gcs, items).type == M.MAV_MISSION_ACCEPTED
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4)
    assert ack_of(sim, gcs, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    xy, yaw = [], []
    for _ in range(int(300 / sim.dt)):
        sim.step()
        gcs.recv()
        s = v.autopilot.state
        xy.append((s.x_m, s.y_m))
        yaw.append(s.yaw_rad)
        if v.autopilot.mission_done:
            break
    assert [m.seq for m in of_type(gcs.inbox, "MISSION_ITEM_REACHED")] == [0, 1, 2, 3]
    rate = np.abs(np.angle(np.exp(1j * np.diff(yaw)))) / sim.dt
    speed = v.autopilot.settings.cruise_m_s
    assert rate.max() <= speed / 150.0 * 1.0001  # never tighter than the 150 m radius
    assert v.autopilot.state.alt_m == pytest.approx(120.0)
    att = of_type(gcs.inbox, "ATTITUDE")
    assert max(abs(a.roll) for a in att) == pytest.approx(
        math.atan(30 * 30 / 150 / 9.80665), rel=1e-3
    )


def test_copter_guided_takeoff_reposition_and_land_ardupilot() -> None:
    sim, gcs, v = one("multicopter")
    ask_for_streams(sim, gcs)
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4)  # GUIDED
    ack_of(sim, gcs, M.MAV_CMD_DO_SET_MODE)
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack_of(sim, gcs, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
    x, y = v.home.x_m + 100, v.home.y_m + 50
    lat, lon = sim.world.grid.world_to_latlon(x, y)
    gcs.command_int(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, x=int(lat * 1e7), y=int(lon * 1e7), z=30)
    assert ack_of(sim, gcs, M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_FAILED  # not flying
    gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20)
    assert ack_of(sim, gcs, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED
    collect(sim, gcs, 10.0)
    assert v.autopilot.state.alt_m == pytest.approx(20.0)
    ess = of_type(gcs.inbox, "EXTENDED_SYS_STATE")[-1]
    assert ess.landed_state == M.MAV_LANDED_STATE_IN_AIR
    gcs.command_int(
        M.MAV_CMD_DO_REPOSITION,
        -1,
        0,
        0,
        0,
        x=round(float(lat) * 1e7),
        y=round(float(lon) * 1e7),
        z=30,
    )
    assert ack_of(sim, gcs, M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_ACCEPTED
    collect(sim, gcs, 25.0)
    s = v.autopilot.state
    assert math.hypot(s.x_m - x, s.y_m - y) < 0.05 and s.alt_m == pytest.approx(30.0)
    # SET_POSITION_TARGET_GLOBAL_INT moves it on in GUIDED
    lat2, lon2 = sim.world.grid.world_to_latlon(x - 60, y)
    gcs.send(
        M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
            round(float(lat2) * 1e7), round(float(lon2) * 1e7), 25.0, 0, 0, 0, 0, 0, 0, 0, 0,
        )
    )  # fmt: skip
    collect(sim, gcs, 15.0)
    s = v.autopilot.state
    assert math.hypot(s.x_m - (x - 60), s.y_m - y) < 0.05 and s.alt_m == pytest.approx(25.0)
    gcs.command(M.MAV_CMD_NAV_LAND)
    assert ack_of(sim, gcs, M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
    collect(sim, gcs, 15.0)
    assert v.autopilot.landed and not v.autopilot.armed  # lands, then disarms
    assert "Landed" in [m.text for m in of_type(gcs.inbox, "STATUSTEXT")]


def test_ardupilot_copter_needs_a_takeoff_item_to_start_auto_from_the_ground() -> None:
    sim, gcs, _v = one("multicopter")
    pts = route_points(sim, 3)
    home = item_int(sim, 0, *pts[0])
    wp = item_int(sim, 1, *pts[1], 30.0)
    assert upload(sim, gcs, [home, wp]).type == M.MAV_MISSION_ACCEPTED
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4)
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 3)
    collect(sim, gcs, 0.1)
    acks = [m.result for m in of_type(gcs.inbox, ACK) if m.command == M.MAV_CMD_DO_SET_MODE]
    assert acks == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED]
    assert any("Missing Takeoff" in m.text for m in of_type(gcs.inbox, "STATUSTEXT"))
    takeoff = item_int(sim, 1, 0, 0, 25.0, command=M.MAV_CMD_NAV_TAKEOFF)
    takeoff.x = takeoff.y = 0
    wp.seq = 2
    assert upload(sim, gcs, [home, takeoff, wp]).type == M.MAV_MISSION_ACCEPTED
    gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 3)
    assert ack_of(sim, gcs, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    assert run_until(
        sim, gcs, lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 2, timeout_s=60
    )


def test_parameters_list_read_set() -> None:
    sim, gcs, v = one("ugv")
    gcs.send(M.MAVLink_param_request_list_message(1, 1))
    msgs = collect(sim, gcs, 0.1)
    values = {m.param_id: m for m in of_type(msgs, "PARAM_VALUE")}
    assert {"SYSID_THISMAV", "CRUISE_SPEED", "FS_GCS_ENABLE", "WP_RADIUS"} <= set(values)
    assert all(m.param_count == len(values) for m in values.values())
    assert sorted(m.param_index for m in values.values()) == list(range(len(values)))
    assert values["CRUISE_SPEED"].param_value == 10.0
    gcs.send(M.MAVLink_param_set_message(1, 1, b"CRUISE_SPEED", 4.0, 9))
    pv = run_until(sim, gcs, lambda m: m.get_type() == "PARAM_VALUE")
    assert (pv.param_id, pv.param_value) == ("CRUISE_SPEED", 4.0)
    assert v.autopilot.settings.cruise_m_s == 4.0
    for bad in (math.nan, math.inf, -3.0):
        gcs.send(M.MAVLink_param_set_message(1, 1, b"CRUISE_SPEED", bad, 9))
        pv = run_until(sim, gcs, lambda m: m.get_type() == "PARAM_VALUE")
        assert pv.param_value == 4.0  # refused: the current value is sent back
    gcs.send(M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    gcs.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    gcs.send(M.MAVLink_param_request_read_message(1, 1, b"", 999))
    assert not of_type(collect(sim, gcs, 0.2), "PARAM_VALUE")
    assert v.counters["param_unknown"] == 3 and v.counters["param_rejected"] == 3
    gcs.send(M.MAVLink_param_request_read_message(1, 1, b"", values["WP_RADIUS"].param_index))
    assert run_until(sim, gcs, lambda m: m.get_type() == "PARAM_VALUE").param_id == "WP_RADIUS"


def test_px4_integer_parameters_are_sent_bytewise() -> None:
    sim, gcs, v = one("fixed_wing", "px4")
    gcs.send(M.MAVLink_param_request_read_message(1, 1, b"NAV_DLL_ACT", -1))
    pv = run_until(sim, gcs, lambda m: m.get_type() == "PARAM_VALUE")
    assert pv.param_type == 6 and struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 0
    wire = struct.unpack("<f", struct.pack("<i", 2))[0]
    gcs.send(M.MAVLink_param_set_message(1, 1, b"NAV_DLL_ACT", wire, 6))
    pv = run_until(sim, gcs, lambda m: m.get_type() == "PARAM_VALUE")
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 2
    assert v.params["NAV_DLL_ACT"] == 2


@pytest.mark.parametrize(
    ("kind", "autopilot", "enable", "expect"),
    [
        ("ugv", "ardupilot", ("FS_GCS_ENABLE", 1.0), "HOLD"),
        ("multicopter", "ardupilot", ("FS_GCS_ENABLE", 1.0), "RTL"),
        ("fixed_wing", "ardupilot", ("FS_GCS_ENABL", 1.0), "RTL"),
        ("fixed_wing", "px4", ("NAV_DLL_ACT", 2.0), "AUTO.RTL"),
    ],
)
def test_gcs_heartbeat_failsafe(kind, autopilot, enable, expect) -> None:
    sim, gcs, v = one(kind, autopilot)
    name, value = enable
    if autopilot == "px4":
        value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
    gcs.send(
        M.MAVLink_param_set_message(1, 1, name.encode(), value, 6 if autopilot == "px4" else 2)
    )
    gcs.command(
        M.MAV_CMD_DO_SET_MODE,
        *((1, 4, 3) if autopilot == "px4" else (1, 4 if kind == "multicopter" else 15)),
    )
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    if kind != "ugv":
        if autopilot == "px4":
            gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan)
        else:
            gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 40)
    for _ in range(10):  # heartbeats for 10 s, then silence
        collect(sim, gcs, 1.0)
        gcs.heartbeat()
    mode_before = v.mode.name
    assert not v.failsafe and v.autopilot.armed
    collect(sim, gcs, 4.9)
    assert not v.failsafe and v.mode.name == mode_before
    collect(sim, gcs, 0.2)
    assert v.failsafe and v.mode.name == expect
    hb = run_until(sim, gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
    assert hb.system_status == M.MAV_STATE_CRITICAL
    gcs.heartbeat()
    collect(sim, gcs, 0.1)
    assert not v.failsafe and v.mode.name == expect  # cleared; the mode stays


def test_failsafe_is_off_by_default_and_ignores_other_gcs_ids_on_ardupilot() -> None:
    sim, gcs, v = one("ugv")
    other = LockstepGcs(gcs.transport, sysid=200)
    gcs.send(M.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 1.0, 2))
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    other.heartbeat()  # sysid 200 is not SYSID_MYGCS (255): never counted
    collect(sim, gcs, 10.0)
    assert not v.failsafe and v.last_gcs_heartbeat_s is None


def test_reboot_restarts_the_clock_and_keeps_the_mission() -> None:
    sim, gcs, v = one("ugv")
    pts = route_points(sim, 3)
    upload(sim, gcs, [item_int(sim, i, *p) for i, p in enumerate(pts)])
    gcs.send(M.MAVLink_param_set_message(1, 1, b"SYSID_THISMAV", 9.0, 4))
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    collect(sim, gcs, 3.0)
    gcs.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    ack = ack_of(sim, gcs, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)
    assert ack.result == M.MAV_RESULT_FAILED  # armed
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    gcs.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert ack_of(sim, gcs, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN).result == M.MAV_RESULT_ACCEPTED
    assert not collect(sim, gcs, 1.9)  # silent while it reboots
    msgs = collect(sim, gcs, 1.0)
    gpi = of_type(msgs, "GLOBAL_POSITION_INT")
    assert gpi and gpi[0].time_boot_ms < 100 and gpi[0].get_srcSystem() == 9  # new id
    assert "Initialising (simulated reboot)" in [m.text for m in of_type(msgs, "STATUSTEXT")]
    gcs.send(M.MAVLink_mission_request_list_message(9, 1, 0))
    assert run_until(sim, gcs, lambda m: m.get_type() == "MISSION_COUNT").count == 3
    assert v.counters["reboots"] == 1


def test_payload_reports_footprints_rates_and_detections_over_a_threat() -> None:
    sim, gcs, v = one("fixed_wing")
    threat = sim.world.truth.threats[0]
    ap = v.autopilot
    ap.state = type(ap.state)(threat.x_m + 50.0, threat.y_m, 0.0, 120.0, 30.0)
    ap.landed = False
    ap.armed = True
    msgs = collect(sim, gcs, 2.95)
    fps = of_type(msgs, "OUTRIDER_FOOTPRINT", compid=M.MAV_COMP_ID_ONBOARD_COMPUTER)
    assert [f.footprint_seq for f in fps] == [1, 2, 3]  # at once, then 1 Hz
    dets = of_type(msgs, "OUTRIDER_THREAT_DETECTION", compid=M.MAV_COMP_ID_ONBOARD_COMPUTER)
    seen = {d.threat_id for d in dets}
    assert threat.threat_id in seen
    d = next(d for d in dets if d.threat_id == threat.threat_id)
    lat, lon = sim.world.grid.world_to_latlon(threat.x_m, threat.y_m)
    assert (d.lat, d.lon) == (round(float(lat) * 1e7), round(float(lon) * 1e7))
    assert d.radius == pytest.approx(threat.radius_m) and d.multiplier == pytest.approx(
        threat.multiplier
    )
    assert d.confidence == 1.0
    f = fps[0]
    assert f.radius == 200.0 and f.n_detections == len(
        [x for x in dets if x.time_boot_ms == f.time_boot_ms]
    )
    chunks = [
        m for m in of_type(msgs, "OUTRIDER_FOOTPRINT_RATES") if m.footprint_seq == f.footprint_seq
    ]
    assert len(chunks) == f.rate_chunks > 0
    c0 = chunks[0]
    window = np.concatenate(
        [np.array(c.values[: c.count]) for c in sorted(chunks, key=lambda c: c.chunk)]
    )
    window = window.reshape(c0.rows, c0.cols)
    truth = sim.world.truth.base_log_rate[c0.row0 : c0.row0 + c0.rows, c0.col0 : c0.col0 + c0.cols]
    seen_cells = window != 32767
    assert seen_cells.sum() > 1000
    assert np.allclose(window[seen_cells] / 1000.0, truth[seen_cells], atol=5.1e-4)
    assert f.mean_log_rate == pytest.approx(float(truth[seen_cells].mean()), abs=1e-6)


def test_payload_stays_quiet_on_the_ground_and_answers_commands_unsupported() -> None:
    sim, gcs, _v = one("fixed_wing")
    msgs = collect(sim, gcs, 3.0)
    assert not of_type(msgs, "OUTRIDER_FOOTPRINT")
    gcs.send(
        M.MAVLink_command_long_message(
            1, M.MAV_COMP_ID_ONBOARD_COMPUTER, 2000, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    ack = run_until(sim, gcs, lambda m: m.get_type() == ACK)
    assert (
        ack.get_srcComponent() == M.MAV_COMP_ID_ONBOARD_COMPUTER
        and ack.result == M.MAV_RESULT_UNSUPPORTED
    )


def test_same_seed_same_flight() -> None:
    def fly() -> list[tuple[int, int, int]]:
        sim, gcs, v = one("fixed_wing", "px4")
        hx, hy = v.home.x_m, v.home.y_m
        upload(sim, gcs, [item_int(sim, 0, hx + 600, hy + 300, 80.0)])
        gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4)
        return [
            (m.time_boot_ms, m.lat, m.lon)
            for m in of_type(collect(sim, gcs, 30.0), "GLOBAL_POSITION_INT")
        ]

    assert fly() == fly()


@pytest.mark.parametrize(("autopilot", "after"), [("ardupilot", "RTL"), ("px4", None)])
def test_a_plane_whose_mission_runs_out(autopilot: str, after: str | None) -> None:
    """ArduPilot Plane returns to launch when its AUTO mission ends (ArduPlane's
    exit_mission_callback; seen on SITL: planes whose GCS died were in RTL once their plans ran
    out); PX4 stays in its mission mode, loitering at the end."""
    sim, gcs, v = one("fixed_wing", autopilot)
    for _ in range(int(120 / sim.dt)):  # ArduPilot changes mode once its EKF is ready
        if v.ready(sim.t):
            break
        sim.step()
        gcs.recv()
    ap = v.autopilot
    ap.state = type(ap.state)(v.home.x_m, v.home.y_m, 0.0, 120.0, 30.0)
    ap.landed, ap.armed = False, True
    hx, hy = v.home.x_m, v.home.y_m
    pts = [(hx, hy), (hx + 900, hy)] if autopilot == "ardupilot" else [(hx + 900, hy)]
    items = [item_int(sim, i, x, y, 120.0) for i, (x, y) in enumerate(pts)]  # AP: 0 is home
    assert upload(sim, gcs, items).type == M.MAV_MISSION_ACCEPTED
    auto = (1, 10, 0) if autopilot == "ardupilot" else (1, 4, 4)
    gcs.command(M.MAV_CMD_DO_SET_MODE, *auto)
    assert ack_of(sim, gcs, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    mode_before = v.mode.name
    for _ in range(int(200 / sim.dt)):
        sim.step()
        gcs.recv()
        if ap.mission_done:
            break
    assert ap.mission_done
    collect(sim, gcs, 2.0)
    texts = [t.text for t in of_type(gcs.inbox, "STATUSTEXT")]
    if after is None:
        assert v.mode.name == mode_before
        assert not any("changing mode to RTL" in t for t in texts)
    else:
        assert v.mode.name == after
        assert "Mission complete, changing mode to RTL" in texts
        hb = of_type(gcs.inbox, "HEARTBEAT", compid=M.MAV_COMP_ID_AUTOPILOT1)
        assert hb[-1].custom_mode == 11  # Plane's RTL
