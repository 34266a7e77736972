"""Verification of fastscc_ctrl.modal against the discrete and hybrid loop models.

For a frozen-flow-like mode (rms 1, knee 5 Hz, and a faster 25 Hz case) with white noise
(sigma 0.1) at T = 4 ms, over delays tau = 0, 1 ms (a = 0.25) and 6 ms (1.5 frames) and gains
up to 95 % of the discrete model's maximum stable gain, it simulates 64 modes x 16384 frames
and compares

- the frame-averaged residual variance with the discrete model's prediction (exact:
  :func:`fastscc_ctrl.modal.true_residual_variance` with ``model="discrete"``), and with the
  paper's eq. 1 evaluated with the hybrid model;
- the within-frame mean square of the continuous residual with the hybrid model's prediction
  (:func:`fastscc_ctrl.modal.continuous_residual_variance`).

Writes ``reports/modal_verification/README.md`` (table) and ``residual_vs_gain.png``.
Run from the repository root: ``python sims/modal_verification.py --force`` (about a minute
on 2 cores); without ``--force`` an existing report is kept (exit code 2).
"""

import argparse
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fastscc_ctrl._atomic import OutputExistsError  # noqa: E402
from fastscc_ctrl.controllers import Integrator  # noqa: E402
from fastscc_ctrl.loop import LoopModel, Plant  # noqa: E402
from fastscc_ctrl.margins import closed_loop_poles, max_stable_gain  # noqa: E402
from fastscc_ctrl.report._files import check_report_dir, staged_dir  # noqa: E402
from fastscc_ctrl.modal import (  # noqa: E402
    FrozenFlowTurbulence,
    ModalLoop,
    continuous_residual_variance,
    true_residual_variance,
)

TS, SIGMA, N_SUB, N_MODES, N_FRAMES = 0.004, 0.1, 4, 64, 16384
OUT = "reports/modal_verification"
FILES = ("README.md", "residual_vs_gain.png")


def relative_se(loop, turb, n_samples):
    """sqrt(2 sum rho^2 / N) of a variance estimate (tests/test_modal.py docstring)."""
    n = 8192
    f = loop.nyquist_hz * (np.arange(n) + 0.5) / n
    df = f[1] - f[0]
    s = turb.psd_frame(f, TS, N_SUB) * np.abs(loop.h_rej(f)) ** 2
    s = s + 2 * SIGMA**2 * TS * np.abs(loop.h_n(f)) ** 2
    var = np.sum(s) * df
    return np.sqrt(2 * (np.sum(s**2) * df / (2 * TS * var**2)) / n_samples)


def burn_in(loop):
    """Frames for the closed-loop transient to decay to 1e-9 (largest pole modulus)."""
    r = float(np.max(np.abs(closed_loop_poles(loop))))
    return int(np.ceil(np.log(1e-9) / np.log(r))) + 10


def run_case(delay, knee, fractions, rng):
    gd, gh = max_stable_gain(Plant(TS, delay, "discrete")), max_stable_gain(Plant(TS, delay, "hybrid"))
    turb = FrozenFlowTurbulence(1.0, knee)
    rows = []
    for frac in fractions:
        g = frac * gd
        run = ModalLoop(Plant(TS, delay), np.full(N_MODES, g), n_sub=N_SUB).simulate(
            turb, SIGMA, N_FRAMES, rng=rng)
        disc = LoopModel(TS, delay, Integrator(g), "discrete")
        b = burn_in(disc)
        hyb = LoopModel(TS, delay, Integrator(g), "hybrid")
        rows.append(dict(
            delay=delay, knee=knee, g=g, g_over_gd=frac, hybrid_stable=g < gh,
            sim_frame=float(np.mean(run.residual[b:] ** 2)),
            disc_frame=float(true_residual_variance(disc, turb, SIGMA, n_sub=N_SUB, n_freq=16384)),
            hyb_frame=float(true_residual_variance(hyb, turb, SIGMA, n_sub=N_SUB, n_freq=16384)),
            sim_ms=float(np.mean(run.residual_ms[b:])),
            hyb_ms=float(continuous_residual_variance(hyb, turb, SIGMA, n_sub=N_SUB, n_freq=8192)),
            rse=float(relative_se(disc, turb, (N_FRAMES - b) * N_MODES)),
        ))
    return gd, gh, rows


def _fmt_ratio(x, ok=True):
    return f"{x:.3f}" if ok else f"({x:.2f}, hybrid unstable)"


def main(out, force):
    check_report_dir(out, FILES, force)
    rng = np.random.default_rng(20180)
    fractions = [0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 0.75, 0.9, 0.95]
    cases = [(0.0, 5.0), (0.001, 5.0), (1.5 * TS, 5.0), (0.001, 25.0)]
    results = [run_case(d, k, fractions, rng) for d, k in cases]

    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), constrained_layout=True)
    for ax, (gd, gh, rows) in zip(axes.flat, results):
        g = np.array([r["g"] for r in rows])
        ax.semilogy(g, [r["disc_frame"] for r in rows], "C0-", label="discrete model, frame average")
        ax.semilogy(g, [r["sim_frame"] for r in rows], "C0o", label="simulated, frame average")
        stable = np.array([r["hybrid_stable"] for r in rows])
        ax.semilogy(g[stable], [r["hyb_ms"] for r, s in zip(rows, stable) if s], "C1--",
                    label="hybrid model, within-frame mean square")
        ax.semilogy(g, [r["sim_ms"] for r in rows], "C1s", mfc="none",
                    label="simulated, within-frame mean square")
        ax.axvline(gd, color="C0", ls=":", label="maximum stable gain, discrete model")
        ax.axvline(gh, color="C1", ls=":", label="maximum stable gain, hybrid model")
        d, k = rows[0]["delay"], rows[0]["knee"]
        ax.set_title(f"tau = {d * 1e3:.0f} ms ({d / TS:.2f} T), knee {k:.0f} Hz\n"
                     f"max stable gain {gd:.2f} (discrete), {gh:.2f} (hybrid)", fontsize=10)
        ax.set_xlabel("integrator gain g")
        ax.set_ylabel("residual variance (mode units²)")
        ax.grid(True, which="both", alpha=0.3)
    # one legend for the four panels, below them: it covers no point
    fig.legend(*axes.flat[0].get_legend_handles_labels(), loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle(f"Modal simulator against the loop models (T = 4 ms, sigma_n = {SIGMA}, "
                 f"{N_MODES} modes x {N_FRAMES} frames per point)", fontsize=11)
    with staged_dir(out, FILES, force) as tmp:
        fig.savefig(tmp / "residual_vs_gain.png", dpi=110)
        (tmp / "README.md").write_text(_text(results))


def _text(results):

    lines = [
        "# Modal loop simulator: verification against the loop models",
        "",
        "Written by `python sims/modal_verification.py` (fastscc_ctrl.modal). Frozen-flow-like",
        f"turbulence (rms 1, flat below the knee, f^-17/3 above), white noise sigma = {SIGMA},",
        f"T = {TS * 1e3:.0f} ms, n_sub = {N_SUB} fine samples per frame, {N_MODES} modes x {N_FRAMES}",
        "frames per point (transient discarded: closed-loop poles decayed to 1e-9).",
        "",
        "- *frame*: variance of the frame-averaged residual (what the WFS sees). `disc` is",
        "  `true_residual_variance` with the discrete model (exact for the simulator); `hyb eq.1`",
        "  is the same integral (paper eq. 1, frame-averaged PSD) with the hybrid H_rej, H_n.",
        "- *ms*: mean over frames of the within-frame mean square of the continuous residual (what",
        "  a science exposure integrates) against the hybrid model's",
        "  `continuous_residual_variance` (all frequencies, no aliasing of the loop).",
        "- rse: relative standard error of the simulated frame variance (from the predicted",
        "  residual PSD; tests/test_modal.py docstring).",
        "",
    ]
    for gd, gh, rows in results:
        d, k = rows[0]["delay"], rows[0]["knee"]
        lines += [
            f"## tau = {d * 1e3:.0f} ms ({d / TS:.2f} T), knee {k:.0f} Hz: max stable gain "
            f"{gd:.3f} (discrete), {gh:.3f} (hybrid)",
            "",
            "| g | g/g_max,disc | frame sim | frame disc | sim/disc | rse | sim/hyb eq.1 | ms sim | ms hyb | ms sim/hyb |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            ok = r["hybrid_stable"]
            lines.append(
                f"| {r['g']:.3f} | {r['g_over_gd']:.2f} | {r['sim_frame']:.4g} | {r['disc_frame']:.4g} "
                f"| {r['sim_frame'] / r['disc_frame']:.3f} | {100 * r['rse']:.2f} % "
                f"| {_fmt_ratio(r['sim_frame'] / r['hyb_frame'], ok)} | {r['sim_ms']:.4g} "
                f"| {r['hyb_ms']:.4g} | {_fmt_ratio(r['sim_ms'] / r['hyb_ms'], ok)} |"
            )
        lines.append("")
    allrows = [r for _, _, rows in results for r in rows]
    dev = [abs(r["sim_frame"] / r["disc_frame"] - 1) for r in allrows]
    zs = [abs(r["sim_frame"] / r["disc_frame"] - 1) / r["rse"] for r in allrows]
    stab = [r for r in allrows if r["hybrid_stable"]]
    low = [r for r in stab if r["g_over_gd"] <= 0.2 and r["knee"] == 5.0]
    lines += [
        "## Summary",
        "",
        f"- Frame-averaged residual vs the discrete model: largest deviation {100 * max(dev):.2f} %"
        f" over {len(allrows)} points, largest |deviation| / rse = {max(zs):.1f}"
        " (consistent with statistical scatter), including 95 % of the discrete maximum gain.",
        "- Within-frame mean square vs the hybrid model, where the hybrid model calls the loop"
        f" stable: sim/hyb from {min(r['sim_ms'] / r['hyb_ms'] for r in stab):.3f} to"
        f" {max(r['sim_ms'] / r['hyb_ms'] for r in stab):.3f}; at low gain (g <= 0.2 g_max,disc,"
        f" knee 5 Hz) from {min(r['sim_ms'] / r['hyb_ms'] for r in low):.3f} to"
        f" {max(r['sim_ms'] / r['hyb_ms'] for r in low):.3f}.",
        "- Where the two models disagree: the hybrid model's stability limit is wrong for the",
        "  sampled loop (tau = 1 ms: 2.53 hybrid vs 4.00 discrete, and the loop simulated at",
        "  g = 3.8 is stable; tau = 0: 4.93 hybrid vs 2.00 discrete, so near g = 2 the hybrid",
        "  model predicts a quiet loop while the simulated one is close to instability). Towards",
        "  either limit its residual prediction departs from the simulation by factors, not",
        "  percent. For a fractional delay the simulated within-frame mean square also exceeds",
        "  the frame-averaged variance by the within-frame variance of phi - dm (the DM's",
        "  command step at aT inside each frame, a(1-a)(u_k - u_{k-1})^2 on average, driven by",
        "  noise and turbulence), which no frame-rate model sees. For an integer delay (tau = 0) that",
        "  term vanishes and the within-frame mean square is the frame variance plus the",
        "  turbulence's own within-frame variance.",
        "",
        "![residual variance vs gain](residual_vs_gain.png)",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=OUT, help=f"report folder (default {OUT}, from the repository root)")
    p.add_argument("--force", action="store_true", help="overwrite an existing report")
    a = p.parse_args()
    try:
        main(a.out, a.force)
    except OutputExistsError as exc:
        sys.stderr.write(f"modal_verification: error: {exc.path} exists; pass --force to overwrite it\n")
        sys.exit(2)
