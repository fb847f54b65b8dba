"""``outrider demo``: the bundled simulator and the GCS, over real MAVLink on loopback.

Starts ``outrider sim`` as its own process on the mission (ephemeral TCP ports, sped up),
waits for its READY line, flies the mission with ``outrider gcs`` against those ports, stops
the simulator, and prints what happened: the UGV's mission time and its realised exposure
(integrated by the simulator on its ground truth, which the GCS never sees:
``truth.json``), the threat zones detected, the replans, the coverage, and where the log
(``gcs.mcap``), the plans, the Rerun recording (``view.rrd``) and the simulator's output are.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from gcs.cli import options
from gcs.cli.gcs import GcsCmdConfig, check_ports, default_out, fly
from planners.errors import OutriderError

DEFAULT_SPEEDUP = 20.0


@dataclass(frozen=True)
class DemoConfig:
    mission: Path
    speedup: float = DEFAULT_SPEEDUP
    out: Path | None = None
    view: bool = False
    rrd: bool = True
    view_web: tuple[str, int] | None = None  # (host, port) of --view-web
    foxglove: tuple[str, int] | None = None  # (host, port) of --foxglove
    max_time_s: float | None = None
    status: bool = True
    as_json: bool = False


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "demo",
        help="the GCS flying the bundled simulated fleet on the default world (loopback MAVLink)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    options.add_mission(p)
    options.add_speedup(p, default=DEFAULT_SPEEDUP)
    options.add_out_folder(p, default="runs/demo-<UTC time>")
    options.add_view(p)
    p.add_argument("--no-rrd", action="store_true", help="do not record view.rrd")
    options.add_foxglove(p)
    options.add_max_time(p)
    options.add_quiet(p)
    options.add_json(p)
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> DemoConfig:
    return DemoConfig(
        mission=options.default_mission(a.mission),
        speedup=a.speedup,
        out=a.out,
        view=a.view,
        rrd=not a.no_rrd,
        view_web=a.view_web,
        foxglove=a.foxglove,
        max_time_s=a.max_time,
        status=not a.quiet,
        as_json=a.json,
    )


def run(config: DemoConfig) -> int:
    """Fly the demo and print its summary; 0 when the UGV reached its goal, 3 when aborted."""
    summary = run_demo(
        config.mission,
        speedup=config.speedup,
        out=config.out,
        view=config.view,
        rrd=config.rrd,
        view_web=config.view_web,
        foxglove=config.foxglove,
        max_time_s=config.max_time_s,
        status=config.status,
    )
    if config.as_json:
        print(json.dumps(summary))
    else:
        print_summary(summary, sys.stdout)
    return 0 if summary["reached_goal"] else 3


def _read_ready(proc: subprocess.Popen[str], timeout_s: float, log: Path) -> dict[str, Any]:
    """The JSON of the simulator's READY line (its other output goes to its log file,
    ``log``)."""
    box: dict[str, dict[str, Any]] = {}

    def reader() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("READY "):
                box["ready"] = json.loads(line[6:])
                return

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    t.join(timeout_s)
    if "ready" not in box:
        if t.is_alive():
            proc.kill()
            raise OutriderError(
                f"the simulator did not become ready within {timeout_s:g} s; see its log {log}"
            )
        try:  # its output ended: it exited (or is exiting) without a READY line
            status = proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            status = proc.wait()
        raise OutriderError(
            f"the simulator exited (status {status}) before it was ready; see its log {log}"
        )
    return box["ready"]


def run_demo(
    mission: Path,
    *,
    speedup: float = DEFAULT_SPEEDUP,
    out: Path | None = None,
    view: bool = False,
    rrd: bool = True,
    view_web: tuple[str, int] | None = None,
    foxglove: tuple[str, int] | None = None,
    max_time_s: float | None = None,
    status: bool = True,
    status_stream: TextIO | None = None,
    ready_timeout_s: float = 120.0,
) -> dict[str, Any]:
    from gcs.cli.sim import SimCmdConfig, sim_config
    from gcs.mission import controller_vehicles, load_mission
    from gcs.worlds import mission_world
    from sim.truth_log import exposure_between, read_truth_log

    # what the GCS and the simulator would refuse fails here, before the run folder or the
    # simulator exists: a bad file, not exactly one UGV, vehicles with different signing
    # keys, a world that cannot be built (an OSM file without roads, a start outside it), a
    # port in use. The world is cached: the GCS does not build it again.
    m = load_mission(mission)
    controller_vehicles(m)
    sim_config(SimCmdConfig(mission=Path(mission), speedup=speedup, base_port=0), m)
    mission_world(m)
    check_ports(foxglove, view_web)
    out = out or default_out("demo")
    out.mkdir(parents=True, exist_ok=True)
    truth_path = out / "truth.json"
    sim_log = out / "sim.log"
    cmd = [
        sys.executable,
        "-m",
        "gcs.cli",
        "sim",
        "--mission",
        str(mission),
        "--speedup",
        f"{speedup:g}",
        "--base-port",
        "0",
        "--truth-log",
        str(truth_path),
        "--exit-on-stdin-eof",
    ]
    with open(sim_log, "w", encoding="utf-8") as err:
        # the simulator stops when its stdin closes: if this process dies (even kill -9),
        # the pipe closes and the simulator goes with it
        # (its own session: a Ctrl-C at the terminal reaches the GCS, which lands the mission
        # -- UAVs home, UGV hold -- and then stops the simulator)
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            start_new_session=True,
        )
        try:
            ready = _read_ready(proc, ready_timeout_s, sim_log)
            summary = fly(
                GcsCmdConfig(
                    mission=Path(mission),
                    endpoints=tuple(ready["endpoints"]),
                    out=out,
                    speedup=speedup,
                    view=view,
                    rrd=out / "view.rrd" if rrd else None,
                    view_web=view_web,
                    foxglove=foxglove,
                    max_time_s=max_time_s,
                    status=status,
                ),
                stream=status_stream,
            )
        finally:
            if proc.stdin is not None:
                proc.stdin.close()
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    truth = read_truth_log(truth_path)
    t0 = float(summary["t0_boot_s"])
    realised = exposure_between(truth, t0, t0 + float(summary["duration_s"]))
    n_threats = len(truth["threats"])
    real = {int(t["id"]) for t in truth["threats"]}
    taken = [int(k) for k in summary["detections"]]
    summary.update(
        {
            "realised_exposure": realised,
            "threats_total": n_threats,
            # the simulator's ground truth on what the GCS took as zones: real ones, and a
            # noisy sensor's false alarms (operator reports have ids below 0)
            "threats_detected_real": sorted(k for k in taken if k in real),
            "false_alarms_taken": sorted(k for k in taken if k >= 0 and k not in real),
            "truth": str(truth_path),
            "sim_log": str(sim_log),
            "out": str(out),
            "speedup": speedup,
        }
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def print_summary(s: dict[str, Any], stream: TextIO) -> None:
    e = s["realised_exposure"]
    lines = [
        "",
        "Outrider demo: "
        + ("UGV reached its goal" if s["reached_goal"] else f"ABORTED ({s['aborted']})"),
        f"  UGV mission time    {s['duration_s']:.1f} s  ({s['ugv_distance_m'] / 1000:.2f} km)",
        f"  realised exposure   E = {e['E']:.3f}  (base {e['E_base']:.3f}, threat "
        f"{e['E_threat']:.3f}; simulator ground truth)",
        f"  GCS's estimate      {s['estimated_exposure']:.3f}",
        f"  threats detected    {len(s['threats_detected_real'])} of {s['threats_total']}"
        + (
            f" (and {reported} reported by the operator)"
            if (reported := sum(int(k) < 0 for k in s["detections"]))
            else ""
        )
        + (
            f"; {fa} false alarm{'s' if fa != 1 else ''} taken as "
            + ("a zone" if fa == 1 else "zones")
            if (fa := len(s["false_alarms_taken"]))
            else ""
        ),
        f"  UGV replans         {s['replans']}  (route versions sent: {s['route_versions']})",
        f"  UAV plans sent      {s['uav_plans']}",
        f"  coverage            {100 * s['coverage']:.1f}% of the grid",
        f"  log                 {s['log']}",
        f"  plans               {s['plans']}",
    ]
    if "rrd" in s:
        lines.append(f"  Rerun recording     {s['rrd']}  (open with: rerun {s['rrd']})")
    lines.append(f"  simulator           {s['truth']}, {s['sim_log']}")
    if s["errors"]:
        lines.append(f"  link errors         {len(s['errors'])}: {s['errors'][0]}")
    print("\n".join(lines), file=stream)
