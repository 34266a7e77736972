"""Synthesis report: per-mode cost against the optimal integrators, loop shapes, fitted models.

Figures: (a) the predicted cost of each mode's written controller (LQG, Youla or integrator,
``synthesize --method``) and of its optimal leaky integrator relative to its optimal
integrator (same modulus margin); (b) |H_rej|^2 and |H_n|^2 of a bright and a faint mode,
written against integrator, over the measured PSD (Gerard et al. 2018, figure 5a
presentation); (c) the fitted AR(n) + noise model's PSD beside the measured one for a
bright, a middle and a faint mode. Tables: the summed costs, the limit of any causal
controller on the fitted models against what the written controllers leave, and the modes.
"""

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..controllers import Integrator
from ..loop import LoopModel
from ._files import save_figure, staged_dir

__all__ = ["write_synthesis_report", "REPORT_FILES", "figure_cost_ratio", "figure_loop_shapes",
           "figure_model_psd",
           "figure_synthesis_gains", "figure_objectives", "figure_tail_sensitivity",
           "figure_adaptive"]

REPORT_FILES = ("synthesis.md", "cost_ratio.png", "loop_shapes.png", "model_psd.png")

_LABEL = {"frame": "frame-averaged residual (paper eq. 2)",
          "science": "within-frame (science) residual"}


def figure_cost_ratio(result):
    """(a) Per-mode cost ratios to the optimal integrator.

    Parameters
    ----------
    result : fastscc_ctrl.synthesis.SynthesisResult

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(8, 4.5))
    ax = fig.subplots()
    with np.errstate(divide="ignore", invalid="ignore"):
        r_syn = result.predicted_cost / result.integrator_cost
        r_leak = result.leaky_cost / result.integrator_cost
    k = np.arange(result.n_modes)
    ax.plot(k, r_leak, "s", ms=4, mfc="none", color="tab:orange", label="optimal leaky integrator")
    ax.plot(k, r_syn, "o", ms=4, color="tab:blue", label="written controller")
    ax.axhline(1.0, color="0.4", lw=1, ls="--", label="optimal integrator")
    ax.set_xlabel("mode index")
    ax.set_ylabel("predicted cost / optimal integrator's")
    ax.set_title(f"{_LABEL[result.spec.objective]}, modulus margin >= {result.spec.min_modulus_margin}")
    ax.legend(loc="lower right", fontsize=9)
    ax.grid(alpha=0.3)
    return fig


def _bright_faint(result):
    """The controlled modes of largest and smallest integrator gain (SNR proxy)."""
    on = np.nonzero(result.integrator_gain > 0)[0]
    g = result.integrator_gain[on]
    return int(on[np.argmax(g)]), int(on[np.argmin(g)])


def figure_loop_shapes(result, spectra, separation=None):
    """(b) |H_rej|^2, |H_n|^2 of a bright and a faint mode, synthesised against integrator.

    Parameters
    ----------
    result : fastscc_ctrl.synthesis.SynthesisResult
    spectra : fastscc_ctrl.science.ScienceSpectra
        The spectra it was synthesised from (its PSD is drawn, normalised).
    separation : ndarray, optional
        Each mode's separation (lambda/D): the titles name the modes by it, else by index.

    Returns
    -------
    matplotlib.figure.Figure
    """
    f = np.geomspace(spectra.f[0], 0.5 / result.ts, 600)
    fig = Figure(figsize=(11, 4.5))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, k, name in zip(axes, _bright_faint(result), ("bright", "faint")):
        for ctrl, lab, ls in ((result.controller[k], "written", "-"),
                              (Integrator(result.integrator_gain[k]), "integrator", "--")):
            loop = LoopModel(result.plant, ctrl)
            ax.loglog(f, np.abs(loop.h_rej(f)) ** 2, ls, color="tab:blue", label=f"|H_rej|^2 {lab}")
            ax.loglog(f, np.abs(loop.h_n(f)) ** 2, ls, color="tab:red", label=f"|H_n|^2 {lab}")
        s = spectra.s_y[k]
        ax.loglog(spectra.f, s / s.max(), color="0.6", lw=1, label="measured PSD / max")
        ax.axhline(1 / result.spec.min_modulus_margin ** 2, color="k", lw=0.8, ls=":",
                   label="1 / m_min^2")
        ax.set_xlabel("frequency (Hz)")
        where = f"mode {k}" if separation is None else f"mode at |k| = {separation[k]:.1f} λ/D"
        ax.set_title(f"{name} {where} (integrator gain {result.integrator_gain[k]:.3g})")
        ax.set_ylim(1e-4, 10)
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("squared modulus")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=9, bbox_to_anchor=(0.5, -0.12))
    return fig


def figure_model_psd(result, spectra):
    """(c) The fitted model's PSD beside the measured PSD, three modes.

    Parameters
    ----------
    result : fastscc_ctrl.synthesis.SynthesisResult
        With ``fit`` (``--method lqg`` or ``auto``); without one only the measured PSDs.
    spectra : fastscc_ctrl.science.ScienceSpectra

    Returns
    -------
    matplotlib.figure.Figure
    """
    on = np.nonzero(np.sum(spectra.s_y, axis=-1) > 0)[0]
    by_gain = on[np.argsort(result.integrator_gain[on])]
    picks = [int(by_gain[-1]), int(by_gain[by_gain.size // 2]), int(by_gain[0])]
    fig = Figure(figsize=(12, 4))
    axes = fig.subplots(1, 3)
    f = spectra.f[spectra.f > 0]
    for ax, k, name in zip(axes, picks, ("bright", "middle", "faint")):
        ax.loglog(spectra.f, spectra.s_y[k], color="0.6", lw=1, label="measured PSD")
        title = f"{name} mode {k}"
        if result.fit is not None:
            row = int(np.searchsorted(result.fit_modes, k))  # modes with signal are the fitted ones
            ax.loglog(f, result.fit.model.psd(f, result.ts)[row], color="tab:blue",
                      label=f"fitted AR({int(result.fit.order[row])}) + noise")
            title += f": {result.method[k]}, Bartlett p = {result.bartlett_p[k]:.2g}"
        ax.set_xlabel("frequency (Hz)")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="lower left")
    axes[0].set_ylabel("PSD (units$^2$/Hz)")
    fig.tight_layout()
    return fig


def _limit_lines(result):
    """What the written controllers leave against the limit on the fitted models."""
    counts = ", ".join(f"{k} {int(np.sum(result.method == k))}" for k in ("lqg", "youla", "integrator", "off")
                       if result.method is not None and np.any(result.method == k))
    if result.limit is None:
        return [f"Controllers: {counts}." if counts else "", ""]
    tot_l, tot_m = float(np.sum(result.limit)), float(np.sum(result.model_cost))
    se = float(np.sqrt(np.sum(result.model_cost_se ** 2)))
    on = result.limit > 0
    ratio = result.model_cost[on] / result.limit[on]
    det = result.determined
    return ["## Against the limit of any causal controller", "",
            f"Controllers: {counts}. On each mode's fitted AR(n) + noise model "
            f"(`fastscc_ctrl.identify`, orders {np.bincount(result.fit.order, minlength=3)[1:].tolist()} "
            "of AR(1), AR(2)) the written controllers leave a summed frame residual of "
            f"{tot_m:.5g} +- {se:.2g} against the limit {tot_l:.5g} ({tot_m / tot_l:.3f} x; per mode "
            f"median {np.median(ratio):.3f}, worst {np.max(ratio):.3f}): what is left on the table, "
            "as far as the models hold (Bartlett's test p-value per mode in the table). Over the "
            f"{int(det.sum())} modes whose prediction its model determines (standard error below it): "
            f"{float(np.sum(result.model_cost[det])):.5g} against {float(np.sum(result.limit[det])):.5g}.", ""]


def _table(result, max_rows=64):
    model = result.limit is not None
    head = ("| mode | method | integrator g | integrator cost | leaky (g, l) | leaky cost | written cost "
            "| ratio | modulus margin |" + (" limit | model cost | Bartlett p |" if model else "")
            + "\n|" + "---|" * (9 + 3 * model) + "\n")
    rows = []
    n = result.n_modes
    method = result.method if result.method is not None else np.where(result.fallback, "integrator", "youla")
    for i in range(min(n, max_rows)):
        ratio = result.predicted_cost[i] / result.integrator_cost[i] if result.integrator_cost[i] else 1.0
        rows.append(f"| {i} | {method[i]} | {result.integrator_gain[i]:.4g} | {result.integrator_cost[i]:.4g} "
                    f"| {result.leaky_gain[i]:.3g}, {result.leaky_leak[i]:.2f} | {result.leaky_cost[i]:.4g} "
                    f"| {result.predicted_cost[i]:.4g} | {ratio:.3f} | {result.modulus_margin[i]:.3f} |"
                    + (f" {result.limit[i]:.4g} | {result.model_cost[i]:.4g} +- {result.model_cost_se[i]:.2g} "
                       f"| {result.bartlett_p[i]:.2g} |" if model else ""))
    more = f"\n({n - max_rows} more modes in the output file.)\n" if n > max_rows else "\n"
    return head + "\n".join(rows) + more


def write_synthesis_report(result, spectra, out_dir, force=False, command=None):
    """Write ``synthesis.md`` and its figures into ``out_dir`` (all or nothing).

    Parameters
    ----------
    result : fastscc_ctrl.synthesis.SynthesisResult
    spectra : fastscc_ctrl.science.ScienceSpectra
        The spectra of the synthesis.
    out_dir : str or Path
        Report folder.
    force : bool
        Replace existing report files.
    command : str, optional
        The command line that made the report (quoted as its provenance).

    Returns
    -------
    pathlib.Path
        The Markdown file.
    """
    with staged_dir(out_dir, REPORT_FILES, force) as tmp:
        save_figure(figure_cost_ratio(result), tmp / "cost_ratio.png")
        save_figure(figure_loop_shapes(result, spectra), tmp / "loop_shapes.png")
        save_figure(figure_model_psd(result, spectra), tmp / "model_psd.png")
        tot_s, tot_i, tot_l = (float(np.sum(v)) for v in
                               (result.predicted_cost, result.integrator_cost, result.leaky_cost))
        lines = [
            "# Synthesised controllers", "",
            (f"Made by `{command}`." if command else ""), "",
            f"Frame period {1e3 * result.ts:g} ms, delay {1e3 * result.delay:g} ms; LQG: the "
            "Kalman controller of each mode's fitted model; Youla: "
            f"Q = Q_0 + FIR of {result.spec.order} taps (Q_0: the optimal integrator); "
            f"objective: {_LABEL[result.spec.objective]}; every loop has modulus margin >= "
            f"{result.spec.min_modulus_margin} (checked on the written b, a)"
            + (f", |H_n| <= {result.spec.max_noise_gain}" if result.spec.max_noise_gain else "") + ".",
            "",
            f"Summed predicted cost on the measured PSD: written controllers {tot_s:.5g}, optimal "
            f"integrators {tot_i:.5g} ({100 * (1 - tot_s / tot_i):.1f} % lower), optimal leaky "
            f"integrators {tot_l:.5g}. {int(result.fallback.sum())} of {result.n_modes} modes keep "
            "their integrator.", "", *_limit_lines(result),
            "![cost ratio](cost_ratio.png)", "", "![loop shapes](loop_shapes.png)", "",
            "![fitted model PSD](model_psd.png)", "", _table(result)]
        (tmp / "synthesis.md").write_text("\n".join(lines) + "\n")
    return Path(out_dir) / "synthesis.md"


def _ratio_panel(ax, sep, num, den, key_pred, key_sim, color, label):
    """Predicted (filled) and simulated (open) per-mode ratios against separation."""
    order = np.argsort(sep)
    ax.plot(sep[order], (num[key_pred] / den[key_pred])[order], ".", ms=4, color=color,
            label=f"{label}, predicted")
    ax.plot(sep[order], (num[key_sim] / den[key_sim])[order], "o", ms=4, mfc="none", mew=0.6,
            color=color, alpha=0.6, label=f"{label}, simulated")


def figure_synthesis_gains(separation, rows):
    """Per-mode residual of the synthesised controllers over their integrators', both objectives.

    Parameters
    ----------
    separation : ndarray (n,)
        Separation of each mode (lambda/D).
    rows : dict
        Per controller set (names as in ``sims/synthesis_report.py``) the per-mode arrays
        ``pred_frame``, ``sim_frame``, ``pred_ms``, ``sim_ms``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(11, 4.5))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, obj, kind, title in ((axes[0], "frame", "frame", "frame objective: frame-averaged residual"),
                                 (axes[1], "science", "ms", "science objective: within-frame residual")):
        _ratio_panel(ax, separation, rows[f"synthesised ({obj})"], rows[f"integrator, m >= 0.5 ({obj})"],
                     f"pred_{kind}", f"sim_{kind}", "tab:blue", "synthesised / integrator")
        ax.axhline(1.0, color="0.4", lw=1, ls="--")
        ax.set_xlabel("separation (lambda/D)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("residual (and speckle contrast) ratio")
    handles, labels = axes[0].get_legend_handles_labels()  # below the panels: nothing hidden
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=9)
    fig.subplots_adjust(bottom=0.22)
    return fig


def figure_objectives(separation, rows):
    """Integrator maps: science-objective over frame-objective residuals, per mode.

    Parameters
    ----------
    separation : ndarray (n,)
        Separation of each mode (lambda/D).
    rows : dict
        As in :func:`figure_synthesis_gains`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(8, 4.5))
    ax = fig.subplots()
    sci, frame = rows["integrator map (science)"], rows["integrator map (frame)"]
    _ratio_panel(ax, separation, sci, frame, "pred_ms", "sim_ms", "tab:green", "within-frame")
    _ratio_panel(ax, separation, sci, frame, "pred_frame", "sim_frame", "tab:red", "frame-averaged")
    ax.axhline(1.0, color="0.4", lw=1, ls="--")
    ax.set_xlabel("separation (lambda/D)")
    ax.set_ylabel("science-objective map / eq.-2 map")
    ax.set_title("integrator gain maps: residual ratio per mode", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2, loc="upper right")
    return fig


def figure_tail_sensitivity(separation, ratios):
    """Within-frame residual predicted from telemetry over the exact value, per tail model.

    Parameters
    ----------
    separation : ndarray (n,)
        Separation of each mode (lambda/D).
    ratios : dict of str -> ndarray (n,)
        Label of the PSD model above f_n -> per-mode ratio.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(8, 4.5))
    ax = fig.subplots()
    order = np.argsort(separation)
    for (label, r), mk in zip(ratios.items(), "os^vd"):
        ax.plot(separation[order], np.asarray(r)[order], mk, ms=3, mfc="none", mew=0.7, label=label)
    ax.axhline(1.0, color="0.4", lw=1, ls="--")
    ax.set_xlabel("separation (lambda/D)")
    ax.set_ylabel("predicted from telemetry / exact")
    ax.set_title("within-frame residual: sensitivity to the PSD model above f_n", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def figure_adaptive(history, targets, starts, labels, residual, predicted, separation,
                    residual_ctrl=None):
    """Adaptive gains: example gains against their targets, and the residual per block.

    Parameters
    ----------
    history : ndarray (U + 1, n)
        Gains before the first update and after each of the U updates.
    targets : list of ndarray (n,)
        Open-loop optimum of each regime.
    starts : list of int
        First block of each regime.
    labels : list of str
        Name of each regime.
    residual : sequence of float (U,)
        Dark-hole mean residual simulated in each block.
    predicted : list of tuples
        Per regime, the predicted dark-hole residual of the target map, of the initial map
        and (with ``residual_ctrl``) of the synthesised optimum.
    separation : ndarray (n,)
        Separation of each mode (lambda/D), for the legend.
    residual_ctrl : sequence of float (U,), optional
        The same per block for adaptive synthesised controllers.

    Returns
    -------
    matplotlib.figure.Figure
    """
    n_blocks = len(residual)
    bounds = list(starts) + [n_blocks]
    fig = Figure(figsize=(12, 4.8))
    ax, ax2 = fig.subplots(1, 2)
    t0 = np.asarray(targets[0])
    picks = [int(np.argmin(np.abs(t0 - q))) for q in np.quantile(t0[t0 > 0.01], [0.95, 0.6, 0.3, 0.05])]
    for c, k in enumerate(picks):
        color = f"C{c}"
        ax.plot(np.arange(n_blocks + 1), history[:, k], "o-", ms=3, color=color,
                label=f"{separation[k]:.1f} lambda/D")
        for r, tgt in enumerate(targets):
            ax.hlines(tgt[k], bounds[r], bounds[r + 1], colors=color, linestyles="--", lw=1)
    for b in starts[1:]:
        ax.axvline(b, color="0.5", lw=0.8)
        ax2.axvline(b, color="0.5", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("update (blocks of telemetry)")
    ax.set_ylabel("gain (dashed: open-loop optimum of the regime)")
    ax.legend(fontsize=8, loc="lower left", title="pairs at", title_fontsize=8)
    ax.grid(alpha=0.3, which="both")
    ax2.plot(np.arange(n_blocks) + 0.5, residual, "ko", ms=4, label="adaptive gains, simulated")
    if residual_ctrl is not None:
        ax2.plot(np.arange(n_blocks) + 0.5, residual_ctrl, "s", ms=4, mfc="none", color="tab:blue",
                 label="adaptive controllers, simulated")
    for r in range(len(targets)):
        ax2.hlines(predicted[r][0], bounds[r], bounds[r + 1], colors="tab:green",
                   label="optimal map, predicted" if r == 0 else None)
        ax2.hlines(predicted[r][1], bounds[r], bounds[r + 1], colors="tab:red", linestyles=":",
                   label="g = 0.2 map, predicted" if r == 0 else None)
        if residual_ctrl is not None:
            ax2.hlines(predicted[r][2], bounds[r], bounds[r + 1], colors="tab:blue", linestyles="--",
                       label="synthesised optimum, predicted" if r == 0 else None)
        ax2.text(0.5 * (bounds[r] + bounds[r + 1]), 1.0, labels[r], ha="center", va="bottom",
                 fontsize=8, transform=ax2.get_xaxis_transform())
    ax2.set_xlabel("block")
    ax2.set_ylabel("dark-hole mean residual per pair (nm^2)")
    ax2.legend(fontsize=8, loc="upper left")
    ax2.grid(alpha=0.3)
    return fig
