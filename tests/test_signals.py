"""Ctrl-C and SIGTERM once meshing has begun, and a folder already in use, from a real process.

The signal is sent once the pack stage has landed (``run.json`` lists it), so
it finds the mesh stage running, or, on a fast machine, already done: both
outcomes are checked for what must hold either way.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from rvegen.folder import RunFolder, read_manifest, sha256

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")


def _start(examples, out):
    return subprocess.Popen(
        [sys.executable, "-m", "rvegen", "run", str(examples / "powder_bed_mesh.toml"),
         "--out", str(out), "--quiet", "--set", "mesh.relative_size=0.25",
         "--set", "mesh.formats=['vtu']"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_pack(out, proc, seconds=900.0):  # a bound for a hung process, not a verdict
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            manifest = read_manifest(out)
        except Exception:  # noqa: BLE001 - being written
            manifest = None
        if manifest and "pack" in manifest.get("stages", {}) and manifest["state"] == "complete":
            return
        time.sleep(0.05)


@pytest.mark.parametrize(("number", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_while_meshing_exits_cleanly_and_keeps_the_packing(examples, tmp_path, number,
                                                                     code):
    out = tmp_path / "run"
    proc = _start(examples, out)
    _wait_for_pack(out, proc)
    time.sleep(0.3)
    proc.send_signal(number)
    _, err = proc.communicate(timeout=900)
    assert "Traceback" not in err
    manifest = read_manifest(out)
    assert manifest["state"] == "complete"
    if proc.returncode == 0:  # finished before the signal landed
        assert "mesh" in manifest["stages"]
    else:
        assert proc.returncode == code, err
        assert len(err.strip().splitlines()) == 1 and ("interrupted" in err or "SIGTERM" in err)
        assert sorted(manifest["files"]) == ["metrics.json", "packing.npz"]
    assert not [p.name for p in out.iterdir() if p.name.startswith((".staging-", ".mesh-"))]
    for name, entry in manifest["files"].items():
        assert sha256(out / name) == entry["sha256"]


def test_a_second_run_into_a_folder_in_use_stops_at_once(examples, tmp_path):
    out = tmp_path / "run"
    with RunFolder(out, command="the first run"):
        proc = subprocess.run([sys.executable, "-m", "rvegen", "run",
                               str(examples / "powder_bed.toml"), "--out", str(out), "--quiet"],
                              capture_output=True, text=True, timeout=900)
        assert proc.returncode == 2, proc.stderr
        # it did not wait: the lock is held throughout, so a waiting run would never end
        assert "in use by process" in proc.stderr and "the first run" in proc.stderr
    assert not (out / "packing.npz").exists() and read_manifest(out) is None


def test_sigterm_while_optimising_keeps_the_best_with_its_metrics(examples, tmp_path):
    out = tmp_path / "opt"
    proc = subprocess.Popen([sys.executable, "-m", "rvegen", "run", str(examples / "spheroids.toml"),
                             "--out", str(out), "--quiet", "--set", "packing.time_limit=120"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_pack(out, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=900)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    manifest = read_manifest(out)
    assert manifest["state"] == "complete" and manifest["stages"]["pack"]["status"] == "interrupted"
    metrics = json.loads((out / "metrics.json").read_text())
    import numpy as np

    with np.load(out / "packing.npz") as data:
        assert metrics["box_volume"] == pytest.approx(float(data["box_volume"]))
    assert metrics["solver_status"] == "interrupted" and metrics["certificate"]["ok"]


def test_sigterm_right_after_gmsh_starts_reaches_python():
    """gmsh's initialize resets SIGTERM to the default action in C; the session puts Python's back.

    Without that, a SIGTERM between the session opening and the first long
    gmsh call ended the process at once (exit -15), staging files left behind.
    """
    script = (
        "import os, signal\n"
        "from rvegen.errors import Terminated\n"
        "from rvegen.mesh.session import gmsh_session\n"
        "def stop(signum, frame):\n"
        "    raise Terminated('terminated (SIGTERM)')\n"
        "signal.signal(signal.SIGTERM, stop)\n"
        "try:\n"
        "    with gmsh_session():\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "        print('not delivered')\n"
        "except Terminated:\n"
        "    print('caught')\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
    assert proc.stdout.strip() == "caught"
