"""``outrider gcs`` against the bundled simulator while its output folder runs out of space
(issue 15, section 4): the disk fills mid-mission and is freed again; the mission flies on to
the goal, the operator gets one clear error, the log reads back as one mission across the gap
and ``replay --verify`` passes, summary.json says what happened, and the run exits with
status 4. Where this machine may not mount a small tmpfs, a file-size limit (``ulimit -f``)
on the GCS process plays the full disk."""

from __future__ import annotations

import contextlib
import json
import resource
import signal
import time
from pathlib import Path

import pytest

from gcs.clock import WallClock
from gcs.mission import build_controller
from gcs.observe.log import read_log
from gcs.observe.replay import verify
from tests.support.cli_run import gcs, outrider, start_sim, steps_logged, stop_sim
from tests.support.storage import fill, mounted_tmpfs

_WALL = WallClock()
LIMIT = 3 << 20  # the file-size limit where no tmpfs can be mounted


def _limit_file_size() -> None:  # in the GCS process, before it runs
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, resource.RLIM_INFINITY))


def _wait_for(what: str, ok: object, deadline_s: float, proc: object, out: Path) -> None:
    deadline = _WALL.now() + deadline_s
    while not ok():  # type: ignore[operator]
        assert proc.poll() is None, out.read_text()  # type: ignore[attr-defined]
        assert _WALL.now() < deadline, f"{what}: not within {deadline_s} s\n{out.read_text()}"
        time.sleep(0.5)


@pytest.mark.slow
def test_a_disk_that_fills_mid_mission_never_stops_the_mission(tmp_path: Path) -> None:
    files = contextlib.ExitStack()
    sim_log, gcs_out = (
        files.enter_context(open(tmp_path / n, "w", encoding="utf-8"))
        for n in ("sim.log", "gcs.txt")
    )
    text = tmp_path / "gcs.txt"
    with mounted_tmpfs(tmp_path / "fs", "160m") as fs:
        run = (fs or tmp_path) / "run"
        sim, endpoints = start_sim(sim_log)
        try:
            proc = gcs(
                ["--endpoints", ",".join(endpoints), "--out", str(run)],
                gcs_out,
                preexec_fn=None if fs is not None else _limit_file_size,
            )
            if fs is not None:
                _wait_for("40 steps logged", lambda: steps_logged(run / "gcs.mcap") >= 40, 400,
                          proc, text)  # fmt: skip
                filler = fill(fs)
                _wait_for("the full disk said", lambda: "cannot be written" in text.read_text(),
                          120, proc, text)  # fmt: skip
                time.sleep(15.0)  # the mission flies on without a log
                filler.unlink()
            rc = proc.wait(timeout=900)
        finally:
            stop_sim(sim)
            files.close()
        out = text.read_text()
        assert rc == 4, out  # reached the goal, the record has a gap
        summary = json.loads((run / "summary.json").read_text())
        assert summary["reached_goal"] is True, summary
        faults = summary["log_faults"]
        print("storage faults:", json.dumps(faults), "steps", summary["steps"])  # for -s
        assert faults and faults[0]["ended"] == "went on in gcs.1.mcap", faults
        want = "the disk is full" if fs is not None else "the file size limit is reached"
        assert all(f["problem"].startswith(want) for f in faults), faults
        assert summary["log_steps_lost"] == 0
        # one error per fault for the operator; foxglove's per-message warnings kept out
        assert out.count("the mission log cannot be written") == len(faults), out
        assert "error logging message" not in out
        data = read_log(run / "gcs.mcap", frames=False)
        assert [s.begun for s in data.segments][1:] == ["storage fault"] * len(faults)
        times = [i["now_s"] for i, _ in data.steps]
        assert times == sorted(times) and len(set(times)) == len(times)
        assert len(times) == summary["steps"]  # every step the GCS took is in the record
        assert data.summary is not None and data.summary["reached_goal"] is True
        result = verify(data, build_controller)
        assert result.mismatch is None, result.message()
        replay = outrider("replay", str(run / "gcs.mcap"), "--verify", timeout=600)
        assert replay.returncode == 0, replay.stdout + replay.stderr
        assert "(after a storage fault)" in replay.stdout
        names = sorted(p.name for p in run.iterdir())
        assert not [n for n in names if n.startswith(".")], names  # no temporary files
