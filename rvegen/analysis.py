"""Structure metrics of sphere packings: density, coordination, pair distribution.

The metrics follow Zhou, Zhang & Chen (2009), *J. Manuf. Sci. Eng.* 131,
031004: packing density, the coordination number of each sphere and its
distribution, and the pair distribution function ``g(r) = dN / (N_t r dr)``
(their Eq. 12). The usual normalised partial ``g_ab(r)`` is provided as well.
Neighbours are found with the cell list of :mod:`rvegen.neighbours`; distances
on periodic axes are minimum-image distances.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray

from rvegen.errors import InputError
from rvegen.neighbours import contact_counts, neighbour_pairs, pair_histogram
from rvegen.packing import Packing

__all__ = [
    "sphere_volume_in_slab", "packing_density", "bulk_density",
    "contacts", "coordination_numbers", "coordination_histogram",
    "pair_distribution_paper", "partial_pair_distribution", "analyse",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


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
    first, second = _touching(packing, tolerance)
    order = np.lexsort((second, first))
    return np.stack([first[order], second[order]], axis=1)


def _check_contact_inputs(packing: Packing, tolerance: float, what: str) -> None:
    _require_spheres(packing, what)
    if tolerance < 0:
        raise ValueError(f"contact tolerance must not be negative, got {tolerance}")


def _touching(packing: Packing, tolerance: float) -> tuple[IntArray, IntArray]:
    """The pairs of :func:`contacts`, unordered."""
    _check_contact_inputs(packing, tolerance, "contacts")
    radius = packing.radius
    slack = float(radius.max(initial=0.0)) * tolerance  # at least each pair's own tolerance
    first, second, separation = neighbour_pairs(
        packing.center, packing.box, packing.periodic, slack, radius=radius)
    gap = np.sqrt(np.einsum("ij,ij->i", separation, separation)) - (radius[first] + radius[second])
    touching = gap <= tolerance * np.minimum(radius[first], radius[second])
    return first[touching], second[touching]


def coordination_numbers(packing: Packing, tolerance: float = 1e-6) -> IntArray:
    """Number of sphere-sphere contacts of each sphere (the floor is not counted).

    Notes
    -----
    The coordination number of Zhou, Zhang & Chen (2009): the number of
    spheres in contact with a given sphere, with contacts as in :func:`contacts`.
    """
    _check_contact_inputs(packing, tolerance, "coordination_numbers")
    return contact_counts(packing.center, packing.box, packing.periodic, packing.radius, tolerance)


def coordination_histogram(numbers: IntArray) -> list[int]:
    """Number of spheres with each coordination number ``0 .. max``."""
    return [int(c) for c in np.bincount(np.asarray(numbers, dtype=np.int64))]


def _bins(r_max: float, dr: float) -> tuple[FloatArray, FloatArray]:
    if dr <= 0 or r_max < dr:
        raise ValueError(f"pair distribution bins need 0 < dr <= r_max, got dr={dr}, "
                         f"r_max={r_max}")
    edges = dr * np.arange(int(math.floor(r_max / dr + 1e-9)) + 1, dtype=np.float64)
    return edges, 0.5 * (edges[1:] + edges[:-1])


def _reference_region(packing: Packing, r_max: float) -> tuple[NDArray[np.bool_], float]:
    """Centres at least ``r_max`` from every non-periodic face, and that region's volume."""
    lo, hi = packing.box[0] + r_max, packing.box[1] - r_max
    inside = (packing.center >= lo) & (packing.center <= hi) | packing.periodic
    extent = np.where(packing.periodic, packing.size, np.maximum(hi - lo, 0.0))
    return np.all(inside, axis=1), float(np.prod(extent))


def _shell_counts(
    packing: Packing, edges: FloatArray, reference: NDArray[np.bool_]
) -> tuple[FloatArray, IntArray]:
    """Ordered pair counts ``[is_reference(i), phase(i), phase(j), bin]``, and the phases.

    Counted by the cell list of :func:`rvegen.neighbours.pair_histogram`, so no
    pair is ever stored: linear in the number of centres at a fixed density.
    """
    phases, phase_index = np.unique(packing.phase, return_inverse=True)
    n_phases, n_bins, dr = phases.size, edges.size - 1, float(edges[1] - edges[0])
    key = reference.astype(np.int64) * n_phases + phase_index.reshape(-1)
    counts = pair_histogram(packing.center, packing.box, packing.periodic, key, 2 * n_phases,
                            n_bins * dr, dr)
    counts = counts.reshape(2, n_phases, 2, n_phases, n_bins).sum(axis=2)
    return counts.astype(np.float64), phases


def _pair_distributions(
    packing: Packing, r_max: float, dr: float
) -> tuple[FloatArray, FloatArray, dict[tuple[int, int], FloatArray]]:
    edges, centres = _bins(r_max, dr)
    reference, region_volume = _reference_region(packing, float(edges[-1]))
    counts, phases = _shell_counts(packing, edges, reference)
    g_paper = 0.5 * counts.sum(axis=(0, 1, 2)) / (max(packing.n, 1) * centres * dr)
    shell = 4.0 / 3.0 * np.pi * (edges[1:] ** 3 - edges[:-1] ** 3)
    partial: dict[tuple[int, int], FloatArray] = {}
    for a, b in itertools.combinations_with_replacement(range(phases.size), 2):
        n_a = int(np.sum(reference & (packing.phase == phases[a])))
        n_b = int(np.sum(reference & (packing.phase == phases[b])))
        undefined = n_a == 0 or n_b == 0 or region_volume <= 0
        partial[(int(phases[a]), int(phases[b]))] = (
            np.full(centres.size, np.nan) if undefined
            else counts[1, a, b] / (n_a * (n_b / region_volume) * shell))
    return centres, g_paper, partial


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
    centres, g_paper, _ = _pair_distributions(packing, r_max, dr)
    return centres, g_paper


def partial_pair_distribution(
    packing: Packing, r_max: float, dr: float
) -> tuple[FloatArray, dict[tuple[int, int], FloatArray]]:
    """Normalised partial pair distributions ``g_ab(r)`` for phases ``a <= b``.

    Returns the bin centres and ``{(a, b): g_ab}``; ``g_ab`` is NaN when no
    reference particle (or no phase-``b`` centre) lies in the reference region.

    Notes
    -----
    ``g_ab(r) = n_ab(r) / (N_a rho_b 4/3 pi ((r + dr)^3 - r^3))``, ``r`` the
    bin's lower edge (Allen & Tildesley, *Computer Simulation of Liquids*,
    Sec. 2.6): ``N_a`` reference
    particles of phase ``a`` are those whose centre lies at least ``r_max``
    from every non-periodic face, so their shells are complete; ``n_ab``
    counts the phase-``b`` neighbours of the references in each shell (self
    excluded); ``rho_b`` is the number density of phase-``b`` centres in that
    reference region. ``g_ab -> 1`` at large ``r`` for an ideal gas.
    """
    centres, _, partial = _pair_distributions(packing, r_max, dr)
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
    r, g_paper, partial = _pair_distributions(packing, r_max, dr)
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


def body_coordination(packing: Packing, tolerance: float) -> IntArray:
    """Contacts per body of a packing of convex bodies (ellipsoids, cones, spheres).

    Two bodies touch when their distance, the largest separation over
    directions of their support functions (:func:`rvegen.verify.separations`,
    by projected ascent from the line of centres), is at most ``tolerance``
    times the median bounding radius.
    """
    from rvegen.shapes import bounding_radius
    from rvegen.verify import pair_images, separations

    radius = bounding_radius(packing)
    reach = tolerance * float(np.median(radius)) if packing.n else 0.0
    view, a, b, first, second = pair_images(packing, radius, reach)
    gap = separations(view, a, b, good=reach, restarts=0, polish=False)
    touching = gap <= reach
    numbers = np.bincount(first[touching], minlength=packing.n) + np.bincount(second[touching],
                                                                              minlength=packing.n)
    return numbers.astype(np.int64)


def nearest_surface_distances(packing: Packing) -> FloatArray:
    """Each body's surface-to-surface distance to its nearest neighbour (through periodic
    images; ``inf`` for a body alone).

    Distances are the separations of :func:`rvegen.verify.separations` (exact supports). A
    pair's distance is at least its bounding spheres' gap, so once a body has a neighbour
    at ``d <= reach`` among the pairs whose bounding spheres are less than ``reach`` apart,
    no other pair can be nearer; ``reach`` doubles until that holds for every body.
    """
    from rvegen.shapes import bounding_radius
    from rvegen.verify import pair_images, separations

    n = packing.n
    nearest = np.full(n, np.inf)
    if n == 0:
        return nearest
    radius = bounding_radius(packing)
    reach = 0.5 * float(np.median(radius))
    limit = float(np.linalg.norm(packing.size)) + 2.0 * float(radius.max())
    while True:
        view, a, b, first, second = pair_images(packing, radius, reach)
        distance = np.maximum(separations(view, a, b, restarts=2, polish=False), 0.0)
        nearest[:] = np.inf
        np.minimum.at(nearest, first, distance)
        np.minimum.at(nearest, second, distance)
        if np.all(nearest <= reach) or reach > limit:
            return nearest
        reach *= 2.0


def _distance_summary(values: FloatArray, scale: float) -> dict[str, object]:
    """Mean, quantiles and a 20-bin histogram of finite distances (also relative to ``scale``)."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return {"n": 0}
    counts, edges = np.histogram(finite, bins=20)
    return {"n": int(finite.size), "mean": float(finite.mean()), "min": float(finite.min()),
            "median": float(np.median(finite)), "max": float(finite.max()),
            "relative_mean": float(finite.mean() / scale), "scale": scale,
            "histogram": {"edges": edges.tolist(), "counts": counts.tolist()}}


def analyse_bodies(packing: Packing, contact_tolerance: float) -> dict[str, object]:
    """Metrics of an optimised packing: solid fraction, container, contacts per body.

    Keys: ``n_particles``, ``packing_density`` and ``volume_fraction`` (the same
    number: solid volume over cell volume), ``box``, ``box_volume``, ``periodic``,
    ``solid_volume``, ``count_by_population``, ``mean_coordination``,
    ``coordination_histogram``, ``coordination_by_population``,
    ``contact_tolerance`` (relative to the median bounding radius),
    ``orientation_tensor`` (per population, ``<p p^T>`` over the bodies' axes, null
    for spheres; :mod:`rvegen.orientation`) and ``nearest_surface_distance``
    (each body's distance to its nearest neighbour: mean, min, median, max and a
    histogram, and the mean over the median bounding radius).
    """
    from rvegen.orientation import orientation_tensor
    from rvegen.shapes import bounding_radius, volumes

    solid = volumes(packing)
    box_volume = float(np.prod(packing.size))
    numbers = body_coordination(packing, contact_tolerance)
    names = [_population_name(packing, k) for k in range(int(packing.phase.max(initial=-1)) + 1)]
    tensors = {}
    for k, name in enumerate(names):
        mine = packing.phase == k
        tensors[name] = orientation_tensor(packing.kind[mine], packing.dims[mine], packing.rotation[mine])
    scale = float(np.median(bounding_radius(packing))) if packing.n else 1.0
    return {"n_particles": packing.n, "packing_density": float(solid.sum() / box_volume),
            "volume_fraction": float(solid.sum() / box_volume),
            "box": packing.box.tolist(), "box_volume": box_volume, "periodic": packing.periodic.tolist(),
            "solid_volume": float(solid.sum()),
            "count_by_population": {name: int(np.sum(packing.phase == k)) for k, name in enumerate(names)},
            "mean_coordination": float(numbers.mean()) if packing.n else 0.0,
            "coordination_histogram": coordination_histogram(numbers),
            "coordination_by_population": _by_population(packing, numbers),
            "contact_tolerance": float(contact_tolerance),
            "orientation_tensor": tensors,
            "nearest_surface_distance": _distance_summary(nearest_surface_distances(packing), scale)}
