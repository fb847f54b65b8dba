"""``MavlinkFleet``: the GCS end of every MAVLink link, and the registry of who is on them.

One I/O thread owns the sockets and every protocol state machine: it frames and decodes what
arrives, routes each message to the component that sent it (the registry is keyed by
(sysid, compid), so one ``udpin`` port can carry a whole fleet), runs the vehicles' handlers,
ticks the mission-protocol and command timers, sends the 1 Hz GCS heartbeat, and declares a
link lost when a vehicle has been silent for ``LinkTiming.link_loss_s`` (and recovered when it
speaks again). Calls from other threads are handed to the I/O thread through a queue and a
wake-up socket; they wait on futures, never on sleeps.

Time: ``clock`` is mission time (liveness, heartbeats; under a simulator's ``--speedup K`` pass
``WallClock(speedup=K)``), ``protocol_clock`` wall time for protocol timeouts. Both default to
:class:`gcs.clock.WallClock`.

Frame tap: ``frame_tap`` (or :meth:`MavlinkFleet.set_frame_tap`) is called from the I/O thread
with ``(link, direction, frame, now_s)`` -- the link's endpoint name, ``"rx"`` or ``"tx"``, the
wire bytes of every frame the pymavlink backend decoded or sent, and the fleet's ``clock`` time
-- e.g. ``lambda link, d, frame, now: mission_log.mavlink_frame(now, link, d, frame)``. Frames
the codec dropped (bad CRC, unknown id, bad signature) and the MAVSDK backend's traffic are not
tapped. The tap must be quick and must not call into the fleet; an exception it raises is
logged once and the frame goes on as if untapped.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from types import MappingProxyType, ModuleType
from typing import TYPE_CHECKING, Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import Clock, WallClock
from gcs.link.config import FleetConfig, VehicleSpec
from gcs.link.errors import (
    ConditionTimeout,
    LinkError,
    SysidCollision,
    VehicleNotFound,
)
from gcs.link.events import (
    LinkEvent,
    SysidCollisionEvent,
    UploadReport,
    VehicleAppeared,
    VehicleState,
)
from gcs.link.messages import PAYLOAD_TYPES, Heartbeat, InvalidMessage, MissionItem, decode
from gcs.link.modes import Autopilot, VehicleKind
from gcs.link.signing import SigningCounters, SigningSession
from gcs.link.vehicle import Vehicle
from gcs.net.transport import Peer, Received, Transport, open_transport
from gcs.wire.endpoint import Endpoint, parse_endpoint
from gcs.wire.framing import Codec, RxCounters, load_dialect
from gcs.wire.tunnel import Unwrapper
from planners.errors import ValidationError

if TYPE_CHECKING:
    from gcs.link.mavsdk_backend import MavsdkVehicle

__all__ = ["FleetConfig", "FrameTap", "LinkStats", "MavlinkFleet", "VehicleLink", "VehicleSpec"]

log = logging.getLogger(__name__)

Message = Any
FrameTap = Callable[[str, str, bytes, float], None]
"""``(link, "rx" | "tx", frame bytes, now_s)``: see the module docstring."""
TICK_S = 0.005  # period of the I/O thread's timer work [s, wall]
_NOT_VEHICLES = {
    mavlink.MAV_TYPE_GCS,
    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_ADSB,
    mavlink.MAV_TYPE_CAMERA,
}


class VehicleLink(Protocol):
    """What the rest of the GCS uses of a vehicle, whichever backend carries it
    (:class:`gcs.link.vehicle.Vehicle` or :class:`gcs.link.mavsdk_backend.MavsdkVehicle`)."""

    name: str
    backend: str
    autopilot: Autopilot
    kind: VehicleKind

    @property
    def link_up(self) -> bool: ...
    @property
    def mission_items(self) -> tuple[MissionItem, ...] | None: ...
    def state(self) -> VehicleState: ...
    def wait_until(
        self, predicate: Callable[[VehicleState], bool], *, timeout_s: float, what: str = ""
    ) -> VehicleState: ...
    def upload_mission(
        self, items: Sequence[MissionItem], *, verify: bool = True
    ) -> UploadReport: ...
    def download_mission(self) -> list[MissionItem]: ...
    def clear_mission(self) -> None: ...
    def arm(self) -> object: ...
    def disarm(self) -> object: ...
    def start_mission(self) -> object: ...
    def set_mission_current(self, index: int) -> object: ...
    def return_to_launch(self) -> object: ...
    def hold(self) -> object: ...
    def fly_mission(
        self,
        items: Sequence[MissionItem],
        *,
        takeoff_altitude_m: float | None = None,
        timeout_s: float = 60.0,
    ) -> UploadReport: ...


@dataclass(frozen=True)
class LinkStats:
    endpoint: str
    peers: int
    rx: Mapping[str, int]
    signing: SigningCounters
    bytes_in: int
    bytes_out: int
    send_errors: int


_Work = tuple["Vehicle | None", Callable[[float], list[Message]], "Future[Any] | None"]


class _Link:
    """A transport and the codec of each of its peers."""

    def __init__(
        self,
        transport: Transport,
        *,
        gcs: tuple[int, int],
        dialect: ModuleType,
        signing: SigningSession | None,
        on_frame: Callable[[_Link, str, bytes], None] | None = None,
    ) -> None:
        self.transport = transport
        self.gcs = gcs
        self.dialect = dialect
        self.signing = signing
        self.on_frame = on_frame
        self.counters = RxCounters()
        self.codecs: dict[Peer, Codec] = {}

    @property
    def name(self) -> str:
        return self.transport.name

    def codec(self, peer: Peer) -> Codec:
        codec = self.codecs.get(peer)
        if codec is None:
            codec = Codec(
                src_system=self.gcs[0],
                src_component=self.gcs[1],
                dialect=self.dialect,
                signing=self.signing,
                counters=self.counters,
            )
            self.codecs[peer] = codec
        return codec

    def forget(self, peer: Peer) -> None:
        codec = self.codecs.pop(peer, None)
        if codec is not None:
            codec.close()

    def send(self, peer: Peer, msgs: Iterable[Message]) -> None:
        codec = self.codec(peer)
        for msg in msgs:
            frame = codec.encode(msg)
            self.transport.send(frame, peer)
            if self.on_frame is not None:
                self.on_frame(self, "tx", frame)


@dataclass
class _Component:
    key: tuple[int, int]
    link: _Link
    peer: Peer
    last_heard_s: float
    vehicle: Vehicle | None = None

    @property
    def where(self) -> str:
        return f"{self.link.name} (peer {self.peer})"


class MavlinkFleet:
    """The GCS's MAVLink links: open with :meth:`open` (or ``with``), close with :meth:`close`."""

    def __init__(
        self,
        config: FleetConfig,
        *,
        clock: Clock | None = None,
        protocol_clock: Clock | None = None,
        dialect: ModuleType | None = None,
        frame_tap: FrameTap | None = None,
    ) -> None:
        self.config = config
        self.timing = config.timing
        self.clock: Clock = clock or WallClock()
        self.protocol_clock: Clock = protocol_clock or WallClock()
        self.gcs_sysid = config.gcs_sysid
        self.gcs_compid = config.gcs_compid
        self.dialect = dialect or load_dialect()
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._links: list[_Link] = []
        self._link_of: dict[str, _Link] = {}  # vehicle name -> the link its spec names
        self._components: dict[tuple[int, int], _Component] = {}
        self._vehicles: dict[str, Vehicle] = {}
        self._other_backends: dict[str, MavsdkVehicle] = {}
        self._events: deque[LinkEvent] = deque(maxlen=10_000)
        self._collisions: list[SysidCollision] = []
        self._payload: deque[object] = deque(maxlen=100_000)
        self._unsigned_heard: dict[int, int] = {}  # sysid -> unsigned packets on signed links
        self._tunnel = Unwrapper()  # payload reports that crossed an autopilot or router
        self._queue: deque[_Work] = deque()
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._next_heartbeat_s = 0.0
        self._next_signing_refresh_s = 0.0
        self._next_persist_s = 0.0
        self._stray = 0
        self._signing: SigningSession | None = None
        self._failure: BaseException | None = None
        self._frame_tap: FrameTap | None = frame_tap
        self._tap_failed = False

    # ------------------------------------------------------------------------------------
    # lifecycle

    def open(self) -> MavlinkFleet:
        """Open every endpoint and start the I/O thread; raise :class:`EndpointError` for an
        endpoint that cannot be opened or reached (nothing is left open then)."""
        if self._thread is not None:
            raise LinkError("the fleet is already open")
        cfg = self.config
        if cfg.signing is not None:
            mavsdk = [v.name for v in cfg.vehicles if v.backend == "mavsdk"]
            if mavsdk:
                raise ValidationError(
                    f"vehicles {mavsdk}: the MAVSDK backend cannot sign (its Python binding has "
                    "no MAVLink 2 signing); use the pymavlink backend on a signed fleet"
                )
            self._signing = SigningSession(cfg.signing)
        endpoints: dict[Endpoint, list[str]] = {}
        mavsdk_eps = {parse_endpoint(v.endpoint) for v in cfg.vehicles if v.backend == "mavsdk"}
        for spec in cfg.vehicles:
            ep = parse_endpoint(spec.endpoint)
            if spec.backend == "pymavlink":
                if ep in mavsdk_eps:
                    raise ValidationError(
                        f"{spec.endpoint}: one endpoint cannot carry both a pymavlink and a "
                        "MAVSDK vehicle; give the MAVSDK vehicle its own endpoint"
                    )
                endpoints.setdefault(ep, []).append(spec.name)
        for text in cfg.endpoints:
            endpoints.setdefault(parse_endpoint(text), [])
        try:
            for ep, names in endpoints.items():
                transport = open_transport(
                    ep,
                    connect_timeout_s=cfg.connect_timeout_s,
                    reconnect_s=self.timing.reconnect_period_s,
                )
                link = _Link(
                    transport,
                    gcs=(self.gcs_sysid, self.gcs_compid),
                    dialect=self.dialect,
                    signing=self._signing,
                    on_frame=self._on_frame,
                )
                self._links.append(link)
                for name in names:
                    self._link_of[name] = link
            for spec in cfg.vehicles:
                if spec.backend == "mavsdk":
                    from gcs.link.mavsdk_backend import MavsdkVehicle  # heavy: mavsdk

                    self._other_backends[spec.name] = MavsdkVehicle(
                        spec, timing=self.timing, clock=self.clock,
                        connect_timeout_s=cfg.connect_timeout_s,
                    )  # fmt: skip
        except BaseException:
            self._close_links()
            raise
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._thread = threading.Thread(target=self._run, name="mavlink-fleet", daemon=True)
        self._thread.start()
        return self

    def __enter__(self) -> MavlinkFleet:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the I/O thread, fail what is still waiting, close every endpoint."""
        thread = self._thread
        if thread is not None:
            self._stop.set()
            self._wake()
            thread.join(timeout=5.0)
            self._thread = None
        now_p = self.protocol_clock.now()
        with self._lock:
            for v in self._vehicles.values():
                v._close(now_p)
            while self._queue:
                _, _, fut = self._queue.popleft()
                if fut is not None and not fut.done():
                    fut.set_exception(LinkError("the fleet was closed"))
        for other in self._other_backends.values():
            other.close()
        self._other_backends.clear()
        self._close_links()
        for s in (self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._wake_r = self._wake_w = None

    def _close_links(self) -> None:
        if self._signing is not None:
            try:
                self._signing.persist()
            except OSError as exc:
                log.warning("cannot persist the signing timestamp: %s", exc)
        for link in self._links:
            for peer in list(link.codecs):
                link.forget(peer)
            link.transport.close()
        self._links.clear()

    # ------------------------------------------------------------------------------------
    # public queries

    @property
    def endpoints(self) -> list[str]:
        """The endpoints as opened (ephemeral ports resolved)."""
        return [link.name for link in self._links]

    def vehicles(self) -> list[VehicleLink]:
        with self._lock:
            return [*self._vehicles.values(), *self._other_backends.values()]

    def vehicle(self, key: str | int) -> Vehicle | MavsdkVehicle:
        """A vehicle by name or by sysid (the backend's own class, for what only it offers:
        :class:`Vehicle` has modes by name, raw commands, guided targets)."""
        with self._lock:
            if isinstance(key, str):
                if key in self._vehicles:
                    return self._vehicles[key]
                if key in self._other_backends:
                    return self._other_backends[key]
            else:
                for v in self._vehicles.values():
                    if v.sysid == key:
                        return v
            known = ", ".join(f"{v.name} (sysid {v.sysid})" for v in self._vehicles.values())
            raise VehicleNotFound(
                f"no vehicle {key!r} on the link; heard: {known or 'none'}{self._unsigned_note()}"
            )

    def _unsigned_note(self) -> str:
        """What a signed link heard only unsigned (lock held): a vehicle with another key."""
        if not self._unsigned_heard:
            return ""
        who = ", ".join(f"sysid {k} ({n})" for k, n in sorted(self._unsigned_heard.items()))
        return (
            f"; heard only unsigned or wrongly signed packets from {who}: those are ignored on "
            "a signed link (is that vehicle's signing key this one?)"
        )

    def events(self) -> list[LinkEvent]:
        """Events since the last call (link lost/recovered, vehicles appearing, ...)."""
        with self._lock:
            out = list(self._events)
            self._events.clear()
            return out

    def payload_messages(self) -> list[object]:
        """Payload reports since the last call (:class:`~gcs.link.messages.ThreatDetection`,
        :class:`~gcs.link.messages.Footprint`, :class:`~gcs.link.messages.FootprintRates`),
        in arrival order; ``sysid`` says which vehicle's payload sent each."""
        with self._lock:
            out = list(self._payload)
            self._payload.clear()
            return out

    @property
    def collisions(self) -> list[SysidCollision]:
        with self._lock:
            return list(self._collisions)

    def stats(self) -> list[LinkStats]:
        with self._lock:
            out = []
            for link in self._links:
                t = link.transport
                out.append(
                    LinkStats(
                        link.name,
                        len(link.codecs),
                        MappingProxyType(link.counters.as_dict()),
                        SigningSession.counters(c.mav for c in link.codecs.values()),
                        t.bytes_in,
                        t.bytes_out,
                        t.send_errors,
                    )
                )
            return out

    def link_stats_of(self, name: str) -> LinkStats | None:
        """The statistics of the link a vehicle's spec names (None: MAVSDK or unknown)."""
        with self._lock:
            link = self._link_of.get(name)
        if link is None:
            return None
        return next((s for s in self.stats() if s.endpoint == link.name), None)

    def rx_totals(self) -> RxCounters:
        total = RxCounters()
        with self._lock:
            for link in self._links:
                total.add(link.counters)
        return total

    def wait_for_vehicles(self, *, timeout_s: float = 10.0) -> list[VehicleLink]:
        """Block until every vehicle of the config has been heard (mission time).

        Raises :class:`SysidCollision` when two peers speak for one of them, and
        :class:`VehicleNotFound` naming the endpoints nothing was heard on.
        """
        expected = [s for s in self.config.vehicles if s.backend == "pymavlink"]

        def ready() -> bool:
            return all(s.name in self._vehicles for s in expected) or bool(self._collisions)

        try:
            self.wait_for(ready, timeout_s, "vehicles")
        except ConditionTimeout:
            missing = [s for s in expected if s.name not in self._vehicles]
            heard = ", ".join(f"{v.name}=sysid {v.sysid}" for v in self._vehicles.values())
            what = "; ".join(
                f"{s.name} on {s.endpoint}" + (f" (sysid {s.sysid})" if s.sysid else "")
                for s in missing
            )
            with self._lock:
                note = self._unsigned_note()
            raise VehicleNotFound(
                f"nothing heard within {timeout_s:g} s from {what}; heard: {heard or 'nobody'}"
                + note
            ) from None
        if self._collisions:
            raise self._collisions[0]
        for other in self._other_backends.values():
            other.wait_connected(timeout_s=timeout_s)
        return self.vehicles()

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = self.clock.now() + timeout_s
        with self._cond:
            while not predicate():
                if self._failure is not None:
                    raise LinkError(f"the fleet's I/O thread failed: {self._failure!r}")
                if self.clock.now() >= deadline:
                    raise ConditionTimeout(f"{what}: not within {timeout_s:g} s")
                self._cond.wait(0.05)

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` of mission time (the fleet's clock)."""
        deadline = self.clock.now() + seconds
        with self._cond:
            while self.clock.now() < deadline:
                if self._failure is not None:
                    raise LinkError(f"the fleet's I/O thread failed: {self._failure!r}")
                self._cond.wait(0.05)

    @property
    def lock(self) -> Any:
        """The lock that guards the fleet's and its vehicles' state (the I/O thread holds it
        while it works)."""
        return self._lock

    # ------------------------------------------------------------------------------------
    # hand-over to the I/O thread (what a vehicle uses: gcs.link.services.FleetServices)

    def submit_io(
        self,
        vehicle: Vehicle | None,
        fn: Callable[[float], list[Message]],
        future: Future[Any] | None = None,
    ) -> None:
        if self._thread is None:
            raise LinkError("the fleet is not open")
        self._queue.append((vehicle, fn, future))
        self._wake()

    def send_message(self, vehicle: Vehicle, msg: Message) -> None:
        self.submit_io(vehicle, lambda now_p: [msg])

    def _wake(self) -> None:
        if self._wake_w is not None:
            try:
                self._wake_w.send(b"x")
            except (BlockingIOError, OSError):
                pass  # already awake (buffer full) or closing

    def set_frame_tap(self, tap: FrameTap | None) -> None:
        """Give every frame received and sent from now on to ``tap`` (None: stop); see the
        module docstring."""
        self._frame_tap = tap
        self._tap_failed = False

    def _on_frame(self, link: _Link, direction: str, frame: bytes) -> None:
        tap = self._frame_tap
        if tap is None:
            return
        try:
            tap(link.name, direction, bytes(frame), self.clock.now())
        except Exception:
            if not self._tap_failed:
                self._tap_failed = True
                log.exception("the frame tap failed (further failures are not logged)")

    def emit(self, event: LinkEvent) -> None:
        self._events.append(event)
        log.info("%s", event)

    def count_stray(self) -> None:
        self._stray += 1

    def io_send(self, vehicle: Vehicle, msgs: list[Message]) -> None:
        """Send to a vehicle from the I/O thread."""
        if not msgs:
            return
        comp = self._components.get(vehicle.target)
        if comp is not None:
            comp.link.send(comp.peer, msgs)

    # ------------------------------------------------------------------------------------
    # the I/O thread

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # keep the reason for the waiters, then stop
            log.exception("the MAVLink I/O thread failed")
            self._failure = exc
            with self._cond:
                self._cond.notify_all()

    def _loop(self) -> None:
        assert self._wake_r is not None
        wake_fd = self._wake_r.fileno()
        next_tick = 0.0
        while not self._stop.is_set():
            rmap: dict[int, _Link] = {}
            wmap: dict[int, _Link] = {}
            for link in self._links:
                for fd in link.transport.read_fds():
                    rmap[fd] = link
                for fd in link.transport.write_fds():
                    wmap[fd] = link
            # timers (protocol re-sends >= 20 ms, heartbeats, link loss) are served every
            # TICK_S; messages as they come
            timeout = max(0.0, min(TICK_S, next_tick - self.protocol_clock.now()))
            readable, writable, _ = select.select([wake_fd, *rmap], list(wmap), [], timeout)
            now_p = self.protocol_clock.now()
            now_m = self.clock.now()
            for fd in writable:
                wmap[fd].transport.on_writable(fd)
            with self._cond:
                for fd in readable:
                    if fd == wake_fd:
                        self._drain_wake()
                        continue
                    link = rmap[fd]
                    for rec in link.transport.on_readable(fd):
                        self._ingest(link, rec, now_p, now_m)
                self._run_queue(now_p)
                if now_p >= next_tick:
                    next_tick = now_p + TICK_S
                    self._tick(now_p, now_m)
                self._cond.notify_all()

    def _drain_wake(self) -> None:
        assert self._wake_r is not None
        try:
            while self._wake_r.recv(4096):
                pass
        except (BlockingIOError, InterruptedError):
            pass

    def _run_queue(self, now_p: float) -> None:
        while self._queue:
            vehicle, fn, fut = self._queue.popleft()
            try:
                msgs = fn(now_p)
            except Exception as exc:
                if fut is not None and not fut.done():
                    fut.set_exception(exc)
                else:
                    log.exception("link operation failed")
                continue
            if vehicle is not None:
                self.io_send(vehicle, msgs)

    def _unwrapped(self, raws: list[Any]) -> list[Any]:
        """``raws`` with every TUNNEL of Outrider's payload type replaced by the payload
        message it completes (:mod:`gcs.wire.tunnel`)."""
        if not any(r.get_msgId() == mavlink.MAVLINK_MSG_ID_TUNNEL for r in raws):
            return raws
        out = []
        for r in raws:
            if Unwrapper.is_tunnel(r):
                out += self._tunnel.feed(r)
            else:
                out.append(r)
        return out

    def tunnel_counters(self) -> dict[str, int]:
        """What arrived wrapped in TUNNEL: messages, losses, duplicates, ..."""
        with self._lock:
            return self._tunnel.counters.as_dict()

    def _ingest(self, link: _Link, rec: Received, now_p: float, now_m: float) -> None:
        codec = link.codec(rec.peer)
        counters = link.counters
        raws = codec.feed(rec.data, datagram=rec.datagram)
        if self._frame_tap is not None:
            for raw in raws:
                self._on_frame(link, "rx", raw.get_msgbuf())
        for raw in self._unwrapped(raws):
            hdr = raw.get_header()
            key = (hdr.srcSystem, hdr.srcComponent)
            if key == (self.gcs_sysid, self.gcs_compid):
                continue  # our own packets (a router echoing them)
            if link.signing is not None and not raw.get_signed():
                # a signed link takes nothing unsigned: pymavlink let a whitelisted one through
                # (HEARTBEAT, RADIO_STATUS: counted as unsigned_accepted), it is only noted, so
                # that a vehicle with a wrong key or none can be named (vehicle(), wait_for_...)
                self._unsigned_heard[key[0]] = self._unsigned_heard.get(key[0], 0) + 1
                counters.unsigned_ignored += 1
                continue
            try:
                value = decode(raw)
            except InvalidMessage as exc:
                counters.invalid_fields += 1
                log.debug("%s: dropped %s", link.name, exc)
                continue
            except Exception as exc:  # a field pymavlink decoded into something unexpected
                counters.invalid_fields += 1
                log.debug("%s: dropped undecodable %s: %r", link.name, raw.get_type(), exc)
                continue
            if isinstance(value, Heartbeat) and value.mav_type == mavlink.MAV_TYPE_GCS:
                continue  # another ground station
            comp = self._route(link, rec.peer, key, value, now_m)
            if comp is None or value is None:
                continue
            if isinstance(value, PAYLOAD_TYPES):
                self._payload.append(value)
                continue
            vehicle = comp.vehicle
            if vehicle is not None:
                try:
                    msgs = vehicle._handle(value, now_p, now_m)
                except InvalidMessage:
                    counters.invalid_fields += 1
                    continue
                if msgs:
                    comp.link.send(comp.peer, msgs)

    def _route(
        self, link: _Link, peer: Peer, key: tuple[int, int], value: object, now_m: float
    ) -> _Component | None:
        comp = self._components.get(key)
        if comp is None:
            comp = _Component(key, link, peer, now_m)
            self._components[key] = comp
        elif comp.link is not link or comp.peer != peer:
            if now_m - comp.last_heard_s <= self.timing.link_loss_s:
                second = f"{link.name} (peer {peer})"
                if not any(
                    c.sysid == key[0] and c.compid == key[1] and c.second == second
                    for c in self._collisions
                ):
                    err = SysidCollision(key[0], key[1], comp.where, second)
                    self._collisions.append(err)
                    name = comp.vehicle.name if comp.vehicle else f"sysid{key[0]}"
                    self.emit(SysidCollisionEvent(name, now_m, key[0], key[1], comp.where, second))
                    log.error("%s", err)
                return None
            log.info("(%d, %d) moved from %s to %s (peer %s)", *key, comp.where, link.name, peer)
            comp.link, comp.peer = link, peer
        comp.last_heard_s = now_m
        if (
            comp.vehicle is None
            and isinstance(value, Heartbeat)
            and value.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            and value.mav_type not in _NOT_VEHICLES
        ):
            comp.vehicle = self._new_vehicle(link, key, value, now_m)
        return comp

    def _new_vehicle(
        self, link: _Link, key: tuple[int, int], hb: Heartbeat, now_m: float
    ) -> Vehicle:
        sysid, compid = key
        name = None
        for spec in self.config.vehicles:
            if spec.name in self._vehicles or self._link_of.get(spec.name) is not link:
                continue
            if spec.sysid is not None and spec.sysid != sysid:
                continue
            if spec.compid != compid:
                continue
            name = spec.name
            break
        if name is None:
            name = f"sysid{sysid}" if compid == 1 else f"sysid{sysid}.{compid}"
        v = Vehicle(self, name=name, sysid=sysid, compid=compid, heartbeat=hb, now_s=now_m)
        self._vehicles[name] = v
        self.emit(VehicleAppeared(name, now_m, sysid, compid, v.autopilot, v.kind, link.name))
        return v

    def _tick(self, now_p: float, now_m: float) -> None:
        if now_m >= self._next_heartbeat_s:
            period = self.timing.heartbeat_period_s
            self._next_heartbeat_s = max(self._next_heartbeat_s + period, now_m + 0.5 * period)
            self._send_heartbeats()
        for link in self._links:
            for peer in link.transport.maintain(now_p):
                link.forget(peer)
        for v in list(self._vehicles.values()):
            msgs = v._tick(now_p, now_m)
            if msgs:
                self.io_send(v, msgs)
        if self._signing is not None:
            if now_p >= self._next_signing_refresh_s:
                self._next_signing_refresh_s = now_p + 1.0
                self._signing.refresh()
            if now_p >= self._next_persist_s:
                self._next_persist_s = now_p + 10.0
                try:
                    self._signing.persist()
                except OSError as exc:
                    log.warning("cannot persist the signing timestamp: %s", exc)

    def _send_heartbeats(self) -> None:
        hb = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )
        for link in self._links:
            peers = set(link.transport.default_peers())
            peers.update(c.peer for c in self._components.values() if c.link is link)
            for peer in peers:
                link.send(peer, [hb])


if TYPE_CHECKING:  # both backends satisfy the interface (checked by mypy)

    def _conforms(a: Vehicle, b: MavsdkVehicle) -> tuple[VehicleLink, VehicleLink]:
        return a, b
