"""The [mesh] table: defaults, and errors that name the entry."""

from __future__ import annotations

import pytest

from rvegen.errors import SceneError
from rvegen.mesh.spec import MeshSpec, parse_mesh


def test_defaults_and_element_size():
    spec = parse_mesh({})
    assert spec == MeshSpec()
    assert spec.element_size(2.0) == 1.0
    assert parse_mesh({"size": 0.3}).element_size(2.0) == 0.3
    assert spec.refine_rounds == 2 and parse_mesh({"refine_rounds": 0}).refine_rounds == 0


@pytest.mark.parametrize("table,entry", [
    ({"size": 0.3, "relative_size": 0.5}, "mesh.relative_size"),
    ({"order": 3}, "mesh.order"),
    ({"contacts": "glue"}, "mesh.contacts"),
    ({"neck_radius": 0.2}, "mesh.neck_radius"),
    ({"contacts": "neck", "neck_radius": 1.2}, "mesh.neck_radius"),
    ({"contacts": "neck", "gap": 0.1}, "mesh.gap"),
    ({"formats": ["stl"]}, "mesh.formats"),
    ({"algorithm": "tetgen"}, "mesh.algorithm"),
    ({"surface_algorithm": "frontal"}, "mesh.surface_algorithm"),
    ({"threads": 0}, "mesh.threads"),
    ({"refine_rounds": -1}, "mesh.refine_rounds"),
    ({"refine_rounds": 1.5}, "mesh.refine_rounds"),
    ({"sise": 0.3}, "mesh.sise"),
    ({"contacts": "neck", "optimizer": "netgen"}, "mesh.optimizer"),
])
def test_bad_entries_are_named(table, entry):
    with pytest.raises(SceneError) as info:
        parse_mesh(table)
    assert info.value.entry == entry
