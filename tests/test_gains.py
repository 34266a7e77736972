"""Gain optimisation: the minimiser, the margin bound, Gendron-Léna, leaky, masks."""

import numpy as np
import pytest
import scipy.optimize
import scipy.signal
from numpy.testing import assert_allclose

from fastscc_ctrl.controllers import Integrator, LeakyIntegrator
from fastscc_ctrl.gains import GainSearch, cost_curves, minimize_cost, rejection_coefficients
from fastscc_ctrl.margins import margin_limited_gain
from fastscc_ctrl.pol import pseudo_open_loop
from fastscc_ctrl.loop import LoopModel, Plant
from fastscc_ctrl.margins import margins
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.psd import welch_psd

TS, TAU = 0.004, 0.001


def _ar1_telemetry(rng, n, a, turb_sigma, noise_sigma):
    m = np.size(noise_sigma)
    phi = scipy.signal.lfilter([1.0], [1.0, -a], turb_sigma * rng.standard_normal((n, m)), axis=0)
    return phi, phi + noise_sigma * rng.standard_normal((n, m))


def test_rejection_coefficients_reproduce_h_rej():
    f = np.linspace(0.5, 125, 300)
    for model in ("hybrid", "discrete"):
        a, b, c = rejection_coefficients(Plant(TS, 0.0031, model), f, 0.97)
        for g in (0.1, 0.9, 1.7):
            h = LoopModel(TS, 0.0031, LeakyIntegrator(g, 0.97), model).h_rej(f)
            assert_allclose(a / (a + 2 * g * b + g * g * c), np.abs(h) ** 2, rtol=1e-12)


def test_minimiser_matches_scalar_minimisation_of_discretised_cost():
    rng = np.random.default_rng(5)
    _, y = _ar1_telemetry(rng, 2000, 0.97, 1.0, np.geomspace(0.05, 20, 60))
    f, p = welch_psd(y, TS)
    coeffs = rejection_coefficients(Plant(TS, TAU, "hybrid"), f)
    g_hi = margin_limited_gain(Plant(TS, TAU, "hybrid"), 1.0)
    g, j, low = minimize_cost(f, p, coeffs, 1e-3, g_hi)
    for k in range(0, 60, 7):
        ref = scipy.optimize.minimize_scalar(
            lambda x: cost_curves(f, p[:, [k]], [x], coeffs)[0, 0], bounds=(1e-3, g_hi),
            method="bounded", options={"xatol": 1e-8})
        assert abs(g[k] - ref.x) < 1e-3
        assert j[k] <= ref.fun * (1 + 1e-9)
    assert low[-1] and g[-1] == 1e-3  # noise-dominated: optimum on the lower bound
    assert not low[0]


def test_compiled_cost_derivatives_are_those_of_the_cost():
    # J'(g) and J''(g) of the Newton polish against central differences of J(g) itself
    # (cost_curves); step h: truncation ~h^2 |J'''| / 6, rounding ~eps J / h^2 for the second
    # difference (h = 1e-4: ~1e-6 relative for J', ~1e-5 for J'' on these smooth J)
    from fastscc_ctrl._cost_kernels import cost_derivatives

    rng = np.random.default_rng(9)
    _, y = _ar1_telemetry(rng, 2000, 0.97, 1.0, np.geomspace(0.05, 5, 12))
    f, p = welch_psd(y, TS)
    w = np.full(f.size, f[0])
    coeffs = rejection_coefficients(Plant(TS, TAU), f)
    g = np.linspace(0.05, 0.9, 12)
    d1, d2 = cost_derivatives(np.ascontiguousarray((p * (w * coeffs[0])[:, None]).T, dtype=float), coeffs, g)
    h = 1e-4
    j = np.array([[cost_curves(f, p[:, [m]], [g[m] + s * h], coeffs, w)[0, 0] for s in (-1, 0, 1)]
                  for m in range(g.size)])
    assert_allclose(d1, (j[:, 2] - j[:, 0]) / (2 * h), rtol=1e-5)
    assert_allclose(d2, (j[:, 2] - 2 * j[:, 1] + j[:, 0]) / h ** 2, rtol=1e-4)


@pytest.mark.parametrize("model", ["hybrid", "discrete"])
@pytest.mark.parametrize("leak", [1.0, 0.93])
def test_margin_limited_gain_meets_both_margins(model, leak):
    g = margin_limited_gain(Plant(TS, TAU, model), leak, min_gain_margin=2.0, min_phase_margin=30.0)
    m = margins(LoopModel(TS, TAU, LeakyIntegrator(np.array([g, 1.002 * g]), leak), model))
    ok = (m.gain_margin >= 2 - 1e-9) & (m.phase_margin_deg >= 30 - 1e-6)
    assert ok.tolist() == [True, False]  # the bound is tight: 0.2 % more breaks a margin
    # the hybrid paper case is gain-margin limited: g = g_crit / 2
    if model == "hybrid" and leak == 1.0:
        # the hybrid g_max at tau = T/4 is 2 (pi/3)^2 / sin(pi/3) (tests/test_margins.py)
        assert_allclose(g, (2 * (np.pi / 3) ** 2 / np.sin(np.pi / 3)) / 2, rtol=1e-9)


def _true_variance_discrete(gains, a, turb_sigma, noise_sigma, n_f=4000):
    """Paper eq. 1 for an AR(1) frame sequence plus white noise, discrete model.

    One-sided PSDs: turbulence 2 T s^2 / |1 - a e^{-i w T}|^2, noise 2 T sigma^2; the
    integral over 0..f_n by the midpoint rule (integrands smooth and periodic).
    """
    f = (np.arange(n_f) + 0.5) * (0.5 / TS) / n_f
    df = (0.5 / TS) / n_f
    psd_phi = 2 * TS * turb_sigma ** 2 / np.abs(1 - a * np.exp(-2j * np.pi * f * TS)) ** 2
    loop = LoopModel(TS, TAU, Integrator(np.asarray(gains, float)), "discrete")
    rej, hn = np.abs(loop.h_rej(f)) ** 2, np.abs(loop.h_n(f)) ** 2
    noise = np.asarray(noise_sigma, float)[..., None]
    return (rej @ psd_phi) * df + (hn.sum(axis=-1) * df) * 2 * TS * noise ** 2  # (modes, gains)


def test_gendron_lena_gains_minimise_true_residual():
    # Paper eq. 2 on the noisy measured PSD picks the gain of least true residual (eq. 1):
    # synthetic AR(1) turbulence plus white noise with known analytic PSDs.
    rng = np.random.default_rng(11)
    a, turb = 0.98, 0.2  # turbulence variance turb^2 / (1 - a^2) = 1.0
    noise = np.geomspace(0.1, 3.0, 40)  # SNR = 1 / noise^2 from 100 down to 0.11
    _, y = _ar1_telemetry(rng, 4096, a, turb, noise)
    gm = optimize_gains(y, Plant(TS, TAU, "discrete"), search=GainSearch(gain_max=1.5),
                        objective="frame")  # paper eq. 2: the frame-averaged truth
    grid = np.linspace(1e-3, 1.5, 1500)
    best = _true_variance_discrete(grid, a, turb, noise).min(axis=1)
    chosen = np.array([_true_variance_discrete([g], a, turb, s)[0] for g, s in zip(gm.gains, noise)])
    snr = 1.0 / noise ** 2
    # Tolerance: the excess variance from a gain error dg is V'' dg^2 / 2. dg ~ sd(J') / J''
    # with sd(J')^2 = sum_k (w_k P_k dR_k/dg)^2 2 / nu, nu ~ 2 x 31 x 0.95 chi-square dof per
    # Welch bin (4096 frames); for these modes that gives a mean excess of 0.02-0.08 % for
    # SNR > 1 and up to 0.4 % at SNR 0.1 (computed once with this test's PSDs). The excess is
    # chi-square(1)-like, so the required 2 % (and 10 % for all modes) are > 20 of its means.
    assert np.all(chosen[snr > 1] <= 1.02 * best[snr > 1])
    assert np.all(chosen <= 1.10 * best)  # and not far off for the faint ones either


def test_leaky_is_never_worse_than_integrator_and_meets_margins():
    rng = np.random.default_rng(2)
    _, y = _ar1_telemetry(rng, 2048, 0.9, 1.0, np.geomspace(0.2, 5, 30))
    gi = optimize_gains(y, Plant(TS, TAU))
    gl = optimize_gains(y, Plant(TS, TAU), controller="leaky")
    # the leak grid contains 1, so the joint optimum cannot cost more than the integrator's
    assert np.all(gl.diagnostics["cost"] <= gi.diagnostics["cost"] * (1 + 1e-9))
    assert set(np.unique(gl.leaks)) <= set(np.round(np.linspace(0.9, 1, 11), 10))
    assert np.all(gl.gain_margin >= 2 - 1e-9)
    assert not np.any(gl.phase_margin_deg < 30 - 1e-6)  # NaN: |H_OL| < 1 everywhere, no crossover


def test_mask_and_silent_modes_get_zero_gain():
    rng = np.random.default_rng(4)
    _, y = _ar1_telemetry(rng, 1024, 0.95, 1.0, np.full(12, 0.3))
    y = y.reshape(1024, 3, 4)
    y[:, 2, 3] = 0.0  # no signal
    mask = np.zeros((3, 4), bool)
    mask[0, 0] = True
    gm = optimize_gains(y, Plant(TS, TAU), mask=mask)
    assert gm.gains.shape == (3, 4)
    assert gm.gains[0, 0] == 0 and gm.gains[2, 3] == 0
    assert gm.masked.sum() == 2 and np.all(gm.gains[~gm.masked] > 0.1)
    with pytest.raises(ValueError, match="mask has shape"):
        optimize_gains(y, Plant(TS, TAU), mask=np.zeros((4, 3), bool))


def test_pairs_sum_and_amplitude():
    rng = np.random.default_rng(6)
    phi, c = _ar1_telemetry(rng, 2048, 0.97, 0.3, np.full(10, 0.5))
    _, s = _ar1_telemetry(rng, 2048, 0.97, 0.3, np.full(10, 0.5))
    g_sum = optimize_gains((c, s), Plant(TS, TAU), combine="sum")
    g_cos = optimize_gains(c, Plant(TS, TAU))
    with pytest.warns(UserWarning, match="amplitude"):  # fastscc_ctrl.optimize: a biased PSD
        g_amp = optimize_gains((c, s), Plant(TS, TAU), combine="amplitude")
    assert g_sum.gains.shape == (10,) and g_amp.gains.shape == (10,)
    # cos and sin have the same statistics: the pair's gain is the cos gain, less noisy
    assert abs(np.median(g_sum.gains) - np.median(g_cos.gains)) < 0.05
    assert g_sum.meta["combine"] == "sum" and g_amp.meta["combine"] == "amplitude"


def test_explicit_gain_max_beyond_margins_is_refused():
    rng = np.random.default_rng(8)
    # a random walk measured with little noise wants g ~ 1, a gain margin of 2.5 < 3
    y = rng.standard_normal((1024, 4)).cumsum(axis=0) + 0.01 * rng.standard_normal((1024, 4))
    with pytest.raises(ValueError, match="violate the margins"):  # hybrid: g_crit 2.53
        optimize_gains(y, Plant(TS, TAU, "hybrid"), search=GainSearch(gain_max=2.4, min_gain_margin=3.0))
    ok = optimize_gains(y, Plant(TS, TAU), search=GainSearch(min_gain_margin=3.0))  # default bound
    assert np.all(ok.gain_margin >= 3 - 1e-9)


def test_pseudo_open_loop_inverts_a_discrete_closed_loop_exactly():
    # closed loop of the discrete model: y_k = phi_k - [(1-a) u_{k-1-m} + a u_{k-2-m}],
    # u_k = l u_{k-1} + g y_k, from rest; the time-domain rebuild must return phi.
    rng = np.random.default_rng(9)
    n, delay, g, l = 500, 0.0061, np.array([0.3, 0.7]), 0.98
    m, a = 1, 0.525
    phi = rng.standard_normal((n, 2)).cumsum(axis=0)
    u, y = np.zeros((n, 2)), np.zeros((n, 2))
    for k in range(n):
        dm = (1 - a) * (u[k - 1 - m] if k >= 1 + m else 0) + a * (u[k - 2 - m] if k >= 2 + m else 0)
        y[k] = phi[k] - dm
        u[k] = l * (u[k - 1] if k else 0) + g * y[k]
    assert_allclose(pseudo_open_loop(y, LoopModel(Plant(TS, delay), LeakyIntegrator(g, l))), phi, atol=1e-9)
    assert_allclose(pseudo_open_loop(y, Plant(TS, delay), commands=u), phi[m + 2:], atol=1e-9)


def test_hybrid_gain_map_is_also_safe_for_the_real_sampled_loop():
    # at tau = 0 the hybrid model's maximum stable gain is 4.93 but the sampled loop's is 2.0
    # (H_OL = g z^-1 / (1 - z^-1): one closed-loop pole at 1 - g, unstable beyond g = 2): the
    # bound must follow the stricter discrete margins.
    from fastscc_ctrl.margins import max_stable_gain

    assert max_stable_gain(Plant(TS, 0.0, "discrete")) == pytest.approx(2.0, rel=1e-12)
    assert max_stable_gain(Plant(TS, 0.0, "hybrid")) > 4.9
    rng = np.random.default_rng(8)
    y = rng.standard_normal((1024, 4)).cumsum(axis=0) + 0.01 * rng.standard_normal((1024, 4))
    gm = optimize_gains(y, Plant(TS, 0.0, "hybrid"))
    assert gm.meta["gain_max"] == pytest.approx(1.0, rel=1e-9)  # discrete GM >= 2: g <= 2 / 2
    m = margins(LoopModel(TS, 0.0, Integrator(gm.gains), "discrete"))
    assert np.all(m.stable) and np.all(m.gain_margin >= 2 - 1e-9)
