"""fedoo reads the MSH 4.1 export: tetrahedra with an element set per phase, box faces as sets."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from rvegen.cli import main
from rvegen.packing import Packing

fd = pytest.importorskip("fedoo", reason="fedoo is in the 'solvers' extra "
                         "(pip install -e '.[solvers]'; .ci/run installs it)")


def test_fedoo_reads_phases_faces_and_sees_a_periodic_mesh(tmp_path):
    Packing.spheres(np.array([[0.5, 0.5, 0.5], [0.05, 0.9, 0.5]]), np.array([0.3, 0.12]),
                    box=np.array([[0, 0, 0], [1.0, 1.0, 1.0]]), periodic=(True, True, True),
                    population_names=["grains"]).save(tmp_path / "p.npz")
    out = tmp_path / "rve"
    assert main(["mesh", str(tmp_path / "p.npz"), "--out", str(out), "--quiet",
                 "--set", "mesh.formats=['msh']", "--set", "mesh.relative_size=0.6"]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meshes = fd.mesh.import_file(str(out / "mesh.msh")).mesh_dict
    report = json.loads((out / "mesh.json").read_text())
    tets = meshes["tet4"]
    assert tets.n_elements == report["n_elements"]
    per_phase = report["elements_per_phase"]
    assert len(tets.element_sets["matrix"]) == per_phase["0"]  # the matrix is one volume
    # fedoo 1.1 keeps the elements of one volume per physical group: a population of several
    # volumes (pieces of particles cut by the box, moved in) comes out partial (docs/solvers.md)
    assert 0 < len(tets.element_sets["grains"]) <= per_phase["1"]
    faces = meshes["tri3"].element_sets
    assert {"xmin", "xmax", "ymin", "ymax", "zmin", "zmax"} <= set(faces)
    assert tets.is_periodic(tol=1e-8)  # fedoo's own check of matching nodes on opposite faces
