"""The stability judgement of a sphere on its supports (paper Fig. 2, generalised)."""

from __future__ import annotations

import numpy as np
import pytest

from rvegen.sequential.contacts import APEX, CREST, FALL, ROLL1, ROLL2, STABLE, decide


def _decide(p, supports):
    pos = np.array(supports, dtype=float).reshape(-1, 3)
    v = np.zeros(3)
    state, a, b = decide(np.array(p, dtype=float), pos, len(pos), v)
    return state, a, b, v


def _triangle(height=1.0):
    """Three unit-radius-ish supports around the origin at z = 0 (120 degrees apart)."""
    ang = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    return np.c_[np.cos(ang), np.sin(ang), np.zeros(3)] * [[1.2, 1.2, 0]] + [0, 0, 0]


def test_no_support_falls():
    assert _decide([0, 0, 1], np.empty((0, 3)))[0] == FALL


def test_below_equator_of_single_support_falls():
    state, *_ = _decide([0, 0, -0.1], [[1.0, 0, 0]])
    assert state == FALL


def test_single_support_rolls_away_from_it():
    state, a, _, v = _decide([0.3, 0, 1.0], [[0, 0, 0]])
    assert state == ROLL1 and a == 0
    assert v[0] > 0 and v[2] < 0
    assert np.dot(v, [0.3, 0, 1.0]) == pytest.approx(0, abs=1e-12)


def test_apex_is_a_degenerate_equilibrium():
    state, a, _, _ = _decide([0, 0, 2.0], [[0, 0, 0]])
    assert state == APEX and a == 0


def test_two_supports_roll_between_them():
    state, a, b, v = _decide([0.0, 0.5, 1.5], [[-1.0, 0, 0], [1.0, 0, 0]])
    assert state == ROLL2 and {a, b} == {0, 1}
    assert v[0] == pytest.approx(0, abs=1e-12) and v[1] > 0 and v[2] < 0


def test_crest_over_two_supports_is_degenerate():
    state, *_ = _decide([0.0, 0.0, 1.5], [[-1.0, 0, 0], [1.0, 0, 0]])
    assert state == CREST


def test_centre_inside_triangle_is_stable():
    supports = _triangle()
    state, *_ = _decide([0.05, -0.02, 1.5], supports)
    assert state == STABLE


@pytest.mark.parametrize("region_point,expected,active", [
    ([1.5, 0.0, 1.5], ROLL1, {0}),        # beyond a vertex (regions 5-7): rolls on that one
    ([-0.9, 0.0, 1.5], ROLL2, {1, 2}),    # beyond an edge (regions 2-4): rolls on those two
])
def test_centre_outside_triangle_rolls(region_point, expected, active):
    state, a, b, v = _decide(region_point, _triangle())
    assert state == expected
    assert {a, b} - {-1} == active
    # the motion penetrates no support
    normals = np.array(region_point) - _triangle()
    assert np.all(normals @ v >= -1e-12)


def test_support_that_would_pull_is_released():
    # sphere hanging below two supports: both would have to pull, it falls
    state, *_ = _decide([0.0, 0.0, -1.0], [[-1.0, 0, 0], [1.0, 0, 0]])
    assert state == FALL
