"""The paper's evaluation metrics (Sec. IV-A, PARAMETERS.md "Metrics"), on the ground truth.

Per trial (:func:`trial_metrics`), from the executed UGV trajectory sampled at fixed steps,
the true exposure field, what each UAV observed and when, and the belief's entropy:

* ``T`` the mission time, ``E = sum lambda_true dt`` along the executed trajectory,
  ``E_base`` the same with threat multipliers set to 1, ``E_threat = E - E_base``,
  ``O = T + beta E``, ``P_det = 1 - exp(-E)``; ``rate = E / T`` (for CVaR);
* ``C_UGV``: the share of the executed trajectory's cells observed by any UAV by the end;
  ``t_75`` the first time that share (of the final trajectory's cells, observed so far)
  reaches 75% (NaN if never);
* ``C_red``: the share of the observed area observed by more than one UAV;
* ``IG``: the total entropy reduction of the belief as a share of its initial total;
* ``eta_useful``: of the entropy reduction in relevant cells (within ``d_prio`` of the executed
  trajectory, or inside a true threat zone), the share in cells observed by exactly one UAV;
* ``TDR``: of the priority threats (zones within ``d_prio`` of the executed trajectory), the
  share detected before the UGV first came within ``d_prio`` of them; ``T_prio`` the mean
  detection time of the priority threats that were detected (NaN if none).

Across trials (:func:`cvar`): ``CVaR_90`` of the mean exposure rate, the mean of ``E / T`` over
the worst 10% of trials.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from planners.belief import Threat
from planners.distance import distance_to
from planners.grid import Grid

__all__ = ["TrialMetrics", "cvar", "trial_metrics"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TrialMetrics:
    T: float
    E: float
    E_base: float
    E_threat: float
    O: float  # noqa: E741 - the paper's symbol
    P_det: float
    rate: float
    C_UGV: float
    t_75: float
    C_red: float
    IG: float
    eta_useful: float
    TDR: float
    T_prio: float
    n_prio: int
    reached_goal: bool

    def as_dict(self) -> dict[str, float | int | bool]:
        return asdict(self)


def _zone_distance(x: FloatArray, y: FloatArray, t: Threat) -> FloatArray:
    """Distance from points to a threat zone (0 inside)."""
    return np.asarray(np.maximum(np.hypot(x - t.x_m, y - t.y_m) - t.radius_m, 0.0))


def trial_metrics(
    *,
    grid: Grid,
    times_s: FloatArray,
    ugv_xy: FloatArray,
    dt_s: float,
    true_rate: FloatArray,
    base_rate: FloatArray,
    threats: Sequence[Threat],
    first_seen_s: FloatArray,
    seen_by: NDArray[np.int16] | None,
    entropy_initial: FloatArray,
    entropy_final: FloatArray,
    detections_s: dict[int, float],
    beta_s: float,
    d_prio_m: float = 300.0,
    reached_goal: bool = True,
) -> TrialMetrics:
    """The per-trial metrics of the module docstring.

    times_s, ugv_xy : the UGV's position at the end of each step of ``dt_s`` seconds.
    first_seen_s : per cell, when any UAV first observed it (inf = never).
    seen_by : ``(N, rows, cols)`` how often each UAV observed each cell (None: no UAVs).
    """
    t = np.asarray(times_s, dtype=float)
    xy = np.asarray(ugv_xy, dtype=float).reshape(-1, 2)
    T = float(t[-1]) if t.size else 0.0
    if xy.size:
        r, c = grid.world_to_cell(xy[:, 0], xy[:, 1], clip=True)
        E = float(true_rate[r, c].sum() * dt_s)
        E_base = float(base_rate[r, c].sum() * dt_s)
    else:
        r = c = np.empty(0, dtype=np.intp)
        E = E_base = 0.0
    # the executed trajectory's distinct cells, in order of first visit
    flat = r * grid.cols + c
    _, first_idx = np.unique(flat, return_index=True)
    traj_cells = flat[np.sort(first_idx)]
    seen_t = first_seen_s.ravel()[traj_cells] if traj_cells.size else np.empty(0)
    C_UGV = float(np.mean(np.isfinite(seen_t))) if seen_t.size else 0.0
    t_75 = math.nan
    if seen_t.size:
        order = np.sort(seen_t)
        k = int(math.ceil(0.75 * seen_t.size)) - 1
        if np.isfinite(order[k]):
            t_75 = float(order[k])
    if seen_by is not None and seen_by.shape[0] > 0:
        observers = (seen_by > 0).sum(axis=0)
        observed = observers > 0
        C_red = float((observers > 1).sum() / max(1, observed.sum()))
    else:
        observers = np.zeros(grid.shape, dtype=int)
        observed = np.zeros(grid.shape, dtype=bool)
        C_red = 0.0
    h0 = float(entropy_initial.sum())
    gain = np.maximum(entropy_initial - entropy_final, 0.0)
    IG = float(gain.sum() / h0) if h0 > 0 else 0.0
    # relevant cells: near the executed trajectory or inside a true threat zone
    rows, cols = np.mgrid[0 : grid.rows, 0 : grid.cols]
    relevant = np.zeros(grid.shape, dtype=bool)
    if xy.size:
        on = np.zeros(grid.shape, dtype=bool)
        on[r, c] = True
        d = distance_to(on, grid.cell_size_m)
        relevant |= d <= d_prio_m
    cx, cy = grid.cell_to_world(rows, cols)
    for th in threats:
        relevant |= np.hypot(cx - th.x_m, cy - th.y_m) <= th.radius_m
    useful = gain[relevant & (observers >= 1)].sum()
    eta = float(gain[relevant & (observers == 1)].sum() / useful) if useful > 0 else math.nan
    # priority threats and their detection
    prio, detected_before, det_times = 0, 0, []
    for th in threats:
        if not xy.size:
            break
        dist = _zone_distance(xy[:, 0], xy[:, 1], th)
        near = np.flatnonzero(dist <= d_prio_m)
        if near.size == 0:
            continue
        prio += 1
        reached_at = float(t[near[0]])
        det = detections_s.get(th.threat_id)
        if det is not None:
            det_times.append(det)
            if det < reached_at:
                detected_before += 1
    TDR = detected_before / prio if prio else math.nan
    T_prio = float(np.mean(det_times)) if det_times else math.nan
    return TrialMetrics(
        T=T,
        E=E,
        E_base=E_base,
        E_threat=E - E_base,
        O=T + beta_s * E,
        P_det=1.0 - math.exp(-E),
        rate=E / T if T > 0 else 0.0,
        C_UGV=C_UGV,
        t_75=t_75,
        C_red=C_red,
        IG=IG,
        eta_useful=eta,
        TDR=TDR,
        T_prio=T_prio,
        n_prio=prio,
        reached_goal=reached_goal,
    )


def cvar(values: Sequence[float], tail: float = 0.10) -> float:
    """Mean of the worst (largest) ``tail`` share of ``values`` (at least one value)."""
    v = np.sort(np.asarray(values, dtype=float))[::-1]
    if v.size == 0:
        return math.nan
    k = max(1, int(math.ceil(tail * v.size)))
    return float(v[:k].mean())
