"""Mission logs for the log and replay tests: a small procedural mission (the controller tests'
world) flown in lockstep by :class:`sim.local.LocalFleet` while a
:class:`gcs.observe.log.MissionLog`
records it, as the live GCS does (steps, fixes, routes, plans, layers, events, summary).

The "mission text" of these logs is a tiny TOML naming the trial and team size; ``build_small``
is the replay builder that turns it back into the same controller (what
``gcs.mission.build_controller`` does for real mission files).
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.controller import ControllerConfig, MissionController
from gcs.experiments.trial import load_terrain, setup_trial
from gcs.observe.log import MissionLog, compass_heading_rad, feature_collection, geojson_line
from gcs.records import encode_input, encode_output
from sim.local import FleetParams, LocalFleet
from tests.support.small import SMALL

EPOCH_S = 1_750_000_000.0


def mission_text(trial: int = 1, uavs: int = 2) -> str:
    return f"# lockstep test mission ({SMALL.name} world)\n[test]\ntrial = {trial}\nuavs = {uavs}\n"


def build_small(text: str, source: str) -> tuple[MissionController, Any]:
    """The replay builder of :func:`mission_text` missions."""
    t = tomllib.loads(text)["test"]
    terrain = load_terrain(SMALL)
    setup = setup_trial(SMALL, terrain, int(t["trial"]), int(t["uavs"]))
    cfg = ControllerConfig(start_cell=setup.start, goal_cell=setup.goal, n_uavs=int(t["uavs"]))
    return MissionController(terrain, cfg), setup


@dataclass
class Written:
    steps: list[tuple[dict[str, Any], dict[str, Any]]] = field(default_factory=list)
    layers: list[tuple[float, dict[str, np.ndarray]]] = field(default_factory=list)
    replans: int = 0
    detected: dict[int, float] = field(default_factory=dict)


def write_lockstep_log(
    path: Path,
    *,
    trial: int = 1,
    uavs: int = 2,
    max_time_s: float = 60.0,
    layers_period_s: float = 10.0,
    summary: bool = True,
    close: bool = True,
    on_step: Callable[[float, MissionLog], None] | None = None,
    log_options: dict[str, Any] | None = None,
) -> Written:
    """Fly the small mission for ``max_time_s`` in lockstep, logging it to ``path``;
    ``on_step(now, log)`` after each step (a test's faults), ``log_options`` to the log."""
    text = mission_text(trial, uavs)
    ctl, setup = build_small(text, "test.toml")
    g = ctl.grid
    names = [("ugv", "ugv")] + [(f"uav{i + 1}", "fixed_wing") for i in range(uavs)]
    fleet = LocalFleet(
        g,
        setup.truth,
        ctl.terrain.speed_fraction(),
        g.cell_to_world(*setup.start),
        list(setup.uav_poses[:uavs]),
        FleetParams(),
    )
    out = Written()
    mlog = MissionLog(
        path,
        mission_text=text,
        mission_source="test.toml",
        grid=g,
        vehicles=names,
        meta={"test": "lockstep"},
        unix_epoch_s=EPOCH_S,
        **(log_options or {}),
    )
    mlog.event(0.0, "mission_started", {"uavs": uavs})
    now, obs = 0.0, []
    next_layers = 0.0
    while True:
        tel = fleet.telemetry()
        result = ctl.step(now, tel, obs)
        rec = (encode_input(now, tel, obs), encode_output(now, result))
        mlog.step(*rec)
        out.steps.append(rec)
        for t in tel:
            lat, lon = g.world_to_latlon(t.x_m, t.y_m)
            mlog.vehicle_fix(now, names[t.vehicle][0], float(lat), float(lon), t.alt_m,
                             compass_heading_rad(t.yaw_rad))  # fmt: skip
        if result.ugv is not None:
            route = geojson_line(g, result.ugv.waypoints_xy, name="UGV route")
            mlog.geojson(now, "/ugv/route", feature_collection([route]))
        for c in result.uavs:
            name = names[c.uav][0]
            plan = geojson_line(g, c.waypoints_xyz, name=name)
            mlog.geojson(now, f"/{name}/plan", feature_collection([plan]))
        if now >= next_layers - 1e-9:
            next_layers = now + layers_period_s
            layers = {
                "exposure": np.asarray(ctl.belief.lambda_risk),
                "entropy": np.asarray(ctl.belief.entropy),
                "coverage": np.asarray(ctl.belief.coverage),
            }
            mlog.layers(now, layers)
            out.layers.append((now, {k: v.astype(np.float32) for k, v in layers.items()}))
        fleet.apply(result)
        if on_step is not None:
            on_step(now, mlog)
        if fleet.t >= max_time_s:
            break
        obs = fleet.step()
        now = fleet.t
    out.replans = ctl.replans
    out.detected = dict(ctl.detected)
    if summary:
        mlog.summary({"now_s": now, "replans": ctl.replans, "estimated_exposure": 1.25})
    if close:
        mlog.close()
    return out
