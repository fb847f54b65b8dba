"""``outrider scout``: N UAVs plan and fly informative paths ahead of the UGV's route.

A lockstep loop on a fixed UGV route (planned on the prior; no threats): every planning period
each UAV replans (recycling its tree) on its effective reward ``R_i = m_i R`` under the chosen
coordination regime, flies ``airspeed x period`` metres of its plan, and its footprint updates
the shared belief; the reward is recomputed and regions are reassigned every t_TA. It exercises
the planners end to end for N = 1..6 and writes a picture; the full mission (UGV driving,
threats, replanning) is the mission controller's job.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.worlds import load_world
from planners.belief import ExposureBelief, Footprint
from planners.coordination import (
    CoordinationParams,
    Coordinator,
    Regime,
    build_regions,
    effective_rewards,
    sampling_weights,
)
from planners.errors import ValidationError
from planners.ipp import IppParams, IppPlanner
from planners.reward import RewardKind, RewardMap, RewardParams
from planners.terrain import TerrainClass, TerrainMap
from planners.ugv import NoPath, UgvPlanner


@dataclass(frozen=True)
class ScoutConfig:
    seed: int = 0
    uavs: int = 3
    regime: Regime = Regime.SOFT
    reward: RewardKind = RewardKind.GATED
    duration_s: float = 120.0
    period_s: float = 5.0
    airspeed_m_s: float = 30.0
    samples: int = 150
    plan_seed: int = 0
    start_spread_m: float = 800.0
    out: Path | None = Path("runs/scout.png")
    as_json: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.uavs <= 16:
            raise ValidationError(f"--uavs must be 1..16, got {self.uavs}")
        for name in ("duration_s", "period_s", "airspeed_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValidationError(f"--{name.rsplit('_', 1)[0].replace('_', '-')} must be > 0")
        if self.samples < 1:
            raise ValidationError("--samples must be >= 1")


@dataclass
class ScoutResult:
    terrain: TerrainMap
    route_cells: np.ndarray
    flown: list[np.ndarray]
    planned: list[np.ndarray]
    observed_by: np.ndarray  # (N, rows, cols) bool: cells each UAV's footprint covered
    owner_map: np.ndarray
    reward_final: np.ndarray
    stats: dict[str, Any] = field(default_factory=dict)


def run_scouting(config: ScoutConfig) -> ScoutResult:
    """The lockstep scouting loop (deterministic for the seeds in ``config``)."""
    terrain = load_world(seed=config.seed)
    g = terrain.grid
    belief = ExposureBelief.from_terrain(terrain)
    passable = terrain.passable()
    road = passable & (terrain.classes == TerrainClass.ROAD)
    start = terrain.nearest_cell(0.9 * g.rows, 0.1 * g.cols, road)
    goal = terrain.nearest_cell(0.1 * g.rows, 0.9 * g.cols, road)
    assert start is not None and goal is not None
    route = UgvPlanner(terrain.speed_fraction(), g.cell_size_m).plan(
        start, goal, belief.lambda_risk
    )
    if isinstance(route, NoPath):
        raise ValidationError(f"no UGV route on this world: {route.reason}")
    rmap = RewardMap(g, RewardParams(kind=config.reward))
    rmap.set_belief(belief.entropy, belief.lambda_risk)
    rmap.set_route(route.cells)
    cparams = CoordinationParams(regime=config.regime)
    coordinator = Coordinator(cparams)
    regions = build_regions(g, route.cells, cparams)
    ipp = IppParams(n_samples=config.samples)
    rng = np.random.default_rng(config.plan_seed)
    planners = [
        IppPlanner(g, np.random.default_rng(rng.integers(2**63)), ipp) for _ in range(config.uavs)
    ]
    # UAVs start on a circle around the UGV's start, heading toward its goal
    r0 = config.start_spread_m
    sx, sy = g.cell_to_world(*start)
    gx, gy = g.cell_to_world(*goal)
    heading = math.atan2(float(gy - sy), float(gx - sx))
    poses = []
    for i in range(config.uavs):
        a = heading + math.pi / 2 + 2 * math.pi * i / config.uavs
        poses.append((float(sx) + r0 * math.cos(a), float(sy) + r0 * math.sin(a), heading))
    flown: list[list[np.ndarray]] = [[np.array([p])] for p in poses]
    observed = np.zeros((config.uavs, *g.shape), dtype=bool)
    plans: list[Any] = [None] * config.uavs
    step_m = config.airspeed_m_s * config.period_s
    t = 0.0
    total_reward = 0.0
    while t < config.duration_s - 1e-9:
        own = coordinator.update(t, regions, poses)
        R = np.array(rmap.values)
        masks = coordinator.masks()
        eff = effective_rewards(R, masks)
        weights = (
            sampling_weights(regions, own, R, outside=cparams.sampling_bias_outside)
            if config.regime is Regime.SAMPLING_BIAS
            else None
        )
        for i, planner in enumerate(planners):
            plan = planner.plan(
                pose=poses[i],
                reward=eff[i].astype(np.float64),
                sampling_weights=None if weights is None else weights[i],
                flown_m=None if plans[i] is None else step_m,
            )
            plans[i] = plan
            # fly one period along the plan and observe
            traj = plan.trajectory
            s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(traj[:, :2], axis=0).T))])
            k = int(np.searchsorted(s, step_m))
            path = traj[: min(k, len(traj) - 1) + 1]
            if len(path) == 1 and len(traj) == 1:
                pass  # nothing worth flying to: loiter
            for px, py, _ in path[::3]:
                fp = Footprint.disc(g, float(px), float(py), ipp.footprint_radius_m)
                if fp is not None:
                    total_reward += float(
                        R[fp.rows, fp.cols][fp.mask & ~observed[i][fp.rows, fp.cols]].sum()
                    )
                    belief.observe(fp)
                    observed[i][fp.rows, fp.cols] |= fp.mask
            poses[i] = tuple(float(v) for v in path[-1])  # type: ignore[assignment]
            flown[i].append(path[1:])
        rmap.set_belief(belief.entropy, belief.lambda_risk)
        t += config.period_s
    any_obs = np.asarray(observed.any(axis=0))
    multi = observed.sum(axis=0) > 1
    route_obs = any_obs[route.cells[:, 0], route.cells[:, 1]]
    stats = {
        "world": terrain.source,
        "uavs": config.uavs,
        "regime": config.regime.value,
        "reward": config.reward.value,
        "duration_s": config.duration_s,
        "cycles": int(round(config.duration_s / config.period_s)),
        "observed_km2": float(any_obs.sum() * g.cell_size_m**2 / 1e6),
        "redundant_share": float(multi.sum() / max(1, any_obs.sum())),
        "route_covered_share": float(route_obs.mean()),
        "entropy_reduction_share": float(1.0 - belief.entropy.sum() / g.rows / g.cols),
        "per_uav_observed_km2": [float(o.sum() * g.cell_size_m**2 / 1e6) for o in observed],
        "regions": int(regions.n_regions),
        "assignments": coordinator.n_assignments,
    }
    return ScoutResult(
        terrain,
        route.cells,
        [np.concatenate(f) for f in flown],
        [p.trajectory for p in plans],
        observed,
        own.cell_owner,
        np.array(rmap.values),
        stats,
    )


def plot_scouting(result: ScoutResult, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = result.terrain.grid
    x0, y0, x1, y1 = g.bounds_xy
    ext = (0.0, (x1 - x0) / 1e3, 0.0, (y1 - y0) / 1e3)
    fig, axes = plt.subplots(1, 2, figsize=(14, 7), constrained_layout=True)
    axes[0].imshow(result.reward_final, cmap="viridis", extent=ext)
    axes[0].set_title("reward after scouting, with flown (solid) and planned (dotted) paths")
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
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    tmp.replace(path)
    return path


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "scout",
        help="N UAVs plan informative paths ahead of the UGV's route",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--seed", type=int, default=0, help="procedural world seed")
    p.add_argument("--uavs", type=int, default=3, help="number of UAVs (1..16)")
    p.add_argument(
        "--regime", default="soft", help="coordination: none | sampling_bias | soft | hard"
    )
    p.add_argument(
        "--reward", default="gated", help="gated | weighted_entropy | additive | multiplicative"
    )
    p.add_argument("--duration", type=float, default=120.0, help="mission seconds to simulate")
    p.add_argument("--samples", type=int, default=150, help="tree samples per planning cycle")
    p.add_argument("--plan-seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/scout.png"))
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_main)


def _main(a: argparse.Namespace) -> int:
    config = ScoutConfig(
        seed=a.seed,
        uavs=a.uavs,
        regime=Regime.from_key(a.regime),
        reward=RewardKind.from_key(a.reward),
        duration_s=a.duration,
        samples=a.samples,
        plan_seed=a.plan_seed,
        out=a.out,
        as_json=a.json,
    )
    result = run_scouting(config)
    if config.out is not None:
        plot_scouting(result, config.out)
        result.stats["picture"] = str(config.out)
    if config.as_json:
        print(json.dumps(result.stats, indent=2))
    else:
        s = result.stats
        print(
            f"{s['uavs']} UAVs, {s['regime']} coordination, {s['reward']} reward, "
            f"{s['cycles']} cycles of {config.period_s:g} s on {s['world']}"
        )
        print(
            f"observed {s['observed_km2']:.2f} km2, redundant {100 * s['redundant_share']:.1f}%,"
            f" route covered {100 * s['route_covered_share']:.0f}%, entropy reduced "
            f"{100 * s['entropy_reduction_share']:.1f}%"
        )
        if config.out is not None:
            print(f"picture {config.out}")
    return 0
