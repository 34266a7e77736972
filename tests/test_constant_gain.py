"""A constant gain with its modal filter (``optimize_gains(constant=g)``, ``gains --constant``)
against the truth.

Case: the AR(1) frame sequences of ``tests/test_gains_truth.py`` (200 modes: poles 0.9-0.999 x
SNR 0.01-100, 4,000 frames at T = 4 ms, tau = 1 ms), their true residual R(g) paper eq. 1 in the
discrete model, exact for the sampled loop. The paper's g = 1.1 on every mode leaves more than
the open loop on the faint ones: there R(g) - R(0) -> sigma_n^2 integral |H_n|^2 df / f_n
(nothing to reject, noise injected). The filter keeps g where the telemetry predicts that it
lowers the residual by at least ``min_improvement`` (1e-4) of J(0) and sets 0 elsewhere; the
prediction is J(0) - J(g) on the estimated PSD plus the record's static power m^2 - v.

Tolerance of "never worse than the open loop": a kept mode's estimated improvement is positive.
The estimate is the true improvement plus two errors: the PSD's, of standard error s
(:func:`fastscc_ctrl.gains.improvement_standard_error`, evaluated with the true PSD at the
estimate's bands), and the static term's, m^2 - v for a zero-mean series whose mean m has
variance v = S(0) / (2 N T), of variance 2 v^2 (S the true PSD at f -> 0). So the true improvement
is below -5 sqrt(s^2 + 2 v^2) with probability below P(Z > 5) = 2.9e-7 per mode (treating the sum
as Gaussian): R_filtered <= R(0) + 5 sqrt(s^2 + 2 v^2) fails by chance for fewer than 1 in 10^4
runs of 200 modes.
"""

import numpy as np
import pytest

from fastscc_ctrl.gains import improvement_standard_error, rejection_coefficients
from fastscc_ctrl.loop import Plant
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.sensor_noise import AffineNoise

from test_gains_truth import F_MID, TAU, TS, _ar1_case, _residual

G = 1.1


@pytest.fixture(scope="module")
def case():
    y, pole, psd_phi, s_n = _ar1_case(0)
    s_phi = psd_phi(F_MID)
    return y, pole, psd_phi, s_n, s_phi


def test_filtered_constant_gain_never_worse_than_the_open_loop(case):
    y, pole, psd_phi, s_n, s_phi = case
    gm = optimize_gains(y, Plant(TS, TAU), constant=G)
    on = gm.gains > 0
    # the gain is the one asked for, exactly, on every kept mode; the others are switched off
    assert np.all(gm.gains[on] == G) and np.all(gm.switched_off == ~on)
    assert gm.meta["constant"] == G
    r_open = _residual(np.zeros((pole.size, 1)), s_phi, s_n)[:, 0]
    r_plain = _residual(np.full((pole.size, 1), G), s_phi, s_n)[:, 0]
    r_filt = _residual(gm.gains[:, None], s_phi, s_n)[:, 0]
    spec = gm.diagnostics["spectrum"]
    p_true = (psd_phi(spec.f) + s_n[:, None]).T
    coeffs = rejection_coefficients(Plant(TS, TAU, "discrete"), spec.f)
    _, s_imp = improvement_standard_error(spec.f, p_true, coeffs, np.full(pole.size, G), spec.dof, spec.weights)
    v = (psd_phi(np.zeros(1))[:, 0] + s_n) / (2 * y.shape[0] * TS)  # the mean's variance
    assert np.all(r_filt <= r_open + 5 * np.sqrt(s_imp ** 2 + 2 * v ** 2))
    # what the filter is for: unfiltered, the faintest modes (SNR 0.01) end worse than open loop
    # (each by about sigma_n^2 integral |H_n|^2 df / f_n = 0.90 sigma_n^2 at g = 1.1, here
    # 90 x the open loop's unit variance)
    faint = np.isclose(1.0 / (s_n / (2 * TS)), 0.01)
    assert np.all(r_plain[faint] > 1.3 * r_open[faint])
    assert not on[faint].any()
    # and the bright, slow modes keep their gain
    bright = (s_n / (2 * TS) <= 0.01) & (pole >= 0.99)
    assert on[bright].all()
    # summed, the filtered gain beats both the open loop and the unfiltered gain
    assert r_filt.sum() < min(r_open.sum(), r_plain.sum())


def test_optical_gain_scales_the_loop_not_the_map(case):
    # with optical gain 0.8 the loop runs at 0.8 g: the kept modes hold g itself, and the
    # filter's costs are eq. 2 at the loop gain (the diagnostics' cost against cost_curves)
    y, *_ = case
    gm = optimize_gains(y, Plant(TS, TAU), constant=G, optical_gain=0.8)
    on = gm.gains > 0
    assert np.all(gm.gains[on] == G)
    assert np.allclose(gm.diagnostics["loop_gains"][on], 0.8 * G, rtol=0, atol=1e-15)
    d = gm.diagnostics
    a, b, c = rejection_coefficients(Plant(TS, TAU, "discrete"), d["f"])
    psd = d["psd"] * 0.8 ** 2  # the diagnostics hold the true-wavefront PSD, PSD_meas / G^2
    j = (psd * d["weights"][:, None] * a[:, None] / (a + 2 * 0.8 * G * b + (0.8 * G) ** 2 * c)[:, None]).sum(axis=0)
    assert np.allclose(d["cost"], j, rtol=1e-12)


def test_noise_law_with_no_coupling_keeps_the_modes_the_truth_says_it_helps(case):
    # a law whose noise does not depend on the residual (coupling 0, floor the true noise
    # variance): the law's path predicts the improvement as the record's mean square less its
    # noise, less the law's residual at g, so its error is the mean square's sampling error,
    # var(m2) = (2 / N) sum_k gamma(k)^2 for a Gaussian series (gamma its autocovariance:
    # (1 + sigma_n^2)^2 + 2 p^2 / (1 - p^2) here), and the PSD's in a(g) (s above). It keeps
    # exactly the modes that g truly helps wherever the true improvement R(0) - R(g) is beyond
    # 5 standard errors of that estimate either way.
    y, pole, psd_phi, s_n, s_phi = case
    m, n = y.shape[1], y.shape[0]
    s2n = s_n / (2 * TS)
    law = AffineNoise(s2n, np.zeros((m, m)))
    gm = optimize_gains(y, Plant(TS, TAU), constant=G, noise=law)
    r_open = _residual(np.zeros((m, 1)), s_phi, s_n)[:, 0]
    r_plain = _residual(np.full((m, 1), G), s_phi, s_n)[:, 0]
    spec = gm.diagnostics["spectrum"]
    coeffs = rejection_coefficients(Plant(TS, TAU, "discrete"), spec.f)
    _, s_imp = improvement_standard_error(spec.f, (psd_phi(spec.f) + s_n[:, None]).T, coeffs, np.full(m, G),
                                          spec.dof, spec.weights)
    var_m2 = 2 / n * ((1 + s2n) ** 2 + 2 * pole ** 2 / (1 - pole ** 2))
    clear = np.abs(r_open - r_plain) > 5 * np.sqrt(s_imp ** 2 + var_m2)
    assert clear.sum() > 80, clear.sum()  # most modes are clear cases (106 of 200 here)
    assert np.array_equal((gm.gains > 0)[clear], (r_plain < r_open)[clear])


def test_runaway_noise_law_switches_the_mode_off():
    # a faint mode (residual ~0.002) whose law's own coupling, calibrated on the record to give
    # its measured noise, makes the noise feed itself at g (b(g) B_ii >= 1): its predicted
    # residual is infinite and it is switched off, flagged; the uncoupled bright modes keep g
    rng = np.random.default_rng(2)
    n = 4000
    phi = np.cumsum(0.05 * rng.standard_normal((n, 4)), axis=0)
    phi[:, 3] = np.cumsum(0.05 * rng.standard_normal(n)) / 30
    y = phi + 0.1 * rng.standard_normal((n, 4))
    coupling = np.zeros((4, 4))
    coupling[3, 3] = 1.0
    gm = optimize_gains(y, Plant(TS, TAU), constant=G, noise=AffineNoise(np.full(4, 0.001), coupling))
    assert np.isinf(gm.diagnostics["residual_closed_loop"][3])
    assert gm.gains[3] == 0 and gm.switched_off[3]
    assert np.all(gm.gains[:3] == G)


def test_closed_loop_record_with_commands_keeps_the_static_part():
    # offsets mu under white noise, recorded in closed loop at g = 0.3 with the DM commands:
    # the pseudo open loop holds mu again, so the filter at g = 0.2 keeps the modes it keeps
    # from the open loop (mu = 0.5, 2: R(0.2) = 0.108 < mu^2, test below)
    from fastscc_ctrl.modal import ModalLoop, TimeSeriesTurbulence

    rng = np.random.default_rng(5)
    mu = np.array([0.0, 0.0, 0.2, 0.5, 0.5, 2.0])
    n = 4000
    loop = ModalLoop(Plant(TS, TAU), np.full(mu.size, 0.3))
    run = loop.simulate(TimeSeriesTurbulence(np.broadcast_to(mu, (4 * n, mu.size)).copy()), 1.0, n, rng=rng)
    gm = optimize_gains(run.measurements, Plant(TS, TAU), constant=0.2, closed_loop_gain=0.3,
                        commands=run.commands)
    assert np.array_equal(gm.gains > 0, mu > 0.4)


@pytest.mark.parametrize("kwargs, match", [
    ({"constant": 0.0}, "constant must be a finite gain > 0"),
    ({"constant": np.inf}, "constant must be a finite gain > 0"),
    ({"constant": True}, "constant must be a finite gain > 0"),
    ({"constant": "1"}, "constant must be a finite gain > 0"),
    ({"constant": 1j}, "constant must be a finite gain > 0"),
    ({"constant": 1.0, "controller": "leaky"}, "needs controller='integrator'"),
    ({"constant": 1.0, "objective": "science"}, "needs controller='integrator'"),
    ({"constant": 3.0}, "unstable"),
])
def test_bad_constant_refused(case, kwargs, match):
    y, *_ = case
    with pytest.raises(ValueError, match=match):
        optimize_gains(y[:, :4], Plant(TS, TAU), **kwargs)


def test_static_part_counts_as_what_the_integrator_removes():
    # White noise (sigma = 1) on static offsets mu: the PSD of the detrended record shows
    # nothing to correct, but the integrator removes mu; the true residual is
    # R(0) = mu^2 open, R(g) = sigma^2 integral |H_n|^2 df / f_n closed (0.108 at g = 0.2,
    # 0.902 at g = 1.1, discrete model, tau = T / 4). The mean of 4,000 frames estimates mu with
    # sd 1 / sqrt(4000) = 0.016, far below every |mu| - sqrt(R(g)) here, so the filter keeps
    # exactly the modes with R(g) < R(0).
    rng = np.random.default_rng(5)
    mu = np.array([0.0, 0.0, 0.2, 0.5, 0.5, 2.0])
    y = mu + rng.standard_normal((4000, mu.size))
    s_n = np.full(mu.size, 2 * TS)
    for g in (0.2, 1.1):
        r_closed = _residual(np.full((mu.size, 1), g), np.zeros((mu.size, F_MID.size)), s_n)[:, 0]
        gm = optimize_gains(y, Plant(TS, TAU), constant=g)
        assert np.array_equal(gm.gains > 0, r_closed < mu ** 2), (g, r_closed, gm.gains)
    # (r_closed: 0.108 at g = 0.2 keeps mu = 0.5 and 2; 0.902 at g = 1.1 keeps mu = 2 only)
    assert np.array_equal(optimize_gains(y, Plant(TS, TAU), constant=0.2).gains > 0, mu > 0.4)
    assert np.array_equal(optimize_gains(y, Plant(TS, TAU), constant=1.1).gains > 0, mu > 1.5)
