"""The report renders offscreen; its images are real; its numbers are metrics.json's."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from rvegen.cli import main


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, examples_dir=None):
    from tests.conftest import ROOT

    out = tmp_path_factory.mktemp("run")
    scene = out / "scene.toml"
    text = (ROOT / "examples" / "powder_bed_mesh.toml").read_text()
    text = text.replace('contacts = "neck"', 'contacts = "gap"').replace("neck_radius = 0.2",
                                                                       "gap = 0.04")
    scene.write_text(text + "\n[report]\n")
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    return out


def _lookup(data, dotted):
    node = data
    for part in dotted.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


def test_every_image_exists_and_is_not_blank(run_dir):
    from PIL import Image

    page = (run_dir / "report.html").read_text()
    images = re.findall(r'<img src="([^"]+)"', page)
    assert len(images) >= 8
    for name in images:
        pixels = np.asarray(Image.open(run_dir / name).convert("L"), dtype=float)
        assert pixels.std() > 5.0, name


def test_every_number_is_the_one_in_the_json_files(run_dir):
    page = (run_dir / "report.html").read_text()
    metrics = json.loads((run_dir / "metrics.json").read_text())
    mesh = json.loads((run_dir / "mesh.json").read_text())
    found = re.findall(r'data-key="([^"]+)">([^<]+)<', page)
    assert len(found) > 20
    for key, text in found:
        value = _lookup(mesh, key[5:]) if key.startswith("mesh.") else _lookup(metrics, key)
        assert float(text) == pytest.approx(float(value), rel=1e-5), key


def test_page_is_self_contained(run_dir):
    page = (run_dir / "report.html").read_text()
    assert "<script" not in page
    assert not re.search(r'(src|href)="https?://', page)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert "report" in metrics["timings"]


def test_report_of_a_failed_mesh_stage_still_renders(tmp_path, monkeypatch, capsys):
    import gmsh

    from tests.conftest import ROOT

    def broken(dim=3):
        raise Exception("simulated failure")

    monkeypatch.setattr(gmsh.model.mesh, "generate", broken)
    scene = tmp_path / "scene.toml"
    scene.write_text((ROOT / "examples" / "powder_bed_mesh.toml").read_text() + "\n[report]\n")
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 1
    page = (out / "report.html").read_text()
    assert "mesh stage failed" in page and "simulated failure" in page
    assert "packing_3d.png" in page
    assert main(["report", str(out), "--quiet"]) == 0


def test_report_needs_a_run_folder(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "metrics.json" in capsys.readouterr().err


@pytest.fixture(scope="module")
def optimized_dir(tmp_path_factory):
    from tests.conftest import ROOT

    out = tmp_path_factory.mktemp("optimized")
    scene = out / "scene.toml"
    scene.write_text((ROOT / "examples" / "cones_1a.toml").read_text() + "\n[report]\n")
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--set", "packing.starts=2",
                 "--set", "packing.time_limit=6"]) == 0
    return out


def test_optimized_report_shows_layout_container_and_history(optimized_dir):
    from PIL import Image

    page = (optimized_dir / "report.html").read_text()
    images = re.findall(r'<img src="([^"]+)"', page)
    assert "figures/solver_history.png" in images and "figures/packing_xy.png" in images
    for name in images:
        pixels = np.asarray(Image.open(optimized_dir / name).convert("L"), dtype=float)
        assert pixels.std() > 5.0, name
    metrics = json.loads((optimized_dir / "metrics.json").read_text())
    found = re.findall(r'data-key="([^"]+)">([^<]+)<', page)
    assert {"box_volume", "packing_density", "box.1.2"} <= {key for key, _ in found}
    for key, text in found:
        assert float(text) == pytest.approx(float(_lookup(metrics, key)), rel=1e-5), key
    assert "<script" not in page
