"""Bad input, everywhere a user can give it: the corpus of tests/data/bad (its README.md lists
each file, what is wrong with it and the expected error).

Every broken input gives one clear error -- naming the file and what is wrong, exit status 2,
no traceback -- and nothing is written. The commands run in this process
(:func:`gcs.cli.main.main`, as ``outrider`` does; an exception that escaped would fail the
test); a few run as the real ``python -m gcs.cli`` to see the whole program's stderr. A
truncated mission log is not an error: a log cut by a crash stays readable up to the fault.
"""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs.cli.main import main
from gcs.observe.qgc_plan import PlanFileError, read_plan

ROOT = Path(__file__).resolve().parents[1]
BAD = ROOT / "tests" / "data" / "bad"


def _listing() -> set[Path]:
    return {p for p in BAD.rglob("*") if "__pycache__" not in p.parts}


@pytest.fixture(autouse=True)
def corpus_untouched() -> Iterator[None]:
    """No command writes beside the files it was given (a timestamp file beside a key, a
    ``.part`` file beside an OSM extract, a run folder)."""
    before = _listing()
    yield
    assert _listing() == before


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``outrider ARGS`` in this process: (exit status, stdout, stderr)."""
    try:
        code = main(args)
    except SystemExit as exc:  # argparse's own errors
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_clear_error(code: int, err: str, named: Path, fragment: str) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    assert str(named) in err, f"the error does not name {named}: {err}"
    assert fragment in err, f"{fragment!r} not in: {err}"
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines[-1].startswith(("error: ", "outrider ")), err  # one error, at the end


# ---- mission files: `outrider gcs --mission FILE` -----------------------------------------

MISSIONS = [
    # syntax
    ("syntax_unclosed_string.toml", "not valid TOML (Illegal character"),
    ("syntax_duplicate_key.toml", "not valid TOML (Cannot overwrite a value (at line 6"),
    ("syntax_missing_bracket.toml", "not valid TOML (Expected ']'"),
    ("deeply_nested.toml", "not valid TOML (nested too deeply)"),
    ("huge_integer.toml", "not valid TOML (Exceeds the limit (4300 digits)"),
    ("not_utf8.toml", "cannot read mission file ('utf-8' codec can't decode"),
    ("empty.toml", "vehicles: is required"),
    # wrong types
    ("type_speedup_string.toml", "sim.speedup: must be a number, got 'fast'"),
    ("type_speedup_date.toml", "sim.speedup: must be a number, got datetime.date(2024, 5, 1)"),
    ("type_sysid_float.toml", "vehicles[1].sysid: must be an integer, got 2.0"),
    ("type_world_array.toml", "world: must be a table"),
    ("type_vehicles_table.toml", "vehicles: must be one or more [[vehicles]] tables"),
    ("type_home_string.toml", "vehicles[1].home: must be [lat, lon] in degrees"),
    ("type_payload_string.toml", "vehicles[1].payload: must be true or false, got 'yes'"),
    ("type_belief_string.toml", "planner.belief.kappa_sigma: must be a finite number"),
    ("type_version_string.toml", "version: must be an integer, got '2'"),
    # unknown keys
    ("unknown_table.toml", "planer: unknown table"),
    ("unknown_key_world.toml", "world.sede: unknown key"),
    ("unknown_key_vehicle.toml", "vehicles[1].sysId: unknown key"),
    ("unknown_key_belief.toml", "planner.belief.kapa_sigma: unknown key"),
    ("unknown_terrain_class.toml", "terrain.lava: unknown terrain class 'lava'"),
    # out of range
    ("range_sysid.toml", "vehicles[1].sysid: 300 is not in 1..255"),
    ("range_speedup_zero.toml", "sim.speedup: 0 is not in 0.001..10000"),
    ("range_speedup_nan.toml", "sim.speedup: nan is not in 0.001..10000"),
    ("range_port.toml", "vehicles[1].endpoint: port 70000 is not in 0..65535"),
    ("range_endpoint_scheme.toml", "vehicles[1].endpoint: expected tcp:HOST:PORT"),
    ("range_ugv_start.toml", "ugv.start: [95, 9.52] is not a valid lat, lon"),
    ("range_bbox_order.toml", "world.bbox: needs -90 <= south < north"),
    ("range_kappa_sigma.toml", "planner.belief.kappa_sigma: belief.kappa_sigma must be in"),
    ("range_version.toml", "version: 3 is not a mission-file version"),
    ("range_size_small.toml", "world.size_m: 100 is not in 500..50000"),
    ("range_method.toml", "planner.method: oracle is for experiments only"),
    ("conflict_world_sources.toml", "world.place: conflicts with world.osm"),
    ("ugv_start_off_world.toml", "ugv.start: [0, 0] is 5610650 m from the nearest passable"),
    # vehicles
    ("vehicles_missing.toml", "vehicles: is required: at least one [[vehicles]] table"),
    ("vehicles_empty.toml", "vehicles: must be one or more [[vehicles]] tables"),
    ("vehicles_no_ugv.toml", "vehicles: a GCS mission needs exactly one ugv, found 0"),
    ("vehicles_two_ugvs.toml", "needs exactly one ugv, found 2 (vehicles[0], vehicles[1])"),
    ("vehicles_no_type.toml", "vehicles[1].type: is required"),
    ("duplicate_sysid.toml", "vehicles[1].sysid: 1 is also vehicles[0]'s"),
    ("duplicate_endpoint.toml", "vehicles[1].endpoint: tcp:127.0.0.1:5760 is also vehicles[0]'s"),
    # the files a mission names: OSM extracts
    ("osm_missing.toml", "world.osm: {BAD}/osm/nowhere.osm.pbf: no such file"),
    ("osm_folder.toml", "world.osm: {BAD}/osm: is not a file"),
    ("osm_nul.toml", "world.osm: a path cannot hold a NUL character"),
    ("osm_name_too_long.toml", ".osm: cannot read (File name too long)"),
    ("osm_no_roads.toml", "world.osm: {BAD}/osm/no_roads.osm: no roads in the area"),
    ("osm_outside.toml", "world.osm: {BAD}/osm/small.osm: the area (south=10.00000"),
    ("osm_truncated.toml", "truncated.osm.pbf: cannot read OSM data (broken or truncated"),
    # ... and signing keys
    ("key_empty.toml", "link.signing_key_file: {BAD}/keys/empty.key: a signing key file holds"),
    ("key_short.toml", "{BAD}/keys/short.key: a signing key file holds one line of 64 hex"),
    ("key_long.toml", "{BAD}/keys/long.key: a signing key file holds one line of 64 hex"),
    ("key_base64.toml", "found a line of 44 characters that are not all hex digits"),
    ("key_two_keys.toml", "{BAD}/keys/two_keys.key: a signing key file holds one line"),
    ("key_comments_only.toml", "found no key line (the file is empty or only comments)"),
    ("key_not_utf8.toml", "{BAD}/keys/not_utf8.key: cannot read signing key file ('utf-8'"),
    ("key_missing.toml", "{BAD}/keys/missing.key: signing key file not found"),
    ("key_folder.toml", "{BAD}/keys: cannot read signing key file ([Errno 21] Is a directory"),
    ("key_vehicle_short.toml", "vehicles[1].signing_key_file: {BAD}/keys/short.key: a signing"),
    ("key_two_keys_for_gcs.toml", "vehicles: the GCS signs every link with one key"),
]  # fmt: skip


def test_every_bad_mission_file_has_a_case() -> None:
    files = sorted(p.name for p in (BAD / "mission").iterdir())
    assert files == sorted(f for f, _ in MISSIONS)


@pytest.mark.parametrize(("name", "fragment"), MISSIONS, ids=[f for f, _ in MISSIONS])
def test_bad_mission_file(
    name: str, fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = BAD / "mission" / name
    out = tmp_path / "run"
    code, _, err = run_cli(
        ["gcs", "--mission", str(path), "--out", str(out), "--connect-timeout", "1"], capsys
    )
    assert_one_clear_error(code, err, path, f"error: {path}: ")
    assert fragment.format(BAD=BAD) in err
    assert not out.exists()


DEMO = ["osm_no_roads.toml", "ugv_start_off_world.toml", "vehicles_no_ugv.toml"]
DEMO += ["key_two_keys_for_gcs.toml", "key_short.toml", "range_port.toml"]


@pytest.mark.parametrize("name", DEMO)
def test_the_demo_checks_the_world_before_it_starts(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``outrider demo`` (simulator + GCS) refuses the same files before the run folder or the
    simulator exists: it once started the simulator on a world without roads (or vehicles
    with two keys) and reported only that the simulator did not become ready, and left the
    run folder behind when the mission had no UGV."""
    path = BAD / "mission" / name
    out = tmp_path / "run"
    code, _, err = run_cli(["demo", "--mission", str(path), "--out", str(out), "--quiet"], capsys)
    assert_one_clear_error(code, err, path, f"error: {path}: ")
    assert not out.exists()


def test_a_symlink_loop_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    loop = tmp_path / "loop.osm"
    loop.symlink_to(loop)
    mission = tmp_path / "m.toml"
    mission.write_text('[world]\nosm = "loop.osm"\n[[vehicles]]\ntype = "ugv"\n')
    code, _, err = run_cli(["gcs", "--mission", str(mission), "--out", str(tmp_path / "r")], capsys)
    assert_one_clear_error(code, err, mission, "world.osm: loop.osm: cannot resolve the path")


# ---- OpenStreetMap files: `outrider route --osm FILE [--bbox S,W,N,E]` ----------------------

OUTSIDE = "10,10,10.01,10.01"
OSM = [
    ("truncated.osm.pbf", "47.15,9.52,47.16,9.535",
     "cannot read OSM data (broken or truncated file?): PBF error: unexpected EOF"),
    ("truncated.osm.pbf", None, "cannot read OSM data (broken or truncated file?)"),
    ("random.osm.pbf", None, "not an OSM file (expected OSM XML, .osm.gz, .osm.bz2 or .osm.pbf"),
    ("garbage_inside.osm.gz", None, "not an OSM file: gz-compressed, but it starts with"),
    ("broken.osm.gz", None, "not a readable osm.gz file (broken or truncated gz data"),
    ("truncated.osm.gz", None, "not a readable osm.gz file (broken or truncated gz data"),
    ("broken.osm.bz2", None, "not a readable osm.bz2 file (broken or truncated bz2 data"),
    ("garbage_inside.osm.bz2", None, "not an OSM file: bz2-compressed, but it starts with"),
    ("truncated.osm", None, "cannot read OSM data (broken or truncated file?): XML parsing error"),
    ("empty.osm", None, "not an OSM file (expected OSM XML, .osm.gz, .osm.bz2 or .osm.pbf; "
     "the file is empty)"),
    ("not_osm.osm", None, "not an OSM file (expected OSM XML"),
    ("small.osm", OUTSIDE, "the area (south=10.00000, west=10.00000, north=10.01000, "
     "east=10.01000) lies outside the file's data (south=47.15000"),
    ("small_no_bounds.osm", OUTSIDE, "which lies outside the file's data (its nodes span"),
    ("no_roads.osm", None, "no roads in the area (south=47.14992"),
    ("nodes_only.osm", None, "no mapped OSM features in the area"),
]  # fmt: skip


def test_every_bad_osm_file_has_a_case() -> None:
    assert {p.name for p in (BAD / "osm").iterdir()} == {f for f, _, _ in OSM}


@pytest.mark.parametrize(("name", "bbox", "fragment"), OSM, ids=[f"{f}-{b}" for f, b, _ in OSM])
def test_bad_osm_file(
    name: str, bbox: str | None, fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = BAD / "osm" / name
    picture = tmp_path / "route.png"
    crop = [] if bbox is None else ["--bbox", bbox]
    code, _, err = run_cli(["route", "--osm", str(path), *crop, "--out", str(picture)], capsys)
    assert_one_clear_error(code, err, path, fragment)
    assert list(tmp_path.iterdir()) == []


# ---- signing key files: `outrider sim --signing-key-file FILE` ------------------------------
# (the same files named by a mission file are cases above)

KEYS = [
    ("empty.key", "found no key line (the file is empty or only comments)"),
    ("short.key", "found 62 hex digits (31 bytes)"),
    ("long.key", "found 66 hex digits (33 bytes)"),
    ("base64.key", "found a line of 44 characters that are not all hex digits"),
    ("two_keys.key", "found 2 lines that are not blank or comments"),
    ("comments_only.key", "found no key line"),
    ("not_utf8.key", "cannot read signing key file ('utf-8' codec can't decode"),
    ("missing.key", "argument --signing-key-file: no such file"),
    (".", "argument --signing-key-file: is not a file"),
]


def test_every_bad_key_file_has_a_case() -> None:
    good = {"good_a.key", "good_b.key"}  # valid test keys, for key_two_keys_for_gcs.toml
    assert {p.name for p in (BAD / "keys").iterdir()} - good == {f for f, _ in KEYS} - {
        ".",
        "missing.key",
    }


@pytest.mark.parametrize(("name", "fragment"), KEYS, ids=[f for f, _ in KEYS])
def test_bad_signing_key_file(
    name: str, fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = (BAD / "keys" / name) if name != "." else BAD / "keys"
    code, out, err = run_cli(
        ["sim", "--signing-key-file", str(path), "--base-port", "0", "--duration", "1"], capsys
    )
    assert_one_clear_error(code, err, path, fragment)
    assert "READY" not in out  # the simulator never started
    if path.is_file():  # what is wrong, never the key line itself (it may be a secret)
        for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
            if line.strip() and not line.startswith("#"):
                assert line.strip() not in err


def test_the_good_test_keys_load() -> None:
    from gcs.wire.signing import load_key_file

    assert load_key_file(BAD / "keys" / "good_a.key") != load_key_file(BAD / "keys" / "good_b.key")


# ---- QGroundControl .plan files (no command reads them: gcs.observe.qgc_plan.read_plan) -----

PLANS = [
    ("not_json.plan", "not valid JSON (Expecting value: line 1 column 1"),
    ("truncated.plan", "not valid JSON ("),
    ("empty.plan", "not valid JSON (Expecting value"),
    ("not_utf8.plan", "cannot read plan file ('utf-8' codec can't decode"),
    ("deeply_nested.plan", "not valid JSON (nested too deeply)"),
    ("huge_integer.plan", "not valid JSON (Exceeds the limit (4300 digits)"),
    ("array.plan", "a plan is a JSON object, got list"),
    ("wrong_file_type.plan", "fileType: must be 'Plan', got 'GeoFence'"),
    ("file_version_2.plan", "version: plan file version 2 is not supported (1)"),
    ("no_mission.plan", "mission: is missing"),
    ("mission_version_1.plan", "mission.version: mission version 1 is not supported (2)"),
    ("home_two_values.plan", "mission.plannedHomePosition: must be [lat, lon, alt]"),
    ("complex_item.plan", "mission.items[1].type: ComplexItem (survey) is not supported"),
    ("item_not_object.plan", "mission.items[1]: must be an object, got 'waypoint'"),
    ("item_no_command.plan", "mission.items[0].command: is missing"),
    ("item_command_float.plan", "mission.items[0].command: must be int, got 16.0"),
    ("item_command_range.plan", "mission.items[0].command: 70000 is not a MAV_CMD (0..65535)"),
    ("item_auto_continue_int.plan", "mission.items[0].autoContinue: must be bool, got 1"),
    ("item_params_six.plan", "mission.items[0].params: must hold 7 values, got 6"),
    ("item_param_string.plan", "mission.items[0].params[2]: must be a number or null, got 'fast'"),
    ("item_param_nan.plan", "mission.items[0].params[0]: must be a number or null, got nan"),
    ("item_param_huge.plan", "mission.items[0].params[0]: must be a number or null, got 1000"),
    ("item_latitude_range.plan", "mission.items[0].params: [147.155, 9.528] is not a valid lat"),
    ("item_latitude_null.plan", "mission.items[0].params: latitude/longitude (params[4], params"),
    ("item_local_xy_fraction.plan", "mission.items[0].params[4]: must be an int32 in frame 1"),
]  # fmt: skip


def test_every_bad_plan_file_has_a_case() -> None:
    assert sorted(p.name for p in (BAD / "plan").iterdir()) == sorted(f for f, _ in PLANS)


@pytest.mark.parametrize(("name", "fragment"), PLANS, ids=[f for f, _ in PLANS])
def test_bad_plan_file(name: str, fragment: str) -> None:
    path = BAD / "plan" / name
    with pytest.raises(PlanFileError) as exc:
        read_plan(path)
    message = str(exc.value)
    assert message.startswith(f"{path}: "), message
    assert fragment in message, message


def test_a_plan_folder_is_named() -> None:
    with pytest.raises(PlanFileError, match=re.escape(f"{BAD / 'plan'}: cannot read plan file")):
        read_plan(BAD / "plan")


# ---- mission logs: `outrider replay LOG [--verify]` -----------------------------------------

LOGS = [
    ("empty.mcap", [], "empty file (no MCAP header)"),
    ("random.mcap", [], "not an MCAP file (starts with"),
    ("header_cut.mcap", [], "corrupt MCAP header"),
    ("foreign.mcap", [], "not an Outrider mission log (no 'outrider.mission' metadata)"),
    ("bad_metadata.mcap", [], "bad 'outrider.mission' metadata (Expecting property name"),
    ("bad_message.mcap", [], "bad message on /controller/input at t=0.000 s"),
    ("record_version_99.mcap", ["--verify"], "records of version 99; this Outrider reads versions"),
]  # fmt: skip


def test_every_bad_log_has_a_case() -> None:
    others = {"truncated.mcap", "corrupt_chunk_crc.mcap", "corrupt_chunk_data.mcap"}
    others.add("log_version_2.mcap")
    assert {p.name for p in (BAD / "mcap").iterdir()} == {f for f, _, _ in LOGS} | others


@pytest.mark.parametrize(("name", "extra", "fragment"), LOGS, ids=[f for f, _, _ in LOGS])
def test_bad_mission_log(
    name: str, extra: list[str], fragment: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = BAD / "mcap" / name
    code, out, err = run_cli(["replay", str(path), *extra], capsys)
    assert_one_clear_error(code, err, path, fragment)
    assert out == ""


def test_a_log_folder_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_cli(["replay", str(BAD / "mcap")], capsys)
    assert_one_clear_error(code, err, BAD / "mcap", "is not a file")


def test_a_truncated_log_reads_up_to_the_fault(capsys: pytest.CaptureFixture[str]) -> None:
    """Not an error: a log cut by a crash stays readable (crash safety, gcs/observe/log.py)."""
    path = BAD / "mcap" / "truncated.mcap"
    code, out, err = run_cli(["replay", str(path)], capsys)
    assert code == 0, err
    assert "Traceback" not in err
    assert f"log: {path} (TRUNCATED: the file ends inside a record" in out
    steps = re.search(r"in (\d+) steps", out)
    assert steps is not None and int(steps[1]) > 0, out


def test_a_corrupt_chunk_in_the_middle_is_reported(capsys: pytest.CaptureFixture[str]) -> None:
    """A chunk whose CRC does not match, in the middle of a complete log: what comes before it
    is read and the CRC error is reported; no traceback."""
    path = BAD / "mcap" / "corrupt_chunk_crc.mcap"
    code, out, err = run_cli(["replay", str(path)], capsys)
    assert code == 0, err
    assert "Traceback" not in err
    assert f"log: {path} (" in out and "CRCValidationError" in out
    steps = re.search(r"in (\d+) steps", out)
    assert steps is not None and int(steps[1]) > 0, out


# Damaged logs: a corrupt chunk is skipped and said, what comes after it is read; a log of
# another log version is refused.


def test_a_damaged_compressed_chunk_is_reported(capsys: pytest.CaptureFixture[str]) -> None:
    path = BAD / "mcap" / "corrupt_chunk_data.mcap"
    code, out, err = run_cli(["replay", str(path)], capsys)
    assert code in (0, 2) and "Traceback" not in err
    assert str(path) in out + err and "corrupt" in (out + err).lower()


def test_a_corrupt_chunk_is_not_called_truncated(capsys: pytest.CaptureFixture[str]) -> None:
    path = BAD / "mcap" / "corrupt_chunk_crc.mcap"
    _, out, _ = run_cli(["replay", str(path)], capsys)
    assert "TRUNCATED" not in out and "corrupt" in out.lower()
    assert "GCS summary:" in out  # the summary record after the bad chunk was read


def test_another_log_version_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    path = BAD / "mcap" / "log_version_2.mcap"
    code, _, err = run_cli(["replay", str(path)], capsys)
    assert_one_clear_error(code, err, path, "version 2")


# ---- the real program: exit status and stderr of `python -m gcs.cli` ------------------------

# two, as each starts a Python (the in-process cases above cover every file and command)
PROGRAM = [
    ("mission/key_short.toml", ["gcs", "--mission", "{FILE}", "--out", "{OUT}"],
     "found 62 hex digits"),
    ("mcap/foreign.mcap", ["replay", "{FILE}"], "not an Outrider mission log"),
]  # fmt: skip


@pytest.mark.parametrize(("name", "args", "fragment"), PROGRAM, ids=[f for f, _, _ in PROGRAM])
def test_the_program_exits_2_without_a_traceback(
    name: str, args: list[str], fragment: str, tmp_path: Path
) -> None:
    path = (BAD / name).relative_to(ROOT)  # as a user in the checkout names it
    argv = [a.format(FILE=path, OUT=tmp_path / "run") for a in args]
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"error: {path}: ")
    assert fragment in proc.stderr
    assert proc.stderr.count("\n") == 1  # one line
    assert list(tmp_path.iterdir()) == []
