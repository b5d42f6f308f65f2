"""Independent geometric certificate of a packing: overlap, containment, stability.

The certificate re-derives every property from the packed arrays alone and
shares no code with the generators, so a bug in a generator cannot hide
itself. Sphere packings (deposited beds) get overlap, containment and
stability checks; packings of ellipsoids and truncated cones (or any mix) get
overlap and containment checks from support functions (:func:`certify_bodies`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba as nb
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import nnls

from rvegen.errors import InputError
from rvegen.neighbours import counting_sort, neighbour_pairs
from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE, Packing

__all__ = ["Certificate", "certify", "certify_spheres", "certify_bodies", "close_pairs", "pair_images",
           "separations"]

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
        if "n_elements" in self.details:
            what = f"{self.details['n_elements']} elements"
        elif "n_bodies" in self.details:
            what = f"{self.details['n_bodies']} bodies"
        else:
            what = f"{self.details.get('n_spheres', 0)} spheres"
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
        scale = "the typical size" if "size_scale" in d else "the smaller radius"
        return f"max overlap {d['max_overlap']:.3g} of {scale}{pair}"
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


def certify(packing: Packing, *, bodies: bool | None = None, **kw: object) -> Certificate:
    """Certify a packing; dispatches on what it holds.

    A packing of spheres is a deposited bed (:func:`certify_spheres`: overlap,
    containment and stability); a packing with any other body, or an optimised
    one (it has the extra ``box_volume``), is checked body by body from support
    functions (:func:`certify_bodies`: overlap and containment).

    Parameters
    ----------
    packing
        The packing to check.
    bodies
        Force the choice: True for :func:`certify_bodies`, False for
        :func:`certify_spheres`; None decides as above.
    **kw
        Options of the chosen check.

    Raises
    ------
    InputError
        For a bed check of anything but spheres.
    """
    if bodies is None:
        bodies = packing.is_bodies
    if bodies:
        return certify_bodies(packing, **kw)  # type: ignore[arg-type]
    if not packing.is_spheres:
        kinds = sorted(set(packing.kind.tolist()))
        raise InputError("a deposited bed must hold spheres only; packing key "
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
    # a pair is checked when its surface gap is within the larger tolerance of its larger radius
    slack = float(radius.max(initial=0.0)) * max(overlap_tolerance, contact_tolerance)
    first, second, separation = neighbour_pairs(packing.center, packing.box,
                                                packing.periodic, slack, radius=radius)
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
    start, normal = _group_by_sphere(later, np.ascontiguousarray(normal), packing.n)
    count = np.diff(start)
    supported |= _balanced_three(normal, start, (count == 3) & ~supported)
    for k in np.flatnonzero((count > 0) & ~supported):
        supported[k] = _balanced(normal[start[k]:start[k + 1]])
    unstable = np.flatnonzero(~supported)
    shown = [int(k) for k in unstable[:_SHOWN]]
    details = {"n_unstable": int(unstable.size), "unstable_indices": shown,
               "n_on_floor": n_on_floor}
    failure = (f"stable: {unstable.size} sphere(s) neither on the floor nor balanced by the "
               f"earlier spheres they touch; first: {shown}")
    return "stable", unstable.size == 0, details, failure


@nb.njit(cache=True)
def _group_by_sphere(sphere: IntArray, rows: FloatArray, n: int) -> tuple[IntArray, FloatArray]:
    """Rows grouped by their sphere (a counting sort, stable): ``rows[start[k]:start[k + 1]]``
    are sphere ``k``'s."""
    order, start = counting_sort(sphere, n)
    out = np.empty_like(rows)
    for m in range(order.size):
        out[m] = rows[order[m]]
    return start, out


@nb.njit(cache=True)
def _balanced_three(normal: FloatArray, start: IntArray,
                    candidate: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Spheres with three supports whose unique weights are all non-negative.

    Solves ``[n_1 n_2 n_3] w = e_z`` by Cramer's rule; a system with
    ``|det| <= 1e-9`` is left to the caller's least squares, and so is one
    rejected here, so rounding at the boundary can only cost time.
    """
    accepted = np.zeros(candidate.size, dtype=np.bool_)
    for k in range(candidate.size):
        if not candidate[k]:
            continue
        a, b, c = normal[start[k]], normal[start[k] + 1], normal[start[k] + 2]
        bc = (b[0] * c[1] - b[1] * c[0])  # z of b x c: det[e_z b c]
        ca = (c[0] * a[1] - c[1] * a[0])
        ab = (a[0] * b[1] - a[1] * b[0])
        det = (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
               + a[2] * (b[0] * c[1] - b[1] * c[0]))
        if abs(det) <= 1e-9:
            continue
        accepted[k] = bc / det >= _LAMBDA_FLOOR and ca / det >= _LAMBDA_FLOOR \
            and ab / det >= _LAMBDA_FLOOR
    return accepted


def _balanced(normals: FloatArray) -> bool:
    """True when ``e_z`` is a non-negative combination of the contact normals."""
    _, residual = nnls(normals.T, np.array([0.0, 0.0, 1.0]))
    return bool(residual < _GRAVITY_RESIDUAL)


# -- convex bodies ------------------------------------------------------------

def _body_support(packing: Packing, body: IntArray, n: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Exact support ``h(n) = max_{x in K} x . n`` of bodies ``body`` along unit rows of ``n``,
    and a maximiser ``x`` (the gradient of ``h``)."""
    kind = packing.kind[body]
    center = packing.center[body]
    rot = packing.rotation[body]
    dims = packing.dims[body]
    value = np.einsum("ij,ij->i", center, n)
    point = center.copy()
    local = np.einsum("kji,kj->ki", rot, n)  # R^T n
    sphere = kind == SPHERE
    value[sphere] += dims[sphere, 0]
    point[sphere] += dims[sphere, 0, None] * n[sphere]
    ell = kind == ELLIPSOID
    if np.any(ell):
        scaled = dims[ell] * local[ell]
        q = np.linalg.norm(scaled, axis=1)
        value[ell] += q
        point[ell] += np.einsum("kij,kj->ki", rot[ell], dims[ell] * scaled / q[:, None])
    cone = kind == TRUNCATED_CONE
    if np.any(cone):
        axis = rot[cone][:, :, 2]
        na = np.clip(local[cone, 2], -1.0, 1.0)
        lateral = np.sqrt(np.maximum(0.0, 1.0 - na**2))
        radial = n[cone] - na[:, None] * axis
        norm = np.linalg.norm(radial, axis=1)
        unit = np.divide(radial, norm[:, None], out=np.zeros_like(radial), where=norm[:, None] > 1e-300)
        half = 0.5 * dims[cone, 2]
        best_v = np.full(int(cone.sum()), -np.inf)
        best_p = np.zeros((int(cone.sum()), 3))
        for offset, rho in ((-half, dims[cone, 0]), (half, dims[cone, 1])):
            v = offset * na + rho * lateral
            p = offset[:, None] * axis + rho[:, None] * unit
            take = v > best_v
            best_v[take], best_p[take] = v[take], p[take]
        value[cone] += best_v
        point[cone] += best_p
    return value, point


def _margins(packing: Packing, first: IntArray, second: IntArray,
             n: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Separation ``min_B x.n - max_A x.n`` of each pair along ``n``, and its gradient."""
    ha, pa = _body_support(packing, first, n)
    hb, pb = _body_support(packing, second, -n)
    return -hb - ha, pb - pa


def _best_separation(packing: Packing, first: IntArray, second: IntArray, n: FloatArray,
                     good: float, iterations: int = 400) -> tuple[FloatArray, FloatArray]:
    """Projected ascent of the separation over unit directions, pair by pair in parallel."""
    value, grad = _margins(packing, first, second, n)
    step = np.full(first.size, 0.3)
    for _ in range(iterations):
        active = (value < good) & (step > 1e-12)
        if not np.any(active):
            break
        idx = np.flatnonzero(active)
        tangent = grad[idx] - np.einsum("ij,ij->i", grad[idx], n[idx])[:, None] * n[idx]
        tn = np.linalg.norm(tangent, axis=1)
        moving = tn > 1e-14
        step[idx[~moving]] = 0.0
        idx, tangent, tn = idx[moving], tangent[moving], tn[moving]
        trial = n[idx] + step[idx, None] * tangent / tn[:, None]
        trial /= np.linalg.norm(trial, axis=1)[:, None]
        tv, tg = _margins(packing, first[idx], second[idx], trial)
        better = tv > value[idx]
        up, down = idx[better], idx[~better]
        n[up], value[up], grad[up] = trial[better], tv[better], tg[better]
        step[up] *= 1.5
        step[down] *= 0.5
    return value, n


def _polish(packing: Packing, i: int, j: int, n0: FloatArray) -> tuple[float, FloatArray]:
    """Derivative-free (Nelder-Mead) ascent of one pair's separation about ``n0``.

    The separation of two cones is not smooth where a base is parallel to the
    plane or where the active disc changes, and gradient ascent can stall on
    such a crease a little short of the maximum.
    """
    from scipy.optimize import minimize

    e1 = np.cross(n0, [1.0, 0.0, 0.0] if abs(n0[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n0, e1)
    first, second = np.array([i]), np.array([j])

    def direction(st: FloatArray) -> FloatArray:
        v = n0 + st[0] * e1 + st[1] * e2
        return v / np.linalg.norm(v)

    def negative(st: FloatArray) -> float:
        return -float(_margins(packing, first, second, direction(st)[None])[0][0])

    best = minimize(negative, np.zeros(2), method="Nelder-Mead",
                    options={"xatol": 1e-13, "fatol": 1e-15, "maxiter": 4000,
                             "initial_simplex": np.array([[0.0, 0.0], [1e-3, 0.0], [0.0, 1e-3]])})
    return -float(best.fun), direction(best.x)


def certify_bodies(packing: Packing, *, overlap_tolerance: float = 1e-6,
                   restarts: int = 12) -> Certificate:
    """Check that convex bodies do not overlap and lie inside their box or periodic cell.

    Parameters
    ----------
    packing
        Spheres, ellipsoids and truncated cones in the box ``packing.box``;
        on its periodic axes (``packing.periodic``) bodies meet each other's
        periodic images (their own too, in a cell smaller than twice their
        reach) and may cross the faces, and a centre must lie in
        ``[lo, hi)``.
    overlap_tolerance
        Penetration accepted, relative to the typical size (the median radius
        of the bodies' bounding spheres); also the reach accepted beyond a face.

    Returns
    -------
    Certificate
        Checks ``no_overlap`` and ``inside``.

    Notes
    -----
    Two convex bodies ``A`` and ``B`` overlap by at most ``t`` (their
    penetration depth) exactly when some unit ``n`` has
    ``min_{x in B} x.n - max_{x in A} x.n = -h_B(-n) - h_A(n) >= -t``, with
    ``h`` the support function. Such an ``n`` is a *witness*, and a witness
    proves the pair no matter how it was found: here by projected ascent from
    the line of centres (then from ``restarts`` random directions for a pair
    still unproven). The supports are exact: an ellipsoid's
    ``c.n + |diag(a) R^T n|``, a truncated cone's larger of its two base
    discs' ``d.n + rho sqrt(1 - (n.a)^2)``. Pairs whose bounding spheres are
    apart need no witness. A pair left without one fails: the certificate can
    reject a packing it cannot prove, never pass one that overlaps by more
    than the tolerance. Containment compares ``h(+-e_k)`` with the faces of
    the axes that are not periodic. On periodic axes every image within reach
    is a pair of its own (:func:`rvegen.neighbours.neighbour_pairs`).
    """
    from rvegen.shapes import bounding_radius

    radius = bounding_radius(packing)
    scale = float(np.median(radius)) if packing.n else 1.0
    tol = overlap_tolerance * scale
    finite = bool(np.isfinite(packing.center).all() and np.isfinite(packing.rotation).all())
    certificate = Certificate(ok=True, details={"n_bodies": packing.n, "size_scale": scale,
                                                "overlap_tolerance": overlap_tolerance})
    if not finite:
        certificate.ok = False
        certificate.checks.update({"no_overlap": False, "inside": False})
        certificate.details.update({"max_overlap": float("inf"), "worst_pair": None, "n_outside": packing.n,
                                    "outside_indices": list(range(min(packing.n, _SHOWN)))})
        certificate.failures.append("no_overlap: the packing holds non-finite centres or rotations")
        return certificate
    view, a, b, first, second = pair_images(packing, radius, tol)
    value = separations(view, a, b, -tol, restarts)
    overlap = np.maximum(-value, 0.0) / scale if value.size else np.zeros(0)
    worst = int(np.argmax(overlap)) if overlap.size else -1
    n_bad = int(np.sum(overlap > overlap_tolerance))
    pair = [int(first[worst]), int(second[worst])] if worst >= 0 and overlap[worst] > 0 else None
    largest = float(overlap[worst]) if pair is not None else 0.0
    certificate.checks["no_overlap"] = n_bad == 0
    certificate.details.update({"max_overlap": largest, "worst_pair": pair, "n_overlapping_pairs": n_bad,
                                "n_close_pairs": int(first.size)})
    if n_bad:
        certificate.failures.append(
            f"no_overlap: {n_bad} pair(s) without a separating plane within {overlap_tolerance:g} of the "
            f"typical size ({scale:.4g}); bodies {pair} overlap by up to {largest * scale:.3e}")
    # containment: the body inside the faces; on a periodic axis its centre in [lo, hi)
    lo, hi = packing.box[0], packing.box[1]
    outside = np.zeros((packing.n, 3), dtype=bool)
    reach_out = np.zeros(packing.n)
    everyone = np.arange(packing.n)
    for axis in range(3):
        if packing.periodic[axis]:
            c = packing.center[:, axis]
            outside[:, axis] = (c < lo[axis]) | (c >= hi[axis])
            reach_out = np.maximum(reach_out, np.maximum(lo[axis] - c, c - hi[axis]))
            continue
        e = np.zeros((packing.n, 3))
        e[:, axis] = 1.0
        top, _ = _body_support(packing, everyone, e)
        bottom, _ = _body_support(packing, everyone, -e)
        beyond = np.maximum(top - hi[axis], bottom + lo[axis]) if packing.n else np.zeros(0)
        outside[:, axis] = beyond > tol
        reach_out = np.maximum(reach_out, beyond)
    rows = np.flatnonzero(outside.any(axis=1))
    shown = [int(k) for k in rows[:_SHOWN]]
    certificate.checks["inside"] = rows.size == 0
    certificate.details.update({"n_outside": int(rows.size), "outside_indices": shown,
                                "max_outside": float(max(reach_out.max(initial=0.0), 0.0) / scale)})
    if rows.size:
        where = ", ".join(f"{k} ({''.join(_AXES[a] for a in np.flatnonzero(outside[k]))})" for k in shown)
        certificate.failures.append(f"inside: {rows.size} body(ies) reach beyond the box by more than "
                                    f"{overlap_tolerance:g} of the typical size; first: {where}")
    certificate.ok = all(certificate.checks.values())
    return certificate


def pair_images(packing: Packing, radius: FloatArray,
                reach: float) -> tuple[Packing, IntArray, IntArray, IntArray, IntArray]:
    """Pairs whose bounding spheres are less than ``reach`` apart, through periodic images.

    Returns the packing to measure them in, the pairs' indices into it, and
    the pairs' bodies in ``packing``. Without periodic axes that is
    ``packing`` itself and :func:`close_pairs`; with them, the measured
    packing holds the bodies, then the image of the second body of each pair
    beside the first (a body and its own image are a pair when the cell is
    small enough).
    """
    if not packing.periodic.any():
        first, second = close_pairs(packing, radius, reach)
        return packing, first, second, first, second
    cutoff = 2.0 * float(radius.max(initial=0.0)) + reach
    first, second, separation = neighbour_pairs(packing.center, packing.box, packing.periodic, cutoff)
    near = np.linalg.norm(separation, axis=1) < radius[first] + radius[second] + reach
    self_pair = (first == second) & ~np.any(separation != 0.0, axis=1)  # not an image: the body itself
    keep = near & ~self_pair
    first, second, separation = first[keep], second[keep], separation[keep]
    n = packing.n
    view = Packing(packing.box, packing.periodic, np.r_[packing.kind, packing.kind[second]],
                   np.r_[packing.center, packing.center[first] - separation],
                   np.r_[packing.rotation, packing.rotation[second]],
                   np.r_[packing.dims, packing.dims[second]],
                   np.r_[packing.phase, packing.phase[second]], list(packing.population_names))
    return view, first, n + np.arange(first.size, dtype=np.int64), first, second


def close_pairs(packing: Packing, radius: FloatArray, reach: float) -> tuple[IntArray, IntArray]:
    """Pairs ``(i < j)`` whose bounding spheres (``radius``) are less than ``reach`` apart."""
    from scipy.spatial import cKDTree

    if packing.n < 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    tree = cKDTree(packing.center)
    pairs = tree.query_pairs(2.0 * float(radius.max()) + reach, output_type="ndarray").astype(np.int64)
    if pairs.size:
        d = np.linalg.norm(packing.center[pairs[:, 1]] - packing.center[pairs[:, 0]], axis=1)
        pairs = pairs[d < radius[pairs[:, 0]] + radius[pairs[:, 1]] + reach]
    pairs = pairs.reshape(-1, 2)
    return pairs[:, 0], pairs[:, 1]


def separations(packing: Packing, first: IntArray, second: IntArray, good: float = np.inf,
                restarts: int = 12, polish: bool = True) -> FloatArray:
    """Largest separation ``max_n (-h_B(-n) - h_A(n))`` over unit ``n`` found for each pair.

    For disjoint convex bodies this is their distance; for overlapping ones,
    minus their penetration depth. The search (see :func:`certify_bodies`)
    stops early for a pair once it reaches ``good``; every value returned is
    attained by some direction, so it never overstates the separation.
    ``restarts`` random restarts and (``polish``) a Nelder-Mead search follow
    for pairs still below ``good``.
    """
    return separating_directions(packing, first, second, good, restarts, polish)[0]


def separating_directions(packing: Packing, first: IntArray, second: IntArray,
                          good: float = np.inf, restarts: int = 12, polish: bool = True
                          ) -> tuple[FloatArray, FloatArray]:
    """:func:`separations` and the unit directions ``n`` that attain them: ``first`` lies in
    ``x . n <= h`` and ``second`` in ``x . n >= h + value`` for some ``h``."""
    sep = packing.center[second] - packing.center[first]
    norm = np.linalg.norm(sep, axis=1)
    n = np.where(norm[:, None] > 1e-300, sep / np.maximum(norm, 1e-300)[:, None], [0.0, 0.0, 1.0])
    value, n = _best_separation(packing, first, second, n, good)
    rng = np.random.default_rng(0)
    for _ in range(restarts):
        bad = np.flatnonzero(value < good)
        if bad.size == 0:
            break
        trial = rng.normal(size=(bad.size, 3))
        trial /= np.linalg.norm(trial, axis=1)[:, None]
        tv, trial = _best_separation(packing, first[bad], second[bad], trial, good)
        better = tv > value[bad]
        value[bad[better]], n[bad[better]] = tv[better], trial[better]
    for k in np.flatnonzero(value < good) if polish else ():
        polished, direction = _polish(packing, int(first[k]), int(second[k]), n[k])
        if polished > value[k]:
            value[k], n[k] = polished, direction
    return value, n
