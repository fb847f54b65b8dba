"""``outrider sim``'s engine: the world, the vehicles as MAVLink systems, and the loop.

:class:`Simulator` builds the world of a :class:`SimConfig` (the procedural terrain of
``world_seed``, the ground truth of ``truth_seed`` sampled on the UGV's prior route from its
start to its goal -- :mod:`sim.world`), one :class:`~sim.mavlink.vehicle.MavlinkVehicle` per
vehicle on its endpoint, and runs them in one thread on one clock:

* lockstep: :meth:`Simulator.step` advances every vehicle by one tick (``1 / rate_hz``
  simulated seconds) and services their links without waiting -- deterministic, for tests;
* real time: :meth:`Simulator.run` (or :meth:`Simulator.start` for a background thread) paces
  the ticks by :class:`gcs.clock.WallClock` scaled by ``speedup``, and answers messages as
  they arrive between ticks (so a mission upload is not held to the tick rate).

Simulated time starts at 0 at construction; SYSTEM_TIME and the signing timestamps add it to
``unix_epoch_s`` (read once from :class:`gcs.clock.UnixClock` unless given).

Default homes (no ``home_latlon``): the UGV starts on the road cell nearest the world's
south-west (10 % from the west and south edges; its goal is the north-east counterpart), and
UAV ``k`` starts 60 m further east per index, so vehicles never share a spot.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import queue
import selectors
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from gcs.clock import UnixClock, WallClock
from gcs.wire.signing import SigningConfig, TimestampFile, signing_timestamp
from gcs.worlds import UAV_SPACING_M, default_start_goal, mission_world
from planners.belief import ExposureBelief
from planners.errors import ValidationError
from planners.grid import Grid
from planners.terrain import TerrainMap, TerrainTable
from planners.ugv import NoPath, UgvParams, UgvPlanner
from planners.worldgen import WorldGenParams, generate_world
from sim.mavlink.link import FaultInjector, MavlinkChannel, Transport, open_transport
from sim.mavlink.payload import SensorParams
from sim.mavlink.vehicle import MavlinkVehicle, VehicleSpec, autopilot_dialect
from sim.world import GroundTruth, WorldParams, sample_ground_truth

__all__ = ["SimConfig", "SimWorld", "Simulator", "default_vehicles"]

log = logging.getLogger(__name__)
T = TypeVar("T")


def default_vehicles(n_uavs: int = 3, *, autopilot: str = "ardupilot") -> tuple[VehicleSpec, ...]:
    """Vehicle 0 the UGV, then ``n_uavs`` fixed-wing UAVs, SITL-style endpoints and ids."""
    specs = [VehicleSpec("ugv", autopilot, 1, "tcp:127.0.0.1:5760", name="ugv")]
    for k in range(1, n_uavs + 1):
        specs.append(
            VehicleSpec(
                "fixed_wing", autopilot, k + 1, f"tcp:127.0.0.1:{5760 + 10 * k}", name=f"uav{k}"
            )
        )
    return tuple(specs)


@dataclass(frozen=True)
class SimConfig:
    """What ``outrider sim`` runs.

    vehicles : the vehicles (see :class:`VehicleSpec`).
    world_seed, world_size_m : the procedural world (planners.worldgen).
    truth_seed : the ground-truth draw (threat zones, exposure field).
    speedup : simulated seconds per wall second under :meth:`Simulator.run`.
    rate_hz : simulation ticks per simulated second.
    fault_seed : seeds the fault injectors (vehicle i draws from seed + i).
    signing_key : 32-byte MAVLink 2 signing key for every vehicle (None: unsigned).
    signing_timestamp_file : where the last signing timestamp is kept across runs.
    sensor : the UAV payload's sensor.
    unix_epoch_s : UNIX time of simulated time 0 (None: now).
    """

    vehicles: tuple[VehicleSpec, ...] = field(default_factory=default_vehicles)
    world_seed: int = 0
    world_size_m: float = 5000.0
    truth_seed: int = 0
    speedup: float = 1.0
    rate_hz: float = 50.0
    fault_seed: int = 0
    signing_key: bytes | None = None
    signing_timestamp_file: Path | None = None
    sensor: SensorParams = field(default_factory=SensorParams)
    unix_epoch_s: float | None = None

    def __post_init__(self) -> None:
        if not self.vehicles:
            raise ValidationError("a simulation needs at least one vehicle")
        ids = [v.sysid for v in self.vehicles]
        if len(set(ids)) != len(ids):
            raise ValidationError(f"vehicle system ids must be unique, got {ids}")
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ValidationError(f"speedup must be > 0, got {self.speedup}")
        if not (math.isfinite(self.rate_hz) and 10.0 <= self.rate_hz <= 1000.0):
            raise ValidationError(f"rate_hz must be in 10..1000, got {self.rate_hz}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValidationError("signing_key must be 32 bytes")


@dataclass(frozen=True, eq=False)
class SimWorld:
    """The simulated world: terrain, the UGV's start/goal and prior route, the ground truth."""

    terrain: TerrainMap
    speed_fraction: NDArray[np.float64]
    truth: GroundTruth
    start_cell: tuple[int, int]
    goal_cell: tuple[int, int]
    route_cells: NDArray[np.intp]

    @property
    def grid(self) -> Grid:
        return self.terrain.grid

    @classmethod
    def build(
        cls,
        *,
        seed: int = 0,
        size_m: float = 5000.0,
        truth_seed: int = 0,
        world_params: WorldParams | None = None,
    ) -> SimWorld:
        """The procedural world of ``seed`` and ``size_m``, the UGV's automatic start and goal
        (:func:`gcs.worlds.default_start_goal`), its prior route and the ground truth of
        ``truth_seed`` (what ``SimWorld.from_mission`` builds for a v1 mission file)."""
        terrain = generate_world(seed=seed, params=WorldGenParams(size_m=size_m))
        start, goal = default_start_goal(terrain)
        return cls.on_terrain(
            terrain, start, goal, truth_seed=truth_seed, world_params=world_params
        )

    @classmethod
    def from_mission(cls, m: Any, *, world_params: WorldParams | None = None) -> SimWorld:
        """The world of a mission file (:class:`gcs.mission.MissionFile`): the terrain, start
        and goal of :func:`gcs.worlds.mission_world` -- the same the GCS builds -- with the
        prior route and the ground truth of ``[truth] seed``."""
        w = mission_world(m)
        return cls.on_terrain(
            w.terrain,
            w.start_cell,
            w.goal_cell,
            truth_seed=m.truth_seed,
            world_params=world_params,
            table=w.table,
        )

    @classmethod
    def on_terrain(
        cls,
        terrain: TerrainMap,
        start: tuple[int, int],
        goal: tuple[int, int],
        *,
        truth_seed: int = 0,
        world_params: WorldParams | None = None,
        table: TerrainTable | None = None,
    ) -> SimWorld:
        """The UGV's prior route from ``start`` to ``goal`` (exposure-aware A* on the prior
        belief) and the ground truth of ``truth_seed`` sampled on it."""
        g = terrain.grid
        speed = terrain.speed_fraction(table)
        belief = ExposureBelief.from_terrain(terrain, table=table)
        planner = UgvPlanner(
            speed, g.cell_size_m, UgvParams(), lambda_floor=belief.lambda_risk_floor()
        )
        route = planner.plan(start, goal, belief.lambda_risk)
        cells = (
            np.array([start, goal], dtype=np.intp)
            if isinstance(route, NoPath)
            else np.asarray(route.cells, dtype=np.intp)
        )
        params = world_params or WorldParams()
        if isinstance(route, NoPath):
            params = dataclasses.replace(params, min_on_route=0)
        truth = sample_ground_truth(
            terrain, cells, np.random.default_rng(truth_seed), params, table
        )
        return cls(terrain, speed, truth, start, goal, cells)

    def default_home_xy(self, index: int) -> tuple[float, float]:
        """Vehicle ``index``'s default home: the UGV's start, ``UAV_SPACING_M`` east per index
        (as :meth:`gcs.worlds.MissionWorld.default_home_xy`)."""
        x, y = self.grid.cell_to_world(*self.start_cell)
        return float(x) + UAV_SPACING_M * index, float(y)


class Simulator:
    """Vehicles of a :class:`SimConfig` as MAVLink systems (see the module docstring).

    transports : one per vehicle instead of opening the configured endpoints (tests pass
        :class:`~sim.mavlink.link.MemoryTransport`).
    """

    def __init__(
        self,
        config: SimConfig,
        *,
        world: SimWorld | None = None,
        transports: list[Transport] | None = None,
    ) -> None:
        self.config = config
        self.world = world or SimWorld.build(
            seed=config.world_seed, size_m=config.world_size_m, truth_seed=config.truth_seed
        )
        self.dt = 1.0 / config.rate_hz
        self.ticks = 0
        self.t = 0.0
        epoch = config.unix_epoch_s
        self.unix_epoch_s = UnixClock().now() if epoch is None else float(epoch)
        self._ts_file = (
            TimestampFile(config.signing_timestamp_file) if config.signing_timestamp_file else None
        )
        self.vehicles: list[MavlinkVehicle] = []
        self._calls: queue.Queue[tuple[Callable[[], Any], queue.Queue[Any]]] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._sel: selectors.BaseSelector | None = None
        self._registered: dict[Any, MavlinkVehicle] = {}
        self._generations: dict[int, int] = {}
        self.stats: dict[str, float] = {"max_lag_s": 0.0, "lag_s": 0.0, "wall_s": 0.0}
        # called after every tick with (simulated time, dt), e.g. sim.truth_log.TruthRecorder
        self.tick_hooks: list[Callable[[float, float], None]] = []
        try:
            self._build(transports)
        except BaseException:
            self.close()
            raise

    def _build(self, transports: list[Transport] | None) -> None:
        cfg = self.config
        g = self.world.grid
        initial = signing_timestamp(self.unix_epoch_s)
        if self._ts_file is not None:
            initial = max(initial, self._ts_file.load() + 1)
        for i, spec in enumerate(cfg.vehicles):
            counters: collections.Counter[str] = collections.Counter()
            transport = (
                transports[i]
                if transports is not None
                else open_transport(spec.endpoint, counters=counters)
            )
            faults = FaultInjector(np.random.default_rng(cfg.fault_seed + i), counters)
            signing = (
                SigningConfig(cfg.signing_key, link_id=i % 256, initial_timestamp=initial)
                if cfg.signing_key is not None
                else None
            )
            channel = MavlinkChannel(
                transport,
                sysid=spec.sysid,
                counters=counters,
                faults=faults,
                signing=signing,
                routable=autopilot_dialect(spec.autopilot),
            )
            if spec.home_latlon is not None:
                hx, hy = g.latlon_to_world(*spec.home_latlon)
                home = (float(hx), float(hy))
            else:
                home = self.world.default_home_xy(i)
            try:
                vehicle = MavlinkVehicle(
                    spec,
                    index=i,
                    channel=channel,
                    grid=g,
                    speed_fraction=self.world.speed_fraction,
                    truth=self.world.truth,
                    home_xy=home,
                    unix_epoch_s=self.unix_epoch_s,
                    sensor=cfg.sensor,
                )
            except BaseException:
                channel.close()
                raise
            # protocol timeouts are about the link, i.e. wall time: under --speedup K they
            # last K times longer in simulated time (a busy GCS is not a silent one)
            scale = max(1.0, cfg.speedup)
            vehicle.missions.item_timeout_s *= scale
            vehicle.missions.upload_timeout_s *= scale
            self.vehicles.append(vehicle)

    # ---- introspection
    @property
    def endpoints(self) -> list[str]:
        """The vehicles' endpoints as bound (port 0 resolved)."""
        return [v.channel.transport.url for v in self.vehicles]

    def vehicle(self, sysid: int) -> MavlinkVehicle:
        for v in self.vehicles:
            if v.sysid == sysid:
                return v
        raise KeyError(sysid)

    # ---- lockstep
    def step(self) -> None:
        """One tick: service links, advance every vehicle by ``dt``, flush."""
        self.ticks += 1
        now = self.ticks * self.dt
        self.t = now
        for v in self.vehicles:
            v.service(now)
            v.step(now, self.dt)
            v.channel.flush(now)
        for hook in self.tick_hooks:
            hook(now, self.dt)

    def run_for(self, seconds: float) -> None:
        """Lockstep for ``seconds`` of simulated time."""
        for _ in range(int(round(seconds / self.dt))):
            self.step()

    # ---- real time
    def _sync_selector(self) -> None:
        sel = self._sel
        assert sel is not None
        for i, v in enumerate(self.vehicles):
            tr = v.channel.transport
            if self._generations.get(i) == tr.generation:
                continue
            self._generations[i] = tr.generation
            wanted = set(tr.sockets())
            for sock in [s for s, owner in self._registered.items() if owner is v]:
                if sock not in wanted:
                    try:
                        sel.unregister(sock)
                    except (KeyError, ValueError):
                        pass
                    del self._registered[sock]
            for sock in wanted:
                if sock not in self._registered:
                    try:
                        sel.register(sock, selectors.EVENT_READ, v)
                    except (KeyError, ValueError):
                        continue
                    self._registered[sock] = v

    def run(self, *, duration_s: float | None = None) -> None:
        """Run in real time (scaled by ``speedup``) until :meth:`stop` or ``duration_s`` of
        simulated time has passed."""
        speedup = self.config.speedup
        clock = WallClock(speedup=speedup)
        t0 = self.t
        end = None if duration_s is None else self.t + duration_s
        self._sel = selectors.DefaultSelector()
        max_catchup = max(1, int(0.25 / self.dt))
        try:
            while not self._stop.is_set():
                self._run_calls()
                target = t0 + clock.now()
                n = 0
                while self.t + self.dt <= target + 1e-12 and n < max_catchup:
                    self.step()
                    n += 1
                    if end is not None and self.t >= end - 1e-9:
                        return
                lag = target - self.t
                self.stats["lag_s"] = lag
                self.stats["max_lag_s"] = max(self.stats["max_lag_s"], lag)
                self._sync_selector()
                wait = max(0.0, (self.t + self.dt - (t0 + clock.now())) / speedup)
                for key, _ in self._sel.select(wait):
                    v = key.data
                    v.service(self.t)
                    v.channel.flush(self.t)
        finally:
            self.stats["wall_s"] += clock.now() / speedup
            self._sel.close()
            self._sel = None
            self._registered.clear()
            self._generations.clear()
            self._save_timestamp()

    def _run_calls(self) -> None:
        while True:
            try:
                fn, reply = self._calls.get_nowait()
            except queue.Empty:
                return
            try:
                reply.put((True, fn()))
            except BaseException as exc:  # handed back to the caller's thread
                reply.put((False, exc))

    def call(self, fn: Callable[[], T], *, timeout_s: float = 10.0) -> T:
        """Run ``fn`` on the simulator's thread (between ticks) and return its result; runs it
        directly when no thread is running."""
        if self._thread is None or not self._thread.is_alive():
            return fn()
        reply: queue.Queue[Any] = queue.Queue()
        self._calls.put((fn, reply))
        ok, value = reply.get(timeout=timeout_s)
        if not ok:
            raise value
        return value  # type: ignore[no-any-return]  # what fn returned

    def start(self) -> None:
        """Run :meth:`run` in a background thread (stopped by :meth:`stop` / :meth:`close`)."""
        if self._thread is not None:
            raise RuntimeError("simulator already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._thread_main, name="outrider-sim", daemon=True)
        self._thread.start()

    def _thread_main(self) -> None:
        try:
            self.run()
        except Exception:
            log.exception("simulator loop failed")

    def stop_soon(self) -> None:
        """Ask :meth:`run` to return after the current tick (safe from a signal handler)."""
        self._stop.set()

    def stop(self) -> None:
        """Stop the background thread (and wait for it)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            self._thread = None

    def _save_timestamp(self) -> None:
        if self._ts_file is None or not self.vehicles:
            return
        stamp = max(v.channel.signing_timestamp for v in self.vehicles)
        if stamp > 0:
            self._ts_file.save(stamp)

    def close(self) -> None:
        """Stop the thread and close every socket."""
        self.stop()
        for v in self.vehicles:
            v.channel.close()
        if self._thread is None and self._sel is None:
            self._save_timestamp()

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
