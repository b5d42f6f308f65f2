"""Offscreen pyvista renders: the packing in 3-D, a clipped mesh by phase, the worst elements."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rvegen.packing import SPHERE, Packing

__all__ = ["packing_view", "tetra_grid", "mesh_clip_view", "worst_elements_view"]

_COLOURS = ["#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860"]


def _headless() -> None:
    """Without a display, render through EGL: VTK would try X first and warn on stderr."""
    import os

    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def _plotter(size: tuple[int, int]) -> Any:
    _headless()
    import pyvista as pv

    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.set_background("white")  # type: ignore[arg-type]
    return plotter


def _box_outline(box: np.ndarray) -> Any:
    import pyvista as pv

    return pv.Box(bounds=(box[0, 0], box[1, 0], box[0, 1], box[1, 1], box[0, 2], box[1, 2])
                  ).outline()


def _bodies_surface(packing: Packing, rows: np.ndarray) -> Any:
    """Ellipsoids and truncated cones as one triangulated surface, in place."""
    import pyvista as pv

    from rvegen.packing import ELLIPSOID

    sphere = pv.Sphere(radius=1.0, theta_resolution=24, phi_resolution=16)
    cylinder = pv.Cylinder(center=(0, 0, 0), direction=(0, 0, 1), radius=1.0, height=1.0,
                           resolution=32, capping=True).triangulate()
    parts = []
    for k in rows:
        if packing.kind[k] == ELLIPSOID:
            local = np.asarray(sphere.points) * packing.dims[k]
            faces = sphere.faces
        else:
            r1, r2, h = packing.dims[k]
            base = np.asarray(cylinder.points)
            t = base[:, 2] + 0.5  # 0 at the bottom, 1 at the top
            radius = r1 + (r2 - r1) * t
            local = np.column_stack([base[:, 0] * radius, base[:, 1] * radius, base[:, 2] * h])
            faces = cylinder.faces
        world = local @ packing.rotation[k].T + packing.center[k]
        parts.append(pv.PolyData(world, faces))
    return pv.merge(parts) if len(parts) > 1 else parts[0]


def packing_view(packing: Packing, path: Path, size: tuple[int, int] = (700, 700),
                 camera: str = "iso") -> Path:
    """Particles coloured by population, with the container (paper Figs. 5a, 6a; the
    optimised layouts of Romanova et al., Figs. 1, 2).

    ``camera`` is ``"iso"``, or ``"xy"``, ``"xz"``, ``"yz"`` for orthographic views.
    """
    import pyvista as pv

    plotter = _plotter(size)
    for phase in np.unique(packing.phase):
        others = np.flatnonzero((packing.phase == phase) & (packing.kind != SPHERE))
        if others.size:
            plotter.add_mesh(_bodies_surface(packing, others), color=_COLOURS[int(phase) % len(_COLOURS)],
                             smooth_shading=True)
        rows = np.flatnonzero((packing.phase == phase) & (packing.kind == SPHERE))
        if not rows.size:
            continue
        cloud = pv.PolyData(packing.center[rows])
        cloud["radius"] = packing.radius[rows]
        glyphs = cloud.glyph(scale="radius", factor=2.0, geom=pv.Sphere(radius=0.5,
                                                                         theta_resolution=16,
                                                                         phi_resolution=12),
                             orient=False)
        plotter.add_mesh(glyphs, color=_COLOURS[int(phase) % len(_COLOURS)], smooth_shading=True)
    plotter.add_mesh(_box_outline(packing.box), color="black", line_width=2)
    plotter.camera_position = camera
    if camera != "iso":
        plotter.enable_parallel_projection()
    plotter.screenshot(str(path))
    plotter.close()
    return path


def tetra_grid(mesh: Any) -> Any:
    """The corner tetrahedra of a meshio mesh as a pyvista grid with ``phase`` cell data."""
    import pyvista as pv

    blocks = [b for b in mesh.cells if b.type.startswith("tetra")]
    corners = np.concatenate([b.data[:, :4] for b in blocks])
    cells = np.hstack([np.full((len(corners), 1), 4), corners]).ravel()
    grid = pv.UnstructuredGrid(cells, np.full(len(corners), pv.CellType.TETRA),
                               np.asarray(mesh.points))
    keep = [k for k, b in enumerate(mesh.cells) if b.type.startswith("tetra")]
    grid.cell_data["phase"] = np.concatenate([np.asarray(mesh.cell_data["phase"][k]) for k in keep])
    return grid


def mesh_clip_view(grid: Any, box: np.ndarray, path: Path, size: tuple[int, int] = (700, 700),
                   names: list[str] | None = None) -> Path:
    """The mesh (a :func:`tetra_grid`) clipped at mid-y, coloured by phase, edges shown;
    with ``names`` (by phase index) the legend names the phases present."""
    middle = 0.5 * (box[0] + box[1])
    clipped = grid.clip(normal="y", origin=middle, crinkle=True)
    plotter = _plotter(size)
    present = sorted(int(p) for p in np.unique(grid.cell_data["phase"]))
    # one colour per phase index, so a phase keeps its colour whichever phases are present
    clipped.cell_data["shown"] = np.searchsorted(present, clipped.cell_data["phase"])
    colours = [_COLOURS[p % len(_COLOURS)] for p in present]
    labels = {k: (names[p] if names and p < len(names) else f"phase {p}")
              for k, p in enumerate(present)}
    plotter.add_mesh(clipped, scalars="shown", categories=True,
                     cmap=colours if len(colours) > 1 else colours * 2,
                     clim=[-0.5, len(present) - 0.5], annotations=labels,
                     show_edges=True, edge_color="#333333", line_width=0.3,
                     scalar_bar_args={"title": "phase", "n_labels": 0, "vertical": True,
                                      "position_x": 0.9, "position_y": 0.05,
                                      "width": 0.04, "height": 0.06 * len(present) + 0.04,
                                      "label_font_size": 14, "title_font_size": 16})
    plotter.add_mesh(_box_outline(box), color="black", line_width=2)
    plotter.camera_position = "iso"
    plotter.screenshot(str(path))
    plotter.close()
    return path


def worst_elements_view(grid: Any, quality: np.ndarray, path: Path, count: int = 20,
                        size: tuple[int, int] = (1200, 560)) -> tuple[Path, np.ndarray]:
    """Where the worst elements are, and a close-up of the worst one.

    Left: the RVE's box, its particles' surfaces (translucent, by phase) and the
    ``count`` worst elements as red markers. Right: the worst element (red) and
    the elements around it, coloured by phase, edges drawn. Returns the path and
    the centres of the ``count`` worst elements.
    """
    import pyvista as pv

    _headless()
    worst = np.argsort(quality)[:count]
    centres = grid.cell_centers().points
    focus = centres[worst[0]]
    reach = 4.0 * float(np.max(np.ptp(grid.extract_cells(worst[:1]).points, axis=0)) + 1e-12)
    near = np.flatnonzero(np.linalg.norm(centres - focus, axis=1) < reach)
    phases = max(2, int(np.max(grid.cell_data["phase"])) + 1)
    bounds = np.array(grid.bounds).reshape(3, 2).T
    plotter = pv.Plotter(off_screen=True, window_size=list(size), shape=(1, 2), border=False)
    plotter.set_background("white")  # type: ignore[arg-type]
    plotter.subplot(0, 0)
    solid = grid.threshold(0.5, scalars="phase")
    if solid.n_cells:
        surface = solid.extract_surface(algorithm="dataset_surface")
        plotter.add_mesh(surface, scalars="phase", cmap=_COLOURS[:phases], clim=[0, phases - 1],
                         opacity=0.25, show_scalar_bar=False)
    plotter.add_mesh(_box_outline(bounds), color="black", line_width=2)
    plotter.add_mesh(pv.PolyData(centres[worst]), color="#d62728", point_size=12,
                     render_points_as_spheres=True)
    plotter.add_text(f"the {len(worst)} worst elements", font_size=10, color="black")
    plotter.camera_position = "iso"
    plotter.subplot(0, 1)
    context = grid.extract_cells(near)
    plotter.add_mesh(context, scalars="phase", cmap=_COLOURS[:phases], clim=[0, phases - 1],
                     opacity=0.35, show_edges=True, edge_color="#555555", show_scalar_bar=False)
    plotter.add_mesh(grid.extract_cells(worst[:1]), color="#d62728", show_edges=True,
                     line_width=2)
    plotter.add_text(f"the worst (quality {quality[worst[0]]:.3g}) and its neighbours",
                     font_size=10, color="black")
    plotter.camera_position = "iso"
    plotter.reset_camera(bounds=context.bounds)  # type: ignore[call-arg]
    plotter.screenshot(str(path))
    plotter.close()
    return path, centres[worst]
