"""Local improvement of the flat tetrahedra gmsh's optimiser leaves.

gmsh's tetrahedral optimisers (its own, and Relocate3D) leave a few elements
near SICN 0 in meshes of packings: four nodes of one sphere's surface that lie
in a plane (a cyclic quadrilateral of its surface mesh, an element of zero
volume), slivers across the thin matrix between two spheres at a contact or
across a neck's rim. Most can be removed by the operations of Klingner and
Shewchuk ("Aggressive tetrahedral mesh improvement", 16th International
Meshing Roundtable, 2007):

- **edge removal**: the ring of ``m`` elements around an interior edge is
  replaced by ``2 (m - 2)`` elements, two for each triangle of the best
  triangulation of the ring's polygon, found by dynamic programming over the
  polygon's triangulations (``m = 3`` is the 3-2 flip);
- **2-3 flip**: two elements sharing an interior face become three around the
  segment between their far vertices;
- **node insertion**: the elements of a cavity around the bad one (one or two
  rings through interior faces) become one per face of the cavity's boundary,
  joined to a new node placed where the worst of them is best;
- **smoothing**: a node inside a volume moves to where the worst element
  around it is best (a compass search); a node inside a sphere's surface, or
  inside a plane within the box (a neck's disk), slides on it. Frontal-Delaunay
  meshes a sphere's parameter plane the same way on both sides of its seam, so
  the nodes next to the seam come in mirror pairs, and any two pairs lie in a
  plane: a tetrahedron on four of them is flat, and no flip removes it while
  they stay where they are.

An operation is kept only when the worst element it touches gets better, so
the worst element of the mesh never gets worse and the passes end. Nothing on
a curve or a box face moves, and no boundary triangle is removed: the
surfaces keep their triangles, the periodic constraints and the phases stay
as gmsh made them. Elements stay in their volume (an interior edge or face has
every element around it in one volume).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from rvegen.mesh.faceflat import lift_flat_face_elements
from rvegen.mesh.replace import replace_elements

__all__ = ["sicn", "Improver", "improve_gmsh_mesh"]

#: edges of the regular tetrahedron with unit edges, as columns
_REGULAR = np.array([[1.0, 0.5, 0.5],
                     [0.0, np.sqrt(3.0) / 2.0, np.sqrt(3.0) / 6.0],
                     [0.0, 0.0, np.sqrt(2.0 / 3.0)]])
_REGULAR_INV = np.linalg.inv(_REGULAR)
_EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
_FACES = ((1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1))  # opposite vertex 0, 1, 2, 3
#: rings with more elements than this are left alone (the dynamic programme is O(m^3))
_MAX_RING = 10
_NOWHERE = np.zeros(3)
_GAIN = 1e-6
#: the improvement works on the elements below this multiple of the floor: gmsh's meshes
#: differ in their last digits from one processor to another, and an element that stops
#: just under the floor on one (SICN 0.0994 in a test cell of tests/mesh/test_interphase.py
#: on an AMD EPYC, above 0.1 where the test was written) is then raised clear of it
_AIM = 1.05


def sicn(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """gmsh's ``minSICN`` of straight tetrahedra, ``points`` of shape ``(..., 4, 3)``.

    ``S = J W^-1`` maps the regular tetrahedron onto the element; SICN is
    ``3 det S / (|S|_F |adj S|_F)``, the signed inverse condition number, 1 for
    the regular tetrahedron, 0 for a flat one, negative for an inverted one.
    """
    points = np.asarray(points, dtype=np.float64)
    flat = np.ascontiguousarray(points.reshape(-1, 4, 3))
    return _sicn(flat, _REGULAR_INV).reshape(points.shape[:-2])


@njit(cache=True)
def _one(p: NDArray[np.float64], inverse: NDArray[np.float64]) -> float:
    """SICN of the tetrahedron ``p`` (4 x 3)."""
    s = np.empty((3, 3))
    for i in range(3):              # s[i, k] = sum_j (p_j+1 - p_0)[i] inverse[j, k]
        for k in range(3):
            value = 0.0
            for j in range(3):
                value += (p[j + 1, i] - p[0, i]) * inverse[j, k]
            s[i, k] = value
    fro = 0.0
    for i in range(3):
        for k in range(3):
            fro += s[i, k] * s[i, k]
    adj = 0.0
    det = 0.0
    for a in range(3):              # cross products of the columns (b, c) = (a + 1, a + 2)
        b, c = (a + 1) % 3, (a + 2) % 3
        x = s[1, b] * s[2, c] - s[2, b] * s[1, c]
        y = s[2, b] * s[0, c] - s[0, b] * s[2, c]
        z = s[0, b] * s[1, c] - s[1, b] * s[0, c]
        adj += x * x + y * y + z * z
        if a == 0:
            det = s[0, 0] * x + s[1, 0] * y + s[2, 0] * z
    denominator = np.sqrt(fro * adj)
    return 3.0 * det / denominator if denominator > 0.0 else 0.0


@njit(cache=True)
def _sicn(points: NDArray[np.float64], inverse: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.empty(points.shape[0])
    for e in range(points.shape[0]):
        out[e] = _one(points[e], inverse)
    return out


@njit(cache=True)
def _worst(points: NDArray[np.float64], slot: NDArray[np.int64], x: NDArray[np.float64],
           inverse: NDArray[np.float64]) -> float:
    low = np.inf
    for e in range(points.shape[0]):
        points[e, slot[e]] = x
        low = min(low, _one(points[e], inverse))
    return low


@njit(cache=True)
def _climb(points: NDArray[np.float64], slot: NDArray[np.int64], start: NDArray[np.float64],
           step: float, inverse: NDArray[np.float64], centre: NDArray[np.float64],
           radius: float, normal: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Where the worst of ``points`` (vertex ``slot[e]`` of element ``e`` being the moving
    node) is best: a compass search over 26 directions, the step halved until 1e-3 of
    the first, within 4 first steps of the start and 2,000 evaluations. With ``radius > 0``
    each trial point is put back onto the sphere (``centre``, ``radius``), with a nonzero
    ``normal`` onto the plane through ``centre``: a node that slides on its surface."""
    directions = np.empty((26, 3))
    n = 0
    for i in range(-1, 2):
        for j in range(-1, 2):
            for k in range(-1, 2):
                if i or j or k:
                    norm = np.sqrt(i * i + j * j + k * k)
                    directions[n] = (i / norm, j / norm, k / norm)
                    n += 1
    x = start.copy()
    best = _worst(points, slot, x, inverse)
    smallest, reach, budget = 1e-3 * step, 4.0 * step, 2000
    while step > smallest and budget > 0:
        moved = False
        for d in range(26):
            y = x + step * directions[d]
            if radius > 0.0:
                y = centre + radius * (y - centre) / np.sqrt(((y - centre) ** 2).sum())
            elif normal[0] != 0.0 or normal[1] != 0.0 or normal[2] != 0.0:
                y = y - ((y - centre) * normal).sum() * normal
            budget -= 1
            if np.sqrt(((y - start) ** 2).sum()) > reach:
                continue  # inverted elements get better without end as a node runs away
            value = _worst(points, slot, y, inverse)
            if value > best:
                best, x, moved = value, y, True
                break
        if not moved:
            step *= 0.5
    _worst(points, slot, x, inverse)
    return x, best


@dataclass
class Improver:
    """A tetrahedral mesh being improved: nodes, elements, their volumes, what is fixed.

    ``free`` marks the nodes that may move (inside a volume); ``boundary`` holds the
    surface triangles (node indices), whose edges and faces no operation removes.
    """

    points: NDArray[np.float64]
    tets: NDArray[np.int64]
    volume: NDArray[np.int64]
    free: NDArray[np.bool_]
    boundary: NDArray[np.int64]
    #: per node, the row of ``surfaces`` it may slide on (-1: none); ``surfaces`` is (k, 7):
    #: a sphere's centre and radius (then a zero normal), or a plane's point, radius 0 and
    #: unit normal
    slide: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    surfaces: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 7)))
    stats: dict[str, int] = field(default_factory=lambda: Improver.no_operations())

    @staticmethod
    def no_operations() -> dict[str, int]:
        """The count of each operation, all zero."""
        return {"edge_removals": 0, "flips_23": 0, "nodes_inserted": 0, "nodes_smoothed": 0,
                "surface_nodes_slid": 0}

    def __post_init__(self) -> None:
        self.tets = np.array(self.tets, dtype=np.int64).reshape(-1, 4)
        self.volume = np.array(self.volume, dtype=np.int64)
        self.points = np.array(self.points, dtype=np.float64)
        slide = np.full(len(self.points), -1, dtype=np.int64)
        slide[:len(self.slide)] = self.slide
        self.slide = slide
        self.n = len(self.tets)
        self.alive = np.ones(self.n, dtype=bool)
        self.quality = sicn(self.points[self.tets])
        flat = self.tets.ravel()
        order = np.argsort(flat, kind="stable")
        self._start = np.searchsorted(flat[order], np.arange(len(self.points) + 1))
        self._owner = order // 4
        self._extra: dict[int, list[int]] = {}
        self._faces: set[tuple[int, ...]] = set()
        self._edges: set[tuple[int, int]] = set()
        self.moved: set[int] = set()
        self.added: list[tuple[int, int]] = []  # new nodes: (index, volume)
        self._failed: set[int] = set()  # elements no operation improved ...
        self._dirty: set[int] = set()   # ... retried only once one of these nodes changed
        self.touched: set[int] = set()  # volumes whose elements changed

    # ------------------------------------------------------------------ bookkeeping

    def _grow(self, extra: int) -> None:
        if self.n + extra <= len(self.tets):
            return
        size = max(2 * len(self.tets), self.n + extra)
        for name, fill in (("tets", 0), ("volume", 0), ("alive", False), ("quality", 0.0)):
            old = getattr(self, name)
            new = np.full((size,) + old.shape[1:], fill, dtype=old.dtype)
            new[:len(old)] = old
            setattr(self, name, new)

    def incident(self, node: int) -> list[int]:
        """The live elements that hold ``node``."""
        found: list[int] = []
        if node + 1 < len(self._start):
            found = [int(t) for t in self._owner[self._start[node]:self._start[node + 1]]
                     if self.alive[t]]
        return found + [t for t in self._extra.get(node, ()) if self.alive[t]]

    def containing(self, nodes: tuple[int, ...]) -> list[int]:
        """The live elements that hold every one of ``nodes``."""
        around = self.incident(nodes[0])
        if not around or len(nodes) == 1:
            return around
        rows = self.tets[around]
        keep = np.ones(len(around), dtype=bool)
        for node in nodes[1:]:
            keep &= (rows == node).any(axis=1)
        return [t for t, k in zip(around, keep) if k]

    def _neighbourhood(self, node: int) -> set[int]:
        """The nodes joined to ``node`` by an edge (and ``node``)."""
        return set(self.tets[self.incident(node)].ravel().tolist())

    def replace(self, old: list[int], new: list[tuple[int, int, int, int]],
                quality: list[float]) -> None:
        """Elements ``old`` give way to ``new`` (with their qualities), in ``old``'s volume."""
        volume = int(self.volume[old[0]])
        self.alive[old] = False
        self._grow(len(new))
        for tet, q in zip(new, quality):
            t = self.n
            self.tets[t], self.volume[t], self.alive[t], self.quality[t] = tet, volume, True, q
            for node in tet:
                self._extra.setdefault(int(node), []).append(t)
            self.n += 1
        self.touched.add(volume)
        self._dirty.update(int(v) for tet in new for v in tet)

    def remove(self, old: list[int]) -> None:
        """Drop the elements ``old`` and put nothing in their place."""
        self.alive[old] = False
        self.touched.update(int(self.volume[t]) for t in old)
        self._dirty.update(int(v) for t in old for v in self.tets[t])

    def _set_region(self, bad: NDArray[np.int64]) -> None:
        """Load the boundary faces and edges near the bad elements (two rings of nodes)."""
        nodes = set(self.tets[bad].ravel().tolist())
        for _ in range(2):
            nodes |= {int(n) for node in list(nodes) for t in self.incident(node)
                      for n in self.tets[t]}
        keep = np.isin(self.boundary, np.fromiter(nodes, dtype=np.int64)).any(axis=1)
        triangles = np.sort(self.boundary[keep], axis=1)
        self._faces = {tuple(int(v) for v in tri) for tri in triangles}
        self._edges = {(int(a), int(b)) for tri in triangles
                       for a, b in ((tri[0], tri[1]), (tri[0], tri[2]), (tri[1], tri[2]))}

    def _on_boundary(self, nodes: tuple[int, ...]) -> bool:
        key = tuple(sorted(int(n) for n in nodes))
        return key in (self._edges if len(key) == 2 else self._faces)

    def sicn_of(self, *tets: tuple[int, int, int, int]) -> NDArray[np.float64]:
        """gmsh's SICN of the tetrahedra ``tets`` (node quadruples), not yet in the mesh."""
        return sicn(self.points[np.array(tets, dtype=np.int64)])

    def _connected(self, a: int, b: int) -> bool:
        return bool(self.containing((a, b)))

    # ------------------------------------------------------------------ operations

    def link(self, a: int, b: int, around: list[int]) -> dict[int, list[int]]:
        """For the elements ``around`` edge ``ab``: each other vertex and those it shares an
        element with (two for a vertex inside the ring, one at an open ring's ends)."""
        link: dict[int, list[int]] = {}
        for t in around:
            c, d = (int(v) for v in self.tets[t] if v != a and v != b)
            link.setdefault(c, []).append(d)
            link.setdefault(d, []).append(c)
        return link

    def _ring(self, a: int, b: int) -> tuple[list[int], list[int]] | None:
        """The elements around edge ``ab`` and the ring of their other vertices, ordered so
        that ``(a, b, v_i, v_i+1)`` are positive; None when the ring does not close."""
        around = self.containing((a, b))
        if len(around) < 3 or len(around) > _MAX_RING:
            return None
        if len({int(self.volume[t]) for t in around}) != 1:
            return None
        link = self.link(a, b, around)
        if any(len(v) != 2 for v in link.values()):
            return None
        start = next(iter(link))
        ring, previous, current = [start], None, start
        while True:
            first, second = link[current]
            following = first if previous is None or first != previous else second
            if following == start:
                break
            ring.append(following)
            previous, current = current, following
            if len(ring) > len(link):
                return None
        if len(ring) != len(around):
            return None
        # the orientation from the best-shaped element (a flat one has no sign to trust)
        turns = self.sicn_of(*[(a, b, ring[i], ring[(i + 1) % len(ring)]) for i in range(len(ring))])
        if turns[int(np.argmax(np.abs(turns)))] < 0:
            ring.reverse()
        return around, ring

    def _edge_removal(self, a: int, b: int) -> tuple[float, list, list, list] | None:
        """The best edge removal of ``ab``: (its worst quality, old, new, qualities)."""
        found = self._ring(a, b)
        if found is None:
            return None
        around, ring = found
        filled = self.fill_ring(a, b, ring, closed=True)
        return None if filled is None else (filled[0], around, filled[1], filled[2])

    def fill_ring(self, a: int, b: int, ring: list[int], closed: bool
                  ) -> tuple[float, list, list] | None:
        """The best elements to fill the polygon ``ring`` joined to ``a`` and to ``b``.

        Two elements per triangle of the polygon's best triangulation (dynamic
        programming); returns (worst quality, elements, qualities), or None when no
        triangulation is valid. A ``closed`` ring's last vertex is joined to its first
        already; an open one (around a boundary edge) gets that edge as a new one.
        """
        m = len(ring)
        joined = {v: self._neighbourhood(v) for v in ring}
        best: dict[tuple[int, int], float] = {}
        choice: dict[tuple[int, int], int] = {}
        for i in range(m - 1):
            best[i, i + 1] = np.inf
        for span in range(2, m):
            for i in range(0, m - span):
                j = i + span
                top, pick = -np.inf, None
                for k in range(i + 1, j):
                    low = min(best[i, k], best[k, j])
                    if low <= top:
                        continue
                    vi, vk, vj = ring[i], ring[k], ring[j]
                    if any(abs(x - y) > 1 and not (closed and x == 0 and y == m - 1)
                           and ring[y] in joined[ring[x]]
                           for x, y in ((i, k), (k, j), (i, j))):
                        continue
                    qa, qb = self.sicn_of((vi, vj, vk, a), (vi, vk, vj, b))
                    low = min(low, qa, qb)
                    if low > top:
                        top, pick = low, k
                best[i, j] = top
                if pick is not None:
                    choice[i, j] = pick
        if best[0, m - 1] <= 0 or (0, m - 1) not in choice:
            return None
        new: list[tuple[int, int, int, int]] = []
        stack = [(0, m - 1)]
        while stack:
            i, j = stack.pop()
            if j - i < 2:
                continue
            k = choice[i, j]  # set wherever best[i, j] is finite
            vi, vk, vj = ring[i], ring[k], ring[j]
            new += [(vi, vj, vk, a), (vi, vk, vj, b)]
            stack += [(i, k), (k, j)]
        quality = self.sicn_of(*new)
        return float(quality.min()), new, quality.tolist()

    def _flip23(self, t: int, face: tuple[int, ...]) -> tuple[float, list, list, list] | None:
        """Elements ``t`` and its neighbour across ``face`` as three around their apexes."""
        others = [u for u in self.containing(face) if u != t]
        if len(others) != 1 or self.volume[others[0]] != self.volume[t]:
            return None
        u = others[0]
        p = next(int(v) for v in self.tets[t] if v not in face)
        q = next(int(v) for v in self.tets[u] if v not in face)
        if self._connected(p, q):
            return None
        f0, f1, f2 = face
        sides = self.sicn_of((f0, f1, f2, p), (f0, f1, f2, q))  # opposite signs; trust the larger
        if (sides[0] if abs(sides[0]) >= abs(sides[1]) else -sides[1]) < 0:
            f1, f2 = f2, f1
        new = [(f0, f1, q, p), (f1, f2, q, p), (f2, f0, q, p)]
        quality = self.sicn_of(*new)
        if quality.min() <= 0:
            return None
        return float(quality.min()), [t, u], new, quality.tolist()

    def _neighbours(self, cavity: list[int]) -> list[int]:
        """Elements across the interior faces of ``cavity``, in its volume, not in it."""
        volume = self.volume[cavity[0]]
        found: list[int] = []
        for t in cavity:
            tet = self.tets[t]
            for face in _FACES:
                nodes = tuple(int(tet[k]) for k in face)
                if self._on_boundary(nodes):
                    continue
                for u in self.containing(nodes):
                    if u not in cavity and u not in found and self.volume[u] == volume:
                        found.append(u)
        return found

    def _insertion(self, t: int) -> tuple[float, list, NDArray, NDArray] | None:
        """A new node inside a cavity around ``t``: the cavity's elements become one per
        boundary face of the cavity, joined to the node, placed where the worst is best.

        Returns (worst quality, cavity, new elements with -1 for the node, its position).
        """
        best = None
        cavity = [t]
        for _ in range(2):
            cavity = cavity + self._neighbours(cavity)
            if len(cavity) > 40:
                break
            faces: dict[tuple[int, ...], tuple[int, int]] = {}
            inner = []
            for u in cavity:
                for k, face in enumerate(_FACES):
                    key = tuple(sorted(int(self.tets[u][i]) for i in face))
                    if key in faces:
                        del faces[key]
                        inner.append(key)
                    else:
                        faces[key] = (u, k)
            if any(self._on_boundary(key) for key in inner):
                break  # a surface triangle inside the cavity would be lost
            new = np.array([self.tets[u] for u, _ in faces.values()])
            slot = np.array([k for _, k in faces.values()], dtype=np.int64)
            pts = np.ascontiguousarray(self.points[new])
            rows = np.arange(len(new))
            old = float(self.quality[cavity].min())
            corners = self.points[np.unique(new)]
            scale = float(np.linalg.norm(corners - corners.mean(0), axis=1).mean())
            for start in (self.points[self.tets[t]].mean(0), corners.mean(0)):
                x, low = _climb(pts, slot, start, 0.2 * scale, _REGULAR_INV, _NOWHERE, 0.0,
                                _NOWHERE)
                if low > old + _GAIN and (best is None or low > best[0]):
                    tets = new.copy()
                    tets[rows, slot] = -1
                    best = (low, list(cavity), tets, x.copy())
        return best

    def _insert(self, cavity: list[int], tets: NDArray[np.int64], where: NDArray) -> None:
        node = len(self.points)
        self.points = np.vstack([self.points, where])
        self.free = np.append(self.free, True)
        self.slide = np.append(self.slide, -1)
        self.added.append((node, int(self.volume[cavity[0]])))
        tets = np.where(tets < 0, node, tets)
        self.replace(cavity, [(int(w), int(x), int(y), int(z)) for w, x, y, z in tets],
                      sicn(self.points[tets]).tolist())
        self.stats["nodes_inserted"] += 1

    def _smooth(self, node: int) -> bool:
        """Move a free node to where the worst element around it is best."""
        star = self.incident(node)
        tets = self.tets[star].copy()
        where = tets == node
        before = float(self.quality[star].min())
        start = self.points[node].copy()
        edges = np.linalg.norm(self.points[tets[~where]] - start, axis=1)
        pts = np.ascontiguousarray(self.points[tets])
        slot = np.argmax(where, axis=1).astype(np.int64)
        surface = int(self.slide[node])
        centre, radius, normal = ((self.surfaces[surface, :3], float(self.surfaces[surface, 3]),
                                   np.ascontiguousarray(self.surfaces[surface, 4:]))
                                  if surface >= 0 else (_NOWHERE, 0.0, _NOWHERE))
        x, after = _climb(pts, slot, start, 0.2 * float(edges.min()), _REGULAR_INV,
                          np.ascontiguousarray(centre), radius, normal)
        if after <= before + _GAIN:
            return False
        self.points[node] = x
        self.quality[star] = sicn(self.points[tets])
        self._dirty.update(int(v) for v in tets.ravel())
        self.moved.add(node)
        self.stats["surface_nodes_slid" if surface >= 0 else "nodes_smoothed"] += 1
        return True

    def _improve(self, t: int) -> bool:
        tet = [int(v) for v in self.tets[t]]
        options = []
        for i, j in _EDGES:
            a, b = tet[i], tet[j]
            if not self._on_boundary((a, b)):
                found = self._edge_removal(a, b)
                if found is not None:
                    options.append(("edge_removals", found))
        for face in _FACES:
            nodes = tuple(tet[k] for k in face)
            if not self._on_boundary(nodes):
                found = self._flip23(t, nodes)
                if found is not None:
                    options.append(("flips_23", found))
        gain = None
        for kind, (low, old, new, quality) in options:
            if low > float(self.quality[old].min()) + _GAIN and (gain is None or low > gain[1][0]):
                gain = (kind, (low, old, new, quality))
        if gain is None or gain[1][0] < self._floor:
            inserted = self._insertion(t)
            if inserted is not None and (gain is None or inserted[0] > gain[1][0]):
                self._insert(*inserted[1:])
                return True
        if gain is not None:
            kind, (_, old, new, quality) = gain
            self.replace(old, new, quality)
            self.stats[kind] += 1
            return True
        return any([self._smooth(v) for v in tet if self.free[v] or self.slide[v] >= 0])

    def run(self, floor: float, passes: int = 8) -> None:
        """Improve the elements below SICN ``floor`` until none can be, at most ``passes``."""
        self._floor = floor
        for _ in range(passes):
            bad = np.flatnonzero(self.alive[:self.n] & (self.quality[:self.n] < floor))
            if not len(bad):
                return
            self._set_region(bad)
            changed = False
            dirty, self._dirty = self._dirty, set()
            for t in bad[np.argsort(self.quality[bad])]:
                t = int(t)
                if not self.alive[t] or self.quality[t] >= floor:
                    continue
                if t in self._failed and not dirty.intersection(self.tets[t].tolist()):
                    continue
                if self._improve(t):
                    changed = True
                    self._failed.discard(t)
                else:
                    self._failed.add(t)
            if not changed:
                return

    def elements_of(self, volume: int) -> NDArray[np.int64]:
        keep = self.alive[:self.n] & (self.volume[:self.n] == volume)
        return self.tets[:self.n][keep]


def improve_gmsh_mesh(gmsh: Any, floor: float) -> dict[str, Any]:
    """Improve the straight tetrahedra of the current gmsh model below SICN ``floor``.

    Elements of the volumes that change are replaced in gmsh; moved nodes are set
    in place. Returns what was done: the counts of each operation, and the worst
    element and the number below ``floor`` before and after.
    """
    tags, coords, _ = gmsh.model.mesh.getNodes()
    tags = np.asarray(tags, dtype=np.int64)
    index = np.full(int(tags.max(initial=0)) + 1, -1, dtype=np.int64)
    index[tags] = np.arange(len(tags))
    points = np.asarray(coords, dtype=np.float64).reshape(-1, 3)
    free = np.zeros(len(tags), dtype=bool)
    inside = np.asarray(gmsh.model.mesh.getNodes(3, -1)[0], dtype=np.int64)
    free[index[inside]] = True
    tets, volumes = [], []
    for _, volume in gmsh.model.getEntities(3):
        _, nodes = gmsh.model.mesh.getElementsByType(4, volume)
        nodes = index[np.asarray(nodes, dtype=np.int64)].reshape(-1, 4)
        tets.append(nodes)
        volumes.append(np.full(len(nodes), volume, dtype=np.int64))
    if not tets:
        return {}
    quality = sicn(points[np.concatenate(tets)])
    if quality.min(initial=1.0) >= floor:  # nothing to improve: the report of a pass that did nothing
        worst = float(quality.min(initial=1.0))
        return {"floor": floor, "min_before": worst, "below_before": 0,
                **Improver.no_operations(), "min_after": worst, "below_after": 0,
                "flat_on_faces_removed": 0, "flat_on_faces_left": 0}
    _, triangles = gmsh.model.mesh.getElementsByType(2)
    boundary = index[np.asarray(triangles, dtype=np.int64)].reshape(-1, 3)
    used = np.unique(np.concatenate(tets))  # free model points (size fields) have nodes too
    slide, surfaces, surface_of = _sliding_surfaces(gmsh, index, points, points[used].min(axis=0),
                                                    points[used].max(axis=0))
    improver = Improver(points, np.concatenate(tets), np.concatenate(volumes), free, boundary,
                        slide, surfaces)
    before = improver.quality[:improver.n]
    report: dict[str, Any] = {"floor": floor, "min_before": float(before.min(initial=1.0)),
                              "below_before": int(np.sum(before < floor))}
    lifted = lift_flat_face_elements(gmsh, improver, index, points[used].min(axis=0),
                                     points[used].max(axis=0))
    improver.run(floor * _AIM)
    if improver.added:
        first = int(gmsh.model.mesh.getMaxNodeTag()) + 1
        new_tags = np.arange(first, first + len(improver.added), dtype=np.int64)
        tags = np.concatenate([tags, new_tags])
        for (node, volume), tag in zip(improver.added, new_tags):
            gmsh.model.mesh.addNodes(3, volume, [int(tag)], improver.points[node].tolist())
    replace_elements(gmsh, 3, 4, [(volume, None, tags[improver.elements_of(volume)])
                                  for volume in sorted(improver.touched)])
    if lifted["surfaces"]:
        replace_elements(gmsh, 2, 2, [(surface, None, tags[triangles])
                                      for surface, triangles in sorted(lifted["surfaces"].items())])
    for node in sorted(improver.moved - {n for n, _ in improver.added}):
        where = improver.points[node].tolist()
        surface = surface_of[improver.slide[node]] if improver.slide[node] >= 0 else None
        uv = [] if surface is None else list(gmsh.model.getParametrization(2, surface, where))
        gmsh.model.mesh.setNode(int(tags[node]), where, uv)
    after = improver.quality[:improver.n][improver.alive[:improver.n]]
    report.update(improver.stats, min_after=float(after.min(initial=1.0)),
                  below_after=int(np.sum(after < floor)), flat_on_faces_removed=lifted["removed"],
                  flat_on_faces_left=lifted["left"])
    return report


def _sliding_surfaces(gmsh: Any, index: NDArray[np.int64], points: NDArray[np.float64],
                      lo: NDArray[np.float64], hi: NDArray[np.float64]
                      ) -> tuple[NDArray[np.int64], NDArray[np.float64], list[int]]:
    """The surfaces the nodes inside them may slide on (not the nodes on their curves):
    spheres, and planes inside the box (neck disks, cut faces between two bodies).

    A sphere's centre and radius are fitted to its nodes (least squares), a plane's
    point and normal likewise; a surface is kept when every node is within 1e-9 of its
    size of the fit. Planes on the box's faces are not (periodic nodes have partners).
    Returns per node the row of its surface (-1: none), the surfaces (centre, radius,
    normal) and their tags. ``lo`` and ``hi`` are the box's corners.
    """
    slide = np.full(len(points), -1, dtype=np.int64)
    rows: list[list[float]] = []
    tags: list[int] = []
    for _, surface in gmsh.model.getEntities(2):
        kind = gmsh.model.getType(2, surface)
        if kind not in ("Sphere", "Plane"):
            continue
        nodes = index[np.asarray(gmsh.model.mesh.getNodes(2, surface)[0], dtype=np.int64)]
        if len(nodes) < 4:
            continue
        x = points[nodes]
        size = float(np.linalg.norm(x.max(axis=0) - x.min(axis=0)))
        if kind == "Sphere":
            # |x|^2 = 2 c . x + (r^2 - |c|^2): linear in c and the constant
            system = np.c_[2.0 * x, np.ones(len(x))]
            solution = np.linalg.lstsq(system, (x ** 2).sum(1), rcond=None)[0]
            centre = solution[:3]
            radius = float(np.sqrt(max(solution[3] + centre @ centre, 0.0)))
            error = np.abs(np.linalg.norm(x - centre, axis=1) - radius).max()
            row = [*centre.tolist(), radius, 0.0, 0.0, 0.0]
            bad = not radius or error > 1e-9 * radius
        else:
            centre = x.mean(axis=0)
            normal = np.linalg.svd(x - centre)[2][-1]
            error = np.abs((x - centre) @ normal).max()
            # on a box face: a normal along an axis, at that axis's bound (periodic copies
            # sit within rounding of it, which for a small face exceeds 1e-9 of its size)
            axis = int(np.argmax(np.abs(normal)))
            reach = 1e-7 * float(hi[axis] - lo[axis])
            on_box = (abs(abs(normal[axis]) - 1.0) < 1e-9
                      and min(abs(centre[axis] - lo[axis]), abs(centre[axis] - hi[axis])) < reach)
            row = [*centre.tolist(), 0.0, *normal.tolist()]
            bad = on_box or error > 1e-9 * size
        if bad:
            continue
        slide[nodes] = len(rows)
        rows.append(row)
        tags.append(int(surface))
    return slide, np.array(rows, dtype=np.float64).reshape(-1, 7), tags
