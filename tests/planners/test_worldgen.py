"""Tests of the procedural world: determinism, grid, connectivity, class shares, validation."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy import ndimage

from planners.errors import ValidationError
from planners.grid import utm_crs_for
from planners.terrain import TerrainClass, TerrainMap
from planners.worldgen import DEFAULT_WORLDGEN_PARAMS, WorldGenParams, generate_world

EIGHT = np.ones((3, 3), dtype=bool)
LAND = [c for c in TerrainClass if c not in (TerrainClass.ROAD, TerrainClass.BUILDING,
                                             TerrainClass.WATER)]  # fmt: skip

# Share of the cells in each class that a default 5 km x 5 km world must have, as (low, high):
# the range of real OpenStreetMap 5 km x 5 km windows (the best windows of SOURCES.md)
# rasterised at 10 m by planners.osm (fractions of the cells), under the team's road mapping
# (TAG_MAPPING_VERSION 2, PARAMETERS.md "Road mapping": tracks and paths keep the land class)
# and, for road_mapping=1 worlds, under the older mapping (tracks and paths are road):
#
#   class       Liechtenstein    North-Bayreuth   | Lauf (whole file, 3.4 x 4.4 km, town)
#               mapping 2 (1)    mapping 2 (1)    |   mapping 1
#   road        0.056 (0.124)    0.024 (0.091)    |   0.168
#   grassland   0.311 (0.292)    0.117 (0.114)    |   0.128
#   farmland    0.196 (0.187)    0.198 (0.191)    |   0.074
#   wetland     0.00002          0.00001          |   0
#   woodland    0.010 (0.008)    0.009 (0.008)    |   0.018
#   forest      0.274 (0.243)    0.433 (0.391)    |   0.032
#   building    0.040            0.008            |   0.074
#   water       0.013            0.013            |   0.012
#   unknown     0.100 (0.093)    0.198 (0.185)    |   0.493
#
# The ranges span the two countryside windows with some room on either side; the Lauf file
# is a town, not the peri-urban default. Under mapping 2 the road share is the main roads and
# the village streets; the dense net of farm and forest tracks and field paths is still drawn
# but lies in the land classes (forest and the field classes gain what road loses). Under
# mapping 1 real road shares include tracks, field paths and footways, each drawn at least one
# 10 m cell wide. UNKNOWN is land with no land use in OpenStreetMap: built-up land between
# houses, gardens and much untagged countryside. Wetland is the exception: the real windows
# hold almost none (wetland is seldom mapped there), but the product spec asks for wetland
# along streams and Table I of the paper has a wetland class whose parameters the planner must
# meet, so the world keeps a little, along its streams and lake shores.
SHARE_RANGES: Mapping[TerrainClass, tuple[float, float]] = {
    TerrainClass.ROAD: (0.02, 0.065),
    TerrainClass.GRASSLAND: (0.10, 0.33),
    TerrainClass.FARMLAND: (0.16, 0.23),
    TerrainClass.WETLAND: (0.002, 0.01),
    TerrainClass.WOODLAND: (0.005, 0.03),
    TerrainClass.FOREST: (0.24, 0.45),
    TerrainClass.BUILDING: (0.01, 0.05),
    TerrainClass.WATER: (0.008, 0.02),
    TerrainClass.UNKNOWN: (0.09, 0.22),
}
SHARE_RANGES_V1: Mapping[TerrainClass, tuple[float, float]] = {
    TerrainClass.ROAD: (0.08, 0.13),
    TerrainClass.GRASSLAND: (0.12, 0.30),
    TerrainClass.FARMLAND: (0.15, 0.22),
    TerrainClass.WETLAND: (0.002, 0.01),
    TerrainClass.WOODLAND: (0.005, 0.03),
    TerrainClass.FOREST: (0.22, 0.40),
    TerrainClass.BUILDING: (0.01, 0.05),
    TerrainClass.WATER: (0.008, 0.02),
    TerrainClass.UNKNOWN: (0.08, 0.20),
}

# sha256 of generate_world(seed=s, params=WorldGenParams(size_m=size)).classes.tobytes() as
# the generator made them before road_mapping existed (numpy 2.4.6, scipy 1.17.1):
# road_mapping=1 must reproduce them bit for bit. Bit for bit holds on one CPU and numpy
# build: numpy picks its SIMD loops by CPU (AVX2 vs AVX-512), and they round transcendental
# functions differently in the last bit, which moves a few thresholded cells (and, through the
# road network, more). So each machine kind seen here has its own digests, all from the
# pre-mapping generator (git 895740f^) run on that machine: "x86-64-v3" (AVX2, where they were
# first taken) and "avx512-icl" (numpy's AVX512_ICL loops). A machine must match one kind in
# full.
V1_SHA256: Mapping[str, Mapping[tuple[float, int], str]] = {
    "x86-64-v3": {
        (5000.0, 0): "fe3446a393d54c29ab013caecaed8d205f09cd9e86f44b7bc6204e82facbe946",
        (5000.0, 1): "7af061183bd3021f377184e8fe68a7c86b65491ac6f86ea4785be22144983f49",
        (5000.0, 2): "6a5234cc442752ef389c54669605509d3c2679b0127b1c828fa6cfe7e7ee3a3b",
        (5000.0, 3): "3738c25d34d0591672b9ae06ca568c89e1bf818b25b9c85f4f5cae0e31a46488",
        (2000.0, 0): "9c03fd40f9aa90ece3907c20f0f949a65c78fbeb98ec2e1141b3a26f5c11dafc",
        (2000.0, 1): "7601cc6b205b6784c26e87e28c58a2395ff9b6f04b7a7e9648869fdef4ecd4f4",
        (2000.0, 2): "70d5d5396c393f6140fb5ca211cd0baecd3d1df846c44eab8aed329dffc52db6",
        (2000.0, 3): "1ff85df3623b977f719f0c36d61e3cc0e48a8726c9cfb5fa326689c8148c5468",
    },
    "avx512-icl": {
        (5000.0, 0): "fc37c47eaac196148fc28f7868a32e88783642970d27502d3eba0a1d040ecf6d",
        (5000.0, 1): "30d823507a453d16409a4930609e9049edff73ce9d1f1ecb529114ef8101fa1e",
        (5000.0, 2): "9f612a9e6e44cebf2221493f99d7844c32c0e54180a7810ead31c84d0fbc2014",
        (5000.0, 3): "4a371ceae3c46d2f41c6fe8c819f551332eabadc5aad4448251c271a2e6e64c1",
        (2000.0, 0): "9c03fd40f9aa90ece3907c20f0f949a65c78fbeb98ec2e1141b3a26f5c11dafc",
        (2000.0, 1): "7601cc6b205b6784c26e87e28c58a2395ff9b6f04b7a7e9648869fdef4ecd4f4",
        (2000.0, 2): "d93ba1c9b37cd217cbd14c2afcef02ba7f09d83c271fe325084feabaf576659a",
        (2000.0, 3): "1ff85df3623b977f719f0c36d61e3cc0e48a8726c9cfb5fa326689c8148c5468",
    },
}

SEEDS = tuple(range(10))
SMALL = WorldGenParams(size_m=2000.0)  # 200 x 200 cells, for fast property tests
V1 = WorldGenParams(road_mapping=1)


@pytest.fixture(scope="module")
def worlds() -> dict[int, TerrainMap]:
    return {seed: generate_world(seed=seed) for seed in SEEDS}


@pytest.fixture(scope="module")
def worlds_v1() -> dict[int, TerrainMap]:
    """The same seeds under road mapping 1 (every drawn way, tracks included, is road)."""
    return {seed: generate_world(seed=seed, params=V1) for seed in SEEDS}


def impassable(t: TerrainMap) -> NDArray[np.bool_]:
    return np.isin(t.classes, [TerrainClass.BUILDING, TerrainClass.WATER])


def check_roads_connected_to_all_edges(t: TerrainMap, *, edge_frac: float = 0.05) -> None:
    road = t.classes == TerrainClass.ROAD
    _, n_components = ndimage.label(road, structure=EIGHT)
    assert n_components == 1
    rows, cols = np.nonzero(road)
    n_r, n_c = t.grid.shape
    assert rows.min() < edge_frac * n_r and rows.max() >= (1 - edge_frac) * n_r - 1
    assert cols.min() < edge_frac * n_c and cols.max() >= (1 - edge_frac) * n_c - 1


def check_passable_connected(t: TerrainMap, *, min_share: float = 0.99) -> None:
    passable = t.passable()
    np.testing.assert_array_equal(passable, ~impassable(t))
    lab, _ = ndimage.label(passable, structure=EIGHT)
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    main = int(np.argmax(sizes))
    assert sizes[main] >= min_share * passable.sum()
    # no road cell is enclosed: every road lies in the main passable component
    assert np.all(lab[t.classes == TerrainClass.ROAD] == main)


def lake_cores(t: TerrainMap) -> NDArray[np.bool_]:
    """Water too wide for a stream (1-2 cells): what survives an opening by a 5 x 5 square."""
    water = t.classes == TerrainClass.WATER
    return np.asarray(ndimage.binary_opening(water, structure=np.ones((5, 5), dtype=bool)))


# ---- determinism -------------------------------------------------------------------------------
def test_same_seed_gives_bit_identical_world(worlds: dict[int, TerrainMap]) -> None:
    again = generate_world(seed=3)
    np.testing.assert_array_equal(again.classes, worlds[3].classes)
    assert again.grid == worlds[3].grid
    assert again.source == worlds[3].source == "procedural seed=3"


def test_different_seeds_give_different_worlds(worlds: dict[int, TerrainMap]) -> None:
    for a, b in [(0, 1), (1, 2), (3, 4)]:
        differing = float(np.mean(worlds[a].classes != worlds[b].classes))
        assert differing > 0.3, (a, b, differing)


def test_road_mapping_1_reproduces_the_older_worlds(worlds_v1: dict[int, TerrainMap]) -> None:
    keys = next(iter(V1_SHA256.values())).keys()
    digests = {}
    for size_m, seed in keys:
        if size_m == DEFAULT_WORLDGEN_PARAMS.size_m:
            classes = worlds_v1[seed].classes
        else:
            classes = generate_world(
                seed=seed, params=WorldGenParams(size_m=size_m, road_mapping=1)
            ).classes
        digests[(size_m, seed)] = hashlib.sha256(classes.tobytes()).hexdigest()
    kinds = [kind for kind, known in V1_SHA256.items() if dict(known) == digests]
    assert kinds, f"no machine kind's older worlds match: {digests}"


@pytest.mark.parametrize("seed", SEEDS)
def test_road_mappings_differ_only_in_the_class_of_track_cells(
    worlds: dict[int, TerrainMap], worlds_v1: dict[int, TerrainMap], seed: int
) -> None:
    """Mapping 2 is mapping 1's world with the tracks given back to the land they cross."""
    t2, t1 = worlds[seed], worlds_v1[seed]
    assert t2.grid == t1.grid
    way = t1.classes == TerrainClass.ROAD  # roads and tracks
    road = t2.classes == TerrainClass.ROAD
    np.testing.assert_array_equal(t2.classes[~way], t1.classes[~way])
    assert not (road & ~way).any()
    np.testing.assert_array_equal(t2.passable(), t1.passable())
    track = way & ~road
    assert np.isin(t2.classes[track], LAND).all()
    assert track.mean() > 0.03  # the dense net of tracks is still drawn
    # a track inside a forest is forest: every track cell whose four neighbours off the
    # drawn ways are all forest
    cls = np.pad(t2.classes, 1, constant_values=TerrainClass.FOREST)
    off = np.pad(~way, 1, constant_values=False)
    n_r, n_c = t2.grid.shape
    forest_around = np.ones((n_r, n_c), dtype=bool)
    some_land = np.zeros((n_r, n_c), dtype=bool)
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nb_cls = cls[1 + dr : 1 + dr + n_r, 1 + dc : 1 + dc + n_c]
        nb_off = off[1 + dr : 1 + dr + n_r, 1 + dc : 1 + dc + n_c]
        forest_around &= ~nb_off | (nb_cls == TerrainClass.FOREST)
        some_land |= nb_off
    in_forest = track & forest_around & some_land
    assert in_forest.sum() > 500
    assert (t2.classes[in_forest] == TerrainClass.FOREST).all()


def test_generation_ignores_the_legacy_global_random_state() -> None:
    saved = np.random.get_state()  # noqa: NPY002 (this test is about the global state)
    try:
        np.random.seed(1)  # noqa: NPY002
        a = generate_world(seed=5, params=SMALL).classes
        np.random.seed(2)  # noqa: NPY002
        b = generate_world(seed=5, params=SMALL).classes
    finally:
        np.random.set_state(saved)  # noqa: NPY002
    np.testing.assert_array_equal(a, b)


# ---- grid --------------------------------------------------------------------------------------
def test_default_world_grid(worlds: dict[int, TerrainMap]) -> None:
    t = worlds[0]
    p = DEFAULT_WORLDGEN_PARAMS
    assert t.grid.shape == (500, 500)
    assert t.classes.shape == (500, 500)
    assert t.classes.dtype == np.uint8
    assert t.grid.cell_size_m == 10.0
    assert t.grid.crs == utm_crs_for(p.center_lat_deg, p.center_lon_deg) == "EPSG:32632"
    lat, lon = t.grid.world_to_latlon(
        t.grid.origin_x_m + t.grid.width_m / 2, t.grid.origin_y_m - t.grid.height_m / 2
    )
    assert math.isclose(float(lat), p.center_lat_deg, abs_tol=1e-6)
    assert math.isclose(float(lon), p.center_lon_deg, abs_tol=1e-6)
    assert t.attribution


@pytest.mark.parametrize("road_mapping", [1, 2])
def test_other_size_and_cell(road_mapping: int) -> None:
    params = WorldGenParams(size_m=3000.0, cell_size_m=20.0, road_mapping=road_mapping)
    t = generate_world(seed=0, params=params)
    assert t.grid.shape == (150, 150)
    assert t.grid.cell_size_m == 20.0
    check_roads_connected_to_all_edges(t)
    check_passable_connected(t)


# ---- structure ---------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS)
def test_roads_form_one_component_reaching_every_edge(
    worlds: dict[int, TerrainMap], worlds_v1: dict[int, TerrainMap], seed: int
) -> None:
    check_roads_connected_to_all_edges(worlds[seed])
    check_roads_connected_to_all_edges(worlds_v1[seed])


@pytest.mark.parametrize("seed", SEEDS)
def test_passable_land_is_connected(worlds: dict[int, TerrainMap], seed: int) -> None:
    check_passable_connected(worlds[seed])  # the same passable cells under mapping 1


@pytest.mark.parametrize("seed", SEEDS)
def test_every_class_present(worlds: dict[int, TerrainMap], seed: int) -> None:
    assert worlds[seed].present() == set(TerrainClass)


@pytest.mark.parametrize("seed", SEEDS)
def test_class_shares_within_real_land_ranges(
    worlds: dict[int, TerrainMap], worlds_v1: dict[int, TerrainMap], seed: int
) -> None:
    for t, ranges, name in (
        (worlds[seed], SHARE_RANGES, "SHARE_RANGES"),
        (worlds_v1[seed], SHARE_RANGES_V1, "SHARE_RANGES_V1"),
    ):
        shares = t.shares()
        outside = {
            c.key: round(shares[c], 4)
            for c, (lo, hi) in ranges.items()
            if not lo <= shares[c] <= hi
        }
        assert not outside, f"seed {seed}: shares outside {name}: {outside}"


@pytest.mark.parametrize("seed", SEEDS)
def test_wetland_lies_along_streams_and_lakes(worlds: dict[int, TerrainMap], seed: int) -> None:
    t = worlds[seed]
    water = t.classes == TerrainClass.WATER
    wetland = t.classes == TerrainClass.WETLAND
    dist_water_m = ndimage.distance_transform_edt(~water) * t.grid.cell_size_m
    assert float(dist_water_m[wetland].max()) <= 130.0


@pytest.mark.parametrize("seed", SEEDS)
def test_lakes_exist_and_keep_clear_of_roads(
    worlds: dict[int, TerrainMap], worlds_v1: dict[int, TerrainMap], seed: int
) -> None:
    t = worlds[seed]
    cores = lake_cores(t)
    assert cores.sum() >= 100  # at least one real lake, not only streams
    dist = ndimage.distance_transform_edt(~cores)
    way = worlds_v1[seed].classes == TerrainClass.ROAD  # roads and tracks
    assert float(dist[way].min()) >= 2.0  # no road or track through or along a lake's edge


@pytest.mark.parametrize("seed", SEEDS)
def test_streams_are_bridged(
    worlds: dict[int, TerrainMap], worlds_v1: dict[int, TerrainMap], seed: int
) -> None:
    """Thin water (streams) exists, and some drawn way crosses it: a road cell (mapping 1) or
    a passable cell, a bridge or a track's ford (mapping 2), has water on two opposite sides.
    (Under mapping 2 not every world has a main road or street over a stream.)"""
    t, t1 = worlds[seed], worlds_v1[seed]
    water = t.classes == TerrainClass.WATER
    assert (water & ~ndimage.binary_dilation(lake_cores(t), iterations=3)).sum() > 200
    ns = np.zeros_like(water)
    ew = np.zeros_like(water)
    ns[1:-1, :] = water[:-2, :] & water[2:, :]
    ew[:, 1:-1] = water[:, :-2] & water[:, 2:]
    way = t1.classes == TerrainClass.ROAD
    assert (way & (ns | ew)).any()
    assert (way & (ns | ew) & t.passable()).any()


@pytest.mark.parametrize("seed", SEEDS)
def test_buildings_stand_beside_roads_and_never_touch_water(
    worlds: dict[int, TerrainMap], worlds_v1: dict[int, TerrainMap], seed: int
) -> None:
    t = worlds[seed]
    building = t.classes == TerrainClass.BUILDING
    water = t.classes == TerrainClass.WATER
    way = worlds_v1[seed].classes == TerrainClass.ROAD  # roads and tracks
    assert not (ndimage.binary_dilation(water, structure=EIGHT) & building).any()
    assert not (building & way).any()
    dist_way_m = ndimage.distance_transform_edt(~way) * t.grid.cell_size_m
    assert float(dist_way_m[building].max()) <= 60.0  # farmsteads stand by their track
    # houses are small, separate rectangles: no component larger than 3 x 3 cells
    lab, k = ndimage.label(building, structure=EIGHT)
    assert k > 500
    assert int(np.bincount(lab.ravel())[1:].max()) <= 9
    # built-up land lies around the houses
    unknown = t.classes == TerrainClass.UNKNOWN
    near_unknown = ndimage.binary_dilation(unknown, structure=EIGHT, iterations=2)
    assert np.mean(near_unknown[building]) > 0.95


# ---- invariants over many seeds, on small worlds -------------------------------------------------
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(min_value=0, max_value=2**63 - 1))
def test_small_worlds_keep_the_guarantees(seed: int) -> None:
    t = generate_world(seed=seed, params=SMALL)
    t1 = generate_world(seed=seed, params=WorldGenParams(size_m=2000.0, road_mapping=1))
    assert t.grid.shape == (200, 200)
    for world in (t, t1):
        check_roads_connected_to_all_edges(world)
        check_passable_connected(world, min_share=1.0)
    way = t1.classes == TerrainClass.ROAD
    assert not ((t.classes == TerrainClass.ROAD) & ~way).any()
    np.testing.assert_array_equal(t.classes[~way], t1.classes[~way])


def test_world_without_lakes_and_streams() -> None:
    t = generate_world(
        seed=1, params=WorldGenParams(size_m=2000.0, n_lakes=(0, 0), n_streams=(0, 0))
    )
    assert TerrainClass.WATER not in t.present()
    check_roads_connected_to_all_edges(t)
    check_passable_connected(t, min_share=1.0)


# ---- validation --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"size_m": 0.0}, "size_m must be > 0"),
        ({"size_m": -5000.0}, "size_m must be > 0"),
        ({"size_m": float("nan")}, "finite"),
        ({"size_m": 800.0, "cell_size_m": 5.0}, "size_m must be >= 1000"),
        ({"cell_size_m": 0.0}, "cell_size_m must be > 0"),
        ({"cell_size_m": -10.0}, "cell_size_m must be > 0"),
        ({"cell_size_m": float("inf")}, "finite"),
        ({"cell_size_m": 100.0}, "cells a side"),
        ({"size_m": 50000.0, "cell_size_m": 1.0}, "cells a side"),
        ({"center_lat_deg": 88.0}, "UTM"),
        ({"n_villages": (3, 2)}, "n_villages"),
        ({"n_villages": (0, 2)}, "at least 1"),
        ({"n_lakes": (1.5, 2)}, "integers"),
        ({"forest_fraction": (0.6, 0.7)}, "add up"),
        ({"track_keep_prob": 1.5}, "probability"),
        ({"hedgerow_prob": 0.7, "grass_strip_prob": 0.7}, "hedgerow_prob"),
        ({"main_road_width_cells": 0}, "main_road_width_cells"),
        ({"building_size_cells_probs": (0.5, 0.4)}, "sum to 1"),
        ({"parcel_width_m": (0.0, 10.0)}, "parcel_width_m must be > 0"),
        ({"field_path_spacing_m": (0.0, 100.0)}, "field_path_spacing_m must be > 0"),
        ({"forest_road_spacing_m": -1.0}, "forest_road_spacing_m must be > 0"),
        ({"field_path_prob": 1.2}, "probability"),
        ({"untagged_parcel_prob": -0.1}, "probability"),
        ({"farmland_fraction": (0.3, 0.2)}, "farmland_fraction"),
        ({"road_mapping": 0}, "road_mapping must be 1 or 2"),
        ({"road_mapping": 3}, "road_mapping must be 1 or 2"),
        ({"road_mapping": 2.0}, "road_mapping must be 1 or 2"),
        ({"road_mapping": True}, "finite"),
    ],
)
def test_bad_params_raise_validation_error(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        WorldGenParams(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", [-1, 1.5, True, "3"])
def test_bad_seed_raises_validation_error(seed: object) -> None:
    with pytest.raises(ValidationError, match="seed"):
        generate_world(seed=seed, params=SMALL)  # type: ignore[arg-type]


def test_validation_error_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="cell_size_m"):
        WorldGenParams(cell_size_m=0.0)
