"""Global search: perturb-and-recompress keeps every layout feasible and never loses."""

import numpy as np
import pytest

from rvegen.optimize.solver import Options, optimise, perturb, to_packing
from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE
from rvegen.scene import SceneError, parse_scene
from rvegen.verify import certify_bodies
from tests.optimize.support import bodies_to_pack

#: long enough never to cut a run here (these take seconds), so no verdict depends on speed
HOUR = 3600.0


def solve(kind, dims, **options):
    bodies, _, certify = bodies_to_pack(kind, dims, options.get("periodic", (False,) * 3))

    defaults = dict(starts=1, seed=0, time_limit=HOUR)
    defaults.update(options)
    opts = Options(**defaults)
    return bodies, opts, optimise(bodies, opts, certify), certify


MIXED = ([ELLIPSOID] * 4 + [TRUNCATED_CONE] * 3,
         [[2.0, 1.0, 0.8]] * 4 + [[1.0, 0.2, 2.0]] * 3)  # a near-full cone among spheroids


SPHEROIDS = ([ELLIPSOID] * 6, [[2.0, 1.0, 0.8]] * 6)


@pytest.mark.parametrize("bodies_of, options", [
    (MIXED, dict(container="cuboid")),
    (SPHEROIDS, dict(container="cube", gap=0.1)),
    (MIXED, dict(container="base", base=(6.0, 6.0))),
    (MIXED, dict(container="cube", periodic=(True, True, True))),
    (SPHEROIDS, dict(container="cuboid", periodic=(True, True, False), rotate=False, gap=0.05)),
], ids=["cuboid", "cube-gap", "base", "periodic", "periodic-xy-fixed-rotations-gap"])
def test_a_perturbation_is_feasible_moves_the_bodies_and_keeps_what_must_stay(bodies_of, options):
    """Every perturbed layout passes the independent certificate (the gap included), for
    every container mode and a near-full cone, at strengths up to 1 and with bodies moved
    to random places; it grows the free edges only, and with rotations off it turns nothing."""
    bodies, opts, result, certify = solve(*bodies_of, max_rounds=3, **options)
    best = result.best
    assert best is not None
    rng = np.random.default_rng(1)
    scale = float(np.median(bodies.radius))
    phase = np.zeros(bodies.n, dtype=np.int64)
    free = np.array([opts.base is None, opts.base is None, True])
    for strength in (0.05, 0.3, 1.0):
        for relocate in (0, 2):
            new = perturb(bodies, best, opts, rng, strength, scale, opts.gap, 1e-7 * scale, relocate=relocate)
            ok, message = certify(new)
            assert ok, (strength, relocate, message)
            if opts.gap:
                # an ellipsoid grown by g/2 per semi-axis lies inside its g/2 offset, so grown
                # bodies that still miss each other and the walls shrunk by g/2 keep the gap
                grown = to_packing(bodies, new, phase, ["all"], periodic=opts.periodic)
                grown.dims = grown.dims + 0.5 * opts.gap * 0.999
                walls = ~np.asarray(opts.periodic)
                grown.box = grown.box + np.array([[1.0], [-1.0]]) * walls * 0.5 * opts.gap * 0.999
                grown.center = grown.center  # the same centres
                check = certify_bodies(grown)
                assert check.checks["no_overlap"] and check.checks["inside"], check.failures
            assert np.allclose(new.box[~free], best.box[~free])
            assert np.allclose(new.box[free], best.box[free] * (1 + strength))
            wrapped = np.where(np.asarray(opts.periodic), np.mod(best.centers, best.box), best.centers)
            moved = np.linalg.norm(new.centers - wrapped * np.where(free, 1 + strength, 1.0), axis=1)
            assert np.count_nonzero(moved > 1e-9) >= bodies.n - 2  # one pinned at a fixed wall may not
            if not opts.rotate:
                assert np.array_equal(new.rotations, best.rotations)


def test_a_relocated_body_goes_to_a_free_place_far_from_where_it_was():
    bodies, opts, result, certify = solve([SPHERE] * 8, [[1.0] * 3] * 8, container="cube", max_rounds=2)
    rng = np.random.default_rng(3)
    far = 0
    for _ in range(10):
        new = perturb(bodies, result.best, opts, rng, 1.0, 1.0, 0.0, 1e-7, relocate=1)
        assert certify(new)[0]
        far += int(np.max(np.linalg.norm(new.centers - 2.0 * result.best.centers, axis=1)) > 1.0)
    assert far >= 5  # shaking alone moves a body by at most delta / 2 = 0.5


def test_perturbations_never_lose_and_find_what_starts_alone_miss():
    """Same seed, no time cut: the starts are the same with or without perturbations, and the
    perturbations only replace the best by a better certified one. For eleven unit spheres in
    a cube one ordered start ends at a cube of edge 4.8268; twelve perturbations come within
    0.5 % of the best known, 4.816440 (Packomania; docs/optimize_study.md)."""
    n = 11
    kind, dims = [SPHERE] * n, [[1.0] * 3] * n
    _, _, plain, _ = solve(kind, dims, container="cube")
    _, _, searched, certify = solve(kind, dims, container="cube", perturbations=12)
    assert [s["end_volume"] for s in searched.starts[:1]] == [s["end_volume"] for s in plain.starts]
    assert searched.best.volume <= plain.best.volume
    side = searched.best.box[0]
    assert 4.816439741 * (1 - 1e-6) < side < 4.816439741 * 1.005
    assert plain.best.box[0] > side * (1 + 1e-3)
    assert searched.starts[1]["name"] == "perturbed 1"
    assert all(s["name"] in (f"perturbed {m}", f"restart {m}") for m, s in enumerate(searched.starts[1:], 1))
    assert certify(searched.best)[0]
    again = solve(kind, dims, container="cube", perturbations=12)[2]
    assert np.array_equal(again.best.centers, searched.best.centers)


@pytest.mark.parametrize("key, value, expected", [
    ("perturbations", -1, "integer >= 0"),
    ("perturbations", 1.5, "integer"),
    ("perturbation_expansion", 0.0, "positive"),
    ("perturbation_expansion", 1.5, "at most 1"),
])
def test_bad_perturbation_keys_name_the_entry(key, value, expected):
    raw = {"container": {"shape": "cube"},
           "population": [{"name": "s", "shape": "sphere", "radius": 1.0, "count": 3}],
           "packing": {"method": "optimize", key: value}}
    with pytest.raises(SceneError) as err:
        parse_scene(raw)
    assert f"packing.{key}" in str(err.value) and expected in str(err.value)


def test_perturbation_keys_belong_to_the_optimiser():
    raw = {"container": {"size": [5.0, 5.0, 5.0]},
           "population": [{"name": "s", "shape": "sphere", "radius": 1.0}],
           "packing": {"method": "drop", "perturbations": 3}}
    with pytest.raises(SceneError, match="packing.perturbations"):
        parse_scene(raw)


def test_rvegen_run_records_the_perturbations_in_metrics(tmp_path):
    import json

    from rvegen.cli import main

    scene = tmp_path / "scene.toml"
    scene.write_text('[container]\nshape = "cube"\n\n[[population]]\nname = "s"\nshape = "sphere"\n'
                     'radius = 1.0\ncount = 5\n\n[packing]\nmethod = "optimize"\nstarts = 1\n'
                     'perturbations = 3\ntime_limit = 3600\nseed = 2\n')
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    generator = json.loads((out / "metrics.json").read_text())["generator"]
    assert generator["perturbations"] == 3
    names = [s["name"] for s in generator["starts"]]
    assert names[1:] == ["perturbed 1", "perturbed 2", "perturbed 3"]
    assert json.loads((out / "metrics.json").read_text())["certificate"]["ok"]


def test_a_chain_that_finds_nothing_better_for_patience_tries_restarts_from_a_random_start(monkeypatch):
    """Replays the rule on the recorded tasks: each perturbation starts from its chain's
    best, PATIENCE failures in a row end the chain, and the next task is a random start
    whose result begins a new chain (the first chain begins at the starts' best)."""
    from rvegen.optimize import solver

    monkeypatch.setattr(solver, "PATIENCE", 2)
    _, _, result, _ = solve([SPHERE] * 6, [[1.0] * 3] * 6, container="cube", perturbations=9)
    starts, tasks = result.starts[:1], result.starts[1:]
    best = min(s["end_volume"] for s in starts)
    failures = 0
    for m, task in enumerate(tasks, 1):
        if best is None or failures >= 2:
            assert task["name"] == f"restart {m}"
            best, failures = task["end_volume"], 0
            continue
        assert task["name"] == f"perturbed {m}"
        if task["end_volume"] < best * (1 - 1e-9):
            best, failures = task["end_volume"], 0
        else:
            failures += 1
    assert any(t["name"].startswith("restart") for t in tasks)
    assert result.best.volume == min(s["end_volume"] for s in result.starts)
