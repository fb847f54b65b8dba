"""Robustness sweeps (gcs.experiments.robustness): which conditions are points of which axis,
what the report says of made-up results whose answers are known, and the whole thing from the
CLI on a small world."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gcs.cli.main import main
from gcs.experiments.robustness import sweep_markdown, sweep_of
from gcs.experiments.spec import load_experiment

HEAD = """[experiment]
name = "sweep"
trials = 2
seed = 0
[experiment.world]
size_m = 1500.0
[experiment.trial]
start_goal_m = [600.0, 900.0]
"""


def _cond(name: str, *extra: str) -> str:
    return "\n".join(["[[condition]]", f'name = "{name}"', "uavs = 2", *extra, ""])


def _spec_file(tmp_path: Path, *, regimes: tuple[str, ...] = ("soft", "none")) -> Path:
    parts = [HEAD, '[[condition]]\nname = "Static"\nmethod = "static"\n']
    for belief in ("paper", "bayes"):
        b = [] if belief == "paper" else ['belief_model = "bayes"']
        for regime in regimes:
            r = [f'regime = "{regime}"']
            parts.append(_cond(f"{belief} {regime} nominal", *b, *r))
            fa = "sensor = { false_alarms_per_km2 = 2.0 }"
            pd = "sensor = { p_d_nadir = 0.6, p_d_edge = 0.6 }"
            parts.append(_cond(f"{belief} {regime} fa 2", *b, *r, fa))
            parts.append(_cond(f"{belief} {regime} p_d 0.6", *b, *r, pd))
    # not a point of an axis: two fields at different values
    parts.append(_cond("mixed", "sensor = { p_d_nadir = 0.6, sigma_obs = 0.3 }"))
    f = tmp_path / "sweep.toml"
    f.write_text("\n".join(parts))
    return f


def test_the_sweep_is_read_from_the_conditions(tmp_path: Path) -> None:
    spec = load_experiment(_spec_file(tmp_path))
    points = sweep_of(spec)
    assert points is not None
    by_name = {p.condition: p for p in points}
    assert "Static" not in by_name and "mixed" not in by_name
    assert by_name["paper soft nominal"].axis is None
    assert (by_name["bayes none fa 2"].axis, by_name["bayes none fa 2"].level) == (
        "false alarms [1/km^2]", 2.0,
    )  # fmt: skip
    assert by_name["paper soft p_d 0.6"].axis == "p_d" and by_name["paper soft p_d 0.6"].series == (
        "paper, soft"
    )
    assert {p.series for p in points} == {
        "paper, soft",
        "paper, none",
        "bayes, soft",
        "bayes, none",
    }
    # an experiment without sensor or sharing tables is no sweep
    plain = load_experiment(
        _write(tmp_path / "p.toml", HEAD + _cond("a") + _cond("b", 'regime = "none"'))
    )
    assert sweep_of(plain) is None


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_the_report_answers_what_made_up_results_say(tmp_path: Path) -> None:
    """Results made so the answers are known: false alarms raise the paper belief's E above
    the static baseline's (Table II reversed there) and not the Bayesian belief's; soft
    coordination always lowers C_red (Table IV holds); p_d 0.6 changes nothing."""
    spec = load_experiment(_spec_file(tmp_path))
    rng = np.random.default_rng(0)
    rows = []
    for k in range(20):
        world = float(rng.uniform(2.0, 4.0))  # paired: the same world in every condition
        noise = float(rng.normal(0, 0.05))  # ... and the same luck
        for c in spec.conditions:
            if c.name == "Static":
                e, cred = world + 1.0, math.nan
            else:
                fa = dict(c.sensor_params).get("false_alarms_per_km2", 0.0)
                e = world + (2.0 if fa and c.belief_model == "paper" else 0.0)
                cred = 0.4 if c.regime.value == "soft" else 0.6
            rows.append({"condition": c.name, "trial": k, "E": e + noise, "C_red": cred + noise})
    text = sweep_markdown(spec, rows)
    summary = text.split("## Where the claims hold")[1].split("\n## ")[0]
    lines = {
        tuple(cell.strip() for cell in ln.strip("|").split("|")[:2]): ln
        for ln in summary.splitlines()
        if ln.startswith("| ")
    }
    fa = lines[("false alarms [1/km^2]", "2")]
    # Table II (paper, soft), Table II (bayes, soft), Table IV (paper), Table IV (bayes),
    # bayes < paper on E (soft), (none)
    cells = [c.strip() for c in fa.strip("|").split("|")][2:]
    assert cells == ["**reversed**", "holds", "holds", "holds", "holds", "holds"], cells
    nominal = [c.strip() for c in lines[("false alarms [1/km^2]", "0")].strip("|").split("|")][2:]
    assert nominal[:4] == ["holds", "holds", "holds", "holds"]
    assert nominal[4:] == ["not seen", "not seen"]  # the same E: no belief is better
    pd = [c.strip() for c in lines[("p_d", "0.6")].strip("|").split("|")][2:]
    assert pd == ["holds", "holds", "holds", "holds", "not seen", "not seen"]
    # the per-axis tables: the paper belief's cost of false alarms is +2 against its nominal
    table = text.split("## false alarms [1/km^2]")[1]
    row = next(ln for ln in table.splitlines() if ln.startswith("| 2 |"))
    assert row.split("|")[6].strip().startswith("+2.000 ± 0.000")  # "paper, soft - nominal"
    assert (
        sweep_markdown(load_experiment(_write(tmp_path / "q.toml", HEAD + _cond("a"))), rows) == ""
    )


@pytest.mark.slow
def test_a_sweep_from_the_cli_writes_its_report_and_plot(tmp_path: Path) -> None:
    f = _spec_file(tmp_path, regimes=("soft",))
    out = tmp_path / "out"
    assert main(["experiment", str(f), "--trials", "2", "--out", str(out), "--workers", "1"]) == 0
    text = (out / "robustness.md").read_text()
    assert "## false alarms [1/km^2]" in text and "## p_d" in text
    assert "| false alarms [1/km^2] | 2 |" in text  # the claims' summary row
    import matplotlib.image as mpimg

    img = mpimg.imread(out / "robustness.png")
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert not list(out.glob("trial_*.png"))  # no per-condition pictures for a sweep
    table = (out / "table.md").read_text()
    # pairs in table.md only within one sensor setting: never a noisy one against a noise-free
    assert "paper soft fa 2 - paper soft nominal" not in table
    assert "bayes soft fa 2 - paper soft fa 2" in table
