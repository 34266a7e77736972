"""Loop transfer functions: identities, limits, conventions and python-control agreement."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.controllers import FilterController, Integrator, LeakyIntegrator
from fastscc_ctrl.loop import LoopModel, Plant

TS, TAU = 0.004, 0.001
F = np.linspace(0.0, 125.0, 257)


def _discrete_open_loop(g, l, delay):
    """H_OL of the discrete model for C = g / (1 - l z^-1), written here from its definition
    as a python-control transfer function: tau = (m + a) T,
    H_OL = g ((1 - a) z + a) / ((z - l) z^(m+1))."""
    import control

    m = int(np.floor(delay / TS + 1e-9))
    a = delay / TS - m
    a = 0.0 if abs(a) < 1e-9 else a
    return control.tf([g * (1 - a), g * a], np.polymul([1, -l], np.r_[1.0, np.zeros(m + 1)]), TS)


#: (loop controller, gain, leak) of the closed-loop checks below
CLOSED_LOOP_CASES = [(Integrator(0.7), 0.7, 1.0), (LeakyIntegrator(0.7, 0.95), 0.7, 0.95)]


@pytest.mark.parametrize("delay", [0.001, 0.0061])
@pytest.mark.parametrize("ctrl, g, l", CLOSED_LOOP_CASES)
def test_discrete_rejection_and_noise_are_python_control_feedback(ctrl, g, l, delay):
    import control

    # H_rej = feedback(1, L) and H_n = feedback(L, 1), closed by python-control from an open
    # loop written in the test (not from the package's terms), evaluated on the unit circle.
    # Tolerance: both sides evaluate polynomials of degree <= m + 3 with O(1) coefficients at
    # |z| = 1 (absolute error ~ 10 eps); relative to |H_rej| >= ~2 pi f T g^-1 ~ 1e-2 at the
    # lowest f = 0.49 Hz that is ~ 1e-13, so rtol = 1e-10 leaves three orders of margin.
    ref = _discrete_open_loop(g, l, delay)
    loop = LoopModel(Plant(TS, delay, "discrete"), ctrl)
    f = F[1:]
    z = np.exp(2j * np.pi * f * TS)
    assert_allclose(loop.h_rej(f), control.feedback(1, ref)(z), rtol=1e-10)
    assert_allclose(loop.h_n(f), control.feedback(ref, 1)(z), rtol=1e-10)


@pytest.mark.parametrize("ctrl, g, l", CLOSED_LOOP_CASES)
def test_hybrid_rejection_and_noise_are_python_control_feedback(ctrl, g, l):
    import control

    # the hybrid open loop written from its definition (controller by python-control, plant
    # e^{-i w tau} [(1 - e^{-i w T}) / (i w T)]^2) as an FRD, closed by python-control's
    # feedback; one division each side, so agreement to rounding (rtol 1e-10 as above)
    f = F[1:]
    w = 2 * np.pi * f
    c = control.tf([g, 0.0], [1.0, -l], TS)(np.exp(1j * w * TS))
    plant = np.exp(-1j * w * TAU) * ((1 - np.exp(-1j * w * TS)) / (1j * w * TS)) ** 2
    ol = control.frd(c * plant, w)
    loop = LoopModel(Plant(TS, TAU, "hybrid"), ctrl)
    assert_allclose(loop.h_rej(f), control.feedback(1, ol).frdata[0, 0], rtol=1e-10)
    assert_allclose(loop.h_n(f), control.feedback(ol, 1).frdata[0, 0], rtol=1e-10)


@pytest.mark.parametrize("ctrl, delay", [
    (ctrl, delay) for ctrl, _, _ in CLOSED_LOOP_CASES for delay in (0.001, 0.0061)] + [
    (FilterController([0.6], np.convolve([1, -1], [1, -0.5])), 0.001),  # low-pass integrator
    (FilterController([0.2], np.convolve([1, -1], [1, -0.5])), 0.0061)])
def test_discrete_rejection_minus_noise_power_integrates_to_nyquist(ctrl, delay):
    import control

    # Gendron & Lena, A&A 291, 337 (1994), on which the gain optimiser's cost rests: for a
    # stable sampled loop, int_0^{f_n} (|H_rej|^2 - |H_n|^2) df = f_n. With S = H_rej,
    # T = H_n and S + T = 1, |S|^2 - |T|^2 = Re[(S - T) conj(S + T)] = 1 - 2 Re T; Re T is
    # even in f, so int_0^{f_n} Re T df = (1/2) int_{-f_n}^{f_n} T df = t[0] / (2 T_s), t[0]
    # the first sample of T's impulse response (inverse DTFT), and t[0] = 0 because the
    # plant delays by at least one frame (z^-(1+m)). The check fails if H_rej, H_n are not
    # the two closed-loop responses of one causal, stable loop (e.g. a wrong sign or term).
    loop = LoopModel(Plant(TS, delay, "discrete"), ctrl)
    # closed-loop poles by python-control: C(z) = B(z^-1)/A(z^-1) padded to one length is
    # the ratio of two polynomials in z of that degree
    b, a = (np.ravel(c) for c in ctrl.coefficients())
    k = max(b.size, a.size)
    c_tf = control.tf(np.pad(b, (0, k - b.size)), np.pad(a, (0, k - a.size)), TS)
    rho = np.max(np.abs(control.poles(control.feedback(c_tf * loop.plant.to_control(), 1))))
    assert rho < 0.99  # stable (these cases: 0.42 to 0.95), and the bound below holds
    # Trapezoid rule on N = 4096 uniform intervals of [0, f_n]: in theta = 2 pi f T the
    # integrand is an even 2 pi-periodic function, sum_k c_k cos(k theta) with |c_k| <= C rho^k
    # (S and T analytic for |z| > rho); the rule integrates cos(k theta) exactly for k not a
    # multiple of 2N, so its error is ~ C rho^(2N) < 0.99^8192 ~ 1e-36. Rounding: pairwise
    # summation, ~ eps log2(N) relative to sum |y|, which is below 10 f_n / h here (modulus
    # margins down to 0.12, so |S|^2 peaks near 70): ~ 1e-13 of f_n; rtol = 1e-10.
    n = 4096
    f = np.linspace(0.0, loop.nyquist_hz, n + 1)
    y = np.abs(loop.h_rej(f)) ** 2 - np.abs(loop.h_n(f)) ** 2
    h = f[1] - f[0]
    assert h * np.sum(np.abs(y)) < 10 * loop.nyquist_hz
    integral = h * (np.sum(y) - 0.5 * (y[0] + y[-1]))
    assert_allclose(integral, loop.nyquist_hz, rtol=1e-10)
    assert not np.allclose(y, 1.0)  # the integrand is not trivially constant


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
