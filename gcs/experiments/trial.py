"""One paired trial: its world and ground truth (shared by every condition), one condition flown
in the lockstep fleet, its metrics."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from gcs.clock import WallClock
from gcs.controller import ControllerConfig, Method, MissionController
from gcs.experiments.spec import Condition, ExperimentSpec
from gcs.worlds import load_world, random_start_goal
from planners.bayes import BayesParams
from planners.belief import ExposureBelief
from planners.coordination import CoordinationParams
from planners.errors import ValidationError
from planners.ipp import IppParams
from planners.metrics import trial_metrics
from planners.reward import RewardParams
from planners.terrain import TerrainMap
from planners.ugv import NoPath, UgvPlanner
from sim.local import FleetParams, LocalFleet, run_trial
from sim.world import WorldParams, sample_ground_truth


def load_terrain(spec: ExperimentSpec) -> TerrainMap:
    """The experiment's world (:func:`gcs.worlds.load_world`, cached)."""
    if spec.osm is not None:
        return load_world(osm_file=spec.osm, bbox=spec.bbox)
    mapping = 2 if spec.road_mapping is None else spec.road_mapping
    return load_world(seed=spec.world_seed, size_m=spec.world_size_m, road_mapping=mapping)


@dataclass(frozen=True, eq=False)
class TrialSetup:
    start: tuple[int, int]
    goal: tuple[int, int]
    uav_poses: tuple[tuple[float, float, float], ...]
    truth: Any  # sim.world.GroundTruth
    initial_route: np.ndarray


def setup_trial(spec: ExperimentSpec, terrain: TerrainMap, k: int, max_uavs: int) -> TrialSetup:
    """The draw of trial ``k`` (same for every condition of the experiment), under the spec's
    setup (:class:`~gcs.experiments.spec.SetupParams`)."""
    setup = spec.setup
    rng = np.random.default_rng([spec.seed, k])
    g = terrain.grid
    start, goal = random_start_goal(terrain, rng, spec.start_goal_m)
    belief = ExposureBelief.from_terrain(terrain)
    planner = UgvPlanner(terrain.speed_fraction(), g.cell_size_m)
    route = planner.plan(start, goal, belief.lambda_risk)
    if isinstance(route, NoPath):  # cannot happen within one component; be explicit anyway
        raise ValidationError(f"trial {k}: {route.reason}")
    sx, sy = g.cell_to_world(*start)
    poses = []
    x0, y0, x1, y1 = g.bounds_xy
    for _ in range(max_uavs):
        if setup.uav_start == "uniform":
            x, y = float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1))
        else:
            r = spec.uav_spread_m * math.sqrt(rng.uniform())
            a = rng.uniform(-math.pi, math.pi)
            x, y = float(sx) + r * math.cos(a), float(sy) + r * math.sin(a)
        poses.append((x, y, float(rng.uniform(-math.pi, math.pi))))
    routes = [route.cells]
    if setup.threats_on == "compared":
        # the terrain-semantic method starts on the time-optimal route (no exposure model);
        # taken whatever the file's conditions, so every experiment on a seed draws the same
        fastest = planner.plan(start, goal, np.zeros(g.shape))
        assert not isinstance(fastest, NoPath)  # the same cells as the route above
        if not np.array_equal(fastest.cells, route.cells):
            routes.append(fastest.cells)
    gx, gy = g.cell_to_world(*goal)
    truth = sample_ground_truth(
        terrain,
        routes,
        rng,
        WorldParams(
            n_threats=setup.n_threats,
            min_on_route=setup.min_on_route,
            radius_m=setup.threat_radius_m,
            multiplier=setup.threat_multiplier,
            detection=setup.detection,
        ),
        keep_clear_xy=((float(sx), float(sy)), (float(gx), float(gy)))
        if setup.threats_clear_of_ends
        else (),
    )
    return TrialSetup(start, goal, tuple(poses), truth, route.cells)


def _bayes_params(spec: ExperimentSpec) -> BayesParams:
    """What the measurement-likelihood belief assumes of the zones: the setup's count, mean
    radius and detection rule, the world's soft edge (what the trial's world is drawn with)."""
    setup = spec.setup
    return BayesParams(
        expected_zones=float(max(setup.n_threats, 1)),
        zone_radius_m=sum(setup.threat_radius_m) / 2,
        detection=setup.detection,
        zone_edge_m=WorldParams().soft_edge_m,
    )


def run_trial_condition(spec: ExperimentSpec, condition: Condition, k: int) -> dict[str, Any]:
    """Run condition ``condition`` on trial ``k``; returns one results row (plus the series)."""
    return run_trial_full(spec, condition, k)[0]


def run_trial_full(
    spec: ExperimentSpec, condition: Condition, k: int
) -> tuple[dict[str, Any], MissionController, Any, TrialSetup, TerrainMap]:
    """:func:`run_trial_condition` that also returns the controller, the trial log, the trial
    draw and the terrain (for pictures of a trial)."""

    wall = WallClock()
    terrain = load_terrain(spec)
    max_uavs = max(c.uavs for c in spec.conditions)
    setup = setup_trial(spec, terrain, k, max_uavs)
    uavs = 0 if condition.method in (Method.STATIC, Method.ORACLE) else condition.uavs
    config = ControllerConfig(
        start_cell=setup.start,
        goal_cell=setup.goal,
        n_uavs=uavs,
        method=condition.method,
        reward=RewardParams(
            kind=condition.reward,
            lambda_over_passable=spec.setup.lambda_over_passable,
            **dict(condition.reward_params),
        ),
        coordination=CoordinationParams(regime=condition.regime),
        ipp=IppParams(**dict(condition.ipp_params)),
        belief=spec.belief,
        seed=int(np.random.default_rng([spec.seed, k, 1]).integers(2**62)),
        belief_model=condition.belief_model,
        sensor=spec.sensor_of(condition),
        bayes=replace(_bayes_params(spec), **dict(condition.bayes_params)),
    )
    if condition.replan_belief_change is not None:
        config = replace(config, replan_belief_change=condition.replan_belief_change)
    if condition.semantic_threat_cost is not None:
        config = replace(config, semantic_threat_cost=condition.semantic_threat_cost)
    truth = setup.truth
    known = truth.rate() if condition.method is Method.ORACLE else None
    controller = MissionController(terrain, config, known_rate=known)
    fleet_params = FleetParams(
        observed_rate=spec.observed_rate,
        sensor=spec.sensor_of(condition),
        sharing=spec.sharing_of(condition),
    )
    ugv_x, ugv_y = terrain.grid.cell_to_world(*setup.start)
    fleet = LocalFleet(
        terrain.grid,
        truth,
        terrain.speed_fraction(),
        (float(ugv_x), float(ugv_y)),
        list(setup.uav_poses[:uavs]),
        fleet_params,
        stream=(spec.seed, k),
    )
    h0 = controller.belief.entropy.copy()
    log = run_trial(controller, fleet, max_time_s=spec.max_time_s)
    assert log.first_seen_s is not None  # run_trial always sets it
    rate = truth.rate()
    m = trial_metrics(
        grid=terrain.grid,
        times_s=np.array(log.times_s),
        ugv_xy=np.array(log.ugv_xy),
        dt_s=fleet_params.dt_s,
        true_rate=rate,
        base_rate=truth.base_rate,
        threats=truth.threats,
        first_seen_s=log.first_seen_s,
        seen_by=log.seen_by if uavs else None,
        entropy_initial=h0,
        entropy_final=np.asarray(controller.belief.entropy),
        detections_s=log.detections_s,
        beta_s=config.ugv.beta_s,
        reached_goal=log.reached_goal,
    )
    # cumulative exposure every 10 s (Fig. 4)
    xy = np.array(log.ugv_xy)
    r, c = terrain.grid.world_to_cell(xy[:, 0], xy[:, 1], clip=True)
    cum = np.cumsum(rate[r, c]) * fleet_params.dt_s
    every = max(1, int(round(10.0 / fleet_params.dt_s)))
    row: dict[str, Any] = {
        "condition": condition.name,
        "trial": k,
        "method": condition.method.value,
        "uavs": uavs,
        "reward": condition.reward.value,
        "regime": condition.regime.value,
        **m.as_dict(),
        "replans": log.replans,
        "belief_replans": log.belief_replans,
        # real zones detected (a noisy sensor's false alarms are detections of ids no zone has)
        "detected": sum(t.threat_id in log.detections_s for t in truth.threats),
        "plan_cycles": log.plan_cycles,
        "wall_s": wall.now(),
        "cum_exposure": [float(v) for v in cum[every - 1 :: every]],
    }
    return row, controller, log, setup, terrain


# ---- running many ---------------------------------------------------------------------------
