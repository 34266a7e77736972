"""The real-time path of the SCC loop: image -> DM command with precomputed matrices, in float32.

Per frame (all exact evaluations of the reference route of
:class:`~fastscc_ctrl.scc.calibration.Reconstructor`):

1. a partial DFT of the image over the MTF side lobe only: one real matrix product
   ``image @ A_x`` (window folded in; Re and Im interleaved, read as complex without a
   copy), then one complex product ``A_y @ .`` over the lobe's rows — instead of the two full
   FFTs of the paper's estimate (section 3.2.1);
2. the side-lobe mask m1 and two tiny inverse DFTs to I_- at the dark-hole points (one
   sample per lambda/D, carrier removed);
3. the reconstructor ``G = -P^T pinv(C) R`` (P: probe patterns) applied to the I_- vector.
   ``pinv`` with a relative cutoff has rank ``n_kept``, so G is stored as ``L @ W`` with
   L of shape (n_act^2, rank) and W of shape (rank, n_vector) whenever that is cheaper
   than G itself (rank 65 with the default cutoff 0.15: 130 k instead of 970 k
   multiply-adds, and 0.5 MB instead of 3.9 MB of matrix to stream per frame).

Folding step 2 into the matrix (a single matrix on the ~1700 masked side-lobe pixels) is
exact too, but its input is 3.6 times longer than the I_- vector, which costs more than the
two small separable products it removes unless the rank is small (measured: the same
latency at rank 65).
"""

import numpy as np

from .sensing import SideLobeSensor

__all__ = ["RealTimeReconstructor"]

#: Singular values of G below this fraction of the largest are round-off (float32 output).
_RANK_TOL = 1e-7


class RealTimeReconstructor:
    """Image -> actuator command, float32, everything precomputed.

    Parameters
    ----------
    optics : OpticalTrain
        Detector grid and Lyot geometry.
    matrix : ndarray, shape (n_act**2, n_vector)
        Reconstructor from the I_- vector ``[Re I_-, Im I_-]`` (as
        :meth:`SideLobeSensor.vector`) to actuator commands (m OPD).
    n_actuators : int
        Actuators across the DM.

    Attributes
    ----------
    sensor : SideLobeSensor
        float32 partial-DFT sensor.
    rank : int
        Numerical rank of ``matrix`` (singular values above 1e-7 of the largest).
    factored : bool
        True when ``matrix`` is applied as ``L @ (W @ vector)``.
    """

    def __init__(self, optics, matrix, n_actuators):
        matrix = np.asarray(matrix, dtype=float)
        self.sensor = SideLobeSensor(optics, dtype=np.float32)
        self.n_actuators = n_actuators
        inside = np.flatnonzero(self.sensor.inside.ravel())
        n_pts = inside.size
        if matrix.shape != (n_actuators**2, 2 * n_pts):
            raise ValueError(f"matrix must have shape {(n_actuators**2, 2 * n_pts)}, got {matrix.shape}")
        # I_- as float32 pairs (Re, Im) per grid point: gather the points inside the dark
        # hole in that interleaved order and permute the matrix columns to match.
        self._gather = np.empty(2 * n_pts, dtype=np.intp)
        self._gather[0::2] = 2 * inside
        self._gather[1::2] = 2 * inside + 1
        interleaved = np.empty_like(matrix)
        interleaved[:, 0::2] = matrix[:, :n_pts]
        interleaved[:, 1::2] = matrix[:, n_pts:]
        u, s, wt = np.linalg.svd(interleaved, full_matrices=False)
        self.rank = int(np.sum(s > _RANK_TOL * s[0])) if s.size and s[0] > 0 else 0
        n_out, n_in = interleaved.shape
        self.factored = self.rank * (n_out + n_in) < n_out * n_in
        if self.factored:
            self._left = np.ascontiguousarray(u[:, : self.rank] * s[: self.rank], dtype=np.float32)
            self._right = np.ascontiguousarray(wt[: self.rank], dtype=np.float32)
        else:
            self._left = None
            self._right = np.ascontiguousarray(interleaved, dtype=np.float32)
        sen = self.sensor
        self._t = np.empty((optics.n_det, sen._ax_ri.shape[1]), dtype=np.float32)

    def __call__(self, image):
        """DM command for one frame.

        Parameters
        ----------
        image : ndarray, shape (n_det, n_det), float32 (other types are converted)

        Returns
        -------
        ndarray, float32, shape (n_actuators, n_actuators)
        """
        sen = self.sensor
        np.matmul(np.asarray(image, dtype=np.float32), sen._ax_ri, out=self._t)
        lobe = sen._ay @ self._t.view(np.complex64)
        lobe *= sen._m1
        z = sen._by @ lobe @ sen._bxt
        out = self._right @ z.view(np.float32).ravel()[self._gather]
        if self.factored:
            out = self._left @ out
        return out.reshape(self.n_actuators, self.n_actuators)
