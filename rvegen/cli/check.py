"""``rvegen check FILE``: an independent certificate of a packing or a mesh; exit 1 if it fails.

A mesh (``mesh.msh``, ``mesh.vtu``, ...) is checked against the ``mesh.json`` beside it.
In a run folder, the file (and its ``mesh.json``) must be the run's own, as
``run.json`` lists them: a file left from an earlier run or changed since is
refused (exit 2). A stepped-rolling bed is checked against the overlap bound
its ``packing.npz`` states, and the summary says so.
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
    from pathlib import Path

    from rvegen.errors import InputError
    from rvegen.folder import verify_files
    from rvegen.packing import load_packing
    from rvegen.verify import certify

    path = Path(args.file)
    if not path.is_file():
        raise InputError(f"'{path}' does not exist")
    if not str(args.file).endswith(".npz"):
        from rvegen.verify_mesh import certify_mesh_file

        verify_files(path.parent, [path.name, "mesh.json"], required=False)
        certificate = certify_mesh_file(path)
        print(certificate.summary())
        return 0 if certificate.ok else 1
    verify_files(path.parent, [path.name], required=False)
    options: dict[str, float] = {}
    packing = load_packing(path)
    stated = packing.extras.get("overlap_tolerance")
    if args.overlap_tolerance is not None:
        if not args.overlap_tolerance >= 0:
            raise InputError(f"--overlap-tolerance: expected a number >= 0, got {args.overlap_tolerance}")
        options["overlap_tolerance"] = args.overlap_tolerance
    elif stated is not None and not packing.is_bodies:
        options["overlap_tolerance"] = float(stated)  # type: ignore[arg-type]
    certificate = certify(packing, **options)  # type: ignore[arg-type]
    print(certificate.summary())
    if "overlap_tolerance" in options and args.overlap_tolerance is None:
        print(f"  (overlaps up to {options['overlap_tolerance']:.3g} of the smaller radius allowed: the bound "
              "stated by the packing, made with rolling = 'step')")
    return 0 if certificate.ok else 1
