"""Mission files v2 (gcs/mission.py, gcs/worlds.py): world sources, the UGV's task, planner
parameters, signing keys, the controller's view; every shipped mission loads."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import osmnx
import pytest

import gcs.worlds as worlds
from gcs.controller import ControllerConfig, Method
from gcs.experiments.spec import load_experiment
from gcs.mission import (
    MissionFile,
    MissionFileError,
    controller_config,
    controller_order,
    controller_vehicles,
    load_mission,
    parse_mission,
    uav_vehicles,
    ugv_vehicle,
)
from gcs.worlds import SNAP_MAX_M, MissionWorld, default_start_goal, mission_world
from missions import experiment_names, experiment_path, mission_path
from planners.coordination import Regime
from planners.grid import Grid
from planners.reward import RewardKind
from planners.terrain import TerrainClass, TerrainMap

MISSIONS = Path(mission_path("default")).parent
OSM_DIR = Path(os.environ.get("OUTRIDER_OSM_DIR", Path(__file__).parents[3] / "shared" / "osm"))
LI_FILE = OSM_DIR / "liechtenstein-2021-10-28.osm.pbf"
SMALL = "[world]\nseed = 1\nsize_m = 1500.0\n"
UGV = "[[vehicles]]\ntype = 'ugv'\n"
UAV = "[[vehicles]]\ntype = 'fixed_wing'\n"


def write(tmp_path: Path, text: str, name: str = "m.toml") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


def load(tmp_path: Path, text: str) -> MissionFile:
    return load_mission(write(tmp_path, text))


def shipped(name: str) -> MissionFile:
    """A shipped mission; the OSM example with its extract replaced by the shared copy."""
    path = MISSIONS / f"{name}.toml"
    data = tomllib.loads(path.read_text())
    if "osm" in data.get("world", {}):
        if not LI_FILE.is_file():
            pytest.skip(f"OSM extract {LI_FILE} not found (set OUTRIDER_OSM_DIR)")
        data["world"]["osm"] = str(LI_FILE)
    return parse_mission(data, source=str(path), base_dir=path.parent)


# ---- shipped files ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(p.stem for p in MISSIONS.glob("*.toml")))
def test_every_shipped_mission_loads(name: str) -> None:
    m = shipped(name)
    assert m.version == 2
    team = 24 if name == "liechtenstein_country" else 3
    assert ugv_vehicle(m).type == "ugv" and len(uav_vehicles(m)) == team
    assert m.planner.method is Method.EXPOSURE


def test_the_whole_country_mission_is_one_world_with_a_road_route() -> None:
    """missions/liechtenstein_country.toml: the whole extract (no bbox), the UGV from Triesen
    to Schaan on one connected road network, 24 UAVs planning in turn."""
    m = shipped("liechtenstein_country")
    assert m.world.bbox is None and m.planner.max_plans_per_step == 3
    w = mission_world(m)
    assert w.grid.rows * w.grid.cols > 3_000_000
    c = controller_config(m, w)
    assert c.n_uavs == 24 and c.max_plans_per_step == 3
    assert c.route_in_background and c.plans_in_background
    assert w.terrain.classes[w.start_cell] == TerrainClass.ROAD
    assert w.terrain.classes[w.goal_cell] == TerrainClass.ROAD


@pytest.mark.parametrize("name", experiment_names())
def test_every_shipped_experiment_still_loads(name: str) -> None:
    assert load_experiment(experiment_path(name)).conditions


def test_the_default_mission_writes_out_the_controller_defaults() -> None:
    m = load_mission(mission_path("default"))
    w = mission_world(m)
    assert controller_config(m, w) == ControllerConfig(w.start_cell, w.goal_cell)
    # the road cells nearest the points 10 % from the SW and NE corners of seed 0 under road
    # mapping 2 (main roads and streets; under mapping 1, tracks included: (440, 47), (49, 450))
    assert (w.start_cell, w.goal_cell) == ((326, 171), (82, 412))
    assert w.source == "procedural world seed=0 size=5000 m"


def test_the_osm_example_points_at_a_path_to_replace() -> None:
    data = tomllib.loads((MISSIONS / "osm_liechtenstein.toml").read_text())
    assert data["world"]["osm"].startswith("~")  # not shipped: the user's own extract
    with pytest.raises(MissionFileError, match=r"osm_liechtenstein\.toml: world\.osm: .*no such"):
        parse_mission(data, source="osm_liechtenstein.toml", base_dir=MISSIONS)
    m = shipped("osm_liechtenstein")  # skips without the shared extract
    assert m.world.kind == "osm_file" and m.world.bbox == (47.1834, 9.5041, 47.2286, 9.5702)
    assert m.ugv_start == (47.19, 9.515) and m.ugv_goal == (47.222, 9.56)


@pytest.mark.slow
def test_the_osm_example_builds_its_world() -> None:
    m = shipped("osm_liechtenstein")
    w = mission_world(m)
    g = w.grid
    assert abs(g.width_m - 5000) < 300 and abs(g.height_m - 5000) < 300
    for cell, latlon in ((w.start_cell, m.ugv_start), (w.goal_cell, m.ugv_goal)):
        assert w.terrain.passable()[cell]
        x, y = g.latlon_to_world(*latlon)
        cx, cy = g.cell_to_world(*cell)
        assert math.hypot(float(x - cx), float(y - cy)) < 20.0


def test_the_sitl_example_homes_are_the_worlds_defaults_and_its_commands_match() -> None:
    m = shipped("ardupilot_sitl")
    w = mission_world(m)
    assert [v.endpoint for v in m.vehicles] == [f"tcp:127.0.0.1:{5760 + 10 * i}" for i in range(4)]
    assert [(v.type, v.autopilot, v.sysid) for v in m.vehicles] == [
        ("ugv", "ardupilot", 1), *[("fixed_wing", "ardupilot", k) for k in (2, 3, 4)]
    ]  # fmt: skip
    text = (MISSIONS / "ardupilot_sitl.toml").read_text()
    commands = re.findall(
        r"sim_vehicle\.py -v (\w+) -I(\d) --sysid (\d) .*--custom-location=([\d.]+),([\d.]+),"
        r"([\d.]+),0",
        text,
    )
    assert len(commands) == 4
    for i, (v, (kind, inst, sysid, lat, lon, alt)) in enumerate(
        zip(m.vehicles, commands, strict=True)
    ):
        assert kind == ("Rover" if v.type == "ugv" else "Plane")
        assert (int(inst), int(sysid)) == (i, v.sysid)
        assert v.home == (float(lat), float(lon)) and v.home_alt_m == float(alt)
        assert v.home == pytest.approx(w.default_home_latlon(i), abs=1e-7)


# ---- [world] -----------------------------------------------------------------------------


def test_world_sources(tmp_path: Path) -> None:
    (tmp_path / "maps").mkdir()
    osm = tmp_path / "maps" / "x.osm"
    osm.write_text("<osm/>")
    m = load(tmp_path, "[world]\nosm = 'maps/x.osm'\nbbox = [47.0, 9.0, 47.1, 9.1]\n" + UGV)
    assert m.world.kind == "osm_file" and m.world.osm == osm.resolve()
    assert m.world.bbox == (47.0, 9.0, 47.1, 9.1)
    m = load(tmp_path, "[world]\nbbox = [47.0, 9.0, 47.1, 9.1]\ncell_size_m = 20\n" + UGV)
    assert (m.world.kind, m.world.cell_size_m, m.world.place) == ("download", 20.0, None)
    m = load(tmp_path, "[world]\nplace = ' Vaduz '\n" + UGV)
    assert (m.world.kind, m.world.place) == ("download", "Vaduz")
    m = load(tmp_path, SMALL + UGV)
    assert (m.world.kind, m.world_seed, m.world_size_m) == ("procedural", 1, 1500.0)
    assert m.world.road_mapping == 2
    m = load(tmp_path, "[world]\nseed = 1\nroad_mapping = 1\n" + UGV)
    assert (m.world.kind, m.world.road_mapping) == ("procedural", 1)
    assert m.world.describe() == "procedural world seed=1 size=5000 m road_mapping=1"


def test_the_road_mapping_reaches_the_world(tmp_path: Path) -> None:
    text = "[world]\nseed = 1\nsize_m = 1500.0\n"
    w2 = mission_world(load(tmp_path, text + UGV))
    w1 = mission_world(load(tmp_path, text + "road_mapping = 1\n" + UGV))
    assert w1.terrain is not w2.terrain  # the cache tells the two apart
    road1 = w1.terrain.classes == TerrainClass.ROAD
    road2 = w2.terrain.classes == TerrainClass.ROAD
    assert road2.sum() < road1.sum() and not (road2 & ~road1).any()


def test_osm_paths_expand_the_home_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "x.osm.pbf").write_bytes(b"")
    m = load(tmp_path, "[world]\nosm = '~/x.osm.pbf'\n" + UGV)
    assert m.world.osm == tmp_path / "x.osm.pbf"


@pytest.mark.parametrize(
    ("world", "message"),
    [
        ("osm = 'a.osm'\nplace = 'Vaduz'", r"world\.place: conflicts with world\.osm"),
        ("bbox = [47.0, 9.0, 47.1, 9.1]\nplace = 'V'", r"world\.place: conflicts with world\.bbox"),
        ("seed = 2\nosm = 'a.osm'", r"world\.seed: conflicts with world\.osm"),
        ("size_m = 2e3\nbbox = [47.0, 9.0, 47.1, 9.1]", r"world\.size_m: conflicts with world\.bb"),
        ("road_mapping = 1\nosm = 'a.osm'", r"world\.road_mapping: conflicts with world\.osm"),
        ("road_mapping = 3", r"world\.road_mapping: 3 is not in 1\.\.2"),
        ("road_mapping = 'v2'", r"world\.road_mapping: must be an integer"),
        ("osm = 'nowhere.osm'", r"world\.osm: .*nowhere\.osm: no such file"),
        ("osm = ''", r"world\.osm: must be a path"),
        ("bbox = [47.1, 9.0, 47.0, 9.1]", r"world\.bbox: needs -90 <= south < north"),
        ("bbox = [47.0, 9.0, 47.1]", r"world\.bbox: must be \[south, west, north, east\]"),
        ("place = 3", r"world\.place: must be a place name"),
        ("cell_size_m = 0", r"world\.cell_size_m: 0 is not in 1\.\.1000"),
        ("map = 'x'", r"world\.map: unknown key \(known: bbox, cell_size_m, osm, place, road_m"),
    ],
)  # fmt: skip
def test_world_errors(tmp_path: Path, world: str, message: str) -> None:
    with pytest.raises(MissionFileError, match=r"m\.toml: " + message):
        load(tmp_path, f"[world]\n{world}\n" + UGV)


def test_a_download_fails_clearly_offline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def offline(*args: Any, **kwargs: Any) -> Any:
        raise ConnectionError("Name or service not known")

    monkeypatch.setattr(osmnx, "features_from_bbox", offline)
    monkeypatch.setattr(osmnx, "geocode_to_gdf", offline)
    m = load(tmp_path, "[world]\nbbox = [47.13, 9.50, 47.14, 9.51]\n" + UGV)
    with pytest.raises(
        MissionFileError, match=r"m\.toml: world: OpenStreetMap query bbox=.*failed"
    ):
        mission_world(m)
    m = load(tmp_path, "[world]\nplace = 'Nowhere'\n" + UGV)
    with pytest.raises(MissionFileError, match=r"m\.toml: world: .*place='Nowhere'.*geocod"):
        mission_world(m)


def test_a_world_the_generator_rejects_names_the_file(tmp_path: Path) -> None:
    m = load(tmp_path, "[world]\nsize_m = 600.0\n" + UGV)  # v1's range, below worldgen's
    message = r"m\.toml: world\.size_m: size_m / cell_size_m must give 64\.\.4096 cells a side"
    with pytest.raises(MissionFileError, match=message):
        mission_world(m)


def test_the_world_is_deterministic_and_cached(tmp_path: Path) -> None:
    a = mission_world(load(tmp_path, SMALL + UGV))
    b = mission_world(load(tmp_path, SMALL + UAV + UGV))  # vehicles do not change the world
    assert (a.start_cell, a.goal_cell) == (b.start_cell, b.goal_cell) == ((143, 52), (15, 128))
    assert a.terrain is b.terrain
    worlds._CACHE.clear()
    c = mission_world(load(tmp_path, SMALL + UGV))
    assert c.terrain is not a.terrain and np.array_equal(c.terrain.classes, a.terrain.classes)


# ---- [ugv] -------------------------------------------------------------------------------


def _latlon(w: MissionWorld, cell: tuple[int, int], dx_m: float = 0.0) -> tuple[float, float]:
    x, y = w.grid.cell_to_world(*cell)
    lat, lon = w.grid.world_to_latlon(float(x) + dx_m, float(y))
    return float(lat), float(lon)


def test_start_and_goal_snap_to_the_nearest_passable_cell(tmp_path: Path) -> None:
    auto = mission_world(load(tmp_path, SMALL + UGV))
    passable = auto.terrain.passable()
    rr, cc = np.nonzero(passable)
    s_cell, g_cell = (int(rr[500]), int(cc[500])), (int(rr[-500]), int(cc[-500]))
    s, g = _latlon(auto, s_cell, 3.0), _latlon(auto, g_cell, -3.0)
    m = load(
        tmp_path,
        SMALL + f"[ugv]\nstart = [{s[0]!r}, {s[1]!r}]\ngoal = [{g[0]!r}, {g[1]!r}]\n" + UGV,
    )
    w = mission_world(m)
    assert (w.start_cell, w.goal_cell) == (s_cell, g_cell)
    assert w.default_home_xy(0) == pytest.approx(tuple(map(float, w.grid.cell_to_world(*s_cell))))
    # one end given: the other is the automatic one
    m = load(tmp_path, SMALL + f"[ugv]\nstart = [{s[0]!r}, {s[1]!r}]\n" + UGV)
    w = mission_world(m)
    assert (w.start_cell, w.goal_cell) == (s_cell, auto.goal_cell)
    m = load(tmp_path, SMALL + f"[ugv]\ngoal = [{g[0]!r}, {g[1]!r}]\n" + UGV)
    w = mission_world(m)
    assert (w.start_cell, w.goal_cell) == (auto.start_cell, g_cell)


def test_start_and_goal_errors(tmp_path: Path) -> None:
    auto = mission_world(load(tmp_path, SMALL + UGV))
    far = _latlon(auto, auto.start_cell, -3000.0)  # the start lies 520 m from the west edge
    m = load(tmp_path, SMALL + f"[ugv]\nstart = [{far[0]!r}, {far[1]!r}]\n" + UGV)
    message = (
        r"m\.toml: ugv\.start: \[.*\] is 24\d\d m from the nearest passable cell "
        r"\(at most 200 m\), outside the world"
    )
    with pytest.raises(MissionFileError, match=message):
        mission_world(m)
    s = _latlon(auto, auto.start_cell)
    m = load(
        tmp_path,
        SMALL + f"[ugv]\nstart = [{s[0]!r}, {s[1]!r}]\ngoal = [{s[0]!r}, {s[1]!r}]\n" + UGV,
    )
    with pytest.raises(MissionFileError, match=r"ugv\.goal: snaps to the start's cell"):
        mission_world(m)
    for text, message in (
        ("start = 'here'", r"ugv\.start: must be \[lat, lon\]"),
        ("goal = [91.0, 0.0]", r"ugv\.goal: \[91, 0\] is not a valid lat, lon"),
        ("via = [1.0, 2.0]", r"ugv\.via: unknown key"),
    ):
        with pytest.raises(MissionFileError, match=r"m\.toml: " + message):
            load(tmp_path, f"[ugv]\n{text}\n" + UGV)


def _two_islands() -> TerrainMap:
    """64 x 64 road cells split by a water column: a 20-column west and a 43-column east."""
    grid = Grid.centered_on(47.0, 9.0, size_m=640.0, cell_size_m=10.0)
    classes = np.full(grid.shape, TerrainClass.ROAD, dtype=np.uint8)
    classes[:, 20] = TerrainClass.WATER
    return TerrainMap(grid, classes, source="two islands")


def test_automatic_ends_stay_in_one_connected_area(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    terrain = _two_islands()
    start, goal = default_start_goal(terrain)  # SW point is on the west island: moved east
    assert start[1] > 20 and goal[1] > 20
    monkeypatch.setattr(worlds, "mission_terrain", lambda m: terrain)
    west = terrain.grid.cell_to_latlon(40, 5)
    east = terrain.grid.cell_to_latlon(10, 50)
    text = f"[ugv]\nstart = [{float(west[0])!r}, {float(west[1])!r}]\n"
    w = mission_world(load(tmp_path, text + UGV))  # the goal comes from the start's island
    assert w.start_cell == (40, 5) and w.goal_cell[1] < 20
    text += f"goal = [{float(east[0])!r}, {float(east[1])!r}]\n"
    with pytest.raises(MissionFileError, match=r"ugv\.goal: cannot be reached from ugv\.start"):
        mission_world(load(tmp_path, text + UGV))
    assert SNAP_MAX_M == 200.0


def _corner_islands() -> TerrainMap:
    """Two road areas joined only where two cells touch at a corner (the UGV cannot squeeze
    between two water cells, planners/ugv.py)."""
    grid = Grid.centered_on(47.0, 9.0, size_m=400.0, cell_size_m=10.0)
    classes = np.full(grid.shape, TerrainClass.WATER, dtype=np.uint8)
    classes[:20, :20] = TerrainClass.ROAD
    classes[20:, 20:] = TerrainClass.ROAD  # (19, 19) and (20, 20) touch at a corner only
    return TerrainMap(grid, classes, source="corner islands")


def test_start_and_goal_are_joined_as_the_ugv_drives_not_at_corners(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from planners.ugv import NoPath, UgvPlanner

    terrain = _corner_islands()
    planner = UgvPlanner(terrain.speed_fraction(), terrain.grid.cell_size_m)
    zero = np.zeros(terrain.grid.shape)
    assert isinstance(planner.plan((5, 5), (30, 30), zero), NoPath)  # no way through the corner
    for k in range(200):  # trial draws: every pair is drivable (trial 398 of a real window was not)
        start, goal = worlds.random_start_goal(terrain, np.random.default_rng(k), (50.0, 300.0))
        assert not isinstance(planner.plan(start, goal, zero), NoPath), (k, start, goal)
    start, goal = default_start_goal(terrain)  # SW and NE are on different islands
    assert not isinstance(planner.plan(start, goal, zero), NoPath)
    monkeypatch.setattr(worlds, "mission_terrain", lambda m: terrain)
    a, b = terrain.grid.cell_to_latlon(35, 35), terrain.grid.cell_to_latlon(5, 5)
    text = (f"[ugv]\nstart = [{float(a[0])!r}, {float(a[1])!r}]\n"
            f"goal = [{float(b[0])!r}, {float(b[1])!r}]\n")  # fmt: skip
    with pytest.raises(MissionFileError, match=r"ugv\.goal: cannot be reached from ugv\.start"):
        mission_world(load(tmp_path, text + UGV))


# ---- [planner], [terrain] -------------------------------------------------------------------

PLANNER = """
[planner]
method = "semantic"
reward = "additive"
regime = "hard"
seed = 7
planning_period_s = 2.5
uav_alt_m = 90
semantic_threat_cost = 12.0
max_plans_per_step = 4
route_in_background = true
plans_in_background = true

[planner.belief]
kappa_sigma = 0.5
alpha = 2

[planner.ugv]
beta_s = 900.0

[planner.ipp]
n_samples = 50
budget_m = 4000

[planner.coordination]
t_ta_s = 15.0
"""


def test_planner_values_reach_the_controller_config(tmp_path: Path) -> None:
    m = load(
        tmp_path, SMALL + PLANNER + "[terrain.forest]\nspeed_fraction = 0.25\n" + UGV + UAV + UAV
    )
    w = mission_world(m)
    c = controller_config(m, w)
    assert (c.method, c.n_uavs, c.seed, c.planning_period_s, c.uav_alt_m) == (
        Method.SEMANTIC, 2, 7, 2.5, 90.0,
    )  # fmt: skip
    assert c.semantic_threat_cost == 12.0 and c.reward.kind is RewardKind.ADDITIVE
    assert c.max_plans_per_step == 4 and c.route_in_background is c.plans_in_background is True
    assert c.coordination.regime is Regime.HARD and c.coordination.t_ta_s == 15.0
    assert (c.belief.kappa_sigma, c.belief.alpha, c.ugv.beta_s) == (0.5, 2.0, 900.0)
    assert (c.ipp.n_samples, c.ipp.budget_m) == (50, 4000.0)
    assert isinstance(c.ipp.budget_m, float) and isinstance(c.belief.alpha, float)
    assert c.terrain_table.params[TerrainClass.FOREST].speed_fraction == 0.25
    assert (c.start_cell, c.goal_cell) == (w.start_cell, w.goal_cell)


def test_reward_and_regime_as_tables(tmp_path: Path) -> None:
    text = (
        "[planner.reward]\nkind = 'multiplicative'\nw_p = 2.0\nadditive_weights = [1, 0.5, 2]\n"
        "[planner.coordination]\nregime = 'sampling-bias'\n"
    )
    p = load(tmp_path, text + UGV).planner
    assert p.reward.kind is RewardKind.MULTIPLICATIVE and p.reward.w_p == 2.0
    assert p.reward.additive_weights == (1.0, 0.5, 2.0)
    assert p.coordination.regime is Regime.SAMPLING_BIAS
    p = load(
        tmp_path, "[planner]\nregime = 'none'\n[planner.coordination]\nregime = 'none'\n" + UGV
    ).planner
    assert p.coordination.regime is Regime.NONE


@pytest.mark.parametrize(
    ("planner", "message"),
    [
        ("method = 'oracle'", r"planner\.method: oracle is for experiments only"),
        ("method = 'fast'", r"planner\.method: must be one of exposure, semantic, static"),
        ("reward = 'best'", r"planner\.reward: unknown reward 'best' \(known: gated, "),
        ("regime = 'tight'", r"planner\.regime: unknown coordination regime 'tight'"),
        ("beta = 1500.0",
         r"planner\.beta: unknown key \(known: bayes, belief, belief_model, coordination, ipp, m"),
        ("seed = -1", r"planner\.seed: -1 is not in 0\.\."),
        ("planning_period_s = 0", r"planner\.planning_period_s: 0 is not in 0\.1\.\.3600"),
        ("uav_alt_m = 'high'", r"planner\.uav_alt_m: must be a number"),
        ("max_plans_per_step = 1.5", r"planner\.max_plans_per_step: must be an integer"),
        ("max_plans_per_step = -2", r"planner\.max_plans_per_step: -2 is not in 0\.\.10000"),
        ("route_in_background = 1", r"planner\.route_in_background: must be true or false, got 1"),
        ("plans_in_background = 'yes'", r"planner\.plans_in_background: must be true or false"),
        ("[planner.belief]\nkappa = 1.0",
         r"planner\.belief\.kappa: unknown key \(known: mu0, p_obs, gamma_s, kappa_sigma, kappa_"),
        ("[planner.belief]\nkappa_sigma = 1.5",
         r"planner\.belief\.kappa_sigma: belief\.kappa_sigma must be in \[0\.0, 1\.0\], got 1\.5"),
        ("[planner.belief]\nalpha = true", r"planner\.belief\.alpha: must be a finite number"),
        ("[planner.ipp]\nn_samples = 1.5", r"planner\.ipp\.n_samples: must be an integer"),
        ("[planner.ipp]\nbudget_margin_m = 7000.0",
         r"planner\.ipp\.budget_margin_m: ipp\.budget_margin_m must be below"),
        ("[planner.ugv]\nbeta_s = -1.0", r"planner\.ugv\.beta_s: ugv\.beta_s must be > 0"),
        ("[planner.reward]\nw_p = 0.0\nw_h = 0.0",
         r"planner\.reward\.w_p: reward\.w_p \+ reward\.w_h must be > 0"),
        ("[planner.reward]\nadditive_weights = [1, 2]",
         r"planner\.reward\.additive_weights: must be a list of 3"),
        ("[planner.reward]\nkind = 3", r"planner\.reward\.kind: must be a name"),
        ("[planner.coordination]\nregime = 'odd'",
         r"planner\.coordination\.regime: unknown coordination regime"),
        ("[planner.coordination]\ncoarse_region_m = 700.0",
         r"planner\.coordination\.coarse_region_m: .*power of two"),
        ("regime = 'soft'\n[planner.coordination]\nregime = 'hard'",
         r"planner\.regime: conflicts with planner\.coordination\.regime"),
        ("ugv = 3", r"planner\.ugv: must be a table of UgvParams fields"),
    ],
)  # fmt: skip
def test_planner_errors(tmp_path: Path, planner: str, message: str) -> None:
    text = planner if planner.startswith("[") else f"[planner]\n{planner}"
    with pytest.raises(MissionFileError, match=r"m\.toml: " + message):
        load(tmp_path, text + "\n" + UGV)


@pytest.mark.parametrize(
    ("terrain", "message"),
    [
        ("[terrain.lava]\nsigma = 1.0", r"terrain\.lava: .*lava"),
        ("[terrain.forest]\nspeed = 1.0", r"terrain\.forest: .*unknown parameter\(s\) speed"),
        ("[terrain.forest]\nspeed_fraction = 'x'", r"terrain\.forest\.speed_fraction: must be a"),
        ("[terrain]\nforest = 1", r"terrain\.forest: must be a table"),
    ],
)  # fmt: skip
def test_terrain_errors(tmp_path: Path, terrain: str, message: str) -> None:
    with pytest.raises(MissionFileError, match=r"m\.toml: " + message):
        load(tmp_path, terrain + "\n" + UGV)


# ---- the controller's vehicles ------------------------------------------------------------


def test_controller_vehicles_put_the_ugv_first(tmp_path: Path) -> None:
    text = (
        "[[vehicles]]\nname = 'a'\ntype = 'multicopter'\n[[vehicles]]\nname = 'car'\ntype = 'ugv'\n"
        "[[vehicles]]\nname = 'b'\ntype = 'fixed_wing'\n"
    )
    m = load(tmp_path, text)
    assert controller_order(m) == (1, 0, 2)
    assert [v.name for v in controller_vehicles(m)] == ["car", "a", "b"]
    assert [v.name for v in uav_vehicles(m)] == ["a", "b"] and ugv_vehicle(m).name == "car"


@pytest.mark.parametrize(
    ("text", "found"),
    [(UAV, r"found 0 \(none\)"), (UGV + UAV + UGV, r"found 2 \(vehicles\[0\], vehicles\[2\]\)")],
)
def test_a_gcs_mission_needs_exactly_one_ugv(tmp_path: Path, text: str, found: str) -> None:
    m = load(tmp_path, SMALL + text)  # the simulator takes any fleet ...
    with pytest.raises(
        MissionFileError, match=r"m\.toml: vehicles: a GCS mission needs exactly one ugv, " + found
    ):
        controller_order(m)  # ... the GCS does not
    world = MissionWorld(_two_islands(), (0, 30), (60, 60), "test", m.terrain_table)
    with pytest.raises(MissionFileError, match=r"vehicles: a GCS mission needs exactly one ugv"):
        controller_config(m, world)


# ---- tables, versions, signing -------------------------------------------------------------


def test_unknown_tables_are_errors_but_extension_tables_are_kept(tmp_path: Path) -> None:
    with pytest.raises(MissionFileError, match=r"m\.toml: gcs: unknown table \(known: world, .*x_"):
        load(tmp_path, "[gcs]\nport = 1\n" + UGV)
    m = load(tmp_path, "[x-viewer]\nport = 9876\n[x_notes]\ntext = 'hi'\n" + UGV)
    assert m.extensions == {"x-viewer": {"port": 9876}, "x_notes": {"text": "hi"}}


def test_versions(tmp_path: Path) -> None:
    assert load(tmp_path, "version = 2\n" + UGV).version == 2
    with pytest.raises(
        MissionFileError, match=r"m\.toml: version: 3 is not a mission-file version"
    ):
        load(tmp_path, "version = 3\n" + UGV)
    with pytest.raises(MissionFileError, match=r"m\.toml: version: must be an integer"):
        load(tmp_path, "version = '2'\n" + UGV)
    # version 1: what the v1 loader left alone stays alone
    m = load(tmp_path, "version = 1\n[planner]\nbeta = 1500.0\n[gcs]\nx = 1\n" + UGV)
    assert m.version == 1 and m.planner.ugv.beta_s == 1500.0


def _key(path: Path, byte: str) -> Path:
    path.write_text(f"# a key\n{byte * 32}\n")
    return path


def test_signing_key_files(tmp_path: Path) -> None:
    (tmp_path / "keys").mkdir()
    _key(tmp_path / "keys" / "fleet.key", "ab")
    _key(tmp_path / "keys" / "ugv.key", "cd")
    text = (
        "[link]\nsigning_key_file = 'keys/fleet.key'\n"
        "[[vehicles]]\ntype = 'ugv'\nsigning_key_file = 'keys/ugv.key'\n" + UAV
    )
    ugv, uav = load(tmp_path, text).vehicles
    assert ugv.signing_key == bytes.fromhex("cd" * 32)
    assert ugv.signing_key_file == (tmp_path / "keys" / "ugv.key").resolve()
    assert uav.signing_key == bytes.fromhex("ab" * 32)
    assert "signing_key=" not in repr(uav)  # never in logs
    assert load(tmp_path, UGV).vehicles[0].signing_key is None
    data = tomllib.loads("[link]\nsigning_key_file = 'gone.key'\n" + UGV)  # replay: not read
    (ve,) = parse_mission(data, source="logged", base_dir=tmp_path, load_keys=False).vehicles
    assert ve.signing_key is None and ve.signing_key_file == (tmp_path / "gone.key").resolve()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, r"link\.signing_key_file: .*k\.key: signing key file not found"),
        ("abcd\n", r"link\.signing_key_file: .*k\.key: a signing key file holds one line of 64"),
        ("ab" * 32 + "\n" + "cd" * 32 + "\n", r"link\.signing_key_file: .*one line of 64 hex"),
    ],
)  # fmt: skip
def test_signing_key_errors(tmp_path: Path, content: str | None, message: str) -> None:
    if content is not None:
        (tmp_path / "k.key").write_text(content)
    with pytest.raises(MissionFileError, match=r"m\.toml: " + message):
        load(tmp_path, "[link]\nsigning_key_file = 'k.key'\n" + UGV)
    with pytest.raises(MissionFileError, match=r"m\.toml: vehicles\[0\]\.signing_key_file: "):
        load(tmp_path, "[[vehicles]]\ntype = 'ugv'\nsigning_key_file = 'k.key'\n")


def test_the_docs_error_examples_are_real(tmp_path: Path) -> None:
    doc = (Path(__file__).parents[2] / "docs" / "missions.md").read_text()
    assert "planner.belief.kappa_sigma: belief.kappa_sigma must be in [0.0, 1.0], got 1.5" in doc
    with pytest.raises(MissionFileError) as exc:
        load(tmp_path, "[planner.belief]\nkappa_sigma = 1.5\n" + UGV)
    assert str(exc.value).endswith(
        "planner.belief.kappa_sigma: belief.kappa_sigma must be in [0.0, 1.0], got 1.5"
    )


def test_mission_file_fail_names_the_file(tmp_path: Path) -> None:
    m = load(tmp_path, UGV)
    assert str(m.fail("ugv.start", "x")) == f"{tmp_path / 'm.toml'}: ugv.start: x"
    assert dataclasses.replace(m, ugv_start=(1.0, 2.0)).ugv_start == (1.0, 2.0)


def test_the_simulated_sensor_can_measure_the_hazard(tmp_path: Path) -> None:
    assert load(tmp_path, UGV).observed_rate == "base"
    assert load(tmp_path, '[sim]\nobserved_rate = "true"\n' + UGV).observed_rate == "true"
    with pytest.raises(MissionFileError, match=r"m\.toml: sim\.observed_rate: must be one of"):
        load(tmp_path, '[sim]\nobserved_rate = "radar"\n' + UGV)


def test_the_sensor_table_sets_the_simulated_payloads_sensor_model(tmp_path: Path) -> None:
    from planners.sensor import SensorModel

    assert load(tmp_path, UGV).sensor == SensorModel() and load(tmp_path, UGV).sensor.noise_free
    m = load(
        tmp_path,
        "[sensor]\np_d_nadir = 0.8\nfalse_alarms_per_km2 = 0.5\nsigma_obs = 0.3\n"
        "false_alarm_radius_m = [100, 200]\nseed = 4\n" + UGV,
    )
    assert m.sensor == SensorModel(
        p_d_nadir=0.8, false_alarms_per_km2=0.5, sigma_obs=0.3,
        false_alarm_radius_m=(100, 200), seed=4,
    )  # fmt: skip
    for text, message in (
        ("[sensor]\np_d = 0.5", r"m\.toml: sensor: unknown key\(s\) p_d \(known: "),
        ("[sensor]\np_d_nadir = 1.2", r"m\.toml: sensor\.p_d_nadir must be in \[0, 1\]"),
        ("[sensor]\nsigma_obs = 'high'", r"m\.toml: sensor\.sigma_obs must be a finite number"),
        ("sensor = 3", r"m\.toml: sensor: must be a table"),
        ("[sensor]\nfalse_alarm_radius_m = 100", r"m\.toml: sensor\.false_alarm_radius_m must"),
    ):
        with pytest.raises(MissionFileError, match=message):
            load(tmp_path, text + "\n" + UGV)


def test_the_bayesian_belief_is_chosen_in_the_planner_table_and_weighs_the_sensor_table(
    tmp_path: Path,
) -> None:
    from gcs.controller import MissionController
    from planners.bayes import BayesianBelief, BayesParams

    m = load(tmp_path, UGV)
    assert m.planner.belief_model == "paper" and m.planner.bayes == BayesParams()
    m = load(
        tmp_path,
        '[planner]\nbelief_model = "bayes"\n[planner.bayes]\nexpected_zones = 4\n'
        'detection = "centre"\n[sensor]\np_d_nadir = 0.7\nsigma_obs = 0.2\n' + UGV,
    )
    assert m.planner.belief_model == "bayes"
    assert m.planner.bayes == BayesParams(expected_zones=4.0, detection="centre")
    world = mission_world(m)
    cfg = controller_config(m, world)
    assert cfg.belief_model == "bayes" and cfg.sensor.p_d_nadir == 0.7
    ctl = MissionController(world.terrain, cfg)
    assert isinstance(ctl.belief, BayesianBelief) and ctl.belief.sigma_o == 0.2
    for text, message in (
        (
            '[planner]\nbelief_model = "kalman"',
            r"planner\.belief_model: must be one of paper, bayes",
        ),
        ("[planner.bayes]\np_drop = 2.0", r"planner\.bayes\.p_drop: bayes\.p_drop must be in"),
        ("[planner.bayes]\ndetection = 3", r"planner\.bayes\.detection: must be a name"),
        ("[planner.bayes]\ngate = 3", r"planner\.bayes\.gate: unknown key"),
    ):
        with pytest.raises(MissionFileError, match=message):
            load(tmp_path, text + "\n" + UGV)


def test_the_noisy_sensor_mission_weighs_its_looks_with_its_own_sensor_model() -> None:
    from gcs.controller import MissionController
    from planners.bayes import BayesianBelief

    m = load_mission(mission_path("noisy_sensor"))
    w = mission_world(m)
    c = controller_config(m, w)
    assert c.belief_model == "bayes" and c.sensor == m.sensor and not m.sensor.noise_free
    # the same world and task as the default mission: only the sensing differs
    assert (w.start_cell, w.goal_cell) == ((326, 171), (82, 412))
    ctl = MissionController(w.terrain, c)
    assert isinstance(ctl.belief, BayesianBelief) and ctl.belief.sensor.p_d_nadir == 0.8
