"""Mission files (TOML): the world and the vehicles of a mission, validated.

Schema (version 1: the keys ``outrider sim`` needs; later issues add tables -- a table this
loader does not know is left alone, an unknown key inside a known table is an error)::

    [world]
    seed = 0                 # procedural world seed (planners.worldgen), >= 0; default 0
    size_m = 5000.0          # side of the square procedural world [m], 500..50000; default 5000

    [truth]
    seed = 0                 # ground-truth draw (threat zones, exposure field), >= 0; default 0

    [sim]                    # defaults for `outrider sim` (its options override them)
    speedup = 1.0            # simulated seconds per wall second, > 0; default 1
    rate_hz = 50.0           # simulation ticks per simulated second, 10..1000; default 50

    [[vehicles]]             # one table per vehicle; vehicle 0 is the UGV by convention
    name = "ugv"             # label; default "vehicle<i>"
    type = "ugv"             # ugv | fixed_wing | multicopter (required)
    autopilot = "ardupilot"  # ardupilot | px4; default ardupilot
    sysid = 1                # MAVLink system id 1..255, unique; default i + 1
    endpoint = "tcp:127.0.0.1:5760"   # default tcp:127.0.0.1:<5760 + 10 i> (ArduPilot SITL)
    home = [49.52, 11.24]    # [lat, lon] in degrees; default: placed by the simulator
    home_alt_m = 300.0       # home altitude above mean sea level [m]; default 300
    payload = true           # carries the sensor payload; default: UAVs yes, the UGV no

Endpoints are written from the VEHICLE's side, as ArduPilot SITL's are: ``tcp:HOST:PORT`` --
the vehicle listens and a GCS connects to the same address; ``udpout:HOST:PORT`` -- the
vehicle sends to a GCS listening there; ``udpin:HOST:PORT`` -- the vehicle listens on UDP.
:func:`gcs_endpoint` turns one into the GCS's spelling (mavutil / MAVProxy). Port 0 asks for
an ephemeral port (tests).

Errors (:class:`MissionFileError`, a ``ValidationError``) name the file, the key and the
problem, e.g. ``missions/x.toml: vehicles[2].sysid: 300 is not in 1..255``.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from planners.errors import ValidationError

__all__ = [
    "MissionFile",
    "MissionFileError",
    "VehicleEntry",
    "gcs_endpoint",
    "load_mission",
    "parse_mission",
]

TYPES = ("ugv", "fixed_wing", "multicopter")
AUTOPILOTS = ("ardupilot", "px4")
_ENDPOINT = re.compile(r"^(tcp|tcpin|udpin|udpout|udp):([A-Za-z0-9_.\-]*):(\d{1,5})$")
_KNOWN = {
    "world": {"seed", "size_m"},
    "truth": {"seed"},
    "sim": {"speedup", "rate_hz"},
}
_VEHICLE_KEYS = {"name", "type", "autopilot", "sysid", "endpoint", "home", "home_alt_m", "payload"}


class MissionFileError(ValidationError):
    """A mission file that cannot be used; the message names file, key and problem."""


@dataclass(frozen=True)
class VehicleEntry:
    name: str
    type: str
    autopilot: str
    sysid: int
    endpoint: str
    home: tuple[float, float] | None
    home_alt_m: float
    payload: bool | None


@dataclass(frozen=True)
class MissionFile:
    source: str
    world_seed: int
    world_size_m: float
    truth_seed: int
    speedup: float
    rate_hz: float
    vehicles: tuple[VehicleEntry, ...]


def gcs_endpoint(vehicle_endpoint: str) -> str:
    """How a GCS reaches a vehicle endpoint (mavutil spelling): ``tcp:`` stays ``tcp:``,
    ``udpout:`` becomes ``udpin:`` and ``udpin:`` becomes ``udpout:``."""
    kind, rest = vehicle_endpoint.split(":", 1)
    return {"udpout": "udpin", "udpin": "udpout", "udp": "udpout", "tcpin": "tcp"}.get(
        kind, kind
    ) + f":{rest}"


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, problem: str) -> MissionFileError:
        return MissionFileError(f"{self.source}: {key}: {problem}")

    def integer(
        self, table: dict[str, Any], key: str, where: str, default: int, lo: int, hi: int
    ) -> int:
        v = table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(f"{where}{key}", f"must be an integer, got {v!r}")
        if not lo <= v <= hi:
            raise self.fail(f"{where}{key}", f"{v} is not in {lo}..{hi}")
        return v

    def number(
        self, table: dict[str, Any], key: str, where: str, default: float, lo: float, hi: float
    ) -> float:
        v = table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(f"{where}{key}", f"must be a number, got {v!r}")
        v = float(v)
        if not (math.isfinite(v) and lo <= v <= hi):
            raise self.fail(f"{where}{key}", f"{v:g} is not in {lo:g}..{hi:g}")
        return v

    def choice(
        self,
        table: dict[str, Any],
        key: str,
        where: str,
        default: str | None,
        options: tuple[str, ...],
    ) -> str:
        v = table.get(key, default)
        if v is None:
            raise self.fail(f"{where}{key}", f"is required (one of {', '.join(options)})")
        if v not in options:
            raise self.fail(f"{where}{key}", f"must be one of {', '.join(options)}, got {v!r}")
        return str(v)

    def table(self, data: dict[str, Any], name: str) -> dict[str, Any]:
        t = data.get(name, {})
        if not isinstance(t, dict):
            raise self.fail(name, "must be a table")
        unknown = sorted(set(t) - _KNOWN[name])
        if unknown:
            raise self.fail(
                f"{name}.{unknown[0]}", f"unknown key (known: {', '.join(sorted(_KNOWN[name]))})"
            )
        return t


def parse_mission(data: dict[str, Any], *, source: str = "<mission>") -> MissionFile:
    """Validate the parsed TOML of a mission file (see the module docstring)."""
    r = _Reader(source)
    world = r.table(data, "world")
    truth = r.table(data, "truth")
    sim = r.table(data, "sim")
    raw = data.get("vehicles")
    if raw is None:
        raise r.fail("vehicles", "is required: at least one [[vehicles]] table")
    if not isinstance(raw, list) or not raw or not all(isinstance(v, dict) for v in raw):
        raise r.fail("vehicles", "must be one or more [[vehicles]] tables")
    vehicles: list[VehicleEntry] = []
    for i, v in enumerate(raw):
        where = f"vehicles[{i}]."
        unknown = sorted(set(v) - _VEHICLE_KEYS)
        if unknown:
            raise r.fail(
                f"{where}{unknown[0]}", f"unknown key (known: {', '.join(sorted(_VEHICLE_KEYS))})"
            )
        name = v.get("name", f"vehicle{i}")
        if not isinstance(name, str) or not name:
            raise r.fail(f"{where}name", f"must be a non-empty string, got {name!r}")
        endpoint = v.get("endpoint", f"tcp:127.0.0.1:{5760 + 10 * i}")
        m = _ENDPOINT.match(endpoint) if isinstance(endpoint, str) else None
        if m is None:
            raise r.fail(
                f"{where}endpoint",
                f"expected tcp:HOST:PORT, udpout:HOST:PORT or udpin:HOST:PORT, got {endpoint!r}",
            )
        if int(m[3]) > 65535:
            raise r.fail(f"{where}endpoint", f"port {m[3]} is not in 0..65535")
        if m[1] == "udpout" and int(m[3]) == 0:
            raise r.fail(f"{where}endpoint", "udpout needs the GCS's port, not 0")
        home = v.get("home")
        if home is not None:
            ok = (
                isinstance(home, list)
                and len(home) == 2
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in home)
            )
            if not ok:
                raise r.fail(f"{where}home", f"must be [lat, lon] in degrees, got {home!r}")
            lat, lon = float(home[0]), float(home[1])
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise r.fail(f"{where}home", f"[{lat:g}, {lon:g}] is not a valid lat, lon")
            home = (lat, lon)
        payload = v.get("payload")
        if payload is not None and not isinstance(payload, bool):
            raise r.fail(f"{where}payload", f"must be true or false, got {payload!r}")
        vehicles.append(
            VehicleEntry(
                name=name,
                type=r.choice(v, "type", where, None, TYPES),
                autopilot=r.choice(v, "autopilot", where, "ardupilot", AUTOPILOTS),
                sysid=r.integer(v, "sysid", where, i + 1, 1, 255),
                endpoint=endpoint,
                home=home,
                home_alt_m=r.number(v, "home_alt_m", where, 300.0, -500.0, 9000.0),
                payload=payload,
            )
        )
    seen: dict[int, int] = {}
    for i, ve in enumerate(vehicles):
        if ve.sysid in seen:
            raise r.fail(f"vehicles[{i}].sysid", f"{ve.sysid} is also vehicles[{seen[ve.sysid]}]'s")
        seen[ve.sysid] = i
    bound: dict[str, int] = {}
    for i, ve in enumerate(vehicles):
        if ve.endpoint.endswith(":0"):
            continue
        if ve.endpoint in bound and not ve.endpoint.startswith("udpout:"):
            raise r.fail(
                f"vehicles[{i}].endpoint", f"{ve.endpoint} is also vehicles[{bound[ve.endpoint]}]'s"
            )
        bound[ve.endpoint] = i
    return MissionFile(
        source=source,
        world_seed=r.integer(world, "seed", "world.", 0, 0, 2**32 - 1),
        world_size_m=r.number(world, "size_m", "world.", 5000.0, 500.0, 50000.0),
        truth_seed=r.integer(truth, "seed", "truth.", 0, 0, 2**32 - 1),
        speedup=r.number(sim, "speedup", "sim.", 1.0, 1e-3, 1e4),
        rate_hz=r.number(sim, "rate_hz", "sim.", 50.0, 10.0, 1000.0),
        vehicles=tuple(vehicles),
    )


def load_mission(path: str | Path) -> MissionFile:
    """Read and validate a mission file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionFileError(f"{p}: mission file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{p}: cannot read mission file ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionFileError(f"{p}: not valid TOML ({exc})") from None
    return parse_mission(data, source=str(p))
