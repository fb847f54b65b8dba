"""Mission files (gcs/mission.py): the default loads; every mistake names file, key, problem."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs.mission import MissionFileError, gcs_endpoint, load_mission, parse_mission
from missions import mission_path

GOOD = """
[world]
seed = 3
size_m = 2000.0

[truth]
seed = 5

[planner]          # a table a later schema adds: left alone
beta = 1500.0

[[vehicles]]
type = "ugv"

[[vehicles]]
name = "scout"
type = "multicopter"
autopilot = "px4"
sysid = 42
endpoint = "udpout:127.0.0.1:14550"
home = [49.5, 11.3]
home_alt_m = 320.0
payload = true
"""


def test_the_default_mission_is_the_ugv_and_three_uavs_sitl_style() -> None:
    m = load_mission(mission_path("default"))
    assert [v.type for v in m.vehicles] == ["ugv", "fixed_wing", "fixed_wing", "fixed_wing"]
    assert [v.sysid for v in m.vehicles] == [1, 2, 3, 4]
    assert [v.endpoint for v in m.vehicles] == [f"tcp:127.0.0.1:{5760 + 10 * i}" for i in range(4)]
    assert (m.world_seed, m.world_size_m, m.truth_seed) == (0, 5000.0, 0)


def test_defaults_and_values(tmp_path: Path) -> None:
    f = tmp_path / "m.toml"
    f.write_text(GOOD)
    m = load_mission(f)
    ugv, scout = m.vehicles
    assert (ugv.name, ugv.autopilot, ugv.sysid, ugv.endpoint) == (
        "vehicle0",
        "ardupilot",
        1,
        "tcp:127.0.0.1:5760",
    )
    assert ugv.home is None and ugv.payload is None and ugv.home_alt_m == 300.0
    assert (scout.name, scout.autopilot, scout.sysid, scout.home, scout.payload) == (
        "scout", "px4", 42, (49.5, 11.3), True,
    )  # fmt: skip
    assert (
        scout.endpoint == "udpout:127.0.0.1:14550"
        and gcs_endpoint(scout.endpoint) == "udpin:127.0.0.1:14550"
    )
    assert gcs_endpoint("tcp:127.0.0.1:5760") == "tcp:127.0.0.1:5760"
    assert (m.world_seed, m.world_size_m, m.truth_seed, m.speedup, m.rate_hz) == (
        3,
        2000.0,
        5,
        1.0,
        50.0,
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", r"m\.toml: vehicles: is required"),
        (
            "[[vehicles]]\ntype = 'tank'",
            r"m\.toml: vehicles\[0\]\.type: must be one of ugv, fixed_wing, multicopter",
        ),
        ("[[vehicles]]\nname = 'x'", r"vehicles\[0\]\.type: is required"),
        (
            "[[vehicles]]\ntype = 'ugv'\nsysid = 300",
            r"vehicles\[0\]\.sysid: 300 is not in 1\.\.255",
        ),
        ("[[vehicles]]\ntype = 'ugv'\nsysid = true", r"vehicles\[0\]\.sysid: must be an integer"),
        (
            "[[vehicles]]\ntype = 'ugv'\n[[vehicles]]\ntype = 'ugv'\nsysid = 1",
            r"vehicles\[1\]\.sysid: 1 is also vehicles\[0\]'s",
        ),
        (
            "[[vehicles]]\ntype = 'ugv'\nendpoint = 'serial:/dev/tty'",
            r"vehicles\[0\]\.endpoint: expected tcp:HOST:PORT",
        ),
        (
            "[[vehicles]]\ntype = 'ugv'\nendpoint = 'tcp:127.0.0.1:70000'",
            r"vehicles\[0\]\.endpoint: port 70000",
        ),
        (
            "[[vehicles]]\ntype = 'ugv'\nendpoint = 'tcp:h:1'\n" * 2,
            r"vehicles\[1\]\.endpoint: tcp:h:1 is also",
        ),
        (
            "[[vehicles]]\ntype = 'ugv'\nhome = [95.0, 0.0]",
            r"vehicles\[0\]\.home: \[95, 0\] is not a valid lat, lon",
        ),
        ("[[vehicles]]\ntype = 'ugv'\nhome = 'here'", r"vehicles\[0\]\.home: must be \[lat, lon\]"),
        ("[[vehicles]]\ntype = 'ugv'\nwheels = 6", r"vehicles\[0\]\.wheels: unknown key"),
        (
            "[[vehicles]]\ntype = 'ugv'\npayload = 1",
            r"vehicles\[0\]\.payload: must be true or false",
        ),
        ("[world]\nseed = -1\n[[vehicles]]\ntype = 'ugv'", r"world\.seed: -1 is not in 0\.\."),
        ("[world]\nsize = 3\n[[vehicles]]\ntype = 'ugv'", r"world\.size: unknown key"),
        ("[sim]\nspeedup = 0\n[[vehicles]]\ntype = 'ugv'", r"sim\.speedup: 0 is not in"),
        ("world = 3\n[[vehicles]]\ntype = 'ugv'", r"world: must be a table"),
        ("[[vehicles]\n", r"m\.toml: not valid TOML"),
    ],
)
def test_errors_name_file_key_and_problem(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "m.toml"
    f.write_text(text)
    with pytest.raises(MissionFileError, match=message):
        load_mission(f)


def test_missing_file() -> None:
    with pytest.raises(MissionFileError, match=r"nowhere\.toml: mission file not found"):
        load_mission("nowhere.toml")


def test_parse_mission_takes_parsed_toml() -> None:
    m = parse_mission({"vehicles": [{"type": "fixed_wing"}]}, source="inline")
    assert m.source == "inline" and m.vehicles[0].type == "fixed_wing"
