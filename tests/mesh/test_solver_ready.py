"""A solver reads an exported periodic mesh and gets the right effective conductivity.

Steady heat conduction on the RVE of a dilute random arrangement of spheres
(scikit-fem, linear tetrahedra), periodic in x and y through the node
correspondence of the exported mesh, a unit temperature drop across z. The
effective conductivity must lie within the Hashin-Shtrikman bounds and close
to Maxwell-Garnett, exact to first order in the volume fraction.
"""

from __future__ import annotations

import meshio
import numpy as np
import pytest
from scipy import sparse
from scipy.spatial import cKDTree

from rvegen.mesh.mesher import mesh_packing
from rvegen.mesh.output import write_mesh
from rvegen.mesh.spec import MeshSpec
from rvegen.packing import Packing

K_MATRIX, K_INCLUSION = 1.0, 10.0


def _dilute_spheres(n=10, radius=0.12, seed=4):
    rng = np.random.default_rng(seed)
    centres = []
    while len(centres) < n:
        c = rng.uniform([0, 0, radius + 0.05], [1, 1, 1 - radius - 0.05])
        d = np.array(centres) - c if centres else np.zeros((0, 3))
        d[:, :2] -= np.round(d[:, :2])
        if np.all(np.linalg.norm(d, axis=1) > 2 * radius + 0.05):
            centres.append(c)
    return Packing.spheres(np.array(centres), np.full(n, radius),
                           box=np.array([[0, 0, 0], [1.0, 1.0, 1.0]]), periodic=(True, True, False))


def _periodic_prolongation(points, box, tol=1e-9):
    """Matrix P mapping reduced (master) nodes to all nodes, tying x and y faces."""
    master = np.arange(len(points))
    for axis in (0, 1):
        low = np.flatnonzero(np.abs(points[:, axis] - box[0, axis]) < tol)
        high = np.flatnonzero(np.abs(points[:, axis] - box[1, axis]) < tol)
        shift = np.zeros(3)
        shift[axis] = box[1, axis] - box[0, axis]
        distance, index = cKDTree(points[low] + shift).query(points[high])
        assert distance.max() < tol
        master[high] = master[low[index]]
    for _ in range(2):  # corners: follow chains to the root
        master = master[master]
    roots, reduced = np.unique(master, return_inverse=True)
    return sparse.csr_matrix((np.ones(len(points)), (np.arange(len(points)), reduced)),
                             shape=(len(points), len(roots)))


def _effective_conductivity(mesh, box):
    from skfem import Basis, BilinearForm, ElementTetP0, ElementTetP1, MeshTet, asm, solve
    from skfem.helpers import dot, grad

    cells = np.concatenate([b.data for b in mesh.cells if b.type == "tetra"])
    phase = np.concatenate([np.asarray(mesh.cell_data["phase"][k])
                            for k, b in enumerate(mesh.cells) if b.type == "tetra"])
    skmesh = MeshTet(mesh.points.T, cells.T)
    basis = Basis(skmesh, ElementTetP1())
    conductivity = basis.with_element(ElementTetP0()).interpolate(
        np.where(phase > 0, K_INCLUSION, K_MATRIX))

    @BilinearForm
    def laplace(u, v, w):
        return w["k"] * dot(grad(u), grad(v))

    stiffness = asm(laplace, basis, k=conductivity)
    prolong = _periodic_prolongation(mesh.points, box)
    reduced = (prolong.T @ stiffness @ prolong).tocsr()
    z = mesh.points[:, 2]
    bottom, top = np.abs(z - box[0, 2]) < 1e-9, np.abs(z - box[1, 2]) < 1e-9
    fixed_full = np.where(top, 1.0, 0.0)
    fixed = np.unique(np.asarray(prolong[bottom | top].argmax(axis=1)).ravel())
    values = np.asarray(prolong.T @ fixed_full / np.maximum(prolong.T @ np.ones(len(z)), 1))
    free = np.setdiff1d(np.arange(reduced.shape[0]), fixed)
    solution = values.copy()
    rhs = -reduced[free][:, fixed] @ values[fixed]
    solution[free] = solve(reduced[free][:, free], rhs)
    temperature = prolong @ solution
    # flux through the domain: energy identity k_eff (dT/L)^2 V = T^T K T
    height = box[1, 2] - box[0, 2]
    volume = np.prod(box[1] - box[0])
    return float(temperature @ (stiffness @ temperature)) * height**2 / volume


def test_effective_conductivity_of_a_dilute_arrangement(tmp_path):
    packing = _dilute_spheres()
    result = mesh_packing(packing, MeshSpec(size=0.05, formats=("msh",)))
    paths = write_mesh(result, tmp_path)
    mesh = meshio.read(paths["mesh.msh"])  # what a solver gets
    box = np.array(result.report["box"])
    k_eff = _effective_conductivity(mesh, box)
    phi = result.report["volume_fraction"]["cad"]
    beta = (K_INCLUSION - K_MATRIX) / (K_INCLUSION + 2 * K_MATRIX)
    maxwell_garnett = K_MATRIX * (1 + 2 * phi * beta) / (1 - phi * beta)  # = HS lower bound
    beta_up = (K_MATRIX - K_INCLUSION) / (K_MATRIX + 2 * K_INCLUSION)
    hs_upper = K_INCLUSION * (1 + 2 * (1 - phi) * beta_up) / (1 - (1 - phi) * beta_up)
    assert 0.05 < phi < 0.1
    # discretisation makes the FE answer slightly stiff; it must stay within the bounds
    assert maxwell_garnett * 0.995 < k_eff < hs_upper
    assert k_eff == pytest.approx(maxwell_garnett, rel=0.03)
