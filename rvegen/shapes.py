"""Spheres, ellipsoids and truncated cones: volume, support function, bounding radius.

A body is given as in ``packing.npz``: ``kind``, ``center``, ``rotation``
(body to world) and ``dims``. The support function ``h(u) = max_{x in K} x . u``
of a convex body ``K`` gives its extent along any direction:

- sphere of radius ``r``: ``h(u) = c . u + r``;
- ellipsoid ``{c + R diag(a) s : |s| <= 1}``: ``h(u) = c . u + |diag(a) R^T u|``;
- truncated cone, the convex hull of its two base discs (centre ``d``, radius
  ``rho``, normal ``n``): ``h(u) = max over the discs of d . u + rho sqrt(1 - (n . u)^2)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE, Packing

__all__ = ["support", "volumes", "body_volumes", "bounding_radius", "body_bounding_radius",
           "inradius"]

FloatArray = NDArray[np.float64]


def support(packing: Packing, direction: FloatArray) -> FloatArray:
    """``h_k(u) - c_k . u`` for every body ``k``: its reach from its centre along ``u``.

    Parameters
    ----------
    packing
        The bodies.
    direction
        A unit vector (3,).
    """
    u = np.asarray(direction, dtype=np.float64)
    reach = np.empty(packing.n)
    kind, dims = packing.kind, packing.dims
    local = np.einsum("kji,j->ki", packing.rotation, u)  # R^T u
    spheres = kind == SPHERE
    reach[spheres] = dims[spheres, 0]
    ellipsoids = kind == ELLIPSOID
    reach[ellipsoids] = np.linalg.norm(dims[ellipsoids] * local[ellipsoids], axis=1)
    cones = kind == TRUNCATED_CONE
    if np.any(cones):
        nz = np.clip(local[cones, 2], -1.0, 1.0)
        lateral = np.sqrt(np.maximum(0.0, 1.0 - nz**2))
        half = 0.5 * dims[cones, 2]
        bottom = -half * nz + dims[cones, 0] * lateral
        top = half * nz + dims[cones, 1] * lateral
        reach[cones] = np.maximum(bottom, top)
    return reach


def volumes(packing: Packing) -> FloatArray:
    """Exact volume of every body."""
    return body_volumes(packing.kind, packing.dims)


def body_volumes(kind: NDArray[np.int64], dims: FloatArray) -> FloatArray:
    """Exact volumes of bodies given by ``kind`` and ``dims`` (``packing.npz`` convention)."""
    out = np.empty(kind.shape[0])
    out[kind == SPHERE] = 4.0 / 3.0 * np.pi * dims[kind == SPHERE, 0] ** 3
    e = kind == ELLIPSOID
    out[e] = 4.0 / 3.0 * np.pi * dims[e].prod(axis=1)
    c = kind == TRUNCATED_CONE
    r1, r2, h = dims[c, 0], dims[c, 1], dims[c, 2]
    out[c] = np.pi * h * (r1**2 + r1 * r2 + r2**2) / 3.0
    return out


def bounding_radius(packing: Packing) -> FloatArray:
    """Radius of the smallest centred ball holding each body."""
    return body_bounding_radius(packing.kind, packing.dims)


def body_bounding_radius(kind: NDArray[np.int64], dims: FloatArray) -> FloatArray:
    """Radius of the smallest ball about the centre holding each body (``kind``, ``dims``)."""
    out = dims[:, 0].copy()
    e = kind == ELLIPSOID
    out[e] = dims[e].max(axis=1)
    c = kind == TRUNCATED_CONE
    out[c] = np.hypot(np.maximum(dims[c, 0], dims[c, 1]), 0.5 * dims[c, 2])
    return out


def inradius(packing: Packing) -> FloatArray:
    """A size scale of each body: the radius, the smallest semi-axis, or for a cone
    the smaller of its larger base radius and half its height."""
    dims, kind = packing.dims, packing.kind
    out = dims[:, 0].copy()
    e = kind == ELLIPSOID
    out[e] = dims[e].min(axis=1)
    c = kind == TRUNCATED_CONE
    out[c] = np.minimum(np.maximum(dims[c, 0], dims[c, 1]), 0.5 * dims[c, 2])
    return out
