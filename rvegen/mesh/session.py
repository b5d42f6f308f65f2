"""One gmsh session at a time, opened and always closed by a context manager.

gmsh runs in a worker thread (:func:`interruptible`), so that Ctrl-C and
SIGTERM reach Python at once, even inside a long ``generate``: the main thread
stops, the stage's staging files are removed, and the command line exits
without waiting for gmsh (it cannot be stopped mid-call, and is abandoned).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

__all__ = ["gmsh_session", "interruptible", "abandoned", "prime"]

T = TypeVar("T")
_ABANDONED: list[threading.Thread] = []
_PRIMED: list[bool] = []


@contextmanager
def gmsh_session(threads: int = 1, verbose: bool = False) -> Iterator[Any]:
    """Initialise gmsh, yield the module, finalise it whatever happens.

    Errors inside gmsh raise Python exceptions (``General.AbortOnError``), so
    a failed stage cannot leave a session open or print past its caller.
    gmsh's own SIGINT handler (which ends the process at once) is not
    installed, and gmsh is primed first (:func:`prime`), so Python's stay.
    """
    import gmsh

    if gmsh.isInitialized():
        raise RuntimeError("a gmsh session is already open")
    prime()
    gmsh.initialize(["rvegen"], readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 1 if verbose else 0)
        gmsh.option.setNumber("General.Verbosity", 5 if verbose else 2)
        gmsh.option.setNumber("General.NumThreads", threads)
        gmsh.model.add("rve")
        yield gmsh
    finally:
        gmsh.finalize()


def prime() -> None:
    """Initialise gmsh once in the main thread, and put Python's signal handlers back.

    gmsh's first ``initialize`` (only the first) resets SIGTERM to the default
    action in C, while Python still reports its own handler: a SIGTERM in the
    moments after it ended the process without a word (exit -15, staging files
    left behind), and from a worker thread no Python code can put the handler
    back. Primed here, no later ``initialize`` touches it.
    """
    if _PRIMED or threading.current_thread() is not threading.main_thread():
        return
    import signal

    import gmsh

    handlers = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    if not gmsh.isInitialized():
        gmsh.initialize(["rvegen"], readConfigFiles=False, interruptible=False)
        gmsh.finalize()
    for number, handler in handlers.items():
        if handler is not None:
            signal.signal(number, handler)
    _PRIMED.append(True)


def interruptible(function: Callable[..., T], *args: Any,
                  heartbeat: Callable[[float], None] | None = None, every: float = 60.0,
                  **kwargs: Any) -> T:
    """``function(*args, **kwargs)`` in a worker thread; the main thread stays able to take signals.

    Returns its result or raises its exception. A KeyboardInterrupt (Ctrl-C,
    or SIGTERM as :class:`rvegen.errors.Terminated`) in the main thread is
    raised at once; the worker is left to run out (:func:`abandoned`).
    ``heartbeat(seconds)`` is called every ``every`` seconds while it runs.
    """
    if threading.current_thread() is not threading.main_thread():
        return function(*args, **kwargs)
    box: dict[str, Any] = {}

    def work() -> None:
        try:
            box["value"] = function(*args, **kwargs)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            box["error"] = exc

    from rvegen.folder import _signals_held

    prime()
    worker = threading.Thread(target=work, name="rvegen-gmsh", daemon=True)
    # the worker starts with SIGINT and SIGTERM blocked (a thread inherits the mask), so
    # they always reach the main thread, whatever gmsh does to their actions
    with _signals_held():
        worker.start()
    import time

    started = last = time.perf_counter()
    try:
        while worker.is_alive():
            worker.join(0.2)
            if heartbeat is not None and time.perf_counter() - last >= every:
                last = time.perf_counter()
                heartbeat(last - started)
    except BaseException:
        if worker.is_alive():
            _ABANDONED.append(worker)
            from rvegen.mesh.child import kill_children

            kill_children()  # a meshing child of the worker's would run on past the stop
        raise
    if "error" in box:
        raise box["error"]
    return box["value"]


def abandoned() -> bool:
    """True when a gmsh worker was left running by an interrupt (exit without finalising)."""
    return any(worker.is_alive() for worker in _ABANDONED)
