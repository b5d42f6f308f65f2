"""What a sweep on Dask costs: throughput on 1 and 2 workers against plain loops.

The same 8 realisations (a bimodal bed of about 130 spheres, seeds 1..8; and the
same bed meshed at h = 0.5) run
four ways, interleaved, each repeated: an in-process loop of
``rvegen.pipeline.run`` (kernels warm), a loop of ``rvegen run`` child
processes (what each sweep task runs), and ``rvegen sweep`` on a local
cluster of 1 and of 2 workers, each into a fresh folder so nothing is cached,
with and without ``--in-worker``. Also times a rerun that finds everything
cached (the client's fixed cost) and the start and stop of a local cluster. Medians side by side,
overhead per task against the loops. Writes docs/data/benchmark_sweep.json and
the table of docs/sweeps.md (between its markers).

    python pipelines/benchmark_sweep.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import DOCS, machine, save_json, write_section  # noqa: E402

N = 8
BED = """[container]
size = [8.0, 8.0, 6.0]
periodic = [true, true, false]
[[population]]
name = "large"
shape = "sphere"
radius = 1.0
number_fraction = 0.5
[[population]]
name = "small"
shape = "sphere"
radius = 0.5
number_fraction = 0.5
[packing]
method = "drop"
seed = 1
"""
MESH = """[mesh]
size = 0.5
formats = ["vtu"]
"""
#: (workload, scene text, repeats)
WORKLOADS = (("bed", BED, 3), ("bed + mesh", BED + MESH, 2))


def in_process(work: Path) -> float:
    from rvegen.pipeline import run
    from rvegen.scene import load_scene

    started = time.perf_counter()
    for seed in range(1, N + 1):
        run(load_scene(work / "bed.toml", [f"packing.seed={seed}"]), work / "loop" / str(seed))
    return time.perf_counter() - started


def child_loop(work: Path) -> float:
    started = time.perf_counter()
    for seed in range(1, N + 1):
        subprocess.run([sys.executable, "-m", "rvegen", "run", str(work / "bed.toml"), "--out",
                        str(work / "children" / str(seed)), "--quiet", "--set",
                        f"packing.seed={seed}"], check=True)
    return time.perf_counter() - started


def swept(work: Path, workers: int, in_worker: bool = False, folder: str | None = None) -> float:
    out = work / (folder or f"sweep{workers}{'w' if in_worker else ''}")
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "rvegen", "sweep", str(work / "sweep.toml"), "--out",
                    str(out), "--workers", str(workers), "--quiet",
                    *(["--in-worker"] if in_worker else [])], check=True)
    return time.perf_counter() - started


def cluster_alone() -> float:
    code = ("import logging; from distributed import Client, LocalCluster\n"
            "c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, "
            "dashboard_address=':0', silence_logs=logging.ERROR)\n"
            "Client(c).close(); c.close()\n")
    started = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True)
    return time.perf_counter() - started


def measure(text: str, repeats: int) -> tuple[dict[str, list[float]], dict[str, float]]:
    """Every way, interleaved, ``repeats`` times, for the scene ``text``; times and summary."""
    ways = {"in-process loop": in_process, "rvegen run loop": child_loop,
            "sweep, 1 worker": lambda w: swept(w, 1), "sweep, 2 workers": lambda w: swept(w, 2),
            "sweep --in-worker, 1 worker": lambda w: swept(w, 1, True),
            "sweep --in-worker, 2 workers": lambda w: swept(w, 2, True),
            "rerun, all cached": lambda w: swept(w, 1, folder="sweep1"),
            "local cluster start + stop": lambda w: cluster_alone()}
    times: dict[str, list[float]] = {k: [] for k in ways}
    with tempfile.TemporaryDirectory() as scratch:
        base = Path(scratch)
        (base / "bed.toml").write_text(text)
        (base / "sweep.toml").write_text(f'scene = "bed.toml"\nseeds = {N}\n')
        in_process(base)  # warm the kernels' cache
        for repeat in range(repeats):
            for name, call in ways.items():
                work = base / f"r{repeat}"
                work.mkdir(exist_ok=True)
                for name_ in ("bed.toml", "sweep.toml"):
                    shutil.copy(base / name_, work / name_)
                times[name].append(call(work))
                print(f"{name}: {times[name][-1]:.2f} s", flush=True)
    medians = {k: statistics.median(v) for k, v in times.items()}
    loop, cluster = medians["in-process loop"], medians["local cluster start + stop"]
    one, two = medians["sweep, 1 worker"], medians["sweep, 2 workers"]
    inside = medians["sweep --in-worker, 1 worker"]
    summary = {"speed_up_2_workers": one / two,
               "speed_up_2_workers_in_worker": inside / medians["sweep --in-worker, 2 workers"],
               "overhead_per_task_vs_child_loop": (one - cluster - medians["rvegen run loop"]) / N,
               "overhead_per_task_vs_in_process": (one - cluster - loop) / N,
               "overhead_per_task_in_worker_vs_in_process": (inside - cluster - loop) / N}
    return times, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=None,
                        help="repeats of every workload (default 3 for the bed, 2 with a mesh)")
    args = parser.parse_args()
    fixed = ("local cluster start + stop", "rerun, all cached")
    document: dict[str, object] = {"machine": machine(), "realisations": N, "workloads": {}}
    lines = ["| workload | way | median s (8 realisations) | s per realisation | "
             "realisations / min | × in-process loop |", "|---|---|---|---|---|---|"]
    notes = []
    for workload, text, repeats in WORKLOADS:
        times, summary = measure(text, args.repeats or repeats)
        medians = {k: statistics.median(v) for k, v in times.items()}
        loop = medians["in-process loop"]
        rows = []
        for name, median in medians.items():
            rows.append({"way": name, "seconds": times[name], "median_seconds": median,
                         "per_realisation": median / N if name not in fixed else None,
                         "realisations_per_minute": 60 * N / median if name not in fixed else None,
                         "against_in_process": median / loop})
            per = "" if name in fixed else f"{median / N:.2f}"
            rate = "" if name in fixed else f"{60 * N / median:.1f}"
            lines.append(f"| {workload} | {name} | {median:.2f} | {per} | {rate} | "
                         f"{median / loop:.2f} |")
        document["workloads"][workload] = {"rows": rows, "summary": summary,  # type: ignore[index]
                                           "repeats": args.repeats or repeats}
        notes.append(f"- {workload}: two workers against one {summary['speed_up_2_workers']:.2f} × "
                     f"({summary['speed_up_2_workers_in_worker']:.2f} × in the workers); overhead "
                     f"per task on one worker, after the cluster's start and stop, "
                     f"{summary['overhead_per_task_vs_child_loop']:+.2f} s against the loop of "
                     f"`rvegen run` processes and {summary['overhead_per_task_vs_in_process']:+.2f}"
                     f" s against the in-process loop; in the workers "
                     f"{summary['overhead_per_task_in_worker_vs_in_process']:+.2f} s against the "
                     f"in-process loop ({args.repeats or repeats} repeats, interleaved).")
    save_json("benchmark_sweep", document)
    lines += ["", *notes, "", f"{os.cpu_count()} cores; medians."]
    write_section(DOCS / "sweeps.md", "benchmark_sweep", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
