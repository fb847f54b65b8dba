"""The bundled simulator and ``outrider gcs`` as separate processes, as a user runs them (the
resume and storage-fault tests): the simulator on free ports at a speedup, the GCS against its
endpoints, and how many steps a run's log holds so far."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import IO

from gcs.cli.demo import _read_ready
from gcs.observe.log import read_log

ROOT = Path(__file__).resolve().parents[2]
SPEEDUP = 5


def outrider(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args],
        capture_output=True, text=True, timeout=timeout, cwd=ROOT,
    )  # fmt: skip


def start_sim(err: IO[str]) -> tuple[subprocess.Popen[str], list[str]]:
    """The bundled simulator on free ports; its GCS-side endpoints."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "sim", "--speedup", str(SPEEDUP), "--base-port", "0",
         "--exit-on-stdin-eof"],
        cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True,
    )  # fmt: skip
    ready = _read_ready(proc, 180.0, Path(err.name))  # as `outrider demo` reads it
    return proc, list(ready["endpoints"])


def stop_sim(sim: subprocess.Popen[str]) -> None:
    if sim.stdin is not None:
        sim.stdin.close()
    sim.wait(timeout=60)
    if sim.stdout is not None:
        sim.stdout.close()


def gcs(
    args: list[str], f: IO[str], preexec_fn: Callable[[], None] | None = None
) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "gcs", "--speedup", str(SPEEDUP), "--quiet", *args],
        cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, text=True, preexec_fn=preexec_fn,
    )  # fmt: skip


def steps_logged(path: Path) -> int:
    try:
        return len(read_log(path, frames=False).steps)
    except Exception:  # not there yet, or caught mid-write: look again
        return 0
