"""The package as a user imports it: public names, no side effects, examples run."""

from __future__ import annotations

import logging
import runpy
import subprocess
import sys

import numpy as np


def test_star_import_gives_every_public_name():
    namespace: dict = {}
    exec("from rvegen import *", namespace)
    import rvegen

    for name in rvegen.__all__:
        assert name in namespace


def test_import_has_no_side_effects():
    code = ("import logging, numpy as np, sys\nbefore = np.geterr()\nimport rvegen\n"
            "assert np.geterr() == before\nassert not logging.getLogger().handlers\n"
            "heavy = {'numba', 'gmsh', 'vtk', 'pyvista', 'meshio', 'scipy'} & set(sys.modules)\n"
            "assert not heavy, heavy\nprint('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "ok", out.stderr


def test_example_script_runs(examples, tmp_path, capsys):
    module = runpy.run_path(str(examples / "pack_powder_bed.py"))
    metrics = module["main"](tmp_path)
    assert (tmp_path / "packing.npz").exists()
    assert 0.5 < metrics["packing_density"] < 0.7
    assert "PASS" in capsys.readouterr().out


def test_every_example_scene_loads(examples):
    import rvegen

    scenes = sorted(examples.glob("*.toml"))
    assert scenes
    for path in scenes:
        rvegen.load_scene(path)


def test_packing_round_trip_and_errors(tmp_path):
    import pytest

    import rvegen
    from rvegen.packing import Packing

    packing = Packing.spheres(np.array([[1.0, 1.0, 1.0]]), np.array([1.0]),
                              box=np.array([[0, 0, 0], [5, 5, 5.0]]), periodic=(True, True, False),
                              population_names=["a"])
    packing.extras["order"] = np.array([0])
    path = packing.save(tmp_path / "p.npz")
    again = rvegen.load_packing(path)
    np.testing.assert_array_equal(again.center, packing.center)
    assert again.population_names == ["a"] and "order" in again.extras
    assert list(tmp_path.iterdir()) == [path]  # no temporary left behind
    np.savez(tmp_path / "bad.npz", **{k: v for k, v in np.load(path).items() if k != "dims"})
    with pytest.raises(rvegen.InputError, match="'dims'"):
        rvegen.load_packing(tmp_path / "bad.npz")
    logging.getLogger(__name__).debug("done")
