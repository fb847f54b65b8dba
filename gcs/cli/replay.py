"""``outrider replay LOG``: summarise, re-draw or re-run a mission log (gcs/observe/replay.py)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from gcs.observe import replay
from gcs.observe.log import read_log
from planners.errors import OutriderError


def _default_builder() -> replay.Builder:
    try:
        from gcs.mission import build_controller
    except ImportError as exc:
        raise OutriderError(
            "this Outrider cannot rebuild a mission's controller "
            f"(gcs.mission.build_controller: {exc})"
        ) from None
    return build_controller


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="summarise, re-draw (Rerun) or re-run (--verify) a mission log",
        description=replay.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", type=Path, help="the mission log (runs/<id>/gcs.mcap)")
    p.add_argument(
        "--verify", action="store_true",
        help="re-run the controller on the logged inputs; exit 1 at the first differing decision",
    )  # fmt: skip
    p.add_argument("--rrd", type=Path, help="write the re-drawn mission to this Rerun .rrd file")
    p.add_argument("--view", action="store_true", help="re-draw the mission in a Rerun viewer")
    p.add_argument("--json", action="store_true", help="print one JSON object only")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace, *, build: replay.Builder | None = None) -> int:
    data = read_log(args.log, frames=False)
    summary = replay.summarize(data)
    result: replay.VerifyResult | None = None
    if args.verify or args.rrd is not None or args.view:
        builder = build or _default_builder()
        if args.rrd is not None or args.view:
            replay.draw(data, builder, rrd=args.rrd, spawn=args.view)
        if args.verify:
            result = replay.verify(data, builder)
    if args.json:
        obj = dict(summary)
        if result is not None:
            obj["verify"] = result.as_dict()
        print(json.dumps(obj))
    else:
        print(replay.format_summary(summary))
        if result is not None:
            print(result.message())
    return 0 if result is None or result.ok else 1
