"""Orientation laws of a population, and the second-order orientation tensor.

A body's *axis* is the direction a composite modeller follows: a spheroid's
axis of symmetry, a general ellipsoid's longest semi-axis, a truncated
cone's axis (body z); a sphere has none. In ``packing.npz`` it is the column
``symmetry_axis(kind, dims)`` of the body-to-world ``rotation``.

Laws (``orientation`` of a population, ``docs/scene.md``), each about a unit
``axis`` (default ``[0, 0, 1]``), with a uniformly random spin about the
body's own axis:

- ``random``: uniform over all rotations (the default);
- ``aligned``: the body's axis along ``axis``;
- ``cone``: the body's axis uniform over the cap of half-angle ``spread``
  (degrees) about ``axis``;
- ``fisher``: von Mises-Fisher about ``axis`` with concentration
  ``kappa = 1 / spread^2`` (``spread`` in radians): for a small spread the
  angle to ``axis`` has a Rayleigh law of scale ``spread``;
- ``planar``: the body's axis uniform in the plane normal to ``axis`` (mats
  of fibres or platelets lying in a plane).

The orientation tensor ``a_ij = <p_i p_j>`` over a population's axes ``p`` is
the second-order tensor of Advani and Tucker (J. Rheol. 31, 751, 1987): its
trace is one, ``I/3`` for a random law, ``axis axis^T`` for an aligned one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE

__all__ = ["LAWS", "OrientationLaw", "symmetry_axis", "draw_rotations", "orientation_tensor"]

FloatArray = NDArray[np.float64]

LAWS = ("random", "aligned", "cone", "fisher", "planar")
#: laws whose ``spread`` is required
SPREAD_LAWS = ("cone", "fisher")


@dataclass(frozen=True)
class OrientationLaw:
    """A population's orientation law (``law`` one of :data:`LAWS`; ``spread`` in degrees)."""

    law: str = "random"
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    spread: float = 0.0


def symmetry_axis(kind: int, dims: FloatArray) -> int | None:
    """Index of the body-frame axis a body is oriented by, None for a sphere."""
    if kind == SPHERE:
        return None
    if kind == TRUNCATED_CONE:
        return 2
    if kind == ELLIPSOID:
        d = np.asarray(dims, dtype=np.float64)
        if np.ptp(d) == 0.0:
            return None  # an ellipsoid with three equal semi-axes is a sphere
        for k in range(3):
            others = [d[(k + 1) % 3], d[(k + 2) % 3]]
            if others[0] == others[1] and d[k] != others[0]:
                return k
        return int(np.argmax(d))
    raise ValueError(f"unknown body kind {kind}")


def _uniform_rotations(count: int, rng: np.random.Generator) -> FloatArray:
    q = rng.normal(size=(count, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def _frame(axis: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unit ``axis`` and two unit vectors completing a right-handed frame."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    return a, e1, np.cross(a, e1)


def _directions(law: OrientationLaw, count: int, rng: np.random.Generator) -> FloatArray:
    """Unit directions of the bodies' axes under ``law`` (not ``random``)."""
    a, e1, e2 = _frame(np.asarray(law.axis))
    phi = rng.uniform(0.0, 2.0 * math.pi, count)
    if law.law == "aligned":
        cos_t = np.ones(count)
    elif law.law == "cone":
        cos_t = rng.uniform(math.cos(math.radians(law.spread)), 1.0, count)
    elif law.law == "fisher":
        kappa = 1.0 / math.radians(law.spread) ** 2
        u = rng.uniform(0.0, 1.0, count)
        # inverse CDF of w = cos(theta) for density ~ exp(kappa w) on [-1, 1], stable for large kappa
        cos_t = 1.0 + np.log(u + (1.0 - u) * math.exp(-2.0 * kappa)) / kappa
    elif law.law == "planar":
        cos_t = np.zeros(count)
    else:
        raise ValueError(f"unknown orientation law {law.law!r}")
    cos_t = np.clip(cos_t, -1.0, 1.0)
    sin_t = np.sqrt(1.0 - cos_t**2)
    return (cos_t[:, None] * a + sin_t[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2))


def draw_rotations(law: OrientationLaw, kind: int, dims: FloatArray, count: int,
                   rng: np.random.Generator) -> FloatArray:
    """``(count, 3, 3)`` body-to-world rotations of bodies ``(kind, dims)`` under ``law``."""
    axis = symmetry_axis(kind, dims)
    if law.law == "random" or axis is None:
        return _uniform_rotations(count, rng)
    p = _directions(law, count, rng)
    helper = np.where(np.abs(p[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(p, helper)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(p, e1)
    spin = rng.uniform(0.0, 2.0 * math.pi, count)[:, None]
    u, v = np.cos(spin) * e1 + np.sin(spin) * e2, -np.sin(spin) * e1 + np.cos(spin) * e2
    out = np.empty((count, 3, 3))
    # columns: the body's axis -> p, the next two -> (u, v): a right-handed frame
    out[:, :, axis] = p
    out[:, :, (axis + 1) % 3] = u
    out[:, :, (axis + 2) % 3] = v
    return out


def orientation_tensor(kind: NDArray[np.int64], dims: FloatArray,
                       rotation: FloatArray) -> list[list[float]] | None:
    """``<p p^T>`` over the bodies' axes ``p``; None when no body has an axis (spheres)."""
    axes = []
    for k in range(kind.shape[0]):
        index = symmetry_axis(int(kind[k]), dims[k])
        if index is not None:
            axes.append(rotation[k][:, index])
    if not axes:
        return None
    p = np.array(axes)
    return (p.T @ p / p.shape[0]).tolist()
