"""Terrain classes and their parameters (Table I of the paper), and the terrain map.

The terrain map is one ``uint8`` raster of :class:`TerrainClass` codes on a :class:`Grid`.
Sources of terrain maps live beside this module: :mod:`planners.osm` (OpenStreetMap files and
downloads) and :mod:`planners.worldgen` (the procedural offline default world).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planners.errors import ValidationError
from planners.grid import Grid

__all__ = [
    "DEFAULT_TERRAIN_PARAMS",
    "TerrainClass",
    "TerrainMap",
    "TerrainParams",
    "TerrainTable",
]


class TerrainClass(IntEnum):
    """Terrain classes of Table I; the value is the code stored in terrain rasters."""

    ROAD = 0
    GRASSLAND = 1
    FARMLAND = 2
    WETLAND = 3
    WOODLAND = 4
    FOREST = 5
    BUILDING = 6
    WATER = 7
    UNKNOWN = 8

    @property
    def key(self) -> str:
        """Lower-case name used in mission files (``road``, ``grassland`` ...)."""
        return self.name.lower()

    @classmethod
    def from_key(cls, key: str) -> TerrainClass:
        try:
            return cls[key.strip().upper()]
        except KeyError:
            names = ", ".join(c.key for c in cls)
            raise ValidationError(f"unknown terrain class {key!r} (known: {names})") from None


N_CLASSES = len(TerrainClass)


@dataclass(frozen=True)
class TerrainParams:
    """Per-class parameters.

    delta_mu : Delta mu_l, offset of the class's exposure log-mean from the road's mu_0.
    sigma : sigma_l, prior log-standard-deviation of the exposure rate.
    speed_fraction : v_l, UGV speed as a fraction of v_max (0 = impassable).
    """

    delta_mu: float
    sigma: float
    speed_fraction: float

    def __post_init__(self) -> None:
        for name in ("delta_mu", "sigma", "speed_fraction"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValidationError(f"{name} must be a finite number, got {v!r}")
        if self.sigma < 0:
            raise ValidationError(f"sigma must be >= 0, got {self.sigma}")
        if not 0.0 <= self.speed_fraction <= 1.0:
            raise ValidationError(f"speed_fraction must be in [0, 1], got {self.speed_fraction}")


# Table I of the paper. Building and water share sigma 0.40 and are impassable.
DEFAULT_TERRAIN_PARAMS: Mapping[TerrainClass, TerrainParams] = {
    TerrainClass.ROAD: TerrainParams(0.00, 0.25, 1.00),
    TerrainClass.GRASSLAND: TerrainParams(0.10, 0.35, 0.50),
    TerrainClass.FARMLAND: TerrainParams(-0.20, 0.30, 0.40),
    TerrainClass.WETLAND: TerrainParams(0.40, 0.50, 0.20),
    TerrainClass.WOODLAND: TerrainParams(-0.80, 0.40, 0.30),
    TerrainClass.FOREST: TerrainParams(-1.60, 0.45, 0.15),
    TerrainClass.BUILDING: TerrainParams(1.20, 0.40, 0.00),
    TerrainClass.WATER: TerrainParams(0.80, 0.40, 0.00),
    TerrainClass.UNKNOWN: TerrainParams(0.20, 0.50, 0.60),
}


@dataclass(frozen=True)
class TerrainTable:
    """Parameters of every terrain class, as lookup arrays indexed by class code."""

    params: Mapping[TerrainClass, TerrainParams] = field(
        default_factory=lambda: dict(DEFAULT_TERRAIN_PARAMS)
    )

    def __post_init__(self) -> None:
        missing = [c.key for c in TerrainClass if c not in self.params]
        if missing:
            raise ValidationError(f"terrain table lacks classes: {', '.join(missing)}")

    @classmethod
    def from_overrides(cls, overrides: Mapping[str, Mapping[str, Any]] | None) -> TerrainTable:
        """Table I with per-class overrides, as a mission file's ``[terrain.<class>]`` tables.

        ``{"forest": {"speed_fraction": 0.1}}`` changes one field of one class; unknown class
        or field names raise :class:`ValidationError` naming them.
        """
        params = dict(DEFAULT_TERRAIN_PARAMS)
        fields = ("delta_mu", "sigma", "speed_fraction")
        for key, values in (overrides or {}).items():
            cls_ = TerrainClass.from_key(key)
            if not isinstance(values, Mapping):
                raise ValidationError(f"terrain.{key} must be a table of parameters")
            unknown = sorted(set(values) - set(fields))
            if unknown:
                raise ValidationError(
                    f"terrain.{key}: unknown parameter(s) {', '.join(unknown)} "
                    f"(known: {', '.join(fields)})"
                )
            base = params[cls_]
            merged = {f: values.get(f, getattr(base, f)) for f in fields}
            try:
                params[cls_] = TerrainParams(**merged)
            except ValidationError as exc:
                raise ValidationError(f"terrain.{key}: {exc}") from None
        return cls(params)

    def _array(self, name: str) -> NDArray[np.float64]:
        return np.array([getattr(self.params[c], name) for c in TerrainClass], dtype=np.float64)

    @property
    def delta_mu(self) -> NDArray[np.float64]:
        return self._array("delta_mu")

    @property
    def sigma(self) -> NDArray[np.float64]:
        return self._array("sigma")

    @property
    def speed_fraction(self) -> NDArray[np.float64]:
        return self._array("speed_fraction")


@dataclass(frozen=True, eq=False)
class TerrainMap:
    """A terrain class raster on a grid.

    classes : ``uint8`` array of shape ``grid.shape`` holding :class:`TerrainClass` codes.
    source : human-readable provenance (file name, query, ``procedural seed=...``).
    attribution : licence attribution to show with maps made from this terrain.
    """

    grid: Grid
    classes: NDArray[np.uint8]
    source: str = ""
    attribution: str = ""

    def __post_init__(self) -> None:
        if self.classes.shape != self.grid.shape:
            raise ValidationError(
                f"terrain raster shape {self.classes.shape} != grid shape {self.grid.shape}"
            )
        if self.classes.dtype != np.uint8:
            raise ValidationError(f"terrain raster must be uint8, got {self.classes.dtype}")
        if self.classes.size and int(self.classes.max()) >= N_CLASSES:
            raise ValidationError(f"terrain raster holds codes >= {N_CLASSES}")

    def shares(self) -> dict[TerrainClass, float]:
        """Fraction of the cells in each class."""
        counts = np.bincount(self.classes.ravel(), minlength=N_CLASSES)
        total = max(1, int(counts.sum()))
        return {c: float(counts[c]) / total for c in TerrainClass}

    def present(self) -> set[TerrainClass]:
        return {TerrainClass(int(v)) for v in np.unique(self.classes)}

    def speed_fraction(self, table: TerrainTable | None = None) -> NDArray[np.float64]:
        """v(x): UGV speed fraction per cell."""
        return (table or TerrainTable()).speed_fraction[self.classes]

    def passable(self, table: TerrainTable | None = None) -> NDArray[np.bool_]:
        return self.speed_fraction(table) > 0.0

    def prior_log_mean(self, mu0: float, table: TerrainTable | None = None) -> NDArray[np.float64]:
        """mu_ln(x) = mu_0 + Delta mu_l(x)."""
        return mu0 + (table or TerrainTable()).delta_mu[self.classes]

    def nearest_cell(
        self, row: float, col: float, mask: NDArray[np.bool_]
    ) -> tuple[int, int] | None:
        """The cell of ``mask`` nearest to ``(row, col)`` (Euclidean, in cells); None if empty."""
        rr, cc = np.nonzero(mask)
        if rr.size == 0:
            return None
        i = int(np.argmin((rr - row) ** 2 + (cc - col) ** 2))
        return (int(rr[i]), int(cc[i]))

    def prior_log_sigma(self, table: TerrainTable | None = None) -> NDArray[np.float64]:
        """sigma_ln(x) = sigma_l(x)."""
        return (table or TerrainTable()).sigma[self.classes]
