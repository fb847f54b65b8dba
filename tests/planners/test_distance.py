"""The exact distance transform the corridor layer takes: scipy's, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.ndimage

from planners.distance import distance_to
from planners.errors import ValidationError


def _cases(seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for density in (0.0005, 0.01, 0.2, 0.7):
        for _ in range(25):
            rows, cols = (int(v) for v in rng.integers(1, 60, 2))
            f = rng.random((rows, cols)) < density
            if not f.any():
                f[rng.integers(rows), rng.integers(cols)] = True
            out.append(f)
    route = np.zeros((300, 500), dtype=bool)  # a route-like polyline, as the corridor has
    route[150, 20:400] = True
    route[30:290, 399] = True
    route[np.arange(30, 150), np.arange(100, 220)] = True
    out.append(route)
    one = np.zeros((1, 7), dtype=bool)
    one[0, 6] = True
    out += [one, one.T.copy(), np.ones((5, 5), dtype=bool)]
    return out


@pytest.mark.parametrize("cell_size", [10.0, 1.0, 25.0, 0.5])
def test_distance_is_scipys_to_the_bit_for_exact_cell_sizes(cell_size: float) -> None:
    for f in _cases(0):
        want = scipy.ndimage.distance_transform_edt(~f, sampling=cell_size)
        np.testing.assert_array_equal(distance_to(f, cell_size), want)


def test_other_cell_sizes_agree_to_the_last_bit_of_a_tie() -> None:
    for f in _cases(1):
        for s in (7.3, 0.37, 12.345):
            want = scipy.ndimage.distance_transform_edt(~f, sampling=s)
            got = distance_to(f, s)
            np.testing.assert_allclose(got, want, rtol=4e-16, atol=0)
            # and the squared cell distance is the same integer everywhere
            np.testing.assert_array_equal(np.rint((got / s) ** 2), np.rint((want / s) ** 2))


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValidationError, match="at least one feature"):
        distance_to(np.zeros((4, 4), dtype=bool), 10.0)
    with pytest.raises(ValidationError, match="2-D"):
        distance_to(np.ones(4, dtype=bool), 10.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValidationError, match="positive"):
            distance_to(np.ones((2, 2), dtype=bool), bad)
