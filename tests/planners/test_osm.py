"""OpenStreetMap terrain: tag mapping, rasterization, file reading and real extracts."""

from __future__ import annotations

import bz2
import gzip
import os
import re
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import geopandas as gpd
import numpy as np
import osmium
import osmnx
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from rasterio.features import rasterize
from rasterio.transform import Affine
from scipy import ndimage
from shapely.geometry import GeometryCollection, LineString, Point, box

import planners.osm as osm
from gcs.clock import WallClock
from planners.errors import TerrainFileError, ValidationError
from planners.grid import Grid
from planners.osm import (
    OSM_ATTRIBUTION,
    OsmDataWarning,
    fetch_osm,
    load_osm_file,
    rasterize_features,
)
from planners.terrain import TerrainClass, TerrainMap

T = TerrainClass

# At 9 deg E (the central meridian of UTM zone 32) grid axes line up with lat/lon.
LAT0, LON0 = 47.0, 9.0


# ---- hand-written OSM XML ------------------------------------------------------------------
class OsmBuilder:
    """Writes small OSM XML files; coordinates are cell corners ``(row, col)`` of a grid."""

    def __init__(self, grid: Grid) -> None:
        self.grid = grid
        self._next_id = 0
        self.nodes: list[str] = []
        self.ways: list[str] = []
        self.relations: list[str] = []

    def _id(self) -> int:
        self._next_id += 1
        return self._next_id

    @staticmethod
    def _tags(tags: dict[str, str] | None) -> str:
        return "".join(f'<tag k="{k}" v="{v}"/>' for k, v in (tags or {}).items())

    def node(self, row: float, col: float, tags: dict[str, str] | None = None) -> int:
        x = self.grid.origin_x_m + col * self.grid.cell_size_m
        y = self.grid.origin_y_m - row * self.grid.cell_size_m
        lat, lon = self.grid.world_to_latlon(x, y)
        nid = self._id()
        self.nodes.append(
            f'<node id="{nid}" version="1" lat="{float(lat):.9f}" lon="{float(lon):.9f}">'
            f"{self._tags(tags)}</node>"
        )
        return nid

    def way(
        self,
        points: Sequence[tuple[float, float]],
        tags: dict[str, str] | None = None,
        *,
        closed: bool = False,
        extra_refs: Sequence[int] = (),
    ) -> int:
        refs = [self.node(r, c) for r, c in points]
        if closed:
            refs.append(refs[0])
        return self.way_of_nodes([*refs, *extra_refs], tags)

    def way_of_nodes(self, refs: Sequence[int], tags: dict[str, str] | None = None) -> int:
        wid = self._id()
        nds = "".join(f'<nd ref="{n}"/>' for n in refs)
        self.ways.append(f'<way id="{wid}" version="1">{nds}{self._tags(tags)}</way>')
        return wid

    def rect(self, r0: float, c0: float, r1: float, c1: float, tags: dict[str, str]) -> int:
        """Closed way around rows ``r0..r1`` and columns ``c0..c1`` (cell corners)."""
        return self.way([(r0, c0), (r0, c1), (r1, c1), (r1, c0)], tags, closed=True)

    def relation(self, members: Sequence[tuple[str, int, str]], tags: dict[str, str]) -> int:
        rid = self._id()
        mem = "".join(f'<member type="{t}" ref="{ref}" role="{role}"/>' for t, ref, role in members)
        self.relations.append(
            f'<relation id="{rid}" version="1">{mem}{self._tags(tags)}</relation>'
        )
        return rid

    def road(self, row: float = 38.5, **tags: str) -> int:
        """A horizontal road across the grid (default: residential along row 38's centre)."""
        return self.way(
            [(row, 0.0), (row, float(self.grid.cols))], {"highway": "residential", **tags}
        )

    def xml(self, *, bounds: tuple[float, float, float, float] | None = None) -> str:
        head = ""
        if bounds is not None:
            s, w, n, e = bounds
            head = f'<bounds minlat="{s}" minlon="{w}" maxlat="{n}" maxlon="{e}"/>'
        body = "\n".join([*self.nodes, *self.ways, *self.relations])
        return (
            '<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="test">\n'
            f"{head}\n{body}\n</osm>\n"
        )

    def write(self, path: Path, **kw: Any) -> Path:
        path.write_text(self.xml(**kw), encoding="utf-8")
        return path


@pytest.fixture
def grid() -> Grid:
    return Grid.centered_on(LAT0, LON0, size_m=400.0, cell_size_m=10.0)  # 40 x 40 cells


@pytest.fixture
def builder(grid: Grid) -> OsmBuilder:
    return OsmBuilder(grid)


def load(path: Path, grid: Grid, **kw: Any) -> NDArray[np.uint8]:
    return load_osm_file(path, grid=grid, **kw).classes


# ---- tag mapping and precedence ------------------------------------------------------------
def test_forest_square_fills_exactly_its_cells(
    tmp_path: Path, grid: Grid, builder: OsmBuilder
) -> None:
    builder.rect(5, 5, 15, 15, {"landuse": "forest"})
    builder.road()
    tm = load_osm_file(builder.write(tmp_path / "forest.osm"), grid=grid)
    assert isinstance(tm, TerrainMap) and tm.grid == grid
    assert tm.attribution == OSM_ATTRIBUTION and "forest.osm" in tm.source
    assert (tm.classes[5:15, 5:15] == T.FOREST).all()
    assert int((tm.classes == T.FOREST).sum()) == 100
    assert (tm.classes[38] == T.ROAD).all() and int((tm.classes == T.ROAD).sum()) == 40
    assert tm.present() == {T.FOREST, T.ROAD, T.UNKNOWN}


@pytest.mark.parametrize(
    ("tags", "rows"),
    [
        ({"highway": "motorway"}, 25),
        ({"highway": "primary"}, 12),
        ({"highway": "secondary"}, 10),
        ({"highway": "residential"}, 6),
        ({"highway": "service"}, 4),
        ({"highway": "living_street"}, 5),
        ({"highway": "tertiary_link"}, 6),
        ({"highway": "unclassified", "width": "7 m"}, 7),
    ],
)
def test_road_cells_have_the_carriageway_width(
    tmp_path: Path, tags: dict[str, str], rows: int
) -> None:
    fine = Grid.centered_on(LAT0, LON0, size_m=100.0, cell_size_m=1.0)
    b = OsmBuilder(fine)
    b.way([(50.3, 0.0), (50.3, 100.0)], tags)  # 0.2 m north of row 50's centre
    classes = load(b.write(tmp_path / "road.osm"), fine)
    road_rows = np.flatnonzero(classes[:, 50] == T.ROAD)
    assert len(road_rows) == rows
    assert np.all(np.diff(road_rows) == 1) and 50 in road_rows


def test_narrow_road_stays_connected(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    builder.way([(2.2, 3.1), (30.7, 35.4)], {"highway": "service", "width": "2"})  # 10 m cells
    classes = load(builder.write(tmp_path / "lane.osm"), grid)
    _, n = ndimage.label(classes == T.ROAD)  # 4-connectivity
    assert n == 1
    assert classes[2, 3] == T.ROAD and classes[30, 35] == T.ROAD


def test_the_road_types_are_those_of_parameters_md() -> None:
    # PARAMETERS.md, "Road mapping": motorway down to residential, service, unclassified and
    # living_street are road; tracks, paths, footways, bridleways and cycleways are not
    road = {"motorway", "trunk", "primary", "secondary", "tertiary", "unclassified",
            "residential", "service", "living_street", "road", "busway"}  # fmt: skip
    road |= {f"{t}_link" for t in ("motorway", "trunk", "primary", "secondary", "tertiary")}
    assert set(osm.HIGHWAY_WIDTH_M) == road
    assert osm.ROAD_HIGHWAYS == road | {"services", "rest_area"}
    not_road = {"track", "path", "footway", "cycleway", "bridleway", "pedestrian"}
    assert set(osm.PATH_WIDTH_M) == not_road and not (not_road & osm.ROAD_HIGHWAYS)
    assert osm.TAG_MAPPING_VERSION == 2


@pytest.mark.parametrize(
    "tags",
    [
        {"highway": "track"},
        {"highway": "track", "tracktype": "grade1", "width": "6"},
        {"highway": "path"},
        {"highway": "footway"},
        {"highway": "cycleway"},
        {"highway": "bridleway"},
        {"highway": "pedestrian"},
        {"highway": "steps"},
        {"highway": "footway", "bridge": "yes"},
    ],
)
def test_tracks_and_paths_take_the_land_they_cross(
    tmp_path: Path, grid: Grid, builder: OsmBuilder, tags: dict[str, str]
) -> None:
    builder.rect(0, 0, 20, 40, {"landuse": "forest"})
    builder.rect(20, 0, 36, 40, {"landuse": "meadow"})
    builder.way([(0.0, 10.5), (36.0, 30.5)], tags)  # through the forest and the meadow
    builder.road()  # a residential street along row 38
    classes = load(builder.write(tmp_path / "tracks.osm"), grid)
    assert (classes[:20] == T.FOREST).all() and (classes[20:36] == T.GRASSLAND).all()
    assert int((classes == T.ROAD).sum()) == 40  # the street only


def test_a_track_keeps_its_land_across_a_stream(
    tmp_path: Path, grid: Grid, builder: OsmBuilder
) -> None:
    builder.rect(0, 0, 36, 40, {"landuse": "forest"})
    builder.way([(18.5, 0.0), (18.5, 40.0)], {"waterway": "stream"})  # 1 cell of water
    builder.way([(0.0, 10.5), (36.0, 10.5)], {"highway": "track"})  # a ford or a culvert
    builder.way([(10.5, 25.0), (30.5, 25.0)], {"highway": "footway", "tunnel": "yes"})
    builder.road()
    classes = load(builder.write(tmp_path / "ford.osm"), grid)
    assert classes[18, 10] == T.FOREST and classes[18, 25] == T.WATER
    assert int((classes[18] == T.WATER).sum()) == 39  # the stream, but where the track is
    labels, _ = ndimage.label(classes != T.WATER)  # 4-connected: no squeezing past corners
    assert labels[5, 30] == labels[30, 30] != 0  # both banks joined over the track
    assert not (classes[:36] == T.ROAD).any()


def test_a_footbridge_is_the_land_under_the_water(
    tmp_path: Path, grid: Grid, builder: OsmBuilder
) -> None:
    builder.rect(0, 0, 36, 40, {"landuse": "meadow"})
    builder.rect(10, 0, 20, 40, {"natural": "water"})  # a river, 100 m wide
    builder.rect(12, 32, 18, 36, {"building": "yes"})  # a mill on an island
    bridge = {"highway": "footway", "bridge": "yes"}
    builder.way([(8.0, 5.5), (22.0, 5.5)], bridge)
    builder.way([(8.0, 34.5), (22.0, 34.5)], bridge)  # over the mill: the building stays
    builder.way([(8.0, 20.5), (22.0, 20.5)], {"highway": "footway"})  # no bridge: no crossing
    builder.way([(8.0, 28.5), (22.0, 28.5)], {"highway": "tertiary", "bridge": "yes"})
    builder.road()
    classes = load(builder.write(tmp_path / "footbridge.osm"), grid)
    assert (classes[:36, 5] == T.GRASSLAND).all()  # the meadow under the river's polygon
    assert (classes[10:20, 20] == T.WATER).all() and (classes[10:20, 28] == T.ROAD).all()
    assert (classes[12:18, 34] == T.BUILDING).all()
    assert (classes[10:12, 34] == T.GRASSLAND).all()


def test_precedence_of_area_classes(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    # nested squares, written in shuffled order: the inner (higher) class wins each band
    bands = [
        (6, {"natural": "wetland"}, T.WETLAND),
        (2, {"landuse": "meadow"}, T.GRASSLAND),
        (8, {"natural": "water"}, T.WATER),
        (4, {"natural": "scrub"}, T.WOODLAND),
        (3, {"landuse": "farmland"}, T.FARMLAND),
        (5, {"natural": "wood"}, T.FOREST),
        (9, {"building": "yes"}, T.BUILDING),
    ]
    for inset, tags, _ in bands:
        builder.rect(inset, inset, 30 - inset, 30 - inset, tags)
    builder.road()
    classes = load(builder.write(tmp_path / "nested.osm"), grid)
    for inset, _, cls in bands:
        assert classes[inset, 15] == cls, (inset, cls)
    assert classes[15, 15] == T.BUILDING and classes[1, 15] == T.UNKNOWN


def test_building_over_road_over_forest(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    builder.rect(5, 5, 35, 35, {"landuse": "forest"})
    builder.way([(20.5, 0.0), (20.5, 40.0)], {"highway": "secondary"})
    builder.rect(18, 18, 23, 23, {"building": "house"})
    classes = load(builder.write(tmp_path / "stack.osm"), grid)
    assert classes[20, 10] == T.ROAD and classes[20, 2] == T.ROAD
    assert (classes[18:23, 18:23] == T.BUILDING).all()
    assert classes[10, 10] == T.FOREST and classes[21, 10] == T.FOREST


def test_bridge_over_water_stays_road(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    builder.rect(10, 5, 30, 35, {"natural": "water"})
    # road at column 10: approach, bridge, approach
    builder.way([(0.0, 10.5), (8.0, 10.5)], {"highway": "tertiary"})
    builder.way([(8.0, 10.5), (32.0, 10.5)], {"highway": "tertiary", "bridge": "yes"})
    builder.way([(32.0, 10.5), (40.0, 10.5)], {"highway": "tertiary"})
    # road at column 25 without a bridge tag: the water wins
    builder.way([(0.0, 25.5), (40.0, 25.5)], {"highway": "tertiary"})
    classes = load(builder.write(tmp_path / "bridge.osm"), grid)
    assert (classes[:, 10] == T.ROAD).all()
    assert (classes[10:30, 25] == T.WATER).all() and classes[5, 25] == T.ROAD
    assert classes[20, 20] == T.WATER


def test_waterway_lines_and_culverts(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    builder.way([(0.0, 20.5), (40.0, 20.5)], {"highway": "unclassified"})
    builder.way([(10.5, 0.0), (10.5, 40.0)], {"waterway": "stream"})
    builder.way([(25.0, 0.0), (25.0, 40.0)], {"waterway": "river"})  # 15 m: 2 rows
    builder.way([(32.5, 0.0), (32.5, 40.0)], {"waterway": "ditch", "tunnel": "culvert"})
    builder.way([(5.5, 0.0), (5.5, 40.0)], {"highway": "primary", "tunnel": "yes"})
    classes = load(builder.write(tmp_path / "streams.osm"), grid)
    assert (classes[:, 20] == T.ROAD).all()  # the road crosses the stream and the river
    assert classes[10, 5] == T.WATER and classes[10, 30] == T.WATER
    assert set(np.flatnonzero(classes[:, 5] == T.WATER)) == {10, 24, 25}
    assert (classes[32] == T.UNKNOWN).sum() == 39 and (classes[5] == T.UNKNOWN).sum() == 39


def test_multipolygon_relation_with_hole(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    # outer ring split into two open ways, an inner ring, tags on the relation only
    a, ne, b, sw = (builder.node(r, c) for r, c in [(5, 5), (5, 35), (35, 35), (35, 5)])
    outer1 = builder.way_of_nodes([a, ne, b])
    outer2 = builder.way_of_nodes([b, sw, a])
    inner = builder.rect(15, 15, 25, 25, {})
    builder.relation(
        [("way", outer1, "outer"), ("way", outer2, "outer"), ("way", inner, "inner")],
        {"type": "multipolygon", "landuse": "forest"},
    )
    builder.road()
    classes = load(builder.write(tmp_path / "mp.osm"), grid)
    assert classes[10, 10] == T.FOREST and classes[30, 30] == T.FOREST
    assert (classes[15:25, 15:25] == T.UNKNOWN).all()
    assert int((classes == T.FOREST).sum()) == 30 * 30 - 10 * 10


def test_tree_points_dropped_tree_rows_kept(
    tmp_path: Path, grid: Grid, builder: OsmBuilder
) -> None:
    for r in range(5, 30, 3):
        builder.node(r + 0.5, 10.5, {"natural": "tree"})
    builder.node(20.5, 20.5, {"natural": "wood"})  # an area tag on a point
    builder.way([(5.5, 30.5), (30.5, 30.5)], {"natural": "tree_row"})
    builder.road()
    classes = load(builder.write(tmp_path / "trees.osm"), grid)
    assert (classes[5:30, 10] == T.UNKNOWN).all() and classes[20, 20] == T.UNKNOWN
    assert (classes[6:30, 30] == T.WOODLAND).all()
    assert not np.isin(classes, [T.FOREST]).any()


def test_builtup_land_is_unknown_and_keeps_parks(
    tmp_path: Path, grid: Grid, builder: OsmBuilder
) -> None:
    builder.rect(10, 0, 30, 20, {"leisure": "park"})
    builder.rect(0, 0, 36, 40, {"landuse": "residential"})
    builder.rect(0, 25, 10, 35, {"natural": "scree"})
    builder.rect(15, 25, 20, 35, {"landuse": "orchard"})
    builder.rect(22, 25, 28, 35, {"landuse": "basin"})
    builder.road()
    classes = load(builder.write(tmp_path / "town.osm"), grid)
    assert (classes[10:30, 0:20] == T.GRASSLAND).all()
    assert classes[5, 5] == T.UNKNOWN and classes[33, 22] == T.UNKNOWN
    assert classes[5, 30] == T.GRASSLAND
    assert classes[17, 30] == T.FARMLAND and classes[25, 30] == T.WATER


def test_rings_with_area_keys_osmnx_does_not_know(
    tmp_path: Path, grid: Grid, builder: OsmBuilder
) -> None:
    builder.rect(5, 5, 15, 15, {"water": "pond"})  # osmnx keeps these closed ways as lines
    builder.rect(20, 20, 30, 30, {"wetland": "marsh"})
    builder.rect(5, 25, 15, 35, {"landuse": "meadow", "area": "no"})
    builder.road()
    classes = load(builder.write(tmp_path / "rings.osm"), grid)
    assert (classes[5:15, 5:15] == T.WATER).all() and (classes[20:30, 20:30] == T.WETLAND).all()
    assert not (classes == T.GRASSLAND).any()


def test_area_highway_filled(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    builder.rect(5, 5, 15, 15, {"highway": "services"})
    builder.rect(20, 20, 30, 30, {"highway": "service", "landuse": "grass"})
    builder.rect(0, 25, 12, 37, {"landuse": "meadow"})
    builder.rect(2, 27, 10, 35, {"highway": "pedestrian", "area": "yes"})  # not road
    builder.rect(20, 2, 30, 12, {"highway": "residential", "area": "yes"})
    classes = load(builder.write(tmp_path / "square.osm"), grid)
    assert (classes[5:15, 5:15] == T.ROAD).all() and (classes[20:30, 2:12] == T.ROAD).all()
    assert classes[25, 25] == T.GRASSLAND  # a closed service road: landuse wins inside
    assert (classes[0:12, 25:37] == T.GRASSLAND).all()


# ---- missing references and warnings ------------------------------------------------------
def test_missing_nodes_and_members_are_skipped_with_a_warning(
    tmp_path: Path, grid: Grid, builder: OsmBuilder
) -> None:
    builder.road()
    builder.way([(10.5, 0.0), (10.5, 20.0)], {"highway": "primary"}, extra_refs=[999_999])
    builder.rect(20, 20, 30, 30, {"landuse": "forest"})
    outer = builder.rect(0, 20, 10, 30, {})
    builder.relation(
        [("way", outer, "outer"), ("way", 888_888, "outer")],
        {"type": "multipolygon", "natural": "water"},
    )
    path = builder.write(tmp_path / "holes.osm")
    with pytest.warns(OsmDataWarning) as record:
        classes = load(path, grid)
    messages = [str(w.message) for w in record]
    assert any(
        re.search(r"skipped 1 way\(s\) that reference 1 node\(s\) missing", m) for m in messages
    )
    assert any("skipped 1 multipolygon relation(s)" in m for m in messages)
    assert all("holes.osm" in m for m in messages)
    assert (classes[10] != T.ROAD).all() and classes[25, 25] == T.FOREST
    assert not (classes == T.WATER).any()

    seen: list[str] = []
    load(path, grid, on_warning=seen.append)  # a callback replaces warnings.warn
    assert len(seen) == 2


def test_large_grid_warns_and_huge_grid_is_refused(
    tmp_path: Path, grid: Grid, builder: OsmBuilder, monkeypatch: pytest.MonkeyPatch
) -> None:
    builder.road()
    path = builder.write(tmp_path / "big.osm")
    monkeypatch.setattr(osm, "LARGE_GRID_CELLS", 1000)
    seen: list[str] = []
    load(path, grid, on_warning=seen.append)
    assert len(seen) == 1 and "large area" in seen[0]
    monkeypatch.setattr(osm, "MAX_GRID_CELLS", 1000)
    with pytest.raises(TerrainFileError, match=r"big\.osm: .*over the limit of 1,000 cells"):
        load(path, grid, on_warning=seen.append)


def test_temporary_files_are_removed(
    tmp_path: Path, grid: Grid, builder: OsmBuilder, monkeypatch: pytest.MonkeyPatch
) -> None:
    builder.road()
    path = builder.write(tmp_path / "clean.osm")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    load(path, grid)
    with pytest.raises(TerrainFileError):
        load(path, Grid.centered_on(LAT0 + 1.0, LON0, size_m=400.0, cell_size_m=10.0))
    assert list(scratch.iterdir()) == []


# ---- formats, grids from the file ----------------------------------------------------------
def _sample(builder: OsmBuilder) -> None:
    builder.rect(5, 5, 15, 15, {"landuse": "forest"})
    builder.rect(20, 20, 25, 25, {"building": "yes"})
    builder.road()


def _to_pbf(xml: Path, out: Path) -> None:
    tmp = out.with_name(out.name + ".tmp.osm.pbf")
    with osmium.SimpleWriter(str(tmp)) as writer:
        for obj in osmium.FileProcessor(str(xml)):
            writer.add(obj)
    tmp.rename(out)


@pytest.mark.parametrize(
    "variant", ["plain", "gzip", "bzip2", "pbf", "gzip-named-osm", "pbf-named-xml", "xml-named-pbf"]
)
def test_formats_are_sniffed_from_content(
    tmp_path: Path, grid: Grid, builder: OsmBuilder, variant: str
) -> None:
    _sample(builder)
    xml = builder.write(tmp_path / "sample.osm")
    data = xml.read_bytes()
    target = {
        "plain": "sample.osm",
        "gzip": "a.osm.gz",
        "bzip2": "a.osm.bz2",
        "pbf": "a.osm.pbf",
        "gzip-named-osm": "a.osm",
        "pbf-named-xml": "a.xml",
        "xml-named-pbf": "a.osm.pbf",
    }[variant]
    path = tmp_path / "v" / target
    path.parent.mkdir()
    if variant.startswith("gzip"):
        path.write_bytes(gzip.compress(data))
    elif variant == "bzip2":
        path.write_bytes(bz2.compress(data))
    elif variant.startswith("pbf"):
        _to_pbf(xml, path)
    else:
        path.write_bytes(data)
    np.testing.assert_array_equal(load(path, grid), load(xml, grid))


def test_grid_defaults_to_the_header_bbox_then_the_node_bbox(
    tmp_path: Path, grid: Grid, builder: OsmBuilder
) -> None:
    _sample(builder)
    s, w, n, e = grid.bbox_latlon()
    with_header = builder.write(tmp_path / "h.osm", bounds=(s, w, n, e))
    tm = load_osm_file(with_header, cell_size_m=20.0)
    gs, gw, gn, ge = tm.grid.bbox_latlon()
    assert gs <= s and gw <= w and gn >= n and ge >= e
    assert tm.grid.cell_size_m == 20.0 and abs(tm.grid.rows - 20) <= 1
    no_header = builder.write(tmp_path / "n.osm")  # nodes span rows 5..38.5, all columns
    tm2 = load_osm_file(no_header)
    assert (tm2.grid.rows, tm2.grid.cols) == (34, 40)
    assert (tm2.classes == T.FOREST).sum() == pytest.approx(100, abs=25)


def test_bbox_builds_the_grid(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    _sample(builder)
    path = builder.write(tmp_path / "b.osm")
    tm = load_osm_file(path, bbox=grid.bbox_latlon(), cell_size_m=5.0)
    assert tm.grid.cell_size_m == 5.0 and tm.grid.crs == grid.crs
    assert (tm.classes == T.FOREST).sum() == pytest.approx(400, abs=40)


# ---- bad input -----------------------------------------------------------------------------
def _osm_bytes(tmp_path: Path) -> bytes:
    b = OsmBuilder(Grid.centered_on(LAT0, LON0, size_m=400.0, cell_size_m=10.0))
    for i in range(60):
        b.rect(i % 30, i % 30, i % 30 + 5, i % 30 + 5, {"landuse": "forest"})
    b.road()
    return b.xml().encode()


def _pbf_bytes(tmp_path: Path) -> bytes:
    xml = tmp_path / "src.osm"
    xml.write_bytes(_osm_bytes(tmp_path))
    pbf = tmp_path / "src.osm.pbf"
    _to_pbf(xml, pbf)
    return pbf.read_bytes()


BadMaker = Callable[[Path], Path]


def _write(name: str, data: Callable[[Path], bytes]) -> BadMaker:
    def make(tmp_path: Path) -> Path:
        path = tmp_path / name
        path.write_bytes(data(tmp_path))
        return path

    return make


def _mkdir(tmp_path: Path) -> Path:
    path = tmp_path / "folder.osm"
    path.mkdir()
    return path


BAD_FILES: dict[str, tuple[BadMaker, str]] = {
    "missing": (lambda p: p / "nowhere.osm.pbf", "no such file"),
    "directory": (_mkdir, "not a regular file"),
    "empty": (_write("empty.osm", lambda p: b""), "not an OSM file.*empty"),
    "png": (_write("map.osm.pbf", lambda p: b"\x89PNG\r\n\x1a\n" + bytes(200)), "PNG image"),
    "text": (_write("notes.osm", lambda p: b"hello world\n" * 50), "not an OSM file"),
    "other-xml": (
        _write("track.osm", lambda p: b'<?xml version="1.0"?><gpx version="1.1"></gpx>'),
        "not an OSM file",
    ),
    "gzip-text": (_write("text.osm.gz", lambda p: gzip.compress(b"a,b,c\n" * 100)), "gz-compr"),
    "truncated-gzip": (
        _write("cut.osm.gz", lambda p: gzip.compress(_osm_bytes(p))[:1500]),
        "truncated",
    ),
    "truncated-bzip2": (
        _write("cut.osm.bz2", lambda p: bz2.compress(_osm_bytes(p))[:1500]),
        "truncated",
    ),
    "truncated-pbf": (
        _write("cut.osm.pbf", lambda p: (d := _pbf_bytes(p))[: len(d) // 2]),
        "truncated",
    ),
    "truncated-xml": (
        _write("cut.osm", lambda p: (d := _osm_bytes(p))[: len(d) // 2]),
        "truncated",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_raise_terrain_file_error(tmp_path: Path, grid: Grid, case: str) -> None:
    make, problem = BAD_FILES[case]
    path = make(tmp_path)
    with pytest.raises(TerrainFileError, match=re.escape(path.name) + ".*" + problem) as info:
        load_osm_file(path, grid=grid)
    assert info.value.source == str(path)
    if case.startswith("truncated"):
        assert info.value.__cause__ is not None  # chained, not swallowed


def test_area_outside_the_data(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    _sample(builder)
    far = Grid.centered_on(LAT0 + 0.5, LON0, size_m=400.0, cell_size_m=10.0)
    with_header = builder.write(tmp_path / "hdr.osm", bounds=grid.bbox_latlon())
    with pytest.raises(TerrainFileError, match=r"hdr\.osm: the area .* lies outside"):
        load_osm_file(with_header, grid=far)
    plain = builder.write(tmp_path / "plain.osm")
    with pytest.raises(TerrainFileError, match=r"plain\.osm: no mapped OSM features in the area"):
        load_osm_file(plain, grid=far)
    half = Grid.centered_on(LAT0, LON0 + 0.004, size_m=400.0, cell_size_m=10.0)
    seen: list[str] = []
    load_osm_file(with_header, grid=half, on_warning=seen.append)
    assert len(seen) == 1 and "lies outside the file's data" in seen[0]


def test_no_roads(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    builder.rect(5, 5, 15, 15, {"landuse": "forest"})
    builder.way([(20.5, 0.0), (20.5, 40.0)], {"highway": "steps"})
    path = builder.write(tmp_path / "woods.osm")
    with pytest.raises(TerrainFileError, match=r"woods\.osm: no roads in the area"):
        load_osm_file(path, grid=grid)


def test_only_points_is_no_features(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    builder.node(5, 5, {"natural": "tree"})
    builder.way([(1, 1), (2, 2)], {"barrier": "fence"})
    path = builder.write(tmp_path / "dots.osm")
    with pytest.raises(TerrainFileError, match=r"dots\.osm: no mapped OSM features"):
        load_osm_file(path, grid=grid)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"bbox": (47.0, 9.0, 46.9, 9.1)}, "south < north"),
        ({"bbox": (47.0, 9.2, 47.1, 9.1)}, "west < east"),
        ({"bbox": (47.0, 9.0, 47.1)}, "four numbers"),
        ({"bbox": (47.0, 9.0, 95.0, 9.1)}, "north <= 90"),
        ({"cell_size_m": 0.0}, "cell_size_m must be a positive number"),
        ({"cell_size_m": float("nan")}, "cell_size_m must be a positive number"),
    ],
)
def test_load_argument_validation(
    tmp_path: Path, builder: OsmBuilder, kw: dict[str, Any], match: str
) -> None:
    builder.road()
    path = builder.write(tmp_path / "x.osm")
    with pytest.raises(ValidationError, match=match):
        load_osm_file(path, **kw)


def test_grid_and_bbox_are_exclusive(tmp_path: Path, grid: Grid, builder: OsmBuilder) -> None:
    builder.road()
    path = builder.write(tmp_path / "x.osm")
    with pytest.raises(ValidationError, match="not both"):
        load_osm_file(path, grid=grid, bbox=grid.bbox_latlon())


# ---- rasterize_features directly -----------------------------------------------------------
def test_rasterize_features_edge_cases(grid: Grid) -> None:
    empty = gpd.GeoDataFrame({"landuse": []}, geometry=[], crs="EPSG:4326")
    out = rasterize_features(grid, empty)
    assert out.dtype == np.uint8 and (out == T.UNKNOWN).all()
    x0, y0, x1, y1 = grid.bounds_xy
    square = box(x0 + 50, y0 + 50, x0 + 150, y0 + 150)
    with pytest.raises(ValidationError, match="CRS"):
        rasterize_features(grid, gpd.GeoDataFrame({"landuse": ["forest"]}, geometry=[square]))
    # a collection from make_valid: only its polygon counts; points never count
    mixed = gpd.GeoDataFrame(
        {"landuse": ["forest", "forest"], "highway": [None, None]},
        geometry=[
            GeometryCollection([square, LineString([(x0, y1), (x1, y0)])]),
            Point(x0 + 300, y0 + 300),
        ],
        crs=grid.crs,
    )
    out = rasterize_features(grid, mixed)
    assert int((out == T.FOREST).sum()) == 100


@settings(max_examples=40, deadline=None)
@given(st.floats(0.0, 380.0), st.floats(0.0, 380.0), st.floats(1.0, 200.0), st.floats(1.0, 200.0))
def test_area_covers_the_cells_whose_centres_it_holds(
    x: float, y: float, w: float, h: float
) -> None:
    grid = Grid.centered_on(LAT0, LON0, size_m=400.0, cell_size_m=10.0)
    x0, y0, _, _ = grid.bounds_xy
    edges_x, edges_y = np.array([x, x + w]), np.array([y, y + h])
    centres = np.arange(40) * 10.0 + 5.0
    for e in (edges_x, edges_y):
        assume(np.min(np.abs(e[:, None] - centres[None, :])) > 1e-3)
    feats = gpd.GeoDataFrame(
        {"natural": ["wood"]}, geometry=[box(x0 + x, y0 + y, x0 + x + w, y0 + y + h)], crs=grid.crs
    )
    out = rasterize_features(grid, feats)
    inside_x = ((centres > x) & (centres < x + w)).sum()
    inside_y = ((centres > y) & (centres < y + h)).sum()
    assert int((out == T.FOREST).sum()) == int(inside_x * inside_y)


# ---- fetch_osm (offline: osmnx's network calls are replaced) -------------------------------
@pytest.fixture
def no_network(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, Any]]:
    """Replace osmnx's downloaders; any call is recorded and fails."""
    calls: list[tuple[str, Any]] = []

    def refuse(name: str) -> Callable[..., Any]:
        def call(*args: Any, **kwargs: Any) -> Any:
            calls.append((name, args))
            raise AssertionError(f"network call osmnx.{name} in an offline test")

        return call

    for name in ("features_from_bbox", "features_from_polygon", "geocode_to_gdf"):
        monkeypatch.setattr(osmnx, name, refuse(name))
    return calls


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({}, "exactly one of bbox or place"),
        ({"bbox": (47.0, 9.0, 47.1, 9.1), "place": "Vaduz"}, "exactly one of bbox or place"),
        ({"bbox": (47.1, 9.0, 47.0, 9.1)}, "south < north"),
        ({"bbox": (9.0, 47.0, 9.1, 47.1, 0.0)}, "four numbers"),
        ({"bbox": (47.0, 181.0, 47.1, 182.0)}, "east <= 180"),
        ({"bbox": ("a", 9.0, 47.1, 9.1)}, "four numbers"),
        ({"place": "   "}, "place must be a non-empty string"),
        ({"place": 42}, "place must be a non-empty string"),
        ({"bbox": (47.0, 9.0, 47.1, 9.1), "cell_size_m": -1.0}, "cell_size_m"),
    ],
)
def test_fetch_osm_argument_validation(
    no_network: list[tuple[str, Any]], kw: dict[str, Any], match: str
) -> None:
    with pytest.raises(ValidationError, match=match):
        fetch_osm(**kw)
    assert no_network == []


def test_fetch_osm_bbox_path_offline(
    tmp_path: Path, grid: Grid, builder: OsmBuilder, monkeypatch: pytest.MonkeyPatch
) -> None:
    _sample(builder)
    xml = builder.write(tmp_path / "served.osm")
    asked: list[tuple[float, float, float, float]] = []

    def fake_bbox(bbox: tuple[float, float, float, float], tags: dict[str, Any]) -> Any:
        asked.append(bbox)
        assert set(tags) == set(osm.OSM_TAG_KEYS)
        return osmnx.features_from_xml(xml, tags=tags)

    monkeypatch.setattr(osmnx, "features_from_bbox", fake_bbox)
    s, w, n, e = grid.bbox_latlon()
    tm = fetch_osm(bbox=(s, w, n, e))
    ((left, bottom, right, top),) = asked  # osmnx 2: (left, bottom, right, top)
    assert left <= w < e <= right and bottom <= s < n <= top
    assert tm.source.startswith("OpenStreetMap query bbox=") and tm.attribution == OSM_ATTRIBUTION
    assert {T.ROAD, T.FOREST, T.BUILDING} <= tm.present()


def test_fetch_osm_place_path_offline(
    tmp_path: Path, grid: Grid, builder: OsmBuilder, monkeypatch: pytest.MonkeyPatch
) -> None:
    _sample(builder)
    xml = builder.write(tmp_path / "served.osm")
    s, w, n, e = grid.bbox_latlon()
    monkeypatch.setattr(
        osmnx, "geocode_to_gdf", lambda q: gpd.GeoDataFrame(geometry=[box(w, s, e, n)], crs=4326)
    )
    monkeypatch.setattr(
        osmnx, "features_from_polygon", lambda poly, tags: osmnx.features_from_xml(xml, tags=tags)
    )
    tm = fetch_osm(place="Testdorf", cell_size_m=20.0)
    assert "Testdorf" in tm.source and tm.grid.cell_size_m == 20.0
    assert T.FOREST in tm.present()


def test_fetch_osm_network_failure_names_the_query(monkeypatch: pytest.MonkeyPatch) -> None:
    def offline(*args: Any, **kwargs: Any) -> Any:
        raise ConnectionError("Name or service not known")

    monkeypatch.setattr(osmnx, "features_from_bbox", offline)
    monkeypatch.setattr(osmnx, "geocode_to_gdf", offline)
    with pytest.raises(TerrainFileError, match=r"OpenStreetMap query bbox=.*download failed"):
        fetch_osm(bbox=(47.0, 9.0, 47.01, 9.01))
    with pytest.raises(TerrainFileError, match=r"OpenStreetMap query place='Nowhere'.*geocod"):
        fetch_osm(place="Nowhere")


# ---- real extracts -------------------------------------------------------------------------
OSM_DIR = Path(os.environ.get("OUTRIDER_OSM_DIR", Path(__file__).parents[3] / "shared" / "osm"))
LI_FILE = "liechtenstein-2021-10-28.osm.pbf"
BY_FILE = "north-bayreuth-2014.osm.gz"
LAUF_FILE = "lauf-200115.osm.pbf"
LI_WINDOW = (47.1834, 9.5041, 47.2286, 9.5702)  # best 5 x 5 km window (SOURCES.md)
BY_WINDOW = (49.9721, 11.5296, 50.0173, 11.5995)


def _real(name: str) -> Path:
    path = OSM_DIR / name
    if not path.is_file():
        pytest.skip(f"real OSM extract {path} not found (set OUTRIDER_OSM_DIR)")
    return path


class Loaded:
    def __init__(
        self, tm: TerrainMap, features: gpd.GeoDataFrame, seconds: float, warnings: list[str]
    ) -> None:
        self.tm, self.features, self.seconds, self.warnings = tm, features, seconds, warnings


def _load_real(name: str, bbox: tuple[float, float, float, float] | None) -> Loaded:
    path = _real(name)
    seen: list[str] = []
    clock = WallClock()
    grid, features = osm.load_osm_features(path, bbox=bbox, on_warning=seen.append)
    tm = TerrainMap(grid, rasterize_features(grid, features))  # what load_osm_file returns
    seconds = clock.now()
    shares = ", ".join(f"{c.key} {v:.5f}" for c, v in tm.shares().items())
    print(f"\n{name} {tm.grid.rows}x{tm.grid.cols} cells in {seconds:.1f} s: {shares}")
    return Loaded(tm, features, seconds, seen)


@pytest.fixture(scope="module")
def liechtenstein() -> Iterator[Loaded]:
    yield _load_real(LI_FILE, LI_WINDOW)


@pytest.fixture(scope="module")
def bayreuth() -> Iterator[Loaded]:
    yield _load_real(BY_FILE, BY_WINDOW)


ALL_LAND = {T.ROAD, T.BUILDING, T.WATER, T.FOREST, T.WOODLAND, T.FARMLAND, T.GRASSLAND}

# Plausible share ranges [min, max] per class for the two 5 x 5 km windows. Road is what a
# road vehicle drives at speed (tag mapping 2): 5.6% and 2.4% of the windows; with tracks,
# paths, footways, cycleways and bridleways as road (mapping 1) it was 12.4% and 9.1%.
LI_SHARES = {
    T.ROAD: (0.04, 0.08),
    T.GRASSLAND: (0.18, 0.40),
    T.FARMLAND: (0.10, 0.28),
    T.FOREST: (0.15, 0.35),
    T.BUILDING: (0.02, 0.07),
    T.WATER: (0.005, 0.03),
    T.WOODLAND: (0.002, 0.03),
    T.WETLAND: (0.0, 0.001),
    T.UNKNOWN: (0.03, 0.15),
}
BY_SHARES = {
    T.ROAD: (0.015, 0.04),
    T.GRASSLAND: (0.06, 0.18),
    T.FARMLAND: (0.12, 0.28),
    T.FOREST: (0.28, 0.50),
    T.BUILDING: (0.003, 0.02),
    T.WATER: (0.005, 0.03),
    T.WOODLAND: (0.002, 0.02),
    T.WETLAND: (0.0, 0.001),
    T.UNKNOWN: (0.10, 0.28),
}
NOT_ROAD = ("track", "path", "footway", "cycleway", "bridleway")


@pytest.mark.slow
def test_liechtenstein_window(liechtenstein: Loaded) -> None:
    tm = liechtenstein.tm
    assert (ALL_LAND | {T.WETLAND}) <= tm.present()  # one small marsh at 47.218 N 9.505 E
    for cls, (lo, hi) in LI_SHARES.items():
        assert lo <= tm.shares()[cls] <= hi, cls
    assert abs(tm.grid.width_m - 5000) < 300 and abs(tm.grid.height_m - 5000) < 300


@pytest.mark.slow
def test_bayreuth_window(bayreuth: Loaded) -> None:
    tm = bayreuth.tm
    assert (ALL_LAND | {T.WETLAND}) <= tm.present()  # the file's one wetland lies inside
    for cls, (lo, hi) in BY_SHARES.items():
        assert lo <= tm.shares()[cls] <= hi, cls
    # a forest multipolygon that crosses the file's clip edge lacks member ways
    assert any("multipolygon relation" in m for m in bayreuth.warnings)


def _centre_line_cells(grid: Grid, lines: gpd.GeoSeries) -> NDArray[np.bool_]:
    """The cells the lines' centre lines touch."""
    parts = [g for g in lines.to_crs(grid.crs) if g.geom_type in ("LineString", "MultiLineString")]
    transform = Affine(
        grid.cell_size_m, 0.0, grid.origin_x_m, 0.0, -grid.cell_size_m, grid.origin_y_m
    )
    burnt = rasterize([(g, 1) for g in parts], out_shape=grid.shape, transform=transform,
                      all_touched=True, dtype="uint8")  # fmt: skip
    return np.asarray(burnt, dtype=np.bool_)


@pytest.mark.slow
@pytest.mark.parametrize("window", ["liechtenstein", "bayreuth"])
def test_real_tracks_and_paths_are_not_road(window: str, request: pytest.FixtureRequest) -> None:
    loaded: Loaded = request.getfixturevalue(window)
    tm, feats = loaded.tm, loaded.features
    highway = feats["highway"].where(feats["highway"].notna(), "")
    grid = tm.grid
    paths = feats[highway.isin(NOT_ROAD)]
    roads = feats[highway.isin(osm.ROAD_HIGHWAYS)]
    assert len(paths) > 100 and len(roads) > 100
    # the non-road ways alone draw no road cell at all ...
    assert not (rasterize_features(grid, paths) == T.ROAD).any()
    # ... and every road cell of the map is one the road ways alone draw
    by_roads = rasterize_features(grid, roads) == T.ROAD
    is_road = tm.classes == T.ROAD
    assert is_road.any() and not (is_road & ~by_roads).any()
    # the cells under tracks and paths (but where a road way lies) are not road ...
    under_paths = _centre_line_cells(grid, paths.geometry) & ~by_roads
    assert under_paths.sum() > 2000
    assert not is_road[under_paths].any()
    # ... while a residential street is road (where no building or water area covers it)
    under = tm.classes[_centre_line_cells(grid, feats[highway == "residential"].geometry)]
    assert len(under) > 500
    assert (under == T.ROAD).mean() > 0.97, np.bincount(under, minlength=len(T))


@pytest.mark.slow
def test_lauf_missing_nodes_are_skipped() -> None:
    path = _real(LAUF_FILE)
    with pytest.warns(OsmDataWarning) as record:
        tm = load_osm_file(path)
    messages = [str(w.message) for w in record]
    counts = [
        int(m.group(1))
        for msg in messages
        if (m := re.search(r"skipped (\d+) way\(s\) that reference \d+ node\(s\) missing", msg))
    ]
    assert len(counts) == 1 and 100 < counts[0] <= 276  # 276 in the file, 214 mapped ones
    shares = tm.shares()
    assert shares[T.ROAD] > 0.05 and shares[T.BUILDING] > 0.03
    print(f"\n{LAUF_FILE}: " + ", ".join(f"{c.key} {v:.5f}" for c, v in shares.items()))


@pytest.mark.slow
def test_truncated_real_pbf(tmp_path: Path) -> None:
    path = tmp_path / "liechtenstein-cut.osm.pbf"
    with _real(LI_FILE).open("rb") as fh:
        path.write_bytes(fh.read(1_000_000))
    with pytest.raises(TerrainFileError, match=r"liechtenstein-cut\.osm\.pbf: .*truncated"):
        load_osm_file(path, bbox=LI_WINDOW)
