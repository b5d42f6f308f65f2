"""Independent certificate of an RVE mesh, from the mesh file alone (read with meshio).

Checks, each separate from the mesher's own bookkeeping:

- ``positive_volumes``: no inverted or zero-volume tetrahedron (signed volume
  of the corner tetrahedron above ``FLAT_VOLUME`` times its longest edge cubed,
  so that one flat to rounding counts as flat; for quadratic elements also
  ``det J > 0`` at the corners, the edge midpoints and the five points of a
  degree-3 rule);
- ``box_volume``: the elements fill the box exactly (flat faces, so to
  rounding), which rules out holes and overlaps;
- ``conformity``: every element face is shared by exactly two elements, or
  lies on a box face; so inclusions and matrix share their interfaces node
  for node;
- ``periodic``: every node on a periodic face has its partner on the opposite
  face within ``1e-9`` of the box size;
- ``phase_volumes`` (when the expected volumes are known, from ``mesh.json``):
  the meshed volume of each phase is within the stated relative tolerance.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from rvegen.errors import InputError
from rvegen.rows import unique_rows
from rvegen.verify import Certificate

__all__ = ["certify_mesh", "certify_mesh_file", "tetra_volumes", "element_volumes"]

_TETRA = ("tetra", "tetra10")


#: degree-3 rule on the reference tetrahedron (Stroud T3:3-1): barycentric points, weights
_RULE_POINTS = np.array([[0.25, 0.25, 0.25, 0.25]] + [
    [0.5 if i == k else 1.0 / 6.0 for i in range(4)] for k in range(4)])
_RULE_WEIGHTS = np.array([-4.0 / 5.0] + [9.0 / 20.0] * 4) / 6.0
#: where the sign of det J is checked: the rule's points, the corners and the edge midpoints
#: (det J of a quadratic tetrahedron is a cubic; an element inverted at a corner, where
#: curving does most harm, can keep det J > 0 at every interior rule point)
_SIGN_POINTS = np.concatenate([_RULE_POINTS, np.eye(4), np.array(
    [[0.5 if i in (a, b) else 0.0 for i in range(4)]
     for a, b in ((0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3))])])
#: VTK/meshio tetra10 edge nodes 4..9 join these vertices
_EDGES = [(0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3)]


def _quadratic_jacobians(points: NDArray, cells: NDArray, at: NDArray = _RULE_POINTS) -> NDArray:
    """``det J`` of quadratic tetrahedra at barycentric points ``at`` (default: the
    five points of the degree-3 rule)."""
    out = np.empty((len(cells), len(at)))
    grad_l = np.array([[-1.0, -1.0, -1.0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])  # dL_k / dxi
    for q, lam in enumerate(at):
        dn = np.zeros((10, 3))
        for i in range(4):
            dn[i] = (4.0 * lam[i] - 1.0) * grad_l[i]
        for e, (a, b) in enumerate(_EDGES):
            dn[4 + e] = 4.0 * (lam[a] * grad_l[b] + lam[b] * grad_l[a])
        jac = np.einsum("cnj,nk->cjk", points[cells], dn)
        out[:, q] = np.linalg.det(jac)
    return out


def element_volumes(points: NDArray, cells: NDArray) -> tuple[NDArray, NDArray]:
    """Volumes of linear or quadratic tetrahedra, and the smallest ``det J`` of each."""
    if cells.shape[1] == 4:
        volumes = tetra_volumes(points, cells)
        return volumes, 6.0 * volumes
    jacobians = _quadratic_jacobians(points, cells, _SIGN_POINTS)
    return jacobians[:, :len(_RULE_WEIGHTS)] @ _RULE_WEIGHTS, jacobians.min(axis=1)


def _phase_from_sets(mesh: Any, names: list[str]) -> None:
    """Abaqus files carry phases as element sets named after them: make them cell data."""
    from rvegen.mesh.abaqus import set_name

    phase = [np.full(len(mesh.cells[k].data), -1, dtype=np.int64) for k in range(len(mesh.cells))]
    by_upper = {key.upper(): key for key in mesh.cell_sets}
    for index, name in enumerate(names):
        key = by_upper.get(set_name(name), by_upper.get(name.replace(" ", "_").upper()))
        for k, members in enumerate(mesh.cell_sets.get(key, []) if key else []):
            if members is not None and len(members):
                phase[k][np.asarray(members, dtype=np.int64)] = index
    mesh.cell_data["phase"] = phase
    mesh.cell_data["particle"] = [np.full_like(p, -1) for p in phase]


def _phase_from_physical(mesh: Any, names: list[str]) -> None:
    """MSH 2.2 carries phases as physical groups named after them ($PhysicalNames)."""
    tag_of = {name: int(value[0]) for name, value in mesh.field_data.items() if int(value[1]) == 3}
    phase_of_tag = {tag_of[name]: index for index, name in enumerate(names) if name in tag_of}
    phase, particle = [], []
    for k, block in enumerate(mesh.cells):
        tags = np.asarray(mesh.cell_data["gmsh:physical"][k], dtype=np.int64)
        phase.append(np.array([phase_of_tag.get(int(t), -1) for t in tags], dtype=np.int64)
                     if block.type in _TETRA else np.full(len(tags), -1, dtype=np.int64))
        particle.append(np.full(len(tags), -1, dtype=np.int64))
    mesh.cell_data["phase"] = phase
    mesh.cell_data["particle"] = particle


def _volume_cells(mesh: Any, names: list[str] | None = None
                  ) -> tuple[NDArray[np.int64], dict[str, NDArray[np.int64]]]:
    blocks = [(k, b) for k, b in enumerate(mesh.cells) if b.type in _TETRA]
    if not blocks:
        raise InputError("the mesh holds no tetrahedra")
    cells = np.concatenate([b.data for _, b in blocks]).astype(np.int64)
    if "phase" not in mesh.cell_data and mesh.cell_sets and names:
        _phase_from_sets(mesh, names)
    if "phase" not in mesh.cell_data and "gmsh:physical" in mesh.cell_data and names:
        _phase_from_physical(mesh, names)
    data = {}
    for key in ("phase", "particle"):
        if key not in mesh.cell_data:
            raise InputError(f"the mesh has no '{key}' cell data")
        data[key] = np.concatenate([np.asarray(mesh.cell_data[key][k]) for k, _ in blocks]
                                   ).astype(np.int64)
    return cells, data


#: a corner tetrahedron whose volume is at most this times its longest edge cubed is flat:
#: rounding leaves 1e-15 on one whose four nodes lie in one plane, and no solver can invert it
FLAT_VOLUME = 1e-12


def _flat(points: NDArray[np.float64], corner: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Corner tetrahedra that are inverted or flat (see :data:`FLAT_VOLUME`)."""
    return _flat_kernel(np.ascontiguousarray(points, dtype=np.float64),
                        np.ascontiguousarray(corner, dtype=np.int64), FLAT_VOLUME)


@njit(cache=True)
def _flat_kernel(points: NDArray[np.float64], corner: NDArray[np.int64],
                 ratio: float) -> NDArray[np.bool_]:
    out = np.empty(corner.shape[0], dtype=np.bool_)
    edge = np.empty((6, 3))
    for e in range(corner.shape[0]):
        a, b, c, d = corner[e, 0], corner[e, 1], corner[e, 2], corner[e, 3]
        longest = 0.0
        k = 0
        for i, j in ((a, b), (a, c), (a, d), (b, c), (b, d), (c, d)):
            length = 0.0
            for x in range(3):
                edge[k, x] = points[j, x] - points[i, x]
                length += edge[k, x] * edge[k, x]
            longest = max(longest, length)
            k += 1
        u, v, w = edge[0], edge[1], edge[2]
        volume = (u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
                  + u[2] * (v[0] * w[1] - v[1] * w[0])) / 6.0
        out[e] = volume <= ratio * longest * np.sqrt(longest)
    return out


def tetra_volumes(points: NDArray[np.float64], cells: NDArray[np.int64]) -> NDArray[np.float64]:
    """Signed volumes of the (corner) tetrahedra."""
    a = points[cells[:, 1]] - points[cells[:, 0]]
    b = points[cells[:, 2]] - points[cells[:, 0]]
    c = points[cells[:, 3]] - points[cells[:, 0]]
    return np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0


def _conformity(points: NDArray, cells: NDArray, box: NDArray, tol: float) -> tuple[bool, dict]:
    faces = np.concatenate([cells[:, [1, 2, 3]], cells[:, [0, 2, 3]], cells[:, [0, 1, 3]],
                            cells[:, [0, 1, 2]]])
    faces.sort(axis=1)
    unique, _, counts = unique_rows(faces, points.shape[0])
    single = unique[counts == 1]
    on_box = np.zeros(len(single), dtype=bool)
    for axis in range(3):
        for side in (0, 1):
            on_box |= np.all(np.abs(points[single, axis] - box[side, axis]) <= tol, axis=1)
    bad_single = int(np.sum(~on_box))
    over = int(np.sum(counts > 2))
    return bad_single == 0 and over == 0, {"faces_unmatched": bad_single,
                                          "faces_shared_by_more_than_two": over,
                                          "boundary_faces": int(len(single))}


def _periodic(points: NDArray, box: NDArray, periodic: NDArray, tol: float) -> tuple[bool, dict]:
    from scipy.spatial import cKDTree

    unmatched = {}
    for axis in np.flatnonzero(periodic):
        low = points[np.abs(points[:, axis] - box[0, axis]) <= tol]
        high = points[np.abs(points[:, axis] - box[1, axis]) <= tol]
        shift = np.zeros(3)
        shift[axis] = box[1, axis] - box[0, axis]
        if len(low) != len(high):
            unmatched["xyz"[axis]] = abs(len(low) - len(high)) or 1
            continue
        if not len(low):
            continue
        distance, _ = cKDTree(high).query(low + shift)
        unmatched["xyz"[axis]] = int(np.sum(distance > tol))
    return all(v == 0 for v in unmatched.values()), {"periodic_unmatched": unmatched}


def certify_mesh(mesh: Any, box: NDArray[np.float64], periodic: NDArray[np.bool_],
                 expected_volumes: dict[str, float] | None = None,
                 volume_tolerance: float = 0.05, phase_names: list[str] | None = None
                 ) -> Certificate:
    """Certify a meshio mesh of the RVE ``box``.

    ``expected_volumes`` maps a phase index (as a string) to its exact volume;
    each meshed phase volume must be within ``volume_tolerance`` (relative).
    """
    box = np.asarray(box, dtype=np.float64)
    points = np.asarray(mesh.points, dtype=np.float64)
    cells, data = _volume_cells(mesh, phase_names)
    used = np.unique(cells)
    if used.size < points.shape[0]:  # nodes in no element (an INP's reference nodes)
        remap = np.full(points.shape[0], -1, dtype=np.int64)
        remap[used] = np.arange(used.size)
        points, cells = points[used], remap[cells]
    size = float(np.max(box[1] - box[0]))
    tol = 1e-9 * size
    volumes, smallest_jacobian = element_volumes(points, cells)
    corner = cells[:, :4]
    certificate = Certificate(ok=True)
    certificate.details["n_elements"] = int(len(cells))
    certificate.details["min_volume"] = float(volumes.min())
    bad = np.flatnonzero(_flat(points, corner) | (smallest_jacobian <= 0))
    n_bad = int(len(bad))
    certificate.checks["positive_volumes"] = n_bad == 0
    if n_bad:
        where = "; ".join(str(np.round(points[corner[e]].mean(axis=0), 4).tolist())
                          for e in bad[:3])
        certificate.failures.append(f"positive_volumes: {n_bad} inverted or flat element(s), "
                                    f"the first at {where}")
    total, box_volume = float(volumes.sum()), float(np.prod(box[1] - box[0]))
    volume_error = abs(total - box_volume) / box_volume
    certificate.details["volume_error"] = volume_error
    certificate.checks["box_volume"] = volume_error < 1e-9
    if not certificate.checks["box_volume"]:
        certificate.failures.append(f"box_volume: elements fill {total:.12g}, the box is "
                                    f"{box_volume:.12g}")
    ok, details = _conformity(points, corner, box, tol)
    certificate.checks["conformity"] = ok
    certificate.details.update(details)
    if not ok:
        certificate.failures.append(f"conformity: {details}")
    ok, details = _periodic(points, box, np.asarray(periodic, dtype=bool), tol)
    certificate.checks["periodic"] = ok
    certificate.details.update(details)
    if not ok:
        certificate.failures.append(f"periodic: nodes without partner {details}")
    phases = {str(int(p)): float(volumes[data["phase"] == p].sum()) for p in np.unique(data["phase"])}
    certificate.details["phase_volumes"] = phases
    if expected_volumes:
        errors = {p: abs(phases.get(p, 0.0) - v) / v for p, v in expected_volumes.items() if v > 0}
        certificate.details["phase_volume_errors"] = errors
        certificate.checks["phase_volumes"] = all(e <= volume_tolerance for e in errors.values())
        if not certificate.checks["phase_volumes"]:
            certificate.failures.append(f"phase_volumes: relative errors {errors} exceed "
                                        f"{volume_tolerance}")
    certificate.ok = all(certificate.checks.values())
    return certificate


def _check_report(report: dict[str, Any], where: Path) -> None:
    """The entries of ``mesh.json`` the mesh check reads, each of the type it needs."""
    def bad(entry: str, expected: str) -> InputError:
        got = report.get(entry)
        return InputError(f"'{where}': entry '{entry}' expected {expected}, got {str(got)[:60]!r}")

    box = report.get("box")
    try:
        corners = np.asarray(box, dtype=np.float64)
    except (TypeError, ValueError):
        corners = np.zeros(0)
    if corners.shape != (2, 3) or not np.all(np.isfinite(corners)) or not np.all(
            corners[1] > corners[0]):
        raise bad("box", "the lower and upper corners [[x, y, z], [x, y, z]]")
    periodic = report.get("periodic")
    if not (isinstance(periodic, list) and len(periodic) == 3
            and all(isinstance(v, bool) for v in periodic)):
        raise bad("periodic", "three booleans")
    tolerance = report.get("volume_tolerance")
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or not tolerance > 0:
        raise bad("volume_tolerance", "a positive number")
    volumes = report.get("expected_phase_volumes")
    if volumes is not None and not (isinstance(volumes, dict) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in volumes.values())):
        raise bad("expected_phase_volumes", "a table of phase volumes")
    names = report.get("phase_names")
    if names is not None and not (isinstance(names, list) and all(isinstance(v, str) for v in names)):
        raise bad("phase_names", "a list of names")


def certify_mesh_file(path: str | Path, report: dict[str, Any] | None = None,
                      volume_tolerance: float | None = None) -> Certificate:
    """Certify a mesh file; the box, periodicity and exact volumes come from ``mesh.json``."""
    import meshio

    path = Path(path)
    if report is None:
        report_path = path.with_name("mesh.json")
        if not report_path.is_file():
            raise InputError(f"'{report_path}' not found: the mesh check needs the report "
                             "written beside the mesh")
        from rvegen.io import read_json

        report = read_json(report_path)
        _check_report(report, report_path)
    try:
        mesh = meshio.read(path)
    except Exception as exc:  # meshio raises many kinds
        raise InputError(f"cannot read mesh '{path}': {exc}") from exc
    tolerance = volume_tolerance if volume_tolerance is not None else report["volume_tolerance"]
    return certify_mesh(mesh, np.array(report["box"]), np.array(report["periodic"]),
                        report.get("expected_phase_volumes"), tolerance,
                        report.get("phase_names"))
