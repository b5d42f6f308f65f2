"""The packed layout every stage hands on: :class:`Packing` and ``packing.npz``.

The file layout is a public contract (``docs/formats.md``):

=============  ===========  ==================================================
key            shape        meaning
=============  ===========  ==================================================
``box``        (2, 3)       lower and upper corners of the container
``periodic``   (3,) bool    periodic axes
``kind``       (N,) int     0 sphere, 1 ellipsoid, 2 truncated cone
``center``     (N, 3)       centre (cone: midpoint of its axis)
``rotation``   (N, 3, 3)    body-to-world rotation matrix
``dims``       (N, 3)       sphere (r, r, r); ellipsoid (a, b, c); cone
                            (r_bottom, r_top, height), axis along body z
``phase``      (N,) int     index of the particle's population in the scene
=============  ===========  ==================================================

Extra keys may be stored (``extras``); they never change the meaning of these.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvegen.errors import InputError

__all__ = ["Packing", "SPHERE", "ELLIPSOID", "TRUNCATED_CONE", "load_packing", "save_packing"]

SPHERE = 0
ELLIPSOID = 1
TRUNCATED_CONE = 2

#: the largest coordinate or size accepted: distances squared stay finite in double precision
_LARGEST = 1e100

_REQUIRED = ("box", "periodic", "kind", "center", "rotation", "dims", "phase")


@dataclass
class Packing:
    """Particles placed in a container.

    Attributes
    ----------
    box
        ``(2, 3)`` lower and upper corners of the container.
    periodic
        ``(3,)`` booleans, the periodic axes.
    kind
        ``(N,)`` particle kinds: 0 sphere, 1 ellipsoid, 2 truncated cone.
    center
        ``(N, 3)`` centres.
    rotation
        ``(N, 3, 3)`` body-to-world rotations.
    dims
        ``(N, 3)`` shape parameters (see the module docstring).
    phase
        ``(N,)`` population index of each particle.
    population_names
        Names of the populations, indexed by ``phase``.
    extras
        Further arrays saved alongside (for example ``order`` or solver data).

    Examples
    --------
    >>> import numpy as np
    >>> p = Packing.spheres(np.array([[1.0, 1.0, 1.0]]), np.array([1.0]),
    ...                     box=np.array([[0, 0, 0], [4, 4, 4.0]]))
    >>> p.n, float(p.radius[0])
    (1, 1.0)
    """

    box: NDArray[np.float64]
    periodic: NDArray[np.bool_]
    kind: NDArray[np.int64]
    center: NDArray[np.float64]
    rotation: NDArray[np.float64]
    dims: NDArray[np.float64]
    phase: NDArray[np.int64]
    population_names: list[str] = field(default_factory=list)
    extras: dict[str, NDArray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.box = np.asarray(self.box, dtype=np.float64).reshape(2, 3)
        self.periodic = np.asarray(self.periodic, dtype=bool).reshape(3)
        self.center = np.asarray(self.center, dtype=np.float64).reshape(-1, 3)
        n = self.center.shape[0]
        self.kind = np.asarray(self.kind, dtype=np.int64).reshape(n)
        self.rotation = np.asarray(self.rotation, dtype=np.float64).reshape(n, 3, 3)
        self.dims = np.asarray(self.dims, dtype=np.float64).reshape(n, 3)
        self.phase = np.asarray(self.phase, dtype=np.int64).reshape(n)

    @classmethod
    def spheres(
        cls,
        center: NDArray[np.float64],
        radius: NDArray[np.float64],
        box: NDArray[np.float64],
        periodic: tuple[bool, bool, bool] | NDArray[np.bool_] = (False, False, False),
        phase: NDArray[np.int64] | None = None,
        population_names: list[str] | None = None,
    ) -> Packing:
        """Build a packing of spheres from centres and radii."""
        center = np.asarray(center, dtype=np.float64).reshape(-1, 3)
        radius = np.asarray(radius, dtype=np.float64).reshape(-1)
        n = center.shape[0]
        if phase is None:
            phase = np.zeros(n, dtype=np.int64)
        return cls(
            box=np.asarray(box, dtype=np.float64),
            periodic=np.asarray(periodic, dtype=bool),
            kind=np.full(n, SPHERE, dtype=np.int64),
            center=center,
            rotation=np.broadcast_to(np.eye(3), (n, 3, 3)).copy(),
            dims=np.repeat(radius[:, None], 3, axis=1),
            phase=np.asarray(phase, dtype=np.int64),
            population_names=list(population_names or []),
        )

    @property
    def n(self) -> int:
        """Number of particles."""
        return int(self.center.shape[0])

    @property
    def size(self) -> NDArray[np.float64]:
        """Edge lengths of the container."""
        return self.box[1] - self.box[0]

    @property
    def is_spheres(self) -> bool:
        """True when every particle is a sphere."""
        return bool(np.all(self.kind == SPHERE))

    @property
    def is_bodies(self) -> bool:
        """True for a packing of convex bodies in a closed box rather than a bed of spheres:
        it holds a non-sphere, or it is optimised (extra ``box_volume``)."""
        return not self.is_spheres or "box_volume" in self.extras

    @property
    def radius(self) -> NDArray[np.float64]:
        """Sphere radii (``dims[:, 0]``); only meaningful for spheres."""
        return self.dims[:, 0]

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``packing.npz`` atomically; see :func:`save_packing`."""
        return save_packing(self, path)


def save_packing(packing: Packing, path: str | os.PathLike) -> Path:
    """Write a packing to ``path`` (``.npz``) atomically.

    The file is written to a temporary name in the same folder and renamed,
    so a reader never sees a half-written file and a failure keeps the old one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, NDArray] = {
        "box": packing.box,
        "periodic": packing.periodic,
        "kind": packing.kind,
        "center": packing.center,
        "rotation": packing.rotation,
        "dims": packing.dims,
        "phase": packing.phase,
        "population_names": np.array(json.dumps(packing.population_names)),
    }
    for key, value in packing.extras.items():
        if key in arrays:
            raise ValueError(f"extra key {key!r} would shadow a contract key")
        arrays[key] = np.asarray(value)
    from rvegen.io import atomic_open

    with atomic_open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)  # type: ignore[arg-type]
    return path


def _check_shape(key: str, value: NDArray, shape: tuple[int | None, ...]) -> None:
    ok = value.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, value.shape))
    if not ok:
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"packing key '{key}': expected shape {want}, got {value.shape}")


def load_packing(path: str | os.PathLike) -> Packing:
    """Read a ``packing.npz``; a missing or malformed key is an :class:`InputError`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"packing file '{path}' does not exist")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # zipfile, pickle or format errors
        raise InputError(f"packing file '{path}' is not a readable .npz: {exc}") from exc
    with data:
        for key in _REQUIRED:
            if key not in data.files:
                raise InputError(f"packing file '{path}': missing key '{key}'")
        arrays = {}
        for key in data.files:
            try:
                arrays[key] = data[key]
            except Exception as exc:  # object arrays (pickles), corrupt members
                raise InputError(f"packing file '{path}': key '{key}' is not a plain numeric "
                                 f"array ({exc})") from exc
    for key in _REQUIRED:
        kind = arrays[key].dtype.kind
        want = {"periodic": "b", "kind": "iu", "phase": "iu"}.get(key, "fiu")
        if kind not in want:
            expected = {"b": "booleans", "iu": "integers"}.get(want, "numbers")
            raise InputError(f"packing key '{key}': expected {expected}, got an array of "
                             f"dtype {arrays[key].dtype}")
    n = arrays["center"].shape[0] if arrays["center"].ndim == 2 else -1
    _check_shape("box", arrays["box"], (2, 3))
    _check_shape("periodic", arrays["periodic"], (3,))
    _check_shape("center", arrays["center"], (None, 3))
    _check_shape("kind", arrays["kind"], (n,))
    _check_shape("rotation", arrays["rotation"], (n, 3, 3))
    _check_shape("dims", arrays["dims"], (n, 3))
    _check_shape("phase", arrays["phase"], (n,))
    for key in ("box", "center", "rotation", "dims"):
        if not np.all(np.isfinite(arrays[key])):
            raise InputError(f"packing key '{key}': expected finite numbers, found NaN or inf")
        if arrays[key].size and float(np.max(np.abs(arrays[key]))) > _LARGEST:
            raise InputError(f"packing key '{key}': expected magnitudes below {_LARGEST:g} "
                             "(their squares must stay finite), found "
                             f"{float(np.max(np.abs(arrays[key]))):g}")
    if not np.all(arrays["box"][1] > arrays["box"][0]):
        raise InputError("packing key 'box': expected the lower corner then the upper corner, "
                         f"with positive edges; got {arrays['box'].tolist()}")
    if not np.all(np.isin(arrays["kind"], (SPHERE, ELLIPSOID, TRUNCATED_CONE))):
        raise InputError("packing key 'kind': expected 0 (sphere), 1 (ellipsoid) or 2 (cone)")
    if n > 0:
        dims, kinds = arrays["dims"], arrays["kind"]
        cone = kinds == TRUNCATED_CONE
        bad = np.any(dims <= 0, axis=1) & ~cone
        bad |= cone & ((dims[:, 2] <= 0) | (np.minimum(dims[:, 0], dims[:, 1]) < 0)
                       | (np.maximum(dims[:, 0], dims[:, 1]) <= 0))
        if np.any(bad):
            raise InputError("packing key 'dims': expected positive dimensions (a cone's "
                             f"smaller base may be 0); particle {int(np.argmax(bad))} has "
                             f"{dims[int(np.argmax(bad))].tolist()}")
        rotations = arrays["rotation"]
        error = np.abs(np.einsum("nij,nkj->nik", rotations, rotations) - np.eye(3)).max(axis=(1, 2))
        if np.any(error > 1e-6) or np.any(np.linalg.det(rotations) < 0):
            k = int(np.argmax(error))
            raise InputError(f"packing key 'rotation': expected proper rotation matrices; "
                             f"particle {k}'s is not orthonormal (error {error[k]:.2g}) or mirrors")
        if np.any(arrays["phase"] < 0):
            raise InputError("packing key 'phase': expected population indices >= 0")
    names: Any = []
    if "population_names" in arrays:
        raw = arrays.pop("population_names")
        try:
            names = json.loads(str(raw)) if raw.dtype.kind in "US" and raw.ndim == 0 else None
        except ValueError:
            names = None
        if not isinstance(names, list) or not all(isinstance(v, str) and v for v in names):
            raise InputError("packing key 'population_names': expected a JSON list of non-empty "
                             f"names, got {str(raw)[:80]!r}")
        if n > 0 and names and int(arrays["phase"].max()) >= len(names):
            raise InputError(f"packing key 'phase': population {int(arrays['phase'].max())} has "
                             f"no name in 'population_names' ({len(names)} names)")
    extras = {k: v for k, v in arrays.items() if k not in _REQUIRED}
    return Packing(
        box=arrays["box"],
        periodic=arrays["periodic"],
        kind=arrays["kind"],
        center=arrays["center"],
        rotation=arrays["rotation"],
        dims=arrays["dims"],
        phase=arrays["phase"],
        population_names=names,
        extras=extras,
    )

