"""Convex surface meshes on spheres (rvegen/mesh/convex.py): flips, and what they cure."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from rvegen.mesh.convex import _FOLD, flip_to_convex, reflex_edges


def _sphere_hull(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random points on the unit sphere and their convex hull, faces facing outwards."""
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(n, 3))
    xyz /= np.linalg.norm(xyz, axis=1)[:, None]
    faces = ConvexHull(xyz).simplices.copy()
    p, q, r = xyz[faces[:, 0]], xyz[faces[:, 1]], xyz[faces[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(q - p, r - p), p) < 0
    faces[inward] = faces[inward][:, [0, 2, 1]]
    return xyz, faces


def _fold_some(xyz: np.ndarray, faces: np.ndarray, count: int, seed: int) -> np.ndarray:
    """Flip ``count`` disjoint edges of a convex triangulation to their other diagonal."""
    rng = np.random.default_rng(seed)
    faces = faces.copy()
    used: set[int] = set()
    edges = {}
    for t, face in enumerate(faces):
        for k in range(3):
            edges.setdefault(frozenset((face[k], face[(k + 1) % 3])), []).append((t, k))
    done = 0
    for key in rng.permutation(len(edges)):
        (t1, k1), (t2, k2) = list(edges.values())[key]
        if t1 in used or t2 in used:
            continue
        u, v, a = faces[t1, k1], faces[t1, (k1 + 1) % 3], faces[t1, (k1 + 2) % 3]
        b = faces[t2, (k2 + 2) % 3]
        if frozenset((a, b)) in edges:  # the other diagonal is an edge already
            continue
        new = np.array([(u, b, a), (b, v, a)])
        p, q, r = xyz[new[:, 0]], xyz[new[:, 1]], xyz[new[:, 2]]
        if np.any(np.einsum("ij,ij->i", np.cross(q - p, r - p), p) <= 0):
            continue  # a quad not convex seen from outside: its other diagonal folds over
        faces[t1], faces[t2] = (u, b, a), (b, v, a)
        used.update((t1, t2))
        done += 1
        if done == count:
            break
    return faces


def _as_sets(faces: np.ndarray) -> set[frozenset]:
    return {frozenset(f.tolist()) for f in faces}


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_folded_sphere_meshes_flip_back_to_the_hull(seed: int, monkeypatch) -> None:  # noqa: ANN001
    from rvegen.mesh import convex

    xyz, hull = _sphere_hull(400, seed)
    folded = _fold_some(xyz, hull, 60, seed)
    centre = np.zeros((len(hull), 3))
    assert reflex_edges(xyz, folded, centre) > 0
    flipped, flips = flip_to_convex(xyz, folded, centre)
    assert reflex_edges(xyz, flipped, centre) == 0 and flipped.shape == hull.shape
    # the hull of points in general position is unique: without a threshold the flips find it
    monkeypatch.setattr(convex, "_FOLD", 1e-12)
    flipped, flips = flip_to_convex(xyz, folded, centre)
    assert _as_sets(flipped) == _as_sets(hull) and flips >= 60
    # every triangle still faces outwards
    p, q, r = xyz[flipped[:, 0]], xyz[flipped[:, 1]], xyz[flipped[:, 2]]
    assert np.all(np.einsum("ij,ij->i", np.cross(q - p, r - p), p) > 0)


def test_a_fold_shallower_than_the_threshold_is_left() -> None:
    """Four nearly coplanar nodes: neither diagonal is better, and a flip would make a
    particle-side sliver; the fold stays."""
    xyz = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.8, 0.0], [0.5, -0.8, 0.0]])
    xyz[3, 2] = 0.1 * _FOLD  # b lies outside the plane of (u, v, a) by a tenth of the threshold
    faces = np.array([[0, 1, 2], [1, 0, 3]])
    centre = np.tile([0.5, 0.0, -1.0], (2, 1))  # below the plane: b sticks out
    flipped, flips = flip_to_convex(xyz, faces, centre)
    assert flips == 0 and np.array_equal(flipped, faces)
    xyz[3, 2] = 10.0 * _FOLD
    flipped, flips = flip_to_convex(xyz, faces, centre)
    assert flips == 1 and _as_sets(flipped) == {frozenset((0, 3, 2)), frozenset((3, 1, 2))}


def test_a_flip_onto_an_existing_edge_is_refused() -> None:
    """A tetrahedron's surface seen as a mesh: the 'other diagonal' of any edge is an edge
    already there, so no flip is made however the centre lies."""
    xyz = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    faces = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    centre = np.tile([2.0, 2.0, 2.0], (4, 1))  # outside: every edge looks folded
    flipped, flips = flip_to_convex(xyz, faces, centre)
    assert flips == 0 and np.array_equal(flipped, faces)
