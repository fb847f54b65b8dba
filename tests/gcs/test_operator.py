"""Operator inputs to the MissionController (issue 18): each is applied or refused with a
reason, changes what the controller decides in the same step, and round-trips through the
records so a re-run decides the same."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from gcs.controller import (
    AddNoGo,
    ControllerConfig,
    EndMission,
    HoldUav,
    Method,
    MissionController,
    ReleaseUav,
    RemoveNoGo,
    ReportThreat,
    SetGoal,
    Telemetry,
)
from gcs.experiments.trial import load_terrain, setup_trial
from gcs.records import decode_input, decode_operator, encode_input, encode_output
from planners.errors import ValidationError
from tests.support.small import SMALL


def _mission(n_uavs: int = 2, method: Method = Method.EXPOSURE):
    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, 1, n_uavs)
    cfg = ControllerConfig(
        start_cell=setup.start, goal_cell=setup.goal, n_uavs=n_uavs, method=method
    )
    ctl = MissionController(terrain, cfg)
    ux, uy = ctl.grid.cell_to_world(*setup.start)
    tel = [Telemetry(0, float(ux), float(uy), 0.0)] + [
        Telemetry(i + 1, x, y, yaw, 120.0) for i, (x, y, yaw) in enumerate(setup.uav_poses)
    ]
    return ctl, tel


def _route_point(ctl: MissionController, frac: float) -> tuple[float, float]:
    assert ctl.route is not None
    r, c = ctl.route.cells[int(frac * (len(ctl.route.cells) - 1))]
    x, y = ctl.grid.cell_to_world(r, c)
    return float(x), float(y)


def _crosses(ctl: MissionController, mask: np.ndarray) -> bool:
    assert ctl.route is not None
    cells = ctl.route.cells
    return bool(mask[cells[:, 0], cells[:, 1]].any())


def test_a_reported_threat_on_the_route_replans_the_ugv_in_the_same_step() -> None:
    ctl, tel = _mission()
    ctl.step(0.0, tel)
    x, y = _route_point(ctl, 0.5)
    res = ctl.step(0.5, tel, operator=[ReportThreat(1, x, y, 150.0, 20.0, confidence=0.5)])
    assert res.operator[0].applied and res.operator[0].input_id == 1
    assert res.new_threats == (-1,) and res.ugv is not None and res.replanned
    assert ctl.belief.threats[-1].multiplier == pytest.approx(1 + 0.5 * 19)
    assert -1 in ctl.detected
    # a second report gets the next id
    res2 = ctl.step(1.0, tel, operator=[ReportThreat(2, x + 500, y, 50.0, 2.0)])
    assert res2.new_threats == (-2,)


def test_a_no_go_area_reroutes_the_ugv_around_it_and_removing_it_is_logged() -> None:
    ctl, tel = _mission()
    ctl.step(0.0, tel)
    x, y = _route_point(ctl, 0.6)
    res = ctl.step(0.5, tel, operator=[AddNoGo(1, "bridge", x, y, 120.0)])
    assert res.operator[0].applied, res.operator[0].detail
    assert res.ugv is not None
    area = ctl.no_go["bridge"]
    assert not _crosses(ctl, area)  # the new route stays out of it
    # an area the route does not cross changes nothing
    g = ctl.grid
    assert ctl.route is not None
    corners = [(3, 3), (3, g.cols - 4), (g.rows - 4, 3), (g.rows - 4, g.cols - 4)]
    far = max(corners, key=lambda rc: np.hypot(*(ctl.route.cells - rc).T).min())
    fx, fy = g.cell_to_world(*far)
    res = ctl.step(1.0, tel, operator=[AddNoGo(2, "corner", float(fx), float(fy), 25.0)])
    assert res.operator[0].applied, res.operator[0].detail
    assert res.ugv is None and not res.replanned
    # names are unique; unknown names are refused with the known ones
    dup = ctl.step(1.5, tel, operator=[AddNoGo(3, "bridge", x, y, 10.0)])
    assert not dup.operator[0].applied and "exists" in dup.operator[0].detail
    unknown = ctl.step(2.0, tel, operator=[RemoveNoGo(4, "nope")])
    assert not unknown.operator[0].applied and "bridge" in unknown.operator[0].detail
    gone = ctl.step(2.5, tel, operator=[RemoveNoGo(5, "bridge")])
    assert gone.operator[0].applied and "bridge" not in ctl.no_go


def test_polygon_no_go_areas_block_the_cells_inside() -> None:
    ctl, tel = _mission()
    ctl.step(0.0, tel)
    x, y = _route_point(ctl, 0.5)
    square = ((x - 100, y - 100), (x + 100, y - 100), (x + 100, y + 100), (x - 100, y + 100))
    res = ctl.step(0.5, tel, operator=[AddNoGo(1, "square", polygon_xy=square)])
    assert res.operator[0].applied, res.operator[0].detail
    cells = ctl.no_go["square"]
    assert 300 <= cells.sum() <= 500  # a 200 m square at 10 m cells is 400 cells
    assert not _crosses(ctl, cells)


def test_no_go_areas_that_cannot_be_honoured_are_refused() -> None:
    ctl, tel = _mission()
    ctl.step(0.0, tel)
    gx, gy = ctl.grid.cell_to_world(*ctl.goal_cell)
    on_goal = ctl.step(0.5, tel, operator=[AddNoGo(1, "g", float(gx), float(gy), 50.0)])
    assert not on_goal.operator[0].applied and "goal" in on_goal.operator[0].detail
    on_ugv = ctl.step(1.0, tel, operator=[AddNoGo(2, "u", tel[0].x_m, tel[0].y_m, 50.0)])
    assert not on_ugv.operator[0].applied and "UGV" in on_ugv.operator[0].detail
    outside = ctl.step(1.5, tel, operator=[AddNoGo(3, "o", -1e7, -1e7, 50.0)])
    assert not outside.operator[0].applied and "covers no cell" in outside.operator[0].detail
    # a wall across the whole grid between the UGV and its goal leaves no route
    sx, sy = tel[0].x_m, tel[0].y_m
    d = np.array([gx - sx, gy - sy]) / np.hypot(gx - sx, gy - sy)
    n = np.array([-d[1], d[0]])
    mid = np.array([(sx + gx) / 2, (sy + gy) / 2])
    big = 1e5
    wall = tuple(
        (float(p[0]), float(p[1]))
        for p in (mid - 40 * d - big * n, mid + 40 * d - big * n,
                  mid + 40 * d + big * n, mid - 40 * d + big * n)
    )  # fmt: skip
    walled = ctl.step(2.0, tel, operator=[AddNoGo(4, "wall", polygon_xy=wall)])
    assert not walled.operator[0].applied
    assert "no UGV route would remain" in walled.operator[0].detail
    assert ctl.no_go == {} and ctl.route is not None


def test_a_new_goal_moves_the_route_and_bad_goals_are_refused() -> None:
    ctl, tel = _mission()
    ctl.step(0.0, tel)
    x, y = _route_point(ctl, 0.5)
    res = ctl.step(0.5, tel, operator=[SetGoal(1, x, y)])
    assert res.operator[0].applied and res.ugv is not None
    assert ctl.route is not None and tuple(ctl.route.cells[-1]) == ctl.goal_cell
    assert ctl.goal_cell != ctl.config.goal_cell
    out = ctl.step(1.0, tel, operator=[SetGoal(2, -1e7, 0.0)])
    assert not out.operator[0].applied and "outside" in out.operator[0].detail
    blocked = np.argwhere(~ctl.terrain.passable())
    if len(blocked):
        bx, by = ctl.grid.cell_to_world(*blocked[0])
        res = ctl.step(1.5, tel, operator=[SetGoal(3, float(bx), float(by))])
        assert not res.operator[0].applied and "impassable" in res.operator[0].detail


def test_a_held_uav_stays_put_owns_nothing_and_is_replanned_when_released() -> None:
    ctl, tel = _mission()
    ctl.step(0.0, tel)
    res = ctl.step(0.5, tel, operator=[HoldUav(1, 1)])
    assert res.operator[0].applied
    hold = [c for c in res.uavs if c.uav == 1]
    assert len(hold) == 1 and hold[0].waypoints_xyz == ((tel[1].x_m, tel[1].y_m, 120.0),)
    due = ctl.step(5.0, tel)
    assert {c.uav for c in due.uavs} == {2}
    own = ctl.coordinator.ownership
    assert own is not None and np.all(own.owner != 0)  # UAV 1 (index 0) owns nothing
    again = ctl.step(5.5, tel, operator=[HoldUav(2, 1), HoldUav(3, 7)])
    assert [o.applied for o in again.operator] == [False, False]
    assert "already" in again.operator[0].detail and "1..2" in again.operator[1].detail
    rel = ctl.step(6.0, tel, operator=[ReleaseUav(4, 1)])
    assert rel.operator[0].applied and {c.uav for c in rel.uavs} == {1}
    not_held = ctl.step(6.5, tel, operator=[ReleaseUav(5, 2)])
    assert not not_held.operator[0].applied


def test_end_mission_ends_it_and_later_inputs_are_refused() -> None:
    ctl, tel = _mission()
    ctl.step(0.0, tel)
    res = ctl.step(0.5, tel, operator=[EndMission(1, "weather")])
    assert res.ended and res.operator[0].applied and res.ugv is None and res.uavs == ()
    later = ctl.step(1.0, tel, operator=[SetGoal(2, tel[0].x_m, tel[0].y_m)])
    assert later.ended and not later.operator[0].applied


def test_baselines_refuse_what_would_replan_them() -> None:
    ctl, tel = _mission(n_uavs=0, method=Method.STATIC)
    ctl.step(0.0, tel[:1])
    x, y = _route_point(ctl, 0.5)
    res = ctl.step(0.5, tel[:1], operator=[ReportThreat(1, x, y, 100.0, 5.0), SetGoal(2, x, y)])
    assert [o.applied for o in res.operator] == [False, False]
    assert "static" in res.operator[0].detail


def test_operator_inputs_round_trip_and_a_rerun_decides_the_same() -> None:
    a, tel = _mission()
    b, _ = _mission()
    a.step(0.0, tel)
    b.step(0.0, tel)
    x, y = _route_point(a, 0.5)
    inputs = [
        ReportThreat(1, x, y, 150.0, 12.0, 0.8),
        AddNoGo(2, "p", polygon_xy=((x, y + 300), (x + 200, y + 300), (x + 100, y + 500))),
        HoldUav(3, 2),
    ]
    rec = json.loads(json.dumps(encode_input(0.5, tel, [], inputs)))
    assert [o["kind"] for o in rec["operator"]] == ["report_threat", "add_no_go", "hold_uav"]
    now, tel2, obs2, ops2 = decode_input(rec)
    assert ops2 == inputs
    out_a = encode_output(0.5, a.step(0.5, tel, [], inputs))
    out_b = encode_output(now, b.step(now, tel2, obs2, ops2))
    assert out_a == out_b and "operator" in out_a
    # a step without operator inputs keeps the version-1 record shape
    plain = encode_input(1.0, tel, [])
    assert "operator" not in plain and "operator" not in encode_output(1.0, a.step(1.0, tel))


@pytest.mark.parametrize(
    ("record", "message"),
    [
        ({"kind": "launch_nukes", "input_id": 1}, "unknown operator input kind"),
        ({"kind": "report_threat", "input_id": 1, "x_m": 0.0, "y_m": 0.0}, "missing"),
        (
            {"kind": "report_threat", "input_id": 1, "x_m": 0, "y_m": 0, "radius_m": -5,
             "multiplier": 3},
            "radius_m must be > 0",
        ),
        (
            {"kind": "report_threat", "input_id": 1, "x_m": float("nan"), "y_m": 0,
             "radius_m": 5, "multiplier": 3},
            "finite",
        ),
        (
            {"kind": "report_threat", "input_id": 1, "x_m": 0, "y_m": 0, "radius_m": 5,
             "multiplier": 3, "confidence": 1.5},
            "confidence",
        ),
        ({"kind": "hold_uav", "input_id": 1, "uav": "one"}, "integer"),
        ({"kind": "add_no_go", "input_id": 1, "name": "a"}, "radius_m > 0"),
        (
            {"kind": "add_no_go", "input_id": 1, "name": "a", "polygon_xy": [[0, 0], [1, 1]]},
            "at least 3",
        ),
        ({"kind": "set_goal", "input_id": 1, "x_m": 0, "y_m": 0, "z": 3}, "unknown field"),
        ("report", "must be an object"),
    ],
)  # fmt: skip
def test_bad_operator_records_are_refused_with_what_is_wrong(record, message) -> None:
    with pytest.raises(ValidationError, match=message):
        decode_operator(record)


def test_inputs_do_not_change_a_controller_that_gets_none() -> None:
    """Without operator inputs the controller decides exactly as before (the v1 logs)."""
    a, tel = _mission()
    b, _ = _mission()
    for now in (0.0, 5.0, 10.0):
        ra, rb = a.step(now, tel), b.step(now, tel, [], ())
        assert encode_output(now, ra) == encode_output(now, rb)
    assert replace(tel[0]) == tel[0]
