"""Sensing (I_-), DM modes, calibration, real-time path, aberrations, config, CLI."""

import dataclasses
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.cli import main
from fastscc_ctrl.scc import (FrozenFlowScreen, SCCConfig, SCCSystem, SideLobeSensor, contrast_curve, i_minus,
                              power_law_screen)
from fastscc_ctrl.scc.photometry import photons_per_frame

SMALL = SCCConfig(n_pupil=32, fpm_sampling=8, detector_sampling=4, detector_radius=12, n_actuators=16,
                  dark_hole_size=8, effective_iwa=3.0, svd_cutoff=1e-10, reconstructor="tsvd")


@pytest.fixture(scope="module")
def system():
    return SCCSystem(SMALL, dtype=np.complex128)


def test_sine_probe_gives_i_minus_spots_at_plus_minus_k(system):
    # A cosine of (kx, ky) cycles per pupil puts speckles, hence I_- spots, at +-(kx, ky).
    k = (5.5, 2.5)
    m = np.flatnonzero((system.modes.kx == k[0]) & (system.modes.ky == k[1]) & ~system.modes.is_sine)[0]
    diff = system.image(20e-9 * system.modes.patterns[m]) - system.image()
    z = np.abs(i_minus(diff, system.optics))
    u = system.optics.u_det
    for sign in (1, -1):
        half = (u[None, :] * sign > 0)
        iy, ix = np.unravel_index(np.argmax(np.where(half, z, 0)), z.shape)
        assert_allclose((u[ix], u[iy]), (sign * k[0], sign * k[1]), atol=0.5)


@pytest.mark.parametrize("taper, bound", [(4.0, 1e-2), (12.0, 3e-3)])
def test_i_minus_is_a_s_times_conjugate_a_r(taper, bound):
    # I = |A_S|^2 + |A_R|^2 + A_S A_R^* + c.c.; the side lobe at +separation is the transform
    # of A_S A_R^* alone (Galicher et al. 2010, eq. 3-6). Fields from the simulator itself:
    # A_S with the pinhole blocked, A_R = (both) - A_S. At 8 px per lambda/D the lobes do not
    # alias (the FFT period, 8 D, exceeds 2 (separation + (D_L + d_p)/2) = 4.25 D). Inside the
    # dark hole the window is 1; what remains is the part of the windowed product's transform
    # that the lobe mask cuts off, which shrinks as the taper (length L) lengthens: rms
    # 0.5 % at L = 4 and 0.17 % at L = 12 lambda/D measured; bounds 2x that. The conjugate
    # product (the other lobe) is far off: the orientation of the identity is pinned too.
    cfg = dataclasses.replace(SMALL, detector_sampling=8, detector_radius=8.0 + taper)
    scc = SCCSystem.with_static_aberrations(cfg, np.random.default_rng(3), dtype=np.complex128)
    ot = scc.optics
    e_lyot, e_pinhole = ot.lyot_fields(ot.pupil_field(scc.pupil_opd(), scc.static_amplitude))
    a_s = ot.detector_field(e_lyot, e_pinhole, pinhole=False)
    a_r = ot.detector_field(e_lyot, e_pinhole) - a_s
    assert_allclose(np.abs(a_s + a_r) ** 2, scc.image(), atol=1e-12 * scc.image().max())
    carrier = np.exp(-2j * np.pi * ot.pinhole_separation * ot.u_det)[None, :]  # removed by i_minus
    expected = a_s * np.conj(a_r) * carrier
    got = i_minus(scc.image(), ot)
    u = np.abs(ot.u_det)
    hole = (u[None, :] <= cfg.dark_hole_size) & (u[:, None] <= cfg.dark_hole_size)

    def rms(x):
        return np.sqrt(np.mean(np.abs(x[hole]) ** 2))

    assert rms(got - expected) < bound * rms(expected)
    assert rms(got - np.conj(a_s) * a_r * carrier) > 0.5 * rms(expected)


def test_side_lobe_sensor_equals_fft_route(system):
    rng = np.random.default_rng(5)
    img = system.image(2e-9 * rng.standard_normal((16, 16)))
    full = i_minus(img, system.optics)
    sensor = SideLobeSensor(system.optics, dtype=np.float64)
    u = system.optics.u_det
    ix = np.searchsorted(u, sensor.u)
    iy = np.searchsorted(u, sensor.v)
    assert_allclose(u[ix], sensor.u)
    assert_allclose(sensor(img), full[np.ix_(iy, ix)], atol=1e-9 * np.abs(full).max())


def test_fourier_mode_layout(system):
    m = system.modes
    assert m.n_modes == SMALL.n_actuators**2
    assert set(np.unique(m.kx)) == set(np.arange(8) + 0.5)
    assert set(np.unique(m.ky)) == set(np.arange(-8, 8) + 0.5)
    assert not m.active[np.hypot(m.kx, m.ky) <= SMALL.effective_iwa].any()


def test_dm_uniform_command_gives_uniform_opd(system):
    # Influence functions are divided by their lattice sum S(0) = sum_k c^(k^2), so a
    # uniform command gives exactly that OPD on an actuator; half-way between actuators the
    # sum is S(1/2) = sum_k c^((k+1/2)^2), so per axis the OPD lies in [S(1/2)/S(0), 1].
    c = SMALL.actuator_coupling
    k = np.arange(-20, 21)
    low = (c ** ((k + 0.5) ** 2)).sum() / (c ** (k**2)).sum()
    opd = system.dm.opd(np.full((16, 16), 1e-8))[8:-8, 8:-8] / 1e-8  # edges excluded
    assert opd.max() <= 1 + 1e-12 and opd.min() >= low**2 - 1e-12
    assert opd.min() < low + 0.01  # the ripple is really there (pixels fall between actuators)


def test_power_law_screen_rms_and_slope():
    rng = np.random.default_rng(7)
    n, p = 128, 2.0
    screens = [power_law_screen(n, p, 1.0, rng) for _ in range(20)]
    assert_allclose(np.sqrt(np.mean(screens[0] ** 2)), 1.0)
    psd = np.mean([np.abs(np.fft.fft2(s)) ** 2 for s in screens], axis=0)
    k = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n)))
    sel = (k > 0.02) & (k < 0.4)
    slope = np.polyfit(np.log(k[sel]), np.log(psd[sel]), 1)[0]
    # 20 screens x ~10^4 frequencies of chi^2_2 scatter: slope error << 0.1.
    assert abs(slope + p) < 0.1


def test_frozen_flow_shifts_the_screen():
    cfg = dataclasses.replace(SMALL, wind_speed=10.0, wind_direction_deg=0.0)
    flow = FrozenFlowScreen(cfg, np.random.default_rng(8))
    pixel = cfg.diameter / cfg.n_pupil
    a, b = flow.opd(0.0), flow.opd(3 * pixel / 10.0)  # moved by 3 px along +x
    d = b[:, 3:] - a[:, :-3]
    assert np.std(d) < 1e-9 * np.std(a)  # equal up to the piston each window removes
    inside = flow._pupil > 0
    assert_allclose(np.sqrt(np.mean(a[inside] ** 2)), cfg.atmosphere_rms, rtol=1e-9)
    # Half a pixel twice equals one pixel (exact Fourier shift).
    c1 = flow.opd(pixel / 10.0)
    assert np.std(c1[:, 1:] - a[:, :-1]) < 1e-9 * np.std(a)


def test_photons_per_frame_formula():
    # 1.133e-9 W m^-2 um^-1 * 10^0 / (h c / 1.65 um) * 0.0165 um * pi 16 m^2 * 0.1 * 0.8 * 4 ms.
    expected = 1.133e-9 / (6.62607015e-34 * 2.99792458e8 / 1.65e-6) * 0.0165 * np.pi * 16 * 0.1 * 0.8 * 0.004
    assert_allclose(photons_per_frame(SCCConfig()), expected, rtol=1e-12)


def test_contrast_curve_of_uniform_noise():
    # White noise of std s: every annulus has 5 s / peak contrast within sampling error.
    rng = np.random.default_rng(9)
    u = (np.arange(176) - 88) / 4
    img = rng.normal(0, 2.0, (176, 176))
    r, c = contrast_curve(img, u, peak=10.0, size=16, half=True, r_max=22)
    assert r[-1] == pytest.approx(21.5)
    # >= 20 pixels per annulus: relative std error of the std <= 1/sqrt(2*20) = 0.16; 4 sigma.
    assert np.all(np.abs(c[np.isfinite(c)] / 1.0 - 1) < 0.64)


def test_config_validation_and_round_trip():
    cfg = SCCConfig()
    assert SCCConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="detector_sampling"):
        SCCConfig(detector_sampling=1)
    with pytest.raises(ValueError, match="fpm"):
        SCCConfig(fpm="vortex")
    with pytest.raises(ValueError, match="unknown"):
        SCCConfig.from_dict({"colour": 1})


SMALL_TOML = """
n_pupil = 32
fpm_sampling = 8
detector_sampling = 4
detector_radius = 12.0
n_actuators = 16
dark_hole_size = 8.0
effective_iwa = 3.0
"""


def test_cli_json_and_report(tmp_path, capsys):
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL_TOML)
    rep = tmp_path / "rep"
    assert main(["calibrate", str(cfg), "--json", "--report", str(rep), "--timing-frames", "5"]) == 0
    out = json.loads(capsys.readouterr().out)
    # The summary's keys, first and in this order (extras follow).
    assert list(out)[:10] == ["fringe_visibility", "pinhole_to_pupil_intensity", "contrast_before", "contrast_after",
                              "contrast_after_pinhole_blocked", "contrast_after_amplitude_fpm", "n_modes",
                              "calibration_s", "frame_ms", "reconstruct_us"]
    assert all(isinstance(out[k], (int, float)) for k in list(out)[:10])
    # The numbers are those of the configured system with the seed's aberrations (seed 1),
    # recomputed here from the simulator's own calls.
    from fastscc_ctrl.scc.config import load_config

    cfg_loaded = load_config(cfg)
    assert cfg_loaded == dataclasses.replace(SCCConfig(), **{k: v for k, v in SMALL.to_dict().items()
                                                           if k not in ("svd_cutoff", "reconstructor")})
    scc = SCCSystem.with_static_aberrations(cfg_loaded, np.random.default_rng(1))
    before = scc.image()
    ph, pu = scc.lyot_intensities()
    from fastscc_ctrl.scc import fringe_visibility

    assert out["fringe_visibility"] == pytest.approx(fringe_visibility(before, scc.optics), rel=1e-9)
    assert out["pinhole_to_pupil_intensity"] == pytest.approx(ph / pu, rel=1e-9)
    assert out["contrast_before"] == pytest.approx(scc.contrast(before), rel=1e-9)
    assert out["n_modes"] == scc.modes.n_modes == 16**2
    # The speckles (seen with the pinhole blocked) fall with one correction; with the pinhole
    # open the pinhole's own PSF adds its light, before and after: after the correction the
    # contrast with the pinhole open is the pinhole PSF's floor.
    assert out["contrast_after_pinhole_blocked"] < out["contrast_before_pinhole_blocked"]
    assert out["contrast_after"] < out["contrast_before"]
    assert out["contrast_after_pinhole_blocked"] < out["contrast_after"]
    assert out["contrast_before_pinhole_blocked"] < out["contrast_before"]
    text = (rep / "calibration.md").read_text()
    assert "fastscc-ctrl calibrate" in text  # the provenance line: the argv given
    # Refuses to overwrite without --force, before computing anything.
    assert main(["calibrate", str(cfg), "--report", str(rep)]) == 2
    assert "--force" in capsys.readouterr().err


def test_cli_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("detector_sampling = 1\n")
    assert main(["calibrate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "detector_sampling" in err and "[2, 32]" in err
    # With --report: the error comes before any file is written (no partial report).
    rep = tmp_path / "rep"
    for text, key, accepted in (("detector_sampling = 1\n", "detector_sampling", "[2, 32]"),
                                ("svd_cutoff = 1.5\n", "svd_cutoff", "[0, 1)"),
                                ('wavelength = "H"\n', "wavelength", "finite number")):
        bad.write_text(text)
        assert main(["calibrate", str(bad), "--json", "--report", str(rep)]) == 2
        cap = capsys.readouterr()
        assert cap.err.count("\n") == 1 and key in cap.err and accepted in cap.err
        assert cap.out == "" and not rep.exists()
    assert main(["calibrate", str(tmp_path / "missing.toml"), "--report", str(rep)]) == 2
    cap = capsys.readouterr()
    assert cap.err.count("\n") == 1 and "missing.toml" in cap.err and not rep.exists()
