"""Stability margins: the paper's number, closed forms, identities and python-control."""

import control
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
import scipy.optimize
from scipy.signal import lfilter

from fastscc_ctrl.controllers import Integrator, LeakyIntegrator
from fastscc_ctrl.loop import LoopModel, Plant
from fastscc_ctrl.margins import closed_loop_poles, is_stable, margins, max_stable_gain

TS, TAU = 0.004, 0.001


def test_paper_phase_margin_45_deg():
    # Gerard et al. 2018 sec. 3.2.1: T_s = 4 ms, tau = 1 ms, g = 1.1 -> "45 deg" phase margin.
    # Independently of the package: the hybrid integrator loop has
    # |H_OL| = g sinc^2(fT) / (2 sin(pi f T)) and arg H_OL = -90 deg - 360 f (tau + T/2) deg;
    # solve |H_OL| = 1 with brentq and read PM = 180 deg + arg H_OL there.
    g = 1.1
    f_c = scipy.optimize.brentq(lambda f: g * np.sinc(f * TS) ** 2 / (2 * np.sin(np.pi * f * TS)) - 1,
                                1e-3, 0.5 / TS, xtol=1e-14)
    pm_ref = 90.0 - 360.0 * f_c * (TAU + TS / 2)
    m = margins(LoopModel(TS, TAU, Integrator(g), "hybrid"))
    assert abs(float(m.phase_margin_deg) - pm_ref) < 1e-9
    assert abs(float(m.crossover_hz) - f_c) < 1e-9
    assert round(float(m.phase_margin_deg)) == 45  # the paper's figure, to its precision
    assert bool(m.stable)


def test_hybrid_integrator_closed_forms():
    # phase = -90 deg - 360 f (tau + T/2) deg, so f_180 = 1 / (4 (tau + T/2)), and
    # |H_OL| = g sinc^2(fT) / (2 sin(pi f T)): GM = 2 sin(pi f T) / (g sinc^2(f T)) at f_180.
    g = 0.7
    m = margins(LoopModel(TS, TAU, Integrator(g), model="hybrid"))
    f180 = 1 / (4 * (TAU + TS / 2))
    assert_allclose(m.phase_crossover_hz, f180, rtol=1e-12)
    gm = 2 * np.sin(np.pi * f180 * TS) / (g * np.sinc(f180 * TS) ** 2)
    assert_allclose(m.gain_margin, gm, rtol=1e-10)
    assert_allclose(m.max_stable_gain, g * gm, rtol=1e-10)
    # PM = 90 deg - 360 f_c (tau + T/2) deg at the crossover
    fc = float(m.crossover_hz)
    assert_allclose(g * np.sinc(fc * TS) ** 2 / (2 * np.sin(np.pi * fc * TS)), 1.0, rtol=1e-12)
    assert_allclose(m.phase_margin_deg, 90 - 360 * fc * (TAU + TS / 2), rtol=1e-10)


def _jury_gmax_one_frame(a):
    """Max stable gain for tau = a T (m = 0), derived with the Jury criterion.

    Characteristic polynomial (z - 1) z + g ((1 - a) z + a) = z^2 + (g(1-a) - 1) z + g a.
    For z^2 + a1 z + a0 the Jury conditions are |a0| < 1, 1 + a1 + a0 > 0, 1 - a1 + a0 > 0:
      g a < 1;  g > 0;  2 - g (1 - 2a) > 0.
    So g_max = min(1/a, 2/(1 - 2a)) with each bound absent when its denominator is <= 0.
    """
    b1 = 1 / a if a > 0 else np.inf
    b2 = 2 / (1 - 2 * a) if a < 0.5 else np.inf
    return min(b1, b2)


def _jury_gmax_two_frames(a):
    """Max stable gain for tau = (1 + a) T (m = 1), by the Jury criterion.

    (z - 1) z^2 + g ((1 - a) z + a) = z^3 - z^2 + c1 z + c0 with c1 = g (1 - a), c0 = g a.
    Jury for z^3 + b2 z^2 + b1 z + b0 (b2 = -1): P(1) = c1 + c0 = g > 0;
    -P(-1) = 2 + c1 - c0 > 0, i.e. g (1 - 2a) > -2; |b0| < 1, i.e. g a < 1; and
    |b0^2 - 1| > |b0 b2 - b1|, i.e. 1 - c0^2 > |-c0 - c1| = g (the last condition binds):
    g^2 a^2 + g - 1 < 0, so g < (-1 + sqrt(1 + 4 a^2)) / (2 a^2), and g < 1 for a = 0.
    """
    if a == 0:
        return 1.0
    g_quad = (-1 + np.sqrt(1 + 4 * a * a)) / (2 * a * a)
    other = [1 / a] + ([-2 / (1 - 2 * a)] if a > 0.5 else [])
    return min([g_quad] + [o for o in other if o > 0])


@pytest.mark.parametrize("a", [0.0, 0.1, 0.25, 0.4, 0.5, 0.6, 0.9])
def test_discrete_max_stable_gain_matches_jury(a):
    gmax = max_stable_gain(Plant(TS, a * TS, "discrete"))
    assert_allclose(gmax, _jury_gmax_one_frame(a), rtol=1e-9)
    gmax2 = max_stable_gain(Plant(TS,  (1 + a) * TS, "discrete"))
    assert_allclose(gmax2, _jury_gmax_two_frames(a), rtol=1e-9)


@pytest.mark.parametrize("model", ["hybrid", "discrete"])
@pytest.mark.parametrize("delay, leak", [(0.001, 1.0), (0.0061, 1.0), (0.001, 0.9), (0.0143, 0.97)])
def test_stability_changes_at_max_stable_gain(model, delay, leak):
    gmax = max_stable_gain(Plant(TS, delay, model), leak)
    # at the critical gain the Nyquist curve passes through -1 (independent of is_stable)
    crit = LoopModel(TS, delay, LeakyIntegrator(gmax, leak), model)
    assert abs(complex(crit.h_ol(float(margins(crit).phase_crossover_hz))) + 1) < 1e-9
    assert float(margins(crit).modulus_margin) < 1e-6
    # on either side of it, judged without is_stable: in the discrete model by python-control's
    # closed-loop poles of the sampled loop; in the hybrid one (no poles) by python-control's
    # gain margin of the frequency response, > 1 below the limit and < 1 above it
    for factor, stable in ((0.999, True), (1.001, False)):
        one = LoopModel(TS, delay, LeakyIntegrator(gmax * factor, leak), model)
        if model == "discrete":
            r = np.max(np.abs(control.poles(control.feedback(one.to_control(), 1))))
            assert (r < 1) == stable
        else:
            # 2,000 points: python-control's FRD margins evaluate a spline point by point (its
            # cost grows faster than n: 2.8 s at 20,000 points, 0.2 s at 2,000), and at 2,000
            # its GM here is 1/factor to 1e-12, far inside the 1e-3 this verdict needs
            gm = control.stability_margins(one.to_control(n=2000))[0]
            assert (gm > 1) == stable
        assert bool(is_stable(one)) == stable


def test_paper_case_max_stable_gains_of_design_note():
    assert_allclose(max_stable_gain(Plant(TS, TAU, "discrete")), 4.0, rtol=1e-12)
    # hybrid, tau = T/4: arg H_OL = -90 - 360 f (tau + T/2) = -180 deg at f T = 1/3, where
    # |P / (1 - z^-1)| = sinc^2(1/3) / (2 sin(pi/3)), so g_max = 2 (pi/3)^2 / sin(pi/3)
    assert_allclose(max_stable_gain(Plant(TS, TAU, "hybrid")),
                    2 * (np.pi / 3) ** 2 / np.sin(np.pi / 3), rtol=1e-10)


def test_phase_crossing_exactly_at_nyquist():
    # discrete, tau = T/4: H_OL(z = -1) = (g/2) (-1) (0.75 - 0.25) = -g/4, real: GM = 4/g at f_n.
    m = margins(LoopModel(TS, TAU, Integrator(np.array([0.5, 1.1, 2.0])), "discrete"))
    assert_allclose(m.phase_crossover_hz, 125.0, rtol=0, atol=0)
    assert_allclose(m.gain_margin, 4 / np.array([0.5, 1.1, 2.0]), rtol=1e-12)


@pytest.mark.parametrize("model", ["hybrid", "discrete"])
def test_delay_margin_puts_the_crossover_on_minus_one(model):
    # the delay margin d is the extra pure delay e^{-2 pi i f d} that rotates H_OL(f_c) onto -1
    loop = LoopModel(TS, TAU, LeakyIntegrator(0.9, 0.99), model)
    m = margins(loop)
    fc, dm = float(m.crossover_hz), float(m.delay_margin_s)
    rotated = complex(loop.h_ol(fc)) * np.exp(-2j * np.pi * fc * dm)
    assert abs(rotated + 1) < 1e-9


def test_hybrid_delay_margin_is_an_increase_of_tau():
    # in the hybrid model a longer tau is exactly that pure delay: PM -> 0
    loop = LoopModel(TS, TAU, LeakyIntegrator(0.9, 0.99), "hybrid")
    dm = float(margins(loop).delay_margin_s)
    shifted = margins(LoopModel(TS, TAU + dm, LeakyIntegrator(0.9, 0.99), "hybrid"))
    assert abs(float(shifted.phase_margin_deg)) < 1e-8


@pytest.mark.parametrize("model", ["hybrid", "discrete"])
def test_modulus_margin_and_bandwidth_against_dense_grid(model):
    loop = LoopModel(TS, 0.0023, LeakyIntegrator(np.array([0.3, 1.0, 1.6]), 0.98), model)
    m = margins(loop)
    f = np.linspace(1e-6, 125.0, 2_000_001)
    dist = np.abs(1 + loop.h_ol(f))
    # refined minimum: never above the dense-grid minimum, and within its discretisation
    assert np.all(m.modulus_margin <= dist.min(axis=1) + 1e-15)
    assert_allclose(m.modulus_margin, dist.min(axis=1), rtol=1e-8)
    rej = np.abs(loop.h_rej(f))
    first = np.array([f[np.argmax(row >= 1)] for row in rej])
    assert_allclose(m.correction_bandwidth_hz, first, atol=2 * (f[1] - f[0]))
    assert_allclose(np.abs(loop.h_rej(m.correction_bandwidth_hz))[np.arange(3), np.arange(3)], 1.0,
                    rtol=1e-12)


def test_noise_gain_is_sum_of_squared_impulse_response():
    # discrete: (1/f_n) int_0^{f_n} |H_n|^2 df = sum_k h_n[k]^2 (Parseval)
    for delay, g, l in [(0.001, 1.1, 1.0), (0.001, 0.2, 1.0), (0.0061, 0.5, 0.95)]:
        loop = LoopModel(TS, delay, LeakyIntegrator(g, l), "discrete")
        hn = control.feedback(loop.to_control(), 1)
        impulse = np.zeros(4000)
        impulse[0] = 1.0
        y = lfilter(hn.num[0][0], hn.den[0][0], impulse)
        assert_allclose(margins(loop).noise_gain, np.sum(y ** 2), rtol=1e-8)


def test_vectorised_equals_one_by_one():
    gains = np.linspace(0.05, 3.5, 40)
    loop = LoopModel(TS, 0.0047, LeakyIntegrator(gains, 0.995), "discrete")
    vec = margins(loop)
    for k in (0, 13, 27, 39):
        one = margins(LoopModel(TS, 0.0047, LeakyIntegrator(gains[k], 0.995), "discrete"))
        for name in ("phase_margin_deg", "gain_margin", "modulus_margin", "noise_gain",
                     "correction_bandwidth_hz", "delay_margin_s"):
            assert_allclose(getattr(vec, name)[k], getattr(one, name), rtol=1e-12, equal_nan=True)


def test_unstable_loop_reported_not_raised():
    m = margins(LoopModel(TS, TAU, Integrator(3.0), "hybrid"))
    assert not bool(m.stable)
    assert float(m.gain_margin) < 1 and float(m.phase_margin_deg) < 0
    assert np.isnan(m.delay_margin_s) and np.isnan(m.noise_gain)


def _control_margins(loop, n=20000):
    """python-control's margins with its unreliable answers removed (``n``: FRD points of a
    hybrid loop, ignored for a discrete one).

    Two known failure modes are filtered (checked against our own answer instead):
    a "phase crossing" at w = 0, where the integrator's pole on the unit circle makes the
    response infinite and python-control reports GM ~ 1e-16; and a real crossing exactly at
    Nyquist, which its discrete polynomial solver can miss (python-control issue #87).
    """
    gm, pm, sm, wpc, wgc, wms = control.stability_margins(loop.to_control(n=n), returnall=True)
    keep = wpc > 1e-9
    gm = np.min(gm[keep]) if np.any(keep) else np.inf
    return gm, pm, np.min(sm), wgc / (2 * np.pi)


# python-control evaluates the loop at its integrator pole z = 1 (leak = 1) while searching
@pytest.mark.filterwarnings("ignore:divide by zero:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ts=st.floats(2e-4, 1e-2), ratio=st.floats(0.0, 2.7), frac=st.floats(0.05, 0.95),
       leak=st.floats(0.9, 1.0))
def test_discrete_margins_agree_with_python_control(ts, ratio, frac, leak):
    # python-control solves the discrete polynomial crossing problems exactly: reliable here
    # apart from the two cases filtered in _control_margins.
    delay = ratio * ts
    gain = frac * max_stable_gain(Plant(ts, delay, "discrete"), leak)
    loop = LoopModel(ts, delay, LeakyIntegrator(gain, leak), "discrete")
    m = margins(loop)
    gm, pm, sm, fc = _control_margins(loop)
    assert bool(m.stable)
    if pm.size:  # |H_OL| is monotone for these controllers: at most one crossover
        assert abs(float(m.phase_margin_deg) - pm.min()) < 0.01
        assert_allclose(m.crossover_hz, fc[np.argmin(pm)], rtol=1e-6)
    else:
        assert np.isnan(m.phase_margin_deg)
    h_ny = complex(loop.h_ol(0.5 / ts))
    if np.isclose(h_ny.imag, 0, atol=1e-12 * abs(h_ny)) and 1 / abs(h_ny) < gm:
        assert_allclose(m.gain_margin, 1 / abs(h_ny), rtol=1e-10)  # crossing at Nyquist
        assert float(m.phase_crossover_hz) == 0.5 / ts
    else:
        assert_allclose(m.gain_margin, gm, rtol=1e-6)
    # ours is |1 + H_OL| evaluated at our minimiser, so it can only be above the true minimum;
    # python-control's polynomial root for d|1 + H|/dw is at times 1e-6 off it, so compare
    # one-sidedly: never above python-control's, and within 1e-5 below it
    assert float(m.modulus_margin) <= sm * (1 + 1e-9)
    assert float(m.modulus_margin) >= sm * (1 - 1e-5)


# 8 drawn examples (as before) and the domain's corner of largest gain and no leak. The
# oracle's cost is its FRD size, not the example count: python-control's FRD margins
# evaluate a spline point by point, 2.9 s per example on 20,000 points, 0.4 s on 4,000.
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example(ratio=0.0, frac=0.9, leak=1.0)
@given(ratio=st.floats(0.0, 1.5), frac=st.floats(0.1, 0.9), leak=st.floats(0.95, 1.0))
def test_hybrid_margins_agree_with_python_control_frd(ratio, frac, leak):
    # python-control's FRD margins interpolate the response between points and bracket on the
    # grid; on a uniform grid to Nyquist that is reliable unless a crossing sits right at the
    # last grid point, which these gains (<= 0.9 g_max, tau <= 1.5 T) avoid. On 4,000 points
    # it is as good as on 20,000 here: over the four corners of the domain and 8 draws its PM
    # was within 1e-10 deg of ours, its GM and modulus margin within 1e-12 relative (both
    # grids), far inside the tolerances below.
    delay = ratio * TS
    gain = frac * max_stable_gain(Plant(TS, delay, "hybrid"), leak)
    loop = LoopModel(TS, delay, LeakyIntegrator(gain, leak), "hybrid")
    m = margins(loop)
    gm, pm, sm, fc = _control_margins(loop, n=4000)
    assert abs(float(m.phase_margin_deg) - pm.min()) < 0.05
    if np.isfinite(gm):
        assert_allclose(m.gain_margin, gm, rtol=2e-3)
    assert_allclose(m.modulus_margin, sm, rtol=2e-3)


def test_tiny_gains_are_stable_and_long_delays_are_fast():
    loop = LoopModel(TS, TAU, Integrator(np.array([1e-13, 1e-12, 1e-11])), "discrete")
    assert is_stable(loop).all()
    # 250 frames of delay: the critical-gain criterion, no 252 x 252 eigenproblem per loop;
    # it agrees with the poles where both apply (62 frames)
    long = LoopModel(TS, 250 * TS, Integrator(np.array([0.5, 1.5]) * max_stable_gain(Plant(TS, 250 * TS, "discrete"))), "discrete")
    assert is_stable(long).tolist() == [True, False]
    mid = 62 * TS + 0.3 * TS
    g = np.array([0.99, 1.01]) * max_stable_gain(Plant(TS, mid, "discrete"))
    r = np.max(np.abs(closed_loop_poles(LoopModel(TS, mid, Integrator(g), "discrete"))), axis=-1)
    assert (r < 1).tolist() == [True, False]
    with pytest.raises(ValueError, match="delay must be in"):
        LoopModel(TS, 1001 * TS, Integrator(0.1))
