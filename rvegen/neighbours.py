"""Pairs of particle centres within a distance, through periodic images: a cell list.

Shared by the metrics (:mod:`rvegen.analysis`), the certificate
(:mod:`rvegen.verify`) and the mesher. The centres are sorted into cubic-ish
cells at least as wide as the search distance (or a fraction of it, see
:func:`cell_list`), and each cell is compared with the cells around it; every
pair is found once, from the cell that comes first. The work is linear in the
number of centres at a fixed density, and the passes run in parallel over
cells (numba ``prange``) with results that do not depend on the thread count.
This is independent of the deposition kernel's own grid
(:mod:`rvegen.sequential.grid`), so the certificate built on it checks that
kernel rather than repeating it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

__all__ = ["contact_counts", "neighbour_pairs", "cell_list", "pair_histogram"]

#: cells per search distance: the pair search (short reach, few centres per cell)
#: and the histogram (a reach of many diameters) have their own optimum
PAIR_SPLIT = 1.0
HISTOGRAM_SPLIT = (3.0, 3.0, 10.0)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def neighbour_pairs(
    center: FloatArray, box: FloatArray, periodic: NDArray[np.bool_], cutoff: float,
    radius: FloatArray | None = None,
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
        Largest centre distance reported; with ``radius``, the largest surface
        gap ``|c_i - c_j| - r_i - r_j`` reported instead.
    radius
        Optional ``(N,)`` radii: pairs are then kept by their gap, which
        spares a polydisperse packing the pairs of small spheres within the
        reach of two large ones.

    Returns
    -------
    first, second
        ``(M,)`` indices with ``first <= second``.
    separation
        ``(M, 3)`` vectors from the image of ``second`` to ``first``.

    Notes
    -----
    Each periodic image within reach is a pair of its own: when ``2 cutoff``
    does not exceed any periodic edge only the minimum image can be, and
    otherwise a pair appears once per image within reach and a centre can
    meet its own image (``first == second``). Pairs are listed cell by cell,
    the same order for the same input.
    """
    center = np.ascontiguousarray(np.asarray(center, dtype=np.float64).reshape(-1, 3))
    box, periodic = np.asarray(box, dtype=np.float64), np.asarray(periodic, dtype=bool)
    n = center.shape[0]
    if radius is None:
        grow = np.zeros(n)
        reach = float(cutoff)
    else:
        grow = np.ascontiguousarray(radius, dtype=np.float64)
        reach = float(cutoff) + 2.0 * float(grow.max(initial=0.0))
    if n == 0 or not reach >= 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    cells = cell_list(center, box, periodic, reach, PAIR_SPLIT)
    grow = np.ascontiguousarray(grow[cells[1]])
    capacity = _run_capacity(reach, cells[3], cells[4], cells[6])
    grow_max = float(grow.max(initial=0.0))
    none_i, none_s = np.zeros(1, dtype=np.int64), np.zeros((0, 3))
    counts = _pair_pass(*cells, grow, float(cutoff), grow_max, capacity,  # type: ignore[call-arg]
                        _chunks(n), none_i, none_i, none_i, none_s, False)
    start = np.zeros(counts.size + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    first = np.empty(start[-1], dtype=np.int64)
    second = np.empty(start[-1], dtype=np.int64)
    separation = np.empty((start[-1], 3))
    _pair_pass(*cells, grow, float(cutoff), grow_max, capacity,  # type: ignore[call-arg]
               _chunks(n), start, first, second, separation, True)
    return first, second, separation


def contact_counts(center: FloatArray, box: FloatArray, periodic: NDArray[np.bool_],
                   radius: FloatArray, tolerance: float) -> IntArray:
    """Number of spheres touching each sphere, without listing the pairs.

    A pair touches when ``|c_i - c_j| - r_i - r_j <= tolerance * min(r_i, r_j)``;
    each periodic image is a contact of its own, and a sphere touching its own
    image counts it twice (once from each side), as counting both ends of every
    pair of :func:`neighbour_pairs` does. Each row looks at all its neighbours,
    so rows never write to each other's counts and the pass runs in parallel.
    """
    center = np.ascontiguousarray(np.asarray(center, dtype=np.float64).reshape(-1, 3))
    box, periodic = np.asarray(box, dtype=np.float64), np.asarray(periodic, dtype=bool)
    n = center.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    r_max = float(np.max(radius))
    slack = r_max * float(tolerance)
    reach = slack + 2.0 * r_max
    cells = cell_list(center, box, periodic, reach, PAIR_SPLIT)
    grow = np.ascontiguousarray(np.asarray(radius, dtype=np.float64)[cells[1]])
    capacity = _run_capacity(reach, cells[3], cells[4], cells[6])
    counts = _contact_pass(*cells, grow, slack, r_max, float(tolerance),  # type: ignore[call-arg]
                           capacity, _chunks(n))
    out = np.empty(n, dtype=np.int64)
    out[cells[1]] = counts
    return out


@nb.njit(cache=True, parallel=True)
def _contact_pass(coords, order, cell_start, shape, width, size, periodic, grow, cutoff, grow_max,
                  tolerance, capacity, chunks):
    """Touching neighbours of every row (all of them: no half of the pairs)."""
    n = coords.shape[0]
    counts = np.zeros(n, dtype=np.int64)
    for chunk in nb.prange(chunks):
        runs = np.empty((capacity, 5))
        for a in range(chunk * n // chunks, (chunk + 1) * n // chunks):
            xa, ya, za = coords[a, 0], coords[a, 1], coords[a, 2]
            n_runs = _runs(xa, ya, za, cutoff + grow[a] + grow_max, cell_start, shape, width,
                           size, periodic, -1, runs)
            found = 0
            for k in range(n_runs):
                sx, sy, sz = runs[k, 2], runs[k, 3], runs[k, 4]
                itself = sx == 0.0 and sy == 0.0 and sz == 0.0
                for b in range(int(runs[k, 0]), int(runs[k, 1])):
                    if itself and b == a:
                        continue
                    ex, ey, ez = _separation(xa, ya, za, coords, b, sx, sy, sz)
                    d2 = ex * ex + ey * ey + ez * ez
                    pair_reach = cutoff + grow[a] + grow[b]
                    if d2 > pair_reach * pair_reach:
                        continue
                    gap = math.sqrt(d2) - (grow[a] + grow[b])
                    if gap <= tolerance * min(grow[a], grow[b]):
                        found += 1
            counts[a] = found
    return counts


def cell_list(center: FloatArray, box: FloatArray, periodic: NDArray[np.bool_], reach: float,
              split: float | tuple[float, float, float] = 1.0):
    """Centres sorted into cells, for searches up to ``reach``.

    Returns ``(coords, order, cell_start, shape, width, size, periodic)``:
    coordinates from ``box[0]`` (wrapped into ``[0, L)`` on periodic axes) in
    cell order (x, then y, then z: the cells of a column along z are
    consecutive), which centre each row is, where each cell's rows start, the
    number of cells and their width per axis, the box size and the periodic
    axes. Cells are about ``reach / split`` wide (``split`` per axis, or one for
    all), but never fewer than about
    one centre per cell on average (a periodic axis holds a whole number of
    them), so a tiny reach in a large box costs no memory.
    """
    size = box[1] - box[0]
    coords = np.asarray(center, dtype=np.float64).reshape(-1, 3) - box[0]
    # wrap into [0, L) on periodic axes; np.mod leaves values already there as they are,
    # so only the others (few: packings keep their centres wrapped) are computed
    stray = periodic & ((coords < 0.0) | (coords >= size))
    if stray.any():
        rows, axes = np.nonzero(stray)
        wrapped = np.mod(coords[rows, axes], size[axes])
        coords[rows, axes] = np.where(wrapped >= size[axes], 0.0, wrapped)
    coords -= np.where(periodic, 0.0, coords.min(axis=0, initial=0.0))
    extent = np.where(periodic, size, coords.max(axis=0, initial=0.0))
    n = max(coords.shape[0], 1)
    per_axis = np.broadcast_to(np.asarray(split, dtype=np.float64), (3,))
    wanted = np.maximum(reach / np.maximum(per_axis, 1e-300), 1e-300)
    # about one centre per cell at least: the cells' volume is at least the box's over n
    floor = float(np.prod(np.maximum(extent, 1e-300)) / n) / float(np.prod(wanted))
    wanted = wanted * max(1.0, floor) ** (1.0 / 3.0)
    shape = np.clip(np.floor(extent / wanted), 1, 1 << 20).astype(np.int64)
    width = np.where(periodic, np.maximum(extent, 1e-300) / shape, wanted)
    shape = np.where(periodic, shape, np.floor(extent / width).astype(np.int64) + 1)
    index = np.minimum((coords / width).astype(np.int64), shape - 1)
    flat = (index[:, 0] * shape[1] + index[:, 1]) * shape[2] + index[:, 2]
    order, cell_start = counting_sort(flat, int(np.prod(shape)))
    return (np.ascontiguousarray(coords[order]), order, cell_start, shape.astype(np.int64),
            width.astype(np.float64), np.asarray(size, dtype=np.float64),
            np.asarray(periodic, dtype=np.bool_))


@nb.njit(cache=True)
def counting_sort(flat, n_cells):
    """Rows in cell order, stable (as ``argsort(kind="stable")``), and where each cell starts."""
    start = np.zeros(n_cells + 1, dtype=np.int64)
    for cell in flat:
        start[cell + 1] += 1
    for cell in range(n_cells):
        start[cell + 1] += start[cell]
    fill = start[:-1].copy()
    order = np.empty(flat.size, dtype=np.int64)
    for row in range(flat.size):
        order[fill[flat[row]]] = row
        fill[flat[row]] += 1
    return order, start


def _chunks(n: int) -> int:
    return max(1, min(n, 16 * nb.get_num_threads()))


@nb.njit(cache=True)
def _wrap(j, n):
    """``j // n`` for ``n > 0``, without a division in the common cases."""
    if j >= 0:
        return 0 if j < n else (1 if j < 2 * n else j // n)
    return -1 if j >= -n else j // n


@nb.njit(cache=True)
def _runs(x, y, z, reach, cell_start, shape, width, size, periodic, self_row, runs):
    """Runs of rows (of the cell order) that may hold a neighbour of the point ``(x, y, z)``.

    Columns of cells whose rectangle lies within ``reach`` of the point in x and y
    are taken; in each, only the cells within the chord ``reach`` allows in z. A
    run is a stretch of consecutive cells of one column through one periodic image,
    so its rows are consecutive: ``runs[k] = (first row, end row, sx, sy, sz)``.
    With ``self_row >= 0`` only half the pairs are kept, so that each unordered pair
    (with its image) comes once: runs through a negative image are left out, and
    through no image only the rows after ``self_row``. Returns the number of runs.
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    wx, wy, wz = width[0], width[1], width[2]
    count = 0
    jx0, jx1 = int(math.floor((x - reach) / wx)), int(math.floor((x + reach) / wx))
    if not periodic[0]:
        jx0, jx1 = max(jx0, 0), min(jx1, nx - 1)
    jy0, jy1 = int(math.floor((y - reach) / wy)), int(math.floor((y + reach) / wy))
    if not periodic[1]:
        jy0, jy1 = max(jy0, 0), min(jy1, ny - 1)
    for jx in range(jx0, jx1 + 1):
        gx = max(0.0, jx * wx - x, x - (jx + 1) * wx)
        wrap_x = _wrap(jx, nx) if periodic[0] else 0
        for jy in range(jy0, jy1 + 1):
            gy = max(0.0, jy * wy - y, y - (jy + 1) * wy)
            left = reach * reach - gx * gx - gy * gy
            if left < 0.0:
                continue
            wrap_y = _wrap(jy, ny) if periodic[1] else 0
            column = ((jx - wrap_x * nx) * ny + (jy - wrap_y * ny)) * nz
            chord = math.sqrt(left)
            jz, jz1 = int(math.floor((z - chord) / wz)), int(math.floor((z + chord) / wz))
            if not periodic[2]:
                jz, jz1 = max(jz, 0), min(jz1, nz - 1)
            while jz <= jz1:
                wrap_z = _wrap(jz, nz) if periodic[2] else 0
                last = min(jz1, (wrap_z + 1) * nz - 1) if periodic[2] else jz1
                first_row = cell_start[column + jz - wrap_z * nz]
                end_row = cell_start[column + last - wrap_z * nz + 1]
                jz = last + 1
                if self_row >= 0:
                    if wrap_x < 0 or (wrap_x == 0 and (wrap_y < 0 or (wrap_y == 0 and wrap_z < 0))):
                        continue
                    if wrap_x == 0 and wrap_y == 0 and wrap_z == 0:
                        first_row = max(first_row, self_row + 1)
                if first_row >= end_row:
                    continue
                if count == runs.shape[0]:
                    return -1
                runs[count, 0], runs[count, 1] = first_row, end_row
                runs[count, 2] = wrap_x * size[0]
                runs[count, 3] = wrap_y * size[1]
                runs[count, 4] = wrap_z * size[2]
                count += 1
    return count


def _run_capacity(reach: float, shape: IntArray, width: FloatArray, periodic) -> int:
    """Most runs one point can have (columns times the z runs of one column)."""
    across = [int(math.floor(2 * reach / w)) + 2 for w in width[:2]]
    z_runs = int(math.ceil(2 * reach / (shape[2] * width[2]))) + 2 if periodic[2] else 1
    return across[0] * across[1] * z_runs


@nb.njit(cache=True)
def _separation(xa, ya, za, coords, b, sx, sy, sz):
    """Vector from the image ``(sx, sy, sz)`` of row ``b`` to the point: differences first,
    then the image, so minimum images round as ``scipy.spatial.cKDTree``'s do (contact
    distances of a bed sit exactly on the pair distribution's bin edges)."""
    return (xa - coords[b, 0]) - sx, (ya - coords[b, 1]) - sy, (za - coords[b, 2]) - sz


@nb.njit(cache=True)
def _pairs_of_row(coords, grow, cutoff, grow_max, cell_start, shape, width, size, periodic, a,
                  runs, order, start, first, second, separation, fill):
    """Pairs of row ``a`` with later rows (or images); counted, or written from ``start``."""
    xa, ya, za = coords[a, 0], coords[a, 1], coords[a, 2]
    n_runs = _runs(xa, ya, za, cutoff + grow[a] + grow_max, cell_start, shape, width, size,
                   periodic, a, runs)
    count = 0
    for k in range(n_runs):
        sx, sy, sz = runs[k, 2], runs[k, 3], runs[k, 4]
        for b in range(int(runs[k, 0]), int(runs[k, 1])):
            ex, ey, ez = _separation(xa, ya, za, coords, b, sx, sy, sz)
            pair_reach = cutoff + grow[a] + grow[b]
            if ex * ex + ey * ey + ez * ez > pair_reach * pair_reach:
                continue
            if fill:
                i, j = order[a], order[b]
                m = start + count
                if i <= j:
                    first[m], second[m] = i, j
                    separation[m, 0], separation[m, 1], separation[m, 2] = ex, ey, ez
                else:
                    first[m], second[m] = j, i
                    separation[m, 0], separation[m, 1], separation[m, 2] = -ex, -ey, -ez
            count += 1
    return count


@nb.njit(cache=True, parallel=True)
def _pair_pass(coords, order, cell_start, shape, width, size, periodic, grow, cutoff, grow_max,
               capacity, chunks, start, first, second, separation, fill):
    """Pairs of every row: counted (``fill`` False), or written from ``start[row]``."""
    n = coords.shape[0]
    counts = np.zeros(n, dtype=np.int64)
    for chunk in nb.prange(chunks):
        runs = np.empty((capacity, 5))
        for a in range(chunk * n // chunks, (chunk + 1) * n // chunks):
            counts[a] = _pairs_of_row(coords, grow, cutoff, grow_max, cell_start, shape, width,
                                      size, periodic, a, runs, order, start[a] if fill else 0,
                                      first, second, separation, fill)
    return counts


def pair_histogram(center: FloatArray, box: FloatArray, periodic: NDArray[np.bool_],
                   key: IntArray, n_keys: int, r_max: float, dr: float) -> IntArray:
    """Ordered pair counts by ``(key[i], key[j], bin)`` for centre distances below ``r_max``.

    Bin ``b`` holds distances in ``[b dr, (b + 1) dr)``; every pair counts in
    both orders, once per periodic image within reach (a centre's own images
    included, itself not). Returns an ``(n_keys, n_keys, n_bins)`` array of
    integers, ``n_bins = floor(r_max / dr)`` (to within 1e-9 of a bin, as
    :func:`rvegen.analysis` makes its edges).
    """
    center = np.ascontiguousarray(np.asarray(center, dtype=np.float64).reshape(-1, 3))
    n_bins = max(int(math.floor(r_max / dr + 1e-9)), 0)
    if center.shape[0] == 0 or n_bins == 0:
        return np.zeros((n_keys, n_keys, n_bins), dtype=np.int64)
    cells = cell_list(center, np.asarray(box, dtype=np.float64), np.asarray(periodic, dtype=bool),
                      n_bins * dr, HISTOGRAM_SPLIT)
    key = np.ascontiguousarray(np.asarray(key, dtype=np.int64)[cells[1]])
    capacity = _run_capacity(n_bins * dr, cells[3], cells[4], cells[6])
    columns = np.ascontiguousarray(cells[0].T)
    counts = _histogram(*cells, key, n_keys, n_bins, float(dr), capacity,  # type: ignore[call-arg]
                        _chunks(center.shape[0]), columns)
    return counts.reshape(n_keys, n_keys, n_bins)


#: distances of one run of candidates computed at once (a loop numba vectorises)
_BLOCK = 256


@nb.njit(cache=True, parallel=True)
def _histogram(coords, order, cell_start, shape, width, size, periodic, key, n_keys, n_bins, dr,
               capacity, chunks, columns):
    """Unordered pair counts by ``(key[i], key[j], bin)``, each pair once (symmetrised after).

    ``columns`` holds ``coords`` as three contiguous rows, so the distances of a
    run of candidates are computed in vector registers, as ``sqrt(d^2) * (1 / dr)``
    clipped to ``n_bins + 1/2``; every candidate is then counted without a branch,
    those past the last bin in a spare bin ``n_bins``. A quotient within ``1e-9``
    of a whole number (a distance on a bin edge: contact distances are) is done
    again exactly as ``int(sqrt(d^2) / dr)``; elsewhere the two agree, as the
    product is within a few ulps of the quotient. The counts are those of one
    division per pair.
    """
    n = coords.shape[0]
    r_max = n_bins * dr
    r2 = r_max * r_max
    inv = 1.0 / dr
    clip = n_bins + 0.5
    stride = n_bins + 1
    partial = np.zeros((chunks, n_keys * n_keys * stride), dtype=np.int64)
    xs, ys, zs = columns[0], columns[1], columns[2]
    for chunk in nb.prange(chunks):
        hist = partial[chunk]
        runs = np.empty((capacity, 5))
        quotient = np.empty(_BLOCK)
        for a in range(chunk * n // chunks, (chunk + 1) * n // chunks):
            xa, ya, za = xs[a], ys[a], zs[a]
            row = key[a] * n_keys
            n_runs = _runs(xa, ya, za, r_max, cell_start, shape, width, size, periodic, a, runs)
            for k in range(n_runs):
                sx, sy, sz = runs[k, 2], runs[k, 3], runs[k, 4]
                first, end = int(runs[k, 0]), int(runs[k, 1])
                while first < end:
                    m = min(end - first, _BLOCK)
                    for i in range(m):
                        b = first + i
                        ex = (xa - xs[b]) - sx
                        ey = (ya - ys[b]) - sy
                        ez = (za - zs[b]) - sz
                        quotient[i] = min(math.sqrt(ex * ex + ey * ey + ez * ez) * inv, clip)
                    for i in range(m):
                        q = quotient[i]
                        bin_ = int(q)
                        fraction = q - bin_
                        if fraction < 1e-9 or fraction > 1.0 - 1e-9:
                            ex, ey, ez = _separation(xa, ya, za, coords, first + i, sx, sy, sz)
                            d2 = ex * ex + ey * ey + ez * ez
                            bin_ = n_bins if d2 >= r2 else min(int(math.sqrt(d2) / dr), n_bins)
                        hist[(row + key[first + i]) * stride + bin_] += 1
                    first += m
    counts = partial.sum(axis=0).reshape(n_keys, n_keys, stride)[:, :, :n_bins]
    return (counts + counts.transpose(1, 0, 2)).reshape(-1)
