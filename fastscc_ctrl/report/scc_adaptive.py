"""Report of an adaptive SCC closed-loop run (:func:`fastscc_ctrl.studies.adaptive.simulate_adaptive`).

Written through :func:`fastscc_ctrl.report._files.staged_dir`: all files or none.
"""

import json

import numpy as np
from matplotlib.figure import Figure

from ._files import legend_below, save_figure, staged_dir

__all__ = ["REPORT_FILES", "write_scc_adaptive_report", "scc_adaptive_markdown", "figure_scc_adaptive",
           "settling_block"]

REPORT_FILES = ("README.md", "adaptive_scc.png", "results.json")

_LABELS = {"open_loop": "open loop", "adaptive": "adaptive gains", "adaptive_controllers": "adaptive controllers",
           "open_loop_map": "open-loop-optimised map, fixed"}
_COLORS = {"open_loop": "0.35", "adaptive": "C2", "adaptive_controllers": "C3", "open_loop_map": "C0"}


def _label(name):
    return _LABELS.get(name, f"g = {name[1:]}, fixed" if name.startswith("g") else name)


def _color(name, i):
    return _COLORS.get(name, f"C{[1, 4, 5, 6][i % 4]}")


def settling_block(result, name, tol=0.1):
    """First block of each regime from which ``name``'s measured residual stays within ``tol``
    of its mean over the regime's last two blocks.

    Parameters
    ----------
    result : dict
        From :func:`~fastscc_ctrl.studies.adaptive.simulate_adaptive`.
    name : str
        A loop of the run.
    tol : float
        Relative band.

    Returns
    -------
    list of (int, int or None)
        (regime, updates after the regime's first block until settled: 0 means its first
        block is already within the band), None if the regime has fewer than three blocks or
        never stays within the band.
    """
    rows = result["blocks"]
    out = []
    for reg in sorted({r["regime"] for r in rows}):
        blocks = [r for r in rows if r["regime"] == reg]
        if len(blocks) < 3:
            out.append((reg, None))
            continue
        vals = np.array([r["measured_residual"][name] for r in blocks])
        final = vals[-2:].mean()
        inside = np.abs(vals / final - 1) <= tol
        first = next((i for i in range(len(vals)) if inside[i:].all()), None)
        out.append((reg, first))
    return out


def figure_scc_adaptive(result):
    """Measured residual, block contrast and adaptive gains per block.

    Parameters
    ----------
    result : dict

    Returns
    -------
    matplotlib.figure.Figure
    """
    rows, sc = result["blocks"], result["scenario"]
    t_blk = sc["block_frames"] * result["config"]["frame_time"]
    t = (np.arange(len(rows)) + 0.5) * t_blk
    names = list(rows[0]["measured_residual"])
    fig = Figure(figsize=(8.5, 9.5), layout="constrained")
    ax_r, ax_c, ax_g = fig.subplots(3, 1, sharex=True)
    for i, n in enumerate(names):
        kw = {"color": _color(n, i), "marker": "o", "ms": 3, "lw": 2 if n.startswith("adaptive") else 1.2}
        ax_r.semilogy(t, [r["measured_residual"][n] for r in rows], label=_label(n), **kw)
        ax_c.semilogy(t, [r["contrast_dh"][n] for r in rows], **kw)
    g = result["gains"]
    t_upd = (np.arange(len(g)) + 1) * t_blk
    ax_g.plot(t_upd, [x["median_gain"] for x in g], color="C2", marker="o", ms=3, lw=2,
              label="adaptive gains: median over the controlled pairs (after each update)")
    for x in result["targets"]:
        blocks = [r["block"] for r in rows if r["regime"] == x["regime"]]
        ax_g.hlines(x["median_gain"], blocks[0] * t_blk, (blocks[-1] + 1) * t_blk, color="k", ls="--", lw=1.2,
                    label="open-loop-optimised map of the regime (median)" if x["regime"] == 0 else None)
    ax_g.axhline(result["open_loop_map"]["median_gain"], color="C0", ls=":", lw=1.2,
                 label="the fixed open-loop-optimised map (median)")
    for ax in (ax_r, ax_c, ax_g):
        for b in _changes(rows):
            ax.axvline(b * t_blk, color="0.5", lw=0.8, ls="-.")
        ax.grid(True, which="both", alpha=0.3)
    lo, hi = ax_r.get_ylim()
    ax_r.set_ylim(lo, hi * (hi / lo) ** 0.12)  # a band above the curves for the regimes' labels (log axis)
    for b in _changes(rows):
        ax_r.annotate(rows[b]["conditions"], (b * t_blk, 1.0), xycoords=("data", "axes fraction"),
                      xytext=(3, -12), textcoords="offset points", fontsize=8, color="0.3")
    ax_r.set_ylabel("measured residual per pair\n(variance, probe units²)")
    ax_r.set_title(f"adaptive SCC closed loop: {sc['block_frames']}-frame blocks, an update after each")
    ax_c.set_ylabel(f"5σ contrast of the block\n({t_blk:.2f} s exposure, full dark hole)")
    ax_g.set_ylabel("integrator gain")
    ax_g.set_xlabel("time since the loops closed (s)")
    legend_below(fig)
    return fig


def _changes(rows):
    return [r["block"] for prev, r in zip(rows, rows[1:]) if r["regime"] != prev["regime"]]


def _e(x):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.3g}"


def scc_adaptive_markdown(result, command=None, setup=None):
    """README.md of the report.

    Parameters
    ----------
    result : dict
    command : str, optional
        The command that made it (provenance line).
    setup : str, optional
        Where the configuration came from (e.g. ``sims/configs/paper.toml``).

    Returns
    -------
    str
    """
    rows, sc, cfg = result["blocks"], result["scenario"], result["config"]
    names = list(rows[0]["measured_residual"])
    t_blk = sc["block_frames"] * cfg["frame_time"]
    fixed = [n for n in names if n not in ("open_loop", "adaptive", "adaptive_controllers")]
    lines = ["# Adaptive gains in the SCC closed loop", "",
             f"Made by `{command}` (seed {result['seed']}; wall time {result['wall_s']:.0f} s)." if command else "", "",
             f"The SCC set-up ({'`' + setup + '`: ' if setup else ''}{cfg['n_actuators']} x {cfg['n_actuators']} actuators, "
             f"T_s = {cfg['frame_time'] * 1e3:g} ms, tau = {cfg['delay'] * 1e3:g} ms, m_H = {cfg['star_magnitude']:g}, "
             f"{result['photons_per_frame']:.3g} photo-electrons per frame, wind {cfg['wind_speed']:g} m/s). After "
             f"{cfg['open_loop_frames']} open-loop frames (the telemetry of the fixed open-loop-optimised map), the loops "
             f"close and run {len(rows)} blocks of {sc['block_frames']} frames ({t_blk:.2f} s) in lockstep over the "
             "same atmosphere. The adaptive loop starts from "
             f"g = {sc['initial_gain']:g} on every controlled pair; after every block `GainAdapter.update` takes that "
             "block's measured coefficients and the commands its integrators output, rebuilds the pseudo open loop "
             f"in the time domain, estimates each pair's PSD ("
             + (f"Welch, {sc['nperseg']}-frame segments" if sc['nperseg'] else
                "whole-block sine multitaper, the package's default estimator; Welch 128-frame segments "
                "before the package's estimators were made one, `reports/estimators`")
             + ") and its optimum "
             f"(objective '{sc['objective']}', discrete model, margin-checked) and moves a damped step "
             f"(beta = {sc['beta']:g}, at most x{1 + sc['max_rel_step']:g} per update); the new gains are loaded "
             "between two frames without resetting the DM (`FilterState.retune`)."
             + (f" The adaptive controllers do the same with `ControllerAdapter` (Youla + FIR of {sc['order']} taps, "
                f"modulus margin >= {result['controller_spec']['min_modulus_margin']:g}, re-synthesised from each "
                "block)." if "adaptive_controllers" in names else ""),
             "", _changes_text(result) + " Target of each regime: the map the same rule optimises on the open-loop "
             "record of that regime (the open loop runs beside the closed loops).", "",
             "Per block: the measured residual (variance of the measured coefficients per controlled pair, after the "
             f"block's first {result['settle_frames']} frames: what eq. 2 minimises) and the 5σ full-dark-hole "
             f"contrast of the block's {t_blk:.2f} s exposure.", "",
             "| block | conditions | " + " | ".join(f"residual, {_label(n)}" for n in names)
             + " | contrast, adaptive gains | contrast, " + ", ".join(_label(n) for n in fixed)
             + " | adaptive median gain | median step | median abs(g / g_target - 1) |",
             "|---|---|" + "---|" * len(names) + "---|---|---|---|---|"]
    for r, g in zip(rows, result["gains"]):
        lines.append(f"| {r['block']} | {r['conditions']} | "
                     + " | ".join(_e(r["measured_residual"][n]) for n in names)
                     + f" | {_e(r['contrast_dh']['adaptive'])} | "
                     + ", ".join(_e(r["contrast_dh"][n]) for n in fixed)
                     + f" | {g['median_gain']:.3f} | {g['median_step']:.3f} | {g['median_deviation']:.3f} |")
    lines += ["", "## Answers", ""]
    for name in [n for n in names if n.startswith("adaptive")]:
        settle = settling_block(result, name)
        lines.append(f"- {_label(name)}: the measured residual settles (stays within 10 % of its level at the "
                     "end of the regime, block-to-block scatter included) " + "; ".join(
                         f"regime {reg} ({_regime_text(rows, reg)}): "
                         + ("not within the band" if k is None else "within it from the regime's first block, "
                            "before any update of the regime" if k == 0 else f"after {k} updates")
                         + (_gain_path(result, rows, reg) if name == "adaptive" else "")
                         for reg, k in settle) + ".")
    for reg in sorted({r["regime"] for r in rows}):
        last = [r for r in rows if r["regime"] == reg][-2:]
        mean = {n: np.mean([r["measured_residual"][n] for r in last]) for n in names}
        con = {n: np.mean([r["contrast_dh"][n] for r in last]) for n in names}
        lines.append(f"- End of regime {reg} ({_regime_text(rows, reg)}), mean of its last two blocks: residual "
                     + ", ".join(f"{_e(mean[n])} ({_label(n)})" for n in names if n != "open_loop")
                     + "; contrast " + ", ".join(f"{_e(con[n])} ({_label(n)})" for n in names if n != "open_loop")
                     + ".")
    for n in fixed:
        worse = [b["block"] for b in rows if b["measured_residual"][n] > b["measured_residual"]["open_loop"]]
        if worse:
            peak = max(rows, key=lambda b: b["measured_residual"][n])
            lines.append(f"- {_label(n)}: worse than the open loop in blocks {', '.join(map(str, worse))} (peak "
                         f"residual {_e(peak['measured_residual'][n])} against {_e(peak['measured_residual']['open_loop'])}, "
                         f"contrast {_e(peak['contrast_dh'][n])} against {_e(peak['contrast_dh']['open_loop'])} in "
                         f"block {peak['block']}, {peak['conditions']}): a fixed gain chosen for one star does not "
                         "survive a fainter one, where the adaptive loops lower their gains.")
    tg = result["targets"]
    ends = [[g for g, r in zip(result["gains"], rows) if r["regime"] == x["regime"]][-1]["median_gain"] for x in tg]
    above = all(e > x["median_gain"] for e, x in zip(ends, tg))
    lines += [
        "- Gains against the open-loop targets (median target gain per regime: "
        + ", ".join(f"{x['median_gain']:.3g}" for x in tg) + "; the adaptive map's median at the end of each "
        "regime: " + ", ".join(f"{e:.3f}" for e in ends) + ")."
        + (" The adaptive loop settles above the open-loop optimum in every regime: the open-loop telemetry "
           "carries the photon noise of the uncorrected speckles, which a closed loop no longer has "
           "(`reports/closed_loop`), so the open-loop rule sees more noise and picks lower gains. In the modal "
           "simulator, where the noise does not depend on the loop, the same adapter converges to its open-loop "
           "target (`reports/adaptive/README.md`)." if above else "")
        + _floor_target_text(rows, tg),
        f"- Updates that kept a pair's gain after the margin check: {sum(result['rejected'])} in all"
        + (f"; a pair's controller: {sum(result['controller_rejected'])}" if result.get("controller_rejected")
           else "") + ".",
        "", "![adaptive SCC closed loop](adaptive_scc.png)", ""]
    return "\n".join(lines)


def _floor_target_text(rows, targets):
    """Where a regime's open-loop target sits at the search's lowest gain: what that means, with the
    closed loops' residuals beside the open loop's over the same regime."""
    from ..gains import GainSearch

    g_min = GainSearch().gain_min
    out = ""
    for x in targets:
        if x["median_gain"] > g_min * (1 + 1e-6):
            continue
        reg = x["regime"]
        sel = [r for r in rows if r["regime"] == reg]
        ol = np.mean([r["measured_residual"]["open_loop"] for r in sel])
        closed = {n: np.mean([r["measured_residual"][n] for r in sel]) for n in sel[0]["measured_residual"]
                  if n != "open_loop"}
        beat = [n for n, v in closed.items() if v < ol]
        out += (f" In regime {reg} ({_regime_text(rows, reg)}) the median target is the search's lowest gain "
                f"({g_min:g}): on that regime's open-loop record eq. 2 finds, for at least half of the pairs, no "
                "gain that lowers the variance: its photon noise, raised by the uncorrected speckles "
                "(`reports/closed_loop`), hides the atmosphere; yet " + ("every closed loop" if len(beat) == len(closed) else
                                            f"{len(beat)} of the {len(closed)} closed loops")
                + f" leaves less than the open loop over the regime (mean residual {_e(ol)} open loop, "
                + ", ".join(f"{_e(v)} {_label(n)}" for n, v in closed.items())
                + "): a closed loop's own noise is lower, which the open-loop rule cannot see (the SCC's "
                "loop-dependent noise, `fastscc_ctrl.sensor_noise`).")
    return out


def _changes_text(result):
    """The scenario's changes in words, from its parameters."""
    sc, rows = result["scenario"], result["blocks"]
    parts = []
    if sc["wind_factor"] != 1 and 0 < sc["wind_change_block"] < len(rows):
        parts.append(f"from block {sc['wind_change_block']} the wind is x{sc['wind_factor']:g} faster (the frozen "
                     f"screen's clock runs x{sc['wind_factor']:g})")
    if sc["delta_mag"] != 0 and 0 < sc["star_change_block"] < len(rows):
        parts.append(f"from block {sc['star_change_block']} the star is {sc['delta_mag']:g} mag fainter "
                     f"(x{10 ** (-0.4 * sc['delta_mag']):.3g} photo-electrons)")
    first = rows[0]["conditions"]
    head = "" if first == "initial" else f"From the start: {first}. "
    return head + ("Changes: " + "; ".join(parts) + "." if parts else "No change during the run.")


def _regime_text(rows, reg):
    return next(r["conditions"] for r in rows if r["regime"] == reg)


def write_scc_adaptive_report(out_dir, result, command=None, force=False, setup=None):
    """Write README.md, the figure and results.json (the result without its gain maps).

    Parameters
    ----------
    out_dir : str or Path
    result : dict
        From :func:`~fastscc_ctrl.studies.adaptive.simulate_adaptive`.
    command : str, optional
    force : bool
        Replace existing files.
    setup : str, optional
        Where the configuration came from (shown in the README).

    Returns
    -------
    list of str
        The files written.
    """
    from ..studies.closed_loop import jsonable

    with staged_dir(out_dir, REPORT_FILES, force) as tmp:
        save_figure(figure_scc_adaptive(result), tmp / "adaptive_scc.png")
        (tmp / "README.md").write_text(scc_adaptive_markdown(result, command, setup))
        slim = {k: v for k, v in result.items() if k not in ("adaptive_gains", "target_gains", "loaded_gains")}
        (tmp / "results.json").write_text(json.dumps(jsonable(slim), indent=1) + "\n")
    return list(REPORT_FILES)


def _gain_path(result, rows, reg):
    """The adaptive gains' median over a regime: loaded in its first block -> after its last update."""
    blocks = [i for i, r in enumerate(rows) if r["regime"] == reg]
    before = result["gains"][blocks[0] - 1]["median_gain"] if blocks[0] > 0 else result["scenario"]["initial_gain"]
    return f" (median gain {before:.2f} -> {result['gains'][blocks[-1]]['median_gain']:.2f})"
