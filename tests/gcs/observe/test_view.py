"""The Rerun view (gcs/observe/view.py): a real lockstep mission recorded to an .rrd and read back
with
Rerun's own reader; the raster <-> vehicle coordinate mapping; bad layers refused."""

from __future__ import annotations

import io
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from PIL import Image
from rerun.chunk import RrdReader

from gcs.controller import (
    ControllerConfig,
    MissionController,
    StepResult,
    Telemetry,
    UavPathCommand,
)
from gcs.experiments.spec import Condition, ExperimentSpec
from gcs.experiments.trial import load_terrain, setup_trial
from gcs.observe.view import UAV_COLORS, MissionView, colour_index, view_to_world, world_to_view
from gcs.records import encode_input, encode_output
from planners.coordination import Regime
from planners.errors import ValidationError
from planners.grid import Grid
from planners.terrain import TerrainMap
from sim.local import FleetParams, LocalFleet

SMALL = ExperimentSpec(
    name="small",
    conditions=(Condition("Soft", uavs=2, regime=Regime.SOFT),),
    trials=1,
    seed=3,
    world_size_m=2000.0,
    start_goal_m=(900.0, 1300.0),
    uav_spread_m=300.0,
)
N_STEPS = 500
LAYER_EVERY = 20  # steps (10 s of mission time at the fleet's 0.5 s)
NAMES = ["ugv", "uav1", "uav2"]


@dataclass
class Mission:
    terrain: TerrainMap
    start_xy: tuple[float, float]
    goal_xy: tuple[float, float]
    records: list[tuple[dict[str, Any], dict[str, Any]]]
    layers: dict[int, dict[str, np.ndarray]]  # step index -> layers after that step


@pytest.fixture(scope="module")
def mission() -> Mission:
    """500 lockstep steps of a small world, as sim.local.run_trial drives them, recorded."""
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
    records = []
    layers: dict[int, dict[str, np.ndarray]] = {}
    tel, obs = fleet.telemetry(), []
    for k in range(N_STEPS):
        if k:
            obs = fleet.step()
            tel = fleet.telemetry()
        result = ctl.step(fleet.t, tel, obs)
        fleet.apply(result)
        records.append((encode_input(fleet.t, tel, obs), encode_output(fleet.t, result)))
        if k % LAYER_EVERY == 0:
            own = ctl.coordinator.ownership
            layers[k] = {
                "exposure": np.array(ctl.belief.lambda_risk),
                "entropy": np.array(ctl.belief.entropy),
                "reward": np.array(ctl.rewards.values),
                "ownership": (
                    np.full(g.shape, -1, np.int16) if own is None else np.array(own.cell_owner)
                ),
            }
    return Mission(terrain, (float(sx), float(sy)), (float(gx), float(gy)), records, layers)


def read_rrd(path: Path) -> dict[str, list[Any]]:
    """Chunks of the first recording in an .rrd, by entity path."""
    chunks: dict[str, list[Any]] = defaultdict(list)
    for ch in RrdReader(path).stream():
        chunks[ch.entity_path].append(ch)
    return chunks


def column(chunks: list[Any], name: str, *, static: bool | None = None) -> list[Any]:
    """Non-null values of one column over chunks (optionally only static / temporal ones)."""
    out = []
    for ch in chunks:
        if static is not None and ch.is_static != static:
            continue
        rb = ch.to_record_batch()
        if name in rb.schema.names:
            out += [v for v in rb.column(name).to_pylist() if v is not None]
    return out


def latest(chunks: list[Any], name: str) -> Any:
    """The value of one column at the latest mission time (chunks are not stored in time
    order: how Rerun batches them depends on timing)."""
    best_t, best = -1, None
    for ch in chunks:
        if ch.is_static:
            continue
        rb = ch.to_record_batch()
        if name not in rb.schema.names or "mission" not in rb.schema.names:
            continue
        times = rb.column("mission").cast(pa.int64()).to_pylist()
        for t, v in zip(times, rb.column(name).to_pylist(), strict=True):
            if v is not None and t is not None and t >= best_t:
                best_t, best = t, v
    assert best is not None, f"no {name} with a mission time"
    return best


def mission_times_s(chunks: list[Any]) -> np.ndarray:
    ns = []
    for ch in chunks:
        rb = ch.to_record_batch()
        if "mission" in rb.schema.names:
            ns.append(rb.column("mission").cast(pa.int64()).to_numpy())
    return np.sort(np.concatenate(ns)) / 1e9


def decode_png(blob: list[list[int]]) -> Image.Image:
    return Image.open(io.BytesIO(bytes(blob[0])))


# ---- a real mission -------------------------------------------------------------------------
def test_a_mission_recorded_and_read_back(mission: Mission, tmp_path: Path) -> None:
    g = mission.terrain.grid
    rrd = tmp_path / "mission.rrd"
    view = MissionView(
        g, mission.terrain, NAMES, rrd=rrd, start_xy=mission.start_xy, goal_xy=mission.goal_xy
    )
    for k, (inp, out) in enumerate(mission.records):
        view.step(inp, out)
        if k in mission.layers:
            view.layers(inp["now_s"], mission.layers[k])
            view.scalars(inp["now_s"], {"coverage": k / N_STEPS, "cum_exposure": 0.01 * k})
    view.close()
    view.close()  # idempotent
    size = rrd.stat().st_size
    assert size < 3_000_000

    reader = RrdReader(rrd)
    assert reader.recordings() and reader.blueprints()  # the default blueprint is in the file
    chunks = read_rrd(rrd)
    paths = set(chunks)
    expected = {
        "/world/terrain",
        "/world/start_goal",
        "/world/vehicles",
        "/world/footprints",
        "/world/ugv_route",
        "/world/ugv_route/waypoints",
        "/world/plans/uav1",
        "/world/plans/uav2",
        "/world/trails/ugv/0",
        "/world/trails/uav1/0",
        "/world/trails/uav2/0",
        "/map/area",
        "/map/start_goal",
        "/map/vehicles",
        "/map/ugv_route",
        "/map/plans/uav1",
        "/metrics/coverage",
        "/metrics/cum_exposure",
        "/legend",
        *(f"/world/layers/{n}" for n in ("exposure", "entropy", "reward", "ownership")),
    }
    assert expected <= paths, sorted(expected - paths)
    if any(o["threats"] for inp, _ in mission.records for o in inp["observations"]):
        assert {"/world/threats", "/map/threats"} <= paths
        labels = latest(chunks["/world/threats"], "LineStrips2D:labels")
        assert labels and all(s.startswith("T") and " x" in s for s in labels)

    # the time column spans the mission, one vehicles row per step
    t = mission_times_s(chunks["/world/vehicles"])
    first, last = mission.records[0][0]["now_s"], mission.records[-1][0]["now_s"]
    assert len(t) == N_STEPS
    assert t[0] == pytest.approx(first) and t[-1] == pytest.approx(last)
    # positions are the telemetry in the view's frame
    pos = latest(chunks["/world/vehicles"], "Points2D:positions")
    tel = mission.records[-1][0]["telemetry"]
    u, v = world_to_view(g, [e["x_m"] for e in tel], [e["y_m"] for e in tel])
    np.testing.assert_allclose(np.array(pos), np.column_stack([u, v]), atol=1e-2)
    assert column(chunks["/world/vehicles"], "Points2D:labels")[0] == NAMES
    # trails stay small: decimated, and each segment entity bounded
    for name in NAMES:
        segs = [p for p in paths if p.startswith(f"/world/trails/{name}/")]
        for p in segs:
            strips = latest(chunks[p], "LineStrips2D:strips")
            assert 2 <= len(strips[0]) <= MissionView.TRAIL_SEGMENT_POINTS
    # lat/lon points of the vehicles: in the grid's lat/lon box
    geo = np.array(column(chunks["/map/vehicles"], "GeoPoints:positions")[-1])
    south, west, north, east = g.bbox_latlon()
    assert np.all((geo[:, 0] >= south) & (geo[:, 0] <= north))
    assert np.all((geo[:, 1] >= west) & (geo[:, 1] <= east))
    # layers: images of the grid's shape, one per layers() call whose colour image changed
    # (an image identical to the last one is not logged again)
    blobs = column(chunks["/world/layers/exposure"], "EncodedImage:blob")
    changed, last = 0, None
    for k in sorted(mission.layers):
        idx, lo, hi = colour_index("exposure", mission.layers[k]["exposure"], view.factor)
        key = (idx.tobytes(), lo, hi)
        changed += key != last
        last = key
    assert len(blobs) == changed and changed >= len(mission.layers) // 2
    assert decode_png(blobs[-1]).size == (g.cols, g.rows)  # (width, height)
    scalars = column(chunks["/metrics/coverage"], "Scalars:scalars")
    assert len(scalars) == len(mission.layers)
    assert latest(chunks["/metrics/coverage"], "Scalars:scalars")[0] == pytest.approx(
        max(mission.layers) / N_STEPS
    )


# ---- the coordinate mapping ---------------------------------------------------------------------
def small_world(rows: int = 30, cols: int = 45) -> tuple[Grid, TerrainMap]:
    g = Grid(rows, cols, 10.0, "EPSG:32632", 650_000.0, 5_480_000.0)
    return g, TerrainMap(g, np.zeros(g.shape, dtype=np.uint8))


def one_step(view: MissionView, g: Grid, cell: tuple[int, int], now: float = 1.0) -> None:
    x, y = g.cell_to_world(*cell)
    tel = [Telemetry(0, float(x), float(y), 0.0), Telemetry(1, float(x), float(y), 0.0, 120.0)]
    plan = UavPathCommand(1, 1, ((float(x) + 100.0, float(y), 120.0),))
    result = StepResult(None, (plan,), False, ())
    view.step(encode_input(now, tel, []), encode_output(now, result))


def test_world_to_view_puts_north_up_and_cells_on_pixels() -> None:
    g, _ = small_world()
    u, v = world_to_view(g, g.origin_x_m, g.origin_y_m)  # north-west corner
    assert (float(u), float(v)) == (0.0, 0.0)
    x, y = g.cell_to_world(7, 11)
    u, v = world_to_view(g, x, y)
    assert (float(u), float(v)) == pytest.approx(((11 + 0.5) * 10.0, (7 + 0.5) * 10.0))
    # further north is further up the screen (smaller v), further east further right
    u2, v2 = world_to_view(g, x + 5.0, y + 5.0)
    assert u2 > u and v2 < v
    xb, yb = view_to_world(g, u, v)
    assert (float(xb), float(yb)) == pytest.approx((float(x), float(y)))


@pytest.mark.parametrize("max_px", [1024, 16])  # full resolution, and 3x3 blocks
def test_a_hot_cell_is_drawn_under_the_vehicle_on_it(tmp_path: Path, max_px: int) -> None:
    g, terrain = small_world()
    cell = (17, 31)

    class View(MissionView):
        MAX_LAYER_PX = max_px

    rrd = tmp_path / "hot.rrd"
    with View(g, terrain, ["ugv", "uav1"], rrd=rrd) as view:
        one_step(view, g, cell)
        hot = np.zeros(g.shape)
        hot[cell] = 1.0
        view.layers(1.0, {"entropy": hot})
    f = view.factor
    assert f == (1 if max_px == 1024 else 3)
    chunks = read_rrd(rrd)
    img = decode_png(column(chunks["/world/layers/entropy"], "EncodedImage:blob")[-1])
    assert img.size == (math.ceil(g.cols / f), math.ceil(g.rows / f))
    idx = np.array(img)  # palette indices, [row, col]
    rows, cols = np.nonzero(idx != idx[0, 0])
    assert [(int(r), int(c)) for r, c in zip(rows, cols, strict=True)] == [
        (cell[0] // f, cell[1] // f)
    ]
    (scale,) = column(chunks["/world/layers/entropy"], "Transform3D:scale", static=True)
    s = scale[0][0]
    assert s == pytest.approx(g.cell_size_m * f)
    # the vehicle standing on the cell is drawn inside that pixel's square
    pos = np.array(latest(chunks["/world/vehicles"], "Points2D:positions"))
    pu, pv = pos[0]
    assert cols[0] * s <= pu < (cols[0] + 1) * s
    assert rows[0] * s <= pv < (rows[0] + 1) * s
    if f == 1:  # and exactly on its centre
        assert (pu, pv) == pytest.approx(((cols[0] + 0.5) * s, (rows[0] + 0.5) * s))
    # the UAV plan starts where the UAV is
    plan = latest(chunks["/world/plans/uav1"], "LineStrips2D:strips")[0]
    assert plan[0] == pytest.approx([pu, pv]) and plan[1] == pytest.approx([pu + 100.0, pv])


def test_ownership_is_drawn_in_the_owning_uavs_colour(tmp_path: Path) -> None:
    g, terrain = small_world()
    own = np.full(g.shape, -1, dtype=np.int16)
    own[:10, :] = 0
    own[10:20, :] = 1
    rrd = tmp_path / "own.rrd"
    with MissionView(g, terrain, ["ugv", "uav1", "uav2"], rrd=rrd) as view:
        view.layers(0.0, {"ownership": own})
        view.layers(10.0, {"ownership": own.copy()})  # unchanged: not sent again
    (blob,) = column(read_rrd(rrd)["/world/layers/ownership"], "EncodedImage:blob")
    rgba = np.array(decode_png(blob).convert("RGBA"))
    for k in (0, 1):
        r, gg, b = (int(UAV_COLORS[k][i : i + 2], 16) for i in (1, 3, 5))
        block = rgba[10 * k : 10 * (k + 1)]
        assert np.all(block[..., :3] == [r, gg, b]) and np.all(block[..., 3] == 255)
    assert np.all(rgba[20:, :, 3] == 0)  # unowned: transparent


def test_exposure_uses_a_log_scale_and_bad_values_are_transparent() -> None:
    lam = np.array([[1e-4, 1e-3, 1e-2], [np.nan, 0.0, 1e-2]])
    idx, lo, hi = colour_index("exposure", lam)
    assert (lo, hi) == pytest.approx((1e-4, 1e-2))
    assert idx[0, 0] == 0 and idx[0, 2] == 254 and 120 <= idx[0, 1] <= 135  # mid-decade
    assert idx[1, 0] == 255 and idx[1, 1] == 255


def test_a_lost_uav_is_marked_and_its_plan_cleared(tmp_path: Path) -> None:
    g, terrain = small_world()
    rrd = tmp_path / "lost.rrd"
    with MissionView(g, terrain, ["ugv", "uav1"], rrd=rrd) as view:
        one_step(view, g, (5, 5), now=0.0)
        x, y = g.cell_to_world(6, 6)
        tel = [
            Telemetry(0, float(x), float(y), 0.0),
            Telemetry(1, float(x), float(y), 0.0, 120.0, active=False),
        ]
        view.step(encode_input(1.0, tel, []), encode_output(1.0, StepResult(None, (), False, ())))
    chunks = read_rrd(rrd)
    assert latest(chunks["/world/vehicles"], "Points2D:labels") == ["ugv", "uav1 (lost)"]
    assert column(chunks["/world/plans/uav1"], "Clear:is_recursive")


def test_the_operators_threats_and_no_go_areas_are_drawn_as_the_controller_applied_them(
    tmp_path: Path,
) -> None:
    from gcs.controller import AddNoGo, RemoveNoGo, ReportThreat

    terrain = load_terrain(SMALL)
    g = terrain.grid
    setup = setup_trial(SMALL, terrain, 1, 1)
    ctl = MissionController(
        terrain, ControllerConfig(start_cell=setup.start, goal_cell=setup.goal, n_uavs=1)
    )
    ux, uy = g.cell_to_world(*setup.start)
    gx, gy = g.cell_to_world(*setup.goal)
    x, y, yaw = setup.uav_poses[0]
    tel = [Telemetry(0, float(ux), float(uy), 0.0), Telemetry(1, x, y, yaw, 120.0)]
    ctl.step(0.0, tel)
    assert ctl.route is not None
    r, c = ctl.route.cells[len(ctl.route.cells) // 2]
    tx, ty = (float(v) for v in g.cell_to_world(r, c))
    # two areas off the route: the far corners from the start, on either side of the route
    (qx, qy), (fx, fy) = (
        (float(v) for v in g.cell_to_world(rr, cc))
        for rr, cc in ((g.rows // 5, g.cols // 5), (4 * g.rows // 5, 4 * g.cols // 5))
    )
    rrd = tmp_path / "operator.rrd"
    steps = [
        [ReportThreat(1, tx, ty, 150.0, 20.0)],
        [
            AddNoGo(2, "quarry", qx, qy, 80.0),
            AddNoGo(3, "goal", float(gx), float(gy), 50.0),  # refused: it covers the goal
            AddNoGo(
                4, "field", polygon_xy=((fx - 100, fy - 100), (fx + 100, fy - 100), (fx, fy + 100))
            ),
        ],
        [RemoveNoGo(5, "quarry")],
    ]
    outcomes = []
    with MissionView(g, terrain, ["ugv", "uav1"], rrd=rrd) as view:
        for k, ops in enumerate(steps):
            now = 0.5 * (k + 1)
            res = ctl.step(now, tel, operator=ops)
            outcomes += [(o.input_id, o.applied) for o in res.operator]
            view.step(encode_input(now, tel, [], ops), encode_output(now, res))
    assert outcomes == [(1, True), (2, True), (3, False), (4, True), (5, True)], res.operator
    assert set(ctl.no_go) == {"field"}
    chunks = read_rrd(rrd)
    assert latest(chunks["/world/threats"], "LineStrips2D:labels") == ["T-1 x20"]
    assert latest(chunks["/world/no_go"], "LineStrips2D:labels") == ["field"]  # quarry removed
    assert any(len(v) == 2 for v in column(chunks["/world/no_go"], "LineStrips2D:labels"))
    ((ring,),) = [v for v in [latest(chunks["/map/no_go"], "GeoLineStrings:line_strings")]]
    lat, lon = g.world_to_latlon(fx, fy - 100 / 3)  # the triangle's centroid
    corners = np.asarray(ring)[:-1]  # the ring is closed
    assert len(corners) == 3
    assert np.mean(corners[:, 0]) == pytest.approx(float(lat), abs=1e-5)
    assert np.mean(corners[:, 1]) == pytest.approx(float(lon), abs=1e-5)


# ---- bad input ---------------------------------------------------------------------------------
def test_a_layer_of_the_wrong_shape_is_refused_naming_both_shapes(tmp_path: Path) -> None:
    g, terrain = small_world()
    with MissionView(g, terrain, ["ugv"], rrd=tmp_path / "bad.rrd") as view:
        with pytest.raises(ValidationError, match=r"'entropy'.*\(30, 44\).*\(30, 45\)"):
            view.layers(0.0, {"exposure": np.ones(g.shape), "entropy": np.zeros((30, 44))})
        with pytest.raises(ValidationError, match="unknown view layer 'risk'"):
            view.layers(0.0, {"risk": np.ones(g.shape)})
        with pytest.raises(ValidationError, match="finite"):
            view.scalars(math.nan, {"coverage": 0.5})
    # nothing of the refused call was logged (it is checked whole before logging)
    assert not column(read_rrd(tmp_path / "bad.rrd")["/world/layers/exposure"], "EncodedImage:blob")


def test_an_unwritable_recording_file_is_named(tmp_path: Path) -> None:
    g, terrain = small_world()
    with pytest.raises(ValidationError, match=f"cannot write the Rerun recording {tmp_path}"):
        MissionView(g, terrain, ["ugv"], rrd=tmp_path)  # a directory
    with pytest.raises(ValidationError, match="terrain raster shape"):
        MissionView(g, small_world(3, 3)[1], ["ugv"])


def test_without_viewer_or_file_the_view_is_a_cheap_no_op() -> None:
    g, terrain = small_world()
    view = MissionView(g, terrain, ["ugv", "uav1"])
    assert not view.enabled
    one_step(view, g, (3, 4))
    view.layers(0.0, {"reward": np.zeros(g.shape)})
    view.scalars(0.0, {"coverage": 0.0})
    with pytest.raises(ValidationError, match="reward"):
        view.layers(0.0, {"reward": np.zeros((2, 2))})
    view.close()
    view.close()
