"""Belief benchmark (issue 19): the cost of one look in the measurement-likelihood belief
(planners.bayes: the conjugate cell update, association, hits and misses of every track in
range, the density of undetected zones, k_tau repaints) against the paper's belief (its
coverage update and threat painting) in the same run, on the default 5 km world, with 0, 100
and 500 candidate zones (false-alarm tracks) over the grid; and the two beliefs' memory."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from benchmarks.common import time_call
from planners.bayes import BayesianBelief
from planners.belief import ExposureBelief, Footprint, Threat
from planners.sensor import SensorModel

SENSOR = SensorModel(
    p_d_nadir=0.8, p_d_edge=0.5, false_alarms_per_km2=0.5, sigma_obs=0.3, position_sigma_m=20.0,
    confidence_true=0.85, confidence_false=0.4,
)  # fmt: skip


def _layers_bytes(b: ExposureBelief) -> int:
    return sum(v.nbytes for v in vars(b).values() if isinstance(v, np.ndarray))


def run(*, progress: bool = True) -> dict[str, Any]:
    from planners.worldgen import generate_world

    terrain = generate_world(seed=0)
    g = terrain.grid
    x0, y0, x1, y1 = g.bounds_xy
    rng = np.random.default_rng(0)
    mu, sigma = terrain.prior_log_mean(math.log(0.003)), terrain.prior_log_sigma()
    looks: list[tuple[float, float, Footprint, Any, Threat]] = []
    for _ in range(200):  # 200 m footprints uniform over the grid, each with one detection
        x, y = float(rng.uniform(x0 + 300, x1 - 300)), float(rng.uniform(y0 + 300, y1 - 300))
        fp = Footprint.disc(g, x, y, 200.0)
        assert fp is not None
        obs = mu[fp.rows, fp.cols] + rng.normal(0, 0.3, fp.mask.shape)
        det = Threat(len(looks), x + 30.0, y - 20.0, 150.0, 8.0)
        looks.append((x, y, fp, obs, det))
    out: dict[str, Any] = {"benchmark": "belief", "world": terrain.source, "cells": g.rows * g.cols}

    def paper_pass() -> ExposureBelief:
        b = ExposureBelief(g, mu, sigma)
        for _, _, fp, obs, det in looks:
            b.observe(fp, obs)
            b.add_threat(det)
        return b

    t_paper, paper = time_call(paper_pass, repeat=3)
    out["paper_look_us"] = 1e6 * t_paper / len(looks)
    for n_tracks in (0, 100, 500):
        seed_tracks = [
            Threat(2**31 + i, float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)), 200.0, 6.0)
            for i in range(n_tracks)
        ]

        def bayes_pass(seed_tracks: list[Threat] = seed_tracks) -> BayesianBelief:
            b = BayesianBelief(g, mu, sigma, sensor=SENSOR)
            for t in seed_tracks:  # candidates put up by earlier looks' false alarms
                b.look(t.x_m, t.y_m, 0.0, (t,), (0.4,))
            for x, y, fp, obs, det in looks:
                b.observe(fp, obs)
                b.look(x, y, 200.0, (det,), (0.8,))
            return b

        def setup_only(seed_tracks: list[Threat] = seed_tracks) -> BayesianBelief:
            b = BayesianBelief(g, mu, sigma, sensor=SENSOR)
            for t in seed_tracks:
                b.look(t.x_m, t.y_m, 0.0, (t,), (0.4,))
            return b

        t_all, bayes = time_call(bayes_pass, repeat=3)
        t_setup, _ = time_call(setup_only, repeat=3)
        per_look = max(t_all - t_setup, 0.0) / len(looks)
        out[f"bayes_look_us_{n_tracks}_tracks"] = 1e6 * per_look
        out[f"bayes_vs_paper_look_{n_tracks}_tracks"] = per_look / (t_paper / len(looks))
        out[f"tracks_{n_tracks}"] = len(bayes.tracks)
        if progress:
            print(
                f"{n_tracks:4d} candidates: {1e6 * per_look:7.0f} us a look "
                f"({per_look / (t_paper / len(looks)):.2f} x the paper's)"
            )
    out["paper_layers_mb"] = _layers_bytes(paper) / 1e6
    out["bayes_layers_mb"] = _layers_bytes(bayes) / 1e6
    out["bayes_vs_paper_memory"] = out["bayes_layers_mb"] / out["paper_layers_mb"]
    return out
