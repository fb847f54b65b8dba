"""The headroom check of a world (gcs/experiments/headroom.py, PARAMETERS.md "Experiment
setup"): E_base of the time-optimal route vs the route planned on the true base field."""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.cli.main import main
from gcs.controller import Method
from gcs.experiments.headroom import (
    HEADROOM_MIN,
    HeadroomResult,
    HeadroomTrial,
    headroom_markdown,
    measure_headroom,
    write_headroom,
)
from gcs.experiments.spec import Condition, ExperimentSpec
from gcs.experiments.trial import load_terrain, setup_trial
from planners.errors import ValidationError
from planners.ugv import Route, UgvPlanner

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

SMALL = ExperimentSpec(
    name="small",
    conditions=(Condition("Static", method=Method.STATIC, uavs=0), Condition("Aware", uavs=3)),
    trials=4,
    seed=3,
    world_size_m=1500.0,
    start_goal_m=(600.0, 900.0),
    uav_spread_m=200.0,
)

SMALL_TOML = """\
[experiment]
name = "small"
trials = 4
seed = 3

[experiment.world]
size_m = 1500.0

[experiment.trial]
start_goal_m = [600.0, 900.0]

[[condition]]
name = "Static"
method = "static"
"""


@pytest.fixture(scope="module")
def small() -> HeadroomResult:
    return measure_headroom(SMALL)


def test_the_numbers_are_consistent(small: HeadroomResult) -> None:
    assert [t.trial for t in small.trials] == [0, 1, 2, 3]
    for t in small.trials:
        # the base-optimal route minimises T + beta E_base, the time-optimal one T
        assert 0 < t.e_base_opt <= t.e_base_time + 1e-12
        assert t.t_time_s <= t.t_opt_s + 1e-6
        assert 0.0 <= t.gain < 1.0
        assert 0.0 <= t.road_time <= 1.0 and 0.0 <= t.road_opt <= 1.0
        assert t.length_time_m >= 600.0 and t.length_opt_m >= 600.0
    assert 0.0 <= small.headroom < 1.0
    assert small.e_base_opt <= small.e_base_time
    assert math.isclose(small.headroom, 1 - small.e_base_opt / small.e_base_time)
    gain, ci = small.paired_gain
    assert math.isclose(gain, float(np.mean([t.gain for t in small.trials])))
    assert ci > 0 and math.isfinite(ci)
    assert small.beta_s == 1500.0 and small.world == "procedural seed=0 size=1500 m road_mapping=2"
    assert math.isclose(sum(small.shares.values()), 1.0)


def test_the_routes_are_those_of_the_trial_draws(small: HeadroomResult) -> None:
    """Trial k's start and goal are the experiment's draw; the time-optimal route's T is the
    least T (beta = 0), the base-optimal route's E_base is its own evaluation's."""
    terrain = load_terrain(SMALL)
    planner = UgvPlanner(terrain.speed_fraction(), terrain.grid.cell_size_m)
    for t in small.trials[:2]:
        setup = setup_trial(SMALL, terrain, t.trial, 3)
        assert (setup.start, setup.goal) == (t.start, t.goal)
        fastest = planner.plan(setup.start, setup.goal, np.zeros(terrain.grid.shape), warm=False)
        assert isinstance(fastest, Route)
        assert math.isclose(t.t_time_s, fastest.time_s, rel_tol=1e-6)
        best = planner.plan(setup.start, setup.goal, setup.truth.base_rate, warm=False)
        assert isinstance(best, Route)
        assert math.isclose(t.e_base_opt, best.exposure, rel_tol=1e-9)


def test_deterministic(small: HeadroomResult) -> None:
    again = measure_headroom(SMALL)
    assert again.as_dict() == small.as_dict()
    assert measure_headroom(SMALL, 2).trials == small.trials[:2]
    with pytest.raises(ValidationError, match="trials"):
        measure_headroom(SMALL, 0)


def _result(pairs: list[tuple[float, float]]) -> HeadroomResult:
    trials = tuple(
        HeadroomTrial(k, (0, 0), (1, 1), e_time, e_opt, 300.0, 320.0, 3e3, 3.1e3, 0.9, 0.8)
        for k, (e_time, e_opt) in enumerate(pairs)
    )
    return HeadroomResult("x", "a world", 1500.0, trials)


def test_the_verdict() -> None:
    good = _result([(1.0, 0.7), (2.0, 1.5)])
    assert math.isclose(good.headroom, 1 - 2.2 / 3.0) and good.passes
    assert good.verdict == "headroom 26.7% >= 25%: can show claim 1"
    poor = _result([(1.0, 0.9), (1.0, 0.95)])
    assert not poor.passes and HEADROOM_MIN == 0.25
    assert poor.verdict == "headroom 7.5% below 25%: cannot show the paper's E_base gain"
    assert "**headroom 7.5% below 25%" in headroom_markdown(poor)
    one = _result([(1.0, 0.5)])
    assert math.isnan(one.paired_gain[1]) and "± " not in headroom_markdown(one).split("CI")[0]


def test_outputs_are_written(small: HeadroomResult, tmp_path: Path) -> None:
    out = tmp_path / "a" / "b"
    paths = write_headroom(small, out)
    assert [p.name for p in paths] == ["headroom.json", "headroom.md", "headroom.png"]
    d = json.loads((out / "headroom.json").read_text())
    assert d["n"] == 4 and len(d["trials"]) == 4 and d["verdict"] == small.verdict
    assert math.isclose(d["headroom"], small.headroom)
    assert d["trials"][0]["gain"] == small.trials[0].gain
    md = (out / "headroom.md").read_text()
    assert md.startswith("# Headroom check: small on procedural seed=0 size=1500 m")
    assert md.count("\n| ") >= 4 + 4 + 2
    assert (out / "headroom.png").read_bytes()[:8] == PNG_MAGIC
    assert not list(out.glob("*.part"))
    assert [p.name for p in write_headroom(small, tmp_path / "c", plots=False)] == [
        "headroom.json",
        "headroom.md",
    ]


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str], small: HeadroomResult) -> None:
    spec = tmp_path / "small.toml"
    spec.write_text(SMALL_TOML)
    out = tmp_path / "out"
    assert main(["experiment", "headroom", str(spec), "--trials", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "# Headroom check: small" in text and "headroom.png" in text
    assert json.loads((out / "headroom.json").read_text())["n"] == 2
    argv = ["experiment", str(spec), "--headroom", "--json", "--no-plots", "--out", str(out)]
    assert main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    # the file's 4 trials: the draws of the spec above (the same seeds and most UAVs)
    assert d["n"] == 4 and d["experiment"] == "small"
    assert [t["e_base_opt"] for t in d["trials"]] == [t.e_base_opt for t in small.trials]


OSM_DIR = Path(os.environ.get("OUTRIDER_OSM_DIR", Path(__file__).parents[4] / "shared" / "osm"))
BY_FILE = OSM_DIR / "north-bayreuth-2014.osm.gz"
BY_WINDOW = (49.9721, 11.5296, 50.0173, 11.5995)  # best 5 x 5 km window (SOURCES.md)


@pytest.mark.filterwarnings("ignore::planners.osm.OsmDataWarning")
def test_bayreuth_window() -> None:
    if not BY_FILE.is_file():
        pytest.skip(f"real OSM extract {BY_FILE} not found (set OUTRIDER_OSM_DIR)")
    spec = replace(SMALL, osm=str(BY_FILE), bbox=BY_WINDOW, start_goal_m=(2000.0, 3000.0))
    result = measure_headroom(spec, 4)
    assert result.world.startswith("OpenStreetMap north-bayreuth-2014.osm.gz bbox=49.9721")
    assert 0.0 <= result.headroom < 1.0
    for t in result.trials:
        assert t.e_base_opt <= t.e_base_time + 1e-12 and t.t_time_s <= t.t_opt_s + 1e-6
        assert t.length_time_m >= 2000.0
    assert 0.015 < result.shares["road"] < 0.04  # road vehicles' roads only (planners/osm.py)
