"""Effective properties from a CalculiX run of heat.inp or elastic.inp.

    python effective.py heat       # k_eff from the volume-averaged heat flux
    python effective.py elastic    # K_eff from the volume-averaged stress
    python effective.py shear      # G_eff (the xy shear modulus) from it

Reads ``<deck>.dat`` (written by ``ccx <deck>``) and ``mesh.inp``'s box line.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np


def volume_average(dat: Path, quantity: str) -> np.ndarray:
    """Volume average of an integration-point quantity printed by *EL PRINT (with EVOL)."""
    values: dict[int, list[list[float]]] = {}
    volumes: dict[int, float] = {}
    block = None
    for line in dat.read_text().splitlines():
        low = line.strip().lower()
        if low.startswith(quantity):
            block = "q"
            continue
        if low.startswith("volume"):
            block = "v"
            continue
        parts = line.split()
        if not parts or not re.fullmatch(r"\d+", parts[0]):
            continue
        if block == "q":
            values.setdefault(int(parts[0]), []).append([float(v) for v in parts[2:]])
        elif block == "v":
            volumes[int(parts[0])] = float(parts[1])
    ids = sorted(volumes)
    weights = np.array([volumes[e] for e in ids])
    means = np.array([np.mean(values[e], axis=0) for e in ids])
    return (means * weights[:, None]).sum(axis=0) / weights.sum()


def box_of(inp: Path) -> np.ndarray:
    for line in inp.read_text().splitlines()[:5]:
        if line.startswith("** box"):
            return np.array([float(v) for v in line.split(";")[0].split()[2:8]]).reshape(2, 3)
    raise SystemExit(f"{inp}: no '** box' line (not written by rvegen)")


def main(deck: str, folder: Path = Path(".")) -> float:
    size = np.diff(box_of(folder / "mesh.inp"), axis=0)[0]
    if deck == "heat":
        flux = volume_average(folder / "heat.dat", "heat flux")
        k_eff = -flux[0] * size[0] / 1.0  # mean gradient = jump / Lx = 1 / Lx
        print(f"k_eff = {k_eff:.6g} (flux {flux})")
        return k_eff
    stress = volume_average(folder / f"{deck}.dat", "stresses")
    if deck == "shear":  # sxy = 2 G eps_xy, eps_xy = 0.001 (the jumps are eps L)
        g_eff = stress[3] / (2 * 0.001)
        print(f"G_eff = {g_eff:.6g} (mean stress {stress})")
        return g_eff
    k_eff = stress[:3].sum() / 3.0 / (3 * 0.001)
    print(f"K_eff = {k_eff:.6g} (mean stress {stress})")
    return k_eff


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "heat")
