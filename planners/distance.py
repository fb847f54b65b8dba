"""Exact Euclidean distance transform of a grid, to its nearest feature cell.

``distance_to(features, cell_size_m)`` is ``scipy.ndimage.distance_transform_edt(~features,
sampling=cell_size_m)``, the same float64 for every cell, 10-20x faster on large grids (it is
what the corridor layer of the reward takes on every UGV route change; scipy's feature
transform and its index arrays cost ~0.2-0.6 s on the 3.2 M cells of a country).

The algorithm is Felzenszwalb & Huttenlocher's separable transform ("Distance Transforms of
Sampled Functions", Theory of Computing 8, 2012) on integer cell offsets:

1. along each column, the offset ``g`` (in rows) to the nearest feature of that column (two
   sweeps over the rows, row-major so each is a pass over contiguous memory);
2. along each row, the lower envelope of the parabolas ``(c - q)^2 + g(q)^2`` gives the
   nearest feature's column ``q*`` and row offset ``g(q*)`` of each cell.

Both are exact: every quantity is an integer below 2^31, and the envelope's breakpoints are
rationals with a denominator of at most twice the row length, which float64 division never
rounds across an integer. The distance is then formed as scipy forms it from its feature
transform, ``sqrt((dr * s)^2 + (dc * s)^2)``, so for a whole-number (or any dyadic) cell size
``s``, where every term is exact, the result is bit for bit scipy's. Where two features are
equally near, either may be taken; with any other cell size their two roundings may then
differ in the last bit (the distance is still correctly rounded for the pair taken).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from planners.errors import ValidationError

__all__ = ["distance_to"]


@numba.njit(cache=True, nogil=True)
def _column_offsets(features: NDArray[np.bool_], g: NDArray[np.int32]) -> None:
    """g[r, c] = |r - r'| to the nearest feature (r', c) of column c, or _FAR."""
    rows, cols = features.shape
    far = np.int32(1 << 30)
    for c in range(cols):
        g[0, c] = 0 if features[0, c] else far
    for r in range(1, rows):
        for c in range(cols):
            if features[r, c]:
                g[r, c] = 0
            else:
                up = g[r - 1, c]
                g[r, c] = up + 1 if up < far else far
    for r in range(rows - 2, -1, -1):
        for c in range(cols):
            down = g[r + 1, c] + 1
            if down < g[r, c]:
                g[r, c] = down


@numba.njit(cache=True, nogil=True)
def _row_envelopes(g: NDArray[np.int32], s: float, out: NDArray[np.float64]) -> None:
    """out[r, c] = sqrt((dr s)^2 + (dc s)^2) of the nearest feature, from the column offsets."""
    rows, cols = g.shape
    far = np.int32(1 << 30)
    v = np.empty(cols, dtype=np.int64)  # columns of the parabolas in the envelope
    z = np.empty(cols + 1, dtype=np.float64)  # their left breakpoints
    for r in range(rows):
        gr = g[r]
        k = -1
        for q in range(cols):
            if gr[q] >= far:
                continue
            fq = np.int64(gr[q]) * gr[q] + np.int64(q) * q
            if k < 0:
                k = 0
                v[0] = q
                z[0] = -np.inf
                continue
            while True:  # z[0] = -inf: the first parabola is never popped
                p = v[k]
                x = (fq - (np.int64(gr[p]) * gr[p] + p * p)) / (2.0 * (q - p))
                if x > z[k]:
                    break
                k -= 1
            k += 1
            v[k] = q
            z[k] = x
        z[k + 1] = np.inf
        j = 0
        for c in range(cols):
            while z[j + 1] < c:
                j += 1
            q = v[j]
            dr = float(gr[q]) * s
            dc = float(c - q) * s
            out[r, c] = math.sqrt(dr * dr + dc * dc)


def distance_to(features: NDArray[np.bool_], cell_size_m: float) -> NDArray[np.float64]:
    """Distance [m] from each cell centre to the nearest cell where ``features`` is True
    (0 on them); ``scipy.ndimage.distance_transform_edt(~features, sampling=cell_size_m)``.
    At least one feature is needed."""
    f = np.ascontiguousarray(features, dtype=np.bool_)
    if f.ndim != 2:
        raise ValidationError(f"distance_to takes a 2-D mask, got shape {f.shape}")
    if not (isinstance(cell_size_m, (int, float)) and math.isfinite(cell_size_m)) or not (
        cell_size_m > 0
    ):
        raise ValidationError(f"cell size must be a positive number, got {cell_size_m!r}")
    if not f.any():
        raise ValidationError("distance_to needs at least one feature cell")
    g = np.empty(f.shape, dtype=np.int32)
    _column_offsets(f, g)
    out = np.empty(f.shape, dtype=np.float64)
    _row_envelopes(g, float(cell_size_m), out)
    return out
