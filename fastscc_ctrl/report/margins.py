"""Stability and margin report: a Markdown table and Bode, rejection/noise and Nyquist figures.

The figures follow Gerard et al. 2018, figure 5a (|H_rej|^2 and |H_n|^2 on log-log axes) and
the usual Bode/Nyquist presentation of margins (Skogestad & Postlethwaite, sec. 2.4).
"""

import numpy as np
from matplotlib.figure import Figure

from ..margins import margins
from ._files import save_figure, staged_dir

__all__ = ["write_margins_report", "margins_table"]

FIGURES = ("bode.png", "rejection_noise.png", "nyquist.png")


def _fmt(v, spec):
    return "—" if v is None else format(v, spec)


def margins_table(records):
    """Markdown table of margin records (as from :meth:`Margins.to_records`).

    Parameters
    ----------
    records : list of dict
        One record per (model, gain); ``None`` where a margin does not exist.

    Returns
    -------
    str
        The table, one row per record ("—" for an absent margin).
    """
    head = ("| model | gain | leak | stable | PM (deg) | f_c (Hz) | GM | GM (dB) | f_180 (Hz) "
            "| delay margin (ms) | modulus margin | max stable gain | bandwidth (Hz) "
            "| noise gain |\n|" + "---|" * 14 + "\n")
    rows = []
    for r in records:
        dm = None if r["delay_margin_s"] is None else 1e3 * r["delay_margin_s"]
        rows.append(
            f"| {r['model']} | {r['gain']:.3g} | {r['leak']:.3g} | {'yes' if r['stable'] else '**no**'} "
            f"| {_fmt(r['phase_margin_deg'], '.2f')} | {_fmt(r['crossover_hz'], '.2f')} "
            f"| {_fmt(r['gain_margin'], '.3f')} | {_fmt(r['gain_margin_db'], '.2f')} "
            f"| {_fmt(r['phase_crossover_hz'], '.2f')} | {_fmt(dm, '.3f')} "
            f"| {_fmt(r['modulus_margin'], '.3f')} | {_fmt(r['max_stable_gain'], '.3f')} "
            f"| {_fmt(r['correction_bandwidth_hz'], '.2f')} | {_fmt(r['noise_gain'], '.3f')} |")
    return head + "\n".join(rows) + "\n"


def _curves(loops):
    """(label, loop, margins record, f, H_OL, H_rej, H_n, style) for every scalar loop.

    Colour follows the gain, line style the model (solid hybrid, dashed discrete)."""
    out = []
    for loop in loops:
        f = np.geomspace(loop.nyquist_hz * 1e-3, loop.nyquist_hz, 2000)
        for g in np.atleast_1d(loop.gain):
            one = loop.with_controller(loop.controller.with_gain(float(g)))
            rec = margins(one).to_records(one)[0]
            label = f"{loop.model}, g = {g:.3g}" + (f", l = {loop.leak:.3g}" if loop.leak != 1 else "")
            out.append([label, one, rec, f, one.h_ol(f), one.h_rej(f), one.h_n(f)])
    gains = sorted({float(c[1].gain) for c in out})
    for c in out:
        c.append({"color": f"C{gains.index(float(c[1].gain))}",
                  "ls": _LS[c[1].model]})
    return out


_LS = {"hybrid": "-", "discrete": "--"}


def _bode(curves):
    fig = Figure(figsize=(8.5, 7.5))
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    gains = sorted({float(c[1].gain) for c in curves})
    f_n = max(c[1].nyquist_hz for c in curves)
    for label, loop, rec, f, hol, _, _, st in curves:
        phase = np.degrees(np.unwrap(np.angle(hol)))
        pm, gm = rec["phase_margin_deg"], rec["gain_margin"]
        text = label + (f": PM {pm:.1f}°" if pm is not None else "") + (
            f", GM {gm:.2f}" if gm is not None else "")
        ax_m.loglog(f, np.abs(hol), label=text, **st)
        ax_p.semilogx(f, phase, **st)
        # bars of different gains at the same frequency are set side by side (6 % apart)
        shift = 1.06 ** (gains.index(float(loop.gain)) - (len(gains) - 1) / 2)
        if rec["crossover_hz"] is not None:
            fc = rec["crossover_hz"]
            ax_m.plot(fc, 1.0, "o", color=st["color"])
            pc = np.interp(np.log(fc), np.log(f), phase)
            ax_p.vlines(fc * shift, -180, pc, color=st["color"], ls=st["ls"], lw=2.5, alpha=0.6)
        if rec["phase_crossover_hz"] is not None and gm is not None:
            f180 = rec["phase_crossover_hz"]
            ax_m.vlines(f180 * shift, 1.0 / gm, 1.0, color=st["color"], ls=st["ls"], lw=2.5, alpha=0.6)
            ax_p.plot(f180, -180.0, "s", color=st["color"])
    for ax in (ax_m, ax_p):
        ax.axvline(f_n, color="0.4", lw=0.8, ls="-.")
        ax.grid(True, which="both", alpha=0.3)
    ax_m.axhline(1.0, color="k", lw=0.8, ls=":")
    ax_p.axhline(-180.0, color="k", lw=0.8, ls=":")
    ax_p.set_xlim(right=f_n * 1.35)  # room for the bars at the Nyquist frequency f_n
    ax_p.text(f_n * 1.03, 0.97, "f_n", transform=ax_p.get_xaxis_transform(), va="top", fontsize=8)
    ax_m.set_ylabel("|H_OL|")
    ax_p.set_ylabel("phase of H_OL (deg)")
    ax_p.set_xlabel("temporal frequency (Hz)")
    ax_m.set_title("Open-loop Bode plot")
    ax_m.legend(fontsize=8, loc="lower left")
    from matplotlib.lines import Line2D

    keys = [Line2D([], [], color="k", ls="-", label="hybrid model"),
            Line2D([], [], color="k", ls="--", label="discrete model"),
            Line2D([], [], color="0.5", lw=2.5, alpha=0.6, label="bar at f_c: phase margin"),
            Line2D([], [], color="0.5", marker="s", ls="", label="phase crossover f_180"),
            Line2D([], [], color="0.5", marker="o", ls="", label="gain crossover f_c (upper panel)"),
            Line2D([], [], color="0.5", lw=2.5, alpha=0.6, ls="", marker="|", ms=12,
                   label="upper bar at f_180: gain margin")]
    ax_p.legend(handles=keys, fontsize=8, loc="lower left")
    return fig


def _rejection_noise(curves):
    fig = Figure(figsize=(11, 4.8))
    ax_r, ax_n = fig.subplots(1, 2, sharey=True)
    for label, _, _, f, _, hrej, hn, st in curves:
        ax_r.loglog(f, np.abs(hrej) ** 2, label=label, **st)
        ax_n.loglog(f, np.abs(hn) ** 2, label=label, **st)
    for ax, name in ((ax_r, "|H_rej|²"), (ax_n, "|H_n|²")):
        ax.axhline(1.0, color="k", lw=0.8, ls=":")
        ax.set_xlabel("temporal frequency (Hz)")
        ax.set_title(f"{name} (cf. paper figure 5a)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="lower left" if ax is ax_n else "lower right")
    ax_r.set_ylabel("squared modulus (power ratio)")
    return fig


def _nyquist(curves):
    fig = Figure(figsize=(10, 6.5))
    ax = fig.subplots()
    t = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(t), np.sin(t), color="0.7", lw=0.8, label="unit circle")
    for label, loop, rec, _, _, _, _, st in curves:
        f = loop.frequencies(4000)[3:]
        h = loop.h_ol(f)
        ax.plot(h.real, h.imag, label=f"{label}, modulus margin {rec['modulus_margin']:.2f}", **st)
        ax.plot(h.real, -h.imag, color=st["color"], lw=0.5, ls=":")
        ax.add_patch(_circle(rec["modulus_margin"], st))
    ax.plot([-1], [0], "k+", ms=12, mew=2, label="critical point -1")
    ax.set_xlim(-2.5, 1.5)
    ax.set_ylim(-2.0, 2.0)
    ax.set_aspect("equal")
    ax.set_xlabel("Re H_OL")
    ax.set_ylabel("Im H_OL")
    ax.set_title("Nyquist plot of H_OL over (0, f_n] (mirror dotted);\ncircles about -1: modulus margin")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))  # outside: hides no curve
    ax.grid(True, alpha=0.3)
    return fig


def _circle(radius, style):
    from matplotlib.patches import Circle

    return Circle((-1, 0), radius, fill=False, color=style["color"], ls=style["ls"], lw=0.8)


def write_margins_report(loops, out_dir, force=False, command=None, records=None):
    """Write ``out_dir/margins.md`` and its figures for a list of :class:`LoopModel`.

    Parameters
    ----------
    loops : list of LoopModel
        Each may hold a vector of gains.
    out_dir : str or Path
        Report folder.
    force : bool
        Overwrite existing report files.
    command : str, optional
        The command that made the report, quoted in it.
    records : list of dict, optional
        The table's records (default: :meth:`Margins.to_records` of each loop).

    Returns
    -------
    list of dict
        The margin records shown in the table.
    """
    if records is None:
        records = [r for loop in loops for r in margins(loop).to_records(loop)]
    with staged_dir(out_dir, ("margins.md",) + FIGURES, force) as tmp:
        curves = _curves(loops)
        save_figure(_bode(curves), tmp / "bode.png")
        save_figure(_rejection_noise(curves), tmp / "rejection_noise.png")
        save_figure(_nyquist(curves), tmp / "nyquist.png")
        l0 = loops[0]
        text = [
            "# Stability and margin report",
            "",
            f"Frame period T_s = {l0.ts * 1e3:g} ms (f_n = {l0.nyquist_hz:g} Hz), "
            f"delay tau = {l0.delay * 1e3:g} ms.",
            "",
            "Loop models (`fastscc_ctrl.loop`): **hybrid** H_OL = C(z) e^{-2 pi i f tau} "
            "[(1 - z^-1)/(2 pi i f T)]^2 (the paper's, Gerard et al. 2018 sec. 3.2.1); "
            "**discrete** H_OL = C(z) z^-(1+m) ((1-a) + a z^-1) with tau = (m + a) T, exact for "
            "the frame-averaged measurement. Margins are refined by root finding "
            "(`fastscc_ctrl.margins`); PM = phase margin at the gain crossover f_c, GM = gain "
            "margin at the phase crossover f_180, noise gain = (1/f_n) ∫ |H_n|² df.",
            "",
        ]
        if command:
            text += ["Made by:", "", f"    {command}", ""]
        text += [margins_table(records), "",
                 "## Bode plot of H_OL", "", "![Bode plot](bode.png)", "",
                 "## Rejection and noise transfer functions (cf. paper figure 5a)", "",
                 "![|H_rej|^2 and |H_n|^2](rejection_noise.png)", "",
                 "## Nyquist plot", "", "![Nyquist plot](nyquist.png)", ""]
        (tmp / "margins.md").write_text("\n".join(text))
    return records
