"""A fuzzer: scene files, ``--set`` strings, packing files, metrics.json and mesh.json, mutated.

Seeded (``derandomize``) and bounded, so every run tries the same cases. The
property, whatever the input: the command returns 0, 1 or 2 (an exception
escaping ``main`` is the traceback a user would see, and fails the test), and
the output folder holds one complete run, or nothing.
"""

from __future__ import annotations

import copy
import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from rvegen.cli import main  # noqa: E402
from rvegen.folder import _stage_of, read_manifest, sha256  # noqa: E402

FUZZ = settings(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

BASE = {
    "container": {"size": [6.0, 6.0, 4.0], "periodic": [True, True, False]},
    "population": [{"name": "grains", "shape": "sphere", "radius": 1.0}],
    "packing": {"method": "drop", "seed": 1, "trials": 1},
    "limits": {"particles": 400, "elements": 40000, "trials": 20},
}

#: values of every type and of awkward sizes
ANY = st.one_of(
    st.none(), st.booleans(), st.integers(-10**12, 10**12),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.lists(st.floats(-1e6, 1e6), max_size=4), st.lists(st.booleans(), max_size=4),
    st.dictionaries(st.text(max_size=6), st.integers(), max_size=2))


def _toml_value(value):
    if value is None:
        return '""'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (float("inf"), float("-inf")):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"


def _toml(scene):
    lines = []
    for table, body in scene.items():
        if isinstance(body, list):
            for item in body:
                lines.append(f"[[{table}]]")
                lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in item.items()]
        elif isinstance(body, dict):
            lines.append(f"[{table}]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in body.items()]
        else:
            lines.insert(0, f"{json.dumps(table)} = {_toml_value(body)}")
    return "\n".join(lines) + "\n"


def _one_run_or_nothing(folder: Path) -> None:
    if not folder.exists():
        return
    assert not [p.name for p in folder.iterdir() if p.name.startswith((".staging-", ".mesh-"))]
    manifest = read_manifest(folder)
    present = sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                     if p.is_file() and _stage_of(str(p.relative_to(folder))) is not None)
    if manifest is None:
        assert present == []
        return
    assert manifest["state"] == "complete"
    assert present == sorted(manifest["files"])
    for name, entry in manifest["files"].items():
        assert sha256(folder / name) == entry["sha256"]


def _run(argv, folder):
    code = main(argv)
    assert code in (0, 1, 2)
    _one_run_or_nothing(folder)
    return code


# ------------------------------------------------------------------ scenes and --set
@st.composite
def mutated_scenes(draw):
    scene = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        table = draw(st.sampled_from(["container", "population", "packing", "extra"]))
        if table == "extra":
            scene[draw(st.text(min_size=1, max_size=8))] = draw(st.dictionaries(
                st.text(min_size=1, max_size=6), ANY, max_size=2))
            continue
        body = scene[table][0] if table == "population" else scene[table]
        key = draw(st.sampled_from(sorted(body) + ["radius", "count", "shape", "semi_axes",
                                                  "method", "step_angle", "rolling", "diameter",
                                                  "max_particles", "unknown"]))
        if draw(st.booleans()) and key in body:
            del body[key]
        else:
            body[key] = draw(ANY)
    return scene


@settings(FUZZ, max_examples=60)
@given(scene=mutated_scenes())
def test_fuzzed_scene_files(tmp_path_factory, scene):
    root = tmp_path_factory.mktemp("scene")
    path = root / "scene.toml"
    path.write_text(_toml(scene))
    try:
        tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError:
        pass  # an invalid TOML file is a fine input too
    if scene.get("packing", {}).get("method") == "optimize":
        scene["packing"]["time_limit"] = 1.0
    _run(["pack", str(path), "--out", str(root / "out"), "--quiet"], root / "out")


@settings(FUZZ, max_examples=60)
@given(overrides=st.lists(st.one_of(
    st.text(max_size=30),
    st.builds(lambda k, v: f"{k}={v}",
              st.sampled_from(["packing.trials", "packing.seed", "container.size",
                               "population.0.radius", "population.3.radius", "packing",
                               "container.size.0", "population.0.radius.mean", "report",
                               "packing.method", "limits.particles", "a..b", ".x"]),
              st.one_of(st.text(max_size=12), st.integers(-5, 5).map(str),
                        st.sampled_from(["[1,2]", "{}", "[6.0, 6.0, 4.0]", "'step'", "inf",
                                         "nan", "1e400", "[[1]]", '"x"', "true"])))),
    max_size=3))
def test_fuzzed_set_strings(tmp_path_factory, overrides):
    root = tmp_path_factory.mktemp("set")
    path = root / "scene.toml"
    path.write_text(_toml(BASE))
    argv = ["pack", str(path), "--out", str(root / "out"), "--quiet"]
    for item in overrides:
        argv += ["--set", item]
    _run(argv, root / "out")


# ------------------------------------------------------------------ packing files
def _valid_arrays():
    return {"box": np.array([[0, 0, 0], [4.0, 4.0, 4.0]]), "periodic": np.array([True, True, False]),
            "kind": np.zeros(2, dtype=np.int64), "center": np.array([[1.0, 1, 1], [3.0, 3, 1]]),
            "rotation": np.repeat(np.eye(3)[None], 2, 0), "dims": np.ones((2, 3)),
            "phase": np.zeros(2, dtype=np.int64),
            "population_names": np.array(json.dumps(["grains"]))}


MUTATIONS = st.sampled_from(["delete", "nan", "negative", "string", "float", "bool", "shape",
                             "empty", "huge", "object", "swap"])


@settings(FUZZ, max_examples=40)
@given(changes=st.lists(st.tuples(st.sampled_from(sorted(_valid_arrays())), MUTATIONS),
                        min_size=1, max_size=2))
def test_fuzzed_packing_files(tmp_path_factory, changes):
    root = tmp_path_factory.mktemp("npz")
    arrays = _valid_arrays()
    for key, how in changes:
        value = np.asarray(arrays.get(key, np.zeros(2)))
        if value.dtype.kind not in "fiub":  # population_names: mutate as a numeric array
            value = np.zeros(2)
        if how == "delete":
            arrays.pop(key, None)
            continue
        arrays[key] = {
            "nan": lambda v: np.full(v.shape, np.nan),
            "negative": lambda v: -np.abs(v.astype(float)) - 1,
            "string": lambda v: np.full(v.shape, "x"),
            "float": lambda v: v.astype(float) + 0.5,
            "bool": lambda v: np.ones(v.shape, dtype=bool),
            "shape": lambda v: np.zeros((7,)),
            "empty": lambda v: np.zeros((0,) + v.shape[1:], dtype=v.dtype),
            "huge": lambda v: np.full(v.shape, 1e300),
            "object": lambda v: np.array([None, 1], dtype=object),
            "swap": lambda v: v[::-1].copy(),
        }[how](value)
    path = root / "packing.npz"
    np.savez(path, **arrays)
    _run(["check", str(path)], root / "nothing")
    out = root / "out"
    code = _run(["mesh", str(path), "--out", str(out), "--quiet", "--set", "mesh.formats=['vtu']",
                 "--set", "mesh.relative_size=1.0"], out)
    if code != 0:
        assert not out.exists() or read_manifest(out) is None


# ------------------------------------------------------------------ metrics.json, mesh.json
@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("made")
    scene = root / "scene.toml"
    body = copy.deepcopy(BASE)
    body["mesh"] = {"relative_size": 1.0, "formats": ["vtu"]}
    scene.write_text(_toml(body))
    assert main(["run", str(scene), "--out", str(root / "run"), "--quiet"]) == 0
    return root / "run"


def _mutate_json(document, draw_path, value):
    node = document
    for key in draw_path[:-1]:
        if isinstance(node, dict) and key in node and isinstance(node[key], (dict, list)):
            node = node[key]
        else:
            break
    if isinstance(node, dict):
        key = draw_path[-1]
        if value == "<delete>":
            node.pop(key, None)
        else:
            node[key] = value
    return document


@settings(FUZZ, max_examples=12)
@given(which=st.sampled_from(["metrics.json", "mesh.json"]),
       path=st.lists(st.sampled_from(["seed", "timings", "pack", "certificate", "ok", "box",
                                      "periodic", "n_elements", "quality", "minSICN", "min",
                                      "volume_fraction", "phase_names", "volume_tolerance",
                                      "expected_phase_volumes", "n_particles"]),
                     min_size=1, max_size=3),
       value=st.one_of(ANY, st.just("<delete>")),
       resign=st.booleans(), text=st.one_of(st.none(), st.text(max_size=20)))
def test_fuzzed_metrics_and_mesh_json(tmp_path_factory, run_folder, which, path, value, resign,
                                      text):
    folder = tmp_path_factory.mktemp("json") / "run"
    shutil.copytree(run_folder, folder)
    target = folder / which
    if text is not None:
        target.write_text(text)
    else:
        document = json.loads(target.read_text())
        target.write_text(json.dumps(_mutate_json(document, path, value)))
    if resign:  # as if the manifest had been rewritten too: the readers themselves are tried
        manifest = json.loads((folder / "run.json").read_text())
        manifest["files"][which]["sha256"] = sha256(target)
        (folder / "run.json").write_text(json.dumps(manifest))
    before = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    for argv in (["check", str(folder / "mesh.vtu")], ["report", str(folder), "--quiet"]):
        code = main(argv)
        assert code in (0, 1, 2)
    if not resign:  # refused on the checksum: nothing rewritten
        assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == before
