"""``rvegen check FILE``: an independent certificate of a packing or a mesh; exit 1 if it fails.

A mesh (``mesh.msh``, ``mesh.vtu``, ...) is checked against the ``mesh.json`` beside it.
"""

from __future__ import annotations

import argparse


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = commands.add_parser("check", help="certify a packing.npz or a mesh (exit 1 if it fails)",
                                 description=__doc__)
    parser.add_argument("file", metavar="FILE", help="packing.npz, or a mesh file written by rvegen mesh")
    parser.add_argument("--overlap-tolerance", type=float, default=None, metavar="TOL",
                        help="largest overlap allowed: for a bed relative to the smaller radius "
                             "(default 1e-9; a stepped-rolling bed needs 2 x (r_max/r_min) x step_angle), "
                             "for an optimised packing relative to the median bounding radius (default 1e-6)")


def execute(args: argparse.Namespace) -> int:
    """Print the certificate; 0 when every check passes, 1 otherwise."""
    from rvegen.errors import InputError
    from rvegen.packing import load_packing
    from rvegen.verify import certify

    if not str(args.file).endswith(".npz"):
        from rvegen.verify_mesh import certify_mesh_file

        certificate = certify_mesh_file(args.file)
        print(certificate.summary())
        return 0 if certificate.ok else 1
    options = {}
    if args.overlap_tolerance is not None:
        if not args.overlap_tolerance >= 0:
            raise InputError(f"--overlap-tolerance: expected a number >= 0, got {args.overlap_tolerance}")
        options["overlap_tolerance"] = args.overlap_tolerance
    certificate = certify(load_packing(args.file), **options)
    print(certificate.summary())
    return 0 if certificate.ok else 1
