"""Regenerate ``reports/estimators/``: which PSD estimator the package uses by default, and why.

Run from the repository root:

    python sims/estimator_study.py --force

A case whose answer is known: 100 AR(1) frame sequences (poles 0.9-0.999 x SNR 0.01-100, unit
variance, white measurement noise), T = 4 ms, tau = 1 ms, open loop. The true frame-averaged
residual of any controller C is R = integral_0^{f_n} [S_phi |H_rej|^2 + S_n |H_n|^2] df in the
discrete model (exact for the sampled loop; S_phi = 2 T (1 - p^2) / |1 - p z^-1|^2, S_n = 2 T r),
evaluated on a fine midpoint grid. Each estimator's spectra go through the package's one
pipeline (``fastscc_ctrl.spectra``) into (a) the integrator gain minimising paper eq. 2 and (b)
the synthesised controller (``fastscc_ctrl.synthesis.synthesize``, order 8, modulus margin 0.5),
and both are scored by R against the best integrator chosen with the true spectra: summed over
the modes and the worst mode, mean of ``--records`` records. Record lengths: 4,000 frames (a
telemetry file), 2,048 (an adaptive block, ``AdaptiveConfig``'s default) and 512 (the SCC
adaptive scenario's block).

Without ``--force`` an existing report is kept and the script exits with code 2.
"""

import argparse
import sys
import time

import numpy as np
import scipy.signal

from fastscc_ctrl import Integrator, LoopModel, Plant
from fastscc_ctrl._atomic import OutputExistsError
from fastscc_ctrl.gains import minimize_cost, rejection_coefficients
from fastscc_ctrl.identify import fit_ar_noise
from fastscc_ctrl.limits import ar1_limit, kalman_controller
from fastscc_ctrl.margins import margin_limited_gain
from fastscc_ctrl.report._files import check_report_dir, staged_dir
from fastscc_ctrl.science import spectra_from_telemetry
from fastscc_ctrl.spectra import DEFAULT_ESTIMATOR, Estimator, open_loop_spectrum
from fastscc_ctrl.synthesis import SynthesisSpec, synthesize

__all__ = []

PLANT = Plant(0.004, 0.001)
N_FREQ = 4000
LENGTHS = (4000, 2048, 512)
ESTIMATORS = {"multitaper, 3 tapers (default)": DEFAULT_ESTIMATOR, "Welch 128": Estimator(128),
              "Welch 256 (the paper's)": Estimator(256), "Welch 1024": Estimator(1024)}
SPEC = SynthesisSpec(8, 0.5)
ML_ROW = "maximum-likelihood AR(1) + noise, its Kalman controller (in the synthesised columns)"


def _case():
    pole = np.repeat(1 - np.geomspace(0.1, 0.001, 10), 10)
    snr = np.tile(np.geomspace(0.01, 100, 10), 10)
    f = (np.arange(N_FREQ) + 0.5) * PLANT.nyquist_hz / N_FREQ
    zinv = PLANT.zinv(f)
    s_phi = 2 * PLANT.ts * (1 - pole[:, None] ** 2) / np.abs(1 - pole[:, None] * zinv) ** 2
    return pole, 1 / snr, f, s_phi


def _true_residual(ctrl, f, s_phi, r):
    loop = LoopModel(PLANT, ctrl)
    df = f[1] - f[0]
    return (np.sum(s_phi * np.abs(loop.h_rej(f)) ** 2, axis=1)
            + 2 * PLANT.ts * r * np.sum(np.abs(loop.h_n(f)) ** 2, axis=1)) * df


def run(records):
    """The table {(frames, estimator): (integrator summed, worst, synthesis summed, worst, integrator
    summed over the limit, synthesis summed over the limit)} and the best integrator's summed
    residual over the limit."""
    pole, r, f, s_phi = _case()
    g_hi = min(margin_limited_gain(PLANT.with_model(m), 1.0) for m in ("discrete", "hybrid"))
    grid = np.geomspace(1e-4, g_hi, 300)
    best = np.min([_true_residual(Integrator(np.full(pole.size, g)), f, s_phi, r) for g in grid], axis=0)
    limit = ar1_limit(PLANT, pole, 1 - pole ** 2, r)  # the smallest residual of any causal controller
    out = {}
    for n in LENGTHS:
        for rec in range(records):
            rng = np.random.default_rng([n, rec])
            w = rng.standard_normal((n + 4000, pole.size)) * np.sqrt(1 - pole ** 2)
            phi = np.stack([scipy.signal.lfilter([1.0], [1.0, -p], w[:, j]) for j, p in enumerate(pole)],
                           axis=1)[4000:]
            y = phi + rng.standard_normal(phi.shape) * np.sqrt(r)
            for name, est in ESTIMATORS.items():
                if est.nperseg is not None and est.nperseg > n // 2:
                    continue  # fewer than 3 segments: not an estimate anyone would use
                spec = open_loop_spectrum(y, PLANT, estimator=est).spectrum
                g, _, _ = minimize_cost(spec.f, spec.flat().astype(float), rejection_coefficients(PLANT, spec.f),
                                        1e-4, g_hi, weights=spec.weights)
                ri = _true_residual(Integrator(g), f, s_phi, r) / best
                res = synthesize(spectra_from_telemetry(y, PLANT, estimator=est), SPEC)
                rs = _true_residual(res.controller, f, s_phi, r) / best
                out.setdefault((n, name), []).append(
                    (np.sum(ri * best) / best.sum(), ri.max(), np.sum(rs * best) / best.sum(), rs.max(),
                     np.sum(ri * best) / limit.sum(), np.sum(rs * best) / limit.sum()))
            # no PSD at all: the maximum-likelihood AR(1) + noise model and its Kalman controller
            fit = fit_ar_noise(y, orders=(1,))
            rk = _true_residual(kalman_controller(PLANT, fit.model), f, s_phi, r) / best
            out.setdefault((n, ML_ROW), []).append(
                (np.nan, np.nan, np.sum(rk * best) / best.sum(), rk.max(), np.nan, np.sum(rk * best) / limit.sum()))
    return {k: np.mean(v, axis=0) for k, v in out.items()}, best.sum() / limit.sum()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="reports/estimators", help="report folder")
    p.add_argument("--records", type=int, default=2, help="records per length, >= 1 (default 2)")
    p.add_argument("--force", action="store_true", help="replace an existing report")
    a = p.parse_args(argv)
    if a.records < 1:
        sys.stderr.write(f"estimator_study: error: --records must be >= 1, got {a.records}\n")
        return 2
    try:
        check_report_dir(a.out, ["README.md"], a.force)
    except (OutputExistsError, ValueError) as exc:
        sys.stderr.write(f"estimator_study: error: {exc}; pass --force to replace it\n")
        return 2
    t0 = time.perf_counter()
    table, best_over_limit = run(a.records)
    lines = ["# PSD estimators against the truth", "",
             f"Made by `python sims/estimator_study.py{' --force' if a.force else ''}` "
             f"(seeded; {a.records} records per length; {time.perf_counter() - t0:.0f} s here).", "",
             "100 AR(1) modes (poles 0.9-0.999 x SNR 0.01-100), T = 4 ms, tau = 1 ms, open loop. True "
             "frame-averaged residual (discrete model, exact) of the integrator gain that minimises eq. 2 on the "
             "estimate, and of the controller `synthesize` makes from it (order 8, modulus margin 0.5), over the "
             "best integrator chosen with the true spectra: summed over the modes, and the worst mode "
             "(mean of the records); the rows of the maximum-likelihood fit (`fastscc_ctrl.identify`) use no "
             "PSD: the controller that reaches the limit of the fitted model (`kalman_controller`), shown "
             "in the synthesised columns; the last two columns: the summed residual over the summed limit, the "
             "smallest residual any causal controller reaches on these modes (`fastscc_ctrl.limits.ar1_limit`; "
             f"the best integrator itself leaves {best_over_limit:.3f} x the limit).", "",
             "| frames | estimator | integrator: summed | worst mode | synthesised: summed | worst mode "
             "| integrator / limit | synthesised / limit |",
             "|---|---|---|---|---|---|---|---|"]
    def cell(x, fmt):
        return "" if np.isnan(x) else fmt.format(x)

    for (n, name), v in table.items():
        lines.append(f"| {n} | {name} | {cell(v[0], '{:.3f}')} | {cell(v[1], '{:.2f}')} | {v[2]:.3f} | "
                     f"{v[3]:.2f} | {cell(v[4], '{:.3f}')} | {v[5]:.3f} |")
    winners = []
    for n in LENGTHS:
        rows = {name: v for (m, name), v in table.items() if m == n and name != ML_ROW}
        for col, what in ((0, "integrator"), (2, "synthesised")):
            best_name = min(rows, key=lambda k: rows[k][col])
            winners.append(f"{n} frames, {what}: {best_name} ({rows[best_name][col]:.3f})")
    ml = []
    for n in LENGTHS:
        psd_best = min(min(v[4], v[5]) for (m, name), v in table.items() if m == n and name != ML_ROW)
        v = table[(n, ML_ROW)]
        ml.append(f"{n} frames: {v[5]:.3f} x the limit, "
                  + ("below" if v[5] < psd_best else "not below") + f" every PSD-based controller ({psd_best:.3f})")
    lines += ["", "Lowest summed residual among the PSD estimators, per record length and controller: "
              + "; ".join(winners) + ".", "",
              "The Kalman controller of the maximum-likelihood model: " + "; ".join(ml) + ".",
              "", "The package's default estimator (`fastscc_ctrl.spectra.DEFAULT_ESTIMATOR`) is the one "
              "named first above; the paper's Welch 256 is named where a study reproduces the paper.", ""]
    with staged_dir(a.out, ["README.md"], force=a.force) as tmp:
        (tmp / "README.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
