"""Bad inputs and faults, tried as a user would: what the command line makes of each.

Every case runs ``rvegen`` in a fresh process against a fresh folder and
records its exit status, whether a Python traceback reached the user, and
whether the output folder afterwards holds one complete run (its ``run.json``
lists exactly the files present, with their checksums). The table is written to
``docs/faults.md``; ``--json`` keeps the rows (``--before`` stores them as the
"before" column).

    python pipelines/faults.py                 # every case, about two minutes
    python pipelines/faults.py --only lock     # the cases whose name holds 'lock'
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
PAGE = ROOT / "docs" / "faults.md"
DATA = ROOT / "docs" / "data" / "faults.json"

SMALL_BED = """[container]
size = [8.0, 8.0, 6.0]
periodic = [true, true, false]
[[population]]
name = "powder"
shape = "sphere"
radius = 1.0
[packing]
method = "drop"
seed = {seed}
"""

MESHED_BED = SMALL_BED + """[mesh]
relative_size = 0.7
formats = {formats}
"""

OPTIMISED = """[container]
shape = "cuboid"
[[population]]
name = "spheroids"
shape = "ellipsoid"
semi_axes = [2.0, 1.0, 1.0]
count = {count}
[packing]
method = "optimize"
starts = {starts}
time_limit = {limit}
seed = 1
"""


@dataclass
class Case:
    """One fault: how to set it up, what to run, what a user should see."""

    name: str
    category: str
    argv: Callable[[Path], list[str]]
    expect: tuple[int, ...]
    setup: Callable[[Path], None] = lambda d: None
    after: Callable[[Path], str | None] = lambda d: None
    signal_after: float | None = None
    signal_number: int = signal.SIGINT
    timeout: float = 240.0
    folder: str = "out"
    concurrent: bool = False
    folder_check: bool = True
    untouched: bool = False
    preexec: Callable[[], None] | None = None
    notes: str = ""
    rows: dict = field(default_factory=dict)


def rvegen(*args: str) -> list[str]:
    return [sys.executable, "-m", "rvegen", *args]


def write(path: Path, text: str | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def one_run(folder: Path) -> str | None:
    """None when ``folder`` holds one complete run (or nothing); else what is wrong."""
    if not folder.exists():
        return None
    present = sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                     if p.is_file() and not p.name.startswith(".") and p.name != "run.json"
                     and not any(part.startswith(".") for part in p.relative_to(folder).parts))
    hidden = sorted(p.name for p in folder.iterdir() if p.name.startswith(".")
                    and p.name != ".rvegen.lock")
    if hidden:
        return f"staging left: {hidden}"
    manifest = folder / "run.json"
    if not manifest.is_file():
        return None if not present else f"no run.json beside {present[:4]}"
    try:
        document = json.loads(manifest.read_text())
    except ValueError:
        return "run.json unreadable"
    if document.get("state") != "complete":
        return f"run.json state {document.get('state')!r}"
    listed = document.get("files", {})
    extra = sorted(set(present) - set(listed))
    missing = sorted(set(listed) - set(present))
    if extra or missing:
        return f"not one run: extra {extra[:4]}, missing {missing[:4]}"
    for name, entry in listed.items():
        if sha(folder / name) != entry["sha256"]:
            return f"{name} differs from its checksum"
    return None


def files_of(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()} if folder.exists() else set()


def prepared_bed(folder: Path, formats: str = '["vtu", "msh"]', seed: int = 1,
                 report: bool = True) -> None:
    """A complete meshed and reported run in ``folder`` (the 'earlier run')."""
    scene = write(folder.parent / f"earlier-{seed}.toml", MESHED_BED.format(seed=seed, formats=formats)
                  + ("[report]\n" if report else ""))
    subprocess.run(rvegen("run", str(scene), "--out", str(folder), "--quiet"), check=True,
                   capture_output=True)


def packing_file(folder: Path, **change: object) -> Path:
    """A valid small packing.npz with some keys replaced."""
    arrays: dict[str, object] = {
        "box": np.array([[0, 0, 0], [4.0, 4.0, 4.0]]), "periodic": np.array([True, True, False]),
        "kind": np.zeros(2, int), "center": np.array([[1.0, 1, 1], [3.0, 3, 1]]),
        "rotation": np.repeat(np.eye(3)[None], 2, 0), "dims": np.ones((2, 3)),
        "phase": np.zeros(2, int), "population_names": np.array(json.dumps(["powder"]))}
    for key, value in change.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    path = folder.parent / "input" / "packing.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path


def _cases() -> list[Case]:
    cases: list[Case] = []
    add = cases.append
    bed = lambda d, seed=2, formats='["vtu"]', extra="": write(  # noqa: E731
        d.parent / f"scene-{seed}.toml", MESHED_BED.format(seed=seed, formats=formats) + extra)

    # runs that mix in one folder
    add(Case("rerun without mesh removes the old mesh", "mixing",
             lambda d: rvegen("run", str(write(d.parent / "pack.toml", SMALL_BED.format(seed=5))),
                              "--out", str(d), "--quiet"), (0,), setup=prepared_bed,
             after=lambda d: "old mesh.vtu left" if (d / "mesh.vtu").exists() else None))
    add(Case("rerun with fewer formats", "mixing",
             lambda d: rvegen("run", str(bed(d, 3)), "--out", str(d), "--quiet"), (0,),
             setup=lambda d: prepared_bed(d, '["vtu", "msh", "inp"]'),
             after=lambda d: "old mesh.inp left" if (d / "mesh.inp").exists() else None))
    add(Case("a rerun whose mesh fails its certificate", "mixing",
             lambda d: rvegen("run", str(bed(d, 4, '["vtu"]', "")), "--out", str(d), "--quiet",
                              "--set", "mesh.order=2", "--set", "mesh.relative_size=1.0",
                              "--set", "mesh.contacts='neck'", "--set", "mesh.neck_radius=0.6"),
             (0, 1), setup=prepared_bed, timeout=120,
             after=lambda d: _no_old_mesh(d),
             notes="whatever the mesh stage makes of it, no file of the earlier run stays"))
    add(Case("a rerun refused by the element limit", "mixing",
             lambda d: rvegen("run", str(bed(d, 4, '["vtu"]', "")), "--out", str(d), "--quiet",
                              "--set", "mesh.relative_size=0.001"), (2,), setup=prepared_bed,
             untouched=True,
             notes="refused before any work: the earlier run stays whole"))
    add(Case("check of a stale mesh", "mixing",
             lambda d: rvegen("check", str(d / "mesh.vtu")), (1, 2),
             setup=lambda d: (prepared_bed(d), shutil.copy(d / "mesh.vtu", d.parent / "keep.vtu"),
                              subprocess.run(rvegen("run", str(write(d.parent / "p.toml",
                                             SMALL_BED.format(seed=9))), "--out", str(d), "--quiet"),
                                             check=True),
                              shutil.copy(d.parent / "keep.vtu", d / "mesh.vtu")),
             after=lambda d: None, untouched=True))
    add(Case("report of a folder with a foreign mesh.json", "mixing",
             lambda d: rvegen("report", str(d), "--quiet"), (2,),
             setup=lambda d: (prepared_bed(d, seed=1), prepared_bed(d.parent / "other", seed=6),
                              shutil.copy(d.parent / "other" / "mesh.json", d / "mesh.json")),
             untouched=True))
    add(Case("two runs into one folder at once", "mixing",
             lambda d: rvegen("run", str(bed(d, 7)), "--out", str(d), "--quiet"), (0, 2),
             concurrent=True))
    add(Case("SIGTERM during an optimisation", "signals",
             lambda d: rvegen("run", str(write(d.parent / "opt.toml", OPTIMISED.format(
                 count=12, starts=50, limit=60))), "--out", str(d), "--quiet"),
             (143,), signal_after=25.0, signal_number=signal.SIGTERM,
             after=lambda d: _best_with_metrics(d)))
    add(Case("Ctrl-C during an optimisation", "signals",
             lambda d: rvegen("run", str(write(d.parent / "opt.toml", OPTIMISED.format(
                 count=12, starts=50, limit=60))), "--out", str(d), "--quiet"),
             (130,), signal_after=25.0, after=lambda d: _best_with_metrics(d)))
    big_mesh = MESHED_BED.replace("relative_size = 0.7", "relative_size = 0.12")
    add(Case("Ctrl-C during meshing", "signals",
             lambda d: rvegen("run", str(write(d.parent / "big.toml", big_mesh.format(
                 seed=1, formats='["vtu"]'))), "--out", str(d), "--quiet"),
             (130,), signal_after=14.0, timeout=60,
             after=lambda d: None if (d / "packing.npz").exists() else "packing lost"))
    add(Case("SIGTERM during meshing", "signals",
             lambda d: rvegen("run", str(write(d.parent / "big.toml", big_mesh.format(
                 seed=1, formats='["vtu"]'))), "--out", str(d), "--quiet"),
             (143,), signal_after=14.0, signal_number=signal.SIGTERM, timeout=60))
    add(Case("Ctrl-C during a deposition", "signals",
             lambda d: rvegen("run", str(write(d.parent / "dep.toml", SMALL_BED.format(seed=1)
                              .replace("[8.0, 8.0, 6.0]", "[200.0, 200.0, 60.0]"))),
                              "--out", str(d), "--quiet"), (130,), signal_after=12.0, timeout=90))

    # limits
    add(Case("limit: count = 1000000000", "limits",
             lambda d: rvegen("pack", str(write(d.parent / "many.toml", OPTIMISED.format(
                 count=1000000000, starts=1, limit=10))), "--out", str(d), "--quiet"), (2,),
             timeout=60))
    limits = [("3000 x 3000 x 1 box of radius 0.1", "container.size=[3000.0, 3000.0, 1.0]"),
              ("trials = 100000000", "packing.trials=100000000"),
              ("a box 1e5 wide", "container.size=[100000.0, 100000.0, 5.0]")]
    for name, override in limits:
        extra = ["--set", "population.0.radius=0.1"] if "radius 0.1" in name else []
        add(Case(f"limit: {name}", "limits",
                 lambda d, o=override, e=extra: rvegen(
                     "pack", str(write(d.parent / "s.toml", SMALL_BED.format(seed=1))),
                     "--out", str(d), "--quiet", "--set", o, *e), (2,), timeout=60))
    add(Case("limit: mesh.size = 0.002 with radius 1", "limits",
             lambda d: rvegen("mesh", str(d.parent / "input" / "packing.npz"), "--out", str(d),
                              "--quiet", "--set", "mesh.size=0.002"), (2,),
             setup=lambda d: packing_file(d), timeout=60))

    # ordinary mistakes
    add(Case("scene not UTF-8", "bad input",
             lambda d: rvegen("run", str(write(d.parent / "latin.toml",
                                               "# caf\xe9\n".encode("latin-1")
                                               + SMALL_BED.format(seed=1).encode())),
                              "--out", str(d)), (2,)))
    add(Case("--out names a regular file", "bad input",
             lambda d: rvegen("run", str(bed(d, 1)), "--out", str(write(d.parent / "afile", "x"))),
             (2,), timeout=30))
    add(Case("a full disk while meshing", "environment",
             lambda d: rvegen("run", str(bed(d, 1)), "--out", str(d), "--quiet"), (1,),
             preexec=_small_files,
             notes="files may not grow past 64 kB (RLIMIT_FSIZE): the mesh cannot be written"))
    bad_packings = {"string center": {"center": np.array([["a", "b", "c"]] * 2)},
                    "object array": {"dims": np.array([object()] * 2, dtype=object)},
                    "population_names not JSON": {"population_names": np.array("[powder")},
                    "empty packing": {"center": np.zeros((0, 3)), "kind": np.zeros(0, int),
                                      "rotation": np.zeros((0, 3, 3)), "dims": np.zeros((0, 3)),
                                      "phase": np.zeros(0, int)},
                    "box corners swapped": {"box": np.array([[4.0, 4, 4], [0.0, 0, 0]])},
                    "overlapping spheres": {"center": np.array([[1.0, 1, 1], [1.5, 1, 1]])},
                    "sphere outside the box": {"center": np.array([[1.0, 1, 1], [9.0, 9, 9]])},
                    "periodic as floats": {"periodic": np.array([1.0, 1.0, 0.0])},
                    "phase with no name": {"phase": np.array([0, 1])}}
    for name, change in bad_packings.items():
        add(Case(f"mesh a packing: {name}", "bad input",
                 lambda d, c=change: rvegen("mesh", str(d.parent / "input" / "packing.npz"),
                                            "--out", str(d), "--quiet"), (2,),
                 setup=lambda d, c=change: packing_file(d, **c), timeout=60))
    add(Case("check a packing: string center", "bad input",
             lambda d: rvegen("check", str(d.parent / "input" / "packing.npz")), (2,),
             setup=lambda d: packing_file(d, center=np.array([["a", "b", "c"]] * 2))))
    add(Case("report: corrupt metrics.json", "bad input",
             lambda d: rvegen("report", str(d), "--quiet"), (2,),
             setup=lambda d: (prepared_bed(d), write(d / "metrics.json", "{ not json")),
             after=lambda d: None, untouched=True))
    add(Case("report: corrupt mesh.json", "bad input",
             lambda d: rvegen("report", str(d), "--quiet"), (2,),
             setup=lambda d: (prepared_bed(d), write(d / "mesh.json", '{"n_elements": ')), untouched=True))
    add(Case("check a random mesh.vtu", "bad input",
             lambda d: rvegen("check", str(d / "mesh.vtu")), (2,),
             setup=lambda d: (d.mkdir(parents=True), write(d / "mesh.vtu", os.urandom(4000))),
             folder_check=False))
    add(Case("check a truncated mesh.vtu", "bad input",
             lambda d: rvegen("check", str(d / "mesh.vtu")), (2,),
             setup=lambda d: (prepared_bed(d, report=False),
                              write(d / "mesh.vtu", (d / "mesh.vtu").read_bytes()[:3000])), untouched=True))
    add(Case("stepped rolling with step_angle 0.5", "bad input",
             lambda d: rvegen("run", str(write(d.parent / "s.toml", SMALL_BED.format(seed=1))),
                              "--out", str(d), "--set", "packing.rolling='step'",
                              "--set", "packing.step_angle=0.5"), (2,)))
    add(Case("full cone (top_radius = 0)", "bad input",
             lambda d: rvegen("run", str(write(d.parent / "cone.toml", OPTIMISED.format(
                 count=3, starts=1, limit=10).replace(
                 'shape = "ellipsoid"\nsemi_axes = [2.0, 1.0, 1.0]',
                 'shape = "truncated_cone"\nbottom_radius = 1.0\ntop_radius = 0.0\nheight = 2.0')
                 + "[mesh]\nrelative_size = 0.7\nformats = [\"vtu\"]\n[report]\n")),
                 "--out", str(d), "--quiet"), (0, 2), timeout=120,
             after=lambda d: _check_again(d)))
    return cases


def _no_old_mesh(folder: Path) -> str | None:
    manifest = json.loads((folder / "run.json").read_text()) if (folder / "run.json").exists() else {}
    if manifest.get("replaced_run") is None:
        return "the earlier run was not replaced"
    return None


def _check_again(folder: Path) -> str | None:
    if not (folder / "packing.npz").exists():
        return None  # refused by the scene
    out = subprocess.run(rvegen("check", str(folder / "packing.npz")), capture_output=True, text=True)
    return None if out.returncode == 0 else f"check says {out.returncode}: {out.stdout[-200:]}"


def _best_with_metrics(folder: Path) -> str | None:
    """The packing and metrics.json beside it describe the same layout."""
    if not (folder / "packing.npz").exists():
        return "no packing kept"
    if not (folder / "metrics.json").exists():
        return "packing without metrics.json"
    with np.load(folder / "packing.npz") as data:
        n = data["center"].shape[0]
        volume = float(np.prod(np.diff(data["box"], axis=0)))
    metrics = json.loads((folder / "metrics.json").read_text())
    if metrics.get("n_particles") != n or abs(metrics.get("box_volume", -1) - volume) > 1e-9 * volume:
        return "metrics.json describes another packing"
    return None


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.stat().st_size)
            for p in folder.rglob("*") if p.is_file() and p.name != ".rvegen.lock"}


def _small_files() -> None:
    """In the child: files may not grow past 64 kB (a full disk, as far as rvegen can tell)."""
    import resource

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, 64_000))


def run_case(case: Case, root: Path) -> dict:
    folder = root / case.folder
    try:
        case.setup(folder)
    except Exception as exc:  # noqa: BLE001 - a setup fault is reported, not raised
        return {"case": case.name, "category": case.category, "exit": None,
                "verdict": f"setup failed: {exc}"}
    argv = case.argv(folder)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    snapshot = _snapshot(folder)
    started = time.perf_counter()
    procs = [subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                              preexec_fn=case.preexec)]
    if case.concurrent:
        time.sleep(0.3)
        procs.append(subprocess.Popen(case.argv(folder)[:-1] + ["--set", "packing.seed=8", "--quiet"],
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env))
    if case.signal_after is not None:
        try:
            procs[0].wait(case.signal_after)
        except subprocess.TimeoutExpired:
            procs[0].send_signal(case.signal_number)
    codes, errors = [], []
    for proc in procs:
        try:
            _, err = proc.communicate(timeout=case.timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
            codes.append("hang")
            errors.append(err.decode(errors="replace"))
            continue
        codes.append(proc.returncode)
        errors.append(err.decode(errors="replace"))
    seconds = time.perf_counter() - started
    traceback = any("Traceback (most recent call last)" in e for e in errors)
    problems = []
    if any(c not in case.expect for c in codes):
        problems.append(f"exit {codes}, expected {case.expect}")
    if case.concurrent and codes.count(0) > 1:
        problems.append("both runs exit 0")
    if traceback:
        problems.append("traceback")
    if case.untouched and _snapshot(folder) != snapshot:
        problems.append("the command changed the folder it refused")
    for check in (case.after, one_run) if case.folder_check and not case.untouched \
            else (case.after,):
        found = check(folder)
        if found:
            problems.append(found)
    last = next((line for e in errors for line in reversed(e.strip().splitlines()) if line), "")
    try:
        os.chmod(folder, 0o755)
    except OSError:
        pass
    return {"case": case.name, "category": case.category, "exit": codes,
            "seconds": round(seconds, 1), "ok": not problems,
            "verdict": "ok" if not problems else "; ".join(problems), "message": last[:200]}


def page(rows: list[dict], before: list[dict]) -> str:
    was = {r["case"]: r for r in before}
    lines = ["# Bad inputs and faults", "",
             "Written by `pipelines/faults.py`: each case runs `rvegen` in a fresh process; a case",
             "passes when the exit status is the one a user should get (0 done, 1 a stage or the",
             "environment failed, 2 bad input, 130 Ctrl-C, 143 SIGTERM), no traceback reaches the",
             "user, and the output folder holds one complete run: its `run.json` lists exactly the",
             "files present, with their checksums, or the folder holds nothing.", "",
             f"{sum(r['ok'] for r in rows)} of {len(rows)} cases pass"
             + (f" (0.4.0.dev0 before this work: {sum(r.get('ok', False) for r in before)} of "
                f"{len(before)})." if before else "."), "",
             "| class | case | before | now | exit | message |", "|---|---|---|---|---|---|"]
    for r in rows:
        old = was.get(r["case"], {}).get("verdict", "–")
        message = r.get("message", "").replace("|", "\\|")
        lines.append(f"| {r['category']} | {r['case']} | {old.replace('|', '/')} | "
                     f"{r['verdict'].replace('|', '/')} | {r['exit']} | `{message}` |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", default="")
    parser.add_argument("--before", action="store_true", help="store the rows as 'before'")
    parser.add_argument("--no-page", action="store_true")
    args = parser.parse_args()
    stored = json.loads(DATA.read_text()) if DATA.exists() else {"before": [], "rows": []}
    rows = []
    for case in _cases():
        if args.only and args.only not in case.name:
            continue
        root = Path(tempfile.mkdtemp(prefix="rvegen-fault-"))
        row = run_case(case, root)
        shutil.rmtree(root, ignore_errors=True)
        rows.append(row)
        print(f"{row['verdict'][:90]:<90} | {case.name} ({row.get('seconds')} s)", flush=True)
    if args.only:
        return
    key = "before" if args.before else "rows"
    stored[key] = rows
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(json.dumps(stored, indent=1) + "\n")
    if not args.no_page:
        PAGE.write_text(page(stored["rows"] or rows, stored["before"]))


if __name__ == "__main__":
    main()
