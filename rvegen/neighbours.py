"""Pairs of particle centres within a distance, through periodic images.

Shared by the metrics (:mod:`rvegen.analysis`) and the certificate
(:mod:`rvegen.verify`); built on :class:`scipy.spatial.cKDTree`.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = ["neighbour_pairs", "search_space"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def neighbour_pairs(
    center: FloatArray, box: FloatArray, periodic: NDArray[np.bool_], cutoff: float
) -> tuple[IntArray, IntArray, FloatArray]:
    """Every pair of centres at most ``cutoff`` apart, through periodic images.

    Parameters
    ----------
    center
        ``(N, 3)`` centres.
    box
        ``(2, 3)`` lower and upper corners of the container.
    periodic
        ``(3,)`` periodic axes.
    cutoff
        Largest centre distance reported.

    Returns
    -------
    first, second
        ``(M,)`` indices with ``first <= second``.
    separation
        ``(M, 3)`` vectors from the image of ``second`` to ``first``.

    Notes
    -----
    When ``2 cutoff`` does not exceed any periodic edge, a pair can meet
    through its minimum image only, and one periodic ``cKDTree`` finds it.
    Otherwise each periodic image of the cell is searched in turn, so a pair
    appears once per image within reach and a sphere can meet its own image
    (``first == second``).
    """
    box, periodic = np.asarray(box, dtype=np.float64), np.asarray(periodic, dtype=bool)
    size = box[1] - box[0]
    coords, boxsize, shifts = search_space(center, box, periodic, cutoff)
    tree = cKDTree(coords, boxsize=boxsize)
    found = []
    for shift in (s for s in shifts if s >= (0, 0, 0)):  # -shift is the same contact from j
        offset = np.array(shift) * size
        if shift == (0, 0, 0):
            pairs = tree.query_pairs(cutoff, output_type="ndarray")
            first, second = pairs[:, 0], pairs[:, 1]
        else:
            hits = tree.sparse_distance_matrix(cKDTree(coords + offset), cutoff,
                                               output_type="ndarray")
            first, second = hits["i"], hits["j"]
        separation = coords[first] - coords[second] - offset
        if boxsize is not None:  # minimum image
            edge = np.where(periodic, size, 1.0)
            separation -= np.where(periodic, edge * np.round(separation / edge), 0.0)
        found.append((first.astype(np.int64), second.astype(np.int64), separation))
    first, second, separation = (np.concatenate(part) for part in zip(*found, strict=True))
    swap = first > second
    first[swap], second[swap] = second[swap], first[swap]
    separation[swap] *= -1.0
    return first, second, separation


def search_space(
    center: FloatArray, box: FloatArray, periodic: NDArray[np.bool_], cutoff: float
) -> tuple[FloatArray, FloatArray | None, list[tuple[int, ...]]]:
    """Cell coordinates, a periodic tree's ``boxsize`` (None: search images), image shifts.

    Coordinates start at ``box[0]``, wrapped into ``[0, L)`` on periodic axes
    and shifted to be non-negative on the others, which get a ``boxsize``
    wide enough that nothing wraps.
    """
    size = box[1] - box[0]
    coords = np.asarray(center, dtype=np.float64).reshape(-1, 3) - box[0]
    wrapped = np.mod(coords, np.where(periodic, size, 1.0))
    coords = np.where(periodic, np.where(wrapped >= size, 0.0, wrapped), coords)
    coords -= np.where(periodic, 0.0, coords.min(axis=0, initial=0.0))
    if np.all(2.0 * cutoff <= size[periodic]):
        extent = coords.max(axis=0, initial=0.0)
        return coords, np.where(periodic, size, 3.0 * (extent + cutoff) + 1.0), [(0, 0, 0)]
    reach = [int(math.ceil(cutoff / size[a])) if periodic[a] else 0 for a in range(3)]
    return coords, None, list(itertools.product(*(range(-m, m + 1) for m in reach)))
