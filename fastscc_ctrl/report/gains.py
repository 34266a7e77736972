"""Gain-map report: the paper's figure 5 for the user's data, plus margin histograms.

(a) open-loop PSD and |H_rej(g_opt)|^2 of a bright and a faint mode, (b) their J(g) curves
with the optimum marked, (c) the gain map, (d) histograms of the phase and gain margins
(Gerard et al. 2018 sec. 3.2.1, figure 5).
"""

import numpy as np
from matplotlib.figure import Figure

from ..gains import cost_curves, rejection_coefficients
from ._files import save_figure, staged_dir

__all__ = ["write_gains_report", "REPORT_FILES", "pick_bright_faint", "bright_faint", "figure_psd_rejection",
           "figure_cost_curves", "figure_gain_map", "figure_margin_histograms"]

REPORT_FILES = ("gains.md", "psd_rejection.png", "cost_curves.png", "gain_map.png", "margins_hist.png")


def pick_bright_faint(gm):
    """Flat indices of a bright and a faint controlled mode.

    "Bright" and "faint" in the paper's sense (fig. 5): the speckle of the mode is measured
    with a high or a low SNR, which is what sets its optimal gain; so the controlled modes of
    largest and smallest optimal gain are taken (the total PSD is no guide: in faint modes
    it is dominated by noise). The faint one is taken among the modes whose optimum is not
    on the lower bound, when there are such modes, so that its J(g) has a minimum to show.

    Parameters
    ----------
    gm : GainMap
        A map from :func:`~fastscc_ctrl.optimize.optimize_gains`, with its ``diagnostics``.

    Returns
    -------
    bright, faint : int
        Flat indices of the two modes.
    """
    active = gm.diagnostics["active"]
    g = np.where(active, np.ravel(gm.gains), np.nan)
    # the faint example: the lowest gain not on the lower bound, if there is one
    inner = active & ~np.ravel(gm.low_snr)
    faint = np.where(inner, g, np.nan) if inner.any() else g
    return int(np.nanargmax(g)), int(np.nanargmin(faint))


def bright_faint(gm):
    """The bright and faint modes of :func:`pick_bright_faint` and their labels.

    Parameters
    ----------
    gm : GainMap
        A map from :func:`~fastscc_ctrl.optimize.optimize_gains`, with its ``diagnostics``.

    Returns
    -------
    modes : tuple of int
        Flat indices of the bright and the faint mode.
    labels : list of str
        ``"bright mode (i, j)"`` and ``"faint mode (i, j)"`` (array indices).
    """
    modes = pick_bright_faint(gm)
    return modes, [f"bright {_mode_label(gm, modes[0])}", f"faint {_mode_label(gm, modes[1])}"]


def _mode_label(gm, k):
    idx = tuple(int(i) for i in np.unravel_index(k, np.shape(gm.gains)))
    return f"mode {idx if len(idx) > 1 else idx[0]}"


def _leak(gm, k):
    return 1.0 if gm.leaks is None else float(np.ravel(gm.leaks)[k])


def figure_psd_rejection(gm, modes, labels):
    """(a) PSDs of the given modes and |H_rej(g_opt)|^2 (paper fig. 5a).

    Parameters
    ----------
    gm : GainMap
        A map from :func:`~fastscc_ctrl.optimize.optimize_gains`, with its ``diagnostics``.
    modes : sequence of int
        Flat mode indices to draw.
    labels : sequence of str
        Their legend labels.

    Returns
    -------
    matplotlib.figure.Figure
        The figure.
    """
    f, psd = gm.diagnostics["f"], gm.diagnostics["psd"]
    ts, delay, model = gm.meta["ts"], gm.meta["delay"], gm.meta["model"]
    fig = Figure(figsize=(8, 5))
    ax = fig.subplots()
    ax2 = ax.twinx()
    for c, (k, lab) in enumerate(zip(modes, labels)):
        g = float(np.ravel(gm.gains)[k])
        a, b, cc = rejection_coefficients(f, ts, delay, model, _leak(gm, k))
        ax.loglog(f, psd[:, k], color=f"C{c}", label=f"PSD, {lab}")
        ax2.loglog(f, a / (a + 2 * g * b + g * g * cc), color=f"C{c}", ls="--",
                   label=f"|H_rej|², {lab}, g_opt = {g:.3f}")
    ax.set_xlabel("temporal frequency (Hz)")
    ax.set_ylabel("open-loop PSD (units²/Hz)")
    ax2.set_ylabel("|H_rej(g_opt)|² (linear)")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="lower left")
    ax.set_title("(a) PSDs (solid) and optimal rejection (dashed), cf. paper fig. 5a")
    ax.grid(True, which="both", alpha=0.3)
    return fig


def figure_cost_curves(gm, modes, labels):
    """(b) J(g) / J(g_opt) of the given modes with the optimum marked (paper fig. 5b).

    Parameters
    ----------
    gm : GainMap
        A map from :func:`~fastscc_ctrl.optimize.optimize_gains`, with its ``diagnostics``.
    modes : sequence of int
        Flat mode indices to draw.
    labels : sequence of str
        Their legend labels.

    Returns
    -------
    matplotlib.figure.Figure
        The figure.
    """
    f, psd = gm.diagnostics["f"], gm.diagnostics["psd"]
    ts, delay, model = gm.meta["ts"], gm.meta["delay"], gm.meta["model"]
    fig = Figure(figsize=(7, 5))
    ax = fig.subplots()
    for c, (k, lab) in enumerate(zip(modes, labels)):
        lk = _leak(gm, k)
        g_hi = gm.diagnostics["gain_max_by_leak"][lk]
        grid = np.linspace(gm.diagnostics["gain_min"], g_hi, 300)
        coeffs = rejection_coefficients(f, ts, delay, model, lk)
        j = cost_curves(f, psd[:, [k]], grid, coeffs)[0]
        g = float(np.ravel(gm.gains)[k])
        jo = cost_curves(f, psd[:, [k]], [g], coeffs)[0, 0]
        ax.semilogy(grid, j / jo, color=f"C{c}", label=f"{lab}: g_opt = {g:.3f}")
        ax.plot(g, 1.0, "v", color=f"C{c}", ms=9)
    ax.set_xlabel("integrator gain g")
    ax.set_ylabel("J(g) / J(g_opt) (paper eq. 2)")
    ax.set_title("(b) gain optimisation curves, optimum marked")
    ax.legend(fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    return fig


def figure_gain_map(gm, extent=None):
    """(c) The gain map as an image (2-d layout) or against mode index (paper fig. 5c).

    Parameters
    ----------
    gm : GainMap
        A map from :func:`~fastscc_ctrl.optimize.optimize_gains`, with its ``diagnostics``.
    extent : tuple of float, optional
        (x0, x1, y0, y1) in lambda/D: labels a 2-d map by spatial frequency.

    Returns
    -------
    matplotlib.figure.Figure
        The figure.
    """
    gains = np.asarray(gm.gains, dtype=float)
    shown = np.where(gm.masked, np.nan, gains)
    fig = Figure(figsize=(6.5, 5.2))
    ax = fig.subplots()
    if gains.ndim == 2:
        im = ax.imshow(shown, origin="lower", cmap="viridis", interpolation="nearest", extent=extent)
        fig.colorbar(im, ax=ax, label="optimal gain", shrink=0.8)
        ax.set_xlabel("k_x (λ/D)" if extent else "mode x index")
        ax.set_ylabel("k_y (λ/D)" if extent else "mode y index")
        ax.set_title("(c) optimal gain map (masked modes blank)")
    else:
        ax.plot(np.arange(gains.size), shown.ravel(), ".", ms=3, label="optimal gain")
        low = np.ravel(gm.low_snr)
        ax.plot(np.nonzero(low)[0], gains.ravel()[low], "rx", ms=4, label="optimum on lower bound (low SNR)")
        ax.set_xlabel("mode index")
        ax.set_ylabel("optimal gain")
        ax.set_title("(c) optimal gain per mode")
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    return fig


def figure_margin_histograms(gm):
    """(d) Histograms of the phase and gain margins of the controlled modes.

    Parameters
    ----------
    gm : GainMap
        A map from :func:`~fastscc_ctrl.optimize.optimize_gains`, with its ``diagnostics``.

    Returns
    -------
    matplotlib.figure.Figure
        The figure.
    """
    on = ~np.ravel(gm.masked) & (np.ravel(gm.gains) > 0)
    pm = np.ravel(gm.phase_margin_deg)[on]
    gmg = np.ravel(gm.gain_margin)[on]
    fig = Figure(figsize=(10, 4))
    a1, a2 = fig.subplots(1, 2)
    a1.hist(pm[np.isfinite(pm)], bins=40, color="C0", label=f"{np.isfinite(pm).sum()} modes")
    a1.axvline(gm.meta["min_phase_margin"], color="k", ls="--", label="required")
    a1.set_xlabel("phase margin (deg)")
    a1.set_ylabel("number of modes")
    a1.legend(fontsize=8)
    fin = gmg[np.isfinite(gmg)]
    bins = np.geomspace(min(fin.min(), gm.meta["min_gain_margin"]) * 0.9, fin.max() * 1.1, 40)
    a2.hist(fin, bins=bins, color="C1", label=f"{fin.size} modes")
    a2.axvline(gm.meta["min_gain_margin"], color="k", ls="--", label="required")
    a2.set_xscale("log")
    a2.set_xlabel("gain margin (linear, log scale)")
    a2.set_ylabel("number of modes")
    a2.legend(fontsize=8)
    fig.suptitle("(d) margins of the optimised loops")
    return fig


def _psd_text(meta):
    if meta.get("psd_method", "welch") == "welch":
        return f"linear detrend, Welch, Hann, nperseg = {meta.get('nperseg')}, 50 % overlap"
    return (f"linear detrend, whole-record sine multitaper ({meta.get('n_tapers')} tapers), "
            "log-frequency bands")


def write_gains_report(gm, out_dir, force=False, command=None):
    """Write ``out_dir/gains.md`` and figures for a :class:`GainMap` with diagnostics.

    Parameters
    ----------
    gm : GainMap
        A map from :func:`~fastscc_ctrl.optimize.optimize_gains`, with its ``diagnostics``.
    out_dir : str or Path
        Report folder (all files or none).
    force : bool
        Replace existing report files.
    command : str, optional
        The command that made the report, quoted in it.
    """
    modes, labels = bright_faint(gm)
    with staged_dir(out_dir, REPORT_FILES, force) as tmp:
        save_figure(figure_psd_rejection(gm, modes, labels), tmp / "psd_rejection.png")
        save_figure(figure_cost_curves(gm, modes, labels), tmp / "cost_curves.png")
        save_figure(figure_gain_map(gm), tmp / "gain_map.png")
        save_figure(figure_margin_histograms(gm), tmp / "margins_hist.png")
        on = ~np.ravel(gm.masked)
        g = np.ravel(gm.gains)[on]
        meta = gm.meta
        lines = ["# Gain-map report", ""]
        if command:
            lines += ["Made by:", "", f"    {command}", ""]
        lines += [
            f"- loop: T_s = {meta['ts'] * 1e3:g} ms, tau = {meta['delay'] * 1e3:.4g} ms, "
            f"{meta['model']} model, {meta['controller']} controller",
            f"- telemetry: {meta['n_frames']} frames, {np.size(gm.gains)} modes "
            f"(layout {tuple(np.shape(gm.gains))}), path: {meta['path']}",
            f"- PSD: {_psd_text(meta)}; pairs combined: {meta['combine']}",
            f"- gain bound: {meta['gain_max']:.4f} (gain margin >= {meta['min_gain_margin']}, "
            f"phase margin >= {meta['min_phase_margin']} deg)",
            f"- controlled modes: {int(on.sum())}; low-SNR (optimum on the lower bound): "
            f"{int(np.sum(gm.low_snr))}; gains: min {g.min():.4f}, median {np.median(g):.4f}, "
            f"max {g.max():.4f}",
            "",
            "## (a) PSDs and optimal rejection", "", "![PSD and rejection](psd_rejection.png)", "",
            "## (b) J(g)", "", "![cost curves](cost_curves.png)", "",
            "## (c) Gain map", "", "![gain map](gain_map.png)", "",
            "## (d) Margins", "", "![margin histograms](margins_hist.png)", ""]
        (tmp / "gains.md").write_text("\n".join(lines))
