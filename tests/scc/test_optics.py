"""Optics of the SCC simulator: MFT, semi-analytic Lyot, energy, orientation, APLC, HCIPy."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.scc import SCCConfig, SCCSystem, fringe_visibility
from fastscc_ctrl.scc.mft import centred_coordinates, mft2, mft_matrix
from fastscc_ctrl.scc.optics import OpticalTrain, circular_aperture, fpm_transmission

SMALL = SCCConfig(n_pupil=32, fpm_sampling=8, detector_sampling=4, detector_radius=12, n_actuators=16,
                  dark_hole_size=8, effective_iwa=3.0)


@pytest.fixture(scope="module")
def small_double():
    return OpticalTrain(SMALL, dtype=np.complex128)


def test_mft_equals_fft_on_the_fft_grid():
    # On the FFT's own grids (x = i - n/2, u = (j - n/2)/n) the MFT is the DFT exactly.
    n = 24
    rng = np.random.default_rng(0)
    e = rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))
    x = np.arange(n) - n // 2
    u = (np.arange(n) - n // 2) / n
    m = mft_matrix(x, u, 1.0)
    ref = np.fft.fftshift(np.fft.fft2(np.fft.ifftshift(e)))
    assert_allclose(mft2(e, m, m), ref, atol=1e-10 * np.abs(ref).max())


def test_mft_backward_is_adjoint_of_forward():
    # <F a, b> = <a, F^H b>, and the +1 matrix with swapped grids is F^H up to the weights.
    rng = np.random.default_rng(1)
    x = centred_coordinates(16, 1 / 16)
    u = centred_coordinates(20, 0.25)
    f = mft_matrix(x, u, 1 / 16, -1)
    b = mft_matrix(u, x, 1 / 16, +1)
    a = rng.standard_normal((16, 16)) + 0j
    c = rng.standard_normal((20, 20)) + 1j * rng.standard_normal((20, 20))
    assert_allclose(np.vdot(mft2(a, f, f), c), np.vdot(a, mft2(c, b, b)), rtol=1e-12)


def test_reference_psf_energy_is_conserved(small_double):
    # Parseval: the unocculted PSF over a detector wide enough to hold its wings carries
    # the apodized, Lyot-stopped pupil energy (fraction of the entrance flux).
    cfg = dataclasses.replace(SMALL, detector_radius=16, detector_sampling=4, dark_hole_size=8)
    ot = OpticalTrain(cfg, apodizer=small_double.apodizer, dtype=np.complex128)
    expected = (ot.apodizer**2 * ot.lyot_stop).sum() / ot.pupil.sum()
    # Apodized PSF wings beyond 16 lambda/D hold < 1e-4 of the energy.
    assert_allclose(ot.reference_psf().sum(), expected, rtol=1e-4)


def test_semi_analytic_lyot_equals_direct_propagation(small_double):
    # Direct: MFT to a focal grid covering the whole band of the pupil sampling (n q
    # samples at 1/q lambda/D, where B F = identity), multiply by the full mask, back.
    ot = small_double
    cfg = ot.config
    n, q = cfg.n_pupil, cfg.fpm_sampling
    rng = np.random.default_rng(2)
    e = ot.apodizer * np.exp(1j * 0.3 * rng.standard_normal((n, n)))
    u_big = centred_coordinates(n * q, 1 / q)
    t_big = fpm_transmission(cfg, u_big, u_big, cfg.wavelength, separation=ot.pinhole_separation)
    f = mft_matrix(ot.x, u_big, 1 / n)
    b = mft_matrix(u_big, ot.x, 1 / q, +1)
    b_ph_x = mft_matrix(u_big, ot.x_pinhole, 1 / q, +1)
    b_ph_y = mft_matrix(u_big, ot.y_pinhole, 1 / q, +1)
    ef = t_big * mft2(e, f, f)
    e_l, e_ph = ot.lyot_fields(e)
    assert_allclose(e_l, mft2(ef, b, b), atol=1e-9)
    assert_allclose(e_ph, mft2(ef, b_ph_y, b_ph_x), atol=1e-9)
    # The phase-only mask conserves energy over the whole Lyot plane (one period, q D).
    x_big = centred_coordinates(n * q, 1 / n)
    e_all = mft2(ef, mft_matrix(u_big, x_big, 1 / q, +1), mft_matrix(u_big, x_big, 1 / q, +1))
    assert_allclose(np.sum(np.abs(e_all) ** 2), np.sum(np.abs(e) ** 2), rtol=1e-10)


def test_scc_mask_sends_the_star_to_the_pinhole(small_double):
    # Without bump or aberration the tilt steers nearly all the masked light to +separation:
    # the pinhole receives >> the Lyot pupil.
    ph, pu = small_double.lyot_intensities()
    assert ph > 100 * pu


def test_aplc_lyot_field_is_one_minus_lambda_apodizer(small_double):
    # Soummer 2005: with the prolate apodizer and an opaque mask, E_L = (1 - Lambda) Phi in P.
    cfg = dataclasses.replace(SMALL, fpm="opaque")
    ot = OpticalTrain(cfg, dtype=np.complex128)
    e_l, _ = ot.lyot_fields(ot.pupil_field())
    lam = ot.apodizer_eigenvalue
    inside = ot.pupil > 0
    assert_allclose(e_l[inside], (1 - lam) * ot.apodizer[inside], atol=1e-6 * (1 - lam))


@pytest.mark.parametrize("axis", ["x", "y"])
def test_positive_tilt_moves_psf_to_positive_side(small_double, axis):
    # OPD = lambda * 6 * x (x in D) is a 6 lambda/D tilt; the star lands at +6 lambda/D.
    ot = small_double
    xx, yy = np.meshgrid(ot.x, ot.x)
    coord = xx if axis == "x" else yy
    img = ot.image(opd=ot.config.wavelength * 6 * coord, pinhole=False)
    iy, ix = np.unravel_index(np.argmax(img), img.shape)
    pos = (ot.u_det[ix], ot.u_det[iy])
    expected = (6.0, 0.0) if axis == "x" else (0.0, 6.0)
    assert_allclose(pos, expected, atol=0.5 / ot.config.detector_sampling + 1e-9)


def test_pinhole_blocked_fringe_leak_falls_as_one_over_taper_length_squared():
    # With the pinhole blocked the image is |A_S|^2, whose MTF lies within D_L = 1 D of the
    # origin; the side-lobe mask begins at separation - (D_L + d_p)/2 = 1.075 D. What reaches
    # it is the tail of the transform of the detector window (sensing.detector_window), at a
    # fixed distance >= 0.075 D. A hard edge (no taper: dark_hole_size = detector_radius) has
    # a sinc tail ~ 1/f. A raised-cosine taper of length L (lambda/D) has a continuous first
    # derivative; its second derivative jumps by (pi / L)^2 / 2 at both ends of each taper, so
    # beyond the main lobe the transform is the sum of four terms (pi / L)^2 / 2 / (2 pi f)^3
    # (Bracewell, "The Fourier transform", derivative theorem): at a fixed f it scales as
    # 1 / L^2, and so does the leaked fringe visibility. The four terms interfere with phases
    # 2 pi f L, which modulates the constant: fv L^2 stays within a factor 1.5 (measured 0.78e-3
    # to 0.98e-3 here), and the hard edge leaks > 100 x more than the L = 4 taper.
    def leak(radius, hole=8.0):
        cfg = dataclasses.replace(SMALL, detector_radius=radius, dark_hole_size=hole)
        system = SCCSystem.with_static_aberrations(cfg, np.random.default_rng(3), dtype=np.complex128)
        assert fringe_visibility(system.image(), system.optics) > 0.5  # the fringes themselves
        return fringe_visibility(system.image(pinhole=False), system.optics)

    tapers = np.array([4.0, 8.0, 12.0, 16.0, 24.0])
    scaled = np.array([leak(8.0 + taper) for taper in tapers]) * tapers**2
    assert scaled.max() / scaled.min() < 1.5
    assert leak(8.0) > 100 * scaled[0] / tapers[0] ** 2  # the same flat part, no taper


def _hcipy_image(ot, opd, amplitude):
    hcipy = pytest.importorskip("hcipy")
    cfg = ot.config
    n = cfg.n_pupil
    dx = 1 / n
    nx = int(round((ot.x_pinhole[-1] - ot.x[0]) / dx)) + 1
    grid = hcipy.CartesianGrid(hcipy.RegularCoords([dx, dx], [nx, n], [ot.x[0], ot.x[0]]))
    # Embed the pupil-plane field (apodizer from this package; HCIPy has no prolate APLC).
    field = np.zeros((n, nx), complex)
    field[:, :n] = ot.apodizer * amplitude * np.exp(2j * np.pi * opd / cfg.wavelength)
    wf = hcipy.Wavefront(hcipy.Field(field.ravel(), grid), wavelength=1.0)
    q = cfg.fpm_sampling
    nf = ot.fpm_u.size
    fgrid = hcipy.CartesianGrid(hcipy.RegularCoords([1 / q, 1 / q], [nf, nf], [ot.fpm_u[0]] * 2))
    fx, fy = fgrid.x, fgrid.y
    r2 = fx**2 + fy**2
    # The tilt aims at the realised pinhole offset (on the pupil lattice).
    opd_m = -cfg.wavelength * ot.pinhole_separation * fx + cfg.bump_amplitude * np.exp(
        -4 * np.log(2) * r2 / cfg.bump_fwhm**2)
    t = np.where(r2 <= cfg.fpm_iwa**2, np.exp(2j * np.pi * opd_m / cfg.wavelength), 1.0)
    prop_f = hcipy.FraunhoferPropagator(grid, fgrid)
    foc = prop_f.forward(wf)
    foc.electric_field *= t - 1
    lyot = prop_f.backward(foc)
    lyot.electric_field += wf.electric_field
    stop = hcipy.make_circular_aperture(cfg.lyot_diameter)(grid) + hcipy.make_circular_aperture(
        cfg.pinhole_diameter, center=[ot.pinhole_separation, 0.0])(grid)
    lyot.electric_field *= stop
    s = cfg.detector_sampling
    nd = ot.n_det
    dgrid = hcipy.CartesianGrid(hcipy.RegularCoords([1 / s, 1 / s], [nd, nd], [ot.u_det[0]] * 2))
    det = hcipy.FraunhoferPropagator(grid, dgrid).forward(lyot)
    return np.asarray(det.power).reshape(nd, nd) / (ot.pupil.sum() * dx**2)


def test_same_image_as_hcipy():
    cfg = dataclasses.replace(SMALL, n_pupil=48, bump_fwhm=1.5, bump_amplitude=0.4e-6)
    rng = np.random.default_rng(4)
    system = SCCSystem.with_static_aberrations(cfg, rng, dtype=np.complex128)
    command = 3e-9 * rng.standard_normal((cfg.n_actuators, cfg.n_actuators))
    mine = system.image(command)
    theirs = _hcipy_image(system.optics, system.pupil_opd(command), system.static_amplitude)
    assert np.abs(mine - theirs).max() < 1e-6 * mine.max()


def test_circular_aperture_area():
    # Pixel-counted area of a 200-px-diameter disk matches pi r^2 within the boundary count.
    x = centred_coordinates(256, 1.0)
    area = circular_aperture(x, x, 200.0).sum()
    assert abs(area - np.pi * 100**2) < 2 * np.pi * 100  # error bounded by the perimeter in px


def _radial_prolate(iwa, n=60, m=200):
    """Circular prolate eigenpair by Gauss-Legendre quadrature of the Hankel kernel.

    Independent of the 2-D pixel code: Lambda Phi(r) = (2 pi)^2 int_0^{1/2} xi Phi(xi)
    int_0^iwa rho J0(2 pi rho xi) J0(2 pi rho r) drho dxi (Soummer, Aime & Falloon 2003,
    A&A 397, 1161, eq. 10; Aime, Soummer & Ferrari 2002 for the rectangular case).
    Returns Lambda and the throughput int Phi^2 dA / (pi / 4) with Phi(0) = 1.
    """
    from numpy.polynomial.legendre import leggauss
    from scipy.special import j0

    x, w = leggauss(n)
    r, wr = (x + 1) / 4, w / 4
    y, v = leggauss(m)
    rho, wrho = iwa * (y + 1) / 2, iwa * v / 2
    h = j0(2 * np.pi * np.outer(rho, r))
    s = np.sqrt(wr * r)
    kernel = (2 * np.pi) ** 2 * (h.T * (wrho * rho)) @ h
    ev, vec = np.linalg.eigh(s[:, None] * kernel * s[None, :])
    phi = vec[:, -1] / s
    phi0 = (2 * np.pi) ** 2 * np.sum(wrho * rho * (h @ (wr * r * phi))) / ev[-1]  # Nystrom at r = 0
    return ev[-1], 2 * np.pi * np.sum(wr * r * phi**2) / phi0**2 / (np.pi / 4)


def test_prolate_apodizer_matches_the_radial_eigenproblem():
    # 2.5 lambda/D mask: the 1-D quadrature gives Lambda = 0.9999734 and throughput
    # 0.137206 (converged to 1e-12 in n). The 2-D pixel eigenproblem at 64 px across D
    # agrees to 0.17 % in throughput (pixel-boundary error ~ perimeter / area / n ~ 1/n,
    # 128 px: 2e-5) and 3 % in 1 - Lambda.
    lam_ref, t_ref = _radial_prolate(2.5)
    assert_allclose(t_ref, 0.137206, rtol=1e-5)
    cfg = dataclasses.replace(SMALL, n_pupil=64, fpm_sampling=16)
    ot = OpticalTrain(cfg, dtype=np.complex128)
    t = (ot.apodizer**2).sum() / ot.pupil.sum()
    assert_allclose(t, t_ref, rtol=1 / 64 * 0.5)
    assert_allclose(1 - ot.apodizer_eigenvalue, 1 - lam_ref, rtol=0.05)
