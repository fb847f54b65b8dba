"""``outrider replay LOG``: summarise, re-draw or re-run a mission log (gcs/observe/replay.py).

``--view-web [[HOST:]PORT]`` re-draws the mission (into ``--rrd FILE``, or a temporary file),
then serves that recording to the Rerun web viewer until Ctrl-C (see ``outrider gcs --help``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
from collections.abc import Callable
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
    view_web: tuple[str, int] | None = None  # (host, port) of --view-web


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
    options.add_view(p, web_note="re-draws the log, then serves it until Ctrl-C")
    options.add_json(p)
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> ReplayConfig:
    return ReplayConfig(
        log=a.log, verify=a.verify, rrd=a.rrd, view=a.view, as_json=a.json, view_web=a.view_web
    )


def _until_stopped() -> None:
    """Block until Ctrl-C / SIGTERM."""
    from gcs.signals import stop_on_signals

    stopped = threading.Event()
    with stop_on_signals(lambda _name: stopped.set()):
        while not stopped.wait(0.5):
            pass


def run(
    config: ReplayConfig,
    *,
    build: Builder | None = None,
    serve: Callable[[str], None] | None = None,
) -> int:
    """0, or 1 when ``--verify`` found a differing decision. ``build``: the controller builder
    (default :func:`gcs.mission.build_controller`). ``serve(url)`` runs while ``--view-web``
    serves the re-drawn recording (default: print the URL, wait for Ctrl-C)."""
    from gcs.observe import replay
    from gcs.observe.log import read_log

    data = read_log(config.log, frames=False)
    summary = replay.summarize(data)
    result: replay.VerifyResult | None = None
    rrd, tmp = config.rrd, None
    if config.view_web is not None:
        from gcs.observe.view import web_ports

        web_ports(*config.view_web)  # a port in use fails here, before the drawing
        if rrd is None:
            tmp = tempfile.TemporaryDirectory(prefix="outrider-replay-")
            rrd = Path(tmp.name) / "replay.rrd"
    if config.verify or rrd is not None or config.view:
        builder = build or _default_builder()
        if rrd is not None or config.view:
            replay.draw(data, builder, rrd=rrd, spawn=config.view)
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
    if config.view_web is not None and rrd is not None:
        from gcs.observe.view import serve_recording

        sys.stdout.flush()
        with serve_recording(rrd, config.view_web) as viewer:
            if serve is None:
                print(f"Rerun web viewer: {viewer.url}  (Ctrl-C to stop)", file=sys.stderr)
                _until_stopped()
            else:
                serve(viewer.url)
    if tmp is not None:
        tmp.cleanup()
    return 0 if result is None or result.ok else 1
