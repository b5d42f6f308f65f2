"""Matplotlib figures of a packing and its mesh, drawn from the exact geometry and the metrics."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rvegen.packing import Packing

__all__ = ["cross_section", "coordination", "pair_distribution", "density_profile",
           "quality_histograms"]

COLOURS = ["#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860"]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _names(packing: Packing) -> list[str]:
    count = int(packing.phase.max(initial=0)) + 1
    return [packing.population_names[k] if k < len(packing.population_names) else f"phase {k}"
            for k in range(count)]


def cross_section(packing: Packing, path: Path) -> Path:
    """Circles where the spheres meet the plane y = y_min + 0.5 (y_max - y_min) (paper Figs. 5b, 6b)."""
    plt = _plt()
    box = packing.box
    y = box[0, 1] + 0.5 * (box[1, 1] - box[0, 1])
    fig, ax = plt.subplots(figsize=(4.5, 8))
    length = box[1, 1] - box[0, 1]
    for shift in (-length, 0.0, length) if packing.periodic[1] else (0.0,):
        d = np.abs(packing.center[:, 1] + shift - y)
        cut = d < packing.radius
        for k in np.flatnonzero(cut):
            rho = np.sqrt(packing.radius[k] ** 2 - d[k] ** 2)
            ax.add_patch(plt.Circle((packing.center[k, 0], packing.center[k, 2]), rho,
                                    color=COLOURS[packing.phase[k] % len(COLOURS)], alpha=0.85))
    ax.set_xlim(box[0, 0], box[1, 0])
    ax.set_ylim(box[0, 2], box[1, 2])
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_title(f"cross-section y = {y:g}")
    return _save(fig, path)


def solver_history(generator: dict[str, Any], path: Path) -> Path:
    """Container volume against time and against IPOPT iterations, one line per start."""
    plt = _plt()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    history = generator.get("history", [])
    for k in sorted({h["start"] for h in history}):
        rows = [h for h in history if h["start"] == k and h.get("certified", True)
                and h["phase"] in ("start", "round")]
        if not rows:
            continue
        name = next((s["name"] for s in generator.get("starts", []) if s["start"] == k), f"start {k + 1}")
        colour = COLOURS[k % len(COLOURS)]
        left.plot([h["time"] for h in rows], [h["volume"] for h in rows], "o-", ms=3, color=colour,
                  label=name)
        right.plot(np.cumsum([h.get("iterations", 0) for h in rows]), [h["volume"] for h in rows], "o-",
                   ms=3, color=colour)
    best = generator.get("box_volume")
    for ax, label in ((left, "time (s)"), (right, "IPOPT iterations in the start")):
        if best is not None:
            ax.axhline(best, color="black", lw=0.8, ls="--")
        ax.set_xlabel(label)
        ax.set_ylabel("container volume")
    left.legend(fontsize=7)
    left.set_title("best so far: dashed")
    return _save(fig, path)


def coordination(metrics: dict[str, Any], path: Path) -> Path:
    """Fraction of spheres with each coordination number, per population (paper Fig. 7)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    total = metrics["n_particles"]
    groups = metrics["coordination_by_population"]
    width = 0.8 / max(1, len(groups))
    for k, (name, group) in enumerate(groups.items()):
        counts = np.asarray(group["histogram"], dtype=float)
        ax.bar(np.arange(len(counts)) + (k - (len(groups) - 1) / 2) * width, counts / total,
               width=width, color=COLOURS[k % len(COLOURS)], label=f"{name} (mean {group['mean']:.2f})")
    ax.set_xlabel("coordination number")
    ax.set_ylabel("fraction of all spheres")
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def pair_distribution(metrics: dict[str, Any], path: Path) -> Path:
    """The paper's g(r) = dN/(N_t r dr) and the normalised partials g_ab(r) (paper Figs. 8, 9)."""
    plt = _plt()
    pdf = metrics["pair_distribution"]
    r = np.asarray(pdf["r"])
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    left.plot(r, pdf["g_paper"], color="k")
    left.set(xlabel="r", ylabel="g(r) = dN / (N_t r dr)", title="paper's definition")
    for k, (pair, values) in enumerate(pdf["partial"].items()):
        right.plot(r, [np.nan if v is None else v for v in values], label=pair,
                   color=COLOURS[k % len(COLOURS)])
    right.axhline(1.0, color="grey", lw=0.8)
    right.set(xlabel="r", ylabel="g_ab(r)", title="normalised partials")
    right.legend()
    for ax in (left, right):
        ax.grid(alpha=0.3)
    return _save(fig, path)


def density_profile(packing: Packing, metrics: dict[str, Any], path: Path,
                    bins: int = 100) -> Path:
    """Solid fraction in thin slabs along z: the wall and top layers the bulk leaves out."""
    from rvegen.analysis import sphere_volume_in_slab

    plt = _plt()
    box = packing.box
    edges = np.linspace(box[0, 2], box[1, 2], bins + 1)
    area = float(np.prod(box[1, :2] - box[0, :2]))
    fraction = [sphere_volume_in_slab(packing.center[:, 2], packing.radius, a, b).sum()
                / (area * (b - a)) for a, b in zip(edges[:-1], edges[1:])]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(0.5 * (edges[1:] + edges[:-1]), fraction, color="k", lw=1)
    z0, z1 = metrics["bulk_slab"]
    ax.axvspan(z0, z1, color=COLOURS[0], alpha=0.12, label="bulk slab")
    ax.axhline(metrics["bulk_density"], color=COLOURS[0], ls="--",
               label=f"bulk density {metrics['bulk_density']:.4f}")
    ax.set(xlabel="z", ylabel="solid fraction in slab")
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def quality_histograms(quality: dict[str, np.ndarray], phase: np.ndarray, names: list[str],
                       path: Path) -> Path:
    """Histograms of element quality per phase (SICN or scaled Jacobian)."""
    plt = _plt()
    phase = np.rint(np.asarray(phase)).astype(int)  # MSH cell data reads back as floats
    fig, axes = plt.subplots(1, len(quality), figsize=(5.5 * len(quality), 4))
    axes = np.atleast_1d(axes)
    for ax, (name, values) in zip(axes, quality.items()):
        for p in np.unique(phase):
            label = names[p] if p < len(names) else f"phase {p}"
            ax.hist(values[phase == p], bins=50, range=(0, 1), alpha=0.6, label=label,
                    color=COLOURS[int(p) % len(COLOURS)])
        ax.set(xlabel=name, ylabel="elements", yscale="log")
        ax.legend()
        ax.grid(alpha=0.3)
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
