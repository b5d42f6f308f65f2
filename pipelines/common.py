"""Helpers the studies share: scenes in code, seeded repeats, summaries, output paths."""

from __future__ import annotations

import json
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
FIGURES = DOCS / "figures"
DATA = DOCS / "data"


def bed_scene(size, populations, **packing) -> dict[str, Any]:
    """Raw tables of a drop-and-roll scene."""
    return {"container": {"size": [float(s) for s in size], "periodic": [True, True, False]},
            "population": populations,
            "packing": {"method": "drop", **packing}}


def monosize(radius: float = 1.0) -> list[dict[str, Any]]:
    """One population of equal spheres."""
    return [{"name": "mono", "radius": radius}]


def bimodal(n_large: float, n_small: float, r_large: float = 2.0, r_small: float = 1.0):
    """Two populations mixed by number (the paper's n1:n2)."""
    return [{"name": "large", "radius": r_large, "number_fraction": n_large},
            {"name": "small", "radius": r_small, "number_fraction": n_small}]


def pack_once(raw: dict[str, Any], lanes: int = 1):
    """Pack a raw scene on ``lanes`` speculative lanes (default one core); (packing, stats, seconds)."""
    from rvegen.scene import parse_scene
    from rvegen.sequential.deposition import deposit

    scene = parse_scene(raw)
    started = time.perf_counter()
    packing, stats = deposit(scene.container, scene.populations, scene.packing, lanes=lanes)
    return packing, stats, time.perf_counter() - started


def warm_up() -> None:
    """Compile (or load) the kernels before anything is timed."""
    pack_once(bed_scene((10, 10, 6), monosize(), seed=0))
    pack_once(bed_scene((50, 50, 3), monosize(), seed=0), lanes=2)
    pack_once(bed_scene((10, 10, 6), monosize(), seed=0, rolling="step", step_angle=0.1))


def mean_sd(values) -> tuple[float, float]:
    """Mean and sample standard deviation."""
    values = list(values)
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else 0.0)


def machine() -> dict[str, str]:
    """Where a study ran."""
    import numba

    return {"python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "machine": platform.machine(),
            "processor": platform.processor() or "unknown"}


def load_json(name: str) -> Any:
    """A study's numbers from docs/data/NAME.json (to redraw without rerunning)."""
    return json.loads((DATA / f"{name}.json").read_text())


def save_json(name: str, data: Any) -> Path:
    """Write a study's numbers to docs/data/NAME.json."""
    DATA.mkdir(parents=True, exist_ok=True)
    path = DATA / f"{name}.json"
    path.write_text(json.dumps(data, indent=1) + "\n")
    return path


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:start -->", f"<!-- {name}:end -->"


def write_section(page: Path, name: str, body: str) -> None:
    """Put ``body`` between the page's ``<!-- NAME:start -->`` and ``<!-- NAME:end -->``
    markers (appended at the end, markers and all, when the page has none)."""
    start, end = _markers(name)
    text = page.read_text()
    block = start + "\n" + body + "\n" + end
    if start in text:
        head, rest = text.split(start, 1)
        text = head + block + rest.split(end, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    page.write_text(text)


def kept_section(page: Path, name: str) -> str:
    """The page's NAME section, markers included ("" when it has none): for a study that
    rewrites a whole page that another study writes a section of."""
    start, end = _markers(name)
    text = page.read_text() if page.is_file() else ""
    if start not in text:
        return ""
    return start + text.split(start, 1)[1].split(end, 1)[0] + end
