"""Mesh a packing: effects, OCC model, size fields, gmsh meshing, quality, extraction.

:func:`mesh_packing` runs in memory and returns a :class:`MeshResult`;
:func:`rvegen.mesh.output.write_mesh` writes its files.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rvegen.errors import StageError
from rvegen.mesh.child import CrashError, in_child
from rvegen.mesh.convex import convex_surfaces
from rvegen.mesh.effects import Prepared, prepare
from rvegen.mesh.extract import Extracted, extract
from rvegen.mesh.features import feature_fields
from rvegen.mesh.geometry import (
    Model,
    add_physical_groups,
    build_model,
    particles_of,
    phase_labels,
    set_periodic,
)
from rvegen.mesh.improve import improve_gmsh_mesh
from rvegen.mesh.poles import cuts
from rvegen.mesh.refine import MOST_SPOTS, SHRINK, add_spot_fields, spots_below
from rvegen.mesh.session import gmsh_session
from rvegen.mesh.sizing import (
    GAP_QUALITY_LENS,
    LENS_FACTOR,
    contact_fields,
    gap_sizes,
    install_background,
    interphase_fields,
)
from rvegen.mesh.spec import ALGORITHMS, SURFACE_ALGORITHMS, MeshSpec
from rvegen.packing import SPHERE, Packing
from rvegen.shapes import inradius

__all__ = ["MeshResult", "mesh_packing"]


@dataclass
class MeshResult:
    """A meshed RVE and what was done to make it."""

    extracted: Extracted
    prepared: Prepared
    model: Model
    spec: MeshSpec
    names: list[str]
    report: dict[str, Any] = field(default_factory=dict)
    msh: dict[str, bytes] = field(default_factory=dict)

    @property
    def phase_labels(self) -> list[str]:
        """Phase names by phase index (``matrix``, populations, interphases)."""
        return phase_labels(self.names, bool(self.prepared.shells))


def _options(gmsh: Any, spec: MeshSpec, size: float, r_min: float) -> None:
    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
    gmsh.option.setNumber("Mesh.MeshSizeMin", size * spec.min_size_ratio)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", max(6, round(2 * math.pi * r_min / size)))
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 1)
    gmsh.option.setNumber("Mesh.Algorithm3D", ALGORITHMS[spec.algorithm])
    gmsh.option.setNumber("Mesh.Algorithm", SURFACE_ALGORITHMS[spec.surface_algorithm])
    gmsh.option.setNumber("Mesh.Optimize", 0)
    gmsh.option.setNumber("Mesh.MaxNumThreads3D", spec.threads)
    gmsh.option.setNumber("Mesh.ElementOrder", 1)


def _quality(gmsh: Any, tags: np.ndarray, floor: float = 0.1
             ) -> tuple[dict[str, dict[str, float]], np.ndarray]:
    """gmsh's SICN of the elements: min, 1st percentile, median, counts below 0.1 and below
    ``floor``; and the values."""
    q = np.asarray(gmsh.model.mesh.getElementQualities(tags, "minSICN"))
    out = {"minSICN": {"min": float(q.min()), "p1": float(np.percentile(q, 1)),
                       "median": float(np.median(q)), "below_0.1": int(np.sum(q < 0.1)),
                       "below_floor": int(np.sum(q < floor))}}
    return out, q


def scaled_jacobian(extracted: Extracted) -> dict[str, float]:
    """pyvista's (VTK's) scaled Jacobian of the corner tetrahedra: min, 1st percentile, median."""
    import pyvista as pv

    corners = extracted.volume_cells[:, :4]
    cells = np.hstack([np.full((len(corners), 1), 4), corners]).ravel()
    grid = pv.UnstructuredGrid(cells, np.full(len(corners), pv.CellType.TETRA),
                               extracted.points)
    values = np.asarray(grid.cell_quality("scaled_jacobian").cell_data["scaled_jacobian"])
    return {"min": float(values.min()), "p1": float(np.percentile(values, 1)),
            "median": float(np.median(values)), "below_0.1": int(np.sum(values < 0.1))}


def _pair_list(pairs: np.ndarray, shown: int = 8) -> str:
    """The first ``shown`` pairs as ``i-j, k-l``."""
    return ", ".join(f"{i}-{j}" for i, j in pairs[:shown])


def _contacts_hint(prepared: Prepared) -> str:
    pairs = prepared.contact_pairs
    if not len(pairs) or prepared.report.get("contacts"):
        return ""
    return (f"; {len(pairs)} particle pair(s) touch or nearly touch "
            f"(first: {_pair_list(pairs)}): set mesh.contacts = \"gap\" or \"neck\"")


def mesh_packing(packing: Packing, spec: MeshSpec, names: list[str] | None = None,
                 verbose: bool = False, progress: Callable[[str], None] | None = None
                 ) -> MeshResult:
    """Mesh the RVE of a packing as ``spec`` says; ``progress`` hears each gmsh phase.

    Raises
    ------
    StageError
        When gmsh fails; the message names the particles in contact and the
        effect that would cure it.
    """
    names = list(names if names is not None else packing.population_names)
    earlier: list[str] = []
    attempts = _WINDOW_ATTEMPTS if np.any(packing.periodic) else 1
    for attempt in range(attempts):
        timings: dict[str, float] = {}
        started = time.perf_counter()
        prepared = prepare(packing, spec, attempt)
        r_min = float(inradius(prepared.bodies).min(initial=1.0))
        size = spec.element_size(r_min)
        timings["effects"] = time.perf_counter() - started
        try:
            with gmsh_session(spec.threads, verbose) as gmsh:
                result = _mesh_in_session(gmsh, prepared, spec, size, r_min, names, timings,
                                          progress or (lambda stage: None))
            break
        except StageError:
            raise
        except Exception as exc:
            if attempt + 1 < attempts and _PERIODIC_FAILURE.search(str(exc)):
                earlier.append(str(exc))
                if progress is not None:
                    progress(f"periodic window {attempt + 1} of {attempts} failed after "
                             f"{time.perf_counter() - started:.0f} s ({str(exc)[:160]}); "
                             "trying the next")
                continue
            raise StageError(f"gmsh failed: {exc}{_contacts_hint(prepared)}") from exc
    result.report["effects"]["windows_tried"] = earlier
    result.report["timings"] = timings
    result.report["warnings"] = _warnings(prepared, spec, result.report)
    return result


#: periodic windows tried before giving up, and the gmsh failures that move the window
_WINDOW_ATTEMPTS = 3
_PERIODIC_FAILURE = re.compile(r"[Pp]eriodic|correspondant|counterpart|HXT 3D mesh failed")


def _warnings(prepared: Prepared, spec: MeshSpec, report: dict[str, Any]) -> list[str]:
    """Point contacts left as they are, and interphases meeting in thin wedges or films: the
    documented limitations, named pair by pair."""
    out = [f"gmsh crashed in stage {c['stage']}"
           + (f" with {c['algorithm']}" if c["algorithm"] else "")
           + f" ({c['said'] or c['status']}); meshed again with {c['retried_with']}"
           for c in report.get("crashes", [])]
    worst = report["quality"]["minSICN"]["min"]
    interphase: dict[str, Any] = prepared.report.get("interphase") or {}  # type: ignore[assignment]
    narrow = interphase.get("narrow_meetings") or []
    if narrow:
        out.append(f"{len(narrow)} pair(s) of interphases meet at a rim angle below 30 degrees "
                   "or nearly touch, leaving a thin wedge or film of matrix between them: "
                   f"{', '.join(narrow[:8])}{', ...' if len(narrow) > 8 else ''} (SICN min "
                   f"{worst:.3f}; docs/interphase.md)")
    pairs = prepared.contact_pairs
    if spec.contacts is not None or not len(pairs) or not prepared.bodies.is_spheres:
        return out
    return out + [f"{len(pairs)} particle pair(s) touch (within contact_tolerance "
            f"{spec.contact_tolerance:g} of the smaller radius): {_pair_list(pairs)}"
            f"{', ...' if len(pairs) > 8 else ''}; point contacts are "
            f"meshed as they are, with flat elements there (SICN min {worst:.3f}); set "
            "mesh.contacts = \"gap\" or \"neck\" to model them"]


def _mesh_in_session(gmsh: Any, prepared: Prepared, spec: MeshSpec, size: float, r_min: float,
                     names: list[str], timings: dict[str, float],
                     progress: Callable[[str], None]) -> MeshResult:
    model = Model()
    try:
        return _mesh_model(gmsh, model, prepared, spec, size, r_min, names, timings, progress)
    except Exception as exc:
        raise RuntimeError(f"{exc}{_where(gmsh, model, prepared, str(exc))}") from exc


_ENTITY = re.compile(r"(surface|curve) (\d+)")


def _where(gmsh: Any, model: Model, prepared: Prepared, message: str) -> str:
    """Which particles hold the surfaces and curves a gmsh error names, and where."""
    found = []
    for word, tag in dict.fromkeys(_ENTITY.findall(message)):
        dim = 2 if word == "surface" else 1
        try:
            particles = particles_of(gmsh, model, dim, int(tag))
            box = np.array(gmsh.model.getBoundingBox(dim, int(tag)))
        except Exception:  # noqa: BLE001 - the model may be half built
            continue
        centre = np.round(0.5 * (box[:3] + box[3:]), 4).tolist()
        who = ", ".join(str(p) for p in particles) or "the matrix only"
        found.append(f"{word} {tag} at {centre} (particles {who})")
    return f" [{'; '.join(found)}]" if found else ""


def _mesh_model(gmsh: Any, model: Model, prepared: Prepared, spec: MeshSpec, size: float,
                r_min: float, names: list[str], timings: dict[str, float],
                progress: Callable[[str], None]) -> MeshResult:
    clock = time.perf_counter()
    progress(f"geometry: {prepared.bodies.n} particles with their periodic images, fragment")
    build_model(gmsh, prepared, model)
    if spec.optimizer != "netgen":
        # gmsh's Netgen optimiser ends the process (no message, no exception) on a mesh
        # with embedded points: a 19-sphere periodic gap bed, gmsh 4.15
        _embed_centres(gmsh, model, prepared, size)
    timings["geometry"] = time.perf_counter() - clock
    phase_of_volume = add_physical_groups(gmsh, model, prepared.bodies.phase, names)
    set_periodic(gmsh, model, prepared.box)
    _options(gmsh, spec, size, r_min)
    if prepared.necks and size <= r_min * (1.0 + 1e-9):
        # at a size up to the smallest radius, curvature never binds on a sphere; on a
        # neck bed it only pulls the size down on every neck rim and spreads that from
        # the boundary (4 x the elements for the same quality). Elsewhere it stays: it
        # resolves the small circles where a box face grazes a sphere (order 2 needs them)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    if prepared.necks:
        # sizes extend from the surfaces into the volumes, not from the curves across the
        # surfaces: the small rim circles set the size of every sphere face they bound
        # (a bed of 60 spheres at h = r / 2: 382,000 elements, 64,000 so)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", -3)
    shell_fields: list[int] = []
    if prepared.shells:
        shell_fields, shell_size = interphase_fields(
            gmsh, sorted(model.volume_shell), min(s.thickness for s in prepared.shells.values()),
            size)
        gmsh.option.setNumber("Mesh.MeshSizeMin", min(shell_size, size * spec.min_size_ratio))
    clock = time.perf_counter()
    # the model's small features get sizes of their own wherever a quality floor is asked
    feature, feature_size, feature_report = (
        feature_fields(gmsh, size, (lambda points: gap_sizes(prepared, size, points))
                       if spec.contacts == "gap" else None,
                       (prepared.box, prepared.bodies.periodic))
        if spec.quality_floor > 0 else ([], size, {}))
    timings["features"] = time.perf_counter() - clock
    extra_fields = shell_fields + feature  # the interphase's and the small features' sizes
    if feature:
        gmsh.option.setNumber("Mesh.MeshSizeMin", min(feature_size,
                                                      gmsh.option.getNumber("Mesh.MeshSizeMin")))
    background: int | None = None  # the size field gmsh meshes with, if any
    refine = spec.contacts is not None and spec.contact_refinement < 1.0
    if refine or spec.contacts == "gap":
        # by default on gap beds, elements no wider than 16 x the matrix lens across each
        # gap: none flatter than SICN 0.1 there; sizes still extend from the curves
        # (without, a 19-sphere bed had 30 % fewer elements and its particles' volume
        # error grew 0.064 -> 0.075)
        lens, extend = (LENS_FACTOR, False) if refine else (GAP_QUALITY_LENS, True)
        finest, background = contact_fields(gmsh, prepared, spec.contacts, size,
                                            spec.contact_refinement if refine else 1.0,
                                            extra_fields, lens=lens, extend=extend)
        gmsh.option.setNumber("Mesh.MeshSizeMin", min(finest, size * spec.min_size_ratio,
                                                      gmsh.option.getNumber("Mesh.MeshSizeMin")))
    elif extra_fields:
        background = install_background(gmsh, extra_fields)
    crashes: list[dict[str, Any]] = []
    skip_optimizer: list[bool] = []
    spotted: list[int] = []  # places per refinement round (_refined): sizes in the volumes too

    def stages(stage: Callable[[str], None]) -> tuple[Any, ...]:
        """Every meshing stage, in the child of :func:`in_child`: what the parent needs."""
        times: dict[str, float] = {}
        swept: list[float] = []  # volume the straightened quadratic edges may have moved
        flipped: dict[str, int] = {}
        improved: dict[str, Any] = {}
        for name, call in (("mesh_2d", lambda: _generate_surfaces(gmsh, times)),
                           ("convex_surfaces",
                            lambda: flipped.update(convex_surfaces(gmsh, model, prepared))),
                           ("mesh_3d", lambda: _generate_volumes(gmsh, prepared, bool(spotted))),
                           ("optimize", lambda: _optimize(gmsh, spec, bool(skip_optimizer))),
                           ("improve", lambda: improved.update(
                               improve_gmsh_mesh(gmsh, spec.quality_floor)
                               if spec.quality_floor > 0 else {})),
                           ("order", lambda: swept.append(_order(gmsh, spec, size)))):
            clock = time.perf_counter()
            stage(name.replace("_", " "))
            call()
            times[name] = time.perf_counter() - clock
        clock = time.perf_counter()
        stage("extract")
        extracted = extract(gmsh, model.volume_particle, phase_of_volume, model.face_surfaces,
                            model.volume_shell)
        msh = _native_files(gmsh, extracted, spec)
        times["extract"] = time.perf_counter() - clock
        clock = time.perf_counter()
        stage("quality")
        quality, sicn_values = _quality(gmsh, extracted.volume_tags, spec.quality_floor)
        quality["scaled_jacobian"] = scaled_jacobian(extracted)
        # the places only where a round may use them (a bed with point contacts has
        # thousands of elements below the floor, and no round)
        spots = (spots_below(extracted.points, extracted.volume_cells[:, :4], sicn_values,
                             spec.quality_floor, MOST_SPOTS + 1)
                 if _may_refine(spec, prepared) else (np.zeros((0, 3)), np.zeros(0)))
        times["quality"] = time.perf_counter() - clock
        return extracted, msh, quality, sum(swept), flipped, improved, times, spots

    outcome, forked = _run_guarded(gmsh, stages, progress, spec, crashes, skip_optimizer)
    outcome, refined = _refined(gmsh, stages, progress, spec, prepared, crashes,
                                skip_optimizer, background, outcome, spotted)
    extracted, msh, quality, swept, flipped, improved, times, _ = outcome
    timings.update(times)
    timings["fork"] = forked
    timings["refinement"] = refined.pop("seconds")
    result = MeshResult(extracted, prepared, model, spec, names, msh=msh)
    result.report.update(_volume_report(prepared, model, phase_of_volume, spec, size, r_min,
                                        swept))
    result.report.update({"element_size": size, "order": spec.order,
                          "phase_names": phase_labels(names, bool(prepared.shells)),
                          "n_nodes": int(extracted.points.shape[0]),
                          "n_elements": int(extracted.volume_cells.shape[0]),
                          "elements_per_phase": {str(int(p)): int(np.sum(extracted.phase == p))
                                                 for p in np.unique(extracted.phase)},
                          "quality": quality, "effects": prepared.report,
                          "surface_flips": flipped.get("flips", 0),
                          "improvement": improved, "small_features": feature_report,
                          "refinement": refined,
                          "n_solids_with_images": model.n_images,
                          "matrix_pockets": model.matrix_pockets,
                          "crashes": crashes})
    return result


def _run_guarded(gmsh: Any, stages: Callable[[Callable[[str], None]], tuple[Any, ...]],
                 progress: Callable[[str], None], spec: MeshSpec, crashes: list[dict[str, Any]],
                 skip_optimizer: list[bool]) -> tuple[tuple[Any, ...], float]:
    """The meshing stages in a child process, each crash retried (:func:`_after_crash`)."""
    while True:
        try:
            return in_child(stages, progress, spec.threads)
        except CrashError as crash:
            used = _algorithm(gmsh, crash.stage)
            instead = _after_crash(gmsh, crash.stage, crashes, skip_optimizer)
            crashes.append({"stage": crash.stage, "algorithm": used, "status": crash.status,
                            "said": crash.said, "retried_with": instead})
            if instead is None:
                tried = "; ".join(f"{c['stage']}: {c['status']}" for c in crashes[:-1])
                raise RuntimeError(f"{crash}{f' (before it: {tried})' if tried else ''}; no "
                                   "other algorithm is left to try for that stage") from crash
            progress(f"{crash}; trying again with {instead}")


def _may_refine(spec: MeshSpec, prepared: Prepared) -> bool:
    """Whether a refinement round may run: a floor, rounds, and no point contacts left as they
    are (for other bodies than spheres the pairs are candidates within reach, not contacts:
    those that nearly touch are the ones opened by 1e-5; the optimiser's packings without a
    gap have them, and a round there cost 4-20 x the first mesh for nothing)."""
    touching = spec.contacts is None and (
        bool(prepared.report.get("shrunk_for_contacts")) if not prepared.bodies.is_spheres
        else len(prepared.contact_pairs) > 0)
    return spec.quality_floor > 0 and spec.refine_rounds > 0 and not touching


def _refined(gmsh: Any, stages: Callable[[Callable[[str], None]], tuple[Any, ...]],
             progress: Callable[[str], None], spec: MeshSpec, prepared: Prepared,
             crashes: list[dict[str, Any]], skip_optimizer: list[bool], background: int | None,
             outcome: tuple[Any, ...], spotted: list[int]
             ) -> tuple[tuple[Any, ...], dict[str, Any]]:
    """The mesh meshed again, finer where it left elements below the floor (``refine.py``).

    Not where point contacts are left as they are: the flat elements there are the
    contact's, and no size removes them. Returns the best mesh and what was done.
    """
    clock = time.perf_counter()
    below = [int(outcome[2]["minSICN"]["below_floor"])]
    report: dict[str, Any] = {"spots": spotted, "below_floor": below, "kept": 0}
    best = outcome
    for round_ in range(spec.refine_rounds if _may_refine(spec, prepared) else 0):
        centres, edges = outcome[7]
        if not len(centres) or len(centres) > MOST_SPOTS:
            break
        spotted.append(len(centres))
        progress(f"{below[-1]} element(s) below SICN {spec.quality_floor:g} at {len(centres)} "
                 "place(s): meshing again, finer there")
        # a place left after a round is one its sizes did not reach: finer each round
        background, finest = add_spot_fields(gmsh, background, centres, edges, prepared.box,
                                             prepared.bodies.periodic, SHRINK ** (round_ + 1))
        gmsh.option.setNumber("Mesh.MeshSizeMin",
                              min(finest, gmsh.option.getNumber("Mesh.MeshSizeMin")))
        outcome, _ = _run_guarded(gmsh, stages, progress, spec, crashes, skip_optimizer)
        quality = outcome[2]["minSICN"]
        below.append(int(quality["below_floor"]))
        if (below[-1], -quality["min"]) < (below[report["kept"]], -best[2]["minSICN"]["min"]):
            best, report["kept"] = outcome, len(below) - 1
        if not below[-1] or 2 * below[-1] > below[-2]:
            break  # met, or a round that did not halve them (a 5:1 bed's small spheres at
            # h = r: 34 -> 31, then 288) will not be helped by another
    report["seconds"] = time.perf_counter() - clock
    return best, report


#: what a stage that crashed gmsh is run with next: 3-D and 2-D algorithms in turn
_AFTER_CRASH = {"mesh 3d": ("Mesh.Algorithm3D", {1: "delaunay", 10: "hxt"}),
                "mesh 2d": ("Mesh.Algorithm", {6: "frontal-delaunay", 5: "delaunay",
                                               1: "meshadapt"})}


def _algorithm(gmsh: Any, stage: str) -> str | None:
    """The name of the algorithm a meshing stage runs with now (None for other stages)."""
    if stage not in _AFTER_CRASH:
        return None
    option, names = _AFTER_CRASH[stage]
    number = int(gmsh.option.getNumber(option))
    return names.get(number, str(number))


def _after_crash(gmsh: Any, stage: str, crashes: list[dict[str, Any]],
                 skip_optimizer: list[bool]) -> str | None:
    """Set up the next try of a stage in which gmsh crashed; what it will use, or None.

    The parent's model is as it was before the fork (no mesh), so only the option
    changes: the volume mesher or the surface mesher takes its next algorithm (each
    tried once), and a crash in gmsh's optimiser leaves that optimiser out (rvegen's
    own improvement still runs).
    """
    if stage == "optimize" and not skip_optimizer:
        skip_optimizer.append(True)
        return "no gmsh optimizer"
    if stage not in _AFTER_CRASH:
        return None
    option, names = _AFTER_CRASH[stage]
    tried = {int(gmsh.option.getNumber(option))} | {
        number for number, name in names.items()
        for c in crashes if c["stage"] == stage and name in (c["algorithm"], c["retried_with"])}
    for number, name in names.items():
        if number not in tried:
            gmsh.option.setNumber(option, number)
            return name
    return None


def _embed_centres(gmsh: Any, model: Model, prepared: Prepared, size: float) -> int:
    """A node inside every sphere smaller than two element sizes that is one piece.

    Such a sphere's surface nodes are all the volume mesher may have inside it, and any
    four of them are cospherical: a sliver between them survives (SICN 0.003 on a
    lognormal gap bed at h = r_min). With a node inside, the sphere fills with
    tetrahedra from it to its surface triangles. The node is the piece's centre of mass
    (the centre of a whole sphere): a box face or neck plane that cuts the sphere near its
    centre would leave the centre itself just under the cut's triangles (SICN 0.02, a
    sphere cut 0.004 r above its centre by the top of a neck bed). A node closer than
    ``_CENTRE_CLEARANCE`` of the radius to the piece's boundary is left out."""
    bodies = prepared.bodies
    pieces: dict[int, list[int]] = {}
    for volume, particle in model.volume_particle.items():
        if particle >= 0 and volume not in model.volume_shell:
            pieces.setdefault(particle, []).append(volume)
    planes = cuts(prepared)[0]
    added = []
    for particle, volumes in pieces.items():
        radius = float(bodies.dims[particle, 0])
        if len(volumes) != 1 or int(bodies.kind[particle]) != SPHERE or radius >= 2.0 * size:
            continue
        point = np.array(gmsh.model.occ.getCenterOfMass(3, volumes[0]))
        centre = bodies.center[particle]
        clearance = radius - float(np.linalg.norm(point - centre))
        for normal, offset in planes[particle]:
            clearance = min(clearance, abs(float(normal @ point) - offset))
        if clearance >= _CENTRE_CLEARANCE * radius:
            added.append((gmsh.model.occ.addPoint(*(float(v) for v in point)), volumes[0]))
    if added:
        gmsh.model.occ.synchronize()
        for point, volume in added:
            gmsh.model.mesh.embed(0, [point], 3, volume)
    return len(added)


#: an embedded node at least this fraction of the radius from its piece's boundary: a
#: hemisphere's centre of mass is 3/8 of it from the flat face
_CENTRE_CLEARANCE = 0.3


def volume_tolerance(order: int, size: float, r_min: float, swept: float = 0.0,
                     smallest_phase: float = math.inf) -> float:
    """Bound on the relative error of a phase volume meshed at ``size``.

    Straight-sided elements inscribe curved interfaces, with a volume error of
    order ``(size / r)^2``; quadratic elements of order ``(size / r)^4``.
    The constants are calibrated with a factor of two to spare
    (``docs/meshing.md``). Quadratic edges put back on their chords (where a
    curved element would invert) lose their curvature: ``swept`` bounds the
    volume they moved, taken against the smallest phase.
    """
    ratio = size / r_min
    if order == 1:
        return 0.5 * ratio**2 + 1e-6
    return 0.1 * ratio**4 + 1e-6 + (swept / smallest_phase if swept > 0 else 0.0)


def _volume_report(prepared: Prepared, model: Model, phase_of_volume: dict[int, int],
                   spec: MeshSpec, size: float, r_min: float,
                   swept: float = 0.0) -> dict[str, Any]:
    from rvegen.mesh.effects import analytic_phase_volumes

    cad: dict[str, float] = {}
    for volume, phase in phase_of_volume.items():
        cad[str(phase)] = cad.get(str(phase), 0.0) + model.cad_volume[volume]
    box_volume = float(np.prod(prepared.box[1] - prepared.box[0]))
    # the inclusions' own CAD volumes: OpenCASCADE's volume of the matrix (a box less many
    # curved holes) can be off by a percent, and 1 - matrix / box carried that into the fraction
    shells = {str(phase_of_volume[v]) for v in model.volume_shell}  # interphase phases
    fractions = {"cad": sum(v for k, v in cad.items() if k != "0" and k not in shells) / box_volume}
    analytic = analytic_phase_volumes(prepared)
    if analytic is not None:
        fractions["after_effects"] = sum(v for k, v in analytic.items()
                                         if k != "0" and k not in shells) / box_volume
    if shells:  # the inclusions' fraction above; the interphases' here
        fractions["interphase_cad"] = sum(cad.get(k, 0.0) for k in shells) / box_volume
        if analytic is not None:
            fractions["interphase_after_effects"] = sum(analytic.get(k, 0.0)
                                                        for k in shells) / box_volume
    bodies = prepared.bodies
    return {"box": prepared.box.tolist(), "periodic": bodies.periodic.tolist(),
            "expected_phase_volumes": cad, "analytic_phase_volumes": analytic,
            "volume_fraction": fractions,
            "volume_tolerance": volume_tolerance(spec.order, size, r_min, swept,
                                                 min((v for v in cad.values() if v > 0),
                                                     default=math.inf)),
            "straightened_volume_bound": swept}


_SPLIT = re.compile(r"curve (\d+) has (\d+) vertices, whereas correspondant (\d+) has (\d+)")


def _generate_surfaces(gmsh: Any, timings: dict[str, float], attempts: int = 12) -> None:
    """Mesh curves and surfaces; keep periodic curve pairs equal when gmsh refines one.

    When two curves on one surface lie closer than the element size, their
    straight-line meshes cross in its parameter plane, and gmsh's surface
    mesher splits those edges and tries again. On a periodic face this splits
    the copy of a curve but not its master ("curve N has 8 vertices, whereas
    correspondant M has 6"). Each such curve pair is then given the larger
    node count on both sides (a transfinite constraint on the master, which
    the copy follows) and the surfaces are meshed again; a pair split again
    gets twice the count, so that its chords stop crossing the close curve,
    up to one node per smallest element size (``Mesh.MeshSizeMin``).
    """
    fixed: dict[int, int] = {}
    fallback: dict[int, int] = {}
    for attempt in range(attempts):
        try:
            gmsh.model.mesh.generate(2)
            if attempt == attempts - 1 or not _retry_empty_surfaces(gmsh, fallback):
                break
            continue
        except Exception as exc:
            found = _SPLIT.findall(str(exc))
            if not found or attempt == attempts - 1:
                raise
            # gmsh stops at the first periodic surface it cannot copy; every other curve
            # pair split before that point is fixed in the same pass, each master once
            # (a master on a box edge has several copies) at the largest count seen
            largest: dict[str, int] = {}
            for _slave, n_slave, master, n_master in [*found, *_split_pairs(gmsh)]:
                largest[master] = max(largest.get(master, 0), int(n_slave), int(n_master))
            for master, count in largest.items():
                if int(master) in fixed:
                    # split again at the count it was given: the curve's straight mesh
                    # still crosses a close curve in a surface's parameter plane (each
                    # pass added one node, seed 29 of the study); halve its chords, but
                    # never below the smallest element size (seed 141: doubling without
                    # that bound made a curve mesh so fine that gmsh's optimiser never
                    # returned; past it the periodic window moves instead)
                    finest = gmsh.option.getNumber("Mesh.MeshSizeMin")
                    most = int(np.ceil(gmsh.model.occ.getMass(1, int(master)) / finest))
                    count = max(count, min(2 * fixed[int(master)], most))
                fixed[int(master)] = count
                _, points = gmsh.model.getAdjacencies(1, int(master))
                # mesh vertices exclude the curve's end points: add them back
                gmsh.model.mesh.setTransfiniteCurve(int(master), count + max(1, len(points)))
            gmsh.model.mesh.clear()
    timings["curves_equalised"] = float(len(fixed))
    timings["surfaces_remeshed"] = float(len(fallback))


def _split_pairs(gmsh: Any) -> list[tuple[str, str, str, str]]:
    """Periodic curve pairs whose meshes differ in node count, as ``_SPLIT`` reads them.

    After a failed 2-D pass these are the curves a surface mesher split on one
    side of the box and not on the other, whether or not gmsh reached the
    periodic surface that would have reported them.
    """
    curves = [tag for _, tag in gmsh.model.getEntities(1)]
    if not curves:
        return []
    masters = gmsh.model.mesh.getPeriodic(1, curves)
    counts: dict[int, int] = {}

    def count(tag: int) -> int:
        if tag not in counts:
            counts[tag] = len(gmsh.model.mesh.getNodes(1, tag, includeBoundary=False)[0])
        return counts[tag]

    return [(str(c), str(count(c)), str(int(m)), str(count(int(m))))
            for c, m in zip(curves, masters, strict=True)
            if int(m) != c and count(c) != count(int(m))]


#: 2-D algorithms tried, in order, on a surface the scene's algorithm left empty
#: (MeshAdapt, Delaunay, Frontal-Delaunay; the scene's own is skipped)
_SURFACE_FALLBACKS = (1, 5, 6)


def _retry_empty_surfaces(gmsh: Any, fallback: dict[int, int]) -> bool:
    """Give every surface gmsh left without elements the next 2D algorithm; True to mesh again.

    gmsh's Frontal-Delaunay can give up on a surface with only a warning
    ("Surface 15 consists of no elements", a rotated ellipsoid's BSpline in
    seed 117 of the robustness study); the volume mesher then fails with
    "HXT 3D mesh failed". A surface that no algorithm meshes is left for the
    volume mesher to report.
    """
    retry = False
    first = int(gmsh.option.getNumber("Mesh.Algorithm"))
    others = [a for a in _SURFACE_FALLBACKS if a != first]
    for _, tag in gmsh.model.getEntities(2):
        _, element_tags, _ = gmsh.model.mesh.getElements(2, tag)
        if any(len(t) for t in element_tags):
            continue
        tried = fallback.get(tag, -1)
        if tried + 1 >= len(others):
            continue
        fallback[tag] = tried + 1
        master = gmsh.model.mesh.getPeriodic(2, [tag])[0]
        for surface in {tag, int(master)}:
            gmsh.model.mesh.setAlgorithm(2, surface, others[tried + 1])
        retry = True
    if retry:
        gmsh.model.mesh.clear()
    return retry


#: values of ``Mesh.MeshSizeExtendFromBoundary`` that extend sizes into the volumes
_EXTEND_INTO_VOLUMES = (1.0, 2.0, -3.0)


def _generate_volumes(gmsh: Any, prepared: Prepared, spotted: bool = False) -> None:
    """The volume mesh, its sizes extended from the surface mesh.

    The fields of the small features and of the gaps sit at curves, vertices and
    contacts of the boundary, where they have already sized the surface mesh; with
    sizes extended from the boundary into the volumes they bind nowhere else, but
    the volume mesher still evaluates every field at every point it tries (the
    fields took half of the volume meshing of a 654-sphere neck bed). So unless an
    interphase's fields size the inside of its shells, the volumes are meshed
    without the background field: 654 spheres with necks, 11.6 s -> 5.9 s for
    1,057,262 -> 1,057,109 elements and the same worst element; with gaps 7.3 s
    -> 5.2 s for 466,125 -> 466,150 elements, the same worst element
    (docs/meshing_benchmarks.md). Once refinement has put spots in the field
    (``refine.py``), the volumes are sized by it too: a spot may lie off the surfaces.
    """
    extends = gmsh.option.getNumber("Mesh.MeshSizeExtendFromBoundary") in _EXTEND_INTO_VOLUMES
    if extends and not prepared.shells and not spotted:
        gmsh.model.mesh.field.setAsBackgroundMesh(0)  # no field has tag 0: none
    gmsh.model.mesh.generate(3)


def _optimize(gmsh: Any, spec: MeshSpec, skip: bool = False) -> None:
    if skip:  # gmsh's optimiser crashed on this model (_after_crash)
        return
    if spec.optimizer == "default":
        gmsh.model.mesh.optimize("", force=True)
    elif spec.optimizer == "netgen":
        gmsh.model.mesh.optimize("Netgen", force=True)


def _order(gmsh: Any, spec: MeshSpec, size: float = math.inf) -> float:
    """Curve the mesh to order 2; returns a bound on the volume the straightened edges moved."""
    swept = 0.0
    if spec.order == 2:
        gmsh.option.setNumber("Mesh.SecondOrderLinear", 0)
        gmsh.option.setNumber("Mesh.HighOrderPeriodic", 1)
        gmsh.model.mesh.setOrder(2)
        # curving edges onto the geometry can invert elements next to curved faces:
        # gmsh's elastic analogy untangles most; any left fall back to straight edges
        corners = _corner_nodes(gmsh)
        gmsh.model.mesh.optimize("HighOrderElastic", force=True)
        _restore_nodes(gmsh, corners)
        _enforce_periodic_nodes(gmsh, reach=0.25 * size)
        curved = _all_nodes(gmsh)
        # passes that halve the curvature of elements below CURVED_QUALITY, then passes
        # that straighten the inverted ones only; if one is still inverted (seed 287 of the
        # study: one element at SICN -0.047 after the halving), the curving is put back and
        # only the inverted elements are straightened, as before 0.4
        for thresholds in ((CURVED_QUALITY, 0.0), (0.0,)):
            swept = 0.0
            straight: set[int] = set()
            for threshold in thresholds:
                for _ in range(16):
                    moved, volume = _straighten_invalid(gmsh, threshold)
                    if not moved:
                        break
                    straight |= moved
                    swept += 2.0 * volume  # the periodic copies a straightened node takes along
                    # a straightened node on a periodic face takes its partner along, so that
                    # putting copies back on their masters cannot curve it again
                    _enforce_periodic_nodes(gmsh, straight, reach=0.25 * size)
            if thresholds == (0.0,) or not _any_inverted(gmsh):
                break
            _restore_nodes(gmsh, curved)
    return swept


def _all_nodes(gmsh: Any) -> tuple[np.ndarray, np.ndarray]:
    tags, coords, _ = gmsh.model.mesh.getNodes()
    return np.asarray(tags, dtype=np.int64), np.asarray(coords).reshape(-1, 3).copy()


def _any_inverted(gmsh: Any) -> bool:
    types, tags, _ = gmsh.model.mesh.getElements(3)
    return any(etype == 11 and np.any(np.asarray(
        gmsh.model.mesh.getElementQualities(etags, "minDetJac")) <= 0)
        for etype, etags in zip(types, tags))


def _corner_nodes(gmsh: Any) -> tuple[np.ndarray, np.ndarray]:
    """Tags and coordinates of the corner nodes of the volume elements."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    types, _, nodes = gmsh.model.mesh.getElements(3)
    corner = np.unique(np.concatenate([np.asarray(n, dtype=np.int64).reshape(
        -1, gmsh.model.mesh.getElementProperties(t)[3])[:, :4].ravel()
        for t, n in zip(types, nodes)] or [np.zeros(0, np.int64)]))
    tags = np.asarray(tags, dtype=np.int64)
    keep = np.isin(tags, corner)
    return tags[keep], np.asarray(coords).reshape(-1, 3)[keep]


def _restore_nodes(gmsh: Any, saved: tuple[np.ndarray, np.ndarray]) -> None:
    """Put back the nodes in ``saved`` that have moved since: the corner nodes gmsh's elastic
    optimiser moved, or every node after a straightening that left an element inverted.

    The elastic optimiser should move only the edge nodes, but it also moved corner nodes and
    inverted corner tetrahedra (8 beds of the robustness study; seed 83: 2
    inverted). The straight-sided mesh is the one gmsh generated and optimised;
    only its curving is the elastic step's to change.
    """
    tags, coords, _ = gmsh.model.mesh.getNodes()
    where = {int(t): k for k, t in enumerate(tags)}
    now = np.asarray(coords).reshape(-1, 3)
    saved_tags, saved_xyz = saved
    index = np.array([where[int(t)] for t in saved_tags], dtype=np.int64)
    moved = np.flatnonzero(np.any(now[index] != saved_xyz, axis=1)) if index.size else index
    for k in moved:
        gmsh.model.mesh.setNode(int(saved_tags[k]), saved_xyz[k].tolist(), [])


#: a quadratic tetrahedron whose curving leaves it below this SICN loses half of its edges'
#: curvature per pass (see _straighten_invalid)
CURVED_QUALITY = 0.1


def _straighten_invalid(gmsh: Any, threshold: float = 0.0) -> tuple[set[int], float]:
    """Move the edge nodes of quadratic tetrahedra with a non-positive Jacobian to the
    midpoints of their edges, and those of tetrahedra with a SICN below ``threshold``
    halfway there; returns the nodes moved and a bound on the volume moved.

    Curving a thin element's edges onto a sphere (by the sagitta ``e^2 / 8 r``) can fold
    it nearly flat: on the study's order-2 beds, hundreds of elements per bed had a SICN
    below 0.1 (down to 1e-4) whose straight shape was fine. Straight, such an element has
    its linear quality; the interface loses (some of) that element's curvature, bounded as below.

    A mid-edge node moved by d changes a phase's volume through the interface
    faces on its edge (two at most): its quadratic shape function integrates
    to a third of a face's area A, so by at most 2 A d / 3. With A below
    0.75 l^2 (l the edge, A against the edge's length squared, margin for
    long neighbouring edges) the bound is the sum of d l^2 / 2.
    """
    types, tags, nodes = gmsh.model.mesh.getElements(3)
    moved: set[int] = set()
    volume = 0.0
    for etype, etags, enodes in zip(types, tags, nodes):
        if etype != 11:
            continue
        jac = np.asarray(gmsh.model.mesh.getElementQualities(etags, "minDetJac"))
        invalid = jac <= 0
        low = invalid.copy()
        if threshold > 0.0:
            low |= np.asarray(gmsh.model.mesh.getElementQualities(etags, "minSICN")) < threshold
        # an inverted element goes straight at once; one merely below the threshold loses
        # half its edges' curvature per pass, so that it keeps what it can
        pull = np.where(invalid, 1.0, 0.5)[low]
        bad = np.flatnonzero(low)
        if not bad.size:
            continue
        connectivity = np.asarray(enodes, dtype=np.int64).reshape(-1, 10)[bad]
        node_tags, coords, _ = gmsh.model.mesh.getNodes()
        index = {int(t): k for k, t in enumerate(node_tags)}
        xyz = np.asarray(coords).reshape(-1, 3)
        # gmsh tet10 edges: (0,1) (1,2) (2,0) (3,0) (3,2) (3,1)
        for row, fraction in zip(connectivity, pull):
            for node, (a, b) in zip(row[4:], ((0, 1), (1, 2), (2, 0), (3, 0), (3, 2), (3, 1))):
                ends = xyz[index[int(row[a])]], xyz[index[int(row[b])]]
                mid = 0.5 * (ends[0] + ends[1])
                if int(node) in moved:
                    continue
                here = xyz[index[int(node)]]
                shift = float(np.linalg.norm(here - mid))
                if shift <= 1e-12 * float(np.linalg.norm(ends[1] - ends[0])):
                    continue  # straight already: an element flat in its linear shape too
                if shift <= 1e-3 * float(np.linalg.norm(ends[1] - ends[0])):
                    fraction = 1.0  # nearly straight: finish it rather than halve forever
                target = here + fraction * (mid - here)
                volume += 0.5 * fraction * shift * float(np.sum((ends[1] - ends[0]) ** 2))
                gmsh.model.mesh.setNode(int(node), target.tolist(), [])
                xyz[index[int(node)]] = target
                moved.add(int(node))
    return moved, volume


def _enforce_periodic_nodes(gmsh: Any, straight: set[int] | None = None,
                            reach: float = math.inf) -> None:
    """Put every periodic copy exactly at its master's position plus the translation.

    The high-order optimiser moves curved-edge nodes on the periodic faces
    independently; this restores the correspondence (a few hundredths of the
    element size at most) after it. A copy in ``straight`` (an edge node put
    back on its straight edge) moves its master instead: the master's corners
    are the copy's, translated, so the master edge becomes straight too.

    A correction longer than ``reach`` (a quarter of the element size) is not
    a drift but a pair gmsh matched wrongly (seen for high-order nodes at
    order 2 on coarse meshes): moving it would fold elements, so it is left.
    """
    straight = straight or set()
    tags, coords, _ = gmsh.model.mesh.getNodes()
    position = dict(zip(np.asarray(tags).tolist(), np.asarray(coords).reshape(-1, 3)))
    for _ in range(2):  # corner nodes are copies of copies
        for dim in (2, 1, 0):
            for _, tag in gmsh.model.getEntities(dim):
                master, slaves, masters, affine = gmsh.model.mesh.getPeriodicNodes(
                    dim, tag, includeHighOrderNodes=True)
                if master == tag or not len(slaves):
                    continue
                shift = np.array([affine[3], affine[7], affine[11]])
                for slave, source in zip(slaves, masters):
                    if int(slave) not in position or int(source) not in position:
                        continue  # gmsh lists high-order pairs with node 0 (seed 65 of the study)
                    if int(slave) in straight and int(source) not in straight:
                        back = position[int(slave)] - shift
                        if np.linalg.norm(back - position[int(source)]) > reach:
                            continue
                        position[int(source)] = back
                        gmsh.model.mesh.setNode(int(source), back.tolist(), [])
                        straight.add(int(source))
                        continue
                    target = position[int(source)] + shift
                    if np.linalg.norm(target - position[int(slave)]) > reach:
                        continue
                    if not np.array_equal(target, position[int(slave)]):
                        position[int(slave)] = target
                        gmsh.model.mesh.setNode(int(slave), target.tolist(), [])


def _native_files(gmsh: Any, extracted: Extracted, spec: MeshSpec) -> dict[str, bytes]:
    """MSH 4.1 and 2.2 (ASCII) written by gmsh itself: physical groups and their names,
    periodic nodes, and ``phase`` and ``particle`` as element data on every saved element."""
    import os
    import tempfile

    wanted = [f for f in spec.formats if f in ("msh", "msh22")]
    if not wanted:
        return {}
    # element data for every saved element, in the file's order (meshio reads it by position)
    order = []
    for dim in (2, 3):
        for tag in sorted({t for d, g in gmsh.model.getPhysicalGroups(dim)
                           for t in gmsh.model.getEntitiesForPhysicalGroup(d, g)}):
            for etags in gmsh.model.mesh.getElements(dim, tag)[1]:
                order.append(np.asarray(etags, dtype=np.int64))
    tags = np.concatenate(order)
    all_tags = np.concatenate([extracted.surface_tags, extracted.volume_tags])
    position = np.argsort(all_tags)
    where = position[np.searchsorted(all_tags, tags, sorter=position)]
    views = []
    for name, surface_values, volume_values in (
            ("phase", extracted.surface_phase, extracted.phase),
            ("particle", extracted.surface_particle, extracted.particle)):
        values = np.concatenate([surface_values, volume_values])[where]
        view = gmsh.view.add(name)
        gmsh.view.addHomogeneousModelData(view, 0, "rve", "ElementData", tags,
                                          values.astype(float))
        views.append(view)
    out = {}
    with tempfile.TemporaryDirectory() as folder:
        for fmt in wanted:
            path = os.path.join(folder, "mesh.msh")
            # MSH 2.2 in ASCII, with $PhysicalNames: what NGSolve and older readers take
            gmsh.option.setNumber("Mesh.MshFileVersion", 4.1 if fmt == "msh" else 2.2)
            gmsh.option.setNumber("Mesh.Binary", 0)
            gmsh.option.setNumber("PostProcessing.SaveMesh", 0)
            gmsh.write(path)
            if fmt == "msh":  # 2.2 carries phases as physical groups only: its readers
                for view in views:  # (NGSolve, meshio's ASCII reader) trip on $ElementData
                    gmsh.view.write(view, path, append=True)
            with open(path, "rb") as handle:
                out[fmt] = handle.read()
    return out
