"""What the optimiser's tests share: bodies to pack, and the certificate the optimiser did not write."""

import numpy as np

from rvegen.optimize.model import Bodies
from rvegen.optimize.solver import to_packing
from rvegen.verify import certify_bodies


def bodies_to_pack(kind, dims, periodic=(False, False, False)):
    """Bodies of one population, their phases, and ``certify(layout) -> (ok, failures)`` by
    :func:`rvegen.verify.certify_bodies` (the callback the optimiser keeps a layout by)."""
    bodies = Bodies.build(np.asarray(kind), np.asarray(dims, dtype=float), 0.1)
    phase = np.zeros(bodies.n, dtype=np.int64)

    def certify(layout):
        c = certify_bodies(to_packing(bodies, layout, phase, ["all"], periodic=periodic))
        return c.ok, "; ".join(c.failures)

    return bodies, phase, certify
