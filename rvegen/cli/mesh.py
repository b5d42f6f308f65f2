"""``rvegen mesh PACKING --out DIR``: a conforming, periodic tetrahedral mesh of the RVE.

The packing is certified first (overlaps, containment; a bed's stability is
not needed to mesh it); one that fails is refused unless ``--force``, which meshes it anyway and records so
in ``mesh.json`` and ``run.json``. When ``PACKING`` is the packing of the run
in ``DIR`` (the same file, by checksum), the mesh joins that run and replaces
its mesh and report; otherwise ``DIR`` gets a new run that holds the mesh.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = commands.add_parser("mesh", help="mesh a packing.npz: DIR/mesh.<ext>, "
                                 "DIR/surface.<ext>, DIR/mesh.json", description=__doc__)
    parser.add_argument("packing", metavar="PACKING", help="packing.npz")
    parser.add_argument("-o", "--out", metavar="DIR", required=True, help="output folder")
    parser.add_argument("--scene", metavar="SCENE", help="scene whose [mesh] and [limits] to use")
    parser.add_argument("--set", metavar="mesh.KEY=VALUE", action="append", default=[],
                        dest="overrides",
                        help="override one [mesh] or [limits] entry (TOML value)")
    parser.add_argument("--force", action="store_true",
                        help="mesh a packing that fails its certificate (recorded in mesh.json)")
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")


def _spec(args: argparse.Namespace):  # noqa: ANN202
    import tomllib

    from rvegen.errors import SceneError
    from rvegen.limits import parse_limits
    from rvegen.mesh.spec import parse_mesh
    from rvegen.scene import apply_overrides

    raw: dict = {}
    if args.scene:
        try:
            with open(args.scene, "rb") as handle:
                raw = tomllib.load(handle)
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise SceneError(str(args.scene), f"a readable TOML scene ({exc})") from exc
    for item in args.overrides:
        if not item.startswith(("mesh.", "limits.")):
            raise SceneError(item.split("=")[0], "an override of a [mesh] or [limits] entry "
                             "(mesh.KEY=VALUE, limits.KEY=VALUE)")
    raw = apply_overrides({"mesh": raw.get("mesh", {}), "limits": raw.get("limits", {})},
                          args.overrides)
    return parse_mesh(raw["mesh"]), parse_limits(raw["limits"])


def execute(args: argparse.Namespace) -> int:
    """Certify, mesh, write, certify the mesh."""
    import shutil

    from rvegen.cli.common import stage_printer
    from rvegen.errors import InputError
    from rvegen.folder import RunFolder, sha256
    from rvegen.io import read_json
    from rvegen.limits import check_mesh
    from rvegen.packing import load_packing
    from rvegen.pipeline import mesh_stage, metrics_with_mesh
    from rvegen.verify import certify

    spec, limits = _spec(args)
    source = Path(args.packing)
    packing = load_packing(source)
    if packing.n == 0:
        raise InputError(f"packing file '{source}' holds no particles: nothing to mesh")
    tolerance = packing.extras.get("overlap_tolerance")
    options: dict[str, Any] = {} if tolerance is None or packing.is_bodies else {
        "overlap_tolerance": float(tolerance)}
    if not packing.is_bodies:  # a mesh needs no overlap and every sphere inside, not a stable bed
        options["stability"] = False
    certificate = certify(packing, **options)
    if not certificate.ok and not args.force:
        raise InputError(f"packing file '{source}' fails its certificate ("
                         + "; ".join(certificate.failures)[:300]
                         + "); mesh it anyway with --force")
    check_mesh(packing, spec, limits)
    out = Path(args.out)
    digest = sha256(source)
    inside = out.is_dir() and source.resolve() == (out / "packing.npz").resolve()
    command = " ".join(["rvegen mesh", str(source), "--out", str(out),
                        *(f"--set {item}" for item in args.overrides)]
                       + (["--force"] if args.force else []))
    with RunFolder(out, command=command, join={"packing.npz": digest},
                   inputs={"packing": {"path": str(source.resolve()), "sha256": digest}}) as folder:
        extra = {}
        if not folder.joined and inside:  # a packing with no run of ours around it: keep it
            with folder.stage("pack", "adopted") as staging:
                shutil.copy2(source, staging / "packing.npz")
        elif folder.joined and "metrics.json" in folder.manifest["files"]:  # type: ignore[index]
            metrics = read_json(out / "metrics.json")
            extra = {"metrics.json": lambda report: metrics_with_mesh(metrics, report)}
        forced = {} if certificate.ok else {
            "forced": True, "packing_certificate_failures": certificate.failures}
        report = mesh_stage(packing, spec, out, packing.population_names,
                            stage_printer(args.quiet), folder, extra, forced)
    for warning in report.get("warnings", []):
        print(f"warning: {warning}", file=sys.stderr)
    if not args.quiet:
        q = report["quality"]["minSICN"]
        print(f"{report['n_elements']} elements ({report['n_nodes']} nodes), volume fraction "
              f"{report['volume_fraction'].get('meshed', float('nan')):.4f} meshed / "
              f"{report['volume_fraction']['cad']:.4f} exact, SICN min {q['min']:.3f} "
              f"median {q['median']:.3f}, {report['seconds']:.1f} s; files: "
              + ", ".join(report["files"]))
    return 0
