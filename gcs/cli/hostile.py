"""``outrider hostile``: attack a GCS through one vehicle's link, to see that it holds.

    outrider sim &                     # the default mission's vehicles (or an autopilot)
    outrider hostile --upstream tcp:127.0.0.1:5790 --listen 5800 \\
        --phases flood:10000:30,payload:2000:30
    E=tcp:127.0.0.1; outrider gcs --endpoints $E:5760,$E:5770,$E:5780,$E:5800

A TCP man in the middle (:class:`sim.hostile.HostileProxy`) between the GCS, which connects to
``--listen``, and the vehicle's TCP endpoint ``--upstream``: the vehicle's frames pass both
ways unchanged, and after ``--after`` seconds the phases' traffic is added toward the GCS,
``KIND:RATE:SECONDS`` each, RATE units per second. Kinds: random (random bytes), bitflip and
truncated (damaged copies of the vehicle's frames), nonfinite (NaN / inf floats), absurd
(out-of-range values, mission-protocol abuse), payload (the sensor payload's reports with
windows off the grid, bad radii, NaN rates), clash (another vehicle's system id), flood (valid
telemetry of an unknown system). ``--victim`` is the system id of the vehicle behind the
link, ``--others`` those of the mission's other vehicles. At the end (Ctrl-C, or ``--exit``
after the last phase) it prints what it sent, per kind and phase, as JSON.

Use it only on systems you are responsible for.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from typing import Any

from gcs.cli import options


@dataclass(frozen=True)
class HostileConfig:
    upstream: tuple[str, int]
    listen: tuple[str, int]
    phases: str
    after_s: float
    victim: int
    others: tuple[int, ...]
    seed: int
    exit_after: bool


def _upstream(text: str) -> tuple[str, int]:
    """The vehicle's TCP endpoint (``tcp:HOST:PORT``, as a GCS would connect to it)."""
    from gcs.wire.endpoint import Scheme, parse_endpoint

    try:
        ep = parse_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if ep.scheme is not Scheme.TCP or ep.port == 0:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a vehicle's TCP endpoint, tcp:HOST:PORT"
        )
    return ep.host, ep.port


def _listen(text: str) -> tuple[str, int]:
    return options._host_port(text, default_port=5800, max_port=65535)


def _sysids(text: str) -> tuple[int, ...]:
    try:
        out = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected system ids like 1,2") from None
    if not all(1 <= s <= 255 for s in out):
        raise argparse.ArgumentTypeError(f"{text!r}: system ids are 1..255")
    return out


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "hostile",
        help="attack a GCS through one vehicle's link (a proxy adding hostile traffic)",
        description=options.module_doc(__name__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--upstream", type=_upstream, required=True,
                   help="the vehicle's TCP endpoint, tcp:HOST:PORT")  # fmt: skip
    p.add_argument("--listen", type=_listen, default=("127.0.0.1", 5800),
                   help="where the GCS connects, [HOST:]PORT (default 127.0.0.1:5800)")  # fmt: skip
    p.add_argument("--phases", default="random:2000:20,bitflip:2000:20,truncated:2000:20,"
                   "nonfinite:2000:20,absurd:2000:20,payload:2000:20,clash:200:20,flood:10000:20",
                   help="KIND:RATE:SECONDS,... played in order")  # fmt: skip
    p.add_argument("--after", type=options.non_negative_float, default=10.0,
                   help="seconds of plain forwarding first (default 10)")  # fmt: skip
    p.add_argument("--victim", type=options.sysid, default=4,
                   help="the linked vehicle's system id (default 4: uav3)")  # fmt: skip
    p.add_argument("--others", type=_sysids, default=(1, 2, 3),
                   help="the other vehicles' system ids (default 1,2,3)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--exit", action="store_true", help="exit after the last phase")
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> HostileConfig:
    return HostileConfig(
        upstream=a.upstream,
        listen=a.listen,
        phases=a.phases,
        after_s=a.after,
        victim=a.victim,
        others=a.others,
        seed=a.seed,
        exit_after=a.exit,
    )


def run(cfg: HostileConfig) -> int:
    from gcs.clock import WallClock
    from gcs.signals import stop_on_signals
    from sim.hostile import HostileFrames, HostileProxy, parse_phases

    phases = parse_phases(cfg.phases)
    frames = HostileFrames(seed=cfg.seed, victim=cfg.victim, others=cfg.others)

    def said(phase: Any) -> None:
        what = "forwarding only" if phase is None else f"{phase.kind} at {phase.rate:g}/s"
        print(f"hostile: {what}", file=sys.stderr, flush=True)

    wall = WallClock()
    with HostileProxy(cfg.upstream, phases, listen=cfg.listen, frames=frames,
                      start_after_s=cfg.after_s, on_phase=said) as proxy:  # fmt: skip
        print(f"hostile: listening on {cfg.listen[0]}:{proxy.port}, vehicle at "
              f"{cfg.upstream[0]}:{cfg.upstream[1]}", file=sys.stderr, flush=True)  # fmt: skip
        stopped: list[str] = []
        with stop_on_signals(stopped.append):
            while not stopped and not (cfg.exit_after and proxy.done.is_set()):
                wall.sleep(0.2)
        report = {"sent": dict(proxy.counts), "phases": proxy.phase_stats,
                  "forwarded": dict(proxy.forwarded)}  # fmt: skip
    print(json.dumps(report, indent=2))
    return 0
