"""``rvegen pack SCENE --out DIR``: the packing and its metrics."""

from __future__ import annotations

import argparse

from rvegen.cli.common import Progress, add_scene_arguments, report_line


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = commands.add_parser("pack", help="pack the scene: DIR/packing.npz, DIR/metrics.json",
                                 description=__doc__)
    add_scene_arguments(parser)


def execute(args: argparse.Namespace) -> int:
    """Pack, measure, certify; write both files."""
    from rvegen.pipeline import run
    from rvegen.scene import load_scene

    scene = load_scene(args.scene, args.overrides)
    progress = Progress(args.quiet)
    try:
        document = run(scene, args.out, progress.callback())
    finally:
        progress.close()
    if not args.quiet:
        print(report_line(document))
    return 0
