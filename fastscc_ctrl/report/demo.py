"""The demo's report: a README that reads on its own, with its figures and the gain map.

Figures: the paper's figure 5 for the simulated telemetry (PSDs and optimal rejection, J(g),
gain map), the residual variance against separation for the constant gains and the
optimised map (cf. the contrast curves of the paper's figure 6) and as images, and the
empirical rejection with its delay fit (paper eq. 3).
"""

import numpy as np
from matplotlib.figure import Figure

from .gains import bright_faint, figure_cost_curves, figure_gain_map, figure_psd_rejection, map_extent
from .margins import margins_table
from .rejection import rejection_figure
from ._files import legend_below, save_figure, staged_dir

__all__ = ["write_demo_report", "DEMO_FILES", "summary"]

DEMO_FILES = ("README.md", "gain_map.fits", "psd_rejection.png", "cost_curves.png",
              "gain_map.png", "residual_vs_separation.png", "residual_maps.png", "rejection.png")


def summary(result, gain_map_path):
    """The demo's JSON summary (mean residual variances over the dark hole, delay fit).

    Parameters
    ----------
    result : DemoResult
        From :func:`fastscc_ctrl.demo.run_demo`.
    gain_map_path : str or Path
        Where the gain map was written (quoted in the summary).

    Returns
    -------
    dict
        The ``fastscc-ctrl demo --json`` object (``docs/formats.rst`` lists its keys).
    """
    fit = result.rejection["fit"]
    return {
        "residual_variance": {k: result.dark_hole_mean(v) for k, v in result.residual.items()},
        "residual_variance_within_frame": {k: result.dark_hole_mean(v)
                                            for k, v in result.residual_ms.items()},
        "open_loop_variance": result.dark_hole_mean(result.open_loop_variance),
        "units": "nm^2 per Fourier mode (cosine + sine), mean over the controlled dark hole",
        "delay_fit_s": None if fit is None else fit.delay_s, "delay_true_s": result.config.delay,
        "gain_scale_fit": None if fit is None else fit.gain_scale,
        "rejection_residual_db": None if fit is None else fit.residual_db,
        "rejection_error": result.rejection.get("error"),
        "gain_map": str(gain_map_path), "seed": result.seed,
        "n_modes": int(np.size(result.separation)), "n_controlled": int(result.controlled.sum()),
        "config": result.config.to_dict(),
    }


def _binned(s, v, edges):
    idx = np.digitize(s, edges) - 1
    return np.array([np.mean(v[idx == i]) if np.any(idx == i) else np.nan
                     for i in range(edges.size - 1)])


def _residual_curves(result):
    s, on = result.separation[result.controlled], result.controlled
    edges = np.arange(np.floor(s.min()), np.ceil(s.max()) + 1.0, 1.0)
    mid = 0.5 * (edges[:-1] + edges[1:])
    fig = Figure(figsize=(11, 5))
    ax = fig.subplots()
    ax.semilogy(mid, _binned(s, result.open_loop_variance[on], edges), "k:", label="open loop (no DM control)")
    styles = {"optimised": dict(color="C2", lw=2.2)}
    for k, (name, v) in enumerate(result.residual.items()):
        st = styles.get(name, dict(color=f"C{k}"))
        ax.semilogy(mid, _binned(s, v[on], edges), label=f"{_label(name)}, frame-averaged", **st)
        ax.semilogy(mid, _binned(s, result.residual_ms[name][on], edges), ls="--", alpha=0.8,
                    color=st["color"], label=f"{_label(name)}, within frames (science)")
    ax.set_xlabel("separation (λ/D)")
    ax.set_ylabel("residual variance per mode (nm²)")
    ax.set_title("Closed-loop residual against separation (1 λ/D bins)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))  # outside: hides no curve
    ax.grid(True, which="both", alpha=0.3)
    return fig


def _label(name):
    return "optimised gain map" if name == "optimised" else f"g = {name[1:]}"


def _residual_maps(result, extent):
    names = list(result.residual)
    fig = Figure(figsize=(4.2 * len(names), 5.2))
    axes = fig.subplots(1, len(names))
    vals = [np.where(result.controlled, result.residual[n], np.nan) for n in names]
    lo = np.nanmin([np.nanmin(v) for v in vals])
    hi = np.nanmax([np.nanmax(v) for v in vals])
    from matplotlib.colors import LogNorm

    for ax, n, v in zip(np.atleast_1d(axes), names, vals):
        im = ax.imshow(v, origin="lower", norm=LogNorm(lo, hi), cmap="magma", extent=extent,
                       interpolation="nearest")
        ax.set_title(f"{_label(n)}\nmean {result.dark_hole_mean(result.residual[n]):.3g} nm²")
        ax.set_xlabel("k_x (λ/D)")
        ax.set_ylabel("k_y (λ/D)")
    fig.colorbar(im, ax=list(np.atleast_1d(axes)), label="frame-averaged residual variance (nm²)",
                 shrink=0.8)
    return fig


def write_demo_report(result, out_dir, force=False, command=None):
    """Write the demo report (``DEMO_FILES``) into ``out_dir``, all files or none.

    Parameters
    ----------
    result : DemoResult
        From :func:`fastscc_ctrl.demo.run_demo`.
    out_dir : str or Path
        Report folder (created if missing).
    force : bool
        Replace existing report files.
    command : str, optional
        The command that made the report, quoted in it.

    Returns
    -------
    dict
        The JSON summary (:func:`summary`), with the gain map's final path.
    """
    gm, cfg, rej = result.gain_map, result.config, result.rejection
    with staged_dir(out_dir, DEMO_FILES, force) as tmp:
        gm.write(tmp / "gain_map.fits")
        from ..demo import half_dark_hole

        freqs = half_dark_hole(cfg.n_actuators)
        modes, labels = bright_faint(gm, freqs)  # named by spatial frequency
        fig = figure_psd_rejection(gm, modes, labels)
        fig.axes[0].set_ylabel("open-loop PSD (nm²/Hz)")
        fig.axes[1].set_ylabel("|H_rej(g_opt)|² (power ratio)")
        legend_below(fig)
        save_figure(fig, tmp / "psd_rejection.png")
        fig = figure_cost_curves(gm, modes, labels)
        legend_below(fig)
        save_figure(fig, tmp / "cost_curves.png")
        save_figure(figure_gain_map(gm, extent=map_extent(*freqs)), tmp / "gain_map.png")
        save_figure(_residual_curves(result), tmp / "residual_vs_separation.png")
        save_figure(_residual_maps(result, map_extent(*freqs)), tmp / "residual_maps.png")
        if rej["f"] is not None:
            fig = rejection_figure(rej["f"], rej["ratio"], rej["fit"], cfg.ts, rej["gain"], 1.0,
                                   cfg.delay)
        else:  # the loop diverged: say so where the figure would be
            fig = Figure(figsize=(8, 2))
            fig.text(0.5, 0.5, f"no empirical rejection: {rej['error']}", ha="center",
                     va="center", fontsize=10)
        save_figure(fig, tmp / "rejection.png")
        info = summary(result, "gain_map.fits")
        (tmp / "README.md").write_text(_text(result, info, command))
    return summary(result, out_dir.joinpath("gain_map.fits") if hasattr(out_dir, "joinpath")
                   else f"{out_dir}/gain_map.fits")


def _text(result, info, command):
    cfg, gm = result.config, result.gain_map
    rv, rms, fit = info["residual_variance"], info["residual_variance_within_frame"], result.rejection["fit"]
    on = result.controlled
    g_on = gm.gains[on]
    rows = "\n".join(
        f"| {_label(k)} | {rv[k]:.3f} | {rms[k]:.3f} | {rv[k] / rv['optimised']:.2f} |" for k in rv)
    best_const = min(v for k, v in rv.items() if k != "optimised")
    lines = [
        "# FAST DM control demo: optimised modal gains against constant gains",
        "",
        "What was run (Gerard et al. 2018, section 3.2; `fastscc_ctrl.demo`):",
        "",
        f"- loop: T_s = {cfg.ts * 1e3:g} ms ({1 / cfg.ts:g} Hz), delay tau = {cfg.delay * 1e3:g} ms, "
        f"integrator; gain optimisation with the {cfg.model} model",
        f"- modes: the half dark hole of a {cfg.n_actuators} x {cfg.n_actuators} DM, "
        f"{np.size(result.separation)} Fourier modes (each a cosine and a sine), "
        f"{int(on.sum())} controlled beyond the effective IWA of {cfg.iwa_lod:g} λ/D",
        f"- turbulence: frozen flow, {cfg.wind_speed:g} m/s, telescope diameter {cfg.diameter:g} m "
        f"(knee v s / D, f^-17/3 above), rms ~ 1/s, {cfg.wfe_nm:g} nm rms over the dark hole",
        f"- measurement noise: white, per-frame SNR = {cfg.snr_at_1:g} s^-{cfg.snr_index:g} "
        f"(from {result.snr[on].max():.1f} at the IWA to {result.snr[on].min():.2f} in the corners)",
        f"- {cfg.n_open} open-loop frames -> PSDs ({_psd_words(gm.meta)}) -> gain map "
        f"(paper eq. 2, gain margin >= 2, phase margin >= 30 deg: g <= {gm.meta['gain_max']:.3f}), "
        "written as `gain_map.fits`",
        f"- closed loops of {cfg.n_closed} frames each with constant gains and the map, all on the "
        "same new turbulence and noise realisation; modal simulator with exact frame averaging "
        f"({cfg.n_sub} turbulence samples per frame)",
        f"- seed {result.seed}",
        "",
    ]
    if command:
        lines += ["Made by:", "", f"    {command}", ""]
    lines += [
        "## Result",
        "",
        "Mean residual variance per mode over the controlled dark hole (nm², cosine + sine); "
        "the open-loop variance is "
        f"{info['open_loop_variance']:.3f} nm².",
        "",
        "| controller | frame-averaged (what the SCC sees) | within frames (science image) | ratio to optimised |",
        "|---|---|---|---|",
        rows,
        "",
        f"The optimised map {'beats' if rv['optimised'] < best_const else 'does NOT beat'} both constant "
        f"gains over the dark hole, by a factor {best_const / rv['optimised']:.2f} over the better "
        "one, as in the paper: a high gain helps close to the star where the speckles are measured "
        "with a high SNR and amplifies noise further out, a low gain the reverse.",
        "",
        f"Optimised gains: {g_on.min():.3f} to {g_on.max():.3f} (median {np.median(g_on):.3f}); "
        f"{int(np.sum(gm.low_snr))} modes at the lower bound (low SNR).",
        "",
        "![residual against separation](residual_vs_separation.png)",
        "",
        "![residual maps](residual_maps.png)",
        "",
        "## Margins of the constant gains",
        "",
        margins_table(result.margin_records),
        "",
        "## Gain optimisation (cf. paper figure 5)",
        "",
        "![PSDs and optimal rejection](psd_rejection.png)",
        "",
        "![J(g)](cost_curves.png)",
        "",
        "![gain map](gain_map.png)",
        "",
        "## Empirical rejection and delay fit (paper eq. 3)",
        "",
        f"|H_rej|² = PSD_CL / PSD_OL of the g = {result.rejection['gain']:g} loop, median over the "
        f"{int(on.sum()) * 2} controlled coefficients; least-squares fit of the delay and a gain "
        + (f"scale on the log (discrete model): tau = {fit.delay_s * 1e3:.4f} ms (true "
         f"{cfg.delay * 1e3:g} ms, {100 * (fit.delay_s / cfg.delay - 1):+.2f} %), gain scale "
         f"{fit.gain_scale:.4f}, residual {fit.residual_db:.3f} dB rms on the median curve."
         if fit is not None else f"scale on the log (discrete model): no fit, "
         f"{result.rejection['error']}."),
        "",
        "![rejection](rejection.png)",
        "",
    ]
    return "\n".join(lines)


def _psd_words(meta):
    """The map's PSD estimator in words, from its own header keys (PSDMETH, NTAPERS, NPERSEG)."""
    if meta.get("psd_method") == "multitaper":
        return f"whole-record sine multitaper, {meta.get('n_tapers')} tapers, the package's default"
    return f"detrend, Welch/Hann {meta.get('nperseg')}-frame segments"
