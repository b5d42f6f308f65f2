"""Scene files: what a user wants packed, and how.

A scene is a TOML file (reference: ``docs/scene.md``). :func:`load_scene`
reads and validates it; every error is a :class:`~rvegen.errors.SceneError`
naming the entry (``population.0.radius``) and what was expected. Command-line
overrides (``--set packing.trials=4``) are applied to the raw tables before
validation, so they are checked exactly like the file.
"""

from __future__ import annotations

import copy
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rvegen import distributions
from rvegen.distributions import SizeDistribution
from rvegen.errors import SceneError
from rvegen.limits import Limits, parse_limits
from rvegen.mesh.spec import MeshSpec, parse_mesh
from rvegen.orientation import LAWS, SPREAD_LAWS, OrientationLaw
from rvegen.tables import Table as _Table

__all__ = [
    "Scene", "Container", "Population", "PackingSpec", "AnalysisSpec",
    "load_scene", "parse_scene", "apply_overrides",
]

METHODS = ("drop", "optimize")
ROLLING = ("exact", "step")
SHAPES = ("sphere", "ellipsoid", "truncated_cone")
CONTAINER_SHAPES = ("cuboid", "cube")


@dataclass(frozen=True)
class Container:
    """The box particles are packed into, ``[0, size]``.

    ``shape`` is ``"box"`` for a given ``size`` (method ``drop``); for method
    ``optimize`` the size is found: ``"cuboid"`` (free edges), ``"cube"``, or
    ``"base"`` (``size[:2]`` given, the height found; ``size[2]`` is 0).
    """

    size: tuple[float, float, float]
    periodic: tuple[bool, bool, bool]
    shape: str = "box"


@dataclass(frozen=True)
class Population:
    """One kind of particle.

    ``dims`` is, for an ellipsoid, its semi-axes and, for a truncated cone,
    ``(bottom_radius, top_radius, height)``, as ``packing.npz``'s ``dims``;
    None for a sphere, whose size is ``radius``. The ``radius`` of a
    non-sphere is fixed at its bounding radius.
    """

    name: str
    shape: str
    radius: SizeDistribution
    number_fraction: float
    count: int | None = None
    dims: tuple[float, float, float] | None = None
    orientation: OrientationLaw | None = None  # method 'optimize': the drawn orientations


@dataclass(frozen=True)
class PackingSpec:
    """How the packing is made; see ``docs/scene.md`` for each entry."""

    method: str
    seed: int
    trials: int = 1
    rolling: str = "exact"
    step_angle: float = 0.01
    max_particles: int | None = None
    stop_after_rejections: int | None = None
    starts: int = 10
    time_limit: float = 60.0
    gap: float = 0.0
    rotations: bool = True
    tolerance: float = 1e-7
    neighbour_radius: float = 1.0
    hessian: str = "exact"
    smoothing: float = 1e-2
    rounds: int = 200
    target_fraction: float | None = None
    perturbations: int = 0
    perturbation_expansion: float = 0.3


@dataclass(frozen=True)
class AnalysisSpec:
    """Settings of the structure metrics (``metrics.json``)."""

    contact_tolerance: float = 1e-6
    core_margin: float | None = None
    pdf_r_max: float | None = None
    pdf_dr: float | None = None


@dataclass(frozen=True)
class Scene:
    """A validated scene."""

    container: Container
    populations: tuple[Population, ...]
    packing: PackingSpec
    analysis: AnalysisSpec = field(default_factory=AnalysisSpec)
    raw: dict[str, Any] = field(default_factory=dict, compare=False)
    source: Path | None = None
    mesh: MeshSpec | None = None
    report: bool = False
    limits: Limits = field(default_factory=Limits)

    @property
    def population_names(self) -> list[str]:
        """Names of the populations, in scene order (the packing's ``phase``)."""
        return [p.name for p in self.populations]


def _size_distribution(table: _Table, pop_path: str) -> SizeDistribution:
    """Radius law from ``radius`` or ``diameter`` (a number or a distribution table)."""
    if table.has("radius") and table.has("diameter"):
        raise SceneError(f"{pop_path}.diameter", "either radius or diameter, not both")
    key = "radius" if table.has("radius") else "diameter"
    if not table.has(key):
        raise SceneError(f"{pop_path}.radius", "a positive number or a distribution table")
    factor = 1.0 if key == "radius" else 0.5
    value = table.get(key)
    if not isinstance(value, dict):
        return distributions.fixed(factor * table.number(key, positive=True))
    law = _Table(value, table.entry(key))
    kind = law.choice("distribution", ("fixed", "normal", "lognormal"))
    if kind == "fixed":
        dist = distributions.fixed(factor * law.number("value", positive=True))
        law.finish()
        return dist
    low = factor * law.number("min", 0.0, minimum=0.0)
    high = law.number("max", None, positive=True)
    high = math.inf if high is None else factor * high
    if high <= low:
        raise SceneError(law.entry("max"), f"a number greater than min ({low / factor})", high / factor)
    if law.has("d50"):
        d = [law.number(k, positive=True) for k in ("d10", "d50", "d90")]
        if not d[0] < d[1] < d[2]:
            raise SceneError(law.entry("d10"), "d10 < d50 < d90", d)
        basis = law.choice("basis", ("number", "volume"), "number")
        if basis == "volume" and kind == "normal":
            raise SceneError(law.entry("basis"), "'number' for a normal law ('volume' needs lognormal)", basis)
        d10, d50, d90 = (factor * v for v in d)
        loc, scale = distributions.fit_quantiles(kind, d10, d50, d90, basis=basis)
        if kind == "lognormal":
            dist = SizeDistribution("lognormal", loc, scale, low, high)
        else:
            dist = distributions.normal(loc, scale, low, high)
    else:
        mean = law.number("mean", positive=True)
        sigma = law.number("sigma", positive=True)
        maker = distributions.normal if kind == "normal" else distributions.lognormal
        dist = maker(factor * mean, factor * sigma, low, high)
    if dist.kind == "normal" and low <= 0 and dist.loc - 4 * dist.scale <= 0:
        raise SceneError(law.entry("min"), "a positive lower bound: this normal law reaches zero size")
    p_lo, p_hi = dist.cdf_bounds()
    if p_hi - p_lo < 1e-9:
        raise SceneError(law.entry("max"), "bounds [min, max] that hold some of the distribution")
    law.finish()
    return dist


def _population(data: Any, index: int) -> tuple[Population, float | None]:
    path = f"population.{index}"
    table = _Table(data, path)
    name = table.get("name", f"population {index}")
    if not isinstance(name, str) or not name:
        raise SceneError(table.entry("name"), "a non-empty string", name)
    shape = table.choice("shape", SHAPES, "sphere")
    dims: tuple[float, float, float] | None = None
    if shape == "sphere":
        radius = _size_distribution(table, path)
    elif shape == "ellipsoid":
        axes = table.triple("semi_axes", float)
        if min(axes) <= 0:
            raise SceneError(table.entry("semi_axes"), "three positive semi-axes [a, b, c]", list(axes))
        dims = (float(axes[0]), float(axes[1]), float(axes[2]))
        radius = distributions.fixed(max(dims))
    else:
        r1 = table.number("bottom_radius", minimum=0.0)
        r2 = table.number("top_radius", minimum=0.0)
        height = table.number("height", positive=True)
        if max(r1, r2) <= 0:
            raise SceneError(table.entry("bottom_radius"),
                             "a positive radius for at least one base of a truncated cone", r1)
        dims = (float(r1), float(r2), float(height))
        radius = distributions.fixed(math.hypot(max(r1, r2), 0.5 * height))
    for key, allowed in (("semi_axes", "ellipsoid"), ("bottom_radius", "truncated_cone"),
                         ("top_radius", "truncated_cone"), ("height", "truncated_cone")):
        if table.has(key) and shape != allowed:
            raise SceneError(table.entry(key), f"no {key} for shape '{shape}' (only for '{allowed}')")
    if shape != "sphere" and (table.has("radius") or table.has("diameter")):
        key = "radius" if table.has("radius") else "diameter"
        raise SceneError(table.entry(key), f"no {key} for shape '{shape}' (its size is given by "
                         + ("semi_axes" if shape == "ellipsoid" else "bottom_radius, top_radius, height") + ")")
    fraction = table.number("number_fraction", None, positive=True)
    count = table.integer("count", None, minimum=1)
    if count is not None and fraction is not None:
        raise SceneError(table.entry("count"), "either count or number_fraction, not both")
    orientation = _orientation(table, shape)
    table.finish()
    return Population(name, shape, radius, 1.0, count, dims, orientation), fraction


def _orientation(table: _Table, shape: str) -> OrientationLaw | None:
    """A population's ``orientation`` law with its ``axis`` and ``spread`` (degrees)."""
    if not table.has("orientation"):
        for key in ("axis", "spread"):
            if table.has(key):
                raise SceneError(table.entry(key), f"no {key} without an orientation law "
                                 f"(orientation = {' | '.join(repr(v) for v in LAWS)})", table.get(key))
        return None
    if shape == "sphere":
        raise SceneError(table.entry("orientation"), "no orientation for shape 'sphere' (a sphere "
                         "has no axis to orient)", table.get("orientation"))
    law = table.choice("orientation", LAWS)
    axis = table.triple("axis", float, [0.0, 0.0, 1.0])
    norm = math.sqrt(sum(v * v for v in axis))
    if norm == 0.0:
        raise SceneError(table.entry("axis"), "a non-zero direction [x, y, z]", list(axis))
    if law in SPREAD_LAWS:
        spread = table.number("spread", positive=True)
        if spread > 90.0:
            raise SceneError(table.entry("spread"), "an angle in degrees, at most 90", spread)
    else:
        if table.has("spread"):
            raise SceneError(table.entry("spread"), "no spread for orientation "
                             f"'{law}' (only for {' and '.join(repr(v) for v in SPREAD_LAWS)})",
                             table.get("spread"))
        spread = 0.0
    if law == "random" and table.has("axis"):
        raise SceneError(table.entry("axis"), "no axis for orientation 'random'", list(axis))
    return OrientationLaw(law, tuple(v / norm for v in axis), spread)  # type: ignore[arg-type]


def _populations(raw: dict[str, Any]) -> tuple[Population, ...]:
    items = raw.get("population")
    if not isinstance(items, list) or not items:
        raise SceneError("population", "one or more [[population]] tables")
    parsed = [_population(item, k) for k, item in enumerate(items)]
    names = [p.name for p, _ in parsed]
    for k, name in enumerate(names):
        if name in names[:k]:
            raise SceneError(f"population.{k}.name", "a name not used by another population", name)
    counts = [p.count for p, _ in parsed]
    if any(c is not None for c in counts):
        if None in counts:
            k = counts.index(None)
            raise SceneError(f"population.{k}.count",
                             "a count for every population when one has a count")
        given = [int(c or 0) for c in counts]
        return tuple(Population(p.name, p.shape, p.radius, c / sum(given), c, p.dims, p.orientation)
                     for (p, _), c in zip(parsed, given))
    fractions = [f for _, f in parsed]
    if len(parsed) > 1 and any(f is None for f in fractions):
        k = fractions.index(None)
        raise SceneError(f"population.{k}.number_fraction",
                         "a positive number (or a count) for every population of a mixture")
    weights = [1.0 if f is None else float(f) for f in fractions]
    total = float(sum(weights))
    return tuple(Population(p.name, p.shape, p.radius, w / total, None, p.dims, p.orientation)
                 for (p, _), w in zip(parsed, weights))


def _container(raw: dict[str, Any], method: str) -> Container:
    if "container" not in raw:
        if method == "optimize":
            return Container((0.0, 0.0, 0.0), (False, False, False), "cuboid")
        raise SceneError("container", "a [container] table with size = [x, y, z]")
    table = _Table(raw["container"], "container")
    if method == "optimize":
        if table.has("shape") and table.has("size"):
            raise SceneError("container.size", "either shape or size = [lx, ly] (a fixed base), not both")
        periodic = table.triple("periodic", bool, [False, False, False])
        if table.has("size"):
            base = table.get("size")
            if (not isinstance(base, list) or len(base) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0
                               for v in base)):
                raise SceneError("container.size", "a fixed base [lx, ly] of two positive numbers for "
                                 "method 'optimize' (the height is optimised)", base)
            table.finish()
            return Container((float(base[0]), float(base[1]), 0.0), periodic, "base")
        shape = table.choice("shape", CONTAINER_SHAPES, "cuboid")
        table.finish()
        return Container((0.0, 0.0, 0.0), periodic, shape)
    if table.has("shape"):
        raise SceneError("container.shape", "no shape for method 'drop' (give size = [x, y, z])",
                         table.get("shape"))
    size = table.triple("size", float)
    for axis, value in zip("xyz", size):
        if value <= 0:
            raise SceneError("container.size", f"positive edge lengths ({axis} is {value})", list(size))
    periodic = table.triple("periodic", bool, [True, True, False])
    table.finish()
    return Container(size, periodic)


_DROP_KEYS = ("trials", "rolling", "step_angle", "max_particles", "stop_after_rejections")
_OPTIMIZE_KEYS = ("starts", "time_limit", "gap", "rotations", "tolerance", "neighbour_radius",
                  "hessian", "smoothing", "rounds", "target_fraction", "perturbations",
                  "perturbation_expansion")


def _packing(raw: dict[str, Any]) -> PackingSpec:
    table = _Table(raw.get("packing", {}), "packing")
    method = table.choice("method", METHODS, "drop")
    seed = table.integer("seed", 0)
    foreign = _OPTIMIZE_KEYS if method == "drop" else _DROP_KEYS
    for key in foreign:
        if table.has(key):
            other = "optimize" if method == "drop" else "drop"
            raise SceneError(table.entry(key), f"no {key} for method '{method}' (it belongs to method "
                             f"'{other}')", table.get(key))
    if method == "optimize":
        spec = PackingSpec(
            method, seed,
            starts=table.integer("starts", 10, minimum=1),
            time_limit=table.number("time_limit", 60.0, positive=True),
            gap=table.number("gap", 0.0, minimum=0.0),
            rotations=table.boolean("rotations", True),
            tolerance=table.number("tolerance", 1e-7, positive=True),
            neighbour_radius=table.number("neighbour_radius", 1.0, positive=True),
            hessian=table.choice("hessian", ("exact", "lbfgs"), "exact"),
            smoothing=table.number("smoothing", 1e-2, positive=True),
            rounds=table.integer("rounds", 200, minimum=1),
            target_fraction=table.number("target_fraction", None, positive=True),
            perturbations=table.integer("perturbations", 0, minimum=0),
            perturbation_expansion=table.number("perturbation_expansion", 0.3, positive=True),
        )
        if spec.perturbation_expansion > 1.0:
            raise SceneError("packing.perturbation_expansion", "a relative expansion of at most 1 "
                             "(0.3: the edges grow by up to 30 %)", spec.perturbation_expansion)
        if spec.target_fraction is not None and spec.target_fraction >= 1.0:
            raise SceneError("packing.target_fraction", "a solid fraction below 1 (solid volume / "
                             "cell volume)", spec.target_fraction)
        if spec.smoothing > 0.1:
            raise SceneError("packing.smoothing", "a smoothing of at most 0.1", spec.smoothing)
        table.finish()
        return spec
    trials = table.integer("trials", 1, minimum=1)
    rolling = table.choice("rolling", ROLLING, "exact")
    if table.has("step_angle") and rolling != "step":
        raise SceneError("packing.step_angle", "no step_angle unless rolling = 'step'",
                         table.get("step_angle"))
    step = table.number("step_angle", 0.01, positive=True)
    if step > 0.1:
        raise SceneError("packing.step_angle", "an angle in radians of at most 0.1 (a step lets "
                         "spheres overlap by up to 2 x (r_max/r_min) x step_angle of the smaller "
                         "radius)", step)
    max_particles = table.integer("max_particles", None, minimum=1)
    stop = table.integer("stop_after_rejections", None, minimum=1)
    table.finish()
    return PackingSpec(method, seed, trials, rolling, step, max_particles, stop)


def _analysis(raw: dict[str, Any]) -> AnalysisSpec:
    table = _Table(raw.get("analysis", {}), "analysis")
    optional = {key: table.number(key, None, positive=True)
                for key in ("core_margin", "pdf_r_max", "pdf_dr")}
    spec = AnalysisSpec(table.number("contact_tolerance", 1e-6, positive=True), **optional)
    if spec.pdf_r_max is not None and spec.pdf_dr is not None and spec.pdf_dr >= spec.pdf_r_max:
        raise SceneError("analysis.pdf_dr", f"a bin width below pdf_r_max ({spec.pdf_r_max:g})",
                         spec.pdf_dr)
    table.finish()
    return spec


def _check_fits(container: Container, populations: tuple[Population, ...]) -> None:
    r_max = max(p.radius.largest for p in populations)
    for axis, (edge, periodic) in enumerate(zip(container.size, container.periodic)):
        if axis < 2 and periodic and edge <= 4 * r_max:
            raise SceneError("container.size",
                             f"periodic edges longer than 4 x the largest radius ({4 * r_max:g})",
                             list(container.size))
        if edge <= 2 * r_max:
            raise SceneError("container.size",
                             f"edges longer than the largest diameter ({2 * r_max:g})",
                             list(container.size))


def _check_optimize(container: Container, populations: tuple[Population, ...], packing: PackingSpec) -> None:
    for k, pop in enumerate(populations):
        if pop.count is None:
            raise SceneError(f"population.{k}.count", "a count for every population with method 'optimize'")
        if pop.shape == "sphere" and pop.radius.kind != "fixed":
            raise SceneError(f"population.{k}.radius", "a fixed radius with method 'optimize' (one size "
                             "per population; use several populations for several sizes)")
    if container.shape == "base":
        for k, pop in enumerate(populations):
            if pop.shape == "sphere":
                need = 2 * pop.radius.largest
            elif pop.shape == "ellipsoid":
                need = 2 * min(pop.dims or (0.0,))
            else:
                r1, r2, h = pop.dims or (0.0, 0.0, 0.0)
                need = min(2 * max(r1, r2), h)
            need += 2 * packing.gap
            if min(container.size[:2]) <= need:
                raise SceneError("container.size", f"a base wider than population {k}'s narrowest "
                                 f"extent plus twice the gap ({need:g})", list(container.size[:2]))
            # a random start places bounding spheres, which must miss their own images
            reach = 2 * pop.radius.largest + packing.gap
            for axis in (0, 1):
                if container.periodic[axis] and container.size[axis] <= reach:
                    raise SceneError("container.size", f"periodic base edges longer than population "
                                     f"{k}'s bounding diameter plus the gap ({reach:g})",
                                     list(container.size[:2]))


def parse_scene(raw: dict[str, Any], source: Path | None = None) -> Scene:
    """Validate the tables of a scene (as ``tomllib`` returns them)."""
    if "scene" in raw and ("vary" in raw or "seeds" in raw):
        raise SceneError("scene", "a scene's tables, not a sweep file's (a file naming a base "
                         "scene with seeds or [vary] is run by 'rvegen sweep')")
    for key in raw:
        if key not in ("container", "population", "packing", "analysis", "mesh", "report",
                       "limits"):
            raise SceneError(key, "one of the tables container, population, packing, analysis, "
                             "mesh, report, limits", "an unknown table")
    packing = _packing(raw)
    container = _container(raw, packing.method)
    populations = _populations(raw)
    if packing.method == "drop":
        if not (container.periodic[0] and container.periodic[1]) or container.periodic[2]:
            raise SceneError("container.periodic",
                             "[true, true, false] for method 'drop' (walls are not simulated)",
                             list(container.periodic))
        for k, pop in enumerate(populations):
            if pop.shape != "sphere":
                raise SceneError(f"population.{k}.shape", "'sphere' for method 'drop' (ellipsoids and "
                                 "truncated cones are packed by method 'optimize')", pop.shape)
        _check_fits(container, populations)
    else:
        _check_optimize(container, populations, packing)
    analysis = _analysis(raw)
    if (analysis.core_margin is not None and packing.method == "drop"
            and 2 * analysis.core_margin >= container.size[2]):
        raise SceneError("analysis.core_margin",
                         f"a margin below half the container height ({container.size[2] / 2:g})",
                         analysis.core_margin)
    mesh = parse_mesh(raw["mesh"]) if "mesh" in raw else None
    if mesh is not None:  # a per-population interphase names populations of this scene
        mesh.interphase_thickness([pop.name for pop in populations])
    if "report" in raw:
        _Table(raw["report"], "report").finish()  # an empty table: make the report
    limits = parse_limits(raw.get("limits", {}))
    return Scene(container, populations, packing, analysis, copy.deepcopy(raw), source, mesh,
                 "report" in raw, limits)


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word such as step or drop


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``TABLE.KEY=VALUE`` overrides (values in TOML syntax) to a copy of ``raw``.

    ``population.0.count=9`` addresses the first population.
    """
    raw = copy.deepcopy(raw)
    for item in overrides:
        if "=" not in item:
            raise SceneError(item, "an override of the form TABLE.KEY=VALUE")
        path, text = item.split("=", 1)
        parts = path.strip().split(".")
        value = _parse_value(text.strip())
        if len(parts) == 1 and parts[0] and isinstance(value, dict):
            raw[parts[0]] = value  # a whole table, such as report={}
            continue
        if len(parts) < 2 or not all(parts):
            raise SceneError(path, "a dotted entry such as packing.trials (or TABLE={...})")
        node: Any = raw
        for depth, part in enumerate(parts[:-1]):
            where = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise SceneError(where, f"an index below {len(node)}", part)
                node = node[int(part)]
            else:
                node = node.setdefault(part, {})
            if not isinstance(node, (dict, list)):
                raise SceneError(where, "a table", node)
        if isinstance(node, list):
            raise SceneError(path, "an entry of a table, not a list element")
        node[parts[-1]] = value
    return raw


def load_scene(path: str | os.PathLike, overrides: list[str] | None = None) -> Scene:
    """Read, override and validate a scene file.

    Examples
    --------
    >>> scene = load_scene("examples/powder_bed.toml", ["packing.trials=4"])
    >>> scene.packing.trials
    4
    """
    path = Path(path)
    raw, _ = read_toml(path, "scene file")
    raw = apply_overrides(raw, overrides or [])
    return parse_scene(raw, path)


def read_toml(path: Path, what: str) -> tuple[dict[str, Any], str]:
    """The tables and the text of a TOML file; a :class:`SceneError` naming ``what`` otherwise."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SceneError(str(path), f"a readable {what}", exc.strerror) from exc
    except UnicodeDecodeError as exc:
        raise SceneError(str(path), f"a {what} in UTF-8 (TOML's encoding); byte "
                         f"{exc.start} is not UTF-8") from exc
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(str(path), f"valid TOML ({exc})") from exc
