"""Regenerate ``reports/gains/``: the gain-map report of the demo's telemetry, with two studies.

Run from the repository root:

    python sims/gains_report.py --force

1. The demo (``fastscc-ctrl demo``, seed 1): its open-loop telemetry optimised for paper eq. 2
   in the discrete model and in the hybrid model (the paper's), and for the science objective
   (the default), and the maps run in closed loop in the modal simulator on the same
   turbulence: the frame-averaged residual (what the telemetry sees, and what eq. 2
   minimises) and the within-frame residual (what a science image integrates), mean over the
   controlled dark hole.
2. A synthetic case with a known answer: 200 AR(1) modes (poles 0.9-0.999 x SNR 0.01-100, 4,000
   frames, T = 4 ms, tau = 1 ms, unit turbulence variance), whose true residual is known
   exactly (discrete model, paper eq. 1): the summed true residual of the map over the true
   optimum, and the median, 90th-percentile and worst mode, for the default PSD, the
   paper's Welch 256, Welch 1,024, and the hybrid model, all with the frame objective (an
   AR(1) process on frames has no within-frame truth); mean over ``--records`` records.

Without ``--force`` existing report files are kept and the script exits with code 2.
"""

import argparse
import sys

import numpy as np
from fastscc_ctrl.loop import Plant

__all__ = []

OUT = "reports/gains"
TS, TAU = 0.004, 0.001


def demo_models(seed):
    from fastscc_ctrl.demo import DemoConfig, run_demo

    rows, maps = [], {}
    for model, objective in (("discrete", "frame"), ("hybrid", "frame"), ("discrete", "science")):
        res = run_demo(DemoConfig(model=model, objective=objective), seed=seed)
        name = (f"{model}, eq. 2" + (" (default)" if model == "discrete" else "") if objective == "frame"
                else "science objective")
        maps[name] = res.gain_map
        rows.append((name, res.dark_hole_mean(res.residual["optimised"]),
                     res.dark_hole_mean(res.residual_ms["optimised"]),
                     int(np.sum(res.gain_map.switched_off))))
    return rows, maps


def ar1_study(n_records):
    import scipy.signal

    from fastscc_ctrl.gains import rejection_coefficients
    from fastscc_ctrl.margins import margin_limited_gain
    from fastscc_ctrl.optimize import optimize_gains

    n_f = 2000
    f = (np.arange(n_f) + 0.5) * (0.5 / TS) / n_f
    a, b, c = rejection_coefficients(Plant(TS, TAU, "discrete"), f)
    pole, snr = np.meshgrid(1 - np.geomspace(0.1, 0.001, 20), np.geomspace(0.01, 100, 10))
    pole, snr = pole.ravel(), snr.ravel()
    s_phi = 2 * TS * (1 - pole ** 2)[:, None] / np.abs(1 - pole[:, None] * np.exp(-2j * np.pi * f * TS)) ** 2
    s_n = 2 * TS / snr

    def true(g):
        g = np.asarray(g, float)[..., None]
        d = a + 2 * g * b + g * g * c
        return (np.einsum("mk,mgk->mg", s_phi, a / d) + s_n[:, None] * np.sum(g * g * c / d, -1)) * (0.5 / TS) / n_f

    g_hi = min(margin_limited_gain(Plant(TS, TAU, m), 1.0) for m in ("discrete", "hybrid"))
    grid = np.concatenate([[0.0], np.geomspace(1e-4, g_hi, 400)])
    best = true(np.broadcast_to(grid, (pole.size, grid.size))).min(axis=1)
    frame = {"objective": "frame"}
    settings = {"default PSD (multitaper, discrete)": frame,
                "--nperseg 256 (the paper's Welch)": {"nperseg": 256, **frame},
                "--nperseg 1024": {"nperseg": 1024, **frame}, "--model hybrid": {"model": "hybrid", **frame}}
    out = {k: [] for k in settings}
    for rec in range(n_records):
        rng = np.random.default_rng(rec)
        w = rng.standard_normal((12000, pole.size)) * np.sqrt(1 - pole ** 2)
        phi = np.stack([scipy.signal.lfilter([1.0], [1.0, -p], w[:, j]) for j, p in enumerate(pole)], 1)[8000:]
        y = phi + rng.standard_normal(phi.shape) / np.sqrt(snr)
        for name, kw in settings.items():
            kw = dict(kw)
            gm = optimize_gains(y, Plant(TS, TAU, kw.pop("model", "discrete")), **kw)
            r = true(gm.diagnostics["loop_gains"][:, None])[:, 0] / best
            out[name].append((np.sum(r * best) / best.sum(), np.median(r), np.percentile(r, 90), r.max()))
    return {k: np.mean(v, axis=0) for k, v in out.items()}


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=OUT, help=f"report folder (default {OUT}, from the repository root)")
    p.add_argument("--seed", type=int, default=1, help="demo seed (default 1)")
    p.add_argument("--records", type=int, default=3, help="AR(1) records averaged (default 3)")
    p.add_argument("--force", action="store_true")
    a = p.parse_args()
    from fastscc_ctrl.demo import DemoConfig, half_dark_hole
    from fastscc_ctrl.report.gains import REPORT_FILES, write_gains_report
    from fastscc_ctrl.report._files import check_report_dir

    try:
        check_report_dir(a.out, REPORT_FILES, a.force)
    except (FileExistsError, ValueError) as exc:
        from fastscc_ctrl._atomic import OutputExistsError

        if isinstance(exc, OutputExistsError):  # its own text names force=True, for Python callers
            exc = f"{exc.path} exists; pass --force to overwrite it"
        sys.stderr.write(f"sims/gains_report.py: {exc}\n")
        sys.exit(2)
    rows, maps = demo_models(a.seed)
    study = ar1_study(a.records)
    lines = ["## Discrete- and hybrid-optimised maps in the modal simulator", "",
             f"The demo's telemetry (`fastscc-ctrl demo --seed {a.seed}`) optimised in each model; both "
             "maps closed on the same turbulence (modal simulator, 4 sub-samples per frame). "
             "Residual variance per mode, nm², mean over the controlled dark hole:", "",
             "| map optimised for | frame-averaged (telemetry, eq. 2) | within frames (science image) | switched off |",
             "|---|---|---|---|"]
    lines += [f"| {m} | {fr:.3f} | {ms:.3f} | {off} |" for m, fr, ms, off in rows]
    lines += ["", "The discrete model is the one in which eq. 2 is the true frame-averaged residual; the "
              "science image integrates the within-frame residual, which the science objective "
              "minimises (exact in the sampled loop, `fastscc_ctrl.science`): here, where the PSDs are known, it "
              "lowers that residual at a small cost in the frame-averaged one. In the SCC closed loop it loses "
              "(lower gains and worse annular contrast: `reports/synthesis/README.md`, \"Contrast in the SCC closed "
              "loop\"), so the default is eq. 2 in the discrete model.", "",
              "## An AR(1) case against the truth", "",
              f"200 AR(1) modes, poles 0.9-0.999 x SNR 0.01-100, 4,000 frames, T = 4 ms, tau = 1 ms; true "
              f"residual of each map over the true optimum (mean of {a.records} records):", "",
              "| settings | summed residual / optimum | median mode | 90th percentile | worst mode |",
              "|---|---|---|---|---|"]
    lines += [f"| {k} | {v[0]:.3f} | {v[1]:.4f} | {v[2]:.3f} | {v[3]:.2f} |" for k, v in study.items()]
    lines += ["", "The worst modes are slow and faint (< 100 correlation times in the record): the record "
              "holds little of their power, and the switch-off rule keeps them near open loop.", ""]
    cmd = "python sims/gains_report.py" + (" --force" if a.force else "")
    write_gains_report(maps["discrete, eq. 2 (default)"], a.out, force=a.force, command=cmd,
                       extra_lines=lines, frequencies=half_dark_hole(DemoConfig().n_actuators))
    print(f"wrote {a.out}/gains.md")
    for m, fr, ms, off in rows:
        print(f"  {m:28s} map: frame-averaged {fr:.3f} nm^2, within frames {ms:.3f} nm^2, {off} switched off")
    for k, v in study.items():
        print(f"  AR(1) {k}: total {v[0]:.3f}, median {v[1]:.4f}, p90 {v[2]:.3f}, worst {v[3]:.2f}")
