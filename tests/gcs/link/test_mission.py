"""The mission protocol, commands and start sequences of the GCS link against the bundled
simulator over real sockets (ArduPilot and PX4 flavours)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import WallClock
from gcs.link import CommandFailed, LinkTiming, MissionItem, MissionTransferFailed
from gcs.link.errors import ConditionTimeout
from gcs.link.events import MissionItemReachedEvent
from gcs.link.stored import first_mismatch
from tests.support.link_sim import (
    SimVehicle,
    fleet_for,
    line_mission,
    poll,
    road_mission,
    running_sim,
)


def _same(back: list[MissionItem], sent: list[MissionItem], v: Any) -> bool:
    """``back`` is what ``v``'s autopilot keeps of ``sent`` (ArduPilot: its stored form)."""
    return first_mismatch(sent, back, v.autopilot, v.kind) is None


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_upload_download_clear_round_trip(autopilot: str) -> None:
    with (
        running_sim(SimVehicle("fixed_wing", autopilot, 1), speedup=10.0) as sim,
        fleet_for(sim) as fleet,
    ):
        v = fleet.vehicle(1)
        st = v.wait_until(lambda s: s.latitude_deg is not None, timeout_s=5.0)
        items = [MissionItem.takeoff(40.0), *line_mission(st.latitude_deg, st.longitude_deg, 99)]
        items[5] = MissionItem.change_speed(18.0)
        report = v.upload_mission(items)
        assert report.verified and report.result == "MAV_MISSION_ACCEPTED"
        assert _same(v.download_mission(), items, v)
        stored = sim.vehicles[0].missions.store.lists[0]
        if autopilot == "ardupilot":  # home lives at seq 0, the caller never sees it
            assert len(stored) == 101 and stored[0].command == mavlink.MAV_CMD_NAV_WAYPOINT
        else:
            assert len(stored) == 100
        assert v.state().mission_count == 100
        v.clear_mission()
        assert v.download_mission() == []
        assert v.mission_items == ()


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_uploads_under_20_percent_loss_read_back_identical(autopilot: str) -> None:
    """The simulator drops 20% of the frames in each direction; 100 items go up and come
    back as stored (how fast is `outrider bench mavlink`'s business, not this test's), and
    commands get through by their re-sends.

    A command attempt needs the command and its ACK through: 0.8^2 = 0.64. The default 5
    re-sends leave a command failing 0.36^6 = 0.2 % of the time (a user's call fails, as with
    any GCS on such a link: QGC and MAVSDK re-send fewer times); three of them failed a CI run
    once. The test re-sends 12 times (0.36^13 = 2e-6 a command); without re-sends three
    commands would all get through 0.64^3 = 26 % of the time, so a broken re-send still fails
    it."""
    timing = LinkTiming(command_retries=12)
    with (
        running_sim(SimVehicle("ugv", autopilot, 1), speedup=10.0) as sim,
        fleet_for(sim, timing=timing) as fleet,
    ):
        v = fleet.vehicle(1)
        st = v.wait_until(lambda s: s.latitude_deg is not None, timeout_s=5.0)
        items = line_mission(st.latitude_deg, st.longitude_deg, 100, step_m=5.0, alt_m=0.0)
        sv = sim.vehicles[0]
        sv.faults.set(loss=0.2)
        report = v.upload_mission(items)
        assert report.verified
        assert report.retransmissions > 0
        assert _same(v.download_mission(), items, v)
        # commands get through the same loss by their re-sends
        results = [v.hold() for _ in range(3)]
        assert all(r.accepted for r in results)
        assert sv.counters["rx_fault_dropped"] > 20 and sv.counters["tx_fault_dropped"] > 20
        sv.faults.set(loss=0.0)


def test_rejected_uploads_name_the_vehicles_reason() -> None:
    with (
        running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=10.0) as sim,
        fleet_for(sim, names=["ugv"]) as fleet,
    ):
        v = fleet.vehicle("ugv")
        st = v.wait_until(lambda s: s.latitude_deg is not None, timeout_s=5.0)
        good = line_mission(st.latitude_deg, st.longitude_deg, 3, alt_m=0.0)
        v.upload_mission(good)
        bogus = MissionItem(31337, mavlink.MAV_FRAME_MISSION)  # no such MAV_CMD
        with pytest.raises(MissionTransferFailed, match="ugv: mission upload failed: "
                           "MAV_MISSION_UNSUPPORTED") as exc:  # fmt: skip
            v.upload_mission([*good, bogus])
        assert exc.value.result == "MAV_MISSION_UNSUPPORTED"
        too_many = [good[0]] * 10_001
        with pytest.raises(MissionTransferFailed, match="MAV_MISSION_NO_SPACE"):
            v.upload_mission(too_many, verify=False)
        assert _same(v.download_mission(), good, v)  # a rejected upload changes nothing


def test_commands_are_acknowledged_or_fail_with_the_result() -> None:
    with (
        running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=10.0) as sim,
        fleet_for(sim, names=["ugv"]) as fleet,
    ):
        v = fleet.vehicle("ugv")
        with pytest.raises(CommandFailed, match="ugv: MAV_CMD_NAV_TAKEOFF failed: "
                           "MAV_RESULT_UNSUPPORTED") as exc:  # fmt: skip
            v.takeoff(10.0)
        assert exc.value.result == "MAV_RESULT_UNSUPPORTED"
        v.set_mode("HOLD")
        assert v.wait_until(lambda s: s.mode == "HOLD", timeout_s=3.0).mode == "HOLD"
        with pytest.raises(CommandFailed, match="MAV_RESULT_"):
            v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (7.0,))  # nonsense param
        res = v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (7.0,), check=False)
        assert res.result_name == "MAV_RESULT_DENIED" and res.attempts == 1
        assert v.rtt.samples > 0 and v.rtt.srtt_s is not None and v.rtt.srtt_s > 0


CASES = [
    ("ugv", "ardupilot"), ("fixed_wing", "ardupilot"), ("multicopter", "ardupilot"),
    ("ugv", "px4"), ("fixed_wing", "px4"), ("multicopter", "px4"),
]  # fmt: skip


@pytest.mark.parametrize(("kind", "autopilot"), CASES)
def test_start_sequences_fly_the_mission_to_its_end(kind: str, autopilot: str) -> None:
    """Upload, arm / take off / start the way each autopilot and type needs, and see every
    item reached (about 1-2 s wall each at 40x)."""
    with (
        running_sim(SimVehicle(kind, autopilot, 1), speedup=40.0) as sim,
        fleet_for(sim) as fleet,
    ):
        v = fleet.vehicle(1)
        st = v.wait_until(lambda s: None not in (s.latitude_deg, s.home_altitude_amsl_m),
                          timeout_s=5.0)  # fmt: skip
        step = 400.0 if kind == "fixed_wing" else 60.0
        alt = 40.0
        if kind == "ugv":
            items = road_mission(3, every=6)  # along the road (other ground may be impassable)
        else:
            items = line_mission(st.latitude_deg, st.longitude_deg, 3, step_m=step, alt_m=alt,
                                 bearing_deg=45.0)  # fmt: skip
        fleet.events()
        report = v.fly_mission(items)
        last = len(report.items) - 1
        reached: list[int] = []

        def done() -> bool:
            reached.extend(
                e.index for e in fleet.events() if isinstance(e, MissionItemReachedEvent)
            )
            return last in reached

        assert poll(done, timeout_s=20.0), (reached, v.state())
        st = v.state()
        assert st.armed or kind == "fixed_wing"  # a plane may land and disarm at the end
        assert sorted(set(reached))[-3:] == [last - 2, last - 1, last]


def test_retargeting_a_moving_vehicle_keeps_it_going() -> None:
    """A UGV drives its mission along the road; mid-way the route is replanned (the rest of the
    road, sampled differently). It never stops, and keeps heading for the waypoint it was
    driving to until it gets there; the new route then takes over."""
    with (
        running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=20.0) as sim,
        fleet_for(sim, names=["ugv"]) as fleet,
    ):
        v = fleet.vehicle("ugv")
        v.wait_until(lambda s: s.latitude_deg is not None, timeout_s=5.0)
        first = road_mission(8, every=8)
        v.fly_mission(first)
        st = v.wait_until(
            lambda s: (s.mission_index or 0) >= 2 and (s.ground_speed_m_s or 0) > 1.0,
            timeout_s=120.0,
        )
        cruise = st.ground_speed_m_s
        current = st.mission_index
        target = first[current]
        rest = road_mission(40, every=5)[(current + 1) * 8 // 5 + 1 :][:6]
        samples: list[tuple[float, float, float, float, int | None]] = []
        wall = WallClock()

        def record(duration_s: float) -> None:
            t0 = wall.now()
            while wall.now() - t0 < duration_s:
                s = v.state()
                sample = (s.latitude_deg or 0.0, s.longitude_deg or 0.0,
                          s.velocity_north_m_s or 0.0, s.velocity_east_m_s or 0.0,
                          s.mission_index)  # fmt: skip
                # a new telemetry message, not the same one read twice (a loaded machine
                # may poll faster than the vehicle reports)
                if not samples or sample != samples[-1]:
                    samples.append(sample)
                poll(lambda: False, timeout_s=0.005)

        record(0.1)
        report = v.retarget(rest)
        record(0.2)
        assert v.mission_items is not None and len(v.mission_items) == current + 1 + len(rest)
        assert report.verified
        speeds = [math.hypot(vn, ve) for _, _, vn, ve, _ in samples]
        assert min(speeds) > 0.5 * cruise, (min(speeds), cruise)
        coslat = math.cos(math.radians(target.latitude_deg))
        away = []
        for lat, lon, vn, ve, index in samples:
            if index is not None and index > current:
                break  # reached it: the new route's next waypoint takes over
            dn = target.latitude_deg - lat
            de = (target.longitude_deg - lon) * coslat
            away.append(vn * dn + ve * de <= 0)
        # a jolt is a sustained turn; the UGV model's heading may flicker for a single tick
        # where a straight leg grazes an impassable cell (seen without any retarget too)
        assert not any(a and b for a, b in itertools.pairwise(away)), away
        assert sum(away) <= 0.05 * len(away) + 1, away
        v.wait_until(lambda s: (s.mission_index or 0) > current + 1, timeout_s=120.0)


def test_guided_commands_move_the_vehicle() -> None:
    with (
        running_sim(SimVehicle("multicopter", "ardupilot", 1), speedup=20.0) as sim,
        fleet_for(sim) as fleet,
    ):
        v = fleet.vehicle(1)
        st = v.wait_until(lambda s: s.latitude_deg is not None, timeout_s=5.0)
        v.set_mode("GUIDED")
        v.arm()
        v.takeoff(30.0)
        v.wait_until(lambda s: (s.relative_altitude_m or 0) > 25.0, timeout_s=20.0)
        lat, lon = st.latitude_deg + 0.0005, st.longitude_deg
        v.reposition(lat, lon, 30.0)
        v.wait_until(lambda s: abs((s.latitude_deg or 0) - lat) < 2e-5, timeout_s=20.0)
        lat2 = lat + 0.0005
        v.set_position_target(lat2, lon, 35.0)
        v.wait_until(
            lambda s: (
                abs((s.latitude_deg or 0) - lat2) < 2e-5
                and abs((s.relative_altitude_m or 0) - 35.0) < 1.0
            ),
            timeout_s=20.0,
        )
        assert v.state().mode == "GUIDED"
        v.return_to_launch()
        assert v.wait_until(lambda s: s.mode == "RTL", timeout_s=3.0).mode == "RTL"


# ---- start sequences that wait for the autopilot and retry what it refused ----------------


def test_a_cold_vehicle_is_waited_for_and_a_refused_arm_is_retried() -> None:
    """Started at boot, as a user starts SITL and the GCS together: no position (lat = lon =
    0), no GPS fix, pre-arm checks failing for 30 s of simulated time; then arming is refused
    twice ("Gyros inconsistent"). fly_mission waits, retries, and the rover drives."""
    spec = replace(SimVehicle("ugv", "ardupilot", 1), ready_after_s=30.0)
    with running_sim(spec, speedup=20.0) as sim, fleet_for(sim, names=["ugv"]) as fleet:
        sv = sim.vehicles[0]
        sv.refuse_arm = ["Arm: Gyros inconsistent"] * 2
        v = fleet.vehicle("ugv")
        assert poll(lambda: v.state().prearm_ok is False, timeout_s=10.0)
        st = v.state()
        assert st.latitude_deg is None and st.gps_fix_type == mavlink.GPS_FIX_TYPE_NO_FIX
        assert "pre-arm checks failing" in v.not_ready()
        road = road_mission(3, every=6)
        v.fly_mission(road)
        st = v.wait_until(lambda s: s.armed and s.mode == "AUTO", timeout_s=10.0)
        assert st.armed and not v.not_ready()
        assert sv.refuse_arm == []
        texts = [t.text for t in v.status_texts()]
        assert texts.count("Arm: Gyros inconsistent") == 2 and "EKF3 IMU0 is using GPS" in texts
        # ArduPilot's own messages (MEMINFO, AHRS2, EKF_STATUS_REPORT) are counted, not lost
        rx = fleet.rx_totals()
        assert rx.not_decoded > 0 and rx.unknown_msgid == 0 and rx.lost == 0, rx


def test_an_arm_refused_for_good_fails_with_the_vehicles_reason() -> None:
    with running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=20.0) as sim:
        with fleet_for(sim, names=["ugv"]) as fleet:
            sim.vehicles[0].refuse_arm = ["Arm: Gyros inconsistent"] * 1000
            v = fleet.vehicle("ugv")
            v.wait_ready(timeout_s=30.0)
            said = r"MAV_RESULT_FAILED \(\d+ tries over \d+ s; vehicle said: \"Arm: Gyros"
            with pytest.raises(CommandFailed, match=said) as exc:
                v.fly_mission(road_mission(3, every=6), timeout_s=20.0)
            assert exc.value.result == "MAV_RESULT_FAILED"
            assert not v.state().armed


def test_waiting_for_a_vehicle_that_never_gets_ready_says_what_is_missing() -> None:
    spec = replace(SimVehicle("ugv", "ardupilot", 1), ready_after_s=1e6)
    with running_sim(spec, speedup=20.0) as sim, fleet_for(sim, names=["ugv"]) as fleet:
        v = fleet.vehicle("ugv")
        with pytest.raises(ConditionTimeout, match="ugv: not ready to start within 10 s: "
                           "no position yet; no home position yet; GPS fix type 1 "
                           r"\(3D fix needed\); pre-arm checks failing"):  # fmt: skip
            v.wait_ready(timeout_s=10.0)


@contextmanager
def rover_driving_auto() -> Iterator[tuple[Any, Any, Any, list[MissionItem]]]:
    """A simulated ArduPilot Rover flown by the GCS, armed in AUTO on a 12-item road mission:
    (simulator, GCS vehicle, simulated vehicle, the mission)."""
    with (
        running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=20.0) as sim,
        fleet_for(sim, names=["ugv"]) as fleet,
    ):
        v = fleet.vehicle("ugv")
        road = road_mission(12, every=3)
        v.fly_mission(road)
        v.wait_until(lambda s: s.mode == "AUTO" and s.armed, timeout_s=30.0)
        yield sim, v, sim.vehicles[0], road


def test_a_route_update_to_a_driving_rover_restarts_its_command_once() -> None:
    """The scenario of tests/gcs/test_sitl_gcs.py on the bundled simulator, which behaves as
    ArduPilot did there: a Rover in AUTO restarts its command once per item the mission
    protocol writes, and once per MAVLink FTP mission.dat, which the GCS uses for it."""
    with rover_driving_auto() as (_sim, v, sv, road):
        before = sv.counters["mission_restarts"]
        assert before == 0  # the start's upload ran before AUTO
        writes = v.ftp_writes
        bent = road[:4] + list(reversed(road[4:]))
        report = v.upload_mission(bent)
        assert report.verified and v.ftp_writes == writes + 1
        assert sv.ftp is not None and sv.ftp.uploads == 1
        assert sv.counters["mission_restarts"] == 1
        shorter = bent[:-3]  # padded on the vehicle with copies of its last item
        v.upload_mission(shorter)
        assert v.mission_items == tuple(shorter) and sv.counters["mission_restarts"] == 2
        assert len(sv.missions.store.lists[0]) == 1 + len(bent)
        v.upload_mission(bent, method="mission")
        assert sv.counters["mission_restarts"] == 2 + len(bent)
        texts = [t.text for t in v.status_texts()]
        assert texts.count("Auto mission changed, restarted command") >= 3


def test_a_mission_file_the_rover_does_not_take_goes_by_the_mission_protocol_once() -> None:
    """ArduPilot ACKs the close of a mission.dat it could not take and keeps its list (checked
    on SITL, docs/ardupilot_sitl.md): the GCS's read-back sees the old list and the mission
    protocol goes instead, which says why (NO_SPACE); the next update is a file again."""
    with rover_driving_auto() as (sim, v, sv, road):
        sim.call(lambda: sv.missions.capacity.__setitem__(0, len(road) + 2))
        longer = road + road[-3:]  # more than the vehicle now holds
        writes = v.ftp_writes
        with pytest.raises(MissionTransferFailed, match="MAV_MISSION_NO_SPACE"):
            v.upload_mission(longer)
        assert sv.ftp is not None and sv.ftp.rejected == 1 and v.ftp_writes == writes + 1
        assert len(sv.missions.store.lists[0]) == 1 + len(road)  # as it was
        bent = road[:4] + list(reversed(road[4:]))
        report = v.upload_mission(bent)
        assert report.verified and v.ftp_writes == writes + 2 and sv.ftp.uploads == 1
