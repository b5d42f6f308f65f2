"""The cell list of rvegen.neighbours against brute force over every periodic image."""

from __future__ import annotations

import itertools
import math

import numba
import numpy as np
import pytest

from rvegen.neighbours import contact_counts, neighbour_pairs, pair_histogram


def brute_pairs(center, box, periodic, cutoff, radius=None):
    """Every (i <= j, image) within reach, by trying all images a pair can meet through."""
    size = box[1] - box[0]
    n = center.shape[0]
    grow = np.zeros(n) if radius is None else radius
    reach = cutoff + 2 * grow.max(initial=0.0)
    span = [int(math.ceil(reach / size[a])) + 1 if periodic[a] else 0 for a in range(3)]
    wrapped = np.where(periodic, box[0] + np.mod(center - box[0], size), center)
    found = set()
    for shift in itertools.product(*(range(-m, m + 1) for m in span)):
        offset = np.array(shift) * size
        d = wrapped[:, None, :] - wrapped[None, :, :] - offset
        dist = np.linalg.norm(d, axis=2)
        ok = dist <= cutoff + grow[:, None] + grow[None, :]
        for i, j in zip(*np.nonzero(ok), strict=True):
            if i < j or (i == j and shift > (0, 0, 0)):
                found.add((int(i), int(j), tuple(np.round(d[i, j], 9))))
    return found


def as_set(first, second, separation):
    return {(int(i), int(j), tuple(np.round(s, 9)))
            for i, j, s in zip(first, second, separation, strict=True)}


def random_case(rng):
    n = int(rng.integers(1, 40))
    lo = -rng.uniform(0, 2, 3)
    box = np.array([lo, lo + rng.uniform(0.5, 5, 3)])
    periodic = rng.random(3) < 0.6
    center = box[0] + rng.random((n, 3)) * (box[1] - box[0])
    # centres given outside the cell on periodic axes are wrapped
    center += np.where(periodic, rng.integers(-1, 2, (n, 3)) * (box[1] - box[0]), 0.0)
    return center, box, periodic


@pytest.mark.parametrize("seed", range(40))
def test_pairs_match_brute_force_through_every_image(seed):
    rng = np.random.default_rng(seed)
    center, box, periodic = random_case(rng)
    cutoff = float(rng.uniform(0.05, 4.0))  # often longer than half an edge: several images
    first, second, separation = neighbour_pairs(center, box, periodic, cutoff)
    assert np.all(first <= second)
    assert as_set(first, second, separation) == brute_pairs(center, box, periodic, cutoff)
    radius = rng.uniform(0.01, 0.6, center.shape[0])
    gap = float(rng.uniform(0.0, 0.3))
    got = neighbour_pairs(center, box, periodic, gap, radius=radius)
    assert as_set(*got) == brute_pairs(center, box, periodic, gap, radius)


def test_coincident_and_touching_centres_are_pairs():
    box = np.array([[0.0, 0.0, 0.0], [4.0, 4.0, 4.0]])
    center = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [3.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    first, second, separation = neighbour_pairs(center, box, np.array([True, True, False]), 2.0)
    pairs = as_set(first, second, separation)
    assert (0, 1, (0.0, 0.0, 0.0)) in pairs  # coincident
    assert (0, 2, (-2.0, 0.0, 0.0)) in pairs  # exactly at the cutoff
    assert len(pairs) == len(brute_pairs(center, box, np.array([True, True, False]), 2.0))


def test_a_tiny_reach_in_a_huge_box_stays_small():
    box = np.array([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6]])
    center = np.array([[0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [5e5, 5e5, 5e5]])
    first, second, _ = neighbour_pairs(center, box, np.array([True] * 3), 1e-6)
    assert list(zip(first, second, strict=True)) == [(0, 1)]


def brute_histogram(center, box, periodic, key, n_keys, r_max, dr):
    n_bins = int(math.floor(r_max / dr + 1e-9))
    counts = np.zeros((n_keys, n_keys, n_bins), dtype=np.int64)
    for i, j, d in brute_pairs(center, box, periodic, n_bins * dr):
        dist = math.sqrt(sum(x * x for x in d))
        b = int(dist / dr)
        if dist < n_bins * dr and b < n_bins:
            counts[key[i], key[j], b] += 1
            counts[key[j], key[i], b] += 1
    return counts


def counts_from_pairs(center, box, periodic, radius, tolerance):
    """Coordination as both ends of every touching pair of neighbour_pairs."""
    slack = float(radius.max()) * tolerance
    first, second, separation = neighbour_pairs(center, box, periodic, slack, radius=radius)
    gap = np.sqrt(np.einsum("ij,ij->i", separation, separation)) - radius[first] - radius[second]
    touching = gap <= tolerance * np.minimum(radius[first], radius[second])
    n = center.shape[0]
    return (np.bincount(first[touching], minlength=n)
            + np.bincount(second[touching], minlength=n))


@pytest.mark.parametrize("seed", range(30))
def test_contact_counts_are_both_ends_of_the_touching_pairs(seed):
    rng = np.random.default_rng(300 + seed)
    center, box, periodic = random_case(rng)
    radius = rng.uniform(0.05, 0.8, center.shape[0])  # large spheres in small cells: images
    tolerance = float(rng.uniform(0.0, 0.6))
    got = contact_counts(center, box, periodic, radius, tolerance)
    assert np.array_equal(got, counts_from_pairs(center, box, periodic, radius, tolerance))


@pytest.mark.parametrize("width", [4.5, 9.0])
def test_contact_counts_of_a_deposited_bed(width):
    """Real contacts (gaps of 1e-15), a cell narrow enough that spheres touch their own images."""
    from rvegen.scene import parse_scene
    from rvegen.sequential.deposition import deposit

    scene = parse_scene({"container": {"size": [width, width, 8.0], "periodic": [True, True, False]},
                         "population": [{"name": "a", "radius": 1.0, "number_fraction": 0.5},
                                        {"name": "b", "radius": 0.45, "number_fraction": 0.5}],
                         "packing": {"method": "drop", "seed": 3}})
    packing, _ = deposit(scene.container, scene.populations, scene.packing)
    got = contact_counts(packing.center, packing.box, packing.periodic, packing.radius, 1e-6)
    expected = counts_from_pairs(packing.center, packing.box, packing.periodic, packing.radius, 1e-6)
    assert expected.mean() > 3.0
    assert np.array_equal(got, expected)


@pytest.mark.parametrize("seed", range(15))
def test_histogram_matches_brute_force(seed):
    rng = np.random.default_rng(100 + seed)
    center, box, periodic = random_case(rng)
    key = rng.integers(0, 3, center.shape[0])
    r_max, dr = float(rng.uniform(0.3, 3.0)), float(rng.uniform(0.02, 0.2))
    got = pair_histogram(center, box, periodic, key, 3, r_max, dr)
    assert np.array_equal(got, brute_histogram(center, box, periodic, key, 3, r_max, dr))


@pytest.mark.parametrize("spacing, dr", [(0.3, 0.1), (1.0, 0.05), (0.7, 0.07), (2.0, 0.1)])
def test_histogram_of_a_lattice_matches_brute_force_on_the_bin_edges(spacing, dr):
    """Lattice distances (0.3, 0.6, 0.9, ... with dr = 0.1) sit on or next to bin edges, where
    ``sqrt(d2) * (1 / dr)`` and ``sqrt(d2) / dr`` can fall either side of a whole number."""
    steps = np.arange(5, dtype=np.float64) * spacing
    center = np.stack(np.meshgrid(steps, steps, steps, indexing="ij"), axis=-1).reshape(-1, 3)
    center += 0.25 * spacing
    box = np.array([[0.0, 0.0, 0.0], [5 * spacing, 5 * spacing, 5 * spacing]])
    periodic = np.array([True, True, False])
    key = np.arange(center.shape[0]) % 2
    n_bins = int(math.floor(2.5 * spacing / dr + 1e-9))
    got = pair_histogram(center, box, periodic, key, 2, n_bins * dr, dr)
    # the oracle: the same separations (neighbour_pairs rounds them as the histogram
    # does), each binned by one division, as the kernel did before it multiplied
    first, second, separation = neighbour_pairs(center, box, periodic, n_bins * dr)
    d2 = (separation[:, 0] * separation[:, 0] + separation[:, 1] * separation[:, 1]
          + separation[:, 2] * separation[:, 2])
    inside = d2 < (n_bins * dr) ** 2
    bins = (np.sqrt(d2[inside]) / dr).astype(np.int64)
    ok = bins < n_bins
    expected = np.zeros((2, 2, n_bins), dtype=np.int64)
    ka, kb = key[first[inside][ok]], key[second[inside][ok]]
    np.add.at(expected, (ka, kb, bins[ok]), 1)
    np.add.at(expected, (kb, ka, bins[ok]), 1)
    on_edges = np.abs(np.sqrt(d2[inside]) / dr - np.round(np.sqrt(d2[inside]) / dr)) < 1e-9
    assert on_edges.sum() > 100  # the case this test is for
    assert np.array_equal(got, expected)


def test_results_do_not_depend_on_the_thread_count():
    rng = np.random.default_rng(7)
    box = np.array([[0.0, 0.0, 0.0], [30.0, 30.0, 10.0]])
    center = rng.random((3000, 3)) * box[1]
    periodic = np.array([True, True, False])
    key = rng.integers(0, 2, 3000)
    before = numba.get_num_threads()
    results = []
    try:
        for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
            numba.set_num_threads(threads)
            results.append((neighbour_pairs(center, box, periodic, 1.5),
                            pair_histogram(center, box, periodic, key, 2, 5.0, 0.1)))
    finally:
        numba.set_num_threads(before)
    for (pairs, hist) in results[1:]:
        for a, b in zip(pairs, results[0][0], strict=True):
            assert np.array_equal(a, b)
        assert np.array_equal(hist, results[0][1])
