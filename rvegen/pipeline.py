"""The stages a scene asks for, in memory (:func:`pack`, :func:`measure`) and on disk (:func:`run`).

Stages hand each other objects; only :func:`run` and the command line write
files, each atomically, so a failure in a later stage keeps what the earlier
stages wrote.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rvegen._version import __version__
from rvegen.io import write_json
from rvegen.packing import Packing
from rvegen.scene import Scene

__all__ = ["PackResult", "pack", "measure", "run", "mesh", "mesh_stage"]


@dataclass
class PackResult:
    """A packing with what its generator reports about it."""

    packing: Packing
    stats: dict[str, Any]
    seconds: float
    timings: dict[str, float] = field(default_factory=dict)


def pack(scene: Scene, progress: Callable[[int, int], None] | None = None,
         on_best: Callable[[Packing], None] | None = None,
         start_progress: Callable[[int, int, float | None, str], None] | None = None) -> PackResult:
    """Run the packing method the scene names.

    ``progress(placed, rejected_in_a_row)`` reports a deposition;
    ``start_progress(start, starts, best_volume, name)`` and ``on_best(packing)``
    an optimisation (``on_best`` gets each better certified packing at once).

    Examples
    --------
    >>> from rvegen import load_scene, pack
    >>> scene = load_scene("examples/powder_bed.toml", ["packing.max_particles=50"])
    >>> pack(scene).packing.n
    50
    """
    started = time.perf_counter()
    if scene.packing.method == "drop":
        from rvegen.sequential.deposition import deposit

        packing, stats = deposit(scene.container, scene.populations, scene.packing, progress)
        details: dict[str, Any] = stats.as_dict()
        if scene.packing.rolling == "step":  # the bound the certificate holds it to
            packing.extras["overlap_tolerance"] = np.array(overlap_tolerance(scene))
    elif scene.packing.method == "optimize":
        from rvegen.optimize import optimize_packing

        packing, details = optimize_packing(scene.container, scene.populations, scene.packing,
                                            start_progress, on_best)
    else:  # pragma: no cover - the scene validator admits only known methods
        raise ValueError(f"unknown packing method {scene.packing.method!r}")
    seconds = time.perf_counter() - started
    return PackResult(packing, details, seconds, {"pack": seconds})


def measure(packing: Packing, scene: Scene | None = None) -> dict[str, Any]:
    """Structure metrics of a packing (the body of ``metrics.json``).

    A deposited bed gets the full sphere analysis; an optimised packing its
    solid fraction, container, count per population and contacts
    (:func:`rvegen.analysis.analyse_bodies`).
    """
    from rvegen.analysis import analyse

    if packing.is_bodies:
        from rvegen.analysis import analyse_bodies

        return analyse_bodies(packing, body_contact_tolerance(scene))

    spec = scene.analysis if scene is not None else None
    options: dict[str, Any] = {}
    if spec is not None:
        options = {"contact_tolerance": spec.contact_tolerance, "core_margin": spec.core_margin,
                   "pdf_r_max": spec.pdf_r_max, "pdf_dr": spec.pdf_dr}
    return analyse(packing, **options)


def body_contact_tolerance(scene: Scene | None) -> float:
    """Contact tolerance of an optimised packing, relative to the median bounding radius.

    The scene's ``analysis.contact_tolerance`` when it gives one; otherwise
    twice the smoothing, because smoothing can hold two flat bases up to
    ``(r_i + r_j) * smoothing`` apart (``docs/optimize.md``).
    """
    if scene is None:
        return 1e-6
    if "contact_tolerance" in scene.raw.get("analysis", {}):
        return scene.analysis.contact_tolerance
    if scene.packing.method == "optimize":
        return 2.0 * scene.packing.smoothing
    return scene.analysis.contact_tolerance


def overlap_tolerance(scene: Scene | None) -> float:
    """Overlap the certificate allows, relative to the smaller radius of a pair.

    ``1e-9`` for exact rolling. Stepped rolling declares a contact at the
    first increment that overlaps, at most one step of travel deep: the path's
    radius (at most ``r + r_j <= 2 r_max``) times ``step``, over the smaller
    radius of the pair, so ``2 (r_max / r_min) step``.
    """
    if scene is None or scene.packing.rolling != "step":
        return 1e-9
    r_max = max(p.radius.largest for p in scene.populations)
    r_min = min(p.radius.smallest for p in scene.populations)
    return 2.0 * (r_max / r_min) * scene.packing.step_angle


def certify(packing: Packing, scene: Scene | None = None) -> dict[str, Any]:
    """Independent certificate of a packing, as a JSON-friendly dict."""
    from rvegen.verify import certify as _certify

    bodies = scene is not None and scene.packing.method == "optimize"
    tolerance = 1e-6 if bodies else overlap_tolerance(scene)
    certificate = _certify(packing, overlap_tolerance=tolerance, bodies=True if bodies else None)
    return {"ok": certificate.ok, "checks": certificate.checks,
            "failures": certificate.failures, "overlap_tolerance": tolerance,
            "max_overlap": certificate.details.get("max_overlap")}


def metrics_document(scene: Scene, result: PackResult, metrics: dict[str, Any],
                     certificate: dict[str, Any], timings: dict[str, float]) -> dict[str, Any]:
    """Assemble ``metrics.json``: the analysis, the run's seed, stats and timings."""
    document = dict(metrics)
    document.update({
        "seed": scene.packing.seed,
        "method": scene.packing.method,
        "rvegen_version": __version__,
        "populations": scene.population_names,
        "generator": result.stats,
        "scene": scene.raw,
        "certificate": certificate,
        "timings": timings,
    })
    if scene.packing.method == "optimize":
        document["box_volume"] = result.stats["box_volume"]
        document["solver_status"] = result.stats["status"]
    return document


def mesh(packing: Packing, spec: Any, names: list[str] | None = None,
         progress: Callable[[str], None] | None = None) -> Any:
    """Mesh a packing in memory (:class:`rvegen.mesh.mesher.MeshResult`)."""
    from rvegen.mesh.mesher import mesh_packing

    return mesh_packing(packing, spec, names, progress=progress)


def mesh_stage(packing: Packing, spec: Any, out: str | os.PathLike,
               names: list[str] | None = None,
               progress: Callable[[str], None] | None = None,
               folder: Any = None, extra: dict[str, Any] | None = None,
               record: dict[str, Any] | None = None) -> dict[str, Any]:
    """Mesh, write every format and ``mesh.json``, certify what was written.

    The files go through the output folder's owner (:class:`rvegen.folder.RunFolder`):
    ``folder`` when the caller holds it, else one opened on ``out`` for this
    stage alone (a new run holding the mesh). ``extra`` maps names of files of
    an earlier stage to what this stage rewrites them with (a dict, or a
    function of the mesh report returning one, written as JSON), such as
    ``metrics.json`` with the mesh's summary. ``record`` is added to
    ``mesh.json`` (``rvegen mesh --force`` notes the packing's failures).

    Returns the mesh report. Raises :class:`~rvegen.errors.StageError` when
    gmsh fails (nothing is written) or when the written mesh fails its
    certificate (its files are kept for inspection and ``run.json`` marks the
    stage failed).
    """
    if folder is None:
        from rvegen.folder import RunFolder

        with RunFolder(out, command="rvegen.pipeline.mesh_stage") as owned:
            return mesh_stage(packing, spec, out, names, progress, owned, extra, record)
    import shutil

    from rvegen.errors import StageError
    from rvegen.mesh.output import write_mesh
    from rvegen.mesh.session import interruptible
    from rvegen.verify_mesh import certify_mesh_file

    if packing.n == 0:
        raise StageError("the packing holds no particles: nothing to mesh")
    started = time.perf_counter()
    phase = ["starting"]

    def said(text: str) -> None:
        phase[0] = text
        if progress is not None:
            progress(text)

    def still(seconds: float) -> None:
        if progress is not None:
            progress(f"still meshing ({phase[0]}), {seconds:.0f} s so far")

    result = interruptible(mesh, packing, spec, names, said, heartbeat=still)
    clock = time.perf_counter()
    report = result.report
    report.update(record or {})
    staging = folder.staging("mesh")
    try:
        paths = write_mesh(result, staging, report)
        report["timings"]["export"] = time.perf_counter() - clock
        check = next((paths[f"mesh.{f}"] for f in ("vtu", "msh", "xdmf", "msh22", "inp")
                      if f"mesh.{f}" in paths), None)
        if check is not None:
            clock = time.perf_counter()
            certificate = certify_mesh_file(check, report)
            report["certificate"] = {"file": check.name, "ok": certificate.ok,
                                     "checks": certificate.checks,
                                     "failures": certificate.failures,
                                     "phase_volumes": certificate.details.get("phase_volumes"),
                                     "phase_volume_errors":
                                         certificate.details.get("phase_volume_errors")}
            box_volume = float(np.prod(np.diff(np.array(report["box"]), axis=0)))
            volumes = dict(certificate.details.get("phase_volumes") or {})  # type: ignore[call-overload]
            # with interphases the phases are the matrix, P populations, P interphases
            names = report.get("phase_names") or []
            populations = (len(names) - 1) // 2 if report["effects"].get("interphase") else len(names)
            shells = {str(p) for p in range(populations + 1, len(names))}
            report["volume_fraction"]["meshed"] = sum(
                v for k, v in volumes.items() if k != "0" and k not in shells) / box_volume
            if shells:
                report["volume_fraction"]["interphase_meshed"] = sum(
                    volumes.get(k, 0.0) for k in shells) / box_volume
            report["timings"]["check"] = time.perf_counter() - clock
        report["files"] = sorted(p.name for p in paths.values())
        report["seconds"] = time.perf_counter() - started
        write_json(staging / "mesh.json", report)
        failure = mesh_failure(report)
        for name, content in (extra or {}).items():
            write_json(staging / name, content(report) if callable(content) else content)
        folder.commit("mesh", staging, "failed" if failure else "done",
                      {"seconds": report["seconds"]})
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    if failure is not None:
        raise StageError(failure)
    return report


def scene_record(scene: Scene, overrides: list[str] | None = None) -> dict[str, Any]:
    """What ``run.json`` says about the scene: its file, checksum, overrides and tables."""
    record: dict[str, Any] = {"path": None, "sha256": None, "overrides": list(overrides or []),
                              "tables": scene.raw}
    if scene.source is not None:
        from rvegen.folder import sha256

        record["path"] = str(scene.source)
        try:
            record["sha256"] = sha256(Path(scene.source))
            record["text"] = Path(scene.source).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            pass
    return record


def run(scene: Scene, out: str | os.PathLike,
        progress: Callable[[int, int], None] | None = None,
        stage_progress: Callable[[str], None] | None = None,
        start_progress: Callable[[int, int, float | None, str], None] | None = None,
        *, command: str = "", overrides: list[str] | None = None) -> dict[str, Any]:
    """Every stage the scene asks for; writes ``packing.npz`` and ``metrics.json`` to ``out``.

    The folder is owned for the length of the run (:class:`rvegen.folder.RunFolder`):
    a second run into it stops at once, and the files of an earlier run are
    removed when this run's packing lands, so the folder never mixes two runs.
    The scene's limits (``[limits]``) are checked before anything is done.

    An optimisation writes ``packing.npz`` with its ``metrics.json`` each time
    it finds a better certified packing, so a run stopped early keeps the best
    so far, described. A stop asked for by Ctrl-C or SIGTERM while optimising
    ends with the best packing and its metrics written, then raises
    :class:`KeyboardInterrupt` (or :class:`rvegen.errors.Terminated`).

    Returns the metrics document. Raises :class:`~rvegen.errors.StageError`
    after writing both files when the certificate fails.
    """
    from rvegen.folder import RunFolder
    from rvegen.limits import check_scene

    check_scene(scene)
    with RunFolder(out, command=command, scene=scene_record(scene, overrides)) as folder:
        return _run(scene, Path(out), folder, progress, stage_progress, start_progress)


def _pack_files(folder: Any, scene: Scene, result: PackResult,
                status: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """Measure, certify and commit a packing with its metrics as the run's pack stage."""
    started = time.perf_counter()
    metrics = measure(result.packing, scene)
    analyse_seconds = time.perf_counter() - started
    started = time.perf_counter()
    certificate = certify(result.packing, scene)
    timings = {"pack": result.seconds, "analyse": analyse_seconds,
               "check": time.perf_counter() - started}
    document = metrics_document(scene, result, metrics, certificate, timings)
    if not certificate["ok"]:
        status = "failed"
    with folder.stage("pack", status, {"seconds": result.seconds}) as staging:
        result.packing.save(staging / "packing.npz")
        write_json(staging / "metrics.json", document)
    return document, certificate


def _run(scene: Scene, out: Path, folder: Any, progress: Any, stage_progress: Any,
         start_progress: Any) -> dict[str, Any]:
    from rvegen.errors import StageError, Terminated

    started_pack = time.perf_counter()

    def keep_best(packing: Packing) -> None:
        volume = float(packing.extras.get("box_volume", np.prod(packing.size)))
        partial = PackResult(packing, {"status": "running", "box_volume": volume},
                             time.perf_counter() - started_pack)
        _pack_files(folder, scene, partial, "running")

    result = pack(scene, progress, on_best=keep_best, start_progress=start_progress)
    status = "interrupted" if result.stats.get("status") == "interrupted" else "done"
    document, certificate = _pack_files(folder, scene, result, status)
    if status == "interrupted":
        message = "stopped while optimising; kept the best certified packing and its metrics"
        if result.stats.get("stopped_by") == "SIGTERM":
            raise Terminated(message)
        raise KeyboardInterrupt(message)
    if not certificate["ok"]:
        raise StageError("the packing failed its certificate: " + "; ".join(certificate["failures"]))
    failure: StageError | None = None
    if scene.mesh is not None:
        try:
            mesh_stage(result.packing, scene.mesh, out, scene.population_names, stage_progress,
                       folder, {"metrics.json": lambda report: metrics_with_mesh(document, report)})
        except StageError as exc:
            document.pop("mesh", None)
            document["mesh_error"] = str(exc)
            failure = exc
            if folder.manifest["stages"].get("mesh", {}).get("status") != "failed":
                with folder.stage("pack", "done", {"mesh_error": str(exc)}) as staging:
                    result.packing.save(staging / "packing.npz")
                    write_json(staging / "metrics.json", document)
    if scene.report:
        from rvegen.report import build_report

        build_report(out, folder=folder, metrics=document)
    if failure is not None:
        raise failure
    return document


def mesh_failure(report: dict[str, Any]) -> str | None:
    """Why a written mesh is refused (its certificate's failures), or None."""
    certificate = report.get("certificate")
    if certificate is None or certificate["ok"]:
        return None
    return "the mesh failed its certificate: " + "; ".join(certificate["failures"])


def metrics_with_mesh(document: dict[str, Any], report: dict[str, Any]) -> dict[str, Any]:
    """``metrics.json`` after a mesh stage: the mesh's summary and time, or why it failed."""
    document.pop("mesh", None)
    document.pop("mesh_error", None)
    failure = mesh_failure(report)
    if failure is not None:
        document["mesh_error"] = failure
    else:
        document.setdefault("timings", {})["mesh"] = report["seconds"]
        document["mesh"] = _mesh_summary(report)
    return document


def _mesh_summary(report: dict[str, Any]) -> dict[str, Any]:
    """The few mesh numbers ``metrics.json`` repeats from ``mesh.json``."""
    return {key: report[key] for key in ("n_nodes", "n_elements", "element_size", "order",
                                         "volume_fraction", "files", "warnings")
            if key in report} | {
        "quality": {name: {k: v for k, v in q.items()} for name, q in report["quality"].items()},
        "certificate_ok": report.get("certificate", {}).get("ok")}
