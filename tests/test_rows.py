"""unique_rows against numpy.unique(axis=0)."""

import numpy as np
import pytest

from rvegen.rows import unique_rows


@pytest.mark.parametrize("n", [1, 2, 7, 1000, 2_000_000, 3_000_000])
def test_unique_rows_is_numpy_unique(n):
    rng = np.random.default_rng(n)
    rows = np.sort(rng.integers(0, n, (5000, 3)), axis=1)
    rows[100:200] = rows[:100]  # repeats
    distinct, inverse, counts = unique_rows(rows, n)
    want, want_inverse, want_counts = np.unique(rows, axis=0, return_inverse=True,
                                                return_counts=True)
    assert np.array_equal(distinct, want)
    assert np.array_equal(inverse, want_inverse.reshape(-1))
    assert np.array_equal(counts, want_counts)
    assert np.array_equal(distinct[inverse], rows)


def test_no_rows():
    distinct, inverse, counts = unique_rows(np.zeros((0, 3), dtype=np.int64), 10)
    assert distinct.shape == (0, 3) and inverse.size == 0 and counts.size == 0
