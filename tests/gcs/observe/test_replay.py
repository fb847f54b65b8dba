"""``outrider replay``: the summary of a lockstep log, --verify passing on it and finding the
first differing decision of a tampered log (an output changed, or an input's telemetry)."""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from gcs.cli.replay import add_parser
from gcs.observe.log import MissionLog, read_log
from gcs.observe.replay import summarize, verify
from tests.support.mission_log import EPOCH_S, Written, build_small, write_lockstep_log


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Written]:
    path = tmp_path_factory.mktemp("replay") / "gcs.mcap"
    return path, write_lockstep_log(path, max_time_s=90.0)


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="outrider")
    add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


def _relog(src: Path, dst: Path, steps: list[tuple[dict[str, Any], dict[str, Any]]]) -> None:
    """A copy of a log's mission with other steps (a tampered log, as a file)."""
    data = read_log(src)
    assert data.grid is not None
    with MissionLog(
        dst,
        mission_text=data.mission_text,
        mission_source=data.mission_source,
        grid=data.grid,
        vehicles=data.vehicles,
        unix_epoch_s=EPOCH_S,
    ) as mlog:
        for inp, out in steps:
            mlog.step(inp, out)


def test_the_summary_says_what_happened(logged: tuple[Path, Written]) -> None:
    path, w = logged
    s = summarize(read_log(path))
    assert s["steps"] == 181 and s["duration_s"] == 90.0 and not s["truncated"]
    assert s["replans"] == w.replans > 0
    assert s["route_versions"] == w.replans + 1 == s["last_route_version"]
    assert {d["threat_id"]: d["first_s"] for d in s["detections"]} == w.detected
    assert s["uav_plans"] == sum(len(o["uavs"]) for _, o in w.steps)
    assert set(s["uav_plans_by_vehicle"]) == {"uav1", "uav2"}
    assert 300.0 < s["ugv_distance_m"] < 90.0 * 15.0
    assert 0.0 < s["coverage_mean"] < 1.0 and s["exposure_estimate"] > 0.0
    assert s["gcs_summary"]["estimated_exposure"] == 1.25
    assert s["events"] == {"mission_started": 1}


def test_verify_passes_on_the_log_of_the_same_version(logged: tuple[Path, Written]) -> None:
    path, _ = logged
    result = verify(read_log(path), build_small)
    assert result.ok and result.steps == result.total == 181
    assert result.message() == "verified: 181 steps, all decisions identical"


def test_verify_finds_a_changed_output_at_its_step(logged: tuple[Path, Written]) -> None:
    path, _ = logged
    data = read_log(path)
    steps = copy.deepcopy(data.steps)
    k = next(i for i, (_, o) in enumerate(steps) if i > 20 and o["uavs"])
    steps[k][1]["uavs"][0]["waypoints_xyz"][1][0] += 0.5
    result = verify(dataclasses.replace(data, steps=steps), build_small)
    assert not result.ok and result.mismatch is not None
    assert result.mismatch.index == k and result.mismatch.now_s == steps[k][0]["now_s"]
    assert result.mismatch.where.startswith("uavs[0].waypoints_xyz[1][0]: logged ")
    assert f"step {k} (t=" in result.message()


def test_verify_finds_a_changed_telemetry_value_where_it_changes_a_decision(
    logged: tuple[Path, Written], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = logged
    data = read_log(path)
    steps = copy.deepcopy(data.steps)
    # a UAV's odometer at a step where it replans: the planner re-roots its tree that much
    # further along its last plan (its reported x, y, yaw do not enter a recycled plan)
    k = next(i for i, (_, o) in enumerate(steps) if i > 20 and o["uavs"])
    uav = steps[k][1]["uavs"][0]["uav"]
    tel = next(t for t in steps[k][0]["telemetry"] if t["vehicle"] == uav)
    tel["odometer_m"] += 100.0
    tampered = tmp_path / "tampered.mcap"
    _relog(path, tampered, steps)
    result = verify(read_log(tampered), build_small)
    assert result.mismatch is not None and result.mismatch.index == k
    assert result.mismatch.where.startswith("uavs[")
    # the command line reports it and exits 1
    args = _parse(["replay", str(tampered), "--verify", "--json"])
    assert args.func(args, build=build_small) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["verify"]["ok"] is False and out["verify"]["mismatch"]["index"] == k
    assert out["steps"] == 181


def test_the_command_prints_the_summary_and_verifies(
    logged: tuple[Path, Written], capsys: pytest.CaptureFixture[str]
) -> None:
    path, w = logged
    args = _parse(["replay", str(path), "--json"])
    assert args.func(args) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["steps"] == 181 and s["replans"] == w.replans and "verify" not in s
    args = _parse(["replay", str(path), "--verify"])
    assert args.func(args, build=build_small) == 0
    text = capsys.readouterr().out
    assert "duration: 90.0 s in 181 steps" in text
    assert "verified: 181 steps, all decisions identical" in text


def test_rrd_redraws_the_mission(logged: tuple[Path, Written], tmp_path: Path) -> None:
    path, _ = logged
    rrd = tmp_path / "replay.rrd"
    args = _parse(["replay", str(path), "--rrd", str(rrd), "--json"])
    assert args.func(args, build=build_small) == 0
    assert rrd.stat().st_size > 10_000


def test_a_truncated_log_verifies_up_to_where_it_ends(
    logged: tuple[Path, Written], tmp_path: Path
) -> None:
    path, _ = logged
    cut = tmp_path / "cut.mcap"
    raw = path.read_bytes()
    cut.write_bytes(raw[: len(raw) // 2])
    data = read_log(cut)
    assert data.truncated and 0 < len(data.steps) < 181
    assert verify(data, build_small).ok
    assert summarize(data)["truncated"] is True


def test_the_outrider_command_line_runs_replay(
    logged: tuple[Path, Written], capsys: pytest.CaptureFixture[str]
) -> None:
    from gcs.cli import main as cli

    path, _ = logged
    choices = next(
        a.choices for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction)
    )
    assert "replay" in choices
    assert cli.main(["replay", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 181
