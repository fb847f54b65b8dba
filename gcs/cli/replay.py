"""``outrider replay LOG``: summarise, re-draw or re-run a mission log (gcs/observe/replay.py)."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs.cli import options
from planners.errors import OutriderError

if TYPE_CHECKING:
    from gcs.observe.replay import Builder


@dataclass(frozen=True)
class ReplayConfig:
    log: Path
    verify: bool = False
    rrd: Path | None = None
    view: bool = False
    as_json: bool = False


def _default_builder() -> Builder:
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
        description=options.module_doc("gcs.observe.replay"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", type=options.existing_file, help="the mission log (runs/<id>/gcs.mcap)")
    p.add_argument(
        "--verify", action="store_true",
        help="re-run the controller on the logged inputs; exit 1 at the first differing decision",
    )  # fmt: skip
    options.add_rrd(p)
    options.add_view(p)
    options.add_json(p)
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> ReplayConfig:
    return ReplayConfig(log=a.log, verify=a.verify, rrd=a.rrd, view=a.view, as_json=a.json)


def run(config: ReplayConfig, *, build: Builder | None = None) -> int:
    """0, or 1 when ``--verify`` found a differing decision. ``build``: the controller builder
    (default :func:`gcs.mission.build_controller`)."""
    from gcs.observe import replay
    from gcs.observe.log import read_log

    data = read_log(config.log, frames=False)
    summary = replay.summarize(data)
    result: replay.VerifyResult | None = None
    if config.verify or config.rrd is not None or config.view:
        builder = build or _default_builder()
        if config.rrd is not None or config.view:
            replay.draw(data, builder, rrd=config.rrd, spawn=config.view)
        if config.verify:
            result = replay.verify(data, builder)
    if config.as_json:
        obj = dict(summary)
        if result is not None:
            obj["verify"] = result.as_dict()
        print(json.dumps(obj))
    else:
        print(replay.format_summary(summary))
        if result is not None:
            print(result.message())
    return 0 if result is None or result.ok else 1
