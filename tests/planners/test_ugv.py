"""Exposure-aware A*: optimal against scipy's Dijkstra, incremental heuristics, replanning,
waypoints, and no-path values."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.sparse.csgraph as csgraph
from hypothesis import given, settings
from hypothesis import strategies as st

from planners.belief import ExposureBelief, Footprint, Threat
from planners.errors import ValidationError
from planners.grid import Grid
from planners.terrain import TerrainMap
from planners.ugv import (
    CostToGo,
    NoPath,
    Route,
    UgvParams,
    UgvPlanner,
    astar,
    cost_per_metre,
    grid_graph,
    polyline_cost,
    route_waypoints,
)

CELL = 10.0


def random_costs(rng: np.random.Generator, shape: tuple[int, int], p_block: float) -> np.ndarray:
    cost = rng.uniform(0.1, 3.0, shape)
    cost[rng.random(shape) < p_block] = np.inf
    return cost


def dijkstra_cost(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> float:
    d = csgraph.dijkstra(grid_graph(cost, CELL), indices=start[0] * cost.shape[1] + start[1])
    return float(d[goal[0] * cost.shape[1] + goal[1]])


def path_cost(cost: np.ndarray, cells: np.ndarray) -> float:
    """Step-model cost of a cell path, checking every step is a legal move."""
    total = 0.0
    for (r0, c0), (r1, c1) in itertools.pairwise(cells):
        dr, dc = r1 - r0, c1 - c0
        assert max(abs(dr), abs(dc)) == 1
        assert np.isfinite(cost[r1, c1])
        if dr and dc:
            assert np.isfinite(cost[r0 + dr, c0]) and np.isfinite(cost[r0, c0 + dc])
        total += (math.sqrt(2) if dr and dc else 1.0) * CELL * cost[r0, c0]
    return total


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), p_block=st.floats(0.0, 0.45))
def test_astar_is_optimal_against_dijkstra(seed: int, p_block: float) -> None:
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 30)), int(rng.integers(1, 30)))
    cost = random_costs(rng, shape, p_block)
    start = (int(rng.integers(shape[0])), int(rng.integers(shape[1])))
    goal = (int(rng.integers(shape[0])), int(rng.integers(shape[1])))
    ref = dijkstra_cost(cost, start, goal) if np.isfinite(cost[start]) else math.inf
    for heuristic in (None, CostToGo(cost, goal, CELL)):
        result = astar(cost, start, goal, cell_size_m=CELL, heuristic=heuristic)
        if not np.isfinite(ref) or not np.isfinite(cost[goal]):
            assert isinstance(result, NoPath)
            continue
        assert not isinstance(result, NoPath)
        cells, total, _ = result
        assert tuple(cells[0]) == start and tuple(cells[-1]) == goal
        assert total == pytest.approx(ref, rel=1e-9)
        assert path_cost(cost, cells) == pytest.approx(ref, rel=1e-9)


def test_cost_to_go_is_exact_and_stays_admissible_when_costs_drop() -> None:
    rng = np.random.default_rng(4)
    cost = random_costs(rng, (60, 70), 0.2)
    goal = (30, 35)
    cost[goal] = 1.0
    ctg = CostToGo(cost, goal, CELL)
    n = cost.shape[1]
    graph_t = grid_graph(cost, CELL).T.tocsr()  # reverse edges: distance *to* the goal
    ref = csgraph.dijkstra(graph_t, indices=goal[0] * n + goal[1])
    np.testing.assert_allclose(ctg.h.ravel(), ref, rtol=1e-12)
    # raise costs in one window (a threat): still admissible, nothing to do
    newer = cost.copy()
    newer[40:50, 40:60] *= 5.0
    assert ctg.admit(newer) == 1.0
    # lower costs in another window below the floor: the heuristic is scaled down
    newer[10:25, 5:30] *= 0.5
    assert ctg.admit(newer) == pytest.approx(0.5)
    assert np.all(ctg.floor <= newer)
    for start in [(0, 0), (59, 69), (5, 60), (12, 10)]:
        if not np.isfinite(newer[start]):
            continue
        result = astar(newer, start, goal, cell_size_m=CELL, heuristic=ctg)
        ref_cost = dijkstra_cost(newer, start, goal)
        if np.isfinite(ref_cost):
            assert not isinstance(result, NoPath)
            assert result[1] == pytest.approx(ref_cost, rel=1e-9)


def test_planner_with_belief_floor_is_optimal_through_a_mission() -> None:
    """Warm planner on the belief's floor: optimal after observations and threats, including
    observations far below the prior that break the floor's assumption."""
    g = Grid(80, 90, CELL, "EPSG:32632", 600000.0, 5400000.0)
    rng = np.random.default_rng(8)
    classes = rng.choice([0, 1, 2, 4, 5, 6], size=g.shape, p=[0.2, 0.3, 0.2, 0.1, 0.15, 0.05])
    classes[0, 0] = classes[-1, -1] = 0
    terrain = TerrainMap(g, classes.astype(np.uint8))
    belief = ExposureBelief.from_terrain(terrain)
    planner = UgvPlanner(terrain.speed_fraction(), CELL, lambda_floor=belief.lambda_risk_floor())
    start, goal = (0, 0), (79, 89)
    for step in range(12):
        route = planner.plan(start, goal, belief.lambda_risk)
        ref = dijkstra_cost(planner.cost(belief.lambda_risk), start, goal)
        assert isinstance(route, Route)
        assert route.cost == pytest.approx(ref, rel=1e-9)
        x, y = g.cell_to_world(rng.uniform(0, 80), rng.uniform(0, 90))
        fp = Footprint.disc(g, float(x), float(y), 150.0)
        assert fp is not None
        # at step 6 a spot observed again and again far below the prior: below the floor
        dev, repeats = (-6.0, 6) if step == 6 else (0.0, 1)
        obs = belief.mu_prior[fp.rows, fp.cols] + dev + rng.normal(0, 0.3, fp.mask.shape)
        for _ in range(repeats):
            belief.observe(fp, obs)
        if step % 3 == 1:
            belief.add_threat(Threat(step, float(x), float(y), 200.0, 6.0))
    assert planner.rebuilds + (planner._ctg.scale < 1.0) >= 1  # the low observation was noticed


def test_corner_cutting_between_blocked_cells_is_forbidden() -> None:
    cost = np.ones((2, 2))
    cost[0, 1] = np.inf
    cost[1, 0] = np.inf
    assert isinstance(astar(cost, (0, 0), (1, 1), cell_size_m=CELL), NoPath)
    cost[1, 0] = 1.0
    result = astar(cost, (0, 0), (1, 1), cell_size_m=CELL)
    assert not isinstance(result, NoPath)
    assert result[0].tolist() == [[0, 0], [1, 0], [1, 1]]


def test_no_path_is_a_value_with_a_reason() -> None:
    cost = np.ones((20, 20))
    cost[8:13, 8] = cost[8:13, 12] = cost[8, 8:13] = cost[12, 8:13] = np.inf  # a walled box
    enclosed = astar(cost, (0, 0), (10, 10), cell_size_m=CELL)
    assert isinstance(enclosed, NoPath) and "not reachable" in enclosed.reason
    warm = astar(cost, (0, 0), (10, 10), cell_size_m=CELL, heuristic=CostToGo(cost, (10, 10), CELL))
    assert isinstance(warm, NoPath) and "not reachable" in warm.reason
    cost[0, 0] = np.inf
    start_blocked = astar(cost, (0, 0), (5, 5), cell_size_m=CELL)
    assert (
        isinstance(start_blocked, NoPath)
        and "start cell (0, 0) is impassable" in start_blocked.reason
    )
    goal_blocked = astar(cost, (5, 5), (8, 8), cell_size_m=CELL)
    assert (
        isinstance(goal_blocked, NoPath) and "goal cell (8, 8) is impassable" in goal_blocked.reason
    )
    with pytest.raises(ValidationError, match="outside the grid"):
        astar(cost, (5, 5), (50, 5), cell_size_m=CELL)
    with pytest.raises(ValidationError, match="NaN"):
        astar(np.full((3, 3), np.nan), (0, 0), (1, 1), cell_size_m=CELL)


def test_cost_model_is_time_plus_beta_exposure() -> None:
    params = UgvParams(v_max_m_s=10.0, beta_s=1500.0)
    speed = np.array([[1.0, 0.5, 0.0]])
    lam = np.array([[0.004, 0.002, 0.01]])
    c = cost_per_metre(speed, lam, params)
    np.testing.assert_allclose(c[0, :2], [(1 + 6.0) / 10.0, (1 + 3.0) / 5.0])
    assert c[0, 2] == np.inf
    planner = UgvPlanner(np.ones((1, 4)), CELL, params)
    lam = np.array([[0.001, 0.002, 0.003, 0.004]])
    route = planner.plan((0, 0), (0, 3), lam)
    assert isinstance(route, Route)
    assert route.time_s == pytest.approx(3.0)  # three 10 m steps at 10 m/s
    assert route.exposure == pytest.approx(1.0 * (0.001 + 0.002 + 0.003))
    assert route.cost == pytest.approx(route.time_s + 1500.0 * route.exposure)


def make_world(seed: int = 2, shape: tuple[int, int] = (120, 120)) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    speed = rng.choice(
        [1.0, 0.5, 0.4, 0.3, 0.15, 0.0], size=shape, p=[0.1, 0.3, 0.2, 0.15, 0.2, 0.05]
    )
    lam = 0.003 * np.exp(rng.normal(0.0, 0.5, shape))
    speed[0, 0] = speed[-1, -1] = 1.0
    return speed, lam


def test_warm_replan_after_threat_is_optimal_and_prefix_is_kept() -> None:
    speed, lam = make_world()
    planner = UgvPlanner(speed, CELL)
    start, goal = (0, 0), (119, 119)
    route = planner.plan(start, goal, lam)
    assert isinstance(route, Route)
    cold = planner.plan(start, goal, lam, warm=False)
    assert isinstance(cold, Route) and cold.cost == pytest.approx(route.cost, rel=1e-9)
    # a threat on the route raises lambda there; observations lower it elsewhere
    mid = route.cells[len(route.cells) // 2]
    rr, cc = np.ogrid[:120, :120]
    lam2 = lam.copy()
    lam2[(rr - mid[0]) ** 2 + (cc - mid[1]) ** 2 <= 15**2] *= 8.0
    lam2[:40, 60:] *= 0.7
    new = planner.replan(route, 3, lam2)
    assert isinstance(new, Route)
    prefix = planner.committed_prefix(route, 3)
    np.testing.assert_array_equal(new.cells[: len(prefix)], prefix)
    plen = Route(prefix, 0, 0, 0).length_m(CELL)
    assert 200.0 <= plen < 200.0 + math.sqrt(2) * CELL
    end = tuple(int(v) for v in prefix[-1])
    ref = dijkstra_cost(planner.cost(lam2), end, goal)  # type: ignore[arg-type]
    suffix_cost = planner.evaluate(new.cells[len(prefix) - 1 :], lam2).cost
    assert suffix_cost == pytest.approx(ref, rel=1e-9)
    assert new.cost == pytest.approx(planner.evaluate(new.cells, lam2).cost)


def test_prefix_near_goal_and_bad_index() -> None:
    planner = UgvPlanner(np.ones((1, 10)), CELL)
    route = planner.plan((0, 0), (0, 9), np.full((1, 10), 0.003))
    assert isinstance(route, Route)
    assert planner.committed_prefix(route, 5).tolist() == [[0, c] for c in range(5, 10)]
    again = planner.replan(route, 5, np.full((1, 10), 0.003))
    assert isinstance(again, Route) and again.goal == (0, 9) and again.start == (0, 5)
    with pytest.raises(ValidationError, match="position index"):
        planner.committed_prefix(route, 10)


def sample_polyline_cells(points: np.ndarray) -> set[tuple[int, int]]:
    """Cells a polyline passes through, by dense sampling (independent of the traversal)."""
    cells: set[tuple[int, int]] = set()
    for a, b in itertools.pairwise(points):
        n = int(np.ceil(np.hypot(*(b - a)) * 200)) + 2
        t = np.linspace(0.0, 1.0, n)[:, None]
        p = a + t * (b - a)
        cells.update(map(tuple, np.floor(p + 0.5).astype(int).tolist()))
    return cells


@pytest.mark.parametrize("seed", range(6))
def test_waypoints_are_few_safe_and_within_one_percent(seed: int) -> None:
    speed, lam = make_world(seed)
    planner = UgvPlanner(speed, CELL)
    route = planner.plan((0, 0), (119, 119), lam)
    assert isinstance(route, Route)
    cost = planner.cost(lam)
    wps = route_waypoints(route.cells, cost, tolerance=0.01)
    assert tuple(wps[0]) == route.start and tuple(wps[-1]) == route.goal
    assert len(wps) < len(route.cells) / 2
    for r, c in sample_polyline_cells(wps.astype(float)):
        assert np.isfinite(cost[r, c]), f"waypoint leg crosses impassable cell {(r, c)}"
    assert polyline_cost(cost, wps, CELL) <= 1.01 * polyline_cost(cost, route.cells, CELL)


def test_waypoints_on_open_ground_are_the_end_points() -> None:
    cost = np.ones((50, 50))
    route = astar(cost, (0, 0), (49, 30), cell_size_m=CELL)
    assert not isinstance(route, NoPath)
    wps = route_waypoints(route[0], cost)
    assert wps.tolist() == [[0, 0], [49, 30]]
    assert polyline_cost(cost, wps, CELL) == pytest.approx(CELL * math.hypot(49, 30))


def test_the_cost_grid_is_numpys_formula_to_the_bit() -> None:
    from planners.ugv import UgvParams, cost_per_metre

    rng = np.random.default_rng(3)
    v = rng.random((90, 70))
    v[rng.random(v.shape) < 0.2] = 0.0
    lam = 0.003 * np.exp(rng.normal(0, 1.0, v.shape))
    lam[0, :5] = [0.0, np.inf, np.nan, 1e300, 5e-324]
    p = UgvParams()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        want = np.where(v > 0.0, (1.0 + p.beta_s * lam) / (p.v_max_m_s * v), np.inf)
    np.testing.assert_array_equal(cost_per_metre(v, lam, p), want)
    # and any layout the caller has (a transposed view)
    np.testing.assert_array_equal(cost_per_metre(v.T, lam.T, p), want.T)
