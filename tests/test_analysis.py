"""Structure metrics against exact values: lattices, caps, an ideal gas."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rvegen.analysis import (
    analyse,
    bulk_density,
    contacts,
    coordination_histogram,
    coordination_numbers,
    neighbour_pairs,
    packing_density,
    pair_distribution_paper,
    partial_pair_distribution,
    sphere_volume_in_slab,
)
from rvegen.errors import InputError
from rvegen.packing import ELLIPSOID, Packing

PERIODIC = (True, True, True)


def simple_cubic(n: int, periodic=PERIODIC, spacing: float = 1.0) -> Packing:
    """``n^3`` touching spheres of radius ``spacing / 2`` filling ``[0, n spacing]^3``."""
    axis = (np.arange(n) + 0.5) * spacing
    center = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    box = np.array([[0.0] * 3, [n * spacing] * 3])
    return Packing.spheres(center, np.full(len(center), spacing / 2), box, periodic)


def fcc(cells: int, a: float = 1.0) -> Packing:
    """Touching spheres on an FCC lattice of ``cells^3`` conventional cells, periodic."""
    basis = np.array([[0, 0, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [0.5, 0.5, 0]])
    grid = np.stack(np.meshgrid(*[np.arange(cells)] * 3, indexing="ij"), -1).reshape(-1, 3)
    center = ((grid[:, None, :] + basis[None]) * a).reshape(-1, 3) + 0.1 * a
    radius = np.full(len(center), a / (2 * math.sqrt(2)))
    return Packing.spheres(center, radius, np.array([[0.0] * 3, [cells * a] * 3]), PERIODIC)


def sphere_volume(r: float) -> float:
    return 4.0 / 3.0 * math.pi * r**3


def test_slab_holds_whole_sphere_and_hemisphere() -> None:
    assert sphere_volume_in_slab(0.0, 2.0, -5.0, 5.0) == pytest.approx(sphere_volume(2.0))
    assert sphere_volume_in_slab(0.0, 1.0, 0.0, 5.0) == pytest.approx(sphere_volume(1.0) / 2)
    assert sphere_volume_in_slab(0.0, 1.0, 3.0, 5.0) == 0.0


def test_slab_cap_formula_vectorised() -> None:
    h, r = 0.3, 1.5
    cap = math.pi * h**2 * (3 * r - h) / 3
    center_z = np.array([0.0, 10.0, 2 * h - 2 * r])  # a bottom cap, nothing, all but a cap
    got = sphere_volume_in_slab(center_z, np.full(3, r), -10.0, h - r)
    np.testing.assert_allclose(got, [cap, 0.0, sphere_volume(r) - cap])


def test_slab_volumes_add_up() -> None:
    center_z, radius = np.array([0.2, 1.7]), np.array([1.0, 0.6])
    parts = sphere_volume_in_slab(center_z, radius, -1, 0.5) + sphere_volume_in_slab(
        center_z, radius, 0.5, 3)
    np.testing.assert_allclose(parts, sphere_volume_in_slab(center_z, radius, -1, 3))
    with pytest.raises(ValueError):
        sphere_volume_in_slab(center_z, radius, 1.0, 0.0)


def test_simple_cubic_density_is_pi_over_six() -> None:
    assert packing_density(simple_cubic(4)) == pytest.approx(math.pi / 6, rel=1e-12)
    walls = simple_cubic(4, periodic=(True, True, False))
    assert packing_density(walls) == pytest.approx(math.pi / 6, rel=1e-12)


def test_fcc_density() -> None:
    assert packing_density(fcc(3)) == pytest.approx(math.pi / (3 * math.sqrt(2)), rel=1e-12)


def test_density_counts_only_the_part_below_the_top_plane() -> None:
    packing = simple_cubic(4, periodic=(True, True, False))
    packing.box[1, 2] = 3.5  # cuts the top layer through its centres
    expected = (3 * 16 + 16 / 2) * sphere_volume(0.5) / (16 * 3.5)
    assert packing_density(packing) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("margin", [0.5, 1.0])
def test_bulk_density_of_whole_periods(margin: float) -> None:
    density, slab = bulk_density(simple_cubic(5, periodic=(True, True, False)), margin)
    assert slab == (margin, 5 - margin)
    assert density == pytest.approx(math.pi / 6, rel=1e-12)


def test_bulk_density_of_a_slab_through_the_necks() -> None:
    # slab [0.5, 1.0] of a simple cubic stack: upper halves of one layer
    density, _ = bulk_density(simple_cubic(2, periodic=(True, True, False)), 0.5)
    assert density == pytest.approx(math.pi / 6, rel=1e-12)
    density, _ = bulk_density(simple_cubic(3, periodic=(True, True, False)), 1.25)
    assert density == pytest.approx(sphere_volume_in_slab(0.0, 0.5, -0.25, 0.25) / 0.5)


def test_periodic_z_density_counts_spheres_across_the_boundary() -> None:
    packing = simple_cubic(3)
    packing.center[:, 2] -= 0.5  # centres on z = 0 and beyond: wrapped through z
    assert packing_density(packing) == pytest.approx(math.pi / 6, rel=1e-12)
    assert bulk_density(packing, 0.5)[0] == pytest.approx(math.pi / 6, rel=1e-12)


def test_simple_cubic_coordination_is_six() -> None:
    numbers = coordination_numbers(simple_cubic(4))
    assert np.all(numbers == 6)
    assert len(contacts(simple_cubic(4))) == 3 * 64


def test_fcc_coordination_is_twelve() -> None:
    numbers = coordination_numbers(fcc(3))
    assert np.all(numbers == 12)


def test_walled_simple_cubic_histogram() -> None:
    numbers = coordination_numbers(simple_cubic(4, periodic=(False, False, False)))
    # corners 3, edges 4, faces 5, interior 6
    assert coordination_histogram(numbers) == [0, 0, 0, 8, 24, 24, 8]


@pytest.mark.parametrize("n", [1, 2])
def test_tiny_periodic_cell_counts_every_image(n: int) -> None:
    assert np.all(coordination_numbers(simple_cubic(n)) == 6)


def test_contact_across_the_periodic_boundary() -> None:
    center = np.array([[0.5, 3.0, 3.0], [9.5, 3.0, 3.0]])
    box = np.array([[0.0] * 3, [10.0] * 3])
    periodic = Packing.spheres(center, [0.5, 0.5], box, (True, False, False))
    walled = Packing.spheres(center, [0.5, 0.5], box, (False, False, False))
    assert contacts(periodic).tolist() == [[0, 1]]
    assert contacts(walled).shape == (0, 2)


def test_minimum_image_separation_through_a_corner() -> None:
    center = np.array([[0.2, 0.2, 5.0], [9.9, 9.9, 5.0]])
    box = np.array([[0.0] * 3, [10.0] * 3])
    first, second, separation = neighbour_pairs(center, box, np.array([True] * 3), 1.0)
    assert (first.tolist(), second.tolist()) == ([0], [1])
    np.testing.assert_allclose(separation, [[0.3, 0.3, 0.0]], atol=1e-12)


@pytest.mark.parametrize(("gap", "touching"), [(0.5e-6, True), (2e-6, False)])
def test_contact_tolerance_is_relative_to_the_smaller_radius(gap: float, touching: bool) -> None:
    small, large = 0.25, 1.0
    center = np.array([[3.0, 3.0, 3.0], [3.0 + small + large + gap * small, 3.0, 3.0]])
    packing = Packing.spheres(center, [small, large], np.array([[0.0] * 3, [9.0] * 3]))
    assert len(contacts(packing, tolerance=1e-6)) == int(touching)


def test_coordination_histogram_counts() -> None:
    assert coordination_histogram(np.array([0, 2, 2, 3])) == [1, 0, 2, 1]
    assert coordination_histogram(np.array([], dtype=int)) == []


def test_fcc_paper_g_starts_at_the_nearest_neighbour_distance() -> None:
    packing, dr = fcc(4), 0.03  # bin edges clear of the shells at 1/sqrt(2) and 1
    r, g = pair_distribution_paper(packing, 1.05, dr)
    nearest = 1 / math.sqrt(2)
    first = int(np.flatnonzero(g)[0])
    assert r[first] - dr / 2 <= nearest < r[first] + dr / 2
    assert g[first] == pytest.approx(6 / (r[first] * dr))  # 12 neighbours, unordered pairs
    second = int(np.flatnonzero(g)[1])
    assert g[second] == pytest.approx(3 / (r[second] * dr))  # 6 at distance a
    assert np.count_nonzero(g) == 2


def test_pair_distributions_through_many_images_match_a_large_cell() -> None:
    # one sphere in a unit cell: every neighbour is one of its own images
    small, large = simple_cubic(1), simple_cubic(4)
    for function in (pair_distribution_paper, partial_pair_distribution):
        r_small, g_small = function(small, 1.9, 0.03)
        r_large, g_large = function(large, 1.9, 0.03)
        np.testing.assert_allclose(r_small, r_large)
        if isinstance(g_small, dict):
            g_small, g_large = g_small[(0, 0)], g_large[(0, 0)]
        np.testing.assert_allclose(g_small, g_large, rtol=1e-12)
        assert np.count_nonzero(g_small) == 3  # shells at 1, sqrt 2, sqrt 3


def test_fcc_partial_g_peaks_at_the_nearest_neighbour_distance() -> None:
    r, partial = partial_pair_distribution(fcc(4), 1.9, 0.01)
    g = partial[(0, 0)]
    peak = r[int(np.argmax(g))]
    assert abs(peak - 1 / math.sqrt(2)) < 0.01
    lower = r[int(np.argmax(g))] - 0.005
    shell = 4 / 3 * math.pi * ((lower + 0.01) ** 3 - lower**3)
    assert g.max() == pytest.approx(12 / (4.0 * shell))  # 12 neighbours, 4 centres per a^3


def test_partial_g_of_an_ideal_gas_tends_to_one() -> None:
    rng = np.random.default_rng(5)
    box = np.array([[0.0, 0.0, 0.0], [24.0, 24.0, 24.0]])
    center = rng.uniform(box[0], box[1], size=(30000, 3))
    phase = rng.integers(0, 2, size=len(center))
    packing = Packing.spheres(center, np.full(len(center), 0.1), box, (True, True, False),
                              phase=phase)
    r, partial = partial_pair_distribution(packing, 3.0, 0.25)
    assert set(partial) == {(0, 0), (0, 1), (1, 1)}
    far = r > 1.0
    for g in partial.values():
        np.testing.assert_allclose(g[far], 1.0, atol=0.04)
        assert abs(g[far].mean() - 1.0) < 0.01


def test_partial_g_without_reference_particles_is_nan() -> None:
    packing = simple_cubic(3, periodic=(False, False, False))
    _, partial = partial_pair_distribution(packing, 1.6, 0.1)
    assert np.all(np.isnan(partial[(0, 0)]))


def test_analyse_is_json_and_names_populations() -> None:
    packing = fcc(3)
    packing.phase[::2] = 1
    packing.population_names = ["large", "small"]
    metrics = json.loads(json.dumps(analyse(packing, pdf_r_max=1.0, pdf_dr=0.05)))
    assert metrics["n_particles"] == 108
    assert metrics["packing_density"] == pytest.approx(math.pi / (3 * math.sqrt(2)))
    assert metrics["bulk_density"] == pytest.approx(math.pi / (3 * math.sqrt(2)), rel=0.2)
    assert metrics["mean_coordination"] == 12.0
    assert metrics["coordination_histogram"][12] == 108
    assert metrics["coordination_by_population"]["small"]["n"] == 54
    assert metrics["floor_contacts"] == 0
    assert metrics["box"] == [[0.0] * 3, [3.0] * 3]
    pdf = metrics["pair_distribution"]
    assert set(pdf["partial"]) == {"large-large", "large-small", "small-small"}
    assert len(pdf["r"]) == len(pdf["g_paper"]) == 20


def test_analyse_defaults_and_floor_contacts() -> None:
    packing = simple_cubic(6, periodic=(True, True, False))
    metrics = analyse(packing)
    json.dumps(metrics, allow_nan=False)
    assert metrics["floor_contacts"] == 36
    assert metrics["bulk_slab"] == [pytest.approx(2.4), pytest.approx(3.6)]  # 40 % cap
    pdf = metrics["pair_distribution"]
    assert pdf["r_max"] == 3.0 and pdf["dr"] == 0.025  # half the periodic edge, r / 20
    assert metrics["coordination_by_population"]["phase 0"]["mean"] == metrics[
        "mean_coordination"]


def test_sphere_only_functions_reject_other_kinds() -> None:
    packing = simple_cubic(2)
    packing.kind[0] = ELLIPSOID
    for function in (packing_density, contacts, analyse):
        with pytest.raises(InputError, match="sphere"):
            function(packing)
