"""Limits checked before any work: the particles and elements a scene would make.

A scene that would fill the machine's memory (a billion particles, a box a
hundred thousand diameters wide, an element size a hundredth of a radius) is
refused at once, with the estimate and the ``[limits]`` entry that raises the
ceiling, instead of growing until the system kills it. The defaults suit a
machine of 16-32 GiB: about 1 kB per deposited sphere and 1.5 kB per
tetrahedron are what the stages hold at their peak.

``[limits]`` entries (all optional): ``particles`` (10,000,000), ``elements``
(10,000,000), ``trials`` (1000 drops per sphere), ``memory_gib`` (16, for the
deposition's cell grid and arrays).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rvegen.errors import SceneError
from rvegen.tables import Table

if TYPE_CHECKING:
    from rvegen.mesh.spec import MeshSpec
    from rvegen.packing import Packing
    from rvegen.scene import Scene

__all__ = ["Limits", "parse_limits", "check_scene", "check_mesh", "estimate_elements"]

#: tetrahedra gmsh makes per h^3 of volume (measured over the robustness study's beds)
TETS_PER_H3 = 7.0
#: the densest a random deposit gets (random close packing of spheres, with margin)
_DENSITY = 0.66
_BYTES_PER_SPHERE = 1000.0
_BYTES_PER_DROP = 24.0
_BATCH = 4096


@dataclass(frozen=True)
class Limits:
    """Ceilings on what a scene may ask for; see the module docstring."""

    particles: int = 10_000_000
    elements: int = 10_000_000
    trials: int = 1000
    memory_gib: float = 16.0


def parse_limits(data: Any, path: str = "limits") -> Limits:
    """Validate a ``[limits]`` table."""
    table = Table(data, path)
    defaults = Limits()
    limits = Limits(
        particles=_count(table, "particles", defaults.particles),
        elements=_count(table, "elements", defaults.elements),
        trials=_count(table, "trials", defaults.trials),
        memory_gib=table.number("memory_gib", defaults.memory_gib, positive=True),
    )
    table.finish()
    return limits


def _count(table: Table, key: str, default: int) -> int:
    """A positive count, written as an integer or a float such as 1e8."""
    value = table.get(key, default)
    if isinstance(value, float) and math.isfinite(value) and value == int(value):
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise SceneError(table.entry(key), "a positive whole number", value)
    return value


def _refuse(what: str, estimate: float, limit: float, key: str, advice: str) -> SceneError:
    return SceneError(f"limits.{key}", f"at most {limit:,.0f} {what} (this scene would make about "
                      f"{estimate:,.0f}; {advice}, or raise limits.{key})")


def _mean_sphere_volume(scene: Scene) -> float:
    import numpy as np

    rng = np.random.default_rng(0)
    total = 0.0
    for population in scene.populations:
        radii = population.radius.sample(rng, 4000)
        total += population.number_fraction * float(np.mean(4.0 / 3.0 * math.pi * radii**3))
    return total


def estimate_particles(scene: Scene) -> int:
    """Particles the scene's packing would hold at most."""
    if scene.packing.method == "optimize":
        return sum(int(p.count or 0) for p in scene.populations)
    counts = [p.count for p in scene.populations]
    fill = _DENSITY * math.prod(scene.container.size) / _mean_sphere_volume(scene)
    estimate = fill
    if all(c is not None for c in counts):
        estimate = min(estimate, float(sum(int(c or 0) for c in counts)))
    if scene.packing.max_particles is not None:
        estimate = min(estimate, float(scene.packing.max_particles))
    return int(math.ceil(estimate))


def estimate_elements(volume: float, size: float, order: int = 1) -> float:
    """Tetrahedra of a mesh of ``volume`` at element size ``size``."""
    del order  # the count of elements does not change with the order; their memory does
    return TETS_PER_H3 * volume / size**3


def check_scene(scene: Scene) -> None:
    """Refuse, before any work, a scene above its limits (a :class:`SceneError` naming the key)."""
    limits: Limits = getattr(scene, "limits", None) or Limits()
    particles = estimate_particles(scene)
    if particles > limits.particles:
        raise _refuse("particles", particles, limits.particles, "particles",
                      "use a smaller container, larger particles or packing.max_particles")
    if scene.packing.method == "drop":
        if scene.packing.trials > limits.trials:
            raise _refuse("trial drops per sphere", scene.packing.trials, limits.trials, "trials",
                          "shaking saturates after a few tens of trials")
        r_max = max(p.radius.largest for p in scene.populations)
        cell = 2.0 * sum(p.number_fraction * p.radius.mean() for p in scene.populations)
        lx, ly, lz = scene.container.size
        cells = max(1.0, lx // cell) * max(1.0, ly // cell) * (math.ceil((lz + 2 * r_max) / cell) + 1)
        memory = (8.0 * cells + _BYTES_PER_SPHERE * particles
                  + _BYTES_PER_DROP * _BATCH * scene.packing.trials) / 2**30
        if memory > limits.memory_gib:
            raise SceneError("limits.memory_gib", f"at most {limits.memory_gib:g} GiB for the "
                             f"deposition (this scene would take about {memory:,.1f} GiB: its cell "
                             f"grid has {cells:,.0f} cells for {particles:,} spheres; use a "
                             "smaller container or larger particles, or raise limits.memory_gib)")
    if scene.mesh is not None:
        r_min = min(p.radius.smallest for p in scene.populations)
        if scene.populations[0].dims is not None or scene.packing.method == "optimize":
            r_min = min(min(d for d in p.dims if d > 0) if p.dims is not None
                        else p.radius.smallest for p in scene.populations)
        if scene.packing.method == "optimize":
            solid = sum(int(p.count or 0) * (4.0 / 3.0 * math.pi * p.radius.largest**3)
                        for p in scene.populations)
            volume = solid / 0.3
        else:
            volume = math.prod(scene.container.size)
        _check_elements(volume, scene.mesh, r_min, limits)


def _check_elements(volume: float, spec: MeshSpec, r_min: float, limits: Limits) -> None:
    size = spec.element_size(r_min)
    elements = estimate_elements(volume, size, spec.order)
    if spec.contacts is not None and spec.contact_refinement < 1.0:
        elements *= 1.0 + 1.0 / spec.contact_refinement
    if elements > limits.elements:
        key = "mesh.size" if spec.size is not None else "mesh.relative_size"
        raise SceneError("limits.elements", f"at most {limits.elements:,} elements (a mesh of "
                         f"element size {size:g} in a volume of {volume:g} would have about "
                         f"{elements:,.0f}; coarsen {key}, or raise limits.elements)")


def check_mesh(packing: Packing, spec: MeshSpec, limits: Limits | None = None) -> None:
    """Refuse, before meshing, a mesh of ``packing`` above ``limits.elements``."""
    import numpy as np

    if packing.n == 0:
        return
    smallest = float(np.min(packing.dims[:, :2])) if packing.is_spheres else float(
        np.min(np.where(packing.dims > 0, packing.dims, np.inf)))
    _check_elements(float(np.prod(packing.size)), spec, smallest, limits or Limits())
