"""Calibration recovers what the apodized pupil shows: probes, linearity, correction, real-time path.

Why a known probe comes back mixed with its neighbours (the earlier weakness): the DM's
Fourier modes span the square actuator grid, but the focal-plane signal of a small phase
phi is the Fourier transform of ``A phi`` (A: apodizer amplitude on the circular pupil).
DM shapes in the square's corners (21 % of the area) and under the prolate apodizer's
dark rim (A < 0.1 over the outer ~15 % of the radius) are (nearly) invisible, so the
reference vectors are nearly dependent: on the small test system R has a condition number
of ~1e7 (1e5 without apodizer). Least squares can only return the projection of the probe
onto the well-seen directions: that projection equals the probe where the light is, and
is spread over neighbouring modes elsewhere. With a near-zero SVD cutoff the ~0.6 %
second-order part of a target image is amplified by up to 1/sigma_min ~ 1e7 along the
unseen directions; the earlier test also fed the coronagraph's own residual (flat image)
through that inverse, which gave its ~2x gain. The tests below compare with the exact
linear-algebra prediction (the projection) and with the apodized pupil wavefront.
"""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.scc import SCCConfig, SCCSystem, calibrate
from fastscc_ctrl.scc.calibration import Reconstructor

# Cutoff 1e-5 on C = R R^T keeps singular values of R above 3.2e-3 of the largest
# (177 of 224 on this system): the directions whose apodized-pupil wavefront carries light. The
# least-squares (truncated SVD) reconstructor: these tests are about its projection.
SMALL = SCCConfig(n_pupil=32, fpm_sampling=8, detector_sampling=4, detector_radius=12, n_actuators=16,
                  dark_hole_size=8, effective_iwa=3.0, svd_cutoff=1e-5, reconstructor="tsvd")
A0 = SMALL.probe_amplitude


@pytest.fixture(scope="module")
def cal():
    system = SCCSystem(SMALL, dtype=np.complex128)
    recon = calibrate(system)
    flat = system.image()
    # Pi = pinv(C) C: the coefficients least squares returns for an exactly linear target.
    proj = recon.matrix @ recon.references.T
    return system, recon, flat, recon.coefficients(flat), proj


def _wavefront(system, coeffs):
    """Apodized pupil wavefront A * OPD_DM of sum_k c_k probe_k (probe amplitude A0)."""
    opd = system.dm.opd(A0 * np.tensordot(coeffs, system.modes.patterns, axes=1))
    inside = system.optics.pupil > 0
    return (system.optics.apodizer * opd)[inside]


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize("unapodized", [False, True])
def test_weak_calibration_directions_are_unlit_dm_shapes(cal, unapodized):
    system, recon, *_ = cal
    if unapodized:
        system = SCCSystem(SMALL, apodizer=system.optics.pupil.copy(), dtype=np.complex128)
        recon = calibrate(system)
    act = np.flatnonzero(system.modes.active)
    u, s, _ = np.linalg.svd(recon.references[act], full_matrices=False)
    # Fraction of each left singular vector's DM-shape energy (over the whole square DM)
    # that the apodized pupil transmits: sum (A phi)^2 / sum phi^2.
    frac = []
    for j in range(act.size):
        opd = system.dm.opd(np.tensordot(u[:, j], system.modes.patterns[act], axes=1))
        frac.append(np.sum(_lit(system, opd) ** 2) / np.sum(opd**2))
    frac = np.array(frac)
    assert s[-1] / s[0] < 1e-4  # nearly dependent reference vectors
    if unapodized:
        # Lit area pi/4 of the square: top directions inside it, weakest in the corners.
        assert frac[:20].mean() > 0.9 and frac[-24:].mean() < 0.15
    else:
        # A shape spread evenly over the square would transmit mean(A^2) pi/4 = 0.11.
        assert frac[:20].mean() > 0.3 and frac[-24:].mean() < 1e-3


def _lit(system, opd):
    inside = system.optics.pupil > 0
    return (system.optics.apodizer * opd)[inside]


@pytest.mark.parametrize("mode", [(4.5, 1.5, False), (2.5, -3.5, True)])
def test_single_probe_is_recovered(cal, mode):
    system, recon, _, c_flat, proj = cal
    m = system.modes
    j = np.flatnonzero((m.kx == mode[0]) & (m.ky == mode[1]) & (m.is_sine == mode[2]))[0]
    a = 1e-9
    c = recon.coefficients(system.image(a * m.patterns[j])) - c_flat
    e = np.zeros(m.n_modes)
    e[j] = a / A0
    expected = proj @ e
    # Most of the probe lies in the lit span (Pi_jj = 1 for a fully lit mode).
    assert proj[j, j] > 0.8
    # The target's and the references' second-order terms differ by at most
    # pi (A0 - a) / lambda = 7.6e-3 of the signal (exp(i phi) to second order, peak phase
    # 2 pi a / lambda); allow 2.5x for its amplification by the kept singular values.
    assert _rel(c, expected) < 0.02
    # The wavefront the apodized pupil sees is recovered to the truncation error
    # (measured 0.5-1.8 % for these modes) plus that second-order term.
    truncation = _rel(_wavefront(system, expected), _wavefront(system, e))
    assert truncation < 0.02
    assert _rel(_wavefront(system, c), _wavefront(system, e)) < truncation + 0.01


def test_coefficients_are_linear_in_probe_amplitude(cal):
    system, recon, _, _, proj = cal
    m = system.modes
    rng = np.random.default_rng(11)
    c_true = np.where(m.active, rng.standard_normal(m.n_modes), 0.0)
    shape = np.tensordot(c_true, m.patterns, axes=1)
    odd, even = {}, {}
    for a in (0.25e-9, 0.5e-9):
        cp = recon.coefficients(system.image(a * shape))
        cm = recon.coefficients(system.image(-a * shape))
        odd[a], even[a] = (cp - cm) / 2, (cp + cm) / 2 - recon.coefficients(system.image())
        # Odd part = linear response (third-order error ~ (2 pi a sigma / lambda)^2 ~ 1e-4)
        # plus the references' own second-order term, of relative order the probes' phase
        # 2 pi A0 / lambda = 0.019 (5 nm in the pupil at every frequency; measured 1.4 %).
        assert _rel(odd[a], (a / A0) * proj @ c_true) < 0.03
    # Even part is the second-order response: doubling a multiplies its ratio to the odd
    # part by 2 (higher orders change that by ~ (2 pi a sigma / lambda)^2, << 10 %).
    ratio = [np.linalg.norm(even[a]) / np.linalg.norm(odd[a]) for a in (0.25e-9, 0.5e-9)]
    assert ratio[1] / ratio[0] == pytest.approx(2.0, rel=0.1)


def test_random_combination_recovered_to_its_truncation_error(cal):
    system, recon, _, c_flat, proj = cal
    m = system.modes
    rng = np.random.default_rng(12)
    c_true = np.where(m.active, 0.1 * rng.standard_normal(m.n_modes), 0.0)  # 0.5 nm rms per mode
    c = recon.coefficients(system.image(A0 * np.tensordot(c_true, m.patterns, axes=1))) - c_flat
    w_true = _wavefront(system, c_true)
    predicted = _rel(_wavefront(system, proj @ c_true), w_true)  # discarded directions only
    measured = _rel(_wavefront(system, c), w_true)
    # The 47 discarded directions hold ~47/224 of a random c's energy but transmit only
    # ~1e-3 of it through the apodized pupil (above), against ~0.1 for a random shape:
    # truncation error ~ sqrt(0.21 x 1e-2) ~ 1-2 % (measured 1.0 and 1.9 % for two seeds).
    # The second-order term (relative ~ pi a sigma_phi / lambda ~ 1e-3 before the pseudo-
    # inverse) adds in quadrature: measured within [0.9, 1] x predicted + 0.5 %.
    assert predicted < 0.03
    assert 0.9 * predicted <= measured <= predicted + 0.005


def test_correction_of_a_probe_span_aberration_reaches_the_coronagraph_floor(cal):
    system, recon, flat, c_flat, _ = cal
    m = system.modes
    rng = np.random.default_rng(13)
    aberration = A0 * np.tensordot(np.where(m.active, 0.2 * rng.standard_normal(m.n_modes), 0.0), m.patterns, 1)
    img = system.image(aberration)
    command = recon.dm_command(recon.coefficients(img) - c_flat)
    floor = system.contrast(system.image(pinhole=False))
    before = system.contrast(system.image(aberration, pinhole=False))
    after = system.contrast(system.image(aberration + command, pinhole=False))
    # 1 nm rms per mode: the speckles are ~45x the coronagraph's own residual (floor).
    assert before > 30 * floor
    # Residual field eps ~ 1.6 % of the aberration's (previous test): residual speckle
    # eps^2 x 45 ~ 1 % of the floor; the cross term with the floor's field has rms
    # <= 2 eps sqrt(45) ~ 0.2 of it and adds in quadrature (uncorrelated phases): the
    # contrast stays within ~3 % of the floor; tolerance 25 %.
    assert after < 1.25 * floor


@pytest.mark.parametrize("cutoff", [1e-5, 0.15])
def test_real_time_path_equals_the_reference_path(cal, cutoff):
    system, recon, *_ = cal
    r = Reconstructor(system.optics, system.modes, recon.references, A0, cutoff)
    rt = r.real_time()
    rng = np.random.default_rng(14)
    img = system.image(2e-9 * rng.standard_normal((SMALL.n_actuators,) * 2))
    coeffs = r.coefficients(img)
    ref = r.dm_command(coeffs)
    # float32 (eps 6e-8) through products of length <= n_det and the conditioning of the
    # kept singular values (<= 316 for 1e-5): 1e-5 of the largest coefficient / command.
    c32 = rt.coefficients(img.astype(np.float32))
    assert_allclose(c32, coeffs, atol=1e-5 * np.abs(coeffs).max())
    assert_allclose(rt(img.astype(np.float32)), ref, atol=1e-5 * np.abs(ref).max())


def test_fourier_synthesis_equals_the_probe_sum(cal):
    system, recon, *_ = cal
    rt = recon.real_time()
    c = np.random.default_rng(3).standard_normal(system.modes.n_modes)
    # Re((a - i b) e^{i theta}) = a cos + b sin: the separable synthesis is the probe sum
    # itself; float32 rounding of sums of n_modes unit terms: 1e-5 of the largest value.
    ref = -A0 * np.tensordot(c, system.modes.patterns, axes=1)
    assert_allclose(rt.command(c), ref, atol=1e-5 * np.abs(ref).max())
