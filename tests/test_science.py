"""The within-frame (science) residual of the sampled loop: identities, simulator, telemetry."""

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.controllers import FilterController, Integrator, LeakyIntegrator, as_controller
from fastscc_ctrl.gains import minimize_cost, rejection_coefficients
from fastscc_ctrl.modal import AR1Turbulence, FrozenFlowTurbulence, ModalLoop, TimeSeriesTurbulence
from fastscc_ctrl.science import (
    ScienceSpectra,
    TailModel,
    fit_tail,
    minimize_science_cost,
    integrator_cost_curves,
    science_residual,
)
from fastscc_ctrl.loop import LoopModel, Plant

TS, DELAY = 0.004, 0.001
#: a stable 2nd-order controller (integrator with a lead term and a low-pass pole)
LEAD = FilterController([0.6, -0.3], [1.0, -1.2, 0.2])


def _piecewise_psd(turb, n_sub):
    """The continuous-formula PSD equivalent to the simulator's piecewise-constant turbulence.

    docs/science_residual.rst, "Verification": S_fine(f) / sinc^2(f T / n_sub) on the fine
    band [0, n_sub / (2T)], zero above (exact when the DM switches on a sub-sample boundary).
    """
    f_top, dt = n_sub / (2 * TS), TS / n_sub

    def psd(f):
        ff = np.minimum(f, f_top)
        return np.where(f <= f_top, turb.psd_fine(ff, TS, n_sub) / np.sinc(ff * dt) ** 2, 0.0)

    return psd


def test_commands_response_matches_python_control():
    # H_u = C / (1 + P C) against python-control's feedback of the same discrete systems
    f = np.linspace(1.0, 125.0, 7)
    plant = control.TransferFunction([0.75, 0.25], [1, 0, 0], dt=TS)  # tau = T/4: z^-1 (0.75 + 0.25 z^-1)
    ref = control.feedback(LEAD.to_control(TS), plant)(np.exp(2j * np.pi * f * TS))
    assert_allclose(LoopModel(Plant(TS, DELAY), as_controller(LEAD)).h_u(f), ref, rtol=1e-12)
    assert_allclose(LoopModel(Plant(TS, DELAY), as_controller( (LEAD.b, LEAD.a))).h_u(f), ref, rtol=1e-12)


@pytest.mark.parametrize("controller", [Integrator(np.array([0.3, 1.5])), LEAD,
                                        LeakyIntegrator(0.8, 0.95)])
def test_integer_delay_science_is_frame_plus_constant(controller):
    # docs, "Checks": with tau = m T the science residual is the frame-averaged residual plus
    # the turbulence's within-frame variance E[phi^2] - E[phibar^2], whatever the controller
    turb = FrozenFlowTurbulence(1.0, 8.0)
    sp = ScienceSpectra.from_psd(turb.psd, Plant(TS, 2 * TS), noise_psd=2e-3, n_freq=1024)
    within = sp.variance - np.sum(sp.weights * (sp.s_y - sp.noise_psd[..., None]), axis=-1)
    assert within > 0
    assert_allclose(sp.residual(controller) - sp.frame_residual(controller), within, rtol=1e-9)


def test_open_loop_is_the_variance_and_noise_does_not_correlate():
    # g = 0: E[e^2] = E[phi^2]; the cross term with white noise vanishes (P strictly causal):
    # integral S_n Re(H_u P) df = 0, so adding the noise to X changes nothing
    turb = FrozenFlowTurbulence(1.0, 8.0)
    sp = ScienceSpectra.from_psd(turb.psd, Plant(TS, DELAY), noise_psd=0.0, n_freq=2048)
    assert_allclose(sp.residual(Integrator(0.0)), sp.variance, rtol=1e-14)
    h_p = sp.commands(LEAD) * sp.plant_response()
    assert abs(np.sum(sp.weights * h_p.real)) < 1e-6 * np.sum(sp.weights * np.abs(h_p))


@pytest.mark.parametrize("turb, seed", [(FrozenFlowTurbulence(1.0, 10.0), 11),
                                        (AR1Turbulence(1.0, 3.0), 12)])
def test_matches_modal_simulator_within_frame(turb, seed):
    # The simulator's residual_ms is the exact within-frame mean square of its piecewise-
    # constant loop; the prediction for that process is exact (docstring of _piecewise_psd).
    # Statistical tolerance: the per-mode time averages of M = 48 independent replica modes
    # are i.i.d.; their mean has standard error s / sqrt(M) (s estimated with M - 1 dof, a
    # 10 % uncertainty); 4.5 SE bounds a false failure below 1e-4 over the four gains.
    # Deterministic parts are far smaller: quadrature of 4096 midpoints (< 1e-5 relative)
    # and the periodic synthesis' spectral grid (1/(8192 T) = 0.03 Hz against loop features
    # > 1 Hz). Every gain gets its own seed (independent errors).
    n_sub, sigma, m = 4, 0.3, 48
    gains = np.array([0.3, 1.1, 2.0, 3.0])  # 3.0 is close to the stability limit, 4.0
    sp = ScienceSpectra.from_psd(_piecewise_psd(turb, n_sub), Plant(TS, DELAY), 2 * sigma**2 * TS,
                                 turb.variance(TS, n_sub), n_freq=4096, n_alias=n_sub)
    pred = sp.residual(Integrator(gains))
    for i, g in enumerate(gains):
        run = ModalLoop(Plant(TS, DELAY), np.full(m, g), n_sub=n_sub).simulate(
            turb, sigma, 8192, n_modes=m, rng=np.random.default_rng(seed * 10 + i))
        per_mode = run.residual_ms[300:].mean(axis=0)  # after the transient from a flat DM
        se = per_mode.std(ddof=1) / np.sqrt(m)
        assert abs(per_mode.mean() - pred[i]) < 4.5 * se, (g, per_mode.mean(), pred[i], se)


def _fine_loop(x, n_sub, controller):
    """Reference sampled loop on a fine grid, one mode, written out frame by frame.

    x: phi on sub-samples of T / n_sub (piecewise constant); frame k measures the mean of
    x - d over its n_sub samples, the controller's FilterState gives u_k, and u_k holds the
    DM from sample (k + 1 + m + a) n_sub on (the discrete model, :class:`fastscc_ctrl.loop.Plant`). Returns x - d.
    """
    m, a = DELAY / TS // 1, DELAY / TS % 1
    start = int(round((1 + m + a) * n_sub))
    n_frames = x.size // n_sub
    d = np.zeros(x.size + start + n_sub)
    state = controller.make_state()
    for k in range(n_frames):  # a loop over frames (one mode)
        y = np.mean(x[k * n_sub:(k + 1) * n_sub] - d[k * n_sub:(k + 1) * n_sub])
        d[k * n_sub + start:(k + 1) * n_sub + start] = state.step(y)
    return x - d[:x.size]


def test_sinusoids_deterministic():
    # phi = sum of sinusoids, two of them above f_n = 125 Hz (aliased), in a closed loop with
    # a second-order controller simulated independently (_fine_loop). The sub-samples are the
    # box averages of phi over each sub-sample, so the frame averages and the overlaps of phi
    # with the (piecewise-constant) DM are those of the continuous sinusoids; only E[phi^2]
    # differs, by sum A^2/2 (1 - sinc^2(f dt)), which is added back. Time averages of a
    # quasi-periodic signal over N frames converge as 1/N: cross terms are bounded by
    # A_i A_j / (pi |df| N T) ~ 1e-3 relative for N = 16384, |df| >= 7 Hz, and the transient
    # decays with the closed-loop poles (|p| <= 0.73: 0.73^1000 ~ 1e-137). The lines are
    # Gaussians of rms width w = 0.05 Hz: their midpoint quadrature is exact to
    # exp(-2 pi^2 w^2 / df^2) ~ 1e-36, and their width biases the result by ~ (w / 5 Hz, the
    # scale of H_u)^2 ~ 1e-4. Tolerance 1e-3: ten times the larger of these bounds.
    n_sub, n_frames = 16, 16384
    amps, freqs = np.array([1.0, 0.5, 0.3]), np.array([17.3, 160.7, 291.1])
    dt = TS / n_sub
    t = np.arange(n_frames * n_sub + 1) * dt
    phases = np.array([0.3, 1.9, 4.0])
    cum = np.sum(amps[:, None] / (2 * np.pi * freqs[:, None])
                 * np.sin(2 * np.pi * freqs[:, None] * t + phases[:, None]), axis=0)
    x = np.diff(cum) / dt  # box average of phi over each sub-sample
    e = _fine_loop(x, n_sub, LEAD)
    skip = 1000 * n_sub
    measured = np.mean(e[skip:] ** 2) + np.sum(amps**2 / 2 * (1 - np.sinc(freqs * dt) ** 2))
    width = 0.05  # Gaussian lines of rms width 0.05 Hz, 6.5 grid points per width

    def psd(f):
        shape = np.exp(-0.5 * ((f[..., None] - freqs) / width) ** 2) / (width * np.sqrt(2 * np.pi))
        return np.sum(shape * amps**2 / 2, axis=-1)

    pred = science_residual(LoopModel(Plant(TS, DELAY), LEAD), psd, variance=np.sum(amps**2) / 2, n_freq=16384,
                            n_alias=3)
    assert_allclose(measured, pred, rtol=1e-3)


def test_design_claim_forty_sub_steps():
    # the exact formula with the model's own continuous PSD against a 40-sub-step
    # loop, "1-2 %". Tolerance: 4.5 standard errors of the replica mean (as above) plus the
    # computed difference between the continuous process and the simulator's
    # piecewise-constant, band-limited one (deterministic, from the two exact predictions).
    turb, n_sub, sigma, m = FrozenFlowTurbulence(1.0, 10.0), 40, 0.1, 32
    gains = np.array([0.5, 2.5])
    cont = ScienceSpectra.from_psd(turb.psd, Plant(TS, DELAY), 2 * sigma**2 * TS, n_freq=2048,
                                   n_alias=64).residual(Integrator(gains))
    piece = ScienceSpectra.from_psd(_piecewise_psd(turb, n_sub), Plant(TS, DELAY), 2 * sigma**2 * TS,
                                    turb.variance(TS, n_sub), n_freq=2048,
                                    n_alias=n_sub).residual(Integrator(gains))
    for i, g in enumerate(gains):
        run = ModalLoop(Plant(TS, DELAY), np.full(m, g), n_sub=n_sub).simulate(
            turb, sigma, 4096, n_modes=m, rng=np.random.default_rng(40 + i))
        per_mode = run.residual_ms[300:].mean(axis=0)
        se = per_mode.std(ddof=1) / np.sqrt(m)
        assert abs(per_mode.mean() - cont[i]) < 4.5 * se + abs(piece[i] - cont[i])
        assert abs(per_mode.mean() / cont[i] - 1) < 0.02  # the 1-2 % of docs/science_residual.rst


def _aliased(psd, f, n=200):
    """sum_{|k| <= n} psd(|f + k/T|) sinc^2((f + k/T) T): the frame-averaged PSD (test oracle)."""
    return sum(psd(np.abs(f + k / TS)) * np.sinc((f + k / TS) * TS) ** 2 for k in range(-n, n + 1))


@pytest.mark.parametrize("delay", [DELAY, 0.0023])
def test_telemetry_path_exact_on_power_law_tail(delay):
    # A frozen-flow PSD with a 20 Hz knee is an exact power law f^-17/3 above f_n / 2, the
    # default tail model: the fit recovers A = S0 f_c^p and the white floor, and the telemetry
    # spectra give the exact residual for any controller, up to the quadrature of the Welch
    # grid (trapezoid on 4096 bins against 4096 midpoints: < 1e-4 relative here).
    turb, s_n = FrozenFlowTurbulence(1.0, 20.0), 4e-4
    f = np.arange(1, 4097) * (0.5 / TS) / 4096
    s_y = _aliased(turb.psd, f) + s_n
    amp, noise = fit_tail(f, s_y[:, None], TS)
    p = 17.0 / 3.0
    assert_allclose(amp, (p - 1) / (p * 20.0) * 20.0**p, rtol=1e-6)
    assert_allclose(noise, s_n, rtol=1e-6)
    measured = ScienceSpectra.from_measured(f, s_y, Plant(TS, delay))
    exact = ScienceSpectra.from_psd(turb.psd, Plant(TS, delay), s_n, n_freq=4096, n_alias=64)
    for c in (Integrator(np.array([0.2, 0.8, 1.5])), LEAD):  # stable: g_max = 1.74 at 2.3 ms
        assert_allclose(measured.residual(c), exact.residual(c), rtol=1e-4)


def test_integer_delay_telemetry_is_independent_of_the_tail_model():
    # docs, "From telemetry": for a = 0 the tail and S_n drop out of every controller-
    # dependent term; only the constant E[phi^2] moves with the model
    f = np.arange(1, 129) / (256 * TS)
    s_y = (1e-2 / (1 + (f / 6.0) ** 2) + 1e-4)[:, None] * np.array([1.0, 3.0])
    c1, c2 = Integrator(0.4), LEAD
    diffs = []
    for tail in (TailModel(11 / 3), TailModel(23 / 3, 0.7)):
        sp = ScienceSpectra.from_measured(f, s_y, Plant(TS, TS), tail=tail)
        diffs.append(sp.residual(c1) - sp.residual(c2))
    assert_allclose(diffs[0], diffs[1], rtol=1e-12)


def test_cost_curves_minimiser_and_frame_objective_at_integer_delay():
    # integrator_cost_curves (ratio of quadratics in g) equals the direct evaluation of H_u;
    # the minimiser is the dense-grid minimum (to the grid's resolution) and a stationary
    # point; for a = 0 it coincides with the frame objective's gain (discrete model, eq. 2)
    f = np.arange(1, 257) / (512 * TS)
    s_y = 1e-2 / (1 + (f[:, None] / np.array([2.0, 8.0, 30.0])) ** 2) + np.array([1e-3, 1e-5, 1e-4])
    sp = ScienceSpectra.from_measured(f, s_y, Plant(TS, DELAY))
    grid = np.linspace(0.01, 2.0, 2000)
    curves = integrator_cost_curves(sp, grid)
    assert_allclose(curves[:, ::400], sp.residual(Integrator(grid[::400][:, None])).T, rtol=1e-12)
    g, cost, _ = minimize_science_cost(sp, 1.0, 0.01, 2.0)
    assert np.all(cost <= curves.min(axis=1) * (1 + 1e-12))
    eps = 1e-4
    left, right = (sp.residual(Integrator(g * (1 + s * eps))) for s in (-1, 1))
    assert np.all(left >= cost) and np.all(right >= cost)
    sp0 = ScienceSpectra.from_measured(f, s_y, Plant(TS, 2 * TS))
    g_sci = minimize_science_cost(sp0, 1.0, 0.01, 1.0)[0]
    g_frame = minimize_cost(f, s_y, rejection_coefficients(Plant(TS, 2 * TS, "discrete"), f), 0.01, 1.0)[0]
    assert_allclose(g_sci, g_frame, rtol=1e-4)


def test_frame_cost_is_paper_eq2():
    # frame_cost() in the quadratic form of H_u is eq. 2 in the discrete model: the same
    # values as gains.cost_curves and the same minimiser as gains.minimize_cost
    from fastscc_ctrl.gains import cost_curves

    f = np.arange(1, 257) / (512 * TS)
    s_y = 1e-2 / (1 + (f[:, None] / np.array([2.0, 8.0, 30.0])) ** 2) + np.array([1e-3, 1e-5, 1e-4])
    cost = ScienceSpectra.from_measured(f, s_y, Plant(TS, DELAY)).frame_cost()
    coeffs = rejection_coefficients(Plant(TS, DELAY, "discrete"), f)
    grid = np.linspace(0.05, 2.0, 9)
    assert_allclose(integrator_cost_curves(cost, grid), cost_curves(f, s_y, grid, coeffs), rtol=1e-12)
    assert_allclose(minimize_science_cost(cost, 1.0, 0.01, 2.0)[0],
                    minimize_cost(f, s_y, coeffs, 0.01, 2.0)[0], rtol=1e-5)
