"""Predicted residual variances of modal loops on the turbulence models of this package.

- :func:`true_residual_variance`: the frame-averaged residual (what the WFS sees), paper
  eq. 1 (Gerard et al. 2018, section 3.2.1),
  integral_0^{f_n} [PSD_phibar |H_rej|^2 + PSD_n |H_n|^2] df, with PSD_phibar the PSD of the
  frame-averaged turbulence (``psd_frame``) and PSD_n = 2 sigma^2 T. With the ``discrete``
  loop model it is exact for :class:`fastscc_ctrl.modal.ModalLoop` (expected value).
- :func:`continuous_residual_variance`: the within-frame mean square of the continuous
  residual (what a science exposure integrates) as the hybrid model predicts it,
  integral_0^inf PSD_phi |H_rej|^2 df + integral_0^{f_n} PSD_n |H_n|^2 df with PSD_phi the
  continuous PSD (``psd_continuous``); the hybrid model neglects aliasing, so this is an
  approximation (:doc:`/loop_models`).

Both integrate on a uniform midpoint grid (which never hits f = k/T, where the hybrid
model's H_rej is 0/0) and vectorise over modes and gains: the result has the broadcast shape
of the gains, the leaks, the turbulence parameters and noise_sigma.
"""

import numpy as np

from ..controllers import Integrator, LeakyIntegrator, as_controller
from .simulate import as_gain_arrays

__all__ = ["true_residual_variance", "continuous_residual_variance"]


def _loop_with(loop, gains, leaks):
    if gains is None:
        if leaks is not None:
            raise ValueError("leaks needs gains")
        return loop
    if hasattr(gains, "gains") or isinstance(gains, (Integrator, LeakyIntegrator)):
        gains, leaks = as_gain_arrays(gains, leaks)
    return loop.with_controller(as_controller(gains, leaks))


def _midpoints(fmax, n):
    if int(n) != n or n < 16:
        raise ValueError(f"n_freq must be an integer >= 16, got {n!r}")
    df = fmax / n
    return (np.arange(int(n)) + 0.5) * df, df


def _noise_term(loop, noise_sigma, n_freq):
    f, df = _midpoints(loop.nyquist_hz, n_freq)
    sigma = np.asarray(noise_sigma, dtype=float)
    if not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
        raise ValueError(f"noise_sigma must be finite and >= 0, got {noise_sigma!r}")
    hn2 = np.abs(loop.h_n(f)) ** 2
    return 2.0 * sigma**2 * loop.ts * np.sum(hn2, axis=-1) * df


def true_residual_variance(loop, turbulence, noise_sigma=0.0, gains=None, leaks=None, *,
                           n_sub=4, n_freq=4096):
    """Variance of the frame-averaged residual, paper eq. 1 with the frame-averaged PSD.

    Parameters
    ----------
    loop : LoopModel
        Frame period, delay and model (use ``model="discrete"`` for the exact value); its
        controller is used unless ``gains`` is given.
    turbulence : FrozenFlowTurbulence, AR1Turbulence or AR2Turbulence
        Per-mode turbulence, parameter shape ``()`` or ``(n_modes,)``.
    noise_sigma : float or array_like
        Rms of the white measurement noise per mode (one-sided PSD 2 sigma^2 T).
    gains, leaks : array_like or gain-map-like, optional
        Gains (and leaks) broadcast against the modes, e.g. shape (n_gains, 1) or
        (n_gains, n_modes); an object with ``.gains`` (and ``.leaks``) or a controller is
        flattened to one gain per mode (:func:`~fastscc_ctrl.modal.as_gain_arrays`). Default
        the loop's controller.
    n_sub : int
        Fine samples per frame of the simulated turbulence (sets ``psd_frame``).
    n_freq : int
        Midpoints on [0, f_n], >= 16. Resolve the narrowest resonance of |H_rej|^2 (near the
        maximum stable gain its width is about (1 - |pole|) / (2 pi T)).

    Returns
    -------
    ndarray or float
        sigma_res^2 = integral_0^{f_n} [psd_frame |H_rej|^2 + 2 sigma^2 T |H_n|^2] df
        (Gerard et al. 2018, eq. 1), broadcast shape of gains, leaks, modes and noise.
    """
    lp = _loop_with(loop, gains, leaks)
    f, df = _midpoints(lp.nyquist_hz, n_freq)
    turb = np.sum(turbulence.psd_frame(f, lp.ts, n_sub) * np.abs(lp.h_rej(f)) ** 2, axis=-1) * df
    return (turb + _noise_term(lp, noise_sigma, n_freq))[()]


def continuous_residual_variance(loop, turbulence, noise_sigma=0.0, gains=None, leaks=None, *,
                                 n_sub=4, n_freq=4096):
    """Within-frame mean square of the continuous residual as the loop model predicts it.

    Parameters
    ----------
    loop : LoopModel
        Frame period, delay and model (``model="hybrid"`` is the usual approximation); its
        controller is used unless ``gains`` is given.
    turbulence : FrozenFlowTurbulence, AR1Turbulence or AR2Turbulence
        Per-mode turbulence.
    noise_sigma : float or array_like
        Rms of the white measurement noise per mode.
    gains, leaks : array_like, optional
        As in :func:`true_residual_variance`.
    n_sub : int
        Fine samples per frame of the simulated turbulence (sets ``psd_continuous``).
    n_freq : int
        Midpoints per Nyquist band 1/(2T), >= 16; the turbulence integral runs over
        2 n_sub bands, up to F = n_sub / T, twice the fine Nyquist frequency.

    Returns
    -------
    ndarray or float
        integral_0^F psd_continuous (|H_rej|^2 - 1) df + variance
        + integral_0^{f_n} 2 sigma^2 T |H_n|^2 df. Adding the turbulence variance (the
        integral of psd_continuous over [0, inf)) counts the tail above F with
        |H_rej| = 1, where the loop no longer acts (|H_OL| ~ sinc^2(fT) << 1).
    """
    lp = _loop_with(loop, gains, leaks)
    f, df = _midpoints(n_sub / lp.ts, 2 * n_sub * int(n_freq))
    s = turbulence.psd_continuous(f, lp.ts, n_sub)
    turb = np.sum(s * (np.abs(lp.h_rej(f)) ** 2 - 1.0), axis=-1) * df
    var = np.asarray(turbulence.variance(lp.ts, n_sub))
    return (turb + var + _noise_term(lp, noise_sigma, n_freq))[()]
