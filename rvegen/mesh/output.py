"""Write a meshed RVE: ``mesh.<ext>`` per format, ``surface.<ext>`` for BEM, ``mesh.json``.

:func:`write_mesh` writes into the folder it is given; the pipeline gives it
the mesh stage's staging folder (:class:`rvegen.folder.RunFolder`), which is
moved into place only when every file is complete, so a failure leaves no
half-written mesh and keeps whatever an earlier stage wrote.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from rvegen.io import write_json
from rvegen.mesh.abaqus import write_inp
from rvegen.mesh.mesher import MeshResult

__all__ = ["write_mesh", "FILE_NAMES"]

#: format -> (file name of the volume mesh, meshio format name)
FILE_NAMES = {"msh": ("mesh.msh", "gmsh"), "msh22": ("mesh.v22.msh", "gmsh22"),
              "vtu": ("mesh.vtu", "vtu"), "xdmf": ("mesh.xdmf", "xdmf"),
              "inp": ("mesh.inp", "abaqus")}


def _surface_name(fmt: str) -> str:
    return FILE_NAMES[fmt][0].replace("mesh", "surface", 1)


def _write_meshio(mesh: Any, path: Path, fmt: str) -> None:
    import meshio

    if fmt == "xdmf":
        meshio.xdmf.write(str(path), mesh, data_format="XML")
    elif fmt in ("msh", "msh22"):  # meshio's ASCII MSH writer mangles numpy 2 scalars
        meshio.write(str(path), mesh, file_format=FILE_NAMES[fmt][1], binary=True)
    else:
        meshio.write(str(path), mesh, file_format=FILE_NAMES[fmt][1])


def _gmsh_tags(mesh: Any) -> Any:
    """meshio's MSH writer wants physical and geometrical tags on every block."""
    import numpy as np

    for key, source in (("gmsh:physical", "phase"), ("gmsh:geometrical", "particle")):
        mesh.cell_data[key] = [np.asarray(block, dtype=int) + (1 if key == "gmsh:physical" else 2)
                               for block in mesh.cell_data[source]]
    return mesh


def _title(report: dict[str, Any]) -> str:
    from rvegen._version import __version__

    return (f"rvegen {__version__} RVE: {report.get('n_elements')} elements, order "
            f"{report.get('order')}, phases " + ", ".join(report.get("phase_names", [])))


def _surface_inp(surface: Any, path: Path) -> None:
    """The BEM surface as shell elements (S3, S6), an ELSET per particle and per box face."""
    from rvegen.mesh.abaqus import set_name

    block = surface.cells[0]
    kind = {"triangle": "S3", "triangle6": "S6"}[block.type]
    particle = np.asarray(surface.cell_data["particle"][0])
    face = np.asarray(surface.cell_data["box_face"][0])
    lines = ["*HEADING", "rvegen BEM surface: interfaces and box faces", "*NODE, NSET=NALL"]
    lines += [f"{i}, {x:.12g}, {y:.12g}, {z:.12g}" for i, (x, y, z)
              in enumerate(np.asarray(surface.points), start=1)]
    lines.append(f"*ELEMENT, TYPE={kind}, ELSET=SURFACE")
    lines += [f"{e}, " + ", ".join(str(int(v) + 1) for v in row)
              for e, row in enumerate(block.data, start=1)]
    ids = np.arange(1, len(block.data) + 1)
    groups = {f"PARTICLE_{int(p)}": ids[particle == p] for p in np.unique(particle) if p >= 0}
    names = ("XMIN", "XMAX", "YMIN", "YMAX", "ZMIN", "ZMAX")
    groups |= {names[int(f)]: ids[face == f] for f in np.unique(face) if 0 <= f < 6}
    for name, members in groups.items():
        lines.append(f"*ELSET, ELSET={set_name(name)}")
        lines += [", ".join(str(int(v)) for v in members[k:k + 8])
                  for k in range(0, len(members), 8)]
    path.write_text("\n".join(lines) + "\n")


def write_mesh(result: MeshResult, out: str | os.PathLike,
               report: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write every requested format and the report; returns the paths by role."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    extracted = result.extracted
    volume = extracted.volume_mesh()
    with_sets = extracted.volume_mesh(with_sets=True, names=result.names)
    surface = extracted.surface_mesh()
    for fmt in result.spec.formats:
        name = FILE_NAMES[fmt][0]
        if fmt in result.msh:
            (out / name).write_bytes(result.msh[fmt])
        elif fmt == "msh22":
            _write_meshio(extracted.gmsh_mesh(), out / name, fmt)
        elif fmt == "inp":
            report_ = report if report is not None else result.report
            paths = write_inp(out / name, extracted.points, extracted.volume_type,
                              extracted.volume_cells, extracted.phase,
                              ["matrix", *(result.names or [])], np.array(report_["box"]),
                              np.array(report_["periodic"]), title=_title(report_))
            for extra in paths[1:]:
                written[extra.name] = extra
        else:
            _write_meshio(with_sets if fmt == "inp" else volume, out / name, fmt)
        written[f"mesh.{fmt}"] = out / name
        if fmt == "inp":
            _surface_inp(surface, out / _surface_name(fmt))
        else:
            surface_mesh = _gmsh_tags(extracted.surface_mesh()) if fmt.startswith("msh") \
                else surface
            _write_meshio(surface_mesh, out / _surface_name(fmt), fmt)
        written[f"surface.{fmt}"] = out / _surface_name(fmt)
    write_json(out / "mesh.json", report if report is not None else result.report)
    written["report"] = out / "mesh.json"
    return written
