"""The output folder's one owner: a run at a time, one run per folder, never a mix.

Every stage writes through a :class:`RunFolder`. A stage writes its files into
a hidden staging folder inside the output folder; :meth:`RunFolder.commit`
then removes what they replace (the same stage's and every later stage's files
of the run in the folder, or every file of an earlier run), moves the new files
in and rewrites the manifest ``run.json``: the run's identity, its command and
scene, the rvegen version and, for each file, the stage that made it, its size
and its SHA-256. While files move, ``run.json`` says ``"state": "writing"``; a
folder whose manifest does not say ``"complete"`` is refused by ``rvegen
check`` and ``rvegen report``, as is any file the manifest does not list or
whose checksum differs.

A lock (``flock`` on ``.rvegen.lock``, released by the system when the process
ends, however it ends) keeps a second run out of a folder in use: it stops at
once with the holder's process id. Signals are held back while a commit moves
files, so Ctrl-C or SIGTERM never leaves a half-moved folder.

The stages, in order: ``pack`` (``packing.npz``, ``metrics.json``), ``mesh``
(``mesh.*``, ``surface.*``, ``mesh.json``) and ``report`` (``report.html``,
``figures/``). Remaking a stage drops the files of the stages after it, which
were made from the files it replaces.
"""

from __future__ import annotations

import copy
import datetime as _dt
import hashlib
import os
import shutil
import signal
import sys
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from rvegen._version import __version__
from rvegen.errors import InputError, StageError

__all__ = ["RunFolder", "MANIFEST", "STAGES", "verify_files", "read_manifest", "sha256",
           "take_lock"]

MANIFEST = "run.json"
LOCK = ".rvegen.lock"
STAGES = ("pack", "mesh", "report")
_FORMAT = 1
_STAGING = ".staging-"


def sha256(path: Path) -> str:
    """SHA-256 of a file, read in blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _stage_of(name: str) -> str | None:
    """The stage that makes a file of this name in a run folder (None: not rvegen's)."""
    top = name.split("/", 1)[0]
    if top in ("packing.npz", "metrics.json"):
        return "pack"
    if top == "mesh.json" or top.startswith(("mesh.", "surface.")):
        return "mesh"
    if top in ("report.html", "figures"):
        return "report"
    return None


def take_lock(folder: Path, command: str) -> Any:
    """Hold ``folder/.rvegen.lock`` (``flock``) for this process; the open handle keeps it.

    Raises :class:`InputError` when ``folder`` is a file or another process
    holds the lock (naming the holder), :class:`StageError` when the folder
    cannot be written.
    """
    import fcntl

    if folder.exists() and not folder.is_dir():
        raise InputError(f"--out '{folder}': expected a folder, found a file")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle = open(folder / LOCK, "a+", encoding="utf-8")  # noqa: SIM115
    except OSError as exc:
        raise StageError(f"cannot write to the output folder '{folder}': "
                         f"{exc.strerror or exc}") from exc
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise InputError(f"--out '{folder}' is in use by {holder}; wait for it to end "
                         "or choose another folder") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"process {os.getpid()} ({command}, since {_now()})\n")
    handle.flush()
    return handle


def read_manifest(folder: str | os.PathLike) -> dict[str, Any] | None:
    """The manifest of ``folder`` (None when there is none); an unreadable one is an InputError."""
    from rvegen.io import read_json

    path = Path(folder) / MANIFEST
    if not path.is_file():
        return None
    document = read_json(path, "run manifest")
    if not isinstance(document.get("files"), dict):
        raise InputError(f"'{path}' is not a run manifest (no 'files' table)")
    return document


def verify_files(folder: str | os.PathLike, names: list[str], *, required: bool = True) -> dict | None:
    """Check that ``names`` in ``folder`` are files of its run, unchanged since written.

    Returns the manifest (None for a folder without one, which is accepted
    unless ``required``). Raises :class:`InputError` naming the first file
    that is not part of the run, has changed, or when the run is incomplete.
    """
    folder = Path(folder)
    manifest = read_manifest(folder)
    if manifest is None:
        if required:
            raise InputError(f"'{folder}' has no {MANIFEST}: it is not a folder written by "
                             f"rvegen {__version__.split('.dev')[0]} or later (run 'rvegen run' "
                             "into it again)")
        return None
    if manifest.get("state") != "complete":
        raise InputError(f"'{folder}' holds an incomplete run ({MANIFEST} says state "
                         f"{manifest.get('state')!r}): a run was stopped while writing it; "
                         "run it again")
    for name in names:
        entry = manifest["files"].get(name)
        path = folder / name
        if entry is None:
            raise InputError(f"'{path}' is not part of the run in '{folder / MANIFEST}' "
                             "(a file of an earlier run, or copied in)")
        if not path.is_file():
            raise InputError(f"'{path}' is listed in '{folder / MANIFEST}' but missing")
        if sha256(path) != entry.get("sha256"):
            raise InputError(f"'{path}' changed since the run wrote it (its checksum differs "
                             f"from '{folder / MANIFEST}')")
    return manifest


@contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back (delivered at the end): while files move, and while
    a thread starts that must never take them (it inherits the mask)."""
    import threading

    held = {signal.SIGINT, signal.SIGTERM}
    if threading.current_thread() is not threading.main_thread() or not hasattr(
            signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class RunFolder:
    """The owner of one output folder for the length of a command.

    Parameters
    ----------
    path
        The output folder (created if missing).
    command
        What made the run, for the manifest (for example ``"rvegen run scene.toml"``).
    scene
        The scene as given (path, overrides, its tables), for the manifest.
    join
        Files (``{name: sha256}``) that tie this command to the run already in
        the folder: when the manifest lists each with that checksum, the new
        stage's files join that run (``rvegen mesh`` of the folder's own
        packing, ``rvegen report``); otherwise the command starts a new run.
    inputs
        Files this run was made from that live elsewhere (name, path, sha256).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> with RunFolder(folder, command="doctest") as run:
    ...     with run.stage("pack") as staging:
    ...         _ = (staging / "metrics.json").write_text("{}")
    >>> sorted(read_manifest(folder)["files"])
    ['metrics.json']
    """

    def __init__(self, path: str | os.PathLike, *, command: str = "", scene: dict | None = None,
                 join: dict[str, str] | None = None, inputs: dict[str, Any] | None = None):
        self.path = Path(path)
        self.command = command or " ".join(["rvegen", *sys.argv[1:]])
        self.scene = scene
        self.join = join
        self.inputs = inputs or {}
        self._lock: Any = None
        self.manifest: dict[str, Any] | None = None
        self.previous: dict[str, Any] | None = None
        self.joined = False

    # -- opening and closing -------------------------------------------------------------
    def __enter__(self) -> RunFolder:
        self.open()
        return self

    def __exit__(self, kind: Any, exc: Any, tb: Any) -> None:
        try:
            if exc is not None and self.manifest is not None:
                self._mark_stopped(exc)
        finally:
            self.close()

    def open(self) -> None:
        """Create the folder if need be, take its lock, read the run it holds."""
        handle = take_lock(self.path, self.command)
        self._lock = handle
        for stale in self.path.glob(_STAGING + "*"):  # left by a killed process; we hold the lock
            shutil.rmtree(stale, ignore_errors=True)
        for stale in self.path.glob(".mesh-*"):  # staging of rvegen 0.3
            shutil.rmtree(stale, ignore_errors=True)
        try:
            self.previous = read_manifest(self.path)
        except InputError:
            self.previous = None  # an unreadable manifest: its run is replaced whole
        if self.join is not None and self.previous is not None and self.previous.get(
                "state") == "complete":
            files = self.previous["files"]
            if all(files.get(name, {}).get("sha256") == digest for name, digest in self.join.items()):
                self.manifest = copy.deepcopy(self.previous)
                self.joined = True

    def close(self) -> None:
        """Release the lock (the lock file stays: removing it would race a waiting process)."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    # -- stages --------------------------------------------------------------------------
    @contextmanager
    def stage(self, name: str, status: str = "done", info: dict | None = None) -> Iterator[Path]:
        """A staging folder for stage ``name``; committed when the block ends without error.

        On an error the staging folder is removed and the folder keeps what it held.
        """
        staging = self.staging(name)
        try:
            yield staging
            self.commit(name, staging, status, info)
        finally:
            shutil.rmtree(staging, ignore_errors=True)

    def staging(self, name: str) -> Path:
        """A fresh staging folder for stage ``name`` (the caller commits or removes it)."""
        if name not in STAGES:
            raise ValueError(f"unknown stage {name!r}")
        try:
            return Path(tempfile.mkdtemp(prefix=f"{_STAGING}{name}-", dir=self.path))
        except OSError as exc:
            raise StageError(f"cannot write to the output folder '{self.path}': "
                             f"{exc.strerror or exc}") from exc

    def _new_manifest(self) -> dict[str, Any]:
        return {"format": _FORMAT, "run": uuid.uuid4().hex, "state": "writing",
                "rvegen_version": __version__, "created": _now(), "command": self.command,
                "scene": self.scene, "inputs": self.inputs, "stages": {}, "files": {},
                "replaced_run": (self.previous or {}).get("run")}

    def _present(self) -> list[str]:
        """rvegen's files in the folder now, by name (``figures`` as one entry)."""
        return sorted(p.name for p in self.path.iterdir()
                      if not p.name.startswith(".") and _stage_of(p.name) is not None)

    def commit(self, name: str, staging: Path, status: str = "done",
               info: dict | None = None) -> dict[str, Any]:
        """Replace stage ``name`` (and the later stages) by the files in ``staging``."""
        new = sorted(str(p.relative_to(staging)) for p in staging.rglob("*") if p.is_file())
        def owner(f: str) -> str:  # a later stage may rewrite an earlier stage's file
            made_by = _stage_of(f)
            if made_by is not None and STAGES.index(made_by) < STAGES.index(name):
                return made_by
            return name

        entries = {f: {"stage": owner(f), "bytes": (staging / f).stat().st_size,
                       "sha256": sha256(staging / f)} for f in new}
        later = set(STAGES[STAGES.index(name):])
        with _signals_held():
            fresh = self.manifest is None
            manifest: dict[str, Any] = self._new_manifest() if self.manifest is None \
                else self.manifest
            if fresh:  # a new run: nothing of the earlier one stays
                doomed = set(self._present())
                manifest["removed"] = sorted(doomed - {f.split("/", 1)[0] for f in new})
            else:  # the same run: this stage and the later ones are remade
                doomed = {f.split("/", 1)[0] for f, e in manifest["files"].items()
                          if e["stage"] in later}
                doomed |= {p for p in self._present() if _stage_of(p) in later}
                manifest["files"] = {f: e for f, e in manifest["files"].items()
                                     if e["stage"] not in later}
                for stage in later:
                    manifest["stages"].pop(stage, None)
            manifest["state"] = "writing"
            self._write_manifest(manifest)
            try:
                for top in sorted(doomed):
                    target = self.path / top
                    if target.is_dir() and not target.is_symlink():
                        shutil.rmtree(target)
                    elif target.exists() or target.is_symlink():
                        target.unlink()
                for top in sorted({f.split("/", 1)[0] for f in new}):
                    os.replace(staging / top, self.path / top)
            except OSError as exc:
                raise StageError(f"cannot write to the output folder '{self.path}': "
                                 f"{exc.strerror or exc}") from exc
            manifest["files"].update(entries)
            manifest["stages"][name] = {"status": status, "finished": _now(),
                                        "files": new, **(info or {})}
            manifest["state"] = "complete"
            manifest["updated"] = _now()
            self.manifest = manifest
            self._write_manifest(manifest)
        return manifest

    def set_status(self, name: str, status: str, **info: Any) -> None:
        """Record a stage's status (and details) without changing its files."""
        manifest = self.manifest
        if manifest is None or name not in manifest["stages"]:
            return
        with _signals_held():
            manifest["stages"][name].update({"status": status, **info})
            self._write_manifest(manifest)

    def _mark_stopped(self, exc: BaseException) -> None:
        """The command ends by an error or a signal: say so in the manifest of what was kept."""
        manifest = self.manifest
        done = list(manifest["stages"]) if manifest else []
        if manifest is None or not done:
            return
        last = done[-1]
        if manifest["stages"][last].get("status") == "running":
            kind = "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"
            try:
                self.set_status(last, kind, error=str(exc) or type(exc).__name__)
            except OSError:
                pass

    def _write_manifest(self, manifest: dict[str, Any]) -> None:
        from rvegen.io import write_json

        try:
            write_json(self.path / MANIFEST, manifest)
        except OSError as exc:
            raise StageError(f"cannot write to the output folder '{self.path}': "
                             f"{exc.strerror or exc}") from exc

    def file_digest(self, name: str) -> str | None:
        """The checksum the manifest holds for a file of this run."""
        if self.manifest is None:
            return None
        return self.manifest["files"].get(name, {}).get("sha256")
