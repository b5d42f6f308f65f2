"""A body crossing the box's planes, split once and moved into the box (rvegen/mesh/geometry.py).

A sphere of radius 0.5 centred 0.2 inside a corner of the unit box (periodic in x and y,
closed in z, centred 0.3 above the floor) reaches across x = 0, y = 0 and z = 0. Its four
periodic pieces and what lies above the floor are worked out here from spherical caps
and wedges alone, and both ways of splitting (rectangles on the planes, the cells as
boxes) must give them, in the box.
"""

from __future__ import annotations

import numpy as np
import pytest

from rvegen.mesh.geometry import _image_shifts, _periodic_pieces, _pieces_by_cells

pytest.importorskip("gmsh")

BOX = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
PERIODIC = np.array([True, True, False])
CENTRE = np.array([0.2, 0.2, 0.3])
RADIUS = 0.5


def _expected_volume() -> float:
    """The sphere's volume above the floor z = 0: the whole less the cap below it."""
    depth = RADIUS - CENTRE[2]  # the cap's height
    return 4 / 3 * np.pi * RADIUS**3 - np.pi * depth**2 * (3 * RADIUS - depth) / 3


def _quadrant_volumes(samples: int = 400_000) -> np.ndarray:
    """Monte Carlo check of the four quadrants' volumes above the floor (x < 0.0 or not,
    y < 0.0 or not, in the sphere's own frame shifted by its centre), for a coarse bound."""
    rng = np.random.default_rng(5)
    p = rng.uniform(-RADIUS, RADIUS, size=(samples, 3))
    inside = (np.linalg.norm(p, axis=1) <= RADIUS) & (p[:, 2] + CENTRE[2] >= 0.0)
    x_low = p[:, 0] + CENTRE[0] < 0.0
    y_low = p[:, 1] + CENTRE[1] < 0.0
    cube = (2 * RADIUS) ** 3
    return np.array([np.mean(inside & (x_low == a) & (y_low == b)) * cube
                     for a in (False, True) for b in (False, True)])


@pytest.mark.parametrize("how", ["planes", "cells"])
def test_a_sphere_across_a_corner_and_the_floor_splits_into_the_box(how: str) -> None:
    import gmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("pieces")
        occ = gmsh.model.occ
        ball = occ.addSphere(*CENTRE, RADIUS)
        lo, hi = CENTRE - RADIUS, CENTRE + RADIUS
        if how == "planes":
            pieces = _periodic_pieces(occ, [ball], lo, hi, BOX, PERIODIC)
        else:
            pieces = _pieces_by_cells(occ, [ball], _image_shifts(lo, hi, BOX, PERIODIC), BOX,
                                      PERIODIC)
        occ.synchronize()
        assert len(pieces) == 4 and {which for _, which in pieces} == {0}
        masses = np.array([occ.getMass(3, tag) for tag, _ in pieces])
        assert masses.sum() == pytest.approx(_expected_volume(), rel=1e-6)
        expected = np.sort(_quadrant_volumes())
        assert np.sort(masses) == pytest.approx(expected, abs=3e-3)
        for tag, _ in pieces:  # every piece lies in the box
            centre = np.asarray(occ.getCenterOfMass(3, tag))
            assert np.all(centre > BOX[0]) and np.all(centre < BOX[1])
        # nothing but the pieces is left in the model: no free face, curve or point
        assert len(gmsh.model.getEntities(3)) == 4
        for dim in (0, 1, 2):
            for _, tag in gmsh.model.getEntities(dim):
                assert len(gmsh.model.getAdjacencies(dim, tag)[0]), (dim, tag)
        # the cut faces come in pairs one period apart (x and y), none on z = 1
        planar = [t for _, t in gmsh.model.getEntities(2) if gmsh.model.getType(2, t) == "Plane"]
        centres = np.array([occ.getCenterOfMass(2, t) for t in planar])
        on = {axis: np.sum(np.isclose(centres[:, axis], 0.0, atol=1e-9)) for axis in range(3)}
        on_far = {axis: np.sum(np.isclose(centres[:, axis], 1.0, atol=1e-9)) for axis in range(3)}
        assert on[0] == on_far[0] == 2 and on[1] == on_far[1] == 2
        assert on[2] == 4 and on_far[2] == 0  # the floor disc, in four quarters
    finally:
        gmsh.finalize()
