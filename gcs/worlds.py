"""Where a mission's terrain comes from: the procedural default, an OSM file, or a download.

:func:`mission_world` is the one place that turns a mission file into its world -- the terrain
and the UGV's start and goal cells -- so the GCS and the simulator (``SimWorld.from_mission``)
build the same one: it is a pure function of the file (and of the OSM file's content).

Start and goal: ``[ugv] start``/``goal`` snap to the nearest passable cell centre (an error when
that is more than :data:`SNAP_MAX_M` away). Without them the UGV starts on the road cell
nearest the point 10 % from the world's west and south edges and drives to the road cell
nearest the north-east counterpart (:func:`default_start_goal`); a goal given alone is paired
with the automatic start, and the automatic end is taken from the given end's connected
passable area. Experiment trials draw their pair at random instead (:func:`random_start_goal`:
road cells of the largest connected passable area, a given distance apart). Default homes: the
UGV's is its start, UAV ``k`` (file index) 60 m further east per index
(:meth:`MissionWorld.default_home_xy`).
"""

from __future__ import annotations

import logging
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np
import scipy.ndimage
from numpy.typing import NDArray

from planners.errors import OutriderError, ValidationError
from planners.grid import Grid
from planners.terrain import TerrainClass, TerrainMap, TerrainTable
from planners.worldgen import WorldGenParams, generate_world

if TYPE_CHECKING:
    from gcs.mission import MissionFile

__all__ = [
    "SNAP_MAX_M",
    "UAV_SPACING_M",
    "MissionWorld",
    "StartGoalError",
    "default_start_goal",
    "load_world",
    "mission_terrain",
    "mission_world",
    "parse_bbox",
    "parse_latlon",
    "pick_start_goal",
    "random_start_goal",
]

log = logging.getLogger(__name__)

SNAP_MAX_M = 200.0
"""A ``[ugv]`` start or goal may lie at most this far from a passable cell centre [m]."""
UAV_SPACING_M = 60.0
"""Default homes: vehicle ``i`` starts this much further east per index than the UGV [m]."""
_START_FRAC = (0.9, 0.1)  # (row, col) fractions: 10 % from the south and west edges
_GOAL_FRAC = (0.1, 0.9)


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


class _WorldGenSize(TypedDict, total=False):
    """The fields of ``WorldGenParams`` that :func:`load_world` may set."""

    size_m: float
    cell_size_m: float
    road_mapping: int


_CACHE: dict[tuple[Any, ...], TerrainMap] = {}
_CACHE_SIZE = 4


def load_world(
    *,
    seed: int | None = None,
    osm_file: str | Path | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    place: str | None = None,
    cell_size_m: float = 10.0,
    size_m: float | None = None,
    road_mapping: int = 2,
    on_warning: Any = None,
) -> TerrainMap:
    """The terrain of a mission: the one terrain loader of the GCS, the simulator and the
    experiments.

    * nothing or ``seed`` (+ ``size_m``, ``road_mapping``): the procedural default world
      (offline, deterministic by seed; 5 km unless ``size_m``; ``road_mapping`` 2, the team's,
      unless 1: see :attr:`planners.worldgen.WorldGenParams.road_mapping`);
    * ``osm_file`` (+ optional ``bbox``): an OpenStreetMap extract (.osm, .osm.bz2, .osm.gz,
      .osm.pbf), cropped to ``bbox`` when given;
    * ``bbox`` or ``place`` alone: downloaded from OpenStreetMap (needs the network).

    ``road_mapping`` applies to the procedural world only: OSM worlds are mapped by
    :mod:`planners.osm` (``TAG_MAPPING_VERSION``). ``on_warning`` receives the OSM reader's
    data warnings (default: ``warnings.warn``; a map from the disk cache says its warnings
    again). Cached twice: the last few maps are kept in memory (an OSM file by path, size and
    modification time, so an edited file is read again), and OSM-file and procedural maps on
    disk (:mod:`gcs.terrain_cache`: by content hash, window, cell size and the terrain code's
    version), so another process or a second run loads in a fraction of a second; treat the
    map as read-only.
    """
    stamp: tuple[Any, ...] = ()
    if osm_file is not None:
        try:
            st = os.stat(osm_file)
        except OSError as exc:
            raise ValidationError(f"{osm_file}: {exc.strerror or exc}") from None
        stamp = (st.st_mtime_ns, st.st_size)
    procedural = osm_file is None and bbox is None and place is None
    key = (seed, None if osm_file is None else str(osm_file), stamp, bbox, place, cell_size_m,
           size_m, road_mapping if procedural else None)  # fmt: skip
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    if place is None and (osm_file is not None or bbox is None):
        terrain = _load_cached(
            seed=seed, osm_file=osm_file, bbox=bbox, cell_size_m=cell_size_m,
            size_m=size_m, road_mapping=road_mapping, on_warning=on_warning,
        )  # fmt: skip
    else:  # a download: osmnx keeps its own HTTP cache
        terrain = _load_world(
            seed=seed, osm_file=osm_file, bbox=bbox, place=place, cell_size_m=cell_size_m,
            size_m=size_m, road_mapping=road_mapping, on_warning=on_warning,
        )  # fmt: skip
    while len(_CACHE) >= _CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = terrain
    return terrain


def _load_cached(
    *,
    seed: int | None,
    osm_file: str | Path | None,
    bbox: tuple[float, float, float, float] | None,
    cell_size_m: float,
    size_m: float | None,
    road_mapping: int,
    on_warning: Any,
) -> TerrainMap:
    """An OSM file's or the procedural world's terrain through the disk cache
    (:mod:`gcs.terrain_cache`)."""
    from gcs.terrain_cache import cached_terrain, file_sha256

    description: dict[str, Any]
    if osm_file is not None:
        try:
            digest = file_sha256(osm_file)
        except OSError as exc:
            raise ValidationError(f"{osm_file}: {exc.strerror or exc}") from None
        description = {
            "kind": "osm_file",
            "path": os.fspath(osm_file),
            "sha256": digest,
            "bbox": None if bbox is None else [float(v) for v in bbox],
            "cell_size_m": float(cell_size_m),
        }
    else:
        description = {
            "kind": "procedural",
            "seed": 0 if seed is None else int(seed),
            "size_m": None if size_m is None else float(size_m),
            "cell_size_m": float(cell_size_m),
            "road_mapping": int(road_mapping),
        }
    if on_warning is None and osm_file is not None:

        def on_warning(message: str) -> None:
            from planners.osm import OsmDataWarning  # imported only when there is one

            warnings.warn(message, OsmDataWarning, stacklevel=4)

    def make(warn: Any) -> TerrainMap:
        return _load_world(
            seed=seed, osm_file=osm_file, bbox=bbox, place=None, cell_size_m=cell_size_m,
            size_m=size_m, road_mapping=road_mapping, on_warning=warn,
        )  # fmt: skip

    return cached_terrain(description, make, on_warning or (lambda message: None))


def _load_world(
    *,
    seed: int | None,
    osm_file: str | Path | None,
    bbox: tuple[float, float, float, float] | None,
    place: str | None,
    cell_size_m: float,
    size_m: float | None,
    road_mapping: int,
    on_warning: Any,
) -> TerrainMap:
    if osm_file is not None:
        if place is not None:
            raise ValidationError("give an OSM file or a place name, not both")
        from planners.osm import load_osm_file  # heavy: osmnx

        return load_osm_file(osm_file, bbox=bbox, cell_size_m=cell_size_m, on_warning=on_warning)
    if bbox is not None or place is not None:
        from planners.osm import fetch_osm  # heavy: osmnx

        return fetch_osm(bbox=bbox, place=place, cell_size_m=cell_size_m)
    kw: _WorldGenSize = {"road_mapping": road_mapping}
    if cell_size_m != 10.0:
        kw["cell_size_m"] = cell_size_m
    if size_m is not None:
        kw["size_m"] = size_m
    params = WorldGenParams(**kw)
    return generate_world(seed=0 if seed is None else seed, params=params)


# ---- start and goal ------------------------------------------------------------------------


def _component_labels(passable: NDArray[np.bool_], *, corners: bool = False) -> NDArray[np.int32]:
    """Connected passable areas as the UGV planner drives them: side neighbours (a diagonal
    step needs both cells beside it passable, :mod:`planners.ugv`, so it never joins two
    areas that side steps do not). ``corners``: cells touching at a corner join too (the
    candidates of :func:`random_start_goal`, kept so for its earlier draws)."""
    structure = np.ones((3, 3), dtype=bool) if corners else None
    labels, _ = scipy.ndimage.label(passable, structure=structure)
    return np.asarray(labels, dtype=np.int32)


def _largest(labels: NDArray[np.int32]) -> NDArray[np.bool_]:
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return np.asarray(labels == int(np.argmax(sizes)))


def _pick(
    terrain: TerrainMap, frac: tuple[float, float], passable: NDArray[np.bool_]
) -> tuple[int, int] | None:
    """The road cell of ``passable`` nearest the grid point at ``frac`` (else any cell)."""
    g = terrain.grid
    road = passable & (terrain.classes == TerrainClass.ROAD)
    r, c = frac[0] * g.rows, frac[1] * g.cols
    cell = terrain.nearest_cell(r, c, road) or terrain.nearest_cell(r, c, passable)
    return None if cell is None else (int(cell[0]), int(cell[1]))


def default_start_goal(
    terrain: TerrainMap, table: TerrainTable | None = None
) -> tuple[tuple[int, int], tuple[int, int]]:
    """The automatic UGV start and goal: the road cells nearest the points 10 % from the
    south-west and north-east corners. Should those two lie in different connected passable
    areas, both are taken from the largest one instead."""
    passable = terrain.passable(table)
    start, goal = _pick(terrain, _START_FRAC, passable), _pick(terrain, _GOAL_FRAC, passable)
    if start is None or goal is None:
        raise ValidationError(f"{terrain.source or 'the world'} has no passable cell")
    labels = _component_labels(passable)
    if labels[start] != labels[goal]:
        main = _largest(labels)
        start, goal = _pick(terrain, _START_FRAC, main), _pick(terrain, _GOAL_FRAC, main)
        assert start is not None and goal is not None
    return start, goal


def random_start_goal(
    terrain: TerrainMap,
    rng: np.random.Generator,
    distance_m: tuple[float, float],
    table: TerrainTable | None = None,
) -> tuple[tuple[int, int], tuple[int, int]]:
    """A random UGV start and goal (an experiment trial's draw): two road cells of the largest
    connected passable area (cells touching at a corner counted as joined; any of its cells
    when it has no road) whose centres lie ``distance_m = (low, high)`` metres apart and that
    the UGV can drive between (joined by side steps), drawn from ``rng`` by rejection (up to
    10,000 pairs; :class:`ValidationError` when none fits)."""
    passable = terrain.passable(table)
    main = _largest(_component_labels(passable, corners=True))
    drivable = _component_labels(passable)  # a pair must be joined as the planner drives
    road = main & (terrain.classes == TerrainClass.ROAD)
    rr, cc = np.nonzero(road if road.any() else main)
    lo, hi = distance_m
    for _ in range(10_000):
        i, j = rng.integers(len(rr), size=2)
        d = math.hypot(rr[i] - rr[j], cc[i] - cc[j]) * terrain.grid.cell_size_m
        if lo <= d <= hi and drivable[rr[i], cc[i]] == drivable[rr[j], cc[j]]:
            return (int(rr[i]), int(cc[i])), (int(rr[j]), int(cc[j]))
    raise ValidationError(f"no start/goal pair {lo:.0f}-{hi:.0f} m apart in this world")


def _snap(
    terrain: TerrainMap, latlon: tuple[float, float], passable: NDArray[np.bool_]
) -> tuple[tuple[int, int], float]:
    """The passable cell whose centre is nearest ``latlon``, and that distance [m]."""
    g = terrain.grid
    x, y = g.latlon_to_world(*latlon)
    rf, cf = g.world_to_cell_float(x, y)
    cell = terrain.nearest_cell(float(rf), float(cf), passable)
    if cell is None:
        raise ValidationError(f"{terrain.source or 'the world'} has no passable cell")
    d = math.hypot(float(rf) - cell[0], float(cf) - cell[1]) * g.cell_size_m
    return (int(cell[0]), int(cell[1])), d


# ---- the world of a mission ----------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MissionWorld:
    """The terrain of a mission and the UGV's task on it.

    terrain : the terrain map (its grid is the mission's world frame).
    start_cell, goal_cell : UGV start and goal ``[row, col]``.
    source : where it came from, in words (``procedural world seed=0 size=5000 m``, ...).
    table : the terrain class table the mission uses (``[terrain]``).
    """

    terrain: TerrainMap
    start_cell: tuple[int, int]
    goal_cell: tuple[int, int]
    source: str
    table: TerrainTable

    @property
    def grid(self) -> Grid:
        return self.terrain.grid

    def default_home_xy(self, index: int) -> tuple[float, float]:
        """World ``(x, y)`` of vehicle ``index``'s default home: the UGV's start cell centre,
        moved :data:`UAV_SPACING_M` east per index."""
        x, y = self.grid.cell_to_world(*self.start_cell)
        return float(x) + UAV_SPACING_M * index, float(y)

    def default_home_latlon(self, index: int) -> tuple[float, float]:
        lat, lon = self.grid.world_to_latlon(*self.default_home_xy(index))
        return float(lat), float(lon)

    def home_latlon(self, m: MissionFile, index: int) -> tuple[float, float]:
        """Vehicle ``index``'s home: the file's ``home``, else the default one."""
        home = m.vehicles[index].home
        return home if home is not None else self.default_home_latlon(index)


def mission_terrain(m: MissionFile) -> TerrainMap:
    """The terrain of ``m``'s ``[world]`` (:func:`load_world`, cached; treat the map as
    read-only). Errors name the file and ``world``."""
    w = m.world
    try:
        if w.kind == "procedural":
            terrain = load_world(
                seed=w.seed,
                size_m=w.size_m,
                cell_size_m=w.cell_size_m,
                road_mapping=w.road_mapping,
            )
        elif w.kind == "osm_file":
            terrain = load_world(
                osm_file=w.osm,
                bbox=w.bbox,
                cell_size_m=w.cell_size_m,
                on_warning=lambda msg: log.warning("%s: %s", m.source, msg),
            )
        else:
            terrain = load_world(bbox=w.bbox, place=w.place, cell_size_m=w.cell_size_m)
    except OutriderError as exc:
        where = {"procedural": "world", "osm_file": "world.osm"}.get(w.kind, "world")
        if w.kind == "procedural":
            named = [k for k in ("size_m", "cell_size_m", "road_mapping", "seed") if k in str(exc)]
            where = f"world.{named[0]}" if named else where
        raise m.fail(where, str(exc)) from None
    return terrain


class StartGoalError(ValidationError):
    """A UGV start or goal that does not fit the world; ``key`` names it (``ugv.start``,
    ``ugv.goal``, or ``world`` for the automatic pair)."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}")
        self.key, self.problem = key, problem


def pick_start_goal(
    terrain: TerrainMap,
    start: tuple[float, float] | None = None,
    goal: tuple[float, float] | None = None,
    table: TerrainTable | None = None,
) -> tuple[tuple[int, int], tuple[int, int]]:
    """The UGV's start and goal cells from a given ``(lat, lon)`` start and/or goal (see the
    module docstring): each snaps to the nearest passable cell centre within
    :data:`SNAP_MAX_M`; a missing end is the automatic one, taken from the given end's
    connected area; neither given: :func:`default_start_goal`. Raises
    :class:`StartGoalError` naming the end that does not fit."""
    passable = terrain.passable(table)
    if not passable.any():
        raise StartGoalError("world", f"{terrain.source}: no passable cell (the UGV cannot drive)")
    if start is None and goal is None:
        try:
            return default_start_goal(terrain, table)
        except ValidationError as exc:
            raise StartGoalError("world", str(exc)) from None
    labels = _component_labels(passable)
    given: dict[str, tuple[int, int]] = {}
    for key, latlon in (("ugv.start", start), ("ugv.goal", goal)):
        if latlon is None:
            continue
        cell, d = _snap(terrain, latlon, passable)
        if d > SNAP_MAX_M:
            inside = bool(terrain.grid.contains_world(*terrain.grid.latlon_to_world(*latlon)))
            where = "" if inside else f", outside the world {_fmt_bbox(terrain)}"
            raise StartGoalError(
                key,
                f"[{latlon[0]:g}, {latlon[1]:g}] is {d:.0f} m from the nearest passable cell "
                f"(at most {SNAP_MAX_M:.0f} m){where}",
            )
        given[key] = cell
    if "ugv.start" in given and "ugv.goal" in given:
        a, b = given["ugv.start"], given["ugv.goal"]
        if a == b:
            raise StartGoalError("ugv.goal", f"snaps to the start's cell {a}")
        if labels[a] != labels[b]:
            raise StartGoalError(
                "ugv.goal",
                "cannot be reached from ugv.start (they lie in different connected areas of "
                "passable terrain)",
            )
        return a, b
    key, cell = next(iter(given.items()))
    area = labels == labels[cell]
    frac = _GOAL_FRAC if key == "ugv.start" else _START_FRAC
    other = _pick(terrain, frac, area & ~_one(area.shape, cell))
    if other is None:
        raise StartGoalError(key, f"cell {cell} is not connected to any other passable cell")
    return (cell, other) if key == "ugv.start" else (other, cell)


def mission_world(m: MissionFile) -> MissionWorld:
    """The world of a mission file: terrain, UGV start and goal (see the module docstring).

    Deterministic: the GCS and the simulator get the same terrain, start and goal. Raises
    :class:`~gcs.mission.MissionFileError` naming the file and key (``world``, ``ugv.start``,
    ``ugv.goal``) when the world cannot be built or the UGV's task does not fit it.
    """
    terrain = mission_terrain(m)
    table = m.terrain_table
    try:
        start, goal = pick_start_goal(terrain, m.ugv_start, m.ugv_goal, table)
    except StartGoalError as exc:
        raise m.fail(exc.key, exc.problem) from None
    return MissionWorld(terrain, start, goal, m.world.describe(), table)


def _one(shape: tuple[int, ...], cell: tuple[int, int]) -> NDArray[np.bool_]:
    mask = np.zeros(shape, dtype=bool)
    mask[cell] = True
    return mask


def _fmt_bbox(terrain: TerrainMap) -> str:
    s, w, n, e = terrain.grid.bbox_latlon()
    return f"[{s:.5f}, {w:.5f}, {n:.5f}, {e:.5f}]"
