"""A set of Fourier modes whose turbulence and SNR both fall with separation.

A Fourier mode of separation s (lambda/D) has spatial frequency k = s / D (cycles/m), so a
frozen-flow wind of speed v gives it a temporal knee f_c = v k (Conan, Rousset & Madec 1995).
Its rms follows a power law of the spatial PSD (a -2 power-law phase screen, as in Gerard et
al. 2018 section 3.1, gives variance ~ s^-2, rms ~ s^-1), and the SNR of its measurement
falls with separation as the speckles get fainter (Gerard et al. 2018 section 3.2.1 and
their optimal gain map: lower optimal gains further out).
"""

from dataclasses import dataclass

import numpy as np

from .turbulence import FrozenFlowTurbulence

__all__ = ["ModeSet", "make_mode_set"]


@dataclass(frozen=True)
class ModeSet:
    """Turbulence and noise of a set of modes (all arrays of shape (n_modes,)).

    Parameters
    ----------
    separation_lod : ndarray
        Separation of each mode (lambda/D).
    turbulence : FrozenFlowTurbulence
        Per-mode frozen-flow turbulence.
    noise_sigma : ndarray
        Per-mode rms of the white measurement noise (same units as the turbulence).
    """

    separation_lod: np.ndarray
    turbulence: FrozenFlowTurbulence
    noise_sigma: np.ndarray

    @property
    def snr(self):
        """Turbulence rms over noise rms per frame, per mode."""
        return self.turbulence.rms / self.noise_sigma


def make_mode_set(separation_lod, *, rms_at_1=1.0, rms_index=1.0, wind_speed=10.0,
                  diameter=8.0, snr_at_1=30.0, snr_index=1.5, slope=17.0 / 3.0):
    """Fourier modes with rms ~ s^-rms_index and SNR ~ s^-snr_index.

    Parameters
    ----------
    separation_lod : array_like
        Separations s (lambda/D), > 0; flattened in C order.
    rms_at_1 : float
        Turbulence rms of a mode at s = 1, > 0.
    rms_index : float
        rms(s) = rms_at_1 s^-rms_index (1 for a -2 power-law phase screen).
    wind_speed : float
        Frozen-flow wind speed v (m/s), > 0.
    diameter : float
        Telescope diameter D (m), > 0; knee f_c = v s / D.
    snr_at_1 : float
        Per-frame SNR rms / noise_sigma at s = 1, > 0.
    snr_index : float
        SNR(s) = snr_at_1 s^-snr_index, >= 0 (SNR falling with separation).
    slope : float
        Temporal power-law index above the knee, > 1.

    Returns
    -------
    ModeSet
    """
    s = np.asarray(separation_lod, dtype=float).ravel()
    if s.size == 0 or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"separation_lod must be finite and > 0, got {separation_lod!r}")
    for name, value in (("rms_at_1", rms_at_1), ("wind_speed", wind_speed),
                        ("diameter", diameter), ("snr_at_1", snr_at_1)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")
    if not np.isfinite(snr_index) or snr_index < 0:
        raise ValueError(f"snr_index must be >= 0, got {snr_index!r}")
    if not np.isfinite(rms_index):
        raise ValueError(f"rms_index must be finite, got {rms_index!r}")
    rms = rms_at_1 * s**-rms_index
    turbulence = FrozenFlowTurbulence(rms, wind_speed * s / diameter, slope)
    return ModeSet(s, turbulence, rms / (snr_at_1 * s**-snr_index))
