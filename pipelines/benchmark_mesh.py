"""Meshing: rvegen against gmsh alone, scaling with particles, and what accuracy costs.

1. The same geometry (spheres with 5 % gaps in a unit box, h = r/3, HXT, one
   thread) meshed by a bare gmsh script and by rvegen; times side by side with
   rvegen's split (geometry, 2-D, 3-D, optimise, extraction, export).
2. Drop-and-roll beds of growing size meshed with gaps at h = r/2: time and
   peak memory, each in a fresh process.
3. Element size against element count, time, volume error and effective
   conductivity, for order 1 and 2 (a convergence plot).

Writes docs/meshing_benchmarks.md, docs/figures/mesh_convergence.png and
docs/data/benchmark_mesh.json.

    python pipelines/benchmark_mesh.py [--full-bed]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import DOCS, FIGURES, load_json, machine, save_json  # noqa: E402

from rvegen.packing import Packing  # noqa: E402


def random_spheres(n: int, radius: float, gap: float, seed: int = 1) -> np.ndarray:
    """Random sequential addition in the unit box, surfaces at least ``gap * radius`` apart."""
    rng = np.random.default_rng(seed)
    centres: list[np.ndarray] = []
    margin = radius * (1 + gap)
    while len(centres) < n:
        c = rng.uniform(margin, 1 - margin, 3)
        if all(np.linalg.norm(c - d) > 2 * radius + gap * radius for d in centres):
            centres.append(c)
    return np.array(centres)


def gmsh_alone(centres: np.ndarray, radius: float, size: float) -> dict:
    """What a user would write with gmsh's API alone: box, spheres, fragment, mesh."""
    import gmsh

    gmsh.initialize(readConfigFiles=False)
    gmsh.option.setNumber("General.Terminal", 0)
    timings = {}
    try:
        clock = time.perf_counter()
        box = gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
        balls = [(3, gmsh.model.occ.addSphere(*c, radius)) for c in centres]
        gmsh.model.occ.fragment([(3, box)], balls)
        gmsh.model.occ.synchronize()
        timings["geometry"] = time.perf_counter() - clock
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.2 * size)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", round(2 * np.pi * radius / size))
        gmsh.option.setNumber("Mesh.Algorithm3D", 10)
        gmsh.option.setNumber("Mesh.Optimize", 0)
        for stage, call in (("mesh_2d", lambda: gmsh.model.mesh.generate(2)),
                            ("mesh_3d", lambda: gmsh.model.mesh.generate(3)),
                            ("optimize", lambda: gmsh.model.mesh.optimize(""))):
            clock = time.perf_counter()
            call()
            timings[stage] = time.perf_counter() - clock
        tags = np.concatenate([np.asarray(t) for t in gmsh.model.mesh.getElements(3)[1]])
        elements = len(tags)
        worst = float(np.min(gmsh.model.mesh.getElementQualities(tags, "minSICN")))
    finally:
        gmsh.finalize()
    return {"timings": timings, "seconds": sum(timings.values()), "n_elements": elements,
            "min_sicn": worst}


def rvegen_same(centres: np.ndarray, radius: float, size: float, floor: float = 0.1) -> dict:
    from rvegen.mesh.mesher import mesh_packing
    from rvegen.mesh.output import write_mesh
    from rvegen.mesh.spec import MeshSpec
    from rvegen.verify_mesh import certify_mesh

    packing = Packing.spheres(centres, np.full(len(centres), radius),
                              box=np.array([[0, 0, 0], [1.0, 1.0, 1.0]]))
    clock = time.perf_counter()
    result = mesh_packing(packing, MeshSpec(size=size, formats=("vtu",), face_tolerance=0.0,
                                            quality_floor=floor))
    seconds = time.perf_counter() - clock
    report = result.report
    clock = time.perf_counter()
    certificate = certify_mesh(result.extracted.volume_mesh(), report["box"], report["periodic"],
                               report["expected_phase_volumes"], report["volume_tolerance"],
                               report["phase_names"])
    certify = time.perf_counter() - clock
    with tempfile.TemporaryDirectory() as folder:
        clock = time.perf_counter()
        write_mesh(result, folder)
        export = time.perf_counter() - clock
    timings = dict(report["timings"])
    meshing = seconds - timings.get("quality", 0.0)
    return {"timings": timings, "seconds": meshing, "with_quality_seconds": seconds,
            "certificate_seconds": certify, "certified": bool(certificate.ok),
            "export_seconds": export, "n_elements": report["n_elements"],
            "min_sicn": report["quality"]["minSICN"]["min"]}


def comparison(n: int = 200, repeats: int = 5) -> dict:
    """gmsh alone, rvegen, and rvegen without its quality passes, alternating.

    A first run of each, not counted, loads what a process loads once (imports,
    compiled kernels); the machine's speed drifts, so the runs alternate and the
    medians are compared.
    """
    radius = 0.06
    centres = random_spheres(n, radius, 0.05)
    size = radius / 3
    calls = {"gmsh": lambda: gmsh_alone(centres, radius, size),
             "rvegen": lambda: rvegen_same(centres, radius, size),
             "rvegen, quality_floor = 0": lambda: rvegen_same(centres, radius, size, 0.0)}
    for call in calls.values():
        call()
    rows: dict[str, list] = {k: [] for k in calls}
    for _ in range(repeats):
        for who, call in calls.items():
            rows[who].append(call())
    median = {k: float(np.median([r["seconds"] for r in v])) for k, v in rows.items()}
    ours = rows["rvegen"]
    with_quality = float(np.median([r["with_quality_seconds"] for r in ours]))
    whole = float(np.median([r["with_quality_seconds"] + r["certificate_seconds"] for r in ours]))
    return {"n": n, "radius": radius, "size": size, "repeats": repeats, "runs": rows,
            "median_seconds": median, "ratio": median["rvegen"] / median["gmsh"],
            "ratio_without_quality_passes": median["rvegen, quality_floor = 0"] / median["gmsh"],
            "ratio_with_quality": with_quality / median["gmsh"],
            "ratio_with_certificate": whole / median["gmsh"],
            "certificate_seconds": float(np.median([r["certificate_seconds"] for r in ours])),
            "min_sicn": {k: float(np.median([r.get("min_sicn", np.nan) for r in v]))
                         for k, v in rows.items()}}


_CHILD = """
import json, resource, sys, time
from rvegen.scene import parse_scene
from rvegen.sequential.deposition import deposit
from rvegen.mesh.mesher import mesh_packing
from rvegen.mesh.spec import MeshSpec
width, height, contacts = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
scene = parse_scene({"container": {"size": [width, width, height]},
                     "population": [{"radius": 1.0}], "packing": {"seed": 1}})
packing, _ = deposit(scene.container, scene.populations, scene.packing)
clock = time.perf_counter()
spec = MeshSpec(contacts=contacts, formats=("vtu",), neck_radius=0.1)
result = mesh_packing(packing, spec)
seconds = time.perf_counter() - clock
from rvegen.verify_mesh import certify_mesh
report = result.report
clock = time.perf_counter()
certificate = certify_mesh(result.extracted.volume_mesh(), report["box"], report["periodic"],
                           report["expected_phase_volumes"], report["volume_tolerance"],
                           report["phase_names"])
print(json.dumps({"n": packing.n, "seconds": seconds, "n_elements": result.report["n_elements"],
                  "timings": result.report["timings"], "quality": result.report["quality"],
                  "certified": certificate.ok, "certificate_seconds": time.perf_counter() - clock,
                  "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def scaling(sizes: list[tuple[float, float, str]]) -> list[dict]:
    out = []
    for width, height, contacts in sizes:
        done = subprocess.run([sys.executable, "-c", _CHILD, str(width), str(height), contacts],
                              capture_output=True, text=True, check=True)
        out.append(json.loads(done.stdout.strip().splitlines()[-1])
                   | {"width": width, "height": height, "contacts": contacts})
        print("scaling", out[-1]["n"], out[-1]["seconds"], out[-1]["peak_mib"], flush=True)
    return out


def convergence() -> list[dict]:
    import meshio

    from rvegen.mesh.mesher import mesh_packing
    from rvegen.mesh.output import write_mesh
    from rvegen.mesh.spec import MeshSpec
    from tests.mesh.test_solver_ready import _dilute_spheres, _effective_conductivity

    packing = _dilute_spheres()
    rows = []
    for order in (1, 2):
        for size in (0.12, 0.08, 0.06, 0.04):
            clock = time.perf_counter()
            result = mesh_packing(packing, MeshSpec(size=size, order=order, formats=("msh",)))
            seconds = time.perf_counter() - clock
            with tempfile.TemporaryDirectory() as folder:
                paths = write_mesh(result, folder)
                mesh = meshio.read(paths["mesh.msh"])
                from rvegen.verify_mesh import certify_mesh_file

                cert = certify_mesh_file(paths["mesh.msh"])
            k_eff = _effective_conductivity(mesh, np.array(result.report["box"])) \
                if order == 1 else None
            rows.append({"order": order, "size": size, "n_elements": result.report["n_elements"],
                         "seconds": seconds, "volume_error": cert.details["phase_volume_errors"]["1"],
                         "certified": cert.ok, "k_eff": k_eff,
                         "phi": result.report["volume_fraction"]["cad"]})
            print("convergence", rows[-1], flush=True)
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for order, marker in ((1, "o"), (2, "s")):
        sel = [r for r in rows if r["order"] == order]
        h = [r["size"] / 0.12 for r in sel]
        axes[0].loglog(h, [r["volume_error"] for r in sel], marker + "-", label=f"order {order}")
        axes[1].loglog([r["n_elements"] for r in sel], [r["seconds"] for r in sel], marker + "-",
                       label=f"order {order}")
    sel = [r for r in rows if r["k_eff"] is not None]
    phi, beta = sel[0]["phi"], 9.0 / 12.0
    mg = (1 + 2 * phi * beta) / (1 - phi * beta)
    axes[2].semilogx([r["size"] / 0.12 for r in sel], [r["k_eff"] for r in sel], "o-",
                     label="FE, order 1")
    axes[2].axhline(mg, color="grey", ls="--", label="Maxwell-Garnett")
    axes[0].set(xlabel="element size / radius", ylabel="relative volume error of inclusions")
    axes[1].set(xlabel="elements", ylabel="meshing time (s)")
    axes[2].set(xlabel="element size / radius", ylabel="effective conductivity (k_m = 1, k_i = 10)")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(f"Mesh convergence: 10 spheres, volume fraction {phi:.3f}, periodic in x and y")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def write_markdown(data: dict) -> Path:
    comp = data["comparison"]
    lines = ["# Meshing: speed and what accuracy costs", "",
             "Generated by `python pipelines/benchmark_mesh.py` (numbers in "
             f"`docs/data/benchmark_mesh.json`); one thread. Machine: {data['machine']}.", "",
             "## rvegen against gmsh alone", "",
             f"{comp['n']} spheres of radius {comp['radius']} with 5 % gaps in a unit box, "
             f"h = r/3, HXT; after one uncounted run of each, medians of "
             f"{comp.get('repeats', 3)} alternating runs. The timings per stage are one "
             "run's.", "",
             "| | seconds | elements | min SICN | geometry | 2-D | 3-D | optimise | "
             "quality passes | extraction |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for who in comp["runs"]:
        run = comp["runs"][who][len(comp["runs"][who]) // 2]
        t = run["timings"]
        passes = sum(t.get(k, 0.0) for k in ("features", "convex_surfaces", "improve"))
        lines.append(f"| {who} | {comp['median_seconds'][who]:.2f} | {run['n_elements']:,} | "
                     f"{run.get('min_sicn', float('nan')):.3f} | "
                     f"{t['geometry']:.2f} | {t['mesh_2d']:.2f} | {t['mesh_3d']:.2f} | "
                     f"{t['optimize']:.2f} | {passes:.2f} | {t.get('extract', 0.0):.2f} |")
    runs = comp["runs"]["rvegen"]
    lines += ["", f"Ratio rvegen / gmsh: **{comp['ratio']:.2f}** (target at most 1.05), "
              "rvegen's time including its extraction of nodes, elements and cell data. "
              "Its quality passes (the small-feature search, convex sphere surfaces and "
              "the local improvement, all on by default; `quality_floor = 0` turns the "
              "first and last off) are work gmsh alone does not do; without them the ratio "
              f"is {comp.get('ratio_without_quality_passes', float('nan')):.2f}. The "
              "quality statistics (SICN from gmsh, scaled Jacobian from pyvista) bring "
              f"it to {comp['ratio_with_quality']:.2f}, and the independent certificate "
              f"({comp.get('certificate_seconds', float('nan')):.2f} s) to "
              f"{comp.get('ratio_with_certificate', float('nan')):.2f} (target 1.3); "
              f"writing VTU takes a further {runs[0]['export_seconds']:.2f} s. Both rvegen "
              "rows mesh in a forked child process, so that a crash inside gmsh is caught "
              "and the stage retried (docs/meshing.md, \"When meshing fails\"): that costs "
              f"{float(np.median([r['timings'].get('fork', 0.0) for r in runs])):.2f} s here "
              "(`timings.fork`: the fork, handing the mesh back, the child's exit).", "",
              "## Scaling with the number of particles", "",
              "Drop-and-roll monosize beds (r = 1, height as given), `contacts = \"gap\"` (2 %) "
              "or `\"neck\"` (neck radius 0.1 r), h = r/2, HXT, each in a fresh process; "
              "seconds are the mesh stage, the certificate is timed apart. Targets: the "
              "paper's bed (about 2,800 spheres) with necks in under 5 minutes, 10,000 "
              "spheres with gaps in under 20 minutes and 16 GiB.", "",
              "The stages add up to the seconds: *features* is the small-feature search, "
              "*rest* the convex surfaces, gmsh's optimiser, the local improvement, the "
              "extraction and the quality statistics.", "",
              "| spheres | contacts | cell | elements | seconds | geometry | features | 2-D | "
              "3-D | rest | certificate s | certified | peak memory (MiB) | SICN min / median |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in data["scaling"]:
        t, q = row["timings"], row["quality"]["minSICN"]
        rest = row["seconds"] - sum(t.get(k, 0.0) for k in ("geometry", "features", "mesh_2d",
                                                             "mesh_3d"))
        lines.append(f"| {row['n']} | {row.get('contacts', 'gap')} | {row['width']:g} × "
                     f"{row['width']:g} × {row['height']:g} | "
                     f"{row['n_elements']:,} | {row['seconds']:.1f} | {t['geometry']:.1f} | "
                     f"{t.get('features', 0.0):.1f} | {t['mesh_2d']:.1f} | {t['mesh_3d']:.1f} | "
                     f"{rest:.1f} | "
                     f"{row.get('certificate_seconds', float('nan')):.1f} | "
                     f"{row.get('certified', '—')} | {row['peak_mib']:.0f} | "
                     f"{q['min']:.3f} / {q['median']:.3f} |")
    lines += ["", "## Convergence", "",
              "![convergence](figures/mesh_convergence.png)", "",
              "| order | h / r | elements | seconds | volume error | certified | k_eff |",
              "|---|---|---|---|---|---|---|"]
    for row in data["convergence"]:
        k = "—" if row["k_eff"] is None else f"{row['k_eff']:.4f}"
        lines.append(f"| {row['order']} | {row['size'] / 0.12:.2f} | {row['n_elements']:,} | "
                     f"{row['seconds']:.2f} | {row['volume_error']:.2e} | {row['certified']} | "
                     f"{k} |")
    lines.append("")
    path = DOCS / "meshing_benchmarks.md"
    text = path.read_text() if path.exists() else ""
    start, end = text.find("<!-- contact-quality -->"), text.find("<!-- /contact-quality -->")
    if 0 <= start < end:  # the section pipelines/contact_quality.py writes stays
        lines += [text[start:end + len("<!-- /contact-quality -->")], ""]
    path.write_text("\n".join(lines))
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--full-bed", action="store_true", help="also the paper's 20x20x50 bed")
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--skip-convergence", action="store_true",
                        help="keep the convergence rows of the last run")
    parser.add_argument("--reuse-scaling", action="store_true",
                        help="keep the scaling rows of the last run")
    args = parser.parse_args()
    data = {"machine": machine()}
    data["comparison"] = comparison(args.n)
    print("comparison", data["comparison"]["median_seconds"], data["comparison"]["ratio"],
          flush=True)
    sizes = [(w, h, c) for c in ("gap", "neck")
             for w, h in ((8.0, 6.0), (12.0, 8.0), (16.0, 10.0), (20.0, 12.0))]
    if args.full_bed:  # the paper's bed, with gaps and with necks; 10,000 spheres with gaps
        sizes += [(20.0, 50.0, "gap"), (20.0, 50.0, "neck"), (40.0, 45.0, "gap")]
    if args.reuse_scaling:
        data["scaling"] = load_json("benchmark_mesh")["scaling"]
    else:
        data["scaling"] = scaling(sizes)
    if not args.skip_convergence:
        data["convergence"] = convergence()
    else:
        data["convergence"] = load_json("benchmark_mesh")["convergence"]
    FIGURES.mkdir(parents=True, exist_ok=True)
    plot(data["convergence"], FIGURES / "mesh_convergence.png")
    save_json("benchmark_mesh", data)
    print(write_markdown(data))


if __name__ == "__main__":
    main()
