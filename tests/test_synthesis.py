"""Youla synthesis of per-mode controllers (cvxpy): identities, acceptance, simulator."""

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.controllers import Integrator
from fastscc_ctrl.loop import LoopModel, Plant
from fastscc_ctrl.margins import margins
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop
from fastscc_ctrl.science import ScienceSpectra
from fastscc_ctrl.synthesis import (
    SynthesisSpec,
    YoulaProblem,
    modulus_limited_gain,
    synthesize,
    youla_controller,
)

TS, DELAY, N_SUB = 0.004, 0.001, 8
M_MIN = 0.5


def _modes(m=10):
    rms = np.geomspace(1.0, 0.02, m)
    return FrozenFlowTurbulence(rms, np.linspace(2.0, 30.0, m)), np.full(m, 0.1)


@pytest.fixture(scope="module")
def results():
    turb, sigma = _modes()
    sp = ScienceSpectra.from_psd(turb.psd, Plant(TS, DELAY), 2 * sigma**2 * TS, n_freq=1024, n_alias=16)
    return sp, {obj: synthesize(sp, SynthesisSpec(order=8, objective=obj, n_constraint=256))
                for obj in ("frame", "science")}


def test_youla_controller_identities():
    # C = (g0 + D0 F) / ((1 - z^-1) - P D0 F): H_u of the written (b, a) is Q0 + F, and the
    # characteristic polynomial A + P B is D0 = 1 - z^-1 + g0 P (the integrator loop's)
    rng = np.random.default_rng(0)
    g0, taps = np.array([0.3, 1.0]), rng.standard_normal((2, 5)) * 0.1
    for delay in (DELAY, 0.0, 0.0061):
        c = youla_controller(Plant(TS, delay), g0, taps)
        f = np.linspace(0.5, 125.0, 11)
        zinv = np.exp(-2j * np.pi * f * TS)
        q0 = g0[:, None] / (1 - zinv + g0[:, None] * Plant(TS, delay).response(f))
        fir = np.sum(taps[:, :, None] * zinv ** np.arange(5)[:, None], axis=1)
        assert_allclose(LoopModel(Plant(TS, delay), c).h_u(f), q0 + fir, rtol=1e-10, atol=1e-12)
        p = Plant(TS, delay).coefficients()
        char = np.zeros((2, c.a.shape[1] + p.size))
        char[:, :c.a.shape[1]] += c.a
        for j, pj in enumerate(p):
            char[:, j:j + c.b.shape[1]] += pj * c.b
        d0 = np.zeros_like(char)
        d0[:, 0], d0[:, 1] = 1.0, -1.0
        d0[:, :p.size] += g0[:, None] * p
        assert_allclose(char, d0, atol=1e-12)


@pytest.mark.parametrize("delay", [DELAY, 0.0, 0.0061])
def test_modulus_limited_gain_is_the_margin_boundary(delay):
    # at the bound the integrator's modulus margin (margins(), refined independently) is
    # m_min; 1 % above it is below m_min
    g = modulus_limited_gain(Plant(TS, delay), M_MIN)
    mm = margins(LoopModel(TS, delay, Integrator(np.array([g, 1.01 * g])), "discrete")).modulus_margin
    assert_allclose(mm[0], M_MIN, rtol=1e-5)
    assert mm[1] < M_MIN


@pytest.mark.parametrize("objective", ["frame", "science"])
def test_acceptance_cost_and_margin_checked_independently(results, objective):
    # The promise of synthesis: per mode, predicted cost <= the optimal integrator's (same
    # margin), and the modulus margin of the written (b, a) >= m_min checked with
    # python-control (its stability_margins' sm; the loop C P as a discrete transfer
    # function built here) and the closed-loop poles of feedback(1, C P) inside the unit circle
    sp, res = results
    r = res[objective]
    cost = sp.cost(objective)
    assert np.all(r.predicted_cost <= r.integrator_cost)
    assert_allclose(r.predicted_cost, cost.of(r.controller), rtol=1e-12)
    assert_allclose(r.integrator_cost, cost.of(Integrator(r.integrator_gain)), rtol=1e-9)
    plant = control.TransferFunction([0.75, 0.25], [1, 0, 0], dt=TS)  # tau = T/4
    for i in range(r.n_modes):
        loop = r.controller[i].to_control(TS) * plant
        sm = control.stability_margins(loop)[2]
        assert sm >= M_MIN * (1 - 1e-6), (i, sm)
        assert np.max(np.abs(control.feedback(1, loop).poles())) < 1
    # the integrator is not the optimum of the FIR family: the solver moved away from it
    assert np.any(r.predicted_cost < 0.99 * r.integrator_cost) and not r.fallback.all()


def test_parametrised_problem_equals_a_fresh_one(results):
    # DPP re-solve against a problem built from scratch with constants: same optimum
    import cvxpy as cp

    sp, res = results
    spec = SynthesisSpec(order=8, objective="frame", n_constraint=256)
    prob = YoulaProblem(Plant(TS, DELAY), spec)
    rng = np.random.default_rng(1)
    chol = np.triu(rng.standard_normal((8, 8))) + 3 * np.eye(8)
    lin = rng.standard_normal(8)
    f = prob.f_constraint
    zinv = np.exp(-2j * np.pi * f * TS)
    r0 = (1 - zinv) / (1 - zinv + 0.8 * Plant(TS, DELAY).response(f))
    theta = prob.solve_one(chol, lin, r0)
    x = cp.Variable(8)
    pa = Plant(TS, DELAY).response(f)[:, None] * zinv[:, None] ** np.arange(8)
    rej = cp.vstack([r0.real - pa.real @ x, r0.imag - pa.imag @ x])
    cp.Problem(cp.Minimize(cp.sum_squares(chol @ x - lin)),
               [cp.norm(rej, 2, axis=0) <= 1 / M_MIN, cp.sum(x) == 0]).solve(solver=cp.CLARABEL)
    assert_allclose(theta, x.value, atol=1e-6)


def _batch_se(series, n_batches=32):
    """Batch-means standard error of a time mean (tests/test_science_objective.py)."""
    b = series[:series.size // n_batches * n_batches].reshape(n_batches, -1).mean(axis=1)
    return b.std(ddof=1) / np.sqrt(n_batches)


@pytest.mark.parametrize("objective", ["frame", "science"])
def test_modal_simulator_reaches_the_prediction(results, objective):
    # The synthesised controllers and the optimal integrators run in the modal simulator on
    # the same turbulence and noise (common random numbers). Predicted: the frame-averaged
    # residual (discrete model, exact) or the within-frame one (science module, exact for the
    # continuous PSD; the n_sub = 8 piecewise-constant process differs from it by < 1e-3
    # relative, tests/test_science.py). Tolerance: 4.5 batch-means standard errors of the
    # summed series (their own, and that of the difference for the gain over the integrator).
    sp, res = results
    r = res[objective]
    turb, sigma = _modes()
    predict = sp.frame_residual if objective == "frame" else sp.residual
    out = {}
    for name, ctrl in (("synth", r.controller), ("integ", Integrator(r.integrator_gain))):
        run = ModalLoop(Plant(TS, DELAY), ctrl, n_sub=N_SUB).simulate(
            turb, sigma, 16384, rng=np.random.default_rng(7))
        series = (run.residual_ms if objective == "science" else run.residual ** 2)[300:]
        out[name] = series.astype(float).sum(axis=1)
        pred = predict(ctrl).sum()
        assert abs(out[name].mean() - pred) < 4.5 * _batch_se(out[name]), (name, pred)
    gain = out["integ"] - out["synth"]
    pred_gain = predict(Integrator(r.integrator_gain)).sum() - predict(r.controller).sum()
    assert pred_gain > 0
    assert abs(gain.mean() - pred_gain) < 4.5 * _batch_se(gain)


def test_noise_gain_bound_holds_on_the_written_controllers():
    # |H_n| <= h on a fine grid for every synthesised (non-fallback) mode; the integrators of
    # these modes have max |H_n| <= 1.15, so h = 1.2 leaves theta = 0 feasible; it binds
    # (unbounded, the synthesis raises |H_n| to 1.26-1.29 on the brightest modes), so the
    # bounded optimum costs more there, never less (a smaller feasible set)
    turb, sigma = _modes(6)
    sp = ScienceSpectra.from_psd(turb.psd, Plant(TS, DELAY), 2 * sigma**2 * TS, n_freq=512, n_alias=8)
    h = 1.2
    r = synthesize(sp, SynthesisSpec(order=6, max_noise_gain=h))
    free = synthesize(sp, SynthesisSpec(order=6))
    assert np.all(r.predicted_cost >= free.predicted_cost * (1 - 1e-6))
    assert np.any(r.predicted_cost > free.predicted_cost * (1 + 1e-4))
    f = np.linspace(0.0, 125.0, 20001)
    hn = np.abs(LoopModel(TS, DELAY, r.controller, "discrete").h_n(f)).max(axis=-1)
    assert np.all(hn[~r.fallback] <= h * (1 + 1e-3))
    assert not r.fallback.all()
    assert np.all(r.predicted_cost <= r.integrator_cost)


def test_parameter_dicts_round_trip_through_json():
    import json

    from fastscc_ctrl.adaptive import AdaptiveConfig
    from fastscc_ctrl.science import TailModel

    for obj in (SynthesisSpec(order=5, max_noise_gain=1.2, objective="science"),
                TailModel(4.0, 0.6), AdaptiveConfig(beta=0.3, objective="science")):
        assert type(obj).from_dict(json.loads(json.dumps(obj.to_dict()))) == obj
