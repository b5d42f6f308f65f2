"""Replace the mesh elements of many gmsh entities at once.

gmsh's ``addElementsByType`` looks each node up in the model's node cache and
then destroys the cache, so the next call rebuilds it from every node of the
model: replacing the triangles of ``k`` surfaces costs ``k`` times the model's
nodes (the convex flips of a 9,961-sphere gap bed: 705 s of a 1,131 s mesh;
3,200 spheres: 12 ms per surface against 0.24 ms for 200). A partial MSH 4.1
file that holds only an ``$Elements`` section, naming existing entities and
nodes, is read by ``gmsh.merge`` with one cache for all of them; its elements
are added to those entities, whose old elements are removed first
(``removeElements`` is cheap). The reader does not refresh the model's node and
element caches, so they are rebuilt once after it. The file is binary: written as
text, formatting its rows took 2.2 s for the 636,850 triangles of 200 spheres,
against 0.37 s for the whole replacement now.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["replace_elements"]

#: below this many entities the API's calls are cheaper than a file
_BY_FILE = 16


def replace_elements(gmsh: Any, dim: int, element_type: int,
                     blocks: Sequence[tuple[int, NDArray[Any] | None, NDArray[Any]]]) -> None:
    """Give each entity ``(tag, element tags or None for new ones, node tags (m, k))`` of
    dimension ``dim`` these elements of gmsh type ``element_type`` in place of its own."""
    for entity, _, _ in blocks:
        gmsh.model.mesh.removeElements(dim, int(entity))
    blocks = [(int(t), tags, np.asarray(nodes, dtype=np.int64).reshape(len(nodes), -1))
              for t, tags, nodes in blocks if len(nodes)]
    if not blocks:
        return
    if len(blocks) < _BY_FILE:
        for entity, tags, nodes in blocks:
            gmsh.model.mesh.addElementsByType(entity, element_type,
                                              [] if tags is None else np.asarray(tags).tolist(),
                                              nodes.ravel().tolist())
        return
    first = int(gmsh.model.mesh.getMaxElementTag()) + 1
    numbered = []
    for entity, tags, nodes in blocks:
        if tags is None:
            tags = np.arange(first, first + len(nodes), dtype=np.int64)
            first += len(nodes)
        numbered.append((entity, np.asarray(tags, dtype=np.int64), nodes))
    every = np.concatenate([tags for _, tags, _ in numbered])
    handle, path = tempfile.mkstemp(prefix="rvegen-elements-", suffix=".msh")
    try:
        # binary MSH 4.1 (native byte order, as the integer 1 after the header says):
        # formatting the element rows as text took most of the time of a replacement
        with os.fdopen(handle, "wb") as out:
            out.write(b"$MeshFormat\n4.1 1 8\n")
            out.write(np.array([1], dtype=np.intc).tobytes())
            out.write(b"\n$EndMeshFormat\n$Elements\n")
            out.write(np.array([len(numbered), len(every), int(every.min()), int(every.max())],
                               dtype=np.uint64).tobytes())
            for entity, tags, nodes in numbered:
                out.write(np.array([dim, entity, element_type], dtype=np.intc).tobytes())
                out.write(np.array([len(tags)], dtype=np.uint64).tobytes())
                out.write(np.ascontiguousarray(np.c_[tags, nodes], dtype=np.uint64).tobytes())
            out.write(b"\n$EndElements\n")
        gmsh.merge(path)
    finally:
        os.remove(path)
    # the reader leaves the model's caches as they were before its elements came in: a
    # lookup by tag then misses them ("Unknown element", seed 100 of the robustness study)
    gmsh.model.mesh.rebuildNodeCache(False)
    gmsh.model.mesh.rebuildElementCache(False)
