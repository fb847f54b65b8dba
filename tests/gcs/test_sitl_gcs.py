"""The GCS's link layer against real ArduPilot SITL (Rover, Plane, Copter) from
../shared/sitl or $OUTRIDER_SITL_DIR; skipped, with the reason, where the binaries are not.

The same scenarios run against the bundled simulator in tests/gcs/link/test_mission.py; here the
peer is the autopilot itself, so what is checked is what the simulator only models: the read-back of
every item the GCS sends compared with what ArduPilot stores (gcs/link/stored.py), the
simulator's own storage of the same items equal to ArduPilot's, a start from a cold boot (SITL
started, the GCS connected at once), and link statistics that count ArduPilot's own messages.
No timing is asserted: waits are generous and end as soon as the condition holds.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import WallClock
from gcs.link import FleetConfig, MavlinkFleet, MissionItem, VehicleSpec
from gcs.link.modes import Role
from gcs.link.stored import first_mismatch, stored_form
from missions import mission_path
from sim.sitl import SITL_DIR_ENV, SitlFleet, SitlInstance, find_sitl_dir

if find_sitl_dir() is None:
    pytest.skip(
        f"ArduPilot SITL binaries not found (set ${SITL_DIR_ENV} or put them in ../shared/sitl)",
        allow_module_level=True,
    )

from sim.mavlink.mission import MissionItem as SimItem
from sim.mavlink.mission import ardupilot_storage

pytestmark = pytest.mark.slow

SPEEDUP = 5.0
HOME = (49.5034259, 11.2512573, 300.0, 0.0)
READY_S = 600.0  # mission (simulated) seconds: ~25-42 s measured (docs/ardupilot_sitl.md)
KINDS = ["ugv", "fixed_wing", "multicopter"]
ROOT = Path(__file__).resolve().parents[2]


@contextmanager
def gcs_on_sitl(kind: str) -> Iterator[tuple[SitlInstance, MavlinkFleet]]:
    """A SITL instance and the GCS's fleet connected to its SERIAL0 right away (cold)."""
    with SitlInstance(kind, sysid=1, home=HOME, speedup=SPEEDUP) as sitl:
        cfg = FleetConfig(vehicles=(VehicleSpec("v", sitl.serial0, sysid=1),))
        with MavlinkFleet(cfg, clock=WallClock(speedup=SPEEDUP)) as fleet:
            fleet.wait_for_vehicles(timeout_s=60.0)
            yield sitl, fleet


def _offset(dn: float, de: float) -> tuple[float, float]:
    return (
        HOME[0] + dn / 111_320.0,
        HOME[1] + de / (111_320.0 * math.cos(math.radians(HOME[0]))),
    )


def gcs_items() -> list[MissionItem]:
    """Every kind of item the GCS sends (gcs/live/loop.py, gcs/link/vehicle.py), with the values
    that test the storage: NaN yaw, centimetre rounding, integer params, frame families."""
    a, b, c = _offset(200, 0), _offset(200, 200), _offset(0, 200)
    return [
        MissionItem.takeoff(120.0),
        MissionItem.waypoint(*a, 0.0),  # the UGV's waypoints
        MissionItem.waypoint(*b, 120.0),  # a UAV's
        MissionItem.waypoint(
            *c, 0.337, hold_s=5.7, acceptance_radius_m=3.9, pass_radius_m=7.2, yaw_deg=45.0
        ),
        MissionItem.waypoint(*a, 320.004, frame=mavlink.MAV_FRAME_GLOBAL_INT),
        MissionItem.waypoint(*b, 60.0, frame=mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT),
        MissionItem.change_speed(5.5),
        MissionItem.return_to_launch(),
    ]


def _as_sim(item: MissionItem, seq: int) -> SimItem:
    return SimItem(
        seq, item.frame, item.command, 0, int(item.autocontinue), item.param1, item.param2,
        item.param3, item.param4, item.x, item.y, item.z, item.mission_type,
    )  # fmt: skip


def _fields(m: MissionItem | SimItem) -> tuple[float, ...]:
    return (m.frame, m.command, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)


@pytest.mark.parametrize("kind", KINDS)
def test_the_gcs_reads_back_what_ardupilot_stores_and_so_does_the_simulator(kind: str) -> None:
    items = gcs_items()
    with gcs_on_sitl(kind) as (_sitl, fleet):
        v = fleet.vehicle("v")
        v.wait_ready(timeout_s=READY_S)
        report = v.upload_mission(items)  # verified: the read-back is the stored form
        assert report.verified and report.result == "MAV_MISSION_ACCEPTED"
        back = v.download_mission()
        assert len(back) == len(items)
        for i, (sent, got) in enumerate(zip(items, back, strict=True)):
            expect, modelled = stored_form(sent, v.autopilot, v.kind)
            assert modelled and expect.matches(got), (i, sent, expect, got)
            # the bundled simulator's ArduPilot keeps the same
            sim = ardupilot_storage(_as_sim(sent, i + 1), kind)
            assert _fields(sim) == _fields(got), (i, sim, got)
        assert math.isnan(items[1].param4) and back[1].param4 == 0.0  # NaN yaw is not kept
        # every message ArduPilot sent was counted, its own dialect's too (Rover and Plane
        # stream MEMINFO, AHRS, EKF_STATUS_REPORT, ... unasked; Copter only what is asked
        # for), and none was lost on loopback
        rx = fleet.rx_totals()
        assert rx.unknown_msgid == 0 and rx.lost == 0, rx
        if kind != "multicopter":
            assert rx.not_decoded > 0, rx


@pytest.mark.parametrize("kind", KINDS)
def test_a_cold_vehicle_is_started_once_it_is_ready(kind: str) -> None:
    """SITL started and the GCS connected at once, as a user does: fly_mission waits for
    position, home, GPS and the pre-arm checks, uploads (verified), arms and starts."""
    alt = 0.0 if kind == "ugv" else 60.0
    items = [MissionItem.waypoint(*_offset(300.0 * k, 100.0 * k), alt) for k in (1, 2, 3)]
    with gcs_on_sitl(kind) as (_sitl, fleet):
        v = fleet.vehicle("v")
        assert v.not_ready(), "a vehicle at boot should not be ready"
        v.fly_mission(items, takeoff_altitude_m=alt or None, timeout_s=READY_S)
        mission_mode = v.modes.role_mode(Role.MISSION) if v.modes else "AUTO"
        st = v.wait_until(lambda s: s.armed and s.mode == mission_mode, timeout_s=120.0)
        assert not v.not_ready() and st.armed
        if kind != "ugv":
            st = v.wait_until(
                lambda s: (s.relative_altitude_m or 0.0) > 20.0, timeout_s=300.0, what="climb"
            )
        else:
            st = v.wait_until(
                lambda s: (s.ground_speed_m_s or 0.0) > 0.5, timeout_s=120.0, what="drive"
            )


def _restarts(v: object, since: int) -> int:
    return sum(
        "Auto mission changed" in t.text
        for t in v.status_texts(since)  # type: ignore[attr-defined]
    )


def test_a_route_update_to_a_driving_rover_restarts_its_command_once() -> None:
    """ArduPilot Rover in AUTO restarts its current command for every item the mission
    protocol writes (docs/ardupilot_sitl.md (c)); the GCS writes a flying Rover's mission in
    one go over MAVLink FTP: one restart per update, whatever its length, and the read-back is
    the route (the vehicle's list padded with the last item when the new one is shorter)."""
    route = [MissionItem.waypoint(*_offset(250.0 * k, 0.0), 0.0) for k in range(1, 31)]
    with gcs_on_sitl("ugv") as (_sitl, fleet):
        v = fleet.vehicle("v")
        v.fly_mission(route, timeout_s=READY_S)
        v.wait_until(lambda s: (s.ground_speed_m_s or 0.0) > 0.5, timeout_s=300.0, what="drive")
        st = v.state()
        assert st.mission_index is not None
        keep = st.mission_index + 1  # the item driven to stays; the rest bends east
        bent = route[:keep] + [
            MissionItem.waypoint(*_offset(250.0 * k, 150.0), 0.0) for k in range(keep + 1, 31)
        ]
        mark, writes = v.statustext_count, v.ftp_writes
        report = v.upload_mission(bent)
        assert report.verified and v.ftp_writes == writes + 1
        # a shorter route: written the same way, padded with its last item
        shorter = bent[:-10]
        v.upload_mission(shorter)
        assert v.ftp_writes == writes + 2 and v.mission_items == tuple(shorter)
        v.wait_until(lambda s: True, timeout_s=10.0)  # let the texts arrive (mission time)
        assert _restarts(v, mark) <= 2, [t.text for t in v.status_texts(mark)]
        st = v.state()
        assert st.armed and st.mode == "AUTO"
        # the mission protocol, for comparison: a restart per item written
        mark = v.statustext_count
        v.upload_mission(bent, method="mission")
        v.wait_until(lambda s: True, timeout_s=10.0)
        assert _restarts(v, mark) >= 10


# ---- the whole mission: missions/ardupilot_sitl.toml on SITL, payloads through SERIAL1 ------


def _cli(*args: str, **kw: object) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", *args],
        cwd=ROOT,
        text=True,
        **kw,  # type: ignore[call-overload]
    )


def _statustexts(log: Path) -> list[tuple[str, str]]:
    from mcap.reader import make_reader

    out = []
    with log.open("rb") as f:
        for _s, _c, message in make_reader(f).iter_messages(topics=["/gcs/events"]):
            event = json.loads(message.data)
            if event.get("kind") == "StatusTextEvent":
                d = event.get("data", {})
                out.append((d.get("vehicle", ""), d.get("text", "")))
    return out


def test_the_sitl_mission_reaches_the_goal_with_the_payloads_attached_through_serial1(
    tmp_path: Path,
) -> None:
    """The issue's scenario as a user runs it: SITL started cold (a Rover and three Planes,
    missions/ardupilot_sitl.toml), `outrider gcs --speedup 5` at once, the payloads
    (`outrider sim --payload-only`) on each plane's SERIAL1 as on a companion computer; the
    GCS hears them only through ArduPilot's routing (TUNNEL). The goal is reached with every
    vehicle launched, the belief fed by the payloads, at most one restart of the Rover's
    command per route update, 100% of the frames on loopback, and the log replays."""
    mission = mission_path("ardupilot_sitl")
    out = tmp_path / "gcs"
    procs: list[subprocess.Popen[str]] = []
    with SitlFleet.from_mission(mission, speedup=SPEEDUP) as sitl:
        gcs_err = (tmp_path / "gcs.err").open("w")
        gcs = _cli("gcs", "--mission", str(mission), "--speedup", str(SPEEDUP), "--out",
                   str(out), "--max-time", "4000", "--quiet", stdout=subprocess.DEVNULL,
                   stderr=gcs_err)  # fmt: skip
        try:
            planes = [inst for inst in sitl if inst.kind == "fixed_wing"]
            clock = WallClock()
            while not all(p.listening(1) for p in planes):
                assert gcs.poll() is None, (tmp_path / "gcs.err").read_text()[-3000:]
                assert clock.now() < 300.0, "SERIAL1 never listened (the GCS did not connect)"
                clock.sleep(0.2)
            for p in planes:
                procs.append(
                    _cli(
                        "sim",
                        "--mission",
                        str(mission),
                        "--payload-only",
                        "--attach",
                        p.serial1,
                        "--sysid",
                        str(p.sysid),
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    )
                )
            assert gcs.wait(timeout=3000) == 0, (tmp_path / "gcs.err").read_text()[-3000:]
        finally:
            for p in [gcs, *procs]:
                if p.poll() is None:
                    p.terminate()
                    p.wait(timeout=30)
            gcs_err.close()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reached_goal"] and summary["errors"] == [], summary
    pay = summary["payload"]
    assert pay["footprints"] > 100 and pay["tunnel_messages"] > 1000, pay
    assert pay["tunnel_lost"] == 0 and pay["tunnel_malformed"] == 0, pay
    assert summary["coverage"] > 0.2 and summary["detections"], summary
    texts = _statustexts(out / "gcs.mcap")
    restarts = sum(t == "Auto mission changed, restarted command" for _, t in texts)
    assert restarts <= summary["route_versions"], (restarts, summary["route_versions"])
    verify = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "replay", str(out / "gcs.mcap"), "--verify"],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert verify.returncode == 0, verify.stdout[-2000:] + verify.stderr[-2000:]


# ---- through MAVProxy as the router ----------------------------------------------------


def _mavproxy() -> str | None:
    """MAVProxy's mavproxy.py: $OUTRIDER_MAVPROXY, else on PATH (.ci/run installs it in a
    venv of its own: it is not a dependency of the project)."""
    import os
    import shutil

    return os.environ.get("OUTRIDER_MAVPROXY") or shutil.which("mavproxy.py")


@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy not found (set $OUTRIDER_MAVPROXY)")
def test_payload_reports_cross_a_plane_and_mavproxy_to_the_gcs() -> None:
    """A companion computer on a Plane's SERIAL1 sends payload reports wrapped in TUNNEL;
    MAVProxy, the router on SERIAL0, forwards what ArduPilot routes to it, and the GCS on
    MAVProxy's output unwraps every one of them."""
    import socket

    from pymavlink import mavutil

    from gcs.wire.dialect import outrider as dialect
    from gcs.wire.tunnel import Wrapper

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with SitlInstance("fixed_wing", sysid=2, home=HOME, speedup=SPEEDUP) as sitl:
        router = subprocess.Popen(
            [str(_mavproxy()), "--master", sitl.serial0, "--out", f"udp:127.0.0.1:{port}",
             "--daemon", "--non-interactive", "--default-modules", "",
             "--state-basedir", str(ROOT / "runs" / "mavproxy-test")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT,
        )  # fmt: skip
        try:
            cfg = FleetConfig(vehicles=(VehicleSpec("plane", f"udpin:127.0.0.1:{port}", sysid=2),))
            with MavlinkFleet(cfg, clock=WallClock(speedup=SPEEDUP)) as fleet:
                fleet.wait_for_vehicles(timeout_s=120.0)
                clock = WallClock()
                while not sitl.listening(1):
                    assert clock.now() < 120.0, "SERIAL1 never listened"
                    clock.sleep(0.2)
                companion = mavutil.mavlink_connection(
                    sitl.serial1, source_system=2, source_component=191, dialect="ardupilotmega"
                )
                try:
                    wrap, n = Wrapper(2, 191), 300
                    clock.sleep(3.0)  # let the router settle (its first seconds drop frames)
                    for k in range(n):
                        msg = dialect.MAVLink_outrider_footprint_rates_message(
                            k, 10, 20, 41, 41, 0, 112, 0, [k % 100] * 112
                        )
                        for t in wrap.wrap(msg):
                            companion.mav.send(t)
                        clock.sleep(0.02)
                    got: list[object] = []
                    while clock.now() < 120.0 and len(got) < n:
                        got += fleet.payload_messages()
                        clock.sleep(0.1)
                finally:
                    companion.close()
                counts = fleet.tunnel_counters()
        finally:
            router.terminate()
            router.wait(timeout=30)
    assert len(got) == n, (len(got), counts)
    assert counts["messages"] == n and counts["lost"] == 0 and counts["malformed"] == 0
    assert all(getattr(m, "sysid", None) == 2 for m in got)


def test_an_upload_through_20_percent_frame_loss_reads_back_whole() -> None:
    """A 100-item mission to ArduPilot Rover through a proxy that drops 20% of the MAVLink
    frames each way (benchmarks/bench_sitl.py measures how long it takes)."""
    from benchmarks.bench_sitl import LossyProxy

    items = [MissionItem.waypoint(*_offset(5.0 * k, 0.0), 0.0) for k in range(1, 101)]
    with SitlInstance("ugv", sysid=1, home=HOME, speedup=1.0) as sitl:
        port = int(sitl.serial0.rsplit(":", 1)[1])
        proxy = LossyProxy(("127.0.0.1", port), loss=0.2, seed=5)
        try:
            cfg = FleetConfig(vehicles=(VehicleSpec("rover", proxy.endpoint, sysid=1),))
            with MavlinkFleet(cfg) as fleet:
                fleet.wait_for_vehicles(timeout_s=60.0)
                v = fleet.vehicle("rover")
                v.wait_until(lambda s: s.capabilities is not None, timeout_s=120.0)
                report = v.upload_mission(items, method="mission")
                assert report.verified and report.retransmissions > 0
                assert first_mismatch(items, v.download_mission(), v.autopilot, v.kind) is None
        finally:
            proxy.close()
        assert proxy.dropped > 50


# ---- a GCS killed mid-mission, resumed (issue 15) -------------------------------------------


def test_a_gcs_killed_mid_mission_resumes_on_sitl_and_the_log_verifies(tmp_path: Path) -> None:
    """SITL (a Rover and three Planes) flies missions/ardupilot_sitl.toml; the GCS is killed
    with SIGKILL once the UAVs have had several plans; the vehicles fly on (ArduPilot's GCS
    failsafe is off by default: FS_GCS_ENABLE / FS_GCS_ENABL 0); `outrider gcs --resume`
    reconnects, reads back each mission as ArduPilot stores it, reaches the goal, and the log
    verifies across the restart."""
    import os
    import signal

    from gcs.mission import build_controller
    from gcs.observe.log import read_log
    from gcs.observe.replay import verify

    mission = mission_path("ardupilot_sitl")
    out = tmp_path / "gcs"
    clock = WallClock()
    with SitlFleet.from_mission(mission, speedup=SPEEDUP) as _sitl:
        with (tmp_path / "gcs1.err").open("w") as err1:
            first = _cli("gcs", "--mission", str(mission), "--speedup", str(SPEEDUP), "--out",
                         str(out), "--quiet", stdout=subprocess.DEVNULL, stderr=err1)  # fmt: skip
            try:
                while True:
                    assert first.poll() is None, (tmp_path / "gcs1.err").read_text()[-3000:]
                    assert clock.now() < 900.0, "the first GCS never got its UAVs planning"
                    try:
                        data = read_log(out / "gcs.mcap", frames=False)
                    except Exception:  # not there yet, or caught mid-write
                        data = None
                    flying = (
                        data is not None
                        and bool(data.status)
                        and all(
                            v["mode"] == "AUTO" and v["armed"]
                            for v in data.status[-1]["vehicles"].values()
                        )
                    )  # every vehicle started: a start cut short is restarted, not kept
                    if flying and sum(len(o["uavs"]) for _, o in data.steps) >= 9:
                        break
                    clock.sleep(1.0)
            finally:
                os.kill(first.pid, signal.SIGKILL)
                first.wait()
        before = read_log(out / "gcs.mcap", frames=False)
        with (tmp_path / "gcs2.err").open("w") as err2:
            second = _cli("gcs", "--resume", str(out), "--speedup", str(SPEEDUP), "--quiet",
                          "--max-time", "4000", stdout=subprocess.DEVNULL, stderr=err2)  # fmt: skip
            try:
                assert second.wait(timeout=3000) == 0, (tmp_path / "gcs2.err").read_text()[-3000:]
            finally:
                if second.poll() is None:
                    second.terminate()
                    second.wait(timeout=30)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reached_goal"], summary
    resume = summary["resume"]
    assert set(resume["vehicles"]) == {"rover", "plane1", "plane2", "plane3"}
    # a vehicle still flying its mission (AUTO, armed) is never restarted: kept, or -- when the
    # GCS died between logging a plan (written ahead) and its upload, which a kill right after a
    # planning cycle hits -- re-uploaded, saying what differs; one not flying (a plane whose
    # plan ran out meanwhile is in RTL: ArduPlane's end of mission) is started again
    for v in resume["vehicles"].values():
        if v["mode"] == "AUTO" and v["armed"]:
            assert v["action"] in ("kept", "re-uploaded"), v
            assert v["action"] == "kept" or "differs" in v["why"], v
        else:
            assert v["action"] == "restarted", v
    assert resume["vehicles"]["rover"]["action"] == "kept", resume
    data = read_log(out / "gcs.mcap", frames=False)
    assert [s.path.name for s in data.segments] == ["gcs.mcap", "gcs.1.mcap"]
    assert len(data.steps) > len(before.steps)
    result = verify(data, build_controller)
    assert result.mismatch is None, result.message()
