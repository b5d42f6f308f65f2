"""The shipped periodic composite example end to end, at small size: a periodic cell of
spheroids at a target fraction with a gap, meshed periodic and certified, and its
effective conductivity from scikit-fem within the Hashin-Shtrikman bounds."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("skfem", reason="scikit-fem is in the solvers extra")


def _example(examples: Path):
    spec = importlib.util.spec_from_file_location("conductivity", examples / "composite" / "conductivity.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_composite_example_is_within_the_hashin_shtrikman_bounds(tmp_path: Path, examples: Path) -> None:
    example = _example(examples)
    out = tmp_path / "rve"
    result = example.main([str(out), "--pack", "--set", "population.0.count=6",
                           "--set", "mesh.relative_size=0.8", "--set", "packing.starts=2",
                           "--set", "packing.time_limit=3600"])  # a slow machine reaches it too
    metrics = json.loads((out / "metrics.json").read_text())
    mesh = json.loads((out / "mesh.json").read_text())
    assert metrics["certificate"]["ok"] and metrics["solver_status"] == "target reached"
    assert 0.3 * (1 - 1e-6) <= metrics["volume_fraction"] <= 0.3
    assert mesh["certificate"]["ok"] and mesh["periodic"] == [True, True, True]
    assert mesh["certificate"]["checks"]["periodic"]
    tensor = np.array(result["tensor"])
    assert np.allclose(tensor, tensor.T, atol=1e-8 * np.abs(tensor).max())
    assert np.all(np.linalg.eigvalsh(tensor) > 0)
    assert result["within_hashin_shtrikman"] and result["diagonal_within_wiener"]
    assert result["hs_lower"] <= result["mean_diagonal"] <= result["hs_upper"]


def test_the_bounds_are_those_of_hashin_and_shtrikman(examples: Path) -> None:
    """Spheres of the better conductor: the lower bound is Maxwell-Garnett's formula."""
    bounds = _example(examples).bounds(0.3, 1.0, 10.0)
    beta = 9.0 / 12.0
    assert bounds["hs_lower"] == pytest.approx((1 + 2 * 0.3 * beta) / (1 - 0.3 * beta))
    assert bounds["wiener_lower"] < bounds["hs_lower"] < bounds["hs_upper"] < bounds["wiener_upper"]
    assert _example(examples).bounds(0.0, 1.0, 10.0)["hs_upper"] == pytest.approx(1.0)


def test_the_mori_tanaka_reference_of_spheres_is_maxwell_garnett(examples: Path) -> None:
    example = _example(examples)
    assert example.depolarisation(1.0) == pytest.approx(1 / 3)
    assert example.depolarisation(2.0) == pytest.approx(0.17356, abs=1e-5)  # prolate, e = sqrt(3)/2
    assert example.depolarisation(0.5) == pytest.approx(0.52720, abs=1e-5)  # oblate
    assert example.depolarisation(1.0 + 1e-6) == pytest.approx(1 / 3, abs=1e-5)
    assert example.mori_tanaka(0.3, 1.0, 1.0, 10.0) == pytest.approx(example.bounds(0.3, 1.0, 10.0)["hs_lower"])


def test_the_coated_sphere_example_is_within_the_three_phase_bounds(tmp_path: Path,
                                                                     examples: Path) -> None:
    """The interphase example end to end at small size: optimised spheres in a periodic
    cell, each with an interphase, meshed and certified; its three-phase conductivity lies
    within the n-phase Hashin-Shtrikman bounds and near the coated-sphere estimate."""
    example = _example(examples)
    out = tmp_path / "coated"
    result = example.main([str(out), "--pack", "--scene",
                           str(examples / "composite" / "coated_spheres.toml"),
                           "--set", "population.0.count=6", "--set", "mesh.relative_size=0.5",
                           "--set", "packing.time_limit=3600", "--interphase", "0.2"])
    mesh = json.loads((out / "mesh.json").read_text())
    assert mesh["certificate"]["ok"] and mesh["certificate"]["checks"]["phase_volumes"]
    assert mesh["phase_names"] == ["matrix", "particles", "particles interphase"]
    assert mesh["analytic_phase_volumes"] is not None  # spheres: exact interphase volumes
    assert 0.0 < mesh["volume_fraction"]["interphase_meshed"] < mesh["volume_fraction"]["meshed"]
    assert result["within_hashin_shtrikman"] and result["diagonal_within_wiener"]
    assert result["mean_diagonal"] == pytest.approx(result["coated_spheres"], rel=0.05)
    assert (out / "mesh.inp").read_text().count("ELSET=PARTICLES_INTERPHASE") == 1
