"""``outrider route``: plan the UGV's exposure-aware route on a world and draw it.

The route is planned twice: on the prior belief (nothing known about threats) and with the
sampled threat zones known, so the picture shows how detected threats bend the route.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.worlds import load_world, parse_bbox, parse_latlon
from planners.belief import ExposureBelief, Threat
from planners.errors import ValidationError
from planners.terrain import TerrainClass, TerrainMap
from planners.ugv import NoPath, Route, UgvParams, UgvPlanner, route_waypoints

log = logging.getLogger(__name__)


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
    out: Path = Path("runs/route.png")
    as_json: bool = False


def _arg(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse ``type=`` that shows our validation message instead of argparse's own."""

    def wrapped(text: str) -> Any:
        try:
            return parse(text)
        except ValidationError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    wrapped.__name__ = parse.__name__
    return wrapped


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "route",
        help="plan the UGV's exposure-aware route on a world and draw it",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--seed", type=int, default=0, help="procedural world seed (default 0)")
    p.add_argument(
        "--osm", type=Path, metavar="FILE", help="OSM extract (.osm/.osm.bz2/.osm.gz/.osm.pbf)"
    )
    p.add_argument(
        "--bbox", type=_arg(parse_bbox), metavar="S,W,N,E", help="area to crop/download [deg]"
    )
    p.add_argument("--place", help="place name to download from OpenStreetMap (network)")
    p.add_argument(
        "--start", type=_arg(parse_latlon), metavar="LAT,LON", help="UGV start (default: SW road)"
    )
    p.add_argument(
        "--goal", type=_arg(parse_latlon), metavar="LAT,LON", help="UGV goal (default: NE road)"
    )
    p.add_argument("--threats", type=int, default=3, help="threat zones placed on the prior route")
    p.add_argument("--threat-seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/route.png"), help="picture to write")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(
        func=lambda a: run(
            RouteConfig(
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
        )
    )


def _endpoint(
    terrain: TerrainMap,
    latlon: tuple[float, float] | None,
    default_frac: tuple[float, float],
    passable: np.ndarray,
    name: str,
) -> tuple[int, int]:
    g = terrain.grid
    if latlon is not None:
        x, y = g.latlon_to_world(latlon[0], latlon[1])
        if not bool(g.contains_world(x, y)):
            raise SystemExit(f"error: {name} {latlon} is outside the world {g.bbox_latlon()}")
        r, c = g.world_to_cell(x, y)
        row, col = float(r), float(c)
        cell = terrain.nearest_cell(row, col, passable)
    else:
        row, col = default_frac[0] * g.rows, default_frac[1] * g.cols
        cell = terrain.nearest_cell(row, col, passable & (terrain.classes == TerrainClass.ROAD))
        cell = cell or terrain.nearest_cell(row, col, passable)
    if cell is None:
        raise SystemExit(f"error: the world has no passable cell for the {name}")
    return cell


def _threats_on(route: Route, terrain: TerrainMap, n: int, seed: int) -> list[Threat]:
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

    terrain = load_world(
        seed=config.seed, osm_file=config.osm_file, bbox=config.bbox, place=config.place
    )
    g = terrain.grid
    params = UgvParams()
    belief = ExposureBelief.from_terrain(terrain)
    passable = terrain.passable()
    start = _endpoint(terrain, config.start, (0.9, 0.1), passable, "start")
    goal = _endpoint(terrain, config.goal, (0.1, 0.9), passable, "goal")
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
