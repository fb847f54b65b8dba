"""Real ArduPilot SITL (sim.sitl): the launcher, ``outrider sitl``, and what ArduPilot stores.

Skipped, as a whole, where the SITL binaries are not found ($OUTRIDER_SITL_DIR, else
../shared/sitl beside the repository or the current directory). With them, the slow tests
check on the real autopilots the rules docs/ardupilot_sitl.md reports: the stored form of every
mission item the GCS sends (:func:`stored_form`), the mission protocol's answers, and when a
Rover in AUTO restarts its current command.

The same helpers reproduce the study behind that document::

    python -m tests.sim.test_sitl [ugv|fixed_wing|multicopter ...]   # JSON on stdout

Timing is never asserted: every wait has a timeout many times what was measured on a loaded
2-core machine (readiness at ``--speedup 5``: about 10 s of wall time).
"""

from __future__ import annotations

import json
import math
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs.clock import WallClock
from gcs.mission import MissionFileError
from sim.sitl import (
    SITL_DIR_ENV,
    SitlError,
    SitlFleet,
    SitlInstance,
    find_sitl_dir,
    instance_for_endpoint,
    require_sitl_dir,
    serial_port,
    sitl_dir_candidates,
)

if __name__ != "__main__" and find_sitl_dir() is None:
    pytest.skip(
        f"ArduPilot SITL binaries not found (set ${SITL_DIR_ENV} to the directory holding "
        "ardurover/arduplane/arducopter, or put them in ../shared/sitl)",
        allow_module_level=True,
    )

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mav_common

from tests.support.plain_gcs import (
    BOOT_TIMEOUT_S,
    CHANGE_SPEED,
    GLOBAL_INT,
    HOME,
    LAT7,
    LON7,
    MISSION,
    MODES,
    READY_TIMEOUT_S,
    REL_INT,
    REPLY_TIMEOUT_S,
    RTL,
    SETTLE_S,
    TAKEOFF,
    TERRAIN_INT,
    WAYPOINT,
    Gcs,
    Item,
    Upload,
    home_item,
)


@pytest.fixture(autouse=True)
def _mavlink2(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """MAVLink 2 (mission_type fields) with ArduPilot's dialect; mavutil's global dialect
    is put back after, for the tests that set their own."""
    monkeypatch.setenv("MAVLINK20", "1")
    saved = (mavutil.mavlink, mavutil.current_dialect)
    yield
    mavutil.mavlink, mavutil.current_dialect = saved


@pytest.fixture
def gcs_on() -> Iterator[Callable[[SitlInstance], Gcs]]:
    """``gcs_on(instance)``: a :class:`Gcs` on its SERIAL0, closed before the instance stops
    (a pymavlink client whose peer vanished prints "EOF on TCP socket" without end)."""
    opened: list[Gcs] = []

    def connect(inst: SitlInstance) -> Gcs:
        g = Gcs(inst.serial0, inst.sysid)
        opened.append(g)
        return g

    yield connect
    for g in opened:
        g.close()


# ---- the stored form: what a download returns for what was uploaded --------------------------

_STORED_FRAME = {  # location commands: the non-INT frame of what was sent
    apm.MAV_FRAME_GLOBAL: apm.MAV_FRAME_GLOBAL,
    apm.MAV_FRAME_GLOBAL_INT: apm.MAV_FRAME_GLOBAL,
    apm.MAV_FRAME_MISSION: apm.MAV_FRAME_GLOBAL,
    apm.MAV_FRAME_GLOBAL_RELATIVE_ALT: apm.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    apm.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: apm.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    apm.MAV_FRAME_GLOBAL_TERRAIN_ALT: apm.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    apm.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: apm.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}


def stored_alt(z: float) -> float:
    """An altitude as read back: float32 metres truncated toward zero to whole centimetres
    (``int32(z * 100f)``), returned as ``cm * 0.01f``."""
    cm = int(np.float32(z) * np.float32(100.0))
    return float(np.float32(cm) * np.float32(0.01))


def _u16(v: float) -> int:
    return int(v) & 0xFFFF  # float -> uint16_t on x86-64: truncate, wrap


def stored_form(kind: str, sent: Item, seq: int = 1) -> Item:
    """What this ArduPilot (4.7.0-dev SITL) returns on download for ``sent`` at ``seq`` >= 1
    (item 0 reads back as the vehicle's home, whatever was sent). For the commands the GCS
    sends: NAV_WAYPOINT, NAV_TAKEOFF, DO_CHANGE_SPEED, NAV_RETURN_TO_LAUNCH."""
    assert seq >= 1
    p = [0.0, 0.0, 0.0, 0.0]
    location = sent.command in (WAYPOINT, TAKEOFF)
    if sent.command == WAYPOINT:
        if kind == "fixed_wing":  # acceptance radius and pass-by distance, bytes of one uint16
            p[1] = float(min(255, _u16(sent.param2)))
            p[2] = float(min(255, _u16(sent.param3)))
        else:  # hold time, whole seconds (uint16)
            p[0] = float(_u16(sent.param1))
    elif sent.command == TAKEOFF:
        p[0] = float(_u16(sent.param1))  # pitch (plane) / unused (copter, rover), uint16
    elif sent.command == CHANGE_SPEED:
        p[0] = float(int(sent.param1) & 0xFF)  # speed type, uint8
        p[1] = float(np.float32(sent.param2))  # speed m/s
        p[2] = float(np.float32(sent.param3))  # throttle %
    elif sent.command != RTL:
        raise ValueError(f"no stored-form rule for command {sent.command}")
    return Item(
        command=sent.command,
        frame=_STORED_FRAME[sent.frame] if location else apm.MAV_FRAME_GLOBAL,
        param1=p[0],
        param2=p[1],
        param3=p[2],
        param4=0.0,
        x=sent.x if location else 0,
        y=sent.y if location else 0,
        z=stored_alt(sent.z) if location else 0.0,
        current=0,
        autocontinue=1,
        mission_type=sent.mission_type,
    )


_N7, _E7 = LAT7 + 9000, LON7 + 13000  # ~100 m north, ~90 m east of home
_WP = Item(WAYPOINT, REL_INT, 0.0, 0.0, 0.0, math.nan, _N7, _E7, 120.0)
PROBES: dict[str, Item] = {
    # what the GCS sends
    "waypoint z=0 (UGV)": replace(_WP, z=0.0),
    "waypoint z=120 (UAV)": _WP,
    "waypoint params 5,3,7,45": replace(_WP, param1=5, param2=3, param3=7, param4=45),
    "takeoff": Item(TAKEOFF, REL_INT, 15.0, 0.0, 0.0, math.nan, 0, 0, 120.0),
    "change speed": Item(CHANGE_SPEED, MISSION, 1.0, 5.0, -1.0, 0.0),
    "return to launch": Item(RTL, MISSION),
    # altitude rounding, frames, flags
    "z=120.004": replace(_WP, z=120.004),
    "z=0.33": replace(_WP, z=0.33),
    "z=0.339": replace(_WP, z=0.339),
    "z=-0.339": replace(_WP, z=-0.339),
    "z=2.675": replace(_WP, z=2.675),
    "GLOBAL_INT z=420": replace(_WP, frame=GLOBAL_INT, z=420.0),
    "TERRAIN_ALT_INT z=50": replace(_WP, frame=TERRAIN_INT, z=50.0),
    "MISSION frame waypoint": replace(_WP, frame=MISSION),
    "autocontinue=0": replace(_WP, autocontinue=0),
    "current=1": replace(_WP, current=1),
    # parameter storage widths
    "hold 2.5 s": replace(_WP, param1=2.5),
    "hold -1 s": replace(_WP, param1=-1.0),
    "acceptance 2.9, pass-by 7.9": replace(_WP, param2=2.9, param3=7.9),
    "acceptance 300": replace(_WP, param2=300.0),
    "pass-by -7": replace(_WP, param3=-7.0),
    "takeoff pitch 15.7": Item(TAKEOFF, REL_INT, 15.7, 2.0, 3.0, 4.0, 0, 0, 120.0),
    "change speed 2.7, 5.25, 33.3, 7": Item(CHANGE_SPEED, MISSION, 2.7, 5.25, 33.3, 7.0),
    "change speed with x, y, z": Item(CHANGE_SPEED, MISSION, 1.0, 5.0, -1.0, 0.0, 123, 456, 7.5),
    "return to launch with params": Item(RTL, REL_INT, 1.0, 2.0, 3.0, 4.0, 123, 456, 7.5),
}


def round_trips(g: Gcs) -> dict[str, tuple[Item, Upload, list[Item]]]:
    """Upload ``[home, probe]`` for every probe and download it back."""
    out = {}
    for name, probe in PROBES.items():
        up = g.upload([home_item(), probe])
        out[name] = (probe, up, g.download() if up.ack == apm.MAV_MISSION_ACCEPTED else [])
    return out


# ---- finding the binaries, endpoints ---------------------------------------------------------


def test_the_binaries_are_found_and_a_wrong_dir_is_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    d = find_sitl_dir()
    assert d is not None and (d / "ardurover").exists()
    monkeypatch.setenv(SITL_DIR_ENV, str(tmp_path / "nothing"))
    assert find_sitl_dir() is None
    with pytest.raises(SitlError, match=rf"\${SITL_DIR_ENV}: {tmp_path / 'nothing'}"):
        require_sitl_dir()
    monkeypatch.delenv(SITL_DIR_ENV)
    monkeypatch.chdir(tmp_path)
    where = [p for _how, p in sitl_dir_candidates()]
    assert len(where) == 2 and where[1] == tmp_path.resolve().parent / "shared" / "sitl"


def test_instances_come_from_endpoints() -> None:
    assert instance_for_endpoint("tcp:127.0.0.1:5760") == 0
    assert instance_for_endpoint("tcp:localhost:5790") == 3
    assert serial_port(3, 0) == 5790 and serial_port(3, 1) == 5792 and serial_port(3, 2) == 5793
    for bad, why in (
        ("udpout:127.0.0.1:5760", "not a tcp endpoint"),
        ("tcp:10.0.0.5:5760", "not the loopback address"),
        ("tcp:127.0.0.1:5765", "not 5760 + 10 * instance"),
        ("tcp:127.0.0.1:5000", "not 5760 + 10 * instance"),
    ):
        with pytest.raises(SitlError, match=re.escape(why)):
            instance_for_endpoint(bad)


def _mission(tmp_path: Path, endpoint: str, kind: str = "ugv", sysid: int = 3) -> Path:
    f = tmp_path / "m.toml"
    f.write_text(
        f'[[vehicles]]\nname = "r"\ntype = "{kind}"\nsysid = {sysid}\n'
        f'endpoint = "{endpoint}"\nhome = [{HOME[0]}, {HOME[1]}]\nhome_alt_m = 300.0\n'
    )
    return f


def test_a_mission_endpoint_that_is_no_sitl_instance_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gcs.cli.main import main

    f = _mission(tmp_path, "udpout:127.0.0.1:14550")
    with pytest.raises(MissionFileError, match=r"vehicles\[0\]\.endpoint: endpoint 'udpout:"):
        SitlFleet.from_mission(f)
    assert main(["sitl", "--mission", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"{f}: vehicles[0].endpoint" in err and "not a tcp endpoint" in err


def test_the_shipped_sitl_mission_maps_to_instances_0_to_3() -> None:
    from missions import mission_path

    fleet = SitlFleet.from_mission(mission_path("ardupilot_sitl"), speedup=5)
    assert [(i.name, i.vehicle.binary, i.instance, i.sysid) for i in fleet] == [
        ("rover", "ardurover", 0, 1),
        ("plane1", "arduplane", 1, 2),
        ("plane2", "arduplane", 2, 3),
        ("plane3", "arduplane", 3, 4),
    ]
    cmd = fleet["plane1"].command()
    assert cmd[1:4] == ["--model", "plane", "-I"] and "49.5133213,11.2696727,300,0" in cmd


# ---- the launcher --------------------------------------------------------------------------------


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_instances_get_free_numbers_and_stop_on_errors() -> None:
    a = SitlInstance("ugv", sysid=5)
    b = SitlInstance("fixed_wing", sysid=6)
    with pytest.raises(RuntimeError, match="boom"), SitlFleet([a, b]):
        assert a.instance != b.instance and min(a.instance, b.instance) >= 10
        assert a.running() and b.running() and a.workdir is not None and a.workdir.is_dir()
        pids, workdir = (a.pid, b.pid), a.workdir
        raise RuntimeError("boom")
    assert not a.running() and not b.running() and all(_gone(p) for p in pids)
    assert not workdir.exists()  # a temporary workdir goes with its instance


def test_an_instance_whose_ports_are_taken_is_refused() -> None:
    probe = SitlInstance("ugv").start()  # a free number, released right after
    number = probe.instance
    probe.stop()
    assert number is not None
    with socket.socket() as s:
        s.bind(("127.0.0.1", serial_port(number, 2)))
        s.listen(1)
        with pytest.raises(SitlError, match=f"ports in use \\(tcp {serial_port(number, 2)}"):
            SitlInstance("ugv", instance=number).start()


@pytest.mark.slow
def test_a_rover_serves_its_heartbeat_and_is_gone_after_the_context(gcs_on: Any) -> None:
    with SitlInstance("rover", sysid=42, home=HOME, speedup=2) as s:
        assert s.serial0 == f"tcp:127.0.0.1:{5760 + 10 * s.instance}"
        g = gcs_on(s)
        hb = g.wait("HEARTBEAT", REPLY_TIMEOUT_S)
        assert hb.get_srcSystem() == 42 and hb.type == apm.MAV_TYPE_GROUND_ROVER
        assert hb.autopilot == apm.MAV_AUTOPILOT_ARDUPILOTMEGA
        g.close()
        pid = s.pid
    assert pid is not None and _gone(pid) and s.returncode is not None


# ---- outrider sitl ----------------------------------------------------------------------------


class _Cli:
    """``outrider sitl`` as a process; its stdout lines (read by a thread) with a deadline."""

    def __init__(self, mission: Path) -> None:
        cmd = [sys.executable, "-m", "gcs.cli", "sitl", "--mission", str(mission),
               "--speedup", "2"]  # fmt: skip
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def read_until(self, prefix: str, timeout: float) -> str:
        clock = WallClock()
        while (left := timeout - clock.now()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            self.seen.append(line)
            if line.startswith(prefix):
                return line
        raise AssertionError(f"no {prefix!r} line: {self.seen} {self.finish(5)[1]}")

    def finish(self, timeout: float) -> tuple[int | None, str]:
        assert self.proc.stderr is not None
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=10)
        err = self.proc.stderr.read()
        self.proc.stderr.close()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode, err

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            self.finish(30)


@pytest.fixture
def cli(tmp_path: Path) -> Iterator[tuple[_Cli, int, str]]:
    """``outrider sitl`` with one rover on a free instance: (process, sitl pid, endpoint)."""
    probe = SitlInstance("ugv").start()  # find a free instance number
    number = probe.instance
    probe.stop()
    endpoint = f"tcp:127.0.0.1:{serial_port(number or 0, 0)}"
    c = _Cli(_mission(tmp_path, endpoint))
    try:
        line = c.read_until("r: ", BOOT_TIMEOUT_S)
        assert f"instance {number} sysid 3 SERIAL0 {endpoint}" in line, line
        assert f"SERIAL2 tcp:127.0.0.1:{serial_port(number or 0, 2)}" in line
        pid = int(line.split(" pid ")[1].split()[0])
        ready = json.loads(c.read_until("READY ", BOOT_TIMEOUT_S)[len("READY ") :])
        assert ready == {"names": ["r"], "endpoints": [endpoint], "sysids": [3]}
        yield c, pid, endpoint
    finally:
        c.close()


@pytest.mark.slow
def test_outrider_sitl_serves_and_stops_on_sigint(cli: Any) -> None:
    c, pid, endpoint = cli
    g = Gcs(endpoint, 3)
    try:
        hb = g.wait("HEARTBEAT", REPLY_TIMEOUT_S)
        assert hb is not None and hb.type == apm.MAV_TYPE_GROUND_ROVER
    finally:
        g.close()
    c.proc.send_signal(signal.SIGINT)
    rc, err = c.finish(60)
    assert rc == 0, err
    assert _gone(pid)


@pytest.mark.slow
def test_outrider_sitl_fails_when_an_instance_dies(cli: Any) -> None:
    c, pid, _endpoint = cli
    os.kill(pid, signal.SIGKILL)
    rc, err = c.finish(60)
    assert rc == 2, err
    assert "r: ardurover (instance" in err and "exited with status -9" in err, err
    assert "its output ends:" in err and "--sysid 3" in err  # the log tail: the command line


# ---- what ArduPilot stores, and how it answers ---------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["ugv", "fixed_wing", "multicopter"])
def test_the_stored_form_of_every_item_the_gcs_sends(kind: str, gcs_on: Any) -> None:
    with SitlInstance(kind, home=HOME, speedup=2) as s:
        g = gcs_on(s)
        g.upload_when_booted([home_item()])
        wrong = {}
        for name, (sent, up, items) in round_trips(g).items():
            assert up.ack == apm.MAV_MISSION_ACCEPTED and up.ack_mission_type == 0, (name, up)
            assert {r[0] for r in up.requests} == {"MISSION_REQUEST"}  # never ..._INT
            assert len(items) == 2
            d = stored_form(kind, sent).diff(items[1])
            if d:
                wrong[name] = d
            # item 0 is the vehicle's home, not what was sent: zeros until home is set
            assert items[0].frame == apm.MAV_FRAME_GLOBAL and items[0].command == WAYPOINT
        assert not wrong, wrong


@pytest.mark.slow
def test_mission_protocol_answers(gcs_on: Any) -> None:
    with SitlInstance("ugv", home=HOME, speedup=2) as s:
        g = gcs_on(s)
        mission = [home_item(), PROBES["waypoint z=0 (UGV)"], PROBES["return to launch"]]
        g.upload_when_booted(mission)
        # (a) an item re-sent after the final MISSION_ACK: MISSION_ACK ERROR, its mission_type
        for seq, mission_type in ((2, 0), (0, 0), (2, apm.MAV_MISSION_TYPE_FENCE)):
            mark = len(g.log)
            g.send_item(seq, replace(mission[seq], mission_type=mission_type))
            ack = g.wait("MISSION_ACK", REPLY_TIMEOUT_S, since=mark)
            assert (ack.type, ack.mission_type) == (apm.MAV_MISSION_ERROR, mission_type)
        # (b) a download while an upload is in progress: MISSION_ACK DENIED
        mark = len(g.log)
        g.conn.mav.mission_count_send(g.target, 1, len(mission), 0)
        req = g.wait("MISSION_REQUEST", REPLY_TIMEOUT_S, since=mark)
        assert req.seq == 0
        for ask in (
            lambda: g.conn.mav.mission_request_list_send(g.target, 1, 0),
            lambda: g.conn.mav.mission_request_int_send(g.target, 1, 0, 0),
        ):
            mark = len(g.log)
            ask()
            ack = g.wait(("MISSION_ACK", "MISSION_COUNT", "MISSION_ITEM_INT"), 5, since=mark)
            assert ack.get_type() == "MISSION_ACK", ack
            assert (ack.type, ack.mission_type) == (apm.MAV_MISSION_DENIED, 0)
        # ... and the upload goes on: ArduPilot asks for item 0 again (every simulated second)
        up = g.answer_requests(mission, since=len(g.log))
        assert up.ack == apm.MAV_MISSION_ACCEPTED and up.requests[0] == ("MISSION_REQUEST", 0)
        # an upload left unfinished: OPERATION_CANCELLED after ArduPilot's timeout
        mark = len(g.log)
        g.conn.mav.mission_count_send(g.target, 1, len(mission), 0)
        ack = g.wait("MISSION_ACK", 120, since=mark)
        assert (ack.type, ack.mission_type) == (apm.MAV_MISSION_OPERATION_CANCELLED, 0)
        said = g.wait("STATUSTEXT", REPLY_TIMEOUT_S, lambda m: "upload timeout" in m.text, mark)
        assert said is not None and said.text == "Mission upload timeout"
        # refused items: a local frame, a NaN altitude
        bad = [
            (replace(_WP, frame=apm.MAV_FRAME_LOCAL_NED), apm.MAV_MISSION_UNSUPPORTED_FRAME),
            (replace(_WP, z=math.nan), apm.MAV_MISSION_INVALID_PARAM7),
        ]
        for item, result in bad:
            assert g.upload([home_item(), item]).ack == result


def _auto_mission() -> list[Item]:
    north = [1500.0, 1520.0, 1540.0]  # metres: the first leg takes minutes of simulated time
    return [home_item()] + [
        Item(WAYPOINT, REL_INT, 0, 0, 0, math.nan, LAT7 + round(90 * n), LON7, 0.0) for n in north
    ]


@pytest.mark.slow
def test_a_rover_in_auto_restarts_its_command_for_every_item_written(gcs_on: Any) -> None:
    """Each MISSION_ITEM written at seq >= 1 (same content or not, before, at or after the
    current item, full or partial upload) makes a Rover in AUTO say "Auto mission changed,
    restarted command" once; item 0 does not; MISSION_CURRENT stays; outside AUTO, nothing."""
    with SitlInstance("ugv", home=HOME, speedup=5) as s:
        g = gcs_on(s)
        for msgid in (apm.MAVLINK_MSG_ID_SYS_STATUS, apm.MAVLINK_MSG_ID_MISSION_CURRENT):
            g.set_interval(msgid, 4.0)
        mission = _auto_mission()
        g.upload_when_booted(mission)
        g.wait_ready()
        assert g.set_mode(MODES["ugv"]["auto"]).result == apm.MAV_RESULT_ACCEPTED
        assert g.arm().result == apm.MAV_RESULT_ACCEPTED
        assert g.wait("MISSION_CURRENT", READY_TIMEOUT_S, lambda m: m.seq == 1) is not None

        def restarts(items: Sequence[Item], partial: tuple[int, int] | None = None) -> int:
            mark = len(g.log)
            assert g.upload(items, partial=partial).ack == apm.MAV_MISSION_ACCEPTED
            g.pump(SETTLE_S)
            seqs = {m.seq for _t, _b, m in g.log[mark:] if m.get_type() == "MISSION_CURRENT"}
            assert seqs <= {1}, seqs  # restarted, not moved on
            return sum("Auto mission changed, restarted command" in t for t in g.texts(mark))

        assert restarts(mission) == 3  # the same mission again: items 1, 2, 3
        assert restarts(mission[3:4], partial=(3, 3)) == 1  # one unchanged item, after current
        assert restarts(mission[1:2], partial=(1, 1)) == 1  # the current item, unchanged
        assert restarts(mission[0:1], partial=(0, 0)) == 0  # home
        moved = replace(mission[3], y=mission[3].y + 2000)
        assert restarts([*mission[:3], moved]) == 3  # one item really changed: still 3
        assert g.set_mode(MODES["ugv"]["hold"]).result == apm.MAV_RESULT_ACCEPTED
        assert restarts(mission) == 0  # HOLD: no restarts


# ---- the study (docs/ardupilot_sitl.md): python -m tests.sim.test_sitl --------------------------


def readiness(kind: str, speedup: float = 5.0) -> dict[str, Any]:
    """When each readiness signal first comes (time_boot_ms), and what arming says before."""
    out: dict[str, Any] = {"kind": kind, "speedup": speedup}
    with SitlInstance(kind, home=HOME, speedup=speedup) as s:
        g = Gcs(s.serial0, s.sysid)
        try:
            out["first_arm"] = _arm_attempt(g)
            g.upload_when_booted([home_item()])
            for msgid in (2, 1, 24, 33, 193, 242):  # SYSTEM_TIME ... HOME_POSITION
                g.set_interval(msgid, 2.0)
            firsts: dict[str, int | None] = {}
            arms: list[Any] = []
            i = 0
            clock = WallClock()
            next_arm = 1.0
            wanted = {"GPS_RAW_INT fix_type>=3", "SYS_STATUS prearm bit", "HOME_POSITION",
                      "EKF3 IMU0 is using GPS"}  # fmt: skip
            while clock.now() < READY_TIMEOUT_S and not (
                wanted <= set(firsts) and arms and arms[-1]["result"] == 0
            ):
                g.pump(0.2)
                for _t, boot, m in g.log[i:]:
                    key = _ready_key(m)
                    if key:
                        firsts.setdefault(key, boot)
                i = len(g.log)
                if clock.now() > next_arm and not (arms and arms[-1]["result"] == 0):
                    next_arm = clock.now() + 1.0
                    arms.append(_arm_attempt(g))
                    if arms[-1]["result"] == 0:
                        g.arm(False)
            out["first_boot_ms"] = firsts
            out["arm_attempts"] = arms
            home = [m for _t, _b, m in g.log if m.get_type() == "HOME_POSITION"]
            out["home_position"] = None if not home else home[-1].to_dict()
            out["item0_after_ready"] = g.download()[0].__dict__
        finally:
            g.close()
    return out


def _ready_key(m: Any) -> str | None:
    t = m.get_type()
    if t == "GPS_RAW_INT" and m.fix_type >= 3:
        return "GPS_RAW_INT fix_type>=3"
    if t == "EKF_STATUS_REPORT":
        return f"EKF_STATUS_REPORT flags={m.flags}"
    if t == "SYS_STATUS" and m.onboard_control_sensors_health & apm.MAV_SYS_STATUS_PREARM_CHECK:
        return "SYS_STATUS prearm bit"
    if t == "STATUSTEXT" and "IMU0 is using GPS" in m.text:
        return "EKF3 IMU0 is using GPS"
    if t in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN"):
        return t
    return None


def _arm_attempt(g: Gcs) -> dict[str, Any]:
    mark, boot = len(g.log), g.boot_ms
    ack = g.arm()
    g.pump(0.3)
    return {"boot_ms": boot, "result": None if ack is None else ack.result, "texts": g.texts(mark)}


def message_rates(kind: str, speedup: float = 5.0, wall_s: float = 8.0) -> dict[str, Any]:
    """Messages per simulated second on SERIAL0: as it starts, then after
    REQUEST_DATA_STREAM(ALL, 4 Hz); ``common`` False: ardupilotmega-only ids."""
    out: dict[str, Any] = {"kind": kind, "speedup": speedup}
    with SitlInstance(kind, home=HOME, speedup=speedup) as s:
        g = Gcs(s.serial0, s.sysid)
        try:
            g.pump(wall_s)  # past boot
            for phase in ("default", "all streams at 4 Hz"):
                if phase != "default":
                    g.conn.mav.request_data_stream_send(s.sysid, 1, 0, 4, 1)
                    g.pump(2.0)
                mark = len(g.log)
                g.pump(wall_s)
                window = [(b, m) for _t, b, m in g.log[mark:] if m.get_srcSystem() == s.sysid]
                boots = [b for b, _m in window if b is not None]
                sim_s = (max(boots) - min(boots)) / 1000 if len(boots) > 1 else wall_s * speedup
                counts = Counter((m.get_msgId(), m.get_type()) for _b, m in window)
                out[phase] = [
                    {
                        "id": i,
                        "name": n,
                        "per_sim_s": round(c / sim_s, 2),
                        "common": i in mav_common.mavlink_map,
                    }
                    for (i, n), c in sorted(counts.items())
                ]
        finally:
            g.close()
    return out


def main(argv: Sequence[str]) -> int:
    kinds = list(argv) or ["ugv", "fixed_wing", "multicopter"]
    os.environ["MAVLINK20"] = "1"
    report: dict[str, Any] = {}
    for kind in kinds:
        with SitlInstance(kind, home=HOME, speedup=2) as s:
            g = Gcs(s.serial0, s.sysid)
            try:
                g.upload_when_booted([home_item()])
                report.setdefault("round_trips", {})[kind] = {
                    name: {
                        "sent": sent.__dict__,
                        "ack": up.ack,
                        "read_back": items[1].__dict__ if items else None,
                        "differs": sent.diff(items[1]) if items else None,
                    }
                    for name, (sent, up, items) in round_trips(g).items()
                }
            finally:
                g.close()
        report.setdefault("readiness", {})[kind] = readiness(kind)
        report.setdefault("messages", {})[kind] = message_rates(kind)
    json.dump(report, sys.stdout, indent=1, default=str)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
