"""The sampling-tree informative planner: sweeps, rewards without double counting, budget,
determinism, recycling and anytime growth."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from planners.coordination import (
    Regime,
    assign,
    build_regions,
    effective_rewards,
    mask_factors,
    reward_masks,
    sampling_factors,
    sampling_weights,
)
from planners.errors import ValidationError
from planners.grid import Grid
from planners.ipp import (
    F_LEN,
    F_REW,
    F_TH,
    F_X,
    F_Y,
    I_ALIVE,
    I_NROWS,
    I_PARENT,
    I_RS,
    IppParams,
    IppPlanner,
    IppWorkspace,
    RegionScale,
    sweep_edge_cells,
)

GRID = Grid(300, 300, 10.0, "EPSG:32632", 600000.0, 5403000.0)
CENTRE = (601500.0, 5401500.0)


def cell_centres(grid: Grid) -> np.ndarray:
    rr, cc = np.mgrid[0 : grid.rows, 0 : grid.cols]
    x, y = grid.cell_to_world(rr, cc)
    return np.stack([x.ravel(), y.ravel()], axis=1)


CENTRES = cell_centres(GRID)


def footprint_mask(points: np.ndarray, radius: float) -> np.ndarray:
    """Cells whose centre lies within ``radius`` of a densely resampled polyline."""
    dense = [
        np.linspace(a[:2], b[:2], int(np.hypot(*(b[:2] - a[:2])) / 0.5) + 2)
        for a, b in itertools.pairwise(points)
    ]
    d, _ = cKDTree(np.concatenate(dense)).query(CENTRES)
    return (d <= radius).reshape(GRID.shape)


def blob_reward(cx: float, cy: float, sigma: float = 300.0) -> np.ndarray:
    x = CENTRES[:, 0].reshape(GRID.shape)
    y = CENTRES[:, 1].reshape(GRID.shape)
    return np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma**2))


@pytest.mark.parametrize("seed", range(8))
def test_sweep_matches_a_brute_force_footprint(seed: int) -> None:
    rng = np.random.default_rng(seed)
    start = (
        CENTRE[0] + rng.uniform(-500, 500),
        CENTRE[1] + rng.uniform(-500, 500),
        rng.uniform(-math.pi, math.pi),
    )
    goal = (
        start[0] + rng.uniform(-900, 900),
        start[1] + rng.uniform(-900, 900),
        rng.uniform(-math.pi, math.pi),
    )
    mask = sweep_edge_cells(GRID, start, goal, turn_radius_m=150.0, footprint_radius_m=200.0)
    from planners.dubins import shortest_path

    path = shortest_path(start, goal, turn_radius_m=150.0)
    ref = footprint_mask(path.sample(1.0), 200.0)
    # chords on arcs may miss a sliver no wider than the sagitta (0.75 m) at the outer edge
    d, _ = cKDTree(path.sample(0.25)[:, :2]).query(CENTRES)
    d = d.reshape(GRID.shape)
    assert np.all(mask <= ref | (d <= 200.0 + 1e-6))  # never more than the footprint
    assert np.all(ref <= mask | (d > 200.0 - 1.0))  # misses only within 1 m of the rim
    assert mask.sum() >= 0.995 * ref.sum()


@pytest.fixture(scope="module")
def reward() -> np.ndarray:
    return blob_reward(CENTRE[0] + 800, CENTRE[1] + 600) + 0.05


def branch_mask(planner: IppPlanner) -> np.ndarray:
    tree = planner._tree
    assert tree is not None
    mask = np.zeros(GRID.shape, dtype=bool)
    for child in planner._branch[1:]:
        par = int(tree.ni[I_PARENT, child])
        start = tuple(float(v) for v in tree.nf[[F_X, F_Y, F_TH], par])
        end = tuple(float(v) for v in tree.nf[[F_X, F_Y, F_TH], child])
        mask |= sweep_edge_cells(
            GRID,
            start,
            end,
            turn_radius_m=150.0,
            footprint_radius_m=200.0,  # type: ignore[arg-type]
            max_length_m=float(tree.nf[F_LEN, child]),
        )
    return mask


def test_branch_reward_counts_each_cell_once(reward: np.ndarray) -> None:
    planner = IppPlanner(GRID, np.random.default_rng(1))
    plan = planner.plan(pose=(*CENTRE, 0.0), reward=reward, n_samples=200)
    assert plan.reward == pytest.approx(reward[branch_mask(planner)].sum(), rel=1e-12)
    # and the trajectory's own footprint agrees with it (chords on arcs aside)
    traj_mask = footprint_mask(plan.trajectory, 200.0)
    assert abs(reward[traj_mask].sum() - plan.reward) < 0.003 * plan.reward


def test_budget_is_respected(reward: np.ndarray) -> None:
    params = IppParams(budget_m=3000.0)
    planner = IppPlanner(GRID, np.random.default_rng(2), params)
    plan = planner.plan(pose=(*CENTRE, 1.0), reward=reward, n_samples=300)
    tree = planner._tree
    assert tree is not None
    costs = tree.nf[3, : tree.n]
    assert costs.max() <= 3000.0 + 1e-6
    assert plan.length_m <= 3000.0 + 1.0  # a polyline through the poses is no longer
    assert plan.stats.best_cost_m <= 3000.0 + 1e-6


def test_plans_go_where_the_reward_is(reward: np.ndarray) -> None:
    planner = IppPlanner(GRID, np.random.default_rng(3))
    plan = planner.plan(pose=(CENTRE[0] - 800, CENTRE[1] - 800, 0.0), reward=reward)
    target = np.array([CENTRE[0] + 800, CENTRE[1] + 600])
    assert np.min(np.hypot(*(plan.trajectory[:, :2] - target).T)) < 300.0
    assert len(plan.waypoints) >= 2
    assert np.all(np.hypot(*np.diff(plan.waypoints, axis=0).T) <= 150.0 + 1e-6)


def test_same_seed_same_plan_and_other_seed_other_plan(reward: np.ndarray) -> None:
    plans = [
        IppPlanner(GRID, np.random.default_rng(s)).plan(pose=(*CENTRE, 0.3), reward=reward)
        for s in (5, 5, 6)
    ]
    np.testing.assert_array_equal(plans[0].trajectory, plans[1].trajectory)
    assert plans[0].reward == plans[1].reward
    assert not np.array_equal(plans[0].trajectory, plans[2].trajectory)


def test_recycling_reroots_and_reevaluates(reward: np.ndarray) -> None:
    planner = IppPlanner(GRID, np.random.default_rng(7))
    first = planner.plan(pose=(*CENTRE, 0.0), reward=reward, n_samples=300)
    old_tree = planner._tree
    assert old_tree is not None
    flown = float(np.hypot(*np.diff(first.trajectory[:41, :2], axis=0).T).sum())
    pose_now = tuple(float(v) for v in first.trajectory[40])
    # the world changed: the blob is half observed now
    reward2 = reward.copy()
    reward2[:, 150:] *= 0.5
    second = planner.plan(pose=pose_now, reward=reward2, flown_m=flown, n_samples=100)  # type: ignore[arg-type]
    assert second.stats.nodes_recycled > 0
    assert second.stats.tree_size >= second.stats.nodes_recycled
    tree = planner._tree
    assert tree is not None
    assert tree.ni[I_PARENT, 0] == -1 and tree.nf[3, 0] == 0.0  # re-rooted, costs from there
    assert np.all(tree.nf[3, : tree.n] <= IppParams().budget_m + 1e-6)
    # the trajectory starts where the UAV is and follows the old plan up to the new root
    np.testing.assert_allclose(second.trajectory[0][:2], first.trajectory[40][:2], atol=1e-6)
    # the re-evaluated reward of the new best branch is its sweep on the new reward, minus
    # what the root's incoming edge (the stretch flown before the plan applies) swept
    root_edge = sweep_root_edge(planner)
    mask = branch_mask(planner) & ~root_edge
    assert second.reward == pytest.approx(reward2[mask].sum(), rel=1e-12)


def test_a_uav_far_off_its_old_plan_gets_a_fresh_tree_from_where_it_is(
    reward: np.ndarray,
) -> None:
    planner = IppPlanner(GRID, np.random.default_rng(7))
    first = planner.plan(pose=(*CENTRE, 0.0), reward=reward, n_samples=300)
    flown = float(np.hypot(*np.diff(first.trajectory[:41, :2], axis=0).T).sum())
    x, y, yaw = (float(v) for v in first.trajectory[40])
    near = planner.plan(pose=(x + 40.0, y, yaw), reward=reward, flown_m=flown, n_samples=50)
    assert near.stats.nodes_recycled > 0 and planner.last_offtrack_m == pytest.approx(40.0, abs=1)
    flown += float(np.hypot(*np.diff(near.trajectory[:11, :2], axis=0).T).sum())
    far = (x + 400.0, y - 300.0, yaw + 1.0)  # blown off course
    second = planner.plan(pose=far, reward=reward, flown_m=flown, n_samples=50)
    assert second.stats.nodes_recycled == 0 and planner.last_offtrack_m > 300.0
    np.testing.assert_allclose(second.trajectory[0], far, atol=1e-9)


def sweep_root_edge(planner: IppPlanner) -> np.ndarray:
    mask = np.zeros(GRID.shape, dtype=bool)
    mask.ravel()[edge_cells(planner, 0)] = True
    return mask


def edge_cells(planner: IppPlanner, node: int) -> np.ndarray:
    """Flat indices of the cells the stored sweep of ``node``'s incoming edge covers."""
    tree = planner._tree
    assert tree is not None
    base, nr = int(tree.ni[I_RS, node]), int(tree.ni[I_NROWS, node])
    out = [
        tree.rows_pool[k] * GRID.cols + np.arange(tree.iv_pool[i, 0], tree.iv_pool[i, 1] + 1)
        for k in range(base, base + nr)
        for i in range(tree.iv_lo[k], tree.iv_hi[k])
    ]
    return np.concatenate(out) if out else np.empty(0, dtype=np.int64)


def assert_every_reward_counts_its_branch_once(planner: IppPlanner, reward: np.ndarray) -> int:
    """Each live node's reward is the sum of R over the union of its branch's edge sweeps,
    less what the root's incoming edge swept (flown before the plan applies)."""
    tree = planner._tree
    assert tree is not None
    cells = [edge_cells(planner, i) for i in range(tree.n)]
    flat = reward.ravel()
    checked = 0
    for i in range(1, tree.n):
        if tree.ni[I_ALIVE, i] == 0:
            continue
        branch = tree.branch(i)
        covered = np.setdiff1d(np.concatenate([cells[b] for b in branch[1:]]), cells[branch[0]])
        assert tree.nf[F_REW, i] == pytest.approx(flat[covered].sum(), rel=1e-9, abs=1e-9), i
        checked += 1
    return checked


@pytest.mark.parametrize("seed", range(3))
def test_every_node_reward_counts_its_branch_once_grown_and_recycled(seed: int) -> None:
    # a rough reward (every cell differs), so a cell counted twice or missed shows
    rng = np.random.default_rng(100 + seed)
    reward = rng.random(GRID.shape) * blob_reward(CENTRE[0] + 500, CENTRE[1] - 400, 600.0)
    planner = IppPlanner(GRID, np.random.default_rng(seed))
    first = planner.plan(pose=(*CENTRE, 0.0), reward=reward, n_samples=150)
    assert assert_every_reward_counts_its_branch_once(planner, reward) > 100
    flown = float(np.hypot(*np.diff(first.trajectory[:31, :2], axis=0).T).sum())
    pose = tuple(float(v) for v in first.trajectory[30])
    reward2 = reward * rng.uniform(0.2, 1.0, GRID.shape)
    second = planner.plan(pose=pose, reward=reward2, flown_m=flown, n_samples=60)  # type: ignore[arg-type]
    assert second.stats.nodes_recycled > 10
    assert assert_every_reward_counts_its_branch_once(planner, reward2) > 50


def test_recycled_tree_does_not_lose_to_a_rebuilt_one(reward: np.ndarray) -> None:
    gains = []
    for seed in range(6):
        planners = [IppPlanner(GRID, np.random.default_rng(seed)) for _ in range(2)]
        firsts = [p.plan(pose=(*CENTRE, 0.0), reward=reward, n_samples=150) for p in planners]
        pose = tuple(float(v) for v in firsts[0].trajectory[30])
        kept, rebuilt = (
            p.plan(pose=pose, reward=reward, flown_m=300.0, n_samples=100, recycle=r)  # type: ignore[arg-type]
            for p, r in zip(planners, (True, False), strict=True)
        )
        np.testing.assert_array_equal(kept.trajectory[0], rebuilt.trajectory[0])
        gains.append(kept.reward / rebuilt.reward)
    assert np.mean(gains) >= 1.0


def test_anytime_growth_stops_when_told(reward: np.ndarray) -> None:
    calls = iter(range(100))
    planner = IppPlanner(GRID, np.random.default_rng(0))
    plan = planner.plan(
        pose=(*CENTRE, 0.0), reward=reward, should_stop=lambda: next(calls) >= 3, chunk=20
    )
    assert plan.stats.samples == 60


def test_zero_reward_and_bad_input() -> None:
    planner = IppPlanner(GRID, np.random.default_rng(0))
    plan = planner.plan(pose=(*CENTRE, 0.0), reward=np.zeros(GRID.shape))
    assert plan.reward == 0.0 and len(plan.trajectory) == 1  # nothing to gain: stay put
    with pytest.raises(ValidationError, match="reward shape"):
        planner.plan(pose=(*CENTRE, 0.0), reward=np.zeros((3, 3)))
    with pytest.raises(ValidationError, match="finite"):
        planner.plan(pose=(*CENTRE, 0.0), reward=np.full(GRID.shape, np.nan))
    with pytest.raises(ValidationError, match="pose"):
        planner.plan(pose=(math.nan, 0.0, 0.0), reward=np.zeros(GRID.shape))
    with pytest.raises(ValidationError, match=r"ipp\.budget_m"):
        IppParams(budget_m=-1.0)
    with pytest.raises(ValidationError, match="budget_margin_m"):
        IppParams(budget_m=100.0, budget_margin_m=200.0)


# ---- the masked reward formed inside the planner (RegionScale) ------------------------------


@pytest.mark.parametrize("regime", list(Regime))
def test_a_region_scale_plans_exactly_what_the_materialised_masks_plan(
    reward: np.ndarray, regime: Regime
) -> None:
    """At scale the controller hands each planner the shared float32 reward and its mask's value
    per region instead of an (N, rows, cols) array; the plans (tree, waypoints, rewards) must be
    those of the materialised masks, bit for bit, in every regime and across recycling."""
    route = np.array([[r, 150] for r in range(20, 280)], dtype=np.intp)
    regions = build_regions(GRID, route)
    poses = [(601000.0, 5401000.0, 0.0), (602000.0, 5402000.0, 1.0), None]
    own = assign(regions, poses)
    r32 = np.asarray(reward, dtype=np.float32)
    masks = reward_masks(regions, own, regime=regime)
    factors = mask_factors(own, regime=regime)
    np.testing.assert_array_equal(factors[:, regions.labels], masks)
    biased = regime is Regime.SAMPLING_BIAS
    weights = sampling_weights(regions, own, r32) if biased else None
    sfac = sampling_factors(own) if biased else None
    eff = effective_rewards(r32, masks)
    for i in (0, 1, 2):
        a = IppPlanner(GRID, np.random.default_rng(i))
        b = IppPlanner(GRID, np.random.default_rng(i))
        scale = RegionScale(regions.labels, factors[i], None if sfac is None else sfac[i])
        for cycle, flown in enumerate((None, 400.0, 900.0)):
            pa = a.plan(
                pose=(*CENTRE, 0.3 * cycle),
                reward=np.asarray(eff[i], dtype=np.float64),
                sampling_weights=None if weights is None else weights[i],
                flown_m=flown,
            )
            pb = b.plan(pose=(*CENTRE, 0.3 * cycle), reward=r32, scale=scale, flown_m=flown)
            np.testing.assert_array_equal(pa.waypoints, pb.waypoints)
            assert pa.stats == pb.stats
            # the rows the scaled plan made (on first use) are the whole pass's
            wa, wb = a._ws, b._ws
            made = wb.stamp == wb.gen[0]  # (none where the UAV's reward is all zero)
            np.testing.assert_array_equal(wa.csum[made], wb.csum[made])
            np.testing.assert_array_equal(
                wa.cdf.reshape(GRID.shape)[made], wb.cdf.reshape(GRID.shape)[made]
            )
            np.testing.assert_array_equal(wa.row_end, wb.row_end)


def test_a_region_scale_that_does_not_fit_is_refused(reward: np.ndarray) -> None:
    regions = build_regions(GRID, np.array([[r, 150] for r in range(300)], dtype=np.intp))
    k = regions.n_regions
    ones = np.ones(k, np.float32)
    planner = IppPlanner(GRID, np.random.default_rng(0))
    r32 = np.asarray(reward, dtype=np.float32)
    with pytest.raises(ValidationError, match="float32 of the grid's shape"):
        planner.plan(pose=(*CENTRE, 0.0), reward=reward, scale=RegionScale(regions.labels, ones))
    with pytest.raises(ValidationError, match=r"lie in 0\.\."):
        RegionScale(regions.labels, ones[:-1])
    with pytest.raises(ValidationError, match="finite and >= 0"):
        RegionScale(regions.labels, np.full(k, np.nan, np.float32))
    with pytest.raises(ValidationError, match="1-D float32"):
        RegionScale(regions.labels, np.ones(k))
    with pytest.raises(ValidationError, match="2-D int32"):
        RegionScale(regions.labels.astype(np.int64), ones)
    with pytest.raises(ValidationError, match="not both"):
        planner.plan(
            pose=(*CENTRE, 0.0),
            reward=r32,
            sampling_weights=reward,
            scale=RegionScale(regions.labels, ones),
        )
    bad = r32.copy()
    bad[5, 5] = -1.0
    with pytest.raises(ValidationError, match="reward must be finite and >= 0"):
        planner.plan(pose=(*CENTRE, 0.0), reward=bad, scale=RegionScale(regions.labels, ones))


def test_planners_sharing_a_workspace_plan_as_if_each_had_its_own(reward: np.ndarray) -> None:
    """A controller's team shares one set of prefix-sum buffers (50 MB per planner on a
    3.2 M-cell grid otherwise): plans made in turn, on different rewards, are unchanged."""
    shared = IppWorkspace(GRID)
    other = reward[::-1].copy()
    a = [IppPlanner(GRID, np.random.default_rng(s), workspace=shared) for s in (1, 2)]
    b = [IppPlanner(GRID, np.random.default_rng(s)) for s in (1, 2)]
    for cycle, flown in enumerate((None, 300.0, 700.0)):
        for k, r in enumerate((reward, other)):
            pose = (*CENTRE, 0.4 * cycle + k)
            pa = a[k].plan(pose=pose, reward=r, flown_m=flown)
            pb = b[k].plan(pose=pose, reward=r, flown_m=flown)
            np.testing.assert_array_equal(pa.waypoints, pb.waypoints)
            assert pa.stats == pb.stats
    small = Grid(100, 100, 10.0, "EPSG:32632", 600000.0, 5403000.0)
    with pytest.raises(ValidationError, match="workspace of grid"):
        IppPlanner(small, np.random.default_rng(0), workspace=shared)


@pytest.mark.parametrize("power", [2.0, 1.5])
@pytest.mark.parametrize("biased", [False, True])
def test_rows_made_on_first_use_are_the_whole_pass_to_the_bit(power: float, biased: bool) -> None:
    """A plan's prefix sums and sampling CDF, made row by row when first needed from the
    read-only pass's row ends, are the whole pass's floats; a sample falls in the cell the
    whole CDF's searchsorted gives."""
    from planners.ipp import _prefix_sums, _row, _row_totals_scaled, _sample_cell

    rng = np.random.default_rng(11)
    rows, cols = 37, 53
    r32 = rng.random((rows, cols)).astype(np.float32)
    r32[rng.random((rows, cols)) < 0.3] = 0.0
    r32[5] = 0.0  # a row of nothing
    labels = rng.integers(0, 4, (rows, cols)).astype(np.int32)
    factor = np.array([1.0, 0.4, 0.0, 0.7], np.float32)
    sampling = np.array([1.0, 0.2, 0.5, 0.0], np.float32) if biased else np.empty(0, np.float32)
    v = (factor[labels] * r32).astype(np.float64)
    w = (sampling[labels] * r32).astype(np.float64) if biased else v
    csum_ref, cdf_ref = np.empty((rows, cols + 1)), np.empty(rows * cols)
    _prefix_sums(v, w, not biased, power, csum_ref, cdf_ref)
    csum, cdf = np.full((rows, cols + 1), np.nan), np.full(rows * cols, np.nan)
    stamp, gen, row_end = np.zeros(rows, np.int64), np.ones(1, np.int64), np.zeros(rows)
    assert _row_totals_scaled(r32, labels, factor, sampling, power, row_end) == (0, 0)
    np.testing.assert_array_equal(row_end, cdf_ref.reshape(rows, cols)[:, -1])
    lz = (csum, cdf, stamp, gen, r32, labels, factor, sampling, np.array([power]), row_end)
    for u in rng.random(200) * row_end[-1]:
        want = min(int(np.searchsorted(cdf_ref, u, side="right")), rows * cols - 1)
        assert _sample_cell(lz, float(u)) == want
    for r in rng.permutation(rows):
        _row(lz, int(r))
    np.testing.assert_array_equal(csum, csum_ref)
    np.testing.assert_array_equal(cdf, cdf_ref)
