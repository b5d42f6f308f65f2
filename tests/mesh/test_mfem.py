"""PyMFEM reads the MSH 4.1 export: elements, phases as attributes, box faces as boundary attributes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rvegen.cli import main
from rvegen.packing import Packing

mfem = pytest.importorskip("mfem.ser", reason="PyMFEM is in the 'solvers' extra "
                           "(pip install -e '.[solvers]'; .ci/run installs it)")


@pytest.mark.parametrize("order", [1, 2])
def test_mfem_reads_phases_and_box_faces(tmp_path, order):
    Packing.spheres(np.array([[0.5, 0.5, 0.5]]), np.array([0.36]),
                    box=np.array([[0, 0, 0], [1.0, 1.0, 1.0]]), periodic=(True, True, True),
                    population_names=["grains"]).save(tmp_path / "sc.npz")
    out = tmp_path / "rve"
    assert main(["mesh", str(tmp_path / "sc.npz"), "--out", str(out), "--quiet",
                 "--set", "mesh.formats=['msh']", "--set", "mesh.relative_size=0.4",
                 "--set", f"mesh.order={order}"]) == 0
    mesh = mfem.Mesh(str(out / "mesh.msh"), 1, 1)
    report = json.loads((out / "mesh.json").read_text())
    assert mesh.GetNE() == report["n_elements"]
    # attribute = physical group: 1 matrix, 2 the population; box faces 101-106
    assert {mesh.GetAttribute(i) for i in range(mesh.GetNE())} == {1, 2}
    assert {mesh.GetBdrAttribute(i) for i in range(mesh.GetNBE())} >= set(range(101, 107))
    volume = sum(mesh.GetElementVolume(i) for i in range(mesh.GetNE()))
    assert volume == pytest.approx(1.0, rel=1e-6 if order == 1 else 1e-3)
    if order == 2:
        assert mesh.GetNodes() is not None  # curved: a second-order nodal grid
