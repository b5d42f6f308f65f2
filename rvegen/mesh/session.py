"""One gmsh session at a time, opened and always closed by a context manager."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["gmsh_session"]


@contextmanager
def gmsh_session(threads: int = 1, verbose: bool = False) -> Iterator[Any]:
    """Initialise gmsh, yield the module, finalise it whatever happens.

    Errors inside gmsh raise Python exceptions (``General.AbortOnError``), so
    a failed stage cannot leave a session open or print past its caller.
    """
    import gmsh

    if gmsh.isInitialized():
        raise RuntimeError("a gmsh session is already open")
    gmsh.initialize(["rvegen"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 1 if verbose else 0)
        gmsh.option.setNumber("General.Verbosity", 5 if verbose else 2)
        gmsh.option.setNumber("General.NumThreads", threads)
        gmsh.model.add("rve")
        yield gmsh
    finally:
        gmsh.finalize()
