"""Closed-form events on circular paths against brute-force sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rvegen.sequential.circles import (
    circle_point,
    first_entry,
    height_crossing,
    obstacle_coefficients,
    travel,
)


def _circle(center, a, b, rho):
    return np.array([*center, *a, *b, rho], dtype=float)


def _brute_first_entry(circle, obstacle, reach, phi0, s, psi_max, n=200001):
    psi = np.linspace(0.0, psi_max, n)
    point = np.empty(3)
    inside = []
    for value in psi:
        circle_point(circle, phi0 + s * value, point)
        inside.append(np.linalg.norm(point - obstacle) < reach)
    inside = np.array(inside)
    hits = np.nonzero(inside & ~np.roll(inside, 1))[0]
    hits = hits[hits > 0]
    return psi[hits[0]] if hits.size else math.inf


@pytest.mark.parametrize("seed", range(20))
def test_first_entry_matches_sampling(seed):
    rng = np.random.default_rng(seed)
    a = np.array([1.0, 0.0, 0.0])
    b = np.array([0.0, 0.6, 0.8])
    circle = _circle(rng.normal(size=3), a, b, 2.0)
    phi0 = rng.uniform(-np.pi, np.pi)
    s = rng.choice([-1.0, 1.0])
    start = np.empty(3)
    circle_point(circle, phi0, start)
    while True:  # an obstacle not overlapping the start
        obstacle = circle[:3] + rng.normal(size=3) * 2.0
        reach = rng.uniform(0.5, 2.0)
        if np.linalg.norm(start - obstacle) > reach:
            break
    A, B, C = obstacle_coefficients(circle, obstacle)
    exact = first_entry(A, B, C + reach**2, phi0, s, 0.0, np.pi)
    brute = _brute_first_entry(circle, obstacle, reach, phi0, s, np.pi)
    if math.isinf(brute):
        assert math.isinf(exact)
    else:
        assert exact == pytest.approx(brute, abs=2e-5)
        point = np.empty(3)
        circle_point(circle, phi0 + s * exact, point)
        assert np.linalg.norm(point - obstacle) == pytest.approx(reach, rel=1e-12)


def test_travel_wraps_in_direction():
    assert travel(0.1, 0.0, 1.0) == pytest.approx(0.1)
    assert travel(0.1, 0.0, -1.0) == pytest.approx(2 * np.pi - 0.1)
    assert travel(-np.pi / 2, np.pi / 2, -1.0) == pytest.approx(np.pi)


def test_height_crossing_on_vertical_circle():
    circle = _circle([0, 0, 5.0], [1, 0, 0], [0, 0, 1], 2.0)
    psi = height_crossing(circle, 6.0, np.pi / 2, -1.0, 0.0, np.pi)
    assert psi == pytest.approx(np.pi / 2 - np.arcsin(0.5))
    assert math.isinf(height_crossing(circle, 8.0, np.pi / 2, -1.0, 0.0, np.pi))
    assert math.isinf(height_crossing(circle, 6.0, np.pi / 2, -1.0, 0.0, 0.1))


def test_positive_mod_is_pythons_float_remainder_bit_for_bit():
    """The kernel's remainder takes shortcuts near [0, period); every value, sign of zero
    included, must be Python's ``%``."""
    from rvegen.sequential.circles import positive_mod

    rng = np.random.default_rng(11)
    for period in (2.0 * math.pi, 1.0, 37.25, 1e-3):
        tiny = math.ulp(period)
        values = [0.0, -0.0, period, -period, tiny, -tiny, period - tiny, -period + tiny,
                  -1e-300, 1e-300, 3.5 * period, -7.25 * period, 1e6 * period, -1e-17]
        values += list(rng.uniform(-3.0 * period, 3.0 * period, 2000))
        for x in values:
            got, expected = positive_mod(float(x), period), float(x) % period
            assert got == expected and math.copysign(1.0, got) == math.copysign(1.0, expected), x
