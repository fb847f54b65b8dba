"""``outrider gcs --resume``: the GCS process is killed (SIGKILL) mid-mission while the
simulated vehicles fly on; a new GCS resumes from the run folder, reads back what each vehicle
flies, re-uploads nothing that is still right, reaches the goal, and ``replay --verify``
re-runs every decision across the restart (issue 15, section 1)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time
from pathlib import Path

import pytest

from gcs.clock import WallClock
from gcs.mission import build_controller
from gcs.observe.log import read_log
from gcs.observe.replay import verify
from tests.support.cli_run import gcs as _gcs
from tests.support.cli_run import outrider as _outrider
from tests.support.cli_run import start_sim as _start_sim
from tests.support.cli_run import steps_logged as _steps_logged
from tests.support.cli_run import stop_sim

_WALL = WallClock()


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
        stop_sim(sim)
        files.close()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["reached_goal"] is True
    resume = summary["resume"]
    assert resume["from_s"] == pytest.approx(before.steps[-1][0]["now_s"])
    actions = {name: v["action"] for name, v in resume["vehicles"].items()}
    assert set(actions) == {"ugv", "uav1", "uav2", "uav3"}
    # a vehicle still flying its mission (AUTO) whose mission is the last command is left
    # alone; one still flying an older mission (killed between logging a plan and finishing
    # its upload: the log is written ahead of the link) gets the last command again, saying
    # why; one that stopped (ArduPilot Plane returns to launch when its plan runs out, as
    # the simulator models it) is started again on its plan
    for v in resume["vehicles"].values():
        flying = v["mode"] == "AUTO" and v["armed"]
        if not flying:
            assert v["action"] == "restarted", resume
        elif v["action"] == "re-uploaded":
            assert "why" in v and v["onboard_items"] is not None, resume
        else:
            assert v["action"] == "kept", resume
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
