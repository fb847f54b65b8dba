"""UAV informative planning benchmark (issue 3), on the default world with a fixed route and
belief (the prior plus a route-conditioned gated reward).

* ``edges_per_s``: 1 km Dubins edges, each swept and scored against its branch (the planner's
  compiled kernels), from nodes of a real tree (mean branch depth reported). Reference in the
  same run: the same edges scored by a plain vectorised numpy footprint (distance of every
  cell centre in the edge's bounding box to the densely sampled path).
* ``dubins_per_s``: batched shortest Dubins paths (lengths, words, segments); reference: the
  scalar API in a Python loop.
* plan quality at equal budget B_i = 6 km, from 10 start poses along the route: the tree
  planner (default samples) vs a lawnmower sweep (lanes 2 x footprint apart, best of 4
  directions x 3 lane lengths) vs a greedy next-best-view planner (16 headings x 300 m Dubins
  steps, best new reward per metre). Every trajectory is scored by the same independent
  evaluator: R summed over the cells within the footprint radius of the trajectory.
* ``recycled_vs_rebuilt``: 10 planning cycles (the UAV flies 150 m of its plan per cycle, the
  belief observes what it flew, the reward is recomputed) with the same samples per cycle,
  recycling the tree vs a fresh tree at the same root; mean reward ratio over 3 seeds.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numba
import numpy as np
from scipy.spatial import cKDTree

from benchmarks.common import time_call
from planners.belief import ExposureBelief, Footprint
from planners.dubins import dubins_shortest, path_lengths, shortest_path, shortest_paths
from planners.grid import Grid
from planners.ipp import (
    F_TH,
    F_X,
    F_Y,
    IppParams,
    IppPlanner,
    _ancestors,
    _edge_gain,
)
from planners.reward import RewardMap
from planners.terrain import TerrainMap
from planners.ugv import Route, UgvPlanner


def _world(seed: int = 0) -> tuple[TerrainMap, ExposureBelief, Route, RewardMap]:
    from planners.worldgen import generate_world

    terrain = generate_world(seed=seed)
    belief = ExposureBelief.from_terrain(terrain)
    planner = UgvPlanner(terrain.speed_fraction(), terrain.grid.cell_size_m)
    passable = terrain.passable()
    g = terrain.grid
    start = terrain.nearest_cell(0.9 * g.rows, 0.1 * g.cols, passable)
    goal = terrain.nearest_cell(0.1 * g.rows, 0.9 * g.cols, passable)
    assert start is not None and goal is not None
    route = planner.plan(start, goal, belief.lambda_risk)
    assert isinstance(route, Route)
    reward = RewardMap(g)
    reward.set_belief(belief.entropy, belief.lambda_risk)
    reward.set_route(route.cells)
    return terrain, belief, route, reward


def trajectory_reward(grid: Grid, reward: np.ndarray, traj: np.ndarray, radius: float) -> float:
    """R over the cells whose centres lie within ``radius`` of a polyline (independent of the
    planner's sweep)."""
    pts = [traj[:1, :2]]
    for a, b in zip(traj[:-1, :2], traj[1:, :2], strict=True):
        n = int(np.hypot(*(b - a)) / 2.0) + 2
        pts.append(np.linspace(a, b, n)[1:])
    p = np.concatenate(pts)
    r0, c0 = grid.world_to_cell(p[:, 0].min() - radius, p[:, 1].max() + radius, clip=True)
    r1, c1 = grid.world_to_cell(p[:, 0].max() + radius, p[:, 1].min() - radius, clip=True)
    rr, cc = np.mgrid[int(r0) : int(r1) + 1, int(c0) : int(c1) + 1]
    x, y = grid.cell_to_world(rr, cc)
    d, _ = cKDTree(p).query(
        np.stack([x.ravel(), y.ravel()], axis=1), distance_upper_bound=radius * 1.01
    )
    inside = (d <= radius).reshape(rr.shape)
    return float(reward[rr[inside], cc[inside]].sum())


# ---- edges per second --------------------------------------------------------------------------


@numba.njit(cache=True)
def _edges_kernel(  # pragma: no cover - compiled
    par,
    gx,
    gy,
    gth,
    nf,
    ni,
    pools,
    csum,
    geo,
    shape,
    scratch,
):
    """Sweep and score (against its branch) one 1 km edge per parent in ``par``."""
    total = 0.0
    depth = 0
    anc = scratch[5]
    for i in range(par.size):
        p = par[i]
        w, s1, s2, s3 = dubins_shortest(nf[0, p], nf[1, p], nf[2, p], gx[i], gy[i], gth[i], geo[3])
        length = min(1000.0, s1 + s2 + s3)
        total += _edge_gain(p, w, s1, s2, s3, length, nf, ni, pools, csum, geo, shape, scratch)
        depth += _ancestors(ni, p, anc)
    return total, depth


def _numpy_edge_reward(
    grid: Grid,
    R: np.ndarray,
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    radius: float,
) -> float:
    path = shortest_path(start, goal, turn_radius_m=150.0).truncated(1000.0)
    pts = path.sample(grid.cell_size_m / 2)[:, :2]
    x0, y0 = pts.min(axis=0) - radius
    x1, y1 = pts.max(axis=0) + radius
    r0, c0 = grid.world_to_cell(x0, y1, clip=True)
    r1, c1 = grid.world_to_cell(x1, y0, clip=True)
    rr, cc = np.mgrid[int(r0) : int(r1) + 1, int(c0) : int(c1) + 1]
    x, y = grid.cell_to_world(rr, cc)
    d2 = (x.ravel()[:, None] - pts[None, :, 0]) ** 2 + (y.ravel()[:, None] - pts[None, :, 1]) ** 2
    inside = (d2.min(axis=1) <= radius * radius).reshape(rr.shape)
    return float(R[rr[inside], cc[inside]].sum())


def bench_edges(grid: Grid, R: np.ndarray, pose: tuple[float, float, float]) -> dict[str, float]:
    planner = IppPlanner(grid, np.random.default_rng(0))
    planner.plan(pose=pose, reward=R, n_samples=300)
    tree = planner._tree
    assert tree is not None
    rng = np.random.default_rng(1)
    n = 4000
    par = rng.integers(1, tree.n, n)
    ang = rng.uniform(-math.pi, math.pi, n)
    gx = tree.nf[F_X, par] + 1000.0 * np.cos(ang)
    gy = tree.nf[F_Y, par] + 1000.0 * np.sin(ang)
    csum = np.zeros((grid.rows, grid.cols + 1))
    np.cumsum(R, axis=1, out=csum[:, 1:])
    rows = grid.rows
    made = np.ones(rows, np.int64)  # every row made (the planner's RowSums, stamped current)
    sums = (
        csum, np.empty(0), made, np.ones(1, np.int64), np.empty((0, 0), np.float32),
        np.empty((0, 0), np.int32), np.empty(0, np.float32), np.empty(0, np.float32),
        np.array([2.0]), np.zeros(rows),
    )  # fmt: skip
    args = (
        par,
        gx,
        gy,
        ang,
        tree.nf,
        tree.ni,
        tree.pools,
        sums,
        planner._geo,
        grid.shape,
        planner._scratch,
    )
    t, (_, depth) = time_call(lambda: _edges_kernel(*args), repeat=3)
    m = 40
    t_ref, _ = time_call(
        lambda: [
            _numpy_edge_reward(
                grid, R, tuple(tree.nf[[F_X, F_Y, F_TH], par[i]]), (gx[i], gy[i], ang[i]), 200.0
            )
            for i in range(m)
        ],
        repeat=1,
    )
    return {
        "edges_per_s": n / t,
        "edge_mean_branch_depth": depth / n,
        "edges_per_s_numpy_reference": m / t_ref,
        "edges_speedup_vs_numpy": (n / t) / (m / t_ref),
    }


def bench_dubins() -> dict[str, float]:
    rng = np.random.default_rng(2)
    n = 200_000
    a = np.column_stack([rng.uniform(-2000, 2000, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
    b = np.column_stack([rng.uniform(-2000, 2000, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
    t, _ = time_call(lambda: shortest_paths(a, b, turn_radius_m=150.0), repeat=3)
    t_len, _ = time_call(lambda: path_lengths(a, b, turn_radius_m=150.0), repeat=3)
    m = 2000
    t_ref, _ = time_call(
        lambda: [shortest_path(tuple(a[i]), tuple(b[i]), turn_radius_m=150.0) for i in range(m)],
        repeat=1,
    )
    return {
        "dubins_per_s": n / t,
        "dubins_lengths_per_s": n / t_len,
        "dubins_scalar_api_per_s": m / t_ref,
    }


# ---- plan quality ------------------------------------------------------------------------------


def lawnmower(
    pose: tuple[float, float, float],
    direction: float,
    lane_m: float,
    spacing_m: float,
    budget_m: float,
    rho: float,
) -> np.ndarray:
    """Boustrophedon lanes of ``lane_m`` in ``direction``, ``spacing_m`` apart, joined by
    Dubins turns, cut at ``budget_m`` of path; poses every 10 m."""
    x, y, yaw = pose
    first = shortest_path(
        (x, y, yaw), (x + 1e-6 * math.cos(direction), y, direction), turn_radius_m=rho
    )
    poses = [first.sample(10.0)]
    used = first.length_m
    cur = first.end
    heading = direction
    side = 1.0
    while used < budget_m:
        nx = cur[0] + lane_m * math.cos(heading)
        ny = cur[1] + lane_m * math.sin(heading)
        lane = shortest_path(cur, (nx, ny, heading), turn_radius_m=rho)
        # shift sideways and come back
        perp = heading + side * math.pi / 2
        bx = nx + spacing_m * math.cos(perp)
        by = ny + spacing_m * math.sin(perp)
        back = shortest_path((nx, ny, heading), (bx, by, heading + math.pi), turn_radius_m=rho)
        for seg in (lane, back):
            take = min(seg.length_m, budget_m - used)
            if take <= 0:
                break
            poses.append(seg.truncated(take).sample(10.0)[1:])
            used += take
        cur = back.end
        heading += math.pi
        side = -side
    return np.concatenate(poses)


def greedy(
    grid: Grid,
    R: np.ndarray,
    pose: tuple[float, float, float],
    budget_m: float,
    rho: float,
    radius: float,
    step_m: float = 300.0,
    headings: int = 16,
) -> np.ndarray:
    """Next-best-view: from the current pose, the Dubins step (to a point ``step_m`` away in
    one of ``headings`` directions) with the most new reward per metre, until the budget."""
    from planners.ipp import sweep_edge_cells

    seen = np.zeros(grid.shape, dtype=bool)
    poses = [np.array([pose])]
    cur = pose
    used = 0.0
    while used < budget_m - 1.0:
        best = None
        for k in range(headings):
            h = 2 * math.pi * k / headings
            goal = (cur[0] + step_m * math.cos(h), cur[1] + step_m * math.sin(h), h)
            if not bool(grid.contains_world(goal[0], goal[1])):
                continue
            path = shortest_path(cur, goal, turn_radius_m=rho)
            length = min(path.length_m, budget_m - used)
            mask = sweep_edge_cells(
                grid, cur, goal, turn_radius_m=rho, footprint_radius_m=radius, max_length_m=length
            )
            gain = float(R[mask & ~seen].sum()) / length
            if best is None or gain > best[0]:
                best = (gain, path, length, mask)
        if best is None:
            break
        _, path, length, mask = best
        seen |= mask
        part = path.truncated(length)
        poses.append(part.sample(10.0)[1:])
        used += length
        cur = part.end
    return np.concatenate(poses)


def bench_quality(grid: Grid, R: np.ndarray, route: Route, starts: int = 10) -> dict[str, Any]:
    params = IppParams()
    rows = []
    for k in range(starts):
        r, c = route.cells[int((k + 0.5) / starts * (len(route.cells) - 1))]
        x, y = grid.cell_to_world(r, c)
        pose = (float(x), float(y), 0.25 * math.pi * k)
        tree = IppPlanner(grid, np.random.default_rng(k), params).plan(pose=pose, reward=R)
        r_tree = trajectory_reward(grid, R, tree.trajectory, params.footprint_radius_m)
        r_lawn = max(
            trajectory_reward(
                grid,
                R,
                lawnmower(
                    pose,
                    d,
                    lane,
                    2 * params.footprint_radius_m,
                    params.budget_m,
                    params.turn_radius_m,
                ),
                params.footprint_radius_m,
            )
            for d in (0.0, math.pi / 2, math.pi, 1.5 * math.pi)
            for lane in (800.0, 1200.0, 1600.0)
        )
        traj_g = greedy(
            grid, R, pose, params.budget_m, params.turn_radius_m, params.footprint_radius_m
        )
        r_greedy = trajectory_reward(grid, R, traj_g, params.footprint_radius_m)
        rows.append((r_tree, r_lawn, r_greedy))
    arr = np.array(rows)
    return {
        "reward_tree_mean": float(arr[:, 0].mean()),
        "reward_lawnmower_mean": float(arr[:, 1].mean()),
        "reward_greedy_mean": float(arr[:, 2].mean()),
        "reward_vs_lawnmower": float(arr[:, 0].sum() / arr[:, 1].sum()),
        "reward_vs_greedy": float(arr[:, 0].sum() / arr[:, 2].sum()),
        "quality_starts": len(rows),
    }


def bench_recycling(
    terrain: TerrainMap, route: Route, *, cycles: int = 10, samples: int = 100, seeds: int = 3
) -> dict[str, float]:
    grid = terrain.grid
    ratios = []
    for seed in range(seeds):
        gains = []
        for recycle in (True, False):
            belief = ExposureBelief.from_terrain(terrain)
            rmap = RewardMap(grid)
            rmap.set_belief(belief.entropy, belief.lambda_risk)
            rmap.set_route(route.cells)
            planner = IppPlanner(grid, np.random.default_rng(seed))
            r, c = route.cells[len(route.cells) // 3]
            x, y = grid.cell_to_world(r, c)
            plan = planner.plan(pose=(float(x), float(y), 0.0), reward=rmap.values, n_samples=300)
            total = 0.0
            for _ in range(cycles):
                flown = 150.0
                s = np.concatenate(
                    [[0.0], np.cumsum(np.hypot(*np.diff(plan.trajectory[:, :2], axis=0).T))]
                )
                idx = int(np.searchsorted(s, flown))
                for px, py, _ in plan.trajectory[: idx + 1 : 5]:
                    fp = Footprint.disc(grid, float(px), float(py), 200.0)
                    if fp is not None:
                        belief.observe(fp)
                rmap.set_belief(belief.entropy, belief.lambda_risk)
                pose = tuple(float(v) for v in plan.trajectory[min(idx, len(plan.trajectory) - 1)])
                plan = planner.plan(
                    pose=pose,
                    reward=rmap.values,
                    flown_m=flown,  # type: ignore[arg-type]
                    n_samples=samples,
                    recycle=recycle,
                )
                total += plan.reward
            gains.append(total)
        ratios.append(gains[0] / gains[1])
    return {
        "recycled_vs_rebuilt": float(np.mean(ratios)),
        "recycled_vs_rebuilt_min": float(np.min(ratios)),
    }


def bench_cycle_time(grid: Grid, R: np.ndarray, route: Route) -> dict[str, float]:
    r, c = route.cells[len(route.cells) // 2]
    x, y = grid.cell_to_world(r, c)
    pose = (float(x), float(y), 0.0)

    def fresh() -> None:
        IppPlanner(grid, np.random.default_rng(0)).plan(pose=pose, reward=R)

    t, _ = time_call(fresh, repeat=5)
    return {"plan_ms_fresh_300_samples": 1e3 * t}


def run(*, progress: bool = True) -> dict[str, Any]:
    t0 = time.perf_counter()
    terrain, _, route, rmap = _world()
    grid = terrain.grid
    R = np.array(rmap.values)
    r, c = route.cells[len(route.cells) // 2]
    x, y = grid.cell_to_world(r, c)
    out: dict[str, Any] = {"benchmark": "ipp", "world": terrain.source}
    steps = [
        ("edges", lambda: bench_edges(grid, R, (float(x), float(y), 0.0))),
        ("dubins", bench_dubins),
        ("cycle time", lambda: bench_cycle_time(grid, R, route)),
        ("plan quality", lambda: bench_quality(grid, R, route)),
        ("recycling", lambda: bench_recycling(terrain, route)),
    ]
    for name, step in steps:
        if progress:
            print(f"bench ipp: {name} ...", flush=True)
        out.update(step())
    out["targets"] = {
        "edges_per_s": 50_000,
        "dubins_per_s": 500_000,
        "reward_vs_lawnmower": 1.3,
        "reward_vs_greedy": 1.0,
        "recycled_vs_rebuilt": 1.0,
    }
    out["wall_s"] = time.perf_counter() - t0
    return out
