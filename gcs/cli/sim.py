"""``outrider sim``: the mission's vehicles as MAVLink autopilots (like ArduPilot SITL).

Every vehicle of the mission file is a MAVLink 2 system on its own endpoint (vehicle i serves
tcp:127.0.0.1:5760+10i by default); UAVs carry the sensor payload (component 191) that reports
footprints and threat detections in Outrider's dialect. The world is the mission file's
(:meth:`sim.mavlink.simulator.SimWorld.from_mission`: its procedural, OSM-file or downloaded
terrain, the UGV's start and goal -- the same the GCS builds -- and the ground truth of
``[truth]``);
a mission ``signing_key_file`` signs every vehicle unless an option gives another key.
Connect QGroundControl, MAVProxy, MAVSDK or ``outrider gcs`` to it. When it listens it prints
one line::

    READY {"endpoints": [...], "sysids": [...], "speedup": K}

and runs until interrupted (or ``--duration`` simulated seconds).

``--payload-only --attach ENDPOINT`` runs only the sensor, attached to an external vehicle
(e.g. ArduPilot SITL started at the mission world's location): it follows that vehicle's
GLOBAL_POSITION_INT and reports what it sees of the simulated world into the same link.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.cli import options
from gcs.clock import WallClock
from gcs.signals import stop_on_signals
from planners.errors import ValidationError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimCmdConfig:
    mission: Path
    speedup: float | None = None
    rate_hz: float | None = None
    autopilot: str | None = None
    base_port: int | None = None
    duration_s: float | None = None
    signing_key_file: Path | None = None
    signing_passphrase: str | None = None
    signing_timestamp_file: Path | None = None
    loss: float = 0.0
    delay_ms: float = 0.0
    duplicate: float = 0.0
    fault_seed: int = 0
    payload_only: bool = False
    attach: str | None = None
    sysid: int | None = None
    payload_encoding: str = "tunnel"
    truth_log: Path | None = None
    exit_on_stdin_eof: bool = False


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sim",
        help="run the mission's vehicles as MAVLink autopilots (like ArduPilot SITL)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    options.add_mission(p)
    options.add_speedup(p)
    p.add_argument(
        "--rate-hz",
        type=options.positive_float,
        help="simulation ticks per simulated second (default: the mission's [sim] rate_hz)",
    )
    p.add_argument(
        "--autopilot", choices=("ardupilot", "px4"), help="imitate this flight stack (all vehicles)"
    )
    p.add_argument(
        "--base-port",
        type=options.port,
        help="TCP ports base+10i instead of the mission's endpoints (0: ephemeral ports)",
    )
    options.add_duration(p, note="payload-only: wall seconds")
    options.add_signing(p)
    p.add_argument(
        "--loss", type=options.fraction, default=0.0, help="fault: frame loss each way (0..1)"
    )
    p.add_argument(
        "--delay-ms",
        type=options.non_negative_float,
        default=0.0,
        help="fault: one-way delay [sim ms]",
    )
    p.add_argument(
        "--duplicate", type=options.fraction, default=0.0, help="fault: duplication (0..1)"
    )
    p.add_argument("--fault-seed", type=int, default=0, help="seed of the fault injectors")
    p.add_argument(
        "--payload-only", action="store_true", help="only the sensor, attached to --attach"
    )
    p.add_argument("--attach", metavar="ENDPOINT", help="the external vehicle (mavutil spelling)")
    p.add_argument(
        "--sysid", type=options.sysid, help="payload-only: the vehicle to follow (default: first)"
    )
    p.add_argument(
        "--payload-encoding",
        choices=("tunnel", "direct"),
        default="tunnel",
        help="payload-only: reports wrapped in TUNNEL, which a flight controller or router "
        "forwards (default), or as Outrider's own messages (a direct link to the GCS)",
    )
    p.add_argument(
        "--exit-on-stdin-eof",
        action="store_true",
        help="stop when standard input closes (a parent process that starts the simulator "
        "this way takes it down with it, even when killed)",
    )
    p.add_argument(
        "--truth-log",
        type=Path,
        help="write the UGV's true exposure and path to this JSON file (sim.truth_log)",
    )
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> SimCmdConfig:
    return SimCmdConfig(
        mission=options.default_mission(a.mission),
        speedup=a.speedup,
        rate_hz=a.rate_hz,
        autopilot=a.autopilot,
        base_port=a.base_port,
        duration_s=a.duration,
        signing_key_file=a.signing_key_file,
        signing_passphrase=a.signing_passphrase,
        signing_timestamp_file=a.signing_timestamp_file,
        loss=a.loss,
        delay_ms=a.delay_ms,
        duplicate=a.duplicate,
        fault_seed=a.fault_seed,
        payload_only=a.payload_only,
        attach=a.attach,
        sysid=a.sysid,
        payload_encoding=a.payload_encoding,
        truth_log=a.truth_log,
        exit_on_stdin_eof=a.exit_on_stdin_eof,
    )


def sim_config(cfg: SimCmdConfig, mission: Any = None) -> Any:
    """The :class:`~sim.mavlink.simulator.SimConfig` of a command line (mission file + options).

    ``mission``: the already loaded :class:`gcs.mission.MissionFile` of ``cfg.mission``.
    Signing: ``--signing-key-file`` / ``--signing-passphrase`` win; else the mission's
    ``signing_key_file`` (``[link]`` or per vehicle -- the simulator signs every vehicle with
    one key, so they must agree).
    """
    from gcs.mission import load_mission
    from sim.mavlink.link import key_from_passphrase, load_key_file
    from sim.mavlink.payload import SensorParams
    from sim.mavlink.simulator import SimConfig
    from sim.mavlink.vehicle import VehicleSpec

    m = mission if mission is not None else load_mission(cfg.mission)
    specs = []
    for i, v in enumerate(m.vehicles):
        endpoint = v.endpoint
        if cfg.base_port is not None:
            port = 0 if cfg.base_port == 0 else cfg.base_port + 10 * i
            if not 0 <= port <= 65535:
                raise ValidationError(f"--base-port {cfg.base_port}: port {port} out of range")
            endpoint = f"tcp:127.0.0.1:{port}"
        specs.append(
            VehicleSpec(
                kind=v.type,
                autopilot=cfg.autopilot or v.autopilot,
                sysid=v.sysid,
                endpoint=endpoint,
                home_latlon=v.home,
                home_alt_m=v.home_alt_m,
                payload=v.payload,
                name=v.name,
            )
        )
    key = None
    ts_file = cfg.signing_timestamp_file
    if cfg.signing_key_file is not None:
        key = load_key_file(cfg.signing_key_file)
        ts_file = ts_file or Path(f"{cfg.signing_key_file}.timestamp")
    elif cfg.signing_passphrase is not None:
        key = key_from_passphrase(cfg.signing_passphrase)
    else:
        first = m.vehicles[0]
        for i, v in enumerate(m.vehicles):
            if v.signing_key_file != first.signing_key_file:
                raise m.fail(
                    f"vehicles[{i}].signing_key_file",
                    "outrider sim signs every vehicle with one key; give all vehicles the "
                    "same signing_key_file (or none)",
                )
        if first.signing_key is not None:
            key = first.signing_key
            ts_file = ts_file or Path(f"{first.signing_key_file}.timestamp")
    return SimConfig(
        vehicles=tuple(specs),
        world_seed=m.world_seed,
        world_size_m=m.world_size_m,
        truth_seed=m.truth_seed,
        speedup=cfg.speedup if cfg.speedup is not None else m.speedup,
        rate_hz=cfg.rate_hz if cfg.rate_hz is not None else m.rate_hz,
        fault_seed=cfg.fault_seed,
        signing_key=key,
        signing_timestamp_file=ts_file,
        sensor=SensorParams(observed_rate=m.observed_rate, model=m.sensor),
    )


def _ready(payload: dict[str, Any]) -> None:
    print("READY " + json.dumps(payload), flush=True)


def run(cfg: SimCmdConfig) -> int:
    from gcs.mission import load_mission
    from sim.mavlink.simulator import Simulator, SimWorld

    if cfg.payload_only:
        return run_payload_only(cfg)
    if cfg.attach is not None:
        raise ValidationError("--attach goes with --payload-only")
    m = load_mission(cfg.mission)
    config = sim_config(cfg, m)
    world = SimWorld.from_mission(m)
    with Simulator(config, world=world) as sim:
        faults: dict[str, Any] = {}
        if cfg.loss:
            faults["loss"] = cfg.loss
        if cfg.delay_ms:
            faults["delay_s"] = cfg.delay_ms / 1000.0
        if cfg.duplicate:
            faults["duplicate"] = cfg.duplicate
        if faults:
            for v in sim.vehicles:
                v.faults.set(**faults)
        _ready(
            {
                "endpoints": sim.endpoints,
                "sysids": [v.sysid for v in sim.vehicles],
                "speedup": config.speedup,
            }
        )
        recorder = None
        if cfg.truth_log is not None:
            from sim.truth_log import TruthRecorder

            recorder = TruthRecorder(cfg.truth_log, sim)
            sim.tick_hooks.append(recorder.tick)
        if cfg.exit_on_stdin_eof:
            _stop_on_eof(sim.stop_soon)
        try:
            with stop_on_signals(lambda _name: sim.stop_soon()):
                sim.run(duration_s=cfg.duration_s)
        finally:
            if recorder is not None:
                recorder.close()
            print(
                f"sim: {sim.t:.1f} s simulated in {sim.stats['wall_s']:.1f} s wall "
                f"(speedup {config.speedup:g}); most behind real time: "
                f"{sim.stats['max_lag_s']:.2f} s simulated",
                file=sys.stderr,
                flush=True,
            )
    return 0


def _stop_on_eof(stop: Any) -> None:
    """Call ``stop`` when standard input reaches its end (the parent went away)."""

    def wait() -> None:
        try:
            while sys.stdin.buffer.read(4096):
                pass
        except (OSError, ValueError):
            pass
        log.info("standard input closed: stopping")
        stop()

    threading.Thread(target=wait, name="sim-stdin", daemon=True).start()


def run_payload_only(cfg: SimCmdConfig) -> int:
    import numpy as np

    from gcs.mission import load_mission
    from sim.mavlink.link import FaultInjector, MavlinkChannel, open_transport
    from sim.mavlink.payload import PayloadOnly, SensorParams
    from sim.mavlink.simulator import SimWorld

    if cfg.attach is None:
        raise ValidationError("--payload-only needs --attach ENDPOINT (the vehicle's link)")
    m = load_mission(cfg.mission)
    world = SimWorld.from_mission(m)
    counters: collections.Counter[str] = collections.Counter()
    transport = open_transport(cfg.attach, role="client", counters=counters)
    channel = MavlinkChannel(
        transport,
        sysid=cfg.sysid or 1,
        counters=counters,
        faults=FaultInjector(np.random.default_rng(cfg.fault_seed), counters),
        route=False,
    )
    payload = PayloadOnly(
        channel,
        truth=world.truth,
        params=SensorParams(observed_rate=m.observed_rate, model=m.sensor),
        sysid=cfg.sysid,
        encoding=cfg.payload_encoding,
    )
    clock = WallClock()
    stopping: list[bool] = []
    lat, lon = world.grid.world_to_latlon(*world.default_home_xy(0))
    _ready(
        {
            "attach": cfg.attach,
            "world_home": [float(lat), float(lon)],
            "encoding": cfg.payload_encoding,
        }
    )
    try:
        with stop_on_signals(lambda _name: stopping.append(True)):
            while not stopping:
                payload.service(clock.now())
                if cfg.duration_s is not None and clock.now() >= cfg.duration_s:
                    break
                clock.sleep(0.01)
    finally:
        channel.close()
    return 0
