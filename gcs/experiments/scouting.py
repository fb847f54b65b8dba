"""Scouting runs: N UAVs plan and fly informative paths ahead of the UGV, on a threat-free world.

What ``outrider scout`` runs: the mission controller (:class:`gcs.controller.MissionController`,
the same one the live GCS and the experiments drive) and the lockstep fleet
(:class:`sim.local.LocalFleet`), stepped by :func:`sim.local.run_trial` for ``duration_s`` of
mission time on the procedural world of ``seed``. The UGV drives from the world's automatic
start to its goal (:func:`gcs.worlds.default_start_goal`); the ground truth has its base
exposure field and no threat zones, so the route never changes for a threat and what is
measured is the scouting itself: how much the UAVs sense, how much of it twice (redundancy,
the coordination regime's job), how much of the UGV's route. UAVs start on a circle of
``start_spread_m`` around the UGV's start, evenly spaced, heading toward its goal.

Deterministic: the world, the truth and the planners draw from ``seed``, ``truth_seed`` and
``plan_seed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.controller import ControllerConfig, Method, MissionController
from gcs.files import atomic_output
from gcs.worlds import default_start_goal, load_world
from planners.coordination import CoordinationParams, Regime
from planners.errors import ValidationError
from planners.ipp import IppParams
from planners.reward import RewardKind, RewardParams
from planners.terrain import TerrainMap
from sim.local import FleetParams, LocalFleet, run_trial
from sim.vehicles import FixedWingParams
from sim.world import WorldParams, sample_ground_truth

__all__ = ["ScoutConfig", "ScoutResult", "plot_scouting", "run_scouting"]


@dataclass(frozen=True)
class ScoutConfig:
    """One scouting run (see the module docstring).

    seed : procedural world seed.
    uavs : team size N (1..16).
    regime, reward : coordination regime and reward formulation.
    duration_s : mission time to fly [s].
    period_s : each UAV's planning period [s].
    airspeed_m_s : UAV airspeed [m/s].
    samples : tree samples per planning cycle (fresh and recycled trees alike).
    plan_seed, truth_seed : seeds of the planners and of the base exposure field.
    start_spread_m : radius of the circle the UAVs start on, around the UGV's start [m].
    """

    seed: int = 0
    uavs: int = 3
    regime: Regime = Regime.SOFT
    reward: RewardKind = RewardKind.GATED
    duration_s: float = 120.0
    period_s: float = 5.0
    airspeed_m_s: float = 30.0
    samples: int = 150
    plan_seed: int = 0
    truth_seed: int = 0
    start_spread_m: float = 800.0

    def __post_init__(self) -> None:
        if not 1 <= self.uavs <= 16:
            raise ValidationError(f"--uavs must be 1..16, got {self.uavs}")
        for name in ("duration_s", "period_s", "airspeed_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                flag = name.rsplit("_", 1)[0].replace("_m", "").replace("_", "-")
                raise ValidationError(f"--{flag} must be > 0, got {v}")
        if not (math.isfinite(self.start_spread_m) and self.start_spread_m >= 0):
            raise ValidationError(f"start spread must be >= 0 m, got {self.start_spread_m}")
        if self.samples < 1:
            raise ValidationError(f"--samples must be >= 1, got {self.samples}")


@dataclass
class ScoutResult:
    terrain: TerrainMap
    route_cells: np.ndarray  # the UGV's route at the start (planned on the prior)
    flown: list[np.ndarray]  # per UAV: (k, 2) positions, x/y [m], one per fleet step
    planned: list[np.ndarray]  # per UAV: (m, 2) waypoints it had still to fly at the end
    observed_by: np.ndarray  # (N, rows, cols) bool: cells each UAV's footprint covered
    owner_map: np.ndarray  # (rows, cols) owning UAV index of each cell at the end (-1: none)
    reward_final: np.ndarray
    ugv_xy: np.ndarray  # (k, 2) the UGV's positions
    stats: dict[str, Any] = field(default_factory=dict)


def _uav_starts(
    terrain: TerrainMap, start: tuple[int, int], goal: tuple[int, int], n: int, spread_m: float
) -> list[tuple[float, float, float]]:
    g = terrain.grid
    sx, sy = g.cell_to_world(*start)
    gx, gy = g.cell_to_world(*goal)
    heading = math.atan2(float(gy - sy), float(gx - sx))
    poses = []
    for i in range(n):
        a = heading + math.pi / 2 + 2 * math.pi * i / n
        poses.append((float(sx) + spread_m * math.cos(a), float(sy) + spread_m * math.sin(a)))
    return [(x, y, heading) for x, y in poses]


def run_scouting(config: ScoutConfig) -> ScoutResult:
    """Fly one scouting run (deterministic for the seeds in ``config``)."""
    terrain = load_world(seed=config.seed)
    g = terrain.grid
    start, goal = default_start_goal(terrain)
    ipp = replace(IppParams(), n_samples=config.samples, n_samples_recycled=config.samples)
    controller = MissionController(
        terrain,
        ControllerConfig(
            start_cell=start,
            goal_cell=goal,
            n_uavs=config.uavs,
            method=Method.EXPOSURE,
            reward=RewardParams(kind=config.reward),
            ipp=ipp,
            coordination=CoordinationParams(regime=config.regime),
            planning_period_s=config.period_s,
            seed=config.plan_seed,
        ),
    )
    # the base exposure field alone (no threat zones, so the route cells it is drawn for do
    # not matter)
    truth = sample_ground_truth(
        terrain,
        np.array([start, goal], dtype=np.intp),
        np.random.default_rng(config.truth_seed),
        WorldParams(n_threats=0, min_on_route=0),
    )
    ux, uy = g.cell_to_world(*start)
    fleet = LocalFleet(
        g,
        truth,
        terrain.speed_fraction(),
        (float(ux), float(uy)),
        _uav_starts(terrain, start, goal, config.uavs, config.start_spread_m),
        FleetParams(uav=FixedWingParams(airspeed_m_s=config.airspeed_m_s)),
    )
    h0 = float(np.asarray(controller.belief.entropy).sum())
    log = run_trial(controller, fleet, max_time_s=config.duration_s)
    assert log.seen_by is not None  # run_trial always sets it
    if log.initial_route is None:
        raise ValidationError(f"{terrain.source}: no UGV route from {start} to {goal}")
    route = log.initial_route
    observed: NDArray[np.bool_] = np.asarray(log.seen_by) > 0
    any_obs: NDArray[np.bool_] = np.asarray(observed.any(axis=0))
    multi = observed.sum(axis=0) > 1
    route_obs = any_obs[route[:, 0], route[:, 1]]
    own = controller.coordinator.ownership
    owner = np.full(g.shape, -1, np.int16) if own is None else np.asarray(own.cell_owner)
    km2 = g.cell_size_m**2 / 1e6
    stats = {
        "world": terrain.source,
        "uavs": config.uavs,
        "regime": config.regime.value,
        "reward": config.reward.value,
        "duration_s": config.duration_s,
        "mission_s": log.end_s,
        "cycles": log.plan_cycles,
        "observed_km2": float(any_obs.sum() * km2),
        "redundant_share": float(multi.sum() / max(1, any_obs.sum())),
        "route_covered_share": float(route_obs.mean()),
        "entropy_reduction_share": float(
            1.0 - float(np.asarray(controller.belief.entropy).sum()) / h0
        ),
        "per_uav_observed_km2": [float(o.sum() * km2) for o in observed],
        "ugv_driven_m": float(fleet.ugv.odometer_m),
        "regions": 0 if controller.regions is None else int(controller.regions.n_regions),
        "assignments": controller.coordinator.n_assignments,
    }
    planned = [
        np.array([(w.x_m, w.y_m) for w in f.waypoints[f.index :]], dtype=float).reshape(-1, 2)
        for f in fleet.uav_follow
    ]
    return ScoutResult(
        terrain=terrain,
        route_cells=route,
        flown=[np.array(xy, dtype=float).reshape(-1, 2) for xy in log.uav_xy],
        planned=planned,
        observed_by=observed,
        owner_map=owner,
        reward_final=np.array(controller.rewards.values),
        ugv_xy=np.array(log.ugv_xy, dtype=float).reshape(-1, 2),
        stats=stats,
    )


def plot_scouting(result: ScoutResult, path: Path) -> Path:
    """Two panels: the reward at the end with flown (solid) and still planned (dotted) paths;
    region ownership with the cells seen by more than one UAV in red. Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = result.terrain.grid
    x0, y0, x1, y1 = g.bounds_xy
    ext = (0.0, (x1 - x0) / 1e3, 0.0, (y1 - y0) / 1e3)
    fig, axes = plt.subplots(1, 2, figsize=(14, 7), constrained_layout=True)
    axes[0].imshow(result.reward_final, cmap="viridis", extent=ext)
    axes[0].set_title("reward at the end, with flown (solid) and planned (dotted) paths")
    own = result.owner_map.astype(float)
    axes[1].imshow(
        np.where(own < 0, np.nan, own), cmap="tab10", vmin=0, vmax=9, extent=ext, alpha=0.35
    )
    axes[1].imshow(
        np.where(result.observed_by.sum(axis=0) > 1, 1.0, np.nan),
        cmap="Reds",
        vmin=0,
        vmax=1.5,
        extent=ext,
    )
    axes[1].set_title("region ownership; red = observed by more than one UAV")
    colours = plt.get_cmap("tab10")
    for ax in axes:
        rc = result.route_cells
        ax.plot(
            (rc[:, 1] + 0.5) * g.cell_size_m / 1e3,
            (g.rows - rc[:, 0] - 0.5) * g.cell_size_m / 1e3,
            "k-",
            lw=2,
            label="UGV route",
        )
        u = result.ugv_xy
        if len(u):
            ax.plot((u[:, 0] - x0) / 1e3, (u[:, 1] - y0) / 1e3, "w-", lw=3, label="UGV driven")
        for i, (f, p) in enumerate(zip(result.flown, result.planned, strict=True)):
            ax.plot(
                (f[:, 0] - x0) / 1e3,
                (f[:, 1] - y0) / 1e3,
                "-",
                color=colours(i),
                lw=1.8,
                label=f"UAV {i + 1}",
            )
            ax.plot((p[:, 0] - x0) / 1e3, (p[:, 1] - y0) / 1e3, ":", color=colours(i), lw=1.2)
        ax.set_xlabel("east [km]")
        ax.set_ylabel("north [km]")
    axes[0].legend(loc="lower right", fontsize=8)
    s = result.stats
    fig.suptitle(
        f"{s['world']}: {s['uavs']} UAVs, {s['regime']} coordination, {s['reward']} "
        f"reward, {s['duration_s']:.0f} s: redundant {100 * s['redundant_share']:.1f}%, "
        f"route covered {100 * s['route_covered_share']:.0f}%"
    )
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return path
