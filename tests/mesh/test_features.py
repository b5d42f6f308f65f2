"""Sizes at the model's small features (rvegen/mesh/features.py).

A sphere that pokes through two faces of a box near their common edge leaves two
cut circles that pass a known distance apart, which is worked out here from the
sphere and the box alone; the features found must be there, that wide, and the
mesh made with their fields must have no flat element there.
"""

from __future__ import annotations

import numpy as np
import pytest

from rvegen.mesh.features import feature_fields, small_features
from rvegen.mesh.improve import sicn

pytest.importorskip("gmsh")

RADIUS = 0.4  # clear of the faces x = 0 and x = 1 by 0.1


def _model(gmsh, centre: float) -> None:
    """The unit cube fragmented with a sphere centred at (0.5, c, c), radius 0.4."""
    gmsh.model.add("near-edge")
    box = gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
    ball = gmsh.model.occ.addSphere(0.5, centre, centre, RADIUS)
    gmsh.model.occ.intersect([(3, ball)], [(3, box)], removeObject=True, removeTool=False)
    gmsh.model.occ.fragment([(3, box)], gmsh.model.occ.getEntities(3)[1:])
    gmsh.model.occ.synchronize()


def _expected(centre: float) -> tuple[float, float, np.ndarray]:
    """Distance of each cut circle (faces y = 1 and z = 1) to the edge y = z = 1, the
    distance between the two circles, and the midpoint of the latter.

    Each circle's point nearest the edge lies in the plane x = 0.5: the one on z = 1
    is ``rho`` from the centre's projection along y, and alike."""
    rho = np.sqrt(RADIUS**2 - (1.0 - centre) ** 2)
    on_top = np.array([0.5, centre + rho, 1.0])
    on_side = np.array([0.5, 1.0, centre + rho])
    return (1.0 - centre - rho, float(np.linalg.norm(on_top - on_side)),
            0.5 * (on_top + on_side))


@pytest.fixture
def gmsh_session():
    import gmsh

    gmsh.initialize()
    gmsh.option.setNumber("General.Terminal", 0)
    try:
        yield gmsh
    finally:
        gmsh.finalize()


@pytest.mark.parametrize("gap", [1e-3, 0.01, 0.04])
def test_the_closest_approach_of_two_cut_circles_is_found(gmsh_session, gap: float) -> None:
    gmsh = gmsh_session
    # the sphere's nearest point to the edge is ``gap / sqrt 2``-ish from it: solve for c
    centre = 1.0 - (RADIUS + gap / np.sqrt(2.0)) / np.sqrt(2.0)
    _model(gmsh, centre)
    to_edge, between, where = _expected(centre)
    centres, widths, _kinds, lenses, counts = small_features(gmsh, 0.2)
    assert counts["close_curves"] >= 3  # each circle to the edge, and to each other
    assert widths.min() == pytest.approx(to_edge, rel=0.02)  # nothing narrower
    # a circle of radius rho parts from a line as s^2 / (2 rho): the lens radius is 2 rho
    rho = np.sqrt(RADIUS**2 - (1.0 - centre) ** 2)
    at_edge = np.abs(widths - to_edge) < 0.02 * to_edge
    assert lenses[at_edge] == pytest.approx(2.0 * rho, rel=0.1)
    as_wide = np.abs(widths - between) < 0.02 * between  # the two circles' approach
    assert np.linalg.norm(centres[as_wide] - where, axis=1).min() < 0.25 * between


def test_a_sphere_clear_of_the_faces_has_no_feature(gmsh_session) -> None:
    gmsh = gmsh_session
    gmsh.model.add("clear")
    box = gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
    ball = gmsh.model.occ.addSphere(0.5, 0.5, 0.5, 0.3)
    gmsh.model.occ.fragment([(3, box)], [(3, ball)])
    gmsh.model.occ.synchronize()
    centres, widths, _kinds, _lenses, counts = small_features(gmsh, 0.2)
    assert len(widths) == 0, (centres, widths, counts)
    fields, finest, report = feature_fields(gmsh, 0.2)
    assert fields == [] and finest == 0.2 and report["refined"] == 0


def _worst_near(gmsh, where: np.ndarray, size: float, fields: list[int], finest: float
                ) -> float:
    field = gmsh.model.mesh.field
    if fields:
        least = field.add("Min")
        field.setNumbers(least, "FieldsList", fields)
        field.setAsBackgroundMesh(least)
        gmsh.option.setNumber("Mesh.MeshSizeMin", finest)
    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.model.mesh.generate(3)
    _tags, nodes = gmsh.model.mesh.getElementsByType(4)
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    xyz = np.zeros((int(node_tags.max()) + 1, 3))
    xyz[node_tags.astype(np.int64)] = coords.reshape(-1, 3)
    tets = xyz[nodes.astype(np.int64).reshape(-1, 4)]
    near = np.linalg.norm(tets.mean(axis=1) - where, axis=1) < 0.1
    assert near.sum() > 0
    return float(sicn(tets[near]).min())


@pytest.mark.parametrize("gap", [0.002, 0.0005])
def test_the_fields_leave_no_flat_element_at_the_feature(gmsh_session, gap: float) -> None:
    gmsh = gmsh_session
    size = 0.2
    centre = 1.0 - (RADIUS + gap / np.sqrt(2.0)) / np.sqrt(2.0)
    _model(gmsh, centre)
    to_edge, _between, where = _expected(centre)
    fields, finest, report = feature_fields(gmsh, size)
    assert fields and report["narrowest"] == pytest.approx(to_edge, rel=0.02)
    assert _worst_near(gmsh, where, size, fields, finest) > 0.1


def test_without_the_fields_that_place_has_a_flat_element(gmsh_session) -> None:
    """The control: the same model and size, no feature fields."""
    gmsh = gmsh_session
    centre = 1.0 - (RADIUS + 0.002 / np.sqrt(2.0)) / np.sqrt(2.0)
    _model(gmsh, centre)
    assert _worst_near(gmsh, _expected(centre)[2], 0.2, [], 0.0) < 0.1


def test_a_feature_by_a_periodic_face_sizes_its_image_too(gmsh_session) -> None:
    """gmsh meshes a periodic face as a copy of its master, so a feature on one side only
    (a short curve where a neck's rim crosses the face: seed 43 of the robustness study,
    SICN 0.050 -> 0.076) must be sized on both: its points are repeated at the images."""
    gmsh = gmsh_session
    gap = 0.002
    centre = 1.0 - (RADIUS + gap / np.sqrt(2.0)) / np.sqrt(2.0)
    _model(gmsh, centre)
    _, _, middle = _expected(centre)
    box = np.array([[0.0] * 3, [1.0] * 3])

    def points(fields: list[int]) -> np.ndarray:
        found = []
        for tag in range(1, max(fields) + 1):
            if gmsh.model.mesh.field.getType(tag) == "Distance":
                for p in gmsh.model.mesh.field.getNumbers(tag, "PointsList"):
                    found.append(gmsh.model.getValue(0, int(p), []))
        return np.array(found)

    alone, _, report = feature_fields(gmsh, 0.2)
    assert report["periodic_copies"] == 0
    assert not np.any(np.linalg.norm(points(alone) - (middle - [0, 1, 0]), axis=1) < 1e-3)
    for tag in alone:
        gmsh.model.mesh.field.remove(tag)
    fields, _, report = feature_fields(gmsh, 0.2, cell=(box, np.array([False, True, True])))
    assert report["periodic_copies"] >= 3
    at = points(fields)
    for shift in ([0, 1, 0], [0, 0, 1], [0, 1, 1]):  # across y = 1, z = 1 and the edge
        assert np.min(np.linalg.norm(at - (middle - np.array(shift)), axis=1)) < 1e-3
