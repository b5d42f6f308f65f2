"""Multistart local optimisation with the paper's decomposition, through cyipopt.

For each start (``starts.py``) the container is shrunk by rounds. A round
takes the pairs whose bounding spheres are less than ``delta`` apart (the
neighbour list), limits every centre's move to ``(delta - gap) / (2 sqrt 3)``
per coordinate, so that no pair outside the list can come closer than the
gap, and solves that NLP (``model.Round``) with IPOPT from the current
layout. A round whose result is not feasible to ``safety`` is rejected and
the move limit halved. Rounds stop when the volume gains less than
``round_tol`` relative, when the start's share of ``time_limit`` is spent, or
when no move is left.

Every start and every start's result is certified by :mod:`rvegen.verify`
(independent of the plane variables); the best certified layout is kept and
handed to ``on_best`` at once, so a run stopped early (time limit, Ctrl-C)
keeps it. A start is itself a candidate, so the result is never worse than
the best start.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvegen.optimize import kernel as kn
from rvegen.optimize.model import Bodies, ClearanceRound, Round
from rvegen.optimize.starts import Layout, Start, ordered_starts, random_start
from rvegen.packing import Packing

FloatArray = NDArray[np.float64]

__all__ = ["Layout", "Options", "OptimizeResult", "optimise", "to_packing"]

PRINT_LEVEL = 0  # IPOPT output, for debugging
#: further IPOPT options for every round (for studies and debugging; empty in normal use)
EXTRA_OPTIONS: dict[str, Any] = {}


@dataclass(frozen=True)
class Options:
    """Settings of the optimiser (scene keys of ``[packing]``; ``docs/scene.md``)."""

    starts: int = 10
    time_limit: float = 60.0
    gap: float = 0.0
    seed: int = 0
    container: str = "cuboid"           # "cuboid", "cube", "base"
    base: tuple[float, float] | None = None
    neighbour_factor: float = 1.0        # delta = factor x median bounding radius
    tol: float = 1e-7                    # IPOPT tol
    round_tol: float = 1e-4
    max_rounds: int = 200
    max_iter: int = 500                  # IPOPT iterations per round
    hessian: str = "exact"               # or "lbfgs"
    smoothing: float = 1e-3              # eps of the disc support, final
    smoothing_start: float = 0.1         # eps of the first round; x0.3 per round down to ``smoothing``
    max_turn: float = 0.5                # rad per round
    ordered: bool = True                 # try the ordered starts first
    rotate: bool = True                  # rotations are variables (the scene's ``rotations``)
    periodic: tuple[bool, bool, bool] = (False, False, False)  # periodic axes of the cell
    target_fraction: float | None = None  # stop shrinking at this solid fraction
    draw: Callable[[np.random.Generator], FloatArray] | None = None  # orientations of random starts
    perturbations: int = 0               # perturb-and-recompress tasks after the starts
    perturbation: float = 0.3            # largest relative expansion of a perturbation


@dataclass
class OptimizeResult:
    """What :func:`optimise` found."""

    best: Layout | None
    status: str
    best_start: int
    history: list[dict[str, Any]] = field(default_factory=list)
    starts: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    stopped_by: str | None = None
    compile_seconds: float = 0.0         # kernels compiled or loaded before the clock started


def to_packing(bodies: Bodies, layout: Layout, phase: NDArray[np.int64], names: list[str],
               extras: dict[str, Any] | None = None,
               periodic: NDArray[np.bool_] | tuple[bool, bool, bool] = (False, False, False)) -> Packing:
    """A layout as a :class:`Packing` in the box ``[0, L]`` (centres wrapped into it on
    ``periodic`` axes)."""
    axes = np.asarray(periodic, dtype=bool)
    return Packing(
        box=np.array([np.zeros(3), layout.box]),
        periodic=axes.copy(),
        kind=bodies.kind.copy(),
        center=_wrapped(layout.centers, layout.box, axes)[0],
        rotation=bodies.packing_rotation(layout.rotations),
        dims=bodies.dims.copy(),
        phase=np.asarray(phase, dtype=np.int64),
        population_names=list(names),
        extras=dict(extras or {}),
    )


class _Stop:
    """Ctrl-C while optimising: the first one asks the run to stop after the current
    IPOPT iteration and keep the best so far; a second one interrupts at once.

    A flag rather than an exception, because an exception raised while numba
    compiles or IPOPT factorises can be swallowed on the way out.
    """

    def __init__(self) -> None:
        self.requested = False
        self.signal: str | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        import signal

        if self.requested:
            if signum == signal.SIGTERM:
                from rvegen.errors import Terminated

                raise Terminated("terminated (SIGTERM)")
            raise KeyboardInterrupt
        self.requested = True
        self.signal = signal.Signals(signum).name

    def __enter__(self) -> _Stop:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for number in (signal.SIGINT, signal.SIGTERM):
                self._previous[number] = signal.signal(number, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal

        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous = {}


class _NLP:
    """cyipopt's problem interface over a :class:`Round`; stops IPOPT at the deadline."""

    def __init__(self, rnd: Round, deadline: float, stop: _Stop):
        self.rnd = rnd
        self.deadline = deadline
        self.stop = stop
        self.iterations = 0

    def objective(self, x):
        return self.rnd.objective(x)

    def gradient(self, x):
        return self.rnd.gradient(x)

    def constraints(self, x):
        return self.rnd.constraints(x)

    def jacobian(self, x):
        return self.rnd.jacobian(x)

    def jacobianstructure(self):
        return self.rnd.jacobianstructure()

    def hessian(self, x, lagrange, obj_factor):
        return self.rnd.hessian(x, lagrange, obj_factor)

    def hessianstructure(self):
        return self.rnd.hessianstructure()

    def intermediate(self, *args):
        self.iterations = int(args[1])
        return time.perf_counter() < self.deadline and not self.stop.requested


def _wrapped(centers: FloatArray, box: FloatArray,
             periodic: NDArray[np.bool_]) -> tuple[FloatArray, NDArray[np.int64]]:
    """Centres brought into ``[0, L)`` on periodic axes, and the whole cells ``m`` they moved
    back by (``new = old - m L``)."""
    m = np.where(periodic, np.floor(centers / box), 0.0)
    new = centers - m * box
    over = periodic & (new >= box)  # rounding at the upper face
    new = np.where(over, new - box, new)
    m = m + over
    return np.where(periodic, np.maximum(new, 0.0), new), m.astype(np.int64)


def _rewrap(layout: Layout, known: dict, periodic: NDArray[np.bool_]) -> tuple[Layout, dict]:
    """Bring the centres back into the cell; carry the known planes with them.

    A pair ``(i, j, k)`` separates body ``i`` from the image ``c_j + k L``; after
    ``c -> c - m L`` it is ``(i, j, k + m_j - m_i)``, and its plane moves by ``-m_i L``.
    """
    if not periodic.any():
        return layout, known
    centers, m = _wrapped(layout.centers, layout.box, periodic)
    if not m.any():
        return layout, known
    moved = {}
    for (i, j, *k), (w, beta) in known.items():
        shift = tuple(int(v) for v in np.asarray(k) + m[j] - m[i])
        moved[(i, j, *shift)] = (w, beta - float(w @ (m[i] * layout.box)))
    return Layout(centers, layout.rotations, layout.box), moved


def _neighbours(layout: Layout, radius: FloatArray, delta: float,
                periodic: NDArray[np.bool_] | None = None) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Pairs whose bounding spheres are less than ``delta`` apart, and the image shift of the
    second body (``c_j + shift L``; zero without periodic axes)."""
    if periodic is not None and periodic.any():
        return _periodic_neighbours(layout, radius, delta, periodic)
    pairs = _closed_neighbours(layout, radius, delta)
    return pairs, np.zeros((pairs.shape[0], 3), dtype=np.int64)


def _periodic_neighbours(layout: Layout, radius: FloatArray, delta: float,
                         periodic: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    from rvegen.neighbours import neighbour_pairs

    c, box = layout.centers, layout.box
    cutoff = 2.0 * float(radius.max()) + delta
    first, second, separation = neighbour_pairs(c, np.array([np.zeros(3), box]), periodic, cutoff)
    image = c[first] - separation  # the image of ``second`` beside ``first``
    shift = np.where(periodic, np.rint((image - c[second]) / box), 0.0).astype(np.int64)
    gap = np.linalg.norm(separation, axis=1) - radius[first] - radius[second]
    keep = (gap < delta) & ~((first == second) & ~shift.any(axis=1))
    pairs = np.stack([first[keep], second[keep]], axis=1).astype(np.int64)
    shift = shift[keep]
    order = np.lexsort((shift[:, 2], shift[:, 1], shift[:, 0], pairs[:, 1], pairs[:, 0]))
    return pairs[order].reshape(-1, 2), shift[order].reshape(-1, 3)


def _closed_neighbours(layout: Layout, radius: FloatArray, delta: float) -> NDArray[np.int64]:
    from scipy.spatial import cKDTree

    n = layout.centers.shape[0]
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    tree = cKDTree(layout.centers)
    pairs = tree.query_pairs(2.0 * float(radius.max()) + delta, output_type="ndarray").astype(np.int64)
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pairs.sort(axis=1)
    d = np.linalg.norm(layout.centers[pairs[:, 1]] - layout.centers[pairs[:, 0]], axis=1)
    pairs = pairs[d - radius[pairs[:, 0]] - radius[pairs[:, 1]] < delta]
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order]


def _key(pair: NDArray[np.int64], shift: NDArray[np.int64]) -> tuple[int, ...]:
    return (int(pair[0]), int(pair[1]), *(int(v) for v in shift))


def _pair_margins(bodies: Bodies, layout: Layout, pairs: NDArray[np.int64], shifts: NDArray[np.int64],
                  eps: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Margins, plane normals and offsets of pairs whose second body is at ``c_j + shift L``,
    by ``kernel.pair_margins`` from the line of centres (the images as extra bodies)."""
    n = bodies.n
    c = layout.centers
    centers = np.r_[c, c[pairs[:, 1]] + shifts * layout.box]
    rotations = np.r_[layout.rotations, layout.rotations[pairs[:, 1]]]
    start = np.r_[bodies.body_feat_start, bodies.body_feat_start[pairs[:, 1]]]
    count = np.r_[bodies.body_feat_count, bodies.body_feat_count[pairs[:, 1]]]
    second = n + np.arange(pairs.shape[0], dtype=np.int64)
    d = centers[second] - c[pairs[:, 0]]
    norm = np.linalg.norm(d, axis=1)
    normals = np.where(norm[:, None] > 1e-12, d / np.maximum(norm, 1e-300)[:, None], [1.0, 0.0, 0.0])
    offsets = np.empty(pairs.shape[0])
    margin = kn.pair_margins(centers, rotations, bodies.feat_type, bodies.feat_params, bodies.feat_body,
                             start, count, pairs[:, 0], second, normals, offsets, eps, 200)
    return margin, normals, offsets


def _planes(bodies: Bodies, layout: Layout, pairs: NDArray[np.int64], shifts: NDArray[np.int64],
            known: dict[tuple[int, ...], tuple[FloatArray, float]],
            eps: float) -> tuple[FloatArray, FloatArray]:
    """Plane normals and offsets: kept for known pairs, found by margin ascent for new ones
    (a pair's second body at its image ``c_j + shift L``)."""
    q = pairs.shape[0]
    normals = np.empty((q, 3))
    offsets = np.empty(q)
    new = []
    for p in range(q):
        hit = known.get(_key(pairs[p], shifts[p]))
        if hit is not None:
            normals[p], offsets[p] = hit
        else:
            new.append(p)
    if new:
        idx = np.array(new, dtype=np.int64)
        _, normals[idx], offsets[idx] = _pair_margins(bodies, layout, pairs[idx], shifts[idx], eps)
    return normals, offsets


def _compress(bodies: Bodies, layout: Layout, opts: Options, delta: float, gap: float,
              safety: float, eps: float, min_volume: float,
              steps: int = 20) -> tuple[Layout, float]:
    """Shrink the layout as a whole: centres and free edges scaled by the smallest factor
    ``s`` that keeps every pair and wall clear; repeated while it gains.

    A pair with margin ``m`` along a plane normal ``n`` (the smoothed supports of
    ``kernel.pair_margins``, never less than the bodies' own) keeps a margin of at least
    ``m - (1 - s) n.(F d)`` when its relative position ``d`` (through its periodic image)
    becomes ``d - (1 - s) F d`` (``F`` the free axes), so ``s >= 1 - (m - gap) / n.(F d)``
    holds it at the gap. Pairs outside the list are more than ``delta`` apart and
    keep the gap for ``s >= (2 R + gap) / (2 R + delta + gap)``; a wall keeps each body's
    reach plus the gap; a target fraction is not passed. The dilute phase of a random
    start is thus crossed in a few cheap steps instead of many move-limited rounds. Returns
    the layout and the volume factor.
    """
    periodic = np.asarray(opts.periodic, dtype=bool)
    free = np.array([opts.base is None, opts.base is None, True])
    g = gap + 2.0 * safety
    r_max = float(bodies.radius.max())
    far = (2.0 * r_max + g) / (2.0 * r_max + delta + gap)
    start_volume = layout.volume
    for _ in range(steps):
        layout, _ = _rewrap(layout, {}, periodic)
        pairs, shifts = _neighbours(layout, bodies.radius, delta + gap, periodic)
        c, box = layout.centers, layout.box
        s = far
        if pairs.shape[0]:
            margin, normals, _ = _pair_margins(bodies, layout, pairs, shifts, eps)
            d = c[pairs[:, 1]] + shifts * box - c[pairs[:, 0]]
            along = np.einsum("ij,ij->i", normals, d * free)
            closing = along > 0  # a pair at the gap already that closes gives s > 1: no step
            if np.any(closing):
                s = max(s, float(np.max(1.0 - (margin[closing] - g) / along[closing])))
        walls = free & ~periodic
        if walls.any():
            reach = kn.axis_extents(layout.rotations, bodies.feat_type, bodies.feat_params,
                                    bodies.body_feat_start, bodies.body_feat_count, eps)
            for a in np.flatnonzero(walls):
                s = max(s, float(np.max((reach[:, a, 0] + g) / c[:, a])),
                        float(np.max((reach[:, a, 1] + g) / (box[a] - c[:, a]))))
        if min_volume:
            s = max(s, (min_volume / layout.volume) ** (1.0 / int(free.sum())))
        s = min(1.0, s + 1e-12)
        if s > 1.0 - 1e-4:
            break
        scale = np.where(free, s, 1.0)
        layout = Layout(c * scale, layout.rotations, box * scale)
    return layout, layout.volume / start_volume


def _round_inputs(bodies: Bodies, layout: Layout, known: dict, opts: Options, delta: float, gap: float,
                  eps: float, free: NDArray[np.bool_] | None = None) -> tuple[Layout, dict, Any, Any, Any, Any]:
    """A round's layout (centres back in the cell, known planes with them), its pairs within
    ``delta + gap`` (only those with a ``free`` body, when given), their image shifts and
    their planes."""
    periodic = np.asarray(opts.periodic, dtype=bool)
    layout, known = _rewrap(layout, known, periodic)
    pairs, shifts = _neighbours(layout, bodies.radius, delta + gap, periodic)
    if free is not None:
        keep = free[pairs[:, 0]] | free[pairs[:, 1]]
        pairs, shifts = pairs[keep].reshape(-1, 2), shifts[keep].reshape(-1, 3)
    normals, offsets = _planes(bodies, layout, pairs, shifts, known, eps)
    return layout, known, pairs, shifts, normals, offsets


def _solve_round(bodies: Bodies, layout: Layout, known: dict, opts: Options, delta: float,
                 gap: float, safety: float, deadline: float,
                 eps: float, stop: _Stop) -> tuple[Layout, dict, dict]:
    """One IPOPT round: pairs closer than ``delta + gap`` get planes, and centres move
    at most ``delta / (2 sqrt 3)`` per coordinate, so no other pair comes within the gap.

    In a periodic cell an edge's change moves the images too, by a multiple of the change
    that depends on how many cells apart a pair's bodies are. Edges then move at most as far
    as centres, and the result is checked: a pair outside the list whose bounding spheres
    have come within the gap must have a separating margin of at least the gap
    (``kernel.pair_margins``), or the round is rejected (and its move limit halved).
    """
    periodic = np.asarray(opts.periodic, dtype=bool)
    layout, known, pairs, shifts, normals, offsets = _round_inputs(bodies, layout, known, opts, delta, gap, eps)
    base = opts.base if opts.base is not None else (0.0, 0.0)
    move = delta / (2.0 * math.sqrt(3.0))
    box_move = min(move, 0.1 * float(layout.box.min())) if periodic.any() else math.inf
    min_volume = target_volume(bodies, opts)
    rnd = Round(bodies, opts.container, base, layout.centers, layout.rotations, layout.box,
                pairs, normals, offsets, gap + safety, move, opts.max_turn if opts.rotate else 0.0, eps,
                periodic=periodic, shifts=shifts, box_move=box_move, min_volume=min_volume)
    x, info, nlp = _ipopt(rnd, opts, safety, deadline, stop)
    ok, support_violation = _feasible(rnd, x, info, safety)
    centers, rot, box, w, beta = rnd.unpack(x)
    unlisted = 0
    if ok and periodic.any():
        unlisted = _unlisted_violations(bodies, Layout(centers, rot, box), pairs, shifts, gap, safety, eps,
                                        periodic)
        ok = unlisted == 0
    stats = {"status": int(info["status"]), "iterations": nlp.iterations, "pairs": int(pairs.shape[0]),
             "feasible": bool(ok), "violation": support_violation, "unlisted_violations": unlisted}
    if not ok:
        return layout, known, stats
    planes = {_key(pairs[p], shifts[p]): (w[p], float(beta[p])) for p in range(pairs.shape[0])}
    return Layout(centers, rot, box), planes, stats


def _ipopt(rnd: Round, opts: Options, safety: float, deadline: float,
           stop: _Stop) -> tuple[FloatArray, dict, _NLP]:
    """Solve one round with IPOPT from its start (the options in the module docstring)."""
    import cyipopt

    lo, hi = rnd.bounds()
    cl, cu = rnd.constraint_bounds()
    nlp = _NLP(rnd, deadline, stop)
    problem = cyipopt.Problem(n=rnd.nvar, m=rnd.m, problem_obj=nlp, lb=lo, ub=hi, cl=cl, cu=cu)
    for key, value in (("print_level", PRINT_LEVEL), ("sb", "yes"), ("tol", opts.tol),
                       ("constr_viol_tol", 0.1 * safety), ("acceptable_tol", 1e-5),
                       ("max_iter", opts.max_iter), ("mu_strategy", "adaptive"),
                       ("bound_relax_factor", 0.0), ("honor_original_bounds", "yes"),
                       ("bound_push", 1e-6), ("bound_frac", 1e-6), ("mumps_pivot_order", 6),
                       ("max_wall_time", min(max(deadline - time.perf_counter(), 0.05), 1e9))):
        problem.add_option(key, value)
    for key, value in EXTRA_OPTIONS.items():
        problem.add_option(key, value)
    if opts.hessian == "lbfgs":
        problem.add_option("hessian_approximation", "limited-memory")
        problem.add_option("limited_memory_initialization", "constant")
    x, info = problem.solve(rnd.x0())
    return x, info, nlp


def _feasible(rnd: Round, x: FloatArray, info: dict, safety: float) -> tuple[bool, float]:
    """IPOPT's point holds every support row to half the safety margin and every plane normal
    at unit length or more (a longer normal only makes its rows stricter)."""
    g = np.asarray(info["g"])
    q = rnd.pairs.shape[0]
    support = float(np.max(g[:rnd.m_support], initial=-np.inf))
    norm = float(np.max(g[rnd.m_support:rnd.m_support + q], initial=-np.inf))
    return bool(np.all(np.isfinite(x)) and support <= 0.5 * safety and norm <= 1e-9), support


#: a perturbation moves 1 to this many bodies to random free places (besides shaking them all)
RELOCATE = 4
#: perturbations in a row that find nothing better end a chain; the next task is a random start
PATIENCE = 10

#: bodies per window of a clearance sweep: a round of this size factorises in milliseconds
WINDOW_BODIES = 64


def _windows(layout: Layout, cut: float) -> list[NDArray[np.bool_]]:
    """The cell cut into a grid of windows at least ``cut`` wide holding at most about
    ``WINDOW_BODIES`` bodies each (between half that and that, where the cell is wide
    enough); each window's bodies.

    The widest windows are split first, one axis at a time, until there are
    ``n / WINDOW_BODIES`` of them. The same count on every axis, as before, gave windows
    of 125 bodies at n = 1,000 (2.5 rounded to 2 per axis) and 31 at n = 250, so the cost
    of a sweep jumped between sizes instead of growing with n.
    """
    box = layout.box
    wanted = layout.centers.shape[0] / WINDOW_BODIES
    k = np.ones(3, dtype=np.int64)
    while np.prod(k) < wanted:
        width = np.where(box / (k + 1) >= cut, box / k, 0.0)
        if not width.any():
            break
        k[int(np.argmax(width))] += 1
    cell = np.minimum(np.floor(np.mod(layout.centers, box) / (box / k)).astype(np.int64), k - 1)
    key = (cell[:, 0] * k[1] + cell[:, 1]) * k[2] + cell[:, 2]
    return [key == w for w in np.unique(key)]


def _relax(bodies: Bodies, layout: Layout, free: NDArray[np.bool_], opts: Options, delta: float,
           gap: float, safety: float, eps: float, deadline: float,
           stop: _Stop) -> tuple[Layout, float | None, int]:
    """A clearance round (``model.ClearanceRound``) of the ``free`` bodies at a fixed cell.

    Only free bodies move, at most ``delta / (2 sqrt 3)`` per coordinate, and only pairs
    within ``delta + gap`` with a free body get planes: as in :func:`_solve_round`, no other
    pair can come within the gap, and with the cell fixed no image moves. Returns the new
    layout and the clearance opened, or the layout and None when IPOPT's point is not
    feasible, and IPOPT's iterations.
    """
    periodic = np.asarray(opts.periodic, dtype=bool)
    layout, _, pairs, shifts, normals, offsets = _round_inputs(bodies, layout, {}, opts, delta, gap, eps, free)
    base = opts.base if opts.base is not None else (0.0, 0.0)
    move = delta / (2.0 * math.sqrt(3.0))
    rnd = ClearanceRound(bodies, opts.container, base, layout.centers, layout.rotations, layout.box,
                         pairs, normals, offsets, gap + safety, move, opts.max_turn if opts.rotate else 0.0,
                         eps, periodic=periodic, shifts=shifts, free=free, t_max=move)
    x, info, nlp = _ipopt(rnd, opts, safety, deadline, stop)
    ok, _ = _feasible(rnd, x, info, safety)
    if not ok:
        return layout, None, nlp.iterations
    centers, rot, _, _, _ = rnd.unpack(x)
    return Layout(centers, rot, layout.box), float(x[rnd.t_index]), nlp.iterations


def _grow_room(bodies: Bodies, layout: Layout, opts: Options, delta: float, gap: float, safety: float,
               eps: float, min_volume: float, deadline: float, stop: _Stop,
               info: dict[str, Any]) -> Layout:
    """Towards a target fraction: compress the layout as a whole, then open room window by
    window (clearance rounds), and again, until the target, the deadline, or no gain.

    A window's round involves only its bodies and their neighbours, so a sweep over the
    cell costs about n times a window's round, where one round over the whole cell costs
    a factorisation of a front as wide as the cell (docs/optimize.md).
    """
    cut = 2.0 * float(bodies.radius.max()) + delta + gap
    scale = float(np.median(bodies.radius))
    info.setdefault("sweeps", 0)
    info.setdefault("sweep_seconds", [])
    info.setdefault("window_rounds", 0)
    info.setdefault("window_iterations", 0)
    info.setdefault("compress_seconds", 0.0)
    for _ in range(opts.max_rounds):
        began = time.perf_counter()
        layout, factor = _compress(bodies, layout, opts, delta, gap, safety, eps, min_volume)
        info["compress_seconds"] += time.perf_counter() - began
        if layout.volume <= min_volume * (1.0 + 1e-6) or time.perf_counter() >= deadline or stop.requested:
            break
        opened = 0.0
        windows = _windows(layout, cut)
        for free in windows:
            if time.perf_counter() >= deadline or stop.requested:
                break
            new, clearance, iterations = _relax(bodies, layout, free, opts, delta, gap, safety, eps,
                                                deadline, stop)
            info["window_rounds"] += 1
            info["window_iterations"] += iterations
            if clearance is not None:
                layout, opened = new, max(opened, clearance)
        info["sweeps"] += 1
        info["windows"] = len(windows)
        info["sweep_seconds"].append(time.perf_counter() - began)
        if opened < 1e-6 * scale and factor > 1.0 - 1e-4:
            break  # neither the compression nor the windows gain: leave it to the rounds
    return layout


def perturb(bodies: Bodies, layout: Layout, opts: Options, rng: np.random.Generator, strength: float,
            delta: float, gap: float, safety: float, relocate: int = 0, name: str = "perturbed") -> Start:
    """A feasible neighbour of ``layout`` for perturb-and-recompress (monotonic basin hopping).

    The free edges and the centres are scaled by ``1 + strength`` about the origin, which
    opens every pair and wall without changing an orientation. Each body may then move by
    the room it got: half of its least margin to a neighbour within ``delta + gap`` (the
    margins of ``kernel.pair_margins``, so its neighbour's half is left to the neighbour),
    its margin to each wall, and ``delta / 2`` (a pair further apart than ``delta + gap``
    keeps the gap when both move that much). A random share of that room goes to a
    displacement in a uniformly random direction, the rest to a turn about a random axis
    (a turn by ``theta`` moves no point of the body further than ``theta`` times its
    bounding radius); with ``rotations = false`` all of it goes to the displacement. The
    result is feasible by construction; the caller certifies it anyway.
    """
    periodic = np.asarray(opts.periodic, dtype=bool)
    free = np.array([opts.base is None, opts.base is None, True])
    layout, _ = _rewrap(layout, {}, periodic)
    scale = np.where(free, 1.0 + strength, 1.0)
    c, box, rot = layout.centers * scale, layout.box * scale, layout.rotations
    wide = Layout(c, rot, box)
    g = gap + 2.0 * safety
    eps = opts.smoothing
    room = np.full(bodies.n, 0.5 * delta)
    pairs, shifts = _neighbours(wide, bodies.radius, delta + gap, periodic)
    if pairs.shape[0]:
        margin, _, _ = _pair_margins(bodies, wide, pairs, shifts, eps)
        half = np.maximum(0.5 * (margin - g), 0.0)
        np.minimum.at(room, pairs[:, 0], half)
        np.minimum.at(room, pairs[:, 1], half)
    walls = ~periodic
    if walls.any():
        reach = kn.axis_extents(rot, bodies.feat_type, bodies.feat_params, bodies.body_feat_start,
                                bodies.body_feat_count, eps)
        for a in np.flatnonzero(walls):
            room = np.minimum(room, np.maximum(c[:, a] - reach[:, a, 0] - g, 0.0))
            room = np.minimum(room, np.maximum(box[a] - c[:, a] - reach[:, a, 1] - g, 0.0))
    room *= 1.0 - 1e-6
    share = rng.uniform(0.0, 1.0, bodies.n) if opts.rotate else np.ones(bodies.n)
    direction = rng.normal(size=(bodies.n, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    centers = c + direction * (share * room)[:, None]
    rotations = rot.copy()
    if opts.rotate:
        axis = rng.normal(size=(bodies.n, 3))
        axis /= np.linalg.norm(axis, axis=1)[:, None]
        angle = (1.0 - share) * room / bodies.radius
        rotations = np.einsum("nij,njk->nik", _axis_angle(axis, angle), rot)
    for b in rng.permutation(bodies.n)[:relocate]:
        _relocate(bodies, centers, rotations, box, int(b), g, periodic, rng, opts.rotate)
    return Start(centers, rotations, box, name=name)


def _relocate(bodies: Bodies, centers: FloatArray, rotations: FloatArray, box: FloatArray, b: int,
              gap: float, periodic: NDArray[np.bool_], rng: np.random.Generator, rotate: bool,
              tries: int = 200) -> bool:
    """Move body ``b`` to a uniformly random place where its bounding sphere keeps ``gap``
    from every other bounding sphere (through the images) and from the walls, with a random
    orientation when ``rotate``; in place. False when ``tries`` places all failed."""
    from rvegen.optimize.starts import free_place, random_rotations

    r = bodies.radius
    lo = np.where(periodic, 0.0, r[b] + gap)
    hi = np.where(periodic, box, box - r[b] - gap)
    if np.any(hi <= lo):
        return False
    others = np.arange(bodies.n) != b
    p = free_place(centers[others], r[others] + r[b] + gap, lo, hi, box, periodic, rng, tries)
    if p is None:
        return False
    centers[b] = p
    if rotate:
        rotations[b] = random_rotations(1, rng)[0]
    return True


def _axis_angle(axis: FloatArray, angle: FloatArray) -> FloatArray:
    """Rotation matrices of ``angle`` about unit ``axis`` (Rodrigues)."""
    k = np.zeros((axis.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k -= np.transpose(k, (0, 2, 1))
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _unlisted_violations(bodies: Bodies, layout: Layout, pairs: NDArray[np.int64],
                         shifts: NDArray[np.int64], gap: float, safety: float, eps: float,
                         periodic: NDArray[np.bool_]) -> int:
    """Pairs outside the round's list that came closer than the gap (through any image)."""
    near, near_shift = _neighbours(layout, bodies.radius, gap + safety, periodic)
    listed = {_key(pairs[p], shifts[p]) for p in range(pairs.shape[0])}
    new = [p for p in range(near.shape[0]) if _key(near[p], near_shift[p]) not in listed]
    if not new:
        return 0
    idx = np.array(new, dtype=np.int64)
    margin, _, _ = _pair_margins(bodies, layout, near[idx], near_shift[idx], eps)
    return int(np.sum(margin < gap + 0.5 * safety))


#: the target row holds the volume this much (relative) above solid / target, so that
#: IPOPT's constraint tolerance (1e-8) never lets the fraction exceed the target
TARGET_MARGIN = 1e-7


def target_volume(bodies: Bodies, opts: Options) -> float:
    """The smallest cell volume a target fraction allows (0: no target)."""
    if not opts.target_fraction:
        return 0.0
    return float(bodies.volume.sum()) / opts.target_fraction * (1.0 + TARGET_MARGIN)


def compile_kernels() -> float:
    """Compile, or load from numba's cache, every kernel a round and the certificate use.

    Run on two small bodies (an ellipsoid and a truncated cone) before the clock of
    ``time_limit`` starts, so that the limit buys the same optimisation on a machine whose
    numba cache is cold as on one whose cache is warm: on a fresh machine the first round
    had spent its whole 8 s share compiling, and the packing depended on that. Returns the
    seconds it took.
    """
    from rvegen.packing import ELLIPSOID, TRUNCATED_CONE
    from rvegen.verify import certify_bodies

    clock = time.perf_counter()
    bodies = Bodies.build(np.array([ELLIPSOID, TRUNCATED_CONE]),
                          np.array([[1.5, 1.0, 0.8], [1.0, 0.5, 1.0]]), 0.1)
    opts = Options(starts=1, max_iter=3)
    start = random_start(bodies, 0.0, "cuboid", None, np.random.default_rng(0))
    scale = float(np.median(bodies.radius))
    layout, _, _ = _solve_round(bodies, start, {}, opts, scale, 0.0, 1e-7 * scale, math.inf, 0.1, _Stop())
    certify_bodies(to_packing(bodies, layout, np.zeros(2, dtype=np.int64), ["warm-up"]))
    return time.perf_counter() - clock


def optimise(bodies: Bodies, opts: Options,
             certify: Callable[[Layout], tuple[bool, str]],
             on_best: Callable[[Layout, dict[str, Any]], None] | None = None,
             progress: Callable[[int, int, float | None, str], None] | None = None,
             history: list[dict[str, Any]] | None = None,
             extra_starts: list[Start] | None = None) -> OptimizeResult:
    """Multistart: ordered starts first, then random ones; rounds of IPOPT from each; then
    ``opts.perturbations`` perturb-and-recompress tasks from the best so far (:func:`perturb`).

    ``extra_starts`` are tried before the others (each counts as one of
    ``opts.starts``). ``certify(layout)`` returns ``(ok, message)`` from the independent check;
    ``on_best(layout, info)`` is called whenever a better certified layout is
    found; ``progress(k, K, best_volume, phase)`` reports on the way.
    """
    compiling = compile_kernels()
    started = time.perf_counter()
    rng = np.random.default_rng(opts.seed)
    scale = float(np.median(bodies.radius))
    delta = opts.neighbour_factor * scale
    safety = 1e-7 * scale
    gap = opts.gap
    result = OptimizeResult(None, "no start", -1, history if history is not None else [])
    ordered = list(extra_starts or [])
    min_volume = target_volume(bodies, opts)
    periodic = np.asarray(opts.periodic, dtype=bool)
    # lattices only where the scene asks for the smallest box: a target fraction keeps the
    # randomness of its start, and drawn orientations are not a lattice's
    if opts.ordered and not min_volume and opts.draw is None:
        ordered += ordered_starts(bodies, gap, opts.container, opts.base)
    total = max(opts.starts, 1)
    tasks = total + opts.perturbations
    reached = False
    chain: dict[str, Any] = {"best": None, "failures": 0}  # perturb-and-recompress: its best so far

    def consider(layout: Layout, k: int, what: str) -> bool:
        ok, message = certify(layout)
        entry = {"start": k, "phase": what, "volume": layout.volume, "certified": ok,
                 "time": time.perf_counter() - started}
        if not ok:
            entry["failure"] = message
        result.history.append(entry)
        if ok and (result.best is None or layout.volume < result.best.volume * (1 - 1e-12)):
            result.best, result.best_start = layout, k
            if on_best is not None:
                on_best(layout, entry)
        return ok

    def perturbed(m: int) -> Start | None:
        """The chain's best layout, expanded and shaken (:func:`perturb`); the expansion is
        halved until the independent check certifies it (None after four tries)."""
        assert chain["best"] is not None
        strength = float(rng.uniform(0.5, 1.0)) * opts.perturbation
        for _ in range(4):
            candidate = perturb(bodies, chain["best"], opts, rng, strength, delta, gap, safety,
                                relocate=int(rng.integers(1, RELOCATE + 1)), name=f"perturbed {m}")
            if certify(candidate)[0]:
                return candidate
            strength *= 0.5
        return None

    def descend(layout: Layout, k: int, info: dict[str, Any], deadline: float, eps: float,
                stop: _Stop) -> Layout:
        """From a certified layout: compress, open room towards a target, then rounds until
        they gain less than ``round_tol`` (or the deadline, or ``max_rounds``)."""
        known: dict = {}
        step_delta = delta
        layout, factor = _compress(bodies, layout, opts, delta, gap, safety, eps, min_volume)
        info["compressed"] = factor
        if min_volume:
            layout = _grow_room(bodies, layout, opts, delta, gap, safety, opts.smoothing, min_volume,
                                deadline, stop, info)
        for _ in range(opts.max_rounds):
            if min_volume and layout.volume <= min_volume * (1.0 + 1e-6):
                info["target_reached"] = True
                break
            if time.perf_counter() >= deadline:
                info["cut_by_time_limit"] = True
                break
            if step_delta < 1e-6 * scale or stop.requested:
                break
            before = layout.volume
            new, planes, stats = _solve_round(bodies, layout, known, opts, step_delta, gap,
                                              safety, deadline, eps, stop)
            info["rounds"] += 1
            info["iterations"] += stats["iterations"]
            if not stats["feasible"] or new.volume > before * (1 + 1e-12):
                info["rejected_rounds"] += 1
                if stats["unlisted_violations"]:
                    info["rejected_for_unlisted_pairs"] = info.get("rejected_for_unlisted_pairs", 0) + 1
                step_delta *= 0.5
                continue
            layout, known = new, planes
            result.history.append({"start": k, "phase": "round", "volume": layout.volume,
                                   "time": time.perf_counter() - started, "smoothing": eps,
                                   "iterations": stats["iterations"], "pairs": stats["pairs"]})
            if eps > opts.smoothing:
                eps = max(0.3 * eps, opts.smoothing)  # smaller supports: still feasible
            elif (before - layout.volume) < opts.round_tol * before:
                break
        return layout

    with _Stop() as stop:
        try:
            for k in range(tasks):
                if stop.requested or reached:
                    break
                now = time.perf_counter()
                remaining = opts.time_limit - (now - started)
                if remaining <= 0:
                    result.status = "time limit"
                    break
                deadline = now + remaining / (tasks - k)
                start: Start | None = None
                shaken = False
                name = f"random {k + 1}"
                if k < min(total, len(ordered)):
                    start = ordered[k]
                elif k >= total:
                    name = f"restart {k - total + 1}"
                    if chain["best"] is None or chain["failures"] >= PATIENCE:
                        chain.update(best=None, failures=0)  # a fresh random start begins a new chain
                    else:
                        start = perturbed(k - total + 1)
                        shaken = start is not None
                        if start is None:
                            chain.update(best=None, failures=0)  # no certified neighbour: start afresh
                if start is None:
                    start = random_start(bodies, gap, opts.container, opts.base, rng, name=name,
                                         rotate=opts.rotate, periodic=periodic, draw=opts.draw,
                                         min_volume=min_volume)
                layout: Layout = start
                if progress is not None:
                    progress(k, tasks, None if result.best is None else result.best.volume, start.name)
                info: dict[str, Any] = {"start": k, "name": start.name, "start_volume": layout.volume,
                                        "rounds": 0, "iterations": 0, "rejected_rounds": 0}
                if not consider(layout, k, "start"):
                    info["status"] = "start not certified"
                    result.starts.append(info)
                    continue
                # a shaken layout is feasible at the final smoothing, not necessarily at a coarser one
                eps = opts.smoothing if shaken else max(opts.smoothing_start, opts.smoothing)
                layout = descend(layout, k, info, deadline, eps, stop)
                info["end_volume"] = layout.volume
                info["certified"] = consider(layout, k, "result")
                if k + 1 == total:
                    chain.update(best=result.best, failures=0)  # the chains begin at the starts' best
                elif k >= total and info["certified"]:
                    if chain["best"] is None or layout.volume < chain["best"].volume * (1 - 1e-9):
                        chain.update(best=layout, failures=0)
                    else:
                        chain["failures"] += 1
                reached = bool(info.get("target_reached") and info["certified"])
                info["seconds"] = time.perf_counter() - now
                result.starts.append(info)
            else:
                result.status = "done"
            if reached:
                result.status = "target reached"
        except KeyboardInterrupt:
            result.status = "interrupted"
        if stop.requested:
            result.status = "interrupted"
            result.stopped_by = stop.signal
    if result.status == "done" and any(info.get("cut_by_time_limit") for info in result.starts):
        result.status = "time limit"  # the last start ran out of its share of the time
    if result.best is None and result.status == "done":
        result.status = "no certified layout"
    elif min_volume and result.status == "done":
        result.status = "target not reached"  # the densest certified packing found is kept
    result.seconds = time.perf_counter() - started
    result.compile_seconds = compiling
    return result
