"""Region-conditioned coordination (Sec. III-D): region tiling, Dubins travel cost, Voronoi
ownership with the soft-claim bonus, the t_TA coordinator, reward masks per regime.

``python -m tests.planners.test_coordination`` prints a timing report (not a test).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np
import pytest
import scipy.ndimage

from planners.coordination import (
    CoordinationParams,
    Coordinator,
    Ownership,
    Pose,
    Regime,
    RegionGraph,
    assign,
    build_regions,
    effective_rewards,
    reward_masks,
    sampling_weights,
    travel_cost_s,
)
from planners.errors import ValidationError
from planners.grid import Grid
from planners.ugv import Route

CRS = "EPSG:32632"


def make_grid(rows: int = 500, cols: int = 500, cell_m: float = 10.0) -> Grid:
    return Grid(rows, cols, cell_m, CRS, 600000.0, 5400000.0)


def polyline_cells(points: Sequence[tuple[int, int]]) -> np.ndarray:
    """An 8-connected cell path through ``points`` ([row, col]), like a UGV route."""
    cells: list[tuple[int, int]] = []
    for (r0, c0), (r1, c1) in itertools.pairwise(points):
        n = max(abs(r1 - r0), abs(c1 - c0))
        cells.extend(
            (round(r0 + (r1 - r0) * t / n), round(c0 + (c1 - c0) * t / n)) for t in range(n)
        )
    cells.append(points[-1])
    return np.array(cells, dtype=np.intp)


def random_route(rng: np.random.Generator, rows: int, cols: int, n_points: int) -> np.ndarray:
    pts = [(int(rng.integers(rows)), int(rng.integers(cols))) for _ in range(n_points)]
    return polyline_cells(pts)


ROUTE_700 = polyline_cells([(20, 20), (200, 450), (480, 300)])  # 711 cells on 500 x 500


def route_distance_m(grid: Grid, route: np.ndarray) -> np.ndarray:
    """Euclidean distance of every cell centre to the nearest route cell centre [m]."""
    free = np.ones(grid.shape, dtype=bool)
    free[route[:, 0], route[:, 1]] = False
    return np.asarray(scipy.ndimage.distance_transform_edt(free) * grid.cell_size_m)


def check_tiling(rg: RegionGraph) -> None:
    rows, cols = rg.shape
    k = rg.n_regions
    assert rg.labels.dtype == np.int32 and rg.labels.shape == rg.grid.shape
    assert rg.labels.min() == 0 and rg.labels.max() == k - 1
    np.testing.assert_array_equal(np.bincount(rg.labels.ravel(), minlength=k), rg.sizes)
    assert int(rg.sizes.sum()) == rows * cols
    for i, (r0, r1, c0, c1) in enumerate(rg.bounds):
        assert 0 <= r0 < r1 <= rows and 0 <= c0 < c1 <= cols
        assert rg.sizes[i] == (r1 - r0) * (c1 - c0)
        # the whole rectangle is region i; with the counts above, nothing else is
        assert np.all(rg.labels[r0:r1, c0:c1] == i)


# ---- region graph -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rows", "cols", "cell_m", "fine_m", "coarse_m", "corridor_m", "seed"),
    [
        (500, 500, 10.0, 250.0, 1000.0, 500.0, 0),
        (137, 211, 10.0, 250.0, 1000.0, 500.0, 1),
        (90, 64, 7.5, 100.0, 800.0, 120.0, 2),
        (300, 260, 10.0, 250.0, 250.0, 500.0, 3),
        (123, 321, 10.0, 200.0, 1600.0, 0.0, 4),
    ],
)
def test_regions_tile_the_grid_and_are_fine_exactly_near_the_route(
    rows: int,
    cols: int,
    cell_m: float,
    fine_m: float,
    coarse_m: float,
    corridor_m: float,
    seed: int,
) -> None:
    grid = make_grid(rows, cols, cell_m)
    params = CoordinationParams(
        fine_region_m=fine_m, coarse_region_m=coarse_m, corridor_m=corridor_m
    )
    route = random_route(np.random.default_rng(seed), rows, cols, 4)
    rg = build_regions(grid, route, params)
    check_tiling(rg)

    depth = params.split_levels
    assert rg.split_levels == depth
    tile = rg.fine_cells
    assert tile == max(1, round(fine_m / cell_m))
    dist = route_distance_m(grid, route)
    fine = rg.is_fine()
    # every cell within corridor_m of the route is in a fine region
    assert np.all(fine[rg.labels[dist <= corridor_m]])
    for i, (r0, r1, c0, c1) in enumerate(rg.bounds):
        span = tile << (depth - int(rg.level[i]))
        assert rg.block_size_m[i] == pytest.approx(span * cell_m)
        assert r0 % span == 0 and c0 % span == 0  # blocks sit on their quadtree lattice
        assert r1 == min(r0 + span, rows) and c1 == min(c0 + span, cols)
        d_block = dist[r0:r1, c0:c1].min()
        if not fine[i]:
            assert d_block > corridor_m  # a coarser block is never near the route
        elif depth > 0:
            # a fine block exists because its parent was near the route
            p = 2 * tile
            pr0, pc0 = r0 // p * p, c0 // p * p
            assert dist[pr0 : pr0 + p, pc0 : pc0 + p].min() <= corridor_m
    if depth > 0:
        assert fine.any() and not fine.all()


def test_block_size_grows_with_distance_to_the_route() -> None:
    grid = make_grid()
    params = CoordinationParams()  # 250 / 500 / 1000 m blocks, corridor 500 m
    rg = build_regions(grid, ROUTE_700, params)
    dist = route_distance_m(grid, ROUTE_700)
    b = rg.bounds
    d_region = np.array([dist[r0:r1, c0:c1].min() for r0, r1, c0, c1 in b])
    sizes_m = rg.block_size_m
    assert set(np.unique(sizes_m)) == {250.0, 500.0, 1000.0}
    assert np.all(d_region[sizes_m == 250.0] <= 500.0 + 2 * 250.0 * math.sqrt(2))
    assert np.all(d_region[sizes_m > 250.0] > 500.0)
    assert d_region[sizes_m == 1000.0].min() > d_region[sizes_m == 250.0].max() - 1000.0
    assert np.median(d_region[sizes_m == 1000.0]) > np.median(d_region[sizes_m == 500.0])
    assert np.median(d_region[sizes_m == 500.0]) > np.median(d_region[sizes_m == 250.0])


def test_no_route_gives_the_coarse_tiling_and_route_objects_are_accepted() -> None:
    grid = make_grid(437, 500)
    for route in (None, np.zeros((0, 2), dtype=np.intp)):
        rg = build_regions(grid, route)
        check_tiling(rg)
        assert rg.n_regions == 5 * 5
        assert np.all(rg.level == 0) and np.all(rg.block_size_m == 1000.0)
    cells = polyline_cells([(10, 10), (400, 480)])
    a = build_regions(grid, cells)
    b = build_regions(grid, Route(cells, 0.0, 0.0, 0.0))
    assert a.same_partition(b) and not a.same_partition(build_regions(grid, None))
    np.testing.assert_array_equal(a.labels, b.labels)


def test_centroids_and_adjacency_match_brute_force() -> None:
    grid = make_grid(173, 229)
    route = random_route(np.random.default_rng(9), 173, 229, 3)
    rg = build_regions(grid, route, CoordinationParams(fine_region_m=100, coarse_region_m=800))
    check_tiling(rg)
    rr, cc = np.indices(grid.shape)
    xs, ys = grid.cell_to_world(rr, cc)
    lab = rg.labels.ravel()
    k = rg.n_regions
    cx = np.bincount(lab, weights=xs.ravel(), minlength=k) / rg.sizes
    cy = np.bincount(lab, weights=ys.ravel(), minlength=k) / rg.sizes
    np.testing.assert_allclose(rg.centroids_xy, np.stack([cx, cy], axis=1), atol=1e-6)

    expected: set[tuple[int, int]] = set()
    for a, b in (
        (rg.labels[:, :-1], rg.labels[:, 1:]),
        (rg.labels[:-1, :], rg.labels[1:, :]),
    ):
        m = a != b
        expected |= {(int(u), int(v)) for u, v in zip(a[m], b[m], strict=True)}
        expected |= {(int(v), int(u)) for u, v in zip(a[m], b[m], strict=True)}
    got = {(i, int(j)) for i in range(k) for j in rg.neighbours(i)}
    assert got == expected
    for i in range(k):
        nb = rg.neighbours(i)
        assert np.all(np.diff(nb) > 0) and i not in nb
    with pytest.raises(ValidationError, match="out of range"):
        rg.neighbours(k)


def test_region_graph_arrays_are_read_only() -> None:
    rg = build_regions(make_grid(100, 100), None)
    with pytest.raises(ValueError, match="read-only"):
        rg.labels[0, 0] = 3


def test_route_cells_are_validated() -> None:
    grid = make_grid(50, 50)
    with pytest.raises(ValidationError, match="inside the 50 x 50 grid"):
        build_regions(grid, np.array([[0, 0], [50, 3]]))
    with pytest.raises(ValidationError, match=r"\(K, 2\)"):
        build_regions(grid, np.array([1, 2, 3]))
    with pytest.raises(ValidationError, match="integer"):
        build_regions(grid, np.array([[1.5, 2.0]]))


# ---- travel cost --------------------------------------------------------------------------


def brute_force_cs_length(pose: Pose, target: tuple[float, float], rho: float) -> float:
    """Shortest turn-then-straight path length, by sampling the turn angle finely."""
    x, y, yaw = pose
    tx, ty = target
    best = math.inf
    theta = np.linspace(0.0, 2 * math.pi, 100_001)
    for side in (1.0, -1.0):
        ox, oy = x - side * rho * math.sin(yaw), y + side * rho * math.cos(yaw)
        a = yaw - side * math.pi / 2 + side * theta  # angle of the point on the circle
        qx, qy = ox + rho * np.cos(a), oy + rho * np.sin(a)
        h = yaw + side * theta  # heading there
        vx, vy = tx - qx, ty - qy
        cross = np.cos(h) * vy - np.sin(h) * vx
        along = np.cos(h) * vx + np.sin(h) * vy
        # the straight leg must point at the target: cross changes sign with along >= 0
        s = np.flatnonzero((np.sign(cross[:-1]) != np.sign(cross[1:])) & (along[:-1] > -1e-6))
        for j in s:
            best = min(best, rho * theta[j] + math.hypot(vx[j], vy[j]))
        if abs(cross[0]) < 1e-9 and along[0] >= -1e-9:  # straight ahead, no turn at all
            best = min(best, math.hypot(vx[0], vy[0]))
    return best


def test_travel_cost_closed_cases() -> None:
    rho, v = 150.0, 30.0

    def cost(pose: Pose, target: tuple[float, float]) -> float:
        return float(travel_cost_s([pose], [target], airspeed_m_s=v, turn_radius_m=rho)[0, 0])

    assert cost((0.0, 0.0, 0.0), (900.0, 0.0)) == pytest.approx(900.0 / v)  # straight ahead
    assert cost((5.0, 7.0, 1.0), (5.0, 7.0)) == pytest.approx(0.0, abs=1e-9)  # already there
    # a quarter turn to the left: the target lies on the left turning circle
    assert cost((0.0, 0.0, 0.0), (rho, rho)) == pytest.approx(0.5 * math.pi * rho / v)
    assert cost((0.0, 0.0, 0.0), (rho, -rho)) == pytest.approx(0.5 * math.pi * rho / v)
    # directly left at 2 rho: a half circle
    assert cost((0.0, 0.0, 0.0), (0.0, 2 * rho)) == pytest.approx(math.pi * rho / v)
    # far behind: a half turn, then (almost) the distance back
    far = cost((0.0, 0.0, 0.0), (-10_000.0, 0.0))
    assert 10_000.0 / v < far < (10_000.0 + math.pi * rho + rho) / v
    # no turn radius: Euclidean
    e = travel_cost_s([(0.0, 0.0, 2.0)], [(300.0, 400.0)], airspeed_m_s=v, turn_radius_m=0.0)
    assert float(e[0, 0]) == pytest.approx(500.0 / v)


def test_travel_cost_is_the_shortest_cs_path_and_never_below_euclidean() -> None:
    rng = np.random.default_rng(3)
    rho, v = 150.0, 30.0
    poses = [(float(a), float(b), float(c)) for a, b, c in rng.uniform(-1, 1, (6, 3)) * 400]
    targets = rng.uniform(-800, 800, (30, 2))
    got = travel_cost_s(poses, targets, airspeed_m_s=v, turn_radius_m=rho)
    assert got.shape == (6, 30)
    eucl = np.hypot(
        targets[None, :, 0] - np.array(poses)[:, 0:1], targets[None, :, 1] - np.array(poses)[:, 1:2]
    )
    assert np.all(got * v >= eucl - 1e-6)
    for i, j in itertools.product(range(6), range(0, 30, 3)):
        ref = brute_force_cs_length(poses[i], (float(targets[j, 0]), float(targets[j, 1])), rho)
        assert got[i, j] * v == pytest.approx(ref, rel=1e-3, abs=0.5)
    # targets inside a turning circle: the other direction's CS path, the long way round
    for i, pose in enumerate(poses):
        side = 1.0 if i % 2 else -1.0
        ang = float(rng.uniform(0, 2 * math.pi))
        tx = pose[0] - side * rho * math.sin(pose[2]) + 0.6 * rho * math.cos(ang)
        ty = pose[1] + side * rho * math.cos(pose[2]) + 0.6 * rho * math.sin(ang)
        c = float(travel_cost_s([pose], [(tx, ty)], airspeed_m_s=v, turn_radius_m=rho)[0, 0])
        assert c * v == pytest.approx(brute_force_cs_length(pose, (tx, ty), rho), abs=0.5)
        assert c * v > math.pi * rho
    # invariant under a rigid motion of pose and targets together
    shift, rot = np.array([1234.0, -987.0]), 0.7
    rmat = np.array([[math.cos(rot), -math.sin(rot)], [math.sin(rot), math.cos(rot)]])
    p = np.array(poses)
    moved = np.column_stack([p[:, :2] @ rmat.T + shift, p[:, 2] + rot])
    got2 = travel_cost_s(moved, targets @ rmat.T + shift, airspeed_m_s=v, turn_radius_m=rho)
    np.testing.assert_allclose(got2, got, rtol=1e-7, atol=1e-6)


# ---- ownership ----------------------------------------------------------------------------


def reference_owner(
    rg: RegionGraph,
    poses: Sequence[Pose | None],
    prev: np.ndarray | None,
    params: CoordinationParams,
) -> np.ndarray:
    """Brute force: per region, the active UAV of least (bonus-adjusted) cost; ties -> lowest."""
    out = np.full(rg.n_regions, -1, dtype=np.int64)
    for k in range(rg.n_regions):
        best, arg = math.inf, -1
        for i, pose in enumerate(poses):
            if pose is None:
                continue
            c = float(
                travel_cost_s(
                    [pose],
                    rg.centroids_xy[k : k + 1],
                    airspeed_m_s=params.airspeed_m_s,
                    turn_radius_m=params.turn_radius_m,
                )[0, 0]
            )
            if prev is not None and prev[k] == i:
                c *= 1.0 - params.soft_claim_bonus
            if c < best:
                best, arg = c, i
        out[k] = arg
    return out


def random_poses(rng: np.random.Generator, grid: Grid, n: int) -> list[Pose | None]:
    x0, y0, x1, y1 = grid.bounds_xy
    return [
        (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)), float(rng.uniform(-3.2, 3.2)))
        for _ in range(n)
    ]


@pytest.fixture(scope="module")
def corridor_regions() -> RegionGraph:
    return build_regions(make_grid(), ROUTE_700)


def test_every_region_goes_to_the_cheapest_active_uav(corridor_regions: RegionGraph) -> None:
    rg = corridor_regions
    params = CoordinationParams()
    rng = np.random.default_rng(4)
    poses = random_poses(rng, rg.grid, 6)
    own = assign(rg, poses, None, params)
    assert own.owner.dtype == np.int16 and own.owner.shape == (rg.n_regions,)
    assert own.n_uavs == 6 and own.active == (True,) * 6 and own.version == 0
    np.testing.assert_array_equal(own.owner, reference_owner(rg, poses, None, params))
    assert int(own.region_counts().sum()) == rg.n_regions
    np.testing.assert_array_equal(own.cell_owner, own.owner[rg.labels])
    assert own.cell_owner.dtype == np.int16 and own.cell_owner.shape == rg.grid.shape
    for i in range(6):
        np.testing.assert_array_equal(own.regions_of(i), np.flatnonzero(own.owner == i))
    # with a previous ownership the bonus enters exactly as in the reference
    poses2 = random_poses(rng, rg.grid, 6)
    own2 = assign(rg, poses2, own, params)
    assert own2.version == 1
    np.testing.assert_array_equal(own2.owner, reference_owner(rg, poses2, own.owner, params))


def test_the_nearest_uav_wins_when_costs_differ_a_lot(corridor_regions: RegionGraph) -> None:
    rg = corridor_regions
    params = CoordinationParams()
    x0, y0, x1, y1 = rg.grid.bounds_xy
    poses: list[Pose | None] = [
        (x0 + 300.0, y1 - 300.0, 0.0),
        (x1 - 300.0, y1 - 300.0, 2.0),
        (x0 + 300.0, y0 + 300.0, -1.0),
        (x1 - 300.0, y0 + 300.0, 3.0),
    ]
    own = assign(rg, poses, None, params)
    p = np.array(poses)
    d = np.hypot(rg.centroids_xy[None, :, 0] - p[:, 0:1], rg.centroids_xy[None, :, 1] - p[:, 1:2])
    srt = np.sort(d, axis=0)
    # the CS path is at most d + rho + 2 pi rho, so a larger Euclidean margin decides
    clear = srt[1] - srt[0] > params.turn_radius_m * (1 + 2 * math.pi)
    assert clear.mean() > 0.5
    np.testing.assert_array_equal(own.owner[clear], np.argmin(d, axis=0)[clear])
    # a UAV right over a region's centroid owns it
    k = 17
    cx, cy = rg.centroids_xy[k]
    own2 = assign(rg, [*poses[:3], (float(cx), float(cy), 0.4)], None, params)
    assert own2.owner[k] == 3


def two_uavs_either_side(rg: RegionGraph, offset_m: float) -> list[Pose | None]:
    """UAV 0 one km west of the grid, UAV 1 one km east (moved west by ``offset_m``), both
    facing north: the middle column of coarse regions is a tie when ``offset_m = 0``."""
    x0, y0, x1, y1 = rg.grid.bounds_xy
    ym = 0.5 * (y0 + y1)
    return [(x0 - 1000.0, ym, math.pi / 2), (x1 + 1000.0 - offset_m, ym, math.pi / 2)]


def test_ownership_is_stable_and_the_bonus_prevents_flip_flop() -> None:
    rg = build_regions(make_grid(), None)  # 5 x 5 coarse regions
    params = CoordinationParams()
    no_bonus = CoordinationParams(soft_claim_bonus=0.0)
    middle = np.flatnonzero(np.isclose(rg.centroids_xy[:, 0], rg.grid.origin_x_m + 2500.0))
    assert middle.size == 5

    own = assign(rg, two_uavs_either_side(rg, 0.0), None, params)
    assert np.all(own.owner[middle] == 0)  # ties go to the lower index
    again = assign(rg, two_uavs_either_side(rg, 0.0), own, params)
    np.testing.assert_array_equal(again.owner, own.owner)

    # UAV 1 edges 60 m closer: without the bonus the middle column flips to it ...
    nudged = two_uavs_either_side(rg, 60.0)
    flipped = assign(rg, nudged, own, no_bonus)
    assert np.all(flipped.owner[middle] == 1)
    # ... with the bonus the current owner keeps it, and nothing else changes
    kept = assign(rg, nudged, own, params)
    np.testing.assert_array_equal(kept.owner, own.owner)
    # but a clear advantage still wins: 1500 m closer is far beyond 15%
    moved = assign(rg, two_uavs_either_side(rg, 1500.0), own, params)
    assert np.all(moved.owner[middle] == 1)

    # random jitter of both UAVs (tens of metres, a few degrees) never flips a region
    rng = np.random.default_rng(8)
    base = two_uavs_either_side(rg, 0.0)
    for _ in range(20):
        jittered: list[Pose | None] = []
        for pose in base:
            assert pose is not None
            dx, dy = rng.uniform(-40.0, 40.0, 2)
            jittered.append((pose[0] + dx, pose[1] + dy, pose[2] + rng.uniform(-0.1, 0.1)))
        np.testing.assert_array_equal(assign(rg, jittered, own, params).owner, own.owner)


def test_a_lost_uav_releases_its_regions(corridor_regions: RegionGraph) -> None:
    rg = corridor_regions
    params = CoordinationParams()
    poses = random_poses(np.random.default_rng(12), rg.grid, 3)
    own = assign(rg, poses, None, params)
    released = own.owner == 1
    assert released.any()
    lost = [poses[0], None, poses[2]]
    after = assign(rg, lost, own, params)
    assert after.active == (True, False, True) and after.n_uavs == 3
    assert not np.any(after.owner == 1)
    assert np.all(np.isin(after.owner, [0, 2]))
    np.testing.assert_array_equal(after.owner[~released], own.owner[~released])
    np.testing.assert_array_equal(after.owner, reference_owner(rg, lost, own.owner, params))
    assert after.region_counts()[1] == 0


def test_all_lost_or_no_uavs_means_everything_unowned(corridor_regions: RegionGraph) -> None:
    rg = corridor_regions
    for poses in ([None, None, None], []):
        own = assign(rg, poses, None)
        assert np.all(own.owner == -1) and own.n_uavs == len(poses)
        assert np.all(own.cell_owner == -1)
        m = reward_masks(rg, own, regime=Regime.SOFT)
        assert m.shape == (len(poses), *rg.grid.shape)
        assert np.all(m == np.float32(0.4))


def test_previous_ownership_carries_over_to_a_new_region_graph() -> None:
    grid = make_grid()
    old = build_regions(grid, polyline_cells([(10, 10), (480, 490)]))
    new = build_regions(grid, polyline_cells([(490, 10), (20, 480)]))
    poses = random_poses(np.random.default_rng(21), grid, 4)
    own = assign(old, poses, None)
    sticky = CoordinationParams(soft_claim_bonus=0.999)
    carried = assign(new, random_poses(np.random.default_rng(22), grid, 4), own, sticky)
    b = new.bounds
    centre_owner = own.cell_owner[(b[:, 0] + b[:, 1] - 1) // 2, (b[:, 2] + b[:, 3] - 1) // 2]
    np.testing.assert_array_equal(carried.owner, centre_owner)
    assert carried.regions is new


def test_poses_are_validated(corridor_regions: RegionGraph) -> None:
    with pytest.raises(ValidationError, match="UAV 1 pose"):
        assign(corridor_regions, [(0.0, 0.0, 0.0), (1.0, 2.0)], None)  # type: ignore[list-item]
    with pytest.raises(ValidationError, match="UAV 0 pose"):
        assign(corridor_regions, [(0.0, math.nan, 0.0)], None)


# ---- coordinator --------------------------------------------------------------------------


def test_coordinator_reassigns_every_t_ta_or_on_changes() -> None:
    grid = make_grid()
    params = CoordinationParams(t_ta_s=30.0)
    rg = build_regions(grid, ROUTE_700, params)
    rng = np.random.default_rng(5)
    poses = random_poses(rng, grid, 3)
    co = Coordinator(params)
    assert co.ownership is None and co.last_assign_s is None

    first = co.update(0.0, rg, poses)
    assert co.n_assignments == 1 and co.last_assign_s == 0.0 and co.ownership is first
    # between periods nothing is recomputed, however much the UAVs moved
    moved = random_poses(rng, grid, 3)
    for t in (5.0, 15.0, 29.999):
        assert co.update(t, rg, moved) is first
    assert co.n_assignments == 1
    # a rebuilt graph with the same partition is not a change
    assert co.update(29.9999, build_regions(grid, ROUTE_700, params), moved) is first
    assert co.n_assignments == 1

    # t_TA elapsed: reassign (with the moved poses)
    second = co.update(30.0, rg, moved)
    assert co.n_assignments == 2 and co.last_assign_s == 30.0
    np.testing.assert_array_equal(second.owner, assign(rg, moved, first, params).owner)
    # a UAV lost: reassigned at once
    lost = [moved[0], None, moved[2]]
    third = co.update(31.0, rg, lost)
    assert co.n_assignments == 3 and not np.any(third.owner == 1)
    # and when it comes back
    assert co.update(32.0, rg, moved).active == (True, True, True)
    assert co.n_assignments == 4
    # a new route: reassigned at once, on the new graph
    rg2 = build_regions(grid, polyline_cells([(490, 10), (20, 480)]), params)
    fourth = co.update(33.0, rg2, moved)
    assert co.n_assignments == 5 and fourth.regions is rg2
    assert fourth.owner.shape == (rg2.n_regions,)
    # the period restarts from the last assignment
    assert co.update(62.9, rg2, moved) is fourth
    assert co.needs_update(63.0, rg2, moved)
    with pytest.raises(ValidationError, match="went backwards"):
        co.update(10.0, rg2, moved)


def test_coordinator_keeps_the_same_object_and_masks_when_owners_do_not_change() -> None:
    rg = build_regions(make_grid(), None)
    co = Coordinator(CoordinationParams(regime=Regime.HARD))
    with pytest.raises(ValidationError, match="before the first update"):
        co.masks()
    poses = two_uavs_either_side(rg, 0.0)
    own = co.update(0.0, rg, poses)
    m = co.masks()
    assert co.masks() is m and not m.flags.writeable
    np.testing.assert_array_equal(m, reward_masks(rg, own, regime=Regime.HARD))
    # reassigned after t_TA with the same result: same object, same cached masks
    assert co.update(30.0, rg, poses) is own and co.n_assignments == 2
    assert co.masks() is m
    # a change of owners gives new masks
    new = co.update(60.0, rg, two_uavs_either_side(rg, 1500.0))
    assert new is not own and new.version == own.version + 1
    assert co.masks() is not m


# ---- masks and regimes --------------------------------------------------------------------


@pytest.fixture(scope="module")
def owned(corridor_regions: RegionGraph) -> Ownership:
    poses = random_poses(np.random.default_rng(30), corridor_regions.grid, 4)
    poses[2] = None  # one lost UAV
    return assign(corridor_regions, poses, None)


@pytest.mark.parametrize("regime", [Regime.NONE, Regime.SAMPLING_BIAS])
def test_global_regimes_have_all_one_masks(
    corridor_regions: RegionGraph, owned: Ownership, regime: Regime
) -> None:
    m = reward_masks(corridor_regions, owned, regime=regime, v_f=0.3)
    assert m.dtype == np.float32 and m.shape == (4, *corridor_regions.grid.shape)
    assert np.all(m == 1.0)


@pytest.mark.parametrize(
    ("regime", "v_f", "expected_out"),
    [
        (Regime.SOFT, None, 0.4),
        (Regime.HARD, None, 0.0),
        (Regime.SOFT, 0.25, 0.25),
        (Regime.HARD, 0.0, 0.0),
    ],
)
def test_regional_masks_are_one_inside_and_v_f_outside(
    corridor_regions: RegionGraph,
    owned: Ownership,
    regime: Regime,
    v_f: float | None,
    expected_out: float,
) -> None:
    m = reward_masks(corridor_regions, owned, regime=regime, v_f=v_f)
    assert m.dtype == np.float32 and m.shape == (4, *corridor_regions.grid.shape)
    inside = owned.cell_owner[None, :, :] == np.arange(4)[:, None, None]
    assert np.all(m[inside] == 1.0)
    assert np.all(m[~inside] == np.float32(expected_out))
    # every cell: exactly one UAV (its owner) sees it with weight 1
    np.testing.assert_array_equal((m == 1.0).sum(axis=0), 1)
    assert np.all(m[2] == np.float32(expected_out))  # the lost UAV owns nothing


def test_effective_rewards_and_sampling_weights(
    corridor_regions: RegionGraph, owned: Ownership
) -> None:
    rng = np.random.default_rng(2)
    reward = rng.random(corridor_regions.grid.shape)
    m = reward_masks(corridor_regions, owned, regime=Regime.SOFT)
    eff = effective_rewards(reward, m)
    assert eff.dtype == np.float32 and eff.shape == m.shape
    np.testing.assert_allclose(eff, m * reward[None].astype(np.float32), rtol=1e-6)
    out = np.empty_like(m)
    assert effective_rewards(reward, m, out=out) is out
    with pytest.raises(ValidationError, match="does not match"):
        effective_rewards(reward[:-1], m)

    w = sampling_weights(corridor_regions, owned, reward, outside=0.1)
    inside = owned.cell_owner[None, :, :] == np.arange(4)[:, None, None]
    expected = np.where(inside, 1.0, 0.1).astype(np.float32) * reward[None].astype(np.float32)
    np.testing.assert_allclose(w, expected, rtol=1e-6)
    with pytest.raises(ValidationError, match="outside"):
        sampling_weights(corridor_regions, owned, reward, outside=1.5)


def test_masks_reject_ownership_of_another_graph(owned: Ownership) -> None:
    other = build_regions(make_grid(), None)
    with pytest.raises(ValidationError, match="does not belong"):
        reward_masks(other, owned, regime=Regime.SOFT)
    with pytest.raises(ValidationError, match="v_f"):
        reward_masks(owned.regions, owned, regime=Regime.SOFT, v_f=-0.1)


# ---- parameters ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "regime"),
    [
        ("none", Regime.NONE),
        ("No coordination", Regime.NONE),
        ("sampling-bias", Regime.SAMPLING_BIAS),
        ("SAMPLING_BIAS", Regime.SAMPLING_BIAS),
        ("soft", Regime.SOFT),
        ("Soft-regional", Regime.SOFT),
        (" hard ", Regime.HARD),
    ],
)
def test_regime_from_key(key: str, regime: Regime) -> None:
    assert Regime.from_key(key) is regime


def test_unknown_regime_names_the_valid_keys() -> None:
    with pytest.raises(ValidationError, match=r"unknown coordination regime 'medium'.*'soft'"):
        Regime.from_key("medium")
    with pytest.raises(ValidationError, match="unknown coordination regime"):
        CoordinationParams(regime="medium")  # type: ignore[arg-type]


def test_params_defaults_and_regime_v_f() -> None:
    p = CoordinationParams()
    assert (p.v_f_soft, p.v_f_hard, p.t_ta_s, p.soft_claim_bonus) == (0.4, 0.0, 30.0, 0.15)
    assert (p.airspeed_m_s, p.turn_radius_m) == (30.0, 150.0)
    assert p.split_levels == 2
    assert CoordinationParams(regime="hard").regime is Regime.HARD  # type: ignore[arg-type]
    assert [CoordinationParams(regime=r).v_f for r in Regime] == [1.0, 1.0, 0.4, 0.0]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"v_f_soft": 1.5}, r"v_f_soft must be in \[0.0, 1.0\]"),
        ({"v_f_hard": -0.1}, "v_f_hard"),
        ({"t_ta_s": 0.0}, "t_ta_s must be > 0"),
        ({"t_ta_s": math.inf}, "t_ta_s must be a finite number"),
        ({"soft_claim_bonus": 1.0}, r"soft_claim_bonus must be in \[0.0, 1.0\)"),
        ({"fine_region_m": 0.0}, "fine_region_m must be > 0"),
        ({"coarse_region_m": 750.0}, "power of two"),
        ({"coarse_region_m": 100.0}, "power of two"),
        ({"corridor_m": -1.0}, "corridor_m"),
        ({"airspeed_m_s": 0.0}, "airspeed_m_s must be > 0"),
        ({"turn_radius_m": -5.0}, "turn_radius_m"),
        ({"sampling_bias_outside": 2.0}, "sampling_bias_outside"),
        ({"airspeed_m_s": "fast"}, "must be a finite number"),
        ({"regime": 3}, "must be a Regime"),
    ],
)
def test_params_are_validated(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        CoordinationParams(**kwargs)  # type: ignore[arg-type]


# ---- timing report (not a test) -----------------------------------------------------------


def _timing_report() -> None:
    from gcs.clock import WallClock

    def median_ms(fn: object, repeat: int) -> float:
        assert callable(fn)
        fn()
        times = []
        for _ in range(repeat):
            clock = WallClock()
            fn()
            times.append(clock.now())
        return 1e3 * float(np.median(times))

    grid = make_grid()
    params = CoordinationParams()
    rg = build_regions(grid, ROUTE_700, params)
    poses = random_poses(np.random.default_rng(0), grid, 6)
    own = assign(rg, poses, None, params)
    reward = np.random.default_rng(1).random(grid.shape)
    masks = reward_masks(rg, own, regime=Regime.SOFT)
    print(
        f"grid 500 x 500, route {len(ROUTE_700)} cells, {rg.n_regions} regions "
        f"(by depth {np.bincount(rg.level).tolist()}), 6 UAVs"
    )
    t_build = median_ms(lambda: build_regions(grid, ROUTE_700, params), 200)
    t_assign = median_ms(lambda: assign(rg, poses, own, params), 500)
    t_both = median_ms(lambda: assign(build_regions(grid, ROUTE_700, params), poses, own), 200)
    rows = {
        "build_regions": t_build,
        "assign": t_assign,
        "build + assign": t_both,
        "reward_masks (SOFT)": median_ms(lambda: reward_masks(rg, own, regime=Regime.SOFT), 100),
        "reward_masks (NONE)": median_ms(lambda: reward_masks(rg, own, regime=Regime.NONE), 100),
        "effective_rewards": median_ms(lambda: effective_rewards(reward, masks), 100),
        "sampling_weights": median_ms(lambda: sampling_weights(rg, own, reward), 100),
        "cell_owner map": median_ms(lambda: own.owner[rg.labels], 100),
    }
    for name, ms in rows.items():
        print(f"{name:<24} {ms:7.3f} ms")


if __name__ == "__main__":
    _timing_report()
