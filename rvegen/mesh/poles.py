"""Where the parametric poles and seam of each round body go.

OpenCASCADE parametrises a sphere by
longitude and latitude: two singular poles and a seam meridian. When a box
plane, a neck plane or a contact passes close to a pole, the cut curve runs
through the singularity of the parameter plane; gmsh's surface mesher then
fails on that piece, splits its boundary edges and tries again, and so changes
the 1-D mesh of one periodic curve but not of its partner ("curve N has 11
vertices, whereas correspondant M has 5"). The body is the same whichever way
its parametrisation turns, so each body's poles are turned to the direction,
of a fixed set, farthest from every plane and contact that cuts it, and its
seam about them to where it meets every cut circle at an angle (a seam grazing a
neck rim leaves curves a hair apart there). Periodic images are copies of one
solid, so they turn alike.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rvegen.mesh.effects import Prepared
from rvegen.packing import SPHERE, TRUNCATED_CONE
from rvegen.shapes import bounding_radius

__all__ = ["cuts", "pole_frames"]


def _directions(count: int = 48) -> NDArray[np.float64]:
    """Unit vectors spread over a hemisphere (a Fibonacci set), the axes first."""
    k = np.arange(count) + 0.5
    z = k / count
    phi = np.pi * (1.0 + 5.0**0.5) * k
    rho = np.sqrt(1.0 - z * z)
    spread = np.c_[rho * np.cos(phi), rho * np.sin(phi), z]
    return np.concatenate([np.eye(3), spread])


_CANDIDATES = _directions()


def _planes(centre: NDArray, reach: float, box: NDArray, periodic: NDArray
            ) -> list[tuple[NDArray, float]]:
    """Box planes (normal, offset) that come within ``reach`` of ``centre``, periodic copies too."""
    out = []
    size = box[1] - box[0]
    for axis in range(3):
        normal = np.eye(3)[axis]
        if periodic[axis]:
            first = np.floor((centre[axis] - reach - box[0, axis]) / size[axis])
            last = np.ceil((centre[axis] + reach - box[0, axis]) / size[axis])
            offsets = box[0, axis] + size[axis] * np.arange(first, last + 1)
        else:
            offsets = box[:, axis]
        out += [(normal, float(o)) for o in offsets if abs(o - centre[axis]) <= reach]
    return out


def cuts(prepared: Prepared) -> tuple[list[list[tuple[NDArray, float]]], list[list[NDArray]]]:
    """Per body: the planes (unit normal, offset) of the box faces and necks that cut it, and
    the points where it touches another body."""
    bodies = prepared.bodies
    reach = bounding_radius(bodies)
    planes = [_planes(bodies.center[k], float(reach[k]), prepared.box, bodies.periodic)
              for k in range(bodies.n)]
    points: list[list[NDArray]] = [[] for _ in range(bodies.n)]
    for neck in prepared.necks:
        planes[neck.first].append((neck.axis, float(neck.axis @ neck.plane)))
        other = neck.plane + neck.shift
        planes[neck.second].append((neck.axis, float(neck.axis @ other)))
    size = prepared.box[1] - prepared.box[0]
    pairs = prepared.contact_pairs if bodies.is_spheres else np.zeros((0, 2), np.int64)
    for i, j in pairs:  # for other bodies these are candidates, not contacts
        delta = bodies.center[j] - bodies.center[i]
        delta -= np.where(bodies.periodic, size * np.round(delta / size), 0.0)
        share = reach[i] / (reach[i] + reach[j])  # the contact point of two spheres
        points[i].append(bodies.center[i] + share * delta)
        points[j].append(bodies.center[j] - (1.0 - share) * delta)
    return planes, points


def _clearance(poles: NDArray, planes: list[tuple[NDArray, float]], points: list[NDArray]
               ) -> NDArray[np.float64]:
    """Smallest distance of each candidate's pole points to any plane or contact point.

    ``poles`` is ``(candidates, m, 3)``; returns one clearance per candidate.
    """
    best = np.full(poles.shape[0], np.inf)
    if planes:
        normals = np.array([normal for normal, _ in planes])
        offsets = np.array([offset for _, offset in planes])
        best = np.minimum(best, np.abs(poles @ normals.T - offsets).min(axis=(1, 2)))
    if points:
        gaps = np.linalg.norm(poles[:, :, None, :] - np.array(points)[None, None], axis=3)
        best = np.minimum(best, gaps.min(axis=(1, 2)))
    return best


def _frame(pole: NDArray, seam: NDArray) -> NDArray[np.float64]:
    """Rotation taking the body's z axis to ``pole`` and its x axis towards ``seam``."""
    seam = seam - (seam @ pole) * pole
    seam /= np.linalg.norm(seam)
    return np.c_[seam, np.cross(pole, seam), pole]


def pole_frames(prepared: Prepared) -> NDArray[np.float64]:
    """For each body, the rotation to apply to its parametrisation before it is placed.

    Spheres only: an ellipsoid (a unit sphere stretched) keeps its poles on its
    body z axis. Turned obliquely, or onto a long axis, before stretching, it
    became B-splines that OpenCASCADE cut wrongly (a face 10 % smaller than its
    periodic image) or that gmsh could not mesh at all (an oblate spheroid with
    its poles on a long axis: "surface consists of no elements").
    """
    bodies = prepared.bodies
    frames = np.tile(np.eye(3), (bodies.n, 1, 1))
    planes, points = cuts(prepared)
    # spheres with necks: their seams are turned off the rims. The same rule on every
    # sphere of a 47-sphere lognormal gap bed made gmsh's MeshAdapt crash on one of them
    # (a segmentation fault after recovering its edges); elsewhere the rule of 0.4 stays
    necked = {n.first for n in prepared.necks} | {n.second for n in prepared.necks}
    for k in range(bodies.n):
        if bodies.kind[k] == TRUNCATED_CONE and planes[k] and prepared.attempt > 0:
            # a retry only: turned so on every attempt, the cones of 15 of 53 cone and
            # mixture scenes of the study met worse elements (seed 156: SICN 0.165 -> 0.046)
            frames[k] = _cone_frame(bodies.center[k], bodies.rotation[k], planes[k])
            turned = prepared.report.setdefault("cones_turned", [])
            if isinstance(turned, list) and not np.allclose(frames[k], np.eye(3)):
                turned.append(k)
        if bodies.kind[k] != SPHERE or not (planes[k] or points[k]):
            continue
        stretch = bodies.rotation[k] @ np.diag(bodies.dims[k])  # unit sphere -> body
        centre = bodies.center[k]
        turned = _CANDIDATES @ stretch.T  # (candidates, 3)
        poles = centre + np.stack([turned, -turned], axis=1)
        pole = _CANDIDATES[int(np.argmax(_clearance(poles, planes[k], points[k])))]
        helper = np.eye(3)[int(np.argmin(np.abs(pole)))]
        first = np.cross(pole, helper)
        first /= np.linalg.norm(first)
        if k in necked:  # the seam meets every cut circle at an angle
            angles = 2.0 * np.pi * np.arange(_SEAMS) / _SEAMS
            seams = np.cos(angles)[:, None] * first + np.sin(angles)[:, None] * np.cross(pole, first)
            axes, halves = _caps(centre, float(bodies.dims[k, 0]), planes[k], points[k])
            score = _seam_margin(pole, seams, axes, halves)
        else:  # the seam's equator point farthest from the cuts
            angles = np.pi * np.arange(8) / 4
            seams = np.cos(angles)[:, None] * first + np.sin(angles)[:, None] * np.cross(pole, first)
            score = _clearance((centre + seams @ stretch.T)[:, None, :], planes[k], points[k])
        frames[k] = _frame(pole, seams[int(np.argmax(score))])
    return frames


def _cone_frame(centre: NDArray, rotation: NDArray, planes: list[tuple[NDArray, float]]
                ) -> NDArray[np.float64]:
    """A turn of a cone about its own axis that puts its seam across the nearest cut plane.

    OpenCASCADE parametrises a cone's side from a seam line at its local +x. Where a box
    plane cuts the side along an arc clear of the seam, the fragment split that arc at
    its vertex on one side of the periodic box and not on the other (seed 293 of the
    robustness study, a truncated cone of 8 across the x faces: "Different number of
    points (20 vs 19) for periodic correspondence", for every periodic window tried).
    With the seam on the generator that reaches deepest across the plane, the plane's
    arc meets the seam and both sides split there alike: seed 293 meshes (SICN 0.174).
    The mesher turns cones so only when it retries a periodic window (``pole_frames``).
    """
    normal, offset = min(planes, key=lambda plane: abs(float(plane[0] @ centre) - plane[1]))
    across = np.sign(offset - float(normal @ centre)) or 1.0  # towards the plane
    local = np.asarray(rotation).T @ (across * np.asarray(normal))
    if np.hypot(local[0], local[1]) < 1e-9:  # the plane is square to the axis: no seam is nearer
        return np.eye(3)
    angle = float(np.arctan2(local[1], local[0]))
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


#: seam meridians tried per sphere, evenly about its pole
_SEAMS = 32


def _caps(centre: NDArray, radius: float, planes: list[tuple[NDArray, float]],
          points: list[NDArray]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The circles the cutting planes and contact points draw on a sphere, as caps: unit
    axes from the centre and angular radii (0 for a contact point)."""
    axes, halves = [], []
    for normal, offset in planes:
        distance = float(normal @ centre) - offset
        if abs(distance) < radius:
            axes.append(-normal if distance > 0 else normal)
            halves.append(np.arccos(abs(distance) / radius))
    for point in points:
        towards = point - centre
        axes.append(towards / max(float(np.linalg.norm(towards)), 1e-300))
        halves.append(0.0)
    return np.array(axes).reshape(-1, 3), np.array(halves)


def _seam_margin(pole: NDArray, seams: NDArray, axes: NDArray, halves: NDArray
                 ) -> NDArray[np.float64]:
    """Per candidate seam, the smallest angle between its meridian and any cap's circle.

    The seam is the half great circle from ``pole`` through ``seam`` to ``-pole``.
    Where it crosses a circle squarely, or keeps clear of it, the boolean and gmsh
    see an ordinary crossing or none; where it grazes one, the circle gets a vertex, or
    passes a seam's end, a hair's breadth from a tangency: the curves there are 0.0002 r
    apart, gmsh's 1-D mesh crowds to it, and the elements around are flat (SICN 0.02-0.06
    on four neck beds of the robustness study, each at one such rim). So the seam is
    turned to where every circle it meets it meets at an angle.
    """
    if not len(halves):
        return np.zeros(len(seams))
    along = axes @ pole                        # (caps,)
    across = axes @ seams.T                    # (caps, seams)
    nearest = np.where(across >= 0.0, np.hypot(along[:, None], across),
                       np.abs(along)[:, None])  # cosine of the arc's distance to each axis
    distance = np.arccos(np.clip(nearest, -1.0, 1.0))
    return np.abs(distance - halves[:, None]).min(axis=0)
