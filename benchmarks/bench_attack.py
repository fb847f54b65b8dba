"""The GCS under attack (issue 15, section 2): ``outrider gcs`` flies the default mission against
the bundled simulator while one UAV's link (uav3's, sysid 4) passes through
:class:`sim.hostile.HostileProxy`, which adds hostile traffic toward the GCS phase by phase.

The reference is the same run: the first ``baseline_s`` of wall time are plain forwarding, and
every phase's figures are set beside that window's -- the worst controller step (the GCS's own
``step_ms_max`` in ``/gcs/status``, lined up by its ``unix_s``) and the GCS process's resident
memory (sampled from /proc). Reported per phase: units asked for and sent per second (frames,
or runs of bytes for ``random``), what the GCS's link counted (garbage bytes, bad CRC, invalid
fields, ...), the worst step and its ratio to the baseline's, the peak RSS and its ratio. Over
the whole run: the mission reached its goal, every belief layer logged is finite, every
detection the controller took is finite, and ``replay --verify`` re-runs every decision.

    outrider bench attack [--json]          # ~5 min on 2 cores
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import rss_kb, running_sim
from gcs.clock import UnixClock, WallClock

ROOT = Path(__file__).resolve().parents[1]

# 1,000,000 damaged or non-finite frames over the first four phases, then the rest
DEFAULT_PHASES = (
    ("random", 25_000.0, 10.0),
    ("bitflip", 25_000.0, 10.0),
    ("truncated", 25_000.0, 10.0),
    ("nonfinite", 25_000.0, 10.0),
    ("absurd", 5_000.0, 10.0),
    ("payload", 5_000.0, 10.0),
    ("clash", 1_000.0, 10.0),
    ("flood", 10_000.0, 10.0),
)


def _window_figures(
    t0: float, t1: float, status: list[dict[str, Any]], rss: list[tuple[float, int]]
) -> dict[str, Any]:
    steps = [float(s["step_ms_max"]) for s in status if t0 <= s.get("unix_s", -1.0) < t1]
    mem = [kb for t, kb in rss if t0 <= t < t1]
    return {
        "status_records": len(steps),
        "worst_step_ms": max(steps) if steps else None,
        "p99_of_step_maxima_ms": float(np.percentile(steps, 99)) if steps else None,
        "rss_peak_mb": round(max(mem) / 1024.0, 1) if mem else None,
    }


def run(
    *,
    progress: bool = True,
    speedup: float = 5.0,
    baseline_s: float = 20.0,
    phases: tuple[tuple[str, float, float], ...] = DEFAULT_PHASES,
    verify: bool = True,
    keep: Path | None = None,
) -> dict[str, Any]:
    """The benchmark (module docstring); ``keep``: copy the run folder and the GCS's and the
    simulator's output there."""
    from gcs.mission import build_controller
    from gcs.observe.log import read_log
    from gcs.observe.replay import verify as verify_log
    from gcs.wire.endpoint import parse_endpoint
    from sim.hostile import HostileFrames, HostileProxy, Phase

    wall, unix = WallClock(), UnixClock()
    plan = [Phase(k, r, s) for k, r, s in phases]
    with tempfile.TemporaryDirectory(prefix="bench-attack-") as tmp:
        tmpd = Path(tmp)
        with (
            running_sim(speedup, tmpd / "sim.log") as endpoints,
            open(tmpd / "gcs.txt", "w", encoding="utf-8") as gcs_out,
        ):
            up = parse_endpoint(endpoints[3])
            starts: list[tuple[str, float]] = []

            def mark(phase: Phase | None) -> None:
                starts.append(("after" if phase is None else phase.kind, unix.now()))
                if progress:
                    print(f"bench attack: {starts[-1][0]}", file=sys.stderr, flush=True)

            if progress:
                print("bench attack: making the hostile traffic", file=sys.stderr, flush=True)
            frames = HostileFrames(seed=0, victim=4, others=(1, 2, 3))
            with HostileProxy((up.host, up.port), plan, frames=frames,
                              start_after_s=baseline_s, on_phase=mark) as proxy:  # fmt: skip
                eps = [*endpoints[:3], f"tcp:127.0.0.1:{proxy.port}"]
                run_dir = tmpd / "run"
                t_start = unix.now()
                gcs = subprocess.Popen(
                    [sys.executable, "-m", "gcs.cli", "gcs", "--speedup", f"{speedup:g}",
                     "--quiet", "--endpoints", ",".join(eps), "--out", str(run_dir)],
                    cwd=ROOT, stdout=gcs_out, stderr=subprocess.STDOUT, text=True,
                )  # fmt: skip
                rss: list[tuple[float, int]] = []
                done = threading.Event()

                def sample() -> None:
                    while not done.is_set():
                        kb = rss_kb(gcs.pid)
                        if kb is not None:
                            rss.append((unix.now(), kb))
                        wall.sleep(0.5)

                sampler = threading.Thread(target=sample, daemon=True)
                sampler.start()
                rc = gcs.wait(timeout=1800)
                done.set()
                sampler.join()
                t_end = unix.now()
                sent, phase_stats = dict(proxy.counts), list(proxy.phase_stats)
        out_text = (tmpd / "gcs.txt").read_text()
        summary_path = run_dir / "summary.json"
        if not summary_path.exists():
            raise RuntimeError(f"the GCS left no summary (exit {rc}):\n{out_text[-4000:]}")
        summary = json.loads(summary_path.read_text())
        data = read_log(run_dir / "gcs.mcap", frames=False)
        status = [s for s in data.status if "unix_s" in s]
        # windows: the baseline (GCS start .. first phase), each phase, after the last
        bounds = [("baseline", t_start), *starts, ("end", t_end)]
        windows = {}
        for (name, a), (_, b) in itertools.pairwise(bounds):
            windows[name] = _window_figures(a, b, status, rss)
        base = windows["baseline"]
        per_phase = []
        for st in phase_stats:
            w = windows.get(st["kind"], {})
            per_phase.append(
                {
                    **st,
                    **w,
                    "worst_step_ratio": (
                        round(w["worst_step_ms"] / base["worst_step_ms"], 2)
                        if w.get("worst_step_ms") and base["worst_step_ms"]
                        else None
                    ),
                    "rss_ratio": (
                        round(w["rss_peak_mb"] / base["rss_peak_mb"], 3)
                        if w.get("rss_peak_mb") and base["rss_peak_mb"]
                        else None
                    ),
                }
            )
        layers_finite = all(
            bool(np.isfinite(a).all()) for _, layers in data.snapshots for a in layers.values()
        )
        detections = summary.get("detections", {})
        result: dict[str, Any] = {
            "benchmark": "attack",
            "speedup": speedup,
            "gcs_exit": rc,
            "reached_goal": summary.get("reached_goal"),
            "mission_s": summary.get("duration_s"),
            "units_sent": {k: v for k, v in sent.items() if not k.endswith("_bytes")},
            "bytes_sent": sum(v for k, v in sent.items() if k.endswith("_bytes")),
            "phases": per_phase,
            "baseline": base,
            "after": windows.get("after"),
            "gcs_links": summary.get("links", {}),
            "gcs_payload": summary.get("payload", {}),
            "gcs_step_ms": summary.get("step_ms", {}),
            "gcs_errors": summary.get("errors", []),
            "status_rx_refused": {
                name: v.get("rx_refused")
                for name, v in (status[-1]["vehicles"] if status else {}).items()
            },
            "gcs_said_refused": {
                name: out_text.count(f"{name}: its link refused")
                for name in ("ugv", "uav1", "uav2", "uav3")
            },
            "layers_finite": layers_finite,
            "detections_finite": all(math.isfinite(float(v)) for v in detections.values()),
            "detections": detections,
            "worst_step_ms_attack": max(
                (p["worst_step_ms"] for p in per_phase if p.get("worst_step_ms")), default=None
            ),
            "rss_peak_mb_attack": max(
                (p["rss_peak_mb"] for p in per_phase if p.get("rss_peak_mb")), default=None
            ),
        }
        if verify:
            v = verify_log(data, build_controller)
            result["verify"] = v.message()
            result["verified"] = v.ok
        if keep is not None:
            import shutil

            shutil.copytree(tmpd, keep, dirs_exist_ok=True)
        return result


if __name__ == "__main__":
    print(json.dumps(run(progress=True), indent=2))
    os._exit(0)
