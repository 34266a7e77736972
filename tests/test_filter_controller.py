"""Any linear controller through the loop core, the modal simulator and the pseudo open loop."""

import control
import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from fastscc_ctrl import FilterController, Integrator, LeakyIntegrator, LoopModel, margins
from fastscc_ctrl.controllers import controller_from_dict
from fastscc_ctrl.margins import (characteristic_polynomial, closed_loop_poles, is_stable,
                                  max_stable_gain, max_stable_scale)
from fastscc_ctrl.modal import ModalLoop, TimeSeriesTurbulence
from fastscc_ctrl.pol import REJECTION_FLOOR, pseudo_open_loop, pseudo_open_loop_psd
from fastscc_ctrl.loop import Plant

TS, TAU = 0.004, 0.001

# second-order controllers: an integrator with an extra pole (a low-pass), and one with an
# extra zero (a lead), C = g (1 - q z^-1) / ((1 - z^-1)(1 - p z^-1))
SECOND_ORDER = [
    FilterController([0.6], np.convolve([1, -1], [1, -0.5])),
    FilterController([0.9, -0.45], np.convolve([1, -1], [1, -0.3])),
    FilterController([0.4, 0.1], np.convolve([1, -0.98], [1, 0.2])),
]


def test_validation_names_the_argument():
    with pytest.raises(ValueError, match="a\\[..., 0\\]"):
        FilterController([1.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="b must be finite"):
        FilterController([np.nan], [1.0])
    with pytest.raises(ValueError, match="at least one coefficient"):
        FilterController([], [1.0])
    with pytest.raises(ValueError, match="broadcast"):
        FilterController(np.ones((3, 1)), np.ones((2, 2)))


def test_integrators_are_filter_controllers():
    g = np.array([0.2, 1.1])
    for c, a in ((Integrator(g), [1.0, -1.0]), (LeakyIntegrator(g, 0.9), [1.0, -0.9])):
        b_all, a_all = c.coefficients()
        assert_allclose(b_all[:, 0], g)
        assert_allclose(a_all, np.broadcast_to(a, (2, 2)))
        z = np.exp(1j * np.linspace(0.1, 3.0, 7))
        assert_allclose(c.as_filter().c_of_z(z), c.c_of_z(z), rtol=1e-14)


@pytest.mark.parametrize("c", SECOND_ORDER)
def test_python_control_round_trip(c):
    tf = c.to_control(TS)
    assert tf.dt == TS
    z = np.exp(1j * np.linspace(0.05, 3.1, 11))
    assert_allclose(tf(z), c.c_of_z(z), rtol=1e-12)  # python-control's evaluation
    back = FilterController.from_control(tf)
    assert_allclose(back.c_of_z(z), c.c_of_z(z), rtol=1e-12)
    assert_allclose(controller_from_dict(c.to_dict()).c_of_z(z), c.c_of_z(z))


def test_from_control_refuses_improper_and_continuous():
    with pytest.raises(ValueError, match="proper"):
        FilterController.from_control(control.tf([1.0, 0.0, 0.0], [1.0, -1.0], TS))
    with pytest.raises(ValueError, match="discrete"):
        FilterController.from_control(control.tf([1.0], [1.0, 1.0]))


def test_filter_and_real_time_state_equal_lfilter_per_mode():
    rng = np.random.default_rng(3)
    b = rng.uniform(0, 0.5, (5, 3))
    a = np.c_[np.ones(5), -rng.uniform(0, 0.5, (5, 2))]
    c = FilterController(b, a)
    y = rng.standard_normal((200, 5))
    u = c.filter(y)
    for k in range(5):  # scipy's direct-form filter, one mode at a time
        assert_allclose(u[:, k], scipy.signal.lfilter(b[k], a[k], y[:, k]), atol=1e-12)
    state = c.make_state()
    assert_allclose(np.array([state.step(row) for row in y]), u, atol=1e-12)


@pytest.mark.parametrize("model", ["hybrid", "discrete"])
def test_integrator_written_as_filter_has_the_integrators_margins(model):
    g = np.array([0.05, 0.2, 1.1, 2.4, 3.9])
    fast = margins(LoopModel(TS, TAU, Integrator(g), model))
    general = margins(LoopModel(TS, TAU, FilterController(g[:, None], [1.0, -1.0]), model))
    for name in ("stable", "phase_margin_deg", "crossover_hz", "gain_margin", "phase_crossover_hz",
                 "delay_margin_s", "modulus_margin", "correction_bandwidth_hz", "noise_gain",
                 "max_stable_scale"):
        assert_allclose(getattr(general, name), getattr(fast, name), rtol=1e-8, atol=1e-12,
                        err_msg=name)
    assert_allclose(general.max_stable_scale * g, max_stable_gain(Plant(TS, TAU, model)), rtol=1e-9)


# python-control evaluates the loop at its integrator pole z = 1 while searching crossings
@pytest.mark.filterwarnings("ignore:divide by zero:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")
@pytest.mark.parametrize("delay", [0.001, 0.0045, 0.0107])
@pytest.mark.parametrize("c", SECOND_ORDER)
def test_second_order_margins_agree_with_python_control(c, delay):
    loop = LoopModel(TS, delay, c, "discrete")
    m = margins(loop)
    gm, pm, sm, wpc, wgc, wms = control.stability_margins(loop.to_control(), returnall=True)
    gm, wpc = np.atleast_1d(gm), np.atleast_1d(wpc)
    # python-control misses real crossings exactly at Nyquist (its issue #87): compare the
    # phase crossovers strictly inside the band, where both find the same ones
    inside = (wpc > 1e-6) & (wpc < np.pi / TS * (1 - 1e-9))
    if float(m.phase_crossover_hz) < 0.5 / TS * (1 - 1e-9):
        assert_allclose(float(m.gain_margin), np.min(gm[inside]), rtol=1e-8)
        assert_allclose(float(m.phase_crossover_hz),
                        wpc[inside][np.argmin(gm[inside])] / (2 * np.pi), rtol=1e-8)
    assert_allclose(float(m.phase_margin_deg), np.min(pm), atol=1e-7)
    # python-control's modulus margin is its polynomial root, at times 1e-6 off the minimum;
    # ours is evaluated at our minimiser, so it can only be above the true minimum
    assert float(m.modulus_margin) <= np.min(sm) * (1 + 1e-9) + 1e-6


@pytest.mark.parametrize("delay", [0.001, 0.0045, 0.0107])
@pytest.mark.parametrize("c", SECOND_ORDER)
def test_stability_verdict_agrees_with_closed_loop_poles_both_sides_of_the_limit(c, delay):
    k = float(max_stable_scale(LoopModel(TS, delay, c, "discrete")))
    assert np.isfinite(k) and k > 0
    for factor, stable in ((0.999, True), (1.001, False)):
        loop = LoopModel(TS, delay, c.scaled(k * factor), "discrete")
        # python-control's poles of the closed sampled loop, built by python-control
        r = np.max(np.abs(control.poles(control.feedback(loop.to_control(), 1))))
        assert (r < 1) == stable
        assert bool(is_stable(loop)) == stable
        assert (np.max(np.abs(closed_loop_poles(loop))) < 1) == stable


def test_characteristic_polynomial_is_python_controls_closed_loop_denominator():
    c = SECOND_ORDER[1]
    loop = LoopModel(TS, 0.0061, c, "discrete")
    poles = np.sort_complex(control.poles(control.feedback(loop.to_control(), 1)))
    ours = np.roots(characteristic_polynomial(loop))
    ours = np.sort_complex(ours[np.abs(ours) > 1e-9])  # python-control drops z = 0 roots
    assert_allclose(ours, poles[np.abs(poles) > 1e-9], atol=1e-8)


def test_conditionally_stable_controller_reports_its_stable_interval():
    # an integrator that is unstable at small scalings: an unstable controller pole (1.2)
    # needs enough gain to be stabilised; k = 1 stable in the discrete model
    c = FilterController([0.9, -0.45], np.convolve([1, -1], [1, -1.2]))
    loop = LoopModel(TS, 0.0, c, "discrete")
    k = float(max_stable_scale(loop))
    scan = np.geomspace(1e-3, 1e2, 2000)
    stable = is_stable(LoopModel(TS, 0.0, c.scaled(scan), "discrete"))
    if bool(is_stable(loop)):
        # the interval of stable k that contains 1 ends at k
        assert not stable[0]
        above = scan[(scan > 1) & ~stable]
        assert above[0] == pytest.approx(k, rel=5e-3)
    else:
        assert np.isnan(k)


def test_modal_run_of_integrator_as_filter_equals_the_integrators():
    rng = np.random.default_rng(5)
    x = rng.standard_normal((4 * 300, 3)).cumsum(axis=0) * 0.1
    g = np.array([0.3, 0.9, 1.6])
    a = ModalLoop(Plant(TS, TAU), Integrator(g)).simulate(TimeSeriesTurbulence(x))
    b = ModalLoop(Plant(TS, TAU), FilterController(g[:, None], [1.0, -1.0])).simulate(TimeSeriesTurbulence(x))
    assert_allclose(b.residual, a.residual, atol=1e-12)
    assert_allclose(b.commands, a.commands, atol=1e-12)
    assert_allclose(b.residual_ms, a.residual_ms, atol=1e-12)


@pytest.mark.parametrize("delay", [0.0, 0.001, 0.0061])
def test_modal_simulator_runs_any_controller_exactly(delay):
    # the frame-averaged residual of the sampled loop is e = phibar / (1 + C P) with
    # P = z^-(1+m) ((1 - a) + a z^-1): with C = B/A, e = A / (A + B P) phibar, computed here
    # by scipy's lfilter, independently of the simulator's recursion
    rng = np.random.default_rng(2)
    n_sub, n_frames = 4, 400
    x = rng.standard_normal((n_sub * n_frames, 3)).cumsum(axis=0) * 0.05
    ctrl = FilterController([[0.6, 0.0], [0.9, -0.45], [0.4, 0.1]],
                            [np.convolve([1, -1], [1, -0.5]), np.convolve([1, -1], [1, -0.3]),
                             np.convolve([1, -0.98], [1, 0.2])])
    run = ModalLoop(Plant(TS, delay), ctrl, n_sub).simulate(TimeSeriesTurbulence(x))
    phibar = x.reshape(n_frames, n_sub, 3).mean(axis=1)
    m = int(np.floor(delay / TS + 1e-9))
    a = delay / TS - m
    plant = np.r_[np.zeros(1 + m), 1 - a, a]
    for k in range(3):
        b_k, a_k = ctrl.b[k], ctrl.a[k]
        den = np.polyadd(np.r_[a_k, np.zeros(plant.size + b_k.size)],
                         np.r_[np.convolve(b_k, plant), np.zeros(a_k.size + 1)])
        e = scipy.signal.lfilter(a_k, den, phibar[:, k])
        assert_allclose(run.residual[:, k], e, atol=1e-10)
        # and the commands are the controller applied to the measurements
        assert_allclose(run.commands[:, k], scipy.signal.lfilter(b_k, a_k, run.measurements[:, k]),
                        atol=1e-10)


def test_pseudo_open_loop_inverts_any_controllers_closed_loop():
    rng = np.random.default_rng(8)
    n_sub, n_frames = 2, 600
    x = rng.standard_normal((n_sub * n_frames, 3)).cumsum(axis=0) * 0.05
    ctrl = FilterController(np.array([[0.6], [0.5], [0.3]]),
                            [np.convolve([1, -1], [1, -0.5])] * 3)
    run = ModalLoop(Plant(TS, TAU), ctrl, n_sub).simulate(TimeSeriesTurbulence(x))
    # POL = y + DM average = the frame-averaged turbulence, exactly (no noise here)
    assert_allclose(pseudo_open_loop(run.measurements, LoopModel(Plant(TS, TAU), ctrl)), run.turbulence, atol=1e-9)


def test_psd_pseudo_open_loop_divides_by_a_known_rejection_with_its_floor():
    # PSD_CL = |H_rej|^2 PSD_OL with |H_rej|^2 from python-control's closed loop: the estimate
    # returns PSD_OL where |H_rej|^2 >= floor and PSD_CL / floor below it
    c = SECOND_ORDER[0]
    loop = LoopModel(TS, TAU, c, "discrete")
    f = np.linspace(0.1, 125, 400)
    rej = control.feedback(1, loop.to_control())  # 1 / (1 + H_OL)
    rej2 = np.abs(rej(np.exp(2j * np.pi * f * TS))) ** 2
    psd_ol = (1 + (f / 5.0) ** 2) ** -1.0
    psd_cl = (rej2 * psd_ol)[:, None]
    got = pseudo_open_loop_psd(f, psd_cl, LoopModel(Plant(TS, TAU), c))[:, 0]
    ok = rej2 >= REJECTION_FLOOR
    assert ok.any() and (~ok).any()
    assert_allclose(got[ok], psd_ol[ok], rtol=1e-9)
    assert_allclose(got[~ok], psd_cl[~ok, 0] / REJECTION_FLOOR, rtol=1e-9)


def test_retune_continues_from_the_actual_history():
    # scipy.signal.lfiltic builds the direct-form state of the new filter from the past
    # inputs and outputs; lfilter from that state is what the retuned FilterState must give
    rng = np.random.default_rng(5)
    b1, a1 = np.array([0.4, -0.1, 0.05]), np.array([1.0, -0.7, -0.2])
    b2, a2 = np.array([0.9, 0.3, -0.2]), np.array([1.0, -0.5, -0.4])
    y = rng.standard_normal(120)
    state = FilterController(b1, a1).make_state()
    u = [state.step(v) for v in y[:60]]
    state.retune(b2, a2)
    u += [state.step(v) for v in y[60:]]
    zi = scipy.signal.lfiltic(b2, a2, np.array(u[:60])[::-1], y[:60][::-1])  # (outputs, inputs)
    ref = scipy.signal.lfilter(b2, a2, y[60:], zi=zi)[0]
    assert_allclose(np.array(u[60:]), ref, atol=1e-12)
    # an integrator keeps its accumulated command: u_k = u_{k-1} + g' y_k after the switch
    s = Integrator(np.full(2, 0.2)).make_state()
    yy = rng.standard_normal((50, 2))
    uu = np.array([s.step(v) for v in yy[:30]])
    s.retune(np.full((2, 1), 0.7), np.tile([1.0, -1.0], (2, 1)))
    uu2 = np.array([s.step(v) for v in yy[30:]])
    assert_allclose(uu2, uu[-1] + 0.7 * np.cumsum(yy[30:], axis=0), atol=1e-12)
    b_now, a_now = s.coefficients()
    assert_allclose(b_now[:, 0], 0.7)
    assert_allclose(a_now, [[1.0, -1.0]] * 2)
    with pytest.raises(ValueError, match="shapes"):
        s.retune([0.5, 0.1], [1.0, -1.0])
