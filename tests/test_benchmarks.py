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


def test_ipp_benchmark_pieces_run() -> None:
    from benchmarks.bench_ipp import _world, bench_dubins, bench_edges

    terrain, _, route, rmap = _world()
    r, c = route.cells[len(route.cells) // 2]
    x, y = terrain.grid.cell_to_world(r, c)
    import numpy as np

    edges = bench_edges(terrain.grid, np.array(rmap.values), (float(x), float(y), 0.0))
    assert edges["edges_per_s"] > 0 and edges["edge_mean_branch_depth"] > 1
    assert bench_dubins()["dubins_per_s"] > 0


def test_belief_benchmark_runs_both_beliefs_on_the_same_looks() -> None:
    from benchmarks.bench_belief import run

    r = run(progress=False)
    assert r["cells"] == 250_000 and r["paper_look_us"] > 0
    # the candidates it was given, and more from its own looks' detections
    assert r["tracks_500"] > r["tracks_100"] > r["tracks_0"] > 0
    assert r["bayes_look_us_500_tracks"] > 0 and r["bayes_vs_paper_memory"] > 1


def test_coordination_benchmark_runs() -> None:
    from benchmarks.bench_coordination import run

    result = run(progress=False)
    assert result["regions_6uav"] > 0 and result["assign_ms_6uav"] > 0


def test_scale_benchmark_mission_case_reports_its_figures() -> None:
    """One team x grid case of ``bench scale`` (the 5 km world, 3 UAVs, 30 s of mission)."""
    from benchmarks.bench_scale import child_mission

    row = child_mission("0.25M", 3, 30.0)
    assert row["cells"] == 250_000 and row["uavs"] == 3 and row["steps"] == 60
    assert row["max_plans_per_step"] == 1 and row["most_plans_in_a_step"] <= 1
    assert row["plans"] >= 3 * 5  # every UAV plans every 5 s (the first three at t = 0 too)
    assert row["missed_cycles"] == 0
    assert 0 < row["step_p50_ms"] <= row["step_p99_ms"] <= row["step_max_ms"]
    assert row["rss_gb"] > 0 and row["realtime_factor"] > 0


def test_scale_benchmark_route_change_layers_are_the_floats_they_replace() -> None:
    from benchmarks.bench_scale import child_route_change

    row = child_route_change("0.25M", repeat=1)
    assert row["identical"] is True and row["cells"] == 250_000 and row["route_cells"] > 10
    for k in ("corridor", "reward", "cost"):
        assert row[f"{k}_ratio"] > 0


def test_scale_benchmark_paced_case_steps_at_speedup_1() -> None:
    """The paced case (the live GCS's timing, route changes beside the step) never runs ahead
    of wall time."""
    from benchmarks.bench_scale import child_mission

    row = child_mission("0.25M", 3, 5.0, paced=True)
    assert row["paced"] is True and row["steps"] == 10 and row["missed_cycles"] == 0
    assert 0 < row["realtime_factor"] <= 1.05
