"""Helpers for the GCS link tests against the bundled simulator (in-process, real sockets).

``running_sim`` starts the simulator's vehicles in a background thread at ``speedup``;
``fleet_for`` opens a :class:`gcs.link.MavlinkFleet` on their endpoints with the mission clock
sped up by the same factor (so link-loss and heartbeat periods are simulated seconds, as
under ``outrider sim --speedup``). Both close everything they opened on exit.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from functools import cache
from typing import Any

from gcs.clock import WallClock
from gcs.link import FleetConfig, LinkTiming, MavlinkFleet, MissionItem, VehicleSpec
from gcs.link.signing import SigningConfig
from gcs.worlds import default_start_goal
from planners.worldgen import WorldGenParams, generate_world
from sim.mavlink.simulator import SimConfig, Simulator, SimWorld
from sim.mavlink.vehicle import VehicleSpec as _SimVehicleSpec

__all__ = [
    "SimVehicle",
    "fleet_for",
    "line_mission",
    "poll",
    "road_mission",
    "running_sim",
    "world",
]


@cache
def world() -> SimWorld:
    """A small world, built once per test session (~0.4 s). Its tracks are road (the first
    road mapping, ``road_mapping=1``): these tests fly missions of every 4th-8th cell of the
    prior route, and on the default mapping's sparser roads such straight legs cut through
    forest, where the UGV slows to forest speed, which is not what they are about."""
    terrain = generate_world(seed=1, params=WorldGenParams(size_m=2000.0, road_mapping=1))
    start, goal = default_start_goal(terrain)
    return SimWorld.on_terrain(terrain, start, goal, truth_seed=0)


@contextmanager
def running_sim(
    *vehicles: _SimVehicleSpec, speedup: float = 10.0, signing_key: bytes | None = None
) -> Iterator[Simulator]:
    cfg = SimConfig(
        vehicles=tuple(vehicles), speedup=speedup, world_size_m=2000.0, signing_key=signing_key
    )
    with Simulator(cfg, world=world()) as sim:
        sim.start()
        yield sim


def SimVehicle(
    kind: str, autopilot: str = "ardupilot", sysid: int = 1, endpoint: str = "tcp:127.0.0.1:0"
) -> _SimVehicleSpec:
    """A simulated vehicle, on an ephemeral TCP port unless told otherwise."""
    return _SimVehicleSpec(kind, autopilot, sysid, endpoint)


@contextmanager
def fleet_for(
    sim: Simulator,
    *,
    names: Sequence[str] | None = None,
    backends: Sequence[str] | None = None,
    timing: LinkTiming | None = None,
    signing: SigningConfig | None = None,
    wait: bool = True,
) -> Iterator[MavlinkFleet]:
    """A fleet on every simulated vehicle's endpoint (tcp endpoints: the GCS connects)."""
    specs = []
    for i, (v, ep) in enumerate(zip(sim.vehicles, sim.endpoints, strict=True)):
        name = names[i] if names else f"v{v.sysid}"
        backend = backends[i] if backends else "pymavlink"
        specs.append(VehicleSpec(name, ep, sysid=v.sysid, backend=backend))
    cfg = FleetConfig(vehicles=tuple(specs), timing=timing or LinkTiming(), signing=signing)
    with MavlinkFleet(cfg, clock=WallClock(speedup=sim.config.speedup)) as fleet:
        if wait:
            fleet.wait_for_vehicles(timeout_s=30.0)
        yield fleet


def line_mission(
    lat_deg: float, lon_deg: float, n: int, *, step_m: float = 30.0, alt_m: float = 30.0,
    bearing_deg: float = 0.0,
) -> list[MissionItem]:  # fmt: skip
    """``n`` waypoints in a straight line from (lat, lon), ``step_m`` apart."""
    dn = step_m * math.cos(math.radians(bearing_deg))
    de = step_m * math.sin(math.radians(bearing_deg))
    out = []
    for i in range(1, n + 1):
        lat = lat_deg + i * dn / 111_320.0
        lon = lon_deg + i * de / (111_320.0 * math.cos(math.radians(lat_deg)))
        out.append(MissionItem.waypoint(lat, lon, alt_m))
    return out


def road_mission(n: int, *, every: int = 4, skip: int = 2) -> list[MissionItem]:
    """``n`` waypoints along the simulated UGV's prior route (passable ground), one every
    ``every`` route cells, starting ``skip`` cells from its start (the UGV's home)."""
    w = world()
    cells = w.route_cells[skip::every][:n]
    if len(cells) < n:
        raise ValueError(f"the route has only {len(cells)} such cells")
    out = []
    for r, c in cells:
        x, y = w.grid.cell_to_world(int(r), int(c))
        lat, lon = w.grid.world_to_latlon(x, y)
        out.append(MissionItem.waypoint(float(lat), float(lon), 0.0))
    return out


def poll(predicate: Callable[[], Any], *, timeout_s: float, period_s: float = 0.01) -> bool:
    """Wait (wall time) until ``predicate()`` is true; False on timeout."""
    wake = threading.Event()
    deadline = WallClock()
    while deadline.now() < timeout_s:
        if predicate():
            return True
        wake.wait(period_s)
    return bool(predicate())
