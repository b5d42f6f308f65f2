"""Structure metrics of sphere packings: density, coordination, pair distribution.

The metrics follow Zhou, Zhang & Chen (2009), *J. Manuf. Sci. Eng.* 131,
031004: packing density, the coordination number of each sphere and its
distribution, and the pair distribution function ``g(r) = dN / (N_t r dr)``
(their Eq. 12). The usual normalised partial ``g_ab(r)`` is provided as well.
Neighbours are found with :class:`scipy.spatial.cKDTree`; distances on
periodic axes are minimum-image distances.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from rvegen.errors import InputError
from rvegen.packing import Packing

__all__ = [
    "neighbour_pairs", "sphere_volume_in_slab", "packing_density", "bulk_density",
    "contacts", "coordination_numbers", "coordination_histogram",
    "pair_distribution_paper", "partial_pair_distribution", "analyse",
]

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
    Coordinates are shifted so that ``box[0]`` is the origin and wrapped into
    the cell on periodic axes. When ``2 cutoff`` does not exceed any periodic
    edge, a pair can meet through its minimum image only, and one periodic
    ``cKDTree`` (``boxsize``) finds it; non-periodic axes get a box wide enough
    that nothing wraps. Otherwise each periodic image of the cell is searched
    in turn, so a pair appears once per image within reach and a sphere can
    meet its own image (``first == second``).
    """
    center = np.asarray(center, dtype=np.float64).reshape(-1, 3)
    periodic = np.asarray(periodic, dtype=bool)
    size = box[1] - box[0]
    coords = center - box[0]
    wrapped = np.mod(coords, np.where(periodic, size, 1.0))
    coords = np.where(periodic, np.where(wrapped >= size, 0.0, wrapped), coords)
    if center.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    if np.all(2.0 * cutoff <= size[periodic]):
        return _pairs_minimum_image(coords, size, periodic, cutoff)
    return _pairs_by_images(coords, size, periodic, cutoff)


def _pairs_minimum_image(
    coords: FloatArray, size: FloatArray, periodic: NDArray[np.bool_], cutoff: float
) -> tuple[IntArray, IntArray, FloatArray]:
    coords = coords - np.where(periodic, 0.0, np.minimum(coords.min(axis=0), 0.0))
    extent = coords.max(axis=0)
    boxsize = np.where(periodic, size, 3.0 * (extent + cutoff) + 1.0)
    pairs = cKDTree(coords, boxsize=boxsize).query_pairs(cutoff, output_type="ndarray")
    first, second = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    separation = coords[first] - coords[second]
    edge = np.where(periodic, size, 1.0)
    separation -= np.where(periodic, edge * np.round(separation / edge), 0.0)
    return first, second, separation


def _pairs_by_images(
    coords: FloatArray, size: FloatArray, periodic: NDArray[np.bool_], cutoff: float
) -> tuple[IntArray, IntArray, FloatArray]:
    reach = [int(math.ceil(cutoff / size[a])) if periodic[a] else 0 for a in range(3)]
    tree = cKDTree(coords)
    found = []
    for shift in itertools.product(*(range(-m, m + 1) for m in reach)):
        offset = np.array(shift) * size
        if shift == (0, 0, 0):
            pairs = tree.query_pairs(cutoff, output_type="ndarray")
            first, second = pairs[:, 0], pairs[:, 1]
        elif shift > (0, 0, 0):  # the image at -shift is the same contact seen from j
            other = cKDTree(coords + offset)
            hits = tree.sparse_distance_matrix(other, cutoff, output_type="ndarray")
            first, second = hits["i"], hits["j"]
        else:
            continue
        found.append((first, second, coords[first] - coords[second] - offset))
    first = np.concatenate([f[0] for f in found]).astype(np.int64)
    second = np.concatenate([f[1] for f in found]).astype(np.int64)
    separation = np.concatenate([f[2] for f in found])
    swap = first > second
    first[swap], second[swap] = second[swap], first[swap]
    separation[swap] *= -1.0
    return first, second, separation


def _require_spheres(packing: Packing, what: str) -> None:
    if not packing.is_spheres:
        raise InputError(f"{what} is defined for sphere packings only (packing key 'kind' "
                         f"holds {sorted(set(packing.kind.tolist()))})")


def sphere_volume_in_slab(
    center_z: FloatArray | float, radius: FloatArray | float, z0: float, z1: float
) -> FloatArray:
    """Volume of each sphere between the planes ``z = z0`` and ``z = z1``.

    Notes
    -----
    The part of a sphere below a plane at height ``h`` above the sphere's
    bottom is a spherical cap, ``pi h^2 (3 r - h) / 3`` with ``h`` clipped to
    ``[0, 2 r]``; the slab holds the cap below ``z1`` minus the cap below ``z0``.

    Examples
    --------
    >>> round(float(sphere_volume_in_slab(0.0, 1.0, 0.0, 5.0)), 6)  # a hemisphere
    2.094395
    """
    if z1 < z0:
        raise ValueError(f"slab planes out of order: z0={z0} > z1={z1}")
    center_z = np.asarray(center_z, dtype=np.float64)
    radius = np.asarray(radius, dtype=np.float64)
    return _volume_below(center_z, radius, z1) - _volume_below(center_z, radius, z0)


def _volume_below(center_z: FloatArray, radius: FloatArray, plane: float) -> FloatArray:
    height = np.clip(plane - (center_z - radius), 0.0, 2.0 * radius)
    return np.pi * height**2 * (3.0 * radius - height) / 3.0


def _volume_in_z_slab(packing: Packing, z0: float, z1: float) -> float:
    center_z, radius = packing.center[:, 2], packing.radius
    if not packing.periodic[2]:
        return float(sphere_volume_in_slab(center_z, radius, z0, z1).sum())
    lo, height = packing.box[0, 2], packing.size[2]
    center_z = lo + np.mod(center_z - lo, height)
    images = (sphere_volume_in_slab(center_z + k * height, radius, z0, z1) for k in (-1, 0, 1))
    return float(sum(v.sum() for v in images))


def packing_density(packing: Packing) -> float:
    """Sphere volume inside the box over the box volume.

    Notes
    -----
    Zhou, Zhang & Chen (2009), Section 3. On a non-periodic z axis a sphere
    cut by the bottom or top plane counts only with its part between them
    (:func:`sphere_volume_in_slab`); on periodic axes every sphere counts
    whole. Non-periodic x and y walls are not clipped: spheres are assumed to
    lie inside them.
    """
    _require_spheres(packing, "packing_density")
    volume = _volume_in_z_slab(packing, packing.box[0, 2], packing.box[1, 2])
    return volume / float(np.prod(packing.size))


def bulk_density(packing: Packing, margin: float) -> tuple[float, tuple[float, float]]:
    """Density of the core slab ``[z_lo + margin, z_hi - margin]``.

    Returns the sphere volume inside the slab over the slab volume, and the
    slab's planes. The margin keeps the loose layers at the floor and at the
    top of a bed out of the estimate; see :func:`packing_density` for clipping.
    """
    _require_spheres(packing, "bulk_density")
    z0, z1 = float(packing.box[0, 2] + margin), float(packing.box[1, 2] - margin)
    if margin < 0 or z1 <= z0:
        raise ValueError(f"core margin {margin} leaves no slab in a box {packing.size[2]} high")
    slab_volume = float(packing.size[0] * packing.size[1]) * (z1 - z0)
    return _volume_in_z_slab(packing, z0, z1) / slab_volume, (z0, z1)


def _touching(packing: Packing, tolerance: float) -> tuple[IntArray, IntArray]:
    if tolerance < 0:
        raise ValueError(f"contact tolerance must not be negative, got {tolerance}")
    radius = packing.radius
    if packing.n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cutoff = 2.0 * float(radius.max()) * (1.0 + tolerance)
    first, second, separation = neighbour_pairs(
        packing.center, packing.box, packing.periodic, cutoff)
    gap = np.linalg.norm(separation, axis=1) - (radius[first] + radius[second])
    keep = gap <= tolerance * np.minimum(radius[first], radius[second])
    return first[keep], second[keep]


def contacts(packing: Packing, tolerance: float = 1e-6) -> IntArray:
    """Sphere pairs in contact, as rows ``(i, j)`` with ``i < j``.

    Two spheres touch when their surface gap ``|c_i - c_j| - (r_i + r_j)`` is
    at most ``tolerance * min(r_i, r_j)`` (a tolerance relative to the smaller
    radius), with minimum-image distances on periodic axes.

    Notes
    -----
    A pair is listed once per periodic image through which it touches; only
    a periodic edge shorter than four radii allows more than one, or a row
    ``(i, i)`` for a sphere touching its own image.
    """
    _require_spheres(packing, "contacts")
    first, second = _touching(packing, tolerance)
    order = np.lexsort((second, first))
    return np.stack([first[order], second[order]], axis=1)


def coordination_numbers(packing: Packing, tolerance: float = 1e-6) -> IntArray:
    """Number of sphere-sphere contacts of each sphere (the floor is not counted).

    Notes
    -----
    The coordination number of Zhou, Zhang & Chen (2009): the number of
    spheres in contact with a given sphere, with contacts as in :func:`contacts`.
    """
    pairs = contacts(packing, tolerance)
    return np.bincount(pairs.ravel(), minlength=packing.n).astype(np.int64)


def coordination_histogram(numbers: IntArray) -> list[int]:
    """Number of spheres with each coordination number ``0 .. max``."""
    return [int(c) for c in np.bincount(np.asarray(numbers, dtype=np.int64))]


def _bins(r_max: float, dr: float) -> tuple[FloatArray, FloatArray]:
    if dr <= 0 or r_max < dr:
        raise ValueError(f"pair distribution bins need 0 < dr <= r_max, got dr={dr}, "
                         f"r_max={r_max}")
    edges = dr * np.arange(int(math.floor(r_max / dr + 1e-9)) + 1)
    return edges, 0.5 * (edges[1:] + edges[:-1])


def _histogram(distance: FloatArray, edges: FloatArray) -> FloatArray:
    index = np.floor(distance / (edges[1] - edges[0])).astype(np.int64)
    index = index[index < edges.size - 1]
    return np.bincount(index, minlength=edges.size - 1).astype(np.float64)


def _centre_distances(packing: Packing, cutoff: float) -> tuple[IntArray, IntArray, FloatArray]:
    first, second, separation = neighbour_pairs(
        packing.center, packing.box, packing.periodic, cutoff)
    return first, second, np.linalg.norm(separation, axis=1)


def pair_distribution_paper(
    packing: Packing, r_max: float, dr: float
) -> tuple[FloatArray, FloatArray]:
    """Pair distribution function of Zhou, Zhang & Chen (2009), Eq. (12).

    Returns the bin centres ``r`` and ``g(r) = dN / (N_t r dr)``, with ``dN``
    the number of unordered pairs whose centres are ``[r - dr/2, r + dr/2)``
    apart and ``N_t`` the number of particles.

    Notes
    -----
    The definition is not normalised by the shell volume, so ``g`` grows with
    ``r`` in a uniform medium, and in a perfect FCC lattice the third shell
    (24 neighbours) outweighs the first. Uses centres only, so it applies to
    any particle kind; there is no correction for non-periodic walls.
    """
    edges, centres = _bins(r_max, dr)
    _, _, distance = _centre_distances(packing, float(edges[-1]))
    counts = _histogram(distance, edges)
    return centres, counts / (max(packing.n, 1) * centres * dr)


def _reference_region(packing: Packing, r_max: float) -> tuple[NDArray[np.bool_], float]:
    lo, hi = packing.box[0] + r_max, packing.box[1] - r_max
    inside = (packing.center >= lo) & (packing.center <= hi)
    inside |= packing.periodic
    extent = np.where(packing.periodic, packing.size, np.maximum(hi - lo, 0.0))
    return np.all(inside, axis=1), float(np.prod(extent))


def partial_pair_distribution(
    packing: Packing, r_max: float, dr: float
) -> tuple[FloatArray, dict[tuple[int, int], FloatArray]]:
    """Normalised partial pair distributions ``g_ab(r)`` for phases ``a <= b``.

    Returns the bin centres and ``{(a, b): g_ab}``; ``g_ab`` is NaN where no
    reference particle (or no phase-``b`` centre) lies in the reference region.

    Notes
    -----
    ``g_ab(r) = n_ab(r) / (N_a rho_b 4/3 pi ((r + dr)^3 - r^3))`` (Allen &
    Tildesley, *Computer Simulation of Liquids*, Sec. 2.6): ``N_a`` reference
    particles of phase ``a`` are those whose centre lies at least ``r_max``
    from every non-periodic face, so their shells are complete; ``n_ab``
    counts the phase-``b`` neighbours of the references in each shell (self
    excluded); ``rho_b`` is the number density of phase-``b`` centres in that
    reference region. ``g_ab -> 1`` at large ``r`` for an ideal gas.
    """
    edges, centres = _bins(r_max, dr)
    is_reference, region_volume = _reference_region(packing, float(edges[-1]))
    first, second, distance = _centre_distances(packing, float(edges[-1]))
    source = np.concatenate([first, second])
    target = np.concatenate([second, first])
    distance = np.concatenate([distance, distance])
    shell = 4.0 / 3.0 * np.pi * (edges[1:] ** 3 - edges[:-1] ** 3)
    phase = packing.phase
    phases = np.unique(phase).tolist()
    partial: dict[tuple[int, int], FloatArray] = {}
    for a, b in itertools.combinations_with_replacement(phases, 2):
        n_reference = int(np.sum(is_reference & (phase == a)))
        n_region_b = int(np.sum(is_reference & (phase == b)))
        if n_reference == 0 or n_region_b == 0:
            partial[(a, b)] = np.full(centres.size, np.nan)
            continue
        use = is_reference[source] & (phase[source] == a) & (phase[target] == b)
        counts = _histogram(distance[use], edges)
        partial[(a, b)] = counts / (n_reference * (n_region_b / region_volume) * shell)
    return centres, partial


def _population_name(packing: Packing, phase: int) -> str:
    names = packing.population_names
    return names[phase] if 0 <= phase < len(names) else f"phase {phase}"


def _json_floats(values: FloatArray) -> list[float | None]:
    return [None if math.isnan(v) else float(v) for v in np.asarray(values).tolist()]


def _by_population(packing: Packing, numbers: IntArray) -> dict[str, dict[str, object]]:
    result: dict[str, dict[str, object]] = {}
    for phase in np.unique(packing.phase).tolist():
        mine = numbers[packing.phase == phase]
        result[_population_name(packing, phase)] = {
            "n": int(mine.size),
            "mean": float(mine.mean()),
            "histogram": coordination_histogram(mine),
        }
    return result


def _pdf_defaults(packing: Packing, r_max: float | None, dr: float | None) -> tuple[float, float]:
    mean_radius = float(packing.radius.mean())
    if r_max is None:
        periodic_edges = packing.size[packing.periodic]
        half_edge = 0.5 * float(periodic_edges.min()) if periodic_edges.size else math.inf
        r_max = min(10.0 * mean_radius, half_edge)
    return float(r_max), float(mean_radius / 20.0 if dr is None else dr)


def _pair_distribution_json(packing: Packing, r_max: float, dr: float) -> dict[str, object]:
    r, g_paper = pair_distribution_paper(packing, r_max, dr)
    _, partial = partial_pair_distribution(packing, r_max, dr)
    named = {f"{_population_name(packing, a)}-{_population_name(packing, b)}": _json_floats(g)
             for (a, b), g in partial.items()}
    return {"r": _json_floats(r), "g_paper": _json_floats(g_paper), "partial": named,
            "r_max": r_max, "dr": dr}


def analyse(
    packing: Packing,
    *,
    contact_tolerance: float = 1e-6,
    core_margin: float | None = None,
    pdf_r_max: float | None = None,
    pdf_dr: float | None = None,
) -> dict[str, object]:
    """All structure metrics of a sphere packing, as a JSON-serialisable dict.

    Parameters
    ----------
    packing
        A non-empty sphere packing.
    contact_tolerance
        Relative surface gap counted as a contact (see :func:`contacts`).
    core_margin
        Margin of :func:`bulk_density`; default three mean diameters, at most
        40 % of the box height.
    pdf_r_max, pdf_dr
        Range and bin width of the pair distributions; default five mean
        diameters (at most half the smallest periodic edge) and a twentieth
        of the mean radius.

    Notes
    -----
    Keys: ``n_particles``, ``packing_density``, ``bulk_density``,
    ``bulk_slab``, ``mean_coordination``, ``coordination_histogram``,
    ``contact_tolerance``, ``coordination_by_population``, ``floor_contacts``,
    ``box`` and ``pair_distribution`` (``r``, ``g_paper``, ``partial`` keyed
    ``"large-small"``, ``r_max``, ``dr``); undefined values are ``None``.
    Metrics as in Zhou, Zhang & Chen (2009).
    """
    _require_spheres(packing, "analyse")
    if packing.n == 0:
        raise InputError("cannot analyse a packing without particles")
    numbers = coordination_numbers(packing, contact_tolerance)
    radius = packing.radius
    if core_margin is None:
        core_margin = min(6.0 * float(radius.mean()), 0.4 * float(packing.size[2]))
    bulk, (z0, z1) = bulk_density(packing, core_margin)
    floor_gap = packing.center[:, 2] - radius - packing.box[0, 2]
    on_floor = 0 if packing.periodic[2] else int(np.sum(floor_gap <= contact_tolerance * radius))
    r_max, dr = _pdf_defaults(packing, pdf_r_max, pdf_dr)
    return {
        "n_particles": packing.n,
        "packing_density": packing_density(packing),
        "bulk_density": bulk,
        "bulk_slab": [z0, z1],
        "mean_coordination": float(numbers.mean()),
        "coordination_histogram": coordination_histogram(numbers),
        "contact_tolerance": float(contact_tolerance),
        "coordination_by_population": _by_population(packing, numbers),
        "floor_contacts": on_floor,
        "box": packing.box.tolist(),
        "pair_distribution": _pair_distribution_json(packing, r_max, dr),
    }
