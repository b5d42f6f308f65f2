"""Element sizes where the scene names a contact effect, as gmsh fields.

- **Necks**: the matrix meets each neck disk in a wedge along its rim. Its
  angle is fixed by the neck (about ``2 atan(f)``), so elements there need not
  be tiny, but they must not be larger than the wedge is wide a little way
  off the rim. A Distance field on the rim curves drives a Threshold field:
  ``s_rim = min(h, a / 2)`` on the rim (a the neck radius), growing to ``h``
  over ``h - s_rim``.
- **Gaps**: between two spheres opened by ``gap`` the matrix is a lens,
  ``t(rho) = g + rho^2 / r`` thick at distance ``rho`` from the axis of the
  pair. Elements follow ``1.5 t``: a Threshold on the distance to the gap's
  midpoint (a free model point, not part of the mesh) from ``1.5 g`` at
  ``sqrt(r g)`` to ``h`` at ``sqrt(r h / 1.5)``. Pairs are grouped by their
  gap and radius (within a factor of 2), one field per group.

Every field is evaluated inside gmsh; the background field is the minimum of
them. Nothing here adds model entities that the mesh uses, so periodic
constraints are untouched.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvegen.mesh.effects import Prepared

__all__ = ["contact_fields"]


def _threshold(gmsh: Any, distance: int, size_min: float, size_max: float, dist_min: float,
               dist_max: float) -> int:
    field = gmsh.model.mesh.field
    threshold = field.add("Threshold")
    field.setNumber(threshold, "InField", distance)
    field.setNumber(threshold, "SizeMin", size_min)
    field.setNumber(threshold, "SizeMax", size_max)
    field.setNumber(threshold, "DistMin", dist_min)
    field.setNumber(threshold, "DistMax", max(dist_max, dist_min * (1 + 1e-6) + 1e-12))
    return threshold


def _rim_curves(gmsh: Any, prepared: Prepared) -> dict[int, float]:
    """Curves of the model on a neck rim, with that neck's radius."""
    box, periodic = prepared.box, prepared.bodies.periodic
    length = box[1] - box[0]
    found: dict[int, float] = {}
    for neck in prepared.necks:
        half = neck.radius * np.sqrt(np.maximum(0.0, 1.0 - neck.axis**2)) + 1e-6 * neck.radius
        for shift in _copies(neck.plane, half, box, periodic, length):
            lo, hi = neck.plane - half + shift, neck.plane + half + shift
            for _, tag in gmsh.model.getEntitiesInBoundingBox(*lo, *hi, 1):
                found[int(tag)] = min(found.get(int(tag), np.inf), neck.radius)
    return found


def _copies(centre: NDArray, half: NDArray, box: NDArray, periodic: NDArray,
            length: NDArray) -> list[NDArray]:
    shifts = [np.zeros(3)]
    for axis in np.flatnonzero(periodic):
        extra = []
        for shift in shifts:
            if centre[axis] - half[axis] < box[0, axis]:
                extra.append(shift + length[axis] * np.eye(3)[axis])
            if centre[axis] + half[axis] > box[1, axis]:
                extra.append(shift - length[axis] * np.eye(3)[axis])
        shifts += extra
    return shifts


def _neck_fields(gmsh: Any, prepared: Prepared, size: float, factor: float) -> tuple[list[int], float]:
    rims = _rim_curves(gmsh, prepared)
    if not rims:
        return [], size
    fields, finest = [], size
    radii = np.array(sorted(set(rims.values())))
    classes = np.floor(np.log2(radii / radii.min()))  # neck radii within a factor of 2
    for level in np.unique(classes):
        a = float(radii[classes == level].min())
        curves = sorted(t for t, r in rims.items() if np.floor(np.log2(r / radii.min())) == level)
        s_rim = min(size, 0.5 * a * factor)
        finest = min(finest, s_rim)
        distance = gmsh.model.mesh.field.add("Distance")
        gmsh.model.mesh.field.setNumbers(distance, "CurvesList", curves)
        gmsh.model.mesh.field.setNumber(distance, "Sampling", 32)
        fields.append(_threshold(gmsh, distance, s_rim, size, 0.0, size - s_rim))
    return fields, finest


def _gap_pairs(prepared: Prepared, size: float) -> tuple[NDArray, NDArray, NDArray]:
    """Midpoints, gaps and the smaller radius of sphere pairs closer than ``size``."""
    from rvegen.neighbours import neighbour_pairs

    bodies = prepared.bodies
    if not bodies.is_spheres or not bodies.n:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0)
    r = bodies.radius
    first, second, separation = neighbour_pairs(bodies.center, prepared.box, bodies.periodic,
                                                2.0 * float(r.max()) + size)
    keep = first < second
    first, second, separation = first[keep], second[keep], separation[keep]
    distance = np.linalg.norm(separation, axis=1)
    gap = distance - r[first] - r[second]
    close = (gap > 0) & (gap < size)
    first, second, separation, gap = first[close], second[close], separation[close], gap[close]
    direction = -separation / np.linalg.norm(separation, axis=1)[:, None]  # from first to second
    middle = bodies.center[first] + direction * (r[first] + 0.5 * gap)[:, None]
    return middle, gap, np.minimum(r[first], r[second])


def _gap_fields(gmsh: Any, prepared: Prepared, size: float, factor: float) -> tuple[list[int], float]:
    middle, gap, radius = _gap_pairs(prepared, size)
    if not len(gap):
        return [], size
    box, periodic = prepared.box, prepared.bodies.periodic
    length = box[1] - box[0]
    fields, finest = [], size
    key = np.floor(np.log2(gap / gap.min())) * 64 + np.floor(np.log2(radius / radius.min()))
    for level in np.unique(key):
        members = key == level
        g, r = float(gap[members].min()), float(radius[members].min())
        points = []
        for centre in middle[members]:
            for shift in _copies(centre, np.full(3, np.sqrt(r * size)), box, periodic, length):
                points.append(gmsh.model.occ.addPoint(*(float(v) for v in centre + shift)))
        gmsh.model.occ.synchronize()
        s_min = min(size, 1.5 * g * factor)
        finest = min(finest, s_min)
        distance = gmsh.model.mesh.field.add("Distance")
        gmsh.model.mesh.field.setNumbers(distance, "PointsList", points)
        fields.append(_threshold(gmsh, distance, s_min, size, np.sqrt(r * g),
                                 np.sqrt(r * size / 1.5)))
    return fields, finest


def contact_fields(gmsh: Any, prepared: Prepared, contacts: str | None, size: float,
                   factor: float = 1.0) -> float:
    """Install the size fields of the scene's contact effect; returns the smallest size set.

    ``factor`` (``mesh.contact_refinement``) scales the sizes at the contacts.
    """
    if contacts == "neck":
        fields, finest = _neck_fields(gmsh, prepared, size, factor)
    elif contacts == "gap":
        fields, finest = _gap_fields(gmsh, prepared, size, factor)
    else:
        return size
    if not fields:
        return size
    field = gmsh.model.mesh.field
    if len(fields) == 1:
        background = fields[0]
    else:
        background = field.add("Min")
        field.setNumbers(background, "FieldsList", fields)
    field.setAsBackgroundMesh(background)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0 if contacts == "gap" else 1)
    return finest
