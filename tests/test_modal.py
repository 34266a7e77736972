"""Tests of fastscc_ctrl.modal: the vectorised modal loop simulator and its predictions.

Statistical tests compare a variance estimated from N frames x M independent modes with its
prediction. For a zero-mean Gaussian sequence of variance s2 and one-sided PSD S(f) on
[0, f_n], the estimator mean(x^2) over N samples has variance (2 s2^2 / N) sum_k rho_k^2
(Bartlett 1946; Priestley, *Spectral Analysis and Time Series*, eq. 5.3.23), and by Parseval
sum_k rho_k^2 = integral_0^{f_n} S^2 df / (2 T s2^2). With M independent modes the relative
standard error is sqrt(2 sum rho^2 / (N M)); ``_relative_se`` computes it from the predicted
residual PSD, and each test checks that its tolerance is at least 5 of those standard errors
(a false alarm below 1e-6) before comparing.
"""

import numpy as np
import pytest
import scipy.signal

from fastscc_ctrl.controllers import Integrator, LeakyIntegrator
from fastscc_ctrl.loop import LoopModel, Plant
from fastscc_ctrl.modal import (
    AR1Turbulence,
    AR2Turbulence,
    FrozenFlowTurbulence,
    ModalLoop,
    TimeSeriesTurbulence,
    as_gain_arrays,
    continuous_residual_variance,
    fold_frequency,
    make_mode_set,
    true_residual_variance,
)

TS = 0.004


def _rejection_filter(ts, delay, g, l):
    """(b, a) of H_rej(z) = (1 - l z^-1) / ((1 - l z^-1) + g z^-(1+m) ((1-a) + a z^-1))."""
    m, a = (Plant(ts, delay).m, Plant(ts, delay).a)
    den = np.zeros(m + 3)
    den[0], den[1] = 1.0, -l
    den[1 + m] += g * (1 - a)
    den[2 + m] += g * a
    return np.array([1.0, -l]), den


def _burn_in(ts, delay, g, l, decay=1e-9):
    """Frames for the closed-loop transient to decay by ``decay`` (largest pole radius)."""
    _, den = _rejection_filter(ts, delay, g, l)
    r = np.max(np.abs(np.roots(den)))
    assert r < 1, "unstable loop"
    return int(np.ceil(np.log(decay) / np.log(r))) + 10


def _midpoints(fmax, n):
    """Midpoint grid on [0, fmax] and its spacing."""
    return fmax * (np.arange(n) + 0.5) / n, fmax / n


def _relative_se(loop, turb, sigma, n_samples, n_sub, n_freq=8192):
    """Relative standard error of a frame-averaged residual variance estimate (docstring)."""
    f, df = _midpoints(loop.nyquist_hz, n_freq)
    s = turb.psd_frame(f, loop.ts, n_sub) * np.abs(loop.h_rej(f)) ** 2
    s = s + 2 * sigma**2 * loop.ts * np.abs(loop.h_n(f)) ** 2
    var = np.sum(s) * df
    sum_rho2 = np.sum(s**2) * df / (2 * loop.ts * var**2)
    return np.sqrt(2 * sum_rho2 / n_samples)


# Test 1 -- frame-averaged residual variance vs the discrete model. Integrator at T = 4 ms,
# tau = 1 ms over a range of gains up to 3.8 (95 % of the discrete maximum 4.0; the hybrid
# model calls anything above about 2.53 unstable), a delay of 1.5 frames, a leaky
# controller, and the three turbulence models.
FROZEN = FrozenFlowTurbulence(1.0, 5.0)
CASES = [
    (0.001, 0.2, 1.0, FROZEN, 0.2),
    (0.001, 1.1, 1.0, FROZEN, 0.2),
    (0.001, 2.5, 1.0, FROZEN, 0.2),
    (0.001, 3.8, 1.0, FROZEN, 0.05),
    (1.5 * TS, 0.5, 1.0, FROZEN, 0.2),
    (0.001, 0.6, 0.95, FROZEN, 0.2),
    (0.001, 0.8, 1.0, AR1Turbulence(1.0, 3.0), 0.2),
    (1.5 * TS, 0.3, 0.9, AR2Turbulence(1.0, 8.0, 0.2), 0.1),
]


@pytest.mark.parametrize("delay, g, l, turb, sigma", CASES)
def test_frame_residual_variance_matches_discrete_model(delay, g, l, turb, sigma):
    n_modes, n_frames, n_sub = 48, 16384, 4
    burn = _burn_in(TS, delay, g, l)
    ctrl = LeakyIntegrator(g, l) if l < 1 else Integrator(g)
    loop = LoopModel(TS, delay, ctrl, model="discrete")
    run = ModalLoop(Plant(TS, delay), LeakyIntegrator(np.full(n_modes, g), l), n_sub).simulate(
        turb, sigma, n_frames, rng=np.random.default_rng(11)
    )
    measured = np.mean(run.residual[burn:] ** 2)
    predicted = true_residual_variance(loop, turb, sigma, n_sub=n_sub, n_freq=16384)
    rse = _relative_se(loop, turb, sigma, (n_frames - burn) * n_modes, n_sub)
    # Tolerance 5 % (the required accuracy); it must be >= 5 standard errors of the estimate. The
    # remaining deterministic biases are far smaller: the record is periodic, so after the
    # burn-in (transient < 1e-9) the loop is in steady state, and the midpoint integral on
    # 16384 points resolves the narrowest resonance (width ~ 1 Hz at g = 3.8, 128x df).
    assert 5 * rse <= 0.05
    assert measured == pytest.approx(predicted, rel=0.05)


def test_maximum_stable_gain_is_the_discrete_models():
    # g = 3.8 is stable in the simulation (bounded residual, test above) although the
    # hybrid model's limit is 2.53; g = 4.2 diverges, as the discrete model (limit 4.0) says.
    # |pole| = sqrt(0.25 g) (poles of z^2 + (0.75 g - 1) z + 0.25 g): 0.975 at g = 3.8, so
    # a step's transient is below 1e-9 after 1000 frames; 1.025 at g = 4.2.
    turb = TimeSeriesTurbulence(np.ones(4 * 1000))
    grow = ModalLoop(Plant(TS, 0.001), 4.2).simulate(turb).residual[:, 0]
    keep = ModalLoop(Plant(TS, 0.001), 3.8).simulate(turb).residual[:, 0]
    assert np.abs(grow[-20:]).max() > 1e3 * np.abs(grow[:20]).max()
    assert np.abs(keep[-20:]).max() < 1e-9


def test_continuous_mean_square_matches_hybrid_model_at_low_gain():
    # Test 2 where agreement is expected: low gain (0.2) and slow turbulence (knee 2 Hz,
    # f_c T = 0.008), so the loop only acts where sinc^2(fT) ~ 1 and aliasing is negligible.
    # The hybrid model misses the within-frame terms of the residual (the DM's command step
    # at aT, the turbulence's within-frame variance), small here: the measured difference is
    # ~1 % (reports/modal_verification grows it with gain); tolerance 5 %, >= 5 standard
    # errors.
    n_modes, n_frames, n_sub, g, sigma = 96, 16384, 4, 0.2, 0.1
    turb = FrozenFlowTurbulence(1.0, 2.0)
    run = ModalLoop(Plant(TS, 0.001), np.full(n_modes, g), n_sub=n_sub).simulate(
        turb, sigma, n_frames, rng=np.random.default_rng(5)
    )
    burn = _burn_in(TS, 0.001, g, 1.0)
    measured = np.mean(run.residual_ms[burn:])
    predicted = continuous_residual_variance(LoopModel(TS, 0.001, Integrator(g)), turb, sigma,
                                             n_sub=n_sub)
    # The frame-to-frame correlation of the within-frame mean square is that of the
    # frame-averaged residual's square (the within-frame part is a few % of it), so the
    # frame-averaged residual's standard error bounds it.
    rse = _relative_se(LoopModel(TS, 0.001, Integrator(g), "discrete"), turb, sigma,
                       (n_frames - burn) * n_modes, n_sub)
    assert 5 * rse <= 0.05
    assert measured == pytest.approx(predicted, rel=0.05)


# Test 3 -- exactness on deterministic inputs: the frame-averaged residual equals the
# discrete model's closed-loop response computed independently.
def _deterministic_inputs(n_frames, n_sub):
    t = (np.arange(n_frames * n_sub) + 0.5) * TS / n_sub
    step = (t > 3.3 * TS).astype(float)
    sine = np.sin(2 * np.pi * 7.3 * t + 0.4)
    return np.stack([step, sine], axis=1)


@pytest.mark.parametrize("delay, g, l", [(0.001, 0.7, 1.0), (0.0013, 2.0, 1.0),
                                         (1.5 * TS, 0.4, 1.0), (0.001, 0.5, 0.9),
                                         (2 * TS, 0.3, 0.97)])
def test_deterministic_residual_equals_lfilter_of_discrete_model(delay, g, l):
    n_frames, n_sub = 300, 5
    x = _deterministic_inputs(n_frames, n_sub)
    run = ModalLoop(Plant(TS, delay), LeakyIntegrator(g, l), n_sub).simulate(TimeSeriesTurbulence(x))
    phibar = x.reshape(n_frames, n_sub, 2).mean(axis=1)
    b, a = _rejection_filter(TS, delay, g, l)
    expected = scipy.signal.lfilter(b, a, phibar, axis=0)
    np.testing.assert_allclose(run.residual, expected, rtol=0, atol=1e-10)
    np.testing.assert_allclose(run.turbulence, phibar, rtol=0, atol=1e-12)
    # Without noise the measurement is the frame-averaged residual.
    np.testing.assert_allclose(run.measurements, run.residual, rtol=0, atol=1e-14)


@pytest.mark.parametrize("delay, g, l", [(0.001, 0.7, 1.0), (1.5 * TS, 0.4, 1.0),
                                         (0.001, 0.5, 0.9)])
def test_deterministic_residual_equals_python_control_response(delay, g, l):
    import control

    n_frames, n_sub = 200, 4
    x = _deterministic_inputs(n_frames, n_sub)
    run = ModalLoop(Plant(TS, delay), LeakyIntegrator(g, l), n_sub).simulate(TimeSeriesTurbulence(x))
    ctrl = LeakyIntegrator(g, l) if l < 1 else Integrator(g)
    rejection = control.feedback(1, LoopModel(TS, delay, ctrl, "discrete").to_control())
    phibar = x.reshape(n_frames, n_sub, 2).mean(axis=1)
    for j in range(2):
        resp = control.forced_response(rejection, np.arange(n_frames) * TS, phibar[:, j])
        np.testing.assert_allclose(run.residual[:, j], np.ravel(resp.outputs), atol=1e-10)


@pytest.mark.parametrize("delay", [0.001, 0.0013, 1.5 * TS])
def test_within_frame_mean_square_equals_brute_force(delay):
    # The closed-form within-frame mean square (simulate module docstring) against a brute
    # force on a grid fine enough to put the DM switch on a sample boundary: n_sub = 4
    # samples per frame, each split into 100 (a T = 0.25 T or 0.325 T falls on it).
    n_frames, n_sub, up, g = 60, 4, 100, 0.8
    x = _deterministic_inputs(n_frames, n_sub)
    run = ModalLoop(Plant(TS, delay), g, n_sub=n_sub).simulate(TimeSeriesTurbulence(x))
    m, a = (Plant(TS, delay).m, Plant(TS, delay).a)
    fine = np.repeat(x, up, axis=0).reshape(n_frames, n_sub * up, 2)
    u = np.vstack([np.zeros((m + 2, 2)), run.commands])
    switch = int(round(a * n_sub * up))
    dm = np.empty_like(fine)
    dm[:, :switch] = u[:n_frames, None]
    dm[:, switch:] = u[1:n_frames + 1, None]
    np.testing.assert_allclose(run.residual_ms, np.mean((fine - dm) ** 2, axis=1), atol=1e-12)
    np.testing.assert_allclose(run.residual, np.mean(fine - dm, axis=1), atol=1e-12)


# Test 4 -- signs and conventions.
def test_zero_gain_residual_is_the_turbulence():
    rng = np.random.default_rng(3)
    run = ModalLoop(Plant(TS, 0.001), np.zeros(5)).simulate(AR1Turbulence(1.0, 4.0), 0.3, 500, rng=rng)
    np.testing.assert_array_equal(run.residual, run.turbulence)
    np.testing.assert_array_equal(run.commands, 0.0)
    # The measurement noise has the requested rms (SE of a variance from 2500 white samples
    # sqrt(2 / 2500) = 2.8 %; tolerance 15 % > 5 SE).
    assert np.std(run.noise) == pytest.approx(0.3, rel=0.15)
    # generated turbulence gives float32 outputs: rounding 2^-24 ~ 6e-8 of values ~ 1
    assert run.measurements.dtype == np.float32
    np.testing.assert_allclose(run.measurements, run.turbulence + run.noise, rtol=0, atol=4e-7)
    # Without a DM the within-frame mean square is >= the squared frame mean (Jensen).
    assert np.all(run.residual_ms >= run.residual**2 - 1e-12)


@pytest.mark.parametrize("delay", [0.001, 1.5 * TS, 2 * TS])
def test_constant_turbulence_rejection(delay):
    phi0, l, g = 0.7, 0.9, 0.5
    turb = TimeSeriesTurbulence(np.full((4 * 3000, 2), phi0))
    run = ModalLoop(Plant(TS, delay), LeakyIntegrator([g, g], [1.0, l])).simulate(turb)
    # Integrator: rejected to 0. Leaky: u = l u + g (phi0 - u) in steady state, so the
    # residual is phi0 (1 - l) / (1 - l + g).
    assert run.residual[-1, 0] == pytest.approx(0.0, abs=1e-12)
    assert run.residual[-1, 1] == pytest.approx(phi0 * (1 - l) / (1 - l + g), rel=1e-12)
    assert run.commands[-1, 0] == pytest.approx(phi0, rel=1e-12)  # u estimates phi
    np.testing.assert_allclose(run.residual_ms[-1], run.residual[-1] ** 2, atol=1e-12)


def test_open_loop_telemetry():
    rng = np.random.default_rng(4)
    turb = FrozenFlowTurbulence(1.0, 3.0)
    run = ModalLoop(Plant(TS, 0.001)).simulate(turb, 0.2, 400, open_loop=True, rng=rng)
    assert run.open_loop and run.commands is None
    np.testing.assert_array_equal(run.residual, run.turbulence)
    assert np.std(run.noise) == pytest.approx(0.2, rel=0.3)  # 400 samples: SE 7 %
    # With gains the would-be commands integrate the open-loop measurements (DM flat).
    run = ModalLoop(Plant(TS, 0.001), LeakyIntegrator(0.5, 0.9)).simulate(turb, 0.2, 400, open_loop=True, rng=rng)
    expected = scipy.signal.lfilter([0.5], [1, -0.9], run.measurements, axis=0)
    np.testing.assert_allclose(run.commands, expected, atol=1e-12)
    np.testing.assert_array_equal(run.residual, run.turbulence)


def test_noise_statistics_and_psd_convention():
    # White noise of variance sigma^2 has one-sided PSD 2 sigma^2 T: with zero turbulence
    # and zero gain the measurements are the noise. Relative SE of a variance estimate of
    # N = 2e5 white samples is sqrt(2 / N) = 0.32 %; tolerance 2 % > 6 SE.
    sigma = np.array([0.1, 0.5, 2.0, 0.0])
    run = ModalLoop(Plant(TS, 0.001), np.zeros(4)).simulate(
        FrozenFlowTurbulence(0.0, 1.0), sigma, 50000, rng=np.random.default_rng(8)
    )
    np.testing.assert_allclose(np.var(run.measurements[:, :3], axis=0), sigma[:3] ** 2, rtol=0.02)
    np.testing.assert_array_equal(run.measurements[:, 3], 0.0)
    f, p = scipy.signal.welch(run.measurements[:, 1], fs=1 / TS, nperseg=256)
    assert np.median(p[1:-1]) == pytest.approx(2 * 0.5**2 * TS, rel=0.1)


# PSDs of the turbulence models.
def test_psd_integrals():
    ts, n_sub = TS, 4
    models = [FrozenFlowTurbulence(np.array([1.0, 0.3]), np.array([2.0, 30.0])),
              AR1Turbulence(0.5, np.array([1.0, 20.0])), AR2Turbulence(2.0, 15.0, 0.3)]
    fine = n_sub / (2 * ts)
    for turb in models:
        f, df = _midpoints(fine, 200000)
        np.testing.assert_allclose(np.sum(turb.psd_fine(f, ts, n_sub), axis=-1) * df,
                                   turb.variance(ts, n_sub), rtol=1e-4)
        # The continuous PSD integrates over [0, inf) to the same variance (sum_k
        # sinc^2(x + k) = 1); 40 fine bands hold all but ~1/(pi^2 40) of the hold's images.
        f, df = _midpoints(40 * fine, 800000)
        total = np.sum(turb.psd_continuous(f, ts, n_sub), axis=-1) * df
        np.testing.assert_allclose(total, turb.variance(ts, n_sub), rtol=0.01)


def test_psd_frame_of_ar1_matches_closed_form_variance_and_lag():
    # Frame average of n AR(1) samples: var = rms^2 / n^2 sum_{i,j} rho^|i-j| and lag-1
    # covariance rms^2 / n^2 sum_{i,j} rho^|n + j - i|, against integrals of psd_frame.
    ts, n_sub, rms, fc = TS, 6, 1.3, 25.0
    turb = AR1Turbulence(rms, fc)
    rho = np.exp(-2 * np.pi * fc * ts / n_sub)
    i, j = np.meshgrid(np.arange(n_sub), np.arange(n_sub))
    var = rms**2 * np.sum(rho ** np.abs(i - j)) / n_sub**2
    lag1 = rms**2 * np.sum(rho ** np.abs(n_sub + j - i)) / n_sub**2
    f, df = _midpoints(0.5 / ts, 100000)
    s = turb.psd_frame(f, ts, n_sub)
    assert np.sum(s) * df == pytest.approx(var, rel=1e-6)
    assert np.sum(s * np.cos(2 * np.pi * f * ts)) * df == pytest.approx(lag1, rel=1e-5)


def test_sampled_sequence_has_the_psd():
    # Frame-averaged samples of a frozen-flow model: variance and lag-1 covariance against
    # psd_frame. N M = 8192 x 64 samples; correlated (knee 10 Hz), relative SE of the
    # variance sqrt(2 sum rho^2 / (N M)) ~ 0.6 % (from the PSD, as above); tolerance 4 %.
    ts, n_sub, n_frames, n_modes = TS, 4, 8192, 64
    turb = FrozenFlowTurbulence(1.0, 10.0)
    run = ModalLoop(Plant(ts, 0.0)).simulate(turb, 0.0, n_frames, open_loop=True, n_modes=n_modes,
                                      rng=np.random.default_rng(9))
    assert run.turbulence.shape == (n_frames, n_modes)
    loop = LoopModel(ts, 0.0, Integrator(0.0), "discrete")
    rse = _relative_se(loop, turb, 0.0, n_frames * n_modes, n_sub)
    assert 6 * rse <= 0.04
    f, df = _midpoints(0.5 / ts, 20000)
    s = turb.psd_frame(f, ts, n_sub)
    y = run.turbulence
    assert np.mean(y**2) == pytest.approx(np.sum(s) * df, rel=0.04)
    lag1 = np.mean(y[1:] * y[:-1])
    assert lag1 == pytest.approx(np.sum(s * np.cos(2 * np.pi * f * ts)) * df, rel=0.04)
    # Within-frame mean square of the open-loop residual: its mean is the fine variance.
    assert np.mean(run.residual_ms) == pytest.approx(turb.variance(ts, n_sub), rel=0.04)


def test_fold_frequency():
    np.testing.assert_allclose(fold_frequency([0, 10, 60, 90, 110, 250], 100.0),
                               [0, 10, 40, 10, 10, 50])


# Vectorisation of the predictions.
def test_true_residual_variance_vectorises_over_gains_and_modes():
    turb = FrozenFlowTurbulence(np.array([1.0, 0.5, 0.2]), np.array([1.0, 5.0, 20.0]))
    sigma = np.array([0.05, 0.1, 0.2])
    gains = np.array([[0.1], [0.5], [1.5]])
    loop = LoopModel(TS, 0.001, model="discrete")
    table = true_residual_variance(loop, turb, sigma, gains, n_freq=2048)
    assert table.shape == (3, 3)
    for i, g in enumerate(gains[:, 0]):
        for j in range(3):
            one = FrozenFlowTurbulence(turb.rms[j], turb.knee_hz[j])
            expected = true_residual_variance(loop.with_controller(Integrator(g)), one,
                                              sigma[j], n_freq=2048)
            assert table[i, j] == pytest.approx(expected, rel=1e-12)
    # Zero gain: the residual is the turbulence, whose frame-averaged variance it returns;
    # the noise is not fed back.
    zero = true_residual_variance(loop, turb, sigma, np.zeros(3), n_freq=2048)
    f, df = _midpoints(0.5 / TS, 2048)
    np.testing.assert_allclose(zero, np.sum(turb.psd_frame(f, TS, 4), axis=-1) * df, rtol=1e-12)


# Inputs.
class _GainMap:
    def __init__(self, gains, leaks=None):
        self.gains = gains
        if leaks is not None:
            self.leaks = leaks


def test_gain_map_like_objects_are_flattened_in_c_order():
    gains = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    g, l = as_gain_arrays(_GainMap(gains))
    np.testing.assert_array_equal(g, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    np.testing.assert_array_equal(l, [1.0])
    g, l = as_gain_arrays(_GainMap(gains, np.full((2, 3), 0.9)))
    np.testing.assert_array_equal(l, np.full(6, 0.9))
    g, l = as_gain_arrays(LeakyIntegrator(0.3, 0.95))
    assert g.tolist() == [0.3] and l.tolist() == [0.95]
    # A 2 x 3 map drives 6 modes; mode 4 (row 1, column 1) has gain 0.5.
    x = np.ones((4 * 200, 6))
    run = ModalLoop(Plant(TS, 0.0), _GainMap(gains, np.full((2, 3), 0.9))).simulate(TimeSeriesTurbulence(x))
    assert run.residual.shape == (200, 6)
    assert run.residual[-1, 4] == pytest.approx(0.1 / (0.1 + 0.5), rel=1e-9)


def test_to_dict_round_trip():
    for obj in [FrozenFlowTurbulence(np.array([1.0, 2.0]), 3.0, 5.0), AR1Turbulence(1.0, 2.0),
                AR2Turbulence(1.0, 5.0, 0.2)]:
        back = type(obj).from_dict(obj.to_dict())
        assert back.to_dict() == obj.to_dict()
    loop = ModalLoop(Plant(TS, 0.001), LeakyIntegrator([0.1, 0.2], 0.9), 3)
    assert ModalLoop.from_dict(loop.to_dict()).to_dict() == loop.to_dict()
    with pytest.raises(ValueError, match="type"):
        AR1Turbulence.from_dict(AR2Turbulence(1.0, 5.0).to_dict())


def test_true_residual_variance_accepts_a_gain_map():
    turb = AR1Turbulence(np.array([1.0, 0.5, 0.2, 0.1]), 4.0)
    loop = LoopModel(TS, 0.001, model="discrete")
    gmap = _GainMap(np.array([[0.2, 0.4], [0.6, 0.8]]), np.full((2, 2), 0.95))
    got = true_residual_variance(loop, turb, 0.1, gmap, n_freq=1024)
    want = true_residual_variance(loop, turb, 0.1, [0.2, 0.4, 0.6, 0.8], 0.95, n_freq=1024)
    np.testing.assert_array_equal(got, want)


def test_from_loop_model():
    loop = LoopModel(TS, 0.002, LeakyIntegrator(np.array([0.2, 0.4]), 0.95))
    sim = ModalLoop.from_loop_model(loop, n_sub=3)
    assert (sim.ts, sim.delay, sim.n_sub) == (TS, 0.002, 3)
    np.testing.assert_array_equal(sim.controller.gain, [0.2, 0.4])
    np.testing.assert_array_equal(sim.controller.leak, [0.95])


@pytest.mark.parametrize("kwargs, name", [
    (dict(ts=0.0, delay=0.001), "ts"),
    (dict(ts=TS, delay=-1.0), "delay"),
    (dict(ts=TS, delay=0.0, n_sub=0), "n_sub"),
    (dict(ts=TS, delay=0.0, controller=[-0.1]), "gains"),
    (dict(ts=TS, delay=0.0, controller=_GainMap([0.1], [1.5])), "leaks"),
    (dict(ts=TS, delay=0.0, controller=_GainMap([0.1, 0.2], [0.9, 0.9, 0.9])), "leaks"),
])
def test_modal_loop_validation(kwargs, name):
    kwargs = dict(kwargs)
    ts, delay = kwargs.pop("ts"), kwargs.pop("delay")
    with pytest.raises(ValueError, match=name):
        ModalLoop(Plant(ts, delay), **kwargs)
    with pytest.raises(ValueError, match="plant must be a Plant"):
        ModalLoop((ts, delay))


def test_simulate_validation():
    loop = ModalLoop(Plant(TS, 0.0), np.full(3, 0.5))
    turb = FrozenFlowTurbulence(1.0, 1.0)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="rng"):
        loop.simulate(turb, 0.1, 10)
    with pytest.raises(ValueError, match="noise_sigma"):
        loop.simulate(turb, -0.1, 10, rng=rng)
    with pytest.raises(ValueError, match="n_frames"):
        loop.simulate(turb, 0.1, rng=rng)
    with pytest.raises(ValueError, match="n_modes"):
        loop.simulate(turb, 0.1, 10, n_modes=0, rng=rng)
    with pytest.raises(ValueError, match="per mode"):
        loop.simulate(FrozenFlowTurbulence(np.ones(4), 1.0), 0.1, 10, rng=rng)
    with pytest.raises(ValueError, match="values"):
        loop.simulate(TimeSeriesTurbulence(np.ones((10, 3))))  # not whole frames of 4
    with pytest.raises(ValueError, match="controller"):
        ModalLoop(Plant(TS, 0.0)).simulate(turb, 0.1, 10, rng=rng)


@pytest.mark.parametrize("cls, kwargs, name", [
    (FrozenFlowTurbulence, dict(rms=-1.0, knee_hz=1.0), "rms"),
    (FrozenFlowTurbulence, dict(rms=1.0, knee_hz=0.0), "knee_hz"),
    (FrozenFlowTurbulence, dict(rms=1.0, knee_hz=1.0, slope=1.0), "slope"),
    (AR1Turbulence, dict(rms=1.0, corner_hz=-2.0), "corner_hz"),
    (AR2Turbulence, dict(rms=1.0, freq_hz=5.0, damping=1.0), "damping"),
    (FrozenFlowTurbulence, dict(rms=np.ones((2, 2)), knee_hz=1.0), "rms"),
])
def test_turbulence_validation(cls, kwargs, name):
    with pytest.raises(ValueError, match=name):
        cls(**kwargs)


def test_ar2_above_fine_nyquist_is_rejected():
    with pytest.raises(ValueError, match="freq_hz"):
        AR2Turbulence(1.0, 400.0, 0.1).psd_fine(np.array([1.0]), TS, 2)


def test_make_mode_set():
    s = np.array([[1.0, 2.0], [4.0, 8.0]])
    modes = make_mode_set(s, rms_at_1=2.0, wind_speed=10.0, diameter=8.0, snr_at_1=20.0,
                          snr_index=1.0)
    np.testing.assert_allclose(modes.turbulence.knee_hz, 10.0 * s.ravel() / 8.0)
    np.testing.assert_allclose(modes.turbulence.rms, 2.0 / s.ravel())
    np.testing.assert_allclose(modes.snr, 20.0 / s.ravel())
    assert np.all(np.diff(modes.snr) < 0)
    with pytest.raises(ValueError, match="separation_lod"):
        make_mode_set([0.0, 1.0])
