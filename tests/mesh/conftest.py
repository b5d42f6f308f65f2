"""Fixtures for meshing tests: small packings, a gmsh guard."""

from __future__ import annotations

import numpy as np
import pytest

from rvegen.packing import ELLIPSOID, SPHERE, TRUNCATED_CONE, Packing


@pytest.fixture(autouse=True)
def no_gmsh_session_leaks():
    """Every test leaves gmsh finalised, whatever happened in it."""
    yield
    import gmsh

    leaked = gmsh.isInitialized()
    if leaked:
        gmsh.finalize()
    assert not leaked, "a gmsh session was left open"


@pytest.fixture(scope="session")
def small_bed() -> Packing:
    """A drop-and-roll bed of 19 unit spheres in a 6 x 6 x 4 periodic cell."""
    from rvegen.scene import parse_scene
    from rvegen.sequential.deposition import deposit

    scene = parse_scene({"container": {"size": [6.0, 6.0, 4.0]},
                         "population": [{"name": "grains", "radius": 1.0}],
                         "packing": {"seed": 3}})
    packing, _ = deposit(scene.container, scene.populations, scene.packing)
    return packing


def mixed_bodies() -> Packing:
    """A sphere, a rotated ellipsoid and a truncated cone inside a closed box."""
    angle = 0.6
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                    [0, 0, 1.0]])
    tilt = np.array([[1, 0, 0], [0, np.cos(0.4), -np.sin(0.4)], [0, np.sin(0.4), np.cos(0.4)]])
    return Packing(box=np.array([[0, 0, 0], [6.0, 6.0, 6.0]]), periodic=np.zeros(3, bool),
                   kind=np.array([SPHERE, ELLIPSOID, TRUNCATED_CONE]),
                   center=np.array([[1.5, 1.5, 1.5], [4.2, 4.0, 2.0], [2.5, 4.0, 4.2]]),
                   rotation=np.stack([np.eye(3), rot, tilt]),
                   dims=np.array([[1.0, 1.0, 1.0], [1.4, 0.8, 0.6], [1.0, 0.5, 1.6]]),
                   phase=np.array([0, 1, 2]), population_names=["ball", "spheroid", "cone"])


def unit_cell(centres, radius, folder, formats, relative_size, order=1):
    """Mesh equal spheres in the unit cube, periodic in x, y, z, through ``rvegen mesh``.

    Returns the output folder; the cell the solver tests share (a simple cubic
    array is one centre at the middle).
    """
    from rvegen.cli import main

    centres = np.asarray(centres, dtype=float)
    Packing.spheres(centres, np.full(len(centres), radius),
                    box=np.array([[0, 0, 0], [1.0, 1.0, 1.0]]), periodic=(True, True, True),
                    population_names=["grains"]).save(folder / "cell.npz")
    out = folder / "rve"
    assert main(["mesh", str(folder / "cell.npz"), "--out", str(out), "--quiet",
                 "--set", f"mesh.formats={list(formats)}",
                 "--set", f"mesh.relative_size={relative_size}",
                 "--set", f"mesh.order={order}"]) == 0
    return out
