"""Where the spheres' seams go (rvegen/mesh/poles.py), checked on sampled curves.

A seam that grazes a neck rim (nearly tangent to it) left gmsh's 1-D mesh crowded
and flat elements about it on four neck beds of the robustness study. Here the
seam meridian and every neck rim of a sphere are sampled as points, independently
of the angles poles.py computes: wherever the two curves come within 2 % of the
radius, their tangents there must cross at 10 degrees or more.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "pipelines"))

import robustness  # noqa: E402

from rvegen.mesh.effects import prepare  # noqa: E402
from rvegen.mesh.poles import pole_frames  # noqa: E402
from rvegen.mesh.spec import parse_mesh  # noqa: E402


def _meridian(centre, radius, frame, count=4000):
    """Points and unit tangents of the seam: from the pole (frame z) through frame x."""
    theta = np.linspace(0.0, np.pi, count)
    pole, seam = frame[:, 2], frame[:, 0]
    points = centre + radius * (np.cos(theta)[:, None] * pole + np.sin(theta)[:, None] * seam)
    tangents = -np.sin(theta)[:, None] * pole + np.cos(theta)[:, None] * seam
    return points, tangents


def _circle(centre, axis, radius, count=4000):
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    phi = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    points = centre + radius * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
    tangents = -np.sin(phi)[:, None] * u + np.cos(phi)[:, None] * v
    return points, tangents


@pytest.mark.parametrize("seed", [42, 164])
def test_no_seam_grazes_a_neck_rim(seed: int) -> None:
    """Seeds 42 and 164 of the study: a seam 0.0002 r and 0.0001 r from tangent to a rim
    (spheres 88 and 104) under the earlier rule; none within 10 degrees of tangent now."""
    drawn = robustness.scene(seed)
    packing, _ = robustness._packing_of(drawn)
    prepared = prepare(packing, parse_mesh(drawn["scene"]["mesh"]))
    frames = pole_frames(prepared)
    bodies = prepared.bodies
    worst = np.inf
    checked = 0
    for neck in prepared.necks:
        for k, rim_centre in ((neck.first, neck.plane), (neck.second, neck.plane + neck.shift)):
            radius = float(bodies.dims[k, 0])
            seam, seam_tangent = _meridian(bodies.center[k], radius, frames[k])
            rim, rim_tangent = _circle(rim_centre, neck.axis, neck.radius)
            # closest pair of samples, coarse then fine
            distance = np.linalg.norm(seam[::20, None] - rim[None, ::20], axis=2)
            i, j = np.unravel_index(np.argmin(distance), distance.shape)
            i, j = 20 * i, 20 * j
            lo_i, lo_j = max(i - 40, 0), max(j - 40, 0)
            window = np.linalg.norm(seam[lo_i:i + 41, None] - rim[None, lo_j:j + 41], axis=2)
            a, b = np.unravel_index(np.argmin(window), window.shape)
            a, b = lo_i + a, lo_j + b
            if window.min() > 0.02 * radius:
                continue
            checked += 1
            cosine = abs(float(seam_tangent[a] @ rim_tangent[b]))
            worst = min(worst, float(np.degrees(np.arccos(min(cosine, 1.0)))))
    # (under the earlier rule a seam of each seed came within 0.03 degrees of tangent)
    assert worst >= 10.0, (checked, worst)


def test_a_cones_seam_is_turned_across_its_nearest_cut_plane():
    """The generator at the cone's local +x (OpenCASCADE's seam) after the turn is the one
    reaching deepest across the nearest plane; the cone's axis stays where it was."""
    from scipy.spatial.transform import Rotation

    from rvegen.mesh.poles import _cone_frame

    rotation = Rotation.from_euler("xyz", [0.7, -0.4, 1.9]).as_matrix()
    centre = np.array([0.55, 1.24, 1.42])
    planes = [(np.array([1.0, 0.0, 0.0]), 0.126), (np.array([0.0, 1.0, 0.0]), 3.43)]
    frame = _cone_frame(centre, rotation, planes)
    assert np.allclose(frame @ [0, 0, 1.0], [0, 0, 1.0])  # a turn about the axis
    seam = rotation @ frame @ np.array([1.0, 0.0, 0.0])
    axis = rotation[:, 2]
    towards = np.array([-1.0, 0.0, 0.0])  # the x plane is the nearer, below the centre
    deepest = towards - (towards @ axis) * axis
    assert np.allclose(seam, deepest / np.linalg.norm(deepest))
    square = _cone_frame(centre, np.eye(3), [(np.array([0.0, 0.0, 1.0]), 1.0)])
    assert np.allclose(square, np.eye(3))  # a plane square to the axis: no turn
