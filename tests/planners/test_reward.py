"""The route-conditioned reward (Eq. 7-10), its ablations, and incremental updates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners.errors import ValidationError
from planners.grid import Grid
from planners.reward import (
    RewardKind,
    RewardMap,
    RewardParams,
    corridor_relevance,
    gated_reward,
    grid_quantile,
    normalised_exposure,
    reward,
)

GRID = Grid(60, 80, 10.0, "EPSG:32632", 600000.0, 5400000.0)
ROUTE = np.array([[30, c] for c in range(5, 75)])


def layers(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 1, GRID.shape), 0.003 * np.exp(rng.normal(0, 0.6, GRID.shape))


def test_corridor_relevance_decays_with_distance() -> None:
    P = corridor_relevance(GRID, ROUTE, 250.0)
    assert P[30, 40] == 1.0
    d = 25 * 10.0  # 25 rows off the route
    assert P[5, 40] == pytest.approx(math.exp(-(d * d) / (2 * 250.0**2)))
    assert np.all(np.diff(P[30:, 40]) <= 0)  # monotone away from the route
    assert np.all(corridor_relevance(GRID, np.empty((0, 2), dtype=int), 250.0) == 0)
    with pytest.raises(ValidationError, match="outside the grid"):
        corridor_relevance(GRID, np.array([[100, 5]]), 250.0)


def test_normalised_exposure_uses_the_99th_percentile() -> None:
    _, lam = layers()
    lam_bar, q = normalised_exposure(lam)
    assert q == pytest.approx(np.quantile(lam, 0.99))
    assert lam_bar.max() == 1.0 and lam_bar.min() >= 0
    assert np.mean(lam_bar == 1.0) == pytest.approx(0.01, abs=0.002)


def quantile_cases() -> list[tuple[str, np.ndarray, float]]:
    rng = np.random.default_rng(11)
    prior = np.repeat(0.003 * np.exp(rng.normal(0, 0.5, 8)), 40_000 // 8)  # terrain classes
    observed = prior.copy()
    observed[rng.integers(0, prior.size, 3000)] *= rng.uniform(0.5, 12.0, 3000)
    few_high = np.zeros(250_000)
    few_high[rng.integers(0, few_high.size, 7)] = rng.random(7)
    return [
        ("lognormal grid", 0.003 * np.exp(rng.normal(0, 0.8, (500, 500))), 0.99),
        ("piecewise-constant prior (ties)", rng.permutation(prior), 0.99),
        ("prior with observed cells", observed.reshape(200, 200), 0.99),
        ("sorted ascending", np.sort(rng.random(50_000)), 0.99),
        ("sorted descending", np.sort(rng.random(50_000))[::-1].copy(), 0.99),
        ("constant", np.full((300, 300), 0.004), 0.99),
        ("mostly zero", few_high, 0.99),
        ("heavy tail, median", rng.pareto(1.5, 123_457), 0.5),
        ("heavy tail, q = 0.999", rng.pareto(1.5, 123_457), 0.999),
        ("low quantile", rng.random(70_001), 0.01),
        ("small", rng.random(100), 0.99),
        ("q = 1", rng.random(10_000), 1.0),
        ("q = 0", rng.random(10_000), 0.0),
        ("with inf", np.append(rng.random(9999), np.inf), 0.9999),
        (
            "a tied block across the quantile",
            np.concatenate([rng.random(9000), np.full(900, 2.0), 3 + rng.random(100)]),
            0.99,
        ),
        (
            "a tied block just below it",
            np.concatenate([rng.random(9800), np.full(150, 2.0), 3 + rng.random(50)]),
            0.99,
        ),
        (
            "a tied block ending at it",
            np.concatenate([rng.random(9000), np.full(901, 2.0), 3 + rng.random(99)]),
            0.99,
        ),
        (
            "mostly one prior",
            np.where(rng.random(300_000) < 0.97, 0.0041, rng.random(300_000)),
            0.99,
        ),
    ]


@pytest.mark.parametrize("case", quantile_cases(), ids=lambda c: c[0])
def test_grid_quantile_is_numpys_to_the_bit(case: tuple[str, np.ndarray, float]) -> None:
    _, x, q = case
    assert grid_quantile(x, q) == float(np.quantile(x, q))
    # over a subset of the cells (the passable ones), by index, without gathering them
    rng = np.random.default_rng(x.size)
    for frac in (0.9, 0.5):
        index = np.flatnonzero(rng.random(x.size) < frac)
        if index.size:
            want = float(np.quantile(x.ravel()[index], q))
            assert grid_quantile(x, q, index=index) == want


def test_grid_quantile_propagates_nan_like_numpy() -> None:
    x = np.random.default_rng(2).random((400, 400))
    x[123, 45] = np.nan
    assert math.isnan(grid_quantile(x, 0.99)) and math.isnan(np.quantile(x, 0.99))


def test_gated_reward_term_by_term() -> None:
    p = RewardParams()
    P, H, lb = 0.6, 0.8, 0.7
    i_base = (p.w_p * P + p.w_h) * H
    i = (p.delta_f + (1 - p.delta_f) * P**p.eta_p) * i_base
    g = 1 / (1 + math.exp(-p.kappa * (lb - p.theta_sigma)))
    expected = (p.gamma_0 + p.sigma_g * g) * i / (p.w_p + p.w_h) + p.w_lambda * lb
    got = gated_reward(np.array(P), np.array(H), np.array(lb), p)
    assert float(got) == pytest.approx(expected, rel=1e-12)


def test_gated_reward_properties() -> None:
    p = RewardParams()
    z = np.zeros(3)
    # a fully observed cell keeps only the direct exposure term
    lb = np.array([0.0, 0.5, 1.0])
    np.testing.assert_allclose(gated_reward(np.ones(3), z, lb, p), p.w_lambda * lb)
    # far from the route, reward is low whatever the uncertainty or exposure
    far = gated_reward(np.zeros(1), np.ones(1), np.ones(1), p)
    near = gated_reward(np.ones(1), np.ones(1), np.ones(1), p)
    assert far < 0.2 * near
    # reward rises with P, H and lambda_bar
    grid = np.linspace(0, 1, 11)
    assert np.all(np.diff(gated_reward(grid, np.full(11, 0.7), np.full(11, 0.4), p)) > 0)
    assert np.all(np.diff(gated_reward(np.full(11, 0.7), grid, np.full(11, 0.4), p)) > 0)
    assert np.all(np.diff(gated_reward(np.full(11, 0.7), np.full(11, 0.7), grid, p)) > 0)
    # bounded by gamma_0 + sigma_g + w_lambda
    assert float(near[0]) <= p.gamma_0 + p.sigma_g + p.w_lambda


@pytest.mark.parametrize("kind", list(RewardKind))
def test_every_reward_is_bounded_and_prefers_the_corridor(kind: RewardKind) -> None:
    p = RewardParams(kind=kind)
    H, lam = layers(1)
    P = corridor_relevance(GRID, ROUTE, p.corridor_width_m)
    lb, _ = normalised_exposure(lam)
    R = reward(P, H, lb, p)
    assert R.shape == GRID.shape and np.all(np.isfinite(R)) and np.all(R >= 0)
    assert R[25:35].mean() > R[:5].mean()


def test_ablation_forms() -> None:
    P, H, lb = np.array(0.5), np.array(0.4), np.array(0.9)
    we = reward(P, H, lb, RewardParams(kind=RewardKind.WEIGHTED_ENTROPY))
    assert float(we) == pytest.approx((0.1 + 0.9 * 0.25) * 0.4)
    add = reward(P, H, lb, RewardParams(kind=RewardKind.ADDITIVE))
    assert float(add) == pytest.approx((0.5 + 0.4 + 0.9) / 3)
    mul = reward(P, H, lb, RewardParams(kind=RewardKind.MULTIPLICATIVE))
    assert float(mul) == pytest.approx(0.5 * 0.4 * (0.1 + 0.9 * 0.9))
    assert RewardKind.from_key("Weighted-Entropy") is RewardKind.WEIGHTED_ENTROPY
    with pytest.raises(ValidationError, match="unknown reward 'greedy'"):
        RewardKind.from_key("greedy")


def test_window_updates_match_a_full_recompute() -> None:
    H, lam = layers(2)
    exact = RewardMap(GRID, RewardParams(renormalise_rel_tol=0.0))
    approx = RewardMap(GRID)
    for m in (exact, approx):
        m.set_route(ROUTE)
        m.set_belief(H, lam)
    rng = np.random.default_rng(3)
    for _ in range(30):
        r0, c0 = int(rng.integers(0, 50)), int(rng.integers(0, 70))
        win = (slice(r0, r0 + 10), slice(c0, c0 + 10))
        H[win] *= 0.5
        lam[win] *= rng.uniform(0.7, 1.3)
        for m in (exact, approx):
            m.set_belief(H, lam, window=win)
    reference = RewardMap(GRID)
    reference.set_route(ROUTE)
    reference.set_belief(H, lam)
    np.testing.assert_allclose(exact.values, reference.values, rtol=1e-12)
    # the default keeps a stale normaliser within 2%: rewards move by a bounded amount
    assert np.max(np.abs(approx.values - reference.values)) < 0.05
    assert approx.full_recomputes < exact.full_recomputes
    # the float32 copy the planners take follows every window and full update, exactly
    for m in (exact, approx, reference):
        assert m.values32.dtype == np.float32 and not m.values32.flags.writeable
        np.testing.assert_array_equal(m.values32, m.values.astype(np.float32))


def test_route_change_moves_the_reward() -> None:
    H, lam = layers(4)
    m = RewardMap(GRID)
    m.set_belief(H, lam)
    m.set_route(ROUTE)
    before = m.values.copy()
    v = m.version
    m.set_route(np.array([[r, 10] for r in range(60)]))
    assert m.version > v
    assert m.values[:, 8:12].mean() > before[:, 8:12].mean()


def test_invalid_params() -> None:
    with pytest.raises(ValidationError, match=r"reward\.delta_f"):
        RewardParams(delta_f=1.5)
    with pytest.raises(ValidationError, match=r"reward\.eta_p"):
        RewardParams(eta_p=0.0)
    with pytest.raises(ValidationError, match="additive_weights"):
        RewardParams(additive_weights=(1.0, -1.0, 1.0))


def test_the_exposure_normaliser_is_taken_over_passable_cells() -> None:
    """PARAMETERS.md: lambda_bar = lambda_risk / its 99th percentile over the passable cells;
    impassable cells get no exposure term (a village's building prior no longer sets the
    scale nor draws exposure-weighted rewards onto roofs)."""
    H, lam = layers(5)
    passable = np.ones(GRID.shape, dtype=bool)
    passable[10:30, 20:45] = False  # a "village"
    lam[10:30, 20:45] *= 50.0  # with a much higher prior
    over = RewardMap(GRID, passable=passable)
    grid = RewardMap(GRID, RewardParams(lambda_over_passable=False), passable=passable)
    for m in (over, grid):
        m.set_route(ROUTE)
        m.set_belief(H, lam)
    q = np.quantile(lam[passable], 0.99)
    np.testing.assert_allclose(over.exposure[passable], np.clip(lam[passable] / q, 0, 1))
    assert not over.exposure[~passable].any()
    assert grid.exposure[~passable].mean() > 0.3  # the whole-grid normaliser: roofs glow
    assert over.exposure[passable].mean() > 3 * grid.exposure[passable].mean()
    # window updates keep the rule, and agree with a full recompute
    exact = RewardMap(GRID, RewardParams(renormalise_rel_tol=0.0), passable=passable)
    exact.set_route(ROUTE)
    exact.set_belief(H, lam)
    win = (slice(5, 25), slice(15, 35))
    lam[win] *= 1.5
    exact.set_belief(H, lam, window=win)
    ref = RewardMap(GRID, passable=passable)
    ref.set_route(ROUTE)
    ref.set_belief(H, lam)
    np.testing.assert_allclose(exact.values, ref.values, rtol=1e-12)
    assert not exact.exposure[~passable].any()
    with pytest.raises(ValidationError, match="passable mask"):
        RewardMap(GRID, passable=np.ones((3, 3), dtype=bool))


@pytest.mark.parametrize("kind", list(RewardKind))
@pytest.mark.parametrize("eta_p", [2.0, 1.5])
@pytest.mark.parametrize("passable", [True, False])
def test_a_whole_grid_recompute_is_the_numpy_forms_to_the_bit(
    kind: RewardKind, eta_p: float, passable: bool
) -> None:
    """RewardMap's compiled in-place recompute gives exactly `normalised_exposure` and
    `reward` (the published results depend on every bit)."""
    rng = np.random.default_rng(7)
    H, lam = layers(5)
    lam[rng.random(GRID.shape) < 0.05] *= 40.0  # above the normaliser: clipped to 1
    lam[:3, :3] = 0.0
    cells = rng.random(GRID.shape) < 0.9 if passable else None
    p = RewardParams(kind=kind, eta_p=eta_p)
    m = RewardMap(GRID, p, passable=cells)
    for route in (ROUTE, np.array([[r, 10] for r in range(60)])):
        m.set_route(route)
        m.set_belief(H, lam)
        P = corridor_relevance(GRID, route, p.corridor_width_m)
        lam_bar, _ = normalised_exposure(lam, p.lambda_quantile, cells=cells)
        want = reward(P, H, lam_bar, p)
        np.testing.assert_array_equal(m.exposure, lam_bar)
        np.testing.assert_array_equal(m.values, want)
        np.testing.assert_array_equal(m.values32, want.astype(np.float32))
    zero = RewardMap(GRID, p)  # no exposure anywhere: normaliser 0, lambda_bar 0
    zero.set_route(ROUTE)
    zero.set_belief(H, np.zeros(GRID.shape))
    P = corridor_relevance(GRID, ROUTE, p.corridor_width_m)
    np.testing.assert_array_equal(zero.values, reward(P, H, np.zeros(GRID.shape), p))


def test_a_staged_corridor_is_what_set_corridor_makes_and_a_stale_one_is_made_again() -> None:
    H, lam = layers(6)
    other = np.array([[r, 20] for r in range(60)])
    P = corridor_relevance(GRID, other, 250.0)
    direct, staged = RewardMap(GRID), RewardMap(GRID)
    for m in (direct, staged):
        m.set_route(ROUTE)
        m.set_belief(H, lam)
    before = staged.values.copy()
    s = staged.stage_corridor(P)
    np.testing.assert_array_equal(staged.values, before)  # staging changes nothing
    direct.set_corridor(P)
    staged.commit(s)
    pairs = [
        (direct.values, staged.values),
        (direct.values32, staged.values32),
        (direct.exposure, staged.exposure),
        (direct.corridor, staged.corridor),
    ]
    for a, b in pairs:
        np.testing.assert_array_equal(a, b)
    # staged, then the belief moved: the commit computes it again on the new layers
    s = staged.stage_corridor(corridor_relevance(GRID, ROUTE, 250.0))
    H2 = H.copy()
    H2[10:20, 10:20] *= 0.3
    for m in (direct, staged):
        m.set_belief(H2, lam, window=(slice(10, 20), slice(10, 20)))
    staged.commit(s)
    direct.set_route(ROUTE)
    np.testing.assert_array_equal(direct.values, staged.values)
    with pytest.raises(ValidationError, match="does not match the grid"):
        staged.stage_corridor(np.zeros((3, 3)))
