"""The Rerun view's default blueprint checked against a recording: every entity it names (each
view's origin and ``+`` content rules) exists in a recorded mission, read back with Rerun's own
reader -- and a blueprint naming an entity that is not there is caught by the same check."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from gcs.controller import ControllerConfig, MissionController, Observation
from gcs.experiments.trial import load_terrain, setup_trial
from gcs.observe.view import (
    LAYER_NAMES,
    MissionView,
    blueprint_entity_paths,
    missing_entity_paths,
    view_entity_paths,
)
from gcs.records import encode_input, encode_output
from planners.belief import Threat
from planners.errors import ValidationError
from sim.local import FleetParams, LocalFleet
from tests.support.small import SMALL

N_STEPS = 60  # 30 s of mission time at the fleet's 0.5 s
LAYER_EVERY = 20
NAMES = ["ugv", "uav1", "uav2"]


def record_mission(path: Path, view_class: type[MissionView] = MissionView) -> MissionView:
    """A short real mission of the small world (controller and lockstep fleet, as
    sim.local.run_trial drives them) drawn into ``path``: every step, the four layers and two
    metrics every LAYER_EVERY steps, and in the last step a UAV reporting a threat zone."""
    terrain = load_terrain(SMALL)
    g = terrain.grid
    setup = setup_trial(SMALL, terrain, 0, 2)
    ctl = MissionController(
        terrain, ControllerConfig(start_cell=setup.start, goal_cell=setup.goal, n_uavs=2)
    )
    sx, sy = g.cell_to_world(*setup.start)
    gx, gy = g.cell_to_world(*setup.goal)
    fleet = LocalFleet(
        g,
        setup.truth,
        terrain.speed_fraction(),
        (float(sx), float(sy)),
        list(setup.uav_poses[:2]),
        FleetParams(),
    )
    view = view_class(
        g, terrain, NAMES, rrd=path, start_xy=(float(sx), float(sy)), goal_xy=(float(gx), float(gy))
    )
    with view:
        tel, obs = fleet.telemetry(), []
        for k in range(N_STEPS):
            if k:
                obs = fleet.step()
                tel = fleet.telemetry()
            if k == N_STEPS - 1:  # a detection: uav1 sees a zone next to it
                uav = next(t for t in tel if t.vehicle == 1)
                zone = Threat(901, uav.x_m + 60.0, uav.y_m, 80.0, 4.0)
                obs = [*obs, Observation(1, uav.x_m, uav.y_m, 100.0, None, (zone,))]
            result = ctl.step(fleet.t, tel, obs)
            fleet.apply(result)
            view.step(encode_input(fleet.t, tel, obs), encode_output(fleet.t, result))
            if k % LAYER_EVERY == 0:
                own = ctl.coordinator.ownership
                view.layers(
                    fleet.t,
                    {
                        "exposure": np.array(ctl.belief.lambda_risk),
                        "entropy": np.array(ctl.belief.entropy),
                        "reward": np.array(ctl.rewards.values),
                        "ownership": (
                            np.full(g.shape, -1, np.int16)
                            if own is None
                            else np.array(own.cell_owner)
                        ),
                    },
                )
                view.scalars(fleet.t, {"coverage": k / N_STEPS, "estimated_exposure": 0.01 * k})
    return view


def recorded_entities(path: Path) -> set[str]:
    """The entity paths of the recording in an .rrd (Rerun's reader, the file's schema)."""
    reader = RrdReader(path)
    (store,) = reader.recordings()
    return set(reader.store(store=store).schema().entity_paths())


def recorded_blueprint_paths(path: Path) -> set[str]:
    """What the blueprint stored in an .rrd (the one a viewer opens it with) names: each view's
    ``ViewBlueprint:space_origin`` and ``ViewContents:query``."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    origins: dict[str, str] = {}
    queries: dict[str, list[str]] = {}
    for ch in reader.stream(store=store):
        rb = ch.to_record_batch()
        path_parts = ch.entity_path.strip("/").split("/")
        if path_parts[0] != "view":
            continue
        view_id = path_parts[1]
        for name, into in (
            ("ViewBlueprint:space_origin", origins),
            ("ViewContents:query", queries),
        ):
            if name in rb.schema.names:
                for v in rb.column(name).to_pylist():
                    if v is not None:
                        into[view_id] = v[0] if name.endswith("space_origin") else list(v)
    assert origins, "no views in the recorded blueprint"
    out: set[str] = set()
    for view_id, origin in origins.items():
        out |= view_entity_paths(origin, queries.get(view_id))
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, MissionView]:
    path = tmp_path_factory.mktemp("blueprint") / "mission.rrd"
    return path, record_mission(path)


def test_every_entity_the_blueprint_names_is_in_the_recorded_mission(
    recorded: tuple[Path, MissionView],
) -> None:
    path, view = recorded
    named = blueprint_entity_paths(view._blueprint())
    # the check has something to check: the layer maps' rasters, the overlays, the side views
    assert {f"/world/layers/{n}" for n in LAYER_NAMES} <= named
    assert {"/world/**", "/world/vehicles", "/world/trails/**", "/world/threats"} <= named
    assert {"/map/**", "/metrics/**", "/legend/**"} <= named
    # the blueprint in the file is the one built here (what a viewer of the .rrd gets)
    assert recorded_blueprint_paths(path) == named
    entities = recorded_entities(path)
    assert "/world/vehicles" in entities and "/world/threats" in entities
    assert missing_entity_paths(named, entities) == []


def test_a_blueprint_naming_an_entity_the_mission_lacks_is_caught(
    recorded: tuple[Path, MissionView], tmp_path: Path
) -> None:
    path, _ = recorded
    entities = recorded_entities(path)
    wrong = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(
                origin="/world",
                contents=[
                    "+ /world/vehicles",
                    "+ /world/radar",  # never logged
                    "+ /world/sonar/**",  # nothing under it
                    "- /world/vehicles/ghost",  # an exclusion names nothing that must exist
                ],
            ),
            rrb.TimeSeriesView(origin="/telemetry"),  # default contents: $origin/**
            rrb.TextDocumentView(origin="/legend"),
        )
    )
    assert missing_entity_paths(blueprint_entity_paths(wrong), entities) == [
        "/telemetry/**",
        "/world/radar",
        "/world/sonar/**",
    ]

    # and a view whose own blueprint names something it never logs fails the same check on
    # its recording (and in the blueprint stored in the file)
    class Renamed(MissionView):
        def _blueprint(self) -> Any:
            bp = super()._blueprint()
            maps = bp.root_container.contents[0]
            maps.contents[0].contents = [*maps.contents[0].contents, "+ /world/layer/exposure"]
            return bp

    rrd = tmp_path / "renamed.rrd"
    terrain = load_terrain(SMALL)
    view = Renamed(terrain.grid, terrain, NAMES, rrd=rrd)
    view.close()
    named = recorded_blueprint_paths(rrd)
    assert named == blueprint_entity_paths(view._blueprint())
    assert "/world/layer/exposure" in missing_entity_paths(named, recorded_entities(rrd))


def test_view_entity_paths_reads_query_rules_as_rerun_writes_them() -> None:
    assert view_entity_paths("/map") == {"/map/**"}
    assert view_entity_paths("world", "+ $origin/vehicles\n- $origin/x\n/world/plans/**") == {
        "/world/**",
        "/world/vehicles",
        "/world/plans/**",
    }
    assert view_entity_paths("/", ["$origin/**"]) == {"/**"}
    assert missing_entity_paths({"/**"}, ["/a"]) == []
    assert missing_entity_paths({"/**"}, []) == ["/**"]
    # a prefix is matched at path-part boundaries
    assert missing_entity_paths({"/world/trail/**"}, ["/world/trails/ugv/0"]) == ["/world/trail/**"]
    assert missing_entity_paths({"/world/trails/**"}, ["/world/trails/ugv/0"]) == []
    with pytest.raises(ValidationError, match="not a blueprint part: str"):
        blueprint_entity_paths("/world")
