"""Mission files (TOML): the world, the UGV's task, the planners and the vehicles, validated.

Schema version 2 (docs/missions.md has examples). Every table and key is optional except
``[[vehicles]]``. Every v1 key keeps its meaning; v1 also left tables it did not know alone,
which v2 does only for ``version = 1`` files::

    version = 2              # optional; 1 or 2 (1: tables v1 did not know are left alone)

    [world]                  # ONE source: procedural (the default) | OSM file | download
    seed = 0                 # procedural world seed (planners.worldgen), >= 0; default 0
    size_m = 5000.0          # side of the square procedural world [m]; default 5000 (the
                             # generator needs >= 1000 m and 64..4096 cells a side)
    road_mapping = 2         # procedural world: 2 (default, PARAMETERS.md "Road mapping"):
                             # only main roads and village streets are road, tracks and
                             # paths keep their land's class; 1: tracks are road too (the
                             # worlds of before that mapping)
    # osm = "extract.osm.pbf"   # an OpenStreetMap file (.osm, .osm.gz/.bz2, .osm.pbf); relative
    #                           # paths resolve against this file's folder, ~ is expanded
    # bbox = [47.18, 9.50, 47.23, 9.57]  # [south, west, north, east] deg: crops the osm file;
    #                           # alone: that area is downloaded from OpenStreetMap (network)
    # place = "Vaduz, Liechtenstein"     # downloaded: the geocoded place's area (network)
    cell_size_m = 10.0       # grid cell edge delta [m], 1..1000; default 10

    [truth]
    seed = 0                 # ground-truth draw (threat zones, exposure field), >= 0; default 0

    [sim]                    # defaults for `outrider sim` (its options override them)
    speedup = 1.0            # simulated seconds per wall second, > 0; default 1
    rate_hz = 50.0           # simulation ticks per simulated second, 10..1000; default 50
    observed_rate = "base"   # what the payload's footprints report: base (the base log-rate,
                             # PARAMETERS.md) | true (threat amplification included)

    [sensor]                 # the simulated payload's sensor model (planners.sensor, sim.sensor;
                             # docs/missions.md "Sensor model"); every default is noise-free
    p_d_nadir = 1.0          # detection probability of a zone centred under the UAV, 0..1
    p_d_edge = 1.0           # ... of one at the edge of detection range (linear between), 0..1
    size_full_m = 0.0        # zones smaller than this radius are seen less (p_d x r / size); 0 off
    false_alarms_per_km2 = 0.0           # Poisson false alarms per km^2 of footprint and look
    false_alarm_radius_m = [150.0, 350.0]  # a false alarm's radius, uniform [m]
    false_alarm_multiplier = [4.0, 12.0]   # its multiplier, log-uniform (>= 1)
    sigma_obs = 0.0          # Gaussian noise on each observed log-rate (log scale)
    position_sigma_m = 0.0   # a detection's centre error, per axis [m]
    confidence_true = 1.0    # mean reported confidence of a real detection, (0, 1]
    confidence_false = 0.5   # ... of a false alarm, (0, 1]
    confidence_concentration = 20.0  # a + b of the Beta the confidences are drawn from
    seed = 0                 # the sensors' random streams (one per vehicle, by system id)

    [ugv]                    # the UGV's task; default: road cells near the world's SW and NE
    start = [49.50, 11.25]   # [lat, lon] deg, snapped to the nearest passable cell (<= 200 m)
    goal = [49.53, 11.29]    # [lat, lon] deg, likewise; the UGV vehicle's default home is start

    [planner]                # the GCS's controller (gcs.controller.ControllerConfig)
    method = "exposure"      # exposure | semantic | static (oracle is for experiments only)
    reward = "gated"         # gated | weighted_entropy | additive | multiplicative
    regime = "soft"          # none | sampling_bias | soft | hard
    seed = 0                 # seeds the UAV planners, >= 0
    planning_period_s = 5.0  # each UAV replans this often [s mission time]
    uav_alt_m = 120.0        # commanded UAV altitude above home [m]
    semantic_threat_cost = 20.0   # method "semantic" only: risk inside detected threats
    replan_belief_change = 0.1    # method "exposure": also replan when the belief exposure of
                                  # the route ahead moved by more than this fraction; 0: off
    max_plans_per_step = 0   # at most this many UAVs plan in one controller step; 0: all that
                             # are due (big teams: spreads the plans, keeps each step short)
    route_in_background = false   # compute UGV route changes beside the step, applied at the
                             # next step (big worlds: keeps the step short); false: in the step
    plans_in_background = false   # the same for the UAV plans: grown beside the step, sent at
                             # the next (big teams on big worlds); false: in the step
    belief_model = "paper"   # paper (the paper's belief) | bayes (the measurement-likelihood
                             # belief, planners.bayes: weighs looks with the [sensor] model)

    [planner.belief]         # any field of planners.belief.BeliefParams (kappa_sigma, ...)
    [planner.bayes]          # any field of planners.bayes.BayesParams (expected_zones, p_drop...)
    [planner.ugv]            # any field of planners.ugv.UgvParams (beta_s, v_max_m_s, ...)
    [planner.ipp]            # any field of planners.ipp.IppParams (budget_m, ...)
    [planner.coordination]   # any field of planners.coordination.CoordinationParams (t_ta_s...)
    # reward may be a table instead of a name: [planner.reward] kind = "gated", w_p = 1.0, ...
    # (any field of planners.reward.RewardParams); regime may also be set as
    # [planner.coordination] regime = "soft" -- not both ways at once.

    [terrain.forest]         # per-class overrides of Table I (planners.terrain.TerrainTable):
    speed_fraction = 0.2     # delta_mu, sigma, speed_fraction; shared by GCS and simulator

    [link]
    signing_key_file = "keys/fleet.key"   # MAVLink 2 signing key of every vehicle (one line
                                          # of 64 hex digits); relative to this file

    [[vehicles]]             # one table per vehicle; for the GCS exactly one is the UGV
    name = "ugv"             # label; default "vehicle<i>"
    type = "ugv"             # ugv | fixed_wing | multicopter (required)
    autopilot = "ardupilot"  # ardupilot | px4; default ardupilot
    sysid = 1                # MAVLink system id 1..255, unique; default i + 1
    endpoint = "tcp:127.0.0.1:5760"   # default tcp:127.0.0.1:<5760 + 10 i> (ArduPilot SITL)
    home = [49.52, 11.24]    # [lat, lon] in degrees; default: placed by the simulator (the UGV
                             # on the UGV's start, UAV i 60 m east of it per index)
    home_alt_m = 300.0       # home altitude above mean sea level [m]; default 300
    payload = true           # carries the sensor payload; default: UAVs yes, the UGV no
    signing_key_file = "keys/ugv.key"     # this vehicle's key (overrides [link]'s)

Unknown tables and unknown keys are errors, so a typo never passes silently (v1 ignored
unknown tables; a misspelt ``[planer]`` then silently ran the defaults). Tables whose name
starts with ``x_`` or ``x-`` are the exception, for forward compatibility: they are left alone
(kept in :attr:`MissionFile.extensions`) so that other tools, or a later Outrider's tables
tried out early, can keep their settings in the same file.

Endpoints are written from the VEHICLE's side, as ArduPilot SITL's are: ``tcp:HOST:PORT`` --
the vehicle listens and a GCS connects to the same address; ``udpout:HOST:PORT`` -- the
vehicle sends to a GCS listening there; ``udpin:HOST:PORT`` -- the vehicle listens on UDP.
:func:`gcs_endpoint` turns one into the GCS's spelling (mavutil / MAVProxy). Port 0 asks for
an ephemeral port (tests).

Errors (:class:`MissionFileError`, a ``ValidationError``) name the file, the key and the
problem, e.g. ``missions/x.toml: vehicles[2].sysid: 300 is not in 1..255``. Loading checks
what it can without building the world (files exist, keys hold 32 bytes); the world's own
checks (start/goal snapping, the OSM file's content) come from :func:`gcs.worlds.mission_world`
with the same kind of message, before anything starts.

The controller's view (:func:`controller_vehicles`, :func:`controller_config`): vehicle 0 is
the mission's one UGV, vehicles 1..N its UAVs (fixed_wing and multicopter) in file order.
"""

from __future__ import annotations

import enum
import logging
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from gcs.controller import ControllerConfig, Method, MissionController
from gcs.files import read_text
from gcs.wire.signing import KEY_BYTES, load_key_file
from gcs.worlds import MissionWorld, mission_world
from planners.bayes import BELIEF_MODELS, BayesParams
from planners.belief import BeliefParams
from planners.coordination import CoordinationParams
from planners.errors import OutriderError, ValidationError
from planners.ipp import IppParams
from planners.reward import RewardKind, RewardParams
from planners.sensor import SensorModel
from planners.terrain import TerrainTable
from planners.ugv import UgvParams

__all__ = [
    "SCHEMA_VERSION",
    "MissionFile",
    "MissionFileError",
    "PlannerSpec",
    "VehicleEntry",
    "WorldSpec",
    "controller_config",
    "controller_order",
    "controller_vehicles",
    "gcs_endpoint",
    "load_mission",
    "parse_mission",
    "uav_vehicles",
    "ugv_vehicle",
]

log = logging.getLogger(__name__)

SCHEMA_VERSION = 2
VERSIONS = (1, 2)
TYPES = ("ugv", "fixed_wing", "multicopter")
UAV_TYPES = ("fixed_wing", "multicopter")
AUTOPILOTS = ("ardupilot", "px4")
MISSION_METHODS = ("exposure", "semantic", "static")
_ENDPOINT = re.compile(r"^(tcp|tcpin|udpin|udpout|udp):([A-Za-z0-9_.\-]*):(\d{1,5})$")
_V1_TABLES = ("world", "truth", "sim", "vehicles")
_TABLES = ("world", "truth", "sim", "sensor", "ugv", "planner", "terrain", "link", "vehicles")
_KNOWN = {
    "world": {"seed", "size_m", "road_mapping", "osm", "bbox", "place", "cell_size_m"},
    "truth": {"seed"},
    "sim": {"speedup", "rate_hz", "observed_rate"},
    "ugv": {"start", "goal"},
    "link": {"signing_key_file"},
}
_VEHICLE_KEYS = {
    "name",
    "type",
    "autopilot",
    "sysid",
    "endpoint",
    "home",
    "home_alt_m",
    "payload",
    "signing_key_file",
}
_PLANNER_SCALARS = {
    "method",
    "reward",
    "regime",
    "seed",
    "planning_period_s",
    "uav_alt_m",
    "semantic_threat_cost",
    "replan_belief_change",
    "max_plans_per_step",
    "route_in_background",
    "plans_in_background",
    "belief_model",
}
_PLANNER_TABLES: dict[str, type] = {
    "belief": BeliefParams,
    "bayes": BayesParams,
    "ugv": UgvParams,
    "reward": RewardParams,
    "ipp": IppParams,
    "coordination": CoordinationParams,
}


class MissionFileError(ValidationError):
    """A mission file that cannot be used; the message names file, key and problem."""


@dataclass(frozen=True)
class VehicleEntry:
    """One ``[[vehicles]]`` table. ``signing_key_file`` is the effective one (the vehicle's,
    else ``[link]``'s), resolved; ``signing_key`` its 32 bytes (None: unsigned)."""

    name: str
    type: str
    autopilot: str
    sysid: int
    endpoint: str
    home: tuple[float, float] | None
    home_alt_m: float
    payload: bool | None
    signing_key_file: Path | None = None
    signing_key: bytes | None = field(default=None, repr=False)

    @property
    def is_uav(self) -> bool:
        return self.type in UAV_TYPES


@dataclass(frozen=True)
class WorldSpec:
    """Where the terrain comes from (``[world]``).

    kind : ``procedural`` (``seed``, ``size_m``, ``road_mapping``), ``osm_file`` (``osm``,
        optional ``bbox``) or ``download`` (``bbox`` or ``place``; needs the network).
    road_mapping : the procedural world's road mapping
        (:attr:`planners.worldgen.WorldGenParams.road_mapping`); OSM worlds have their own
        (:data:`planners.osm.TAG_MAPPING_VERSION`).
    """

    kind: str = "procedural"
    seed: int = 0
    size_m: float = 5000.0
    cell_size_m: float = 10.0
    osm: Path | None = None
    bbox: tuple[float, float, float, float] | None = None
    place: str | None = None
    road_mapping: int = 2

    def describe(self) -> str:
        if self.kind == "procedural":
            mapping = "" if self.road_mapping == 2 else f" road_mapping={self.road_mapping}"
            return f"procedural world seed={self.seed} size={self.size_m:g} m{mapping}"
        crop = "" if self.bbox is None else " bbox=" + ",".join(f"{v:g}" for v in self.bbox)
        if self.kind == "osm_file":
            return f"OpenStreetMap file {self.osm}{crop}"
        if self.place is not None:
            return f"OpenStreetMap download place={self.place!r}"
        return f"OpenStreetMap download{crop}"


@dataclass(frozen=True)
class PlannerSpec:
    """``[planner]``: what :func:`controller_config` puts into the controller's config."""

    method: Method = Method.EXPOSURE
    seed: int = 0
    planning_period_s: float = 5.0
    uav_alt_m: float = 120.0
    semantic_threat_cost: float = 20.0
    replan_belief_change: float = 0.10
    max_plans_per_step: int = 0
    route_in_background: bool = False
    plans_in_background: bool = False
    belief_model: str = "paper"
    belief: BeliefParams = field(default_factory=BeliefParams)
    bayes: BayesParams = field(default_factory=BayesParams)
    ugv: UgvParams = field(default_factory=UgvParams)
    reward: RewardParams = field(default_factory=RewardParams)
    ipp: IppParams = field(default_factory=IppParams)
    coordination: CoordinationParams = field(default_factory=CoordinationParams)


@dataclass(frozen=True)
class MissionFile:
    """A validated mission file. ``world_seed``/``world_size_m`` are the procedural world's
    (v1 fields; ``world`` says which source is used)."""

    source: str
    world_seed: int
    world_size_m: float
    truth_seed: int
    speedup: float
    rate_hz: float
    vehicles: tuple[VehicleEntry, ...]
    observed_rate: str = "base"
    version: int = SCHEMA_VERSION
    world: WorldSpec = field(default_factory=WorldSpec)
    ugv_start: tuple[float, float] | None = None
    ugv_goal: tuple[float, float] | None = None
    planner: PlannerSpec = field(default_factory=PlannerSpec)
    terrain_table: TerrainTable = field(default_factory=TerrainTable, compare=False)
    extensions: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)
    sensor: SensorModel = field(default_factory=SensorModel)  # the simulated payload's

    def fail(self, key: str, problem: str) -> MissionFileError:
        """An error about ``key`` of this file (for checks made after loading)."""
        return MissionFileError(f"{self.source}: {key}: {problem}")


def gcs_endpoint(vehicle_endpoint: str) -> str:
    """How a GCS reaches a vehicle endpoint (mavutil spelling): ``tcp:`` stays ``tcp:``,
    ``udpout:`` becomes ``udpin:`` and ``udpin:`` becomes ``udpout:``."""
    kind, rest = vehicle_endpoint.split(":", 1)
    return {"udpout": "udpin", "udpin": "udpout", "udp": "udpout", "tcpin": "tcp"}.get(
        kind, kind
    ) + f":{rest}"


# ---- the controller's view ---------------------------------------------------------------


def ugv_vehicle(m: MissionFile) -> VehicleEntry:
    """The mission's one UGV (an error naming ``vehicles`` when there are none or several)."""
    ugvs = [i for i, v in enumerate(m.vehicles) if v.type == "ugv"]
    if len(ugvs) != 1:
        where = ", ".join(f"vehicles[{i}]" for i in ugvs) or "none"
        raise m.fail(
            "vehicles", f"a GCS mission needs exactly one ugv, found {len(ugvs)} ({where})"
        )
    return m.vehicles[ugvs[0]]


def uav_vehicles(m: MissionFile) -> tuple[VehicleEntry, ...]:
    """The UAVs (fixed_wing, multicopter) in file order: the controller's vehicles 1..N."""
    return tuple(v for v in m.vehicles if v.is_uav)


def controller_order(m: MissionFile) -> tuple[int, ...]:
    """File indices of the controller's vehicles: ``order[k]`` is controller vehicle k
    (0 the UGV, then the UAVs in file order)."""
    ugv_vehicle(m)
    ugv = next(i for i, v in enumerate(m.vehicles) if v.type == "ugv")
    return (ugv, *(i for i, v in enumerate(m.vehicles) if v.is_uav))


def controller_vehicles(m: MissionFile) -> tuple[VehicleEntry, ...]:
    """The vehicles in the controller's order (see :func:`controller_order`)."""
    return tuple(m.vehicles[i] for i in controller_order(m))


def controller_config(m: MissionFile, world: MissionWorld) -> ControllerConfig:
    """The controller's configuration: the UGV task of ``world`` (:func:`gcs.worlds.mission_world`
    of the same file), N = the mission's UAVs, method, seeds and parameters from ``[planner]``
    and the terrain table from ``[terrain]``."""
    ugv_vehicle(m)
    p = m.planner
    try:
        return ControllerConfig(
            start_cell=world.start_cell,
            goal_cell=world.goal_cell,
            n_uavs=len(uav_vehicles(m)),
            method=p.method,
            belief=p.belief,
            ugv=p.ugv,
            reward=p.reward,
            ipp=p.ipp,
            coordination=p.coordination,
            terrain_table=m.terrain_table,
            planning_period_s=p.planning_period_s,
            uav_alt_m=p.uav_alt_m,
            semantic_threat_cost=p.semantic_threat_cost,
            replan_belief_change=p.replan_belief_change,
            seed=p.seed,
            max_plans_per_step=p.max_plans_per_step,
            route_in_background=p.route_in_background,
            plans_in_background=p.plans_in_background,
            belief_model=p.belief_model,
            sensor=m.sensor,
            bayes=p.bayes,
        )
    except ValidationError as exc:
        raise m.fail("planner", str(exc)) from None


# ---- reading ------------------------------------------------------------------------------


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _float(v: int | float) -> float:
    """``float(v)``; an integer too large for a float is infinite (then refused as such)."""
    try:
        return float(v)
    except OverflowError:
        return math.inf if v > 0 else -math.inf


def _toml(text: str, source: str) -> dict[str, Any]:
    """The parsed TOML of a mission file's text; a :class:`MissionFileError` naming ``source``
    when it is not TOML (tomllib also raises a bare ValueError for integers of more than 4300
    digits, and RecursionError for arrays or tables nested too deeply)."""
    try:
        return tomllib.loads(text)
    except ValueError as exc:  # tomllib.TOMLDecodeError is one
        raise MissionFileError(f"{source}: not valid TOML ({exc})") from None
    except RecursionError:
        raise MissionFileError(f"{source}: not valid TOML (nested too deeply)") from None


class _Reader:
    def __init__(self, source: str, base_dir: Path, load_keys: bool = True) -> None:
        self.source = source
        self.base_dir = base_dir
        self.load_keys = load_keys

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

    def flag(self, table: dict[str, Any], key: str, where: str, default: bool) -> bool:
        v = table.get(key, default)
        if not isinstance(v, bool):
            raise self.fail(f"{where}{key}", f"must be true or false, got {v!r}")
        return v

    def number(
        self, table: dict[str, Any], key: str, where: str, default: float, lo: float, hi: float
    ) -> float:
        v = table.get(key, default)
        if not _is_number(v):
            raise self.fail(f"{where}{key}", f"must be a number, got {v!r}")
        v = _float(v)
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

    def latlon(self, v: Any, key: str) -> tuple[float, float]:
        ok = isinstance(v, list) and len(v) == 2 and all(_is_number(x) for x in v)
        if not ok:
            raise self.fail(key, f"must be [lat, lon] in degrees, got {v!r}")
        lat, lon = _float(v[0]), _float(v[1])
        if not (math.isfinite(lat) and math.isfinite(lon)):
            raise self.fail(key, f"[{lat:g}, {lon:g}] is not finite")
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise self.fail(key, f"[{lat:g}, {lon:g}] is not a valid lat, lon")
        return (lat, lon)

    def bbox(self, v: Any, key: str) -> tuple[float, float, float, float]:
        ok = isinstance(v, list) and len(v) == 4 and all(_is_number(x) for x in v)
        if not ok:
            raise self.fail(key, f"must be [south, west, north, east] in degrees, got {v!r}")
        s, w, n, e = (_float(x) for x in v)
        if not all(math.isfinite(x) for x in (s, w, n, e)):
            raise self.fail(key, f"must be finite, got {v!r}")
        if not (-90 <= s < n <= 90 and -180 <= w < e <= 180):
            raise self.fail(
                key,
                f"needs -90 <= south < north <= 90 and -180 <= west < east <= 180 "
                f"(order: south, west, north, east), got {v!r}",
            )
        return (s, w, n, e)

    def path(self, v: Any, key: str) -> Path:
        if not isinstance(v, str) or not v.strip():
            raise self.fail(key, f"must be a path (a non-empty string), got {v!r}")
        if "\0" in v:
            raise self.fail(key, f"a path cannot hold a NUL character, got {v!r}")
        p = Path(v.strip())
        try:  # RuntimeError: ~user of no user, a symlink loop (Python < 3.13)
            p = p.expanduser()
            return p if p.is_absolute() else (self.base_dir / p).resolve()
        except (OSError, RuntimeError) as exc:
            raise self.fail(key, f"{v.strip()}: cannot resolve the path ({exc})") from None

    def key_file(self, v: Any, key: str) -> tuple[Path, bytes | None]:
        p = self.path(v, key)
        if not self.load_keys:
            return p, None
        try:
            k = load_key_file(p)
        except OutriderError as exc:
            raise self.fail(key, str(exc)) from None
        if len(k) != KEY_BYTES:  # pragma: no cover  (load_key_file reads 64 hex digits)
            raise self.fail(key, f"{p}: a signing key is {KEY_BYTES} bytes, got {len(k)}")
        return p, k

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

    # ---- a frozen parameter dataclass from a table
    def like(self, default: Any, v: Any, key: str) -> Any:
        """``v`` converted to the type of the field's ``default``."""
        if isinstance(default, enum.Enum):
            if not isinstance(v, str):
                raise self.fail(key, f"must be a name (string), got {v!r}")
            try:
                return type(default).from_key(v)  # type: ignore[attr-defined]
            except ValidationError as exc:
                raise self.fail(key, str(exc)) from None
        if isinstance(default, bool):
            if not isinstance(v, bool):
                raise self.fail(key, f"must be true or false, got {v!r}")
            return v
        if isinstance(default, int):
            if isinstance(v, bool) or not isinstance(v, int):
                raise self.fail(key, f"must be an integer, got {v!r}")
            return v
        if isinstance(default, float) or default is None:  # None: an optional number
            if not _is_number(v) or not math.isfinite(_float(v)):
                raise self.fail(key, f"must be a finite number, got {v!r}")
            return float(v)
        if isinstance(default, str):
            if not isinstance(v, str):
                raise self.fail(key, f"must be a name (string), got {v!r}")
            return v
        if isinstance(default, tuple):
            if not isinstance(v, list) or len(v) != len(default):
                raise self.fail(key, f"must be a list of {len(default)} values, got {v!r}")
            return tuple(
                self.like(d, x, f"{key}[{i}]")
                for i, (d, x) in enumerate(zip(default, v, strict=True))
            )
        raise self.fail(key, "cannot be set from a mission file")  # pragma: no cover

    def params(self, cls: type, t: Any, where: str, extra: Mapping[str, Any] = {}) -> Any:
        if not isinstance(t, dict):
            raise self.fail(where, f"must be a table of {cls.__name__} fields, got {t!r}")
        default = cls()
        known = [f.name for f in fields(cls) if f.init]
        unknown = sorted(set(t) - set(known))
        if unknown:
            raise self.fail(f"{where}.{unknown[0]}", f"unknown key (known: {', '.join(known)})")
        values = {k: self.like(getattr(default, k), v, f"{where}.{k}") for k, v in t.items()}
        values.update(extra)
        try:
            return cls(**values)
        except ValidationError as exc:
            named = [k for k in values if re.search(rf"\b{re.escape(k)}\b", str(exc))]
            raise self.fail(f"{where}.{named[0]}" if named else where, str(exc)) from None


def _world(r: _Reader, w: dict[str, Any]) -> WorldSpec:
    procedural = [k for k in ("seed", "size_m", "road_mapping") if k in w]
    cell = r.number(w, "cell_size_m", "world.", 10.0, 1.0, 1000.0)
    seed = r.integer(w, "seed", "world.", 0, 0, 2**32 - 1)
    size = r.number(w, "size_m", "world.", 5000.0, 500.0, 50000.0)
    road_mapping = r.integer(w, "road_mapping", "world.", 2, 1, 2)
    rule = "a world has one source: seed/size_m/road_mapping, osm (+ bbox), bbox, or place"
    if "osm" in w and "place" in w:
        raise r.fail("world.place", f"conflicts with world.osm ({rule})")
    if "bbox" in w and "place" in w:
        raise r.fail("world.place", f"conflicts with world.bbox ({rule})")
    other = next((k for k in ("osm", "bbox", "place") if k in w), None)
    if other is not None and procedural:
        raise r.fail(f"world.{procedural[0]}", f"conflicts with world.{other} ({rule})")
    bbox = r.bbox(w["bbox"], "world.bbox") if "bbox" in w else None
    if "osm" in w:
        osm = r.path(w["osm"], "world.osm")
        try:
            what = None if osm.is_file() else "is not a file" if osm.exists() else "no such file"
        except OSError as exc:  # a name too long, a folder on the way not readable
            what = f"cannot read ({exc.strerror or exc})"
        if what is not None:
            raise r.fail("world.osm", f"{osm}: {what}")
        return WorldSpec("osm_file", seed, size, cell, osm=osm, bbox=bbox)
    if "place" in w:
        place = w["place"]
        if not isinstance(place, str) or not place.strip():
            raise r.fail("world.place", f"must be a place name (a non-empty string), got {place!r}")
        return WorldSpec("download", seed, size, cell, place=place.strip())
    if bbox is not None:
        return WorldSpec("download", seed, size, cell, bbox=bbox)
    return WorldSpec("procedural", seed, size, cell, road_mapping=road_mapping)


def _planner(r: _Reader, p: Any) -> PlannerSpec:
    if not isinstance(p, dict):
        raise r.fail("planner", "must be a table")
    known = _PLANNER_SCALARS | set(_PLANNER_TABLES)
    unknown = sorted(set(p) - known)
    if unknown:
        raise r.fail(f"planner.{unknown[0]}", f"unknown key (known: {', '.join(sorted(known))})")
    method_key = p.get("method", "exposure")
    if not isinstance(method_key, str):
        raise r.fail("planner.method", f"must be a name (string), got {method_key!r}")
    try:
        method = Method.from_key(method_key)
    except ValidationError:
        method = None
    if method is Method.ORACLE:
        raise r.fail(
            "planner.method",
            "oracle is for experiments only (it plans on the true exposure field); "
            f"use one of {', '.join(MISSION_METHODS)}",
        )
    if method is None:
        raise r.fail(
            "planner.method", f"must be one of {', '.join(MISSION_METHODS)}, got {method_key!r}"
        )
    tables: dict[str, Any] = {}
    for name, cls in _PLANNER_TABLES.items():
        t = p.get(name, {})
        if name == "reward" and not isinstance(t, dict):
            tables[name] = RewardParams(kind=r.like(RewardKind.GATED, t, "planner.reward"))
            continue
        tables[name] = r.params(cls, t, f"planner.{name}")
    if "regime" in p:
        regime = r.like(CoordinationParams().regime, p["regime"], "planner.regime")
        inner = p.get("coordination", {})
        if (
            isinstance(inner, dict)
            and "regime" in inner
            and tables["coordination"].regime != regime
        ):
            raise r.fail("planner.regime", "conflicts with planner.coordination.regime")
        tables["coordination"] = r.params(
            CoordinationParams, inner, "planner.coordination", {"regime": regime}
        )
    belief_model = p.get("belief_model", "paper")
    if belief_model not in BELIEF_MODELS:
        raise r.fail(
            "planner.belief_model",
            f"must be one of {', '.join(BELIEF_MODELS)}, got {belief_model!r}",
        )
    return PlannerSpec(
        method=method,
        belief_model=belief_model,
        seed=r.integer(p, "seed", "planner.", 0, 0, 2**63 - 1),
        planning_period_s=r.number(p, "planning_period_s", "planner.", 5.0, 0.1, 3600.0),
        uav_alt_m=r.number(p, "uav_alt_m", "planner.", 120.0, 1.0, 10000.0),
        semantic_threat_cost=r.number(p, "semantic_threat_cost", "planner.", 20.0, 1e-6, 1e9),
        replan_belief_change=r.number(p, "replan_belief_change", "planner.", 0.10, 0.0, 100.0),
        max_plans_per_step=r.integer(p, "max_plans_per_step", "planner.", 0, 0, 10000),
        route_in_background=r.flag(p, "route_in_background", "planner.", False),
        plans_in_background=r.flag(p, "plans_in_background", "planner.", False),
        **tables,
    )


def _terrain(r: _Reader, t: Any) -> TerrainTable:
    if not isinstance(t, dict):
        raise r.fail("terrain", "must be a table of [terrain.<class>] tables")
    for cls_key, values in t.items():
        if not isinstance(values, dict):
            raise r.fail(f"terrain.{cls_key}", "must be a table (delta_mu, sigma, speed_fraction)")
        for k, v in values.items():
            if not _is_number(v):
                raise r.fail(f"terrain.{cls_key}.{k}", f"must be a number, got {v!r}")
            if not math.isfinite(_float(v)):
                raise r.fail(f"terrain.{cls_key}.{k}", f"must be a finite number, got {v!r}")
    try:
        return TerrainTable.from_overrides(t)
    except ValidationError as exc:
        named = [k for k in t if re.search(rf"\b{re.escape(str(k))}\b", str(exc))]
        raise r.fail(f"terrain.{named[0]}" if named else "terrain", str(exc)) from None


def parse_mission(
    data: dict[str, Any],
    *,
    source: str = "<mission>",
    base_dir: str | Path | None = None,
    load_keys: bool = True,
) -> MissionFile:
    """Validate the parsed TOML of a mission file (see the module docstring). Relative paths in
    it resolve against ``base_dir`` (default: the current folder). ``load_keys=False`` leaves
    signing key files unread (``signing_key`` None, the path kept): for re-reading a logged
    mission where the keys are not needed (replay)."""
    r = _Reader(source, Path.cwd() if base_dir is None else Path(base_dir), load_keys)
    version = data.get("version", SCHEMA_VERSION)
    if isinstance(version, bool) or not isinstance(version, int):
        raise r.fail("version", f"must be an integer, got {version!r}")
    if version not in VERSIONS:
        raise r.fail(
            "version",
            f"{version} is not a mission-file version this loader knows "
            f"({', '.join(map(str, VERSIONS))})",
        )
    extensions: dict[str, Any] = {}
    known = _V1_TABLES if version == 1 else _TABLES
    for name in data:
        if name == "version" or name in known:
            continue
        if name.startswith(("x_", "x-")):
            extensions[name] = data[name]
        elif version == 1:
            log.info("%s: version 1 leaves [%s] alone", source, name)
        else:
            raise r.fail(
                name,
                f"unknown table (known: {', '.join(_TABLES)}, version; "
                "tables named x_... or x-... are left alone for other tools)",
            )
    world = r.table(data, "world")
    truth = r.table(data, "truth")
    sim = r.table(data, "sim")
    world_spec = _world(r, world)
    ugv_start = ugv_goal = None
    planner = PlannerSpec()
    sensor = SensorModel()
    terrain = TerrainTable()
    link_key: tuple[Path, bytes | None] | None = None
    if version >= 2:
        ugv = r.table(data, "ugv")
        if "start" in ugv:
            ugv_start = r.latlon(ugv["start"], "ugv.start")
        if "goal" in ugv:
            ugv_goal = r.latlon(ugv["goal"], "ugv.goal")
        if "planner" in data:
            planner = _planner(r, data["planner"])
        if "terrain" in data:
            terrain = _terrain(r, data["terrain"])
        if "sensor" in data:
            sensor = _sensor(r, data["sensor"])
        link = r.table(data, "link")
        if "signing_key_file" in link:
            link_key = r.key_file(link["signing_key_file"], "link.signing_key_file")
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
        home = r.latlon(v["home"], f"{where}home") if "home" in v else None
        payload = v.get("payload")
        if payload is not None and not isinstance(payload, bool):
            raise r.fail(f"{where}payload", f"must be true or false, got {payload!r}")
        key = link_key
        if "signing_key_file" in v:
            key = r.key_file(v["signing_key_file"], f"{where}signing_key_file")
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
                signing_key_file=None if key is None else key[0],
                signing_key=None if key is None else key[1],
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
        world_seed=world_spec.seed,
        world_size_m=world_spec.size_m,
        truth_seed=r.integer(truth, "seed", "truth.", 0, 0, 2**32 - 1),
        speedup=r.number(sim, "speedup", "sim.", 1.0, 1e-3, 1e4),
        rate_hz=r.number(sim, "rate_hz", "sim.", 50.0, 10.0, 1000.0),
        observed_rate=r.choice(sim, "observed_rate", "sim.", "base", ("base", "true")),
        vehicles=tuple(vehicles),
        version=version,
        world=world_spec,
        ugv_start=ugv_start,
        ugv_goal=ugv_goal,
        planner=planner,
        terrain_table=terrain,
        extensions=extensions,
        sensor=sensor,
    )


def _sensor(r: _Reader, table: Any) -> SensorModel:
    """The ``[sensor]`` table: the simulated payload's sensor model (planners.sensor)."""
    if not isinstance(table, dict):
        raise r.fail("sensor", "must be a table")
    try:
        return SensorModel.from_mapping(table, "sensor")
    except ValidationError as exc:
        raise MissionFileError(f"{r.source}: {exc}") from None


def load_mission(path: str | Path) -> MissionFile:
    """Read and validate a mission file (relative paths in it resolve against its folder)."""
    p = Path(path)
    text = read_text(p, "mission file", MissionFileError)
    data = _toml(text, str(p))
    return parse_mission(data, source=str(p), base_dir=p.parent)


def build_controller(mission_text: str, source: str) -> tuple[MissionController, MissionWorld]:
    """The controller of a mission file's text, and the mission's world
    (:class:`gcs.worlds.MissionWorld`): what the live GCS flies and what ``replay --verify``
    rebuilds from the text a log keeps. Deterministic. Paths in the text (an OSM extract)
    resolve against ``source``'s folder; signing keys are not loaded."""
    data = _toml(mission_text, source)
    mission = parse_mission(data, source=source, base_dir=Path(source).parent, load_keys=False)
    world = mission_world(mission)
    return MissionController(world.terrain, controller_config(mission, world)), world
