"""One contract, both backends: the pymavlink link and the MAVSDK backend drive the same
simulated vehicles through the same small interface."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.link import Autopilot, VehicleKind
from gcs.link.stored import first_mismatch
from tests.support.link_sim import SimVehicle, fleet_for, line_mission, road_mission, running_sim

BACKENDS = ["pymavlink", "mavsdk"]


@pytest.mark.parametrize("backend", BACKENDS)
def test_state_missions_and_flight_through_either_backend(backend: str) -> None:
    with (
        running_sim(
            SimVehicle("multicopter", "px4", 1), SimVehicle("ugv", "ardupilot", 2), speedup=20.0
        ) as sim,
        fleet_for(sim, names=["copter", "ugv"], backends=[backend, backend]) as fleet,
    ):
        copter, ugv = fleet.vehicle("copter"), fleet.vehicle("ugv")
        assert (copter.backend, ugv.backend) == (backend, backend)
        assert (copter.autopilot, copter.kind) == (Autopilot.PX4, VehicleKind.COPTER)
        assert (ugv.autopilot, ugv.kind) == (Autopilot.ARDUPILOT, VehicleKind.ROVER)
        st = copter.wait_until(
            lambda s: None not in (s.latitude_deg, s.home_latitude_deg), timeout_s=30.0
        )
        assert st.link_up and not st.armed
        items = line_mission(st.latitude_deg, st.longitude_deg, 20, step_m=20.0, alt_m=30.0)
        report = copter.upload_mission(items)
        assert report.verified
        back = copter.download_mission()
        assert len(back) == 20 and all(a.matches(b) for a, b in zip(back, items, strict=True))
        copter.clear_mission()
        assert copter.download_mission() == []
        # ArduPilot's home item is hidden by both backends
        road = road_mission(3, every=6)
        ugv.upload_mission(road)
        assert len(sim.vehicles[1].missions.store.lists[0]) == 4
        # what ArduPilot reads back is what it stores: the non-INT frame, yaw 0 (not NaN)
        back = ugv.download_mission()
        assert first_mismatch(road, back, Autopilot.ARDUPILOT, VehicleKind.ROVER) is None
        assert {b.frame for b in back} == {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}
        assert not any(a.matches(b) for a, b in zip(back, road, strict=True))
        # fly both to the end
        copter.fly_mission(items[:3])
        ugv.fly_mission(road)
        for v in (copter, ugv):
            done = v.wait_until(lambda s: s.last_reached_index == 2, timeout_s=120.0)
            assert done.armed
