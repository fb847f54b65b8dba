"""LocalFleet: every vehicle stepped in lockstep in-process with the mission controller.

No sockets, no clock: the fleet advances simulated time in fixed steps ``dt_s``; after each
step the controller gets the vehicles' telemetry and what the UAV sensors saw, and its
commands are applied before the next step. Vehicles use the same kinematic models
(:mod:`sim.vehicles`) and sensor model as the MAVLink simulator:

* nadir sensor: every ``sensor_period_s`` each UAV observes a disc of ``footprint_radius_m``
  under it; it reports the base log-rates over the footprint's window (``observed_rate="true"``:
  the true log-rates, threat amplification included) and the threat zones the world's
  detection rule gives (PARAMETERS.md), through the sensor model of :mod:`sim.sensor`
  (``FleetParams.sensor``; noise-free by default: exactly the truth). Each UAV's sensor draws
  from its own stream, seeded by the model's seed, ``stream`` and the UAV's index.
* sharing (``FleetParams.sharing``, :class:`SharingParams`): a UAV's observation reaches the
  controller ``delay_s`` later plus an exponential delay of mean ``jitter_s``, in the order it
  was made (a link keeps its order), and is lost with probability ``loss``, each UAV on a
  stream of its own; by default at once and always (the paper's instantaneous, lossless
  sharing: no random number drawn).

:func:`run_trial` drives one mission to its end (UGV at its goal, or ``max_time_s``) and
returns a :class:`TrialLog` with what the metrics need.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gcs.controller import MissionController, Observation, StepResult, Telemetry
from planners.belief import Footprint
from planners.errors import ValidationError
from planners.grid import Grid
from sim.sensor import SensorModel, SensorNoise
from sim.vehicles import (
    FixedWingParams,
    Target,
    UgvParams,
    VehicleState,
    WaypointFollower,
    fixed_wing_step,
    ugv_follow,
)
from sim.world import GroundTruth

__all__ = ["OBSERVED_RATES", "FleetParams", "LocalFleet", "SharingParams", "TrialLog", "run_trial"]

# what the footprint's log-rates are: "base" the base exposure (PARAMETERS.md), "true" the
# true exposure, threat amplification included (a sensor that measures the hazard itself)
OBSERVED_RATES = ("base", "true")


@dataclass(frozen=True)
class SharingParams:
    """How the UAVs' observations reach the controller (module docstring)."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf:
                raise ValidationError(f"sharing.{name} must be a finite number >= 0, got {v!r}")
        v = self.loss
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1:
            raise ValidationError(f"sharing.loss must be in [0, 1), got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValidationError(f"sharing.seed must be an integer >= 0, got {self.seed!r}")

    @property
    def instant(self) -> bool:
        """At once and lossless (the paper's sharing)."""
        return self.delay_s == 0 and self.jitter_s == 0 and self.loss == 0


@dataclass(frozen=True)
class FleetParams:
    dt_s: float = 0.5
    sensor_period_s: float = 1.0
    footprint_radius_m: float = 200.0
    uav: FixedWingParams = field(default_factory=FixedWingParams)
    ugv: UgvParams = field(default_factory=UgvParams)
    uav_acceptance_m: float = 40.0
    goal_tolerance_m: float = 15.0
    observed_rate: str = "base"
    sensor: SensorModel = field(default_factory=SensorModel)
    sharing: SharingParams = field(default_factory=SharingParams)

    def __post_init__(self) -> None:
        if self.observed_rate not in OBSERVED_RATES:
            raise ValidationError(
                f"observed_rate must be one of {', '.join(OBSERVED_RATES)}, "
                f"got {self.observed_rate!r}"
            )


@dataclass
class TrialLog:
    """What happened in one trial (sampled every fleet step)."""

    times_s: list[float] = field(default_factory=list)
    ugv_xy: list[tuple[float, float]] = field(default_factory=list)
    uav_xy: list[list[tuple[float, float]]] = field(default_factory=list)
    first_seen_s: NDArray[np.float64] | None = None  # per cell, by any UAV (inf = never)
    seen_by: NDArray[np.int16] | None = None  # (N, rows, cols) footprint counts per UAV
    detections_s: dict[int, float] = field(default_factory=dict)
    replans: int = 0
    belief_replans: int = 0  # of ``replans``: started by the belief-change trigger
    reached_goal: bool = False
    end_s: float = 0.0
    initial_route: NDArray[np.intp] | None = None
    final_route: NDArray[np.intp] | None = None
    plan_cycles: int = 0


class LocalFleet:
    """The vehicles of one trial, stepped in-process."""

    def __init__(
        self,
        grid: Grid,
        truth: GroundTruth,
        speed_fraction: NDArray[np.float64],
        ugv_start_xy: tuple[float, float],
        uav_starts: list[tuple[float, float, float]],
        params: FleetParams | None = None,
        *,
        stream: tuple[int, ...] = (),
    ) -> None:
        self.grid = grid
        self.truth = truth
        self.speed = speed_fraction
        self.p = params or FleetParams()
        self.t = 0.0
        self.ugv = VehicleState(ugv_start_xy[0], ugv_start_xy[1], 0.0)
        self.uavs = [
            VehicleState(x, y, yaw, 120.0, self.p.uav.airspeed_m_s) for x, y, yaw in uav_starts
        ]
        self.ugv_follow = WaypointFollower([], 0.0)
        self.uav_follow = [WaypointFollower([], self.p.uav_acceptance_m) for _ in self.uavs]
        self._next_sense = 0.0
        n = len(self.uavs)
        self._observed = (
            truth.base_log_rate if self.p.observed_rate == "base" else np.log(truth.rate())
        )
        self.sensors = [SensorNoise(self.p.sensor, i + 1, stream=stream) for i in range(n)]
        sh = self.p.sharing
        self._links = (
            None
            if sh.instant
            else [np.random.default_rng([sh.seed, *stream, i + 1]) for i in range(n)]
        )
        self._in_flight: list[collections.deque[tuple[float, Observation]]] = [
            collections.deque() for _ in range(n)
        ]
        self.observations_lost = 0  # by the links (SharingParams.loss)
        self.seen_by = np.zeros((n, *grid.shape), dtype=np.int16)
        self.first_seen = np.full(grid.shape, np.inf)

    def telemetry(self) -> list[Telemetry]:
        out = [
            Telemetry(
                0,
                self.ugv.x_m,
                self.ugv.y_m,
                self.ugv.yaw_rad,
                0.0,
                self.ugv.odometer_m,
                waypoint_index=self.ugv_follow.index,
            )
        ]
        for i, s in enumerate(self.uavs):
            out.append(Telemetry(i + 1, s.x_m, s.y_m, s.yaw_rad, s.alt_m, s.odometer_m))
        return out

    def apply(self, result: object) -> None:
        assert isinstance(result, StepResult)
        if result.ugv is not None:
            self.ugv_follow.replace_waypoints([Target(x, y) for x, y in result.ugv.waypoints_xy])
        for cmd in result.uavs:
            f = self.uav_follow[cmd.uav - 1]
            f.replace_waypoints([Target(x, y, z) for x, y, z in cmd.waypoints_xyz])

    def step(self) -> list[Observation]:
        """Advance all vehicles by ``dt_s``; returns the sensor observations made."""
        dt = self.p.dt_s
        self.t += dt
        self.ugv, _ = ugv_follow(
            self.ugv, self.ugv_follow, dt, self.p.ugv, grid=self.grid, speed_fraction=self.speed
        )
        for i, s in enumerate(self.uavs):
            f = self.uav_follow[i]
            self.uavs[i] = fixed_wing_step(s, f.current, dt, self.p.uav)
            f.update(self.uavs[i], pass_behind=True)
        obs: list[Observation] = []
        if self.t + 1e-9 >= self._next_sense:
            self._next_sense += self.p.sensor_period_s
            r = self.p.footprint_radius_m
            for i, s in enumerate(self.uavs):
                fp = Footprint.disc(self.grid, s.x_m, s.y_m, r)
                if fp is None:
                    continue
                mu = self._observed[fp.rows, fp.cols]
                self.seen_by[i, fp.rows, fp.cols] += fp.mask
                first = self.first_seen[fp.rows, fp.cols]
                first[fp.mask & np.isinf(first)] = self.t
                zones = self.truth.detect(s.x_m, s.y_m, r)
                reach = [self.truth.detect_reach_m(t, r) for t in zones]
                look = self.sensors[i].look(s.x_m, s.y_m, r, mu, zones, reach)
                obs.append(
                    Observation(
                        i + 1, s.x_m, s.y_m, r, look.log_rates, look.threats, look.confidences
                    )
                )
        return obs if self._links is None else self._share(obs)

    def _share(self, made: list[Observation]) -> list[Observation]:
        """The observations that reach the controller by now: those made now go onto their
        UAV's link (lost, or due after its delay, never before the one ahead of them)."""
        assert self._links is not None
        sh = self.p.sharing
        for o in made:
            rng, queue = self._links[o.uav - 1], self._in_flight[o.uav - 1]
            if sh.loss > 0 and rng.random() < sh.loss:
                self.observations_lost += 1
                continue
            due = self.t + sh.delay_s
            if sh.jitter_s > 0:
                due += float(rng.exponential(sh.jitter_s))
            if queue:
                due = max(due, queue[-1][0])
            queue.append((due, o))
        out: list[Observation] = []
        for queue in self._in_flight:
            while queue and queue[0][0] <= self.t + 1e-9:
                out.append(queue.popleft()[1])
        return out


def run_trial(
    controller: MissionController,
    fleet: LocalFleet,
    *,
    max_time_s: float = 1500.0,
) -> TrialLog:
    """Drive one mission in lockstep until the UGV reaches its goal (or ``max_time_s``)."""
    log = TrialLog(uav_xy=[[] for _ in fleet.uavs])
    g = fleet.grid
    gx, gy = g.cell_to_world(*controller.config.goal_cell)
    result = controller.step(0.0, fleet.telemetry(), [])
    fleet.apply(result)
    log.initial_route = None if controller.route is None else controller.route.cells.copy()
    observations: list[Observation] = []
    while fleet.t < max_time_s:
        observations = fleet.step()
        log.times_s.append(fleet.t)
        log.ugv_xy.append((fleet.ugv.x_m, fleet.ugv.y_m))
        for i, s in enumerate(fleet.uavs):
            log.uav_xy[i].append((s.x_m, s.y_m))
        if (
            math.hypot(fleet.ugv.x_m - float(gx), fleet.ugv.y_m - float(gy))
            <= fleet.p.goal_tolerance_m
        ):
            log.reached_goal = True
            break
        result = controller.step(fleet.t, fleet.telemetry(), observations)
        fleet.apply(result)
    log.end_s = fleet.t
    log.first_seen_s = fleet.first_seen
    log.seen_by = fleet.seen_by
    log.detections_s = dict(controller.detected)
    log.replans = controller.replans
    log.belief_replans = controller.belief_replans
    log.final_route = None if controller.route is None else controller.route.cells.copy()
    log.plan_cycles = len(controller.plan_stats)
    return log
