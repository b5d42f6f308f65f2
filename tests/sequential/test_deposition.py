"""Seeded sweeps: every placed sphere is certified, runs are reproducible."""

from __future__ import annotations

import numpy as np
import pytest

from rvegen.scene import parse_scene
from rvegen.sequential.deposition import deposit
from rvegen.verify import certify


def _scene(populations, size=(12.0, 12.0, 12.0), **packing):
    raw = {"container": {"size": list(size), "periodic": [True, True, False]},
           "population": populations,
           "packing": {"method": "drop", **packing}}
    return parse_scene(raw)


def _deposit(scene):
    return deposit(scene.container, scene.populations, scene.packing)


MONO = [{"radius": 1.0}]
BIMODAL = [{"name": "large", "radius": 2.0, "number_fraction": 0.4},
           {"name": "small", "radius": 1.0, "number_fraction": 0.6}]
LOGNORMAL = [{"diameter": {"distribution": "lognormal", "d10": 1.2, "d50": 2.0, "d90": 3.0,
                           "min": 0.8, "max": 3.5}}]
NORMAL = [{"radius": {"distribution": "normal", "mean": 1.0, "sigma": 0.15, "min": 0.6,
                      "max": 1.4}}]
RATIO10 = [{"name": "big", "radius": 3.0, "number_fraction": 0.02},
           {"name": "fine", "radius": 0.3, "number_fraction": 0.98}]

SWEEP = [
    ("mono", MONO, {}, (12.0, 12.0, 12.0)),
    ("mono-shaken", MONO, {"trials": 4}, (12.0, 12.0, 12.0)),
    ("bimodal", BIMODAL, {}, (16.0, 16.0, 16.0)),
    ("bimodal-shaken", BIMODAL, {"trials": 3}, (16.0, 16.0, 16.0)),
    ("lognormal", LOGNORMAL, {"trials": 2}, (14.0, 14.0, 10.0)),
    ("normal", NORMAL, {}, (10.0, 10.0, 10.0)),
    ("ratio-10", RATIO10, {}, (13.0, 13.0, 8.0)),
]


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("name,populations,options,size", SWEEP, ids=[s[0] for s in SWEEP])
def test_every_sphere_is_certified(name, populations, options, size, seed):
    packing, stats = _deposit(_scene(populations, size, seed=seed, **options))
    assert packing.n > 30
    assert stats.failed_trials == 0
    certificate = certify(packing)
    assert certificate.ok, certificate.summary()
    assert np.all(np.isfinite(packing.center))
    # rejection rule: centres rest at or below the container height
    assert packing.center[:, 2].max() <= size[2]


def test_same_seed_same_packing_other_seed_other_packing():
    scene = _scene(BIMODAL, (16.0, 16.0, 12.0), seed=11, trials=2)
    first, _ = _deposit(scene)
    again, _ = _deposit(scene)
    np.testing.assert_array_equal(first.center, again.center)
    np.testing.assert_array_equal(first.phase, again.phase)
    other, _ = _deposit(_scene(BIMODAL, (16.0, 16.0, 12.0), seed=12, trials=2))
    assert other.n != first.n or not np.array_equal(other.center, first.center)


def test_max_particles_and_placement_order():
    packing, stats = _deposit(_scene(MONO, seed=4, max_particles=37))
    assert packing.n == 37 and stats.stop_reason == "max_particles"
    # the first sphere has nothing to rest on but the floor
    assert packing.center[0, 2] == pytest.approx(1.0)


def test_shaking_packs_denser_than_single_drops():
    from rvegen.analysis import packing_density

    single = [packing_density(_deposit(_scene(MONO, (14, 14, 20), seed=s))[0]) for s in (1, 2)]
    shaken = [packing_density(_deposit(_scene(MONO, (14, 14, 20), seed=s, trials=4))[0])
              for s in (1, 2)]
    assert np.mean(shaken) > np.mean(single) + 0.005


@pytest.mark.parametrize("step", [0.05, 0.005])
def test_stepped_rolling_overlaps_shrink_with_the_step(step):
    scene = _scene(MONO, (12.0, 12.0, 10.0), seed=5, rolling="step", step_angle=step)
    packing, stats = _deposit(scene)
    assert stats.failed_trials == 0
    certificate = certify(packing, overlap_tolerance=1.0)
    overlap = certificate.details["max_overlap"]
    # a contact is declared at the first increment that overlaps: depth of order R * step
    assert 0.0 <= overlap <= 2.0 * step


def test_counts_drop_exactly_those_spheres():
    populations = [{"name": "large", "radius": 2.0, "count": 12},
                   {"name": "small", "radius": 1.0, "count": 40}]
    packing, stats = _deposit(_scene(populations, (16.0, 16.0, 20.0), seed=8, trials=2))
    assert np.bincount(packing.phase).tolist() == [12, 40]
    assert stats.stop_reason == "counts" and stats.rejected == 0
    assert certify(packing).ok


# Wide and shallow, so that drops are speculated (the cell spans over 48 mean radii).
SPECULATED = [
    ("mono", MONO, {}, (52.0, 50.0, 5.0)),
    ("mono-shaken", MONO, {"trials": 3}, (50.0, 52.0, 4.0)),
    ("bimodal", BIMODAL, {}, (70.0, 70.0, 6.0)),
    ("ratio-10", RATIO10, {"trials": 2}, (20.0, 20.0, 7.0)),
]


@pytest.mark.parametrize("name, populations, options, size", SPECULATED,
                         ids=[case[0] for case in SPECULATED])
def test_speculative_lanes_give_the_sequential_packing_exactly(name, populations, options, size):
    scene = _scene(populations, size=size, seed=11, **options)
    runs = {lanes: deposit(scene.container, scene.populations, scene.packing, lanes=lanes)
            for lanes in (1, 2, 3)}
    reference, stats = runs[1]
    assert stats.lanes == 1 and stats.redone == 0
    for lanes in (2, 3):
        packing, other = runs[lanes]
        assert other.lanes == lanes
        np.testing.assert_array_equal(packing.center, reference.center)
        np.testing.assert_array_equal(packing.radius, reference.radius)
        np.testing.assert_array_equal(packing.phase, reference.phase)
        for key in ("placed", "rejected", "failed_trials", "events", "perturbations",
                    "floor_rests", "stop_reason"):
            assert getattr(other, key) == getattr(stats, key), key
    # the speculation was exercised: some drops had to be redone
    assert runs[2][1].redone > 0


def test_a_narrow_cell_is_not_speculated():
    scene = _scene(MONO, size=(12.0, 12.0, 6.0), seed=2)
    _, stats = deposit(scene.container, scene.populations, scene.packing, lanes=2)
    assert stats.lanes == 1


def test_a_footprint_is_met_across_the_periodic_faces_and_only_within_its_heights():
    from rvegen.sequential.kernel import _meets_footprint, _widen

    params = np.array([2.0, 2.0, 2.0, 20.0, 20.0])
    footprint = np.full((2, 6), np.inf)
    footprint[:, 1::2] = -np.inf
    # a leg's box that crossed x = 20, seen from a drop point at x = 0.3
    _widen(footprint[1], 0.3, 5.0, params, 19.5, 21.5, 4.0, 6.0, 3.0, 5.0)
    np.testing.assert_allclose(footprint[1], [-0.5, 1.5, 4.0, 6.0, 3.0, 5.0])
    assert np.isinf(footprint[0]).all()  # no first fall recorded: meets nothing

    def meets(x, y, z, radius=1.0):
        return _meets_footprint(footprint, np.array([x, y, z]), radius, params)

    assert meets(19.0, 5.0, 4.0)        # its box [18, 20] is [-2, 0] across x = 0
    assert meets(2.4, 6.9, 4.0)         # corner within a radius
    assert not meets(17.0, 5.0, 4.0)    # [-4, -2]: short of -0.5
    assert not meets(0.5, 8.5, 4.0)     # beyond y = 6 by more than a radius
    assert not meets(0.5, 5.0, 6.5)     # above the closed box
    assert not meets(0.5, 5.0, 1.5)     # below it
    # the first fall's column is open upwards
    _widen(footprint[0], 0.3, 5.0, params, -0.7, 1.3, 4.0, 6.0, 2.0, np.inf)
    assert meets(0.5, 5.0, 40.0)
    assert not meets(0.5, 5.0, 0.5)
