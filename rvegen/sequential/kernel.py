"""Numba kernel of drop-and-roll deposition (Zhou, Zhang & Chen 2009, section 2).

One trial sphere falls vertically from above the bed until it meets the floor
or a placed sphere, then rolls on one support, on two, and comes to rest on
three (or the floor). Each leg is a free fall or a circular arc
(:mod:`rvegen.sequential.circles`); what follows a contact is decided by
:func:`rvegen.sequential.contacts.decide`. In exact mode every event (a new
contact, the floor, the point where a support must be let go) is found in
closed form; in step mode the arc is walked in increments of ``step`` radians
and a contact is declared at the first increment that overlaps (Eqs. 4-9).

A leg starts touching its supports and often other spheres; the closed-form
search cannot see a contact at the start of a leg, so in exact mode every leg
is checked against the spheres it starts on (:func:`_entered_contact`). One that
would run into such a sphere is replaced: off an apex by the next seeded
perturbation direction, on a crest by the other way, and a roll whose path
leaves with the right velocity but curves into a sphere (three supports with
coplanar normals) by one that keeps that sphere
(:func:`rvegen.sequential.contacts.decide_into` with the support to keep).

:func:`deposit_batch` keeps one sphere after another; :func:`deposit_batch_parallel`
computes the next spheres' drops at once and keeps exactly the same packing, by
redoing every drop that a sphere kept before it could have changed (each trial
records its footprint, the boxes it asked the grid about).

Speed: reference counting took 13 % of the deposition's time (measured with
``perf``), so kernels that allocate nothing are compiled without it
(:func:`rvegen.sequential.compiled.leaf`), and the grid scans with the loops
over their candidates are inlined into their callers (``inline="always"``).
Neither changes a floating-point operation: the packings are the same bit for bit.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import prange

from rvegen.sequential.circles import (
    arc_bounds,
    circle_point,
    first_entry,
    height_crossing,
    near_circle,
    obstacle_coefficients,
    positive_mod,
    travel,
)
from rvegen.sequential.compiled import leaf
from rvegen.sequential.contacts import (
    APEX,
    CREST,
    FALL,
    MAX_CONTACTS,
    ROLL1,
    ROLL2,
    STABLE,
    decide_into,
    det3,
    find_contacts,
    min_image,
    unit_normals,
)
from rvegen.sequential.grid import grid_insert, grid_layer, grid_query, grid_scan

OK, FLOOR_REST, TOO_MANY_EVENTS, DEGENERATE = 0, 1, 2, 3
_PSI_MIN = 1e-12
#: a leg may run deeper into a sphere it starts on by this much of ``R^2`` (about 5e-13 R)
_ENTRY_TOL = 1e-12
#: other legs tried when the chosen one runs into a sphere it starts on
_MAX_REROUTES = 12
#: a further perturbation in the same drop turns by the golden angle
_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))
#: columns of an obstacle row: x, y, z, R^2, limit^2, touching, gap at the start
_OBSTACLE_COLUMNS = 7


@nb.njit(cache=True, error_model="numpy", inline="always")
def _fall(p, r, grid, buf, ids, n_contacts, lo, hi):
    """Drop ``p`` vertically onto the highest sphere below it, or the floor.

    Layers of cells are scanned from the top; the scan stops once no lower
    layer can hold a higher contact. Spheres in ``ids[:n_contacts]`` (the
    ones being left) are skipped. Returns the row hit, or -1 for the floor.
    ``lo`` and ``hi`` are scratch.
    """
    params, shape, head, entries, counters, stamp = grid
    lo[0], lo[1], lo[2] = p[0] - r, p[1] - r, 0.0
    hi[0], hi[1], hi[2] = p[0] + r, p[1] + r, 0.0
    half = 0.5 * params[2]
    counters[1] += 1
    mark = counters[1]
    best_z = r
    best = -1
    for layer in range(grid_layer(p[2] + r + half, params, shape), -1, -1):
        count = grid_scan(lo, hi, layer, layer, 0, params, shape, head, entries, mark, stamp, buf)
        for q in range(count):
            k = int(buf[q, 4])
            skip = False
            for c in range(n_contacts):
                if ids[c] == k:
                    skip = True
            if skip:
                continue
            dx = min_image(buf[q, 0] - p[0], params[3])
            dy = min_image(buf[q, 1] - p[1], params[4])
            reach = r + buf[q, 3]
            d2 = dx * dx + dy * dy
            if d2 >= reach * reach:
                continue
            z = buf[q, 2] + math.sqrt(reach * reach - d2)
            if z <= p[2] + 1e-12 * reach and z > best_z:
                best_z = z
                best = k
        if best_z >= layer * params[2] + half + r:
            break
    p[2] = best_z
    return best


@leaf
def _arc_circle(p, support, az, circle):
    """Vertical great circle over one support; returns ``(phi0, s, psi_end, used_az)``.

    ``used_az`` is True when the sphere sits on the apex and ``az`` chose the plane.
    """
    dx, dy = p[0] - support[0], p[1] - support[1]
    horizontal = math.hypot(dx, dy)
    rho = math.sqrt(horizontal * horizontal + (p[2] - support[2]) ** 2)
    used_az = horizontal < 1e-12 * rho
    if used_az:
        dx, dy, horizontal = math.cos(az), math.sin(az), 1.0
    circle[0], circle[1], circle[2] = support[0], support[1], support[2]
    circle[3], circle[4], circle[5] = dx / horizontal, dy / horizontal, 0.0
    circle[6], circle[7], circle[8] = 0.0, 0.0, 1.0
    circle[9] = rho
    phi0 = math.asin(min(1.0, max(-1.0, (p[2] - support[2]) / rho)))
    return phi0, -1.0, max(phi0, 0.0), used_az


@leaf
def _ring_circle(p, a, b, v, az, circle):
    """Circle of centres touching two supports; returns ``(phi0, s, psi_end, used_az)``.

    ``used_az`` is True when the sphere starts on the crest and ``az`` chose the way.
    """
    e0, e1, e2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    norm = math.sqrt(e0 ** 2 + e1 ** 2 + e2 ** 2)
    e0, e1, e2 = e0 / norm, e1 / norm, e2 / norm
    t = (p[0] - a[0]) * e0 + (p[1] - a[1]) * e1 + (p[2] - a[2]) * e2
    g0, g1, g2 = a[0] + t * e0, a[1] + t * e1, a[2] + t * e2
    w0, w1, w2 = p[0] - g0, p[1] - g1, p[2] - g2
    rho = math.sqrt(w0 ** 2 + w1 ** 2 + w2 ** 2)
    u0, u1, u2 = -e2 * e0, -e2 * e1, 1.0 - e2 * e2
    beta = math.sqrt(u0 ** 2 + u1 ** 2 + u2 ** 2)
    if beta < 1e-9 or rho < 1e-300:
        return 0.0, 0.0, -1.0, False
    u0, u1, u2 = u0 / beta, u1 / beta, u2 / beta
    s0, s1, s2 = e1 * u2 - e2 * u1, e2 * u0 - e0 * u2, e0 * u1 - e1 * u0
    circle[0], circle[1], circle[2] = g0, g1, g2
    circle[3], circle[4], circle[5] = s0, s1, s2
    circle[6], circle[7], circle[8] = u0, u1, u2
    circle[9] = rho
    phi0 = math.atan2(w0 * u0 + w1 * u1 + w2 * u2, w0 * s0 + w1 * s1 + w2 * s2)
    sin0, cos0 = math.sin(phi0), math.cos(phi0)
    along = (v[0] * (-sin0 * s0 + cos0 * u0) + v[1] * (-sin0 * s1 + cos0 * u1)
             + v[2] * (-sin0 * s2 + cos0 * u2))
    used_az = not abs(along) > 1e-10
    if used_az:
        s = 1.0 if math.cos(az) >= 0 else -1.0
    else:
        s = 1.0 if along > 0 else -1.0
    return phi0, s, travel(-0.5 * math.pi, phi0, s), used_az


@leaf
def _release_height(p, a, b):
    """Height at which support ``a`` of a two-support roll stops carrying the sphere.

    The force on ``a`` is proportional to ``n_a,z - c n_b,z`` with ``c = n_a . n_b``
    constant on the circle, and so linear in the height; returns its root
    (``-inf`` when the force does not fall to zero on the way down).
    """
    ra = math.sqrt((p[0] - a[0]) ** 2 + (p[1] - a[1]) ** 2 + (p[2] - a[2]) ** 2)
    rb = math.sqrt((p[0] - b[0]) ** 2 + (p[1] - b[1]) ** 2 + (p[2] - b[2]) ** 2)
    c = ((p[0] - a[0]) * (p[0] - b[0]) + (p[1] - a[1]) * (p[1] - b[1])
         + (p[2] - a[2]) * (p[2] - b[2])) / (ra * rb)
    slope = 1.0 / ra - c / rb
    if slope <= 0.0:
        return -math.inf
    return (a[2] / ra - c * b[2] / rb) / slope


@nb.njit(cache=True, error_model="numpy", inline="always")
def _path_obstacles(circle, phi0, s, psi_end, p, r, grid, buf, skip_a, skip_b, ids, n_contacts,
                    lo, hi, obstacles):
    """Images of the spheres the path may meet, as rows ``(x, y, z, R^2, limit^2, touching, gap)``.

    ``R`` is the contact distance; ``limit`` the squared distance below which
    the stepped search declares a contact: ``R^2``, or for a sphere touching
    (or overlapping) at the start, its present squared distance, so that only
    a deeper overlap counts. ``touching`` is the index into ``ids`` of a sphere
    touching at the start, ``-1`` for the others; ``gap`` is the distance from
    the start ``p`` to the contact sphere, ``|p - c| - R``. The rows go to ``obstacles``,
    or to a larger copy of it when it is full (returned with the count).
    """
    params, shape, head, entries, counters, stamp = grid
    arc_bounds(circle, phi0, s, psi_end, r, lo, hi)
    count = grid_query(lo, hi, params, shape, head, entries, counters, stamp, buf)
    n = 0
    for q in range(count):
        k = int(buf[q, 4])
        if k == skip_a or k == skip_b:
            continue
        touching = -1
        for c in range(n_contacts):
            if ids[c] == k:
                touching = c
        contact = r + buf[q, 3]
        limit = circle[9] + contact
        # only a sphere that meets the arc's box (grown by r) can be met on the arc; the
        # grid hands over whole cells, and the test on the whole circle below is looser
        slack = buf[q, 3] + 1e-6 * contact
        if buf[q, 2] < lo[2] - slack or buf[q, 2] > hi[2] + slack:
            continue
        dz = buf[q, 2] - circle[2]
        if abs(dz) > limit:
            continue
        # images other than the nearest are at least half a period away: only a period
        # shorter than twice the reach needs them
        x_images = 1 if params[3] > 2.0 * limit else 3
        y_images = 1 if params[4] > 2.0 * limit else 3
        dx0 = min_image(buf[q, 0] - circle[0], params[3])
        dy0 = min_image(buf[q, 1] - circle[1], params[4])
        for ix in range(x_images):
            dx = dx0 + (ix - x_images // 2) * params[3]
            if abs(dx) > limit or not lo[0] - slack <= circle[0] + dx <= hi[0] + slack:
                continue
            for iy in range(y_images):
                dy = dy0 + (iy - y_images // 2) * params[4]
                if abs(dy) > limit or not lo[1] - slack <= circle[1] + dy <= hi[1] + slack:
                    continue
                if dx * dx + dy * dy + dz * dz > limit * limit:
                    continue
                if not near_circle(circle, dx, dy, dz, contact):
                    continue
                if n == obstacles.shape[0]:
                    grown = np.empty((2 * n, _OBSTACLE_COLUMNS))
                    grown[:n] = obstacles
                    obstacles = grown
                row = obstacles[n]
                row[0], row[1], row[2] = circle[0] + dx, circle[1] + dy, buf[q, 2]
                row[3] = contact * contact
                row[4] = row[3]
                row[5] = touching
                now = (p[0] - row[0]) ** 2 + (p[1] - row[1]) ** 2 + (p[2] - row[2]) ** 2
                row[6] = math.sqrt(now) - contact
                if touching >= 0:
                    row[4] = min(row[3], now) * (1.0 - 1e-12)
                n += 1
    return obstacles, n


@leaf
def _exact_event(circle, phi0, s, psi_end, r, obstacles, n_obs, stop_heights):
    """Travel angle of the first event in closed form; returns ``(psi, is_floor)``.

    Obstacles are solved nearest first and the search stops at the first one
    that cannot be reached before the event found so far: a chord is never
    longer than its arc, so reaching an obstacle whose contact sphere is
    ``gap`` away from the start takes a travel of at least ``gap / rho``.
    The rest could only give later roots, so the result is the same as
    solving every obstacle. Column 6 of ``obstacles`` is overwritten.
    """
    psi = psi_end
    floor = False
    psi_floor = height_crossing(circle, r, phi0, s, 0.0, psi_end)
    if psi_floor <= psi:
        psi, floor = psi_floor, True
    for z in stop_heights:
        crossing = height_crossing(circle, z, phi0, s, _PSI_MIN, psi_end)
        if crossing < psi:
            psi, floor = crossing, False
    rho = circle[9]
    for _ in range(n_obs):
        m = -1
        nearest = math.inf
        for k in range(n_obs):
            if obstacles[k, 6] < nearest:
                nearest, m = obstacles[k, 6], k
        # a generous margin on the bound: rounding can only cost a solve, never skip a root
        if m < 0 or nearest > rho * psi * (1.0 + 1e-9) + 1e-9 * (rho + r):
            break
        obstacles[m, 6] = math.inf
        A, B, C = obstacle_coefficients(circle, obstacles[m, :3])
        hit = first_entry(A, B, C + obstacles[m, 3], phi0, s, _PSI_MIN, psi)
        if hit < psi:
            psi, floor = hit, False
    return psi, floor


@leaf
def _entered_contact(circle, phi0, s, psi, obstacles, n_obs):
    """Index into ``ids`` of a sphere touching at the start that the leg ``[0, psi]`` runs into.

    :func:`_exact_event` finds where the path enters a sphere, a root of the
    contact equation past ``_PSI_MIN``; for a sphere the leg starts on, the
    root is at ``psi = 0`` and is not seen, so a leg heading into it (or
    leaving it tangentially and curving into it) would pass through it. Here
    the squared distance minus ``R^2``, a sinusoid in the angle, is minimised
    over the leg; it must not fall more than ``_ENTRY_TOL R^2`` below its
    value at the start (or below zero). Returns ``-1`` when the leg is clear.
    """
    phi1 = phi0 + s * psi
    for m in range(n_obs):
        c = int(obstacles[m, 5])
        if c < 0:
            continue
        A, B, C = obstacle_coefficients(circle, obstacles[m, :3])
        C += obstacles[m, 3]
        start = A * math.cos(phi0) + B * math.sin(phi0) - C
        low = min(start, A * math.cos(phi1) + B * math.sin(phi1) - C)
        if travel(math.atan2(B, A) + math.pi, phi0, s) <= psi:
            low = -math.hypot(A, B) - C
        if low < min(start, 0.0) - _ENTRY_TOL * obstacles[m, 3]:
            return c
    return -1


@nb.njit(cache=True, error_model="numpy")
def _stepped_event(circle, phi0, s, psi_end, r, obstacles, n_obs, stop_heights, step):
    """First increment of ``step`` radians at which something happens (the paper's way)."""
    point = np.empty(3)
    psi = 0.0
    while True:
        psi += step
        if psi >= psi_end:
            psi = psi_end
        circle_point(circle, phi0 + s * psi, point)
        if point[2] <= r:
            return psi, True
        for z in stop_heights:
            if point[2] <= z:
                return psi, False
        for m in range(n_obs):
            d2 = ((point[0] - obstacles[m, 0]) ** 2 + (point[1] - obstacles[m, 1]) ** 2
                  + (point[2] - obstacles[m, 2]) ** 2)
            if d2 < obstacles[m, 4]:
                return psi, False
        if psi >= psi_end:
            return psi, False


@leaf
def _solve_small(gram, rhs, n, out):
    """Solve an ``n x n`` (n <= 3) system by Cramer's rule; False when singular."""
    if n == 1:
        out[0] = rhs[0] / gram[0, 0]
        return True
    if n == 2:
        det = gram[0, 0] * gram[1, 1] - gram[0, 1] * gram[1, 0]
        if abs(det) < 1e-10:
            return False
        out[0] = (rhs[0] * gram[1, 1] - gram[0, 1] * rhs[1]) / det
        out[1] = (gram[0, 0] * rhs[1] - rhs[0] * gram[1, 0]) / det
        return True
    det = det3(gram[:, 0], gram[:, 1], gram[:, 2])
    if abs(det) < 1e-10:
        return False
    out[0] = det3(rhs, gram[:, 1], gram[:, 2]) / det
    out[1] = det3(gram[:, 0], rhs, gram[:, 2]) / det
    out[2] = det3(gram[:, 0], gram[:, 1], rhs) / det
    return True


@leaf
def _polish(p, pos, reach, n, work):
    """Two Gauss-Newton steps putting ``p`` back at the contact distances of its supports.

    Least-norm steps ``dp = -J^T (J J^T)^-1 r`` for the ``n <= 3`` distance
    residuals ``r_k = |p - c_k| - R_k`` (``J`` holds the unit normals).
    """
    jac, gram, res, y = work
    for _ in range(2):
        unit_normals(p, pos, n, jac, res)
        for k in range(n):
            res[k] -= reach[k]
        for a in range(n):
            for b in range(n):
                gram[a, b] = jac[a, 0] * jac[b, 0] + jac[a, 1] * jac[b, 1] + jac[a, 2] * jac[b, 2]
        if not _solve_small(gram, res, n, y):
            return
        for i in range(3):
            for k in range(n):
                p[i] -= jac[k, i] * y[k]


@leaf
def _widen(box, x0, y0, params, xlo, xhi, ylo, yhi, zlo, zhi):
    """Grow a footprint box by a query box, moved to the image nearest the drop point.

    A trial's footprint is two boxes ``[x_lo, x_hi, y_lo, y_hi, z_lo, z_hi]``
    in the periodic frame of its drop point ``(x0, y0)``: the column of its
    first fall, open upwards (a bed grown since would have started the fall
    higher), and a closed box around every other region it asked the grid
    about. A sphere placed since the trial began can change its outcome only
    if it meets one of them (:func:`_meets_footprint`).
    """
    sx = params[3] * math.floor(0.5 * (xlo + xhi - 2.0 * x0) / params[3] + 0.5)
    sy = params[4] * math.floor(0.5 * (ylo + yhi - 2.0 * y0) / params[4] + 0.5)
    box[0] = min(box[0], xlo - sx)
    box[1] = max(box[1], xhi - sx)
    box[2] = min(box[2], ylo - sy)
    box[3] = max(box[3], yhi - sy)
    box[4] = min(box[4], zlo)
    box[5] = max(box[5], zhi)


@leaf
def _meets_footprint(footprint, c, radius, params):
    """Whether a sphere's bounding box meets either box of a footprint, in any periodic image.

    Conservative: a box wider than half a period meets everything in that direction.
    """
    for b in range(2):
        box = footprint[b]
        if c[2] + radius < box[4] or c[2] - radius > box[5]:
            continue
        meets = True
        for axis in range(2):
            lo, hi, period = box[2 * axis], box[2 * axis + 1], params[3 + axis]
            if hi - lo >= 0.5 * period:
                continue
            d = c[axis] - 0.5 * (lo + hi)
            d -= period * math.floor(d / period + 0.5)
            if abs(d) > 0.5 * (hi - lo) + radius:
                meets = False
        if meets:
            return True
    return False


@nb.njit(cache=True, error_model="numpy")
def trial_scratch():
    """Scratch arrays of one trial, allocated once and reused by every drop of a batch."""
    return (np.empty(3), np.empty(MAX_CONTACTS, dtype=np.int64), np.empty((MAX_CONTACTS, 3)),
            np.empty(MAX_CONTACTS), np.empty(3), np.empty(10), np.empty(2),
            (np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3)),
            np.empty(3), np.empty(3), np.empty((MAX_CONTACTS, 3)), np.empty(MAX_CONTACTS),
            np.empty((64, _OBSTACLE_COLUMNS)))


@nb.njit(cache=True, error_model="numpy")
def drop_trial(x, y, r, az, z_start, grid, buf, step, max_events, eps, out, counts):
    """Drop one sphere of radius ``r`` at ``(x, y)``; its resting centre goes to ``out``.

    ``step == 0`` rolls exactly, ``step > 0`` in increments of ``step``
    radians. ``counts`` accumulates ``[events, apex perturbations]``.
    Returns ``OK``, ``FLOOR_REST``, ``TOO_MANY_EVENTS`` or ``DEGENERATE``.
    """
    footprint = np.empty((2, 6))
    return drop_with(x, y, r, az, z_start, grid, buf, step, max_events, eps, out,
                     counts, trial_scratch(), footprint)


@nb.njit(cache=True, error_model="numpy")
def drop_with(x, y, r, az, z_start, grid, buf, step, max_events, eps, out, counts,
              scratch, footprint):
    """:func:`drop_trial` with the scratch arrays of :func:`trial_scratch`.

    ``counts`` also gets, in ``counts[2]``, the legs whose path the azimuth
    chose (apex and crest equilibria): only those depend on ``counts[1]``.
    ``footprint`` (2 x 6) is set to the trial's footprint (:func:`_widen`).
    """
    params = grid[0]
    p, ids, pos, reach, v, circle, stops, work, lo, hi, normals, distance, obstacles = scratch
    p[0], p[1], p[2] = x, y, z_start
    for box in range(2):
        for axis in range(3):
            footprint[box, 2 * axis] = math.inf
            footprint[box, 2 * axis + 1] = -math.inf
    column = footprint[0]
    region = footprint[1]
    n_contacts = 0
    state = FALL
    fresh = False
    for _ in range(max_events):
        counts[0] += 1
        if state == FALL:
            z_before = p[2]
            first_fall = z_before == z_start
            _fall(p, r, grid, buf, ids, n_contacts, lo, hi)
            _widen(column if first_fall else region, x, y, params, p[0] - r, p[0] + r,
                   p[1] - r, p[1] + r, p[2] - r, math.inf if first_fall else z_before)
            if p[2] <= r:
                p[2] = r
                out[:] = p
                return FLOOR_REST
            fresh = False
        if not fresh:
            n_contacts = find_contacts(p, r, grid, buf, eps, ids, pos, reach, lo, hi)
            _widen(region, x, y, params, lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
        fresh = False
        state, a, b = decide_into(p, pos, n_contacts, v, -1, normals, distance)
        if state == STABLE:
            out[:] = p
            return OK
        if state == FALL:
            continue
        turn = az + _GOLDEN * counts[1]
        if state == APEX or state == CREST:
            counts[1] += 1
        reroutes = 0
        while True:
            if state == ROLL1 or state == APEX:
                phi0, s, psi_end, used_az = _arc_circle(p, pos[a], turn, circle)
                n_stop = 0
                skip_b = -1
            elif state == ROLL2 or state == CREST:
                phi0, s, psi_end, used_az = _ring_circle(p, pos[a], pos[b], v, turn, circle)
                if psi_end < 0.0:
                    return DEGENERATE
                stops[0] = _release_height(p, pos[a], pos[b])
                stops[1] = _release_height(p, pos[b], pos[a])
                n_stop = 2
                skip_b = ids[b]
            else:
                return DEGENERATE
            obstacles, n_obs = _path_obstacles(circle, phi0, s, psi_end, p, r, grid, buf, ids[a],
                                               skip_b, ids, n_contacts, lo, hi, obstacles)
            _widen(region, x, y, params, lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
            counts[2] += used_az
            if step > 0.0:
                psi, floor = _stepped_event(circle, phi0, s, psi_end, r, obstacles, n_obs,
                                            stops[:n_stop], step)
                break
            psi, floor = _exact_event(circle, phi0, s, psi_end, r, obstacles, n_obs,
                                      stops[:n_stop])
            blocker = _entered_contact(circle, phi0, s, psi, obstacles, n_obs)
            if blocker < 0:
                break
            # The leg would run into a sphere it starts on: take another one.
            reroutes += 1
            if reroutes > _MAX_REROUTES:
                return DEGENERATE
            if state == APEX:
                turn += _GOLDEN  # another perturbation direction
            elif state == CREST:
                turn += math.pi  # the other way along the crest
            else:  # the same first-order velocity, another path: keep the blocker
                state, a, b = decide_into(p, pos, n_contacts, v, blocker, normals,
                                          distance)
                if state == STABLE:
                    out[:] = p
                    return OK
                turn = az + _GOLDEN * counts[1]
                if state == APEX or state == CREST:
                    counts[1] += 1
        circle_point(circle, phi0 + s * psi, p)
        if floor:
            p[2] = r
        p[0] = positive_mod(p[0], params[3])
        p[1] = positive_mod(p[1], params[4])
        if floor:
            out[:] = p
            return FLOOR_REST
        if step == 0.0:
            n_contacts = find_contacts(p, r, grid, buf, eps, ids, pos, reach, lo, hi)
            _widen(region, x, y, params, lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
            if 0 < n_contacts <= 3:
                _polish(p, pos, reach, n_contacts, work)
            fresh = True
        state = -2
    out[:] = p
    return TOO_MANY_EVENTS


@nb.njit(cache=True, error_model="numpy")
def _drop_sphere(r, drops, azimuths, z_top, grid, buf, step, max_events, eps, counts,
                 scratch, out, best, footprints):
    """The lowest resting place of ``len(drops)`` trial drops of one sphere (shaking).

    Writes it to ``best`` and each trial's footprint to ``footprints``; returns
    ``(height, rests on the floor, failed trials)``, height ``inf`` when every
    trial failed.
    """
    params = grid[0]
    best_z = math.inf
    best_floor = False
    failed = 0
    for t in range(drops.shape[0]):
        z_start = max(z_top, r) + r + 1e-9 * r
        status = drop_with(drops[t, 0] * params[3], drops[t, 1] * params[4], r, azimuths[t],
                           z_start, grid, buf, step, max_events, eps * r, out, counts,
                           scratch, footprints[t])
        if status == OK or status == FLOOR_REST:
            if out[2] < best_z:
                best_z = out[2]
                best[:] = out
                best_floor = status == FLOOR_REST
        else:
            failed += 1
    return best_z, best_floor, failed


@nb.njit(cache=True, error_model="numpy")
def _place(item, best_z, best, best_floor, r, cen, rad, phase, phases, state, grid, settings):
    """Keep (or reject) one sphere as the sequential rule does; True when filling must stop."""
    params, shape, head, entries, counters, stamp = grid
    if best_z > settings[0]:
        state[1] += 1
        state[2] += 1
    else:
        n = state[0]
        cen[n] = best
        rad[n] = r
        phase[n] = phases[item]
        grid_insert(n, best, r, params, shape, head, entries, counters)
        state[0] += 1
        state[1] = 0
        state[6] += best_floor
        settings[6] = max(settings[6], best[2] + r)
    return state[1] >= int(settings[4]) or state[0] >= int(settings[5])


@nb.njit(cache=True, error_model="numpy")
def deposit_batch(cen, rad, phase, state, grid, buf, radii, phases, drops, azimuths, settings):
    """Deposit a batch of spheres, each the lowest of ``trials`` drops.

    ``state = [placed, consecutive rejections, rejected, failed trials,
    events, perturbations, floor rests]`` is updated in place; ``settings =
    [z_max, step, max_events, eps, stop_after, max_particles, z_top]``.
    Returns the number of batch entries consumed; stops early when the
    rejection or particle limit is reached.
    """
    step, max_events, eps = settings[1], int(settings[2]), settings[3]
    out = np.empty(3)
    best = np.empty(3)
    counts = np.zeros(3, dtype=np.int64)
    scratch = trial_scratch()
    footprints = np.empty((drops.shape[1], 2, 6))
    for item in range(radii.shape[0]):
        r = radii[item]
        best_z, best_floor, failed = _drop_sphere(r, drops[item], azimuths[item], settings[6],
                                                  grid, buf, step, max_events, eps, counts,
                                                  scratch, out, best, footprints)
        state[3] += failed
        if _place(item, best_z, best, best_floor, r, cen, rad, phase, phases, state, grid,
                  settings):
            state[4], state[5] = state[4] + counts[0], state[5] + counts[1]
            return item + 1
    state[4], state[5] = state[4] + counts[0], state[5] + counts[1]
    return radii.shape[0]


@nb.njit(cache=True, error_model="numpy", parallel=True)
def deposit_batch_parallel(cen, rad, phase, state, grid, buf, radii, phases, drops, azimuths,
                           settings, lane_counters, lane_stamps, lane_bufs, window):
    """:func:`deposit_batch` by speculation, with exactly its result.

    The next ``window`` spheres are dropped at once (``len(lane_stamps)``
    lanes in parallel, each with its own query stamps and buffer) on the bed
    as it is, then kept in order as the sequential rule does. A sphere's
    drops stand if no sphere kept since they were computed meets the
    footprint of one of its trials (the only way a new sphere can change a
    drop, :func:`_widen`) and, when one of its legs took its direction from
    the perturbation count, that count has not moved on. At the first sphere
    whose drops do not stand, keeping stops; it is dropped again with the
    spheres that refill the window, on the bed that now holds every sphere
    before it, so it stands the next time. ``state[7]`` counts the spheres
    dropped again.
    """
    params, shape, head, entries, counters, stamp = grid
    step, max_events, eps = settings[1], int(settings[2]), settings[3]
    lanes = lane_stamps.shape[0]
    trials = drops.shape[1]
    n_items = radii.shape[0]
    size = max(1, window)
    res_best = np.empty((size, 3))
    res_z = np.empty(size)
    res_floor = np.zeros(size, dtype=np.bool_)
    res_failed = np.zeros(size, dtype=np.int64)
    res_counts = np.zeros((size, 3), dtype=np.int64)
    res_foot = np.empty((size, trials, 2, 6))
    computed = np.zeros(size, dtype=np.bool_)
    placed_before = np.zeros(size, dtype=np.int64)
    count_before = np.zeros(size, dtype=np.int64)
    todo = np.empty(size, dtype=np.int64)
    counts = np.zeros(3, dtype=np.int64)
    first = 0
    while first < n_items:
        last = min(first + size, n_items)
        n_todo = 0
        for k in range(first, last):
            if not computed[k % size]:
                todo[n_todo] = k
                n_todo += 1
        z_top = settings[6]
        base = counts[1]
        for lane in prange(lanes):
            lane_grid = (params, shape, head, entries, lane_counters[lane], lane_stamps[lane])
            lane_scratch = trial_scratch()
            lane_out = np.empty(3)
            lane_counts = np.zeros(3, dtype=np.int64)
            for u in range(lane, n_todo, lanes):
                k = todo[u]
                j = k % size
                lane_counts[0], lane_counts[1], lane_counts[2] = 0, base, 0
                z, floor, failed = _drop_sphere(radii[k], drops[k], azimuths[k], z_top, lane_grid,
                                                lane_bufs[lane], step, max_events, eps,
                                                lane_counts, lane_scratch, lane_out, res_best[j],
                                                res_foot[j])
                res_z[j] = z
                res_floor[j] = floor
                res_failed[j] = failed
                res_counts[j, 0] = lane_counts[0]
                res_counts[j, 1] = lane_counts[1] - base
                res_counts[j, 2] = lane_counts[2]
        for u in range(n_todo):
            j = todo[u] % size
            computed[j] = True
            placed_before[j] = state[0]
            count_before[j] = base
        while first < last:
            j = first % size
            stands = counts[1] == count_before[j] or res_counts[j, 2] == 0
            q = placed_before[j]
            while stands and q < state[0]:
                for t in range(trials):
                    if _meets_footprint(res_foot[j, t], cen[q], rad[q], params):
                        stands = False
                        break
                q += 1
            computed[j] = False
            if not stands:
                state[7] += 1
                break
            counts[0] += res_counts[j, 0]
            counts[1] += res_counts[j, 1]
            state[3] += res_failed[j]
            if _place(first, res_z[j], res_best[j], res_floor[j], radii[first], cen, rad, phase,
                      phases, state, grid, settings):
                state[4], state[5] = state[4] + counts[0], state[5] + counts[1]
                return first + 1
            first += 1
    state[4], state[5] = state[4] + counts[0], state[5] + counts[1]
    return n_items
