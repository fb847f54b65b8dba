"""Property-based tests of the mission-file parser (gcs/mission.py): whatever a file holds, the
loader returns a mission or raises :class:`planners.errors.ValidationError` naming the file
(and, for a bad value, its key) -- never another exception; a valid file gives back what it
states."""

from __future__ import annotations

import copy
import datetime
import math
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from gcs.mission import (
    _KNOWN,
    _PLANNER_SCALARS,
    _PLANNER_TABLES,
    _TABLES,
    _VEHICLE_KEYS,
    MissionFile,
    MissionFileError,
    load_mission,
    parse_mission,
)
from missions import mission_path
from planners.errors import ValidationError

DEFAULT = Path(mission_path("default"))
SETTINGS = settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

# ---- a TOML writer (tomllib only reads): every value inline, keys quoted -------------------


def _string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, datetime.date):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_string(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)  # pragma: no cover


def to_toml(doc: dict[str, Any]) -> str:
    return "".join(f"{_string(k)} = {_value(v)}\n" for k, v in doc.items())


@pytest.fixture(scope="module")
def folder() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="outrider-mission-props-") as tmp:
        yield Path(tmp)


def write(folder: Path, text: str) -> Path:
    path = folder / "m.toml"
    path.write_text(text, encoding="utf-8")
    return path


# ---- strategies ------------------------------------------------------------------------------

TEXT = st.text(st.characters(blacklist_categories=("Cs",)), max_size=12)
SCALARS = st.one_of(
    st.booleans(),
    st.integers(),
    st.integers(min_value=-(10**400), max_value=10**400),  # beyond any float
    st.floats(),
    TEXT,
    st.dates(),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(TEXT, inner, max_size=3),
    max_leaves=6,
)
ENDPOINTS = ["tcp:127.0.0.1:5760", "tcp:127.0.0.1:0", "udpout:127.0.0.1:0", "udpin:0.0.0.0:14550"]
ENDPOINTS += ["tcp:h:99999", "serial:/dev/tty"]
NUMBER = st.floats(0.0, 1.0) | st.floats(-1e6, 1e6) | st.integers(0, 1000)
# plausible values, so that documents get past the first checks and reach the later ones
PLAUSIBLE: dict[str, st.SearchStrategy[Any]] = {
    "version": st.sampled_from([2, 2, 2, 1, 3]),
    "type": st.sampled_from(["ugv", "ugv", "fixed_wing", "multicopter", "car"]),
    "autopilot": st.sampled_from(["ardupilot", "px4", "betaflight"]),
    "name": st.sampled_from(["ugv", "uav1", ""]),
    "sysid": st.integers(0, 260),
    "payload": st.booleans(),
    "endpoint": st.sampled_from(ENDPOINTS),
    "home": st.lists(st.floats(-200, 200), min_size=1, max_size=3),
    "home_alt_m": st.floats(-1000, 10000),
    "start": st.lists(st.floats(-200, 200), min_size=2, max_size=2),
    "goal": st.lists(st.floats(-200, 200), min_size=2, max_size=2),
    "bbox": st.lists(st.floats(-200, 200), min_size=4, max_size=4),
    "osm": st.sampled_from(["nowhere.osm", "", "~/x.osm.pbf", "/", "a\0b"]),
    "place": st.sampled_from(["Vaduz", "", " "]),
    "signing_key_file": st.sampled_from(["nowhere.key", "", "."]),
    "seed": st.integers(-1, 100),
    "size_m": st.floats(100, 60000),
    "cell_size_m": st.floats(0, 2000),
    "road_mapping": st.integers(0, 3),
    "speedup": st.floats(0, 20000),
    "rate_hz": st.floats(0, 2000),
    "method": st.sampled_from(["exposure", "semantic", "static", "oracle", "x"]),
    "regime": st.sampled_from(["none", "soft", "hard", "sampling_bias", "x"]),
    "reward": st.sampled_from(["gated", "additive", "x"]),
    "kind": st.sampled_from(["gated", "weighted_entropy", "x"]),
    "observed_rate": st.sampled_from(["base", "true", "x"]),
}


@st.composite
def value_for(draw: st.DrawFn, key: str) -> Any:
    """Mostly a plausible value of ``key``, now and then anything."""
    if draw(st.integers(0, 7)) == 0:
        return draw(VALUES)
    return draw(PLAUSIBLE.get(key, NUMBER))


@st.composite
def table(
    draw: st.DrawFn, keys: list[str], max_size: int = 3, required: tuple[str, ...] = ()
) -> dict[str, Any]:
    """A table of some of ``keys`` (now and then an unknown one; ``required`` mostly there)
    with :func:`value_for` values."""
    names = draw(st.lists(st.sampled_from(keys), unique=True, max_size=max_size))
    names += [k for k in required if k not in names and draw(st.integers(0, 9)) > 0]
    if draw(st.integers(0, 19)) == 0:
        names.append(draw(TEXT))
    return {k: draw(value_for(k)) for k in names}


@st.composite
def document(draw: st.DrawFn) -> dict[str, Any]:
    """A mission document: tables of known keys with plausible or random values, now and then
    a table of the wrong type, an unknown table or an extension table."""
    doc: dict[str, Any] = {}
    if draw(st.integers(0, 3)) == 0:
        doc["version"] = draw(value_for("version"))
    for name in draw(st.lists(st.sampled_from(sorted(_KNOWN)), unique=True, max_size=3)):
        doc[name] = draw(table(sorted(_KNOWN[name])))
    if draw(st.integers(0, 2)) == 0:
        planner = draw(table(sorted(_PLANNER_SCALARS), max_size=2))
        for name in draw(st.lists(st.sampled_from(sorted(_PLANNER_TABLES)), max_size=2)):
            planner[name] = draw(table(sorted(_PLANNER_TABLES[name].__dataclass_fields__)))
        doc["planner"] = planner
    if draw(st.integers(0, 3)) == 0:
        classes = st.sampled_from(["forest", "road", "water", "lava"])
        doc["terrain"] = {
            c: draw(table(["delta_mu", "sigma", "speed_fraction"]))
            for c in draw(st.lists(classes, unique=True, max_size=2))
        }
    if draw(st.integers(0, 9)) > 0:
        doc["vehicles"] = draw(
            st.lists(table(sorted(_VEHICLE_KEYS), required=("type",)), min_size=1, max_size=4)
        )
    if draw(st.integers(0, 9)) == 0:  # a table of the wrong type, unknown, an extension
        doc[draw(st.sampled_from([*_TABLES, "x_other_tool", "planer"]) | TEXT)] = draw(VALUES)
    return doc


# ---- (a) any document: a mission, or a ValidationError naming the file --------------------


@SETTINGS
@given(document())
def test_any_document_loads_or_is_refused_naming_the_file(
    folder: Path, doc: dict[str, Any]
) -> None:
    path = write(folder, to_toml(doc))
    try:
        mission = load_mission(path)
    except ValidationError as exc:
        assert isinstance(exc, MissionFileError)
        assert str(exc).startswith(f"{path}: "), str(exc)
        where = str(exc)[len(str(path)) + 2 :].split(":")[0].split("[")[0].split(".")[0]
        event(f"refused at {where if where in (*_TABLES, 'version') else 'another key'}")
    else:
        assert isinstance(mission, MissionFile) and mission.vehicles
        event("loaded")


@SETTINGS
@given(st.text(st.characters(blacklist_categories=("Cs",)), max_size=200))
def test_any_text_loads_or_is_refused_naming_the_file(folder: Path, text: str) -> None:
    path = write(folder, text)
    try:
        load_mission(path)
    except ValidationError as exc:
        assert str(exc).startswith(f"{path}: "), str(exc)


@SETTINGS
@given(st.binary(max_size=200))
def test_any_bytes_load_or_are_refused_naming_the_file(folder: Path, data: bytes) -> None:
    path = folder / "m.toml"
    path.write_bytes(data)
    try:
        load_mission(path)
    except ValidationError as exc:
        assert str(exc).startswith(f"{path}: "), str(exc)


def test_the_writer_writes_what_tomllib_reads() -> None:
    doc = {"a": [1, 2.5, 'x\u0001"\\\x7f'], "b": {"c d": True, "e": datetime.date(2024, 5, 1)}}
    assert tomllib.loads(to_toml(doc)) == doc


# ---- (b) one value of the default mission changed: accepted, or refused naming that key -----


def _leaves(node: Any, path: str = "") -> Iterator[tuple[str, tuple[str | int, ...]]]:
    """(dotted key as the errors spell it, access path) of every scalar or array value."""

    def walk(n: Any, dotted: str, where: tuple[str | int, ...]) -> Iterator[Any]:
        if isinstance(n, dict):
            for k, v in n.items():
                yield from walk(v, f"{dotted}.{k}" if dotted else k, (*where, k))
        elif isinstance(n, list) and n and all(isinstance(x, dict) for x in n):
            for i, v in enumerate(n):
                yield from walk(v, f"{dotted}[{i}]", (*where, i))
        else:
            yield dotted, where

    yield from walk(node, path, ())


DEFAULT_DATA = tomllib.loads(DEFAULT.read_text(encoding="utf-8"))
LEAVES = sorted(_leaves(DEFAULT_DATA))
OTHER = st.one_of(
    SCALARS,
    st.integers(-(10**6), 10**6),
    st.floats(-1e6, 1e6),
    st.sampled_from([0, -1, 0.0, -0.0, 1e-300, 1e300, 2**63, 2**64, 255, 256, 65536]),
    st.sampled_from([1, 2, 3, "tcp:127.0.0.1:5760", "tcp:127.0.0.1:5770"]),  # clashes
    st.lists(SCALARS, max_size=3),
    st.dictionaries(TEXT, SCALARS, max_size=2),
)


def _names_the_key(message: str, dotted: str) -> bool:
    if f": {dotted}: " in message or f": {dotted}[" in message:
        event("refused, naming the key")
        return True
    # a sysid or endpoint that another vehicle has already is reported at the later vehicle,
    # naming this one: "vehicles[1].sysid: 2 is also vehicles[0]'s"
    vehicle, _, leaf = dotted.rpartition(".")
    event("refused, naming the vehicle it clashes with")
    return f".{leaf}: " in message and f" is also {vehicle}'s" in message


def test_the_default_mission_loads() -> None:
    assert parse_mission(copy.deepcopy(DEFAULT_DATA), source=str(DEFAULT)).vehicles
    assert len(LEAVES) > 50


@settings(SETTINGS, max_examples=200)
@given(st.sampled_from(LEAVES), OTHER)
def test_one_changed_value_is_accepted_or_named(
    leaf: tuple[str, tuple[str | int, ...]], value: Any
) -> None:
    dotted, where = leaf
    data = copy.deepcopy(DEFAULT_DATA)
    node: Any = data
    for k in where[:-1]:
        node = node[k]
    node[where[-1]] = value
    try:
        parse_mission(data, source="default.toml", base_dir=DEFAULT.parent)
        event("accepted")
    except ValidationError as exc:
        message = str(exc)
        assert isinstance(exc, MissionFileError)
        assert message.startswith("default.toml: "), message
        assert _names_the_key(message, dotted), f"{dotted} = {value!r}: {message}"


# ---- (c) a valid mission gives back what it states ------------------------------------------


FINITE = {"allow_nan": False, "allow_infinity": False}
VEHICLE = st.fixed_dictionaries(
    {
        "name": st.text("abcdefghijklmnopqrstuvwxyz0123456789_-", min_size=1, max_size=8),
        "type": st.sampled_from(["fixed_wing", "multicopter"]),
        "autopilot": st.sampled_from(["ardupilot", "px4"]),
        "home": st.tuples(st.floats(-90, 90, **FINITE), st.floats(-180, 180, **FINITE)),
        "home_alt_m": st.floats(-500.0, 9000.0, **FINITE),
        "payload": st.booleans(),
    }
)


@SETTINGS
@given(
    speedup=st.floats(1e-3, 1e4, **FINITE),
    rate_hz=st.floats(10.0, 1000.0, **FINITE),
    world_seed=st.integers(0, 2**32 - 1),
    truth_seed=st.integers(0, 2**32 - 1),
    planner_seed=st.integers(0, 2**63 - 1),
    size_m=st.floats(500.0, 50000.0, **FINITE) | st.integers(500, 50000),
    uavs=st.lists(VEHICLE, max_size=4),
    sysids=st.lists(st.integers(1, 255), min_size=5, max_size=5, unique=True),
)
def test_a_valid_mission_round_trips(
    folder: Path,
    speedup: float,
    rate_hz: float,
    world_seed: int,
    truth_seed: int,
    planner_seed: int,
    size_m: float,
    uavs: list[dict[str, Any]],
    sysids: list[int],
) -> None:
    vehicles: list[dict[str, Any]] = [{"type": "ugv"}]
    vehicles += [{**v, "home": list(v["home"])} for v in uavs]
    for i, v in enumerate(vehicles):
        v["sysid"] = sysids[i]
    doc = {
        "version": 2,
        "world": {"seed": world_seed, "size_m": size_m},
        "truth": {"seed": truth_seed},
        "sim": {"speedup": speedup, "rate_hz": rate_hz},
        "planner": {"seed": planner_seed},
        "vehicles": vehicles,
    }
    m = load_mission(write(folder, to_toml(doc)))
    assert (m.speedup, m.rate_hz) == (speedup, rate_hz)
    assert (m.world_seed, m.truth_seed, m.planner.seed) == (world_seed, truth_seed, planner_seed)
    assert m.world_size_m == size_m and isinstance(m.world_size_m, float)
    assert len(m.vehicles) == len(vehicles)
    for got, want, i in zip(m.vehicles, vehicles, range(len(vehicles)), strict=True):
        assert got.type == want["type"] and got.sysid == want["sysid"]
        assert got.endpoint == f"tcp:127.0.0.1:{5760 + 10 * i}"  # the default, by index
        if want["type"] != "ugv":
            assert got.name == want["name"] and got.autopilot == want["autopilot"]
            assert got.home == tuple(want["home"]) and got.home_alt_m == want["home_alt_m"]
            assert got.payload is want["payload"]
        else:
            assert (got.name, got.home, got.payload) == ("vehicle0", None, None)
