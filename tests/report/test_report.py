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


def _images(page):
    """(file, embedded bytes) of every image of the page."""
    import base64

    found = re.findall(r'<img src="data:image/png;base64,([^"]+)" data-file="([^"]+)"', page)
    return [(name, base64.b64decode(data)) for data, name in found]


def test_every_image_is_embedded_is_the_file_beside_it_and_is_not_blank(run_dir):
    from PIL import Image

    page = (run_dir / "report.html").read_text()
    assert 'src="figures/' not in page  # the page stands alone
    images = _images(page)
    assert len(images) >= 8
    for name, data in images:
        assert (run_dir / name).read_bytes() == data, name
        pixels = np.asarray(Image.open(run_dir / name).convert("L"), dtype=float)
        assert pixels.std() > 5.0, name


def test_every_number_is_the_one_in_the_json_files(run_dir):
    page = (run_dir / "report.html").read_text()
    metrics = json.loads((run_dir / "metrics.json").read_text())
    mesh = json.loads((run_dir / "mesh.json").read_text())
    found = re.findall(r'data-key="([^"]+)" data-value="([^"]+)">([^<]+)<', page)
    assert len(found) > 20
    for key, full, text in found:
        value = _lookup(mesh, key[5:]) if key.startswith("mesh.") else _lookup(metrics, key)
        assert float(full) == float(value), key
        if key.startswith("timings."):
            continue  # shown as durations (0.77 s, 4 min 05 s)
        shown = float(text.replace("\u2009", ""))
        assert shown == pytest.approx(float(value), rel=5e-4), key  # 4 significant digits


def test_page_is_self_contained(run_dir):
    page = (run_dir / "report.html").read_text()
    assert "<script" not in page
    assert not re.search(r'(src|href)="https?://', page)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert "report" in metrics["timings"]
    assert 'data-key="timings.report"' in page  # the report lists its own time


def test_page_opens_with_a_verdict_and_shows_the_scene_as_written(run_dir):
    page = (run_dir / "report.html").read_text()
    verdict = re.search(r'<p class="verdict (ok|bad)">([^<]+)</p>', page)
    assert verdict and page.index(verdict.group(0)) < page.index("<h2>")
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert f"{metrics['n_particles']} particles" in verdict.group(2)
    assert "certified" in verdict.group(2) and "elements" in verdict.group(2)
    assert "[report]" in page and "contacts = &quot;gap&quot;" in page  # the TOML file's text
    assert not re.search(r"\d\.\d{6,} s", page)  # no times with six decimals


def test_report_renders_headless_without_warnings(run_dir, tmp_path):
    import shutil
    import subprocess
    import sys

    folder = tmp_path / "again"
    shutil.copytree(run_dir, folder)
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("DISPLAY",)}
    out = subprocess.run([sys.executable, "-m", "rvegen", "report", str(folder), "--quiet"],
                         capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stderr.strip() == "", out.stderr


def test_report_in_a_headless_browser(run_dir, tmp_path):
    """Rendered by Chromium: the page lays out (figures in a grid) and is not blank."""
    import shutil
    import subprocess

    from PIL import Image

    browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which(
        "google-chrome")
    if browser is None:
        pytest.skip("no Chromium on this machine (.ci/run installs it: apt-get install chromium)")
    shot = tmp_path / "page.png"
    done = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                           "--hide-scrollbars", "--window-size=1280,2400",
                           f"--screenshot={shot}", (run_dir / "report.html").as_uri()],
                          capture_output=True, text=True, timeout=180)
    assert shot.is_file(), done.stderr[-2000:]
    pixels = np.asarray(Image.open(shot).convert("L"), dtype=float)
    assert pixels.shape == (2400, 1280)
    assert pixels.std() > 20.0  # text and figures, not a blank page
    # the figures sit side by side: some row of the page is dark in both of its halves
    dark = pixels < 200
    rows = np.flatnonzero(dark[:, 100:600].any(axis=1) & dark[:, 700:1200].any(axis=1))
    assert rows.size > 300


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
    images = [name for name, _ in _images(page)]
    assert "figures/solver_history.png" in images and "figures/packing_xy.png" in images
    for name in images:
        pixels = np.asarray(Image.open(optimized_dir / name).convert("L"), dtype=float)
        assert pixels.std() > 5.0, name
    metrics = json.loads((optimized_dir / "metrics.json").read_text())
    found = re.findall(r'data-key="([^"]+)" data-value="([^"]+)">', page)
    assert {"box_volume", "packing_density", "box.1.2"} <= {key for key, _ in found}
    for key, full in found:
        assert float(full) == float(_lookup(metrics, key)), key
    assert "<script" not in page
