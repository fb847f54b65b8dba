"""Terrain classes and Table I parameters."""

from __future__ import annotations

import numpy as np
import pytest

from planners.errors import ValidationError
from planners.grid import Grid
from planners.terrain import DEFAULT_TERRAIN_PARAMS, TerrainClass, TerrainMap, TerrainTable


def test_table_one_values() -> None:
    t = DEFAULT_TERRAIN_PARAMS
    assert (t[TerrainClass.ROAD].delta_mu, t[TerrainClass.ROAD].speed_fraction) == (0.0, 1.0)
    assert t[TerrainClass.FOREST].delta_mu == -1.6 and t[TerrainClass.FOREST].sigma == 0.45
    assert t[TerrainClass.WETLAND].speed_fraction == 0.2
    assert t[TerrainClass.BUILDING].speed_fraction == 0.0 == t[TerrainClass.WATER].speed_fraction
    assert t[TerrainClass.BUILDING].delta_mu == 1.2 and t[TerrainClass.WATER].delta_mu == 0.8
    assert t[TerrainClass.UNKNOWN].speed_fraction == 0.6


def test_overrides_change_one_field() -> None:
    table = TerrainTable.from_overrides({"forest": {"speed_fraction": 0.1}, "Road": {"sigma": 0.2}})
    assert table.speed_fraction[TerrainClass.FOREST] == 0.1
    assert table.delta_mu[TerrainClass.FOREST] == -1.6
    assert table.sigma[TerrainClass.ROAD] == 0.2


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"lava": {"sigma": 1.0}}, "unknown terrain class 'lava'"),
        ({"forest": {"speed": 0.1}}, r"terrain.forest: unknown parameter\(s\) speed"),
        (
            {"forest": {"speed_fraction": 1.5}},
            r"terrain.forest: speed_fraction must be in \[0, 1\]",
        ),
        ({"forest": {"sigma": "high"}}, "terrain.forest: sigma must be a finite number"),
        ({"forest": 3}, "terrain.forest must be a table"),
    ],
)
def test_bad_overrides(overrides: dict[str, object], match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        TerrainTable.from_overrides(overrides)  # type: ignore[arg-type]


def test_terrain_map_layers() -> None:
    g = Grid(2, 2, 10.0, "EPSG:32632", 500000.0, 5000000.0)
    classes = np.array([[0, 5], [6, 8]], dtype=np.uint8)
    tm = TerrainMap(g, classes)
    np.testing.assert_allclose(tm.speed_fraction(), [[1.0, 0.15], [0.0, 0.6]])
    np.testing.assert_array_equal(tm.passable(), [[True, True], [False, True]])
    np.testing.assert_allclose(tm.prior_log_mean(-5.0), [[-5.0, -6.6], [-3.8, -4.8]])
    assert tm.shares()[TerrainClass.ROAD] == 0.25
    assert tm.present() == {
        TerrainClass.ROAD,
        TerrainClass.FOREST,
        TerrainClass.BUILDING,
        TerrainClass.UNKNOWN,
    }
    with pytest.raises(ValidationError, match="shape"):
        TerrainMap(g, np.zeros((3, 2), dtype=np.uint8))
    with pytest.raises(ValidationError, match="codes"):
        TerrainMap(g, np.full((2, 2), 9, dtype=np.uint8))
