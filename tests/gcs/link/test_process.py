"""The GCS link against ``outrider sim`` run as its own process, the way an operator runs it:
the mission file's vehicles, their endpoints from the READY line, 20% loss injected by the
simulator's ``--loss``."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from gcs.link import MavlinkFleet, MissionItem
from gcs.link.stored import first_mismatch
from gcs.live.fleet_config import fleet_config
from gcs.mission import load_mission

MISSION = """
[world]
seed = 1
size_m = 2000.0

[[vehicles]]
name = "ugv"
type = "ugv"
sysid = 1
endpoint = "tcp:127.0.0.1:0"

[[vehicles]]
name = "uav1"
type = "fixed_wing"
autopilot = "px4"
sysid = 2
endpoint = "tcp:127.0.0.1:0"
"""


@contextmanager
def outrider_sim(mission: Path, *args: str) -> Iterator[list[str]]:
    cmd = [sys.executable, "-m", "gcs.cli", "sim", "--mission", str(mission), "--base-port",
           "0", *args]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line.startswith("READY "):
            proc.kill()
            raise AssertionError(f"outrider sim did not start: {line!r} {proc.stderr.read()}")
        yield json.loads(line[len("READY ") :])["endpoints"]
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


@pytest.mark.slow
def test_uploads_through_20_percent_loss_to_an_outrider_sim_process(tmp_path: Path) -> None:
    path = tmp_path / "two.toml"
    path.write_text(MISSION)
    mission = load_mission(path)
    with outrider_sim(path, "--loss", "0.2", "--speedup", "1") as endpoints:
        with MavlinkFleet(fleet_config(mission, endpoints=endpoints)) as fleet:
            fleet.wait_for_vehicles(timeout_s=30.0)
            assert fleet.vehicle("uav1").autopilot.value == "px4"
            for name in ("ugv",):
                v = fleet.vehicle(name)
                st = v.wait_until(lambda s: s.latitude_deg is not None, timeout_s=30.0)
                items = [
                    MissionItem.waypoint(st.latitude_deg + i * 2e-5, st.longitude_deg, 30.0)
                    for i in range(1, 101)
                ]
                report = v.upload_mission(items)
                assert report.verified
                back = v.download_mission()  # what the vehicle's autopilot keeps of them
                assert first_mismatch(items, back, v.autopilot, v.kind) is None
            rx = fleet.rx_totals()
            assert rx.lost > 50  # the loss was real
