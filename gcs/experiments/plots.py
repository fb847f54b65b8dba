"""Pictures of an experiment: Fig. 4 (cumulative exposure), Fig. 6 (a representative trial's
final reward map with trajectories and threat zones), Fig. 7 (scalability box plots) and bar
charts of the table metrics."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle

from gcs.experiments.trial import run_trial_full
from gcs.files import atomic_output


def save_figure(fig: Any, path: Path) -> None:
    """Write ``fig`` to ``path`` as a PNG (atomically) and close it."""
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def plot_cumulative_exposure(spec: Any, rows: list[dict[str, Any]], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for cond in spec.conditions:
        series = [r["cum_exposure"] for r in rows if r["condition"] == cond.name]
        if not series:
            continue
        n = max(len(s) for s in series)
        # a finished mission keeps its final exposure
        a = np.array([s + [s[-1] if s else 0.0] * (n - len(s)) for s in series], dtype=float)
        t = 10.0 * (np.arange(n) + 1)
        mean = a.mean(axis=0)
        ci = 1.96 * a.std(axis=0, ddof=1) / math.sqrt(len(a)) if len(a) > 1 else np.zeros(n)
        ax.plot(t, mean, label=cond.name)
        ax.fill_between(t, mean - ci, mean + ci, alpha=0.2)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("cumulative exposure E")
    ax.set_title(f"{spec.name}: cumulative UGV exposure (mean, 95% CI, {spec.trials} trials)")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path)


def plot_metric_bars(
    spec: Any,
    rows: list[dict[str, Any]],
    path: Path,
    keys: tuple[str, ...] = ("O", "E", "C_UGV", "C_red", "IG", "TDR"),
) -> None:
    fig, axes = plt.subplots(1, len(keys), figsize=(3.0 * len(keys), 3.6), constrained_layout=True)
    names = [c.name for c in spec.conditions]
    for ax, key in zip(axes, keys, strict=True):
        vals = []
        for n in names:
            v = np.array([r[key] for r in rows if r["condition"] == n], dtype=float)
            vals.append(v[np.isfinite(v)])
        ax.boxplot(vals, tick_labels=[n.replace(" ", "\n") for n in names], showmeans=True)
        ax.set_title(key)
        ax.tick_params(axis="x", labelsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{spec.name}: per-trial metrics ({spec.trials} trials)")
    save_figure(fig, path)


def plot_scalability(spec: Any, rows: list[dict[str, Any]], path: Path) -> None:
    regimes = ["none", "sampling_bias", "soft", "hard"]
    sizes = sorted({int(r["uavs"]) for r in rows})
    keys = (
        ("IG", "information gain [%]", 100.0),
        ("C_red", "redundant coverage [%]", 100.0),
        ("t_75", "t_75 [s]", 1.0),
        ("T_prio", "T_prio [s]", 1.0),
    )
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    colours = dict(zip(regimes, ["#4477aa", "#66ccee", "#228833", "#ee6677"], strict=True))
    for ax, (key, label, scale) in zip(axes.ravel(), keys, strict=True):
        for j, reg in enumerate(regimes):
            data, pos = [], []
            for i, n in enumerate(sizes):
                v = np.array(
                    [scale * r[key] for r in rows if int(r["uavs"]) == n and r["regime"] == reg],
                    dtype=float,
                )
                v = v[np.isfinite(v)]
                if v.size:
                    data.append(v)
                    pos.append(i + (j - 1.5) * 0.18)
            if data:
                bp = ax.boxplot(
                    data, positions=pos, widths=0.15, patch_artist=True, showfliers=False
                )
                for b in bp["boxes"]:
                    b.set_facecolor(colours[reg])
                ax.plot([], [], color=colours[reg], lw=6, label=reg)
        ax.set_xticks(range(len(sizes)), [str(n) for n in sizes])
        ax.set_xlabel("number of UAVs")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{spec.name}: team size x coordination ({spec.trials} trials)")
    save_figure(fig, path)


def plot_trial(spec: Any, condition: Any, k: int, path: Path) -> None:
    """Fig. 6-like: final reward map, UGV route (initial, executed), UAV paths, threat zones."""
    row, controller, log, setup, terrain = run_trial_full(spec, condition, k)
    g = terrain.grid
    x0, y0, x1, y1 = g.bounds_xy
    ext = (0.0, (x1 - x0) / 1e3, 0.0, (y1 - y0) / 1e3)
    fig, ax = plt.subplots(figsize=(7.5, 7.5), constrained_layout=True)
    ax.imshow(np.asarray(controller.rewards.values), cmap="Blues", extent=ext)

    def km(xy: Any) -> tuple[Any, Any]:
        a = np.asarray(xy, dtype=float)
        return (a[:, 0] - x0) / 1e3, (a[:, 1] - y0) / 1e3

    def cells_km(cells: Any) -> tuple[Any, Any]:
        c = np.asarray(cells)
        return (c[:, 1] + 0.5) * g.cell_size_m / 1e3, (g.rows - c[:, 0] - 0.5) * g.cell_size_m / 1e3

    for t in setup.truth.threats:
        detected = t.threat_id in log.detections_s
        ax.add_patch(
            Circle(
                ((t.x_m - x0) / 1e3, (t.y_m - y0) / 1e3),
                t.radius_m / 1e3,
                fill=False,
                ec="red" if detected else "grey",
                lw=1.5,
                ls="-" if detected else "--",
            )
        )
    ax.plot(*cells_km(setup.initial_route), color="#999999", lw=1.5, label="initial UGV route")
    ax.plot(*km(log.ugv_xy), color="#f0c808", lw=2.5, label="executed UGV trajectory")
    for i, path_xy in enumerate(log.uav_xy):
        ax.plot(*km(path_xy), lw=1.0, label=f"UAV {i + 1}")
    ax.set_xlabel("east [km]")
    ax.set_ylabel("north [km]")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(
        f"{spec.name} / {condition.name}, trial {k}: O = {row['O']:.0f} s, "
        f"E = {row['E']:.2f} (red: detected threats)"
    )
    save_figure(fig, path)


def plot_experiment(spec: Any, rows: list[dict[str, Any]], out: Path) -> None:
    plot_cumulative_exposure(spec, rows, out / "cumulative_exposure.png")
    plot_metric_bars(spec, rows, out / "metrics.png")
    if len({int(r["uavs"]) for r in rows}) > 2:
        plot_scalability(spec, rows, out / "scalability.png")
    # Fig. 6: for each condition with UAVs, the trial closest to the condition's mean O
    for cond in spec.conditions:
        rs = [r for r in rows if r["condition"] == cond.name]
        if not rs or int(rs[0]["uavs"]) == 0:
            continue
        mean_o = float(np.mean([r["O"] for r in rs]))
        k = int(min(rs, key=lambda r: abs(r["O"] - mean_o))["trial"])
        plot_trial(spec, cond, k, out / f"trial_{cond.slug}.png")
