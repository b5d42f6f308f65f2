"""A bed of placed spheres that single spheres can be dropped on, one at a time.

:func:`rvegen.sequential.deposition.deposit` fills a container in batches;
:class:`Bed` exposes the same kernel for controlled experiments: hand-built
supports, a drop at a chosen point, degenerate configurations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rvegen.packing import Packing

__all__ = ["Bed", "Drop"]

_STATUS = {0: "rest", 1: "floor", 2: "too_many_events", 3: "degenerate"}


@dataclass(frozen=True)
class Drop:
    """Where a dropped sphere came to rest, and how."""

    center: NDArray[np.float64]
    radius: float
    status: str
    events: int
    perturbations: int

    @property
    def ok(self) -> bool:
        """True when the sphere came to rest (on supports or on the floor)."""
        return self.status in ("rest", "floor")


class Bed:
    """Spheres in the periodic box ``[0, size]`` (periodic in x and y).

    Parameters
    ----------
    size
        Box edges; ``size[2]`` is the container height.
    cell
        Edge of the neighbour grid's cells (about one mean diameter).
    r_max
        Largest radius that will be added or dropped.

    Examples
    --------
    >>> bed = Bed((10.0, 10.0, 10.0), cell=2.0, r_max=1.0)
    >>> first = bed.drop(5.0, 5.0, 1.0)
    >>> first.status, float(first.center[2])
    ('floor', 1.0)
    >>> bed.add(first.center, 1.0)
    >>> second = bed.drop(5.0, 5.0, 1.0, azimuth=0.0)   # exactly over the apex
    >>> second.ok
    True
    """

    def __init__(self, size: tuple[float, float, float], cell: float, r_max: float,
                 capacity: int = 1024):
        from rvegen.sequential.grid import FOUND_COLUMNS, Grid

        self.size: tuple[float, float, float] = (float(size[0]), float(size[1]), float(size[2]))
        self.r_max = float(r_max)
        self.grid = Grid(self.size, cell, self.size[2] + 2 * r_max, capacity, r_max)
        self.center = np.zeros((capacity, 3))
        self.radius = np.zeros(capacity)
        self.n = 0
        self.top = 0.0
        self.buf = np.zeros((capacity, FOUND_COLUMNS))

    def add(self, center: NDArray[np.float64], radius: float) -> None:
        """Place a sphere as it is (the caller vouches that it is valid)."""
        from rvegen.sequential.grid import FOUND_COLUMNS, grid_insert

        if radius > self.r_max:
            raise ValueError(f"radius {radius} exceeds the bed's r_max {self.r_max}")
        if self.n == self.radius.size:
            capacity = 2 * self.n
            self.center = np.concatenate([self.center, np.zeros((self.n, 3))])
            self.radius = np.concatenate([self.radius, np.zeros(self.n)])
            self.buf = np.zeros((capacity, FOUND_COLUMNS))
        self.grid.reserve(self.radius.size, 1)
        c = np.array(center, dtype=np.float64)
        c[0] %= self.size[0]
        c[1] %= self.size[1]
        self.center[self.n] = c
        self.radius[self.n] = radius
        g = self.grid
        grid_insert(self.n, c, float(radius), g.params, g.shape, g.head, g.entries, g.counters)
        self.n += 1
        self.top = max(self.top, c[2] + radius)

    def drop(self, x: float, y: float, radius: float, azimuth: float = 0.0,
             rolling: str = "exact", step_angle: float = 0.01, max_events: int = 400) -> Drop:
        """Drop a sphere at ``(x, y)``; the bed is not changed (see :meth:`add`).

        ``azimuth`` is the direction taken from an apex or crest equilibrium.
        """
        from rvegen.sequential.deposition import CONTACT_EPS
        from rvegen.sequential.kernel import drop_trial

        if radius > self.r_max:
            raise ValueError(f"radius {radius} exceeds the bed's r_max {self.r_max}")
        out = np.zeros(3)
        counts = np.zeros(2, dtype=np.int64)
        step = step_angle if rolling == "step" else 0.0
        z_start = max(self.top, radius) + radius + 1e-9 * radius
        status = drop_trial(float(x) % self.size[0], float(y) % self.size[1], float(radius),
                            float(azimuth), z_start, self.grid.arrays(),
                            self.buf, step, max_events, CONTACT_EPS * radius, out, counts)
        return Drop(out.copy(), float(radius), _STATUS[int(status)], int(counts[0]),
                    int(counts[1]))

    def packing(self) -> Packing:
        """The placed spheres as a :class:`~rvegen.packing.Packing`."""
        box = np.array([[0.0, 0.0, 0.0], list(self.size)])
        return Packing.spheres(self.center[: self.n].copy(), self.radius[: self.n].copy(), box,
                               periodic=(True, True, False))
