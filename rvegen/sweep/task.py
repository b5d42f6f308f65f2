"""One realisation as a Dask task: ``rvegen run`` in a child process, then its row.

By default the child is a fresh interpreter running the command line, so a realisation
owns gmsh, its signals and its memory alone, and its peak memory is the
child's own (``wait4``). It is told to die with the worker thread that started
it (Linux ``PR_SET_PDEATHSIG``): a worker killed mid-task leaves no orphan
holding the run folder's lock, and the task Dask reschedules elsewhere starts
the folder afresh.

Without isolation (``isolate = False``) the realisation runs in the worker's
own process instead: no interpreter start and numba cache load per
realisation (about 2.5 s here), at the price of sharing the worker's process.

A finished task writes its row to ``DIR/.sweep/rows/<realisation>.json`` at
once, so a sweep whose client is killed keeps every row its workers finished.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["run_realisation", "row_from_folder", "complete", "ROWS"]

#: rows of finished realisations, inside the sweep's folder
ROWS = Path(".sweep") / "rows"
#: logs of the child processes (stderr of ``rvegen run``)
LOGS = Path(".sweep") / "logs"

_STAGE_SECONDS = ("pack", "analyse", "check", "mesh")


def _child_main() -> int:
    """Entry of the child: die with the parent thread, then ``rvegen run``."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        if os.getppid() != int(os.environ.get("RVEGEN_SWEEP_PARENT", os.getppid())):
            return 143  # the worker died before the child armed itself
    from rvegen.cli import main

    return main(sys.argv[1:])


def run_realisation(task: dict[str, Any]) -> dict[str, Any]:
    """Run one realisation into ``task['out']``; returns (and writes) its row.

    ``task['isolate']`` (default True) runs it as a child ``rvegen run``
    process; False runs it in the worker's own process (:func:`_in_worker`).
    """
    if not task.get("isolate", True):
        return _in_worker(task)
    out, sweep_dir = Path(task["out"]), Path(task["sweep_dir"])
    log = sweep_dir / LOGS / f"{task['name']}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-c", "import sys; from rvegen.sweep.task import _child_main; "
                                     "sys.exit(_child_main())",
               "run", str(task["scene"]), "--out", str(out), "--quiet"]
    for item in task["overrides"]:
        command += ["--set", item]
    environment = dict(os.environ, RVEGEN_SWEEP_PARENT=str(os.getpid()))
    # a worker is one core: numba's threads (the speculative deposition lanes, the analysis)
    # would otherwise spin against the other workers' realisations
    environment.setdefault("NUMBA_NUM_THREADS", "1")
    started = time.perf_counter()
    with open(log, "w", encoding="utf-8") as stream:  # noqa: PTH123
        child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=stream,
                                 stdin=subprocess.DEVNULL, env=environment)
        try:
            _, status, usage = os.wait4(child.pid, 0)
        except BaseException:
            child.kill()
            child.wait()
            raise
        child.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - started
    error = None
    if child.returncode != 0:
        lines = [line.strip() for line in log.read_text(encoding="utf-8", errors="replace").splitlines()
                 if line.strip()] if log.is_file() else []
        error = lines[-1] if lines else f"rvegen run ended with status {child.returncode}"
    return _finished(task, error, wall, usage.ru_maxrss / 1024.0, child.returncode)


def _finished(task: dict[str, Any], error: str | None, seconds: float, peak_mb: float,
              exit_status: int) -> dict[str, Any]:
    """The row of a realisation that ran, written to ``DIR/.sweep/rows/`` at once."""
    from rvegen.io import write_json

    row = row_from_folder(Path(task["out"]), task, "ok" if error is None else "failed", error)
    row.update({"seconds": seconds, "peak_memory_mb": peak_mb, "exit_status": exit_status,
                "worker": _worker_name()})
    write_json(Path(task["sweep_dir"]) / ROWS / f"{task['name']}.json",
               {"key": task["key"], "row": _clean(row)})
    return row


_ONE_AT_A_TIME = threading.Lock()


def _peak_reset() -> bool:
    """Reset this process's peak resident memory (Linux ``clear_refs``); False if it cannot."""
    try:
        with open("/proc/self/clear_refs", "w") as handle:  # noqa: PTH123
            handle.write("5")
    except OSError:
        return False
    return True


def _peak_mb() -> float:
    """This process's peak resident memory since the last reset, in MiB (NaN if unknown)."""
    try:
        with open("/proc/self/status") as handle:  # noqa: PTH123
            for line in handle:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def _in_worker(task: dict[str, Any]) -> dict[str, Any]:
    """The realisation in the worker's process: no start-up per realisation, kernels warm.

    One at a time per process (gmsh holds one session per process). Peak
    memory is the process's high-water mark, reset before the realisation
    where Linux allows it; it includes what the worker itself holds.
    """
    from rvegen.errors import RvegenError
    from rvegen.pipeline import run
    from rvegen.scene import load_scene

    out = Path(task["out"])
    command = " ".join(["rvegen sweep (in worker): rvegen run", str(task["scene"]), "--out",
                        str(out), *(f"--set {item}" for item in task["overrides"])])
    with _ONE_AT_A_TIME:
        if "NUMBA_NUM_THREADS" not in os.environ:  # a worker is one core (see run_realisation)
            import numba

            numba.set_num_threads(1)
        reset = _peak_reset()
        started = time.perf_counter()
        error = None
        try:
            run(load_scene(task["scene"], task["overrides"]), out, command=command,
                overrides=list(task["overrides"]))
        except (RvegenError, OSError, MemoryError) as exc:
            error = f"{type(exc).__name__}: {exc}"
        wall = time.perf_counter() - started
        peak = _peak_mb() if reset else math.nan
    return _finished(task, error, wall, peak, 0 if error is None else 1)


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return "local"


def _clean(row: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


def _flatten(document: dict[str, Any], prefix: str, skip: set[str], depth: int = 3) -> dict[str, Any]:
    """Scalar entries of a JSON document as dotted columns (lists and skipped keys left out)."""
    out: dict[str, Any] = {}
    for key, value in document.items():
        if key in skip:
            continue
        name = f"{prefix}{key}"
        if isinstance(value, dict) and depth > 1:
            out.update(_flatten(value, name + ".", set(), depth - 1))
        elif isinstance(value, (bool, int, float, str)) or value is None:
            out[name] = value
    return out


def complete(out: Path, key: str) -> bool:
    """True when ``out`` holds this realisation's run, complete, certified and unchanged.

    The manifest must say ``complete`` for this rvegen version, its scene must
    be the realisation's (same key), every stage must be done (a stage whose
    certificate failed is marked failed) and every file must match its checksum.
    """
    from rvegen.errors import InputError
    from rvegen.folder import read_manifest, verify_files
    from rvegen.sweep.spec import realisation_key

    try:
        manifest = read_manifest(out)
        if manifest is None or manifest.get("state") != "complete":
            return False
        tables = (manifest.get("scene") or {}).get("tables")
        if not isinstance(tables, dict) or realisation_key(tables) != key:
            return False
        stages = manifest.get("stages", {})
        wanted = ["pack"] + (["mesh"] if "mesh" in tables else []) + \
                 (["report"] if "report" in tables else [])
        if any(stages.get(s, {}).get("status") != "done" for s in wanted):
            return False
        verify_files(out, sorted(manifest["files"]))
    except InputError:
        return False
    return True


def row_from_folder(out: Path, task: dict[str, Any], status: str,
                    error: str | None = None) -> dict[str, Any]:
    """The results row of a realisation: its axes, status, stage seconds and scalar metrics."""
    row: dict[str, Any] = {"realisation": task["name"], "seed": task["seed"], **task["axes"],
                           "status": status, "error": error}
    metrics_path, mesh_path = out / "metrics.json", out / "mesh.json"
    metrics: dict[str, Any] = {}
    if metrics_path.is_file():
        try:
            metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            metrics = {}
    timings = metrics.get("timings", {})
    for stage in _STAGE_SECONDS:
        row[f"seconds_{stage}"] = timings.get(stage)
    if metrics:
        row["certified"] = bool(metrics.get("certificate", {}).get("ok"))
        row.update(_flatten(metrics, "", {"scene", "timings", "certificate", "mesh",
                                          "rvegen_version", "method", "seed"}))
    if mesh_path.is_file():
        try:
            report = json.loads(mesh_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            report = {}
        row.update(_flatten(report, "mesh.", {"timings", "box", "periodic", "files", "effects",
                                              "expected_phase_volumes", "analytic_phase_volumes",
                                              "straightened_volume_bound", "phase_names",
                                              "certificate", "warnings"}))
        row["mesh.certified"] = bool(report.get("certificate", {}).get("ok"))
        row["seconds_mesh"] = report.get("seconds", row.get("seconds_mesh"))
    return row
