"""``outrider route``: plan the UGV's exposure-aware route on a world and draw it.

The route is planned twice: on the prior belief (nothing known about threats) and with the
sampled threat zones known, so the picture shows how detected threats bend the route.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs.cli import options

if TYPE_CHECKING:
    from planners.belief import Threat
    from planners.terrain import TerrainMap
    from planners.ugv import Route

log = logging.getLogger(__name__)

DEFAULT_OUT = Path("runs/route.png")


@dataclass(frozen=True)
class RouteConfig:
    seed: int = 0
    osm_file: Path | None = None
    bbox: tuple[float, float, float, float] | None = None
    place: str | None = None
    start: tuple[float, float] | None = None  # lat, lon
    goal: tuple[float, float] | None = None
    threats: int = 3
    threat_seed: int = 0
    out: Path = DEFAULT_OUT
    as_json: bool = False


def _latlon(text: str) -> tuple[float, float]:
    from gcs.worlds import parse_latlon  # heavy: only when --start/--goal is given

    return parse_latlon(text)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "route",
        help="plan the UGV's exposure-aware route on a world and draw it",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    options.add_seed(p)
    p.add_argument(
        "--osm",
        type=options.existing_file,
        metavar="FILE",
        help="OSM extract (.osm/.osm.bz2/.osm.gz/.osm.pbf)",
    )
    p.add_argument(
        "--bbox", type=options.bbox, metavar="S,W,N,E", help="area to crop/download [deg]"
    )
    p.add_argument("--place", help="place name to download from OpenStreetMap (network)")
    p.add_argument(
        "--start",
        type=options.checked(_latlon),
        metavar="LAT,LON",
        help="UGV start, snapped to the nearest passable cell (default: the road nearest the "
        "point 10%% in from the south-west corner)",
    )
    p.add_argument(
        "--goal",
        type=options.checked(_latlon),
        metavar="LAT,LON",
        help="UGV goal (default: the north-east counterpart of the start)",
    )
    p.add_argument(
        "--threats",
        type=options.non_negative_int,
        default=3,
        help="threat zones placed on the prior route (default 3)",
    )
    p.add_argument(
        "--threat-seed", type=int, default=0, help="seed of the threat zones (default 0)"
    )
    options.add_out_picture(p, default=DEFAULT_OUT)
    options.add_json(p)
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> RouteConfig:
    return RouteConfig(
        seed=a.seed,
        osm_file=a.osm,
        bbox=a.bbox,
        place=a.place,
        start=a.start,
        goal=a.goal,
        threats=a.threats,
        threat_seed=a.threat_seed,
        out=a.out,
        as_json=a.json,
    )


def _threats_on(route: Route, terrain: TerrainMap, n: int, seed: int) -> list[Threat]:
    import numpy as np

    from planners.belief import Threat

    rng = np.random.default_rng(seed)
    g = terrain.grid
    threats = []
    for i in range(n):
        # spread along the middle of the route, like zones the UGV would have driven into
        frac = (i + 1) / (n + 1)
        r, c = route.cells[int(frac * (len(route.cells) - 1))]
        x, y = g.cell_to_world(r, c)
        threats.append(
            Threat(
                i,
                float(x + rng.normal(0, 80)),
                float(y + rng.normal(0, 80)),
                float(rng.uniform(150, 350)),
                float(math.exp(rng.uniform(math.log(4), math.log(12)))),
            )
        )
    return threats


def run(config: RouteConfig) -> int:
    from gcs.observe.plots import plot_route_map
    from gcs.worlds import StartGoalError, load_world, pick_start_goal
    from planners.belief import ExposureBelief
    from planners.errors import ValidationError
    from planners.ugv import NoPath, Route, UgvParams, UgvPlanner, route_waypoints

    terrain = load_world(
        seed=config.seed, osm_file=config.osm_file, bbox=config.bbox, place=config.place
    )
    g = terrain.grid
    params = UgvParams()
    belief = ExposureBelief.from_terrain(terrain)
    try:
        start, goal = pick_start_goal(terrain, config.start, config.goal)
    except StartGoalError as exc:
        flag = {"ugv.start": "--start", "ugv.goal": "--goal"}.get(exc.key, "the world")
        raise ValidationError(f"{flag}: {exc.problem}") from None
    planner = UgvPlanner(
        terrain.speed_fraction(), g.cell_size_m, params, lambda_floor=belief.lambda_risk_floor()
    )
    prior = planner.plan(start, goal, belief.lambda_risk)
    if isinstance(prior, NoPath):
        print(f"no route from {start} to {goal}: {prior.reason}")
        return 2
    threats = _threats_on(prior, terrain, config.threats, config.threat_seed)
    for t in threats:
        belief.add_threat(t)
    informed = planner.plan(start, goal, belief.lambda_risk)
    assert isinstance(informed, Route)  # the same cells stay passable
    wps = route_waypoints(
        informed.cells, planner.cost(belief.lambda_risk), tolerance=params.waypoint_cost_tolerance
    )
    prior_now = planner.evaluate(prior.cells, belief.lambda_risk)
    lat, lon = g.cell_to_latlon(wps[:, 0], wps[:, 1])
    summary: dict[str, Any] = {
        "world": terrain.source,
        "grid": {"rows": g.rows, "cols": g.cols, "cell_size_m": g.cell_size_m, "crs": g.crs},
        "start_cell": list(start),
        "goal_cell": list(goal),
        "prior_route": {
            "length_m": prior.length_m(g.cell_size_m),
            "time_s": prior.time_s,
            "exposure": prior.exposure,
            "cost_s": prior.cost,
            "cost_with_threats_s": prior_now.cost,
            "exposure_with_threats": prior_now.exposure,
        },
        "route_with_threats": {
            "length_m": informed.length_m(g.cell_size_m),
            "time_s": informed.time_s,
            "exposure": informed.exposure,
            "cost_s": informed.cost,
            "expanded_cells": informed.expanded,
        },
        "threats": [
            {"id": t.threat_id, "radius_m": t.radius_m, "multiplier": t.multiplier} for t in threats
        ],
        "waypoints": [[float(a), float(b)] for a, b in zip(lat, lon, strict=True)],
        "picture": str(config.out),
    }
    plot_route_map(
        config.out,
        terrain=terrain,
        lambda_risk=belief.lambda_risk,
        routes=[
            ("route on the prior", prior.cells, "#1f77b4"),
            ("route with threats known", informed.cells, "#ff7f0e"),
        ],
        waypoints=wps,
        threats=threats,
        title=f"{terrain.source}: T + beta E = {informed.cost:.0f} s "
        f"(prior route through the threats: {prior_now.cost:.0f} s)",
    )
    if config.as_json:
        print(json.dumps(summary, indent=2))
    else:
        pr, rt = summary["prior_route"], summary["route_with_threats"]
        print(
            f"world      {terrain.source} "
            f"({g.rows} x {g.cols} cells of {g.cell_size_m:g} m, {g.crs})"
        )
        print(
            f"prior      {pr['length_m'] / 1e3:.2f} km, T = {pr['time_s']:.0f} s, "
            f"E = {pr['exposure']:.3f}, T + beta E = {pr['cost_s']:.0f} s"
        )
        print(
            f"threats    {len(threats)} zones on the prior route: it would now cost "
            f"{pr['cost_with_threats_s']:.0f} s (E = {pr['exposure_with_threats']:.3f})"
        )
        print(
            f"replanned  {rt['length_m'] / 1e3:.2f} km, T = {rt['time_s']:.0f} s, "
            f"E = {rt['exposure']:.3f}, T + beta E = {rt['cost_s']:.0f} s, {len(wps)} waypoints"
        )
        print(f"picture    {config.out}")
    return 0
