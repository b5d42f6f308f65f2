"""The independent certificate on hand-built sphere arrangements."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rvegen.errors import InputError
from rvegen.packing import TRUNCATED_CONE, Packing
from rvegen.verify import Certificate, certify, certify_spheres

BOX = np.array([[0.0, 0.0, 0.0], [10.0, 10.0, 10.0]])
BED = (True, True, False)
CIRCUMRADIUS = 2 / math.sqrt(3)  # of three touching unit spheres
APEX = 1 + math.sqrt(4 - CIRCUMRADIUS**2)  # height of a unit sphere resting on them


def triangle(x: float, y: float) -> list[list[float]]:
    """Three touching unit spheres on the floor around ``(x, y)``."""
    angles = 2 * math.pi * np.arange(3) / 3
    return [[x + CIRCUMRADIUS * math.cos(t), y + CIRCUMRADIUS * math.sin(t), 1.0]
            for t in angles]


def unit_spheres(center, box=BOX, periodic=BED) -> Packing:
    center = np.asarray(center, dtype=float)
    return Packing.spheres(center, np.ones(len(center)), box, periodic)


def pyramid(x: float = 5.0, y: float = 5.0) -> Packing:
    return unit_spheres(triangle(x, y) + [[x, y, APEX]])


def test_pyramid_on_the_floor_passes() -> None:
    certificate = certify(pyramid())
    assert certificate.ok, certificate.failures
    assert certificate.checks == {"no_overlap": True, "inside": True, "stable": True}
    assert certificate.details["n_on_floor"] == 3
    assert certificate.failures == []


def test_placement_order_matters() -> None:
    packing = pyramid()
    order = [3, 0, 1, 2]  # the apex placed first has nothing earlier to rest on
    reordered = unit_spheres(packing.center[order])
    certificate = certify(reordered)
    assert not certificate.checks["stable"]
    assert certificate.details["unstable_indices"] == [0]


def test_overlapping_pair_is_reported() -> None:
    center = [[2.0, 2.0, 1.0], [5.0, 5.0, 1.0], [6.9, 5.0, 1.0]]
    certificate = certify(unit_spheres(center))
    assert not certificate.ok
    assert certificate.checks["no_overlap"] is False
    assert certificate.checks["stable"] and certificate.checks["inside"]
    assert certificate.details["worst_pair"] == [1, 2]
    assert certificate.details["max_overlap"] == pytest.approx(0.1)
    assert "no_overlap" in certificate.failures[0]


def test_hovering_sphere_is_unstable() -> None:
    certificate = certify(unit_spheres([[2.0, 2.0, 1.0], [6.0, 6.0, 4.0]]))
    assert certificate.checks == {"no_overlap": True, "inside": True, "stable": False}
    assert certificate.details["n_unstable"] == 1
    assert certificate.details["unstable_indices"] == [1]


def test_sphere_on_two_supports_is_unstable() -> None:
    offset = 0.5  # off the vertical plane through the two supports: it would roll
    height = 1 + math.sqrt(4 - 1 - offset**2)
    center = [[4.0, 5.0, 1.0], [6.0, 5.0, 1.0], [5.0, 5.0 + offset, height]]
    certificate = certify(unit_spheres(center))
    assert certificate.checks["no_overlap"]
    assert not certificate.checks["stable"]
    assert certificate.details["unstable_indices"] == [2]


def test_three_supports_around_an_outside_projection_are_unstable() -> None:
    # obtuse support triangle: the point touching all three lies outside it (paper Fig. 1d)
    supports = np.array([[3.5, 5.0, 1.0], [6.5, 5.0, 1.0], [5.0, 6.4, 1.0]])
    y0 = (1.4**2 - 1.5**2) / (2 * 1.4)  # circumcentre (5, 5 + y0), below the edge y = 5
    circumradius = math.hypot(1.5, y0)
    apex = [5.0, 5.0 + y0, 1 + math.sqrt(4 - circumradius**2)]
    packing = unit_spheres(np.vstack([supports, apex]))
    distances = np.linalg.norm(supports - np.array(apex), axis=1)
    np.testing.assert_allclose(distances, 2.0)
    certificate = certify(packing)
    assert certificate.checks["no_overlap"] and not certificate.checks["stable"]
    assert certificate.details["unstable_indices"] == [3]


def resting_centre(supports: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """The higher point at the given distances from three centres (trilateration)."""
    rows = 2 * (supports[1:] - supports[0])
    rhs = (distance[0] ** 2 - distance[1:] ** 2 + np.sum(supports[1:] ** 2, axis=1)
           - np.sum(supports[0] ** 2))
    direction = np.cross(rows[0], rows[1])
    point = np.linalg.lstsq(rows, rhs, rcond=None)[0]  # a point on the line of solutions
    offset = point - supports[0]
    a, b = direction @ direction, 2 * offset @ direction
    c = offset @ offset - distance[0] ** 2
    roots = (-b + np.array([-1, 1]) * math.sqrt(b * b - 4 * a * c)) / (2 * a)
    candidates = point + roots[:, None] * direction
    return candidates[np.argmax(candidates[:, 2])]


def test_three_unequal_supports_pass() -> None:
    radius = np.array([1.0, 0.6, 0.8, 0.5])
    supports = np.array([[4.0, 4.0, 1.0], [5.6, 4.0, 0.6], [4.8, 5.6, 0.8]])
    apex = resting_centre(supports, radius[:3] + radius[3])
    np.testing.assert_allclose(np.linalg.norm(supports - apex, axis=1), radius[:3] + 0.5)
    certificate = certify(Packing.spheres(np.vstack([supports, apex]), radius, BOX, BED))
    assert certificate.ok, certificate.failures
    assert certificate.details["n_on_floor"] == 3
    lifted = np.vstack([supports, apex + [0, 0, 1e-3]])
    assert not certify(Packing.spheres(lifted, radius, BOX, BED)).checks["stable"]


def test_square_pyramid_on_four_supports_passes() -> None:
    base = [[4.0, 4.0, 1.0], [6.0, 4.0, 1.0], [4.0, 6.0, 1.0], [6.0, 6.0, 1.0]]
    certificate = certify(unit_spheres(base + [[5.0, 5.0, 1 + math.sqrt(2)]]))
    assert certificate.ok, certificate.failures
    off_centre = unit_spheres(base[:2] + [[5.0, 4.0 + math.sqrt(1.5), 1 + math.sqrt(1.5)]])
    assert not certify(off_centre).checks["stable"]  # two supports, leaning outwards


def test_own_periodic_image_is_no_support() -> None:
    # a periodic z cell two radii high: the sphere touches its own image above and below
    packing = unit_spheres([[1.0, 1.0, 1.5]], box=np.array([[0, 0, 0], [5, 5, 2.0]]),
                           periodic=(True, True, True))
    certificate = certify(packing)
    assert certificate.checks["no_overlap"]
    assert not certificate.checks["stable"]


def test_centre_outside_the_periodic_cell_fails() -> None:
    for x in (10.0, -1e-6):  # the cell is [0, 10) on periodic x
        packing = pyramid()
        packing.center[3, 0] = x
        packing.center[3, 1] = 0.0  # far from the others: only containment can fail
        certificate = certify(packing, stability=False)
        assert certificate.checks == {"no_overlap": True, "inside": False}
        assert certificate.details["outside_indices"] == [3]


def test_wall_and_top_containment() -> None:
    walled = unit_spheres([[0.5, 5.0, 1.0]], periodic=(False, True, False))
    assert not certify(walled).checks["inside"]
    cut_by_top = unit_spheres([[5.0, 5.0, 9.5]])  # sticks out, centre inside: accepted
    assert certify(cut_by_top, stability=False).ok
    above_top = unit_spheres([[5.0, 5.0, 10.5]])
    assert not certify(above_top, stability=False).checks["inside"]
    assert certify(above_top, stability=False, check_top=False).ok
    sunk = unit_spheres([[5.0, 5.0, 1.0 - 1e-6]])
    assert not certify(sunk).checks["inside"]


def test_overlap_through_the_periodic_corner_is_detected() -> None:
    a = 0.3
    b = 1.9 / math.sqrt(2) - a  # centres 1.9 apart through the corner image
    packing = unit_spheres([[a, a, 1.0], [10.0 - b, 10.0 - b, 1.0]])
    certificate = certify(packing)
    assert not certificate.checks["no_overlap"]
    assert certificate.details["worst_pair"] == [0, 1]
    assert certificate.details["max_overlap"] == pytest.approx(0.1)


def test_pyramid_across_the_periodic_corner_is_stable() -> None:
    packing = pyramid(0.0, 0.0)
    packing.center[:, :2] %= 10.0  # supports wrapped to the far sides of the cell
    assert np.ptp(packing.center[:, 0]) > 5 and np.ptp(packing.center[:, 1]) > 5
    certificate = certify(packing)
    assert certificate.ok, certificate.failures
    unwrapped = unit_spheres(pyramid(0.0, 0.0).center, periodic=(False, False, False))
    assert not certify(unwrapped).checks["inside"]  # supports cross the walls


@pytest.mark.parametrize(("overlap", "passes"), [(0.5e-9, True), (2e-9, False)])
def test_overlap_tolerance_boundary(overlap: float, passes: bool) -> None:
    packing = unit_spheres([[4.0, 5.0, 1.0], [6.0 - overlap, 5.0, 1.0]])
    certificate = certify(packing)
    assert certificate.checks["no_overlap"] is passes
    assert certificate.details["max_overlap"] == pytest.approx(overlap, rel=1e-5)


def test_contact_tolerance_decides_support() -> None:
    packing = pyramid()
    packing.center[3, 2] += 2e-6  # a gap of 2e-6 r: no longer touching its supports
    assert not certify(packing).checks["stable"]
    assert certify(packing, contact_tolerance=3e-6).ok


def test_summary_lists_every_check() -> None:
    certificate = certify(unit_spheres([[2.0, 2.0, 1.0], [6.0, 6.0, 4.0]]))
    lines = certificate.summary().splitlines()
    assert lines[0].startswith("certificate: FAIL")
    assert len(lines) == 4
    assert "stable" in lines[3] and "FAIL" in lines[3] and "[1]" in lines[3]
    assert "no_overlap" in lines[1] and "PASS" in lines[1]


def test_many_spheres_in_a_layered_bed() -> None:
    # triangular layers 2.02 apart, each sphere resting in a hollow on three below
    spacing, n = 2.02, 6
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    layer = np.stack([i * spacing + j * spacing / 2, j * spacing * math.sqrt(3) / 2], -1)
    size = np.array([n * spacing, n * spacing * math.sqrt(3) / 2])
    rise, hollow = math.sqrt(4 - spacing**2 / 3), np.array([spacing / 2, spacing / 12**0.5])
    center = np.vstack([np.column_stack([np.mod(layer.reshape(-1, 2) + k * hollow, size),
                                         np.full(n * n, 1 + k * rise)]) for k in range(5)])
    box = np.array([[0.0, 0.0, 0.0], [size[0], size[1], 1 + 5 * rise]])
    certificate = certify(unit_spheres(center, box))
    assert certificate.ok, certificate.failures
    assert certificate.details["n_on_floor"] == n * n
    center[-1, 2] += 0.01  # lift the last sphere off its three supports
    assert certify(unit_spheres(center, box)).details["unstable_indices"] == [len(center) - 1]


def test_bodies_in_a_periodic_cell_get_the_body_checks_only_spheres_a_bed_check() -> None:
    packing = pyramid()
    packing.kind[2] = TRUNCATED_CONE
    assert packing.periodic.any()
    certificate = certify(packing)  # through the periodic images; no stability for bodies
    assert set(certificate.checks) == {"no_overlap", "inside"}
    with pytest.raises(InputError, match="spheres only"):
        certify(packing, bodies=False)
    assert isinstance(certify_spheres(pyramid()), Certificate)


def test_empty_packing_is_trivially_valid() -> None:
    certificate = certify(unit_spheres(np.zeros((0, 3))))
    assert certificate.ok and certificate.details["n_spheres"] == 0
