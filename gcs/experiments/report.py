"""An experiment's results: per-condition summaries with 95% confidence intervals, paired
differences, the table beside the paper's, results.csv and the plots."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.controller import Method
from gcs.experiments.spec import PAPER_TABLES, ExperimentSpec
from gcs.files import atomic_output
from planners.metrics import cvar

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


@dataclass
class ExperimentResult:
    spec: ExperimentSpec
    out: Path
    rows: list[dict[str, Any]] = field(default_factory=list)
    ran: int = 0
    reused: int = 0


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` (UTF-8) atomically."""
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def ci95(values: Iterable[float]) -> tuple[float, float]:
    """Mean and 95 % confidence half-width of the finite ``values`` (NaN where undefined)."""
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
            s[key] = ci95(float(r[key]) if r[key] is not None else math.nan for r in rs)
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
                s[name] = ci95(ratios)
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
    mean, ci = ci95(d)
    return mean, ci, int(sum(x < 0 for x in d)), len(d)


def _paired_lines(spec: ExperimentSpec, rows: list[dict[str, Any]]) -> list[str]:
    names = [c.name for c in spec.conditions]
    if len(names) < 2 or not rows:
        return []
    means = {
        (c, k): ci95(float(r[k]) for r in rows if r["condition"] == c and r.get(k) is not None)[0]
        for c in names
        for k in PAIRED_KEYS
    }
    lines = [
        "Paired differences A - B over the trials both ran (mean ± 95% CI, the change relative "
        "to B's mean, and in how many trials A was lower"
        + (
            "):"
            if len(names) <= 6
            else "; conditions of the same team size, reward, method, sensor and sharing):"
        ),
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
    # (and, in a robustness sweep, the same sensor and sharing: robustness.md pairs the rest)
    kind = {
        c.name: (c.uavs, c.reward, c.method, c.sensor_params, c.sharing_params)
        for c in spec.conditions
    }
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
    write_atomic(out / "table.md", table_markdown(spec, summary, rows))
    if plots and rows:
        from gcs.experiments.plots import plot_experiment  # heavy: matplotlib

        plot_experiment(spec, rows, out)
