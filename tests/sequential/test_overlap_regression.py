"""A leg must not run into a sphere it starts on (seeded beds that once overlapped).

A rolling leg starts in contact with its supports and often with other spheres
too. The closed-form event search sees a contact where the path enters a
sphere, a root past ``psi = 0``; for a sphere touched at the start that root
is at ``psi = 0``, so a leg heading into it used to pass through it. Two ways
to get there: the perturbation off an apex pointing into a sphere touched at
the side (bimodal 3:1 beds: a small sphere on the apex of a small floor
sphere sits at the equator height of a large floor sphere), and rolls over two
of three supports whose normals are coplanar, which leave with the same
velocity but curve differently (a 5:1 bed).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rvegen.scene import parse_scene
from rvegen.sequential.bed import Bed
from rvegen.sequential.deposition import deposit
from rvegen.verify import certify


def _bimodal(size, ratio, seed, trials):
    return parse_scene({
        "container": {"size": list(size), "periodic": [True, True, False]},
        "population": [{"name": "large", "radius": 1.0, "number_fraction": 0.3},
                       {"name": "small", "radius": 1.0 / ratio, "number_fraction": 0.7}],
        "packing": {"method": "drop", "seed": seed, "trials": trials}})


@pytest.mark.parametrize("size,ratio,seed,trials,pair", [
    # robustness study, scene 3: a roll over two of three coplanar normals
    ((8.0, 7.491469939720414, 3.999), 5.0, 146750, 4, (168, 333)),
    # apex perturbation into a large sphere touched at its equator
    ((8.0, 7.518759916732143, 3.138), 3.0, 34325, 1, (41, 78)),
], ids=["bimodal-5-coplanar-roll", "bimodal-3-apex"])
def test_seeded_bed_that_overlapped_is_certified(size, ratio, seed, trials, pair):
    scene = _bimodal(size, ratio, seed, trials)
    packing, stats = deposit(scene.container, scene.populations, scene.packing)
    certificate = certify(packing, overlap_tolerance=1e-9)
    assert certificate.ok, certificate.summary()
    assert stats.failed_trials == 0
    i, j = pair
    d = packing.center[j] - packing.center[i]
    d[:2] -= packing.box[1, :2] * np.round(d[:2] / packing.box[1, :2])
    gap = np.linalg.norm(d) - packing.radius[i] - packing.radius[j]
    assert gap >= -1e-9 * min(packing.radius[i], packing.radius[j])


def _apex_beside_a_sphere():
    """A sphere on the apex of ``A`` touches ``B`` at ``B``'s equator (all numbers exact)."""
    bed = Bed((12.0, 12.0, 10.0), cell=2.0, r_max=1.5)
    bed.add([6.0, 6.0, 1.5], 1.5)  # B, on the floor
    bed.add([8.0, 6.0, 0.5], 0.5)  # A, on the floor; its apex for r = 0.5 is at z = 1.5
    return bed


@pytest.mark.parametrize("azimuth", [math.pi, 0.8 * math.pi, 1.2 * math.pi, 0.5 * math.pi + 0.01])
def test_apex_perturbation_does_not_roll_into_a_touching_sphere(azimuth):
    bed = _apex_beside_a_sphere()
    drop = bed.drop(8.0, 6.0, 0.5, azimuth=azimuth)  # straight onto the apex of A
    assert drop.ok, drop
    assert drop.perturbations >= 1
    bed.add(drop.center, drop.radius)
    certificate = certify(bed.packing(), overlap_tolerance=1e-9)
    assert certificate.ok, certificate.summary()


def test_apex_perturbation_away_from_the_touching_sphere_is_unchanged():
    bed = _apex_beside_a_sphere()
    drop = bed.drop(8.0, 6.0, 0.5, azimuth=0.0)
    # rolls off A to its equator, away from B, and rests on the floor
    assert drop.status == "floor" and drop.perturbations == 1
    assert drop.center == pytest.approx([9.0, 6.0, 0.5], abs=1e-12)
