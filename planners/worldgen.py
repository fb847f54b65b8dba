"""Procedural peri-urban Central-European terrain: the offline default world, deterministic by seed.

:func:`generate_world` draws a :class:`~planners.terrain.TerrainMap` on a square UTM grid that
reads like a rasterised OpenStreetMap extract of the countryside around a small town: villages
with street grids, houses and built-up land, main roads between them and off the map edges, a
dense net of farm tracks, field paths and winding forest roads, farmland and meadow parcels
with hedgerows and grass strips, parcels with no land use (as much land in OpenStreetMap has
none), large forests and small woods, meandering streams with a little wetland in their
floodplains, and a few lakes. The default parameters give class shares in the range of real
rasterised 5 km x 5 km OpenStreetMap windows (``SHARE_RANGES`` in the tests). Every random
number comes from one ``numpy.random.default_rng(seed)`` made inside the call, so one seed
always gives the same raster (bit for bit) and nothing else (clock, files, global state) is
read.

Road mapping
------------
The class ``road`` is what a road vehicle drives at speed (PARAMETERS.md, "Road mapping"; the
OSM import's ``TAG_MAPPING_VERSION`` 2). With ``road_mapping = 2`` (the default) the road
cells are the main roads (between villages and off the map edges) and the village streets.
Farm tracks, field paths, forest roads and the links that join them to the network (and the
links :meth:`_World.remove_pockets` draws to enclosed land) are drawn as before, but are not
road: each of their cells takes the class of the nearest cell that is neither a drawn way,
water nor a building, which is the land the way crosses: forest inside a forest, the
parcel's farmland, meadow or untagged land in the fields (a way along a field edge takes one
of its two sides), the yard at a farmstead, and where a track crosses a stream, the land of
the bank (a ford, as the OSM import does where a track meets a waterway line). A village
street piece that the network joined only through such a way (a link or a track) keeps that
connection as road: the shortest stretch of drawn way from the piece to the main roads (a
lane into the village) stays road. ``road_mapping = 1`` makes every drawn way road, as
before that decision; it makes the same random draws and the same layout, so a seed's two
worlds differ only in the class of the track cells, and mapping 1 reproduces the older
worlds bit for bit.

Guarantees, whatever the seed (checked by ``tests/planners/test_worldgen.py``):

- all road cells form one 8-connected component, and it reaches every map edge (the main
  roads leave the map on each edge; the village streets are joined to them);
- every passable cell (speed fraction > 0 in Table I) is 8-connected to every other: buildings
  and water enclose no pockets. The passable cells are the same under both road mappings
  (tracks cross streams by fords under mapping 2, by bridges under mapping 1), so farmsteads
  and every field and forest stay reachable along their tracks;
- roads and tracks cross streams but keep ``lake_road_clearance_m`` from every lake;
- buildings never lie on roads, tracks or next to water; a village house stands within
  ``building_max_street_distance_m`` of a drawn way, a farmstead's buildings within
  ``farmstead_radius_m`` of its track (under mapping 2 the farmsteads, and a few houses at a
  village's edge, stand by a track, not a road).

The layout is drawn in metres and scales with ``size_m``; features are one or two cells wide
(roads, streams, hedgerows) whatever ``cell_size_m`` is, as in a rasterised map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage, sparse
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from planners.errors import ValidationError
from planners.grid import Grid
from planners.terrain import TerrainClass, TerrainMap

__all__ = ["DEFAULT_WORLDGEN_PARAMS", "WorldGenParams", "generate_world"]

BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]

_EIGHT = np.ones((3, 3), dtype=bool)  # 8-connectivity structuring element


@dataclass(frozen=True)
class WorldGenParams:
    """Parameters of the procedural world, documented field by field.

    A ``(low, high)`` pair is a range: each world draws its value uniformly in it (integers
    inclusive), so the worlds of different seeds differ in more than their layout. Fractions
    are shares of all the cells of the map.

    Attributes
    ----------
    size_m : side of the square world [m] (the paper's 5 km).
    cell_size_m : edge of a grid cell, delta [m] (the paper's 10 m).
    center_lat_deg, center_lon_deg : WGS84 centre of the world. The default is near Lauf an
        der Pegnitz, Middle Franconia, Germany, 15 km east of Nuremberg: peri-urban farmland,
        villages and forest in UTM zone 32N (EPSG:32632). The place sets only the CRS and the
        geographic frame; the land itself is made up.
    n_villages : number of villages, each a node of the main road network.
    village_area_fraction : share of the map inside village outlines, split at random among
        the villages (one usually larger, a small town); inside an outline the built-up land
        (houses, UNKNOWN yards and gardens) follows the streets.
    village_street_spacing_m : spacing of the (warped) street grid inside a village [m].
    village_street_drop_prob : chance that a street segment between two crossings is left out,
        which turns the grid into the irregular streets of an old village.
    n_extra_exits : main roads leaving the map beyond the one per edge every world has.
    main_road_width_cells : width of main roads [cells]; other roads are one cell wide.
    main_road_bend_frac : amplitude of the bends of a main road, as a share of its length.
    field_block_spacing_m : mean spacing of the field blocks [m]; the main farm and forest
        tracks run along block boundaries.
    track_keep_prob : chance that a block boundary in open land carries a farm track.
    forest_track_keep_prob : the same for block boundaries inside forest (forest roads).
    field_path_spacing_m : range of the spacing of the field paths inside a block of open land
        [m] (each block draws its own); a field path runs between two rows of parcels from block
        edge to block edge, as the access lanes of the parcels do.
    field_path_prob : chance that each of those field paths is there.
    forest_road_spacing_m : mean spacing of the finer, winding net of forest roads and skid
        trails inside forests [m].
    forest_road_keep_prob : chance that a segment of that net is kept.
    parcel_length_m, parcel_width_m : ranges of the long and short side of a field parcel [m];
        each block has its own parcel size and orientation.
    farmland_fraction : share of farmland (arable fields). The open parcels left after the
        other land covers are ranked by a random draw, in which those in floodplains and next to
        villages rank low; farmland takes them from the top down to its share (or all of them
        where too few are left), and the rest are meadows and pastures (grassland). Real
        windows differ more in their meadows than in their farmland, so a world with more
        forest gets fewer meadows.
    untagged_parcel_prob : base chance that a parcel of open land carries no land use, as much
        of the countryside in OpenStreetMap does (UNKNOWN); higher next to villages, where
        gardens, orchards and paddocks are rarely tagged.
    hedgerow_prob, grass_strip_prob : chance that a parcel's border is a hedgerow (woodland) or
        a grass strip (grassland).
    forest_fraction : share of forest (large smooth stands, more often on high ground and away
        from villages).
    woodland_fraction : share of woodland: hedgerows, trees along streams, scrub and small
        woods (hedgerows and riparian trees come first, so the share can exceed the target
        when ``hedgerow_prob`` is high).
    wetland_fraction : share of wetland, in the low parts of floodplains and on lake shores.
        Rasterised OpenStreetMap windows hold almost none (wetland is rarely mapped there), but
        the product asks for wetland along streams, so the default keeps a little.
    n_lakes : number of lakes (fewer where the road net leaves no room); each feeds a stream.
    lake_area_fraction : share of the map covered by lakes, split at random among them.
    lake_road_clearance_m : least distance between a lake and any road [m].
    n_streams : number of streams, raised to the number of lakes where lower (each lake feeds
        one); streams cross roads under bridges.
    stream_width_cells : width of the first (main) stream [cells]; the others are one cell.
    n_farmsteads : isolated farms (a yard with a few buildings) on farm tracks.
    farmstead_radius_m : radius of a farmstead's yard [m].
    building_plot_m : side of the plot lattice for houses [m] (at least 2 cells); one house per
        plot at most, and a plot's last row and column stay free, so houses never touch.
    building_size_cells_probs : chances of a house side being 1, 2, 3 ... cells long; sides
        longer than a plot allows are folded into the longest that fits.
    building_keep_prob : chance that a valid plot near a street holds a house.
    building_max_street_distance_m : houses stand within this distance of a road or track [m].
    road_mapping : which drawn ways are class ``road`` (the OSM import's
        ``TAG_MAPPING_VERSION``). 2 (the default, PARAMETERS.md "Road mapping"): the main roads
        and village streets only; farm and forest tracks and field paths keep the class of the
        land they cross (see the module docstring). 1: every drawn way is road, the worlds of
        before the team's road mapping, bit for bit. The layout and every random draw are the
        same under both, so a seed's two worlds differ only in the class of the track cells.
    """

    size_m: float = 5000.0
    cell_size_m: float = 10.0
    center_lat_deg: float = 49.52
    center_lon_deg: float = 11.28

    n_villages: tuple[int, int] = (2, 4)
    village_area_fraction: tuple[float, float] = (0.11, 0.16)
    village_street_spacing_m: tuple[float, float] = (60.0, 90.0)
    village_street_drop_prob: float = 0.2

    n_extra_exits: tuple[int, int] = (0, 2)
    main_road_width_cells: int = 2
    main_road_bend_frac: float = 0.06

    field_block_spacing_m: float = 600.0
    track_keep_prob: float = 0.9
    forest_track_keep_prob: float = 0.7
    field_path_spacing_m: tuple[float, float] = (150.0, 320.0)
    field_path_prob: float = 0.8
    forest_road_spacing_m: float = 220.0
    forest_road_keep_prob: float = 0.7
    parcel_length_m: tuple[float, float] = (150.0, 450.0)
    parcel_width_m: tuple[float, float] = (40.0, 160.0)
    farmland_fraction: tuple[float, float] = (0.17, 0.21)
    untagged_parcel_prob: float = 0.05
    hedgerow_prob: float = 0.06
    grass_strip_prob: float = 0.3

    forest_fraction: tuple[float, float] = (0.27, 0.36)
    woodland_fraction: tuple[float, float] = (0.012, 0.022)
    wetland_fraction: tuple[float, float] = (0.003, 0.007)

    n_lakes: tuple[int, int] = (1, 3)
    lake_area_fraction: tuple[float, float] = (0.005, 0.01)
    lake_road_clearance_m: float = 30.0
    n_streams: tuple[int, int] = (1, 3)
    stream_width_cells: int = 2

    n_farmsteads: tuple[int, int] = (2, 6)
    farmstead_radius_m: float = 50.0

    building_plot_m: float = 40.0
    building_size_cells_probs: tuple[float, ...] = (0.15, 0.35, 0.5)
    building_keep_prob: float = 0.9
    building_max_street_distance_m: float = 35.0

    road_mapping: int = 2

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            items = v if isinstance(v, tuple) else (v,)
            for x in items:
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                    raise ValidationError(f"{f.name} must hold finite numbers, got {v!r}")
        if self.road_mapping not in (1, 2) or not isinstance(self.road_mapping, int):
            raise ValidationError(f"road_mapping must be 1 or 2, got {self.road_mapping!r}")
        if not self.cell_size_m > 0:
            raise ValidationError(f"cell_size_m must be > 0, got {self.cell_size_m}")
        if not self.size_m > 0:
            raise ValidationError(f"size_m must be > 0, got {self.size_m}")
        n = round(self.size_m / self.cell_size_m)
        if not 64 <= n <= 4096:
            raise ValidationError(
                f"size_m / cell_size_m must give 64..4096 cells a side, got {n} "
                f"(size_m={self.size_m}, cell_size_m={self.cell_size_m})"
            )
        if self.size_m < 1000.0:
            raise ValidationError(f"size_m must be >= 1000 m to hold a village, got {self.size_m}")
        if not (-80.0 <= self.center_lat_deg <= 84.0 and -180.0 <= self.center_lon_deg <= 180.0):
            raise ValidationError(
                f"centre ({self.center_lat_deg}, {self.center_lon_deg}) is outside UTM coverage"
            )
        pairs = (
            "n_villages", "village_area_fraction", "village_street_spacing_m", "n_extra_exits",
            "field_path_spacing_m", "parcel_length_m", "parcel_width_m", "farmland_fraction",
            "forest_fraction", "woodland_fraction", "wetland_fraction", "n_lakes",
            "lake_area_fraction", "n_streams", "n_farmsteads",
        )  # fmt: skip
        for name in pairs:
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValidationError(f"{name} must be a (low, high) pair with 0 <= low <= high")
        for name in ("n_villages", "n_extra_exits", "n_lakes", "n_streams", "n_farmsteads"):
            lo, hi = getattr(self, name)
            if int(lo) != lo or int(hi) != hi:
                raise ValidationError(f"{name} must be a pair of integers, got {(lo, hi)}")
        if self.n_villages[0] < 1:
            raise ValidationError("n_villages must be at least 1")
        probs = (
            "village_street_drop_prob", "track_keep_prob", "forest_track_keep_prob",
            "field_path_prob", "forest_road_keep_prob", "untagged_parcel_prob",
            "hedgerow_prob", "grass_strip_prob", "building_keep_prob",
        )  # fmt: skip
        for name in probs:
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValidationError(f"{name} must be a probability in [0, 1], got {p}")
        if self.hedgerow_prob + self.grass_strip_prob > 1.0:
            raise ValidationError("hedgerow_prob + grass_strip_prob must be <= 1")
        top = sum(
            getattr(self, name)[1]
            for name in (
                "village_area_fraction", "forest_fraction", "woodland_fraction",
                "wetland_fraction", "lake_area_fraction",
            )
        )  # fmt: skip
        if top > 0.85:
            raise ValidationError(
                f"the high ends of the area fractions add up to {top:.2f}; leave room for fields"
            )
        for name in ("main_road_width_cells", "stream_width_cells"):
            w = getattr(self, name)
            if int(w) != w or not 1 <= w <= 3:
                raise ValidationError(f"{name} must be 1, 2 or 3, got {w}")
        positive = (
            "village_street_spacing_m", "field_block_spacing_m", "field_path_spacing_m",
            "forest_road_spacing_m", "parcel_length_m", "parcel_width_m", "farmstead_radius_m",
            "building_plot_m", "building_max_street_distance_m",
        )  # fmt: skip
        for name in positive:
            v = getattr(self, name)
            if min(v if isinstance(v, tuple) else (v,)) <= 0:
                raise ValidationError(f"{name} must be > 0, got {v}")
        if self.lake_road_clearance_m < 0 or self.main_road_bend_frac < 0:
            raise ValidationError("lake_road_clearance_m and main_road_bend_frac must be >= 0")
        probs_b = self.building_size_cells_probs
        if not probs_b or min(probs_b) < 0 or not math.isclose(sum(probs_b), 1.0):
            raise ValidationError("building_size_cells_probs must be >= 0 and sum to 1")


DEFAULT_WORLDGEN_PARAMS = WorldGenParams()


def generate_world(*, seed: int, params: WorldGenParams = DEFAULT_WORLDGEN_PARAMS) -> TerrainMap:
    """A procedural peri-urban world on ``params``' grid, the same for the same ``seed``.

    Parameters
    ----------
    seed : non-negative integer seeding ``numpy.random.default_rng``; different seeds give
        different worlds.
    params : layout parameters, :data:`DEFAULT_WORLDGEN_PARAMS` by default.

    Returns
    -------
    TerrainMap on ``Grid.centered_on(center_lat_deg, center_lon_deg, size_m, cell_size_m)``,
    ``source`` ``"procedural seed=<seed>"``.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValidationError(f"seed must be a non-negative integer, got {seed!r}")
    grid = Grid.centered_on(
        params.center_lat_deg,
        params.center_lon_deg,
        size_m=params.size_m,
        cell_size_m=params.cell_size_m,
    )
    classes = _World(grid, params, np.random.default_rng(int(seed))).build()
    return TerrainMap(
        grid,
        classes,
        source=f"procedural seed={int(seed)}",
        attribution="procedural world (Outrider worldgen), no map data",
    )


# ---- random fields and drawing ----------------------------------------------------------------
def _smooth_noise(rng: np.random.Generator, n: int, sigma_cells: float) -> FloatArray:
    """Gaussian random field on an ``n x n`` grid, correlation length ~``sigma_cells``; std 1.

    White noise filtered by a Gaussian in the Fourier domain on a padded grid (so the field
    does not wrap around the map edges).
    """
    pad = min(int(2 * sigma_cells) + 1, n)
    m = n + pad
    white = rng.standard_normal((m, m))
    ky = np.fft.fftfreq(m)[:, None]
    kx = np.fft.rfftfreq(m)[None, :]
    gain = np.exp(-2.0 * (math.pi * sigma_cells) ** 2 * (kx * kx + ky * ky))
    field = np.fft.irfft2(np.fft.rfft2(white) * gain, s=(m, m))[:n, :n]
    field -= field.mean()
    std = float(field.std())
    return np.asarray(field / std if std > 0 else field, dtype=np.float64)


def _wiggly_path(
    rng: np.random.Generator,
    p0: FloatArray,
    p1: FloatArray,
    *,
    bend_frac: float,
    n_modes: int,
    decay: float,
    step: float = 0.5,
) -> FloatArray:
    """Points ``(row, col)`` at most ``step`` cells apart along a bent curve from p0 to p1.

    The curve is the straight segment plus a sideways offset ``sum_k a_k sin(k pi t)``
    (zero at both ends), ``a_k ~ N(0, (bend_frac * L / k**decay)^2)``.
    """
    d = p1 - p0
    length = float(np.hypot(d[0], d[1]))
    if length < 1e-9:
        return p0[None, :].copy()
    t = np.linspace(0.0, 1.0, max(2, math.ceil(length / (0.25 * step))))
    k = np.arange(1, n_modes + 1, dtype=np.float64)
    amps = rng.standard_normal(n_modes) * bend_frac * length / k**decay
    offset = np.sin(math.pi * t[:, None] * k[None, :]) @ amps
    normal = np.array([-d[1], d[0]]) / length
    pts = p0[None, :] + t[:, None] * d[None, :] + offset[:, None] * normal[None, :]
    seg = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    si = np.linspace(0.0, s[-1], math.ceil(s[-1] / step) + 1)
    return np.column_stack([np.interp(si, s, pts[:, 0]), np.interp(si, s, pts[:, 1])])


def _straight_path(p0: FloatArray, p1: FloatArray, *, step: float = 0.5) -> FloatArray:
    """Points ``(row, col)`` at most ``step`` cells apart on the segment from p0 to p1."""
    k = max(2, math.ceil(float(np.hypot(*(p1 - p0))) / step) + 1)
    t = np.linspace(0.0, 1.0, k)[:, None]
    return np.asarray(p0[None, :] + t * (p1 - p0)[None, :], dtype=np.float64)


def _paint_path(
    mask: BoolArray, pts: FloatArray, *, width: int = 1, four_connected: bool = False
) -> None:
    """Set the cells under a dense polyline (points <= 0.5 cell apart), ``width`` cells wide.

    Rounded points that close together are 8-connected; ``four_connected`` also fills one
    corner of each diagonal step, so that the line is a barrier to 8-connected moves.
    """
    n_r, n_c = mask.shape
    tangent = np.gradient(pts, axis=0) if len(pts) > 1 else np.array([[1.0, 0.0]])
    norm = np.hypot(tangent[:, 0], tangent[:, 1])
    norm[norm == 0] = 1.0
    normal = np.column_stack([-tangent[:, 1] / norm, tangent[:, 0] / norm])
    for j in range(width):
        off = float(j - (width - 1) // 2)  # whole-cell offsets leave no gap between the lines
        q = pts + off * normal
        rr = np.clip(np.rint(q[:, 0]).astype(np.intp), 0, n_r - 1)
        cc = np.clip(np.rint(q[:, 1]).astype(np.intp), 0, n_c - 1)
        mask[rr, cc] = True
        if four_connected and len(rr) > 1:
            diag = (rr[1:] != rr[:-1]) & (cc[1:] != cc[:-1])
            mask[rr[1:][diag], cc[:-1][diag]] = True


def _boundaries(labels: NDArray[np.int64]) -> BoolArray:
    """Cells whose east or south neighbour has another label (a one-cell boundary line)."""
    b = np.zeros(labels.shape, dtype=bool)
    b[:, :-1] |= labels[:, :-1] != labels[:, 1:]
    b[:-1, :] |= labels[:-1, :] != labels[1:, :]
    return b


def _top_cells(score: FloatArray, candidates: BoolArray, count: int) -> BoolArray:
    """The ``count`` candidate cells of highest score."""
    out = np.zeros(score.shape, dtype=bool)
    idx = np.flatnonzero(candidates)
    count = min(max(count, 0), idx.size)
    if count == 0:
        return out
    vals = score.ravel()[idx]
    pick = np.argpartition(-vals, count - 1)[:count]
    out.ravel()[idx[pick]] = True
    return out


def _distance(mask: BoolArray) -> FloatArray:
    """Euclidean distance [cells] of every cell to the nearest True cell of ``mask``."""
    if not mask.any():
        return np.full(mask.shape, np.inf)
    return np.asarray(ndimage.distance_transform_edt(~mask), dtype=np.float64)


# ---- the generator ----------------------------------------------------------------------------
class _World:
    """One world being drawn; the methods run in order and share the layers as attributes."""

    def __init__(self, grid: Grid, params: WorldGenParams, rng: np.random.Generator) -> None:
        self.p = params
        self.rng = rng
        self.n = grid.rows
        self.m_per_cell = grid.cell_size_m
        n = self.n
        self.rows, self.cols = np.mgrid[0:n, 0:n].astype(np.float64)
        self.road = np.zeros((n, n), dtype=bool)
        self.main_road = np.zeros((n, n), dtype=bool)

    # units and draws
    def cells(self, metres: float) -> float:
        return metres / self.m_per_cell

    def uniform(self, pair: tuple[float, float]) -> float:
        return float(self.rng.uniform(pair[0], pair[1]))

    def integer(self, pair: tuple[int, int]) -> int:
        return int(self.rng.integers(pair[0], pair[1] + 1))

    def noise(self, sigma_m: float) -> FloatArray:
        return _smooth_noise(self.rng, self.n, max(self.cells(sigma_m), 0.5))

    def build(self) -> NDArray[np.uint8]:
        self.relief()
        self.villages()
        self.main_roads()
        self.village_streets()
        self.field_blocks()
        self.connect_roads()
        self.lakes()
        self.minor_tracks()
        self.streams()
        self.land_cover()
        self.settlements()
        self.fields()
        classes = self.compose()
        self.remove_pockets(classes)
        if self.p.road_mapping == 2:
            self.tracks_to_land(classes)
        return classes

    # 1. relief: one smooth "elevation" that places forests high and meadows low
    def relief(self) -> None:
        self.elevation = self.noise(900.0)

    # 2. village centres and built-up footprints
    def villages(self) -> None:
        p, n, rng = self.p, self.n, self.rng
        k = self.integer(p.n_villages)
        margin = 0.14 * n
        min_sep = 0.30 * n
        centres: list[tuple[float, float]] = []
        for attempt in range(400):
            sep = min_sep * (1.0 - attempt / 400.0)
            c = (float(rng.uniform(margin, n - margin)), float(rng.uniform(margin, n - margin)))
            if all(math.hypot(c[0] - q[0], c[1] - q[1]) >= sep for q in centres):
                centres.append(c)
            if len(centres) == k:
                break
        weights = rng.gamma(2.0, size=len(centres))
        weights /= weights.sum()
        total = self.uniform(p.village_area_fraction) * n * n
        shape_noise = self.noise(120.0)
        self.village_centres = centres
        self.village_masks: list[BoolArray] = []
        builtup = np.zeros((n, n), dtype=bool)
        for (r0, c0), w in zip(centres, weights, strict=True):
            radius = math.sqrt(w * total / math.pi)
            d = np.hypot(self.rows - r0, self.cols - c0) / radius
            foot = (d + 0.28 * shape_noise < 1.0) & ~builtup
            lab, _ = ndimage.label(foot)
            keep = lab[round(r0), round(c0)]
            foot = lab == keep if keep else foot
            builtup |= foot
            self.village_masks.append(foot)
        self.footprint = builtup
        self.builtup = builtup
        self.dist_village = _distance(builtup)

    # 3. main roads: villages joined by a spanning tree, each map edge joined to a village
    def main_roads(self) -> None:
        p, n, rng = self.p, self.n, self.rng
        centres = np.array(self.village_centres, dtype=np.float64)
        links: list[tuple[FloatArray, FloatArray]] = []
        # Prim's minimum spanning tree over the villages
        in_tree = [0]
        while len(in_tree) < len(centres):
            best: tuple[float, int, int] | None = None
            for i in in_tree:
                for j in range(len(centres)):
                    if j in in_tree:
                        continue
                    dd = float(np.hypot(*(centres[i] - centres[j])))
                    if best is None or dd < best[0]:
                        best = (dd, i, j)
            assert best is not None
            in_tree.append(best[2])
            links.append((centres[best[1]], centres[best[2]]))
        if len(centres) >= 3 and rng.random() < 0.6:  # one loop
            i, j = rng.choice(len(centres), size=2, replace=False)
            links.append((centres[i], centres[j]))
        # exits: one per edge, plus extras on random edges
        edges = [0, 1, 2, 3] + [int(e) for e in rng.integers(0, 4, self.integer(p.n_extra_exits))]
        for e in edges:
            s = float(rng.uniform(0.15, 0.85)) * (n - 1)
            exit_pt = {
                0: (0.0, s),
                1: (s, n - 1.0),
                2: (n - 1.0, s),
                3: (s, 0.0),
            }[e]
            ep = np.array(exit_pt)
            dists = np.hypot(centres[:, 0] - ep[0], centres[:, 1] - ep[1])
            links.append((ep, centres[int(np.argmin(dists))]))
        self.village_heading = [float(rng.uniform(0.0, math.pi)) for _ in centres]
        for a, b in links:
            pts = _wiggly_path(rng, a, b, bend_frac=p.main_road_bend_frac, n_modes=3, decay=1.5)
            _paint_path(self.main_road, pts, width=p.main_road_width_cells)
            for i, c in enumerate(centres):  # a village's streets follow a road through it
                for end, nxt in ((a, pts[min(8, len(pts) - 1)]), (b, pts[max(-9, -len(pts))])):
                    if np.allclose(end, c):
                        self.village_heading[i] = math.atan2(nxt[0] - end[0], nxt[1] - end[1])
        self.road |= self.main_road

    # 4. streets: a warped, rotated grid inside each village with some segments left out
    def village_streets(self) -> None:
        p, rng = self.p, self.rng
        warp_u = self.noise(150.0) * 1.5
        warp_v = self.noise(150.0) * 1.5
        streets = np.zeros_like(self.road)
        for mask, heading in zip(self.village_masks, self.village_heading, strict=True):
            theta = heading + float(rng.normal(0.0, 0.15))
            spacing = self.cells(self.uniform(p.village_street_spacing_m))
            u = self.cols * math.cos(theta) + self.rows * math.sin(theta) + warp_u
            v = -self.cols * math.sin(theta) + self.rows * math.cos(theta) + warp_v
            iu = np.rint(u / spacing)
            iv = np.rint(v / spacing)
            on_u = np.abs(u - iu * spacing) < 0.5  # lines u = const
            on_v = np.abs(v - iv * spacing) < 0.5
            keep = rng.random((2, 512, 512)) >= p.village_street_drop_prob
            seg_u = keep[0, iu.astype(np.intp) % 512, np.floor(v / spacing).astype(np.intp) % 512]
            seg_v = keep[1, iv.astype(np.intp) % 512, np.floor(u / spacing).astype(np.intp) % 512]
            inner = ndimage.binary_erosion(mask, iterations=1)
            streets |= inner & ((on_u & seg_u) | (on_v & seg_v))
        self.road |= streets
        self.streets = streets
        # built-up land follows the streets: the footprint's far corners stay open land
        near = _distance(streets | (self.main_road & self.footprint)) <= self.cells(
            p.building_max_street_distance_m + 15.0
        )
        self.builtup = self.footprint & near
        self.dist_village = _distance(self.builtup)

    # 5. field blocks (warped Voronoi cells) with tracks on their boundaries, parcels inside
    def field_blocks(self) -> None:
        p, n, rng = self.p, self.n, self.rng
        spacing = self.cells(p.field_block_spacing_m)
        k = max(2, round(n / spacing))
        g = (np.arange(k) + 0.5) * n / k
        sr, sc = np.meshgrid(g, g, indexing="ij")
        jitter = rng.uniform(-0.4, 0.4, size=(2, k, k)) * n / k
        seeds = np.column_stack([(sr + jitter[0]).ravel(), (sc + jitter[1]).ravel()])
        amp = self.cells(45.0)
        wr = self.rows + amp * self.noise(300.0)
        wc = self.cols + amp * self.noise(300.0)
        _, block = cKDTree(seeds).query(np.column_stack([wr.ravel(), wc.ravel()]))
        block = np.asarray(block, dtype=np.int64).reshape(n, n)

        # forest likelihood, needed now to thin the tracks inside future forests
        self.forest_score = (
            self.noise(350.0)
            + 0.35 * self.noise(100.0)
            + 0.6 * self.elevation
            - 2.0 * np.exp(-self.dist_village / self.cells(250.0))
        )
        forest_guess = self.forest_score > np.quantile(
            self.forest_score, 1.0 - p.forest_fraction[1]
        )

        # tracks: boundary cells of block pairs that keep a track
        bnd = _boundaries(block)
        nb = len(seeds)
        right = np.zeros_like(block)
        right[:, :-1] = block[:, 1:]
        right[:, -1] = block[:, -1]
        down = np.zeros_like(block)
        down[:-1, :] = block[1:, :]
        down[-1, :] = block[-1, :]
        other = np.where(right != block, right, down)
        pair = np.minimum(block, other) * nb + np.maximum(block, other)
        pair_u = rng.random(nb * nb)
        keep_p = np.where(forest_guess, p.forest_track_keep_prob, p.track_keep_prob)
        tracks = bnd & (pair_u[pair] < keep_p) & ~self.footprint
        self.road |= tracks

        # parcels: each block has its own orientation and parcel size; rows of parcels are
        # staggered so the field ends do not line up
        theta = rng.uniform(0.0, math.pi, nb)[block]
        length = rng.uniform(*p.parcel_length_m, nb)[block] / self.m_per_cell
        width = rng.uniform(*p.parcel_width_m, nb)[block] / self.m_per_cell
        u = self.cols * np.cos(theta) + self.rows * np.sin(theta)
        v = -self.cols * np.sin(theta) + self.rows * np.cos(theta)
        iv = np.floor(v / width).astype(np.int64)
        stagger = rng.random(4096)[(iv + 7 * block) % 4096]
        iu = np.floor(u / length + stagger).astype(np.int64)
        parcel_key = (block * 4096 + (iv % 4096)) * 4096 + (iu % 4096)
        _, parcel = np.unique(parcel_key.ravel(), return_inverse=True)
        parcel = parcel.reshape(n, n).astype(np.int64)
        n_parcels = int(parcel.max()) + 1
        self.block = block
        self.stripe = iv
        self.stripe_width = width
        self.forest_guess = forest_guess
        self.parcel = parcel
        self.parcel_u = rng.random(n_parcels)  # farmland rank draw
        border_u = rng.random(n_parcels)[parcel]
        pb = _boundaries(parcel) & ~bnd
        self.hedgerow = pb & (border_u < p.hedgerow_prob)
        self.grass_strip = pb & (border_u >= 1.0 - p.grass_strip_prob)

    # 6. one road network: link every piece of road to the largest piece
    def connect_roads(self, *, avoid: BoolArray | None = None, max_link: float = math.inf) -> None:
        """Join every piece of road to the largest by a straight link from its nearest cell.

        With ``avoid`` (cells no road may enter) or a finite ``max_link`` [cells], a piece whose
        link would enter ``avoid`` or be longer is dropped instead, and so is anything that is
        still cut off afterwards.
        """
        lab, k = ndimage.label(self.road, structure=_EIGHT)
        if k <= 1:
            return
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        main = int(np.argmax(sizes))
        dist, (ir, ic) = ndimage.distance_transform_edt(lab != main, return_indices=True)
        self.road[sizes[lab] < 4] = False  # crumbs (before drawing links over them)
        ids = [i for i in range(1, k + 1) if i != main and sizes[i] >= 4]
        strict = avoid is not None or math.isfinite(max_link)
        for i, (r, c) in zip(ids, ndimage.minimum_position(dist, lab, ids), strict=True):
            a = np.array([r, c], dtype=np.float64)
            b = np.array([ir[r, c], ic[r, c]], dtype=np.float64)
            if not strict:
                _paint_path(self.road, _straight_path(a, b))
                continue
            link = np.zeros_like(self.road)
            _paint_path(link, _straight_path(a, b))
            if dist[r, c] <= max_link and (avoid is None or not (link & avoid).any()):
                self.road |= link
            else:
                self.road[lab == i] = False
        if strict:
            lab, _ = ndimage.label(self.road, structure=_EIGHT)
            sizes = np.bincount(lab.ravel())
            sizes[0] = 0
            self.road &= lab == int(np.argmax(sizes))

    # 7. lakes in the road-free gaps, away from villages and the map edge
    def lakes(self) -> None:
        p, n, rng = self.p, self.n, self.rng
        k = self.integer(p.n_lakes)
        weights = rng.gamma(2.0, size=k) if k else np.zeros(0)
        area = self.uniform(p.lake_area_fraction) * n * n
        clearance = self.cells(p.lake_road_clearance_m)
        dist_road = _distance(self.road)
        edge = np.minimum.reduce([self.rows, self.cols, n - 1 - self.rows, n - 1 - self.cols])
        shape_noise = self.noise(60.0)
        lake = np.zeros((n, n), dtype=bool)
        self.lake_centres: list[tuple[int, int]] = []
        for w in weights:
            radius = math.sqrt(w / weights.sum() * area / math.pi)
            room = np.minimum(dist_road - clearance - 1.0, self.dist_village - self.cells(60.0))
            room = np.minimum(room, edge - self.cells(150.0))
            room = np.minimum(room, _distance(lake) - self.cells(200.0))
            best_room = float(room.max())
            radius = min(radius, best_room / 1.2)
            if radius < 3.0:
                continue
            cand = np.flatnonzero(room.ravel() >= min(1.2 * radius, best_room))
            centre = int(cand[rng.integers(cand.size)])
            r0, c0 = divmod(centre, n)
            # the outline is a noisy circle, trimmed to the lake's area
            shape = np.hypot(self.rows - r0, self.cols - c0) / radius + 0.3 * shape_noise
            inside = (shape < 1.0) & (dist_road > clearance) & ~self.builtup
            blob = _top_cells(-shape, inside, round(math.pi * radius * radius))
            lab, _ = ndimage.label(blob)
            blob = lab == lab[r0, c0] if lab[r0, c0] else np.zeros_like(blob)
            lake |= ndimage.binary_fill_holes(blob)
            if blob.any():
                self.lake_centres.append((r0, c0))
        self.lake = lake

    # 8. minor tracks: field paths between parcel rows and a finer net of forest roads, clear of
    # villages and lakes, joined to the road network by short links (or left out)
    def minor_tracks(self) -> None:
        p, n, rng = self.p, self.n, self.rng
        lake_zone = _distance(self.lake) <= self.cells(p.lake_road_clearance_m)
        allowed = ~self.footprint & ~lake_zone & ~self.road

        # field paths: the edge of a row of parcels (stripe) against the next row of its block,
        # taken on one side only so that the path is one 8-connected line; in each block every
        # m-th such edge, m set by the block's path spacing and parcel width
        blk, iv = self.block, self.stripe
        nb = int(blk.max()) + 1
        spacing_b = rng.uniform(*p.field_path_spacing_m, nb) / self.m_per_cell
        every = np.maximum(1, np.rint(spacing_b[blk] / self.stripe_width)).astype(np.int64)
        phase = rng.integers(0, 1 << 20, nb)[blk]
        edge = np.zeros((n, n), dtype=bool)
        edge[:, :-1] |= (blk[:, 1:] == blk[:, :-1]) & (iv[:, 1:] == iv[:, :-1] + 1)
        edge[:, 1:] |= (blk[:, :-1] == blk[:, 1:]) & (iv[:, :-1] == iv[:, 1:] + 1)
        edge[:-1, :] |= (blk[1:, :] == blk[:-1, :]) & (iv[1:, :] == iv[:-1, :] + 1)
        edge[1:, :] |= (blk[:-1, :] == blk[1:, :]) & (iv[:-1, :] == iv[1:, :] + 1)
        _, line = np.unique((blk * 4096 + iv % 4096).ravel(), return_inverse=True)
        line_u = rng.random(int(line.max()) + 1)[line.reshape(n, n)]
        on_grid = (iv + phase) % every == 0
        paths = edge & on_grid & (line_u < p.field_path_prob) & ~self.forest_guess

        # forest roads: boundaries of a finer warped Voronoi partition inside the forests
        spacing = self.cells(p.forest_road_spacing_m)
        k = max(2, round(n / spacing))
        g = (np.arange(k) + 0.5) * n / k
        sr, sc = np.meshgrid(g, g, indexing="ij")
        jitter = rng.uniform(-0.4, 0.4, size=(2, k, k)) * n / k
        seeds = np.column_stack([(sr + jitter[0]).ravel(), (sc + jitter[1]).ravel()])
        amp = self.cells(25.0)
        wr = self.rows + amp * self.noise(150.0)
        wc = self.cols + amp * self.noise(150.0)
        _, cell = cKDTree(seeds).query(np.column_stack([wr.ravel(), wc.ravel()]))
        cell = np.asarray(cell, dtype=np.int64).reshape(n, n)
        right = np.concatenate([cell[:, 1:], cell[:, -1:]], axis=1)
        down = np.concatenate([cell[1:, :], cell[-1:, :]], axis=0)
        other = np.where(right != cell, right, down)
        pair = np.minimum(cell, other) * len(seeds) + np.maximum(cell, other)
        _, seg = np.unique(pair.ravel(), return_inverse=True)
        seg_u = rng.random(int(seg.max()) + 1)[seg.reshape(n, n)]
        forest_roads = _boundaries(cell) & (seg_u < p.forest_road_keep_prob) & self.forest_guess

        # short stubs (block corners, cut by a village or lake) are left out
        new = (paths | forest_roads) & allowed
        lab, _ = ndimage.label(new, structure=_EIGHT)
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        new &= sizes[lab] >= self.cells(80.0)
        self.road |= new
        self.connect_roads(avoid=lake_zone | self.footprint, max_link=self.cells(120.0))

    # 9. streams: from each lake, then from spring or edge, meandering to a map edge
    def streams(self) -> None:
        p, n, rng = self.p, self.n, self.rng
        k = max(self.integer(p.n_streams), len(self.lake_centres))
        stream = np.zeros((n, n), dtype=bool)
        for i in range(k):
            if i < len(self.lake_centres):
                start = np.array(self.lake_centres[i], dtype=np.float64)
            else:
                e = int(rng.integers(4))
                s = float(rng.uniform(0.1, 0.9)) * (n - 1)
                start = np.array([(0.0, s), (s, n - 1.0), (n - 1.0, s), (s, 0.0)][e])
            for _ in range(20):  # an end far enough away
                e = int(rng.integers(4))
                s = float(rng.uniform(0.05, 0.95)) * (n - 1)
                end = np.array([(0.0, s), (s, n - 1.0), (n - 1.0, s), (s, 0.0)][e])
                if np.hypot(*(end - start)) > 0.5 * n:
                    break
            length = float(np.hypot(*(end - start)))
            n_modes = max(4, round(length / self.cells(120.0)))
            pts = _wiggly_path(rng, start, end, bend_frac=0.05, n_modes=n_modes, decay=1.0)
            width = p.stream_width_cells if i == 0 else 1
            _paint_path(stream, pts, width=width, four_connected=True)
        self.stream = stream & ~self.lake

    # 10. forest, woodland, wetland, meadows and untagged land
    def land_cover(self) -> None:
        p, n = self.p, self.n
        total = n * n
        water = self.lake | self.stream
        dist_stream = _distance(self.stream)
        dist_water = _distance(water)
        self.dist_water = dist_water
        free = ~(self.road | water | self.builtup)

        # wetland: low cells near streams and lake shores
        wet_score = self.noise(80.0) - 0.8 * self.elevation - dist_water / self.cells(40.0)
        wet_cand = free & (dist_water <= self.cells(120.0))
        self.wetland = _top_cells(
            wet_score, wet_cand, round(self.uniform(p.wetland_fraction) * total)
        )

        # forest: the best-scoring free cells
        # stands partly follow parcel borders, as forest edges do
        score = self.forest_score - 1.5 * np.exp(-dist_stream / self.cells(80.0))
        score = 0.5 * score + 0.5 * self.parcel_mean(score)
        self.forest = _top_cells(
            score,
            free & ~self.wetland,
            round(self.uniform(p.forest_fraction) * total),
        )

        # woodland: trees along streams and hedgerows, then small woods up to the target
        riparian = (dist_stream <= 1.5) & (self.noise(100.0) > 0.6)
        wood = (riparian | self.hedgerow) & free & ~self.forest & ~self.wetland
        dist_forest = _distance(self.forest)
        wood_score = self.noise(60.0) + 1.2 * np.exp(-dist_forest / self.cells(60.0))
        wood_score = 0.5 * wood_score + 0.5 * self.parcel_mean(wood_score)
        target = round(self.uniform(p.woodland_fraction) * total) - int(wood.sum())
        wood |= _top_cells(wood_score, free & ~self.forest & ~self.wetland & ~wood, target)
        self.woodland = wood

        # farmland rank of each parcel: parcels in floodplains and around villages rank low
        # (they are more often meadows); see fields()
        low = np.exp(-dist_stream / self.cells(150.0)) + 0.6 * np.exp(
            -self.dist_village / self.cells(150.0)
        )
        self.farm_rank = self.parcel_u - 0.45 * self.parcel_means(low)

        # untagged land (UNKNOWN): some parcels, more often next to villages
        near = self.parcel_mean(np.exp(-self.dist_village / self.cells(150.0)))
        p_untagged = np.clip(p.untagged_parcel_prob + 0.4 * near, 0.0, 0.95)
        self.untagged = self.rng.random(len(self.parcel_u))[self.parcel] < p_untagged

    def parcel_means(self, field: FloatArray) -> FloatArray:
        """The mean of ``field`` over each field parcel, indexed by parcel."""
        n_parcels = len(self.parcel_u)
        flat = self.parcel.ravel()
        counts = np.bincount(flat, minlength=n_parcels).astype(np.float64)
        sums = np.bincount(flat, weights=field.ravel(), minlength=n_parcels)
        return np.asarray(sums / np.maximum(counts, 1.0), dtype=np.float64)

    def parcel_mean(self, field: FloatArray) -> FloatArray:
        """Each cell's value replaced by the mean over its field parcel."""
        return np.asarray(self.parcel_means(field)[self.parcel], dtype=np.float64)

    # 11. farmsteads, then houses on a plot lattice beside the streets
    def settlements(self) -> None:
        p, n, rng = self.p, self.n, self.rng
        near_water = ndimage.binary_dilation(self.lake | self.stream, structure=_EIGHT)
        dist_road = _distance(self.road)
        blocked = self.road | near_water

        # farmsteads: a yard on a farm track with a few barns and a house around it
        radius = self.cells(p.farmstead_radius_m)
        spots = (
            self.road
            & ~self.main_road
            & (self.dist_village > self.cells(400.0))
            & (_distance(self.forest) > radius + 2.0)
            & (self.dist_water > radius + self.cells(30.0))
        )
        cand = np.flatnonzero(spots.ravel())
        yard = np.zeros((n, n), dtype=bool)
        farm_bldg = np.zeros((n, n), dtype=bool)
        big = max(2, round(self.cells(30.0)))
        for _ in range(self.integer(p.n_farmsteads)):
            if cand.size == 0:
                break
            r0, c0 = divmod(int(cand[rng.integers(cand.size)]), n)
            here = (np.hypot(self.rows - r0, self.cols - c0) <= radius) & ~blocked
            yard |= here
            for _ in range(16):
                h, w = (int(x) for x in rng.integers(1, big + 1, 2))
                r = r0 + int(rng.integers(-round(radius), round(radius) + 1))
                c = c0 + int(rng.integers(-round(radius), round(radius) + 1))
                if not (0 <= r and r + h <= n and 0 <= c and c + w <= n):
                    continue
                ring = farm_bldg[max(r - 1, 0) : r + h + 1, max(c - 1, 0) : c + w + 1]
                if here[r : r + h, c : c + w].all() and not ring.any():
                    farm_bldg[r : r + h, c : c + w] = True
            far = np.hypot(cand // n - r0, cand % n - c0) > self.cells(500.0)
            cand = cand[far]
        self.yard = yard

        # village houses: at most one per plot of a lattice, each plot's last row and column
        # left free so that houses never touch; a house is clipped to the buildable cells
        plot = max(2, round(self.cells(p.building_plot_m)))
        n_plots = n // plot + 2
        off_r, off_c = (int(x) for x in rng.integers(0, plot, 2))
        pr, lr = np.divmod(self.rows.astype(np.intp) + off_r, plot)
        pc, lc = np.divmod(self.cols.astype(np.intp) + off_c, plot)
        probs = np.zeros(plot - 1)
        for side, prob in enumerate(p.building_size_cells_probs):
            probs[min(side, plot - 2)] += prob
        probs /= probs.sum()
        sizes = np.arange(1, plot)
        h_p = rng.choice(sizes, size=(n_plots, n_plots), p=probs)
        w_p = rng.choice(sizes, size=(n_plots, n_plots), p=probs)
        o_r = np.floor(rng.random((n_plots, n_plots)) * (plot - h_p)).astype(np.intp)
        o_c = np.floor(rng.random((n_plots, n_plots)) * (plot - w_p)).astype(np.intp)
        keep = rng.random((n_plots, n_plots)) < p.building_keep_prob
        o_r, o_c, h_p, w_p, keep = (a[pr, pc] for a in (o_r, o_c, h_p, w_p, keep))
        house = (lr >= o_r) & (lr < o_r + h_p) & (lc >= o_c) & (lc < o_c + w_p) & keep
        buildable = (
            self.builtup & ~blocked & (dist_road <= self.cells(p.building_max_street_distance_m))
        )
        self.building = (house & buildable) | farm_bldg

    # 12. farmland on the best-ranked open parcels up to its share, meadows on the rest
    def fields(self) -> None:
        """Split the open parcels (not covered by any other land) into farmland and meadows."""
        covered = (
            self.untagged | self.grass_strip | self.woodland | self.forest | self.wetland
            | self.builtup | self.yard | self.stream | self.lake | self.road | self.building
        )  # fmt: skip
        n_parcels = len(self.parcel_u)
        open_cells = np.bincount(self.parcel[~covered], minlength=n_parcels)
        order = np.argsort(-self.farm_rank, kind="stable")
        cum = np.cumsum(open_cells[order])
        target = self.uniform(self.p.farmland_fraction) * self.n * self.n
        k = int(np.searchsorted(cum, target))  # parcels order[:k] fall short of the target
        if k < n_parcels and cum[k] - target < target - (cum[k - 1] if k else 0):
            k += 1  # the next parcel overshoots by less than we fall short
        farm = np.zeros(n_parcels, dtype=bool)
        farm[order[:k]] = True
        self.meadow = ~farm[self.parcel]

    # 13. paint the layers, later ones over earlier ones
    def compose(self) -> NDArray[np.uint8]:
        tc = TerrainClass
        cls = np.where(self.meadow, tc.GRASSLAND, tc.FARMLAND).astype(np.uint8)
        cls[self.untagged] = tc.UNKNOWN
        cls[self.grass_strip] = tc.GRASSLAND
        cls[self.woodland] = tc.WOODLAND
        cls[self.forest] = tc.FOREST
        cls[self.wetland] = tc.WETLAND
        cls[self.builtup | self.yard] = tc.UNKNOWN
        cls[self.stream] = tc.WATER
        cls[self.lake] = tc.WATER
        cls[self.road] = tc.ROAD  # bridges over streams; lakes keep clear of roads
        cls[self.building] = tc.BUILDING
        return cls

    # 14. no passable pocket cut off by water or buildings
    def remove_pockets(self, cls: NDArray[np.uint8]) -> None:
        """Fill small pockets with the barrier around them; join large ones by a road.

        The roads are one component, so a pocket holds no road; a large one gets a straight
        road (a bridge) from its cell nearest to a road, unless that would come near a lake.
        The last round only fills, so no pocket is left.
        """
        tc = TerrainClass
        lake_zone: BoolArray | None = None
        for attempt in range(4):
            passable = (cls != tc.WATER) & (cls != tc.BUILDING)
            lab, k = ndimage.label(passable, structure=_EIGHT)
            if k <= 1:
                return
            if lake_zone is None:
                lake_zone = _distance(self.lake) <= self.cells(self.p.lake_road_clearance_m)
            road = cls == tc.ROAD
            main = int(lab[road][0])
            sizes = np.bincount(lab.ravel(), minlength=k + 1)
            water = cls == tc.WATER
            dist, (ir, ic) = ndimage.distance_transform_edt(~road, return_indices=True)
            ids = [i for i in range(1, k + 1) if i != main]
            positions = ndimage.minimum_position(dist, lab, ids)
            for i, (r, c) in zip(ids, positions, strict=True):
                pocket = lab == i
                if sizes[i] >= 50 and attempt < 3:
                    a = np.array([r, c], dtype=np.float64)
                    b = np.array([ir[r, c], ic[r, c]], dtype=np.float64)
                    link = np.zeros_like(pocket)
                    _paint_path(link, _straight_path(a, b))
                    if not (link & lake_zone).any():
                        cls[link] = tc.ROAD
                        continue
                touches_water = (ndimage.binary_dilation(pocket, _EIGHT) & water).any()
                cls[pocket] = tc.WATER if touches_water else tc.BUILDING

    # 15. road mapping 2: only main roads and village streets are road; tracks take the land
    def tracks_to_land(self, cls: NDArray[np.uint8]) -> None:
        """Give every road cell that is not a main road or village street its land's class.

        The village streets that the network joined through a track or a link keep the way to
        the main roads along the shortest such stretch, which becomes road (a lane into the
        village). Every other road cell of mapping 1 (farm and forest tracks, field paths, the
        links and bridges to them) takes the class of the nearest cell that is neither road,
        water nor a building: forest inside a forest, the parcel's land in the fields, the
        yard at a farmstead, the bank's land where it fords a stream.
        """
        tc = TerrainClass
        road1 = cls == tc.ROAD
        road2 = road1 & (self.main_road | self.streets)
        self.join_to_main_road(road1, road2)
        track = road1 & ~road2
        land = (cls != tc.ROAD) & (cls != tc.WATER) & (cls != tc.BUILDING)
        ir, ic = ndimage.distance_transform_edt(~land, return_distances=False, return_indices=True)
        cls[track] = cls[ir[track], ic[track]]

    def join_to_main_road(self, road1: BoolArray, road2: BoolArray) -> None:
        """Join every piece of ``road2`` to the main roads along the shortest path in ``road1``.

        ``road1`` (all the road cells of mapping 1) is one 8-connected component holding
        ``road2``; the cells of each path are added to ``road2`` in place.
        """
        lab, k = ndimage.label(road2, structure=_EIGHT)
        if k <= 1:
            return
        main = int(np.bincount(lab[self.main_road & road2]).argmax())
        n = self.n
        node = np.full((n, n), -1, dtype=np.int64)
        cells = np.flatnonzero(road1.ravel())
        node.ravel()[cells] = np.arange(cells.size)
        src: list[NDArray[np.int64]] = []
        dst: list[NDArray[np.int64]] = []
        wts: list[NDArray[np.float64]] = []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = node[: n - dr, max(0, -dc) : n - max(0, dc)]
            b = node[dr:, max(0, dc) : n - max(0, -dc)]
            both = (a >= 0) & (b >= 0)
            src.append(a[both])
            dst.append(b[both])
            wts.append(np.full(int(both.sum()), math.hypot(dr, dc)))
        graph = sparse.coo_matrix(
            (np.concatenate(wts), (np.concatenate(src), np.concatenate(dst))),
            shape=(cells.size, cells.size),
        ).tocsr()
        sources = node[lab == main]
        dist, pred, _ = dijkstra(
            graph, directed=False, indices=sources, min_only=True, return_predecessors=True
        )
        flat = road2.ravel()
        for i in range(1, k + 1):
            if i == main:
                continue
            mine = node[lab == i]
            j = int(mine[np.argmin(dist[mine])])
            while j >= 0:
                flat[cells[j]] = True
                j = int(pred[j])
