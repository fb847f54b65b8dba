"""OpenStreetMap terrain: OSM files and Overpass downloads rasterized to a terrain map.

Two entry points share one tag mapping and one rasterizer:

* :func:`load_osm_file` reads a local extract (``.osm``, ``.osm.gz``, ``.osm.bz2``,
  ``.osm.pbf``; the format is sniffed from the file's first bytes). pyosmium crops the file to
  the mission area before osmnx parses it, so a whole-country extract loads in seconds.
* :func:`fetch_osm` downloads the same tags from the Overpass API through osmnx (network).

Reading a file
--------------
pyosmium makes three passes over the file: multipolygon relations, then ways with node
locations, then the writing pass. A way is kept when it carries one of the tag keys in
:data:`OSM_TAG_KEYS` and its envelope meets the crop box (the grid's lat/lon bbox plus
:data:`CROP_MARGIN_M`); a multipolygon relation is kept, with all its member ways, when its
members' envelope meets the crop box. Kept ways are whole (not cut at the box), so polygons
crossing the edge stay closed. Ways that reference nodes missing from the file (clipped
extracts have them) and relations whose member ways are missing or were dropped are skipped
and reported through ``on_warning``; osmnx crashes on them otherwise. The cropped data is
written as OSM XML into a temporary directory, parsed with ``osmnx.features_from_xml`` and
deleted. Only ways and relations become features: tagged nodes (``natural=tree`` points,
crossings) are written without tags, as points would mislead a land-cover raster.

Tag mapping
-----------
Areas are Polygon/MultiPolygon features (closed ways and multipolygon relations); lines are
buffered to a width in UTM metres. A feature matching several rules takes the class of the
highest layer (see precedence).

=========  ===============================================================================
class      OSM tags
=========  ===============================================================================
ROAD       what a road vehicle drives at speed (PARAMETERS.md, "Road mapping"): lines
           ``highway=*`` of the types in :data:`HIGHWAY_WIDTH_M` (motorway, trunk, primary,
           secondary, tertiary and their ``_link`` ramps, unclassified, residential, road,
           busway, living_street, service), buffered by half that carriageway width (a
           numeric ``width=*`` tag in metres overrides it, clamped to 1..50 m); areas
           ``highway=services|rest_area`` or any road type with ``area=yes``.
           ``tunnel=*`` (other than ``no``/``building_passage``) is dropped: the road is
           underground.
(land)     the ways in :data:`PATH_WIDTH_M` (track, path, footway, cycleway, bridleway,
           pedestrian) are not road: their cells keep the class of the land they cross (a
           UGV may drive them, at that land's speed). They are drawn only where they cross
           water (see precedence). Steps, platforms, corridors, proposed/construction/
           abandoned ways are not mapped at all.
BUILDING   areas ``building=*`` (except ``building=no``)
WATER      areas ``natural=water``, ``water=*``, ``landuse=reservoir|basin``,
           ``waterway=riverbank|dock``, ``leisure=swimming_pool``; lines ``waterway=*`` for the
           types in :data:`WATERWAY_WIDTH_M` (river 15 m, canal 10, stream 3, ditch/drain 1.5
           m, or ``width=*``), except culverts/tunnels (``tunnel=*``)
WETLAND    areas ``natural=wetland`` or ``wetland=*``
FOREST     areas ``landuse=forest`` and ``natural=wood`` (both closed-canopy tree cover; OSM
           uses the two keys interchangeably, so they are not told apart)
WOODLAND   areas ``natural=scrub|shrubbery``; lines ``natural=tree_row``, buffered to
           :data:`TREE_ROW_WIDTH_M` (open, partial cover)
FARMLAND   areas ``landuse=farmland|farmyard|farm|orchard|vineyard|allotments|
           greenhouse_horticulture|plant_nursery|animal_keeping``
GRASSLAND  areas ``landuse=grass|meadow|village_green|recreation_ground|greenfield``,
           ``natural=grassland|heath|fell``, ``leisure=park|garden|golf_course|common|pitch|
           dog_park``, and open unvegetated ground ``natural=scree|bare_rock|shingle|sand|
           beach|rock|stone`` (no cover: exposure like open grass)
UNKNOWN    the background: cells no feature covers, and built-up land that is not a building
           (``landuse=residential|industrial|commercial|retail|railway|construction|
           cemetery|quarry|...``: passable but of unknown cover). Built-up landuse is not
           rasterized at all, so it never hides a mapped park or meadow inside it.
=========  ===============================================================================

Not mapped (left UNKNOWN): ``natural=tree`` points, ``natural=cliff`` and other
barrier lines, glaciers, parking lots (``amenity`` is not read).

Road mapping, type by type (:data:`TAG_MAPPING_VERSION` 2; version 1 also made tracks, paths,
footways, cycleways, bridleways and pedestrian streets and squares road):

* ``motorway`` .. ``tertiary``, the ``_link`` ramps, ``unclassified``, ``residential``,
  ``living_street``, ``service``: road, as PARAMETERS.md lists them.
* ``road`` (a road of unknown classification, usually a freshly mapped carriageway) and
  ``busway`` (a carriageway reserved for buses): road. Both are built for road vehicles at
  speed; neither is a path.
* ``services`` and ``rest_area`` areas (motorway service areas: paved car parks and fuel
  stations off the carriageway): road.
* ``track`` (agricultural and forest tracks), ``path``, ``footway``, ``cycleway``,
  ``bridleway``: not road, as PARAMETERS.md lists them.
* ``pedestrian`` (streets and squares closed to traffic): not road. PARAMETERS.md stops at
  ``living_street``; a pedestrian zone is not driven at speed. Its area (``area=yes``) is not
  mapped: the land under it stays (usually built-up, so unknown).
* ``steps``, ``corridor``, ``platform``, ``elevator``, ``proposed``, ``construction``,
  ``abandoned``, ``raceway``, ...: not mapped (as before).

Where a non-road way crosses water. A track through a forest has a ford, culvert or
footbridge wherever it meets a stream (mostly untagged), and a UGV may drive the track at the
land's speed, so the way must not be cut by a 1-cell stream line: wherever a non-road way meets
a *waterway line*, its cells take back the land class the cell has without the stream. A
*water area* (river, lake) is crossed only on a bridge: a non-road way tagged ``bridge=*`` (a
footbridge) gives its cells over the water the land class under the water polygon (what the
land layers put there; ``unknown`` where none does), so a footbridge is passable at the speed
of that land, never road. A non-road way without a bridge tag through a water area does not
cross it, as for roads. In no case does a non-road way make a cell road, nor change a cell that
is not water.

Precedence
----------
Layers are rasterized in this order, each overwriting the cells of the ones before:

``UNKNOWN`` background < grassland < farmland < woodland < forest < wetland <
waterway lines (water) < non-road ways (the land back where they cross a waterway line) <
roads < water areas < bridges (road) < non-road bridges (the land back where they cross water)
< buildings.

Water areas and buildings sit above roads, roads above vegetation. Bridges (``highway`` with
``bridge=*`` other than ``no``) are drawn after water areas so a road stays continuous over a
river. Waterway *lines* sit below roads: where a road meets a stream line there is a bridge
or culvert even when it is not tagged, and a 1-cell stream would otherwise cut every road it
crosses.

Rasterization
-------------
Cells are the grid's (``rasterio.features.rasterize`` with the transform
``Affine(cell, 0, origin_x_m, 0, -cell, origin_y_m)`` in the grid's UTM CRS). An area covers
the cells whose centres it contains (unbiased area shares). A line covers the cells whose
centres lie in its buffered outline *and* every cell its centre line touches, so roads and
streams narrower than a cell stay 4-connected (at 10 m cells a 4 m service road is one cell
wide).

Size
----
With neither ``grid`` nor ``bbox``, :func:`load_osm_file` covers the file's header bbox (or
its node bbox when the header has none). Liechtenstein's 309 km^2 header box is 3.1 million
cells at 10 m. Grids above :data:`LARGE_GRID_CELLS` (4 million cells, e.g. 400 km^2 at 10 m)
are allowed but draw a warning (seconds of work and ~10 bytes per cell of memory while
rasterizing); grids above :data:`MAX_GRID_CELLS` are refused.

Licence: maps made from OSM data must show :data:`OSM_ATTRIBUTION`.
"""

from __future__ import annotations

import bz2
import gzip
import math
import os
import re
import tempfile
import warnings
import zlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from types import MappingProxyType
from typing import Any

import geopandas as gpd
import numpy as np
import osmium
import osmnx
import shapely
from numpy.typing import NDArray
from osmnx._errors import InsufficientResponseError  # documented home of osmnx's errors
from rasterio.features import rasterize
from rasterio.transform import Affine

from planners.errors import GridError, TerrainFileError, ValidationError
from planners.grid import Grid
from planners.terrain import TerrainClass, TerrainMap

__all__ = [
    "CROP_MARGIN_M",
    "HIGHWAY_WIDTH_M",
    "LARGE_GRID_CELLS",
    "MAX_GRID_CELLS",
    "OSM_ATTRIBUTION",
    "OSM_TAG_KEYS",
    "PATH_WIDTH_M",
    "ROAD_HIGHWAYS",
    "TAG_MAPPING_VERSION",
    "TREE_ROW_WIDTH_M",
    "WATERWAY_WIDTH_M",
    "OsmDataWarning",
    "fetch_osm",
    "load_osm_features",
    "load_osm_file",
    "rasterize_features",
]

OSM_ATTRIBUTION = "© OpenStreetMap contributors (ODbL)"

#: OSM tag keys read from files and queried from Overpass.
OSM_TAG_KEYS: tuple[str, ...] = (
    "highway",
    "building",
    "landuse",
    "natural",
    "water",
    "waterway",
    "wetland",
    "leisure",
)

#: Tags kept on written ways/relations besides :data:`OSM_TAG_KEYS` (others are dropped).
_EXTRA_TAG_KEYS: frozenset[str] = frozenset({"type", "area", "bridge", "tunnel", "width"})

#: The version of the tag mapping; it changes whenever a tag maps to another class
#: (2: tracks, paths, footways, cycleways, bridleways and pedestrian ways are not road).
TAG_MAPPING_VERSION = 2

#: Carriageway width w [m] per road ``highway`` type (the class ``road``: what a road vehicle
#: drives at speed, PARAMETERS.md); a road line is buffered by w / 2.
HIGHWAY_WIDTH_M: Mapping[str, float] = MappingProxyType(
    {
        "motorway": 25.0,
        "trunk": 20.0,
        "primary": 12.0,
        "secondary": 10.0,
        "tertiary": 8.0,
        "motorway_link": 8.0,
        "trunk_link": 8.0,
        "primary_link": 7.0,
        "secondary_link": 6.0,
        "tertiary_link": 6.0,
        "unclassified": 6.0,
        "residential": 6.0,
        "road": 6.0,
        "busway": 6.0,
        "living_street": 5.0,
        "service": 4.0,
    }
)

#: The ``highway`` types that are road (lines, and the areas ``services``/``rest_area``).
ROAD_HIGHWAYS: frozenset[str] = frozenset({*HIGHWAY_WIDTH_M, "services", "rest_area"})

#: Width w [m] per non-road ``highway`` type: not road, the land they cross keeps its class;
#: a line is buffered by w / 2 only to find where it crosses water (module docstring).
PATH_WIDTH_M: Mapping[str, float] = MappingProxyType(
    {
        "pedestrian": 5.0,
        "track": 3.0,
        "path": 2.0,
        "footway": 2.0,
        "cycleway": 2.0,
        "bridleway": 2.0,
    }
)

#: Channel width w [m] per ``waterway`` line type; a waterway line is buffered by w / 2.
WATERWAY_WIDTH_M: Mapping[str, float] = MappingProxyType(
    {"river": 15.0, "canal": 10.0, "stream": 3.0, "ditch": 1.5, "drain": 1.5}
)

#: Crown width [m] of a ``natural=tree_row`` line.
TREE_ROW_WIDTH_M = 6.0

#: Margin [m] added around the grid's lat/lon bbox when cropping a file.
CROP_MARGIN_M = 100.0

#: Grids with more cells than this draw an :class:`OsmDataWarning` (400 km^2 at 10 m).
LARGE_GRID_CELLS = 4_000_000
#: Grids with more cells than this are refused (6,400 km^2 at 10 m).
MAX_GRID_CELLS = 64_000_000

_AREA_HIGHWAYS = frozenset({"services", "rest_area"})
_WIDTH_RE = re.compile(r"^\s*(\d+(?:[.,]\d+)?)\s*(?:m|meters?|metres?)?\s*$")
_MIN_WIDTH_M, _MAX_WIDTH_M = 1.0, 50.0
_M_PER_DEG_LAT = 111_320.0
_COVERAGE_SLACK = 0.02  # share of the asked area that may lie outside the file unwarned


class OsmDataWarning(UserWarning):
    """OSM data was usable but not clean: skipped ways/relations, partial coverage, size."""


class _Layer(IntEnum):
    """Rasterization layers; a higher value is drawn later and wins."""

    GRASSLAND = 1
    FARMLAND = 2
    WOODLAND = 3
    FOREST = 4
    WETLAND = 5
    WATERWAY = 6
    CROSSING = 7  # non-road ways: the land back where they cross a waterway line
    ROAD = 8
    WATER = 9
    BRIDGE = 10
    FOOTBRIDGE = 11  # non-road bridges: the land back where they cross water
    BUILDING = 12


#: The layers that draw no class of their own: their water cells take back the land class.
_LAND_LAYERS = frozenset({_Layer.CROSSING, _Layer.FOOTBRIDGE})

_LAYER_CLASS: Mapping[_Layer, TerrainClass] = MappingProxyType(
    {
        _Layer.GRASSLAND: TerrainClass.GRASSLAND,
        _Layer.FARMLAND: TerrainClass.FARMLAND,
        _Layer.WOODLAND: TerrainClass.WOODLAND,
        _Layer.FOREST: TerrainClass.FOREST,
        _Layer.WETLAND: TerrainClass.WETLAND,
        _Layer.WATERWAY: TerrainClass.WATER,
        _Layer.ROAD: TerrainClass.ROAD,
        _Layer.WATER: TerrainClass.WATER,
        _Layer.BRIDGE: TerrainClass.ROAD,
        _Layer.BUILDING: TerrainClass.BUILDING,
    }
)

# (key, value) -> layer for area features; value None matches any value but "no".
_AREA_RULES: Mapping[tuple[str, str | None], _Layer] = MappingProxyType(
    {
        **{("natural", v): _Layer.WATER for v in ("water",)},
        ("water", None): _Layer.WATER,
        **{("landuse", v): _Layer.WATER for v in ("reservoir", "basin")},
        **{("waterway", v): _Layer.WATER for v in ("riverbank", "dock")},
        ("leisure", "swimming_pool"): _Layer.WATER,
        ("natural", "wetland"): _Layer.WETLAND,
        ("wetland", None): _Layer.WETLAND,
        ("landuse", "forest"): _Layer.FOREST,
        ("natural", "wood"): _Layer.FOREST,
        **{("natural", v): _Layer.WOODLAND for v in ("scrub", "shrubbery")},
        **{
            ("landuse", v): _Layer.FARMLAND
            for v in (
                "farmland",
                "farmyard",
                "farm",
                "orchard",
                "vineyard",
                "allotments",
                "greenhouse_horticulture",
                "plant_nursery",
                "animal_keeping",
            )
        },
        **{
            ("landuse", v): _Layer.GRASSLAND
            for v in ("grass", "meadow", "village_green", "recreation_ground", "greenfield")
        },
        **{
            ("natural", v): _Layer.GRASSLAND
            for v in (
                "grassland",
                "heath",
                "fell",
                "scree",
                "bare_rock",
                "shingle",
                "sand",
                "beach",
                "rock",
                "stone",
            )
        },
        **{
            ("leisure", v): _Layer.GRASSLAND
            for v in ("park", "garden", "golf_course", "common", "pitch", "dog_park")
        },
    }
)


@dataclass(frozen=True)
class _Rule:
    """What one feature contributes: a layer, drawn as an area or as a buffered line."""

    layer: _Layer
    width_m: float = 0.0  # line width; 0 for areas

    @property
    def is_line(self) -> bool:
        return self.width_m > 0.0


# ---- tag mapping --------------------------------------------------------------------------
def _tag(tags: Mapping[str, Any], key: str) -> str | None:
    value = tags.get(key)
    return value if isinstance(value, str) and value else None


def _is_yes(value: str | None) -> bool:
    return value is not None and value != "no"


def _width_m(tags: Mapping[str, Any], default_m: float) -> float:
    """The ``width=*`` tag in metres when it is a plain number, else ``default_m``."""
    raw = _tag(tags, "width")
    if raw is not None and (m := _WIDTH_RE.match(raw)) is not None:
        value = float(m.group(1).replace(",", "."))
        if value > 0:
            return min(max(value, _MIN_WIDTH_M), _MAX_WIDTH_M)
    return default_m


def _is_underground(tags: Mapping[str, Any]) -> bool:
    tunnel = _tag(tags, "tunnel")
    return tunnel is not None and tunnel not in ("no", "building_passage")


def _area_layer(tags: Mapping[str, Any]) -> _Layer | None:
    """Highest land-cover layer an area's tags match, or ``None``."""
    best: _Layer | None = None
    for key in ("natural", "water", "landuse", "waterway", "wetland", "leisure"):
        value = _tag(tags, key)
        if value is None or value == "no":
            continue
        layer = _AREA_RULES.get((key, value), _AREA_RULES.get((key, None)))
        if layer is not None and (best is None or layer > best):
            best = layer
    return best


def _classify(tags: Mapping[str, Any], geom_type: str, *, closed: bool = False) -> _Rule | None:
    """The rule for one feature from its OSM tags, shapely geometry type and closedness."""
    # make_valid can turn a broken polygon into a collection; its polygons are used
    is_area = geom_type in ("Polygon", "MultiPolygon", "GeometryCollection")
    is_line = geom_type in ("LineString", "MultiLineString", "LinearRing")
    if not (is_area or is_line):
        return None  # points (natural=tree, ...) and empty geometries
    highway = _tag(tags, "highway")
    road_width = HIGHWAY_WIDTH_M.get(highway or "")
    path_width = PATH_WIDTH_M.get(highway or "")
    if highway is not None and _is_underground(tags):
        road_width = path_width = None
    bridge = _is_yes(_tag(tags, "bridge"))
    road_layer = _Layer.BRIDGE if bridge else _Layer.ROAD
    path_layer = _Layer.FOOTBRIDGE if bridge else _Layer.CROSSING
    if is_area:
        if _is_yes(_tag(tags, "building")):
            return _Rule(_Layer.BUILDING)
        if road_width is not None or highway in _AREA_HIGHWAYS:
            if highway in _AREA_HIGHWAYS or _tag(tags, "area") == "yes":
                return _Rule(road_layer)
        layer = _area_layer(tags)
        if layer is not None:
            return _Rule(layer)
        if road_width is not None:  # a closed road that osmnx made a polygon: draw its ring
            return _Rule(road_layer, _width_m(tags, road_width))
        if path_width is not None and _tag(tags, "area") != "yes":  # a closed path: its ring
            return _Rule(path_layer, _width_m(tags, path_width))
        return None
    if road_width is not None:
        return _Rule(road_layer, _width_m(tags, road_width))
    if path_width is not None:
        return _Rule(path_layer, _width_m(tags, path_width))
    water_width = WATERWAY_WIDTH_M.get(_tag(tags, "waterway") or "")
    if water_width is not None and not _is_underground(tags):
        return _Rule(_Layer.WATERWAY, _width_m(tags, water_width))
    if _tag(tags, "natural") == "tree_row":
        return _Rule(_Layer.WOODLAND, TREE_ROW_WIDTH_M)
    if closed and _tag(tags, "area") != "no":
        # a ring whose only area tag osmnx does not treat as a polygon (water=*, wetland=*)
        return None if (layer := _area_layer(tags)) is None else _Rule(layer)
    return None


# ---- rasterization ------------------------------------------------------------------------
def _flatten(geoms: NDArray[np.object_], keep: frozenset[str]) -> NDArray[np.object_]:
    """Single parts of ``geoms`` (multi-geometries and collections opened) of the kept types."""
    parts = shapely.get_parts(geoms)
    while True:
        types = shapely.get_type_id(parts)
        multi = types >= 4  # Multi* and GeometryCollection
        if not multi.any():
            break
        parts = np.concatenate([parts[~multi], shapely.get_parts(parts[multi])])
    kinds = np.array([g.geom_type for g in parts], dtype=object)
    mask = np.isin(kinds, list(keep)) & ~shapely.is_empty(parts)
    return np.asarray(parts[mask], dtype=object)


_POLYGONAL = frozenset({"Polygon"})
_LINEAR = frozenset({"LineString", "LinearRing"})


def _burn(
    shape: tuple[int, int], transform: Affine, geoms: Iterable[Any], *, all_touched: bool
) -> NDArray[np.bool_]:
    shapes = [(g, 1) for g in geoms]
    if not shapes:
        return np.zeros(shape, dtype=np.bool_)
    out = rasterize(
        shapes,
        out_shape=shape,
        transform=transform,
        fill=0,
        all_touched=all_touched,
        dtype="uint8",
    )
    return np.asarray(out, dtype=np.bool_)


def rasterize_features(grid: Grid, features: gpd.GeoDataFrame) -> NDArray[np.uint8]:
    """Rasterize OSM features onto ``grid`` as :class:`TerrainClass` codes.

    Parameters
    ----------
    grid : Grid
        Target raster; features are projected to ``grid.crs`` and burnt at its cell size.
    features : geopandas.GeoDataFrame
        One row per OSM feature, as osmnx returns them: a ``geometry`` column with a CRS set
        (any CRS) and one column per OSM tag key (missing tags as NaN/None). Tags that are
        not in the mapping (see the module docstring) and point geometries are ignored.

    Returns
    -------
    numpy.ndarray of uint8, shape ``grid.shape``
        Class codes; :attr:`TerrainClass.UNKNOWN` where no mapped feature lies.

    Raises
    ------
    ValidationError
        If ``features`` has no geometry column or no CRS.
    """
    classes = np.full(grid.shape, int(TerrainClass.UNKNOWN), dtype=np.uint8)
    if len(features) == 0:
        return classes
    if not isinstance(features, gpd.GeoDataFrame) or features.crs is None:
        raise ValidationError("features must be a GeoDataFrame with a CRS")

    tag_cols = [c for c in (*OSM_TAG_KEYS, *sorted(_EXTRA_TAG_KEYS)) if c in features.columns]
    records: list[dict[str, Any]] = features[tag_cols].to_dict("records")
    geom_types = features.geometry.geom_type.to_numpy()
    closed = shapely.is_closed(features.geometry.to_numpy())
    rules = [
        _classify(tags, str(gt), closed=bool(c)) if isinstance(gt, str) else None
        for tags, gt, c in zip(records, geom_types, closed, strict=True)
    ]
    picked = np.array([r is not None for r in rules], dtype=np.bool_)
    if not picked.any():
        return classes
    kept_rules = [r for r in rules if r is not None]
    projected = features.geometry[picked].to_crs(grid.crs).to_numpy()
    layers = np.array([int(r.layer) for r in kept_rules])
    widths = np.array([r.width_m for r in kept_rules], dtype=np.float64)
    rings = (widths == 0.0) & np.isin(shapely.get_type_id(projected), (1, 2))
    for i in np.flatnonzero(rings):  # area rules on closed lines: fill the ring
        coords = shapely.get_coordinates(projected[i])
        if len(coords) >= 4:
            projected[i] = shapely.make_valid(shapely.Polygon(coords))

    x0, y0, x1, y1 = grid.bounds_xy
    pad = _MAX_WIDTH_M + 2.0 * grid.cell_size_m
    projected = shapely.clip_by_rect(projected, x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    transform = Affine(
        grid.cell_size_m, 0.0, grid.origin_x_m, 0.0, -grid.cell_size_m, grid.origin_y_m
    )

    water = int(TerrainClass.WATER)
    land: NDArray[np.uint8] | None = None  # the classes before any water: the land layers'
    for layer in _Layer:
        if land is None and layer >= _Layer.WATERWAY:
            land = classes.copy()
        sel = layers == int(layer)
        if not sel.any():
            continue
        geoms = projected[sel]
        line_sel = widths[sel] > 0.0
        areas = _flatten(geoms[~line_sel], _POLYGONAL)
        mask = _burn(grid.shape, transform, areas, all_touched=False)
        if line_sel.any():
            line_geoms = geoms[line_sel]
            # a polygon here is a closed road osmnx made an area: use its outline
            poly = np.isin(shapely.get_type_id(line_geoms), (3, 6))
            line_geoms[poly] = shapely.boundary(line_geoms[poly])
            parts, index = shapely.get_parts(line_geoms, return_index=True)
            part_widths = widths[sel][line_sel][index]
            ok = np.isin(shapely.get_type_id(parts), (1, 2)) & ~shapely.is_empty(parts)
            parts, part_widths = parts[ok], part_widths[ok]
            outlines = shapely.buffer(parts, part_widths / 2.0, quad_segs=4)
            mask |= _burn(grid.shape, transform, _flatten(outlines, _POLYGONAL), all_touched=False)
            mask |= _burn(grid.shape, transform, parts, all_touched=True)
        if layer in _LAND_LAYERS:  # a non-road way: never a class of its own
            assert land is not None
            mask &= classes == water
            classes[mask] = land[mask]
        else:
            classes[mask] = int(_LAYER_CLASS[layer])
    return classes


# ---- file reading -------------------------------------------------------------------------
_Bbox = tuple[float, float, float, float]  # (south, west, north, east) [deg]


def _validate_bbox(bbox: Any) -> _Bbox:
    try:
        south, west, north, east = (float(v) for v in bbox)
    except (TypeError, ValueError):
        raise ValidationError(
            f"bbox must be four numbers (south, west, north, east) in degrees, got {bbox!r}"
        ) from None
    if not all(math.isfinite(v) for v in (south, west, north, east)):
        raise ValidationError(f"bbox must be finite, got {bbox!r}")
    if not (-90.0 <= south < north <= 90.0):
        raise ValidationError(
            f"bbox needs -90 <= south < north <= 90 (order: south, west, north, east), "
            f"got south={south}, north={north}"
        )
    if not (-180.0 <= west < east <= 180.0):
        raise ValidationError(
            f"bbox needs -180 <= west < east <= 180 (order: south, west, north, east), "
            f"got west={west}, east={east}"
        )
    return south, west, north, east


def _validate_cell_size(cell_size_m: Any) -> float:
    if (
        isinstance(cell_size_m, bool)
        or not isinstance(cell_size_m, (int, float))
        or not math.isfinite(cell_size_m)
        or cell_size_m <= 0
    ):
        raise ValidationError(f"cell_size_m must be a positive number, got {cell_size_m!r}")
    return float(cell_size_m)


def _grid_from_bbox(bbox: _Bbox, cell_size_m: float, source: str) -> Grid:
    south, west, north, east = bbox
    try:
        return Grid.from_bbox(
            south=south, west=west, north=north, east=east, cell_size_m=cell_size_m
        )
    except GridError as exc:
        raise TerrainFileError(source, f"cannot make a grid for bbox {bbox}: {exc}") from exc


def _check_grid_size(grid: Grid, source: str, warn: Callable[[str], None]) -> None:
    cells = grid.rows * grid.cols
    area_km2 = grid.width_m * grid.height_m / 1e6
    if cells > MAX_GRID_CELLS:
        raise TerrainFileError(
            source,
            f"the area is {area_km2:,.0f} km^2, {cells:,} cells at {grid.cell_size_m:g} m, "
            f"over the limit of {MAX_GRID_CELLS:,} cells; pass a smaller bbox or a larger "
            f"cell_size_m",
        )
    if cells > LARGE_GRID_CELLS:
        warn(
            f"{source}: large area {area_km2:,.0f} km^2 ({cells:,} cells at "
            f"{grid.cell_size_m:g} m); loading takes a while and needs ~{cells * 10 / 1e6:,.0f} "
            f"MB of memory"
        )


def _expand(bbox: _Bbox, margin_m: float) -> _Bbox:
    south, west, north, east = bbox
    dlat = margin_m / _M_PER_DEG_LAT
    coslat = max(math.cos(math.radians(max(abs(south), abs(north)))), 1e-6)
    dlon = margin_m / (_M_PER_DEG_LAT * coslat)
    return (
        max(south - dlat, -90.0),
        max(west - dlon, -180.0),
        min(north + dlat, 90.0),
        min(east + dlon, 180.0),
    )


def _intersects(a: _Bbox, b: _Bbox) -> bool:
    return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]


def _overlap_fraction(inner: _Bbox, outer: _Bbox) -> float:
    """Share of ``inner``'s degree area that lies inside ``outer``."""
    dlat = min(inner[2], outer[2]) - max(inner[0], outer[0])
    dlon = min(inner[3], outer[3]) - max(inner[1], outer[1])
    if dlat <= 0 or dlon <= 0:
        return 0.0
    return (dlat * dlon) / ((inner[2] - inner[0]) * (inner[3] - inner[1]))


def _describe_bytes(head: bytes) -> str:
    if not head:
        return "the file is empty"
    if head.startswith(b"\x89PNG"):
        return "it is a PNG image"
    if head.startswith(b"%PDF"):
        return "it is a PDF document"
    if head.startswith(b"PK\x03\x04"):
        return "it is a ZIP archive"
    return f"it starts with {head[:16]!r}"


def _looks_like_osm_xml(head: bytes) -> bool:
    text = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    return (text.startswith(b"<?xml") or text.startswith(b"<osm")) and b"<osm" in text


def _sniff_format(path: Path, source: str) -> str:
    """The osmium format string of an OSM file, from its first bytes."""
    try:
        with path.open("rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise TerrainFileError(source, f"cannot read the file: {exc}") from exc
    opener: Callable[[Path], Any] | None = None
    fmt = ""
    if head.startswith(b"\x1f\x8b"):
        opener, fmt = gzip.open, "osm.gz"
    elif head.startswith(b"BZh"):
        opener, fmt = bz2.open, "osm.bz2"
    if opener is not None:
        try:
            with opener(path) as fh:
                inner = fh.read(4096)
        except (OSError, EOFError, ValueError, zlib.error) as exc:  # zlib: a broken deflate stream
            raise TerrainFileError(
                source, f"not a readable {fmt} file (broken or truncated {fmt[4:]} data: {exc})"
            ) from exc
        if not _looks_like_osm_xml(inner):
            raise TerrainFileError(
                source, f"not an OSM file: {fmt[4:]}-compressed, but {_describe_bytes(inner)}"
            )
        return fmt
    if len(head) >= 16 and head[4] == 0x0A and b"OSMHeader" in head[4:20]:
        return "pbf"
    if _looks_like_osm_xml(head):
        return "osm"
    raise TerrainFileError(
        source,
        f"not an OSM file (expected OSM XML, .osm.gz, .osm.bz2 or .osm.pbf; "
        f"{_describe_bytes(head)})",
    )


def _osmium_error(source: str, exc: Exception) -> TerrainFileError:
    return TerrainFileError(source, f"cannot read OSM data (broken or truncated file?): {exc}")


def _header_bbox(osm_file: osmium.io.File, source: str) -> _Bbox | None:
    try:
        with osmium.io.Reader(osm_file, osmium.osm.NOTHING) as reader:
            box = reader.header().box()
    except Exception as exc:  # osmium raises RuntimeError for any broken input
        raise _osmium_error(source, exc) from exc
    if not box.valid():
        return None
    bl, tr = box.bottom_left, box.top_right
    if not (bl.lat < tr.lat and bl.lon < tr.lon):
        return None
    return (bl.lat, bl.lon, tr.lat, tr.lon)


def _node_bbox(osm_file: osmium.io.File, source: str) -> _Bbox | None:
    south = west = math.inf
    north = east = -math.inf
    try:
        for node in osmium.FileProcessor(osm_file, osmium.osm.NODE):
            if not isinstance(node, osmium.osm.Node):
                continue
            loc = node.location
            if loc.valid():
                lat, lon = loc.lat, loc.lon
                south, north = min(south, lat), max(north, lat)
                west, east = min(west, lon), max(east, lon)
    except Exception as exc:
        raise _osmium_error(source, exc) from exc
    if not (south < north and west < east):
        return None
    return (south, west, north, east)


def _has_key(tags: osmium.osm.TagList) -> bool:
    return any(key in tags for key in OSM_TAG_KEYS)


def _kept_tags(tags: osmium.osm.TagList) -> dict[str, str]:
    return {t.k: t.v for t in tags if t.k in _EXTRA_TAG_KEYS or t.k in OSM_TAG_KEYS}


@dataclass
class _CropStats:
    ways: int = 0
    relations: int = 0
    broken_ways: int = 0
    broken_relations: int = 0
    missing_node_refs: int = 0
    example_ways: list[int] = field(default_factory=list)


def _crop_to_xml(osm_file: osmium.io.File, crop: _Bbox, out: Path) -> _CropStats:
    """Write the ways/relations of interest meeting ``crop``, and their nodes, as OSM XML."""
    stats = _CropStats()
    # pass 1: multipolygon relations with mapped tags, and their member ways
    candidates: dict[int, list[int]] = {}
    member_ways: set[int] = set()
    for rel in osmium.FileProcessor(osm_file, osmium.osm.RELATION):
        if not isinstance(rel, osmium.osm.Relation):
            continue
        if rel.tags.get("type") != "multipolygon" or not _has_key(rel.tags):
            continue
        way_refs = [m.ref for m in rel.members if m.type == "w"]
        if way_refs:
            candidates[rel.id] = way_refs
            member_ways.update(way_refs)

    # pass 2: ways, with node locations: completeness and envelope
    tracker = osmium.IdTracker()
    member_info: dict[int, tuple[_Bbox, list[int]] | None] = {}  # None: incomplete
    processor = (
        osmium.FileProcessor(osm_file, osmium.osm.NODE | osmium.osm.WAY)
        .with_locations()
        .with_filter(osmium.filter.EntityFilter(osmium.osm.WAY))
    )
    for way in processor:
        if not isinstance(way, osmium.osm.Way):
            continue
        relevant = _has_key(way.tags)
        member = way.id in member_ways
        if not (relevant or member):
            continue
        lats: list[float] = []
        lons: list[float] = []
        refs: list[int] = []
        missing = 0
        for nd in way.nodes:
            refs.append(nd.ref)
            loc = nd.location
            if loc.valid():
                lats.append(loc.lat)
                lons.append(loc.lon)
            else:
                missing += 1
        env = (min(lats), min(lons), max(lats), max(lons)) if lats else None
        if missing or len(refs) < 2 or env is None:
            if member:
                member_info[way.id] = None
            if relevant and (env is None or _intersects(env, crop)):
                stats.broken_ways += 1
                stats.missing_node_refs += missing
                if len(stats.example_ways) < 3:
                    stats.example_ways.append(way.id)
            continue
        if member:
            member_info[way.id] = (env, refs)
        if relevant and _intersects(env, crop):
            tracker.add_way(way.id)
            tracker.add_references(way)
            stats.ways += 1

    for rel_id, way_refs in candidates.items():
        infos = [member_info.get(r) for r in way_refs]
        present = [i for i in infos if i is not None]
        if len(present) < len(infos):
            if any(_intersects(env, crop) for env, _ in present):
                stats.broken_relations += 1
            continue
        env = (
            min(e[0] for e, _ in present),
            min(e[1] for e, _ in present),
            max(e[2] for e, _ in present),
            max(e[3] for e, _ in present),
        )
        if not _intersects(env, crop):
            continue
        tracker.add_relation(rel_id)
        stats.relations += 1
        for way_id, (_, node_refs) in zip(way_refs, present, strict=True):
            tracker.add_way(way_id)
            for node_id in node_refs:
                tracker.add_node(node_id)

    # pass 3: write the tracked objects (nodes without tags) in file order
    with osmium.SimpleWriter(str(out)) as writer:
        for obj in osmium.FileProcessor(osm_file).with_filter(tracker.id_filter()):
            if isinstance(obj, osmium.osm.Node):
                writer.add_node(obj.replace(tags={}) if len(obj.tags) else obj)
            elif isinstance(obj, osmium.osm.Way):
                writer.add_way(obj.replace(tags=_kept_tags(obj.tags)))
            elif isinstance(obj, osmium.osm.Relation):
                writer.add_relation(obj.replace(tags=_kept_tags(obj.tags)))
    return stats


def _features_from_xml(xml: Path, source: str) -> gpd.GeoDataFrame:
    tags: dict[str, bool | str | list[str]] = dict.fromkeys(OSM_TAG_KEYS, True)
    try:
        return osmnx.features_from_xml(xml, tags=tags)
    except InsufficientResponseError as exc:
        raise TerrainFileError(source, "no mapped OSM features in the area") from exc
    except Exception as exc:  # osmnx/lxml/shapely errors on odd data
        raise TerrainFileError(source, f"osmnx could not build features: {exc!r}") from exc


def _default_warn(message: str) -> None:
    warnings.warn(message, OsmDataWarning, stacklevel=3)


def _fmt_bbox(bbox: _Bbox) -> str:
    return "(south={:.5f}, west={:.5f}, north={:.5f}, east={:.5f})".format(*bbox)


def _finish(grid: Grid, features: gpd.GeoDataFrame, source: str, label: str) -> TerrainMap:
    classes = rasterize_features(grid, features)
    if not np.any(classes == int(TerrainClass.ROAD)):
        raise TerrainFileError(
            source,
            f"no roads in the area {_fmt_bbox(grid.bbox_latlon())}: a UGV mission needs at "
            f"least one road way (highway=motorway .. residential, service, unclassified, "
            f"living_street; tracks and paths are not road)",
        )
    return TerrainMap(grid, classes, source=label, attribution=OSM_ATTRIBUTION)


def load_osm_file(
    path: str | os.PathLike[str],
    *,
    grid: Grid | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    cell_size_m: float = 10.0,
    on_warning: Callable[[str], None] | None = None,
) -> TerrainMap:
    """Load an OpenStreetMap extract as a terrain map.

    Parameters
    ----------
    path : str or os.PathLike
        OSM XML (``.osm``), gzip/bzip2-compressed XML or PBF; the format is read from the
        file's first bytes, not its suffix.
    grid : Grid, optional
        Raster to fill. Exclusive with ``bbox``.
    bbox : (south, west, north, east), optional
        Mission area in WGS84 degrees; the grid is the smallest UTM grid covering it.
        With neither ``grid`` nor ``bbox`` the grid covers the file's header bbox (or its
        node bbox when the header has none).
    cell_size_m : float
        Cell edge [m] of the grid made from ``bbox`` or the file; ignored with ``grid``.
    on_warning : callable, optional
        Receives one message per data problem that was worked around (ways referencing
        missing nodes, relations with missing members, area partly outside the file, very
        large grid). Default: :func:`warnings.warn` with :class:`OsmDataWarning`.

    Returns
    -------
    TerrainMap
        Classes per the module's tag mapping; ``attribution`` is :data:`OSM_ATTRIBUTION`.

    Raises
    ------
    ValidationError
        Both ``grid`` and ``bbox`` given, or a malformed ``bbox``/``cell_size_m``.
    TerrainFileError
        Missing/unreadable file, not OSM data, broken or truncated data, area outside the
        data, no mapped features or no roads in the area. The message names the file.
    """
    grid, features = load_osm_features(
        path, grid=grid, bbox=bbox, cell_size_m=cell_size_m, on_warning=on_warning
    )
    source = os.fspath(path)
    return _finish(grid, features, source, f"OpenStreetMap file {Path(source).name}")


def load_osm_features(
    path: str | os.PathLike[str],
    *,
    grid: Grid | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    cell_size_m: float = 10.0,
    on_warning: Callable[[str], None] | None = None,
) -> tuple[Grid, gpd.GeoDataFrame]:
    """The grid and the OSM features :func:`load_osm_file` rasterizes (same arguments and
    errors, but for "no roads"): one row per kept way or relation, as osmnx returns them, for
    :func:`rasterize_features` or for a look at the raw tags."""
    source = os.fspath(path)
    if not isinstance(source, str):
        raise ValidationError(f"path must be a str path, got {path!r}")
    warn = on_warning if on_warning is not None else _default_warn
    if grid is not None and bbox is not None:
        raise ValidationError("give grid or bbox, not both")
    cell = _validate_cell_size(cell_size_m)
    area = _validate_bbox(bbox) if bbox is not None else None
    file_path = Path(source)
    if not file_path.exists():
        raise TerrainFileError(source, "no such file")
    if not file_path.is_file():
        raise TerrainFileError(source, "not a regular file")
    osm_file = osmium.io.File(source, _sniff_format(file_path, source))
    data_box = _header_bbox(osm_file, source)

    requested = grid.bbox_latlon() if grid is not None else area
    if grid is None:
        if area is None:
            area = data_box or _node_bbox(osm_file, source)
            if area is None:
                raise TerrainFileError(source, "the file holds no located nodes")
        grid = _grid_from_bbox(area, cell, source)
    _check_grid_size(grid, source, warn)
    mission = grid.bbox_latlon()
    if data_box is not None and requested is not None:
        covered = _overlap_fraction(requested, data_box)
        if covered == 0.0:
            raise TerrainFileError(
                source,
                f"the area {_fmt_bbox(requested)} lies outside the file's data "
                f"{_fmt_bbox(data_box)}",
            )
        if covered < 1.0 - _COVERAGE_SLACK:
            warn(
                f"{source}: {100 * (1 - covered):.0f}% of the area {_fmt_bbox(requested)} "
                f"lies outside the file's data {_fmt_bbox(data_box)}; those cells stay "
                f"unknown unless features reach into them"
            )

    with tempfile.TemporaryDirectory(prefix="outrider-osm-") as tmp:
        xml = Path(tmp) / "crop.osm"
        try:
            stats = _crop_to_xml(osm_file, _expand(mission, CROP_MARGIN_M), xml)
        except Exception as exc:  # osmium raises RuntimeError for any broken input
            raise _osmium_error(source, exc) from exc
        if stats.broken_ways:
            warn(
                f"{source}: skipped {stats.broken_ways} way(s) that reference "
                f"{stats.missing_node_refs} node(s) missing from the file (clipped extract; "
                f"e.g. way {', '.join(map(str, stats.example_ways))})"
            )
        if stats.broken_relations:
            warn(
                f"{source}: skipped {stats.broken_relations} multipolygon relation(s) whose "
                f"member ways are missing from the file or incomplete"
            )
        if stats.ways + stats.relations == 0:
            # a file without a header bbox: say so when its data lies elsewhere
            nodes = _node_bbox(osm_file, source) if data_box is None else None
            where = ""
            if nodes is not None and not _intersects(nodes, mission):
                where = f", which lies outside the file's data (its nodes span {_fmt_bbox(nodes)})"
            raise TerrainFileError(
                source, f"no mapped OSM features in the area {_fmt_bbox(mission)}{where}"
            )
        features = _features_from_xml(xml, source)
    return grid, features


def fetch_osm(
    *,
    bbox: tuple[float, float, float, float] | None = None,
    place: str | None = None,
    cell_size_m: float = 10.0,
) -> TerrainMap:
    """Download OpenStreetMap data from the Overpass API (via osmnx) as a terrain map.

    Needs network access; osmnx's settings (endpoint, cache folder ``./cache``, timeout)
    apply.

    Parameters
    ----------
    bbox : (south, west, north, east), optional
        Mission area in WGS84 degrees. Exactly one of ``bbox`` and ``place`` is required.
    place : str, optional
        A place name that Nominatim geocodes to a polygon (``"Vaduz, Liechtenstein"``); the
        grid covers the polygon's bbox.
    cell_size_m : float
        Cell edge of the grid [m].

    Returns
    -------
    TerrainMap
        Same tag mapping and rasterization as :func:`load_osm_file`.

    Raises
    ------
    ValidationError
        Neither or both of ``bbox``/``place``, malformed ``bbox``, empty ``place``.
    TerrainFileError
        Network or server failure, unknown place, no features or no roads; the message
        names the query.
    """
    if (bbox is None) == (place is None):
        raise ValidationError("give exactly one of bbox or place")
    cell = _validate_cell_size(cell_size_m)
    if bbox is not None:
        area = _validate_bbox(bbox)
        source = f"OpenStreetMap query bbox={_fmt_bbox(area)}"
        polygon = None
    else:
        if not isinstance(place, str) or not place.strip():
            raise ValidationError(f"place must be a non-empty string, got {place!r}")
        source = f"OpenStreetMap query place={place.strip()!r}"
        polygon = _geocode(place.strip(), source)
        west, south, east, north = (float(v) for v in polygon.bounds)
        area = (south, west, north, east)
    grid = _grid_from_bbox(area, cell, source)
    _check_grid_size(grid, source, _default_warn)
    features = _download(grid.bbox_latlon() if polygon is None else None, polygon, source)
    return _finish(grid, features, source, source)


def _geocode(place: str, source: str) -> Any:
    try:
        gdf = osmnx.geocode_to_gdf(place)
    except Exception as exc:  # network, HTTP status, nothing found
        raise TerrainFileError(source, f"geocoding failed: {exc}") from exc
    geom = gdf.geometry.union_all()
    if geom.is_empty or geom.geom_type not in ("Polygon", "MultiPolygon"):
        raise TerrainFileError(source, "the place did not geocode to an area")
    return geom


def _download(area: _Bbox | None, polygon: Any, source: str) -> gpd.GeoDataFrame:
    tags: dict[str, bool | str | list[str]] = dict.fromkeys(OSM_TAG_KEYS, True)
    try:
        if area is not None:
            south, west, north, east = area
            return osmnx.features_from_bbox((west, south, east, north), tags=tags)
        return osmnx.features_from_polygon(polygon, tags=tags)
    except InsufficientResponseError as exc:
        raise TerrainFileError(source, "no mapped OSM features in the area") from exc
    except Exception as exc:  # network, HTTP status, Overpass errors
        raise TerrainFileError(source, f"download failed: {exc!r}") from exc
