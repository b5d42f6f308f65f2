"""Periodic cells for the optimiser: images, a target fraction, orientation laws.

Packings are checked here without the code that made them: spheres by every image's
centre distance, ellipsoids by surface samples that must lie outside every other body
(and its images), orientations by the bodies' own axes.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rvegen.analysis import analyse_bodies, nearest_surface_distances
from rvegen.optimize.model import Bodies
from rvegen.optimize.solver import Options, optimise, to_packing
from rvegen.orientation import OrientationLaw, draw_rotations, orientation_tensor
from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE, Packing
from rvegen.verify import certify_bodies
from tests.optimize.support import bodies_to_pack


def _run(kind, dims, **options):
    periodic = options.get("periodic", (False, False, False))
    bodies, phase, certify = bodies_to_pack(kind, dims, periodic)

    opts = Options(**{"starts": 2, "time_limit": 3600.0, "seed": 1, **options})  # never the limit
    result = optimise(bodies, opts, certify)
    assert result.best is not None, result.status
    return bodies, result, to_packing(bodies, result.best, phase, ["all"], periodic=periodic)


def _shifts(packing: Packing, reach: int = 1):
    axes = [range(-reach, reach + 1) if p else (0,) for p in packing.periodic]
    return [np.array(k) * packing.size for k in itertools.product(*axes)]


def _nearest_centre_distance(packing: Packing) -> float:
    """The smallest centre distance over every pair and every image (a body and its own
    images too), by brute force."""
    c = packing.center
    nearest = math.inf
    for shift in _shifts(packing):
        d = np.linalg.norm(c[:, None] - c[None] - shift, axis=2)
        if not shift.any():
            np.fill_diagonal(d, np.inf)
        nearest = min(nearest, float(d.min()))
    return nearest


def test_spheres_in_a_periodic_cube_meet_their_images():
    _, result, packing = _run([SPHERE] * 8, [[1.0] * 3] * 8, container="cube", periodic=(True, True, True))
    c, size = packing.center, packing.size
    nearest = _nearest_centre_distance(packing)
    assert nearest >= 2.0 * (1 - 1e-6)
    assert np.all((c >= 0) & (c < size))
    assert np.any((c < 1.0) | (c > size - 1.0)), "no sphere crosses a face: the cell is not periodic"
    assert float(np.prod(size)) < 8 * 2.0**3  # denser than the simple cubic 2 x 2 x 2 lattice
    walled = Packing(packing.box, np.zeros(3, bool), packing.kind, c, packing.rotation, packing.dims,
                     packing.phase, packing.population_names)
    assert not certify_bodies(walled).checks["inside"]  # the same layout with walls crosses them


def _ellipsoid_samples(packing: Packing, b: int, count: int = 600) -> np.ndarray:
    rng = np.random.default_rng(b)
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    return packing.center[b] + (u * packing.dims[b]) @ packing.rotation[b].T


def _inside_ellipsoid(points: np.ndarray, centre, rotation, axes) -> np.ndarray:
    local = (points - centre) @ rotation / axes
    return np.einsum("ij,ij->i", local, local) < 1.0 - 1e-9


def _sampled_overlaps(packing: Packing) -> int:
    """Surface samples of each ellipsoid inside any other (or any image of itself)."""
    hits = 0
    radius = packing.dims.max(axis=1)
    for a, b in itertools.product(range(packing.n), repeat=2):
        for shift in _shifts(packing, 2):
            if a == b and not shift.any():
                continue
            centre = packing.center[b] + shift
            if np.linalg.norm(centre - packing.center[a]) > radius[a] + radius[b]:
                continue
            points = _ellipsoid_samples(packing, a)
            hits += int(_inside_ellipsoid(points, centre, packing.rotation[b], packing.dims[b]).sum())
    return hits


def test_a_target_fraction_is_reached_and_not_passed():
    count, target, gap = 10, 0.25, 0.05
    _, result, packing = _run([ELLIPSOID] * count, [[3.0, 1.0, 1.0]] * count, container="cube",
                              periodic=(True, True, True), gap=gap, target_fraction=target)
    assert result.status == "target reached"
    solid = count * 4.0 / 3.0 * math.pi * 3.0
    fraction = solid / float(np.prod(packing.size))
    assert target * (1 - 1e-6) <= fraction <= target
    assert _sampled_overlaps(packing) == 0
    assert nearest_surface_distances(packing).min() >= gap * (1 - 1e-6)
    metrics = analyse_bodies(packing, 0.02)
    assert metrics["volume_fraction"] == pytest.approx(fraction)
    assert np.trace(metrics["orientation_tensor"]["all"]) == pytest.approx(1.0)


def test_a_target_beyond_reach_keeps_the_densest_certified_packing():
    _, result, packing = _run([SPHERE] * 4, [[1.0] * 3] * 4, container="cube", periodic=(True, True, True),
                              target_fraction=0.9, starts=2, max_rounds=15)
    assert result.status == "target not reached"
    fraction = 4 * 4.0 / 3.0 * math.pi / float(np.prod(packing.size))
    assert fraction < 0.7405  # no packing of spheres is denser than fcc
    volumes = [h["volume"] for h in result.history if h.get("certified")]
    assert float(np.prod(packing.size)) == pytest.approx(min(volumes))
    assert certify_bodies(packing).ok


def _cone_reach(packing: Packing, axis: int) -> np.ndarray:
    """Each cone's reach from its centre along +-e_axis: the farther rim of its two discs."""
    a = packing.rotation[:, axis, 2]  # the cone axis' component along e_axis
    r1, r2, h = packing.dims.T
    lateral = np.sqrt(np.maximum(0.0, 1.0 - a**2))
    return np.maximum(np.abs(0.5 * h * a) + np.maximum(r1, r2) * lateral, 0.0)


def test_cones_in_a_cell_periodic_in_x_and_y_keep_their_walls_in_z():
    dims = [[1.0, 0.6, 1.5]] * 6
    _, result, packing = _run([TRUNCATED_CONE] * 6, dims, periodic=(True, True, False), gap=0.02)
    certificate = certify_bodies(packing)
    assert certificate.ok, certificate.failures
    c, size = packing.center, packing.size
    reach_z = _cone_reach(packing, 2)
    assert np.all(c[:, 2] - reach_z >= 0.02 * (1 - 1e-6))  # the walls and their gap
    assert np.all(c[:, 2] + reach_z <= size[2] - 0.02 * (1 - 1e-6))
    crossing = [np.any((c[:, k] < _cone_reach(packing, k)) | (c[:, k] > size[k] - _cone_reach(packing, k)))
                for k in (0, 1)]
    assert any(crossing), "no cone crosses an x or y face: the cell is not periodic"


@pytest.mark.parametrize("axis", [(1.0, 1.0, 0.0), (0.0, 0.0, 1.0)])
def test_rotations_off_keeps_the_drawn_orientations(axis):
    law = OrientationLaw("aligned", tuple(np.array(axis) / np.linalg.norm(axis)), 0.0)
    kind, dims = [ELLIPSOID] * 6, [[2.5, 1.0, 1.0]] * 6
    bodies = Bodies.build(np.array(kind), np.array(dims), 0.1)

    def draw(rng):
        return bodies.internal_rotation(draw_rotations(law, ELLIPSOID, np.array(dims[0]), 6, rng))

    _, result, packing = _run(kind, dims, periodic=(True, True, True), rotate=False, draw=draw,
                              target_fraction=0.2)
    p = packing.rotation[:, :, 0]  # the spheroid's axis: body x
    assert np.allclose(np.abs(p @ np.array(law.axis)), 1.0, atol=1e-9)
    assert np.allclose(orientation_tensor(packing.kind, packing.dims, packing.rotation),
                       np.outer(law.axis, law.axis), atol=1e-9)


@pytest.mark.parametrize("law", ["random", "aligned", "cone", "fisher", "planar"])
def test_orientation_laws_have_their_statistics(law):
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    spread = 20.0
    count = 100000
    rotations = draw_rotations(OrientationLaw(law, tuple(axis), spread if law in ("cone", "fisher") else 0.0),
                               TRUNCATED_CONE, np.array([1.0, 0.5, 2.0]), count, np.random.default_rng(5))
    assert np.allclose(np.einsum("nji,njk->nik", rotations, rotations), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(rotations), 1.0)
    p = rotations[:, :, 2]  # a cone's axis: body z
    cos_t = p @ axis
    tensor = p.T @ p / count
    if law == "random":
        assert np.allclose(tensor, np.eye(3) / 3, atol=0.006)
    elif law == "aligned":
        assert np.allclose(cos_t, 1.0)
    elif law == "cone":
        alpha = math.radians(spread)
        assert cos_t.min() >= math.cos(alpha) - 1e-12
        assert cos_t.mean() == pytest.approx((1 + math.cos(alpha)) / 2, abs=2e-3)
    elif law == "fisher":
        kappa = 1.0 / math.radians(spread) ** 2
        assert cos_t.mean() == pytest.approx(1 / math.tanh(kappa) - 1 / kappa, abs=2e-3)
    else:
        assert np.allclose(cos_t, 0.0, atol=1e-12)
        assert np.allclose(tensor, (np.eye(3) - np.outer(axis, axis)) / 2, atol=0.006)


def _two(centres, box, periodic, kind=SPHERE, dims=(1.0, 1.0, 1.0), rotation=None):
    n = len(centres)
    return Packing(np.array([[0, 0, 0], box], dtype=float), np.array(periodic), np.full(n, kind),
                   np.array(centres, dtype=float),
                   np.array(rotation if rotation is not None else [np.eye(3)] * n),
                   np.array([dims] * n, dtype=float), np.zeros(n, dtype=np.int64), ["all"])


def test_the_certificate_sees_overlaps_through_a_face_and_with_a_bodys_own_image():
    across = _two([[0.5, 3.0, 3.0], [5.6, 3.0, 3.0]], [6.0, 6.0, 6.0], [True, True, True])
    c = certify_bodies(across)
    assert not c.checks["no_overlap"]  # 0.9 apart through the x face, radius 1 each
    assert certify_bodies(_two([[0.5, 3.0, 3.0], [4.4, 3.0, 3.0]], [6.0, 6.0, 6.0], [True, True, True])).ok
    long = dict(kind=ELLIPSOID, dims=(3.0, 1.0, 1.0))
    assert not certify_bodies(_two([[2.0, 2.0, 2.0]], [5.9, 4.0, 4.0], [True, True, True], **long)).ok
    assert certify_bodies(_two([[2.0, 2.0, 2.0]], [6.1, 4.0, 4.0], [True, True, True], **long)).ok
    outside = _two([[6.0, 3.0, 3.0]], [6.0, 6.0, 6.0], [True, True, True])
    assert not certify_bodies(outside).checks["inside"]  # a centre belongs in [0, L)


def test_nearest_surface_distance_through_an_image_is_exact():
    packing = _two([[0.5, 3.0, 3.0], [4.0, 3.0, 3.0]], [6.0, 6.0, 6.0], [True, True, True])
    assert nearest_surface_distances(packing) == pytest.approx([0.5, 0.5], abs=1e-9)
    spheroids = _two([[1.0, 1.0, 1.0], [1.0, 1.0, 4.3]], [10.0, 10.0, 10.0], [False] * 3,
                     kind=ELLIPSOID, dims=(3.0, 1.0, 1.0))
    assert nearest_surface_distances(spheroids) == pytest.approx([1.3, 1.3], abs=1e-6)


@pytest.mark.parametrize(("table", "entry"), [
    ({"orientation": "cone"}, "population.0.spread"),
    ({"orientation": "cone", "spread": 100.0}, "population.0.spread"),
    ({"orientation": "aligned", "spread": 5.0}, "population.0.spread"),
    ({"orientation": "aligned", "axis": [0.0, 0.0, 0.0]}, "population.0.axis"),
    ({"orientation": "random", "axis": [0.0, 0.0, 1.0]}, "population.0.axis"),
])
def test_a_bad_orientation_names_its_entry(table, entry):
    from rvegen.errors import SceneError
    from rvegen.scene import parse_scene

    raw = {"container": {"shape": "cube", "periodic": [True, True, True]},
           "population": [{"shape": "ellipsoid", "semi_axes": [2.0, 1.0, 1.0], "count": 2, **table}],
           "packing": {"method": "optimize"}}
    with pytest.raises(SceneError) as caught:
        parse_scene(raw)
    assert caught.value.entry == entry


def test_a_periodic_composite_scene_runs_end_to_end(tmp_path):
    """``rvegen run``: a periodic cell at a target fraction, fibres spread about z; the packing
    file says periodic, and metrics.json has the fraction, orientations and distances."""
    import json

    from rvegen.cli import main
    from rvegen.packing import load_packing

    scene = tmp_path / "composite.toml"
    scene.write_text("""
[container]
shape = "cuboid"
periodic = [true, true, true]
[[population]]
name = "fibres"
shape = "ellipsoid"
semi_axes = [2.5, 1.0, 1.0]
count = 8
orientation = "cone"
spread = 15.0
[packing]
method = "optimize"
seed = 4
starts = 2
time_limit = 600
gap = 0.05
target_fraction = 0.2
rotations = false
""")
    assert main(["run", str(scene), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    packing = load_packing(tmp_path / "out" / "packing.npz")
    assert packing.periodic.all() and metrics["certificate"]["ok"]
    assert metrics["solver_status"] == "target reached"
    assert 0.2 * (1 - 1e-6) <= metrics["volume_fraction"] <= 0.2
    cos_t = packing.rotation[:, 2, 0]  # the fibre axis (body x) against z
    assert np.all(np.abs(cos_t) >= math.cos(math.radians(15.0)) - 1e-9)
    tensor = np.array(metrics["orientation_tensor"]["fibres"])
    assert tensor[2, 2] >= math.cos(math.radians(15.0)) ** 2 - 1e-9
    assert metrics["nearest_surface_distance"]["min"] >= 0.05 * (1 - 1e-6)


def test_a_periodic_base_too_narrow_for_a_random_start_is_named():
    from rvegen.errors import SceneError
    from rvegen.scene import parse_scene

    raw = {"container": {"size": [3.0, 8.0], "periodic": [True, True, False]},
           "population": [{"shape": "ellipsoid", "semi_axes": [2.0, 1.0, 1.0], "count": 3}],
           "packing": {"method": "optimize"}}
    with pytest.raises(SceneError) as caught:
        parse_scene(raw)
    assert caught.value.entry == "container.size" and "bounding diameter" in str(caught.value)
    raw["container"]["size"] = [4.5, 8.0]
    assert parse_scene(raw).container.periodic == (True, True, False)


def test_windows_split_the_cell_and_a_target_is_reached_through_them(monkeypatch):
    """Clearance rounds window by window (a few bodies each here) open the room the
    compression then takes; every body is in exactly one window."""
    from rvegen.optimize import solver

    monkeypatch.setattr(solver, "WINDOW_BODIES", 4)
    count = 40
    bodies, result, packing = _run([SPHERE] * count, [[1.0] * 3] * count, container="cube",
                                   periodic=(True, True, True), gap=0.02, target_fraction=0.4, starts=1)
    assert result.status == "target reached"
    info = result.starts[0]
    assert info["sweeps"] >= 1 and info["windows"] > 1
    assert len(info["sweep_seconds"]) == info["sweeps"] and info["window_rounds"] >= info["windows"]
    assert info["window_iterations"] >= info["window_rounds"] and info["compress_seconds"] >= 0.0
    fraction = count * 4.0 / 3.0 * math.pi / float(np.prod(packing.size))
    assert 0.4 * (1 - 1e-6) <= fraction <= 0.4
    c = packing.center
    nearest = _nearest_centre_distance(packing)
    assert nearest >= 2.0 + 0.02 * (1 - 1e-6)
    layout = solver.Layout(c, packing.rotation, packing.size)
    windows = solver._windows(layout, 2.0 * float(bodies.radius.max()) + 1.0)
    assert len(windows) > 1 and np.all(np.sum(windows, axis=0) == 1)


@pytest.mark.parametrize("n", [40, 125, 250, 500, 1000, 4000])
def test_windows_hold_between_half_and_all_of_their_share_at_every_size(n):
    """A sweep's cost grows with n only if its windows keep their size: on average between
    WINDOW_BODIES / 2 and WINDOW_BODIES bodies each (fewer only in a cell too narrow to cut),
    each at least ``cut`` wide, every body in exactly one."""
    from rvegen.optimize import solver

    rng = np.random.default_rng(n)
    side = (10.0 * n) ** (1.0 / 3.0)
    layout = solver.Layout(rng.uniform(0.0, side, (n, 3)), np.zeros((n, 3, 3)), np.full(3, side))
    cut = 4.0
    windows = solver._windows(layout, cut)
    assert np.all(np.sum(windows, axis=0) == 1)
    mean = n / len(windows)
    if n <= solver.WINDOW_BODIES:
        assert len(windows) == 1
    else:
        assert solver.WINDOW_BODIES / 2 <= mean <= solver.WINDOW_BODIES
    narrow = solver._windows(layout, side / 1.5)  # no axis can be cut in two
    assert len(narrow) == 1
