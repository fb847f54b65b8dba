"""The operator desk: requests in the operator's terms (WGS84, vehicle names) become
controller inputs, bad ones are refused at once with what is wrong, and outcomes reach the
ticket a caller waits on."""

from __future__ import annotations

import threading

import pytest

from gcs.controller import AddNoGo, HoldUav, OperatorOutcome, ReportThreat, SetGoal
from gcs.live.operator import MAX_QUEUED, OperatorDesk
from planners.errors import ValidationError
from planners.grid import Grid

GRID = Grid(rows=200, cols=200, cell_size_m=10.0, crs="EPSG:32632",
            origin_x_m=670_000.0, origin_y_m=5_540_000.0)  # fmt: skip


def _latlon(x: float, y: float) -> tuple[float, float]:
    lat, lon = GRID.world_to_latlon(x, y)
    return float(lat), float(lon)


def test_requests_become_controller_inputs_in_world_metres() -> None:
    desk = OperatorDesk(GRID, ["uav1", "uav2"])
    lat, lon = _latlon(671_000.0, 5_539_000.0)
    desk.submit({"kind": "report_threat", "lat": lat, "lon": lon, "radius_m": 100,
                 "multiplier": 8, "confidence": 0.5})  # fmt: skip
    desk.submit({"kind": "add_no_go", "name": "farm",
                 "polygon": [[lat, lon], [lat + 0.001, lon], [lat, lon + 0.001]]})  # fmt: skip
    desk.submit({"kind": "set_goal", "lat": lat, "lon": lon})
    desk.submit({"kind": "hold_uav", "uav": "uav2"})
    desk.submit({"kind": "hold_uav", "uav": 1})
    got = desk.take()
    assert [type(g) for g in got] == [ReportThreat, AddNoGo, SetGoal, HoldUav, HoldUav]
    assert [g.input_id for g in got] == [1, 2, 3, 4, 5]
    assert got[0].x_m == pytest.approx(671_000.0, abs=1e-3)
    assert got[0].y_m == pytest.approx(5_539_000.0, abs=1e-3)
    assert got[1].polygon_xy[0] == pytest.approx((671_000.0, 5_539_000.0), abs=1e-3)
    assert got[3].uav == 2 and got[4].uav == 1
    assert desk.take() == []


@pytest.mark.parametrize(
    ("req", "message"),
    [
        ({"kind": "report_threat", "lat": 95.0, "lon": 0.0, "radius_m": 1, "multiplier": 2},
         "not a WGS84 position"),
        ({"kind": "report_threat", "lat": 1.0, "lon": 1.0, "radius_m": 1}, "missing"),
        ({"kind": "report_threat", "lat": "north", "lon": 1.0, "radius_m": 1, "multiplier": 2},
         "lat must be a finite number"),
        ({"kind": "report_threat", "lat": 1.0, "lon": 1.0, "radius_m": 1, "multiplier": 0.5},
         "multiplier must be >= 1"),
        ({"kind": "add_no_go", "name": "a", "lat": 1.0, "lon": 1.0, "radius_m": 5,
          "polygon": [[1, 1], [1, 2], [2, 2]]}, "not both"),
        ({"kind": "add_no_go", "name": "a", "polygon": [[1, 1], [1, 2]]}, "at least 3"),
        ({"kind": "add_no_go", "name": "a", "polygon": "square"}, "list of \\[lat, lon\\]"),
        ({"kind": "hold_uav", "uav": "uav7"}, "no UAV 'uav7'"),
        ({"kind": "hold_uav", "uav": 0}, "no UAV 0"),
        ({"kind": "set_goal", "lat": 1.0, "lon": 1.0, "alt": 3}, "unknown field"),
        ({"kind": "fly_to_the_moon"}, "unknown operator request kind"),
        ([1, 2], "must be a JSON object"),
    ],
)  # fmt: skip
def test_bad_requests_are_refused_at_once_with_what_is_wrong(req, message) -> None:
    desk = OperatorDesk(GRID, ["uav1", "uav2"])
    with pytest.raises(ValidationError, match=message):
        desk.submit(req)
    assert desk.take() == [] and desk.rejected == 1


def test_outcomes_reach_the_waiting_ticket_and_a_closed_desk_refuses() -> None:
    desk = OperatorDesk(GRID, ["uav1"])
    ticket = desk.submit({"kind": "end_mission", "reason": "rain"})
    assert ticket.wait(0.01) is None and ticket.as_dict()["status"] == "queued"

    def loop() -> None:
        (item,) = desk.take()
        desk.settle([OperatorOutcome(item.input_id, item.kind, True, "rain")], 12.5)

    t = threading.Thread(target=loop)
    t.start()
    outcome = ticket.wait(30.0)
    t.join()
    assert outcome is not None and outcome.applied
    assert ticket.as_dict() == {"input_id": 1, "kind": "end_mission", "status": "applied",
                                "applied": True, "detail": "rain", "now_s": 12.5}  # fmt: skip
    desk.close("the UGV reached its goal")
    with pytest.raises(ValidationError, match="the mission is over"):
        desk.submit({"kind": "end_mission"})


def test_a_flood_of_requests_is_bounded() -> None:
    desk = OperatorDesk(GRID, ["uav1"])
    for _ in range(MAX_QUEUED):
        desk.submit({"kind": "release_uav", "uav": "uav1"})
    with pytest.raises(ValidationError, match="already waiting"):
        desk.submit({"kind": "release_uav", "uav": "uav1"})
    assert len(desk.take()) == MAX_QUEUED
