"""gmsh's meshing in a forked child, so that a crash inside gmsh is an error, not the end.

gmsh is C++: an abort or a segmentation fault inside it (a double free in HXT's
volume mesher on one neck bed of the robustness study, a MeshAdapt segfault on one
sphere surface) ends the Python process that called it, with no exception to catch
and no word on which stage or which scene. :func:`in_child` forks the process once
the geometry is built, runs the meshing stages in the child, and returns what they
return (pickled through a temporary file); the parent keeps its gmsh model as it was
before the fork. When the child dies, :class:`CrashError` says in which stage, of
which signal, and with the last line gmsh's C library wrote (``double free or
corruption``); the mesher then tries the stage's other algorithm
(:func:`rvegen.mesh.mesher`).

The child reports its stages through a pipe, and the parent passes them to its own
``progress``: the child touches no Python stream the parent's other threads may hold.
It dies with its parent (``PR_SET_PDEATHSIG``) and is killed when the run is
interrupted (:func:`kill_children`). Where ``os.fork`` is missing (Windows), on more than
one thread (:func:`isolated`), or with ``RVEGEN_MESH_IN_PROCESS=1`` in the environment
(to debug gmsh in one process), the stages run in the calling process.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["CrashError", "in_child", "isolated", "kill_children"]

T = TypeVar("T")
_CHILDREN: set[int] = set()


class CrashError(RuntimeError):
    """The meshing child died without a result: ``stage`` it was in, ``signal`` or exit code."""

    def __init__(self, stage: str, status: int, said: str) -> None:
        self.stage = stage
        self.status = status  # a negative signal number, or the exit code
        self.said = said
        how = (f"signal {signal.Signals(-status).name}" if status < 0 and
               -status in signal.valid_signals() else f"exit code {status}")
        super().__init__(f"gmsh crashed ({how}) in stage {stage or 'start'}"
                         + (f": {said}" if said else ""))


def isolated(threads: int = 1) -> bool:
    """True when :func:`in_child` forks: on one thread, with ``os.fork``, and not with
    RVEGEN_MESH_IN_PROCESS=1. gmsh's OpenMP runtime does not survive a fork once the
    parent has used its threads (``mesh.threads = 2``: the child hangs), so meshing on
    several threads stays in the calling process."""
    return (threads <= 1 and hasattr(os, "fork") and sys.platform != "win32"
            and os.environ.get("RVEGEN_MESH_IN_PROCESS", "") in ("", "0"))


def in_child(function: Callable[[Callable[[str], None]], T],
             progress: Callable[[str], None], threads: int = 1) -> tuple[T, float]:
    """``function(stage)`` in a forked child; returns its result and the seconds the fork cost.

    ``function`` calls ``stage(name)`` as it enters each stage; the parent passes the
    name on to ``progress``. An exception in the child is raised here (its type kept
    when it pickles, else as RuntimeError with its message); a child that dies raises
    :class:`CrashError`.
    """
    if not isolated(threads):
        return function(progress), 0.0
    started = time.perf_counter()
    # unnamed files (nothing is left behind when an interrupt abandons this thread)
    with tempfile.TemporaryFile() as result_file, tempfile.TemporaryFile() as err_file:
        read_end, write_end = os.pipe()
        try:
            for stream in (sys.stdout, sys.stderr):
                stream.flush()
            pid = os.fork()
            if pid == 0:  # the child: never returns
                os.close(read_end)
                _child(function, write_end, result_file.fileno(), err_file.fileno())
            _CHILDREN.add(pid)
            os.close(write_end)
            write_end = -1
            inside = _relay(read_end, progress)
            _, status = os.waitpid(pid, 0)
            _CHILDREN.discard(pid)
        finally:
            for end in (read_end, write_end):
                if end >= 0:
                    os.close(end)
        result_file.seek(0)
        payload = result_file.read()
        said = _forward(err_file)
    code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
    if code != 0 or not payload:
        raise CrashError(inside[0], code if code else 1, said)
    kind, value, seconds = pickle.loads(payload)
    if kind == "error":
        raise value
    return value, max(0.0, time.perf_counter() - started - seconds)


def _child(function: Callable[[Callable[[str], None]], Any], write_end: int, result_fd: int,
           err_fd: int) -> None:
    """Run ``function``, pickle ``(kind, value, seconds)`` into ``result_fd``; exit at once."""
    code = 0
    try:
        _die_with_parent()
        import faulthandler

        faulthandler.disable()  # the parent reports the crash: stage, signal, last words
        os.dup2(err_fd, 2)  # what gmsh's C library says on its way down, for the parent
        # the worker thread that forked may hold SIGINT and SIGTERM blocked: the child
        # takes SIGTERM (kill_children) at once; SIGINT stays the parent's to handle
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_IGN)

        def stage(name: str) -> None:
            os.write(write_end, name.replace("\n", " ").encode() + b"\n")

        started = time.perf_counter()
        try:
            kind, value = "value", function(stage)
        except Exception as exc:  # noqa: BLE001 - handed to the parent
            kind, value = "error", _picklable(exc)
        # the fork's cost, to the parent: its wall time less the child's own work
        payload = pickle.dumps((kind, value, time.perf_counter() - started),
                               protocol=pickle.HIGHEST_PROTOCOL)
        with open(os.dup(result_fd), "wb") as handle:
            handle.write(payload)
    except BaseException:  # noqa: BLE001 - nothing may unwind into the parent's code
        code = 3
    finally:
        os._exit(code)


def _picklable(exc: Exception) -> Exception:
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001 - any exception that does not round-trip
        return RuntimeError(str(exc))


def _relay(read_end: int, progress: Callable[[str], None]) -> list[str]:
    """Pass the child's stage lines to ``progress`` until it closes the pipe; the last stage."""
    last = [""]
    pending = b""
    while True:
        chunk = os.read(read_end, 65536)
        if not chunk:
            break
        pending += chunk
        *lines, pending = pending.split(b"\n")
        for line in lines:
            last[0] = line.decode(errors="replace")
            progress(last[0])
    return last


def _forward(err_file: Any) -> str:
    """Write the child's stderr to ours; its last non-empty line."""
    err_file.seek(0)
    text = err_file.read().decode(errors="replace")
    if text:
        try:
            sys.stderr.write(text)
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1][:300] if lines else ""


def _die_with_parent() -> None:
    """Linux: the kernel sends the child SIGKILL when the thread that forked it ends."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def kill_children() -> None:
    """SIGTERM every meshing child still running (the run was interrupted)."""
    for pid in list(_CHILDREN):
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            _CHILDREN.discard(pid)
