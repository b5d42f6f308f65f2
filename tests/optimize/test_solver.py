"""The optimiser: known optima, hard cases, never worse than its start, Ctrl-C and reproducibility."""

import math

import numpy as np
import pytest

from rvegen.optimize.model import Bodies
from rvegen.optimize.solver import Layout, Options, optimise, to_packing
from rvegen.optimize.starts import Start, ordered_starts, random_start
from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE
from rvegen.verify import certify_bodies
from tests.optimize.support import bodies_to_pack


def run(kind, dims, **options):
    bodies, phase, certify = bodies_to_pack(kind, dims)

    # no time limit in effect (a run ends when its starts are done), so that what a test
    # asserts never depends on the machine's speed
    defaults = dict(starts=2, seed=0)
    defaults.update(options)
    extra = defaults.pop("extra", None)
    opts = Options(**defaults)
    result = optimise(bodies, opts, certify, extra_starts=extra)
    return bodies, result, phase


def check(bodies, result, phase):
    """The result is certified by the independent check, finite, and its volume is the box's."""
    assert result.best is not None, result.status
    assert np.all(np.isfinite(result.best.centers)) and np.all(np.isfinite(result.best.rotations))
    certificate = certify_bodies(to_packing(bodies, result.best, phase, ["all"]))
    assert certificate.ok, certificate.failures
    return result.best


@pytest.mark.parametrize("n, side, starts", [(2, 1 + 1 / math.sqrt(3), 2), (5, 1 + 2 / math.sqrt(5), 3),
                                             (8, 2.0, 1)])
def test_unit_spheres_in_the_smallest_cube(n, side, starts):
    bodies, result, phase = run([SPHERE] * n, [[0.5] * 3] * n, container="cube", starts=starts)
    best = check(bodies, result, phase)
    assert np.allclose(best.box, best.box[0])
    assert best.box[0] == pytest.approx(side, rel=2e-6)


@pytest.mark.parametrize("kind, dims, volume", [
    (SPHERE, [1.0, 1.0, 1.0], 8.0),
    (ELLIPSOID, [5.0, 3.0, 2.0], 8 * 30.0),
    (TRUNCATED_CONE, [1.2, 1.0, 3.0], 2.4 * 2.4 * 3.0),
])
def test_one_object_gets_its_own_smallest_box(kind, dims, volume):
    bodies, result, phase = run([kind], [dims], starts=2)
    best = check(bodies, result, phase)
    # smoothing holds a base up to r * eps short of a face: 2 r eps on the height
    slack = 1.0 + 3 * 1e-2 * (max(dims) if kind == TRUNCATED_CONE else 1e-4)
    assert volume * (1 - 1e-6) <= best.volume <= volume * slack


def test_two_identical_spheroids_lie_side_by_side():
    bodies, result, phase = run([ELLIPSOID] * 2, [[5, 3, 3]] * 2, starts=2)
    best = check(bodies, result, phase)
    assert best.volume == pytest.approx(10 * 6 * 12, rel=1e-4)


def test_two_cones_stacked_base_to_base_end_certified():
    # the disc support is not smooth where the plane is parallel to a base
    bodies, result, phase = run([TRUNCATED_CONE] * 2, [[1.0, 0.5, 2.0]] * 2, starts=2)
    best = check(bodies, result, phase)
    assert best.volume <= 2.0 * 2.0 * 4.0 * 1.05  # no worse than two stacked bounding boxes


@pytest.mark.parametrize("kind, dims", [
    (ELLIPSOID, [[5.0, 0.5, 0.5]] * 6),          # needles, a/b = 10
    (TRUNCATED_CONE, [[0.6, 0.6, 2.0]] * 6),     # cylinders
    (TRUNCATED_CONE, [[0.8, 1e-6, 2.0]] * 6),    # a tip radius near zero
])
def test_hard_shapes_finish_certified(kind, dims):
    bodies, result, phase = run([kind] * len(dims), dims, starts=2)
    best = check(bodies, result, phase)
    assert best.volume <= result.starts[result.best_start]["start_volume"]


def test_one_large_ellipsoid_among_spheres_twenty_times_smaller():
    kind = [ELLIPSOID] + [SPHERE] * 12
    dims = [[4.0, 4.0, 2.0]] + [[0.2, 0.2, 0.2]] * 12
    bodies, result, phase = run(kind, dims, starts=2)
    check(bodies, result, phase)


def test_a_start_with_all_objects_coincident_is_refused_and_others_are_used():
    bodies = Bodies.build(np.array([ELLIPSOID] * 4), np.array([[2.0, 1.0, 1.0]] * 4), 0.1)
    rotations = bodies.internal_rotation(np.broadcast_to(np.eye(3), (4, 3, 3)))
    piled = Start(np.full((4, 3), 5.0), rotations, np.full(3, 10.0), name="piled up")
    bodies, result, phase = run([ELLIPSOID] * 4, [[2.0, 1.0, 1.0]] * 4, starts=2,
                                extra=[piled])
    check(bodies, result, phase)
    assert result.starts[0]["name"] == "piled up" and result.starts[0]["status"] == "start not certified"


def test_never_worse_than_the_best_start_and_history_is_monotone():
    kind = [TRUNCATED_CONE] * 6
    dims = [[1.2, 1.0, 3.0]] * 2 + [[0.6, 0.5, 2.0]] * 4
    bodies, result, phase = run(kind, dims, starts=2)
    best = check(bodies, result, phase)
    certified_starts = [h["volume"] for h in result.history if h["phase"] == "start" and h["certified"]]
    assert best.volume <= min(certified_starts)
    for k in {h["start"] for h in result.history}:
        rounds = [h["volume"] for h in result.history if h["start"] == k and h["phase"] == "round"]
        # the history stores l*w*h recomputed from the edges; an accepted round equal to
        # the one before can differ from it in the last bit (1.5e-16 relative seen)
        assert all(b <= a * (1.0 + 1e-12) for a, b in zip(rounds, rounds[1:]))


def test_gap_is_kept_between_bodies_and_to_the_box():
    gap = 0.2
    bodies, result, phase = run([ELLIPSOID] * 3, [[2.0, 1.0, 1.0]] * 3, gap=gap, starts=1)
    best = check(bodies, result, phase)
    # grown by half the gap, the bodies still pass the certificate (and touch nothing)
    packing = to_packing(bodies, best, phase, ["all"])
    packing.dims = packing.dims + 0.5 * gap * 0.999
    packing.center = packing.center  # same centres
    grown = certify_bodies(packing)
    assert grown.checks["no_overlap"], grown.failures
    shrunk_box = to_packing(bodies, best, phase, ["all"])
    shrunk_box.box = shrunk_box.box + np.array([[1, 1, 1], [-1, -1, -1]]) * gap * 0.999
    assert certify_bodies(shrunk_box).checks["inside"]


def test_fixed_base_keeps_its_base():
    bodies, result, phase = run([ELLIPSOID] * 4, [[2.0, 1.0, 1.0]] * 4, container="base", base=(4.5, 4.5),
                                starts=1)
    best = check(bodies, result, phase)
    assert best.box[:2].tolist() == [4.5, 4.5]


def test_without_rotations_the_orientations_stay_aligned():
    bodies, result, phase = run([ELLIPSOID] * 3, [[2.0, 1.0, 1.0]] * 3, rotate=False, starts=2)
    best = check(bodies, result, phase)
    rot = bodies.packing_rotation(best.rotations)
    assert np.allclose(np.abs(rot), np.round(np.abs(rot)), atol=1e-12)  # axis permutations only


def test_interrupt_keeps_the_best_so_far():
    bodies = Bodies.build(np.array([SPHERE] * 3), np.full((3, 3), 0.5), 0.1)
    phase = np.zeros(3, dtype=np.int64)
    seen = []

    def certify(layout):
        return certify_bodies(to_packing(bodies, layout, phase, ["all"])).ok, ""

    def progress(k, total, best, name):
        if k == 1:
            raise KeyboardInterrupt

    result = optimise(bodies, Options(starts=3), certify,
                      on_best=lambda layout, entry: seen.append(layout.volume), progress=progress)
    assert result.status == "interrupted"
    assert result.best is not None and seen and result.best.volume == seen[-1]


def test_same_seed_same_packing():
    a = run([ELLIPSOID] * 3, [[2.0, 1.0, 1.0]] * 3, starts=2, ordered=False)[1].best
    b = run([ELLIPSOID] * 3, [[2.0, 1.0, 1.0]] * 3, starts=2, ordered=False)[1].best
    assert np.array_equal(a.centers, b.centers) and np.array_equal(a.box, b.box)


def test_rounds_bound_each_start_and_the_clock_starts_after_compiling():
    """``rounds`` is a budget that gives the same packing on any machine; ``time_limit``
    counts optimisation only, so a cold numba cache buys no less of it."""
    bodies, result, phase = run([ELLIPSOID] * 3, [[2.0, 1.0, 1.0]] * 3, starts=2, ordered=False,
                                max_rounds=2)
    check(bodies, result, phase)
    assert all(info["rounds"] <= 2 for info in result.starts)
    assert result.compile_seconds > 0.0
    again = run([ELLIPSOID] * 3, [[2.0, 1.0, 1.0]] * 3, starts=2, ordered=False, max_rounds=2)[1]
    assert np.array_equal(again.best.centers, result.best.centers)


def test_ordered_starts_are_feasible_and_dense():
    bodies = Bodies.build(np.array([ELLIPSOID] * 100), np.array([[5.0, 3.0, 3.0]] * 100), 0.1)
    start = ordered_starts(bodies, 0.0, "cuboid", None)[0]
    layout = Layout(start.centers, start.rotations, start.box)
    assert certify_bodies(to_packing(bodies, layout, np.zeros(100, int), ["s"])).ok
    assert bodies.volume.sum() / start.volume > 0.55  # beats the aligned simple cubic lattice's 0.524
    cones = Bodies.build(np.array([TRUNCATED_CONE] * 12), np.array([[1.2, 1.0, 3.0]] * 12), 0.1)
    for s in ordered_starts(cones, 0.1, "cube", None) + [random_start(cones, 0.1, "cuboid", None,
                                                                     np.random.default_rng(0))]:
        layout = Layout(s.centers, s.rotations, s.box)
        assert certify_bodies(to_packing(cones, layout, np.zeros(12, int), ["c"])).ok
