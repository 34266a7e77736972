"""Sensor noise that depends on the loop: the law the gain optimiser solves with.

A constant noise, the white floor of the telemetry's PSD, is what a gain map assumes by
default. A sensor whose photon noise follows the light it sees has a noise that depends on
what the loop leaves: the self-coherent camera's coefficient noise grows with the speckle
intensity at each mode's spot (Gerard et al. 2018, section 3.2.1; the law of
:mod:`fastscc_ctrl.scc.noise`), so open-loop telemetry, whose speckles are bright, carries more
noise than the closed loop will. :class:`AffineNoise` is the law

    sigma^2 = alpha + B J,

per mode: J (M,) the modes' frame residual variances, alpha (M,) the noise variance with no
residual, B (M, M) >= 0 how each mode's residual raises each mode's noise (Poisson noise is
linear in the mean intensity, and the mean speckle intensity is linear in the residual
variances).

**Telemetry.** A record's measured coefficient is the residual plus the noise, with the
noise uncorrelated with the residual of the same frame (the loop acts one frame later), so its
mean square is m2 = J + sigma^2 (the mean included: static speckles are light too), and the
law's noise of the record solves (I + B) J = m2 - alpha (:meth:`AffineNoise.recorded`; the
check of a law against a record). The optimiser measures the record's noise instead (its PSD's
white floor), which needs no law, and uses the law for the loop to come.

**Calibrated on the record.** A law computed from a model of the sensor can miss light that
grows with the residual (for the SCC: speckles of the wavefront the reconstructor does not see,
which the measured residual J leaves out). :meth:`AffineNoise.calibrated` scales the coupling
by the one factor k >= 0 with which the law reproduces the noise measured in a record (summed
over the modes), the floor kept: one number fitted on the telemetry the gains are made from,
and the law then predicts the closed loops (``reports/closed_loop`` checks the prediction on
every loop).

**Closed loop.** For an integrator of gain g (any linear controller) the frame residual is
J(g) = a(g) + b(g) sigma^2 with a(g) = int S_phi |H_rej|^2 and b(g) = int |H_n|^2 / f_n (white
noise of unit variance), so with the law's own-mode term sigma^2 = alpha + c + beta J (beta =
B_ii, c = the other modes' contribution) the self-consistent residual is

    J(g) = (a(g) + b(g) (alpha + c)) / (1 - b(g) beta),

exact per mode; :func:`fastscc_ctrl.optimize.optimize_gains` (``noise=``) minimises it over g
and iterates c to its fixed point.

**File.** :meth:`AffineNoise.write` / :meth:`AffineNoise.read`: a ``.npz`` archive with the
arrays ``floor`` (M,) and ``coupling`` (M, M), modes in the telemetry's flattened (C) order
(``fastscc-ctrl gains --noise-law FILE``; ``fastscc-ctrl simulate`` writes the SCC's as
``noise_law.npz`` with ``noise_law = true``).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._atomic import atomic_path

__all__ = ["AffineNoise"]


@dataclass(frozen=True)
class AffineNoise:
    """Noise variance affine in the residual variances: sigma^2 = floor + coupling @ J.

    Parameters
    ----------
    floor : ndarray (M,)
        alpha: the noise variance of each mode with no residual (>= 0), in the telemetry's units.
    coupling : ndarray (M, M) or (M,)
        B >= 0: the rise of mode i's noise variance per unit residual variance of mode j; a
        vector is a diagonal B.

    Examples
    --------
    >>> import numpy as np
    >>> law = AffineNoise([0.1, 0.2], [[0.5, 0.0], [0.1, 0.2]])
    >>> np.round(law.variance([1.0, 2.0]), 12).tolist()
    [0.6, 0.7]
    """

    floor: np.ndarray
    coupling: np.ndarray

    def __post_init__(self):
        floor = np.atleast_1d(np.asarray(self.floor, dtype=float))
        b = np.asarray(self.coupling, dtype=float)
        if floor.ndim != 1:
            raise ValueError(f"floor must be a vector (M,), got shape {floor.shape}")
        b = np.diag(np.broadcast_to(b, floor.shape)) if b.ndim <= 1 else b
        if b.shape != (floor.size, floor.size):
            raise ValueError(f"coupling must be (M,) or (M, M) with M = {floor.size}, got shape {b.shape}")
        if not (np.all(np.isfinite(floor)) and np.all(floor >= 0) and np.all(np.isfinite(b)) and np.all(b >= 0)):
            raise ValueError("floor and coupling must be finite and >= 0")
        object.__setattr__(self, "floor", floor)
        object.__setattr__(self, "coupling", b)

    @property
    def n_modes(self):
        """Number of modes."""
        return int(self.floor.size)

    def variance(self, residual):
        """sigma^2 = floor + coupling @ residual.

        Parameters
        ----------
        residual : array_like (M,)
            Frame residual variances J.

        Returns
        -------
        ndarray (M,)
        """
        return self.floor + self.coupling @ np.asarray(residual, dtype=float)

    def recorded(self, mean_square):
        """The residual and the noise of a record whose coefficients have this mean square.

        Solves (I + B) J = m2 - alpha (module docstring), J clipped at 0.

        Parameters
        ----------
        mean_square : array_like (M,)
            Mean over frames of each mode's squared coefficient (its mean included).

        Returns
        -------
        residual, noise : ndarray (M,)
        """
        m2 = np.asarray(mean_square, dtype=float)
        j = np.linalg.solve(np.eye(self.n_modes) + self.coupling, m2 - self.floor)
        j = np.maximum(j, 0.0)
        return j, self.variance(j)

    def calibrated(self, mean_square, measured_noise, mask=None):
        """The law with its coupling scaled to reproduce a record's measured noise (module docstring).

        Solves ``sum_mask recorded(m2; floor, k B).noise = sum_mask measured_noise`` for k >= 0
        (the left side increases with k, from the floor's share at k = 0 to m2 as k grows);
        k = 0 when the floor alone already exceeds the measured noise.

        Parameters
        ----------
        mean_square : array_like (M,)
            The record's mean square per mode.
        measured_noise : array_like (M,)
            The noise variance measured in it (e.g. its PSD's white floor).
        mask : array_like of bool (M,), optional
            Modes of the sums (default all).

        Returns
        -------
        law : AffineNoise
        scale : float
            k.
        """
        from scipy.optimize import brentq

        m2 = np.asarray(mean_square, dtype=float)
        target = np.asarray(measured_noise, dtype=float)
        sel = np.ones(self.n_modes, bool) if mask is None else np.asarray(mask, bool)
        goal = float(target[sel].sum())

        def excess(log_k):
            law = AffineNoise(self.floor, self.coupling * np.exp(log_k))
            return float(law.recorded(m2)[1][sel].sum()) - goal

        lo, hi = np.log(1e-6), np.log(1e4)
        if excess(lo) >= 0:
            k = 0.0
        elif excess(hi) <= 0:
            k = float(np.exp(hi))
        else:
            k = float(np.exp(brentq(excess, lo, hi, xtol=1e-10)))
        return AffineNoise(self.floor, self.coupling * k), k

    def write(self, path, force=False):
        """Write the law as ``.npz`` (module docstring), atomically.

        Parameters
        ----------
        path : str or Path
            Ending in ``.npz``.
        force : bool
            Replace an existing file.
        """
        if not str(path).lower().endswith(".npz"):
            raise ValueError(f"a noise law is written as .npz, got {str(path)!r}")
        with atomic_path(path, force) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, floor=self.floor, coupling=self.coupling)

    @classmethod
    def read(cls, path):
        """Read a law written by :meth:`write`.

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        AffineNoise
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                if not {"floor", "coupling"} <= set(data.files):
                    raise ValueError(f"noise law {path}: needs the arrays 'floor' and 'coupling', has "
                                     f"{sorted(data.files)}")
                return cls(data["floor"], data["coupling"])
        except (OSError, EOFError) as exc:
            raise ValueError(f"noise law {path}: cannot read it as .npz ({exc})") from None

