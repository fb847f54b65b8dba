"""The shared exposure belief (Sec. III-A): closed forms, monotonicity, bounds, windows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners.belief import (
    BeliefParams,
    ExposureBelief,
    Footprint,
    Threat,
    bernoulli_entropy_bits,
    lognormal_mean,
    lognormal_var,
    risk_surrogate,
)
from planners.errors import ValidationError
from planners.grid import Grid
from planners.terrain import TerrainMap


@pytest.fixture()
def terrain() -> TerrainMap:
    g = Grid(120, 100, 10.0, "EPSG:32632", 600000.0, 5400000.0)
    rng = np.random.default_rng(7)
    return TerrainMap(g, rng.integers(0, 9, g.shape).astype(np.uint8))


def centre(grid: Grid, r: float, c: float) -> tuple[float, float]:
    x, y = grid.cell_to_world(r, c)
    return float(x), float(y)


@pytest.mark.parametrize(("mu", "sigma"), [(-5.8, 0.25), (-7.4, 0.45), (-5.0, 0.5), (1.0, 0.05)])
def test_closed_forms_match_sampling(mu: float, sigma: float) -> None:
    rng = np.random.default_rng(11)
    x = rng.lognormal(mu, sigma, 2_000_000)
    m = lognormal_mean(np.array(mu), np.array(sigma))
    v = lognormal_var(np.array(mu), np.array(sigma))
    assert x.mean() == pytest.approx(float(m), rel=3e-3)
    assert x.var() == pytest.approx(float(v), rel=2e-2)
    alpha = 1.0
    k = 3.0
    risk = risk_surrogate(np.array(mu), np.array(sigma), np.array(k), alpha)
    assert float(risk) == pytest.approx(k * (x.mean() + alpha * x.std()), rel=1e-2)


def test_entropy_mapping_end_points() -> None:
    h = bernoulli_entropy_bits(0.5 * (1.0 + np.array([0.0, 0.9, 0.99, 1.0])))
    assert h[0] == 1.0 and h[-1] == 0.0
    assert np.all(np.diff(h) < 0)


def test_prior_is_table_one(terrain: TerrainMap) -> None:
    b = ExposureBelief.from_terrain(terrain)
    p = BeliefParams()
    np.testing.assert_allclose(b.mu, terrain.prior_log_mean(p.mu0))
    np.testing.assert_allclose(b.sigma, terrain.prior_log_sigma())
    np.testing.assert_array_equal(b.entropy, 1.0)
    np.testing.assert_allclose(
        b.lambda_risk, risk_surrogate(b.mu, b.sigma, np.ones(terrain.grid.shape), p.alpha)
    )


def test_observation_never_raises_sigma_and_only_touches_the_window(terrain: TerrainMap) -> None:
    b = ExposureBelief.from_terrain(terrain)
    g = terrain.grid
    rng = np.random.default_rng(5)
    for _ in range(40):
        fp = Footprint.disc(g, *centre(g, rng.uniform(0, 120), rng.uniform(0, 100)), 200.0)
        assert fp is not None
        before_sigma = b.sigma.copy()
        before_risk = b.lambda_risk.copy()
        noise = rng.normal(0.0, 1.0, fp.mask.shape)
        b.observe(fp, b.mu_prior[fp.rows, fp.cols] + noise)
        assert np.all(b.sigma <= before_sigma + 1e-15)
        outside = np.ones(g.shape, dtype=bool)
        outside[fp.rows, fp.cols] = ~fp.mask
        np.testing.assert_array_equal(b.lambda_risk[outside], before_risk[outside])


def test_observation_never_raises_risk_of_a_threat_free_cell(terrain: TerrainMap) -> None:
    """Noise-free sensing of a truth no worse than the prior: lambda_risk only goes down."""
    b = ExposureBelief.from_terrain(terrain)
    g = terrain.grid
    rng = np.random.default_rng(9)
    truth = b.mu_prior - np.abs(rng.normal(0.0, 0.5, g.shape))
    for _ in range(60):
        fp = Footprint.disc(g, *centre(g, rng.uniform(0, 120), rng.uniform(0, 100)), 150.0)
        assert fp is not None
        before = b.lambda_risk.copy()
        b.observe(fp, truth[fp.rows, fp.cols], p_obs=rng.uniform(0.1, 1.0))
        assert np.all(b.lambda_risk <= before * (1 + 1e-12))
    # coverage-only observations (no mu_obs) too
    fp = Footprint.disc(g, *centre(g, 60, 50), 300.0)
    assert fp is not None
    before = b.lambda_risk.copy()
    b.observe(fp)
    assert np.all(b.lambda_risk <= before * (1 + 1e-12))


def test_bounds_after_many_observations(terrain: TerrainMap) -> None:
    p = BeliefParams()
    b = ExposureBelief.from_terrain(terrain, p)
    g = terrain.grid
    fp = Footprint.disc(g, *centre(g, 60, 50), 2000.0)
    assert fp is not None
    for _ in range(30):
        b.observe(fp, b.mu_prior[fp.rows, fp.cols] + 2.0)
    assert np.all((b.coverage >= 0) & (b.coverage <= 1))
    assert np.all((b.entropy >= 0) & (b.entropy <= 1))
    assert np.all(b.sigma >= p.sigma_min)
    np.testing.assert_allclose(
        b.sigma, np.maximum((1 - p.kappa_sigma) * b.sigma_prior, p.sigma_min)
    )
    # fully observed: mu moves kappa_mu of the way to the observation
    np.testing.assert_allclose(b.mu, b.mu_prior + p.kappa_mu * 2.0, atol=1e-9)


def test_update_formula_for_one_cell() -> None:
    g = Grid(1, 1, 10.0, "EPSG:32632", 600000.0, 5400000.0)
    p = BeliefParams()
    b = ExposureBelief(g, np.array([[-6.0]]), np.array([[0.4]]), p)
    fp = Footprint.disc(g, *centre(g, 0, 0), 5.0)
    assert fp is not None
    b.observe(fp, np.array([[-5.0]]))
    cov = 0.9
    q = (1 + cov) / 2
    h = -(q * math.log2(q) + (1 - q) * math.log2(1 - q))
    s = (1 - h) ** p.gamma_s
    sigma = max((1 - p.kappa_sigma * s) * 0.4, p.sigma_min)
    mu = -6.0 + p.kappa_mu * s * (1.0)
    assert b.coverage[0, 0] == pytest.approx(cov)
    assert b.entropy[0, 0] == pytest.approx(h)
    assert b.sigma[0, 0] == pytest.approx(sigma)
    assert b.mu[0, 0] == pytest.approx(mu)
    e = math.exp(mu + sigma**2 / 2)
    sd = math.sqrt((math.exp(sigma**2) - 1) * math.exp(2 * mu + sigma**2))
    assert b.lambda_risk[0, 0] == pytest.approx(e + p.alpha * sd)
    assert b.expected_rate()[0, 0] == pytest.approx(e)
    assert b.rate_variance()[0, 0] == pytest.approx(sd**2)


def test_threat_amplification_is_max_of_covering_threats(terrain: TerrainMap) -> None:
    b = ExposureBelief.from_terrain(terrain)
    g = terrain.grid
    base = b.lambda_risk.copy()
    assert b.add_threat(Threat(1, *centre(g, 60, 50), 200.0, 4.0))
    assert b.add_threat(Threat(2, *centre(g, 60, 60), 200.0, 9.0))
    assert not b.add_threat(Threat(2, *centre(g, 60, 60), 200.0, 9.0))  # already known
    assert b.k_tau[60, 35] == 4.0 and b.k_tau[60, 60] == 9.0 and b.k_tau[60, 55] == 9.0
    assert b.k_tau[0, 0] == 1.0
    np.testing.assert_allclose(b.lambda_risk, base * b.k_tau)
    # a re-detection that moves a zone replaces it
    b.add_threat(Threat(2, *centre(g, 10, 10), 100.0, 9.0))
    assert b.k_tau[60, 72] == 1.0 and b.k_tau[60, 60] == 4.0 and b.k_tau[10, 10] == 9.0
    np.testing.assert_allclose(b.lambda_risk, base * b.k_tau)


def test_incremental_equals_full_recompute(terrain: TerrainMap) -> None:
    b = ExposureBelief.from_terrain(terrain)
    g = terrain.grid
    rng = np.random.default_rng(1)
    for i in range(20):
        fp = Footprint.disc(g, *centre(g, rng.uniform(0, 120), rng.uniform(0, 100)), 250.0)
        assert fp is not None
        b.observe(fp, b.mu_prior[fp.rows, fp.cols] + rng.normal(0, 0.3, fp.mask.shape))
        if i % 5 == 0:
            b.add_threat(
                Threat(i, *centre(g, rng.uniform(0, 120), rng.uniform(0, 100)), 200.0, 5.0)
            )
    incremental = b.lambda_risk.copy()
    b.recompute()
    np.testing.assert_allclose(b.lambda_risk, incremental, rtol=1e-14)


def test_invalid_inputs(terrain: TerrainMap) -> None:
    with pytest.raises(ValidationError, match=r"belief\.kappa_sigma"):
        BeliefParams(kappa_sigma=1.5)
    with pytest.raises(ValidationError, match=r"belief\.gamma_s"):
        BeliefParams(gamma_s=0.0)
    with pytest.raises(ValidationError, match="multiplier must be >= 1"):
        Threat(3, 0.0, 0.0, 100.0, 0.5)
    with pytest.raises(ValidationError, match="radius"):
        Threat(3, 0.0, 0.0, -1.0, 2.0)
    b = ExposureBelief.from_terrain(terrain)
    fp = Footprint.disc(terrain.grid, *centre(terrain.grid, 5, 5), 100.0)
    assert fp is not None
    with pytest.raises(ValidationError, match="mu_obs shape"):
        b.observe(fp, np.zeros((2, 2)))
    bad = np.full(fp.mask.shape, np.nan)
    with pytest.raises(ValidationError, match="finite"):
        b.observe(fp, bad)
    assert b.version == 0  # nothing changed by the refused calls
    np.testing.assert_array_equal(b.coverage, 0.0)
    with pytest.raises(ValueError):
        b.lambda_risk[0, 0] = 1.0  # read-only views


def test_risk_floor_bounds_every_later_state(terrain: TerrainMap) -> None:
    b = ExposureBelief.from_terrain(terrain)
    floor = b.lambda_risk_floor()
    g = terrain.grid
    rng = np.random.default_rng(2)
    truth = b.mu_prior + rng.normal(0.0, 1.0, g.shape) * b.sigma_prior  # within 4 sigma here
    truth = np.clip(truth, b.mu_prior - 4 * b.sigma_prior, None)
    for i in range(50):
        fp = Footprint.disc(g, *centre(g, rng.uniform(0, 120), rng.uniform(0, 100)), 300.0)
        assert fp is not None
        b.observe(fp, truth[fp.rows, fp.cols])
        if i % 10 == 0:
            b.add_threat(
                Threat(i, *centre(g, rng.uniform(0, 120), rng.uniform(0, 100)), 200.0, 5.0)
            )
        assert np.all(b.lambda_risk >= floor * (1 - 1e-12))
    assert np.all(b.lambda_risk_floor() <= b.lambda_risk)
