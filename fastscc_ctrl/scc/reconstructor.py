"""The real-time reconstructor of the SCC loop: image -> modal coefficients -> DM command, float32.

Per frame, everything precomputed (all exact evaluations of the float64 reference route of
:class:`~fastscc_ctrl.scc.calibration.Reconstructor`):

1. I_- at the dark-hole points from the side-lobe sensor
   (:meth:`SideLobeSensor.interleaved_vector`: a partial DFT over the MTF side lobe only,
   instead of the two full FFTs of the paper's estimate, section 3.2.1), as float32
   (Re, Im) pairs;
2. the least-squares coefficients of the active probes, ``c = W v`` with
   ``W = pinv(C) R`` (this paper, section 3.1: covariance C = R R^T, references R; LOCI,
   Lafrenière et al. 2007, eq. 2-4), restricted to the active probes and with its columns
   permuted to the interleaved order;
3. after the temporal controller (one per sine/cosine pair, applied by the caller), the DM
   command ``-a sum_k c_k p_k`` (optical subtraction, probe amplitude a, probe patterns
   p_k = s_k cos or s_k sin, scale s_k) by a separable Fourier synthesis: with
   ``Z[ky, kx] = s (c_cos - i c_sin)``,
   ``sum_k c_k p_k = Re(E_y Z E_x^T)``, ``E[j, k] = exp(2 pi i k x_j)`` (x: actuator
   positions), since ``Re((a - i b) e^{i theta}) = a cos theta + b sin theta``. That is
   two small complex products instead of the N^2 x N^2 matrix of the probes.

The matrix W (the MAP one, or the truncated SVD's with its small tuned cutoff) is dense and
of full rank, so no low-rank factorisation is kept: step 2 is one float32 matrix-vector
product of n_active x 2 n_points.
"""

import numpy as np

from .sensing import SideLobeSensor

__all__ = ["RealTimeReconstructor"]


class RealTimeReconstructor:
    """Image -> modal coefficients -> actuator command, float32, everything precomputed.

    Parameters
    ----------
    optics : OpticalTrain
        Detector grid and Lyot geometry.
    modes : FourierModes
        The probes (their layout, activity and actuator positions).
    matrix : ndarray, shape (n_modes, 2 * n_points)
        Coefficients from the I_- vector ``[Re I_-, Im I_-]`` (:meth:`SideLobeSensor.vector`
        order), e.g. :attr:`Reconstructor.matrix`.
    probe_amplitude : float
        Probe amplitude (m OPD): the command is ``-probe_amplitude * sum_k c_k p_k``.

    Attributes
    ----------
    sensor : SideLobeSensor
        float32 partial-DFT sensor.
    n_modes : int
        Number of modes (coefficients per frame; inactive ones stay 0).
    """

    def __init__(self, optics, modes, matrix, probe_amplitude):
        self.sensor = SideLobeSensor(optics, dtype=np.float32)
        self.modes = modes
        self.n_modes = modes.n_modes
        matrix = np.asarray(matrix, dtype=float)
        if matrix.shape != (modes.n_modes, 2 * self.sensor.n_points):
            raise ValueError(
                f"matrix must have shape {(modes.n_modes, 2 * self.sensor.n_points)}, got {matrix.shape}"
            )
        self._active = np.flatnonzero(modes.active)
        self._w = np.ascontiguousarray(self.sensor.interleave_columns(matrix[self._active]), dtype=np.float32)
        # Fourier synthesis of the probes: Z[ky, kx] = c_cos - i c_sin, command = Re(E_y Z E_x^T).
        ky_u, iy = np.unique(modes.ky, return_inverse=True)
        kx_u, ix = np.unique(modes.kx, return_inverse=True)
        self._z_index = np.ravel_multi_index((iy, ix), (ky_u.size, kx_u.size))
        self._zshape = (ky_u.size, kx_u.size)
        x = modes.x_act
        amp = float(probe_amplitude)
        self._ey = (-amp * np.exp(2j * np.pi * np.outer(x, ky_u))).astype(np.complex64)
        self._ext = np.exp(2j * np.pi * np.outer(kx_u, x)).astype(np.complex64)
        is_sine = np.asarray(modes.is_sine, bool)
        self._scatter = 2 * self._z_index + is_sine
        self._signed_scale = (np.where(is_sine, -1.0, 1.0) * modes.scale).astype(np.float32)

    def coefficients(self, image):
        """Least-squares probe coefficients of one frame (steps 1-2 of the module docstring).

        Parameters
        ----------
        image : ndarray, shape (n_det, n_det), float32 (other types are converted)

        Returns
        -------
        ndarray, float32, shape (n_modes,)
            Zero for the inactive probes.
        """
        out = np.zeros(self.n_modes, dtype=np.float32)
        out[self._active] = self._w @ self.sensor.interleaved_vector(image)
        return out

    def command(self, coefficients):
        """DM command ``-a sum_k c_k p_k`` (step 3 of the module docstring).

        Parameters
        ----------
        coefficients : ndarray, shape (n_modes,)
            Modal coefficients (e.g. the controller's output).

        Returns
        -------
        ndarray, float32, shape (n_actuators, n_actuators)
            Actuator OPD (m).
        """
        z = np.zeros(2 * self._zshape[0] * self._zshape[1], dtype=np.float32)
        # (Re, Im) pairs of Z: one scatter of s c_cos to Re and of -s c_sin to Im
        z[self._scatter] = np.asarray(coefficients, dtype=np.float32) * self._signed_scale
        return (self._ey @ z.view(np.complex64).reshape(self._zshape) @ self._ext).real

    def __call__(self, image):
        """DM correction for one frame: ``command(coefficients(image))``.

        Parameters
        ----------
        image : ndarray, shape (n_det, n_det)

        Returns
        -------
        ndarray, float32, shape (n_actuators, n_actuators)
        """
        return self.command(self.coefficients(image))
