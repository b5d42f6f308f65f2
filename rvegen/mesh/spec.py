"""The scene's ``[mesh]`` table: element size, order, algorithm, contact effect, formats.

Parsed with the same validator as the rest of the scene, so every error names
its entry (``mesh.neck_radius``). Importing this module loads no mesher.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rvegen.errors import SceneError
from rvegen.tables import Table

__all__ = ["MeshSpec", "parse_mesh", "FORMATS", "ALGORITHMS", "SURFACE_ALGORITHMS", "CONTACTS"]

#: output formats; "msh" is gmsh MSH 4.1, "msh22" the older MSH 2.2
FORMATS = ("msh", "msh22", "vtu", "xdmf", "inp")
#: gmsh's Mesh.Algorithm3D codes
ALGORITHMS = {"delaunay": 1, "frontal": 4, "hxt": 10}
#: gmsh's Mesh.Algorithm (2-D) codes
SURFACE_ALGORITHMS = {"frontal-delaunay": 6, "meshadapt": 1, "delaunay": 5}
CONTACTS = ("neck", "gap")
OPTIMIZERS = ("default", "netgen", "none")


@dataclass(frozen=True)
class MeshSpec:
    """How to mesh a packing; see ``docs/scene.md``, section ``[mesh]``.

    Attributes
    ----------
    size, relative_size
        Element size: absolute, or as a fraction of the smallest particle
        radius (exactly one applies; default ``relative_size = 0.5``).
    min_size_ratio
        Smallest element size as a fraction of the element size.
    contact_refinement
        Element size near contacts (necks, gaps) as a fraction of the element size.
    order
        Element order, 1 or 2.
    algorithm
        3-D algorithm: ``"hxt"``, ``"delaunay"`` or ``"frontal"``.
    surface_algorithm
        2-D algorithm: ``"frontal-delaunay"`` (the default), ``"meshadapt"`` or ``"delaunay"``.
    optimizer
        ``"default"`` (gmsh's tetrahedral optimiser), ``"netgen"`` or ``"none"``.
    threads
        Threads gmsh may use.
    formats
        Output formats (``msh``, ``msh22``, ``vtu``, ``xdmf``, ``inp``).
    contacts
        ``None`` (contacts left as they are), ``"neck"`` or ``"gap"``.
    neck_radius
        Neck radius as a fraction of the smaller radius of the pair.
    gap
        Opened gap as a fraction of the smaller radius of the pair.
    contact_tolerance
        A pair is in contact when its surface gap is at most this fraction of
        the smaller radius.
    face_tolerance
        A particle whose extent comes within this fraction of its radius of a
        box face counts as tangent to it; the cut is moved away.
    quality_floor
        After gmsh's optimiser, elements below this SICN are improved by local
        operations (``rvegen/mesh/improve.py``); 0 turns that off.
    refine_rounds
        Where elements stay below the floor, the model is meshed again up to this many
        times, finer at those places (``rvegen/mesh/refine.py``); 0 turns that off.
    interphase
        ``None`` (no interphase), one shell thickness for every population, or
        ``((name, thickness), ...)`` per population name (the others get none).
    """

    size: float | None = None
    relative_size: float | None = 0.5
    min_size_ratio: float = 0.2
    contact_refinement: float = 1.0
    order: int = 1
    algorithm: str = "hxt"
    surface_algorithm: str = "frontal-delaunay"
    optimizer: str = "default"
    threads: int = 1
    formats: tuple[str, ...] = ("msh", "vtu")
    contacts: str | None = None
    neck_radius: float = 0.2
    gap: float = 0.02
    contact_tolerance: float = 0.01
    face_tolerance: float = 0.02
    interphase: float | tuple[tuple[str, float], ...] | None = None
    quality_floor: float = 0.1
    refine_rounds: int = 2

    def interphase_thickness(self, names: list[str]) -> list[float]:
        """The shell thickness of each population (0: none), in the order of ``names``.

        Raises
        ------
        SceneError
            A per-population table naming a population the packing does not have.
        """
        if self.interphase is None:
            return [0.0] * len(names)
        if isinstance(self.interphase, (int, float)):
            return [float(self.interphase)] * len(names)
        table = dict(self.interphase)
        unknown = sorted(set(table) - set(names))
        if unknown:
            raise SceneError(f"mesh.interphase.{unknown[0]}",
                             f"a population name ({', '.join(map(repr, names))})", unknown[0])
        return [float(table.get(name, 0.0)) for name in names]

    def element_size(self, smallest_radius: float) -> float:
        """The absolute element size for a packing whose smallest radius is given."""
        if self.size is not None:
            return self.size
        return float(self.relative_size or 0.5) * smallest_radius


def parse_mesh(data: Any, path: str = "mesh") -> MeshSpec:
    """Validate a ``[mesh]`` table."""
    table = Table(data, path)
    size = table.number("size", None, positive=True)
    relative = table.number("relative_size", None, positive=True)
    if size is not None and relative is not None:
        raise SceneError(f"{path}.relative_size", "either size or relative_size, not both")
    contacts = table.get("contacts")
    if contacts is not None and contacts not in CONTACTS:
        raise SceneError(table.entry("contacts"), "'neck' or 'gap' (or no entry)", contacts)
    for key, needs in (("neck_radius", "neck"), ("gap", "gap")):
        if table.has(key) and contacts != needs:
            raise SceneError(table.entry(key), f"no {key} unless contacts = '{needs}'",
                             table.get(key))
    neck_radius = table.number("neck_radius", 0.2, positive=True)
    if neck_radius >= 1.0:
        raise SceneError(table.entry("neck_radius"), "a fraction of the smaller radius below 1",
                         neck_radius)
    gap = table.number("gap", 0.02, positive=True)
    if gap >= 1.0:
        raise SceneError(table.entry("gap"), "a fraction of the smaller radius below 1", gap)
    order = table.integer("order", 1, minimum=1)
    if order > 2:
        raise SceneError(table.entry("order"), "1 or 2", order)
    formats = table.get("formats", ["msh", "vtu"])
    if (not isinstance(formats, list) or not formats
            or any(f not in FORMATS for f in formats)):
        raise SceneError(table.entry("formats"), f"a list drawn from {list(FORMATS)}", formats)
    optimizer = table.choice("optimizer", OPTIMIZERS, "default")
    if optimizer == "netgen" and contacts == "neck":
        # measured on 4 small monosize neck beds (gmsh 4.15): 3 segmentation faults,
        # which end the process with nothing said; the fourth lost quality (SICN 0.065)
        raise SceneError(table.entry("optimizer"), "'default' or 'none' with contacts = "
                         "'neck' (gmsh's Netgen optimiser crashes the process on neck beds)",
                         optimizer)
    interphase = _interphase(table)
    if interphase is not None and contacts == "neck":
        raise SceneError(table.entry("interphase"), "no interphase with contacts = 'neck' "
                         "(sintered necks join particles; an interphase belongs to inclusions "
                         "in a matrix: use contacts = 'gap' or none)", table.get("interphase"))
    spec = MeshSpec(
        size=size,
        relative_size=None if size is not None else (relative or 0.5),
        min_size_ratio=_fraction(table, "min_size_ratio", 0.2),
        contact_refinement=_fraction(table, "contact_refinement", 1.0),
        order=order,
        algorithm=table.choice("algorithm", tuple(ALGORITHMS), "hxt"),
        surface_algorithm=table.choice("surface_algorithm", tuple(SURFACE_ALGORITHMS),
                                       "frontal-delaunay"),
        optimizer=optimizer,
        threads=table.integer("threads", 1, minimum=1),
        formats=tuple(dict.fromkeys(formats)),
        contacts=contacts,
        neck_radius=neck_radius,
        gap=gap,
        contact_tolerance=table.number("contact_tolerance", 0.01, minimum=0.0),
        face_tolerance=table.number("face_tolerance", 0.02, minimum=0.0),
        interphase=interphase,
        quality_floor=_quality_floor(table),
        refine_rounds=table.integer("refine_rounds", 2, minimum=0),
    )
    table.finish()
    return spec


def _interphase(table: Any) -> float | tuple[tuple[str, float], ...] | None:
    """``mesh.interphase``: a thickness > 0, or a table of thicknesses per population name."""
    if not table.has("interphase"):
        return None
    value = table.get("interphase")
    if isinstance(value, dict):
        if not value:
            raise SceneError(table.entry("interphase"), "a thickness > 0, or a table of "
                             "population names and thicknesses", value)
        inner = Table(value, table.entry("interphase"))
        out = tuple((str(name), inner.number(str(name), positive=True)) for name in value)
        inner.finish()
        return out
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not math.isfinite(value) or not value > 0):
        raise SceneError(table.entry("interphase"), "a thickness > 0 (a length, in the "
                         "packing's units), or a table of population names and thicknesses",
                         value)
    return float(value)


def _quality_floor(table: Any) -> float:
    value = table.number("quality_floor", 0.1, minimum=0.0)
    if value >= 1.0:
        raise SceneError(table.entry("quality_floor"), "an SICN in [0, 1) (0 turns the "
                         "improvement off)", value)
    return value


def _fraction(table: Any, key: str, default: float) -> float:
    value = table.number(key, default, positive=True)
    if value > 1.0:
        raise SceneError(table.entry(key), "a fraction in (0, 1]", value)
    return value
