"""Surface triangles turned to face out of their owner (rvegen/mesh/extract.py)."""

from __future__ import annotations

import itertools

import numpy as np

from rvegen.mesh.extract import orient_outward

#: the six tetrahedra of a cube about its main diagonal (corners numbered x + 2 y + 4 z)
_KUHN = [(0, 1, 3, 7), (0, 1, 5, 7), (0, 2, 3, 7), (0, 2, 6, 7), (0, 4, 5, 7), (0, 4, 6, 7)]


def _grid(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tetrahedra of an n^3 grid of unit cubes; the cubes with x < n / 2 are particle 0."""
    points = np.array(list(itertools.product(range(n + 1), repeat=3)), dtype=float)[:, ::-1]
    number = {tuple(p): k for k, p in enumerate(points.astype(int).tolist())}
    cells, owner = [], []
    for x, y, z in itertools.product(range(n), repeat=3):
        corner = [number[(x + (c & 1), y + (c >> 1 & 1), z + (c >> 2 & 1))] for c in range(8)]
        for tet in _KUHN:
            cells.append([corner[c] for c in tet])
            owner.append(0 if x < n // 2 else -1)
    return points, np.array(cells), np.array(owner)


def _surface(cells: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces on the grid's boundary or between owners, each once, owned by the larger owner."""
    faces: dict[tuple[int, ...], list[int]] = {}
    for e, tet in enumerate(cells.tolist()):
        for face in itertools.combinations(tet, 3):
            faces.setdefault(tuple(sorted(face)), []).append(int(owner[e]))
    rows, owners = [], []
    for face, who in faces.items():
        if len(who) == 1 or who[0] != who[1]:
            rows.append(face)
            owners.append(max(who))
    return np.array(rows), np.array(owners)


def test_every_triangle_faces_away_from_its_owners_tetrahedron() -> None:
    points, cells, owner = _grid(4)
    triangles, tri_owner = _surface(cells, owner)
    rng = np.random.default_rng(3)
    turned = rng.random(len(triangles)) < 0.5
    given = triangles.copy()
    given[turned] = given[turned][:, [0, 2, 1]]
    out = orient_outward(points, cells, owner, given, tri_owner)
    assert sorted(map(sorted, out.tolist())) == sorted(map(sorted, given.tolist()))
    # independently: the owner's tetrahedron on each triangle, found by brute force
    for triangle, who in zip(out, tri_owner):
        mine = [tet for tet, o in zip(cells.tolist(), owner) if o == who
                and set(triangle.tolist()) <= set(tet)]
        assert len(mine) == 1
        fourth = (set(mine[0]) - set(triangle.tolist())).pop()
        p, q, r = points[triangle]
        assert np.cross(q - p, r - p) @ (points[fourth] - p) < 0
    # both orientations were given, so some triangles were turned and some left
    assert 0 < np.sum(np.any(out != given, axis=1)) < len(out)


def test_a_triangle_of_no_owned_tetrahedron_stays_as_given() -> None:
    points, cells, owner = _grid(2)
    triangles, tri_owner = _surface(cells, owner)
    strangers = np.full(len(triangles), 5)  # no tetrahedron belongs to particle 5
    out = orient_outward(points, cells, owner, triangles, strangers)
    assert np.array_equal(out, triangles)


def test_elements_replaced_through_a_file_are_the_ones_given() -> None:
    """rvegen/mesh/replace.py: many entities go through a partial MSH file, a few through
    the API; either way each entity holds exactly the elements given, the rest unchanged."""
    from rvegen.mesh.replace import _BY_FILE, replace_elements
    from rvegen.mesh.session import gmsh_session

    with gmsh_session() as gmsh:
        for k in range(_BY_FILE + 4):
            gmsh.model.occ.addSphere(3.0 * k, 0.0, 0.0, 1.0)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.6)
        gmsh.model.mesh.generate(2)
        surfaces = [s for _, s in gmsh.model.getEntities(2)]

        def triangles(surface: int) -> tuple[np.ndarray, np.ndarray]:
            _, tags, nodes = gmsh.model.mesh.getElements(2, surface)
            return np.asarray(tags[0]), np.asarray(nodes[0]).reshape(-1, 3)

        kept = triangles(surfaces[-1])
        for chosen, numbered in ((surfaces[:-1], True), (surfaces[:2], False),
                                 (surfaces[:-1], False)):
            every = np.concatenate([triangles(s)[0] for s in surfaces])
            gmsh.model.mesh.getElementQualities(every, "gamma")  # the element cache, built
            wanted = {s: triangles(s) for s in chosen}
            blocks = [(s, tags if numbered else None, nodes[:, [0, 2, 1]])
                      for s, (tags, nodes) in wanted.items()]
            replace_elements(gmsh, 2, 2, blocks)
            for s, (tags, nodes) in wanted.items():
                now_tags, now_nodes = triangles(s)
                assert np.array_equal(now_nodes, nodes[:, [0, 2, 1]])
                if numbered:
                    assert np.array_equal(now_tags, tags)
            assert len(set(np.concatenate([triangles(s)[0] for s in surfaces]).tolist())) == \
                sum(len(triangles(s)[0]) for s in surfaces)  # tags stay unique
        assert all(np.array_equal(a, b) for a, b in zip(triangles(surfaces[-1]), kept))
        # every element is found by its tag afterwards (the file reader leaves the caches
        # stale unless they are rebuilt: "Unknown element" on seed 100 of the study)
        every = np.concatenate([triangles(s)[0] for s in surfaces])
        assert len(gmsh.model.mesh.getElementQualities(every, "gamma")) == len(every)
