"""Batched mask imaging (`fastscc_ctrl.scc.fpm_batch`): identities with the simulator, chromatic physics."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.special import j1

from fastscc_ctrl.scc import SCCConfig, fringe_visibility
from fastscc_ctrl.scc.aberrations import static_aberrations
from fastscc_ctrl.scc.fpm_batch import MaskImager, band_wavelengths, fringe_visibilities
from fastscc_ctrl.scc.optics import OpticalTrain, pupil_support, scc_fpm_opd, wavelengths

# A small G18-like train: unapodized, 3 lambda_0/D mask radius, 1.3 um, 20 % band, 3 wavelengths.
SMALL = SCCConfig(wavelength=1.3e-6, n_pupil=32, fpm_iwa=3.0, fpm_sampling=8, bump_fwhm=4.7,
                  bump_amplitude=2.22e-6, detector_sampling=4, detector_radius=12, dark_hole_size=8,
                  effective_iwa=3.0, n_actuators=16, n_wavelengths=3, bandwidth=0.2)


@pytest.fixture(scope="module")
def train():
    pup = pupil_support(SMALL)
    opd, amp = static_aberrations(SMALL, pup, np.random.default_rng(5))
    return OpticalTrain(SMALL, apodizer=pup, dtype=np.complex128), opd, amp


def _surface(ot, rms, seed=0):
    n_f = ot.fpm_u.size
    return rms * np.random.default_rng(seed).standard_normal((n_f, n_f))


def test_magnified_imager_equals_the_optical_train(train):
    # detector_magnification=True is OpticalTrain's model; the same products in another
    # order, all in complex128: equal to ~1e-13 of the peak (rounding of ~1e4-term sums).
    ot, opd, amp = train
    surf = _surface(ot, 30e-9)
    ref = OpticalTrain(SMALL, apodizer=ot.apodizer, fpm_surface_error=surf, dtype=np.complex128)
    imager = MaskImager(ot, ot.lams, opd, amp, detector_magnification=True, dtype=np.complex128)
    mask = scc_fpm_opd(ot.fpm_u, ot.fpm_u, SMALL, surf, ot.pinhole_separation)
    for part, pinhole in (("both", True), ("pupil", False)):
        img = imager.images(mask[None], ot.weights[None], part=part)[0, 0]
        want = ref.image(opd, amp, pinhole=pinhole)
        assert_allclose(img, want, rtol=0, atol=1e-12 * want.max())
    ph, pu = imager.lyot_energies(mask[None], ot.weights[None])
    assert_allclose([ph[0, 0], pu[0, 0]], ref.lyot_intensities(opd, amp), rtol=1e-10)
    assert_allclose(imager.reference_psf(ot.weights[None])[0], ref.reference_psf(), rtol=1e-10)


def test_band_weights_and_fringe_visibilities_match_the_simulator(train):
    ot, opd, amp = train
    lams, w = band_wavelengths(SMALL.wavelength, SMALL.bandwidth, SMALL.n_wavelengths)
    assert_allclose(lams, wavelengths(SMALL)[0], rtol=1e-15)
    assert_allclose(w, wavelengths(SMALL)[1], rtol=1e-15)
    imgs = np.stack([ot.image(opd, amp), ot.image(opd, amp, pinhole=False)])
    assert_allclose(fringe_visibilities(imgs, ot), [fringe_visibility(i, ot) for i in imgs], rtol=1e-12)


def _rounding_bound(image, unocculted_peak, n_pupil, n_f):
    """Largest rounding difference between two float64 evaluations of the same SCC image.

    Each detector field is a chain of three separable MFTs (pupil -> mask, mask -> Lyot,
    Lyot -> detector), i.e. six matrix products with inner lengths n_pupil, n_pupil, n_f,
    n_f, n_pupil, n_pupil: N = 2 (2 n_pupil + n_f) terms in all. A length-n sum errs by at
    most n eps times the size of its terms (Higham 2002, section 3.1), and inside the dark
    hole the masked field is the difference of two terms as large as the unocculted field
    sqrt(I_0), so a field differs by dE <= N eps sqrt(I_0) however BLAS orders its sums
    (blocking, SIMD width, threads differ between machines). I = |E|^2 then differs by
    2 |E| dE <= 2 sqrt(I_peak I_0) N eps. Here that is ~1.6e-12 of the image's peak, while
    a 1 pm mask surface error already moves the image by ~3.5e-6 of its peak: any real
    change of the mask fails the comparison.
    """
    n_terms = 2 * (2 * n_pupil + n_f)
    return 2 * np.sqrt(image.max() * unocculted_peak) * n_terms * np.finfo(float).eps


def test_zero_wfe_map_leaves_the_image_unchanged(train):
    # Adding a zero surface map to the mask OPD is an exact identity (x + 0 == x), so the
    # images agree to the rounding of the products that form them (_rounding_bound), not
    # bit for bit: the same sums may be ordered differently by BLAS on two arrays.
    ot, opd, amp = train
    n_f = ot.fpm_u.size
    zero = np.zeros((n_f, n_f))
    with_map = OpticalTrain(SMALL, apodizer=ot.apodizer, fpm_surface_error=zero, dtype=np.complex128)
    ref = ot.image(opd, amp)
    atol = _rounding_bound(ref, ot.reference_psf().max(), SMALL.n_pupil, n_f)
    assert_allclose(with_map.image(opd, amp), ref, rtol=0, atol=atol)
    imager = MaskImager(ot, ot.lams, opd, amp, dtype=np.complex128)
    args = (ot.fpm_u, ot.fpm_u, SMALL)
    masks = np.stack([scc_fpm_opd(*args, None, ot.pinhole_separation), scc_fpm_opd(*args, zero, ot.pinhole_separation)])
    img = imager.images(masks)
    atol = _rounding_bound(img[0], imager.reference_psf().max(), SMALL.n_pupil, n_f)
    assert_allclose(img[1], img[0], rtol=0, atol=atol)
    # The bound is tight enough to see a real change: a 1 pm rms mask surface error.
    pm = scc_fpm_opd(*args, _surface(ot, 1e-12), ot.pinhole_separation)
    assert np.abs(imager.images(pm[None])[0] - img[0]).max() > 1e3 * atol


def test_mask_plane_field_is_the_airy_pattern_rescaled_by_lambda0_over_lambda():
    # Unaberrated unapodized pupil: at wavelength lambda the star's field at the physical mask
    # position u (lambda_0/D) is the Airy amplitude at rho = |u| lambda_0 / lambda lambda/D,
    # A(rho) = A(0) 2 J1(pi rho) / (pi rho) (Born & Wolf, section 8.5.2). A(0) is the digitised
    # pupil's area; its rim differs from a true disk by ~ (pi n) x 1/4 px out of pi n^2 / 4 px,
    # i.e. ~1/n of the peak, which bounds the shape error at any rho.
    cfg = dataclasses.replace(SMALL, n_pupil=128, fpm_sampling=8)
    ot = OpticalTrain(cfg, apodizer=pupil_support(cfg))
    lams = np.array([0.8, 1.0, 1.25]) * cfg.wavelength
    imager = MaskImager(ot, lams, dtype=np.complex128)
    u = ot.fpm_u
    for k, lam in enumerate(lams):
        field = imager.mask_plane_field(k)
        rho = np.hypot(u[None, :], u[:, None]) * cfg.wavelength / lam
        a0 = ot.pupil.sum() / cfg.n_pupil**2
        airy = a0 * 2 * j1(np.pi * rho) / (np.pi * rho)
        assert np.abs(field.imag).max() < 1e-9 * a0  # centro-symmetric pupil: real field
        assert_allclose(field.real, airy, rtol=0, atol=1.0 / cfg.n_pupil * a0)
    # and not the unscaled pattern: at 1.25 lambda_0 the first null (1.22 lambda/D) moves
    # out to 1.22 x 1.25 = 1.53 lambda_0/D, where the lambda_0 pattern is already negative.
    r = np.hypot(u[None, :], u[:, None])
    ring = np.abs(r - 1.4) < 0.1
    assert np.all(imager.mask_plane_field(2).real[ring] > 0) and np.all(imager.mask_plane_field(1).real[ring] < 0)


def test_detector_magnification_of_the_unmasked_psf():
    # Without magnification the unaberrated PSF in lambda/D pixels is the same at every
    # wavelength; with it, the pixel is (lambda_0/lambda)/s lambda/D wide, so the energy in
    # the central pixel scales as (lambda_0/lambda)^2 (the PSF peak, per unit area, is
    # wavelength-independent in lambda/D units; the pixel area is not).
    cfg = dataclasses.replace(SMALL, n_pupil=64)
    ot = OpticalTrain(cfg, apodizer=pupil_support(cfg))
    lams = np.array([1.0, 1.2]) * cfg.wavelength
    fixed = MaskImager(ot, lams, dtype=np.complex128).reference_psf(np.eye(2))
    assert_allclose(fixed[1], fixed[0], rtol=0, atol=1e-12 * fixed[0].max())
    mag = MaskImager(ot, lams, detector_magnification=True, dtype=np.complex128).reference_psf(np.eye(2))
    c = ot.n_det // 2
    assert_allclose(mag[1, c, c] / mag[0, c, c], (1 / 1.2) ** 2, rtol=1e-3)  # peak curvature over 1/(8 px)


def test_bad_inputs_are_refused(train):
    ot, _, _ = train
    imager = MaskImager(ot, ot.lams)
    with pytest.raises(ValueError, match="mask OPD maps"):
        imager.images(np.zeros((2, 5, 5)))
    with pytest.raises(ValueError, match="weights"):
        imager.images(np.zeros((1,) + (ot.fpm_u.size,) * 2), np.ones((1, 2)))
    with pytest.raises(ValueError, match="part"):
        imager.images(np.zeros((1,) + (ot.fpm_u.size,) * 2), part="stop")
    with pytest.raises(ValueError, match="lams"):
        MaskImager(ot, [-1e-6])
    with pytest.raises(ValueError, match="bandwidth"):
        band_wavelengths(1e-6, 1.5, 3)
