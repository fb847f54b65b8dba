"""Kinematic vehicle models as pure ``step(state, command, dt) -> state`` functions.

World frame: UTM metres of the mission grid, ``x`` east, ``y`` north; ``yaw_rad`` is the heading
counter-clockwise from east (the planners' Dubins convention; MAVLink's compass heading is
``90 deg - yaw`` and is converted at the MAVLink edge). Altitudes are metres above the home
point. Time steps ``dt`` are seconds of simulated time.

* Fixed-wing UAV (:func:`fixed_wing_step`): constant airspeed, turn rate bounded by
  ``airspeed / turn_radius`` (so it turns at its radius), heading steered toward the target
  (pure pursuit), altitude slewed at a bounded climb rate. With no target it loiters in a
  circle of its turn radius.
* Multicopter (:func:`multicopter_step`): a point mass flying straight at the target with
  bounded speed and acceleration; hovers without a target.
* UGV (:func:`ugv_step`): drives straight at its target at ``v_max`` times the speed fraction
  of the cell it is in (PARAMETERS.md); it never enters an impassable cell: a step that would
  end in (or cut the corner of) one is shortened to the last passable point and the state is
  marked ``blocked``.

:class:`WaypointFollower` walks a list of waypoints (mission items) with an acceptance
radius; both fleets (in-process and MAVLink) use it so they fly the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from planners.grid import Grid

__all__ = [
    "FixedWingParams",
    "MulticopterParams",
    "Target",
    "UgvParams",
    "VehicleState",
    "WaypointFollower",
    "fixed_wing_step",
    "multicopter_step",
    "ugv_follow",
    "ugv_step",
]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class VehicleState:
    """Kinematic state. speed_m_s is the ground speed; odometer_m the distance travelled."""

    x_m: float
    y_m: float
    yaw_rad: float
    alt_m: float = 0.0
    speed_m_s: float = 0.0
    vz_m_s: float = 0.0
    odometer_m: float = 0.0
    blocked: bool = False

    def distance_to(self, x_m: float, y_m: float) -> float:
        return math.hypot(x_m - self.x_m, y_m - self.y_m)


@dataclass(frozen=True)
class Target:
    """Where to go: a world position and (for aircraft) an altitude above home."""

    x_m: float
    y_m: float
    alt_m: float | None = None


@dataclass(frozen=True)
class FixedWingParams:
    """airspeed_m_s: constant airspeed; turn_radius_m: rho; climb_rate_m_s: max |vz|."""

    airspeed_m_s: float = 30.0
    turn_radius_m: float = 150.0
    climb_rate_m_s: float = 5.0

    @property
    def max_turn_rate_rad_s(self) -> float:
        return self.airspeed_m_s / self.turn_radius_m


@dataclass(frozen=True)
class MulticopterParams:
    max_speed_m_s: float = 12.0
    max_accel_m_s2: float = 4.0
    climb_rate_m_s: float = 3.0


@dataclass(frozen=True)
class UgvParams:
    """v_max_m_s: top speed on road (PARAMETERS.md); the speed in a cell is v_max * v_l."""

    v_max_m_s: float = 10.0


def _slew_alt(
    state: VehicleState, target_alt: float | None, rate: float, dt: float
) -> tuple[float, float]:
    if target_alt is None:
        return state.alt_m, 0.0
    dz = target_alt - state.alt_m
    step = max(-rate * dt, min(rate * dt, dz))
    return state.alt_m + step, step / dt if dt > 0 else 0.0


def fixed_wing_step(
    state: VehicleState, target: Target | None, dt: float, params: FixedWingParams
) -> VehicleState:
    """Advance a fixed-wing aircraft by ``dt`` seconds toward ``target`` (loiter if None).

    The turn is integrated exactly as a circular arc over the step, so large ``dt`` stays on
    the turn radius.
    """
    v = params.airspeed_m_s
    w_max = params.max_turn_rate_rad_s
    if target is None:
        w = w_max  # loiter: circle left at the turn radius
    else:
        desired = math.atan2(target.y_m - state.y_m, target.x_m - state.x_m)
        err = _wrap(desired - state.yaw_rad)
        w = max(-w_max, min(w_max, err / dt if dt > 0 else 0.0))
    dth = w * dt
    if abs(dth) < 1e-9:
        x = state.x_m + v * dt * math.cos(state.yaw_rad)
        y = state.y_m + v * dt * math.sin(state.yaw_rad)
    else:
        r = v / w
        x = state.x_m + r * (math.sin(state.yaw_rad + dth) - math.sin(state.yaw_rad))
        y = state.y_m - r * (math.cos(state.yaw_rad + dth) - math.cos(state.yaw_rad))
    alt, vz = _slew_alt(state, None if target is None else target.alt_m, params.climb_rate_m_s, dt)
    return VehicleState(
        x, y, _wrap(state.yaw_rad + dth), alt, v, vz, state.odometer_m + v * dt, False
    )


def multicopter_step(
    state: VehicleState, target: Target | None, dt: float, params: MulticopterParams
) -> VehicleState:
    """Advance a multicopter by ``dt`` toward ``target`` (hover if None)."""
    speed = state.speed_m_s
    if target is None:
        dist = 0.0
        heading = state.yaw_rad
    else:
        dist = state.distance_to(target.x_m, target.y_m)
        heading = (
            math.atan2(target.y_m - state.y_m, target.x_m - state.x_m)
            if dist > 0
            else state.yaw_rad
        )
    # the speed that still lets it stop at the target
    v_stop = math.sqrt(2.0 * params.max_accel_m_s2 * dist)
    v_want = min(params.max_speed_m_s, v_stop)
    dv = max(-params.max_accel_m_s2 * dt, min(params.max_accel_m_s2 * dt, v_want - speed))
    v = max(0.0, speed + dv)
    travel = min(v * dt, dist)
    x = state.x_m + travel * math.cos(heading)
    y = state.y_m + travel * math.sin(heading)
    alt, vz = _slew_alt(state, None if target is None else target.alt_m, params.climb_rate_m_s, dt)
    return VehicleState(
        x, y, heading, alt, v if travel > 0 else 0.0, vz, state.odometer_m + travel, False
    )


def ugv_step(
    state: VehicleState,
    target: Target | None,
    dt: float,
    params: UgvParams,
    *,
    grid: Grid,
    speed_fraction: NDArray[np.float64],
) -> VehicleState:
    """Advance the UGV by ``dt`` toward ``target`` on the terrain's speed field.

    Speed is ``v_max * v(cell)`` of the cell it is in at the start of the step, recomputed in
    sub-steps of at most half a cell so it slows down as it enters slower terrain. It never
    enters an impassable cell, nor leaves the grid: it stops at the last passable point and is
    ``blocked``.
    """
    if target is None:
        return replace(state, speed_m_s=0.0, blocked=False)
    x, y = state.x_m, state.y_m
    heading = state.yaw_rad
    remaining = dt
    travelled = 0.0
    blocked = False
    half = 0.5 * grid.cell_size_m
    speed = 0.0
    while remaining > 1e-9:
        dist = math.hypot(target.x_m - x, target.y_m - y)
        if dist < 1e-6:
            speed = 0.0
            break
        heading = math.atan2(target.y_m - y, target.x_m - x)
        r0, c0 = grid.world_to_cell(x, y, clip=True)
        speed = params.v_max_m_s * float(speed_fraction[int(r0), int(c0)])
        if speed <= 0.0:
            blocked = True
            speed = 0.0
            break
        step = min(speed * remaining, dist, half)
        nx = x + step * math.cos(heading)
        ny = y + step * math.sin(heading)
        if not bool(grid.contains_world(nx, ny)):
            blocked = True
            break
        nr0, nc0 = grid.world_to_cell(nx, ny)
        nr, nc = int(nr0), int(nc0)
        r, c = int(r0), int(c0)
        # no entering an impassable cell; a step that changes row and column at once passes
        # through the cell whose boundary it crosses first
        bad = speed_fraction[nr, nc] <= 0.0
        if not bad and nr != r and nc != c:
            fr, fc = grid.world_to_cell_float(x, y)
            tr, tc = grid.world_to_cell_float(nx, ny)
            edge_r = (max(r, nr) - 0.5 - float(fr)) / (float(tr) - float(fr))
            edge_c = (max(c, nc) - 0.5 - float(fc)) / (float(tc) - float(fc))
            if abs(edge_r - edge_c) < 1e-6:  # through a corner: blocked only between two
                bad = speed_fraction[nr, c] <= 0.0 and speed_fraction[r, nc] <= 0.0
            elif edge_r < edge_c:
                bad = speed_fraction[nr, c] <= 0.0
            else:
                bad = speed_fraction[r, nc] <= 0.0
        if bad:
            blocked = True
            break
        x, y = nx, ny
        travelled += step
        remaining -= step / speed
    return VehicleState(
        x, y, heading, 0.0, 0.0 if blocked else speed, 0.0, state.odometer_m + travelled, blocked
    )


def ugv_follow(
    state: VehicleState,
    follower: WaypointFollower,
    dt: float,
    params: UgvParams,
    *,
    grid: Grid,
    speed_fraction: NDArray[np.float64],
) -> tuple[VehicleState, list[int]]:
    """Drive the UGV ``dt`` seconds along its waypoints, through each one exactly (the legs
    between waypoints are the ones the planner checked to be passable), carrying the time
    left at a waypoint on to the next leg. If a leg is blocked from where the UGV stands (it
    joined a new route off its cell centre), it first drives to the centre of its cell.
    Returns the new state and the indices of the waypoints reached."""
    reached: list[int] = []
    left = dt
    odo0 = state.odometer_m
    recentred = False
    for _ in range(len(follower.waypoints) + 4):
        target = follower.current
        if target is None or left <= 1e-9:
            break
        new = ugv_step(state, target, left, params, grid=grid, speed_fraction=speed_fraction)
        moved = new.odometer_m - state.odometer_m
        used = moved / new.speed_m_s if new.speed_m_s > 0 else left
        if new.blocked and not recentred:
            r, c = grid.world_to_cell(state.x_m, state.y_m, clip=True)
            cx, cy = grid.cell_to_world(int(r), int(c))
            state = ugv_step(
                state,
                Target(float(cx), float(cy)),
                left,
                params,
                grid=grid,
                speed_fraction=speed_fraction,
            )
            recentred = True
            continue
        state = new
        if new.distance_to(target.x_m, target.y_m) <= 1e-6:
            reached.append(follower.index)
            follower.index += 1
            left -= used
            continue
        break
    travelled = state.odometer_m - odo0
    if follower.done:
        state = replace(state, speed_m_s=0.0)
    return replace(state, speed_m_s=travelled / dt if dt > 0 else 0.0), reached


@dataclass
class WaypointFollower:
    """Walks a list of waypoints; the current one is reached within ``acceptance_m``.

    Fixed-wing aircraft also pass a waypoint once it is behind them (they cannot stop on it),
    like autopilots do.
    """

    waypoints: list[Target]
    acceptance_m: float = 20.0
    index: int = 0

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    @property
    def current(self) -> Target | None:
        return None if self.done else self.waypoints[self.index]

    def update(self, state: VehicleState, *, pass_behind: bool = False) -> list[int]:
        """Advance past every waypoint reached from ``state``; returns their indices."""
        reached = []
        while not self.done:
            wp = self.waypoints[self.index]
            d = state.distance_to(wp.x_m, wp.y_m)
            behind = False
            if pass_behind and d < 4.0 * self.acceptance_m:
                bearing = math.atan2(wp.y_m - state.y_m, wp.x_m - state.x_m)
                behind = abs(_wrap(bearing - state.yaw_rad)) > math.pi / 2
            if d <= self.acceptance_m or behind:
                reached.append(self.index)
                self.index += 1
            else:
                break
        return reached

    def replace_waypoints(self, waypoints: list[Target], *, start_index: int = 0) -> None:
        self.waypoints = list(waypoints)
        self.index = start_index
