"""What an interphase costs: elements, time and quality against its thickness, and the
accuracy of an effective conductivity against the coated-sphere result.

Two families of periodic cells, meshed with ``mesh.interphase``:

1. one coated sphere per cell (a simple cubic array), core radius 0.55 in a cell of
   edge 2, thickness t from 0 (no interphase) to 0.3, at two element sizes. The
   effective conductivity (core 10, interphase 0.2, matrix 1; scikit-fem on the mesh,
   examples/composite/conductivity.py) against the coated-sphere Maxwell-Garnett
   estimate (Hashin 1968), which a simple cubic array follows to about 0.3 %;
2. random cells of 12 unit spheres (random sequential addition, at least 0.1 apart
   through the periodic images, cell edge 6, volume fraction 0.23), seeds 0-7, t from
   0.05 to 0.2: elements, seconds, smallest SICN and elements below 0.1, shells split,
   pairs of shells meeting in a thin wedge or film (``narrow_meetings``),
   the analytic phase volumes against OpenCASCADE's, and the interphase volume lost
   to overlaps.

Writes the section between the ``interphase-study`` markers of docs/interphase.md and
docs/data/interphase_study.json.

    python pipelines/interphase_study.py
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import DOCS, ROOT, machine, save_json  # noqa: E402

CORE, EDGE = 0.55, 2.0
CONDUCTIVITY = {"matrix": 1.0, "core": 10.0, "interphase": 0.2}
THICKNESS_ARRAY = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3)
SIZES = (0.3, 0.2)
THICKNESS_RANDOM = (0.05, 0.1, 0.2)
SEEDS = range(8)


def _conduction():
    spec = importlib.util.spec_from_file_location(
        "conductivity", ROOT / "examples" / "composite" / "conductivity.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def spheres(centres, radii, edge):
    from rvegen.packing import Packing

    n = len(centres)
    return Packing(np.array([[0.0] * 3, [edge] * 3]), np.ones(3, bool), np.zeros(n, np.int64),
                   np.array(centres, float), np.tile(np.eye(3), (n, 1, 1)),
                   np.repeat(np.array(radii, float)[:, None], 3, axis=1), np.zeros(n, np.int64),
                   ["grains"])


def random_cell(seed: int, n: int = 12, edge: float = 6.0, gap: float = 0.1):
    """Random sequential addition of unit spheres in a periodic cube, ``gap`` apart."""
    rng = np.random.default_rng(seed)
    centres: list[np.ndarray] = []
    while len(centres) < n:
        x = rng.uniform(0.0, edge, 3)
        if all(np.linalg.norm((x - c) - edge * np.round((x - c) / edge)) >= 2.0 + gap
               for c in centres):
            centres.append(x)
    return spheres(centres, [1.0] * n, edge)


def _mesh(packing, table):
    from rvegen.mesh.mesher import mesh_packing
    from rvegen.mesh.spec import parse_mesh
    from rvegen.verify_mesh import certify_mesh

    started = time.perf_counter()
    result = mesh_packing(packing, parse_mesh(table))
    seconds = time.perf_counter() - started
    report = result.report
    expected = report["analytic_phase_volumes"] or report["expected_phase_volumes"]
    certificate = certify_mesh(result.extracted.volume_mesh(), np.array(report["box"]),
                               np.array(report["periodic"]), expected,
                               report["volume_tolerance"], report["phase_names"])
    return result, seconds, certificate


def array_rows(example) -> list[dict]:
    rows = []
    for size in SIZES:
        for t in THICKNESS_ARRAY:
            table = {"relative_size": size, **({"interphase": t} if t else {})}
            result, seconds, certificate = _mesh(spheres([[1.0, 1.0, 1.0]], [CORE], EDGE), table)
            box = np.array(result.report["box"])
            started = time.perf_counter()
            tensor = example.conductivity_tensor(result.extracted.volume_mesh(), box, [True] * 3,
                                                 CONDUCTIVITY["matrix"], CONDUCTIVITY["core"],
                                                 {2: CONDUCTIVITY["interphase"]})
            solve = time.perf_counter() - started
            fraction = 4 / 3 * np.pi * (CORE + t) ** 3 / EDGE**3
            reference = example.coated_spheres(fraction, CORE / (CORE + t), CONDUCTIVITY["matrix"],
                                               CONDUCTIVITY["interphase"] if t else CONDUCTIVITY["core"],
                                               CONDUCTIVITY["core"])
            mean = float(np.trace(tensor) / 3.0)
            quality = result.report["quality"]["minSICN"]
            rows.append({"size": size, "thickness": t, "elements": result.report["n_elements"],
                         "seconds": seconds, "solve_seconds": solve,
                         "sicn_min": quality["min"], "below_0.1": quality["below_0.1"],
                         "certified": certificate.ok, "k_fe": mean, "k_reference": reference,
                         "error": mean / reference - 1.0})
            print(rows[-1], flush=True)
    return rows


def random_rows() -> list[dict]:
    rows = []
    for t in THICKNESS_RANDOM:
        for seed in SEEDS:
            packing = random_cell(seed)
            try:
                result, seconds, certificate = _mesh(packing, {"relative_size": 0.4,
                                                               "interphase": t})
            except Exception as exc:  # noqa: BLE001 - the table says what failed
                rows.append({"thickness": t, "seed": seed, "error": str(exc)[:200]})
                print(rows[-1], flush=True)
                continue
            report = result.report
            cad, analytic = report["expected_phase_volumes"], report["analytic_phase_volumes"]
            volumes = report["effects"]["interphase"]["volumes"]
            rows.append({"thickness": t, "seed": seed, "elements": report["n_elements"],
                         "seconds": seconds, "sicn_min": report["quality"]["minSICN"]["min"],
                         "below_0.1": report["quality"]["minSICN"]["below_0.1"],
                         "certified": certificate.ok,
                         "split_pairs": report["effects"]["interphase"]["split_pairs"],
                         "narrow": len(report["effects"]["interphase"]["narrow_meetings"]),
                         "cad_vs_analytic": max(abs(cad[k] - analytic[k]) / analytic[k]
                                                for k in analytic) if analytic else None,
                         "lost_to_overlaps": volumes["lost_to_overlaps"] / volumes["nominal"],
                         "lost_to_inclusions": volumes["lost_to_inclusions"] / volumes["nominal"]})
            print(rows[-1], flush=True)
    return rows


def table(array: list[dict], random: list[dict]) -> str:
    lines = ["One coated sphere per periodic cell (core 0.55, cell 2; conductivities: core 10, "
             "interphase 0.2, matrix 1). `k` is the mean of the diagonal of the homogenised "
             "tensor (linear tetrahedra, scikit-fem), against the coated-sphere estimate; "
             "t = 0 is the two-phase cell against Maxwell-Garnett.", "",
             "| h / r | t | elements | mesh (s) | solve (s) | min SICN | below 0.1 | certified "
             "| k (FE) | k (reference) | error |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in array:
        lines.append(f"| {r['size']:g} | {r['thickness']:g} | {r['elements']:,} | {r['seconds']:.1f} | "
                     f"{r['solve_seconds']:.1f} | {r['sicn_min']:.3f} | {r['below_0.1']} | "
                     f"{'yes' if r['certified'] else 'NO'} | {r['k_fe']:.4f} | "
                     f"{r['k_reference']:.4f} | {100 * r['error']:+.2f} % |")
    lines += ["", "Random cells of 12 unit spheres (RSA, 0.1 apart, cell 6, fraction 0.23), "
              "h = 0.4 r. `CAD vs formula` is the largest relative difference between "
              "OpenCASCADE's phase volumes and the analytic ones; `lost` is the share of the "
              "nominal interphase volume cut off where shells overlap, and inside neighbouring "
              "inclusions.", "",
              "| t | seed | elements | mesh (s) | min SICN | below 0.1 | certified | pairs split "
              "| narrow meetings | CAD vs formula | lost to overlaps | lost to inclusions |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in random:
        if "error" in r:
            lines.append(f"| {r['thickness']:g} | {r['seed']} | failed: {r['error']} ||||||||||")
            continue
        cad = f"{r['cad_vs_analytic']:.1e}" if r["cad_vs_analytic"] is not None else "–"
        lines.append(f"| {r['thickness']:g} | {r['seed']} | {r['elements']:,} | {r['seconds']:.1f} | "
                     f"{r['sicn_min']:.3f} | {r['below_0.1']} | {'yes' if r['certified'] else 'NO'} | "
                     f"{r['split_pairs']} | {r['narrow']} | {cad} | {100 * r['lost_to_overlaps']:.1f} % | "
                     f"{100 * r['lost_to_inclusions']:.2f} % |")
    return "\n".join(lines)


def write_page(text: str) -> None:
    page = DOCS / "interphase.md"
    start, end = "<!-- interphase-study -->", "<!-- /interphase-study -->"
    content = page.read_text()
    head, rest = content.split(start, 1)
    _, tail = rest.split(end, 1)
    page.write_text(f"{head}{start}\n{text}\n{end}{tail}")


def main() -> None:
    example = _conduction()
    # compile the kernels and load gmsh before anything is timed
    _mesh(spheres([[1.0, 1.0, 1.0]], [CORE], EDGE), {"relative_size": 0.6, "interphase": 0.1})
    array = array_rows(example)
    random = random_rows()
    save_json("interphase_study", {"machine": machine(), "array": array, "random": random})
    write_page(table(array, random))


if __name__ == "__main__":
    main()
