"""The operator's seat end to end: ``outrider demo --foxglove`` (the GCS flying the bundled
simulated fleet over MAVLink) serves every topic of the shipped layout to a real Foxglove
protocol client; a threat reported through Foxglove replans the UGV in the step that takes
it; ``outrider ctl`` adds a no-go area and ends the mission; ``replay --verify`` re-runs every
decision, those after the operator's inputs included."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.clock import WallClock
from gcs.observe.log import read_log
from gcs.observe.replay import verify
from tests.support.foxglove_client import FoxgloveClient

_WALL = WallClock()
ROOT = Path(__file__).resolve().parents[3]
LAYOUT = ROOT / "docs" / "foxglove" / "outrider_layout.json"


def _outrider(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


@pytest.mark.slow
def test_foxglove_and_ctl_steer_a_live_mission_and_the_decisions_replay(tmp_path: Path) -> None:
    from gcs.observe.layout import referenced

    out = tmp_path / "run"
    console = tmp_path / "demo.txt"
    with open(console, "w", encoding="utf-8") as f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "demo", "--out", str(out), "--foxglove",
             "127.0.0.1:0", "--no-rrd", "--quiet", "--speedup", "5"],
            cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
    try:
        control = out / "control.json"
        deadline = _WALL.now() + 300
        while not control.exists():
            assert proc.poll() is None, console.read_text()
            assert _WALL.now() < deadline, "the GCS never served its control socket"
            time.sleep(0.2)
        url = json.loads(control.read_text())["foxglove"]
        layout_topics, layout_services = referenced(json.loads(LAYOUT.read_text()))
        with FoxgloveClient(url) as c:
            c.wait_for(lambda: "/ugv/route" in c.topics() and "/vehicles/ugv/fix" in c.topics())
            assert layout_services <= set(c.services)
            c.subscribe(list(c.topics()))
            c.wait_for(lambda: c.received("/ugv/route"))  # a late subscriber gets the route
            route = json.loads(c.decode("/ugv/route", c.received("/ugv/route")[-1]).geojson)
            coords = route["features"][0]["geometry"]["coordinates"]
            lon, lat = coords[len(coords) // 2]
            reply = c.call(
                "/operator/report_threat",
                {"lat": lat, "lon": lon, "radius_m": 200.0, "multiplier": 30.0},
            )
            assert reply["status"] == "applied", reply
            threat_step = reply["now_s"]
            # the local command: a no-go area away from the route, then the end
            lon0, lat0 = coords[0]
            ctl = _outrider("ctl", str(out), "no-go", "quarry", "--circle",
                            str(lat0 + 0.02), str(lon0 + 0.02), "80")  # fmt: skip
            assert ctl.returncode in (0, 1), ctl.stderr  # applied, or refused with a reason
            assert "add_no_go #2" in ctl.stdout
            bad = _outrider("ctl", str(out), "hold", "uav99")
            assert bad.returncode == 2 and "no UAV 'uav99'" in bad.stderr
            c.advertise(1, "/operator/input")
            c.pump(0.3)
            c.publish(1, json.dumps({"kind": "hold_uav", "uav": "uav1"}).encode())
            # every topic of the layout reaches the client, with the log's schemas
            c.subscribe(list(c.topics()))
            need = layout_topics - {"/operator/input"}
            if ctl.returncode == 1:
                need.discard("/operator/no_go")

            def arrived() -> bool | None:
                # a channel advertised later (on a loaded machine the belief layers' first
                # snapshot can come after the subscription above) is subscribed to as it
                # comes, as Foxglove's panels do
                c.subscribe(list(c.topics()))
                return all(c.received(t) for t in need) or None

            try:
                c.wait_for(arrived, timeout_s=240)
            except Exception as exc:  # say which topics never came, and what the GCS said
                missing = sorted(t for t in need if not c.received(t))
                pytest.fail(f"{exc!r}; never received: {missing}; {console.read_text()[-2000:]}")
            c.subscribe(list(c.topics()))
            topics = c.topics()
            assert topics["/vehicles/uav1/fix"]["schemaName"] == "foxglove.LocationFix"
            assert topics["/belief/exposure"]["schemaName"] == "foxglove.Grid"
            assert topics["/gcs/log"]["schemaName"] == "foxglove.Log"
            grid = c.decode("/belief/exposure", c.received("/belief/exposure")[-1])
            assert grid.column_count > 0 and grid.frame_id == "mission"
            status = c.decode("/gcs/status", c.received("/gcs/status")[-1])
            assert {"ugv", "uav1", "uav2", "uav3"} <= set(status["vehicles"])
            # where the mission stands, from the shell: the same record as /gcs/status
            now = _outrider("ctl", str(out), "status")
            assert now.returncode == 0, now.stderr
            assert "m from its goal" in now.stdout and "uav3" in now.stdout, now.stdout
            raw = json.loads(_outrider("ctl", "--json", str(out), "status").stdout)
            st = raw["gcs_status"]
            assert st["now_s"] > threat_step and 0 < st["goal_distance_m"] < 10_000
            assert set(st["vehicles"]) == {"ugv", "uav1", "uav2", "uav3"}
        end = _outrider("ctl", str(out), "end", "--reason", "test over")
        assert end.returncode == 0, end.stdout + end.stderr
        assert proc.wait(timeout=120) == 3, console.read_text()  # ended: not at the goal
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not (out / "control.json").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["aborted"] == "ended by the operator: test over"
    data = read_log(out / "gcs.mcap")
    outs = {o["now_s"]: o for _, o in data.steps}
    step = outs[threat_step]
    # the operator's threat (id -1) comes first, before any a UAV detected in that step, and
    # the UGV was replanned in that step
    assert step["new_threats"][0] == -1 and step["ugv"] is not None, step
    kinds = [o["kind"] for i, _ in data.steps for o in i.get("operator", ())]
    assert kinds[:2] == ["report_threat", "add_no_go"] and kinds[-1] == "end_mission"
    assert "hold_uav" in kinds
    from gcs.mission import build_controller

    result = verify(data, build_controller)
    assert result.mismatch is None, result.message()
    assert os.path.exists(out / "foxglove_layout.json")


@pytest.mark.parametrize(
    ("flag", "service"),
    [("--foxglove", "the Foxglove live server"), ("--view-web", "the Rerun web view's viewer")],
)
def test_a_server_port_in_use_fails_before_anything_is_started_or_written(
    tmp_path: Path, flag: str, service: str
) -> None:
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        for command in ("demo", "gcs"):
            out = tmp_path / command
            run = _outrider(command, flag, f"127.0.0.1:{port}", "--out", str(out))
            assert run.returncode == 2, run.stderr
            assert f"port {port} on 127.0.0.1 is already in use: {service}" in run.stderr
            assert "Traceback" not in run.stderr
            assert not out.exists()  # no half-written run folder
