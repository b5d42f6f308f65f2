"""The OpenCASCADE model of an RVE: box, particles, their periodic images, necks.

Every particle becomes one solid (a sphere; an ellipsoid as a sphere under an
affine map; a truncated cone; with ``contacts = "neck"`` a grown sphere cut flat
on the radical plane of each neck). On each periodic axis, a solid that crosses the box is repeated
at its periodic images. One boolean fragment with the box makes all interfaces
shared; what lies outside the box is removed. Physical groups follow
``DESIGN.md``: ``matrix`` (phase 0), one volume group per population, and the
box faces ``xmin`` ... ``zmax``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvegen.mesh.effects import Prepared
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


def _solid(occ: Any, kind: int, center, rotation, dims) -> int:
    """One body as an OCC volume tag."""
    x, y, z = (float(v) for v in center)
    if kind == SPHERE:
        return occ.addSphere(x, y, z, float(dims[0]))
    if kind == ELLIPSOID:
        tag = occ.addSphere(0.0, 0.0, 0.0, 1.0)
        occ.dilate([(3, tag)], 0.0, 0.0, 0.0, *(float(d) for d in dims))
    elif kind == TRUNCATED_CONE:
        r_bottom, r_top, height = (float(d) for d in dims)
        tag = occ.addCone(0.0, 0.0, -0.5 * height, 0.0, 0.0, height, r_bottom, r_top)
    else:
        raise ValueError(f"unknown particle kind {kind}")
    axis, angle = _rotation_axis_angle(np.asarray(rotation))
    if angle:
        occ.rotate([(3, tag)], 0.0, 0.0, 0.0, *(float(a) for a in axis), angle)
    occ.translate([(3, tag)], x, y, z)
    return tag


def _with_necks(occ: Any, tag: int, center, radius: float,
                cuts: list[tuple[NDArray, NDArray]]) -> int:
    """Cut a grown sphere flat on the radical plane of each neck (plane point, outward axis)."""
    if not cuts:
        return tag
    tools = []
    for plane, axis in cuts:
        cap = 1.01 * radius
        tools.append((3, occ.addCylinder(*(float(v) for v in plane),
                                         *(float(v) for v in axis * cap), cap)))
    cut, _ = occ.cut([(3, tag)], tools)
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


def _particle_solids(occ: Any, prepared: Prepared) -> tuple[list[tuple[int, int]], dict[int, int]]:
    bodies = prepared.bodies
    cuts: dict[int, list[tuple[NDArray, NDArray]]] = {}
    for neck in prepared.necks:
        cuts.setdefault(neck.first, []).append((neck.plane, neck.axis))
        cuts.setdefault(neck.second, []).append((neck.plane + neck.shift, -neck.axis))
    reach = bounding_radius(bodies)
    tools, owner = [], {}
    for k in range(bodies.n):
        lo = bodies.center[k] - reach[k] * (1 + 1e-9)
        hi = bodies.center[k] + reach[k] * (1 + 1e-9)
        shifts = _image_shifts(lo, hi, prepared.box, bodies.periodic)
        if not shifts:
            continue
        base = _solid(occ, int(bodies.kind[k]), bodies.center[k], bodies.rotation[k],
                      bodies.dims[k])
        base = _with_necks(occ, base, bodies.center[k], float(bodies.dims[k, 0]),
                           cuts.get(k, []))
        copies = [base] + [occ.copy([(3, base)])[0][1] for _ in shifts[1:]]
        for tag, shift in zip(copies, shifts):
            if np.any(shift):
                occ.translate([(3, tag)], *(float(v) for v in shift))
            tools.append((3, tag))
            owner[tag] = k
    return tools, owner


def _faces(gmsh: Any, box: NDArray) -> dict[str, list[int]]:
    eps = 1e-7 * float(np.max(box[1] - box[0])) + 1e-6  # OCC boxes are padded by ~1e-7
    faces = {}
    for axis in range(3):
        for side, name in ((0, FACE_NAMES[2 * axis]), (1, FACE_NAMES[2 * axis + 1])):
            lo, hi = box[0] - eps, box[1] + eps
            lo = lo.copy()
            hi = hi.copy()
            lo[axis] = hi[axis] = box[side, axis]
            lo[axis] -= eps
            hi[axis] += eps
            faces[name] = [t for _, t in gmsh.model.getEntitiesInBoundingBox(*lo, *hi, 2)]
    return faces


def _periodic_pairs(gmsh: Any, faces: dict[str, list[int]], box: NDArray,
                    periodic: NDArray) -> dict[int, list[tuple[int, int]]]:
    """Match every surface on a max face with its source on the min face."""
    size = box[1] - box[0]
    tol = 1e-6 * float(np.max(size)) + 1e-6
    pairs: dict[int, list[tuple[int, int]]] = {}
    for axis in np.flatnonzero(periodic):
        sources = {t: np.array(gmsh.model.getBoundingBox(2, t))
                   for t in faces[FACE_NAMES[2 * axis]]}
        found = []
        for target in faces[FACE_NAMES[2 * axis + 1]]:
            bbox = np.array(gmsh.model.getBoundingBox(2, target))
            bbox[[axis, axis + 3]] -= size[axis]
            match = [s for s, b in sources.items() if np.allclose(b, bbox, atol=tol)]
            if len(match) != 1:
                raise RuntimeError(f"surface {target} on face {FACE_NAMES[2 * axis + 1]} has "
                                   f"{len(match)} periodic partners")
            found.append((target, match[0]))
        if len(found) != len(sources):
            raise RuntimeError(f"faces {FACE_NAMES[2 * axis]}/{FACE_NAMES[2 * axis + 1]} hold "
                               f"{len(sources)} and {len(found)} surfaces")
        pairs[int(axis)] = found
    return pairs


def build_model(gmsh: Any, prepared: Prepared) -> Model:
    """Build, fragment and tag the OCC model in the open gmsh session."""
    occ = gmsh.model.occ
    box = prepared.box
    size = box[1] - box[0]
    box_tag = occ.addBox(*(float(v) for v in box[0]), *(float(v) for v in size))
    tools, owner = _particle_solids(occ, prepared)
    _, children = occ.fragment([(3, box_tag)], tools)
    occ.synchronize()
    model = Model(n_images=len(tools))
    for (_, tool), pieces in zip(tools, children[1:]):
        for _, volume in pieces:
            model.volume_particle.setdefault(volume, owner[tool])
    inside = {volume for _, volume in children[0]}  # the pieces of the box itself
    for _, volume in gmsh.model.getEntities(3):
        if volume not in inside:
            occ.remove([(3, volume)], recursive=True)
            model.volume_particle.pop(volume, None)
    occ.synchronize()
    for _, volume in gmsh.model.getEntities(3):
        model.volume_particle.setdefault(volume, -1)
        model.cad_volume[volume] = float(occ.getMass(3, volume))
    model.face_surfaces = _faces(gmsh, box)
    model.periodic_pairs = _periodic_pairs(gmsh, model.face_surfaces, box, prepared.bodies.periodic)
    return model


def add_physical_groups(gmsh: Any, model: Model, phase_of_particle: NDArray[np.int64],
                        names: list[str]) -> dict[int, int]:
    """Volume groups per phase and surface groups per box face; returns phase per volume."""
    phase_of_volume = {v: 0 if p < 0 else int(phase_of_particle[p]) + 1
                       for v, p in model.volume_particle.items()}
    by_phase: dict[int, list[int]] = {}
    for volume, phase in phase_of_volume.items():
        by_phase.setdefault(phase, []).append(volume)
    for phase in sorted(by_phase):
        name = "matrix" if phase == 0 else (names[phase - 1] if phase - 1 < len(names)
                                            else f"phase {phase}")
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
