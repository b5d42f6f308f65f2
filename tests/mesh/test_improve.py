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
