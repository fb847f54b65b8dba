"""Tests of the procedural world: determinism, grid, connectivity, class shares, validation."""

from __future__ import annotations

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

# Share of the cells in each class that a default 5 km x 5 km world must have, as (low, high):
# the range of real OpenStreetMap 5 km x 5 km windows rasterised at 10 m by planners.osm
# (fractions of the cells):
#
#   class       Liechtenstein  North-Bayreuth  | Lauf (whole file, 3.4 x 4.4 km, town)
#   road            0.124          0.091       |   0.168
#   grassland       0.292          0.114       |   0.128
#   farmland        0.187          0.191       |   0.074
#   wetland         0.00002        0.00001     |   0
#   woodland        0.008          0.008       |   0.018
#   forest          0.243          0.391       |   0.032
#   building        0.040          0.008       |   0.074
#   water           0.013          0.013       |   0.012
#   unknown         0.093          0.185       |   0.493
#
# The ranges span the two countryside windows with some room on either side; the Lauf file
# is a town, not the peri-urban default. Real road shares include farm and forest tracks,
# field paths and footways, each drawn at least one 10 m cell wide, so the world has a dense
# track net. UNKNOWN is land with no land use in OpenStreetMap: built-up land between houses,
# gardens and much untagged countryside. Wetland is the exception: the real windows hold almost
# none (wetland is seldom mapped there), but the product spec asks for wetland along streams
# and Table I of the paper has a wetland class whose parameters the planner must meet, so the
# world keeps a little, along its streams and lake shores.
SHARE_RANGES: Mapping[TerrainClass, tuple[float, float]] = {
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

SEEDS = tuple(range(10))
SMALL = WorldGenParams(size_m=2000.0)  # 200 x 200 cells, for fast property tests


@pytest.fixture(scope="module")
def worlds() -> dict[int, TerrainMap]:
    return {seed: generate_world(seed=seed) for seed in SEEDS}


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


def test_other_size_and_cell() -> None:
    t = generate_world(seed=0, params=WorldGenParams(size_m=3000.0, cell_size_m=20.0))
    assert t.grid.shape == (150, 150)
    assert t.grid.cell_size_m == 20.0
    check_roads_connected_to_all_edges(t)
    check_passable_connected(t)


# ---- structure ---------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS)
def test_roads_form_one_component_reaching_every_edge(
    worlds: dict[int, TerrainMap], seed: int
) -> None:
    check_roads_connected_to_all_edges(worlds[seed])


@pytest.mark.parametrize("seed", SEEDS)
def test_passable_land_is_connected(worlds: dict[int, TerrainMap], seed: int) -> None:
    check_passable_connected(worlds[seed])


@pytest.mark.parametrize("seed", SEEDS)
def test_every_class_present(worlds: dict[int, TerrainMap], seed: int) -> None:
    assert worlds[seed].present() == set(TerrainClass)


@pytest.mark.parametrize("seed", SEEDS)
def test_class_shares_within_real_land_ranges(worlds: dict[int, TerrainMap], seed: int) -> None:
    shares = worlds[seed].shares()
    outside = {
        c.key: round(shares[c], 4)
        for c, (lo, hi) in SHARE_RANGES.items()
        if not lo <= shares[c] <= hi
    }
    assert not outside, f"seed {seed}: shares outside SHARE_RANGES: {outside}"


@pytest.mark.parametrize("seed", SEEDS)
def test_wetland_lies_along_streams_and_lakes(worlds: dict[int, TerrainMap], seed: int) -> None:
    t = worlds[seed]
    water = t.classes == TerrainClass.WATER
    wetland = t.classes == TerrainClass.WETLAND
    dist_water_m = ndimage.distance_transform_edt(~water) * t.grid.cell_size_m
    assert float(dist_water_m[wetland].max()) <= 130.0


@pytest.mark.parametrize("seed", SEEDS)
def test_lakes_exist_and_keep_clear_of_roads(worlds: dict[int, TerrainMap], seed: int) -> None:
    t = worlds[seed]
    cores = lake_cores(t)
    assert cores.sum() >= 100  # at least one real lake, not only streams
    dist = ndimage.distance_transform_edt(~cores)
    road = t.classes == TerrainClass.ROAD
    assert float(dist[road].min()) >= 2.0  # no road through or along the edge of a lake


@pytest.mark.parametrize("seed", SEEDS)
def test_streams_are_bridged(worlds: dict[int, TerrainMap], seed: int) -> None:
    """Thin water (streams) exists, and some road cell has water on two opposite sides."""
    t = worlds[seed]
    water = t.classes == TerrainClass.WATER
    assert (water & ~ndimage.binary_dilation(lake_cores(t), iterations=3)).sum() > 200
    road = t.classes == TerrainClass.ROAD
    ns = np.zeros_like(road)
    ew = np.zeros_like(road)
    ns[1:-1, :] = water[:-2, :] & water[2:, :]
    ew[:, 1:-1] = water[:, :-2] & water[:, 2:]
    assert (road & (ns | ew)).any()


@pytest.mark.parametrize("seed", SEEDS)
def test_buildings_stand_beside_roads_and_never_touch_water(
    worlds: dict[int, TerrainMap], seed: int
) -> None:
    t = worlds[seed]
    building = t.classes == TerrainClass.BUILDING
    water = t.classes == TerrainClass.WATER
    road = t.classes == TerrainClass.ROAD
    assert not (ndimage.binary_dilation(water, structure=EIGHT) & building).any()
    dist_road_m = ndimage.distance_transform_edt(~road) * t.grid.cell_size_m
    assert float(dist_road_m[building].max()) <= 60.0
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
    assert t.grid.shape == (200, 200)
    check_roads_connected_to_all_edges(t)
    check_passable_connected(t, min_share=1.0)
    assert not ((t.classes == TerrainClass.BUILDING) & (t.classes == TerrainClass.ROAD)).any()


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
