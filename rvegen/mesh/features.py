"""Sizes at the model's small features: curves that come close, and short curves.

A box face, a neck disk, a sphere's seam and the cut circles of several bodies
make curves that the boolean leaves wherever the geometry puts them: a neck
rim's own vertex 0.002 from where a seam crosses it (a curve 0.002 long), a
face circle passing 0.007 from a box edge. The element size there is the
scene's ``h``, so every element that touches such a place spans a feature far
thinner than itself and is flat (SICN 0.02-0.05 on the neck beds of the
robustness study), and no flip or smoothing can help, since nothing moves the
nodes of curves and points.

These are the places where the local feature size (Ruppert; Shewchuk) is far
below ``h``. They are found on the model itself, before meshing:

- two curves that share no vertex and come closer than ``FEATURE_SHARE * h``
  (sampled at ``h / 8``, then zoomed in on the closest pair of samples to
  ``h / 2000``); the feature is at the midpoint of the closest approach, its
  width that distance. Where the approach is at a curve's end it is a point
  feature, as a short curve is;
- a curve shorter than ``FEATURE_SHARE * h``; the feature is at each end, its
  width the curve's length;
- a model vertex that ends a curve (not a closed curve's own vertex) closer than
  ``FEATURE_SHARE * h`` to a surface it does not bound, a point feature;
- a curve that passes closer than ``FEATURE_SHARE * h`` to a plane face it shares
  no vertex with (a sphere's seam skimming the floor beside its floor disc), a
  lens as two curves' approach is.

Curves that meet at a vertex are not a feature (their corner angle is what it
is; refining does not change it). Elements at a point feature are at most
``SHORT_SIZE`` times its width, at two curves' closest approach ``CLOSE_SIZE``
times it, and grow by ``FEATURE_GRADING`` per unit of distance from there: a
Distance field on free model points (not part of the mesh) through a Threshold
field at point features (a linear ramp, evaluated natively: 27 MathEval fields
cost 3 x the volume meshing of seed 43 of the robustness study) and a MathEval
field at lenses, evaluated in gmsh, one per group of sizes within a factor of 2. Features
whose size would be ``h`` or more set nothing. Widths below ``FEATURE_FLOOR * h``
are taken as that (OpenCASCADE's vertex tolerance leaves pairs 1e-7 apart that
no mesh should resolve). The mesher installs these fields whenever
``mesh.quality_floor`` is above 0 (the default).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvegen.mesh.sizing import point_distance, ramp_field, size_classes, size_field

__all__ = ["feature_fields", "small_features"]

#: a curve, or two curves' closest approach, narrower than this share of ``h`` is a feature
FEATURE_SHARE = 0.5
#: sizes grow from a feature's width by this much per unit of distance
FEATURE_GRADING = 0.5
#: widths below this share of ``h`` are refined only down to it
FEATURE_FLOOR = 1e-3
#: a feature's kinds
SHORT_CURVE, CLOSE_CURVES = 0, 1
#: elements at a short curve are at most this multiple of its length (a tetrahedron with
#: one edge 1 and the rest 4 can have SICN 0.45)
SHORT_SIZE = 4.0
#: elements at two curves' closest approach are at most this multiple of the distance
#: between them there and about it (a sphere's two cut circles 0.002 apart near a box
#: edge, h = 0.2: SICN 0.17 at 8, 0.09 at 16, 0.03 without; tests/mesh/test_features.py)
CLOSE_SIZE = 8.0
#: a lens parts no slower than one of this radius, in multiples of ``h`` (the fields are
#: about a point: nearly parallel curves would otherwise refine a ball, not a strip)
LENS_CAP = 4.0
#: curves are sampled at this share of ``h``
_SPACING = 0.125


def _samples(gmsh: Any, tag: int, spacing: float) -> tuple[NDArray, NDArray, float]:
    """Points along curve ``tag`` about ``spacing`` apart (ends included), their
    parameters, and the curve's length."""
    lo, hi = gmsh.model.getParametrizationBounds(1, tag)
    t = np.linspace(lo[0], hi[0], 17)
    xyz = np.asarray(gmsh.model.getValue(1, tag, t), float).reshape(-1, 3)
    length = float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())
    count = int(min(4000, max(16, np.ceil(length / spacing))))
    if count > 16:
        t = np.linspace(lo[0], hi[0], count + 1)
        xyz = np.asarray(gmsh.model.getValue(1, tag, t), float).reshape(-1, 3)
        length = float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())
    return xyz, t, length


def _closest(gmsh: Any, a: int, b: int, ta: float, tb: float, step_a: float, step_b: float,
             bounds: dict[int, tuple[float, float]]) -> tuple[NDArray, NDArray, float, float]:
    """The closest approach of curves ``a`` and ``b`` near parameters ``ta`` and ``tb``.

    Zooms in twice on the closest pair of 33 x 33 points within a parameter step of
    each (alternating projections creep along near-tangent curves, and
    OpenCASCADE projects on the untrimmed curve)."""
    for _ in range(3):
        ua = np.clip(ta + step_a * np.linspace(-1.0, 1.0, 33), *bounds[a])
        ub = np.clip(tb + step_b * np.linspace(-1.0, 1.0, 33), *bounds[b])
        pa = np.asarray(gmsh.model.getValue(1, a, ua), float).reshape(-1, 3)
        pb = np.asarray(gmsh.model.getValue(1, b, ub), float).reshape(-1, 3)
        gaps = np.linalg.norm(pa[:, None] - pb[None], axis=2)
        i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
        ta, tb = float(ua[i]), float(ub[j])
        step_a, step_b = step_a / 16.0, step_b / 16.0
    return pa[i], pb[j], ta, tb


def _lens_radius(gmsh: Any, a: int, b: int, on_a: NDArray, ta: float, tb: float,
                 step_a: float, step_b: float, width: float,
                 bounds: dict[int, tuple[float, float]]) -> float:
    """How fast curves ``a`` and ``b`` part from their closest approach: ``R`` in
    ``t(s) = w + s^2 / R``, from their distance two sample steps either side (the
    smaller ``R`` of the two sides; infinite if neither side can be measured)."""
    out = np.inf
    lo, hi = bounds[a]
    for steps in (2.0, 4.0, 8.0):  # far enough along that the parting is measurable
        ub = np.clip(tb + step_b * steps * np.linspace(-2.0, 2.0, 257), *bounds[b])
        pb = np.asarray(gmsh.model.getValue(1, b, ub), float).reshape(-1, 3)
        for side in (-steps, steps):
            u = float(np.clip(ta + side * step_a, lo, hi))
            p = np.asarray(gmsh.model.getValue(1, a, [u]), float)
            along = float(np.linalg.norm(p - on_a))
            if along <= 2.0 * width:
                continue
            apart = float(np.linalg.norm(pb - p, axis=1).min()) - width
            out = min(out, along * along / max(apart, 1e-12 * along))
        if np.isfinite(out):
            break
    return out


def _closest_samples(pairs: NDArray, xyz: NDArray, tags: NDArray, ends: dict[int, set[int]]
                     ) -> list[tuple[int, int, float, int, int]]:
    """For each pair of curves (``a < b``) that share no vertex and have samples in
    ``pairs`` (sample indices), the closest such samples: ``(a, b, gap, i on a, j on b)``."""
    if not len(pairs):
        return []
    pairs = pairs[tags[pairs[:, 0]] != tags[pairs[:, 1]]]
    swap = tags[pairs[:, 0]] > tags[pairs[:, 1]]
    pairs[swap] = pairs[swap][:, ::-1]
    a, b = tags[pairs[:, 0]], tags[pairs[:, 1]]
    span = int(tags.max()) + 1
    key = a * span + b
    by_vertex: dict[int, list[int]] = {}
    for c, vs in ends.items():
        for v in vs:
            by_vertex.setdefault(v, []).append(c)
    meeting = [min(c, d) * span + max(c, d) for cs in by_vertex.values()
               for c in cs for d in cs if c != d]  # curves that meet at a vertex: a corner
    keep = ~np.isin(key, np.asarray(meeting, np.int64))
    pairs, key = pairs[keep], key[keep]
    gap = np.linalg.norm(xyz[pairs[:, 0]] - xyz[pairs[:, 1]], axis=1)
    order = np.lexsort((gap, key))
    first = order[np.r_[True, key[order][1:] != key[order][:-1]]] if len(order) else order
    return [(int(tags[pairs[m, 0]]), int(tags[pairs[m, 1]]), float(gap[m]), int(pairs[m, 0]),
             int(pairs[m, 1])) for m in first]


def _curves_near_planes(gmsh: Any, surfaces: list[int], boxes: NDArray, curves: list[int],
                        ends: dict[int, set[int]], xyz: NDArray, tags: NDArray, params: NDArray,
                        steps: NDArray, reach: float, tree: Any,
                        bounds: dict[int, tuple[float, float]]
                        ) -> list[tuple[NDArray, float, float]]:
    """Where a curve passes closer than ``reach`` to a plane face it shares no vertex
    with (a sphere's seam skimming the floor beside a floor disc): the midpoint of the
    closest approach, its width, and the lens radius ``R`` in ``w + s^2 / R`` from the
    samples either side (infinite where the curve ends first)."""
    corners: dict[int, set[int]] = {s: set() for s in surfaces}
    for c in curves:
        for s in gmsh.model.getAdjacencies(1, c)[0]:
            if int(s) in corners:
                corners[int(s)].update(ends[c])
    found = []
    for k, surface in enumerate(surfaces):
        if gmsh.model.getType(2, surface) != "Plane":
            continue
        lo, hi = boxes[k, :3], boxes[k, 3:]
        near = np.asarray(tree.query_ball_point(0.5 * (lo + hi),
                                                0.5 * float(np.linalg.norm(hi - lo)) + reach),
                          np.int64)
        if not len(near):
            continue
        near = near[np.all((xyz[near] >= lo - reach) & (xyz[near] <= hi + reach), axis=1)]
        normal = np.asarray(gmsh.model.getNormal(surface, [0.0, 0.0]), float)[:3]
        normal /= np.linalg.norm(normal)
        offset = float(normal @ (0.5 * (lo + hi)))
        apart = np.abs(xyz[near] @ normal - offset)  # the samples near the face only
        keep = (apart < reach) & (apart > 1e-9 * reach)
        close, apart = near[keep], apart[keep]
        best: dict[int, int] = {}  # curve -> its closest sample, as an index into ``close``
        for m, i in enumerate(close):
            c = int(tags[i])
            if ends[c] & corners[surface]:
                continue  # they meet at a vertex
            if c not in best or apart[m] < apart[best[c]]:
                best[c] = m
        best = {c: int(close[m]) for c, m in best.items()}
        for c, i in best.items():
            lo_c, hi_c = bounds[c]
            t, step = float(params[i]), float(steps[i])
            for _ in range(3):  # zoom in on the closest approach
                u = np.clip(t + step * np.linspace(-1.0, 1.0, 33), lo_c, hi_c)
                p = np.asarray(gmsh.model.getValue(1, c, u), float).reshape(-1, 3)
                d = np.abs(p @ normal - offset)
                t, step = float(u[int(np.argmin(d))]), step / 16.0
            point, width = p[int(np.argmin(d))], float(d.min())
            foot = point - (point @ normal - offset) * normal
            if not gmsh.model.isInside(2, surface, foot):
                continue
            lens = float(np.inf)
            for reach_out in (2.0, 4.0, 8.0):  # the parting, far enough to be measured
                for side in (-reach_out, reach_out):
                    at = float(np.clip(t + side * float(steps[i]), lo_c, hi_c))
                    q = np.asarray(gmsh.model.getValue(1, c, [at]), float)
                    along = float(np.linalg.norm(q - point))
                    apart = abs(float(q @ normal) - offset)
                    if along > 2.0 * width and apart > width:
                        lens = min(lens, along * along / (apart - width))
                if np.isfinite(lens):
                    break
            found.append((0.5 * (point + foot), width, lens))
    return found


def small_features(gmsh: Any, size: float, share: float = FEATURE_SHARE
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64],
                              NDArray[np.float64], dict[str, int]]:
    """Centres, widths, kinds and lens radii of the model's features narrower than
    ``share * size``.

    Returns ``(centres (m, 3), widths (m,), kinds (m,), lenses (m,), counts)``; a kind
    is :data:`SHORT_CURVE` (a point feature) or :data:`CLOSE_CURVES` (two curves
    parting as ``w + s^2 / R`` from their closest approach, ``R`` in ``lenses``;
    infinite for point features); the counts are of each source.
    """
    from scipy.spatial import cKDTree

    reach = share * size
    curves = [int(t) for _, t in gmsh.model.getEntities(1)]
    ends = {c: {int(v) for v in gmsh.model.getAdjacencies(1, c)[1]} for c in curves}
    vertex = {int(v): np.asarray(gmsh.model.getValue(0, int(v), []), float)
              for _, v in gmsh.model.getEntities(0)}
    points, owner, along, spacing = [], [], [], []
    bounds: dict[int, tuple[float, float]] = {}  # each curve's parameter range
    centres, widths, kinds, lenses = [], [], [], []
    short = 0
    for c in curves:
        xyz, t, length = _samples(gmsh, c, _SPACING * size)
        bounds[c] = (float(t[0]), float(t[-1]))
        points.append(xyz)
        owner.append(np.full(len(xyz), c))
        along.append(t)
        spacing.append(np.full(len(t), t[1] - t[0]))
        if 0.0 < length < reach and len(ends[c]) == 2:
            short += 1
            for v in ends[c]:
                centres.append(vertex[v])
                widths.append(length)
                kinds.append(SHORT_CURVE)
                lenses.append(np.inf)
    close = 0
    if points:
        xyz = np.concatenate(points)
        tags = np.concatenate(owner)
        params, steps = np.concatenate(along), np.concatenate(spacing)
        tree = cKDTree(xyz)
        best = _closest_samples(tree.query_pairs(reach, output_type="ndarray"), xyz, tags, ends)
        for a, b, gap, i, j in best:
            back, near, ta, tb = _closest(gmsh, a, b, params[i], params[j], steps[i], steps[j],
                                          bounds)
            width = min(gap, float(np.linalg.norm(back - near)))
            if width < reach:
                close += 1
                centres.append(0.5 * (back + near))
                widths.append(width)
                # a curve's end (not a closed curve's vertex) near the other curve is a point
                # feature, like a short curve
                tips = [v for c in (a, b) if len(ends[c]) == 2 for v in ends[c]]
                at_end = any(min(np.linalg.norm(vertex[v] - back), np.linalg.norm(vertex[v] - near))
                             < width for v in tips)
                lens = np.inf if at_end else _lens_radius(gmsh, a, b, back, ta, tb, steps[i],
                                                          steps[j], width, bounds)
                # a parting that cannot be measured (the curves end first) is a point feature
                kinds.append(CLOSE_CURVES if np.isfinite(lens) else SHORT_CURVE)
                lenses.append(min(lens, LENS_CAP * size))
    near_surface = 0
    surfaces = [int(t) for _, t in gmsh.model.getEntities(2)]
    boxes = np.array([gmsh.model.getBoundingBox(2, t) for t in surfaces], float).reshape(-1, 6)
    if surfaces and vertex:
        touching: dict[int, set[int]] = {}
        for c in curves:
            up = {int(t) for t in gmsh.model.getAdjacencies(1, c)[0]}
            for v in ends[c]:
                touching.setdefault(v, set()).update(up)
        corners = sorted({v for c in curves if len(ends[c]) == 2 for v in ends[c]})
        candidates: dict[int, list[int]] = {}  # surface index -> vertices near its box
        if corners:  # (a closed curve's own vertex is not one: the curve is smooth there)
            at = np.array([vertex[v] for v in corners])
            lo, hi = boxes[:, :3] - reach, boxes[:, 3:] + reach
            # the vertices in each padded box, through a tree of the vertices (a scan of
            # every box per vertex cost 18 s on a 2,764-sphere neck bed)
            found = cKDTree(at).query_ball_point(0.5 * (lo + hi),
                                                 0.5 * np.linalg.norm(hi - lo, axis=1))
            for index, near in enumerate(found):
                for m in sorted(near):
                    v = corners[m]
                    if (np.all(lo[index] <= at[m]) and np.all(at[m] <= hi[index])
                            and surfaces[index] not in touching.get(v, ())):
                        candidates.setdefault(index, []).append(v)
        for slot, listed in candidates.items():
            surface = surfaces[slot]
            at = np.array([vertex[v] for v in listed])
            try:  # the projection is on the untrimmed surface: kept only if on the face
                feet = np.asarray(gmsh.model.getClosestPoint(2, surface, at.ravel())[0],
                                  float).reshape(-1, 3)
            except Exception:  # noqa: BLE001 - OpenCASCADE cannot project on some surfaces
                continue
            gaps = np.linalg.norm(feet - at, axis=1)
            for m in np.flatnonzero(gaps < reach):
                if not gmsh.model.isInside(2, surface, feet[m]):
                    continue
                near_surface += 1
                centres.append(0.5 * (at[m] + feet[m]))
                widths.append(float(gaps[m]))
                kinds.append(SHORT_CURVE)
                lenses.append(np.inf)
    near_plane = 0
    if surfaces and points:
        for feature in _curves_near_planes(gmsh, surfaces, boxes, curves, ends, xyz, tags,
                                           params, steps, reach, tree, bounds):
            near_plane += 1
            centres.append(feature[0])
            widths.append(feature[1])
            kinds.append(CLOSE_CURVES if np.isfinite(feature[2]) else SHORT_CURVE)
            lenses.append(min(feature[2], LENS_CAP * size))
    centres_a = np.asarray(centres, float).reshape(-1, 3)
    return (centres_a, np.asarray(widths, float), np.asarray(kinds, np.int64),
            np.asarray(lenses, float),
            {"close_curves": close, "short_curves": short, "vertices_near_surfaces": near_surface,
             "curves_near_planes": near_plane})


def feature_fields(gmsh: Any, size: float,
                   other: Callable[[NDArray], NDArray] | None = None,
                   cell: tuple[NDArray, NDArray] | None = None
                   ) -> tuple[list[int], float, dict[str, Any]]:
    """Size fields at the model's small features; returns the fields, the finest size set,
    and a report (features found, those that set a size, the narrowest width).

    ``other`` gives the sizes other fields already ask at given points (the gap
    beds' lens fields): two curves' approach where they ask no more than twice its
    own size is left to them (it is the same lens, seen where a face cuts it).

    With ``cell`` (the box and its periodic axes), a feature whose sizes reach a periodic
    face is repeated at its periodic images (``periodic_copies`` in the report): a face
    and its image are meshed alike (gmsh copies the master's mesh), and a feature on one
    side only, such as a curve 0.006 long where a neck's rim crosses the face (seed 43 of
    the robustness study), must size both."""
    centres, widths, kinds, lenses, counts = small_features(gmsh, size)
    report: dict[str, Any] = dict(counts)
    widths = np.maximum(widths, FEATURE_FLOOR * size)
    point = kinds == SHORT_CURVE
    sizes = widths * np.where(point, SHORT_SIZE, CLOSE_SIZE)
    binding = sizes < size
    if other is not None and binding.any():
        covered = ~point & (np.asarray(other(centres), float) <= 2.0 * sizes)
        report["left_to_gap_fields"] = int((binding & covered).sum())
        binding &= ~covered
    report["refined"] = int(binding.sum())
    if not binding.any():
        return [], size, report
    report["narrowest"] = float(widths[binding].min())
    centres, sizes, point = centres[binding], sizes[binding], point[binding]
    lenses = np.where(point, 1.0, np.maximum(lenses[binding], FEATURE_FLOOR * size))
    key = size_classes(sizes) * 64 + np.where(point, -1.0, size_classes(lenses))
    fields = []
    copies = 0
    for level in np.unique(key):
        members = key == level
        least = float(sizes[members].min())
        lens = float(lenses[members].min())
        # where the sizes reach h: a ramp least + g D, or a lens CLOSE_SIZE x (w + D^2 / R)
        reach = ((size - least) / FEATURE_GRADING if point[members][0]
                 else float(np.sqrt((size - least) * lens / CLOSE_SIZE)))
        distance, added = point_distance(gmsh, centres[members], reach, cell)
        copies += added
        fields.append(ramp_field(gmsh, distance, least, FEATURE_GRADING, size)
                      if point[members][0] else
                      size_field(gmsh, distance, f"{least!r} + {CLOSE_SIZE / lens!r} * D * D"))
    gmsh.model.occ.synchronize()  # the fields' points, once
    report["periodic_copies"] = copies
    return fields, float(sizes.min()), report
