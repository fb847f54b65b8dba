"""``outrider sitl --mission FILE``: the mission's ArduPilot vehicles in ArduPilot SITL
(sim/sitl.py)."""

from __future__ import annotations

import argparse
import json
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.cli import options
from gcs.signals import stop_on_signals
from sim import sitl


@dataclass(frozen=True)
class SitlCmdConfig:
    mission: Path
    speedup: float | None = None  # None: the mission's [sim] speedup
    workdir: Path | None = None  # None: temporary folders
    wipe: bool = False
    sitl_dir: Path | None = None  # None: $OUTRIDER_SITL_DIR, ...
    start_timeout_s: float = 60.0


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sitl",
        help="run the mission's ArduPilot vehicles in ArduPilot SITL (real autopilots)",
        description=sitl.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    options.add_mission(p, required=True)
    options.add_speedup(p, note="SITL's --speedup")
    p.add_argument(
        "--workdir",
        type=Path,
        help="run each instance in WORKDIR/<vehicle name> and keep it (default: temporary)",
    )
    p.add_argument("--wipe", action="store_true", help="start from fresh eeproms (-w)")
    p.add_argument(
        "--sitl-dir",
        type=options.existing_dir,
        help=f"the binaries (default: ${sitl.SITL_DIR_ENV}, ...)",
    )
    p.add_argument(
        "--start-timeout",
        type=options.positive_float,
        default=60.0,
        help="seconds each instance may take to listen (default 60)",
    )
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> SitlCmdConfig:
    return SitlCmdConfig(
        mission=a.mission,
        speedup=a.speedup,
        workdir=a.workdir,
        wipe=a.wipe,
        sitl_dir=a.sitl_dir,
        start_timeout_s=a.start_timeout,
    )


def run(config: SitlCmdConfig) -> int:
    """``outrider sitl``: start, print, wait for Ctrl-C / SIGTERM, stop."""
    from gcs.mission import load_mission

    m = load_mission(config.mission)
    others = [v.name for v in m.vehicles if v.autopilot != "ardupilot"]
    fleet = sitl.SitlFleet.from_mission(
        m,
        speedup=config.speedup,
        workdir=config.workdir,
        wipe=config.wipe,
        sitl_dir=config.sitl_dir,
        start_timeout_s=config.start_timeout_s,
    )
    stop = threading.Event()
    with stop_on_signals(lambda _name: stop.set()), fleet:
        for inst in fleet:
            print(inst.describe(), flush=True)
        if others:
            print(f"not ArduPilot, not started: {', '.join(others)}", flush=True)
        ready = {
            "names": [i.name for i in fleet],
            "endpoints": [i.serial0 for i in fleet],
            "sysids": [i.sysid for i in fleet],
        }
        print("READY " + json.dumps(ready), flush=True)
        while not stop.wait(0.25):
            fleet.check()
    print("sitl: stopped", file=sys.stderr, flush=True)
    return 0
