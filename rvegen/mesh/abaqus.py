"""Abaqus / CalculiX input written for the solvers, not through meshio.

``mesh.inp`` holds, in the keywords both Abaqus and CalculiX read:

- ``*NODE`` (``NSET=NALL``), coordinates with 12 significant digits (CalculiX
  reads at most 20 characters a field; meshio's 17-digit floats overflow it);
- ``*ELEMENT, TYPE=C3D4`` or ``C3D10``, one block and one ``ELSET`` per phase,
  named ``MATRIX`` and the populations' names (upper case, non-alphanumerics
  as ``_``), and ``ELSET=EALL`` for all;
- ``*NSET`` per box face: ``XMIN``, ``XMAX``, ``YMIN``, ``YMAX``, ``ZMIN``, ``ZMAX``;
- three reference nodes ``REFX``, ``REFY``, ``REFZ`` (one node each, outside
  the box) that carry the jump of the field across the periodic axes.

Where the box is periodic, ``mesh.equations.heat.inp`` (temperature, DOF 11)
and ``mesh.equations.elastic.inp`` (displacements, DOFs 1-3) hold one
``*EQUATION`` per node on a maximum face: ``u(p) - u(p0) - sum U_a = 0``, with
``p0`` the node ``p`` maps to on the minimum faces (a node on an edge or a
corner maps through every periodic axis it lies on, to one master: no node
depends twice) and ``U_a`` the degree of freedom of ``REF<a>`` for each axis
``a`` crossed. So a prescribed ``U_a`` is the jump of temperature (or
displacement) across the cell along ``a``: ``*BOUNDARY`` on ``REFX`` with the
macroscopic gradient times ``Lx``, and the reaction at ``REFX`` is the total
flux (force) through the ``x`` faces. This is the standard periodic-boundary
form for homogenisation; the decks in ``examples/calculix/`` use it.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["write_inp", "write_surface_inp", "periodic_masters", "set_name"]

_TYPES = {"tetra": "C3D4", "tetra10": "C3D10"}
_FACES = ("XMIN", "XMAX", "YMIN", "YMAX", "ZMIN", "ZMAX")
_PER_LINE = 8


def set_name(label: str) -> str:
    """A set name Abaqus and CalculiX accept: letters, digits and ``_``, upper case, <= 80."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", label).upper() or "SET"
    if not name[0].isalpha():
        name = "P_" + name
    return name[:80]


def _lines(values: NDArray[np.int64], per_line: int = _PER_LINE) -> str:
    rows = [", ".join(str(int(v)) for v in values[k:k + per_line])
            for k in range(0, len(values), per_line)]
    return "\n".join(rows) + ("\n" if rows else "")


def _node_lines(points: NDArray[np.float64], first: int = 1) -> str:
    """``id, x, y, z`` per node, 12 significant digits (CalculiX reads 20 characters a field)."""
    return "".join(f"{i}, {x:.12g}, {y:.12g}, {z:.12g}\n"
                   for i, (x, y, z) in enumerate(points, start=first))


def _element_lines(cells: NDArray[np.int64], first: int = 1) -> str:
    """``id, node, node, ...`` per element, 1-based nodes."""
    return "".join(f"{e}, " + ", ".join(str(int(v)) for v in row + 1) + "\n"
                   for e, row in enumerate(cells, start=first))


def face_nodes(points: NDArray[np.float64], box: NDArray[np.float64],
               tol: float) -> dict[str, NDArray[np.int64]]:
    """0-based indices of the nodes on each box face."""
    found = {}
    for axis in range(3):
        for side, name in ((0, _FACES[2 * axis]), (1, _FACES[2 * axis + 1])):
            found[name] = np.flatnonzero(np.abs(points[:, axis] - box[side, axis]) <= tol)
    return found


def periodic_masters(points: NDArray[np.float64], box: NDArray[np.float64],
                     periodic: NDArray[np.bool_], tol: float
                     ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """Dependent nodes, their masters and the axes each one crosses (0-based indices).

    A node on the maximum face of a periodic axis depends on its image on the
    minimum faces of every periodic axis whose maximum face it lies on.
    """
    from scipy.spatial import cKDTree

    size = box[1] - box[0]
    on_max = np.zeros((points.shape[0], 3), dtype=bool)
    for axis in range(3):
        if periodic[axis]:
            on_max[:, axis] = np.abs(points[:, axis] - box[1, axis]) <= tol
    slaves = np.flatnonzero(on_max.any(axis=1))
    images = points[slaves] - on_max[slaves] * size
    distance, masters = cKDTree(points).query(images)
    if slaves.size and float(distance.max()) > tol:
        worst = int(np.argmax(distance))
        raise ValueError(f"node {int(slaves[worst])} on a periodic face has no partner within "
                         f"{tol:g} (nearest {float(distance[worst]):.3g})")
    return slaves, masters.astype(np.int64), on_max[slaves]


def _equations(slaves: NDArray[np.int64], masters: NDArray[np.int64], crossed: NDArray[np.bool_],
               refs: list[int], dofs: tuple[int, ...]) -> str:
    out = ["** rvegen: periodic constraints u(slave) - u(master) - U(REF axis) = 0"]
    for dof in dofs:
        out.append("*EQUATION")
        for slave, master, axes in zip(slaves + 1, masters + 1, crossed):
            terms = [(int(slave), 1.0), (int(master), -1.0)]
            terms += [(refs[a], -1.0) for a in range(3) if axes[a]]
            out.append(str(len(terms)))
            flat = [f"{node}, {dof}, {coefficient:g}" for node, coefficient in terms]
            out += [", ".join(flat[k:k + 4]) for k in range(0, len(flat), 4)]
    return "\n".join(out) + "\n"


def write_inp(path: str | Path, points: NDArray[np.float64], cell_type: str,
              cells: NDArray[np.int64], phase: NDArray[np.int64], labels: list[str],
              box: NDArray[np.float64], periodic: NDArray[np.bool_],
              title: str = "rvegen RVE") -> list[Path]:
    """Write ``path`` (and, when periodic, its two equation files); returns the paths written."""
    path = Path(path)
    box = np.asarray(box, dtype=np.float64)
    periodic = np.asarray(periodic, dtype=bool)
    tol = 1e-7 * float(np.max(box[1] - box[0]))
    n = points.shape[0]
    refs = [n + 1, n + 2, n + 3]
    outside = box[1] + 0.1 * (box[1] - box[0])
    parts = [f"*HEADING\n{title}\n",
             "** box " + " ".join(f"{v:.12g}" for v in box.ravel())
             + "; periodic " + " ".join("xyz"[a] for a in range(3) if periodic[a]) + "\n",
             "*NODE, NSET=NALL\n"]
    # the reference nodes in the same block: some readers (meshio) take one *NODE block
    references = outside + np.outer(np.arange(3), [1.0, 0.0, 0.0])  # REF a at x + a
    parts.append(_node_lines(np.vstack([points, references])))
    parts.append("*NSET, NSET=REFNODES\n" + ", ".join(str(r) for r in refs) + "\n")
    for a, name in enumerate(("REFX", "REFY", "REFZ")):
        parts.append(f"*NSET, NSET={name}\n{refs[a]}\n")
    element_type = _TYPES[cell_type]
    names = []
    next_id = 1
    for p in np.unique(phase):
        label = labels[p] if p < len(labels) else f"phase_{p}"
        name = set_name(label)
        names.append(name)
        rows = cells[phase == p]
        parts.append(f"*ELEMENT, TYPE={element_type}, ELSET={name}\n")
        parts.append(_element_lines(rows, next_id))
        next_id += len(rows)
    parts.append("*ELSET, ELSET=EALL\n" + ", ".join(names) + "\n")
    for name, nodes in face_nodes(points, box, tol).items():
        parts.append(f"*NSET, NSET={name}\n" + _lines(nodes + 1))
    path.write_text("".join(parts))
    written = [path]
    if periodic.any():
        slaves, masters, crossed = periodic_masters(points, box, periodic, tol)
        for kind, dofs in (("heat", (11,)), ("elastic", (1, 2, 3))):
            target = path.with_name(f"{path.stem}.equations.{kind}.inp")
            target.write_text(_equations(slaves, masters, crossed, refs, dofs))
            written.append(target)
    return written


def write_surface_inp(path: str | Path, surface: Any) -> Path:
    """The BEM surface (a meshio mesh of ``extract.surface_mesh``) as shell elements
    ``S3``/``S6`` in ``ELSET=SURFACE``, with an ``ELSET`` per particle (``PARTICLE_<k>``)
    and per box face."""
    path = Path(path)
    block = surface.cells[0]
    kind = {"triangle": "S3", "triangle6": "S6"}[block.type]
    particle = np.asarray(surface.cell_data["particle"][0])
    face = np.asarray(surface.cell_data["box_face"][0])
    ids = np.arange(1, len(block.data) + 1)
    groups = {f"PARTICLE_{int(p)}": ids[particle == p] for p in np.unique(particle) if p >= 0}
    groups |= {_FACES[int(f)]: ids[face == f] for f in np.unique(face) if 0 <= f < 6}
    parts = ["*HEADING\nrvegen BEM surface: interfaces and box faces\n*NODE, NSET=NALL\n",
             _node_lines(np.asarray(surface.points)),
             f"*ELEMENT, TYPE={kind}, ELSET=SURFACE\n", _element_lines(block.data)]
    parts += [f"*ELSET, ELSET={set_name(name)}\n" + _lines(members)
              for name, members in groups.items()]
    path.write_text("".join(parts))
    return path
