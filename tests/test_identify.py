"""Per-mode AR(n) + white-noise identification by exact Gaussian maximum likelihood.

Oracles independent of :mod:`fastscc_ctrl.identify`: the dense multivariate-normal density of a
short record whose autocovariances come from a long impulse response (the likelihood's
innovations-plus-correction form must equal it), the likelihood at the true parameters (the
maximum can only be higher), the truth of simulated records (the estimates' z-scores), the
order of known AR(1) and AR(2) modes, and the uniformity of the cumulative-periodogram test's
p-values under the true model.
"""

import numpy as np
import pytest
import scipy.signal
import scipy.stats

import fastscc_ctrl.identify as identify
from fastscc_ctrl.identify import (ARNoiseModel, cumulative_periodogram_test, fit_ar_noise,
                                   log_likelihood)


def ar_records(coef, q, r, n, seed, burn=4000):
    """Records of AR(n) (rows of ``coef``) with driving variance q plus white noise r."""
    rng = np.random.default_rng(seed)
    coef = np.atleast_2d(coef)
    w = rng.standard_normal((n + burn, coef.shape[0])) * np.sqrt(q)
    phi = np.stack([scipy.signal.lfilter([1.0], np.r_[1.0, -c], w[:, j]) for j, c in enumerate(coef)],
                   axis=1)[burn:]
    return phi + rng.standard_normal(phi.shape) * np.sqrt(r)


def _dense_logpdf(y, coef, q, r):
    n = y.size
    h = scipy.signal.lfilter([1.0], np.r_[1.0, -coef], np.r_[1.0, np.zeros(20000)])
    gamma = q * np.array([h[:h.size - k] @ h[k:] for k in range(n)])
    lag = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    return scipy.stats.multivariate_normal(np.zeros(n), gamma[lag] + r * np.eye(n)).logpdf(y)


@pytest.mark.parametrize("n_frames, n_cols, fast_only", [(60, 5, False), (60, 300, False), (200, 140, True)])
def test_exact_likelihood_equals_the_dense_gaussian_density(n_frames, n_cols, fast_only):
    # the compiled recursion (fastscc_ctrl._compiled): a few columns, many columns on threads,
    # and fast modes only, whose U columns decay below U_FLOOR within the record (the
    # innovations-only rest of the recursion)
    rng = np.random.default_rng(2)
    y = rng.standard_normal((n_frames, n_cols))
    coef = np.array([[0.3, 0.0], [0.9, 0.0], [1.6, -0.8], [0.5, 0.3], [-1.2, -0.9]])
    q = np.array([0.5, 0.1, 2.0, 0.3, 1.0])
    r = np.array([0.2, 1.0, 0.01, 1e-3, 4.0])
    pick = np.zeros(n_cols, int) if fast_only else np.arange(n_cols) % 5
    got = log_likelihood(y, coef[pick], q[pick], r[pick])
    for j in range(0, n_cols, max(1, n_cols // 12)):
        k = pick[j]
        assert got[j] == pytest.approx(_dense_logpdf(y[:, j], coef[k], q[k], r[k]), rel=1e-10)
    # an AR(1) written with one coefficient is the same model
    np.testing.assert_allclose(log_likelihood(y[:, :2], coef[pick[:2], :1], q[pick[:2]], r[pick[:2]]), got[:2],
                               rtol=1e-12)


def test_exact_likelihood_of_a_third_order_model():
    # orders above 2 run the general compiled kernel (fastscc_ctrl._compiled._sums) and the
    # general Riccati doubling: the same dense density
    rng = np.random.default_rng(6)
    y = rng.standard_normal((80, 3))
    coef = np.array([[0.5, 0.2, -0.1], [1.2, -0.5, 0.1], [0.1, 0.0, 0.6]])
    q, r = np.array([0.4, 1.0, 0.2]), np.array([0.3, 0.05, 2.0])
    got = log_likelihood(y, coef, q, r)
    for j in range(3):
        assert got[j] == pytest.approx(_dense_logpdf(y[:, j], coef[j], q[j], r[j]), rel=1e-10)


def test_ar1_case_with_a_known_answer():
    # 60 modes: poles 0.9-0.999 x SNR 0.01-100 (unit variance), 4,000 frames
    pole = np.repeat(1 - np.geomspace(0.1, 0.001, 6), 10)
    r = 1 / np.tile(np.geomspace(0.01, 100, 10), 6)
    q = 1 - pole ** 2
    y = ar_records(pole[:, None], q[None], r[None], 4000, seed=1)
    fit = fit_ar_noise(y, orders=(1,))
    at_truth = log_likelihood(y - y.mean(axis=0), pole[:, None], q, r)
    assert np.all(fit.loglik >= at_truth - 1e-6 * np.abs(at_truth))
    # z-scores of the pole where the record holds >= 100 correlation times (N (1 - p) >= 100:
    # the MLE's asymptotic normality applies): |z| > 3.5 has probability 4.7e-4 each, so with
    # at most 30 such modes none should exceed it (a chance failure below 2 %)
    well = 4000 * (1 - pole) >= 100
    z = (fit.model.coef[:, 0] - pole) / fit.coef_se[:, 0]
    assert well.sum() >= 20 and np.all(np.abs(z[well]) < 3.5)
    # the order choice among AR(1) and AR(2) keeps AR(1): BIC plus the oscillator's
    # frequency search penalty; a spurious AR(2) on at most 2 of 60 modes
    both = fit_ar_noise(y)
    assert np.sum(both.order == 2) <= 2
    np.testing.assert_allclose(both.loglik[both.order == 1], fit.loglik[both.order == 1], rtol=1e-12)


def test_ar2_case_with_a_known_answer():
    # damped oscillators (frozen-flow lines: radius 0.95-0.995, frequencies 0.05-2.5 rad per
    # frame) at SNR 1-100, unit variance, 4,000 frames
    rho = np.repeat([0.95, 0.98, 0.995], 8)
    w0 = np.tile(np.geomspace(0.05, 2.5, 8), 3)
    coef = np.stack([2 * rho * np.cos(w0), -rho ** 2], axis=1)
    q = 1 / ARNoiseModel(coef, 1.0, 0.0).variance()
    r = 1 / np.tile([1.0, 10.0, 100.0], 8)
    y = ar_records(coef, q[None], r[None], 4000, seed=3)
    fit = fit_ar_noise(y)
    assert np.all(fit.order == 2)  # every line is found
    at_truth = log_likelihood(y - y.mean(axis=0), coef, q, r)
    assert np.all(fit.loglik >= at_truth - 1e-6 * np.abs(at_truth))
    # z-scores of both coefficients: 48 estimates, |z| > 4 has probability 6e-5 each
    z = (fit.model.coef - coef) / fit.coef_se
    assert np.all(np.abs(z) < 4)
    assert 0.3 < np.median(np.abs(z)) < 1.1  # the SEs are neither far too large nor too small
    # (the median |z| of a standard normal is 0.674; over 48 values its 99.9 % range is ~0.4-1.0)


def test_the_cumulative_periodogram_test_is_uniform_under_the_model_and_rejects_two_lines():
    # under the true model the p-values are uniform: of 200 modes, the number below 0.05 is
    # binomial(200, 0.05) (mean 10, sd 3.1); more than 24 has probability < 1e-4
    pole = np.full(200, 0.95)
    y = ar_records(pole[:, None], 1 - pole[None] ** 2, 0.1, 2000, seed=4)
    truth = ARNoiseModel(pole[:, None], 1 - pole ** 2, np.full(200, 0.1))
    _, p = cumulative_periodogram_test(y, truth)
    assert np.sum(p < 0.05) <= 24
    assert scipy.stats.kstest(p, "uniform").pvalue > 1e-4
    # two lines in one mode: no AR(1) or AR(2) + noise explains it, and the test says so
    two = ar_records([[2 * 0.99 * np.cos(0.3), -0.99 ** 2], [2 * 0.99 * np.cos(1.5), -0.99 ** 2]], 0.01, 0.0,
                     4000, seed=6).sum(axis=1, keepdims=True)
    fit = fit_ar_noise(two)
    assert cumulative_periodogram_test(two, fit.model)[1][0] < 1e-3


def test_model_psd_and_variance_agree():
    # the one-sided PSD integrates to the stationary variance plus the noise
    model = ARNoiseModel([[1.6, -0.8], [0.9, 0.0]], [1.0, 0.5], [0.2, 0.0])
    ts = 0.004
    n = 200000
    f = (np.arange(n) + 0.5) * (0.5 / ts) / n
    integral = model.psd(f, ts).sum(axis=1) * (0.5 / ts) / n
    np.testing.assert_allclose(integral, model.variance() + model.r, rtol=1e-9)


def test_refusals():
    with pytest.raises(ValueError, match="at least 64 frames"):
        fit_ar_noise(np.ones((10, 2)))
    with pytest.raises(ValueError, match="constant mode"):
        fit_ar_noise(np.c_[np.random.default_rng(0).standard_normal(100), np.zeros(100)])
    with pytest.raises(ValueError, match="orders"):
        fit_ar_noise(np.random.default_rng(0).standard_normal((100, 1)), orders=(3,))
    with pytest.raises(ValueError, match="criterion"):
        fit_ar_noise(np.random.default_rng(0).standard_normal((100, 1)), criterion="hqc")
    with pytest.raises(ValueError, match="stationary"):
        ARNoiseModel([[1.0]], 1.0, 0.0)


def test_refine_from_the_truth_and_from_the_fit():
    # partial autocorrelations: the step-down inverts the step-up (Levinson)
    kappa = np.random.default_rng(5).uniform(-0.95, 0.95, (50, 2))
    np.testing.assert_allclose(identify._step_down(identify._step_up(kappa)), kappa, rtol=1e-12, atol=1e-14)
    rho, w0 = np.array([0.99, 0.995, 0.97]), np.array([0.3, 1.2, 2.0])
    coef = np.stack([2 * rho * np.cos(w0), -rho ** 2], axis=1)
    truth = ARNoiseModel(coef, 1.0, [10.0, 1.0, 0.1])
    y = ar_records(coef, 1.0, truth.r[None], 3000, seed=4)
    got = identify.refine_ar_noise(y, truth)
    # an ascent from the truth: the maximum it reaches is at least the truth's likelihood
    assert np.all(got.loglik >= log_likelihood(y - y.mean(axis=0), coef, truth.q, truth.r) - 1e-6)
    assert np.all(got.order == 2) and got.orders == (2,)
    # started at fit_ar_noise's AR(2) maximum, the ascent stays there (fit_ar_noise stops
    # where a step gains < _LL_TOL = 1e-3; a few more such steps gain < 0.01)
    fit = fit_ar_noise(y, orders=(2,))
    again = identify.refine_ar_noise(y, fit.model)
    assert np.all(again.loglik >= fit.loglik - 1e-9 * np.abs(fit.loglik))
    assert np.all(again.loglik - fit.loglik < 0.01)
    np.testing.assert_allclose(again.model.coef, fit.model.coef, atol=1e-3)
    with pytest.raises(ValueError, match="modes"):
        identify.refine_ar_noise(y[:, :2], truth)
