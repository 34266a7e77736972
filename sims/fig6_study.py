"""Figure 6 across stars and atmospheres: where the package's advice beats every constant gain.

Runs ``fastscc-ctrl sweep simulate`` over m_H in {0, 1.5, 3, 4.5, 6}, 3 seeds, for the paper's
frozen flow (``sims/configs/fig6.toml``) and the extreme-AO residual (``sims/configs/fig6_xao.toml``):
every run has, on the same atmosphere and noise, the open loop, the constant gains 0.2, 0.5 and
1.1, the map from the open-loop telemetry (and the one made with the SCC's photon-noise law),
LQG from the open-loop telemetry, adaptive gains from g = 0.2, and the map and LQG from the
g = 1.1 closed-loop record. The best constant gain is chosen afterwards, per seed, with
hindsight. The sweeps' folders (resumable: a rerun skips the runs done) go to ``--work``; the
report's table, ``fig6.parquet`` (one row per atmosphere, magnitude, seed and loop), its
figures and README.md to ``--out``, redrawn from that table alone by ``--summary-only``.

Usage::

    python sims/fig6_study.py [--quick] [--workers N | --scheduler ADDR] [--out reports/fig6]
                              [--work build/fig6] [--force] [--rerun] [--summary-only]
                              [--magnitudes M1,M2] [--seeds N]

``--quick``: the quick configuration (32-px pupil, 384 + 256 frames, one sub-step per frame as in
fig6.toml) at m_H = 0 and 3, one seed, into ``build/fig6_quick`` (a smoke run of the pipeline, a
minute or two).
"""

import argparse
import json
import os
import re
import sys
from pathlib import Path

import numpy as np

from fastscc_ctrl._atomic import atomic_path, check_writable
from fastscc_ctrl.cli import main as cli_main

HERE = Path(__file__).resolve().parent
CONFIGS = {"frozen": HERE / "configs" / "fig6.toml", "xao": HERE / "configs" / "fig6_xao.toml"}
MAGNITUDES = (0.0, 1.5, 3.0, 4.5, 6.0)
SEEDS = 3
CONSTANTS = ("g0.2", "g0.5", "g1.1")
#: The package's advice from open-loop telemetry, then the others, as the report names them.
ADVICE = ("optimised", "optimised_noise_law", "lqg")
LOOPS = ("open_loop",) + CONSTANTS + ADVICE + ("adaptive", "optimised_closed_loop", "lqg_closed_loop")
LABELS = {"open_loop": "open loop", "g0.2": "g = 0.2", "g0.5": "g = 0.5", "g1.1": "g = 1.1", "hindsight": "best constant (hindsight)",
          "optimised": "map (open-loop telemetry)", "optimised_noise_law": "map with the noise law",
          "lqg": "LQG (open-loop telemetry)", "adaptive": "adaptive gains from g = 0.2",
          "optimised_closed_loop": "map (g = 1.1 record)", "lqg_closed_loop": "LQG (g = 1.1 record)"}
METRICS = {"annular": "contrast_dh_annular", "floor_fitted": "contrast_dh_floor_fitted", "full_dh": "contrast_dh",
           "inner": "contrast_inner", "outer": "contrast_outer", "measured_residual": "measured_residual"}
#: Loops left out of the noise check: the open loop (the law is calibrated on it), the hindsight rows, and the
#: adaptive loop (its gains changed during the record; the check takes one loop model per record).
NO_NOISE_CHECK = ("open_loop", "hindsight", "adaptive")
TABLE = "fig6.parquet"
FILES = ("README.md", TABLE, "contrast_vs_magnitude.png", "ratio_to_best_constant.png", "snr_regime.png")


def _quick_configs(work):
    """The quick configuration with fig6's loops and its one sub-step per frame, frozen and XAO
    (written into ``work``)."""
    quick = (HERE / "configs" / "quick.toml").read_text()
    quick = re.sub(r"^substeps = \d+$", "substeps = 1", quick, count=1, flags=re.M)
    quick = quick.replace("[loop]\n", "[loop]\nclosed_loop_map = true\nlqg = true\nnoise_law = true\n"
                                      "adaptive_blocks = 2\ncompare_models = false\n", 1)
    quick = quick.replace("gains = [0.2, 1.1]", "gains = [0.2, 0.5, 1.1]")
    xao = CONFIGS["xao"].read_text()
    atm = xao[xao.index("\n[atmosphere]\n") + 1:]
    work.mkdir(parents=True, exist_ok=True)
    out = {"frozen": work / "quick.toml", "xao": work / "quick_xao.toml"}
    out["frozen"].write_text(quick)
    out["xao"].write_text(quick.rstrip() + "\n\n" + atm)
    return out


def run_sweeps(configs, magnitudes, seeds, work, workers, scheduler, rerun):
    """One ``fastscc-ctrl sweep simulate`` per atmosphere (``rerun``: its ``--force``); the exit codes."""
    codes = {}
    for atm, cfg in configs.items():
        argv = ["sweep", "simulate", str(cfg), "--grid", "star_magnitude=" + ",".join(f"{m:g}" for m in magnitudes),
                "--seeds", str(seeds), "--out", str(work / atm)]
        argv += ["--scheduler", scheduler] if scheduler else ["--workers", str(workers)]
        print(f"fig6: sweep of {atm} ({len(magnitudes)} magnitudes x {seeds} seeds) -> {work / atm}", file=sys.stderr,
              flush=True)
        codes[atm] = cli_main(argv + (["--force"] if rerun else []))
    return codes


def reduce_sweeps(work, atmospheres, magnitudes, seeds):
    """The sweeps' tables -> one long table: a row per atmosphere, magnitude, seed and loop
    (of the grid asked for: a sweep's folder also holds the runs of earlier grids)."""
    import pandas as pd

    rows = []
    for atm in atmospheres:
        t = pd.read_parquet(work / atm / "results.parquet")
        for _, r in t.iterrows():
            if isinstance(r.get("error"), str) and r["error"]:
                continue
            if float(r["star_magnitude"]) not in magnitudes or not 1 <= int(r["seed"]) <= seeds:
                continue
            # the sweep's table holds a run's lists as JSON text
            radius = json.loads(r["snr_regime.radius"]) if isinstance(r.get("snr_regime.radius"), str) else None
            run = {"atmosphere": atm, "star_magnitude": float(r["star_magnitude"]), "seed": int(r["seed"]),
                   "wall_s": float(r["wall_s"]), "optical_gain_measured": float(r["optical_gain.measured"]),
                   "optical_gain_truth": float(r["optical_gain.truth"])}
            for loop in LOOPS:
                row = dict(run, loop=loop)
                for key, col in METRICS.items():
                    row[key] = float(r[f"{col}.{loop}"])
                for part in ("predicted", "measured", "db"):
                    col = f"noise_law.{loop}.{part}"
                    row[f"noise_{part}"] = float(r[col]) if col in r and r[col] is not None else float("nan")
                col = f"snr_regime.{loop}"
                if radius is not None and isinstance(r.get(col), str):
                    row["snr_radius"] = [float(x) for x in radius]
                    row["snr"] = [float(x) for x in json.loads(r[col])]
                rows.append(row)
    return pd.DataFrame(rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="the quick configuration, m_H = 0 and 3, one seed")
    p.add_argument("--workers", type=int, default=2, help="local dask workers (0: serial in this process)")
    p.add_argument("--scheduler", default=None, help="address of a running dask scheduler (tcp://host:port)")
    p.add_argument("--out", default=None, help="report folder (default reports/fig6; build/fig6_quick/report with --quick)")
    p.add_argument("--work", default=None, help="the sweeps' folders (default build/fig6, build/fig6_quick)")
    p.add_argument("--force", action="store_true", help="overwrite the report (the runs done are kept: a rerun "
                   "adds the missing ones)")
    p.add_argument("--rerun", action="store_true", help="rerun the runs already done in --work")
    p.add_argument("--summary-only", action="store_true", help="redraw the report from its fig6.parquet")
    p.add_argument("--magnitudes", default=None, help="comma-separated m_H (default 0,1.5,3,4.5,6; 0,3 with --quick)")
    p.add_argument("--seeds", type=int, default=None, help="seeds 1..N per point (default 3; 1 with --quick)")
    args = p.parse_args(argv)
    if args.workers < 0:
        print(f"--workers must be an integer >= 0, got {args.workers}", file=sys.stderr)
        return 2
    if args.seeds is not None and args.seeds < 1:
        print(f"--seeds must be an integer >= 1, got {args.seeds}", file=sys.stderr)
        return 2
    seeds = args.seeds or (1 if args.quick else SEEDS)
    work = Path(args.work or ("build/fig6_quick" if args.quick else "build/fig6"))
    out = Path(args.out or ("build/fig6_quick/report" if args.quick else "reports/fig6"))
    try:
        mags = tuple(float(x) for x in args.magnitudes.split(",")) if args.magnitudes else (
            (0.0, 3.0) if args.quick else MAGNITUDES)
    except ValueError:
        print(f"--magnitudes must be comma-separated numbers, got {args.magnitudes!r}", file=sys.stderr)
        return 2
    if not args.summary_only:
        if not args.force:
            try:
                for name in FILES:
                    check_writable(out / name, False)
            except (FileExistsError, ValueError) as exc:
                print(f"{exc} (use --force)", file=sys.stderr)
                return 2
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        configs = _quick_configs(work) if args.quick else CONFIGS
        codes = run_sweeps(configs, mags, seeds, work, args.workers, args.scheduler, args.rerun)
        if any(c == 2 for c in codes.values()):
            return 2
        table = reduce_sweeps(work, configs, mags, seeds)
        table["command"] = "python sims/fig6_study.py" + (" --quick" if args.quick else "") + (
            f" --magnitudes {args.magnitudes}" if args.magnitudes else "") + (f" --seeds {args.seeds}" if args.seeds else "")
        with atomic_path(out / TABLE, force=True) as tmp:
            table.to_parquet(tmp, index=False)
    import pandas as pd

    if not (out / TABLE).is_file():
        print(f"--summary-only: no {out / TABLE}; run the study first", file=sys.stderr)
        return 2
    table = pd.read_parquet(out / TABLE)
    write_report(table.drop(columns="command"), out, str(table["command"].iloc[0]))
    print(f"fig6: wrote {out / 'README.md'}", file=sys.stderr)
    return 0


# --- the report ---------------------------------------------------------------------------

def with_hindsight(table):
    """Add, per atmosphere, magnitude and seed, the rows of the best constant gain in each metric
    (chosen with hindsight: the constant of the lowest value) as loop ``hindsight``."""
    import pandas as pd

    keys = ["atmosphere", "star_magnitude", "seed"]
    const = table[table["loop"].isin(CONSTANTS)]
    best = []
    for _, g in const.groupby(keys):
        row = g.iloc[0].to_dict()
        row["loop"] = "hindsight"
        for m in METRICS:
            row[m] = float(g[m].min())
        row["hindsight_gain"] = g.loc[g["annular"].idxmin(), "loop"]
        best.append(row)
    return pd.concat([table, pd.DataFrame(best)], ignore_index=True)


def ratios(table, metric="annular"):
    """Each loop's ``metric`` over the hindsight constant's, per atmosphere, magnitude and seed."""
    keys = ["atmosphere", "star_magnitude", "seed"]
    base = table[table["loop"] == "hindsight"].set_index(keys)[metric]
    t = table[table["loop"] != "hindsight"].copy()
    t["ratio"] = t[metric].to_numpy() / base.loc[list(zip(*(t[k] for k in keys)))].to_numpy()
    return t


def _verdicts(r):
    """Per atmosphere and magnitude: which open-loop advice beats the hindsight constant on every
    seed (m_H >= 1.5) or stays within 3 % of it (m_H = 0)."""
    out = []
    for (atm, m), g in r[r["loop"].isin(ADVICE)].groupby(["atmosphere", "star_magnitude"]):
        worst = g.groupby("loop")["ratio"].max()
        best_loop = worst.idxmin()
        bound = 1.03 if m == 0 else 1.0
        out.append({"atmosphere": atm, "star_magnitude": m, "best": best_loop, "worst_ratio": float(worst[best_loop]),
                    "pass": bool(worst[best_loop] < bound if m > 0 else worst[best_loop] <= bound), "bound": bound,
                    "by_loop": {k: float(v) for k, v in worst.items()}})
    return out


def write_report(table, out, command):
    """README.md and the figures, from the long table alone."""
    from fastscc_ctrl.report._files import save_figure

    t = with_hindsight(table)
    r = ratios(t)
    verdicts = _verdicts(r)
    atms = sorted(t["atmosphere"].unique(), key=lambda a: list(CONFIGS).index(a) if a in CONFIGS else 9)
    mags = sorted(t["star_magnitude"].unique())
    seeds = sorted(t["seed"].unique())
    with atomic_path(out / "contrast_vs_magnitude.png", force=True) as tmp:
        save_figure(_contrast_figure(t, atms), tmp)
    with atomic_path(out / "ratio_to_best_constant.png", force=True) as tmp:
        save_figure(_ratio_figure(r, atms), tmp)
    with atomic_path(out / "snr_regime.png", force=True) as tmp:
        save_figure(_snr_figure(t, atms), tmp)
    lines = ["# Figure 6 across stars and atmospheres", "",
             f"Made by `{command}` (`fastscc-ctrl sweep simulate` of `sims/configs/fig6.toml` and "
             "`sims/configs/fig6_xao.toml` over `star_magnitude`; every number below comes from "
             f"[`{TABLE}`]({TABLE}), which `--summary-only` redraws the report from). Atmospheres: "
             + ", ".join(atms) + f"; m_H = {', '.join(f'{m:g}' for m in mags)}; seeds {', '.join(map(str, seeds))}. "
             "Every run has its loops on the same atmosphere and noise; the best constant gain of {0.2, 0.5, 1.1} "
             "is chosen per seed afterwards (hindsight). Contrast: 5σ after 2 s, annular (G18) unless named.", "",
             "## Checks", ""]
    for v in verdicts:
        cond = "within 3 % of" if v["star_magnitude"] == 0 else "below"
        lines.append(f"- {v['atmosphere']}, m_H = {v['star_magnitude']:g}: the best open-loop advice, "
                     f"{LABELS[v['best']]}, is at worst {v['worst_ratio']:.3f} x the hindsight constant over the seeds "
                     f"({cond} it on every seed: **{'yes' if v['pass'] else 'no'}**; "
                     + ", ".join(f"{LABELS[k]} {x:.3f}" for k, x in v["by_loop"].items()) + ").")
    lines += ["", "![contrast against magnitude](contrast_vs_magnitude.png)", "",
              "![ratio to the best constant gain](ratio_to_best_constant.png)", ""]
    lines += _ratio_tables(r, atms, mags)
    lines += _contrast_tables(t, atms, mags)
    lines += _answers(r, t, atms, mags)
    lines += _noise_tables(t, atms, mags)
    lines += _snr_tables(t, atms, mags)
    wall = t.drop_duplicates(["atmosphere", "star_magnitude", "seed"])
    lines += ["## Run time", "",
              f"{len(wall)} runs, {wall['wall_s'].sum() / 60:.1f} min of run wall time in all (the sweeps ran them "
              "in parallel on the workers); per run " + ", ".join(
                  f"{a}: {wall[wall['atmosphere'] == a]['wall_s'].mean():.0f} s" for a in atms) + " on average.", ""]
    with atomic_path(out / "README.md", force=True) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def _e(x):
    return f"{x:.3g}"


def _ratio_tables(r, atms, mags):
    loops = [x for x in LOOPS if x not in ("open_loop",) + CONSTANTS]
    lines = ["## Ratio to the best constant gain (annular contrast)", "",
             "Per seed, the loop's annular contrast over the hindsight constant's; min-max over the seeds "
             "(below 1: the loop beats every constant gain on every seed).", ""]
    for atm in atms:
        lines += [f"### {atm}", "", "| m_H | best constant | " + " | ".join(LABELS[x] for x in loops) + " |",
                  "|---" * (len(loops) + 2) + "|"]
        for m in mags:
            g = r[(r["atmosphere"] == atm) & (r["star_magnitude"] == m)]
            cells = []
            for x in loops:
                v = g[g["loop"] == x]["ratio"]
                cells.append(f"{v.min():.3f}-{v.max():.3f}" if v.size else "")
            lines.append(f"| {m:g} | {_hindsight_words(r, atm, m)} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _hindsight_words(r, atm, m):
    g = r[(r["atmosphere"] == atm) & (r["star_magnitude"] == m) & r["loop"].isin(CONSTANTS)]
    best = g.loc[g.groupby("seed")["annular"].idxmin(), "loop"]
    return ", ".join(sorted(set(best), key=CONSTANTS.index))


def _contrast_tables(t, atms, mags):
    lines = ["## Contrast after 2 s (mean over the seeds)", ""]
    for metric, words in (("annular", "annular (G18)"), ("floor_fitted", "floor-fitted"), ("full_dh", "full dark hole"),
                          ("inner", "inner dark hole"), ("outer", "outer dark hole")):
        lines += [f"### {words}", "", "| atmosphere | m_H | " + " | ".join(LABELS[x] for x in LOOPS) + " |",
                  "|---" * (len(LOOPS) + 2) + "|"]
        for atm in atms:
            for m in mags:
                g = t[(t["atmosphere"] == atm) & (t["star_magnitude"] == m)].groupby("loop")[metric].mean()
                lines.append(f"| {atm} | {m:g} | " + " | ".join(_e(g[x]) for x in LOOPS) + " |")
        lines.append("")
    return lines


def _answers(r, t, atms, mags):
    """Where each controller beats every constant gain, by how much, and the evidence where not."""
    loops = [x for x in LOOPS if x not in ("open_loop",) + CONSTANTS]
    lines = ["## Where each controller beats every constant gain", "",
             "Per controller and atmosphere: the magnitudes where it beats the hindsight constant on every seed "
             "(median ratio), and where it does not, the evidence: its worst ratio, the open-loop SNR of the "
             "outer dark hole (atmosphere over noise variance, 10-16 λ/D; below 1 the loop mostly sees noise) and "
             "the noise-law map's worst closed-loop noise prediction there (dB, predicted over measured).", "",
             "| controller | atmosphere | beats every constant at m_H (median ratio) | does not at m_H: worst ratio; outer SNR; noise miss |",
             "|---|---|---|---|"]
    for x in loops:
        for atm in atms:
            wins, losses = [], []
            for m in mags:
                g = r[(r["atmosphere"] == atm) & (r["star_magnitude"] == m) & (r["loop"] == x)]
                if not g.size:
                    continue
                if (g["ratio"] < 1).all():
                    wins.append(f"{m:g} ({g['ratio'].median():.2f})")
                else:
                    snr = _outer_snr(t, atm, m)
                    tt = t[(t["atmosphere"] == atm) & (t["star_magnitude"] == m) & ~t["loop"].isin(NO_NOISE_CHECK)]
                    miss = np.nanmax(np.abs(tt["noise_db"].to_numpy())) if tt["noise_db"].notna().any() else float("nan")
                    losses.append(f"{m:g}: {g['ratio'].max():.2f}; {snr:.2f}; {miss:.1f} dB")
            lines.append(f"| {LABELS[x]} | {atm} | {', '.join(wins) or 'none'} | {'; '.join(losses) or '-'} |")
    lines.append("")
    return lines


def _outer_snr(t, atm, m):
    g = t[(t["atmosphere"] == atm) & (t["star_magnitude"] == m) & (t["loop"] == "open_loop")]
    vals = []
    for _, row in g.iterrows():
        if isinstance(row.get("snr"), (list, np.ndarray)) and len(row["snr"]):
            rad, snr = np.asarray(row["snr_radius"]), np.asarray(row["snr"])
            sel = (rad >= 10) & (rad <= 16)
            vals.append(float(np.mean(snr[sel])) if sel.any() else float("nan"))
    return float(np.mean(vals)) if vals else float("nan")


def _noise_tables(t, atms, mags):
    lines = ["## Predicted against measured closed-loop noise", "",
             "The SCC's photon-noise law, calibrated on each run's open-loop telemetry, predicts each loop's noise "
             "from its record (`noise_law` of `simulate --json`); the worst |predicted / measured| over the closed "
             "loops (the adaptive one apart: its gains changed during the record) and seeds, in dB.", "", "| atmosphere | " + " | ".join(f"m_H = {m:g}" for m in mags) + " |",
             "|---" * (len(mags) + 1) + "|"]
    for atm in atms:
        cells = []
        for m in mags:
            g = t[(t["atmosphere"] == atm) & (t["star_magnitude"] == m) & ~t["loop"].isin(NO_NOISE_CHECK)]
            cells.append(f"{np.nanmax(np.abs(g['noise_db'])):.2f}" if g["noise_db"].notna().any() else "")
        lines.append(f"| {atm} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines


def _snr_tables(t, atms, mags):
    lines = ["## The SNR regime per radius", "",
             "The open loop's atmosphere over noise variance per 1 λ/D bin of the pairs' radius (mean over the seeds; "
             "`snr_regime` of `simulate --json`); above 1 a loop sees its speckles, below 1 mostly its noise.", "",
             "![SNR regime](snr_regime.png)", ""]
    for atm in atms:
        g0 = t[(t["atmosphere"] == atm) & (t["loop"] == "open_loop")]
        if "snr_radius" not in g0 or not g0["snr_radius"].notna().any():
            continue
        rad = np.asarray(g0["snr_radius"].iloc[0])
        pick = [i for i, x in enumerate(rad) if x in (5.5, 7.5, 10.5, 13.5, 15.5, 18.5, 21.5)]
        lines += [f"### {atm}", "", "| m_H | " + " | ".join(f"{rad[i]:g} λ/D" for i in pick) + " |",
                  "|---" * (len(pick) + 1) + "|"]
        for m in mags:
            rows = np.array([np.asarray(x) for x in g0[g0["star_magnitude"] == m]["snr"]])
            mean = rows.mean(axis=0)
            lines.append(f"| {m:g} | " + " | ".join(f"{mean[i]:.2f}" for i in pick) + " |")
        lines.append("")
    return lines


def _contrast_figure(t, atms):
    from matplotlib.figure import Figure

    shown = ("open_loop", "hindsight", "g0.2", "g1.1", "optimised", "lqg", "adaptive", "optimised_closed_loop")
    styles = {"open_loop": ("0.4", "--"), "hindsight": ("k", "-"), "g0.2": ("C0", ":"), "g1.1": ("C1", ":"),
              "optimised": ("C2", "-"), "lqg": ("crimson", "-"), "adaptive": ("darkorange", "-."),
              "optimised_closed_loop": ("C9", "-.")}
    fig = Figure(figsize=(15, 4.3 * len(atms) + 1.2), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(atms), 3, squeeze=False))
    for i, atm in enumerate(atms):
        for j, (metric, words) in enumerate((("annular", "annular (G18)"), ("floor_fitted", "floor-fitted"),
                                             ("full_dh", "full dark hole"))):
            ax = axes[i, j]
            for x in shown:
                g = t[(t["atmosphere"] == atm) & (t["loop"] == x)].groupby("star_magnitude")[metric]
                mean, std = g.mean(), g.std().fillna(0.0)
                col, ls = styles[x]
                ax.errorbar(mean.index, mean.to_numpy(), yerr=std.to_numpy(), color=col, ls=ls, marker="o", ms=3,
                            capsize=2, label=LABELS[x])
            ax.set_yscale("log")
            ax.set_xlabel("star magnitude m_H")
            ax.set_ylabel("5σ contrast after 2 s")
            ax.set_title(f"{atm}: {words}")
            ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=9)
    return fig


def _ratio_figure(r, atms):
    from matplotlib.figure import Figure

    shown = ("optimised", "optimised_noise_law", "lqg", "adaptive", "optimised_closed_loop", "lqg_closed_loop")
    colors = {"optimised": "C2", "optimised_noise_law": "teal", "lqg": "crimson", "adaptive": "darkorange",
              "optimised_closed_loop": "C9", "lqg_closed_loop": "darkviolet"}
    fig = Figure(figsize=(7 * len(atms), 5.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(atms), squeeze=False)[0])
    for ax, atm in zip(axes, atms):
        for k, x in enumerate(shown):
            g = r[(r["atmosphere"] == atm) & (r["loop"] == x)]
            off = (k - len(shown) / 2) * 0.06
            ax.plot(g["star_magnitude"] + off, g["ratio"], "o", color=colors[x], ms=3, alpha=0.6)
            med = g.groupby("star_magnitude")["ratio"].median()
            ax.plot(med.index + off, med.to_numpy(), "-", color=colors[x], label=f"{LABELS[x]} (median; dots: seeds)")
        ax.axhline(1.0, color="k", lw=1)
        ax.axhline(1.03, color="k", lw=0.8, ls=":", label="1.03 (the m_H = 0 tolerance)")
        ax.set_yscale("log")  # the adaptive loop's 2x and the controllers' 0.7x on one axis
        ticks = [0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0, 2.5, 3.0]
        lo, hi = ax.get_ylim()
        ax.set_yticks([x for x in ticks if lo <= x <= hi], [f"{x:g}" for x in ticks if lo <= x <= hi])
        ax.minorticks_off()
        ax.set_xlabel("star magnitude m_H")
        ax.set_ylabel("annular contrast / best constant gain's")
        ax.set_title(f"{atm}: against the hindsight constant, per seed")
        ax.grid(True, alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    return fig


def _snr_figure(t, atms):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7 * len(atms), 4.5), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(atms), squeeze=False)[0])
    for ax, atm in zip(axes, atms):
        g0 = t[(t["atmosphere"] == atm) & (t["loop"] == "open_loop")]
        for k, (m, g) in enumerate(g0.groupby("star_magnitude")):
            if not g["snr"].notna().any():
                continue
            mean = np.array([np.asarray(x) for x in g["snr"]]).mean(axis=0)
            # an estimate <= 0 (the noise's estimate above the record's power) has no place on a log axis
            ax.semilogy(np.asarray(g["snr_radius"].iloc[0]), np.where(mean > 0, mean, np.nan), marker="o", ms=3,
                        color=f"C{k}", label=f"m_H = {m:g}")
        ax.axhline(1.0, color="k", lw=0.8, ls=":")
        ax.set_xlabel("pair radius (λ/D)")
        ax.set_ylabel("open-loop atmosphere / noise variance")
        ax.set_title(f"{atm}: SNR regime of the open-loop telemetry (mean over the seeds)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    return fig


if __name__ == "__main__":
    sys.exit(main())
