"""Gain-map report: the paper's figure 5 for the user's data, margin histograms, and the PSD
estimator's bias / variance trade-off.

(a) open-loop PSD and |H_rej(g_opt)|^2 of a bright and a faint mode, (b) their J(g) curves
with the optimum marked, (c) the gain map, (d) histograms of the phase and gain margins
(Gerard et al. 2018 sec. 3.2.1, figure 5), (e) the optimal gain of the two modes from PSD
estimates of coarser and finer frequency resolution (Welch segment lengths, multitaper taper
counts), with the standard error of each from the estimate's degrees of freedom
(:func:`~fastscc_ctrl.gains.gain_standard_error`): coarse resolution biases the gain of a
slow mode, finer resolution does not cost variance in the gain (J integrates over frequency).
"""

import numpy as np
from matplotlib.figure import Figure

from ..gains import cost_curves, gain_standard_error, minimize_cost, rejection_coefficients
from ..psd import DEFAULT_TAPERS
from ..spectra import Estimator
from ..science import integrator_cost_curves
from ._files import legend_below, save_figure, staged_dir

__all__ = ["write_gains_report", "REPORT_FILES", "pick_bright_faint", "bright_faint", "figure_psd_rejection",
           "figure_cost_curves", "figure_gain_map", "figure_margin_histograms", "figure_bias_variance",
           "estimator_study", "map_extent"]

REPORT_FILES = ("gains.md", "psd_rejection.png", "cost_curves.png", "gain_map.png", "margins_hist.png",
                "bias_variance.png")


def pick_bright_faint(gm):
    """Flat indices of a bright and a faint controlled mode.

    "Bright" and "faint" in the paper's sense (fig. 5): the speckle of the mode is measured
    with a high or a low SNR, which is what sets its optimal gain; so the controlled modes of
    largest and smallest optimal gain are taken (the total PSD is no guide: in faint modes
    it is dominated by noise). The faint one is taken among the modes whose optimum is not
    on the lower bound, when there are such modes, so that its J(g) has a minimum to show.
    A constant gain's map (``meta["constant"]``, one gain everywhere) has no such ordering: its
    bright mode is the controlled one of largest predicted improvement J(0) - J(g), its faint
    one the switched-off mode the gain would have hurt most (or, none switched off, the
    controlled one of least improvement).

    Parameters
    ----------
    gm : GainMap
        A map from :func:`~fastscc_ctrl.optimize.optimize_gains`, with its ``diagnostics``.

    Returns
    -------
    bright, faint : int
        Flat indices of the two modes.
    """
    active = gm.diagnostics["active"] & (np.ravel(gm.gains) > 0)  # switched-off modes: gain 0
    if gm.meta.get("constant") is not None and active.any():
        d = gm.diagnostics
        saved = np.full(d["active"].size, np.nan)
        saved[d["active"]] = d["cost_open"] - d["cost"]
        off = d["active"] & ~active
        faint = np.where(off if off.any() else active, saved, np.nan)  # most hurt, or least helped
        return int(np.nanargmax(np.where(active, saved, np.nan))), int(np.nanargmin(faint))
    if not active.any():
        active = gm.diagnostics["active"]
    g = np.where(active, np.ravel(gm.gains), np.nan)
    # the faint example: the lowest gain not on the lower bound, if there is one
    inner = active & ~np.ravel(gm.low_snr)
    faint = np.where(inner, g, np.nan) if inner.any() else g
    return int(np.nanargmax(g)), int(np.nanargmin(faint))


def bright_faint(gm, frequencies=None):
    """The bright and faint modes of :func:`pick_bright_faint` and their labels.

    Parameters
    ----------
    gm : GainMap
        A map from :func:`~fastscc_ctrl.optimize.optimize_gains`, with its ``diagnostics``.
    frequencies : tuple of ndarray, optional
        (k_x, k_y) of each mode of the map's layout (lambda/D), e.g.
        :func:`fastscc_ctrl.demo.half_dark_hole`: the labels name the modes by them.

    Returns
    -------
    modes : tuple of int
        Flat indices of the bright and the faint mode.
    labels : list of str
        ``"bright: k = (kx, ky) λ/D"`` and ``"faint: ..."`` with ``frequencies``, else
        ``"bright mode (i, j)"`` and ``"faint mode (i, j)"`` (array indices).
    """
    modes = pick_bright_faint(gm)
    return modes, [_mode_label(gm, k, kind, frequencies) for k, kind in zip(modes, ("bright", "faint"))]


def _mode_label(gm, k, kind, frequencies=None):
    if frequencies is not None:  # the demo's words (report/demo.py): one name per mode everywhere
        kx, ky = (np.ravel(f)[k] for f in frequencies)
        return f"{kind}: k = ({kx:.1f}, {ky:.1f}) λ/D, |k| = {np.hypot(kx, ky):.1f} λ/D"
    idx = tuple(int(i) for i in np.unravel_index(k, np.shape(gm.gains)))
    return f"{kind} mode {idx if len(idx) > 1 else idx[0]}"


def _leak(gm, k):
    return 1.0 if gm.leaks is None else float(np.ravel(gm.leaks)[k])


def _loop_gain(gm, k):
    """Loop gain (optical gain x map gain) of flat mode k."""
    return float(gm.diagnostics.get("loop_gains", np.ravel(gm.gains))[k])


def _loop_gain_factor(gm, k):
    """Optical gain of flat mode k (loop gain over map gain)."""
    og = gm.diagnostics.get("optical_gain")
    return float(np.ravel(og)[k]) if og is not None else float(gm.meta.get("optical_gain", 1.0))


def _weights(gm):
    return gm.diagnostics.get("weights")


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
    plant = gm.plant
    fig = Figure(figsize=(8, 5))
    ax = fig.subplots()
    ax2 = ax.twinx()
    for c, (k, lab) in enumerate(zip(modes, labels)):
        g = _loop_gain(gm, k)
        a, b, cc = rejection_coefficients(plant, f, _leak(gm, k))
        ax.loglog(f, psd[:, k], color=f"C{c}", label=f"PSD, {lab}")
        ax2.loglog(f, a / (a + 2 * g * b + g * g * cc), color=f"C{c}", ls="--",
                   label=f"|H_rej|², {lab}, loop gain {g:.3g}")
    ax.set_xlabel("temporal frequency (Hz)")
    ax.set_ylabel("open-loop PSD (units²/Hz; lowest band: power below 1/(N T))")
    constant = gm.meta.get("constant") is not None
    ax2.set_ylabel("|H_rej|² at the map's gain (power ratio)" if constant else "|H_rej(g_opt)|² (power ratio)")
    legend_below(fig)
    ax.set_title("(a) PSDs (solid) and rejection at the map's gain (dashed)" if constant
                 else "(a) PSDs (solid) and optimal rejection (dashed), cf. paper fig. 5a")
    ax.grid(True, which="both", alpha=0.3)
    return fig


def figure_cost_curves(gm, modes, labels):
    """(b) J(g) / J(g_opt) of the given modes with the optimum marked (paper fig. 5b).

    J is the cost the map minimised: paper eq. 2 in the map's model (objective ``frame``), or
    the within-frame residual (objective ``science``, :mod:`fastscc_ctrl.science`).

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
    plant = gm.plant
    fig = Figure(figsize=(7, 5))
    ax = fig.subplots()
    w = _weights(gm)
    spectra = gm.diagnostics.get("science_spectra")
    row = np.cumsum(gm.diagnostics["active"]) - 1  # flat mode -> row of the active modes
    for c, (k, lab) in enumerate(zip(modes, labels)):
        lk = _leak(gm, k)
        g_hi = gm.diagnostics["gain_max_by_leak"][lk]
        grid = np.geomspace(gm.diagnostics["gain_min"], g_hi, 300)
        g = _loop_gain(gm, k)
        at = np.r_[grid, max(g, grid[0])]
        if spectra is None:
            j = cost_curves(f, psd[:, [k]], at, rejection_coefficients(plant, f, lk), w)[0]
        else:
            j = integrator_cost_curves(spectra, at, lk)[row[k]]
        ax.loglog(grid, j[:-1] / j[-1], color=f"C{c}", label=f"{lab}: loop gain {g:.3g}")
        ax.plot(max(g, grid[0]), 1.0, "v", color=f"C{c}", ms=9)
    ax.set_xlabel("loop gain (optical gain x integrator gain), log scale")
    constant = gm.meta.get("constant")
    if constant is not None:  # the gain every mode was offered
        for c, k in enumerate(modes):
            ax.axvline(constant * _loop_gain_factor(gm, k), color=f"C{c}", ls=":", lw=1)
    ax.set_ylabel(("J(g) / J(the map's gain) (" if constant is not None else "J(g) / J(g_opt) (")
                  + ("paper eq. 2" if spectra is None else "within-frame residual") + ")")
    ax.set_title(f"(b) J(g), the map's gain marked, the constant {constant:g} dotted" if constant is not None
                 else "(b) gain optimisation curves, optimum marked")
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
        constant = gm.meta.get("constant")
        fig.colorbar(im, ax=ax, label="gain" if constant is not None else "optimal gain", shrink=0.8)
        ax.set_xlabel("k_x (λ/D)" if extent else "mode x index")
        ax.set_ylabel("k_y (λ/D)" if extent else "mode y index")
        ax.set_title(f"(c) constant gain {constant:g} where it helps (masked blank, switched-off 0)"
                     if constant is not None else "(c) optimal gain map (masked modes blank, switched-off 0)")
    else:
        ax.plot(np.arange(gains.size), shown.ravel(), ".", ms=3, label="optimal gain")
        low = np.ravel(gm.low_snr) & (gains.ravel() > 0)
        ax.plot(np.nonzero(low)[0], gains.ravel()[low], "rx", ms=4, label="optimum on lower bound (low SNR)")
        off = np.ravel(gm.switched_off)
        ax.plot(np.nonzero(off)[0], gains.ravel()[off], "k+", ms=5, label="switched off (gain 0)")
        up = np.ravel(gm.margin_bounded)
        ax.plot(np.nonzero(up)[0], gains.ravel()[up], "^", color="C3", ms=4, mfc="none",
                label="held by the margins' bound")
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
    floor = on & np.ravel(gm.low_snr)  # on the lower gain bound: huge margins, shown apart
    n_floor = int(floor.sum())
    on &= ~floor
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
    fig.suptitle("(d) margins of the optimised loops"
                 + (f" ({n_floor} modes at the lower gain bound not shown)" if n_floor else ""))
    return fig


def estimator_study(gm, modes):
    """Optimal gains of some modes from PSD estimates of different resolution, with their sd.

    Settings: Welch with 256-frame segments and longer (doubling, while the record holds at
    least three half-overlapping segments), and the whole-record sine multitaper with 1, 2, 3,
    5, 8 and 16 tapers (resolution (K + 1) / (2 (N + 1) T)).

    Parameters
    ----------
    gm : GainMap
        From :func:`~fastscc_ctrl.optimize.optimize_gains` (its diagnostics hold the series).
    modes : sequence of int
        Flat mode indices.

    Returns
    -------
    list of dict or None
        One dict per setting: ``method``, ``label``, ``resolution_hz``, ``gains`` and ``sd``
        (arrays over ``modes``); None when the series is not available (frequency-domain
        pseudo open loop).
    """
    series = gm.diagnostics.get("series")
    if series is None:
        return None
    modes = list(modes)
    parts = series if isinstance(series, tuple) else (series,)
    shape = np.shape(parts[0])
    sub = tuple(np.asarray(p).reshape(shape[0], -1)[:, modes] for p in parts)
    sub = sub if len(sub) == 2 else sub[0]
    plant = gm.plant
    n = shape[0]
    settings = [(L, None) for L in (256 * 2 ** i for i in range(12)) if 2 * L <= n]
    settings += [(None, k) for k in (1, 2, 3, 5, 8, 16)]
    out = []
    for nperseg, k in settings:  # a loop over a dozen estimator settings, vectorised over modes
        spec = Estimator(nperseg, k or DEFAULT_TAPERS, gm.diagnostics.get("combine", "sum")).estimate(sub, plant.ts)
        psd = spec.flat().astype(float)
        g, sd = np.empty(len(modes)), np.empty(len(modes))
        for i, m in enumerate(modes):  # two modes, each its own leak and bound
            lk = _leak(gm, m)
            coeffs = rejection_coefficients(plant, spec.f, lk)
            gi, _, _ = minimize_cost(spec.f, psd[:, [i]], coeffs, gm.diagnostics["gain_min"],
                                     gm.diagnostics["gain_max_by_leak"][lk], weights=spec.weights)
            g[i] = gi[0]
            sd[i] = gain_standard_error(spec.f, psd[:, [i]], coeffs, gi, spec.dof, spec.weights)[0]
        label = f"Welch {nperseg}" if nperseg else f"multitaper K={k}"
        out.append({"method": spec.method, "label": label, "resolution_hz": spec.resolution_hz,
                    "gains": g, "sd": sd, "n_tapers": k, "nperseg": nperseg})
    return out


def figure_bias_variance(study, labels, default_label):
    """(e) Optimal gain against the PSD's frequency resolution, with +- 1 standard error.

    Parameters
    ----------
    study : list of dict
        From :func:`estimator_study`.
    labels : sequence of str
        The modes' labels.
    default_label : str
        The setting the map was made with (marked).

    Returns
    -------
    matplotlib.figure.Figure
        The figure.
    """
    from matplotlib.ticker import NullFormatter

    fig = Figure(figsize=(12, 4.8), layout="constrained")
    axes = fig.subplots(1, len(labels))
    axes = np.atleast_1d(axes)
    for i, (ax, lab) in enumerate(zip(axes, labels)):
        for method, marker, color in (("welch", "s", "C0"), ("multitaper", "o", "C2")):
            rows = [r for r in study if r["method"] == method]
            if not rows:
                continue
            x = np.array([r["resolution_hz"] for r in rows])
            y = np.array([r["gains"][i] for r in rows])
            e = np.array([r["sd"][i] for r in rows])
            e = np.where(np.isfinite(e), e, 0.0)
            label = ("Welch, segments of " + ", ".join(str(r["nperseg"]) for r in rows) + " frames"
                     if method == "welch" else
                     "multitaper, K = " + ", ".join(str(r["n_tapers"]) for r in rows) + " tapers")
            ax.errorbar(x, y, yerr=e, fmt=marker + "-", color=color, ms=5, capsize=3, label=label)
        for r in study:
            if r["label"] == default_label:
                ax.plot(r["resolution_hz"], r["gains"][i], "*", color="k", ms=14, mfc="none",
                        label=f"this map ({default_label})")
        ax.set_xscale("log")
        res = [r["resolution_hz"] for r in study]
        ticks = [t for t in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20)
                 if min(res) / 1.5 <= t <= max(res) * 1.5]
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.xaxis.set_minor_formatter(NullFormatter())  # labelled ticks only: no overlap
        ax.set_xlabel("frequency resolution of the PSD (Hz), log scale")
        ax.set_ylabel("optimal loop gain (± 1 standard error)")
        ax.set_title(lab)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("(e) bias / variance of the PSD estimate: the optimal gain against resolution")
    return fig


def map_extent(kx, ky):
    """imshow's (x0, x1, y0, y1) for pixels centred on uniform k_x (columns) and k_y (rows).

    Parameters
    ----------
    kx, ky : ndarray (ny, nx)
        Spatial frequency of each mode of a map (lambda/D), e.g.
        :func:`fastscc_ctrl.demo.half_dark_hole`.

    Returns
    -------
    tuple of float
    """
    dx, dy = kx[0, 1] - kx[0, 0], ky[1, 0] - ky[0, 0]
    return tuple(float(v) for v in (kx[0, 0] - dx / 2, kx[0, -1] + dx / 2, ky[0, 0] - dy / 2, ky[-1, 0] + dy / 2))


def _psd_text(meta):
    if meta.get("psd_method", "welch") == "welch":
        return f"linear detrend, Welch, Hann, nperseg = {meta.get('nperseg')}, 50 % overlap"
    return (f"linear detrend, whole-record sine multitaper ({meta.get('n_tapers')} tapers), "
            "log-frequency bands")


def write_gains_report(gm, out_dir, force=False, command=None, extra_lines=None, frequencies=None):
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
    extra_lines : list of str, optional
        Markdown appended at the end (a study's tables, e.g. ``sims/gains_report.py``).
    frequencies : tuple of ndarray, optional
        (k_x, k_y) of each mode (lambda/D, the map's layout, uniform steps): the gain map's axes
        and the modes' names are then spatial frequencies, else array indices.
    """
    modes, labels = bright_faint(gm, frequencies)
    study = estimator_study(gm, modes)
    meta = gm.meta
    default = (f"Welch {meta['nperseg']}" if meta.get("psd_method") == "welch"
               else f"multitaper K={meta.get('n_tapers', DEFAULT_TAPERS)}")
    names = REPORT_FILES if study is not None else tuple(n for n in REPORT_FILES if n != "bias_variance.png")
    with staged_dir(out_dir, names, force) as tmp:
        save_figure(figure_psd_rejection(gm, modes, labels), tmp / "psd_rejection.png")
        save_figure(figure_cost_curves(gm, modes, labels), tmp / "cost_curves.png")
        save_figure(figure_gain_map(gm, extent=None if frequencies is None else map_extent(*frequencies)),
                    tmp / "gain_map.png")
        save_figure(figure_margin_histograms(gm), tmp / "margins_hist.png")
        if study is not None:
            save_figure(figure_bias_variance(study, labels, default), tmp / "bias_variance.png")
        on = np.ravel(gm.gains) > 0
        g = np.ravel(gm.gains)[on] if on.any() else np.zeros(1)
        lines = ["# Gain-map report", ""]
        if command:
            lines += ["Made by:", "", f"    {command}", ""]
        og = meta.get("optical_gain", 1.0)
        lines += [
            f"- loop: T_s = {meta['ts'] * 1e3:g} ms, tau = {meta['delay'] * 1e3:.4g} ms, "
            f"{meta['model']} model, {meta['controller']} controller"
            + (f", optical gain {og:g}" + (" (median of a per-mode map)" if gm.optical_gain is not None else "")
               if og != 1.0 or gm.optical_gain is not None else ""),
            f"- telemetry: {meta['n_frames']} frames, {np.size(gm.gains)} modes "
            f"(layout {tuple(np.shape(gm.gains))}), path: {meta['path']}"
            + (f"; {meta['n_filled']} dropout samples filled by interpolation" if meta.get("n_filled") else ""),
            f"- PSD: {_psd_text(meta)}; pairs combined: {meta['combine']}",
            (f"- constant gain {meta['constant']:g}, no search (its modal filter: each mode on or off); margins "
             f"reported, not required" if meta.get("constant") is not None else
             f"- loop-gain bounds: {meta.get('gain_min', 0):g} .. {meta['gain_max']:.4f} (gain margin >= "
             f"{meta['min_gain_margin']}, phase margin >= {meta['min_phase_margin']} deg, in both models)"),
            f"- modes: {int(on.sum())} controlled, {int(np.sum(gm.switched_off))} switched off ("
            + (f"the gain is not predicted to lower the residual, the record's static part included, by at least "
               f"{meta.get('min_improvement', 0):g} of the measured variance" if meta.get("constant") is not None else
               f"control would not lower the measured variance by at least {meta.get('min_improvement', 0):g} of it "
               f"and one standard error of that estimate")
            + f"), {int(np.sum(gm.masked))} masked or without signal; "
            f"{int(np.sum(gm.low_snr))} on the lower bound (low SNR), "
            f"{int(np.sum(gm.margin_bounded))} held by the margins' bound",
            f"- gains of the controlled modes: min {g.min():.4g}, median {np.median(g):.4g}, max {g.max():.4g}",
            "",
            "## (a) PSDs and optimal rejection", "", "![PSD and rejection](psd_rejection.png)", "",
            "## (b) J(g)", "", "![cost curves](cost_curves.png)", "",
            "## (c) Gain map", "", "![gain map](gain_map.png)", "",
            "## (d) Margins", "", "![margin histograms](margins_hist.png)", ""]
        if study is not None:
            lines += ["## (e) PSD estimator: bias and variance", "",
                      "The optimal gain of the two modes above from PSD estimates of coarser (right) "
                      "and finer (left) frequency resolution, with its standard error from each "
                      "estimate's degrees of freedom (delta method). A resolution coarser than a "
                      "mode's loop bandwidth biases its gain; finer resolution costs no variance in "
                      "the gain, because J integrates the PSD over frequency.", "",
                      "![bias and variance](bias_variance.png)", ""]
        lines += list(extra_lines or [])
        (tmp / "gains.md").write_text("\n".join(lines))
