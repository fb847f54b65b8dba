"""Ground truth of one trial: the true exposure field and the hidden threat zones.

PARAMETERS.md ("World and vehicles"):

* true base exposure ``lambda_base(x) = exp(mu_ln(x) + eps(x))``, ``mu_ln`` the terrain prior
  and ``eps = sigma_l(x) z(x)``, ``z`` a unit-variance smooth Gaussian random field with a
  Gaussian correlation of length ``corr_length_m`` (300 m);
* ``n_threats`` (10) threat zones, radius uniform in ``radius_m`` (150-350 m), multiplier
  log-uniform in ``multiplier`` (4-12), flat inside with a ``soft_edge_m`` (50 m) linear edge
  centred on the radius; the true rate is ``lambda_base`` times the largest threat factor;
* at least ``min_on_route`` (3) zones intersect the initial UGV route -- each of the routes
  given, when the methods compared start on different routes -- and (``clear_m``) none
  reaches within ``clear_m`` of the given points (the UGV's start and goal). Sampled by
  rejection: all ``n_threats`` centres are drawn uniformly over the grid, and the draw is
  kept only if it meets both conditions (so the accepted zones keep the uniform placement,
  conditioned on the event); at most ``max_draws`` draws one by one, then (a rare trial whose
  routes few zones can cross together, e.g. two far-apart routes) up to ``batch_draws`` more
  in vectorised batches from the same generator -- the same distribution, so every trial
  accepted within the first ``max_draws`` keeps its draw -- else an error;
* detection is noise-free: a footprint detects a zone when it overlaps any part of it
  (``detection = "overlap"``: the footprint disc meets the zone's disc, PARAMETERS.md), or,
  as the first experiments ran, only when it covers the zone's centre (``"centre"``).

Everything comes from one ``numpy.random.Generator``: a trial is a pure function of its seed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.ndimage
from numpy.typing import NDArray

from planners.belief import Threat
from planners.errors import ValidationError
from planners.grid import Grid
from planners.terrain import TerrainMap, TerrainTable

__all__ = ["DETECTION_MODES", "GroundTruth", "WorldParams", "sample_ground_truth", "smooth_field"]

DETECTION_MODES = ("overlap", "centre")

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class WorldParams:
    """Ground-truth parameters (PARAMETERS.md)."""

    mu0: float = math.log(0.003)
    corr_length_m: float = 300.0
    n_threats: int = 10
    min_on_route: int = 3
    radius_m: tuple[float, float] = (150.0, 350.0)
    multiplier: tuple[float, float] = (4.0, 12.0)
    soft_edge_m: float = 50.0
    max_draws: int = 200_000
    batch_draws: int = 50_000_000  # more draws, vectorised, after max_draws (see above)
    detection: str = "overlap"
    clear_m: float = 0.0  # margin between a zone's edge and a kept-clear point [m]

    def __post_init__(self) -> None:
        if self.detection not in DETECTION_MODES:
            raise ValidationError(
                f"world.detection must be one of {', '.join(DETECTION_MODES)}, "
                f"got {self.detection!r}"
            )
        if not (math.isfinite(self.clear_m) and self.clear_m >= 0):
            raise ValidationError(f"world.clear_m must be >= 0, got {self.clear_m}")
        if not (self.n_threats >= 0 and 0 <= self.min_on_route <= self.n_threats):
            raise ValidationError("world: need 0 <= min_on_route <= n_threats")
        lo, hi = self.radius_m
        if not 0 < lo <= hi:
            raise ValidationError(f"world.radius_m must be 0 < low <= high, got {self.radius_m}")
        lo, hi = self.multiplier
        if not 1 <= lo <= hi:
            raise ValidationError(
                f"world.multiplier must be 1 <= low <= high, got {self.multiplier}"
            )
        if self.corr_length_m <= 0 or self.soft_edge_m < 0:
            raise ValidationError("world.corr_length_m must be > 0 and soft_edge_m >= 0")


def smooth_field(shape: tuple[int, int], corr_cells: float, rng: np.random.Generator) -> FloatArray:
    """A unit-variance Gaussian random field whose correlation falls as exp(-d^2 / (2 l^2))
    with ``l = corr_cells`` (a Gaussian kernel of std l / sqrt(2) over white noise)."""
    white = rng.standard_normal(shape)
    f = scipy.ndimage.gaussian_filter(white, corr_cells / math.sqrt(2.0), mode="wrap")
    std = float(f.std())
    return np.asarray(f / std if std > 0 else f, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """The true world of one trial (the planners never see it; sensors and metrics do)."""

    grid: Grid
    base_log_rate: FloatArray  # mu_ln + eps, ln(1/s)
    threats: tuple[Threat, ...]
    soft_edge_m: float
    detection: str = "overlap"

    def reach_m(self, t: Threat) -> float:
        """How far from its centre zone ``t`` raises the rate (its radius and half the edge)."""
        return t.radius_m + self.soft_edge_m / 2

    @property
    def base_rate(self) -> FloatArray:
        """lambda_base(x) [1/s]."""
        return np.exp(self.base_log_rate)

    def threat_factor(self) -> FloatArray:
        """Largest threat multiplier over each cell (1 outside every zone)."""
        g = self.grid
        k = np.ones(g.shape)
        for t in self.threats:
            reach = t.radius_m + self.soft_edge_m / 2
            window = g.disc_window(t.x_m, t.y_m, reach)
            if window is None:
                continue
            rs, cs, _ = window
            rr, cc = np.mgrid[rs, cs]
            x, y = g.cell_to_world(rr, cc)
            d = np.hypot(x - t.x_m, y - t.y_m)
            if self.soft_edge_m > 0:
                w = np.clip((reach - d) / self.soft_edge_m, 0.0, 1.0)
            else:
                w = (d <= t.radius_m).astype(float)
            k[rs, cs] = np.maximum(k[rs, cs], 1.0 + (t.multiplier - 1.0) * w)
        return k

    def rate(self) -> FloatArray:
        """The true exposure rate lambda(x) = lambda_base(x) * threat factor [1/s]."""
        return self.base_rate * self.threat_factor()

    def detect(self, x_m: float, y_m: float, radius_m: float) -> list[Threat]:
        """Threat zones a footprint of ``radius_m`` at ``(x_m, y_m)`` detects: those it
        overlaps (``detection = "overlap"``) or whose centre it covers (``"centre"``)."""
        if self.detection == "centre":
            return [t for t in self.threats if math.hypot(t.x_m - x_m, t.y_m - y_m) <= radius_m]
        return [
            t
            for t in self.threats
            if math.hypot(t.x_m - x_m, t.y_m - y_m) <= radius_m + self.reach_m(t)
        ]

    def detect_reach_m(self, t: Threat, radius_m: float) -> float:
        """The farthest zone ``t``'s centre can be from a footprint of ``radius_m`` and be
        detected (:meth:`detect`)."""
        return radius_m if self.detection == "centre" else radius_m + self.reach_m(t)

    def zones_on(self, cells: NDArray[np.intp]) -> list[Threat]:
        """Threat zones that cover at least one of ``cells`` (a route)."""
        x, y = self.grid.cell_to_world(cells[:, 0], cells[:, 1])
        return [t for t in self.threats if np.any(np.hypot(x - t.x_m, y - t.y_m) <= t.radius_m)]


def sample_ground_truth(
    terrain: TerrainMap,
    route_cells: NDArray[np.intp] | Sequence[NDArray[np.intp]],
    rng: np.random.Generator,
    params: WorldParams | None = None,
    table: TerrainTable | None = None,
    *,
    keep_clear_xy: Sequence[tuple[float, float]] = (),
) -> GroundTruth:
    """Draw one trial's ground truth (see the module docstring for the distribution).

    ``route_cells``: the initial UGV route, ``(n, 2)`` cells, or a sequence of routes (one per
    method compared that starts on its own route), each of which must cross ``min_on_route``
    zones. ``keep_clear_xy``: world points no zone may reach (within ``params.clear_m``)."""
    p = params or WorldParams()
    g = terrain.grid
    z = smooth_field(g.shape, p.corr_length_m / g.cell_size_m, rng)
    base = terrain.prior_log_mean(p.mu0, table) + terrain.prior_log_sigma(table) * z
    routes = (
        [np.asarray(route_cells, dtype=np.intp)]
        if isinstance(route_cells, np.ndarray)
        else [np.asarray(r, dtype=np.intp) for r in route_cells]
    )
    on_xy = [g.cell_to_world(r[:, 0], r[:, 1]) for r in routes]
    cells = routes[0]
    clear = np.array(keep_clear_xy, dtype=float).reshape(-1, 2)
    x0, y0, x1, y1 = g.bounds_xy
    for _ in range(p.max_draws):
        cx = rng.uniform(x0, x1, p.n_threats)
        cy = rng.uniform(y0, y1, p.n_threats)
        rad = rng.uniform(p.radius_m[0], p.radius_m[1], p.n_threats)
        mult = np.exp(
            rng.uniform(math.log(p.multiplier[0]), math.log(p.multiplier[1]), p.n_threats)
        )
        if len(clear) and p.n_threats:
            d = np.hypot(clear[:, None, 0] - cx[None, :], clear[:, None, 1] - cy[None, :])
            if np.any(d <= rad[None, :] + p.soft_edge_m / 2 + p.clear_m):
                continue
        ok = True
        for rx, ry in on_xy:  # how many zones cover a cell of each route
            d2 = (rx[None, :] - cx[:, None]) ** 2 + (ry[None, :] - cy[:, None]) ** 2
            if int(np.count_nonzero((d2 <= (rad**2)[:, None]).any(axis=1))) < p.min_on_route:
                ok = False
                break
        if ok:
            threats = tuple(
                Threat(i, float(cx[i]), float(cy[i]), float(rad[i]), float(mult[i]))
                for i in range(p.n_threats)
            )
            return GroundTruth(g, base, threats, p.soft_edge_m, p.detection)
    found = _batched_draws(g, on_xy, clear, p, rng)
    if found is not None:
        cx, cy, rad, mult = found
        threats = tuple(
            Threat(i, float(cx[i]), float(cy[i]), float(rad[i]), float(mult[i]))
            for i in range(p.n_threats)
        )
        return GroundTruth(g, base, threats, p.soft_edge_m, p.detection)
    raise ValidationError(
        f"could not place {p.min_on_route} of {p.n_threats} threat zones on "
        f"{'the route' if len(routes) == 1 else f'each of {len(routes)} routes'}"
        f"{' clear of the start and goal' if len(clear) else ''} in "
        f"{p.max_draws + p.batch_draws} draws "
        f"(route of {len(cells)} cells)"
    )


_BATCH = 8192


def _batched_draws(
    g: Grid,
    on_xy: Sequence[tuple[FloatArray, FloatArray]],
    clear: FloatArray,
    p: WorldParams,
    rng: np.random.Generator,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
    """The rejection sampler of :func:`sample_ground_truth`, ``_BATCH`` draws at a time (the
    same distribution): the first accepted draw, or None after ``p.batch_draws``. Whether a
    zone crosses a route is read off the route's distance transform (cell-centre distances)
    and checked exactly where that is within half a cell diagonal of the radius."""
    n = p.n_threats
    if n == 0 or p.batch_draws <= 0:
        return None
    x0, y0, x1, y1 = g.bounds_xy
    slack = g.cell_size_m * math.sqrt(2.0) / 2 + 1e-9
    fields = []
    for rx, ry in on_xy:
        r, c = g.world_to_cell(rx, ry, clip=True)
        mask = np.ones(g.shape, dtype=bool)
        mask[r, c] = False
        fields.append(scipy.ndimage.distance_transform_edt(mask) * g.cell_size_m)
    lo, hi = math.log(p.multiplier[0]), math.log(p.multiplier[1])
    for _ in range(-(-p.batch_draws // _BATCH)):
        cx = rng.uniform(x0, x1, (_BATCH, n))
        cy = rng.uniform(y0, y1, (_BATCH, n))
        rad = rng.uniform(p.radius_m[0], p.radius_m[1], (_BATCH, n))
        mult = np.exp(rng.uniform(lo, hi, (_BATCH, n)))
        ok = np.ones(_BATCH, dtype=bool)
        if len(clear):
            d = np.hypot(
                clear[None, None, :, 0] - cx[..., None], clear[None, None, :, 1] - cy[..., None]
            )
            ok &= ~np.any(d <= (rad + p.soft_edge_m / 2 + p.clear_m)[..., None], axis=(1, 2))
        rr, cc = g.world_to_cell(cx, cy, clip=True)
        for field, (rx, ry) in zip(fields, on_xy, strict=True):
            if not ok.any():
                break
            dist = field[rr, cc]
            hit = dist + slack < rad  # surely crosses: a route cell centre within the radius
            unsure = ~hit & (dist - slack <= rad)
            for b, i in zip(*np.nonzero(unsure & ok[:, None]), strict=True):
                d2 = (rx - cx[b, i]) ** 2 + (ry - cy[b, i]) ** 2
                hit[b, i] = bool(np.any(d2 <= rad[b, i] ** 2))
            ok &= np.count_nonzero(hit, axis=1) >= p.min_on_route
        good = np.flatnonzero(ok)
        if good.size:
            b = int(good[0])
            return cx[b], cy[b], rad[b], mult[b]
    return None
