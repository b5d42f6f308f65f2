"""CalculiX runs the INP as written: periodic conduction and elasticity on a simple cubic array.

The decks are the ones shipped in ``examples/calculix/``. Conduction is checked
against Rayleigh's (1892) multipole result for a simple cubic array of spheres,
in the form of Perrins, McKenzie & McPhedran (1979, Proc. R. Soc. A 369, 207),
eq. (9) truncated after the f^(10/3) term:

    k/k_m = 1 + 3 f / (1/beta - f - 1.305 (a - 1)/(a + 4/3) f^(10/3)),  beta = (a - 1)/(a + 2)

with a = k_p / k_m (exact to 1e-3 at f = 0.2). The bulk modulus under a
hydrostatic strain must lie within the Hashin-Shtrikman bounds (1963).
"""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from rvegen.cli import main
from rvegen.packing import Packing
from tests.conftest import ROOT

CCX = shutil.which("ccx")
pytestmark = pytest.mark.skipif(CCX is None, reason="CalculiX (ccx) is not installed: "
                                "apt-get install calculix-ccx (.ci/run does)")

FRACTION = 0.2


def _rayleigh(f: float, ratio: float) -> float:
    beta = (ratio - 1) / (ratio + 2)
    return 1 + 3 * f / (1 / beta - f - 1.305 * (ratio - 1) / (ratio + 4 / 3) * f ** (10 / 3))


def _hashin_shtrikman_bulk(f, k_m, g_m, k_p, g_p):
    lower = k_m + f / (1 / (k_p - k_m) + 3 * (1 - f) / (3 * k_m + 4 * g_m))
    upper = k_p + (1 - f) / (1 / (k_m - k_p) + 3 * f / (3 * k_p + 4 * g_p))
    return lower, upper


def _moduli(e, nu):
    return e / (3 * (1 - 2 * nu)), e / (2 * (1 + nu))


@pytest.fixture(scope="module", params=[1, 2], ids=["order1", "order2"])
def cell(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(f"ccx{request.param}")
    radius = (FRACTION * 3 / (4 * np.pi)) ** (1 / 3)
    packing = Packing.spheres(np.array([[0.5, 0.5, 0.5]]), np.array([radius]),
                              box=np.array([[0, 0, 0], [1.0, 1.0, 1.0]]),
                              periodic=(True, True, True), population_names=["grains"])
    packing.save(folder / "sc.npz")
    out = folder / "rve"
    assert main(["mesh", str(folder / "sc.npz"), "--out", str(out), "--quiet",
                 "--set", "mesh.formats=['inp']", "--set", "mesh.relative_size=0.3",
                 "--set", f"mesh.order={request.param}"]) == 0
    for deck in ("heat.inp", "elastic.inp"):
        shutil.copy(ROOT / "examples" / "calculix" / deck, out / deck)
    return out, request.param


def _run(folder, deck):
    done = subprocess.run([CCX, deck], cwd=folder, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and "*ERROR" not in done.stdout, done.stdout[-3000:]
    sys.path.insert(0, str(ROOT / "examples" / "calculix"))
    try:
        import effective
    finally:
        sys.path.pop(0)
    return effective.main(deck, folder)


def test_the_inp_declares_what_calculix_needs(cell):
    folder, order = cell
    text = (folder / "mesh.inp").read_text()
    assert f"TYPE=C3D{4 if order == 1 else 10}," in text and "C3D10MH" not in text
    for name in ("ELSET=MATRIX", "ELSET=GRAINS", "ELSET=EALL", "NSET=XMIN", "NSET=ZMAX",
                 "NSET=REFX"):
        assert name in text
    width = max(len(field.strip()) for line in text.splitlines()[:200] if line[:1].isdigit()
                for field in line.split(","))
    assert width <= 20  # CalculiX reads at most 20 characters a field


def test_calculix_conduction_matches_rayleigh(cell):
    folder, order = cell
    k_eff = _run(folder, "heat")
    exact = _rayleigh(FRACTION, 10.0)
    # P1 on straight-sided tets converges from above, curved P2 much faster
    assert k_eff == pytest.approx(exact, rel=0.03 if order == 1 else 0.01)


def test_calculix_bulk_modulus_lies_within_hashin_shtrikman(cell):
    folder, order = cell
    k_eff = _run(folder, "elastic")
    k_m, g_m = _moduli(3.0, 0.35)
    k_p, g_p = _moduli(70.0, 0.22)
    lower, upper = _hashin_shtrikman_bulk(FRACTION, k_m, g_m, k_p, g_p)
    assert lower * (1 - 1e-3) <= k_eff <= upper
    assert k_eff == pytest.approx(lower, rel=0.03)  # an array of spheres sits near the lower bound


def _hashin_shtrikman_shear(f, k_m, g_m, k_p, g_p):
    lower = g_m + f / (1 / (g_p - g_m) + 6 * (k_m + 2 * g_m) * (1 - f) / (5 * g_m * (3 * k_m + 4 * g_m)))
    upper = g_p + (1 - f) / (1 / (g_m - g_p) + 6 * (k_p + 2 * g_p) * f / (5 * g_p * (3 * k_p + 4 * g_p)))
    return lower, upper


def _random_periodic_spheres(n, fraction, seed, clearance=0.15):
    """Equal spheres placed at random in the periodic unit cube, kept ``clearance`` r apart."""
    rng = np.random.default_rng(seed)
    radius = (fraction * 3 / (4 * np.pi * n)) ** (1 / 3)
    centres = []
    while len(centres) < n:
        candidate = rng.random(3)
        gaps = [np.linalg.norm((candidate - c + 0.5) % 1.0 - 0.5) for c in centres]
        if all(g > (2 + clearance) * radius for g in gaps):
            centres.append(candidate)
    return Packing.spheres(np.array(centres), np.full(n, radius),
                           box=np.array([[0, 0, 0], [1.0, 1.0, 1.0]]), periodic=(True, True, True),
                           population_names=["grains"])


def test_calculix_random_periodic_composite_lies_within_hashin_shtrikman(tmp_path):
    """A random periodic RVE (12 spheres, seeded, most crossing the faces; f = 0.15): its bulk
    and shear moduli under periodic strains lie within the Hashin-Shtrikman bounds."""
    fraction = 0.15
    _random_periodic_spheres(12, fraction, seed=5).save(tmp_path / "rve.npz")
    out = tmp_path / "rve"
    assert main(["mesh", str(tmp_path / "rve.npz"), "--out", str(out), "--quiet",
                 "--set", "mesh.formats=['inp']", "--set", "mesh.relative_size=0.6"]) == 0
    for deck in ("elastic.inp", "shear.inp"):
        shutil.copy(ROOT / "examples" / "calculix" / deck, out / deck)
    k_m, g_m = _moduli(3.0, 0.35)
    k_p, g_p = _moduli(70.0, 0.22)
    import json

    meshed = json.loads((out / "mesh.json").read_text())["volume_fraction"]["meshed"]
    k_eff = _run(out, "elastic")
    g_eff = _run(out, "shear")
    k_bounds = _hashin_shtrikman_bulk(meshed, k_m, g_m, k_p, g_p)
    g_bounds = _hashin_shtrikman_shear(meshed, k_m, g_m, k_p, g_p)
    assert k_bounds[0] <= k_eff <= k_bounds[1], (k_eff, k_bounds)
    assert g_bounds[0] <= g_eff <= g_bounds[1], (g_eff, g_bounds)
