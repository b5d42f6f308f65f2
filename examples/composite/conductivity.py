"""Effective conductivity of a periodic composite RVE, with scikit-fem, against the
Hashin-Shtrikman bounds.

    python examples/composite/conductivity.py OUT [--pack] [--set ENTRY=VALUE ...]
        [--scene SCENE] [--contrast K] [--interphase K]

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
A mesh with interphases (``mesh.interphase``, e.g. ``coated_spheres.toml``) is a
three-phase conductor: the interphases conduct ``--interphase``, the bounds are the
n-phase Hashin-Shtrikman ones, and for equal spheres the coated-sphere estimate
(Hashin 1968) is printed beside them. Writes ``OUT/conductivity.json``.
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
                        k_inclusion: float, by_phase: dict[int, float] | None = None) -> np.ndarray:
    """The homogenised conductivity tensor of the periodic mesh (linear tetrahedra).

    Phase 0 conducts ``k_matrix`` and every other phase ``k_inclusion``, unless
    ``by_phase`` gives a phase its own conductivity (an interphase, say)."""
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
    values = np.where(phase > 0, k_inclusion, k_matrix).astype(float)
    for p, value in (by_phase or {}).items():
        values[phase == p] = value
    k = basis.with_element(ElementTetP0()).interpolate(values)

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


def bounds_phases(fractions: list[float], conductivities: list[float]) -> dict[str, float]:
    """Wiener and Hashin-Shtrikman bounds of an n-phase isotropic conductor (Hashin &
    Shtrikman 1962): ``[sum f_i / (k_i + 2 k_0)]^-1 - 2 k_0`` with ``k_0`` the smallest
    conductivity (lower) and the largest (upper)."""
    f = np.asarray(fractions, dtype=float) / float(np.sum(fractions))
    k = np.asarray(conductivities, dtype=float)

    def hs(k0: float) -> float:
        return float(1.0 / np.sum(f / (k + 2.0 * k0)) - 2.0 * k0)

    return {"wiener_lower": float(1.0 / np.sum(f / k)), "wiener_upper": float(np.sum(f * k)),
            "hs_lower": hs(float(k.min())), "hs_upper": hs(float(k.max()))}


def coated_spheres(fraction: float, core_ratio: float, k_matrix: float, k_shell: float,
                   k_core: float) -> float:
    """Effective conductivity of coated spheres (core radius a, shell radius b) at volume
    fraction ``fraction`` of the coated spheres (cores and shells), ``core_ratio = a / b``.

    Each coated sphere is first replaced by the homogeneous sphere that perturbs a
    uniform field outside it in the same way, ``k_c`` (Hashin 1968: exact for the
    coated-sphere assemblage; Milton, *The Theory of Composites*, 2002, sec. 7.2):

        k_c = k_s [(k_i + 2 k_s) + 2 q (k_i - k_s)] / [(k_i + 2 k_s) - q (k_i - k_s)],
        q = (a / b)^3,

    and the equivalent spheres are then dilute in the matrix by Maxwell-Garnett's
    formula, which is also the three-phase (generalised) self-consistent estimate of
    conductivity for this geometry and the Hashin-Shtrikman bound of the two-phase
    composite of equivalent spheres. A simple cubic array of spheres departs from it
    by the Rayleigh (1892) term, about ``1.3 L^2 f^(10/3)`` (``L`` the polarisability
    below): under 0.3 % at ``f = 0.2``.
    """
    q = core_ratio**3
    k_c = k_shell * ((k_core + 2 * k_shell) + 2 * q * (k_core - k_shell)) / (
        (k_core + 2 * k_shell) - q * (k_core - k_shell))
    polar = (k_c - k_matrix) / (k_c + 2 * k_matrix)
    return k_matrix * (1 + 2 * fraction * polar) / (1 - fraction * polar)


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
    parser.add_argument("--interphase", type=float, default=None, metavar="K",
                        help="conductivity of the interphases (default: the matrix's, 1)")
    parser.add_argument("--scene", type=Path, default=HERE / "spheroids.toml",
                        help="the scene --pack runs (default: spheroids.toml)")
    args = parser.parse_args(argv)
    import meshio

    if args.pack:
        import rvegen

        rvegen.run(rvegen.load_scene(args.scene, args.set), args.out)
    report = json.loads((args.out / "mesh.json").read_text())
    if not report["certificate"]["ok"]:
        raise SystemExit(f"{args.out}/mesh.json: the mesh certificate failed")
    box = np.array(report["box"])
    mesh = meshio.read(args.out / "mesh.msh")
    names = report["phase_names"]
    interphases = [p for p, name in enumerate(names) if name.endswith(" interphase")]
    if interphases:
        return _three_phase(args, report, mesh, box, names, interphases)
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
              **_verdict(tensor, mean, limits)}
    (args.out / "conductivity.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"volume fraction {phi:.4f} (meshed), contrast {args.contrast:g}")
    print("k_eff =\n" + np.array2string(tensor, precision=4, suppress_small=True))
    print(f"mean of the diagonal {mean:.4f}; Hashin-Shtrikman [{limits['hs_lower']:.4f}, "
          f"{limits['hs_upper']:.4f}]; Wiener [{limits['wiener_lower']:.4f}, {limits['wiener_upper']:.4f}]")
    if reference is not None:
        print(f"Mori-Tanaka, randomly oriented spheroids (a reference, not a bound): {reference:.4f}")
    return _within(result)


def _verdict(tensor: np.ndarray, mean: float, limits: dict[str, float]) -> dict[str, bool]:
    """The mean of the diagonal within Hashin-Shtrikman's bounds, each entry within Wiener's."""
    diagonal = np.diag(tensor)
    return {"within_hashin_shtrikman": bool(limits["hs_lower"] <= mean <= limits["hs_upper"]),
            "diagonal_within_wiener": bool(np.all((limits["wiener_lower"] <= diagonal)
                                                  & (diagonal <= limits["wiener_upper"])))}


def _within(result: dict) -> dict:
    """``result``, or exit 1 when it lies outside the bounds."""
    if not (result["within_hashin_shtrikman"] and result["diagonal_within_wiener"]):
        print("outside the bounds", file=sys.stderr)
        raise SystemExit(1)
    return result


def _three_phase(args, report, mesh, box, names, interphases) -> dict:
    """Matrix 1, inclusions ``--contrast``, interphases ``--interphase``: the tensor, the
    n-phase bounds, and for equal spheres the coated-sphere estimate."""
    k_shell = 1.0 if args.interphase is None else args.interphase
    by_phase = {p: k_shell for p in interphases}
    tensor = conductivity_tensor(mesh, box, report["periodic"], 1.0, args.contrast, by_phase)
    mean = float(np.trace(tensor) / 3.0)
    cells = np.concatenate([b.data for b in mesh.cells if b.type == "tetra"])
    phase = np.concatenate([np.asarray(mesh.cell_data["phase"][k]) for k, b in enumerate(mesh.cells)
                            if b.type == "tetra"])
    corners = mesh.points[cells]
    volume = np.abs(np.einsum("ij,ij->i", np.cross(corners[:, 1] - corners[:, 0],
                                                   corners[:, 2] - corners[:, 0]),
                              corners[:, 3] - corners[:, 0])) / 6.0
    present = sorted(int(p) for p in np.unique(phase))
    fractions = [float(volume[phase == p].sum()) for p in present]
    conductivity = [1.0 if p == 0 else by_phase.get(p, args.contrast) for p in present]
    limits = bounds_phases(fractions, conductivity)
    total = sum(fractions)
    shell = sum(f for p, f in zip(present, fractions) if p in interphases) / total
    core = sum(f for p, f in zip(present, fractions) if p and p not in interphases) / total
    reference = None
    packing = np.load(args.out / "packing.npz")
    if np.all(packing["kind"] == 0) and np.ptp(packing["dims"][:, 0]) == 0.0:  # equal spheres
        reference = coated_spheres(core + shell, (core / (core + shell)) ** (1 / 3), 1.0,
                                   k_shell, args.contrast)
    result = {"tensor": tensor.tolist(), "mean_diagonal": mean, "phase_names": names,
              "fractions_meshed": dict(zip((names[p] for p in present), fractions)),
              "contrast": args.contrast, "interphase_conductivity": k_shell, **limits,
              "coated_spheres": reference,
              **_verdict(tensor, mean, limits)}
    (args.out / "conductivity.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"inclusions {core:.4f}, interphases {shell:.4f} of the cell (meshed); conductivities "
          f"matrix 1, inclusions {args.contrast:g}, interphases {k_shell:g}")
    print("k_eff =\n" + np.array2string(tensor, precision=4, suppress_small=True))
    print(f"mean of the diagonal {mean:.4f}; Hashin-Shtrikman ({len(present)} phases) "
          f"[{limits['hs_lower']:.4f}, {limits['hs_upper']:.4f}]")
    if reference is not None:
        print(f"coated spheres (Hashin 1968; a reference, not a bound): {reference:.4f}")
    return _within(result)


if __name__ == "__main__":
    main()
