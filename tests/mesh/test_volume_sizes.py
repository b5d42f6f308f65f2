"""The volume mesh takes its sizes from the surface mesh (rvegen/mesh/mesher.py).

The small features' and the gaps' fields sit on the boundary and size the surface
mesh; the volumes are meshed without them, their sizes extended from the boundary.
What that relies on is checked here: a unit cube whose surface mesh a point field
refines at the middle of one face gets, meshed so, as fine a volume mesh there as
with the field, and about as many elements.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rvegen.mesh.mesher import _generate_volumes

pytest.importorskip("gmsh")

H, FINE = 0.2, 0.02  # the element size, and the size the field asks at the point
POINT = (0.5, 0.5, 0.0)  # the middle of the face z = 0


def _mesh(drop: bool, field_on: bool = True) -> tuple[int, float]:
    """Tetrahedra, and the longest edge of those within 0.05 of the point."""
    import gmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("cube")
        gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
        point = gmsh.model.occ.addPoint(*POINT)
        gmsh.model.occ.synchronize()
        field = gmsh.model.mesh.field
        distance = field.add("Distance")
        field.setNumbers(distance, "PointsList", [point])
        ramp = field.add("Threshold")
        field.setNumber(ramp, "InField", distance)
        for name, value in (("SizeMin", FINE), ("SizeMax", H), ("DistMin", 0.0),
                            ("DistMax", 0.4), ("StopAtDistMax", 1)):
            field.setNumber(ramp, name, value)
        if field_on:
            field.setAsBackgroundMesh(ramp)
        gmsh.option.setNumber("Mesh.MeshSizeMax", H)
        gmsh.option.setNumber("Mesh.Algorithm3D", 10)
        gmsh.model.mesh.generate(2)
        if drop:
            _generate_volumes(gmsh, SimpleNamespace(shells={}))
        else:
            gmsh.model.mesh.generate(3)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        xyz = np.zeros((int(tags.max()) + 1, 3))
        xyz[tags.astype(np.int64)] = coords.reshape(-1, 3)
        _, nodes = gmsh.model.mesh.getElementsByType(4)
        tets = xyz[nodes.astype(np.int64).reshape(-1, 4)]
        near = np.linalg.norm(tets.mean(axis=1) - POINT, axis=1) < 0.05
        pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
        edges = np.stack([np.linalg.norm(tets[:, a] - tets[:, b], axis=1) for a, b in pairs])
        return len(tets), float(edges[:, near].max())
    finally:
        gmsh.finalize()


def test_volumes_sized_from_the_surface_mesh_are_as_fine_at_a_feature() -> None:
    with_field, edge_with = _mesh(drop=False)
    without, edge_without = _mesh(drop=True)
    uniform, edge_uniform = _mesh(drop=False, field_on=False)
    assert edge_without <= 1.5 * edge_with  # as fine at the point
    assert edge_without < 0.7 * edge_uniform  # where a mesh without the field is not
    assert abs(without - with_field) <= 0.1 * with_field
    assert with_field > 1.2 * uniform


def _tets_with_inner_field(shells: dict) -> int:
    """Tetrahedra of a unit cube whose surfaces are meshed at 0.3 and whose background
    field then asks 0.1 everywhere: only a mesh that keeps the field is finer inside."""
    import gmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("shell")
        gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
        gmsh.model.occ.synchronize()
        field = gmsh.model.mesh.field.add("MathEval")
        gmsh.model.mesh.field.setString(field, "F", "0.3")
        gmsh.model.mesh.field.setAsBackgroundMesh(field)
        gmsh.model.mesh.generate(2)
        gmsh.model.mesh.field.setString(field, "F", "0.1")
        _generate_volumes(gmsh, SimpleNamespace(shells=shells))
        return len(gmsh.model.mesh.getElementsByType(4)[0])
    finally:
        gmsh.finalize()


def test_an_interphase_keeps_its_fields_in_the_volumes() -> None:
    kept = _tets_with_inner_field({0: object()})
    dropped = _tets_with_inner_field({})
    assert kept > 2 * dropped  # finer inside only where the field is kept
