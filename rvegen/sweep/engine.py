"""Run a sweep's realisations on Dask distributed and keep its results table.

Without a scheduler address a ``LocalCluster`` is started with one
single-threaded worker process per core (or ``workers``) and shut down at the
end; with one, the cluster there is used as it is (its workers need rvegen and
the output folder on a shared file system).

The table ``DIR/results.csv`` lists every realisation from the start
(``pending``) and is rewritten, atomically, each time a result arrives.
Statuses: ``ok`` (run now, every stage done and certified), ``cached`` (found
complete and certified from an earlier run of the same scene and rvegen
version: nothing recomputed), ``failed`` (``error`` says why; the sweep goes
on), ``pending`` (not finished yet; what a killed client leaves) and
``skipped`` (not finished when the sweep was interrupted).
"""

from __future__ import annotations

import csv
import io
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rvegen.sweep.spec import Realisation, SweepSpec, load_sweep
from rvegen.sweep.task import ROWS, complete, row_from_folder, run_realisation

__all__ = ["sweep", "run_sweep", "jobqueue_cluster", "RESULTS", "JOBQUEUE_CLUSTERS"]

RESULTS = "results.csv"
#: how often a line of progress is printed when stderr is not a terminal
LOG_EVERY = 30.0


def _task(spec: SweepSpec, realisation: Realisation, out: Path,
          isolate: bool = True) -> dict[str, Any]:
    return {"isolate": isolate, "name": realisation.name, "key": realisation.key,
            "seed": realisation.seed,
            "axes": realisation.axis_text(), "overrides": realisation.overrides,
            "scene": str(spec.scene), "out": str(out / realisation.name), "sweep_dir": str(out)}


def _saved_row(out: Path, task: dict[str, Any]) -> dict[str, Any] | None:
    """The row a task saved when it finished (None: none, or not for this key)."""
    from rvegen.io import read_json

    saved = out / ROWS / f"{task['name']}.json"
    if not saved.is_file():
        return None
    try:
        document = read_json(saved, "sweep row")
        if document.get("key") == task["key"]:
            return dict(document["row"])
    except Exception:  # noqa: BLE001 - an unreadable row counts as none
        pass
    return None


def _cached_row(out: Path, task: dict[str, Any]) -> dict[str, Any] | None:
    """The row of a realisation already complete in ``out`` (None: it must run)."""
    folder = Path(task["out"])
    if not complete(folder, task["key"]):
        return None
    row = _saved_row(out, task)
    if row is None:
        row = row_from_folder(folder, task, "ok")
        row.update({"seconds": math.nan, "peak_memory_mb": math.nan})
    row.update({"status": "cached", "error": None})
    return row


def write_results(path: Path, rows: list[dict[str, Any]], first: list[str]) -> None:
    """``results.csv`` atomically: the columns in ``first``, then the rest sorted."""
    from rvegen.io import write_text

    seen: set[str] = set(first)
    rest: list[str] = []
    for row in rows:
        for key in row:
            if key not in seen:
                seen.add(key)
                rest.append(key)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=first + sorted(rest), extrasaction="ignore",
                            lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v)
                         for k, v in row.items()})
    write_text(path, buffer.getvalue())


class _Progress:
    """A bar of realisations done / failed / running on a terminal, a line now and then off one."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled
        self.done = self.failed = self.running = 0
        self.bar = None
        self.last = time.monotonic()
        if enabled and total and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="realisation", file=sys.stderr, dynamic_ncols=True)

    def update(self, done: int = 0, failed: int = 0, running: int | None = None) -> None:
        self.done += done
        self.failed += failed
        if running is not None:
            self.running = running
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(done + failed)
            self.bar.set_postfix(done=self.done, failed=self.failed, running=self.running)
        elif time.monotonic() - self.last >= LOG_EVERY or self.done + self.failed == self.total:
            self.last = time.monotonic()
            print(f"sweep: {self.done + self.failed}/{self.total} finished, {self.failed} failed, "
                  f"{self.running} running", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


#: dask-jobqueue's cluster class for each batch system a configuration file may name
JOBQUEUE_CLUSTERS = {"slurm": "SLURMCluster", "pbs": "PBSCluster", "sge": "SGECluster",
                     "lsf": "LSFCluster", "oar": "OARCluster", "htcondor": "HTCondorCluster",
                     "moab": "MoabCluster"}


def _jobqueue_document(path: str | os.PathLike, jobs: int) -> tuple[dict[str, Any], str]:
    """The configuration in a dask-jobqueue file and the batch system it names, checked."""
    import yaml

    from rvegen.errors import InputError

    try:
        document = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"--jobqueue '{path}': not a readable YAML file ({exc})") from exc
    table = document.get("jobqueue") if isinstance(document, dict) else None
    systems = list(table) if isinstance(table, dict) else []
    if len(systems) != 1 or systems[0] not in JOBQUEUE_CLUSTERS:
        raise InputError(f"--jobqueue '{path}': expected a table 'jobqueue' naming one batch "
                         f"system of {', '.join(JOBQUEUE_CLUSTERS)}, got {systems}")
    if jobs < 1:
        raise InputError(f"--jobs: expected a count of at least 1, got {jobs}")
    try:
        import dask_jobqueue  # noqa: F401
    except ImportError as exc:
        raise InputError("--jobqueue needs dask-jobqueue (pip install 'rvegen[hpc]')") from exc
    return document, systems[0]


def jobqueue_cluster(path: str | os.PathLike, jobs: int = 1) -> Any:
    """A dask-jobqueue cluster from a configuration file, scaled to ``jobs`` batch jobs.

    The file is dask's own configuration (``jobqueue: slurm: cores: ...``) and
    names exactly one batch system; its settings take precedence over the
    user's dask configuration. The scheduler runs in this process; the workers
    run in the batch jobs and need rvegen and the sweep's folder.
    """
    import dask
    import dask_jobqueue

    document, system = _jobqueue_document(path, jobs)
    dask.config.update(dask.config.config, document, priority="new")
    cluster = getattr(dask_jobqueue, JOBQUEUE_CLUSTERS[system])()
    cluster.scale(jobs=jobs)
    return cluster


def _client(scheduler: str | None, workers: int | None, jobqueue: str | os.PathLike | None,
            jobs: int) -> tuple[Any, Any]:
    import logging

    from distributed import Client, LocalCluster

    if scheduler is not None:
        return Client(scheduler), None
    if jobqueue is not None:
        cluster = jobqueue_cluster(jobqueue, jobs)
        return Client(cluster), cluster
    cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                           processes=True, dashboard_address=":0", silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_sweep(spec: SweepSpec, out: str | os.PathLike, *, scheduler: str | None = None,
              workers: int | None = None, jobqueue: str | os.PathLike | None = None,
              jobs: int = 1, isolate: bool = True, progress: bool = True,
              say: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Run every realisation not already complete; returns the rows (see :func:`sweep`)."""
    from rvegen.errors import InputError
    from rvegen.folder import take_lock

    if workers is not None and workers < 1:
        raise InputError(f"--workers: expected a count of at least 1, got {workers}")
    if jobqueue is not None:
        _jobqueue_document(jobqueue, jobs)  # a bad file or count is refused before any work
    realisations = spec.realisations()  # every scene validated before anything is written
    out = Path(out).resolve()
    lock = take_lock(out, f"rvegen sweep {spec.source or ''}".strip())  # one sweep at a time
    try:
        return _run(spec, out, realisations, scheduler, workers, jobqueue, jobs, isolate,
                    progress, say)
    finally:
        lock.close()


def _run(spec: SweepSpec, out: Path, realisations: list[Realisation], scheduler: str | None,
         workers: int | None, jobqueue: str | os.PathLike | None, jobs: int, isolate: bool,
         progress: bool, say: Callable[[str], None] | None) -> list[dict[str, Any]]:
    from rvegen.io import write_json

    write_json(out / "sweep.json", {
        "sweep": str(spec.source) if spec.source else None, "text": spec.text,
        "scene": str(spec.scene), "seeds": spec.seeds, "axes": spec.axes,
        "realisations": [{"name": r.name, "key": r.key, "seed": r.seed,
                          "values": r.values, "overrides": r.overrides} for r in realisations]})
    first = ["realisation", "seed", *spec.axes, "status", "error", "seconds",
             "seconds_pack", "seconds_analyse", "seconds_check", "seconds_mesh", "peak_memory_mb"]
    tasks = [_task(spec, r, out, isolate) for r in realisations]
    rows: list[dict[str, Any]] = []
    todo: list[int] = []
    for index, task in enumerate(tasks):
        cached = _cached_row(out, task)
        if cached is None:
            todo.append(index)
            # a row saved by an earlier run of this realisation is not this run's
            (out / ROWS / f"{task['name']}.json").unlink(missing_ok=True)
            cached = {"realisation": task["name"], "seed": task["seed"], **task["axes"],
                      "status": "pending", "error": None}
        rows.append(cached)
    results = out / RESULTS
    write_results(results, rows, first)
    tell = say or (lambda text: None)
    tell(f"sweep: {len(tasks)} realisations, {len(tasks) - len(todo)} already complete, "
         f"{len(todo)} to run")
    if not todo:
        _finish(out, spec, rows)
        return rows
    client, cluster = _client(scheduler, workers, jobqueue, jobs)
    bar = _Progress(len(todo), progress)
    futures: dict[Any, int] = {}
    try:
        link = getattr(client, "dashboard_link", None)
        tell(f"sweep: Dask scheduler {client.scheduler.address}"
             + (f", dashboard {link}" if link and _has_dashboard() else
                ", no dashboard (pip install bokeh for one)"))
        from distributed import as_completed

        for index in todo:
            future = client.submit(run_realisation, tasks[index], key=f"rvegen-{tasks[index]['name']}",
                                   pure=False)
            futures[future] = index
        finished = as_completed(futures, with_results=False)
        last_poll = 0.0
        for future in finished:
            # the future leaves ``futures`` only once its row is recorded: an interrupt
            # before that finds it there and reads its row from the folder
            index = futures[future]
            try:
                row = future.result()
            except Exception as exc:  # noqa: BLE001 - a task that Dask gave up on is a failed row
                row = row_from_folder(Path(tasks[index]["out"]), tasks[index], "failed",
                                      f"{type(exc).__name__}: {exc}")
            rows[index] = row
            del futures[future]
            write_results(results, rows, first)
            running = None
            if not futures:
                running = 0
            elif time.monotonic() - last_poll > 1.0:
                last_poll = time.monotonic()
                running = sum(len(v) for v in client.processing().values())
            bar.update(done=int(row["status"] == "ok"), failed=int(row["status"] != "ok"),
                       running=running)
    except BaseException:
        for future, index in futures.items():
            future.cancel()
            finished_row = _saved_row(out, tasks[index])  # done, its result not yet read
            if finished_row is not None:
                rows[index] = finished_row
                continue
            rows[index]["status"] = "skipped"
            rows[index]["error"] = "the sweep was interrupted before it finished"
        write_results(results, rows, first)
        raise
    finally:
        bar.close()
        client.close()
        if cluster is not None:
            cluster.close()
    _finish(out, spec, rows)
    return rows


def _has_dashboard() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def _finish(out: Path, spec: SweepSpec, rows: list[dict[str, Any]]) -> None:
    from rvegen.sweep.report import write_report

    write_report(out, spec, rows)


def sweep(path: str | os.PathLike, out: str | os.PathLike, *, scheduler: str | None = None,
          workers: int | None = None, jobqueue: str | os.PathLike | None = None, jobs: int = 1,
          isolate: bool = True, progress: bool = False) -> Any:
    """Run a sweep file into ``out``; returns ``results.csv`` as a pandas DataFrame.

    ``scheduler`` is a running Dask scheduler's address; ``jobqueue`` a
    dask-jobqueue configuration file whose cluster is started with ``jobs``
    batch jobs (:func:`jobqueue_cluster`); with neither, a local cluster of
    ``workers`` processes (default: one per core). ``isolate = False`` runs
    each realisation inside its worker's process rather than as a child
    ``rvegen run`` (faster for realisations of a second or two).

    Each realisation is a complete run folder ``out/<realisation>/``; a rerun
    skips those already complete and certified (status ``cached``). See
    docs/sweeps.md for the sweep file.

    Examples
    --------
    >>> import rvegen  # doctest: +SKIP
    >>> table = rvegen.sweep("examples/sweeps/box_size.toml", "sweep-out")  # doctest: +SKIP
    >>> table.groupby("container.size")["packing_density"].mean()  # doctest: +SKIP
    """
    import pandas as pd

    run_sweep(load_sweep(path), out, scheduler=scheduler, workers=workers, jobqueue=jobqueue,
              jobs=jobs, isolate=isolate, progress=progress)
    return pd.read_csv(Path(out) / RESULTS)
