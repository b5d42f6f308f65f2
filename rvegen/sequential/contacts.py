"""Contacts of a resting or rolling sphere, and what gravity makes of them.

:func:`decide` is the paper's stability judgement (Zhou et al. 2009, Fig. 2
and its rules for rolling on two or one support after an unstable test),
written for any number of contacts: the sphere moves in the direction of
gravity projected on the cone of directions that do not penetrate a support,
``v = g + sum(l_k n_k)`` with ``l_k >= 0`` and ``n_k . v >= 0``. The active
supports of that projection say what happens: none, a free fall; one, rolling
on a sphere; two, rolling on two; ``v = 0`` with three, a stable rest (the
centre's projection inside the supports' triangle). A support that would have
to pull (``l_k < 0``) is let go. Subsets are tried smallest first, so a sphere
that reaches the equator of its support, or the point where a second support
stops carrying it, leaves that support.

Degenerate equilibria, a sphere exactly on the apex of one support or on the
crest of the circle over two, have ``v = 0`` without three supports; they are
resolved by a perturbation whose direction comes from the seeded generator.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from rvegen.sequential.compiled import leaf
from rvegen.sequential.grid import grid_query

MAX_CONTACTS = 12

FALL, ROLL1, ROLL2, STABLE, APEX, CREST, FAILED = 0, 1, 2, 3, 4, 5, -1

_EPS_LAMBDA = 1e-12
_EPS_FEASIBLE = 1e-12
_EPS_MOVE = 1e-10


@nb.njit(cache=True, error_model="numpy", inline="always")
def min_image(d, length):
    """Shortest periodic representative of a coordinate difference."""
    return d - length * math.floor(d / length + 0.5)


@nb.njit(cache=True, error_model="numpy", inline="always")
def find_contacts(p, r, grid, buf, eps, ids, pos, reach, lo, hi):
    """Spheres touching the sphere ``(p, r)`` within ``eps``; returns their count.

    ``ids`` gets their rows, ``pos`` their centres in the periodic image nearest
    ``p``, ``reach`` the contact distances ``r + r_k``; ``lo`` and ``hi`` are
    scratch (3 each).
    """
    params, shape, head, entries, counters, stamp = grid
    for i in range(3):
        lo[i] = p[i] - r - eps
        hi[i] = p[i] + r + eps
    count = grid_query(lo, hi, params, shape, head, entries, counters, stamp, buf)
    n = 0
    for q in range(count):
        k = int(buf[q, 4])
        dx = min_image(buf[q, 0] - p[0], params[3])
        dy = min_image(buf[q, 1] - p[1], params[4])
        dz = buf[q, 2] - p[2]
        contact = r + buf[q, 3]
        gap = math.sqrt(dx * dx + dy * dy + dz * dz) - contact
        if gap < eps and n < MAX_CONTACTS:
            ids[n] = k
            pos[n, 0] = p[0] + dx
            pos[n, 1] = p[1] + dy
            pos[n, 2] = p[2] + dz
            reach[n] = contact
            n += 1
    return n


@leaf
def unit_normals(p, pos, n, out, distance):
    """Unit vectors from the supports ``pos[:n]`` to ``p`` into ``out``, lengths into ``distance``."""
    for k in range(n):
        d = 0.0
        for i in range(3):
            out[k, i] = p[i] - pos[k, i]
            d += out[k, i] ** 2
        d = math.sqrt(d)
        distance[k] = d
        for i in range(3):
            out[k, i] /= d


@leaf
def det3(a, b, c):
    """Determinant of the 3 x 3 matrix with columns ``a``, ``b``, ``c``."""
    return (a[0] * (b[1] * c[2] - b[2] * c[1]) - b[0] * (a[1] * c[2] - a[2] * c[1])
            + c[0] * (a[1] * b[2] - a[2] * b[1]))


@leaf
def _feasible(normals, n, v, skip_a, skip_b):
    norm = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    for k in range(n):
        if k == skip_a or k == skip_b:
            continue
        if normals[k, 0] * v[0] + normals[k, 1] * v[1] + normals[k, 2] * v[2] < -_EPS_FEASIBLE * max(norm, 1.0):
            return False
    return True


@leaf
def _stable_triple(normals, n):
    for i in range(n):
        for j in range(i + 1, n):
            for k in range(j + 1, n):
                a, b, c = normals[i], normals[j], normals[k]
                det = det3(a, b, c)
                if abs(det) < 1e-12:
                    continue
                # Cramer's rule for a*l0 + b*l1 + c*l2 = e_z
                l0 = (b[0] * c[1] - c[0] * b[1]) / det
                l1 = (c[0] * a[1] - a[0] * c[1]) / det
                l2 = (a[0] * b[1] - b[0] * a[1]) / det
                if l0 >= -_EPS_LAMBDA and l1 >= -_EPS_LAMBDA and l2 >= -_EPS_LAMBDA:
                    return True
    return False


@nb.njit(cache=True, error_model="numpy")
def decide(p, pos, n, v):
    """What gravity does to a sphere at ``p`` touching ``n`` supports at ``pos``.

    Returns ``(state, a, b)`` with ``a``, ``b`` the active supports (indices
    into ``pos``) and the descent direction written to ``v``.
    """
    return decide_into(p, pos, n, v, -1, np.empty((n, 3)), np.empty(n))


@leaf
def decide_into(p, pos, n, v, need, normals, distance):
    """:func:`decide` among the motions that keep support ``need`` (``-1``: any).

    The first-order judgement cannot tell apart motions whose paths leave
    with the same velocity but curve differently, such as the rolls over any
    two of three supports whose normals are coplanar: the kernel asks again
    with ``need`` set to the support the first choice would have run into.
    Falling is then excluded, and so are rolls that do not keep ``need``.
    ``normals`` and ``distance`` are scratch for at least ``n`` supports.
    """
    unit_normals(p, pos, n, normals, distance)
    v[0], v[1], v[2] = 0.0, 0.0, -1.0
    if need < 0 and _feasible(normals, n, v, -1, -1):
        return FALL, -1, -1
    apex, crest_a, crest_b = -1, -1, -1
    for a in range(n):
        if need >= 0 and a != need:
            continue
        nz = normals[a, 2]
        if nz < -_EPS_LAMBDA:
            continue
        for i in range(3):
            v[i] = nz * normals[a, i]
        v[2] -= 1.0
        if _feasible(normals, n, v, a, -1):
            if 1.0 - nz * nz > _EPS_MOVE**2:
                return ROLL1, a, -1
            apex = a
    for a in range(n):
        for b in range(a + 1, n):
            if need >= 0 and a != need and b != need:
                continue
            na, nb_ = normals[a], normals[b]
            t0 = na[1] * nb_[2] - na[2] * nb_[1]
            t1 = na[2] * nb_[0] - na[0] * nb_[2]
            t2 = na[0] * nb_[1] - na[1] * nb_[0]
            tn = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
            if tn < 1e-12:
                continue
            c = na[0] * nb_[0] + na[1] * nb_[1] + na[2] * nb_[2]
            la = (na[2] - c * nb_[2]) / (1.0 - c * c)
            lb = (nb_[2] - c * na[2]) / (1.0 - c * c)
            if la < -_EPS_LAMBDA or lb < -_EPS_LAMBDA:
                continue
            gt = -t2 / tn
            v[0], v[1], v[2] = gt * t0 / tn, gt * t1 / tn, gt * t2 / tn
            if _feasible(normals, n, v, a, b):
                if abs(gt) > _EPS_MOVE:
                    return ROLL2, a, b
                crest_a, crest_b = a, b
    if _stable_triple(normals, n):
        return STABLE, -1, -1
    v[0], v[1], v[2] = 0.0, 0.0, 0.0
    if apex >= 0:
        return APEX, apex, -1
    if crest_a >= 0:
        return CREST, crest_a, crest_b
    return FAILED, -1, -1
