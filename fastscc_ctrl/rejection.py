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

Quality: var(ln F(nu, nu)) = 2 psi'(nu / 2) ~ 4 / nu (Johnson, Kotz & Balakrishnan,
*Continuous Univariate Distributions* vol. 2, ch. 27), so a per-mode residual of rms
sigma_1 = (10 / ln 10) sqrt(4 / nu) dB is pure estimation noise, and the median curve of M
modes has sigma_1 sqrt(pi / (2 M)) (the median's asymptotic efficiency). A fit whose
robust median-curve residual (1.4826 x the median over bins of |residual|, the rms for
Gaussian errors, insensitive to the few bins of deep rejection where leakage floors the
measured ratio) exceeds max(1 dB, 3 x that) does not describe the data (for instance the
same record passed as open and closed loop) and is refused, as is one that ends on a bound
of its search. Modes of zero gain (masked in the map) are open loop and left out.
"""

from dataclasses import dataclass

import numpy as np

from .psd import mode_psd
from .loop import Plant

__all__ = ["empirical_rejection", "fit_rejection", "RejectionFit", "model_rejection_db"]


def empirical_rejection(open_loop, closed_loop, ts, nperseg=256, combine="sum"):
    """|H_rej|^2 = PSD_CL / PSD_OL per mode and its median over modes.

    Parameters
    ----------
    open_loop, closed_loop : ndarray (n_frames, ...) or tuple (cos, sin)
        Open- and closed-loop telemetry of the same modes (frame counts may differ).
    ts : float
        Frame period (s).
    nperseg : int
        Welch segment length (the same for both records, so that their bins match).
    combine : {"sum", "amplitude"}
        Pairs (:func:`~fastscc_ctrl.psd.mode_psd`).

    Returns
    -------
    f : ndarray (K,)
    ratio : ndarray (K, M)
        Per-mode PSD ratio (modes flattened in C order).
    median : ndarray (K,)
        Median over modes.
    """
    s_ol = mode_psd(open_loop, ts, nperseg, combine)
    s_cl = mode_psd(closed_loop, ts, nperseg, combine)
    f, p_ol, p_cl = s_ol.f, s_ol.psd, s_cl.psd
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


def model_rejection_db(plant, f, gain, leak=1.0):
    """10 log10 |H_rej(f)|^2 with gains broadcast as (M, 1) against f (K,).

    Parameters
    ----------
    plant : Plant
        Frame period, delay and loop model (:class:`~fastscc_ctrl.loop.Plant`).
    f : ndarray (K,)
        Frequencies (Hz).
    gain, leak : float or ndarray (M,)
        Controller gains and leaks.

    Returns
    -------
    ndarray (M, K) or (K,)
        The rejection in dB.
    """
    d, gp = plant.integrator_terms(f, np.asarray(gain, float)[..., None],
                                   np.asarray(leak, float)[..., None])
    return 20 * np.log10(np.abs(d) / np.abs(d + gp))


@dataclass(frozen=True)
class RejectionFit:
    """Result of :func:`fit_rejection`.

    Parameters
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
    expected_residual_db : float
        RMS the median-curve residual would have from estimation noise alone (module
        docstring).
    robust_residual_db : float
        1.4826 x the median over bins of the median curve's |residual| (dB); the fit is
        accepted when it is <= max(1, 3 x ``expected_residual_db``).
    n_modes : int
        Modes fitted (those with a gain > 0 and finite data).
    """

    delay_s: float
    gain_scale: float
    residual_db: float
    residual_db_modes: float
    model: str
    f_max_hz: float
    expected_residual_db: float = 0.0
    robust_residual_db: float = 0.0
    n_modes: int = 0

    def to_dict(self):
        """Plain dict.

        Returns
        -------
        dict
            Field name -> value.
        """
        return dict(self.__dict__)


def _grid_start(data, fk, ts, g, l, model, taus, scales, n_seed=64):
    """Best (tau, s) of the start-up grid: sum of squared log residuals on all pairs at once.

    Vectorised over the grid: for each delay, |H_rej|^2 = A / (A + 2 s g B + (s g)^2 C) with
    the coefficients of :func:`~fastscc_ctrl.gains.rejection_coefficients` evaluated once per
    distinct leak, and the residuals of every (scale, mode, bin) in one array; at most
    ``n_seed`` modes (spread over the gain range) seed the grid, all modes are polished.
    """
    from .gains import rejection_coefficients

    if data.shape[0] > n_seed:
        pick = np.argsort(g)[np.unique(np.linspace(0, data.shape[0] - 1, n_seed).astype(int))]
        data, g, l = data[pick], g[pick], l[pick]
    leaks, inv = np.unique(l, return_inverse=True)
    sg = np.asarray(scales, float)[:, None, None] * g[None, :, None]  # (S, M, 1)
    best = (np.inf, 0.0, 1.0)
    for tau in taus:  # a loop over the candidate delays, vectorised over scales, modes, bins
        coef = [rejection_coefficients(Plant(ts, tau, model), fk, lk) for lk in leaks]
        a, b, c = (np.stack([cf[i] for cf in coef])[inv][None] for i in range(3))  # (1, M, K)
        with np.errstate(divide="ignore", invalid="ignore"):  # |H_rej| = 0 (or 0/0): no minimum there
            r = data[None] - 10 * np.log10(a / (a + 2 * sg * b + sg * sg * c))
        cost = np.einsum("smk,smk->s", r, r)
        cost[~np.isfinite(cost)] = np.inf
        i = int(np.argmin(cost))
        if cost[i] < best[0]:
            best = (float(cost[i]), float(tau), float(scales[i]))
    return best[1], best[2]


def fit_rejection(f, ratio, ts, gain, leak=1.0, model="discrete", fit_gain_scale=True,
                  max_delay=None, f_max=None, skip_bins=2, dof=None):
    """Fit the delay (and a gain scale) to an empirical rejection (module docstring).

    Parameters
    ----------
    f : ndarray (K,)
    ratio : ndarray (K, M)
        Per-mode PSD_CL / PSD_OL (NaN columns ignored).
    ts : float
    gain, leak : float or ndarray (M,)
        The closed loop's gain(s) and leak(s); modes of gain 0 (masked) are left out.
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
    dof : float, optional
        Chi-square degrees of freedom of each PSD bin (default: those of 256-frame Welch
        segments on 2,000 frames, 14 segments, nu = 26.6); sets ``expected_residual_db``.

    Returns
    -------
    RejectionFit

    Raises
    ------
    ValueError
        No mode with a gain > 0, a fit on a bound of its search, or a residual too large for
        the data's estimation noise (module docstring).
    """
    from .psd import welch_dof

    max_delay = 10 * ts if max_delay is None else max_delay
    if not max_delay > 0:
        raise ValueError(f"max_delay must be > 0 (s), got {max_delay}")
    g_all = np.broadcast_to(np.asarray(gain, float), (ratio.shape[1],))
    l_all = np.broadcast_to(np.asarray(leak, float), (ratio.shape[1],))
    if np.any(g_all < 0) or not np.all(np.isfinite(g_all)):
        raise ValueError("the closed-loop gains must be finite and >= 0")
    if not np.any(g_all > 0):
        raise ValueError("the closed-loop gain must be > 0 to fit a rejection (every mode has gain 0)")
    use = (np.arange(f.size) >= skip_bins) & (f <= (f_max or np.inf))
    cols = np.all(np.isfinite(ratio) & (ratio > 0), axis=0) & (g_all > 0)
    if use.sum() < 3 or not cols.any():
        raise ValueError("not enough finite rejection data to fit")
    fk = f[use]
    data_all = 10 * np.log10(ratio[use][:, cols]).T  # (M, K)
    g, l = g_all[cols], l_all[cols]
    data = data_all
    # one gain for all modes: fitting the mean log curve is the same least-squares problem
    if np.ptp(g) == 0 and np.ptp(l) == 0:
        data, g, l = data.mean(axis=0, keepdims=True), g[:1], l[:1]

    def resid(x):
        tau, s = x[0], (x[1] if fit_gain_scale else 1.0)
        return (data - model_rejection_db(Plant(ts, tau, model), fk, s * g, l)).ravel()

    taus = np.linspace(0, max_delay, int(np.ceil(24 * max_delay / ts)) + 1)  # T/24 steps
    scales = np.geomspace(0.25, 4, 41) if fit_gain_scale else np.array([1.0])
    t0, s0 = _grid_start(data, fk, ts, g, l, model, taus, scales)
    x0 = [t0, s0] if fit_gain_scale else [t0]
    lb = [0.0, 0.05] if fit_gain_scale else [0.0]
    ub = [max_delay, 20.0] if fit_gain_scale else [max_delay]
    import scipy.optimize  # here: importing it costs every command ~0.3 s

    sol = scipy.optimize.least_squares(resid, np.clip(x0, lb, ub), bounds=(lb, ub), x_scale=[ts, 1.0][:len(x0)])
    tau = float(sol.x[0])
    s = float(sol.x[1]) if fit_gain_scale else 1.0
    if tau >= max_delay * (1 - 1e-6):
        raise ValueError(f"the fitted delay reached the search bound {max_delay:g} s "
                         "(max_delay); the loop delay may be longer: raise the bound")
    if fit_gain_scale and (s <= lb[1] * (1 + 1e-6) or s >= ub[1] * (1 - 1e-6)):
        raise ValueError(f"the fitted gain scale reached its bound ({s:.3g}); the closed-loop "
                         "gain or the data do not fit this loop model")
    plant = Plant(ts, tau, model)
    med = 10 * np.log10(np.nanmedian(ratio[use][:, cols], axis=1))
    gm = np.median(g) if np.ptp(g) else g[0]
    lm = np.median(l) if np.ptp(l) else l[0]
    r_med = med - model_rejection_db(plant, fk, s * gm, lm)
    r_all = data_all - model_rejection_db(plant, fk, s * g_all[cols], l_all[cols])
    nu = welch_dof(14) if dof is None else float(np.median(dof))
    n_fit = int(cols.sum())
    expected = 10 / np.log(10) * np.sqrt(4 / nu) * np.sqrt(np.pi / (2 * n_fit))
    robust = 1.4826 * float(np.median(np.abs(r_med)))
    fit = RejectionFit(tau, s, float(np.sqrt(np.mean(r_med ** 2))), float(np.sqrt(np.mean(r_all ** 2))),
                       model, float(fk[-1]), float(expected), robust, n_fit)
    if robust > max(1.0, 3 * expected):
        raise ValueError(f"the rejection fit failed: residual {robust:.2f} dB (robust rms) on the median "
                         f"curve, above max(1, 3 x {expected:.2f}) dB expected from estimation noise "
                         f"(fitted delay {tau * 1e3:.3g} ms, gain scale {s:.3g}); are the records open "
                         "and closed loop of the same modes, with this gain?")
    return fit
