"""Closed-loop SCC report (the paper's figures 5 and 6): Markdown, figures and the verdict table.

Written through :func:`fastscc_ctrl.report._files.staged_dir` by ``fastscc-ctrl simulate
--out DIR``: all files or none.
"""

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from ..studies.closed_loop import REJECTION_NPERSEG
from ._files import legend_below, save_figure

__all__ = ["REPORT_FILES", "BEYOND_FILE", "report_files", "write_closed_loop_figures", "closed_loop_markdown"]

REPORT_FILES = ("README.md", "contrast_vs_time.png", "contrast_curves.png", "images.png", "gains.png",
                "rejection.png", "atmosphere.png")

_LABELS = {"open_loop": "open loop (g = 0)", "optimised": "optimised map", "optimised_discrete":
           "optimised map (discrete model)", "optimised_hybrid": "optimised map (hybrid model)",
           "gain_map": "controller file (gain_map)", "optimised_floor": "optimised map, gain floor",
           "optimised_closed_loop": "map from closed-loop telemetry", "synthesised": "synthesised controllers",
           "synthesised_closed_loop": "synthesised from closed-loop telemetry", "lqg": "LQG controllers",
           "lqg_closed_loop": "LQG from closed-loop telemetry",
           "optimised_noise_law": "map with the photon-noise law", "adaptive": "adaptive gains"}
_COLORS = {"open_loop": "0.35", "optimised": "C2", "optimised_discrete": "C4", "optimised_hybrid": "C4",
           "gain_map": "C5", "optimised_floor": "C8", "optimised_closed_loop": "C9", "synthesised": "navy",
           "synthesised_closed_loop": "goldenrod", "lqg": "saddlebrown", "lqg_closed_loop": "darkviolet",
           "optimised_noise_law": "teal", "adaptive": "darkorange"}  # outside the constant gains' cycle (_color)
_SUFFIXES = ("_science", "_frame")

#: The figure comparing controllers and objectives, written when the run has them.
BEYOND_FILE = "beyond_integrator.png"


def report_files(config):
    """Files of the report for a configuration: :data:`REPORT_FILES`, and :data:`BEYOND_FILE`
    with synthesised controllers or a second objective.

    Parameters
    ----------
    config : SimulationConfig

    Returns
    -------
    tuple of str
    """
    return REPORT_FILES + ((BEYOND_FILE,) if _comparisons(config) else ())


def _base(name):
    """Run name without its objective suffix, and the suffix's objective (or None)."""
    for sfx in _SUFFIXES:
        if name.endswith(sfx):
            return name[: -len(sfx)], sfx[1:]
    return name, None


def _label(name):
    base, obj = _base(name)
    text = _LABELS.get(base, f"g = {base[1:]}" if base.startswith("g") else base)
    return f"{text}, {obj} objective" if obj else text


def _color(name, i):
    return _COLORS.get(_base(name)[0], f"C{[0, 1, 3, 6, 7, 8, 9][i % 7]}")


def _style(name):
    return "-." if _base(name)[1] else "-"


def _comparisons(config):
    """(label, reference run, run) pairs: each synthesis against the integrator map made from the
    same telemetry for the same objective, and each second-objective run against its first."""
    names = set(config.run_names)
    out = []
    for obj in config.objectives:
        sfx = config.suffix(obj)
        for src, tag in (("", "open-loop telemetry"), ("_closed_loop", "closed-loop record")):
            ref, new = f"optimised{src}{sfx}", f"synthesised{src}{sfx}"
            if ref in names and new in names:
                out.append((f"synthesised / integrator map ({tag}, {obj})", ref, new))
    for src, tag in (("", "open-loop telemetry"), ("_closed_loop", "closed-loop record")):
        ref, new = f"optimised{src}{config.suffix('frame')}", f"lqg{src}"
        if ref in names and new in names:
            out.append((f"LQG / integrator map ({tag}, frame)", ref, new))
    for obj in config.objectives[1:]:
        for base in ("optimised", "synthesised", "optimised_closed_loop", "synthesised_closed_loop"):
            if f"{base}_{obj}" in names and base in names:
                out.append((f"{obj} / {config.gain_objective} objective ({_label(base)})", base, f"{base}_{obj}"))
    return out


def _beyond_figure(data, config):
    fig = Figure(figsize=(8, 5), layout="constrained")
    ax = fig.subplots()
    for i, (label, ref, new) in enumerate(_comparisons(config)):
        r, c_new = data["curves"][new]
        _, c_ref = data["curves"][ref]
        ax.plot(r, c_new / c_ref, color=f"C{i}", ls="-" if label.startswith(("synth", "LQG")) else "--", marker=".",
                label=label)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axvline(config.scc.dark_hole_size, color="0.6", lw=0.8, ls=":", label="dark-hole half-width")
    ax.set_xlabel("separation (λ/D)")
    ax.set_ylabel("ratio of 5σ contrasts (1 λ/D annuli)")
    ax.set_title(f"controllers and objectives compared after {config.closed_loop_frames * config.ts:g} s "
                 "(< 1: the second is better)")
    ax.grid(True, alpha=0.3)
    legend_below(fig)
    return fig


def _time_figure(summary, data):
    fig = Figure(figsize=(7.5, 4.8), layout="constrained")
    ax = fig.subplots()
    t = data["times"]
    for i, name in enumerate(data["contrast_t"]):
        col = _color(name, i)
        ax.loglog(t, data["contrast_t"][name], color=col, lw=2 if name == "optimised" else 1.4,
                  ls=_style(name), label=_label(name))
        if name != "open_loop":
            ax.loglog(t, data["limit_t"][name], color=col, ls="--", lw=1)
    ax.loglog(t, data["limit_t"]["open_loop"], color="hotpink", ls="--", lw=1.6,
              label="algorithmic photon-noise limit (open loop, G18)")
    ax.plot([], [], color="k", ls="--", lw=1, label="photon-noise limit of each loop")
    ax.set_xlabel("exposure time (s)")
    ax.set_ylabel("5σ contrast over the full dark hole")
    ax.set_title("5σ contrast of the growing exposure (paper fig. 6, upper left)")
    ax.grid(True, which="both", alpha=0.3)
    legend_below(fig)
    return fig


def _curves_figure(summary, data, config):
    """Contrast curves of every loop; beyond 7 loops in two panels (the open loop and the constant
    gains; the package's controllers), each with the open loop for reference. Photon-noise limits
    are drawn for the open loop (pink) and the map (its colour), dashed, as the legend says."""
    names = list(data["curves"])
    constant = [n for n in names if n in ["open_loop"] + [f"g{g:g}" for g in config.gains]]
    groups = ([names] if len(names) <= 7 else
              [constant, ["open_loop"] + [n for n in names if n not in constant]])
    titles = ([None] if len(groups) == 1 else ["open loop and constant gains", "the package's controllers"])
    fig = Figure(figsize=(7.5 * len(groups), 4.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(groups), sharey=True))
    rf, cf = data["floor_curve"]
    for ax, group, title in zip(axes, groups, titles):
        for name in group:
            r, c = data["curves"][name]
            col = _color(name, names.index(name))
            ax.semilogy(r, c, color=col, lw=2 if name == "optimised" else 1.4, ls=_style(name), label=_label(name))
            if name in ("open_loop", "optimised"):
                rl, cl = data["limit_curves"][name]
                ax.semilogy(rl, cl, color="hotpink" if name == "open_loop" else col, ls="--", lw=1,
                            label=f"photon-noise limit, {_label(name)}")
        ax.semilogy(rf, cf, color="k", ls=":", lw=1.5, label="pinhole PSF alone (no aberration)")
        ax.axvline(config.scc.dark_hole_size, color="0.6", lw=0.8)
        ax.set_xlabel("separation (λ/D)")
        ax.grid(True, which="both", alpha=0.3)
        if title:
            ax.set_title(title, fontsize=10)
    axes[0].set_ylabel("5σ contrast (1 λ/D annuli)")
    fig.suptitle(f"contrast curves after {config.closed_loop_frames * config.ts:g} s (paper fig. 6, upper right)")
    legend_below(fig)
    return fig


def _images_figure(data, config):
    """The 2 s image of every loop of the run (open loop first), rows of at most four."""
    sys_ = data["system"]
    u = sys_.optics.u_det
    c = config.scc
    ext = [u[0], u[-1], u[0], u[-1]]
    names = sorted(data["images"], key=lambda n: n != "open_loop")  # the open loop first, then the run's order
    cols = min(4, len(names))
    rows = -(-len(names) // cols)
    fig = Figure(figsize=(3.4 * cols + 1, 3.4 * rows + 0.3), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    norm = LogNorm(1e-7, 1e-3)
    for ax, name in zip(axes, names):
        im = ax.imshow(np.clip(data["images"][name] / sys_.psf_peak, 1e-12, None), origin="lower", extent=ext,
                       norm=norm, cmap="inferno")
        s = c.dark_hole_size
        ax.add_patch(Rectangle((-s, -s), 2 * s, 2 * s, fill=False, ec="cyan", lw=0.8))
        ax.add_patch(Circle((0, 0), c.effective_iwa, fill=False, ec="cyan", lw=0.8, ls="--"))
        ax.set_title(_label(name), fontsize=9)
        ax.set_xlabel("x (λ/D)")
        ax.set_ylabel("y (λ/D)")
    for ax in axes[len(names):]:
        ax.set_visible(False)
    fig.colorbar(im, ax=axes[:len(names)].tolist(), label="intensity / unocculted PSF peak")
    return fig


def _pair_index(modes, kx, ky):
    kxu, kyu = np.unique(modes.kx), np.unique(modes.ky)
    return int(np.argmin(np.abs(kyu - ky))), int(np.argmin(np.abs(kxu - kx)))


def figure5_pairs(config):
    """The near and far Fourier pairs of the figure-5 panels: (kx, ky) = (iwa + 0.5, 0.5) and
    (dark_hole_size - 1.5, 0.5) cycles/D.

    Parameters
    ----------
    config : SimulationConfig

    Returns
    -------
    dict
        ``{"near": (kx, ky), "far": (kx, ky)}``.
    """
    c = config.scc
    near = np.floor(c.effective_iwa) + 0.5
    return {"near": (float(near), 0.5), "far": (float(c.dark_hole_size - 1.5), 0.5)}


def _estimator_option(config):
    """The ``--nperseg N`` option of the config's estimator (empty for the multitaper default)."""
    return f" --nperseg {config.nperseg}" if config.nperseg else ""


def _estimator_text(config):
    """What the config's PSD estimator is, in words."""
    if not config.nperseg:
        return ("whole-record sine multitaper (the package's default estimator, `nperseg = 0`); the "
                f"figures' PSDs and the measured rejection: Welch, {REJECTION_NPERSEG}-frame segments")
    paper = " (the paper's, kept to reproduce it; the package's default is the whole-record multitaper)"
    return f"Welch, {config.nperseg}-frame Hann segments, config `nperseg = {config.nperseg}`" + (
        paper if config.nperseg == 256 else "")


def _gains_figure(summary, data, config):
    from .. import Integrator, LoopModel
    from ..studies.closed_loop import pair_psd

    modes = data["system"].modes
    f, psd = pair_psd(data["telemetry"], config.ts, config.nperseg or REJECTION_NPERSEG)
    gm = data["maps"]["optimised"]
    model = config.gain_model
    fig = Figure(figsize=(15, 4.2), layout="constrained")
    ax_psd, ax_cost, ax_map = fig.subplots(1, 3)
    g_grid = np.geomspace(1e-3, float(gm.meta.get("gain_max", 2.0)), 200)
    lm = LoopModel(config.plant.with_model(model), Integrator(g_grid))
    rej2 = np.abs(lm.h_rej(f)) ** 2  # (n_g, n_f)
    df = f[1] - f[0]
    for i, (which, (kx, ky)) in enumerate(figure5_pairs(config).items()):
        iy, ix = _pair_index(modes, kx, ky)
        p = psd[:, iy, ix].astype(float)
        g_opt = float(gm.gains[iy, ix])
        h_opt = np.abs(LoopModel(config.plant.with_model(model), Integrator(g_opt)).h_rej(f)) ** 2
        col = f"C{i}"
        ax_psd.loglog(f, p, color=col, label=f"{which} pair ({kx:g}, {ky:g}) cycles/D: open-loop PSD")
        ax_psd.loglog(f, p * h_opt, color=col, ls=":", label=f"× |H_rej|² at g = {g_opt:.2f}")
        ax_psd.loglog(f, h_opt * p.max(), color=col, ls="--", lw=0.8,
                      label=f"|H_rej|² (g = {g_opt:.2f}, scaled)")
        cost = rej2 @ p * df
        ax_cost.loglog(g_grid, cost, color=col, label=f"{which} ({kx:g}, {ky:g}): optimum g = {g_opt:.2f}")
        ax_cost.annotate("", xy=(g_opt, np.interp(g_opt, g_grid, cost)),
                         xytext=(g_opt, np.interp(g_opt, g_grid, cost) * 1.6),
                         arrowprops={"arrowstyle": "->", "color": col})
    ax_psd.set_xlabel("temporal frequency (Hz)")
    ax_psd.set_ylabel("PSD of cos + sin coefficients (1/Hz)")
    ax_psd.set_title("(a) open-loop SCC telemetry")
    ax_psd.legend(fontsize=7)
    ax_psd.grid(True, which="both", alpha=0.3)
    ax_cost.set_xlabel("integrator gain g")
    ax_cost.set_ylabel("∫ PSD |H_rej|² df (eq. 2)")
    ax_cost.set_title(f"(b) gain curves ({model} model)")
    ax_cost.legend(fontsize=8)
    ax_cost.grid(True, which="both", alpha=0.3)
    kxu, kyu = np.unique(modes.kx), np.unique(modes.ky)
    im = ax_map.imshow(np.where(gm.masked, np.nan, gm.gains), origin="lower", cmap="viridis",
                       extent=[kxu[0] - 0.5, kxu[-1] + 0.5, kyu[0] - 0.5, kyu[-1] + 0.5])
    ax_map.set_xlabel("kx (cycles/D = λ/D)")
    ax_map.set_ylabel("ky (cycles/D = λ/D)")
    ax_map.set_title(f"(c) optimised gain map ({model}; blank: not controlled)")
    fig.colorbar(im, ax=ax_map, label="gain")
    return fig


def _psd_pairs(config):
    """Pairs whose telemetry PSDs the atmosphere figure shows: radii 6, 10, 14 lambda/D (those
    inside the controlled band) along 0, 45 and 90 degrees."""
    c = config.scc
    radii = [r for r in (6.0, 10.0, 14.0) if c.effective_iwa < r < c.dark_hole_size] or [
        0.5 * (c.effective_iwa + c.dark_hole_size)]
    return radii, (0.0, 45.0, 90.0)


def _atmosphere_figure(summary, data, config):
    from ..studies.closed_loop import pair_psd

    modes = data["system"].modes
    f, psd = pair_psd(data["telemetry"], config.ts, config.nperseg or REJECTION_NPERSEG)
    kxu, kyu = np.unique(modes.kx), np.unique(modes.ky)
    active = modes.split_pairs(modes.active)[0]
    radii, angles = _psd_pairs(config)
    fig = Figure(figsize=(15, 8.4), layout="constrained")
    top = fig.subplots(2, 3)
    for ax, r in zip(top[0], radii + [None] * (3 - len(radii))):
        if r is None:
            ax.set_axis_off()
            continue
        for j, a in enumerate(angles):
            kx, ky = r * np.cos(np.radians(a)), r * np.sin(np.radians(a))
            iy, ix = int(np.argmin(np.abs(kyu - ky))), int(np.argmin(np.abs(kxu - kx)))
            if not active[iy, ix]:
                continue
            ax.loglog(f[1:], psd[1:, iy, ix], color=f"C{j}",
                      label=f"({kxu[ix]:g}, {kyu[iy]:g}) λ/D, {np.degrees(np.arctan2(kyu[iy], kxu[ix])):.0f}°")
        ax.set_xlabel("temporal frequency (Hz)")
        ax.set_ylabel("open-loop PSD, cos + sin (1/Hz)")
        ax.set_title(f"(a) telemetry PSDs at |k| ≈ {r:g} λ/D")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, title="pair (kx, ky), angle")
    ax_r, ax_a, ax_v = top[1]
    for name, style in (("optimised", "-"), ("optimised_noise_law", "--")):
        prof = summary.get("gain_map", {}).get(name, {}).get("radial")
        if not prof:
            continue
        rr = np.asarray(prof["radius"])
        ax_r.plot(rr, prof["median"], style, color=_color(name, 0), marker="o", ms=3, label=f"{_label(name)}: median")
        ax_r.fill_between(rr, prof["p16"], prof["p84"], color=_color(name, 0), alpha=0.2,
                          label=f"{_label(name)}: 16-84 % of the pairs")
        if name == "optimised":
            az = summary["gain_map"][name]["azimuthal"]
            for i, (lo, hi) in enumerate(zip(az["rings"][:-1], az["rings"][1:])):
                ax_a.plot(az["angle_deg"], az["median"][i], color=f"C{i}", marker="o", ms=3,
                          label=f"{lo:.1f}-{hi:.1f} λ/D")
    ax_r.set_xlabel("pair radius |k| (λ/D)")
    ax_r.set_ylabel("gain")
    ax_r.set_title("(b) the gain map's radial profile")
    ax_r.grid(True, alpha=0.3)
    ax_r.legend(fontsize=8)
    ax_a.set_xlabel("pair angle atan2(ky, kx) mod 180 (degrees)")
    ax_a.set_ylabel("median gain")
    ax_a.set_title("(c) the optimised map's azimuthal profile")
    ax_a.set_xticks(np.arange(0, 181, 30))
    ax_a.grid(True, alpha=0.3)
    ax_a.legend(fontsize=8, title="median per ring of radii")
    var = np.sum(psd, axis=0) * (f[1] - f[0])
    kxx, kyy = np.meshgrid(kxu, kyu)
    rad = np.hypot(kxx, kyy)[active]
    ax_v.semilogy(rad, var[active], ".", ms=3, color="0.4", label="one pair")
    edges = np.arange(np.floor(rad.min()), rad.max() + 1.0, 1.0)
    mid = [0.5 * (lo + hi) for lo, hi in zip(edges[:-1], edges[1:]) if np.any((rad >= lo) & (rad < hi))]
    med = [np.median(var[active][(rad >= lo) & (rad < hi)]) for lo, hi in zip(edges[:-1], edges[1:])
           if np.any((rad >= lo) & (rad < hi))]
    ax_v.semilogy(mid, med, "k-", label="median per 1 λ/D ring")
    ax_v.set_xlabel("pair radius |k| (λ/D)")
    ax_v.set_ylabel("open-loop variance, cos + sin (probe units²)")
    ax_v.set_title("(d) the telemetry's variance per pair")
    ax_v.grid(True, which="both", alpha=0.3)
    ax_v.legend(fontsize=8)
    fig.suptitle(f"atmosphere: {_atmosphere_words(summary.get('atmosphere') or {}, config)}", fontsize=11)
    return fig


def _atmosphere_words(atm, config):
    """One line naming the run's atmosphere."""
    c = config.scc
    model = atm.get("model", "frozen")
    if model == "frozen":
        return (f"one frozen-flow k^-{c.atmosphere_exponent:g} screen, {1e9 * c.atmosphere_rms:.0f} nm rms, "
                f"{c.wind_speed:g} m/s at {c.wind_direction_deg:g}°")
    if model == "cube":
        return f"phase cube {atm.get('cube', '')}, {atm.get('rms_nm', float('nan')):.0f} nm rms"
    layers = ", ".join(f"{x['speed']:g} m/s at {x['direction_deg']:g}°" for x in atm.get("layers", []))
    words = f"{len(atm.get('layers', []))} boiling layers ({layers}), {atm.get('rms_nm', float('nan')):.0f} nm rms"
    if model == "xao":
        ao = atm["ao"]
        words = (f"XAO residual ({ao['n_actuators']} x {ao['n_actuators']} Shack-Hartmann at {ao['frame_rate']:g} Hz, "
                 f"gain {ao['gain']:g}) of {words}")
    return words


def _atmosphere_markdown(summary, config):
    """The report's section on the atmosphere: model, budget, PSD shape, gain profiles."""
    atm = summary.get("atmosphere") or {}
    if not atm:
        return []
    words = _atmosphere_words(atm, config)
    lines = ["## The atmosphere", "", words[0].upper() + words[1:]
             + (f"; periodic screen{'s' if len(atm.get('layers', [])) > 1 else ''} of {atm['screen_diameters']} pupil "
                "diameters" if atm.get("screen_diameters") else "")
             + (f", repeating after {atm['wrap_time_s']:.2f} s" if atm.get("wrap_time_s") else
                ", the cube never replayed" if atm["model"] == "cube" else
                ", each boiling layer decorrelated (< 1 %) before it wraps around its screen") + "."]
    if atm["model"] in ("layers", "xao"):
        lay = atm["layers"]
        lines += ["", "| layer | weight | speed (m/s) | direction (deg) | coherence time (s) |", "|---|---|---|---|---|"]
        lines += [f"| {i + 1} | {x['weight']:g} | {x['speed']:g} | {x['direction_deg']:g} | {x['coherence_time']} |"
                  for i, x in enumerate(lay)]
    if atm.get("budget_nm"):
        b = atm["budget_nm"]
        lines += ["", "Residual budget over the pupil (nm rms, expected): "
                  f"fitting (beyond the AO's control radius) {b['fitting']:.1f}, servo lag {b['servo']:.1f}, "
                  f"aliasing {b['aliasing']:.1f}, WFS noise {b['noise']:.1f}; total {b['total']:.1f}."]
    prof = summary.get("gain_map", {}).get("optimised", {}).get("radial")
    if prof and prof.get("radius"):
        rr, med = np.asarray(prof["radius"]), np.asarray(prof["median"])
        i_max = int(np.argmax(med))
        lines += ["", f"The optimised map's median gain per ring (figure below, panel b): {med[0]:.2f} at "
                  f"{rr[0]:g} λ/D, highest {med[i_max]:.2f} at {rr[i_max]:g} λ/D, {med[-1]:.2f} at {rr[-1]:g} λ/D."]
        az = summary["gain_map"]["optimised"]["azimuthal"]
        spread = [np.nanmax(m) - np.nanmin(m) for m in az["median"] if np.any(np.isfinite(m))]
        if spread:
            lines[-1] += (" Its azimuthal profile (panel c) spans up to "
                          f"{max(spread):.2f} in gain within a ring: "
                          + ("the map depends on the pair's direction (the direction of the wind)." if max(spread) > 0.25 * np.nanmax(med)
                             else "nearly isotropic."))
    lines += ["", "![atmosphere](atmosphere.png)", "",
              "Panel a: the open-loop telemetry's PSD of pairs at three radii along three directions (Welch "
              f"{config.nperseg or REJECTION_NPERSEG}-frame segments); d: each pair's open-loop variance against "
              "its radius.", ""]
    return lines


def _rejection_figure(summary, config):
    fig = Figure(figsize=(7.5, 4.5), layout="constrained")
    ax = fig.subplots()
    for i, (name, r) in enumerate(summary["rejection"].items()):
        f = np.asarray(r["f_hz"])
        ax.semilogx(f, r["measured_db"], color=f"C{i}", label=f"{_label(name)}: measured PSD_CL / PSD_OL")
        og = r.get("optical_gain", 1.0)
        ax.semilogx(f, r["model_db"], color=f"C{i}", ls="--",
                    label=f"{_label(name)}: discrete loop model"
                    + (f" at G g (G = {og:.3f}: optical x reconstructor gain)" if og != 1.0 else ""))
        if og != 1.0:
            ax.semilogx(f, r["model_db_nominal"], color=f"C{i}", ls=":", lw=1, label=f"{_label(name)}: model at g")
    ax.set_xlabel("temporal frequency (Hz)")
    ax.set_ylabel("|H_rej|² (dB)")
    counts = sorted({r["n_pairs"] for r in summary["rejection"].values()})
    n = "-".join(str(c) for c in (counts[:1] + counts[-1:] if len(counts) > 1 else counts)) or "0"
    ax.set_title(f"rejection of the SCC coefficients ({n} brightest pairs)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def write_closed_loop_figures(folder, summary, data, config):
    """Write the report's PNG figures into ``folder`` (a staging folder).

    Parameters
    ----------
    folder : Path
    summary, data : dict
        From :func:`fastscc_ctrl.studies.closed_loop.simulate`.
    config : SimulationConfig
    """
    from ..scc.contrast import contrast_curve

    c = config.scc
    sys_ = data["system"]
    data = dict(data)
    data["floor_curve"] = contrast_curve(data["floor_image"], sys_.optics.u_det, sys_.psf_peak, c.dark_hole_size,
                                         c.dark_hole == "half", inner=c.effective_iwa)
    save_figure(_time_figure(summary, data), folder / "contrast_vs_time.png")
    save_figure(_curves_figure(summary, data, config), folder / "contrast_curves.png")
    save_figure(_images_figure(data, config), folder / "images.png")
    save_figure(_gains_figure(summary, data, config), folder / "gains.png")
    save_figure(_rejection_figure(summary, config), folder / "rejection.png")
    save_figure(_atmosphere_figure(summary, data, config), folder / "atmosphere.png")
    if _comparisons(config):
        save_figure(_beyond_figure(data, config), folder / BEYOND_FILE)


def _e(x):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.3g}"


def _beyond_markdown(summary, config):
    """The section on synthesised controllers and the second objective (empty without them)."""
    pairs = _comparisons(config)
    if not pairs:
        return []
    cdh, ann, mr = summary["contrast_dh"], summary["contrast_dh_annular"], summary.get("measured_residual") or {}
    inner, outer, syn = summary["contrast_inner"], summary["contrast_outer"], summary.get("synthesis") or {}
    what = []
    if config.synthesis_order:
        what.append("Synthesised: per pair the controller `fastscc-ctrl synthesize TELEMETRY --method youla --order "
                    f"{config.synthesis_order} --min-modulus-margin {config.min_modulus_margin:g} --objective OBJ "
                    f"{_estimator_option(config)}` writes (Youla parameter Q_0 + FIR on the discrete plant, integral "
                    "action kept, where it beats the integrator by more than its standard error), from the same "
                    "telemetry as the integrator map beside it.")
    if config.lqg:
        what.append("LQG: per pair the controller `fastscc-ctrl synthesize TELEMETRY --method lqg "
                    f"--min-modulus-margin {config.min_modulus_margin:g}` writes (a maximum-likelihood AR(n) + noise "
                    "model of the pair's cosine and sine records, its Kalman controller under the modulus-margin bound, "
                    "integral action for the static speckles: `fastscc_ctrl.lqg`), from the same telemetry.")
    lines = ["", "## Beyond the integrator: synthesised and LQG controllers, the two objectives", "",
             " ".join(what) + " Objectives: 'frame' is this paper's eq. 2 "
             "(the measured, frame-averaged residual), 'science' the within-frame residual the science image "
             "integrates (`fastscc_ctrl.science`). Predicted: the objective's value on the telemetry's PSDs, summed "
             "over the controlled pairs, for the controllers over that of the optimal integrators under "
             "the same modulus margin.", "",
             "| loop | full DH | annuli (G18) | inner | outer | measured residual | predicted cost / integrator's |",
             "|---|---|---|---|---|---|---|"]
    shown = [n for n in config.run_names if _base(n)[0].startswith(("optimised", "synthesised", "lqg"))
             and not n.startswith(("optimised_hybrid", "optimised_discrete", "optimised_floor"))]
    for n in shown:
        pred = (f"{syn[n]['predicted_cost'] / syn[n]['integrator_cost']:.3f}" if n in syn else "")
        lines.append(f"| {_label(n)} | {_e(cdh[n])} | {_e(ann[n])} | {_e(inner[n])} | {_e(outer[n])} | "
                     f"{_e(mr.get(n))} | {pred} |")
    lines += ["", "Ratios (second over first; < 1: the second is better):", "",
              "| comparison | full DH | annuli | inner | outer | measured residual |", "|---|---|---|---|---|---|"]
    for label, ref, new in pairs:
        lines.append(f"| {label} | {cdh[new] / cdh[ref]:.3f} | {ann[new] / ann[ref]:.3f} | "
                     f"{inner[new] / inner[ref]:.3f} | {outer[new] / outer[ref]:.3f} | "
                     + (f"{mr[new] / mr[ref]:.3f} |" if ref in mr and new in mr else " |"))
    youla = {n: s for n, s in syn.items() if s.get("method", "youla") == "youla"}
    lq = {n: s for n, s in syn.items() if s.get("method") == "lqg"}
    if youla:
        lines += ["", "Synthesis: " + "; ".join(
            f"{_label(n)}: {s['n_controlled']} pairs, {s['n_fallback']} kept their integrator, smallest modulus "
            f"margin {s['smallest_modulus_margin']:.3f}, {1e3 * s['solve_s_per_mode']:.1f} ms per conic solve"
            for n, s in youla.items()) + "."]
    if lq:
        lines += ["", "LQG: " + "; ".join(
            f"{_label(n)}: {s['n_controlled']} pairs ({s['n_lqg']} LQG, the others their integrator), smallest "
            f"modulus margin {s['smallest_modulus_margin']:.3f}; on the fitted models the controllers leave "
            f"{s['model_cost']:.4g} +- {s['model_cost_se']:.2g} against their limit {s['limit']:.4g} "
            f"({s['model_cost'] / s['limit']:.3f} x; probe units, summed over the pairs)"
            for n, s in lq.items()) + "."]
    lines += ["", f"![controllers and objectives compared]({BEYOND_FILE})", ""]
    return lines


def _open_segments_text(n_frames):
    """How the open loop's frames are cut, where unlike the loops' (no DM update to split at)."""
    n = n_frames.get("segments_per_frame_open_loop", n_frames["segments_per_frame"])
    if n == n_frames["segments_per_frame"]:
        return ""
    return f" ({n} for the open loop, whose DM never changes)"


def _reconstructor_text(cal, c):
    """The set-up line's words on the reconstructor."""
    if cal.get("reconstructor", "tsvd") == "map":
        return (f"MAP reconstructor (effective rank {cal['effective_rank']:.0f} of {cal['n_active_modes']} active "
                f"modes, {cal['n_singular_values_kept']} directions with SNR >= 1)")
    return (f"SVD cutoff {c.svd_cutoff:g} ({cal['n_singular_values_kept']} of {cal['n_active_modes']} active modes "
            "kept)")


def _sensor_markdown(summary, config):
    """The reconstructor and the optical gain."""
    cal = summary["calibration"]
    lines = ["## The sensor: reconstructor and optical gain", "",
             f"- Reconstructor: {_reconstructor_text(cal, config.scc)}"
             + (f"; one open-loop frame's photon noise reaches the DM as {cal['noise_to_dm_nm']:.3g} nm rms"
                if "noise_to_dm_nm" in cal else "")
             + (" (MAP: the prior is the static phase's and the atmosphere's modal variance, the noise the star's "
                "photon noise at the open loop's mean image; nothing tuned, `fastscc_ctrl.scc.calibration`)."
                if cal.get("reconstructor") == "map" else ".")]
    og = summary.get("optical_gain")
    if og:
        lines += [
            f"- Optical gain (the coefficients' response under the atmosphere over the daytime calibration's): "
            f"measured **{og['measured']:.3f} ± {og['measured_error']:.3f}** by a dither of {og['dither']:.3g} probe "
            f"units (sized for a predicted standard error of 1 %, at least {config.optical_gain:g}) on every mode over the last {og['frames']} open-loop frames, against the simulator's truth "
            f"{og['truth']:.3f} ± {og['truth_error']:.3f} at the same states (random ± probes on noiseless images; "
            f"`fastscc_ctrl.scc.optical_gain`): {100 * og['relative_error']:+.1f} %. Every map and controller is "
            f"made for it (the map's gains are its loop gains over G), and the measured rejection's model is "
            f"|H_rej(G g)|².",
            "",
            "| separation (λ/D) | modes | measured | truth |",
            "|---|---|---|---|",
        ]
        for b in og["by_radius"]:
            lines.append(f"| {b['r_lo']:g}-{b['r_hi']:g} | {b['n_modes']} | {b['measured']:.3f} ± "
                         f"{b['measured_error']:.3f} | {b['truth']:.3f} ± {b['truth_error']:.3f} |")
    return lines + [""]


def _snr_markdown(summary, config):
    """The SNR regime per radius (empty for results without it)."""
    snr = summary.get("snr_regime")
    if not snr:
        return []
    shown = [n for n in ["open_loop"] + [f"g{g:g}" for g in config.gains] + ["optimised", "optimised_noise_law"]
             if n in snr]
    lines = ["## The SNR regime per radius", "",
             "Per 1 λ/D bin of the controlled pairs' spot radius, the residual's variance (the record's mean square, "
             "static speckles included, less its noise) over the noise's (the PSD's level over the upper half of the "
             "band over the loop's |H_rej|^2), summed over the bin's pairs: above 1 the loop sees its speckles, below "
             "1 mostly its noise.", "",
             "| radius (λ/D) | " + " | ".join(_label(n) for n in shown) + " |",
             "|---|" + "---|" * len(shown)]
    for i, r in enumerate(snr["radius"]):
        lines.append(f"| {r:g} | " + " | ".join(f"{snr[n][i]:.3g}" for n in shown) + " |")
    return lines + [""]


def _noise_markdown(summary):
    """The section on the photon-noise law (empty without ``noise_law``)."""
    checks = summary.get("noise_law")
    if not checks:
        return []
    cdh, ann, mr = summary["contrast_dh"], summary["contrast_dh_annular"], summary.get("measured_residual") or {}
    rows = [(n, c) for n, c in checks.items() if isinstance(c, dict)]
    closed_rows = [c for n, c in rows if n != "open_loop"]
    worst = max(abs(c["db"]) for c in closed_rows)
    lines = ["## The noise each loop has: the photon-noise law", "",
             "Each coefficient is linear in the image, so its photon-noise variance is the reconstructor's squared "
             "pixel weights times the mean image over the photo-electrons (`fastscc_ctrl.scc.noise`): the floor "
             "(pinhole reference and coronagraph leak) plus the speckles the residual leaves, an affine law in the "
             "residual variances. The model misses light that grows with the residual (the speckles of the "
             "wavefront the reconstructor does not see), so the optimiser calibrates the law's coupling on the "
             "open-loop telemetry: one factor, with which it reproduces the noise measured there "
             f"(here {checks['coupling_scale']:.3g}; `AffineNoise.calibrated`); the closed loops' rows are then "
             "predictions. Predicted: the calibrated law from each record's mean square (the uncalibrated law "
             "beside it); measured: the record's PSD over the upper half of the band divided there by the "
             "loop's |H_rej|^2 at its loop gain; summed over the controlled pairs (probe units^2).", "",
             "| record | predicted noise | measured noise | predicted / measured (dB) | uncalibrated law (dB) |",
             "|---|---|---|---|---|"]
    lines += [f"| {'open-loop telemetry' if n == 'open_loop' else _label(n)} | {c['predicted']:.4g} | "
              f"{c['measured']:.4g} | {c['db']:+.2f} | {c['law_only_db']:+.2f} |" for n, c in rows]
    ol = checks["open_loop"]["measured"]
    closed = [c["measured"] / ol for n, c in rows if n != "open_loop"]
    lines += ["", f"- Predicted and measured agree within {worst:.2f} dB on every closed loop. The closed loops carry "
              f"{-10 * np.log10(max(closed)):.1f} to {-10 * np.log10(min(closed)):.1f} dB less noise than the open-loop "
              "telemetry (measured): a map optimised on that telemetry as measured assumes too much noise."]
    if "optimised_noise_law" in cdh:
        lines.append(f"- The map optimised with the law (`gain_map_noise_law.fits`) predicted "
                     f"{checks['map_prediction']:.4g} for its own loop's noise, measured "
                     f"{checks['optimised_noise_law']['measured']:.4g}; its loop reaches {_e(cdh['optimised_noise_law'])} "
                     f"over the full dark hole (annuli {_e(ann['optimised_noise_law'])}) against {_e(cdh['optimised'])} "
                     f"({_e(ann['optimised'])}) for the map made without it, measured residual "
                     f"{_e(mr.get('optimised_noise_law'))} against {_e(mr.get('optimised'))}.")
    return lines + [""]


def _measured(load):
    """The sentence of the run's conditions that opens "Where the time goes"."""
    if not load:
        return "Measured in this run (one BLAS thread)."
    n = load["threads"]
    shared = "on one thread" if n == 1 else f"shared among {n} threads (`simulate --threads`)"
    return (f"Measured in this run (one BLAS thread; a frame's loops {shared}; load average {load['start']:.1f} at "
            f"the start and {load['end']:.1f} at the end on {load['cpus']} CPUs; {load['cpu_s']:.0f} s of CPU time "
            "for the process, all its threads).")


def closed_loop_markdown(summary, config, command=None, load=None):
    """README.md of the closed-loop report.

    Parameters
    ----------
    summary : dict
        The ``simulate --json`` object.
    config : SimulationConfig
    command : str, optional
        The command that produced the report (provenance line).
    load : dict, optional
        ``start``, ``end`` (load averages) and ``cpus`` of the machine during the run, the
        process's ``cpu_s`` and the ``threads`` a frame's loops were shared among (the
        ``load_average`` of :func:`~fastscc_ctrl.studies.closed_loop.simulate`'s data).

    Returns
    -------
    str
    """
    from ..studies.closed_loop import split_radius

    c = config.scc
    cdh, ann, lim = summary["contrast_dh"], summary["contrast_dh_annular"], summary["photon_noise_limit"]
    inner, outer = summary["contrast_inner"], summary["contrast_outer"]
    names = list(cdh)
    consts = [f"g{g:g}" for g in config.gains]
    t_cl = config.closed_loop_frames * config.ts
    split = split_radius(c)
    best_const = min(consts, key=lambda n: cdh[n])
    best_ann = min(consts, key=lambda n: ann[n])
    beats = all(cdh["optimised"] < cdh[n] for n in consts)
    beats_ann = all(ann["optimised"] < ann[n] for n in consts)
    hi, lo = f"g{max(config.gains):g}", f"g{min(config.gains):g}"
    floor = summary["pinhole_floor"]
    other = f"optimised_{config.other_model}"
    lines = [
        "# FAST closed loop on the SCC simulator (paper figures 5 and 6)",
        "",
        f"Made by `{command}`." if command else "",
        "",
        f"Set-up: {config.scc.n_actuators} x {c.n_actuators} actuators, {c.n_pupil}-px pupil, "
        f"{c.detector_sampling} px per λ/D, {c.dark_hole} dark hole of half-width {c.dark_hole_size:g} λ/D, "
        f"effective IWA {c.effective_iwa:g} λ/D, m_H = {c.star_magnitude:g} "
        f"({summary['calibration'].get('photons_per_frame', float('nan')):.3g} photo-electrons per frame), "
        f"T_s = {config.ts * 1e3:g} ms, τ = {config.delay * 1e3:g} ms, {summary['n_frames']['segments_per_frame']} "
        f"segments per frame{_open_segments_text(summary['n_frames'])}, "
        f"{_reconstructor_text(summary['calibration'], c)}, probes normalised in the "
        f"{c.probe_normalisation}. Open loop {config.open_loop_frames} frames "
        f"({config.open_loop_frames * config.ts:g} s) -> `telemetry.fits` -> gain maps -> closed loops of "
        f"{config.closed_loop_frames} frames ({t_cl:g} s) beside the open loop over the same atmosphere. "
        f"Seed {summary['seed']}; wall time {summary['wall_s']:.0f} s.",
        "",
        "The gain map is what `fastscc-ctrl gains telemetry.fits --model "
        f"{config.gain_model} --objective {config.gain_objective}{_estimator_option(config)} "
        f"--out gain_map_{config.gain_model}.fits` writes (the telemetry file holds TS and DELAY; "
        + ("objective 'frame': this paper's eq. 2)." if config.gain_objective == "frame" else
           "objective 'science': the within-frame residual).")
        + f" PSDs: {_estimator_text(config)}.",
        "",
        f"## Contrast after {t_cl:g} s",
        "",
        "5σ contrast = 5 × standard deviation / unocculted PSF peak over the full dark hole outside the "
        "effective IWA. The headline is G18's annular definition (the standard deviation taken in 1 λ/D "
        "annuli, which leaves out the pinhole PSF's radial slope: `contrast_dh_annular`); beside it the "
        "floor-fitted one (the full dark hole after the in-loop pinhole PSF's image is removed with its "
        "amplitude fitted by least squares, the speckles alone: `contrast_dh_floor_fitted`) and the plain "
        "full-dark-hole one (`contrast_dh`). "
        f"Inner: r <= {split:g} λ/D, outer: {split:g} < r <= {c.dark_hole_size:g} λ/D. Photon-noise limit: "
        "5 sqrt(mean intensity / photo-electrons of the exposure) / peak over the dark hole.",
        "",
        "| loop | **annular (G18)** | floor fitted | full DH | inner | outer | photon-noise limit "
        "| full DH / limit |",
        "|---|---|---|---|---|---|---|---|",
    ]
    fitted = summary.get("contrast_dh_floor_fitted") or {}
    for n in names:
        lines.append(f"| {_label(n)} | **{_e(ann[n])}** | {_e(fitted.get(n))} | {_e(cdh[n])} | {_e(inner[n])} | "
                     f"{_e(outer[n])} | {_e(lim[n])} | {_e(cdh[n] / lim[n]) if lim[n] else 'n/a'} |")
    lines += [
        f"| pinhole PSF alone (no aberration, no noise) | {_e(floor['contrast_dh_annular'])} | 0 | "
        f"{_e(floor['contrast_dh'])} | | | | |",
        "",
        "## Answers",
        "",
        f"- Does the optimised map beat every constant gain (annular contrast)? "
        f"**{'yes' if beats_ann else 'no'}**: {_e(ann['optimised'])} against "
        + ", ".join(f"{_e(ann[n])} ({_label(n)})" for n in consts)
        + f" (full dark hole: {'yes' if beats else 'no'}, {_e(cdh['optimised'])} against "
        + ", ".join(f"{_e(cdh[n])}" for n in consts) + f"). Best constant gain (annular): {_label(best_ann)}.",
        f"- Near the star (inner) the high gain {'wins' if inner[hi] < inner[lo] else 'does not win'} over the "
        f"low one ({_e(inner[hi])} vs {_e(inner[lo])}); far from it (outer) the low gain "
        f"{'wins' if outer[lo] < outer[hi] else 'does not win'} ({_e(outer[lo])} vs {_e(outer[hi])}). "
        f"The optimised map: inner {_e(inner['optimised'])}, outer {_e(outer['optimised'])}.",
        "- Distance to the photon-noise limit (contrast / limit): "
        + ", ".join(f"{_label(n)} {_e(cdh[n] / lim[n])}" for n in names if lim[n]) + ".",
    ]
    if other in cdh:
        better = config.gain_model if cdh["optimised"] < cdh[other] else config.other_model
        lines.append(f"- Loop model of the map: {config.gain_model} {_e(cdh['optimised'])}, "
                     f"{config.other_model} {_e(cdh[other])}: the **{better}** model's map gives the lower "
                     "full-dark-hole contrast.")
    mr = summary.get("measured_residual") or {}
    if mr:
        best_mr = min((n for n in names if n != "open_loop"), key=lambda n: mr[n])
        lines.append("- On the optimiser's own objective, the variance of the measured closed-loop coefficients "
                     "(eq. 2: atmosphere and noise, mean per controlled pair, probe units): "
                     + ", ".join(f"{_e(mr[n])} ({_label(n)})" for n in names)
                     + f"; lowest: **{_label(best_mr)}**.")
    rej = summary.get("rejection") or {}
    if rej and "open_loop" in lim:
        offsets = []
        for n, r in rej.items():
            f = np.asarray(r["f_hz"])
            band = f > f[-1] / 2
            offsets.append(f"{np.mean(np.asarray(r['measured_db'])[band] - np.asarray(r['model_db'])[band]):+.1f} dB "
                           f"({_label(n)})")
        lines.append("- Noise: above half the Nyquist frequency, where the coefficients are photon noise, the "
                     "closed-loop/open-loop PSD ratio sits below the model's |H_rej|² by "
                     + ", ".join(offsets) + ": the open loop's speckles add photon noise that a closed loop "
                     "does not have (photon-noise limits: "
                     + ", ".join(f"{20 * np.log10(lim[n] / lim['open_loop']):+.1f} dB ({_label(n)})"
                                 for n in rej if n in lim)
                     + " against the open loop). A map optimised on open-loop telemetry therefore sees more noise "
                     "than its loop will, and chooses gains that are too low.")
    if not beats and "optimised_closed_loop" in cdh and mr:
        lines.append(
            "- Why the map loses: on its own objective (the measured variance) the map made from open-loop "
            f"telemetry leaves {_e(mr['optimised'])} against {_e(mr[best_const])} for {_label(best_const)}, so "
            "the prediction it was optimised on is off, not only the contrast metric; the open-loop noise (above) "
            "makes it choose gains too low. Made from the closed-loop record of "
            f"g = {max(config.gains):g} (pseudo open loop, the noise its loop really has), the map leaves "
            f"{_e(mr['optimised_closed_loop'])} and reaches a full-dark-hole contrast of "
            f"{_e(cdh['optimised_closed_loop'])} (annuli {_e(ann['optimised_closed_loop'])}) against "
            f"{_e(cdh[best_const])} ({_e(ann[best_const])}) for {_label(best_const)}.")
    gmap = summary.get("gain_map", {}).get("optimised")
    if gmap and "mean_by_kx" in gmap:
        kx, mean = np.asarray(gmap["mean_by_kx"][0]), np.asarray(gmap["mean_by_kx"][1])
        if config.atmosphere.model != "frozen":
            lines.append(f"- The map's shape: mean gain {mean[0]:.2f} at kx = {kx[0]:g} and {mean[-1]:.2f} at kx = "
                         f"{kx[-1]:g} cycles/D; its radial and azimuthal profiles are in the atmosphere section.")
        elif mean[-1] > mean[0]:
            lines.append(f"- The map's shape: mean gain {mean[0]:.2f} at kx = {kx[0]:g} rising to {mean[-1]:.2f} at "
                         f"kx = {kx[-1]:g} cycles/D (wind {c.wind_speed:g} m/s at {c.wind_direction_deg:g} deg): "
                         "in frozen flow a pair's speckles oscillate at k . v / D, so the rejection bandwidth a "
                         "pair needs grows with its frequency along the wind. The paper's map is high near the "
                         "star and low far from it (the speckles' SNR); here the speckles' temporal frequency "
                         "sets the ordering instead.")
        else:
            lines.append(f"- The map's shape: mean gain {mean[0]:.2f} at kx = {kx[0]:g} falling to {mean[-1]:.2f} at "
                         f"kx = {kx[-1]:g} cycles/D: high near the star and low far from it, the paper's figure 6 "
                         "ordering: the speckles' SNR (the SNR regime below) falls with separation, and where "
                         "the noise dominates a pair's telemetry its gain goes to 0.")
    ad = summary.get("adaptive")
    if ad:
        lines.append(f"- Adaptive gains (`adaptive_blocks = {ad['blocks']}`): from g = {ad['initial_gain']:g} on every "
                     f"controlled pair, {ad['n_updates']} updates, one per {ad['block_frames']} frames; median gain "
                     + " -> ".join(f"{g:.2f}" for g in ad["median_gain"])
                     + f"; annular contrast over the whole window {_e(ann['adaptive'])}, full dark hole "
                     f"{_e(cdh['adaptive'])}.")
    lg = summary.get("low_gain_region") or {}
    if lg.get("n_pairs"):
        lc = lg["contrast"]
        lines.append(f"- Where the map gives little gain: {lg['n_pairs']} of {lg['n_active_pairs']} controlled pairs "
                     f"get g < {lg['threshold']:g} "
                     + ("(their open-loop PSDs, detrended, show no atmospheric power the loop could reject above "
                        "the noise)" if config.atmosphere.model == "frozen" else
                        "(their open-loop power lies where an integrator at this frame rate cannot reject it: "
                        "too fast for its bandwidth, or below the noise it would add; the atmosphere section's PSDs)")
                     + ". Over their speckle spots the 2 s contrast is "
                     + ", ".join(f"{_e(lc[n])} ({_label(n)})" for n in names) + ".")
    if "optimised_floor" in cdh:
        lines.append(f"- The optimised map with every controlled gain raised to at least {config.map_gain_floor:g}: "
                     f"{_e(cdh['optimised_floor'])} over the full dark hole (inner {_e(inner['optimised_floor'])}, "
                     f"outer {_e(outer['optimised_floor'])}).")
    share = (floor["contrast_dh"] / cdh["optimised"]) ** 2 if cdh["optimised"] else float("nan")
    lines += [
        f"- The pinhole PSF alone has a full-dark-hole 5σ contrast of {_e(floor['contrast_dh'])} "
        f"(annular {_e(floor['contrast_dh_annular'])}): {100 * share:.0f} % of the optimised loop's variance "
        f"over the dark hole ({_e(cdh['optimised'])}), "
        f"{100 * (floor['contrast_dh_annular'] / ann['optimised']) ** 2:.0f} % with the annular definition; "
        f"{100 * (floor['contrast_dh'] / cdh[best_const]) ** 2:.0f} % of {_label(best_const)}'s "
        f"({_e(cdh[best_const])}), so its full-dark-hole value is "
        + ("close to that floor" if (floor["contrast_dh"] / cdh[best_const]) ** 2 >= 0.5 else "well above that floor")
        + ", and the annular one ranks the loops on the speckles themselves.",
        "",
    ]
    lines += _sensor_markdown(summary, config)
    lines += _beyond_markdown(summary, config)
    lines += _snr_markdown(summary, config)
    lines += _noise_markdown(summary)
    lines += _atmosphere_markdown(summary, config)
    lines += [
        "## Figures",
        "",
        "![contrast vs time](contrast_vs_time.png)",
        "",
        "![contrast curves](contrast_curves.png)",
        "",
        "![images](images.png)",
        "",
        "Images: mean of the frames of each loop (photon noise included), log scale; cyan: the dark hole "
        "(square) and the effective IWA (dashed circle).",
        "",
        "![gain optimisation](gains.png)",
        "",
        "![rejection](rejection.png)",
        "",
        "Rejection: PSD of the closed-loop coefficients over the PSD of the open-loop coefficients over the "
        "same frames, summed over the brightest quarter of the controlled pairs, against |H_rej|² of the "
        "exact discrete loop model. "
        + (f"Each pair's open-loop power is a frozen-flow line at kx v / D ({c.wind_speed / c.diameter:g} Hz per "
           "cycle/D here); between and below the lines the ratio measures the closed loop's noise floor and the "
           "window's leakage rather than |H_rej|², and above ~30 Hz (photon noise) the closed loop's lower noise "
           "(Answers). `tests/scc/test_closed_loop.py` checks the ratio against the model where the lines are."
           if config.atmosphere.model == "frozen" else
           "The open-loop power is broadband here (the atmosphere section); where the photon noise dominates "
           "the ratio measures the closed loop's lower noise rather than |H_rej|²."),
        "",
        "## Where the time goes",
        "",
        _measured(load) + " Each step's time is its wall time in the run. "
        "Optics: the images of every segment of every loop (pupil -> mask -> Lyot -> detector MFTs); photon "
        "noise: the Poisson draws; real time: the float32 reconstruction, the controllers and the DM; "
        "calibration: the probe images and the pseudo-inverse.",
        "",
        "| step | s |",
        "|---|---|",
    ]
    lines += [f"| {k.replace('_', ' ')} | {v:.1f} |" for k, v in summary["profile_s"].items()]
    lines += [f"| total (wall) | {summary['wall_s']:.1f} |", ""]
    return "\n".join(lines)
