"""The ``outrider`` command line, end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs.cli.main import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_help_lists_the_commands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "route" in out and "bench" in out


def test_route_on_the_default_world(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "pics" / "route.png"
    assert main(["route", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert out.read_bytes()[:8] == PNG_MAGIC
    assert not list(out.parent.glob("*.part"))
    prior, informed = summary["prior_route"], summary["route_with_threats"]
    # knowing the threats, the planner finds a route cheaper than driving through them
    assert informed["cost_s"] < prior["cost_with_threats_s"]
    assert informed["cost_s"] >= prior["cost_s"] - 1e-6  # threats never make things cheaper
    assert 2 <= len(summary["waypoints"]) < 200
    lat, lon = summary["waypoints"][0]
    assert 49.4 < lat < 49.65 and 11.2 < lon < 11.36  # the default world's place


def test_route_is_deterministic(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("a", "b"):
        assert main(["route", "--seed", "2", "--out", str(tmp_path / f"{name}.png"), "--json"]) == 0
    first, second = capsys.readouterr().out.split("\n}\n", 1)
    a, b = json.loads(first + "}"), json.loads(second)
    a.pop("picture")
    b.pop("picture")
    assert a == b


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--bbox", "47.2,9.5,47.1,9.6"], "south < north"),
        (["--bbox", "1,2,3"], "south,west,north,east"),
        (["--start", "north"], "lat,lon"),
    ],
)
def test_bad_arguments_are_named(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["route", *args])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_bad_osm_file_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "notes.osm"
    bad.write_text("this is not OpenStreetMap data\n")
    assert main(["route", "--osm", str(bad), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "notes.osm" in err
    assert not (tmp_path / "x.png").exists()


def test_start_outside_the_world(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The same snapping and errors as a mission file's [ugv] start (gcs.worlds)."""
    assert main(["route", "--start", "10.0,10.0", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "--start: [10, 10] is" in err and "outside the world" in err
    assert not (tmp_path / "x.png").exists()
