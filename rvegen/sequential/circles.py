"""Closed-form and stepped events on the circular paths of a rolling sphere.

A sphere rolling on one support moves on a vertical great circle about the
support's centre (Zhou et al. 2009, Eqs. 1-6); on two supports, on the circle
in which the two spheres of contact radii ``r + r_j`` and ``r + r_k`` meet
(Eqs. 7-9). Both are written ``p(phi) = G + rho (cos(phi) a + sin(phi) b)`` with
``a`` horizontal, so height is ``G_z + rho b_z sin(phi)`` and the lowest point
is ``phi = -pi/2``. A path starts at ``phi0`` and runs in direction ``s`` for
a travel angle ``psi`` in ``[0, psi_end]``; ``psi_end`` is where the sphere
must let go of a support (the equator of a single support, or the height at
which a two-support roll loses the pull of one support) or the lowest point.

Contact with a third sphere ``m`` (contact radius ``R_m``) is the equation
``|G - c_m + rho (cos a + sin b)|^2 = R_m^2``, i.e. ``A cos(phi) + B sin(phi) = C``:
solved exactly here, or found by stepping ``psi`` in increments as the paper does.
"""

from __future__ import annotations

import math

import numpy as np

from rvegen.sequential.compiled import leaf

TWO_PI = 2.0 * math.pi


@leaf
def travel(phi, phi0, s):
    """Travel angle in ``[0, 2 pi)`` from ``phi0`` to ``phi`` in direction ``s``."""
    return positive_mod((phi - phi0) * s, TWO_PI)


@leaf
def positive_mod(x, period):
    """``x % period`` for ``period > 0``, Python's float remainder, mostly without ``fmod``.

    Within one period below or above ``[0, period)`` the remainder is ``x`` or
    ``x + period`` (``fmod`` is exact, and the sign correction is that one
    addition), so those are returned directly; zero and everything else go
    through ``%`` (a ``-0.0`` comes out ``+0.0`` either way). The values are the
    remainder's, bit for bit; ``fmod`` took 4 % of the deposition's time.
    """
    if 0.0 < x < period:
        return x
    if -period < x < 0.0:
        return x + period
    return x % period


@leaf
def circle_point(circle, phi, out):
    """Write the point of ``circle`` at angle ``phi`` to ``out``."""
    c, s = math.cos(phi), math.sin(phi)
    rho = circle[9]
    for i in range(3):
        out[i] = circle[i] + rho * (c * circle[3 + i] + s * circle[6 + i])


@leaf
def first_entry(A, B, C, phi0, s, psi_min, psi_max):
    """First travel angle in ``(psi_min, psi_max]`` where ``A cos + B sin - C`` turns negative.

    ``f(phi) = A cos(phi) + B sin(phi) - C`` is the squared distance to the
    obstacle's centre minus the squared contact distance, so a root is a
    contact when ``f`` decreases along the travel. Returns ``inf`` if none.
    """
    rho = math.hypot(A, B)
    if rho <= 1e-300:
        return math.inf
    q = C / rho
    if q > 1.0 or q < -1.0:
        return math.inf
    delta = math.atan2(B, A)
    half = math.acos(q)
    best = math.inf
    for root in (delta + half, delta - half):
        psi = travel(root, phi0, s)
        slope = s * (B * math.cos(root) - A * math.sin(root))
        if slope < 0.0 and psi_min < psi <= psi_max and psi < best:
            best = psi
    return best


@leaf
def height_crossing(circle, z_target, phi0, s, psi_min, psi_end):
    """First travel angle in ``[psi_min, psi_end]`` at height ``z_target`` (or ``inf``)."""
    amplitude = circle[9] * circle[8]
    if amplitude <= 0.0:
        return math.inf
    q = (z_target - circle[2]) / amplitude
    if q > 1.0 or q < -1.0:
        return math.inf
    base = math.asin(q)
    best = math.inf
    for root in (base, math.pi - base):
        psi = travel(root, phi0, s)
        if psi_min <= psi <= psi_end and psi < best:
            best = psi
    return best


@leaf
def obstacle_coefficients(circle, center):
    """Coefficients ``A, B, C`` of the contact equation with an obstacle at ``center``.

    The caller adds the squared contact distance to ``C``.
    """
    rho = circle[9]
    wx = circle[0] - center[0]
    wy = circle[1] - center[1]
    wz = circle[2] - center[2]
    A = 2.0 * rho * (wx * circle[3] + wy * circle[4] + wz * circle[5])
    B = 2.0 * rho * (wx * circle[6] + wy * circle[7] + wz * circle[8])
    C = -(wx * wx + wy * wy + wz * wz) - rho * rho
    return A, B, C


@leaf
def near_circle(circle, dx, dy, dz, reach):
    """Whether a ball of radius ``reach`` at offset ``(dx, dy, dz)`` from the centre meets the circle.

    The distance from a point to the circle is ``sqrt(h^2 + (q - rho)^2)`` with
    ``h`` its height over the circle's plane and ``q`` its distance from the
    axis in that plane.
    """
    a0, a1, a2 = circle[3], circle[4], circle[5]
    b0, b1, b2 = circle[6], circle[7], circle[8]
    along_a = dx * a0 + dy * a1 + dz * a2
    along_b = dx * b0 + dy * b1 + dz * b2
    h2 = max(0.0, dx * dx + dy * dy + dz * dz - along_a * along_a - along_b * along_b)
    q = math.sqrt(along_a * along_a + along_b * along_b)
    return h2 + (q - circle[9]) ** 2 < reach * reach * (1.0 + 1e-9)


@leaf
def arc_bounds(circle, phi0, s, psi_end, margin, lo, hi):
    """Bounding box of the arc ``phi0 .. phi0 + s psi_end``, grown by ``margin``.

    Each coordinate is ``G_i + rho A_i cos(phi - d_i)``; its extremes are the
    arc's ends and the angles ``d_i`` and ``d_i + pi`` when the arc passes them.
    """
    rho = circle[9]
    end_phi = phi0 + s * psi_end
    cos0, sin0 = math.cos(phi0), math.sin(phi0)
    cos1, sin1 = math.cos(end_phi), math.sin(end_phi)
    for i in range(3):
        ai, bi = circle[3 + i], circle[6 + i]
        start = ai * cos0 + bi * sin0
        end = ai * cos1 + bi * sin1
        low, high = min(start, end), max(start, end)
        amplitude = math.hypot(ai, bi)
        d = math.atan2(bi, ai)
        if travel(d, phi0, s) <= psi_end:
            high = amplitude
        if travel(d + math.pi, phi0, s) <= psi_end:
            low = -amplitude
        lo[i] = circle[i] + rho * low - margin
        hi[i] = circle[i] + rho * high + margin


def make_circle() -> np.ndarray:
    """Storage of a circle: centre (3), a (3), b (3), rho."""
    return np.zeros(10)
