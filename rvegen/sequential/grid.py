"""Uniform cell grid over the periodic cell, for neighbour queries in numba.

A sphere of radius ``r`` is registered in every cell overlapping the box
``[c - e, c + e]`` with ``e = max(0, r - h/2)`` (``h`` the cell edge): a small
sphere sits in the one cell holding its centre, a large one in every cell it
reaches into. A query for everything that may touch the box ``Q`` then scans
the cells overlapping ``Q`` grown by ``h/2`` on every side (a sphere meeting
``Q`` has its registration box within ``h/2`` of ``Q``). Duplicates of large
spheres are removed with a per-sphere stamp. The cost of a query depends on
the local number density, not on the number of spheres placed.

The grid is a set of flat arrays, so the numba kernels can carry it around:
``params = [hx, hy, hz, Lx, Ly]``, ``shape = [nx, ny, nz]``, ``head`` (one entry
per cell, ``-1`` when empty), ``next_entry`` and ``entry_sphere`` (a linked list
of registrations), ``counters = [entries used, query stamp]`` and ``stamp``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["Grid", "grid_insert", "grid_query", "grid_scan", "grid_layer"]


class Grid:
    """Arrays of a cell grid with room for ``capacity`` spheres (grown by the driver)."""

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
        self.per_sphere = span[0] * span[1] * span[2]
        self.next_entry = np.empty(0, dtype=np.int64)
        self.entry_sphere = np.empty(0, dtype=np.int64)
        self.counters = np.zeros(2, dtype=np.int64)
        self.stamp = np.zeros(0, dtype=np.int64)
        self.reserve(capacity)

    def reserve(self, capacity: int) -> None:
        """Make room for ``capacity`` spheres in all."""
        entries = capacity * self.per_sphere
        if entries > self.next_entry.size:
            self.next_entry = _grown(self.next_entry, entries)
            self.entry_sphere = _grown(self.entry_sphere, entries)
        if capacity > self.stamp.size:
            self.stamp = _grown(self.stamp, capacity, fill=0)


def _grown(array: np.ndarray, size: int, fill: int = -1) -> np.ndarray:
    out = np.full(size, fill, dtype=array.dtype)
    out[: array.size] = array
    return out


@nb.njit(cache=True, error_model="numpy")
def _axis_range(lo: float, hi: float, h: float, n: int, periodic: bool) -> tuple[int, int]:
    i0 = int(math.floor(lo / h))
    i1 = int(math.floor(hi / h))
    if periodic:
        if i1 - i0 + 1 >= n:
            return 0, n - 1
        return i0, i1
    return max(i0, 0), min(i1, n - 1)


@nb.njit(cache=True, error_model="numpy")
def grid_insert(sphere, center, radius, params, shape, head, next_entry, entry_sphere, counters):
    """Register sphere ``sphere`` (centre in the cell, radius) in the grid."""
    half = 0.5 * params[2]
    ext = max(0.0, radius - half)
    nx, ny, nz = shape[0], shape[1], shape[2]
    x0, x1 = _axis_range(center[0] - ext, center[0] + ext, params[0], nx, True)
    y0, y1 = _axis_range(center[1] - ext, center[1] + ext, params[1], ny, True)
    z0, z1 = _axis_range(center[2] - ext, center[2] + ext, params[2], nz, False)
    for ix in range(x0, x1 + 1):
        cx = ix % nx
        for iy in range(y0, y1 + 1):
            cy = iy % ny
            for iz in range(z0, z1 + 1):
                cell = (cx * ny + cy) * nz + iz
                entry = counters[0]
                counters[0] += 1
                entry_sphere[entry] = sphere
                next_entry[entry] = head[cell]
                head[cell] = entry


@nb.njit(cache=True, error_model="numpy")
def grid_query(lo, hi, params, shape, head, next_entry, entry_sphere, counters, stamp, out):
    """Spheres that may meet the box ``[lo, hi]``; written to ``out``, count returned."""
    half = 0.5 * params[2]
    nz = shape[2]
    z0, z1 = _axis_range(lo[2] - half, hi[2] + half, params[2], nz, False)
    counters[1] += 1
    return grid_scan(lo, hi, z0, z1, 0, params, shape, head, next_entry, entry_sphere,
                     counters[1], stamp, out)


@nb.njit(cache=True, error_model="numpy")
def grid_layer(z, params, shape):
    """Index of the layer of cells holding height ``z`` (clipped to the grid)."""
    return min(max(int(math.floor(z / params[2])), 0), shape[2] - 1)


@nb.njit(cache=True, error_model="numpy")
def grid_scan(lo, hi, z0, z1, count, params, shape, head, next_entry, entry_sphere, mark,
              stamp, out):
    """Append to ``out[count:]`` the unstamped spheres of layers ``z0..z1`` near ``[lo, hi]``."""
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
                    sphere = entry_sphere[entry]
                    if stamp[sphere] != mark:
                        stamp[sphere] = mark
                        out[count] = sphere
                        count += 1
                    entry = next_entry[entry]
    return count
