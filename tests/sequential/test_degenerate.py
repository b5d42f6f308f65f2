"""Degenerate geometry has defined outcomes, and results stay finite and valid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rvegen.sequential.bed import Bed
from rvegen.verify import certify

SQ3 = math.sqrt(3.0)


def _bed(size=(12.0, 12.0, 20.0), r_max=1.0, cell=2.0):
    return Bed(size, cell=cell, r_max=r_max)


def _keep(bed, drop):
    assert drop.ok, drop
    assert np.all(np.isfinite(drop.center))
    bed.add(drop.center, drop.radius)


def _certified(bed):
    certificate = certify(bed.packing())
    assert certificate.ok, certificate.summary()


@pytest.mark.parametrize("azimuth", [0.0, 0.5 * math.pi, 2.0, 5.5])
def test_drop_over_an_apex_rolls_off_in_the_seeded_direction(azimuth):
    bed = _bed()
    bed.add([6.0, 6.0, 1.0], 1.0)
    drop = bed.drop(6.0, 6.0, 1.0, azimuth=azimuth)
    assert drop.status == "floor" and drop.perturbations == 1
    # rolls from the apex to the equator of its support, then falls to the floor
    expected = [6.0 + 2.0 * math.cos(azimuth), 6.0 + 2.0 * math.sin(azimuth), 1.0]
    assert drop.center == pytest.approx(expected, abs=1e-9)


def test_two_supports_at_equal_heights_crest():
    bed = _bed()
    bed.add([5.0, 6.0, 1.0], 1.0)
    bed.add([7.0, 6.0, 1.0], 1.0)
    drop = bed.drop(6.0, 6.0, 1.0, azimuth=0.0)  # over the crest of both
    assert drop.status == "floor"
    assert drop.center == pytest.approx([6.0, 6.0 + SQ3, 1.0], abs=1e-9)
    other = bed.drop(6.0, 6.0, 1.0, azimuth=math.pi)  # the other way
    assert other.center == pytest.approx([6.0, 6.0 - SQ3, 1.0], abs=1e-9)


def test_three_supports_give_the_tetrahedral_rest():
    bed = _bed()
    centre = np.array([6.0, 6.0])
    for k in range(3):
        angle = 2 * math.pi * k / 3
        bed.add([*(centre + 2 / SQ3 * np.array([math.cos(angle), math.sin(angle)])), 1.0], 1.0)
    drop = bed.drop(6.0, 6.0, 1.0)
    assert drop.status == "rest"
    assert drop.center == pytest.approx([6.0, 6.0, 1.0 + 2.0 * math.sqrt(2.0 / 3.0)], abs=1e-9)
    _keep(bed, drop)
    _certified(bed)


def test_collinear_supports():
    bed = _bed()
    for x in (4.0, 6.0, 8.0):
        bed.add([x, 6.0, 1.0], 1.0)
    for x, azimuth in [(5.0, 0.3), (6.0, 1.0), (7.0, 4.0), (6.0 + 1e-13, 0.0)]:
        drop = bed.drop(x, 6.0, 1.0, azimuth=azimuth)
        _keep(bed, drop)
    _certified(bed)


def test_spheres_at_the_periodic_corners():
    bed = _bed(size=(10.0, 10.0, 20.0))
    bed.add([0.0, 0.0, 1.0], 1.0)
    for x, y in [(9.9, 9.9), (0.1, 9.95), (9.95, 0.1), (10.0 - 1e-12, 1e-12), (5.0, 0.0)]:
        drop = bed.drop(x, y, 1.0, azimuth=1.0)
        _keep(bed, drop)
        assert 0.0 <= drop.center[0] < 10.0 and 0.0 <= drop.center[1] < 10.0
    _certified(bed)


def test_coincident_drop_positions_stack_and_stay_valid():
    bed = _bed(size=(12.0, 12.0, 40.0))
    rng = np.random.default_rng(3)
    for _ in range(60):
        drop = bed.drop(6.0, 6.0, 1.0, azimuth=rng.uniform(0, 2 * math.pi))
        _keep(bed, drop)
    _certified(bed)


@pytest.mark.parametrize("ratio", [2.0, 5.0, 10.0])
def test_extreme_radius_ratios(ratio):
    big = 1.0 * ratio
    size = (4.5 * big, 4.5 * big, 4.0 * big)
    bed = Bed(size, cell=2.0, r_max=big)
    rng = np.random.default_rng(int(ratio))
    bed.add([size[0] / 2, size[1] / 2, big], big)
    for k in range(300):
        r = big if k % 60 == 59 else 1.0
        drop = bed.drop(*rng.uniform(0, size[0], 2), r, azimuth=rng.uniform(0, 6.28))
        if drop.ok and drop.center[2] <= size[2]:
            bed.add(drop.center, r)
    assert bed.n > 50
    assert np.sum(bed.radius[: bed.n] == big) >= 2
    _certified(bed)


def test_small_sphere_into_the_pit_between_large_ones():
    bed = _bed(size=(40.0, 40.0, 30.0), r_max=10.0, cell=2.0)
    for k in range(3):
        angle = 2 * math.pi * k / 3
        bed.add([20 + 20 / SQ3 * math.cos(angle), 20 + 20 / SQ3 * math.sin(angle), 10.0], 10.0)
    drop = bed.drop(20.0, 20.0, 1.0)
    # rests on the three large spheres (or the floor in the hole between them)
    _keep(bed, drop)
    gaps = np.linalg.norm(bed.center[:3] - drop.center, axis=1) - 11.0
    assert np.all(gaps >= -1e-9)
    _certified(bed)
