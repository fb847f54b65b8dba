"""Storage faults under the mission log (issue 15, section 4): a full disk, a file-size limit
(a quota), the log file deleted under the writer, a folder that cannot be written. The mission
never waits on the log; the controller's steps survive the fault in memory and the log goes on
in the next segment, so the record reads back as one mission and ``replay --verify`` passes;
no half-written file is left behind."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs.clock import WallClock
from gcs.observe.log import LogFileError, MissionLog, read_log, storage_problem
from gcs.observe.replay import verify
from tests.support.mission_log import EPOCH_S, build_small, write_lockstep_log
from tests.support.storage import fill, mounted_tmpfs

REPO = Path(__file__).resolve().parents[3]
_WALL = WallClock()
FAST = {"flush_period_s": 0.1, "retry_period_s": 0.2}


@contextlib.contextmanager
def small_tmpfs(root: Path, size: str) -> Iterator[Path]:
    """A tmpfs of ``size``; skips where this process may not mount one: the file-size-limit
    test takes the same paths there."""
    with mounted_tmpfs(root, size) as fs:
        if fs is None:
            pytest.skip("cannot mount a tmpfs here (needs root or CAP_SYS_ADMIN)")
        yield fs


def _no_stray_files(run: Path) -> None:
    """Only the mission's files: no temporary, restore or empty segment files."""
    names = sorted(p.name for p in run.iterdir())
    assert all(n.startswith("gcs.") and n.endswith(".mcap") for n in names), names
    for p in run.iterdir():
        read_log(p, segments=False)  # every file a reader opens: none half-started


def test_a_full_disk_keeps_every_step_and_the_log_goes_on_when_space_is_back(
    tmp_path: Path,
) -> None:
    with small_tmpfs(tmp_path / "fs", "3m") as fs:
        run = fs / "run"
        seen: dict[str, object] = {}

        def on_step(now: float, mlog: MissionLog) -> None:
            _WALL.sleep(0.01)  # some wall time per step: the log's flusher runs
            if now >= 15.0 and "filler" not in seen:
                seen["filler"] = fill(fs)
            if "filler" in seen and "fault" not in seen and mlog.fault is not None:
                seen["fault"], seen["at"] = mlog.fault, now
            if "fault" in seen and now >= float(seen["at"]) + 20.0 and "freed" not in seen:  # type: ignore[arg-type]
                Path(seen["filler"]).unlink()  # type: ignore[arg-type]
                seen["freed"] = now
                deadline = _WALL.now() + 20.0
                while mlog.fault is not None:  # retried every 0.2 s
                    assert _WALL.now() < deadline, "the log never went on after space came back"
                    _WALL.sleep(0.02)

        written = write_lockstep_log(
            run / "gcs.mcap", max_time_s=80.0, on_step=on_step, log_options=FAST
        )
        assert "freed" in seen, seen
        assert str(seen["fault"]).startswith("the disk is full"), seen["fault"]
        data = read_log(run / "gcs.mcap", frames=False)
        # every decision, the 20 s of the fault included, reads back in order
        assert data.steps == written.steps
        assert [s.path.name for s in data.segments][:2] == ["gcs.mcap", "gcs.1.mcap"]
        assert data.segments[0].truncated  # ended where the disk filled
        assert verify(data, build_small).ok
        # positions of the fault are gone, and the gap is in the record
        ugv = [f.now_s for f in data.fixes["ugv"]]
        assert not any(float(seen["at"]) + 1.0 < t < float(seen["freed"]) - 1.0 for t in ugv)  # type: ignore[arg-type]
        gaps = [e for e in data.events if e["kind"] == "log_fault"]
        assert len(gaps) == 1 and gaps[0]["data"]["ended"] == "went on in gcs.1.mcap"
        assert gaps[0]["data"]["steps_kept"] >= 20
        assert data.summary is not None
        _no_stray_files(run)


_LIMITED = textwrap.dedent(
    """
    import json, resource, signal, sys
    from pathlib import Path
    sys.path.insert(0, sys.argv[1])
    from tests.support.mission_log import write_lockstep_log
    from gcs.clock import WallClock
    limit = int(sys.argv[3])
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    logs = []
    def on_step(now, mlog):
        logs.append(mlog)
        WallClock().sleep(0.01)  # a little wall time per step: the flusher runs
    w = write_lockstep_log(Path(sys.argv[2]), max_time_s=90.0, on_step=on_step,
                           log_options={"flush_period_s": 0.1, "retry_period_s": 0.2})
    m = logs[-1]
    print(json.dumps({"steps": w.steps, "faults": m.faults, "steps_lost": m.steps_lost,
                      "records_dropped": m.records_dropped}))
    """
)


def test_a_file_size_limit_splits_the_log_into_segments_that_read_back_as_one(
    tmp_path: Path,
) -> None:
    """``ulimit -f`` (RLIMIT_FSIZE), as a quota would: each file stops at the limit, the log
    goes on in the next segment at once, and nothing is lost but what the failed chunks held
    besides the steps."""
    run = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-c", _LIMITED, str(REPO), str(run / "gcs.mcap"), str(700 << 10)],
        capture_output=True, text=True, timeout=600, cwd=REPO,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    faults = out["faults"]
    assert len(faults) >= 2, faults
    for f in faults:
        assert f["problem"].startswith("the file size limit is reached"), f
        assert f["ended"].startswith("went on in gcs."), f
    assert out["steps_lost"] == 0
    # one clear error per fault on stderr, not foxglove's flood of per-message warnings
    assert done.stderr.count("the mission log cannot be written") == len(faults)
    assert "error logging message" not in done.stderr
    data = read_log(run / "gcs.mcap", frames=False)
    steps = [tuple(json.loads(json.dumps(x)) for x in s) for s in data.steps]
    assert steps == [tuple(s) for s in out["steps"]]
    assert len(data.segments) == len(faults) + 1
    assert all(os.path.getsize(s.path) <= 700 << 10 for s in data.segments)
    assert verify(data, build_small).ok
    _no_stray_files(run)


_LIMITED_AT_CLOSE = textwrap.dedent(
    """
    import json, os, resource, signal, sys
    from pathlib import Path
    sys.path.insert(0, sys.argv[1])
    from tests.support.mission_log import write_lockstep_log
    path = Path(sys.argv[2])
    logs = []
    w = write_lockstep_log(path, max_time_s=30.0, summary=False, close=False,
                           on_step=lambda now, mlog: logs.append(mlog))
    m = logs[-1]
    m.flush()
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    # room for the summary (~100 bytes) but not the file's index section (schemas, channels,
    # chunk indexes: tens of kB)
    limit = os.path.getsize(path) + 2048
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    m.summary({"now_s": 30.0, "replans": 1, "estimated_exposure": 1.25})
    m.close()
    print(json.dumps({"steps": w.steps, "faults": m.faults, "steps_lost": m.steps_lost}))
    """
)


def test_a_file_size_limit_met_by_the_last_write_puts_the_summary_in_a_next_segment(
    tmp_path: Path,
) -> None:
    """The limit reached by what closing the file writes (its index section) after the
    summary went in: the summary goes on in the next segment, which the reader joins to the
    first. (A CI run on a loaded machine met this: its last flush fell just under the limit.)"""
    run = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-c", _LIMITED_AT_CLOSE, str(REPO), str(run / "gcs.mcap")],
        capture_output=True, text=True, timeout=600, cwd=REPO,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    (fault,) = out["faults"]
    assert fault["problem"].startswith("the file size limit is reached"), fault
    assert fault["ended"] == "went on in gcs.1.mcap", fault
    assert out["steps_lost"] == 0
    data = read_log(run / "gcs.mcap", frames=False)
    assert [s.path.name for s in data.segments] == ["gcs.mcap", "gcs.1.mcap"]
    assert data.segments[0].truncated
    assert data.summary == {"now_s": 30.0, "replans": 1, "estimated_exposure": 1.25}
    steps = [tuple(json.loads(json.dumps(x)) for x in s) for s in data.steps]
    assert steps == [tuple(s) for s in out["steps"]]
    assert verify(data, build_small).ok
    _no_stray_files(run)


def test_a_log_deleted_under_the_gcs_is_copied_back_and_goes_on(tmp_path: Path) -> None:
    run = tmp_path / "run"
    deleted: list[float] = []

    def on_step(now: float, mlog: MissionLog) -> None:
        if now >= 20.0 and not deleted:
            (run / "gcs.mcap").unlink()
            deleted.append(now)
            deadline = _WALL.now() + 20.0
            while not (run / "gcs.1.mcap").exists():
                assert _WALL.now() < deadline, "the deletion was never noticed"
                _WALL.sleep(0.02)

    written = write_lockstep_log(run / "gcs.mcap", max_time_s=40.0, on_step=on_step,
                                 log_options=FAST)  # fmt: skip
    data = read_log(run / "gcs.mcap", frames=False)
    assert [s.path.name for s in data.segments] == ["gcs.mcap", "gcs.1.mcap"]
    assert data.steps == written.steps  # nothing lost: the open file's content came back
    assert verify(data, build_small).ok
    assert data.fixes["ugv"][0].now_s == 0.0
    (gap,) = [e for e in data.events if e["kind"] == "log_fault"]
    assert "was deleted under the GCS" in gap["data"]["problem"]
    _no_stray_files(run)


def test_a_folder_that_cannot_be_written_is_refused_at_the_start(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    with pytest.raises(LogFileError) as info:
        MissionLog(blocker / "run" / "gcs.mcap", mission_text="[t]\n", mission_source="t.toml",
                   grid=build_small("[test]\ntrial = 1\nuavs = 1\n", "t")[0].grid,
                   vehicles=[("ugv", "ugv")], unix_epoch_s=EPOCH_S)  # fmt: skip
    msg = str(info.value)
    assert str(blocker / "run" / "gcs.mcap") in msg and "cannot create its folder" in msg


def test_a_read_only_file_system_is_refused_at_the_start_and_leaves_nothing(
    tmp_path: Path,
) -> None:
    with small_tmpfs(tmp_path / "fs", "1m") as fs:
        subprocess.run(["mount", "-o", "remount,ro", str(fs)], check=True)
        with pytest.raises(LogFileError) as info:
            MissionLog(fs / "gcs.mcap", mission_text="[t]\n", mission_source="t.toml",
                       grid=build_small("[test]\ntrial = 1\nuavs = 1\n", "t")[0].grid,
                       vehicles=[("ugv", "ugv")], unix_epoch_s=EPOCH_S)  # fmt: skip
        assert "read-only" in str(info.value), info.value
        assert list(fs.iterdir()) == []


def test_storage_problems_are_said_in_the_operators_words() -> None:
    assert storage_problem(OSError(28, "No space left on device")).startswith("the disk is full")
    assert storage_problem(OSError(27, "File too large")).startswith("the file size limit")
    assert storage_problem(OSError(30, "Read-only file system")).startswith("the file system is")
    sink = 'McapError(Io(Os { code: 122, kind: QuotaExceeded, message: "Disk quota exceeded" }))'
    assert storage_problem(sink) == "the disk quota is exceeded (Disk quota exceeded)"
    custom = "McapError(Io(Custom { kind: Other, error: No space left on device (os error 28) }))"
    assert storage_problem(custom) == "the disk is full (No space left on device)"
    assert storage_problem("something else") == "something else"
