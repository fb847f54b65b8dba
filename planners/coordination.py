"""Multi-UAV region-conditioned coordination (Sec. III-D): region graph, ownership, reward masks.

Every coordination period ``t_TA`` the grid is partitioned among the N UAVs and each UAV sees
the effective reward of Eq. 11, ``R_i(x) = m_i(x) R(x)`` with ``m_i = 1`` inside its region
``Omega_i`` and ``v_f`` outside.

Region graph (:func:`build_regions`). A quadtree over the grid. The roots are square blocks of
``coarse_region_m``; a block is split into its four quadrants while it is larger than
``fine_region_m`` and its *distance to the route* (the smallest Euclidean distance between the
centre of one of its cells and the centre of a route cell) is at most ``corridor_m``. Hence

* every cell within ``corridor_m`` of the route lies in a fine region, and
* every coarser region lies entirely farther than ``corridor_m`` from the route.

``coarse_region_m / fine_region_m`` must be a power of two. Blocks on the southern and eastern
edges of a grid whose size is not a multiple of the block size are clipped, so every region is
an axis-aligned rectangle of cells and every cell belongs to exactly one region. All region
edges lie on the lattice of fine blocks ("tiles"), so the tiling and the adjacency are computed
on the tile lattice (20 x 20 tiles for 5 km at 250 m) and only expanded to cells at the end.

Ownership (:func:`assign`). Each region goes to the active UAV with the lowest travel cost to
its centroid. The travel cost is the time at airspeed of the shortest turn-then-straight (CS)
Dubins path from the UAV's pose to the centroid with a free final heading (:func:`travel_cost_s`):
exact where the centroid lies outside both turning circles (where CS paths are optimal), a
feasible over-estimate inside one of them. The current owner's cost is multiplied by
``1 - soft_claim_bonus`` so that ownership does not switch back and forth when costs are close.
A lost UAV (pose ``None``) owns nothing; with no active UAV every region is unowned (-1).
:class:`Coordinator` keeps the ownership between periods and reassigns only every ``t_TA``, when
the set of active UAVs changes, or when the region graph changes (a new UGV route).

Regimes (Table IV, :class:`Regime`): ``NONE`` (global reward, masks all 1), ``SAMPLING_BIAS``
(global reward; ownership only biases where the tree samples, :func:`sampling_weights`),
``SOFT`` (``v_f = 0.4``) and ``HARD`` (``v_f = 0``).

Poses are ``(x_m, y_m, yaw_rad)`` in the world (UTM) frame with ``yaw_rad`` the heading measured
counter-clockwise from east (+x), the usual Dubins convention (not a compass heading).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, TypeVar

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from planners.errors import ValidationError
from planners.grid import Grid
from planners.ugv import Route

__all__ = [
    "CoordinationParams",
    "Coordinator",
    "Ownership",
    "Pose",
    "Regime",
    "RegionGraph",
    "assign",
    "build_regions",
    "effective_rewards",
    "mask_factors",
    "reward_masks",
    "sampling_factors",
    "sampling_weights",
    "travel_cost_s",
]

TWO_PI = 2.0 * math.pi

Pose = tuple[float, float, float]
"""A UAV pose ``(x_m, y_m, yaw_rad)``; yaw counter-clockwise from east."""


class Regime(enum.Enum):
    """The coordination regimes of Table IV, in order of increasing coordination strength."""

    NONE = "none"
    """No coordination: every UAV optimises the global reward (masks all 1)."""
    SAMPLING_BIAS = "sampling_bias"
    """Ownership biases where the tree samples; the reward stays global (masks all 1)."""
    SOFT = "soft"
    """Soft-regional: foreign-region reward scaled by ``v_f_soft``."""
    HARD = "hard"
    """Hard-regional: foreign-region reward scaled by ``v_f_hard`` (0: fully masked)."""

    @classmethod
    def from_key(cls, key: str) -> Regime:
        """The regime named by a mission-file key, e.g. ``"soft"`` or ``"sampling-bias"``.

        Case, hyphens and spaces do not matter; the Table IV names (``"no coordination"``,
        ``"soft-regional"``, ...) are accepted too.
        """
        if not isinstance(key, str):
            raise ValidationError(f"coordination regime must be a string, got {key!r}")
        norm = key.strip().lower().replace("-", "_").replace(" ", "_")
        found = _REGIME_ALIASES.get(norm)
        if found is None:
            valid = ", ".join(repr(r.value) for r in cls)
            raise ValidationError(f"unknown coordination regime {key!r}; expected one of {valid}")
        return found


_REGIME_ALIASES: dict[str, Regime] = {
    **{r.value: r for r in Regime},
    "no_coordination": Regime.NONE,
    "sampling": Regime.SAMPLING_BIAS,
    "soft_regional": Regime.SOFT,
    "hard_regional": Regime.HARD,
}


@dataclass(frozen=True)
class CoordinationParams:
    """Coordination parameters (PARAMETERS.md, "IPP and coordination").

    regime : the Table IV regime (a :class:`Regime`, or its key, converted with
        :meth:`Regime.from_key`); default SOFT (ours).
    v_f_soft : v_f of the soft-regional regime, foreign visibility in [0, 1]; 0.4 (paper).
    v_f_hard : v_f of the hard-regional regime, in [0, 1]; 0.0 (paper).
    t_ta_s : t_TA, coordination period: ownership is recomputed this often [s]; 30 (paper).
    soft_claim_bonus : fraction of the travel cost waived for a region's current owner, in
        [0, 1); 0.15 (ours).
    fine_region_m : edge of the finest (corridor) regions [m]; 250 (ours).
    coarse_region_m : edge of the coarsest regions, ``fine_region_m`` times a power of two
        [m]; 1000 (ours).
    corridor_m : blocks whose distance to the route is at most this are split down to the
        fine size [m]; 500 = 2 w_c (ours).
    airspeed_m_s : UAV airspeed, turns travel distance into time [m/s]; 30 (paper).
    turn_radius_m : rho, UAV minimum turn radius of the Dubins travel cost [m]; 150 (ours).
    sampling_bias_outside : weight, relative to the reward, of a foreign cell in the
        per-UAV sampling distribution of the sampling-bias regime, in [0, 1]; 0.1 (ours).
    """

    regime: Regime = Regime.SOFT
    v_f_soft: float = 0.4
    v_f_hard: float = 0.0
    t_ta_s: float = 30.0
    soft_claim_bonus: float = 0.15
    fine_region_m: float = 250.0
    coarse_region_m: float = 1000.0
    corridor_m: float = 500.0
    airspeed_m_s: float = 30.0
    turn_radius_m: float = 150.0
    sampling_bias_outside: float = 0.1

    def __post_init__(self) -> None:
        if isinstance(self.regime, str):
            object.__setattr__(self, "regime", Regime.from_key(self.regime))
        elif not isinstance(self.regime, Regime):
            raise ValidationError(
                f"coordination.regime must be a Regime or its key, got {self.regime!r}"
            )
        checks: tuple[tuple[str, float, float, bool], ...] = (
            # name, low, high, high inclusive
            ("v_f_soft", 0.0, 1.0, True),
            ("v_f_hard", 0.0, 1.0, True),
            ("t_ta_s", 0.0, math.inf, False),
            ("soft_claim_bonus", 0.0, 1.0, False),
            ("fine_region_m", 0.0, math.inf, False),
            ("coarse_region_m", 0.0, math.inf, False),
            ("corridor_m", 0.0, math.inf, False),
            ("airspeed_m_s", 0.0, math.inf, False),
            ("turn_radius_m", 0.0, math.inf, False),
            ("sampling_bias_outside", 0.0, 1.0, True),
        )
        for name, lo, hi, hi_incl in checks:
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValidationError(f"coordination.{name} must be a finite number, got {v!r}")
            if v < lo or v > hi or (v == hi and not hi_incl):
                rng = f"[{lo}, {hi}{']' if hi_incl else ')'}"
                raise ValidationError(f"coordination.{name} must be in {rng}, got {v}")
        for name in ("t_ta_s", "fine_region_m", "coarse_region_m", "airspeed_m_s"):
            if getattr(self, name) == 0.0:
                raise ValidationError(f"coordination.{name} must be > 0, got 0")
        ratio = self.coarse_region_m / self.fine_region_m
        levels = round(math.log2(ratio)) if ratio >= 1.0 else -1
        if levels < 0 or abs(ratio - 2.0**levels) > 1e-9 * ratio:
            raise ValidationError(
                "coordination.coarse_region_m must be fine_region_m times a power of two "
                f"(1, 2, 4, ...), got {self.coarse_region_m} / {self.fine_region_m} = {ratio:g}"
            )

    @property
    def split_levels(self) -> int:
        """Number of quadtree splits from a coarse to a fine region, log2(coarse / fine)."""
        return round(math.log2(self.coarse_region_m / self.fine_region_m))

    @property
    def v_f(self) -> float:
        """The foreign visibility of :attr:`regime` (1.0 for NONE and SAMPLING_BIAS)."""
        return _regime_v_f(self.regime, self)


def _regime_v_f(regime: Regime, params: CoordinationParams) -> float:
    if regime is Regime.SOFT:
        return params.v_f_soft
    if regime is Regime.HARD:
        return params.v_f_hard
    return 1.0


_DEFAULT_PARAMS = CoordinationParams()


# ---- region graph ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RegionGraph:
    """A tiling of the grid into K rectangular regions, fine near the route, coarse far from it.

    grid : the grid tiled.
    labels : ``(rows, cols)`` int32, the region id of every cell, ids ``0 .. K-1``.
    bounds : ``(K, 4)`` int32 ``[row0, row1, col0, col1]``, half-open cell bounds of each
        region (regions are rectangles; clipped at the grid's south and east edges).
    centroids_xy : ``(K, 2)`` world ``(x, y)`` of each region's centroid (mean of its cell
        centres) [m].
    sizes : ``(K,)`` int64, cells per region.
    level : ``(K,)`` int8, quadtree depth: 0 for a coarse (root) block, ``split_levels`` for a
        fine one.
    block_size_m : ``(K,)`` nominal edge of the region's block before clipping [m].
    adjacency_indptr, adjacency_indices : the region adjacency (regions sharing an edge) in
        CSR form: the neighbours of region k are
        ``adjacency_indices[adjacency_indptr[k]:adjacency_indptr[k + 1]]``, sorted. Symmetric,
        no self-loops.
    fine_cells : edge of a fine block in cells.
    split_levels : quadtree depth of the fine blocks.

    Arrays are read-only. Ids are ordered by the regions' north-west corner, row-major.
    """

    grid: Grid
    labels: NDArray[np.int32]
    bounds: NDArray[np.int32]
    centroids_xy: NDArray[np.float64]
    sizes: NDArray[np.int64]
    level: NDArray[np.int8]
    block_size_m: NDArray[np.float64]
    adjacency_indptr: NDArray[np.int64]
    adjacency_indices: NDArray[np.int32]
    fine_cells: int
    split_levels: int

    @property
    def n_regions(self) -> int:
        return int(self.bounds.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.labels.shape[0]), int(self.labels.shape[1]))

    def neighbours(self, region: int) -> NDArray[np.int32]:
        """Ids of the regions that share an edge with ``region``, sorted."""
        if not 0 <= region < self.n_regions:
            raise ValidationError(f"region {region} out of range 0..{self.n_regions - 1}")
        lo, hi = int(self.adjacency_indptr[region]), int(self.adjacency_indptr[region + 1])
        return self.adjacency_indices[lo:hi]

    def is_fine(self) -> NDArray[np.bool_]:
        """``(K,)`` whether each region is a fine (corridor) block."""
        return np.asarray(self.level == self.split_levels)

    def same_partition(self, other: RegionGraph) -> bool:
        """Whether ``other`` tiles the same grid shape into the same regions with the same ids."""
        return other is self or (
            self.shape == other.shape and np.array_equal(self.bounds, other.bounds)
        )


@numba.njit(cache=True, nogil=True)
def _near_tiles(
    route_rc: NDArray[np.int64],
    rows: int,
    cols: int,
    tile: int,
    radius_cells: float,
) -> NDArray[np.bool_]:
    """Tiles (fine blocks) whose nearest cell centre lies within ``radius_cells`` of a route
    cell centre."""
    nr = (rows + tile - 1) // tile
    nc = (cols + tile - 1) // tile
    near = np.zeros((nr, nc), dtype=np.bool_)
    r2 = radius_cells * radius_cells
    reach = math.floor(radius_cells)
    for k in range(route_rc.shape[0]):
        pr = route_rc[k, 0]
        pc = route_rc[k, 1]
        t0 = max((pr - reach) // tile, 0)
        t1 = min((pr + reach) // tile, nr - 1)
        u0 = max((pc - reach) // tile, 0)
        u1 = min((pc + reach) // tile, nc - 1)
        for tr in range(t0, t1 + 1):
            a = tr * tile
            b = min(a + tile, rows) - 1
            dr = a - pr if pr < a else (pr - b if pr > b else 0)
            for tc in range(u0, u1 + 1):
                if near[tr, tc]:
                    continue
                c = tc * tile
                d = min(c + tile, cols) - 1
                dc = c - pc if pc < c else (pc - d if pc > d else 0)
                if dr * dr + dc * dc <= r2:
                    near[tr, tc] = True
    return near


def _route_rc(route_cells: Route | ArrayLike | None, grid: Grid) -> NDArray[np.int64]:
    cells = route_cells.cells if isinstance(route_cells, Route) else route_cells
    if cells is None:
        return np.zeros((0, 2), dtype=np.int64)
    a = np.asarray(cells)
    if a.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValidationError(f"route cells must be a (K, 2) array of [row, col], got {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        raise ValidationError(f"route cells must be integer [row, col], got dtype {a.dtype}")
    a = a.astype(np.int64)
    if (
        np.any(a[:, 0] < 0)
        or np.any(a[:, 0] >= grid.rows)
        or np.any(a[:, 1] < 0)
        or np.any(a[:, 1] >= grid.cols)
    ):
        raise ValidationError(f"route cells must lie inside the {grid.rows} x {grid.cols} grid")
    return np.ascontiguousarray(a)


_A = TypeVar("_A", bound="np.ndarray[Any, Any]")


def _readonly(a: _A) -> _A:
    a.setflags(write=False)
    return a


def build_regions(
    grid: Grid,
    route_cells: Route | ArrayLike | None = None,
    params: CoordinationParams = _DEFAULT_PARAMS,
) -> RegionGraph:
    """The hierarchical region graph of ``grid`` around a UGV route (module docstring rule).

    Parameters
    ----------
    grid : the grid to tile.
    route_cells : the current route, a :class:`planners.ugv.Route` or its ``(K, 2)`` integer
        ``[row, col]`` cells; ``None`` or empty gives the all-coarse tiling.
    params : uses ``fine_region_m``, ``coarse_region_m`` and ``corridor_m``.
    """
    rows, cols = grid.rows, grid.cols
    delta = grid.cell_size_m
    tile = max(1, round(params.fine_region_m / delta))
    depth = params.split_levels
    route = _route_rc(route_cells, grid)

    near0 = _near_tiles(route, rows, cols, tile, params.corridor_m / delta)
    ntr, ntc = near0.shape
    # near_j: the block of 2^j x 2^j tiles is within corridor_m of the route (any of its
    # tiles is); the splits go coarse -> fine, so a tile's region is its block at the coarsest
    # level that is not near (or the tile itself when every ancestor is near).
    tile_level = np.zeros((ntr, ntc), dtype=np.int64)  # 0 = fine; j: 2^j tiles per edge
    for j in range(1, depth + 1):
        f = 1 << j
        pr, pc = -(-ntr // f) * f, -(-ntc // f) * f
        padded = np.zeros((pr, pc), dtype=np.bool_)
        padded[:ntr, :ntc] = near0
        near_j = np.asarray(padded.reshape(pr // f, f, pc // f, f).any(axis=(1, 3)))
        far = ~np.repeat(np.repeat(near_j, f, axis=0), f, axis=1)[:ntr, :ntc]
        tile_level[far] = j  # coarser levels overwrite: the coarsest far ancestor wins

    # a region key per tile: (level, block row, block col) of the block it belongs to
    ti = np.arange(ntr, dtype=np.int64)[:, None]
    tj = np.arange(ntc, dtype=np.int64)[None, :]
    br = (ti >> tile_level) << tile_level  # north-west tile of the block
    bc = (tj >> tile_level) << tile_level
    key = br * ntc + bc  # a block is identified by its north-west tile (levels never clash)
    uniq, tile_ids = np.unique(key.ravel(), return_inverse=True)  # row-major NW order
    tile_ids = tile_ids.reshape(ntr, ntc).astype(np.int32)
    k = uniq.size
    nw_r = uniq // ntc
    nw_c = uniq % ntc
    lvl = tile_level[nw_r, nw_c]

    span = tile << lvl  # block edge in cells
    r0 = nw_r * tile
    c0 = nw_c * tile
    r1 = np.minimum(r0 + span, rows)
    c1 = np.minimum(c0 + span, cols)
    bounds = np.stack([r0, r1, c0, c1], axis=1).astype(np.int32)
    sizes = ((r1 - r0) * (c1 - c0)).astype(np.int64)
    cx, cy = grid.cell_to_world((r0 + r1 - 1) / 2.0, (c0 + c1 - 1) / 2.0)
    centroids = np.stack([cx, cy], axis=1)

    # cells: expand the tile map (every region edge lies on the tile lattice)
    expanded = np.repeat(np.repeat(tile_ids, tile, axis=0)[:rows], tile, axis=1)[:, :cols]
    labels: NDArray[np.int32] = np.ascontiguousarray(expanded, dtype=np.int32)

    # adjacency from 4-neighbouring tiles with different ids
    a = np.concatenate([tile_ids[:, :-1].ravel(), tile_ids[:-1, :].ravel()])
    b = np.concatenate([tile_ids[:, 1:].ravel(), tile_ids[1:, :].ravel()])
    diff = a != b
    a, b = a[diff].astype(np.int64), b[diff].astype(np.int64)
    pair = np.unique(np.concatenate([a * k + b, b * k + a]))
    src = pair // k
    indices = (pair % k).astype(np.int32)
    indptr = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=k), out=indptr[1:])

    return RegionGraph(
        grid=grid,
        labels=_readonly(labels),
        bounds=_readonly(bounds),
        centroids_xy=_readonly(centroids),
        sizes=_readonly(sizes),
        level=_readonly((depth - lvl).astype(np.int8)),
        block_size_m=_readonly((span * delta).astype(np.float64)),
        adjacency_indptr=_readonly(indptr),
        adjacency_indices=_readonly(indices),
        fine_cells=tile,
        split_levels=depth,
    )


# ---- travel cost and ownership --------------------------------------------------------------


def travel_cost_s(
    poses: ArrayLike,
    targets_xy: ArrayLike,
    *,
    airspeed_m_s: float,
    turn_radius_m: float,
) -> NDArray[np.float64]:
    """Time for each UAV to reach each target point along a turn-then-straight Dubins path [s].

    Parameters
    ----------
    poses : ``(N, 3)`` ``(x_m, y_m, yaw_rad)``, yaw counter-clockwise from east.
    targets_xy : ``(K, 2)`` world points [m].

    Returns
    -------
    ``(N, K)`` the shortest CS path length (arc of radius ``turn_radius_m`` in either direction,
    then a straight tangent to the target, free final heading) divided by the airspeed. Exact
    for targets outside both turning circles; inside one circle (only one can contain a point)
    it is the other direction's CS path, a feasible over-estimate. Never below the Euclidean
    time. ``turn_radius_m = 0`` gives the Euclidean time.
    """
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(targets_xy, dtype=np.float64).reshape(-1, 2)
    rho = float(turn_radius_m)
    x, y, yaw = p[:, 0:1], p[:, 1:2], p[:, 2:3]
    tx, ty = t[None, :, 0], t[None, :, 1]
    if rho <= 0.0:
        return np.asarray(np.hypot(tx - x, ty - y) / airspeed_m_s, dtype=np.float64)
    s, c = np.sin(yaw), np.cos(yaw)
    best = np.full((p.shape[0], t.shape[0]), np.inf)
    for side in (1.0, -1.0):  # +1: left (counter-clockwise), -1: right
        ox, oy = x - side * rho * s, y + side * rho * c  # turning-circle centre
        dx, dy = tx - ox, ty - oy
        dc = np.hypot(dx, dy)
        feasible = dc >= rho * (1.0 - 1e-9)
        ratio = np.minimum(rho / np.maximum(dc, 1e-300), 1.0)
        beta = np.arctan2(dy, dx)
        a0 = yaw - side * (0.5 * math.pi)  # angle of the start point seen from the centre
        tangent_angle = beta - side * np.arccos(ratio)
        swept = np.mod(side * (tangent_angle - a0) + 1e-9, TWO_PI) - 1e-9
        length = rho * np.maximum(swept, 0.0) + np.sqrt(np.maximum(dc * dc - rho * rho, 0.0))
        best = np.where(feasible, np.minimum(best, length), best)
    return np.asarray(best / airspeed_m_s, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Ownership:
    """Which UAV owns which region.

    owner : ``(K,)`` int16, the owning UAV index of each region, -1 = unowned.
    n_uavs : N, the team size (lost UAVs included; they own nothing).
    regions : the region graph the ids refer to.
    active : ``(N,)`` whether each UAV had a pose (was not lost) when assigned.
    version : increases by one with every assignment derived from a previous one, so callers
        can cache what they derive from an ownership (masks, effective rewards).
    """

    owner: NDArray[np.int16]
    n_uavs: int
    regions: RegionGraph
    active: tuple[bool, ...]
    version: int = 0

    @cached_property
    def cell_owner(self) -> NDArray[np.int16]:
        """``(rows, cols)`` int16 owner of every cell (labels -> owner), -1 = unowned."""
        return _readonly(self.owner[self.regions.labels])

    def regions_of(self, uav: int) -> NDArray[np.intp]:
        """Ids of the regions UAV ``uav`` owns."""
        return np.flatnonzero(self.owner == uav)

    def region_counts(self) -> NDArray[np.int64]:
        """``(N,)`` number of regions each UAV owns."""
        return np.bincount(self.owner[self.owner >= 0], minlength=self.n_uavs).astype(np.int64)


def _poses_array(uav_poses: Sequence[Pose | None]) -> tuple[NDArray[np.float64], tuple[bool, ...]]:
    n = len(uav_poses)
    arr = np.zeros((n, 3), dtype=np.float64)
    active = []
    for i, pose in enumerate(uav_poses):
        if pose is None:
            active.append(False)
            continue
        try:
            v = np.asarray(pose, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValidationError(
                f"UAV {i} pose must be (x_m, y_m, yaw_rad), got {pose!r}"
            ) from exc
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValidationError(
                f"UAV {i} pose must be three finite numbers (x_m, y_m, yaw_rad), got {pose!r}"
            )
        arr[i] = v
        active.append(True)
    return arr, tuple(active)


def _previous_owner(regions: RegionGraph, previous: Ownership | None, n: int) -> NDArray[np.int64]:
    """The previous owner of each region of ``regions`` (-1 none), across a graph change."""
    k = regions.n_regions
    if previous is None:
        return np.full(k, -1, dtype=np.int64)
    if previous.regions.same_partition(regions):
        prev = previous.owner.astype(np.int64)
    else:  # the owner of the old region holding each new region's central cell
        b = regions.bounds
        rc = (b[:, 0] + b[:, 1] - 1) // 2
        cc = (b[:, 2] + b[:, 3] - 1) // 2
        old = previous.regions
        if old.shape != regions.shape:
            return np.full(k, -1, dtype=np.int64)
        prev = previous.owner[old.labels[rc, cc]].astype(np.int64)
    prev[prev >= n] = -1
    return prev


def assign(
    regions: RegionGraph,
    uav_poses: Sequence[Pose | None],
    previous: Ownership | None = None,
    params: CoordinationParams = _DEFAULT_PARAMS,
) -> Ownership:
    """Voronoi ownership: every region to the active UAV that reaches its centroid soonest.

    Parameters
    ----------
    regions : the region graph.
    uav_poses : one entry per UAV (index = UAV index): ``(x_m, y_m, yaw_rad)``, or ``None`` for
        a lost UAV, which owns nothing.
    previous : the ownership of the last period (possibly on an older region graph); its owner
        of a region gets the soft-claim bonus, cost times ``1 - soft_claim_bonus``.
    params : uses ``airspeed_m_s``, ``turn_radius_m`` and ``soft_claim_bonus``.

    Ties go to the lowest UAV index. With no active UAV every region is unowned (-1).
    """
    poses, active = _poses_array(uav_poses)
    n = len(active)
    k = regions.n_regions
    version = 0 if previous is None else previous.version + 1
    idx = np.flatnonzero(np.array(active, dtype=bool))
    if idx.size == 0:
        owner = np.full(k, -1, dtype=np.int16)
        return Ownership(_readonly(owner), n, regions, active, version)
    cost = travel_cost_s(
        poses[idx],
        regions.centroids_xy,
        airspeed_m_s=params.airspeed_m_s,
        turn_radius_m=params.turn_radius_m,
    )
    prev = _previous_owner(regions, previous, n)
    # row of each region's previous owner among the active UAVs (-1: none / lost)
    row_of = np.full(n + 1, -1, dtype=np.int64)
    row_of[idx] = np.arange(idx.size)
    prev_row = row_of[prev]  # prev == -1 reads row_of[n] == -1
    has = np.flatnonzero(prev_row >= 0)
    cost[prev_row[has], has] *= 1.0 - params.soft_claim_bonus
    owner = idx[np.argmin(cost, axis=0)].astype(np.int16)
    return Ownership(_readonly(owner), n, regions, active, version)


class Coordinator:
    """Keeps the ownership between coordination periods (one per mission).

    :meth:`update` reassigns when ``t_TA`` has passed since the last assignment, when the set
    of active UAVs (or the team size) changed, or when the region graph changed (a partition
    that is not :meth:`RegionGraph.same_partition` of the last one); otherwise it returns the
    last :class:`Ownership` object itself. A reassignment that gives the same owners on the
    same partition also returns the last object, so its masks stay cached. Time is an argument.
    """

    def __init__(self, params: CoordinationParams = _DEFAULT_PARAMS) -> None:
        self.params = params
        self._ownership: Ownership | None = None
        self._last_assign_s: float | None = None
        self._masks: NDArray[np.float32] | None = None
        self._masks_of: Ownership | None = None
        self._factors: NDArray[np.float32] | None = None
        self._factors_of: Ownership | None = None
        self.n_assignments = 0
        """How many times :func:`assign` ran (statistics, tests)."""

    @property
    def ownership(self) -> Ownership | None:
        return self._ownership

    @property
    def last_assign_s(self) -> float | None:
        """Mission time of the last assignment [s]; ``None`` before the first."""
        return self._last_assign_s

    def needs_update(
        self, now_s: float, regions: RegionGraph, uav_poses: Sequence[Pose | None]
    ) -> bool:
        """Whether :meth:`update` would reassign now."""
        last, own = self._last_assign_s, self._ownership
        if last is None or own is None:
            return True
        if now_s < last:
            raise ValidationError(
                f"mission time went backwards: {now_s} s after an assignment at {last} s"
            )
        active = tuple(p is not None for p in uav_poses)
        return (
            now_s - last >= self.params.t_ta_s
            or active != own.active
            or not own.regions.same_partition(regions)
        )

    def update(
        self, now_s: float, regions: RegionGraph, uav_poses: Sequence[Pose | None]
    ) -> Ownership:
        """The ownership at mission time ``now_s`` [s], reassigned only when due (class doc)."""
        if not math.isfinite(now_s):
            raise ValidationError(f"mission time must be finite, got {now_s}")
        own = self._ownership
        if not self.needs_update(now_s, regions, uav_poses) and own is not None:
            return own
        new = assign(regions, uav_poses, own, self.params)
        self.n_assignments += 1
        self._last_assign_s = float(now_s)
        if (
            own is not None
            and own.active == new.active
            and own.regions.same_partition(regions)
            and np.array_equal(own.owner, new.owner)
        ):
            return own
        self._ownership = new
        return new

    def masks(self) -> NDArray[np.float32]:
        """The reward masks of the current ownership under ``params.regime``, cached until the
        ownership changes. Read-only; raises before the first :meth:`update`."""
        own = self._ownership
        if own is None:
            raise ValidationError("Coordinator.masks() called before the first update()")
        if self._masks is None or self._masks_of is not own:
            m = reward_masks(own.regions, own, regime=self.params.regime, v_f=self.params.v_f)
            self._masks = _readonly(m)
            self._masks_of = own
        return self._masks

    def factors(self) -> NDArray[np.float32]:
        """The masks of :meth:`masks` as one value per region, ``(N, n_regions)`` float32
        (:func:`mask_factors`; ``factors()[i][labels]`` is ``masks()[i]``), cached until the
        ownership changes: what the planners take at scale instead of the masks."""
        own = self._ownership
        if own is None:
            raise ValidationError("Coordinator.factors() called before the first update()")
        if self._factors is None or self._factors_of is not own:
            f = mask_factors(own, regime=self.params.regime, v_f=self.params.v_f)
            self._factors = _readonly(f)
            self._factors_of = own
        return self._factors


# ---- reward masks ---------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _fill_masks(
    labels: NDArray[np.int32],
    owner: NDArray[np.int16],
    inside: float,
    outside: float,
    out: NDArray[np.float32],
) -> None:
    n, rows, cols = out.shape
    fin = np.float32(inside)
    fout = np.float32(outside)
    for r in range(rows):
        for c in range(cols):
            o = owner[labels[r, c]]
            for i in range(n):
                out[i, r, c] = fin if o == i else fout


def _check_ownership(regions: RegionGraph, ownership: Ownership) -> None:
    if ownership.owner.shape != (regions.n_regions,) or not (
        ownership.regions is regions or ownership.regions.same_partition(regions)
    ):
        raise ValidationError(
            f"ownership of {ownership.owner.shape[0]} regions does not belong to this region "
            f"graph of {regions.n_regions} regions"
        )


def _check_fraction(name: str, v: float) -> float:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= v <= 1.0:
        raise ValidationError(f"{name} must be a number in [0, 1], got {v!r}")
    return float(v)


def reward_masks(
    regions: RegionGraph,
    ownership: Ownership,
    *,
    regime: Regime,
    v_f: float | None = None,
) -> NDArray[np.float32]:
    """The masks m_i of Eq. 11, ``(N, rows, cols)`` float32.

    NONE and SAMPLING_BIAS: all ones (the reward stays global). SOFT and HARD: 1 inside the
    UAV's own regions, ``v_f`` elsewhere; ``v_f=None`` takes the paper's value of the regime
    (0.4 soft, 0.0 hard). A lost UAV owns nothing, so its mask is ``v_f`` everywhere. About
    1 ms for N = 6 on 500 x 500; :meth:`Coordinator.masks` caches it per ownership.
    """
    _check_ownership(regions, ownership)
    if not isinstance(regime, Regime):
        raise ValidationError(f"regime must be a Regime, got {regime!r}")
    n = ownership.n_uavs
    rows, cols = regions.shape
    if regime in (Regime.NONE, Regime.SAMPLING_BIAS):
        return np.ones((n, rows, cols), dtype=np.float32)
    vf = _regime_v_f(regime, _DEFAULT_PARAMS) if v_f is None else _check_fraction("v_f", v_f)
    out = np.empty((n, rows, cols), dtype=np.float32)
    _fill_masks(regions.labels, ownership.owner, 1.0, vf, out)
    return out


def mask_factors(
    ownership: Ownership, *, regime: Regime, v_f: float | None = None
) -> NDArray[np.float32]:
    """The masks of :func:`reward_masks` per region, ``(N, n_regions)`` float32: entry
    ``[i, k]`` is m_i on region ``k`` (1 if UAV ``i`` owns it, ``v_f`` otherwise; all ones in
    NONE and SAMPLING_BIAS). ``mask_factors(...)[:, regions.labels]`` equals the masks."""
    if not isinstance(regime, Regime):
        raise ValidationError(f"regime must be a Regime, got {regime!r}")
    n, k = ownership.n_uavs, ownership.owner.shape[0]
    if regime in (Regime.NONE, Regime.SAMPLING_BIAS):
        return np.ones((n, k), dtype=np.float32)
    vf = _regime_v_f(regime, _DEFAULT_PARAMS) if v_f is None else _check_fraction("v_f", v_f)
    own = ownership.owner[None, :] == np.arange(n, dtype=np.int16)[:, None]
    return np.where(own, np.float32(1.0), np.float32(vf)).astype(np.float32)


def sampling_factors(
    ownership: Ownership, *, outside: float = _DEFAULT_PARAMS.sampling_bias_outside
) -> NDArray[np.float32]:
    """The SAMPLING_BIAS weights' factor per region, ``(N, n_regions)`` float32: 1 in the UAV's
    own regions, ``outside`` elsewhere (:func:`sampling_weights` is ``reward`` times it)."""
    w_out = _check_fraction("outside", outside)
    n = ownership.n_uavs
    own = ownership.owner[None, :] == np.arange(n, dtype=np.int16)[:, None]
    return np.where(own, np.float32(1.0), np.float32(w_out)).astype(np.float32)


def effective_rewards(
    reward: ArrayLike,
    masks: NDArray[np.float32],
    *,
    out: NDArray[np.float32] | None = None,
) -> NDArray[np.float32]:
    """R_i = m_i R (Eq. 11): ``(N, rows, cols)`` float32 from ``reward (rows, cols)`` and the
    masks of :func:`reward_masks`; written into ``out`` when given."""
    r = np.asarray(reward)
    m = np.asarray(masks)
    if m.ndim != 3 or r.shape != m.shape[1:]:
        raise ValidationError(f"reward {r.shape} does not match masks {m.shape} (N, rows, cols)")
    if out is None:
        out = np.empty(m.shape, dtype=np.float32)
    elif out.shape != m.shape or out.dtype != np.float32:
        raise ValidationError(
            f"out must be float32 of shape {m.shape}, got {out.dtype} {out.shape}"
        )
    np.multiply(m, r.astype(np.float32, copy=False)[None, :, :], out=out)
    return out


def sampling_weights(
    regions: RegionGraph,
    ownership: Ownership,
    reward: ArrayLike,
    *,
    outside: float = _DEFAULT_PARAMS.sampling_bias_outside,
) -> NDArray[np.float32]:
    """Per-UAV sampling weights of the SAMPLING_BIAS regime, ``(N, rows, cols)`` float32.

    ``reward`` times 1 inside the UAV's own regions and ``outside`` elsewhere (default 0.1,
    :attr:`CoordinationParams.sampling_bias_outside`): the tree of UAV i draws its samples
    mostly in its own regions while scoring them on the global reward. Not normalised. In the
    other regimes a tree samples from its effective reward instead.
    """
    _check_ownership(regions, ownership)
    w_out = _check_fraction("outside", outside)
    n = ownership.n_uavs
    rows, cols = regions.shape
    m = np.empty((n, rows, cols), dtype=np.float32)
    _fill_masks(regions.labels, ownership.owner, 1.0, w_out, m)
    return effective_rewards(reward, m, out=m)
