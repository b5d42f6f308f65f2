"""NGSolve reads the MSH 2.2 export with its phases and box faces, and solves on it.

The second independent solver beside CalculiX (tests/mesh/test_calculix.py):
steady conduction through a simple cubic array of spheres (f = 0.2, ratio 10),
temperatures fixed on the x faces and the other faces insulated, which by the
cell's mirror symmetry gives the periodic k_eff. Checked against Rayleigh's
multipole result (see test_calculix.py for the formula and its source).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.mesh.conftest import unit_cell
from tests.mesh.test_calculix import FRACTION, _rayleigh

ngsolve = pytest.importorskip("ngsolve", reason="NGSolve is in the 'solvers' extra "
                              "(pip install -e '.[solvers]'; .ci/run installs it)")


@pytest.fixture(scope="module", params=[1, 2], ids=["order1", "order2"])
def msh22(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(f"ng{request.param}")
    radius = (FRACTION * 3 / (4 * np.pi)) ** (1 / 3)
    out = unit_cell([[0.5, 0.5, 0.5]], radius, folder, ["msh22"], 0.3, request.param)
    return out, request.param


def _read(path):
    from netgen.read_gmsh import ReadGmsh

    return ngsolve.Mesh(ReadGmsh(str(path)))


def test_ngsolve_sees_phases_and_box_faces(msh22):
    out, _ = msh22
    mesh = _read(out / "mesh.v22.msh")
    report = json.loads((out / "mesh.json").read_text())
    assert mesh.ne == report["n_elements"]
    assert set(mesh.GetMaterials()) == {"matrix", "grains"}
    assert {"xmin", "xmax", "ymin", "ymax", "zmin", "zmax"} <= set(mesh.GetBoundaries())
    volumes = {name: ngsolve.Integrate(ngsolve.CoefficientFunction(1.0), mesh,
                                       definedon=mesh.Materials(name))
               for name in ("matrix", "grains")}
    assert sum(volumes.values()) == pytest.approx(1.0, rel=1e-9)
    assert volumes["grains"] == pytest.approx(FRACTION, rel=0.03)


def test_ngsolve_conduction_matches_rayleigh(msh22):
    out, order = msh22
    mesh = _read(out / "mesh.v22.msh")
    space = ngsolve.H1(mesh, order=order, dirichlet="xmin|xmax")
    u, v = space.TnT()
    k = mesh.MaterialCF({"matrix": 1.0, "grains": 10.0})
    a = ngsolve.BilinearForm(k * ngsolve.grad(u) * ngsolve.grad(v) * ngsolve.dx).Assemble()
    temperature = ngsolve.GridFunction(space)
    temperature.Set(ngsolve.x, definedon=mesh.Boundaries("xmin|xmax"))
    residual = -a.mat * temperature.vec
    temperature.vec.data += a.mat.Inverse(space.FreeDofs(), inverse="sparsecholesky") * residual
    k_eff = ngsolve.Integrate(k * ngsolve.grad(temperature)[0], mesh)  # mean flux, unit cell
    # P1 on the order-1 mesh and P2 on the curved order-2 mesh, as CalculiX's C3D4 / C3D10
    assert k_eff == pytest.approx(_rayleigh(FRACTION, 10.0), rel=0.03 if order == 1 else 0.01)
