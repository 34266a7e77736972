"""The limit of control for AR(1) turbulence plus noise, and the controller that reaches it.

Checks, each against something computed independently of :mod:`fastscc_ctrl.limits`:
the closed form for m = 0 (unit variance); the exact frequency-domain residual of the written
controller in the sampled loop (:class:`~fastscc_ctrl.loop.LoopModel`, discrete model); that
no integrator and no rescaled version of the controller does better; and a time-domain run
of the modal simulator, with a tolerance from the replicas' own scatter.
"""

import numpy as np
import pytest
import scipy.signal

from fastscc_ctrl import Integrator, LoopModel, Plant
from fastscc_ctrl.limits import ar1_limit, ar1_optimal_controller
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


def test_refusals():
    with pytest.raises(ValueError, match="a < 1/2"):
        ar1_limit(Plant(TS, 0.0025), 0.9, 0.19, 0.1)  # a = 0.625
    with pytest.raises(ValueError, match=r"\|pole\| < 1"):
        ar1_limit(Plant(TS, 0.001), 1.0, 0.1, 0.1)
    with pytest.raises(ValueError, match="r \\(the noise variance\\)"):
        ar1_optimal_controller(Plant(TS, 0.001), 0.9, 0.19, -1.0)
