"""The local improvement of flat tetrahedra (rvegen/mesh/improve.py).

Checked independently of the code that improves: a Delaunay tetrahedralisation
of random points (scipy) full of slivers, improved, must still fill its convex
hull exactly once (positive elements, summed volume, every interior face
shared by two elements, the hull's triangles kept), with its worst element no
worse; and in gmsh, the qualities gmsh computes after the improvement are the
ones the improver reports.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay

from rvegen.mesh.improve import Improver, sicn


def _faces(tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    faces = np.sort(np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]],
                                    tets[:, [0, 1, 2]]]), axis=1)
    return np.unique(faces, axis=0, return_counts=True)


def _positive(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    p = points[tets]
    volume = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))
    flip = volume < 0
    tets = tets.copy()
    tets[flip, 0], tets[flip, 1] = tets[flip, 1], tets[flip, 0].copy()
    return tets


def _cloud(seed: int, n: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random points in the unit cube with its corners; their Delaunay elements and the
    triangles of its boundary."""
    rng = np.random.default_rng(seed)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    points = np.vstack([corners, rng.random((n, 3))])
    tets = _positive(points, Delaunay(points).simplices.astype(np.int64))
    faces, counts = _faces(tets)
    return points, tets, faces[counts == 1]


def test_sicn_is_gmsh_minsicn() -> None:
    gmsh = pytest.importorskip("gmsh")
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
        gmsh.model.occ.addSphere(0.5, 0.5, 0.5, 0.3)
        gmsh.model.occ.fragment([(3, 1)], [(3, 2)])
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.2)
        gmsh.option.setNumber("Mesh.Optimize", 0)
        gmsh.model.mesh.generate(3)
        tags, nodes = gmsh.model.mesh.getElementsByType(4)
        node_tags, coords, _ = gmsh.model.mesh.getNodes()
        where = np.zeros((int(node_tags.max()) + 1, 3))
        where[node_tags] = np.reshape(coords, (-1, 3))
        points = where[np.reshape(nodes, (-1, 4))]
        expected = np.array(gmsh.model.mesh.getElementQualities(tags, "minSICN"))
    finally:
        gmsh.finalize()
    assert np.allclose(sicn(points), expected, atol=1e-12)
    assert np.allclose(sicn(points[:, [1, 0, 2, 3]]), -expected, atol=1e-12)  # inverted
    regular = np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0],
                        [0.5, np.sqrt(3) / 6, np.sqrt(2 / 3)]])
    assert sicn(regular) == pytest.approx(1.0)
    flat = regular.copy()
    flat[3, 2] = 0.0
    assert sicn(flat) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_improved_delaunay_mesh_still_fills_its_hull(seed: int) -> None:
    points, tets, hull = _cloud(seed)
    free = np.ones(len(points), dtype=bool)
    free[np.unique(hull)] = False
    before = sicn(points[tets])
    improver = Improver(points, tets, np.zeros(len(tets), np.int64), free, hull)
    improver.run(0.2)
    after_tets = improver.elements_of(0)
    moved = improver.points
    quality = sicn(moved[after_tets])
    # every element positive, the worst no worse, fewer below the floor
    assert quality.min() > 0
    assert quality.min() >= before.min()
    assert np.sum(quality < 0.2) < np.sum(before < 0.2)
    assert sum(improver.stats.values()) > 0
    # the hull filled exactly once: volume, faces shared by two, hull triangles kept
    p = moved[after_tets]
    volume = np.einsum("ij,ij->i", p[:, 1] - p[:, 0],
                       np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])).sum() / 6
    assert volume == pytest.approx(1.0, rel=1e-12)
    faces, counts = _faces(after_tets)
    assert counts.max() == 2
    outer = faces[counts == 1]
    assert np.array_equal(outer, hull)
    # nodes on the hull stay where they were; inserted nodes are inside it
    fixed = ~free
    assert np.array_equal(moved[:len(points)][fixed], points[fixed])
    assert np.all((moved > -1e-12) & (moved < 1 + 1e-12))


def test_a_flat_element_on_a_surface_quad_is_removed() -> None:
    """Four coplanar nodes of a surface (a cyclic quadrilateral of its mesh) as one flat
    element between the surface and the volume above: gmsh's optimisers leave it (SICN 0
    on a sphere of a neck bed of the robustness study); removing its interior diagonal
    takes it away, and the surface's triangles stay."""
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],   # the quadrilateral
                       [0.5, 0.5, 0.7], [0.5, 0.5, -0.7]], float)     # above, below
    below = [(0, 1, 2, 5), (0, 2, 3, 5)]                # the surface has the diagonal 0-2
    flat = [(0, 1, 2, 3)]
    above = [(0, 1, 3, 4), (1, 2, 3, 4)]                # the volume above uses 1-3
    tets = _positive(points, np.array(below + flat + above, dtype=np.int64))
    volume = np.array([1, 1, 2, 2, 2])
    surface = np.array([[0, 1, 2], [0, 2, 3]])          # the interface between the two
    hull = np.array([[0, 1, 5], [1, 2, 5], [2, 3, 5], [3, 0, 5],
                     [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    assert sicn(points[tets]).min() == pytest.approx(0.0, abs=1e-12)
    improver = Improver(points, tets, volume, np.zeros(6, dtype=bool), np.vstack([surface, hull]))
    improver.run(0.1)
    assert improver.stats["edge_removals"] == 1
    upper = improver.elements_of(2)
    assert len(upper) == 2 and sicn(points[upper]).min() > 0.5
    assert np.array_equal(improver.elements_of(1), tets[:2])
    faces, counts = _faces(upper)
    assert {tuple(f) for f in faces[counts == 1]} >= {(0, 1, 2), (0, 2, 3)}


def _volume(points: np.ndarray, tets: np.ndarray) -> float:
    p = points[tets]
    return float(np.einsum("ij,ij->i", p[:, 1] - p[:, 0],
                           np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])).sum() / 6.0)


def test_a_flat_element_on_a_periodic_box_face_goes_and_both_faces_swap_their_diagonal() -> None:
    """HXT's flat element on a box face (seed 9 of the robustness study: SICN 2e-15, four
    nodes of the face x = 0.16, no operation of the improver can take it). It is removed,
    the face takes its other diagonal, and so does the periodic image, whose elements
    are filled again around the new diagonal: both faces keep one triangulation, the
    elements stay positive and fill what they filled."""
    from rvegen.mesh.faceflat import Faces, flat_on_faces, lift

    quad = np.array([[0, 0, 0], [0, 1, 0], [0, 1, 1], [0, 0, 1]], float)  # x y z w at x = 0
    points = np.vstack([quad, [[0.5, 0.5, 0.5]], quad + [1, 0, 0], [[0.45, 0.5, 0.55]]])
    x0, y0, z0, w0, c0, x1, y1, z1, w1, c1 = range(10)
    tets = _positive(points, np.array([(x0, y0, z0, w0),                    # flat, on x = 0
                                       (x0, y0, w0, c0), (y0, z0, w0, c0),  # above it: y-w
                                       (x1, y1, z1, c1), (x1, z1, w1, c1)]))  # image: x-z
    sides = [(x0, y0, c0), (y0, z0, c0), (z0, w0, c0), (w0, x0, c0),
             (x1, y1, c1), (y1, z1, c1), (z1, w1, c1), (w1, x1, c1)]
    face0, face1 = [(x0, y0, z0), (x0, z0, w0)], [(x1, z1, y1), (x1, w1, z1)]
    boundary = np.array(face0 + face1 + sides)
    improver = Improver(points, tets, np.ones(5, dtype=np.int64), np.zeros(10, dtype=bool),
                        boundary)
    before = _volume(points, improver.elements_of(1))
    faces = Faces(points, np.ones(3), {10: np.array(face0), 11: np.array(face1)},
                  {10: (0, 0), 11: (0, 1)}, {10: 11, 11: 10})
    flat = flat_on_faces(improver, np.zeros(3), np.ones(3))
    assert flat == [0]
    report = lift(improver, faces, flat)
    assert report["removed"] == 1 and report["left"] == 0
    live = improver.elements_of(1)
    assert len(live) == 4 and sicn(points[live]).min() > 0.1
    assert _volume(points, live) == pytest.approx(before)
    new0, new1 = ({frozenset(t) for t in report["surfaces"][s].tolist()} for s in (10, 11))
    assert new0 == {frozenset((x0, y0, w0)), frozenset((y0, z0, w0))}
    assert new1 == {frozenset((x1, y1, w1)), frozenset((y1, z1, w1))}  # the same, moved
    for surface, old in ((10, face0), (11, face1)):  # each face keeps its orientation
        normal = [np.cross(points[b] - points[a], points[c] - points[a])[0]
                  for a, b, c in report["surfaces"][surface].tolist()]
        was = np.cross(points[old[0][1]] - points[old[0][0]], points[old[0][2]] - points[old[0][0]])[0]
        assert np.all(np.sign(normal) == np.sign(was))
    # the new triangles are faces of exactly one element each; the old ones of none
    faces_of, counts = _faces(live)
    held = {tuple(f) for f, k in zip(faces_of, counts) if k == 1}
    for tri in report["surfaces"][10].tolist() + report["surfaces"][11].tolist():
        assert tuple(sorted(tri)) in held
    assert tuple(sorted((x0, y0, z0))) not in held and tuple(sorted((x1, y1, z1))) not in held
    kept = {tuple(sorted(t)) for t in improver.boundary.tolist()}
    assert tuple(sorted((x1, y1, w1))) in kept and tuple(sorted((x1, y1, z1))) not in kept
