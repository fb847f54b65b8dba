"""``outrider sim`` as a process: it says READY with its endpoints, serves MAVLink, and stops
cleanly on SIGTERM; bad mission files fail with the file and key named."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs.cli.main import main
from gcs.wire.dialect import register_with_mavutil

MISSION = """
[world]
seed = 1
size_m = 1500.0

[[vehicles]]
type = "ugv"

[[vehicles]]
type = "fixed_wing"
autopilot = "px4"
"""


@pytest.fixture
def sim_process(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], dict]]:
    mission = tmp_path / "m.toml"
    mission.write_text(MISSION)
    cmd = [sys.executable, "-m", "gcs.cli", "sim", "--mission", str(mission), "--base-port", "0",
           "--speedup", "5", "--autopilot", "px4"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("READY "), (
            line,
            proc.stderr.read() if proc.poll() is not None else "",
        )
        yield proc, json.loads(line[len("READY ") :])
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        for f in (proc.stdout, proc.stderr):
            if f is not None:
                f.close()


def test_sim_process_serves_and_stops_on_sigterm(
    sim_process, monkeypatch: pytest.MonkeyPatch
) -> None:
    proc, ready = sim_process
    assert ready["sysids"] == [1, 2] and len(ready["endpoints"]) == 2
    monkeypatch.setenv("MAVLINK20", "1")
    register_with_mavutil()
    c = mavutil.mavlink_connection(ready["endpoints"][1], dialect="outrider", source_system=255)
    try:
        hb = c.wait_heartbeat(timeout=10)
        assert (
            hb is not None
            and hb.get_srcSystem() == 2
            and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        )
    finally:
        c.close()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0


def test_bad_mission_file_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[[vehicles]]\ntype = 'ugv'\nsysid = 0\n")
    assert main(["sim", "--mission", str(f)]) == 2
    assert f"{f}: vehicles[0].sysid: 0 is not in 1..255" in capsys.readouterr().err


def test_a_taken_port_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        f = tmp_path / "m.toml"
        f.write_text(f"[[vehicles]]\ntype = 'ugv'\nendpoint = 'tcp:127.0.0.1:{port}'\n")
        assert main(["sim", "--mission", str(f)]) == 2
    assert f"tcp:127.0.0.1:{port}: cannot listen" in capsys.readouterr().err


def test_payload_only_needs_an_endpoint(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--payload-only"]) == 2
    assert "--payload-only needs --attach" in capsys.readouterr().err


def test_signing_and_port_options_make_the_config(tmp_path: Path) -> None:
    from gcs.cli.sim import SimCmdConfig, sim_config
    from sim.mavlink.link import key_from_passphrase

    mission = tmp_path / "m.toml"
    mission.write_text(MISSION)
    key = tmp_path / "key"
    key.write_text("ab" * 32 + "\n")
    cfg = sim_config(SimCmdConfig(mission=mission, signing_key_file=key, base_port=6000))
    assert cfg.signing_key == bytes.fromhex("ab" * 32)
    assert cfg.signing_timestamp_file == Path(f"{key}.timestamp")
    assert [v.endpoint for v in cfg.vehicles] == ["tcp:127.0.0.1:6000", "tcp:127.0.0.1:6010"]
    assert [v.autopilot for v in cfg.vehicles] == ["ardupilot", "px4"]
    cfg = sim_config(SimCmdConfig(mission=mission, signing_passphrase="pw", autopilot="px4"))
    assert cfg.signing_key == key_from_passphrase("pw") and cfg.signing_timestamp_file is None
    assert {v.autopilot for v in cfg.vehicles} == {"px4"}


def test_payload_only_command_reports_into_the_vehicles_link(tmp_path: Path, monkeypatch) -> None:
    import math

    from gcs.cli.sim import SimCmdConfig, run
    from gcs.wire.tunnel import Unwrapper
    from sim.mavlink.simulator import SimConfig, Simulator
    from sim.mavlink.vehicle import VehicleSpec
    from tests.support.sim_lockstep import small_world

    mission = tmp_path / "m.toml"
    mission.write_text(MISSION)  # the same world as small_world(): seed 1, 1.5 km, truth 0
    spec = VehicleSpec("fixed_wing", "px4", 4, "tcp:127.0.0.1:0", payload=False)
    monkeypatch.setenv("MAVLINK20", "1")
    register_with_mavutil()
    with Simulator(SimConfig(vehicles=(spec,), speedup=2.0), world=small_world()) as sim:
        ap = sim.vehicles[0].autopilot
        ap.state = type(ap.state)(ap.state.x_m, ap.state.y_m, math.pi / 2, 120.0, 30.0)
        ap.armed, ap.landed = True, False
        sim.start()
        gcs = mavutil.mavlink_connection(sim.endpoints[0], dialect="outrider", source_system=255)
        try:
            assert gcs.wait_heartbeat(timeout=5) is not None
            # a GCS says who it is: an autopilot forwards only to links it has heard from
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            cfg = SimCmdConfig(
                mission=mission, payload_only=True, attach=sim.endpoints[0], duration_s=2.0
            )
            assert run(cfg) == 0
            # by default the reports travel wrapped in TUNNEL (what a flight controller or
            # router forwards); unwrapped they are the payload's own messages
            unwrap, fp = Unwrapper(), None
            while fp is None:
                t = gcs.recv_match(type="TUNNEL", blocking=True, timeout=2)
                assert t is not None, "no TUNNEL from the payload"
                fp = next((m for m in unwrap.feed(t) if m.get_type() == "OUTRIDER_FOOTPRINT"), None)
        finally:
            gcs.close()
    assert (fp.get_srcSystem(), fp.get_srcComponent()) == (4, 191)
    assert unwrap.counters.malformed == 0
