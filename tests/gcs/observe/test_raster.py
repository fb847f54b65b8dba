"""The display rasters' block means against numpy's nanmean of each block."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.observe.raster import block_means


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("shape,k", [((601, 517), 3), ((7, 5), 2), ((4, 4), 1), ((5, 9), 10)])
def test_block_means_are_the_nanmean_of_each_block(
    dtype: type, shape: tuple[int, int], k: int
) -> None:
    rng = np.random.default_rng(shape[0] * 31 + k)
    a = rng.lognormal(-8.0, 2.0, shape).astype(dtype)
    a[rng.random(shape) < 0.2] = np.nan
    a[:k, :k] = np.nan  # a block of NaN only
    out = block_means(a, k)
    rows, cols = shape
    assert out.shape == (-(-rows // k), -(-cols // k)) and out.dtype == np.float64
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            block = a[i * k : (i + 1) * k, j * k : (j + 1) * k].astype(np.float64)
            if np.isnan(block).all():
                assert np.isnan(out[i, j])
            else:
                assert out[i, j] == pytest.approx(float(np.nanmean(block)), rel=1e-12)


def test_finite_only_leaves_out_infinities_and_int_layers_work() -> None:
    a = np.array([[1.0, np.inf, 3.0, -np.inf], [np.nan, 5.0, np.inf, np.inf]])
    assert np.array_equal(block_means(a, 2, finite_only=True), [[3.0, 3.0]])
    assert block_means(a, 2)[0, 0] == np.inf  # only NaN is left out by default
    own = np.arange(12).reshape(3, 4)
    assert np.array_equal(block_means(own, 2), [[2.5, 4.5], [8.5, 10.5]])
    with pytest.raises(ValueError, match="2-D"):
        block_means(np.zeros(4), 2)
    with pytest.raises(ValueError, match="at least 1"):
        block_means(own, 0)
