"""Grid: shape, cell size and UTM origin; world metres <-> cell [row, col] <-> WGS84 lat/lon.

Convention (one for the whole project): row 0 is the northern edge, col 0 the western edge,
cells are indexed ``[row, col]``. World coordinates are UTM metres (easting ``x``, northing
``y``) in the zone of the grid's CRS. ``origin_x_m``/``origin_y_m`` is the north-west corner of
cell ``[0, 0]``; the centre of cell ``[r, c]`` is at
``x = origin_x_m + (c + 0.5) * cell_size_m`` and ``y = origin_y_m - (r + 0.5) * cell_size_m``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import CRS, Transformer

from planners.errors import GridError

__all__ = ["Grid", "utm_crs_for"]


def utm_crs_for(lat_deg: float, lon_deg: float) -> str:
    """EPSG code string of the WGS84 / UTM zone containing ``(lat_deg, lon_deg)``."""
    if not (-80.0 <= lat_deg <= 84.0) or not (-180.0 <= lon_deg <= 180.0):
        raise GridError(f"no UTM zone for lat={lat_deg}, lon={lon_deg} (UTM covers -80..84 deg)")
    zone = min(int((lon_deg + 180.0) // 6.0) + 1, 60)
    return f"EPSG:{32600 + zone if lat_deg >= 0 else 32700 + zone}"


@lru_cache(maxsize=32)
def _to_wgs84(crs: str) -> Transformer:
    return Transformer.from_crs(CRS.from_user_input(crs), "EPSG:4326", always_xy=True)


@lru_cache(maxsize=32)
def _from_wgs84(crs: str) -> Transformer:
    return Transformer.from_crs("EPSG:4326", CRS.from_user_input(crs), always_xy=True)


@dataclass(frozen=True)
class Grid:
    """A north-up raster in a projected (UTM) CRS.

    Attributes
    ----------
    rows, cols : number of cells north-south and east-west.
    cell_size_m : edge length of a square cell, delta [m].
    crs : projected CRS of the world frame, e.g. ``"EPSG:32632"``.
    origin_x_m, origin_y_m : easting/northing of the north-west corner of cell [0, 0] [m].
    """

    rows: int
    cols: int
    cell_size_m: float
    crs: str
    origin_x_m: float
    origin_y_m: float

    def as_dict(self) -> dict[str, int | float | str]:
        """The fields as plain values (JSON-ready), in field order; :meth:`from_dict` reads it."""
        return {
            "rows": int(self.rows),
            "cols": int(self.cols),
            "cell_size_m": float(self.cell_size_m),
            "crs": str(self.crs),
            "origin_x_m": float(self.origin_x_m),
            "origin_y_m": float(self.origin_y_m),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Grid:
        """The grid :meth:`as_dict` wrote (a log's or the terrain cache's metadata)."""
        return cls(
            int(d["rows"]),
            int(d["cols"]),
            float(d["cell_size_m"]),
            str(d["crs"]),
            float(d["origin_x_m"]),
            float(d["origin_y_m"]),
        )

    def __post_init__(self) -> None:
        if int(self.rows) != self.rows or int(self.cols) != self.cols:
            raise GridError(f"grid shape must be integers, got {self.rows} x {self.cols}")
        if self.rows <= 0 or self.cols <= 0:
            raise GridError(f"grid shape must be positive, got {self.rows} x {self.cols}")
        if not (math.isfinite(self.cell_size_m) and self.cell_size_m > 0):
            raise GridError(
                f"cell size must be a positive number of metres, got {self.cell_size_m}"
            )
        if not (math.isfinite(self.origin_x_m) and math.isfinite(self.origin_y_m)):
            raise GridError("grid origin must be finite")
        try:
            crs = CRS.from_user_input(self.crs)
        except Exception as exc:  # pyproj raises its own CRSError
            raise GridError(f"unknown CRS {self.crs!r}: {exc}") from exc
        if not crs.is_projected:
            raise GridError(f"grid CRS must be projected (metres), {self.crs!r} is not")

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def centered_on(
        cls, lat_deg: float, lon_deg: float, *, size_m: float, cell_size_m: float
    ) -> Grid:
        """A square grid of side ``size_m`` centred on a WGS84 point, in that point's UTM zone."""
        crs = utm_crs_for(lat_deg, lon_deg)
        x, y = _from_wgs84(crs).transform(lon_deg, lat_deg)
        n = round(size_m / cell_size_m)
        half = n * cell_size_m / 2.0
        return cls(n, n, float(cell_size_m), crs, float(x) - half, float(y) + half)

    @classmethod
    def from_bbox(
        cls, *, south: float, west: float, north: float, east: float, cell_size_m: float
    ) -> Grid:
        """The smallest grid in the bbox centre's UTM zone that covers a lat/lon bbox."""
        if not (south < north and west < east):
            raise GridError(
                f"bbox must have south < north and west < east, got "
                f"south={south} north={north} west={west} east={east}"
            )
        crs = utm_crs_for((south + north) / 2.0, (west + east) / 2.0)
        lons = np.array([west, east, east, west, (west + east) / 2, (west + east) / 2])
        lats = np.array([south, south, north, north, south, north])
        xs, ys = _from_wgs84(crs).transform(lons, lats)
        x0, x1 = float(np.min(xs)), float(np.max(xs))
        y0, y1 = float(np.min(ys)), float(np.max(ys))
        cols = max(1, math.ceil((x1 - x0) / cell_size_m))
        rows = max(1, math.ceil((y1 - y0) / cell_size_m))
        return cls(rows, cols, float(cell_size_m), crs, x0, y1)

    # ---- properties ---------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def width_m(self) -> float:
        return self.cols * self.cell_size_m

    @property
    def height_m(self) -> float:
        return self.rows * self.cell_size_m

    @property
    def bounds_xy(self) -> tuple[float, float, float, float]:
        """``(min_x, min_y, max_x, max_y)`` of the grid's outer edges in world metres."""
        return (
            self.origin_x_m,
            self.origin_y_m - self.height_m,
            self.origin_x_m + self.width_m,
            self.origin_y_m,
        )

    def bbox_latlon(self) -> tuple[float, float, float, float]:
        """``(south, west, north, east)`` in degrees enclosing the whole grid."""
        x0, y0, x1, y1 = self.bounds_xy
        xs = np.array([x0, x1, x1, x0, (x0 + x1) / 2, (x0 + x1) / 2])
        ys = np.array([y0, y0, y1, y1, y0, y1])
        lats, lons = self.world_to_latlon(xs, ys)
        return (float(lats.min()), float(lons.min()), float(lats.max()), float(lons.max()))

    # ---- conversions (vectorised) -------------------------------------------------------
    def cell_to_world(
        self, rows: ArrayLike, cols: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Centres of cells ``[rows, cols]`` as world ``(x, y)`` [m]. Fractional indices allowed."""
        r = np.asarray(rows, dtype=np.float64)
        c = np.asarray(cols, dtype=np.float64)
        return (
            self.origin_x_m + (c + 0.5) * self.cell_size_m,
            self.origin_y_m - (r + 0.5) * self.cell_size_m,
        )

    def world_to_cell_float(
        self, x: ArrayLike, y: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Continuous ``(row, col)`` of world points; cell centres land on integers."""
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        return (
            (self.origin_y_m - ya) / self.cell_size_m - 0.5,
            (xa - self.origin_x_m) / self.cell_size_m - 0.5,
        )

    def world_to_cell(
        self, x: ArrayLike, y: ArrayLike, *, clip: bool = False
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Integer ``(row, col)`` of the cells containing world points.

        Points on the boundary between two cells go to the southern/eastern one, except on the
        grid's outer south/east edge, which belongs to the last row/column. With ``clip=False``
        a point outside the grid raises :class:`GridError`; with ``clip=True`` it is clamped.
        """
        if isinstance(x, (float, int)) and isinstance(y, (float, int)):
            # one point (the simulator and the controller ask per vehicle per step): the same
            # arithmetic in scalars, ~20x faster than through numpy
            cs = self._scalar_cell(float(x), float(y), clip)
            if cs is not None:
                return cs
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        if not (np.all(np.isfinite(xa)) and np.all(np.isfinite(ya))):
            raise GridError("world coordinates must be finite")
        c = np.floor((xa - self.origin_x_m) / self.cell_size_m).astype(np.intp)
        r = np.floor((self.origin_y_m - ya) / self.cell_size_m).astype(np.intp)
        # the outer east/south edges belong to the last column/row
        edge_x = np.abs(xa - (self.origin_x_m + self.width_m)) <= 1e-6
        edge_y = np.abs(ya - (self.origin_y_m - self.height_m)) <= 1e-6
        c = np.where((c == self.cols) & edge_x, c - 1, c)
        r = np.where((r == self.rows) & edge_y, r - 1, r)
        if clip:
            return np.clip(r, 0, self.rows - 1), np.clip(c, 0, self.cols - 1)
        outside = (r < 0) | (r >= self.rows) | (c < 0) | (c >= self.cols)
        if np.any(outside):
            i = int(np.flatnonzero(np.atleast_1d(outside))[0])
            px, py = (
                np.atleast_1d(np.broadcast_to(xa, outside.shape))[i],
                np.atleast_1d(np.broadcast_to(ya, outside.shape))[i],
            )
            raise GridError(
                f"point (x={px:.1f}, y={py:.1f}) is outside the grid "
                f"{self.bounds_xy} ({int(np.count_nonzero(outside))} point(s) outside)"
            )
        return r, c

    def _scalar_cell(self, x: float, y: float, clip: bool) -> tuple[np.intp, np.intp] | None:
        """:meth:`world_to_cell` of one finite point inside the grid (or any, with ``clip``);
        None for the cases the array path handles (the outer edges, and errors)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return None
        c = math.floor((x - self.origin_x_m) / self.cell_size_m)
        r = math.floor((self.origin_y_m - y) / self.cell_size_m)
        if clip:  # (a point on the outer east/south edge clamps to the last column/row)
            r = min(max(r, 0), self.rows - 1)
            c = min(max(c, 0), self.cols - 1)
        elif not (0 <= r < self.rows and 0 <= c < self.cols):
            return None
        return np.intp(r), np.intp(c)

    def contains_world(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.bool_]:
        """Whether world points lie inside the grid's outer edges (edges included)."""
        x0, y0, x1, y1 = self.bounds_xy
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        return np.asarray((xa >= x0) & (xa <= x1) & (ya >= y0) & (ya <= y1))

    def contains_cell(self, rows: ArrayLike, cols: ArrayLike) -> NDArray[np.bool_]:
        r = np.asarray(rows)
        c = np.asarray(cols)
        return np.asarray((r >= 0) & (r < self.rows) & (c >= 0) & (c < self.cols))

    def world_to_latlon(
        self, x: ArrayLike, y: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """WGS84 ``(lat_deg, lon_deg)`` of world points."""
        lon, lat = _to_wgs84(self.crs).transform(
            np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        )
        return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)

    def latlon_to_world(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World ``(x, y)`` [m] of WGS84 points."""
        x, y = _from_wgs84(self.crs).transform(
            np.asarray(lon_deg, dtype=np.float64), np.asarray(lat_deg, dtype=np.float64)
        )
        return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)

    def cell_to_latlon(
        self, rows: ArrayLike, cols: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.world_to_latlon(*self.cell_to_world(rows, cols))

    def latlon_to_cell(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, *, clip: bool = False
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        return self.world_to_cell(*self.latlon_to_world(lat_deg, lon_deg), clip=clip)

    def disc_window(
        self, x: float, y: float, radius_m: float
    ) -> tuple[slice, slice, NDArray[np.bool_]] | None:
        """Cells whose centres lie within ``radius_m`` of world point ``(x, y)``.

        Returns ``(row_slice, col_slice, mask)`` with ``mask`` the boolean disc over the window,
        or ``None`` if the disc covers no cell centre of the grid.
        """
        d = self.cell_size_m
        rf, cf = self.world_to_cell_float(x, y)
        rad = radius_m / d
        r0 = max(0, math.ceil(float(rf) - rad))
        r1 = min(self.rows - 1, math.floor(float(rf) + rad))
        c0 = max(0, math.ceil(float(cf) - rad))
        c1 = min(self.cols - 1, math.floor(float(cf) + rad))
        if r0 > r1 or c0 > c1:
            return None
        rr = np.arange(r0, r1 + 1, dtype=np.float64)[:, None] - float(rf)
        cc = np.arange(c0, c1 + 1, dtype=np.float64)[None, :] - float(cf)
        mask = rr * rr + cc * cc <= rad * rad
        if not mask.any():
            return None
        return slice(r0, r1 + 1), slice(c0, c1 + 1), mask

    def polygon_window(self, xy: ArrayLike) -> tuple[slice, slice, NDArray[np.bool_]] | None:
        """Cells whose centres lie inside a simple polygon of world vertices ``xy`` (K, 2),
        K >= 3, by the even-odd rule (the closing edge is implied).

        Returns ``(row_slice, col_slice, mask)`` over the polygon's bounding window, or
        ``None`` if it covers no cell centre of the grid.
        """
        pts = np.asarray(xy, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            raise GridError(f"a polygon needs (K >= 3, 2) vertices, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise GridError("polygon vertices must be finite")
        rf, cf = self.world_to_cell_float(pts[:, 0], pts[:, 1])
        rf, cf = np.asarray(rf, dtype=np.float64), np.asarray(cf, dtype=np.float64)
        r0 = max(0, math.ceil(float(rf.min())))
        r1 = min(self.rows - 1, math.floor(float(rf.max())))
        c0 = max(0, math.ceil(float(cf.min())))
        c1 = min(self.cols - 1, math.floor(float(cf.max())))
        if r0 > r1 or c0 > c1:
            return None
        rr = np.arange(r0, r1 + 1, dtype=np.float64)[:, None]
        cc = np.arange(c0, c1 + 1, dtype=np.float64)[None, :]
        inside = np.zeros((r1 - r0 + 1, c1 - c0 + 1), dtype=bool)
        for k in range(len(pts)):
            ra, ca = rf[k - 1], cf[k - 1]
            rb, cb = rf[k], cf[k]
            if ra == rb:
                continue  # a horizontal edge (in rows) never crosses a row's ray
            crosses = (ra > rr) != (rb > rr)
            c_at = ca + (rr - ra) * (cb - ca) / (rb - ra)
            inside ^= crosses & (cc < c_at)
        if not inside.any():
            return None
        return slice(r0, r1 + 1), slice(c0, c1 + 1), inside
