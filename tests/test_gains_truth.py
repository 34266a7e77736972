"""Gain maps against the truth: telemetry whose PSDs are known, the true residual of the chosen
gains against the true optimum, mode by mode and summed.

Cases: AR(1) frame sequences (200 modes: poles 0.9-0.999 x SNR 0.01-100, 4,000
frames at T = 4 ms, tau = 1 ms) with the analytic PSD, and frozen-flow modes from the modal
simulator (knees 0.05-10 Hz, bright and faint) with the model's frame-averaged PSD. The true
residual is paper eq. 1 in the discrete model, exact for the sampled loop:
R(g) = integral_0^{f_n} [S_phi |H_rej|^2 + S_n |H_n|^2] df (midpoint rule, fine grid); the
true optimum is its minimum over g in {0} U [1e-4, g_max] (0: the mode left open).

Tolerances (derived, not fitted):

- A controlled mode whose record holds many correlation times (at least 100:
  N (1 - p) >= 100 for AR(1)) has a minimiser error dg with sd(dg) = sd(J') / J'' (the delta method,
  :func:`fastscc_ctrl.gains.gain_standard_error`, evaluated with the true PSD at the
  estimate's bands and its degrees of freedom), so its excess residual is
  R''(g*) dg^2 / 2 = mu chi^2_1 with mu = R'' sd(dg)^2 / 2. P(chi^2_1 > 25) = 5.7e-7, so
  excess <= 25 mu (+ 1e-3 R* for the minimiser's own tolerance and the quadrature) fails
  by chance for fewer than 1 in 10^4 runs of 200 modes.
- A switched-off mode had an estimated improvement below 1 standard error s
  (:func:`fastscc_ctrl.gains.improvement_standard_error`, here with the true PSD at the
  true optimum); the estimate is ~ N(true improvement, s^2), so the true improvement it
  gave up, R(0) - R*, is below (1 + 4) s but with probability 3e-5 per mode.
- A mode whose record holds few correlation times carries little information about its
  low-frequency power: its gain cannot be trusted to the delta method, but the switch-off
  rule and the margins keep it near open loop at worst: R <= 1.05 R(0).
- Summed: the target, "within a few per cent" of the optimum (<= 1.06) with the
  default settings, and the paper's 256-frame Welch segments at least 0.08 worse on the same
  records (the comparison the new default exists for; measured 1.19-1.33 x).
"""

import numpy as np
import pytest
import scipy.signal

from fastscc_ctrl.gains import (GainSearch, gain_standard_error, improvement_standard_error,
                                rejection_coefficients)
from fastscc_ctrl.margins import margin_limited_gain
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.loop import Plant

TS, TAU = 0.004, 0.001
N_FREQ = 2000
F_MID = (np.arange(N_FREQ) + 0.5) * (0.5 / TS) / N_FREQ
DF = (0.5 / TS) / N_FREQ


def _residual(gains, s_phi, s_n):
    """True frame-averaged residual R(g), discrete model; gains (M, G), s_phi (M, N_FREQ)."""
    a, b, c = rejection_coefficients(Plant(TS, TAU, "discrete"), F_MID)
    g = np.asarray(gains, float)[..., None]
    d = a + 2 * g * b + g * g * c
    turb = np.einsum("mk,mgk->mg", s_phi, a / d) * DF
    noise = np.asarray(s_n, float)[:, None] * np.sum(g * g * c / d, axis=-1) * DF
    return turb + noise


def _truth(s_phi, s_n):
    g_hi = min(margin_limited_gain(Plant(TS, TAU, m), 1.0) for m in ("discrete", "hybrid"))
    grid = np.concatenate([[0.0], np.geomspace(1e-4, g_hi, 400)])
    r = _residual(np.broadcast_to(grid, (s_phi.shape[0], grid.size)), s_phi, s_n)
    i = np.argmin(r, axis=1)
    return grid[i], r[np.arange(r.shape[0]), i], r[:, 0]


def _excess_scale(gm, psd_true_at, s_phi, s_n, g_best):
    """mu = R''(g*) sd(g)^2 / 2 and the improvement's sd s per mode (module docstring)."""
    spec = gm.diagnostics["spectrum"]
    p_true = psd_true_at(spec.f)  # (K, M)
    coeffs = rejection_coefficients(Plant(TS, TAU, "discrete"), spec.f)
    g0 = np.maximum(g_best, 1e-4)
    sd = gain_standard_error(spec.f, p_true, coeffs, g0, spec.dof, spec.weights)
    h = 1e-2 * g0
    r = _residual(np.stack([g0 - h, g0, g0 + h], axis=1), s_phi, s_n)
    r2 = (r[:, 0] - 2 * r[:, 1] + r[:, 2]) / h ** 2
    _, s_imp = improvement_standard_error(spec.f, p_true, coeffs, g0, spec.dof, spec.weights)
    return 0.5 * r2 * sd ** 2, s_imp


def _check_modes(gm, r, r_best, r_open, mu, s_imp, well):
    """The per-mode bounds of the module docstring."""
    off = gm.switched_off.ravel()
    on_well, off_well = well & ~off, well & off
    assert np.all(r[on_well] - r_best[on_well] <= 25 * mu[on_well] + 1e-3 * r_best[on_well])
    assert np.all(r_open[off_well] - r_best[off_well] <= 5 * s_imp[off_well] + 1e-3 * r_best[off_well])
    assert np.all(r[~well] <= 1.05 * r_open[~well])


def _ar1_case(seed):
    rng = np.random.default_rng(seed)
    pole, snr = np.meshgrid(1 - np.geomspace(0.1, 0.001, 20), np.geomspace(0.01, 100, 10))
    pole, snr = pole.ravel(), snr.ravel()
    s2w, s2n = 1 - pole ** 2, 1.0 / snr  # unit turbulence variance
    n, burn = 4000, 8000
    w = rng.standard_normal((n + burn, pole.size)) * np.sqrt(s2w)
    phi = np.empty_like(w)
    phi[0] = rng.standard_normal(pole.size)
    phi[1:] = w[1:]
    phi = np.stack([scipy.signal.lfilter([1.0], [1.0, -p], phi[:, j]) for j, p in enumerate(pole)], axis=1)
    y = phi[burn:] + rng.standard_normal((n, pole.size)) * np.sqrt(s2n)

    def psd_phi(f):
        return 2 * TS * s2w[:, None] / np.abs(1 - pole[:, None] * np.exp(-2j * np.pi * f * TS)) ** 2

    return y, pole, psd_phi, 2 * TS * s2n


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_ar1_modes_near_the_true_optimum(seed):
    y, pole, psd_phi, s_n = _ar1_case(seed)
    s_phi = psd_phi(F_MID)
    g_best, r_best, r_open = _truth(s_phi, s_n)
    gm = optimize_gains(y, Plant(TS, TAU), objective="frame")  # judged by the frame-averaged truth
    g = gm.diagnostics["loop_gains"]
    r = _residual(g[:, None], s_phi, s_n)[:, 0]
    mu, s_imp = _excess_scale(gm, lambda f: (psd_phi(f) + s_n[:, None]).T, s_phi, s_n, g_best)
    well = y.shape[0] * (1 - pole) >= 100  # at least 100 correlation times in the record
    _check_modes(gm, r, r_best, r_open, mu, s_imp, well)
    total = r.sum() / r_best.sum()
    assert total <= 1.06
    welch = optimize_gains(y, Plant(TS, TAU), nperseg=256, objective="frame")
    r_welch = _residual(welch.diagnostics["loop_gains"][:, None], s_phi, s_n)[:, 0]
    assert r_welch.sum() / r_best.sum() >= total + 0.08


@pytest.mark.slow
def test_frozen_flow_modes_near_the_true_optimum():
    from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop

    knee, snr = np.meshgrid([0.05, 0.3, 2.0, 10.0], np.geomspace(0.03, 100, 8))
    knee, snr = knee.ravel(), snr.ravel()
    turb = FrozenFlowTurbulence(np.ones(knee.size), knee)
    sigma = 1.0 / np.sqrt(snr)  # turbulence variance 1: SNR = 1 / sigma^2 per frame
    n = 4096
    # spectral synthesis is periodic over the run: simulate 8 x longer and keep the last n
    # frames, so that the record holds the power below 1 / (n T) as a stationary process does
    run = ModalLoop(Plant(TS, TAU)).simulate(turb, sigma, 8 * n, open_loop=True, rng=np.random.default_rng(7))
    s_n = 2 * TS * sigma ** 2
    s_phi = turb.psd_frame(F_MID, TS, 4)
    g_best, r_best, r_open = _truth(s_phi, s_n)
    y = run.measurements[-n:]
    gm = optimize_gains(y, Plant(TS, TAU), objective="frame")  # judged by the frame-averaged truth
    g = gm.diagnostics["loop_gains"]
    r = _residual(g[:, None], s_phi, s_n)[:, 0]
    mu, s_imp = _excess_scale(gm, lambda f: (turb.psd_frame(f, TS, 4) + s_n[:, None]).T, s_phi, s_n, g_best)
    # correlation time of a knee f_c: ~1 / (2 pi f_c); many of them in the record
    well = n * TS * 2 * np.pi * knee >= 100
    _check_modes(gm, r, r_best, r_open, mu, s_imp, well)
    total = r.sum() / r_best.sum()
    assert total <= 1.06
    welch = optimize_gains(y, Plant(TS, TAU), nperseg=256, objective="frame")
    r_welch = _residual(welch.diagnostics["loop_gains"][:, None], s_phi, s_n)[:, 0]
    assert r_welch.sum() / r_best.sum() >= total + 0.08


def test_switched_off_modes_are_those_control_cannot_help():
    # pure white noise: no turbulence to correct, J(g) >= J(0) for every g in the discrete
    # model (J(g) - J(0) = sigma_n^2 (integral |H_n|^2 df / f_n) >= 0): every mode is off;
    # a bright random walk beside them is on (optimum g ~ 1.15), and with a required gain
    # margin of 3 (bound 2.53 / 3 = 0.84, hybrid) held by the margins' bound
    rng = np.random.default_rng(3)
    y = rng.standard_normal((4000, 6))
    y[:, 0] = rng.standard_normal(4000).cumsum() + 0.01 * rng.standard_normal(4000)
    gm = optimize_gains(y, Plant(TS, TAU), search=GainSearch(min_gain_margin=3.0))
    assert gm.gains[0] > 0 and np.all(gm.gains[1:] == 0)
    assert gm.switched_off.tolist() == [False] + [True] * 5
    assert gm.margin_bounded.tolist() == [True] + [False] * 5
    g_hi = min(margin_limited_gain(Plant(TS, TAU, m), 1.0, min_gain_margin=3.0) for m in ("discrete", "hybrid"))
    assert gm.gains[0] == pytest.approx(g_hi, rel=1e-9)
    # the switched-off modes' flag is not the low-SNR bit unless the optimum sat on gain_min
    assert np.all((gm.flags[1:] & 8) > 0)
