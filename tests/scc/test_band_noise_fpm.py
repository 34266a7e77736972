"""Polychromatic images, photon noise, and the SCC mask's extra piston and surface error."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.scc import SCCConfig, SCCSystem, fringe_visibility
from fastscc_ctrl.scc.optics import OpticalTrain, fpm_transmission, wavelengths

SMALL = SCCConfig(n_pupil=32, fpm_sampling=8, detector_sampling=4, detector_radius=12, n_actuators=16,
                  dark_hole_size=8, effective_iwa=3.0)


@pytest.fixture(scope="module")
def base():
    return SCCSystem.with_static_aberrations(SMALL, np.random.default_rng(3), dtype=np.complex128)


def test_zero_width_band_equals_the_monochromatic_image(base):
    # Three wavelengths within 1e-7 lambda_0: every phase (the mask tilt reaches
    # 2 pi x 1.6 x 2.5 ~ 25 rad) moves by < 25 x 5e-8 ~ 1e-6 rad, so the image moves by
    # ~1e-6 of its peak; weights sum to 1.
    poly = base.variant(n_wavelengths=3, bandwidth=1e-7)
    lams, w = wavelengths(poly.config)
    assert_allclose(w.sum(), 1.0)
    assert_allclose(lams, SMALL.wavelength, rtol=1e-7)
    mono = base.image()
    assert np.abs(poly.image() - mono).max() < 1e-5 * mono.max()


def test_mask_phase_scales_as_lambda0_over_lambda():
    # A fixed OPD gives phase 2 pi OPD / lambda: at 2 lambda_0 the phase is half, so the
    # squared transmission at 2 lambda_0 equals the transmission at lambda_0.
    u = np.linspace(-3, 3, 61)
    lam0 = SMALL.wavelength
    t1 = fpm_transmission(SMALL, u, u, lam0)
    t2 = fpm_transmission(SMALL, u, u, 2 * lam0)
    assert_allclose(t2**2, t1, atol=1e-12)
    assert np.abs(t1 - 1).max() > 0.5  # the mask does something inside the IWA


def test_mask_pattern_scales_with_wavelength_and_still_feeds_the_pinhole():
    # At lambda the mask's fixed physical size is lambda_0/lambda times its size in lambda/D:
    # each wavelength's focal grid is (lambda_0/lambda) fpm_u. Its tilt is an OPD, which
    # deflects every wavelength by the same angle, so across a 20 % band (no bump) the
    # star's light still lands on the pinhole (>> the Lyot pupil, as monochromatic).
    cfg = dataclasses.replace(SMALL, n_wavelengths=3, bandwidth=0.2, bump_amplitude=0.0)
    ot = OpticalTrain(cfg, dtype=np.complex128)
    for k, lam in enumerate(ot.lams):
        f = ot._mats[k]["f"]
        u = np.angle(f[:, 1] / f[:, 0]) / (2 * np.pi * (ot.x[0] - ot.x[1]))  # recover the grid
        assert_allclose(u, cfg.wavelength / lam * ot.fpm_u, atol=1e-9)
    ph, pu = ot.lyot_intensities()
    assert ph > 50 * pu


def test_photon_noise_mean_and_variance(base):
    bright = base.variant(star_magnitude=-5.0, frame_time=0.1)  # ~6e9 photo-electrons
    # Counts n = N I_noisy are Poisson with mean and variance N I per pixel: over K pixels
    # with N I > 100 the standardised residual z = (n - N I) / sqrt(N I) has sample mean
    # within 5 / sqrt(K) of 0 and sample variance within 5 sqrt(2 / K) of 1 (variance of a
    # sample variance ~ 2 / K for near-Gaussian z; Poisson excess kurtosis 1/(N I) < 0.01).
    rng = np.random.default_rng(21)
    img = bright.image()
    noisy = bright.image(rng=rng, photon_noise=True)
    n = bright.n_photons
    lam = n * img
    sel = lam > 100
    k = int(sel.sum())
    assert k > 1000
    z = (n * noisy[sel] - lam[sel]) / np.sqrt(lam[sel])
    assert abs(z.mean()) < 5 / np.sqrt(k)
    assert abs(z.var() - 1) < 5 * np.sqrt(2 / k)
    assert_allclose(n * noisy, np.round(n * noisy), atol=1e-6 * n * noisy.max())  # integer counts


def test_photon_noise_needs_a_generator(base):
    with pytest.raises(ValueError, match="rng"):
        base.image(photon_noise=True)


def test_extra_piston_is_periodic_in_one_wave_and_changes_fringe_visibility(base):
    # A piston of lambda_0 adds 2 pi inside the IWA: monochromatic image unchanged.
    lam = SMALL.wavelength
    img0 = base.image()
    img1 = base.variant(fpm_piston=lam).image()
    assert np.abs(img1 - img0).max() < 1e-9 * img0.max()
    # Other pistons change the phase phi = 2 pi p / lambda between the light inside the mask
    # and the light outside it (paper section 2.2, figure 2c). The optics are linear in the
    # field: E_det(phi) = X + e^{i phi} Y (X: the field without the light inside the mask, Y:
    # that light), so each pixel's intensity is exactly A + B cos(phi) + C sin(phi), with A,
    # B, C read from the images at phi = 0, pi/2, pi.
    i0, i90, i180 = (base.variant(fpm_piston=p * lam).image() for p in (0.0, 0.25, 0.5))
    a, b = (i0 + i180) / 2, (i0 - i180) / 2
    c = i90 - a
    for p in (0.15, 0.8):
        phi = 2 * np.pi * p
        assert_allclose(base.variant(fpm_piston=p * lam).image(), a + b * np.cos(phi) + c * np.sin(phi),
                        atol=1e-12 * i0.max())
    assert np.abs(b).max() > 0.01 * i0.max()  # the piston term is really there
    # so the fringe visibility varies over one period (measured 0.830-0.864 here)
    fv = [fringe_visibility(img, base.optics) for img in (i0, i90, i180)]
    assert max(fv) - min(fv) > 0.01


def test_surface_error_of_one_uniform_wave_equals_a_piston(base):
    # The surface-error map adds to the mask's OPD inside the IWA: a uniform map is a
    # piston (same image as fpm_piston), and a uniform wave is invisible.
    lam = SMALL.wavelength
    n_f = base.optics.fpm_u.size
    s_q = SCCSystem(SMALL, base.static_opd, base.static_amplitude, apodizer=base.optics.apodizer,
                    fpm_surface_error=np.full((n_f, n_f), 0.3 * lam), dtype=np.complex128)
    p_q = base.variant(fpm_piston=0.3 * lam)
    assert_allclose(s_q.image(), p_q.image(), atol=1e-12 * p_q.image().max())
    s_1 = SCCSystem(SMALL, base.static_opd, base.static_amplitude, apodizer=base.optics.apodizer,
                    fpm_surface_error=np.full((n_f, n_f), lam), dtype=np.complex128)
    assert np.abs(s_1.image() - base.image()).max() < 1e-9 * base.image().max()
