"""Coordination benchmark (issue 3): region graph build and Voronoi assignment for N UAVs on
the default world's route, and reward masks. Reference in the same run: a brute-force
per-cell Voronoi (every cell to its nearest UAV by the same travel cost)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from benchmarks.bench_ipp import _world
from benchmarks.common import time_call
from planners.coordination import (
    CoordinationParams,
    Regime,
    assign,
    build_regions,
    reward_masks,
    travel_cost_s,
)


def run(*, progress: bool = True) -> dict[str, Any]:
    terrain, _, route, _ = _world()
    grid = terrain.grid
    params = CoordinationParams(regime=Regime.SOFT)
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {"benchmark": "coordination", "world": terrain.source}
    for n in (1, 2, 3, 4, 6):
        cells = route.cells[rng.integers(0, len(route.cells), n)]
        x, y = grid.cell_to_world(cells[:, 0], cells[:, 1])
        poses = [
            (float(a), float(b), float(rng.uniform(-math.pi, math.pi)))
            for a, b in zip(x, y, strict=True)
        ]

        def build_and_assign(poses: list[tuple[float, float, float]] = poses) -> Any:
            regions = build_regions(grid, route.cells, params)
            return regions, assign(regions, poses, None, params)

        t, (regions, own) = time_call(build_and_assign, repeat=20)
        t_assign, _ = time_call(
            lambda r=regions, p=poses, o=own: assign(r, p, o, params), repeat=20
        )
        t_mask, _ = time_call(
            lambda r=regions, o=own: reward_masks(r, o, regime=params.regime), repeat=10
        )
        out[f"assign_ms_{n}uav"] = 1e3 * t
        out[f"assign_only_ms_{n}uav"] = 1e3 * t_assign
        out[f"masks_ms_{n}uav"] = 1e3 * t_mask
        out[f"regions_{n}uav"] = int(regions.n_regions)
        if n == 6:
            rr, cc = np.mgrid[0 : grid.rows, 0 : grid.cols]
            cx, cy = grid.cell_to_world(rr.ravel(), cc.ravel())
            targets = np.stack([cx, cy], axis=1)
            t_ref, _ = time_call(
                lambda p=poses, tg=targets: travel_cost_s(
                    np.array(p), tg, airspeed_m_s=30.0, turn_radius_m=150.0
                ).argmin(axis=0),
                repeat=3,
            )
            out["per_cell_voronoi_ms_6uav"] = 1e3 * t_ref
            out["assign_speedup_vs_per_cell_6uav"] = t_ref / t
    out["targets"] = {"assign_ms_6uav": 20.0}
    return out
