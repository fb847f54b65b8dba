"""A long mission (issue 15, section 3): ``outrider gcs`` flies the default fleet of the bundled
simulator for ``mission_s`` of mission time (default 2 hours) at ``speedup``, the UGV kept on
the road by moving its goal to the default world's other end whenever it comes within
``turn_m`` of it (through the GCS's control socket, as ``outrider ctl RUN status`` and
``outrider ctl RUN goal`` would), until ``--max-time`` ends it.

Sampled every 2 s of wall time: the GCS process's resident memory (/proc) and the size of the
run's log files. From the log: the longest controller step of every mission second
(``/gcs/status`` ``step_ms_max``); from summary.json: the step latency p50/p99 over the whole
mission. The reference is the same run: each figure after warm-up (the first ``warmup_s`` of
mission time) is set beside its first post-warm-up window -- RSS growth per hour, the p99 of
step maxima in the last vs the first quarter, log megabytes per mission minute in the last vs
the first quarter -- and a plot of the three over mission time is written beside the JSON.

    outrider bench soak [--json]      # ~10 min wall on 2 cores at speedup 20
"""

from __future__ import annotations

import json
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


def _log_bytes(run: Path) -> int:
    return sum(p.stat().st_size for p in run.glob("gcs*.mcap") if p.is_file())


def run(
    *,
    progress: bool = True,
    speedup: float = 20.0,
    mission_s: float = 7200.0,
    turn_m: float = 500.0,
    warmup_s: float = 600.0,
    out: Path | None = None,
) -> dict[str, Any]:
    """The soak (module docstring); ``out``: where the plot and the run folder go (default:
    a temporary folder, the plot in the working directory)."""
    from gcs.mission import load_mission
    from gcs.net.control import ControlUnavailable, request
    from gcs.observe.log import read_log
    from gcs.worlds import mission_world

    wall, unix = WallClock(), UnixClock()
    tmp = tempfile.TemporaryDirectory(prefix="bench-soak-") if out is None else None
    base = Path(tmp.name) if tmp is not None else Path(out)  # type: ignore[arg-type]
    base.mkdir(parents=True, exist_ok=True)
    run_dir = base / "run"
    if run_dir.exists():
        raise FileExistsError(f"{run_dir} exists: give the soak another folder")
    world = mission_world(load_mission(ROOT / "missions" / "default.toml"))
    g = world.grid
    ends = [
        tuple(float(x) for x in g.cell_to_latlon(*c)) for c in (world.start_cell, world.goal_cell)
    ]
    samples: list[tuple[float, int, int]] = []  # (unix s, rss kB, log bytes)
    goals: list[tuple[float, int]] = []
    with (
        running_sim(speedup, base / "sim.log") as endpoints,
        open(base / "gcs.txt", "w", encoding="utf-8") as gcs_out,
    ):
        gcs = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "gcs", "--speedup", f"{speedup:g}", "--quiet",
             "--endpoints", ",".join(endpoints), "--out", str(run_dir),
             "--max-time", f"{mission_s:g}"],
            cwd=ROOT, stdout=gcs_out, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        done = threading.Event()

        def sample() -> None:
            while not done.is_set():
                kb = rss_kb(gcs.pid)
                if kb is not None:
                    samples.append((unix.now(), kb, _log_bytes(run_dir)))
                wall.sleep(2.0)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        leg, not_before = 0, 0.0
        while gcs.poll() is None:
            wall.sleep(1.0)
            if not (run_dir / "control.json").exists():
                continue
            try:  # the control socket outrider ctl speaks (`ctl RUN status`, `ctl RUN goal`)
                st = request(run_dir, {"kind": "status"}).get("gcs_status")
            except (ControlUnavailable, OSError):
                continue
            if st is None or float(st["now_s"]) < not_before:
                continue
            if (st.get("goal_distance_m") or 1e9) >= turn_m:
                continue
            leg += 1
            lat, lon = ends[(leg + 1) % 2]  # back toward the start, then the goal, ...
            reply = request(run_dir, {"kind": "set_goal", "lat": lat, "lon": lon})
            goals.append((float(st["now_s"]), 0 if reply.get("status") == "applied" else 1))
            not_before = float(st["now_s"]) + 30.0  # the new goal's status records first
            if progress:
                print(f"bench soak: leg {leg} at t={st['now_s']:.0f} s ({reply.get('status')})",
                      file=sys.stderr, flush=True)  # fmt: skip
        rc = gcs.wait()
        done.set()
        sampler.join()
    if rc not in (0, 3) or not (run_dir / "summary.json").exists():
        tail = (base / "gcs.txt").read_text()[-3000:]
        raise RuntimeError(f"the GCS stopped with exit status {rc}:\n{tail}")
    summary = json.loads((run_dir / "summary.json").read_text())
    data = read_log(run_dir / "gcs.mcap", frames=False)
    status = [s for s in data.status if "unix_s" in s]
    # mission time of the wall samples: from the status records (unix_s -> now_s)
    su = np.array([s["unix_s"] for s in status])
    sn = np.array([s["now_s"] for s in status])
    st = np.array([s["step_ms_max"] for s in status])
    smp = np.array(samples, dtype=float)
    mt = np.interp(smp[:, 0], su, sn)
    rss_mb, log_mb = smp[:, 1] / 1024.0, smp[:, 2] / 1e6
    end_s = float(sn[-1])
    after = mt >= warmup_s
    hours = (mt[after][-1] - mt[after][0]) / 3600.0 if after.sum() > 1 else float("nan")
    rss_slope = (
        float(np.polyfit(mt[after] / 3600.0, rss_mb[after], 1)[0]) if after.sum() > 2 else None
    )
    q = (end_s - warmup_s) / 4.0

    def window(a: float, b: float) -> dict[str, float | None]:
        m = (sn >= a) & (sn < b)
        k = (mt >= a) & (mt < b)
        rate = (
            float((log_mb[k][-1] - log_mb[k][0]) / ((mt[k][-1] - mt[k][0]) / 60.0))
            if k.sum() > 1 and mt[k][-1] > mt[k][0]
            else float("nan")
        )
        return {
            "from_s": round(a, 1),
            "to_s": round(b, 1),
            "step_max_p50_ms": round(float(np.percentile(st[m], 50)), 2) if m.any() else None,
            "step_max_p99_ms": round(float(np.percentile(st[m], 99)), 2) if m.any() else None,
            "rss_mb_max": round(float(rss_mb[k].max()), 1) if k.any() else None,
            "log_mb_per_min": round(rate, 3),
        }

    first, last = window(warmup_s, warmup_s + q), window(end_s - q, end_s + 1.0)
    result: dict[str, Any] = {
        "benchmark": "soak",
        "speedup": speedup,
        "gcs_exit": rc,
        "mission_s": summary.get("duration_s"),
        "aborted": summary.get("aborted"),
        "goal_moves": len(goals),
        "goal_moves_applied": sum(1 for _, r in goals if r == 0),
        "steps": summary.get("steps"),
        "step_ms": summary.get("step_ms"),
        "rss_mb_warm": round(float(rss_mb[after][0]), 1) if after.any() else None,
        "rss_mb_end": round(float(rss_mb[-1]), 1),
        "rss_mb_max": round(float(rss_mb.max()), 1),
        "rss_growth_mb_per_h_after_warmup": None if rss_slope is None else round(rss_slope, 2),
        "log_mb_end": round(float(log_mb[-1]), 1),
        "log_mb_per_mission_min": round(float(log_mb[-1]) / (end_s / 60.0), 3),
        "first_quarter": first,
        "last_quarter": last,
        "hours_after_warmup": round(hours, 3),
    }
    plot = base / "soak.png" if out is not None else Path("soak.png")
    _plot(plot, sn, st, mt, rss_mb, log_mb, warmup_s)
    result["plot"] = str(plot)
    (base / "soak.json").write_text(json.dumps(result, indent=2) + "\n")
    if tmp is not None:
        tmp.cleanup()
    return result


def _plot(path: Path, sn: Any, st: Any, mt: Any, rss_mb: Any, log_mb: Any, warmup_s: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    minutes = sn / 60.0
    # the longest step of each mission minute, and the minute's median of per-second maxima
    edges = np.arange(0.0, minutes.max() + 1.0, 1.0)
    idx = np.digitize(minutes, edges)
    mx = [st[idx == i].max() if (idx == i).any() else np.nan for i in range(1, len(edges))]
    md = [np.median(st[idx == i]) if (idx == i).any() else np.nan for i in range(1, len(edges))]
    ax[0].plot(edges[:-1], mx, label="longest step in the minute")
    ax[0].plot(edges[:-1], md, label="median of per-second longest steps")
    ax[0].set_ylabel("step latency [ms]")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].plot(mt / 60.0, rss_mb)
    ax[1].set_ylabel("GCS resident memory [MB]")
    ax[2].plot(mt / 60.0, log_mb)
    ax[2].set_ylabel("mission log [MB]")
    ax[2].set_xlabel("mission time [min]")
    for a in ax:
        a.axvline(warmup_s / 60.0, color="grey", lw=0.8, ls="--")
        a.grid(alpha=0.3)
    fig.suptitle("outrider gcs, default mission, bundled simulator: a long mission")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    print(json.dumps(run(progress=True, out=Path(sys.argv[1]) if len(sys.argv) > 1 else None),
                     indent=2))  # fmt: skip
