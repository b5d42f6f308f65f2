"""Scenes for method 'optimize', and the command line on them."""

import copy
import json

import numpy as np
import pytest

from rvegen.cli import main
from rvegen.errors import SceneError
from rvegen.packing import ELLIPSOID, TRUNCATED_CONE, load_packing
from rvegen.scene import load_scene, parse_scene

RAW = {
    "container": {"shape": "cuboid"},
    "population": [
        {"name": "cones", "shape": "truncated_cone", "bottom_radius": 1.2, "top_radius": 1.0,
         "height": 3.0, "count": 3},
        {"name": "spheroids", "shape": "ellipsoid", "semi_axes": [2.0, 1.0, 1.0], "count": 2},
        {"name": "balls", "shape": "sphere", "radius": 0.5, "count": 2},
    ],
    "packing": {"method": "optimize", "starts": 2, "time_limit": 5.0, "gap": 0.05, "seed": 3},
}


def _with(path: str, value):
    raw = copy.deepcopy(RAW)
    node = raw
    parts = path.split(".")
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    if value is None:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return raw


def test_optimize_scene_parses():
    scene = parse_scene(copy.deepcopy(RAW))
    assert scene.container.shape == "cuboid" and scene.packing.starts == 2
    assert scene.populations[0].dims == (1.2, 1.0, 3.0) and scene.populations[1].dims == (2.0, 1.0, 1.0)
    assert scene.packing.gap == 0.05 and scene.packing.rotations is True
    base = parse_scene(_with("container", {"size": [6.0, 5.0]}))
    assert base.container.shape == "base" and base.container.size[:2] == (6.0, 5.0)


@pytest.mark.parametrize("path, value, entry", [
    ("population.0.count", None, "population.0.count"),
    ("population.0.height", -1.0, "population.0.height"),
    ("population.0.radius", 1.0, "population.0.radius"),
    ("population.1.semi_axes", [2.0, 0.0, 1.0], "population.1.semi_axes"),
    ("population.1.semi_axes", [2.0, 1.0], "population.1.semi_axes"),
    ("population.2.height", 1.0, "population.2.height"),
    ("population.2.radius", {"distribution": "normal", "mean": 1.0, "sigma": 0.1, "min": 0.5},
     "population.2.radius"),
    ("packing.trials", 4, "packing.trials"),
    ("packing.starts", 0, "packing.starts"),
    ("packing.gap", -0.1, "packing.gap"),
    ("packing.hessian", "bfgs", "packing.hessian"),
    ("packing.rounds", 0, "packing.rounds"),
    ("packing.rotations", "yes", "packing.rotations"),
    ("container.shape", "sphere", "container.shape"),
    ("container.periodic", [True, False], "container.periodic"),
    ("packing.target_fraction", 1.2, "packing.target_fraction"),
    ("packing.target_fraction", 0.0, "packing.target_fraction"),
    ("population.1.orientation", "sideways", "population.1.orientation"),
    ("population.1.spread", 10.0, "population.1.spread"),
    ("population.1.axis", [0.0, 0.0, 1.0], "population.1.axis"),
    ("population.2.orientation", "aligned", "population.2.orientation"),
    ("container.size", [1.0, 5.0], "container.size"),
])
def test_bad_optimize_entries_are_named(path, value, entry):
    raw = _with(path, value)
    if path == "container.size":
        raw["container"].pop("shape")
    with pytest.raises(SceneError) as err:
        parse_scene(raw)
    assert err.value.entry == entry


def test_drop_refuses_other_shapes_and_optimize_keys():
    raw = {"container": {"size": [20.0, 20.0, 50.0]},
           "population": [{"shape": "ellipsoid", "semi_axes": [1.0, 1.0, 2.0]}],
           "packing": {"method": "drop"}}
    with pytest.raises(SceneError) as err:
        parse_scene(raw)
    assert err.value.entry == "population.0.shape"
    raw["population"] = [{"radius": 1.0}]
    raw["packing"]["starts"] = 3
    with pytest.raises(SceneError) as err:
        parse_scene(raw)
    assert err.value.entry == "packing.starts"


def test_run_and_check_an_optimised_packing(tmp_path, capsys):
    scene = tmp_path / "scene.toml"
    lines = ['[container]', 'shape = "cube"']
    for pop in RAW["population"]:
        lines.append("[[population]]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in pop.items()]
    lines += ["[packing]"] + [f"{k} = {json.dumps(v)}" for k, v in RAW["packing"].items()]
    scene.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "certified" in printed and "density" in printed
    packing = load_packing(out / "packing.npz")
    assert packing.n == 7 and not packing.periodic.any()
    assert np.allclose(packing.box[1], packing.box[1, 0])  # a cube
    assert packing.kind.tolist().count(TRUNCATED_CONE) == 3 and packing.kind.tolist().count(ELLIPSOID) == 2
    assert packing.population_names == ["cones", "spheroids", "balls"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["method"] == "optimize" and metrics["certificate"]["ok"]
    assert metrics["box_volume"] == pytest.approx(float(np.prod(packing.box[1])))
    assert metrics["solver_status"] in ("done", "time limit")
    assert metrics["packing_density"] == pytest.approx(metrics["generator"]["density"])
    # the metrics.json keys of docs/formats.md hold for optimised packings too
    for key in ("n_particles", "packing_density", "mean_coordination", "coordination_histogram", "box",
                "timings", "seed"):
        assert key in metrics, key
    assert sum(metrics["coordination_histogram"]) == 7 and metrics["contact_tolerance"] == 0.02
    assert main(["check", str(out / "packing.npz")]) == 0
    assert "PASS" in capsys.readouterr().out


def test_shipped_optimize_examples_load(examples):
    for name in ("cones_1a.toml", "cones_1b.toml", "spheroids.toml", "inclusions_mesh.toml"):
        scene = load_scene(examples / name)
        assert scene.packing.method == "optimize"


def test_ctrl_c_keeps_the_best_packing_so_far(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from tests.conftest import ROOT

    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "rvegen", "run", str(ROOT / "examples" / "spheroids.toml"),
                             "--out", str(out), "--quiet", "--set", "packing.time_limit=120"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 900  # a bound for a hung process, not a verdict
    while not (out / "packing.npz").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert (out / "packing.npz").exists()
    time.sleep(2.0)  # inside an IPOPT round by now
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 130, stderr  # Ctrl-C: exit 130, the best kept with its metrics
    assert "Traceback" not in stderr and "interrupted" in stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["solver_status"] == "interrupted" and metrics["certificate"]["ok"]
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["state"] == "complete" and manifest["stages"]["pack"]["status"] == "interrupted"
    assert sorted(manifest["files"]) == ["metrics.json", "packing.npz"]
    packing = load_packing(out / "packing.npz")
    assert packing.n == 100
    assert float(packing.extras["box_volume"]) == pytest.approx(metrics["box_volume"])
    times = packing.extras["history_time"]  # the best so far, written during the run
    assert times.size >= 1 and np.unique(times).size == times.size


def test_an_optimised_packing_with_a_gap_meshes_conforming(tmp_path, examples):
    out = tmp_path / "rve"
    scene = examples / "inclusions_mesh.toml"
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--set", "packing.time_limit=5"]) == 0
    mesh = json.loads((out / "mesh.json").read_text())
    assert mesh["certificate"]["ok"], mesh["certificate"]["failures"]
    assert mesh["certificate"]["checks"]["conformity"]
    assert (out / "mesh.inp").is_file() and (out / "surface.vtu").is_file()
    assert (out / "report.html").is_file()
    metrics = json.loads((out / "metrics.json").read_text())
    # the packing's exact solid fraction and the meshed one agree to the order-1 error at h = r/2
    assert mesh["volume_fraction"]["meshed"] == pytest.approx(metrics["packing_density"], rel=0.06)
