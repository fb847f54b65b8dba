"""Grid conversions: world <-> cell <-> lat/lon, edges included."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planners.errors import GridError
from planners.grid import Grid, utm_crs_for


@pytest.fixture(scope="module")
def grid() -> Grid:
    return Grid.centered_on(49.52, 11.28, size_m=5000.0, cell_size_m=10.0)


def test_centered_grid_shape_and_crs(grid: Grid) -> None:
    assert grid.shape == (500, 500)
    assert grid.crs == "EPSG:32632"
    lat, lon = grid.world_to_latlon(*grid.cell_to_world(249.5, 249.5))
    assert lat == pytest.approx(49.52, abs=1e-9)
    assert lon == pytest.approx(11.28, abs=1e-9)


def test_cell_world_round_trip_every_edge_cell(grid: Grid) -> None:
    r = np.concatenate([np.zeros(500), np.full(500, 499), np.arange(500), np.arange(500)])
    c = np.concatenate([np.arange(500), np.arange(500), np.zeros(500), np.full(500, 499)])
    x, y = grid.cell_to_world(r, c)
    r2, c2 = grid.world_to_cell(x, y)
    np.testing.assert_array_equal(r2, r)
    np.testing.assert_array_equal(c2, c)


def test_latlon_round_trip(grid: Grid) -> None:
    rng = np.random.default_rng(3)
    r = rng.integers(0, 500, 2000)
    c = rng.integers(0, 500, 2000)
    lat, lon = grid.cell_to_latlon(r, c)
    r2, c2 = grid.latlon_to_cell(lat, lon)
    np.testing.assert_array_equal(r2, r)
    np.testing.assert_array_equal(c2, c)
    x, y = grid.cell_to_world(r, c)
    x2, y2 = grid.latlon_to_world(lat, lon)
    np.testing.assert_allclose(x2, x, atol=1e-6)
    np.testing.assert_allclose(y2, y, atol=1e-6)


def test_orientation_row0_north_col0_west(grid: Grid) -> None:
    lat_n, _ = grid.cell_to_latlon(0, 250)
    lat_s, _ = grid.cell_to_latlon(499, 250)
    _, lon_w = grid.cell_to_latlon(250, 0)
    _, lon_e = grid.cell_to_latlon(250, 499)
    assert lat_n > lat_s and lon_e > lon_w


def test_outer_edges_belong_to_the_grid(grid: Grid) -> None:
    x0, y0, x1, y1 = grid.bounds_xy
    r, c = grid.world_to_cell([x0, x1, x1, x0], [y1, y1, y0, y0])
    assert r.tolist() == [0, 0, 499, 499]
    assert c.tolist() == [0, 499, 499, 0]


def test_outside_point_raises_or_clips(grid: Grid) -> None:
    _x0, y0, x1, y1 = grid.bounds_xy
    with pytest.raises(GridError, match="outside the grid"):
        grid.world_to_cell(x1 + 1.0, y1 - 5.0)
    r, c = grid.world_to_cell(x1 + 100.0, y0 - 100.0, clip=True)
    assert (int(r), int(c)) == (499, 499)
    with pytest.raises(GridError, match="finite"):
        grid.world_to_cell(np.nan, 0.0)


def test_one_point_and_arrays_give_the_same_cells(grid: Grid) -> None:
    # world_to_cell has a scalar path (per vehicle per step); it must agree with the array
    # path everywhere: inside, on cell boundaries, on the outer edges, outside (raise / clip)
    x0, y0, x1, y1 = grid.bounds_xy
    rng = np.random.default_rng(5)
    edge_x = [x0, x1, x0 + 10.0 * 17, x1 + 1e-7, x1 - 1e-7]
    edge_y = [y1, y0, y1 - 10.0 * 9, y0 - 1e-7, y0 + 1e-7]
    xs = [*rng.uniform(x0 - 30, x1 + 30, 3000), *edge_x]
    ys = [*rng.uniform(y0 - 30, y1 + 30, 3000), *edge_y]
    for x, y in itertools.product(edge_x, edge_y):
        xs.append(x)
        ys.append(y)
    for clip in (False, True):
        for x, y in zip(xs, ys, strict=True):
            assert cells_or_error(grid, float(x), float(y), clip) == cells_or_error(
                grid, np.array([x]), np.array([y]), clip
            ), (x, y, clip)


def cells_or_error(grid: Grid, x: object, y: object, clip: bool) -> tuple[int, int] | str:
    try:
        r, c = grid.world_to_cell(x, y, clip=clip)  # type: ignore[arg-type]
    except GridError as exc:
        return str(exc)
    return int(np.ravel(r)[0]), int(np.ravel(c)[0])


def test_from_bbox_covers_bbox() -> None:
    g = Grid.from_bbox(south=47.1834, west=9.5041, north=47.2286, east=9.5702, cell_size_m=10.0)
    assert g.crs == "EPSG:32632"
    assert 480 <= g.rows <= 520 and 480 <= g.cols <= 520
    s, w, n, e = g.bbox_latlon()
    assert s <= 47.1834 and w <= 9.5041 and n >= 47.2286 and e >= 9.5702


def test_utm_zone_selection() -> None:
    assert utm_crs_for(47.2, 9.5) == "EPSG:32632"
    assert utm_crs_for(-33.9, 151.2) == "EPSG:32756"
    with pytest.raises(GridError):
        utm_crs_for(89.0, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rows": 0}, "positive"),
        ({"cell_size_m": -1.0}, "cell size"),
        ({"cell_size_m": float("nan")}, "cell size"),
        ({"crs": "EPSG:4326"}, "projected"),
        ({"crs": "not a crs"}, "unknown CRS"),
    ],
)
def test_bad_grid_rejected(kwargs: dict[str, object], match: str) -> None:
    base: dict[str, object] = dict(
        rows=10, cols=10, cell_size_m=10.0, crs="EPSG:32632", origin_x_m=0.0, origin_y_m=0.0
    )
    base.update(kwargs)
    with pytest.raises(GridError, match=match):
        Grid(**base)  # type: ignore[arg-type]


def test_disc_window(grid: Grid) -> None:
    x, y = grid.cell_to_world(100, 100)
    rs, cs, mask = grid.disc_window(float(x), float(y), 200.0)  # type: ignore[misc]
    rr, cc = np.nonzero(mask)
    wx, wy = grid.cell_to_world(rr + rs.start, cc + cs.start)
    assert np.all(np.hypot(wx - x, wy - y) <= 200.0 + 1e-9)
    # every cell centre within the radius is in the window
    assert mask.sum() == sum(
        1 for dr in range(-25, 26) for dc in range(-25, 26) if (dr * dr + dc * dc) * 100 <= 40000
    )
    # a disc at the corner is clipped to the grid
    x0, _, _, y1 = grid.bounds_xy
    rs, cs, mask = grid.disc_window(x0, y1, 50.0)  # type: ignore[misc]
    assert rs.start == 0 and cs.start == 0 and mask.shape == (5, 5)
    assert grid.disc_window(x0 - 1000.0, y1, 50.0) is None


def test_a_grid_round_trips_through_its_dict() -> None:
    g = Grid(4, 6, 10.0, "EPSG:32632", 650_000.0, 5_480_000.0)
    assert Grid.from_dict(g.as_dict()) == g
    assert list(g.as_dict()) == ["rows", "cols", "cell_size_m", "crs", "origin_x_m", "origin_y_m"]
