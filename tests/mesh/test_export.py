"""Every export reads back through meshio with the same nodes, cells and phases."""

from __future__ import annotations

import json

import meshio
import numpy as np
import pytest

from rvegen.mesh.mesher import mesh_packing
from rvegen.mesh.output import write_mesh
from rvegen.mesh.spec import FORMATS, MeshSpec
from rvegen.verify_mesh import certify_mesh, certify_mesh_file


@pytest.fixture(scope="module")
def written(small_bed, tmp_path_factory):
    out = tmp_path_factory.mktemp("mesh")
    result = mesh_packing(small_bed, MeshSpec(contacts="gap", formats=FORMATS), ["grains"])
    return result, write_mesh(result, out), out


def _tetra(mesh):
    blocks = [k for k, b in enumerate(mesh.cells) if b.type.startswith("tetra")]
    cells = np.concatenate([mesh.cells[k].data for k in blocks])
    phase = None
    if "phase" in mesh.cell_data:
        phase = np.concatenate([np.asarray(mesh.cell_data["phase"][k]) for k in blocks])
    return cells, phase


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip(written, fmt):
    result, paths, _ = written
    original = result.extracted
    mesh = meshio.read(paths[f"mesh.{fmt}"])
    cells, phase = _tetra(mesh)
    # same elements, by their node coordinates (node numbering may differ)
    assert len(cells) == len(original.volume_cells)
    from scipy.spatial import cKDTree

    key = mesh.points[cells].mean(axis=1)
    ref = original.points[original.volume_cells].mean(axis=1)
    distance, ref_order = cKDTree(ref).query(key)
    assert distance.max() < 1e-9  # coordinates written with 12 significant digits or more
    assert np.unique(ref_order).size == len(ref_order)
    order = np.arange(len(key))
    if fmt == "inp":  # Abaqus carries phases as element sets, named as solvers want them
        assert set(mesh.cell_sets) >= {"MATRIX", "GRAINS", "EALL"}
        grains = sum(len(m) for m in mesh.cell_sets["GRAINS"] if m is not None)
        assert grains == int(np.sum(original.phase == 1))
        assert {"XMIN", "XMAX", "YMIN", "YMAX", "ZMIN", "ZMAX"} <= set(mesh.point_sets)
    elif fmt == "msh22":  # phases as named physical groups (ASCII, $PhysicalNames)
        blocks = [k for k, b in enumerate(mesh.cells) if b.type.startswith("tetra")]
        tags = np.concatenate([mesh.cell_data["gmsh:physical"][k] for k in blocks])
        assert mesh.field_data["matrix"][0] == 1 and mesh.field_data["grains"][0] == 2
        np.testing.assert_array_equal(tags[order] - 1, original.phase[ref_order])
        assert {"xmin", "xmax", "zmin", "zmax"} <= set(mesh.field_data)
        assert paths["mesh.msh22"].read_bytes().startswith(b"$MeshFormat\n2.2 0 8")
    else:
        np.testing.assert_array_equal(np.asarray(phase)[order], original.phase[ref_order])
    certificate = certify_mesh_file(paths[f"mesh.{fmt}"])
    assert certificate.ok, certificate.failures


@pytest.mark.parametrize("fmt", FORMATS)
def test_surface_mesh_for_bem(written, fmt):
    result, paths, _ = written
    surface = meshio.read(paths[f"surface.{fmt}"])
    assert surface.cells[0].type == "triangle"
    if fmt != "inp":
        particle = np.asarray(surface.cell_data["particle"][0])
        assert set(np.unique(particle)) <= set(range(-1, result.prepared.bodies.n))
        assert np.any(particle >= 0) and np.any(particle == -1)


def test_report_records_what_changed(written):
    _, paths, out = written
    report = json.loads((out / "mesh.json").read_text())
    assert report["effects"]["contacts"] == "gap"
    assert report["effects"]["scale"] == pytest.approx(0.99)
    fractions = report["volume_fraction"]
    assert fractions["cad"] == pytest.approx(fractions["after_effects"], rel=1e-5)
    assert not list(out.glob(".mesh-*"))  # no staging folder left behind


def test_certificate_catches_broken_meshes(written):
    result, _, _ = written
    report = result.report
    box, periodic = np.array(report["box"]), np.array(report["periodic"])
    good = result.extracted.volume_mesh()
    assert certify_mesh(good, box, periodic).ok
    # duplicate the nodes of the inclusions: interfaces no longer conform
    split = good.copy() if hasattr(good, "copy") else meshio.Mesh(good.points, good.cells)
    cells = good.cells[0].data.copy()
    inclusion = good.cell_data["phase"][0] == 1
    nodes = np.unique(cells[inclusion])
    offset = len(good.points)
    remap = np.arange(offset)
    remap[nodes] = offset + np.arange(len(nodes))
    cells[inclusion] = remap[cells[inclusion]]
    points = np.vstack([good.points, good.points[nodes]])
    split = meshio.Mesh(points, [("tetra", cells)], cell_data=good.cell_data)
    certificate = certify_mesh(split, box, periodic)
    assert not certificate.checks["conformity"]
    # move one node of a periodic face
    moved = meshio.Mesh(good.points.copy(), good.cells, cell_data=good.cell_data)
    on_face = np.flatnonzero(np.abs(moved.points[:, 0] - box[1, 0]) < 1e-9)
    moved.points[on_face[0], 1] += 1e-3
    assert not certify_mesh(moved, box, periodic).checks["periodic"]
    # drop an element: the box is no longer filled
    holed = meshio.Mesh(good.points, [("tetra", good.cells[0].data[1:])],
                        cell_data={k: [v[0][1:]] for k, v in good.cell_data.items()})
    assert not certify_mesh(holed, box, periodic).checks["box_volume"]
    # one element flattened to rounding: four of its nodes put in one plane
    flat = meshio.Mesh(good.points.copy(), good.cells, cell_data=good.cell_data)
    tet = flat.cells[0].data[0]
    p = flat.points[tet[:4]]
    normal = np.cross(p[1] - p[0], p[2] - p[0])
    normal /= np.linalg.norm(normal)
    flat.points[tet[3]] = p[3] - ((p[3] - p[0]) @ normal) * normal * (1 - 1e-14)
    failed = certify_mesh(flat, box, periodic)
    assert not failed.checks["positive_volumes"]
    centroid = str(np.round(flat.points[tet[:4]].mean(axis=0), 4).tolist())
    assert any(f"the first at {centroid}" in f for f in failed.failures)  # that one, flat
