"""Effective conductivity of a periodic composite RVE, with scikit-fem, against the
Hashin-Shtrikman bounds.

    python examples/composite/conductivity.py OUT [--pack] [--set ENTRY=VALUE ...]

With ``--pack`` the scene ``spheroids.toml`` (beside this file, with the ``--set``
overrides) is run into ``OUT`` first; otherwise ``OUT`` holds a finished run
(``mesh.msh`` and ``mesh.json``). The matrix conducts 1 and the inclusions
``--contrast`` (10 by default).

The homogenised tensor follows from three cell problems on the periodic mesh
(Bensoussan, Lions & Papanicolaou 1978): for each axis ``a`` the temperature
``T = x_a + phi`` with ``phi`` periodic, ``div(k grad T) = 0``; the nodes of
opposite faces are tied through the mesh's own periodic node correspondence (found
here from the coordinates, independently of the mesher). Then
``k_ab = (1/V) T_a^T K T_b``. The Hashin-Shtrikman bounds (1962) hold for an
isotropic two-phase composite; a small random cell is isotropic only
approximately, so the mean of the diagonal is compared with them, and each
diagonal entry with the Wiener bounds that hold for any microstructure.
Writes ``OUT/conductivity.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def periodic_prolongation(points: np.ndarray, box: np.ndarray, periodic: list[bool],
                          tol: float = 1e-7):
    """Sparse ``P`` (all nodes x independent nodes) tying each node on an upper face to
    its partner on the lower one, through edges and corners."""
    from scipy import sparse
    from scipy.spatial import cKDTree

    scale = float(np.max(box[1] - box[0]))
    master = np.arange(len(points))
    for axis in range(3):
        if not periodic[axis]:
            continue
        low = np.flatnonzero(np.abs(points[:, axis] - box[0, axis]) < tol * scale)
        high = np.flatnonzero(np.abs(points[:, axis] - box[1, axis]) < tol * scale)
        shift = np.zeros(3)
        shift[axis] = box[1, axis] - box[0, axis]
        distance, index = cKDTree(points[low] + shift).query(points[high])
        if high.size and distance.max() > tol * scale:
            raise SystemExit(f"face {'xyz'[axis]}: {int(np.sum(distance > tol * scale))} nodes without "
                             "a partner; the mesh is not periodic")
        master[high] = low[index]
    for _ in range(3):  # an edge or corner node maps through two or three faces
        master = master[master]
    roots, reduced = np.unique(master, return_inverse=True)
    return sparse.csr_matrix((np.ones(len(points)), (np.arange(len(points)), reduced)),
                             shape=(len(points), len(roots)))


def conductivity_tensor(mesh, box: np.ndarray, periodic: list[bool], k_matrix: float,
                        k_inclusion: float) -> np.ndarray:
    """The homogenised conductivity tensor of the periodic mesh (linear tetrahedra)."""
    from scipy.sparse.linalg import spsolve
    from skfem import Basis, BilinearForm, ElementTetP0, ElementTetP1, MeshTet, asm
    from skfem.helpers import dot, grad

    blocks = [k for k, b in enumerate(mesh.cells) if b.type == "tetra"]
    cells = np.concatenate([mesh.cells[k].data for k in blocks])
    phase = np.concatenate([np.asarray(mesh.cell_data["phase"][k]) for k in blocks])
    used = np.unique(cells)
    renumber = np.full(len(mesh.points), -1)
    renumber[used] = np.arange(used.size)
    points = mesh.points[used]
    skmesh = MeshTet(np.ascontiguousarray(points.T), np.ascontiguousarray(renumber[cells].T))
    basis = Basis(skmesh, ElementTetP1())
    k = basis.with_element(ElementTetP0()).interpolate(np.where(phase > 0, k_inclusion, k_matrix))

    @BilinearForm
    def laplace(u, v, w):
        return w["k"] * dot(grad(u), grad(v))

    stiffness = asm(laplace, basis, k=k).tocsr()
    prolong = periodic_prolongation(points, box, periodic)
    reduced = (prolong.T @ stiffness @ prolong).tocsc()
    keep = np.arange(1, reduced.shape[0])  # phi is defined up to a constant: pin one node
    volume = float(np.prod(box[1] - box[0]))
    temperatures = []
    for axis in range(3):
        x = points[:, axis] - box[0, axis]
        rhs = -(prolong.T @ (stiffness @ x))
        phi = np.zeros(reduced.shape[0])
        phi[keep] = spsolve(reduced[keep][:, keep], rhs[keep])
        temperatures.append(x + prolong @ phi)
    return np.array([[float(ta @ (stiffness @ tb)) / volume for tb in temperatures] for ta in temperatures])


def bounds(phi: float, k_matrix: float, k_inclusion: float) -> dict[str, float]:
    """Wiener and Hashin-Shtrikman bounds of a two-phase conductor (inclusions at ``phi``)."""
    k1, k2 = sorted((k_matrix, k_inclusion))
    f2 = phi if k_inclusion >= k_matrix else 1.0 - phi  # fraction of the better conductor
    f1 = 1.0 - f2
    return {"wiener_lower": 1.0 / (f1 / k1 + f2 / k2), "wiener_upper": f1 * k1 + f2 * k2,
            "hs_lower": k1 + f2 / (1.0 / (k2 - k1) + f1 / (3.0 * k1)),
            "hs_upper": k2 + f1 / (1.0 / (k1 - k2) + f2 / (3.0 * k2))}


def depolarisation(aspect: float) -> float:
    """Depolarisation factor along the axis of a spheroid of ``aspect`` = axis / equator."""
    if abs(aspect - 1.0) < 1e-9:
        return 1.0 / 3.0
    if aspect > 1.0:
        e = math.sqrt(1.0 - 1.0 / aspect**2)
        return (1.0 - e**2) / e**3 * (math.atanh(e) - e)
    e = math.sqrt(1.0 / aspect**2 - 1.0)
    return (1.0 + e**2) / e**3 * (e - math.atan(e))


def mori_tanaka(phi: float, aspect: float, k_matrix: float, k_inclusion: float) -> float:
    """Mori-Tanaka estimate (Benveniste 1987) for randomly oriented spheroids: a reference,
    not a bound."""
    axis = depolarisation(aspect)
    factors = (axis, 0.5 * (1.0 - axis), 0.5 * (1.0 - axis))
    contrast = (k_inclusion - k_matrix) / k_matrix
    a = sum(1.0 / (1.0 + f * contrast) for f in factors) / 3.0
    return k_matrix * (1.0 + phi * contrast * a / ((1.0 - phi) + phi * a))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--pack", action="store_true", help="run spheroids.toml into OUT first")
    parser.add_argument("--set", action="append", default=[], metavar="ENTRY=VALUE")
    parser.add_argument("--contrast", type=float, default=10.0)
    args = parser.parse_args(argv)
    import meshio

    if args.pack:
        import rvegen

        rvegen.run(rvegen.load_scene(HERE / "spheroids.toml", args.set), args.out)
    report = json.loads((args.out / "mesh.json").read_text())
    if not report["certificate"]["ok"]:
        raise SystemExit(f"{args.out}/mesh.json: the mesh certificate failed")
    box = np.array(report["box"])
    mesh = meshio.read(args.out / "mesh.msh")
    phi = float(report["volume_fraction"]["meshed"])  # the fraction the solver sees
    tensor = conductivity_tensor(mesh, box, report["periodic"], 1.0, args.contrast)
    limits = bounds(phi, 1.0, args.contrast)
    mean = float(np.trace(tensor) / 3.0)
    packing = np.load(args.out / "packing.npz")
    dims = np.sort(packing["dims"][0]) if packing["kind"][0] == 1 else None
    reference = None
    if dims is not None and (dims[0] == dims[1] or dims[1] == dims[2]):  # a spheroid
        aspect = float(dims[2] / dims[0]) if dims[0] == dims[1] else float(dims[0] / dims[2])
        reference = mori_tanaka(phi, aspect, 1.0, args.contrast)
    result = {"tensor": tensor.tolist(), "mean_diagonal": mean, "volume_fraction_meshed": phi,
              "contrast": args.contrast, **limits, "mori_tanaka_random": reference,
              "within_hashin_shtrikman": bool(limits["hs_lower"] <= mean <= limits["hs_upper"]),
              "diagonal_within_wiener": bool(np.all((limits["wiener_lower"] <= np.diag(tensor))
                                                    & (np.diag(tensor) <= limits["wiener_upper"])))}
    (args.out / "conductivity.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"volume fraction {phi:.4f} (meshed), contrast {args.contrast:g}")
    print("k_eff =\n" + np.array2string(tensor, precision=4, suppress_small=True))
    print(f"mean of the diagonal {mean:.4f}; Hashin-Shtrikman [{limits['hs_lower']:.4f}, "
          f"{limits['hs_upper']:.4f}]; Wiener [{limits['wiener_lower']:.4f}, {limits['wiener_upper']:.4f}]")
    if reference is not None:
        print(f"Mori-Tanaka, randomly oriented spheroids (a reference, not a bound): {reference:.4f}")
    if not (result["within_hashin_shtrikman"] and result["diagonal_within_wiener"]):
        print("outside the bounds", file=sys.stderr)
        raise SystemExit(1)
    return result


if __name__ == "__main__":
    main()
