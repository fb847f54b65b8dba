"""MissionController: the pure heart of the GCS (ARCHITECTURE.md, "The one seam that matters").

``controller.step(now_s, telemetry, observations) -> commands`` holds the shared exposure
belief and the planners, knows nothing about sockets, wall clocks or the simulator's truth,
and is deterministic for its seeds. Two fleets drive it: the in-process lockstep
:class:`sim.local.LocalFleet` and, over MAVLink, the GCS's fleet.

One step (ARCHITECTURE.md, "Data flow of one tick"):

1. footprints observed by the UAVs update the belief (coverage, sigma, mu); detected threat
   zones are added (k_tau);
2. a newly detected threat replans the UGV from the end of its committed prefix; the new route
   is sent as waypoints and reshapes the reward's corridor and the region graph;
3. every ``t_TA`` (or when the route or the team changed) regions are reassigned;
4. each active UAV whose planning period has come replans on its effective reward
   ``R_i = m_i R`` (its tree recycled) and gets new waypoints.

Methods (the exposure experiment's conditions, Table II): ``exposure`` is the paper's method;
``semantic`` plans the UGV on terrain traversability only, with a fixed high cost inside
detected threat zones and no exposure model (UAVs still scout, with the reward's exposure term
off); ``static`` never replans and has no UAVs; ``oracle`` plans once on a known exposure field
(given by the experiment driver) and has no UAVs.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planners.belief import BeliefParams, ExposureBelief, Footprint, Threat
from planners.coordination import (
    CoordinationParams,
    Coordinator,
    Regime,
    RegionGraph,
    build_regions,
    effective_rewards,
    sampling_weights,
)
from planners.errors import ValidationError
from planners.ipp import CycleStats, IppParams, IppPlanner
from planners.reward import RewardMap, RewardParams
from planners.terrain import TerrainMap, TerrainTable
from planners.ugv import NoPath, Route, UgvParams, UgvPlanner, route_waypoint_indices

__all__ = [
    "ControllerConfig",
    "Method",
    "MissionController",
    "Observation",
    "StepResult",
    "Telemetry",
    "UavPathCommand",
    "UgvRouteCommand",
]

FloatArray = NDArray[np.float64]


class Method(enum.Enum):
    EXPOSURE = "exposure"
    SEMANTIC = "semantic"
    STATIC = "static"
    ORACLE = "oracle"

    @classmethod
    def from_key(cls, key: str) -> Method:
        try:
            return cls(key.strip().lower().replace("-", "_"))
        except ValueError:
            names = ", ".join(m.value for m in cls)
            raise ValidationError(f"unknown method {key!r} (known: {names})") from None


@dataclass(frozen=True)
class ControllerConfig:
    """What the controller needs to know about the mission.

    start_cell, goal_cell : UGV start and goal ``[row, col]``.
    n_uavs : team size N (forced to 0 for the static and oracle methods).
    planning_period_s : how often each UAV replans (PARAMETERS.md: 5 s).
    uav_alt_m : commanded UAV altitude above home [m].
    semantic_threat_cost : for ``semantic``, the risk value (per beta) inside detected threat
        zones, as a multiple of the road's prior lambda_risk.
    replan_belief_change : for ``exposure``, also replan when the belief exposure of the route
        still ahead (sum of lambda_risk dt over its cells) has changed by more than this fraction
        since the route was planned (PARAMETERS.md, "ours, optional": 10%); 0 disables it. A
        replan that finds the same route sends nothing and only takes the new reference.
    seed : seeds the UAV planners' generators (one child seed per UAV).
    """

    start_cell: tuple[int, int]
    goal_cell: tuple[int, int]
    n_uavs: int = 3
    method: Method = Method.EXPOSURE
    belief: BeliefParams = field(default_factory=BeliefParams)
    ugv: UgvParams = field(default_factory=UgvParams)
    reward: RewardParams = field(default_factory=RewardParams)
    ipp: IppParams = field(default_factory=IppParams)
    coordination: CoordinationParams = field(default_factory=CoordinationParams)
    terrain_table: TerrainTable = field(default_factory=TerrainTable)
    planning_period_s: float = 5.0
    uav_alt_m: float = 120.0
    semantic_threat_cost: float = 20.0
    replan_belief_change: float = 0.10
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.replan_belief_change) and self.replan_belief_change >= 0):
            raise ValidationError(
                f"replan_belief_change must be >= 0 (0 disables), got {self.replan_belief_change}"
            )
        if self.n_uavs < 0:
            raise ValidationError(f"n_uavs must be >= 0, got {self.n_uavs}")
        if not (math.isfinite(self.planning_period_s) and self.planning_period_s > 0):
            raise ValidationError("planning_period_s must be > 0")


@dataclass(frozen=True)
class Telemetry:
    """One vehicle's state as the GCS sees it. ``vehicle`` 0 is the UGV, 1..N the UAVs.

    odometer_m : distance travelled since the start (used to know how far a UAV has flown
        along its last plan). ``active`` False marks a lost vehicle.
    waypoint_index : for the UGV, the index (in its last route command) of the waypoint it is
        driving to (MAVLink's MISSION_CURRENT); None if unknown (then it is inferred).
    """

    vehicle: int
    x_m: float
    y_m: float
    yaw_rad: float
    alt_m: float = 0.0
    odometer_m: float = 0.0
    active: bool = True
    waypoint_index: int | None = None


@dataclass(frozen=True, eq=False)
class Observation:
    """What a UAV's sensor reported: a footprint, with the observed base log-rates over its
    window (or None: coverage only), and the threat zones it detected. ``radius_m`` 0 carries
    detections only (no cell is observed)."""

    uav: int
    x_m: float
    y_m: float
    radius_m: float
    mu_obs: FloatArray | None = None
    threats: tuple[Threat, ...] = ()


@dataclass(frozen=True)
class UgvRouteCommand:
    """Drive this route: waypoints (world x, y) from the UGV's position to the goal.

    continues_from : for a replanned route, the index in the previous route command of this
        route's first waypoint (the one the UGV was driving to); None for the first route.
    """

    version: int
    waypoints_xy: tuple[tuple[float, float], ...]
    cells: NDArray[np.intp] = field(compare=False, repr=False)
    continues_from: int | None = None


@dataclass(frozen=True)
class UavPathCommand:
    """Fly these waypoints (world x, y, altitude above home)."""

    uav: int
    version: int
    waypoints_xyz: tuple[tuple[float, float, float], ...]
    stats: CycleStats | None = field(default=None, compare=False)


@dataclass(frozen=True)
class StepResult:
    ugv: UgvRouteCommand | None
    uavs: tuple[UavPathCommand, ...]
    replanned: bool
    new_threats: tuple[int, ...]


class MissionController:
    """Belief + planners -> commands (see the module docstring)."""

    def __init__(
        self,
        terrain: TerrainMap,
        config: ControllerConfig,
        *,
        known_rate: FloatArray | None = None,
    ) -> None:
        self.terrain = terrain
        self.config = config
        self.grid = terrain.grid
        method = config.method
        if method is Method.ORACLE and known_rate is None:
            raise ValidationError("the oracle method needs the known exposure field")
        self.n_uavs = 0 if method in (Method.STATIC, Method.ORACLE) else config.n_uavs
        self.belief = ExposureBelief.from_terrain(terrain, config.belief, config.terrain_table)
        speed = terrain.speed_fraction(config.terrain_table)
        floor = None if method is not Method.EXPOSURE else self.belief.lambda_risk_floor()
        self.ugv_planner = UgvPlanner(speed, self.grid.cell_size_m, config.ugv, lambda_floor=floor)
        self._known_rate = None if known_rate is None else np.asarray(known_rate, dtype=float)
        reward_params = config.reward
        self.rewards = RewardMap(
            self.grid, reward_params, passable=terrain.passable(config.terrain_table)
        )
        self.coordinator = Coordinator(config.coordination)
        rng = np.random.default_rng(config.seed)
        seeds = rng.integers(0, 2**63, size=max(self.n_uavs, 1))
        self.uav_planners = [
            IppPlanner(self.grid, np.random.default_rng(int(s)), config.ipp)
            for s in seeds[: self.n_uavs]
        ]
        self.route: Route | None = None
        self.route_version = 0
        self.regions: RegionGraph | None = None
        self._wp_idx: list[int] = []
        self._wp_xy: list[tuple[float, float]] = []
        self._leg = 0
        self._next_plan_s = [0.0] * self.n_uavs
        self._odometer_at_plan: list[float | None] = [None] * self.n_uavs
        self._plan_version = [0] * self.n_uavs
        self._dirty: list[tuple[slice, slice]] = []
        self._reward_stale = True
        self.replans = 0
        self.belief_replans = 0  # of ``replans``: those the belief-change trigger started
        self._route_dt: FloatArray = np.zeros(0)
        self._route_lam_ref: FloatArray = np.zeros(0)
        self._belief_moved = False
        self.detected: dict[int, float] = {}  # threat id -> mission time of detection
        self.plan_stats: list[CycleStats] = []

    # ---- the UGV's view of the belief ---------------------------------------------------------
    def _ugv_lambda(self) -> FloatArray:
        method = self.config.method
        if method is Method.ORACLE:
            assert self._known_rate is not None
            return self._known_rate
        if method is Method.STATIC:
            return self.belief.lambda_risk  # the prior: nothing is ever observed
        if method is Method.SEMANTIC:
            road_prior = math.exp(self.config.belief.mu0)
            lam = np.zeros(self.grid.shape)
            lam[self.belief.k_tau > 1.0] = self.config.semantic_threat_cost * road_prior
            return lam
        return self.belief.lambda_risk

    def _reward_layers(self) -> tuple[FloatArray, FloatArray]:
        if self.config.method is Method.SEMANTIC:  # no exposure model: exposure term off
            return self.belief.entropy, np.zeros(self.grid.shape)
        return self.belief.entropy, self.belief.lambda_risk

    # ---- helpers -------------------------------------------------------------------------------
    def _ugv_leg(self, t: Telemetry) -> int:
        """Index of the waypoint (of the last route command) the UGV is driving to."""
        n = len(self._wp_idx)
        if t.waypoint_index is not None:
            self._leg = min(max(int(t.waypoint_index), 0), n - 1)
            return self._leg
        # inferred: the nearest leg from the last known one on (legs are straight segments)
        best, best_d = self._leg, math.inf
        for j in range(max(self._leg, 1), min(n, self._leg + 8)):
            (ax, ay), (bx, by) = self._wp_xy[j - 1], self._wp_xy[j]
            vx, vy = bx - ax, by - ay
            L2 = vx * vx + vy * vy
            u = 0.0 if L2 == 0 else min(1.0, max(0.0, ((t.x_m - ax) * vx + (t.y_m - ay) * vy) / L2))
            d = math.hypot(ax + u * vx - t.x_m, ay + u * vy - t.y_m)
            if d < best_d - 1e-9:
                best, best_d = j, d
        self._leg = max(best, min(1, n - 1))
        return self._leg

    def _command(
        self, cells: NDArray[np.intp], wp_idx: list[int], continues_from: int | None = None
    ) -> UgvRouteCommand:
        assert self.route is not None
        self._wp_idx = wp_idx
        x, y = self.grid.cell_to_world(cells[wp_idx, 0], cells[wp_idx, 1])
        self._wp_xy = [(float(a), float(b)) for a, b in zip(x, y, strict=True)]
        self._leg = 0
        self.route_version += 1
        return UgvRouteCommand(self.route_version, tuple(self._wp_xy), cells, continues_from)

    def _simplify(self, cells: NDArray[np.intp]) -> list[int]:
        cost = self.ugv_planner.cost(self._ugv_lambda())
        idx = route_waypoint_indices(cells, cost, tolerance=self.config.ugv.waypoint_cost_tolerance)
        return [int(i) for i in idx]

    def _set_route(self, route: Route) -> None:
        self.route = route
        self._take_reference(route.cells)
        self.rewards.set_route(route.cells)
        self.regions = build_regions(self.grid, route.cells, self.config.coordination)

    def _take_reference(self, cells: NDArray[np.intp]) -> None:
        """Remember the route's step times and the belief along it (the trigger's reference)."""
        cells = np.asarray(cells, dtype=np.intp)
        self._route_dt = self.ugv_planner.evaluate_steps(cells)
        self._route_lam_ref = np.asarray(self._ugv_lambda())[cells[:-1, 0], cells[:-1, 1]]

    def _belief_changed(self) -> bool:
        """Has the belief exposure of the route still ahead moved by more than the threshold?"""
        assert self.route is not None
        j = self._leg
        s = self._wp_idx[j - 1] if j > 0 else 0
        cells = self.route.cells
        dt = self._route_dt[s:]
        if dt.size == 0:
            return False
        ref = float((self._route_lam_ref[s:] * dt).sum())
        lam = np.asarray(self._ugv_lambda())[cells[s:-1, 0], cells[s:-1, 1]]
        now = float((lam * dt).sum())
        return abs(now - ref) > self.config.replan_belief_change * ref

    def _replan(self, ugv: Telemetry, *, keep_if_same: bool = False) -> UgvRouteCommand | None:
        """Keep the waypoints of the next ``committed_prefix_m`` of the commanded route (the
        UGV drives on along the same legs, never back) and replan from the last one kept.
        ``keep_if_same``: if the new route is the old one, send nothing (take the reference)."""
        assert self.route is not None
        j = self._ugv_leg(ugv)
        wps, idx = self._wp_xy, self._wp_idx
        ahead = math.hypot(wps[j][0] - ugv.x_m, wps[j][1] - ugv.y_m)
        m = j
        while m + 1 < len(idx) and ahead < self.config.ugv.committed_prefix_m:
            ahead += math.hypot(wps[m + 1][0] - wps[m][0], wps[m + 1][1] - wps[m][1])
            m += 1
        old = self.route.cells
        start = idx[j - 1] if j > 0 else idx[0]
        end_cell = (int(old[idx[m], 0]), int(old[idx[m], 1]))
        suffix = self.ugv_planner.plan(end_cell, self.config.goal_cell, self._ugv_lambda())
        if isinstance(suffix, NoPath):
            return None
        cells = np.concatenate([old[start : idx[m]], suffix.cells], axis=0)
        if keep_if_same and np.array_equal(cells, old[start:]):
            self._take_reference(old)
            return None
        route = self.ugv_planner.evaluate(cells, self._ugv_lambda())
        self._set_route(
            Route(route.cells, route.time_s, route.exposure, route.cost, suffix.expanded)
        )
        kept = [i - start for i in idx[j : m + 1]]
        offset = idx[m] - start
        rest = [offset + i for i in self._simplify(suffix.cells)[1:]]
        return self._command(cells, kept + rest, continues_from=j)

    # ---- one step ------------------------------------------------------------------------------
    def step(
        self,
        now_s: float,
        telemetry: Sequence[Telemetry],
        observations: Sequence[Observation] = (),
    ) -> StepResult:
        """Advance the mission to ``now_s`` given what the vehicles reported; returns commands."""
        if not math.isfinite(now_s):
            raise ValidationError(f"mission time must be finite, got {now_s}")
        by_id = {t.vehicle: t for t in telemetry}
        method = self.config.method
        new_threats: list[int] = []
        for obs in observations:
            if method in (Method.STATIC, Method.ORACLE):
                continue
            # radius 0: detections only (their footprint was already applied or lost)
            fp = (
                Footprint.disc(self.grid, obs.x_m, obs.y_m, obs.radius_m)
                if obs.radius_m > 0
                else None
            )
            if fp is not None:
                mu = obs.mu_obs if method is Method.EXPOSURE else None
                self.belief.observe(fp, mu)
                self._dirty.append((fp.rows, fp.cols))
                self._belief_moved = True
            for threat in obs.threats:
                if self.belief.add_threat(threat):
                    new_threats.append(threat.threat_id)
                    self.detected.setdefault(threat.threat_id, now_s)
                    window = self.grid.disc_window(threat.x_m, threat.y_m, threat.radius_m)
                    if window is not None:
                        self._dirty.append((window[0], window[1]))
        ugv_cmd: UgvRouteCommand | None = None
        replanned = False
        ugv = by_id.get(0)
        if self.route is None:
            route = self.ugv_planner.plan(
                self.config.start_cell, self.config.goal_cell, self._ugv_lambda()
            )
            if isinstance(route, NoPath):
                raise ValidationError(f"no UGV route from start to goal: {route.reason}")
            self._set_route(route)
            ugv_cmd = self._command(route.cells, self._simplify(route.cells))
        elif ugv is not None and ugv.active:
            self._ugv_leg(ugv)
            if new_threats and method in (Method.EXPOSURE, Method.SEMANTIC):
                ugv_cmd = self._replan(ugv)
                if ugv_cmd is not None:
                    self.replans += 1
                    replanned = True
            elif (
                self._belief_moved
                and method is Method.EXPOSURE
                and self.config.replan_belief_change > 0
                and self._belief_changed()
            ):
                ugv_cmd = self._replan(ugv, keep_if_same=True)
                if ugv_cmd is not None:
                    self.replans += 1
                    self.belief_replans += 1
                    replanned = True
            self._belief_moved = False
        uav_cmds = self._plan_uavs(now_s, by_id)
        return StepResult(ugv_cmd, tuple(uav_cmds), replanned, tuple(new_threats))

    def _plan_uavs(self, now_s: float, by_id: dict[int, Telemetry]) -> list[UavPathCommand]:
        if self.n_uavs == 0:
            return []
        due = [
            i
            for i in range(self.n_uavs)
            if (t := by_id.get(i + 1)) is not None
            and t.active
            and now_s >= self._next_plan_s[i] - 1e-9
        ]
        if not due:
            return []
        # bring the reward up to date with what was observed since the last cycle
        H, lam = self._reward_layers()
        if self._reward_stale or len(self._dirty) > 256:
            self.rewards.set_belief(H, lam)
        elif self._dirty:
            self.rewards.set_belief(H, lam, windows=self._dirty)
        self._dirty.clear()
        self._reward_stale = False
        poses = [
            (t.x_m, t.y_m, t.yaw_rad) if (t := by_id.get(i + 1)) is not None and t.active else None
            for i in range(self.n_uavs)
        ]
        assert self.regions is not None
        own = self.coordinator.update(now_s, self.regions, poses)
        R = np.asarray(self.rewards.values)
        regime = self.config.coordination.regime
        eff = effective_rewards(R, self.coordinator.masks())
        weights = (
            sampling_weights(
                self.regions, own, R, outside=self.config.coordination.sampling_bias_outside
            )
            if regime is Regime.SAMPLING_BIAS
            else None
        )
        cmds = []
        for i in due:
            t = by_id[i + 1]
            last = self._odometer_at_plan[i]
            plan = self.uav_planners[i].plan(
                pose=(t.x_m, t.y_m, t.yaw_rad),
                reward=np.asarray(eff[i], dtype=np.float64),
                sampling_weights=None if weights is None else weights[i],
                flown_m=None if last is None else max(0.0, t.odometer_m - last),
            )
            self._odometer_at_plan[i] = t.odometer_m
            self._next_plan_s[i] = now_s + self.config.planning_period_s
            self._plan_version[i] += 1
            self.plan_stats.append(plan.stats)
            alt = self.config.uav_alt_m
            cmds.append(
                UavPathCommand(
                    i + 1,
                    self._plan_version[i],
                    tuple((float(x), float(y), alt) for x, y in plan.waypoints),
                    plan.stats,
                )
            )
        return cmds
