"""The benchmarks run and their correctness figures hold (their times are reported, never
asserted)."""

from __future__ import annotations

from benchmarks.bench_ugv import bench_world
from planners.worldgen import WorldGenParams, generate_world


def test_ugv_benchmark_on_a_small_world_finds_scipys_costs() -> None:
    terrain = generate_world(seed=1, params=WorldGenParams(size_m=2000.0))
    result = bench_world("small", terrain, pairs=2, replan_pairs=1)
    assert result["cost_rel_diff"] <= 1e-9
    for key in (
        "cold_ratio_vs_scipy",
        "replan_ratio_vs_scipy",
        "belief_footprint_ms",
        "belief_full_grid_ms",
    ):
        assert result[key] > 0
