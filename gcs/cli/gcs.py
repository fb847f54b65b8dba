"""``outrider gcs``: fly a mission over MAVLink -- the bundled simulator or real autopilots.

    outrider gcs --mission missions/default.toml            # vehicles at the file's endpoints
    outrider gcs --endpoints tcp:127.0.0.1:5760,...         # or somewhere else, in file order
    outrider gcs --view                                     # with the live Rerun viewer
    outrider gcs --view-web 0.0.0.0:9090                    # or in a browser on any machine

Every run writes into ``--out`` (default ``runs/gcs-<UTC time>``): ``gcs.mcap`` (every
controller input and output, positions, routes, belief layers, raw MAVLink frames; opens in
Foxglove), ``plans/<vehicle>.plan`` (the current plans as QGroundControl files),
``summary.json``, and ``view.rrd`` with ``--rrd``. The mission ends when the UGV reaches its
goal (UAVs return to launch, the UGV holds) or on Ctrl-C / ``--max-time`` (the same, marked
aborted; exit status 3).

``--view-web [[HOST:]PORT]`` serves the live Rerun view to web browsers, for a GCS without a
screen: the web viewer on HTTP PORT (default 9090), the recording over gRPC on PORT+1 from
this process, both on HOST (default 127.0.0.1, this machine only; ``0.0.0.0:9090`` lets other
machines in: open both ports to them). The URL to open is printed when the servers are up;
they stop at the end of the mission.

``--foxglove [HOST:]PORT`` serves the mission live to Foxglove (a WebSocket server on the
log's own channels and schemas; default port 8765, HOST default 127.0.0.1); the run folder
gets ``foxglove_layout.json``, the layout to import. The operator steers the mission from
Foxglove's service and publish panels or, on this machine, with ``outrider ctl RUN_DIR ...``
(the control socket is always served; its token is in ``RUN_DIR/control.json``): report a
threat, add or remove a no-go area, move the goal, hold or release a UAV, end the mission.
Each input is logged and applied or refused at the next controller step; a mission ended by
the operator exits with status 3 like an aborted one.

Storage faults (a full disk, a quota, a read-only remount, the log deleted under the GCS)
never stop the mission: the status block and the ``outrider`` logger say it once, the
controller's steps are kept in memory and the log goes on in ``gcs.1.mcap`` (...) when it can
be written again, so ``replay --verify`` still passes across the gap (positions, layers and
frames of the gap are lost). ``summary.json`` lists the faults (``log_faults``), is written
whole or not at all (printed on stdout if it cannot be), and the run exits with status 4
instead of 0. An output folder that cannot be written at the start stops the run before any
vehicle is touched (status 2).

Mission time is the UGV's clock. ``--speedup K`` tells the link layer that the vehicles' clock
runs K times faster than the wall (a simulator's ``--speedup``): heartbeats and link-loss
timeouts then follow simulated time (link loss is declared after ``max(3, K)`` simulated
seconds of silence, at least one wall second).
"""

from __future__ import annotations

import argparse
import datetime
import json
import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.cli import options
from gcs.clock import UnixClock, WallClock
from gcs.net.ports import check_port_free
from gcs.signals import stop_on_signals
from planners.errors import ValidationError

log = logging.getLogger(__name__)

BACKENDS = ("mavsdk", "pymavlink")


@dataclass(frozen=True)
class GcsCmdConfig:
    mission: Path
    endpoints: tuple[str, ...] | None = None
    out: Path | None = None
    speedup: float = 1.0
    view: bool = False
    rrd: Path | None = None
    view_web: tuple[str, int] | None = None  # (host, port) of --view-web
    foxglove: tuple[str, int] | None = None  # (host, port) of --foxglove
    max_time_s: float | None = None
    backends: tuple[tuple[str, str], ...] = ()
    connect_timeout_s: float = 30.0
    status: bool = True
    log_frames: bool = True
    resume: Path | None = None  # --resume RUN_DIR: continue the mission logged there


def _backend(text: str) -> tuple[str, str]:
    """``--backend VEHICLE=mavsdk``: (vehicle name, backend)."""
    name, _, kind = text.partition("=")
    if not name or kind not in BACKENDS:
        raise argparse.ArgumentTypeError(f"expected VEHICLE=mavsdk, got {text!r}")
    return name, kind


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "gcs",
        help="fly a mission over MAVLink (the bundled simulator or real autopilots)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    options.add_mission(p)
    p.add_argument(
        "--resume",
        type=Path,
        metavar="RUN_DIR",
        help="continue the mission whose GCS died, from its log in RUN_DIR (the mission is "
        "the log's; the log goes on in RUN_DIR/gcs.1.mcap, ...)",
    )
    p.add_argument(
        "--endpoints",
        help="comma-separated GCS-side endpoints, one per vehicle in file order "
        "(e.g. the ports `outrider sim --base-port 0` reports)",
    )
    options.add_out_folder(p, default="runs/gcs-<UTC time>")
    options.add_speedup(p, default=1.0, note="the vehicles' clock: a simulator's --speedup")
    options.add_view(p)
    options.add_rrd(p)
    options.add_foxglove(p)
    options.add_max_time(p)
    p.add_argument(
        "--backend",
        type=_backend,
        action="append",
        default=[],
        metavar="VEHICLE=mavsdk",
        help="drive this vehicle through MAVSDK (repeatable)",
    )
    p.add_argument(
        "--connect-timeout",
        type=options.positive_float,
        default=30.0,
        help="wait this long for the vehicles [s] (default 30)",
    )
    options.add_quiet(p)
    p.add_argument("--no-frames", action="store_true", help="do not log raw MAVLink frames")
    options.set_run(p, config_from_args, run)


def config_from_args(a: argparse.Namespace) -> GcsCmdConfig:
    eps = None
    if a.endpoints:
        eps = tuple(e.strip() for e in a.endpoints.split(",") if e.strip())
    if a.resume is not None and (a.mission is not None or a.out is not None):
        raise ValidationError(
            "--resume RUN_DIR takes the mission and the output folder from the log: "
            "give neither --mission nor --out"
        )
    return GcsCmdConfig(
        resume=a.resume,
        mission=options.default_mission(a.mission),
        endpoints=eps,
        out=a.out,
        speedup=a.speedup,
        view=a.view,
        rrd=a.rrd,
        view_web=a.view_web,
        foxglove=a.foxglove,
        max_time_s=a.max_time,
        backends=tuple(a.backend),
        connect_timeout_s=a.connect_timeout,
        status=not a.quiet,
        log_frames=not a.no_frames,
    )


def default_out(prefix: str = "gcs") -> Path:
    stamp = datetime.datetime.fromtimestamp(UnixClock().now(), tz=datetime.UTC)
    return Path("runs") / f"{prefix}-{stamp:%Y%m%d-%H%M%S}"


def run(cfg: GcsCmdConfig, *, stream: Any = None) -> int:
    """Fly the mission; 0 when the UGV reached its goal, 3 when aborted, 4 when it reached
    its goal but its record has gaps (the log or summary could not all be written)."""
    result = fly(cfg, stream=stream)
    if not result["reached_goal"]:
        return 3
    return 4 if result.get("log_faults") or result.get("summary_written") is False else 0


def check_ports(foxglove: tuple[str, int] | None, view_web: tuple[str, int] | None) -> None:
    """:class:`ValidationError` if the port of ``--foxglove`` or those of ``--view-web``
    (PORT and PORT + 1) are in use: checked before anything starts or is written."""
    if foxglove is not None:
        check_port_free(*foxglove, "the Foxglove live server")
    if view_web is not None and view_web[1] != 0:
        host, port = view_web
        check_port_free(host, port, "the Rerun web view's viewer (HTTP)")
        check_port_free(host, port + 1, "the Rerun web view's recording (gRPC)")


def fly(cfg: GcsCmdConfig, *, stream: Any = None) -> dict[str, Any]:
    """``outrider gcs`` as a function: returns the summary (also written to summary.json)."""
    from gcs.link import LinkTiming, MavlinkFleet
    from gcs.live.fleet_config import fleet_config
    from gcs.live.loop import GcsOptions, LiveGcs, StatusBoard
    from gcs.live.operator import OperatorDesk
    from gcs.mission import build_controller, controller_vehicles, load_mission
    from gcs.net.control import ControlServer
    from gcs.observe.layout import layout_json, mission_layout
    from gcs.observe.log import LogFileError, MissionLog, next_segment_path, storage_problem

    resume = None
    epoch_ns: int | None = None
    segment_meta: dict[str, str] = {}
    if cfg.resume is not None:
        resumed = _resumed(cfg.resume, stream)
        mission, text, source = resumed.mission, resumed.text, resumed.source
        controller, world, resume = resumed.controller, resumed.world, resumed.state
        order = controller_vehicles(mission)
        out = cfg.resume
        log_path = next_segment_path(out / "gcs.mcap")
        epoch_ns = resumed.epoch_ns
        segment_meta = {"segment": str(resume.segment), "resumes": "gcs.mcap"}
    else:
        mission = load_mission(cfg.mission)  # validated before anything starts
        text = Path(cfg.mission).read_text(encoding="utf-8")
        source = str(cfg.mission)
        order = controller_vehicles(mission)
        controller, world = build_controller(text, source)
        out = cfg.out or default_out()
        log_path = out / "gcs.mcap"
        if log_path.exists():
            raise ValidationError(
                f"{log_path} exists: give another --out (or --resume {out} to continue it)"
            )
    endpoints = None if cfg.endpoints is None else list(cfg.endpoints)
    fleet_cfg = fleet_config(
        mission,
        endpoints=endpoints,
        backends=dict(cfg.backends),
        signing=_signing(mission),
        timing=LinkTiming(link_loss_s=max(3.0, cfg.speedup)),
    )
    vehicles = [(v.name, v.type) for v in order]
    gcs: LiveGcs | None = None

    def gcs_now() -> float:
        return gcs._now if gcs is not None else 0.0

    # the servers' ports and the links first: a port in use or an endpoint that cannot be
    # opened fails here, before any file exists
    check_ports(cfg.foxglove, cfg.view_web)
    with MavlinkFleet(fleet_cfg, clock=WallClock(speedup=cfg.speedup)) as fleet:
        out.mkdir(parents=True, exist_ok=True)
        mlog = MissionLog(
            log_path,
            mission_text=text,
            mission_source=source,
            grid=world.terrain.grid,
            vehicles=vehicles,
            meta={
                "speedup": f"{cfg.speedup:g}",
                "endpoints": json.dumps(endpoints or []),
                **segment_meta,
            },
            unix_epoch_s=UnixClock().now(),
            unix_epoch_ns=epoch_ns,
        )
        if cfg.log_frames:
            fleet.set_frame_tap(
                lambda link, direction, frame, now: mlog.mavlink_frame(
                    gcs_now(), link, direction, frame
                )
            )
        view = None
        foxglove: Any = None
        control: ControlServer | None = None
        layout_path = out / "foxglove_layout.json"
        g = world.terrain.grid
        lat, lon = g.cell_to_latlon(*world.start_cell)
        try:
            write_atomic(
                layout_path,
                layout_json(mission_layout(vehicles, (round(float(lat), 6), round(float(lon), 6)))),
            )
        except OSError as exc:  # before any vehicle was started: stop here
            mlog.close()
            raise LogFileError(
                layout_path, f"cannot be written ({storage_problem(exc, out)})"
            ) from None
        try:
            if cfg.view or cfg.rrd is not None or cfg.view_web is not None:
                from gcs.observe.view import MissionView

                g = world.terrain.grid
                sx, sy = g.cell_to_world(*world.start_cell)
                gx, gy = g.cell_to_world(*world.goal_cell)
                view = MissionView(
                    g,
                    world.terrain,
                    [n for n, _ in vehicles],
                    spawn=cfg.view,
                    rrd=cfg.rrd,
                    web=cfg.view_web,
                    start_xy=(float(sx), float(sy)),
                    goal_xy=(float(gx), float(gy)),
                )
                if view.web_url is not None:  # one line on the status stream
                    where = stream or sys.stderr
                    print(f"Rerun web viewer: {view.web_url}", file=where, flush=True)
            desk = OperatorDesk(world.terrain.grid, [n for n, _ in vehicles[1:]])
            info: dict[str, Any] = {}
            if cfg.foxglove is not None:
                from gcs.live.foxglove_server import FoxgloveLive

                foxglove = FoxgloveLive(
                    mlog.context, desk, host=cfg.foxglove[0], port=cfg.foxglove[1]
                )
                info["foxglove"] = foxglove.url
                print(f"Foxglove live: {foxglove.url} (layout: {layout_path})",
                      file=stream or sys.stderr, flush=True)  # fmt: skip

            def handle(req: Any) -> dict[str, Any]:
                if isinstance(req, dict) and req.get("kind") == "status":
                    return {"gcs_status": None if gcs is None else gcs.last_status}
                return _operator_request(desk, req)

            control = ControlServer(out, handle, info=info)
            gcs = live = LiveGcs(
                controller,
                world,
                fleet,
                vehicles,
                mission_log=mlog,
                view=view,
                status=StatusBoard(stream) if cfg.status else None,
                options=GcsOptions(
                    max_time_s=cfg.max_time_s, connect_timeout_s=cfg.connect_timeout_s
                ),
                plans_dir=out / "plans",
                autopilots={v.name: v.autopilot for v in mission.vehicles},
                desk=desk,
                resend=None if foxglove is None else foxglove.take_resend,
                resume=resume,
            )
            with stop_on_signals(lambda name: live.request_stop(f"signal {name}")):
                result = live.run()
        finally:
            fleet.set_frame_tap(None)
            if control is not None:
                control.close()
            if foxglove is not None:
                foxglove.close()
            mlog.close()
            if view is not None:
                view.close()
    summary = result.as_dict()
    summary["log"] = str(log_path)
    summary["plans"] = str(out / "plans")
    if cfg.rrd is not None:
        summary["rrd"] = str(cfg.rrd)
    if mlog.faults:  # the mission went on; the record has gaps (MissionLog: storage faults)
        summary["log_faults"] = mlog.faults
        summary["log_steps_lost"] = mlog.steps_lost
        summary["log_records_dropped"] = mlog.records_dropped
    text = json.dumps(summary, indent=2) + "\n"
    try:
        write_atomic(out / "summary.json", text)
    except OSError as exc:
        log.error(
            "%s: cannot be written (%s); the summary follows on stdout",
            out / "summary.json",
            storage_problem(exc, out),
        )
        sys.stdout.write(text)
        sys.stdout.flush()
        summary["summary_written"] = False
    return summary


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (a temporary file beside it, then
    ``os.replace``); raises the OSError, leaving no temporary file behind."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


@dataclass(frozen=True)
class _Resumed:
    """What ``--resume`` continues from (:func:`_resumed`)."""

    mission: Any  # the logged mission, parsed (keys loaded)
    text: str
    source: str
    controller: Any  # re-run over every logged step
    world: Any
    state: Any  # gcs.live.resume.ResumeState
    epoch_ns: int  # the log's epoch: mission times continue


def _resumed(run_dir: Path, stream: Any) -> _Resumed:
    """What ``--resume RUN_DIR`` continues from: the log read (every segment), its mission
    parsed, the controller re-run over every logged step and checked against the log."""
    import tomllib

    from gcs.live.resume import resume_state
    from gcs.mission import build_controller, parse_mission
    from gcs.observe.log import read_log
    from gcs.observe.replay import rerun

    first = run_dir / "gcs.mcap"
    if not run_dir.is_dir():
        raise ValidationError(f"--resume {run_dir}: no such folder")
    if not first.exists():
        raise ValidationError(f"--resume {run_dir}: no mission log (gcs.mcap) in it")
    data = read_log(first, frames=False)
    try:
        parsed = tomllib.loads(data.mission_text)
    except tomllib.TOMLDecodeError as exc:
        raise ValidationError(f"{first}: the logged mission is not valid TOML ({exc})") from None
    mission = parse_mission(
        parsed, source=data.mission_source, base_dir=Path(data.mission_source).parent
    )
    print(f"resuming {run_dir}: re-running {len(data.steps)} logged steps"
          + (f" ({data.problem})" if data.problem else ""),
          file=stream or sys.stderr, flush=True)  # fmt: skip
    wall = WallClock()
    t0 = wall.now()
    controller, world, check = rerun(data, build_controller)
    if not check.ok:
        raise ValidationError(f"cannot resume {run_dir}: {check.message()}")
    print(f"  the controller is where the log left it (t={data.steps[-1][0]['now_s']:.1f} s; "
          f"re-run in {wall.now() - t0:.1f} s)", file=stream or sys.stderr, flush=True)  # fmt: skip
    state = resume_state(data, len(data.vehicles))
    return _Resumed(
        mission, data.mission_text, data.mission_source, controller, world, state,
        data.unix_epoch_ns,
    )  # fmt: skip


def _signing(mission: Any) -> Any:
    """The fleet's signing config from the mission's key file (None: unsigned). The GCS signs
    every link with one key; its timestamp persists beside the key file (``.gcs.timestamp``,
    apart from a simulator's on the same machine)."""
    keys = {v.signing_key for v in mission.vehicles}
    if keys == {None}:
        return None
    if len(keys) > 1:
        raise ValidationError(
            f"{mission.source}: vehicles: the GCS signs every link with one key; give every "
            "vehicle the same signing_key_file (or [link] signing_key_file), or none"
        )
    from gcs.link.signing import SigningConfig

    v = mission.vehicles[0]
    p = Path(v.signing_key_file)
    return SigningConfig(v.signing_key, p.with_name(p.name + ".gcs.timestamp"))


def _operator_request(desk: Any, req: Any, wait_s: float = 10.0) -> dict[str, Any]:
    """``outrider ctl``'s request: queued on the desk, answered with its outcome (or
    ``queued`` if no step took it within ``wait_s``); a bad request raises its reason."""
    ticket = desk.submit(req, source="outrider ctl")
    ticket.wait(wait_s)
    result: dict[str, Any] = ticket.as_dict()
    return result
