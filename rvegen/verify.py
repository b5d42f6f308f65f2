"""Independent geometric certificate of a packing: overlap, containment, stability.

The certificate re-derives every property from the packed arrays alone and
shares no code with the generators, so a bug in a generator cannot hide
itself. Only sphere packings can be certified in this version.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import nnls

from rvegen.errors import InputError
from rvegen.neighbours import neighbour_pairs
from rvegen.packing import Packing

__all__ = ["Certificate", "certify", "certify_spheres"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
_SHOWN = 10  # indices listed in details and messages
_GRAVITY_RESIDUAL = 1e-6
_LAMBDA_FLOOR = -1e-9
_AXES = "xyz"


@dataclass
class Certificate:
    """Outcome of a certificate.

    Attributes
    ----------
    ok
        True when every check passed.
    checks
        Check name (``no_overlap``, ``inside``, ``stable``) to its verdict.
    details
        The numbers behind the verdicts (largest overlap and its pair,
        unstable spheres, centres outside the cell, ...).
    failures
        One human-readable line per failed check.
    """

    ok: bool
    checks: dict[str, bool] = field(default_factory=dict)
    details: dict[str, object] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """A short report: the verdict, then one line per check with its key number."""
        what = (f"{self.details['n_elements']} elements" if "n_elements" in self.details
                else f"{self.details.get('n_spheres', 0)} spheres")
        lines = [f"certificate: {'PASS' if self.ok else 'FAIL'} ({what})"]
        for name, passed in self.checks.items():
            lines.append(f"  {name:<11} {'PASS' if passed else 'FAIL'}  {_key_number(name, self)}")
        return "\n".join(lines)


def _as_dict(value: object) -> dict:
    return value if isinstance(value, dict) else {}


def _key_number(name: str, certificate: Certificate) -> str:
    d = certificate.details
    if name == "no_overlap":
        pair = f", pair {d['worst_pair']}" if d.get("worst_pair") is not None else ""
        return f"max overlap {d['max_overlap']:.3g} of the smaller radius{pair}"
    if name == "inside":
        return f"{d['n_outside']} outside the container {d['outside_indices']}"
    if name == "stable":
        return (f"{d['n_unstable']} unstable {d['unstable_indices']}, "
                f"{d['n_on_floor']} on the floor")
    mesh_lines = {
        "positive_volumes": lambda: f"smallest element volume {d['min_volume']:.3g}",
        "box_volume": lambda: f"relative volume error {d['volume_error']:.2g}",
        "conformity": lambda: (f"{d['faces_unmatched']} unmatched faces, "
                               f"{d['boundary_faces']} on the box"),
        "periodic": lambda: f"nodes without partner {d['periodic_unmatched']}",
        "phase_volumes": lambda: "relative errors " + ", ".join(
            f"phase {k}: {e:.2%}" for k, e in _as_dict(d.get("phase_volume_errors")).items()),
    }
    return mesh_lines[name]() if name in mesh_lines else ""


def certify(packing: Packing, **kw: object) -> Certificate:
    """Certify a packing; dispatches on the particle kinds.

    Parameters
    ----------
    packing
        The packing to check.
    **kw
        Options of :func:`certify_spheres`.

    Raises
    ------
    InputError
        For a packing that holds anything but spheres.
    """
    if not packing.is_spheres:
        kinds = sorted(set(packing.kind.tolist()))
        raise InputError("only sphere packings can be certified in this version; packing key "
                         f"'kind' holds {kinds} (0 is a sphere)")
    return certify_spheres(packing, **kw)  # type: ignore[arg-type]


def certify_spheres(
    packing: Packing,
    *,
    overlap_tolerance: float = 1e-9,
    contact_tolerance: float = 1e-6,
    stability: bool = True,
    check_top: bool = True,
) -> Certificate:
    """Check that no spheres overlap, all lie in the box and each one rests stably.

    Parameters
    ----------
    packing
        A sphere packing; rows in placement order when ``stability`` is set.
    overlap_tolerance
        Largest overlap ``r_i + r_j - |c_i - c_j|`` accepted, relative to
        ``min(r_i, r_j)``; also the penetration accepted at a wall, relative
        to the sphere's radius.
    contact_tolerance
        Largest surface gap, relative to the smaller radius, that counts as a
        contact (a support) in the stability check.
    stability
        Check that each sphere rests on the floor or on earlier spheres.
    check_top
        Require every centre below the top plane (``c_z <= z_hi``); spheres
        may be cut by it. With False the top of the box is open.

    Returns
    -------
    Certificate
        Checks ``no_overlap``, ``inside`` and (with ``stability``) ``stable``.

    Notes
    -----
    Distances are minimum-image distances on periodic axes. Stability is the
    static equilibrium of a frictionless sphere under gravity, the criterion
    of the drop-and-roll method (Visscher & Bolsterli 1972; Zhou, Zhang &
    Chen 2009, Fig. 2): sphere ``i`` is stable when it touches the floor, or
    when ``e_z = sum_j lambda_j n_ij`` with ``lambda_j >= 0`` over the earlier
    spheres ``j < i`` it touches, ``n_ij = (c_i - c_j) / |c_i - c_j|``, and
    the floor is the plane ``z = box[0, 2]``. For three supports below the
    sphere this holds exactly when the centre's projection lies in the
    triangle of the supports' projections (the paper's test). Spheres with three supports are
    solved in one batched 3x3 system; the others, and any the batch rejects,
    by non-negative least squares (accepted at a residual below 1e-6). A
    sphere balanced on one sphere directly below it, or in a groove exactly
    above the line of two supports, is an (unstable) equilibrium and passes.
    """
    if overlap_tolerance < 0 or contact_tolerance < 0:
        raise ValueError("tolerances must not be negative")
    radius = packing.radius
    reach = 2.0 * float(radius.max(initial=0.0)) * (1.0 + max(overlap_tolerance,
                                                             contact_tolerance))
    first, second, separation = neighbour_pairs(packing.center, packing.box,
                                                packing.periodic, reach)
    smaller = np.minimum(radius[first], radius[second])
    relative_gap = (np.linalg.norm(separation, axis=1) - radius[first] - radius[second]) / smaller
    results = [_check_overlap(first, second, relative_gap, overlap_tolerance),
               _check_inside(packing, overlap_tolerance, check_top)]
    if stability:
        touching = relative_gap <= contact_tolerance
        results.append(_check_stable(packing, second[touching], separation[touching],
                                     first[touching], contact_tolerance))
    certificate = Certificate(ok=True, details={"n_spheres": packing.n,
                                                "n_close_pairs": int(first.size)})
    for name, passed, details, failure in results:
        certificate.checks[name] = passed
        certificate.details.update(details)
        if not passed:
            certificate.failures.append(failure)
    certificate.ok = all(certificate.checks.values())
    return certificate


def _check_overlap(
    first: IntArray, second: IntArray, relative_gap: FloatArray, tolerance: float
) -> tuple[str, bool, dict[str, object], str]:
    overlap = -relative_gap
    bad = int(np.sum(overlap > tolerance))
    worst = int(np.argmax(overlap)) if overlap.size else -1
    has_worst = worst >= 0 and overlap[worst] > 0
    pair = [int(first[worst]), int(second[worst])] if has_worst else None
    largest = float(overlap[worst]) if has_worst else 0.0
    details: dict[str, object] = {"max_overlap": largest, "worst_pair": pair, "n_overlapping_pairs": bad}
    failure = (f"no_overlap: {bad} pair(s) overlap by more than {tolerance:g} of the smaller "
               f"radius; spheres {pair} overlap by {largest:.3e}")
    return "no_overlap", bad == 0, details, failure


def _outside_mask(packing: Packing, tolerance: float, check_top: bool) -> NDArray[np.bool_]:
    center, radius = packing.center, packing.radius[:, None]
    lo, hi, periodic = packing.box[0], packing.box[1], packing.periodic
    slack = tolerance * radius
    below = np.where(periodic, center < lo, center - radius < lo - slack)
    above = np.where(periodic, center >= hi, center + radius > hi + slack)
    if not periodic[2]:
        above[:, 2] = (center[:, 2] > hi[2]) & check_top
    return below | above


def _check_inside(
    packing: Packing, tolerance: float, check_top: bool
) -> tuple[str, bool, dict[str, object], str]:
    outside = _outside_mask(packing, tolerance, check_top)
    rows = np.flatnonzero(outside.any(axis=1))
    shown = [int(k) for k in rows[:_SHOWN]]
    details = {"n_outside": int(rows.size), "outside_indices": shown}
    where = ", ".join(f"{k} ({''.join(_AXES[a] for a in np.flatnonzero(outside[k]))})"
                      for k in shown)
    failure = (f"inside: {rows.size} sphere(s) outside the container (periodic axes: centre "
               f"in [lo, hi); walls: whole sphere; top: centre); first: {where}")
    return "inside", rows.size == 0, details, failure


def _check_stable(
    packing: Packing, later: IntArray, separation: FloatArray, earlier: IntArray,
    contact_tolerance: float,
) -> tuple[str, bool, dict[str, object], str]:
    radius, bottom = packing.radius, packing.center[:, 2] - packing.radius
    supported = bottom <= packing.box[0, 2] + contact_tolerance * radius
    n_on_floor = int(supported.sum())
    distinct = later != earlier  # a sphere touching its own image is not a support
    later, separation = later[distinct], separation[distinct]
    # separation points from `later`'s image to `earlier`: the normal on `later` is its negative
    normal = -separation / np.linalg.norm(separation, axis=1)[:, None]
    order = np.argsort(later, kind="stable")
    later, normal = later[order], normal[order]
    count = np.bincount(later, minlength=packing.n)
    start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    supported |= _balanced_three(normal, start, (count == 3) & ~supported)
    for k in np.flatnonzero((count > 0) & ~supported):
        supported[k] = _balanced(normal[start[k]:start[k] + count[k]])
    unstable = np.flatnonzero(~supported)
    shown = [int(k) for k in unstable[:_SHOWN]]
    details = {"n_unstable": int(unstable.size), "unstable_indices": shown,
               "n_on_floor": n_on_floor}
    failure = (f"stable: {unstable.size} sphere(s) neither on the floor nor balanced by the "
               f"earlier spheres they touch; first: {shown}")
    return "stable", unstable.size == 0, details, failure


def _balanced_three(
    normal: FloatArray, start: IntArray, candidate: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """Spheres with three supports whose unique weights are all non-negative."""
    accepted = np.zeros(candidate.size, dtype=bool)
    spheres = np.flatnonzero(candidate)
    if spheres.size == 0:
        return accepted
    matrices = normal[start[spheres][:, None] + np.arange(3)].transpose(0, 2, 1)
    regular = np.abs(np.linalg.det(matrices)) > 1e-9
    spheres, matrices = spheres[regular], matrices[regular]
    gravity = np.broadcast_to(np.array([0.0, 0.0, 1.0])[:, None], (spheres.size, 3, 1))
    weights = np.linalg.solve(matrices, gravity)[..., 0]
    accepted[spheres[np.all(weights >= _LAMBDA_FLOOR, axis=1)]] = True
    return accepted


def _balanced(normals: FloatArray) -> bool:
    """True when ``e_z`` is a non-negative combination of the contact normals."""
    _, residual = nnls(normals.T, np.array([0.0, 0.0, 1.0]))
    return bool(residual < _GRAVITY_RESIDUAL)
