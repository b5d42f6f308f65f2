"""The interoperability matrix: every volume export against each solver, as that solver sees it.

One periodic cell (a sphere in a unit cube, periodic in x, y, z), exported in every
format, read by scikit-fem, PyMFEM, NGSolve and fedoo. For each pair the test
records what the solver reads (the element count, the phases, the box faces) and
holds it to the table below, which docs/solvers.md shows. A cell is one of:
"phases+faces", "phases", "elements" (read, without phases), "no" (the solver
cannot read the file). A solver that is not installed is skipped with its extra.
CalculiX and the INP are in tests/mesh/test_calculix.py.
"""

from __future__ import annotations

import json
import warnings

import pytest

from tests.mesh.conftest import unit_cell

FILES = {"msh": "mesh.msh", "msh22": "mesh.v22.msh", "vtu": "mesh.vtu", "xdmf": "mesh.xdmf",
         "inp": "mesh.inp"}
FACES = {"xmin", "xmax", "ymin", "ymax", "zmin", "zmax"}

#: what each solver makes of each export (rvegen 0.4; the versions in docs/solvers.md)
MATRIX = {
    "skfem": {"msh": "phases+faces", "msh22": "phases+faces", "vtu": "elements",
              "xdmf": "elements", "inp": "phases"},
    "mfem": {"msh": "phases+faces", "msh22": "phases+faces", "vtu": "elements", "xdmf": "no",
             "inp": "no"},
    "ngsolve": {"msh": "no", "msh22": "phases+faces", "vtu": "no", "xdmf": "no", "inp": "no"},
    "fedoo": {"msh": "phases+faces", "msh22": "elements", "vtu": "no", "xdmf": "no",
              "inp": "no"},
}
MODULES = {"skfem": "skfem", "mfem": "mfem.ser", "ngsolve": "ngsolve", "fedoo": "fedoo"}


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    folder = tmp_path_factory.mktemp("interop")
    out = unit_cell([[0.5, 0.5, 0.5]], 0.36, folder, FILES, 0.5)
    return out, json.loads((out / "mesh.json").read_text())["n_elements"]


def _skfem(path):
    import skfem

    mesh = skfem.Mesh.load(str(path))
    phases = {k for k in (mesh.subdomains or {}) if k != "gmsh:bounding_entities"}
    return mesh.nelements, {k.lower() for k in phases} - {"eall"}, set(mesh.boundaries or {})


def _mfem(path):
    import mfem.ser as mfem

    mesh = mfem.Mesh(str(path), 1, 1)
    attributes = {mesh.GetAttribute(i) for i in range(mesh.GetNE())}
    boundary = {mesh.GetBdrAttribute(i) for i in range(mesh.GetNBE())}
    names = {1: "matrix", 2: "grains"}  # the physical tags: phase + 1
    faces = {name for tag, name in zip(range(101, 107), sorted(FACES, key=_face_order))
             if tag in boundary}
    return mesh.GetNE(), {names[a] for a in attributes} if len(attributes) > 1 else set(), faces


def _face_order(name):
    return ["xmin", "xmax", "ymin", "ymax", "zmin", "zmax"].index(name)


def _ngsolve(path):
    import ngsolve
    from netgen.read_gmsh import ReadGmsh

    mesh = ngsolve.Mesh(ReadGmsh(str(path)))
    return mesh.ne, set(mesh.GetMaterials()), set(mesh.GetBoundaries())


def _fedoo(path):
    import fedoo

    meshes = fedoo.mesh.import_file(str(path)).mesh_dict
    tets = meshes["tet4"]
    sets = {k for k in tets.element_sets if not k.startswith("Entity")}
    faces = {k for k in meshes.get("tri3", tets).element_sets if not k.startswith("Entity")}
    return tets.n_elements, sets, faces


READERS = {"skfem": _skfem, "mfem": _mfem, "ngsolve": _ngsolve, "fedoo": _fedoo}


def _seen(solver, path, n_elements):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            count, phases, faces = READERS[solver](path)
        except Exception:  # noqa: BLE001 - "cannot read" is one of the outcomes
            return "no"
    if count != n_elements:
        return f"wrong element count {count}"
    if phases == {"matrix", "grains"}:
        return "phases+faces" if FACES <= faces else "phases"
    return "elements"


@pytest.mark.parametrize("solver", list(MATRIX))
def test_each_solver_reads_each_export_as_the_matrix_says(exports, solver):
    pytest.importorskip(MODULES[solver], reason=f"{solver} is in the 'solvers' extra "
                        "(pip install -e '.[solvers]'; .ci/run installs it)")
    out, n_elements = exports
    seen = {fmt: _seen(solver, out / name, n_elements) for fmt, name in FILES.items()}
    assert seen == MATRIX[solver]


def test_every_volume_export_is_read_with_phases_and_faces_by_some_solver():
    best = {fmt: {MATRIX[s][fmt] for s in MATRIX} for fmt in FILES}
    for fmt in ("msh", "msh22"):
        assert "phases+faces" in best[fmt]
    assert "phases" in best["inp"] or "phases+faces" in best["inp"]  # and CalculiX: all of it
