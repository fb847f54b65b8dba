"""The published results reproduce: trials re-run today give the rows in docs/results, every
float of them (the planners' speed-ups keep numpy's and scipy's floats; a change that moves
one bit of a result shows here first)."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
from pathlib import Path

import pytest

from gcs.experiments.spec import load_experiment
from gcs.experiments.trial import run_trial_condition

ROOT = Path(__file__).resolve().parents[3]
OSM_DIR = Path(os.environ.get("OUTRIDER_OSM_DIR", ROOT.parent / "shared" / "osm"))
PUBLISHED = ROOT / "docs" / "results" / "paper_setup" / "liechtenstein"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["coordination", "exposure"])
def test_trial_0_of_every_condition_is_the_published_row(name: str) -> None:
    folder = PUBLISHED / name
    ran = json.loads((folder / "experiment.json").read_text(encoding="utf-8"))
    osm = OSM_DIR / Path(ran["osm"]).name
    if not osm.is_file():
        pytest.skip(f"real OSM extract {osm} not found (set OUTRIDER_OSM_DIR)")
    spec = load_experiment(ROOT / "missions" / "experiments" / f"{name}_paper.toml")
    spec = dataclasses.replace(spec, osm=str(osm), bbox=tuple(ran["bbox"]))
    with (folder / "results.csv").open(newline="", encoding="utf-8") as fh:
        rows = {(r["condition"], int(r["trial"])): r for r in csv.DictReader(fh)}
    for cond in spec.conditions:
        got = run_trial_condition(spec, cond, 0)
        want = rows[(cond.name, 0)]
        differ = {
            k: (got.get(k), v) for k, v in want.items() if k != "wall_s" and str(got.get(k)) != v
        }
        assert not differ, f"{name} / {cond.name}: {differ}"
