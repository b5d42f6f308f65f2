"""A slice of the robustness study (pipelines/robustness.py): scenes that failed to mesh
or to certify in rvegen 0.3, one per class of failure fixed, each meshed and certified.

The whole study runs from pipelines/ (docs/robustness.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "pipelines"))

import robustness  # noqa: E402

from rvegen.mesh.mesher import mesh_packing  # noqa: E402
from rvegen.mesh.spec import parse_mesh  # noqa: E402
from rvegen.packing import TRUNCATED_CONE, Packing  # noqa: E402
from rvegen.verify_mesh import certify_mesh  # noqa: E402

#: seed -> what failed in 0.3 (the fixed failure classes)
FIXED = {
    4: "lognormal bed: a box plane passed 0.002 r from a sphere's pole axis; gmsh split one "
       "periodic curve but not its partner",
    10: "mixture of spheroids, ellipsoids and cones, periodic in x, y and z",
    11: "ellipsoids across a corner: face surfaces padded by 5e-6 went unpaired "
        "('nodes without partner')",
    13: "spheroids of aspect up to 10, periodic in x, y and z",
    15: "ellipsoids: a face and its periodic image cut separately differed by 0.4 % in area",
    16: "spheroids, one tangent to a face within 1e-6: an image face 10 % smaller",
    32: "ellipsoids, periodic in x and y: a cut face with no periodic partner",
    153: "spheroids whose poles turned onto a long axis: a surface gmsh could not mesh",
    83: "order 2 on a bimodal bed: gmsh's elastic high-order optimiser moved corner nodes "
        "and inverted two corner tetrahedra",
    117: "ellipsoids periodic in x and y: Frontal-Delaunay left a BSpline surface without "
         "elements ('HXT 3D mesh failed')",
    298: "optimised, no gap: spheroids 1.6e-7 apart, within OpenCASCADE's tolerance, "
         "fragmented into faces both claimed ('Found two overlapping facets')",
    293: "truncated cones periodic in x, y and z (0.4): a box plane's arc on a cone split at "
         "its vertex on one side only ('Different number of points (20 vs 19) for periodic "
         "correspondence'), in every periodic window tried",
}
#: seed -> the category it covers (scenes that passed in 0.3 too, so no regression). The
#: whole study (pipelines/robustness.py, docs/robustness.md) covers every category at
#: 300 scenes; these are its cheaper scenes, one per category the fixed ones leave out.
COVER = {
    0: "monosize bed, contacts none, h = r/3", 5: "monosize bed, h = r",
    12: "mixture periodic in x and y", 18: "optimised, gap", 150: "truncated cones, periodic xyz",
    151: "spheres, one tangent to a face", 152: "ellipsoids periodic xyz",
    155: "spheres periodic xyz", 156: "mixture", 160: "lognormal bed with gaps",
}


@pytest.mark.parametrize("seed", sorted(FIXED) + sorted(COVER))
def test_study_scene_meshes_and_certifies(seed: int) -> None:
    row = robustness.run_one(seed)
    assert row["status"] == "ok", f"{FIXED.get(seed) or COVER[seed]}: {row.get('cause')}"
    assert row["elements"] > 0 and row["sicn_min"] > 0.0


#: contact beds of the study with elements below SICN 0.1 in 0.4 -> what they were
QUALITY = {
    102: "monosize gap bed at h = r: slivers across the gaps (0.044)",
    147: "monosize gap bed, 10 diameters, h = r: slivers across the gaps (0.060)",
    228: "bimodal gap bed at h = r/2: a flat element on a sphere's seam (0.005)",
    208: "bimodal neck bed: four nodes of a sphere in one plane by its seam (SICN 4e-13)",
    22: "monosize gap bed (0.095); nodes of a periodic face must not slide: the free points "
        "of the size fields lie outside the box",
    69: "bimodal neck bed (0.007): a sphere's seam 0.004 above the floor beside its floor "
        "disc, two top-face circles 0.004 apart (small features, rvegen/mesh/features.py)",
    149: "monosize neck bed (0.004): a rim's vertex 0.002 from a seam's crossing, a face "
         "circle 0.007 from a box edge (small features)",
}


@pytest.mark.parametrize("seed", sorted(QUALITY))
def test_contact_beds_have_no_element_below_sicn_01(seed: int) -> None:
    """Gap fields at 16 x the lens, sizes at the model's small features and the local
    improvement (rvegen/mesh/improve.py)."""
    row = robustness.run_one(seed)
    assert row["status"] == "ok", row.get("cause")
    assert row["sicn_min"] >= 0.1, QUALITY[seed]


def test_a_neck_bed_meshes_and_certifies() -> None:
    """Necks between and under the grains of a small monosize bed."""
    from rvegen.pipeline import pack
    from rvegen.scene import parse_scene

    raw = {"container": {"size": [6.0, 6.0, 4.0], "periodic": [True, True, False]},
           "population": [{"name": "grains", "radius": 1.0}],
           "packing": {"method": "drop", "seed": 3}}
    packing = pack(parse_scene(raw)).packing
    result = mesh_packing(packing, parse_mesh({"relative_size": 0.5, "contacts": "neck",
                                               "formats": ["vtu"]}))
    report = result.report
    certificate = certify_mesh(result.extracted.volume_mesh(), report["box"], report["periodic"],
                               report["expected_phase_volumes"], report["volume_tolerance"],
                               report["phase_names"])
    assert certificate.ok, certificate.failures
    assert report["effects"]["n_necks"] > 20
    assert report["n_elements"] < 120_000  # no curvature sizing pulled down on the rims


def test_scenes_are_reproducible_from_their_seed() -> None:
    assert robustness.scene(123) == robustness.scene(123)
    kinds = {robustness.scene(s)["category"].split()[0] for s in range(20)}
    assert kinds == {"bed", "bodies", "optimised"}


def test_cylinders_are_truncated_cones_with_equal_radii() -> None:
    """OpenCASCADE's cone refuses equal radii; the mesher builds a cylinder."""
    box = np.array([[0.0, 0.0, 0.0], [3.0, 3.0, 3.0]])
    packing = Packing(box, np.array([True, True, True]), np.array([TRUNCATED_CONE]),
                      np.array([[0.1, 1.5, 1.5]]), np.eye(3)[None], np.array([[0.6, 0.6, 1.2]]),
                      np.array([0]), ["rods"])
    result = mesh_packing(packing, parse_mesh({"size": 0.25, "formats": ["vtu"]}))
    report = result.report
    certificate = certify_mesh(result.extracted.volume_mesh(), report["box"], report["periodic"],
                               report["expected_phase_volumes"], report["volume_tolerance"],
                               report["phase_names"])
    assert certificate.ok, certificate.failures
    assert report["expected_phase_volumes"]["1"] == pytest.approx(np.pi * 0.36 * 1.2, rel=1e-6)


def test_touching_spheres_left_as_they_are_are_named_in_a_warning() -> None:
    box = np.array([[0.0, 0.0, 0.0], [4.0, 3.0, 3.0]])
    packing = Packing.spheres(np.array([[1.0, 1.5, 1.5], [2.6, 1.5, 1.5]]), np.array([0.8, 0.8]),
                              box=box)
    result = mesh_packing(packing, parse_mesh({"size": 0.3, "formats": ["vtu"]}))
    (warning,) = result.report["warnings"]
    assert "0-1" in warning and 'mesh.contacts = "gap"' in warning
    gapped = mesh_packing(packing, parse_mesh({"size": 0.3, "contacts": "gap",
                                               "formats": ["vtu"]}))
    assert gapped.report["warnings"] == []


def test_a_failure_names_the_particles_of_the_entity() -> None:
    """particles_of walks up from a surface or curve to the particles that hold it."""
    from rvegen.mesh.effects import prepare
    from rvegen.mesh.geometry import build_model, particles_of
    from rvegen.mesh.session import gmsh_session

    box = np.array([[0.0, 0.0, 0.0], [3.0, 3.0, 3.0]])
    packing = Packing.spheres(np.array([[1.5, 1.5, 1.5], [0.2, 0.9, 2.0]]), np.array([0.5, 0.6]),
                              box=box)
    packing.periodic[:] = True
    prepared = prepare(packing, parse_mesh({"size": 0.3}))
    with gmsh_session() as gmsh:
        model = build_model(gmsh, prepared)
        cut = min(model.face_surfaces["xmin"], key=lambda t: gmsh.model.occ.getMass(2, t))
        assert particles_of(gmsh, model, 2, cut) == [1]
        curves = [t for _, t in gmsh.model.getBoundary([(2, cut)], oriented=False)]
        assert particles_of(gmsh, model, 1, curves[0]) == [1]


def test_sphere_poles_turn_away_from_a_plane_through_the_centre() -> None:
    """A periodic plane 0.002 r from a sphere's centre: its poles go far from the plane."""
    from rvegen.mesh.effects import prepare
    from rvegen.mesh.poles import pole_frames

    box = np.array([[0.0, 0.0, 0.0], [4.0, 4.0, 4.0]])
    packing = Packing.spheres(np.array([[0.002, 2.0, 2.0]]), np.array([1.0]), box=box)
    packing.periodic[:] = True
    prepared = prepare(packing, parse_mesh({"size": 0.5, "face_tolerance": 0.0}))
    (frame,) = pole_frames(prepared)
    centre = prepared.bodies.center[0]
    poles = centre + np.array([1.0, -1.0])[:, None] * frame[:, 2]
    plane = prepared.box[0, 0]
    assert np.min(np.abs(poles[:, 0] - plane)) > 0.9  # along x: a pole sits off each side
    assert np.allclose(frame.T @ frame, np.eye(3)) and np.linalg.det(frame) > 0


def test_volume_fraction_after_effects_counts_spheres_across_periodic_z() -> None:
    """A body-centred cubic array, periodic in x, y and z: fraction 2 (4/3 pi r^3) / a^3."""
    a, r = 2.0, 0.6
    centres = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]) * a / 2.0 + 0.3
    packing = Packing.spheres(centres, np.full(2, r), box=np.array([[0.0] * 3, [a] * 3]))
    packing.periodic[:] = True
    result = mesh_packing(packing, parse_mesh({"size": 0.3, "formats": ["vtu"]}))
    fractions = result.report["volume_fraction"]
    exact = 2 * 4.0 / 3.0 * np.pi * r**3 / a**3
    assert fractions["after_effects"] == pytest.approx(exact, rel=1e-9)
    assert fractions["cad"] == pytest.approx(exact, rel=1e-5)


def test_contact_refinement_fields_refine_at_an_opened_gap_and_certify() -> None:
    """contact_refinement < 1 puts gmsh size fields at the gap between two spheres."""
    box = np.array([[0.0, 0.0, 0.0], [4.0, 3.0, 3.0]])
    packing = Packing.spheres(np.array([[1.0, 1.5, 1.5], [2.6, 1.5, 1.5]]), np.array([0.8, 0.8]),
                              box=box)
    plain = mesh_packing(packing, parse_mesh({"size": 0.3, "contacts": "gap", "formats": ["vtu"]}))
    refined = mesh_packing(packing, parse_mesh({"size": 0.3, "contacts": "gap",
                                                "contact_refinement": 0.5, "formats": ["vtu"]}))
    report = refined.report
    certificate = certify_mesh(refined.extracted.volume_mesh(), report["box"], report["periodic"],
                               report["expected_phase_volumes"], report["volume_tolerance"],
                               report["phase_names"])
    assert certificate.ok, certificate.failures
    assert report["n_elements"] > 1.5 * plain.report["n_elements"]
    # the finest elements sit at the gap's midpoint (x = 1.8), not elsewhere
    points, cells = refined.extracted.points, refined.extracted.volume_cells[:, :4]
    edge = np.linalg.norm(points[cells[:, 0]] - points[cells[:, 1]], axis=1)
    centre = points[cells].mean(axis=1)
    near = np.linalg.norm(centre - [1.8, 1.5, 1.5], axis=1) < 0.1
    assert np.median(edge[near]) < 0.5 * np.median(edge[~near])


def test_gap_fields_also_follow_the_lens_between_a_sphere_and_a_closed_face() -> None:
    """A sphere resting 0.01 r above the floor parts from it as a sphere of twice its
    radius parts from another: the lens point lies midway, with lens radius 2 r; the
    periodic x and y faces get none."""
    from rvegen.mesh.effects import Prepared
    from rvegen.mesh.sizing import _gap_pairs

    box = np.array([[0.0, 0.0, 0.0], [4.0, 4.0, 4.0]])
    packing = Packing.spheres(np.array([[0.5, 2.0, 1.01], [2.0, 2.0, 2.5]]), np.array([1.0, 0.6]),
                              box=box, periodic=(True, True, False))
    middle, gap, lens = _gap_pairs(Prepared(packing, box), size=0.5)
    assert len(gap) == 1
    assert middle[0] == pytest.approx([0.5, 2.0, 0.005])
    assert gap[0] == pytest.approx(0.01) and lens[0] == pytest.approx(2.0)


def _bimodal_neck_bed() -> Packing:
    """Large and small grains: a large one carries many necks (the cut tools must not
    cross one another), and the phases tell the populations apart."""
    from rvegen.pipeline import pack
    from rvegen.scene import parse_scene

    raw = {"container": {"size": [5.0, 5.0, 2.5], "periodic": [True, True, False]},
           "population": [{"name": "large", "radius": 1.0, "number_fraction": 0.3},
                          {"name": "small", "radius": 0.4, "number_fraction": 0.7}],
           "packing": {"method": "drop", "seed": 5}}
    return pack(parse_scene(raw)).packing


def test_particles_built_in_batches_keep_their_particle_and_phase(monkeypatch) -> None:  # noqa: ANN001
    """Solids built in scratch models and read back as BREP keep their owners: each
    phase's CAD volume is its analytic volume after the necks, and the mesh certifies."""
    from rvegen.mesh import geometry

    monkeypatch.setattr(geometry, "BATCH", 4)  # many batches on a small bed
    packing = _bimodal_neck_bed()
    result = mesh_packing(packing, parse_mesh({"size": 0.4, "contacts": "neck",
                                               "neck_radius": 0.2, "formats": ["vtu"]}))
    report = result.report
    assert packing.n > 3 * geometry.BATCH
    analytic, cad = report["analytic_phase_volumes"], report["expected_phase_volumes"]
    assert set(cad) == {"0", "1", "2"}
    for phase in cad:
        # (analytic volumes count a triple overlap of caps twice: 4e-6 here; a particle
        # given to the wrong population moves 2 % of a phase)
        assert cad[phase] == pytest.approx(analytic[phase], rel=1e-4), phase
    certificate = certify_mesh(result.extracted.volume_mesh(), report["box"], report["periodic"],
                               cad, report["volume_tolerance"], report["phase_names"])
    assert certificate.ok, certificate.failures


def test_neck_cuts_remove_only_each_cap() -> None:
    """A sphere with many necks keeps the analytic volume: each cut removes its own cap."""
    from rvegen.mesh.geometry import _with_necks
    from rvegen.mesh.session import gmsh_session

    rng = np.random.default_rng(4)
    axes = rng.normal(size=(12, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    # planes 0.9 from the centre of a unit sphere, kept whose caps do not meet
    keep = [axes[0]]
    for axis in axes[1:]:
        if all(np.arccos(np.clip(axis @ k, -1, 1)) > 2 * np.arccos(0.9) for k in keep):
            keep.append(axis)
    with gmsh_session() as gmsh:
        tag = gmsh.model.occ.addSphere(0.0, 0.0, 0.0, 1.0)
        tag = _with_necks(gmsh.model.occ, tag, np.zeros(3), 1.0, [(0.9 * a, a) for a in keep])
        gmsh.model.occ.synchronize()
        volume = gmsh.model.occ.getMass(3, tag)
    cap = np.pi * 0.1**2 * (3.0 - 0.1) / 3.0
    assert len(keep) >= 4
    # (OCC integrates volumes to about 1e-8; one cap is 0.8 % of the sphere)
    assert volume == pytest.approx(4.0 / 3.0 * np.pi - len(keep) * cap, rel=1e-6)


def test_neck_rims_do_not_set_the_size_of_the_spheres() -> None:
    """A neck bed takes about the elements of the same bed with gaps (in 0.3 with
    sizes extended from the rims over every sphere face: 9 x as many)."""
    from rvegen.pipeline import pack
    from rvegen.scene import parse_scene

    raw = {"container": {"size": [8.0, 8.0, 3.0], "periodic": [True, True, False]},
           "population": [{"name": "grains", "radius": 1.0}],
           "packing": {"method": "drop", "seed": 1}}
    packing = pack(parse_scene(raw)).packing
    counts = {}
    for contacts in ("neck", "gap"):
        spec = {"size": 0.5, "contacts": contacts, "formats": ["vtu"]}
        if contacts == "neck":
            spec["neck_radius"] = 0.1
        counts[contacts] = mesh_packing(packing, parse_mesh(spec)).report["n_elements"]
    assert counts["neck"] < 2.0 * counts["gap"], counts


def test_a_sphere_just_above_the_floor_settles_onto_it_with_its_necks() -> None:
    """Seed 220 of the study: one sphere 0.012 above the floor moved the floor, the spheres
    resting on it were shrunk off it and their necks parted ("HXT 3D mesh failed")."""
    from rvegen.mesh.effects import prepare
    from rvegen.packing import SPHERE

    dy = np.sqrt(4.0 - 1.0 - 0.01**2)  # C rests on A (and B's image), 0.01 above the floor
    centres = np.array([[1.0, 1.0, 1.0], [3.0, 1.0, 1.0], [2.0, 1.0 + dy, 1.01]])
    packing = Packing(np.array([[0.0, 0.0, 0.0], [4.0, 4.5, 3.0]]), np.array([True, True, False]),
                      np.full(3, SPHERE), centres, np.tile(np.eye(3), (3, 1, 1)),
                      np.ones((3, 3)), np.zeros(3, dtype=np.int64), ["grains"])
    spec = parse_mesh({"relative_size": 0.5, "contacts": "neck", "formats": ["vtu"]})
    prepared = prepare(packing, spec)
    report = prepared.report
    assert set(report["settled_on_floor"]) == {2}
    assert "zmin_moved_to" not in report["cuts"] and not report["shrunk_for_faces"]
    assert sorted(prepared.floor_discs) == [0, 1, 2]
    r = prepared.bodies.radius
    # the floor cuts C as deep as the spheres resting on it
    depth = r - prepared.bodies.center[:, 2]
    assert np.allclose(depth / r, depth[0] / r[0], rtol=1e-12)
    # each neck: one disk, the same seen from either sphere
    assert len(prepared.necks) >= 3
    for neck in prepared.necks:
        i, j = neck.first, neck.second
        d_i = np.linalg.norm(neck.plane - prepared.bodies.center[i])
        d_j = np.linalg.norm(neck.plane + neck.shift - prepared.bodies.center[j])
        assert np.sqrt(r[i] ** 2 - d_i**2) == pytest.approx(np.sqrt(r[j] ** 2 - d_j**2), rel=1e-9)
    result = mesh_packing(packing, spec)
    report = result.report
    certificate = certify_mesh(result.extracted.volume_mesh(), report["box"], report["periodic"],
                               report["expected_phase_volumes"], report["volume_tolerance"],
                               report["phase_names"])
    assert certificate.ok, certificate.failures


@pytest.mark.parametrize("seed", [21, 220])
def test_neck_disks_are_what_the_cad_cuts_after_every_change(seed: int) -> None:
    """Each neck's disk, seen from either sphere, is the one its radius says, after the
    rims were moved off the faces, spheres shrunk off them and settled on the floor (until
    0.4 a resized neck changed only its recorded radius, not the spheres the CAD cuts)."""
    from rvegen.mesh.effects import _wrap, prepare

    drawn = robustness.scene(seed)
    packing, _ = robustness._packing_of(drawn)
    spec = parse_mesh(drawn["scene"]["mesh"])
    prepared = prepare(packing, spec)
    bodies, box = prepared.bodies, prepared.box
    r = bodies.radius
    assert prepared.report["necks_resized_for_faces"]
    resized = set(prepared.report["necks_resized_for_faces"])
    clear = 0
    for neck in prepared.necks:
        for k, point in ((neck.first, neck.plane), (neck.second, neck.plane + neck.shift)):
            disk = np.sqrt(r[k] ** 2 - np.sum((point - bodies.center[k]) ** 2))
            assert disk == pytest.approx(neck.radius, rel=1e-9)
        if f"{neck.first}-{neck.second}" not in resized:
            continue
        scale = min(r[neck.first], r[neck.second])
        for axis in np.flatnonzero(bodies.periodic):
            length = box[1, axis] - box[0, axis]
            offset = abs(_wrap(np.array([neck.plane[axis] - box[0, axis]]), length)[0])
            reach = neck.radius * np.sqrt(max(0.0, 1.0 - neck.axis[axis] ** 2))
            assert abs(offset - reach) > 0.5 * spec.face_tolerance * scale
        clear += 1
    assert clear > 0


def test_near_contacts_open_to_a_clearance_and_exact_contacts_stay() -> None:
    """Pairs nearer than 1e-5 of their size but not touching open to 1e-5; exact contacts,
    as drop and roll leaves them, stay; no pair of a shrunk body is left near."""
    from rvegen.mesh.effects import _CLEAR, _TOUCHING, prepare

    r = np.array([1.0, 1.0, 0.5, 1.0])
    x = [1.5, 3.5, 3.5 + 1.5 + 2e-7, 9.0]  # A touches B, C is 2e-7 from B, D is far
    packing = Packing.spheres(np.array([[v, 2.0, 2.0] for v in x]), r,
                              box=np.array([[0.0, 0.0, 0.0], [11.0, 4.0, 4.0]]))
    prepared = prepare(packing, parse_mesh({"size": 0.3, "formats": ["vtu"]}))
    shrunk = prepared.report["shrunk_for_contacts"]
    assert len(shrunk) == 1 and set(shrunk) <= {1, 2}
    assert 1.0 - 2e-5 < next(iter(shrunk.values())) < 1.0
    radius = prepared.bodies.dims[:, 0]
    for i in range(4):
        for j in range(i + 1, 4):
            size = min(radius[i], radius[j])
            gap = abs(x[j] - x[i]) - radius[i] - radius[j]
            assert gap <= _TOUCHING * size or gap >= _CLEAR * size * (1 - 1e-9), (i, j, gap)
    # the exact contact A-B is kept when C is the one that shrank
    if 2 in shrunk:
        assert radius[0] == radius[1] == 1.0


def test_spheroids_nearly_touching_within_the_cad_tolerance_mesh_and_certify() -> None:
    """Two spheroids tip to tip 1.6e-7 apart (an optimised packing's feasibility margin)."""
    from rvegen.packing import ELLIPSOID

    centres = np.array([[2.0, 1.6, 1.6], [5.0 + 1.6e-7, 1.6, 1.6]])
    packing = Packing(np.array([[0.0, 0.0, 0.0], [7.0, 3.2, 3.2]]), np.zeros(3, dtype=bool),
                      np.full(2, ELLIPSOID), centres, np.tile(np.eye(3), (2, 1, 1)),
                      np.array([[1.5, 0.8, 0.8]] * 2), np.zeros(2, dtype=np.int64), ["spheroids"])
    result = mesh_packing(packing, parse_mesh({"size": 0.25, "formats": ["vtu"]}))
    report = result.report
    assert len(report["effects"]["shrunk_for_contacts"]) == 1
    certificate = certify_mesh(result.extracted.volume_mesh(), report["box"], report["periodic"],
                               report["expected_phase_volumes"], report["volume_tolerance"],
                               report["phase_names"])
    assert certificate.ok, certificate.failures


def _matrix_elements_on_one_sphere(extracted, bodies) -> int:  # noqa: ANN001
    """Matrix tetrahedra whose four corners lie on one sphere (minimum images): flat, and
    outside a locally concave surface mesh."""
    corners = extracted.volume_cells[extracted.phase == 0][:, :4]
    points = extracted.points
    size = bodies.box[1] - bodies.box[0]
    on = np.full(len(points), -1)
    for j, (centre, radius) in enumerate(zip(bodies.center, bodies.radius)):
        delta = points - centre
        delta -= np.where(bodies.periodic, size * np.round(delta / size), 0.0)
        on[np.abs(np.linalg.norm(delta, axis=1) - radius) <= 1e-7 * radius] = j
    first = on[corners[:, 0]]
    return int(np.sum((first >= 0) & np.all(on[corners] == first[:, None], axis=1)))


def test_sphere_surfaces_are_flipped_convex_and_no_flat_matrix_element_fills_a_dent(
        monkeypatch) -> None:  # noqa: ANN001
    """On a lognormal gap bed Frontal-Delaunay's sphere meshes fold inwards; the volume mesher
    filled each dent with a flat matrix tetrahedron whose four nodes lie on the sphere (SICN
    0.035 before the flips). After the flips no matrix element has its four corners on one
    sphere, with either surface algorithm, which is the one gmsh runs."""
    from rvegen.mesh import mesher

    used = []
    generate = mesher._generate_surfaces

    def spy(gmsh, timings, *args):  # noqa: ANN001, ANN202
        used.append(int(gmsh.option.getNumber("Mesh.Algorithm")))
        return generate(gmsh, timings, *args)

    monkeypatch.setattr(mesher, "_generate_surfaces", spy)
    monkeypatch.setenv("RVEGEN_MESH_IN_PROCESS", "1")  # the spy hears the parent's gmsh
    from rvegen.pipeline import pack
    from rvegen.scene import parse_scene

    raw = {"container": {"size": [8.0, 8.0, 5.0], "periodic": [True, True, False]},
           "population": [{"name": "powder", "radius": {"distribution": "lognormal", "mean": 1.0,
                                                        "sigma": 0.25, "min": 0.6, "max": 1.4}}],
           "packing": {"method": "drop", "seed": 3}}
    packing = pack(parse_scene(raw)).packing  # 47 spheres
    worst, flips = {}, {}
    for algorithm in ("frontal-delaunay", "meshadapt"):
        result = mesh_packing(packing, parse_mesh({"size": 0.3, "contacts": "gap",
                                                   "surface_algorithm": algorithm,
                                                   "formats": ["vtu"]}))
        worst[algorithm] = _matrix_worst(result.extracted)
        flips[algorithm] = result.report["surface_flips"]
        assert _matrix_elements_on_one_sphere(result.extracted, result.prepared.bodies) == 0
    assert used == [6, 1]
    # measured (gmsh 4.15): 85 and 16 flips; matrix elements at inverse condition number
    # >= 0.155 with the default algorithm. The worst element of the mesh is a sliver inside
    # a sphere with four nodes on it (0.025 since the glued build of 0.4, MeshAdapt 0.004),
    # the particle side, which the flips do not touch
    assert flips["frontal-delaunay"] > flips["meshadapt"] > 0, flips
    assert worst["frontal-delaunay"] >= 0.1, worst


def _matrix_worst(extracted) -> float:  # noqa: ANN001
    """The smallest inverse condition number of the matrix tetrahedra (VTK's, through
    pyvista: for linear tetrahedra the quantity gmsh reports as SICN)."""
    import pyvista as pv

    corners = extracted.volume_cells[extracted.phase == 0][:, :4]
    cells = np.hstack([np.full((len(corners), 1), 4), corners]).ravel()
    grid = pv.UnstructuredGrid(cells, np.full(len(corners), pv.CellType.TETRA), extracted.points)
    return float(np.min(1.0 / np.asarray(grid.cell_quality("condition").cell_data["condition"])))


def test_small_spheres_mesh_from_a_node_at_their_centre(small_bed) -> None:  # noqa: ANN001
    """At h = r a sphere's surface nodes are all the volume mesher has inside it, and any
    four of them are cospherical: a flat tetrahedron between them survived (SICN 0.003 on
    a lognormal gap bed of the study, seed 160). Each whole sphere below two element sizes
    gets a node at its centre, and no particle element has its four corners on its sphere."""
    result = mesh_packing(small_bed, parse_mesh({"relative_size": 1.0, "contacts": "gap",
                                                 "formats": ["vtu"]}))
    ex, bodies = result.extracted, result.prepared.bodies
    from scipy.spatial import cKDTree

    whole = [p for p in range(bodies.n)
             if list(result.model.volume_particle.values()).count(p) == 1]
    assert whole
    distance, _ = cKDTree(ex.points).query(bodies.center[whole])
    assert np.all(distance <= 1e-9 * bodies.radius[whole])
    inside = ex.phase > 0
    corners = ex.volume_cells[inside][:, :4]
    owner = ex.particle[inside]
    gap = np.abs(np.linalg.norm(ex.points[corners] - bodies.center[owner][:, None, :], axis=2)
                 - bodies.radius[owner][:, None])
    on_sphere = gap <= 1e-7 * bodies.radius[owner][:, None]
    assert not np.any(np.all(on_sphere, axis=1) & np.isin(owner, whole))
    report = result.report
    certificate = certify_mesh(ex.volume_mesh(), report["box"], report["periodic"],
                               report["expected_phase_volumes"], report["volume_tolerance"],
                               report["phase_names"])
    assert certificate.ok, certificate.failures


def test_netgen_optimiser_on_a_gap_bed_gets_no_embedded_centres_and_meshes() -> None:
    """gmsh's Netgen optimiser ends the process, with no message, on a mesh with embedded
    points (the centre nodes of small spheres): with optimizer = "netgen" none are put in."""
    from rvegen.pipeline import pack
    from rvegen.scene import parse_scene

    raw = {"container": {"size": [6.0, 6.0, 4.0], "periodic": [True, True, False]},
           "population": [{"name": "grains", "radius": 1.0}],
           "packing": {"method": "drop", "seed": 3}}
    packing = pack(parse_scene(raw)).packing
    result = mesh_packing(packing, parse_mesh({"size": 0.5, "contacts": "gap",
                                               "optimizer": "netgen", "formats": ["vtu"]}))
    report = result.report
    certificate = certify_mesh(result.extracted.volume_mesh(), report["box"], report["periodic"],
                               report["expected_phase_volumes"], report["volume_tolerance"],
                               report["phase_names"])
    assert certificate.ok, certificate.failures
    assert report["quality"]["minSICN"]["min"] > 0.1  # measured: 0.161


@pytest.mark.parametrize("contacts", ["gap", "neck"])
def test_a_corner_tip_cut_off_by_a_sphere_is_a_matrix_volume_of_its_own(contacts: str) -> None:
    """A sphere crossing the three faces at a corner, the corner itself outside it, leaves
    the corner's tip a part of the matrix apart from the rest (seed 80 of the robustness
    study failed in HXT: "some volumes of the BRep were not found")."""
    from rvegen.packing import SPHERE

    r, e, length = 1.0, 0.65, 4.0  # r / sqrt(3) < e < r / sqrt(2): all three edges cut
    centres = np.array([[length - e] * 3, [1.6, 1.6, 1.6]])
    packing = Packing(np.array([[0.0] * 3, [length] * 3]), np.ones(3, dtype=bool),
                      np.full(2, SPHERE), centres, np.tile(np.eye(3), (2, 1, 1)),
                      np.full((2, 3), r), np.zeros(2, dtype=np.int64), ["spheres"])
    result = mesh_packing(packing, parse_mesh({"size": 0.3, "contacts": contacts,
                                               "face_tolerance": 0.0, "formats": ["vtu"]}))
    report = result.report
    # the corner's tip outside the sphere: the box corner, cut off by the three edge cuts
    assert report["matrix_pockets"] == 1
    certificate = certify_mesh(result.extracted.volume_mesh(), report["box"], report["periodic"],
                               report["expected_phase_volumes"], report["volume_tolerance"],
                               report["phase_names"])
    assert certificate.ok, certificate.failures
    # the tip is meshed: matrix elements beyond the sphere, within e of the corner
    phase0 = result.extracted.volume_cells[result.extracted.phase == 0][:, :4]
    centroid = result.extracted.points[phase0].mean(axis=1)
    corner = np.full(3, length)
    tip = (np.linalg.norm(centroid - (corner - e), axis=1) > r) & np.all(centroid > length - e, axis=1)
    assert tip.sum() > 0
