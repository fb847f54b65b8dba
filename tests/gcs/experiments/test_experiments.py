"""Experiment files and the runner: validation, outputs, resume, workers and Dask agree."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.controller import Method
from gcs.experiments.report import METRIC_KEYS, paired_difference, summarise, table_markdown
from gcs.experiments.runner import run_experiment
from gcs.experiments.spec import (
    V1_SETUP,
    Condition,
    ExperimentSpec,
    SetupParams,
    load_experiment,
)
from gcs.experiments.trial import load_terrain, run_trial_full, setup_trial
from missions import experiment_names, experiment_path
from planners.coordination import Regime
from planners.errors import ValidationError
from planners.sensor import SensorModel
from planners.terrain import TerrainClass
from planners.ugv import Route, UgvPlanner
from sim.local import SharingParams

V1_EXPERIMENTS = {
    "coordination", "exposure", "exposure_sensed", "reward", "reward_sensed", "reward_tuned",
    "reward_tuning", "scalability",
}  # fmt: skip

# experiments of fewer trials than the paper's 100: a calibration, and the robustness sweeps (45
# conditions a world; their CIs say what 20 paired trials can)
SHORT = {"calibration": 20, "robustness_preview": 20, "robustness": 20, "robustness_confirm": 20}

TINY = ExperimentSpec(
    name="tiny",
    conditions=(
        Condition("Static", method=Method.STATIC, uavs=0),
        Condition("Hard", uavs=2, regime=Regime.HARD),
    ),
    trials=2,
    seed=1,
    table="coordination",
    world_size_m=1500.0,
    start_goal_m=(600.0, 900.0),
    uav_spread_m=200.0,
)


def test_per_condition_reward_parameters_reach_the_controller(tmp_path: Path) -> None:
    f = tmp_path / "e.toml"
    f.write_text(
        "[experiment]\nname = 'x'\n[[condition]]\nname = 'a'\nreward = 'additive'\n"
        "reward_params = { corridor_width_m = 400, additive_weights = [2, 1, 0] }\n"
        "replan_belief_change = 0\nsemantic_threat_cost = 0.5\n"
        "ipp_params = { budget_m = 4000, n_samples = 60 }\n"
    )
    cond = load_experiment(f).conditions[0]
    assert dict(cond.reward_params) == {
        "additive_weights": (2.0, 1.0, 0.0),
        "corridor_width_m": 400.0,
    }
    spec = replace(TINY, conditions=(replace(cond, uavs=1),), trials=1)
    _, ctl, *_ = run_trial_full(spec, spec.conditions[0], 0)
    assert ctl.config.reward.corridor_width_m == 400.0
    assert ctl.config.reward.additive_weights == (2.0, 1.0, 0.0)
    assert ctl.config.replan_belief_change == 0.0 and ctl.belief_replans == 0
    assert ctl.config.semantic_threat_cost == 0.5
    assert ctl.config.ipp.budget_m == 4000.0 and ctl.config.ipp.n_samples == 60


def test_shipped_experiment_files_load() -> None:
    assert {"exposure", "reward", "coordination", "scalability"} <= set(experiment_names())
    for name in experiment_names():
        spec = load_experiment(experiment_path(name))
        tuning = 30 if "tuning" in name else None  # tuning trials, seed 1
        assert spec.trials == SHORT.get(name, tuning or 100)
        if tuning:
            assert spec.seed == 1
        assert spec.conditions
        if name in V1_EXPERIMENTS:  # they made docs/results: the first setup, stated in the file
            assert spec.setup == V1_SETUP
            assert spec.road_mapping == 1  # and the world they ran on (tracks are road)
    assert load_experiment(experiment_path("calibration")).seed not in (0,)  # not evaluation


def test_the_setup_table_and_its_presets(tmp_path: Path) -> None:
    f = tmp_path / "e.toml"
    f.write_text("[experiment]\nname = 'x'\n[[condition]]\nname = 'a'\n")
    assert load_experiment(f).setup == SetupParams()  # the paper setup by default
    f.write_text(
        "[experiment]\nname = 'x'\n[experiment.setup]\npreset = 'v1'\ndetection = 'overlap'\n"
        "threat_radius_m = [100, 200]\n[[condition]]\nname = 'a'\n"
    )
    setup = load_experiment(f).setup
    assert setup == replace(V1_SETUP, detection="overlap", threat_radius_m=(100.0, 200.0))


def test_the_world_table_sets_the_road_mapping(tmp_path: Path) -> None:
    f = tmp_path / "e.toml"
    f.write_text("[experiment]\nname = 'x'\n[[condition]]\nname = 'a'\n")
    assert load_experiment(f).road_mapping == 2  # PARAMETERS.md's, by default
    assert load_experiment(f, ["experiment.world.road_mapping=1"]).road_mapping == 1
    f.write_text(
        "[experiment]\nname = 'x'\n[experiment.world]\nosm = 'a.osm'\n[[condition]]\nname = 'a'\n"
    )
    assert load_experiment(f).road_mapping is None  # an OSM world is mapped by planners.osm
    t1, t2 = load_terrain(replace(TINY, road_mapping=1)), load_terrain(TINY)
    road1, road2 = t1.classes == TerrainClass.ROAD, t2.classes == TerrainClass.ROAD
    assert road2.sum() < road1.sum() and not (road2 & ~road1).any()


def test_the_paper_setup_draws_trials_as_parameters_md_says() -> None:
    """UAVs uniform over the domain; zones clear of the start and goal and crossing the
    initial route of each method compared; detection on overlap."""
    spec = replace(
        TINY,
        conditions=(Condition("Semantic", method=Method.SEMANTIC), Condition("Exposure")),
        trials=3,
        uav_spread_m=200.0,
    )
    terrain = load_terrain(spec)
    g = terrain.grid
    x0, y0, x1, y1 = g.bounds_xy
    far = 0
    for k in range(3):
        s = setup_trial(spec, terrain, k, 6)
        assert s.truth.detection == "overlap"
        sx, sy = g.cell_to_world(*s.start)
        for x, y, yaw in s.uav_poses:
            assert x0 <= x <= x1 and y0 <= y <= y1 and -np.pi <= yaw <= np.pi
            far += np.hypot(x - sx, y - sy) > 200.0
        k_factor = s.truth.threat_factor()
        assert k_factor[s.start] == 1.0 and k_factor[s.goal] == 1.0
        assert len(s.truth.zones_on(s.initial_route)) >= 3
        fastest = UgvPlanner(terrain.speed_fraction(), g.cell_size_m).plan(
            s.start, s.goal, np.zeros(g.shape)
        )
        assert isinstance(fastest, Route) and len(s.truth.zones_on(fastest.cells)) >= 3
    assert far > 6  # of 18: not all beside the UGV
    v1 = replace(spec, setup=V1_SETUP)
    for k in range(3):
        s = setup_trial(v1, terrain, k, 6)
        sx, sy = g.cell_to_world(*s.start)
        assert all(np.hypot(x - sx, y - sy) <= 200.0 + 1e-9 for x, y, _ in s.uav_poses)
        assert s.truth.detection == "centre"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[experiment]\nname = 'x'\n", "condition"),
        ("[experiment]\nname = 'x'\ntrials = 0\n[[condition]]\nname='a'\n", r"experiment\.trials"),
        (
            "[experiment]\nname = 'x'\n[[condition]]\nname='a'\nregime='anarchy'\n",
            r"condition\[0\].*unknown",
        ),
        (
            "[experiment]\nname = 'x'\n[[condition]]\nname='a'\nuavs='three'\n",
            r"condition\[0\]\.uavs",
        ),
        ("[experiment]\nname = 'x'\ncolour = 1\n[[condition]]\nname='a'\n", "colour"),
        ("[experiment\nname = 'x'\n", "not valid TOML"),
        (
            "[experiment]\nname = 'x'\n[experiment.belief]\nkappa = 1\n[[condition]]\nname='a'\n",
            r"experiment\.belief: unknown key\(s\) kappa \(known: .*kappa_mu",
        ),
        (
            "[experiment]\nname = 'x'\n[experiment.belief]\nkappa_mu = 2.0\n"
            "[[condition]]\nname='a'\n",
            r"experiment\.belief: .*kappa_mu",
        ),
        (
            "[experiment]\nname = 'x'\n[[condition]]\nname='a'\nreward_params = {w_q = 1}\n",
            r"condition\[0\]\.reward_params: unknown key\(s\) w_q \(known: .*delta_f",
        ),
        (
            "[experiment]\nname = 'x'\n[[condition]]\nname='a'\nreward_params = {delta_f = 2}\n",
            r"condition\[0\]\.reward_params: .*delta_f",
        ),
        (
            "[experiment]\nname = 'x'\n[[condition]]\nname='a'\nipp_params = {n_samples = 1.5}\n",
            r"condition\[0\]\.ipp_params\.n_samples: must be an integer",
        ),
        (
            "[experiment]\nname = 'x'\n[[condition]]\nname='a'\nreplan_belief_change = -1\n",
            r"condition\[0\]\.replan_belief_change: must be >= 0",
        ),
        (
            "[experiment]\nname = 'x'\n[experiment.sensing]\nobserved_rate = 'x'\n"
            "[[condition]]\nname='a'\n",
            r"experiment\.sensing\.observed_rate: must be one of base, true",
        ),
        (
            "[experiment]\nname = 'x'\n[experiment.setup]\npreset = 'v2'\n"
            "[[condition]]\nname='a'\n",
            r"experiment\.setup\.preset: must be one of paper, v1",
        ),
        (
            "[experiment]\nname = 'x'\n[experiment.setup]\ndetection = 'nadir'\n"
            "[[condition]]\nname='a'\n",
            r"experiment\.setup: detection must be one of overlap, centre",
        ),
        (
            "[experiment]\nname = 'x'\n[experiment.setup]\nthreat_radius_m = [300, 100]\n"
            "[[condition]]\nname='a'\n",
            r"experiment\.setup: .*radius_m",
        ),
        (
            "[experiment]\nname = 'x'\n[experiment.setup]\nthreats_clear_of_ends = 1\n"
            "[[condition]]\nname='a'\n",
            r"experiment\.setup\.threats_clear_of_ends: expected true or false",
        ),
        (
            "[experiment]\nname = 'x'\n[experiment.setup]\nzones = 3\n[[condition]]\nname='a'\n",
            r"experiment\.setup: unknown key\(s\) zones",
        ),
        (
            "[experiment]\nname = 'x'\n[experiment.world]\nroad_mapping = 3\n"
            "[[condition]]\nname='a'\n",
            r"experiment\.world\.road_mapping: must be 1 or 2, got 3",
        ),
        (
            "[experiment]\nname = 'x'\n[experiment.world]\nosm = 'a.osm'\nroad_mapping = 2\n"
            "[[condition]]\nname='a'\n",
            r"experiment\.world\.road_mapping: sets the procedural world's road mapping",
        ),
    ],
)
def test_bad_experiment_files_name_file_and_key(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValidationError, match=match) as exc:
        load_experiment(f)
    assert "bad.toml" in str(exc.value)


@pytest.mark.slow
def test_run_writes_results_resumes_and_parallel_runs_agree(tmp_path: Path) -> None:
    out = tmp_path / "serial"
    res = run_experiment(TINY, out, plots=True)
    assert res.ran == 4 and res.reused == 0
    with (out / "results.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and {r["condition"] for r in rows} == {"Static", "Hard"}
    table = (out / "table.md").read_text()
    assert "| Hard |" in table and "(paper)" in table
    for png in ("cumulative_exposure.png", "metrics.png", "trial_hard.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    # an interrupted run resumes: delete one trial file, the rest is reused
    (out / "trials" / "hard__0001.json").unlink()
    again = run_experiment(TINY, out, plots=False)
    assert again.ran == 1 and again.reused == 3
    # finished trials of a different experiment are not mixed in: a clear error, nothing run
    changed = replace(TINY, conditions=(TINY.conditions[0], replace(TINY.conditions[1], uavs=1)))
    with pytest.raises(ValidationError, match=r"different experiment \(differs in: conditions\)"):
        run_experiment(changed, out, plots=False)
    assert len(list((out / "trials").glob("*.json"))) == 4
    # ... but more trials of the same one are (the trial count is not part of the identity)
    assert run_experiment(replace(TINY, trials=1), out, plots=False).reused == 2
    # two worker processes compute the same trials
    par = run_experiment(TINY, tmp_path / "par", workers=2, plots=False)
    key = lambda r: (r["condition"], r["trial"])  # noqa: E731
    for a, b in zip(sorted(res.rows, key=key), sorted(par.rows, key=key), strict=True):
        assert (a["O"], a["E"], a["C_red"], a["replans"]) == (
            b["O"],
            b["E"],
            b["C_red"],
            b["replans"],
        )


@pytest.mark.slow
def test_dask_local_cluster_runs_the_same_trials(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    distributed = pytest.importorskip("distributed")
    import os

    spec = replace(TINY, trials=2)
    serial = run_experiment(spec, tmp_path / "serial", plots=False)
    elsewhere = tmp_path / "worker-disk"
    elsewhere.mkdir()
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        # the workers stand in for other machines: their working folder is not the client's,
        # so a relative --out means another place to them
        with distributed.Client(cluster) as c:
            c.run(os.chdir, str(elsewhere))
        monkeypatch.chdir(tmp_path)
        remote = run_experiment(
            spec, Path("dask"), dask_address=cluster.scheduler_address, plots=False
        )
    # the client wrote the trials: nothing landed on the "workers' disk"
    assert len(list((tmp_path / "dask" / "trials").glob("*.json"))) == len(serial.rows)
    assert list(elsewhere.iterdir()) == []
    # two worker processes, the trials spread over them: every row identical to the local run
    key = lambda r: (r["condition"], r["trial"])  # noqa: E731
    assert sorted(map(key, serial.rows)) == sorted(map(key, remote.rows))
    local = {key(r): r for r in serial.rows}
    for r in remote.rows:
        a, b = local[key(r)], r
        assert set(a) == set(b)
        for k in a:
            if k == "wall_s":  # how long it took: the one field that is not a result
                continue
            same = a[k] == b[k] or (
                isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])
            )
            assert same, (key(r), k, a[k], b[k])
    saved = json.loads((tmp_path / "dask" / "experiment.json").read_text())
    assert saved["name"] == "tiny"


def test_a_sensor_that_measures_the_hazard_lets_the_belief_see_undetected_threats() -> None:
    """observed_rate = "true": inside a threat zone the footprint's log-rates are raised by
    ln(multiplier) even though no UAV flew over the zone's centre."""
    from sim.local import FleetParams, LocalFleet

    spec = load_experiment(experiment_path("exposure_sensed"))
    assert spec.observed_rate == "true" and spec.belief.kappa_mu == 1.0
    terrain = load_terrain(spec)
    setup = setup_trial(spec, terrain, 0, 3)
    t = max(setup.truth.threats, key=lambda z: z.multiplier)
    x, y = t.x_m + 250.0, t.y_m  # the footprint (200 m) overlaps the zone, not its centre
    obs = {}
    for rate in ("base", "true"):
        fleet = LocalFleet(
            terrain.grid, setup.truth, terrain.speed_fraction(), (x, y), [(x, y, 0.0)],
            FleetParams(observed_rate=rate),
        )  # fmt: skip
        (o,) = fleet.step()
        obs[rate] = o
    assert obs["true"].threats == () or all(z.threat_id != t.threat_id for z in obs["true"].threats)
    r, c = terrain.grid.world_to_cell(t.x_m + 0.5 * t.radius_m, t.y_m)
    fp = obs["true"]
    from planners.belief import Footprint

    win = Footprint.disc(terrain.grid, fp.x_m, fp.y_m, fp.radius_m)
    assert win is not None
    i, j = int(r) - win.rows.start, int(c) - win.cols.start
    diff = obs["true"].mu_obs[i, j] - obs["base"].mu_obs[i, j]  # type: ignore[index]
    assert diff == pytest.approx(np.log(t.multiplier), rel=1e-9)


def _rows(values: dict[str, list[float]], key: str = "E") -> list[dict[str, object]]:
    rows = []
    for name, vs in values.items():
        for k, v in enumerate(vs):
            row: dict[str, object] = {m: 1.0 for m in METRIC_KEYS}
            row.update({"condition": name, "trial": k, key: v, "rate": 0.01, "reached_goal": True})
            rows.append(row)
    return rows


def test_paired_differences_and_the_papers_claims_in_the_table() -> None:
    spec = ExperimentSpec(
        name="exposure",
        conditions=(
            Condition("Terrain-semantic", method=Method.SEMANTIC),
            Condition("Exposure-aware"),
        ),
        trials=4,
        table="exposure",
    )
    semantic = [2.0, 3.0, 1.0, 4.0]
    # paired: exposure-aware lower in every trial, although its spread overlaps semantic's
    rows = _rows({"Terrain-semantic": semantic, "Exposure-aware": [v - 0.5 for v in semantic]})
    d = paired_difference(rows, "E", "Exposure-aware", "Terrain-semantic")
    assert d is not None
    mean, ci, lower, n = d
    assert (mean, ci, lower, n) == (-0.5, 0.0, 4, 4)
    text = table_markdown(spec, summarise(rows, spec), rows)
    assert "| Exposure-aware - Terrain-semantic |" in text
    assert "-0.500 ± 0.000 (-20.0%), 4/4" in text
    assert "exposure-aware E below terrain-semantic E" in text
    assert "**holds, significantly**" in text
    # one trial reversed strongly: the mean difference is positive, the claim does not hold
    rows = _rows({"Terrain-semantic": semantic, "Exposure-aware": [1.5, 2.5, 0.5, 8.0]})
    text = table_markdown(spec, summarise(rows, spec), rows)
    assert "**does not hold (not significant)**" in text and "3/4" in text
    # ... and reversed in every trial: significantly against
    rows = _rows({"Terrain-semantic": semantic, "Exposure-aware": [v + 0.5 for v in semantic]})
    text = table_markdown(spec, summarise(rows, spec), rows)
    assert "**does NOT hold, significantly**" in text
    # a trial only one condition ran is not paired
    lone = {"condition": "Exposure-aware", "trial": 9, "O": 1.0, "E": 0.0}
    rows = [*rows, lone]
    d = paired_difference(rows, "E", "Exposure-aware", "Terrain-semantic")
    assert d is not None and d[3] == 4


def test_settings_override_the_file_and_are_validated_like_it(tmp_path: Path) -> None:
    f = tmp_path / "e.toml"
    f.write_text("[experiment]\nname = 'x'\n[[condition]]\nname = 'a'\n[[condition]]\nname = 'b'\n")
    spec = load_experiment(
        f,
        [
            "experiment.setup.threat_radius_m=[100, 250]",
            "experiment.trial.start_goal_m = [1500, 2500]",
            "condition.uavs=2",
            'experiment.setup.detection="centre"',
        ],
    )
    assert spec.setup.threat_radius_m == (100.0, 250.0) and spec.setup.detection == "centre"
    assert spec.start_goal_m == (1500.0, 2500.0)
    assert [c.uavs for c in spec.conditions] == [2, 2]
    assert "--set condition.uavs=2" in spec.source
    for bad, match in (
        ("experiment.trials", "expected KEY=VALUE"),
        ("experiment.setup.detection=centre", "not a TOML value"),
        ("experiment.name.x=1", "name is not a table"),
        ("experiment.setup.detection='nadir'", r"experiment\.setup: detection must be one of"),
        ("experiment.colour=1", "unknown key"),
    ):
        with pytest.raises(ValidationError, match=match):
            load_experiment(f, [bad])


def test_the_environment_names_the_libraries_and_numpys_simd_loops() -> None:
    """What rows depend on beyond the experiment file (environment.json): rows differ in the
    last bits between numpy builds and between the SIMD loops numpy picks for the CPU."""
    import numpy as np

    from gcs.experiments.runner import environment

    env = environment()
    assert env["packages"]["numpy"] == np.__version__
    simd = env["numpy_simd"]
    assert simd is None or (isinstance(simd, list) and all(isinstance(x, str) for x in simd))
    if env["machine"] in ("x86_64", "AMD64"):
        assert simd  # every x86-64 numpy build dispatches on some extension beyond baseline


def test_a_noisy_sensor_reaches_the_trials_and_is_part_of_the_experiments_identity(
    tmp_path: Path,
) -> None:
    """[experiment.sensing] takes the sensor model's fields and a condition's ``sensor`` table
    overrides them; the trials run with it (false alarms reach the controller as detections of
    their own ids, and the metrics count the real zones only); a noise-free experiment's stored
    identity is what it always was, a noisy one's names its sensor."""
    from gcs.experiments.runner import _spec_dict
    from sim.sensor import FALSE_ALARM_ID0

    f = tmp_path / "e.toml"
    f.write_text(
        "[experiment]\nname = 'x'\n[experiment.sensing]\np_d_nadir = 0.8\nsigma_obs = 0.3\n"
        "[[condition]]\nname = 'a'\n"
        "[[condition]]\nname = 'b'\nsensor = { false_alarms_per_km2 = 40.0, p_d_nadir = 0.6 }\n"
    )
    spec = load_experiment(f)
    a, b = spec.conditions
    assert spec.sensor_of(a) == SensorModel(p_d_nadir=0.8, sigma_obs=0.3)
    assert spec.sensor_of(b) == SensorModel(p_d_nadir=0.6, sigma_obs=0.3, false_alarms_per_km2=40.0)
    assert "sensor" not in _spec_dict(TINY) and "sensor" not in _spec_dict(TINY)["conditions"][0]
    d = _spec_dict(spec)
    assert d["sensor"]["p_d_nadir"] == 0.8 and d["conditions"][1]["sensor"]["p_d_nadir"] == 0.6
    noisy = replace(
        TINY,
        conditions=(replace(TINY.conditions[1], sensor_params=(("false_alarms_per_km2", 40.0),)),),
        trials=1,
    )
    row, ctl, *_ = run_trial_full(noisy, noisy.conditions[0], 0)
    _, ctl0, *_ = run_trial_full(TINY, TINY.conditions[1], 0)
    assert any(t >= FALSE_ALARM_ID0 for t in ctl.detected)
    assert not any(t >= FALSE_ALARM_ID0 for t in ctl0.detected)
    assert row["detected"] <= len(ctl.detected) and math.isfinite(row["E"])
    # late sharing: nothing reaches the controller before its delay
    late = replace(
        TINY,
        conditions=(replace(TINY.conditions[1], sharing_params=(("delay_s", 20.0),)),),
        trials=1,
    )
    assert late.sharing_of(late.conditions[0]) == SharingParams(delay_s=20.0)
    assert _spec_dict(late)["conditions"][0]["sharing"] == {"delay_s": 20.0}
    _, ctl_late, *_ = run_trial_full(late, late.conditions[0], 0)
    assert ctl_late.detected and min(ctl_late.detected.values()) >= 20.0
    assert min(ctl0.detected.values()) < 20.0
    for text, message in (
        (
            "[[condition]]\nname = 'a'\nsensor = {p_d_edge = 2}",
            r"\[0\]\.sensor\.p_d_edge must be in",
        ),
        ("[[condition]]\nname = 'a'\nsensor = {pd = 2}", r"\[0\]\.sensor: unknown key\(s\) pd"),
        (
            "[experiment.sensing]\nsigma_obs = -1\n[[condition]]\nname = 'a'",
            r"experiment\.sensing\.sigma_obs must be",
        ),
        ("[[condition]]\nname = 'a'\nsharing = {loss = 1.5}", r"\[0\]\.sharing\.loss must be in"),
        (
            "[experiment.sharing]\ndelay = 3\n[[condition]]\nname = 'a'",
            r"experiment\.sharing: unknown",
        ),
    ):
        f.write_text("[experiment]\nname = 'x'\n" + text + "\n")
        with pytest.raises(ValidationError, match=message):
            load_experiment(f)


def test_a_condition_chooses_the_bayesian_belief_which_takes_false_alarms_as_candidates(
    tmp_path: Path,
) -> None:
    """``belief_model = "bayes"`` in a condition: its trials weigh every look with the
    condition's sensor model; a zone the false alarms put up is a candidate (k_eff below its
    multiplier) until looks confirm or refute it; the experiment's identity names the belief
    only when it is not the paper's."""
    from gcs.experiments.runner import _spec_dict
    from planners.bayes import BayesianBelief
    from sim.sensor import FALSE_ALARM_ID0

    f = tmp_path / "e.toml"
    f.write_text(
        "[experiment]\nname = 'x'\n[[condition]]\nname = 'a'\n"
        "[[condition]]\nname = 'b'\nbelief_model = 'bayes'\n"
    )
    spec = load_experiment(f)
    assert [c.belief_model for c in spec.conditions] == ["paper", "bayes"]
    d = _spec_dict(spec)["conditions"]
    assert "belief_model" not in d[0] and d[1]["belief_model"] == "bayes"
    sensor = (("false_alarms_per_km2", 2.0), ("p_d_nadir", 0.8), ("p_d_edge", 0.6))
    cond = replace(TINY.conditions[1], sensor_params=sensor, belief_model="bayes")
    noisy = replace(TINY, conditions=(cond,), trials=1)
    row, ctl, *_ = run_trial_full(noisy, cond, 0)
    assert isinstance(ctl.belief, BayesianBelief) and math.isfinite(row["E"])
    belief = ctl.belief
    alarms = [t for i, t in belief.tracks.items() if i >= FALSE_ALARM_ID0]
    assert alarms and belief.counts["misses"] > 0
    assert any(t.p_exists < 0.05 for t in alarms)  # refuted by later looks
    # the zones in k_tau are weighted by their existence: k_eff = 1 + P (k - 1)
    for z in belief.threats:
        t = belief.tracks[z.threat_id]
        assert z.multiplier == pytest.approx(1 + t.p_exists * (t.multiplier - 1), rel=0.06)
    # a track counts as detected once believed more likely than not: real zones did, and
    # far fewer false alarms than the sensor made
    assert row["detected"] >= 1
    believed = sum(i >= FALSE_ALARM_ID0 for i in ctl.detected)
    assert believed < len(alarms) / 2, (believed, len(alarms))
    f.write_text("[experiment]\nname = 'x'\n[[condition]]\nname = 'a'\nbelief_model = 'kalman'\n")
    with pytest.raises(ValidationError, match=r"\[0\]\.belief_model: must be one of paper, bayes"):
        load_experiment(f)
