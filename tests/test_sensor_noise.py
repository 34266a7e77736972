"""The residual-dependent noise law and the gain optimisation that solves with it."""

import numpy as np
import pytest

from fastscc_ctrl import Plant
from fastscc_ctrl.gains import rejection_coefficients
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop
from fastscc_ctrl.optimize import noise_law_gains, optimize_gains
from fastscc_ctrl.psd import psd_weights
from fastscc_ctrl.sensor_noise import AffineNoise

PLANT = Plant(0.004, 0.001)


def test_recorded_inverts_the_law():
    rng = np.random.default_rng(1)
    b = rng.uniform(0, 0.3, (6, 6))
    law = AffineNoise(rng.uniform(0.01, 0.1, 6), b)
    j = rng.uniform(0.1, 2.0, 6)
    got_j, got_var = law.recorded(j + law.variance(j))  # mean square = residual + noise
    np.testing.assert_allclose(got_j, j, rtol=1e-12)
    np.testing.assert_allclose(got_var, law.variance(j), rtol=1e-12)
    with pytest.raises(ValueError, match=">= 0"):
        AffineNoise([0.1, -0.1], [0.0, 0.0])
    with pytest.raises(ValueError, match="coupling"):
        AffineNoise([0.1, 0.1], np.zeros((3, 3)))


def test_calibrated_law_reproduces_the_record_and_recovers_a_scaled_coupling():
    rng = np.random.default_rng(7)
    m = 12
    floor = rng.uniform(0.05, 0.2, m)
    coupling = rng.uniform(0.0, 0.05, (m, m))
    true = AffineNoise(floor, 2.5 * coupling)
    j = rng.uniform(0.5, 2.0, m)
    sigma2 = true.variance(j)
    m2 = j + sigma2  # a record of this law: mean square = residual + noise
    law, k = AffineNoise(floor, coupling).calibrated(m2, sigma2)
    # the record's law has the coupling 2.5 x the model's: the one scale that reproduces its
    # summed noise is 2.5 (unique: the summed noise increases with the scale)
    assert k == pytest.approx(2.5, rel=1e-8)
    assert law.recorded(m2)[1].sum() == pytest.approx(sigma2.sum(), rel=1e-10)
    # a record with less noise than the floor alone: no coupling
    assert AffineNoise(floor, coupling).calibrated(m2, 0.5 * floor)[1] == 0.0


def test_self_consistent_residual_is_the_fixed_point_and_its_minimum():
    # per mode and gain, iterating sigma^2 <- alpha + beta J(g, sigma^2) from sigma^2 = alpha
    # converges (beta b(g) < 1) to the closed form (sensor_noise module docstring); the chosen
    # gain's J is the smallest on a fine gain grid of the same closed form
    f = np.arange(1, 513) * 125.0 / 512  # the Welch bins k df, k = 1..K (psd_weights)
    w = psd_weights(f)
    s_phi = np.stack([1.0 / (1 + (f / fc) ** 2) for fc in (1.0, 5.0, 20.0)], axis=1)
    s_phi /= w @ s_phi
    alpha, beta = np.array([0.05, 0.2, 0.5]), np.array([0.3, 0.6, 0.2])
    coeffs = rejection_coefficients(PLANT, f)
    g, j, var = noise_law_gains(f, w, s_phi, coeffs, alpha, beta, np.zeros(3), 1e-3, 1.5)
    a_c, b_c, c_c = coeffs

    def fixed_point(gain, k):
        den = a_c + 2 * gain * b_c + gain ** 2 * c_c
        a, b = w @ (s_phi[:, k] * a_c / den), (w @ (gain ** 2 * c_c / den)) / w.sum()
        sig = alpha[k]
        for _ in range(500):
            jj = a + b * sig
            sig = alpha[k] + beta[k] * jj
        return jj

    for k in range(3):
        assert fixed_point(g[k], k) == pytest.approx(j[k], rel=1e-9)
        assert var[k] == pytest.approx(alpha[k] + beta[k] * j[k], rel=1e-12)
        fine = np.linspace(1e-3, 1.5, 3001)
        assert j[k] <= min(fixed_point(x, k) for x in fine[::10]) * (1 + 1e-9)


def test_without_coupling_the_law_is_the_measured_noise():
    # the record's noise is measured as the PSD's floor over the upper half band (the simulated
    # white noise 0.3^2 = 0.09: ~1 % scatter, plus the leakage of the brightest mode's line,
    # 5 % on mode 0); a law with B = 0 and that floor is a constant noise equal to the
    # record's: the same map as from the measured PSD
    m = 6
    turb = FrozenFlowTurbulence(np.geomspace(1.0, 0.05, m), np.linspace(3.0, 25.0, m))
    y = ModalLoop(PLANT, n_sub=4).simulate(turb, 0.3, 4096, open_loop=True,
                                           rng=np.random.default_rng(5)).measurements
    plain = optimize_gains(y, PLANT)
    probe = optimize_gains(y, PLANT, noise=AffineNoise(np.full(m, 0.09), np.zeros(m)))
    floor = probe.diagnostics["noise_recorded"]
    np.testing.assert_allclose(floor, 0.09, rtol=0.08)
    law = optimize_gains(y, PLANT, noise=AffineNoise(floor, np.zeros(m)))
    np.testing.assert_allclose(law.gains, plain.gains, rtol=2e-3, atol=1e-6)
    # a noise that falls in closed loop (coupling > 0: the record's noise is above the floor)
    # raises every controlled gain
    lower = optimize_gains(y, PLANT, noise=AffineNoise(np.full(m, 0.03), np.full(m, 0.06)))
    on = plain.gains.ravel() > 0
    assert np.all(lower.gains.ravel()[on] > plain.gains.ravel()[on])
    with pytest.raises(ValueError, match="noise holds"):
        optimize_gains(y, PLANT, noise=AffineNoise(np.full(3, 0.09), np.zeros(3)))
    with pytest.raises(ValueError, match="objective='frame'"):
        optimize_gains(y, PLANT, objective="science", noise=AffineNoise(np.full(m, 0.09), np.zeros(m)))
