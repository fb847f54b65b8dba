"""``outrider gcs --resume``: the GCS process is killed (SIGKILL) mid-mission while the
simulated vehicles fly on; a new GCS resumes from the run folder, reads back what each vehicle
flies, re-uploads nothing that is still right, reaches the goal, and ``replay --verify``
re-runs every decision across the restart (issue 15, section 1)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

import pytest

from gcs.cli.demo import _read_ready
from gcs.clock import WallClock
from gcs.mission import build_controller
from gcs.observe.log import read_log
from gcs.observe.replay import verify

_WALL = WallClock()
ROOT = Path(__file__).resolve().parents[3]
SPEEDUP = 5


def _outrider(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args],
        capture_output=True, text=True, timeout=timeout, cwd=ROOT,
    )  # fmt: skip


def _start_sim(err: IO[str]) -> tuple[subprocess.Popen[str], list[str]]:
    """The bundled simulator on free ports; its GCS-side endpoints."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "sim", "--speedup", str(SPEEDUP), "--base-port", "0",
         "--exit-on-stdin-eof"],
        cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True,
    )  # fmt: skip
    ready = _read_ready(proc, 180.0, Path(err.name))  # as `outrider demo` reads it
    return proc, list(ready["endpoints"])


def _gcs(args: list[str], f: IO[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "gcs", "--speedup", str(SPEEDUP), "--quiet", *args],
        cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip


def _steps_logged(path: Path) -> int:
    try:
        return len(read_log(path, frames=False).steps)
    except Exception:  # not there yet, or caught mid-write: look again
        return 0


@pytest.mark.slow
def test_a_killed_gcs_resumes_the_mission_to_the_goal_and_the_log_verifies(
    tmp_path: Path,
) -> None:
    run = tmp_path / "run"
    files = contextlib.ExitStack()
    sim_log, log1, log2 = (
        files.enter_context(open(tmp_path / n, "w", encoding="utf-8"))
        for n in ("sim.log", "gcs1.txt", "gcs2.txt")
    )
    sim, endpoints = _start_sim(sim_log)
    try:
        eps = ",".join(endpoints)
        first = _gcs(["--endpoints", eps, "--out", str(run)], log1)
        try:
            deadline = _WALL.now() + 400
            # well into the mission: the UAVs have had several plans, the UGV is driving
            while _steps_logged(run / "gcs.mcap") < 60:
                assert first.poll() is None, (tmp_path / "gcs1.txt").read_text()
                assert _WALL.now() < deadline, "the first GCS never got going"
                time.sleep(1.0)
        finally:
            os.kill(first.pid, signal.SIGKILL)
            first.wait()
        before = read_log(run / "gcs.mcap", frames=False)
        assert before.truncated and before.summary is None  # killed: no summary, no footer
        assert not (run / "summary.json").exists()
        time.sleep(2.0)  # the vehicles fly on without a GCS
        # resuming a folder that holds no mission log, or with --mission: clear refusals
        bad = _outrider("gcs", "--resume", str(tmp_path))
        assert bad.returncode == 2 and "no mission log (gcs.mcap)" in bad.stderr, bad.stderr
        both = _outrider("gcs", "--resume", str(run), "--out", str(tmp_path / "x"))
        assert both.returncode == 2 and "give neither --mission nor --out" in both.stderr
        second = _gcs(["--resume", str(run), "--endpoints", eps], log2)
        assert second.wait(timeout=900) == 0, (tmp_path / "gcs2.txt").read_text()
    finally:
        if sim.stdin is not None:
            sim.stdin.close()
        sim.wait(timeout=60)
        if sim.stdout is not None:
            sim.stdout.close()
        files.close()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["reached_goal"] is True
    resume = summary["resume"]
    assert resume["from_s"] == pytest.approx(before.steps[-1][0]["now_s"])
    actions = {name: v["action"] for name, v in resume["vehicles"].items()}
    assert set(actions) == {"ugv", "uav1", "uav2", "uav3"}
    # a vehicle still flying its mission (AUTO) whose mission is the last command is left
    # alone; one that stopped (ArduPilot Plane returns to launch when its plan runs out, as
    # the simulator models it) is started again on its plan
    for v in resume["vehicles"].values():
        flying = v["mode"] == "AUTO" and v["armed"]
        assert v["action"] == ("kept" if flying else "restarted"), resume
    assert actions["ugv"] == "kept", resume  # its route runs to the goal: it drove on
    assert resume["uploads_avoided"] == list(actions.values()).count("kept") >= 1
    # one mission, read across both segments
    data = read_log(run / "gcs.mcap", frames=False)
    assert [s.path.name for s in data.segments] == ["gcs.mcap", "gcs.1.mcap"]
    assert data.segments[0].truncated and not data.segments[1].truncated
    # the resumed GCS flew on: it stepped, and the UAVs got new plans from it
    resumed = data.steps[before.segments[0].steps :]
    assert len(resumed) >= 20, len(resumed)
    assert sum(len(o["uavs"]) for _, o in resumed) >= 3
    times = [i["now_s"] for i, _ in data.steps]
    assert times == sorted(times) and len(set(times)) == len(times)
    gap = data.steps[before.segments[0].steps][0]["now_s"] - before.steps[-1][0]["now_s"]
    assert gap > 0
    assert data.summary is not None and data.summary["reached_goal"] is True
    result = verify(data, build_controller)
    assert result.mismatch is None, result.message()
    assert result.total == len(data.steps) > before.segments[0].steps
    text = _outrider("replay", str(run / "gcs.mcap"))
    assert text.returncode == 0 and "segments: 2 (the GCS was resumed)" in text.stdout
    # a mission that ended cannot be resumed again
    again = _outrider("gcs", "--resume", str(run), "--endpoints", eps)
    assert again.returncode == 2 and "nothing to resume" in again.stderr, again.stderr
