"""Per-mode AR(1) + white-noise identification by exact Gaussian maximum likelihood.

Oracles independent of :mod:`fastscc_ctrl.identify`: the dense multivariate-normal density of
a short record (the Kalman prediction-error decomposition must equal it), the likelihood at
the true parameters (the maximum can only be higher), the truth of simulated records (the
estimates' z-scores), and the true residual of the controller built on the fitted model
against the limit of any causal controller.
"""

import numpy as np
import pytest
import scipy.signal
import scipy.stats

from fastscc_ctrl import LoopModel, Plant
from fastscc_ctrl.identify import _full, fit_ar1_noise
from fastscc_ctrl.limits import ar1_limit, ar1_optimal_controller

PLANT = Plant(0.004, 0.001)


def _records(pole, r, n, seed):
    q = 1 - pole ** 2
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((n + 4000, pole.size)) * np.sqrt(q)
    phi = np.stack([scipy.signal.lfilter([1.0], [1.0, -p], w[:, j]) for j, p in enumerate(pole)], axis=1)[4000:]
    return phi + rng.standard_normal(phi.shape) * np.sqrt(r), q


def test_kalman_likelihood_equals_the_dense_gaussian_density():
    rng = np.random.default_rng(2)
    y = rng.standard_normal((40, 3))
    p, q, r = np.array([0.3, 0.9, -0.5]), np.array([0.5, 0.1, 2.0]), np.array([0.2, 1.0, 0.01])
    got = _full(y, p, np.log(q), np.log(r))
    lag = np.abs(np.subtract.outer(np.arange(40), np.arange(40)))
    for j in range(3):
        cov = q[j] * p[j] ** lag / (1 - p[j] ** 2) + r[j] * np.eye(40)
        want = scipy.stats.multivariate_normal(np.zeros(40), cov).logpdf(y[:, j])
        assert got[j] == pytest.approx(want, rel=1e-10)


def test_fit_on_a_case_with_a_known_answer():
    # 60 modes: poles 0.9-0.999 x SNR 0.01-100, 4,000 frames
    pole = np.repeat(1 - np.geomspace(0.1, 0.001, 6), 10)
    r = 1 / np.tile(np.geomspace(0.01, 100, 10), 6)
    y, q = _records(pole, r, 4000, seed=1)
    fit = fit_ar1_noise(y)
    # the maximum of the likelihood is at least its value at the truth (the fit's own
    # likelihood routine is checked above against the dense density)
    at_truth = _full(y - y.mean(axis=0), pole, np.log(q), np.log(r))
    assert np.all(fit.loglik >= at_truth - 1e-6 * np.abs(at_truth))
    # z-scores of the pole where the record holds >= 100 correlation times (N (1 - p) >= 100:
    # the asymptotic normality of the MLE applies): |z| > 3.5 has probability 4.7e-4 each, so
    # with at most 30 such modes none should exceed it (a chance failure below 2 %)
    well = 4000 * (1 - pole) >= 100
    z = (fit.pole - pole) / fit.pole_se
    assert well.sum() >= 20 and np.all(np.abs(z[well]) < 3.5)
    # the controller of the fitted model, judged by the truth against the limit (what any
    # causal controller could reach): where the record determines the model (the modes above),
    # within 5 % summed and 15 % for every mode; where it does not (a few correlation times of
    # a faint mode: the likelihood itself prefers white noise there), never worse than the open
    # loop, whose frame residual is the unit variance
    f = (np.arange(40000) + 0.5) * PLANT.nyquist_hz / 40000
    s_phi = 2 * PLANT.ts * q[:, None] / np.abs(1 - pole[:, None] * PLANT.zinv(f)) ** 2
    loop = LoopModel(PLANT, ar1_optimal_controller(PLANT, fit.pole, fit.q, fit.r))
    true = (np.sum(s_phi * np.abs(loop.h_rej(f)) ** 2, axis=1)
            + 2 * PLANT.ts * r * np.sum(np.abs(loop.h_n(f)) ** 2, axis=1)) * (f[1] - f[0])
    limit = ar1_limit(PLANT, pole, q, r)
    assert true[well].sum() <= 1.05 * limit[well].sum()
    assert np.all(true[well] <= 1.15 * limit[well])
    assert np.all(true <= 1.0)


def test_refusals():
    with pytest.raises(ValueError, match="at least 64 frames"):
        fit_ar1_noise(np.ones((10, 2)))
    with pytest.raises(ValueError, match="constant mode"):
        fit_ar1_noise(np.c_[np.random.default_rng(0).standard_normal(100), np.zeros(100)])
