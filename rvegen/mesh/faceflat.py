"""Flat elements lying on a box face: removed, with the face's diagonal swapped.

gmsh's HXT mesher leaves, now and then, a tetrahedron whose four nodes are nodes
of one box face: two of its faces are two triangles of the face's mesh (a
quadrilateral split by one diagonal), the other two split the same
quadrilateral by the other diagonal, and its volume is zero (SICN 1e-15; 39 on
seed 9 of the robustness study straight after HXT, one left by gmsh's
optimiser). No operation of :mod:`rvegen.mesh.improve` removes it, since all its
nodes are fixed and its faces are boundary triangles, and a solver cannot
invert its Jacobian.

Such an element is removed and the quadrilateral takes the other diagonal: its
two upper faces become the face's triangles. On a periodic face the face's
image must keep the same triangulation, so the same diagonal is swapped there
as well: the elements around the image's diagonal (an open ring about a boundary
edge) are replaced by the best filling of their ring that holds the new
diagonal (:meth:`Improver.fill_ring`). Where that is not possible (the ring is
not one volume, or no filling is valid) the element is left, and reported.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["lift_flat_face_elements"]

#: elements below this SICN whose nodes all lie in one box face are removed
FLAT = 1e-6


def _face_axis(points: NDArray[np.float64], lo: NDArray, hi: NDArray) -> tuple[int, int] | None:
    """(axis, side) of the box face that holds all of ``points``, if one does."""
    reach = 1e-9 * float(np.max(hi - lo))
    for axis in range(3):
        for side, bound in enumerate((lo[axis], hi[axis])):
            if np.all(np.abs(points[:, axis] - bound) <= reach):
                return axis, side
    return None


class Faces:
    """The box faces' surface triangles (improver node indices) and periodic partners.

    ``triangles`` maps a surface to its triangles, ``side`` to its (axis, 0 | 1) and
    ``partner`` a periodic surface to its image; ``length`` is the box's edges.
    """

    def __init__(self, points: NDArray, length: NDArray,
                 triangles: dict[int, NDArray[np.int64]], side: dict[int, tuple[int, int]],
                 partner: dict[int, int]) -> None:
        self.points, self.length = points, np.asarray(length, dtype=np.float64)
        self.triangles: dict[int, list[tuple[int, int, int]]] = {
            s: [(int(a), int(b), int(c)) for a, b, c in tris] for s, tris in triangles.items()}
        self.side, self.partner = side, partner
        self.where: dict[tuple[int, ...], int] = {
            tuple(sorted(t)): s for s, tris in self.triangles.items() for t in tris}
        self.changed: set[int] = set()
        self.removed: list[tuple[int, int, int]] = []
        self.added: list[tuple[int, int, int]] = []

    @classmethod
    def of_gmsh(cls, gmsh: Any, index: NDArray[np.int64], points: NDArray, lo: NDArray,
                hi: NDArray) -> Faces:
        """The plane surfaces of the current gmsh model that lie in a box face."""
        triangles, side = {}, {}
        for _, surface in gmsh.model.getEntities(2):
            if gmsh.model.getType(2, surface) != "Plane":
                continue
            _, nodes = gmsh.model.mesh.getElementsByType(2, surface)
            tris = index[np.asarray(nodes, dtype=np.int64)].reshape(-1, 3)
            face = _face_axis(points[np.unique(tris)], lo, hi) if len(tris) else None
            if face is not None:
                triangles[surface], side[surface] = tris, face
        partner: dict[int, int] = {}
        for surface in triangles:
            master = int(gmsh.model.mesh.getPeriodicNodes(2, surface)[0])
            if master != surface and master in triangles:
                partner[surface], partner[master] = master, surface
        return cls(points, hi - lo, triangles, side, partner)

    def image(self, surface: int, nodes: tuple[int, ...]) -> list[int] | None:
        """The nodes of the partner of ``surface`` at the images of ``nodes``."""
        from scipy.spatial import cKDTree

        other = self.partner[surface]
        axis, side = self.side[surface]
        shift = np.zeros(3)
        shift[axis] = self.length[axis] if side == 0 else -self.length[axis]
        there = np.unique(np.array(self.triangles[other]))
        distance, row = cKDTree(self.points[there]).query(self.points[list(nodes)] + shift)
        if np.any(distance > 1e-9 * float(self.length.max())):
            return None
        return [int(v) for v in there[row]]

    def quad(self, tet: tuple[int, ...]) -> tuple[int, tuple[int, int, int, int]] | None:
        """The surface and (x, y, z, w) of a flat element whose faces (x, y, z) and
        (x, z, w) are that surface's triangles (xz the diagonal now)."""
        on = [f for f in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3))
              if tuple(sorted(tet[k] for k in f)) in self.where]
        if len(on) != 2:
            return None
        first = {tet[k] for k in on[0]}
        second = {tet[k] for k in on[1]}
        surface = self.where[tuple(sorted(first))]
        if self.where[tuple(sorted(second))] != surface:
            return None
        x, z = sorted(first & second)
        (y,), (w,) = first - {x, z}, second - {x, z}
        return surface, (x, y, z, w)

    def swap(self, surface: int, quad: tuple[int, int, int, int], points: NDArray) -> None:
        """Give ``surface`` the diagonal yw of ``quad`` in place of xz, oriented as before."""
        x, y, z, w = quad
        tris = self.triangles[surface]
        old = [t for t in tris if set(t) in ({x, y, z}, {x, z, w})]
        sign = np.sign(_normal(points, old[0]))
        kept = [t for t in tris if t not in old]
        for new in ((x, y, w), (y, z, w)):
            if np.sign(_normal(points, new)) != sign:
                new = (new[0], new[2], new[1])
            kept.append(new)
        for t in old:
            self.where.pop(tuple(sorted(t)), None)
        for t in kept[-2:]:
            self.where[tuple(sorted(t))] = surface
        self.removed += old
        self.added += kept[-2:]
        self.triangles[surface] = kept
        self.changed.add(surface)


def _normal(points: NDArray, tri: tuple[int, int, int]) -> float:
    """The triangle's normal along the face's axis (the largest component)."""
    a, b, c = points[list(tri)]
    normal = np.cross(b - a, c - a)
    return float(normal[int(np.argmax(np.abs(normal)))])


def _open_ring(improver: Any, a: int, b: int, start: int, end: int
               ) -> tuple[list[int], list[int]] | None:
    """The elements around the boundary edge ``ab`` and their other vertices in order
    from ``start`` to ``end`` (the edge's two boundary triangles' third vertices)."""
    around = improver.containing((a, b))
    if not around or len({int(improver.volume[t]) for t in around}) != 1:
        return None
    link = improver.link(a, b, around)
    if len(link.get(start, ())) != 1 or len(link.get(end, ())) != 1:
        return None
    ring, previous = [start], None
    while ring[-1] != end:
        step = [v for v in link[ring[-1]] if v != previous]
        if len(step) != 1 or len(ring) > len(around):
            return None
        previous = ring[-1]
        ring.append(step[0])
    return (around, ring) if len(ring) == len(around) + 1 else None


def _swap_image(improver: Any, a: int, b: int, start: int, end: int
                ) -> tuple[list[int], list, list] | None:
    """Elements that replace those around the image's diagonal ``ab`` so that the
    quadrilateral takes ``start``-``end`` instead; None when none are valid."""
    found = _open_ring(improver, a, b, start, end)
    if found is None:
        return None
    around, ring = found
    if len(ring) == 2:  # the image holds a flat element on its quadrilateral too: drop it
        return around, [], []
    turns = improver.sicn_of(*[(a, b, ring[i], ring[i + 1]) for i in range(len(ring) - 1)])
    if turns[int(np.argmax(np.abs(turns)))] < 0:
        a, b = b, a
    filled = improver.fill_ring(a, b, ring, closed=False)
    if filled is None:
        return None
    return around, filled[1], filled[2]


def flat_on_faces(improver: Any, lo: NDArray, hi: NDArray) -> list[int]:
    """The live elements below :data:`FLAT` whose four nodes lie in one box face."""
    live = np.flatnonzero(improver.alive[:improver.n] & (improver.quality[:improver.n] < FLAT))
    return [int(t) for t in live
            if _face_axis(improver.points[improver.tets[t]], lo, hi) is not None]


def lift_flat_face_elements(gmsh: Any, improver: Any, index: NDArray[np.int64],
                            lo: NDArray, hi: NDArray) -> dict[str, Any]:
    """Remove the flat elements on the box faces of the current gmsh model (see the
    module) from ``improver``; returns the face surfaces whose triangles changed
    (``surfaces``: surface -> triangles, improver node indices) and the counts."""
    flat = flat_on_faces(improver, lo, hi)
    if not flat:
        return {"removed": 0, "left": 0, "surfaces": {}}
    return lift(improver, Faces.of_gmsh(gmsh, index, improver.points, lo, hi), flat)


def lift(improver: Any, faces: Faces, flat: list[int]) -> dict[str, Any]:
    """Remove the elements ``flat`` (each on a quadrilateral of ``faces``), swapping the
    diagonals of their quadrilaterals and of the periodic images."""
    report: dict[str, Any] = {"removed": 0, "left": 0, "surfaces": {}}
    for t in flat:
        if not improver.alive[t]:
            continue
        tet = tuple(int(v) for v in improver.tets[t])
        found = faces.quad(tet)
        if found is None:
            report["left"] += 1
            continue
        surface, (x, y, z, w) = found
        image = None
        if surface in faces.partner:
            mapped = faces.image(surface, (x, y, z, w))
            swapped = None if mapped is None else _swap_image(improver, mapped[0], mapped[2],
                                                                mapped[1], mapped[3])
            if mapped is None or swapped is None:
                report["left"] += 1
                continue
            image = (faces.partner[surface], (mapped[0], mapped[1], mapped[2], mapped[3]),
                     swapped)
        improver.remove([t])
        faces.swap(surface, (x, y, z, w), improver.points)
        if image is not None:
            other, quad, (old, new, quality) = image
            if new:
                improver.replace(old, new, quality)
            else:
                improver.remove(old)
            faces.swap(other, quad, improver.points)
        report["removed"] += 1
    report["surfaces"] = {s: np.array(faces.triangles[s], dtype=np.int64) for s in faces.changed}
    if faces.removed:
        count = len(improver.points)

        def keys(rows: NDArray) -> NDArray:
            rows = np.sort(np.asarray(rows, dtype=np.int64), axis=1)
            return (rows[:, 0] * count + rows[:, 1]) * count + rows[:, 2]

        keep = ~np.isin(keys(improver.boundary), keys(np.array(faces.removed)))
        improver.boundary = np.concatenate([improver.boundary[keep],
                                            np.array(faces.added, dtype=np.int64)])
    return report
