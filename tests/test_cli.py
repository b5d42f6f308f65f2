"""The rvegen command, in-process and as a new user would start it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rvegen.cli import main
from rvegen.packing import load_packing

SMALL = ["--set", "container.size=[10.0, 10.0, 10.0]", "--quiet"]


def test_help_and_version_load_no_heavy_modules():
    code = ("import sys; from rvegen.cli import main\n"
            "try:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('numba', 'scipy', 'matplotlib', 'gmsh', 'vtk') if m in sys.modules]\n"
            "print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().endswith("[]"), out.stdout
    assert out.stdout.startswith("rvegen ")


def test_help_lists_the_stages(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    for command in ("run", "pack", "check"):
        assert command in text


def test_run_writes_packing_and_metrics(examples, tmp_path):
    out = tmp_path / "bed"
    assert main(["run", str(examples / "powder_bed.toml"), "--out", str(out), *SMALL]) == 0
    packing = load_packing(out / "packing.npz")
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("n_particles", "packing_density", "mean_coordination", "coordination_histogram",
                "box", "timings", "seed"):
        assert key in metrics
    assert metrics["n_particles"] == packing.n
    assert metrics["seed"] == 7
    assert set(metrics["timings"]) >= {"pack"}
    assert metrics["certificate"]["ok"]
    np.testing.assert_allclose(metrics["box"], packing.box)


def test_o_is_short_for_out(examples, tmp_path):
    assert main(["pack", str(examples / "powder_bed.toml"), "-o", str(tmp_path / "bed"), *SMALL,
                 "--set", "packing.trials=1"]) == 0
    assert (tmp_path / "bed" / "packing.npz").is_file()


def test_pack_then_check(examples, tmp_path, capsys):
    out = tmp_path / "bed"
    assert main(["pack", str(examples / "powder_bed.toml"), "--out", str(out), *SMALL,
                 "--set", "packing.trials=1"]) == 0
    assert main(["check", str(out / "packing.npz")]) == 0
    assert "PASS" in capsys.readouterr().out


def test_check_fails_on_overlap(tmp_path, capsys):
    from rvegen.packing import Packing

    bad = Packing.spheres(np.array([[2.0, 2.0, 1.0], [3.0, 2.0, 1.0]]), np.array([1.0, 1.0]),
                          box=np.array([[0, 0, 0], [8.0, 8.0, 8.0]]), periodic=(True, True, False))
    bad.save(tmp_path / "bad.npz")
    assert main(["check", str(tmp_path / "bad.npz")]) == 1
    assert "FAIL" in capsys.readouterr().out


def test_bad_scene_exits_2_and_names_the_entry(examples, tmp_path, capsys):
    status = main(["run", str(examples / "powder_bed.toml"), "--out", str(tmp_path),
                   "--set", "packing.trials=0"])
    assert status == 2
    assert "packing.trials" in capsys.readouterr().err
    assert not (tmp_path / "packing.npz").exists()


def test_bad_input_file_exits_2(tmp_path, capsys):
    (tmp_path / "broken.npz").write_bytes(b"not a zip")
    assert main(["check", str(tmp_path / "broken.npz")]) == 2
    np.savez(tmp_path / "partial.npz", box=np.zeros((2, 3)))
    assert main(["check", str(tmp_path / "partial.npz")]) == 2
    assert "missing key 'periodic'" in capsys.readouterr().err


def test_console_script_runs(examples, tmp_path):
    out = subprocess.run(["rvegen", "pack", str(examples / "powder_bed.toml"), "--out",
                          str(tmp_path), *SMALL], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_stepped_rolling_is_certified_against_its_own_bound(examples, tmp_path, capsys):
    out = tmp_path / "stepped"
    status = main(["run", str(examples / "powder_bed.toml"), "--out", str(out), *SMALL,
                   "--set", "packing.rolling=step", "--set", "packing.step_angle=0.02",
                   "--set", "packing.trials=1"])
    assert status == 0
    certificate = json.loads((out / "metrics.json").read_text())["certificate"]
    assert certificate["overlap_tolerance"] == pytest.approx(2 * 2 * 0.02)
    assert 1e-9 < certificate["max_overlap"] <= certificate["overlap_tolerance"]
    # check holds the packing to the bound it states, and says so; a strict bound fails it
    assert main(["check", str(out / "packing.npz")]) == 0
    assert "bound stated by the packing" in capsys.readouterr().out
    assert main(["check", str(out / "packing.npz"), "--overlap-tolerance", "1e-9"]) == 1
