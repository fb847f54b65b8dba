"""Block means of a big raster for display: the mission log's foxglove.Grid layers and the
Rerun view's layer images both show a whole-country grid (3.2 M cells) in blocks."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


def block_means(
    a: NDArray[np.floating], k: int, *, finite_only: bool = False
) -> NDArray[np.float64]:
    """The mean of each ``k x k`` block of ``a`` (the last blocks cut at the edge), summed in
    float64 over the block's non-NaN cells (``finite_only``: its finite cells), NaN for a block
    with none: ``np.nanmean`` of the blocks in one compiled pass, without the padded copies
    (numpy's took 60 ms a layer on 3.2 M cells)."""
    if a.ndim != 2:
        raise ValueError(f"block_means takes a 2-D array, got shape {a.shape}")
    if k < 1:
        raise ValueError(f"block size must be at least 1, got {k}")
    return _block_means(np.ascontiguousarray(a), int(k), bool(finite_only))


@numba.njit(cache=True, nogil=True)
def _block_means(a: NDArray[np.floating], k: int, finite_only: bool) -> NDArray[np.float64]:
    rows, cols = a.shape
    br = -(-rows // k)
    bc = -(-cols // k)
    s = np.zeros((br, bc))
    n = np.zeros((br, bc), dtype=np.int64)
    for r in range(rows):
        i = r // k
        for c in range(cols):
            v = np.float64(a[r, c])
            if v == v and (not finite_only or abs(v) < np.inf):
                j = c // k
                s[i, j] += v
                n[i, j] += 1
    out = np.empty((br, bc))
    for i in range(br):
        for j in range(bc):
            out[i, j] = s[i, j] / n[i, j] if n[i, j] > 0 else np.nan
    return out
