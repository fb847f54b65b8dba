"""The paper's experiments at scale: paired Monte Carlo trials of the in-process lockstep fleet.

An experiment is a TOML file (``missions/experiments/*.toml``)::

    [experiment]
    name = "coordination"        # exposure | reward | coordination | scalability | any name
    trials = 100                 # paired trials: trial k uses the same seed in every condition
    seed = 0                     # base seed of the trial seeds
    table = "coordination"       # which of the paper's tables to print beside ours (optional)
    max_time_s = 1500.0          # a trial ends when the UGV reaches its goal, or here

    [experiment.world]           # the terrain: the procedural default, or an OSM file
    seed = 0                     # procedural world seed (default 0)
    size_m = 5000.0              # procedural world size (default 5 km)
    # osm = "path/to/file.osm.pbf" and bbox = [south, west, north, east] instead

    [experiment.trial]           # how each trial is drawn
    start_goal_m = [2000.0, 3000.0]   # straight-line UGV start-goal distance range [m]; the
                                      # default gives the static baseline T ~350 s, the
                                      # paper's (PARAMETERS.md: missions of ~300-400 s)
    uav_spread_m = 600.0              # UAVs start uniformly within this of the UGV start

    [experiment.belief]          # optional: BeliefParams fields (planners/belief.py)
    kappa_mu = 0.05

    [experiment.sensing]         # optional
    observed_rate = "base"       # base: footprints report the base log-rate (PARAMETERS.md);
                                 # true: the true log-rate, threat amplification included

    [[condition]]                # one or more; every field but name is optional
    name = "Soft-regional"
    method = "exposure"          # exposure | semantic | static | oracle
    uavs = 3
    reward = "gated"             # gated | weighted_entropy | additive | multiplicative
    regime = "soft"              # none | sampling_bias | soft | hard
    replan_belief_change = 0.1   # the controller's belief-change trigger (0: off)
    reward_params = { delta_f = 0.1 }   # RewardParams fields for this condition

Each trial draws, from ``numpy.random.default_rng([seed, k])``: the UGV start and goal (road
cells of the largest passable component, their distance in ``start_goal_m``), the UAV initial
poses, and the ground truth (:func:`sim.world.sample_ground_truth`, at least 3 threat zones on
the UGV's initial route on the prior). Every condition of trial k sees that same draw.

A run writes into its output folder: ``trials/<condition>__<k>.json`` per finished trial (so an
interrupted run resumes where it stopped), ``results.csv`` (one row per trial and condition),
``table.md`` (ours beside the paper's, with 95% confidence intervals), and PNG plots.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import sys
import time
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.ndimage

from gcs.controller import ControllerConfig, Method, MissionController
from planners.belief import BeliefParams, ExposureBelief
from planners.coordination import CoordinationParams, Regime
from planners.errors import ValidationError
from planners.metrics import cvar, trial_metrics
from planners.reward import RewardKind, RewardParams
from planners.terrain import TerrainClass, TerrainMap
from planners.ugv import NoPath, UgvPlanner

__all__ = [
    "Condition",
    "ExperimentSpec",
    "load_experiment",
    "run_experiment",
    "run_trial_condition",
    "setup_trial",
]

# the per-trial metrics summarised for every condition (planners/metrics.py)
METRIC_KEYS = (
    "O",
    "T",
    "E",
    "E_base",
    "E_threat",
    "P_det",
    "C_UGV",
    "t_75",
    "C_red",
    "IG",
    "eta_useful",
    "TDR",
    "T_prio",
    "replans",
    "detected",
)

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


@dataclass(frozen=True)
class Condition:
    name: str
    method: Method = Method.EXPOSURE
    uavs: int = 3
    reward: RewardKind = RewardKind.GATED
    regime: Regime = Regime.SOFT
    replan_belief_change: float | None = None  # None: the controller's default
    reward_params: tuple[tuple[str, Any], ...] = ()  # RewardParams overrides (not ``kind``)

    @property
    def slug(self) -> str:
        return re.sub(r"[^a-z0-9]+", "-", self.name.lower()).strip("-")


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
    osm: str | None = None
    bbox: tuple[float, float, float, float] | None = None
    start_goal_m: tuple[float, float] = (2000.0, 3000.0)
    uav_spread_m: float = 600.0
    source: str = ""
    belief: BeliefParams = field(default_factory=BeliefParams)
    observed_rate: str = "base"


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


def load_experiment(path: str | Path) -> ExperimentSpec:
    """Read and validate an experiment file; errors name the file, the key and the problem."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValidationError(f"{p}: no such experiment file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValidationError(f"{p}: not valid TOML: {exc}") from None
    try:
        return _parse(data, str(p))
    except ValidationError as exc:
        raise ValidationError(f"{p}: {exc}") from None


def _parse(data: dict[str, Any], source: str) -> ExperimentSpec:
    known_top = {"experiment", "condition"}
    extra = sorted(set(data) - known_top)
    if extra:
        raise ValidationError(f"unknown top-level key(s) {', '.join(extra)}")
    exp = data.get("experiment")
    if not isinstance(exp, dict):
        raise ValidationError("missing [experiment] table")
    known = {"name", "trials", "seed", "table", "max_time_s", "world", "trial", "belief", "sensing"}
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
    extra = sorted(set(world) - {"seed", "size_m", "osm", "bbox"})
    if extra:
        raise ValidationError(f"experiment.world: unknown key(s) {', '.join(extra)}")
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
    sensing = _get(exp, "sensing", dict, "experiment", {})
    extra = sorted(set(sensing) - {"observed_rate"})
    if extra:
        raise ValidationError(f"experiment.sensing: unknown key(s) {', '.join(extra)}")
    observed = _get(sensing, "observed_rate", str, "experiment.sensing", "base")
    from sim.local import OBSERVED_RATES

    if observed not in OBSERVED_RATES:
        raise ValidationError(
            f"experiment.sensing.observed_rate: must be one of {', '.join(OBSERVED_RATES)}, "
            f"got {observed!r}"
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
            )
        except ValidationError as exc:
            raise ValidationError(f"{where}: {exc}") from None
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
        osm=_get(world, "osm", str, "experiment.world", None),
        bbox=bbox,
        start_goal_m=(float(sg[0]), float(sg[1])),
        uav_spread_m=float(_get(trial, "uav_spread_m", (int, float), "experiment.trial", 600.0)),
        source=source,
        belief=belief,
        observed_rate=observed,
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
    import dataclasses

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
        else:
            out[k] = float(v)
    try:
        cls(**out)
    except ValidationError as exc:
        raise ValidationError(f"{where}: {exc}") from None
    return out


def _reward_params(t: dict[str, Any], where: str) -> tuple[tuple[str, Any], ...]:
    """``reward_params = { delta_f = 0.3, ... }``: RewardParams fields but ``kind``."""
    values = _overrides(RewardParams, t, f"{where}.reward_params", exclude=frozenset({"kind"}))
    return tuple(values.items())


def _belief(t: dict[str, Any]) -> BeliefParams:
    """``[experiment.belief]``: fields of :class:`BeliefParams` (numbers), validated."""
    return BeliefParams(**_overrides(BeliefParams, t, "experiment.belief"))


# ---- one trial ------------------------------------------------------------------------------

_TERRAIN_CACHE: dict[tuple[Any, ...], TerrainMap] = {}


def load_terrain(spec: ExperimentSpec) -> TerrainMap:
    key = (spec.world_seed, spec.world_size_m, spec.osm, spec.bbox)
    if key not in _TERRAIN_CACHE:
        if spec.osm is not None:
            from planners.osm import load_osm_file

            _TERRAIN_CACHE[key] = load_osm_file(spec.osm, bbox=spec.bbox)
        else:
            from planners.worldgen import WorldGenParams, generate_world

            _TERRAIN_CACHE[key] = generate_world(
                seed=spec.world_seed, params=WorldGenParams(size_m=spec.world_size_m)
            )
    return _TERRAIN_CACHE[key]


@dataclass(frozen=True, eq=False)
class TrialSetup:
    start: tuple[int, int]
    goal: tuple[int, int]
    uav_poses: tuple[tuple[float, float, float], ...]
    truth: Any  # sim.world.GroundTruth
    initial_route: np.ndarray


def setup_trial(spec: ExperimentSpec, terrain: TerrainMap, k: int, max_uavs: int) -> TrialSetup:
    """The draw of trial ``k`` (same for every condition of the experiment)."""
    from sim.world import sample_ground_truth

    rng = np.random.default_rng([spec.seed, k])
    g = terrain.grid
    passable = terrain.passable()
    labels, _ = scipy.ndimage.label(passable, structure=np.ones((3, 3), dtype=bool))
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    comp = labels == int(np.argmax(sizes))
    road = comp & (terrain.classes == TerrainClass.ROAD)
    rr, cc = np.nonzero(road if road.any() else comp)
    lo, hi = spec.start_goal_m
    for _ in range(10_000):
        i, j = rng.integers(len(rr), size=2)
        d = math.hypot(rr[i] - rr[j], cc[i] - cc[j]) * g.cell_size_m
        if lo <= d <= hi:
            break
    else:
        raise ValidationError(f"no start/goal pair {lo:.0f}-{hi:.0f} m apart in this world")
    start, goal = (int(rr[i]), int(cc[i])), (int(rr[j]), int(cc[j]))
    belief = ExposureBelief.from_terrain(terrain)
    route = UgvPlanner(terrain.speed_fraction(), g.cell_size_m).plan(
        start, goal, belief.lambda_risk
    )
    if isinstance(route, NoPath):  # cannot happen within one component; be explicit anyway
        raise ValidationError(f"trial {k}: {route.reason}")
    sx, sy = g.cell_to_world(*start)
    poses = []
    for _ in range(max_uavs):
        r = spec.uav_spread_m * math.sqrt(rng.uniform())
        a = rng.uniform(-math.pi, math.pi)
        poses.append(
            (
                float(sx) + r * math.cos(a),
                float(sy) + r * math.sin(a),
                float(rng.uniform(-math.pi, math.pi)),
            )
        )
    truth = sample_ground_truth(terrain, route.cells, rng)
    return TrialSetup(start, goal, tuple(poses), truth, route.cells)


def run_trial_condition(spec: ExperimentSpec, condition: Condition, k: int) -> dict[str, Any]:
    """Run condition ``condition`` on trial ``k``; returns one results row (plus the series)."""
    return run_trial_full(spec, condition, k)[0]


def run_trial_full(
    spec: ExperimentSpec, condition: Condition, k: int
) -> tuple[dict[str, Any], MissionController, Any, TrialSetup, TerrainMap]:
    """:func:`run_trial_condition` that also returns the controller, the trial log, the trial
    draw and the terrain (for pictures of a trial)."""
    from sim.local import FleetParams, LocalFleet, run_trial

    t_wall = time.perf_counter()
    terrain = load_terrain(spec)
    max_uavs = max(c.uavs for c in spec.conditions)
    setup = setup_trial(spec, terrain, k, max_uavs)
    uavs = 0 if condition.method in (Method.STATIC, Method.ORACLE) else condition.uavs
    config = ControllerConfig(
        start_cell=setup.start,
        goal_cell=setup.goal,
        n_uavs=uavs,
        method=condition.method,
        reward=RewardParams(kind=condition.reward, **dict(condition.reward_params)),
        coordination=CoordinationParams(regime=condition.regime),
        belief=spec.belief,
        seed=int(np.random.default_rng([spec.seed, k, 1]).integers(2**62)),
    )
    if condition.replan_belief_change is not None:
        config = replace(config, replan_belief_change=condition.replan_belief_change)
    truth = setup.truth
    known = truth.rate() if condition.method is Method.ORACLE else None
    controller = MissionController(terrain, config, known_rate=known)
    fleet_params = FleetParams(observed_rate=spec.observed_rate)
    fleet = LocalFleet(
        terrain.grid,
        truth,
        terrain.speed_fraction(),
        terrain.grid.cell_to_world(*setup.start),
        list(setup.uav_poses[:uavs]),
        fleet_params,
    )
    h0 = controller.belief.entropy.copy()
    log = run_trial(controller, fleet, max_time_s=spec.max_time_s)
    rate = truth.rate()
    m = trial_metrics(
        grid=terrain.grid,
        times_s=np.array(log.times_s),
        ugv_xy=np.array(log.ugv_xy),
        dt_s=fleet_params.dt_s,
        true_rate=rate,
        base_rate=truth.base_rate,
        threats=truth.threats,
        first_seen_s=log.first_seen_s,
        seen_by=log.seen_by if uavs else None,
        entropy_initial=h0,
        entropy_final=np.asarray(controller.belief.entropy),
        detections_s=log.detections_s,
        beta_s=config.ugv.beta_s,
        reached_goal=log.reached_goal,
    )
    # cumulative exposure every 10 s (Fig. 4)
    xy = np.array(log.ugv_xy)
    r, c = terrain.grid.world_to_cell(xy[:, 0], xy[:, 1], clip=True)
    cum = np.cumsum(rate[r, c]) * fleet_params.dt_s
    every = max(1, int(round(10.0 / fleet_params.dt_s)))
    row: dict[str, Any] = {
        "condition": condition.name,
        "trial": k,
        "method": condition.method.value,
        "uavs": uavs,
        "reward": condition.reward.value,
        "regime": condition.regime.value,
        **m.as_dict(),
        "replans": log.replans,
        "belief_replans": log.belief_replans,
        "detected": len(log.detections_s),
        "plan_cycles": log.plan_cycles,
        "wall_s": time.perf_counter() - t_wall,
        "cum_exposure": [float(v) for v in cum[every - 1 :: every]],
    }
    return row, controller, log, setup, terrain


# ---- running many ---------------------------------------------------------------------------


def _trial_file(out: Path, condition: Condition, k: int) -> Path:
    return out / "trials" / f"{condition.slug}__{k:04d}.json"


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _job(spec: ExperimentSpec, condition: Condition, k: int, out: str) -> tuple[str, int, float]:
    row = run_trial_condition(spec, condition, k)
    _write_atomic(_trial_file(Path(out), condition, k), json.dumps(row))
    return condition.name, k, float(row["wall_s"])


@dataclass
class ExperimentResult:
    spec: ExperimentSpec
    out: Path
    rows: list[dict[str, Any]] = field(default_factory=list)
    ran: int = 0
    reused: int = 0


def run_experiment(
    spec: ExperimentSpec,
    out: Path,
    *,
    workers: int = 1,
    dask_address: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    plots: bool = True,
) -> ExperimentResult:
    """Run every (condition, trial) not already in ``out/trials``, then write the results."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(c, k) for k in range(spec.trials) for c in spec.conditions]
    todo = [(c, k) for c, k in jobs if not _trial_file(out, c, k).exists()]
    if len(todo) < len(jobs):
        _check_same_experiment(spec, out)
    _write_atomic(out / "experiment.json", json.dumps(_spec_dict(spec), indent=2))
    result = ExperimentResult(spec, out, reused=len(jobs) - len(todo))
    done = 0
    if progress:
        progress(0, len(todo))
    if dask_address is not None:
        from distributed import Client, as_completed

        with Client(dask_address) as client:
            futures = [client.submit(_job, spec, c, k, str(out), pure=False) for c, k in todo]
            for _ in as_completed(futures):
                done += 1
                if progress:
                    progress(done, len(todo))
            for f in futures:
                f.result()  # re-raise any failure
    elif workers > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures import as_completed as cf_completed

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futs = [pool.submit(_job, spec, c, k, str(out)) for c, k in todo]
            for fut in cf_completed(futs):
                fut.result()
                done += 1
                if progress:
                    progress(done, len(todo))
    else:
        for c, k in todo:
            _job(spec, c, k, str(out))
            done += 1
            if progress:
                progress(done, len(todo))
    result.ran = len(todo)
    result.rows = [json.loads(_trial_file(out, c, k).read_text()) for c, k in jobs]
    write_results(result, plots=plots)
    return result


def _check_same_experiment(spec: ExperimentSpec, out: Path) -> None:
    """Finished trials in ``out`` are reused only if they were run with this same experiment
    (everything but the trial count and the file's path); else a clear error."""
    where = out / "experiment.json"
    try:
        stored = json.loads(where.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValidationError(
            f"{out}: holds finished trials but no experiment.json, so it cannot tell what they "
            "ran; use --fresh or another --out"
        ) from None
    except (OSError, ValueError) as exc:
        raise ValidationError(
            f"{where}: unreadable ({exc}); use --fresh or another --out"
        ) from None
    now = json.loads(json.dumps(_spec_dict(spec)))  # the same JSON types as the stored one
    if not isinstance(stored, dict):
        raise ValidationError(f"{where}: not an experiment description; use --fresh")

    def same(a: Any, b: Any) -> bool:  # keys an older file lacks hold their default (None/{})
        if isinstance(a, dict) and isinstance(b, dict):
            keys = set(a) | set(b)
            return all(
                same(a[k], b[k]) if k in a and k in b else (a.get(k, b.get(k)) in (None, {}))
                for k in keys
            )
        if isinstance(a, list) and isinstance(b, list):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
        return bool(a == b)

    differ = sorted(
        k
        for k in set(now) | set(stored)
        if k not in ("trials", "source") and not same(now.get(k), stored.get(k))
    )
    if differ:
        raise ValidationError(
            f"{out}: its finished trials were run with a different experiment (differs in: "
            f"{', '.join(differ)}); use --fresh to discard them, or another --out"
        )


def _spec_dict(spec: ExperimentSpec) -> dict[str, Any]:
    import dataclasses

    d = {k: v for k, v in spec.__dict__.items() if k not in ("conditions", "belief")}
    d["belief"] = dataclasses.asdict(spec.belief)
    d["conditions"] = [
        {
            "name": c.name,
            "method": c.method.value,
            "uavs": c.uavs,
            "reward": c.reward.value,
            "regime": c.regime.value,
            "replan_belief_change": c.replan_belief_change,
            "reward_params": dict(c.reward_params),
        }
        for c in spec.conditions
    ]
    return d


# ---- summaries ------------------------------------------------------------------------------


def _ci95(values: Iterable[float]) -> tuple[float, float]:
    v = np.array([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size == 0:
        return math.nan, math.nan
    if v.size == 1:
        return float(v[0]), math.nan
    return float(v.mean()), float(1.96 * v.std(ddof=1) / math.sqrt(v.size))


def summarise(rows: list[dict[str, Any]], spec: ExperimentSpec) -> dict[str, dict[str, Any]]:
    """Per condition: mean and 95% CI of every metric, and the derived table columns."""
    out: dict[str, dict[str, Any]] = {}
    by_trial = _by_trial(rows)
    oracle = next((c.name for c in spec.conditions if c.method is Method.ORACLE), None)
    for c in spec.conditions:
        rs = [r for r in rows if r["condition"] == c.name]
        s: dict[str, Any] = {"n": len(rs)}
        for key in METRIC_KEYS:
            s[key] = _ci95(float(r[key]) if r[key] is not None else math.nan for r in rs)
        s["beta_E_base"] = tuple(1500.0 * v for v in s["E_base"])
        s["beta_E_threat"] = tuple(1500.0 * v for v in s["E_threat"])
        s["n_75"] = 100.0 * float(np.mean([np.isfinite(r["t_75"]) for r in rs])) if rs else math.nan
        s["CVaR_90"] = cvar([r["rate"] for r in rs])
        s["reached"] = float(np.mean([bool(r["reached_goal"]) for r in rs])) if rs else math.nan
        if oracle is not None:
            for key, name in (("O", "O_oracle"), ("E", "E_oracle"), ("P_det", "P_det_oracle")):
                ratios = [
                    100.0 * t[oracle][key] / t[c.name][key]
                    for t in by_trial.values()
                    if oracle in t and c.name in t and t[c.name][key] > 0
                ]
                s[name] = _ci95(ratios)
        out[c.name] = s
    return out


# the metrics compared pair by pair in table.md (lower is better for all four)
PAIRED_KEYS = ("O", "E", "E_threat", "C_red")
_UAV_KEYS = {"C_red"}
_PAIRED_FORMAT = {
    "O": (1.0, " s", 0),
    "E": (1.0, "", 3),
    "E_threat": (1.0, "", 3),
    "C_red": (100.0, " pt", 1),
}

# the paper's claims (issue 4), checked on the paired trials of the matching table:
# (table, metric, condition, [conditions it must be below], wording)
PAPER_CLAIMS: tuple[tuple[str, str, str, tuple[str, ...], str], ...] = (
    (
        "exposure",
        "E",
        "Exposure-aware",
        ("Terrain-semantic",),
        "exposure-aware E below terrain-semantic E (paper: -38%)",
    ),
    (
        "reward",
        "O",
        "Gated",
        ("Weighted entropy", "Additive", "Multiplicative"),
        "the gated reward has the lowest O of the four rewards",
    ),
    (
        "coordination",
        "C_red",
        "Soft-regional",
        ("No coordination",),
        "soft-regional C_red below no coordination (paper: far below, 38.8% -> 5.0%)",
    ),
    (
        "coordination",
        "C_red",
        "Hard-regional",
        ("No coordination",),
        "hard-regional C_red below no coordination (paper: far below, 38.8% -> 3.7%)",
    ),
)


def _by_trial(rows: list[dict[str, Any]]) -> dict[int, dict[str, dict[str, Any]]]:
    """Rows grouped by trial, then by condition name."""
    by_trial: dict[int, dict[str, dict[str, Any]]] = {}
    for r in rows:
        by_trial.setdefault(int(r["trial"]), {})[r["condition"]] = r
    return by_trial


def paired_difference(
    rows: list[dict[str, Any]], key: str, a: str, b: str
) -> tuple[float, float, int, int] | None:
    """Mean and 95% CI of ``key(a) - key(b)`` over the trials both conditions ran, and in how
    many of those ``a`` was lower; None if no trial has both (or the metric is undefined)."""
    d = []
    for t in _by_trial(rows).values():
        if a in t and b in t:
            va, vb = t[a].get(key), t[b].get(key)
            if va is None or vb is None:
                continue
            va, vb = float(va), float(vb)
            if np.isfinite(va) and np.isfinite(vb):
                d.append(va - vb)
    if not d:
        return None
    mean, ci = _ci95(d)
    return mean, ci, int(sum(x < 0 for x in d)), len(d)


def _paired_lines(spec: ExperimentSpec, rows: list[dict[str, Any]]) -> list[str]:
    names = [c.name for c in spec.conditions]
    if len(names) < 2 or not rows:
        return []
    means = {
        (c, k): _ci95(float(r[k]) for r in rows if r["condition"] == c and r.get(k) is not None)[0]
        for c in names
        for k in PAIRED_KEYS
    }
    lines = [
        "Paired differences A - B over the trials both ran (mean ± 95% CI, the change relative "
        "to B's mean, and in how many trials A was lower"
        + ("):" if len(names) <= 6 else "; conditions of the same team size, reward and method):"),
        "",
        "| A - B | " + " | ".join(PAIRED_KEYS) + " |",
        "|---" * (len(PAIRED_KEYS) + 1) + "|",
    ]
    # C_red needs two UAVs or more; a condition without UAVs has no sensing metrics at all
    scouted = {
        c.name
        for c in spec.conditions
        if c.uavs >= 2 and c.method not in (Method.STATIC, Method.ORACLE)
    }
    # many conditions (scalability, tuning): pair only those of the same team, reward and method
    kind = {c.name: (c.uavs, c.reward, c.method) for c in spec.conditions}
    few = len(names) <= 6
    for i, a in enumerate(names):
        for b in names[:i]:
            if not few and kind[a] != kind[b]:
                continue
            cells = []
            for k in PAIRED_KEYS:
                if k in _UAV_KEYS and not {a, b} <= scouted:
                    cells.append("n/a")
                    continue
                pd = paired_difference(rows, k, a, b)
                ref = means[(b, k)]
                if pd is None or (pd[0] == 0 and pd[1] == 0):
                    cells.append("n/a" if pd is None else "0")
                    continue
                mean, ci, lower, n = pd
                scale, unit, digits = _PAIRED_FORMAT[k]
                rel = f" ({100 * mean / ref:+.1f}%)" if ref and np.isfinite(ref) else ""
                ci_text = f" ± {scale * ci:.{digits}f}" if np.isfinite(ci) else ""
                cells.append(f"{scale * mean:+.{digits}f}{ci_text}{unit}{rel}, {lower}/{n}")
            lines.append(f"| {a} - {b} | " + " | ".join(cells) + " |")
    lines.append("")
    claims = [c for c in PAPER_CLAIMS if c[0] == spec.table]
    if claims:
        lines += ["The paper's claims on these trials:", ""]
        for _, key, who, others, wording in claims:
            if who not in names or not all(o in names for o in others):
                continue
            diffs = [(o, paired_difference(rows, key, who, o)) for o in others]
            if any(d is None for _, d in diffs):
                continue
            holds = all(d[0] < 0 for _, d in diffs if d is not None)
            sig = all(d[0] + d[1] < 0 for _, d in diffs if d is not None)
            against = any(d[0] - d[1] > 0 for _, d in diffs if d is not None)
            if holds:
                verdict = "holds, significantly" if sig else "holds in direction (not significant)"
            else:
                verdict = (
                    "does NOT hold, significantly" if against else "does not hold (not significant)"
                )
            scale, unit, digits = _PAIRED_FORMAT[key]
            detail = "; ".join(
                f"{who} - {o}: {scale * d[0]:+.{digits}f} ± {scale * d[1]:.{digits}f}{unit}"
                for o, d in diffs
                if d is not None
            )
            lines.append(f"- {wording}: **{verdict}** ({key}: {detail})")
        lines.append("")
    return lines


def _fmt(v: Any, key: str) -> str:
    if isinstance(v, tuple):
        mean, ci = v
        if not np.isfinite(mean):
            return "n/a"
        pct = key in {"C_UGV", "C_red", "IG", "eta_useful", "TDR"}
        scale = 100.0 if pct else 1.0
        digits = (
            1 if pct or key in {"t_75", "T_prio", "O_oracle", "E_oracle", "P_det_oracle"} else 2
        )
        if key in {"E", "E_base", "E_threat", "P_det"}:
            digits = 3
        text = f"{scale * mean:.{digits}f}"
        if np.isfinite(ci):
            text += f" ± {scale * ci:.{digits}f}"
        return text
    if isinstance(v, float):
        return "n/a" if not np.isfinite(v) else f"{v:.1f}"
    return str(v)


def table_markdown(
    spec: ExperimentSpec,
    summary: dict[str, dict[str, Any]],
    rows: list[dict[str, Any]] | None = None,
) -> str:
    lines = [f"# {spec.name}: {spec.trials} paired trials", ""]
    paper = PAPER_TABLES.get(spec.table or "")
    if paper:
        cols = paper["columns"]
        lines += ["Ours (mean ± 95% CI) | paper", ""]
        lines.append(
            "| condition | "
            + " | ".join(f"{c} (ours)" for c in cols)
            + " | "
            + " | ".join(f"{c} (paper)" for c in cols)
            + " |"
        )
        lines.append("|---" * (1 + 2 * len(cols)) + "|")
        for c in spec.conditions:
            s = summary[c.name]
            ours = [_fmt(s.get(k, math.nan), k) for k in cols]
            theirs = [str(v) for v in paper["rows"].get(c.name, ["-"] * len(cols))]
            lines.append(f"| {c.name} | " + " | ".join(ours) + " | " + " | ".join(theirs) + " |")
        lines.append("")
    keys = list(METRIC_KEYS)
    lines.append("All metrics (mean ± 95% CI; C_UGV, C_red, IG, eta_useful, TDR in %):")
    lines.append("")
    lines.append(
        "| condition | n | " + " | ".join(keys) + " | n_75 [%] | CVaR_90 [1/s] | reached [%] |"
    )
    lines.append("|---" * (len(keys) + 5) + "|")
    for c in spec.conditions:
        s = summary[c.name]
        lines.append(
            f"| {c.name} | {s['n']} | "
            + " | ".join(_fmt(s[k], k) for k in keys)
            + f" | {s['n_75']:.0f} | {s['CVaR_90']:.5f} | {100 * s['reached']:.0f} |"
        )
    if rows:
        lines += ["", *_paired_lines(spec, rows)]
    return "\n".join(lines) + "\n"


def write_results(result: ExperimentResult, *, plots: bool = True) -> None:
    out, spec, rows = result.out, result.spec, result.rows
    fields = [k for k in rows[0] if k != "cum_exposure"] if rows else []
    tmp = out / "results.csv.part"
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    os.replace(tmp, out / "results.csv")
    summary = summarise(rows, spec)
    _write_atomic(out / "table.md", table_markdown(spec, summary, rows))
    if plots and rows:
        from gcs.experiments.plots import plot_experiment

        plot_experiment(spec, rows, out)


# ---- CLI ------------------------------------------------------------------------------------


def add_parser(sub: Any) -> None:
    import argparse

    p = sub.add_parser(
        "experiment",
        help="run one of the paper's experiments (paired Monte Carlo trials)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", help="exposure | reward | coordination | scalability, or a TOML file")
    p.add_argument("--trials", type=int, help="override the file's trial count")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    p.add_argument("--dask", metavar="ADDRESS", help="run trials on a Dask scheduler")
    p.add_argument("--out", type=Path, help="output folder (default runs/experiment-NAME)")
    p.add_argument("--fresh", action="store_true", help="ignore finished trials in --out")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=_main)


def _main(a: Any) -> int:
    from missions import experiment_names, experiment_path

    if a.name.endswith(".toml") or os.sep in a.name:
        path = Path(a.name)
    else:
        if a.name not in experiment_names():
            raise ValidationError(
                f"unknown experiment {a.name!r} (shipped: {', '.join(experiment_names())}; "
                "or give a .toml file)"
            )
        path = experiment_path(a.name)
    spec = load_experiment(path)
    if a.trials is not None:
        if a.trials < 1:
            raise ValidationError("--trials must be >= 1")
        spec = replace(spec, trials=a.trials)
    if a.workers < 1:
        raise ValidationError("--workers must be >= 1")
    out = a.out or Path("runs") / f"experiment-{spec.name}"
    if a.fresh and (out / "trials").exists():
        for f in (out / "trials").glob("*.json"):
            f.unlink()
    from tqdm import tqdm

    bar = tqdm(total=None, unit="trial", file=sys.stderr, dynamic_ncols=True, desc=f"{spec.name}")

    def progress(done: int, total: int) -> None:
        if bar.total != total:
            bar.reset(total=total)
        bar.n = done
        bar.refresh()

    t0 = time.perf_counter()
    result = run_experiment(
        spec, out, workers=a.workers, dask_address=a.dask, progress=progress, plots=not a.no_plots
    )
    bar.close()
    print((out / "table.md").read_text())
    print(
        f"{result.ran} trial runs done, {result.reused} reused from {out}/trials, "
        f"{time.perf_counter() - t0:.0f} s; results: {out}/results.csv, {out}/table.md"
    )
    return 0
