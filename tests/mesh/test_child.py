"""A crash inside gmsh (abort, segfault) is caught in the meshing child, and retried."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from rvegen.errors import StageError
from rvegen.mesh import mesher
from rvegen.mesh.child import CrashError, in_child, isolated
from rvegen.mesh.mesher import mesh_packing
from rvegen.mesh.spec import MeshSpec
from rvegen.packing import Packing
from rvegen.verify_mesh import certify_mesh

pytestmark = pytest.mark.skipif(not isolated(), reason="no os.fork on this platform")


def _die(message: bytes) -> None:
    """What a C library does on a double free: a line on stderr, then SIGABRT."""
    os.write(2, message)
    os.abort()


def test_the_child_returns_its_value_and_relays_its_stages():
    heard = []

    def work(stage):
        stage("first")
        stage("second")
        return {"points": np.arange(6.0).reshape(2, 3)}

    value, forked = in_child(work, heard.append)
    assert heard == ["first", "second"]
    assert np.array_equal(value["points"], np.arange(6.0).reshape(2, 3))
    assert forked >= 0.0


def test_an_exception_in_the_child_is_raised_in_the_parent_with_its_type():
    def work(stage):
        stage("mesh 2d")
        raise ValueError("curve 5 has 4 vertices, whereas correspondant 3 has 5")

    with pytest.raises(ValueError, match="correspondant 3 has 5"):
        in_child(work, lambda line: None)


def test_a_child_that_aborts_is_a_crash_naming_its_stage_signal_and_last_words(capfd):
    def work(stage):
        stage("mesh 3d")
        _die(b"double free or corruption (out)\n")

    with pytest.raises(CrashError) as info:
        in_child(work, lambda line: None)
    crash = info.value
    assert crash.stage == "mesh 3d"
    assert crash.status == -signal.SIGABRT
    assert crash.said == "double free or corruption (out)"
    assert "SIGABRT" in str(crash) and "mesh 3d" in str(crash)
    assert "double free" in capfd.readouterr().err  # the user still sees what it said


def _cell() -> Packing:
    return Packing.spheres(np.array([[0.5, 0.5, 0.5], [0.1, 0.8, 0.3]]), np.array([0.3, 0.15]),
                           box=np.array([[0, 0, 0], [1.0, 1.0, 1.0]]),
                           periodic=(True, True, True))


def _abort_under(monkeypatch, algorithm: int) -> None:
    """gmsh's 3-D mesher dies whenever it runs with ``algorithm`` (10: HXT)."""
    real = mesher._generate_volumes

    def crashing(gmsh, prepared, *args):
        if int(gmsh.option.getNumber("Mesh.Algorithm3D")) == algorithm:
            _die(b"double free or corruption (out)\n")
        real(gmsh, prepared, *args)

    monkeypatch.setattr(mesher, "_generate_volumes", crashing)


def test_a_crash_in_hxt_is_meshed_again_with_delaunay_and_certifies(monkeypatch, capfd):
    _abort_under(monkeypatch, 10)
    heard = []
    result = mesh_packing(_cell(), MeshSpec(size=0.15, formats=("vtu",)), progress=heard.append)
    report = result.report
    assert report["crashes"] == [{"stage": "mesh 3d", "algorithm": "hxt",
                                  "status": -int(signal.SIGABRT),
                                  "said": "double free or corruption (out)",
                                  "retried_with": "delaunay"}]
    assert any("trying again with delaunay" in line for line in heard)
    assert any("gmsh crashed" in w and "delaunay" in w for w in report["warnings"])
    certificate = certify_mesh(result.extracted.volume_mesh(), np.array(report["box"]),
                               np.array(report["periodic"]), report["expected_phase_volumes"],
                               report["volume_tolerance"])
    assert certificate.ok, certificate.failures
    capfd.readouterr()


def test_a_crash_with_every_algorithm_is_a_stage_error_naming_both(monkeypatch, capfd):
    real = mesher._generate_volumes

    def always(gmsh, prepared, *args):
        _die(b"Segmentation fault in a test\n")
        real(gmsh, prepared, *args)

    monkeypatch.setattr(mesher, "_generate_volumes", always)
    with pytest.raises(StageError) as info:
        mesh_packing(_cell(), MeshSpec(size=0.25, formats=("vtu",)))
    message = str(info.value)
    assert "gmsh crashed (signal SIGABRT) in stage mesh 3d" in message
    assert "Segmentation fault in a test" in message
    assert "no other algorithm is left" in message and "mesh 3d: -6" in message
    capfd.readouterr()


def test_the_parent_model_is_untouched_by_the_child(monkeypatch):
    """The retried run starts from the geometry, not a half-meshed model: its mesh is the
    same as a run that never crashed, with the same algorithm."""
    _abort_under(monkeypatch, 10)
    retried = mesh_packing(_cell(), MeshSpec(size=0.25, formats=("vtu",)))
    monkeypatch.undo()
    direct = mesh_packing(_cell(), MeshSpec(size=0.25, algorithm="delaunay", formats=("vtu",)))
    assert retried.report["n_elements"] == direct.report["n_elements"]
    assert np.allclose(retried.extracted.points, direct.extracted.points)
    assert direct.report["crashes"] == []
