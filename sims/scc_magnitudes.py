"""The SCC closed loop across stars: the map against constant gains at m_H = 0, 1.5, 3 and 5.

Runs ``sims/configs/paper_magnitudes.toml`` (the paper's set-up, default MAP reconstructor, the
optical gain measured by a dither; constant gains 0.2, 0.5 and 1.1, each on the pairs the open-loop
telemetry predicts it helps (``modal_filter = true``), the map from the open-loop
telemetry, the map made with the SCC's photon-noise law and LQG controllers) with only ``star_magnitude``
changed, for seeds 1, 2 and 3, and writes ``reports/closed_loop/magnitudes/``: one
``runs/m<M>_s<seed>.json`` per run (the ``simulate --json`` object), ``README.md`` (the tables
and the checks below, from those files) and ``contrast_vs_magnitude.png``. Refuses to
overwrite without ``--force``; ``--summary-only`` rewrites the README and figure from the runs
already there.

Checks (issue 20's acceptance), each stated with its numbers:

- at m_H = 1.5, 3 and 5 the noise-law map (and, separately, the LQG controllers) has a lower
  annular contrast after 2 s than every constant gain, each seed; at m_H = 0 it is within 3 %
  of the best of them, or better;
- no loop is worse than the open loop (annular contrast);
- the noise law's predicted noise floor of each closed loop within 1 dB of the measured one;
- the measured optical gain within 5 % of the simulator's truth.

Usage::

    python sims/scc_magnitudes.py [--jobs 2] [--force] [--summary-only]

About 1-2 minutes per run (12 runs: 11 minutes with ``--jobs 2`` here).
"""

import argparse
import dataclasses
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

CONFIG = Path("sims") / "configs" / "paper_magnitudes.toml"
OUT = Path("reports") / "closed_loop" / "magnitudes"
MAGNITUDES = (0.0, 1.5, 3.0, 5.0)
SEEDS = (1, 2, 3)
MAP = "optimised_noise_law"
LQG = "lqg"


def _run_name(mag, seed):
    return f"m{mag:g}_s{seed}"


def _one(args):
    """One simulation (in a worker process): its ``simulate --json`` object."""
    mag, seed = args
    from fastscc_ctrl.studies.closed_loop import SimulationConfig, run_simulation

    cfg = SimulationConfig.from_toml(CONFIG)
    cfg = dataclasses.replace(cfg, scc=dataclasses.replace(cfg.scc, star_magnitude=mag))
    return run_simulation(cfg, seed=seed)


def _label(name, filtered=False):
    if name.startswith("g") and name[1:].replace(".", "").isdigit():
        return f"g = {name[1:]}" + (" (filtered)" if filtered else "")
    return {"open_loop": "open loop", "optimised": "map (open-loop telemetry)", MAP: "map with the noise law",
            LQG: "LQG"}.get(name, name)


def summarise(runs):
    """README lines and the checks' outcome from the runs (``{(mag, seed): results}``).

    Parameters
    ----------
    runs : dict

    Returns
    -------
    lines : list of str
    checks : dict
        Each check's name -> bool.
    """
    first = next(iter(runs.values()))
    names = list(first["contrast_dh_annular"])
    consts = [n for n in names if n.startswith("g")]
    filtered = summarise_filtered(runs)
    lines = ["## Annular (G18) 5σ contrast after 2 s", "",
             "| m_H | seed | " + " | ".join(_label(n, filtered) for n in names) + " | noise-law map / best constant "
             "| LQG / best constant |",
             "|---|---|" + "---|" * len(names) + "---|---|"]
    ratio_all = {MAP: {}, LQG: {}}
    worse = []
    for (mag, seed), r in sorted(runs.items()):
        ann = r["contrast_dh_annular"]
        best = min(ann[n] for n in consts)
        ratios = {n: ann[n] / best for n in (MAP, LQG)}
        for n, ratio in ratios.items():
            ratio_all[n].setdefault(mag > 0, []).append(ratio)
        worse += [f"{_label(n, filtered)} at m_H = {mag:g}, seed {seed} ({ann[n] / ann['open_loop']:.3f} x the open loop)"
                  for n in names if ann[n] > ann["open_loop"]]
        cells = [f"**{ann[n]:.3g}**" if n in (MAP, LQG) else f"{ann[n]:.3g}" for n in names]
        lines.append(f"| {mag:g} | {seed} | " + " | ".join(cells) + f" | {ratios[MAP]:.3f} | {ratios[LQG]:.3f} |")
    if filtered:  # the pairs each constant gain drove (the others its modal filter left open)
        lines += ["", "## Pairs each constant gain drives (its modal filter: the others left open)", "",
                  "| m_H | seed | controlled pairs | " + " | ".join(_label(n) for n in consts) + " |",
                  "|---|---|---|" + "---|" * len(consts)]
        for (mag, seed), r in sorted(runs.items()):
            gmap = r["gain_map"]
            total = gmap[consts[0]]["n_controlled"]
            lines.append(f"| {mag:g} | {seed} | {total} | "
                         + " | ".join(str(gmap[n]["n_controlled"] - gmap[n]["n_switched_off"]) for n in consts) + " |")
    lines += ["", "## The sensor: optical gain, reconstructor, noise floor", "",
              "| m_H | seed | optical gain measured | truth | error | effective rank | noise to DM (nm) "
              "| worst predicted/measured noise floor (dB) |", "|---|---|---|---|---|---|---|---|"]
    ok_og, ok_noise = True, True
    worst_og, worst_db = 0.0, 0.0
    for (mag, seed), r in sorted(runs.items()):
        og = r["optical_gain"]
        cal = r["calibration"]
        law = r["noise_law"] or {}
        dbs = [v["db"] for n, v in law.items() if n not in ("open_loop", "map_prediction") and isinstance(v, dict)]
        db = max(dbs, key=abs) if dbs else float("nan")
        worst_og = max(worst_og, abs(og["relative_error"]))
        worst_db = max(worst_db, abs(db))
        ok_og &= abs(og["relative_error"]) <= 0.05
        ok_noise &= abs(db) <= 1.0
        lines.append(f"| {mag:g} | {seed} | {og['measured']:.3f} ± {og['measured_error']:.3f} | "
                     f"{og['truth']:.3f} ± {og['truth_error']:.3f} | {100 * og['relative_error']:+.1f} % | "
                     f"{cal['effective_rank']:.0f} | {cal['noise_to_dm_nm']:.3g} | {db:+.2f} |")
    def span(values):
        return f"{min(values):.3f}-{max(values):.3f} x the best constant gain" if values else "no runs"

    checks = {}
    for n in (MAP, LQG):
        faint, bright = ratio_all[n].get(True, []), ratio_all[n].get(False, [])
        checks[f"{_label(n)} beats every {'filtered ' if filtered else ''}constant gain at m_H > 0 ({span(faint)})"] = (
            bool(faint) and max(faint) < 1)
        checks[f"{_label(n)} within 3 % of the best constant gain at m_H = 0 ({span(bright)})"] = (
            bool(bright) and max(bright) <= 1.03)
    checks["no loop worse than the open loop" + (f" (worse: {'; '.join(worse)})" if worse else "")] = not worse
    checks[f"closed-loop noise floor predicted within 1 dB (largest miss {worst_db:.2f} dB)"] = ok_noise
    checks[f"optical gain within 5 % of the truth (largest error {100 * worst_og:.1f} %)"] = ok_og
    lines += ["", "The noise floor column is the closed loops' worst; the open-loop telemetry's row matches by "
              "construction (the law's coupling is calibrated on it, `AffineNoise.calibrated`).", ""]
    return lines, checks


def summarise_filtered(runs):
    """Whether the runs' constant gains ran with their modal filter."""
    return bool(next(iter(runs.values()))["config"].get("modal_filter"))


def figure(runs, path):
    """Annular contrast against m_H, each loop's mean over the seeds with its range."""
    from matplotlib.figure import Figure

    first = next(iter(runs.values()))
    names = list(first["contrast_dh_annular"])
    mags = sorted({m for m, _ in runs})
    fig = Figure(figsize=(7.5, 4.8), layout="constrained")
    ax = fig.subplots()
    for i, n in enumerate(names):
        vals = np.array([[runs[m, s]["contrast_dh_annular"][n] for s in SEEDS if (m, s) in runs] for m in mags])
        mean = vals.mean(axis=1)
        ax.errorbar(np.array(mags) + 0.04 * (i - len(names) / 2), mean,
                    yerr=[mean - vals.min(axis=1), vals.max(axis=1) - mean], marker="o", capsize=3,
                    lw=2.5 if n in (MAP, LQG) else 1.2,
                    color={MAP: "k", LQG: "0.45"}.get(n, f"C{i}"), label=_label(n, summarise_filtered(runs)))
    ax.set_yscale("log")
    ax.set_xlabel("star magnitude m_H")
    ax.set_ylabel("annular 5σ contrast after 2 s")
    ax.set_title("SCC closed loop across stars (mean over seeds, bars: range)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)


def write_report(out, runs):
    from fastscc_ctrl._atomic import atomic_path

    lines, checks = summarise(runs)
    head = ["# The SCC closed loop across stars", "",
            "Made by `python sims/scc_magnitudes.py` from `sims/configs/paper_magnitudes.toml` (the paper's set-up, "
            "default MAP reconstructor, optical gain measured by a dither) with only `star_magnitude` changed, seeds "
            + ", ".join(str(s) for s in SEEDS) + "; each run's `simulate --json` object is in `runs/`. The maps "
            "are made from the open-loop telemetry only (the plain one, and the one made for the photon noise its "
            "own loop will have, `noise_law = true`)."]
    if next(iter(runs.values()))["config"].get("noise_law_dimmed"):
        head[-1] += (" The law's floor (the reference's and the leak's photon noise) is dimmed by the measured optical "
                     "gain, as the star's coherent light is under the atmosphere (`noise_law_dimmed = true`).")
    if summarise_filtered(runs):
        head[-1] += (" Each constant gain runs with its modal filter (`modal_filter = true`: on the pairs where "
                     "`fastscc-ctrl gains --constant G` predicts from the open-loop telemetry, with the noise law, "
                     "that it lowers the residual, static part included; 0 on the others), so that no loop is left "
                     "to amplify noise on pairs the SCC cannot see: there an integrator rejects nothing and injects "
                     "about g sigma^2 / 2 of noise whatever the reconstructor's shrinkage.")
    head += ["", "## Checks", ""]
    head += [f"- {name}: **{'yes' if ok else 'no'}**" for name, ok in checks.items()]
    head += ["", "![contrast vs magnitude](contrast_vs_magnitude.png)", ""]
    figure(runs, out / "contrast_vs_magnitude.png")
    with atomic_path(out / "README.md", force=True) as tmp:
        tmp.write_text("\n".join(head + lines) + "\n")
    return checks


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(OUT), help="report folder")
    p.add_argument("--jobs", type=int, default=1, help="runs at once (one BLAS thread each), >= 1")
    p.add_argument("--force", action="store_true", help="overwrite an existing report")
    p.add_argument("--summary-only", action="store_true", help="rewrite README and figure from runs/")
    args = p.parse_args(argv)
    if args.jobs < 1:
        print(f"--jobs must be an integer >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    out = Path(args.out)
    runs_dir = out / "runs"
    todo = [(m, s) for m in MAGNITUDES for s in SEEDS]
    if not args.summary_only:
        if runs_dir.exists() and any(runs_dir.iterdir()) and not args.force:
            print(f"--out {out}: runs/ exists; pass --force to overwrite", file=sys.stderr)
            return 2
        runs_dir.mkdir(parents=True, exist_ok=True)
        from fastscc_ctrl._atomic import atomic_path

        if args.jobs > 1:  # the runs share the cores; one run alone shares its frames among them
            os.environ["OMP_NUM_THREADS"] = "1"
        with ProcessPoolExecutor(args.jobs) as pool:
            for key, res in zip(todo, pool.map(_one, todo)):
                with atomic_path(runs_dir / f"{_run_name(*key)}.json", force=True) as tmp:
                    tmp.write_text(json.dumps(res, indent=1) + "\n")
    runs = {}
    for m, s in todo:
        f = runs_dir / f"{_run_name(m, s)}.json"
        if f.exists():
            runs[m, s] = json.loads(f.read_text())
    if not runs:
        print(f"--out {out}: no runs in {runs_dir}", file=sys.stderr)
        return 2
    checks = write_report(out, runs)
    for name, ok in checks.items():
        print(f"{'yes' if ok else 'no '}  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
