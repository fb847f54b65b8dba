"""MavlinkFleet against the bundled simulator over real sockets: discovery, the registry,
heartbeats, link loss and recovery, collisions, hostile peers."""

from __future__ import annotations

import os
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import WallClock
from gcs.link import (
    Autopilot,
    FleetConfig,
    LinkLostEvent,
    LinkRecoveredEvent,
    MavlinkFleet,
    SysidCollision,
    VehicleKind,
    VehicleSpec,
)
from gcs.link.events import VehicleRebooted
from gcs.link.messages import Footprint
from tests.support.link_sim import SimVehicle, fleet_for, line_mission, poll, running_sim

KINDS = {"ugv": VehicleKind.ROVER, "fixed_wing": VehicleKind.PLANE,
         "multicopter": VehicleKind.COPTER}  # fmt: skip


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_every_autopilot_and_type_is_recognised_and_probed() -> None:
    vehicles = [
        SimVehicle(kind, autopilot, sysid, "tcp:127.0.0.1:0")
        for sysid, (kind, autopilot) in enumerate(
            [(k, a) for a in ("ardupilot", "px4") for k in KINDS], start=1
        )
    ]
    with running_sim(*vehicles, speedup=10.0) as sim, fleet_for(sim) as fleet:
        for sv in sim.vehicles:
            v = fleet.vehicle(sv.sysid)
            assert v.kind is KINDS[sv.kind]
            assert v.autopilot is Autopilot(sv.flavour)
            st = v.wait_until(
                lambda s: None not in (s.capabilities, s.home_latitude_deg, s.latitude_deg),
                timeout_s=10.0,
                what="probe",
            )
            assert st.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            assert st.mode in v.modes.numbers  # a mode of this autopilot's own table
            assert st.mode == sv.mode.name.replace("AUTO_", "AUTO.") or st.mode == sv.mode.name
            assert st.latitude_deg == pytest.approx(st.home_latitude_deg, abs=1e-3)
        # the GCS heartbeat keeps reaching every vehicle (1 Hz of simulated time): a newer
        # one arrives at each (how soon is the scheduler's business on a loaded machine)
        assert all(sv.last_gcs_heartbeat_s is not None for sv in sim.vehicles)
        seen = [sv.last_gcs_heartbeat_s for sv in sim.vehicles]
        assert poll(
            lambda: all(
                (sv.last_gcs_heartbeat_s or 0.0) > h
                for sv, h in zip(sim.vehicles, seen, strict=True)
            ),
            timeout_s=30.0,
        )


def test_one_udpin_port_splits_a_mixed_stream_and_carries_the_payload() -> None:
    port = _free_udp_port()
    vehicles = [
        SimVehicle("ugv", "ardupilot", 1, f"udpout:127.0.0.1:{port}"),
        SimVehicle("fixed_wing", "ardupilot", 2, f"udpout:127.0.0.1:{port}"),
        SimVehicle("multicopter", "px4", 3, f"udpout:127.0.0.1:{port}"),
    ]
    specs = tuple(VehicleSpec(n, f"udpin:127.0.0.1:{port}", sysid=i + 1)
                  for i, n in enumerate(("ugv", "uav1", "uav2")))  # fmt: skip
    with (
        running_sim(*vehicles, speedup=10.0) as sim,
        MavlinkFleet(FleetConfig(vehicles=specs), clock=WallClock(speedup=10.0)) as fleet,
    ):
        fleet.wait_for_vehicles(timeout_s=10.0)
        assert [fleet.vehicle(n).kind for n in ("ugv", "uav1", "uav2")] == [
            VehicleKind.ROVER, VehicleKind.PLANE, VehicleKind.COPTER,
        ]  # fmt: skip
        assert len(fleet.stats()) == 1 and fleet.stats()[0].peers == 3
        # each answers its own commands through the shared port
        for name in ("ugv", "uav1", "uav2"):
            st = fleet.vehicle(name).state()
            items = line_mission(st.latitude_deg, st.longitude_deg, 5)
            fleet.vehicle(name).upload_mission(items)
            assert len(sim.vehicle(fleet.vehicle(name).sysid).missions.store.lists[0]) >= 5
        # the UAVs' payloads (component 191) report footprints once airborne
        uav = fleet.vehicle("uav2")
        st = uav.state()
        uav.fly_mission(line_mission(st.latitude_deg, st.longitude_deg, 3, alt_m=40.0))
        assert poll(
            lambda: any(isinstance(m, Footprint) and m.sysid == 3
                        for m in fleet.payload_messages()),
            timeout_s=10.0,
        )  # fmt: skip


def test_a_30_s_link_cut_is_detected_and_recovered() -> None:
    """ "30 s" is simulated time: the simulator runs 20x faster than the wall clock and the
    GCS's mission clock follows it (WallClock(speedup=20)), so the 3 s link-loss timeout is
    3 simulated seconds (0.15 s wall) and the cut lasts 30 simulated seconds (1.5 s wall)."""
    speedup = 20.0
    with (
        running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=speedup) as sim,
        fleet_for(sim, names=["ugv"]) as fleet,
    ):
        v = fleet.vehicle("ugv")
        fleet.events()
        sv = sim.vehicles[0]
        cut_at = sim.t
        sv.faults.set(cut_for_s=30.0)
        assert poll(lambda: not v.link_up, timeout_s=30.0)
        assert poll(lambda: v.link_up, timeout_s=30.0)
        events = fleet.events()
        lost = [e for e in events if isinstance(e, LinkLostEvent)]
        back = [e for e in events if isinstance(e, LinkRecoveredEvent)]
        assert len(lost) == 1 and len(back) == 1
        # declared after 3 s of silence (mission time), while the cut lasted; the outage is
        # at least the cut (longer when a loaded machine keeps the simulator behind the
        # GCS's clock)
        assert 3.0 <= lost[0].silent_s < back[0].outage_s
        assert back[0].outage_s >= 30.0 - 2.5
        assert sim.t - cut_at >= 30.0 - 0.5
        # the link is usable again: a command round trip and a mission upload
        st = v.state()
        v.upload_mission(line_mission(st.latitude_deg, st.longitude_deg, 10, alt_m=0.0))
        assert v.link_losses == 1 and v.link_recoveries == 1


def test_an_operation_on_a_lost_link_fails_at_once_with_a_clear_error() -> None:
    from gcs.link import LinkLost

    with (
        running_sim(SimVehicle("ugv", "ardupilot", 1), speedup=20.0) as sim,
        fleet_for(sim, names=["ugv"]) as fleet,
    ):
        v = fleet.vehicle("ugv")
        sim.vehicles[0].faults.set(cut=True)
        assert poll(lambda: not v.link_up, timeout_s=30.0)
        with pytest.raises(LinkLost, match=r"ugv: link is down \(nothing heard for"):
            v.arm()
        sim.vehicles[0].faults.set(cut=False)
        assert poll(lambda: v.link_up, timeout_s=30.0)


def test_two_vehicles_with_one_sysid_are_reported() -> None:
    port = _free_udp_port()
    # two simulators (one would refuse the duplicate), both sending to one GCS port
    specs = (VehicleSpec("a", f"udpin:127.0.0.1:{port}", sysid=5),)
    with (
        running_sim(SimVehicle("ugv", "ardupilot", 5, f"udpout:127.0.0.1:{port}")),
        running_sim(SimVehicle("multicopter", "px4", 5, f"udpout:127.0.0.1:{port}")),
        MavlinkFleet(FleetConfig(vehicles=specs), clock=WallClock(speedup=10.0)) as fleet,
    ):
        with pytest.raises(SysidCollision, match=r"\(5, 1\) is heard both from udpin"):
            fleet.wait_for_vehicles(timeout_s=10.0)
            poll(lambda: bool(fleet.collisions), timeout_s=30.0)
            raise fleet.collisions[0]


def test_hostile_bytes_on_the_link_are_dropped_counted_and_change_nothing() -> None:
    port = _free_udp_port()
    specs = (VehicleSpec("ugv", f"udpin:127.0.0.1:{port}", sysid=1),)
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hostile = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)  # even spoofing the vehicle
    try:
        with (
            running_sim(
                SimVehicle("ugv", "ardupilot", 1, f"udpout:127.0.0.1:{port}"), speedup=10.0
            ) as sim,  # fmt: skip
            MavlinkFleet(FleetConfig(vehicles=specs), clock=WallClock(speedup=10.0)) as fleet,
        ):
            fleet.wait_for_vehicles(timeout_s=10.0)
            v = fleet.vehicle("ugv")
            good = bytes(mavlink.MAVLink_heartbeat_message(10, 3, 0, 0, 3, 3).pack(hostile))
            bad_crc = bytearray(good)
            bad_crc[-1] ^= 0xA5
            nan = bytes(mavlink.MAVLink_attitude_message(
                0, float("nan"), float("inf"), 0, 0, 0, 0).pack(hostile))  # fmt: skip
            absurd = bytes(mavlink.MAVLink_mission_count_message(255, 190, 65535, 0).pack(hostile))
            for _ in range(50):
                for payload in (os.urandom(200), bytes(bad_crc), good[:7], nan, absurd):
                    rogue.sendto(payload, ("127.0.0.1", port))
            st = v.state()
            items = line_mission(st.latitude_deg, st.longitude_deg, 20, alt_m=0.0)
            v.upload_mission(items)  # the real vehicle still works
            rx = fleet.rx_totals()
            # (loopback UDP may drop a few of the 250 datagrams sent in a burst)
            assert rx.bad_crc >= 40 and rx.truncated >= 40 and rx.invalid_fields >= 40
            assert rx.garbage_bytes > 0
            assert fleet.collisions  # a second peer speaking as (1, 1) is named, not obeyed
            assert len(fleet.vehicles()) == 1 and v.link_up
            assert len(sim.vehicles[0].missions.store.lists[0]) == 21  # home + 20
    finally:
        rogue.close()


def test_a_reboot_is_noticed() -> None:
    with (
        running_sim(SimVehicle("multicopter", "px4", 1), speedup=20.0) as sim,
        fleet_for(sim) as fleet,
    ):
        v = fleet.vehicle(1)
        v.wait_until(lambda s: (s.time_boot_s or 0) > 5.0, timeout_s=10.0)
        sv = sim.vehicles[0]
        sim.call(lambda: sv.reboot(sim.t, downtime_s=1.0))
        assert poll(lambda: any(isinstance(e, VehicleRebooted) for e in fleet.events()),
                    timeout_s=5.0)  # fmt: skip
        st = v.wait_until(lambda s: s.capabilities is not None, timeout_s=5.0)
        assert not st.armed


def test_a_stray_boot_time_is_not_a_reboot() -> None:
    """Frames on the vehicle's own link whose boot time jumps back (a forged or broken one,
    as sim.hostile sends) do not make the GCS forget the vehicle's mission; a real reboot
    still is noticed (test_a_reboot_is_noticed)."""
    from sim.hostile import HostileFrames, HostileProxy

    with running_sim(SimVehicle("multicopter", "px4", 1), speedup=20.0) as sim:
        up = sim.endpoints[0].rpartition(":")
        host, port = up[0].partition(":")[2], int(up[2])
        frames = HostileFrames(victim=1, others=())
        with HostileProxy((host, port), [], frames=frames) as proxy:
            ep = f"tcp:127.0.0.1:{proxy.port}"
            cfg = FleetConfig(vehicles=(VehicleSpec("v1", ep, sysid=1),))
            with MavlinkFleet(cfg, clock=WallClock(speedup=20.0)) as fleet:
                fleet.wait_for_vehicles(timeout_s=30.0)
                v = fleet.vehicle(1)
                st = v.wait_until(lambda s: (s.time_boot_s or 0) > 5.0, timeout_s=10.0)
                v.upload_mission(line_mission(st.latitude_deg, st.longitude_deg, 5))
                assert v.mission_items is not None
                # forged: the vehicle's attitude at boot time 1 s, again and again
                att = mavlink.MAVLink_attitude_message(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                forged = frames.pack(1, att)
                proxy.inject(forged * 50)
                assert poll(lambda: v.boot_time_outliers >= 20, timeout_s=10.0)
                assert not any(isinstance(e, VehicleRebooted) for e in fleet.events())
                assert v.mission_items is not None and (v.state().time_boot_s or 0) > 5.0


@pytest.mark.parametrize(
    ("autopilot", "enable", "value"),
    [("ardupilot", "FS_GCS_ENABLE", 1.0), ("px4", "NAV_DLL_ACT", 2.0)],  # RTL / Return
)
def test_the_gcs_heartbeat_keeps_the_vehicles_failsafe_quiet_until_the_link_is_cut(
    autopilot: str, enable: str, value: float
) -> None:
    """With the vehicle's GCS failsafe on, the 1 Hz GCS heartbeat keeps it flying its mission;
    a cut (no heartbeat for the failsafe's 5 s, simulated time) makes it return, and the GCS
    sees the return once the link is back."""
    from gcs.link import Role

    with (
        running_sim(SimVehicle("multicopter", autopilot, 1), speedup=20.0) as sim,
        fleet_for(sim) as fleet,
    ):
        v = fleet.vehicle(1)
        int32 = mavlink.MAV_PARAM_TYPE_INT32
        assert v.set_parameter(enable, value, param_type=int32) == value
        assert v.get_parameter(enable) == value
        st = v.wait_until(lambda s: s.latitude_deg is not None, timeout_s=5.0)
        v.fly_mission(line_mission(st.latitude_deg, st.longitude_deg, 4, step_m=400.0))
        sv = sim.vehicles[0]
        t0 = sim.t
        poll(lambda: sim.t - t0 > 10.0, timeout_s=30.0)  # 10 s of flight, linked: no failsafe
        assert sv.counters["gcs_failsafes"] == 0
        assert v.state().mode == v.modes.role_mode(Role.MISSION)
        sv.faults.set(cut_for_s=8.0)
        assert poll(lambda: not v.link_up, timeout_s=30.0)
        assert poll(lambda: v.link_up, timeout_s=30.0)
        v.wait_until(lambda s: s.mode == v.modes.role_mode(Role.RETURN), timeout_s=5.0)
        assert sv.counters["gcs_failsafes"] == 1
        # and the GCS hears it clear once its heartbeats get through again
        assert poll(lambda: any("Failsafe Cleared" in t.text for t in v.status_texts()),
                    timeout_s=30.0)  # fmt: skip
