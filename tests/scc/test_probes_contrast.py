"""Probes normalised in the pupil; the annular (G18) contrast and the photon-noise limit."""

import numpy as np
import pytest

from fastscc_ctrl.scc import SCCConfig, SCCSystem, contrast_5sigma, dark_hole_mask
from fastscc_ctrl.scc.contrast import contrast_annular, photon_noise_limit


@pytest.fixture(scope="module")
def dm_system():
    return SCCSystem(SCCConfig(n_pupil=128, fpm_sampling=4, detector_sampling=2))


def _pupil_amplitude(system, i):
    """Least-squares amplitude of mode i's OPD against its ideal continuous sinusoid."""
    m = system.modes
    x = system.optics.x
    arg = 2 * np.pi * (m.kx[i] * x[None, :] + m.ky[i] * x[:, None])
    ideal = np.sin(arg) if m.is_sine[i] else np.cos(arg)
    opd = system.dm.opd(m.patterns[i])
    return float((opd * ideal).sum() / (ideal * ideal).sum())


@pytest.mark.parametrize("kx, ky", [(0.5, 0.5), (5.5, -3.5), (10.5, 0.5), (15.5, 0.5), (15.5, 15.5), (15.5, -15.5)])
def test_probes_have_unit_amplitude_in_the_pupil(dm_system, kx, ky):
    m = dm_system.modes
    for sine in (False, True):
        i = int(np.flatnonzero((m.kx == kx) & (m.ky == ky) & (m.is_sine == sine))[0])
        # Normalised by t(kx) t(ky) (cos a cos b term); the rest is the sampled DM's aliased
        # harmonic at N - k, which carries <= (t(N - k) / t(k))^2 of the power near Nyquist
        # and is orthogonal over the pupil square only approximately: measured <= 4 %.
        assert _pupil_amplitude(dm_system, i) == pytest.approx(1.0, abs=0.05)


def test_unnormalised_probes_are_low_passed_by_the_influence_functions():
    system = SCCSystem(SCCConfig(n_pupil=128, fpm_sampling=4, detector_sampling=2, probe_normalisation="actuators"))
    m = system.modes
    t = system.dm.transfer
    for kx, ky in [(15.5, 0.5), (15.5, 15.5)]:
        i = int(np.flatnonzero((m.kx == kx) & (m.ky == ky) & ~m.is_sine)[0])
        assert np.all(m.scale == 1.0)
        # expected: 0.31 at (15.5, 0.5), 0.08-0.09 in the corner, = t(kx) t(ky) to 5 %
        assert _pupil_amplitude(system, i) == pytest.approx(float(t(kx) * t(ky)), rel=0.05)
    assert float(t(15.5)) == pytest.approx(0.30, abs=0.01)


def test_annular_contrast_ignores_a_radial_profile():
    u = (np.arange(128) - 64) / 4.0
    r = np.hypot(u[None, :], u[:, None])
    mask = dark_hole_mask(u, 14.0, half=False, inner=3.0)
    profile = 1e-4 * np.exp(-r / 10)
    rng = np.random.default_rng(3)
    sigma = 1e-5
    img = profile + sigma * rng.standard_normal(r.shape)
    # Within a 1 lambda/D ring the profile varies by its slope (<= 1e-5 per lambda/D): rms
    # <= 1e-5 / sqrt(12) e^{-r/10}, pooled ~1.5e-6, adding ~1 % to sigma in quadrature; the
    # sample std of ~9,000 pixels scatters by 0.7 %: tolerance 5 %.
    assert contrast_annular(img, u, 1.0, mask) == pytest.approx(5 * sigma, rel=0.05)
    # The whole-dark-hole value also counts the profile's spread across the dark hole.
    whole = 5 * np.sqrt(sigma**2 + np.var(profile[mask]))
    assert contrast_5sigma(img, 1.0, mask) == pytest.approx(whole, rel=0.05)
    assert contrast_5sigma(img, 1.0, mask) > 1.5 * contrast_annular(img, u, 1.0, mask)


def test_photon_noise_limit_matches_poisson_statistics():
    rng = np.random.default_rng(4)
    u = (np.arange(64) - 32) / 2.0
    mask = dark_hole_mask(u, 14.0, half=False, inner=2.0)
    mean = np.full((64, 64), 2e-7)
    n_ph, n_frames = 2.5e6, 400
    frames = rng.poisson(mean * n_ph, size=(n_frames, 64, 64)) / n_ph
    measured = contrast_5sigma(frames.mean(axis=0), 1.0, mask)
    # std of a mean of n Poisson frames of rate lambda = I N: sqrt(I / (n N)); the sample std
    # over ~3,000 pixels scatters by 1/sqrt(2 * 3000) = 1.3 %: tolerance 5 % (~4 sigma).
    assert measured == pytest.approx(photon_noise_limit(mean, 1.0, mask, n_frames * n_ph), rel=0.05)


def test_floor_fitted_contrast_recovers_the_amplitude_and_the_speckles():
    # image = a F + n with n orthogonal to F over the mask (least squares then returns a
    # exactly): the contrast is 5 std(n) / peak, and the floor alone has contrast 0
    from fastscc_ctrl.scc.contrast import contrast_floor_fitted

    rng = np.random.default_rng(3)
    floor = rng.uniform(0.5, 2.0, (32, 32)) * 1e-5
    mask = np.zeros((32, 32), bool)
    mask[4:28, 6:30] = True
    n = rng.standard_normal((32, 32)) * 1e-6
    f, x = floor[mask], n[mask]
    n[mask] = x - (x @ f) / (f @ f) * f
    c, a = contrast_floor_fitted(0.87 * floor + n, floor, 2.0, mask)
    assert a == pytest.approx(0.87, rel=1e-12)
    assert c == pytest.approx(5 * np.std(n[mask]) / 2.0, rel=1e-10)
    c0, a0 = contrast_floor_fitted(floor, floor, 2.0, mask)
    assert a0 == pytest.approx(1.0, rel=1e-12) and c0 < 1e-12
    with pytest.raises(ValueError, match="mask"):
        contrast_floor_fitted(floor, floor, 2.0, np.zeros((32, 32), bool))
