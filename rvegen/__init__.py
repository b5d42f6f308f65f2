"""rvegen: representative volume elements of particle packings.

The Python API mirrors the command line::

    import rvegen
    scene = rvegen.load_scene("examples/powder_bed.toml")
    result = rvegen.pack(scene)            # PackResult: .packing, .stats
    metrics = rvegen.measure(result.packing, scene)
    result.packing.save("packing.npz")
    same = rvegen.load_packing("packing.npz")
    print(rvegen.certify(same).summary())

Importing rvegen loads neither numba nor any mesher: the kernels compile (or
load from their cache) the first time a stage needs them.
"""

from rvegen._version import __version__
from rvegen.errors import InputError, RvegenError, SceneError, StageError
from rvegen.packing import Packing, load_packing, save_packing
from rvegen.pipeline import PackResult, measure, pack, run
from rvegen.scene import Scene, load_scene

__all__ = [
    "__version__",
    "Packing", "load_packing", "save_packing",
    "Scene", "load_scene",
    "PackResult", "pack", "measure", "run", "certify", "sweep",
    "RvegenError", "SceneError", "InputError", "StageError",
]


def certify(packing: Packing, **options):  # noqa: ANN201 - returns verify.Certificate
    """Independent certificate of a packing (:func:`rvegen.verify.certify`)."""
    from rvegen.verify import certify as _certify

    return _certify(packing, **options)


def sweep(path, out, **options):  # noqa: ANN001, ANN201 - returns a pandas DataFrame
    """Run a sweep file on Dask; ``results.csv`` as a DataFrame (:func:`rvegen.sweep.engine.sweep`)."""
    from rvegen.sweep.engine import sweep as _sweep

    return _sweep(path, out, **options)
