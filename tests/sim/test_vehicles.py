"""Kinematic vehicle models: turn radius, speeds, terrain, impassable cells, waypoints."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners.grid import Grid
from sim.vehicles import (
    FixedWingParams,
    MulticopterParams,
    Target,
    UgvParams,
    VehicleState,
    WaypointFollower,
    fixed_wing_step,
    multicopter_step,
    ugv_step,
)


@pytest.mark.parametrize("dt", [0.05, 0.5, 2.0])
def test_fixed_wing_turns_no_tighter_than_its_radius(dt: float) -> None:
    p = FixedWingParams()
    s = VehicleState(0.0, 0.0, 0.0, 100.0)
    target = Target(-50.0, 10.0, 120.0)  # behind it: a hard turn
    pts = [(s.x_m, s.y_m, s.yaw_rad)]
    for _ in range(int(40 / dt)):
        s = fixed_wing_step(s, target, dt, p)
        pts.append((s.x_m, s.y_m, s.yaw_rad))
        assert s.speed_m_s == p.airspeed_m_s
    a = np.array(pts)
    dyaw = np.abs((np.diff(a[:, 2]) + math.pi) % (2 * math.pi) - math.pi)
    ds = np.hypot(np.diff(a[:, 0]), np.diff(a[:, 1]))
    assert np.all(dyaw <= p.max_turn_rate_rad_s * dt + 1e-9)
    assert np.all(ds <= p.airspeed_m_s * dt + 1e-9)
    assert s.alt_m == pytest.approx(120.0)
    assert min(np.hypot(a[:, 0] + 50, a[:, 1] - 10)) < 30.0  # it got there


def test_fixed_wing_loiters_on_its_turn_radius() -> None:
    p = FixedWingParams()
    s = VehicleState(0.0, 0.0, 0.0)
    xs, ys = [], []
    for _ in range(400):
        s = fixed_wing_step(s, None, 0.1, p)
        xs.append(s.x_m)
        ys.append(s.y_m)
    r = np.hypot(np.array(xs) - 0.0, np.array(ys) - p.turn_radius_m)
    np.testing.assert_allclose(r, p.turn_radius_m, atol=1e-6)


def test_multicopter_stops_on_target() -> None:
    p = MulticopterParams()
    s = VehicleState(0.0, 0.0, 0.0)
    for _ in range(400):
        s = multicopter_step(s, Target(100.0, 50.0, 30.0), 0.1, p)
        assert s.speed_m_s <= p.max_speed_m_s + 1e-9
    assert s.distance_to(100.0, 50.0) < 1e-6 and s.speed_m_s < 0.5
    assert s.alt_m == pytest.approx(30.0)


GRID = Grid(10, 10, 10.0, "EPSG:32632", 500000.0, 5000100.0)


def centre(r: float, c: float) -> tuple[float, float]:
    x, y = GRID.cell_to_world(r, c)
    return float(x), float(y)


def test_ugv_speed_follows_the_terrain() -> None:
    speed = np.ones(GRID.shape)
    speed[:, 5:] = 0.3
    p = UgvParams(v_max_m_s=10.0)
    s = VehicleState(*centre(2, 0), 0.0)
    s = ugv_step(s, Target(*centre(2, 9)), 1.0, p, grid=GRID, speed_fraction=speed)
    assert s.x_m - centre(2, 0)[0] == pytest.approx(10.0)
    s = VehicleState(*centre(2, 6), 0.0)
    s2 = ugv_step(s, Target(*centre(2, 9)), 1.0, p, grid=GRID, speed_fraction=speed)
    assert s2.x_m - s.x_m == pytest.approx(3.0) and s2.speed_m_s == pytest.approx(3.0)


def test_ugv_never_enters_impassable_cells() -> None:
    speed = np.ones(GRID.shape)
    speed[:, 5] = 0.0  # a wall
    p = UgvParams()
    s = VehicleState(*centre(4, 1), 0.0)
    for _ in range(50):
        s = ugv_step(s, Target(*centre(4, 8)), 0.5, p, grid=GRID, speed_fraction=speed)
        r, c = GRID.world_to_cell(s.x_m, s.y_m)
        assert speed[int(r), int(c)] > 0
    assert s.blocked and s.speed_m_s == 0.0
    assert s.x_m < GRID.cell_to_world(4, 5)[0]
    # a diagonal squeeze between two blocked cells is refused too
    speed = np.ones(GRID.shape)
    speed[4, 5] = speed[5, 4] = 0.0
    s = VehicleState(*centre(4, 4), 0.0)
    for _ in range(20):
        s = ugv_step(s, Target(*centre(5, 5)), 0.5, p, grid=GRID, speed_fraction=speed)
    r, c = GRID.world_to_cell(s.x_m, s.y_m)
    assert (int(r), int(c)) == (4, 4) and s.blocked


def test_waypoint_follower() -> None:
    f = WaypointFollower([Target(0.0, 100.0), Target(100.0, 100.0)], acceptance_m=10.0)
    assert f.update(VehicleState(0.0, 95.0, 0.0)) == [0]
    assert f.current == Target(100.0, 100.0)
    # an aircraft that overflew it and is past it also counts it as reached
    assert f.update(VehicleState(130.0, 100.0, 0.0), pass_behind=True) == [1]
    assert f.done and f.current is None
