"""Scale benchmark (issue 17): terrain import, UGV replans, and the controller's step cost over
grid sizes 0.25 / 1 / 3.2 / 6.25 M cells and teams of N = 3 / 6 / 12 / 24 UAVs.

* **import**: the whole Liechtenstein extract (24.7 km x 12.5 km, 3.2 M cells at 10 m) as one
  world, uncached (a fresh terrain cache folder) and again from the cache, each in its own
  process (``import_s_large``, ``import_rss_gb_large``, ``import_s_cached``).
* **routing**: :func:`benchmarks.bench_ugv.bench_world` on the large world: our exact A*
  replans after threat detections vs scipy's Dijkstra from the same cell on the same graph
  (``replan_ratio_vs_scipy_large``; costs checked equal).
* **route change**: a UGV route change's whole-grid layers on the large world, ours against the
  numpy/scipy forms they replace, the same floats (checked): the corridor layer (exact EDT and
  exp; scipy's ``distance_transform_edt``), the reward's whole-grid recompute, the UGV cost
  grid (``route_change_large``, ratios).
* **team x grid**: for each grid (procedural 5 km and 10 km, the whole of Liechtenstein,
  procedural 25 km) and each N, one mission in its own process: the trial draw of the paper's
  setup (UAVs uniform over the domain, start-goal 40-60 % of the world's shorter side apart),
  soft coordination, gated reward, ``max_plans_per_step = ceil(1.25 N dt / period)`` (the
  plans due per step and a quarter more: the setting a big team's mission file carries),
  ``mission_s`` of mission in the lockstep fleet, route changes in the step. Timed: each
  ``MissionController.step`` -- exactly what the live GCS calls every 0.5 s -- as p50 / p99 /
  max [ms]; planning cycles missed (a UAV that waited a whole period for others' plans); ms
  per UAV plan; peak RSS of the process (the controller and the lockstep simulator, whose
  per-UAV coverage counts add N x cells x 2 bytes the GCS does not have);
  and the realtime factor of the whole lockstep loop (mission s / wall s).

* **speedup 1**: the 3.2 M x 24 case again, paced as the live GCS steps (one step per 0.5 s of
  wall time, the loop sleeping between steps) with route changes and UAV plans beside the step
  (``route_in_background``, ``plans_in_background``, as ``missions/liechtenstein_country.toml``):
  ``step_p99_ms_n24`` is its step p99 (``step_p99_ms_n24_lockstep`` the unpaced case's).

Ratios are against the 5 km, N = 3 case of the same run (``step_p99_ratio``, ...) and against
scipy for routing. Nothing here is asserted: the figures are reported
(``outrider bench scale --json``).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

GRIDS: dict[str, dict[str, Any]] = {
    "0.25M": {"size_m": 5000.0},
    "1M": {"size_m": 10000.0},
    "3.2M": {"osm": "liechtenstein-2021-10-28.osm.pbf"},
    "6.25M": {"size_m": 25000.0},
}
TEAMS = (3, 6, 12, 24)
ROOT = Path(__file__).resolve().parent.parent


def _osm_path(name: str) -> Path:
    from benchmarks.common import osm_dir

    return osm_dir() / name


def _child(args: list[str], env: dict[str, str] | None = None, timeout: float = 3600.0) -> Any:
    """Run ``python -m benchmarks.bench_scale ARGS`` and return the JSON it prints last."""
    out = subprocess.run(
        [sys.executable, "-m", "benchmarks.bench_scale", *args],
        cwd=ROOT,
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if out.returncode != 0:
        raise RuntimeError(f"bench scale {' '.join(args)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _rss_gb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB on Linux


# ---- in the child processes ------------------------------------------------------------------


def _load(grid: str) -> Any:
    from gcs.worlds import load_world

    g = GRIDS[grid]
    if "osm" in g:
        return load_world(osm_file=_osm_path(g["osm"]), on_warning=lambda m: None)
    return load_world(seed=0, size_m=g["size_m"])


def child_import(grid: str) -> dict[str, Any]:
    t0 = time.perf_counter()
    terrain = _load(grid)
    return {
        "s": time.perf_counter() - t0,
        "rss_gb": _rss_gb(),
        "cells": terrain.grid.rows * terrain.grid.cols,
    }


def child_mission(
    grid: str, n: int, mission_s: float, seed: int = 0, *, paced: bool = False
) -> dict[str, Any]:
    """One mission in the lockstep fleet; ``paced``: at speedup 1 as the live GCS steps (one
    controller step per 0.5 s of wall time, the loop sleeping between them) with the UGV's
    route changes and the UAV plans beside the step (``route_in_background``,
    ``plans_in_background``), else as fast as it goes with them in the step."""
    import numpy as np

    from gcs.controller import ControllerConfig, MissionController
    from gcs.experiments.spec import Condition, ExperimentSpec
    from gcs.experiments.trial import setup_trial
    from planners.coordination import CoordinationParams, Regime
    from sim.local import FleetParams, LocalFleet

    terrain = _load(grid)
    g = terrain.grid
    side = min(g.width_m, g.height_m)
    cond = Condition("scale", regime=Regime.SOFT, uavs=n)
    spec = ExperimentSpec(
        name="bench-scale", conditions=(cond,), trials=1, seed=seed,
        start_goal_m=(0.4 * side, 0.6 * side),
    )  # fmt: skip
    t0 = time.perf_counter()
    setup = setup_trial(spec, terrain, 0, n)
    setup_s = time.perf_counter() - t0
    fleet_params = FleetParams()
    dt = fleet_params.dt_s
    period = 5.0
    cap = math.ceil(1.25 * n * dt / period)  # the plans due per step, and a quarter more
    config = ControllerConfig(
        start_cell=setup.start,
        goal_cell=setup.goal,
        n_uavs=n,
        coordination=CoordinationParams(regime=Regime.SOFT),
        planning_period_s=period,
        max_plans_per_step=cap,
        seed=seed,
        route_in_background=paced,
        plans_in_background=paced,
    )
    ctl = MissionController(terrain, config)
    ux, uy = g.cell_to_world(*setup.start)
    fleet = LocalFleet(
        g, setup.truth, terrain.speed_fraction(), (float(ux), float(uy)),
        list(setup.uav_poses[:n]), fleet_params,
    )  # fmt: skip
    step_ms: list[float] = []
    plans_in_step: list[int] = []
    t_loop = time.perf_counter()
    t = time.perf_counter()
    result = ctl.step(0.0, fleet.telemetry(), [])
    first_step_ms = 1e3 * (time.perf_counter() - t)
    fleet.apply(result)
    replan_ms: list[float] = []
    late = 0  # paced: steps that began after their tick (the loop fell behind)
    while fleet.t < mission_s:
        if paced:  # the step of mission time t at wall time t (the first, t = 0, at t_loop)
            wait = t_loop + fleet.t + dt - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            else:
                late += wait < -dt
        obs = fleet.step()
        replans = ctl.replans
        t = time.perf_counter()
        result = ctl.step(fleet.t, fleet.telemetry(), obs)
        ms = 1e3 * (time.perf_counter() - t)
        step_ms.append(ms)
        plans_in_step.append(len(result.uavs))
        if ctl.replans > replans:
            replan_ms.append(ms)
        fleet.apply(result)
    wall = time.perf_counter() - t_loop
    steps = np.array(step_ms)
    plan_steps = np.array(plans_in_step)
    with_plans = steps[plan_steps > 0]
    plans = int(plan_steps.sum())
    return {
        "grid": grid,
        "cells": g.rows * g.cols,
        "uavs": n,
        "max_plans_per_step": cap,
        "mission_s": fleet.t,
        "setup_s": round(setup_s, 2),
        "first_step_ms": round(first_step_ms, 1),
        "steps": len(step_ms),
        "step_p50_ms": round(float(np.percentile(steps, 50)), 2),
        "step_p99_ms": round(float(np.percentile(steps, 99)), 2),
        "step_max_ms": round(float(steps.max()), 2),
        "plans": plans,
        "ms_per_plan": round(float(with_plans.sum()) / max(1, plans), 2),
        "most_plans_in_a_step": int(plan_steps.max()),
        "missed_cycles": ctl.missed_cycles,
        "plan_wait_max_s": round(ctl.plan_wait_max_s, 2),
        "first_plan_wait_max_s": round(ctl.first_plan_wait_max_s, 2),
        "ugv_replans": len(replan_ms),
        "replan_step_ms_max": round(max(replan_ms), 1) if replan_ms else None,
        "rss_gb": round(_rss_gb(), 3),
        "realtime_factor": round(fleet.t / wall, 2),
        "paced": paced,
        "steps_late": late,
    }


def child_routing(grid: str) -> dict[str, Any]:
    from benchmarks.bench_ugv import bench_world

    terrain = _load(grid)
    r = bench_world(grid, terrain, pairs=2, replan_pairs=1)
    return {k: v for k, v in r.items() if not k.startswith("belief")}


def child_route_change(grid: str, repeat: int = 5) -> dict[str, Any]:
    """A UGV route change's whole-grid layers on ``grid``, ours against the numpy/scipy forms
    they replace (same floats, checked): the corridor layer (exact EDT + exp), the reward's
    whole-grid recompute, the UGV cost grid. Median of ``repeat`` after a warm-up."""
    import numpy as np
    import scipy.ndimage

    from benchmarks.common import time_call
    from gcs.experiments.spec import Condition, ExperimentSpec
    from gcs.experiments.trial import setup_trial
    from planners.coordination import Regime
    from planners.reward import (
        RewardMap,
        RewardParams,
        corridor_relevance,
        normalised_exposure,
        reward,
    )
    from planners.ugv import NoPath, UgvParams, UgvPlanner, cost_per_metre

    terrain = _load(grid)
    g = terrain.grid
    side = min(g.width_m, g.height_m)
    spec = ExperimentSpec(
        name="bench-scale", conditions=(Condition("scale", regime=Regime.SOFT, uavs=3),),
        trials=1, seed=0, start_goal_m=(0.4 * side, 0.6 * side),
    )  # fmt: skip
    setup = setup_trial(spec, terrain, 0, 3)
    speed = terrain.speed_fraction()
    p = UgvParams()
    rng = np.random.default_rng(0)
    lam = 0.003 * np.exp(rng.normal(0.0, 0.6, g.shape))
    planner = UgvPlanner(speed, g.cell_size_m, p)
    route = planner.plan(setup.start, setup.goal, lam)
    if isinstance(route, NoPath):
        raise RuntimeError(f"no route on {grid}: {route.reason}")
    cells = route.cells
    w = RewardParams().corridor_width_m

    def median_ms(fn: Any) -> tuple[float, Any]:
        s, out = time_call(fn, repeat=repeat)
        return 1e3 * s, out

    def corridor_scipy() -> Any:
        off = np.ones(g.shape, dtype=bool)
        off[cells[:, 0], cells[:, 1]] = False
        d = scipy.ndimage.distance_transform_edt(off, sampling=g.cell_size_m)
        return np.exp(-(d * d) / (2.0 * w * w))

    ours_c, P = median_ms(lambda: corridor_relevance(g, cells, w))
    ref_c, P_ref = median_ms(corridor_scipy)
    H = rng.uniform(0.0, 1.0, g.shape)
    passable = terrain.passable()
    rp = RewardParams()
    rmap = RewardMap(g, rp, passable=passable)
    rmap.set_belief(H, lam)
    ours_r, _ = median_ms(lambda: rmap.set_corridor(P))

    def reward_numpy() -> Any:
        lam_bar, _ = normalised_exposure(lam, rp.lambda_quantile, cells=passable)
        return reward(P, H, lam_bar, rp)

    ref_r, R_ref = median_ms(reward_numpy)
    ours_k, cost = median_ms(lambda: cost_per_metre(speed, lam, p))

    def cost_numpy() -> Any:
        with np.errstate(divide="ignore"):
            return np.where(speed > 0.0, (1.0 + p.beta_s * lam) / (p.v_max_m_s * speed), np.inf)

    ref_k, cost_ref = median_ms(cost_numpy)
    return {
        "cells": g.rows * g.cols,
        "route_cells": int(len(cells)),
        "corridor_ms": round(ours_c, 1),
        "corridor_scipy_ms": round(ref_c, 1),
        "corridor_ratio": round(ours_c / ref_c, 3),
        "reward_recompute_ms": round(ours_r, 1),
        "reward_numpy_ms": round(ref_r, 1),
        "reward_ratio": round(ours_r / ref_r, 3),
        "cost_ms": round(ours_k, 1),
        "cost_numpy_ms": round(ref_k, 1),
        "cost_ratio": round(ours_k / ref_k, 3),
        "identical": bool(
            np.array_equal(P, P_ref)
            and np.array_equal(rmap.values, R_ref)
            and np.array_equal(cost, cost_ref)
        ),
    }


# ---- the benchmark -------------------------------------------------------------------------


def run(
    *,
    progress: bool = True,
    mission_s: float = 120.0,
    grids: tuple[str, ...] = tuple(GRIDS),
    teams: tuple[int, ...] = TEAMS,
) -> dict[str, Any]:
    def say(msg: str) -> None:  # on stderr: a quarter of an hour, also with --json
        print(f"bench scale: {msg}", file=sys.stderr, flush=True)

    large = _osm_path(GRIDS["3.2M"]["osm"])
    if not large.is_file():
        raise RuntimeError(f"{large}: the whole-Liechtenstein extract is needed (OUTRIDER_OSM_DIR)")
    out: dict[str, Any] = {"benchmark": "scale", "mission_s": mission_s}
    with tempfile.TemporaryDirectory(prefix="outrider-bench-cache-") as cache:
        env = {"OUTRIDER_CACHE_DIR": cache}
        say("importing the whole Liechtenstein extract (uncached) ...")
        first = _child(["import", "3.2M"], env)
        say(f"  {first['s']:.1f} s, peak {first['rss_gb']:.2f} GB; again from the cache ...")
        again = _child(["import", "3.2M"], env)
        out.update(
            import_s_large=round(first["s"], 2),
            import_rss_gb_large=round(first["rss_gb"], 3),
            import_s_cached=round(again["s"], 3),
            cells_large=first["cells"],
        )
        say(f"  {again['s']:.2f} s cached")
        for grid in grids:
            if grid != "3.2M":
                say(f"making the {grid}-cell world (cached for the cases) ...")
                made = _child(["import", grid], env)
                out.setdefault("procedural_s", {})[grid] = round(made["s"], 2)
        say("UGV replans on the large world vs scipy's Dijkstra ...")
        routing = _child(["routing", "3.2M"], env)
        out["routing_large"] = routing
        out["replan_ratio_vs_scipy_large"] = routing.get("replan_ratio_vs_scipy")
        say("a route change's whole-grid layers on the large world vs numpy/scipy ...")
        change = _child(["route_change", "3.2M"], env)
        out["route_change_large"] = change
        say(f"  corridor {change['corridor_ms']} ms (scipy {change['corridor_scipy_ms']}), reward "
            f"{change['reward_recompute_ms']} ms (numpy {change['reward_numpy_ms']}), cost "
            f"{change['cost_ms']} ms (numpy {change['cost_numpy_ms']}), identical "
            f"{change['identical']}")  # fmt: skip
        rows = []
        for grid in grids:
            for n in teams:
                say(f"mission on {grid} cells with {n} UAVs ({mission_s:.0f} s of mission) ...")
                row = _child(["mission", grid, str(n), str(mission_s)], env)
                say(
                    f"  step p50 {row['step_p50_ms']} ms, p99 {row['step_p99_ms']} ms, "
                    f"{row['ms_per_plan']} ms/plan, missed {row['missed_cycles']}, "
                    f"RSS {row['rss_gb']} GB, realtime x{row['realtime_factor']}"
                )
                rows.append(row)
        paced = None
        if "3.2M" in grids and 24 in teams:
            say(f"the 3.2M x 24 mission at speedup 1, planning beside the step "
                f"({mission_s:.0f} s of wall time) ...")  # fmt: skip
            paced = _child(["mission", "3.2M", "24", str(mission_s), "paced"], env)
            say(f"  step p50 {paced['step_p50_ms']} ms, p99 {paced['step_p99_ms']} ms, "
                f"max {paced['step_max_ms']} ms, late steps {paced['steps_late']}")  # fmt: skip
            out["paced_n24"] = paced
    ref = next((r for r in rows if r["grid"] == "0.25M" and r["uavs"] == 3), None)
    for r in rows:
        if ref is not None:
            r["step_p99_ratio"] = round(r["step_p99_ms"] / ref["step_p99_ms"], 2)
            r["ms_per_plan_ratio"] = round(r["ms_per_plan"] / ref["ms_per_plan"], 2)
    out["table"] = rows
    n24 = next((r for r in rows if r["grid"] == "3.2M" and r["uavs"] == 24), None)
    if n24 is not None:  # step latency as the live GCS has it: paced, at speedup 1
        live = paced or n24
        out.update(
            step_p99_ms_n24=live["step_p99_ms"],
            step_p99_ms_n24_lockstep=n24["step_p99_ms"],
            missed_cycles_n24=max(n24["missed_cycles"], live["missed_cycles"]),
            rss_gb_n24=max(n24["rss_gb"], live["rss_gb"]),
            realtime_factor_n24=n24["realtime_factor"],
        )
    out["targets"] = {
        "import_s_large": 60.0,
        "import_rss_gb_large": 4.0,
        "replan_ratio_vs_scipy_large": 0.15,
        "step_p99_ms_n24": 100.0,
        "missed_cycles_n24": 0,
        "rss_gb_n24": 4.0,
        "realtime_factor_n24": 1.0,
    }
    return out


def plot(result: dict[str, Any], path: Path) -> None:
    """The team x grid table as log-log plots: ms per UAV plan and step p99 against the grid's
    cells (one line per team size), and step p50 against the team size (one line per grid)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    rows = result["table"]
    teams = sorted({r["uavs"] for r in rows})
    grids = sorted({r["cells"] for r in rows})
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for n in teams:
        sel = sorted((r for r in rows if r["uavs"] == n), key=lambda r: r["cells"])
        cells = [r["cells"] for r in sel]
        axes[0].plot(cells, [r["ms_per_plan"] for r in sel], "o-", label=f"N = {n}")
        axes[1].plot(cells, [r["step_p99_ms"] for r in sel], "o-", label=f"N = {n}")
    for c in grids:
        sel = sorted((r for r in rows if r["cells"] == c), key=lambda r: r["uavs"])
        axes[2].plot(
            [r["uavs"] for r in sel], [r["step_p50_ms"] for r in sel], "o-",
            label=f"{c / 1e6:.2f} M cells",
        )  # fmt: skip
    axes[1].axhline(100.0, color="grey", ls="--", lw=1, label="target p99 100 ms")
    titles = ("ms per UAV plan", "controller step p99 [ms]", "controller step p50 [ms]")
    xlabels = ("grid cells", "grid cells", "UAVs (N)")
    for ax, title, xl in zip(axes, titles, xlabels, strict=True):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_title(title)
        ax.set_xlabel(xl)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(
        f"outrider bench scale: {result['mission_s']:.0f} s of mission per case, lockstep, "
        "max_plans_per_step = ceil(1.25 N dt / period)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table_md(result: dict[str, Any]) -> str:
    """The team x grid table (and the top-level figures against their targets) in Markdown."""
    lines = [
        "| grid cells | N | step p50 [ms] | step p99 [ms] | step max [ms] | ms / plan "
        "| plans / step (max) | missed cycles | longest wait [s] | UGV replans | RSS [GB] "
        "| realtime x |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["table"]:
        lines.append(
            f"| {r['cells'] / 1e6:.2f} M | {r['uavs']} | {r['step_p50_ms']} | {r['step_p99_ms']} "
            f"| {r['step_max_ms']} | {r['ms_per_plan']} | {r['most_plans_in_a_step']} "
            f"| {r['missed_cycles']} | {r['plan_wait_max_s']} | {r['ugv_replans']} "
            f"| {r['rss_gb']} | {r['realtime_factor']} |"
        )
    top = ["", "| figure | value | target |", "|---|---|---|"]
    for key, target in result["targets"].items():
        top.append(f"| `{key}` | {result.get(key)} | {target} |")
    return "\n".join(lines + top) + "\n"


def main(argv: list[str]) -> None:
    kind = argv[0]
    if kind == "plot":  # python -m benchmarks.bench_scale plot RESULT.json OUT.png
        plot(json.loads(Path(argv[1]).read_text()), Path(argv[2]))
        return
    if kind == "report":  # python -m benchmarks.bench_scale report RESULT.json DIR
        result = json.loads(Path(argv[1]).read_text())
        out = Path(argv[2])
        out.mkdir(parents=True, exist_ok=True)
        (out / "scale.json").write_text(json.dumps(result, indent=1) + "\n")
        (out / "table.md").write_text(table_md(result))
        plot(result, out / "scale.png")
        return
    if kind == "import":
        res = child_import(argv[1])
    elif kind == "mission":
        res = child_mission(argv[1], int(argv[2]), float(argv[3]), paced="paced" in argv[4:])
    elif kind == "routing":
        res = child_routing(argv[1])
    elif kind == "route_change":
        res = child_route_change(argv[1])
    else:
        raise SystemExit(f"unknown bench scale part {kind!r}")
    print(json.dumps(res))


if __name__ == "__main__":
    main(sys.argv[1:])
