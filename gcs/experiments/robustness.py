"""Robustness sweeps: where the paper's claims survive a noisy sensor and late, lossy sharing.

An experiment is a sweep when some of its conditions differ from a *nominal* one only by their
``sensor`` or ``sharing`` table (one imperfection at a time, at some levels). A *series* is the
conditions of one method, regime, belief, team and reward; its nominal is the one without
overrides. Each other condition of the series is a point on an *axis* (the fields it sets, e.g.
``p_d`` for ``p_d_nadir`` and ``p_d_edge`` set alike) at a *level* (their value).

:func:`sweep_markdown` writes, per axis and level, E, the mission time T and C_red (mean +- 95 %
CI) of every series and the paired differences that answer the questions (trial k of every
condition is the same world and the same noise draws' seeds):

* the cost of the imperfection: each series against its own nominal;
* Table II's claim (the exposure-aware method lowers E against the static baseline): each
  series against the static condition;
* the belief: a "bayes" series against the "paper" one of the same regime;
* Table IV's claim (soft regional coordination lowers C_red against none): a soft series
  against the "none" one of the same belief;

and a summary of where each claim holds significantly (the 95 % CI of the paired difference
below 0), in direction only, or is reversed. :func:`plot_sweep` draws E, T and C_red against
each axis (``robustness.png``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.controller import Method
from gcs.experiments.report import ci95, paired_difference, write_atomic
from gcs.experiments.spec import Condition, ExperimentSpec

__all__ = ["SweepPoint", "plot_sweep", "sweep_markdown", "sweep_of", "write_sweep"]

# what an axis is called, by the fields its conditions set
AXIS_NAMES: dict[frozenset[str], str] = {
    frozenset({"sensor.p_d_nadir", "sensor.p_d_edge"}): "p_d",
    frozenset({"sensor.p_d_nadir"}): "p_d at nadir",
    frozenset({"sensor.false_alarms_per_km2"}): "false alarms [1/km^2]",
    frozenset({"sensor.sigma_obs"}): "sigma_obs",
    frozenset({"sensor.position_sigma_m"}): "position error [m]",
    frozenset({"sharing.delay_s"}): "delay [s]",
    frozenset({"sharing.loss"}): "loss",
}


_BASELINES = (Method.STATIC, Method.ORACLE)  # no UAVs: no sensing to be imperfect


@dataclass(frozen=True)
class SweepPoint:
    condition: str
    series: str  # e.g. "paper, soft"
    belief: str
    regime: str
    axis: str | None  # None: the series' nominal
    keys: tuple[str, ...]
    level: float | None


def _series_key(c: Condition) -> tuple[Any, ...]:
    return (
        c.method, c.regime, c.belief_model, c.bayes_params, c.uavs, c.reward, c.reward_params,
        c.ipp_params,
    )  # fmt: skip


def sweep_of(spec: ExperimentSpec) -> list[SweepPoint] | None:
    """The experiment's sweep points, or None if it is not a sweep (see the module docstring)."""
    series: dict[tuple[Any, ...], list[Condition]] = {}
    for c in spec.conditions:
        if c.method in _BASELINES or c.uavs == 0:
            continue
        series.setdefault(_series_key(c), []).append(c)
    points: list[SweepPoint] = []
    for conds in series.values():
        nominal = [c for c in conds if not c.sensor_params and not c.sharing_params]
        if len(nominal) != 1 or len(conds) < 2:
            continue
        first = conds[0]
        belief = first.belief_model
        if first.bayes_params:
            belief += " (" + " ".join(f"{k} {v:g}" for k, v in first.bayes_params) + ")"
        label = f"{belief}, {first.regime.value}"
        scouting = {c.method for c in spec.conditions if c.method not in _BASELINES and c.uavs}
        if len(scouting) > 1:
            label = f"{conds[0].method.value} {label}"
        for c in conds:
            fields = {f"sensor.{k}": v for k, v in c.sensor_params}
            fields |= {f"sharing.{k}": v for k, v in c.sharing_params}
            values = {float(v) for v in fields.values() if isinstance(v, (int, float))}
            if fields and len(values) != 1:
                continue  # not one level of one axis (several values, or a range)
            keys = tuple(sorted(fields))
            axis = AXIS_NAMES.get(frozenset(keys), " = ".join(keys)) if keys else None
            points.append(
                SweepPoint(
                    c.name, label, c.belief_model, c.regime.value, axis, keys,
                    values.pop() if values else None,
                )
            )  # fmt: skip
    if not any(p.axis is not None for p in points):
        return None
    return points


def _nominal_level(spec: ExperimentSpec, keys: Iterable[str]) -> float:
    key = next(iter(keys))
    table, name = key.split(".", 1)
    return float(getattr(spec.sensor if table == "sensor" else spec.sharing, name))


def _axes(spec: ExperimentSpec, points: list[SweepPoint]) -> dict[str, list[float]]:
    """Each axis and its levels, the nominal's included, ascending."""
    axes: dict[str, set[float]] = {}
    for p in points:
        if p.axis is not None and p.level is not None:
            axes.setdefault(p.axis, {_nominal_level(spec, p.keys)}).add(p.level)
    return {a: sorted(v) for a, v in axes.items()}


def _at(
    points: list[SweepPoint], spec: ExperimentSpec, series: str, axis: str, level: float
) -> SweepPoint | None:
    """The condition of ``series`` at ``level`` of ``axis`` (its nominal at the nominal level)."""
    for p in points:
        if p.series == series and p.axis == axis and p.level == level:
            return p
    if _nominal_level(spec, _keys(points, axis)) != level:
        return None
    return next((p for p in points if p.series == series and p.axis is None), None)


_PCT = {"C_red"}
_DIGITS = {"C_red": 1, "T": 1}


def _fmt_mean(rows: list[dict[str, Any]], cond: str, key: str) -> str:
    mean, ci = ci95(
        float(r[key]) for r in rows if r["condition"] == cond and r.get(key) is not None
    )
    if not math.isfinite(mean):
        return "n/a"
    s = 100.0 if key in _PCT else 1.0
    d = _DIGITS.get(key, 3)
    return f"{s * mean:.{d}f} ± {s * ci:.{d}f}" if math.isfinite(ci) else f"{s * mean:.{d}f}"


def _fmt_diff(rows: list[dict[str, Any]], key: str, a: str, b: str) -> str:
    pd = paired_difference(rows, key, a, b)
    if pd is None:
        return "n/a"
    mean, ci, lower, n = pd
    s = 100.0 if key in _PCT else 1.0
    d = _DIGITS.get(key, 3)
    unit = " pt" if key in _PCT else " s" if key == "T" else ""
    ref, _ = ci95(float(r[key]) for r in rows if r["condition"] == b and r.get(key) is not None)
    rel = f" ({100 * mean / ref:+.0f}%)" if ref and math.isfinite(ref) and key not in _PCT else ""
    ci_text = f" ± {s * ci:.{d}f}" if math.isfinite(ci) else ""
    return f"{s * mean:+.{d}f}{ci_text}{unit}{rel}, {lower}/{n}"


def _names(
    points: list[SweepPoint], spec: ExperimentSpec, series: list[str], axis: str, level: float
) -> dict[str, str | None]:
    out = {}
    for s in series:
        p = _at(points, spec, s, axis, level)
        out[s] = None if p is None else p.condition
    return out


def _diff_or_dash(rows: list[dict[str, Any]], key: str, a: str | None, b: str | None) -> str:
    return "-" if a is None or b is None or a == b else _fmt_diff(rows, key, a, b)


def _verdict(rows: list[dict[str, Any]], key: str, a: str | None, b: str | None) -> str:
    if a is None or b is None:
        return "-"
    pd = paired_difference(rows, key, a, b)
    if pd is None or not math.isfinite(pd[1]):
        return "n/a"
    mean, ci = pd[0], pd[1]
    if mean + ci < 0:
        return "holds"
    if mean - ci > 0:
        return "**reversed**"
    return "direction" if mean < 0 else "not seen"


def _pairs(points: list[SweepPoint]) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """(bayes, paper) series of the same regime; (soft, none) series of the same belief."""
    info = {p.series: (p.belief, p.regime) for p in points}
    beliefs = [
        (a, b)
        for a, (ba, ra) in info.items()
        for b, (bb, rb) in info.items()
        if ba == "bayes" and bb == "paper" and ra == rb
    ]
    # the same belief: its label, parameters included (the series' name less its regime)
    same = {s: s.rsplit(", ", 1)[0] for s in info}
    regimes = [
        (a, b)
        for a, (_, ra) in info.items()
        for b, (_, rb) in info.items()
        if ra == "soft" and rb == "none" and same[a] == same[b]
    ]
    return beliefs, regimes


def sweep_markdown(spec: ExperimentSpec, rows: list[dict[str, Any]]) -> str:
    """The sweep's report (module docstring); '' if the experiment is not a sweep."""
    points = sweep_of(spec)
    if not points or not rows:
        return ""
    static = next((c.name for c in spec.conditions if c.method is Method.STATIC), None)
    series = list(dict.fromkeys(p.series for p in points))
    soft = [s for s in series if s.endswith("soft")]
    belief_pairs, regime_pairs = _pairs(points)
    axes = _axes(spec, points)
    levels_nominal = {a: _nominal_level(spec, _keys(points, a)) for a in axes}
    lines = [
        f"# {spec.name}: where the claims survive ({spec.trials} paired trials)",
        "",
        "Per axis and level (ascending, the nominal's included): E, the mission time T and "
        "C_red, mean ± 95 % CI; "
        "paired differences A - B (mean ± 95 % CI, relative to B, and in how many trials A was "
        "lower). Series: belief, coordination regime.",
        "",
    ]
    summary = ["## Where the claims hold", ""]
    head = ["axis", "level"]
    if static:
        head += [f"Table II ({s})" for s in soft]
    head += [f"Table IV ({a.split(',')[0]})" for a, _ in regime_pairs]
    head += [f"bayes < paper on E ({b.split(', ')[1]})" for b, _ in belief_pairs]
    summary += ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for axis, levels in axes.items():
        lines += [f"## {axis}", ""]
        for key in ("E", "T", "C_red"):
            cols = [f"{s}: {key}" for s in series]
            cols += [f"{s} - nominal" for s in series]
            if key == "E" and static:
                cols += [f"{s} - static" for s in soft]
            pairs = regime_pairs if key == "C_red" else belief_pairs
            cols += [f"{a} - {b}" for a, b in pairs]
            lines += [f"| {axis} | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
            for level in levels:
                at = _names(points, spec, series, axis, level)
                nominal = _names(points, spec, series, axis, levels_nominal[axis])
                cells = [_fmt_mean(rows, n, key) if n else "-" for n in (at[s] for s in series)]
                cells += [_diff_or_dash(rows, key, at[s], nominal[s]) for s in series]
                if key == "E" and static:
                    cells += [_diff_or_dash(rows, key, at[s], static) for s in soft]
                cells += [_diff_or_dash(rows, key, at[a], at[b]) for a, b in pairs]
                lines.append(f"| {level:g} | " + " | ".join(cells) + " |")
            lines.append("")
        for level in levels:
            at = _names(points, spec, series, axis, level)
            cells = [axis, f"{level:g}"]
            if static:
                cells += [_verdict(rows, "E", at[s], static) for s in soft]
            cells += [_verdict(rows, "C_red", at[a], at[b]) for a, b in regime_pairs]
            cells += [_verdict(rows, "E", at[a], at[b]) for a, b in belief_pairs]
            summary.append("| " + " | ".join(cells) + " |")
    summary += [
        "",
        "holds: the paired 95 % CI is below 0; direction: the mean is, the CI is not; not seen: "
        "the mean is not below 0; reversed: the CI is above 0. Table II: exposure-aware E below "
        "the static baseline's; Table IV: soft regional C_red below no coordination's.",
        "",
    ]
    return "\n".join(lines[:4] + summary + lines[4:])


def _keys(points: list[SweepPoint], axis: str) -> tuple[str, ...]:
    return next(p.keys for p in points if p.axis == axis)


def write_sweep(
    out: Path, spec: ExperimentSpec, rows: list[dict[str, Any]], *, plots: bool = True
) -> None:
    """``robustness.md`` (and ``robustness.png`` with ``plots``) of a sweep into ``out``."""
    text = sweep_markdown(spec, rows)
    if text:
        write_atomic(out / "robustness.md", text)
    if plots:
        plot_sweep(spec, rows, out / "robustness.png")


def plot_sweep(spec: ExperimentSpec, rows: list[dict[str, Any]], path: Path) -> bool:
    """E and C_red (mean, 95 % CI) against each axis, one line per series, the static
    baseline's E dashed; False (nothing drawn) if the experiment is not a sweep."""
    points = sweep_of(spec)
    if not points or not rows:
        return False
    import matplotlib.pyplot as plt  # heavy

    from gcs.experiments.plots import save_figure

    axes = _axes(spec, points)
    series = list(dict.fromkeys(p.series for p in points))
    static = next((c.name for c in spec.conditions if c.method is Method.STATIC), None)
    kinds = {p.series: (p.belief, p.regime) for p in points}
    fig, grid = plt.subplots(
        3, len(axes), figsize=(3.3 * len(axes), 9.0), constrained_layout=True, squeeze=False
    )
    colours = {"paper": "tab:blue", "bayes": "tab:orange"}
    for j, (axis, levels) in enumerate(axes.items()):
        for i, key in enumerate(("E", "T", "C_red")):
            ax = grid[i][j]
            scale = 100.0 if key in _PCT else 1.0
            for s in series:
                xs, ms, cs = [], [], []
                for level in levels:
                    p = _at(points, spec, s, axis, level)
                    if p is None:
                        continue
                    m, ci = ci95(float(r[key]) for r in rows if r["condition"] == p.condition)
                    if math.isfinite(m):
                        xs.append(level)
                        ms.append(scale * m)
                        cs.append(scale * ci if math.isfinite(ci) else 0.0)
                belief, regime = kinds[s]
                ax.errorbar(
                    xs, ms, yerr=cs, marker="o", capsize=3, label=s,
                    color=colours.get(belief) if s.startswith(belief + ",") else None,
                    linestyle="-" if regime == "soft" else "--",
                )  # fmt: skip
            if key == "E" and static:
                m, _ = ci95(float(r["E"]) for r in rows if r["condition"] == static)
                ax.axhline(m, color="grey", linestyle=":", label="static")
            ax.set_xlabel(axis)
            ax.set_xticks(levels)
            if j == 0:
                ax.set_ylabel({"E": "E", "T": "T [s]", "C_red": "C_red [%]"}[key])
            ax.grid(alpha=0.3)
    grid[0][0].legend(fontsize=7)
    fig.suptitle(
        f"{spec.name}: E, mission time T and C_red against each imperfection "
        f"(mean, 95 % CI, {spec.trials} trials)"
    )
    save_figure(fig, path)
    return True
