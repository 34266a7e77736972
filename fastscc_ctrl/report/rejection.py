"""Empirical rejection report: measured |H_rej|^2 against the fitted and nominal models."""

import numpy as np
from matplotlib.figure import Figure

from ..loop import Plant
from ..rejection import model_rejection_db
from ._files import save_figure, staged_dir

__all__ = ["write_rejection_report", "rejection_figure"]


def rejection_figure(f, ratio, fit, ts, gain, leak, delay_nominal=None):
    """Figure: median and quartiles of PSD_CL/PSD_OL in dB, fitted and nominal model.

    Parameters
    ----------
    f : ndarray (K,)
        Frequencies (Hz) of the estimate.
    ratio : ndarray (K, n_modes)
        PSD_CL / PSD_OL per mode (:func:`~fastscc_ctrl.rejection.empirical_rejection`).
    fit : RejectionFit or None
        The fitted delay and gain scale (:func:`~fastscc_ctrl.rejection.fit_rejection`);
        None: no fit to draw (it failed).
    ts : float
        Frame period (s).
    gain, leak : float or ndarray
        Closed-loop gain and leak (their medians are drawn).
    delay_nominal : float, optional
        Nominal delay (s), drawn beside the fit.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (paper eq. 3 and figure 5a).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        db = 10 * np.log10(ratio)
    q1, med, q3 = np.nanpercentile(db, [25, 50, 75], axis=1)
    on = np.broadcast_to(np.asarray(gain, float), (ratio.shape[1],)) > 0  # masked modes: gain 0
    gm = float(np.median(np.broadcast_to(np.asarray(gain, float), (ratio.shape[1],))[on]))
    lm = float(np.median(np.broadcast_to(np.asarray(leak, float), (ratio.shape[1],))[on]))
    fig = Figure(figsize=(8, 5))
    ax = fig.subplots()
    ax.fill_between(f, q1, q3, color="0.8", label="per-mode quartiles")
    ax.semilogx(f, med, "k.", ms=4, label="median over modes (paper eq. 3)")
    model = "discrete" if fit is None else fit.model
    if fit is not None:
        ax.semilogx(f, model_rejection_db(Plant(ts, fit.delay_s, fit.model), f, fit.gain_scale * gm, lm),
                    "C3", label=f"fit ({fit.model}): tau = {fit.delay_s * 1e3:.3f} ms, "
                    f"gain x {fit.gain_scale:.3f}; residual {fit.residual_db:.2f} dB")
    if delay_nominal is not None:
        ax.semilogx(f, model_rejection_db(Plant(ts, delay_nominal, model), f, gm, lm), "C0--",
                    label=f"nominal: tau = {delay_nominal * 1e3:.3f} ms, g = {gm:.3g}")
    ax.axhline(0, color="k", lw=0.6, ls=":")
    ax.set_xlabel("temporal frequency (Hz)")
    ax.set_ylabel("|H_rej|² (dB)")
    ax.set_title("Empirical rejection transfer function")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(True, which="both", alpha=0.3)
    return fig


def write_rejection_report(f, ratio, fit, ts, gain, leak, out_dir, delay_nominal=None,
                           force=False, command=None):
    """Write ``out_dir/rejection.md`` and ``rejection.png`` (both or none).

    Parameters
    ----------
    f : ndarray (K,)
        Frequencies (Hz) of the estimate.
    ratio : ndarray (K, n_modes)
        PSD_CL / PSD_OL per mode (:func:`~fastscc_ctrl.rejection.empirical_rejection`).
    fit : RejectionFit
        The fitted delay and gain scale (:func:`~fastscc_ctrl.rejection.fit_rejection`).
    ts : float
        Frame period (s).
    gain, leak : float or ndarray
        Closed-loop gain and leak (their medians are drawn).
    out_dir : str or Path
        Report folder.
    delay_nominal : float, optional
        Nominal delay (s), shown beside the fit.
    force : bool
        Replace existing report files.
    command : str, optional
        The command that made the report, quoted in it.
    """
    with staged_dir(out_dir, ("rejection.md", "rejection.png"), force) as tmp:
        save_figure(rejection_figure(f, ratio, fit, ts, gain, leak, delay_nominal), tmp / "rejection.png")
        lines = ["# Empirical rejection", ""]
        if command:
            lines += ["Made by:", "", f"    {command}", ""]
        lines += [f"- modes: {ratio.shape[1]}, T_s = {ts * 1e3:g} ms, model fitted: {fit.model}",
                  f"- fitted delay: {fit.delay_s * 1e3:.4f} ms"
                  + (f" (nominal {delay_nominal * 1e3:.4f} ms)" if delay_nominal is not None else ""),
                  f"- fitted gain scale (optical-gain error): {fit.gain_scale:.4f}",
                  f"- residual: {fit.residual_db:.3f} dB rms ({fit.robust_residual_db:.3f} dB robust) "
                  "on the median curve "
                  f"({fit.expected_residual_db:.3f} dB expected from PSD estimation noise alone), "
                  f"{fit.residual_db_modes:.3f} dB rms per mode; {fit.n_modes} modes fitted "
                  "(those with gain > 0)",
                  "", "![rejection](rejection.png)", ""]
        (tmp / "rejection.md").write_text("\n".join(lines))
