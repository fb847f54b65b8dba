"""The terrain cache on disk (gcs/terrain_cache.py): a hit is the same map without making it
again, any change to the file, window or mapping is a miss, a broken or unwritable cache never
stops a world from loading, and the import's data warnings are said again on a hit."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gcs.worlds as worlds
from gcs.terrain_cache import cache_dir
from planners.grid import Grid
from planners.terrain import TerrainClass
from tests.planners.test_osm import LAT0, LON0, OsmBuilder

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv("OUTRIDER_CACHE_DIR", str(folder))
    monkeypatch.setattr(worlds, "_CACHE", {})  # the in-memory cache would hide the disk's
    return folder


def small_osm(path: Path, *, forest: bool = True, broken_way: bool = False) -> Path:
    grid = Grid.centered_on(LAT0, LON0, size_m=800.0, cell_size_m=10.0)
    b = OsmBuilder(grid)
    b.road(row=40.5)
    if forest:
        b.rect(5, 5, 30, 30, {"landuse": "forest"})
    if broken_way:
        b.way([(50, 50), (60, 60)], {"natural": "scrub"}, extra_refs=[999_999])
    s, w, n, e = grid.bbox_latlon()
    return b.write(path, bounds=(s, w, n, e))


def count_makes(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    made: list[int] = []
    real = worlds._load_world

    def counting(**kw: object) -> object:
        made.append(1)
        return real(**kw)  # type: ignore[arg-type]

    monkeypatch.setattr(worlds, "_load_world", counting)
    return made


def drop_memory() -> None:
    worlds._CACHE.clear()


def test_a_second_load_comes_from_disk_and_is_the_same_map(
    tmp_path: Path, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    osm = small_osm(tmp_path / "a.osm")
    made = count_makes(monkeypatch)
    first = worlds.load_world(osm_file=osm)
    assert made == [1] and len(list(cache.glob("*.npz"))) == 1
    drop_memory()
    second = worlds.load_world(osm_file=osm)
    assert made == [1], "the second load made the world again"
    assert second.grid == first.grid
    assert second.source == first.source and second.attribution == first.attribution
    np.testing.assert_array_equal(second.classes, first.classes)
    assert (second.classes == TerrainClass.FOREST).any()


def test_an_edited_file_another_window_or_cell_size_is_made_again(
    tmp_path: Path, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    osm = small_osm(tmp_path / "a.osm")
    made = count_makes(monkeypatch)
    with_forest = worlds.load_world(osm_file=osm)
    drop_memory()
    stat = osm.stat()
    small_osm(osm, forest=False)  # same name, same folder: new content
    os.utime(osm, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # even with the old time
    drop_memory()
    without = worlds.load_world(osm_file=osm)
    assert made == [1, 1]
    assert (with_forest.classes == TerrainClass.FOREST).any()
    assert not (without.classes == TerrainClass.FOREST).any()
    s, w, n, e = without.grid.bbox_latlon()
    said: list[str] = []  # the window's edge meets the file's bounds: a warning, not a failure
    worlds.load_world(osm_file=osm, bbox=(s, w, (s + n) / 2, e), on_warning=said.append)
    worlds.load_world(osm_file=osm, cell_size_m=20.0, on_warning=said.append)
    assert len(made) == 4 and len(list(cache.glob("*.npz"))) == 4


def test_procedural_worlds_are_cached_by_seed_and_road_mapping(
    cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    made = count_makes(monkeypatch)
    a = worlds.load_world(seed=3, size_m=1000.0)
    drop_memory()
    b = worlds.load_world(seed=3, size_m=1000.0)
    assert made == [1]
    np.testing.assert_array_equal(a.classes, b.classes)
    worlds.load_world(seed=4, size_m=1000.0)
    worlds.load_world(seed=3, size_m=1000.0, road_mapping=1)
    assert len(made) == 3


def test_the_data_warnings_are_said_again_on_a_hit(tmp_path: Path, cache: Path) -> None:
    osm = small_osm(tmp_path / "broken.osm", broken_way=True)
    first: list[str] = []
    worlds.load_world(osm_file=osm, on_warning=first.append)
    drop_memory()
    again: list[str] = []
    worlds.load_world(osm_file=osm, on_warning=again.append)
    assert first and any("missing" in m for m in first), first
    assert again == first


def test_a_broken_entry_is_removed_and_the_world_made_again(
    tmp_path: Path, cache: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    osm = small_osm(tmp_path / "a.osm")
    good = worlds.load_world(osm_file=osm)
    (entry,) = cache.glob("*.npz")
    entry.write_bytes(entry.read_bytes()[:100])  # truncated (a crash of another writer)
    drop_memory()
    made = count_makes(monkeypatch)
    with caplog.at_level(logging.WARNING, logger="outrider"):
        again = worlds.load_world(osm_file=osm)
    assert made == [1]
    assert any("cannot be read" in r.getMessage() and str(entry) in r.getMessage()
               for r in caplog.records)  # fmt: skip
    np.testing.assert_array_equal(again.classes, good.classes)
    drop_memory()
    worlds.load_world(osm_file=osm)
    assert made == [1], "the rewritten entry is read"
    assert not list(cache.glob(".part-*")), "a temporary file was left"


def test_an_unwritable_cache_is_said_once_and_the_world_still_loads(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the cache folder should be")
    monkeypatch.setenv("OUTRIDER_CACHE_DIR", str(blocker / "cache"))
    monkeypatch.setattr(worlds, "_CACHE", {})
    import gcs.terrain_cache as tc

    monkeypatch.setattr(tc, "_unwritable_said", set())
    osm = small_osm(tmp_path / "a.osm")
    with caplog.at_level(logging.WARNING, logger="outrider"):
        t = worlds.load_world(osm_file=osm)
        drop_memory()
        worlds.load_world(osm_file=osm, cell_size_m=20.0)
    assert (t.classes == TerrainClass.ROAD).any()
    said = [r.getMessage() for r in caplog.records if "terrain cache" in r.getMessage()]
    assert len(said) == 1 and "cannot write" in said[0] and "OUTRIDER_CACHE_DIR" in said[0]


def test_off_turns_the_cache_off(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OUTRIDER_CACHE_DIR", "off")
    monkeypatch.setattr(worlds, "_CACHE", {})
    assert cache_dir() is None
    made = count_makes(monkeypatch)
    osm = small_osm(tmp_path / "a.osm")
    worlds.load_world(osm_file=osm)
    drop_memory()
    worlds.load_world(osm_file=osm)
    assert made == [1, 1]


def test_default_folder_follows_xdg(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("OUTRIDER_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache_dir() == tmp_path / "outrider" / "terrain"


def test_another_process_reads_what_one_wrote(tmp_path: Path, cache: Path) -> None:
    """The way the GCS, the simulator and experiment workers share it: a second process loads
    the world without importing the OSM reader (osmnx)."""
    osm = small_osm(tmp_path / "a.osm")
    code = (
        "import sys\nfrom gcs.worlds import load_world\n"
        f"t = load_world(osm_file={str(osm)!r})\n"
        "print(int((t.classes == 4).sum()), 'osmnx' in sys.modules)\n"
    )
    env = {**os.environ, "OUTRIDER_CACHE_DIR": str(cache)}
    outs = [
        subprocess.run(
            [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
            check=True, timeout=300,
        ).stdout.split()
        for _ in range(2)
    ]  # fmt: skip
    assert outs[0][0] == outs[1][0]
    assert outs[0][1] == "True" and outs[1][1] == "False", outs
