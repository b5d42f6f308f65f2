"""How the deposition kernels are compiled.

Every array handed to a compiled function costs numba two atomic
reference-count operations per call; the deposition passes dozens per leg.
A kernel that allocates nothing needs no reference counting, and :func:`leaf`
compiles it without (numba's ``_nrt=False`` option, which numba's type stubs do
not list). Floating-point operations are unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba as nb

__all__ = ["leaf"]

F = TypeVar("F", bound=Callable[..., Any])

_njit: Any = nb.njit


def leaf(function: F) -> F:
    """``numba.njit(cache=True, error_model="numpy")`` without reference counting."""
    compiled: F = _njit(cache=True, error_model="numpy", _nrt=False)(function)
    return compiled
