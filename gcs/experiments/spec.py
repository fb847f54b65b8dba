"""An experiment file (missions/experiments/*.toml): conditions, trials, parameter overrides."""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.controller import Method
from planners.bayes import BELIEF_MODELS, BayesParams
from planners.belief import BeliefParams
from planners.coordination import Regime
from planners.errors import ValidationError
from planners.ipp import IppParams
from planners.reward import RewardKind, RewardParams
from planners.sensor import SensorModel
from sim.local import OBSERVED_RATES, SharingParams
from sim.world import DETECTION_MODES, WorldParams


@dataclass(frozen=True)
class Condition:
    name: str
    method: Method = Method.EXPOSURE
    uavs: int = 3
    reward: RewardKind = RewardKind.GATED
    regime: Regime = Regime.SOFT
    replan_belief_change: float | None = None  # None: the controller's default
    reward_params: tuple[tuple[str, Any], ...] = ()  # RewardParams overrides (not ``kind``)
    # terrain-semantic: the risk value (per beta) inside detected zones, None: the
    # controller's (20: a step inside costs 1 + 1500 * 20 * 0.003 = 91 times its time)
    semantic_threat_cost: float | None = None
    ipp_params: tuple[tuple[str, Any], ...] = ()  # IppParams overrides (B_i = budget_m, ...)
    # SensorModel overrides of the experiment's sensing (planners.sensor: p_d, false alarms, ...)
    sensor_params: tuple[tuple[str, Any], ...] = ()
    # SharingParams overrides of the experiment's sharing (sim.local: delay, loss)
    sharing_params: tuple[tuple[str, Any], ...] = ()
    # "paper" (the paper's belief) or "bayes" (planners.bayes: weighs looks with the sensor model)
    belief_model: str = "paper"
    # BayesParams overrides (planners.bayes: confirm_weight, p_drop, ...) for "bayes"
    bayes_params: tuple[tuple[str, Any], ...] = ()

    @property
    def slug(self) -> str:
        return re.sub(r"[^a-z0-9]+", "-", self.name.lower()).strip("-")


UAV_STARTS = ("uniform", "near_ugv")
THREATS_ON = ("compared", "exposure")


@dataclass(frozen=True)
class SetupParams:
    """How trials are drawn and sensed (``[experiment.setup]``; PARAMETERS.md, "Experiment
    setup"). The defaults are the team's decisions of 2026-12-16; ``preset = "v1"`` is the
    setup the first experiments ran (docs/results/v1-setup), :data:`V1_SETUP`.

    detection : ``overlap`` (a footprint detects a zone it overlaps) or ``centre`` (only one
        covering the zone's centre).
    uav_start : ``uniform`` (position uniform over the domain, heading uniform) or ``near_ugv``
        (uniform in a disc of ``[experiment.trial] uav_spread_m`` around the UGV's start).
    lambda_over_passable : the reward's exposure normaliser over the passable cells (else the
        whole grid).
    threats_on : ``compared``: at least ``min_on_route`` zones cross the initial route of every
        method (the exposure-aware prior route, and the time-optimal route the
        terrain-semantic method starts on), whichever the file compares, so experiments on
        one seed share their draws; ``exposure``: the exposure-aware prior route only.
    threats_clear_of_ends : no zone reaches the UGV's start or goal.
    threat_radius_m, threat_multiplier : the ranges zones are drawn from (radius uniform,
        multiplier log-uniform).
    n_threats, min_on_route : zones per trial, and how many must cross each initial route.
    """

    detection: str = "overlap"
    uav_start: str = "uniform"
    lambda_over_passable: bool = True
    threats_on: str = "compared"
    threats_clear_of_ends: bool = True
    threat_radius_m: tuple[float, float] = (150.0, 350.0)
    threat_multiplier: tuple[float, float] = (4.0, 12.0)
    n_threats: int = 10
    min_on_route: int = 3

    def __post_init__(self) -> None:
        for name, allowed in (
            ("detection", DETECTION_MODES),
            ("uav_start", UAV_STARTS),
            ("threats_on", THREATS_ON),
        ):
            if getattr(self, name) not in allowed:
                raise ValidationError(
                    f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}"
                )
        WorldParams(  # validates the threat ranges and counts
            n_threats=self.n_threats,
            min_on_route=self.min_on_route,
            radius_m=self.threat_radius_m,
            multiplier=self.threat_multiplier,
        )


V1_SETUP = SetupParams(
    detection="centre",
    uav_start="near_ugv",
    lambda_over_passable=False,
    threats_on="exposure",
    threats_clear_of_ends=False,
)
"""The setup of the first experiments (before PARAMETERS.md's "Experiment setup")."""

SETUP_PRESETS = {"paper": SetupParams(), "v1": V1_SETUP}


@dataclass(frozen=True)
class ExperimentSpec:
    name: str
    conditions: tuple[Condition, ...]
    trials: int = 100
    seed: int = 0
    table: str | None = None
    max_time_s: float = 1500.0
    world_seed: int = 0
    world_size_m: float = 5000.0
    # the procedural world's road mapping (planners.worldgen.WorldGenParams.road_mapping): 2,
    # PARAMETERS.md "Road mapping", or 1 (tracks are road: the worlds docs/results/v1-setup ran on);
    # None on an OSM world, which planners.osm maps (TAG_MAPPING_VERSION)
    road_mapping: int | None = 2
    osm: str | None = None
    bbox: tuple[float, float, float, float] | None = None
    start_goal_m: tuple[float, float] = (2000.0, 3000.0)
    uav_spread_m: float = 600.0
    source: str = ""
    belief: BeliefParams = field(default_factory=BeliefParams)
    observed_rate: str = "base"
    setup: SetupParams = field(default_factory=SetupParams)
    sensor: SensorModel = field(default_factory=SensorModel)  # [experiment.sensing]
    sharing: SharingParams = field(default_factory=SharingParams)  # [experiment.sharing]

    def sharing_of(self, condition: Condition) -> SharingParams:
        """How a condition's observations reach the controller (the experiment's, overridden)."""
        if not condition.sharing_params:
            return self.sharing
        return dataclasses.replace(self.sharing, **dict(condition.sharing_params))

    def sensor_of(self, condition: Condition) -> SensorModel:
        """The sensor model a condition's trials run with (the experiment's, overridden)."""
        if not condition.sensor_params:
            return self.sensor
        return dataclasses.replace(self.sensor, **dict(condition.sensor_params))


# ---- loading --------------------------------------------------------------------------------


def _get(
    table: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str, default: Any
) -> Any:
    if key not in table:
        return default
    v = table[key]
    if not isinstance(v, kind) or (isinstance(v, bool) and kind is not bool):
        raise ValidationError(
            f"{where}.{key}: expected {getattr(kind, '__name__', kind)}, got {v!r}"
        )
    return v


def load_experiment(path: str | Path, overrides: Sequence[str] = ()) -> ExperimentSpec:
    """Read and validate an experiment file; errors name the file, the key and the problem.

    ``overrides``: ``KEY=VALUE`` settings applied over the file before it is validated, KEY a
    dotted path into the file's tables (``experiment.setup.threat_radius_m``), VALUE a TOML
    value (``[100, 250]``, ``"centre"``, ``20``); a ``condition.KEY`` applies to every
    condition. The spec's ``source`` lists them, so results say what ran."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValidationError(f"{p}: no such experiment file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValidationError(f"{p}: not valid TOML: {exc}") from None
    for text in overrides:
        _apply_override(data, text)
    source = str(p) + "".join(f" --set {o}" for o in overrides)
    try:
        return _parse(data, source)
    except ValidationError as exc:
        raise ValidationError(f"{p}: {exc}") from None


def _apply_override(data: dict[str, Any], text: str) -> None:
    key, sep, value = text.partition("=")
    key = key.strip()
    parts = key.split(".")
    if not sep or not key or not all(parts):
        raise ValidationError(f"--set {text!r}: expected KEY=VALUE, KEY like experiment.trials")
    try:
        v = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        raise ValidationError(
            f"--set {key}: {value.strip()!r} is not a TOML value (strings need quotes)"
        ) from None
    if parts[0] == "condition":
        conds = data.get("condition")
        if not isinstance(conds, list) or len(parts) < 2:
            raise ValidationError(f"--set {key}: expected condition.KEY and [[condition]] tables")
        targets = [c for c in conds if isinstance(c, dict)]
        parts = parts[1:]
    else:
        targets = [data]
    for t in targets:
        for part in parts[:-1]:
            nxt = t.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ValidationError(f"--set {key}: {part} is not a table")
            t = nxt
        t[parts[-1]] = v


def _parse(data: dict[str, Any], source: str) -> ExperimentSpec:
    known_top = {"experiment", "condition"}
    extra = sorted(set(data) - known_top)
    if extra:
        raise ValidationError(f"unknown top-level key(s) {', '.join(extra)}")
    exp = data.get("experiment")
    if not isinstance(exp, dict):
        raise ValidationError("missing [experiment] table")
    known = {
        "name", "trials", "seed", "table", "max_time_s", "world", "trial", "belief", "sensing",
        "setup", "sharing",
    }  # fmt: skip
    extra = sorted(set(exp) - known)
    if extra:
        raise ValidationError(f"experiment: unknown key(s) {', '.join(extra)}")
    name = _get(exp, "name", str, "experiment", None)
    if not name:
        raise ValidationError("experiment.name: required")
    trials = _get(exp, "trials", int, "experiment", 100)
    if trials < 1:
        raise ValidationError(f"experiment.trials: must be >= 1, got {trials}")
    seed = _get(exp, "seed", int, "experiment", 0)
    table = _get(exp, "table", str, "experiment", None)
    if table is not None and table not in PAPER_TABLES:
        raise ValidationError(
            f"experiment.table: unknown table {table!r} (known: {', '.join(PAPER_TABLES)})"
        )
    max_time = float(_get(exp, "max_time_s", (int, float), "experiment", 1500.0))
    world = _get(exp, "world", dict, "experiment", {})
    extra = sorted(set(world) - {"seed", "size_m", "road_mapping", "osm", "bbox"})
    if extra:
        raise ValidationError(f"experiment.world: unknown key(s) {', '.join(extra)}")
    road_mapping: int | None = _get(world, "road_mapping", int, "experiment.world", 2)
    if road_mapping not in (1, 2):
        raise ValidationError(f"experiment.world.road_mapping: must be 1 or 2, got {road_mapping}")
    if "osm" in world:
        if "road_mapping" in world:
            raise ValidationError(
                "experiment.world.road_mapping: sets the procedural world's road mapping; an OSM "
                "world is mapped by planners.osm (TAG_MAPPING_VERSION), leave it out"
            )
        road_mapping = None
    bbox = _get(world, "bbox", list, "experiment.world", None)
    if bbox is not None:
        if len(bbox) != 4 or not all(isinstance(v, (int, float)) for v in bbox):
            raise ValidationError("experiment.world.bbox: expected [south, west, north, east]")
        bbox = tuple(float(v) for v in bbox)
    trial = _get(exp, "trial", dict, "experiment", {})
    extra = sorted(set(trial) - {"start_goal_m", "uav_spread_m"})
    if extra:
        raise ValidationError(f"experiment.trial: unknown key(s) {', '.join(extra)}")
    sg = _get(trial, "start_goal_m", list, "experiment.trial", [2000.0, 3000.0])
    if len(sg) != 2 or not (0 < float(sg[0]) <= float(sg[1])):
        raise ValidationError(
            "experiment.trial.start_goal_m: expected [low, high] with 0 < low <= high"
        )
    belief = _belief(_get(exp, "belief", dict, "experiment", {}))
    setup = _setup(_get(exp, "setup", dict, "experiment", {}))
    sensing = _get(exp, "sensing", dict, "experiment", {})
    observed = _get(sensing, "observed_rate", str, "experiment.sensing", "base")
    sensor = SensorModel.from_mapping(
        {k: v for k, v in sensing.items() if k != "observed_rate"}, "experiment.sensing"
    )
    if observed not in OBSERVED_RATES:
        raise ValidationError(
            f"experiment.sensing.observed_rate: must be one of {', '.join(OBSERVED_RATES)}, "
            f"got {observed!r}"
        )
    sharing_t = _get(exp, "sharing", dict, "experiment", {})
    sharing = dataclasses.replace(
        SharingParams(), **dict(_model_overrides(SharingParams(), sharing_t, "experiment.sharing"))
    )
    conds_raw = data.get("condition")
    if not isinstance(conds_raw, list) or not conds_raw:
        raise ValidationError("at least one [[condition]] is required")
    conditions = []
    for i, c in enumerate(conds_raw):
        where = f"condition[{i}]"
        if not isinstance(c, dict):
            raise ValidationError(f"{where}: expected a table")
        extra = sorted(
            set(c)
            - {
                "name",
                "method",
                "uavs",
                "reward",
                "regime",
                "replan_belief_change",
                "reward_params",
                "semantic_threat_cost",
                "ipp_params",
                "sensor",
                "sharing",
                "belief_model",
                "bayes",
            }
        )
        if extra:
            raise ValidationError(f"{where}: unknown key(s) {', '.join(extra)}")
        cname = _get(c, "name", str, where, None)
        if not cname:
            raise ValidationError(f"{where}.name: required")
        try:
            cond = Condition(
                name=cname,
                method=Method.from_key(_get(c, "method", str, where, "exposure")),
                uavs=_get(c, "uavs", int, where, 3),
                reward=RewardKind.from_key(_get(c, "reward", str, where, "gated")),
                regime=Regime.from_key(_get(c, "regime", str, where, "soft")),
                replan_belief_change=_fraction(c, "replan_belief_change", where),
                reward_params=_reward_params(_get(c, "reward_params", dict, where, {}), where),
                semantic_threat_cost=_fraction(c, "semantic_threat_cost", where),
                ipp_params=tuple(
                    _overrides(
                        IppParams, _get(c, "ipp_params", dict, where, {}), f"{where}.ipp_params"
                    ).items()
                ),
                belief_model=_get(c, "belief_model", str, where, "paper"),
                bayes_params=tuple(
                    _overrides(
                        BayesParams,
                        _get(c, "bayes", dict, where, {}),
                        f"{where}.bayes",
                        exclude=frozenset({"detection", "zone_density_per_km2"}),
                    ).items()
                ),
            )
        except ValidationError as exc:
            raise ValidationError(f"{where}: {exc}") from None
        cond = dataclasses.replace(
            cond,
            sensor_params=_model_overrides(
                sensor, _get(c, "sensor", dict, where, {}), f"{where}.sensor"
            ),
            sharing_params=_model_overrides(
                sharing, _get(c, "sharing", dict, where, {}), f"{where}.sharing"
            ),
        )
        if cond.belief_model not in BELIEF_MODELS:
            raise ValidationError(
                f"{where}.belief_model: must be one of {', '.join(BELIEF_MODELS)}, "
                f"got {cond.belief_model!r}"
            )
        if not 0 <= cond.uavs <= 16:
            raise ValidationError(f"{where}.uavs: must be 0..16, got {cond.uavs}")
        conditions.append(cond)
    slugs = [c.slug for c in conditions]
    if len(set(slugs)) != len(slugs):
        raise ValidationError("condition names must be distinct")
    return ExperimentSpec(
        name=name,
        conditions=tuple(conditions),
        trials=trials,
        seed=seed,
        table=table,
        max_time_s=max_time,
        world_seed=int(_get(world, "seed", int, "experiment.world", 0)),
        world_size_m=float(_get(world, "size_m", (int, float), "experiment.world", 5000.0)),
        road_mapping=road_mapping,
        osm=_get(world, "osm", str, "experiment.world", None),
        bbox=bbox,
        start_goal_m=(float(sg[0]), float(sg[1])),
        uav_spread_m=float(_get(trial, "uav_spread_m", (int, float), "experiment.trial", 600.0)),
        source=source,
        belief=belief,
        observed_rate=observed,
        setup=setup,
        sensor=sensor,
        sharing=sharing,
    )


def _fraction(c: dict[str, Any], key: str, where: str) -> float | None:
    v = _get(c, key, (int, float), where, None)
    if v is None:
        return None
    if not (math.isfinite(v) and v >= 0):
        raise ValidationError(f"{where}.{key}: must be >= 0 (0 disables), got {v!r}")
    return float(v)


def _overrides(
    cls: type, t: dict[str, Any], where: str, *, exclude: frozenset[str] = frozenset()
) -> dict[str, Any]:
    """Fields of the parameter dataclass ``cls`` given in table ``t`` (at ``where``): numbers,
    or for a tuple-valued field a list of as many numbers as its default has; validated by
    building ``cls`` from them. Errors name ``where`` and the key."""

    defaults = cls()
    names = {f.name for f in dataclasses.fields(cls)} - exclude
    extra = sorted(set(t) - names)
    if extra:
        known = ", ".join(sorted(names))
        raise ValidationError(f"{where}: unknown key(s) {', '.join(extra)} (known: {known})")

    def number(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    out: dict[str, Any] = {}
    for k, v in sorted(t.items()):
        default = getattr(defaults, k)
        if isinstance(default, tuple):
            if not (isinstance(v, list) and len(v) == len(default) and all(map(number, v))):
                raise ValidationError(f"{where}.{k}: expected {len(default)} numbers, got {v!r}")
            out[k] = tuple(float(x) for x in v)
        elif not number(v):
            raise ValidationError(f"{where}.{k}: must be a number, got {v!r}")
        elif isinstance(default, int):
            if not isinstance(v, int):
                raise ValidationError(f"{where}.{k}: must be an integer, got {v!r}")
            out[k] = v
        else:
            out[k] = float(v)
    try:
        cls(**out)
    except ValidationError as exc:
        raise ValidationError(f"{where}: {exc}") from None
    return out


def _model_overrides(base: Any, t: dict[str, Any], where: str) -> tuple[tuple[str, Any], ...]:
    """A condition's ``sensor`` or ``sharing`` table: fields of ``base``'s dataclass over it
    (lists as tuples), checked together with it; errors name ``where`` and the key. The
    dataclass's own messages start with its table's name (``sensor.``, ``sharing.``)."""
    cls = type(base)
    names = {f.name for f in dataclasses.fields(cls)}
    extra = sorted(set(t) - names)
    if extra:
        known = ", ".join(sorted(names))
        raise ValidationError(f"{where}: unknown key(s) {', '.join(extra)} (known: {known})")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in sorted(t.items())}
    try:
        dataclasses.replace(base, **kw)
    except ValidationError as exc:
        text = str(exc)
        head = where.rsplit(".", 1)[-1] + "."
        raise ValidationError(
            f"{where}.{text[len(head) :]}" if text.startswith(head) else f"{where}: {text}"
        ) from None
    return tuple(kw.items())


def _reward_params(t: dict[str, Any], where: str) -> tuple[tuple[str, Any], ...]:
    """``reward_params = { delta_f = 0.3, ... }``: RewardParams fields but ``kind``."""
    values = _overrides(
        RewardParams,
        t,
        f"{where}.reward_params",
        exclude=frozenset({"kind", "lambda_over_passable"}),  # [experiment.setup]
    )
    return tuple(values.items())


def _setup(t: dict[str, Any]) -> SetupParams:
    """``[experiment.setup]``: ``preset`` (``paper``, the default, or ``v1``) and any field of
    :class:`SetupParams` over it, validated; errors name the key."""

    where = "experiment.setup"
    preset = _get(t, "preset", str, where, "paper")
    if preset not in SETUP_PRESETS:
        raise ValidationError(
            f"{where}.preset: must be one of {', '.join(SETUP_PRESETS)}, got {preset!r}"
        )
    base = SETUP_PRESETS[preset]
    fields = {f.name: f for f in dataclasses.fields(SetupParams)}
    extra = sorted(set(t) - set(fields) - {"preset"})
    if extra:
        raise ValidationError(
            f"{where}: unknown key(s) {', '.join(extra)} (known: preset, {', '.join(fields)})"
        )
    out: dict[str, Any] = {}
    for k, v in t.items():
        if k == "preset":
            continue
        default = getattr(base, k)
        if isinstance(default, bool):
            if not isinstance(v, bool):
                raise ValidationError(f"{where}.{k}: expected true or false, got {v!r}")
            out[k] = v
        elif isinstance(default, str):
            if not isinstance(v, str):
                raise ValidationError(f"{where}.{k}: expected a string, got {v!r}")
            out[k] = v
        elif isinstance(default, tuple):
            ok = isinstance(v, list) and len(v) == 2
            if not ok or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v
            ):
                raise ValidationError(f"{where}.{k}: expected [low, high], got {v!r}")
            out[k] = (float(v[0]), float(v[1]))
        else:
            if not isinstance(v, int) or isinstance(v, bool):
                raise ValidationError(f"{where}.{k}: expected an integer, got {v!r}")
            out[k] = v
    try:
        return dataclasses.replace(base, **out)
    except ValidationError as exc:
        raise ValidationError(f"{where}: {exc}") from None


def _belief(t: dict[str, Any]) -> BeliefParams:
    """``[experiment.belief]``: fields of :class:`BeliefParams` (numbers), validated."""
    return BeliefParams(**_overrides(BeliefParams, t, "experiment.belief"))


# ---- one trial ------------------------------------------------------------------------------


PAPER_TABLES: dict[str, dict[str, Any]] = {
    # Table II: oracle-normalised safety [%]
    "exposure": {
        "columns": ["O_oracle", "E_oracle", "P_det_oracle"],
        "rows": {
            "Static": [15.2, 12.1, 41.7],
            "Terrain-semantic": [52.8, 45.4, 60.7],
            "Exposure-aware": [77.0, 72.0, 79.8],
            "Oracle": [100.0, 100.0, 100.0],
        },
    },
    # Table III: reward architecture, N = 1
    "reward": {
        "columns": ["O", "beta_E_base", "beta_E_threat", "C_UGV", "t_75", "n_75", "TDR"],
        "rows": {
            "Weighted entropy": [2536.80, 1707.80, 495.04, 72.3, "242.8±14.3", 74, 41],
            "Additive": [2775.49, 1746.28, 695.60, 64.4, "248.1±19.3", 43, 33],
            "Multiplicative": [2565.74, 1612.28, 623.14, 69.4, "254.0±22.1", 44, 34],
            "Gated": [2496.50, 1631.71, 531.52, 71.6, "239.0±17.0", 64, 41],
        },
    },
    # Table IV: coordination, N = 3
    "coordination": {
        "columns": ["IG", "eta_useful", "C_red", "C_UGV", "O", "T_prio", "TDR"],
        "rows": {
            "No coordination": [41.02, 66.2, 38.8, 85.3, 1845.10, 145.02, 50],
            "Sampling-bias": [42.56, 71.8, 29.2, 85.1, 1876.19, 130.43, 51],
            "Soft-regional": [46.91, 92.9, 5.0, 89.1, 1816.81, 128.40, 55],
            "Hard-regional": [47.39, 94.9, 3.7, 90.6, 1804.91, 127.64, 45],
        },
    },
}
