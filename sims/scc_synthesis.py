"""Synthesised controllers and both objectives in the SCC closed loop: contrast beyond the integrator.

Runs ``fastscc-ctrl simulate sims/configs/paper_synthesis.toml`` for seeds 1 and 2 (the paper's
SCC set-up; integrator maps, order-8 synthesised and LQG controllers, from the open-loop telemetry and
from the g = 1.1 closed-loop record, each for the frame and the science objective, 2 s closed
loops over the same atmosphere) into ``reports/synthesis/scc/`` and ``reports/synthesis/scc/seed2/``,
then writes the section "Contrast in the SCC closed loop" of ``reports/synthesis/README.md`` from
their ``results.json``. Refuses to overwrite without ``--force``.

Usage::

    python sims/scc_synthesis.py [--force] [--summary-only]

About two minutes of CPU per seed.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from fastscc_ctrl._atomic import atomic_path
from fastscc_ctrl.cli import main as cli_main

CONFIG = Path("sims") / "configs" / "paper_synthesis.toml"
OUT = Path("reports") / "synthesis" / "scc"
SEEDS = {1: OUT, 2: OUT / "seed2"}
MARK = "## Contrast in the SCC closed loop"
README = Path("reports") / "synthesis" / "README.md"

#: (label, reference run, compared run) of the section's table.
PAIRS = (("synthesised / integrator map, open-loop telemetry, eq. 2", "optimised", "synthesised"),
         ("synthesised / integrator map, closed-loop record, eq. 2", "optimised_closed_loop", "synthesised_closed_loop"),
         ("synthesised / integrator map, open-loop telemetry, science", "optimised_science", "synthesised_science"),
         ("synthesised / integrator map, closed-loop record, science", "optimised_closed_loop_science",
          "synthesised_closed_loop_science"),
         ("science / eq. 2 objective, integrator map (open-loop telemetry)", "optimised", "optimised_science"),
         ("science / eq. 2 objective, integrator map (closed-loop record)", "optimised_closed_loop",
          "optimised_closed_loop_science"),
         ("science / eq. 2 objective, synthesised (open-loop telemetry)", "synthesised", "synthesised_science"),
         ("science / eq. 2 objective, synthesised (closed-loop record)", "synthesised_closed_loop",
          "synthesised_closed_loop_science"),
         ("LQG / integrator map, open-loop telemetry, eq. 2", "optimised", "lqg"),
         ("LQG / integrator map, closed-loop record, eq. 2", "optimised_closed_loop", "lqg_closed_loop"),
         ("LQG / synthesised, open-loop telemetry, eq. 2", "synthesised", "lqg"),
         ("LQG / synthesised, closed-loop record, eq. 2", "synthesised_closed_loop", "lqg_closed_loop"))


def _youla(synthesis):
    """The Youla syntheses of a results.json "synthesis" object (not the LQG entries)."""
    return {n: s for n, s in synthesis.items() if s.get("method", "youla") == "youla"}


def scc_section(results):
    """The README section from the seeds' results (``{seed: results.json object}``).

    Parameters
    ----------
    results : dict

    Returns
    -------
    list of str
        Markdown lines, starting with :data:`MARK`.
    """
    seeds = sorted(results)
    c = results[seeds[0]]["config"]
    g_hi = max(c["gains"])
    lines = [MARK, "",
             f"The paper's SCC set-up (`{CONFIG.as_posix()}`: {c['n_actuators']} x {c['n_actuators']} actuators, "
             f"m_H = {c['star_magnitude']:g}, photon noise {'on' if c['photon_noise'] else 'off'}, "
             f"T_s = {1e3 * c['frame_time']:g} ms, tau = {1e3 * c['delay']:g} ms, {1e9 * c['atmosphere_rms']:g} nm of "
             f"frozen flow at {c['wind_speed']:g} m/s, static aberrations {'on' if c['static_aberrations'] else 'off'}) "
             f"with order-{c['synthesis_order']} synthesised controllers (modulus margin >= {c['min_modulus_margin']:g}, "
             f"integral action) beside the integrator maps ({c['gain_model']} model) made from the same telemetry: the "
             f"{c['open_loop_frames']:,}-frame open loop, and the closed-loop record of g = {g_hi:g} (pseudo open loop, "
             "the noise the loop really has), each for both objectives; "
             f"{c['closed_loop_frames'] * c['frame_time']:g} s closed loops over the same atmosphere. Made by `python sims/scc_synthesis.py --force`; full reports: [seed 1](scc/README.md), "
             "[seed 2](scc/seed2/README.md). Ratios of 5σ contrasts after 2 s (full dark hole; 1 λ/D annuli, G18's "
             "definition, which leaves out the pinhole PSF's radial slope) and of the measured residual (eq. 2's "
             "quantity); < 1: the second is better. Per seed, " + " / ".join(f"seed {s}" for s in seeds) + ":", "",
             f"| comparison | full DH | annuli | inner (r <= {0.5 * (c['effective_iwa'] + c['dark_hole_size']):g}) | "
             "outer | measured residual |",
             "|---|---|---|---|---|---|"]

    def ratio(key, ref, new):
        return " / ".join(f"{results[s][key][new] / results[s][key][ref]:.3f}" for s in seeds)

    for label, ref, new in PAIRS:
        lines.append(f"| {label} | {ratio('contrast_dh', ref, new)} | {ratio('contrast_dh_annular', ref, new)} | "
                     f"{ratio('contrast_inner', ref, new)} | {ratio('contrast_outer', ref, new)} | "
                     f"{ratio('measured_residual', ref, new)} |")
    r1 = results[seeds[0]]
    syn = _youla(r1["synthesis"])
    lines += ["", "Contrast after 2 s, seed " + str(seeds[0]) + ": "
              + ", ".join(f"{n} {r1['contrast_dh'][n]:.3g} (annuli {r1['contrast_dh_annular'][n]:.3g})"
                          for n in ("g1.1", "optimised", "synthesised", "lqg", "optimised_closed_loop",
                                    "synthesised_closed_loop", "lqg_closed_loop")) + ".", "",
              "Predicted cost of the synthesised controllers over their integrators' (seed 1): "
              + ", ".join(f"{n} {s['predicted_cost'] / s['integrator_cost']:.3f}" for n, s in syn.items())
              + "; pairs that kept their integrator: " + ", ".join(f"{s['n_fallback']} of {s['n_controlled']}"
                                                                   for s in syn.values())
              + "; smallest modulus margin " + f"{min(s['smallest_modulus_margin'] for s in syn.values()):.3f}.",
              "",
              "What it shows:", ""]
    lines += findings(results)
    return lines


def _span(values, fmt="{:.0f}"):
    """'lo-hi' of percentages (one value if they print alike; 'lo to hi' across zero, where a
    bound that prints as 0 gets one decimal)."""
    lo, hi = min(values), max(values)

    def num(v):
        text = fmt.format(v)
        return f"{v:.1f}" if text.lstrip("-") == "0" and v != 0 else text

    if fmt.format(lo) == fmt.format(hi):
        return num(lo)
    return f"{num(lo)} to {num(hi)}" if lo < 0 <= hi else f"{num(lo)}-{num(hi)}"


def _median_gain_ratio(folder, ref, new):
    """Median over the controlled pairs of the gains of map ``new`` over map ``ref``."""
    from fastscc_ctrl.gainmap import GainMap

    a, b = GainMap.read(folder / ref), GainMap.read(folder / new)
    on = ~a.masked & (a.gains > 0.01)
    return float(np.median(b.gains[on] / a.gains[on]))


def findings(results):
    """The section's conclusions, their figures computed from the seeds' results and gain maps.

    Parameters
    ----------
    results : dict
        ``{seed: results.json object}``.

    Returns
    -------
    list of str
    """
    def gains(key, pairs):
        return [100 * (1 - r[key][new] / r[key][ref]) for r in results.values() for _, ref, new in pairs]

    synth = [x for x in PAIRS if x[2].startswith("synthesised") and x[1].startswith("optimised")]
    sci = [x for x in PAIRS if x[2].endswith("_science") and not x[1].endswith("_science")]
    pred = [s["predicted_cost"] / s["integrator_cost"] for r in results.values() for s in _youla(r["synthesis"]).values()]
    lqg = [x for x in PAIRS if x[2].startswith("lqg") and x[1].startswith("optimised")]
    lqg_vs = [x for x in PAIRS if x[2].startswith("lqg") and x[1].startswith("synthesised")]
    lq_info = [(s["model_cost"] / s["limit"], s["n_lqg"], s["n_controlled"]) for r in results.values()
               for n, s in r["synthesis"].items() if s.get("method") == "lqg"]
    first = next(iter(results.values()))
    g_best = min(first["config"]["gains"], key=lambda g: first["contrast_dh_annular"][f"g{g:g}"])
    floor = min(r["pinhole_floor"]["contrast_dh"] for r in results.values())
    curves = [np.asarray(r["contrast_curve"]["contrast"][new], float)
              / np.asarray(r["contrast_curve"]["contrast"][ref], float)
              for r in results.values() for _, ref, new in synth]
    sep = np.asarray(next(iter(results.values()))["contrast_curve"]["separation"], float)
    inside = sep <= next(iter(results.values()))["config"]["dark_hole_size"]
    mean_curve = np.mean(curves, axis=0)
    k_best = int(np.argmin(np.where(inside, mean_curve, np.inf)))
    g_ratio = [_median_gain_ratio(SEEDS[s], "gain_map_discrete.fits", "gain_map_discrete_science.fits")
               for s in results if (SEEDS[s] / "gain_map_discrete_science.fits").is_file()]
    return [
        ("- The synthesised controllers win in the SCC image on every seed and from either telemetry: "
         if min(gains("contrast_dh_annular", synth)) > 0 else
         "- The synthesised controllers do not win on every seed and telemetry: ")
        + f"{_span(gains('contrast_dh_annular', synth))} % lower annular contrast and "
        f"{_span(gains('measured_residual', synth))} % lower measured residual than the integrator map made from the "
        f"same data, at both separations (inner {_span(gains('contrast_inner', synth))} %, outer "
        f"{_span(gains('contrast_outer', synth))} %); over the full dark hole the gain is only "
        f"{_span(gains('contrast_dh', synth))} % because the pinhole PSF's own radial slope (5σ {floor:.3g} by "
        f"itself) dominates that metric once the speckles are down. Along the contrast curve (mean ratio over "
        f"the four comparisons and the seeds, `beyond_integrator.png`) the gain is largest at "
        f"{sep[k_best]:g} λ/D ({mean_curve[k_best]:.2f}) and smallest at {sep[inside][np.argmax(mean_curve[inside])]:g} "
        f"λ/D ({np.max(mean_curve[inside]):.2f}) within the dark hole. Predicted cost ratios {_span(pred, '{:.2f}')}; "
        + ("the measured residual falls by more than predicted in every comparison (not explained here)."
           if all(r["measured_residual"][new] / r["measured_residual"][ref]
                  < r["synthesis"][new]["predicted_cost"] / r["synthesis"][new]["integrator_cost"]
                  for r in results.values() for _, ref, new in synth)
           else "measured and predicted ratios differ in both directions."),
        ("- The science objective loses here, unlike in the modal simulator above: "
         if max(gains("contrast_dh_annular", sci)) < 0 else "- The science objective does not win everywhere here: ")
        + (f"its gains are {_span([100 * (1 - g) for g in g_ratio])} % lower than eq. 2's (median over the controlled pairs, "
           "open-loop telemetry) and " if g_ratio else "")
        + f"the annular contrast is {_span([-x for x in gains('contrast_dh_annular', sci)])} % worse. It also loses on "
        "its own quantity, the science image's mean over the dark hole (the within-frame residual plus the pinhole "
        f"floor): {_span([-x for x in gains('mean_intensity_dh', sci)], '{:.1f}')} % higher. So its model of this "
        "telemetry is off, not the metric: it rests on a white noise floor and a power law above the frame "
        "Nyquist frequency fitted to the top of the pseudo open-loop PSD, which in this telemetry is photon "
        "noise above a few tens of hertz (`scc/gains.png`, panel a). The gain optimisation's default objective "
        "is therefore paper "
        "eq. 2 (`--objective frame`); the science objective stays available for telemetry whose spectrum it "
        "models well.",
        ("- The map made from the closed-loop record beats the map made from open-loop telemetry"
         if all(r["contrast_dh_annular"]["optimised_closed_loop"] < r["contrast_dh_annular"]["optimised"]
                for r in results.values())
         else "- The map made from the closed-loop record does not always beat the map made from open-loop telemetry")
        + " (annular contrast " + ", ".join(
            f"{r['contrast_dh_annular']['optimised_closed_loop']:.3g} against {r['contrast_dh_annular']['optimised']:.3g}"
            for r in results.values()) + "; the open loop's extra photon noise, `reports/closed_loop`); adaptive "
        "updates in closed loop make such maps while the loop runs (`reports/adaptive/scc`).",
        ("- LQG (a maximum-likelihood AR(n) + noise model per pair, its Kalman controller with integral action) "
         + ("beats the integrator map made from the same data on every seed and from either telemetry: "
            if min(gains("contrast_dh_annular", lqg)) > 0 and min(gains("measured_residual", lqg)) > 0
            else "does not beat the integrator map on every seed and telemetry: ")
         + f"{_span(gains('contrast_dh_annular', lqg))} % lower annular contrast, "
         f"{_span(gains('measured_residual', lqg))} % lower measured residual (full dark hole "
         f"{_span(gains('contrast_dh', lqg))} %); against the synthesised controllers "
         f"{_span(gains('contrast_dh_annular', lqg_vs))} % (annuli) and {_span(gains('measured_residual', lqg_vs))} % "
         "(measured residual). "
         + (f"All {lq_info[0][2]} controlled pairs got their LQG controller"
            if all(n == t for _, n, t in lq_info) else
            f"{_span([n for _, n, _ in lq_info])} of {lq_info[0][2]} controlled pairs got their LQG controller "
            "(the rest kept the integrator)")
         + f", and on the fitted models the controllers sit at {_span([x for x, _, _ in lq_info], '{:.3f}')} x "
         "their limit. Against the best constant gain g = " + f"{g_best:g}, annular contrast: " + "; ".join(
             f"seed {sd} {r['contrast_dh_annular']['lqg']:.3g} (open-loop telemetry) and "
             f"{r['contrast_dh_annular']['lqg_closed_loop']:.3g} (closed-loop record) against "
             f"{r['contrast_dh_annular'][f'g{g_best:g}']:.3g}" for sd, r in results.items())
         + "; made from the closed-loop record (the noise its loop really has) LQG's annular contrast is "
         f"{_span([100 * (1 - r['contrast_dh_annular']['lqg_closed_loop'] / r['contrast_dh_annular']['lqg']) for r in results.values()])} "
         "% lower than made from the open-loop telemetry."), ""]


def write_section(readme, results):
    """Add (or replace) the section at the end of ``readme``.

    Parameters
    ----------
    readme : Path
    results : dict
        ``{seed: results.json object}``.
    """
    text = Path(readme).read_text()
    if MARK in text:
        text = text[: text.index(MARK)]
    with atomic_path(readme, force=True) as tmp:
        tmp.write_text(text.rstrip() + "\n\n" + "\n".join(scc_section(results)).rstrip() + "\n")


def load_results():
    """The seeds' ``results.json`` that exist, ``{seed: object}``."""
    return {s: json.loads((d / "results.json").read_text()) for s, d in SEEDS.items()
            if (d / "results.json").is_file()}


def main(argv=None):
    """Run the seeds (unless ``--summary-only``) and write the section; returns the exit code."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--force", action="store_true", help="overwrite the existing reports")
    p.add_argument("--summary-only", action="store_true", help="only rewrite the README section")
    args = p.parse_args(argv)
    if not args.summary_only:
        for seed, folder in SEEDS.items():
            code = cli_main(["simulate", str(CONFIG), "--out", str(folder), "--seed", str(seed)]
                            + (["--force"] if args.force else []))
            if code:
                return code
    results = load_results()
    if len(results) != len(SEEDS):
        sys.stderr.write(f"sims/scc_synthesis.py: missing results.json under {OUT}; run without --summary-only\n")
        return 2
    write_section(README, results)
    sys.stdout.write(f"wrote {README} ({MARK[3:]})\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
