"""Periodic conduction through cubic arrays of spheres, by CalculiX on rvegen meshes: what accuracy costs.

Simple cubic (SC) and body-centred cubic (BCC) arrays, volume fractions 0.1-0.3,
conductivity ratio 10, element sizes r/2 to r/4, order 1 (C3D4) and curved
order 2 (C3D10), solved with the periodic equations of mesh.equations.heat.inp
and the deck examples/calculix/heat.inp. The reference is the Rayleigh multipole
formula as extended by McKenzie, McPhedran & Derrick (1978) and Perrins,
McKenzie & McPhedran (1979), truncated after the f^(10/3) term:

    k/k_m = 1 + 3 f / (1/beta - f - c (a - 1)/(a + 4/3) f^(10/3)),  beta = (a - 1)/(a + 2)

with c = 1.305 (SC) and 0.129 (BCC). Writes docs/conduction.md and
docs/data/conduction.json.

    python pipelines/conduction.py            # about three minutes
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples" / "calculix"))

RATIO = 10.0
COEFFICIENT = {"SC": 1.305, "BCC": 0.129}
CENTRES = {"SC": [[0.5, 0.5, 0.5]], "BCC": [[0.0, 0.0, 0.0], [0.5, 0.5, 0.5]]}


def reference(lattice: str, f: float, ratio: float = RATIO) -> float:
    beta = (ratio - 1) / (ratio + 2)
    c = COEFFICIENT[lattice]
    return 1 + 3 * f / (1 / beta - f - c * (ratio - 1) / (ratio + 4 / 3) * f ** (10 / 3))


def ngsolve_conduction(path: Path, order: int) -> float | None:
    """k_eff by NGSolve on the MSH 2.2 file: x faces at 0 and 1, the others insulated.

    Both cells are mirror-symmetric about their mid-planes, so this is the
    periodic problem. None when NGSolve is not installed.
    """
    try:
        import ngsolve
        from netgen.read_gmsh import ReadGmsh
    except ImportError:
        return None
    mesh = ngsolve.Mesh(ReadGmsh(str(path)))
    space = ngsolve.H1(mesh, order=order, dirichlet="xmin|xmax")
    u, v = space.TnT()
    k = mesh.MaterialCF({"matrix": 1.0, "grains": RATIO})
    a = ngsolve.BilinearForm(k * ngsolve.grad(u) * ngsolve.grad(v) * ngsolve.dx).Assemble()
    field = ngsolve.GridFunction(space)
    field.Set(ngsolve.x, definedon=mesh.Boundaries("xmin|xmax"))
    residual = -a.mat * field.vec
    field.vec.data += a.mat.Inverse(space.FreeDofs(), inverse="sparsecholesky") * residual
    return float(ngsolve.Integrate(k * ngsolve.grad(field)[0], mesh))


def solve(lattice: str, f: float, relative_size: float, order: int, folder: Path) -> dict:
    import effective

    from rvegen.cli import main
    from rvegen.packing import Packing

    centres = np.array(CENTRES[lattice])
    radius = (f * 3 / (4 * np.pi * len(centres))) ** (1 / 3)
    Packing.spheres(centres, np.full(len(centres), radius), box=np.array([[0, 0, 0], [1.0, 1, 1]]),
                    periodic=(True, True, True), population_names=["grains"]).save(folder / "p.npz")
    out = folder / "rve"
    started = time.perf_counter()
    code = main(["mesh", str(folder / "p.npz"), "--out", str(out), "--quiet",
                 "--set", "mesh.formats=['inp', 'msh22']",
                 "--set", f"mesh.relative_size={relative_size}", "--set", f"mesh.order={order}"])
    mesh_seconds = time.perf_counter() - started
    if code != 0:
        return {"status": f"mesh exit {code}"}
    shutil.copy(ROOT / "examples" / "calculix" / "heat.inp", out / "heat.inp")
    started = time.perf_counter()
    done = subprocess.run(["ccx", "heat"], cwd=out, capture_output=True, text=True)
    solve_seconds = time.perf_counter() - started
    if done.returncode != 0:
        return {"status": "ccx failed"}
    k_eff = float(effective.main("heat", out))
    report = json.loads((out / "mesh.json").read_text())
    exact = reference(lattice, f)
    started = time.perf_counter()
    k_ngsolve = ngsolve_conduction(out / "mesh.v22.msh", order)
    ngsolve_seconds = time.perf_counter() - started
    return {"status": "ok", "k_eff": k_eff, "reference": exact, "error": k_eff / exact - 1,
            "k_ngsolve": k_ngsolve, "ngsolve_seconds": ngsolve_seconds,
            "error_ngsolve": None if k_ngsolve is None else k_ngsolve / exact - 1,
            "elements": report["n_elements"], "mesh_seconds": mesh_seconds,
            "solve_seconds": solve_seconds,
            "meshed_fraction": report["volume_fraction"].get("meshed")}


def main() -> None:
    if shutil.which("ccx") is None:
        raise SystemExit("needs CalculiX: apt-get install calculix-ccx")
    rows = []
    for lattice in ("SC", "BCC"):
        for f in (0.1, 0.2, 0.3):
            for order in (1, 2):
                for size in (0.5, 0.35, 0.25):
                    with tempfile.TemporaryDirectory() as tmp:
                        row = {"lattice": lattice, "fraction": f, "order": order,
                               "relative_size": size, **solve(lattice, f, size, order, Path(tmp))}
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    (ROOT / "docs" / "data").mkdir(exist_ok=True)
    (ROOT / "docs" / "data" / "conduction.json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = ["# Conduction through cubic arrays: accuracy against cost", "",
             "Written by `pipelines/conduction.py`. CalculiX solves steady periodic conduction on",
             "rvegen meshes of one periodic cell (`examples/calculix/heat.inp`, the periodic",
             "equations of `mesh.equations.heat.inp`), conductivity ratio 10. The reference is",
             "Rayleigh's multipole formula as extended by McKenzie, McPhedran & Derrick (1978,",
             "Proc. R. Soc. A 362, 211) and Perrins, McKenzie & McPhedran (1979, Proc. R. Soc. A",
             "369, 207), truncated after the f^(10/3) term (coefficient 1.305 for SC, 0.129 for",
             "BCC); the truncation is below 1e-3 at these fractions. Order 1 is C3D4 on",
             "straight-sided tetrahedra, order 2 C3D10 on the curved mesh; h is the element size",
             "over the sphere radius.", "",
             "NGSolve solves the same meshes (`mesh.v22.msh`, P1 on order 1, P2 on the curved",
             "order 2) with the x faces at fixed temperatures and the others insulated, which",
             "the cells' mirror symmetry makes the periodic problem: a second, independent",
             "solver.", "",
             "| lattice | f | order | h / r | elements | reference | CalculiX | error | NGSolve |"
             " error | mesh s | CalculiX s | NGSolve s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"| {r['lattice']} | {r['fraction']} | {r['order']} | "
                         f"{r['relative_size']} | – | {r['status']} | | | | | | | |")
            continue
        ng = ("– | –" if r.get("k_ngsolve") is None else
              f"{r['k_ngsolve']:.5f} | {100 * r['error_ngsolve']:+.2f} %")
        lines.append(f"| {r['lattice']} | {r['fraction']} | {r['order']} | {r['relative_size']} | "
                     f"{r['elements']:,} | {r['reference']:.5f} | {r['k_eff']:.5f} | "
                     f"{100 * r['error']:+.2f} % | {ng} | {r['mesh_seconds']:.1f} | "
                     f"{r['solve_seconds']:.1f} | {r.get('ngsolve_seconds', 0):.1f} |")
    (ROOT / "docs" / "conduction.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
