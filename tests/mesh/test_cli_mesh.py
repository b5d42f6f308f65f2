"""rvegen mesh, the [mesh] stage of rvegen run, and rvegen check on a mesh."""

from __future__ import annotations

import json

import pytest

from rvegen.cli import main


@pytest.fixture
def gap_scene(examples, tmp_path):
    """The shipped meshing example with gaps instead of necks (fast)."""
    text = (examples / "powder_bed_mesh.toml").read_text()
    text = text.replace('contacts = "neck"', 'contacts = "gap"').replace("neck_radius", "gap")
    path = tmp_path / "gap.toml"
    path.write_text(text.replace("gap = 0.2", "gap = 0.04"))
    return path


def test_run_packs_and_meshes(gap_scene, tmp_path, capsys):
    out = tmp_path / "rve"
    status = main(["run", str(gap_scene), "--out", str(out),
                   "--set", 'mesh.formats=["msh", "vtu"]'])
    assert status == 0, capsys.readouterr().err
    for name in ("packing.npz", "metrics.json", "mesh.msh", "mesh.vtu", "surface.vtu",
                 "mesh.json"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["mesh"]["certificate_ok"] and "mesh" in metrics["timings"]
    assert main(["check", str(out / "mesh.msh")]) == 0
    assert "conformity  PASS" in capsys.readouterr().out


def test_mesh_subcommand_with_overrides(gap_scene, tmp_path, capsys):
    bed = tmp_path / "bed"
    assert main(["pack", str(gap_scene), "--out", str(bed), "--quiet"]) == 0
    out = tmp_path / "mesh"
    assert main(["mesh", str(bed / "packing.npz"), "--out", str(out), "--scene",
                 str(gap_scene), "--set", 'mesh.formats=["inp"]']) == 0
    assert (out / "mesh.inp").is_file() and (out / "surface.inp").is_file()
    report = json.loads((out / "mesh.json").read_text())
    assert report["effects"]["contacts"] == "gap" and report["certificate"]["ok"]


@pytest.mark.parametrize("override,entry", [
    ("mesh.order=5", "mesh.order"),
    ("packing.trials=2", "packing.trials"),
    ("mesh.neck_radius=0.3", "mesh.neck_radius"),
])
def test_mesh_bad_entries_exit_2(examples, tmp_path, capsys, override, entry):
    bed = tmp_path / "bed"
    main(["pack", str(examples / "powder_bed.toml"), "--out", str(bed), "--quiet",
          "--set", "container.size=[8.0, 8.0, 4.0]"])
    status = main(["mesh", str(bed / "packing.npz"), "--out", str(tmp_path / "m"),
                   "--set", override])
    assert status == 2
    assert entry in capsys.readouterr().err
    assert not (tmp_path / "m" / "mesh.msh").exists()


def test_failed_mesh_keeps_the_packing(gap_scene, tmp_path, monkeypatch, capsys):
    import gmsh

    def broken(dim=3):
        raise Exception("simulated failure")

    monkeypatch.setattr(gmsh.model.mesh, "generate", broken)
    out = tmp_path / "rve"
    status = main(["run", str(gap_scene), "--out", str(out)])
    assert status == 1
    assert "simulated failure" in capsys.readouterr().err
    assert (out / "packing.npz").is_file() and (out / "metrics.json").is_file()
    assert not list(out.glob("mesh*")) and not list(out.glob(".mesh-*"))
