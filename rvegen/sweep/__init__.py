"""Ensembles and parameter sweeps of RVEs on Dask distributed (``rvegen sweep``).

A sweep file names a base scene, its seeds and the entries to vary
(:mod:`rvegen.sweep.spec`); each realisation runs as one Dask task into its
own run folder (:mod:`rvegen.sweep.task`); the client keeps ``results.csv``
and writes ``report.html`` (:mod:`rvegen.sweep.engine`,
:mod:`rvegen.sweep.report`). Importing this package loads no Dask: the engine
does when a sweep runs.
"""

from __future__ import annotations

from typing import Any

from rvegen.sweep.spec import Realisation, SweepSpec, load_sweep, parse_sweep

__all__ = ["sweep", "run_sweep", "load_sweep", "parse_sweep", "SweepSpec", "Realisation"]


def sweep(path: Any, out: Any, **options: Any) -> Any:
    """Run a sweep file; a pandas DataFrame of ``results.csv`` (:func:`rvegen.sweep.engine.sweep`)."""
    from rvegen.sweep.engine import sweep as _sweep

    return _sweep(path, out, **options)


def run_sweep(spec: SweepSpec, out: Any, **options: Any) -> list[dict[str, Any]]:
    """Run a parsed sweep; the rows of ``results.csv`` (:func:`rvegen.sweep.engine.run_sweep`)."""
    from rvegen.sweep.engine import run_sweep as _run

    return _run(spec, out, **options)
