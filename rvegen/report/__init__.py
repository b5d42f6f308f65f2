"""``report.html``: the run a person would rather look at than read.

Built from what the pipeline wrote (``metrics.json``, ``packing.npz``, and
when present ``mesh.json`` and a mesh file), rendered offscreen (EGL when there
is no display, so no X warnings). One HTML file, its images embedded (it can be
mailed alone; the PNGs are also kept in ``figures/``), no JavaScript, no
network. A verdict line opens it; numbers are rounded to what they mean, with
units. Every number shown carries ``data-key`` naming its entry in
``metrics.json`` (or ``mesh.json`` for keys under ``mesh.``) and ``data-value``
holding it in full, so the two are checked equal.
"""

from __future__ import annotations

import copy
import html
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from rvegen.io import read_json, write_text

__all__ = ["build_report"]

QUALITY_THRESHOLD = 0.1


def _num(key: str, value: Any, digits: int = 4, unit: str = "") -> str:
    """A number rounded to ``digits`` significant digits, with its entry and full value."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        return html.escape(str(value))
    if isinstance(value, (float, np.floating)):
        number = float(value)
        text = f"{number:.{digits}g}" if abs(number) >= 1e-3 or number == 0 else f"{number:.2e}"
    else:
        text = f"{value:,}".replace(",", "\u2009")  # thin spaces between thousands
    full = repr(float(value)) if isinstance(value, (float, np.floating)) else str(value)
    return (f'<span class="n" data-key="{html.escape(key)}" data-value="{full}">{text}</span>'
            + (f"&nbsp;{unit}" if unit else ""))


def _seconds(key: str, value: Any) -> str:
    """A duration: 0.77 s, 12.3 s, 4 min 05 s."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return html.escape(str(value))
    if value >= 60:
        text = f"{int(value // 60)} min {int(value % 60):02d} s"
    else:
        text = f"{value:.2g} s" if value < 1 else f"{value:.3g} s"
    return f'<span class="t" data-key="{html.escape(key)}" data-value="{float(value)!r}">{text}</span>'


def _table(rows: list[tuple[str, str]]) -> str:
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{v}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _figure(name: str, caption: str, wide: bool = False) -> str:
    cls = ' class="wide"' if wide else ""
    return (f'<figure{cls}><img src="figures/{name}" alt="{html.escape(caption)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _grid(*figures: str) -> str:
    return '<div class="grid">' + "".join(figures) + "</div>"


def _layout_views(packing: Any, figures: Path) -> None:
    """The 3-D view and the three orthographic views of any packing."""
    from rvegen.report import views

    views.packing_view(packing, figures / "packing_3d.png")
    for plane in ("xz", "yz", "xy"):
        views.packing_view(packing, figures / f"packing_{plane}.png", size=(450, 450), camera=plane)


def _optimized_section(figures: Path, metrics: dict, packing: Any, warnings: list[str]) -> str:
    from rvegen.report import figures as fig

    _layout_views(packing, figures)
    generator = metrics.get("generator", {})
    fig.solver_history(generator, figures / "solver_history.png")
    edges = metrics["box"][1]
    rows = [("particles", _num("n_particles", metrics["n_particles"])),
            ("packing density", _num("packing_density", metrics["packing_density"])),
            ("container volume", _num("box_volume", metrics["box_volume"])),
            ("container", " x ".join(_num(f"box.1.{k}", float(v)) for k, v in enumerate(edges))),
            ("mean coordination", _num("mean_coordination", metrics["mean_coordination"])),
            ("contact tolerance", _num("contact_tolerance", metrics["contact_tolerance"])),
            ("solver status", html.escape(str(metrics.get("solver_status")))),
            ("best start", _num("generator.best_start", generator.get("best_start"))),
            ("optimiser time", _seconds("generator.seconds", generator.get("seconds")))]
    for name, count in metrics.get("count_by_population", {}).items():
        rows.append((f"count, {name}", _num(f"count_by_population.{name}", count)))
    cert = metrics.get("certificate", {})
    rows.append(("certificate", "PASS" if cert.get("ok") else "FAIL"))
    if metrics.get("solver_status") != "done":
        warnings.append(f"the optimiser stopped early ({metrics.get('solver_status')}); the packing "
                        "is the best certified one found by then")
    starts = generator.get("starts", [])
    table = _table([(f"{s['name']}", f"{s['start_volume']:.5g} &rarr; {s.get('end_volume', float('nan')):.5g}"
                     f" ({s['rounds']} rounds, {s['iterations']} iterations)") for s in starts])
    return ("<h2>Packing</h2>" + _table(rows)
            + _grid(_figure("packing_3d.png", "the optimised layout and its container, coloured by "
                            "population"),
                    *(_figure(f"packing_{p}.png", f"view onto the {p} plane")
                      for p in ("xz", "yz", "xy")),
                    _figure("solver_history.png", "container volume against time and iterations, "
                            "per start", wide=True))
            + "<h3>Starts</h3>" + table)


def _packing_section(out: Path, figures: Path, metrics: dict, packing: Any) -> str:
    from rvegen.report import figures as fig

    _layout_views(packing, figures)
    fig.cross_section(packing, figures / "cross_section.png")
    fig.coordination(metrics, figures / "coordination.png")
    fig.pair_distribution(metrics, figures / "pair_distribution.png")
    fig.density_profile(packing, metrics, figures / "density_profile.png")
    rows = [("particles", _num("n_particles", metrics["n_particles"])),
            ("packing density", _num("packing_density", metrics["packing_density"])),
            ("bulk density", _num("bulk_density", metrics["bulk_density"])),
            ("mean coordination", _num("mean_coordination", metrics["mean_coordination"])),
            ("contact tolerance", _num("contact_tolerance", metrics["contact_tolerance"]))]
    for name, group in metrics["coordination_by_population"].items():
        rows.append((f"coordination, {name}",
                     _num(f"coordination_by_population.{name}.mean", group["mean"])))
    cert = metrics.get("certificate", {})
    rows.append(("certificate", "PASS" if cert.get("ok") else "FAIL"))
    return ("<h2>Packing</h2>" + _table(rows)
            + _grid(_figure("packing_3d.png", "the packing, coloured by population"),
                    *(_figure(f"packing_{p}.png", f"view onto the {p} plane")
                      for p in ("xz", "yz", "xy")),
                    _figure("cross_section.png", "cross-section at mid-y, from the exact geometry"),
                    _figure("coordination.png", "coordination numbers per population"),
                    _figure("pair_distribution.png", "pair distribution functions", wide=True),
                    _figure("density_profile.png", "solid fraction along z")))


def _mesh_file(out: Path) -> Path | None:
    for name in ("mesh.vtu", "mesh.msh", "mesh.xdmf", "mesh.v22.msh"):
        if (out / name).is_file():
            return out / name
    return None


def _mesh_section(out: Path, figures: Path, report: dict, warnings: list[str]) -> str:
    import meshio

    from rvegen.report import figures as fig
    from rvegen.report import views
    from rvegen.verify_mesh import certify_mesh

    path = _mesh_file(out)
    rows = [("elements", _num("mesh.n_elements", report["n_elements"])),
            ("nodes", _num("mesh.n_nodes", report["n_nodes"])),
            ("element size", _num("mesh.element_size", report["element_size"])),
            ("order", _num("mesh.order", report["order"]))]
    for phase, count in report["elements_per_phase"].items():
        rows.append((f"elements, phase {phase}", _num(f"mesh.elements_per_phase.{phase}", count)))
    for name, value in report["volume_fraction"].items():
        rows.append((f"volume fraction ({name})", _num(f"mesh.volume_fraction.{name}", value)))
    for measure, stats in report["quality"].items():
        for stat in ("min", "p1", "median"):
            rows.append((f"{measure} {stat}", _num(f"mesh.quality.{measure}.{stat}", stats[stat])))
        if stats["below_0.1"]:
            warnings.append(f"{stats['below_0.1']} elements have {measure} below 0.1")
    effects = report.get("effects", {})
    rows.append(("contact effect", html.escape(str(effects.get("contacts")))))
    altered = len(effects.get("shrunk_for_faces", {})) + len(
        effects.get("necks_resized_for_faces", {}))
    if altered:
        warnings.append(f"{altered} particles or necks were altered to clear box faces: "
                        + json.dumps({k: effects.get(k) for k in ("shrunk_for_faces",
                                                                  "necks_resized_for_faces")}))
    if effects.get("necks_widened"):
        warnings.append(f"{len(effects['necks_widened'])} narrow necks were widened (pair: "
                        "radius factor of its smaller sphere): "
                        + json.dumps(effects["necks_widened"]))
    body = "<h2>Mesh</h2>" + _table(rows)
    if path is None:
        return body + "<p>No mesh file to draw.</p>"
    mesh = meshio.read(path)
    certificate = report.get("certificate")  # the mesh stage's, of the file it wrote
    if certificate is None:
        found = certify_mesh(mesh, np.array(report["box"]), np.array(report["periodic"]),
                             report.get("expected_phase_volumes"), report["volume_tolerance"],
                             report.get("phase_names"))
        certificate = {"ok": found.ok, "checks": found.checks, "failures": found.failures}
    checks = [(name, "PASS" if ok else "FAIL") for name, ok in certificate["checks"].items()]
    if not certificate["ok"]:
        warnings.extend(certificate["failures"])
    grid = views.tetra_grid(mesh)
    views.mesh_clip_view(grid, np.array(report["box"]), figures / "mesh_clip.png",
                         names=report.get("phase_names"))
    quality = {"scaled Jacobian": np.asarray(grid.cell_quality("scaled_jacobian")
                                             .cell_data["scaled_jacobian"])}
    fig.quality_histograms(quality, grid.cell_data["phase"], report.get("phase_names", []),
                           figures / "quality.png")
    _, worst = views.worst_elements_view(grid, quality["scaled Jacobian"],
                                         figures / "worst_elements.png")
    located = ", ".join("(" + ", ".join(f"{v:.3g}" for v in c) + ")" for c in worst[:5])
    return (body + "<h3>Certificate</h3>" + _table(checks)
            + _grid(_figure("mesh_clip.png", "mesh clipped at mid-y, coloured by phase"),
                    _figure("quality.png", "element quality per phase"),
                    _figure("worst_elements.png", "left: where the 20 worst elements are in the "
                            "RVE (red); right: the worst one (red) among its neighbours, coloured "
                            "by phase; first at " + located.split("), ")[0] + ")", wide=True))
            + f"<p>Worst elements at: {html.escape(located)}</p>")


def _versions() -> str:
    from importlib.metadata import PackageNotFoundError, version

    found = []
    for name in ("numpy", "numba", "scipy", "gmsh", "meshio", "pyvista", "matplotlib"):
        try:
            found.append(f"{name} {version(name)}")
        except PackageNotFoundError:
            continue
    return ", ".join(found)


_STYLE = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:1.5em auto;padding:0 1em;
color:#222;line-height:1.4}h1{margin-bottom:0.2em}
table{border-collapse:collapse;margin:0.8em 0}th,td{border:1px solid #ddd;padding:3px 10px;
text-align:left}th{background:#f5f5f5;font-weight:normal}td .n,td .t{font-variant-numeric:tabular-nums}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(360px,1fr));gap:14px;margin:1em 0;
align-items:start}
figure{margin:0;background:#fafafa;border:1px solid #e3e3e3;padding:6px}
figure.wide{grid-column:1/-1}img{width:100%;height:auto;display:block}
figcaption{font-size:0.9em;color:#555;margin-top:4px}
.verdict{font-size:1.15em;padding:0.6em 1em;border-radius:4px;margin:0.5em 0 1em}
.verdict.ok{background:#e8f5e9;border:1px solid #8bc34a}.verdict.bad{background:#fdecea;
border:1px solid #e57373}.warn{background:#fff3cd;border:1px solid #e0c060;padding:0.5em 1em}
pre{background:#f6f6f6;padding:0.8em;overflow:auto}"""


def build_report(out: str | os.PathLike, *, folder: Any = None,
                 metrics: dict | None = None) -> Path:
    """Write ``out/report.html`` and ``out/figures/*.png`` from the files in ``out``.

    The files read are first checked against the folder's ``run.json`` (a file
    of another run, or changed since, is refused before anything is drawn);
    the report is then the run's ``report`` stage (:class:`rvegen.folder.RunFolder`).
    ``folder`` and ``metrics`` are given by a pipeline that holds the folder.
    """
    from rvegen.errors import InputError
    from rvegen.folder import RunFolder, verify_files
    from rvegen.packing import load_packing

    out = Path(out)
    if folder is None:
        if not out.is_dir():
            raise InputError(f"'{out}' is not a folder written by rvegen run/pack/mesh")
        if not (out / "metrics.json").is_file():
            raise InputError(f"'{out / 'metrics.json'}' not found: run 'rvegen pack' or "
                             "'rvegen run' first")
        names = [name for name in ("packing.npz", "metrics.json", "mesh.json")
                 if (out / name).is_file()]
        mesh_path = _mesh_file(out)
        if mesh_path is not None:
            names.append(mesh_path.name)
        manifest = verify_files(out, names)
        join = {name: manifest["files"][name]["sha256"] for name in names}  # type: ignore[index]
        with RunFolder(out, command="rvegen report", join=join) as owned:
            if not owned.joined:
                raise InputError(f"'{out}' changed while the report was starting; run it again")
            return build_report(out, folder=owned)
    started = time.perf_counter()
    # a copy either way: the report adds its own time
    metrics = read_json(out / "metrics.json") if metrics is None else copy.deepcopy(metrics)
    packing = load_packing(out / "packing.npz")
    mesh_json = out / "mesh.json"
    mesh_report = read_json(mesh_json) if mesh_json.is_file() else None
    staging = folder.staging("report")
    try:
        try:
            page = _render(out, staging, metrics, packing, mesh_report, started,
                           folder.manifest)
        except (KeyError, TypeError, IndexError, AttributeError, ValueError) as exc:
            raise InputError(f"'{out}': metrics.json or mesh.json lacks an entry the report "
                             f"needs ({type(exc).__name__}: {exc})") from exc
        write_text(staging / "report.html", page)
        from rvegen.io import write_json

        write_json(staging / "metrics.json", metrics)
        folder.commit("report", staging, "done", {"seconds": metrics["timings"]["report"]})
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out / "report.html"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    return json.dumps(str(value))


def as_toml(tables: dict[str, Any]) -> str:
    """Scene tables (as ``tomllib`` reads them) written back as TOML."""
    lines: list[str] = []
    for name, body in tables.items():
        items = body if isinstance(body, list) else [body]
        for item in items:
            if not isinstance(item, dict):
                lines.append(f"{name} = {_toml_value(body)}")
                break
            lines.append(f"[[{name}]]" if isinstance(body, list) else f"[{name}]")
            lines += [f"{key} = {_toml_value(value)}" for key, value in item.items()]
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def _scene_block(metrics: dict, manifest: dict | None) -> str:
    """The scene as the user wrote it (its file's text, then the overrides), else as TOML."""
    record = (manifest or {}).get("scene") or {}
    text = record.get("text")
    if not text:
        tables = metrics.get("scene")
        if not tables:
            return ""
        text = as_toml(tables)
    overrides = record.get("overrides") or []
    where = f" ({html.escape(str(record['path']))})" if record.get("path") else ""
    extra = ("<p>with " + ", ".join(f"<code>--set {html.escape(o)}</code>" for o in overrides)
             + "</p>") if overrides else ""
    return f"<h3>Scene{where}</h3><pre>{html.escape(text)}</pre>{extra}"


def _verdict(metrics: dict, mesh_report: dict | None, warnings: list[str]) -> str:
    """One line: particles, density, elements, certificates, warnings."""
    parts = [f"{metrics.get('n_particles', '?')} particles",
             f"density {metrics.get('packing_density', float('nan')):.3f}"]
    cert = metrics.get("certificate", {}).get("ok")
    parts.append("packing certified" if cert else "packing certificate FAILED")
    if mesh_report is not None:
        parts.append(f"{mesh_report.get('n_elements', 0):,} elements".replace(",", "\u2009"))
        mesh_ok = (mesh_report.get("certificate") or {}).get("ok")
        parts.append("mesh certified" if mesh_ok else "mesh certificate FAILED")
    elif metrics.get("mesh_error"):
        parts.append("mesh FAILED")
    parts.append(f"{len(warnings)} warning{'s' if len(warnings) != 1 else ''}"
                 if warnings else "no warnings")
    ok = cert and (mesh_report is None or (mesh_report.get("certificate") or {}).get("ok")) \
        and not metrics.get("mesh_error")
    return (f'<p class="verdict {"ok" if ok else "bad"}">' + html.escape(" · ".join(parts))
            + "</p>")


def _embed_images(page: str, staging: Path) -> str:
    """Each ``figures/NAME.png`` as a data URI, so the HTML file stands alone."""
    import base64
    import re

    def inline(match: Any) -> str:
        path = staging / "figures" / match.group(1)
        if not path.is_file():
            return match.group(0)
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        return f'src="data:image/png;base64,{data}" data-file="figures/{match.group(1)}"'

    return re.sub(r'src="figures/([^"]+\.png)"', inline, page)


def _render(out: Path, staging: Path, metrics: dict, packing: Any, mesh_report: dict | None,
            started: float | None = None, manifest: dict | None = None) -> str:
    """The page, with its figures drawn into ``staging/figures`` and embedded."""
    started = time.perf_counter() if started is None else started
    figures = staging / "figures"
    figures.mkdir(exist_ok=True)
    warnings: list[str] = []
    if not metrics.get("certificate", {}).get("ok", True):
        warnings.append("packing certificate failed: " + "; ".join(
            metrics["certificate"].get("failures", [])))
    if metrics.get("method") == "optimize":
        sections = [_optimized_section(figures, metrics, packing, warnings)]
    else:
        sections = [_packing_section(out, figures, metrics, packing)]
    if metrics.get("mesh_error"):
        warnings.append("the mesh stage failed: " + metrics["mesh_error"])
        sections.append("<h2>Mesh</h2><p>The mesh stage failed; see the warning above.</p>")
    elif mesh_report is not None:
        warnings.extend(str(w) for w in mesh_report.get("warnings", []))
        sections.append(_mesh_section(out, figures, mesh_report, warnings))
    timings = dict(metrics.get("timings", {}))
    timings["report"] = time.perf_counter() - started  # this stage, figures included
    metrics.setdefault("timings", {})["report"] = timings["report"]
    timing_table = _table([(stage, _seconds(f"timings.{stage}", seconds))
                           for stage, seconds in timings.items()])
    run = _table([("seed", _num("seed", metrics["seed"])),
                  ("method", html.escape(str(metrics.get("method")))),
                  ("rvegen", html.escape(str(metrics.get("rvegen_version")))),
                  ("libraries", html.escape(_versions())),
                  ("populations", html.escape(", ".join(metrics.get("populations", []))))])
    warn = ("<h2>Warnings</h2>" + "".join(f'<p class="warn">{html.escape(w)}</p>'
                                          for w in warnings)) if warnings else ""
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>rvegen report</title>"
            f"<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<style>{_STYLE}</style></head><body><h1>rvegen report</h1>"
            f"{_verdict(metrics, mesh_report, warnings)}{warn}{''.join(sections)}"
            f"<h2>Run</h2>{run}<h3>Time per stage</h3>{timing_table}"
            f"{_scene_block(metrics, manifest)}</body></html>")
    return _embed_images(page, staging)
