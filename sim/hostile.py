"""A hostile vehicle link, for attacking a GCS (issue 15, section 2): what a compromised radio, a
broken companion computer or a rogue system on a vehicle's link can send toward the ground.

:class:`HostileFrames` makes the traffic, by kind (``KINDS``), from one seed:

* ``random``: random bytes, MAVLink start bytes included;
* ``bitflip``: the vehicle's usual frames with 1-8 bits flipped (the CRC catches most);
* ``truncated``: usual frames cut short, the next frame starting inside them;
* ``nonfinite``: well-formed frames (good CRC) whose float fields are NaN or +-inf (ATTITUDE,
  VFR_HUD, HOME_POSITION, the payload's footprints and detections);
* ``absurd``: well-formed frames with values out of range: positions off the globe, altitudes
  of 2e6 m, MISSION_COUNT 65535, MISSION_REQUEST_INT for item 65535, MISSION_ACK / COMMAND_ACK
  of nothing sent, an unknown HEARTBEAT type, custom modes no autopilot has, STATUSTEXT of
  binary junk;
* ``payload``: the payload's reports, as the victim vehicle, with windows outside the grid, rows
  x cols beyond the footprint, negative, zero and huge radii, NaN and saturated rates, rate
  chunks of footprints never announced, detections of multiplier < 1 or confidence > 1;
* ``clash``: a second system claiming another vehicle's system id (heartbeats and positions);
* ``flood``: valid telemetry (heartbeat, position, attitude) from a system id no mission has.

:class:`HostileProxy` is the man in the middle: a TCP proxy between a GCS (the client) and a
vehicle's TCP endpoint (the simulator's, an autopilot's) that forwards both ways frame by frame
and adds the hostile traffic to the vehicle-to-GCS stream between the vehicle's own frames,
phase by phase (:class:`Phase`: kind, frames per second, seconds), counting what it sent. The
vehicle's frames pass unchanged (``bitflip`` and ``truncated`` damage copies), so what the GCS
does with the vehicle is what it does under attack, not what a broken proxy did to it.

``outrider hostile --upstream tcp:HOST:PORT --listen PORT`` runs the proxy
(:mod:`gcs.cli.hostile`).
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.clock import WallClock
from gcs.wire.framing import load_dialect
from planners.errors import ValidationError

__all__ = ["KINDS", "HostileFrames", "HostileProxy", "Phase", "split_frames"]

log = logging.getLogger(__name__)

KINDS = ("random", "bitflip", "truncated", "nonfinite", "absurd", "payload", "clash", "flood")

_D = load_dialect()
_NAN, _INF = float("nan"), float("inf")


def _msg(name: str, **values: Any) -> Any:
    """A message of the project dialect with every field zero but ``values``."""
    cls = getattr(_D, f"MAVLink_{name.lower()}_message")
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args = []
    for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        if f in values:
            args.append(values[f])
        elif t == "char":
            args.append(b"")
        elif lengths[f]:
            args.append([0] * lengths[f])
        else:
            args.append(0.0 if t in ("float", "double") else 0)
    return cls(*args)


def split_frames(buf: bytearray) -> list[bytes]:
    """Take the whole MAVLink frames (v1 and v2, signed or not) off the front of ``buf``;
    bytes before a start byte go out as one chunk of their own (the proxy never holds what it
    cannot frame). What is left is an incomplete frame."""
    out: list[bytes] = []
    i = 0
    n = len(buf)
    while i < n:
        b = buf[i]
        if b == 0xFD:
            if i + 3 > n:
                break
            size = 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
        elif b == 0xFE:
            if i + 2 > n:
                break
            size = 8 + buf[i + 1]
        else:
            j = i + 1
            while j < n and buf[j] not in (0xFD, 0xFE):
                j += 1
            out.append(bytes(buf[i:j]))
            i = j
            continue
        if i + size > n:
            break
        out.append(bytes(buf[i : i + size]))
        i += size
    del buf[:i]
    return out


class HostileFrames:
    """Hostile traffic toward a GCS (module docstring), deterministic by ``seed``.

    ``victim`` is the system id of the vehicle on the attacked link (the payload reports and
    the damaged frames are its), ``others`` the system ids of the mission's other vehicles
    (``clash`` claims them), ``near`` a (lat, lon) the positions are drawn around.
    """

    def __init__(
        self,
        *,
        seed: int = 0,
        victim: int = 4,
        others: Sequence[int] = (1, 2, 3),
        stranger: int = 77,
        near: tuple[float, float] = (47.14, 9.52),
    ) -> None:
        self.rng = np.random.default_rng(seed)
        self.victim = int(victim)
        self.others = [int(s) for s in others] or [self.victim % 250 + 1]
        self.stranger = int(stranger)
        self.near = near
        self._packers: dict[int, Any] = {}
        self._seq = 0

    def pack(self, sysid: int, msg: Any, compid: int = 1) -> bytes:
        """``msg`` as a MAVLink 2 frame from ``(sysid, compid)``."""
        mav = self._packers.get(sysid * 256 + compid)
        if mav is None:
            mav = self._packers[sysid * 256 + compid] = _D.MAVLink(
                None, srcSystem=sysid, srcComponent=compid
            )
            mav.robust_parsing = True
        return bytes(msg.pack(mav, force_mavlink1=False))

    # ---- the vehicle's usual traffic, for damaging ----------------------------------------
    def _latlon_e7(self) -> tuple[int, int]:
        la, lo = self.near
        return (
            int((la + self.rng.normal(0, 0.01)) * 1e7),
            int((lo + self.rng.normal(0, 0.01)) * 1e7),
        )

    def usual(self, sysid: int | None = None) -> bytes:
        """One frame of a vehicle's ordinary telemetry."""
        s = self.victim if sysid is None else sysid
        r = self.rng
        lat, lon = self._latlon_e7()
        choice = int(r.integers(0, 5))
        if choice == 0:
            m = _msg("HEARTBEAT", type=1, autopilot=3, base_mode=217, custom_mode=10,
                     system_status=4, mavlink_version=3)  # fmt: skip
        elif choice == 1:
            m = _msg("GLOBAL_POSITION_INT", time_boot_ms=int(r.integers(0, 2**31)), lat=lat,
                     lon=lon, alt=500_000, relative_alt=100_000, hdg=9000)  # fmt: skip
        elif choice == 2:
            m = _msg("ATTITUDE", time_boot_ms=1000, roll=0.1, pitch=0.05, yaw=1.0)
        elif choice == 3:
            m = _msg("MISSION_CURRENT", seq=int(r.integers(0, 40)), total=40)
        else:
            m = _msg("OUTRIDER_FOOTPRINT", time_boot_ms=1000,
                     footprint_seq=int(r.integers(1, 1000)), lat=lat, lon=lon, alt=100.0,
                     radius=60.0, quality=1.0, mean_log_rate=-4.0, n_detections=0,
                     rate_chunks=1)  # fmt: skip
        return self.pack(s, m)

    # ---- the kinds ---------------------------------------------------------------------------
    def make(self, kind: str) -> bytes:
        """One unit of ``kind``'s traffic (a frame, or a run of bytes for ``random``)."""
        r = self.rng
        if kind == "random":
            n = int(r.integers(1, 300))
            data = bytearray(r.integers(0, 256, n, dtype=np.uint8).tobytes())
            for _ in range(int(r.integers(0, 4))):  # false starts
                data[int(r.integers(0, len(data)))] = 0xFD if r.random() < 0.7 else 0xFE
            return bytes(data)
        if kind == "bitflip":
            frame = bytearray(self.usual())
            for _ in range(int(r.integers(1, 9))):
                k = int(r.integers(0, len(frame) * 8))
                frame[k // 8] ^= 1 << (k % 8)
            return bytes(frame)
        if kind == "truncated":
            whole = self.usual()
            return whole[: int(r.integers(1, len(whole)))]
        if kind == "nonfinite":
            return self._nonfinite()
        if kind == "absurd":
            return self._absurd()
        if kind == "payload":
            return self._payload()
        if kind == "clash":
            return self.usual(int(r.choice(self.others)))
        if kind == "flood":
            return self.usual(self.stranger)
        raise ValidationError(f"unknown hostile traffic kind {kind!r}; one of {', '.join(KINDS)}")

    def _bad_float(self) -> float:
        return float(self.rng.choice([_NAN, _INF, -_INF]))

    def _nonfinite(self) -> bytes:
        r = self.rng
        f = self._bad_float
        lat, lon = self._latlon_e7()
        choice = int(r.integers(0, 6))
        if choice == 0:
            m = _msg("ATTITUDE", time_boot_ms=1000, roll=f(), pitch=f(), yaw=f(), rollspeed=f())
        elif choice == 1:
            m = _msg("VFR_HUD", airspeed=f(), groundspeed=f(), alt=f(), climb=f(), heading=90)
        elif choice == 2:
            m = _msg("HOME_POSITION", latitude=lat, longitude=lon, altitude=0, x=f(), y=f(),
                     z=f(), q=[f(), f(), f(), f()])  # fmt: skip
        elif choice == 3:
            m = _msg("OUTRIDER_FOOTPRINT", time_boot_ms=1000,
                     footprint_seq=int(r.integers(1, 9999)), lat=lat, lon=lon, alt=f(),
                     radius=f(), quality=f(), mean_log_rate=f(), n_detections=0,
                     rate_chunks=0)  # fmt: skip
        elif choice == 4:
            m = _msg("OUTRIDER_THREAT_DETECTION", time_boot_ms=1000,
                     detection_seq=int(r.integers(1, 9999)), threat_id=int(r.integers(0, 50)),
                     lat=lat, lon=lon, radius=f(), multiplier=f(), confidence=f())  # fmt: skip
        else:
            m = _msg("NAV_CONTROLLER_OUTPUT", nav_roll=f(), nav_pitch=f(), alt_error=f(),
                     aspd_error=f(), xtrack_error=f(), wp_dist=100)  # fmt: skip
        return self.pack(self.victim, m)

    def _absurd(self) -> bytes:
        r = self.rng
        gcs, big = 255, 2**31 - 1
        choice = int(r.integers(0, 9))
        if choice == 0:
            m = _msg("GLOBAL_POSITION_INT", time_boot_ms=int(r.integers(0, 2**32)),
                     lat=int(r.choice([big, -big, 1_800_000_000])),
                     lon=int(r.choice([big, -big])), alt=big, relative_alt=-big, vx=32767,
                     hdg=65535)  # fmt: skip
        elif choice == 1:
            lat, lon = self._latlon_e7()
            m = _msg("GLOBAL_POSITION_INT", time_boot_ms=1000, lat=lat, lon=lon,
                     alt=2_000_000_000, relative_alt=2_000_000_000)  # fmt: skip
        elif choice == 2:
            m = _msg("MISSION_COUNT", target_system=gcs, target_component=190,
                     count=int(r.choice([65535, 65534, 0])),
                     mission_type=int(r.choice([0, 1, 2, 255])))  # fmt: skip
        elif choice == 3:
            m = _msg("MISSION_REQUEST_INT", target_system=gcs, target_component=190,
                     seq=int(r.choice([65535, 40000, int(r.integers(0, 65536))])),
                     mission_type=int(r.choice([0, 255])))  # fmt: skip
        elif choice == 4:
            m = _msg("MISSION_ACK", target_system=gcs, target_component=190,
                     type=int(r.integers(0, 256)),
                     mission_type=int(r.choice([0, 255])))  # fmt: skip
        elif choice == 5:
            m = _msg("COMMAND_ACK", command=int(r.integers(0, 65536)),
                     result=int(r.integers(0, 256)), target_system=gcs,
                     target_component=190)  # fmt: skip
        elif choice == 6:
            m = _msg("HEARTBEAT", type=int(r.integers(0, 256)), autopilot=int(r.integers(0, 256)),
                     base_mode=int(r.integers(0, 256)), custom_mode=int(r.integers(0, 2**32)),
                     system_status=int(r.integers(0, 256)), mavlink_version=3)  # fmt: skip
        elif choice == 7:
            m = _msg("STATUSTEXT", severity=int(r.integers(0, 256)),
                     text=r.integers(0, 256, 50, dtype=np.uint8).tobytes())  # fmt: skip
        else:
            m = _msg("MISSION_ITEM_INT", target_system=gcs, target_component=190,
                     seq=int(r.integers(0, 65536)), frame=int(r.integers(0, 256)),
                     command=int(r.integers(0, 65536)), x=big, y=-big, z=_NAN)  # fmt: skip
        return self.pack(self.victim, m)

    def _payload(self) -> bytes:
        r = self.rng
        lat, lon = self._latlon_e7()
        choice = int(r.integers(0, 5))
        seq = int(r.integers(1, 2**32))
        if choice == 0:  # a footprint, radius absurd
            m = _msg("OUTRIDER_FOOTPRINT", time_boot_ms=1000, footprint_seq=seq, lat=lat, lon=lon,
                     alt=100.0, radius=float(r.choice([-50.0, 0.0, 1e9, 1e-30])),
                     quality=float(r.choice([-1.0, 2.0, 1.0])),
                     mean_log_rate=float(r.normal(0, 1e6)), n_detections=255,
                     rate_chunks=255)  # fmt: skip
        elif choice == 1:  # rates for a window outside any grid
            vals = r.integers(-32768, 32768, 112).tolist()
            m = _msg("OUTRIDER_FOOTPRINT_RATES", footprint_seq=seq,
                     row0=int(r.choice([65535, 60000, int(r.integers(0, 65536))])),
                     col0=int(r.choice([65535, int(r.integers(0, 65536))])),
                     rows=int(r.integers(0, 256)), cols=int(r.integers(0, 256)),
                     first=int(r.integers(0, 65536)), count=int(r.integers(0, 256)),
                     chunk=int(r.integers(0, 256)), values=vals)  # fmt: skip
        elif choice == 2:  # rates saturated (int16 thousandths: -32.768 .. 32.767 log-rate)
            m = _msg("OUTRIDER_FOOTPRINT_RATES", footprint_seq=seq, row0=10, col0=10, rows=11,
                     cols=11, first=0, count=112, chunk=0,
                     values=[int(r.choice([32767, -32768]))] * 112)  # fmt: skip
        elif choice == 3:  # detections out of range
            m = _msg("OUTRIDER_THREAT_DETECTION", time_boot_ms=1000, detection_seq=seq,
                     threat_id=int(r.integers(0, 2**32)), lat=lat, lon=lon,
                     radius=float(r.choice([-10.0, 0.0, 1e12])),
                     multiplier=float(r.choice([0.5, -3.0, 1e30])),
                     confidence=float(r.choice([-0.5, 1.5, 1e9])))  # fmt: skip
        else:  # a well-formed footprint far off the map, with its rates
            m = _msg("OUTRIDER_FOOTPRINT", time_boot_ms=1000, footprint_seq=seq,
                     lat=int(r.choice([-890_000_000, 890_000_000])),
                     lon=int(r.integers(-1_800_000_000, 1_800_000_000)), alt=100.0,
                     radius=60.0, quality=1.0, mean_log_rate=-4.0, n_detections=0,
                     rate_chunks=1)  # fmt: skip
        return self.pack(self.victim, m)


@dataclass(frozen=True)
class Phase:
    """``rate`` units of ``kind`` per second, for ``seconds`` (wall time)."""

    kind: str
    rate: float
    seconds: float

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValidationError(
                f"unknown hostile traffic kind {self.kind!r}; one of {', '.join(KINDS)}"
            )
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValidationError(f"phase {self.kind}: rate must be > 0, got {self.rate}")
        if not (math.isfinite(self.seconds) and self.seconds > 0):
            raise ValidationError(f"phase {self.kind}: seconds must be > 0, got {self.seconds}")


def parse_phases(text: str) -> list[Phase]:
    """``KIND:RATE:SECONDS,...`` (``flood:10000:20,payload:500:20``)."""
    out = []
    for part in text.split(","):
        bits = part.strip().split(":")
        if len(bits) != 3:
            raise ValidationError(f"phase {part!r}: expected KIND:RATE:SECONDS")
        try:
            out.append(Phase(bits[0], float(bits[1]), float(bits[2])))
        except ValueError:
            raise ValidationError(f"phase {part!r}: RATE and SECONDS must be numbers") from None
    return out


class HostileProxy:
    """A TCP man in the middle adding hostile traffic to a vehicle's link (module docstring).

    Listens on ``listen`` (host, port; port 0 picks one, :attr:`port`), and for each GCS that
    connects opens ``upstream`` (the vehicle). After ``start_after_s`` of forwarding, plays
    ``phases`` in order (then forwards only). ``counts`` holds, per kind, the units and bytes
    sent, and ``phase_stats`` each phase's achieved rate. Stop with :meth:`close`. Each
    phase's traffic is made up front (``pool_size`` distinct units at most, played in turn).
    """

    def __init__(
        self,
        upstream: tuple[str, int],
        phases: Sequence[Phase],
        *,
        listen: tuple[str, int] = ("127.0.0.1", 0),
        frames: HostileFrames | None = None,
        start_after_s: float = 0.0,
        on_phase: Callable[[Phase | None], None] | None = None,
        pool_size: int = 20_000,
    ) -> None:
        self.upstream = upstream
        self.phases = list(phases)
        self.frames = frames or HostileFrames()
        self.start_after_s = float(start_after_s)
        self.on_phase = on_phase
        self.counts: Counter[str] = Counter()
        self.phase_stats: list[dict[str, Any]] = []
        self.forwarded = Counter[str]()
        self._wall = WallClock()
        # each phase's units made before it starts (up to pool_size distinct ones, played in
        # turn), so the rate is the link's, not the generator's
        self._pools = [
            [
                self.frames.make(ph.kind)
                for _ in range(max(1, min(pool_size, int(ph.rate * ph.seconds))))
            ]
            for ph in self.phases
        ]
        self._injected: list[bytes] = []
        self._inject_lock = threading.Lock()
        self._stop = threading.Event()
        self.done = threading.Event()  # every phase played
        self._srv = socket.create_server(listen)
        self.port = int(self._srv.getsockname()[1])
        self._thread = threading.Thread(target=self._serve, name="hostile-proxy", daemon=True)
        self._thread.start()

    def inject(self, data: bytes) -> None:
        """Send ``data`` toward the GCS now (between the vehicle's frames), beside the phases."""
        with self._inject_lock:
            self._injected.append(bytes(data))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)
        self._srv.close()

    def __enter__(self) -> HostileProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # one GCS at a time: a reconnecting GCS gets a new upstream connection
    def _serve(self) -> None:
        self._srv.settimeout(0.2)
        while not self._stop.is_set():
            try:
                gcs, _ = self._srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                veh = socket.create_connection(self.upstream, timeout=5.0)
            except OSError as exc:
                log.error("hostile proxy: cannot reach the vehicle at %s: %s", self.upstream, exc)
                gcs.close()
                continue
            try:
                self._relay(gcs, veh)
            finally:
                gcs.close()
                veh.close()

    def _relay(self, gcs: socket.socket, veh: socket.socket) -> None:
        for s in (gcs, veh):
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        from_veh = bytearray()
        to_gcs = bytearray()  # what waits for the GCS's socket (never more than 4 MB)
        to_veh = bytearray()
        t0 = self._wall.now()
        plan = iter(zip(self.phases, self._pools, strict=True))
        phase: Phase | None = None
        pool: list[bytes] = []
        phase_t0 = 0.0
        sent_in_phase = 0
        started = False
        while not self._stop.is_set():
            now = self._wall.now()
            if not started and now - t0 >= self.start_after_s:
                started = True
                phase, pool = next(plan, (None, []))
                phase_t0, sent_in_phase = now, 0
                self._announce(phase)
            if phase is not None and now - phase_t0 >= phase.seconds:
                self._phase_done(phase, sent_in_phase, now - phase_t0)
                phase, pool = next(plan, (None, []))
                phase_t0, sent_in_phase = now, 0
                self._announce(phase)
            want_w = [gcs] if to_gcs else []
            if to_veh:
                want_w.append(veh)
            r, _w, _ = select.select([gcs, veh], want_w, [], 0.002)
            try:
                if veh in r:
                    data = veh.recv(65536)
                    if not data:
                        return
                    from_veh += data
                    for f in split_frames(from_veh):
                        to_gcs += f
                        self.forwarded["to_gcs"] += 1
                if gcs in r:
                    data = gcs.recv(65536)
                    if not data:
                        return
                    to_veh += data
                    self.forwarded["to_vehicle_bytes"] += len(data)
                if phase is not None and len(to_gcs) < (4 << 20):
                    due = int(phase.rate * (now - phase_t0)) - sent_in_phase
                    for _ in range(max(0, min(due, 20_000))):
                        unit = pool[sent_in_phase % len(pool)]
                        to_gcs += unit
                        self.counts[phase.kind] += 1
                        self.counts[f"{phase.kind}_bytes"] += len(unit)
                        sent_in_phase += 1
                if self._injected:
                    with self._inject_lock:
                        extra, self._injected = self._injected, []
                    for unit in extra:
                        to_gcs += unit
                        self.counts["injected"] += 1
                if to_gcs:
                    try:
                        n = gcs.send(to_gcs)
                        del to_gcs[:n]
                    except BlockingIOError:
                        pass
                if to_veh:
                    try:
                        n = veh.send(to_veh)
                        del to_veh[:n]
                    except BlockingIOError:
                        pass
            except (ConnectionError, OSError):
                return

    def _announce(self, phase: Phase | None) -> None:
        if phase is None:
            self.done.set()
        if self.on_phase is not None:
            self.on_phase(phase)

    def _phase_done(self, phase: Phase, sent: int, seconds: float) -> None:
        self.phase_stats.append(
            {
                "kind": phase.kind,
                "rate_asked": phase.rate,
                "units": sent,
                "seconds": round(seconds, 3),
                "rate_sent": round(sent / seconds, 1) if seconds > 0 else 0.0,
            }
        )
