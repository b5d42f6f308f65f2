"""The sweep report ``DIR/report.html``: statistics of the metrics against the axes, images embedded.

For each axis, each metric's mean and 95 % confidence interval (Student's t
over the realisations that share the axis value, one line per combination of
the other axes). An axis that is the box size (``container.size``) also gets
the RVE-convergence plots: mean +- CI against the box edge (the cube root of
its volume), and the relative spread (standard deviation over mean) against
the number of particles, with the ``N^-1/2`` of independent samples for
reference. Time per realisation against each axis shows what accuracy costs.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_report", "confidence", "METRICS"]

#: metrics shown first when they vary (then any other numeric column, up to ``_MOST``)
METRICS = ("packing_density", "bulk_density", "mean_coordination", "volume_fraction",
           "n_particles", "box_volume", "mesh.n_elements", "mesh.quality.minSICN.min",
           "mesh.volume_fraction.meshed")
_MOST = 8
_DONE = ("ok", "cached")


def confidence(values: Any, level: float = 0.95) -> tuple[float, float, int]:
    """Mean, half-width of its ``level`` confidence interval (Student's t) and count."""
    from scipy import stats

    x = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if not x.size:
        return math.nan, math.nan, 0
    if x.size == 1:
        return float(x[0]), math.nan, 1
    half = float(stats.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return float(x.mean()), half, int(x.size)


def _numeric(frame: Any, column: str) -> bool:
    import pandas as pd

    return column in frame and pd.api.types.is_numeric_dtype(frame[column]) and \
        frame[column].notna().any()


def _metrics(frame: Any) -> list[str]:
    """Numeric metric columns that vary between realisations, known ones first."""
    skip = {"seed", "exit_status", "peak_memory_mb", "seconds", "certified", "mesh.certified"}
    candidates = [m for m in METRICS if _numeric(frame, m)]
    candidates += sorted(c for c in frame.columns
                         if c not in candidates and c not in skip and not c.startswith("seconds")
                         and not c.startswith("generator.") and not c.endswith(".n")
                         and _numeric(frame, c))
    return [c for c in candidates if frame[c].nunique(dropna=True) > 1][:_MOST]


def _box_edge(value: Any) -> float:
    size = json.loads(value) if isinstance(value, str) else value
    size = np.atleast_1d(np.asarray(size, dtype=float))
    return float(np.prod(size) ** (1.0 / size.size))


def _positions(frame: Any, axis: str) -> tuple[dict[Any, float], str, bool]:
    """x position of each value of an axis, the x label and whether the values are numbers."""
    values = list(dict.fromkeys(frame[axis].tolist()))
    if axis == "container.size":
        return {v: _box_edge(v) for v in values}, "box edge (cube root of the volume)", True
    if all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
           for v in values):
        return {v: float(v) for v in values}, axis, True
    return {v: float(i) for i, v in enumerate(values)}, axis, False


def _figure_png(figure: Any) -> str:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(figure)
    return base64.b64encode(buffer.getvalue()).decode()


def _against(frame: Any, axis: str, others: list[str], columns: list[str], title: str) -> str:
    """One panel per column: mean +- 95 % CI against ``axis``, a line per other-axes combination."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    position, label, numeric = _positions(frame, axis)
    n = len(columns)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    figure, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    groups = frame.groupby(others, dropna=False) if others else [((), frame)]
    for panel, column in zip(axes.flat, columns, strict=False):
        for key, group in groups:
            xs, means, halves = [], [], []
            for value, part in group.groupby(axis, sort=False):
                mean, half, _ = confidence(part[column].tolist())
                xs.append(position[value])
                means.append(mean)
                halves.append(0.0 if math.isnan(half) else half)
            order = np.argsort(xs)
            name = ", ".join(f"{o} = {k}" for o, k in zip(others, np.atleast_1d(key), strict=False))
            panel.errorbar(np.array(xs)[order], np.array(means)[order],
                           yerr=np.array(halves)[order], marker="o", capsize=3,
                           label=name or None)
        panel.set_xlabel(label)
        panel.set_ylabel(column)
        if numeric and len(position) <= 8:
            panel.set_xticks(sorted(position.values()))
        if not numeric:
            ticks = sorted(position.items(), key=lambda item: item[1])
            panel.set_xticks([p for _, p in ticks], [str(v) for v, _ in ticks], rotation=20,
                             fontsize=8)
        if others and len(groups) > 1 and len(groups) <= 6:  # type: ignore[arg-type]
            panel.legend(fontsize=7)
    for panel in list(axes.flat)[n:]:
        panel.axis("off")
    figure.suptitle(title)
    figure.tight_layout()
    return _figure_png(figure)


def _convergence(frame: Any, metrics: list[str]) -> str:
    """Relative spread of each metric against the mean number of particles, per box size."""
    import matplotlib.pyplot as plt

    figure, panel = plt.subplots(figsize=(5.5, 4))
    counts: list[float] = []
    anchor: tuple[float, float] | None = None
    for column in metrics:
        xs, spreads = [], []
        for _, part in frame.groupby("container.size", sort=False):
            values = part[column].dropna().to_numpy(dtype=float)
            if values.size < 2 or values.mean() == 0:
                continue
            xs.append(float(part["n_particles"].mean()))
            spreads.append(float(values.std(ddof=1) / abs(values.mean())))
        if xs and column != "n_particles":
            order = np.argsort(xs)
            panel.loglog(np.array(xs)[order], np.array(spreads)[order], marker="o", label=column)
            counts += xs
            if anchor is None and spreads[order[0]] > 0:
                anchor = (xs[order[0]], spreads[order[0]])
    if counts and anchor is not None:  # independent samples: spread ~ N^-1/2, through the first
        grid = np.array([min(counts), max(counts)])
        panel.loglog(grid, anchor[1] * (grid / anchor[0]) ** -0.5, "k--", lw=0.8,
                     label="N^-1/2 (independent samples)")
    panel.set_xlabel("particles (mean per box size)")
    panel.set_ylabel("relative spread (std / mean)")
    panel.legend(fontsize=7)
    panel.set_title("RVE convergence: spread between realisations")
    return _figure_png(figure)


def _table(frame: Any, by: list[str], columns: list[str]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in [*by, "n", *columns])
    lines = [f"<tr>{head}</tr>"]
    groups = frame.groupby(by, dropna=False, sort=False) if by else [((), frame)]
    for key, part in groups:
        cells = [f"<td>{html.escape(str(k))}</td>" for k in np.atleast_1d(key)] if by else []
        cells.append(f"<td>{len(part)}</td>")
        for column in columns:
            mean, half, _ = confidence(part[column].tolist())
            text = "" if math.isnan(mean) else f"{mean:.5g}" + ("" if math.isnan(half)
                                                                else f" ± {half:.2g}")
            cells.append(f"<td>{text}</td>")
        lines.append("<tr>" + "".join(cells) + "</tr>")
    return "<table>" + "\n".join(lines) + "</table>"


_STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
table{border-collapse:collapse;font-size:13px;margin:1em 0}td,th{border:1px solid #ccc;
padding:3px 8px;text-align:right}th{background:#f3f3f3}img{max-width:100%}
.note{color:#555;font-size:13px}"""


def write_report(out: Path, spec: Any, rows: list[dict[str, Any]]) -> Path:
    """Write ``out/report.html`` (atomically) from the rows of a sweep."""
    import pandas as pd

    from rvegen.io import write_text

    table = pd.DataFrame(rows)
    statuses = table["status"].value_counts().to_dict() if len(table) else {}
    done = table[table["status"].isin(_DONE)] if len(table) else table
    axes = [a for a in spec.axes if a in table]
    parts = [f"<h1>Sweep of {html.escape(Path(spec.scene).name)}</h1>",
             f"<p>{len(table)} realisations: " +
             ", ".join(f"{v} {html.escape(str(k))}" for k, v in sorted(statuses.items())) +
             f"; seeds {html.escape(str(spec.seeds))}; axes " +
             (", ".join(html.escape(a) for a in axes) or "none") + ".</p>",
             "<p class='note'>Each point is the mean over the realisations that share the axis "
             "value, its bar the 95 % confidence interval (Student's t); one line per "
             "combination of the other axes.</p>"]
    failed = table[table["status"] == "failed"] if len(table) else table
    if len(failed):
        parts.append("<h2>Failed realisations</h2>" + "<table><tr><th>realisation</th>"
                     "<th>error</th></tr>" + "".join(
                         f"<tr><td>{html.escape(str(r['realisation']))}</td>"
                         f"<td style='text-align:left'>{html.escape(str(r['error']))}</td></tr>"
                         for _, r in failed.iterrows()) + "</table>")
    metrics = _metrics(done) if len(done) else []
    timing = [c for c in ("seconds", "seconds_pack", "seconds_analyse", "seconds_check",
                          "seconds_mesh", "peak_memory_mb") if _numeric(done, c)]
    if len(done) and metrics:
        parts.append("<h2>Metrics</h2>" + _table(done, axes, metrics))
        for axis in axes:
            others = [a for a in axes if a != axis]
            image = _against(done, axis, others, metrics, f"metrics against {axis}")
            parts.append(f"<h3>Against {html.escape(axis)}</h3><img src='data:image/png;base64,"
                         f"{image}'>")
            if axis == "container.size" and _numeric(done, "n_particles"):
                parts.append("<h3>RVE convergence</h3><img src='data:image/png;base64,"
                             f"{_convergence(done, metrics)}'>")
    if len(done) and timing:
        parts.append("<h2>What it costs</h2>" + _table(done, axes, timing))
        for axis in axes:
            others = [a for a in axes if a != axis]
            image = _against(done, axis, others, timing, f"time and memory against {axis}")
            parts.append(f"<img src='data:image/png;base64,{image}'>")
        if any(r.get("status") == "cached" for r in rows):
            parts.append("<p class='note'>Cached realisations report the time of the run "
                         "that made them.</p>")
    document = ("<!doctype html><html><head><meta charset='utf-8'><title>rvegen sweep</title>"
                f"<style>{_STYLE}</style></head><body>" + "\n".join(parts) + "</body></html>")
    return write_text(out / "report.html", document)
