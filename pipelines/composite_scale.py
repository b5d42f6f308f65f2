"""Periodic composite cells at scale: time against the number of bodies, and what a sweep
of windows costs against one round over the whole cell.

Spheroids (2, 1, 1), periodic cube, gap 0.05, target fraction 0.5, random orientations,
one start, one core. Each size runs in a fresh process (``NUMBA_NUM_THREADS=1``,
kernels compiled before the clock). For each: the status and fraction, the seconds, the
sweeps and windows, the mean seconds and IPOPT iterations of a window's round, the
seconds of a sweep, the compressions' share, the peak memory; then, at the packing
found and with the target lifted, the seconds and iterations of one ordinary round over
the whole cell (cut at ``--round-limit`` seconds), which is what a sweep replaces.

The growth of a sweep against n is fitted as a power law over the sizes run and put
beside n log n. Writes docs/data/composite_scale.json and its section of
docs/composites.md (between the composite_scale markers).

    python pipelines/composite_scale.py [--sizes 125 250 500 1000 2000] [--from-json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import DOCS, load_json, machine, save_json, write_section  # noqa: E402

SIZES = [125, 250, 500, 1000, 2000]

_CHILD = r"""
import dataclasses, json, math, resource, sys, time
import numpy as np
from rvegen.optimize import optimize_packing, solver
from rvegen.scene import parse_scene

n, seed, limit, round_limit = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
raw = {"container": {"shape": "cube", "periodic": [True, True, True]},
       "population": [{"name": "spheroids", "shape": "ellipsoid", "semi_axes": [2.0, 1.0, 1.0], "count": n}],
       "packing": {"method": "optimize", "seed": seed, "starts": 1, "time_limit": limit, "gap": 0.05,
                   "target_fraction": 0.5}}
solver.compile_kernels()
captured = {}
inner = solver.optimise
def optimise(bodies, opts, *args, **kwargs):
    captured.update(bodies=bodies, opts=opts)
    result = inner(bodies, opts, *args, **kwargs)
    captured["result"] = result
    return result
solver.optimise = optimise
import rvegen.optimize as package
package.optimise = optimise
scene = parse_scene(raw)
began = time.perf_counter()
packing, report = optimize_packing(scene.container, scene.populations, scene.packing)
seconds = time.perf_counter() - began
info = report["starts"][0]
volume = float(np.sum(4.0 / 3.0 * math.pi * np.prod(packing.dims, axis=1)))  # ellipsoids: semi-axes
out = {"n": n, "seconds": seconds, "status": report["status"],
       "fraction": volume / float(np.prod(packing.box[1] - packing.box[0])),
       "sweeps": info.get("sweeps", 0), "windows": info.get("windows", 0),
       "window_rounds": info.get("window_rounds", 0), "window_iterations": info.get("window_iterations", 0),
       "sweep_seconds": info.get("sweep_seconds", []), "compress_seconds": info.get("compress_seconds", 0.0),
       "rounds": info.get("rounds", 0)}
# one ordinary round over the whole cell at the packing found, the target lifted
bodies, opts, best = captured["bodies"], captured["opts"], captured["result"].best
opts = dataclasses.replace(opts, target_fraction=None)
scale = float(np.median(bodies.radius))
iterations = []
inner_ipopt = solver._ipopt
def ipopt(rnd, *args, **kwargs):
    x, result, nlp = inner_ipopt(rnd, *args, **kwargs)
    iterations.append(nlp.iterations)
    return x, result, nlp
solver._ipopt = ipopt
with solver._Stop() as stop:
    began = time.perf_counter()
    deadline = began + round_limit
    _, _, stats = solver._solve_round(bodies, best, {}, opts, opts.neighbour_factor * scale, opts.gap,
                                      1e-7 * scale, deadline, opts.smoothing, stop)
    out["round_seconds"] = time.perf_counter() - began
out["round_iterations"] = iterations[-1] if iterations else 0
out["round_pairs"] = stats["pairs"]
out["round_cut"] = out["round_seconds"] >= round_limit * 0.98
out["peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print("RESULT " + json.dumps(out))
"""


def run_one(n: int, seed: int, limit: float, round_limit: float) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    done = subprocess.run([sys.executable, "-c", _CHILD, str(n), str(seed), str(limit), str(round_limit)],
                          capture_output=True, text=True, env=env, check=False)
    for line in done.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"n = {n} failed:\n{done.stderr[-3000:]}")


def _fit(rows: list[dict], key) -> float:
    """Slope of log(value) against log(n), least squares."""
    import numpy as np

    x = np.log([r["n"] for r in rows])
    y = np.log([key(r) for r in rows])
    return float(np.polyfit(x, y, 1)[0])


def per_sweep(row: dict) -> float:
    return row["seconds"] / max(row["sweeps"], 1)


def page(data: dict) -> str:
    rows = data["rows"]
    lines = ["## Large cells: time against n",
             "",
             "`python pipelines/composite_scale.py`: spheroids (2, 1, 1), periodic cube, gap 0.05, "
             "target fraction 0.5, random orientations, one start, one core, each size in a fresh "
             "process. A *sweep* is a compression of the whole cell and one clearance round per window "
             "(optimize.md); *window* is a window's round, *iterations* its IPOPT iterations. The last "
             "columns are one ordinary round over the whole cell at the packing found (the target "
             "lifted), the round that the sweeps replace"
             + (f", cut at {data['round_limit']:g} s" if data.get("round_limit") else "") + ". Every packing "
             "is certified.",
             "",
             "| bodies | status | fraction | seconds | sweeps | windows | s / sweep | s / window "
             "| iterations / window | compressions (s) | peak (MiB) | whole-cell round (s) "
             "| its iterations | its pairs |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        w = r["window_rounds"] or 1
        window_s = (r["seconds"] - r["compress_seconds"]) / w
        whole = f"{r['round_seconds']:.1f}" + (" (cut)" if r.get("round_cut") else "")
        lines.append(f"| {r['n']:,} | {r['status']} | {r['fraction']:.4f} | {r['seconds']:.1f} | "
                     f"{r['sweeps']} | {r['windows']} | {per_sweep(r):.1f} | {window_s:.2f} | "
                     f"{r['window_iterations'] / w:.1f} | {r['compress_seconds']:.1f} | "
                     f"{r['peak_mib']:.0f} | {whole} | {r['round_iterations']} | {r['round_pairs']:,} |")
    lines.append("")
    if len(rows) >= 2:
        slope = _fit(rows, per_sweep)
        first, last = rows[0]["n"], rows[-1]["n"]
        nlogn = math.log((last * math.log(last)) / (first * math.log(first))) / math.log(last / first)
        uncut = [r for r in rows if not r.get("round_cut")]
        whole = (f", one whole-cell round as n^{_fit(uncut, lambda r: r['round_seconds']):.2f}"
                 if len(uncut) >= 2 else "")
        lines.append(f"Fitted over n = {first:,} … {last:,}: the seconds of a sweep grow as n^{slope:.2f} "
                     f"(n log n over the same sizes is n^{nlogn:.2f}){whole}.")
        lines.append("")
    if data.get("reading"):
        lines += [data["reading"], ""]
    where = ", ".join(f"{k} {v}" for k, v in data["machine"].items())
    lines.append(f"Machine: {where}.")
    return "\n".join(lines)


def write(data: dict) -> None:
    write_section(DOCS / "composites.md", "composite_scale", page(data))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=SIZES)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--time-limit", type=float, default=1800.0)
    parser.add_argument("--round-limit", type=float, default=300.0)
    parser.add_argument("--from-json", action="store_true", help="rewrite the page from the saved data")
    args = parser.parse_args()
    if args.from_json:
        write(load_json("composite_scale"))
        return
    data = {"machine": machine(), "seed": args.seed, "round_limit": args.round_limit, "rows": []}
    old = DOCS / "data" / "composite_scale.json"
    if old.is_file():
        data["reading"] = load_json("composite_scale").get("reading", "")
    for n in args.sizes:
        row = run_one(n, args.seed, args.time_limit, args.round_limit)
        print(json.dumps(row), flush=True)
        data["rows"].append(row)
        save_json("composite_scale", data)
    write(data)


if __name__ == "__main__":
    main()
