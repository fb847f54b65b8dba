"""The terrain cache on disk: a world made once is loaded in a fraction of a second later.

Importing a whole-country OSM extract (Liechtenstein: 3.2 M cells at 10 m) or generating a
25 km procedural world takes tens of seconds; the raster it gives is a few MB. Every process
that needs the same world -- the GCS, ``outrider sim``, each experiment worker, a rerun --
reads it from here instead.

Key: the SHA-256 of a JSON description of the world -- for an OSM file its path as given
(the data warnings a hit says again name it) and the **content hash** of the file (not its
time: a touched file still hits, an edited one misses), the crop bbox and the cell size; for
a procedural world its seed, size, cell size and road mapping -- together with the hash of
the code that makes terrain (``planners/osm.py``, with its ``TAG_MAPPING_VERSION``,
``worldgen.py``, ``terrain.py``, ``grid.py``), the versions of the libraries it rasterizes
with, and numpy's SIMD extensions on this CPU (the generator's rasters differ in the last bits
between AVX2 and AVX-512 machines). Any change to the file, the window, the mapping or that
code is a different key, so a stale raster is never served. Downloads (Overpass) are not
cached here (osmnx keeps its own HTTP cache).

Entries are ``<key>.npz`` (the class raster, compressed, and the grid, source, attribution
and the data warnings the import gave, which a hit says again) in :func:`cache_dir`:
``$OUTRIDER_CACHE_DIR`` if set (``off`` turns the cache off), else
``$XDG_CACHE_HOME/outrider/terrain`` or ``~/.cache/outrider/terrain``. An entry is written
to a temporary file in the same folder and renamed into place, so a reader (another worker)
never sees half of one; an entry that cannot be read is removed and the world made again. A
cache that cannot be written (read-only home, full disk) is said once and the world is used
as made. The folder is kept under :data:`MAX_BYTES` by removing the least recently used
entries.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import json
import logging
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from planners.grid import Grid
from planners.terrain import TerrainMap

__all__ = ["CACHE_FORMAT", "MAX_BYTES", "cache_dir", "cached_terrain", "file_sha256"]

log = logging.getLogger("outrider")

CACHE_FORMAT = 1
"""Version of the entry layout; part of every key."""
MAX_BYTES = 2 << 30
"""The folder is pruned to this size (least recently used entries first) after a write."""

_CODE = ("osm.py", "worldgen.py", "terrain.py", "grid.py")
_LIBS = ("numpy", "shapely", "geopandas", "osmnx", "osmium", "pyproj", "rasterio")
_code_hash: str | None = None
_unwritable_said: set[str] = set()


def cache_dir() -> Path | None:
    """The cache folder (see the module docstring), or None when the cache is off."""
    env = os.environ.get("OUTRIDER_CACHE_DIR")
    if env is not None:
        if env.strip().lower() in ("", "off", "0", "none"):
            return None
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "outrider" / "terrain"


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's content (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
    return h.hexdigest()


def _code_version() -> str:
    """The hash of the terrain-making code and the library versions (computed once)."""
    global _code_hash
    if _code_hash is None:
        h = hashlib.sha256()
        here = Path(__file__).resolve().parent.parent / "planners"
        for name in _CODE:
            h.update(name.encode())
            h.update((here / name).read_bytes())
        for lib in _LIBS:
            try:
                v = importlib.metadata.version(lib)
            except importlib.metadata.PackageNotFoundError:
                v = "-"
            h.update(f"{lib}={v};".encode())
        # numpy picks its SIMD loops by CPU, and they round in the last bit differently: the
        # generator's rasters differ between AVX2 and AVX-512 machines (docs/results), so a
        # cache folder shared between machines keeps one entry per kind
        try:
            simd = sorted(np.show_config(mode="dicts")["SIMD Extensions"]["found"])
        except (KeyError, TypeError, ValueError):
            simd = ["?"]
        h.update(("simd=" + ",".join(simd)).encode())
        _code_hash = h.hexdigest()
    return _code_hash


def _key(description: dict[str, Any]) -> str:
    text = json.dumps(
        {"format": CACHE_FORMAT, "code": _code_version(), **description}, sort_keys=True
    )
    return hashlib.sha256(text.encode()).hexdigest()[:40]


def _read(path: Path) -> tuple[TerrainMap, list[str]]:
    with open(path, "rb") as f, np.load(f, allow_pickle=False) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        classes = np.ascontiguousarray(z["classes"], dtype=np.uint8)
    grid = Grid.from_dict(meta["grid"])
    terrain = TerrainMap(
        grid, classes, source=str(meta["source"]), attribution=str(meta["attribution"])
    )
    return terrain, [str(w) for w in meta["warnings"]]


def _write(folder: Path, path: Path, terrain: TerrainMap, warnings: list[str]) -> None:
    meta = {
        "grid": terrain.grid.as_dict(),
        "source": terrain.source,
        "attribution": terrain.attribution,
        "warnings": warnings,
    }
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".part-", suffix=".npz", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(
                f,
                classes=terrain.classes,
                meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
            )
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _prune(folder: Path, keep: Path) -> None:
    entries = []
    for p in folder.glob("*.npz"):
        with contextlib.suppress(OSError):
            st = p.stat()
            entries.append((st.st_mtime, st.st_size, p))
    total = sum(size for _, size, _ in entries)
    for _, size, p in sorted(entries):
        if total <= MAX_BYTES:
            break
        if p != keep:
            with contextlib.suppress(OSError):
                p.unlink()
                total -= size


def cached_terrain(
    description: dict[str, Any],
    make: Callable[[Callable[[str], None]], TerrainMap],
    on_warning: Callable[[str], None],
) -> TerrainMap:
    """The terrain ``description`` names, from the cache or made by ``make(warn)`` and
    stored. ``make`` reports data warnings through the ``warn`` it is given; they reach
    ``on_warning`` now and again on every later hit."""
    folder = cache_dir()
    if folder is None:
        return make(on_warning)
    path = folder / f"{_key(description)}.npz"
    if path.is_file():
        try:
            terrain, warnings = _read(path)
        except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as exc:
            log.warning("terrain cache: %s cannot be read (%s); making the world again", path, exc)
            with contextlib.suppress(OSError):
                path.unlink()
        else:
            with contextlib.suppress(OSError):
                os.utime(path)
            for w in warnings:
                on_warning(w)
            return terrain
    said: list[str] = []

    def warn(message: str) -> None:
        said.append(message)
        on_warning(message)

    terrain = make(warn)
    try:
        _write(folder, path, terrain, said)
        _prune(folder, path)
    except OSError as exc:
        if str(folder) not in _unwritable_said:
            _unwritable_said.add(str(folder))
            log.warning(
                "terrain cache: cannot write %s (%s); worlds are made again each run "
                "(set OUTRIDER_CACHE_DIR to a writable folder, or to 'off')",
                folder,
                exc.strerror or exc,
            )
    return terrain
