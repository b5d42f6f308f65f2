"""Interphase shells (``mesh.interphase``): the scene entry, the geometry of the shells and
where they meet, their phases in every export, exact phase volumes, and an effective
conductivity against the coated-sphere result."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from rvegen.errors import InputError, SceneError
from rvegen.mesh.interphase import (
    build_shells,
    cap_volume,
    caps_disjoint,
    lens_volume,
    offset_dims,
    offset_error,
    shell_report,
)
from rvegen.mesh.spec import parse_mesh
from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE, Packing


def spheres(centres, radii, edge, periodic=(True, True, True), phase=None,
            names=("grains",)) -> Packing:
    n = len(centres)
    return Packing(np.array([[0.0] * 3, [edge] * 3]), np.array(periodic), np.zeros(n, np.int64),
                   np.array(centres, float), np.tile(np.eye(3), (n, 1, 1)),
                   np.repeat(np.array(radii, float)[:, None], 3, axis=1),
                   np.zeros(n, np.int64) if phase is None else np.array(phase, np.int64),
                   list(names))


# --- the scene entry ------------------------------------------------------------------

def test_interphase_is_a_thickness_or_a_table_per_population() -> None:
    assert parse_mesh({"interphase": 0.1}).interphase == 0.1
    spec = parse_mesh({"interphase": {"fibres": 0.2}})
    assert spec.interphase_thickness(["grains", "fibres"]) == [0.0, 0.2]
    assert parse_mesh({}).interphase_thickness(["a"]) == [0.0]


@pytest.mark.parametrize("value, entry", [(0.0, "mesh.interphase"), (-1.0, "mesh.interphase"),
                                          (True, "mesh.interphase"), ("thin", "mesh.interphase"),
                                          (float("inf"), "mesh.interphase"), ({}, "mesh.interphase"),
                                          ({"grains": -0.1}, "mesh.interphase.grains")])
def test_a_bad_interphase_names_its_entry(value, entry) -> None:
    with pytest.raises(SceneError) as caught:
        parse_mesh({"interphase": value})
    assert caught.value.entry == entry


def test_an_interphase_of_an_unknown_population_is_refused_with_the_scene() -> None:
    from rvegen.scene import parse_scene

    with pytest.raises(SceneError) as caught:
        parse_scene({"container": {"size": [6.0, 6.0, 4.0]},
                     "population": [{"name": "grains", "radius": 1.0}],
                     "mesh": {"interphase": {"grain": 0.1}}})
    assert caught.value.entry == "mesh.interphase.grain"


def test_necks_and_interphases_do_not_mix() -> None:
    with pytest.raises(SceneError, match="interphase"):
        parse_mesh({"interphase": 0.1, "contacts": "neck"})


# --- formulas, checked against sampling ------------------------------------------------

def test_cap_and_lens_volumes_agree_with_monte_carlo() -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(-1.0, 1.0, size=(400_000, 3))
    inside = np.sum(x**2, axis=1) <= 1.0
    assert cap_volume(1.0, 0.4) == pytest.approx(8.0 * np.mean(inside & (x[:, 2] >= 0.6)), rel=0.02)
    other = np.sum((x - [1.2, 0, 0]) ** 2, axis=1) <= 0.7**2
    assert lens_volume(1.0, 0.7, 1.2) == pytest.approx(8.0 * np.mean(inside & other), rel=0.02)
    assert lens_volume(1.0, 0.5, 2.0) == 0.0
    assert lens_volume(1.0, 0.5, 0.2) == pytest.approx(4 / 3 * np.pi * 0.125)


def test_caps_disjoint_sees_crossing_and_nested_caps() -> None:
    c = np.zeros(3)
    ex, ey = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    assert caps_disjoint(c, 1.0, [(0.8 * ex, ex), (-0.8 * ex, -ex)])
    assert caps_disjoint(c, 1.0, [(0.8 * ex, ex), (0.8 * ey, ey)])  # far apart on the ball
    assert not caps_disjoint(c, 1.0, [(0.3 * ex, ex), (0.3 * ey, ey)])  # they cross inside
    assert not caps_disjoint(c, 1.0, [(0.5 * ex, ex), (0.7 * ex, ex)])  # nested
    assert caps_disjoint(c, 1.0, [(2.0 * ex, ex), (0.0 * ex, ex)])  # one misses the ball


def test_offset_bodies_and_their_distance_from_the_true_offset() -> None:
    assert np.allclose(offset_dims(SPHERE, np.array([1.0, 1, 1]), 0.1), 1.1)
    assert offset_error(SPHERE, np.array([1.0, 1, 1]), 0.1) == 0.0
    # an ellipsoid's built offset lies inside the true one: every sampled point of it is
    # within t of the ellipsoid, and at least t (1 - error) away
    dims = np.array([3.0, 1.0, 1.0])
    t = 0.3
    error = offset_error(ELLIPSOID, dims, t)
    assert 0.0 < error < 0.5
    rng = np.random.default_rng(2)
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    outer = u * (dims + t)
    # distance to the ellipsoid by dense sampling of its surface (independent of the code)
    v = rng.normal(size=(200_000, 3))
    surface = v / np.linalg.norm(v, axis=1)[:, None] * dims
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(surface).query(outer)
    assert distance.max() <= t * (1 + 1e-2)  # sampled surface: distances a little long
    assert distance.min() >= t * (1 - error) - 0.02 * t
    # a cylinder: its faces move out by t; the rims stand out by t (sqrt 2 - 1)
    cone = offset_dims(TRUNCATED_CONE, np.array([1.0, 1.0, 2.0]), 0.1)
    assert np.allclose(cone, [1.1, 1.1, 2.2])
    assert offset_error(TRUNCATED_CONE, np.array([1.0, 1.0, 2.0]), 0.1) == pytest.approx(2**0.5 - 1)
    # a cone's side moves along its normal: by t / cos(alpha) across, t tan(alpha) along
    r_b, r_t, h = 1.0, 0.0, 1.0
    grown = offset_dims(TRUNCATED_CONE, np.array([r_b, r_t, h]), 0.1)
    normal = np.array([1.0, 1.0]) / np.sqrt(2.0)  # side of slope 1: outward normal (r, z)
    for radius, z in ((grown[0], -0.5 * grown[2]), (grown[1], 0.5 * grown[2])):
        # the built rim lies on the original side's line moved out by t
        assert np.dot([radius - 0.5, z - 0.0], normal) == pytest.approx(0.1)


def test_two_shells_meet_on_the_radical_plane_of_their_outer_spheres() -> None:
    bodies = spheres([[1.0, 1.0, 1.0], [2.3, 1.0, 1.0]], [0.5, 0.6], 4.0)
    shells, report = build_shells(bodies, [0.3])
    assert report["split_pairs"] == 1
    (p0, n0), = shells[0].planes
    (p1, n1), = shells[1].planes
    assert np.allclose(p0, p1) and np.allclose(n0, -n1) and np.allclose(n0, [1, 0, 0])
    x = p0[0] - 1.0
    # equal power: x^2 - 0.8^2 = (1.3 - x)^2 - 0.9^2
    assert x**2 - 0.8**2 == pytest.approx((1.3 - x) ** 2 - 0.9**2)
    volumes = shell_report(bodies, shells)
    nominal = 4 / 3 * np.pi * ((0.8**3 - 0.5**3) + (0.9**3 - 0.6**3))
    assert volumes["nominal"] == pytest.approx(nominal)
    # Monte Carlo of the kept shells: within a shell, outside both inclusions, on its side
    rng = np.random.default_rng(3)
    x = rng.uniform([0.0, 0.0, 0.0], [3.5, 2.0, 2.0], size=(1_000_000, 3))
    d0 = np.linalg.norm(x - [1.0, 1.0, 1.0], axis=1)
    d1 = np.linalg.norm(x - [2.3, 1.0, 1.0], axis=1)
    solid = (d0 <= 0.5) | (d1 <= 0.6)
    kept = (~solid) & (((d0 <= 0.8) & (x[:, 0] <= p0[0])) | ((d1 <= 0.9) & (x[:, 0] > p0[0])))
    assert volumes["kept"] == pytest.approx(3.5 * 4 * np.mean(kept), rel=0.01)
    assert volumes["lost_to_inclusions"] > 0 and volumes["lost_to_overlaps"] > 0


def test_a_shell_gives_way_to_a_neighbour_without_one() -> None:
    bodies = spheres([[1.0, 1.0, 1.0], [2.2, 1.0, 1.0]], [0.5, 0.5], 4.0, phase=[0, 1],
                     names=("coated", "bare"))
    shells, _ = build_shells(bodies, [0.4, 0.0])
    assert list(shells) == [0]
    assert not shells[0].planes and [j for j, _ in shells[0].holes] == [1]
    volumes = shell_report(bodies, shells)
    lens = lens_volume(0.9, 0.5, 1.2)
    assert volumes["kept"] == pytest.approx(4 / 3 * np.pi * (0.9**3 - 0.5**3) - lens)
    assert volumes["lost_to_inclusions"] == pytest.approx(lens)


def test_a_shell_meets_its_own_periodic_image() -> None:
    bodies = spheres([[0.5, 0.5, 0.5]], [0.4], 1.0)  # shells of radius 0.55 across a cell of 1
    shells, _ = build_shells(bodies, [0.15])
    normals = np.array([n for _, n in shells[0].planes])
    assert len(normals) == 6  # one plane per face neighbour, both sides
    assert np.allclose(np.sort(np.abs(normals).sum(axis=0)), [2, 2, 2])


def test_every_shell_keeps_out_of_every_other_inclusion_and_shell() -> None:
    """Random polydisperse spheres, closely packed: sample points and check that no point is
    claimed by two shells, or by a shell and an inclusion."""
    rng = np.random.default_rng(4)
    centres, radii = [], []
    while len(centres) < 12:
        c, r = rng.uniform(0, 4.0, 3), rng.uniform(0.4, 0.9)
        if all(np.linalg.norm((c - d) - 4.0 * np.round((c - d) / 4.0)) > r + s + 0.05
               for d, s in zip(centres, radii)):
            centres.append(c)
            radii.append(r)
    bodies = spheres(centres, radii, 4.0)
    shells, _ = build_shells(bodies, [0.25])
    x = rng.uniform(0.0, 4.0, size=(200_000, 3))
    claims = np.zeros(len(x), dtype=np.int64)
    for k in range(bodies.n):
        offset = x - bodies.center[k]
        offset -= 4.0 * np.round(offset / 4.0)
        distance = np.linalg.norm(offset, axis=1)
        inside = distance <= radii[k]
        mine = (distance <= radii[k] + 0.25) & ~inside
        for point, normal in shells[k].planes:
            mine &= (offset - (point - bodies.center[k])) @ normal <= 0.0
        claims += inside.astype(np.int64) + mine.astype(np.int64)
    assert claims.max() == 1


# --- meshes ---------------------------------------------------------------------------

def _mesh(packing: Packing, **table):
    from rvegen.mesh.mesher import mesh_packing

    return mesh_packing(packing, parse_mesh(table))


def _certify(result):
    from rvegen.verify_mesh import certify_mesh

    report = result.report
    return certify_mesh(result.extracted.volume_mesh(), np.array(report["box"]),
                        np.array(report["periodic"]), report["analytic_phase_volumes"],
                        report["volume_tolerance"], report["phase_names"])


def test_a_periodic_sphere_with_an_interphase_has_three_exact_phase_volumes() -> None:
    packing = spheres([[1.9, 0.2, 1.0]], [0.6], 2.0)  # crosses two faces
    result = _mesh(packing, interphase=0.15, relative_size=0.3)
    report = result.report
    assert report["phase_names"] == ["matrix", "grains", "grains interphase"]
    shell = 4 / 3 * np.pi * (0.75**3 - 0.6**3)
    analytic = report["analytic_phase_volumes"]
    assert analytic["1"] == pytest.approx(4 / 3 * np.pi * 0.6**3)
    assert analytic["2"] == pytest.approx(shell)
    assert analytic["0"] == pytest.approx(8.0 - 4 / 3 * np.pi * 0.75**3)
    for key, value in analytic.items():  # OpenCASCADE's volumes, computed independently
        assert report["expected_phase_volumes"][key] == pytest.approx(value, rel=1e-6)
    certificate = _certify(result)
    assert certificate.ok, certificate.failures
    assert set(np.unique(result.extracted.phase)) == {0, 1, 2}
    assert report["quality"]["minSICN"]["min"] >= 0.1
    assert report["effects"]["interphase"]["volumes"]["kept"] == pytest.approx(shell)


def test_overlapping_shells_with_gaps_mesh_certified_and_well_shaped() -> None:
    packing = spheres([[0.5, 0.5, 0.5], [1.75, 0.5, 0.5], [0.5, 1.8, 0.6]], [0.5, 0.6, 0.45], 3.0)
    result = _mesh(packing, interphase=0.2, relative_size=0.35, contacts="gap")
    report = result.report
    assert report["effects"]["interphase"]["split_pairs"] == 2
    for key, value in report["analytic_phase_volumes"].items():
        assert report["expected_phase_volumes"][key] == pytest.approx(value, rel=1e-6)
    certificate = _certify(result)
    assert certificate.ok, certificate.failures
    assert report["quality"]["minSICN"]["min"] >= 0.1


def test_touching_spheres_need_a_gap_for_an_interphase() -> None:
    packing = spheres([[1.0, 1.0, 1.0], [2.0, 1.0, 1.0]], [0.5, 0.5], 3.0)
    with pytest.raises(InputError, match=r"mesh.interphase.*0-1.*contacts = \"gap\""):
        _mesh(packing, interphase=0.1)


def test_interphase_phases_in_every_export(tmp_path: Path) -> None:
    import meshio

    from rvegen.mesh.output import write_mesh

    packing = spheres([[1.0, 1.0, 1.0], [0.1, 0.1, 0.1]], [0.5, 0.3], 2.0, phase=[0, 1],
                      names=("big", "small"))
    result = _mesh(packing, interphase={"small": 0.1}, relative_size=0.6,
                   formats=["msh", "msh22", "vtu", "inp"])
    assert result.report["phase_names"] == ["matrix", "big", "small", "big interphase",
                                            "small interphase"]
    write_mesh(result, tmp_path)
    phases = np.unique(result.extracted.phase)
    assert set(phases) == {0, 1, 2, 4}  # small interphase is P + 1 + 1 = 4
    vtu = meshio.read(tmp_path / "mesh.vtu")
    assert set(np.unique(vtu.cell_data["phase"][0])) == {0, 1, 2, 4}
    shell_cells = vtu.cell_data["phase"][0] == 4
    assert set(np.unique(vtu.cell_data["particle"][0][shell_cells])) == {1}
    text = (tmp_path / "mesh.inp").read_text()
    assert "ELSET=SMALL_INTERPHASE" in text and "ELSET=BIG_INTERPHASE" not in text
    msh = (tmp_path / "mesh.msh").read_text()
    assert '5 "small interphase"' in msh  # physical tag = phase + 1
    assert json.loads((tmp_path / "mesh.json").read_text())["phase_names"][4] == "small interphase"
    from rvegen.verify_mesh import certify_mesh_file

    for name in ("mesh.msh", "mesh.msh22", "mesh.vtu", "mesh.inp"):
        path = tmp_path / {"mesh.msh22": "mesh.v22.msh"}.get(name, name)
        certificate = certify_mesh_file(path, json.loads((tmp_path / "mesh.json").read_text()))
        assert certificate.ok, (name, certificate.failures)


def test_ellipsoids_and_cones_with_interphases_mesh_periodic_and_certified() -> None:
    angle = 0.7
    rot = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1.0, 0], [-np.sin(angle), 0, np.cos(angle)]])
    packing = Packing(np.array([[0.0] * 3, [3.0] * 3]), np.ones(3, bool),
                      np.array([ELLIPSOID, TRUNCATED_CONE]),
                      np.array([[0.9, 1.0, 1.5], [2.3, 2.1, 1.4]]), np.array([rot, np.eye(3)]),
                      np.array([[0.8, 0.45, 0.45], [0.5, 0.3, 0.9]]), np.array([0, 1]),
                      ["spheroids", "cones"])
    result = _mesh(packing, interphase=0.1, relative_size=0.6)
    report = result.report
    interphase = report["effects"]["interphase"]
    assert 0.0 < interphase["offset_error"]["ellipsoid"] < 0.5
    assert interphase["offset_error"]["truncated cone"] > 0.0
    assert report["analytic_phase_volumes"] is None
    from rvegen.verify_mesh import certify_mesh

    certificate = certify_mesh(result.extracted.volume_mesh(), np.array(report["box"]),
                               np.array(report["periodic"]), report["expected_phase_volumes"],
                               report["volume_tolerance"], report["phase_names"])
    assert certificate.ok, certificate.failures
    assert set(np.unique(result.extracted.phase)) == {0, 1, 2, 3, 4}
    assert report["quality"]["minSICN"]["min"] >= 0.1  # 0.129 measured


# --- an effective property ------------------------------------------------------------

def _conduction(examples: Path):
    spec = importlib.util.spec_from_file_location("conductivity",
                                                  examples / "composite" / "conductivity.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_coated_sphere_formula_reduces_to_its_limits(examples: Path) -> None:
    example = _conduction(examples)
    # a shell of the matrix's conductivity: Maxwell-Garnett of the cores at their fraction
    core = example.coated_spheres(0.2 * 0.5**3, 1.0, 1.0, 1.0, 10.0)
    assert example.coated_spheres(0.2, 0.5, 1.0, 1.0, 10.0) == pytest.approx(core)
    # a core of the shell's conductivity: Maxwell-Garnett of the coated spheres
    assert example.coated_spheres(0.2, 0.5, 1.0, 4.0, 4.0) == pytest.approx(
        example.bounds(0.2, 1.0, 4.0)["hs_lower"])


def test_three_phase_conductivity_matches_the_coated_sphere_result(examples: Path) -> None:
    """A simple cubic array of coated spheres (one per periodic cell): core 10, a resistive
    interphase 0.2, matrix 1. The cell problems solved with scikit-fem on the exported
    mesh agree with the coated-sphere (Hashin 1968) Maxwell-Garnett estimate, which a
    simple cubic array at this fraction follows to about 0.3 %."""
    pytest.importorskip("skfem", reason="scikit-fem is in the test extras")
    example = _conduction(examples)
    a, t, edge = 0.55, 0.15, 2.0
    packing = spheres([[1.0, 1.0, 1.0]], [a], edge)
    result = _mesh(packing, interphase=t, relative_size=0.2)
    assert _certify(result).ok
    mesh = result.extracted.volume_mesh()
    box = np.array(result.report["box"])
    tensor = example.conductivity_tensor(mesh, box, [True] * 3, 1.0, 10.0, {2: 0.2})
    fraction = 4 / 3 * np.pi * (a + t) ** 3 / edge**3
    reference = example.coated_spheres(fraction, a / (a + t), 1.0, 0.2, 10.0)
    mean = float(np.trace(tensor)) / 3.0
    assert np.allclose(tensor, np.diag(np.diag(tensor)), atol=2e-3 * mean)  # cubic symmetry
    assert mean == pytest.approx(reference, rel=0.03)
    # the interphase matters: without it (core 10 in matrix 1) the cell conducts more
    without = example.bounds(4 / 3 * np.pi * a**3 / edge**3, 1.0, 10.0)["hs_lower"]
    assert mean < without - 0.02


# --- where the box cuts, thin layers, narrow meetings ----------------------------------

def test_a_window_moves_off_a_sphere_that_grazes_an_edge() -> None:
    """A sphere that clears both faces by 0.29 r but is tangent to the line where they
    meet: the window moves until it clears the edge too."""
    from rvegen.mesh.effects import _edge_clearance, prepare

    s = 1.0 / np.sqrt(2.0)
    packing = spheres([[s, s, 2.0]], [1.0], 4.0)
    box = prepare(packing, parse_mesh({})).box
    assert not np.allclose(box, packing.box)  # the faces alone would have kept it
    lengths = [4.0, 4.0, 4.0]
    clearance = _edge_clearance(packing.center, packing.dims[:, 0], packing.dims[:, 0],
                                [[float(box[0, a])] for a in range(3)], lengths)
    assert clearance >= 0.05
    # as it was, the edge clearance was nil
    assert _edge_clearance(packing.center, packing.dims[:, 0], packing.dims[:, 0],
                           [[0.0], [0.0], [0.0]], lengths) < 1e-9


def test_the_window_keeps_clear_of_the_circle_where_two_shells_meet() -> None:
    from rvegen.mesh.effects import prepare
    from rvegen.mesh.interphase import shell_rims

    packing = spheres([[1.0, 1.5, 1.5], [2.2, 1.5, 1.5]], [0.5, 0.5], 3.0)
    prepared = prepare(packing, parse_mesh({"interphase": 0.2}))
    (centre, normal, radius), _ = shell_rims(prepared.bodies, prepared.shells)
    assert np.allclose(normal, [1, 0, 0]) and radius == pytest.approx(np.sqrt(0.7**2 - 0.6**2))
    size = prepared.box[1] - prepared.box[0]
    for axis in (1, 2):  # the circle spans centre +- radius on y and z
        for end in (centre[axis] - radius, centre[axis] + radius):
            gap = (end - prepared.box[0, axis]) % size[axis]
            assert min(gap, size[axis] - gap) >= 0.02 * radius


def test_interphases_that_barely_overlap_are_named() -> None:
    from rvegen.mesh.effects import prepare
    from rvegen.mesh.interphase import rim_angle

    assert rim_angle(1.0, 1.0, 2.0) == 0.0 and rim_angle(1.0, 1.0, 3.0) == 0.0
    assert rim_angle(1.0, 1.0, np.sqrt(2.0)) == pytest.approx(np.pi / 2)
    narrow = spheres([[1.0, 1.5, 1.5], [2.39, 1.5, 1.5]], [0.5, 0.5], 4.0)  # outer 0.7 + 0.7
    report = prepare(narrow, parse_mesh({"interphase": 0.2})).report["interphase"]
    assert report["narrow_meetings"] == ["0-1"]
    wide = spheres([[1.0, 1.5, 1.5], [2.2, 1.5, 1.5]], [0.5, 0.5], 4.0)
    assert prepare(wide, parse_mesh({"interphase": 0.2})).report["interphase"]["narrow_meetings"] == []


def test_a_thin_interphase_gets_elements_to_match_it() -> None:
    packing = spheres([[1.0, 1.0, 1.0]], [0.6], 2.0)
    result = _mesh(packing, interphase=0.04, relative_size=0.5)  # h = 0.3, t = 0.04
    ex = result.extracted
    shell = ex.volume_cells[ex.phase == 2][:, :4]
    edges = np.linalg.norm(ex.points[shell[:, [0, 1, 2, 0, 1, 2]]]
                           - ex.points[shell[:, [1, 2, 0, 3, 3, 3]]], axis=2)
    assert np.median(edges) <= 3.0 * 0.04 * 1.2
    assert result.report["quality"]["minSICN"]["min"] >= 0.1
    assert _certify(result).ok


@pytest.mark.parametrize("thickness, seed", [(0.2, 5), (0.2, 7), (0.1, 7)])
def test_random_cells_whose_interphases_meet_narrowly_have_no_flat_element(thickness, seed) -> None:
    """Random cells of the interphase study (pipelines/interphase_study.py) with interphases
    meeting at rim angles below 30 degrees: SICN 0.061, 0.013 and 0.060 (6, 2 and 29
    elements below 0.1) before the local improvement and the small-feature sizes."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "pipelines"))
    from interphase_study import _mesh, random_cell

    result, _, certificate = _mesh(random_cell(seed), {"relative_size": 0.4,
                                                       "interphase": thickness})
    assert certificate.ok, certificate.failures
    assert result.report["effects"]["interphase"]["narrow_meetings"]
    assert result.report["quality"]["minSICN"]["min"] >= 0.1
