"""Uniform cell grid over the periodic cell, for neighbour queries in numba.

A sphere of radius ``r`` is registered in every cell overlapping the box
``[c - e, c + e]`` with ``e = max(0, r - h/2)`` (``h`` the cell edge): a small
sphere sits in the one cell holding its centre, a large one in every cell it
reaches into. A query for everything that may touch the box ``Q`` then scans
the cells overlapping ``Q`` grown by ``h/2`` on every side (a sphere meeting
``Q`` has its registration box within ``h/2`` of ``Q``). The cost of a query
depends on the local number density, not on the number of spheres placed.

Each registration is one row of ``entries``: the sphere's centre and radius,
the row of the next registration in the same cell (``-1`` ends the list) and
the sphere's index, stored as ``-1 - index`` when the sphere is registered in
more than one cell. A query copies the rows it finds, centre, radius and index,
into its output buffer, so the caller reads them from memory it has just
written instead of from the placement-ordered arrays: one cache line per
candidate. Only spheres registered more than once can come up twice in one
query; they alone are stamped to remove the duplicates.

The grid is a set of flat arrays, so the numba kernels can carry it around:
``params = [hx, hy, hz, Lx, Ly]``, ``shape = [nx, ny, nz]``, ``head`` (one entry
per cell, ``-1`` when empty), ``entries`` (rows ``x, y, z, r, next, code``),
``counters = [entries used, query stamp]`` and ``stamp``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from rvegen.sequential.compiled import leaf

__all__ = ["Grid", "grid_insert", "grid_query", "grid_scan", "grid_layer", "FOUND_COLUMNS"]

#: columns of a registration row: x, y, z, r, next row, sphere code
ENTRY_COLUMNS = 6
#: columns of a query's output row: x, y, z, r, sphere index
FOUND_COLUMNS = 5


class Grid:
    """Arrays of a cell grid for up to ``capacity`` spheres (grown by the driver)."""

    def __init__(self, size: tuple[float, float, float], cell: float, top: float, capacity: int,
                 r_max: float):
        lx, ly, _ = size
        nx = max(1, int(lx // cell))
        ny = max(1, int(ly // cell))
        nz = max(1, int(math.ceil(top / cell)) + 1)
        self.params = np.array([lx / nx, ly / ny, cell, lx, ly], dtype=np.float64)
        self.shape = np.array([nx, ny, nz], dtype=np.int64)
        self.head = np.full(nx * ny * nz, -1, dtype=np.int64)
        span = [int(math.ceil(2 * max(0.0, r_max - cell / 2) / h)) + 2 for h in self.params[:3]]
        #: registrations one sphere can need at most
        self.per_sphere = span[0] * span[1] * span[2]
        self.entries = np.empty((0, ENTRY_COLUMNS), dtype=np.float64)
        self.counters = np.zeros(2, dtype=np.int64)
        self.stamp = np.zeros(0, dtype=np.int64)
        self.reserve(capacity, 0)

    def reserve(self, capacity: int, adding: int) -> None:
        """Make room for ``capacity`` spheres in all, ``adding`` of them before the next call."""
        if capacity > self.stamp.size:
            self.stamp = _grown(self.stamp, capacity, fill=0)
        needed = int(self.counters[0]) + adding * self.per_sphere
        if needed > self.entries.shape[0]:
            size = max(needed, int(1.5 * self.entries.shape[0]), 1024)
            grown = np.empty((size, ENTRY_COLUMNS), dtype=np.float64)
            grown[: self.entries.shape[0]] = self.entries
            self.entries = grown

    def arrays(self) -> tuple:
        """The tuple the kernels take."""
        return (self.params, self.shape, self.head, self.entries, self.counters, self.stamp)


def _grown(array: np.ndarray, size: int, fill: int = -1) -> np.ndarray:
    out = np.full(size, fill, dtype=array.dtype)
    out[: array.size] = array
    return out


@nb.njit(cache=True, error_model="numpy", inline="always")
def _axis_range(lo: float, hi: float, h: float, n: int, periodic: bool) -> tuple[int, int]:
    i0 = int(math.floor(lo / h))
    i1 = int(math.floor(hi / h))
    if periodic:
        if i1 - i0 + 1 >= n:
            return 0, n - 1
        return i0, i1
    return max(i0, 0), min(i1, n - 1)


@leaf
def grid_insert(sphere, center, radius, params, shape, head, entries, counters):
    """Register sphere ``sphere`` (centre in the cell, radius) in the grid."""
    half = 0.5 * params[2]
    ext = max(0.0, radius - half)
    nx, ny, nz = shape[0], shape[1], shape[2]
    x0, x1 = _axis_range(center[0] - ext, center[0] + ext, params[0], nx, True)
    y0, y1 = _axis_range(center[1] - ext, center[1] + ext, params[1], ny, True)
    z0, z1 = _axis_range(center[2] - ext, center[2] + ext, params[2], nz, False)
    single = x0 == x1 and y0 == y1 and z0 == z1
    code = sphere if single else -1 - sphere
    for ix in range(x0, x1 + 1):
        cx = ix % nx
        for iy in range(y0, y1 + 1):
            cy = iy % ny
            for iz in range(z0, z1 + 1):
                cell = (cx * ny + cy) * nz + iz
                entry = counters[0]
                counters[0] += 1
                entries[entry, 0] = center[0]
                entries[entry, 1] = center[1]
                entries[entry, 2] = center[2]
                entries[entry, 3] = radius
                entries[entry, 4] = head[cell]
                entries[entry, 5] = code
                head[cell] = entry


@nb.njit(cache=True, error_model="numpy", inline="always")
def grid_query(lo, hi, params, shape, head, entries, counters, stamp, out):
    """Spheres that may meet the box ``[lo, hi]``; rows of ``out`` (x, y, z, r, index), count returned."""
    half = 0.5 * params[2]
    nz = shape[2]
    z0, z1 = _axis_range(lo[2] - half, hi[2] + half, params[2], nz, False)
    counters[1] += 1
    return grid_scan(lo, hi, z0, z1, 0, params, shape, head, entries, counters[1], stamp, out)


@leaf
def grid_layer(z, params, shape):
    """Index of the layer of cells holding height ``z`` (clipped to the grid)."""
    return min(max(int(math.floor(z / params[2])), 0), shape[2] - 1)


@nb.njit(cache=True, error_model="numpy", inline="always")
def grid_scan(lo, hi, z0, z1, count, params, shape, head, entries, mark, stamp, out):
    """Append to ``out[count:]`` the spheres of layers ``z0..z1`` near ``[lo, hi]``.

    A sphere registered in several cells is skipped when already stamped with ``mark``.
    """
    half = 0.5 * params[2]
    nx, ny, nz = shape[0], shape[1], shape[2]
    x0, x1 = _axis_range(lo[0] - half, hi[0] + half, params[0], nx, True)
    y0, y1 = _axis_range(lo[1] - half, hi[1] + half, params[1], ny, True)
    for ix in range(x0, x1 + 1):
        cx = ix % nx
        for iy in range(y0, y1 + 1):
            cy = iy % ny
            for iz in range(z0, z1 + 1):
                entry = head[(cx * ny + cy) * nz + iz]
                while entry >= 0:
                    row = entry
                    entry = int(entries[row, 4])
                    code = int(entries[row, 5])
                    if code < 0:
                        code = -1 - code
                        if stamp[code] == mark:
                            continue
                        stamp[code] = mark
                    for column in range(4):
                        out[count, column] = entries[row, column]
                    out[count, 4] = code
                    count += 1
    return count
