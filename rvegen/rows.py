"""Distinct rows of small non-negative integers (mesh faces), fast.

``numpy.unique(..., axis=0)`` sorts rows as structured records, which on the
millions of faces of a tetrahedral mesh costs seconds. A row of three node
numbers below ``n`` is one integer ``(a n + b) n + c`` when ``n^3`` fits in 63
bits (up to 2,097,151 nodes), and one sort of those keys does the same work;
larger meshes fall back to ``numpy.unique``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["unique_rows"]


def unique_rows(rows: NDArray, n: int) -> tuple[NDArray, NDArray, NDArray]:
    """Distinct rows of an ``(m, 3)`` array of integers in ``[0, n)``, in sorted order, with
    the index of each input row's distinct row and how many input rows each distinct row has
    (``numpy.unique(rows, axis=0, return_inverse=True, return_counts=True)``)."""
    rows = np.asarray(rows)
    if len(rows) == 0 or rows.shape[1] != 3 or int(n) ** 3 >= 2**63:
        distinct, inverse, counts = np.unique(rows, axis=0, return_inverse=True,
                                              return_counts=True)
        return distinct, inverse.reshape(-1), counts
    base = np.int64(n)
    key = (rows[:, 0].astype(np.int64) * base + rows[:, 1]) * base + rows[:, 2]
    order = np.argsort(key, kind="stable")
    ordered = key[order]
    new = np.concatenate([[True], ordered[1:] != ordered[:-1]])
    group = np.cumsum(new) - 1
    inverse = np.empty(len(rows), dtype=np.int64)
    inverse[order] = group
    first = np.flatnonzero(new)
    counts = np.diff(np.append(first, len(rows)))
    value = ordered[first]
    distinct = np.stack([value // (base * base), (value // base) % base, value % base], axis=1)
    return distinct.astype(rows.dtype), inverse, counts
