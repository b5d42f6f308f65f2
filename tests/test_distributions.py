"""Size distributions against their defining properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from rvegen import distributions


def test_fixed():
    law = distributions.fixed(1.5)
    assert np.all(law.sample(np.random.default_rng(0), 10) == 1.5)
    assert law.mean() == law.largest == law.smallest == 1.5


def test_lognormal_by_mean_and_sigma():
    law = distributions.lognormal(2.0, 0.5)
    draws = law.sample(np.random.default_rng(1), 400_000)
    assert draws.mean() == pytest.approx(2.0, rel=5e-3)
    assert draws.std() == pytest.approx(0.5, rel=1e-2)
    assert law.mean() == pytest.approx(2.0, rel=1e-3)


def test_truncated_normal_stays_in_bounds_and_matches_scipy():
    law = distributions.normal(1.0, 0.2, 0.9, 1.3)
    draws = law.sample(np.random.default_rng(2), 200_000)
    assert draws.min() >= 0.9 and draws.max() <= 1.3
    reference = stats.truncnorm((0.9 - 1.0) / 0.2, (1.3 - 1.0) / 0.2, loc=1.0, scale=0.2)
    assert draws.mean() == pytest.approx(reference.mean(), rel=2e-3)
    assert law.mean() == pytest.approx(reference.mean(), rel=1e-4)
    assert law.largest == 1.3


def test_quantile_fit_is_exact_for_lognormal_values():
    mu, sigma = math.log(30.0), 0.4
    d = [math.exp(mu + sigma * z) for z in (-1.2815515655446004, 0.0, 1.2815515655446004)]
    loc, scale = distributions.fit_quantiles("lognormal", *d)
    assert loc == pytest.approx(mu) and scale == pytest.approx(sigma)


def test_volume_basis_is_hatch_choate():
    d = [15.0, 30.0, 60.0]
    loc_n, scale_n = distributions.fit_quantiles("lognormal", *d, basis="number")
    loc_v, scale_v = distributions.fit_quantiles("lognormal", *d, basis="volume")
    assert scale_v == scale_n and loc_v == pytest.approx(loc_n - 3 * scale_n**2)
    # check by sampling: the volume-weighted median of the number law is d50
    law = distributions.SizeDistribution("lognormal", loc_v, scale_v)
    x = np.sort(law.sample(np.random.default_rng(3), 400_000))
    weights = np.cumsum(x**3) / np.sum(x**3)
    assert x[np.searchsorted(weights, 0.5)] == pytest.approx(30.0, rel=0.03)
    with pytest.raises(ValueError):
        distributions.fit_quantiles("normal", *d, basis="volume")
