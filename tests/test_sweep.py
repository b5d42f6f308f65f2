"""rvegen sweep: realisations on Dask, results table, cache, killed workers, batch systems."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rvegen.cli import main
from rvegen.errors import SceneError
from rvegen.scene import _parse_value
from rvegen.sweep.spec import load_sweep, parse_sweep, toml_value

pytest.importorskip("distributed")

BED = """
[container]
size = [6.0, 6.0, 5.0]
periodic = [true, true, false]
[[population]]
name = "large"
shape = "sphere"
radius = 1.0
number_fraction = 0.5
[[population]]
name = "small"
shape = "sphere"
radius = 0.5
number_fraction = 0.5
[packing]
method = "drop"
seed = 1
"""


def _sweep_file(folder: Path, body: str) -> Path:
    (folder / "bed.toml").write_text(BED)
    path = folder / "sweep.toml"
    path.write_text('scene = "bed.toml"\n' + body)
    return path


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def _certified(folder: Path) -> bool:
    """The run folder's packing passes ``rvegen check`` (the independent certificate)."""
    return main(["check", str(folder / "packing.npz")]) == 0


@pytest.mark.parametrize("value", [1, -2, 0.25, 1e-300, True, "step", [1.0, 2.0, 3.0],
                                   [[1, 2], [3]], {"a": 1, "b": [True]}, 'say "hi"\n'])
def test_axis_values_survive_the_override_syntax(value: object) -> None:
    assert _parse_value(toml_value(value)) == value


@pytest.mark.parametrize(("body", "entry"), [
    ('seeds = 0\n', "seeds"),
    ('seeds = [1, 1]\n', "seeds"),
    ('seeds = {first = 4, last = 2}\n', "seeds.last"),
    ('[vary]\n"packing.trials" = 3\n', "vary.packing.trials"),
    ('[vary]\n"packing.seed" = [1, 2]\n', "vary.packing.seed"),
    ('[vary]\n"packing.trials" = [1, 0]\n', "packing.trials"),
    ('[vary]\n"packing.bogus" = [1]\n', "packing.bogus"),
    ('colour = "red"\n', "colour"),
])
def test_a_bad_sweep_file_names_the_entry(tmp_path: Path, body: str, entry: str) -> None:
    with pytest.raises(SceneError) as caught:
        load_sweep(_sweep_file(tmp_path, body)).realisations()
    assert caught.value.entry == entry


def test_a_bad_axis_entry_is_exit_2_before_any_work(tmp_path: Path, capsys) -> None:
    path = _sweep_file(tmp_path, 'seeds = 2\n[vary]\n"packing.trials" = [1, "many"]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    assert "packing.trials" in capsys.readouterr().err
    assert not out.exists()  # nothing written, no cluster started


def test_a_second_sweep_into_a_folder_in_use_stops_at_once(tmp_path: Path, capsys) -> None:
    from rvegen.folder import take_lock

    path = _sweep_file(tmp_path, 'seeds = 2\n')
    out = tmp_path / "out"
    holder = take_lock(out, "a sweep already running")
    try:
        assert main(["sweep", str(path), "--out", str(out), "--quiet"]) == 2
    finally:
        holder.close()
    assert "a sweep already running" in capsys.readouterr().err
    assert not (out / "results.csv").exists()


def test_realisations_keep_their_folders_when_an_axis_grows(tmp_path: Path) -> None:
    (tmp_path / "bed.toml").write_text(BED)
    small = parse_sweep({"scene": "bed.toml", "seeds": [3, 5],
                         "vary": {"packing.trials": [1, 2]}}, tmp_path / "s.toml").realisations()
    grown = parse_sweep({"scene": "bed.toml", "seeds": {"first": 3, "last": 5},
                         "vary": {"packing.trials": [2, 1, 4]}}, tmp_path / "s.toml").realisations()
    assert len(small) == 4 and len(grown) == 9
    assert {r.name for r in small} < {r.name for r in grown}
    assert len({r.key for r in grown}) == 9


def test_eight_realisations_on_two_workers_then_a_rerun_computes_nothing(tmp_path: Path) -> None:
    path = _sweep_file(tmp_path, 'seeds = 4\n[vary]\n'
                                 '"container.size" = [[5.0, 5.0, 5.0], [7.0, 7.0, 5.0]]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    rows = _rows(out)
    assert len(rows) == 8
    assert {r["status"] for r in rows} == {"ok"}
    assert sorted(int(r["seed"]) for r in rows) == [1, 1, 2, 2, 3, 3, 4, 4]
    assert {r["container.size"] for r in rows} == {"[5.0, 5.0, 5.0]", "[7.0, 7.0, 5.0]"}
    for row in rows:
        folder = out / row["realisation"]
        assert _certified(folder)
        assert 0.4 < float(row["packing_density"]) < 0.75
        assert float(row["peak_memory_mb"]) > 10
        assert float(row["seconds"]) >= float(row["seconds_pack"]) > 0
    # larger boxes hold more spheres: the axis reached the scenes
    by_size: dict[str, list[int]] = {}
    for row in rows:
        by_size.setdefault(row["container.size"], []).append(int(row["n_particles"]))
    assert min(by_size["[7.0, 7.0, 5.0]"]) > max(by_size["[5.0, 5.0, 5.0]"])
    report = (out / "report.html").read_text()
    assert "RVE convergence" in report and report.count("data:image/png;base64,") >= 3
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()
              and p.name in ("packing.npz", "run.json", "metrics.json")}
    assert len(stamps) == 24
    started = time.perf_counter()
    assert main(["sweep", str(path), "--out", str(out), "--quiet"]) == 0
    again = _rows(out)
    assert [r["status"] for r in again] == ["cached"] * 8
    assert [r["packing_density"] for r in again] == [r["packing_density"] for r in rows]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # nothing recomputed
    assert time.perf_counter() - started < 120  # no realisation ran (each takes seconds)


def test_a_changed_or_failed_realisation_runs_again(tmp_path: Path) -> None:
    path = _sweep_file(tmp_path, 'seeds = [2, 3]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    first, second = (out / r["realisation"] for r in _rows(out))
    (first / "packing.npz").write_bytes(b"not a packing")  # no longer its run's file
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    statuses = {r["realisation"]: r["status"] for r in _rows(out)}
    assert statuses == {first.name: "ok", second.name: "cached"}
    assert _certified(first)


def test_a_failed_realisation_is_a_row_not_the_end_of_the_sweep(tmp_path: Path) -> None:
    from rvegen.folder import RunFolder

    path = _sweep_file(tmp_path, 'seeds = [1, 2]\n')
    out = tmp_path / "out"
    busy, free = load_sweep(path).realisations()
    with RunFolder(out / busy.name, command="another run holding the folder"):
        code = main(["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet"])
    rows = {r["realisation"]: r for r in _rows(out)}
    assert code == 1
    assert rows[free.name]["status"] == "ok"
    assert rows[busy.name]["status"] == "failed"
    assert str(os.getpid()) in rows[busy.name]["error"]  # the holder, as rvegen run says
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    assert {r["realisation"]: r["status"] for r in _rows(out)} == {busy.name: "ok",
                                                                   free.name: "cached"}


def test_in_the_workers_the_packings_are_those_of_their_own_processes(tmp_path: Path) -> None:
    import numpy as np

    from rvegen.packing import load_packing

    path = _sweep_file(tmp_path, 'seeds = [4]\n[vary]\n"packing.trials" = [1, 2]\n')
    for name, extra in (("own", []), ("inside", ["--in-worker"])):
        assert main(["sweep", str(path), "--out", str(tmp_path / name), "--workers", "1",
                     "--quiet", *extra]) == 0
    own, inside = _rows(tmp_path / "own"), _rows(tmp_path / "inside")
    assert [r["realisation"] for r in own] == [r["realisation"] for r in inside]
    assert {r["status"] for r in own + inside} == {"ok"}
    for row in own:
        a = load_packing(tmp_path / "own" / row["realisation"] / "packing.npz")
        b = load_packing(tmp_path / "inside" / row["realisation"] / "packing.npz")
        assert np.array_equal(a.center, b.center) and np.array_equal(a.radius, b.radius)
        assert _certified(tmp_path / "inside" / row["realisation"])
    assert all(float(r["peak_memory_mb"]) > 10 for r in inside)


def test_a_killed_worker_does_not_lose_the_sweep(tmp_path: Path) -> None:
    from distributed import Client, LocalCluster

    from rvegen.sweep import run_sweep

    path = _sweep_file(tmp_path, 'seeds = 3\n[vary]\n"packing.trials" = [1, 3]\n')
    out = tmp_path / "out"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        outcome: dict[str, object] = {}

        def work() -> None:
            try:
                outcome["rows"] = run_sweep(load_sweep(path), out, scheduler=cluster.scheduler_address,
                                            progress=False)
            except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
                outcome["error"] = exc

        thread = threading.Thread(target=work)
        thread.start()
        killed = None
        deadline = time.monotonic() + 120
        while killed is None and time.monotonic() < deadline and thread.is_alive():
            busy = [w for w, tasks in client.processing().items() if tasks]
            if busy:
                pids = client.run(os.getpid, workers=[busy[0]])
                killed = pids[busy[0]]
                time.sleep(0.5)  # the task's child process is running
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.1)
        thread.join(600)
    assert killed is not None, "no task ever ran"
    assert "error" not in outcome, outcome.get("error")
    rows = _rows(out)
    assert len(rows) == 6 and {r["status"] for r in rows} == {"ok"}
    for row in rows:
        assert _certified(out / row["realisation"])


def test_ctrl_c_loses_only_the_realisations_in_flight(tmp_path: Path) -> None:
    path = _sweep_file(tmp_path, 'seeds = 6\n')
    out = tmp_path / "out"
    command = [sys.executable, "-m", "rvegen", "sweep", str(path), "--out", str(out),
               "--workers", "1", "--quiet"]
    sweep = subprocess.Popen(command, stderr=subprocess.PIPE, text=True)
    rows_dir = out / ".sweep" / "rows"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and sweep.poll() is None:
        if rows_dir.is_dir() and any(rows_dir.iterdir()):
            break
        time.sleep(0.1)
    sweep.send_signal(signal.SIGINT)
    _, err = sweep.communicate(timeout=120)
    rows = _rows(out)
    statuses = [r["status"] for r in rows]
    if sweep.returncode == 0:  # a fast machine finished every realisation first
        assert statuses == ["ok"] * 6
    else:
        assert sweep.returncode == 130, err
        assert set(statuses) <= {"ok", "skipped"} and "ok" in statuses, (statuses, err)
    done = {r["realisation"] for r in rows if r["status"] == "ok"}
    code = main(["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet"])
    again = {r["realisation"]: (r["status"], r["error"]) for r in _rows(out)}
    assert code == 0, again
    assert all(again[name][0] == "cached" for name in done), again
    assert {status for status, _ in again.values()} <= {"ok", "cached"}, again


def test_an_interrupt_while_a_result_is_read_keeps_that_realisation(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C inside ``Future.result`` (a finished task whose result the client has not read
    yet): its row is the one the task saved, not ``pending``; the rest are ``skipped``."""
    import distributed

    from rvegen.sweep import run_sweep

    def interrupted(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ARG001
        raise KeyboardInterrupt

    monkeypatch.setattr(distributed.Future, "result", interrupted)
    path = _sweep_file(tmp_path, "seeds = 3\n")
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_sweep(path), out, workers=1, progress=False)
    statuses = [r["status"] for r in _rows(out)]
    assert "ok" in statuses and set(statuses) <= {"ok", "skipped"}, statuses
    for row in _rows(out):
        if row["status"] == "ok":
            assert _certified(out / row["realisation"])


FAKE_SBATCH = """#!/bin/bash
# a stand-in for SLURM's sbatch: runs the job script on this machine, in its own session
script="$(mktemp "$FAKE_SLURM/job-XXXX.sh")"
cp "$1" "$script"
setsid bash "$script" > "$script.log" 2>&1 < /dev/null &
echo "Submitted batch job $!"
"""
FAKE_SCANCEL = """#!/bin/bash
for job in "$@"; do kill -TERM -- "-$job" 2>/dev/null; done
exit 0
"""


def test_the_shipped_slurm_configuration_runs_a_sweep(tmp_path: Path, examples: Path) -> None:
    """The SLURM file of docs/sweeps.md through dask-jobqueue, with sbatch run locally."""
    pytest.importorskip("dask_jobqueue")
    import yaml

    config = yaml.safe_load((examples / "hpc" / "slurm.yaml").read_text())
    settings = config["jobqueue"]["slurm"]
    assert settings["processes"] >= 1 and settings["cores"] % settings["processes"] == 0
    # the machine's size and paths instead of the cluster's; every other entry as shipped
    settings.update({"cores": 2, "processes": 2, "memory": "4GiB", "local-directory": str(tmp_path),
                     "job-script-prologue": [], "log-directory": None})
    local = tmp_path / "slurm.yaml"
    local.write_text(yaml.safe_dump(config))
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name, text in (("sbatch", FAKE_SBATCH), ("scancel", FAKE_SCANCEL)):
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755)
    path = _sweep_file(tmp_path, 'seeds = 2\n')
    out = tmp_path / "out"
    environment = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}", FAKE_SLURM=str(tmp_path))
    done = subprocess.run([sys.executable, "-m", "rvegen", "sweep", str(path), "--out", str(out),
                           "--jobqueue", str(local), "--jobs", "1"], env=environment,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    jobs = list(tmp_path.glob("job-*.sh"))
    assert len(jobs) == 1
    script = jobs[0].read_text()
    assert "#SBATCH" in script and "distributed.cli.dask_worker" in script
    assert {r["status"] for r in _rows(out)} == {"ok"}


def test_the_shipped_sweeps_load(examples: Path) -> None:
    files = sorted((examples / "sweeps").glob("*.toml"))
    assert files
    for path in files:
        realisations = load_sweep(path).realisations()
        assert realisations and len({r.name for r in realisations}) == len(realisations)
