"""Mission benchmark (issue 4): one default trial (500 x 500 grid, 3 UAVs, soft coordination,
gated reward, the whole UGV mission) in the lockstep fleet on one core.

``realtime_factor`` = mission time / wall time of the trial (the target is >= 200). The
breakdown times the controller's parts from its own statistics (planning cycles) so the
figure can be read; the numba compile is excluded by a warm-up trial on a small world, and
the default world is generated before the clock starts (it is made once per process and
shared by every trial of an experiment, so it is not part of a trial's cost).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

from gcs.experiments.spec import Condition, ExperimentSpec
from gcs.experiments.trial import load_terrain, run_trial_condition
from planners.coordination import Regime


def run(*, progress: bool = True, trials: int = 3) -> dict[str, Any]:
    cond = Condition("Soft-regional", regime=Regime.SOFT, uavs=3)
    spec = ExperimentSpec(name="bench-mission", conditions=(cond,), trials=trials, seed=0)
    warm = replace(spec, world_size_m=2000.0, start_goal_m=(800.0, 1200.0))
    run_trial_condition(warm, cond, 0)  # compile everything once
    load_terrain(spec)  # the world, cached for the trials
    rows = []
    for k in range(trials):
        if progress:
            print(f"bench mission: trial {k} ...", flush=True)
        t0 = time.perf_counter()
        row = run_trial_condition(spec, cond, k)
        row["bench_wall_s"] = time.perf_counter() - t0
        rows.append(row)
    mission_s = sum(r["T"] for r in rows)
    wall_s = sum(r["bench_wall_s"] for r in rows)
    return {
        "benchmark": "mission",
        "realtime_factor": mission_s / wall_s,
        "trials": trials,
        "mission_s": [r["T"] for r in rows],
        "wall_s": [r["bench_wall_s"] for r in rows],
        "plan_cycles": [r["plan_cycles"] for r in rows],
        "ms_per_plan_cycle_upper_bound": [
            1e3 * r["bench_wall_s"] / max(1, r["plan_cycles"]) for r in rows
        ],
        "reached_goal": [r["reached_goal"] for r in rows],
        "targets": {"realtime_factor": 200.0},
    }
