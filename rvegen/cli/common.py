"""Pieces the subcommands share: scene arguments and a progress display."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any


def add_scene_arguments(parser: argparse.ArgumentParser) -> None:
    """``SCENE``, ``--out`` and ``--set`` as every scene-driven subcommand takes them."""
    parser.add_argument("scene", metavar="SCENE", help="scene file (TOML)")
    parser.add_argument("-o", "--out", metavar="DIR", required=True, help="output folder")
    parser.add_argument("--set", metavar="TABLE.KEY=VALUE", action="append", default=[],
                        dest="overrides",
                        help="override one scene entry, value in TOML syntax "
                             "(for example packing.trials=4 or population.0.radius=1.5); "
                             "may be repeated")
    parser.add_argument("--quiet", action="store_true", help="no progress display")


#: seconds between two progress lines off a terminal (batch logs)
LOG_EVERY = 30.0


class _Log:
    """One line on stderr now and then, for a log file rather than a terminal."""

    def __init__(self, every: float = LOG_EVERY):
        import time

        self.started = self.last = time.perf_counter()
        self.every = every

    def __call__(self, text: str) -> None:
        import time

        now = time.perf_counter()
        if now - self.last >= self.every:
            self.last = now
            print(f"  [{now - self.started:7.1f} s] {text}", file=sys.stderr, flush=True)


class Progress:
    """A deposition progress bar on a terminal (tqdm); off a terminal a line every 30 s;
    silent with --quiet."""

    def __init__(self, quiet: bool, label: str = "placed"):
        self.bar = None
        self.log: _Log | None = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(desc=label, unit=" spheres", file=sys.stderr, leave=False)
        elif not quiet:
            self.log = _Log()

    def callback(self) -> Callable[[int, int], None] | None:
        """The function the generator calls after each batch (None when silent)."""
        bar, log = self.bar, self.log
        if log is not None:
            def line(placed: int, rejected_in_a_row: int) -> None:
                log(f"pack: {placed} spheres placed")

            return line
        if bar is None:
            return None

        def update(placed: int, rejected_in_a_row: int) -> None:
            bar.update(placed - bar.n)
            bar.set_postfix(rejected_in_a_row=rejected_in_a_row, refresh=False)

        return update

    def close(self) -> None:
        """Remove the bar."""
        if self.bar is not None:
            self.bar.close()


class StartProgress:
    """The optimiser's starts as a bar on a terminal (start k of K, best volume); silent otherwise."""

    def __init__(self, quiet: bool, starts: int):
        self.bar = None
        self.log: _Log | None = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(desc="optimise", total=starts, unit=" starts", file=sys.stderr, leave=False)
        elif not quiet:
            self.log = _Log()

    def callback(self) -> Callable[[int, int, float | None, str], None] | None:
        """The function the optimiser calls as each start begins (None when silent)."""
        bar, log = self.bar, self.log
        if log is not None:
            def line(start: int, starts: int, best: float | None, name: str) -> None:
                shown = "-" if best is None else f"{best:.6g}"
                log(f"optimise: start {start + 1} of {starts} ({name}), best volume {shown}")

            return line
        if bar is None:
            return None

        def update(start: int, starts: int, best: float | None, name: str) -> None:
            bar.update(start - bar.n)
            bar.set_postfix(start=name, best="-" if best is None else f"{best:.6g}", refresh=True)

        return update

    def close(self) -> None:
        """Remove the bar."""
        if self.bar is not None:
            self.bar.close()


def stage_printer(quiet: bool) -> Callable[[str], None] | None:
    """Print each meshing phase on stderr (a terminal or a log: they are few); None when quiet."""
    if quiet:
        return None
    started = __import__("time").perf_counter()

    def say(stage: str) -> None:
        elapsed = __import__("time").perf_counter() - started
        print(f"  mesh [{elapsed:6.1f} s] {stage}", file=sys.stderr, flush=True)

    return say


def run_scene(args: argparse.Namespace, stages: tuple[str, ...] | None = None) -> dict:
    """Load the scene with its overrides and run it with progress on a terminal.

    ``stages = ("pack",)`` keeps only packing (``rvegen pack``); None runs all the
    scene asks for.
    """
    import dataclasses

    from rvegen.pipeline import run
    from rvegen.scene import load_scene

    scene = load_scene(args.scene, args.overrides)
    if stages is not None and "pack" in stages and len(stages) == 1:
        scene = dataclasses.replace(scene, mesh=None, report=False)
    command = " ".join(["rvegen", args.command, str(args.scene), "--out", str(args.out),
                        *(f"--set {item}" for item in args.overrides)])
    options: dict[str, Any] = {"command": command, "overrides": list(args.overrides)}
    if scene.packing.method == "optimize":
        starts = StartProgress(args.quiet, scene.packing.starts)
        try:
            return run(scene, args.out, None, stage_printer(args.quiet), starts.callback(),
                       **options)
        finally:
            starts.close()
    progress = Progress(args.quiet)
    try:
        return run(scene, args.out, progress.callback(), stage_printer(args.quiet), **options)
    finally:
        progress.close()


def report_line(document: dict) -> str:
    """One-line summary of a metrics document."""
    cert = "certified" if document["certificate"]["ok"] else "CERTIFICATE FAILED"
    if document.get("method") == "optimize":
        box = " x ".join(f"{v:.5g}" for v in document["box"][1])
        return (f"{document['n_particles']} particles in {box} = {document['box_volume']:.6g}, "
                f"density {document['packing_density']:.4f}, solver {document['solver_status']}, "
                f"{cert}, pack {document['timings']['pack']:.2f} s")
    return (f"{document['n_particles']} particles, density {document['packing_density']:.4f} "
            f"(bulk {document['bulk_density']:.4f}), mean coordination "
            f"{document['mean_coordination']:.3f}, {cert}, "
            f"pack {document['timings']['pack']:.2f} s")
