"""The live Foxglove server, spoken to by a real Foxglove WebSocket protocol client: it
advertises the mission log's channels, streams what is logged, and turns service calls and
client publishing into operator inputs the controller applies (or refuses, with the reason)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from gcs.controller import ControllerConfig, MissionController, Telemetry
from gcs.experiments.trial import load_terrain, setup_trial
from gcs.live.foxglove_server import INPUT_TOPIC, FoxgloveLive
from gcs.live.operator import OperatorDesk
from gcs.observe.log import MissionLog, read_log
from gcs.records import encode_input, encode_output
from tests.support.foxglove_client import FoxgloveClient
from tests.support.small import SMALL


class _Loop:
    """What the live loop does with the desk, on a thread: step, log, settle."""

    def __init__(self, mlog: MissionLog, desk: OperatorDesk) -> None:
        terrain = load_terrain(SMALL)
        setup = setup_trial(SMALL, terrain, 1, 2)
        cfg = ControllerConfig(start_cell=setup.start, goal_cell=setup.goal, n_uavs=2)
        self.ctl = MissionController(terrain, cfg)
        ux, uy = self.ctl.grid.cell_to_world(*setup.start)
        self.tel = [Telemetry(0, float(ux), float(uy), 0.0)] + [
            Telemetry(i + 1, x, y, yaw, 120.0) for i, (x, y, yaw) in enumerate(setup.uav_poses)
        ]
        self.mlog, self.desk = mlog, desk
        self.now = 0.0
        self.outputs: list[dict] = []
        self._stop = threading.Event()
        self.step()  # the first route
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def step(self) -> None:
        ops = self.desk.take()
        res = self.ctl.step(self.now, self.tel, [], ops)
        out = encode_output(self.now, res)
        self.mlog.step(encode_input(self.now, self.tel, [], ops), out)
        self.outputs.append(out)
        self.desk.settle(res.operator, self.now)
        self.now += 0.5

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            self.step()

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(10)


@pytest.fixture
def served(tmp_path: Path):
    terrain = load_terrain(SMALL)
    mlog = MissionLog(
        tmp_path / "gcs.mcap",
        mission_text="# test\n",
        mission_source="test.toml",
        grid=terrain.grid,
        vehicles=[("ugv", "ugv"), ("uav1", "multicopter"), ("uav2", "multicopter")],
        unix_epoch_s=1.7e9,
    )
    desk = OperatorDesk(terrain.grid, ["uav1", "uav2"])
    live = FoxgloveLive(mlog.context, desk, port=0, wait_s=20.0)
    loop = _Loop(mlog, desk)
    try:
        yield live, loop, mlog
    finally:
        loop.stop()
        live.close()
        mlog.close()


def test_the_server_streams_the_log_channels_with_their_schemas(served) -> None:
    live, loop, mlog = served
    with FoxgloveClient(live.url) as c:
        c.wait_for(lambda: c.server_info is not None)
        assert {"clientPublish", "services"} <= set(c.server_info["capabilities"])
        assert "json" in c.server_info["supportedEncodings"]
        lat, lon = loop.ctl.grid.world_to_latlon(loop.tel[0].x_m, loop.tel[0].y_m)
        mlog.vehicle_fix(loop.now, "ugv", float(lat), float(lon), 400.0, 0.3)
        c.wait_for(lambda: "/vehicles/ugv/fix" in c.topics())
        topics = c.topics()
        assert topics["/vehicles/ugv/fix"]["schemaName"] == "foxglove.LocationFix"
        assert topics["/controller/output"]["encoding"] == "json"
        c.subscribe(["/vehicles/ugv/fix", "/controller/output"])
        c.pump(0.5)
        mlog.vehicle_fix(loop.now, "ugv", float(lat), float(lon), 401.0, 0.3)
        c.wait_for(lambda: c.received("/vehicles/ugv/fix"))
        fix = c.decode("/vehicles/ugv/fix", c.received("/vehicles/ugv/fix")[-1])
        assert fix.latitude == pytest.approx(float(lat)) and fix.altitude == 401.0
        c.wait_for(lambda: c.received("/controller/output"))
        out = c.decode("/controller/output", c.received("/controller/output")[-1])
        assert {"now_s", "ugv", "uavs"} <= set(out)


def test_a_threat_reported_by_service_call_replans_the_ugv(served) -> None:
    live, loop, _mlog = served
    cells = loop.ctl.route.cells
    r, c_ = cells[len(cells) // 2]
    x, y = loop.ctl.grid.cell_to_world(r, c_)
    lat, lon = loop.ctl.grid.world_to_latlon(x, y)
    with FoxgloveClient(live.url) as c:
        c.wait_for(lambda: "/operator/report_threat" in c.services)
        svc = c.services["/operator/report_threat"]
        req_schema = json.loads(svc["request"]["schema"])
        assert set(req_schema["required"]) == {"lat", "lon", "radius_m", "multiplier"}
        reply = c.call(
            "/operator/report_threat",
            {"lat": float(lat), "lon": float(lon), "radius_m": 150.0, "multiplier": 15.0},
        )
        assert reply["status"] == "applied" and reply["kind"] == "report_threat"
        # the step that applied it replanned the UGV
        step = next(o for o in loop.outputs if o.get("operator"))
        assert step["now_s"] == reply["now_s"] and step["ugv"] is not None
        assert step["new_threats"] == [-1]
        # a malformed request fails the call with what is wrong, and reaches no step
        with pytest.raises(RuntimeError, match="radius_m must be > 0"):
            c.call(
                "/operator/report_threat",
                {"lat": float(lat), "lon": float(lon), "radius_m": -1.0, "multiplier": 2.0},
            )
        with pytest.raises(RuntimeError, match="no UAV 'uav9'"):
            c.call("/operator/hold_uav", {"uav": "uav9"})
        # a refusal by the controller comes back as refused, with the reason
        gone = c.call("/operator/remove_no_go", {"name": "nothing"})
        assert gone["status"] == "refused" and "no no-go area" in gone["detail"]


def test_inputs_published_on_the_operator_topic_reach_the_controller(served) -> None:
    live, loop, mlog = served
    with FoxgloveClient(live.url) as c:
        c.wait_for(lambda: c.server_info is not None)
        c.advertise(7, INPUT_TOPIC)
        c.pump(0.3)
        c.publish(7, json.dumps({"kind": "hold_uav", "uav": "uav2"}).encode())
        c.wait_for(lambda: 2 in loop.ctl.held, timeout_s=30)
        c.publish(7, b"{not json")
        c.publish(7, json.dumps({"kind": "teleport"}).encode())
        c.wait_for(lambda: len(c.statuses) >= 2, timeout_s=30)
        text = " ".join(s["message"] for s in c.statuses)
        assert "not JSON" in text and "unknown operator request kind 'teleport'" in text
    loop.stop()
    mlog.close()
    data = read_log(mlog.path)
    ops = [i["operator"] for i, _ in data.steps if "operator" in i]
    assert ops == [[{"kind": "hold_uav", "input_id": 1, "uav": 2}]]


def test_a_taken_port_is_a_clear_error(served) -> None:
    live, loop, mlog = served
    from planners.errors import ValidationError

    with pytest.raises(ValidationError, match=f"cannot serve Foxglove on 127.0.0.1:{live.port}"):
        FoxgloveLive(mlog.context, loop.desk, port=live.port)
