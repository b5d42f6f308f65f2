"""Contact effects and box cuts, checked against their definitions (no mesher involved)."""

from __future__ import annotations

import numpy as np
import pytest

from rvegen.mesh.effects import analytic_phase_volumes, prepare
from rvegen.mesh.spec import MeshSpec
from rvegen.packing import Packing
from rvegen.shapes import support


def _pair(gap=0.0, radii=(1.0, 1.0)):
    r1, r2 = radii
    centres = np.array([[3.0, 3.0, 3.0], [3.0 + r1 + r2 + gap, 3.0, 3.0]])
    return Packing.spheres(centres, np.array(radii), box=np.array([[0, 0, 0], [10, 10, 10.0]]),
                           periodic=(True, True, False))


def test_gap_opens_every_contact_to_the_stated_gap(small_bed):
    prepared = prepare(small_bed, MeshSpec(contacts="gap", gap=0.04))
    r = prepared.bodies.radius
    c = prepared.bodies.center
    for i, j in prepared.contact_pairs:
        d = c[j] - c[i]
        d[:2] -= 6.0 * np.round(d[:2] / 6.0)
        assert np.linalg.norm(d) - r[i] - r[j] >= 0.04 * min(r[i], r[j]) - 1e-12
    assert np.allclose(r, 0.98)


def test_neck_between_touching_equal_spheres_is_a_disk_of_the_stated_radius():
    prepared = prepare(_pair(), MeshSpec(contacts="neck", neck_radius=0.25, face_tolerance=0))
    (neck,) = prepared.necks
    assert neck.radius == pytest.approx(0.25)
    assert neck.plane == pytest.approx([4.0, 3.0, 3.0])
    assert neck.axis == pytest.approx([1.0, 0.0, 0.0])
    assert prepared.bodies.radius == pytest.approx(np.sqrt(1 + 0.25**2))


def test_neck_between_unequal_spheres_lies_on_the_radical_plane():
    prepared = prepare(_pair(radii=(2.0, 1.0)), MeshSpec(contacts="neck", face_tolerance=0))
    (neck,) = prepared.necks
    r1, r2 = prepared.bodies.radius
    c1, c2 = prepared.bodies.center
    # equal power: both grown spheres meet the plane in the same circle
    assert r1**2 - np.sum((neck.plane - c1) ** 2) == pytest.approx(neck.radius**2)
    assert r2**2 - np.sum((neck.plane - c2) ** 2) == pytest.approx(neck.radius**2)


def test_separated_spheres_get_no_neck():
    assert prepare(_pair(gap=0.5), MeshSpec(contacts="neck")).necks == []


def test_no_effect_changes_nothing(small_bed):
    prepared = prepare(small_bed, MeshSpec(face_tolerance=0.0))
    np.testing.assert_array_equal(prepared.bodies.dims, small_bed.dims)
    np.testing.assert_array_equal(prepared.box, small_bed.box)


def test_cuts_move_away_from_tangent_faces(small_bed):
    spec = MeshSpec(face_tolerance=0.02)
    prepared = prepare(small_bed, spec)
    bodies, box = prepared.bodies, prepared.box
    for axis in range(3):
        e = np.eye(3)[axis]
        for extent in (bodies.center[:, axis] - support(bodies, -e),
                       bodies.center[:, axis] + support(bodies, e)):
            for plane in box[:, axis]:
                d = extent - plane
                if bodies.periodic[axis]:
                    length = box[1, axis] - box[0, axis]
                    d -= length * np.round(d / length)
                assert np.all(np.abs(d) >= 0.02 * bodies.radius - 1e-12)
    # the floor spheres touched z = 0: the floor plane moved below them
    assert box[0, 2] < 0.0 and "zmin_moved_to" in prepared.report["cuts"]


def test_analytic_volumes_add_up(small_bed):
    prepared = prepare(small_bed, MeshSpec(contacts="neck"))
    volumes = analytic_phase_volumes(prepared)
    assert sum(volumes.values()) == pytest.approx(np.prod(prepared.box[1] - prepared.box[0]))
    grown = 4.0 / 3.0 * np.pi * prepared.bodies.radius**3
    assert volumes["1"] < grown.sum()
