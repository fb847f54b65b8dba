"""The evaluation metrics on hand-made trajectories and observations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners.belief import Threat
from planners.grid import Grid
from planners.metrics import cvar, trial_metrics

G = Grid(20, 20, 10.0, "EPSG:32632", 500000.0, 5000200.0)


def xy(r: float, c: float) -> tuple[float, float]:
    x, y = G.cell_to_world(r, c)
    return float(x), float(y)


def base_kwargs() -> dict:
    traj = np.array([xy(10, c) for c in range(0, 20)])
    times = np.arange(1, 21, dtype=float)
    rate = np.full(G.shape, 0.01)
    rate[10, 5:10] = 0.05  # a threat zone on the way
    return dict(
        grid=G,
        times_s=times,
        ugv_xy=traj,
        dt_s=1.0,
        true_rate=rate,
        base_rate=np.full(G.shape, 0.01),
        threats=(Threat(7, *xy(10, 7), 25.0, 5.0),),
        first_seen_s=np.full(G.shape, np.inf),
        seen_by=np.zeros((2, *G.shape), dtype=np.int16),
        entropy_initial=np.ones(G.shape),
        entropy_final=np.ones(G.shape),
        detections_s={},
        beta_s=1500.0,
    )


def test_exposure_and_objective() -> None:
    m = trial_metrics(**base_kwargs())
    assert m.T == 20.0
    assert m.E == pytest.approx(15 * 0.01 + 5 * 0.05)
    assert m.E_base == pytest.approx(20 * 0.01)
    assert m.E_threat == pytest.approx(m.E - m.E_base)
    assert m.O == pytest.approx(20.0 + 1500.0 * m.E)
    assert m.P_det == pytest.approx(1 - math.exp(-m.E))
    assert m.rate == pytest.approx(m.E / 20.0)


def test_coverage_redundancy_and_information_gain() -> None:
    kw = base_kwargs()
    first = np.full(G.shape, np.inf)
    first[10, :15] = np.linspace(1, 15, 15)  # 15 of the 20 trajectory cells seen, in order
    seen = np.zeros((2, *G.shape), dtype=np.int16)
    seen[0, 5:15, :10] = 1
    seen[1, 5:15, 5:15] = 1  # overlap on columns 5..9
    h1 = np.ones(G.shape)
    h1[seen.sum(axis=0) > 0] = 0.2
    kw.update(first_seen_s=first, seen_by=seen, entropy_final=h1)
    m = trial_metrics(**kw)
    assert m.C_UGV == pytest.approx(15 / 20)
    assert m.t_75 == pytest.approx(15.0)  # the 15th cell (75% of 20) was seen at t = 15
    observed = (seen.sum(axis=0) > 0).sum()
    assert m.C_red == pytest.approx(10 * 5 / observed)
    assert m.IG == pytest.approx(0.8 * observed / G.rows / G.cols)
    assert 0.0 < m.eta_useful < 1.0


def test_priority_threat_detection() -> None:
    kw = base_kwargs()
    m = trial_metrics(**kw)
    assert m.n_prio == 1 and m.TDR == 0.0 and math.isnan(m.T_prio)
    kw["detections_s"] = {7: 0.5}  # detected before the UGV came within d_prio
    m = trial_metrics(**kw)
    assert m.TDR == 1.0 and m.T_prio == 0.5
    kw["detections_s"] = {7: 19.0}  # too late
    assert trial_metrics(**kw).TDR == 0.0


def test_cvar_is_the_mean_of_the_worst_tail() -> None:
    assert cvar(list(range(1, 101))) == pytest.approx(np.mean(range(91, 101)))
    assert cvar([3.0]) == 3.0
    assert math.isnan(cvar([]))
