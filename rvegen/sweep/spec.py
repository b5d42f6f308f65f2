"""The sweep file: a base scene, its seeds and the entries to vary; realisations and their keys.

A realisation is the base scene with one value of every axis and one seed,
written as the ``--set`` overrides ``rvegen run`` takes. Its key is the
SHA-256 of the resolved scene tables and the rvegen version: two sweeps that
ask for the same scene share the realisation, and a new rvegen version
recomputes it. Its folder is named by the seed and the key, so that adding a
value to an axis keeps every folder already made.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rvegen._version import __version__
from rvegen.errors import SceneError

__all__ = ["Realisation", "SweepSpec", "load_sweep", "toml_value"]

_KEYS = ("scene", "seeds", "vary", "set")


def toml_value(value: Any) -> str:
    """``value`` in the TOML syntax ``--set`` reads (numbers, booleans, strings, arrays, tables)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return ("-" if value < 0 else "") + ("inf" if math.isinf(value) else "nan")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}"
                               for k, v in value.items()) + "}"
    raise TypeError(f"no TOML form for {type(value).__name__}")


@dataclass(frozen=True)
class Realisation:
    """One run of a sweep: a seed, one value per axis, the overrides that make its scene."""

    name: str
    key: str
    seed: int
    values: dict[str, Any]
    overrides: list[str]

    def axis_text(self) -> dict[str, Any]:
        """Axis values for a table: scalars as they are, arrays and tables as TOML text."""
        return {entry: value if isinstance(value, (int, float, str, bool)) else toml_value(value)
                for entry, value in self.values.items()}


@dataclass
class SweepSpec:
    """A validated sweep file."""

    scene: Path
    seeds: list[int]
    vary: dict[str, list[Any]]
    common: list[str] = field(default_factory=list)
    source: Path | None = None
    text: str = ""

    @property
    def axes(self) -> list[str]:
        """The varied entries, in the order of the file."""
        return list(self.vary)

    def realisations(self) -> list[Realisation]:
        """Every realisation (the product of the axes, for each seed), each scene validated.

        Raises :class:`~rvegen.errors.SceneError` naming the axis value and the
        entry at fault before anything runs.
        """
        from rvegen.limits import check_scene
        from rvegen.scene import load_scene

        out = []
        for combination in itertools.product(*self.vary.values()):
            values = dict(zip(self.vary, combination, strict=True))
            for seed in self.seeds:
                overrides = [*self.common,
                             *(f"{entry}={toml_value(v)}" for entry, v in values.items()),
                             f"packing.seed={seed}"]
                try:
                    scene = load_scene(self.scene, overrides)
                    check_scene(scene)
                except SceneError as exc:
                    where = ", ".join(f"{k} = {toml_value(v)}" for k, v in values.items())
                    raise SceneError(exc.entry, exc.expected + (f" (in the realisation {where}, "
                                                                f"seed {seed})" if where else
                                                                f" (seed {seed})"),
                                     exc.got) from exc
                key = realisation_key(scene.raw)
                out.append(Realisation(f"seed{seed}-{key[:12]}", key, seed, values, overrides))
        names = [r.name for r in out]
        if len(set(names)) != len(names):
            twice = sorted({n for n in names if names.count(n) > 1})
            raise SceneError("vary", "axes whose values give different scenes (two realisations "
                                     f"are the same scene: {twice[0]})")
        return out


def realisation_key(tables: dict[str, Any]) -> str:
    """SHA-256 of the resolved scene tables and the rvegen version."""
    text = json.dumps({"rvegen": __version__, "scene": tables}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _seeds(value: Any) -> list[int]:
    if isinstance(value, bool):
        raise SceneError("seeds", "a count, a list of seeds or a table {first, last}", value)
    if isinstance(value, int):
        if value < 1:
            raise SceneError("seeds", "a count of at least 1 (seeds 1..count)", value)
        return list(range(1, value + 1))
    if isinstance(value, dict):
        if set(value) != {"first", "last"} or not all(
                isinstance(value[k], int) and not isinstance(value[k], bool) for k in value):
            raise SceneError("seeds", "a range as {first = A, last = B} with integers", value)
        if value["last"] < value["first"]:
            raise SceneError("seeds.last", f"at least first ({value['first']})", value["last"])
        return list(range(value["first"], value["last"] + 1))
    if isinstance(value, list):
        if not value or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                for s in value):
            raise SceneError("seeds", "a non-empty list of integers >= 0", value)
        if len(set(value)) != len(value):
            raise SceneError("seeds", "a list without repeats", value)
        return list(value)
    raise SceneError("seeds", "a count, a list of seeds or a table {first, last}", value)


def parse_sweep(raw: dict[str, Any], source: Path | None = None, text: str = "") -> SweepSpec:
    """Validate the tables of a sweep file (paths relative to ``source``'s folder)."""
    unknown = sorted(set(raw) - set(_KEYS))
    if unknown:
        raise SceneError(unknown[0], f"one of the sweep file's entries {', '.join(_KEYS)}")
    if not isinstance(raw.get("scene"), str) or not raw["scene"]:
        raise SceneError("scene", "the base scene's file name, relative to the sweep file",
                         raw.get("scene", ...))
    base = Path(source).parent if source is not None else Path.cwd()
    scene = (base / raw["scene"]).resolve()
    if not scene.is_file():
        raise SceneError("scene", "an existing scene file", str(scene))
    vary = raw.get("vary", {})
    if not isinstance(vary, dict):
        raise SceneError("vary", "a table of entries, each a list of values", vary)
    for entry, values in vary.items():
        if not isinstance(values, list) or not values:
            raise SceneError(f"vary.{entry}", "a non-empty list of values", values)
        if entry.strip() == "packing.seed":
            raise SceneError("vary.packing.seed", "seeds given by the sweep's own 'seeds'")
        if "." not in entry:
            raise SceneError(f"vary.{entry}", "a dotted scene entry such as packing.trials")
    common = raw.get("set", [])
    if not isinstance(common, list) or not all(isinstance(s, str) and "=" in s for s in common):
        raise SceneError("set", "a list of overrides TABLE.KEY=VALUE applied to every realisation",
                         common)
    if "seeds" in raw:
        seeds = _seeds(raw["seeds"])
    else:
        from rvegen.scene import load_scene

        seeds = [load_scene(scene, common).packing.seed]
    return SweepSpec(scene, seeds, {k.strip(): v for k, v in vary.items()}, list(common),
                     source, text)


def load_sweep(path: str | os.PathLike) -> SweepSpec:
    """Read and validate a sweep file."""
    from rvegen.scene import read_toml

    path = Path(path)
    raw, text = read_toml(path, "sweep file")
    return parse_sweep(raw, path.resolve(), text)
