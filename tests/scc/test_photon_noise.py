"""The photon noise's sampler (:func:`fastscc_ctrl.scc.photometry.add_photon_noise`): Poisson
counts of the right law in every regime it has (no photon by one comparison, inversion, the
bright pixels' ``Generator.poisson``), independent pixels, and counts that do not decrease with
their mean for a given stream."""

import numpy as np
import pytest
import scipy.stats

from fastscc_ctrl.scc._photon_kernels import INVERSION_LIMIT
from fastscc_ctrl.scc.photometry import add_photon_noise

#: means across the sampler's regimes: below 1 (the comparison with 1 - lambda), the inversion,
#: just below and above the inversion's limit (the bright pixels' Poisson draws)
MEANS = (0.002, 0.3, 0.999, 1.0, 2.5, 12.0, INVERSION_LIMIT - 0.5, INVERSION_LIMIT + 0.5, 80.0)
N_DRAWS = 20000


@pytest.fixture(scope="module")
def draws():
    rng = np.random.default_rng(11)
    image = np.array(MEANS)
    return np.array([add_photon_noise(image, 1.0, rng) for _ in range(N_DRAWS)])


@pytest.mark.parametrize("i", range(len(MEANS)))
def test_counts_follow_the_poisson_law(draws, i):
    # chi-square of the counts' histogram against the Poisson pmf, the tails merged into bins
    # of expected count >= 5; a correct sampler fails it with probability 1e-6 per mean
    lam, x = MEANS[i], draws[:, i]
    assert np.all(x == np.round(x)) and x.min() >= 0
    k = np.arange(int(lam + 12 * np.sqrt(lam) + 12))
    expected = scipy.stats.poisson.pmf(k, lam) * N_DRAWS
    observed = np.bincount(x.astype(int), minlength=k.size)[:k.size].astype(float)
    observed[-1] += np.sum(x >= k.size)
    expected[-1] += scipy.stats.poisson.sf(k[-1], lam) * N_DRAWS
    edges = [0]  # bins of consecutive counts, each expecting >= 5
    acc = 0.0
    for j, e in enumerate(expected):
        acc += e
        if acc >= 5:
            edges.append(j + 1)
            acc = 0.0
    edges[-1] = k.size
    obs = np.add.reduceat(observed, edges[:-1])
    exp = np.add.reduceat(expected, edges[:-1])
    if obs.size < 2:  # lambda = 0.002: 0 or >= 1 photon
        obs, exp = np.array([np.sum(x == 0), np.sum(x > 0)]), N_DRAWS * np.array([np.exp(-lam), -np.expm1(-lam)])
    stat = np.sum((obs - exp) ** 2 / exp)
    assert scipy.stats.chi2.sf(stat, obs.size - 1) > 1e-6, (lam, obs, exp)


def test_pixels_are_independent(draws):
    # the correlation of two independent pixels' counts has standard error 1 / sqrt(N):
    # |r| < 5 / sqrt(N) for every pair (probability of a false alarm ~2e-5 over 36 pairs)
    lit = draws[:, 1:]
    r = np.corrcoef(lit.T)
    off = r[~np.eye(r.shape[0], dtype=bool)]
    assert np.max(np.abs(off)) < 5 / np.sqrt(N_DRAWS)


def test_counts_do_not_decrease_with_the_mean_for_one_stream():
    # inversion: the count is a non-decreasing function of its mean for a fixed variate, so the
    # same stream on a brighter image never gives fewer photons, and a change at rounding level
    # changes (almost) nothing: paired loops share their noise
    image = np.random.default_rng(0).uniform(0, 3e-6, (64, 64)) ** 2 * 1e6  # means 0 .. 9
    a = add_photon_noise(image, 1e6, np.random.default_rng(3))
    b = add_photon_noise(image * 1.01, 1e6, np.random.default_rng(3))
    c = add_photon_noise(image * (1 + 1e-12), 1e6, np.random.default_rng(3))
    assert np.all(b >= a) and np.any(b > a)
    assert np.array_equal(a, c)


def test_zero_negative_and_bad_images():
    rng = np.random.default_rng(1)
    assert np.array_equal(add_photon_noise(np.array([0.0, -1.0, -1e-9]), 1e6, rng), np.zeros(3))
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match="finite"):
            add_photon_noise(np.array([1e-6, bad]), 1e6, rng)
    with pytest.raises(ValueError, match="Generator"):
        add_photon_noise(np.ones(2), 1.0, None)
