"""BEM surfaces: every particle's surface is closed and faces outward, cut by the box or not.

A particle's surface is its own triangles (``particle == k``) with those it
shares with another particle (``other_particle == k``, a neck) turned over. It
is closed when each directed edge meets its reverse once, and outward when the
volume it encloses (divergence theorem) is positive and equals the particle's
meshed volume.
"""

from __future__ import annotations

import meshio
import numpy as np
import pytest

from rvegen.cli import main


@pytest.fixture(scope="module", params=["neck-1", "gap-1", "neck-2"])
def bed(request, tmp_path_factory):
    from tests.conftest import ROOT

    contacts, order = request.param.split("-")
    out = tmp_path_factory.mktemp(request.param)
    text = (ROOT / "examples" / "powder_bed_mesh.toml").read_text()
    if contacts == "gap":
        text = text.replace('contacts = "neck"', 'contacts = "gap"').replace(
            "neck_radius = 0.2", "gap = 0.05")
    (out / "scene.toml").write_text(text)
    assert main(["run", str(out / "scene.toml"), "--out", str(out / "run"), "--quiet",
                 "--set", "mesh.formats=['vtu', 'inp']", "--set", f"mesh.order={order}"]) == 0
    out = out / "run"
    return out


def _closed_outward(points, triangles, particle, other, k):
    t = np.concatenate([triangles[particle == k], triangles[other == k][:, [0, 2, 1]]])
    edges = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    forward = {tuple(e) for e in edges}
    closed = len(forward) == len(edges) and forward == {tuple(e) for e in edges[:, ::-1]}
    volume = np.einsum("ij,ij->i", points[t[:, 0]],
                       np.cross(points[t[:, 1]], points[t[:, 2]])).sum() / 6.0
    return closed, volume


def test_every_particle_surface_is_closed_and_outward(bed):
    surface = meshio.read(bed / "surface.vtu")
    volume_mesh = meshio.read(bed / "mesh.vtu")
    triangles = surface.cells[0].data[:, :3]
    particle = np.asarray(surface.cell_data["particle"][0])
    other = np.asarray(surface.cell_data["other_particle"][0])
    tets = volume_mesh.cells[0].data[:, :4]
    points = volume_mesh.points
    a, b, c = (points[tets[:, k]] - points[tets[:, 0]] for k in (1, 2, 3))
    tet_volume = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    tet_particle = np.asarray(volume_mesh.cell_data["particle"][0])
    particles = np.unique(particle[particle >= 0])
    assert particles.size >= 10
    cut = 0
    for k in particles:
        closed, enclosed = _closed_outward(surface.points, triangles, particle, other, k)
        assert closed, f"particle {k}: surface not closed"
        meshed = tet_volume[tet_particle == k].sum()  # straight-sided corners, as the triangles
        assert enclosed == pytest.approx(meshed, rel=1e-9), f"particle {k}"
        cut += int(np.any((np.asarray(surface.cell_data["box_face"][0]) >= 0) & (particle == k)))
    assert cut >= 3  # particles cut by the box are among them


def test_surface_inp_uses_shell_elements_and_a_set_per_particle(bed):
    text = (bed / "surface.inp").read_text()
    assert "TYPE=S3," in text or "TYPE=S6," in text
    assert "R3D3" not in text and "CPE6" not in text
    surface = meshio.read(bed / "surface.vtu")
    for k in np.unique(np.asarray(surface.cell_data["particle"][0])):
        if k >= 0:
            assert f"ELSET=PARTICLE_{k}\n" in text
