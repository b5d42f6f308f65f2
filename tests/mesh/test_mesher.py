"""Meshing: volumes against exact ones, conformity, periodic nodes, degenerate contacts."""

from __future__ import annotations

import numpy as np
import pytest

from rvegen.errors import StageError
from rvegen.mesh.mesher import mesh_packing
from rvegen.mesh.spec import MeshSpec, parse_mesh
from rvegen.packing import Packing
from rvegen.verify_mesh import certify_mesh

from .conftest import mixed_bodies


def _certify(result, tolerance=None):
    report = result.report
    return certify_mesh(result.extracted.volume_mesh(), np.array(report["box"]),
                        np.array(report["periodic"]), report["expected_phase_volumes"],
                        tolerance if tolerance is not None else report["volume_tolerance"])


def test_one_sphere_volume_converges_with_element_size():
    packing = Packing.spheres(np.array([[2.0, 2.0, 2.0]]), np.array([1.0]),
                              box=np.array([[0, 0, 0], [4.0, 4.0, 4.0]]))
    exact = 4.0 / 3.0 * np.pi
    errors = []
    for size in (0.5, 0.25):
        result = mesh_packing(packing, MeshSpec(size=size, formats=("vtu",)))
        assert result.report["expected_phase_volumes"]["1"] == pytest.approx(exact, rel=1e-9)
        certificate = _certify(result)
        assert certificate.ok, certificate.failures
        errors.append(abs(certificate.details["phase_volumes"]["1"] - exact) / exact)
    assert errors[1] < 0.5 * errors[0]  # second order in the element size


_BED_MESHES: dict = {}


def _bed_mesh(small_bed, contacts):
    if contacts not in _BED_MESHES:
        _BED_MESHES[contacts] = mesh_packing(small_bed, MeshSpec(contacts=contacts,
                                                                 formats=("vtu",)))
    return _BED_MESHES[contacts]


@pytest.mark.parametrize("contacts", [None, "gap", "neck"])
def test_drop_bed_meshes_conforming_and_periodic(small_bed, contacts):
    result = _bed_mesh(small_bed, contacts)
    certificate = _certify(result)
    assert certificate.ok, certificate.failures
    report = result.report
    # the CAD model and the formulas agree on the exact volumes
    for phase, volume in report["analytic_phase_volumes"].items():
        assert report["expected_phase_volumes"][phase] == pytest.approx(volume, rel=1e-5)
    extracted = result.extracted
    assert set(np.unique(extracted.phase)) == {0, 1}
    assert np.all(extracted.particle[extracted.phase == 0] == -1)
    assert set(np.unique(extracted.particle[extracted.phase == 1])) == set(range(small_bed.n))


def test_neck_adds_volume_and_gap_removes_it(small_bed):
    fractions = {c: _bed_mesh(small_bed, c).report["volume_fraction"]["cad"]
                 for c in (None, "gap", "neck")}
    assert fractions["gap"] < fractions[None] < fractions["neck"]


def test_second_order_is_valid_periodic_and_more_accurate(small_bed):
    first = _bed_mesh(small_bed, "gap")
    second = mesh_packing(small_bed, MeshSpec(contacts="gap", order=2, formats=("vtu",)))
    assert second.extracted.volume_type == "tetra10"
    c1, c2 = _certify(first), _certify(second)
    assert c2.ok, c2.failures
    assert c2.details["phase_volume_errors"]["1"] < 0.1 * c1.details["phase_volume_errors"]["1"]


def test_ellipsoids_and_cones_have_their_exact_volumes():
    packing = mixed_bodies()
    result = mesh_packing(packing, MeshSpec(size=0.25, formats=("vtu",)))
    from rvegen.shapes import volumes

    expected = result.report["expected_phase_volumes"]
    for phase, exact in enumerate(volumes(packing), start=1):
        # OCC represents the dilated sphere by a B-spline: 1e-3 for the ellipsoid
        assert expected[str(phase)] == pytest.approx(exact, rel=1e-3)
    certificate = _certify(result)
    assert certificate.ok, certificate.failures


def test_sphere_tangent_to_a_periodic_face_and_the_periodic_corner():
    centres = np.array([[1.0, 2.0, 2.0], [3.6, 3.6, 2.0], [2.0, 0.5, 2.0]])
    # sphere 0 touches x = 0 exactly, sphere 1 crosses the corner edge, sphere 2 crosses y = 0
    packing = Packing.spheres(centres, np.array([1.0, 0.8, 0.7]),
                              box=np.array([[0, 0, 0], [4.0, 4.0, 4.0]]), periodic=(True, True, False))
    result = mesh_packing(packing, MeshSpec(relative_size=0.6, formats=("vtu",)))
    certificate = _certify(result)
    assert certificate.ok, certificate.failures
    assert result.report["effects"]["cuts"]["x_window_offset"] > 0.0


def test_touching_spheres_without_an_effect_fail_with_a_cure_named(small_bed, monkeypatch):
    import gmsh

    def broken(dim=3):
        raise Exception("simulated meshing failure")

    monkeypatch.setattr(gmsh.model.mesh, "generate", broken)
    with pytest.raises(StageError) as info:
        mesh_packing(small_bed, MeshSpec(formats=("vtu",)))
    message = str(info.value)
    assert "simulated meshing failure" in message
    assert "mesh.contacts" in message and "touch" in message


def test_neck_beds_glued_in_small_groups_mesh_conforming_with_every_disk_shared(small_bed,
                                                                              monkeypatch):
    """Necks are glued group by group (no global boolean): with groups of 3 pieces, every
    neck disk still bounds exactly two particles, the matrix is one volume bounded by what
    no two pieces share, and the mesh certifies (conformity, periodic nodes, phase volumes)."""
    import gmsh

    from rvegen.mesh import geometry
    from rvegen.mesh.effects import prepare
    from rvegen.mesh.session import gmsh_session

    spec = parse_mesh({"size": 0.5, "contacts": "neck", "formats": ["vtu"]})
    monkeypatch.setattr(geometry, "GLUE_GROUP", 3)
    prepared = prepare(small_bed, spec)
    assert len(prepared.necks) > 10
    with gmsh_session() as session:
        model = geometry.build_model(session, prepared)
        matrix = [v for v, p in model.volume_particle.items() if p < 0]
        assert len(matrix) == 1 and session.model.getType(3, matrix[0]) == "Discrete volume"
        shared = 0
        for _, face in session.model.getEntities(2):
            up, _ = session.model.getAdjacencies(2, face)
            owners = {model.volume_particle[int(v)] for v in up}
            if len(up) == 2 and -1 not in owners:
                assert len(owners) == 2  # two particles, never a particle with itself
                shared += 1
        assert shared >= len(prepared.necks)  # a disk a periodic plane cuts is two faces
        box = prepared.box
        assert sum(model.cad_volume.values()) == pytest.approx(np.prod(box[1] - box[0]), rel=1e-9)
    assert not gmsh.isInitialized()
    certificate = _certify(mesh_packing(small_bed, spec))
    assert certificate.ok, certificate.failures
