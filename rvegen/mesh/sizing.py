"""Element sizes where the scene names a contact effect, as gmsh fields.

At a contact the matrix between two spheres is a lens: ``t`` thick at a
distance from the contact, and elements follow ``1.5 t`` (``LENS_FACTOR``),
so none is asked to span a gap much thinner than itself. Near their axis two
spheres of radii r1, r2 part as ``rho^2 / R``, ``1 / R = (1 / r1 + 1 / r2) / 2``.

- **Necks**: at distance ``d`` from a rim of radius ``a`` the matrix wedge is
  ``t = (2 a d + d^2) / R`` thick. A Distance field on the rim curves drives a
  MathEval field ``a / 2 + 1.5 t``.
- **Gaps**: the lens is ``t = g + rho^2 / R`` thick; a Distance field on the
  gap's midpoint (a free model point, not part of the mesh) drives ``1.5 t``.

With ``contact_refinement < 1`` both follow ``contact_refinement x 1.5 t``;
measured, they multiply the elements by 2 to 5 and do not lift the worst
element (docs/meshing_benchmarks.md). At the default 1, gap beds get the gap
fields at ``16 t`` (``GAP_QUALITY_LENS``), sizes still extended from the
curves: elements across a gap are then no flatter than SICN 0.1, for 0.2 to 11 %
more elements; neck beds get none.

Contacts are grouped by their neck radius or gap and by ``R`` (within a factor
of 2), one field per group with the group's smallest values, and
``contact_refinement`` scales every size. Every field is evaluated inside
gmsh; the background field is their minimum. Nothing here adds model entities
that the mesh uses, so periodic constraints are untouched.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvegen.mesh.effects import Prepared

__all__ = ["contact_fields", "gap_sizes", "periodic_copies", "point_distance", "ramp_field",
           "size_classes", "size_field"]


def _rim_curves(gmsh: Any, prepared: Prepared) -> dict[int, tuple[float, float]]:
    """Curves of the model on a neck rim, with that neck's radius and lens radius."""
    box, periodic = prepared.box, prepared.bodies.periodic
    length = box[1] - box[0]
    radius = prepared.bodies.radius
    found: dict[int, tuple[float, float]] = {}
    for neck in prepared.necks:
        lens = _lens_radius(float(radius[neck.first]), float(radius[neck.second]))
        half = neck.radius * np.sqrt(np.maximum(0.0, 1.0 - neck.axis**2)) + 1e-6 * neck.radius
        for shift in periodic_copies(neck.plane, half, box, periodic, length):
            lo, hi = neck.plane - half + shift, neck.plane + half + shift
            for _, tag in gmsh.model.getEntitiesInBoundingBox(*lo, *hi, 1):
                a, r = found.get(int(tag), (np.inf, np.inf))
                found[int(tag)] = (min(a, neck.radius), min(r, lens))
    return found


def _lens_radius(r1: Any, r2: Any) -> Any:
    """Radius of the sphere whose gap to a plane grows as that between the two spheres.

    Near their axis two spheres of radii r1 and r2 part as ``rho^2 / R`` with
    ``1 / R = (1 / r1 + 1 / r2) / 2``.
    """
    return 2.0 / (1.0 / r1 + 1.0 / r2)


def periodic_copies(centre: NDArray, half: NDArray, box: NDArray, periodic: NDArray,
                    length: NDArray) -> list[NDArray]:
    """The shifts by whole periods (zero first) that bring a box ``centre +- half`` that
    crosses a periodic face to the other side of the box."""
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


#: elements follow this multiple of the matrix's local thickness at a contact
LENS_FACTOR = 1.5
#: with ``contact_refinement = 1`` (the default) on gap beds, elements are at most this
#: multiple of the lens's thickness: a tetrahedron whose base is ``e`` wide and whose apex
#: is ``t`` across a gap has SICN about ``2.5 t / e``, so 16 keeps it near 0.15. Measured
#: on gap beds of the robustness study (docs/meshing.md): every element at SICN >= 0.1
#: where 8 t left some below, for 0.2 to 11 % more elements
GAP_QUALITY_LENS = 16.0


def point_distance(gmsh: Any, centres: NDArray, reach: float,
                   cell: tuple[NDArray, NDArray] | None = None) -> tuple[int, int]:
    """A Distance field to free model points at ``centres`` (not part of the mesh) and, with
    ``cell`` (the box and its periodic axes), at the periodic images of those whose sizes
    reach ``reach`` across a periodic face; returns the field and the images added.

    The points are added to OpenCASCADE only: the caller synchronises once after its
    last field (a synchronisation scans the whole model: 20 of them, one per field,
    took 7 s of a 654-sphere neck bed's 71 s of geometry and sizing)."""
    points, copies = [], 0
    for centre in centres:
        shifts = [np.zeros(3)]
        if cell is not None:
            box, periodic = cell
            shifts = periodic_copies(centre, np.full(3, reach), box, periodic, box[1] - box[0])
        copies += len(shifts) - 1
        for shift in shifts:
            points.append(gmsh.model.occ.addPoint(*(float(v) for v in centre + shift)))
    distance = gmsh.model.mesh.field.add("Distance")
    gmsh.model.mesh.field.setNumbers(distance, "PointsList", points)
    return distance, copies


def size_field(gmsh: Any, distance: int, expression: str) -> int:
    """A MathEval field of the distance field ``distance`` (``D`` in ``expression``)."""
    field = gmsh.model.mesh.field
    tag = field.add("MathEval")
    field.setString(tag, "F", expression.replace("D", f"F{distance}"))
    return tag


def ramp_field(gmsh: Any, distance: int, least: float, grading: float, size: float) -> int:
    """``least + grading * D`` of the distance field ``distance`` up to ``size``, nothing
    beyond: a Threshold field, evaluated natively (the same MathEval costs 3 x gmsh's
    whole volume meshing of seed 43 of the robustness study when 27 such fields are asked)."""
    field = gmsh.model.mesh.field
    tag = field.add("Threshold")
    field.setNumber(tag, "InField", distance)
    field.setNumber(tag, "SizeMin", least)
    field.setNumber(tag, "SizeMax", size)
    field.setNumber(tag, "DistMin", 0.0)
    field.setNumber(tag, "DistMax", max(size - least, 0.0) / grading)
    field.setNumber(tag, "StopAtDistMax", 1)
    return tag


def size_classes(values: NDArray) -> NDArray:
    """Values within a factor of 2 share a class."""
    return np.floor(np.log2(values / values.min()))


def _neck_fields(gmsh: Any, prepared: Prepared, size: float, factor: float) -> tuple[list[int], float]:
    """Sizes that follow the matrix wedge at each neck rim.

    At distance ``d`` from a rim of radius ``a`` the matrix between the two
    spheres is ``t = (2 a d + d^2) / R`` thick (R from :func:`_lens_radius`);
    elements follow ``s_rim + 1.5 t`` with ``s_rim = a / 2``, both times
    ``factor``. Rims are grouped by ``a`` and ``R`` within a factor of 2; each
    group takes its smallest ``a`` and ``R``.
    """
    rims = _rim_curves(gmsh, prepared)
    if not rims:
        return [], size
    tags = np.array(sorted(rims))
    a = np.array([rims[t][0] for t in tags])
    lens = np.array([rims[t][1] for t in tags])
    key = size_classes(a) * 64 + size_classes(lens)
    fields, finest = [], size
    for level in np.unique(key):
        members = key == level
        a_min, r_min = float(a[members].min()), float(lens[members].min())
        s_rim = min(size, 0.5 * a_min * factor)
        finest = min(finest, s_rim)
        distance = gmsh.model.mesh.field.add("Distance")
        gmsh.model.mesh.field.setNumbers(distance, "CurvesList", tags[members].tolist())
        gmsh.model.mesh.field.setNumber(distance, "Sampling", 32)
        fields.append(size_field(gmsh, distance, f"{s_rim!r} + {LENS_FACTOR * factor!r} * "
                                                  f"(2 * {a_min!r} * D + D * D) / {r_min!r}"))
    return fields, finest


def _gap_pairs(prepared: Prepared, size: float) -> tuple[NDArray, NDArray, NDArray]:
    """Midpoints, gaps and lens radii of sphere pairs closer than ``size``, and of spheres
    closer than ``size`` to a box face that is not periodic (a plane is a sphere of infinite
    radius: the lens radius is ``2 r``)."""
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
    middle = [bodies.center[first] + direction * (r[first] + 0.5 * gap)[:, None]]
    gaps, lenses = [gap], [_lens_radius(r[first], r[second])]
    for axis in np.flatnonzero(~bodies.periodic):
        for side, sign in ((0, -1.0), (1, 1.0)):
            clear = sign * (prepared.box[side, axis] - bodies.center[:, axis]) - r
            near = np.flatnonzero((clear > 0) & (clear < size))
            point = bodies.center[near].copy()
            point[:, axis] += sign * (r[near] + 0.5 * clear[near])
            middle.append(point)
            gaps.append(clear[near])
            lenses.append(2.0 * r[near])
    return np.concatenate(middle), np.concatenate(gaps), np.concatenate(lenses)


def _gap_fields(gmsh: Any, prepared: Prepared, size: float, factor: float,
                lens: float = LENS_FACTOR) -> tuple[list[int], float]:
    """Sizes that follow the lens of matrix between two spheres parted by a gap.

    At distance ``d`` from the gap's midpoint the lens is ``t = g + d^2 / R``
    thick; elements follow ``lens t`` times ``factor``. The midpoints are free
    model points, not part of the mesh. Pairs are grouped by ``g`` and ``R``
    within a factor of 2; each group takes its smallest.
    """
    middle, gap, radius = _gap_pairs(prepared, size)
    if not len(gap):
        return [], size
    cell = (prepared.box, prepared.bodies.periodic)
    fields, finest = [], size
    key = size_classes(gap) * 64 + size_classes(radius)
    for level in np.unique(key):
        members = key == level
        g, r = float(gap[members].min()), float(radius[members].min())
        reach = float(np.sqrt(r * size / (lens * factor)))  # where the lens reaches h
        distance, _ = point_distance(gmsh, middle[members], reach, cell)
        s_min = min(size, lens * g * factor)
        finest = min(finest, s_min)
        fields.append(size_field(gmsh, distance,
                                  f"{lens * factor!r} * ({g!r} + D * D / {r!r})"))
    gmsh.model.occ.synchronize()  # the fields' points, once
    return fields, finest


def gap_sizes(prepared: Prepared, size: float, points: NDArray) -> NDArray[np.float64]:
    """The size the default gap fields (``GAP_QUALITY_LENS`` x the lens) ask at ``points``
    (``size`` where no gap is near), through the periodic images."""
    middle, gap, radius = _gap_pairs(prepared, size)
    out = np.full(len(points), float(size))
    if not len(gap) or not len(points):
        return out
    length = prepared.box[1] - prepared.box[0]
    for k in range(len(gap)):
        delta = np.asarray(points, float) - middle[k]
        delta -= np.where(prepared.bodies.periodic, length * np.round(delta / length), 0.0)
        lens = GAP_QUALITY_LENS * (gap[k] + (delta**2).sum(axis=1) / radius[k])
        out = np.minimum(out, lens)
    return out


#: elements in an interphase are at most this many times its thickness (a layer a third
#: of the element size thick held flat elements: SICN 0.04 on the random cells of the study)
SHELL_SIZE = 3.0


def interphase_fields(gmsh: Any, shell_volumes: list[int], thickness: float,
                      size: float) -> tuple[list[int], float]:
    """A size field that keeps elements in (and on) the interphase volumes at most
    :data:`SHELL_SIZE` times the thinnest interphase; returns the fields and that size."""
    finest = min(size, SHELL_SIZE * thickness)
    if finest >= size or not shell_volumes:
        return [], size
    field = gmsh.model.mesh.field
    constant = field.add("Constant")
    field.setNumber(constant, "VIn", finest)
    field.setNumber(constant, "VOut", size)
    field.setNumbers(constant, "VolumesList", sorted(shell_volumes))
    field.setNumber(constant, "IncludeBoundary", 1)
    return [constant], finest


def install_background(gmsh: Any, fields: list[int]) -> int:
    """Make the smallest of ``fields`` the background size; returns the background field."""
    field = gmsh.model.mesh.field
    if len(fields) == 1:
        background = fields[0]
    else:
        background = field.add("Min")
        field.setNumbers(background, "FieldsList", fields)
    field.setAsBackgroundMesh(background)
    return background


def contact_fields(gmsh: Any, prepared: Prepared, contacts: str | None, size: float,
                   factor: float = 1.0, extra: list[int] | None = None,
                   lens: float = LENS_FACTOR, extend: bool = False) -> tuple[float, int | None]:
    """Install the size fields of the scene's contact effect; returns the smallest size set
    and the background field (None when there is none).

    ``factor`` (``mesh.contact_refinement``) scales the sizes at the contacts;
    ``lens`` is the multiple of a gap's lens thickness that elements follow;
    ``extra`` fields (an interphase's) join the background. Unless ``extend``, sizes
    are no longer extended from the curves across the surfaces.
    """
    if contacts == "neck":
        fields, finest = _neck_fields(gmsh, prepared, size, factor)
    elif contacts == "gap":
        fields, finest = _gap_fields(gmsh, prepared, size, factor, lens)
    else:
        return size, None
    fields = fields + list(extra or [])
    if not fields:
        return size, None
    background = install_background(gmsh, fields)
    if not extend:
        # sizes come from the fields; extended from the curves across a surface they
        # would spread a neck rim's size over every sphere it bounds
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    return finest, background
