"""Helpers for the simulator's MAVLink tests: a small world, a lockstep GCS on a memory link."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from gcs.wire.dialect import outrider as M
from sim.mavlink.link import MemoryTransport
from sim.mavlink.simulator import SimConfig, Simulator, SimWorld
from sim.mavlink.vehicle import VehicleSpec

EPOCH = 1_750_000_000.0  # a fixed UNIX time for simulated time 0 (deterministic tests)


@functools.cache
def small_world() -> SimWorld:
    """A 1.5 km procedural world (built once per test session)."""
    return SimWorld.build(seed=1, size_m=1500.0, truth_seed=0)


class _Writer:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


class LockstepGcs:
    """A GCS (sysid 255, compid 190) speaking to one vehicle's :class:`MemoryTransport`."""

    def __init__(
        self,
        transport: MemoryTransport,
        *,
        sysid: int = 255,
        compid: int = 190,
        key: bytes | None = None,
        peer: int = 0,
    ) -> None:
        self.transport = transport
        self.peer = peer
        self._w = _Writer()
        self.mav = M.MAVLink(self._w, srcSystem=sysid, srcComponent=compid)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = 1
        self.inbox: list[Any] = []

    def send(self, msg: Any) -> bytes:
        self.mav.send(msg)
        data = b"".join(self._w.frames)
        self._w.frames.clear()
        self.transport.feed(data, self.peer)
        return data

    def raw(self, data: bytes) -> None:
        self.transport.feed(data, self.peer)

    def recv(self) -> list[Any]:
        data = self.transport.take()
        msgs = self.parser.parse_buffer(data) or []
        msgs = [m for m in msgs if not isinstance(m, M.MAVLink_bad_data)]
        self.inbox.extend(msgs)
        return msgs

    def command(self, cmd: int, *params: float, target: int = 1) -> bytes:
        p = list(params) + [0.0] * (7 - len(params))
        return self.send(M.MAVLink_command_long_message(target, 1, cmd, 0, *p))

    def command_int(
        self, cmd: int, *params: float, x: int = 0, y: int = 0, z: float = 0.0, frame: int = 6
    ) -> bytes:
        p = list(params) + [0.0] * (4 - len(params))
        return self.send(M.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, *p, x, y, z))

    def heartbeat(self) -> bytes:
        return self.send(
            M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        )


def ask_for_streams(sim: Simulator, gcs: LockstepGcs, target: int = 1) -> None:
    """Ask for every telemetry stream at its default rate (SET_MESSAGE_INTERVAL 0), as a GCS
    does on connecting (an ArduCopter streams nothing else until asked); the answers are
    taken in and dropped."""
    from sim.mavlink.vehicle import DEFAULT_INTERVALS

    for mid in DEFAULT_INTERVALS:
        gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 0, target=target)
    sim.step()
    gcs.recv()
    gcs.inbox.clear()


def make_sim(
    *specs: VehicleSpec, world: SimWorld | None = None, **config: Any
) -> tuple[Simulator, list[MemoryTransport]]:
    """A lockstep simulator on memory transports (deterministic: fixed epoch and seeds)."""
    transports = [MemoryTransport(f"memory:{i}") for i in range(len(specs))]
    config.setdefault("unix_epoch_s", EPOCH)
    sim = Simulator(
        SimConfig(vehicles=tuple(specs), **config),
        world=world or small_world(),
        transports=transports,
    )
    return sim, transports


def run_until(
    sim: Simulator,
    gcs: LockstepGcs,
    pred: Callable[[Any], bool],
    *,
    timeout_s: float = 5.0,
) -> Any:
    """Step until ``gcs`` receives a message satisfying ``pred``; returns it (or None)."""
    for _ in range(int(timeout_s / sim.dt) + 1):
        sim.step()
        for m in gcs.recv():
            if pred(m):
                return m
    return None


def collect(sim: Simulator, gcs: LockstepGcs, seconds: float) -> list[Any]:
    out = []
    for _ in range(int(round(seconds / sim.dt))):
        sim.step()
        out.extend(gcs.recv())
    return out


def of_type(msgs: Iterable[Any], name: str, *, compid: int | None = None) -> list[Any]:
    return [
        m
        for m in msgs
        if m.get_type() == name and (compid is None or m.get_srcComponent() == compid)
    ]


def latlon_e7(sim: Simulator, x: float, y: float) -> tuple[int, int]:
    lat, lon = sim.world.grid.world_to_latlon(x, y)
    return round(float(lat) * 1e7), round(float(lon) * 1e7)


def route_points(sim: Simulator, n: int, *, step: int = 12) -> list[tuple[float, float]]:
    """``n`` world points along the UGV's prior route (passable for the UGV between them)."""
    cells = sim.world.route_cells
    idx = np.minimum(np.arange(1, n + 1) * step, len(cells) - 1)
    x, y = sim.world.grid.cell_to_world(cells[idx, 0], cells[idx, 1])
    return [(float(a), float(b)) for a, b in zip(x, y, strict=True)]


def item_int(
    sim: Simulator,
    seq: int,
    x: float,
    y: float,
    alt: float = 0.0,
    *,
    command: int = M.MAV_CMD_NAV_WAYPOINT,
    mission_type: int = 0,
    frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    target: int = 1,
) -> Any:
    lat, lon = latlon_e7(sim, x, y)
    return M.MAVLink_mission_item_int_message(
        target, 1, seq, frame, command, 0, 1, *params, lat, lon, alt, mission_type
    )


def wait_storage_up(sim: Simulator, sysid: int = 1) -> None:
    """Step until vehicle ``sysid``'s mission storage takes uploads (ArduPilot: just after
    boot; at once for PX4)."""
    v = sim.vehicle(sysid)
    for _ in range(int(10.0 / sim.dt)):
        if v.missions.protocols_up and sim.t >= v.missions.ready_at_s:
            return
        sim.step()
    raise AssertionError(f"vehicle {sysid}: mission storage not up after 10 s")


def upload(
    sim: Simulator, gcs: LockstepGcs, items: list[Any], *, mission_type: int = 0, target: int = 1
) -> Any:
    """Run a mission upload to the end; returns the vehicle's MISSION_ACK (or None).

    As a GCS does, it starts once the vehicle can take one: an ArduPilot refuses uploads
    while it starts (UNSUPPORTED before its first HEARTBEAT, NO_SPACE until its storage is up,
    about 0.5 s), so the simulator is stepped past that first."""
    wait_storage_up(sim, target)
    gcs.send(M.MAVLink_mission_count_message(target, 1, len(items), mission_type))
    for _ in range(int(10.0 / sim.dt)):
        sim.step()
        for m in gcs.recv():
            t = m.get_type()
            if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.mission_type == mission_type:
                gcs.send(items[m.seq])
            elif t == "MISSION_ACK" and m.mission_type == mission_type:
                return m
    return None


def download(
    sim: Simulator, gcs: LockstepGcs, *, mission_type: int = 0, as_int: bool = True
) -> list[Any] | None:
    """Download a list; returns the items (or None on a timeout)."""
    gcs.send(M.MAVLink_mission_request_list_message(1, 1, mission_type))
    items: list[Any] = []
    count = None
    for _ in range(int(10.0 / sim.dt)):
        sim.step()
        for m in gcs.recv():
            t = m.get_type()
            if t == "MISSION_COUNT" and m.mission_type == mission_type:
                count = m.count
                if count == 0:
                    return []
            elif t in ("MISSION_ITEM_INT", "MISSION_ITEM") and m.mission_type == mission_type:
                if m.seq == len(items):
                    items.append(m)
            else:
                continue
            if count is not None and len(items) == count:
                gcs.send(M.MAVLink_mission_ack_message(1, 1, 0, mission_type))
                return items
            if count is not None:
                req = (
                    M.MAVLink_mission_request_int_message
                    if as_int
                    else M.MAVLink_mission_request_message
                )
                gcs.send(req(1, 1, len(items), mission_type))
    return None
