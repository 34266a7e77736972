"""The limit of control for AR(n) turbulence plus noise, and the controller that reaches it.

Checks, each against something computed independently of :mod:`fastscc_ctrl.limits`:
the closed form for m = 0 (unit variance); the exact frequency-domain residual of the written
controller in the sampled loop (:class:`~fastscc_ctrl.loop.LoopModel`, discrete model); that
no integrator and no rescaled or perturbed version of the controller does better; the sum of
squared impulse responses for the exact residual; and time-domain runs of the modal simulator,
with a tolerance from the replicas' own scatter.
"""

import numpy as np
import pytest
import scipy.signal

from fastscc_ctrl import FilterController, Integrator, LoopModel, Plant
from fastscc_ctrl.identify import ARNoiseModel
from fastscc_ctrl.limits import (ar1_limit, ar1_optimal_controller, kalman_controller, model_limit,
                                 model_residual, white_noise_gain)
from fastscc_ctrl.margins import is_stable, max_stable_gain
from fastscc_ctrl.modal import ModalLoop, TimeSeriesTurbulence

TS = 0.004
N_F = 40000  # midpoints of the periodic integrand: exponential convergence, far below 1e-6


def _true_residual(plant, ctrl, pole, q, r):
    """int_0^{f_n} [S_phi |H_rej|^2 + S_n |H_n|^2] df, S_phi = 2 T q / |1 - p z^-1|^2, S_n = 2 T r."""
    f = (np.arange(N_F) + 0.5) * plant.nyquist_hz / N_F
    zinv = plant.zinv(f)
    s_phi = 2 * plant.ts * np.asarray(q)[..., None] / np.abs(1 - np.asarray(pole)[..., None] * zinv) ** 2
    loop = LoopModel(plant, ctrl)
    df = f[1] - f[0]
    return (np.sum(s_phi * np.abs(loop.h_rej(f)) ** 2, axis=-1)
            + 2 * plant.ts * np.asarray(r) * np.sum(np.abs(loop.h_n(f)) ** 2, axis=-1)) * df


def test_closed_form_for_one_frame_of_delay():
    pole = np.array([0.9, 0.99, 0.999, 0.95])
    r = np.array([0.01, 1.0, 100.0, 0.0])
    q = 1 - pole ** 2
    want = q * ((1 - r) + np.sqrt((1 - r) ** 2 + 4 * r / q)) / 2
    np.testing.assert_allclose(ar1_limit(Plant(TS, 0.001), pole, q, r), want, rtol=1e-12)


@pytest.mark.parametrize("delay", [0.001, 0.0052, 0.0])  # (m, a) = (0, 0.25), (1, 0.3), (0, 0)
def test_the_written_controller_reaches_the_limit_and_nothing_beats_it(delay):
    plant = Plant(TS, delay)
    pole = np.array([0.9, 0.99, 0.999])
    r = np.array([0.01, 1.0, 10.0])
    q = 1 - pole ** 2
    ctrl = ar1_optimal_controller(plant, pole, q, r)
    assert np.all(is_stable(LoopModel(plant, ctrl)))
    j_lim = ar1_limit(plant, pole, q, r)
    np.testing.assert_allclose(_true_residual(plant, ctrl, pole, q, r), j_lim, rtol=1e-6)
    for k in (0.9, 1.1):  # a rescaled controller is worse (the limit is a minimum)
        assert np.all(_true_residual(plant, ctrl.scaled(k), pole, q, r) > j_lim * (1 + 1e-6))
    # integrators over their stable range only (the formula means nothing for an unstable loop)
    gains = np.geomspace(1e-3, 0.999 * max_stable_gain(plant), 200)
    best_int = np.min([_true_residual(plant, Integrator(np.full(3, g)), pole, q, r) for g in gains], axis=0)
    assert np.all(best_int >= j_lim * (1 - 1e-9))


def test_time_domain_run_of_the_sampled_loop_agrees_with_the_limit():
    # 200 independent replicas of one mode (p = 0.95, SNR 10), 3,000 frames each after a
    # 1,000-frame settle: each replica's mean squared frame residual is an estimate of J_lim;
    # their spread gives the standard error SE of the mean over replicas (the replicas are
    # independent, so SE = std / sqrt(200) is the sampling sd of that mean, without a model
    # of the residual's correlation). Agreement within 4 SE fails by chance with p < 1e-4,
    # and SE < 1 % of J_lim makes the check a 2 %-or-better one.
    plant, pole, r, n_rep, n = Plant(TS, 0.001), 0.95, 0.1, 200, 4000
    q = 1 - pole ** 2
    rng = np.random.default_rng(5)
    w = rng.standard_normal((n + 2000, n_rep)) * np.sqrt(q)
    phi = scipy.signal.lfilter([1.0], [1.0, -pole], w, axis=0)[2000:]
    ctrl = ar1_optimal_controller(plant, np.full(n_rep, pole), q, r)
    run = ModalLoop(plant, ctrl, n_sub=1).simulate(TimeSeriesTurbulence(phi), np.sqrt(r), rng=rng)
    per_rep = np.mean(run.residual[1000:].astype(float) ** 2, axis=0)
    se = per_rep.std(ddof=1) / np.sqrt(n_rep)
    j_lim = ar1_limit(plant, pole, q, r)
    assert se < 0.01 * j_lim
    assert abs(per_rep.mean() - j_lim) < 4 * se


@pytest.mark.parametrize("delay", [0.001, 0.0052, 0.0])
def test_the_state_space_limit_is_the_closed_form_for_ar1(delay):
    plant = Plant(TS, delay)
    pole = np.array([0.9, 0.99, 0.999, -0.5])
    r = np.array([0.01, 1.0, 100.0, 0.3])
    q = 1 - pole ** 2
    model = ARNoiseModel(pole[:, None], q, r)
    np.testing.assert_allclose(model_limit(plant, model), ar1_limit(plant, pole, q, r), rtol=1e-12)
    f = np.linspace(0.1, 0.49 / TS, 50)
    h1 = LoopModel(plant, kalman_controller(plant, model)).h_rej(f)
    h2 = LoopModel(plant, ar1_optimal_controller(plant, pole, q, r)).h_rej(f)
    np.testing.assert_allclose(h1, h2, rtol=1e-10, atol=1e-12)


def test_white_noise_gain_is_the_sum_of_squared_impulse_responses():
    rng = np.random.default_rng(0)
    roots = np.r_[0.9 * np.exp(0.4j), 0.9 * np.exp(-0.4j), 0.5, -0.7]
    den = np.real(np.poly(roots))[None]
    num = rng.standard_normal((1, 3))
    h = scipy.signal.lfilter(num[0], den[0], np.r_[1.0, np.zeros(5000)])
    assert white_noise_gain(num, den)[0] == pytest.approx(np.sum(h ** 2), rel=1e-12)
    assert white_noise_gain(num, np.array([[1.0, -1.01]]))[0] == np.inf  # unstable: no variance


@pytest.mark.parametrize("delay", [0.001, 0.0052])
def test_ar2_limit_is_reached_and_not_beaten(delay):
    # damped oscillators (frozen-flow lines) with noise: the Riccati limit is the exact residual
    # of the Kalman controller (frequency grid, independent of Åström's recursion), and
    # perturbing its numerator or inflating its noise only raises the true residual
    plant = Plant(TS, delay)
    rho, w0 = np.array([0.95, 0.99, 0.995]), np.array([0.3, 1.0, 2.5])
    model = ARNoiseModel(np.stack([2 * rho * np.cos(w0), -rho ** 2], axis=1), 1.0, [1.0, 10.0, 100.0])
    ctrl = kalman_controller(plant, model)
    j_lim = model_limit(plant, model)
    n = 200000
    f = (np.arange(n) + 0.5) * plant.nyquist_hz / n
    loop = LoopModel(plant, ctrl)
    grid = (np.sum(model.turbulence_psd(f, TS) * np.abs(loop.h_rej(f)) ** 2, axis=1)
            + 2 * TS * model.r * np.sum(np.abs(loop.h_n(f)) ** 2, axis=1)) * plant.nyquist_hz / n
    np.testing.assert_allclose(grid, j_lim, rtol=1e-8)
    np.testing.assert_allclose(model_residual(loop, model), j_lim, rtol=1e-10)
    b, a = ctrl.coefficients()
    rng = np.random.default_rng(1)
    for _ in range(4):
        worse = FilterController(b * (1 + 0.03 * rng.standard_normal(b.shape)), a)
        assert np.all(model_residual(LoopModel(plant, worse), model) > j_lim)
    assert np.all(model_residual(LoopModel(plant, kalman_controller(plant, model, 2.0)), model) > j_lim)


def test_time_domain_run_agrees_with_the_ar2_limit():
    # 200 independent replicas of one oscillating mode (radius 0.98, 0.6 rad per frame, SNR
    # 10): as for AR(1) above, agreement within 4 SE of the replica mean (chance failure
    # p < 1e-4) with SE < 0.5 % of the limit, a check to 2 % or better
    plant, n_rep, n = Plant(TS, 0.001), 200, 4000
    coef = np.array([2 * 0.98 * np.cos(0.6), -0.98 ** 2])
    q = 1 / ARNoiseModel(coef[None], 1.0, 0.0).variance()[0]
    r = 0.1
    rng = np.random.default_rng(7)
    w = rng.standard_normal((n + 2000, n_rep)) * np.sqrt(q)
    phi = scipy.signal.lfilter([1.0], np.r_[1.0, -coef], w, axis=0)[2000:]
    model = ARNoiseModel(np.tile(coef, (n_rep, 1)), q, r)
    run = ModalLoop(plant, kalman_controller(plant, model), n_sub=1).simulate(
        TimeSeriesTurbulence(phi), np.sqrt(r), rng=rng)
    per_rep = np.mean(run.residual[1000:].astype(float) ** 2, axis=0)
    se = per_rep.std(ddof=1) / np.sqrt(n_rep)
    j_lim = model_limit(plant, model)[0]
    assert se < 0.005 * j_lim
    assert abs(per_rep.mean() - j_lim) < 4 * se


def test_refusals():
    with pytest.raises(ValueError, match="a < 1/2"):
        ar1_limit(Plant(TS, 0.0025), 0.9, 0.19, 0.1)  # a = 0.625
    with pytest.raises(ValueError, match=r"\|pole\| < 1"):
        ar1_limit(Plant(TS, 0.001), 1.0, 0.1, 0.1)
    with pytest.raises(ValueError, match="r \\(the noise variance\\)"):
        ar1_optimal_controller(Plant(TS, 0.001), 0.9, 0.19, -1.0)


def test_drift_gives_integral_action_and_python_controls_kalman_filter():
    # AR(2) and AR(1) turbulence plus a random-walk offset of step variance d: the limit from
    # python-control's steady-state Kalman filter (control.dlqe: the a priori covariance P of
    # the augmented state (x, c), observation h = (e_1, 1)) is h'(F P_f F' + Q) h for m = 0
    # (limits module docstring), P_f = P - P h h' P / (h' P h + r).
    import control

    plant = Plant(TS, 0.001)
    model = ARNoiseModel([[1.6, -0.8], [0.95, 0.0]], [0.1, 0.2], [0.5, 2.0])
    drift = np.array([1e-3, 1e-5])
    want = []
    for j in range(2):
        n = 3
        f = np.zeros((n, n))
        f[0, :2], f[1, 0], f[2, 2] = model.coef[j], 1.0, 1.0
        h = np.array([[1.0, 0.0, 1.0]])
        q = np.diag([model.q[j], 0.0, drift[j]])
        _, p, _ = control.dlqe(f, np.eye(n), h, q, np.array([[model.r[j]]]))
        ph = p @ h.T
        pf = p - ph @ ph.T / ((h @ ph).item() + model.r[j])
        want.append((h @ (f @ pf @ f.T + q) @ h.T).item())
    np.testing.assert_allclose(model_limit(plant, model, drift), want, rtol=1e-9)
    # more uncertainty than the stationary model; continuous as the drift vanishes
    assert np.all(model_limit(plant, model, drift) > model_limit(plant, model))
    np.testing.assert_allclose(model_limit(plant, model, np.full(2, 1e-14)), model_limit(plant, model), rtol=1e-5)
    ctrl = kalman_controller(plant, model, drift=drift)
    b, a = ctrl.coefficients()
    np.testing.assert_allclose(a.sum(axis=1), 0.0, atol=1e-12)  # the pole at z = 1
    loop = LoopModel(plant, ctrl)
    assert np.all(is_stable(loop))
    low = np.abs(loop.h_rej(np.array([1e-6, 1e-5])))
    np.testing.assert_allclose(low[:, 1] / low[:, 0], 10.0, rtol=1e-3)  # H_rej ~ f: a zero at z = 1
    with pytest.raises(ValueError, match="drift"):
        kalman_controller(plant, model, drift=[0.0, 1e-3])
