"""The SCC's photon noise as a law of the residual the loop leaves.

Each coefficient is linear in the image, c_i = sum_p G_ip X_p with G_i the adjoint of the
reconstructor's row through the side-lobe sensor (:meth:`SideLobeSensor.adjoint`). With
Poisson counts the pixels are independent with variance I_p / N (image in fractions of the
entrance flux, N photo-electrons per frame: :func:`~fastscc_ctrl.scc.photometry.add_photon_noise`),
so the coefficient's noise variance is exactly

    sigma_i^2 = sum_p G_ip^2 I_p / N

for the mean image I. In closed loop the mean image is the floor I_0 (the pinhole reference and
the coronagraph's leak: the system without aberrations, its DM flat) plus the speckles the
residual leaves; a residual coefficient c_j of zero mean adds the intensity E[c_j^2] S_j with
S_j = (I(+p_j) + I(-p_j)) / 2 - I_0 (p_j: probe j at unit coefficient; the cross term with the
reference, the fringe the SCC reads, averages out). Hence the affine law
(:class:`fastscc_ctrl.sensor_noise.AffineNoise`) sigma^2 = alpha + B J with

    alpha_i = sum_p G_ip^2 I_0,p / N,    B_ij = sum_p G_ip^2 S_j,p / N,

the speckles of different modes adding in intensity (independent residuals). This is the law
stated by Gerard et al. 2018 (section 3.2.1) for a coefficient's noise, sigma^2 ~ (I_S + I_R +
I_leak) / (N |a_p|^2 I_R), with the intensities weighted by the reconstructor's own pixel weights
instead of smoothed by hand. Per sine/cosine pair (the gain map's layout) the law sums the
pair's two coefficients: alpha_P = alpha_cos + alpha_sin, B_PQ = sum_{i in P, j in Q} B_ij / 2
(each of Q's two coefficients carries half its residual J_Q).

What it leaves out: intensity that no probe makes (amplitude aberrations, frequencies beyond
the DM's control radius) and, unless ``dimming`` says it, the floor's dimming under the
atmosphere: the reference's and the leak's light is the star's coherent light, which the residual
wavefront dims by the same factor a^2 as the fringes the SCC reads, and that factor is the
optical gain G the loop measures (:mod:`fastscc_ctrl.scc.optical_gain`; the fringe of probe j is
the product of the reference's and the probe spot's amplitudes, each dimmed by a), so the floor in
the loop is G I_0: ``photon_noise_law(..., dimming=G)`` gives alpha G.
"""

import numbers

import numpy as np

from .._threads import parallel_map
from ..sensor_noise import AffineNoise
from .sensing import SideLobeSensor
from .system import SCCSystem

__all__ = ["photon_noise_law", "pair_law"]


def photon_noise_law(system, reconstructor, batch=32, dimming=1.0):
    """The coefficients' photon-noise law of an SCC loop (module docstring), per coefficient.

    Parameters
    ----------
    system : SCCSystem
        The instrument (its configuration, apodizer and photon count; its static aberrations
        are not used: the floor is the corrected state).
    reconstructor : Reconstructor
        The calibrated least-squares reconstructor (:func:`~fastscc_ctrl.scc.calibration.calibrate`).
    batch : int
        Probe images and pixel weights computed per batch (the batches shared among the
        system's threads, :attr:`OpticalTrain.threads`; the law does not depend on them).
    dimming : float
        The floor's light in the loop over the unaberrated floor's, in (0, 1] (module docstring:
        the measured optical gain G); 1 (default) for the unaberrated floor.

    Returns
    -------
    AffineNoise
        Over the coefficients in mode order, in probe units (coefficient 1 = one probe
        amplitude); inactive coefficients have floor and coupling 0.
    """
    if isinstance(dimming, bool) or not isinstance(dimming, numbers.Real) or not 0 < dimming <= 1:
        raise ValueError(f"dimming must be a number in (0, 1], got {dimming!r}")
    threads = system.optics.threads
    clean = SCCSystem(system.config, apodizer=system.optics.apodizer, threads=threads)
    modes = clean.modes
    amp = system.config.probe_amplitude
    sensor = SideLobeSensor(clean.optics, dtype=np.float64)
    active = np.flatnonzero(modes.active)
    floor_image = clean.image()
    n_pix = floor_image.size
    spots = np.zeros((n_pix, active.size), dtype=np.float32)  # S_j, one column per active mode
    for lo in range(0, active.size, batch):
        idx = active[lo:lo + batch]
        plus = clean.image(amp * modes.patterns[idx])
        minus = clean.image(-amp * modes.patterns[idx])
        spots[:, lo:lo + idx.size] = (0.5 * (plus + minus) - floor_image).reshape(idx.size, -1).T
    m = modes.n_modes
    alpha, coupling = np.zeros(m), np.zeros((m, m))

    def rows(lo):  # a batch of rows of the law, on the system's threads (each batch as alone)
        idx = active[lo:lo + batch]
        w2 = sensor.adjoint(reconstructor.matrix[idx]).reshape(idx.size, -1) ** 2  # G_i^2
        alpha[idx] = w2 @ floor_image.ravel()
        coupling[np.ix_(idx, active)] = w2.astype(np.float32) @ spots

    parallel_map(rows, range(0, active.size, batch), threads)
    n = system.n_photons
    return AffineNoise(alpha * float(dimming) / n, np.maximum(coupling, 0.0) / n)


def pair_law(law, modes):
    """The law per sine/cosine pair, on the flattened pair layout (module docstring).

    Parameters
    ----------
    law : AffineNoise
        Per coefficient, in mode order (:func:`photon_noise_law`).
    modes : FourierModes

    Returns
    -------
    AffineNoise
        Over ``modes.pair_shape`` flattened in C order (the gain map's modes).
    """
    n_pairs = int(np.prod(modes.pair_shape))
    pair = np.arange(modes.n_modes).reshape(modes.pair_shape + (2,))
    pair_of = np.empty(modes.n_modes, int)
    pair_of[pair.ravel()] = np.repeat(np.arange(n_pairs), 2)
    alpha = np.bincount(pair_of, weights=law.floor, minlength=n_pairs)
    onehot = np.zeros((modes.n_modes, n_pairs))
    onehot[np.arange(modes.n_modes), pair_of] = 1.0
    return AffineNoise(alpha, onehot.T @ law.coupling @ onehot / 2)
