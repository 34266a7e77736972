"""Empirical rejection transfer function and a fit of the loop delay to it.

|H_rej|^2 is estimated per mode as PSD_CL / PSD_OL (Gerard et al. 2018 eq. 3; Dessenne
et al. 1999), with both PSDs from :func:`~fastscc_ctrl.psd.mode_psd`. The loop delay tau,
and optionally a gain scale s (an optical-gain error: the true loop gain is s g), are then
fitted by least squares on the logarithm: minimise

    sum over modes and bins of [10 log10 R_mk - 10 log10 |H_rej(f_k; s g_m, tau)|^2]^2.

Fitting the log is right for these data: each Welch estimate is a scaled chi-square
variable with the same number of degrees of freedom nu in the open- and closed-loop PSD, so
log R - log |H_rej|^2 is the log of an F(nu, nu) variable, which is symmetric about zero:
the fit is unbiased, and the median over modes of R is an unbiased curve to plot.
"""

from dataclasses import dataclass

import numpy as np
import scipy.optimize

from .psd import mode_psd
from .loop import LoopModel, loop_terms
from .controllers import LeakyIntegrator

__all__ = ["empirical_rejection", "fit_rejection", "RejectionFit", "model_rejection_db"]


def empirical_rejection(open_loop, closed_loop, ts, nperseg=256, combine="sum"):
    """|H_rej|^2 = PSD_CL / PSD_OL per mode and its median over modes.

    Parameters
    ----------
    open_loop, closed_loop : ndarray (n_frames, ...) or tuple (cos, sin)
        Open- and closed-loop telemetry of the same modes (frame counts may differ).

    Returns
    -------
    f : ndarray (K,)
    ratio : ndarray (K, M)
        Per-mode PSD ratio (modes flattened in C order).
    median : ndarray (K,)
        Median over modes.
    """
    f, p_ol = mode_psd(open_loop, ts, nperseg, combine)
    f2, p_cl = mode_psd(closed_loop, ts, nperseg, combine)
    if p_ol.shape[1:] != p_cl.shape[1:]:
        raise ValueError(f"open- and closed-loop telemetry have different mode layouts: "
                         f"{p_ol.shape[1:]} and {p_cl.shape[1:]}")
    p_ol, p_cl = p_ol.reshape(f.size, -1).astype(float), p_cl.reshape(f.size, -1).astype(float)
    good = np.all(p_ol > 0, axis=0)
    if not good.any():
        raise ValueError("open-loop telemetry has no mode with signal")
    ratio = np.full(p_ol.shape, np.nan)
    ratio[:, good] = p_cl[:, good] / p_ol[:, good]
    return f, ratio, np.nanmedian(ratio, axis=1)


def model_rejection_db(f, ts, delay, gain, leak=1.0, model="discrete"):
    """10 log10 |H_rej(f)|^2 with gains broadcast as (M, 1) against f (K,)."""
    d, gp = loop_terms(f, ts, delay, model, np.asarray(gain, float)[..., None],
                       np.asarray(leak, float)[..., None])
    return 20 * np.log10(np.abs(d) / np.abs(d + gp))


@dataclass(frozen=True)
class RejectionFit:
    """Result of :func:`fit_rejection`.

    Attributes
    ----------
    delay_s : float
        Fitted loop delay (s).
    gain_scale : float
        Fitted factor on the nominal gain (1 if not fitted).
    residual_db : float
        RMS of the log residual of the median curve, in dB.
    residual_db_modes : float
        RMS of the per-mode log residual (dominated by the PSD estimation noise).
    model : str
    f_max_hz : float
        Highest frequency used.
    """

    delay_s: float
    gain_scale: float
    residual_db: float
    residual_db_modes: float
    model: str
    f_max_hz: float

    def to_dict(self):
        """Plain dict."""
        return dict(self.__dict__)


def fit_rejection(f, ratio, ts, gain, leak=1.0, model="discrete", fit_gain_scale=True,
                  max_delay=None, f_max=None, skip_bins=2):
    """Fit the delay (and a gain scale) to an empirical rejection (module docstring).

    Parameters
    ----------
    f : ndarray (K,)
    ratio : ndarray (K, M)
        Per-mode PSD_CL / PSD_OL (NaN columns ignored).
    ts : float
    gain, leak : float or ndarray (M,)
        The closed loop's gain(s) and leak(s).
    model : {"discrete", "hybrid"}
        The discrete model is exact for frame-sampled telemetry.
    fit_gain_scale : bool
    max_delay : float, optional
        Upper bound of the delay search (default 10 ts). A fit that ends on it raises
        ValueError: the true delay may be longer.
    f_max : float, optional
        Use bins up to this frequency (default f_n).
    skip_bins : int
        Lowest bins left out: within the Hann window's main lobe of DC, where the detrend
        and leakage bias the deep-rejection estimate.

    Returns
    -------
    RejectionFit
    """
    max_delay = 10 * ts if max_delay is None else max_delay
    if not max_delay > 0:
        raise ValueError(f"max_delay must be > 0 (s), got {max_delay}")
    if np.any(np.asarray(gain, float) <= 0):
        raise ValueError("the closed-loop gain must be > 0 to fit a rejection")
    use = (np.arange(f.size) >= skip_bins) & (f <= (f_max or np.inf))
    cols = np.all(np.isfinite(ratio) & (ratio > 0), axis=0)
    if use.sum() < 3 or not cols.any():
        raise ValueError("not enough finite rejection data to fit")
    fk = f[use]
    data = 10 * np.log10(ratio[use][:, cols]).T  # (M, K)
    g = np.broadcast_to(np.asarray(gain, float), (ratio.shape[1],))[cols]
    l = np.broadcast_to(np.asarray(leak, float), (ratio.shape[1],))[cols]
    # one gain for all modes: fitting the mean log curve is the same least-squares problem
    if np.ptp(g) == 0 and np.ptp(l) == 0:
        data, g, l = data.mean(axis=0, keepdims=True), g[:1], l[:1]

    def resid(x):
        tau, s = x[0], (x[1] if fit_gain_scale else 1.0)
        return (data - model_rejection_db(fk, ts, tau, s * g, l, model)).ravel()

    taus = np.linspace(0, max_delay, int(np.ceil(24 * max_delay / ts)) + 1)  # T/24 steps
    scales = np.geomspace(0.25, 4, 41) if fit_gain_scale else [1.0]
    best = min(((np.sum(resid([t, s]) ** 2), t, s) for t in taus for s in scales))
    x0 = [best[1], best[2]] if fit_gain_scale else [best[1]]
    lb = [0.0, 0.05] if fit_gain_scale else [0.0]
    ub = [max_delay, 20.0] if fit_gain_scale else [max_delay]
    sol = scipy.optimize.least_squares(resid, np.clip(x0, lb, ub), bounds=(lb, ub), x_scale=[ts, 1.0][:len(x0)])
    tau = float(sol.x[0])
    s = float(sol.x[1]) if fit_gain_scale else 1.0
    if tau >= max_delay * (1 - 1e-6):
        raise ValueError(f"the fitted delay reached the search bound {max_delay:g} s "
                         "(--max-delay); the loop delay may be longer: raise the bound")
    if fit_gain_scale and (s <= lb[1] * (1 + 1e-6) or s >= ub[1] * (1 - 1e-6)):
        raise ValueError(f"the fitted gain scale reached its bound ({s:.3g}); the closed-loop "
                         "gain or the data do not fit this loop model")
    LoopModel(ts, tau, LeakyIntegrator(s * float(g[0]), float(l[0])), model)  # validate
    med = 10 * np.log10(np.nanmedian(ratio[use][:, cols], axis=1))
    gm = np.median(g) if np.ptp(g) else g[0]
    lm = np.median(l) if np.ptp(l) else l[0]
    r_med = med - model_rejection_db(fk, ts, tau, s * gm, lm, model)
    r_all = 10 * np.log10(ratio[use][:, cols]).T - model_rejection_db(
        fk, ts, tau, s * np.broadcast_to(np.asarray(gain, float), (ratio.shape[1],))[cols],
        np.broadcast_to(np.asarray(leak, float), (ratio.shape[1],))[cols], model)
    return RejectionFit(tau, s, float(np.sqrt(np.mean(r_med ** 2))),
                        float(np.sqrt(np.mean(r_all ** 2))), model, float(fk[-1]))
