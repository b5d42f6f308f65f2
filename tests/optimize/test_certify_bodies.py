"""The support-function certificate of ellipsoid and cone packings (rvegen.verify)."""

import math

import numpy as np
import pytest

from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE, Packing
from rvegen.verify import certify, certify_bodies

BOX = np.array([[0.0, 0.0, 0.0], [20.0, 20.0, 20.0]])


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def bodies(kind, center, dims, rotation=None, box=BOX) -> Packing:
    n = len(kind)
    rotation = np.broadcast_to(np.eye(3), (n, 3, 3)) if rotation is None else rotation
    return Packing(box=box, periodic=np.zeros(3, bool), kind=np.array(kind), center=np.array(center, float),
                   rotation=np.array(rotation, float), dims=np.array(dims, float), phase=np.zeros(n, int))


@pytest.mark.parametrize("shift", [0.0, 1e-4])
def test_touching_spheroids_pass_and_overlapping_ones_fail(shift):
    # semi-axes (5, 3, 3) side by side along y touch at distance 6
    p = bodies([ELLIPSOID, ELLIPSOID], [[10, 7, 10], [10, 13 - shift, 10]], [[5, 3, 3], [5, 3, 3]])
    c = certify_bodies(p)
    assert c.ok == (shift == 0.0)
    if shift:
        assert c.details["worst_pair"] == [0, 1]
        assert c.details["max_overlap"] * c.details["size_scale"] == pytest.approx(shift, rel=0.05)


def test_tilted_ellipsoids_need_a_plane_that_is_not_the_line_of_centres():
    # two long ellipsoids tilted the same way, offset along their common long axis
    axis = rot_y(0.6)
    along = axis @ np.array([1.0, 0, 0])
    across = axis @ np.array([0, 0, 1.0])
    c0 = np.array([10.0, 10, 10])
    p = bodies([ELLIPSOID, ELLIPSOID], [c0, c0 + 2.0 * across + 3.0 * along], [[5, 1, 1], [5, 1, 1]],
               [axis, axis])
    assert certify_bodies(p).ok
    q = bodies([ELLIPSOID, ELLIPSOID], [c0, c0 + 1.9 * across + 3.0 * along], [[5, 1, 1], [5, 1, 1]],
               [axis, axis])
    assert not certify_bodies(q).ok


def test_cones_stacked_base_to_base_touch_without_overlap():
    # flat faces of equal radius: a creased separation the gradient ascent alone can stall on
    flip = np.diag([1.0, -1.0, -1.0])
    p = bodies([TRUNCATED_CONE] * 2, [[10, 10, 8.5], [10, 10, 11.5]], [[1.2, 1.0, 3], [1.2, 1.0, 3]],
               [np.eye(3), flip])
    assert certify_bodies(p).ok
    sunk = bodies([TRUNCATED_CONE] * 2, [[10, 10, 8.5], [10, 10, 11.5 - 1e-3]], [[1.2, 1.0, 3], [1.2, 1.0, 3]],
                  [np.eye(3), flip])
    assert not certify_bodies(sunk).ok


def test_alternating_cones_touch_along_their_slanted_sides():
    flip = np.diag([1.0, -1.0, -1.0])
    p = bodies([TRUNCATED_CONE] * 2, [[10, 10, 10], [12.2, 10, 10]], [[1.2, 1.0, 3], [1.2, 1.0, 3]],
               [np.eye(3), flip])
    assert certify_bodies(p).ok
    closer = bodies([TRUNCATED_CONE] * 2, [[10, 10, 10], [12.19, 10, 10]], [[1.2, 1.0, 3], [1.2, 1.0, 3]],
                    [np.eye(3), flip])
    assert not certify_bodies(closer).ok


@pytest.mark.parametrize("shift, contacts", [(0.0, [1, 1, 0]), (0.1, [0, 0, 0])])
def test_coordination_counts_touching_bodies(shift, contacts):
    from rvegen.analysis import body_coordination

    p = bodies([ELLIPSOID, ELLIPSOID, SPHERE], [[10, 7, 10], [10, 13 + shift, 10], [2, 2, 2]],
               [[5, 3, 3], [5, 3, 3], [1, 1, 1]])
    assert body_coordination(p, 1e-6).tolist() == contacts


def test_containment_uses_the_exact_reach():
    # a spheroid turned by 45 degrees reaches sqrt((25 + 9) / 2) along x and z
    reach = math.sqrt((25 + 9) / 2)
    box = np.array([[0, 0, 0], [2 * reach, 6.0, 2 * reach]])
    p = bodies([ELLIPSOID], [[reach, 3, reach]], [[5, 3, 3]], [rot_y(math.pi / 4)], box=box)
    assert certify_bodies(p).ok
    p.center[0, 0] += 1e-4
    c = certify_bodies(p)
    assert not c.checks["inside"] and c.details["outside_indices"] == [0]


def test_mixed_kinds_and_coincident_bodies():
    p = bodies([SPHERE, ELLIPSOID, TRUNCATED_CONE], [[5, 5, 5], [5, 5, 5], [15, 15, 15]],
               [[1, 1, 1], [2, 1, 1], [1, 0, 2]])
    c = certify_bodies(p)
    assert not c.checks["no_overlap"] and c.details["worst_pair"] == [0, 1]
    assert np.isfinite(c.details["max_overlap"])


def test_non_finite_positions_fail_cleanly():
    p = bodies([SPHERE], [[np.nan, 1, 1]], [[1, 1, 1]])
    c = certify_bodies(p)
    assert not c.ok and "non-finite" in c.failures[0]


def test_dispatch_bed_or_bodies():
    cone = bodies([TRUNCATED_CONE], [[10, 10, 10]], [[1, 1, 2]])
    assert certify(cone).details["n_bodies"] == 1
    spheres = bodies([SPHERE], [[10, 10, 10]], [[1, 1, 1]])
    assert "stable" in certify(spheres).checks  # a bed of spheres keeps its stability check
    spheres.extras["box_volume"] = np.array(8000.0)
    assert "stable" not in certify(spheres).checks  # an optimised packing has none
