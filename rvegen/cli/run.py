"""``rvegen run SCENE --out DIR``: every stage the scene asks for."""

from __future__ import annotations

import argparse
import sys

from rvegen.cli.common import add_scene_arguments, report_line, run_scene


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = commands.add_parser("run", help="every stage the scene asks for",
                                 description=__doc__)
    add_scene_arguments(parser)


def execute(args: argparse.Namespace) -> int:
    """Run the pipeline; one line of results on stdout."""
    document = run_scene(args)
    if not args.quiet:
        print(report_line(document))
        print(f"wrote {args.out}/packing.npz and {args.out}/metrics.json")
        if "mesh" in document:
            mesh = document["mesh"]
            for warning in mesh.get("warnings", []):
                print(f"warning: {warning}", file=sys.stderr)
            print(f"mesh: {mesh['n_elements']} elements, volume fraction "
                  f"{mesh['volume_fraction'].get('meshed', float('nan')):.4f} meshed / "
                  f"{mesh['volume_fraction']['cad']:.4f} exact, certificate "
                  f"{'PASS' if mesh['certificate_ok'] else 'FAIL'}; " + ", ".join(mesh["files"]))
    return 0
