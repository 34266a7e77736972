"""Daytime calibration of the SCC DM control (this paper, section 3.1) and its reconstructor.

For each sine/cosine probe k (amplitude ``probe_amplitude``, spots at 0.5 lambda/D offsets,
probes with separation <= ``effective_iwa`` set to zero) the reference vector r_k is I_-
of the differential image (probe minus flat DM; Baudoz et al. 2012), as real and
imaginary parts at the dark-hole points. With R = [r_k] (N^2 rows), the covariance
C = R R^T, and for a target image with vector t the least-squares coefficients
(LOCI, Lafrenière et al. 2007, ApJ 660, 770, eq. 2-4) are

    c = pinv(C) R t,

with a relative SVD cutoff (numpy's ``rcond``; 1 would zero the inverse; the paper's 0.15,
tuned on its system, is ``SCCConfig.svd_cutoff``'s 3e-3 here, tuned on the closed loop). The DM
correction is ``-sum_k c_k probe_k`` (an optical subtraction).
"""

import time

import numpy as np

from .reconstructor import RealTimeReconstructor
from .sensing import SideLobeSensor

__all__ = ["calibrate", "Reconstructor"]


class Reconstructor:
    """Least-squares SCC reconstructor from a calibration.

    Parameters
    ----------
    optics : OpticalTrain
        Optics the calibration used (detector grid, Lyot geometry).
    modes : FourierModes
        Probe layout: coefficient ``i`` is the mode ``(modes.kx[i], modes.ky[i])``, sine
        if ``modes.is_sine[i]``.
    references : ndarray, shape (n_modes, n_vector)
        Reference vectors R (zero rows for inactive probes).
    probe_amplitude : float
        Probe amplitude (m OPD).
    svd_cutoff : float
        Relative cutoff of the pseudo-inverse.
    calibration_s : float
        Wall time the calibration took (s).

    Attributes
    ----------
    matrix : ndarray, shape (n_modes, n_vector)
        ``pinv(C) R``: coefficients = matrix @ t.
    singular_values : ndarray
        Singular values of C (descending).
    n_kept : int
        Number of singular values above the cutoff.
    """

    def __init__(self, optics, modes, references, probe_amplitude, svd_cutoff, calibration_s=float("nan")):
        self.optics = optics
        self.modes = modes
        self.references = references
        self.probe_amplitude = probe_amplitude
        self.svd_cutoff = svd_cutoff
        self.calibration_s = calibration_s
        self.sensor = SideLobeSensor(optics, dtype=np.float64)
        cov = references @ references.T
        self.singular_values = np.linalg.svd(cov, compute_uv=False)
        self.n_kept = int(np.sum(self.singular_values > svd_cutoff * self.singular_values[0]))
        self.matrix = np.linalg.pinv(cov, rcond=svd_cutoff, hermitian=True) @ references

    def coefficients(self, image):
        """Least-squares coefficients of the probes that match the image's I_-.

        Parameters
        ----------
        image : ndarray, shape (..., n_det, n_det)

        Returns
        -------
        ndarray, shape (..., n_modes)
        """
        return self.sensor.vector(image) @ self.matrix.T

    def dm_command(self, coefficients):
        """DM correction ``-sum_k c_k probe_k`` (actuator OPD, m).

        Parameters
        ----------
        coefficients : ndarray, shape (..., n_modes)

        Returns
        -------
        ndarray, shape (..., n_act, n_act)
        """
        return -self.probe_amplitude * np.tensordot(coefficients, self.modes.patterns, axes=1)

    def real_time(self):
        """The float32 real-time path image -> coefficients -> DM command.

        Returns
        -------
        RealTimeReconstructor
        """
        return RealTimeReconstructor(self.optics, self.modes, self.matrix, self.probe_amplitude)


def calibrate(system, batch=32, progress=None):
    """Record the probe images and build the reconstructor (section 3.1 of the paper).

    Parameters
    ----------
    system : SCCSystem
        Instrument (with its static aberrations; no photon noise: daytime calibration).
    batch : int
        Probe images propagated per batch (memory vs speed).
    progress : callable, optional
        Called as ``progress(done, total)`` after each batch (probe images recorded so far).

    Returns
    -------
    Reconstructor
    """
    if not isinstance(batch, int) or batch < 1:
        raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
    t0 = time.perf_counter()
    modes = system.modes
    amp = system.config.probe_amplitude
    sensor = SideLobeSensor(system.optics, dtype=np.float64)
    flat = system.image()
    n_vec = 2 * int(sensor.inside.sum())
    refs = np.zeros((modes.n_modes, n_vec))
    active = np.flatnonzero(modes.active)
    for start in range(0, active.size, batch):
        idx = active[start : start + batch]
        diff = system.image(amp * modes.patterns[idx]) - flat
        refs[idx] = sensor.vector(diff)
        if progress is not None:
            progress(start + idx.size, active.size)
    return Reconstructor(system.optics, modes, refs, amp, system.config.svd_cutoff, time.perf_counter() - t0)
