"""``rvegen pack SCENE --out DIR``: the packing and its metrics."""

from __future__ import annotations

import argparse

from rvegen.cli.common import add_scene_arguments, report_line, run_scene


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = commands.add_parser("pack", help="pack the scene: DIR/packing.npz, DIR/metrics.json",
                                 description=__doc__)
    add_scene_arguments(parser)


def execute(args: argparse.Namespace) -> int:
    """Pack, measure, certify; write both files (the scene's other stages are skipped)."""
    document = run_scene(args, stages=("pack",))
    if not args.quiet:
        print(report_line(document))
    return 0
