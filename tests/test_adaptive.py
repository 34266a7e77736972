"""Adaptive re-optimisation of the gains from closed-loop telemetry, in the modal simulator."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.adaptive import AdaptiveConfig, AdaptiveState, GainAdapter
from fastscc_ctrl.gains import GainSearch, minimize_cost, rejection_coefficients
from fastscc_ctrl.margins import margin_limited_gain
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop
from fastscc_ctrl.psd import welch_psd
from fastscc_ctrl.loop import Plant

TS, DELAY, M = 0.004, 0.001, 24
TURB = FrozenFlowTurbulence(np.geomspace(1.0, 0.05, M), np.linspace(2.0, 20.0, M))
SIGMA = np.full(M, 0.1)


def test_step_is_damped_rate_limited_and_margin_checked():
    cfg = AdaptiveConfig(update_every=512, nperseg=128, beta=0.3, max_rel_step=0.2)
    ad = GainAdapter(Plant(TS, DELAY), cfg)
    g = np.array([0.2, 0.2, 0.5, 0.0, 0.8])
    g_opt = np.array([0.25, 2.0, 0.01, 0.3, 0.8])
    new, rejected = ad.step(g, g_opt)
    damped = 0.7 * g + 0.3 * g_opt
    # inside the rate limit: the damped value; outside: the limit g (1 + r) or g / (1 + r)
    assert_allclose(new, [damped[0], 0.2 * 1.2, 0.5 / 1.2, damped[3], 0.8])
    assert not rejected.any()
    # a step beyond the margins' bound is refused and the mode keeps its gain
    ad1 = GainAdapter(Plant(TS, DELAY), AdaptiveConfig(update_every=512, nperseg=128, beta=1.0,
                                                max_rel_step=100.0))
    g_hi = min(margin_limited_gain(Plant(TS, DELAY, m), 1.0) for m in ("hybrid", "discrete"))
    assert_allclose(ad1.gain_max, g_hi)
    new, rejected = ad1.step(np.array([0.5, 0.5]), np.array([1.05 * g_hi, 0.95 * g_hi]))
    assert_allclose(new, [0.5, 0.95 * g_hi]) and rejected.tolist() == [True, False]


def test_optimum_from_closed_loop_equals_the_open_loop_one():
    # Same seed: the modal simulator draws the same turbulence and noise in open and closed
    # loop, so the pseudo open loop (DM commands rebuilt from a flat start, as the simulator
    # starts) is the open-loop record to float32 rounding (~1e-7 relative), and the optimum
    # from the closed-loop block equals the eq. 2 optimum of the open-loop PSD (gain
    # tolerance 1e-4: the minimiser's own 1e-6 plus the rounding's effect on J)
    ad = GainAdapter(Plant(TS, DELAY), AdaptiveConfig(update_every=4096, nperseg=256))
    g_run = np.full(M, 0.5)
    cl = ModalLoop(Plant(TS, DELAY), g_run).simulate(TURB, SIGMA, 4096, rng=np.random.default_rng(3))
    ol = ModalLoop(Plant(TS, DELAY)).simulate(TURB, SIGMA, 4096, open_loop=True, rng=np.random.default_rng(3))
    f, psd = welch_psd(ol.measurements, TS, 256)
    ref = minimize_cost(f, np.asarray(psd, float), rejection_coefficients(Plant(TS, DELAY, "discrete"), f),
                        GainSearch().gain_min, ad.gain_max)[0]
    assert_allclose(ad.optimum(cl.measurements, g_run), ref, rtol=1e-4, atol=1e-6)
    # with the recorded commands instead of rebuilt ones: the same up to the first m + 2 frames
    assert_allclose(ad.optimum(cl.measurements, g_run, cl.commands), ref, rtol=0.05)


def test_converges_from_a_poor_map_to_the_open_loop_optimum():
    # 12 updates of 4096 closed-loop frames from g = 0.2 everywhere. Target: the optimum of a
    # 16x longer open-loop record. After convergence the gains are an exponential average
    # (beta = 0.5) of independent estimates g_opt with per-mode scatter s (measured over the
    # last 6 updates), so their own scatter is s sqrt(beta / (2 - beta)) = 0.58 s; with the
    # target's scatter s / 4 the difference has rms ~ 0.63 s. Bound: 4.5 times that, plus
    # 0.01 (the lowest gains, where a ~0.001 floor, 0.2 / 2^k steps and the rate limit meet).
    cfg = AdaptiveConfig(update_every=4096, nperseg=256, beta=0.5, max_rel_step=1.0)
    ad = GainAdapter(Plant(TS, DELAY), cfg)
    ol = ModalLoop(Plant(TS, DELAY)).simulate(TURB, SIGMA, 65536, open_loop=True,
                                       rng=np.random.default_rng(10))
    f, psd = welch_psd(ol.measurements, TS, 256)
    target = minimize_cost(f, np.asarray(psd, float), rejection_coefficients(Plant(TS, DELAY, "discrete"), f),
                           cfg.search.gain_min, ad.gain_max)[0]
    state = ad.initial_state(np.full(M, 0.2))
    rng = np.random.default_rng(11)
    estimates = []
    for _ in range(12):
        run = ModalLoop(Plant(TS, DELAY), state.gains).simulate(TURB, SIGMA, cfg.update_every, rng=rng)
        state = ad.update(state, run.measurements)
        estimates.append(state.last_optimum)
        assert np.all(state.gains <= ad.gain_max)
    s = np.std(estimates[-6:], axis=0, ddof=1)
    assert state.n_updates == 12
    assert np.all(np.abs(state.gains - target) < 4.5 * 0.63 * s + 0.01)


def test_bad_input():
    with pytest.raises(ValueError, match="beta"):
        AdaptiveConfig(beta=0.0)
    with pytest.raises(ValueError, match="update_every"):
        AdaptiveConfig(update_every=100, nperseg=256)
    with pytest.raises(ValueError, match="gains"):
        AdaptiveState(np.array([0.1, -1.0]))
    ad = GainAdapter(Plant(TS, DELAY), AdaptiveConfig(update_every=256, nperseg=128))
    with pytest.raises(ValueError, match="measurements"):
        ad.update(ad.initial_state(np.full(3, 0.2)), np.zeros((256, 4)))


def test_science_objective_from_closed_loop_equals_the_open_loop_one():
    # as above, for the within-frame objective: the same spectra, the same minimiser
    from fastscc_ctrl.science import ScienceSpectra, minimize_science_cost

    ad = GainAdapter(Plant(TS, DELAY), AdaptiveConfig(update_every=4096, nperseg=256, objective="science"))
    g_run = np.full(M, 0.4)
    cl = ModalLoop(Plant(TS, DELAY), g_run).simulate(TURB, SIGMA, 4096, rng=np.random.default_rng(4))
    ol = ModalLoop(Plant(TS, DELAY)).simulate(TURB, SIGMA, 4096, open_loop=True, rng=np.random.default_rng(4))
    f, psd = welch_psd(ol.measurements, TS, 256)
    sp = ScienceSpectra.from_measured(f, np.asarray(psd, float), Plant(TS, DELAY))
    ref = minimize_science_cost(sp, 1.0, GainSearch().gain_min, ad.gain_max)[0]
    assert_allclose(ad.optimum(cl.measurements, g_run), ref, rtol=1e-4, atol=1e-6)


def test_controller_adapter_converges_to_the_synthesis_optimum():
    # Re-synthesis from closed-loop blocks, starting from integrators at 0.2. Every applied
    # controller is stable with modulus margin >= m_min (checked here on the loop of the
    # state's own b, a). After 6 updates the exact cost (known PSD) is within 2 % of the
    # controllers synthesised from the exact spectra: a least-squares fit of p = 7 parameters
    # to N ~ 128 bins x 31 segments of PSD has an expected relative excess cost ~ p / N ~ 0.2 %
    # (second order in the estimation error), and the damping averages it further; 2 % is
    # ten times that. (The optimum's family depends on g_0, so small negative excesses occur.)
    from fastscc_ctrl.adaptive import ControllerAdapter
    from fastscc_ctrl.loop import LoopModel
    from fastscc_ctrl.margins import margins
    from fastscc_ctrl.science import ScienceSpectra
    from fastscc_ctrl.synthesis import SynthesisSpec, synthesize

    m = 8
    turb = FrozenFlowTurbulence(np.geomspace(1.0, 0.05, m), np.linspace(2.0, 20.0, m))
    sigma = np.full(m, 0.1)
    spec = SynthesisSpec(order=6)
    ad = ControllerAdapter(Plant(TS, DELAY), spec, nperseg=256, beta=0.5)
    exact = ScienceSpectra.from_psd(turb.psd, Plant(TS, DELAY), 2 * sigma**2 * TS, n_freq=1024, n_alias=16)
    best = synthesize(exact, spec).predicted_cost
    state = ad.initial_state(np.full(m, 0.2))
    rng = np.random.default_rng(12)
    for _ in range(6):
        ctrl = state.controller(Plant(TS, DELAY))
        mar = margins(LoopModel(TS, DELAY, ctrl, "discrete"))
        assert np.all(mar.stable) and np.all(mar.modulus_margin >= spec.min_modulus_margin * (1 - 1e-9))
        run = ModalLoop(Plant(TS, DELAY), ctrl).simulate(turb, sigma, 4096, rng=rng)
        state = ad.update(state, run.measurements)
    cost = exact.frame_cost().of(state.controller(Plant(TS, DELAY)))
    assert state.n_updates == 6
    assert np.all(np.abs(cost / best - 1) < 0.02)
