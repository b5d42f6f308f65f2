"""Drop-and-roll deposition driver: size draws, batches, shaking, stopping rule.

The random stream is drawn here with ``numpy.random.default_rng(seed)`` in
fixed-size batches (population, radius, drop position and perturbation
azimuth of every trial), and handed to the numba kernel; the kernel itself
draws nothing, so the same scene and seed give the same packing.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rvegen.packing import Packing
from rvegen.scene import Container, PackingSpec, Population

__all__ = ["DepositionStats", "deposit"]

BATCH = 1024
CONTACT_EPS = 1e-9
MAX_EVENTS = 400
#: speculative lanes used by default, at most
MAX_LANES = 4


@dataclass
class DepositionStats:
    """What happened during a deposition.

    Attributes
    ----------
    placed
        Spheres kept in the bed.
    rejected
        Drops whose lowest trial came to rest with its centre above the top.
    failed_trials
        Trials abandoned (more than ``MAX_EVENTS`` events, or a degenerate
        path); the sphere is then the lowest of the remaining trials.
    events
        Legs computed (falls and rolls), over all trials.
    perturbations
        Apex or crest equilibria resolved by the seeded perturbation.
    floor_rests
        Kept spheres that rest on the floor.
    seconds
        Wall-clock time of the deposition (compilation excluded when warm).
    lanes
        Drops computed at once by speculation (1: one after another).
    redone
        Spheres dropped again because a sphere kept after their speculative
        drops were computed met one of their footprints.
    """

    placed: int = 0
    rejected: int = 0
    failed_trials: int = 0
    events: int = 0
    perturbations: int = 0
    floor_rests: int = 0
    seconds: float = 0.0
    stop_reason: str = ""
    lanes: int = 1
    redone: int = 0

    def as_dict(self) -> dict[str, object]:
        """JSON-friendly copy."""
        return {k: getattr(self, k) for k in (
            "placed", "rejected", "failed_trials", "events", "perturbations",
            "floor_rests", "seconds", "stop_reason", "lanes", "redone")}


def default_stop_after(container: Container, populations: tuple[Population, ...]) -> int:
    """Consecutive rejections that end filling when the scene does not say.

    Twice the number of mean-size spheres that cover the floor: about the
    drops that land on a full top layer before one finds a hole, so the top
    surface is equally complete whatever the width of the container.
    """
    r_mean = sum(p.number_fraction * p.radius.mean() for p in populations)
    area = container.size[0] * container.size[1]
    return max(100, math.ceil(2.0 * area / (math.pi * r_mean**2)))


def _cell_size(populations: tuple[Population, ...]) -> float:
    return 2.0 * sum(p.number_fraction * p.radius.mean() for p in populations)


def _capacity_estimate(container: Container, populations: tuple[Population, ...]) -> int:
    r_mean = sum(p.number_fraction * p.radius.mean() for p in populations)
    volume = math.prod(container.size)
    return int(0.7 * volume / (4.0 / 3.0 * math.pi * r_mean**3)) + BATCH


def _phase_sequence(rng: np.random.Generator, populations: tuple[Population, ...]):
    """With counts: every sphere to drop, in a seeded random order; otherwise None."""
    if populations[0].count is None:
        return None
    counts = [int(p.count or 0) for p in populations]
    return rng.permutation(np.repeat(np.arange(len(populations)), counts))


def _draw_batch(rng: np.random.Generator, populations: tuple[Population, ...], trials: int,
                sequence: np.ndarray | None = None, start: int = 0):
    weights = np.array([p.number_fraction for p in populations])
    if sequence is not None:
        phases = np.zeros(BATCH, dtype=np.int64)
        chunk = sequence[start:start + BATCH]
        phases[: chunk.size] = chunk
    elif len(populations) > 1:
        phases = rng.choice(len(populations), size=BATCH, p=weights)
    else:
        phases = np.zeros(BATCH, dtype=np.int64)
    radii = np.empty(BATCH)
    for index, population in enumerate(populations):
        members = phases == index
        radii[members] = population.radius.sample(rng, int(members.sum()))
    drops = rng.random((BATCH, trials, 2))
    azimuths = rng.random((BATCH, trials)) * (2.0 * np.pi)
    return phases.astype(np.int64), radii, drops, azimuths


def _lanes_and_window(container: Container, populations: tuple[Population, ...], trials: int,
                      lanes: int | None) -> tuple[int, int]:
    """Speculative lanes and window; ``(1, 0)``: deposit one sphere after another.

    A speculative drop is dropped again when a sphere kept before it lands in
    its footprint (a few diameters around its path), so the window holds about
    a tenth of the footprints the floor has room for: few drops redone, and
    enough at once to keep the lanes busy. Cells narrower than 24 mean
    diameters, where a footprint could span half a period, stay sequential.
    By default, numba's thread count up to ``MAX_LANES`` (each lane keeps two
    integers per sphere).
    """
    import numba

    lanes = min(numba.get_num_threads(), MAX_LANES) if lanes is None else int(lanes)
    r_mean = sum(p.number_fraction * p.radius.mean() for p in populations)
    width = min(container.size[0], container.size[1])
    if lanes < 2 or width < 48.0 * r_mean:
        return 1, 0
    footprints = container.size[0] * container.size[1] / (250.0 * r_mean**2 * trials)
    return lanes, int(min(max(footprints, lanes), 32 * lanes))


def _lane_arrays(lanes: int, capacity: int):
    """Each lane's query stamps and buffer for ``capacity`` spheres (None when sequential)."""
    from rvegen.sequential.grid import FOUND_COLUMNS

    if lanes < 2:
        return None, None
    return (np.zeros((lanes, capacity), dtype=np.int64),
            np.zeros((lanes, capacity, FOUND_COLUMNS)))


def _stop_reason(n: int, max_particles: int, sequence: np.ndarray | None, consumed: int) -> str:
    if n >= max_particles:
        return "max_particles"
    if sequence is not None and consumed >= sequence.size:
        return "counts"
    return "rejections"


def deposit(
    container: Container,
    populations: tuple[Population, ...],
    spec: PackingSpec,
    progress: Callable[[int, int], None] | None = None,
    lanes: int | None = None,
) -> tuple[Packing, DepositionStats]:
    """Fill a periodic box by drop and roll.

    Parameters
    ----------
    container
        Box ``[0, size]``, periodic in x and y.
    populations
        Sphere populations; each drop picks one with probability
        ``number_fraction`` and draws its radius.
    spec
        ``trials`` (shaking: the lowest of ``trials`` drops is kept),
        ``rolling`` (``"exact"`` or ``"step"`` with ``step_angle``), ``seed``,
        ``max_particles`` and ``stop_after_rejections``.
    progress
        Called as ``progress(placed, rejected_in_a_row)`` after every batch.
    lanes
        Drops computed at once by speculation (default: numba's thread count, at
        most ``MAX_LANES``).
        The packing is the same whatever the number: a drop is done again
        whenever a sphere kept before it could have changed it.

    Returns
    -------
    packing, stats
        Rows of the packing are in placement order.

    Notes
    -----
    Sequential addition after Visscher & Bolsterli (1972) as described by
    Zhou, Zhang & Chen (2009); shaking keeps the lowest of ``l`` trial drops
    of the same sphere, so the size distribution is not biased. Filling rule:
    a sphere whose resting centre lies above the container height is rejected
    (a kept sphere may stick out of the top plane, which cuts it); filling
    ends after ``stop_after_rejections`` consecutive rejections, or once
    ``max_particles`` are placed. When the populations give a ``count``, exactly
    those spheres are dropped, in a seeded random order; one that is rejected is
    not dropped again, so the bed holds fewer when the box is too small.
    """
    from rvegen.sequential.grid import FOUND_COLUMNS, Grid
    from rvegen.sequential.kernel import deposit_batch, deposit_batch_parallel

    started = time.perf_counter()
    rng = np.random.default_rng(spec.seed)
    r_max = max(p.radius.largest for p in populations)
    z_max = container.size[2]
    limit = spec.max_particles or 1 << 62
    if populations[0].count is not None:
        limit = min(limit, sum(int(p.count or 0) for p in populations))
    capacity = min(_capacity_estimate(container, populations), limit)
    capacity = max(capacity, BATCH) + BATCH
    grid = Grid(container.size, _cell_size(populations), z_max + 2 * r_max, capacity, r_max)
    center = np.zeros((capacity, 3))
    radius = np.zeros(capacity)
    phase = np.zeros(capacity, dtype=np.int64)
    buf = np.zeros((capacity, FOUND_COLUMNS))
    state = np.zeros(8, dtype=np.int64)
    stop_after = spec.stop_after_rejections or default_stop_after(container, populations)
    max_particles = spec.max_particles or (1 << 62)
    sequence = _phase_sequence(rng, populations)
    consumed = 0
    step = spec.step_angle if spec.rolling == "step" else 0.0
    settings = np.array([z_max, step, MAX_EVENTS, CONTACT_EPS, stop_after, max_particles, 0.0])
    lanes, window = _lanes_and_window(container, populations, spec.trials, lanes)
    lane_counters = np.zeros((lanes, 2), dtype=np.int64)
    lane_stamps, lane_bufs = _lane_arrays(lanes, capacity)
    while True:
        if state[0] + BATCH > capacity:
            capacity = int(capacity * 1.5) + BATCH
            center = np.concatenate([center, np.zeros((capacity - center.shape[0], 3))])
            radius = np.concatenate([radius, np.zeros(capacity - radius.shape[0])])
            phase = np.concatenate([phase, np.zeros(capacity - phase.shape[0], dtype=np.int64)])
            buf = np.zeros((capacity, FOUND_COLUMNS))
            lane_stamps, lane_bufs = _lane_arrays(lanes, capacity)
        grid.reserve(capacity, BATCH)
        phases, radii, drops, azimuths = _draw_batch(rng, populations, spec.trials, sequence,
                                                     consumed)
        size = BATCH if sequence is None else min(BATCH, sequence.size - consumed)
        grid_arrays = grid.arrays()
        if lanes > 1:
            used = deposit_batch_parallel(center, radius, phase, state, grid_arrays, buf,
                                          radii[:size], phases[:size], drops[:size],
                                          azimuths[:size], settings, lane_counters, lane_stamps,
                                          lane_bufs, window)
        else:
            used = deposit_batch(center, radius, phase, state, grid_arrays, buf, radii[:size],
                                 phases[:size], drops[:size], azimuths[:size], settings)
        consumed += used
        if progress is not None:
            progress(int(state[0]), int(state[1]))
        if used < size or (sequence is not None and consumed >= sequence.size):
            break
    n = int(state[0])
    stats = DepositionStats(
        placed=n, rejected=int(state[2]), failed_trials=int(state[3]), events=int(state[4]),
        perturbations=int(state[5]), floor_rests=int(state[6]),
        seconds=time.perf_counter() - started,
        stop_reason=_stop_reason(n, max_particles, sequence, consumed), lanes=lanes,
        redone=int(state[7]))
    box = np.array([[0.0, 0.0, 0.0], list(container.size)])
    packing = Packing.spheres(center[:n].copy(), radius[:n].copy(), box,
                              periodic=container.periodic, phase=phase[:n].copy(),
                              population_names=[p.name for p in populations])
    return packing, stats
