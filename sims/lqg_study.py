"""Regenerate ``reports/lqg/``: controllers from telemetry against the limit of any causal controller.

Run from the repository root:

    python sims/lqg_study.py --force

Three cases whose answer is known, T = 4 ms, tau = 1 ms, 4,000 open-loop frames per record,
every controller scored by its exact true residual (:func:`fastscc_ctrl.limits.model_residual`
on the true model; for the broadband case the sum over its rational components):

- **AR(1)**: the issue's 200 modes, poles 0.9-0.999 x SNR 0.01-100 (unit variance);
- **AR(2)**: 200 damped oscillators (frozen-flow lines), radius 0.95-0.998 x frequency
  0.02-2.5 rad per frame, SNR 0.01-100 (unit variance);
- **broadband**: 100 modes of three boiling frozen-flow lines and a slow component, each
  high-passed by a first-stage AO loop's rejection, 70 % bright (SNR 10-100), 30 % faint
  (SNR 0.1-3): no AR(1) or AR(2) + noise follows them.

Controllers: the best integrator chosen with the truth; the integrator map
(:func:`fastscc_ctrl.optimize.optimize_gains`); ``synthesize --method youla`` (order 8,
modulus margin 0.5); ``--method lqg``; ``--method auto`` (the default,
:func:`fastscc_ctrl.design.design_controllers`), LQG and Youla with integral action (the
command's default); and, for the AR cases, the identification floor: LQG on the maximum-likelihood
fit refined from the true model (:func:`fastscc_ctrl.identify.refine_ar_noise`). Without
``--force`` an existing report is kept and the script exits with code 2.
"""

import argparse
import sys
import time

import numpy as np
import scipy.signal

from fastscc_ctrl import Integrator, LoopModel, Plant
from fastscc_ctrl._atomic import OutputExistsError
from fastscc_ctrl.design import design_controllers
from fastscc_ctrl.identify import ARNoiseModel, refine_ar_noise
from fastscc_ctrl.limits import component_residual, model_limit, white_noise_gain
from fastscc_ctrl.lqg import LQGSpec, lqg_controllers
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.report._files import check_report_dir, save_figure, staged_dir
from fastscc_ctrl.science import spectra_from_telemetry
from fastscc_ctrl.spectra import open_loop_spectrum
from fastscc_ctrl.synthesis import SynthesisSpec

__all__ = []

PLANT = Plant(0.004, 0.001)
N_FRAMES = 4000
SPEC = SynthesisSpec(8, 0.5)
FILES = ("README.md", "ratio_to_limit.png", "model_psd.png")
CONTROLLERS = ("integrator map", "youla", "lqg", "auto (default)")
FLOOR = "LQG on the ML fit refined from the truth"


class RationalCase:
    """Modes made of rational components: phi = sum_c (N_c / D_c) w_c (var w_c = q_c), plus noise r."""

    def __init__(self, comps, r):
        self.comps, self.r = comps, np.asarray(r, dtype=float)
        self.m = self.r.size

    def records(self, seed, burn=4000):
        rng = np.random.default_rng(seed)
        phi = np.zeros((N_FRAMES, self.m))
        for num, den, q in self.comps:
            w = rng.standard_normal((N_FRAMES + burn, self.m)) * np.sqrt(q)
            phi += np.stack([scipy.signal.lfilter(num[j], den[j], w[:, j]) for j in range(self.m)], 1)[burn:]
        return phi + rng.standard_normal(phi.shape) * np.sqrt(self.r)

    def residual(self, ctrl):
        """Exact true frame residual of each mode's loop (:func:`fastscc_ctrl.limits.component_residual`)."""
        return component_residual(LoopModel(PLANT, ctrl), self.comps, self.r)


def ar_case(coef, q, r):
    m = coef.shape[0]
    return RationalCase([(np.ones((m, 1)), np.concatenate([np.ones((m, 1)), -coef], 1), q)], r), \
        ARNoiseModel(coef, q, r)


def cases():
    pole = np.repeat(1 - np.geomspace(0.1, 0.001, 20), 10)
    snr1 = np.tile(np.geomspace(0.01, 100, 10), 20)
    ar1 = ar_case(pole[:, None], 1 - pole ** 2, 1 / snr1)
    rho = np.repeat(1 - np.geomspace(0.05, 0.002, 10), 20)
    w0 = np.tile(np.repeat(np.geomspace(0.02, 2.5, 10), 2), 10)
    coef = np.stack([2 * rho * np.cos(w0), -rho ** 2], 1)
    q2 = 1 / ARNoiseModel(coef, 1.0, 0.0).variance()
    snr2 = np.tile(np.geomspace(0.01, 100, 10), 20)[np.random.default_rng(9).permutation(200)]
    ar2 = ar_case(coef, q2, 1 / snr2)
    rng = np.random.default_rng(11)
    m = 100
    hp_num, hp_den = np.array([1.0, -1.0]), np.array([1.0, -0.7])
    comps = []
    for _ in range(3):
        w = 2 * np.pi * rng.uniform(2, 60, m) * PLANT.ts
        rh = rng.uniform(0.97, 0.995, m)
        den = np.stack([np.convolve([1.0, -2 * a * np.cos(b), a * a], hp_den) for a, b in zip(rh, w)])
        comps.append((np.tile(hp_num, (m, 1)), den, rng.uniform(0.2, 1, m) * (1 - rh)))
    comps.append((np.tile(hp_num, (m, 1)), np.tile(np.convolve([1.0, -0.995], hp_den), (m, 1)),
                  np.full(m, 1 - 0.995 ** 2)))
    var = sum(q * white_noise_gain(nu, de) for nu, de, q in comps)
    comps = [(nu, de, q / var) for nu, de, q in comps]
    snr3 = np.where(np.arange(m) < 70, rng.uniform(10, 100, m), rng.uniform(0.1, 3, m))
    bb = RationalCase(comps, 1 / snr3)
    return {"AR(1)": (ar1[0], ar1[1], snr1), "AR(2)": (ar2[0], ar2[1], snr2), "broadband": (bb, None, snr3)}


def run_case(case, truth, seed):
    y = case.records(seed)
    spectra = spectra_from_telemetry(y, PLANT)
    out, t = {}, {}
    out["integrator map"] = case.residual(Integrator(optimize_gains(y, PLANT).gains.ravel()))
    results = {}
    for method in ("youla", "lqg", "auto"):
        t0 = time.perf_counter()
        res = design_controllers(y, PLANT, spectra, SPEC, method)
        t[method] = time.perf_counter() - t0
        results[method] = res
        out["auto (default)" if method == "auto" else method] = case.residual(res.controller)
    if truth is not None:  # the identification floor: ML with a perfect search and the order known
        fit = refine_ar_noise(y, truth)
        out[FLOOR] = case.residual(lqg_controllers(fit, PLANT, LQGSpec(SPEC.min_modulus_margin,
                                                                       integral_action=True)).controller)
    return y, out, results, t


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="reports/lqg", help="report folder")
    p.add_argument("--records", type=int, default=2, help="records per case, >= 1 (default 2)")
    p.add_argument("--force", action="store_true", help="replace an existing report")
    a = p.parse_args(argv)
    if a.records < 1:
        sys.stderr.write(f"lqg_study: error: --records must be >= 1, got {a.records}\n")
        return 2
    try:
        check_report_dir(a.out, FILES, a.force)
    except (OutputExistsError, ValueError) as exc:
        sys.stderr.write(f"lqg_study: error: {exc}; pass --force to replace it\n")
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_start = time.perf_counter()
    gains = np.geomspace(1e-3, 1.2, 160)
    rows, pred_rows, methods_rows, timing = [], [], [], []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    psd_fig, psd_axes = plt.subplots(1, 3, figsize=(12, 3.8), constrained_layout=True)
    for name, (case, truth, snr) in cases().items():
        best_int = np.min([case.residual(Integrator(np.full(case.m, g))) for g in gains], axis=0)
        ref = model_limit(PLANT, truth) if truth is not None else best_int
        acc = {c: [] for c in CONTROLLERS + ((FLOOR,) if truth is not None else ())}
        for rec in range(a.records):
            y, out, results, t = run_case(case, truth, seed=[7, rec])
            for c in acc:
                acc[c].append(out[c])
            auto = results["auto"]
            true_auto = out["auto (default)"]
            ratio = auto.model_cost / true_auto
            keep = ratio <= np.percentile(ratio, 95)  # without the 5 % most pessimistic modes
            det = auto.determined  # what --json's *_determined sums hold
            pred_rows.append(f"| {name} | {rec} | {auto.model_cost.sum() / true_auto.sum():.3f} | "
                             f"{auto.model_cost[keep].sum() / true_auto[keep].sum():.3f} | "
                             f"{auto.model_cost[det].sum() / true_auto[det].sum():.3f} ({int(det.sum())}) | "
                             f"{np.median(np.abs(auto.model_cost - true_auto) / auto.model_cost_se):.2f} |")
            methods_rows.append(f"| {name} | {rec} | " + " | ".join(
                str(int(np.sum(auto.method == k))) for k in ("lqg", "youla", "integrator")) + " |")
            timing.append(f"{name} record {rec}: youla {t['youla']:.1f} s, lqg {t['lqg']:.1f} s, "
                          f"auto {t['auto']:.1f} s")
            if rec == 0 and truth is not None:
                _psd_panel(psd_axes[0 if name == "AR(1)" else 1], y, auto, truth, name)
            if rec == 0 and truth is None:
                _psd_panel(psd_axes[2], y, auto, None, name)
        j_map = np.array(acc["integrator map"])
        rows.append(f"| {name} | best integrator (truth) | {best_int.sum() / ref.sum():.3f} | "
                    f"{np.median(best_int / ref):.3f} | {np.percentile(best_int / ref, 90):.3f} | "
                    f"{np.max(best_int / ref):.2f} | - |")
        for c in acc:
            j = np.array(acc[c])
            ratio = j / ref
            rows.append(f"| {name} | {c} | {np.mean(j.sum(axis=1) / ref.sum()):.3f} | "
                        f"{np.median(ratio):.3f} | {np.percentile(ratio, 90):.3f} | {ratio.max():.2f} | "
                        f"{100 * np.mean(j > 1.02 * j_map):.1f} |")
        if truth is not None:
            ax = axes[0 if name == "AR(1)" else 1]
            for c, mk in zip(CONTROLLERS, ("v", "s", "o", ".")):
                ax.semilogx(snr, np.mean(acc[c], axis=0) / ref, mk, ms=4, alpha=0.7, label=c)
            ax.axhline(1, color="k", lw=0.8)
            ax.set_xlabel("SNR (turbulence variance / noise variance)")
            ax.set_ylabel("true residual / limit")
            ax.set_yscale("log")
            ax.set_title(f"{name}: {case.m} modes, mean of {a.records} records")
            ax.legend(loc="upper right", fontsize=8)
    lines = ["# Controllers from telemetry against the limit of any causal controller", "",
             f"Made by `python sims/lqg_study.py --force` (seeded; {a.records} records per case, "
             f"{N_FRAMES} open-loop frames each; {time.perf_counter() - t_start:.0f} s here). "
             "T = 4 ms, tau = 1 ms. Every controller is scored by its exact true frame residual "
             "(`fastscc_ctrl.limits.model_residual` on the true model; the broadband case sums its rational "
             "components) over the **limit**, the smallest residual any causal controller reaches on the "
             "true model (`fastscc_ctrl.limits.model_limit`; for the broadband case, which no AR(n) model "
             "holds, over the best integrator chosen with the truth). Cases and controllers: the docstring "
             "of `sims/lqg_study.py`.", "",
             "| case | controller | summed J / reference | median | p90 | worst | modes worse than 1.02 x the map (%) |",
             "|---|---|---|---|---|---|---|"] + rows + ["",
             "Reference: the limit for AR(1) and AR(2), the best integrator for the broadband case. "
             f"The last row of AR(1) and AR(2), *{FLOOR}*, is a diagnostic, not a controller one could "
             "build: the LQG controller (integral action as the default's) of the maximum-likelihood fit that "
             "`fastscc_ctrl.identify.refine_ar_noise` reaches started from the true model, i.e. with a perfect "
             "global search and the order known. What it leaves above the limit is the estimation error of "
             f"{N_FRAMES} frames (faint narrow lines chiefly), which no choice of start or order removes.", "",
             "## Which controller each mode got (`--method auto`)", "",
             "| case | record | LQG | Youla | integrator |", "|---|---|---|---|---|"] + methods_rows + ["",
             "## The predicted residual against the truth (`--method auto`)", "",
             "`model_cost`: the written controller's residual on its fitted model, with a delta-method "
             "standard error (`fastscc_ctrl.lqg.predicted_residual`). Where a few modes' fitted models hold far "
             "more variance than the truth the summed prediction is pessimistic; the second column leaves out the "
             "5 % of modes of largest predicted / true, the third only the modes whose prediction their model "
             "determines (standard error below it; their number in brackets), the sums `synthesize --json` "
             "gives as `model_cost_determined`. In the broadband case the model is rejected (Bartlett's "
             "test) on the modes that got Youla, so there it is no prediction.", "",
             "| case | record | summed predicted / summed true | same, without the 5 % most pessimistic modes "
             "| same, determined modes | median of \\|predicted - true\\| / SE |",
             "|---|---|---|---|---|---|"] + pred_rows + ["",
             "![true residual over the limit against SNR](ratio_to_limit.png)", "",
             "![fitted model PSD beside the estimate](model_psd.png)", "",
             "## Time", "", "; ".join(timing) + ".", ""]
    with staged_dir(a.out, FILES, force=a.force) as tmp:
        save_figure(fig, tmp / "ratio_to_limit.png")
        save_figure(psd_fig, tmp / "model_psd.png")
        (tmp / "README.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


def _psd_panel(ax, y, result, truth, name):
    """Measured PSD, fitted model PSD (and the truth) of one bright mode."""
    snr = None
    k = int(np.argmax(result.fit.model.variance() / result.fit.model.r))
    spec = open_loop_spectrum(y[:, k:k + 1], PLANT).spectrum
    f = spec.f[1:]
    ax.loglog(f, spec.flat()[1:, 0], color="0.6", lw=0.8, label="multitaper estimate")
    ax.loglog(f, result.fit.model.psd(f, PLANT.ts)[k], color="tab:blue",
              label=f"fitted AR({int(result.fit.order[k])}) + noise")
    if truth is not None:
        sub = ARNoiseModel(truth.coef[k:k + 1], truth.q[k:k + 1], truth.r[k:k + 1])
        ax.loglog(f, sub.psd(f, PLANT.ts)[0], "k--", lw=0.8, label="truth")
        snr = sub.variance()[0] / sub.r[0]
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("PSD (units$^2$/Hz)")
    title = f"{name}, mode {k}" + (f" (SNR {snr:.3g})" if snr is not None else "")
    ax.set_title(title + f": {result.method[k]}", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")


if __name__ == "__main__":
    sys.exit(main())
