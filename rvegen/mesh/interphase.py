"""Interphase shells: a layer of given thickness outside each inclusion, split where shells meet.

``mesh.interphase`` names a thickness ``t`` (one for every population, or one per
population name). Each inclusion of a population with ``t > 0`` gets a shell:

- **The offset body.** A sphere of radius ``r`` gets the sphere ``r + t``: the exact
  offset. An ellipsoid ``(a, b, c)`` gets the ellipsoid ``(a + t, b + t, c + t)``; it
  lies inside the true offset surface (the points within ``t`` of the ellipsoid),
  touches it at the six ends of the axes, and :func:`offset_error` measures how far
  inside it falls elsewhere. A truncated cone gets the truncated cone whose three
  faces are its own moved out by ``t`` (the side along its normal, the bases along the
  axis); it holds the true offset, which rounds the two rims, and stands out of it only
  at the rims (by :func:`offset_error` as well).
- **Where shells meet.** Shells of two inclusions closer than about twice the
  thickness overlap. Two spheres with shells split the overlap on the radical plane of
  their outer spheres (the plane of equal power ``|x - c|^2 - (r + t)^2``), which passes
  through the circle where the two outer surfaces meet: both shells are cut in the same
  disk, and the matrix meets them only where their outer surfaces do, so no wedge of
  matrix is left against a cut face. For unequal spheres that plane lies nearer the
  smaller one; where it would come within a quarter of the gap of an inclusion (a thick
  shell on a narrow gap) it is moved to keep that quarter, and the pair is listed
  (``planes_moved_off_inclusions``). A shell that reaches a neighbouring inclusion
  without a shell of its own gives way to it (the inclusion is cut out of it). Any
  other pair is split on the plane midway across the widest slab between the two
  bodies (their support functions, as the packing certificate finds it), which
  separates them. Each shell is thus its outer body cut by the planes of its
  neighbours, less the inclusions: it never enters another inclusion, and two shells
  share their cut faces. Three or more shells near one point divide it as the power
  diagram of their outer spheres does.
- **What it costs in volume.** For spheres, the nominal shell volume
  ``4/3 pi ((r + t)^3 - r^3)``, the volume lost to overlaps with other shells and
  the volume the shell would have had inside neighbouring inclusions are reported,
  from formulas (:func:`shell_report`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE, Packing
from rvegen.shapes import bounding_radius

__all__ = ["Shell", "offset_dims", "offset_error", "build_shells", "cap_volume", "lens_volume",
           "shell_report", "sphere_shell_volume", "caps_disjoint", "shell_rims", "outer_bodies"]

FloatArray = NDArray[np.float64]


@dataclass
class Shell:
    """The interphase of one inclusion: its outer body and the planes that bound it.

    ``dims`` are the outer body's dimensions (the inclusion's kind). Each plane is
    ``(point, normal)`` in the inclusion's own frame (near its centre, on periodic axes
    the image facing the neighbour): the shell keeps ``(x - point) . normal <= 0``.
    """

    thickness: float
    dims: FloatArray
    planes: list[tuple[FloatArray, FloatArray]] = field(default_factory=list)
    #: the body across each plane, and its centre distance (the image facing this body)
    neighbours: list[int] = field(default_factory=list)
    distances: list[float] = field(default_factory=list)
    #: neighbouring inclusions without a shell that the outer body reaches: (body, image centre)
    holes: list[tuple[int, FloatArray]] = field(default_factory=list)


def offset_dims(kind: int, dims: FloatArray, t: float) -> FloatArray:
    """Dimensions of the outer body of a shell of thickness ``t`` (see the module's notes)."""
    dims = np.asarray(dims, dtype=np.float64)
    if kind in (SPHERE, ELLIPSOID):
        return dims + t
    if kind == TRUNCATED_CONE:
        r_bottom, r_top, height = (float(v) for v in dims)
        slope = (r_bottom - r_top) / height  # tan of the half-angle, radius shrinking upwards
        side = t * np.hypot(1.0, slope)      # t / cos(alpha): the side's offset, radially
        return np.array([r_bottom + side + t * slope, r_top + side - t * slope, height + 2.0 * t])
    raise ValueError(f"unknown particle kind {kind}")


def _ellipsoid_distance(points: FloatArray, axes: FloatArray) -> FloatArray:
    """Distance of points outside an axis-aligned ellipsoid to it (Lagrange parameter by bisection)."""
    a2 = axes**2
    lo = np.zeros(len(points))
    hi = np.full(len(points), float(np.max(np.linalg.norm(points, axis=1)) * axes.max() * 4.0))
    for _ in range(200):  # sum (a x / (a^2 + l))^2 = 1 has one root l > 0 outside
        mid = 0.5 * (lo + hi)
        value = np.sum((axes * points / (a2 + mid[:, None])) ** 2, axis=1)
        outside = value > 1.0
        lo, hi = np.where(outside, mid, lo), np.where(outside, hi, mid)
    lam = 0.5 * (lo + hi)
    closest = a2 * points / (a2 + lam[:, None])
    return np.linalg.norm(points - closest, axis=1)


def offset_error(kind: int, dims: FloatArray, t: float, samples: int = 4000) -> float:
    """Largest distance between the built outer surface and the true offset, over ``t``.

    For an ellipsoid, how far inside the true offset the built ellipsoid falls
    (``t`` minus its least distance to the inclusion, sampled at ``samples`` points
    over a Fibonacci sphere); for a truncated cone, how far its rims stand out of the
    true offset (exact); 0 for a sphere.
    """
    dims = np.asarray(dims, dtype=np.float64)
    if kind == SPHERE or t <= 0.0:
        return 0.0
    outer = offset_dims(kind, dims, t)
    if kind == ELLIPSOID:
        k = np.arange(samples) + 0.5
        z = 1.0 - 2.0 * k / samples
        phi = np.pi * (1.0 + 5**0.5) * k
        unit = np.c_[np.sqrt(1.0 - z**2) * np.cos(phi), np.sqrt(1.0 - z**2) * np.sin(phi), z]
        distance = _ellipsoid_distance(unit * outer, dims)
        return float(max(0.0, t - distance.min()) / t)
    r_bottom, r_top, height = dims
    corners = ((outer[0], -0.5 * outer[2], r_bottom, -0.5 * height),
               (outer[1], 0.5 * outer[2], r_top, 0.5 * height))
    reach = max(np.hypot(r1 - r0, z1 - z0) for r1, z1, r0, z0 in corners)
    return float((reach - t) / t)


def cap_volume(radius: float, height: float) -> float:
    """Volume of the cap of height ``height`` of a ball of radius ``radius``."""
    h = min(max(height, 0.0), 2.0 * radius)
    return float(np.pi * h * h * (3.0 * radius - h) / 3.0)


def lens_volume(r1: float, r2: float, d: float) -> float:
    """Volume of the intersection of two balls of radii ``r1``, ``r2`` whose centres are ``d`` apart."""
    if d >= r1 + r2:
        return 0.0
    if d <= abs(r1 - r2):
        return float(4.0 / 3.0 * np.pi * min(r1, r2) ** 3)
    return float(np.pi * (r1 + r2 - d) ** 2 * (d * d + 2.0 * d * (r1 + r2) - 3.0 * (r1 - r2) ** 2)
                 / (12.0 * d))


def build_shells(bodies: Packing, thickness: list[float]) -> tuple[dict[int, Shell], dict]:
    """The shell of every inclusion whose population has a thickness, and a report.

    ``thickness`` is indexed by population (``bodies.phase``). Returns the shells by
    body row and a report: the rule, the number of split pairs, and for spheres the
    nominal, kept and lost volumes (whole shells, before the box cuts them).
    """
    from rvegen.verify import pair_images, separating_directions

    t = np.array([thickness[p] if p < len(thickness) else 0.0 for p in bodies.phase])
    shells = {int(k): Shell(float(t[k]), offset_dims(int(bodies.kind[k]), bodies.dims[k], t[k]))
              for k in np.flatnonzero(t > 0.0)}
    report: dict = {"thickness": {}, "rule": _RULE}
    if not shells:
        return shells, report
    reach = bounding_radius(outer_bodies(bodies, shells))
    view, first, second, a, b = pair_images(bodies, reach, 0.0)
    keep = (t[a] > 0.0) | (t[b] > 0.0)
    first, second, a, b = first[keep], second[keep], a[keep], b[keep]
    spheres = (bodies.kind[a] == SPHERE) & (bodies.kind[b] == SPHERE)
    points = np.zeros((len(a), 3))
    normals = np.zeros((len(a), 3))
    split = np.zeros(len(a), dtype=bool)
    sep = view.center[second] - view.center[first]
    d = np.linalg.norm(sep, axis=1)
    clamped = []
    for m in np.flatnonzero(spheres & (d < reach[a] + reach[b])):
        i, j = int(a[m]), int(b[m])
        r_i, r_j = float(bodies.dims[i, 0]), float(bodies.dims[j, 0])
        u = sep[m] / d[m]
        if t[i] > 0.0 and t[j] > 0.0:
            # the radical plane of the two outer spheres: through the circle where they meet
            x = (d[m] ** 2 + reach[i] ** 2 - reach[j] ** 2) / (2.0 * d[m])
            gap = d[m] - r_i - r_j
            lo, hi = r_i + 0.25 * gap, d[m] - r_j - 0.25 * gap
            if not lo <= x <= hi:  # it would come near an inclusion: keep a quarter of the gap
                clamped.append(f"{i}-{j}")
                x = min(max(x, lo), hi)
            points[m], normals[m], split[m] = view.center[first[m]] + x * u, u, True
        else:  # the outer body of one reaches the other inclusion, which has no shell
            shift = bodies.center[j] - view.center[second[m]]
            if t[i] > 0.0 and d[m] < reach[i] + r_j:
                shells[i].holes.append((j, view.center[second[m]].copy()))
            if t[j] > 0.0 and d[m] < reach[j] + r_i:
                shells[j].holes.append((i, view.center[first[m]] + shift))
    others = np.flatnonzero(~spheres)
    if others.size:
        value, n = separating_directions(view, first[others], second[others])
        from rvegen.verify import _body_support

        h_a, _ = _body_support(view, first[others], n)
        h_b, _ = _body_support(view, second[others], -n)
        middle = 0.5 * (h_a - h_b)  # between max_A x.n = h_a and min_B x.n = -h_b
        c = view.center[first[others]]
        points[others] = c + (middle - np.einsum("ij,ij->i", c, n))[:, None] * n
        normals[others] = n
        split[others] = value < t[a[others]] + t[b[others]] + 1e-9 * reach[a[others]] + _excess(
            bodies, shells, a[others]) + _excess(bodies, shells, b[others])
    for m in np.flatnonzero(split):
        i, j = int(a[m]), int(b[m])
        shift = bodies.center[j] - view.center[second[m]]  # from the image to the body
        for k, other, point, normal in ((i, j, points[m], normals[m]),
                                        (j, i, points[m] + shift, -normals[m])):
            if k in shells:
                shells[k].planes.append((point.copy(), normal.copy()))
                shells[k].neighbours.append(other)
                shells[k].distances.append(float(d[m]))
    if clamped:
        report["planes_moved_off_inclusions"] = clamped
    report["narrow_meetings"] = _narrow_meetings(bodies, shells, reach, d, a, b)
    report["split_pairs"] = int(split.sum())
    names = list(bodies.population_names)
    for phase in sorted({int(bodies.phase[k]) for k in shells}):
        name = names[phase] if phase < len(names) else f"phase {phase}"
        report["thickness"][name] = float(thickness[phase])
    errors: dict[str, float] = {}
    for k, shell in shells.items():
        kind = int(bodies.kind[k])
        if kind == SPHERE:
            continue
        label = "ellipsoid" if kind == ELLIPSOID else "truncated cone"
        errors[label] = max(errors.get(label, 0.0),
                            _cached_offset_error(kind, bodies.dims[k], shell.thickness))
    report["offset_error"] = errors
    return shells, report


#: two spheres' shells whose outer surfaces meet at a rim angle below this, or nearly touch
#: (within NARROW_GAP of the smaller outer radius), leave a thin wedge or film of matrix
NARROW_ANGLE = np.radians(30.0)
NARROW_GAP = 0.02


def rim_angle(r1: float, r2: float, d: float) -> float:
    """The angle of the wedge outside two overlapping balls along the circle where their
    surfaces meet (0 when they just touch; 0 also when they do not overlap)."""
    if d >= r1 + r2 or d <= abs(r1 - r2):
        return 0.0
    return float(np.arccos(np.clip((d * d - r1 * r1 - r2 * r2) / (2.0 * r1 * r2), -1.0, 1.0)))


def _narrow_meetings(bodies: Packing, shells: dict[int, Shell], reach: FloatArray, d: FloatArray,
                     a: NDArray, b: NDArray) -> list[str]:
    """Pairs of spheres with shells whose outer surfaces meet in a thin wedge of matrix (rim
    angle below :data:`NARROW_ANGLE`) or are parted by a thin film (below
    :data:`NARROW_GAP` of the smaller outer radius): where flat elements may remain."""
    out = []
    for m in range(len(a)):
        i, j = int(a[m]), int(b[m])
        if i not in shells or j not in shells or int(bodies.kind[i]) != SPHERE \
                or int(bodies.kind[j]) != SPHERE:
            continue
        r1, r2 = float(reach[i]), float(reach[j])
        gap = float(d[m]) - r1 - r2
        if (gap < 0.0 and rim_angle(r1, r2, float(d[m])) < NARROW_ANGLE) or (
                0.0 <= gap < NARROW_GAP * min(r1, r2)):
            out.append(f"{i}-{j}")
    return list(dict.fromkeys(out))


def shell_rims(bodies: Packing, shells: dict[int, Shell]) -> list[tuple[FloatArray, FloatArray, float]]:
    """The circles where two spheres' shells meet, as ``(centre, normal, radius)``: where a
    cut plane of the box must not graze them (each circle once per shell it bounds)."""
    rims = []
    for k, shell in shells.items():
        if int(bodies.kind[k]) != SPHERE:
            continue
        big = float(shell.dims[0])
        for (point, normal), j in zip(shell.planes, shell.neighbours):
            offset = float(np.dot(point - bodies.center[k], normal))
            if int(bodies.kind[j]) == SPHERE and abs(offset) < big:
                rims.append((point, normal, float(np.sqrt(big * big - offset * offset))))
    return rims


def outer_bodies(bodies: Packing, shells: dict[int, Shell]) -> Packing:
    """The bodies with each shell's outer dimensions (the others as they are)."""
    dims = bodies.dims.copy()
    for k, shell in shells.items():
        dims[k] = shell.dims
    return Packing(bodies.box, bodies.periodic, bodies.kind, bodies.center, bodies.rotation,
                   dims, bodies.phase, list(bodies.population_names))


_ERRORS: dict[tuple, float] = {}


def _cached_offset_error(kind: int, dims: FloatArray, t: float) -> float:
    """:func:`offset_error`, computed once per kind, dimensions and thickness."""
    key = (kind, tuple(np.round(dims, 12)), t)
    if key not in _ERRORS:
        _ERRORS[key] = offset_error(kind, dims, t)
    return _ERRORS[key]

#: the split rule, as mesh.json states it
_RULE = ("two spheres with shells: the radical plane of their outer spheres; a shell and an "
         "inclusion without one: the inclusion; any other pair: the plane midway across the "
         "widest slab between the two bodies")


def _excess(bodies: Packing, shells: dict[int, Shell], rows: NDArray[np.int64]) -> FloatArray:
    """How far each body's built outer surface may stand out of its true offset (cone rims)."""
    out = np.zeros(len(rows))
    for m, k in enumerate(rows):
        shell = shells.get(int(k))
        if shell is not None and int(bodies.kind[k]) == TRUNCATED_CONE:
            out[m] = shell.thickness * _cached_offset_error(TRUNCATED_CONE, bodies.dims[k],
                                                            shell.thickness)
    return out


def shell_report(bodies: Packing, shells: dict[int, Shell]) -> dict[str, float] | None:
    """Nominal, kept and lost shell volumes of sphere inclusions (whole shells, box cuts aside).

    ``lost_to_inclusions`` is the part of the nominal shells inside neighbouring
    inclusions (lenses); ``lost_to_overlaps`` the rest of what the planes cut off,
    the part a neighbour's shell holds instead. Exact when no two of the regions a
    shell loses meet inside its outer ball (else null; :func:`sphere_shell_volume`).
    """
    if not shells or not all(int(bodies.kind[k]) == SPHERE for k in shells):
        return None
    nominal = kept = inclusions = 0.0
    for k, shell in shells.items():
        r, big = float(bodies.dims[k, 0]), float(shell.dims[0])
        nominal += 4.0 / 3.0 * np.pi * (big**3 - r**3)
        volume = sphere_shell_volume(bodies, k, shell)
        if volume is None:
            return None
        kept += volume
        for j, d in zip(shell.neighbours, shell.distances):
            inclusions += lens_volume(big, float(bodies.dims[j, 0]), d)
        for j, centre in shell.holes:
            d = float(np.linalg.norm(centre - bodies.center[k]))
            inclusions += lens_volume(big, float(bodies.dims[j, 0]), d)
    return {"nominal": nominal, "kept": kept, "lost_to_inclusions": inclusions,
            "lost_to_overlaps": nominal - kept - inclusions}


def sphere_shell_volume(bodies: Packing, k: int, shell: Shell) -> float | None:
    """The volume of a sphere's whole shell: its outer ball less the caps beyond its planes,
    less the lenses of neighbouring inclusions without shells, less its inclusion.

    None when two of the regions removed may meet (then the sum would count their
    common part twice): a lens counts here as the cap beyond the plane through the
    neighbour's nearest point, which holds it.
    """
    r, big, centre = float(bodies.dims[k, 0]), float(shell.dims[0]), bodies.center[k]
    regions = list(shell.planes)
    for j, other in shell.holes:
        axis = other - centre
        d = float(np.linalg.norm(axis))
        regions.append((centre + (d - float(bodies.dims[j, 0])) * axis / d, axis / d))
    if not caps_disjoint(centre, big, regions):
        return None
    volume = 4.0 / 3.0 * np.pi * (big**3 - r**3)
    volume -= sum(cap_volume(big, big - float(np.dot(p - centre, n))) for p, n in shell.planes)

    for j, other in shell.holes:
        volume -= lens_volume(big, float(bodies.dims[j, 0]),
                              float(np.linalg.norm(other - centre)))
    return float(volume)


def caps_disjoint(centre: FloatArray, radius: float,
                  planes: list[tuple[FloatArray, FloatArray]]) -> bool:
    """True when no two of the caps the planes cut off the ball meet.

    A cap is the part of the ball beyond its plane (``(x - point) . normal > 0``).
    Two caps meet when the line where their planes cross passes through the ball
    (points beyond both lie next to it), or else when one plane's disk lies beyond
    the other plane (then one cap holds the other's boundary).
    """
    feet = []
    for point, normal in planes:
        offset = float(np.dot(point - centre, normal))
        if offset < radius:  # a plane that misses the ball cuts no cap
            feet.append((offset, np.asarray(normal, dtype=np.float64)))
    for m, (o1, n1) in enumerate(feet):
        for o2, n2 in feet[m + 1:]:
            cos = float(np.clip(np.dot(n1, n2), -1.0, 1.0))
            det = 1.0 - cos * cos
            if det > 1e-12:
                # the crossing line's point nearest the centre: x = u n1 + v n2
                u = (o1 - cos * o2) / det
                v = (o2 - cos * o1) / det
                if u * u + v * v + 2.0 * u * v * cos < radius * radius:
                    return False
            if o1 * cos >= o2 or o2 * cos >= o1:  # a disk's centre beyond the other plane
                return False
    return True
