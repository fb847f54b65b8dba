"""``outrider sitl --mission FILE``: the mission's ArduPilot vehicles in ArduPilot SITL
(sim/sitl.py)."""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path
from typing import Any

from sim import sitl


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sitl",
        help="run the mission's ArduPilot vehicles in ArduPilot SITL (real autopilots)",
        description=sitl.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--mission", type=Path, required=True, help="mission file")
    p.add_argument(
        "--speedup", type=float, help="SITL speedup (default: the mission's [sim] speedup)"
    )
    p.add_argument(
        "--workdir",
        type=Path,
        help="run each instance in WORKDIR/<vehicle name> and keep it (default: temporary)",
    )
    p.add_argument("--wipe", action="store_true", help="start from fresh eeproms (-w)")
    p.add_argument(
        "--sitl-dir", type=Path, help=f"the binaries (default: ${sitl.SITL_DIR_ENV}, ...)"
    )
    p.add_argument(
        "--start-timeout",
        type=float,
        default=60.0,
        help="seconds each instance may take to listen (default 60)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``outrider sitl``: start, print, wait for Ctrl-C / SIGTERM, stop."""
    from gcs.mission import load_mission
    from gcs.signals import stop_on_signals

    m = load_mission(args.mission)
    others = [v.name for v in m.vehicles if v.autopilot != "ardupilot"]
    fleet = sitl.SitlFleet.from_mission(
        m,
        speedup=args.speedup,
        workdir=args.workdir,
        wipe=args.wipe,
        sitl_dir=args.sitl_dir,
        start_timeout_s=args.start_timeout,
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
