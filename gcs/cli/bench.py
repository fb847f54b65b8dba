"""``outrider bench NAME``: a performance benchmark of benchmarks/ (each compares against a
reference in the same run)."""

from __future__ import annotations

import argparse
import importlib
import json
from dataclasses import dataclass
from typing import Any

from gcs.cli import options

BENCHMARKS = {
    "ugv": ("benchmarks.bench_ugv", "UGV routing vs scipy Dijkstra, belief updates (issue 2)"),
    "ipp": ("benchmarks.bench_ipp", "UAV tree planner: edges/s, Dubins/s, plan quality, recycling"),
    "coordination": ("benchmarks.bench_coordination", "region assignment for 1-6 UAVs"),
    "belief": (
        "benchmarks.bench_belief",
        "a look in the measurement-likelihood belief vs the paper's, 0-500 candidate zones",
    ),
    "mission": (
        "benchmarks.bench_mission",
        "one default trial in the lockstep fleet vs mission time",
    ),
    "mavlink": (
        "benchmarks.bench_mavlink",
        "simulator vehicles in real time, GCS ingest, 100-item uploads clean and at 20% loss",
    ),
    "attack": (
        "benchmarks.bench_attack",
        "the GCS flying the default mission while one UAV link carries 1M hostile frames",
    ),
    "soak": (
        "benchmarks.bench_soak",
        "a 2-hour mission of the default fleet at speedup 20: RSS, step latency, log size",
    ),
    "scale": (
        "benchmarks.bench_scale",
        "grids 0.25-6.25 M cells x 3-24 UAVs: import, replans vs scipy, step p99, missed cycles",
    ),
    "sitl": (
        "benchmarks.bench_sitl",
        "ArduPilot SITL: 100-item uploads vs plain pymavlink (clean, 20% loss), cold starts",
    ),
}


@dataclass(frozen=True)
class BenchConfig:
    name: str
    as_json: bool = False


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="run a performance benchmark",
        description="Benchmarks compare against a reference in the same run.",
    )
    p.add_argument(
        "name",
        choices=sorted(BENCHMARKS),
        # argparse %-formats help texts: "20% loss" must reach it as "20%% loss"
        help="; ".join(f"{k}: {v[1]}" for k, v in BENCHMARKS.items()).replace("%", "%%"),
    )
    options.add_json(p)
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> BenchConfig:
    return BenchConfig(name=a.name, as_json=a.json)


def run(config: BenchConfig) -> int:
    module = importlib.import_module(BENCHMARKS[config.name][0])
    result = module.run(progress=not config.as_json)
    print(json.dumps(result) if config.as_json else json.dumps(result, indent=2))
    return 0
