"""Pictures of terrain, belief layers and routes (matplotlib, off-screen)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap, LogNorm
from matplotlib.patches import Circle, Patch
from numpy.typing import NDArray

from gcs.files import atomic_output
from planners.belief import Threat
from planners.grid import Grid
from planners.terrain import TerrainClass, TerrainMap

TERRAIN_COLORS: dict[TerrainClass, str] = {
    TerrainClass.ROAD: "#4a4a4a",
    TerrainClass.GRASSLAND: "#b8d98a",
    TerrainClass.FARMLAND: "#eadb9a",
    TerrainClass.WETLAND: "#7fc8b8",
    TerrainClass.WOODLAND: "#6aa84f",
    TerrainClass.FOREST: "#2f6b2f",
    TerrainClass.BUILDING: "#c0504d",
    TerrainClass.WATER: "#4f81bd",
    TerrainClass.UNKNOWN: "#d9d2c5",
}


def terrain_cmap() -> ListedColormap:
    return ListedColormap([TERRAIN_COLORS[c] for c in TerrainClass])


def _extent_km(grid: Grid) -> tuple[float, float, float, float]:
    return (0.0, grid.width_m / 1e3, 0.0, grid.height_m / 1e3)


def _cells_to_km(
    grid: Grid, cells: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cell centres in km from the grid's south-west corner (x east, y north)."""
    c = np.asarray(cells, dtype=np.float64)
    x = (c[:, 1] + 0.5) * grid.cell_size_m / 1e3
    y = grid.height_m / 1e3 - (c[:, 0] + 0.5) * grid.cell_size_m / 1e3
    return x, y


def plot_route_map(
    path: str | Path,
    *,
    terrain: TerrainMap,
    lambda_risk: NDArray[np.float64],
    routes: Sequence[tuple[str, NDArray[np.intp], str]],
    waypoints: NDArray[np.intp] | None = None,
    threats: Sequence[Threat] = (),
    title: str = "",
) -> Path:
    """Two panels, terrain and lambda_risk, with routes ``(label, cells, colour)`` drawn on both.

    Written atomically (temporary file, then rename), so a reader never sees half a picture.
    """
    grid = terrain.grid
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(14, 7), constrained_layout=True)
    ext = _extent_km(grid)
    axes[0].imshow(
        terrain.classes,
        cmap=terrain_cmap(),
        vmin=-0.5,
        vmax=len(TerrainClass) - 0.5,
        extent=ext,
        interpolation="nearest",
    )
    lam = np.asarray(lambda_risk)
    im = axes[1].imshow(
        lam,
        cmap="magma",
        norm=LogNorm(vmin=max(float(lam.min()), 1e-6), vmax=float(lam.max())),
        extent=ext,
        interpolation="nearest",
    )
    fig.colorbar(im, ax=axes[1], shrink=0.8, label="lambda_risk [1/s]")
    x0, _, _, y1 = grid.bounds_xy
    for ax in axes:
        for label, cells, colour in routes:
            x, y = _cells_to_km(grid, cells)
            ax.plot(x, y, color=colour, lw=2.0, label=label)
        if waypoints is not None and len(waypoints):
            x, y = _cells_to_km(grid, waypoints)
            ax.plot(x, y, "o", ms=4, mfc="white", mec="black", label=f"{len(waypoints)} waypoints")
        for t in threats:
            ax.add_patch(
                Circle(
                    ((t.x_m - x0) / 1e3, (t.y_m - (y1 - grid.height_m)) / 1e3),
                    t.radius_m / 1e3,
                    fill=False,
                    ec="red",
                    lw=1.5,
                    ls="--",
                )
            )
        if routes:
            x, y = _cells_to_km(grid, routes[0][1][[0, -1]])
            ax.plot(x[0], y[0], "s", color="white", mec="black", ms=9)
            ax.plot(x[1], y[1], "*", color="yellow", mec="black", ms=14)
        ax.set_xlabel("east [km]")
        ax.set_ylabel("north [km]")
    axes[0].set_title("terrain")
    axes[1].set_title("exposure belief (risk surrogate)")
    handles = [Patch(color=TERRAIN_COLORS[c], label=c.key) for c in TerrainClass]
    axes[0].legend(handles=handles, loc="lower left", fontsize=7, ncol=3, framealpha=0.8)
    axes[1].legend(loc="lower left", fontsize=8, framealpha=0.8)
    if title:
        fig.suptitle(title)
    if terrain.attribution:
        fig.text(0.99, 0.005, terrain.attribution, ha="right", va="bottom", fontsize=7)
    with atomic_output(out) as tmp:
        fig.savefig(tmp, dpi=110, format=out.suffix.lstrip(".") or "png")
    plt.close(fig)
    return out
