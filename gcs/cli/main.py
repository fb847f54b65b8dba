"""The ``outrider`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence

from planners.errors import OutriderError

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="outrider",
        description="Outrider: mission control for a UGV escorted by UAV scouts "
        "over a shared exposure belief.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    from gcs.cli import demo, experiment, gcs, route, scout, sim
    from gcs.observe import replay
    from sim import sitl

    demo.add_parser(sub)
    gcs.add_parser(sub)
    replay.add_parser(sub)
    route.add_parser(sub)
    scout.add_parser(sub)
    experiment.add_parser(sub)
    sim.add_parser(sub)
    sitl.add_parser(sub)

    bench = sub.add_parser(
        "bench",
        help="run a performance benchmark",
        description="Benchmarks compare against a reference in the same run.",
    )
    bench.add_argument(
        "name",
        choices=sorted(BENCHMARKS),
        help="; ".join(f"{k}: {v[1]}" for k, v in BENCHMARKS.items()),
    )
    bench.add_argument("--json", action="store_true", help="print one JSON object only")
    bench.set_defaults(func=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args))
    except OutriderError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
