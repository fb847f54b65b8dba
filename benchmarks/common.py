"""Helpers shared by the benchmarks: timing, worlds, threat sampling."""

from __future__ import annotations

import contextlib
import math
import os
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planners.belief import Threat
from planners.grid import Grid
from planners.terrain import TerrainMap

LIECHTENSTEIN_WINDOW = (47.1834, 9.5041, 47.2286, 9.5702)  # (south, west, north, east), SOURCES.md


def osm_dir() -> Path:
    """Where the shared OSM extracts are: $OUTRIDER_OSM_DIR, else ../shared/osm beside the repo."""
    env = os.environ.get("OUTRIDER_OSM_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "shared" / "osm"


def time_call(fn: Callable[[], Any], *, repeat: int, warmup: int = 1) -> tuple[float, Any]:
    """Median wall time of ``fn`` over ``repeat`` runs [s], and its last result."""
    result = None
    for _ in range(warmup):
        result = fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def sample_threats(
    grid: Grid,
    rng: np.random.Generator,
    n: int,
    *,
    near_cells: NDArray[np.intp] | None = None,
    n_near: int = 0,
) -> list[Threat]:
    """``n`` threat zones with PARAMETERS.md's radius (150-350 m) and multiplier (log-uniform
    4-12); the first ``n_near`` are centred on random cells of ``near_cells`` (e.g. a route)."""
    threats = []
    for i in range(n):
        if i < n_near and near_cells is not None and len(near_cells):
            r, c = near_cells[int(rng.integers(len(near_cells)))]
            x, y = grid.cell_to_world(r, c)
        else:
            x0, y0, x1, y1 = grid.bounds_xy
            x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        radius = float(rng.uniform(150.0, 350.0))
        mult = float(math.exp(rng.uniform(math.log(4.0), math.log(12.0))))
        threats.append(Threat(i, float(x), float(y), radius, mult))
    return threats


def far_apart_cells(
    terrain: TerrainMap,
    passable_component: NDArray[np.bool_],
    rng: np.random.Generator,
    n_pairs: int,
    min_dist_m: float,
) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """Random (start, goal) pairs of road cells in one connected component, far apart."""
    from planners.terrain import TerrainClass

    road = (terrain.classes == TerrainClass.ROAD) & passable_component
    rr, cc = np.nonzero(road)
    pairs = []
    d = terrain.grid.cell_size_m
    while len(pairs) < n_pairs:
        i, j = rng.integers(len(rr), size=2)
        if math.hypot(rr[i] - rr[j], cc[i] - cc[j]) * d >= min_dist_m:
            pairs.append(((int(rr[i]), int(cc[i])), (int(rr[j]), int(cc[j]))))
    return pairs


def rss_kb(pid: int) -> int | None:
    """A process's resident memory [kB] (Linux /proc), None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


@contextlib.contextmanager
def running_sim(speedup: float, err: Path) -> Iterator[list[str]]:
    """``outrider sim`` (the default mission's fleet) on free ports at ``speedup``, its stderr
    to ``err``, for the duration of the block; yields its GCS-side endpoints (in the mission's
    order: the UGV first, uav3 last). Its stdin closed at the end: it exits."""
    import subprocess
    import sys

    from gcs.cli.demo import _read_ready

    root = Path(__file__).resolve().parents[1]
    with open(err, "w", encoding="utf-8") as f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "sim", "--speedup", f"{speedup:g}",
             "--base-port", "0", "--exit-on-stdin-eof"],
            cwd=root, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=f, text=True,
        )  # fmt: skip
        try:
            yield list(_read_ready(proc, 180.0, err)["endpoints"])
        finally:
            if proc.stdin is not None:
                proc.stdin.close()
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()
