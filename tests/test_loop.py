"""Loop transfer functions: identities, limits, conventions and python-control agreement."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.controllers import Integrator, LeakyIntegrator
from fastscc_ctrl.loop import LoopModel, Plant

TS, TAU = 0.004, 0.001
F = np.linspace(0.0, 125.0, 257)


@pytest.mark.parametrize("model", ["hybrid", "discrete"])
@pytest.mark.parametrize("ctrl", [Integrator(0.7), LeakyIntegrator(0.7, 0.95)])
def test_rejection_plus_noise_is_one(model, ctrl):
    loop = LoopModel(TS, TAU, ctrl, model)
    assert_allclose(loop.h_rej(F) + loop.h_n(F), 1.0, atol=1e-14)
    f = F[1:]
    assert_allclose(loop.h_rej(f), 1 / (1 + loop.h_ol(f)), rtol=1e-12)


@pytest.mark.parametrize("model", ["hybrid", "discrete"])
def test_zero_gain_limit_rejects_nothing(model):
    loop = LoopModel(TS, TAU, Integrator(1e-9), model)
    assert_allclose(np.abs(loop.h_rej(F[1:])), 1.0, atol=1e-6)


@pytest.mark.parametrize("model", ["hybrid", "discrete"])
def test_dc_rejection(model):
    g, l = 0.5, 0.9
    assert LoopModel(TS, TAU, Integrator(g), model).h_rej(0.0) == 0.0
    # leaky: H_OL(0) = g / (1 - l) since P(0) = 1, so H_rej(0) = (1 - l) / (1 - l + g)
    leaky = LoopModel(TS, TAU, LeakyIntegrator(g, l), model)
    assert_allclose(leaky.h_rej(0.0), (1 - l) / (1 - l + g), rtol=1e-14)
    assert_allclose(leaky.h_ol(0.0), g / (1 - l), rtol=1e-14)


def test_hybrid_phase_is_integrator_plus_pure_delay():
    # integrator: arg 1/(1 - e^{-iwT}) = wT/2 - pi/2; plant: -w(tau + T); total -pi/2 - w(tau + T/2)
    f = np.linspace(1.0, 124.0, 50)
    h = LoopModel(TS, TAU, Integrator(1.0), "hybrid").h_ol(f)
    expect = -np.pi / 2 - 2 * np.pi * f * (TAU + TS / 2)
    assert_allclose(np.unwrap(np.angle(h)), expect, atol=1e-12)
    # |H_OL| = g sinc^2(fT) / (2 sin(pi f T))
    assert_allclose(np.abs(h), np.sinc(f * TS) ** 2 / (2 * np.sin(np.pi * f * TS)), rtol=1e-12)


def test_outer_broadcast_over_gains_and_frequencies():
    gains = np.linspace(0.1, 2.0, 7)
    loop = LoopModel(TS, TAU, LeakyIntegrator(gains, 0.98), "discrete")
    h = loop.h_rej(F)
    assert h.shape == (7, F.size)
    for k, g in enumerate(gains):
        assert_allclose(h[k], LoopModel(TS, TAU, LeakyIntegrator(g, 0.98), "discrete").h_rej(F))
    grid = LoopModel(TS, TAU, LeakyIntegrator(gains[:, None], np.array([0.9, 1.0])))
    assert grid.h_ol(F).shape == (7, 2, F.size)


@pytest.mark.parametrize("delay", [0.0, 0.001, 0.004, 0.006, 0.0113])
def test_discrete_to_control_matches_an_independent_python_control_system(delay):
    import control

    g, l = 0.8, 0.97
    loop = LoopModel(TS, delay, LeakyIntegrator(g, l), "discrete")
    sys = loop.to_control()
    assert sys.dt == TS
    # built here from the model's definition: tau = (m + a) T,
    # H_OL = g ((1 - a) z + a) / ((z - l) z^(m+1)), evaluated by python-control
    m = int(np.floor(delay / TS + 1e-9))
    a = delay / TS - m
    a = 0.0 if abs(a) < 1e-9 else a
    ref = control.tf([g * (1 - a), g * a], np.polymul([1, -l], np.r_[1.0, np.zeros(m + 1)]), TS)
    z = np.exp(2j * np.pi * F[1:] * TS)
    assert_allclose(sys(z), ref(z), rtol=1e-10)
    assert_allclose(loop.h_ol(F[1:]), ref(z), rtol=1e-10)


def test_hybrid_to_control_is_the_frd_of_an_independent_evaluation():
    import control

    g = 1.1
    loop = LoopModel(TS, TAU, Integrator(g), "hybrid")
    frd = loop.to_control(n=1000)
    assert isinstance(frd, control.FrequencyResponseData)
    assert_allclose(frd.omega[-1], 2 * np.pi * 125.0)
    # controller by python-control, times the hybrid plant written from its definition:
    # e^{-i w tau} [(1 - e^{-i w T}) / (i w T)]^2 (WFS box and zero-order hold)
    w = frd.omega
    c = control.tf([g, 0.0], [1.0, -1.0], TS)(np.exp(1j * w * TS))
    plant = np.exp(-1j * w * TAU) * ((1 - np.exp(-1j * w * TS)) / (1j * w * TS)) ** 2
    assert_allclose(frd.frdata[0, 0], c * plant, rtol=1e-9)
    assert_allclose(frd(1j * w[::97]), (c * plant)[::97], rtol=1e-9)  # python-control evaluates at s = i w


def test_discrete_delay_convention_is_dm_average_over_frame():
    # tau = (m + a) T: a sample of the DM average is (1 - a) u[k-1-m] + a u[k-2-m]; an impulse
    # u[0] = 1 therefore shows up as (1 - a) at k = 1 + m and a at k = 2 + m.
    for delay, (m, a) in [(0.001, (0, 0.25)), (0.004, (1, 0.0)), (0.010, (2, 0.5))]:
        assert (Plant(TS, delay).m, Plant(TS, delay).a) == (m, pytest.approx(a))
        loop = LoopModel(TS, delay, Integrator(1.0), "discrete")
        f = np.fft.rfftfreq(64, TS)
        p = loop.plant.response(f)
        taps = np.fft.irfft(p, 64)
        expect = np.zeros(64)
        expect[1 + m] += 1 - a
        expect[2 + m] += a
        assert_allclose(taps, expect, atol=1e-12)


@pytest.mark.parametrize("kwargs, name", [
    (dict(ts=0.0, delay=0.001), "ts"), (dict(ts=-1.0, delay=0.001), "ts"),
    (dict(ts=0.004, delay=-0.001), "delay"), (dict(ts=float("nan"), delay=0.0), "ts")])
def test_bad_loop_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        LoopModel(controller=Integrator(0.5), **kwargs)


def test_bad_controller_parameters():
    with pytest.raises(ValueError, match="gain"):
        Integrator(-0.1)
    for leak in (0.0, 1.01, -0.5):
        with pytest.raises(ValueError, match="leak"):
            LeakyIntegrator(0.5, leak)
    with pytest.raises(ValueError, match="model"):
        LoopModel(TS, TAU, Integrator(0.5), "continuous")


def test_dict_round_trip():
    loop = LoopModel(TS, 0.0061, LeakyIntegrator(0.4, 0.97), "discrete")
    again = LoopModel.from_dict(loop.to_dict())
    assert again == loop
