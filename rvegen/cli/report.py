"""``rvegen report DIR``: ``DIR/report.html`` and its images, from what the pipeline wrote."""

from __future__ import annotations

import argparse


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = commands.add_parser("report", help="DIR/report.html from DIR's packing and mesh",
                                 description=__doc__)
    parser.add_argument("dir", metavar="DIR", help="a folder written by rvegen run/pack/mesh")
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")


def execute(args: argparse.Namespace) -> int:
    """Render the report offscreen."""
    from rvegen.report import build_report

    path = build_report(args.dir)
    if not args.quiet:
        print(f"wrote {path}")
    return 0
