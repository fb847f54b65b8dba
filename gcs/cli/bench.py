"""``outrider bench NAME``: a performance benchmark of benchmarks/ (each compares against a
reference in the same run)."""

from __future__ import annotations

import argparse
import json
from typing import Any

BENCHMARKS = {
    "ugv": ("benchmarks.bench_ugv", "UGV routing vs scipy Dijkstra, belief updates (issue 2)"),
    "ipp": ("benchmarks.bench_ipp", "UAV tree planner: edges/s, Dubins/s, plan quality, recycling"),
    "coordination": ("benchmarks.bench_coordination", "region assignment for 1-6 UAVs"),
    "mission": (
        "benchmarks.bench_mission",
        "one default trial in the lockstep fleet vs mission time",
    ),
    "mavlink": (
        "benchmarks.bench_mavlink",
        "simulator vehicles in real time, GCS ingest, 100-item uploads clean and at 20% loss",
    ),
    "sitl": (
        "benchmarks.bench_sitl",
        "ArduPilot SITL: 100-item uploads vs plain pymavlink (clean, 20% loss), cold starts",
    ),
}


def _bench(args: argparse.Namespace) -> int:
    import importlib

    module = importlib.import_module(BENCHMARKS[args.name][0])
    result = module.run(progress=not args.json)
    if args.json:
        print(json.dumps(result))
    else:
        print(json.dumps(result, indent=2))
    return 0


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="run a performance benchmark",
        description="Benchmarks compare against a reference in the same run.",
    )
    p.add_argument(
        "name",
        choices=sorted(BENCHMARKS),
        help="; ".join(f"{k}: {v[1]}" for k, v in BENCHMARKS.items()),
    )
    p.add_argument("--json", action="store_true", help="print one JSON object only")
    p.set_defaults(func=_bench)
