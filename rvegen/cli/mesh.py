"""``rvegen mesh PACKING --out DIR``: a conforming, periodic tetrahedral mesh of the RVE."""

from __future__ import annotations

import argparse
import sys


def add_parser(commands: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = commands.add_parser("mesh", help="mesh a packing.npz: DIR/mesh.<ext>, "
                                 "DIR/surface.<ext>, DIR/mesh.json", description=__doc__)
    parser.add_argument("packing", metavar="PACKING", help="packing.npz")
    parser.add_argument("--out", metavar="DIR", required=True, help="output folder")
    parser.add_argument("--scene", metavar="SCENE", help="scene whose [mesh] table to use")
    parser.add_argument("--set", metavar="mesh.KEY=VALUE", action="append", default=[],
                        dest="overrides", help="override one [mesh] entry (TOML value)")
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")


def _spec(args: argparse.Namespace):  # noqa: ANN202
    import tomllib

    from rvegen.errors import SceneError
    from rvegen.mesh.spec import parse_mesh
    from rvegen.scene import apply_overrides

    raw: dict = {}
    if args.scene:
        try:
            with open(args.scene, "rb") as handle:
                raw = tomllib.load(handle)
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise SceneError(str(args.scene), f"a readable TOML scene ({exc})") from exc
    for item in args.overrides:
        if not item.startswith("mesh."):
            raise SceneError(item.split("=")[0], "an override of a [mesh] entry (mesh.KEY=VALUE)")
    raw = apply_overrides({"mesh": raw.get("mesh", {})}, args.overrides)
    return parse_mesh(raw["mesh"])


def execute(args: argparse.Namespace) -> int:
    """Mesh, write, certify."""
    from rvegen.packing import load_packing
    from rvegen.pipeline import mesh_stage

    spec = _spec(args)
    packing = load_packing(args.packing)
    from rvegen.cli.common import stage_printer

    report = mesh_stage(packing, spec, args.out, packing.population_names,
                        stage_printer(args.quiet))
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
