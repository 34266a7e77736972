"""Deformable mirror: Gaussian influence functions on a square actuator grid, Fourier modes.

The DM surface is built from influence functions (not directly from Fourier modes):
``OPD = H @ c @ H.T`` with separable Gaussian influence functions ``h(x) =
exp(ln(coupling) (x / pitch)^2)`` (value ``coupling`` at the next actuator), divided by their lattice
sum so that a uniform command gives the same OPD on the actuators (with a ripple of
about 2 % between them for coupling 0.15). Commands and OPD are wavefront
optical path differences in metres (twice the mirror's surface height on reflection).

The control modes are the sine and cosine patterns of section 3.1 of the paper, sampled
at the actuators: spatial frequencies kx = 0.5 .. N/2 - 0.5 and ky = -N/2 + 0.5 ..
N/2 - 0.5 cycles per pupil (lambda/D offsets of the spots), N^2 modes in all.
"""

from dataclasses import dataclass

import numpy as np

from .mft import centred_coordinates

__all__ = ["DeformableMirror", "FourierModes", "fourier_modes"]


class DeformableMirror:
    """Square DM of ``n_actuators`` across D with Gaussian influence functions.

    Parameters
    ----------
    config : SCCConfig
        ``n_actuators`` and ``actuator_coupling``.
    x : ndarray, shape (n_pupil,)
        Pupil sample coordinates (units of D).

    Attributes
    ----------
    x_act : ndarray, shape (n_actuators,)
        Actuator positions (units of D), pitch D / n_actuators.
    x : ndarray, shape (n_pupil,)
        Pupil sample coordinates.
    influence : ndarray, shape (n_pupil, n_actuators)
        1-D influence matrix ``H``.
    """

    def __init__(self, config, x):
        n = config.n_actuators
        pitch = 1.0 / n
        self.x_act = centred_coordinates(n, pitch)
        log_c = np.log(config.actuator_coupling)
        lattice = np.exp(log_c * np.arange(-20, 21) ** 2).sum()
        h = np.exp(log_c * ((x[:, None] - self.x_act[None, :]) / pitch) ** 2) / lattice
        # Values below 1e-100 of the peak change no float64 result, but they (and their
        # products) underflow to subnormal numbers, on which the matrix products run ~10x slower.
        h[h < 1e-100 * h.max()] = 0.0
        self.influence = h
        self.x = np.asarray(x, dtype=float)
        self._influence_t = np.ascontiguousarray(h.T)

    def transfer(self, k):
        """1-D amplitude response of the DM to a sampled cosine of k cycles per D.

        The OPD of the command ``cos(2 pi k x_act)`` (one axis of the separable DM) is fitted
        by least squares over the pupil samples with ``t cos(2 pi k x)``; ``t`` is the
        fundamental's amplitude (the Gaussian influence function's low-pass: 0.30 at
        15.5 cycles/D for 32 actuators and coupling 0.15, so a 2-D probe at (15.5, 0.5)
        reaches the pupil at 0.30 of its actuator amplitude and one at (15.5, 15.5) at 0.09).

        Parameters
        ----------
        k : array_like
            Spatial frequencies (cycles per D).

        Returns
        -------
        ndarray, same shape as ``k``
        """
        k = np.asarray(k, dtype=float)
        arg_act = 2 * np.pi * k.reshape(-1, 1) * self.x_act[None, :]
        response = np.cos(arg_act) @ self.influence.T  # (n_k, n_pupil)
        ideal = np.cos(2 * np.pi * k.reshape(-1, 1) * self.x[None, :])
        return (np.sum(response * ideal, axis=1) / np.sum(ideal * ideal, axis=1)).reshape(k.shape)

    def opd(self, command):
        """OPD (m) of the DM for actuator commands (m).

        Parameters
        ----------
        command : ndarray, shape (..., n_actuators, n_actuators)
            Actuator strokes, ``[..., y, x]``.

        Returns
        -------
        ndarray, shape (..., n_pupil, n_pupil)
        """
        return self.influence @ np.asarray(command, dtype=float) @ self._influence_t


@dataclass(frozen=True)
class FourierModes:
    """Sine/cosine control modes and which (kx, ky) each coefficient is.

    Parameters
    ----------
    kx, ky : ndarray, shape (n_modes,)
        Spatial frequency (cycles per pupil = spot position in lambda/D).
    is_sine : ndarray of bool, shape (n_modes,)
        True for sine, False for cosine.
    active : ndarray of bool, shape (n_modes,)
        False for modes at separation <= effective_iwa (their probes are set to zero).
    patterns : ndarray, shape (n_modes, n_actuators, n_actuators)
        Actuator patterns ``scale * cos`` or ``scale * sin``.
    x_act : ndarray, shape (n_actuators,)
        Actuator positions (units of D) the patterns are sampled at.
    scale : ndarray, shape (n_modes,)
        Amplitude of each pattern on the actuators: 1, or ``1 / (t(kx) t(ky))`` with the
        DM's transfer t when the probes are normalised in the pupil.
    """

    kx: np.ndarray
    ky: np.ndarray
    is_sine: np.ndarray
    active: np.ndarray
    patterns: np.ndarray
    x_act: np.ndarray
    scale: np.ndarray

    @property
    def n_modes(self):
        """Number of modes (N^2)."""
        return self.kx.size

    @property
    def pair_shape(self):
        """Layout ``(n_ky, n_kx)`` of the sine/cosine pairs (one gain map pixel per pair)."""
        return (np.unique(self.ky).size, np.unique(self.kx).size)

    def split_pairs(self, coefficients):
        """Cosine and sine coefficients on the pair layout.

        Parameters
        ----------
        coefficients : ndarray, shape (..., n_modes)
            In mode order (ky, then kx, then cosine before sine; :func:`fourier_modes`).

        Returns
        -------
        cos, sin : ndarray, shape (..., n_ky, n_kx)
        """
        c = np.asarray(coefficients)
        pairs = c.reshape(c.shape[:-1] + self.pair_shape + (2,))
        return pairs[..., 0], pairs[..., 1]

    def join_pairs(self, cos, sin):
        """Inverse of :meth:`split_pairs`.

        Parameters
        ----------
        cos, sin : ndarray, shape (..., n_ky, n_kx)

        Returns
        -------
        ndarray, shape (..., n_modes)
        """
        both = np.stack(np.broadcast_arrays(cos, sin), axis=-1)
        return both.reshape(both.shape[:-3] + (self.n_modes,))

    def pair_values(self, per_pair):
        """Spread one value per pair (e.g. a gain map) to both of its modes.

        Parameters
        ----------
        per_pair : ndarray, shape (..., n_ky, n_kx)

        Returns
        -------
        ndarray, shape (..., n_modes)
        """
        return self.join_pairs(per_pair, per_pair)

    def to_dict(self):
        """Mode layout (without the patterns) as lists, e.g. for JSON.

        Returns
        -------
        dict
            ``kx``, ``ky``, ``is_sine``, ``active``.
        """
        return {
            "kx": self.kx.tolist(),
            "ky": self.ky.tolist(),
            "is_sine": self.is_sine.tolist(),
            "active": self.active.tolist(),
        }


def fourier_modes(config, x_act, transfer=None):
    """The N^2 sine and cosine modes of the paper's section 3.1.

    Spots at 0.5 lambda/D offsets: kx from 0.5 to N/2 - 0.5, ky from -(N/2 - 0.5) to
    N/2 - 0.5, in steps of 1; a cosine and a sine at each, so N^2 modes; those with
    ``hypot(kx, ky) <= effective_iwa`` are inactive (section 3.1, item 2).

    The paper's probes are "entrance pupil sine/cosine phase shifts": with ``transfer``
    (:meth:`DeformableMirror.transfer`) each actuator pattern is divided by the DM's
    response ``t(|kx|) t(|ky|)``, so that the OPD in the pupil has unit amplitude at every
    frequency (Gaussian influence functions alone pass 0.30 of it at (15.5, 0.5) cycles/D
    and 0.09 in the corners; normalised, 0.97 and 0.96 over the pupil square, the rest
    being the DM's aliased harmonics). The separable product is exact for the dominant term
    of ``cos(a + b) = cos a cos b - sin a sin b``.

    Parameters
    ----------
    config : SCCConfig
        ``n_actuators`` and ``effective_iwa``.
    x_act : ndarray, shape (n_actuators,)
        Actuator positions (units of D).
    transfer : callable, optional
        1-D DM amplitude response t(k); None keeps unit-amplitude actuator patterns.

    Returns
    -------
    FourierModes
        Ordered by ky, then kx, then cosine before sine.
    """
    half = config.n_actuators // 2
    kx1 = np.arange(half) + 0.5
    ky1 = np.arange(-half, half) + 0.5
    ky, kx, sine = np.meshgrid(ky1, kx1, [False, True], indexing="ij")
    kx, ky, sine = kx.ravel(), ky.ravel(), sine.ravel()
    arg = 2 * np.pi * (kx[:, None, None] * x_act[None, None, :] + ky[:, None, None] * x_act[None, :, None])
    scale = np.ones(kx.size) if transfer is None else 1.0 / (transfer(np.abs(kx)) * transfer(np.abs(ky)))
    patterns = scale[:, None, None] * np.where(sine[:, None, None], np.sin(arg), np.cos(arg))
    active = np.hypot(kx, ky) > config.effective_iwa
    return FourierModes(kx=kx, ky=ky, is_sine=sine, active=active, patterns=patterns,
                        x_act=np.asarray(x_act), scale=scale)
