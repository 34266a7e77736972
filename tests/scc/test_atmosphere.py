"""The post-AO atmospheres: layers with boiling, the XAO residual and phase cubes.

Checked against analytic forms: the structure function of the screens' spectrum (and its
normalisation against the von Karman PSD), the AR(1) temporal PSD of a boiling layer's modes,
the XAO residual against the servo-lag formula and against the package's time-domain modal
loop run on the same layer, and a cube written and read back against the in-memory screen.
"""

import math

import numpy as np
import pytest
import scipy.signal

from fastscc_ctrl.controllers import FilterController, Integrator
from fastscc_ctrl.loop import LoopModel, Plant
from fastscc_ctrl.modal import ModalLoop
from fastscc_ctrl.modal.turbulence import TimeSeriesTurbulence
from fastscc_ctrl.scc.atmosphere import (AtmosphereConfig, FourierAtmosphere, Layer, read_phase_cube,
                                         screen_size_for, write_phase_cube)
from fastscc_ctrl.studies.closed_loop import SimulationConfig

SMALL_SCC = {"n_pupil": 32, "n_actuators": 16, "dark_hole_size": 8.0, "effective_iwa": 3.0,
             "detector_radius": 12.0, "detector_sampling": 4, "fpm_sampling": 8}


def _config(atmosphere, **scc):
    return SimulationConfig.from_dict({"scc": {**SMALL_SCC, **scc}, "atmosphere": atmosphere})


def _mode(n, kx, ky, phase=0.0):
    """A zero-mean cosine of (kx, ky) cycles per pupil over the pupil (a pattern Q)."""
    x = (np.arange(n) - (n - 1) / 2) / n
    pupil = (x[None, :] ** 2 + x[:, None] ** 2) <= 0.25
    q = np.cos(2 * np.pi * (kx * x[None, :] + ky * x[:, None]) + phase) * pupil
    return q - pupil * q[pupil].mean(), pupil


def test_config_tables_and_errors():
    cfg = _config({"model": "layers", "layers": [{"weight": 2, "speed": 5, "direction_deg": 30,
                                                  "coherence_time": 0.2}, {"speed": 12}]})
    assert cfg.atmosphere.layers[0] == Layer(2.0, 5.0, 30.0, 0.2)
    assert math.isinf(cfg.atmosphere.layers[1].coherence_time)
    again = SimulationConfig.from_dict(cfg.to_dict())
    assert again.atmosphere == cfg.atmosphere
    for bad, word in (({"model": "turbulent"}, "model"), ({"layers": [{"speed": -1}]}, "speed"),
                      ({"layers": [{"gusts": 1}]}, "gusts"), ({"ao": {"gain": 2.5}}, "gain"),
                      ({"model": "cube"}, "cube"), ({"model": "xao", "r0": -1}, "r0")):
        with pytest.raises(ValueError, match=word):
            AtmosphereConfig.from_dict(bad)


def test_screen_size_rule():
    # a frozen layer must not cross its screen: 10 m/s x 1 s / 8 m = 1.25 D + 1 -> 4 D
    assert screen_size_for([Layer(speed=10.0)], 8.0, 1.0) == 4
    with pytest.raises(ValueError, match="coherence_time"):
        screen_size_for([Layer(speed=25.0)], 8.0, 60.0)
    # boiling decorrelates it: 5 v tau / D = 5 x 25 x 0.1 / 8 = 1.6 D -> 2 D, for any duration
    assert screen_size_for([Layer(speed=25.0, coherence_time=0.1)], 8.0, 60.0) == 2


def test_structure_function_and_normalisation():
    """Empirical D(r) of many screens against the spectrum's exact D(r) on the grid, and that
    against the von Karman PSD integrated over the same band on a 4x finer grid."""
    cfg = _config({"model": "layers", "r0": 0.2, "outer_scale": 30.0, "layers": [{"speed": 0.0}]})
    lags = np.array([1, 2, 4, 8])
    emp = np.zeros(lags.size)
    n_screens = 60
    for seed in range(n_screens):
        a = FourierAtmosphere(cfg, np.random.default_rng(seed), 0.01)
        s = a.opd(0.0)
        emp += [np.mean((s[:, r:] - s[:, :-r]) ** 2) for r in lags]
    emp /= n_screens
    k = a._k
    exact = np.array([2 * np.sum(a.power * (1 - np.cos(2 * np.pi * k[None, :] * r * a.pixel))) for r in lags])
    # each screen's mean over ~32 x 32 pixel pairs of a chi^2 quantity: the relative SE of
    # the mean of 60 screens is below 1 / sqrt(60 x (effective independent pairs ~ 10)) = 4 %
    np.testing.assert_allclose(emp, exact, rtol=0.12)
    # the normalisation: the same band of the von Karman PSD on a 4x finer grid (a factor 2 or
    # 2 pi wrong in the per-bin variance would be off by >= 2x); at small lags the fine sum
    # differs from the coarse only by the Riemann error of the first bins (< 3 % here)
    ns, px, l0 = a.n_screen, a.pixel, 30.0
    kf = np.fft.fftfreq(4 * ns, d=px / 4)
    kf = kf[np.abs(kf) <= np.max(np.abs(k))]
    k2 = kf[None, :] ** 2 + kf[:, None] ** 2
    psd = 0.0229 * 0.2 ** (-5 / 3) * (500e-9 / (2 * np.pi)) ** 2 * (k2 + l0**-2) ** (-11 / 6)
    psd[k2 == 0] = 0.0
    dk2 = (kf[1] - kf[0]) ** 2
    fine = np.array([2 * np.sum(psd * dk2 * (1 - np.cos(2 * np.pi * kf[None, :] * r * px))) for r in lags[:2]])
    np.testing.assert_allclose(exact[:2], fine, rtol=0.03)


def test_boiling_layer_temporal_psd():
    """A boiling layer's windowed mode, sampled once a frame: its PSD is the AR(1) line
    sum_k' P_k' |q_k'|^2 (T/2) [G(f - k'.v) + G(f + k'.v)], G = (1 - rho^2) / |1 - rho e^(-2 pi i f T)|^2."""
    tau, v = 0.02, 6.0
    cfg = _config({"model": "layers", "layers": [{"speed": v, "coherence_time": tau}]}, atmosphere_exponent=2.0)
    q, _ = _mode(32, 4.5, 1.5)
    ts, n = cfg.scc.frame_time, 2048
    f = np.fft.rfftfreq(256, ts)
    est = np.zeros(f.size)
    n_seeds = 6
    for seed in range(n_seeds):
        a = FourierAtmosphere(cfg, np.random.default_rng(seed), n * ts)
        y = np.array([np.sum(a.opd(i * ts) * q) for i in range(n)])
        est += scipy.signal.welch(y, fs=1 / ts, nperseg=256, window="hann")[1]
    est /= n_seeds
    rho = math.exp(-ts / tau)
    ns = a.n_screen
    pad = np.zeros((ns, ns))
    pad[:32, :32] = q
    weight = a.power * np.abs(np.fft.fft2(pad)) ** 2
    fk = a._k[None, :] * v + 0 * a._k[:, None]
    sel = weight > weight.max() * 1e-8

    def g(x):
        return (1 - rho**2) / np.abs(1 - rho * np.exp(-2j * np.pi * x * ts)) ** 2

    model = np.array([np.sum(weight[sel] * ts / 2 * (g(fi - fk[sel]) + g(fi + fk[sel]))) for fi in f]) * 2
    band = (f > 0) & (f < 0.9 / (2 * ts))
    # Welch, 2048 / 256 x 2 - 1 = 15 Hann segments x 6 seeds ~ 90 x 0.9 dof-equivalent: the
    # relative SE of a bin is ~ 1 / sqrt(48) = 15 %; averaged over 8-bin bands, ~5 %; the
    # window's leakage on the line's slopes adds a few %
    ratio = np.add.reduceat(est[band], np.arange(0, band.sum(), 8)) / np.add.reduceat(model[band], np.arange(0, band.sum(), 8))
    assert np.all(np.abs(ratio - 1) < 0.2), ratio
    assert abs(np.sum(est[band]) / np.sum(model[band]) - 1) < 0.06


def test_xao_residual_against_servo_lag_and_time_domain_loop():
    """One frozen layer behind the AO: the model's per-mode variance equals the servo-lag sum
    sum_k' |H_rej(k'.v)|^2 P_in(k') |q_k'|^2, and the package's modal loop run in the time
    domain on the same layer's raw mode leaves the same residual."""
    ao = {"n_actuators": 16, "frame_rate": 500.0, "delay": 2e-3, "gain": 0.4, "aliasing": False}
    layer = [{"speed": 12.0, "direction_deg": 20.0}]
    xao = _config({"model": "xao", "r0": 0.15, "outer_scale": 25.0, "layers": layer, "ao": ao})
    raw = _config({"model": "layers", "r0": 0.15, "outer_scale": 25.0, "layers": layer})
    q, _ = _mode(32, 3.0, 2.0, 0.3)
    duration = 1.6
    a_x = FourierAtmosphere(xao, np.random.default_rng(5), duration + 0.1)
    a_r = FourierAtmosphere(raw, np.random.default_rng(5), duration + 0.1)
    pad = np.zeros((a_x.n_screen,) * 2)
    pad[:32, :32] = q
    q2 = np.abs(np.fft.fft2(pad)) ** 2
    k = a_x._k
    fv = k[None, :] * a_r.layers[0].velocity[0] + k[:, None] * a_r.layers[0].velocity[1]
    loop = LoopModel(Plant(1 / ao["frame_rate"], ao["delay"], "hybrid"), Integrator(ao["gain"]))
    kc = ao["n_actuators"] / (2 * 8.0)
    inside = (np.abs(k)[None, :] < kc) & (np.abs(k)[:, None] < kc)
    servo = np.where(inside, np.abs(loop.h_rej(np.abs(fv))) ** 2, 1.0) * a_r.power
    np.testing.assert_allclose(a_x.projection_variance(q[None])[0], np.sum(servo * q2), rtol=1e-9)
    # time domain: the raw mode on a fine grid of 4 samples per AO frame, through the loop
    n_sub, t_ao = 4, 1 / ao["frame_rate"]
    times = (np.arange(int(duration / t_ao) * n_sub) + 0.5) * t_ao / n_sub
    y_raw = np.array([np.sum(a_r.opd(t) * q) for t in times])
    y_xao = np.array([np.sum(a_x.opd(t) * q) for t in times])
    run = ModalLoop(Plant(t_ao, ao["delay"]), Integrator(ao["gain"]), n_sub=n_sub).simulate(
        TimeSeriesTurbulence(y_raw))
    skip = 100  # frames of transient (the loop's poles decay by 1e-3 within ~40 frames)
    td = float(np.mean(run.residual_ms[skip:, 0]))
    fd = float(np.mean(y_xao[skip * n_sub:] ** 2))
    # the DM's zero-order-hold staircase, which the hybrid model leaves out, adds
    # (2 pi f T)^2 / 12 of each line's power: < 1 % of the residual at f < 12 Hz, T = 2 ms
    assert abs(td / fd - 1) < 0.03, (td, fd)
    assert fd < 0.5 * float(np.mean(y_raw**2))  # and the AO did correct the mode


def test_xao_noise_and_aliasing_rms():
    cfg = _config({"model": "xao", "r0": 0.15, "outer_scale": 25.0, "layers": [{"speed": 10.0}],
                   "ao": {"n_actuators": 16, "noise_rms": 30e-9}})
    a = FourierAtmosphere(cfg, np.random.default_rng(2), 2.0)
    no_alias = FourierAtmosphere(_config({**cfg.atmosphere.to_dict(), "ao": {**cfg.atmosphere.ao.__dict__,
                                                                               "aliasing": False}}),
                                 np.random.default_rng(2), 2.0)
    noise_ms = a.mean_square() - a.mean_square(noise=False)
    assert noise_ms == pytest.approx((30e-9) ** 2, rel=1e-9)
    assert a.mean_square(noise=False) > no_alias.mean_square(noise=False)  # aliasing adds power
    # empirical: the pupil's mean square over 400 frames (1.6 s) matches the expectation
    ms = np.mean([np.mean(a.opd(i * 0.004)[a._pupil] ** 2) for i in range(400)])
    assert ms == pytest.approx(a.mean_square(), rel=0.25)


def test_sixty_seconds_do_not_repeat():
    """A 60 s run of a boiling 25 m/s layer fits a 2 D screen; one wrap later (0.64 s) the
    pupil sees turbulence correlated by exp(-0.64 / tau) only."""
    tau = 0.1
    cfg = _config({"model": "layers", "layers": [{"speed": 25.0, "coherence_time": tau}]})
    a = FourierAtmosphere(cfg, np.random.default_rng(3), 60.0)
    wrap = a.size * 8.0 / 25.0
    t0 = np.arange(0, 40) * 1.3
    c = [np.corrcoef(a.opd(t)[a._pupil], a.opd(t + wrap)[a._pupil])[0, 1] for t in t0]
    # expected exp(-6.4) = 0.002 (boiling held over 4 ms frames); 40 pairs of ~100 independent
    # patches: |mean| < 0.05
    assert abs(np.mean(c)) < 0.05
    frozen = FourierAtmosphere(_config({"model": "layers", "layers": [{"speed": 25.0}]}),
                               np.random.default_rng(3), 0.5)
    w = frozen.wrap_time
    np.testing.assert_allclose(frozen.opd(0.1), frozen.opd(0.1 + w), atol=1e-12 + 1e-5 * np.abs(frozen.opd(0.1)).max())
    assert a.opd(59.9).shape == (32, 32)
    # random access: the same instant twice, after a rewind, gives the same screen
    x = a.opd(30.0)
    a.opd(1.0)
    np.testing.assert_array_equal(a.opd(30.0), x)


def test_cube_round_trip_drives_the_loop_identically(tmp_path):
    """The layers written as a cube at the engine's instants and read back give the same
    frames of an SCC closed loop as the in-memory atmosphere."""
    from fastscc_ctrl.scc.engine import ClosedLoopEngine

    loop = {"open_loop_frames": 64, "closed_loop_frames": 8, "delay": 0.0, "substeps": 1, "gains": [0.5],
            "compare_models": False, "optical_gain": 0.0}
    atm = {"model": "layers", "layers": [{"speed": 8.0, "coherence_time": 0.05}, {"speed": 4.0, "direction_deg": 90}]}
    base = {"scc": {**SMALL_SCC, "reconstructor": "tsvd"}, "loop": loop}
    cfg = SimulationConfig.from_dict({**base, "atmosphere": atm})
    ts = cfg.scc.frame_time
    n_t = 2 * (64 + 8 + 1) + 1
    eng = ClosedLoopEngine(cfg, seed=4)
    cube = np.stack([eng.atm.opd(i * ts / 2) for i in range(n_t)])
    path = write_phase_cube(tmp_path / "atm.fits", cube, 8.0 / 32, ts / 2)
    data, scale, step = read_phase_cube(path)
    np.testing.assert_array_equal(data, cube.astype(np.float32))
    assert (scale, step) == (0.25, ts / 2)
    with pytest.raises(FileExistsError):
        write_phase_cube(path, cube, 0.25, ts / 2)
    eng_c = ClosedLoopEngine(SimulationConfig.from_dict({**base, "atmosphere": {"model": "cube", "cube": str(path)}}),
                             seed=4)
    gain = FilterController(*Integrator(np.full(eng.modes.pair_shape, 0.5)).coefficients())
    runs = [eng.new_run("g", gain, eng.recon.real_time(), 8)]
    runs_c = [eng_c.new_run("g", gain, eng_c.recon.real_time(), 8)]
    for k in range(64, 72):
        clean, _, _ = eng.frame(runs, k)
        clean_c, _, _ = eng_c.frame(runs_c, k)
        # the cube's OPD is the same float32 screen, its piston removed once more in float32
        # (2^-24 of ~100 nm): the images agree to ~1e-8 of their peak
        np.testing.assert_allclose(clean_c, clean, rtol=1e-5, atol=1e-8 * clean.max())
