"""Robustness study: seeded scenes nobody tuned for, each packed, meshed and certified.

Every scene is drawn from one integer seed (``scene(seed)``), so any row of the
table can be rebuilt and rerun on its own:

- **beds**: drop-and-roll beds, periodic in x and y: monosize; bimodal 2:1, 3:1,
  5:1; lognormal (sigma 0.1-0.4 of the mean, truncated); lateral edges of 4 to
  12 largest diameters; contacts none, gap (0.02-0.05) or neck (0.1-0.3); mesh
  sizes from r to r/4 of the smallest radius; order 1 or 2;
- **bodies**: random packings of spheres, spheroids (aspect up to 10), general
  ellipsoids, truncated cones (near-full cones included) and mixtures, periodic on
  all three axes or on x and y, with random rotations; the first bodies are put
  across a corner, an edge and a face, and in some scenes a body is tangent to a
  face to within 1e-6 of its size;
- **optimised**: the optimiser's own packings of cones and ellipsoids, with and
  without a gap.

Each scene runs in a worker process with a time limit; the packing is certified
first (a scene the study drew wrongly is not the mesher's fault), then meshed,
then the mesh is certified independently (``rvegen.verify_mesh``). The table
(success per category, causes of failure, time, elements, quality) goes to
docs/robustness.md and docs/data/robustness.json.

    python pipelines/robustness.py [--scenes 300] [--first 0] [--timeout 300]
    python pipelines/robustness.py --only 17 41      # rerun chosen scenes, print rows
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import DATA, DOCS, machine  # noqa: E402

#: share of the scenes per category (of every 20 seeds)
_PLAN = (["bed"] * 10) + (["bodies"] * 8) + (["optimised"] * 2)
#: estimated tetrahedra a scene may have (keeps the whole study to about an hour)
_BUDGET = 250_000
_TETS_PER_H3 = 7.0  # gmsh makes about 7 tetrahedra per h^3 of volume


# ----------------------------------------------------------------------------- scenes


def _bed(rng: np.random.Generator) -> dict[str, Any]:
    law = rng.choice(["mono", "bi2", "bi3", "bi5", "lognormal"], p=[0.2, 0.2, 0.2, 0.15, 0.25])
    if law == "mono":
        populations = [{"name": "grains", "radius": 1.0}]
        r_min, r_max = 1.0, 1.0
    elif law.startswith("bi"):
        ratio = float(law[2:])
        populations = [{"name": "large", "radius": 1.0, "number_fraction": 0.3},
                       {"name": "small", "radius": 1.0 / ratio, "number_fraction": 0.7}]
        r_min, r_max = 1.0 / ratio, 1.0
    else:
        sigma = float(rng.uniform(0.1, 0.4))
        r_min, r_max = 0.5, 1.6
        populations = [{"name": "powder", "radius": {"distribution": "lognormal", "mean": 1.0,
                                                     "sigma": round(sigma, 3), "min": r_min,
                                                     "max": r_max}}]
        law = f"lognormal s={sigma:.2f}"
    contacts = rng.choice(["none", "gap", "neck"])
    mesh: dict[str, Any] = {"formats": ["vtu"]}
    if contacts == "gap":
        mesh.update(contacts="gap", gap=float(rng.choice([0.02, 0.05])))
    elif contacts == "neck":
        mesh.update(contacts="neck", neck_radius=float(rng.choice([0.1, 0.2, 0.3])))
    order = 2 if rng.random() < 0.2 else 1
    fraction = float(rng.choice([1.0, 0.5, 1.0 / 3.0, 0.25]))
    diameters = int(rng.integers(4, 13))
    height = float(rng.uniform(1.5, 3.0)) * 2.0 * r_max
    budget = _BUDGET / (4.0 if order == 2 else 1.0)
    coarser = [f for f in (0.25, 1.0 / 3.0, 0.5, 1.0) if f >= fraction]
    while True:  # shrink the box, then coarsen, then lower the bed, until the mesh fits
        edge = diameters * 2.0 * r_max
        if _TETS_PER_H3 * edge * edge * height / (coarser[0] * r_min) ** 3 <= budget:
            break
        if diameters > 4 and (len(coarser) == 1 or rng.random() < 0.7):
            diameters -= 1
        elif len(coarser) > 1:
            coarser.pop(0)
        elif height > 2.2 * r_max:
            height = max(2.2 * r_max, 0.8 * height)
        else:
            break
    fraction = coarser[0]
    mesh.update(size=round(fraction * r_min, 6), order=order)
    edge = diameters * 2.0 * r_max
    scene = {"container": {"size": [edge, edge * float(rng.uniform(0.8, 1.0)), round(height, 3)],
                           "periodic": [True, True, False]},
             "population": populations,
             "packing": {"method": "drop", "seed": int(rng.integers(1, 10**6)),
                         "trials": int(rng.choice([1, 1, 4]))},
             "mesh": mesh}
    label = f"{law}, {diameters} diameters, contacts {contacts}, h = r/{1 / fraction:.3g}, order {order}"
    return {"category": f"bed {law.split()[0]}", "label": label, "scene": scene}


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _body_dims(rng: np.random.Generator, shape: str) -> tuple[int, list[float]]:
    if shape == "sphere":
        return 0, [float(rng.uniform(0.6, 1.0))] * 3
    if shape == "spheroid":
        aspect = float(rng.choice([0.3, 2.0, 4.0, 10.0]))
        b = float(rng.uniform(0.35, 0.6)) if aspect < 5 else 0.3
        return 1, [b * aspect if aspect > 1 else b, b, b] if aspect > 1 else [b, b, b * aspect]
    if shape == "ellipsoid":
        return 1, sorted((float(v) for v in rng.uniform(0.3, 1.2, 3)), reverse=True)
    bottom = float(rng.uniform(0.4, 0.8))
    top = bottom * float(rng.choice([0.02, 0.3, 0.7, 1.0]))  # near-full cones included
    return 2, [bottom, top, float(rng.uniform(0.6, 1.8))]


def _bodies(rng: np.random.Generator) -> dict[str, Any]:
    """A random layout of bodies in a periodic cell, certified by bounding spheres."""
    from rvegen.shapes import body_bounding_radius

    mix = rng.choice(["sphere", "spheroid", "ellipsoid", "cone", "mixture"])
    periodic = [True, True, True] if rng.random() < 0.6 else [True, True, False]
    edge = float(rng.uniform(3.0, 5.0))
    box = np.array([[0.0, 0.0, 0.0], [edge, edge * float(rng.uniform(0.8, 1.2)), edge]])
    size = box[1] - box[0]
    shapes = ["sphere", "spheroid", "ellipsoid", "cone"] if mix == "mixture" else [str(mix)]
    target = int(rng.integers(3, 9))
    kinds, centres, rotations, dims, phases = [], [], [], [], []
    anchors = [box[0] + 0.02 * size * rng.uniform(-1, 1, 3),  # a corner
               np.array([box[0, 0], box[0, 1], 0.0]) + np.array([0, 0, 1]) * rng.uniform(0, size[2]),
               np.array([0.0, 0.0, box[0, 2]]) + rng.uniform(0.2, 0.8, 3) * size * [1, 1, 0]]
    for attempt in range(2000):
        if len(kinds) >= target:
            break
        shape = shapes[int(rng.integers(len(shapes)))]
        kind, d = _body_dims(rng, shape)
        reach = float(body_bounding_radius(np.array([kind]), np.array([d]))[0])
        if attempt < len(anchors) and len(kinds) == attempt:
            centre = anchors[attempt].astype(float)
        else:
            centre = box[0] + rng.uniform(0, 1, 3) * size
        for axis in range(3):
            if not periodic[axis]:  # closed axis: keep the body inside
                centre[axis] = float(np.clip(centre[axis], box[0, axis] + reach,
                                             box[1, axis] - reach))
        if not periodic[2] and box[1, 2] - box[0, 2] < 2 * reach:
            continue
        if 2.04 * reach > float(size.min()):  # it would meet its own periodic image
            continue
        ok = True
        for c, k, dd in zip(centres, kinds, dims):
            other = float(body_bounding_radius(np.array([k]), np.array([dd]))[0])
            delta = centre - c
            delta -= np.where(periodic, size * np.round(delta / size), 0.0)
            if np.linalg.norm(delta) < 1.02 * (reach + other):
                ok = False
                break
        if ok:
            kinds.append(kind)
            centres.append(centre)
            rotations.append(_random_rotation(rng))
            dims.append(d)
            phases.append(shapes.index(shape))
    tangent = bool(rng.random() < 0.3)
    label = f"{mix}, {len(kinds)} bodies, periodic {'xyz' if periodic[2] else 'xy'}"
    return {"category": f"bodies {mix}", "label": label + (", tangent to a face" if tangent else ""),
            "bodies": {"box": box.tolist(), "periodic": periodic, "kind": kinds,
                       "center": [c.tolist() for c in centres],
                       "rotation": [r.tolist() for r in rotations], "dims": dims, "phase": phases,
                       "names": shapes, "tangent": tangent},
            "mesh": {"size": float(rng.choice([0.15, 0.2, 0.25])), "formats": ["vtu"]}}


def _optimised(rng: np.random.Generator) -> dict[str, Any]:
    gap = float(rng.choice([0.0, 0.1]))
    populations = [
        {"name": "cones", "shape": "truncated_cone", "bottom_radius": 1.0,
         "top_radius": float(rng.choice([0.3, 0.8])), "height": 2.0, "count": int(rng.integers(2, 5))},
        {"name": "spheroids", "shape": "ellipsoid", "semi_axes": [float(rng.uniform(1.2, 2.0)), 0.8, 0.8],
         "count": int(rng.integers(2, 5))}]
    scene = {"container": {"shape": "cuboid"}, "population": populations,
             "packing": {"method": "optimize", "starts": 1, "time_limit": 120, "rounds": 30, "gap": gap,
                         "seed": int(rng.integers(1, 10**6))},
             "mesh": {"relative_size": 0.5, "formats": ["vtu"]}}
    return {"category": "optimised " + ("gap" if gap else "no gap"),
            "label": f"{sum(p['count'] for p in populations)} bodies, gap {gap}", "scene": scene}


def scene(seed: int) -> dict[str, Any]:
    """The study's scene number ``seed``: a category by the plan, drawn from the seed."""
    rng = np.random.default_rng([2026, seed])
    kind = _PLAN[seed % len(_PLAN)]
    drawn = {"bed": _bed, "bodies": _bodies, "optimised": _optimised}[kind](rng)
    drawn["seed"] = seed
    return drawn


# ----------------------------------------------------------------------------- running


def _packing_of(drawn: dict[str, Any]):
    from rvegen.packing import Packing

    if "bodies" in drawn:
        b = drawn["bodies"]
        packing = Packing(np.array(b["box"]), np.array(b["periodic"]), np.array(b["kind"]),
                          np.array(b["center"], dtype=float), np.array(b["rotation"]),
                          np.array(b["dims"], dtype=float), np.array(b["phase"]), list(b["names"]))
        if b["tangent"] and packing.n:
            from rvegen.shapes import support

            # the last body just touches the lower x face, 1e-6 of its size inside
            reach = float(support(packing, np.array([-1.0, 0.0, 0.0]))[-1])
            packing.center[-1, 0] = packing.box[0, 0] + reach * (1 + 1e-6)
            if not _bounding_spheres_clear(packing):  # it moved into a neighbour: undo
                packing.center[-1, 0] = b["center"][-1][0]
        return packing, None
    from rvegen.pipeline import pack
    from rvegen.scene import parse_scene

    parsed = parse_scene(drawn["scene"])
    return pack(parsed).packing, parsed


def _bounding_spheres_clear(packing) -> bool:  # noqa: ANN001
    """No two bounding spheres overlap (minimum images): the bodies cannot overlap."""
    from rvegen.shapes import bounding_radius

    reach = bounding_radius(packing)
    size = packing.box[1] - packing.box[0]
    for i in range(packing.n):
        delta = packing.center[i + 1:] - packing.center[i]
        delta -= np.where(packing.periodic, size * np.round(delta / size), 0.0)
        if np.any(np.linalg.norm(delta, axis=1) < reach[i + 1:] + reach[i]):
            return False
    return True


def run_one(seed: int) -> dict[str, Any]:
    """Pack, certify, mesh and certify scene ``seed``; a row of the table."""
    from rvegen.errors import RvegenError
    from rvegen.mesh.mesher import mesh_packing
    from rvegen.mesh.spec import parse_mesh
    from rvegen.pipeline import certify
    from rvegen.verify_mesh import certify_mesh

    drawn = scene(seed)
    row: dict[str, Any] = {"seed": seed, "category": drawn["category"], "label": drawn["label"]}
    started = time.perf_counter()
    try:
        packing, parsed = _packing_of(drawn)
        row["particles"] = int(packing.n)
        if parsed is None:  # drawn bodies: clear by construction, checked again here
            packing_ok = {"ok": _bounding_spheres_clear(packing), "failures": ["bounding spheres"]}
        else:
            packing_ok = certify(packing, parsed)
        if not packing_ok["ok"]:
            row.update(status="bad scene", cause="packing certificate: "
                       + "; ".join(packing_ok["failures"]))
            return row
        spec = parse_mesh((drawn.get("scene") or drawn)["mesh"])
        clock = time.perf_counter()
        result = mesh_packing(packing, spec)
        row["mesh_seconds"] = time.perf_counter() - clock
        report = result.report
        certificate = certify_mesh(result.extracted.volume_mesh(), report["box"], report["periodic"],
                                   report["expected_phase_volumes"], report["volume_tolerance"],
                                   report["phase_names"])
        quality = report["quality"]["minSICN"]
        row.update(elements=report["n_elements"], sicn_min=quality["min"],
                   sicn_median=quality["median"], below_01=quality["below_0.1"],
                   changes=_changes(report.get("effects", {}), report.get("crashes", [])))
        if certificate.ok:
            row["status"] = "ok"
        else:
            row.update(status="certificate", cause="; ".join(certificate.failures))
    except RvegenError as exc:
        row.update(status="failed", cause=str(exc))
    except Exception as exc:  # noqa: BLE001 - the study records every failure
        row.update(status="crashed", cause=f"{type(exc).__name__}: {exc}")
    finally:
        row["seconds"] = time.perf_counter() - started
    return row


def _changes(effects: dict[str, Any], crashes: list[dict[str, Any]] | None = None) -> str:
    """What the mesher changed in the geometry, or retried after a crash, in a few words."""
    words = [f"gmsh crashed in {c['stage']} ({c['algorithm']}), redone with {c['retried_with']}"
             for c in crashes or []]
    for key, label in (("shrunk_for_faces", "shrunk"), ("shrunk_for_contacts", "opened"),
                       ("necks_resized_for_faces", "necks resized"),
                       ("necks_widened", "necks widened"),
                       ("windows_tried", "periodic windows retried")):
        if effects.get(key):
            words.append(f"{len(effects[key])} {label}")
    return ", ".join(words)


def _worker(queue_in, queue_out) -> None:  # noqa: ANN001
    for seed in iter(queue_in.get, None):
        queue_out.put(run_one(seed))


def _commit() -> str:
    """The code's commit (with ``+`` when the tree has changes), for the rows' provenance."""
    here = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, text=True,
                              capture_output=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=here, text=True, capture_output=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+" if dirty else "")


def _provenance(rows: list[dict[str, Any]]) -> list[str]:
    """Which code and which time budget the rows ran with (rows from before these were
    recorded count as 'earlier')."""
    runs: dict[tuple[str, float], int] = {}
    for row in rows:
        key = (row.get("commit", "earlier"), float(row.get("timeout", 300.0)))
        runs[key] = runs.get(key, 0) + 1
    if len(runs) == 1:
        (commit, timeout), = runs
        return [f"All rows ran with commit {commit}, a budget of {timeout:.0f} s per scene.", ""]
    parts = [f"{count} with {'an earlier commit (not recorded)' if commit == 'earlier' else 'commit ' + commit}"
             f" and {timeout:.0f} s per scene"
             for (commit, timeout), count in sorted(runs.items(), key=lambda kv: -kv[1])]
    return ["The rows come from more than one run (`--rerun`): " + "; ".join(parts) + ".", ""]


def run_all(seeds: list[int], timeout: float, save=None) -> list[dict[str, Any]]:  # noqa: ANN001
    """Run the scenes one at a time in a worker process; a scene past ``timeout`` is killed.

    ``save(rows)`` is called after every scene, so a partial run keeps its table."""
    context = mp.get_context("spawn")
    rows: list[dict[str, Any]] = []
    pending = list(seeds)
    stamp = {"timeout": timeout, "commit": _commit()}
    while pending:
        queue_in, queue_out = context.Queue(), context.Queue()
        worker = context.Process(target=_worker, args=(queue_in, queue_out), daemon=True)
        worker.start()
        for seed in pending:
            queue_in.put(seed)
        queue_in.put(None)
        while pending:
            seed = pending[0]
            row = _next_row(queue_out, worker, timeout + 60)
            if row is None:  # past the time limit, or the worker died (a crash in gmsh)
                drawn = scene(seed)
                alive = worker.is_alive()
                rows.append({"seed": seed, "category": drawn["category"], "label": drawn["label"],
                             "status": "timeout" if alive else "crashed",
                             "cause": f"no result within {timeout:.0f} s" if alive
                             else f"worker died (exit {worker.exitcode})", "seconds": timeout,
                             **stamp})
                pending.pop(0)
                _print_row(rows[-1])
                worker.kill()
                worker.join()
                break
            pending.pop(0)
            rows.append({**row, **stamp})
            _print_row(rows[-1])
            if save is not None:
                save(rows)
        else:
            worker.join(timeout=10)
    return rows


def _next_row(queue_out, worker, limit: float) -> dict[str, Any] | None:  # noqa: ANN001
    """The worker's next row, or None past ``limit`` seconds or once the worker is dead
    (checked every second: a worker killed by a crash in gmsh sends nothing more)."""
    import queue

    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        try:
            return queue_out.get(timeout=1.0)
        except queue.Empty:
            if not worker.is_alive():
                try:
                    return queue_out.get(timeout=1.0)  # what it sent before it ended
                except queue.Empty:
                    return None
    return None


def _print_row(row: dict[str, Any]) -> None:
    print(f"{row['seed']:4d} {row['status']:12s} {row.get('seconds', 0):6.1f} s "
          f"{row.get('elements', 0):>9,} SICN {row.get('sicn_min', float('nan')):.3f}  "
          f"{row['label']}  {row.get('cause', '')[:160]}", flush=True)


# ----------------------------------------------------------------------------- the page


def _table(rows: list[dict[str, Any]]) -> list[str]:
    categories = sorted({r["category"] for r in rows})
    lines = ["| category | scenes | meshed and certified | median s | median elements "
             "| min SICN (worst / median) | median SICN |", "|---|---|---|---|---|---|---|"]
    for category in categories + ["all"]:
        group = [r for r in rows if category in ("all", r["category"])]
        ok = [r for r in group if r["status"] == "ok"]
        meshed = [r for r in group if "elements" in r]

        def med(key, subset=meshed):  # noqa: ANN001, ANN202
            values = [r[key] for r in subset if key in r]
            return float(np.median(values)) if values else float("nan")

        worst = min((r["sicn_min"] for r in meshed), default=float("nan"))
        name = f"**{category}**" if category == "all" else category
        # (never rounded up to 100: 299 of 300 is 99.7 %)
        share = "100" if len(ok) == len(group) else f"{min(100 * len(ok) / max(1, len(group)), 99.9):.1f}"
        lines.append(f"| {name} | {len(group)} | {len(ok)} ({share} %) "
                     f"| {med('seconds', group):.1f} | {med('elements'):,.0f} | {worst:.3f} / "
                     f"{med('sicn_min'):.3f} | {med('sicn_median'):.3f} |")
    return lines


def _contacts_table(rows: list[dict[str, Any]]) -> list[str]:
    lines = ["| beds with contacts | scenes | certified | min SICN (worst) | elements below SICN 0.1 |",
             "|---|---|---|---|---|"]
    for contacts in ("none", "gap", "neck"):
        group = [r for r in rows if r["category"].startswith("bed") and f"contacts {contacts}" in r["label"]]
        meshed = [r for r in group if "elements" in r]
        lines.append(f"| {contacts} | {len(group)} | {sum(r['status'] == 'ok' for r in group)} | "
                     f"{min((r['sicn_min'] for r in meshed), default=float('nan')):.3f} | "
                     f"{sum(r.get('below_01', 0) for r in meshed):,} |")
    return lines


def write_page(rows: list[dict[str, Any]], before: list[dict[str, Any]] | None) -> None:
    failures = [r for r in rows if r["status"] != "ok"]
    lines = ["# Robustness: every scene meshes", "",
             f"Generated by `python pipelines/robustness.py` on {len(rows)} seeded scenes "
             "(numbers in `docs/data/robustness.json`). Machine: "
             f"{machine()}.", "",
             "Each scene is drawn from its seed alone (`pipelines/robustness.py`, function `scene`), "
             "packed, certified as a packing, meshed, and the mesh certified independently "
             "(positive volumes, box volume, conformity, periodic node matching, phase volumes). "
             "`python pipelines/robustness.py --only SEED` reruns one.", "",
             "## Now", "", f"{len(rows)} scenes ran (seeds {_ranges(rows)}).", "",
             *_provenance(rows),
             *_table(rows), "", *_contacts_table(rows), "",
             "A *bad scene* is one whose packing fails its own certificate before meshing: "
             "the study drew it, and the fault is the generator's, not the mesher's.", "",
             "## The causes, and what fixed each", "",
             "- **A face and its periodic image cut separately.** A body crossing a periodic "
             "plane and its translated copy were each cut by the box; OpenCASCADE computed the "
             "two cut curves independently, and for ellipsoids (B-splines) the faces differed "
             "by up to 10 % in area, so they could not be paired. Now a body is fragmented once "
             "with the periodic cells it reaches and each piece moved into the box: the two "
             "faces are one face, moved (`rvegen/mesh/geometry.py`, `_periodic_pieces`).",
             "- **Face surfaces missed.** Surfaces on the box faces were found by bounding box; "
             "OpenCASCADE pads those by the tolerance of their edges (5e-6 and more where an "
             "ellipsoid meets a face), so such faces got no periodic constraint and the "
             "certificate found nodes without partner. Now: planar, the face's normal, centre "
             "of mass in the plane; partners by centre of mass and area.",
             "- **A cut through a sphere's pole.** A box plane 0.002 r from a sphere's pole "
             "axis made gmsh's surface mesher fail on that piece, split its edges and retry, "
             "which changed one periodic curve and not its partner (\"curve N has 11 vertices, "
             "whereas correspondant M has 5\"). Each sphere's poles now point away from every "
             "plane and contact that cuts it (`rvegen/mesh/poles.py`).",
             "- **Curves closer than the element size.** Where a neck rim runs close to a face "
             "circle, the straight 1-D meshes cross in the surface's parameter plane and gmsh "
             "refines one of a periodic pair. The pair is given the larger node count on both "
             "sides and the surfaces meshed again (`_generate_surfaces`).",
             "- **Cylinders.** A truncated cone with equal radii was refused by OpenCASCADE's "
             "cone; it is built as a cylinder.",
             "- **Neck beds of a million elements.** Curvature sizing pulled the size down to "
             "`min_size_ratio` on every neck rim and spread it from the boundary; spheres at "
             "h <= r do not need it, so it is off on neck beds (4 x fewer elements on a "
             "19-sphere neck bed, the same smallest SICN).",
             "- **Order 2 inverted at periodic faces.** Putting periodic copies back on their "
             "masters re-curved edges just straightened to keep elements valid; a straightened "
             "copy now takes its master along. The certificate also checks det J at corners "
             "and edge midpoints, where it had passed an element gmsh called inverted.",
             "- **Order 2 folded by wrong periodic pairs.** On coarse meshes (h = r) gmsh pairs "
             "some high-order nodes of periodic faces with the wrong masters; putting them on "
             "those masters folded elements (seed 124: 1,866 inverted, 174 unmatched faces, "
             "unmatched periodic nodes). A correction longer than a quarter of an element is "
             "now left alone, and the straightening runs to 16 passes (seed 124: 1 inverted "
             "element left). The order-2 volume bound also counts what straightened edges "
             "moved (`straightened_volume_bound` in mesh.json).",
             "- **A face curve matched to the wrong partner** (\"Can't find periodic counterpart "
             "of mesh edge\", bimodal 5:1 beds): gmsh's own curve matching, which the API "
             "cannot override. The mesher retries with the next best periodic window "
             "(`windows_tried` in mesh.json).",
             "- **Neck beds that never finished: quadratic geometry.** Every timeout was a neck "
             "bed, most of them bimodal 5:1 (900 spheres, 2,500 necks). Three costs grew "
             "faster than the bed: each neck was cut with a cylinder as wide as the sphere, so "
             "on a large sphere among small ones every tool crossed every other (47 necks: "
             "50 s for one sphere); gmsh's cost per boolean grows with the entities already in "
             "the model (the ninth hundred spheres cost 6 x the first); and removing the "
             "fragment's inputs scans, per entity, every entity of the dimension above. Now a "
             "cut tool is just wider than its cap (0.26 s), particles are built 100 at a time "
             "in a scratch model and read back as BREP, the fragment keeps its inputs and "
             "only the volumes kept are written as BREP into a fresh model, and with a "
             "contact effect (bodies touch only on coincident faces) the fragment runs in "
             "OpenCASCADE's gluing mode (`rvegen/mesh/geometry.py`). Seed 40: the geometry "
             "took 880 s, now 100 s.",
             "- **Neck beds of many elements: sizes spread from the rims.** Sizes extended "
             "from the curves across the surfaces let the small rim circles set the size of "
             "every sphere face they bound; on neck beds they now extend into the volumes "
             "only (60 spheres at h = r/2: 382,000 elements, now 64,000).",
             "- **Order 2 inverted by gmsh's elastic optimiser.** `HighOrderElastic` moves "
             "corner nodes as well as edge nodes (1,015 on seed 83) and left corner "
             "tetrahedra inverted (8 bimodal and lognormal beds; seed 83: 2 inverted, min "
             "SICN -0.09). The corner nodes are now put back where the straight-sided mesh "
             "had them; edges that still invert an element are straightened as before. "
             "(Leaving the elastic step out also certified, but a 19-sphere gap bed's "
             "inclusion volume error doubled, 0.6 % to 1.2 %.)",
             "- **A sphere just above the floor in a neck bed.** One sphere 0.012 above the "
             "floor (seed 220) moved the floor down; the 44 spheres resting on it then lost "
             "their floor discs, were shrunk off it and their necks parted, leaving films "
             "of matrix (\"segment and facet intersect\", \"HXT 3D mesh failed\"). The "
             "floor is now pinned by the spheres it cuts, and a sphere within the face "
             "tolerance of it takes the radius it would have grown to had it rested there "
             "(`settled_on_floor` in mesh.json), with its necks found again. Necks of a "
             "sphere shrunk off a face are refitted to the radical plane of the new radii.",
             "- **Neck rims moved only on paper.** A neck whose rim was tangent to a face had "
             "its recorded radius changed (by up to 20 %), but the CAD cuts each sphere at "
             "the neck's plane, so the rim stayed where it was. The radius now changes "
             "through the two spheres' (0.2 % of r for a 20 % change), with the plane kept, "
             "and their other necks are found again.",
             "- **A periodic curve split pass after pass.** The equaliser gave a curve pair the "
             "larger count, gmsh split it again, one node per pass (seed 29: 2 to 12 "
             "vertices, then out of passes); a pair split again now gets twice the count, up "
             "to one node per smallest element size (unbounded, seed 141 made a curve mesh "
             "so fine that gmsh's optimiser did not return in 300 s).",
             "- **A surface without elements.** Frontal-Delaunay can give up on a surface with "
             "only a warning (a rotated ellipsoid's BSpline, seed 117), and the volume mesher "
             "then fails (\"HXT 3D mesh failed\"). Such a surface is meshed again with "
             "MeshAdapt, then Delaunay (`surfaces_remeshed` in the timings).",
             "- **Near contacts inside OpenCASCADE's tolerance.** An optimised packing without "
             "a gap holds touching bodies 1e-7 of their size apart, its feasibility margin; "
             "the fragment joined such faces and cut them into pieces both bodies claimed "
             "(\"Found two overlapping facets\", seed 298). Each pair between 1e-9 (a point "
             "contact, which fragments cleanly) and 1e-5 of its size is opened to 1e-5 by "
             "shrinking one body by that fraction (`shrunk_for_contacts`, 'opened' below).",
             "- **An optimised scene that depended on the machine.** The optimiser's time "
             "limit counted numba's compilation: on a cold cache the first start spent its "
             "whole share compiling, so seed 219 packed differently on a fresh machine. The "
             "clock now starts after compiling, and the study bounds each start by "
             "`packing.rounds` (30) under a generous time limit (120 s), which gives the same "
             "packing everywhere.",
             "- **Large beds slowed by costs that grew with the model.** gmsh's "
             "`addElementsByType` rebuilds the model's node cache on every call, so replacing "
             "the triangles of each flipped sphere surface (and each improved volume) cost the "
             "surfaces times the nodes (a 9,961-sphere gap bed: 705 s of 1,131 s; 2,764 "
             "spheres: 56 s). Many entities are now replaced by one partial MSH file that "
             "`gmsh.merge` reads, and the caches rebuilt once (4.2 s at 2,764; "
             "`rvegen/mesh/replace.py`). And a body made at the origin and translated into "
             "place is a located shape, which OpenCASCADE's booleans handle 10 x slower "
             "(200 spheres and a box: 1.06 s against 0.11 s); spheres are made at their "
             "centres and turned about them.",
             "- **A seam grazing a neck rim.** A sphere's seam (the meridian of its "
             "parametrisation) was turned to keep its equator point off the cutting planes, "
             "but the meridian could still pass 0.0002 r from tangent to a neck rim; gmsh's 1-D "
             "mesh crowded there (segments of 0.004) and left flat elements about it (seeds 9, "
             "42, 164, 220: SICN 0.02-0.075 at one rim each). On a sphere with necks the seam now "
             "turns (of 32) to where every cut circle it meets it meets at an angle (`rvegen/mesh/poles.py`): "
             "0.105-0.106 there, 2-7 % fewer elements.",
             "- **A small sphere's centre node under a cut.** The node put at the centre of a "
             "sphere smaller than two elements sat 0.004 r under the top face where that cut "
             "the sphere near its equator (seeds 23, 206, 220: SICN 0.028-0.052). It is now the "
             "piece's centre of mass, kept only 0.3 r or more from its cuts.",
             "- **Flat elements on box faces.** HXT leaves now and then an element whose four "
             "nodes lie in one box face (volume 1e-15, passed as positive by the certificate; "
             "seed 9 after the seam fix, and rows at 1e-14 among the earlier runs). It is removed "
             "and the face's quadrilateral, and its periodic image's, take the other diagonal "
             "(`rvegen/mesh/faceflat.py`); the certificate now counts an element flat to "
             "rounding (volume at most 1e-12 of its longest edge cubed) as flat.",
             "- **Necks of any radius down to zero.** Spheres grown by sqrt(1 + f^2) overlap "
             "where they were closer than about f^2 r / 2, and a pair just inside that distance "
             "shares a neck as narrow as 0.006 r, a matrix wedge of 0.7 degrees that no element "
             "fills well (seed 227: SICN 0.067). The smaller sphere grows (radius factors at "
             "most 1.0021) until the neck is min(f / 2, 0.05) of the smaller radius "
             "(`necks_widened`).",
             "- **A crash inside gmsh's HXT** (seed 148, a bimodal 3:1 neck bed at h = r). "
             "gmsh's 3-D mesher aborted the process (\"double free or corruption\", exit -6), "
             "so no exception reached rvegen. Undoing any one of the seam rule, the neck "
             "widening or the centre nodes alone avoided it: it is HXT's, set off by this one "
             "surface mesh. The meshing stages now run in a forked child; when it dies, the "
             "stage that crashed is run again with its other algorithm (here Delaunay), and "
             "mesh.json lists the crash (`crashes`; docs/meshing.md). Seeds 185 and 264 (bi5 "
             "beds, contacts none) crashed HXT too, and are redone the same way.",
             "- **Elements the improvement cannot lift.** What is left below the floor is held "
             "by the surface mesh (seed 227: two nodes 0.002 apart where a sphere's circle on "
             "the top face crosses a periodic box edge). The places get gmsh Ball fields and "
             "the model is meshed again, up to two rounds, the best mesh kept "
             "(`rvegen/mesh/refine.py`, `refinement` in mesh.json): on 17 beds that missed "
             "SICN 0.1, 94 elements below it became 5.",
             "- **A cone's plane arc split on one side only** (seed 293, 8 cones periodic in x, "
             "y and z: \"Different number of points (20 vs 19) for periodic correspondence\" "
             "in every window). A retried window turns each cut cone about its axis, its seam "
             "across the nearest plane (`cones_turned`).", ""]
    if failures:
        lines += ["### Failures", "", "| seed | scene | status | cause |", "|---|---|---|---|"]
        lines += [f"| {r['seed']} | {r['label']} | {r['status']} | {r.get('cause', '')[:300]} |"
                  for r in failures]
        lines.append("")
    changed = [r for r in rows if r.get("changes")]
    if changed:
        lines += ["### Geometry the mesher changed, and stages it redid", "",
                  f"{len(changed)} scenes; each change is listed in the scene's `mesh.json` "
                  "(`effects`).", "", "| seed | scene | changes |", "|---|---|---|"]
        lines += [f"| {r['seed']} | {r['label']} | {r['changes']} |" for r in changed[:40]]
        lines.append("")
    if before:
        seeds = {r["seed"] for r in before}
        same = [r for r in rows if r["seed"] in seeds]
        lines += [f"## Before and after on the same {len(before)} scenes",
                  "", f"rvegen 0.3 on seeds {min(seeds)}-{max(seeds)} (those that finished):", "",
                  *_table(before), "", "Now, the same seeds:", "", *_table(same), "",
                  "Causes of failure in 0.3:", ""]
        causes: dict[str, int] = {}
        for r in before:
            if r["status"] != "ok":
                key = _cause_class(r.get("cause", r["status"]))
                causes[key] = causes.get(key, 0) + 1
        lines += [f"- {count} × {cause}" for cause, count in sorted(causes.items(), key=lambda kv: -kv[1])]
        lines.append("")
    (DOCS / "robustness.md").write_text("\n".join(lines) + "\n")


def _ranges(rows: list[dict[str, Any]]) -> str:
    """The seeds of the rows as ranges: 0-41, 150-190."""
    seeds = sorted(r["seed"] for r in rows)
    spans: list[list[int]] = []
    for seed in seeds:
        if spans and seed == spans[-1][1] + 1:
            spans[-1][1] = seed
        else:
            spans.append([seed, seed])
    return ", ".join(f"{a}-{b}" if a != b else str(a) for a, b in spans)


def _cause_class(cause: str) -> str:
    for key in ("nodes without partner", "has 4 vertices", "vertices, whereas", "HXT 3D mesh failed",
                "periodic partners", "phase_volumes", "conformity", "positive_volumes",
                "no result within", "worker died"):
        if key in cause:
            return {"has 4 vertices": "vertices, whereas"}.get(key, key)
    return cause[:120]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=300)
    parser.add_argument("--first", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=300.0)
    parser.add_argument("--only", type=int, nargs="*")
    parser.add_argument("--part", default="0/1", metavar="K/N",
                        help="run only the seeds equal to K modulo N (one of N processes; "
                             "give each its own --json and --merge them)")
    parser.add_argument("--json", type=Path, default=DATA / "robustness.json",
                        help="where the rows go (a part of a study split over processes)")
    parser.add_argument("--merge", type=Path, nargs="*",
                        help="add the rows of these files to --json and write the page")
    parser.add_argument("--save-as-before", action="store_true",
                        help="store this run as the 'before' table")
    parser.add_argument("--rerun", nargs="*", metavar="STATUS",
                        help="run again the scenes of --json with these statuses (for example "
                             "certificate failed) or seeds, and replace their rows")
    parser.add_argument("--rerun-category", metavar="PREFIX",
                        help="run again the scenes of --json whose category starts with PREFIX "
                             "(for example optimised, after a change to how they are drawn)")
    parser.add_argument("--rerun-label", metavar="TEXT",
                        help="run again the scenes of --json whose label holds TEXT (for example "
                             "'contacts gap')")
    args = parser.parse_args(argv)
    if args.only:
        for seed in args.only:
            _print_row(run_one(seed))
        return
    k, n = (int(v) for v in args.part.split("/"))
    seeds = [s for s in range(args.first, args.first + args.scenes) if s % n == k]
    path = args.json
    stored = json.loads(path.read_text()) if path.is_file() else {}
    if args.rerun or args.rerun_category or args.rerun_label:
        wanted = set(args.rerun or ())
        again = [r["seed"] for r in stored.get("rows", [])
                 if r["status"] in wanted or str(r["seed"]) in wanted
                 or (args.rerun_category and r["category"].startswith(args.rerun_category))
                 or (args.rerun_label and args.rerun_label in r["label"])]
        again = [seed for seed in again if seed % n == k]
        old_rows = list(stored["rows"])

        def keep(rows: list[dict[str, Any]]) -> None:  # after every scene: a cut run keeps them
            fresh = {r["seed"]: r for r in rows}
            stored["rows"] = [fresh.get(r["seed"], r) for r in old_rows]
            path.write_text(json.dumps(stored, indent=1))

        keep(run_all(again, args.timeout, keep))
        write_page(stored["rows"], stored.get("before"))
        return
    if args.merge:
        seen = {r["seed"] for r in stored.get("rows", [])}
        for part in args.merge:
            stored["rows"] = stored.get("rows", []) + [
                r for r in json.loads(part.read_text()).get("rows", []) if r["seed"] not in seen]
        stored["rows"].sort(key=lambda r: r["seed"])
        path.write_text(json.dumps(stored, indent=1))
        write_page(stored["rows"], stored.get("before"))
        return
    key = "before" if args.save_as_before else "rows"

    def save(rows: list[dict[str, Any]]) -> None:
        stored[key] = rows
        path.write_text(json.dumps(stored, indent=1))
        if "rows" in stored:
            write_page(stored["rows"], stored.get("before"))

    save(run_all(seeds, args.timeout, save))


if __name__ == "__main__":
    main()
