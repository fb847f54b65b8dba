"""The shared exposure belief of Sec. III-A: a log-normal exposure rate per grid cell.

Per cell ``x`` the latent exposure rate is ``lambda(x) ~ LogNormal(mu(x), sigma(x)^2)`` [1/s].

* Prior: ``mu_ln(x) = mu_0 + Delta mu_l(x)`` and ``sigma_ln(x) = sigma_l(x)`` from the terrain
  class (Table I).
* Coverage: each observation of a cell with detection probability ``p_obs`` updates
  ``cov <- 1 - (1 - cov)(1 - p_obs)``.
* Entropy: ``H = h_b((1 + cov) / 2)`` with ``h_b`` the Bernoulli-Shannon entropy in bits, so
  ``H = 1`` unobserved and ``H -> 0`` as ``cov -> 1``. Confidence ``s = (1 - H)^gamma_s``.
* ``sigma_eff = max((1 - kappa_sigma s) sigma_ln, sigma_min)`` (never above the prior).
* ``mu_eff = mu_ln + kappa_mu s (mu_obs - mu_ln)``, ``mu_obs`` the observed base log-rate.
* Threat amplification ``k_tau(x)``: the largest multiplier of the detected threat zones that
  cover ``x``, else 1.
* Closed forms: ``E[lambda] = exp(mu + sigma^2 / 2)``,
  ``Var[lambda] = (exp(sigma^2) - 1) exp(2 mu + sigma^2)``, and the risk-averse surrogate
  ``lambda_risk = k_tau (E + alpha sqrt(Var))``
  ``= k_tau exp(mu + sigma^2/2) (1 + alpha sqrt(exp(sigma^2) - 1))``.

Every update touches only the window of cells a footprint or threat disc covers and keeps
``lambda_risk`` current in that window, so a planner can read :attr:`ExposureBelief.lambda_risk`
at any time without a full recompute.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planners.errors import ValidationError
from planners.grid import Grid
from planners.terrain import TerrainMap, TerrainTable

__all__ = [
    "BeliefParams",
    "ExposureBelief",
    "Footprint",
    "Threat",
    "bernoulli_entropy_bits",
    "lognormal_mean",
    "lognormal_var",
    "risk_surrogate",
]


@dataclass(frozen=True)
class BeliefParams:
    """Belief parameters (PARAMETERS.md, "Belief").

    mu0 : mu_0, base log-mean exposure rate of a road cell [ln(1/s)]; default ln(0.003).
    p_obs : detection probability of one observation of a cell inside a footprint.
    gamma_s : gamma_s > 0, nonlinearity of the entropy -> confidence map s = (1 - H)^gamma_s.
    kappa_sigma : kappa_sigma in [0, 1], largest relative reduction of sigma_ln.
    kappa_mu : kappa_mu in [0, 1], how far the log-mean moves toward the observation.
    sigma_min : sigma_min >= 0, floor of the effective log-standard-deviation.
    alpha : alpha >= 0, risk aversion of the surrogate lambda_risk.
    """

    mu0: float = math.log(0.003)
    p_obs: float = 0.9
    gamma_s: float = 2.0
    kappa_sigma: float = 0.7
    kappa_mu: float = 0.05
    sigma_min: float = 0.05
    alpha: float = 1.0

    def __post_init__(self) -> None:
        def check(name: str, lo: float, hi: float, *, open_lo: bool = False) -> None:
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValidationError(f"belief.{name} must be a finite number, got {v!r}")
            if v < lo or v > hi or (open_lo and v == lo):
                bracket = "(" if open_lo else "["
                raise ValidationError(f"belief.{name} must be in {bracket}{lo}, {hi}], got {v}")

        check("mu0", -math.inf, math.inf)
        check("p_obs", 0.0, 1.0, open_lo=True)
        check("gamma_s", 0.0, math.inf, open_lo=True)
        check("kappa_sigma", 0.0, 1.0)
        check("kappa_mu", 0.0, 1.0)
        check("sigma_min", 0.0, math.inf)
        check("alpha", 0.0, math.inf)


@dataclass(frozen=True)
class Threat:
    """A detected threat zone: disc of ``radius_m`` around world ``(x_m, y_m)``.

    multiplier : k >= 1, factor on the exposure rate inside the zone.
    """

    threat_id: int
    x_m: float
    y_m: float
    radius_m: float
    multiplier: float

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "radius_m", "multiplier"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValidationError(f"threat {self.threat_id}: {name} must be finite, got {v}")
        if self.radius_m <= 0:
            raise ValidationError(
                f"threat {self.threat_id}: radius must be > 0, got {self.radius_m}"
            )
        if self.multiplier < 1.0:
            raise ValidationError(
                f"threat {self.threat_id}: multiplier must be >= 1, got {self.multiplier}"
            )


@dataclass(frozen=True, eq=False)
class Footprint:
    """The cells a sensor footprint covers: a window of the grid and a mask over it."""

    rows: slice
    cols: slice
    mask: NDArray[np.bool_]

    @classmethod
    def disc(cls, grid: Grid, x_m: float, y_m: float, radius_m: float) -> Footprint | None:
        """Cells whose centres lie within ``radius_m`` of ``(x_m, y_m)``; None if none do."""
        window = grid.disc_window(x_m, y_m, radius_m)
        if window is None:
            return None
        return cls(*window)


def bernoulli_entropy_bits(p: NDArray[np.float64]) -> NDArray[np.float64]:
    """h_b(p) = -p log2 p - (1 - p) log2 (1 - p), with h_b(0) = h_b(1) = 0."""
    p = np.asarray(p, dtype=np.float64)
    q = 1.0 - p
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -(np.where(p > 0, p * np.log2(p), 0.0) + np.where(q > 0, q * np.log2(q), 0.0))
    return np.asarray(h, dtype=np.float64)


def lognormal_mean(mu: NDArray[np.float64], sigma: NDArray[np.float64]) -> NDArray[np.float64]:
    """E[lambda] = exp(mu + sigma^2 / 2)."""
    return np.asarray(np.exp(mu + 0.5 * sigma * sigma), dtype=np.float64)


def lognormal_var(mu: NDArray[np.float64], sigma: NDArray[np.float64]) -> NDArray[np.float64]:
    """Var[lambda] = (exp(sigma^2) - 1) exp(2 mu + sigma^2)."""
    s2 = sigma * sigma
    return np.asarray(np.expm1(s2) * np.exp(2.0 * mu + s2), dtype=np.float64)


def risk_surrogate(
    mu: NDArray[np.float64],
    sigma: NDArray[np.float64],
    k_tau: NDArray[np.float64],
    alpha: float,
) -> NDArray[np.float64]:
    """lambda_risk = k_tau (E[lambda] + alpha sqrt(Var[lambda])) (Eq. 3), in closed form."""
    s2 = sigma * sigma
    return np.asarray(
        k_tau * np.exp(mu + 0.5 * s2) * (1.0 + alpha * np.sqrt(np.expm1(s2))), dtype=np.float64
    )


class ExposureBelief:
    """The shared exposure belief over a grid (Sec. III-A).

    Arrays (all of shape ``grid.shape``, read-only views for callers):
    ``mu_prior``, ``sigma_prior`` (the terrain prior), ``coverage``, ``mu_obs`` (the last
    observed base log-rate, equal to the prior where nothing was observed), ``k_tau``, and the
    derived ``entropy``, ``mu``, ``sigma``, ``lambda_risk``.
    """

    def __init__(
        self,
        grid: Grid,
        mu_prior: NDArray[np.float64],
        sigma_prior: NDArray[np.float64],
        params: BeliefParams | None = None,
    ) -> None:
        if mu_prior.shape != grid.shape or sigma_prior.shape != grid.shape:
            raise ValidationError(
                f"prior arrays {mu_prior.shape}/{sigma_prior.shape} must match grid {grid.shape}"
            )
        if not (np.all(np.isfinite(mu_prior)) and np.all(np.isfinite(sigma_prior))):
            raise ValidationError("prior arrays must be finite")
        if np.any(sigma_prior < 0):
            raise ValidationError("prior sigma must be >= 0")
        self.grid = grid
        self.params = params or BeliefParams()
        self._mu_prior = np.array(mu_prior, dtype=np.float64)
        self._sigma_prior = np.array(sigma_prior, dtype=np.float64)
        self._cov = np.zeros(grid.shape, dtype=np.float64)
        self._mu_obs = self._mu_prior.copy()
        self._k_tau = np.ones(grid.shape, dtype=np.float64)
        self._threats: dict[int, Threat] = {}
        # derived layers, kept current window by window
        self._entropy = np.ones(grid.shape, dtype=np.float64)
        self._mu = self._mu_prior.copy()
        self._sigma = np.maximum(self._sigma_prior, self.params.sigma_min)
        self._lambda_risk = np.empty(grid.shape, dtype=np.float64)
        self.recompute()
        self.version = 0  # bumped on every change; planners cache on it

    @classmethod
    def from_terrain(
        cls,
        terrain: TerrainMap,
        params: BeliefParams | None = None,
        table: TerrainTable | None = None,
    ) -> ExposureBelief:
        """The prior belief of a terrain map: mu_ln = mu_0 + Delta mu_l, sigma_ln = sigma_l."""
        p = params or BeliefParams()
        return cls(
            terrain.grid,
            terrain.prior_log_mean(p.mu0, table),
            terrain.prior_log_sigma(table),
            p,
        )

    # ---- read-only layers ----------------------------------------------------------------
    @staticmethod
    def _ro(a: NDArray[np.float64]) -> NDArray[np.float64]:
        v = a.view()
        v.flags.writeable = False
        return v

    @property
    def mu_prior(self) -> NDArray[np.float64]:
        return self._ro(self._mu_prior)

    @property
    def sigma_prior(self) -> NDArray[np.float64]:
        return self._ro(self._sigma_prior)

    @property
    def coverage(self) -> NDArray[np.float64]:
        return self._ro(self._cov)

    @property
    def mu_obs(self) -> NDArray[np.float64]:
        return self._ro(self._mu_obs)

    @property
    def k_tau(self) -> NDArray[np.float64]:
        return self._ro(self._k_tau)

    @property
    def entropy(self) -> NDArray[np.float64]:
        return self._ro(self._entropy)

    @property
    def mu(self) -> NDArray[np.float64]:
        """mu_eff(x, t)."""
        return self._ro(self._mu)

    @property
    def sigma(self) -> NDArray[np.float64]:
        """sigma_ln^eff(x, t)."""
        return self._ro(self._sigma)

    @property
    def lambda_risk(self) -> NDArray[np.float64]:
        """lambda_risk(x, t) of Eq. 3 [1/s]."""
        return self._ro(self._lambda_risk)

    @property
    def threats(self) -> tuple[Threat, ...]:
        return tuple(self._threats.values())

    def expected_rate(self) -> NDArray[np.float64]:
        """E[lambda(x, t)] including threat amplification: k_tau exp(mu + sigma^2/2)."""
        return self._k_tau * lognormal_mean(self._mu, self._sigma)

    def rate_variance(self) -> NDArray[np.float64]:
        """Var[lambda(x, t)] including threat amplification: k_tau^2 Var."""
        return self._k_tau**2 * lognormal_var(self._mu, self._sigma)

    def lambda_risk_floor(self, *, margin_sigmas: float = 4.0) -> NDArray[np.float64]:
        """A per-cell lower bound of the lambda_risk later observations can produce.

        Threats only raise lambda_risk (k_tau >= 1); sigma falls no lower than
        ``max((1 - kappa_sigma) sigma_ln, sigma_min)``; the log-mean moves toward the observed
        log-rate by at most ``kappa_mu (mu_obs - mu_ln)``, and the bound assumes observations
        no more than ``margin_sigmas`` prior standard deviations below the prior (and never
        below what was already observed). The UGV planner's cost-to-go heuristic is built on
        it and checks it against the live costs, so a violated assumption costs search time,
        never optimality.
        """
        p = self.params
        sigma_lo = np.minimum(
            np.maximum((1.0 - p.kappa_sigma) * self._sigma_prior, p.sigma_min), self._sigma
        )
        mu_lo = np.minimum(
            self._mu_prior - p.kappa_mu * margin_sigmas * self._sigma_prior, self._mu
        )
        return risk_surrogate(mu_lo, sigma_lo, np.ones_like(mu_lo), p.alpha)

    # ---- updates -------------------------------------------------------------------------
    def _refresh(self, rs: slice, cs: slice) -> None:
        """Recompute the derived layers over one window from cov, mu_obs and k_tau."""
        p = self.params
        cov = self._cov[rs, cs]
        h = bernoulli_entropy_bits(0.5 * (1.0 + cov))
        s = (1.0 - h) ** p.gamma_s
        sig0 = self._sigma_prior[rs, cs]
        mu0 = self._mu_prior[rs, cs]
        sigma = np.maximum((1.0 - p.kappa_sigma * s) * sig0, p.sigma_min)
        mu = mu0 + p.kappa_mu * s * (self._mu_obs[rs, cs] - mu0)
        self._entropy[rs, cs] = h
        self._sigma[rs, cs] = sigma
        self._mu[rs, cs] = mu
        self._lambda_risk[rs, cs] = risk_surrogate(mu, sigma, self._k_tau[rs, cs], p.alpha)

    def recompute(self) -> None:
        """Recompute every derived layer over the whole grid."""
        whole = slice(0, None)
        self._refresh(whole, whole)

    def observe(
        self,
        footprint: Footprint,
        mu_obs: NDArray[np.float64] | None = None,
        *,
        p_obs: float | None = None,
    ) -> None:
        """One observation of every cell in ``footprint``.

        mu_obs : observed base log-rates over the footprint's window (shape of its mask), or
            None when the sensor reports coverage only (mu then keeps its last observation).
        p_obs : detection probability of this observation; defaults to ``params.p_obs``.
        """
        p = self.params.p_obs if p_obs is None else float(p_obs)
        if not 0.0 <= p <= 1.0:
            raise ValidationError(f"p_obs must be in [0, 1], got {p}")
        rs, cs, m = footprint.rows, footprint.cols, footprint.mask
        cov = self._cov[rs, cs]
        if cov.shape != m.shape:
            raise ValidationError(f"footprint mask {m.shape} does not match its window {cov.shape}")
        obs = None
        if mu_obs is not None:  # validate everything before changing anything
            obs = np.asarray(mu_obs, dtype=np.float64)
            if obs.shape != m.shape:
                raise ValidationError(f"mu_obs shape {obs.shape} != footprint window {m.shape}")
            if not np.all(np.isfinite(obs[m])):
                raise ValidationError("mu_obs must be finite inside the footprint")
        cov[m] = 1.0 - (1.0 - cov[m]) * (1.0 - p)
        if obs is not None:
            self._observe_cells(rs, cs, m, obs)
        self._refresh(rs, cs)
        self.version += 1

    def _observe_cells(
        self, rs: slice, cs: slice, m: NDArray[np.bool_], obs: NDArray[np.float64]
    ) -> None:
        """The observed log-rates of a footprint's cells (``m`` over its window), validated."""
        self._mu_obs[rs, cs][m] = obs[m]

    def add_threat(self, threat: Threat) -> bool:
        """Record a detected threat zone; returns False if its id was already known.

        A re-detection with a changed position, radius or multiplier replaces the old zone.
        """
        old = self._threats.get(threat.threat_id)
        if old == threat:
            return False
        self._threats[threat.threat_id] = threat
        if old is not None:
            self._rebuild_k_tau(old)
        self._paint_threat(threat)
        self.version += 1
        return old is None

    def _paint_threat(self, threat: Threat) -> None:
        window = self.grid.disc_window(threat.x_m, threat.y_m, threat.radius_m)
        if window is None:
            return
        rs, cs, m = window
        k = self._k_tau[rs, cs]
        k[m] = np.maximum(k[m], threat.multiplier)
        self._refresh(rs, cs)

    def _rebuild_k_tau(self, old: Threat) -> None:
        window = self.grid.disc_window(old.x_m, old.y_m, old.radius_m)
        if window is None:
            return
        rs, cs, _ = window
        self._k_tau[rs, cs] = 1.0
        for t in self._threats.values():
            self._paint_threat(t)
        self._refresh(rs, cs)
