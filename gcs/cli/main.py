"""The ``outrider`` command line: one entry point, one subcommand per job.

Import policy: subcommand modules import their heavy dependencies inside ``run()``, so that
``outrider --help`` (which builds every subcommand's parser) stays fast.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence

from gcs.cli import bench, ctl, demo, experiment, gcs, hostile, replay, route, scout, sim, sitl
from planners.errors import OutriderError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="outrider",
        description="Outrider: mission control for a UGV escorted by UAV scouts "
        "over a shared exposure belief.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    demo.add_parser(sub)
    gcs.add_parser(sub)
    ctl.add_parser(sub)
    replay.add_parser(sub)
    route.add_parser(sub)
    scout.add_parser(sub)
    experiment.add_parser(sub)
    sim.add_parser(sub)
    sitl.add_parser(sub)
    hostile.add_parser(sub)
    bench.add_parser(sub)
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
    except BrokenPipeError:  # the reader went away (``outrider replay LOG | head``)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
