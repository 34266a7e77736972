"""Photon budget and photon (Poisson) noise.

Zero point: Vega, 2MASS H band, 1.133e-13 W cm^-2 um^-1 = 1.133e-9 W m^-2 um^-1
(Cohen, Wheaton & Megeath 2003, AJ 126, 1090, table 2). Photon energy h c / lambda_0.
Photo-electrons per frame entering the simulated optics:

    N = F_0 10^(-0.4 m_H) (lambda_0 / (h c)) Delta_lambda * A * throughput * QE * t_frame,

with A = pi D^2 / 4 (unobstructed pupil) and Delta_lambda = bandwidth * lambda_0. The
apodizer, focal-plane mask and Lyot stop losses are simulated, not in ``throughput``.
Defaults: throughput 0.1 (telescope + AO + instrument optics), QE 0.8.
"""

import numpy as np

from ._photon_kernels import invert_counts

__all__ = ["H_BAND_ZERO_POINT", "photons_per_frame", "add_photon_noise"]

#: Vega H-band flux density (W m^-2 m^-1), Cohen et al. 2003 table 2.
H_BAND_ZERO_POINT = 1.133e-9 * 1e6
_H = 6.62607015e-34
_C = 2.99792458e8


def photons_per_frame(config):
    """Photo-electrons per frame from the star entering the simulated optics.

    Parameters
    ----------
    config : SCCConfig
        ``star_magnitude``, ``wavelength``, ``bandwidth``, ``diameter``, ``throughput``,
        ``quantum_efficiency``, ``frame_time``.

    Returns
    -------
    float
        About 2.5e6 for the defaults (m_H = 0, 8 m, 1 %, 4 ms).
    """
    flux = H_BAND_ZERO_POINT * 10 ** (-0.4 * config.star_magnitude)  # W m^-2 m^-1
    photon_rate = flux * config.wavelength / (_H * _C) * config.bandwidth * config.wavelength
    area = np.pi * config.diameter**2 / 4
    return float(photon_rate * area * config.throughput * config.quantum_efficiency * config.frame_time)


def add_photon_noise(image, n_photons, rng):
    """Poisson photo-electron counts for a noiseless image.

    Every pixel's count is Poisson with mean ``max(image, 0) * n_photons``, independently of
    the others, drawn by inversion from one uniform variate per pixel
    (:mod:`fastscc_ctrl.scc._photon_kernels`): behind a coronagraph almost every pixel has a
    mean far below one photon (6,539 photons on 352 x 352 pixels at m_H = 0 in the paper's
    set-up) and is decided by one comparison. The pixels of mean above
    :data:`~fastscc_ctrl.scc._photon_kernels.INVERSION_LIMIT` are drawn by ``rng.poisson``
    after them. A count does not decrease when its mean grows, for the same stream.

    Parameters
    ----------
    image : ndarray
        Fraction of the entrance flux per pixel (as :meth:`SCCSystem.image` returns); any
        shape: a batch of frames is a field of more pixels.
    n_photons : float
        Photo-electrons per frame entering the optics (:func:`photons_per_frame`).
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, float
        Counts divided by ``n_photons`` (same shape and units as ``image``, mean ``image``).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator when photon_noise is on")
    image = np.asarray(image, dtype=np.float64)
    counts, bright = invert_counts(image, n_photons, rng.random(image.size))
    if bright is None:
        raise ValueError("image must be finite for photon noise")
    if bright.size:
        counts[bright] = rng.poisson(image.flat[bright] * n_photons)
    return np.divide(counts.reshape(image.shape), n_photons, dtype=np.float64)
