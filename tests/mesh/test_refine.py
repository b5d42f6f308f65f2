"""Meshing again, finer where the first mesh left elements below the quality floor."""

from __future__ import annotations

import numpy as np

from rvegen.mesh.mesher import mesh_packing
from rvegen.mesh.refine import _images, spots_below
from rvegen.mesh.spec import MeshSpec
from rvegen.packing import Packing
from rvegen.verify_mesh import certify_mesh

BOX = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])


def _tet(at, size):
    return np.array(at) + size * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])


def test_flat_elements_of_one_place_are_one_spot_and_good_ones_none():
    points = np.vstack([_tet([0.2, 0.2, 0.2], 0.1), _tet([0.21, 0.2, 0.2], 0.1),
                        _tet([0.7, 0.7, 0.7], 0.05), _tet([0.5, 0.1, 0.9], 0.1)])
    corners = np.arange(16).reshape(4, 4)
    quality = np.array([0.05, 0.02, 0.08, 0.6])
    centres, edges = spots_below(points, corners, quality, 0.1)
    assert len(centres) == 2  # the first two are one place, the fourth is good
    assert np.allclose(centres[0], points[4:8].mean(axis=0))  # the worst element stands for it
    assert np.allclose(sorted(edges), [0.05 * np.sqrt(2), 0.1 * np.sqrt(2)])
    none = spots_below(points, corners, quality, 0.01)
    assert none[0].shape == (0, 3) and none[1].shape == (0,)


def test_a_spot_near_periodic_faces_has_its_images_and_none_across_a_closed_face():
    centre = np.array([0.02, 0.5, 0.01])
    both = _images(centre, 0.05, BOX, np.array([True, True, True]))
    assert {tuple(np.round(c, 6)) for c in both} == {(0.02, 0.5, 0.01), (1.02, 0.5, 0.01),
                                                      (0.02, 0.5, 1.01), (1.02, 0.5, 1.01)}
    assert len(_images(centre, 0.05, BOX, np.array([True, True, False]))) == 2
    assert len(_images(np.array([0.5, 0.5, 0.5]), 0.05, BOX, np.array([True] * 3))) == 1


def _cell() -> Packing:
    return Packing.spheres(np.array([[0.5, 0.5, 0.5], [0.13, 0.8, 0.3]]), np.array([0.3, 0.12]),
                           box=BOX, periodic=(True, True, True))


def _certified(result) -> None:
    report = result.report
    certificate = certify_mesh(result.extracted.volume_mesh(), np.array(report["box"]),
                               np.array(report["periodic"]), report["expected_phase_volumes"],
                               report["volume_tolerance"])
    assert certificate.ok, certificate.failures


def test_a_neck_bed_whose_first_mesh_misses_the_floor_meets_it_meshed_again():
    """80 spheres of radii 1 and 0.4 with necks at h = r: the first mesh leaves elements
    below 0.1 at the small spheres' floor discs (4 here, SICN 0.05), which no local
    operation lifts; meshed again finer there, none is left."""
    from rvegen.scene import parse_scene
    from rvegen.sequential.deposition import deposit

    scene = parse_scene({"container": {"size": [6.0, 6.0, 4.0]},
                         "population": [{"name": "big", "radius": 1.0, "number_fraction": 0.5},
                                        {"name": "small", "radius": 0.4,
                                         "number_fraction": 0.5}],
                         "packing": {"seed": 5}})
    packing, _ = deposit(scene.container, scene.populations, scene.packing)
    result = mesh_packing(packing, MeshSpec(contacts="neck", relative_size=1.0,
                                            formats=("vtu",)))
    refined = result.report["refinement"]
    below = refined["below_floor"]
    assert below[0] > 0 and refined["spots"]
    assert result.report["quality"]["minSICN"]["below_floor"] == min(below) < below[0]
    assert len(below) == len(refined["spots"]) + 1 and below[refined["kept"]] == min(below)
    assert result.report["timings"]["refinement"] > 0
    _certified(result)


def test_rounds_that_make_it_worse_are_dropped_and_the_first_mesh_kept(monkeypatch):
    """Without the improvement and at a floor of 0.35 the elements below it are gmsh's
    ordinary ones, not a thin place: finer sizes only add more of them. The first mesh
    is kept, and no second round follows a round that did not halve them."""
    from rvegen.mesh import mesher

    monkeypatch.setattr(mesher, "improve_gmsh_mesh", lambda gmsh, floor: {})
    first = mesh_packing(_cell(), MeshSpec(size=0.12, quality_floor=0.35, refine_rounds=0,
                                           formats=("vtu",)))
    result = mesh_packing(_cell(), MeshSpec(size=0.12, quality_floor=0.35, formats=("vtu",)))
    refined = result.report["refinement"]
    assert refined["below_floor"][0] == first.report["quality"]["minSICN"]["below_floor"] > 0
    assert refined["below_floor"][1] > refined["below_floor"][0]
    assert refined["kept"] == 0 and len(refined["spots"]) == 1
    assert result.report["n_elements"] == first.report["n_elements"]
    assert np.allclose(result.extracted.points, first.extracted.points)
    _certified(result)


def test_no_round_without_a_floor_or_where_point_contacts_are_left_as_they_are(small_bed):
    plain = mesh_packing(_cell(), MeshSpec(size=0.12, quality_floor=0.0, formats=("vtu",)))
    assert plain.report["refinement"]["spots"] == []
    from .test_mesher import _bed_mesh  # the same mesh test_mesher makes, made once

    touching = _bed_mesh(small_bed, None)  # contacts left as they are
    assert touching.report["refinement"]["spots"] == []
    assert touching.report["quality"]["minSICN"]["below_floor"] > 0  # the contacts' own


def test_bodies_other_than_spheres_are_refined_too():
    """For spheroids and cones the mesher's pairs are candidates within reach, not contacts:
    they do not stop the rounds. Seed 279 of the robustness study (the optimiser's packing
    of 6 bodies with a gap of 0.1): 3 elements below 0.1 (SICN 0.0013), none after one round."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "pipelines"))
    import robustness

    from rvegen.mesh.spec import parse_mesh

    drawn = robustness.scene(279)
    packing, _ = robustness._packing_of(drawn)
    assert not packing.is_spheres
    result = mesh_packing(packing, parse_mesh((drawn.get("scene") or drawn)["mesh"]))
    below = result.report["refinement"]["below_floor"]
    assert below[0] > 0 and result.report["refinement"]["spots"]
    assert result.report["quality"]["minSICN"]["below_floor"] == min(below) < below[0]
    _certified(result)
