"""The headroom check of a world (PARAMETERS.md, "Experiment setup"): can it show the paper's
E_base gain at all?

"Over the trial draws, the route planned on the true base field (no threats) must have at
least 25% less base exposure than the time-optimal route. A world without that headroom cannot
show the paper's E_base gain."

For trials ``k = 0 .. N-1`` of an experiment (the draw of :func:`gcs.experiments.trial.
setup_trial`: start, goal and the ground truth, the same as every condition of the experiment
sees) two routes are planned from start to goal on the experiment's world:

* **time-optimal**: least traversal time T (:class:`~planners.ugv.UgvPlanner` with
  ``beta = 0``). Many routes share the least T (on open land every octile path at one speed
  does), so ties are broken by base exposure: the route is planned on the true base rate with
  ``beta = TIE_BREAK_BETA_S`` (1e-6 s per unit exposure, a cost change of microseconds).
  This makes the time-optimal route the *least exposed* of the fastest ones, so the headroom
  is never inflated by an unlucky tie;
* **base-optimal**: the optimum of ``T + beta E`` on the true base rate ``truth.base_rate``
  (no threats), with the UGV's default beta (PARAMETERS.md: 1500 s per unit exposure). It is
  what a planner that knew the base field exactly would drive.

Both are evaluated with the step model of :meth:`UgvPlanner.evaluate` on the true base rate:
``E_base = sum_j lambda_base(x_j) dt_j`` and ``T = sum_j dt_j``; a route's road share is the
share of its length on ``road`` cells. The base-optimal route minimises ``T + beta E_base``,
so its E_base can exceed the time-optimal one's only by less than ``(T_time - T_opt) / beta``
(never in practice: it is also slower).

Reported, per trial and over all N: the mean E_base of both routes, the **headroom**
``1 - mean(E_base,opt) / mean(E_base,time)`` (ratio of means), the paired mean of the
per-trial gains ``1 - E_base,opt / E_base,time`` with its 95% CI, both routes' T and road
shares, and the verdict against :data:`HEADROOM_MIN` (25%): "can show claim 1" or "cannot show
the paper's E_base gain". :func:`write_headroom` writes ``headroom.json``, ``headroom.md`` and
``headroom.png`` (per-trial E_base, time-optimal vs base-optimal, with the 25% line).
Deterministic: the draws are the experiment's (seeded by ``[seed, k]``), the searches exact.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.experiments.report import ci95, write_atomic
from gcs.experiments.spec import ExperimentSpec
from gcs.experiments.trial import load_terrain, setup_trial
from planners.errors import ValidationError
from planners.terrain import TerrainClass, TerrainMap
from planners.ugv import NoPath, Route, UgvParams, UgvPlanner

__all__ = [
    "HEADROOM_MIN",
    "TIE_BREAK_BETA_S",
    "HeadroomResult",
    "HeadroomTrial",
    "headroom_markdown",
    "measure_headroom",
    "plot_headroom",
    "world_label",
    "write_headroom",
]

HEADROOM_MIN = 0.25
"""The least headroom a world needs to show the paper's E_base gain (PARAMETERS.md)."""
TIE_BREAK_BETA_S = 1e-6
"""beta [s per unit exposure] of the time-optimal route: breaks ties in T by E_base only."""


@dataclass(frozen=True)
class HeadroomTrial:
    """One trial draw: the two routes' base exposure, time, length and road share."""

    trial: int
    start: tuple[int, int]
    goal: tuple[int, int]
    e_base_time: float  # E_base of the time-optimal route
    e_base_opt: float  # E_base of the route planned on the true base field
    t_time_s: float
    t_opt_s: float
    length_time_m: float
    length_opt_m: float
    road_time: float  # share of the route's length on road cells
    road_opt: float

    @property
    def gain(self) -> float:
        """``1 - E_base,opt / E_base,time``: this trial's base-exposure headroom."""
        return 1.0 - self.e_base_opt / self.e_base_time if self.e_base_time > 0 else math.nan


@dataclass(frozen=True)
class HeadroomResult:
    """The headroom check of one experiment's world over its first ``len(trials)`` draws."""

    experiment: str
    world: str  # where the terrain came from, in words
    beta_s: float
    trials: tuple[HeadroomTrial, ...]
    shares: dict[str, float] = field(default_factory=dict)  # the world's class shares
    threshold: float = HEADROOM_MIN

    def _mean(self, key: str) -> float:
        return float(np.mean([getattr(t, key) for t in self.trials]))

    @property
    def e_base_time(self) -> float:
        return self._mean("e_base_time")

    @property
    def e_base_opt(self) -> float:
        return self._mean("e_base_opt")

    @property
    def headroom(self) -> float:
        """``1 - mean(E_base,opt) / mean(E_base,time)``."""
        return 1.0 - self.e_base_opt / self.e_base_time

    @property
    def paired_gain(self) -> tuple[float, float]:
        """Mean and 95% CI half-width of the per-trial gains ``1 - E_opt / E_time``."""
        return ci95(t.gain for t in self.trials)

    @property
    def passes(self) -> bool:
        return self.headroom >= self.threshold

    @property
    def verdict(self) -> str:
        pct, need = 100.0 * self.headroom, 100.0 * self.threshold
        if self.passes:
            return f"headroom {pct:.1f}% >= {need:.0f}%: can show claim 1"
        return f"headroom {pct:.1f}% below {need:.0f}%: cannot show the paper's E_base gain"

    def as_dict(self) -> dict[str, Any]:
        gain, ci = self.paired_gain
        return {
            "experiment": self.experiment,
            "world": self.world,
            "n": len(self.trials),
            "beta_s": self.beta_s,
            "tie_break_beta_s": TIE_BREAK_BETA_S,
            "threshold": self.threshold,
            "e_base_time": self.e_base_time,
            "e_base_opt": self.e_base_opt,
            "headroom": self.headroom,
            "paired_gain": gain,
            "paired_gain_ci95": ci,
            "t_time_s": self._mean("t_time_s"),
            "t_opt_s": self._mean("t_opt_s"),
            "length_time_m": self._mean("length_time_m"),
            "length_opt_m": self._mean("length_opt_m"),
            "road_time": self._mean("road_time"),
            "road_opt": self._mean("road_opt"),
            "passes": self.passes,
            "verdict": self.verdict,
            "shares": dict(self.shares),
            "trials": [{**asdict(t), "gain": t.gain} for t in self.trials],
        }


def world_label(spec: ExperimentSpec) -> str:
    """The experiment's world in words (the OSM file and window, or the procedural seed)."""
    if spec.osm is not None:
        window = "" if spec.bbox is None else " bbox=" + ",".join(f"{v:g}" for v in spec.bbox)
        return f"OpenStreetMap {Path(spec.osm).name}{window}"
    return (
        f"procedural seed={spec.world_seed} size={spec.world_size_m:g} m "
        f"road_mapping={spec.road_mapping}"
    )


def _road_share(route: Route, road: NDArray[np.bool_], cell_size_m: float) -> float:
    steps = route.step_lengths_m(cell_size_m)
    total = float(steps.sum())
    if total <= 0:
        return math.nan
    on_road = road[route.cells[:-1, 0], route.cells[:-1, 1]]
    return float(steps[on_road].sum()) / total


def _plan(planner: UgvPlanner, s: tuple[int, int], g: tuple[int, int], lam: Any) -> Route:
    route = planner.plan(s, g, lam, warm=False)
    if isinstance(route, NoPath):  # start and goal share a component: cannot happen
        raise ValidationError(f"no route {s} -> {g}: {route.reason}")
    return route


def measure_headroom(
    spec: ExperimentSpec,
    trials: int | None = None,
    *,
    terrain: TerrainMap | None = None,
    params: UgvParams | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> HeadroomResult:
    """The headroom check over trials ``0 .. trials-1`` (default: the spec's count) of
    ``spec``'s world and draws; ``params`` is the UGV's (default :class:`UgvParams`)."""
    n = spec.trials if trials is None else trials
    if n < 1:
        raise ValidationError(f"trials must be >= 1, got {n}")
    terrain = load_terrain(spec) if terrain is None else terrain
    params = UgvParams() if params is None else params
    g = terrain.grid
    speed = terrain.speed_fraction()
    road = terrain.classes == int(TerrainClass.ROAD)
    fast = UgvPlanner(speed, g.cell_size_m, UgvParams(params.v_max_m_s, TIE_BREAK_BETA_S))
    safe = UgvPlanner(speed, g.cell_size_m, params)
    max_uavs = max((c.uavs for c in spec.conditions), default=0)
    rows: list[HeadroomTrial] = []
    for k in range(n):
        setup = setup_trial(spec, terrain, k, max_uavs)
        base = setup.truth.base_rate
        routes = [_plan(p, setup.start, setup.goal, base) for p in (fast, safe)]
        time_route, opt_route = (safe.evaluate(r.cells, base) for r in routes)
        rows.append(
            HeadroomTrial(
                trial=k,
                start=setup.start,
                goal=setup.goal,
                e_base_time=time_route.exposure,
                e_base_opt=opt_route.exposure,
                t_time_s=time_route.time_s,
                t_opt_s=opt_route.time_s,
                length_time_m=time_route.length_m(g.cell_size_m),
                length_opt_m=opt_route.length_m(g.cell_size_m),
                road_time=_road_share(time_route, road, g.cell_size_m),
                road_opt=_road_share(opt_route, road, g.cell_size_m),
            )
        )
        if progress is not None:
            progress(k + 1, n)
    shares = {c.key: v for c, v in terrain.shares().items()}
    return HeadroomResult(spec.name, world_label(spec), params.beta_s, tuple(rows), shares)


# ---- outputs -------------------------------------------------------------------------------


def headroom_markdown(result: HeadroomResult) -> str:
    """``headroom.md``: the aggregate, the verdict and the per-trial table."""
    d = result.as_dict()
    gain, ci = result.paired_gain
    ci_text = f" ± {100 * ci:.1f}" if math.isfinite(ci) else ""
    shares = ", ".join(f"{k} {100 * v:.1f}%" for k, v in d["shares"].items() if v > 0)
    lines = [
        f"# Headroom check: {result.experiment} on {result.world}",
        "",
        f"{d['n']} trial draws; time-optimal = least T (ties broken by E_base), base-optimal = "
        f"least T + beta E_base on the true base field (beta = {result.beta_s:g} s), both "
        "evaluated on the true base field (PARAMETERS.md, Experiment setup).",
        "",
        f"**{result.verdict}**",
        "",
        "| | time-optimal | base-optimal |",
        "|---|---|---|",
        f"| mean E_base | {d['e_base_time']:.4f} | {d['e_base_opt']:.4f} |",
        f"| mean T [s] | {d['t_time_s']:.1f} | {d['t_opt_s']:.1f} |",
        f"| mean length [m] | {d['length_time_m']:.0f} | {d['length_opt_m']:.0f} |",
        f"| mean road share [%] | {100 * d['road_time']:.1f} | {100 * d['road_opt']:.1f} |",
        "",
        f"- headroom 1 - mean(E_opt)/mean(E_time): **{100 * result.headroom:.1f}%** "
        f"(needed: {100 * result.threshold:.0f}%)",
        f"- paired mean of per-trial 1 - E_opt/E_time: {100 * gain:.1f}%{ci_text}% (95% CI)",
        f"- world class shares: {shares}",
        "",
        "| trial | E_base time-opt | E_base base-opt | gain [%] | T time-opt [s] | "
        "T base-opt [s] | road time-opt [%] | road base-opt [%] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in result.trials:
        lines.append(
            f"| {t.trial} | {t.e_base_time:.4f} | {t.e_base_opt:.4f} | {100 * t.gain:.1f} | "
            f"{t.t_time_s:.1f} | {t.t_opt_s:.1f} | {100 * t.road_time:.1f} | "
            f"{100 * t.road_opt:.1f} |"
        )
    return "\n".join(lines) + "\n"


def plot_headroom(result: HeadroomResult, path: Path) -> None:
    """Per-trial E_base: time-optimal (x) vs base-optimal (y), with the no-gain diagonal and
    the 25% line ``y = 0.75 x``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gcs.experiments.plots import save_figure  # heavy: matplotlib

    x = np.array([t.e_base_time for t in result.trials])
    y = np.array([t.e_base_opt for t in result.trials])
    fig, ax = plt.subplots(figsize=(5.5, 5.0), constrained_layout=True)
    top = 1.05 * float(max(x.max(), y.max()))
    line = np.array([0.0, top])
    ax.plot(line, line, color="0.5", lw=1, label="no gain")
    ax.plot(
        line,
        (1.0 - result.threshold) * line,
        color="#ee6677",
        ls="--",
        lw=1.2,
        label=f"{100 * result.threshold:.0f}% less E_base",
    )
    ax.scatter(x, y, s=18, color="#4477aa", zorder=3, label="trial")
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.set_aspect("equal")
    ax.set_xlabel("E_base of the time-optimal route")
    ax.set_ylabel("E_base of the route planned on the true base field")
    ax.set_title(
        f"{result.experiment}: headroom {100 * result.headroom:.1f}% ({len(result.trials)} "
        f"trials)\n{result.world}",
        fontsize=9,
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    save_figure(fig, path)


def write_headroom(result: HeadroomResult, out: Path, *, plots: bool = True) -> list[Path]:
    """Write ``headroom.json``, ``headroom.md`` (and ``headroom.png``) into ``out``, each
    whole or not at all; returns the paths written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "headroom.json", out / "headroom.md"]
    write_atomic(paths[0], json.dumps(result.as_dict(), indent=2) + "\n")
    write_atomic(paths[1], headroom_markdown(result))
    if plots:
        paths.append(out / "headroom.png")
        plot_headroom(result, paths[-1])
    return paths
