"""Periodic composite cells: the fraction reached and its time, against n, the gap, the
target fraction and the orientation law.

One knob at a time around a base scene (20 spheroids 2 x 1 x 1, periodic cube,
gap 0.05, target fraction 0.3, random orientations, 3 starts, 120 s). For each:
the status, the fraction reached, the seconds to it, the rounds, the compression of
the first start, the nearest surface distances and the orientation order parameter
S = (3 <cos^2> - 1) / 2 about z. Every packing is certified (the run refuses one that
is not).

Writes docs/data/composite_study.json and its section of docs/optimize_study.md
(between the composite_study markers).

    python pipelines/composite_study.py [--from-json] [--quick]
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import DOCS, load_json, machine, save_json, write_section  # noqa: E402

BASE = {
    "container": {"shape": "cube", "periodic": [True, True, True]},
    "population": [{"name": "spheroids", "shape": "ellipsoid", "semi_axes": [2.0, 1.0, 1.0], "count": 20}],
    "packing": {"method": "optimize", "seed": 1, "starts": 3, "time_limit": 120.0, "gap": 0.05,
                "target_fraction": 0.3},
}
AXES = {
    "n": ("population.0.count", [10, 20, 40, 80, 160]),
    "gap": ("packing.gap", [0.0, 0.05, 0.1, 0.2]),
    "target": ("packing.target_fraction", [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]),
    "orientation": ("population.0", [{}, {"orientation": "aligned"}, {"orientation": "cone", "spread": 15.0},
                                     {"orientation": "fisher", "spread": 15.0},
                                     {"orientation": "planar"}]),
}
QUICK = {"n": [10, 20], "gap": [0.0, 0.1], "target": [0.2, 0.4],
         "orientation": [{}, {"orientation": "aligned"}]}


def _with(entry: str, value) -> dict:
    raw = copy.deepcopy(BASE)
    if entry == "population.0":
        raw["population"][0].update(value)
        if value:
            raw["packing"]["rotations"] = False
        return raw
    table, key = entry.split(".", 1)
    if table == "population":
        raw["population"][0][key.split(".", 1)[1]] = value
    else:
        raw[table][key] = value
    return raw


def solve(raw: dict) -> dict:
    """One optimisation from raw scene tables, its metrics and the numbers the study keeps."""
    import numpy as np

    from rvegen.analysis import analyse_bodies
    from rvegen.optimize import optimize_packing
    from rvegen.scene import parse_scene

    scene = parse_scene(copy.deepcopy(raw))
    started = time.perf_counter()
    packing, report = optimize_packing(scene.container, scene.populations, scene.packing)
    seconds = time.perf_counter() - started
    metrics = analyse_bodies(packing, 0.02)
    tensor = np.array(metrics["orientation_tensor"]["spheroids"])
    distance = metrics["nearest_surface_distance"]
    return {"status": report["status"], "fraction": metrics["volume_fraction"], "seconds": seconds,
            "rounds": sum(s.get("rounds", 0) for s in report["starts"]),
            "sweeps": sum(s.get("sweeps", 0) for s in report["starts"]),
            "starts_run": len(report["starts"]),
            "compressed": report["starts"][0].get("compressed") if report["starts"] else None,
            "nearest_mean": distance.get("mean"), "nearest_min": distance.get("min"),
            "order_z": float(1.5 * tensor[2, 2] - 0.5), "n": packing.n}


def _label(axis: str, value) -> str:
    if axis == "orientation":
        return value.get("orientation", "random") + (f" {value['spread']:g}°" if "spread" in value else "")
    return f"{value:g}"


def page(data: dict) -> str:
    lines = ["## Periodic composite cells: fraction reached against time",
             "",
             "`python pipelines/composite_study.py`: spheroids (2, 1, 1) in a periodic cube, one knob",
             "at a time around 20 bodies, gap 0.05, target fraction 0.3, random orientations, 3 starts",
             "within 120 s (a law other than random keeps its orientations: `rotations = false`).",
             "*Seconds* is the whole optimisation (the run stops at the first start that reaches",
             "the target), *sweeps* the compression and window sweeps and *rounds* the ordinary",
             "rounds after them, *compressed* the volume factor of the first start's first",
             "compression, *S_z* the order parameter `(3 a_zz − 1)/2` of the orientation",
             "tensor (0 random, 1 aligned with z, −1/2 in the plane normal to z). Every packing is",
             "certified.",
             ""]
    for axis, rows in data["axes"].items():
        lines += [f"**{axis}**", "",
                  "| value | status | fraction | seconds | sweeps | rounds | starts | compressed "
                  "| nearest (mean / min) | S_z |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for row in rows:
            r = row["result"]
            comp = f"{r['compressed']:.2f}" if r["compressed"] is not None else "–"
            lines.append(f"| {row['label']} | {r['status']} | {r['fraction']:.4f} | {r['seconds']:.1f} | "
                         f"{r.get('sweeps', '–')} | {r['rounds']} | {r['starts_run']} | {comp} | "
                         f"{r['nearest_mean']:.3f} / {r['nearest_min']:.3f} | {r['order_z']:+.2f} |")
        lines.append("")
    where = ", ".join(f"{k} {v}" for k, v in data["machine"].items())
    lines += [data.get("reading", ""), "", f"Machine: {where}; one process."]
    return "\n".join(lines)


def write(data: dict) -> None:
    write_section(DOCS / "optimize_study.md", "composite_study", page(data))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from-json", action="store_true", help="rewrite the page from the saved data")
    parser.add_argument("--quick", action="store_true", help="two values per knob")
    args = parser.parse_args()
    if args.from_json:
        write(load_json("composite_study"))
        return
    from rvegen.optimize.solver import compile_kernels

    compile_kernels()
    data = {"machine": machine(), "axes": {}}
    old = DOCS / "data" / "composite_study.json"
    if old.is_file():
        data["reading"] = load_json("composite_study").get("reading", "")
    for axis, (entry, values) in AXES.items():
        rows = []
        for value in (QUICK[axis] if args.quick else values):
            result = solve(_with(entry, value))
            rows.append({"label": _label(axis, value), "value": value, "result": result})
            print(axis, _label(axis, value), result, flush=True)
        data["axes"][axis] = rows
    save_json("composite_study", data)
    write(data)


if __name__ == "__main__":
    main()
