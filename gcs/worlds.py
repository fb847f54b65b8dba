"""Where a mission's terrain comes from: the procedural default, an OSM file, or a download."""

from __future__ import annotations

import math
from pathlib import Path

from planners.errors import ValidationError
from planners.terrain import TerrainMap

__all__ = ["load_world", "parse_bbox", "parse_latlon"]


def parse_bbox(text: str) -> tuple[float, float, float, float]:
    """``"S,W,N,E"`` in degrees -> (south, west, north, east), validated."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 4:
        raise ValidationError(f"bbox must be 'south,west,north,east' in degrees, got {text!r}")
    try:
        s, w, n, e = (float(p) for p in parts)
    except ValueError:
        raise ValidationError(f"bbox must hold four numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in (s, w, n, e)):
        raise ValidationError(f"bbox must be finite, got {text!r}")
    if not (-90 <= s < n <= 90 and -180 <= w < e <= 180):
        raise ValidationError(
            f"bbox needs -90 <= south < north <= 90 and -180 <= west < east <= 180, got {text!r}"
        )
    return (s, w, n, e)


def parse_latlon(text: str) -> tuple[float, float]:
    """``"LAT,LON"`` in degrees, validated."""
    parts = [p.strip() for p in text.split(",")]
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        raise ValidationError(f"expected 'lat,lon' in degrees, got {text!r}") from None
    if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
        raise ValidationError(f"lat,lon out of range: {text!r}")
    return (lat, lon)


def load_world(
    *,
    seed: int | None = None,
    osm_file: str | Path | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    place: str | None = None,
    cell_size_m: float = 10.0,
) -> TerrainMap:
    """The terrain of a mission.

    * nothing or ``seed``: the procedural default world (offline, deterministic by seed);
    * ``osm_file`` (+ optional ``bbox``): an OpenStreetMap extract (.osm, .osm.bz2, .osm.gz,
      .osm.pbf), cropped to ``bbox`` when given;
    * ``bbox`` or ``place`` alone: downloaded from OpenStreetMap (needs the network).
    """
    if osm_file is not None:
        if place is not None:
            raise ValidationError("give an OSM file or a place name, not both")
        from planners.osm import load_osm_file

        return load_osm_file(osm_file, bbox=bbox, cell_size_m=cell_size_m)
    if bbox is not None or place is not None:
        from planners.osm import fetch_osm

        return fetch_osm(bbox=bbox, place=place, cell_size_m=cell_size_m)
    from planners.worldgen import WorldGenParams, generate_world

    params = WorldGenParams(cell_size_m=cell_size_m) if cell_size_m != 10.0 else WorldGenParams()
    return generate_world(seed=0 if seed is None else seed, params=params)
