"""The optimisation model: support functions and every derivative against finite differences."""

import math

import numpy as np
import pytest

from rvegen.optimize import kernel as kn
from rvegen.optimize.model import Bodies, Round
from rvegen.optimize.starts import random_rotations
from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE

KINDS = np.array([ELLIPSOID, TRUNCATED_CONE, SPHERE, ELLIPSOID, TRUNCATED_CONE, TRUNCATED_CONE])
DIMS = np.array([[3, 2, 2], [1.2, 0.7, 2.5], [1, 1, 1], [2, 1.5, 1.0], [0.8, 0.8, 2.0], [1.0, 1e-6, 2.0]])


PERIODIC = {"walls": (False, False, False), "xyz": (True, True, True), "xy": (True, True, False)}


def _round(mode: str, gap: float, seed: int = 0, periodic: str = "walls",
           target: bool = False) -> tuple[Round, np.ndarray]:
    rng = np.random.default_rng(seed)
    bodies = Bodies.build(KINDS, DIMS, 1e-2)
    n = bodies.n
    pairs = np.array([[0, 1], [1, 2], [3, 4], [0, 4], [2, 3], [4, 5], [1, 5]])
    axes = np.array(PERIODIC[periodic])
    shifts = None
    if axes.any():  # images: the same pair twice, and a body against its own image
        pairs = np.r_[pairs, [[0, 1], [2, 2], [3, 5]]]
        shifts = rng.integers(-2, 3, size=(len(pairs), 3)) * axes
        shifts[:7:2] = 0
        shifts[8] = [1, 0, 0]
    rnd = Round(bodies, mode, (12.0, 11.0), rng.uniform(0, 10, (n, 3)), random_rotations(n, rng),
                np.array([12.0, 11.0, 10.0]), pairs, rng.normal(size=(len(pairs), 3)),
                rng.normal(size=len(pairs)), gap, 1.0, 0.5, periodic=axes, shifts=shifts,
                box_move=0.5 if axes.any() else math.inf, min_volume=900.0 if target else 0.0)
    x = rnd.x0() + rng.normal(scale=0.3, size=rnd.nvar)
    x[:rnd.nbox] = np.abs(x[:rnd.nbox]) + 5.0
    return rnd, x


def _dense_jacobian(rnd: Round, x: np.ndarray) -> np.ndarray:
    jac = np.zeros((rnd.m, rnd.nvar))
    np.add.at(jac, rnd.jacobianstructure(), rnd.jacobian(x))
    return jac


@pytest.mark.parametrize("mode", ["cuboid", "cube", "base"])
@pytest.mark.parametrize(("gap", "periodic", "target"), [
    (0.0, "walls", False), (0.3, "walls", False), (0.3, "xyz", False), (0.0, "xy", True),
    (0.3, "xyz", True)])
def test_jacobian_and_hessian_match_finite_differences(mode, gap, periodic, target):
    """Periodic images make the second body's rows bilinear in the plane normal and the
    edges; a target fraction adds the row log(l w h) >= log(V): both checked here."""
    rnd, x = _round(mode, gap, periodic=periodic, target=target)
    if periodic != "walls":
        assert rnd.shift_rows.size and rnd.m_support < rnd.m
        assert not np.any((rnd.row_mode == kn.AXIS_ROW)
                          & np.isin(rnd.row_dir, np.flatnonzero(PERIODIC[periodic])))
    h = 1e-6
    jac = _dense_jacobian(rnd, x)
    fd = np.empty_like(jac)
    grad_fd = np.empty(rnd.nvar)
    for k in range(rnd.nvar):
        e = np.zeros(rnd.nvar)
        e[k] = h
        fd[:, k] = (rnd.constraints(x + e) - rnd.constraints(x - e)) / (2 * h)
        grad_fd[k] = (rnd.objective(x + e) - rnd.objective(x - e)) / (2 * h)
    assert np.abs(jac - fd).max() < 1e-6
    assert np.abs(rnd.gradient(x) - grad_fd).max() < 1e-7
    rng = np.random.default_rng(1)
    lam, sigma = rng.normal(size=rnd.m), 0.7

    def lagrangian_gradient(y):
        return sigma * rnd.gradient(y) + _dense_jacobian(rnd, y).T @ lam

    hess = np.zeros((rnd.nvar, rnd.nvar))
    rows, cols = rnd.hessianstructure()
    assert np.all(rows >= cols)  # IPOPT takes the lower triangle
    np.add.at(hess, (rows, cols), rnd.hessian(x, lam, sigma))
    hess = np.tril(hess) + np.tril(hess, -1).T
    hfd = np.empty_like(hess)
    for k in range(rnd.nvar):
        e = np.zeros(rnd.nvar)
        e[k] = h
        hfd[:, k] = (lagrangian_gradient(x + e) - lagrangian_gradient(x - e)) / (2 * h)
    assert np.abs(hess - hfd).max() < 1e-5


@pytest.mark.parametrize("mode", ["cuboid", "cube"])
def test_jacobian_structure_has_no_duplicates(mode):
    rnd, _ = _round(mode, 0.0, periodic="xyz", target=True)
    rows, cols = rnd.jacobianstructure()
    assert len(set(zip(rows.tolist(), cols.tolist()))) == rows.size
    rows, cols = rnd.hessianstructure()
    assert len(set(zip(rows.tolist(), cols.tolist()))) == rows.size


def _surface_max(points: np.ndarray, u: np.ndarray) -> float:
    return float((points @ u).max())


def test_ellipsoid_support_equals_the_maximum_over_its_surface():
    # phi(v) = |diag(a) v|: the maximum of v . (diag(a) s) over unit s
    rng = np.random.default_rng(3)
    axes = np.array([5.0, 3.0, 0.5])
    s = rng.normal(size=(200_000, 3))
    s /= np.linalg.norm(s, axis=1)[:, None]
    surface = s * axes
    g, hess = np.empty(3), np.empty((3, 3))
    for _ in range(20):
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        phi = kn.feature_support(kn.ELLIPSOID_FEATURE, axes, v, 0.0, g, hess)
        assert phi == pytest.approx(_surface_max(surface, v), rel=1e-4)
        assert phi >= _surface_max(surface, v) - 1e-12  # never below the true reach
        # the gradient is the touching point, on the surface
        assert np.sum((g / axes) ** 2) == pytest.approx(1.0)


@pytest.mark.parametrize("eps", [0.0, 1e-3, 0.1])
def test_disc_support_is_conservative_and_within_r_eps(eps):
    rng = np.random.default_rng(4)
    p, r = 0.7, 1.3
    angle = rng.uniform(0, 2 * math.pi, 100_000)
    rim = np.stack([np.full_like(angle, p), r * np.cos(angle), r * np.sin(angle)], axis=1)
    g, hess = np.empty(3), np.empty((3, 3))
    directions = list(rng.normal(size=(20, 3)))
    if eps > 0:  # the model always smooths; at eps = 0 the axis is a kink
        directions += [np.array([1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])]
    for v in directions:
        v = v / np.linalg.norm(v)
        true = _surface_max(rim, v)
        phi = kn.feature_support(kn.DISC_FEATURE, np.array([p, r, 0.0]), v, eps, g, hess)
        assert true - 1e-6 <= phi <= true + r * eps + 1e-6
        assert np.all(np.isfinite(g)) and np.all(np.isfinite(hess))


def test_euler_rotation_is_a_rotation():
    rng = np.random.default_rng(5)
    for _ in range(10):
        e = kn.euler(rng.uniform(-3, 3, 3))
        assert np.allclose(e @ e.T, np.eye(3)) and np.linalg.det(e) == pytest.approx(1.0)


def test_internal_frame_round_trip_and_symmetry_axes():
    bodies = Bodies.build(KINDS, DIMS, 1e-2)
    rotations = random_rotations(bodies.n, np.random.default_rng(6))
    back = bodies.packing_rotation(bodies.internal_rotation(rotations))
    assert np.allclose(back, rotations)
    # spheres never turn; the spin about a symmetry axis is not a variable
    assert not bodies.free_angles[2].any()
    assert bodies.free_angles[0].tolist() == [True, True, False]  # spheroid (3, 2, 2)
    assert bodies.free_angles[3].all()  # tri-axial
    assert bodies.free_angles[1].tolist() == [True, True, False]  # cone


def test_a_clearance_round_matches_finite_differences_and_fixes_what_is_not_free():
    from rvegen.optimize.model import ClearanceRound

    base, _ = _round("cuboid", 0.3, periodic="xyz")
    free = np.zeros(base.bodies.n, dtype=bool)
    free[[0, 2, 5]] = True
    rnd = ClearanceRound(base.bodies, "cuboid", (12.0, 11.0), base.centers, base.R0, base.box, base.pairs,
                         base.normals, base.offsets, 0.3, 1.0, 0.5, periodic=base.periodic_axes,
                         shifts=base.pair_shifts, free=free, t_max=0.4)
    rng = np.random.default_rng(3)
    x = rnd.x0() + rng.normal(scale=0.2, size=rnd.nvar)
    x[:rnd.nbox] = rnd.box
    h = 1e-6
    jac = _dense_jacobian(rnd, x)
    fd = np.empty_like(jac)
    for k in range(rnd.nvar):
        e = np.zeros(rnd.nvar)
        e[k] = h
        fd[:, k] = (rnd.constraints(x + e) - rnd.constraints(x - e)) / (2 * h)
    assert np.abs(jac - fd).max() < 1e-6
    assert np.allclose(fd[rnd.t_rows, rnd.t_index], 0.5)  # each side of a plane keeps t / 2
    lam = rng.normal(size=rnd.m)
    hess = np.zeros((rnd.nvar, rnd.nvar))
    np.add.at(hess, rnd.hessianstructure(), rnd.hessian(x, lam, 0.7))
    hess = np.tril(hess) + np.tril(hess, -1).T
    hfd = np.empty_like(hess)
    for k in range(rnd.nvar):
        e = np.zeros(rnd.nvar)
        e[k] = h
        hfd[:, k] = (_dense_jacobian(rnd, x + e).T @ lam - _dense_jacobian(rnd, x - e).T @ lam) / (2 * h)
    assert np.abs(hess - hfd).max() < 1e-5
    assert rnd.objective(x) == -x[rnd.t_index] and rnd.gradient(x)[rnd.t_index] == -1.0
    lo, hi = rnd.bounds()
    assert np.all(lo[:rnd.nbox] == hi[:rnd.nbox])  # the cell is fixed
    fixed = np.flatnonzero(~free)
    for b in fixed:
        assert np.all(lo[rnd.cvar[b]:rnd.cvar[b] + 3] == hi[rnd.cvar[b]:rnd.cvar[b] + 3])
    assert np.all(hi[rnd.cvar[0]:rnd.cvar[0] + 3] > lo[rnd.cvar[0]:rnd.cvar[0] + 3])
    assert (lo[rnd.t_index], hi[rnd.t_index]) == (0.0, 0.4)
