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

The truncated SVD has one number tuned at one star. The default reconstructor is the
maximum a posteriori (MAP) estimate instead (Fusco et al. 2001, JOSA A 18, 2527, eq. 8;
Béchet, Tallon & Thiébaut 2009 for the closed loop): with the measurement t = R^T c + n, the
noise n of covariance N (diagonal: each I_- element's photon-noise variance
``sum_p S_qp^2 I_p / N_ph`` at the open loop's mean image, exact through the side-lobe sensor's
adjoint) and the prior c ~ N(0, Sigma) (Sigma diagonal: each mode's expected variance under the
static phase and the atmosphere, :func:`~fastscc_ctrl.scc.aberrations.modal_variance`),

    c = (R N^-1 R^T + Sigma^-1)^-1 R N^-1 t.

Nothing is tuned: the regularisation follows the star's flux (through N) and the aberrations'
power (through Sigma). In the whitened problem the reconstructor keeps each direction with the
filter factor theta / (1 + theta) (theta: the direction's signal-to-noise ratio, the
eigenvalues of Sigma^(1/2) R N^-1 R^T Sigma^(1/2)); its effective rank is their sum, the trace
of the response ``W R^T`` (for the truncated SVD, the number of directions kept).
"""

import time

import numpy as np

from .._threads import parallel_map
from .aberrations import modal_variance
from .dm import DeformableMirror
from .optics import pupil_support
from .reconstructor import RealTimeReconstructor
from .sensing import SideLobeSensor

__all__ = ["calibrate", "Reconstructor", "element_noise", "noise_to_dm", "propagated_variance"]

_TEMPORARY_BYTES = 512 * 2**20  # what propagated_variance's batches may hold at once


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
        Relative cutoff of the pseudo-inverse (the truncated SVD, without ``prior``).
    calibration_s : float
        Wall time the calibration took (s).
    prior : ndarray, shape (n_modes,), optional
        Prior variance of each coefficient (> 0 on the active modes): with ``noise``, the MAP
        reconstructor (module docstring) instead of the truncated SVD.
    noise : ndarray, shape (n_vector,), optional
        Noise variance of each element of the I_- vector (:func:`element_noise`).

    Attributes
    ----------
    kind : str
        ``"map"`` or ``"tsvd"``.
    matrix : ndarray, shape (n_modes, n_vector)
        Coefficients = matrix @ t: ``pinv(C) R``, or the MAP matrix.
    singular_values : ndarray
        Singular values of C (descending).
    n_kept : int
        Directions kept: singular values above the cutoff; for the MAP, directions with
        signal-to-noise ratio theta >= 1 (filter factor >= 1/2).
    effective_rank : float
        Trace of the response ``matrix @ references.T`` (the number of directions the
        reconstructor passes, each weighted by its filter factor).
    loop_gain : ndarray, shape (n_modes,)
        The reconstructor's own gain on what each mode's coefficient sees, ``(M M)_kk / M_kk``
        with the response M = ``matrix @ references.T``: for M = V diag(mu) V^-1 it is the mean
        filter factor mu_j over the directions of mode k, weighted by how much of each the
        coefficient passes (mu_j V_kj V^-1_jk). A projection (the truncated SVD) has M M = M:
        1 on every mode (the directions it keeps pass whole, the loop's gain there is g); the
        MAP shrinks each direction by mu_j < 1, so an integrator g runs as g mu_j there. The
        optimisers take it as part of the optical gain (0 on inactive modes).
    """

    def __init__(self, optics, modes, references, probe_amplitude, svd_cutoff, calibration_s=float("nan"),
                 prior=None, noise=None):
        self.optics = optics
        self.modes = modes
        self.references = references
        self.probe_amplitude = probe_amplitude
        self.svd_cutoff = svd_cutoff
        self.calibration_s = calibration_s
        self.sensor = SideLobeSensor(optics, dtype=np.float64)
        cov = references @ references.T
        self.singular_values = np.linalg.svd(cov, compute_uv=False)
        if (prior is None) != (noise is None):
            raise ValueError("prior and noise go together (the MAP reconstructor needs both)")
        self.kind = "tsvd" if prior is None else "map"
        if prior is None:
            self.n_kept = int(np.sum(self.singular_values > svd_cutoff * self.singular_values[0]))
            self.matrix = np.linalg.pinv(cov, rcond=svd_cutoff, hermitian=True) @ references
        else:
            self.matrix, theta = _map_matrix(references, modes.active, np.asarray(prior, float),
                                             np.asarray(noise, float))
            self.n_kept = int(np.sum(theta >= 1.0))
        self.effective_rank = float(np.einsum("ij,ij->", self.matrix, references))
        response = self.matrix @ references.T
        diag = np.diag(response)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.loop_gain = np.where(diag > 0, np.einsum("ij,ji->i", response, response) / diag, 0.0)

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


def calibrate(system, batch=32, progress=None, mean_image=None, atmosphere=None):
    """Record the probe images and build the reconstructor (section 3.1 of the paper).

    Parameters
    ----------
    system : SCCSystem
        Instrument (with its static aberrations; no photon noise: daytime calibration).
        ``config.reconstructor`` chooses the MAP (default) or the truncated SVD.
    batch : int
        Probe images propagated per batch (memory vs speed).
    progress : callable, optional
        Called as ``progress(done, total)`` after each batch (probe images recorded so far).
    mean_image : ndarray, shape (n_det, n_det), optional
        The open loop's mean image (fractions of the entrance flux), whose photon noise the MAP
        reconstructor weighs (:func:`element_noise`); default the flat-DM image of ``system``
        (no atmosphere).
    atmosphere : object with ``projection_variance(patterns)``, optional
        The run's atmosphere (:mod:`fastscc_ctrl.scc.atmosphere`), whose own spatial spectrum
        gives the MAP prior's atmospheric part; default the configuration's power law.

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
    prior = noise = None
    if system.config.reconstructor == "map":
        prior = np.zeros(modes.n_modes)
        prior[active] = modal_variance(system.config, system.dm.opd(amp * modes.patterns[active]),
                                       pupil_support(system.config), atmosphere)
        noise = element_noise(system.optics, flat if mean_image is None else mean_image, system.n_photons)
    return Reconstructor(system.optics, modes, refs, amp, system.config.svd_cutoff, time.perf_counter() - t0,
                         prior=prior, noise=noise)


def _map_matrix(references, active, prior, noise):
    """MAP matrix on the active modes (module docstring) and the directions' SNRs theta."""
    idx = np.flatnonzero(active)
    if np.any(prior[idx] <= 0) or np.any(noise <= 0):
        raise ValueError("the MAP reconstructor needs a positive prior on every active mode and positive noise")
    r = references[idx]
    rw = r / noise
    normal = rw @ r.T
    root = np.sqrt(prior[idx])
    theta = np.linalg.eigvalsh(root[:, None] * normal * root[None, :])
    normal[np.diag_indices_from(normal)] += 1.0 / prior[idx]
    matrix = np.zeros_like(references)
    matrix[idx] = np.linalg.solve(normal, rw)
    return matrix, theta


def propagated_variance(optics, weights, mean_image, n_photons, batch=256):
    """Photon-noise variance of linear functions ``weights @ vector(X)`` of an image, exactly.

    :meth:`SideLobeSensor.vector` is linear, so row w gives ``sum_p g_p X_p`` with g the
    sensor's adjoint of w (:meth:`SideLobeSensor.adjoint`); with Poisson counts the pixels are
    independent with variance ``I_p / N`` (image in fractions of the entrance flux,
    :func:`~fastscc_ctrl.scc.photometry.add_photon_noise`), so its variance is
    ``sum_p g_p^2 I_p / N``.

    Parameters
    ----------
    optics : OpticalTrain
    weights : ndarray, shape (n_rows, 2 * n_points)
        In :meth:`SideLobeSensor.vector` order (e.g. a reconstructor's rows).
    mean_image : ndarray, shape (n_det, n_det)
        Mean image (fractions of the entrance flux).
    n_photons : float
        Photo-electrons per frame entering the optics.
    batch : int
        Rows computed at once (the batches shared among :attr:`OpticalTrain.threads`, as many
        at once as 512 MB of temporaries allow).

    Returns
    -------
    ndarray, shape (n_rows,)
    """
    sensor = SideLobeSensor(optics, dtype=np.float32)
    image = np.clip(np.asarray(mean_image, float), 0, None).ravel()
    w = np.asarray(weights, float)
    out = np.empty(w.shape[0])

    def rows(lo):  # a batch, on the optics' threads (each batch as alone)
        r = w[lo:lo + batch]
        out[lo:lo + r.shape[0]] = (sensor.adjoint(r).reshape(r.shape[0], -1) ** 2) @ image

    # each batch holds ~2 batch x n_det^2 float32 at once: threads up to a 512 MB budget
    budget = max(1, _TEMPORARY_BYTES // (8 * batch * image.size))
    parallel_map(rows, range(0, w.shape[0], batch), min(optics.threads, budget))
    return out / n_photons


def element_noise(optics, mean_image, n_photons):
    """Photon-noise variance of each element of the I_- vector (:func:`propagated_variance`
    of the unit rows: element q's variance is ``sum_p S_qp^2 I_p / N``).

    Parameters
    ----------
    optics : OpticalTrain
    mean_image : ndarray, shape (n_det, n_det)
    n_photons : float

    Returns
    -------
    ndarray, shape (2 * n_points,)
    """
    n = 2 * SideLobeSensor(optics).n_points
    return propagated_variance(optics, np.eye(n), mean_image, n_photons)


def noise_to_dm(reconstructor, mean_image, n_photons, batch=128):
    """The DM's rms OPD from one frame's photon noise through the reconstructor.

    Each coefficient's variance is ``sum_p G_ip^2 I_p / N`` exactly (G_i: row i of the
    reconstructor through the sensor's adjoint, :mod:`fastscc_ctrl.scc.noise`); the command
    ``-a sum_k c_k p_k`` then has the mean square ``sum_k var_k <P_k^2>`` over the pupil (P_k:
    the mode's pupil OPD at coefficient 1; the modes nearly orthogonal there, their
    correlations left out).

    Parameters
    ----------
    reconstructor : Reconstructor
    mean_image : ndarray, shape (n_det, n_det)
        Mean image (fractions of the entrance flux).
    n_photons : float
        Photo-electrons per frame.
    batch : int
        Rows computed at once.

    Returns
    -------
    rms_m : float
        DM OPD rms over the pupil (m) per frame.
    variance : ndarray, shape (n_modes,)
        Each coefficient's noise variance (probe units).
    """
    modes = reconstructor.modes
    active = np.flatnonzero(modes.active)
    var = np.zeros(modes.n_modes)
    var[active] = propagated_variance(reconstructor.optics, reconstructor.matrix[active], mean_image, n_photons,
                                      batch)
    pupil = pupil_support(reconstructor.optics.config) > 0
    dm = DeformableMirror(reconstructor.optics.config, reconstructor.optics.x)
    power = np.zeros(modes.n_modes)
    for lo in range(0, active.size, batch):
        idx = active[lo:lo + batch]
        opd = dm.opd(reconstructor.probe_amplitude * modes.patterns[idx])
        power[idx] = np.mean(opd[:, pupil] ** 2, axis=1)
    return float(np.sqrt(np.sum(var * power))), var
