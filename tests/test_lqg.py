"""LQG controllers from telemetry and the per-mode choice of ``synthesize --method auto``.

Every controller is scored by its exact true residual on a case whose answer is known
(:func:`fastscc_ctrl.limits.model_residual` on the true model, itself checked in
``test_limits.py``) against the limit of any causal controller and the integrator map of
:func:`fastscc_ctrl.optimize.optimize_gains`; margins and stability are checked from the written
(b, a) with numpy alone (np.roots, np.polyval), independently of :mod:`fastscc_ctrl.margins`.
"""

import numpy as np
import pytest
import scipy.signal

from fastscc_ctrl import Integrator, LoopModel, Plant
from fastscc_ctrl.design import cost_difference_se, design_controllers
from fastscc_ctrl.identify import ARNoiseModel, fit_ar_noise
from fastscc_ctrl.limits import component_residual, model_limit, model_residual, white_noise_gain
from fastscc_ctrl.lqg import LQGSpec, lqg_controllers, lqg_from_telemetry
from fastscc_ctrl.modal import ModalLoop, TimeSeriesTurbulence
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.science import spectra_from_telemetry
from fastscc_ctrl.synthesis import SynthesisSpec, synthesize

PLANT = Plant(0.004, 0.001)


def _records(model, n, seed, burn=4000):
    rng = np.random.default_rng(seed)
    m = model.n_modes
    w = rng.standard_normal((n + burn, m)) * np.sqrt(model.q)
    phi = np.stack([scipy.signal.lfilter([1.0], np.r_[1.0, -model.coef[j]], w[:, j]) for j in range(m)],
                   axis=1)[burn:]
    return phi + rng.standard_normal(phi.shape) * np.sqrt(model.r)


def _ar1_case():
    # the case: 200 modes, poles 0.9-0.999 x SNR 0.01-100, unit variance
    pole = np.repeat(1 - np.geomspace(0.1, 0.001, 20), 10)
    snr = np.tile(np.geomspace(0.01, 100, 10), 20)
    return ARNoiseModel(pole[:, None], 1 - pole ** 2, 1 / snr)


def independent_margin_and_stability(plant, ctrl, n_grid=20000):
    """min |1 + C P| on the unit circle and closed-loop stability, from (b, a) with numpy only."""
    b, a = ctrl.coefficients()
    p = plant.coefficients()
    z = np.exp(1j * np.pi * (np.arange(n_grid) + 0.5) / n_grid)
    mm, stable = [], []
    for bi, ai in zip(np.atleast_2d(b), np.atleast_2d(a)):
        zinv = 1 / z
        c = np.polyval(bi[::-1], zinv) / np.polyval(ai[::-1], zinv)
        mm.append(np.min(np.abs(1 + c * np.polyval(p[::-1], zinv))))
        chi = np.zeros(max(ai.size, bi.size + p.size - 1))
        chi[:ai.size] += ai
        chi[:bi.size + p.size - 1] += np.convolve(bi, p)
        stable.append(np.all(np.abs(np.roots(np.trim_zeros(chi, "b"))) < 1))
    return np.array(mm), np.array(stable)


def test_default_design_on_the_ar1_case_reaches_the_limit():
    truth = _ar1_case()
    limit = model_limit(PLANT, truth)
    sums = []
    for seed in (0, 1):
        y = _records(truth, 4000, seed)
        res = design_controllers(y, PLANT, spectra_from_telemetry(y, PLANT))
        true = model_residual(LoopModel(PLANT, res.controller), truth)
        sums.append(true.sum() / limit.sum())
        # never far from the integrator map: at most 5 % of the modes worse than 1.02 x it
        j_map = model_residual(LoopModel(PLANT, Integrator(optimize_gains(y, PLANT).gains.ravel())), truth)
        assert np.mean(true > 1.02 * j_map) <= 0.05
        # the prediction on the fitted model: the median mode within its standard error, the
        # total never optimistic by more than 10 %
        assert np.median(np.abs(res.model_cost - true) / res.model_cost_se) < 1.0
        assert res.model_cost.sum() >= 0.9 * true.sum()
        # every written controller: stable with the requested modulus margin, checked here
        mm, stable = independent_margin_and_stability(PLANT, res.controller)
        assert np.all(stable) and np.all(mm >= 0.5 * (1 - 1e-4))
        np.testing.assert_allclose(res.limit, model_limit(PLANT, res.fit.model), rtol=1e-12)
    # summed over the modes, within 5 % of the limit of any causal controller (mean of the two
    # records; over four records this case gives 1.028-1.053, mean 1.043)
    assert np.mean(sums) <= 1.05 and max(sums) <= 1.06


def test_lqg_meets_a_binding_margin_with_the_least_noise_inflation():
    # bright fast modes: the optimum's modulus margin is below 0.7, so the bound binds; the
    # controller then has margin 0.7 (to the bisection's precision) and the smallest beta
    truth = ARNoiseModel(np.array([[0.99], [0.995], [0.9]]), [0.0199, 0.00998, 0.19], [1e-3, 1e-4, 1e-3])
    y = _records(truth, 4000, seed=2)
    fit = fit_ar_noise(y, orders=(1,))
    res = lqg_controllers(fit, PLANT, LQGSpec(min_modulus_margin=0.7))
    mm, stable = independent_margin_and_stability(PLANT, res.controller)
    assert np.all(stable) and np.all(mm >= 0.7 * (1 - 1e-4))
    bound = res.noise_scale > 1
    assert bound.any()
    np.testing.assert_allclose(mm[bound], 0.7, atol=0.01)
    free = lqg_controllers(fit, PLANT, LQGSpec(min_modulus_margin=0.3))
    assert np.all(free.predicted_cost <= res.predicted_cost * (1 + 1e-12))  # the bound costs


def test_broadband_band_pass_modes_keep_the_youla_advantage():
    # three boiling frozen-flow lines and a slow component per mode, all high-passed by a
    # first-stage AO loop's rejection (1 - z^-1) / (1 - 0.7 z^-1), mostly bright: no AR(1) or
    # AR(2) + noise follows it; the truth of any loop is the sum of the rational components'
    # white-noise gains (component_residual, Åström's recursion: checked in test_limits.py)
    rng = np.random.default_rng(11)
    m, n = 40, 4000
    hp_num, hp_den = np.array([1.0, -1.0]), np.array([1.0, -0.7])
    comps = []
    for _ in range(3):
        w = 2 * np.pi * rng.uniform(2, 60, m) * PLANT.ts
        rho = rng.uniform(0.97, 0.995, m)
        den = np.stack([np.convolve([1.0, -2 * rh * np.cos(wk), rh * rh], hp_den) for rh, wk in zip(rho, w)])
        comps.append((np.tile(hp_num, (m, 1)), den, rng.uniform(0.2, 1, m) * (1 - rho)))
    comps.append((np.tile(hp_num, (m, 1)), np.tile(np.convolve([1.0, -0.995], hp_den), (m, 1)),
                  np.full(m, 1 - 0.995 ** 2)))
    var = sum(q * white_noise_gain(nu, de) for nu, de, q in comps)
    comps = [(nu, de, q / var) for nu, de, q in comps]
    r = 1 / np.where(np.arange(m) < 28, rng.uniform(10, 100, m), rng.uniform(0.1, 3, m))
    drive = rng.standard_normal((len(comps), n + 3000, m))
    phi = sum(np.stack([scipy.signal.lfilter(nu[j], de[j], drive[c, :, j] * np.sqrt(q[j])) for j in range(m)], 1)
              for c, (nu, de, q) in enumerate(comps))[3000:]
    y = phi + rng.standard_normal((n, m)) * np.sqrt(r)

    def truth(ctrl):
        return component_residual(LoopModel(PLANT, ctrl), comps, r)

    gains = np.geomspace(1e-3, 1.2, 120)
    best_integrator = np.min([truth(Integrator(np.full(m, g))) for g in gains], axis=0)
    spectra = spectra_from_telemetry(y, PLANT)
    youla = truth(synthesize(spectra, SynthesisSpec(8, 0.5)).controller)
    auto = design_controllers(y, PLANT, spectra)
    default = truth(auto.controller)
    assert np.mean(auto.method == "youla") > 0.5  # the test sends most modes to Youla
    assert default.sum() <= 1.02 * youla.sum()
    assert default.sum() < 0.7 * best_integrator.sum()


def test_cost_difference_se_matches_the_scatter_over_records():
    # the standard error of J(C1) - J(C2) on measured spectra, against the spread of that
    # difference over 40 independent records of one AR(1) mode: their ratio is within 0.7-1.4
    # (the sample sd of 40 normal values is within 25 % of the truth with probability 0.99,
    # the rest of the margin for the approximation of the multitaper's band variance)
    truth = ARNoiseModel(np.full((40, 1), 0.98), 1 - 0.98 ** 2, 0.05)
    y = _records(truth, 4000, seed=3)
    spectra = spectra_from_telemetry(y, PLANT)
    c1, c2 = Integrator(np.full(40, 0.2)), Integrator(np.full(40, 0.6))
    cost = spectra.cost("frame")
    diff = cost.of(c1) - cost.of(c2)
    se = cost_difference_se(spectra, c1, c2, 4000)
    assert 0.7 < np.median(se) / diff.std(ddof=1) < 1.4


def test_closed_loop_telemetry_fits_the_pseudo_open_loop():
    truth = ARNoiseModel(np.full((6, 1), 0.99), 1 - 0.99 ** 2, 0.01)
    phi = _records(ARNoiseModel(truth.coef, truth.q, 0.0), 6000, seed=4)
    run = ModalLoop(PLANT, Integrator(0.3), n_sub=1).simulate(TimeSeriesTurbulence(phi), 0.1,
                                                                rng=np.random.default_rng(5))
    res = lqg_from_telemetry(run.measurements[500:], LoopModel(PLANT, Integrator(0.3)))
    z = (res.fit.model.coef[:, 0] - 0.99) / res.fit.coef_se[:, 0]
    assert np.all(np.abs(z) < 4)


def test_refusals():
    y = np.random.default_rng(0).standard_normal((256, 2))
    spectra = spectra_from_telemetry(y, PLANT)
    with pytest.raises(ValueError, match="method"):
        design_controllers(y, PLANT, spectra, method="h2")
    with pytest.raises(ValueError, match="z must be"):
        design_controllers(y, PLANT, spectra, z=-1.0)
    with pytest.raises(ValueError, match="min_modulus_margin"):
        LQGSpec(min_modulus_margin=1.0)
    science = SynthesisSpec(4, 0.5, objective="science")
    with pytest.raises(ValueError, match="frame residual"):
        design_controllers(y, PLANT, spectra, science, method="lqg")
    # the science objective: auto is Youla (the Kalman controller minimises the frame residual)
    assert set(design_controllers(y, PLANT, spectra, science).method) <= {"youla", "integrator"}
    with pytest.raises(TypeError, match="ARNoiseFit"):
        lqg_controllers(ARNoiseModel([[0.5]], 1.0, 1.0), PLANT)


def test_gains_on_the_model_spectrum_minimise_the_model_residual():
    # optimize_gains(spectrum="model"): every active gain is the minimum of the exact residual
    # on the mode's fitted model (checked at +-1 %), and on the truth the map is within 10 %
    # of the best integrator chosen with the truth, summed (the measured-PSD map: 1.064 x on
    # the 200-mode case of reports/lqg)
    truth = ARNoiseModel(np.repeat(1 - np.geomspace(0.1, 0.002, 8), 3)[:, None], 1.0, 0.0)
    truth = ARNoiseModel(truth.coef, 1 - truth.coef[:, 0] ** 2, np.tile([0.01, 0.3, 3.0], 8))
    y = _records(truth, 4000, seed=8)
    gm = optimize_gains(y, PLANT, spectrum="model")
    g = gm.gains.ravel()
    on = g > 0
    model = fit_ar_noise(y).model
    at = model_residual(LoopModel(PLANT, Integrator(g)), model)
    for k in (0.99, 1.01):
        assert np.all(model_residual(LoopModel(PLANT, Integrator(np.where(on, g * k, g))), model)[on]
                      >= at[on] * (1 - 1e-9))
    grid = np.geomspace(1e-4, 1.2, 400)
    best = np.min([model_residual(LoopModel(PLANT, Integrator(np.full(24, x))), truth) for x in grid], axis=0)
    assert model_residual(LoopModel(PLANT, Integrator(g)), truth).sum() <= 1.10 * best.sum()
    with pytest.raises(ValueError, match="objective='frame'"):
        optimize_gains(y, PLANT, spectrum="model", objective="science")


def test_integral_action_takes_out_an_offset_at_little_cost():
    # Records with static offsets (the SCC's static speckles): LQGSpec(integral_action=True)
    # models each record's mean as a drifting offset of step variance mean^2 / N (lqg module
    # docstring). Over the horizon of N frames the offset's cost is sum_k (mu s_k)^2, s the
    # step response of H_rej (1 - the share of the offset taken out by frame k); without
    # integral action s_k -> H_rej(1) > 0 and the cost grows as N mu^2 H_rej(1)^2. Integral
    # action must lower the total (offset + N x stationary residual on the true model) and raise
    # the stationary residual by less than 1 %.
    truth = ARNoiseModel([[0.99], [0.9]], [1 - 0.99 ** 2, 1 - 0.9 ** 2], [0.1, 1.0])
    y = _records(truth, 4000, seed=3) + np.array([3.0, 0.5])
    fit = fit_ar_noise(y)
    np.testing.assert_allclose(fit.offset_power, y.mean(axis=0) ** 2, rtol=1e-12)
    spec = LQGSpec(integral_action=True)
    np.testing.assert_allclose(spec.drift(fit), fit.offset_power / 4000, rtol=1e-12)
    totals, stationary = [], []
    for s in (LQGSpec(), spec):
        res = lqg_controllers(fit, PLANT, s)
        loop = LoopModel(PLANT, res.controller)
        b, a = res.controller.coefficients()
        chi = loop.characteristic_polynomial()
        step = np.stack([scipy.signal.lfilter(a[j], chi[j], np.ones(4000)) for j in range(2)])
        j_stat = model_residual(loop, truth)
        stationary.append(j_stat)
        totals.append(fit.offset_power * np.sum(step ** 2, axis=1) + 4000 * j_stat)
        if s.integral_action:
            np.testing.assert_allclose(step[:, -1], 0.0, atol=1e-3)
    assert np.all(totals[1] < totals[0])
    assert np.all(stationary[1] < 1.01 * stationary[0])


def test_modulus_margin_equals_the_crossing_based_one():
    # lqg.modulus_margin (grid + 40 golden-section steps) against margins() (crossings and
    # bisection) on Kalman controllers with and without integral action and on integrators
    from fastscc_ctrl.lqg import modulus_margin
    from fastscc_ctrl.margins import margins

    full = _ar1_case()
    model = ARNoiseModel(full.coef[::5], full.q[::5], full.r[::5])  # 40 of its modes
    fit = fit_ar_noise(_records(model, 2000, seed=8))
    for ctrl in (lqg_controllers(fit, PLANT).controller,
                 lqg_controllers(fit, PLANT, LQGSpec(integral_action=True)).controller,
                 Integrator(np.linspace(0.05, 1.5, 40))):
        loop = LoopModel(PLANT, ctrl)
        np.testing.assert_allclose(modulus_margin(loop), margins(loop).modulus_margin, rtol=1e-12)
