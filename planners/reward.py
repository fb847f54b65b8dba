"""The UAV sensing reward conditioned on the UGV route (Sec. III-C), and its ablations.

Layers (all of the grid's shape):

* corridor relevance ``P(x, t) = exp(-d(x)^2 / (2 w_c^2))``, ``d`` the distance from cell
  ``x`` to the current UGV route (an exact Euclidean distance transform, `planners.distance`)
  [PARAMETERS.md];
* coverage entropy ``H(x, t)`` in [0, 1] from the belief;
* normalised exposure ``lambda_bar = clip(lambda_risk / q_99(lambda_risk), 0, 1)``, ``q_99`` the
  99th percentile of lambda_risk over the passable cells; impassable cells (buildings, water:
  no UGV is ever exposed there) get no exposure term, lambda_bar = 0 (PARAMETERS.md;
  ``lambda_over_passable = False``: over the whole grid, as the first experiments did, when
  the building prior set the scale and drew the exposure-weighted rewards to villages).

The gated reward of the paper (Eq. 7-10), term by term:

* ``I_base = (w_p P + w_h) H``                                  (base importance)
* ``I = (delta_f + (1 - delta_f) P^eta_p) I_base``               (priority gate)
* ``g_exp = sigmoid(kappa (lambda_bar - theta_sigma))``          (exposure gain)
* ``R = (gamma_0 + sigma_g g_exp) I_bar + w_lambda lambda_bar``,  ``I_bar = I / (w_p + w_h)``

The three ablation rewards of Table III (the paper names them; these are our exact forms):

* weighted entropy: ``R = (delta_f + (1 - delta_f) P^eta_p) H`` (uncertainty scaled by a
  corridor-priority overlay; no exposure term);
* additive fusion: ``R = (a_p P + a_h H + a_lambda lambda_bar) / (a_p + a_h + a_lambda)``;
* multiplicative fusion: ``R = P H (delta_f + (1 - delta_f) lambda_bar)`` (the exposure factor is
  floored at delta_f so unexposed corridor cells keep some value).

:class:`RewardMap` holds the current reward: the corridor layer is recomputed when the route
changes, the rest when the belief changes, only over the changed window when the exposure
normaliser ``q_99`` moved by at most ``renormalise_rel_tol`` (else over the whole grid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numba
import numpy as np
from numpy.typing import NDArray

from planners.distance import distance_to
from planners.errors import ValidationError
from planners.grid import Grid

__all__ = [
    "RewardKind",
    "RewardMap",
    "RewardParams",
    "StagedCorridor",
    "additive_reward",
    "corridor_relevance",
    "gated_reward",
    "grid_quantile",
    "multiplicative_reward",
    "normalised_exposure",
    "reward",
    "weighted_entropy_reward",
]

FloatArray = NDArray[np.float64]


class RewardKind(Enum):
    """Which reward a mission uses (Table III)."""

    GATED = "gated"
    WEIGHTED_ENTROPY = "weighted_entropy"
    ADDITIVE = "additive"
    MULTIPLICATIVE = "multiplicative"

    @classmethod
    def from_key(cls, key: str) -> RewardKind:
        try:
            return cls(key.strip().lower().replace("-", "_").replace(" ", "_"))
        except ValueError:
            names = ", ".join(k.value for k in cls)
            raise ValidationError(f"unknown reward {key!r} (known: {names})") from None


@dataclass(frozen=True)
class RewardParams:
    """Reward parameters (PARAMETERS.md, "UAV reward").

    kind : which reward (gated is the paper's; the others are the Table III ablations).
    corridor_width_m : w_c, length scale of the corridor relevance P [m].
    w_p, w_h : weights of corridor relevance and of the constant in I_base.
    delta_f : delta_f in [0, 1], reward floor of off-corridor cells in the priority gate.
    eta_p : eta_p > 0, sharpness of the priority gate.
    kappa, theta_sigma : slope and threshold of the exposure sigmoid gate.
    gamma_0, sigma_g : base and exposure-gated gain on the normalised importance.
    w_lambda : w_lambda, weight of the direct exposure term.
    lambda_quantile : quantile of lambda_risk that normalises it (0.99).
    lambda_over_passable : take that quantile over the passable cells and give impassable
        cells lambda_bar = 0 (when :class:`RewardMap` is told which cells are passable);
        False: over every cell of the grid.
    additive_weights : (a_p, a_h, a_lambda) of the additive ablation.
    renormalise_rel_tol : window updates keep the exposure normaliser while it moved by at
        most this fraction; beyond, the whole grid is recomputed. 0 = always exact.
    """

    kind: RewardKind = RewardKind.GATED
    corridor_width_m: float = 250.0
    w_p: float = 1.0
    w_h: float = 0.5
    delta_f: float = 0.1
    eta_p: float = 2.0
    kappa: float = 10.0
    theta_sigma: float = 0.5
    gamma_0: float = 0.5
    sigma_g: float = 1.0
    w_lambda: float = 0.1
    lambda_quantile: float = 0.99
    additive_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    renormalise_rel_tol: float = 0.02
    lambda_over_passable: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.lambda_over_passable, bool):
            v = self.lambda_over_passable
            raise ValidationError(f"reward.lambda_over_passable must be true or false, got {v!r}")
        if not isinstance(self.kind, RewardKind):
            raise ValidationError(f"reward.kind must be a RewardKind, got {self.kind!r}")
        numbers = {
            "corridor_width_m": (0.0, math.inf, True),
            "w_p": (0.0, math.inf, False),
            "w_h": (0.0, math.inf, False),
            "delta_f": (0.0, 1.0, False),
            "eta_p": (0.0, math.inf, True),
            "kappa": (0.0, math.inf, False),
            "theta_sigma": (-math.inf, math.inf, False),
            "gamma_0": (0.0, math.inf, False),
            "sigma_g": (0.0, math.inf, False),
            "w_lambda": (0.0, math.inf, False),
            "lambda_quantile": (0.0, 1.0, True),
            "renormalise_rel_tol": (0.0, math.inf, False),
        }
        for name, (lo, hi, open_lo) in numbers.items():
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValidationError(f"reward.{name} must be a finite number, got {v!r}")
            if v < lo or v > hi or (open_lo and v == lo):
                raise ValidationError(f"reward.{name} = {v} is out of range")
        if self.w_p + self.w_h <= 0:
            raise ValidationError("reward.w_p + reward.w_h must be > 0")
        a = self.additive_weights
        if len(a) != 3 or any(not math.isfinite(x) or x < 0 for x in a) or sum(a) <= 0:
            raise ValidationError(f"reward.additive_weights must be 3 numbers >= 0, got {a!r}")


# ---- layers ------------------------------------------------------------------------------


def corridor_relevance(grid: Grid, route_cells: NDArray[np.intp], width_m: float) -> FloatArray:
    """P(x) = exp(-d^2 / (2 w_c^2)), d the distance from each cell centre to the nearest route
    cell centre [m]. With no route, P = 0 everywhere."""
    cells = np.asarray(route_cells, dtype=np.intp).reshape(-1, 2)
    if cells.size == 0:
        return np.zeros(grid.shape)
    if np.any(~grid.contains_cell(cells[:, 0], cells[:, 1])):
        raise ValidationError("route cells lie outside the grid")
    on_route = np.zeros(grid.shape, dtype=bool)
    on_route[cells[:, 0], cells[:, 1]] = True
    d = distance_to(on_route, grid.cell_size_m)  # scipy's exact EDT, bit for bit, ~15x faster
    d *= d  # in place, the same operations as exp(-(d * d) / (2 w^2)): one buffer, no copies
    np.negative(d, out=d)
    d /= 2.0 * width_m * width_m
    return np.exp(d, out=d)


@numba.njit(cache=True, nogil=True)
def _above(
    flat: FloatArray, index: NDArray[np.intp], indexed: bool, t: float, out: FloatArray
) -> tuple[int, int, bool]:
    """Copy the values > ``t`` into ``out`` (in order; of ``flat[index]`` when ``indexed``);
    their count, the count of values equal to ``t``, and whether one is NaN."""
    c = 0
    eq = 0
    nan = False
    n = index.size if indexed else flat.size
    for j in range(n):  # branch-free: a branch on v > t would mispredict on every candidate
        v = flat[index[j]] if indexed else flat[j]
        out[c] = v
        c += v > t
        eq += v == t
        nan |= v != v
    return c, eq, nan


def grid_quantile(values: FloatArray, q: float, *, index: NDArray[np.intp] | None = None) -> float:
    """``np.quantile(values, q)`` (linear interpolation; of ``values.ravel()[index]`` when
    ``index`` is given, without gathering them), the same float, ~10x faster on a grid: the
    two order statistics it interpolates lie at or above a threshold read off a strided
    subsample, so only the values above it are partitioned (a block of values equal to it, the
    prior of unobserved cells, is counted, not sorted), and the interpolation is numpy's own
    (``np.quantile`` of those two values at the same fraction). Falls back to ``np.quantile``
    when the threshold turns out too high, for NaN and for small arrays."""
    flat = np.ravel(np.asarray(values, dtype=np.float64))
    idx = np.zeros(0, dtype=np.intp) if index is None else np.asarray(index, dtype=np.intp)
    n = flat.size if index is None else idx.size

    def exact() -> float:
        return float(np.quantile(flat if index is None else flat[idx], q))

    if n < 4096 or not (0.0 < q < 1.0):
        return exact()
    virtual = (n - 1) * q  # numpy's virtual index for the linear method
    k = math.floor(virtual)
    if k + 1 >= n:
        return exact()
    step = n // 2048
    sub = flat[::step] if index is None else flat[idx[::step]]
    j = int((sub.size - 1) * max(0.0, q - 0.01))
    t = float(np.partition(sub, j)[j])  # at q = 0.99, ~4.5 standard errors below it
    out = np.empty(n)  # only the pages of the values above t are ever touched
    c, eq, nan = _above(flat, idx, index is not None, t, out)
    below = n - c - eq
    if nan or below > k or (t == 0.0 and eq > 0):  # NaN, t too high, or zeros of two signs
        return exact()
    # ranks below + eq and up are the values above t, in sorted order; those below are t
    ranks = [r - below - eq for r in (k, k + 1) if r >= below + eq]
    part = np.partition(out[:c], ranks) if ranks else out[:0]
    a, b = (t if r < below + eq else float(part[r - below - eq]) for r in (k, k + 1))
    return float(np.quantile(np.array([a, b]), virtual - k))


def normalised_exposure(
    lambda_risk: FloatArray,
    quantile: float = 0.99,
    *,
    scale: float | None = None,
    cells: NDArray[np.bool_] | None = None,
) -> tuple[FloatArray, float]:
    """lambda_bar = clip(lambda_risk / q, 0, 1) with q the ``quantile`` of lambda_risk over the
    grid, or over ``cells`` (a mask: elsewhere lambda_bar = 0), or the given ``scale``.
    Returns (lambda_bar, q)."""
    lam = np.asarray(lambda_risk, dtype=np.float64)
    if scale is not None:
        q = float(scale)
    elif cells is None:
        q = grid_quantile(lam, quantile)
    else:
        q = grid_quantile(lam, quantile, index=np.flatnonzero(cells)) if cells.any() else 0.0
    if not q > 0:
        return np.zeros_like(lam), q
    out = np.clip(lam / q, 0.0, 1.0)
    if cells is not None:
        out[~cells] = 0.0
    return out, q


def _sigmoid(z: FloatArray) -> FloatArray:
    return np.asarray(0.5 * (1.0 + np.tanh(0.5 * z)), dtype=np.float64)  # overflow-free


def gated_reward(P: FloatArray, H: FloatArray, lam_bar: FloatArray, p: RewardParams) -> FloatArray:
    """R of Eq. 10 (see the module docstring for each term)."""
    i_base = (p.w_p * P + p.w_h) * H
    gate = p.delta_f + (1.0 - p.delta_f) * P**p.eta_p
    i_bar = gate * i_base / (p.w_p + p.w_h)
    g_exp = _sigmoid(p.kappa * (lam_bar - p.theta_sigma))
    return np.asarray((p.gamma_0 + p.sigma_g * g_exp) * i_bar + p.w_lambda * lam_bar)


def weighted_entropy_reward(
    P: FloatArray, H: FloatArray, lam_bar: FloatArray, p: RewardParams
) -> FloatArray:
    """R = (delta_f + (1 - delta_f) P^eta_p) H (no exposure term; lam_bar is ignored)."""
    return np.asarray((p.delta_f + (1.0 - p.delta_f) * P**p.eta_p) * H)


def additive_reward(
    P: FloatArray, H: FloatArray, lam_bar: FloatArray, p: RewardParams
) -> FloatArray:
    """R = (a_p P + a_h H + a_lambda lambda_bar) / (a_p + a_h + a_lambda)."""
    a_p, a_h, a_l = p.additive_weights
    return np.asarray((a_p * P + a_h * H + a_l * lam_bar) / (a_p + a_h + a_l))


def multiplicative_reward(
    P: FloatArray, H: FloatArray, lam_bar: FloatArray, p: RewardParams
) -> FloatArray:
    """R = P H (delta_f + (1 - delta_f) lambda_bar)."""
    return np.asarray(P * H * (p.delta_f + (1.0 - p.delta_f) * lam_bar))


_REWARDS = {
    RewardKind.GATED: gated_reward,
    RewardKind.WEIGHTED_ENTROPY: weighted_entropy_reward,
    RewardKind.ADDITIVE: additive_reward,
    RewardKind.MULTIPLICATIVE: multiplicative_reward,
}


def reward(P: FloatArray, H: FloatArray, lam_bar: FloatArray, params: RewardParams) -> FloatArray:
    """The reward of ``params.kind`` from its three layers."""
    return _REWARDS[params.kind](P, H, lam_bar, params)


# ---- the reward the controller holds ---------------------------------------------------------


class RewardMap:
    """The current reward R(x, t) over a grid, kept up to date with the route and the belief.

    ``version`` increases with every change, so planners can cache on it.
    """

    def __init__(
        self,
        grid: Grid,
        params: RewardParams | None = None,
        *,
        passable: NDArray[np.bool_] | None = None,
    ) -> None:
        """``passable``: the cells a UGV can drive (with ``params.lambda_over_passable``, the
        exposure normaliser is taken over them and the others get no exposure term)."""
        self.grid = grid
        self.params = params or RewardParams()
        if passable is not None and np.shape(passable) != grid.shape:
            raise ValidationError("the passable mask does not match the reward grid")
        self._cells: NDArray[np.bool_] | None = (
            np.asarray(passable, dtype=bool).copy()
            if passable is not None and self.params.lambda_over_passable
            else None
        )
        self._cells_flat = None if self._cells is None else np.flatnonzero(self._cells)
        self._P = np.zeros(grid.shape)
        self._H = np.ones(grid.shape)
        self._lam_bar = np.zeros(grid.shape)
        self._scale = 0.0
        self._lam = np.zeros(grid.shape)
        self._R = np.zeros(grid.shape)
        self._R32 = np.zeros(grid.shape, dtype=np.float32)  # float32(R), kept with it
        self._work = np.zeros(grid.shape)  # the sigmoid's argument of a whole-grid recompute
        self._spare: tuple[FloatArray, FloatArray, NDArray[np.float32]] | None = None
        self._stage_work: FloatArray | None = None
        self.version = 0
        self.full_recomputes = 0

    @staticmethod
    def _ro(a: FloatArray) -> FloatArray:
        v = a.view()
        v.flags.writeable = False
        return v

    @property
    def values(self) -> FloatArray:
        """R(x, t) (read-only)."""
        return self._ro(self._R)

    @property
    def values32(self) -> NDArray[np.float32]:
        """``float32(R)`` (read-only), what the UAV planners take (`planners.ipp.RegionScale`):
        updated where R changed, so it costs no grid pass per planning cycle."""
        v = self._R32.view()
        v.flags.writeable = False
        return v

    @property
    def corridor(self) -> FloatArray:
        return self._ro(self._P)

    @property
    def exposure(self) -> FloatArray:
        """lambda_bar(x, t) (read-only)."""
        return self._ro(self._lam_bar)

    def set_route(self, route_cells: NDArray[np.intp]) -> None:
        """A new UGV route: recompute the corridor layer and the whole reward."""
        self.set_corridor(corridor_relevance(self.grid, route_cells, self.params.corridor_width_m))

    def set_corridor(self, corridor: FloatArray) -> None:
        """A new corridor layer P (`corridor_relevance` of the new route, made elsewhere, e.g.
        beside the controller's step): recompute the whole reward."""
        self._P = self._checked(corridor)
        self._recompute_all()

    def _checked(self, corridor: FloatArray) -> FloatArray:
        P = np.asarray(corridor, dtype=np.float64)
        if P.shape != self.grid.shape:
            raise ValidationError(
                f"corridor layer {P.shape} does not match the grid {self.grid.shape}"
            )
        return np.ascontiguousarray(P)

    def set_belief(
        self,
        entropy: FloatArray,
        lambda_risk: FloatArray,
        *,
        window: tuple[slice, slice] | None = None,
        windows: list[tuple[slice, slice]] | None = None,
    ) -> None:
        """New belief layers; ``window`` (row and column slices), or several ``windows``, say
        where they changed (neither: anywhere)."""
        if entropy.shape != self.grid.shape or lambda_risk.shape != self.grid.shape:
            raise ValidationError("belief layers do not match the reward grid")
        p = self.params
        wins = list(windows or []) + ([window] if window is not None else [])
        if window is None and windows is None:
            self._H = np.array(entropy, dtype=np.float64)
            self._lam = np.array(lambda_risk, dtype=np.float64)
            self._recompute_all()
            return
        for rs, cs in wins:
            self._H[rs, cs] = entropy[rs, cs]
            self._lam[rs, cs] = lambda_risk[rs, cs]
        q = self._quantile()
        if self._scale <= 0 or abs(q - self._scale) > p.renormalise_rel_tol * self._scale:
            self._recompute_all(q)
            return
        for rs, cs in wins:
            sub = None if self._cells is None else self._cells[rs, cs]
            if sub is None:
                self._lam_bar[rs, cs], _ = normalised_exposure(self._lam[rs, cs], scale=self._scale)
            else:
                self._lam_bar[rs, cs] = np.where(
                    sub, np.clip(self._lam[rs, cs] / self._scale, 0.0, 1.0), 0.0
                )
            self._R[rs, cs] = reward(self._P[rs, cs], self._H[rs, cs], self._lam_bar[rs, cs], p)
            self._R32[rs, cs] = self._R[rs, cs]
        self.version += 1

    def _quantile(self) -> float:
        """The exposure normaliser of the current layers (over the passable cells, or all)."""
        q = self.params.lambda_quantile
        if self._cells_flat is None:
            return grid_quantile(self._lam, q)
        if self._cells_flat.size == 0:
            return 0.0
        return grid_quantile(self._lam, q, index=self._cells_flat)

    def _recompute_all(self, q: float | None = None) -> None:
        """lambda_bar at normaliser ``q`` (None: the current one) and R over the whole grid, in
        place (see :meth:`_compute_into`)."""
        if q is None:
            q = self._quantile()
        self._scale = q
        self._compute_into(self._P, q, self._lam_bar, self._work, self._R, self._R32)
        self.version += 1
        self.full_recomputes += 1

    def _compute_into(
        self,
        P: FloatArray,
        q: float,
        lam_bar: FloatArray,
        work: FloatArray,
        R: FloatArray,
        R32: NDArray[np.float32],
    ) -> None:
        """lambda_bar and R of corridor ``P`` over the current belief layers at normaliser
        ``q``, into the given buffers: the same floats as `normalised_exposure` and `reward`,
        in two compiled passes and numpy's tanh for the gated reward (no temporaries of the
        grid's size to allocate and fault in: 3.2 M cells, 0.12 s before, ~0.02 s now)."""
        p = self.params
        lam = self._lam.ravel()
        lb = lam_bar.ravel()
        cells = self._cells.ravel() if self._cells is not None else np.ones(1, dtype=np.bool_)
        gated = p.kind is RewardKind.GATED
        w = work.ravel()
        _exposure_pass(lam, cells, self._cells is not None, q, gated, p.kappa, p.theta_sigma, lb, w)
        if gated:
            np.tanh(w, out=w)
            square = p.eta_p == 2.0
            Pe = P if square else P**p.eta_p  # numpy's own power (and its 2.0 path)
            _gated_pass(
                P.ravel(), np.asarray(Pe).ravel(), square, self._H.ravel(), lb, w,
                p.w_p, p.w_h, p.delta_f, 1.0 - p.delta_f, p.w_p + p.w_h, p.gamma_0, p.sigma_g,
                p.w_lambda, R.ravel(), R32.ravel(),
            )  # fmt: skip
        else:
            R[...] = reward(P, self._H, lam_bar, p)
            R32[...] = R

    def stage_corridor(self, corridor: FloatArray) -> StagedCorridor:
        """What :meth:`set_corridor` would make of ``corridor`` now, computed into spare
        buffers without changing the map: for a thread beside the map's owner, while nothing
        changes the belief layers. :meth:`commit` makes it current."""
        P = self._checked(corridor)
        q = self._quantile()
        spare = self._spare
        self._spare = None
        if spare is None:
            shape = self.grid.shape
            spare = (np.empty(shape), np.empty(shape), np.empty(shape, dtype=np.float32))
        lam_bar, R, R32 = spare
        if self._stage_work is None:  # the staging thread's own (the map's is the owner's)
            self._stage_work = np.empty(self.grid.shape)
        self._compute_into(P, q, lam_bar, self._stage_work, R, R32)
        return StagedCorridor(P, q, lam_bar, R, R32, self.version)

    def commit(self, staged: StagedCorridor) -> None:
        """Make a staged corridor current: the map then is what :meth:`set_corridor` would
        have made at staging. If the belief layers changed since, it is computed again now."""
        if staged.version != self.version:
            self.set_corridor(staged.corridor)
            return
        self._spare = (self._lam_bar, self._R, self._R32)
        self._P, self._scale = staged.corridor, staged.scale
        self._lam_bar, self._R, self._R32 = staged.lam_bar, staged.R, staged.R32
        self.version += 1
        self.full_recomputes += 1


@dataclass(frozen=True, eq=False)
class StagedCorridor:
    """A corridor layer and the reward it makes, computed beside :class:`RewardMap`'s owner
    (:meth:`RewardMap.stage_corridor`) for :meth:`RewardMap.commit`."""

    corridor: FloatArray
    scale: float
    lam_bar: FloatArray
    R: FloatArray
    R32: NDArray[np.float32]
    version: int


@numba.njit(cache=True, nogil=True)
def _exposure_pass(
    lam: FloatArray,
    cells: NDArray[np.bool_],
    masked: bool,
    q: float,
    gated: bool,
    kappa: float,
    theta: float,
    lam_bar: FloatArray,
    work: FloatArray,
) -> None:
    """lam_bar = clip(lam / q, 0, 1) (0 off ``cells`` when ``masked``; 0 everywhere unless
    q > 0), numpy's clip exactly (NaN kept, -0 to +0); for the gated reward also the
    argument of the sigmoid's tanh, ``0.5 * (kappa * (lam_bar - theta))``, into ``work``."""
    positive = q > 0
    for i in range(lam.size):
        x = 0.0
        if positive and (not masked or cells[i]):
            x = lam[i] / q
            if x == x:  # numpy's clip: NaN stays, else max(x, 0) then min(., 1)
                x = x if x > 0.0 else 0.0
                x = x if x < 1.0 else 1.0
        lam_bar[i] = x
        if gated:
            work[i] = 0.5 * (kappa * (x - theta))


@numba.njit(cache=True, nogil=True)
def _gated_pass(
    P: FloatArray,
    Pe: FloatArray,
    square: bool,
    H: FloatArray,
    lam_bar: FloatArray,
    tanh: FloatArray,
    w_p: float,
    w_h: float,
    delta_f: float,
    one_minus_delta_f: float,
    w_sum: float,
    gamma_0: float,
    sigma_g: float,
    w_lambda: float,
    R: FloatArray,
    R32: NDArray[np.float32],
) -> None:
    """`gated_reward`, operation for operation (``tanh`` holds numpy's tanh of the sigmoid's
    half argument; ``Pe`` is P ** eta_p unless ``square``, where it is P * P as numpy's
    power takes it)."""
    for i in range(P.size):
        p = P[i]
        i_base = (w_p * p + w_h) * H[i]
        pe = p * p if square else Pe[i]
        gate = delta_f + one_minus_delta_f * pe
        i_bar = gate * i_base / w_sum
        g_exp = 0.5 * (1.0 + tanh[i])
        r = (gamma_0 + sigma_g * g_exp) * i_bar + w_lambda * lam_bar[i]
        R[i] = r
        R32[i] = np.float32(r)
