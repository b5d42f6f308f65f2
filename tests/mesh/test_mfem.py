"""PyMFEM reads the MSH 4.1 export: elements, phases as attributes, box faces as boundary attributes."""

from __future__ import annotations

import json

import pytest

from tests.mesh.conftest import unit_cell

mfem = pytest.importorskip("mfem.ser", reason="PyMFEM is in the 'solvers' extra "
                           "(pip install -e '.[solvers]'; .ci/run installs it)")


@pytest.mark.parametrize("order", [1, 2])
def test_mfem_reads_phases_and_box_faces(tmp_path, order):
    out = unit_cell([[0.5, 0.5, 0.5]], 0.36, tmp_path, ["msh"], 0.4, order)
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
