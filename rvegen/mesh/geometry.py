"""The OpenCASCADE model of an RVE: box, particles, their periodic images, necks.

Every particle becomes one solid (a sphere; an ellipsoid as a sphere under an
affine map; a truncated cone; with ``contacts = "neck"`` a grown sphere cut flat
on the radical plane of each neck). On each periodic axis, a solid that crosses the box is repeated
at its periodic images. One boolean fragment with the box makes all interfaces
shared; what lies outside the box is removed. With a contact effect (pieces touch on
coincident faces only) the model is glued group by group instead, and the matrix is a
volume bounded by the faces no two pieces share (:func:`_build_glued`). Physical groups follow
``docs/formats.md``: ``matrix`` (phase 0), one volume group per population, and the
box faces ``xmin`` ... ``zmax``.
"""

from __future__ import annotations

import itertools
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvegen.mesh.effects import Prepared, occ_start_direction
from rvegen.mesh.interphase import outer_bodies
from rvegen.mesh.poles import pole_frames
from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE
from rvegen.shapes import bounding_radius

__all__ = ["Model", "build_model", "FACE_NAMES"]

FACE_NAMES = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")


@dataclass
class Model:
    """What the mesher needs to know about the OCC model it built."""

    volume_particle: dict[int, int] = field(default_factory=dict)
    face_surfaces: dict[str, list[int]] = field(default_factory=dict)
    periodic_pairs: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    cad_volume: dict[int, float] = field(default_factory=dict)
    n_images: int = 0
    #: volumes of interphase shells (``volume_particle`` gives the inclusion they surround)
    volume_shell: set[int] = field(default_factory=set)
    #: bodies in the packing: while the model is built, a shell of body k is ``n_bodies + k``
    n_bodies: int = 0
    #: parts of the matrix cut off from its main part within the box (volumes of their own)
    matrix_pockets: int = 0


def _rotation_axis_angle(matrix: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    angle = float(np.arccos(np.clip((np.trace(matrix) - 1.0) / 2.0, -1.0, 1.0)))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 1.0]), 0.0
    axis = np.array([matrix[2, 1] - matrix[1, 2], matrix[0, 2] - matrix[2, 0],
                     matrix[1, 0] - matrix[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-9:  # angle near pi: axis from the symmetric part
        w, v = np.linalg.eigh(0.5 * (matrix + matrix.T))
        return v[:, int(np.argmax(w))], angle
    return axis / norm, angle


def _rotate(occ: Any, tag: int, matrix: NDArray[np.float64], about=(0.0, 0.0, 0.0)) -> None:
    axis, angle = _rotation_axis_angle(np.asarray(matrix))
    if angle:
        occ.rotate([(3, tag)], *(float(v) for v in about), *(float(a) for a in axis), angle)


def _solid(occ: Any, kind: int, center, rotation, dims, frame=None) -> int:
    """One body as an OCC volume tag; ``frame`` turns a round body's parametrisation
    (its poles and seam, :mod:`rvegen.mesh.poles`) before the body is placed.

    A sphere is made at its centre and turned about it, never translated there:
    OpenCASCADE keeps a translation as a location on the shape, and a fragment
    of located shapes is ten times slower (200 spheres and a box: 1.06 s made at
    the origin and translated, 0.11 s made in place; a rotation about the
    centre costs nothing). Ellipsoids and cones are still made at the origin
    and moved: an ellipsoid is a B-spline whose approximation depends on where
    it is stretched, and made in place it meshed differently (an interphase
    test's worst element 0.129 -> 0.084), so they keep the shapes the
    robustness study certified.
    """
    frame = np.eye(3) if frame is None else np.asarray(frame)
    c = tuple(float(v) for v in center)
    if kind == SPHERE:
        tag = occ.addSphere(*c, float(dims[0]))
        _rotate(occ, tag, np.asarray(rotation) @ frame, c)
        return tag
    if kind == ELLIPSOID:
        tag = occ.addSphere(0.0, 0.0, 0.0, 1.0)
        _rotate(occ, tag, frame)
        occ.dilate([(3, tag)], 0.0, 0.0, 0.0, *(float(d) for d in dims))
        _rotate(occ, tag, rotation)
    elif kind == TRUNCATED_CONE:
        r_bottom, r_top, height = (float(d) for d in dims)
        if r_top == r_bottom:  # OpenCASCADE's cone refuses equal radii: a cylinder
            tag = occ.addCylinder(0.0, 0.0, -0.5 * height, 0.0, 0.0, height, r_bottom)
        else:
            tag = occ.addCone(0.0, 0.0, -0.5 * height, 0.0, 0.0, height, r_bottom, r_top)
        _rotate(occ, tag, np.asarray(rotation) @ frame)  # the frame turns it about its axis
    else:
        raise ValueError(f"unknown particle kind {kind}")
    occ.translate([(3, tag)], *c)
    return tag


def _neck_tools(occ: Any, center, radius: float, cuts: list[tuple[NDArray, NDArray]],
                flipped: set[int]) -> list[tuple[int, int]]:
    tools = []
    for index, (plane, axis) in enumerate(cuts):
        # a cylinder just wider than the cap it removes: caps of different necks
        # barely meet, so the cut costs about the same per neck however many there are
        # (a cylinder as wide as the sphere made every tool cross every other:
        # 47 necks of a large sphere among small ones took 50 s)
        offset = float(np.dot(plane - center, axis))
        height = 1.05 * (radius - offset)
        disk = np.sqrt(max(0.0, radius**2 - offset**2)) if offset >= 0.0 else radius
        start, along = (plane + axis * height, -axis) if index in flipped else (plane, axis)
        tools.append((3, occ.addCylinder(*(float(v) for v in start),
                                         *(float(v) for v in along * height),
                                         1.05 * disk + 1e-3 * radius)))
    return tools


def _with_necks(occ: Any, tag: int, center, radius: float,
                cuts: list[tuple[NDArray, NDArray]],
                clearance: Callable[[NDArray], float] | None = None,
                report: dict[str, Any] | None = None) -> int:
    """Cut a grown sphere flat on the radical plane of each neck (plane point, outward axis).

    Each rim circle gets a vertex of its own, where OpenCASCADE starts it: at
    ``centre +- a X`` (:func:`rvegen.mesh.effects.occ_start_direction`), the sign set by the side of the
    cutting cylinder. A vertex a little way from where the rim crosses a box face
    leaves a curve far shorter than any element (0.0012 on seed 25 of the
    robustness study, elements of SICN 0.08 about it). With ``clearance`` (a
    point's distance to the nearest box plane), a rim whose vertex is nearer a
    plane than a quarter of its radius, and whose other start is farther, is cut
    again from the other side (counted in ``report["rim_vertices_moved"]``).
    """
    if not cuts:
        return tag
    flipped: set[int] = set()
    cut, _ = occ.cut([(3, tag)], _neck_tools(occ, center, radius, cuts, flipped),
                     removeObject=clearance is None)
    if clearance is not None and len(cut) == 1:
        for index, (plane, axis) in enumerate(cuts):
            offset = float(np.dot(plane - center, axis))
            rim = np.sqrt(max(0.0, radius**2 - offset**2))
            if rim <= 0.0:
                continue
            ends = [plane + sign * rim * occ_start_direction(axis) for sign in (1.0, -1.0)]
            clear = [clearance(e) for e in ends]
            if min(clear) >= 0.25 * rim or abs(clear[0] - clear[1]) <= 1e-9 * radius:
                continue  # both starts clear of the faces, or both alike: nothing to gain
            near = 1e-6 * radius  # (a query scans the scratch model: only where it pays)
            found = [bool(occ.getEntitiesInBoundingBox(*(e - near), *(e + near), 0))
                     for e in ends]
            if found[0] == found[1]:
                continue  # no vertex of its own (a seam crosses the rim), or both
            here, there = (clear[0], clear[1]) if found[0] else (clear[1], clear[0])
            if here < 0.25 * rim and there > here:
                flipped.add(index)
        if flipped:
            occ.remove(cut, recursive=True)
            cut, _ = occ.cut([(3, tag)], _neck_tools(occ, center, radius, cuts, flipped))
            if report is not None:
                report["rim_vertices_moved"] = report.get("rim_vertices_moved", 0) + len(flipped)
        else:
            occ.remove([(3, tag)], recursive=True)
    if len(cut) != 1:
        raise RuntimeError(f"cutting a sphere on its neck planes gave {len(cut)} solids")
    return cut[0][1]


def _image_shifts(lo: NDArray, hi: NDArray, box: NDArray, periodic: NDArray) -> list[NDArray]:
    """Translations by whole periods that put some of ``[lo, hi]`` inside the box."""
    size = box[1] - box[0]
    ranges = []
    for axis in range(3):
        if not periodic[axis]:
            ranges.append([0])
            continue
        first = int(np.floor((box[0, axis] - hi[axis]) / size[axis])) + 1
        last = int(np.ceil((box[1, axis] - lo[axis]) / size[axis])) - 1
        ranges.append(list(range(first, last + 1)))
    return [np.array(s, dtype=float) * size for s in itertools.product(*ranges)]


#: particles built per scratch model (see :func:`_particle_solids`)
BATCH = 100


def _particle_solids(gmsh: Any, prepared: Prepared) -> tuple[list[tuple[int, int]], dict[int, int]]:
    """Every particle's solid (its pieces, when it crosses the box) in the current model.

    An interphase shell is a solid of its own, owned by ``n + k`` for body ``k``
    (``n`` bodies). Each boolean gmsh runs costs time in proportion to the entities already in
    the model (900 neck-cut spheres built in one model: 6 ms each for the first
    hundred, 38 ms for the ninth). The particles are therefore built
    :data:`BATCH` at a time in a scratch model, written as BREP and read into
    the model, which keeps the cost per particle flat.
    """
    bodies = prepared.bodies
    cuts: dict[int, list[tuple[NDArray, NDArray]]] = {}
    for neck in prepared.necks:
        cuts.setdefault(neck.first, []).append((neck.plane, neck.axis))
        cuts.setdefault(neck.second, []).append((neck.plane + neck.shift, -neck.axis))
    reach = bounding_radius(bodies)
    if prepared.shells:
        reach = np.maximum(reach, bounding_radius(outer_bodies(bodies, prepared.shells)))
    frames = pole_frames(prepared)
    box, periodic = prepared.box, bodies.periodic
    length = box[1] - box[0]

    def clearance(point: NDArray) -> float:
        """Distance to the nearest box plane (through the periodic images)."""
        gaps = []
        for axis in range(3):
            if periodic[axis]:
                off = (point[axis] - box[0, axis]) % length[axis]
                gaps.append(min(off, length[axis] - off))
            else:
                gaps.append(float(np.min(np.abs(point[axis] - box[:, axis]))))
        return float(min(gaps))

    main = gmsh.model.getCurrent()
    tools: list[tuple[int, int]] = []
    owner: dict[int, int] = {}
    with tempfile.TemporaryDirectory(prefix="rvegen-occ-") as scratch:
        for start in range(0, bodies.n, BATCH):
            gmsh.model.add(f"{main}-scratch")
            occ = gmsh.model.occ
            made: list[tuple[int, int]] = []  # (scratch tag, particle)
            for k in range(start, min(start + BATCH, bodies.n)):
                lo = bodies.center[k] - reach[k] * (1 + 1e-9)
                hi = bodies.center[k] + reach[k] * (1 + 1e-9)
                shifts = _image_shifts(lo, hi, prepared.box, bodies.periodic)
                if not shifts:
                    continue
                base = _solid(occ, int(bodies.kind[k]), bodies.center[k], bodies.rotation[k],
                              bodies.dims[k], frames[k])
                base = _with_necks(occ, base, bodies.center[k], float(bodies.dims[k, 0]),
                                   cuts.get(k, []), clearance, prepared.report)
                solids, codes = [base], [k]
                if k in prepared.shells:
                    solids.append(_shell_solid(occ, prepared, k, base, frames[k], float(reach[k])))
                    codes.append(bodies.n + k)
                if len(shifts) == 1 and not np.any(shifts[0]) and _inside(lo, hi, prepared.box):
                    made += list(zip(solids, codes))
                else:
                    pieces = (_periodic_pieces(occ, solids, lo, hi, prepared.box, bodies.periodic)
                              if bodies.kind[k] == SPHERE else
                              _pieces_by_cells(occ, solids, shifts, prepared.box, bodies.periodic))
                    for tag, which in pieces:
                        made.append((tag, codes[which]))
            occ.synchronize()
            boxes = _bounding_boxes(gmsh, [t for t, _ in made])
            path = os.path.join(scratch, f"batch{start}.brep")
            if made:
                gmsh.write(path)
            gmsh.model.remove()
            gmsh.model.setCurrent(main)
            if not made:
                continue
            imported = [t for d, t in gmsh.model.occ.importShapes(path) if d == 3]
            tools += _match_imported(gmsh, imported, boxes, [k for _, k in made], owner)
    return tools, owner


def _shell_solid(occ: Any, prepared: Prepared, k: int, inclusion: int, frame: Any,
                 reach: float) -> int:
    """The interphase of body ``k``: its outer body cut on the planes of its neighbours, less
    the inclusion, sharing the inclusion's surface (one fragment makes it once for both)."""
    bodies = prepared.bodies
    shell = prepared.shells[k]
    outer = _solid(occ, int(bodies.kind[k]), bodies.center[k], bodies.rotation[k], shell.dims,
                   frame)
    planes = [(p, n) for p, n in shell.planes
              if float(np.dot(p - bodies.center[k], n)) < reach]  # the others cut nothing
    outer = _with_necks(occ, outer, bodies.center[k], reach, planes)
    if shell.holes:  # neighbouring inclusions without a shell of their own that it reaches
        tools = [(3, _solid(occ, int(bodies.kind[j]), centre, bodies.rotation[j], bodies.dims[j]))
                 for j, centre in shell.holes]
        cut, _ = occ.cut([(3, outer)], tools)
        if len(cut) != 1:
            raise RuntimeError(f"the interphase of particle {k} less the particles "
                               f"{[j for j, _ in shell.holes]} gave {len(cut)} solids")
        outer = cut[0][1]
    _, children = occ.fragment([(3, outer)], [(3, inclusion)])
    inner = [t for d, t in children[1] if d == 3]
    rest = [t for d, t in children[0] if d == 3 and t not in inner]
    if inner != [inclusion] or len(rest) != 1:
        raise RuntimeError(f"the interphase of particle {k} (cut on the planes of particles "
                           f"{sorted(set(shell.neighbours))}) gave {len(rest)} shell solid(s) "
                           f"and {len(inner)} inclusion solid(s)")
    return rest[0]


def _match_imported(gmsh: Any, imported: list[int], boxes: NDArray,
                    particles: list[int], owner: dict[int, int]) -> list[tuple[int, int]]:
    """Give each solid read back from a batch its particle."""
    for tag, i in zip(imported, _match(gmsh, imported, boxes)):
        owner[int(tag)] = particles[int(i)]
    return [(3, int(t)) for t in imported]


def _inside(lo: NDArray, hi: NDArray, box: NDArray) -> bool:
    return bool(np.all(lo > box[0]) and np.all(hi < box[1]))


def _splitting_face(occ: Any, axis: int, at: float, lo: NDArray, hi: NDArray) -> int:
    """A rectangle in the plane ``x[axis] = at`` that covers ``[lo, hi]`` in the other two
    axes, built from its corners: a rotated rectangle would be a located shape, which
    OpenCASCADE's booleans handle more slowly."""
    u, v = [a for a in range(3) if a != axis]
    corners = []
    for cu, cv in ((lo[u], lo[v]), (hi[u], lo[v]), (hi[u], hi[v]), (lo[u], hi[v])):
        point = np.empty(3)
        point[axis], point[u], point[v] = at, cu, cv
        corners.append(occ.addPoint(*(float(c) for c in point)))
    lines = [occ.addLine(corners[k], corners[(k + 1) % 4]) for k in range(4)]
    return occ.addPlaneSurface([occ.addCurveLoop(lines)])


def _pieces_by_cells(occ: Any, bases: list[int], shifts: list[NDArray], box: NDArray,
                     periodic: NDArray) -> list[tuple[int, int]]:
    """Split bodies on the periodic planes once, and move each piece into the box (the
    way for bodies other than spheres; :func:`_periodic_pieces` says why).

    The bodies (an inclusion and its interphase, which share a face) are
    fragmented together with the periodic cells they reach (the box moved by
    whole periods; unbounded along closed axes), so the pieces on either
    side of a plane share one cut face, computed once. Each piece then moves by
    the period that brings it into the box. The face where a body leaves the box
    and the face where its image enters are thus the same face moved by one
    period. (Cutting a body and, separately, its translated copy computes the
    cut curve twice: for an ellipsoid, a B-spline, OpenCASCADE gave faces up to
    10 % apart in area, which no periodic matching can pair.) Returns
    ``(tag, index of its body in bases)`` for every piece.
    """
    cells = []
    for shift in shifts:
        lo, hi = box[0] - shift, box[1] - shift  # shifts are zero along closed axes
        cells.append((3, occ.addBox(*(float(v) for v in lo), *(float(v) for v in hi - lo))))
    _, children = occ.fragment([(3, b) for b in bases], cells)
    pieces = [(tag, which) for which, child in enumerate(children[:len(bases)])
              for _, tag in child]
    in_cells = [{tag for _, tag in child} for child in children[len(bases):]]
    leftovers = {tag for child in in_cells for tag in child} - {tag for tag, _ in pieces}
    if leftovers:
        occ.remove([(3, t) for t in sorted(leftovers)], recursive=True)
    out = []
    for tag, which in pieces:
        cell = next((c for c, members in enumerate(in_cells) if tag in members), None)
        if cell is None:  # a sliver outside every cell the body reaches: nothing of it is in the box
            occ.remove([(3, tag)], recursive=True)
            continue
        if np.any(shifts[cell]):
            occ.translate([(3, tag)], *(float(v) for v in shifts[cell]))
        out.append((tag, which))
    return out


def _periodic_pieces(occ: Any, bases: list[int], lo: NDArray, hi: NDArray, box: NDArray,
                     periodic: NDArray) -> list[tuple[int, int]]:
    """Split bodies on the box's planes once, and move each piece into the box.

    The bodies (an inclusion and its interphase, which share a face) are
    fragmented together with every plane of the periodic lattice, and every
    closed face of the box, that crosses ``[lo, hi]`` (their reach), so the
    pieces on either side of a plane share one cut face, computed once. Each
    piece then moves by the period that brings it into the box; a piece beyond
    a closed face is dropped. The face where a body leaves the box and the face
    where its image enters are thus the same face moved by one period. (Cutting
    a body and, separately, its translated copy computes the cut curve twice:
    for an ellipsoid, a B-spline, OpenCASCADE gave faces up to 10 % apart in
    area, which no periodic matching can pair.) The planes are rectangles just
    larger than the reach: fragmenting with the periodic cells as boxes
    (:func:`_pieces_by_cells`) costs 2.4 x as much (51 against 21 ms for a
    necked sphere crossing one or two planes). Spheres only: a B-spline
    ellipsoid split by a face came out 1.3 % smaller than split by the cells
    (robustness seed 13), so other bodies keep the cells. Returns ``(tag, index
    of its body in bases)`` for every piece.
    """
    size = box[1] - box[0]
    pad = 1e-3 * float(np.max(hi - lo))
    faces = []
    for axis in range(3):
        if periodic[axis]:
            first = int(np.floor((lo[axis] - box[0, axis]) / size[axis])) + 1
            last = int(np.ceil((hi[axis] - box[0, axis]) / size[axis])) - 1
            planes = [box[0, axis] + m * size[axis] for m in range(first, last + 1)]
        else:
            planes = [float(box[side, axis]) for side in (0, 1)]
        for at in planes:
            if lo[axis] < at < hi[axis]:
                faces.append((2, _splitting_face(occ, axis, at, lo - pad, hi + pad)))
    children: list[list[tuple[int, int]]] = []
    if faces:
        _, children = occ.fragment([(3, b) for b in bases], faces)
        pieces = [(tag, which) for which, child in enumerate(children[:len(bases)])
                  for dim, tag in child if dim == 3]
    else:  # no plane crosses the reach: the bodies are whole, moved or dropped
        pieces = [(tag, which) for which, tag in enumerate(bases)]
    out, shifts, outside = [], [], []
    for tag, which in pieces:
        # a piece lies on one side of every plane, and so does its centre of mass (not the
        # centre of its bounding box: OpenCASCADE bounds a piece of a sphere by the whole
        # sphere's box)
        centre = np.asarray(occ.getCenterOfMass(3, tag), float)
        shift = np.zeros(3)
        beyond = False
        for axis in range(3):
            if periodic[axis]:
                shift[axis] = -np.floor((centre[axis] - box[0, axis]) / size[axis]) * size[axis]
            elif not box[0, axis] <= centre[axis] <= box[1, axis]:
                beyond = True  # beyond a closed face: nothing of it is in the box
        if beyond:
            outside.append((3, tag))
        else:
            out.append((tag, which))
            shifts.append(shift)
    if outside:
        occ.remove(outside, recursive=True)
    kept: set[int] = set()  # the faces of the pieces kept, the shared cut faces among them
    for tag, _ in out:
        for loop in occ.getSurfaceLoops(tag)[1]:
            kept.update(int(f) for f in loop)
    free = sorted({tag for child in children[len(bases):] for dim, tag in child
                   if dim == 2 and tag not in kept})
    if free:  # what the planes left outside the bodies
        occ.remove([(2, t) for t in free], recursive=True)
    for (tag, _), shift in zip(out, shifts):
        if np.any(shift):
            occ.translate([(3, tag)], *(float(v) for v in shift))
    return out


def _faces(gmsh: Any, box: NDArray) -> dict[str, list[int]]:
    """The surfaces that lie on each box face.

    A surface is on a face when it is planar, its normal is the face's axis and
    its centre of mass lies in the face's plane. (Bounding boxes do not decide
    this: OpenCASCADE pads them by the tolerance of their edges, which for the
    approximated curves where an ellipsoid or a cone crosses a face is 1e-5 and
    more, so such faces went unpaired and were meshed without periodicity.)
    """
    tol = 1e-7 * float(np.max(box[1] - box[0]))
    faces: dict[str, list[int]] = {name: [] for name in FACE_NAMES}
    for _, tag in gmsh.model.getEntities(2):
        if gmsh.model.getType(2, tag) != "Plane":
            continue
        centre = np.array(gmsh.model.occ.getCenterOfMass(2, tag))
        lo, hi = gmsh.model.getParametrizationBounds(2, tag)
        normal = np.abs(np.array(gmsh.model.getNormal(tag, [0.5 * (lo[0] + hi[0]),
                                                            0.5 * (lo[1] + hi[1])])))
        axis = int(np.argmax(normal))
        if normal[axis] < 1.0 - 1e-9:
            continue
        for side in (0, 1):
            if abs(centre[axis] - box[side, axis]) <= tol:
                faces[FACE_NAMES[2 * axis + side]].append(int(tag))
    return faces


def _periodic_pairs(gmsh: Any, faces: dict[str, list[int]], box: NDArray,
                    periodic: NDArray) -> dict[int, list[tuple[int, int]]]:
    """Match every surface on a max face with its source on the min face.

    Partners are the surfaces whose centres of mass differ by the period and
    whose areas agree; the closest such source is taken, and must be the only
    one within the tolerance.
    """
    size = box[1] - box[0]
    tol = 1e-4 * float(np.max(size))  # OCC approximates the curves where a body meets a face
    pairs: dict[int, list[tuple[int, int]]] = {}
    for axis in np.flatnonzero(periodic):
        low, high = FACE_NAMES[2 * axis], FACE_NAMES[2 * axis + 1]
        sources = faces[low]
        if len(sources) != len(faces[high]):
            raise RuntimeError(f"faces {low}/{high} hold {len(sources)} and "
                               f"{len(faces[high])} surfaces: the cut bodies differ on the two sides")
        centres = np.array([gmsh.model.occ.getCenterOfMass(2, t) for t in sources]).reshape(-1, 3)
        areas = np.array([gmsh.model.occ.getMass(2, t) for t in sources])
        found, used = [], set()
        for target in faces[high]:
            centre = np.array(gmsh.model.occ.getCenterOfMass(2, target))
            centre[axis] -= size[axis]
            area = gmsh.model.occ.getMass(2, target)
            distance = np.linalg.norm(centres - centre, axis=1)
            close = np.flatnonzero((distance <= tol)
                                   & (np.abs(areas - area) <= 1e-3 * max(area, 1e-30) + tol**2))
            if len(close) > 1:  # the nearest, if clearly so
                order = close[np.argsort(distance[close])]
                close = order[:1] if distance[order[1]] > 100.0 * distance[order[0]] else order
            if len(close) != 1 or int(close[0]) in used:
                raise RuntimeError(f"surface {target} on face {high} at "
                                   f"{np.round(centre, 6).tolist()} has {len(close)} periodic partners")
            used.add(int(close[0]))
            found.append((target, sources[int(close[0])]))
        pairs[int(axis)] = found
    return pairs


def build_model(gmsh: Any, prepared: Prepared, model: Model | None = None) -> Model:
    """Build, fragment and tag the OCC model in the open gmsh session.

    ``model`` (filled in place when given) lets a caller name the particles of
    an entity even when a later step of the build fails.
    """
    occ = gmsh.model.occ
    box = prepared.box
    size = box[1] - box[0]
    tools, owner = _particle_solids(gmsh, prepared)
    model = model if model is not None else Model()
    model.n_images = len(tools)
    # every piece now lies in the box; with a contact effect no two of them cross
    # (gaps part them, necks share whole flat disks): they and the box only touch
    # on coincident faces, which OpenCASCADE's gluing mode joins without
    # intersecting every face with every other
    model.n_bodies = prepared.bodies.n
    if prepared.report.get("contacts") in ("gap", "neck") and not prepared.shells:
        _build_glued(gmsh, prepared, tools, owner, model)
    else:
        box_tag = occ.addBox(*(float(v) for v in box[0]), *(float(v) for v in size))
        _, children = occ.fragment([(3, box_tag)], tools, removeObject=False,
                                   removeTool=False)
        particle: dict[int, int] = {}
        for (_, tool), pieces in zip(tools, children[1:]):
            for _, volume in pieces:
                particle.setdefault(volume, owner[tool])
        inside = [volume for _, volume in children[0]]  # the box's pieces: matrix and particles
        tags = _keep_only(gmsh, inside)
        for old, new in zip(inside, tags):
            model.volume_particle[new] = particle.get(old, -1)
        for _, volume in gmsh.model.getEntities(3):
            model.volume_particle.setdefault(volume, -1)
            model.cad_volume[volume] = float(occ.getMass(3, volume))
    n = prepared.bodies.n
    for volume, code in list(model.volume_particle.items()):
        if code >= n:  # an interphase shell, built as n + k
            model.volume_particle[volume] = code - n
            model.volume_shell.add(volume)
    model.face_surfaces = _faces(gmsh, box)
    model.periodic_pairs = _periodic_pairs(gmsh, model.face_surfaces, box, prepared.bodies.periodic)
    return model


#: solids glued by one boolean when necks join them (see :func:`_glue_necks`)
GLUE_GROUP = 150


def _build_glued(gmsh: Any, prepared: Prepared, tools: list[tuple[int, int]],
                 owner: dict[int, int], model: Model) -> None:
    """The model of pieces that only touch on coincident faces (gaps, necks), without one global boolean.

    One fragment of the box with every piece grew faster than linearly with
    the pieces (a 1,102-sphere neck bed: 161 pieces glued in 4.5 s, 558 in
    42 s, all 1,224 in 183 s, and the box with all of them 177 s). Instead:

    1. necks are glued by spatial groups of :data:`GLUE_GROUP` pieces, each
       with the pieces of earlier groups it touches (:func:`_glue_necks`);
    2. the box's six faces, without its solid, are fragmented with the pieces
       that reach them, which splits the faces and shares the cut faces;
    3. the matrix is a discrete gmsh volume bounded by the parts of the box's
       faces no piece covers and by every piece face no other piece shares.

    The matrix is the box less the pieces, as before; its CAD volume is the
    box's less theirs. (A matrix solid cut from the box would share each neck
    disk with both its pieces, and gmsh's model keeps two volumes per face.)
    """
    occ = gmsh.model.occ
    box = prepared.box
    size = box[1] - box[0]
    gmsh.option.setNumber("Geometry.OCCBooleanGlue", 1)
    try:
        if prepared.necks:
            glued = _glue_necks(gmsh, tools, owner)
            # a fresh model of the glued pieces alone (what they replaced stays behind)
            tags = _keep_only(gmsh, [t for _, t in glued])
            owner = {new: owner[old] for (_, old), new in zip(glued, tags)}
            tools = [(3, t) for t in tags]
        boxes = _bounding_boxes(gmsh, [t for _, t in tools])
        pad = 1e-6 * float(np.max(size))
        on_face = np.any(boxes[:, :3] <= box[0] + pad, axis=1) | np.any(boxes[:, 3:] >= box[1] - pad,
                                                                         axis=1)
        # the box's six faces without its solid: no face then bounds a piece and the box
        # too (gmsh's model keeps two volumes per face, and a third is lost)
        box_tag = occ.addBox(*(float(v) for v in box[0]), *(float(v) for v in size))
        occ.synchronize()
        sides = [(2, abs(f)) for _, f in gmsh.model.getBoundary([(3, box_tag)], oriented=False)]
        occ.remove([(3, box_tag)], recursive=False)
        reaching = [tool for tool, flag in zip(tools, on_face) if flag]
        if reaching:
            _, children = occ.fragment(sides, reaching)
            for (_, tool), images in zip(reaching, children[len(sides):]):
                for _, volume in images:
                    owner[volume] = owner[tool]
        occ.synchronize()
    finally:
        gmsh.option.setNumber("Geometry.OCCBooleanGlue", 0)
    uses: dict[int, int] = {}  # how many pieces each face bounds
    for _, volume in gmsh.model.getEntities(3):
        model.volume_particle[volume] = owner[volume]
        model.cad_volume[volume] = float(occ.getMass(3, volume))
        for _, face in gmsh.model.getBoundary([(3, volume)], oriented=False):
            uses[abs(face)] = uses.get(abs(face), 0) + 1
    # the matrix is bounded by the parts of the box's faces no piece covers and by every
    # piece face that no other piece shares and that is not on a box face
    on_box = {face for faces in _faces(gmsh, box).values() for face in faces}
    faces = [face for _, face in gmsh.model.getEntities(2)
             if uses.get(face, 0) == 0 or (uses[face] == 1 and face not in on_box)]
    solid = float(np.prod(size)) - sum(model.cad_volume.values())
    components = _matrix_components(gmsh, faces, {f for f in faces if uses.get(f, 0) == 0})
    model.matrix_pockets = len(components) - 1
    for k, component in enumerate(components):
        matrix = gmsh.model.addDiscreteEntity(3, -1, component)
        model.volume_particle[matrix] = -1
        # the matrix phase's CAD volume (the box's less the pieces') is carried by its
        # main component; the pockets' share of it is not computed apart
        model.cad_volume[matrix] = solid if k == 0 else 0.0


def _matrix_components(gmsh: Any, faces: list[int], uncovered: set[int]) -> list[list[int]]:
    """The matrix's faces split by the connected parts of the matrix they bound, the main
    part first.

    Within the box the matrix need not be connected: a sphere that crosses three faces
    near a corner, outside it, cuts the corner's tip off from the rest (seed 80 of the
    robustness study: a pocket of 1.6e-4 at a corner, bounded by three box faces and the
    sphere), and so can necked spheres about a closed void. One discrete volume with two
    parts is meshed by neither HXT ("some volumes of the BRep were not found") nor
    Delaunay (no elements), so each part is a volume of its own.

    Faces joined by a curve bound the same part (shells). A shell with a part of a box
    face (``uncovered``) is a part's outer boundary; a shell of piece faces alone is
    either a cluster of pieces in the matrix (its bounding box is theirs) or a void they
    close (they reach beyond it), a part of its own. Clusters join the part whose outer
    boundary's bounding box is the smallest that holds theirs.
    """
    index = {f: k for k, f in enumerate(faces)}
    parent = list(range(len(faces)))

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    first_on: dict[int, int] = {}
    for f in faces:
        for _, curve in gmsh.model.getBoundary([(2, f)], oriented=False):
            k = first_on.setdefault(abs(int(curve)), index[f])
            parent[root(index[f])] = root(k)
    shells: dict[int, list[int]] = {}
    for f in faces:
        shells.setdefault(root(index[f]), []).append(f)
    if len(shells) == 1:
        return [faces]

    def bounds(dim: int, tags: Any) -> NDArray:
        b = np.array([gmsh.model.getBoundingBox(dim, int(t)) for t in tags], float).reshape(-1, 6)
        return np.r_[b[:, :3].min(axis=0), b[:, 3:].max(axis=0)]

    outer: list[tuple[NDArray, list[int]]] = []
    clusters: list[tuple[NDArray, list[int]]] = []
    for shell in shells.values():
        box = bounds(2, shell)
        pad = 1e-6 * float(np.max(np.abs(box), initial=1.0))
        if uncovered.intersection(shell):
            outer.append((box, shell))
            continue
        pieces = {int(v) for f in shell for v in gmsh.model.getAdjacencies(2, f)[0]}
        reach = bounds(3, sorted(pieces)) if pieces else box
        closes_void = bool(np.any(reach[:3] < box[:3] - pad) or np.any(reach[3:] > box[3:] + pad))
        (outer if closes_void else clusters).append((box, shell))
    outer.sort(key=lambda item: -float(np.prod(item[0][3:] - item[0][:3])))
    parts = [list(shell) for _, shell in outer]
    for box, shell in clusters:
        holding = [k for k, (o, _) in enumerate(outer)
                   if np.all(o[:3] <= box[:3]) and np.all(o[3:] >= box[3:])]
        best = min(holding, key=lambda k: float(np.prod(outer[k][0][3:] - outer[k][0][:3])),
                   default=0)
        parts[best].extend(shell)
    return parts


def _groups(centres: NDArray, most: int) -> list[NDArray]:
    """Indices split by halving the longest extent until each group has at most ``most``."""
    out = []
    stack = [np.arange(len(centres))]
    while stack:
        index = stack.pop()
        if len(index) <= most:
            out.append(index)
            continue
        points = centres[index]
        axis = int(np.argmax(points.max(axis=0) - points.min(axis=0)))
        order = index[np.argsort(points[:, axis], kind="stable")]
        half = len(order) // 2
        stack += [order[half:], order[:half]]
    return out


def _glue_necks(gmsh: Any, tools: list[tuple[int, int]], owner: dict[int, int]
                ) -> list[tuple[int, int]]:
    """Fragment neck-joined pieces group by group; returns each piece's glued solid.

    A group is fragmented with the pieces of earlier groups whose bounding
    boxes meet its own, so every pair that touches is in one fragment
    together. A piece fragmented again keeps the faces that fragment does
    not touch (OpenCASCADE rebuilds only what it splits or merges), so what
    an earlier group shared stays shared.
    """
    occ = gmsh.model.occ
    current = [t for _, t in tools]
    boxes = _bounding_boxes(gmsh, current)
    scale = float(np.max(np.abs(boxes), initial=1.0))
    pad = 1e-6 * scale
    lo, hi = boxes[:, :3] - pad, boxes[:, 3:] + pad
    groups = _groups(0.5 * (lo + hi), GLUE_GROUP)
    group_of = np.empty(len(current), dtype=np.int64)
    for g, members in enumerate(groups):
        group_of[members] = g
    particle_of = [owner[t] for t in current]
    for g, members in enumerate(groups):
        g_lo, g_hi = lo[members].min(axis=0), hi[members].max(axis=0)
        earlier = np.flatnonzero((group_of < g) & np.all(lo <= g_hi, axis=1)
                                 & np.all(hi >= g_lo, axis=1))
        touch = [int(j) for j in earlier
                 if np.any(np.all(lo[members] <= hi[j], axis=1) & np.all(hi[members] >= lo[j], axis=1))]
        args = [int(i) for i in members] + touch
        if len(args) < 2:
            continue
        _, children = occ.fragment([(3, current[args[0]])], [(3, current[j]) for j in args[1:]],
                                   removeObject=False, removeTool=False)
        for j, images in zip(args, children):
            volumes = [t for d, t in images if d == 3]
            if len(volumes) != 1:
                raise RuntimeError(f"gluing the necks of particle {particle_of[j]} gave "
                                   f"{len(volumes)} solids")
            current[j] = int(volumes[0])
            owner[current[j]] = particle_of[j]
    return [(3, t) for t in current]


def _keep_only(gmsh: Any, volumes: list[int]) -> list[int]:
    """Make ``volumes`` (and what bounds them) the whole model; returns their new tags.

    The fragment kept its inputs: removing them from gmsh's model costs, per
    entity, a scan of every entity of the dimension above (1,000 touching
    cubes: 4 s to fragment, 96 s to remove what it replaced). Instead the
    volumes kept are written as one BREP (shared faces stay shared) and read
    into a fresh model, in the same order.
    """
    occ = gmsh.model.occ
    occ.synchronize()
    boxes = _bounding_boxes(gmsh, volumes)
    gmsh.model.setVisibility(gmsh.model.getEntities(), 0)
    gmsh.model.setVisibility([(3, t) for t in volumes], 1, recursive=True)
    name = gmsh.model.getCurrent()
    with tempfile.TemporaryDirectory(prefix="rvegen-occ-") as scratch:
        path = os.path.join(scratch, "model.brep")
        gmsh.option.setNumber("Geometry.OCCExportOnlyVisible", 1)
        try:
            gmsh.write(path)
        finally:
            gmsh.option.setNumber("Geometry.OCCExportOnlyVisible", 0)
        gmsh.model.remove()
        gmsh.model.add(name)
        gmsh.model.setCurrent(name)
        imported = [t for d, t in occ.importShapes(path) if d == 3]
    occ.synchronize()
    index = _match(gmsh, imported, boxes)
    tags = [0] * len(volumes)
    for tag, i in zip(imported, index):
        tags[int(i)] = int(tag)
    return tags


def _bounding_boxes(gmsh: Any, volumes: list[int]) -> NDArray:
    """The bounding box of each volume, ``(n, 6)``: what tells the solids of a BREP apart.

    A box costs 0.05 ms; the centre of mass and the mass it replaced, 7 ms for a sphere
    with necks (35 s over the four passes of a 1,100-sphere neck bed).
    """
    return np.array([gmsh.model.occ.getBoundingBox(3, t) for t in volumes],
                    dtype=np.float64).reshape(-1, 6)


def _match(gmsh: Any, imported: list[int], boxes: NDArray) -> NDArray:
    """For each solid read back from BREP, the row of ``boxes`` it was written as.

    A BREP keeps the geometry and the tolerances that pad a bounding box, so a solid reads
    back with its own box, to rounding. Two solids with the same box (coincident bodies)
    cannot be told apart, and say so.
    """
    if len(imported) != len(boxes):
        raise RuntimeError(f"{len(boxes)} solids written as BREP read back as {len(imported)}")
    from scipy.spatial import cKDTree

    back = _bounding_boxes(gmsh, imported)
    scale = float(np.max(np.abs(boxes), initial=1.0))
    distance, index = cKDTree(boxes).query(back, k=min(2, len(boxes)))
    distance, index = distance.reshape(len(back), -1), index.reshape(len(back), -1)
    exact = distance[:, 0] <= 1e-9 * scale
    if distance.shape[1] > 1:
        exact &= distance[:, 1] > 1e-6 * scale  # the next box is clearly another solid
    if np.all(exact) and len(set(index[:, 0].tolist())) == len(index):
        return index[:, 0]
    raise RuntimeError("solids read back from BREP could not be told apart by their bounding boxes")


def particles_of(gmsh: Any, model: Model, dim: int, tag: int) -> list[int]:
    """The particles (rows of the packing) whose volumes hold the entity ``(dim, tag)``."""
    entities = {(dim, tag)}
    while entities and min(d for d, _ in entities) < 3:
        up = set()
        for d, t in entities:
            if d == 3:
                up.add((d, t))
                continue
            higher, _ = gmsh.model.getAdjacencies(d, t)
            up.update((d + 1, int(h)) for h in higher)
        if up == entities:
            break
        entities = up
    found = {model.volume_particle.get(t, -1) for d, t in entities if d == 3} - {-1}
    n = model.n_bodies or (max(found, default=0) + 1)
    return sorted({p - n if p >= n else p for p in found})


def phase_labels(names: list[str], interphase: bool = False) -> list[str]:
    """Phase names by phase index: the matrix, the populations, then (with interphases)
    ``<population> interphase`` for each population, at ``P + 1 + k``."""
    return ["matrix", *names, *([f"{name} interphase" for name in names] if interphase else [])]


def add_physical_groups(gmsh: Any, model: Model, phase_of_particle: NDArray[np.int64],
                        names: list[str]) -> dict[int, int]:
    """Volume groups per phase and surface groups per box face; returns phase per volume.

    An interphase shell of population k has phase ``P + 1 + k`` (``P`` populations)."""
    populations = len(names)
    phase_of_volume = {v: 0 if p < 0 else int(phase_of_particle[p]) + 1
                       + (populations if v in model.volume_shell else 0)
                       for v, p in model.volume_particle.items()}
    labels = phase_labels(names, bool(model.volume_shell))
    by_phase: dict[int, list[int]] = {}
    for volume, phase in phase_of_volume.items():
        by_phase.setdefault(phase, []).append(volume)
    for phase in sorted(by_phase):
        name = labels[phase] if phase < len(labels) else f"phase {phase}"
        gmsh.model.addPhysicalGroup(3, sorted(by_phase[phase]), tag=phase + 1, name=name)
    for index, name in enumerate(FACE_NAMES):
        if model.face_surfaces.get(name):
            gmsh.model.addPhysicalGroup(2, model.face_surfaces[name], tag=101 + index, name=name)
    return phase_of_volume


def set_periodic(gmsh: Any, model: Model, box: NDArray) -> None:
    """Periodicity constraints: nodes of each max face copy those of its min face."""
    size = box[1] - box[0]
    for axis, pairs in model.periodic_pairs.items():
        affine = [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0]
        affine[4 * axis + 3] = float(size[axis])
        gmsh.model.mesh.setPeriodic(2, [t for t, _ in pairs], [s for _, s in pairs], affine)
