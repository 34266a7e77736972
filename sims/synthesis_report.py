"""Synthesised controllers and the science objective on the demo's modes, in the modal simulator.

The demo's dark hole (``fastscc_ctrl.demo``: 32 actuators, half dark hole, separation > 5
lambda/D, 100 nm of frozen-flow turbulence at 10 m/s on an 8 m pupil, SNR 200 s^-2 at 1
lambda/D; T = 4 ms, tau = 1 ms) as cosine/sine pairs in the modal simulator (8 sub-steps per
frame). From one open-loop record (8192 frames; the package's pipeline and default PSD
estimator, the whole-record multitaper, the pair's PSDs summed):

- integrator maps of ``optimize_gains`` (discrete model, gain margin >= 2, phase margin
  >= 30 deg) for ``objective="frame"`` and ``"science"``;
- synthesised controllers (:func:`fastscc_ctrl.synthesis.synthesize`, order 8, modulus
  margin >= 0.5, integral action) for both objectives, and the optimal integrators under the
  same modulus margin (their Q_0);
- per mode: the frame-averaged and within-frame residual, predicted exactly from the known
  PSD (:mod:`fastscc_ctrl.science`) and measured in closed loop (8192 frames, one seed for
  every controller set: common random numbers);
- the science residual predicted from the telemetry alone under several models of the PSD
  above f_n (sensitivity), against the exact value.

Residuals of a Fourier pair are proportional to the intensity of its speckles in the science
image (small phase: the speckle intensity is the squared modulus of the pair's coefficient),
so each ratio of residuals is also the ratio of contrasts of that mode. The SCC closed loop
with such controllers (contrast in the SCC image) is ``sims/scc_synthesis.py``'s; its section is
added from that script's reports when they exist.

Writes ``reports/synthesis/README.md`` and its figures. Run from the repository root:
``python sims/synthesis_report.py --force`` (a few minutes on 2 cores).
"""

import argparse
import sys
import time

import numpy as np

from fastscc_ctrl.controllers import FilterController, Integrator
from fastscc_ctrl.demo import DemoConfig, half_dark_hole
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop, make_mode_set
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.report._files import check_report_dir, save_figure, staged_dir
from fastscc_ctrl.report.synthesis import (figure_loop_shapes, figure_objectives, figure_synthesis_gains,
                                           figure_tail_sensitivity)
from fastscc_ctrl.science import ScienceSpectra, TailModel, spectra_from_telemetry
from fastscc_ctrl.spectra import open_loop_spectrum
from fastscc_ctrl.synthesis import SynthesisSpec, synthesize
from fastscc_ctrl.loop import Plant
from scc_synthesis import SEEDS, load_results, scc_section  # sims/ is on the path

OUT = "reports/synthesis"
FILES = ("README.md", "synthesis_gains.png", "objectives.png", "loop_shapes.png", "tail_sensitivity.png")
N_OPEN, N_CLOSED, N_SUB, ORDER, SEED = 8192, 8192, 8, 8, 1
BURN = 300  # frames dropped after closing the loop (slowest closed-loop pole ~ 0.99)
TAILS = (TailModel(11 / 3), TailModel(17 / 3), TailModel(23 / 3), TailModel(17 / 3, 0.75))


def mode_set(cfg):
    """Controlled modes of the demo: separations, turbulence of one coefficient, noise rms."""
    kx, ky = half_dark_hole(cfg.n_actuators)
    s = np.hypot(kx, ky).ravel()
    s = s[s > cfg.iwa_lod]
    modes = make_mode_set(s, wind_speed=cfg.wind_speed, diameter=cfg.diameter,
                          snr_at_1=cfg.snr_at_1, snr_index=cfg.snr_index)
    scale = cfg.wfe_nm / np.sqrt(2 * np.sum(modes.turbulence.rms ** 2))
    modes = make_mode_set(s, rms_at_1=scale, wind_speed=cfg.wind_speed, diameter=cfg.diameter,
                          snr_at_1=cfg.snr_at_1, snr_index=cfg.snr_index)
    return s, modes.turbulence, modes.noise_sigma


def pair_controller(ctrl):
    """The same controllers for the cosine and the sine halves (modes 0..n-1, then n..2n-1)."""
    if isinstance(ctrl, Integrator):
        return Integrator(np.concatenate([ctrl.gain, ctrl.gain]))
    b, a = ctrl.coefficients()
    return FilterController(np.concatenate([b, b]), np.concatenate([a, a]))


def closed_loop(cfg, turb2, sigma2, ctrl, n):
    """Per-pair frame-averaged and within-frame residuals of one controller set (seed SEED)."""
    run = ModalLoop(Plant(cfg.ts, cfg.delay), pair_controller(ctrl), n_sub=N_SUB).simulate(
        turb2, sigma2, N_CLOSED, rng=np.random.default_rng(SEED + 1))
    frame = np.mean(run.residual[BURN:].astype(float) ** 2, axis=0)
    ms = np.mean(run.residual_ms[BURN:].astype(float), axis=0)
    return frame[:n] + frame[n:], ms[:n] + ms[n:]


def may_write(doc, out, files):
    """Parse ``--force`` and check the report folder; False (after a message) if it may not.

    Parameters
    ----------
    doc : str
        The script's docstring (its first line is the description).
    out : str
        Report folder.
    files : sequence of str
        The report's files.

    Returns
    -------
    bool
    """
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--force", action="store_true", help="replace an existing report")
    args = ap.parse_args()
    try:
        check_report_dir(out, files, args.force)
    except (FileExistsError, ValueError) as exc:
        from fastscc_ctrl._atomic import OutputExistsError

        if isinstance(exc, OutputExistsError):  # its own text names force=True, for Python callers
            exc = f"{exc.path} exists; pass --force to overwrite it"
        sys.stderr.write(f"{exc}\n")
        return False
    return True


def main():
    """Compute the study and write the report."""
    if not may_write(__doc__, OUT, FILES):
        return 1
    cfg = DemoConfig()
    s, turb, sigma = mode_set(cfg)
    n = s.size
    turb2 = FrozenFlowTurbulence(np.concatenate([turb.rms, turb.rms]),
                                 np.concatenate([turb.knee_hz, turb.knee_hz]), turb.slope)
    sigma2 = np.concatenate([sigma, sigma])
    ol = ModalLoop(Plant(cfg.ts, cfg.delay), n_sub=N_SUB).simulate(
        turb2, sigma2, N_OPEN, open_loop=True, rng=np.random.default_rng(SEED))
    cos, sin = ol.measurements[:, :n], ol.measurements[:, n:]
    plant = Plant(cfg.ts, cfg.delay)
    spec = open_loop_spectrum((cos, sin), plant, pair_sum_dtype=np.float64).spectrum
    f, psd, w = spec.f, spec.flat(), spec.weights
    measured = spectra_from_telemetry((cos, sin), plant)
    # exact spectra of one coefficient; a pair is twice that (same statistics for cos and sin)
    exact = ScienceSpectra.from_psd(turb.psd, Plant(cfg.ts, cfg.delay), 2 * sigma**2 * cfg.ts,
                                    n_freq=2048, n_alias=32)

    sets, timing = {}, {}
    for obj in ("frame", "science"):
        gm = optimize_gains((cos, sin), plant, objective=obj)
        sets[f"integrator map ({obj})"] = Integrator(np.ravel(gm.gains))
        t0 = time.perf_counter()
        res = synthesize(measured, SynthesisSpec(order=ORDER, objective=obj))
        timing[obj] = (time.perf_counter() - t0, res.timing["solve_s_per_mode"])
        sets[f"integrator, m >= 0.5 ({obj})"] = Integrator(res.integrator_gain)
        sets[f"synthesised ({obj})"] = res.controller
        sets[f"_result {obj}"] = res

    rows = {}
    for name, ctrl in sets.items():
        if name.startswith("_"):
            continue
        pred_frame = 2 * exact.frame_residual(ctrl)
        pred_ms = 2 * exact.residual(ctrl)
        sim_frame, sim_ms = closed_loop(cfg, turb2, sigma2, ctrl, n)
        rows[name] = dict(pred_frame=pred_frame, pred_ms=pred_ms, sim_frame=sim_frame, sim_ms=sim_ms)

    tails = {}
    ctrl_ref = sets["integrator map (science)"]
    truth = 2 * exact.residual(ctrl_ref)
    for tail in TAILS:
        sp = ScienceSpectra.from_measured(f, psd, plant, tail=tail, weights=w)
        tails[f"p = {tail.slope:.3g}, fit from {tail.fit_from:g} f_n"] = sp.residual(ctrl_ref) / truth
    sp = ScienceSpectra.from_measured(f, psd, plant, noise_psd=2 * 2 * sigma**2 * cfg.ts, weights=w)
    tails["p = 5.67, known noise"] = sp.residual(ctrl_ref) / truth

    with staged_dir(OUT, FILES, force=True) as tmp:
        save_figure(figure_synthesis_gains(s, rows), tmp / "synthesis_gains.png")
        save_figure(figure_objectives(s, rows), tmp / "objectives.png")
        save_figure(figure_loop_shapes(sets["_result science"], measured, s), tmp / "loop_shapes.png")
        save_figure(figure_tail_sensitivity(s, tails), tmp / "tail_sensitivity.png")
        (tmp / "README.md").write_text(markdown(cfg, n, rows, tails, timing, sets, s))
    print(f"wrote {OUT}/README.md")
    return 0


def _mean(v):
    return float(np.mean(v))


def band_rows(separation, ratio, edges=(5, 8, 12, 16, 18, 23)):
    """Markdown rows of the mean ratio per band of separation."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (separation >= lo) & (separation < hi)
        if sel.any():
            out.append(f"| {lo}-{hi} | {int(sel.sum())} | {np.mean(ratio[sel]):.3f} |")
    return out


def markdown(cfg, n, rows, tails, timing, sets, separation):
    """The report's text."""
    lines = [
        "# Synthesised controllers and the science objective (modal simulator)", "",
        "Made by `python sims/synthesis_report.py --force` (seed 1). The demo's "
        f"{n} controlled Fourier pairs (T = {1e3 * cfg.ts:g} ms, tau = {1e3 * cfg.delay:g} ms, "
        f"{cfg.wfe_nm:g} nm of frozen flow at {cfg.wind_speed:g} m/s), {N_OPEN} open-loop frames "
        f"for the telemetry (PSDs: the package's pipeline and default estimator, the whole-record sine "
        f"multitaper, `fastscc_ctrl.spectra`; this study used Welch 1,024-frame segments before the "
        f"package's estimators were made one: `reports/estimators` compares the two against the truth), {N_CLOSED} closed-loop frames per controller set (the same "
        f"turbulence and noise for all), {N_SUB} sub-steps per frame. Residuals are per pair "
        "(cos + sin), nm^2, mean over the dark hole; a pair's residual is proportional to its "
        "speckle intensity, so ratios are also contrast ratios.", "",
        "| controllers | frame-averaged, predicted | frame-averaged, simulated "
        "| within-frame, predicted | within-frame, simulated |", "|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {_mean(r['pred_frame']):.4f} | {_mean(r['sim_frame']):.4f} "
                     f"| {_mean(r['pred_ms']):.4f} | {_mean(r['sim_ms']):.4f} |")
    sci_i, fr_i = rows["integrator map (science)"], rows["integrator map (frame)"]
    sci_s, base_s = rows["synthesised (science)"], rows["integrator, m >= 0.5 (science)"]
    fr_s, base_f = rows["synthesised (frame)"], rows["integrator, m >= 0.5 (frame)"]
    lines += [
        "",
        "Predicted: exact, from the known PSD (`fastscc_ctrl.science`, docs/science_residual.rst); "
        "simulated: `fastscc_ctrl.modal`. \"integrator map\": `optimize_gains` (gain margin >= 2, "
        "phase margin >= 30 deg); \"integrator, m >= 0.5\": the optimal integrator under the "
        f"synthesis' modulus margin; \"synthesised\": order {ORDER}, modulus margin >= 0.5, "
        "integral action.", "",
        "## What optimising the right quantity gains", "",
        f"- Science objective against eq. 2 for the integrator map: within-frame residual "
        f"{_mean(sci_i['sim_ms']):.4f} against {_mean(fr_i['sim_ms']):.4f} simulated "
        f"({100 * (1 - _mean(sci_i['sim_ms']) / _mean(fr_i['sim_ms'])):.1f} % lower; predicted "
        f"{100 * (1 - _mean(sci_i['pred_ms']) / _mean(fr_i['pred_ms'])):.1f} %), at a frame-averaged "
        f"residual {100 * (_mean(sci_i['sim_frame']) / _mean(fr_i['sim_frame']) - 1):+.1f} % "
        "(the telemetry looks worse while the science image is better).",
        f"- Synthesised controllers, science objective, against their integrators: within-frame "
        f"residual {100 * (1 - _mean(sci_s['sim_ms']) / _mean(base_s['sim_ms'])):.1f} % lower "
        f"simulated ({100 * (1 - _mean(sci_s['pred_ms']) / _mean(base_s['pred_ms'])):.1f} % predicted); "
        f"frame objective: frame-averaged residual "
        f"{100 * (1 - _mean(fr_s['sim_frame']) / _mean(base_f['sim_frame'])):.1f} % lower simulated "
        f"({100 * (1 - _mean(fr_s['pred_frame']) / _mean(base_f['pred_frame'])):.1f} % predicted).",
        f"- Against the integrator map (science): synthesised (science) "
        f"{100 * (1 - _mean(sci_s['sim_ms']) / _mean(sci_i['sim_ms'])):.1f} % lower within-frame "
        "residual (the map's integrators have the looser gain/phase-margin bound).", "",
        "Where the synthesis helps (simulated, mean over the modes of each band of "
        "separation; science objective, within-frame residual / its integrator's):", "",
        "| separation (lambda/D) | modes | synthesised / integrator |", "|---|---|---|"]
    lines += band_rows(separation, sci_s["sim_ms"] / base_s["sim_ms"])
    lines += [
        "", "![per-mode residual of the synthesised controllers over their integrators'](synthesis_gains.png)", "",
        "![science against frame objective](objectives.png)", "",
        "The synthesised controllers' loops (science objective) for a bright and a faint mode, against "
        "the integrator under the same modulus margin: |H_rej|² and |H_n|² beside the mode's measured "
        "PSD (normalised):", "", "![loop shapes of the synthesised controllers](loop_shapes.png)", "",
        "## Sensitivity of the telemetry-only prediction to the model above f_n", "",
        "Within-frame residual of the science integrator map predicted from the open-loop "
        "telemetry alone, over the exact value (dark-hole mean of the per-mode ratio, and its "
        "range):", "", "| model above f_n | mean ratio | min | max |", "|---|---|---|---|"]
    for name, r in tails.items():
        lines.append(f"| {name} | {np.mean(r):.4f} | {np.min(r):.4f} | {np.max(r):.4f} |")
    lines += ["", "![tail sensitivity](tail_sensitivity.png)", "",
              "## Cost of the synthesis", ""]
    for obj, (total, per_mode) in timing.items():
        res = sets[f"_result {obj}"]
        lines.append(f"- {obj}: {total:.1f} s for {res.n_modes} modes, {1e3 * per_mode:.1f} ms per "
                     f"conic solve; {int(res.fallback.sum())} modes kept their integrator; "
                     f"smallest modulus margin {np.min(res.modulus_margin):.3f}.")
    lines += ["", "`python benchmarks/bench_synthesis.py` compares the parametrised re-solve with "
              "building each mode's problem from scratch.", ""]
    scc = load_results()  # the SCC closed loop's section, from sims/scc_synthesis.py's reports
    if len(scc) == len(SEEDS):
        lines += scc_section(scc)
    else:
        lines += ["The SCC closed loop with these controllers: `python sims/scc_synthesis.py --force`."]
    # one newline at the end, as sims/scc_synthesis.py writes the same section
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":
    sys.exit(main())
