"""``outrider demo`` end to end, as a user runs it: the simulator in its own process, the GCS
against it over loopback MAVLink, then ``outrider replay --verify`` on the log it wrote, and
the GCS killed with SIGKILL mid-mission (its log still reads, the simulator goes away)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs.clock import WallClock
from gcs.observe.log import read_log
from gcs.observe.qgc_plan import read_plan
from sim.truth_log import read_truth_log

SHORT_MISSION = """\
# a short mission for the tests: a 2 km procedural world, one UGV and two UAVs
[world]
seed = 1
size_m = 2000.0

[truth]
seed = 0

[[vehicles]]
name = "ugv"
type = "ugv"
sysid = 1

[[vehicles]]
name = "scout1"
type = "fixed_wing"
sysid = 2

[[vehicles]]
name = "scout2"
type = "fixed_wing"
sysid = 3
"""

ROOT = Path(__file__).resolve().parents[3]


def _outrider(*args: str, timeout: float = 900.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _steps_logged(log: Path) -> int:
    if not log.exists():
        return 0
    try:
        return len(read_log(log, frames=False).steps)
    except Exception:  # caught mid-write: look again
        return 0


@contextlib.contextmanager
def _demo_under_way(tmp_path: Path, *extra: str) -> Iterator[tuple[subprocess.Popen[str], Path]]:
    """``outrider demo`` on the short mission as a subprocess, yielded once its log has grown
    past its first flushes (the mission is under way); its stderr goes to demo.err."""
    mission = tmp_path / "short.toml"
    mission.write_text(SHORT_MISSION, encoding="utf-8")
    out = tmp_path / "out"
    err = tmp_path / "demo.err"
    with err.open("w") as err_f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "demo", "--mission", str(mission), "--speedup",
             "20", "--out", str(out), "--quiet", "--no-rrd", *extra],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=err_f, text=True,
        )  # fmt: skip
        try:
            clock = WallClock()
            log = out / "gcs.mcap"
            # under way: ten controller steps logged (however long a loaded machine takes)
            deadline = clock.now() + 600.0
            while _steps_logged(log) < 10:
                if proc.poll() is not None:
                    pytest.fail(f"the demo ended early: {err.read_text()[-3000:]}")
                assert clock.now() < deadline, "the demo never got under way"
                clock.sleep(0.2)
            yield proc, out
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            if proc.stdout is not None and not proc.stdout.closed:
                proc.stdout.close()


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    d = tmp_path_factory.mktemp("demo")
    mission = d / "short.toml"
    mission.write_text(SHORT_MISSION, encoding="utf-8")
    out = d / "out"
    p = _outrider(
        "demo", "--mission", str(mission), "--speedup", "40", "--out", str(out), "--json",
        "--quiet",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    return out, json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_the_demo_flies_to_the_goal_and_reports_the_true_exposure(
    demo_run: tuple[Path, dict[str, object]],
) -> None:
    out, s = demo_run
    assert s["reached_goal"] is True and s["aborted"] is None
    assert s["errors"] == []
    realised = s["realised_exposure"]
    assert isinstance(realised, dict) and realised["E"] > 0 and realised["E_base"] > 0
    assert realised["distance_m"] > 1000
    truth = read_truth_log(out / "truth.json")
    assert s["threats_total"] == len(truth["threats"]) == 10
    assert isinstance(s["detections"], dict) and len(s["detections"]) >= 1
    # the noise-free sensor reports real zones only: every one taken is in the truth
    real = {t["id"] for t in truth["threats"]}
    assert s["threats_detected_real"] == sorted(int(k) for k in s["detections"])
    assert set(s["threats_detected_real"]) <= real and s["false_alarms_taken"] == []
    assert {"gcs.mcap", "view.rrd", "summary.json", "truth.json", "sim.log"} <= {
        p.name for p in out.iterdir()
    }
    # the current plans, as QGroundControl files that read back
    plans = {p.stem: read_plan(p) for p in (out / "plans").glob("*.plan")}
    assert set(plans) == {"ugv", "scout1", "scout2"}
    assert all(len(items) >= 1 for items in plans.values())
    # the log opens and holds every step
    data = read_log(out / "gcs.mcap")
    assert not data.truncated
    assert len(data.steps) == s["steps"]
    assert data.summary is not None and data.summary["reached_goal"] is True
    assert {"ugv", "scout1", "scout2"} <= set(data.fixes)
    assert any(t.startswith("/mavlink/") for t in data.topics)


@pytest.mark.slow
def test_replay_verifies_the_demo_log(demo_run: tuple[Path, dict[str, object]]) -> None:
    out, s = demo_run
    p = _outrider("replay", str(out / "gcs.mcap"), "--verify", "--json")
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads(p.stdout)
    assert summary["verify"]["mismatch"] is None
    assert summary["verify"]["steps"] == s["steps"]


@pytest.mark.slow
def test_a_killed_gcs_leaves_a_readable_log_and_no_simulator(tmp_path: Path) -> None:
    clock = WallClock()
    with _demo_under_way(tmp_path) as (proc, out):
        clock.sleep(1.5)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    log = out / "gcs.mcap"
    data = read_log(log)
    assert data.truncated
    assert len(data.steps) >= 10
    # the simulator saw its stdin close and stopped (it writes its truth log on the way out)
    deadline = clock.now() + 20.0
    truth = out / "truth.json"
    last = truth.stat().st_mtime
    while clock.now() < deadline:
        clock.sleep(0.5)
        now = truth.stat().st_mtime
        if now == last:
            break
        last = now
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(truth) not in ps, "the simulator outlived the killed GCS"


@pytest.mark.parametrize("command", ["gcs", "demo"])
def test_a_bad_mission_file_stops_before_anything_starts(tmp_path: Path, command: str) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(SHORT_MISSION.replace("sysid = 3", "sysid = 300"), encoding="utf-8")
    out = tmp_path / "out"
    p = _outrider(command, "--mission", str(bad), "--out", str(out), timeout=120.0)
    assert p.returncode == 2
    assert f"{bad}: vehicles[2].sysid: 300 is not in 1..255" in p.stderr
    assert not out.exists()  # no log, no simulator started


def test_the_gcs_with_no_vehicle_listening_says_so_and_leaves_nothing(tmp_path: Path) -> None:
    import socket

    ports = []
    for _ in range(3):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    mission = tmp_path / "short.toml"
    mission.write_text(SHORT_MISSION, encoding="utf-8")
    out = tmp_path / "out"
    eps = ",".join(f"tcp:127.0.0.1:{p}" for p in ports)
    p = _outrider(
        "gcs", "--mission", str(mission), "--endpoints", eps, "--out", str(out),
        "--connect-timeout", "2", timeout=120.0,
    )  # fmt: skip
    assert p.returncode == 2
    assert f"tcp:127.0.0.1:{ports[0]}: cannot connect" in p.stderr
    assert not out.exists()


@pytest.mark.slow
def test_ctrl_c_ends_the_demo_cleanly_uavs_sent_home(tmp_path: Path) -> None:
    with _demo_under_way(tmp_path, "--json") as (proc, out):
        os.kill(proc.pid, signal.SIGINT)
        stdout, _ = proc.communicate(timeout=300)
    log = out / "gcs.mcap"
    err = tmp_path / "demo.err"
    assert proc.returncode == 3, err.read_text()[-3000:]
    s = json.loads(stdout.strip().splitlines()[-1])
    assert s["reached_goal"] is False and s["aborted"] == "signal SIGINT"
    data = read_log(log)
    assert not data.truncated and data.summary is not None
    # the UAVs were told to return to launch (COMMAND_LONG NAV_RETURN_TO_LAUNCH = 20 went out)
    from gcs.wire.dialect import outrider as dialect

    mav = dialect.MAVLink(None)
    rtl = 0
    for topic, frames in data.frames.items():
        if topic.endswith("/tx"):
            for _, f in frames:
                for m in mav.parse_buffer(f) or ():
                    if m.get_type() == "COMMAND_LONG" and m.command == 20:
                        rtl += 1
    assert rtl >= 2


def test_silent_vehicles_time_out_in_wall_seconds_and_ctrl_c_stops_the_wait(
    tmp_path: Path,
) -> None:
    import socket

    servers = []
    for _ in range(3):  # they accept the GCS's connection and never say a word
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        s.listen()
        servers.append(s)
    try:
        mission = tmp_path / "short.toml"
        mission.write_text(SHORT_MISSION, encoding="utf-8")
        eps = ",".join(f"tcp:127.0.0.1:{s.getsockname()[1]}" for s in servers)
        args = ["gcs", "--mission", str(mission), "--endpoints", eps, "--quiet", "--speedup", "20"]
        clock = WallClock()
        p = _outrider(*args, "--out", str(tmp_path / "a"), "--connect-timeout", "3")
        took = clock.now()
        assert p.returncode == 2
        assert "nothing heard within 3 s from ugv on tcp:127.0.0.1:" in p.stderr
        assert 3.0 <= took  # wall seconds, though the vehicles' clock is said to run 20x
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", *args, "--out", str(tmp_path / "b")],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        clock.sleep(4.0)
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 130, err[-2000:]
    finally:
        for s in servers:
            s.close()


@pytest.mark.slow
def test_a_team_planning_in_turn_starts_every_uav_and_replays(tmp_path: Path) -> None:
    """``max_plans_per_step = 1`` with four UAVs: three of them get their first plan in later
    steps than the UGV's route; each is started then (armed, mission flown, not left on the
    ground), and the log re-runs step for step -- with the UGV's route changes computed beside
    the step (``route_in_background``), each applied one step after the detection that asked
    for it. (How many cycles are missed depends on how fast a loaded machine steps at speedup
    20: reported, not asserted.)"""
    mission = tmp_path / "team.toml"
    uavs = "".join(f'\n[[vehicles]]\nname = "s{i}"\ntype = "fixed_wing"\n' for i in range(4))
    mission.write_text(
        SHORT_MISSION.split("[[vehicles]]")[0]
        + "[planner]\nmax_plans_per_step = 1\nroute_in_background = true\n\n"
        + '[[vehicles]]\nname = "ugv"\ntype = "ugv"\n'
        + uavs,
        encoding="utf-8",
    )
    out = tmp_path / "out"
    p = _outrider(
        "demo", "--mission", str(mission), "--speedup", "20", "--out", str(out), "--json",
        "--quiet", "--no-rrd",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads(p.stdout.strip().splitlines()[-1])
    assert s["reached_goal"] is True and s["errors"] == []
    assert isinstance(s["missed_cycles"], int) and s["plan_wait_max_s"] >= 0
    assert s["replans"] >= 1  # a threat detected on the way: a route change beside the step
    parts = s["step_parts_ms"]  # where the steps' time went
    assert parts["controller"]["n"] == parts["log"]["n"] == parts["dispatch"]["n"] == s["steps"]
    assert 1 <= parts["layers"]["n"] < s["steps"]
    data = read_log(out / "gcs.mcap", frames=False)
    outs = [out_rec for _, out_rec in data.steps]
    k = next(i for i, o in enumerate(outs) if o["replanned"])  # the first route change
    assert outs[k]["ugv"] is not None and outs[k]["ugv"]["continues_from"] is not None
    # asked for one step before (a detection, or the belief along the route), which sent no
    # route itself: the change was computed beside that step
    assert k >= 2 and outs[k - 1]["ugv"] is None
    for name in ("s0", "s1", "s2", "s3"):
        fixes = data.fixes[name]
        flown = max(
            abs(f.lat_deg - fixes[0].lat_deg) + abs(f.lon_deg - fixes[0].lon_deg) for f in fixes
        )
        assert flown > 0.005, f"{name} never left its home"  # > ~500 m
    v = _outrider("replay", str(out / "gcs.mcap"), "--verify", "--json")
    assert v.returncode == 0, v.stderr[-3000:]
    assert json.loads(v.stdout)["verify"]["mismatch"] is None


def test_the_summary_tells_real_zones_from_false_alarms_and_operator_reports() -> None:
    """A noisy sensor's false alarms taken as zones are not counted among the real ones the
    GCS detected (the simulator's truth says which are real)."""
    import io

    from gcs.cli.demo import print_summary

    s = {
        "reached_goal": True, "aborted": None, "duration_s": 600.0, "ugv_distance_m": 5000.0,
        "realised_exposure": {"E": 2.0, "E_base": 1.8, "E_threat": 0.2},
        "estimated_exposure": 1.9, "detections": {"3": 10.0, "-1": 20.0, "2147483653": 30.0},
        "threats_detected_real": [3], "false_alarms_taken": [2147483653], "threats_total": 10,
        "replans": 4, "route_versions": 5, "uav_plans": 100, "coverage": 0.5, "log": "l",
        "plans": "p", "truth": "t", "sim_log": "s", "errors": [],
    }  # fmt: skip
    out = io.StringIO()
    print_summary(s, out)
    line = next(x for x in out.getvalue().splitlines() if "threats detected" in x)
    assert line.split(None, 2)[2] == (
        "1 of 10 (and 1 reported by the operator); 1 false alarm taken as a zone"
    ), line
