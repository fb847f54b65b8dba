"""UGV routing and belief benchmark (issue 2): ours vs scipy.sparse.csgraph.dijkstra, same run.

For each world (procedural default, and the Liechtenstein window when the extract is there):

* cold query: :func:`planners.ugv.astar` with its octile heuristic, no precomputation, vs
  scipy's Dijkstra from the same start on the same cost graph (:func:`grid_graph`; building that
  graph is not timed). Median over several far-apart start/goal pairs.
* replan after a threat detection: a mission-like sequence, for 3 start/goal pairs. The route
  is planned on the prior (warm planner: builds its cost-to-go once, not timed), then for
  each of 10 threats (the first 4 on the route): a UAV sweeps 20 footprints (200 m radius)
  along the route ahead, the threat is detected, and the UGV replans from the end of its
  committed prefix. Timed: the replan (its heuristic is the cost-to-go on the belief's floor,
  built once when the route was first planned), vs scipy's Dijkstra from the same cell on the
  same graph. The observed log-rates are a smooth random field (300 m correlation, std
  sigma_l) around the prior. ``replan_no_obs`` repeats it without the observations in
  between (the threat is then the only change).
* every query's cost is checked against scipy's (``cost_rel_diff`` is the largest relative
  difference seen).
* belief: one 200 m footprint update (disc + observe), and a full-grid lambda_risk recompute.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.ndimage
import scipy.sparse.csgraph as csgraph

from benchmarks.common import (
    LIECHTENSTEIN_WINDOW,
    far_apart_cells,
    osm_dir,
    sample_threats,
    time_call,
)
from planners.belief import ExposureBelief, Footprint
from planners.terrain import TerrainMap
from planners.ugv import NoPath, Route, UgvPlanner, astar, grid_graph

EIGHT = np.ones((3, 3), dtype=bool)


@dataclass
class _Acc:
    ours: list[float]
    ref: list[float]
    rel_diff: list[float]

    def ratio(self) -> float:
        return statistics.median(self.ours) / statistics.median(self.ref)


def _scipy_cost(
    cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]
) -> tuple[float, float]:
    graph = grid_graph(cost, 10.0)
    cols = cost.shape[1]
    t, d = time_call(
        lambda: csgraph.dijkstra(graph, indices=start[0] * cols + start[1]), repeat=3, warmup=0
    )
    return t, float(d[goal[0] * cols + goal[1]])


def _smooth_field(
    shape: tuple[int, int], corr_cells: float, rng: np.random.Generator
) -> np.ndarray:
    """Unit-variance Gaussian random field with a Gaussian correlation of ``corr_cells``."""
    f = scipy.ndimage.gaussian_filter(rng.standard_normal(shape), corr_cells / 2, mode="wrap")
    return np.asarray(f / f.std())


def _largest_component(passable: np.ndarray) -> np.ndarray:
    labels, _n = scipy.ndimage.label(passable, structure=EIGHT)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return np.asarray(labels == int(np.argmax(sizes)))


def bench_world(
    name: str, terrain: TerrainMap, *, seed: int = 0, pairs: int = 5, replan_pairs: int = 3
) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    grid = terrain.grid
    belief = ExposureBelief.from_terrain(terrain)
    speed = terrain.speed_fraction()
    planner = UgvPlanner(speed, grid.cell_size_m)
    comp = _largest_component(speed > 0)
    endpoints = far_apart_cells(terrain, comp, rng, pairs, min_dist_m=0.6 * grid.width_m)

    # ---- cold queries
    cold = _Acc([], [], [])
    cost = planner.cost(belief.lambda_risk)
    for start, goal in endpoints:
        t, res = time_call(
            lambda s=start, g=goal: astar(cost, s, g, cell_size_m=grid.cell_size_m), repeat=3
        )
        assert not isinstance(res, NoPath), res
        t_ref, c_ref = _scipy_cost(cost, start, goal)
        cold.ours.append(t)
        cold.ref.append(t_ref)
        cold.rel_diff.append(abs(res[1] - c_ref) / c_ref)

    # ---- mission-like replans
    def replans(with_obs: bool, start: tuple[int, int], goal: tuple[int, int], acc: _Acc) -> None:
        b = ExposureBelief.from_terrain(terrain)
        pl = UgvPlanner(speed, grid.cell_size_m, lambda_floor=b.lambda_risk_floor())
        route = pl.plan(start, goal, b.lambda_risk)
        assert isinstance(route, Route)
        truth = b.mu_prior + _smooth_field(grid.shape, 30.0, rng) * b.sigma_prior
        threats = sample_threats(grid, rng, 10, near_cells=route.cells, n_near=4)
        pos = 0
        for threat in threats:
            # the UGV moves on 30 cells; a UAV sweeps the next stretch of the route
            pos = min(pos + 30, len(route.cells) - 2)
            if with_obs:
                for r, c in route.cells[pos : pos + 400 : 20]:
                    x, y = grid.cell_to_world(r, c)
                    fp = Footprint.disc(grid, float(x), float(y), 200.0)
                    if fp is not None:
                        b.observe(fp, truth[fp.rows, fp.cols])
            if pl.committed_prefix(route, pos)[-1].tolist() == list(goal):
                break  # the UGV is within its committed prefix of the goal: nothing to plan
            b.add_threat(threat)
            lam = b.lambda_risk.copy()
            t0 = time.perf_counter()
            new = pl.replan(route, pos, lam)
            t_ours = time.perf_counter() - t0
            assert isinstance(new, Route), new
            prefix = pl.committed_prefix(route, pos)
            end = (int(prefix[-1, 0]), int(prefix[-1, 1]))
            suffix = pl.evaluate(new.cells[len(prefix) - 1 :], lam)
            t_ref, c_ref = _scipy_cost(pl.cost(lam), end, goal)
            acc.ours.append(t_ours)
            acc.ref.append(t_ref)
            acc.rel_diff.append(abs(suffix.cost - c_ref) / c_ref)
            route, pos = new, 0

    replan, replan_quiet = _Acc([], [], []), _Acc([], [], [])
    for start, goal in endpoints[:replan_pairs]:
        replans(True, start, goal, replan)
        replans(False, start, goal, replan_quiet)

    # ---- belief
    x, y = grid.cell_to_world(grid.rows / 2, grid.cols / 2)

    def one_footprint() -> None:
        fp = Footprint.disc(grid, float(x), float(y), 200.0)
        assert fp is not None
        belief.observe(fp)

    t_fp, _ = time_call(one_footprint, repeat=500, warmup=5)
    t_full, _ = time_call(belief.recompute, repeat=30, warmup=2)

    return {
        "world": name,
        "shape": list(grid.shape),
        "cold_ms": 1e3 * statistics.median(cold.ours),
        "cold_scipy_ms": 1e3 * statistics.median(cold.ref),
        "cold_ratio_vs_scipy": cold.ratio(),
        "replan_ms": 1e3 * statistics.median(replan.ours),
        "replan_scipy_ms": 1e3 * statistics.median(replan.ref),
        "replan_ratio_vs_scipy": replan.ratio(),
        "replan_p90_ratio_vs_scipy": float(
            np.percentile(np.array(replan.ours) / np.array(replan.ref), 90)
        ),
        "replan_no_obs_ratio_vs_scipy": replan_quiet.ratio(),
        "cost_rel_diff": max(cold.rel_diff + replan.rel_diff + replan_quiet.rel_diff),
        "belief_footprint_ms": 1e3 * t_fp,
        "belief_full_grid_ms": 1e3 * t_full,
    }


def run(*, progress: bool = True) -> dict[str, Any]:
    from planners.worldgen import generate_world

    worlds: list[tuple[str, TerrainMap]] = [("procedural seed=0", generate_world(seed=0))]
    skipped: dict[str, str] = {}
    pbf = osm_dir() / "liechtenstein-2021-10-28.osm.pbf"
    if pbf.exists():
        from planners.osm import load_osm_file

        s, w, n, e = LIECHTENSTEIN_WINDOW
        worlds.append(("liechtenstein window", load_osm_file(pbf, bbox=(s, w, n, e))))
    else:
        skipped["liechtenstein window"] = f"{pbf} not found (set OUTRIDER_OSM_DIR)"
    results = []
    for name, terrain in worlds:
        if progress:
            print(f"bench ugv: {name} {terrain.grid.shape} ...", flush=True)
        results.append(bench_world(name, terrain))
    worst = {
        key: max(r[key] for r in results)
        for key in (
            "cold_ratio_vs_scipy",
            "replan_ratio_vs_scipy",
            "replan_no_obs_ratio_vs_scipy",
            "cost_rel_diff",
            "belief_footprint_ms",
            "belief_full_grid_ms",
        )
    }
    return {
        "benchmark": "ugv",
        **worst,
        "targets": {
            "cold_ratio_vs_scipy": 0.5,
            "replan_ratio_vs_scipy": 0.15,
            "cost_rel_diff": 1e-9,
            "belief_footprint_ms": 0.2,
            "belief_full_grid_ms": 20.0,
        },
        "worlds": results,
        "skipped": skipped,
        "note": "top-level figures are the worst over the worlds; times are medians",
    }
