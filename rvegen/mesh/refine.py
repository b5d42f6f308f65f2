"""Mesh again, finer where the first mesh left elements below the quality floor.

Where the local improvement (``improve.py``) cannot lift an element above
``mesh.quality_floor``, its nodes are held by the surface mesh: a surface triangle
too long for the thin place it spans (a neck's wedge of matrix next to a box face, a
sphere's cap a box edge just grazes, the small spheres of a 5:1 bed at h = r). A
finer surface mesh there does what no move of the volume mesh can. So the places are
collected (:func:`spots_below`), each gets a gmsh ``Ball`` field of half its
element's longest edge (:func:`add_spot_fields`, evaluated inside gmsh), and the
model is meshed again from its surfaces; a second round refines what the first left
(``mesh.refine_rounds``, default 2).
The mesh with the fewest elements below the floor (then the best worst element) is
kept, so refining can only help. Measured on neck beds of the robustness study
(docs/meshing.md, "Refined where the floor was missed").
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["spots_below", "add_spot_fields", "SHRINK", "MOST_SPOTS"]

#: the size inside a spot's ball, as a fraction of its element's longest edge
SHRINK = 0.5
#: more places than this are not a few thin places but the mesh as a whole: no round
MOST_SPOTS = 400


def spots_below(points: NDArray[np.float64], corners: NDArray[np.int64],
                quality: NDArray[np.float64], floor: float, most: int | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centroids and longest edges of the elements below ``floor``, one per place.

    Elements whose centroids lie within one longest edge of a place already taken
    (the fan of flat elements about one short surface edge) are one place, the
    smallest edge kept. With ``most``, the search stops at that many places (more
    than a round takes is the answer already).
    """
    bad = np.flatnonzero(quality < floor)
    if not len(bad):
        return np.zeros((0, 3)), np.zeros(0)
    xyz = points[corners[bad]]  # (n, 4, 3)
    centres = xyz.mean(axis=1)
    pairs = [(i, j) for i in range(4) for j in range(i + 1, 4)]
    edges = np.max([np.linalg.norm(xyz[:, i] - xyz[:, j], axis=1) for i, j in pairs], axis=0)
    kept: list[int] = []
    for k in np.argsort(quality[bad], kind="stable"):  # the worst element of a place first
        near = [m for m in kept if np.linalg.norm(centres[m] - centres[k]) <= edges[m]]
        if near:
            m = near[0]
            edges[m] = min(edges[m], edges[k])
            continue
        kept.append(int(k))
        if most is not None and len(kept) >= most:
            break
    return centres[kept], edges[kept]


def _images(centre: NDArray[np.float64], reach: float, box: NDArray[np.float64],
            periodic: NDArray[np.bool_]) -> list[NDArray[np.float64]]:
    """``centre`` and its periodic images whose balls reach into the box: a surface
    mesh copied from its periodic master takes its sizes from the master side."""
    lo, hi = box
    length = hi - lo
    shifts = [(0.0,) if not periodic[a] else
              tuple(s for s, near in ((0.0, True), (length[a], centre[a] - lo[a] < reach),
                                      (-length[a], hi[a] - centre[a] < reach)) if near)
              for a in range(3)]
    return [centre + np.array(shift) for shift in itertools.product(*shifts)]


def add_spot_fields(gmsh: Any, background: int | None, centres: NDArray[np.float64],
                    edges: NDArray[np.float64], box: NDArray[np.float64],
                    periodic: NDArray[np.bool_], shrink: float = SHRINK) -> tuple[int, float]:
    """A Ball field at every spot (and its periodic images), joined to ``background``.

    Inside a radius of 1.5 edges the size is ``shrink`` x the edge, rising to the
    sizes around over another 1.5 edges. Returns the new background field and the
    smallest size set (for ``Mesh.MeshSizeMin``).
    """
    field = gmsh.model.mesh.field
    balls = []
    for centre, edge in zip(centres, edges):
        for where in _images(centre, 3.0 * edge, np.asarray(box), np.asarray(periodic, bool)):
            ball = field.add("Ball")
            for name, value in (("Radius", 1.5 * edge), ("Thickness", 1.5 * edge),
                                ("XCenter", where[0]), ("YCenter", where[1]),
                                ("ZCenter", where[2]), ("VIn", shrink * edge),
                                ("VOut", 1e22)):
                field.setNumber(ball, name, float(value))
            balls.append(ball)
    joined = field.add("Min")
    field.setNumbers(joined, "FieldsList", balls + ([background] if background else []))
    field.setAsBackgroundMesh(joined)
    return joined, float(shrink * edges.min())
