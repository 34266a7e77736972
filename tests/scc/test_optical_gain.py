"""The SCC's optical gain: truth by random probes, measurement by a dither (fastscc_ctrl.scc.optical_gain)."""

import numpy as np
import pytest

from fastscc_ctrl.scc.aberrations import FrozenFlowScreen
from fastscc_ctrl.scc.optical_gain import (DitherController, daytime_response, dither_amplitude, dither_response,
                                           pooled_gain, response_diagonal)


def test_random_probes_recover_the_daytime_response(small):
    # At the calibration's own state (static aberrations, flat DM) the response is W R^T and
    # E[c_k eps_k] is its diagonal exactly (to third order in delta); the estimate's error is
    # its standard error (the other modes' responses, averaged over 64 patterns).
    system, recon = small
    day = daytime_response(recon)
    opd = np.repeat(system.static_opd[None], 8, axis=0)
    mean, sem = response_diagonal(system, recon, opd, np.random.default_rng(0), n_patterns=8)
    act = system.modes.active
    z = (mean[act] - day[act]) / sem[act]
    assert np.all(np.abs(z) < 5)
    g, g_se = pooled_gain(mean[act] / day[act], sem[act] / day[act])
    assert abs(g - 1) < 4 * g_se + 1e-3


def test_the_atmosphere_lowers_the_optical_gain(small):
    # 100 nm rms at 1.65 um is 0.38 rad: the reference's and the probes' coherent parts dim by
    # about exp(-sigma^2 / 2) each (the Strehl ratio of the light each sees), so the response
    # falls below its daytime value, but not below their product's scale, exp(-sigma^2) = 0.87
    # less the extra loss of the higher-order terms (a loose floor of 0.6).
    system, recon = small
    atm = FrozenFlowScreen(system.config, np.random.default_rng(1), screen_size=4)
    opd = np.stack([system.static_opd + atm.opd(0.1 * j) for j in range(6)])
    mean, sem = response_diagonal(system, recon, opd, np.random.default_rng(1), n_patterns=8)
    act = system.modes.active
    day = daytime_response(recon)
    g, g_se = pooled_gain(mean[act] / day[act], sem[act] / day[act])
    assert 0.6 < g < 1 - 4 * g_se


def test_dither_regression_recovers_a_known_response():
    # y_t = -d delta x_t + noise with x_t = 0.75 eps_(t-1) + 0.25 eps_(t-2) (the paper's timing):
    # the least-squares d is unbiased, its error within 4 standard errors, and the standard
    # error is the true scatter (checked over 400 modes).
    rng = np.random.default_rng(3)
    n_modes, t, delta = 400, 500, 0.2
    d_true = rng.uniform(0.3, 0.6, n_modes)
    ctrl = DitherController((n_modes,), delta, seed=9)
    state = ctrl.make_state()
    u = np.array([state.step(None) for _ in range(t)])
    assert np.all(np.abs(u) == delta)
    w = np.array([0.0, 0.75, 0.25])
    x = np.zeros_like(u)
    x[1:] += w[1] * u[:-1]
    x[2:] += w[2] * u[:-2]
    y = -d_true * x + rng.standard_normal((t, n_modes)) * 0.3
    d, se = dither_response(y, u, w)
    z = (d - d_true) / se
    assert np.all(np.abs(z) < 4.5)
    assert np.std(z) == pytest.approx(1.0, abs=0.15)  # 400 z-scores: std within ~3 sigma (0.035 each)


def test_dither_amplitude_gives_the_predicted_standard_error():
    # Modes with noise of variance v_k (the "open-loop record" the amplitude is sized on) and a
    # dither of the returned amplitude: the pooled G's standard error, from dither_response's own
    # residuals, is the target (the formula is exact in expectation; over 300 modes and 400
    # frames the residual variances scatter by ~0.4 %); a 10x noisier record raises the dither
    # by sqrt(10) until the cap.
    rng = np.random.default_rng(4)
    n_modes, t = 300, 400
    day = rng.uniform(0.3, 0.6, n_modes)
    sd = rng.uniform(0.5, 2.0, n_modes)
    w = np.array([0.0, 0.75, 0.25])
    record = rng.standard_normal((2000, n_modes)) * sd
    amp = dither_amplitude(record, day, w, t, target_error=0.02, least=0.0)
    state = DitherController((n_modes,), amp, seed=5).make_state()
    u = np.array([state.step(None) for _ in range(t)])
    x = np.zeros_like(u)
    x[1:] += w[1] * u[:-1]
    x[2:] += w[2] * u[:-2]
    y = -day * x + rng.standard_normal((t, n_modes)) * sd
    d, se = dither_response(y, u, w)
    g, g_se = pooled_gain(d / day, se / day)
    assert g_se == pytest.approx(0.02, rel=0.05)
    assert abs(g - 1) < 4 * g_se
    louder = dither_amplitude(np.sqrt(10) * record, day, w, t, target_error=0.02, least=0.0, most=10.0)
    assert louder == pytest.approx(np.sqrt(10) * amp, rel=1e-9)
    assert dither_amplitude(record, day, w, t, target_error=0.02, least=0.0, most=0.5 * amp) == 0.5 * amp
    assert dither_amplitude(record, day, w, t, target_error=0.02, least=2 * amp) == 2 * amp


def test_dither_states_are_independent():
    ctrl = DitherController((3, 4), 0.5, seed=1)
    a, b = ctrl.make_state(), ctrl.make_state()
    ua = np.array([a.step(None) for _ in range(200)])
    ub = np.array([b.step(None) for _ in range(200)])
    # two independent +-1 streams: their correlation over 2,400 products is within 4 / sqrt(2400)
    assert abs(np.mean(ua * ub) / 0.25) < 4 / np.sqrt(ua.size)
    assert len(a.history) == 200
