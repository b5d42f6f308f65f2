"""Exceptions raised by rvegen.

Every error a user can cause names the entry at fault and what was expected,
so that the command line can print it verbatim and exit with status 2.
"""

from __future__ import annotations

__all__ = ["RvegenError", "SceneError", "InputError", "StageError", "Terminated"]


class RvegenError(Exception):
    """Base class of every error rvegen raises on purpose."""


class SceneError(RvegenError, ValueError):
    """A scene entry is missing, of the wrong type or out of range.

    Parameters
    ----------
    entry
        Dotted path of the entry, for example ``"population.0.radius"``.
    expected
        What a valid value looks like, for example ``"a positive number"``.
    got
        The offending value, if there is one.
    """

    def __init__(self, entry: str, expected: str, got: object = ...):
        self.entry = entry
        self.expected = expected
        self.got = got
        message = f"scene entry '{entry}': expected {expected}"
        if got is not ...:
            message += f", got {got!r}"
        super().__init__(message)


class InputError(RvegenError, ValueError):
    """An input file (a packing, a mesh) is missing, unreadable or malformed."""


class StageError(RvegenError, RuntimeError):
    """A pipeline stage failed on valid input."""


class Terminated(KeyboardInterrupt):
    """The process was asked to stop by SIGTERM.

    A :class:`KeyboardInterrupt`, so that every stage stops on it as on Ctrl-C
    (an optimisation keeps its best packing); the command line exits 143.
    """
