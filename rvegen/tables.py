"""A TOML table being validated: typed getters that name the entry at fault.

Each stage parses its own table with it (``scene.py`` the container,
populations, packing and analysis; ``mesh/spec.py`` the ``[mesh]`` table;
``limits.py`` the ``[limits]`` table), so no stage imports another to read its
scene entries.
"""

from __future__ import annotations

import math
from typing import Any

from rvegen.errors import SceneError

__all__ = ["Table"]


class Table:
    """A TOML table with its dotted path; remembers which keys were read."""

    def __init__(self, data: Any, path: str):
        if not isinstance(data, dict):
            raise SceneError(path, "a table", data)
        self.data, self.path = data, path
        self.used: set[str] = set()

    def entry(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def get(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.data.get(key, default)

    def has(self, key: str) -> bool:
        return key in self.data

    def number(self, key: str, default: Any = ..., *, positive: bool = False,
               minimum: float | None = None) -> float:
        value = self.get(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if value is ...:
            raise SceneError(self.entry(key), "a number (required)")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SceneError(self.entry(key), "a finite number", value)
        if positive and value <= 0:
            raise SceneError(self.entry(key), "a positive number", value)
        if minimum is not None and value < minimum:
            raise SceneError(self.entry(key), f"a number >= {minimum}", value)
        return float(value)

    def integer(self, key: str, default: Any = ..., *, minimum: int = 0) -> int:
        value = self.get(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if value is ...:
            raise SceneError(self.entry(key), "an integer (required)")
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise SceneError(self.entry(key), f"an integer >= {minimum}", value)
        return int(value)

    def boolean(self, key: str, default: bool) -> bool:
        value = self.get(key, default)
        if not isinstance(value, bool):
            raise SceneError(self.entry(key), "true or false", value)
        return value

    def choice(self, key: str, options: tuple[str, ...], default: Any = ...) -> str:
        value = self.get(key, default)
        if value not in options:
            want = " or ".join(repr(o) for o in options)
            raise SceneError(self.entry(key), want + ("" if value is not ... else " (required)"),
                             *(() if value is ... else (value,)))
        return str(value)

    def triple(self, key: str, kind: type, default: Any = ...) -> tuple:
        value = self.get(key, default)
        name = "booleans" if kind is bool else "numbers"
        if value is ...:
            raise SceneError(self.entry(key), f"a list of three {name} (required)")
        ok = isinstance(value, list) and len(value) == 3 and all(
            isinstance(v, bool) if kind is bool
            else isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in value)
        if not ok:
            raise SceneError(self.entry(key), f"a list of three {name}", value)
        return tuple(kind(v) for v in value)

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            known = ", ".join(sorted(self.used))
            where = f"[{self.path}]" if self.path else "the scene"
            raise SceneError(self.entry(unknown[0]),
                             f"a key known in {where} ({known}); this one is unknown")
