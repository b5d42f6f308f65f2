"""The optimisation model: bodies as convex features, and one NLP round for IPOPT.

A round is the paper's subproblem: the container, every body's centre and
rotation increment, and one separating plane ``(w, beta)`` per neighbour pair
are the variables; the constraints are support rows (``kernel.py``), one per
feature and plane side or container face, and ``|w|^2 >= 1`` per plane. Moves
are limited so that no pair outside the neighbour list can meet
(``solver.py``). The objective is ``log(l w h)``, the log of the container
volume: the same minimiser as ``l w h``, scaled to order one for IPOPT.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rvegen.optimize import kernel as kn
from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE
from rvegen.shapes import body_bounding_radius, body_volumes

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: body frame of ``packing.npz`` -> internal frame: internal x is the symmetry axis.
_CYCLIC = [np.eye(3)[:, [k % 3, (k + 1) % 3, (k + 2) % 3]] for k in range(3)]

INF = 1e20


@dataclass
class Bodies:
    """The bodies to pack, as features in an internal frame (axis of symmetry along x).

    Attributes
    ----------
    kind, dims
        As in ``packing.npz`` (``dims`` in the packing's body frame).
    to_internal
        ``(N, 3, 3)`` permutation ``P`` with ``R_internal = R_packing P``.
    free_angles
        ``(N, 3)`` whether each Euler increment is a variable (a spin about a
        symmetry axis, or any rotation of a sphere, is not).
    feat_type, feat_params, feat_body
        One row per feature; ``body_feat_start``/``body_feat_count`` index them by body.
    radius
        Bounding radius about the centre, including the smoothing's reach
        for the largest smoothing ``eps`` a round may use.
    volume
        Exact volume of each body.
    """

    kind: IntArray
    dims: FloatArray
    to_internal: FloatArray
    free_angles: NDArray[np.bool_]
    feat_type: IntArray
    feat_params: FloatArray
    feat_body: IntArray
    body_feat_start: IntArray
    body_feat_count: IntArray
    radius: FloatArray
    volume: FloatArray
    eps: float

    @property
    def n(self) -> int:
        """Number of bodies."""
        return int(self.kind.shape[0])

    @classmethod
    def build(cls, kind: IntArray, dims: FloatArray, eps: float) -> Bodies:
        """Features of bodies given by ``kind`` and ``dims`` (``packing.npz`` convention)."""
        kind = np.asarray(kind, dtype=np.int64)
        dims = np.asarray(dims, dtype=np.float64).reshape(-1, 3)
        n = kind.shape[0]
        to_internal = np.empty((n, 3, 3))
        free = np.ones((n, 3), dtype=bool)
        ftype: list[int] = []
        fparams: list[list[float]] = []
        fbody: list[int] = []
        start = np.zeros(n, dtype=np.int64)
        count = np.zeros(n, dtype=np.int64)
        radius = body_bounding_radius(kind, dims)
        volume = body_volumes(kind, dims)
        for b in range(n):
            start[b] = len(ftype)
            d = dims[b]
            if kind[b] == TRUNCATED_CONE:
                r1, r2, h = d
                to_internal[b] = _CYCLIC[2]
                free[b, 2] = False
                ftype += [kn.DISC_FEATURE, kn.DISC_FEATURE]
                fparams += [[-0.5 * h, r1, 0.0], [0.5 * h, r2, 0.0]]
                fbody += [b, b]
                radius[b] += max(r1, r2) * eps  # the smoothed discs reach a little further
            elif kind[b] in (SPHERE, ELLIPSOID):
                axes = np.full(3, d[0]) if kind[b] == SPHERE else d
                unique = _unique_axis(axes)
                to_internal[b] = _CYCLIC[unique if unique >= 0 else 0]
                if unique >= 0:
                    free[b, 2] = False
                if np.ptp(axes) == 0.0:
                    free[b, :] = False
                ftype.append(kn.ELLIPSOID_FEATURE)
                fparams.append(list(axes @ to_internal[b]))
                fbody.append(b)
            else:
                raise ValueError(f"unknown body kind {kind[b]}")
            count[b] = len(ftype) - start[b]
        return cls(kind, dims, to_internal, free, np.array(ftype, dtype=np.int64),
                   np.array(fparams, dtype=np.float64), np.array(fbody, dtype=np.int64),
                   start, count, radius, volume, float(eps))

    def internal_rotation(self, rotation: FloatArray) -> FloatArray:
        """Packing rotations (body to world) to internal ones."""
        return np.einsum("nij,njk->nik", rotation, self.to_internal)

    def packing_rotation(self, internal: FloatArray) -> FloatArray:
        """Internal rotations back to the packing's body frame."""
        return np.einsum("nij,nkj->nik", internal, self.to_internal)


def _unique_axis(axes: FloatArray) -> int:
    """The axis whose semi-axis differs from the two equal others, else -1."""
    for k in range(3):
        others = [axes[(k + 1) % 3], axes[(k + 2) % 3]]
        if others[0] == others[1] and axes[k] != others[0]:
            return k
    return -1


BOX_MODES = {"cuboid": [0, 1, 2], "cube": [0, 0, 0], "base": [-1, -1, 0]}


@dataclass
class Round:
    """One NLP: variable layout, bounds, rows and their sparsity (see the module docstring)."""

    bodies: Bodies
    mode: str
    fixed_base: tuple[float, float]
    centers: FloatArray
    R0: FloatArray
    box: FloatArray
    pairs: IntArray
    normals: FloatArray
    offsets: FloatArray  # plane offsets: w . x = offset
    gap: float
    move: float
    max_turn: float
    eps: float = -1.0  # smoothing of the disc support in this round; < 0: the bodies' own
    periodic: NDArray[np.bool_] | None = None  # periodic axes: no walls, pairs through images
    shifts: IntArray | None = None  # (Q, 3) image of the pair's second body: c_j + shift * L
    box_move: float = INF  # largest change of an edge in this round (periodic cells)
    min_volume: float = 0.0  # > 0: the row  sum log L >= log(min_volume)  (a target fraction)

    def __post_init__(self) -> None:
        if self.eps < 0:
            self.eps = self.bodies.eps
        b = self.bodies
        n, q = b.n, self.pairs.shape[0]
        self.periodic_axes: NDArray[np.bool_] = (np.zeros(3, dtype=bool) if self.periodic is None
                                                 else np.asarray(self.periodic, dtype=bool))
        self.pair_shifts: IntArray = (np.zeros((q, 3), dtype=np.int64) if self.shifts is None
                                      else np.asarray(self.shifts, dtype=np.int64).reshape(q, 3))
        self.box_var = np.array(BOX_MODES[self.mode], dtype=np.int64)
        self.nbox = int(self.box_var.max()) + 1
        self.cvar = self.nbox + 3 * np.arange(n, dtype=np.int64)
        self.avar = self.nbox + 3 * n + 3 * np.arange(n, dtype=np.int64)
        self.wvar = self.nbox + 6 * n + 3 * np.arange(q, dtype=np.int64)
        self.bvar = self.nbox + 6 * n + 3 * q + np.arange(q, dtype=np.int64)
        self.nvar = self.nbox + 6 * n + 4 * q
        if q:
            image = self.centers[self.pairs[:, 1]] + self.pair_shifts * self._lengths0()
            self.anchor = 0.5 * (self.centers[self.pairs[:, 0]] + image)
        else:
            self.anchor = np.zeros((1, 3))
        self._rows()
        self._structure()

    def _lengths0(self) -> FloatArray:
        return np.asarray(np.where(self.box_var >= 0, self.box, np.array([*self.fixed_base, 0.0])),
                          dtype=np.float64)

    # -- layout ---------------------------------------------------------------
    def _rows(self) -> None:
        b = self.bodies
        feat, mode, direction, sign, gamma, tcoef, tvar = [], [], [], [], [], [], []
        fixed = {0: self.fixed_base[0], 1: self.fixed_base[1]}
        for f in range(b.feat_type.shape[0]):
            for k in range(3):
                if self.periodic_axes[k]:
                    continue  # no walls across a periodic axis
                for s in (-1.0, 1.0):
                    feat.append(f)
                    mode.append(kn.AXIS_ROW)
                    direction.append(k)
                    sign.append(s)
                    var = int(self.box_var[k])
                    if s < 0:
                        gamma.append(self.gap)
                        tcoef.append(0.0)
                        tvar.append(-1)
                    elif var < 0:
                        gamma.append(self.gap - fixed[k])
                        tcoef.append(0.0)
                        tvar.append(-1)
                    else:
                        gamma.append(self.gap)
                        tcoef.append(-1.0)
                        tvar.append(var)
        for p, (i, j) in enumerate(self.pairs):
            for body, s in ((i, 1.0), (j, -1.0)):
                for f in range(b.body_feat_start[body], b.body_feat_start[body] + b.body_feat_count[body]):
                    feat.append(f)
                    mode.append(kn.PLANE_ROW)
                    direction.append(p)
                    sign.append(s)
                    gamma.append(0.5 * self.gap)
                    tcoef.append(-s)
                    tvar.append(int(self.bvar[p]))
        self.row_feat = np.array(feat, dtype=np.int64)
        self.row_mode = np.array(mode, dtype=np.int64)
        self.row_dir = np.array(direction, dtype=np.int64)
        self.row_sign = np.array(sign, dtype=np.float64)
        self.row_gamma = np.array(gamma, dtype=np.float64)
        self.row_tcoef = np.array(tcoef, dtype=np.float64)
        self.row_tvar = np.array(tvar, dtype=np.int64)
        self.m_support = len(feat)
        q = self.pairs.shape[0]
        self.m = self.m_support + q + (1 if self.min_volume > 0 else 0)
        # rows of a pair's second body seen through a periodic image: the term
        # sign * sum_a w_a shift_a L_a, bilinear in the plane normal and the edges
        plane = self.row_mode == kn.PLANE_ROW
        shifted = np.zeros(self.m_support, dtype=bool)
        if q:
            moved = np.any(self.pair_shifts != 0, axis=1)
            shifted[plane] = moved[self.row_dir[plane]] & (self.row_sign[plane] < 0)
        self.shift_rows = np.flatnonzero(shifted)
        self.shift_k = self.pair_shifts[self.row_dir[self.shift_rows]].astype(np.float64)
        self.shift_sign = self.row_sign[self.shift_rows]

    def _slot_vars(self) -> IntArray:
        """(M, 10) variable index of each Jacobian slot of the support rows, -1 if absent."""
        body = self.bodies.feat_body[self.row_feat]
        slots = np.full((self.m_support, kn.N_SLOTS), -1, dtype=np.int64)
        slots[:, 0:3] = self.cvar[body][:, None] + np.arange(3)
        slots[:, 3:6] = self.avar[body][:, None] + np.arange(3)
        plane = self.row_mode == kn.PLANE_ROW
        if np.any(plane):
            slots[plane, 6:9] = self.wvar[self.row_dir[plane]][:, None] + np.arange(3)
        slots[:, 9] = self.row_tvar
        return slots

    def _structure(self) -> None:
        slots = self._slot_vars()
        self.slots = slots
        mask = slots >= 0
        rows = np.broadcast_to(np.arange(self.m_support)[:, None], slots.shape)
        q = self.pairs.shape[0]
        norm_rows = self.m_support + np.repeat(np.arange(q), 3)
        norm_cols = (self.wvar[:, None] + np.arange(3)).ravel()
        self.jac_mask = mask
        # d(shift term)/dL_a = sign shift_a w_a: one entry per (row, edge variable)
        sr, sa = np.nonzero(self.shift_k != 0.0)
        var = self.box_var[sa]
        live = var >= 0
        sr, sa, var = sr[live], sa[live], var[live]
        skeys, self.shift_jac_inv = np.unique(sr * self.nbox + var, return_inverse=True)
        self.shift_jac_r, self.shift_jac_a = sr, sa
        shift_rows = self.shift_rows[skeys // self.nbox]
        shift_cols = skeys % self.nbox
        self.n_shift_jac = skeys.shape[0]
        target_cols = np.unique(self.box_var[self.box_var >= 0]) if self.min_volume > 0 else np.zeros(0, int)
        self.target_cols = target_cols
        self.target_count = np.array([np.sum(self.box_var == v) for v in target_cols], dtype=np.float64)
        target_rows = np.full(target_cols.shape[0], self.m_support + q)
        self.jac_rows = np.concatenate([rows[mask], norm_rows, shift_rows, target_rows]).astype(np.int64)
        self.jac_cols = np.concatenate([slots[mask], norm_cols, shift_cols, target_cols]).astype(np.int64)
        # Hessian: lower triangle of the (c, theta, w) blocks that are not zero.
        pairs_ij = [(i, j) for i in range(9) for j in range(i + 1) if not (i < 6 and j < 3)]
        pairs_ij = [(i, j) for i, j in pairs_ij if not (i >= 6 and j < 3 and i - 6 != j)]
        self.hess_ij = np.array(pairs_ij, dtype=np.int64)
        gi = slots[:, self.hess_ij[:, 0]]
        gj = slots[:, self.hess_ij[:, 1]]
        valid = (gi >= 0) & (gj >= 0)
        hi, hj = np.maximum(gi, gj)[valid], np.minimum(gi, gj)[valid]
        box_vars = np.unique(self.box_var[self.box_var >= 0])
        bi = [int(a) for a in box_vars]
        obj_i = np.array(bi, dtype=np.int64)
        # d2(shift term)/dw_a dL_a = sign shift_a (w after the edges: row w, column L)
        shift_w = self.wvar[self.row_dir[self.shift_rows[sr]]] + sa
        keys = np.concatenate([hi * self.nvar + hj, norm_cols * self.nvar + norm_cols,
                               obj_i * self.nvar + obj_i, shift_w * self.nvar + var])
        unique, inverse = np.unique(keys, return_inverse=True)
        self.hess_valid = valid
        self.hess_rows = unique // self.nvar
        self.hess_cols = unique % self.nvar
        n_rows_entries = int(valid.sum())
        a0 = n_rows_entries + norm_cols.shape[0]
        self.hess_inv_rows = inverse[:n_rows_entries]
        self.hess_inv_norm = inverse[n_rows_entries:a0]
        self.hess_inv_obj = inverse[a0:a0 + obj_i.shape[0]]
        self.hess_inv_shift = inverse[a0 + obj_i.shape[0]:]
        self.obj_vars = obj_i

    # -- start and bounds -----------------------------------------------------
    def x0(self) -> FloatArray:
        """The round's starting point: current state, zero rotation increments."""
        x = np.zeros(self.nvar)
        for k in range(3):
            if self.box_var[k] >= 0:
                x[self.box_var[k]] = self.box[k]
        x[self.nbox:self.nbox + 3 * self.bodies.n] = self.centers.ravel()
        q = self.pairs.shape[0]
        x[self.nbox + 6 * self.bodies.n:self.nbox + 6 * self.bodies.n + 3 * q] = self.normals.ravel()
        if q:
            x[self.bvar] = self.offsets - np.einsum("ij,ij->i", self.normals, self.anchor)
        return x

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """Variable bounds: move limits on centres and angles, free planes, positive edges."""
        lo = np.full(self.nvar, -INF)
        hi = np.full(self.nvar, INF)
        lo[:self.nbox] = 1e-9
        if self.box_move < INF:
            for k in range(3):
                var = self.box_var[k]
                if var >= 0:
                    lo[var] = max(1e-9, self.box[k] - self.box_move)
                    hi[var] = self.box[k] + self.box_move
        n = self.bodies.n
        c = self.centers.ravel()
        lo[self.nbox:self.nbox + 3 * n] = c - self.move
        hi[self.nbox:self.nbox + 3 * n] = c + self.move
        turn = np.where(self.bodies.free_angles, self.max_turn, 0.0).ravel()
        lo[self.nbox + 3 * n:self.nbox + 6 * n] = -turn
        hi[self.nbox + 3 * n:self.nbox + 6 * n] = turn
        return lo, hi

    def constraint_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Support rows are ``<= 0``; plane normals are unit vectors, ``1 - |w|^2 = 0``;
        with a target fraction, ``log(l w h) >= log(min_volume)``.

        (With ``|w|^2 >= 1`` alone the rows are homogeneous in ``(w, beta)``
        and the planes could scale up without bound: IPOPT then wanders.)
        """
        lo = np.full(self.m, -INF)
        hi = np.zeros(self.m)
        lo[self.m_support:] = 0.0
        if self.min_volume > 0:
            lo[-1], hi[-1] = math.log(self.min_volume), INF
        return lo, hi

    # -- evaluation -----------------------------------------------------------
    def lengths(self, x: FloatArray) -> FloatArray:
        """The container edges at ``x``."""
        fixed = np.array([self.fixed_base[0], self.fixed_base[1], 0.0])
        return np.where(self.box_var >= 0, x[np.maximum(self.box_var, 0)], fixed)

    def evaluate(self, x: FloatArray, jac: bool, hess: bool):
        """Support-row values, Jacobian slots and Hessian blocks at ``x``."""
        m = self.m_support
        val = np.empty(m)
        jv = np.empty((m, kn.N_SLOTS)) if jac else np.empty((0, kn.N_SLOTS))
        hv = np.empty((m, 9, 9)) if hess else np.empty((0, 9, 9))
        b = self.bodies
        kn.eval_support_rows(x, self.cvar, self.avar, self.wvar, self.anchor, self.R0, b.feat_type,
                             b.feat_params,
                            b.feat_body, self.row_feat, self.row_mode, self.row_dir, self.row_sign,
                            self.row_gamma, self.row_tcoef, self.row_tvar, self.eps, jac, hess, val, jv, hv)
        if self.shift_rows.size:
            w = self.normals_of(x)[self.row_dir[self.shift_rows]]
            kl = self.shift_k * self.lengths(x)
            val[self.shift_rows] += self.shift_sign * np.einsum("ij,ij->i", w, kl)
            if jac:
                jv[self.shift_rows, 6:9] += self.shift_sign[:, None] * kl
        return val, jv, hv

    def _shift_jacobian(self, x: FloatArray) -> FloatArray:
        """Values of the shift term's edge derivatives, in the order of the structure."""
        if self.n_shift_jac == 0:
            return np.zeros(0)
        r, a = self.shift_jac_r, self.shift_jac_a
        w = self.normals_of(x)[self.row_dir[self.shift_rows[r]], a]
        values = self.shift_sign[r] * self.shift_k[r, a] * w
        return np.asarray(np.bincount(self.shift_jac_inv, weights=values, minlength=self.n_shift_jac),
                          dtype=np.float64)

    def normals_of(self, x: FloatArray) -> FloatArray:
        """The plane normals at ``x``, (Q, 3)."""
        q = self.pairs.shape[0]
        start = self.nbox + 6 * self.bodies.n
        return x[start:start + 3 * q].reshape(q, 3)

    def objective(self, x: FloatArray) -> float:
        """``log(l w h)``."""
        return float(np.sum(np.log(self.lengths(x))))

    def gradient(self, x: FloatArray) -> FloatArray:
        """Gradient of the objective."""
        g = np.zeros(self.nvar)
        lengths = self.lengths(x)
        for k in range(3):
            if self.box_var[k] >= 0:
                g[self.box_var[k]] += 1.0 / lengths[k]
        return g

    def constraints(self, x: FloatArray) -> FloatArray:
        """All rows: support rows, then ``1 - |w|^2``."""
        val, _, _ = self.evaluate(x, False, False)
        w = self.normals_of(x)
        rows = [val, 1.0 - np.einsum("ij,ij->i", w, w)]
        if self.min_volume > 0:
            rows.append(np.array([self.objective(x)]))
        return np.concatenate(rows)

    def jacobian(self, x: FloatArray) -> FloatArray:
        """Jacobian values in the order of :meth:`jacobianstructure`."""
        _, jv, _ = self.evaluate(x, True, False)
        target = self.target_count / x[self.target_cols] if self.min_volume > 0 else np.zeros(0)
        return np.concatenate([jv[self.jac_mask], (-2.0 * self.normals_of(x)).ravel(),
                               self._shift_jacobian(x), target])

    def jacobianstructure(self) -> tuple[IntArray, IntArray]:
        """Rows and columns of the Jacobian's non-zeros."""
        return self.jac_rows, self.jac_cols

    def hessian(self, x: FloatArray, lagrange: FloatArray, obj_factor: float) -> FloatArray:
        """Lower triangle of the Lagrangian's Hessian, in the order of :meth:`hessianstructure`."""
        _, _, hv = self.evaluate(x, True, True)
        lam = lagrange[:self.m_support]
        blocks = hv[:, self.hess_ij[:, 0], self.hess_ij[:, 1]] * lam[:, None]
        out = np.bincount(self.hess_inv_rows, weights=blocks[self.hess_valid],
                          minlength=self.hess_rows.shape[0])
        lam_norm = np.repeat(lagrange[self.m_support:self.m_support + self.pairs.shape[0]], 3)
        out += np.bincount(self.hess_inv_norm, weights=-2.0 * lam_norm, minlength=out.shape[0])
        lengths = self.lengths(x)
        obj = np.zeros(self.obj_vars.shape[0])
        for k in range(3):
            var = self.box_var[k]
            if var >= 0:
                obj[np.searchsorted(self.obj_vars, var)] += -1.0 / lengths[k] ** 2
        # the target row is the objective itself, log(l w h)
        weight = obj_factor + (float(lagrange[-1]) if self.min_volume > 0 else 0.0)
        out += np.bincount(self.hess_inv_obj, weights=weight * obj, minlength=out.shape[0])
        if self.hess_inv_shift.size:
            r, a = self.shift_jac_r, self.shift_jac_a
            values = lam[self.shift_rows[r]] * self.shift_sign[r] * self.shift_k[r, a]
            out += np.bincount(self.hess_inv_shift, weights=values, minlength=out.shape[0])
        return np.asarray(out, dtype=np.float64)

    def hessianstructure(self) -> tuple[IntArray, IntArray]:
        """Rows and columns of the Hessian's lower triangle."""
        return self.hess_rows, self.hess_cols

    # -- result ---------------------------------------------------------------
    def unpack(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Centres, rotations, box edges, plane normals and offsets at ``x``."""
        n = self.bodies.n
        centers = x[self.nbox:self.nbox + 3 * n].reshape(n, 3).copy()
        angles = x[self.nbox + 3 * n:self.nbox + 6 * n].reshape(n, 3)
        rot = np.array([self.R0[k] @ kn.euler(angles[k]) for k in range(n)]).reshape(n, 3, 3)
        w = self.normals_of(x).copy()
        beta = x[self.bvar] + (np.einsum("ij,ij->i", w, self.anchor) if w.shape[0] else 0.0)
        return centers, rot, self.lengths(x), w, beta


@dataclass
class ClearanceRound(Round):
    """A round at a fixed cell that opens room: maximise a clearance ``t`` that every pair
    keeps beyond the gap, moving only the ``free`` bodies (a window of the cell).

    The variables are a :class:`Round`'s and ``t`` (last); the edges and the bodies not
    free are fixed by their bounds (IPOPT takes them as parameters). Each plane row gains
    ``t / 2``, so a pair's two rows keep it ``gap + t`` apart; containment rows are
    unchanged. The objective is ``-t``, with ``0 <= t <= t_max``.
    """

    free: NDArray[np.bool_] | None = None
    t_max: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        self.t_index = self.nvar
        self.nvar += 1
        self.t_rows = np.flatnonzero(self.row_mode == kn.PLANE_ROW)
        self.jac_rows = np.concatenate([self.jac_rows, self.t_rows])
        self.jac_cols = np.concatenate([self.jac_cols, np.full(self.t_rows.size, self.t_index)])

    def x0(self) -> FloatArray:
        x = super().x0()
        x[self.t_index] = 0.0
        return x

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        lo, hi = super().bounds()
        lo[self.t_index], hi[self.t_index] = 0.0, self.t_max
        for k in range(3):
            var = self.box_var[k]
            if var >= 0:
                lo[var] = hi[var] = self.box[k]
        fixed = ~np.asarray(self.free, dtype=bool) if self.free is not None else np.zeros(self.bodies.n, bool)
        c = (self.cvar[fixed][:, None] + np.arange(3)).ravel()
        a = (self.avar[fixed][:, None] + np.arange(3)).ravel()
        lo[c] = hi[c] = self.centers[fixed].ravel()
        lo[a] = hi[a] = 0.0
        return lo, hi

    def objective(self, x: FloatArray) -> float:
        return -float(x[self.t_index])

    def gradient(self, x: FloatArray) -> FloatArray:
        g = np.zeros(self.nvar)
        g[self.t_index] = -1.0
        return g

    def constraints(self, x: FloatArray) -> FloatArray:
        values = super().constraints(x)
        values[self.t_rows] += 0.5 * x[self.t_index]
        return values

    def jacobian(self, x: FloatArray) -> FloatArray:
        return np.concatenate([super().jacobian(x), np.full(self.t_rows.size, 0.5)])

    def hessian(self, x: FloatArray, lagrange: FloatArray, obj_factor: float) -> FloatArray:
        return super().hessian(x, lagrange, 0.0)  # the objective is linear; t enters linearly
