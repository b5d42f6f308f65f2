"""Read the mesh out of gmsh into meshio objects with ``phase`` and ``particle`` cell data."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["Extracted", "extract"]

#: gmsh element type -> (meshio cell type, node permutation gmsh -> meshio/VTK)
_VOLUME_TYPES = {4: ("tetra", None), 11: ("tetra10", [0, 1, 2, 3, 4, 5, 6, 7, 9, 8])}
_SURFACE_TYPES = {2: ("triangle", None), 9: ("triangle6", None)}


@dataclass
class Extracted:
    """Nodes, volume and surface cells of a gmsh mesh, and their gmsh element tags."""

    points: NDArray[np.float64]
    node_tags: NDArray[np.int64]
    volume_type: str
    volume_cells: NDArray[np.int64]
    volume_tags: NDArray[np.int64]
    phase: NDArray[np.int64]
    particle: NDArray[np.int64]
    surface_type: str
    surface_cells: NDArray[np.int64]
    surface_particle: NDArray[np.int64]
    surface_phase: NDArray[np.int64]
    surface_other: NDArray[np.int64]
    surface_face: NDArray[np.int64]
    surface_tags: NDArray[np.int64]

    def volume_mesh(self) -> Any:
        """The volume mesh as a ``meshio.Mesh`` with its phases as cell data."""
        import meshio

        # beside rvegen's own names, the one SfePy reads its material groups from
        return meshio.Mesh(self.points, [(self.volume_type, self.volume_cells)],
                           cell_data={"phase": [self.phase], "particle": [self.particle],
                                      "mat_id": [self.phase.astype(np.int32)]})

    def surface_mesh(self) -> Any:
        """Every interface and box face as triangles tagged with their particle."""
        import meshio

        used = np.unique(self.surface_cells)
        remap = np.full(self.points.shape[0], -1, dtype=np.int64)
        remap[used] = np.arange(used.size)
        return meshio.Mesh(self.points[used], [(self.surface_type, remap[self.surface_cells])],
                           cell_data={"particle": [self.surface_particle],
                                      "phase": [self.surface_phase],
                                      "other_particle": [self.surface_other],
                                      "box_face": [self.surface_face]})


def _elements(gmsh: Any, dim: int, tag: int, types: dict) -> tuple[str, NDArray, NDArray]:
    element_types, element_tags, node_tags = gmsh.model.mesh.getElements(dim, tag)
    for etype, etags, nodes in zip(element_types, element_tags, node_tags):
        if etype in types:
            name, order = types[etype]
            cells = np.asarray(nodes, dtype=np.int64).reshape(len(etags), -1)
            if order is not None:
                cells = cells[:, order]
            return name, cells, np.asarray(etags, dtype=np.int64)
    return "", np.zeros((0, 0), dtype=np.int64), np.zeros(0, dtype=np.int64)


def extract(gmsh: Any, volume_particle: dict[int, int], phase_of_volume: dict[int, int],
            face_surfaces: dict[str, list[int]], shells: set[int] | None = None) -> Extracted:
    """Collect nodes and elements of every volume and surface of the current model.

    ``shells`` are the interphase volumes: their cells carry the particle they
    surround; on the surfaces they count as matrix (``particle`` and
    ``other_particle`` -1), so that a particle's triangles still close around it.
    """
    shells = shells or set()

    def body(volume: int) -> int:  # the orientation's owner: particle, -1 matrix, -2 - k shell of k
        particle = volume_particle.get(int(volume), -1)
        return -2 - particle if int(volume) in shells and particle >= 0 else particle

    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    node_tags = np.asarray(node_tags, dtype=np.int64)
    index = np.full(int(node_tags.max(initial=0)) + 1, -1, dtype=np.int64)
    index[node_tags] = np.arange(node_tags.size)
    points = np.asarray(coords).reshape(-1, 3)
    blocks, tags, phases, particles, bodies, volume_type = [], [], [], [], [], "tetra"
    for volume in sorted(volume_particle):
        name, cells, etags = _elements(gmsh, 3, volume, _VOLUME_TYPES)
        if not name:
            continue
        volume_type = name
        blocks.append(index[cells])
        tags.append(etags)
        phases.append(np.full(len(etags), phase_of_volume[volume], dtype=np.int64))
        particles.append(np.full(len(etags), volume_particle[volume], dtype=np.int64))
        bodies.append(np.full(len(etags), body(volume), dtype=np.int64))
    face_of = {s: k for k, name in enumerate(("xmin", "xmax", "ymin", "ymax", "zmin", "zmax"))
               for s in face_surfaces.get(name, [])}
    sblocks, sparticle, sphase, sother, sface, stags = [], [], [], [], [], []
    surface_type = "triangle"
    for _, surface in gmsh.model.getEntities(2):
        name, cells, etags = _elements(gmsh, 2, surface, _SURFACE_TYPES)
        if not name:
            continue
        surface_type = name
        up, _ = gmsh.model.getAdjacencies(2, surface)
        owners = sorted((body(v) for v in up), reverse=True)
        owners += [-1] * (2 - len(owners))
        phase = max((phase_of_volume.get(int(v), 0) for v in up), default=0)
        sblocks.append(index[cells])
        sparticle.append(np.full(len(etags), owners[0], dtype=np.int64))
        sother.append(np.full(len(etags), owners[1], dtype=np.int64))
        sphase.append(np.full(len(etags), phase, dtype=np.int64))
        sface.append(np.full(len(etags), face_of.get(surface, -1), dtype=np.int64))
        stags.append(etags)
    cat = np.concatenate
    volume_cells, surface_cells = cat(blocks), cat(sblocks)
    mask = np.zeros(points.shape[0], dtype=bool)  # drop free points (size-field attractors)
    mask[volume_cells.ravel()] = True
    used = np.flatnonzero(mask)
    renumber = np.full(points.shape[0], -1, dtype=np.int64)
    renumber[used] = np.arange(used.size)
    volume_cells, surface_cells = renumber[volume_cells], renumber[surface_cells]
    particle = cat(particles)
    surface_particle = cat(sparticle)
    surface_cells = orient_outward(points[used], volume_cells, cat(bodies), surface_cells,
                                   surface_particle)
    surface_other = cat(sother)
    return Extracted(points[used], node_tags[used], volume_type, volume_cells,
                     cat(tags), cat(phases), particle, surface_type,
                     surface_cells, np.maximum(surface_particle, -1), cat(sphase),
                     np.maximum(surface_other, -1), cat(sface), cat(stags))


#: tet corners of each face and the corner opposite it
_TET_FACES = np.array([[0, 1, 2, 3], [0, 1, 3, 2], [0, 2, 3, 1], [1, 2, 3, 0]])
#: a triangle's nodes in the other orientation (corners 1 and 2 swapped; for triangle6 the
#: mid-edge nodes follow: 01 <-> 20)
_FLIP = {3: [0, 2, 1], 6: [0, 2, 1, 5, 4, 3]}


def orient_outward(points: NDArray, volume_cells: NDArray, volume_particle: NDArray,
                   triangles: NDArray, owner: NDArray) -> NDArray:
    """Turn every surface triangle to face out of its owner (a particle, or the matrix at -1).

    Each triangle is a face of a tetrahedron of its owner; its normal must point
    away from that tetrahedron's fourth corner. Then the triangles owned by a
    particle, with those it shares with another particle turned over, close
    around it with outward normals, also where the box cuts it.
    """
    if len(triangles) == 0:
        return triangles
    corners = volume_cells[:, :4]
    opposite = corners[:, _TET_FACES[:, 3]].reshape(-1)
    tri = triangles[:, :3]
    pick = _owner_faces(corners, volume_particle, tri, owner, points.shape[0])
    found = pick >= 0
    normal = np.cross(points[tri[:, 1]] - points[tri[:, 0]], points[tri[:, 2]] - points[tri[:, 0]])
    inward = np.zeros(len(tri), dtype=bool)
    inward[found] = np.einsum("ij,ij->i", normal[found],
                              points[opposite[pick[found]]] - points[tri[found, 0]]) > 0
    flipped = triangles.copy()
    flipped[inward] = triangles[inward][:, _FLIP[triangles.shape[1]]]
    return flipped


@njit(cache=True)
def _owner_faces(corners: NDArray, tet_owner: NDArray, tri: NDArray, owner: NDArray,
                 n: int) -> NDArray:
    """For each triangle, the face ``4 e + j`` (tetrahedron ``e``, its face ``j`` of
    :data:`_TET_FACES`) that is the same triangle and whose tetrahedron belongs to the
    triangle's owner; -1 where there is none (the first such face where there are two).

    The triangles are listed by their lowest node, and each tetrahedron face looks
    among those of its own lowest node: linear in the mesh.
    """
    count = np.zeros(n + 1, dtype=np.int64)
    mid = np.empty(len(tri), dtype=np.int64)
    high = np.empty(len(tri), dtype=np.int64)
    for t in range(len(tri)):
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        low, top = min(a, b, c), max(a, b, c)
        mid[t], high[t] = a + b + c - low - top, top
        count[low + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    listed = np.empty(len(tri), dtype=np.int64)
    for t in range(len(tri)):
        low = min(tri[t, 0], tri[t, 1], tri[t, 2])
        listed[fill[low]] = t
        fill[low] += 1
    pick = np.full(len(tri), -1, dtype=np.int64)
    for e in range(len(corners)):
        for j in range(4):
            a = corners[e, _TET_FACES[j, 0]]
            b = corners[e, _TET_FACES[j, 1]]
            c = corners[e, _TET_FACES[j, 2]]
            low, top = min(a, b, c), max(a, b, c)
            middle = a + b + c - low - top
            for k in range(start[low], start[low + 1]):
                t = listed[k]
                if (pick[t] < 0 and mid[t] == middle and high[t] == top
                        and owner[t] == tet_owner[e]):
                    pick[t] = 4 * e + j
    return pick
