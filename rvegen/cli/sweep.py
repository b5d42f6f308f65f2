"""``rvegen sweep SWEEP.toml --out DIR``: many realisations of a scene on Dask distributed.

The sweep file names a base scene (relative to the file), the seeds and the
entries to vary; realisations are the product. Each runs as ``rvegen run``
into ``DIR/<realisation>/``; ``DIR/results.csv`` gets a row per realisation
as results arrive and ``DIR/report.html`` the statistics. A rerun skips every
realisation already complete and certified. Without ``--scheduler`` a local
cluster with one worker per core is started and shut down.
"""

from __future__ import annotations

import argparse
import sys


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = commands.add_parser("sweep", help="many realisations of a scene on Dask",
                                 description=__doc__)
    parser.add_argument("sweep", metavar="SWEEP", help="sweep file (TOML)")
    parser.add_argument("-o", "--out", required=True, metavar="DIR",
                        help="folder of the realisations, results.csv and report.html")
    parser.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help="a running Dask scheduler (tcp://host:8786); default: a local cluster")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="worker processes of the local cluster (default: one per core)")
    parser.add_argument("--jobqueue", metavar="FILE", default=None,
                        help="a dask-jobqueue configuration (YAML) to start a batch-system cluster "
                             "from (SLURM, PBS, ...): see docs/sweeps.md")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="batch jobs to start with --jobqueue (default 1)")
    parser.add_argument("--in-worker", action="store_true",
                        help="run each realisation inside its worker's process, not as its own "
                             "rvegen run process (saves ~2.5 s of start-up per realisation)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def execute(args: argparse.Namespace) -> int:
    """Run the sweep; exit 1 when a realisation failed (its row says why)."""
    from pathlib import Path

    from rvegen.sweep.engine import RESULTS, run_sweep
    from rvegen.sweep.spec import load_sweep

    spec = load_sweep(args.sweep)
    say = None if args.quiet else (lambda text: print(text, file=sys.stderr, flush=True))
    if args.scheduler is not None and args.jobqueue is not None:
        from rvegen.errors import InputError

        raise InputError("--scheduler and --jobqueue: give one (a running scheduler, or a "
                         "cluster to start)")
    rows = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                     jobqueue=args.jobqueue, jobs=args.jobs, isolate=not args.in_worker,
                     progress=not args.quiet, say=say)
    counts: dict[str, int] = {}
    for row in rows:
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    if not args.quiet:
        print(f"{len(rows)} realisations: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
        print(f"wrote {Path(args.out) / RESULTS} and {Path(args.out) / 'report.html'}")
    return 1 if counts.get("failed") else 0
