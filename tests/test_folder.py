"""The output folder's owner: one run per folder, a lock, a manifest that check and report trust."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rvegen.cli import main
from rvegen.errors import InputError, SceneError
from rvegen.folder import RunFolder, _stage_of, read_manifest, sha256, verify_files

SMALL = ["--set", "container.size=[10.0, 10.0, 8.0]", "--set", "packing.trials=1", "--quiet"]


def _one_run(folder):
    """The folder holds exactly the files its manifest lists, with those checksums."""
    manifest = read_manifest(folder)
    assert manifest is not None and manifest["state"] == "complete"
    present = sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                     if p.is_file() and not any(part.startswith(".") for part in
                                                p.relative_to(folder).parts)
                     and _stage_of(str(p.relative_to(folder))) is not None)
    assert present == sorted(manifest["files"])
    for name, entry in manifest["files"].items():
        assert sha256(folder / name) == entry["sha256"], name
    assert not [p for p in folder.iterdir() if p.name.startswith(".staging-")]
    return manifest


def test_a_stage_commits_its_files_and_a_later_stage_is_dropped_when_it_is_remade(tmp_path):
    with RunFolder(tmp_path, command="test") as run:
        with run.stage("pack") as staging:
            (staging / "packing.npz").write_bytes(b"p1")
            (staging / "metrics.json").write_text("{}")
        with run.stage("mesh") as staging:
            (staging / "mesh.vtu").write_bytes(b"m")
            (staging / "mesh.json").write_text("{}")
        with run.stage("report") as staging:
            (staging / "figures").mkdir()
            (staging / "figures" / "a.png").write_bytes(b"png")
            (staging / "report.html").write_text("<html>")
        assert sorted(_one_run(tmp_path)["stages"]) == ["mesh", "pack", "report"]
        with run.stage("mesh") as staging:  # remade: the report made from the old mesh goes
            (staging / "mesh.msh").write_bytes(b"m2")
            (staging / "mesh.json").write_text("{}")
    manifest = _one_run(tmp_path)
    assert sorted(manifest["files"]) == ["mesh.json", "mesh.msh", "metrics.json", "packing.npz"]
    assert not (tmp_path / "figures").exists() and not (tmp_path / "mesh.vtu").exists()


def test_a_new_run_removes_every_file_of_the_earlier_one_and_names_it(tmp_path):
    with RunFolder(tmp_path) as run:
        with run.stage("pack") as staging:
            (staging / "packing.npz").write_bytes(b"old")
        with run.stage("mesh") as staging:
            (staging / "mesh.inp").write_bytes(b"old")
    first = read_manifest(tmp_path)["run"]
    (tmp_path / "notes.txt").write_text("the user's own file")
    with RunFolder(tmp_path) as run:
        with run.stage("pack") as staging:
            (staging / "packing.npz").write_bytes(b"new")
    manifest = _one_run(tmp_path)
    assert manifest["replaced_run"] == first and manifest["removed"] == ["mesh.inp"]
    assert (tmp_path / "packing.npz").read_bytes() == b"new"
    assert (tmp_path / "notes.txt").exists()  # not rvegen's: left alone


def test_a_failed_stage_leaves_the_folder_as_it_was(tmp_path):
    with RunFolder(tmp_path) as run:
        with run.stage("pack") as staging:
            (staging / "packing.npz").write_bytes(b"kept")
    before = read_manifest(tmp_path)
    with pytest.raises(RuntimeError), RunFolder(tmp_path) as run:
        with run.stage("pack") as staging:
            (staging / "packing.npz").write_bytes(b"half")
            raise RuntimeError("the stage failed")
    assert read_manifest(tmp_path) == before
    assert (tmp_path / "packing.npz").read_bytes() == b"kept"
    _one_run(tmp_path)


def test_a_second_owner_is_refused_with_the_holder_named(tmp_path):
    with RunFolder(tmp_path, command="first"):
        code = ("import sys; from rvegen.folder import RunFolder\n"
                "try:\n    RunFolder(sys.argv[1]).open()\nexcept Exception as e:\n    print(e)\n")
        out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                             text=True, check=True).stdout
    assert "is in use by process" in out and "first" in out
    with RunFolder(tmp_path):  # released: the next one gets it
        pass


def test_verify_refuses_unlisted_changed_and_incomplete(tmp_path):
    with RunFolder(tmp_path) as run:
        with run.stage("pack") as staging:
            (staging / "metrics.json").write_text("{}")
    verify_files(tmp_path, ["metrics.json"])
    (tmp_path / "mesh.vtu").write_bytes(b"stale")
    with pytest.raises(InputError, match="not part of the run"):
        verify_files(tmp_path, ["mesh.vtu"])
    (tmp_path / "metrics.json").write_text('{"changed": 1}')
    with pytest.raises(InputError, match="changed since"):
        verify_files(tmp_path, ["metrics.json"])
    manifest = json.loads((tmp_path / "run.json").read_text())
    manifest["state"] = "writing"
    (tmp_path / "run.json").write_text(json.dumps(manifest))
    with pytest.raises(InputError, match="incomplete run"):
        verify_files(tmp_path, [])


def test_out_naming_a_file_is_refused_before_any_work(examples, tmp_path, capsys):
    target = tmp_path / "afile"
    target.write_text("x")
    assert main(["run", str(examples / "powder_bed.toml"), "--out", str(target), *SMALL]) == 2
    assert "expected a folder, found a file" in capsys.readouterr().err


def test_rerun_with_fewer_stages_leaves_one_run(examples, tmp_path):
    scene = examples / "powder_bed_mesh.toml"
    assert main(["run", str(scene), "--out", str(tmp_path), "--quiet",
                 "--set", "mesh.formats=['vtu', 'inp']", "--set", "report={}"]) == 0
    assert (tmp_path / "mesh.inp").exists() and (tmp_path / "report.html").exists()
    assert main(["run", str(examples / "powder_bed.toml"), "--out", str(tmp_path), *SMALL]) == 0
    manifest = _one_run(tmp_path)
    assert sorted(manifest["files"]) == ["metrics.json", "packing.npz"]
    assert "mesh.inp" in manifest["removed"] and "figures" in manifest["removed"]


def test_mesh_of_the_folders_own_packing_joins_its_run(examples, tmp_path, capsys):
    assert main(["run", str(examples / "powder_bed_mesh.toml"), "--out", str(tmp_path),
                 "--quiet", "--set", "report={}"]) == 0
    run_id = read_manifest(tmp_path)["run"]
    assert main(["mesh", str(tmp_path / "packing.npz"), "--out", str(tmp_path), "--quiet",
                 "--set", "mesh.formats=['msh']", "--set", "mesh.relative_size=0.8"]) == 0
    manifest = _one_run(tmp_path)
    assert manifest["run"] == run_id  # the same run, its mesh remade and its report dropped
    assert "report" not in manifest["stages"] and not (tmp_path / "mesh.vtu").exists()
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["mesh"]["files"] == sorted(["mesh.msh", "surface.msh", "mesh.json"])
    assert main(["check", str(tmp_path / "mesh.msh")]) == 0
    assert main(["report", str(tmp_path), "--quiet"]) == 0
    _one_run(tmp_path)


def test_mesh_of_a_foreign_packing_starts_a_new_run(examples, tmp_path):
    first, second = tmp_path / "a", tmp_path / "b"
    for folder, seed in ((first, 1), (second, 2)):
        assert main(["run", str(examples / "powder_bed.toml"), "--out", str(folder), *SMALL,
                     "--set", f"packing.seed={seed}"]) == 0
    assert main(["mesh", str(first / "packing.npz"), "--out", str(second), "--quiet",
                 "--set", "mesh.formats=['vtu']", "--set", "mesh.relative_size=0.8"]) == 0
    manifest = _one_run(second)
    assert sorted(manifest["files"]) == ["mesh.json", "mesh.vtu", "surface.vtu"]
    assert manifest["inputs"]["packing"]["sha256"] == sha256(first / "packing.npz")


def test_check_and_report_refuse_a_file_of_another_run(examples, tmp_path, capsys):
    assert main(["run", str(examples / "powder_bed_mesh.toml"), "--out", str(tmp_path / "a"),
                 "--quiet"]) == 0
    assert main(["run", str(examples / "powder_bed_mesh.toml"), "--out", str(tmp_path / "b"),
                 "--quiet", "--set", "packing.seed=3"]) == 0
    (tmp_path / "b" / "mesh.json").write_bytes((tmp_path / "a" / "mesh.json").read_bytes())
    capsys.readouterr()
    assert main(["check", str(tmp_path / "b" / "mesh.vtu")]) == 2
    assert "changed since the run wrote it" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "b"), "--quiet"]) == 2
    assert not (tmp_path / "b" / "report.html").exists()


def test_a_failed_mesh_stage_in_a_rerun_leaves_no_old_mesh(examples, tmp_path, monkeypatch):
    from rvegen.errors import StageError

    assert main(["run", str(examples / "powder_bed_mesh.toml"), "--out", str(tmp_path),
                 "--quiet"]) == 0

    def broken(*args, **kwargs):
        raise StageError("gmsh failed: injected")

    monkeypatch.setattr("rvegen.pipeline.mesh", broken)
    assert main(["run", str(examples / "powder_bed_mesh.toml"), "--out", str(tmp_path),
                 "--quiet", "--set", "packing.seed=11"]) == 1
    manifest = _one_run(tmp_path)
    assert sorted(manifest["files"]) == ["metrics.json", "packing.npz"]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["seed"] == 11 and "injected" in metrics["mesh_error"]


# ------------------------------------------------------------------------------- limits
@pytest.mark.parametrize(("overrides", "key"), [
    (["container.size=[3000.0, 3000.0, 1.0]", "population.0.radius=0.1"], "limits.particles"),
    (["container.size=[100000.0, 100000.0, 5.0]"], "limits.particles"),
    (["packing.trials=100000000"], "limits.trials"),
    (["packing.max_particles=100", "container.size=[60000.0, 60000.0, 5.0]"], "limits.memory_gib"),
])
def test_limits_refuse_before_any_work(tmp_path, capsys, overrides, key):
    scene = tmp_path / "mono.toml"
    scene.write_text('[container]\nsize = [10.0, 10.0, 6.0]\n[[population]]\nname = "grains"\n'
                     'radius = 1.0\n[packing]\nmethod = "drop"\n')
    args = [item for o in overrides for item in ("--set", o)]
    assert main(["pack", str(scene), "--out", str(tmp_path / "o"), "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert f"'{key}'" in err and "would" in err
    assert not (tmp_path / "o").exists()


def test_a_limit_can_be_raised_in_the_scene(examples, tmp_path):
    from rvegen.limits import check_scene
    from rvegen.scene import load_scene

    big = ["container.size=[400.0, 400.0, 20.0]"]
    with pytest.raises(SceneError, match="limits.particles"):
        check_scene(load_scene(examples / "powder_bed.toml", [*big, "limits.particles=1000"]))
    check_scene(load_scene(examples / "powder_bed.toml", [*big, "limits.particles=1e6"]))


def test_mesh_limit_is_checked_on_the_packing(tmp_path, capsys):
    from rvegen.packing import Packing

    packing = Packing.spheres(np.array([[2.0, 2.0, 1.0]]), np.array([1.0]),
                              box=np.array([[0, 0, 0], [4.0, 4.0, 4.0]]), periodic=(True, True, False))
    packing.save(tmp_path / "p.npz")
    assert main(["mesh", str(tmp_path / "p.npz"), "--out", str(tmp_path / "m"),
                 "--set", "mesh.size=0.002", "--quiet"]) == 2
    assert "limits.elements" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def test_a_mesh_that_fails_its_certificate_is_kept_and_metrics_say_why(examples, tmp_path,
                                                                      monkeypatch):
    import rvegen.verify_mesh as verify_mesh

    real = verify_mesh.certify_mesh_file

    def failing(*args, **kwargs):
        certificate = real(*args, **kwargs)
        certificate.ok = False
        certificate.failures = ["positive_volumes: injected"]
        return certificate

    monkeypatch.setattr(verify_mesh, "certify_mesh_file", failing)
    assert main(["run", str(examples / "powder_bed_mesh.toml"), "--out", str(tmp_path),
                 "--quiet", "--set", "mesh.formats=['vtu']"]) == 1
    manifest = _one_run(tmp_path)
    assert manifest["stages"]["mesh"]["status"] == "failed"
    assert "mesh.vtu" in manifest["files"]  # kept for inspection
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert "injected" in metrics["mesh_error"] and "mesh" not in metrics
