"""``outrider experiment``'s world and headroom options: ``--world FILE_OR_WINDOW``,
``--bbox``, ``--headroom`` / ``experiment headroom NAME`` and ``--json``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs.cli import experiment
from gcs.cli.experiment import OSM_WINDOWS, ExperimentCmdConfig, _world
from gcs.cli.main import build_parser, main
from gcs.experiments.spec import Condition, ExperimentSpec
from planners.errors import ValidationError

SPEC = ExperimentSpec(name="exposure", conditions=(Condition("A"),))


def _config(argv: list[str]) -> Any:
    return experiment.config_from_args(build_parser().parse_args(argv))


def test_the_headroom_spellings() -> None:
    assert _config(["experiment", "headroom"]) == ExperimentCmdConfig(
        name="exposure", headroom=True
    )
    assert _config(["experiment", "headroom", "reward", "--json"]) == ExperimentCmdConfig(
        name="reward", headroom=True, json=True
    )
    assert _config(["experiment", "reward", "--headroom"]) == ExperimentCmdConfig(
        name="reward", headroom=True
    )
    cfg = _config(["experiment", "coordination", "--world", "bayreuth", "--bbox", "1,2,3,4"])
    assert cfg == ExperimentCmdConfig(name="coordination", world="bayreuth", bbox=(1, 2, 3, 4))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["experiment", "reward", "exposure"], "unexpected argument 'exposure'"),
        (["experiment", "reward", "--json"], "--json goes with --headroom"),
        (["experiment", "exposure", "--bbox", "1,2,3,4"], "--bbox needs an OSM world"),
        (["experiment", "exposure", "--world", "{missing}"], "no such OSM file, nor a named"),
    ],
)
def test_wrong_combinations_are_errors(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [a.format(missing=tmp_path / "none.osm") for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err


def test_a_bad_bbox_is_an_argparse_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["experiment", "exposure", "--bbox", "47.2,9.5,47.1,9.6"])
    assert exc.value.code == 2
    assert "argument --bbox: " in capsys.readouterr().err


def test_a_named_window(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OUTRIDER_OSM_DIR", str(tmp_path))
    file, window = OSM_WINDOWS["bayreuth"]
    cfg = ExperimentCmdConfig(name="exposure", world="bayreuth")
    with pytest.raises(ValidationError, match=r"--world bayreuth: its extract .* not there"):
        _world(SPEC, cfg)
    (tmp_path / file).write_bytes(b"")
    spec, label = _world(SPEC, cfg)
    assert (spec.osm, spec.bbox, label) == (str(tmp_path / file), window, "bayreuth")
    spec, _ = _world(
        SPEC, ExperimentCmdConfig(name="exposure", world="bayreuth", bbox=(1, 2, 3, 4))
    )
    assert spec.bbox == (1, 2, 3, 4)
    assert experiment.osm_dir() == tmp_path
    monkeypatch.delenv("OUTRIDER_OSM_DIR")
    assert experiment.osm_dir().parts[-2:] == ("shared", "osm")


def test_a_world_file(tmp_path: Path) -> None:
    f = tmp_path / "town.osm.pbf"
    f.write_bytes(b"")
    spec, label = _world(SPEC, ExperimentCmdConfig(name="e", world=str(f)))
    assert (spec.osm, spec.bbox, label) == (str(f), None, "town")  # the whole file
    on_osm = ExperimentSpec(name="x", conditions=SPEC.conditions, osm=str(f), bbox=(0, 0, 1, 1))
    spec, label = _world(on_osm, ExperimentCmdConfig(name="x", bbox=(1, 2, 3, 4)))
    assert (spec.osm, spec.bbox, label) == (str(f), (1, 2, 3, 4), "")
    assert _world(on_osm, ExperimentCmdConfig(name="x")) == (on_osm, "")


def test_the_world_names_the_default_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--world`` runs the experiment on it (in runs/experiment-NAME-WORLD by default)."""
    seen: dict[str, Any] = {}

    def fake_headroom(spec: ExperimentSpec, out: Path, config: ExperimentCmdConfig) -> int:
        seen.update(spec=spec, out=out)
        return 0

    monkeypatch.setattr(experiment, "_run_headroom", fake_headroom)
    f = tmp_path / "village.osm"
    f.write_bytes(b"")
    assert main(["experiment", "headroom", "exposure", "--world", str(f), "--trials", "3"]) == 0
    assert seen["out"] == Path("runs/experiment-exposure-village")
    assert (seen["spec"].osm, seen["spec"].trials, seen["spec"].name) == (str(f), 3, "exposure")


def test_settings_reach_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cal"
    args = ["experiment", "calibration", "--trials", "1", "--no-plots", "--out", str(out)]
    sets = ["--set", "experiment.setup.threat_radius_m=[100, 200]", "--set", "condition.uavs=0"]
    assert main([*args, *sets]) == 0
    stored = json.loads((out / "experiment.json").read_text())
    assert stored["setup"]["threat_radius_m"] == [100.0, 200.0]
    assert "--set condition.uavs=0" in stored["source"]
    env = json.loads((out / "environment.json").read_text())
    assert env["packages"]["numpy"] == np.__version__ and env["python"]
    assert main([*args, "--set", "experiment.setup.threat_radius_m=100"]) == 2
    assert "threat_radius_m: expected [low, high]" in capsys.readouterr().err
