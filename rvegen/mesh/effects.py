"""The contact effect a scene names, and where the box cuts the particles.

Before a mesher sees a layout, two kinds of degenerate geometry are removed,
each only in the way the ``[mesh]`` table asks, and every change is reported:

- **Contacts.** ``contacts = "gap"`` shrinks every particle about its centre
  by the factor ``1 - gap/2``, so a touching pair opens to at least ``gap``
  times its smaller radius. ``contacts = "neck"`` models sintering necks by
  overlap: every sphere grows about its centre by ``sqrt(1 + f^2)`` (``f`` the
  ``neck_radius``), and every pair that then overlaps is cut on its radical
  plane, so the two particles share a flat disk (radius ``f r`` for touching
  equal spheres) and the matrix meets it at a finite angle. A sphere that
  touched the floor is cut by it in a disk of the same radius. With no
  ``contacts`` entry, contacts are left as they are, except that a pair nearer
  than 1e-5 of its size but not touching (within OpenCASCADE's tolerance, where
  its boolean goes wrong) is opened to 1e-5 by shrinking one of its bodies.
- **Tangency with the box.** A particle whose extent comes within
  ``face_tolerance`` of its radius of a face is tangent to it. The cut moves
  first: the periodic window is offset (the layout is periodic, so any window
  is the same RVE); the floor and top planes are moved. A particle still
  tangent after that is shrunk about its centre until it clears the face by
  the tolerance, and is listed.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvegen.errors import InputError
from rvegen.mesh.interphase import Shell, build_shells, outer_bodies, shell_report, shell_rims
from rvegen.mesh.spec import MeshSpec
from rvegen.neighbours import neighbour_pairs
from rvegen.packing import SPHERE, TRUNCATED_CONE, Packing
from rvegen.shapes import bounding_radius, inradius, support

__all__ = ["Neck", "Prepared", "prepare"]

_OFFSETS = 96  # candidate window offsets per periodic axis
#: with a face tolerance, cuts aim to clear every body by this fraction of its size: a
#: periodic window is moved unless it does, and with gaps a closed plane moves this far. A body
#: 0.02 r from a plane (the tolerance) leaves a film of matrix, or a wedge of 11 degrees
#: where the plane cuts it, filled with flat elements (SICN 0.02-0.07 on the study's gap beds)
_GOOD_CLEARANCE = 0.1
#: a plane that moves leaves at least this fraction of the element size between it and a body
_FILM = 0.25


@dataclass(frozen=True)
class Neck:
    """A neck between spheres ``first`` and ``second`` (rows of the packing).

    ``plane`` is the centre of the shared disk in the frame of ``first``;
    ``axis`` the unit vector from ``first`` to ``second``'s nearest image;
    ``shift`` the translation from that image to ``second`` itself.
    """

    first: int
    second: int
    plane: NDArray[np.float64]
    axis: NDArray[np.float64]
    radius: float
    shift: NDArray[np.float64]


@dataclass
class Prepared:
    """A layout ready for the mesher: bodies, the box that cuts them, necks and a report."""

    bodies: Packing
    box: NDArray[np.float64]
    necks: list[Neck] = field(default_factory=list)
    floor_discs: list[int] = field(default_factory=list)
    contact_pairs: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    report: dict[str, object] = field(default_factory=dict)
    #: the interphase shell of each inclusion that has one (``mesh.interphase``), by body row
    shells: dict[int, Shell] = field(default_factory=dict)
    #: the periodic-window attempt this layout is for (0 first; ``prepare``)
    attempt: int = 0


def _contact_pairs(packing: Packing, tolerance: float) -> tuple[NDArray[np.int64], NDArray]:
    """Pairs whose surfaces are within ``tolerance`` times the smaller size; their separations."""
    reach = 2.0 * float(bounding_radius(packing).max(initial=0.0)) * (1.0 + tolerance)
    first, second, separation = neighbour_pairs(packing.center, packing.box, packing.periodic,
                                                reach)
    keep = first != second
    first, second, separation = first[keep], second[keep], separation[keep]
    if not packing.is_spheres:
        return np.c_[first, second], separation  # candidates; gaps unknown
    r = packing.radius
    gap = (np.linalg.norm(separation, axis=1) - r[first] - r[second]) / np.minimum(r[first],
                                                                                    r[second])
    close = gap <= tolerance
    return np.c_[first[close], second[close]], separation[close]


# OpenCASCADE joins two faces closer than its tolerance (1e-7) and then cuts them into
# pieces that both bodies claim; an optimised packing holds every touching pair 1e-7 of
# the size apart (its feasibility margin), right there. Exact contacts (a shared point,
# as drop and roll leaves them) and pairs this far apart both fragment cleanly.
_TOUCHING = 1e-9   # relative separation below which a pair touches at a point
_CLEAR = 1e-5      # relative separation a near contact is opened to


def _centre_clearance(packing: Packing) -> NDArray[np.float64]:
    """A lower bound of each body's distance from its centre to its surface.

    Shrinking a body about its centre by the fraction ``s`` moves every point of its
    surface inward by at least ``s`` times this, so every pair it is in opens by that.
    """
    out = inradius(packing)  # exact for spheres and ellipsoids; a cone's is only a size
    cones = packing.kind == TRUNCATED_CONE
    bottom, top, height = (packing.dims[cones, k] for k in range(3))
    lateral = 0.5 * height * (bottom + top) / np.hypot(top - bottom, height)  # to the side's line
    out[cones] = np.minimum(0.5 * height, lateral)
    return out


def _open_near_contacts(bodies: Packing, report: dict) -> None:
    """Open every pair nearer than ``_CLEAR`` of its size, but not touching, to that clearance.

    One body of each such pair shrinks about its centre by ``_CLEAR`` times its size over
    its centre clearance, so that every pair it is in (its exact contacts too) opens by at
    least ``_CLEAR`` of that pair's size: no exact contact of a shrunk body becomes a new
    near one. The pairs are taken in order, and a pair one of whose bodies has shrunk
    already is open.
    """
    report["shrunk_for_contacts"] = {}
    if bodies.n < 2:
        return
    from rvegen.verify import separations

    reach = 2.0 * float(bounding_radius(bodies).max()) * (1.0 + 2.0 * _CLEAR)
    first, second, offset = neighbour_pairs(bodies.center, bodies.box, bodies.periodic, reach)
    keep = first < second
    first, second, offset = first[keep], second[keep], offset[keep]
    if first.size == 0:
        return
    scale = inradius(bodies)
    size = np.minimum(scale[first], scale[second])
    if bodies.is_spheres:
        r = bodies.radius
        gap = np.linalg.norm(offset, axis=1) - r[first] - r[second]
    else:  # the second body's nearest image, beside the first
        n = first.size
        images = Packing(bodies.box, bodies.periodic, np.r_[bodies.kind[first], bodies.kind[second]],
                         np.r_[bodies.center[first], bodies.center[first] - offset],
                         np.r_[bodies.rotation[first], bodies.rotation[second]],
                         np.r_[bodies.dims[first], bodies.dims[second]],
                         np.zeros(2 * n, dtype=np.int64), ["pair"])
        gap = separations(images, np.arange(n), np.arange(n, 2 * n), good=_CLEAR * float(size.max()))
    near = np.flatnonzero((gap > _TOUCHING * size) & (gap < _CLEAR * size))
    # a pair's size is at most either body's, so this opens every pair the body is in
    fraction = _CLEAR * scale / _centre_clearance(bodies)
    shrunk: dict[int, float] = {}
    for k in near:
        i, j = int(first[k]), int(second[k])
        if i in shrunk or j in shrunk:
            continue
        body = min((i, j), key=lambda b: (fraction[b], scale[b], b))  # the smaller change
        shrunk[body] = 1.0 - float(fraction[body])
    for body, factor in shrunk.items():
        bodies.dims[body] *= factor
    report["shrunk_for_contacts"] = {k: shrunk[k] for k in sorted(shrunk)}


def _necks(packing: Packing, fraction: float) -> list[Neck]:
    """Grow the spheres by ``sqrt(1 + f^2)`` and cut every overlapping pair on its radical plane.

    Two touching spheres of radius ``r`` then share a flat disk of radius
    ``f r`` (the neck); unequal spheres a disk of nearly ``f`` times the
    smaller radius. The spheres' surfaces meet the disk at a finite angle, so
    no thin wedge of matrix is left at the neck.
    """
    if not packing.is_spheres:
        raise InputError("contacts = 'neck' needs a sphere packing; use contacts = 'gap' for "
                         "ellipsoids and cones")
    packing.dims *= np.sqrt(1.0 + fraction**2)
    return _neck_pairs(packing)


def _neck_pairs(packing: Packing, among: set[int] | None = None) -> list[Neck]:
    """A neck for every overlapping pair of (grown) spheres; with ``among``, only the
    pairs that hold one of those spheres."""
    r = packing.radius
    reach = 2.0 * float(r.max(initial=0.0))
    first, second, separation = neighbour_pairs(packing.center, packing.box, packing.periodic,
                                                reach)
    necks = []
    for i, j, sep in zip(first, second, separation):
        distance = float(np.linalg.norm(sep))
        if i == j or distance >= r[i] + r[j]:
            continue
        if among is not None and int(i) not in among and int(j) not in among:
            continue
        axis = -sep / distance  # from i towards j's nearest image
        to_plane = (distance**2 + r[i] ** 2 - r[j] ** 2) / (2.0 * distance)
        disk = float(np.sqrt(max(0.0, r[i] ** 2 - to_plane**2)))
        image = packing.center[i] - sep
        necks.append(Neck(int(i), int(j), packing.center[i] + to_plane * axis, axis, disk,
                          packing.center[j] - image))
    return necks


def _wrap(values: NDArray[np.float64], length: float) -> NDArray[np.float64]:
    return values - length * np.floor(values / length + 0.5)


def _clearance(lo: NDArray, hi: NDArray, plane: float, length: float | None) -> NDArray:
    """Smallest distance of either extent to the plane (periodic: to any of its images)."""
    if length is None:
        return np.minimum(np.abs(lo - plane), np.abs(hi - plane))
    return np.minimum(np.abs(_wrap(lo - plane, length)), np.abs(_wrap(hi - plane, length)))


def _extents(bodies: Packing, axis: int) -> tuple[NDArray, NDArray]:
    e = np.zeros(3)
    e[axis] = 1.0
    c = bodies.center[:, axis]
    return c - support(bodies, -e), c + support(bodies, e)


def _best_offset(lo, hi, scale, plane0, length, span, tolerance, rank: int = 0) -> float:
    """Offset in ``[0, span)`` of a periodic plane that leaves fewest tangent bodies and,
    of those, clears them most; the window stays put when it clears every body by
    :data:`_GOOD_CLEARANCE` (or when there is no tolerance).

    ``rank`` 1, 2, ... gives the next best offsets (a retry after the mesher
    failed with the best one), each at least a twelfth of ``span`` from those
    ranked before it.
    """
    chosen = _ranked_offsets(lo, hi, scale, plane0, length, span, tolerance, rank + 1,
                             stay=rank == 0)
    return chosen[min(rank, len(chosen) - 1)][1]


def _ranked_offsets(lo, hi, scale, plane0, length, span, tolerance, most: int,
                    stay: bool = True) -> list[tuple[tuple[int, float], float]]:
    """Up to ``most`` offsets of a periodic plane, best first, as ``(key, offset)``: the key
    counts the tangent bodies and then their least clearance (negated). With ``stay``, an
    offset 0 that clears every body by :data:`_GOOD_CLEARANCE` comes alone."""
    ranked = []
    for offset in span * np.arange(_OFFSETS) / _OFFSETS:
        ratio = _clearance(lo, hi, plane0 + offset, length) / scale
        key = (int(np.sum(ratio < tolerance)), -float(ratio.min(initial=np.inf)))
        ranked.append((key, float(offset)))
        if stay and offset == 0.0 and key[0] == 0 and (
                tolerance <= 0.0 or -key[1] >= _GOOD_CLEARANCE):
            return [(key, 0.0)]
    ranked.sort()
    chosen: list[tuple[tuple[int, float], float]] = []
    for key, offset in ranked:
        if all(abs(offset - c) >= span / 12.0 for _, c in chosen):
            chosen.append((key, offset))
        if len(chosen) >= most:
            break
    return chosen


#: offsets per periodic axis whose combinations are ranked by their edges and corners
_EDGE_CANDIDATES = 6
#: a sphere grazes an edge or a corner when it comes within this many face tolerances of
#: tangent to it (0.027 r from tangent to a y-z edge still made an element of SICN 0.000)
_EDGE_FACTOR = 2.5


def _round_bodies(bodies: Packing, outer: Packing | None) -> tuple[NDArray, NDArray, NDArray]:
    """Centres, radii and size scales of the spheres (and the spheres of interphases)."""
    keep = bodies.kind == SPHERE
    centre, radius, scale = bodies.center[keep], bodies.dims[keep, 0], bodies.dims[keep, 0]
    if outer is not None:
        grown = keep & (outer.dims[:, 0] != bodies.dims[:, 0])
        centre = np.r_[centre, outer.center[grown]]
        radius = np.r_[radius, outer.dims[grown, 0]]
        scale = np.r_[scale, bodies.dims[grown, 0]]
    return centre, radius, scale


def _edge_clearance(centre: NDArray, radius: NDArray, scale: NDArray, planes: list[list[float]],
                    lengths: list[float | None]) -> float:
    """How near the spheres come to being tangent to an edge or a corner of the cuts: the
    least ``|distance - radius| / scale`` over every edge and corner line.

    ``planes[axis]`` are the cut planes on that axis (one on a periodic axis, whose
    ``lengths`` entry is its period; two otherwise)."""
    least = np.inf
    offsets = []
    for axis in range(3):
        rows = []
        for plane in planes[axis]:
            delta = centre[:, axis] - plane
            period = lengths[axis]
            if period is not None:
                delta = _wrap(delta, period)
            rows.append(delta)
        offsets.append(rows)
    ratios = []
    for a, b in ((0, 1), (0, 2), (1, 2)):
        for da in offsets[a]:
            for db in offsets[b]:
                ratios.append(np.abs(np.hypot(da, db) - radius) / scale)
    for dx in offsets[0]:
        for dy in offsets[1]:
            for dz in offsets[2]:
                ratios.append(np.abs(np.sqrt(dx * dx + dy * dy + dz * dz) - radius) / scale)
    if ratios and len(centre):
        least = float(np.min(ratios))
    return least


def _choose_windows(candidates: dict[int, list[tuple[tuple[int, float], float]]],
                    face_choice: Any, round_bodies: tuple[NDArray, NDArray, NDArray],
                    box: NDArray, periodic: NDArray, tolerance: float,
                    rank: int) -> dict[int, float]:
    """The offsets of the periodic windows: each axis's best, unless a sphere is then
    tangent to an edge or a corner where two or three cuts meet.

    The axes are ranked one by one by their faces (:func:`_ranked_offsets`); a sphere
    can clear every face and still graze the line where two of them meet (seed 3 of
    the interphase study: a sphere 0.0015 r from tangent to an x-z edge, meshed with
    elements of SICN 0.002 there). When a sphere comes within :data:`_EDGE_FACTOR` face
    tolerances of tangent to an edge or corner, the combinations of each axis's best
    offsets are ranked by their worst face and their worst edge or corner together, and
    the best is the first window tried. The retries (``rank`` 1, 2, ...) then take the
    windows the faces alone chose (``face_choice(rank - 1)``), as they did before: on
    the robustness study's seed 295 the combinations' next best both failed in gmsh
    where the faces' second choice meshed.
    """
    axes = sorted(candidates)
    centre, radius, scale = round_bodies
    if len(axes) < 2 or not len(centre) or tolerance <= 0.0:
        return face_choice(rank)
    first = face_choice(0)
    length = box[1] - box[0]
    lengths = [float(length[a]) if periodic[a] else None for a in range(3)]

    def planes(combo: dict[int, float]) -> list[list[float]]:
        return [[float(box[0, a] + combo[a])] if a in combo else [float(box[0, a]), float(box[1, a])]
                for a in range(3)]

    def score(combo: dict[int, float], keys: list[tuple[int, float]]) -> tuple[int, float]:
        edge = _edge_clearance(centre, radius, scale, planes(combo), lengths)
        faces = min(-k[1] for k in keys)
        tangent = sum(k[0] for k in keys) + int(edge < _EDGE_FACTOR * tolerance)
        return tangent, -min(faces, edge)

    edge = _edge_clearance(centre, radius, scale, planes(first), lengths)
    if edge >= _EDGE_FACTOR * tolerance:  # no sphere grazes an edge or a corner
        return face_choice(rank)
    if rank >= 1:
        return face_choice(rank - 1)
    ranked = []
    for choice in itertools.product(*(candidates[a][:_EDGE_CANDIDATES] for a in axes)):
        combo = {a: offset for a, (_, offset) in zip(axes, choice)}
        ranked.append((score(combo, [key for key, _ in choice]), combo))
    ranked.sort(key=lambda item: item[0])
    return ranked[0][1]


def _circle_extents(circles: list[tuple[NDArray, NDArray, float]], axis: int
                    ) -> tuple[NDArray, NDArray]:
    """Extent along ``axis`` of circles given as ``(centre, normal, radius)``."""
    if not circles:
        return np.zeros(0), np.zeros(0)
    centre = np.array([c[axis] for c, _, _ in circles])
    half = np.array([r * np.sqrt(max(0.0, 1.0 - n[axis] ** 2)) for _, n, r in circles])
    return centre - half, centre + half


def _rim_extents(necks: list[Neck], axis: int) -> tuple[NDArray, NDArray]:
    """Extent along ``axis`` of each neck's rim, the circle bounding its shared disk."""
    if not necks:
        return np.zeros(0), np.zeros(0)
    centre = np.array([n.plane[axis] for n in necks])
    half = np.array([n.radius * np.sqrt(max(0.0, 1.0 - n.axis[axis] ** 2)) for n in necks])
    return centre - half, centre + half


def occ_start_direction(normal: NDArray) -> NDArray[np.float64]:
    """OpenCASCADE's default X direction of an axis system with main direction ``normal``
    (gp_Ax2): the circle where a plane cuts a sphere starts (has its vertex) at its
    centre plus or minus this times its radius, the sign set by the side the cutting
    solid lies on."""
    a, b, c = np.abs(normal)
    if b <= a and b <= c:
        x = np.array([-normal[2], 0.0, normal[0]])
    elif a <= b and a <= c:
        x = np.array([0.0, -normal[2], normal[1]])
    else:
        x = np.array([normal[1], -normal[0], 0.0])
    return x / np.linalg.norm(x)


def _rim_vertices(necks: list[Neck], axis: int) -> tuple[NDArray, NDArray]:
    """Coordinate along ``axis`` of the two points where each neck's rim may have its
    vertex (:func:`occ_start_direction`), and the rim's radius.

    A periodic face a little way from such a point leaves a curve far shorter than
    any element between the vertex and the face's crossing (0.0012 long on seed 25
    of the robustness study, elements of SICN 0.08 about it); the window keeps
    them a tolerance of the rim's radius clear, as it keeps the bodies."""
    if not necks:
        return np.zeros(0), np.zeros(0)
    where = np.array([[n.plane[axis] + s * n.radius * occ_start_direction(n.axis)[axis]
                       for s in (1.0, -1.0)] for n in necks]).ravel()
    return where, np.repeat([n.radius for n in necks], 2)


def _move_cuts(bodies: Packing, box: NDArray, spec: MeshSpec, report: dict,
               necks: list[Neck], rank: int = 0, on_floor: NDArray | None = None,
               outer: Packing | None = None,
               rims: list[tuple[NDArray, NDArray, float]] | None = None) -> NDArray:
    """Offset periodic windows and move the floor and top planes away from tangencies.

    ``outer`` holds the interphases' outer bodies (a row per body): their surfaces keep
    clear of the cuts as the bodies' own do, and so do ``rims``, the circles where two
    interphases meet (``(centre, normal, radius)``, :func:`shell_rims`), as neck rims do.
    """
    box = box.copy()
    scale = inradius(bodies)
    r_min = float(scale.min(initial=1.0))
    tol = spec.face_tolerance
    moved: dict[str, float] = {}
    neck_scale = np.array([n.radius / spec.neck_radius for n in necks])
    rims = rims or []
    rim_scale = np.array([radius for _, _, radius in rims])
    # with gaps, the film of matrix between a body and a plane that moves away from it: a
    # tenth of the body's size, and a quarter of the element size (a film 0.1 r thick under
    # elements of size r still held flat ones: SICN 0.05, seed 225 of the study). Otherwise
    # the tolerance: on a bimodal neck bed the wider film moved the top plane onto a worse
    # place (SICN 0.055 -> 0.021), and without a contact effect no quality is promised
    band = tol * scale
    if spec.contacts == "gap" and tol > 0.0:
        band = np.maximum(band, np.maximum(_GOOD_CLEARANCE * scale,
                                           _FILM * spec.element_size(r_min)))
    if outer is not None:
        scale, band = np.r_[scale, scale], np.r_[band, band]
    candidates: dict[int, list[tuple[tuple[int, float], float]]] = {}
    arguments: dict[int, tuple[NDArray, NDArray, NDArray, Any, float, float, float]] = {}
    extents = {}  # per axis: the bodies' extents, then their interphases'
    for axis in range(3):
        lo, hi = _extents(bodies, axis)
        if outer is not None:
            outer_lo, outer_hi = _extents(outer, axis)
            lo, hi = np.r_[lo, outer_lo], np.r_[hi, outer_hi]
        extents[axis] = lo, hi
    for axis in (int(a) for a in np.flatnonzero(bodies.periodic)):
        lo, hi = extents[axis]
        rim_lo, rim_hi = _rim_extents(necks, axis)
        shell_lo, shell_hi = _circle_extents(rims, axis)
        vertex, vertex_scale = _rim_vertices(necks, axis)
        args = (np.r_[lo, rim_lo, shell_lo, vertex], np.r_[hi, rim_hi, shell_hi, vertex],
                np.r_[scale, neck_scale, rim_scale, vertex_scale], box[0, axis],
                float(box[1, axis] - box[0, axis]), r_min, tol)
        arguments[axis] = args
        ranked = _ranked_offsets(*args, _EDGE_CANDIDATES, stay=False)
        kept = _ranked_offsets(*args, 1, stay=True)  # a window that clears every face
        if kept[0][1] == 0.0 and kept != ranked[:1]:
            ranked = kept + [c for c in ranked if c[1] >= r_min / 12.0][:_EDGE_CANDIDATES - 1]
        candidates[axis] = ranked

    def face_choice(r: int) -> dict[int, float]:  # each axis's choice by its faces alone
        return {axis: _best_offset(*arguments[axis], r) for axis in arguments}

    offsets = _choose_windows(candidates, face_choice, _round_bodies(bodies, outer), box,
                              bodies.periodic, tol, rank)
    for axis in range(3):
        lo, hi = extents[axis]
        if bodies.periodic[axis]:
            offset = offsets[axis]
            box[:, axis] += offset
            moved["xyz"[axis] + "_window_offset"] = offset
            continue
        floor = lo - box[0, axis]
        pinned = False
        if axis == 2 and on_floor is not None:
            floor = np.where(np.r_[on_floor, on_floor] if outer is not None else on_floor,
                             np.inf, floor)
            # the floor cuts the spheres that rest on it in their discs: moving it would
            # leave each a thin film of matrix instead (seed 220 of the robustness study:
            # one sphere 0.012 above the floor moved it, 44 floor spheres were shrunk off
            # it and their necks parted); a sphere near it is settled onto it instead
            pinned = bool(np.any(on_floor))
        if not pinned and (away := _away(floor, band)) > 0.0:
            box[0, axis] -= away
            moved["xyz"[axis] + "min_moved_to"] = float(box[0, axis])
        top = box[1, axis] - hi
        if (away := _away(top, band)) > 0.0:
            box[1, axis] += away
            moved["xyz"[axis] + "max_moved_to"] = float(box[1, axis])
    report["cuts"] = moved
    return box


def _on_floor_after_growth(bodies: Packing, box: NDArray, spec: MeshSpec) -> NDArray:
    """Spheres that touched the floor before growing for necks: the floor cuts them in a disk."""
    grown = np.sqrt(1.0 + spec.neck_radius**2)
    before = bodies.center[:, 2] - bodies.dims[:, 0] / grown - box[0, 2]
    return np.abs(before) <= 1e-6 * bodies.dims[:, 0]


def _settle_on_floor(bodies: Packing, box: NDArray, spec: MeshSpec, necks: list[Neck],
                     report: dict) -> tuple[NDArray, list[Neck]]:
    """The grown spheres the floor cuts in a disc; those within the face tolerance of it
    are settled onto it, with their necks made again.

    A sphere that rests on others just above the floor (within ``face_tolerance``
    of the size) would leave a film of matrix under it. Shrinking it off the floor
    parts it from its neighbours too (the tolerance, 0.02 r, exceeds the neck
    growth, 0.005 r). Instead it takes the radius it would have grown to had it
    rested on the floor, ``sqrt(1 + f^2) (z - floor)`` (the change is in ``mesh.json`` →
    ``effects`` → ``settled_on_floor``), and its necks are found again.
    """
    on_floor = _on_floor_after_growth(bodies, box, spec)
    if not np.any(on_floor):
        return on_floor, necks
    grown = np.sqrt(1.0 + spec.neck_radius**2)
    r = bodies.dims[:, 0]
    bottom = bodies.center[:, 2] - r - box[0, 2]
    near = np.flatnonzero((np.abs(bottom) < spec.face_tolerance * inradius(bodies)) & ~on_floor)
    if not near.size:
        return on_floor, necks
    # the radius it would have grown to had it rested on the floor: g (z - floor)
    factor = grown * (bodies.center[near, 2] - box[0, 2]) / r[near]
    bodies.dims[near] *= factor[:, None]
    on_floor = on_floor.copy()
    on_floor[near] = True
    necks = _remake_necks(necks, bodies, {int(k) for k in near})
    report["settled_on_floor"] = {int(k): float(f) for k, f in zip(near, factor)}
    return on_floor, necks


def _away(distance: NDArray, band: NDArray) -> float:
    """How far to move a non-periodic plane outward so that no body is nearer to it than
    its ``band`` (zero bands: nothing moves).

    ``distance`` is each body's extent to the plane, positive inside. Moving the plane
    out by ``m`` adds ``m`` to every distance; a move can bring a body that stuck out
    further into the band, so the band is cleared again until none is in it (the plane
    ends beyond every body, at worst).
    """
    move = 0.0
    for _ in range(len(distance) + 1):
        near = np.abs(distance + move) < band
        if not np.any(near):
            break
        move += float(np.max(band[near] - (distance[near] + move)))
    return move


def _shrink_tangent(bodies: Packing, box: NDArray, spec: MeshSpec, floor_discs: set[int],
                    report: dict) -> None:
    """Shrink the bodies still tangent to a face until they clear it by the tolerance."""
    scale = inradius(bodies)
    tol = spec.face_tolerance
    factor = np.ones(bodies.n)
    keep_on_floor = np.isin(np.arange(bodies.n), sorted(floor_discs))
    for axis in range(3):
        lo, hi = _extents(bodies, axis)
        centre = bodies.center[:, axis]
        length = float(box[1, axis] - box[0, axis]) if bodies.periodic[axis] else None
        planes = [box[0, axis]] if length else [box[0, axis], box[1, axis]]
        for index, plane in enumerate(planes):
            for extent in (lo, hi):
                gap = extent - plane if length is None else _wrap(extent - plane, length)
                near = np.abs(gap) < tol * scale
                if axis == 2 and index == 0:
                    near &= ~keep_on_floor
                for k in np.flatnonzero(near):
                    to_plane = abs(centre[k] - (extent[k] - gap[k]))
                    reach = abs(extent[k] - centre[k])
                    factor[k] = min(factor[k], max(0.0, to_plane - tol * scale[k]) / reach)
    shrunk = np.flatnonzero(factor < 1.0 - 1e-12)  # not a body exactly at the tolerance
    bodies.dims[shrunk] *= factor[shrunk, None]
    report["shrunk_for_faces"] = {int(k): float(factor[k]) for k in shrunk}


def _resize_tangent_necks(necks: list[Neck], bodies: Packing, box: NDArray, spec: MeshSpec,
                          report: dict) -> list[Neck]:
    """Change the radius of a neck whose rim is tangent to a face, by the smaller change
    that takes the rim a tolerance away from it (inside or across).

    The disk is where the two spheres meet their radical plane, so its radius is
    changed through theirs: with the plane kept, ``r_i = sqrt(t_i^2 + a^2)`` for
    each sphere at distance ``t_i`` from it (0.2 % of the radius for a 20 %
    change of a neck of 0.1 r). The other necks of those spheres are then found
    again for the new radii.
    """
    periodic = bodies.periodic
    tol = spec.face_tolerance
    changed: dict[str, float] = {}
    radii: dict[int, float] = {}
    for neck in necks:
        radius = neck.radius
        scale = neck.radius / spec.neck_radius
        for axis in range(3):
            spread = np.sqrt(max(0.0, 1.0 - neck.axis[axis] ** 2))
            if spread < 1e-9:
                continue
            length = float(box[1, axis] - box[0, axis]) if periodic[axis] else None
            planes = [box[0, axis]] if length else [box[0, axis], box[1, axis]]
            for plane in planes:
                offset = neck.plane[axis] - plane
                if length is not None:
                    offset = float(_wrap(np.array([offset]), length)[0])
                reach = radius * spread
                if abs(abs(offset) - reach) < tol * scale:
                    shrink = (abs(offset) - tol * scale) / spread
                    grow = (abs(offset) + tol * scale) / spread
                    radius = shrink if radius - shrink <= grow - radius and shrink > 0 else grow
        if radius != neck.radius:
            changed[f"{neck.first}-{neck.second}"] = radius / neck.radius
            for k, point in ((neck.first, neck.plane), (neck.second, neck.plane + neck.shift)):
                to_plane = float(np.linalg.norm(point - bodies.center[k]))
                radii[k] = float(np.sqrt(to_plane**2 + radius**2))
    report["necks_resized_for_faces"] = changed
    if not radii:
        return necks
    for k, radius in radii.items():
        bodies.dims[k] *= radius / float(bodies.dims[k, 0])
    return _remake_necks(necks, bodies, set(radii))


#: a neck narrower than this fraction of ``mesh.neck_radius`` (times the smaller radius),
#: and than ``WIDE_ENOUGH`` of the smaller radius, is widened to the smaller of the two
NARROWEST_NECK = 0.5
#: a neck of 0.05 r between two spheres of radius r opens a wedge of 5.7 degrees
WIDE_ENOUGH = 0.05


def _widen_narrow_necks(bodies: Packing, necks: list[Neck], spec: MeshSpec,
                        report: dict) -> list[Neck]:
    """Grow the smaller sphere of each pair whose neck is narrower than
    ``min(NARROWEST_NECK x neck_radius, WIDE_ENOUGH)`` of the smaller radius until it is
    that wide.

    Spheres grown by ``sqrt(1 + f^2)`` overlap wherever they were closer than
    about ``f^2 r / 2``, not only where they touched, and a pair just inside that
    distance shares a neck of any radius down to zero. The matrix wedge about a rim
    of radius ``a`` opens at ``asin(a / r1) + asin(a / r2)``, and an element in a
    wedge of angle ``w`` has SICN at most about ``0.03 w`` (w in degrees): a neck of
    0.006 r (a wedge of 0.7 degrees) kept SICN 0.02-0.07 about it whatever the sizes
    (seed 227 of the robustness study). The growth asked is small (a neck of 0.05 r
    in a pair of unit spheres 0.002 r more overlap), is listed in ``mesh.json`` →
    ``effects`` → ``necks_widened`` (pair → the grown sphere's radius factor), and the
    grown sphere's necks are found again (a new narrow one is widened in turn).
    """
    widened: dict[str, float] = {}
    r = bodies.dims[:, 0]
    least = min(NARROWEST_NECK * spec.neck_radius, WIDE_ENOUGH)
    for _ in range(4):
        # (1 % short of the least: the growth itself raises the smaller radius it is of)
        narrow = [n for n in necks if n.radius < 0.99 * least * min(r[n.first], r[n.second])]
        grown: set[int] = set()
        for neck in narrow:
            i, j = neck.first, neck.second
            if i in grown or j in grown or i == j:
                continue
            small, other = (j, i) if r[j] <= r[i] else (i, j)
            target = least * float(r[small])
            distance = float(np.linalg.norm(bodies.center[j] - neck.shift - bodies.center[i]))
            # the other sphere fixed, the circle of radius ``target`` on it lies at
            # sqrt(r_o^2 - target^2) from its centre: the smaller sphere reaches it there
            reach = distance**2 + r[other] ** 2 - 2.0 * distance * np.sqrt(r[other] ** 2 - target**2)
            factor = float(np.sqrt(max(reach, 0.0))) / float(r[small])
            if factor <= 1.0:
                continue
            bodies.dims[small] *= factor
            widened[f"{i}-{j}"] = widened.get(f"{i}-{j}", 1.0) * factor
            grown.add(small)
        if not grown:
            break
        necks = _remake_necks(necks, bodies, grown)
    if widened:
        report["necks_widened"] = widened
    return necks


def _remake_necks(necks: list[Neck], bodies: Packing, spheres: set[int]) -> list[Neck]:
    """The necks of ``spheres`` found again for their present radii; the others kept."""
    kept = [n for n in necks if n.first not in spheres and n.second not in spheres]
    return kept + _neck_pairs(bodies, spheres)


def prepare(packing: Packing, spec: MeshSpec, attempt: int = 0) -> Prepared:
    """Apply the scene's contact effect and move the box cuts away from tangencies.

    ``attempt`` > 0 takes the next best periodic windows (a retry when gmsh
    failed on the periodic faces of the best one).

    Returns a :class:`Prepared` whose ``report`` says what changed: the
    effect, the contacts it treated, the moved cuts, shrunk particles and the
    analytic volume fraction before and after.
    """
    bodies = Packing(packing.box.copy(), packing.periodic.copy(), packing.kind.copy(),
                     packing.center.copy(), packing.rotation.copy(), packing.dims.copy(),
                     packing.phase.copy(), list(packing.population_names))
    report: dict[str, object] = {"contacts": spec.contacts}
    pairs, separation = _contact_pairs(bodies, spec.contact_tolerance)
    necks: list[Neck] = []
    if spec.contacts == "gap":
        bodies.dims *= 1.0 - 0.5 * spec.gap
        report["scale"] = 1.0 - 0.5 * spec.gap
    elif spec.contacts == "neck":
        necks = _necks(bodies, spec.neck_radius)
    report["n_contacts"] = int(len(pairs))
    if spec.contacts is None:
        _open_near_contacts(bodies, report)
    on_floor = None
    if spec.contacts == "neck":
        on_floor, necks = _settle_on_floor(bodies, packing.box, spec, necks, report)
        necks = _widen_narrow_necks(bodies, necks, spec, report)
    thickness = (spec.interphase_thickness(list(packing.population_names))
                 if spec.interphase is not None else None)
    # the shells as the bodies are now: what the cuts keep clear of (made again once the
    # bodies tangent to a face have shrunk)
    early = build_shells(bodies, thickness)[0] if thickness else {}
    outer = outer_bodies(bodies, early) if thickness else None
    rims = shell_rims(bodies, early)
    box = _move_cuts(bodies, packing.box, spec, report, necks, attempt, on_floor, outer, rims)
    necks = _resize_tangent_necks(necks, bodies, box, spec, report)
    floor_discs: list[int] = []
    if on_floor is not None:
        floor_discs = [int(k) for k in np.flatnonzero(on_floor)]
    _shrink_tangent(bodies, box, spec, set(floor_discs), report)
    shrunk: dict[int, float] = report["shrunk_for_faces"]  # type: ignore[assignment]
    necks = _refit_necks(necks, bodies, set(shrunk), report)
    report["n_necks"] = len(necks)
    report["floor_discs"] = len(floor_discs)
    shells: dict[int, Shell] = {}
    if thickness and any(thickness):
        shells, interphase = build_shells(bodies, thickness)
        _refuse_touching_shells(bodies, pairs, spec, set(shells))
        interphase["volumes"] = shell_report(bodies, shells)
        report["interphase"] = interphase
    return Prepared(bodies, box, necks, floor_discs, pairs, report, shells, attempt)


def _refuse_touching_shells(bodies: Packing, pairs: NDArray[np.int64], spec: MeshSpec,
                            shelled: set[int]) -> None:
    """Touching spheres leave their interphases no room between them: say what to set."""
    if spec.contacts is not None or not len(pairs) or not bodies.is_spheres:
        return
    has = np.isin(np.arange(bodies.n), sorted(shelled))
    touching = pairs[has[pairs[:, 0]] | has[pairs[:, 1]]]
    if len(touching):
        shown = ", ".join(f"{i}-{j}" for i, j in touching[:8])
        raise InputError(f"mesh.interphase: {len(touching)} particle pair(s) touch or nearly "
                         f"touch (within contact_tolerance {spec.contact_tolerance:g} of the "
                         f"smaller radius; first: {shown}), and an interphase between them "
                         "would be a film of zero thickness: set mesh.contacts = \"gap\"")


def _refit_necks(necks: list[Neck], bodies: Packing, shrunk: set[int],
                 report: dict) -> list[Neck]:
    """Put the necks of shrunk spheres back on the radical plane of the radii they now have.

    A neck's plane was placed for the grown radii; a sphere shrunk off a face
    would otherwise meet that plane in a smaller disk than its partner, and a
    film of matrix thinner than the shrinkage would part them. A pair that no
    longer overlaps loses its neck.
    """
    if not shrunk:
        return necks
    r = bodies.radius
    out, parted = [], []
    for neck in necks:
        i, j = neck.first, neck.second
        if i not in shrunk and j not in shrunk:
            out.append(neck)
            continue
        image = bodies.center[j] - neck.shift
        distance = float(np.linalg.norm(image - bodies.center[i]))
        if distance >= r[i] + r[j]:
            parted.append(f"{i}-{j}")
            continue
        to_plane = (distance**2 + r[i] ** 2 - r[j] ** 2) / (2.0 * distance)
        disk = float(np.sqrt(max(0.0, r[i] ** 2 - to_plane**2)))
        out.append(replace(neck, plane=bodies.center[i] + to_plane * neck.axis, radius=disk))
    report["necks_refitted"] = sum(1 for n in necks if n.first in shrunk or n.second in shrunk)
    if parted:
        report["necks_parted_by_shrinking"] = parted
    return out


def _cap(radius: NDArray, height: NDArray) -> NDArray:
    height = np.clip(height, 0.0, 2.0 * radius)
    return np.pi * height**2 * (3.0 * radius - height) / 3.0


def analytic_phase_volumes(prepared: Prepared) -> dict[str, float] | None:
    """Exact volume of each phase inside the box, from formulas (spheres only).

    Each sphere counts in the slab between the box's z planes (spheres cut by
    the floor or top plane in part; x and y are periodic), or whole when z is
    periodic too; a neck removes from each sphere the cap beyond its radical plane.
    Independent of the CAD model, so the two can check each other.
    """
    from rvegen.analysis import sphere_volume_in_slab

    bodies = prepared.bodies
    if not bodies.is_spheres or not np.all(bodies.periodic[:2]):
        return None
    r = bodies.radius
    if bodies.periodic[2]:  # what leaves through one z face comes back through the other
        volume = 4.0 / 3.0 * np.pi * r**3
    else:
        volume = sphere_volume_in_slab(bodies.center[:, 2], r, prepared.box[0, 2],
                                       prepared.box[1, 2])
    for neck in prepared.necks:
        for k, point in ((neck.first, neck.plane), (neck.second, neck.plane + neck.shift)):
            distance = float(np.linalg.norm(point - bodies.center[k]))
            volume[k] -= float(_cap(np.array(r[k]), np.array(r[k] - distance)))
    out: dict[str, float] = {}
    for phase in np.unique(bodies.phase):
        out[str(int(phase) + 1)] = float(volume[bodies.phase == phase].sum())
    if prepared.shells:
        shells = _analytic_shell_volumes(prepared)
        if shells is None:
            return None
        populations = len(bodies.population_names) or int(bodies.phase.max()) + 1
        for k, value in shells.items():
            key = str(populations + 1 + int(bodies.phase[k]))
            out[key] = out.get(key, 0.0) + value
    total = float(np.prod(prepared.box[1] - prepared.box[0]))
    out["0"] = total - sum(out.values())
    return out


def _analytic_shell_volumes(prepared: Prepared) -> dict[int, float] | None:
    """Each sphere's interphase volume inside the box, from formulas; None where a formula
    does not reach (two caps of one shell that meet, or a cut shell that a z plane cuts too).

    A shell is its outer ball less the caps beyond its planes, less its inclusion. The
    planes separate the inclusions, so no cap reaches into the shell's own inclusion.
    """
    from rvegen.analysis import sphere_volume_in_slab
    from rvegen.mesh.interphase import sphere_shell_volume

    bodies = prepared.bodies
    z0, z1 = float(prepared.box[0, 2]), float(prepared.box[1, 2])
    out: dict[int, float] = {}
    for k, shell in prepared.shells.items():
        r, big, centre = float(bodies.dims[k, 0]), float(shell.dims[0]), bodies.center[k]
        whole = sphere_shell_volume(bodies, k, shell)
        if whole is None:
            return None
        crosses = not bodies.periodic[2] and (centre[2] - big < z0 or centre[2] + big > z1)
        if crosses and (shell.planes or shell.holes):
            return None
        if crosses:
            z = np.array([centre[2]])
            out[k] = float(sphere_volume_in_slab(z, np.array([big]), z0, z1)[0]
                           - sphere_volume_in_slab(z, np.array([r]), z0, z1)[0])
        else:
            out[k] = whole
    return out
