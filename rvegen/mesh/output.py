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
from rvegen.mesh.abaqus import write_inp, write_surface_inp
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


def write_mesh(result: MeshResult, out: str | os.PathLike,
               report: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write every requested format and the report; returns the paths by role."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    extracted = result.extracted
    volume = extracted.volume_mesh()
    surface = extracted.surface_mesh()
    for fmt in result.spec.formats:
        name = FILE_NAMES[fmt][0]
        if fmt in result.msh:  # msh and msh22, written by gmsh itself
            (out / name).write_bytes(result.msh[fmt])
        elif fmt == "inp":
            report_ = report if report is not None else result.report
            paths = write_inp(out / name, extracted.points, extracted.volume_type,
                              extracted.volume_cells, extracted.phase,
                              result.phase_labels, np.array(report_["box"]),
                              np.array(report_["periodic"]), title=_title(report_))
            for extra in paths[1:]:
                written[extra.name] = extra
        else:
            _write_meshio(volume, out / name, fmt)
        written[f"mesh.{fmt}"] = out / name
        if fmt == "inp":
            write_surface_inp(out / _surface_name(fmt), surface)
        else:
            surface_mesh = _gmsh_tags(extracted.surface_mesh()) if fmt.startswith("msh") \
                else surface
            _write_meshio(surface_mesh, out / _surface_name(fmt), fmt)
        written[f"surface.{fmt}"] = out / _surface_name(fmt)
    write_json(out / "mesh.json", report if report is not None else result.report)
    written["report"] = out / "mesh.json"
    return written
