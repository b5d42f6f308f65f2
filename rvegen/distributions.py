"""Particle size distributions as a powder datasheet gives them.

A :class:`SizeDistribution` draws sizes (radii) with an explicit
``numpy.random.Generator``. Supported: a fixed size; normal and lognormal,
given either by their mean and standard deviation or by the quantiles
D10/D50/D90; optionally truncated to ``[min, max]``. Quantiles may be stated
on a number basis (the default) or on a volume basis, as laser diffraction
reports them; the lognormal law is converted with the Hatch–Choate relation.
Discrete mixtures are formed one level up, by the scene's populations and their
``number_fraction``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["SizeDistribution", "fixed", "normal", "lognormal", "fit_quantiles"]

#: standard normal quantiles of the 10 %, 50 % and 90 % points
_Z = np.array([-1.2815515655446004, 0.0, 1.2815515655446004])


def ndtr(x):  # noqa: D103 - scipy loads only when a distribution is used
    from scipy.special import ndtr as _ndtr

    return _ndtr(x)


def ndtri(p):  # noqa: D103
    from scipy.special import ndtri as _ndtri

    return _ndtri(p)


@dataclass(frozen=True)
class SizeDistribution:
    """A distribution of particle radii.

    Attributes
    ----------
    kind
        ``"fixed"``, ``"normal"`` or ``"lognormal"``.
    loc, scale
        fixed: the value and 0; normal: mean and standard deviation; lognormal:
        mean and standard deviation of ``log(size)`` (number basis).
    low, high
        Truncation bounds (``0`` and ``inf`` when not truncated).
    """

    kind: str
    loc: float
    scale: float = 0.0
    low: float = 0.0
    high: float = math.inf

    def _standard(self, x: NDArray[np.float64] | float) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=np.float64)
        if self.kind == "normal":
            return (x - self.loc) / self.scale
        with np.errstate(divide="ignore"):
            return (np.log(np.maximum(x, 0.0)) - self.loc) / self.scale

    def _from_standard(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        if self.kind == "normal":
            return self.loc + self.scale * z
        return np.exp(self.loc + self.scale * z)

    def cdf_bounds(self) -> tuple[float, float]:
        """Probabilities of the untruncated law below ``low`` and below ``high``."""
        lo = float(ndtr(self._standard(self.low))) if self.low > 0 or self.kind == "normal" else 0.0
        hi = float(ndtr(self._standard(self.high))) if math.isfinite(self.high) else 1.0
        return lo, hi

    def sample(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        """Draw ``n`` radii by inverting the truncated distribution function."""
        if self.kind == "fixed":
            return np.full(n, self.loc)
        p_lo, p_hi = self.cdf_bounds()
        u = p_lo + (p_hi - p_lo) * rng.random(n)
        values = self._from_standard(ndtri(u))
        return np.clip(values, self.smallest, self.largest)

    def quantiles(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Radii below which the fractions ``p`` (by number) lie."""
        p = np.asarray(p, dtype=np.float64)
        if self.kind == "fixed":
            return np.full(p.shape, self.loc)
        p_lo, p_hi = self.cdf_bounds()
        z = ndtri(p_lo + (p_hi - p_lo) * p)
        return np.clip(self._from_standard(z), self.low, self.high)

    def quantile(self, p: float) -> float:
        """The radius below which a fraction ``p`` (by number) lies."""
        return float(self.quantiles(np.array([p]))[0])

    @property
    def smallest(self) -> float:
        """Smallest radius drawn: ``min``, or for a law unbounded below its 1e-9 quantile."""
        return self.loc if self.kind == "fixed" else max(self.low, self.quantile(1e-9))

    @property
    def largest(self) -> float:
        """Largest radius drawn: ``max``, or for an unbounded law its 1 - 1e-9 quantile.

        Draws beyond it are clipped to it, so grids and checks can rely on it.
        """
        if self.kind == "fixed":
            return self.loc
        if math.isfinite(self.high):
            return self.high
        return self.quantile(1.0 - 1e-9)

    def mean(self) -> float:
        """Number-mean radius, by quadrature of the truncated law."""
        return float(np.mean(self.quantiles((np.arange(20000) + 0.5) / 20000)))

    def describe(self) -> dict[str, float | str | None]:
        """JSON-friendly summary."""
        return {"kind": self.kind, "loc": self.loc, "scale": self.scale,
                "min": self.low, "max": self.high if math.isfinite(self.high) else None}


def fixed(radius: float) -> SizeDistribution:
    """Every particle has the same radius."""
    return SizeDistribution("fixed", float(radius))


def normal(mean: float, sigma: float, low: float = 0.0, high: float = math.inf) -> SizeDistribution:
    """Normal law of the radius, truncated to ``[low, high]``."""
    return SizeDistribution("normal", float(mean), float(sigma), float(low), float(high))


def lognormal(
    mean: float, sigma: float, low: float = 0.0, high: float = math.inf
) -> SizeDistribution:
    """Lognormal law given by the arithmetic mean and standard deviation of the radius."""
    s2 = math.log1p((sigma / mean) ** 2)
    return SizeDistribution("lognormal", math.log(mean) - 0.5 * s2, math.sqrt(s2), low, high)


def fit_quantiles(
    kind: str, d10: float, d50: float, d90: float, basis: str = "number"
) -> tuple[float, float]:
    """Location and scale of a normal or lognormal law from its D10, D50, D90.

    The three quantiles are fitted in the least-squares sense
    (``x_p = loc + scale·z_p`` for the normal law, ``log x_p`` for the
    lognormal), so a datasheet whose values are not exactly of the assumed law
    still gives the closest one.

    Notes
    -----
    Laser-diffraction datasheets give volume-weighted quantiles. For a
    lognormal law the number-weighted law has the same ``scale`` and its
    location lowered by ``3·scale²`` (Hatch & Choate, 1929).
    """
    values = np.array([d10, d50, d90], dtype=np.float64)
    if kind == "lognormal":
        values = np.log(values)
    scale = float(np.dot(_Z, values - values.mean()) / np.dot(_Z, _Z))
    loc = float(values.mean() - scale * _Z.mean())
    if basis == "volume":
        if kind != "lognormal":
            raise ValueError("volume-basis quantiles are supported for the lognormal law only")
        loc -= 3.0 * scale**2
    return loc, scale
