"""The options the subcommands share (gcs/cli/options.py): every subcommand's help, one
argparse-style error per validated option, the defaults of each config, and ``outrider
--help`` importing none of the heavy dependencies."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gcs.cli import bench, demo, experiment, gcs, options, replay, route, sim, sitl
from gcs.cli.main import build_parser, main
from missions import mission_path

COMMANDS = ["demo", "gcs", "replay", "route", "scout", "experiment", "sim", "sitl", "bench"]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_subcommand_has_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert f"usage: outrider {command}" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["demo", "--speedup", "0"], "argument --speedup: must be > 0, got 0"),
        (["gcs", "--speedup", "-1"], "argument --speedup: must be > 0, got -1"),
        (["sim", "--speedup", "fast"], "argument --speedup: expected a number, got 'fast'"),
        (["sitl", "--mission", "{file}", "--speedup", "inf"], "must be a finite number, got inf"),
        (["gcs", "--max-time", "0"], "argument --max-time: must be > 0, got 0"),
        (["gcs", "--connect-timeout", "-2"], "argument --connect-timeout: must be > 0, got -2"),
        (["gcs", "--backend", "ugv=ros"], "argument --backend: expected VEHICLE=mavsdk"),
        (["gcs", "--mission", "{missing}"], "argument --mission: no such file: "),
        (["demo", "--mission", "{dir}"], "argument --mission: is not a file: "),
        (["sitl", "--mission", "{missing}"], "argument --mission: no such file: "),
        (["sitl", "--mission", "{file}", "--sitl-dir", "{missing}"], "no such folder: "),
        (["sitl", "--mission", "{file}", "--start-timeout", "0"], "--start-timeout: must be > 0"),
        (["sim", "--base-port", "70000"], "--base-port: must be a port in 0..65535, got 70000"),
        (["sim", "--rate-hz", "0"], "argument --rate-hz: must be > 0, got 0"),
        (["sim", "--duration", "-5"], "argument --duration: must be > 0, got -5"),
        (["sim", "--loss", "1.5"], "argument --loss: must be in 0..1, got 1.5"),
        (["sim", "--duplicate", "-0.1"], "argument --duplicate: must be in 0..1, got -0.1"),
        (["sim", "--delay-ms", "-1"], "argument --delay-ms: must be >= 0, got -1"),
        (["sim", "--sysid", "0"], "argument --sysid: must be a MAVLink system id in 1..255"),
        (["sim", "--signing-key-file", "{missing}"], "--signing-key-file: no such file: "),
        (["experiment", "reward", "--trials", "0"], "argument --trials: must be >= 1, got 0"),
        (["experiment", "reward", "--workers", "two"], "--workers: expected an integer"),
        (["route", "--threats", "-1"], "argument --threats: must be >= 0, got -1"),
        (["route", "--osm", "{missing}"], "argument --osm: no such file: "),
        (["replay", "{missing}"], "argument log: no such file: "),
    ],
)
def test_a_bad_value_is_an_argparse_error_naming_the_option(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "m.toml").write_text("")
    names = {"file": tmp_path / "m.toml", "missing": tmp_path / "nowhere", "dir": tmp_path}
    with pytest.raises(SystemExit) as exc:
        main([a.format(**names) for a in argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"outrider {argv[0]}: error: " in err
    assert message in err


def _config(module: Any, argv: list[str]) -> Any:
    return module.config_from_args(build_parser().parse_args(argv))


def test_the_defaults_are_the_configs_defaults(tmp_path: Path) -> None:
    default = mission_path("default")
    f = tmp_path / "m.toml"
    f.write_text("")
    assert _config(demo, ["demo"]) == demo.DemoConfig(mission=default, speedup=20.0)
    assert _config(gcs, ["gcs"]) == gcs.GcsCmdConfig(
        mission=default, speedup=1.0, connect_timeout_s=30.0
    )
    assert _config(sim, ["sim"]) == sim.SimCmdConfig(mission=default)
    assert _config(sitl, ["sitl", "--mission", str(f)]) == sitl.SitlCmdConfig(
        mission=f, start_timeout_s=60.0
    )
    assert _config(route, ["route"]) == route.RouteConfig(
        seed=0, threats=3, out=Path("runs/route.png")
    )
    assert _config(experiment, ["experiment", "reward"]) == experiment.ExperimentCmdConfig(
        name="reward", workers=1
    )
    assert _config(replay, ["replay", str(f)]) == replay.ReplayConfig(log=f)
    assert _config(bench, ["bench", "ugv"]) == bench.BenchConfig(name="ugv")


def test_options_reach_the_config(tmp_path: Path) -> None:
    f = tmp_path / "m.toml"
    f.write_text("")
    cfg = _config(
        gcs,
        ["gcs", "--mission", str(f), "--speedup", "5", "--max-time", "60", "--quiet", "--view",
         "--backend", "scout1=mavsdk", "--connect-timeout", "3", "--out", "o", "--rrd", "v.rrd"],
    )  # fmt: skip
    assert cfg == gcs.GcsCmdConfig(
        mission=f, speedup=5.0, max_time_s=60.0, status=False, view=True,
        backends=(("scout1", "mavsdk"),), connect_timeout_s=3.0, out=Path("o"), rrd=Path("v.rrd"),
    )  # fmt: skip
    cfg = _config(sim, ["sim", "--signing-passphrase", "pw", "--loss", "0.2", "--base-port", "0"])
    assert cfg == sim.SimCmdConfig(
        mission=mission_path("default"), signing_passphrase="pw", loss=0.2, base_port=0
    )
    with pytest.raises(SystemExit):  # one signing key, not two
        build_parser().parse_args(
            ["sim", "--signing-passphrase", "a", "--signing-key-file", str(f)]
        )


@pytest.mark.parametrize("name", ["gcs.observe.replay", "gcs.experiments.runner", "sim.sitl"])
def test_module_doc_reads_the_docstring_without_importing(name: str) -> None:
    import importlib

    assert options.module_doc(name) == importlib.import_module(name).__doc__


def test_a_checked_parser_shows_its_own_message() -> None:
    from planners.errors import ValidationError

    def even(text: str) -> int:
        if int(text) % 2:
            raise ValidationError(f"{text} is odd")
        return int(text)

    p = argparse.ArgumentParser(prog="t", exit_on_error=False)
    p.add_argument("--n", type=options.checked(even))
    assert p.parse_args(["--n", "4"]).n == 4
    with pytest.raises(argparse.ArgumentError, match="3 is odd"):
        p.parse_args(["--n", "3"])


def test_outrider_help_imports_no_heavy_dependency() -> None:
    """The import policy (gcs/cli/main.py): subcommands import their heavy dependencies in
    run(), so building every parser loads none of them."""
    heavy = ["numpy", "scipy", "numba", "pyproj", "matplotlib", "mcap", "pymavlink", "tqdm",
             "gcs.mission", "gcs.worlds", "gcs.link", "gcs.live", "gcs.observe.log",
             "gcs.experiments.runner", "sim.mavlink"]  # fmt: skip
    code = (
        "import sys; from gcs.cli.main import build_parser; build_parser(); "
        f"print([m for m in {heavy!r} if m in sys.modules])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"
