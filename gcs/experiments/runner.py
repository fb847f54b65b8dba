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
    road_mapping = 2             # 2: tracks and paths keep their land's class (PARAMETERS.md);
                                 # 1: they are road, as in the first experiments' worlds
    # osm = "path/to/file.osm.pbf" and bbox = [south, west, north, east] instead

    [experiment.trial]           # how each trial is drawn
    start_goal_m = [2000.0, 3000.0]   # straight-line UGV start-goal distance range [m]; the
                                      # default gives the static baseline T ~350 s, the
                                      # paper's (PARAMETERS.md: missions of ~300-400 s)
    uav_spread_m = 600.0              # setup uav_start = "near_ugv": UAVs start uniformly
                                      # within this of the UGV start

    [experiment.setup]           # optional: how trials are drawn and sensed (SetupParams)
    preset = "paper"             # paper (PARAMETERS.md "Experiment setup", the default) or
                                 # v1 (the first experiments' setup, docs/results/v1-setup); any
                                 # field below overrides the preset's
    detection = "overlap"        # overlap: a footprint detects a zone it overlaps; centre
    uav_start = "uniform"        # uniform over the domain | near_ugv
    lambda_over_passable = true  # reward exposure normaliser over passable cells only
    threats_on = "compared"      # >= min_on_route zones on every compared method's initial
                                 # route | exposure: on the exposure-aware prior route only
    threats_clear_of_ends = true # no zone reaches the UGV's start or goal
    threat_radius_m = [150.0, 350.0]
    threat_multiplier = [4.0, 12.0]
    n_threats = 10
    min_on_route = 3

    [experiment.belief]          # optional: BeliefParams fields (planners/belief.py)
    kappa_mu = 0.05

    [experiment.sensing]         # optional
    observed_rate = "base"       # base: footprints report the base log-rate (PARAMETERS.md);
                                 # true: the true log-rate, threat amplification included
    p_d_nadir = 1.0              # and any field of the sensor model (planners.sensor,
    false_alarms_per_km2 = 0.0   # docs/missions.md "Sensor model"); the defaults: noise-free

    [experiment.sharing]         # optional: how observations reach the controller (sim.local)
    delay_s = 0.0                # fixed delay [s]
    jitter_s = 0.0               # plus an exponential delay of this mean [s]
    loss = 0.0                   # each observation lost with this probability, [0, 1)

    [[condition]]                # one or more; every field but name is optional
    name = "Soft-regional"
    method = "exposure"          # exposure | semantic | static | oracle
    uavs = 3
    reward = "gated"             # gated | weighted_entropy | additive | multiplicative
    regime = "soft"              # none | sampling_bias | soft | hard
    replan_belief_change = 0.1   # the controller's belief-change trigger (0: off)
    semantic_threat_cost = 20.0  # terrain-semantic: risk per beta inside detected zones
    ipp_params = { budget_m = 6000.0 }  # IppParams fields for this condition (B_i, ...)
    reward_params = { delta_f = 0.1 }   # RewardParams fields for this condition
    sensor = { sigma_obs = 0.3 }        # sensor model fields for this condition
    sharing = { delay_s = 5.0 }         # sharing fields for this condition
    belief_model = "paper"       # paper | bayes (planners.bayes: weighs looks with the sensor)
    bayes = { confirm_weight = 0.5 }    # BayesParams fields for this condition ("bayes")

Each trial draws, from ``numpy.random.default_rng([seed, k])``: the UGV start and goal (road
cells of the largest passable component, their distance in ``start_goal_m``), the UAV initial
poses, and the ground truth (:func:`sim.world.sample_ground_truth`: at least ``min_on_route``
threat zones on the UGV's initial route on the prior, and with ``threats_on = "compared"`` on
the time-optimal route the terrain-semantic method starts on too). Every condition of trial k
sees that same draw.

A run writes into its output folder: ``trials/<condition>__<k>.json`` per finished trial (so an
interrupted run resumes where it stopped), ``experiment.json`` (what ran), ``environment.json``
(Python and library versions: rows are bit-identical for one seed on the same versions; other
numpy/scipy/numba releases may differ in the last digits, and a trial then in its course),
``results.csv`` (one row per trial and condition),
``table.md`` (ours beside the paper's, with 95% confidence intervals), and PNG plots. A
robustness sweep (conditions that differ from a noise-free one only by one sensor or sharing
field: :mod:`gcs.experiments.robustness`) writes ``robustness.md`` and ``robustness.png``
instead of the per-condition pictures.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs.experiments.report import ExperimentResult, write_atomic, write_results
from gcs.experiments.robustness import sweep_of, write_sweep
from gcs.experiments.spec import V1_SETUP, Condition, ExperimentSpec
from gcs.experiments.trial import run_trial_condition
from planners.errors import ValidationError
from planners.sensor import SensorModel
from sim.local import SharingParams


def _trial_file(out: Path, condition: Condition, k: int) -> Path:
    return out / "trials" / f"{condition.slug}__{k:04d}.json"


def _job(spec: ExperimentSpec, condition: Condition, k: int, out: str) -> tuple[str, int, float]:
    row = run_trial_condition(spec, condition, k)
    write_atomic(_trial_file(Path(out), condition, k), json.dumps(row))
    return condition.name, k, float(row["wall_s"])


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
    write_atomic(out / "experiment.json", json.dumps(_spec_dict(spec), indent=2))
    write_atomic(out / "environment.json", json.dumps(environment(), indent=2))
    result = ExperimentResult(spec, out, reused=len(jobs) - len(todo))
    done = 0
    if progress:
        progress(0, len(todo))
    if dask_address is not None:
        from distributed import Client, as_completed

        # the workers may be other machines: they return rows and this process writes them
        # into out/trials (a worker's disk is not the client's)
        with Client(dask_address) as client:  # type: ignore[no-untyped-call]
            futures = {
                client.submit(run_trial_condition, spec, c, k, pure=False): (c, k) for c, k in todo
            }
            for fut in as_completed(list(futures)):  # type: ignore[no-untyped-call]
                c, k = futures[fut]
                row = fut.result()  # re-raises a worker's failure
                write_atomic(_trial_file(out, c, k), json.dumps(row))
                done += 1
                if progress:
                    progress(done, len(todo))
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
    # a robustness sweep's dozens of conditions: E and C_red against each axis say what the
    # per-condition pictures would (robustness.md, robustness.png)
    sweep = sweep_of(spec) is not None
    write_results(result, plots=plots and not sweep)
    if sweep:
        write_sweep(result.out, spec, result.rows, plots=plots)
    return result


def environment() -> dict[str, Any]:
    """What the numbers depend on beyond the experiment file: Python, the numeric libraries,
    the machine (written as ``environment.json`` beside the results; the same code and seeds
    on other library versions may differ in the last bits, and trials then in their course)."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    libs: dict[str, str | None] = {}
    for name in ("outrider", "numpy", "scipy", "numba", "osmnx", "shapely", "pyproj"):
        try:
            libs[name] = version(name)
        except PackageNotFoundError:
            libs[name] = None
    simd: list[str] | None = None
    try:  # numpy's SIMD loops by CPU: rows differ in the last bits between these
        import numpy as np

        simd = list(np.show_config(mode="dicts")["SIMD Extensions"]["found"])
    except (KeyError, TypeError, ValueError):
        simd = None
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "numpy_simd": simd,
        "packages": libs,
    }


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
    if "setup" not in stored:  # written before [experiment.setup] existed: the v1 setup ran
        stored["setup"] = json.loads(json.dumps(dataclasses.asdict(V1_SETUP)))
    if "road_mapping" not in stored:  # written before road_mapping existed: tracks were road
        stored["road_mapping"] = None if stored.get("osm") else 1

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

    skip = ("conditions", "belief", "setup", "sensor", "sharing")
    d = {k: v for k, v in spec.__dict__.items() if k not in skip}
    d["belief"] = dataclasses.asdict(spec.belief)
    d["setup"] = dataclasses.asdict(spec.setup)
    if spec.sensor != SensorModel():  # (noise-free: as every experiment before it was stored)
        d["sensor"] = dataclasses.asdict(spec.sensor)
    if spec.sharing != SharingParams():
        d["sharing"] = dataclasses.asdict(spec.sharing)
    if spec.osm is not None:  # trials on an OSM world depend on how its tags were mapped
        from planners.osm import TAG_MAPPING_VERSION  # heavy: osmnx (OSM worlds only)

        d["osm_mapping_version"] = TAG_MAPPING_VERSION
    d["conditions"] = [
        {
            "name": c.name,
            "method": c.method.value,
            "uavs": c.uavs,
            "reward": c.reward.value,
            "regime": c.regime.value,
            "replan_belief_change": c.replan_belief_change,
            "semantic_threat_cost": c.semantic_threat_cost,
            "ipp_params": dict(c.ipp_params),
            "reward_params": dict(c.reward_params),
            **({"sensor": dict(c.sensor_params)} if c.sensor_params else {}),
            **({"sharing": dict(c.sharing_params)} if c.sharing_params else {}),
            **({"belief_model": c.belief_model} if c.belief_model != "paper" else {}),
            **({"bayes": dict(c.bayes_params)} if c.bayes_params else {}),
        }
        for c in spec.conditions
    ]
    return d


# ---- summaries ------------------------------------------------------------------------------
