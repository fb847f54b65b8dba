"""Mission files (gcs/mission.py) as ``outrider sim`` reads them: the default loads; every
mistake names file, key, problem; the simulator builds the mission's world
(``SimWorld.from_mission``) and takes its signing key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.mission import MissionFileError, gcs_endpoint, load_mission, parse_mission
from missions import mission_path

GOOD = """
[world]
seed = 3
size_m = 2000.0

[truth]
seed = 5

[planner.ugv]      # v2: the controller's parameters
beta_s = 900.0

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
    assert m.planner.ugv.beta_s == 900.0 and m.world.kind == "procedural"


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


V1 = """
[world]
seed = 1
size_m = 1500.0

[truth]
seed = 2

[sim]
speedup = 4.0

[later]            # v1 left tables it did not know alone; `version = 1` still does
anything = true

[[vehicles]]
type = "ugv"

[[vehicles]]
type = "multicopter"
home = [49.5, 11.3]
"""


def test_a_v1_file_keeps_its_meaning(tmp_path: Path) -> None:
    f = tmp_path / "v1.toml"
    f.write_text("version = 1\n" + V1)
    m = load_mission(f)
    assert (m.version, m.world_seed, m.world_size_m, m.truth_seed, m.speedup) == (
        1,
        1,
        1500.0,
        2,
        4.0,
    )
    assert [v.type for v in m.vehicles] == ["ugv", "multicopter"]
    assert m.vehicles[1].home == (49.5, 11.3) and m.vehicles[0].home is None
    f.write_text(V1)  # without a version it is read as v2, which knows no [later]
    with pytest.raises(MissionFileError, match=r"v1\.toml: later: unknown table"):
        load_mission(f)


def test_the_simulator_builds_the_missions_world() -> None:
    from sim.mavlink.simulator import SimWorld

    m = load_mission(mission_path("default"))
    a, b = SimWorld.from_mission(m), SimWorld.build(seed=0, size_m=5000.0, truth_seed=0)
    # seed 0 under road mapping 2 (under mapping 1, tracks included: (440, 47), (49, 450))
    assert (a.start_cell, a.goal_cell) == (b.start_cell, b.goal_cell) == ((326, 171), (82, 412))
    assert np.array_equal(a.route_cells, b.route_cells)
    assert a.truth.threats == b.truth.threats
    assert np.array_equal(a.truth.base_log_rate, b.truth.base_log_rate)


def test_a_missions_ugv_start_is_the_ugvs_default_home(tmp_path: Path) -> None:
    from gcs.cli.sim import SimCmdConfig, sim_config
    from gcs.worlds import mission_world
    from sim.mavlink.link import MemoryTransport
    from sim.mavlink.simulator import Simulator, SimWorld

    f = tmp_path / "m.toml"
    f.write_text("[world]\nseed = 1\nsize_m = 1500.0\n[[vehicles]]\ntype = 'ugv'\n")
    auto = mission_world(load_mission(f))
    rr, cc = np.nonzero(auto.terrain.passable())
    cell = (int(rr[300]), int(cc[300]))
    lat, lon = (float(v) for v in auto.grid.cell_to_latlon(*cell))
    f.write_text(
        f"[world]\nseed = 1\nsize_m = 1500.0\n[ugv]\nstart = [{lat!r}, {lon!r}]\n"
        "[[vehicles]]\ntype = 'ugv'\n[[vehicles]]\ntype = 'fixed_wing'\n"
    )
    m = load_mission(f)
    world = SimWorld.from_mission(m)
    assert world.start_cell == cell and world.goal_cell == auto.goal_cell
    config = sim_config(SimCmdConfig(mission=f), m)
    transports = [MemoryTransport() for _ in m.vehicles]
    with Simulator(config, world=world, transports=transports) as sim:
        x, y = world.grid.cell_to_world(*cell)
        homes = [(v.home.x_m, v.home.y_m) for v in sim.vehicles]
    assert homes[0] == pytest.approx((float(x), float(y)))
    assert homes[1] == pytest.approx((float(x) + 60.0, float(y)))


def test_the_simulator_signs_with_the_missions_key(tmp_path: Path) -> None:
    from gcs.cli.sim import SimCmdConfig, sim_config

    (tmp_path / "fleet.key").write_text("ab" * 32 + "\n")
    (tmp_path / "other.key").write_text("cd" * 32 + "\n")
    f = tmp_path / "m.toml"
    f.write_text("[link]\nsigning_key_file = 'fleet.key'\n" + "[[vehicles]]\ntype = 'ugv'\n" * 1)
    cfg = sim_config(SimCmdConfig(mission=f))
    assert cfg.signing_key == bytes.fromhex("ab" * 32)
    assert cfg.signing_timestamp_file == Path(f"{(tmp_path / 'fleet.key').resolve()}.timestamp")
    cfg = sim_config(SimCmdConfig(mission=f, signing_passphrase="pw"))  # the option wins
    assert cfg.signing_key != bytes.fromhex("ab" * 32)
    f.write_text(
        "[link]\nsigning_key_file = 'fleet.key'\n[[vehicles]]\ntype = 'ugv'\n"
        "[[vehicles]]\ntype = 'fixed_wing'\nsigning_key_file = 'other.key'\n"
    )
    with pytest.raises(
        MissionFileError,
        match=r"m\.toml: vehicles\[1\]\.signing_key_file: outrider sim signs every vehicle with",
    ):
        sim_config(SimCmdConfig(mission=f))
    assert sim_config(SimCmdConfig(mission=f, signing_passphrase="pw")).signing_key is not None
