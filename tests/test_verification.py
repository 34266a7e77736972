"""The control theory checked against the modal loop simulator (issues: gain maps, demo).

Each statistical tolerance is derived in a comment; the simulator is the exact sampled-data
loop, so the discrete model is the reference for frame-averaged quantities.
"""

import numpy as np
import pytest

from fastscc_ctrl.controllers import Integrator
from fastscc_ctrl.gains import GainSearch
from fastscc_ctrl.loop import LoopModel, Plant
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop, true_residual_variance
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.rejection import empirical_rejection, fit_rejection, model_rejection_db

TS, TAU = 0.004, 0.001


def _modes(n=60, seed=0):
    rng = np.random.default_rng(seed)
    knee = rng.uniform(2.0, 20.0, n)
    turb = FrozenFlowTurbulence(np.ones(n), knee)
    noise = np.geomspace(0.05, 2.0, n)  # per-frame SNR rms/sigma from 20 down to 0.5
    return turb, noise


def test_gendron_lena_with_simulated_telemetry():
    # Paper eq. 2 on the noisy measured open-loop PSD vs the true residual (eq. 1, exact for
    # the simulator with the discrete model). With 4,096 frames each Welch bin averages ~31
    # segments; the optimum of J is flat (J(g) ~ J* + J'' dg^2 / 2), so the relative excess
    # variance from a gain error is second order; the required bound is 2 % for
    # modes with SNR > 1.
    turb, noise = _modes()
    run = ModalLoop(Plant(TS, TAU)).simulate(turb, noise, 4096, open_loop=True,
                                      rng=np.random.default_rng(3))
    # the same search range for both (no margin constraint: this checks the optimisation)
    search = GainSearch(gain_max=2.0, min_gain_margin=1.0, min_phase_margin=0.0)
    gm = optimize_gains(run.measurements, Plant(TS, TAU, "discrete"), search=search,
                        objective="frame")  # Gendron-Léna: eq. 2 and the frame-averaged truth
    loop = LoopModel(TS, TAU, Integrator(0.5), "discrete")
    grid = np.linspace(1e-3, 2.0, 800)[:, None]
    var_grid = true_residual_variance(loop, turb, noise, gains=grid)  # (gains, modes)
    chosen = true_residual_variance(loop, turb, noise, gains=gm.gains)
    snr = 1.0 / noise  # turbulence rms is 1
    ratio = chosen / var_grid.min(axis=0)
    assert np.all(ratio[snr > 1] <= 1.02)
    assert np.median(ratio) < 1.005


def test_empirical_rejection_matches_model_and_delay_fit():
    # |H_rej|^2 = PSD_CL / PSD_OL (eq. 3), median over 200 modes of the same loop. Each
    # ratio of two independent Welch estimates with nu ~ 2 x 31 x 0.9 ~ 55 dof each has a
    # log10 spread of ~ 0.43 sqrt(2/nu) x sqrt(2) ~ 0.12 (1.2 dB); the median over 200
    # modes shrinks that by ~ 1.25 / sqrt(200): ~0.1 dB, so 1 dB is a > 5 sigma bound below
    # f_n / 2 (where the turbulence dominates the noise in these modes).
    n = 200
    turb = FrozenFlowTurbulence(np.ones(n), np.full(n, 8.0))
    noise = np.full(n, 0.02)
    delay, g = 0.0013, 0.6
    ol = ModalLoop(Plant(TS, delay)).simulate(turb, noise, 4096, open_loop=True, rng=np.random.default_rng(1))
    cl = ModalLoop(Plant(TS, delay), np.full(n, g)).simulate(turb, noise, 4096, rng=np.random.default_rng(2))
    f, ratio, median = empirical_rejection(ol.measurements, cl.measurements, TS)
    model = model_rejection_db(Plant(TS, delay), f, g)
    low = (f < 62.5) & (f > 2 * f[0])
    assert np.max(np.abs(10 * np.log10(median[low]) - model[low])) < 1.0
    fit = fit_rejection(f, ratio, TS, g)
    assert abs(fit.delay_s / delay - 1) < 0.05
    assert abs(fit.gain_scale - 1) < 0.05
    # an optical-gain error is recovered as a gain scale: true loop gain 0.75 = 1.25 x 0.6
    cl2 = ModalLoop(Plant(TS, delay), np.full(n, 0.75)).simulate(turb, noise, 4096, rng=np.random.default_rng(2))
    f, ratio2, _ = empirical_rejection(ol.measurements, cl2.measurements, TS)
    fit2 = fit_rejection(f, ratio2, TS, g)
    assert abs(fit2.gain_scale / 1.25 - 1) < 0.05 and abs(fit2.delay_s / delay - 1) < 0.05


@pytest.fixture(scope="module")
def same_turbulence():
    """Open- and closed-loop records of one turbulence and noise realisation."""
    turb, noise = _modes(300, seed=4)
    g_cl = 0.5
    ol = ModalLoop(Plant(TS, TAU)).simulate(turb, noise, 4000, open_loop=True, rng=np.random.default_rng(7))
    cl = ModalLoop(Plant(TS, TAU), np.full(300, g_cl)).simulate(turb, noise, 4000, rng=np.random.default_rng(7))
    assert np.array_equal(ol.turbulence, cl.turbulence)  # same realisation
    return ol, cl, g_cl, optimize_gains(ol.measurements, Plant(TS, TAU)).gains


def test_closed_loop_gains_time_domain_rebuild(same_turbulence):
    # The time-domain pseudo open loop y + DM average rebuilds the open-loop measurements
    # exactly when the DM starts flat (as in the simulator): the gains must agree to
    # rounding, which checks the simulator's and the gain module's sign and delay conventions.
    ol, cl, g_cl, g_ol = same_turbulence
    g = optimize_gains(cl.measurements, Plant(TS, TAU), closed_loop_gain=g_cl)
    assert "rebuilt" in g.meta["path"]
    assert np.max(np.abs(g.gains - g_ol)) < 1e-6
    gc = optimize_gains(cl.measurements, Plant(TS, TAU), closed_loop_gain=g_cl, commands=cl.commands)
    assert "recorded" in gc.meta["path"]
    # recorded commands drop the first m + 2 = 2 frames: a different Welch segmentation
    assert np.median(np.abs(gc.gains - g_ol)) < 0.005


def test_closed_loop_gains_psd_division_meets_issue_bounds(same_turbulence):
    # The frequency-domain estimate PSD_CL / |H_rej|^2 (floored at -20 dB): the required bound
    # is a median difference <= 0.005 and 90 % of modes within 0.02 of the open-loop gains.
    ol, cl, g_cl, g_ol = same_turbulence
    g = optimize_gains(cl.measurements, Plant(TS, TAU), closed_loop_gain=g_cl, pol_method="psd")
    d = np.abs(g.gains - g_ol)
    assert np.median(d) <= 0.005
    assert np.percentile(d, 90) <= 0.02
