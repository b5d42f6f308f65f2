"""Convex surface meshes on round particles, by edge flips before the volume mesh.

gmsh's Frontal-Delaunay surface mesher meshes a sphere in its parameter plane;
where that map is strongly non-uniform (near the poles, along the cut curves of
a neck or a box face) it leaves edges whose two triangles fold inwards: the
triangulated sphere has a dent. The volume mesher then fills the dent from the
matrix side with a tetrahedron whose four nodes lie on the sphere, flat by
construction (SICN 0.02-0.04 on the gap beds of the robustness study, the worst
element of most of them).

A sphere is convex, and so is every piece of it the box or a neck cuts off.
Its nodes stay where gmsh put them; only the diagonal of each folded pair of
triangles changes (Lawson's flip), until every edge inside a surface is convex
seen from the sphere's centre: the spherical Delaunay triangulation of the same
nodes. Edges on a surface's boundary curves, shared with other surfaces, never
move, so the mesh stays conforming, and the element count does not change.

Why this cures the flat elements: the four nodes of such a tetrahedron lie on
one sphere, so the sphere is their circumsphere. Inside the particle, every
node the volume mesher inserts lies in it, and Delaunay insertion removes the
tetrahedron; outside, no matrix node does, so a tetrahedron filling a dent
stays. Two limits, both measured (docs/meshing.md):

- folds shallower than ``_FOLD`` of their edge are left: four nodes that nearly
  lie in one plane have an ill-conditioned circumsphere, and flipping them made
  a particle-side sliver (SICN 2e-5) where the fold itself made none;
- ellipsoids are left alone: their nodes are not cospherical, so the argument
  fails, and on the spheroids of the study flipping to convex left many more
  flat elements inside the particles than the dents had outside (seed 136:
  6 elements below SICN 0.1 became 64).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvegen.mesh.effects import Prepared
from rvegen.mesh.geometry import Model
from rvegen.mesh.replace import replace_elements
from rvegen.packing import SPHERE

__all__ = ["convex_surfaces", "reflex_edges"]

#: a fold is flipped when the far vertex lies this far (relative to the edge length)
#: beyond the plane of the other triangle (the folds that made flat elements on the gap
#: beds of the study were 0.03-0.17; see the module's notes on shallower ones)
_FOLD = 1e-3
#: flip passes at most (each pass flips an independent set; a few suffice)
_PASSES = 64


def _round_surfaces(gmsh: Any, model: Model, prepared: Prepared) -> dict[int, int]:
    """Curved surfaces that bound exactly one sphere piece: surface -> particle."""
    kinds = prepared.bodies.kind
    out: dict[int, int] = {}
    for _, surface in gmsh.model.getEntities(2):
        if gmsh.model.getType(2, surface) == "Plane":
            continue
        volumes, _ = gmsh.model.getAdjacencies(2, surface)
        particles = {model.volume_particle.get(int(v), -1) for v in volumes} - {-1}
        if len(particles) != 1:
            continue
        particle = particles.pop()
        if int(kinds[particle]) == SPHERE:
            out[int(surface)] = particle
    return out


def _interior_points(prepared: Prepared, particle: NDArray[np.int64],
                     sample: NDArray[np.float64]) -> NDArray[np.float64]:
    """The centre of the periodic image of each particle that holds its surface's sample node."""
    bodies = prepared.bodies
    size = prepared.box[1] - prepared.box[0]
    centre = bodies.center[particle]
    offset = sample - centre
    for axis in np.flatnonzero(bodies.periodic):  # the image nearest the surface
        centre[:, axis] += np.round(offset[:, axis] / size[axis]) * size[axis]
    return centre


def _edges(triangles: NDArray[np.int64]) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """Interior edges: (first triangle, its local edge, second triangle, its local edge),
    and the sorted keys ``min * (n + 1) + max`` of every edge (n the largest node).

    An edge is interior when exactly two triangles of the same surface share it
    (the caller numbers nodes so that different surfaces never share an edge key).
    """
    u = triangles.ravel()
    v = triangles[:, [1, 2, 0]].ravel()
    key = np.minimum(u, v).astype(np.int64) * (int(triangles.max(initial=0)) + 1) + np.maximum(u, v)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    starts = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]])
    count = np.diff(np.r_[starts, len(key)])
    # an edge two triangles share; one shared by three or more is not manifold: left alone
    pair = starts[count == 2]
    first, second = order[pair], order[pair + 1]
    return first // 3, first % 3, second // 3, second % 3, sorted_key[starts]


def _fold(xyz: NDArray, triangles: NDArray, centre: NDArray,
          t1: NDArray, e1: NDArray, t2: NDArray, e2: NDArray) -> NDArray[np.float64]:
    """How far the far vertex of each edge's second triangle lies outside the first
    triangle's plane, seen from the centre, per edge length: positive is a fold."""
    u = triangles[t1, e1]
    v = triangles[t1, (e1 + 1) % 3]
    a = triangles[t1, (e1 + 2) % 3]
    b = triangles[t2, (e2 + 2) % 3]
    normal = np.cross(xyz[v] - xyz[u], xyz[a] - xyz[u])
    length = np.linalg.norm(normal, axis=1)
    length[length == 0.0] = np.inf
    normal /= length[:, None]
    side_b = np.einsum("ij,ij->i", normal, xyz[b] - xyz[u])
    side_c = np.einsum("ij,ij->i", normal, centre[t1] - xyz[u])
    edge = np.linalg.norm(xyz[v] - xyz[u], axis=1)
    return -np.sign(side_c) * side_b / np.maximum(edge, 1e-300)


def _orientation(xyz: NDArray, tri: NDArray, centre: NDArray) -> NDArray[np.float64]:
    """Signed volume of (triangle, centre): its sign says which way a triangle faces."""
    p, q, r = xyz[tri[:, 0]], xyz[tri[:, 1]], xyz[tri[:, 2]]
    return np.einsum("ij,ij->i", np.cross(q - p, r - p), centre - p)


def flip_to_convex(xyz: NDArray[np.float64], triangles: NDArray[np.int64],
                   centre: NDArray[np.float64]) -> tuple[NDArray[np.int64], int]:
    """Flip folded interior edges until none is left; returns the triangles and the flips.

    ``centre`` is an interior point per triangle (of the convex body its surface
    bounds). A flip is refused when either new triangle would face the other way
    or be degenerate, or its new edge already exists.
    """
    triangles = np.array(triangles, dtype=np.int64)
    flips = 0
    # an edge's fold depends on its two triangles alone, so after the first pass only
    # the edges of triangles that were on a folded edge are measured again: the same
    # folds, in the same order, as measuring every edge in every pass
    again = np.ones(len(triangles), dtype=bool)
    for _ in range(_PASSES):
        t1, e1, t2, e2, present = _edges(triangles)
        if not len(t1):
            break
        look = np.flatnonzero(again[t1] | again[t2])
        fold = _fold(xyz, triangles, centre, t1[look], e1[look], t2[look], e2[look])
        folded = fold > _FOLD
        bad = look[folded][np.argsort(-fold[folded], kind="stable")]
        if not len(bad):
            break
        again[:] = False
        again[t1[bad]] = True
        again[t2[bad]] = True
        u = triangles[t1[bad], e1[bad]]
        v = triangles[t1[bad], (e1[bad] + 1) % 3]
        a = triangles[t1[bad], (e1[bad] + 2) % 3]
        b = triangles[t2[bad], (e2[bad] + 2) % 3]
        width = int(triangles.max(initial=0)) + 1
        diagonal = np.minimum(a, b) * width + np.maximum(a, b)
        fresh = ~np.isin(diagonal, present)  # a flip onto an edge that exists is no flip
        used: set[int] = set()
        made: set[int] = set()
        new1, new2, where1, where2 = [], [], [], []
        for k in np.flatnonzero(fresh).tolist():
            i, j, edge = int(t1[bad[k]]), int(t2[bad[k]]), int(diagonal[k])
            if i in used or j in used or edge in made:
                continue
            used.update((i, j))
            made.add(edge)
            where1.append(i)
            where2.append(j)
            new1.append((u[k], b[k], a[k]))
            new2.append((b[k], v[k], a[k]))
        if not where1:
            break
        where1_, where2_ = np.array(where1), np.array(where2)
        new1_, new2_ = np.array(new1, dtype=np.int64), np.array(new2, dtype=np.int64)
        old = np.sign(_orientation(xyz, triangles[where1_], centre[where1_]))
        square = np.sum((xyz[new1_[:, 0]] - xyz[new1_[:, 2]]) ** 2, axis=1)  # a side of the quad, squared
        ok = ((np.sign(_orientation(xyz, new1_, centre[where1_])) == old)
              & (np.sign(_orientation(xyz, new2_, centre[where1_])) == old)
              & (_area(xyz, new1_) > 1e-12 * square)
              & (_area(xyz, new2_) > 1e-12 * square))
        if not np.any(ok):
            break
        triangles[where1_[ok]] = new1_[ok]
        triangles[where2_[ok]] = new2_[ok]
        flips += int(np.sum(ok))
    return triangles, flips


def _area(xyz: NDArray, tri: NDArray) -> NDArray[np.float64]:
    p, q, r = xyz[tri[:, 0]], xyz[tri[:, 1]], xyz[tri[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(q - p, r - p), axis=1)


def reflex_edges(xyz: NDArray[np.float64], triangles: NDArray[np.int64],
                 centre: NDArray[np.float64]) -> int:
    """Interior edges of a triangulated convex surface that fold inwards (a check)."""
    t1, e1, t2, e2, _ = _edges(triangles)
    if not len(t1):
        return 0
    return int(np.sum(_fold(xyz, triangles, centre, t1, e1, t2, e2) > _FOLD))


def convex_surfaces(gmsh: Any, model: Model, prepared: Prepared) -> dict[str, int]:
    """Flip the surface mesh of every sphere piece to convex, in gmsh's model.

    Returns the surfaces visited and the edges flipped.
    """
    owner = _round_surfaces(gmsh, model, prepared)
    if not owner:
        return {"surfaces": 0, "flips": 0}
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    node_tags = np.asarray(node_tags, dtype=np.int64)
    xyz = np.asarray(coords, dtype=np.float64).reshape(-1, 3)
    index = np.empty(int(node_tags.max()) + 1, dtype=np.int64)
    index[node_tags] = np.arange(len(node_tags))
    surfaces, element_tags, triangles, particles = [], [], [], []
    for surface, particle in owner.items():
        types, tags, nodes = gmsh.model.mesh.getElements(2, surface)
        if list(types) != [2] or not len(tags[0]):
            continue  # not a plain triangle mesh (or none): leave it to the volume mesher
        surfaces.append(surface)
        element_tags.append(np.asarray(tags[0], dtype=np.int64))
        triangles.append(index[np.asarray(nodes[0], dtype=np.int64).reshape(-1, 3)])
        particles.append(particle)
    if not surfaces:
        return {"surfaces": 0, "flips": 0}
    counts = np.array([len(t) for t in triangles])
    tri = np.concatenate(triangles)
    # a surface's own copy of each node, so that no edge key is shared between surfaces
    which = np.repeat(np.arange(len(surfaces)), counts)
    local = tri + (which * len(xyz))[:, None]
    unique, inverse = np.unique(local, return_inverse=True)
    local = inverse.reshape(-1, 3)
    local_xyz = xyz[unique % len(xyz)]
    sample = xyz[tri[np.cumsum(counts) - counts, 0]]
    centres = _interior_points(prepared, np.array(particles, dtype=np.int64), sample)
    flipped, flips = flip_to_convex(local_xyz, local, centres[which])
    if flips:
        back = unique[flipped] % len(xyz)
        start = 0
        changed = []
        for surface, tags, count in zip(surfaces, element_tags, counts):
            rows = back[start:start + count]
            if not np.array_equal(rows, tri[start:start + count]):
                changed.append((surface, tags, node_tags[rows]))
            start += count
        replace_elements(gmsh, 2, 2, changed)
    return {"surfaces": len(surfaces), "flips": flips}
