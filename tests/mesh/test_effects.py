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


@pytest.mark.parametrize("radii", [(1.0, 1.0), (2.0, 0.7)])
def test_a_pair_just_inside_the_growth_gets_a_neck_no_narrower_than_the_least(radii):
    """Spheres 0.998 of the growth apart overlap by a hair once grown: a neck of 0.006 r,
    a matrix wedge of 0.7 degrees that no element fills well. The smaller sphere grows
    until the neck is 0.05 r (checked from the radii and centres themselves), and the
    change is reported."""
    growth = (np.sqrt(1 + 0.1**2) - 1) * sum(radii)
    spec = MeshSpec(contacts="neck", neck_radius=0.1, face_tolerance=0)
    plain = prepare(_pair(gap=0.998 * growth, radii=radii), spec)
    assert plain.report.get("necks_widened")
    r1, r2 = plain.bodies.radius
    distance = float(np.linalg.norm(plain.bodies.center[1] - plain.bodies.center[0]))
    along = (distance**2 + r1**2 - r2**2) / (2 * distance)
    assert np.sqrt(r1**2 - along**2) == pytest.approx(0.05 * min(r1, r2), rel=0.01)
    (neck,) = plain.necks
    assert neck.radius == pytest.approx(np.sqrt(r1**2 - along**2))
    (factor,) = plain.report["necks_widened"].values()
    assert 1.0 < factor < 1.003  # the smaller sphere grew, by a fraction of a percent
    before = np.array(radii) * np.sqrt(1 + 0.1**2)
    changed = np.flatnonzero(~np.isclose(plain.bodies.radius, before, rtol=1e-12, atol=0))
    assert len(changed) == 1 and before[changed[0]] == before.min()  # the smaller one grew
    assert plain.bodies.radius[changed[0]] == pytest.approx(before.min() * factor)
    # a pair that touched gets its full neck and no change
    assert "necks_widened" not in prepare(_pair(radii=radii), spec).report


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


def test_with_gaps_planes_move_to_leave_a_film_of_a_quarter_element_or_a_tenth_radius(small_bed):
    """A film of matrix 0.01 r thick (the floor spheres of a gap bed) fills with flat
    elements: with gaps the floor moves until every sphere clears it by
    max(0.1 r, h / 4); without one, by the tolerance only."""
    for size, film in ((0.2, 0.1 * 0.99), (0.8, 0.2)):  # the shrunk radius is 0.99
        prepared = prepare(small_bed, MeshSpec(contacts="gap", size=size))
        bodies, box = prepared.bodies, prepared.box
        clear = bodies.center[:, 2] - bodies.radius - box[0, 2]
        assert np.min(clear) == pytest.approx(film)
    plain = prepare(small_bed, MeshSpec())
    clear = plain.bodies.center[:, 2] - plain.bodies.radius - plain.box[0, 2]
    assert np.min(clear) == pytest.approx(0.02)


def test_a_periodic_window_moves_until_it_clears_every_sphere_by_a_tenth_of_its_radius():
    """Two spheres clear the x planes by 0.05 r (beyond the 0.02 tolerance, but their film
    of matrix, or cap, makes flat elements): the window moves; spheres that clear every
    plane by 0.1 r leave it where it is."""
    from rvegen.mesh.effects import _GOOD_CLEARANCE

    def window(x):
        packing = Packing.spheres(np.array([[x[0], 2.0, 2.0], [x[1], 6.0, 2.0]]), np.ones(2),
                                  box=np.array([[0.0, 0.0, 0.0], [10.0, 8.0, 4.5]]),
                                  periodic=(True, True, False))
        prepared = prepare(packing, MeshSpec(face_tolerance=0.02))
        lo, hi = prepared.box[:, 0]
        extents = np.r_[packing.center[:, 0] - 1.0, packing.center[:, 0] + 1.0]
        clear = np.abs(extents[:, None] - np.array([lo, hi])[None, :]
                       - 10.0 * np.round((extents[:, None] - np.array([lo, hi])) / 10.0))
        return prepared.report["cuts"]["x_window_offset"], float(clear.min())

    offset, clear = window([1.05, 7.0])
    assert offset > 0.0 and clear >= _GOOD_CLEARANCE - 1e-12
    offset, clear = window([1.5, 6.0])
    assert offset == 0.0 and clear == pytest.approx(0.5)


def test_analytic_volumes_add_up(small_bed):
    prepared = prepare(small_bed, MeshSpec(contacts="neck"))
    volumes = analytic_phase_volumes(prepared)
    assert sum(volumes.values()) == pytest.approx(np.prod(prepared.box[1] - prepared.box[0]))
    grown = 4.0 / 3.0 * np.pi * prepared.bodies.radius**3
    assert volumes["1"] < grown.sum()
